//! The process wiring (`operative::run`): overrides and their checks, the bus-load refusal,
//! and a short run of each layer on the simulated CAN bus with iceoryx2 ports (no RT
//! permission needed, no CAN socket), recording the CAN traffic.

use operative::run::{self, Options, Role, RunError};
use rt_core::can::map::{self, Message};
use rt_core::can::trace::read_trace;
use rt_core::config::EMBEDDED_ROBUTER;
use rt_core::cycle::RtSettings;
use rt_core::odometry::Pose2;
use rt_core::requests::Mode;
use rt_core::services::{self, ArmStateTopic, BaseStateTopic, BaseStatusTopic};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

fn robot(tag: &str) -> String {
    format!("runtest{}{tag}", std::process::id())
}

#[test]
fn plan_applies_and_checks_the_overrides() {
    let mut o = Options::new(Role::Arm);
    o.rate_hz = Some(1000.0);
    o.priority = Some(42);
    o.cpu = Some(0);
    o.robot = Some("r2d2".into());
    let p = run::plan(o).unwrap();
    assert_eq!(p.rate_hz(), 1000.0);
    assert_eq!(p.kb.robot_id, "r2d2");
    let s = p.settings();
    assert_eq!(
        (s.period_ns, s.priority, s.cpu),
        (1_000_000, Some(42), Some(0))
    );
    let line = p.summary();
    assert!(
        line.contains("OLARA") && line.contains("1000 Hz") && line.contains("r2d2"),
        "{line}"
    );

    for (opt, o) in [
        (
            "rate",
            Options {
                rate_hz: Some(0.0),
                ..Options::new(Role::Base)
            },
        ),
        (
            "rate",
            Options {
                rate_hz: Some(f64::NAN),
                ..Options::new(Role::Base)
            },
        ),
        (
            "priority",
            Options {
                priority: Some(0),
                ..Options::new(Role::Base)
            },
        ),
        (
            "robot",
            Options {
                robot: Some("a/b".into()),
                ..Options::new(Role::Base)
            },
        ),
        (
            "initial-pose",
            Options {
                initial_pose: Pose2 {
                    x: f64::NAN,
                    y: 0.0,
                    theta: 0.0,
                },
                ..Options::new(Role::Base)
            },
        ),
    ] {
        match run::plan(o) {
            Err(RunError::Override { option, .. }) => assert_eq!(option, opt),
            other => panic!("--{opt}: {other:?}"),
        }
    }
}

#[test]
fn plan_refuses_a_bus_load_above_the_maximum() {
    let path = std::env::temp_dir().join(format!("operative-slow-{}.toml", std::process::id()));
    std::fs::write(
        &path,
        EMBEDDED_ROBUTER.replace("bitrate = 1000000", "bitrate = 250000"),
    )
    .unwrap();
    let o = Options {
        config: Some(path.clone()),
        ..Options::new(Role::Base)
    };
    let e = run::plan(o).unwrap_err();
    let _ = std::fs::remove_file(&path);
    assert!(matches!(e, RunError::BusLoad { .. }), "{e:?}");
    let text = e.to_string();
    assert!(
        text.contains("refusing to start") && text.contains("can.max_load"),
        "{text}"
    );
    // The embedded configuration passes.
    let p = run::plan(Options::new(Role::Base)).unwrap();
    assert!(p.load.load < p.kb.can.max_load);
}

/// Runs `role` for `secs` with best-effort settings and a recording; returns the outcome
/// and the recorded trace.
fn short_run(
    role: Role,
    tag: &str,
    secs: f64,
) -> (
    run::RunSummary,
    Vec<rt_core::can::trace::TraceRecord>,
    u64,
    u64,
) {
    let robot = robot(tag);
    let log = std::env::temp_dir().join(format!("operative-run-{}-{tag}.log", std::process::id()));
    let o = Options {
        robot: Some(robot.clone()),
        record: Some(log.clone()),
        ..Options::new(role)
    };
    let plan = run::plan(o).unwrap();
    let settings = RtSettings::best_effort(plan.settings().period_ns);
    let stop = Arc::new(AtomicBool::new(false));
    let runner = {
        let stop = Arc::clone(&stop);
        std::thread::spawn(move || run::execute_with(plan, settings, stop))
    };
    // Watch the published state and status while it runs.
    let node = services::node(&format!("runtest-watch-{tag}")).unwrap();
    let base_state = services::subscriber::<BaseStateTopic>(&node, &robot).unwrap();
    let arm_state = services::subscriber::<ArmStateTopic>(&node, &robot).unwrap();
    let status = services::subscriber::<BaseStatusTopic>(&node, &robot).unwrap();
    let (mut states, mut statuses) = (0u64, 0u64);
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs_f64(secs) {
        while let Ok(Some(_)) = base_state.receive() {
            states += 1;
        }
        while let Ok(Some(_)) = arm_state.receive() {
            states += 1;
        }
        while let Ok(Some(s)) = status.receive() {
            assert_eq!(s.mode, Mode::Idle.code());
            assert!(s.bus_load > 0.0 && s.period_ns == 5_000_000, "{:?}", *s);
            statuses += 1;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    stop.store(true, Ordering::Release);
    let t_stop = Instant::now();
    let outcome = loop {
        if runner.is_finished() {
            break runner.join().unwrap().unwrap();
        }
        assert!(
            t_stop.elapsed() < Duration::from_secs(30),
            "the process did not stop"
        );
        std::thread::sleep(Duration::from_millis(5));
    };
    let trace = read_trace(&log).unwrap();
    let _ = std::fs::remove_file(&log);
    (outcome, trace, states, statuses)
}

#[test]
fn base_runs_publishes_records_and_stops_with_the_motors_disabled() {
    let (outcome, trace, states, statuses) = short_run(Role::Base, "base", 1.3);
    assert!(outcome.report.cycles > 50, "{outcome}");
    assert!(states > 50, "states seen: {states}");
    assert!(statuses >= 1, "AgentStatus about once a second");
    let rec = outcome.recording.unwrap();
    assert_eq!(
        rec.written,
        outcome.counters.can_tx + outcome.counters.can_rx
    );
    assert_eq!(rec.written as usize, trace.len());
    let last = trace.last().unwrap();
    match map::decode(&last.frame) {
        Ok(Message::BaseCmd(c)) => assert!(
            !c.enable && c.omega_left == 0.0 && c.omega_right == 0.0,
            "{c:?}"
        ),
        other => panic!("last frame {other:?}"),
    }
}

#[test]
fn arm_runs_and_stops_with_the_motors_disabled() {
    let (outcome, trace, states, _) = short_run(Role::Arm, "arm", 0.5);
    assert!(outcome.report.cycles > 50, "{outcome}");
    assert!(states > 50, "states seen: {states}");
    let last_two: Vec<_> = trace
        .iter()
        .rev()
        .take(2)
        .map(|r| map::decode(&r.frame))
        .collect();
    for m in last_two {
        match m {
            Ok(Message::ArmCmd(c)) => assert!(!c.enable, "{c:?}"),
            other => panic!("{other:?}"),
        }
    }
}
