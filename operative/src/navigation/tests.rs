//! Unit tests of the navigation: runs in the test world (open floor, a box, corridors, a
//! gap, a cluttered room, a door), the rotation room against a brute-force sweep, the
//! obstacle set, inputs that are not finite, and a new target.

use super::test_world::{
    DT, Summary, World, assert_limits, assert_reached, cbox, kb, navigator, pose, run, run_in, wall,
};
use super::{NavState, PLAN_MAX_AGE};
use rt_core::odometry::Pose2;
use rt_core::requests::PlanState;
use rt_core::sensing::{OBSTACLE_CAPACITY, ObstacleSet};
use std::f64::consts::TAU;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

#[test]
fn open_floor_reaches_target() {
    let world = World { boxes: vec![] };
    let target = pose(3.0, 1.0, 90.0);
    let r = run(&world, pose(0.0, 0.0, 0.0), target, 60.0, 1);
    eprintln!("open floor: {:?}", Summary(&r));
    assert_reached(&r, target, f64::INFINITY);
}

#[test]
fn box_on_the_straight_line_is_bypassed() {
    let world = World {
        boxes: vec![cbox(2.5, 0.0, 0.5, 0.5)],
    };
    let target = pose(5.0, 0.0, 0.0);
    let r = run(&world, pose(0.0, 0.0, 0.0), target, 60.0, 1);
    eprintln!("box on the line: {:?}", Summary(&r));
    assert_reached(&r, target, 0.15);
    // Hysteresis: the base goes round on one side only.
    let beside: Vec<f64> = r
        .trace
        .iter()
        .filter(|p| (p.x - 2.5).abs() < 0.6)
        .map(|p| p.y)
        .collect();
    assert!(
        beside.iter().all(|y| *y > 0.05) || beside.iter().all(|y| *y < -0.05),
        "{beside:?}"
    );
}

#[test]
fn corridor_with_a_box() {
    let world = World {
        boxes: vec![
            wall(-1.5, 1.2, 9.5, 1.3),
            wall(-1.5, -1.3, 9.5, -1.2),
            cbox(4.0, 0.0, 0.5, 0.5),
        ],
    };
    let target = pose(8.0, 0.0, 0.0);
    let r = run(&world, pose(0.0, 0.0, 0.0), target, 90.0, 1);
    eprintln!("corridor: {:?}", Summary(&r));
    assert_reached(&r, target, 0.05);
}

#[test]
fn gap_between_two_boxes() {
    let world = World {
        boxes: vec![wall(2.3, 0.6, 2.7, 6.0), wall(2.3, -6.0, 2.7, -0.6)],
    };
    let target = pose(5.0, -1.0, 0.0);
    let r = run(&world, pose(0.0, 1.5, 0.0), target, 90.0, 1);
    eprintln!("gap: {:?}", Summary(&r));
    assert_reached(&r, target, 0.1);
}

#[test]
fn cluttered_room() {
    let boxes = vec![
        cbox(2.2, 1.2, 0.6, 0.6),
        cbox(1.3, 3.4, 0.5, 0.8),
        cbox(3.6, 2.9, 0.7, 0.5),
        cbox(5.4, 1.6, 0.5, 0.5),
        cbox(2.9, 5.2, 0.6, 0.6),
        cbox(5.1, 4.5, 0.6, 0.7),
    ];
    for (i, a) in boxes.iter().enumerate() {
        for b in &boxes[i + 1..] {
            let gap = (a.x0 - b.x1)
                .max(b.x0 - a.x1)
                .max(0.0)
                .hypot((a.y0 - b.y1).max(b.y0 - a.y1).max(0.0));
            assert!(gap >= 1.2, "{a:?} {b:?}: {gap}");
        }
    }
    let mut all = boxes.clone();
    all.extend([
        wall(-0.1, -0.1, 7.1, 0.0),
        wall(-0.1, 7.0, 7.1, 7.1),
        wall(-0.1, -0.1, 0.0, 7.1),
        wall(7.0, -0.1, 7.1, 7.1),
    ]);
    let world = World { boxes: all };
    for (start, target) in [
        (pose(0.8, 0.8, 0.0), pose(6.0, 6.0, 90.0)),
        (pose(6.2, 0.8, 180.0), pose(1.0, 6.0, -90.0)),
        (pose(0.8, 5.5, -45.0), pose(6.0, 3.0, 0.0)),
    ] {
        let r = run(&world, start, target, 120.0, 1);
        eprintln!("room {start:?} -> {target:?}: {:?}", Summary(&r));
        assert_reached(&r, target, 0.1);
    }
}

#[test]
fn target_inside_an_obstacle_is_blocked() {
    let world = World {
        boxes: vec![cbox(3.0, 0.0, 0.8, 0.8)],
    };
    let target = pose(3.0, 0.0, 0.0);
    let r = run(&world, pose(0.0, 0.0, 0.0), target, 30.0, 1);
    eprintln!("target in a box: {:?}", Summary(&r));
    assert_eq!(r.state, NavState::Blocked);
    assert!(
        r.min_clearance > 0.1,
        "closest approach {}",
        r.min_clearance
    );
    assert_limits(&r);
}

#[test]
fn scans_at_the_sensor_rate_carried_by_odometry() {
    // 25 Hz scans (every 8 cycles of 5 ms), carried to the current pose in between.
    let world = World {
        boxes: vec![
            wall(-1.5, 1.2, 9.5, 1.3),
            wall(-1.5, -1.3, 9.5, -1.2),
            cbox(4.0, 0.0, 0.5, 0.5),
        ],
    };
    let target = pose(8.0, 0.0, 0.0);
    let r = run(&world, pose(0.0, 0.0, 0.0), target, 90.0, 8);
    eprintln!("corridor, 25 Hz scans: {:?}", Summary(&r));
    assert_reached(&r, target, 0.03);
}

#[test]
fn blocked_until_the_way_opens() {
    // A dead-end corridor closed by a door that opens after 8 s.
    let walls = vec![
        wall(-1.6, 1.2, 9.5, 1.3),
        wall(-1.6, -1.3, 9.5, -1.2),
        wall(-1.6, -1.3, -1.5, 1.3),
    ];
    let mut closed = walls.clone();
    closed.push(wall(3.0, -1.2, 3.2, 1.2));
    let (open, closed) = (World { boxes: walls }, World { boxes: closed });
    let target = pose(6.0, 0.0, 0.0);
    let world_at = |t: f64| if t < 8.0 { &closed } else { &open };
    let r = run_in(&world_at, pose(0.0, 0.0, 0.0), target, 60.0, 1);
    eprintln!("door: {:?}", Summary(&r));
    assert!(r.blocked > 1.0, "never reported Blocked: {:?}", Summary(&r));
    // The closed door was never touched, and the base went on once it opened.
    let before: f64 = r.trace[..(8.0 / DT) as usize]
        .iter()
        .map(|p| closed.clearance(&kb().base, *p))
        .fold(f64::INFINITY, f64::min);
    assert!(before > 0.06, "closest to the door {before}");
    assert_reached(&r, target, 0.1);
}

#[test]
fn turns_in_place_the_long_way_round_an_obstacle() {
    // At the target position, a box by the front-left corner: turning +90° the short
    // way would hit it, −270° is free.
    let world = World {
        boxes: vec![wall(0.45, 0.45, 0.8, 0.8)],
    };
    let target = pose(0.0, 0.0, 90.0);
    let r = run(&world, pose(0.0, 0.0, 0.0), target, 30.0, 1);
    eprintln!("long way round: {:?}", Summary(&r));
    assert_reached(&r, target, 0.06);
    assert!(
        r.trace.iter().any(|p| p.theta < -1.0),
        "turned the short way"
    );
}

#[test]
fn rotation_room_matches_a_brute_force_sweep() {
    let kb = kb();
    let mut nav = navigator(&kb);
    let mut seed = 12345u64;
    let mut rnd = || {
        seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (seed >> 11) as f64 / (1u64 << 53) as f64
    };
    let (f, r, w, m) = (
        kb.base.outline_front,
        kb.base.outline_rear,
        kb.base.outline_half_width,
        nav.margin(),
    );
    let inside = |x: f64, y: f64| x >= -r - m && x <= f + m && y.abs() <= w + m;
    for _ in 0..300 {
        let (x, y) = (2.0 * rnd() - 1.0, 2.0 * rnd() - 1.0);
        if inside(x, y) {
            continue;
        }
        nav.tracker.near[0] = [x, y];
        nav.tracker.near_len = 1;
        let (ccw, cw) = nav.tracker.rotation_room();
        // Brute force: the first angle, in 0.1 mrad steps, at which the point enters.
        let first = |sign: f64| {
            (1..=62_832)
                .map(|k| f64::from(k) * 1e-4)
                .find(|t| {
                    let a = -sign * t; // the point turns the other way in R_B
                    inside(a.cos() * x - a.sin() * y, a.sin() * x + a.cos() * y)
                })
                .unwrap_or(TAU)
        };
        assert!(
            (ccw - first(1.0)).abs() < 2e-4,
            "({x}, {y}): ccw {ccw} vs {}",
            first(1.0)
        );
        assert!(
            (cw - first(-1.0)).abs() < 2e-4,
            "({x}, {y}): cw {cw} vs {}",
            first(-1.0)
        );
    }
}

#[test]
fn obstacle_set_capacity_and_distance() {
    let g = kb().base;
    let mut set = ObstacleSet::new();
    assert_eq!(set.nearest_to_outline(&g), f64::INFINITY);
    for k in 0..OBSTACLE_CAPACITY + 5 {
        set.push(2.0 + k as f64 * 1e-3, 0.0);
    }
    assert_eq!(set.len(), OBSTACLE_CAPACITY);
    assert_eq!(set.dropped(), 5);
    assert!(!set.push(f64::NAN, 0.0));
    assert_eq!(set.dropped(), 6);
    set.clear();
    assert!(set.is_empty() && set.dropped() == 0);
    set.push(g.outline_front + 0.3, 0.0);
    assert!((set.nearest_to_outline(&g) - 0.3).abs() < 1e-6);
    set.push(0.0, -g.outline_half_width - 0.1);
    assert!((set.nearest_to_outline(&g) - 0.1).abs() < 1e-6);
    set.push(-g.outline_rear - 0.3, g.outline_half_width + 0.4);
    assert!((set.nearest_to_outline(&g) - 0.1).abs() < 1e-6);
    set.push(0.1, 0.1);
    assert_eq!(set.nearest_to_outline(&g), 0.0);
    // Carrying: the base moved 1 m forward and turned 90° left; a point 2 m ahead of
    // the old pose is 1 m ahead of the new one and now on its right.
    let mut set = ObstacleSet::new();
    set.push(2.0, 0.0);
    set.carry(pose(0.0, 0.0, 0.0), pose(1.0, 0.0, 90.0));
    let p = set.points()[0];
    assert!(
        (f64::from(p[0])).abs() < 1e-6 && (f64::from(p[1]) + 1.0).abs() < 1e-6,
        "{p:?}"
    );
}

#[test]
fn inputs_that_are_not_finite_stop_the_base() {
    let kb = kb();
    let mut nav = navigator(&kb);
    let set = ObstacleSet::new();
    let target = pose(3.0, 0.0, 0.0);
    let mut cmd = nav.step(pose(0.0, 0.0, 0.0), target, &set, DT);
    for _ in 1..200 {
        cmd = nav.step(pose(0.0, 0.0, 0.0), target, &set, DT);
    }
    assert!(cmd.v > 0.2, "{cmd:?}");
    // A dt that is not positive repeats the last command.
    assert_eq!(nav.step(pose(0.0, 0.0, 0.0), target, &set, 0.0), cmd);
    assert_eq!(nav.step(pose(0.0, 0.0, 0.0), target, &set, f64::NAN), cmd);
    // A NaN pose: Blocked, decelerating within a_max.
    let bad = Pose2 {
        x: f64::NAN,
        ..Pose2::default()
    };
    let next = nav.step(bad, target, &set, DT);
    assert_eq!(next.state, NavState::Blocked);
    assert!(next.v < cmd.v && cmd.v - next.v <= kb.navigation.a_max * DT * (1.0 + 1e-9));
}

#[test]
fn a_new_target_restarts_and_sync_sets_the_reference() {
    let kb = kb();
    let mut nav = navigator(&kb);
    let world = World { boxes: vec![] };
    let first = run(&world, pose(0.0, 0.0, 0.0), pose(1.0, 0.0, 0.0), 30.0, 1);
    assert_reached(&first, pose(1.0, 0.0, 0.0), f64::INFINITY);
    // Reached is latched for a target; another target starts again.
    let set = ObstacleSet::new();
    let mut state = NavState::Driving;
    for _ in 0..4000 {
        state = nav
            .step(pose(0.0, 0.0, 0.0), pose(0.0, 0.0, 0.0), &set, DT)
            .state;
    }
    assert_eq!(state, NavState::Reached);
    let cmd = nav.step(pose(0.0, 0.0, 0.0), pose(2.0, 0.0, 0.0), &set, DT);
    assert_eq!(cmd.state, NavState::Driving);
    // Taking over a moving base: the limits start from its velocity.
    nav.sync_velocity(0.4, 0.0);
    let cmd = nav.step(pose(0.0, 0.0, 0.0), pose(2.0, 0.0, 0.0), &set, DT);
    assert!(
        (cmd.v - 0.4).abs() <= kb.navigation.a_max * DT * (1.0 + 1e-9),
        "{cmd:?}"
    );
}

/// Integrates a unicycle over one step.
fn drive_unicycle(p: Pose2, v: f64, omega: f64) -> Pose2 {
    let mid = p.theta + 0.5 * omega * DT;
    Pose2 {
        x: p.x + v * DT * mid.cos(),
        y: p.y + v * DT * mid.sin(),
        theta: rt_core::odometry::wrap_angle(p.theta + omega * DT),
    }
}

#[test]
fn without_a_plan_the_base_turns_towards_the_target_then_holds() {
    let kb = kb();
    let mut nav = navigator(&kb);
    // The planner is moved out and never run: no plan will come.
    let task = nav
        .detach_planner()
        .expect("the planner is inline at first");
    drop(task);
    assert!(nav.detach_planner().is_none(), "moved out once only");
    let set = ObstacleSet::new();
    let target = pose(-2.0, 1.0, 0.0); // behind, to the left
    let mut p = pose(0.0, 0.0, 0.0);
    let (mut turned, mut held) = (0, 0);
    for _ in 0..2000 {
        let cmd = nav.step(p, target, &set, DT);
        assert_eq!(cmd.v, 0.0, "no plan: no forward motion ({cmd:?})");
        match cmd.plan {
            PlanState::Turning => {
                assert!(cmd.omega >= 0.0, "the short way to the left: {cmd:?}");
                turned += 1;
            }
            PlanState::Holding => held += 1,
            other => panic!("{other:?} without a plan"),
        }
        p = drive_unicycle(p, cmd.v, cmd.omega);
    }
    let bearing = (target.y - p.y).atan2(target.x - p.x);
    assert!(turned > 100 && held > 100, "turned {turned}, held {held}");
    assert!(
        rt_core::odometry::wrap_angle(bearing - p.theta).abs() < 0.15,
        "faces the target: heading {:.3} vs bearing {bearing:.3}",
        p.theta
    );
    let last = nav.step(p, target, &set, DT);
    assert_eq!(
        (last.v, last.omega, last.plan),
        (0.0, 0.0, PlanState::Holding)
    );
}

#[test]
fn the_planner_thread_plans_and_a_stale_plan_is_not_followed() {
    let kb = kb();
    let mut nav = navigator(&kb);
    let task = nav
        .detach_planner()
        .expect("the planner is inline at first");
    let stop = Arc::new(AtomicBool::new(false));
    let planner = {
        let stop = Arc::clone(&stop);
        std::thread::spawn(move || task.run(&stop))
    };
    let set = ObstacleSet::new();
    let target = pose(5.0, 0.0, 0.0);
    let mut p = pose(0.0, 0.0, 0.0);
    let mut following = 0;
    // 1 s at the loop's pace: the plans come from the thread.
    for _ in 0..200 {
        let cmd = nav.step(p, target, &set, DT);
        if cmd.plan == PlanState::Following {
            following += 1;
        }
        p = drive_unicycle(p, cmd.v, cmd.omega);
        std::thread::sleep(Duration::from_secs_f64(DT));
    }
    stop.store(true, Ordering::Release);
    let summary = planner.join().unwrap();
    assert!(summary.rounds >= 5, "{summary:?}");
    assert!(
        following > 100,
        "followed plans in {following} of 200 steps"
    );
    assert!(p.x > 0.05, "the base drove: {p:?}");
    // The planner has stopped: after PLAN_MAX_AGE the plan is not followed; the base stops
    // within the acceleration limit.
    let mut last = nav.step(p, target, &set, DT);
    let steps = ((PLAN_MAX_AGE + 2.0) / DT) as usize;
    for _ in 0..steps {
        last = nav.step(p, target, &set, DT);
        p = drive_unicycle(p, last.v, last.omega);
    }
    assert_eq!(last.plan, PlanState::Holding, "{last:?}");
    assert_eq!((last.v, last.omega), (0.0, 0.0));
}
