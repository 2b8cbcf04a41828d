//! System tests of the piloting agents, as deployed: the sim plant, OLMRA, OLARA and the
//! `piloting` process (PLMRA + PLARA) run as their own processes; the test is the operator
//! console sending requests and checks the published frames and the plant's ground truth.
//!
//! - PLARA moves the gripper to Cartesian points within 2 mm (DKM of the published joints,
//!   and of the plant's true joints).
//! - A point outside the workspace makes PLMRA move the base first, then PLARA the arm,
//!   in two shipped worlds.
//! - A piloting process killed mid-request leaves base and arm stopped (lease expiry).
//! - LOCATE (§7.2): Left, capture, Right, capture, 3D within 5 mm of the plant's truth
//!   in `table_near`; without camera frames it is refused and nothing moves.

use nalgebra::{Vector3, Vector4};
use rt_core::config::KnowledgeBase;
use rt_core::frames::{ArmState, BaseState, PlantTruth, Request, request_option, status};
use rt_core::kinematics::{Ulm, position, robot_dkm};
use rt_core::odometry::Pose2;
use rt_core::requests::{FrameRef, Mode, Outcome, RequestKind};
use rt_core::services::{self, ArmStateTopic, BaseStateTopic, PlantTruthTopic};
use sim_plant::World;
use std::time::{Duration, Instant};
use supervisor::console::{Console, Piloting, report_line};
use system_tests::{Proc, SIGKILL, node, serial, unique_robot, wait_for};

const ROBOT: &str = env!("CARGO_BIN_EXE_robot-test");

/// The robot of one test: plant, both operative layers, the piloting process.
struct Robot {
    id: String,
    _plant: Proc,
    _base: Option<Proc>,
    _arm: Proc,
    piloting: Proc,
}

fn bring_up(tag: &str, world: &str, with_base: bool) -> Robot {
    let id = unique_robot(tag);
    let w = World::resolve(world).expect("shipped world");
    let plant = Proc::robot(
        ROBOT,
        &["sim-plant", "run", "--world", world, "--robot", &id],
    );
    let base = with_base.then(|| {
        let (x, y, t) = (
            w.start.x.to_string(),
            w.start.y.to_string(),
            w.start.theta.to_degrees().to_string(),
        );
        Proc::robot(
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
        )
    });
    let arm = Proc::robot(ROBOT, &["operative", "arm", "--robot", &id]);
    let role = if with_base { "both" } else { "arm" };
    let piloting = Proc::robot(ROBOT, &["piloting", role, "--robot", &id]);
    Robot {
        id,
        _plant: plant,
        _base: base,
        _arm: arm,
        piloting,
    }
}

fn point_request(p: [f64; 3], frame: u32, options: u32) -> Request {
    let mut target = [0.0; 16];
    target[..3].copy_from_slice(&p);
    Request {
        kind: RequestKind::MoveGripperPoint.code(),
        frame,
        target,
        options,
        ..Request::default()
    }
}

fn newest_truth(sub: &rt_core::services::Sub<PlantTruth>) -> PlantTruth {
    std::thread::sleep(Duration::from_millis(100));
    wait_for::<PlantTruthTopic>(sub, Duration::from_secs(2), |_| true).expect("plant truth")
}

#[test]
fn plara_moves_the_gripper_to_cartesian_points_within_2_mm() {
    let _g = serial();
    let kb = KnowledgeBase::embedded();
    let ulm = Ulm::new(&kb.arm).unwrap();
    let r = bring_up("plara", "open_floor", false);
    let n = node("plara");
    let truth_sub = services::subscriber::<PlantTruthTopic>(&n, &r.id).unwrap();
    let arm_sub = services::subscriber::<ArmStateTopic>(&n, &r.id).unwrap();
    wait_for::<ArmStateTopic>(&arm_sub, Duration::from_secs(20), |_| true).expect("OLARA runs");
    let mut console = Console::open(&r.id).unwrap();
    // Points in R_M across the workspace: ahead, to the sides, high, low, near.
    let points = [
        [0.60, 0.00, 0.40],
        [0.45, 0.35, 0.60],
        [0.50, -0.40, 0.20],
        [0.30, 0.20, 0.90],
        [0.70, 0.10, -0.10],
        [0.35, -0.15, 0.05],
    ];
    for p in points {
        assert!(
            ulm.workspace_test(&Vector3::from(p)).is_ok(),
            "test point {p:?} is in the workspace"
        );
        let rep = console
            .request(
                Piloting::Plara,
                point_request(p, FrameRef::Manipulator.code(), 0),
                Duration::from_secs(30),
                |_| {},
            )
            .unwrap();
        eprintln!("{p:?}: {}", report_line(&rep));
        assert_eq!(rep.outcome, Outcome::Done.code(), "{p:?}: {rep:?}");
        let arm: ArmState =
            wait_for::<ArmStateTopic>(&arm_sub, Duration::from_secs(2), |_| true).unwrap();
        let published = ulm.tool_point(&arm.q);
        let truth = newest_truth(&truth_sub);
        let true_point = ulm.tool_point(&truth.q);
        let target = Vector3::from(p);
        let e_pub = (published - target).norm();
        let e_true = (true_point - target).norm();
        eprintln!(
            "{p:?}: DKM of the published joints {:.3} mm, of the true joints {:.3} mm",
            e_pub * 1e3,
            e_true * 1e3
        );
        assert!(
            e_pub <= 2e-3,
            "{p:?}: published joints put O_E {e_pub} m off"
        );
        assert!(e_true <= 2e-3, "{p:?}: true joints put O_E {e_true} m off");
        assert!(
            (rep.error - e_pub).abs() < 1e-3,
            "the report's error is measured"
        );
    }
    // Outside the workspace, without leave to move the base: refused, nothing moves.
    let before: ArmState =
        wait_for::<ArmStateTopic>(&arm_sub, Duration::from_secs(2), |_| true).unwrap();
    let rep = console
        .request(
            Piloting::Plara,
            point_request([1.8, 0.0, 0.3], FrameRef::Manipulator.code(), 0),
            Duration::from_secs(10),
            |_| {},
        )
        .unwrap();
    assert_eq!(rep.outcome, Outcome::Unreachable.code(), "{rep:?}");
    let after: ArmState =
        wait_for::<ArmStateTopic>(&arm_sub, Duration::from_secs(2), |_| true).unwrap();
    assert_eq!(before.q_target, after.q_target, "no new joint target");
}

#[test]
fn a_point_outside_the_workspace_moves_the_base_first_then_the_arm() {
    let _g = serial();
    let kb = KnowledgeBase::embedded();
    let ulm = Ulm::new(&kb.arm).unwrap();
    for world_name in ["open_floor", "corridor_box"] {
        let world = World::resolve(world_name).unwrap();
        let r = bring_up("place", world_name, true);
        let n = node("place");
        let truth_sub = services::subscriber::<PlantTruthTopic>(&n, &r.id).unwrap();
        let base_sub = services::subscriber::<BaseStateTopic>(&n, &r.id).unwrap();
        let arm_sub = services::subscriber::<ArmStateTopic>(&n, &r.id).unwrap();
        wait_for::<BaseStateTopic>(&base_sub, Duration::from_secs(20), |_| true).unwrap();
        let arm0: ArmState =
            wait_for::<ArmStateTopic>(&arm_sub, Duration::from_secs(20), |_| true).unwrap();
        let p = robot::launcher::demo_point(world.start);
        let m_start = rt_core::kinematics::manipulator_transform(&kb.base, &kb.arm, world.start);
        let p_m =
            rt_core::kinematics::rigid_inverse(&m_start) * Vector4::new(p[0], p[1], p[2], 1.0);
        assert!(
            ulm.workspace_test(&p_m.xyz()).is_err(),
            "{world_name}: the point must start outside the workspace"
        );
        let mut console = Console::open(&r.id).unwrap();
        // While the base drives, the arm keeps its joints.
        let mut base_moved_with_arm_still = 0;
        let rep = console
            .request(
                Piloting::Plara,
                point_request(
                    p,
                    FrameRef::Absolute.code(),
                    request_option::ALLOW_BASE_MOVE,
                ),
                Duration::from_secs(120),
                |c| {
                    if let (Some(b), Some(a)) = (c.last_base, c.last_arm)
                        && b.v.abs() > 0.05
                    {
                        let still = a.q.iter().zip(&arm0.q).all(|(x, y)| (x - y).abs() < 2e-3);
                        assert!(
                            still,
                            "{world_name}: the arm moved while the base drove: {a:?}"
                        );
                        base_moved_with_arm_still += 1;
                    }
                },
            )
            .unwrap();
        eprintln!("[{world_name}] {}", report_line(&rep));
        assert_eq!(rep.outcome, Outcome::Done.code(), "{world_name}: {rep:?}");
        assert!(
            base_moved_with_arm_still > 0,
            "{world_name}: the base drove first"
        );
        let b: BaseState =
            wait_for::<BaseStateTopic>(&base_sub, Duration::from_secs(2), |_| true).unwrap();
        let a: ArmState =
            wait_for::<ArmStateTopic>(&arm_sub, Duration::from_secs(2), |_| true).unwrap();
        let travel = (b.x - world.start.x).hypot(b.y - world.start.y);
        assert!(travel > 0.5, "{world_name}: the base moved {travel} m");
        let pose = Pose2 {
            x: b.x,
            y: b.y,
            theta: b.theta,
        };
        let target = Vector3::from(p);
        let o = position(&robot_dkm(&kb.base, &kb.arm, pose, &a.q));
        let e = (o - target).norm();
        let truth = newest_truth(&truth_sub);
        let true_pose = Pose2 {
            x: truth.base_pose[0],
            y: truth.base_pose[1],
            theta: truth.base_pose[2],
        };
        let o_true = position(&robot_dkm(&kb.base, &kb.arm, true_pose, &truth.q));
        let e_true = (o_true - target).norm();
        eprintln!(
            "[{world_name}] base travelled {travel:.2} m; O_E from odometry + published joints {:.3} mm off, from the true pose + true joints {:.1} mm off; contacts {}",
            e * 1e3,
            e_true * 1e3,
            truth.contacts
        );
        assert!(e <= 2e-3, "{world_name}: O_E {e} m off the point");
        // The true pose differs from odometry by its drift over the drive.
        assert!(e_true <= 0.03, "{world_name}: true O_E {e_true} m off");
        assert_eq!(truth.contacts, 0, "{world_name}: contact");
        drop(r);
    }
}

#[test]
fn a_piloting_process_killed_mid_request_leaves_the_robot_stopped() {
    let _g = serial();
    let kb = KnowledgeBase::embedded();
    let world = World::resolve("open_floor").unwrap();
    let mut r = bring_up("pkill", "open_floor", true);
    let n = node("pkill");
    let truth_sub = services::subscriber::<PlantTruthTopic>(&n, &r.id).unwrap();
    let base_sub = services::subscriber::<BaseStateTopic>(&n, &r.id).unwrap();
    wait_for::<BaseStateTopic>(&base_sub, Duration::from_secs(20), |_| true).unwrap();
    // A point 5 m ahead: PLMRA drives the base for several seconds.
    let p = [world.start.x + 5.0, world.start.y, 0.9];
    let id = r.id.clone();
    let requester = std::thread::spawn(move || {
        let mut c = Console::open(&id).unwrap();
        c.request(
            Piloting::Plara,
            point_request(
                p,
                FrameRef::Absolute.code(),
                request_option::ALLOW_BASE_MOVE,
            ),
            Duration::from_secs(60),
            |_| {},
        )
    });
    let moving = wait_for::<BaseStateTopic>(&base_sub, Duration::from_secs(30), |s| {
        s.mode == Mode::Target.code() && s.v > 0.2
    })
    .expect("the base drives for PLMRA");
    eprintln!(
        "driving at {:.2} m/s: killing the piloting process",
        moving.v
    );
    r.piloting.signal(SIGKILL);
    let killed = Instant::now();
    assert!(r.piloting.wait_exit(Duration::from_secs(5)).is_some());
    let stopped = wait_for::<BaseStateTopic>(&base_sub, Duration::from_secs(5), |s| {
        s.mode == Mode::Stopped.code() && s.cmd_right == 0.0 && s.cmd_left == 0.0
    })
    .expect("OLMRA stops when the lease runs out");
    let after = killed.elapsed();
    eprintln!(
        "OLMRA stopped {:.0} ms after the kill",
        after.as_secs_f64() * 1e3
    );
    assert_ne!(stopped.flags & status::LEASE_EXPIRED, 0, "{stopped:?}");
    assert!(
        after <= Duration::from_secs_f64(kb.safety.target_lease + 0.5),
        "stopped {after:?} after the kill"
    );
    // The base comes to rest and stays there.
    std::thread::sleep(Duration::from_millis(1500));
    let t1 = newest_truth(&truth_sub);
    std::thread::sleep(Duration::from_secs(2));
    let t2 = newest_truth(&truth_sub);
    let drift = (t2.base_pose[0] - t1.base_pose[0]).hypot(t2.base_pose[1] - t1.base_pose[1]);
    assert!(drift < 1e-3, "the base still moves: {drift} m in 2 s");
    assert!(
        t2.base_pose[0] < p[0] - 1.5,
        "stopped short of the placement"
    );
    // The requester gets no report (its thread waits out the deadline, detached).
    assert!(!requester.is_finished(), "no report came from a dead PLARA");
}

/// The plant (with `plant_extra` arguments), OLARA and PLARA alone (no base).
fn bring_up_arm(tag: &str, world: &str, plant_extra: &[&str]) -> Robot {
    let id = unique_robot(tag);
    let mut args = vec!["sim-plant", "run", "--world", world, "--robot", &id];
    args.extend_from_slice(plant_extra);
    let plant = Proc::robot(ROBOT, &args);
    let arm = Proc::robot(ROBOT, &["operative", "arm", "--robot", &id]);
    let piloting = Proc::robot(ROBOT, &["piloting", "arm", "--robot", &id]);
    Robot {
        id,
        _plant: plant,
        _base: None,
        _arm: arm,
        piloting,
    }
}

fn locate_request(k: u32) -> Request {
    let mut target = [0.0; 16];
    target[0] = f64::from(k);
    Request {
        kind: RequestKind::Locate.code(),
        frame: FrameRef::Absolute.code(),
        target,
        ..Request::default()
    }
}

#[test]
fn locate_finds_the_block_on_the_table_from_left_and_right() {
    use rt_core::requests::Detail;
    use rt_core::services::LocatedObjectsTopic;
    let _g = serial();
    let kb = KnowledgeBase::embedded();
    let world = World::resolve("table_near").unwrap();
    let r = bring_up_arm("locate", "table_near", &[]);
    let n = node("locate");
    let arm_sub = services::subscriber::<ArmStateTopic>(&n, &r.id).unwrap();
    let objects = services::subscriber::<LocatedObjectsTopic>(&n, &r.id).unwrap();
    wait_for::<ArmStateTopic>(&arm_sub, Duration::from_secs(20), |_| true).expect("OLARA runs");
    let mut console = Console::open(&r.id).unwrap();
    // PLARA needs a fresh frame before it moves: give the camera its first frames.
    std::thread::sleep(Duration::from_secs(1));
    let rep = console
        .request(
            Piloting::Plara,
            locate_request(0),
            Duration::from_secs(40),
            |_| {},
        )
        .unwrap();
    eprintln!("LOCATE: {}", report_line(&rep));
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
    assert!(
        rep.error > 0.0 && rep.error < 0.01,
        "uncertainty {}",
        rep.error
    );
    let f = wait_for::<LocatedObjectsTopic>(&objects, Duration::from_secs(1), |o| {
        o.request_id == rep.request_id
    })
    .expect("the points on plara/objects");
    assert_eq!(f.count, 1);
    assert_eq!(f.objects[0].position, [got.x, got.y, got.z]);
    // The arm ended at the Right capture position.
    let arm: ArmState =
        wait_for::<ArmStateTopic>(&arm_sub, Duration::from_secs(2), |_| true).unwrap();
    let off = (0..6)
        .map(|k| (arm.q[k] - kb.camera.right_q[k]).abs())
        .fold(0.0, f64::max);
    assert!(off < 2e-3, "at Right: {off} rad");
    // Object 2 does not exist: ABORTED NO_OBJECT, with the count.
    let rep = console
        .request(
            Piloting::Plara,
            locate_request(2),
            Duration::from_secs(40),
            |_| {},
        )
        .unwrap();
    assert_eq!(
        (rep.outcome, rep.detail),
        (Outcome::Aborted.code(), Detail::NoObject.code()),
        "{rep:?}"
    );
    assert_eq!(rep.result[4], 1.0);
}

#[test]
fn locate_without_camera_frames_is_refused_and_nothing_moves() {
    use rt_core::requests::Detail;
    let _g = serial();
    let r = bring_up_arm("nocam", "table_near", &["--no-camera"]);
    let n = node("nocam");
    let arm_sub = services::subscriber::<ArmStateTopic>(&n, &r.id).unwrap();
    wait_for::<ArmStateTopic>(&arm_sub, Duration::from_secs(20), |_| true).expect("OLARA runs");
    let mut console = Console::open(&r.id).unwrap();
    std::thread::sleep(Duration::from_secs(1));
    let before: ArmState =
        wait_for::<ArmStateTopic>(&arm_sub, Duration::from_secs(2), |_| true).unwrap();
    let rep = console
        .request(
            Piloting::Plara,
            locate_request(0),
            Duration::from_secs(20),
            |_| {},
        )
        .unwrap();
    eprintln!("LOCATE without camera: {}", report_line(&rep));
    assert_eq!(
        (rep.outcome, rep.detail),
        (Outcome::Rejected.code(), Detail::CameraSilent.code()),
        "{rep:?}"
    );
    std::thread::sleep(Duration::from_millis(500));
    let after: ArmState =
        wait_for::<ArmStateTopic>(&arm_sub, Duration::from_secs(2), |_| true).unwrap();
    assert_eq!(before.q_target, after.q_target, "no joint target was sent");
    let moved = (0..6)
        .map(|k| (after.q[k] - before.q[k]).abs())
        .fold(0.0, f64::max);
    assert!(moved < 1e-3, "the arm moved {moved} rad");
}
