//! Shared mode (paper §3.3): the operator's body velocity (v, ω) passes through the
//! obstacle avoidance of the tracker. The base slows so that it can stop before the
//! outline comes within `proximity_stop` of an obstacle along the commanded motion, bends
//! ω towards a free nearby curvature when the commanded one is blocked, and never drives
//! into an obstacle; turning in place and backing away stay allowed where they are free.
//!
//! The motion (v, ω) held for a while moves the base along an arc (a turn in place when
//! v = 0). It is measured by λ, the distance the fastest point of the outline grown by the
//! margin travels (at most |v| + |ω|·ρ, ρ its farthest corner), so that one length covers
//! driving, curving and turning in place, the base being a rectangle and not a disc. Along
//! it the outline is checked every [`ARC_STEP`] of λ against the points seen this cycle
//! (the tracker's working set), then the first step that fails is bisected. A step fails
//! when a point comes within the distance kept of the outline *and* closer than it is now:
//! a point already that close does not freeze every motion, backing away from it stays
//! free (the proximity rule of the safety filter still stops a motion towards it).
//!
//! - **Slow.** λ_free, the travel before a point comes within `proximity_stop`, limits
//!   the speed along the arc to √(2·a·(λ_free − [`SETTLE`])), a = [`PLAN_FRACTION`] of
//!   `a_max` (and of `α_max`·ρ for the turning share), as the navigation limits v by its
//!   free run; v and ω are scaled together, keeping the operator's curvature.
//! - **Steer**, driving forward only: when the commanded arc is free for less than
//!   [`STEER_AHEAD`] of path, the candidates bend its curvature by 10°, 20°, 30° per metre
//!   ([`STEER_OFFSETS`]), smallest first, on the side of the last bend first; the first one
//!   that keeps `navigation.clearance` from every point for [`STEER_PASS`] more than the
//!   commanded arc is followed (at the operator's v, then slowed as above), else the
//!   command keeps its own arc and only slows. The bend ends as soon as the commanded arc
//!   is free again.
//! - **Never into an obstacle**: at the stop distance λ_free is 0 and so is the speed
//!   towards the obstacle; the immediate stop of the proximity rule stays behind it.
//!
//! Bounded work: at most 1 + 2 × [`STEER_OFFSETS`] sweeps of at most 2 × 2.5 m /
//! [`ARC_STEP`] steps (plus the bisection), each a pass over the points seen; no
//! allocation.

use super::candidates::ARC_STEP;
use super::drive::PLAN_FRACTION;
use super::{NavCore, RAY_LENGTH};
use rt_core::sensing::ObstacleSet;

/// Curvature offsets of the steering candidates, as a heading change per metre (rad/m):
/// 10°, 20°, 30°, each to both sides.
pub const STEER_OFFSETS: [f64; 3] = [
    10.0 * std::f64::consts::PI / 180.0,
    20.0 * std::f64::consts::PI / 180.0,
    30.0 * std::f64::consts::PI / 180.0,
];

/// Steering starts when the commanded arc is free for less than this (m of path)...
pub const STEER_AHEAD: f64 = 1.0;

/// ...and follows a candidate only if it is free this much farther (m of path): enough
/// to pass a box beside the way with the whole outline. A wall across the way, which no
/// bend of at most 30°/m escapes over that run, is not steered at.
pub const STEER_PASS: f64 = 1.5;

/// The base settles this far (m of λ) before the stop distance: the proximity rule's
/// linear slow-down would otherwise make the last centimetres take for ever.
const SETTLE: f64 = 0.01;

/// Bisections of the first step that fails (the free travel to ARC_STEP / 2⁴ = 6 mm).
const REFINE: usize = 4;

/// The shared-mode filter's output for one cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SharedCommand {
    /// Forward speed of O_B (m/s).
    pub v: f64,
    /// Yaw rate (rad/s).
    pub omega: f64,
    /// The filter slowed the command (its speed along the arc was limited).
    pub slowed: bool,
    /// The filter bent ω away from the operator's command (by this curvature, 1/m).
    pub steered: f64,
}

impl SharedCommand {
    /// Whether the filter slowed or steered the operator's command.
    pub fn limited(&self) -> bool {
        self.slowed || self.steered != 0.0
    }
}

impl NavCore {
    /// The shared-mode filter: the operator's (v, ω) (already checked finite and within
    /// the limits) through the avoidance of `obstacles` (R_B at `pose`). `side` is the
    /// sign of the last steering (0: none), updated.
    pub(super) fn shared(
        &mut self,
        v: f64,
        omega: f64,
        obstacles: &ObstacleSet,
        side: &mut f64,
    ) -> SharedCommand {
        let mut out = SharedCommand {
            v,
            omega,
            slowed: false,
            steered: 0.0,
        };
        if !(v.is_finite() && omega.is_finite()) || (v == 0.0 && omega == 0.0) {
            out.v = 0.0;
            out.omega = 0.0;
            *side = 0.0;
            return out;
        }
        let horizon = self.lookahead.max(RAY_LENGTH);
        // The points a sweep of the longest run can reach.
        let reach = self.corner + self.margin + STEER_AHEAD + STEER_PASS;
        self.collect_seen(obstacles, (reach * reach).max(self.near_radius_sq));
        let length = self.travel(v, omega, horizon);
        let mut free = self.free_along(v, omega, length, self.proximity_stop);
        // The run (m of path) the commanded arc is free for.
        let run = free * v.abs() / (v.abs() + omega.abs() * (self.corner + self.margin));
        if v > 0.0
            && run < STEER_AHEAD
            && let Some((w, k, f)) = self.steer_shared(v, omega, run + STEER_PASS, *side)
        {
            out.omega = w;
            out.steered = k;
            free = f;
        }
        *side = if out.steered == 0.0 {
            0.0
        } else {
            out.steered.signum()
        };
        let k = self.shared_scale(out.v, out.omega, free);
        if k < 1.0 {
            out.slowed = true;
            out.v *= k;
            out.omega *= k;
        }
        out
    }

    /// The first steering candidate free over a run of `needed` (m of path), smallest
    /// bend first, on the side `side` first: its yaw rate, curvature offset and free
    /// travel (λ, m).
    fn steer_shared(&self, v: f64, omega: f64, needed: f64, side: f64) -> Option<(f64, f64, f64)> {
        let first = if side < 0.0 || (side == 0.0 && omega < 0.0) {
            -1.0
        } else {
            1.0
        };
        for dk in STEER_OFFSETS {
            for sign in [first, -first] {
                let w = (omega + sign * dk * v).clamp(-self.omega_max, self.omega_max);
                if w == omega {
                    continue; // at the yaw rate limit: no bend that way
                }
                let length = self.travel(v, w, needed);
                // Free keeping the clearance, so free keeping the stop distance as well.
                if self.free_along(v, w, length, self.clearance) >= length {
                    return Some((w, (w - omega) / v, length));
                }
            }
        }
        None
    }

    /// The travel λ (m) of the motion (v, ω) over a run of `run` (m of path; a turn in
    /// place: λ = `run`), at most twice `run` (a bound on the work of a sweep).
    fn travel(&self, v: f64, omega: f64, run: f64) -> f64 {
        let n = v.abs() + omega.abs() * (self.corner + self.margin);
        if v == 0.0 {
            run
        } else {
            (run * n / v.abs()).min(2.0 * run)
        }
    }

    /// The factor (0..=1) on (v, ω) that lets the base stop within the free travel `free`
    /// (λ, m, before a point comes within the stop distance), [`SETTLE`] short of it.
    fn shared_scale(&self, v: f64, omega: f64, free: f64) -> f64 {
        let rho = self.corner + self.margin;
        let n = v.abs() + omega.abs() * rho;
        if n <= 0.0 {
            return 1.0;
        }
        // Deceleration along λ when v and ω decelerate together, each within its limit.
        let (vs, ws) = (v.abs() / n, omega.abs() * rho / n);
        let mut a = f64::INFINITY;
        if vs > 0.0 {
            a = a.min(self.a_max / vs);
        }
        if ws > 0.0 {
            a = a.min(self.alpha_max * rho / ws);
        }
        let limit = (2.0 * PLAN_FRACTION * a * (free - SETTLE).max(0.0)).sqrt();
        (limit / n).min(1.0)
    }

    /// How far (λ, m, up to `length`) the base can move with (v, ω) before a point of the
    /// working set comes within `keep` (m) of the outline, and closer than it is now.
    pub(super) fn free_along(&self, v: f64, omega: f64, length: f64, keep: f64) -> f64 {
        let rho = self.corner + self.margin;
        let n = v.abs() + omega.abs() * rho;
        if n <= 0.0 {
            return length;
        }
        let (vh, wh) = (v / n, omega / n);
        let steps = (length / ARC_STEP).ceil().max(1.0) as usize;
        let ds = length / steps as f64;
        let mut last_free = 0.0;
        for k in 1..=steps {
            let s = k as f64 * ds;
            if self.approaches(vh, wh, s, keep) {
                let (mut lo, mut hi) = (last_free, s);
                for _ in 0..REFINE {
                    let mid = 0.5 * (lo + hi);
                    if self.approaches(vh, wh, mid, keep) {
                        hi = mid;
                    } else {
                        lo = mid;
                    }
                }
                return lo;
            }
            last_free = s;
        }
        length
    }

    /// Whether, after λ = `s` along the unit motion (vh, wh), a point of the working set is
    /// within `keep` of the outline and closer to it than at the start.
    fn approaches(&self, vh: f64, wh: f64, s: f64, keep: f64) -> bool {
        let th = wh * s;
        let (x, y) = if wh.abs() > 1e-12 {
            let r = vh / wh;
            (r * th.sin(), r * (1.0 - th.cos()))
        } else {
            (vh * s, 0.0)
        };
        let (c, sn) = (th.cos(), th.sin());
        let m2 = keep * keep;
        self.near().iter().any(|p| {
            let (dx, dy) = (p[0] - x, p[1] - y);
            let d2 = self.outline_distance_sq(c * dx + sn * dy, -sn * dx + c * dy);
            d2 < m2 && d2 < self.outline_distance_sq(p[0], p[1]) - 1e-12
        })
    }

    /// The squared distance (m²) from the outline to a point (a, b) in its own frame; 0
    /// inside.
    fn outline_distance_sq(&self, a: f64, b: f64) -> f64 {
        let ex = (a - self.front).max(-self.rear - a).max(0.0);
        let ey = (b.abs() - self.half_width).max(0.0);
        ex * ex + ey * ey
    }
}
