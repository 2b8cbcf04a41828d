//! The plant with both operative layers in lockstep: missions complete, runs repeat.

use harness::lockstep::Lockstep;
use operative::OperativeLayer as _;
use rt_core::config::KnowledgeBase;
use rt_core::frames::status;
use sim_plant::World;

const MS: u64 = 1_000_000;
const S: u64 = 1_000_000_000;

#[test]
fn base_reaches_the_open_floor_target() {
    let kb = KnowledgeBase::embedded();
    let world = World::open_floor();
    let mut ls = Lockstep::new(&kb, &world, 1);
    ls.run_for(100 * MS);
    let target = world.target.unwrap();
    ls.drive_to(target, 7);
    let reached = ls.run_until(60 * S, |ls| {
        ls.base_state().flags & status::TARGET_REACHED != 0
    });
    let t = ls.plant().truth();
    let s = ls.base_state();
    println!(
        "after {} ms: truth {:?}, odometry ({}, {}, {}), flags {:#x}",
        ls.time_ns() / MS,
        t.base_pose,
        s.x,
        s.y,
        s.theta,
        s.flags
    );
    assert!(reached, "flags {:#x}, truth {:?}", s.flags, t.base_pose);
    assert!(
        (t.base_pose[0] - target.x).abs() < 0.1 && (t.base_pose[1] - target.y).abs() < 0.1,
        "{t:?}"
    );
    assert_eq!(t.contacts, 0);
}

#[test]
fn arm_reaches_a_joint_target() {
    let kb = KnowledgeBase::embedded();
    let mut ls = Lockstep::new(&kb, &World::open_floor(), 1);
    ls.run_for(100 * MS);
    let q = [0.5, 0.3, 1.0, -0.4, 0.2, 0.7];
    ls.move_arm(q, 3);
    let reached = ls.run_until(30 * S, |ls| {
        ls.arm_state().flags & status::TARGET_REACHED != 0
    });
    let t = ls.plant().truth();
    println!(
        "after {} ms: q {:?} flags {:#x}",
        ls.time_ns() / MS,
        t.q,
        ls.arm_state().flags
    );
    assert!(reached, "{:?} flags {:#x}", t.q, ls.arm_state().flags);
    for (k, (got, want)) in t.q.iter().zip(q).enumerate() {
        assert!((got - want).abs() < 0.01, "joint {k}: {:?}", t.q);
    }
}

/// Whatever the navigation does in the corridor, the base never touches a wall or the box.
#[test]
fn corridor_box_without_contact() {
    let kb = KnowledgeBase::embedded();
    let world = World::embedded("corridor_box").unwrap();
    let mut ls = Lockstep::new(&kb, &world, 2);
    ls.run_for(100 * MS);
    ls.drive_to(world.target.unwrap(), 1);
    ls.run_until(20 * S, |ls| {
        ls.base_state().flags & status::TARGET_REACHED != 0
    });
    let t = ls.plant().truth();
    println!(
        "after {} ms: truth {:?} clearance {} flags {:#x}",
        ls.time_ns() / MS,
        t.base_pose,
        t.clearance,
        ls.base_state().flags
    );
    assert_eq!(t.contacts, 0, "{t:?}");
    assert!(t.base_pose[0] > 0.5, "it drove towards the box: {t:?}");
}

/// A host stall (nothing runs for three OLMRA cycles, then the plant catches the gap up in
/// one step, as the realtime plant does) shows no phantom speed: the measured wheel speeds
/// and `v` stay within what the wheels were commanded, and the odometry follows the truth.
#[test]
fn a_host_stall_shows_no_phantom_speed() {
    let kb = KnowledgeBase::embedded();
    let world = World::open_floor();
    let mut ls = Lockstep::new(&kb, &world, 1);
    ls.run_for(100 * MS);
    let start = world.start;
    let far = rt_core::odometry::Pose2 {
        x: start.x + 20.0 * start.theta.cos(),
        y: start.y + 20.0 * start.theta.sin(),
        theta: start.theta,
    };
    ls.drive_to(far, 9);
    ls.run_for(3 * S);
    let cruise = ls.base_state().v;
    assert!(
        cruise > 0.2,
        "driving before the stall: {:?}",
        ls.base_state()
    );
    let period = ls.olmra().period_ns();
    let (mut worst_v, mut worst_wheel) = (0.0f64, 0.0f64);
    for gap_cycles in [1, 3, 5, 8] {
        ls.stall(gap_cycles * period);
        for _ in 0..(20 * period / MS) {
            ls.tick();
            let s = ls.base_state();
            let cmd = s.cmd_right.abs().max(s.cmd_left.abs());
            worst_v = worst_v.max(s.v.abs());
            worst_wheel = worst_wheel.max(s.wheel_right.abs().max(s.wheel_left.abs()) - cmd);
        }
    }
    println!(
        "cruise v {cruise:.3} m/s; after stalls of 1-8 cycles: largest v {worst_v:.3} m/s, largest measured-minus-commanded wheel speed {worst_wheel:.3} rad/s"
    );
    let v_max = kb.navigation.v_max;
    assert!(
        worst_v <= v_max * 1.05,
        "a phantom speed: v {worst_v} m/s (v_max {v_max})"
    );
    assert!(
        worst_wheel < 0.2,
        "a phantom wheel speed: {worst_wheel} rad/s above the command"
    );
    let (t, s) = (ls.plant().truth(), ls.base_state());
    let err = (t.base_pose[0] - s.x).hypot(t.base_pose[1] - s.y);
    assert!(err < 0.02, "odometry follows the truth: {err} m");
}
