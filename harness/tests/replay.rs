//! Replay in both directions: a trace recorded from a lockstep run, replayed twice, gives
//! the same bytes; and replaying it reproduces what the lockstep run put on the bus.

use harness::lockstep::{Lockstep, LockstepOptions};
use harness::replay::{ControllerReplay, Target, replay_controller};
use operative::run::Role;
use rt_core::can::replay::{self, PC_TO_CARD};
use rt_core::can::trace::TraceRecord;
use rt_core::config::KnowledgeBase;
use rt_core::odometry::Pose2;
use sim_plant::replay::replay_plant;
use sim_plant::{PlantOptions, World};
use std::sync::OnceLock;

const MS: u64 = 1_000_000;
const SEED: u64 = 11;
const BASE_TARGET: Pose2 = Pose2 {
    x: 1.0,
    y: 0.5,
    theta: 0.5,
};
const ARM_TARGET: [f64; 6] = [0.4, 0.3, 0.8, -0.2, 0.1, 0.5];
const TARGET_AT: u64 = 100 * MS;

/// A 3 s lockstep run on the open floor (no laser, so that the base loop sees only CAN),
/// both layers given a target at 100 ms; recorded once for all tests.
fn recorded() -> &'static [TraceRecord] {
    static TRACE: OnceLock<Vec<TraceRecord>> = OnceLock::new();
    TRACE.get_or_init(|| {
        let kb = KnowledgeBase::embedded();
        let o = LockstepOptions {
            laser: false,
            record: true,
            ..LockstepOptions::default()
        };
        let mut ls = Lockstep::with_options(&kb, &World::open_floor(), SEED, o);
        ls.run_for(TARGET_AT);
        ls.drive_to(BASE_TARGET, 1);
        ls.move_arm(ARM_TARGET, 1);
        ls.run_for(3000 * MS - TARGET_AT);
        assert!(ls.plant().truth().base_pose[0] > 0.2, "the base moved");
        ls.trace().to_vec()
    })
}

/// Panics at the first line where `replayed` and `recorded` differ; the two may end at
/// slightly different times (the recording stops with the lockstep run, the replay with
/// the trace's last frame), so only their common length is compared, and it must be
/// nearly all of both.
fn assert_same_lines(replayed: &str, recorded: &str) {
    let (a, b): (Vec<&str>, Vec<&str>) = (replayed.lines().collect(), recorded.lines().collect());
    let n = a.len().min(b.len());
    assert!(
        a.len().abs_diff(b.len()) <= 8,
        "replayed {} lines, recorded {}",
        a.len(),
        b.len()
    );
    for i in 0..n {
        assert_eq!(a[i], b[i], "line {i} differs (replayed vs recorded)");
    }
}

fn only(records: &[TraceRecord], keep: impl Fn(u32) -> bool) -> String {
    let kept: Vec<TraceRecord> = records
        .iter()
        .filter(|r| keep(r.frame.id))
        .cloned()
        .collect();
    replay::to_text(&kept)
}

#[test]
fn plant_replay_is_byte_identical_and_reproduces_the_cards() {
    let kb = KnowledgeBase::embedded();
    let trace = recorded();
    let run = || {
        let out = replay_plant(
            &kb,
            &World::open_floor(),
            SEED,
            PlantOptions::default(),
            trace,
            2 * MS,
        )
        .unwrap();
        replay::to_text(&out)
    };
    let (a, b) = (run(), run());
    assert!(a.lines().count() > 5000, "{} lines", a.lines().count());
    assert_eq!(a, b, "two replays differ");
    let cards = only(trace, |id| !PC_TO_CARD.contains(&id));
    assert_same_lines(&a, &cards);
}

#[test]
fn base_controller_replay_reproduces_its_commands() {
    let kb = KnowledgeBase::embedded();
    let trace = recorded();
    let opts = ControllerReplay {
        role: Role::Base,
        target: Some(Target::Base(BASE_TARGET)),
        target_at_ns: TARGET_AT,
        request_id: 1,
        pace: Default::default(),
    };
    let run = || {
        replay::to_text(&replay_controller(&kb, World::open_floor().start, opts, trace).unwrap())
    };
    let (a, b) = (run(), run());
    assert_eq!(a, b, "two replays differ");
    let sent = only(trace, |id| id == PC_TO_CARD[0]);
    let n = a.lines().count();
    assert!(n > 500, "{n}");
    assert_same_lines(&a, &sent);
}

#[test]
fn arm_controller_replay_reproduces_its_commands() {
    let kb = KnowledgeBase::embedded();
    let trace = recorded();
    let opts = ControllerReplay {
        role: Role::Arm,
        target: Some(Target::Arm(ARM_TARGET)),
        target_at_ns: TARGET_AT,
        request_id: 1,
        pace: Default::default(),
    };
    let run = || replay::to_text(&replay_controller(&kb, Pose2::default(), opts, trace).unwrap());
    let (a, b) = (run(), run());
    assert_eq!(a, b, "two replays differ");
    let sent = only(trace, |id| PC_TO_CARD[1..].contains(&id));
    let n = a.lines().count();
    assert!(n > 2000, "{n}");
    assert_same_lines(&a, &sent);
}

#[test]
fn traces_round_trip_through_files_and_bad_lines_are_named() {
    let dir = std::env::temp_dir().join(format!("sim-plant-replay-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("lockstep.log");
    let trace = recorded();
    replay::write_trace(&path, trace).unwrap();
    assert_eq!(replay::read_trace(&path).unwrap(), trace);
    let bad = dir.join("bad.log");
    std::fs::write(
        &bad,
        "(1700000000.000000) can0 110#0000000000000000\n(1700000000.001000) can0 11G#00\n",
    )
    .unwrap();
    let e = replay::read_trace(&bad).unwrap_err();
    let msg = e.to_string();
    assert!(msg.contains("bad.log") && msg.contains("line 2"), "{msg}");
    // A trace without commands has nothing to replay.
    let cards_only: Vec<TraceRecord> = trace
        .iter()
        .filter(|r| !PC_TO_CARD.contains(&r.frame.id))
        .cloned()
        .collect();
    let kb = KnowledgeBase::embedded();
    let e = replay_plant(
        &kb,
        &World::open_floor(),
        1,
        PlantOptions::default(),
        &cards_only,
        0,
    )
    .unwrap_err();
    assert!(e.to_string().contains("no PC"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}
