//! `camera_ipc` bench: one-way latency of the controller's own `CameraFrame` (rt-core),
//! its image rendered in place into the loaned sample by the sim plant's camera, next to
//! the small `BaseState` frame's, over the same iceoryx2 shared-memory services the
//! processes use (sender and receiver are two threads on two CPUs here, busy-polling).
//!
//! `cargo bench -p benches --bench camera_ipc -- [--quick]`. The one-way latency runs from
//! the stamp written just before `send` to the receiver's first sight of the sample; the
//! render time and the receiver's read of every pixel (the start of PLARA's processing)
//! are reported apart, not in it.

use iceoryx2::prelude::ZeroCopySend;
use rt_core::config::KnowledgeBase;
use rt_core::cycle::now_ns;
use rt_core::frames::{BaseState, CameraFrame, Header, agent};
use rt_core::services::{self, BaseStateTopic, CameraTopic, Topic};
use sim_plant::World;
use sim_plant::camera::{Camera, Capture};
use std::fmt::Debug;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

fn pin(cpu: usize) {
    let _ = core_affinity::set_for_current(core_affinity::CoreId { id: cpu });
}

fn percentiles(mut xs: Vec<u64>) -> [f64; 3] {
    xs.sort_unstable();
    let at = |p: f64| xs[((xs.len() - 1) as f64 * p).round() as usize] as f64 * 1e-3;
    [at(0.5), at(0.99), at(1.0)]
}

/// Receives `n` frames of topic `T` on its own thread, returning (one-way ns, read ns).
fn receiver<T: Topic>(
    robot: String,
    n: usize,
    ready: Arc<AtomicBool>,
    read: fn(&T::Frame) -> u64,
    stamp: fn(&T::Frame) -> u64,
) -> std::thread::JoinHandle<Vec<(u64, u64)>>
where
    T::Frame: Debug + ZeroCopySend + Copy + 'static,
{
    std::thread::spawn(move || {
        pin(1);
        let node = services::node(&format!("camipc-rx-{}", std::process::id())).unwrap();
        let sub = services::subscriber::<T>(&node, &robot).unwrap();
        ready.store(true, Ordering::Release);
        let mut out = Vec::with_capacity(n);
        let mut sink = 0u64;
        let mut last = 0;
        while out.len() < n {
            if let Ok(Some(s)) = sub.receive() {
                let t = now_ns();
                let f = s.payload();
                if stamp(f) == last {
                    continue;
                }
                last = stamp(f);
                let t0 = now_ns();
                sink = sink.wrapping_add(read(f));
                out.push((t - stamp(f), now_ns() - t0));
            }
        }
        std::hint::black_box(sink);
        out
    })
}

fn main() {
    let quick = std::env::args().any(|a| a == "--quick");
    let (n_small, n_cam) = if quick { (2000, 60) } else { (20_000, 300) };
    services::quiet_iceoryx2();
    let kb = KnowledgeBase::embedded();
    let robot = format!("camipc{}", std::process::id());
    let node = services::node(&format!("camipc-tx-{}", std::process::id())).unwrap();
    pin(0);

    // The small frame.
    let ready = Arc::new(AtomicBool::new(false));
    let rx = receiver::<BaseStateTopic>(
        robot.clone(),
        n_small,
        ready.clone(),
        |f| f.x.to_bits(),
        |f| f.header.stamp_ns,
    );
    let publisher = services::publisher::<BaseStateTopic>(&node, &robot).unwrap();
    while !ready.load(Ordering::Acquire) {
        std::thread::yield_now();
    }
    std::thread::sleep(Duration::from_millis(50));
    let mut seq = 0;
    while !rx.is_finished() {
        seq += 1;
        let sample = publisher.loan_uninit().unwrap();
        let sample = sample.write_payload(BaseState {
            header: Header::new(agent::HARNESS, seq, now_ns()),
            ..BaseState::default()
        });
        let _ = sample.send();
        std::thread::sleep(Duration::from_micros(200));
    }
    let small: Vec<u64> = rx.join().unwrap().into_iter().map(|(l, _)| l).collect();

    // The camera frame, rendered in place by the plant's camera.
    let world = World::embedded("table_near").unwrap();
    let mut cam = Camera::new(&kb, &world, 1);
    let ready = Arc::new(AtomicBool::new(false));
    let rx = receiver::<CameraTopic>(
        robot.clone(),
        n_cam,
        ready.clone(),
        |f| f.image().iter().map(|&p| u64::from(p)).sum(),
        |f| f.header.stamp_ns,
    );
    let publisher = services::publisher::<CameraTopic>(&node, &robot).unwrap();
    while !ready.load(Ordering::Acquire) {
        std::thread::yield_now();
    }
    std::thread::sleep(Duration::from_millis(50));
    let mut render = Vec::new();
    let mut seq = 0;
    while !rx.is_finished() {
        seq += 1;
        let mut sample = publisher.loan_uninit().unwrap();
        let t0 = now_ns();
        cam.render_frame(
            sample.payload_mut(),
            Header::new(agent::SIM_PLANT, seq, 0),
            world.start,
            &kb.camera.left_q,
            Capture {
                q: kb.camera.left_q,
                ..Capture::default()
            },
        );
        render.push(now_ns() - t0);
        // SAFETY: render_frame initialised every field and pixel of the frame.
        let mut sample = unsafe { sample.assume_init() };
        sample.payload_mut().header.stamp_ns = now_ns();
        let _ = sample.send();
        std::thread::sleep(Duration::from_millis(2));
    }
    let got = rx.join().unwrap();
    let cam_lat: Vec<u64> = got.iter().map(|(l, _)| *l).collect();
    let cam_read: Vec<u64> = got.iter().map(|(_, r)| *r).collect();

    let line = |name: &str, xs: Vec<u64>| {
        let n = xs.len();
        let [p50, p99, max] = percentiles(xs);
        println!("{name:<44} n {n:>6}  p50 {p50:>9.2} µs  p99 {p99:>9.2} µs  max {max:>9.2} µs");
    };
    println!(
        "camera_ipc: one-way latency over iceoryx2 shared memory (busy-polling receiver, CPU 0 → CPU 1)"
    );
    line(&format!("BaseState ({} B)", size_of::<BaseState>()), small);
    line(
        &format!(
            "CameraFrame ({} B), image written in place",
            size_of::<CameraFrame>()
        ),
        cam_lat,
    );
    line("  (render into the loaned sample, not in it)", render);
    line("  (receiver reads every pixel, not in it)", cam_read);
}
