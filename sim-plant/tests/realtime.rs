//! The real-time mode on the iceoryx2 sim bus: the plant answers a command sent from
//! another node and publishes truth and laser scans. Best effort (no RT rights needed).

use rt_core::can::CanBus;
use rt_core::can::map::{self, BaseCmd, Message};
use rt_core::can::sim::SimCanBus;
use rt_core::config::KnowledgeBase;
use rt_core::frames::agent;
use rt_core::services::{self, LaserTopic, PlantTruthTopic};
use sim_plant::World;
use sim_plant::realtime::{self, RunConfig};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

#[test]
fn run_mode_answers_on_the_sim_bus_and_publishes() {
    services::quiet_iceoryx2();
    let kb = KnowledgeBase::embedded();
    let robot = format!("simplant-test-{}", std::process::id());
    let node = services::node(&format!("simplant-test-pc-{}", std::process::id())).unwrap();
    let mut pc = SimCanBus::open(&node, &robot, agent::OLMRA).unwrap();
    let truth = services::subscriber::<PlantTruthTopic>(&node, &robot).unwrap();
    let laser = services::subscriber::<LaserTopic>(&node, &robot).unwrap();

    let mut cfg = RunConfig::new(&kb);
    cfg.robot = robot.clone();
    cfg.realtime = false;
    cfg.max_cycles = Some(20_000); // a bound, in case the stop flag is never set
    let stop = Arc::new(AtomicBool::new(false));
    let world = World::open_floor();
    let handle = {
        let (kb, stop) = (kb.clone(), Arc::clone(&stop));
        std::thread::spawn(move || realtime::run(&kb, &world, &cfg, stop))
    };

    let t0 = Instant::now();
    let (mut answers, mut truths, mut scans, mut counter) = (0, 0, 0, 0u8);
    while t0.elapsed() < Duration::from_secs(30) && (answers < 20 || truths < 5 || scans < 2) {
        let f = BaseCmd {
            omega_right: 1.0,
            omega_left: 1.0,
            enable: true,
            counter,
        }
        .encode()
        .unwrap();
        counter = map::next_counter(counter);
        pc.send(&f).unwrap();
        std::thread::sleep(Duration::from_millis(5));
        while let Ok(Some(f)) = pc.try_recv() {
            if let Ok(Message::BaseEnc(_)) = map::decode(&f) {
                answers += 1;
            }
        }
        truths += services::take_newest(&truth).map_or(0, |_| 1);
        scans += services::take_newest(&laser).map_or(0, |_| 1);
    }
    stop.store(true, Ordering::Release);
    let report = handle.join().unwrap().unwrap();
    assert!(
        answers >= 20 && truths >= 5 && scans >= 2,
        "answers {answers}, truths {truths}, scans {scans}"
    );
    assert!(report.cycles > 0);
}

#[test]
fn run_mode_publishes_camera_frames_written_in_place() {
    services::quiet_iceoryx2();
    let kb = KnowledgeBase::embedded();
    let robot = format!("simplant-cam-{}", std::process::id());
    let node = services::node(&format!("simplant-cam-pc-{}", std::process::id())).unwrap();
    let frames = services::subscriber::<rt_core::services::CameraTopic>(&node, &robot).unwrap();
    let mut cfg = RunConfig::new(&kb);
    cfg.robot = robot.clone();
    cfg.realtime = false;
    cfg.max_cycles = Some(30_000);
    cfg.options.initial_q = kb.camera.left_q;
    let stop = Arc::new(AtomicBool::new(false));
    let world = World::embedded("table_near").unwrap();
    let handle = {
        let (kb, stop, world) = (kb.clone(), Arc::clone(&stop), world.clone());
        std::thread::spawn(move || realtime::run(&kb, &world, &cfg, stop))
    };
    let t0 = Instant::now();
    let mut seen = Vec::new();
    while t0.elapsed() < Duration::from_secs(30) && seen.len() < 3 {
        if let Ok(Some(sample)) = frames.receive() {
            let f = sample.payload();
            assert_eq!((f.width, f.height), (kb.camera.width, kb.camera.height));
            assert_eq!(f.header.sender, agent::SIM_PLANT);
            // The plant starts at the world's start pose with the arm at Left: the frame
            // says so, and shows the block where the truth projects it.
            assert_eq!(
                f.base_pose,
                [world.start.x, world.start.y, world.start.theta]
            );
            let dq = (0..6).map(|k| (f.q[k] - kb.camera.left_q[k]).abs());
            assert!(dq.fold(0.0, f64::max) < 1e-3, "{:?}", f.q);
            let cam = sim_plant::camera::Camera::new(&kb, &world, 0);
            let (u, v) = cam.truth(world.start, &kb.camera.left_q)[0].uv.unwrap();
            let at = f.image()[v.round() as usize * f.width as usize + u.round() as usize];
            seen.push((f.header.seq, f.header.stamp_ns, at));
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    stop.store(true, Ordering::Release);
    handle.join().unwrap().unwrap();
    assert!(seen.len() >= 3, "camera frames received: {seen:?}");
    for w in seen.windows(2) {
        assert!(
            w[1].0 > w[0].0 && w[1].1 > w[0].1,
            "seq and stamp increase: {seen:?}"
        );
    }
    assert!(
        seen.iter().all(|s| s.2 > 200),
        "the block is bright: {seen:?}"
    );
}
