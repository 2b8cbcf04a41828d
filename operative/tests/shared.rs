//! OLMRA's shared mode with a fake base card: the operator's velocity through the obstacle
//! avoidance. Boxes in R_A are seen by a laser scan cast from the odometry pose every
//! cycle (the fake card's wheels do exactly what they are told, so the odometry is the
//! truth here); the distance from the outline to them is measured on the same pose.

mod common;

use common::BaseRig;
use operative::OperativeLayer as _;
use operative::supervision::Rejection;
use rt_core::frames::{BaseCommand, LaserScan, status};
use rt_core::requests::{BaseCmdKind, Mode};

const MS: u64 = 1_000_000;

/// An axis-aligned box in R_A: [x_min, y_min, x_max, y_max] (m).
type Aabb = [f64; 4];

/// The laser scan the boxes give at the odometry pose.
fn scan_of(rig: &BaseRig, boxes: &[Aabb]) -> LaserScan {
    let l = &rig.kb.laser;
    let p = rig.olmra.pose();
    let (c, s) = (p.theta.cos(), p.theta.sin());
    let (ox, oy) = (
        p.x + c * l.pose.x - s * l.pose.y,
        p.y + s * l.pose.x + c * l.pose.y,
    );
    let mut scan = LaserScan {
        header: rt_core::frames::Header::new(0, 0, rig.now),
        angle_min: -l.fov as f32 / 2.0,
        angle_increment: (l.fov / (l.beams - 1) as f64) as f32,
        range_min: l.range_min as f32,
        range_max: l.range_max as f32,
        count: l.beams as u32,
        ..LaserScan::default()
    };
    for i in 0..l.beams {
        let a = p.theta
            + l.pose.heading
            + f64::from(scan.angle_min)
            + i as f64 * f64::from(scan.angle_increment);
        let (dx, dy) = (a.cos(), a.sin());
        let mut r = l.range_max;
        for b in boxes {
            // Slabs: the entry distance along the ray, if it enters the box ahead.
            let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
            for (o, d, lo, hi) in [(ox, dx, b[0], b[2]), (oy, dy, b[1], b[3])] {
                if d.abs() < 1e-12 {
                    if o < lo || o > hi {
                        t0 = f64::INFINITY;
                    }
                } else {
                    let (ta, tb) = ((lo - o) / d, (hi - o) / d);
                    t0 = t0.max(ta.min(tb));
                    t1 = t1.min(ta.max(tb));
                }
            }
            if t0 <= t1 {
                r = r.min(t0);
            }
        }
        scan.ranges[i] = r as f32;
    }
    scan
}

/// The distance from the outline at the odometry pose to the nearest box (m; 0 when they
/// overlap), measured on points of the outline every 5 mm.
fn gap(rig: &BaseRig, boxes: &[Aabb]) -> f64 {
    let g = &rig.kb.base;
    let p = rig.olmra.pose();
    let (c, s) = (p.theta.cos(), p.theta.sin());
    let (f, r, w) = (g.outline_front, g.outline_rear, g.outline_half_width);
    let mut best = f64::INFINITY;
    let corners = [[f, -w], [f, w], [-r, w], [-r, -w], [f, -w]];
    for e in corners.windows(2) {
        let n = 200;
        for k in 0..=n {
            let t = f64::from(k) / f64::from(n);
            let (bx, by) = (
                e[0][0] + t * (e[1][0] - e[0][0]),
                e[0][1] + t * (e[1][1] - e[0][1]),
            );
            let (x, y) = (p.x + c * bx - s * by, p.y + s * bx + c * by);
            for b in boxes {
                let ex = (b[0] - x).max(x - b[2]).max(0.0);
                let ey = (b[1] - y).max(y - b[3]).max(0.0);
                best = best.min(ex.hypot(ey));
            }
        }
    }
    best
}

/// One cycle: the scan of the boxes, then `cmd` (when given), then the step.
fn step_with(rig: &mut BaseRig, boxes: &[Aabb], cmd: Option<BaseCommand>) {
    let scan = scan_of(rig, boxes);
    rig.io.set_laser(&scan);
    if let Some(c) = cmd {
        rig.send(c);
    }
    rig.step();
}

/// Streams shared-mode commands for `secs`, one per cycle; returns the smallest gap seen
/// and whether the proximity stop ever held the base.
fn drive_shared(rig: &mut BaseRig, boxes: &[Aabb], v: f64, w: f64, secs: f64) -> (f64, bool) {
    let (mut closest, mut proximity) = (f64::INFINITY, false);
    for _ in 0..(secs * 1e9 / rig.period as f64) as usize {
        let c = rig.shared(v, w);
        step_with(rig, boxes, Some(c));
        closest = closest.min(gap(rig, boxes));
        proximity |= rig.io.state().flags & status::PROXIMITY_STOP != 0;
    }
    (closest, proximity)
}

fn still(rig: &BaseRig) -> bool {
    let s = rig.io.state();
    s.cmd_right == 0.0 && s.cmd_left == 0.0
}

/// Stopped or nearly: the commanded body speed below 1 cm/s and 0.01 rad/s. The last
/// centimetres before the stop distance go slowly: the proximity rule's linear slow-down
/// multiplies the filter's output.
fn settled(rig: &BaseRig) -> bool {
    let (s, g) = (rig.io.state(), &rig.kb.base);
    let v = 0.5 * g.wheel_radius * (s.cmd_right + s.cmd_left);
    let w = 0.5 * g.wheel_radius * (s.cmd_right - s.cmd_left) / g.half_track;
    v.abs() < 0.01 && w.abs() < 0.01
}

/// A wall across the way, 2.3 m ahead of the outline.
const WALL: [Aabb; 1] = [[3.0, -5.0, 3.2, 5.0]];

#[test]
fn shared_full_speed_at_a_wall_stops_short_of_it() {
    let mut rig = BaseRig::new();
    rig.warm_up();
    let (vmax, stop) = (rig.kb.navigation.v_max, rig.kb.safety.proximity_stop);
    // The commanded speed, cycle by cycle, and how hard the base is made to brake over
    // 0.1 s (the odometry, so the limit, moves with the encoder frames, every few cycles).
    let (mut closest, mut proximity) = (f64::INFINITY, false);
    let dt = rig.period as f64 * 1e-9;
    let window = (0.1 / dt) as usize;
    let (mut speeds, mut braking) = (Vec::new(), 0.0f64);
    for _ in 0..(10.0 / dt) as usize {
        let c = rig.shared(vmax, 0.0);
        step_with(&mut rig, &WALL, Some(c));
        closest = closest.min(gap(&rig, &WALL));
        let s = rig.io.state();
        proximity |= s.flags & status::PROXIMITY_STOP != 0;
        speeds.push(0.5 * rig.kb.base.wheel_radius * (s.cmd_right + s.cmd_left));
        if speeds.len() > window {
            let n = speeds.len();
            braking = braking.max((speeds[n - 1 - window] - speeds[n - 1]) / (window as f64 * dt));
        }
    }
    let s = *rig.io.state();
    let end = gap(&rig, &WALL);
    let a_max = rig.kb.navigation.a_max;
    eprintln!("hardest braking over 0.1 s: {braking:.3} m/s² (a_max {a_max})");
    eprintln!(
        "shared at a wall: closest {closest:.4} m, at the end {end:.4} m (stop distance \
         {stop} m), x {:.3}, limited in {} cycles",
        s.x,
        rig.olmra.shared_limited_cycles()
    );
    assert_eq!(s.mode, Mode::Direct.code());
    assert_ne!(s.flags & status::SHARED, 0, "{s:?}");
    assert_ne!(s.flags & status::SHARED_LIMITED, 0, "{s:?}");
    assert!(settled(&rig), "stopping at the wall: {s:?}");
    assert!(
        closest >= stop - 0.005,
        "never within the stop distance: {closest} m"
    );
    assert!(end < stop + 0.05, "it drove up to the wall: {end} m");
    assert!(
        !proximity,
        "the filter stopped it, not the proximity rule's immediate stop"
    );
    assert!(s.theta.abs() < 1e-6, "no steering at a wall head-on: {s:?}");
    assert!(rig.olmra.shared_limited_cycles() > 100);
}

#[test]
fn shared_bends_around_a_box_slightly_to_one_side() {
    let mut rig = BaseRig::new();
    rig.warm_up();
    let (vmax, stop) = (rig.kb.navigation.v_max, rig.kb.safety.proximity_stop);
    // The box covers the right quarter of the path: its left edge 0.15 m right of the
    // centre line, the outline 0.34 m.
    let boxes = [[3.0, -1.5, 3.5, -0.15]];
    let (closest, _) = drive_shared(&mut rig, &boxes, vmax, 0.0, 20.0);
    let s = *rig.io.state();
    eprintln!(
        "shared past a box: closest {closest:.4} m, pose ({:.3}, {:.3}, {:.1}°), limited in \
         {} cycles",
        s.x,
        s.y,
        s.theta.to_degrees(),
        rig.olmra.shared_limited_cycles()
    );
    assert!(closest >= stop - 0.005, "closest {closest} m");
    assert!(
        s.x > 3.5 + rig.kb.base.outline_rear,
        "the base passed the box: {s:?}"
    );
    assert!(s.y > 0.3, "on its left: {s:?}");
    assert!(!still(&rig), "still driving: {s:?}");
}

#[test]
fn shared_backing_away_from_the_wall_is_allowed_and_forward_is_not() {
    let mut rig = BaseRig::new();
    rig.warm_up();
    let vmax = rig.kb.navigation.v_max;
    drive_shared(&mut rig, &WALL, vmax, 0.0, 10.0);
    assert!(settled(&rig));
    let at_wall = rig.olmra.pose().x;
    drive_shared(&mut rig, &WALL, 0.2, 0.0, 1.0);
    assert!(settled(&rig), "forward stays refused: {:?}", rig.io.state());
    assert!((rig.olmra.pose().x - at_wall).abs() < 0.01);
    drive_shared(&mut rig, &WALL, -0.2, 0.0, 1.0);
    let s = *rig.io.state();
    assert!(s.cmd_right < 0.0 && s.cmd_left < 0.0, "{s:?}");
    assert!(rig.olmra.pose().x < at_wall - 0.1, "it backed away: {s:?}");
    assert_eq!(s.flags & status::PROXIMITY_STOP, 0);
}

#[test]
fn shared_turning_in_place_beside_a_wall_checks_the_corners() {
    let mut rig = BaseRig::new();
    rig.warm_up();
    let wmax = rig.kb.navigation.omega_max;
    let stop = rig.kb.safety.proximity_stop;
    // A wall along the left side, 0.15 m from it: farther than the stop distance, so a
    // round base would turn here freely; this one's corners sweep a circle of 0.78 m.
    let w = rig.kb.base.outline_half_width + stop + 0.03;
    let wall = [[-3.0, w, 4.0, w + 0.2]];
    // Counter-clockwise: the front-left corner swings into the wall, where the laser sees
    // it. (Clockwise, the rear-left corner would: the laser does not see beside the rear
    // and this rig's sonar belt is silent, so this test cannot check that side.)
    let (closest, proximity) = drive_shared(&mut rig, &wall, 0.0, wmax, 3.0);
    let turned = rig.olmra.pose().theta;
    assert!(
        !proximity,
        "the filter's sweep stopped the turn, not the proximity rule's immediate stop"
    );
    eprintln!(
        "turn in place beside the wall: {:.1}°, closest {closest:.4} m",
        turned.to_degrees()
    );
    assert!(turned < 0.3, "not round: {turned} rad");
    assert_ne!(
        rig.io.state().flags & status::SHARED_LIMITED,
        0,
        "the filter's sweep of the corners holds the turn"
    );
    assert!(closest >= stop - 0.005, "closest {closest} m");
    assert!(settled(&rig), "{:?}", rig.io.state());
    // In the open it turns freely.
    let before = rig.olmra.pose().theta;
    drive_shared(&mut rig, &[], 0.0, wmax, 2.0);
    let turned = rig.olmra.pose().theta - before;
    assert!(turned > 1.0, "turns freely in the open: {turned} rad");
}

#[test]
fn shared_rejects_bad_commands_like_velocity() {
    let mut rig = BaseRig::new();
    rig.warm_up();
    let (vmax, wmax) = (rig.kb.navigation.v_max, rig.kb.navigation.omega_max);
    let bad = [
        (f64::NAN, 0.0, Rejection::NotFinite),
        (0.1, f64::NAN, Rejection::NotFinite),
        (f64::INFINITY, 0.0, Rejection::NotFinite),
        (vmax * 1.01, 0.0, Rejection::OutOfRange),
        (-vmax * 1.01, 0.0, Rejection::OutOfRange),
        (0.0, -wmax * 1.01, Rejection::OutOfRange),
    ];
    for (i, (v, w, why)) in bad.into_iter().enumerate() {
        let c = rig.shared(v, w);
        rig.send(c);
        rig.steps(3);
        let s = *rig.io.state();
        assert_eq!(s.rejected, i as u64 + 1, "command {i} not counted");
        assert_eq!(rig.olmra.last_rejection(), Some(why), "command {i}");
        assert_ne!(s.mode, Mode::Direct.code());
        assert_eq!(s.flags & status::SHARED, 0);
        assert!(still(&rig));
    }
    let mut stale = rig.shared(0.1, 0.0);
    stale.header.stamp_ns -= (rig.kb.safety.command_max_age * 1e9) as u64 + MS;
    rig.send(stale);
    rig.steps(3);
    assert_eq!(rig.olmra.last_rejection(), Some(Rejection::Stale));
    assert_eq!(rig.card.angle_moved(), 0.0);
    assert_eq!(rig.olmra.counter_values().rejected, rig.io.state().rejected);
}

#[test]
fn shared_watchdog_stops_the_base_when_commands_stop() {
    let mut rig = BaseRig::new();
    rig.warm_up();
    drive_shared(&mut rig, &[], 0.3, 0.1, 1.0);
    let s = *rig.io.state();
    assert_ne!(s.flags & status::SHARED, 0);
    assert_eq!(s.flags & status::SHARED_LIMITED, 0, "nothing in the way");
    assert!(s.cmd_right > 0.0, "{s:?}");
    let last_stamp = rig.now - rig.period;
    let wd = (rig.kb.safety.command_watchdog * 1e9) as u64;
    let mut zero_at = None;
    for _ in 0..200 {
        let t = rig.now;
        step_with(&mut rig, &[], None);
        if still(&rig) {
            zero_at = Some(t);
            break;
        }
    }
    let zero_at = zero_at.expect("the watchdog never fired");
    assert!(zero_at - last_stamp >= wd, "fired early");
    assert!(zero_at - last_stamp <= wd + 2 * rig.period, "fired late");
    let s = *rig.io.state();
    assert_eq!(s.mode, Mode::Stopped.code());
    assert_ne!(s.flags & status::WATCHDOG, 0);
    assert_eq!(s.flags & status::SHARED, 0, "no longer in shared mode");
}

/// Velocity → Shared → Target → Shared while moving: the wheel commands never change by
/// more than the wheel acceleration limit allows in one cycle.
#[test]
fn switching_modes_mid_motion_keeps_the_wheel_ramps() {
    let mut rig = BaseRig::new();
    rig.warm_up();
    let g = rig.kb.base.clone();
    let step = g.wheel_accel_max * rig.period as f64 * 1e-9;
    let mut prev = (0.0, 0.0);
    let mut biggest = 0.0f64;
    let mut check = |rig: &BaseRig, what: &str| {
        let s = rig.io.state();
        let d = (s.cmd_right - prev.0)
            .abs()
            .max((s.cmd_left - prev.1).abs());
        assert!(
            d <= step + 1e-9,
            "{what}: the wheel command jumped by {d} rad/s (limit {step}) {s:?}"
        );
        biggest = biggest.max(d);
        prev = (s.cmd_right, s.cmd_left);
    };
    for _ in 0..200 {
        let c = rig.velocity(0.4, 0.3);
        step_with(&mut rig, &[], Some(c));
        check(&rig, "velocity");
    }
    for _ in 0..200 {
        let c = rig.shared(0.2, -0.4);
        step_with(&mut rig, &[], Some(c));
        check(&rig, "shared");
    }
    let mut t = rig.command(BaseCmdKind::Target.code());
    let p = rig.olmra.pose();
    t.target = [
        p.x + 3.0 * p.theta.cos(),
        p.y + 3.0 * p.theta.sin(),
        p.theta,
    ];
    rig.send(t);
    for _ in 0..300 {
        step_with(&mut rig, &[], None);
        check(&rig, "target");
    }
    assert_eq!(rig.io.state().mode, Mode::Target.code());
    assert!(!still(&rig), "moving when leaving the target");
    rig.renew = None;
    for _ in 0..200 {
        let c = rig.shared(-0.3, 0.5);
        step_with(&mut rig, &[], Some(c));
        check(&rig, "shared again");
    }
    assert_ne!(rig.io.state().flags & status::SHARED, 0);
    eprintln!("largest wheel command change per cycle: {biggest:.4} rad/s (limit {step:.4})");
}
