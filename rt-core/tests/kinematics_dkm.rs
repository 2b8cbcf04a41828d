//! The DKM (eq. 1-2) and the whole-robot model (eq. 8-10) against positions of O_E derived
//! by hand from Table 1.
//!
//! # The derivation
//!
//! Each MDH row is ᵏ⁻¹T_k = Rx(α_k)·Tx(a_k)·Rz(θ_k)·Tz(d_k), so the origin O_k of a row is
//! O_{k−1} + a_k·x_{k−1} + d_k·z_k, and z_k is the axis of the row's joint. With
//! s_i = sin q_i, c_i = cos q_i, s23 = sin(q2 + q3), c23 = cos(q2 + q3) and the offsets of
//! Table 1 all zero:
//!
//! * row 1: z_1 = z_M, O_1 = (0, 0, d1);
//! * row 2: R_2 = Rz(q1)·Rx(π/2)·Rz(q2), z_2 = Rz(q1)·(0, −1, 0) = (s1, −c1, 0),
//!   O_2 = O_1 + d2·z_2;
//! * row 3 (fixed): x_2 = R_2·e_x = (c1·c2, s1·c2, s2), z_3 = R_2·Rx(−π/2)·e_z =
//!   (−c1·s2, −s1·s2, c2), O_3 = O_2 + a3·x_2 + d3·z_3;
//! * row 4: R_4 = R_3·Rx(π/2)·Rz(q3) = Rz(q1)·Rx(π/2)·Rz(q2 + q3) (the two x rotations
//!   cancel: joint 3 is parallel to joint 2), O_4 = O_3;
//! * row 5: z_5 = R_4·(0, −1, 0) = (c1·s23, s1·s23, −c23), W = O_5 = O_4 + d4·z_5;
//! * rows 6-7: O_6 = O_5, O_E = O_6 + d_eff·z_E. With q4 = q5 = q6 = 0 the three wrist
//!   rotations reduce to Rx(π/2)·Rx(−π/2)·Rx(π/2), so z_E = R_4·(0, −1, 0) = z_5.
//!
//! Hence, for q4 = q5 = q6 = 0,
//!
//! O_E = (0, 0, d1) + d2·(s1, −c1, 0) + a3·(c1·c2, s1·c2, s2) + d3·(−c1·s2, −s1·s2, c2)
//!       + (d4 + d_eff)·(c1·s23, s1·s23, −c23).
//!
//! In general the wrist gives, in the row-4 frame, z_E = R_4·(c4·s5, −c5, s4·s5), with
//! R_4 = [[c1·c23, −c1·s23, s1], [s1·c23, −s1·s23, −c1], [s23, c23, 0]].
//!
//! With d1 = 0.290, d2 = 0.10849, a3 = 0.402, d3 = 0.113, d4 = 0.389, d_eff = 0.220 m:
//!
//! | q (deg, others 0)   | O_E by hand                                     | (m)                          |
//! |---------------------|-------------------------------------------------|------------------------------|
//! | 0                   | (a3, −d2, d1 + d3 − d4 − d_eff)                 | (0.402, −0.10849, −0.206)    |
//! | q2 = 90             | (d4 + d_eff − d3, −d2, d1 + a3)                 | (0.496, −0.10849, 0.692)     |
//! | q2 = 90, q3 = 90    | (−d3, −d2, d1 + a3 + d4 + d_eff)                | (−0.113, −0.10849, 1.301)    |
//! | q1 = 90, q3 = 90    | (d2, a3 + d4 + d_eff, d1 + d3)                  | (0.10849, 1.011, 0.403)      |
//! | q5 = 90             | (a3 + d_eff, −d2, d1 + d3 − d4)  (z_E = x_M)    | (0.622, −0.10849, 0.014)     |
//! | q4 = 90, q5 = 90    | (a3, −d2 − d_eff, d1 + d3 − d4)  (z_E = −y_M)   | (0.402, −0.32849, 0.014)     |
//!
//! At q = 0 the rotation is Rx(π/2)·Rx(π/2)·Rx(−π/2)·Rx(π/2) = Rx(π) = diag(1, −1, −1):
//! the gripper points down.

use nalgebra::{Matrix3, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rt_core::config::KnowledgeBase;
use rt_core::kinematics::{Ulm, dkm, position, robot_dkm, rotation};
use rt_core::odometry::Pose2;

const D1: f64 = 0.290;
const D2: f64 = 0.10849;
const A3: f64 = 0.402;
const D3: f64 = 0.113;
const D4: f64 = 0.389;
const DEFF: f64 = 0.220;

/// The general hand formula of the module doc: O_E for any q.
fn hand_tool_point(q: &[f64; 6]) -> Vector3<f64> {
    let (s1, c1) = q[0].sin_cos();
    let (s2, c2) = q[1].sin_cos();
    let (s23, c23) = (q[1] + q[2]).sin_cos();
    let (s4, c4) = q[3].sin_cos();
    let (s5, c5) = q[4].sin_cos();
    let w = Vector3::new(0.0, 0.0, D1)
        + D2 * Vector3::new(s1, -c1, 0.0)
        + A3 * Vector3::new(c1 * c2, s1 * c2, s2)
        + D3 * Vector3::new(-c1 * s2, -s1 * s2, c2)
        + D4 * Vector3::new(c1 * s23, s1 * s23, -c23);
    let r4 = Matrix3::new(
        c1 * c23,
        -c1 * s23,
        s1,
        s1 * c23,
        -s1 * s23,
        -c1,
        s23,
        c23,
        0.0,
    );
    w + DEFF * (r4 * Vector3::new(c4 * s5, -c5, s4 * s5))
}

fn deg(x: f64) -> f64 {
    x.to_radians()
}

#[test]
fn dkm_agrees_with_the_hand_derivation_at_chosen_configurations() {
    let kb = KnowledgeBase::embedded();
    let cases: [([f64; 6], [f64; 3]); 6] = [
        ([0.0; 6], [A3, -D2, D1 + D3 - D4 - DEFF]),
        (
            [0.0, deg(90.0), 0.0, 0.0, 0.0, 0.0],
            [D4 + DEFF - D3, -D2, D1 + A3],
        ),
        (
            [0.0, deg(90.0), deg(90.0), 0.0, 0.0, 0.0],
            [-D3, -D2, D1 + A3 + D4 + DEFF],
        ),
        (
            [deg(90.0), 0.0, deg(90.0), 0.0, 0.0, 0.0],
            [D2, A3 + D4 + DEFF, D1 + D3],
        ),
        (
            [0.0, 0.0, 0.0, 0.0, deg(90.0), 0.0],
            [A3 + DEFF, -D2, D1 + D3 - D4],
        ),
        (
            [0.0, 0.0, 0.0, deg(90.0), deg(90.0), 0.0],
            [A3, -D2 - DEFF, D1 + D3 - D4],
        ),
    ];
    // The same numbers, typed from the table of the module doc.
    let typed = [
        [0.402, -0.10849, -0.206],
        [0.496, -0.10849, 0.692],
        [-0.113, -0.10849, 1.301],
        [0.10849, 1.011, 0.403],
        [0.622, -0.10849, 0.014],
        [0.402, -0.32849, 0.014],
    ];
    for ((q, hand), typed) in cases.iter().zip(typed) {
        let p = position(&dkm(&kb.arm, q));
        let hand = Vector3::from(*hand);
        assert!(
            (p - hand).norm() < 1e-12,
            "q = {q:?}: DKM {p} vs hand {hand}"
        );
        assert!(
            (hand - Vector3::from(typed)).norm() < 1e-12,
            "{hand} vs {typed:?}"
        );
    }
    let r0 = rotation(&dkm(&kb.arm, &[0.0; 6]));
    assert!((r0 - Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0))).norm() < 1e-12);
    // z_E along x_M for q2 = 90°, along z_M for q2 = q3 = 90°.
    let t = dkm(&kb.arm, &[0.0, deg(90.0), 0.0, 0.0, 0.0, 0.0]);
    assert!((t.fixed_view::<3, 1>(0, 2) - Vector3::x()).norm() < 1e-12);
    let t = dkm(&kb.arm, &[0.0, deg(90.0), deg(90.0), 0.0, 0.0, 0.0]);
    assert!((t.fixed_view::<3, 1>(0, 2) - Vector3::z()).norm() < 1e-12);
}

#[test]
fn dkm_agrees_with_the_general_hand_formula() {
    let kb = KnowledgeBase::embedded();
    let model = Ulm::new(&kb.arm).expect("the ULM table");
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for _ in 0..1000 {
        let q: [f64; 6] = std::array::from_fn(|_| rng.random_range(-3.2..3.2));
        let p = position(&dkm(&kb.arm, &q));
        assert!((p - hand_tool_point(&q)).norm() < 1e-12, "q = {q:?}");
        assert!((model.tool_point(&q) - p).norm() < 1e-15);
    }
}

#[test]
fn whole_robot_dkm_adds_the_base_and_the_mount() {
    let kb = KnowledgeBase::embedded();
    assert!((kb.base.z_b - 0.120).abs() < 1e-12);
    assert_eq!(kb.arm.mount, [0.127, 0.0, 0.520]);
    // q = 0: O_E in R_B = (X_M + a3, Y_M − d2, Z_M + d1 + d3 − d4 − d_eff); the base at
    // (1, 2) facing +y_A turns (x, y) into (−y, x).
    let pose = Pose2 {
        x: 1.0,
        y: 2.0,
        theta: deg(90.0),
    };
    let t = robot_dkm(&kb.base, &kb.arm, pose, &[0.0; 6]);
    let b = Vector3::new(0.127 + A3, -D2, 0.520 + D1 + D3 - D4 - DEFF);
    let hand = Vector3::new(1.0 - b.y, 2.0 + b.x, 0.120 + b.z);
    assert!((position(&t) - hand).norm() < 1e-12, "{t}");
    assert!((hand - Vector3::new(1.10849, 2.529, 0.434)).norm() < 1e-12);
}
