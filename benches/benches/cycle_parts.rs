//! `cycle_parts`: criterion micro-benchmarks of what one operative cycle is made of: CAN
//! encode and decode (`rt_core::can::map`), the odometry step (`rt_core::odometry`), the
//! navigation step (`operative::navigation::Navigator`) and the joint profile step
//! (`operative::movement::Movement`, OLARA's motion generation).
//!
//! `cargo bench -p benches --bench cycle_parts -- [--quick] [FILTER]`; the figures also go
//! to `target/bench-results/cycle_parts.json`.

use benches::micro;
use criterion::Criterion;
use operative::movement::{JointLimits, Joints, Movement};
use operative::navigation::Navigator;
use rt_core::can::CanFrame;
use rt_core::can::map::{self, ArmCard, ArmCmd, ArmStateMsg, BaseCmd, BaseEnc, Sonar};
use rt_core::config::KnowledgeBase;
use rt_core::odometry::{Odometry, Pose2, Wheels};
use rt_core::sensing::ObstacleSet;
use std::hint::black_box;
use std::time::{Duration, Instant, SystemTime};

/// Loop period the steps are computed for (s).
const DT_BASE: f64 = 0.005;
const DT_ARM: f64 = 0.002;

/// What the table calls each part: (group, function, what).
const PARTS: &[(&str, &str, &str)] = &[
    ("can", "encode_base_cmd", "BASE_CMD wheel setpoints → frame"),
    (
        "can",
        "encode_arm_cmd",
        "ARM_B_CMD 3 joints + gripper → frame",
    ),
    ("can", "decode_base_enc", "frame → BASE_ENC encoder counts"),
    (
        "can",
        "decode_arm_state",
        "frame → ARM_A_STATE 3 joints + flags",
    ),
    ("can", "decode_sonar", "frame → SONAR_2 four ranges"),
    (
        "can",
        "decode_cycle_mix",
        "the 10 card frames of one period, decoded",
    ),
    (
        "odometry",
        "update_ticks",
        "encoder counts → pose (eq. 3-7)",
    ),
    (
        "navigation",
        "track_free",
        "Navigator::step (the cycle's half), no obstacle",
    ),
    (
        "navigation",
        "track_corridor",
        "Navigator::step (the cycle's half), corridor + box, 284 points",
    ),
    (
        "navigation",
        "plan_free",
        "one planner round (off the cycle), no obstacle",
    ),
    (
        "navigation",
        "plan_corridor",
        "one planner round (off the cycle), corridor + box",
    ),
    ("movement", "step_target", "Ruckig profile step, 6 joints"),
    (
        "movement",
        "step_direct",
        "direct-mode velocity step, 6 joints",
    ),
];

fn can(c: &mut Criterion) {
    let mut g = c.benchmark_group("can");
    let cmd = BaseCmd {
        omega_right: 1.25,
        omega_left: -0.75,
        enable: true,
        counter: 3,
    };
    g.bench_function("encode_base_cmd", |b| b.iter(|| black_box(&cmd).encode()));
    let arm = ArmCmd {
        card: ArmCard::B,
        q: [0.3, -0.2, 1.1],
        enable: true,
        gripper_cmd: map::gripper_cmd::CLOSE,
        counter: 9,
    };
    g.bench_function("encode_arm_cmd", |b| b.iter(|| black_box(&arm).encode()));

    let enc = BaseEnc {
        ticks_right: 123_456,
        ticks_left: -98_765,
    }
    .encode()
    .expect("BASE_ENC encodes");
    g.bench_function("decode_base_enc", |b| {
        b.iter(|| map::decode(black_box(&enc)))
    });
    let state = ArmStateMsg {
        card: ArmCard::A,
        q: [0.1, 0.2, -0.3],
        motors_enabled: true,
        ..ArmStateMsg::default()
    }
    .encode()
    .expect("ARM_A_STATE encodes");
    g.bench_function("decode_arm_state", |b| {
        b.iter(|| map::decode(black_box(&state)))
    });
    let sonar = Sonar {
        block: 2,
        ranges: [0.5, 1.0, 2.0, 2.9],
    }
    .encode()
    .expect("SONAR_2 encodes");
    g.bench_function("decode_sonar", |b| {
        b.iter(|| map::decode(black_box(&sonar)))
    });

    let mut mix: Vec<CanFrame> = vec![enc, state, sonar];
    mix.push(
        ArmStateMsg {
            card: ArmCard::B,
            ..ArmStateMsg::default()
        }
        .encode()
        .expect("ARM_B_STATE encodes"),
    );
    for block in [0, 1, 3, 4, 5] {
        mix.push(
            Sonar {
                block,
                ranges: [1.5; 4],
            }
            .encode()
            .expect("SONAR encodes"),
        );
    }
    mix.push(
        map::BaseStatus::default()
            .encode()
            .expect("BASE_STATUS encodes"),
    );
    g.bench_function("decode_cycle_mix", |b| {
        b.iter(|| {
            for f in black_box(&mix) {
                let _ = black_box(map::decode(f));
            }
        })
    });
    g.finish();
}

fn odometry(c: &mut Criterion) {
    let kb = KnowledgeBase::embedded();
    let mut odo = Odometry::new(&kb.base, Pose2::default());
    let (mut l, mut r) = (0i32, 0i32);
    c.benchmark_group("odometry")
        .bench_function("update_ticks", |b| {
            b.iter(|| {
                l = l.wrapping_add(37);
                r = r.wrapping_add(41);
                black_box(odo.update_ticks(black_box(Wheels { left: l, right: r })))
            })
        });
}

/// A corridor 2 m wide along x (walls every 5 cm over 6 m) and a box 2 m ahead, in R_B.
fn corridor() -> ObstacleSet {
    let mut o = ObstacleSet::new();
    for i in 0..120 {
        let x = -1.0 + 0.05 * f64::from(i);
        o.push(x, 1.0);
        o.push(x, -1.0);
    }
    for i in 0..11 {
        let t = 0.04 * f64::from(i);
        o.push(2.0, 0.1 + t);
        o.push(2.4, 0.1 + t);
        o.push(2.0 + t, 0.1);
        o.push(2.0 + t, 0.5);
    }
    o
}

/// The navigation as OLMRA's process runs it, its two halves measured apart: `track_*` is
/// the cycle's step (the tracker, planner moved out), `plan_*` one round of the planner
/// (every `plan_period`, off the cycle). The pose is integrated from the commands; the run
/// starts over at the target or after 20 s of motion.
fn nav_bench(c: &mut Criterion, name: &str, obstacles: ObstacleSet) {
    let kb = KnowledgeBase::embedded();
    let mut nav = Navigator::new(&kb.navigation, &kb.base, &kb.safety);
    let mut planner = nav.detach_planner().expect("the planner starts inline");
    let every = (kb.navigation.plan_period / DT_BASE).round().max(1.0) as u32;
    let target = Pose2 {
        x: 4.0,
        y: 0.0,
        theta: 0.0,
    };
    let mut pose = Pose2::default();
    let mut steps = 0u32;
    let mut step = |nav: &mut Navigator, timed: &mut Duration| {
        let t = Instant::now();
        let cmd = nav.step(pose, target, black_box(&obstacles), DT_BASE);
        *timed += t.elapsed();
        pose = rt_core::odometry::step(
            pose,
            (cmd.v - cmd.omega * kb.base.half_track) * DT_BASE,
            (cmd.v + cmd.omega * kb.base.half_track) * DT_BASE,
            kb.base.half_track,
        );
        steps += 1;
        if steps > 4000 || (pose.x - target.x).hypot(pose.y - target.y) < 0.05 {
            pose = Pose2::default();
            nav.reset();
            steps = 0;
        }
        black_box(cmd);
    };
    let mut g = c.benchmark_group("navigation");
    g.bench_function(format!("track_{name}"), |b| {
        b.iter_custom(|iters| {
            let mut timed = Duration::ZERO;
            for i in 0..iters {
                if i % u64::from(every) == 0 {
                    planner.round(); // untimed: the planner's thread
                }
                step(&mut nav, &mut timed);
            }
            timed
        })
    });
    g.bench_function(format!("plan_{name}"), |b| {
        b.iter_custom(|iters| {
            let mut timed = Duration::ZERO;
            for _ in 0..iters {
                let mut untimed = Duration::ZERO;
                for _ in 0..every {
                    step(&mut nav, &mut untimed);
                }
                let t = Instant::now();
                planner.round();
                timed += t.elapsed();
            }
            timed
        })
    });
}

fn navigation(c: &mut Criterion) {
    nav_bench(c, "free", ObstacleSet::new());
    nav_bench(c, "corridor", corridor());
}

fn movement(c: &mut Criterion) {
    let kb = KnowledgeBase::embedded();
    let limits = JointLimits::from_config(&kb.arm);
    let mid: Joints = std::array::from_fn(|k| 0.5 * (kb.arm.q_min[k] + kb.arm.q_max[k]));
    let far: Joints = std::array::from_fn(|k| mid[k] + 0.3 * (kb.arm.q_max[k] - mid[k]));
    let v_max = kb.arm.v_max;
    let mut m = Movement::new(limits, DT_ARM, mid);
    let mut towards_far = true;
    let mut g = c.benchmark_group("movement");
    g.bench_function("step_target", |b| {
        b.iter(|| {
            if !m.is_profiling() {
                let t = if towards_far { &far } else { &mid };
                towards_far = !towards_far;
                m.start_target(t, &v_max).expect("target inside the limits");
            }
            black_box(m.step_target())
        })
    });
    let mut d = Movement::new(limits, DT_ARM, mid);
    let mut k = 0u32;
    g.bench_function("step_direct", |b| {
        b.iter(|| {
            k = k.wrapping_add(1);
            let s = if (k / 500).is_multiple_of(2) {
                0.2
            } else {
                -0.2
            };
            black_box(d.step_direct(black_box(&[s; 6])))
        })
    });
    g.finish();
}

fn main() {
    micro::keep_only_criterion_args();
    let start = SystemTime::now() - Duration::from_secs(1);
    let mut c = Criterion::default()
        .output_directory(&micro::criterion_dir())
        .configure_from_args();
    can(&mut c);
    odometry(&mut c);
    navigation(&mut c);
    movement(&mut c);
    c.final_summary();
    micro::summarize("cycle_parts", PARTS, start);
}
