//! The geometric Jacobian of the ULM (for direct-mode Cartesian jogging) and measures of
//! the distance to its singularities.
//!
//! Column j of J is the twist of O_E per unit velocity of joint j, in R_M: rows 0..3 the
//! linear velocity z_j × (O_E − O_j) (m/s per rad/s), rows 3..6 the angular velocity z_j,
//! where z_j, O_j are the axis and origin of the MDH frame of the row that drives joint j.
//!
//! With the spherical wrist, det J factors as
//! det J = −ρ · d4 · L1 · cos(θ4 − φ1) · sin θ6 (θ4 = q3 + offset, θ6 = q5 + offset):
//!
//! * shoulder: ρ = 0, the wrist centre on the vertical plane through z_M perpendicular
//!   to the arm plane (offset d2 from z_M): q1 cannot move W radially;
//! * elbow: cos(θ4 − φ1) = 0, the arm stretched (q3 ≈ 105.7° for Table 1, inside the
//!   limits) or folded;
//! * wrist: sin q5 = 0, axes of joints 4 and 6 aligned (q5 = 0 is inside the limits).

use super::{JOINT_ROW, Ulm, position};
use crate::frames::ARM_JOINTS;
use nalgebra::Matrix6;

/// The factors of det J at a configuration: each vanishes at one kind of singularity.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Singularity {
    /// ρ (m): signed distance of the wrist centre from the shoulder singularity, along
    /// the horizontal of the arm plane.
    pub shoulder: f64,
    /// cos(θ4 − φ1): 0 with the arm stretched or folded, ±1 with the forearm at right
    /// angles to the upper arm.
    pub elbow: f64,
    /// sin q5: 0 at the wrist singularity.
    pub wrist: f64,
    /// |det J| = |ρ · d4 · L1 · cos(θ4 − φ1) · sin q5| (m²), the manipulability
    /// √det(J·Jᵀ) of the square Jacobian.
    pub manipulability: f64,
}

impl Ulm {
    /// The 6×6 geometric Jacobian at `q`, in R_M (rows: linear then angular velocity).
    pub fn jacobian(&self, q: &[f64; ARM_JOINTS]) -> Matrix6<f64> {
        let frames = self.row_frames(q);
        let tip = position(&frames[frames.len() - 1]);
        let mut j = Matrix6::zeros();
        for (col, &row) in JOINT_ROW.iter().enumerate() {
            let z = frames[row].fixed_view::<3, 1>(0, 2).into_owned();
            let v = z.cross(&(tip - position(&frames[row])));
            j.fixed_view_mut::<3, 1>(0, col).copy_from(&v);
            j.fixed_view_mut::<3, 1>(3, col).copy_from(&z);
        }
        j
    }

    /// The singularity factors of det J at `q` (closed form, cheap).
    pub fn singularity(&self, q: &[f64; ARM_JOINTS]) -> Singularity {
        let t2 = q[1] + self.offset[1];
        let t4 = q[2] + self.offset[2];
        let t6 = q[4] + self.offset[4];
        let (rho, _) = self.planar(t2, t4);
        let elbow = (t4 - self.phi1).cos();
        let wrist = t6.sin();
        Singularity {
            shoulder: rho,
            elbow,
            wrist,
            manipulability: (rho * self.d4 * self.l1 * elbow * wrist).abs(),
        }
    }

    /// The smallest singular value of [`Self::jacobian`] (mixed units: the columns hold
    /// m/rad and rad/rad); 0 at a singularity. An SVD of a 6×6: a few microseconds.
    pub fn min_singular_value(&self, q: &[f64; ARM_JOINTS]) -> f64 {
        self.jacobian(q).singular_values().min()
    }
}
