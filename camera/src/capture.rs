//! The capture loop: each image from a [`Source`] written in place into a loaned
//! `camera/image` sample, with its capture time and the joints and base pose of that time
//! from the [`StateHistory`] of `arm/state` and `base/state`, then sent.
//!
//! One thread does it all: it drains the loops' states whenever it waits for an image
//! (every [`POLL`] at most, so the states' subscriber queues never overflow), and before
//! writing a frame it waits up to [`STATE_WAIT`] for a state of each loop stamped after
//! the capture, so the pose is interpolated, never extrapolated. This process is not a
//! realtime loop: it allocates only at start, and its work per frame is one pass over the
//! pixels.

use crate::history::{StateAt, StateHistory};
use crate::pixels::{ConvertError, RawImage};
use crate::source::{CaptureError, Source};
use rt_core::config::KnowledgeBase;
use rt_core::frames::{ArmState, BaseState, CAMERA_MAX_PIXELS, CameraFrame, Header, agent};
use rt_core::services::{
    self, ArmStateTopic, BaseStateTopic, CameraTopic, Ipc, Pub, ServiceError, Sub,
};
use std::mem::MaybeUninit;
use std::ptr::addr_of_mut;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use thiserror::Error;

/// Longest wait for an image before the loop drains the states again.
pub const POLL: Duration = Duration::from_millis(2);
/// Longest wait for states stamped after a capture (OLMRA's period is 5 ms).
pub const STATE_WAIT: Duration = Duration::from_millis(30);
/// Sender id of the camera process's frames (the agent table has no camera: the frames
/// are the console's side of the robot, as the plant's are the plant's).
pub const CAMERA_SENDER: u32 = agent::CONSOLE;

/// Why the capture loop stopped.
#[derive(Debug, Error)]
pub enum RunError {
    /// An iceoryx2 service or port could not be opened.
    #[error(transparent)]
    Service(#[from] ServiceError),
    /// The camera failed.
    #[error(transparent)]
    Capture(#[from] CaptureError),
    /// An image of the wrong size or a broken buffer (the first one is fatal: the camera
    /// is not what the knowledge base says).
    #[error("image refused: {0}")]
    Image(#[from] ConvertError),
}

/// Writes one [`CameraFrame`] into a loaned (uninitialised) sample: the header, the state
/// at capture and the image, grey levels written straight into the sample's pixels; the
/// pixels past the image are zeroed.
pub fn write_frame(
    frame: &mut MaybeUninit<CameraFrame>,
    header: Header,
    state: &StateAt,
    image: &RawImage<'_>,
) {
    let (w, h) = (image.width, image.height);
    let p = frame.as_mut_ptr();
    // SAFETY: `p` points to memory valid for a whole `CameraFrame` (the sample), which we
    // only write: each field through `addr_of_mut!` without reading it, and the pixel array
    // as a slice of `MaybeUninit<u8>` (the layout of `[u8; N]`), whose first w × h bytes
    // `write_grey` writes and the loop the rest (w × h ≤ CAMERA_MAX_PIXELS: the caller
    // checked the image against the knowledge base's size, which the config keeps within
    // the frame). Afterwards every byte of every field is initialised.
    unsafe {
        addr_of_mut!((*p).header).write(header);
        addr_of_mut!((*p).q).write(state.q);
        addr_of_mut!((*p).base_pose).write(state.base_pose);
        addr_of_mut!((*p).width).write(w as u32);
        addr_of_mut!((*p).height).write(h as u32);
        addr_of_mut!((*p).flags).write(state.flags);
        addr_of_mut!((*p)._reserved).write(0);
        let px = std::slice::from_raw_parts_mut(
            addr_of_mut!((*p).pixels).cast::<MaybeUninit<u8>>(),
            CAMERA_MAX_PIXELS,
        );
        image.write_grey(&mut px[..w * h]);
        for b in &mut px[w * h..] {
            b.write(0);
        }
    }
}

/// Figures of a capture run.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CaptureStats {
    /// Frames sent.
    pub frames: u64,
    /// Frames sent with STATE_UNKNOWN.
    pub unknown_state: u64,
    /// Loans that failed (no frame sent).
    pub loan_failures: u64,
    /// Capture time → sent (ns), per frame, newest last (at most [`MAX_KEPT`]): the
    /// frame's age when it goes out, the source's own delay included.
    pub latency_ns: Vec<u64>,
    /// The image in hand (returned by the source) → sent (ns), per frame: this loop's own
    /// share of the latency (the wait for the loops' states, the copy into the loan).
    pub in_hand_ns: Vec<u64>,
    /// CPU time of the process over the run's wall time (1.0 = one whole core).
    pub cpu_share: f64,
}

/// Latencies kept for the figures.
pub const MAX_KEPT: usize = 100_000;

impl CaptureStats {
    /// The `p`-quantile (0..=1) of the latencies (ns); 0 with none.
    pub fn latency_quantile(&self, p: f64) -> u64 {
        quantile(&self.latency_ns, p)
    }

    /// The `p`-quantile (0..=1) of the in-hand → sent times (ns); 0 with none.
    pub fn in_hand_quantile(&self, p: f64) -> u64 {
        quantile(&self.in_hand_ns, p)
    }

    /// One line: frames, latency p50/p99/max, this loop's share, CPU share.
    pub fn line(&self) -> String {
        let ms = |ns: u64| ns as f64 * 1e-6;
        format!(
            "camera: {} frames ({} without a known state, {} loans failed), capture→publish p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms (in hand→publish p50 {:.2} ms, p99 {:.2} ms), CPU {:.1} % of a core",
            self.frames,
            self.unknown_state,
            self.loan_failures,
            ms(self.latency_quantile(0.5)),
            ms(self.latency_quantile(0.99)),
            ms(self.latency_quantile(1.0)),
            ms(self.in_hand_quantile(0.5)),
            ms(self.in_hand_quantile(0.99)),
            self.cpu_share * 100.0
        )
    }
}

fn quantile(v: &[u64], p: f64) -> u64 {
    let mut v = v.to_vec();
    v.sort_unstable();
    if v.is_empty() {
        return 0;
    }
    v[((v.len() - 1) as f64 * p).round() as usize]
}

/// This process's user + system CPU time (s).
pub fn process_cpu_s() -> f64 {
    let mut u = MaybeUninit::<libc::rusage>::zeroed();
    // SAFETY: getrusage writes a whole `rusage` into the pointer it is given, which points
    // to one; RUSAGE_SELF is valid.
    let ok = unsafe { libc::getrusage(libc::RUSAGE_SELF, u.as_mut_ptr()) } == 0;
    if !ok {
        return 0.0;
    }
    // SAFETY: getrusage succeeded and initialised it (and zeroed memory is a valid rusage).
    let u = unsafe { u.assume_init() };
    let tv = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    tv(u.ru_utime) + tv(u.ru_stime)
}

/// The camera's ports and the state history.
pub struct Capture {
    publisher: Pub<CameraFrame>,
    arm: Sub<ArmState>,
    base: Sub<BaseState>,
    history: StateHistory,
    width: usize,
    height: usize,
    seq: u64,
    // The node must outlive its ports: dropped last.
    _node: iceoryx2::node::Node<Ipc>,
}

impl Capture {
    /// Opens `camera/image` (publisher), `arm/state` and `base/state` (subscribers) of
    /// `robot`, for images of the knowledge base's size.
    pub fn open(kb: &KnowledgeBase, robot: &str) -> Result<Self, RunError> {
        let node = services::node(&format!("camera-{robot}"))?;
        Ok(Self {
            publisher: services::publisher::<CameraTopic>(&node, robot)?,
            arm: services::subscriber::<ArmStateTopic>(&node, robot)?,
            base: services::subscriber::<BaseStateTopic>(&node, robot)?,
            history: StateHistory::new(),
            width: kb.camera.width as usize,
            height: kb.camera.height as usize,
            seq: 0,
            _node: node,
        })
    }

    /// Takes every state waiting on `arm/state` and `base/state` into the history.
    pub fn drain_states(&mut self) {
        while let Ok(Some(s)) = self.arm.receive() {
            self.history.push_arm(s.payload());
        }
        while let Ok(Some(s)) = self.base.receive() {
            self.history.push_base(s.payload());
        }
    }

    /// Runs until `stop` is set, the source fails, or `max_frames` were sent.
    pub fn run(
        &mut self,
        source: &mut dyn Source,
        stop: &AtomicBool,
        max_frames: Option<u64>,
    ) -> Result<CaptureStats, RunError> {
        let (cpu0, wall0) = (process_cpu_s(), Instant::now());
        let mut stats = CaptureStats::default();
        let result = loop {
            if stop.load(Ordering::Relaxed) || max_frames.is_some_and(|n| stats.frames >= n) {
                break Ok(());
            }
            self.drain_states();
            let captured = match source.next_image(POLL) {
                Ok(Some(c)) => c,
                Ok(None) => continue,
                Err(e) => break Err(RunError::from(e)),
            };
            if let Err(e) = captured.image.check(self.width, self.height) {
                break Err(e.into());
            }
            let t = captured.stamp_ns;
            let in_hand = rt_core::cycle::now_ns();
            let waited = Instant::now();
            while !self.history.covers(t) && waited.elapsed() < STATE_WAIT {
                std::thread::sleep(Duration::from_micros(500));
                self.drain_states();
            }
            let state = self.history.at(t);
            match self.publisher.loan_uninit() {
                Ok(mut sample) => {
                    self.seq += 1;
                    let header = Header::new(CAMERA_SENDER, self.seq, t);
                    write_frame(sample.payload_mut(), header, &state, &captured.image);
                    // SAFETY: write_frame wrote every field and every pixel of the frame.
                    let sample = unsafe { sample.assume_init() };
                    if sample.send().is_ok() {
                        let now = rt_core::cycle::now_ns();
                        stats.frames += 1;
                        if state.flags & rt_core::frames::camera_flag::STATE_UNKNOWN != 0 {
                            stats.unknown_state += 1;
                        }
                        if stats.latency_ns.len() < MAX_KEPT {
                            stats.latency_ns.push(now.saturating_sub(t));
                            stats.in_hand_ns.push(now.saturating_sub(in_hand));
                        }
                    }
                }
                Err(e) => {
                    stats.loan_failures += 1;
                    tracing::warn!("camera: cannot loan a frame: {e:?}");
                }
            }
        };
        let wall = wall0.elapsed().as_secs_f64();
        stats.cpu_share = if wall > 0.0 {
            (process_cpu_s() - cpu0) / wall
        } else {
            0.0
        };
        result.map(|()| stats)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pixels::PixelFormat;
    use rt_core::frames::camera_flag;

    #[test]
    fn a_frame_is_written_whole_into_an_uninitialised_sample() {
        let data: Vec<u8> = (0..64 * 32).map(|i| (i % 251) as u8).collect();
        let img = RawImage {
            data: &data,
            format: PixelFormat::Grey,
            width: 64,
            height: 32,
            stride: 64,
        };
        let state = StateAt {
            q: [0.1, 0.2, 0.3, 0.4, 0.5, 0.6],
            base_pose: [1.0, 2.0, 0.5],
            flags: camera_flag::ARM_MOVING,
        };
        let mut frame = Box::<CameraFrame>::new_uninit();
        // Garbage where the frame goes: every byte must be overwritten.
        // SAFETY: writing bytes into uninitialised memory of the right size.
        unsafe {
            std::ptr::write_bytes(
                frame.as_mut_ptr().cast::<u8>(),
                0xAB,
                size_of::<CameraFrame>(),
            )
        };
        write_frame(&mut frame, Header::new(8, 3, 12345), &state, &img);
        // SAFETY: write_frame initialised every field.
        let frame = unsafe { frame.assume_init() };
        assert_eq!(frame.header, Header::new(8, 3, 12345));
        assert_eq!(frame.q, state.q);
        assert_eq!(frame.base_pose, state.base_pose);
        assert_eq!((frame.width, frame.height), (64, 32));
        assert_eq!(frame.flags, camera_flag::ARM_MOVING);
        assert_eq!(frame._reserved, 0);
        assert_eq!(frame.image(), &data[..]);
        assert!(frame.pixels[64 * 32..].iter().all(|&b| b == 0));
    }
}
