//! Checks that the kinematic models never touch the heap (they may be called from the RT
//! cycle), with `assert_no_alloc` as this test binary's global allocator.
//!
//! The checker only runs in debug builds (`cargo test`); with `warn_debug` it counts
//! violations per thread instead of aborting, and the test compares the counts.

#[cfg(debug_assertions)]
mod checked {
    use assert_no_alloc::{AllocDisabler, assert_no_alloc, violation_count};
    use nalgebra::Vector3;
    use rt_core::config::KnowledgeBase;
    use rt_core::kinematics::Ulm;

    #[global_allocator]
    static A: AllocDisabler = AllocDisabler;

    #[test]
    fn the_models_do_not_allocate() {
        let m = Ulm::new(&KnowledgeBase::embedded().arm).expect("the ULM table");
        let q = [0.3, 0.4, 1.2, -0.3, 0.5, 0.2];
        let singular = [0.3, 0.4, 1.2, -0.3, 0.0, 0.2];
        let pose = m.dkm(&q);
        let near = m.tool_point(&q);
        // A point on a limit, and one unreachable after the pre-check: the longest path
        // (every phase of the search, descents included).
        let hard = m.tool_point(&[m.q_max()[0], 0.3, m.q_max()[2], 0.4, -0.5, 0.0]);
        let unreachable = (0..200)
            .map(|i| {
                let a = f64::from(i) * 0.1;
                Vector3::new(0.5 * a.cos(), 0.5 * a.sin(), 0.2 + 0.004 * f64::from(i))
            })
            .find(|p| m.workspace_precheck(p).is_ok() && m.workspace_test(p).is_err())
            .expect("an unreachable point that passes the pre-check");
        let before = violation_count();
        let results = assert_no_alloc(|| {
            let a = m.ikm(&pose, &q).is_ok();
            let b = m.ikm(&m.dkm(&singular), &q).is_ok();
            let c = m.ikm_branches(&pose, &q).is_ok();
            let d = m.ikm_point(&near, &q).is_ok();
            let e = m.ikm_point(&hard, &q).is_ok();
            let f = m.workspace_test(&unreachable).is_err();
            let g = m.jacobian(&q).norm() > 0.0;
            let h = m.singularity(&q).manipulability > 0.0;
            let i = m.min_singular_value(&q) > 0.0;
            [a, b, c, d, e, f, g, h, i]
        });
        assert_eq!(violation_count() - before, 0, "the kinematics allocated");
        assert_eq!(results, [true; 9]);
    }
}
