//! Kinematic models of the ULM manipulator and the whole robot (paper §5.3 and §5.5).
//!
//! The Direct Kinematic Model follows the Modified Denavit-Hartenberg convention of
//! equation (2), chained as in equation (1) over the rows of Table 1 from the knowledge
//! base; the whole robot adds ᴬT_B and ᴮT_M, equations (8)-(10).

use crate::config::{ArmConfig, BaseGeometry, MdhRow};
use crate::frames::ARM_JOINTS;
use crate::odometry::Pose2;
use nalgebra::{Matrix4, Vector3};

/// Equation (2): ᵏ⁻¹T_k of one MDH row for the row's angle θ_k.
pub fn mdh_transform(row: &MdhRow, theta: f64) -> Matrix4<f64> {
    let (st, ct) = theta.sin_cos();
    let (sa, ca) = row.alpha.sin_cos();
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

/// Equation (8): ᴬT_E, the end effector in the absolute frame.
pub fn robot_dkm(
    base: &BaseGeometry,
    arm: &ArmConfig,
    pose: Pose2,
    q: &[f64; ARM_JOINTS],
) -> Matrix4<f64> {
    base_transform(base, pose) * mount_transform(arm) * dkm(arm, q)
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
}
