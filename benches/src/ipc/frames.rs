//! The frames the IPC bench sends: the controller's base state frame, and a bench-local
//! camera frame (rt-core has none yet) with its topic, both written in place into loaned
//! samples. The camera frame is written whole: every pixel gets the test pattern of its
//! sequence number ([`paint`]), and the receiver reads every pixel ([`checksum`]) and checks
//! it against the pattern ([`verify`]) before it answers.

use super::LinkError;
use iceoryx2::prelude::ZeroCopySend;
use rt_core::cycle::now_ns;
use rt_core::frames::{BaseState, Header, agent};
use rt_core::services::{Ports, Topic};
use std::fmt::Debug;
use std::mem::MaybeUninit;

/// Image width (pixels).
pub const CAMERA_WIDTH: u32 = 640;
/// Image height (pixels).
pub const CAMERA_HEIGHT: u32 = 480;
/// Bytes of 8-bit pixels in one image.
pub const CAMERA_PIXELS: usize = (CAMERA_WIDTH * CAMERA_HEIGHT) as usize;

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
        && CAMERA_PIXELS.is_multiple_of(8)
);

/// The bench's camera topic, opened through `rt_core::services` like every other topic.
pub struct CameraTopic;

impl Topic for CameraTopic {
    type Frame = CameraFrame;
    const PATH: &'static str = "camera/image";
    const HISTORY: usize = 1;
    const BUFFER: usize = 2;
    const PUBLISHERS: Ports = Ports::Fixed(1);
    const SUBSCRIBERS: Ports = Ports::Fixed(4);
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

/// Odd multiplier that spreads sequence numbers over the 64-bit words of the pattern.
const SEQ_MUL: u64 = 0x9E37_79B9_7F4A_7C15;

/// Writes the test pattern of frame `seq` into an image, every pixel once: the `w`-th
/// group of 8 pixels holds the little-endian word `seq·K + w` (wrapping; `K` odd). Cheap (a
/// vectorised add per 16 pixels, like a `memset`), different in every pixel group from
/// one frame to the next, and with a checksum known in closed form ([`expected_checksum`]).
#[inline(never)]
pub fn paint<P: Pixel>(dst: &mut [P], seq: u64) {
    debug_assert!(dst.len().is_multiple_of(8));
    let base = seq.wrapping_mul(SEQ_MUL);
    for (w, group) in dst.chunks_exact_mut(8).enumerate() {
        let word = base.wrapping_add(w as u64).to_le_bytes();
        for (px, b) in group.iter_mut().zip(word) {
            px.set(b);
        }
    }
}

/// Reads every pixel: the wrapping sum of the image taken as little-endian `u64` words
/// (a tail of fewer than 8 bytes is left out; images are whole words). Eight independent
/// sums over 64-byte blocks keep the adds off the critical path.
#[inline(never)]
pub fn checksum(pixels: &[u8]) -> u64 {
    let word = |w: &[u8]| u64::from_le_bytes([w[0], w[1], w[2], w[3], w[4], w[5], w[6], w[7]]);
    let mut lanes = [0u64; 8];
    let blocks = pixels.chunks_exact(64);
    let tail = blocks.remainder();
    for b in blocks {
        for (lane, w) in lanes.iter_mut().zip(b.chunks_exact(8)) {
            *lane = lane.wrapping_add(word(w));
        }
    }
    tail.chunks_exact(8)
        .map(word)
        .chain(lanes)
        .fold(0, u64::wrapping_add)
}

/// The checksum of a camera image painted for `seq`: with n = 38,400 words,
/// n·seq·K + n(n−1)/2 (wrapping). Any k < 2^55 groups of pixels left from frame `s'` change
/// it by k·(s − s')·K ≠ 0 (mod 2^64) for s − s' < 2^55: a stale or partly written image is
/// always found.
pub fn expected_checksum(seq: u64) -> u64 {
    const WORDS: u64 = (CAMERA_PIXELS / 8) as u64;
    WORDS
        .wrapping_mul(seq.wrapping_mul(SEQ_MUL))
        .wrapping_add(WORDS * (WORDS - 1) / 2)
}

/// Reads every pixel of a camera image and compares with the pattern of `seq`; returns
/// the time the reading took (ns), [`LinkError::Corrupt`] when it does not match.
#[inline]
pub fn verify(pixels: &[u8], seq: u64) -> Result<u64, LinkError> {
    let t0 = now_ns();
    let sum = checksum(pixels);
    let ns = now_ns() - t0;
    if pixels.len() == CAMERA_PIXELS && sum == expected_checksum(seq) {
        Ok(ns)
    } else {
        Err(LinkError::Corrupt)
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
    fn check(&self) -> Result<(u64, u64), LinkError>;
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

    fn check(&self) -> Result<(u64, u64), LinkError> {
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

    fn check(&self) -> Result<(u64, u64), LinkError> {
        let own = verify(&self.pixels, self.header.seq)?;
        Ok((own, self.pixel_ns))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pattern_checks_and_finds_stale_pixels() {
        let mut img = vec![0u8; CAMERA_PIXELS];
        for seq in [0u64, 1, 2, 255, 256, 1_000_001, u64::MAX] {
            paint(&mut img[..], seq);
            assert_eq!(img[..8], seq.wrapping_mul(SEQ_MUL).to_le_bytes());
            assert_eq!(checksum(&img), expected_checksum(seq), "seq {seq}");
            assert!(verify(&img, seq).is_ok());
            assert_eq!(verify(&img, seq.wrapping_add(1)), Err(LinkError::Corrupt));
        }
        // Any pixels left from the previous frame are found: one, one group, half.
        let mut old = vec![0u8; CAMERA_PIXELS];
        paint(&mut old[..], 6);
        for stale in [1, 8, CAMERA_PIXELS / 2, CAMERA_PIXELS - 1] {
            paint(&mut img[..], 7);
            img[..stale].copy_from_slice(&old[..stale]);
            assert_eq!(verify(&img, 7), Err(LinkError::Corrupt), "{stale} stale");
        }
        // No two of many consecutive frames share a checksum.
        let mut sums: Vec<u64> = (0..100_000).map(expected_checksum).collect();
        sums.sort_unstable();
        sums.dedup();
        assert_eq!(sums.len(), 100_000);
        // The sum does not depend on how the words are grouped.
        let plain = |b: &[u8]| {
            b.chunks_exact(8)
                .map(|w| u64::from_le_bytes(w.try_into().unwrap()))
                .fold(0u64, u64::wrapping_add)
        };
        for len in [0, 8, 64, 72, 640, 1000, CAMERA_PIXELS] {
            assert_eq!(checksum(&img[..len]), plain(&img[..len]), "{len}");
        }
    }

    #[test]
    fn camera_frame_is_written_whole_in_place() {
        let mut f = Box::<CameraFrame>::new_uninit();
        CameraFrame::write(&mut f, 42, 1000);
        // SAFETY: `write` initialised every field and the frame has no padding.
        let f = unsafe { f.assume_init() };
        assert_eq!(
            (f.seq(), f.width, f.height),
            (42, CAMERA_WIDTH, CAMERA_HEIGHT)
        );
        assert!(f.pixel_ns >= 1000);
        let (_, peer) = f.check().unwrap();
        assert_eq!(peer, f.pixel_ns);
    }
}
