//! The closed-form Inverse Kinematic Model (IKM) of the ULM: every joint solution of a
//! 6-D pose ᴹT_E, without allocation.
//!
//! # Method
//!
//! The wrist centre W = p − d_eff·z_E depends on q1..q3 only (spherical wrist, see the
//! [module doc](super)); θ_k below is the angle of MDH row k (q plus the row's offset).
//!
//! * q1, 2 branches ("front" ρ > 0, "back" ρ < 0): the horizontal projection of W is
//!   Rot(θ1)·(ρ, −d2), so ρ = ±√(W_x² + W_y² − d2²) and θ1 = atan2(W_y, W_x) − atan2(−d2, ρ).
//!   No real ρ (W inside the vertical cylinder of radius d2 about z_M): out of reach.
//! * q3, 2 branches (elbow): |(ρ, h)|² = L1² + d4² + 2·L1·d4·sin(θ4 − φ1), h = W_z − d1,
//!   so θ4 = φ1 + asin K or φ1 + π − asin K; |K| > 1: out of reach.
//! * q2: (ρ, h) = Rot(θ2)·v with v = (a3 + d4·sin θ4, d3 − d4·cos θ4), so
//!   θ2 = atan2(h, ρ) − atan2(v_y, v_x).
//! * q4..q6, 2 branches (wrist flip): with R_4 = Rz(θ1)·Rx(π/2)·Rz(θ2 + θ4) the frame of
//!   row 4, N = R_4ᵀ·R·Rx(−π/2) = Ry(−θ5)·Rz(θ6)·Ry(−θ7), a Y-Z-Y Euler decomposition:
//!   θ6 = atan2(√(N01² + N21²), N11), −θ5 = atan2(N21, −N01), −θ7 = atan2(N12, N10); the
//!   other branch is (θ5 + π, −θ6, θ7 + π).
//!
//! That gives up to 2 × 2 × 2 = 8 branches before the limits ([`Ulm::ikm_branches`]).
//! [`Ulm::ikm`] moves each angle by whole turns into its joint limits (an angle less than
//! [`LIMIT_TOLERANCE`](super::LIMIT_TOLERANCE) outside a limit is snapped onto it) and
//! drops a branch that still violates a limit (a shoulder/elbow branch before its wrist
//! is solved), merges coincident ones (at a singularity) and sorts the rest by the
//! Euclidean joint-space distance from the current configuration. R_4 is built from the
//! same products as the atan2 arguments (no further trigonometry): about 0.5 µs a pose.
//!
//! Near the wrist singularity (|sin q5| < 1e-3) q6 is derived from q4 and q5 through
//! Rz(−θ6)·Ry(θ5)·N = Ry(−θ7), so that the errors ~ε/|sin q5| of the two angles cancel
//! in the pose (10,000 random poses reproduce to 1e-13 rad).
//!
//! # Wrist singularity
//!
//! When |sin q5| < [`WRIST_SINGULAR_EPS`] (q5 = 0 is inside the ULM's limits), only
//! q4 + q6 (q5 ≈ 0) or q6 − q4 (q5 ≈ π) is determined. The solver keeps q4 at its current
//! value, clamped into the interval for which q6 stays within its limits, and puts the rest
//! in q6: one solution instead of a family (the wrist-flip branch is the same family). The
//! pose is still reproduced within |sin q5|·π < 1e-9 rad.
//!
//! Shoulder (ρ = 0) and elbow (K = ±1, arm stretched at q3 = φ1 + 90° ≈ 105.7°)
//! singularities need no special case: their branches coincide and are merged.

use super::{Ulm, WRIST_SINGULAR_EPS, joint_distance, position, rotation, wrap_pi};
use crate::frames::ARM_JOINTS;
use nalgebra::{Matrix3, Matrix4, Vector3};
use std::f64::consts::{PI, TAU};

/// Most solutions a 6-D pose has: 2 shoulder × 2 elbow × 2 wrist branches.
pub const MAX_IK_SOLUTIONS: usize = 8;

/// Joint solutions (rad), nearest to the current configuration first; fixed capacity.
pub type IkSolutions = heapless::Vec<[f64; ARM_JOINTS], MAX_IK_SOLUTIONS>;

/// Largest |RᵀR − I| entry accepted for the rotation of an input pose.
pub const ORTHONORMAL_TOLERANCE: f64 = 1e-6;

/// Squared distance (m²) that W may lie inside the cylinder of radius d2 and still count
/// as on it (rounding).
const RHO2_TOLERANCE: f64 = 1e-14;

/// How far |K| = |sin(θ4 − φ1)| may exceed 1 and still count as the stretched arm.
const ELBOW_TOLERANCE: f64 = 1e-12;

/// |sin q5| below which q6 is derived from q4 (see `wrist_branches`).
const WRIST_NEAR_SINGULAR: f64 = 1e-3;

/// Two solutions closer than this (rad, every joint) are the same.
const SAME_SOLUTION: f64 = 1e-9;

/// Why the IKM found no joint solution.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum IkError {
    /// An input (pose, point or current configuration) has a NaN or infinite entry.
    #[error("non-finite input")]
    NonFinite,
    /// The pose is not a rigid transform: rotation not orthonormal (within
    /// [`ORTHONORMAL_TOLERANCE`]) or not proper, or bottom row not (0, 0, 0, 1).
    #[error("the pose is not a rigid transform")]
    NotRigid,
    /// No real solution: the pose (or point) lies outside the arm's reach.
    #[error("out of reach: no real solution")]
    OutOfReach,
    /// Real solutions exist, but none within the joint limits.
    #[error("solutions exist, none within the joint limits")]
    OutsideJointLimits,
}

/// Row angles (θ1, θ2, θ4) of the q1..q3 sub-problem, up to 4 branches, with R_4 of each.
pub(super) struct ArmBranches {
    pub(super) theta: [[f64; 3]; 4],
    /// R_4 = Rz(θ1)·Rx(π/2)·Rz(θ2 + θ4) of each branch.
    pub(super) r4: [Matrix3<f64>; 4],
    pub(super) len: usize,
}

/// Checks that `pose` is a finite rigid transform.
fn check_pose(pose: &Matrix4<f64>) -> Result<(), IkError> {
    if pose.iter().any(|x| !x.is_finite()) {
        return Err(IkError::NonFinite);
    }
    let bottom = [pose[(3, 0)], pose[(3, 1)], pose[(3, 2)], pose[(3, 3)] - 1.0];
    if bottom.iter().any(|x| x.abs() > 1e-9) {
        return Err(IkError::NotRigid);
    }
    let r = rotation(pose);
    let e = r.transpose() * r - Matrix3::identity();
    if e.amax() > ORTHONORMAL_TOLERANCE || r.determinant() <= 0.0 {
        return Err(IkError::NotRigid);
    }
    Ok(())
}

/// Checks that a configuration is finite.
pub(super) fn check_config(q: &[f64; ARM_JOINTS]) -> Result<(), IkError> {
    if q.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(IkError::NonFinite)
    }
}

/// Sorts `sols` by distance from `current` (stable insertion sort: no allocation).
pub(super) fn sort_by_distance(sols: &mut [[f64; ARM_JOINTS]], current: &[f64; ARM_JOINTS]) {
    for i in 1..sols.len() {
        let mut k = i;
        while k > 0 && joint_distance(&sols[k], current) < joint_distance(&sols[k - 1], current) {
            sols.swap(k, k - 1);
            k -= 1;
        }
    }
}

/// Pushes `q` unless an equal solution is there already.
fn push_unique(out: &mut IkSolutions, q: [f64; ARM_JOINTS]) {
    let same = |s: &[f64; ARM_JOINTS]| s.iter().zip(&q).all(|(a, b)| (a - b).abs() < SAME_SOLUTION);
    if !out.iter().any(same) {
        // Capacity is the number of branches: cannot overflow.
        let _ = out.push(q);
    }
}

/// Rotation about y.
pub(super) fn rot_y(t: f64) -> Matrix3<f64> {
    let (s, c) = t.sin_cos();
    Matrix3::new(c, 0.0, s, 0.0, 1.0, 0.0, -s, 0.0, c)
}

/// Rotation about z.
pub(super) fn rot_z(t: f64) -> Matrix3<f64> {
    let (s, c) = t.sin_cos();
    Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
}

impl Ulm {
    /// The q1..q3 sub-problem for the wrist centre `w`: no branch when out of reach.
    ///
    /// Angles come from one atan2 each; their sines and cosines, for R_4, from the same
    /// products (no further trigonometry).
    pub(super) fn arm_branches(
        &self,
        w: &Vector3<f64>,
        current: &[f64; ARM_JOINTS],
    ) -> ArmBranches {
        let mut out = ArmBranches {
            theta: [[0.0; 3]; 4],
            r4: [Matrix3::zeros(); 4],
            len: 0,
        };
        let d2 = self.d2;
        let r2 = w.x * w.x + w.y * w.y;
        let rho2 = r2 - d2 * d2;
        if rho2 < -RHO2_TOLERANCE {
            return out;
        }
        let rho2 = rho2.max(0.0);
        let rho = rho2.sqrt();
        let h = w.z - self.d1;
        let k = (rho2 + h * h - self.l1 * self.l1 - self.d4 * self.d4) / (2.0 * self.d4 * self.l1);
        if k.abs() > 1.0 + ELBOW_TOLERANCE {
            return out;
        }
        let k = k.clamp(-1.0, 1.0);
        let asin_k = k.asin();
        // (1 − K)(1 + K), not 1 − K²: no cancellation near the stretched arm.
        let cos_k = ((1.0 - k) * (1.0 + k)).max(0.0).sqrt();
        // cos φ1, sin φ1.
        let (cp, sp) = (self.a3 / self.l1, self.d3 / self.l1);
        let signs: &[f64] = if rho > 0.0 { &[1.0, -1.0] } else { &[1.0] };
        for &sign in signs {
            let rs = sign * rho;
            // θ1 = angle(W_x, W_y) − angle(ρ, −d2).
            let (t1, s1, c1) = if r2 > 1e-24 {
                let (sn, cs) = (rs * w.y + d2 * w.x, rs * w.x - d2 * w.y);
                let n = (r2 * (rho2 + d2 * d2)).sqrt();
                (sn.atan2(cs), sn / n, cs / n)
            } else {
                // W on z_M (possible only with d2 = 0): q1 is free, keep the current one.
                let t = current[0] + self.offset[0];
                let (s, c) = t.sin_cos();
                (t, s, c)
            };
            // θ4 − φ1 = asin K (cos ≥ 0) or π − asin K (cos ≤ 0).
            for (x, cx) in [(asin_k, cos_k), (PI - asin_k, -cos_k)] {
                let t4 = self.phi1 + x;
                let (s4, c4) = (sp * cx + cp * k, cp * cx - sp * k);
                let (vx, vy) = (self.a3 + self.d4 * s4, self.d3 - self.d4 * c4);
                // θ2 = angle(ρ, h) − angle(v).
                let n = ((rs * rs + h * h) * (vx * vx + vy * vy)).sqrt();
                let (t2, s2, c2) = if n > 1e-12 {
                    let (sn, cs) = (h * vx - rs * vy, rs * vx + h * vy);
                    (sn.atan2(cs), sn / n, cs / n)
                } else {
                    // W at the shoulder (only if L1 = d4): q2 is free, keep the current one.
                    let t = current[1] + self.offset[1];
                    let (s, c) = t.sin_cos();
                    (t, s, c)
                };
                let (s, c) = (s2 * c4 + c2 * s4, c2 * c4 - s2 * s4);
                out.theta[out.len] = [t1, t2, t4];
                out.r4[out.len] =
                    Matrix3::new(c1 * c, -c1 * s, s1, s1 * c, -s1 * s, -c1, s, c, 0.0);
                out.len += 1;
            }
        }
        out
    }

    /// How far (m or dimensionless, > 0) the wrist centre `w` is from the reachable set of
    /// the q1..q3 sub-problem; ≤ 0 when reachable. Guides the position-only search.
    pub(super) fn reach_deficit(&self, w: &Vector3<f64>) -> f64 {
        let r2 = w.x * w.x + w.y * w.y;
        let rho2 = r2 - self.d2 * self.d2;
        let radial = self.d2 - r2.sqrt();
        let h = w.z - self.d1;
        let k = (rho2.max(0.0) + h * h - self.l1 * self.l1 - self.d4 * self.d4)
            / (2.0 * self.d4 * self.l1);
        radial.max(0.0) + (k.abs() - 1.0).max(0.0)
    }

    /// q4 for a singular wrist where q6 = κ + λ·q4 (mod 2π), λ = ±1: the current q4,
    /// clamped into the interval where q6 stays within its limits.
    fn singular_q4(&self, kappa: f64, lambda: f64, current: &[f64; ARM_JOINTS]) -> f64 {
        let (lo4, hi4) = (self.q_min[3], self.q_max[3]);
        let (lo6, hi6) = (self.q_min[5], self.q_max[5]);
        let c4 = current[3];
        let (tmin, tmax) = if lambda > 0.0 {
            (kappa + lo4, kappa + hi4)
        } else {
            (kappa - hi4, kappa - lo4)
        };
        let mut k = ((lo6 - tmax) / TAU).ceil();
        let kmax = ((hi6 - tmin) / TAU).floor();
        let mut best: Option<f64> = None;
        let mut guard = 0;
        while k <= kmax && guard < 8 {
            let e1 = lambda * (lo6 - kappa - TAU * k);
            let e2 = lambda * (hi6 - kappa - TAU * k);
            let (lo, hi) = (e1.min(e2).max(lo4), e1.max(e2).min(hi4));
            if lo <= hi {
                let q4 = c4.clamp(lo, hi);
                if best.is_none_or(|b| (q4 - c4).abs() < (b - c4).abs()) {
                    best = Some(q4);
                }
            }
            k += 1.0;
            guard += 1;
        }
        best.unwrap_or(c4)
    }

    /// Joint angles (q4, q5, q6) from N = Ry(−θ5)·Rz(θ6)·Ry(−θ7): 2 branches, 1 if singular.
    fn wrist_branches(
        &self,
        n: &Matrix3<f64>,
        current: &[f64; ARM_JOINTS],
    ) -> ([[f64; 3]; 2], usize) {
        let (o4, o5, o6) = (self.offset[3], self.offset[4], self.offset[5]);
        let sb = (n[(0, 1)] * n[(0, 1)] + n[(2, 1)] * n[(2, 1)]).sqrt();
        let b = sb.atan2(n[(1, 1)]);
        if sb < WRIST_SINGULAR_EPS {
            // N ≈ Ry(a + c) (b ≈ 0) or Ry(a − c)·Rz(π) (b ≈ π); x is that y angle.
            let x = n[(0, 2)].atan2(n[(2, 2)]);
            let (kappa, lambda) = if n[(1, 1)] > 0.0 {
                (-x - o4 - o6, -1.0)
            } else {
                (x + o4 - o6, 1.0)
            };
            let q4 = self.singular_q4(kappa, lambda, current);
            let a = -(q4 + o4);
            // The c that best reproduces N for this a and b: Rz(−b)·Ry(−a)·N = Ry(c).
            let p = rot_z(-b) * rot_y(-a) * n;
            let c = p[(0, 2)].atan2(p[(0, 0)]);
            return ([[q4, b - o5, -c - o6], [0.0; 3]], 1);
        }
        let a = n[(2, 1)].atan2(-n[(0, 1)]);
        let c = if sb < WRIST_NEAR_SINGULAR {
            // a and c alone carry errors ~ ε/|sin b| that need not cancel: take the c that
            // reproduces N best for this a and b, Rz(−b)·Ry(−a)·N = Ry(c).
            let p = rot_z(-b) * rot_y(-a) * n;
            p[(0, 2)].atan2(p[(0, 0)])
        } else {
            n[(1, 2)].atan2(n[(1, 0)])
        };
        (
            [
                [-a - o4, b - o5, -c - o6],
                [-(a + PI) - o4, -b - o5, -(c + PI) - o6],
            ],
            2,
        )
    }

    /// Every branch of `pose`: moved into the limits (and dropped if it cannot be) with
    /// `in_limits`, else wrapped to (−π, π]. A shoulder/elbow branch outside the limits is
    /// dropped before its wrist is solved.
    fn solve(
        &self,
        pose: &Matrix4<f64>,
        current: &[f64; ARM_JOINTS],
        in_limits: bool,
    ) -> Result<IkSolutions, IkError> {
        check_pose(pose)?;
        check_config(current)?;
        let r = rotation(pose);
        let w = position(pose) - r.column(2) * self.d_eff;
        let arms = self.arm_branches(&w, current);
        if arms.len == 0 {
            return Err(IkError::OutOfReach);
        }
        let joint = |j: usize, x: f64| {
            if in_limits {
                self.wrap_into_limits(j, x, current[j])
            } else {
                Some(wrap_pi(x))
            }
        };
        let mut out = IkSolutions::new();
        'arm: for (t, r4) in arms.theta.iter().zip(&arms.r4).take(arms.len) {
            let mut q = [0.0; ARM_JOINTS];
            for j in 0..3 {
                match joint(j, t[j] - self.offset[j]) {
                    Some(x) => q[j] = x,
                    None => continue 'arm,
                }
            }
            let m = r4.transpose() * r;
            let n = Matrix3::from_columns(&[
                m.column(0).into_owned(),
                -m.column(2),
                m.column(1).into_owned(),
            ]);
            let (wrist, nw) = self.wrist_branches(&n, current);
            'wrist: for wq in &wrist[..nw] {
                for j in 3..6 {
                    match joint(j, wq[j - 3]) {
                        Some(x) => q[j] = x,
                        None => continue 'wrist,
                    }
                }
                push_unique(&mut out, q);
            }
        }
        if out.is_empty() {
            return Err(IkError::OutsideJointLimits);
        }
        sort_by_distance(&mut out, current);
        Ok(out)
    }

    /// Every real branch of `pose` (ᴹT_E), ignoring the joint limits, each angle wrapped
    /// to (−π, π], nearest to `current` first. `current` also picks q4 at a singular wrist.
    pub fn ikm_branches(
        &self,
        pose: &Matrix4<f64>,
        current: &[f64; ARM_JOINTS],
    ) -> Result<IkSolutions, IkError> {
        self.solve(pose, current, false)
    }

    /// The IKM: every joint solution of `pose` (ᴹT_E) within the joint limits, nearest to
    /// `current` first (see the [module doc](self) for the branches and the wrist
    /// singularity).
    pub fn ikm(
        &self,
        pose: &Matrix4<f64>,
        current: &[f64; ARM_JOINTS],
    ) -> Result<IkSolutions, IkError> {
        self.solve(pose, current, true)
    }
}
