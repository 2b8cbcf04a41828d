//! The geometric Jacobian against finite differences of the DKM, and the closed-form
//! singularity factors against its determinant and singular values.

use nalgebra::{Matrix3, Vector3, Vector6};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rt_core::config::KnowledgeBase;
use rt_core::kinematics::{Ulm, position, rotation};

fn model() -> Ulm {
    Ulm::new(&KnowledgeBase::embedded().arm).expect("the ULM table")
}

fn random_q(m: &Ulm, rng: &mut ChaCha8Rng) -> [f64; 6] {
    std::array::from_fn(|j| rng.random_range(m.q_min()[j]..=m.q_max()[j]))
}

/// The twist of O_E for a unit velocity of joint `j`, by central differences.
fn numeric_column(m: &Ulm, q: &[f64; 6], j: usize) -> Vector6<f64> {
    const H: f64 = 1e-6;
    let (mut a, mut b) = (*q, *q);
    a[j] += H;
    b[j] -= H;
    let (ta, tb) = (m.dkm(&a), m.dkm(&b));
    let v = (position(&ta) - position(&tb)) / (2.0 * H);
    // Ṙ·Rᵀ is the skew matrix of ω.
    let w: Matrix3<f64> =
        (rotation(&ta) - rotation(&tb)) / (2.0 * H) * rotation(&m.dkm(q)).transpose();
    let omega = Vector3::new(
        w[(2, 1)] - w[(1, 2)],
        w[(0, 2)] - w[(2, 0)],
        w[(1, 0)] - w[(0, 1)],
    ) * 0.5;
    Vector6::new(v.x, v.y, v.z, omega.x, omega.y, omega.z)
}

#[test]
fn the_jacobian_matches_finite_differences() {
    let m = model();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for _ in 0..500 {
        let q = random_q(&m, &mut rng);
        let j = m.jacobian(&q);
        for c in 0..6 {
            let n = numeric_column(&m, &q, c);
            assert!(
                (j.column(c) - n).norm() < 1e-8,
                "q = {q:?}, column {c}: {} vs {n}",
                j.column(c)
            );
        }
        // Joint 6 turns about z_E through O_E: no linear velocity.
        assert!(j.fixed_view::<3, 1>(0, 5).norm() < 1e-12);
    }
}

#[test]
fn the_singularity_factors_are_the_determinant() {
    let m = model();
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    for _ in 0..2000 {
        let q = random_q(&m, &mut rng);
        let det = m.jacobian(&q).determinant();
        let s = m.singularity(&q);
        assert!(
            (det.abs() - s.manipulability).abs() < 1e-12,
            "{det} vs {}",
            s.manipulability
        );
        // det J = −ρ · d4 · L1 · cos(θ4 − φ1) · sin q5.
        let l1 = 0.402f64.hypot(0.113);
        let signed = -s.shoulder * 0.389 * l1 * s.elbow * s.wrist;
        assert!((det - signed).abs() < 1e-12, "{det} vs {signed}");
    }
}

#[test]
fn the_singular_configurations_inside_the_limits_are_singular() {
    let m = model();
    let phi1 = 0.113f64.atan2(0.402);
    // Wrist: q5 = 0. Elbow: the arm stretched, q3 = φ1 + 90° ≈ 105.7°.
    let wrist = [0.2, 0.3, 0.8, 0.4, 0.0, 0.1];
    let elbow = [0.2, 0.3, phi1 + std::f64::consts::FRAC_PI_2, 0.4, -0.5, 0.1];
    let regular = [0.2, 0.3, 0.8, 0.4, -0.5, 0.1];
    for q in [wrist, elbow] {
        assert!(m.within_limits(&q));
        assert!(m.singularity(&q).manipulability < 1e-15);
        assert!(m.min_singular_value(&q) < 1e-12, "{q:?}");
    }
    let s = m.singularity(&regular);
    assert!(s.manipulability > 1e-3, "{s:?}");
    assert!(m.min_singular_value(&regular) > 1e-3);
}
