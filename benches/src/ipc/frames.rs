//! The frames the IPC bench sends: the controller's base state frame, and a bench-local
//! camera frame (rt-core has none yet) with its topic, both written in place into loaned
//! samples. The camera frame is written whole: every pixel gets the test pattern of its
//! sequence number ([`paint`]), and the receiver reads every pixel ([`checksum`]) and checks
//! it against the pattern ([`PixelCheck`]) before it answers.

use super::LinkError;
use iceoryx2::prelude::ZeroCopySend;
use rt_core::cycle::now_ns;
use rt_core::frames::{BaseState, Header, agent};
use rt_core::services::Topic;
use std::fmt::Debug;
use std::mem::MaybeUninit;

/// Image width (pixels).
pub const CAMERA_WIDTH: u32 = 640;
/// Image height (pixels).
pub const CAMERA_HEIGHT: u32 = 480;
/// Bytes of 8-bit pixels in one image.
pub const CAMERA_PIXELS: usize = (CAMERA_WIDTH * CAMERA_HEIGHT) as usize;
/// Bytes of one image row.
pub const CAMERA_ROW: usize = CAMERA_WIDTH as usize;

/// A 640×480 8-bit grey image with the usual header: 307,200 bytes of pixels.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("RobuterBenchCameraFrame")]
pub struct CameraFrame {
    /// Common header.
    pub header: Header,
    /// Width (pixels).
    pub width: u32,
    /// Height (pixels).
    pub height: u32,
    /// Pixel work the sender did for this frame (ns): checksumming the frame it answers and
    /// painting this one. The ping side adds it to its own to say what share of the round
    /// trip was pixel work.
    pub pixel_ns: u64,
    /// Row-major 8-bit pixels.
    pub pixels: [u8; CAMERA_PIXELS],
}

/// Offset of the pixels in a camera frame; the TCP message puts them at the same place.
pub const CAMERA_PIXELS_OFFSET: usize = std::mem::offset_of!(CameraFrame, pixels);

// No padding anywhere: writing every field initialises every byte of the sample.
const _: () = assert!(
    size_of::<CameraFrame>() == size_of::<Header>() + 4 + 4 + 8 + CAMERA_PIXELS
        && CAMERA_PIXELS_OFFSET == size_of::<Header>() + 16
        && CAMERA_ROW.is_multiple_of(8)
);

/// The bench's camera topic, opened through `rt_core::services` like every other topic.
pub struct CameraTopic;

impl Topic for CameraTopic {
    type Frame = CameraFrame;
    const PATH: &'static str = "camera/image";
    const HISTORY: usize = 1;
    const BUFFER: usize = 2;
    const PUBLISHERS: usize = 1;
    const SUBSCRIBERS: usize = 4;
}

/// A pixel that can be written: a plain byte (the TCP send buffer) or a byte of a loaned,
/// not yet initialised sample.
pub trait Pixel {
    /// Stores `v`.
    fn set(&mut self, v: u8);
}

impl Pixel for u8 {
    #[inline(always)]
    fn set(&mut self, v: u8) {
        *self = v;
    }
}

impl Pixel for MaybeUninit<u8> {
    #[inline(always)]
    fn set(&mut self, v: u8) {
        self.write(v);
    }
}

/// Writes the test pattern of frame `seq` into an image, every pixel once:
/// pixel (x, y) = (x + y + seq) mod 256. Cheap (a vectorised add per 16 or 32 pixels), and
/// different for every frame, so a stale or half-written image fails [`PixelCheck`].
#[inline(never)]
pub fn paint<P: Pixel>(dst: &mut [P], seq: u64) {
    debug_assert_eq!(dst.len(), CAMERA_PIXELS);
    let s = seq as u8;
    for (y, row) in dst.chunks_exact_mut(CAMERA_ROW).enumerate() {
        let base = s.wrapping_add(y as u8);
        for (x, px) in row.iter_mut().enumerate() {
            px.set(base.wrapping_add(x as u8));
        }
    }
}

/// Reads every pixel: the wrapping sum of the image taken as little-endian `u64` words.
#[inline(never)]
pub fn checksum(pixels: &[u8]) -> u64 {
    pixels
        .chunks_exact(8)
        .map(|w| u64::from_le_bytes([w[0], w[1], w[2], w[3], w[4], w[5], w[6], w[7]]))
        .fold(0, u64::wrapping_add)
}

/// The checksum [`paint`] gives for each sequence number (the pattern repeats every 256
/// frames), computed once so that checking a frame costs one lookup after its checksum.
#[derive(Debug, Clone)]
pub struct PixelCheck {
    frame_sum: [u64; 256],
}

impl PixelCheck {
    /// Computes the table: the checksum of a row depends only on its first pixel, and a
    /// frame's is the sum of its rows' (rows start on a word boundary).
    pub fn new() -> Self {
        let mut row_sum = [0u64; 256];
        let mut row = [0u8; CAMERA_ROW];
        for (c, sum) in row_sum.iter_mut().enumerate() {
            for (x, px) in row.iter_mut().enumerate() {
                *px = (c as u8).wrapping_add(x as u8);
            }
            *sum = checksum(&row);
        }
        let mut frame_sum = [0u64; 256];
        for (s, sum) in frame_sum.iter_mut().enumerate() {
            *sum = (0..CAMERA_HEIGHT as usize)
                .map(|y| row_sum[(s + y) % 256])
                .fold(0, u64::wrapping_add);
        }
        Self { frame_sum }
    }

    /// The checksum of the pattern of frame `seq`.
    pub fn expected(&self, seq: u64) -> u64 {
        self.frame_sum[(seq % 256) as usize]
    }

    /// Reads every pixel of `pixels` and compares with the pattern of `seq`; returns the
    /// time the reading took (ns).
    #[inline]
    pub fn verify(&self, pixels: &[u8], seq: u64) -> Result<u64, LinkError> {
        let t0 = now_ns();
        let sum = checksum(pixels);
        let ns = now_ns() - t0;
        if sum == self.expected(seq) {
            Ok(ns)
        } else {
            Err(LinkError::Corrupt)
        }
    }
}

impl Default for PixelCheck {
    fn default() -> Self {
        Self::new()
    }
}

/// Pixel work one side of a link did or was told of, for the share the report prints.
#[derive(Debug, Default, Clone, Copy)]
pub struct WorkMeter {
    total_ns: u64,
    to_report_ns: u64,
}

impl WorkMeter {
    /// This side painted a frame in `ns`.
    pub fn painted(&mut self, ns: u64) {
        self.total_ns += ns;
    }

    /// This side checked a received frame in `own_ns`; its sender reported `peer_ns`.
    pub fn checked(&mut self, own_ns: u64, peer_ns: u64) {
        self.total_ns += own_ns + peer_ns;
        self.to_report_ns = own_ns;
    }

    /// What to report in the next frame sent (this side's check of the last frame).
    pub fn to_report(&mut self) -> u64 {
        std::mem::take(&mut self.to_report_ns)
    }

    /// The pixel work of both sides since the last call (ns).
    pub fn take(&mut self) -> u64 {
        std::mem::take(&mut self.total_ns)
    }
}

/// A frame the ping-pong can send: it carries a sequence number and is written in place.
pub trait PingFrame: Debug + ZeroCopySend + Copy + 'static {
    /// The sequence number carried.
    fn seq(&self) -> u64;
    /// Writes a whole frame carrying `seq` and `report_ns` (see [`WorkMeter::to_report`])
    /// into a loaned sample: afterwards every byte of it is initialised. Returns the time
    /// spent on pixel work (ns).
    fn write(dst: &mut MaybeUninit<Self>, seq: u64, report_ns: u64) -> u64;
    /// Reads the frame in place (every pixel of an image) and checks it; returns the time
    /// this took and the pixel work the sender reported (ns).
    fn check(&self, check: &PixelCheck) -> Result<(u64, u64), LinkError>;
}

impl PingFrame for BaseState {
    fn seq(&self) -> u64 {
        self.header.seq
    }

    fn write(dst: &mut MaybeUninit<Self>, seq: u64, _report_ns: u64) -> u64 {
        dst.write(BaseState {
            header: Header::new(agent::HARNESS, seq, now_ns()),
            ..BaseState::default()
        });
        0
    }

    fn check(&self, _check: &PixelCheck) -> Result<(u64, u64), LinkError> {
        Ok((0, 0))
    }
}

impl PingFrame for CameraFrame {
    fn seq(&self) -> u64 {
        self.header.seq
    }

    /// Paints every pixel in place, as a camera driver writes into the loaned sample (no
    /// image is built elsewhere and copied), then the header fields.
    fn write(dst: &mut MaybeUninit<Self>, seq: u64, report_ns: u64) -> u64 {
        let p = dst.as_mut_ptr();
        let t0 = now_ns();
        // SAFETY: `p` points to a writable, aligned CameraFrame (the loaned sample, borrowed
        // exclusively through `dst`); `addr_of_mut!` projects to its pixel array without
        // forming a reference to uninitialised data, and `[MaybeUninit<u8>; N]` has the
        // layout of `[u8; N]` and asserts nothing about the bytes, so the slice may be
        // formed over memory not yet initialised. It lives only for this call.
        let pixels: &mut [MaybeUninit<u8>; CAMERA_PIXELS] = unsafe {
            &mut *std::ptr::addr_of_mut!((*p).pixels).cast::<[MaybeUninit<u8>; CAMERA_PIXELS]>()
        };
        paint(pixels, seq);
        let ns = now_ns() - t0;
        // SAFETY: as above; the remaining fields are written through raw pointers without
        // reading or forming references to the rest.
        unsafe {
            std::ptr::addr_of_mut!((*p).header).write(Header::new(agent::HARNESS, seq, now_ns()));
            std::ptr::addr_of_mut!((*p).width).write(CAMERA_WIDTH);
            std::ptr::addr_of_mut!((*p).height).write(CAMERA_HEIGHT);
            std::ptr::addr_of_mut!((*p).pixel_ns).write(report_ns + ns);
        }
        ns
    }

    fn check(&self, check: &PixelCheck) -> Result<(u64, u64), LinkError> {
        let own = check.verify(&self.pixels, self.header.seq)?;
        Ok((own, self.pixel_ns))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pattern_checks_and_differs_from_frame_to_frame() {
        let check = PixelCheck::new();
        let mut img = vec![0u8; CAMERA_PIXELS];
        for seq in [0u64, 1, 2, 255, 256, 1_000_001, u64::MAX] {
            paint(&mut img[..], seq);
            assert_eq!(img[0], seq as u8);
            assert_eq!(img[CAMERA_ROW + 3], (seq as u8).wrapping_add(4));
            assert_eq!(checksum(&img), check.expected(seq), "seq {seq}");
            assert!(check.verify(&img, seq).is_ok());
            assert_eq!(check.verify(&img, seq + 1), Err(LinkError::Corrupt));
        }
        // Any one pixel left from an earlier frame is found.
        paint(&mut img[..], 7);
        img[CAMERA_PIXELS - 1] = img[CAMERA_PIXELS - 1].wrapping_sub(1);
        assert_eq!(check.verify(&img, 7), Err(LinkError::Corrupt));
        // Consecutive frames never share a checksum.
        for s in 0..256u64 {
            assert_ne!(check.expected(s), check.expected(s + 1), "{s}");
        }
    }

    #[test]
    fn camera_frame_is_written_whole_in_place() {
        let check = PixelCheck::new();
        let mut f = Box::<CameraFrame>::new_uninit();
        CameraFrame::write(&mut f, 42, 1000);
        // SAFETY: `write` initialised every field and the frame has no padding.
        let f = unsafe { f.assume_init() };
        assert_eq!(
            (f.seq(), f.width, f.height),
            (42, CAMERA_WIDTH, CAMERA_HEIGHT)
        );
        assert!(f.pixel_ns >= 1000);
        let (_, peer) = f.check(&check).unwrap();
        assert_eq!(peer, f.pixel_ns);
    }
}
