//! The frames the IPC bench sends: the controller's base state frame, and a bench-local
//! camera frame (rt-core has none yet) with its topic, both written in place into loaned
//! samples.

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
    /// Row-major 8-bit pixels.
    pub pixels: [u8; CAMERA_PIXELS],
}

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

/// A frame the ping-pong can send: it carries a sequence number and is written in place.
pub trait PingFrame: Debug + ZeroCopySend + Copy + 'static {
    /// The sequence number carried.
    fn seq(&self) -> u64;
    /// Writes a frame carrying `seq` into a loaned sample; afterwards the sample is
    /// initialised.
    fn write(dst: &mut MaybeUninit<Self>, seq: u64);
}

impl PingFrame for BaseState {
    fn seq(&self) -> u64 {
        self.header.seq
    }

    fn write(dst: &mut MaybeUninit<Self>, seq: u64) {
        dst.write(BaseState {
            header: Header::new(agent::HARNESS, seq, now_ns()),
            ..BaseState::default()
        });
    }
}

impl PingFrame for CameraFrame {
    fn seq(&self) -> u64 {
        self.header.seq
    }

    /// Writes the header and the image size. The pixels are the camera's to write, in
    /// place, as a driver would: the transport never touches them.
    fn write(dst: &mut MaybeUninit<Self>, seq: u64) {
        let p = dst.as_mut_ptr();
        // SAFETY: `p` points to a writable, aligned CameraFrame (the loaned sample); the
        // fields are written through raw pointers without reading or forming references
        // to the rest.
        unsafe {
            std::ptr::addr_of_mut!((*p).header).write(Header::new(agent::HARNESS, seq, now_ns()));
            std::ptr::addr_of_mut!((*p).width).write(CAMERA_WIDTH);
            std::ptr::addr_of_mut!((*p).height).write(CAMERA_HEIGHT);
        }
        // The pixel bytes are left as they are: the sample lives in an iceoryx2 data
        // segment, shared memory that the kernel handed out zero-filled and earlier frames
        // wrote, so every byte of it holds a value (see the SAFETY note where the sample is
        // declared initialised).
    }
}
