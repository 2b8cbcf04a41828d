//! The capture path fed through GStreamer (the kernel here has no v4l2loopback, so the
//! V4L2 path cannot be fed): `videotestsrc` for a pattern with known pixels, and an
//! `appsrc` fed with the sim plant's rendered images at chosen capture times, while known
//! arm and base state histories are published on `arm/state` and `base/state`. The
//! frames on `camera/image` are checked pixel for pixel, stamp for stamp, and their joints
//! and base pose against the histories' values at the capture time.

// Joint by joint against the wanted arrays: indices read better than zipped iterators here.
#![allow(clippy::needless_range_loop)]

use camera::capture::Capture;
use camera::gst::GstCapture;
use camera::{CaptureError, CaptureStats};
use gstreamer as gst;
use gstreamer::prelude::ClockExt;
use rt_core::config::KnowledgeBase;
use rt_core::frames::{ARM_JOINTS, ArmState, BaseState, CameraFrame, Header, camera_flag};
use rt_core::odometry::Pose2;
use rt_core::services::{self, ArmStateTopic, BaseStateTopic, CameraTopic};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

fn robot_id(tag: &str) -> String {
    format!("camtest-{}-{tag}", std::process::id())
}

/// The capture loop of `robot` on `source` in a thread, until `stop` or `frames` frames.
/// Returns once the loop has its subscribers (or failed to open): a state published
/// before that would never reach its history, and an image captured then would have no
/// state before it.
fn spawn_capture(
    kb: &KnowledgeBase,
    robot: &str,
    mut source: GstCapture,
    stop: Arc<AtomicBool>,
    frames: u64,
) -> JoinHandle<Result<CaptureStats, camera::RunError>> {
    let (kb, robot) = (kb.clone(), robot.to_owned());
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let handle = std::thread::spawn(move || {
        let opened = Capture::open(&kb, &robot);
        let _ = ready_tx.send(());
        opened?.run(&mut source, &stop, Some(frames))
    });
    let _ = ready_rx.recv_timeout(Duration::from_secs(20));
    handle
}

/// Waits up to `timeout` for a frame on `sub` that `pred` accepts; its copy.
fn next_frame(
    sub: &services::Sub<CameraFrame>,
    timeout: Duration,
    pred: impl Fn(&CameraFrame) -> bool,
) -> Option<Box<CameraFrame>> {
    let end = Instant::now() + timeout;
    while Instant::now() < end {
        while let Ok(Some(s)) = sub.receive() {
            if pred(s.payload()) {
                let mut b = Box::<CameraFrame>::new_uninit();
                b.write(*s.payload());
                // SAFETY: just written whole.
                return Some(unsafe { b.assume_init() });
            }
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    None
}

#[test]
fn videotestsrc_checkers_arrive_pixel_for_pixel_with_live_stamps() {
    let kb = KnowledgeBase::embedded();
    let robot = robot_id("checkers");
    let node = services::node(&format!("{robot}-test")).unwrap();
    let sub = services::subscriber::<CameraTopic>(&node, &robot).unwrap();
    let t_open = rt_core::cycle::now_ns();
    let source = GstCapture::open(
        "videotestsrc is-live=true pattern=checkers-8 ! video/x-raw,framerate=10/1",
        kb.camera.width,
        kb.camera.height,
        None,
        None,
        Duration::from_secs(20),
    )
    .expect("videotestsrc starts");
    let stop = Arc::new(AtomicBool::new(false));
    let h = spawn_capture(&kb, &robot, source, stop.clone(), 5);
    let mut stamps = Vec::new();
    for _ in 0..5 {
        let f = next_frame(&sub, Duration::from_secs(20), |_| true).expect("a frame");
        let received = rt_core::cycle::now_ns();
        assert_eq!((f.width, f.height), (kb.camera.width, kb.camera.height));
        // checkers-8: 8×8 blocks of red and green, made grey by BT.601 (limited range):
        // Y = 16 + 219·(0.299 R + 0.587 G + 0.114 B): red 81, green 145.
        let (red, green) = (
            (16.0 + 219.0 * 0.299_f64).round() as u8,
            (16.0 + 219.0 * 0.587_f64).round() as u8,
        );
        let w = f.width as usize;
        for (i, &p) in f.image().iter().enumerate() {
            let (u, v) = (i % w, i / w);
            let want = if (u / 8 + v / 8) % 2 == 0 { red } else { green };
            assert_eq!(p, want, "pixel ({u}, {v})");
        }
        assert!(f.pixels[w * f.height as usize..].iter().all(|&b| b == 0));
        let t = f.header.stamp_ns;
        assert!(
            t >= t_open && t <= received,
            "stamp {t} outside [{t_open}, {received}]"
        );
        // No loop publishes states here: the pose is unknown, and says so.
        assert_ne!(f.flags & camera_flag::STATE_UNKNOWN, 0);
        assert!(f.q.iter().chain(&f.base_pose).all(|x| x.is_nan()));
        stamps.push(t);
    }
    for w in stamps.windows(2) {
        let dt = w[1] as f64 - w[0] as f64;
        assert!(
            (dt - 100e6).abs() < 1e6,
            "a live 10 frames/s source's stamps are 100 ms apart: {:.3} ms",
            dt * 1e-6
        );
    }
    let stats = h.join().unwrap().expect("the capture ran");
    eprintln!("{}", stats.line());
    assert_eq!(stats.frames, 5);
}

/// Joints and base pose linear in time, so that any two states bracketing a capture
/// give the same interpolated value (states the loop misses under load change nothing).
fn q_at(t_ns: u64, t0: u64) -> [f64; ARM_JOINTS] {
    let s = (t_ns - t0) as f64 * 1e-9;
    std::array::from_fn(|k| 0.1 * k as f64 - 0.3 + 0.02 * (k as f64 + 1.0) * s)
}

fn pose_at(t_ns: u64, t0: u64) -> [f64; 3] {
    let s = (t_ns - t0) as f64 * 1e-9;
    [1.0 + 0.05 * s, -0.5 + 0.03 * s, 0.2 + 0.01 * s]
}

/// Publishes OLARA's and OLMRA's states (every 2 ms and 5 ms of stamps, stamped on the
/// clock) until `stop`; the joints and pose follow `q_at` and `pose_at`, at rest by their
/// velocities (so no frame is flagged moving).
fn spawn_loops(robot: &str, t0: u64, stop: Arc<AtomicBool>) -> JoinHandle<()> {
    let robot = robot.to_owned();
    std::thread::spawn(move || {
        let node = services::node(&format!("{robot}-loops")).unwrap();
        let arm = services::publisher::<ArmStateTopic>(&node, &robot).unwrap();
        let base = services::publisher::<BaseStateTopic>(&node, &robot).unwrap();
        let (mut next_arm, mut next_base, mut seq) = (t0, t0, 0);
        while !stop.load(Ordering::Relaxed) {
            let now = rt_core::cycle::now_ns();
            while next_arm <= now {
                seq += 1;
                let s = ArmState {
                    header: Header::new(5, seq, next_arm),
                    q: q_at(next_arm, t0),
                    ..ArmState::default()
                };
                services::publish(&arm, s).unwrap();
                next_arm += 2_000_000;
            }
            while next_base <= now {
                seq += 1;
                let p = pose_at(next_base, t0);
                let s = BaseState {
                    header: Header::new(4, seq, next_base),
                    x: p[0],
                    y: p[1],
                    theta: p[2],
                    ..BaseState::default()
                };
                services::publish(&base, s).unwrap();
                next_base += 5_000_000;
            }
            std::thread::sleep(Duration::from_micros(500));
        }
    })
}

#[test]
fn plant_images_through_appsrc_keep_pixels_stamps_and_the_interpolated_state() {
    let kb = KnowledgeBase::embedded();
    let robot = robot_id("appsrc");
    let node = services::node(&format!("{robot}-test")).unwrap();
    let sub = services::subscriber::<CameraTopic>(&node, &robot).unwrap();
    let world = sim_plant::World::resolve("table_near").unwrap();
    let mut renderer = sim_plant::camera::Camera::new(&kb, &world, 1);
    renderer.set_noise(3.0);
    let (w, h) = (kb.camera.width, kb.camera.height);
    let source = GstCapture::open(
        &format!(
            "appsrc name=plant is-live=true format=time caps=video/x-raw,format=GRAY8,width={w},height={h},framerate=0/1"
        ),
        w,
        h,
        None,
        None,
        Duration::from_secs(20),
    )
    .expect("appsrc pipeline starts");
    let feed = source.feed("plant").expect("the appsrc");
    let t0 = rt_core::cycle::now_ns();
    let stop = Arc::new(AtomicBool::new(false));
    let loops = spawn_loops(&robot, t0, stop.clone());
    const N: u64 = 6;
    let cap = spawn_capture(&kb, &robot, source, stop.clone(), N);
    let start = Pose2 {
        x: world.start.x,
        y: world.start.y,
        theta: world.start.theta,
    };
    for k in 0..N {
        // A view of the table (Left, Right and between) rendered at the true state...
        let mut q = if k % 2 == 0 {
            kb.camera.left_q
        } else {
            kb.camera.right_q
        };
        q[0] += 0.01 * k as f64;
        let mut image = vec![0u8; (w * h) as usize];
        renderer.render(start, &q, &mut image);
        // ...captured 20 ms ago, a time between two states of each loop (not on one).
        std::thread::sleep(Duration::from_millis(60));
        let t_capture = rt_core::cycle::now_ns() - 20_000_000 + 777;
        feed.push(image.clone(), t_capture)
            .expect("appsrc takes the image");
        let f = next_frame(&sub, Duration::from_secs(20), |f| {
            f.header.stamp_ns == t_capture
        })
        .unwrap_or_else(|| panic!("frame {k} stamped {t_capture}"));
        assert_eq!(f.image(), &image[..], "frame {k}: pixels as rendered");
        assert_eq!(f.flags, 0, "frame {k}: at rest, state known");
        let (want_q, want_pose) = (q_at(t_capture, t0), pose_at(t_capture, t0));
        for j in 0..ARM_JOINTS {
            assert!(
                (f.q[j] - want_q[j]).abs() < 1e-9,
                "frame {k}: q{} {} vs {}",
                j + 1,
                f.q[j],
                want_q[j]
            );
        }
        for j in 0..3 {
            assert!(
                (f.base_pose[j] - want_pose[j]).abs() < 1e-9,
                "frame {k}: pose[{j}] {} vs {}",
                f.base_pose[j],
                want_pose[j]
            );
        }
        assert_eq!(f.header.seq, k + 1);
    }
    let stats = cap.join().unwrap().expect("the capture ran");
    stop.store(true, Ordering::Relaxed);
    loops.join().unwrap();
    eprintln!("{}", stats.line());
    assert_eq!(stats.frames, N);
    assert_eq!(stats.unknown_state, 0);
}

#[test]
fn a_wrong_size_or_format_is_refused_naming_what_the_source_offers() {
    let kb = KnowledgeBase::embedded();
    let (w, h) = (kb.camera.width, kb.camera.height);
    let e = GstCapture::open(
        "videotestsrc ! video/x-raw,width=320,height=240",
        w,
        h,
        None,
        None,
        Duration::from_secs(20),
    )
    .err()
    .expect("320×240 refused");
    eprintln!("{e}");
    assert!(matches!(e, CaptureError::Format(_)), "{e}");
    assert!(e.to_string().contains("640×480"), "{e}");
    let e = GstCapture::open(
        "videotestsrc ! jpegenc",
        w,
        h,
        None,
        None,
        Duration::from_secs(20),
    )
    .err()
    .expect("JPEG refused");
    eprintln!("{e}");
    assert!(matches!(e, CaptureError::Format(_)), "{e}");
    assert!(e.to_string().contains("image/jpeg"), "{e}");
    let e = GstCapture::open("nosuchsrc", w, h, None, None, Duration::from_secs(20))
        .err()
        .expect("an unknown element refused");
    assert!(matches!(e, CaptureError::Open(_)), "{e}");
    // A gain the source has no setting for is refused, not ignored.
    let e = GstCapture::open(
        "videotestsrc",
        w,
        h,
        None,
        Some(4.0),
        Duration::from_secs(20),
    )
    .err()
    .expect("gain on videotestsrc refused");
    assert!(matches!(e, CaptureError::Setting(_)), "{e}");
}

#[test]
fn the_pipeline_clock_is_clock_monotonic() {
    camera::gst::init().unwrap();
    let clock = gst::SystemClock::obtain();
    let a = rt_core::cycle::now_ns();
    let g = clock.time().nseconds();
    let b = rt_core::cycle::now_ns();
    assert!(a <= g && g <= b, "{a} {g} {b}");
}
