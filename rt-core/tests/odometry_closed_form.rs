//! Odometry (`rt_core::odometry`, paper eq. 3-7) against an independent closed form.
//!
//! Constant wheel speeds ω_R, ω_L (rad/s) held for a time T move a differential-drive base
//! along an exact circular arc: wheel rim speeds v_R = r·ω_R, v_L = r·ω_L (r the wheel
//! radius), body speed v = (v_R + v_L)/2, yaw rate ω = (v_R − v_L)/(2L) (L the half track),
//! and the instantaneous centre of curvature lies R = L·(v_R + v_L)/(v_R − v_L) = v/ω to the
//! left of the base. From (x0, y0, θ0):
//!
//! ```text
//! θ(T) = θ0 + ωT
//! x(T) = x0 + R·(sin θ(T) − sin θ0)
//! y(T) = y0 − R·(cos θ(T) − cos θ0)
//! ```
//!
//! a straight line when v_R = v_L, a turn in place when v_R = −v_L. The test drives
//! [`Odometry::step`] with the wheel advances of small time steps h and compares its final
//! pose with that arc. None of this reuses `step()`'s update.
//!
//! Tolerance: per step the base advances d = v·h along the arc while turning δ = ω·h. The
//! exact displacement of one step is a chord of length 2R·sin(δ/2) = d·(1 − δ²/24 + …) in
//! the direction of the mid-step heading; any one-step integrator that moves d along a
//! heading of that step (its start, middle or end) is off by at most d·|δ|/2 in direction
//! and d·δ²/24 in length. Over N = T/h steps the position error is therefore at most
//! |v|·T·(|δ|/2 + δ²/24) (first order in h), and the heading, a plain sum of the δ, is exact
//! up to rounding. The test also halves h and requires the position error to halve (a
//! first-order method converging to the arc), so the bound is not met by accident.

use rt_core::config::{BaseGeometry, KnowledgeBase};
use rt_core::odometry::{Odometry, Pose2, wrap_angle};
use std::f64::consts::PI;

/// The exact pose after constant wheel rim speeds `v_right`, `v_left` (m/s) for `t` (s).
fn closed_form(start: Pose2, v_right: f64, v_left: f64, half_track: f64, t: f64) -> Pose2 {
    let v = (v_right + v_left) / 2.0;
    let omega = (v_right - v_left) / (2.0 * half_track);
    let theta = start.theta + omega * t;
    let (x, y) = if v_right == v_left {
        // Straight line along θ0.
        (
            start.x + v * t * start.theta.cos(),
            start.y + v * t * start.theta.sin(),
        )
    } else {
        // Arc about the ICC, radius R (0 for a turn in place: the base does not move).
        let r = half_track * (v_right + v_left) / (v_right - v_left);
        (
            start.x + r * (theta.sin() - start.theta.sin()),
            start.y - r * (theta.cos() - start.theta.cos()),
        )
    };
    Pose2 {
        x,
        y,
        theta: wrap_angle(theta),
    }
}

/// One drive: wheel speeds (rad/s) held for `t` seconds from `start`.
#[derive(Debug, Clone, Copy)]
struct Drive {
    name: &'static str,
    omega_right: f64,
    omega_left: f64,
    t: f64,
    start: Pose2,
}

/// The pose `Odometry::step` reaches when fed the wheel advances of `n` steps of `t / n`.
fn integrate(g: &BaseGeometry, d: &Drive, n: u32) -> Pose2 {
    let h = d.t / f64::from(n);
    let mut odo = Odometry::new(g, d.start);
    let (dr, dl) = (
        d.omega_right * g.wheel_radius * h,
        d.omega_left * g.wheel_radius * h,
    );
    for _ in 0..n {
        odo.step(dl, dr);
    }
    odo.pose()
}

fn position_error(a: Pose2, b: Pose2) -> f64 {
    (a.x - b.x).hypot(a.y - b.y)
}

/// The discretisation bound of the module documentation, plus rounding.
fn bound(g: &BaseGeometry, d: &Drive, n: u32) -> f64 {
    let h = d.t / f64::from(n);
    let (vr, vl) = (
        d.omega_right * g.wheel_radius,
        d.omega_left * g.wheel_radius,
    );
    let v = (vr + vl) / 2.0;
    let delta = ((vr - vl) / (2.0 * g.half_track) * h).abs();
    v.abs() * d.t * (delta / 2.0 + delta * delta / 24.0) + 1e-9
}

fn drives(g: &BaseGeometry) -> Vec<Drive> {
    let w = g.wheel_speed_max;
    let at = |x, y, theta| Pose2 { x, y, theta };
    vec![
        Drive {
            name: "left arc (right wheel faster)",
            omega_right: 0.8 * w,
            omega_left: 0.4 * w,
            t: 6.0,
            start: Pose2::default(),
        },
        Drive {
            name: "right arc from an offset pose",
            omega_right: 0.3 * w,
            omega_left: 0.9 * w,
            t: 5.0,
            start: at(1.5, -2.0, 2.5),
        },
        Drive {
            name: "tight left arc, several turns, across ±π",
            omega_right: 0.6 * w,
            omega_left: -0.2 * w,
            t: 12.0,
            start: at(-0.4, 0.7, -3.0),
        },
        Drive {
            name: "straight line",
            omega_right: 0.7 * w,
            omega_left: 0.7 * w,
            t: 4.0,
            start: at(0.2, 0.3, 0.6),
        },
        Drive {
            name: "turn in place, counter-clockwise",
            omega_right: 0.5 * w,
            omega_left: -0.5 * w,
            t: 3.0,
            start: at(2.0, 1.0, 1.0),
        },
        Drive {
            name: "turn in place, clockwise",
            omega_right: -0.25 * w,
            omega_left: 0.25 * w,
            t: 7.0,
            start: at(0.0, 0.0, -0.3),
        },
        Drive {
            name: "reverse straight",
            omega_right: -0.5 * w,
            omega_left: -0.5 * w,
            t: 3.0,
            start: at(1.0, 1.0, -2.0),
        },
        Drive {
            name: "reverse arc",
            omega_right: -0.9 * w,
            omega_left: -0.5 * w,
            t: 5.0,
            start: at(0.0, 0.0, PI / 2.0),
        },
    ]
}

/// Steps per drive: h = 1 ms, as the base loop's period at 1 kHz.
const STEPS_PER_S: f64 = 1000.0;

#[test]
fn constant_wheel_speeds_follow_the_exact_arc() {
    let g = KnowledgeBase::embedded().base;
    for d in drives(&g) {
        let n = (d.t * STEPS_PER_S).round() as u32;
        let got = integrate(&g, &d, n);
        let (vr, vl) = (
            d.omega_right * g.wheel_radius,
            d.omega_left * g.wheel_radius,
        );
        let want = closed_form(d.start, vr, vl, g.half_track, d.t);
        let e_pos = position_error(got, want);
        let e_theta = wrap_angle(got.theta - want.theta).abs();
        let tol = bound(&g, &d, n);
        eprintln!(
            "{}: position error {e_pos:.2e} m (bound {tol:.2e} m), heading error {e_theta:.1e} rad",
            d.name
        );
        assert!(
            e_pos <= tol,
            "{}: position off by {e_pos:.3e} m (bound {tol:.3e} m): odometry {got:?}, arc {want:?}",
            d.name
        );
        assert!(
            e_theta <= 1e-9,
            "{}: heading off by {e_theta:.3e} rad: odometry {got:?}, arc {want:?}",
            d.name
        );
        // The drive really went somewhere (no case passes by standing still).
        let moved = position_error(want, d.start) + wrap_angle(want.theta - d.start.theta).abs();
        assert!(moved > 0.5, "{}: the case hardly moves", d.name);
    }
}

#[test]
fn the_error_is_first_order_in_the_step() {
    // On an arc, halving the step halves the distance to the exact pose: the odometry
    // converges to the closed form (a wrong radius or rate would leave an error that does
    // not shrink).
    let g = KnowledgeBase::embedded().base;
    for d in drives(&g) {
        let (vr, vl) = (
            d.omega_right * g.wheel_radius,
            d.omega_left * g.wheel_radius,
        );
        if vr == vl || vr == -vl {
            continue; // exact up to rounding: nothing to halve
        }
        let want = closed_form(d.start, vr, vl, g.half_track, d.t);
        let n = (d.t * 200.0).round() as u32;
        let e1 = position_error(integrate(&g, &d, n), want);
        let e2 = position_error(integrate(&g, &d, 2 * n), want);
        let ratio = e1 / e2;
        assert!(
            (1.8..=2.2).contains(&ratio),
            "{}: error {e1:.3e} m at h, {e2:.3e} m at h/2 (ratio {ratio:.2}, expected ~2)",
            d.name
        );
    }
}

#[test]
fn straight_and_in_place_are_exact() {
    // No curvature (a straight line) or no advance (a turn in place): every step lies on
    // the path, so only rounding separates the odometry from the closed form.
    let g = KnowledgeBase::embedded().base;
    for d in drives(&g) {
        let (vr, vl) = (
            d.omega_right * g.wheel_radius,
            d.omega_left * g.wheel_radius,
        );
        if vr != vl && vr != -vl {
            continue;
        }
        let n = (d.t * STEPS_PER_S).round() as u32;
        let got = integrate(&g, &d, n);
        let want = closed_form(d.start, vr, vl, g.half_track, d.t);
        assert!(
            position_error(got, want) < 1e-9,
            "{}: {got:?} vs {want:?}",
            d.name
        );
        assert!(
            wrap_angle(got.theta - want.theta).abs() < 1e-9,
            "{}: {got:?} vs {want:?}",
            d.name
        );
    }
}
