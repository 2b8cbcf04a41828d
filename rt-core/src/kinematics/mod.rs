//! Kinematic models of the ULM manipulator and the whole robot (paper §5.3 and §5.5).
//!
//! The Direct Kinematic Model follows the Modified Denavit-Hartenberg convention of
//! equation (2), chained as in equation (1) over the rows of Table 1 from the knowledge
//! base; the whole robot adds ᴬT_B and ᴮT_M, equations (8)-(10). Poses are
//! `nalgebra::Matrix4<f64>` homogeneous transforms in SI units (m, rad) everywhere.
//!
//! [`Ulm`] is the model built once from [`ArmConfig`] (it checks that the table has the
//! ULM's structure) and used on the hot path: [`Ulm::dkm`], the closed-form
//! [`Ulm::ikm`] (see [`ik`]), the position-only [`Ulm::ikm_point`] and the workspace test
//! [`Ulm::workspace_test`] (see [`point`]), the geometric [`Ulm::jacobian`] and the
//! singularity measures (see [`jacobian`]). None of them allocates.
//!
//! # The structure the closed form relies on
//!
//! With θ_k the angle of MDH row k (joint row: offset + q_j), Table 1 gives
//!
//! * rows 1-2: `Rz(θ1)·Tz(d1)`, then `Rx(π/2)·Rz(θ2)·Tz(d2)`: joint 1 vertical, joint 2
//!   horizontal, O_2 offset sideways by d2 from the axis z_M;
//! * row 3 (fixed): `Rx(−π/2)·Tx(a3)·Tz(d3)`, then row 4 `Rx(π/2)·Rz(θ4)`: the two
//!   rotations about x cancel, so the axis of joint 3 is parallel to that of joint 2 and
//!   the upper arm is the vector (a3, d3) turned by θ2 in the arm plane, of length
//!   L1 = √(a3² + d3²) at the angle φ1 = atan2(d3, a3);
//! * rows 5-7: `Rx(π/2)·Rz(θ5)·Tz(d4)`, `Rx(−π/2)·Rz(θ6)`, `Rx(π/2)·Rz(θ7)·Tz(d_eff)`:
//!   the last three axes meet at the wrist centre W = O_5 = O_6 (a spherical wrist), and
//!   O_E = W + d_eff·z_E.
//!
//! Hence W = (0, 0, d1) + d2·(s1, −c1, 0) + ρ·(c1, s1, 0) + h·z_M with, in the arm plane,
//! (ρ, h) = Rot(θ2)·(a3, d3) + Rot(θ2 + θ4)·(0, −d4).
//!
//! Row 3 is a fixed transform; from row 4 on, the row number is the joint number plus one
//! (row 4 drives joint 3, ..., row 7 joint 6).

pub mod ik;
pub mod jacobian;
pub mod point;
mod search;

pub use ik::{IkError, IkSolutions, MAX_IK_SOLUTIONS};
pub use jacobian::Singularity;
pub use point::{PointSolution, ReachBounds, WorkspaceError};

use crate::config::{ArmConfig, BaseGeometry, MdhRow};
use crate::frames::ARM_JOINTS;
use crate::odometry::Pose2;
use crate::requests::FrameRef;
use nalgebra::{Matrix3, Matrix4, Vector3};
use std::f64::consts::{FRAC_PI_2, PI, TAU};

/// Number of MDH rows of the ULM (Table 1): six joint rows and one fixed row.
pub const MDH_ROWS: usize = 7;

/// A joint angle at most this far (rad) outside a limit is accepted and snapped onto it.
pub const LIMIT_TOLERANCE: f64 = 1e-9;

/// |sin q5| below which the wrist is treated as singular (q4 and q6 not separable).
pub const WRIST_SINGULAR_EPS: f64 = 1e-10;

/// Equation (2): ᵏ⁻¹T_k of one MDH row for the row's angle θ_k.
pub fn mdh_transform(row: &MdhRow, theta: f64) -> Matrix4<f64> {
    let (sa, ca) = row.alpha.sin_cos();
    mdh_matrix(row, sa, ca, theta)
}

/// Equation (2) with sin α_k, cos α_k given.
fn mdh_matrix(row: &MdhRow, sa: f64, ca: f64, theta: f64) -> Matrix4<f64> {
    let (st, ct) = theta.sin_cos();
    #[rustfmt::skip]
    let m = Matrix4::new(
        ct,      -st,      0.0, row.a,
        ca * st, ca * ct, -sa,  -row.d * sa,
        sa * st, sa * ct,  ca,   row.d * ca,
        0.0,     0.0,      0.0,  1.0,
    );
    m
}

/// θ_k of a row for joint positions `q`.
fn row_angle(row: &MdhRow, q: &[f64; ARM_JOINTS]) -> f64 {
    row.theta + row.joint.map_or(0.0, |j| q[j])
}

/// Equation (1): ᴹT_E, the end-effector frame R_E in the manipulator frame R_M.
pub fn dkm(arm: &ArmConfig, q: &[f64; ARM_JOINTS]) -> Matrix4<f64> {
    arm.mdh.iter().fold(Matrix4::identity(), |t, row| {
        t * mdh_transform(row, row_angle(row, q))
    })
}

/// Equation (9): ᴬT_B, the base frame R_B in the absolute frame R_A.
pub fn base_transform(base: &BaseGeometry, pose: Pose2) -> Matrix4<f64> {
    let (s, c) = pose.theta.sin_cos();
    #[rustfmt::skip]
    let m = Matrix4::new(
        c,  -s,  0.0, pose.x,
        s,   c,  0.0, pose.y,
        0.0, 0.0, 1.0, base.z_b,
        0.0, 0.0, 0.0, 1.0,
    );
    m
}

/// Equation (10): ᴮT_M, the manipulator frame R_M in the base frame R_B.
pub fn mount_transform(arm: &ArmConfig) -> Matrix4<f64> {
    let mut m = Matrix4::identity();
    m.fixed_view_mut::<3, 1>(0, 3)
        .copy_from(&Vector3::from(arm.mount));
    m
}

/// ᴬT_M = ᴬT_B·ᴮT_M: the manipulator frame R_M in the absolute frame R_A.
pub fn manipulator_transform(base: &BaseGeometry, arm: &ArmConfig, pose: Pose2) -> Matrix4<f64> {
    base_transform(base, pose) * mount_transform(arm)
}

/// ᴬT_F: a reference frame F of a request in the absolute frame, with the base at `pose`:
/// the identity for R_A, ᴬT_B (eq. 9) for R_B, ᴬT_M (eq. 9-10) for R_M.
pub fn frame_in_absolute(
    base: &BaseGeometry,
    arm: &ArmConfig,
    frame: FrameRef,
    pose: Pose2,
) -> Matrix4<f64> {
    match frame {
        FrameRef::Absolute => Matrix4::identity(),
        FrameRef::Base => base_transform(base, pose),
        FrameRef::Manipulator => manipulator_transform(base, arm, pose),
    }
}

/// Equation (8): ᴬT_E, the end effector in the absolute frame.
pub fn robot_dkm(
    base: &BaseGeometry,
    arm: &ArmConfig,
    pose: Pose2,
    q: &[f64; ARM_JOINTS],
) -> Matrix4<f64> {
    manipulator_transform(base, arm, pose) * dkm(arm, q)
}

/// The inverse of a rigid transform [R p; 0 1]: [Rᵀ −Rᵀp; 0 1].
pub fn rigid_inverse(t: &Matrix4<f64>) -> Matrix4<f64> {
    let rt = t.fixed_view::<3, 3>(0, 0).transpose();
    let p = -(rt * t.fixed_view::<3, 1>(0, 3));
    let mut m = Matrix4::identity();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(&rt);
    m.fixed_view_mut::<3, 1>(0, 3).copy_from(&p);
    m
}

/// The position part of a transform.
pub fn position(t: &Matrix4<f64>) -> Vector3<f64> {
    t.fixed_view::<3, 1>(0, 3).into_owned()
}

/// The rotation part of a transform.
pub fn rotation(t: &Matrix4<f64>) -> Matrix3<f64> {
    t.fixed_view::<3, 3>(0, 0).into_owned()
}

/// The angle (rad) of the rotation from `a` to `b`, accurate for small angles too.
pub fn rotation_angle(a: &Matrix3<f64>, b: &Matrix3<f64>) -> f64 {
    let d = a.transpose() * b;
    let s = Vector3::new(
        d[(2, 1)] - d[(1, 2)],
        d[(0, 2)] - d[(2, 0)],
        d[(1, 0)] - d[(0, 1)],
    );
    (0.5 * s.norm()).atan2(0.5 * (d.trace() - 1.0))
}

/// Euclidean joint-space distance (rad), the order of the IKM's solutions.
pub fn joint_distance(a: &[f64; ARM_JOINTS], b: &[f64; ARM_JOINTS]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f64>()
        .sqrt()
}

/// Why an [`ArmConfig`] cannot be used by the closed-form model [`Ulm`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum ModelError {
    /// The table does not have the ULM's seven rows.
    #[error("the MDH table has {found} rows, the ULM has {MDH_ROWS}")]
    RowCount {
        /// Rows found.
        found: usize,
    },
    /// A row does not have the ULM's structure (α, joint, zero a or d of Table 1).
    #[error("MDH row {row} does not match the ULM structure of Table 1 (α, joint or a zero a/d)")]
    Structure {
        /// The row, 1-based as in Table 1.
        row: usize,
    },
    /// A length the closed form divides by is zero or negative (d4 ≤ 0 or a3 = d3 = 0).
    #[error("degenerate geometry: d4 must be > 0 and (a3, d3) non-zero")]
    Degenerate,
    /// A joint limit is not finite or q_min > q_max.
    #[error("joint {joint}: limits not finite or q_min > q_max")]
    Limits {
        /// The joint, 1-based.
        joint: usize,
    },
}

/// The closed-form kinematic model of the ULM, built once from the knowledge base.
///
/// All methods work in R_M and SI units and never allocate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ulm {
    rows: [MdhRow; MDH_ROWS],
    /// (sin α_k, cos α_k) of each row.
    alpha_sc: [(f64, f64); MDH_ROWS],
    d1: f64,
    d2: f64,
    a3: f64,
    d3: f64,
    d4: f64,
    d_eff: f64,
    /// L1 = |(a3, d3)|.
    l1: f64,
    /// φ1 = atan2(d3, a3).
    phi1: f64,
    /// θ offsets of the joint rows, per joint.
    offset: [f64; ARM_JOINTS],
    q_min: [f64; ARM_JOINTS],
    q_max: [f64; ARM_JOINTS],
    reach: ReachBounds,
}

/// MDH row index (0-based) driving each joint.
const JOINT_ROW: [usize; ARM_JOINTS] = [0, 1, 3, 4, 5, 6];

impl Ulm {
    /// Builds the model; refuses a table without the ULM's structure (see the module doc).
    pub fn new(arm: &ArmConfig) -> Result<Self, ModelError> {
        const ALPHA: [f64; MDH_ROWS] = [
            0.0, FRAC_PI_2, -FRAC_PI_2, FRAC_PI_2, FRAC_PI_2, -FRAC_PI_2, FRAC_PI_2,
        ];
        const JOINT: [Option<usize>; MDH_ROWS] =
            [Some(0), Some(1), None, Some(2), Some(3), Some(4), Some(5)];
        const TOL: f64 = 1e-12;
        if arm.mdh.len() != MDH_ROWS {
            return Err(ModelError::RowCount {
                found: arm.mdh.len(),
            });
        }
        let mut rows = [arm.mdh[0]; MDH_ROWS];
        rows.copy_from_slice(&arm.mdh);
        for (k, row) in rows.iter().enumerate() {
            let a_ok = k == 2 || row.a.abs() < TOL;
            let d_ok = !(k == 3 || k == 5) || row.d.abs() < TOL;
            let theta_ok = row.joint.is_some() || row.theta.abs() < TOL;
            let finite = row.alpha.is_finite() && row.d.is_finite() && row.a.is_finite();
            if (row.alpha - ALPHA[k]).abs() > TOL
                || row.joint != JOINT[k]
                || !a_ok
                || !d_ok
                || !theta_ok
                || !finite
                || !row.theta.is_finite()
            {
                return Err(ModelError::Structure { row: k + 1 });
            }
        }
        for j in 0..ARM_JOINTS {
            let (lo, hi) = (arm.q_min[j], arm.q_max[j]);
            if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
                return Err(ModelError::Limits { joint: j + 1 });
            }
        }
        let (a3, d3, d4) = (rows[2].a, rows[2].d, rows[4].d);
        let l1 = a3.hypot(d3);
        if d4 <= 0.0 || l1 <= 0.0 {
            return Err(ModelError::Degenerate);
        }
        let mut model = Ulm {
            rows,
            alpha_sc: rows.map(|r| r.alpha.sin_cos()),
            d1: rows[0].d,
            d2: rows[1].d,
            a3,
            d3,
            d4,
            d_eff: rows[6].d,
            l1,
            phi1: d3.atan2(a3),
            offset: JOINT_ROW.map(|r| rows[r].theta),
            q_min: arm.q_min,
            q_max: arm.q_max,
            reach: ReachBounds::default(),
        };
        model.reach = model.compute_reach_bounds();
        Ok(model)
    }

    /// Lower joint limits (rad).
    pub fn q_min(&self) -> &[f64; ARM_JOINTS] {
        &self.q_min
    }

    /// Upper joint limits (rad).
    pub fn q_max(&self) -> &[f64; ARM_JOINTS] {
        &self.q_max
    }

    /// d_eff: distance from the wrist centre to O_E along z_E (m).
    pub fn d_eff(&self) -> f64 {
        self.d_eff
    }

    /// Whether every joint is within its limits (with [`LIMIT_TOLERANCE`]).
    pub fn within_limits(&self, q: &[f64; ARM_JOINTS]) -> bool {
        (0..ARM_JOINTS).all(|j| {
            q[j] >= self.q_min[j] - LIMIT_TOLERANCE && q[j] <= self.q_max[j] + LIMIT_TOLERANCE
        })
    }

    /// Equation (1): ᴹT_E for joint positions `q` (same as [`dkm`], without the `Vec`).
    pub fn dkm(&self, q: &[f64; ARM_JOINTS]) -> Matrix4<f64> {
        self.rows
            .iter()
            .zip(&self.alpha_sc)
            .fold(Matrix4::identity(), |t, (row, &(sa, ca))| {
                t * mdh_matrix(row, sa, ca, row_angle(row, q))
            })
    }

    /// ᴹT_k of every MDH row k = 1..7 (index k − 1); the last is ᴹT_E.
    pub fn row_frames(&self, q: &[f64; ARM_JOINTS]) -> [Matrix4<f64>; MDH_ROWS] {
        let mut out = [Matrix4::identity(); MDH_ROWS];
        let mut t = Matrix4::identity();
        for (k, (row, &(sa, ca))) in self.rows.iter().zip(&self.alpha_sc).enumerate() {
            t *= mdh_matrix(row, sa, ca, row_angle(row, q));
            out[k] = t;
        }
        out
    }

    /// The wrist centre W = O_5 in R_M (depends on q1..q3 only).
    pub fn wrist_centre(&self, q: &[f64; ARM_JOINTS]) -> Vector3<f64> {
        let t1 = q[0] + self.offset[0];
        let t2 = q[1] + self.offset[1];
        let t4 = q[2] + self.offset[2];
        let (s1, c1) = t1.sin_cos();
        let (rho, h) = self.planar(t2, t4);
        Vector3::new(
            rho * c1 + self.d2 * s1,
            rho * s1 - self.d2 * c1,
            self.d1 + h,
        )
    }

    /// (ρ, h) of the wrist centre in the arm plane for row angles θ2, θ4.
    fn planar(&self, t2: f64, t4: f64) -> (f64, f64) {
        let (s2, c2) = t2.sin_cos();
        let (s23, c23) = (t2 + t4).sin_cos();
        (
            self.a3 * c2 - self.d3 * s2 + self.d4 * s23,
            self.a3 * s2 + self.d3 * c2 - self.d4 * c23,
        )
    }

    /// The representative of `q` (mod 2π) within the limits of `joint`, snapped onto a
    /// limit within [`LIMIT_TOLERANCE`], the one nearest `near` if several; `None` if none.
    fn wrap_into_limits(&self, joint: usize, q: f64, near: f64) -> Option<f64> {
        let (lo, hi) = (self.q_min[joint], self.q_max[joint]);
        let low = lo - LIMIT_TOLERANCE;
        // The smallest representative of q at or above lo − tol. Angles of the solver lie
        // within a few turns: a loop is cheaper than ceil (a libm call on baseline x86-64).
        let mut c = if q.abs() < 64.0 {
            let mut c = q;
            while c < low {
                c += TAU;
            }
            while c - TAU >= low {
                c -= TAU;
            }
            c
        } else {
            q + ((low - q) / TAU).ceil() * TAU
        };
        let mut best: Option<f64> = None;
        // The limits of a revolute joint span at most a few turns; 4 shifts cover them.
        for _ in 0..4 {
            if c.is_nan() || c > hi + LIMIT_TOLERANCE {
                break;
            }
            let x = c.clamp(lo, hi);
            if best.is_none_or(|b| (x - near).abs() < (b - near).abs()) {
                best = Some(x);
            }
            c += TAU;
        }
        best
    }

    /// Distance (rad) from angle `q` (mod 2π) to the limits of `joint`; 0 inside.
    fn limit_violation(&self, joint: usize, q: f64) -> f64 {
        let (lo, hi) = (self.q_min[joint], self.q_max[joint]);
        if hi - lo >= TAU {
            return 0.0;
        }
        // q moved by whole turns into [lo, lo + 2π) (floor is cheaper than fmod).
        let r = q - TAU * ((q - lo) / TAU).floor();
        if r <= hi + LIMIT_TOLERANCE {
            0.0
        } else {
            (r - hi).min(lo + TAU - r)
        }
    }

    /// Moves every angle of `q` into its limits (see [`Self::wrap_into_limits`]).
    fn wrap_config(
        &self,
        q: &[f64; ARM_JOINTS],
        near: &[f64; ARM_JOINTS],
    ) -> Option<[f64; ARM_JOINTS]> {
        let mut out = [0.0; ARM_JOINTS];
        for j in 0..ARM_JOINTS {
            out[j] = self.wrap_into_limits(j, q[j], near[j])?;
        }
        Some(out)
    }
}

/// Wraps an angle to (−π, π].
fn wrap_pi(a: f64) -> f64 {
    let r = a.rem_euclid(TAU);
    if r > PI { r - TAU } else { r }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::KnowledgeBase;

    #[test]
    fn dkm_is_the_product_of_the_rows() {
        let kb = KnowledgeBase::embedded();
        let t = dkm(&kb.arm, &[0.0; ARM_JOINTS]);
        let mut hand = Matrix4::identity();
        for row in &kb.arm.mdh {
            hand *= mdh_transform(row, row.theta);
        }
        assert!((t - hand).norm() < 1e-15);
        // At q = 0 the only offset along x_M is a_3 (row 3).
        assert!((t[(0, 3)] - 0.402).abs() < 1e-12, "{t}");
    }

    #[test]
    fn model_dkm_matches_the_free_function_and_the_wrist_centre() {
        let kb = KnowledgeBase::embedded();
        let m = Ulm::new(&kb.arm).expect("the ULM table");
        let q = [0.3, -0.2, 1.1, 0.4, -0.6, 0.9];
        let t = m.dkm(&q);
        assert!((t - dkm(&kb.arm, &q)).norm() < 1e-15);
        let w = position(&t) - m.d_eff() * t.fixed_view::<3, 1>(0, 2);
        assert!((w - m.wrist_centre(&q)).norm() < 1e-14);
        let frames = m.row_frames(&q);
        assert!((position(&frames[4]) - w).norm() < 1e-14, "W = O_5");
        assert!((position(&frames[5]) - w).norm() < 1e-14, "W = O_6");
    }

    #[test]
    fn wrapping_into_limits_snaps_and_turns() {
        let kb = KnowledgeBase::embedded();
        let m = Ulm::new(&kb.arm).expect("the ULM table");
        let lo = m.q_min[0];
        assert_eq!(m.wrap_into_limits(0, lo - 0.5e-9, 0.0), Some(lo));
        assert_eq!(m.wrap_into_limits(0, lo - 1e-6, 0.0), None);
        let x = m.wrap_into_limits(0, 0.5 + TAU, 0.0).expect("a turn away");
        assert!((x - 0.5).abs() < 1e-12);
        assert!(m.limit_violation(0, lo - 0.1) > 0.099);
        assert_eq!(m.limit_violation(0, 0.2 - TAU), 0.0);
        assert!((wrap_pi(3.0 * PI) - PI).abs() < 1e-12);
    }

    #[test]
    fn a_table_without_the_ulm_structure_is_refused() {
        let kb = KnowledgeBase::embedded();
        let mut arm = kb.arm.clone();
        arm.mdh[3].d = 0.05;
        assert_eq!(Ulm::new(&arm), Err(ModelError::Structure { row: 4 }));
        arm.mdh.pop();
        assert_eq!(Ulm::new(&arm), Err(ModelError::RowCount { found: 6 }));
    }
}
