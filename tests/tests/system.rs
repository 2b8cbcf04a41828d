//! Multi-process system tests, as deployed: the sim plant and the operative layers run as
//! their own processes (`robot sim-plant run`, `robot operative base|arm`), talk over
//! iceoryx2 and the simulated CAN bus, and the test watches only the published frames.
//!
//! The tests of this file share the machine's two cores with RT loops, so they take a
//! lock and run one at a time. Each uses its own robot id, hence its own services.

use rt_core::config::KnowledgeBase;
use rt_core::frames::{ArmCommand, ArmState, BaseCommand, Header, PlantTruth, agent, status};
use rt_core::odometry::{Pose2, wrap_angle};
use rt_core::requests::{ArmCmdKind, BaseCmdKind, Detail, Mode};
use rt_core::services::{
    self, ArmCommandTopic, ArmStateTopic, BaseCommandTopic, BaseStateTopic, PlantTruthTopic,
};
use sim_plant::World;
use std::sync::Mutex;
use std::time::{Duration, Instant};
use supervisor::console::{Console, Followed};
use system_tests::{Proc, SIGINT, SIGKILL, node, unique_robot, wait_for};

/// The `robot` binary (launcher and every role), built for the tests.
const ROBOT: &str = env!("CARGO_BIN_EXE_robot-test");

static SERIAL: Mutex<()> = Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

fn plant(robot: &str, world: &str) -> Proc {
    Proc::robot(
        ROBOT,
        &["sim-plant", "run", "--world", world, "--robot", robot],
    )
}

fn olmra(robot: &str, start: Pose2, extra: &[&str]) -> Proc {
    let (x, y, t) = (
        start.x.to_string(),
        start.y.to_string(),
        start.theta.to_degrees().to_string(),
    );
    let mut args = vec![
        "operative",
        "base",
        "--robot",
        robot,
        "--initial-pose",
        &x,
        &y,
        &t,
    ];
    args.extend_from_slice(extra);
    Proc::robot(ROBOT, &args)
}

fn olara(robot: &str, extra: &[&str]) -> Proc {
    let mut args = vec!["operative", "arm", "--robot", robot];
    args.extend_from_slice(extra);
    Proc::robot(ROBOT, &args)
}

fn now_ns() -> u64 {
    rt_core::cycle::now_ns()
}

#[test]
fn base_reaches_the_target_in_every_shipped_world_without_contact() {
    let _g = serial();
    for name in ["open_floor", "corridor_box", "cluttered_room"] {
        let world = World::resolve(name).expect("shipped world");
        let target = world.target.expect("shipped worlds have a target");
        let robot = unique_robot("nav");
        let _plant = plant(&robot, name);
        let _base = olmra(&robot, world.start, &[]);
        let n = node("nav");
        let truth_sub = services::subscriber::<PlantTruthTopic>(&n, &robot).unwrap();
        let mut console = Console::open(&robot).unwrap();
        let out = console
            .drive(target, Duration::from_secs(150), |s| {
                eprintln!("[{name}] {}", supervisor::console::base_line(s))
            })
            .unwrap();
        assert_eq!(out, Followed::Reached, "{name}: {:?}", console.last_base);
        let st = console.last_base.unwrap();
        let odo_err = (st.x - target.x).hypot(st.y - target.y);
        let odo_th = wrap_angle(st.theta - target.theta).abs();
        assert!(
            odo_err < 0.05 && odo_th < 3f64.to_radians(),
            "{name}: odometry {st:?}"
        );
        // Let the base settle, then compare with the plant's ground truth.
        std::thread::sleep(Duration::from_millis(300));
        let truth: PlantTruth =
            wait_for::<PlantTruthTopic>(&truth_sub, Duration::from_secs(2), |_| true)
                .expect("truth");
        let truth = services::take_newest(&truth_sub).unwrap_or(truth);
        let [tx, ty, tth] = truth.base_pose;
        let err = (tx - target.x).hypot(ty - target.y);
        let th = wrap_angle(tth - target.theta).abs();
        eprintln!(
            "[{name}] truth error {:.1} mm {:.2}°, min clearance {:.3} m, contacts {}",
            err * 1e3,
            th.to_degrees(),
            truth.min_clearance,
            truth.contacts
        );
        assert!(err < 0.05, "{name}: truth position error {err} m");
        assert!(
            th < 3f64.to_radians(),
            "{name}: truth heading error {}°",
            th.to_degrees()
        );
        assert_eq!(truth.contacts, 0, "{name}: the base touched an obstacle");
        assert!(
            truth.min_clearance > 0.0,
            "{name}: smallest clearance {}",
            truth.min_clearance
        );
    }
}

#[test]
fn base_goes_around_the_corridor_box() {
    // The box stands on the straight line from start to target: reaching the target with
    // no contact means the base went around it (checked on the truth trajectory).
    let _g = serial();
    let world = World::resolve("corridor_box").unwrap();
    let target = world.target.unwrap();
    let robot = unique_robot("box");
    let _plant = plant(&robot, "corridor_box");
    let _base = olmra(&robot, world.start, &[]);
    let n = node("box");
    let truth_sub = services::subscriber::<PlantTruthTopic>(&n, &robot).unwrap();
    let mut console = Console::open(&robot).unwrap();
    let mut max_dev: f64 = 0.0;
    let out = console
        .drive(target, Duration::from_secs(150), |_| {
            while let Ok(Some(t)) = truth_sub.receive() {
                // Lateral deviation from the straight start→target line.
                let (dx, dy) = (target.x - world.start.x, target.y - world.start.y);
                let l = dx.hypot(dy);
                let d = ((t.base_pose[0] - world.start.x) * dy
                    - (t.base_pose[1] - world.start.y) * dx)
                    .abs()
                    / l;
                max_dev = max_dev.max(d);
            }
        })
        .unwrap();
    assert_eq!(out, Followed::Reached);
    assert!(
        max_dev > 0.2,
        "the base never left the straight line ({max_dev} m): it cannot have gone around the box"
    );
}

#[test]
fn arm_reaches_joint_target_within_limits_in_every_published_state() {
    let _g = serial();
    let kb = KnowledgeBase::embedded();
    let robot = unique_robot("arm");
    let _plant = plant(&robot, "open_floor");
    let _arm = olara(&robot, &[]);
    let n = node("arm");
    let state_sub = services::subscriber::<ArmStateTopic>(&n, &robot).unwrap();
    let truth_sub = services::subscriber::<PlantTruthTopic>(&n, &robot).unwrap();
    let cmd_pub = services::publisher::<ArmCommandTopic>(&n, &robot).unwrap();
    // Ready to move: running for a while with both cards heard (a target sent earlier is
    // refused, CardNotReady, and a refused request id stays refused).
    wait_for::<ArmStateTopic>(&state_sub, Duration::from_secs(20), |s| {
        s.header.seq >= 20 && s.flags & status::CARD_SILENT == 0
    })
    .expect("OLARA publishes");

    let q_target = [50.0f64, 60.0, 120.0, -30.0, 30.0, -80.0].map(f64::to_radians);
    let request_id = 77;
    let cmd = ArmCommand {
        header: Header::new(agent::HARNESS, 1, now_ns()),
        kind: ArmCmdKind::Target.code(),
        q: q_target,
        request_id,
        ..Default::default()
    };
    let period = 1.0 / kb.arm_rate_hz();
    let start = Instant::now();
    let mut sent = Instant::now() - Duration::from_secs(1);
    let mut prev: Option<ArmState> = None;
    let mut frames = 0;
    let mut reached = None;
    let mut renewals = 0;
    let mut holds = 0;
    while start.elapsed() < Duration::from_secs(60) && reached.is_none() {
        // Renew the target's lease (300 ms) as a live requester does.
        if sent.elapsed() > Duration::from_millis(50) {
            renewals += 1;
            let mut c = cmd;
            c.header.stamp_ns = now_ns();
            c.header.seq = renewals;
            services::publish(&cmd_pub, c).unwrap();
            sent = Instant::now();
        }
        while let Ok(Some(s)) = state_sub.receive() {
            let s: ArmState = *s.payload();
            for k in 0..6 {
                assert!(
                    s.q_cmd[k] >= kb.arm.q_min[k] - 1e-9 && s.q_cmd[k] <= kb.arm.q_max[k] + 1e-9,
                    "setpoint beyond Table 1: {s:?}"
                );
                // Measured joints: within the limits up to the encoder resolution.
                assert!(
                    s.q[k] >= kb.arm.q_min[k] - 2e-4 && s.q[k] <= kb.arm.q_max[k] + 2e-4,
                    "joint beyond Table 1: {s:?}"
                );
                assert!(
                    s.qd_cmd[k].abs() <= kb.arm.v_max[k] * (1.0 + 1e-6) + 1e-9,
                    "velocity limit: joint {k} {}",
                    s.qd_cmd[k]
                );
            }
            // The profile's acceleration limit holds between consecutive frames of the
            // motion. A safety hold (a card late by 3 periods when the host stalls, a
            // lost lease) stops the setpoint at once by design, and the motion is then
            // planned anew from the measured joints: those steps are not profile steps.
            let hold = status::CARD_SILENT | status::CARD_FAULT | status::LEASE_EXPIRED;
            if let Some(p) = prev
                && (s.flags | p.flags) & hold != 0
            {
                holds += 1;
            }
            if let Some(p) = prev
                && s.header.seq == p.header.seq + 1
                && s.request_id == request_id
                && p.request_id == request_id
                && (s.flags | p.flags) & hold == 0
                && p.flags & status::TARGET_REACHED == 0
            {
                for k in 0..6 {
                    let acc = (s.qd_cmd[k] - p.qd_cmd[k]) / period;
                    assert!(
                        acc.abs() <= kb.arm.a_max[k] * 1.01 + 1e-6,
                        "acceleration limit: joint {k} {acc} > {}",
                        kb.arm.a_max[k]
                    );
                }
            }
            frames += 1;
            if s.request_id == request_id && s.flags & status::TARGET_REACHED != 0 {
                reached = Some(s);
            }
            prev = Some(s);
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    let s = reached.unwrap_or_else(|| panic!("arm target reached within 60 s: {prev:?}"));
    assert!(frames > 100);
    eprintln!("{frames} frames, {holds} of them in a safety hold");
    for (k, (q, t)) in s.q.iter().zip(&q_target).enumerate() {
        let e = (q - t).abs().to_degrees();
        assert!(e < 0.2, "joint {} off by {e}°", k + 1);
    }
    std::thread::sleep(Duration::from_millis(200));
    let truth = wait_for::<PlantTruthTopic>(&truth_sub, Duration::from_secs(2), |_| true).unwrap();
    let truth = services::take_newest(&truth_sub).unwrap_or(truth);
    for (k, (q, t)) in truth.q.iter().zip(&q_target).enumerate() {
        let e = (q - t).abs().to_degrees();
        assert!(e < 0.2, "plant joint {} off by {e}°", k + 1);
    }
    assert_eq!(truth.hard_stops, 0);
}

#[test]
fn direct_mode_stops_within_watchdog_plus_two_periods_when_commands_stop() {
    let _g = serial();
    let kb = KnowledgeBase::embedded();
    let robot = unique_robot("wd");
    let _plant = plant(&robot, "open_floor");
    let _base = olmra(&robot, World::resolve("open_floor").unwrap().start, &[]);
    let _arm = olara(&robot, &[]);
    let n = node("wd");
    let base_sub = services::subscriber::<BaseStateTopic>(&n, &robot).unwrap();
    let arm_sub = services::subscriber::<ArmStateTopic>(&n, &robot).unwrap();
    let base_pub = services::publisher::<BaseCommandTopic>(&n, &robot).unwrap();
    let arm_pub = services::publisher::<ArmCommandTopic>(&n, &robot).unwrap();
    wait_for::<BaseStateTopic>(&base_sub, Duration::from_secs(20), |_| true)
        .expect("OLMRA publishes");
    wait_for::<ArmStateTopic>(&arm_sub, Duration::from_secs(20), |_| true)
        .expect("OLARA publishes");

    // Stream direct-mode commands for 1.5 s at 50 Hz.
    let mut last_base = 0;
    let mut last_arm = 0;
    for seq in 1..=75u64 {
        let t = now_ns();
        let b = BaseCommand {
            header: Header::new(agent::HARNESS, seq, t),
            kind: BaseCmdKind::Velocity.code(),
            v: 0.2,
            omega: 0.1,
            ..Default::default()
        };
        let a = ArmCommand {
            header: Header::new(agent::HARNESS, seq, t),
            kind: ArmCmdKind::Velocity.code(),
            qd: [0.1, 0.1, 0.1, 0.1, 0.1, 0.1],
            ..Default::default()
        };
        services::publish(&base_pub, b).unwrap();
        services::publish(&arm_pub, a).unwrap();
        last_base = t;
        last_arm = t;
        std::thread::sleep(Duration::from_millis(20));
    }
    // The layers moved in direct mode...
    let moving = wait_for::<BaseStateTopic>(&base_sub, Duration::from_secs(1), |s| {
        s.mode == Mode::Direct.code() && s.cmd_right != 0.0
    });
    assert!(moving.is_some(), "the base never moved in direct mode");
    // ...then the stream stopped: the first frame with zero commanded velocity.
    let b = wait_for::<BaseStateTopic>(&base_sub, Duration::from_secs(3), |s| {
        s.header.stamp_ns > last_base && s.cmd_right == 0.0 && s.cmd_left == 0.0
    })
    .expect("base stopped");
    let a = wait_for::<ArmStateTopic>(&arm_sub, Duration::from_secs(3), |s| {
        s.header.stamp_ns > last_arm && s.qd_cmd.iter().all(|v| *v == 0.0)
    })
    .expect("arm stopped");
    let wd = kb.safety.command_watchdog;
    let base_limit = wd + 2.0 / kb.base_rate_hz();
    let arm_limit = wd + 2.0 / kb.arm_rate_hz();
    let base_t = (b.header.stamp_ns - last_base) as f64 * 1e-9;
    let arm_t = (a.header.stamp_ns - last_arm) as f64 * 1e-9;
    eprintln!(
        "stopped after the last command: base {:.1} ms (limit {:.1}), arm {:.1} ms (limit {:.1})",
        base_t * 1e3,
        base_limit * 1e3,
        arm_t * 1e3,
        arm_limit * 1e3
    );
    assert!(
        base_t <= base_limit,
        "base stopped after {base_t} s > {base_limit} s"
    );
    assert!(
        arm_t <= arm_limit,
        "arm stopped after {arm_t} s > {arm_limit} s"
    );
    assert!(
        b.flags & status::WATCHDOG != 0 && a.flags & status::WATCHDOG != 0,
        "watchdog flag published"
    );
    // And they stay stopped.
    std::thread::sleep(Duration::from_millis(300));
    let b = wait_for::<BaseStateTopic>(&base_sub, Duration::from_secs(1), |_| true).unwrap();
    let b = services::take_newest(&base_sub).unwrap_or(b);
    assert!(
        b.cmd_right == 0.0 && b.cmd_left == 0.0 && b.v.abs() < 0.01,
        "{b:?}"
    );
}

#[test]
fn bad_commands_are_rejected_counted_and_nothing_moves() {
    let _g = serial();
    let robot = unique_robot("bad");
    let _plant = plant(&robot, "open_floor");
    let _base = olmra(&robot, World::resolve("open_floor").unwrap().start, &[]);
    let _arm = olara(&robot, &[]);
    let n = node("bad");
    let base_sub = services::subscriber::<BaseStateTopic>(&n, &robot).unwrap();
    let arm_sub = services::subscriber::<ArmStateTopic>(&n, &robot).unwrap();
    let truth_sub = services::subscriber::<PlantTruthTopic>(&n, &robot).unwrap();
    let base_pub = services::publisher::<BaseCommandTopic>(&n, &robot).unwrap();
    let arm_pub = services::publisher::<ArmCommandTopic>(&n, &robot).unwrap();
    wait_for::<BaseStateTopic>(&base_sub, Duration::from_secs(20), |_| true).unwrap();
    wait_for::<ArmStateTopic>(&arm_sub, Duration::from_secs(20), |_| true).unwrap();
    let t0 = wait_for::<PlantTruthTopic>(&truth_sub, Duration::from_secs(5), |_| true).unwrap();

    // Ready: every card heard (no CARD_SILENT), so a refusal is the command's own fault.
    let ready = |flags: u32| flags & status::CARD_SILENT == 0;
    wait_for::<BaseStateTopic>(&base_sub, Duration::from_secs(20), |s| ready(s.flags))
        .expect("OLMRA hears its card");
    wait_for::<ArmStateTopic>(&arm_sub, Duration::from_secs(20), |s| ready(s.flags))
        .expect("OLARA hears its cards");
    // Each command is stamped when it is sent (the stale one 5 s before), and each has
    // the one reason it must be refused for.
    let fresh = |seq| Header::new(agent::HARNESS, seq, now_ns());
    type MakeBase = fn(Header) -> BaseCommand;
    type MakeArm = fn(Header) -> ArmCommand;
    let bad_base: [(MakeBase, i64, Detail); 5] = [
        (
            |header| BaseCommand {
                header,
                kind: BaseCmdKind::Velocity.code(),
                v: f64::NAN,
                ..Default::default()
            },
            0,
            Detail::NotFinite,
        ),
        (
            |header| BaseCommand {
                header,
                kind: BaseCmdKind::Velocity.code(),
                v: 50.0,
                ..Default::default()
            },
            0,
            Detail::OutOfRange,
        ),
        (
            |header| BaseCommand {
                header,
                kind: BaseCmdKind::Velocity.code(),
                v: 0.2,
                ..Default::default()
            },
            -5_000_000_000,
            Detail::Stale,
        ),
        (
            |header| BaseCommand {
                header,
                kind: 99,
                v: 0.2,
                ..Default::default()
            },
            0,
            Detail::UnknownKind,
        ),
        (
            |header| BaseCommand {
                header,
                kind: BaseCmdKind::Target.code(),
                target: [f64::INFINITY, 0.0, 0.0],
                ..Default::default()
            },
            0,
            Detail::NotFinite,
        ),
    ];
    let bad_arm: [(MakeArm, Detail); 4] = [
        (
            |header| ArmCommand {
                header,
                kind: ArmCmdKind::Velocity.code(),
                qd: [f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0],
                ..Default::default()
            },
            Detail::NotFinite,
        ),
        (
            |header| ArmCommand {
                header,
                kind: ArmCmdKind::Target.code(),
                q: [0.0, 0.0, 3.0, 0.0, 0.0, 0.0],
                ..Default::default()
            },
            Detail::OutOfRange,
        ),
        (
            |header| ArmCommand {
                header,
                kind: ArmCmdKind::Velocity.code(),
                qd: [10.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                ..Default::default()
            },
            Detail::OutOfRange,
        ),
        (
            |header| ArmCommand {
                header,
                kind: 1234,
                ..Default::default()
            },
            Detail::UnknownKind,
        ),
    ];
    for (i, (make, age, why)) in bad_base.iter().enumerate() {
        let mut header = fresh(i as u64 + 1);
        header.stamp_ns = header.stamp_ns.saturating_add_signed(*age);
        let c = make(header);
        services::publish(&base_pub, c).unwrap();
        let want = i as u64 + 1;
        let s =
            wait_for::<BaseStateTopic>(&base_sub, Duration::from_secs(2), |s| s.rejected >= want)
                .unwrap_or_else(|| panic!("base command {i} ({c:?}) was not counted as rejected"));
        assert_eq!(
            (s.rejected, s.last_rejection),
            (want, why.code()),
            "base command {i} ({c:?}) refused for {}",
            Detail::try_from(s.last_rejection).map_or("?", Detail::name)
        );
    }
    for (i, (make, why)) in bad_arm.iter().enumerate() {
        let c = make(fresh(i as u64 + 1));
        services::publish(&arm_pub, c).unwrap();
        let want = i as u64 + 1;
        let s = wait_for::<ArmStateTopic>(&arm_sub, Duration::from_secs(2), |s| s.rejected >= want)
            .unwrap_or_else(|| panic!("arm command {i} ({c:?}) was not counted as rejected"));
        assert_eq!(
            (s.rejected, s.last_rejection),
            (want, why.code()),
            "arm command {i} ({c:?}) refused for {}",
            Detail::try_from(s.last_rejection).map_or("?", Detail::name)
        );
    }
    std::thread::sleep(Duration::from_millis(300));
    let b = services::take_newest(&base_sub).unwrap();
    let a = services::take_newest(&arm_sub).unwrap();
    assert_eq!(b.rejected, bad_base.len() as u64);
    assert_eq!(a.rejected, bad_arm.len() as u64);
    assert!(b.cmd_right == 0.0 && b.cmd_left == 0.0, "{b:?}");
    assert!(a.qd_cmd.iter().all(|v| *v == 0.0), "{a:?}");
    let t1 = services::take_newest(&truth_sub).unwrap();
    let moved = (t1.base_pose[0] - t0.base_pose[0]).hypot(t1.base_pose[1] - t0.base_pose[1]);
    assert!(moved < 1e-3, "the base moved {moved} m");
    for k in 0..6 {
        assert!((t1.q[k] - t0.q[k]).abs() < 1e-3, "joint {k} moved");
    }
}

#[test]
fn an_operative_layer_killed_with_sigkill_restarts_and_runs() {
    let _g = serial();
    let robot = unique_robot("kill");
    let world = World::resolve("open_floor").unwrap();
    let _plant = plant(&robot, "open_floor");
    let n = node("kill");
    let base_sub = services::subscriber::<BaseStateTopic>(&n, &robot).unwrap();
    let mut base = olmra(&robot, world.start, &[]);
    wait_for::<BaseStateTopic>(&base_sub, Duration::from_secs(20), |_| true)
        .expect("first run publishes");
    base.signal(SIGKILL);
    assert!(base.wait_exit(Duration::from_secs(5)).is_some());
    // What the killed process published is drained; only a state stamped after the
    // restart can come from the new process.
    while let Ok(Some(_)) = base_sub.receive() {}
    let restarted_at = now_ns();
    // Restart with the same command, no clean-up in between.
    let _base = olmra(&robot, world.start, &[]);
    let fresh = wait_for::<BaseStateTopic>(&base_sub, Duration::from_secs(20), |s| {
        s.header.stamp_ns > restarted_at
    })
    .expect("the restarted layer publishes");
    assert!(
        fresh.header.seq < 1000,
        "a new process counts from the start: {fresh:?}"
    );
    assert_eq!(
        fresh.mode,
        Mode::Idle.code(),
        "a restarted layer starts idle, not moving"
    );
    let mut console = Console::open(&robot).unwrap();
    let target = Pose2 {
        x: world.start.x + 0.5,
        y: world.start.y,
        theta: world.start.theta,
    };
    let out = console
        .drive(target, Duration::from_secs(60), |_| {})
        .unwrap();
    assert_eq!(out, Followed::Reached);

    // The arm layer too, and the plant.
    let arm_sub = services::subscriber::<ArmStateTopic>(&n, &robot).unwrap();
    let mut arm = olara(&robot, &[]);
    wait_for::<ArmStateTopic>(&arm_sub, Duration::from_secs(20), |_| true).unwrap();
    arm.signal(SIGKILL);
    arm.wait_exit(Duration::from_secs(5)).unwrap();
    while let Ok(Some(_)) = arm_sub.receive() {}
    let restarted_at = now_ns();
    let _arm = olara(&robot, &[]);
    wait_for::<ArmStateTopic>(&arm_sub, Duration::from_secs(20), |s| {
        s.header.stamp_ns > restarted_at
    })
    .expect("restarted arm publishes");
    // And it works: the restarted OLARA reaches a joint target.
    let q = [0.3, 0.2, 0.5, -0.2, 0.1, 0.4];
    let out = console
        .arm(q, [0.0; 6], Duration::from_secs(30), |_| {})
        .unwrap();
    assert_eq!(out, Followed::Reached, "{:?}", console.last_report);
}

#[test]
fn ctrl_c_stops_every_process_cleanly() {
    let _g = serial();
    let robot = unique_robot("int");
    let n = node("int");
    let base_sub = services::subscriber::<BaseStateTopic>(&n, &robot).unwrap();
    let mut plant = plant(&robot, "open_floor");
    let mut base = olmra(&robot, Pose2::default(), &[]);
    let mut arm = olara(&robot, &[]);
    wait_for::<BaseStateTopic>(&base_sub, Duration::from_secs(20), |_| true).unwrap();
    std::thread::sleep(Duration::from_millis(500));
    for p in [&mut base, &mut arm, &mut plant] {
        p.signal(SIGINT);
        let code = p.wait_exit(Duration::from_secs(5));
        assert_eq!(code, Some(0), "{} did not exit cleanly on Ctrl-C", p.name);
    }
}

#[test]
fn a_recorded_trace_replays_byte_identically_in_both_directions() {
    let _g = serial();
    let dir = std::env::temp_dir().join(format!("robuter-replay-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let trace = dir.join("base.log");
    // Record a real multi-process run: OLMRA's CAN traffic while it drives.
    {
        let robot = unique_robot("rec");
        let world = World::resolve("open_floor").unwrap();
        let _plant = plant(&robot, "open_floor");
        let mut base = olmra(&robot, world.start, &["--record", trace.to_str().unwrap()]);
        let mut console = Console::open(&robot).unwrap();
        let target = Pose2 {
            x: world.start.x + 1.0,
            y: world.start.y + 0.3,
            theta: 0.5,
        };
        assert_eq!(
            console
                .drive(target, Duration::from_secs(60), |_| {})
                .unwrap(),
            Followed::Reached
        );
        base.signal(SIGINT);
        assert_eq!(base.wait_exit(Duration::from_secs(5)), Some(0));
    }
    let text = std::fs::read_to_string(&trace).unwrap();
    assert!(text.lines().count() > 500, "the recording holds the run");

    let run = |args: &[&str]| {
        let out = std::process::Command::new(ROBOT)
            .args(args)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "robot {args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    };
    let t = trace.to_str().unwrap();
    let outs: Vec<_> = (0..2).map(|i| dir.join(format!("plant{i}.log"))).collect();
    for o in &outs {
        run(&[
            "sim-plant",
            "replay",
            "--trace",
            t,
            "--out",
            o.to_str().unwrap(),
        ]);
    }
    let a = std::fs::read(&outs[0]).unwrap();
    assert!(!a.is_empty());
    assert_eq!(
        a,
        std::fs::read(&outs[1]).unwrap(),
        "plant replay differs between two runs"
    );

    let outs: Vec<_> = (0..2).map(|i| dir.join(format!("ctl{i}.log"))).collect();
    for o in &outs {
        run(&[
            "harness",
            "replay",
            "--role",
            "base",
            "--trace",
            t,
            "--out",
            o.to_str().unwrap(),
            "--target",
            "1.0,0.3,30",
        ]);
    }
    let a = std::fs::read(&outs[0]).unwrap();
    assert!(!a.is_empty());
    assert_eq!(
        a,
        std::fs::read(&outs[1]).unwrap(),
        "controller replay differs between two runs"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// The (id, data) of the frames of `ids` in a candump log, in order.
fn commands_in(path: &std::path::Path, ids: &[u32]) -> Vec<(u32, Vec<u8>)> {
    rt_core::can::trace::read_trace(path)
        .unwrap()
        .into_iter()
        .filter(|r| ids.contains(&r.frame.id))
        .map(|r| (r.frame.id, r.frame.payload().to_vec()))
        .collect()
}

/// A live OLARA's trace, replayed into a fresh OLARA at the recorded cycles with the
/// target given at the cycle that took it, gives back every PC → card command of the
/// recording, line by line. (A live OLMRA's trace cannot: the laser is not on the CAN bus
/// and its planner thread plans on the wall clock; its replay is checked in lockstep.)
#[test]
fn a_live_arm_trace_replays_cycle_for_cycle_with_the_recorded_target() {
    let _g = serial();
    let dir = std::env::temp_dir().join(format!("robuter-live-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let trace = dir.join("arm.log");
    let robot = unique_robot("live");
    let _plant = plant(&robot, "open_floor");
    let mut arm = olara(&robot, &["--record", trace.to_str().unwrap()]);
    let n = node("live");
    let state_sub = services::subscriber::<ArmStateTopic>(&n, &robot).unwrap();
    let cmd_pub = services::publisher::<ArmCommandTopic>(&n, &robot).unwrap();
    wait_for::<ArmStateTopic>(&state_sub, Duration::from_secs(20), |s| {
        s.header.seq >= 20 && s.flags & status::CARD_SILENT == 0
    })
    .expect("OLARA publishes");
    let q_deg = [20.0f64, 70.0, 100.0, -10.0, 40.0, -30.0];
    let request_id = 91;
    let cmd = ArmCommand {
        header: Header::new(agent::HARNESS, 1, now_ns()),
        kind: ArmCmdKind::Target.code(),
        q: q_deg.map(f64::to_radians),
        request_id,
        ..Default::default()
    };
    // CLOCK_REALTIME − CLOCK_MONOTONIC: the trace is stamped in the first, states in the
    // second.
    let offset_ns = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos() as i128
        - i128::from(now_ns());
    let (start, mut sent, mut renewals) = (Instant::now(), None::<Instant>, 0);
    let (mut accepted_ns, mut reached) = (None, None::<Instant>);
    while start.elapsed() < Duration::from_secs(30) {
        if sent.is_none_or(|s| s.elapsed() > Duration::from_millis(50)) && reached.is_none() {
            renewals += 1;
            let mut c = cmd;
            c.header.stamp_ns = now_ns();
            c.header.seq = renewals;
            services::publish(&cmd_pub, c).unwrap();
            sent = Some(Instant::now());
        }
        while let Some(s) = state_sub.receive().unwrap() {
            let s: ArmState = *s;
            if s.request_id == request_id && accepted_ns.is_none() {
                accepted_ns = Some(s.header.stamp_ns);
            }
            if s.request_id == request_id
                && s.flags & status::TARGET_REACHED != 0
                && reached.is_none()
            {
                reached = Some(Instant::now());
            }
        }
        if reached.is_some_and(|r| r.elapsed() > Duration::from_millis(300)) {
            break;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    assert!(reached.is_some(), "the arm reached its target");
    arm.signal(SIGINT);
    assert_eq!(arm.wait_exit(Duration::from_secs(5)), Some(0));

    let records = rt_core::can::trace::read_trace(&trace).unwrap();
    let start_us = records.first().unwrap().t_us;
    // The cycle that took the target, in the trace's clock, after its start.
    let accepted_us = (i128::from(accepted_ns.unwrap()) + offset_ns) / 1000;
    let at_ms = (accepted_us - i128::from(start_us)) as f64 / 1e3;
    assert!(at_ms > 0.0, "the target came after the recording began");
    let out = dir.join("replayed.log");
    let q_text = q_deg.map(|q| q.to_string()).join(",");
    let args = [
        "harness",
        "replay",
        "--role",
        "arm",
        "--trace",
        trace.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--target",
        &q_text,
        "--target-at-ms",
        &format!("{at_ms:.3}"),
        "--request-id",
        &request_id.to_string(),
        "--pace",
        "recorded",
    ];
    let run = std::process::Command::new(ROBOT)
        .args(args)
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let ids = &rt_core::can::replay::PC_TO_CARD[1..];
    let recorded = commands_in(&trace, ids);
    let replayed = commands_in(&out, ids);
    assert!(recorded.len() > 500, "{} commands recorded", recorded.len());
    let first_difference = recorded.iter().zip(&replayed).position(|(a, b)| a != b);
    assert_eq!(
        first_difference,
        None,
        "replayed commands differ from the recording at line {first_difference:?} of {}",
        recorded.len()
    );
    assert_eq!(replayed.len(), recorded.len(), "as many commands replayed");
    let _ = std::fs::remove_dir_all(&dir);
}
