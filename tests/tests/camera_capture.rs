//! LOCATE (paper §7.2, the vision part of Fig. 9) with the image coming through the robot's
//! own capture path instead of the plant: the sim plant runs with its camera off, the
//! test renders what the camera sees from the plant's ground truth (sim-plant's renderer)
//! and feeds it into a GStreamer `appsrc` of the `camera` crate's capture, which stamps
//! each frame and gives it the joints and base pose interpolated from OLARA's and OLMRA's
//! published states. PLARA must locate the block as it does with the plant's camera.

use camera::capture::Capture;
use camera::gst::GstCapture;
use nalgebra::Vector3;
use rt_core::config::KnowledgeBase;
use rt_core::frames::{Request, camera_flag};
use rt_core::requests::{FrameRef, Outcome, RequestKind};
use rt_core::services::{self, ArmStateTopic, BaseStateTopic, CameraTopic, PlantTruthTopic};
use sim_plant::World;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use supervisor::console::{Console, Piloting, report_line};
use system_tests::{Proc, node, serial, unique_robot, wait_for};

const ROBOT: &str = env!("CARGO_BIN_EXE_robot-test");

#[test]
fn locate_with_images_through_the_capture_path_finds_the_block() {
    let _g = serial();
    let kb = KnowledgeBase::embedded();
    let world_name = "table_near";
    let world = World::resolve(world_name).unwrap();
    let id = unique_robot("camcap");
    let _plant = Proc::robot(
        ROBOT,
        &[
            "sim-plant",
            "run",
            "--world",
            world_name,
            "--robot",
            &id,
            "--no-camera",
        ],
    );
    let (x, y, t) = (
        world.start.x.to_string(),
        world.start.y.to_string(),
        world.start.theta.to_degrees().to_string(),
    );
    let _base = Proc::robot(
        ROBOT,
        &[
            "operative",
            "base",
            "--robot",
            &id,
            "--initial-pose",
            &x,
            &y,
            &t,
        ],
    );
    let _arm = Proc::robot(ROBOT, &["operative", "arm", "--robot", &id]);
    let _piloting = Proc::robot(ROBOT, &["piloting", "arm", "--robot", &id]);
    let n = node("camcap");
    let arm_sub = services::subscriber::<ArmStateTopic>(&n, &id).unwrap();
    let base_sub = services::subscriber::<BaseStateTopic>(&n, &id).unwrap();
    let frames = services::subscriber::<CameraTopic>(&n, &id).unwrap();
    wait_for::<ArmStateTopic>(&arm_sub, Duration::from_secs(30), |_| true).expect("OLARA runs");
    wait_for::<BaseStateTopic>(&base_sub, Duration::from_secs(30), |_| true).expect("OLMRA runs");

    // The capture: an appsrc of GRAY8 at the camera's size, through the capture code.
    let (w, h) = (kb.camera.width, kb.camera.height);
    let source = GstCapture::open(
        &format!(
            "appsrc name=plant is-live=true format=time caps=video/x-raw,format=GRAY8,width={w},height={h},framerate=0/1"
        ),
        w,
        h,
        None,
        None,
        Duration::from_secs(30),
    )
    .expect("the capture pipeline starts");
    let feed = source.feed("plant").unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let capture = {
        let (kb, id, stop) = (kb.clone(), id.clone(), stop.clone());
        let mut source = source;
        std::thread::spawn(move || {
            let mut cap = Capture::open(&kb, &id)?;
            cap.run(&mut source, &stop, None)
        })
    };
    // The test camera: the plant's true state rendered at 10 Hz, stamped with its time.
    let feeder = {
        let (kb, id, stop, world) = (kb.clone(), id.clone(), stop.clone(), world.clone());
        std::thread::spawn(move || {
            let n = node("camcap-feed");
            let truth = services::subscriber::<PlantTruthTopic>(&n, &id).unwrap();
            let mut renderer = sim_plant::camera::Camera::new(&kb, &world, 7);
            let mut pushed = 0u64;
            // Each image's age when pushed (the truth sample's age plus the render): the
            // test camera's own delay, inside the capture→publish figure.
            let mut age_ns = Vec::new();
            while !stop.load(Ordering::Relaxed) {
                let mut newest = None;
                while let Ok(Some(s)) = truth.receive() {
                    newest = Some(*s.payload());
                }
                if let Some(t) = newest {
                    let pose = rt_core::odometry::Pose2 {
                        x: t.base_pose[0],
                        y: t.base_pose[1],
                        theta: t.base_pose[2],
                    };
                    let mut image = vec![0u8; (w * h) as usize];
                    renderer.render(pose, &t.q, &mut image);
                    let age = rt_core::cycle::now_ns().saturating_sub(t.header.stamp_ns);
                    if feed.push(image, t.header.stamp_ns).is_ok() {
                        pushed += 1;
                        age_ns.push(age);
                    }
                }
                std::thread::sleep(Duration::from_millis(100));
            }
            feed.end();
            age_ns.sort_unstable();
            let p50 = age_ns.get(age_ns.len() / 2).copied().unwrap_or(0);
            (pushed, p50)
        })
    };
    // Frames arrive from the capture, with a known state.
    let f = {
        let end = Instant::now() + Duration::from_secs(20);
        loop {
            if let Ok(Some(s)) = frames.receive()
                && s.payload().flags & camera_flag::STATE_UNKNOWN == 0
            {
                break s.payload().header;
            }
            assert!(
                Instant::now() < end,
                "no frame with a known state from the capture"
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    };
    assert_eq!(f.sender, camera::capture::CAMERA_SENDER);

    let mut console = Console::open(&id).unwrap();
    let mut target = [0.0; 16];
    target[0] = 0.0;
    let req = Request {
        kind: RequestKind::Locate.code(),
        frame: FrameRef::Absolute.code(),
        target,
        ..Request::default()
    };
    let rep = console
        .request(Piloting::Plara, req, Duration::from_secs(60), |_| {})
        .unwrap();
    eprintln!("LOCATE through the capture path: {}", report_line(&rep));
    stop.store(true, Ordering::Relaxed);
    let (pushed, age_p50) = feeder.join().unwrap();
    let stats = capture.join().unwrap();
    let stats = match stats {
        Ok(s) => s,
        Err(camera::RunError::Capture(camera::CaptureError::Ended)) => Default::default(),
        Err(e) => panic!("the capture failed: {e}"),
    };
    eprintln!(
        "{pushed} images fed, p50 {:.2} ms old when pushed; {}",
        age_p50 as f64 * 1e-6,
        stats.line()
    );
    assert_eq!(rep.outcome, Outcome::Done.code(), "{rep:?}");
    let truth = Vector3::from(world.objects[0].position);
    let got = Vector3::new(rep.result[0], rep.result[1], rep.result[2]);
    let e = (got - truth).norm();
    eprintln!(
        "located {got:?}, truth {truth:?}: {:.2} mm, σ {:.2} mm",
        e * 1e3,
        rep.result[3] * 1e3
    );
    assert!(e < 0.005, "{:.2} mm off", e * 1e3);
    assert_eq!(rep.result[4], 1.0, "one object located");
}
