//! The search behind the position-only IKM and the workspace test (the rule is in the
//! [`point`](super::point) module doc): closed-form evaluations of approach directions
//! and of (q1, q5) pairs, then a damped least-squares descent within the limits.

use super::ik::IkError;
use super::{JOINT_ROW, LIMIT_TOLERANCE, Ulm, joint_distance, position};
use crate::frames::ARM_JOINTS;
use nalgebra::{Matrix3, Vector3};
use std::f64::consts::PI;

/// Tilt step of the in-plane sweep (rad): 1°.
const TILT_STEP: f64 = PI / 180.0;

/// Step of the tilt × azimuth grid around the plane (rad): 10°.
const GRID_STEP: f64 = 10.0 * PI / 180.0;

/// Step of the (q1, q5) grid of the joint-space search (rad): 3°.
const JOINT_GRID_STEP: f64 = 3.0 * PI / 180.0;

/// Least-violating candidates kept as starts of the descent.
const STARTS: usize = 16;

/// Quasi-random starts of the descent (a Halton sequence within the limits).
const HALTON_STARTS: usize = 24;

/// Iterations of one descent at most.
const DLS_ITERATIONS: usize = 80;

/// Iterations without a 1 % decrease of the residual after which a descent gives up.
const STALL_ITERATIONS: usize = 6;

/// Residual (m) at which a descent has converged.
const DLS_CONVERGED: f64 = 1e-11;

/// Violation of a candidate whose geometry has no real solution (plus its deficit).
pub(super) const UNREACHABLE: f64 = 100.0;

/// Outcome of the closed-form evaluation of one direction or (q1, q5) pair.
pub(super) struct Eval {
    /// The solution within the limits nearest the current configuration, and its distance.
    pub(super) best: Option<([f64; ARM_JOINTS], f64)>,
    /// Smallest total limit violation (rad) over the real branches, or UNREACHABLE + deficit.
    pub(super) violation: f64,
    /// The real branch of that smallest violation.
    closest: Option<[f64; ARM_JOINTS]>,
}

impl Eval {
    fn new() -> Self {
        Eval {
            best: None,
            violation: f64::INFINITY,
            closest: None,
        }
    }

    fn unreachable(deficit: f64) -> Self {
        Eval {
            violation: UNREACHABLE + deficit,
            ..Eval::new()
        }
    }
}

/// What the search found.
pub(super) struct Found {
    /// The configuration.
    pub(super) q: [f64; ARM_JOINTS],
    /// Its approach z_E.
    pub(super) approach: Vector3<f64>,
    /// Whether it came from the in-plane sweep.
    pub(super) in_plane: bool,
}

/// The approach direction at `tilt` from straight down, at azimuth `azimuth` (R_M).
fn direction(tilt: f64, azimuth: f64) -> Vector3<f64> {
    let (st, ct) = tilt.sin_cos();
    let (sa, ca) = azimuth.sin_cos();
    Vector3::new(st * ca, st * sa, -ct)
}

/// The radical inverse of `i` in base `b` (Halton sequence), in [0, 1).
fn radical_inverse(mut i: u32, b: u32) -> f64 {
    let (mut f, mut r) = (1.0, 0.0);
    while i > 0 {
        f /= f64::from(b);
        r += f * f64::from(i % b);
        i /= b;
    }
    r
}

/// Keeps the least-violating candidates in `starts`, ascending.
fn keep_least(starts: &mut [(f64, [f64; ARM_JOINTS])], e: &Eval) {
    let Some(q) = e.closest else { return };
    let n = starts.len();
    if n > 0 && e.violation < starts[n - 1].0 {
        let mut i = n - 1;
        starts[i] = (e.violation, q);
        while i > 0 && starts[i].0 < starts[i - 1].0 {
            starts.swap(i, i - 1);
            i -= 1;
        }
    }
}

impl Ulm {
    /// Keeps `q` in `e` if it is within the limits and nearer than the best so far, else
    /// records its limit violation.
    fn consider(&self, q: &[f64; ARM_JOINTS], current: &[f64; ARM_JOINTS], e: &mut Eval) {
        match self.wrap_config(q, current) {
            Some(qw) => {
                let d = joint_distance(&qw, current);
                if e.best.is_none_or(|(_, bd)| d < bd) {
                    e.best = Some((qw, d));
                }
                e.violation = 0.0;
            }
            None => {
                let v: f64 = (0..ARM_JOINTS).map(|j| self.limit_violation(j, q[j])).sum();
                // Rounding can leave a violation ≤ tolerance that the wrap refused.
                let v = v.max(LIMIT_TOLERANCE);
                if v < e.violation {
                    e.violation = v;
                    e.closest = Some(*q);
                }
            }
        }
    }

    /// All branches for approach `a` (unit) at point `p`: q1..q3 from W = p − d_eff·a, then
    /// θ5, θ6 from u = R_4ᵀ·a = (cos θ5·sin θ6, −cos θ6, sin θ5·sin θ6), q6 = current.
    pub(super) fn eval_direction(
        &self,
        p: &Vector3<f64>,
        a: &Vector3<f64>,
        current: &[f64; ARM_JOINTS],
    ) -> Eval {
        let w = p - a * self.d_eff;
        let arms = self.arm_branches(&w, current);
        if arms.len == 0 {
            return Eval::unreachable(self.reach_deficit(&w));
        }
        let o = &self.offset;
        let q6 = current[5].clamp(self.q_min[5], self.q_max[5]);
        let mut e = Eval::new();
        for (t, r4) in arms.theta.iter().zip(&arms.r4).take(arms.len) {
            // A shoulder/elbow branch outside the limits needs no wrist: record its
            // violation with the current wrist (a start for the descent).
            let arm_violation: f64 = (0..3).map(|j| self.limit_violation(j, t[j] - o[j])).sum();
            if arm_violation > LIMIT_TOLERANCE {
                if arm_violation < e.violation {
                    e.violation = arm_violation;
                    e.closest = Some([
                        t[0] - o[0],
                        t[1] - o[1],
                        t[2] - o[2],
                        current[3],
                        current[4],
                        q6,
                    ]);
                }
                continue;
            }
            let u = r4.transpose() * a;
            let s = (u.x * u.x + u.z * u.z).sqrt();
            let t6 = s.atan2(-u.y);
            let mut wrist = [[0.0; 2]; 2];
            let nw = if s < super::WRIST_SINGULAR_EPS {
                // Approach along the forearm: q4 is free, keep it.
                let q4 = current[3].clamp(self.q_min[3], self.q_max[3]);
                wrist[0] = [q4 + o[3], t6];
                1
            } else {
                let t5 = u.z.atan2(u.x);
                wrist[0] = [t5, t6];
                wrist[1] = [t5 + PI, -t6];
                2
            };
            for wr in &wrist[..nw] {
                let q = [
                    t[0] - o[0],
                    t[1] - o[1],
                    t[2] - o[2],
                    wr[0] - o[3],
                    wr[1] - o[4],
                    q6,
                ];
                self.consider(&q, current, &mut e);
            }
        }
        e
    }

    /// All solutions at point `p` with q1 and q5 given: θ5 from the lateral offset
    /// d2 + d_eff·sin θ5·sin θ6 of O_E from the arm plane, then θ4, θ2 from a planar 2R
    /// with links (a3, d3) and f = (d_eff·cos θ5·sin θ6, −d4 − d_eff·cos θ6); q6 = current.
    fn eval_joints(&self, p: &Vector3<f64>, q1: f64, q5: f64, current: &[f64; ARM_JOINTS]) -> Eval {
        let o = &self.offset;
        let (s1, c1) = (q1 + o[0]).sin_cos();
        let (rp, lp, hp) = (p.x * c1 + p.y * s1, p.x * s1 - p.y * c1, p.z - self.d1);
        let (s6, c6) = (q5 + o[4]).sin_cos();
        let de = self.d_eff;
        let mut t5s = [0.0; 2];
        let n5 = if (de * s6).abs() < 1e-12 {
            let off = (lp - self.d2).abs();
            if off > 1e-12 {
                return Eval::unreachable(off);
            }
            t5s[0] = current[3].clamp(self.q_min[3], self.q_max[3]) + o[3];
            1
        } else {
            let s5 = (lp - self.d2) / (de * s6);
            if s5.abs() > 1.0 + 1e-12 {
                return Eval::unreachable(s5.abs() - 1.0);
            }
            let a5 = s5.clamp(-1.0, 1.0).asin();
            t5s = [a5, PI - a5];
            2
        };
        let q6 = current[5].clamp(self.q_min[5], self.q_max[5]);
        let (a3, d3) = (self.a3, self.d3);
        let mut e = Eval::new();
        for &t5 in &t5s[..n5] {
            let fx = de * t5.cos() * s6;
            let fy = -self.d4 - de * c6;
            let (ka, kb) = (a3 * fx + d3 * fy, d3 * fx - a3 * fy);
            let r = ka.hypot(kb);
            let k = 0.5 * (rp * rp + hp * hp - self.l1 * self.l1 - fx * fx - fy * fy);
            if k.abs() > r * (1.0 + 1e-12) {
                if e.closest.is_none() && e.best.is_none() {
                    e.violation = e.violation.min(UNREACHABLE + (k.abs() / r - 1.0));
                }
                continue;
            }
            let g = (k / r).clamp(-1.0, 1.0).acos();
            let base = kb.atan2(ka);
            for t4 in [base + g, base - g] {
                let (s4, c4) = t4.sin_cos();
                let (vx, vy) = (a3 + c4 * fx - s4 * fy, d3 + s4 * fx + c4 * fy);
                let t2 = hp.atan2(rp) - vy.atan2(vx);
                let q = [q1, t2 - o[1], t4 - o[2], t5 - o[3], q5, q6];
                self.consider(&q, current, &mut e);
            }
        }
        e
    }

    /// Damped least-squares descent of |p − O_E(q)| from `start`, every step projected
    /// into the limits (joints pushing against a limit are frozen for that step); the
    /// converged point is then solved exactly in closed form at its (q1, q5).
    fn descend(
        &self,
        p: &Vector3<f64>,
        start: &[f64; ARM_JOINTS],
        current: &[f64; ARM_JOINTS],
    ) -> Option<[f64; ARM_JOINTS]> {
        const DAMPING2: f64 = 1e-10;
        const MAX_STEP: f64 = 0.3;
        let mut q: [f64; ARM_JOINTS] =
            std::array::from_fn(|j| start[j].clamp(self.q_min[j], self.q_max[j]));
        let mut converged = false;
        let (mut previous, mut stalled) = (f64::INFINITY, 0);
        for _ in 0..DLS_ITERATIONS {
            let frames = self.row_frames(&q);
            let tip = position(&frames[frames.len() - 1]);
            let err = p - tip;
            let residual = err.norm();
            if residual < DLS_CONVERGED {
                converged = true;
                break;
            }
            // A residual that no longer shrinks is a local minimum above zero: give up.
            stalled = if residual > 0.99 * previous {
                stalled + 1
            } else {
                0
            };
            if stalled >= STALL_ITERATIONS {
                return None;
            }
            previous = residual;
            // Columns of the position Jacobian (joint 6 does not move O_E).
            let cols: [Vector3<f64>; 5] = std::array::from_fn(|j| {
                let f = &frames[JOINT_ROW[j]];
                f.fixed_view::<3, 1>(0, 2)
                    .into_owned()
                    .cross(&(tip - position(f)))
            });
            let mut free = [true; 5];
            let mut dq = [0.0; 5];
            for _ in 0..3 {
                let mut a = Matrix3::identity() * DAMPING2;
                for (c, _) in cols.iter().zip(&free).filter(|(_, f)| **f) {
                    a += c * c.transpose();
                }
                let y = a.try_inverse()? * err;
                let mut changed = false;
                for j in 0..5 {
                    dq[j] = if free[j] { cols[j].dot(&y) } else { 0.0 };
                    let at_lo = q[j] <= self.q_min[j] && dq[j] < 0.0;
                    let at_hi = q[j] >= self.q_max[j] && dq[j] > 0.0;
                    if free[j] && (at_lo || at_hi) {
                        free[j] = false;
                        changed = true;
                    }
                }
                if !changed {
                    break;
                }
            }
            let norm = dq.iter().map(|x| x * x).sum::<f64>().sqrt();
            let scale = if norm > MAX_STEP {
                MAX_STEP / norm
            } else {
                1.0
            };
            for j in 0..5 {
                q[j] = (q[j] + scale * dq[j]).clamp(self.q_min[j], self.q_max[j]);
            }
        }
        if !converged {
            return None;
        }
        let (mut sol, _) = self.eval_joints(p, q[0], q[4], &q).best?;
        sol[5] = current[5].clamp(self.q_min[5], self.q_max[5]);
        Some(sol)
    }

    /// The search of the rule; `OutOfReach` or `OutsideJointLimits` when nothing is found.
    pub(super) fn search(
        &self,
        p: &Vector3<f64>,
        current: &[f64; ARM_JOINTS],
    ) -> Result<Found, IkError> {
        let azimuth = if p.x == 0.0 && p.y == 0.0 {
            0.0
        } else {
            p.y.atan2(p.x)
        };
        let mut any_real = false;
        // Starts of the descent: the least-violating directions of 1-2, and of 3 the best
        // cell of each q1 column (spread over the box).
        let mut dir_starts = [(f64::INFINITY, [0.0; ARM_JOINTS]); STARTS];
        let mut joint_starts = [(f64::INFINITY, [0.0; ARM_JOINTS]); STARTS];
        let mut note = |e: &Eval, starts: &mut [(f64, [f64; ARM_JOINTS])]| {
            any_real |= e.violation < UNREACHABLE;
            keep_least(starts, e);
            e.best.map(|(q, _)| q)
        };
        // 1. In the vertical plane: straight down, then outward/inward tilts.
        let n_tilt = (PI / TILT_STEP).round() as i32;
        for i in 0..=n_tilt {
            for sign in [1.0, -1.0] {
                if sign < 0.0 && (i == 0 || i == n_tilt) {
                    continue;
                }
                let a = direction(sign * f64::from(i) * TILT_STEP, azimuth);
                if let Some(q) = note(&self.eval_direction(p, &a, current), &mut dir_starts) {
                    return Ok(Found {
                        q,
                        approach: a,
                        in_plane: true,
                    });
                }
            }
        }
        // 2. Around the plane, smaller tilts first.
        let n_grid = (PI / GRID_STEP).round() as i32;
        for i in 1..=n_grid {
            let tilt = f64::from(i) * GRID_STEP;
            for j in 1..n_grid {
                for sign in [1.0, -1.0] {
                    let a = direction(tilt, azimuth + sign * f64::from(j) * GRID_STEP);
                    if let Some(q) = note(&self.eval_direction(p, &a, current), &mut dir_starts) {
                        return Ok(Found {
                            q,
                            approach: a,
                            in_plane: false,
                        });
                    }
                }
            }
        }
        // 3. The (q1, q5) box, its limit lines included.
        let (lo1, hi1, lo5, hi5) = (self.q_min[0], self.q_max[0], self.q_min[4], self.q_max[4]);
        let n1 = (((hi1 - lo1) / JOINT_GRID_STEP).ceil() as i32).max(1);
        let n5 = (((hi5 - lo5) / JOINT_GRID_STEP).ceil() as i32).max(1);
        for i in 0..=n1 {
            let q1 = lo1 + (hi1 - lo1) * f64::from(i) / f64::from(n1);
            let mut column = [(f64::INFINITY, [0.0; ARM_JOINTS]); 1];
            for k in 0..=n5 {
                let q5 = lo5 + (hi5 - lo5) * f64::from(k) / f64::from(n5);
                let e = self.eval_joints(p, q1, q5, current);
                if let Some(q) = note(&e, &mut column) {
                    return Ok(self.found_from_joints(q));
                }
            }
            let (v, q) = column[0];
            keep_least(
                &mut joint_starts[..],
                &Eval {
                    best: None,
                    violation: v,
                    closest: v.is_finite().then_some(q),
                },
            );
        }
        // 4. Descents from the least-violating candidates, the current configuration and
        //    quasi-random configurations.
        let halton = (1..=HALTON_STARTS as u32).map(|i| {
            const BASES: [u32; ARM_JOINTS] = [2, 3, 5, 7, 11, 13];
            std::array::from_fn(|j| {
                let (lo, hi) = (self.q_min[j], self.q_max[j]);
                lo + (hi - lo) * radical_inverse(i, BASES[j])
            })
        });
        let candidates = joint_starts
            .iter()
            .chain(&dir_starts)
            .filter(|(v, _)| v.is_finite())
            .map(|(_, q)| *q)
            .chain(std::iter::once(*current))
            .chain(halton);
        for start in candidates {
            if let Some(q) = self.descend(p, &start, current) {
                return Ok(self.found_from_joints(q));
            }
        }
        Err(if any_real {
            IkError::OutsideJointLimits
        } else {
            IkError::OutOfReach
        })
    }

    /// A [`Found`] of the joint-space phases: the approach is z_E of the DKM.
    fn found_from_joints(&self, q: [f64; ARM_JOINTS]) -> Found {
        let t = self.dkm(&q);
        Found {
            q,
            approach: t.fixed_view::<3, 1>(0, 2).into_owned(),
            in_plane: false,
        }
    }
}
