//! The plant with both operative layers in lockstep: missions complete, runs repeat.

use harness::lockstep::Lockstep;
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
