//! Shared mode in lockstep with the sim plant: the operator drives the base straight at a
//! box at full speed for several seconds. In shared mode the plant's ground truth shows it
//! stopping short without contact; the same commands in direct mode are the control.

use harness::lockstep::Lockstep;
use rt_core::config::KnowledgeBase;
use rt_core::frames::{BaseCommand, PlantTruth, status};
use rt_core::odometry::Pose2;
use rt_core::requests::BaseCmdKind;
use sim_plant::World;
use sim_plant::world::BoxObstacle;

const MS: u64 = 1_000_000;

/// A box 0.5 m deep and 1 m wide straight ahead, its face 2.05 m from the outline.
fn box_ahead() -> World {
    let b = BoxObstacle {
        centre: [3.0, 0.0],
        size: [0.5, 1.0],
        yaw: 0.0,
        height: 0.5,
    };
    World::from_parts("box_ahead", Pose2::default(), Vec::new(), vec![b])
}

/// Streams `kind` commands at (v_max, 0) every 20 ms for `secs`; returns the truth and the
/// flags OLMRA published (or-ed over the run).
fn drive_at_the_box(kind: BaseCmdKind, secs: u64) -> (PlantTruth, u32) {
    let kb = KnowledgeBase::embedded();
    let mut ls = Lockstep::new(&kb, &box_ahead(), 3);
    ls.run_for(100 * MS);
    let mut flags = 0;
    for _ in 0..secs * 50 {
        ls.command_base(BaseCommand {
            kind: kind.code(),
            v: kb.navigation.v_max,
            ..BaseCommand::default()
        });
        ls.run_for(20 * MS);
        flags |= ls.base_state().flags;
    }
    let t = ls.plant().truth();
    eprintln!(
        "{kind}: truth {:?}, smallest clearance {:.4} m, contacts {}, flags {flags:#x}",
        t.base_pose, t.min_clearance, t.contacts
    );
    (t, flags)
}

/// Today's direct mode does not touch the box either: its proximity rule slows it within
/// `proximity_slow` and then stops it with an immediate stop (the wheel commands to zero in
/// one cycle, the base braking physically) once the noisy sensors read `proximity_stop`.
/// Shared mode brakes on its own before, never reaches that stop and rests farther away.
#[test]
fn shared_mode_stops_short_of_a_box_where_direct_mode_needs_the_proximity_stop() {
    let kb = KnowledgeBase::embedded();
    let stop = kb.safety.proximity_stop;
    let (shared, shared_flags) = drive_at_the_box(BaseCmdKind::Shared, 8);
    let (direct, direct_flags) = drive_at_the_box(BaseCmdKind::Velocity, 8);
    assert_eq!(shared.contacts, 0, "{shared:?}");
    assert!(
        shared.min_clearance >= stop,
        "shared mode kept the stop distance: {shared:?}"
    );
    assert!(
        shared.base_pose[0] > 1.5,
        "it drove towards the box: {shared:?}"
    );
    assert_ne!(shared_flags & status::SHARED_LIMITED, 0);
    assert_eq!(
        shared_flags & status::PROXIMITY_STOP,
        0,
        "shared mode never needed the immediate stop"
    );
    // The control: direct mode, the same commands.
    assert_eq!(direct_flags & (status::SHARED | status::SHARED_LIMITED), 0);
    assert_ne!(
        direct_flags & status::PROXIMITY_STOP,
        0,
        "direct mode ran into the proximity stop"
    );
    assert_eq!(direct.contacts, 0, "{direct:?}");
    assert!(
        direct.min_clearance < shared.min_clearance,
        "direct mode came closer: {direct:?} vs {shared:?}"
    );
}
