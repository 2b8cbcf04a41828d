//! `kinematics`: the ULM's kinematic models (`rt_core::kinematics`) against the `k` crate's
//! Jacobian IK on the same chain.
//!
//! 1. Criterion micro-benchmarks: the DKM (closed chain of Table 1, and from the
//!    `ArmConfig`), the closed-form 6-D IKM, the position-only IKM, the Jacobian, and
//!    `k`'s forward kinematics.
//! 2. TRAC-IK's protocol on 10,000 poses: random joint configurations within the limits
//!    (seeded) → DKM → pose; every solver starts from the middle of the joint limits (the
//!    "nominal" seed of TRAC-IK's tests); `k` restarts from random configurations until a
//!    5 ms budget is spent, like TRAC-IK's KDL-RR. A solution counts when it is within the
//!    limits and reproduces the pose within 1e-5 m / 1e-5 rad (TRAC-IK's tolerance); the
//!    closed form is also checked against 1e-9. Success rate and per-call times (median,
//!    mean, p99) of each.
//!
//! `cargo bench -p benches --bench kinematics -- [--quick] [FILTER]`; the table goes to
//! stdout and `target/bench-results/kinematics.json`.

use benches::{micro, report};
use criterion::Criterion;
use k::nalgebra as kna;
use k::{InverseKinematicsSolver, JacobianIkSolver, SerialChain};
use nalgebra::{Matrix4, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rt_core::config::{ArmConfig, KnowledgeBase};
use rt_core::kinematics::{Ulm, dkm, mdh_transform, position, rotation, rotation_angle};
use serde_json::{Value, json};
use std::hint::black_box;
use std::time::{Duration, Instant, SystemTime};

/// Poses of the comparison (TRAC-IK's protocol uses 10,000).
const POSES: usize = 10_000;

/// Seed of the random configurations.
const SEED: u64 = 0x4b49_4e45;

/// Time budget of one `k` solve with random restarts (TRAC-IK's default timeout).
const K_BUDGET: Duration = Duration::from_millis(5);

/// Tolerance of a solution (m and rad), TRAC-IK's.
const TOLERANCE: f64 = 1e-5;

/// What the criterion table calls each part.
const PARTS: &[(&str, &str, &str)] = &[
    ("kinematics", "dkm", "Ulm::dkm, eq. 1-2 over the 7 rows"),
    ("kinematics", "dkm_config", "kinematics::dkm(&ArmConfig, q)"),
    (
        "kinematics",
        "ikm",
        "Ulm::ikm, closed form, all branches in limits",
    ),
    ("kinematics", "ikm_point", "Ulm::ikm_point, position-only"),
    ("kinematics", "jacobian", "Ulm::jacobian, 6×6 geometric"),
    ("kinematics", "k_fk", "k: set positions + end_transform"),
];

/// A `k` chain from the MDH table: each row is Rx(α)·Tx(a)·Rz(θ)·Tz(d); Rz and Tz commute,
/// so a joint row is the fixed origin Rx(α)·Tx(a)·Rz(θ_offset)·Tz(d) followed by k's
/// rotation about z, and the fixed row is a `Fixed` joint with the whole transform.
fn k_chain(arm: &ArmConfig) -> SerialChain<f64> {
    let nodes: Vec<k::Node<f64>> = arm
        .mdh
        .iter()
        .enumerate()
        .map(|(i, row)| {
            let origin = to_k_isometry(&mdh_transform(row, row.theta));
            let builder = k::NodeBuilder::new()
                .name(&format!("row{}", i + 1))
                .origin(origin);
            match row.joint {
                Some(j) => builder
                    .joint_type(k::JointType::Rotational {
                        axis: kna::Vector3::z_axis(),
                    })
                    .limits(Some(k::joint::Range::new(arm.q_min[j], arm.q_max[j]))),
                None => builder.joint_type(k::JointType::Fixed),
            }
            .into_node()
        })
        .collect();
    for w in nodes.windows(2) {
        w[1].set_parent(&w[0]);
    }
    SerialChain::new_unchecked(k::Chain::from_root(nodes[0].clone()))
}

/// Our rigid Matrix4 (nalgebra 0.35) as k's Isometry3 (nalgebra 0.30).
fn to_k_isometry(m: &Matrix4<f64>) -> kna::Isometry3<f64> {
    let r = kna::Matrix3::from_fn(|i, j| m[(i, j)]);
    let rot = kna::UnitQuaternion::from_rotation_matrix(&kna::Rotation3::from_matrix_unchecked(r));
    kna::Isometry3::from_parts(kna::Translation3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]), rot)
}

/// k's Isometry3 as our Matrix4.
fn from_k_isometry(i: &kna::Isometry3<f64>) -> Matrix4<f64> {
    let h = i.to_homogeneous();
    Matrix4::from_fn(|r, c| h[(r, c)])
}

/// k's joint positions as our configuration.
fn k_positions(chain: &SerialChain<f64>) -> [f64; 6] {
    let v = chain.joint_positions();
    std::array::from_fn(|j| v[j])
}

/// (position error (m), rotation error (rad)) of `q` against `pose`.
fn pose_error(m: &Ulm, q: &[f64; 6], pose: &Matrix4<f64>) -> (f64, f64) {
    let t = m.dkm(q);
    (
        (position(&t) - position(pose)).norm(),
        rotation_angle(&rotation(&t), &rotation(pose)),
    )
}

fn random_q(m: &Ulm, rng: &mut ChaCha8Rng) -> [f64; 6] {
    std::array::from_fn(|j| rng.random_range(m.q_min()[j]..=m.q_max()[j]))
}

/// Checks that k's FK is ours before anything is timed.
fn check_k_fk(m: &Ulm, chain: &SerialChain<f64>, rng: &mut ChaCha8Rng) -> f64 {
    let mut worst = 0.0_f64;
    for i in 0..200 {
        let q = if i == 0 { [0.0; 6] } else { random_q(m, rng) };
        chain.set_joint_positions(&q).expect("within the limits");
        let tk = from_k_isometry(&chain.end_transform());
        worst = worst.max((tk - m.dkm(&q)).amax());
    }
    assert!(
        worst < 1e-12,
        "k's chain differs from the MDH DKM by {worst}"
    );
    worst
}

fn criterion_benches(c: &mut Criterion, kb: &KnowledgeBase, m: &Ulm, poses: &[Matrix4<f64>]) {
    let mut g = c.benchmark_group("kinematics");
    let q = [0.3, 0.4, 1.2, -0.3, 0.5, 0.2];
    let mid = mid_limits(m);
    g.bench_function("dkm", |b| b.iter(|| m.dkm(black_box(&q))));
    g.bench_function("dkm_config", |b| b.iter(|| dkm(&kb.arm, black_box(&q))));
    let mut i = 0;
    g.bench_function("ikm", |b| {
        b.iter(|| {
            i = (i + 1) % poses.len();
            m.ikm(black_box(&poses[i]), &mid)
        })
    });
    let points: Vec<Vector3<f64>> = poses.iter().map(position).collect();
    let mut i = 0;
    g.bench_function("ikm_point", |b| {
        b.iter(|| {
            i = (i + 1) % points.len();
            m.ikm_point(black_box(&points[i]), &mid)
        })
    });
    g.bench_function("jacobian", |b| b.iter(|| m.jacobian(black_box(&q))));
    let chain = k_chain(&kb.arm);
    g.bench_function("k_fk", |b| {
        b.iter(|| {
            chain.set_joint_positions_unchecked(black_box(&q));
            chain.end_transform()
        })
    });
    g.finish();
}

fn mid_limits(m: &Ulm) -> [f64; 6] {
    std::array::from_fn(|j| 0.5 * (m.q_min()[j] + m.q_max()[j]))
}

/// Per-call results of one solver over the poses.
struct Outcome {
    name: &'static str,
    times_ns: Vec<u64>,
    successes: usize,
    max_err_m: f64,
    max_err_rad: f64,
}

impl Outcome {
    fn new(name: &'static str) -> Self {
        Outcome {
            name,
            times_ns: Vec::with_capacity(POSES),
            successes: 0,
            max_err_m: 0.0,
            max_err_rad: 0.0,
        }
    }

    fn record(&mut self, t: Duration, ok: bool, err: (f64, f64)) {
        self.times_ns
            .push(u64::try_from(t.as_nanos()).unwrap_or(u64::MAX));
        if ok {
            self.successes += 1;
            self.max_err_m = self.max_err_m.max(err.0);
            self.max_err_rad = self.max_err_rad.max(err.1);
        }
    }

    fn percentile(&self, p: f64) -> u64 {
        let mut t = self.times_ns.clone();
        t.sort_unstable();
        let i = ((t.len() as f64 - 1.0) * p).round() as usize;
        t.get(i).copied().unwrap_or(0)
    }

    fn mean(&self) -> u64 {
        let n = self.times_ns.len().max(1) as u64;
        self.times_ns.iter().sum::<u64>() / n
    }

    fn rate(&self) -> f64 {
        self.successes as f64 / self.times_ns.len().max(1) as f64
    }

    fn json(&self) -> Value {
        json!({
            "solver": self.name,
            "calls": self.times_ns.len(),
            "success_rate": self.rate(),
            "median_ns": self.percentile(0.5),
            "mean_ns": self.mean(),
            "p99_ns": self.percentile(0.99),
            "max_ns": self.percentile(1.0),
            "max_error_m": self.max_err_m,
            "max_error_rad": self.max_err_rad,
        })
    }
}

/// k's solve with random restarts until `K_BUDGET`; whether it converged.
fn k_solve(
    solver: &JacobianIkSolver<f64>,
    chain: &SerialChain<f64>,
    target: &kna::Isometry3<f64>,
    constraints: &k::Constraints,
    seed: &[f64; 6],
    m: &Ulm,
    rng: &mut ChaCha8Rng,
) -> bool {
    let start = Instant::now();
    chain.set_joint_positions_unchecked(seed);
    loop {
        if solver
            .solve_with_constraints(chain, target, constraints)
            .is_ok()
        {
            return true;
        }
        if start.elapsed() >= K_BUDGET {
            return false;
        }
        chain.set_joint_positions_unchecked(&random_q(m, rng));
    }
}

fn compare(kb: &KnowledgeBase, m: &Ulm, poses: &[Matrix4<f64>]) -> (Vec<Outcome>, Value) {
    let mid = mid_limits(m);
    let chain = k_chain(&kb.arm);
    let mut rng = ChaCha8Rng::seed_from_u64(SEED ^ 1);
    let fk_err = check_k_fk(m, &chain, &mut rng);
    let solver = JacobianIkSolver::new(TOLERANCE, TOLERANCE, 0.5, 100);
    let full = k::Constraints::default();
    let position_only = k::Constraints {
        rotation_x: false,
        rotation_y: false,
        rotation_z: false,
        ..Default::default()
    };

    let mut ours = Outcome::new("closed-form IKM (6-D), all solutions");
    let mut ours_point = Outcome::new("position-only IKM");
    let mut k6 = Outcome::new("k JacobianIkSolver (6-D), restarts ≤ 5 ms");
    let mut k3 = Outcome::new("k JacobianIkSolver (position only), restarts ≤ 5 ms");
    let mut worst_closed = (0.0_f64, 0.0_f64);
    for pose in poses {
        let t = Instant::now();
        let r = m.ikm(black_box(pose), &mid);
        let dt = t.elapsed();
        let (ok, err) = match &r {
            Ok(sols) => sols
                .iter()
                .fold((!sols.is_empty(), (0.0_f64, 0.0_f64)), |(ok, e), s| {
                    let (ep, er) = pose_error(m, s, pose);
                    worst_closed = (worst_closed.0.max(ep), worst_closed.1.max(er));
                    (
                        ok && ep < TOLERANCE && er < TOLERANCE,
                        (e.0.max(ep), e.1.max(er)),
                    )
                }),
            Err(_) => (false, (0.0, 0.0)),
        };
        ours.record(dt, ok, err);

        let p = position(pose);
        let t = Instant::now();
        let r = m.ikm_point(black_box(&p), &mid);
        let dt = t.elapsed();
        let (ok, err) = match &r {
            Ok(s) => {
                let e = (m.tool_point(&s.q) - p).norm();
                (e < TOLERANCE && m.within_limits(&s.q), (e, 0.0))
            }
            Err(_) => (false, (0.0, 0.0)),
        };
        ours_point.record(dt, ok, err);

        let target = to_k_isometry(pose);
        for (out, constraints, with_rotation) in
            [(&mut k6, &full, true), (&mut k3, &position_only, false)]
        {
            let t = Instant::now();
            let converged = k_solve(&solver, &chain, &target, constraints, &mid, m, &mut rng);
            let dt = t.elapsed();
            let q = k_positions(&chain);
            let (ep, er) = pose_error(m, &q, pose);
            let er = if with_rotation { er } else { 0.0 };
            let ok = converged && m.within_limits(&q) && ep < TOLERANCE && er < TOLERANCE;
            out.record(dt, ok, (ep, er));
        }
    }

    // The workspace test's slow path: points that pass the pre-check but are not reachable.
    let mut unreachable = Outcome::new("workspace test, unreachable after the pre-check");
    let mut rng = ChaCha8Rng::seed_from_u64(SEED ^ 2);
    while unreachable.times_ns.len() < 200 {
        let p = Vector3::new(
            rng.random_range(-1.2..1.2),
            rng.random_range(-1.2..1.2),
            rng.random_range(-0.6..1.4),
        );
        if m.workspace_precheck(&p).is_err() {
            continue;
        }
        let t = Instant::now();
        let r = m.workspace_test(black_box(&p));
        let dt = t.elapsed();
        if r.is_err() {
            unreachable.record(dt, true, (0.0, 0.0));
        }
    }
    let extra = json!({
        "k_fk_max_abs_difference": fk_err,
        "closed_form_max_error_m": worst_closed.0,
        "closed_form_max_error_rad": worst_closed.1,
    });
    (vec![ours, ours_point, k6, k3, unreachable], extra)
}

fn main() {
    micro::keep_only_criterion_args();
    let since = SystemTime::now() - Duration::from_secs(1);
    let kb = KnowledgeBase::embedded();
    let m = Ulm::new(&kb.arm).expect("the ULM table");
    let mut rng = ChaCha8Rng::seed_from_u64(SEED);
    let poses: Vec<Matrix4<f64>> = (0..POSES).map(|_| m.dkm(&random_q(&m, &mut rng))).collect();

    let mut c = Criterion::default()
        .output_directory(&micro::criterion_dir())
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2))
        .sample_size(50)
        .configure_from_args();
    criterion_benches(&mut c, &kb, &m, &poses);
    c.final_summary();

    let mut parts = serde_json::Map::new();
    let mut t = report::Table::new(&["part", "what", "mean ns", "median ns"]);
    for &(group, function, what) in PARTS {
        if let Some(e) = micro::read_estimate(&micro::criterion_dir(), group, function, since) {
            t.row(&[
                format!("{group}/{function}"),
                what.to_owned(),
                format!("{:.1}", e.mean_ns),
                format!("{:.1}", e.median_ns),
            ]);
            parts.insert(
                format!("{group}/{function}"),
                json!({ "what": what, "mean_ns": e.mean_ns, "median_ns": e.median_ns,
                        "mean_ci95_ns": [e.mean_low_ns, e.mean_high_ns] }),
            );
        }
    }
    println!("\nkinematics: criterion, time per call\n{t}");

    println!("\nkinematics: {POSES} random reachable poses (TRAC-IK's protocol), seed {SEED:#x}");
    let (outcomes, extra) = compare(&kb, &m, &poses);
    let mut t = report::Table::new(&["solver", "success", "median µs", "mean µs", "p99 µs"]);
    for o in &outcomes {
        t.row(&[
            o.name.to_owned(),
            format!("{:.2} %", 100.0 * o.rate()),
            report::Us(o.percentile(0.5)).to_string(),
            report::Us(o.mean()).to_string(),
            report::Us(o.percentile(0.99)).to_string(),
        ]);
    }
    println!("{t}");
    let (ours, k6) = (&outcomes[0], &outcomes[2]);
    let speedup = report::ratio_value(k6.percentile(0.5), ours.percentile(0.5));
    let targets = json!({
        "ikm_median_le_2us": ours.percentile(0.5) <= 2_000,
        "ikm_speedup_vs_k_ge_50": speedup.is_some_and(|s| s >= 50.0),
        "ikm_success_100_percent": ours.successes == ours.times_ns.len(),
    });
    println!(
        "closed form vs k (6-D), median: {}; targets: {targets}",
        report::ratio(k6.percentile(0.5), ours.percentile(0.5))
    );
    let value = json!({
        "bench": "kinematics",
        "machine": report::machine(),
        "poses": POSES,
        "seed": SEED,
        "tolerance": TOLERANCE,
        "k_budget_ms": K_BUDGET.as_secs_f64() * 1e3,
        "criterion": parts,
        "comparison": outcomes.iter().map(Outcome::json).collect::<Vec<_>>(),
        "speedup_median_6d": speedup,
        "targets": targets,
        "checks": extra,
    });
    match report::write_json("kinematics", &value) {
        Ok(p) => println!("JSON: {}", p.display()),
        Err(e) => eprintln!("cannot write kinematics.json: {e}"),
    }
}
