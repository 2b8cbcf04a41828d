//! The closed-form IKM, the position-only IKM and the workspace test against the DKM on
//! seeded random configurations within the joint limits of Table 1.

use nalgebra::{Matrix4, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rt_core::config::KnowledgeBase;
use rt_core::kinematics::{
    IkError, Ulm, WorkspaceError, joint_distance, position, rotation, rotation_angle,
};

/// Random configurations drawn by the round-trip tests.
const N: usize = 10_000;

fn model() -> Ulm {
    Ulm::new(&KnowledgeBase::embedded().arm).expect("the ULM table")
}

fn random_q(m: &Ulm, rng: &mut ChaCha8Rng) -> [f64; 6] {
    std::array::from_fn(|j| rng.random_range(m.q_min()[j]..=m.q_max()[j]))
}

/// (position error (m), rotation error (rad)) of `q` against `pose`.
fn pose_error(m: &Ulm, q: &[f64; 6], pose: &Matrix4<f64>) -> (f64, f64) {
    let t = m.dkm(q);
    (
        (position(&t) - position(pose)).norm(),
        rotation_angle(&rotation(&t), &rotation(pose)),
    )
}

fn max_abs_diff(a: &[f64; 6], b: &[f64; 6]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

#[test]
fn every_solution_reproduces_the_pose_and_the_original_is_among_them() {
    let m = model();
    let mut rng = ChaCha8Rng::seed_from_u64(2024);
    let (mut max_p, mut max_r, mut max_orig) = (0.0_f64, 0.0_f64, 0.0_f64);
    let mut counts = [0usize; 9];
    for _ in 0..N {
        let q = random_q(&m, &mut rng);
        let pose = m.dkm(&q);
        let sols = m
            .ikm(&pose, &q)
            .unwrap_or_else(|e| panic!("q = {q:?}: {e}"));
        counts[sols.len()] += 1;
        for s in &sols {
            assert!(m.within_limits(s), "{s:?} outside the limits");
            let (ep, er) = pose_error(&m, s, &pose);
            max_p = max_p.max(ep);
            max_r = max_r.max(er);
            assert!(
                ep < 1e-9 && er < 1e-9,
                "q = {q:?}, solution {s:?}: {ep} m, {er} rad"
            );
        }
        // The original is there, and first: it is at distance 0 from the current.
        let d = max_abs_diff(&sols[0], &q);
        max_orig = max_orig.max(d);
        assert!(d < 1e-6, "q = {q:?} not first among {sols:?}");
        // Ordered by distance from the current configuration.
        for w in sols.windows(2) {
            assert!(joint_distance(&w[0], &q) <= joint_distance(&w[1], &q));
        }
    }
    eprintln!(
        "{N} configurations: max position error {max_p:.3e} m, max rotation error \
         {max_r:.3e} rad, max |q − original| {max_orig:.3e} rad; solutions per pose \
         (0..=8): {counts:?}"
    );
}

#[test]
fn solutions_are_ordered_by_distance_from_any_current_configuration() {
    let m = model();
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    for _ in 0..2000 {
        let q = random_q(&m, &mut rng);
        let current = random_q(&m, &mut rng);
        let pose = m.dkm(&q);
        let sols = m.ikm(&pose, &current).expect("reachable by construction");
        assert!(sols.iter().any(|s| max_abs_diff(s, &q) < 1e-6));
        for w in sols.windows(2) {
            assert!(joint_distance(&w[0], &current) <= joint_distance(&w[1], &current));
        }
        for s in &sols {
            let (ep, er) = pose_error(&m, s, &pose);
            assert!(ep < 1e-9 && er < 1e-9);
        }
    }
}

#[test]
fn there_are_eight_branches_before_the_limits() {
    let m = model();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut eight = 0;
    for _ in 0..2000 {
        let q: [f64; 6] = std::array::from_fn(|_| rng.random_range(-3.1..3.1));
        let pose = m.dkm(&q);
        let b = m.ikm_branches(&pose, &q).expect("real by construction");
        assert!(b.iter().any(|s| max_abs_diff(s, &q.map(wrap)) < 1e-6));
        for s in &b {
            let (ep, er) = pose_error(&m, s, &pose);
            assert!(ep < 1e-9 && er < 1e-9, "{s:?}");
        }
        eight += usize::from(b.len() == 8);
    }
    assert!(eight > 1990, "generic poses have 8 branches: {eight}/2000");
}

fn wrap(a: f64) -> f64 {
    let r = a.rem_euclid(std::f64::consts::TAU);
    if r > std::f64::consts::PI {
        r - std::f64::consts::TAU
    } else {
        r
    }
}

#[test]
fn targets_beyond_reach_are_out_of_reach() {
    let m = model();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let b = m.reach_bounds();
    for _ in 0..500 {
        let q = random_q(&m, &mut rng);
        let mut pose = m.dkm(&q);
        // Push the target radially 0.5 m past the maximum reach.
        let dir = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            0.3,
        )
        .normalize();
        let p = Vector3::new(0.0, 0.0, b.centre_z) + dir * (b.r_max + 0.5);
        pose.fixed_view_mut::<3, 1>(0, 3).copy_from(&p);
        assert_eq!(m.ikm(&pose, &q), Err(IkError::OutOfReach));
        assert_eq!(m.ikm_branches(&pose, &q), Err(IkError::OutOfReach));
    }
    // A wrist centre inside the cylinder of radius d2 about z_M has no real q1.
    let mut pose = m.dkm(&[0.0; 6]);
    pose.fixed_view_mut::<3, 1>(0, 3)
        .copy_from(&Vector3::new(0.0, 0.0, 0.5 - 0.22));
    assert_eq!(m.ikm(&pose, &[0.0; 6]), Err(IkError::OutOfReach));
}

#[test]
fn poses_reachable_only_outside_the_limits_are_reported_so() {
    let m = model();
    let mut rng = ChaCha8Rng::seed_from_u64(13);
    let mut outside = 0;
    for _ in 0..3000 {
        let q: [f64; 6] = std::array::from_fn(|_| rng.random_range(-3.1..3.1));
        let pose = m.dkm(&q);
        let branches = m.ikm_branches(&pose, &q).expect("real by construction");
        match m.ikm(&pose, &q) {
            Ok(sols) => assert!(!sols.is_empty()),
            Err(e) => {
                assert_eq!(e, IkError::OutsideJointLimits, "q = {q:?}");
                // No branch can be brought into the limits by whole turns.
                for s in &branches {
                    let inside = (0..6).all(|j| {
                        (-2..=2).any(|k| {
                            let x = s[j] + f64::from(k) * std::f64::consts::TAU;
                            x >= m.q_min()[j] - 1e-9 && x <= m.q_max()[j] + 1e-9
                        })
                    });
                    assert!(!inside, "{s:?} fits the limits");
                }
                outside += 1;
            }
        }
    }
    assert!(outside > 100, "only {outside} poses outside the limits");
    // A concrete one: q1 = 150° puts the arm behind, where neither shoulder branch fits.
    let q = [150f64.to_radians(), 0.3, 0.5, 0.2, -0.4, 0.1];
    assert_eq!(
        m.ikm(&m.dkm(&q), &[0.0; 6]),
        Err(IkError::OutsideJointLimits)
    );
}

#[test]
fn wrist_singular_poses_keep_the_current_q4() {
    let m = model();
    let mut rng = ChaCha8Rng::seed_from_u64(17);
    for _ in 0..500 {
        let mut q = random_q(&m, &mut rng);
        q[4] = 0.0;
        let pose = m.dkm(&q);
        // Current = q: q itself comes back first.
        let sols = m.ikm(&pose, &q).expect("reachable");
        assert!(max_abs_diff(&sols[0], &q) < 1e-9, "{:?} vs {q:?}", sols[0]);
        // Another current q4: kept when q6 = q4 + q6 − q4' fits its limits.
        let mut current = q;
        current[3] = rng.random_range(m.q_min()[3]..=m.q_max()[3]);
        let sols = m.ikm(&pose, &current).expect("reachable");
        for s in &sols {
            let (ep, er) = pose_error(&m, s, &pose);
            assert!(ep < 1e-9 && er < 1e-9);
        }
        // The solution on q's own arm branch keeps the current q4 when q6 = q4 + q6 − q4'
        // fits its limits (another arm branch may be nearer, e.g. near the elbow
        // singularity).
        let q6 = q[3] + q[5] - current[3];
        if q6 >= m.q_min()[5] && q6 <= m.q_max()[5] {
            let expect = [q[0], q[1], q[2], current[3], 0.0, q6];
            assert!(
                sols.iter().any(|s| max_abs_diff(s, &expect) < 1e-9),
                "q {q:?} current {current:?} sols {sols:?}"
            );
        }
    }
}

#[test]
fn solutions_on_a_joint_limit_are_snapped_and_accepted() {
    let m = model();
    let mut rng = ChaCha8Rng::seed_from_u64(19);
    for _ in 0..500 {
        let mut q = random_q(&m, &mut rng);
        let j = rng.random_range(0..6usize);
        q[j] = if rng.random_bool(0.5) {
            m.q_min()[j]
        } else {
            m.q_max()[j]
        };
        let pose = m.dkm(&q);
        let sols = m.ikm(&pose, &q).expect("on the limit is inside");
        assert!(max_abs_diff(&sols[0], &q) < 1e-6);
        assert!(sols.iter().all(|s| m.within_limits(s)));
        assert!(
            sols.iter()
                .all(|s| (0..6).all(|k| s[k] >= m.q_min()[k] && s[k] <= m.q_max()[k])),
            "snapped exactly into the limits"
        );
    }
}

#[test]
fn bad_input_is_refused() {
    let m = model();
    let mut pose = m.dkm(&[0.1; 6]);
    assert_eq!(m.ikm(&pose, &[f64::NAN; 6]), Err(IkError::NonFinite));
    pose[(0, 3)] = f64::INFINITY;
    assert_eq!(m.ikm(&pose, &[0.0; 6]), Err(IkError::NonFinite));
    let mut skew = m.dkm(&[0.1; 6]);
    skew[(0, 0)] *= 1.1;
    assert_eq!(m.ikm(&skew, &[0.0; 6]), Err(IkError::NotRigid));
    let mut mirror = m.dkm(&[0.1; 6]);
    mirror.fixed_view_mut::<3, 1>(0, 0).neg_mut();
    assert_eq!(m.ikm(&mirror, &[0.0; 6]), Err(IkError::NotRigid));
    let p = Vector3::new(f64::NAN, 0.0, 0.0);
    assert_eq!(m.ikm_point(&p, &[0.0; 6]), Err(IkError::NonFinite));
    assert_eq!(m.workspace_test(&p), Err(WorkspaceError::NonFinite));
}

#[test]
fn points_of_the_workspace_are_reachable_by_the_position_only_ikm() {
    let m = model();
    let mut rng = ChaCha8Rng::seed_from_u64(23);
    let (mut max_p, mut in_plane, mut top_down) = (0.0_f64, 0, 0);
    for _ in 0..N {
        let q = random_q(&m, &mut rng);
        let p = m.tool_point(&q);
        assert_eq!(m.workspace_precheck(&p), Ok(()), "{p}");
        assert_eq!(m.workspace_test(&p), Ok(()), "q = {q:?}, p = {p}");
        let current = random_q(&m, &mut rng);
        let s = m
            .ikm_point(&p, &current)
            .unwrap_or_else(|e| panic!("q = {q:?}: {e}"));
        assert!(m.within_limits(&s.q));
        let e = (m.tool_point(&s.q) - p).norm();
        max_p = max_p.max(e);
        assert!(e < 1e-9, "{e}");
        assert!((position(&s.pose) - p).norm() < 1e-9);
        assert!(s.solutions.iter().any(|x| max_abs_diff(x, &s.q) < 1e-7));
        assert!((s.pose.fixed_view::<3, 1>(0, 2) - s.approach).norm() < 1e-9);
        in_plane += usize::from(s.in_plane);
        top_down += usize::from(s.tilt < 1e-9);
    }
    eprintln!(
        "{N} workspace points: max position error {max_p:.3e} m; {in_plane} approached in \
         the vertical plane, {top_down} top-down"
    );
}

#[test]
fn points_of_configurations_on_a_limit_are_in_the_workspace() {
    let m = model();
    let mut rng = ChaCha8Rng::seed_from_u64(41);
    for _ in 0..2000 {
        let mut q = random_q(&m, &mut rng);
        let j = rng.random_range(0..5usize);
        q[j] = if rng.random_bool(0.5) {
            m.q_min()[j]
        } else {
            m.q_max()[j]
        };
        let p = m.tool_point(&q);
        let s = m
            .ikm_point(&p, &q)
            .unwrap_or_else(|e| panic!("q = {q:?}: {e}"));
        assert!((m.tool_point(&s.q) - p).norm() < 1e-9);
        assert!(m.within_limits(&s.q));
    }
}

#[test]
fn points_far_away_are_not_in_the_workspace() {
    let m = model();
    let b = m.reach_bounds();
    let mut rng = ChaCha8Rng::seed_from_u64(29);
    for _ in 0..1000 {
        let dir = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        )
        .normalize();
        let p = Vector3::new(0.0, 0.0, b.centre_z) + dir * (b.r_max + rng.random_range(0.01..3.0));
        let e = m.workspace_test(&p).expect_err("beyond reach");
        assert!(
            matches!(
                e,
                WorkspaceError::BeyondMaxReach | WorkspaceError::OutsideHeightRange
            ),
            "{e:?}"
        );
        assert_eq!(m.ikm_point(&p, &[0.0; 6]), Err(IkError::OutOfReach));
        let p = Vector3::new(0.0, 0.0, b.centre_z) + dir * rng.random_range(0.0..b.r_min);
        assert!(
            m.workspace_test(&p).is_err(),
            "{p} is inside the minimum reach"
        );
    }
    assert_eq!(
        m.workspace_test(&Vector3::new(0.3, 0.0, b.z_min - 0.01)),
        Err(WorkspaceError::OutsideHeightRange)
    );
}

#[test]
fn the_workspace_test_and_the_position_only_ikm_agree() {
    let m = model();
    let mut rng = ChaCha8Rng::seed_from_u64(31);
    let (mut yes, mut pre, mut exact) = (0, 0, 0);
    for _ in 0..600 {
        let p = Vector3::new(
            rng.random_range(-1.2..1.2),
            rng.random_range(-1.2..1.2),
            rng.random_range(-0.6..1.4),
        );
        let w = m.workspace_test(&p);
        let ik = m.ikm_point(&p, &[0.0; 6]);
        assert_eq!(
            w.is_ok(),
            ik.is_ok(),
            "{p}: {w:?} vs {:?}",
            ik.as_ref().err()
        );
        match w {
            Ok(()) => yes += 1,
            Err(WorkspaceError::OutOfReach | WorkspaceError::OutsideJointLimits) => {
                assert_eq!(m.workspace_precheck(&p), Ok(()));
                exact += 1;
            }
            Err(_) => {
                assert_eq!(ik.as_ref().err(), Some(&IkError::OutOfReach));
                pre += 1;
            }
        }
        if let Ok(s) = ik {
            assert!((m.tool_point(&s.q) - p).norm() < 1e-9);
        }
    }
    eprintln!(
        "600 box points: {yes} reachable, {pre} refused by the pre-check, {exact} by the IKM"
    );
    assert!(yes > 50 && pre > 50 && exact > 10, "{yes} {pre} {exact}");
}

#[test]
fn a_given_approach_is_honoured() {
    let m = model();
    let mut rng = ChaCha8Rng::seed_from_u64(37);
    for _ in 0..1000 {
        let q = random_q(&m, &mut rng);
        let t = m.dkm(&q);
        let a = t.fixed_view::<3, 1>(0, 2).into_owned();
        let s = m
            .ikm_approach(&position(&t), &a, &q)
            .expect("the configuration's own approach");
        let ts = m.dkm(&s);
        assert!((position(&ts) - position(&t)).norm() < 1e-9);
        assert!((ts.fixed_view::<3, 1>(0, 2) - a).norm() < 1e-9);
    }
}
