//! The floor under every camera case: the same ping-pong with the same pixel work (paint
//! every pixel, read and check every pixel before answering) between two threads of this
//! process on the ping and pong CPUs, handing the images over through two plain buffers
//! and an atomic sequence number. No transport at all: what is left is the pixel work and
//! moving 307,200 bytes between the two CPUs' caches each way, which any transport pays.

use super::frames::{CAMERA_PIXELS, WorkMeter, paint, verify};
use super::{Budget, Cpus, Link, LinkError, PingStats, Recorder, pin, ping, pong};
use rt_core::cycle::now_ns;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};

/// Its name in the tables, the JSON (`baselines.<name>`) and the comparisons.
pub const THREADS_CAMERA: &str = "threads_camera";

/// One direction: the image with what travels beside it, and the sequence number posted
/// once it is written (the hand-over; the lock is never contended).
struct Slot {
    image: Mutex<Image>,
    posted: AtomicU64,
}

struct Image {
    seq: u64,
    pixel_ns: u64,
    pixels: Vec<u8>,
}

impl Slot {
    fn new() -> Self {
        Self {
            image: Mutex::new(Image {
                seq: 0,
                pixel_ns: 0,
                pixels: vec![0; CAMERA_PIXELS],
            }),
            // Nothing posted yet: 0 is a sequence number the ping side may send.
            posted: AtomicU64::new(NOTHING),
        }
    }
}

/// One thread's end: it writes `tx` and reads `rx`.
struct ThreadLink<'a> {
    tx: &'a Slot,
    rx: &'a Slot,
    meter: WorkMeter,
    /// The last sequence number received: a posted image is taken once, as from a queue.
    taken: Option<u64>,
}

impl ThreadLink<'_> {
    /// The sequence number of an image posted and not yet taken.
    fn fresh(&self) -> Option<u64> {
        match self.rx.posted.load(Ordering::Acquire) {
            x if x == NOTHING || Some(x) == self.taken => None,
            x => Some(x),
        }
    }
}

/// `posted` before the first image (a sequence number never sent).
const NOTHING: u64 = u64::MAX - 1;

impl Link for ThreadLink<'_> {
    fn needs_handshake(&self) -> bool {
        false
    }

    fn send(&mut self, seq: u64) -> Result<(), LinkError> {
        {
            let mut img = self.tx.image.lock().map_err(|_| LinkError::Send)?;
            let t0 = now_ns();
            paint(&mut img.pixels[..], seq);
            let ns = now_ns() - t0;
            self.meter.painted(ns);
            img.seq = seq;
            img.pixel_ns = self.meter.to_report() + ns;
        }
        self.tx.posted.store(seq, Ordering::Release);
        Ok(())
    }

    fn recv(&mut self, min: u64, timeout_ns: u64) -> Result<u64, LinkError> {
        let deadline = now_ns() + timeout_ns;
        let mut spins = 0u32;
        while self.fresh().is_none_or(|s| s < min) {
            std::hint::spin_loop();
            spins = spins.wrapping_add(1);
            if spins.is_multiple_of(4096) && now_ns() > deadline {
                return Err(LinkError::Timeout);
            }
        }
        let img = self.rx.image.lock().map_err(|_| LinkError::Receive)?;
        let own = verify(&img.pixels, img.seq)?;
        self.meter.checked(own, img.pixel_ns);
        self.taken = Some(img.seq);
        Ok(img.seq)
    }

    fn take_work_ns(&mut self) -> u64 {
        self.meter.take()
    }
}

/// Runs the ping-pong between this thread (pinned to `cpus.ping`) and a second one
/// (pinned to `cpus.pong`), recording into `rec`; returns the totals.
pub fn measure(budget: &Budget, cpus: Cpus, rec: &Recorder) -> Result<PingStats, String> {
    let (to_pong, to_ping) = (Slot::new(), Slot::new());
    let link = |tx, rx| ThreadLink {
        tx,
        rx,
        meter: WorkMeter::default(),
        taken: None,
    };
    std::thread::scope(|s| {
        let mut pong_link = link(&to_ping, &to_pong);
        let answering = s.spawn(move || {
            pin(cpus.pong);
            pong(&mut pong_link)
        });
        pin(cpus.ping);
        let mut ping_link = link(&to_pong, &to_ping);
        let r = ping(&mut ping_link, budget, rec).map_err(|e| e.to_string());
        let p = answering
            .join()
            .map_err(|_| "the pong thread panicked".to_owned())?
            .map_err(|e| format!("pong thread: {e}"));
        let stats = r?;
        p?;
        Ok(stats)
    })
}
