//! No heap allocation inside the operative cycles: both layers run in lockstep with fake
//! cards and memory io through every mode (direct, shared towards obstacles, target with
//! obstacles, stop, emergency stop, rejected commands, malformed CAN frames, watchdog)
//! inside `assert_no_alloc`; then the iceoryx2 io and the simulated CAN bus are measured
//! the same way, operation by operation, after a warm-up. A positive control proves that
//! an allocation is detected.
//!
//! `assert_no_alloc` checks in debug builds only (how `cargo test` builds), per thread.

mod common;

use assert_no_alloc::{
    AllocDisabler, assert_no_alloc, permit_alloc, reset_violation_count, violation_count,
};
use common::{ArmRig, BaseRig, FakeArmCards, FakeBaseCard, malformed_frames};
use operative::OperativeLayer as _;
use operative::{ArmIo, BaseIo, IceoryxArmIo, IceoryxBaseIo, LayerIo, Olara, Olmra};
use rt_core::can::CanBus;
use rt_core::can::sim::SimCanBus;
use rt_core::config::{ArmConfig, KnowledgeBase};
use rt_core::frames::{
    ARM_JOINTS, ArmCommand, ArmState, BaseCommand, BaseState, Header, LaserScan, agent,
};
use rt_core::odometry::Pose2;
use rt_core::requests::{ArmCmdKind, BaseCmdKind, Mode, PlanState};
use rt_core::services::{
    self, ArmCommandTopic, ArmStateTopic, BaseCommandTopic, BaseStateTopic, LaserTopic,
};
use std::hint::black_box;

#[global_allocator]
static A: AllocDisabler = AllocDisabler;

/// Violations counted while `f` runs inside `assert_no_alloc`.
fn allocations<T>(f: impl FnOnce() -> T) -> (u32, T) {
    reset_violation_count();
    let out = assert_no_alloc(f);
    (violation_count(), out)
}

fn wall_scan(kb: &KnowledgeBase, x: f64) -> LaserScan {
    let mut scan = LaserScan {
        angle_min: -kb.laser.fov as f32 / 2.0,
        angle_increment: (kb.laser.fov / (kb.laser.beams - 1) as f64) as f32,
        range_min: kb.laser.range_min as f32,
        range_max: kb.laser.range_max as f32,
        count: kb.laser.beams as u32,
        ..LaserScan::default()
    };
    for i in 0..kb.laser.beams {
        let a = f64::from(scan.angle_min) + i as f64 * f64::from(scan.angle_increment);
        let r = if a.cos() > 1e-3 {
            (x / a.cos()).min(kb.laser.range_max)
        } else {
            kb.laser.range_max
        };
        scan.ranges[i] = r as f32;
    }
    scan
}

/// A target driven at the loop's pace, the planner on a thread of its own (started and
/// stopped by the caller); returns the steps whose state says a fresh plan was followed.
fn base_with_planner_thread(rig: &mut BaseRig, scan: &LaserScan) -> usize {
    rig.card.sonar[7] = 0.6;
    let mut t = rig.command(BaseCmdKind::Target.code());
    t.target = [2.0, 1.0, 0.3];
    rig.send(t);
    let mut followed = 0;
    for _ in 0..400 {
        let mut s = *scan;
        s.header.stamp_ns = rig.now;
        rig.io.set_laser(&s);
        rig.step();
        if rig.io.state().plan_state == PlanState::Following {
            followed += 1;
        }
        // The loop's pace: the planner plans in wall-clock time.
        std::thread::sleep(std::time::Duration::from_nanos(rig.period));
    }
    followed
}

fn base_in_every_mode(rig: &mut BaseRig, scan: &LaserScan) {
    // Direct mode, with the watchdog firing at the end.
    for _ in 0..200 {
        let c = rig.velocity(0.3, 0.2);
        rig.send(c);
        rig.step();
    }
    rig.steps(60);
    // Shared mode towards the laser's wall and echoes: the filter slows and steers
    // (sweeps, steering candidates), then the watchdog again.
    rig.card.sonar[2] = 0.5;
    let near = wall_scan(&rig.kb, 0.3);
    for _ in 0..200 {
        let mut s = near;
        s.header.stamp_ns = rig.now;
        rig.io.set_laser(&s);
        let c = rig.shared(0.5, 0.1);
        rig.send(c);
        rig.step();
    }
    assert!(
        rig.olmra.shared_limited_cycles() > 50,
        "the shared-mode filter worked: {} cycles",
        rig.olmra.shared_limited_cycles()
    );
    rig.steps(60);
    rig.card.sonar[2] = rig.kb.sonar.range_max;
    // Target mode with obstacles: a box on the laser, echoes on the sonar belt.
    rig.card.sonar[7] = 0.6;
    rig.card.sonar[8] = 0.7;
    rig.card.sonar[15] = 1.5;
    let mut t = rig.command(BaseCmdKind::Target.code());
    t.target = [2.0, 1.0, 0.3];
    rig.send(t);
    for _ in 0..300 {
        let mut s = *scan;
        s.header.stamp_ns = rig.now;
        rig.io.set_laser(&s);
        rig.step();
    }
    assert_eq!(rig.io.state().mode, Mode::Target.code());
    assert!(
        rig.olmra.obstacles().len() > 100,
        "obstacles present: {}",
        rig.olmra.obstacles().len()
    );
    // Stop, rejected commands, malformed frames, emergency stop, reset.
    let c = rig.command(BaseCmdKind::Stop.code());
    rig.send(c);
    rig.steps(20);
    let c = rig.velocity(f64::NAN, 0.0);
    rig.send(c);
    for f in malformed_frames() {
        let _ = rig.card.bus.send(&f);
    }
    rig.steps(5);
    let c = rig.command(BaseCmdKind::Estop.code());
    rig.send(c);
    for _ in 0..100 {
        let c = rig.velocity(0.2, 0.0);
        rig.send(c);
        rig.step();
    }
    assert_eq!(rig.io.state().mode, Mode::Estop.code());
    let c = rig.command(BaseCmdKind::Reset.code());
    rig.send(c);
    rig.steps(20);
    assert_eq!(rig.io.state().mode, Mode::Stopped.code());
    rig.olmra.shutdown(&mut rig.bus);
}

fn arm_in_every_mode(rig: &mut ArmRig, l: &ArmConfig) {
    for _ in 0..300 {
        let mut qd = [0.0; ARM_JOINTS];
        qd[0] = l.v_max[0];
        qd[2] = -0.2;
        let c = rig.velocity(qd);
        rig.send(c);
        rig.step();
    }
    rig.steps(120); // watchdog
    let c = rig.target(
        [0.4, 0.3, 1.0, -0.3, 0.2, 0.8],
        [0.0, 0.3, 0.0, 0.0, 0.0, 0.0],
    );
    rig.send(c);
    rig.steps(1);
    rig.steps(299);
    assert_eq!(rig.io.state().mode, Mode::Target.code());
    // Retarget mid-motion (a new Ruckig plan inside the cycle).
    let c = rig.target(l.q_min, [0.0; ARM_JOINTS]);
    rig.send(c);
    rig.steps(300);
    let c = rig.command(ArmCmdKind::GripperClose.code());
    rig.send(c);
    let c = rig.command(ArmCmdKind::Stop.code());
    rig.send(c);
    rig.steps(20);
    let c = rig.target([f64::NAN; ARM_JOINTS], [0.0; ARM_JOINTS]);
    rig.send(c);
    for f in malformed_frames() {
        let _ = rig.cards.bus.send(&f);
    }
    rig.steps(5);
    let c = rig.command(ArmCmdKind::Estop.code());
    rig.send(c);
    for _ in 0..100 {
        let c = rig.velocity([0.1; ARM_JOINTS]);
        rig.send(c);
        rig.step();
    }
    assert_eq!(rig.io.state().mode, Mode::Estop.code());
    let c = rig.command(ArmCmdKind::Reset.code());
    rig.send(c);
    rig.steps(20);
    assert_eq!(rig.io.state().mode, Mode::Stopped.code());
    rig.olara.shutdown(&mut rig.bus);
}

/// Allocator calls (allocations plus frees) seen in `n` steady-state calls of each
/// iceoryx2 operation, and in `n` full cycles of both layers over iceoryx2 io and the
/// simulated CAN bus, with the number of samples those cycles published.
struct IceoryxFindings {
    command_publish: u32,
    base_command_receive: u32,
    arm_command_receive: u32,
    laser_receive: u32,
    base_state_publish: u32,
    arm_state_publish: u32,
    state_take_newest: u32,
    cycles: u32,
    cycles_published: u64,
}

fn iceoryx_findings(n: usize) -> IceoryxFindings {
    let robot = format!("noalloc{}", std::process::id());
    let kb = KnowledgeBase::embedded();
    let node = services::node(&format!("noalloc-{}", std::process::id())).expect("iceoryx2 node");
    let mut base_io = IceoryxBaseIo::open(&node, &robot).unwrap();
    let mut arm_io = IceoryxArmIo::open(&node, &robot).unwrap();
    let base_cmd_pub = services::publisher::<BaseCommandTopic>(&node, &robot).unwrap();
    let arm_cmd_pub = services::publisher::<ArmCommandTopic>(&node, &robot).unwrap();
    let laser_pub = services::publisher::<LaserTopic>(&node, &robot).unwrap();
    let base_state_sub = services::subscriber::<BaseStateTopic>(&node, &robot).unwrap();
    let arm_state_sub = services::subscriber::<ArmStateTopic>(&node, &robot).unwrap();
    let scan = wall_scan(&kb, 1.0);
    let base_cmd = |seq: u64| BaseCommand {
        header: Header::new(agent::PLMRA, seq, 0),
        kind: BaseCmdKind::Stop.code(),
        ..BaseCommand::default()
    };
    let arm_cmd = |seq: u64| ArmCommand {
        header: Header::new(agent::PLARA, seq, 0),
        kind: ArmCmdKind::Stop.code(),
        ..ArmCommand::default()
    };

    // Warm-up: first loans and receives on every port.
    for seq in 0..50 {
        let _ = services::publish(&base_cmd_pub, base_cmd(seq));
        let _ = services::publish(&arm_cmd_pub, arm_cmd(seq));
        let _ = services::publish(&laser_pub, scan);
        black_box(base_io.next_command());
        black_box(arm_io.next_command());
        base_io.newest_laser(|s| {
            black_box(s.count);
        });
        base_io.publish_state(&BaseState::default());
        arm_io.publish_state(&ArmState::default());
        black_box(services::take_newest(&base_state_sub));
        black_box(services::take_newest(&arm_state_sub));
    }

    let mut seq = 1000u64;
    let mut each = |f: &mut dyn FnMut(u64)| {
        let (v, ()) = allocations(|| {
            for _ in 0..n {
                seq += 1;
                f(seq);
            }
        });
        v
    };
    let command_publish = each(&mut |s| {
        let _ = services::publish(&base_cmd_pub, base_cmd(s));
    });
    // Receives: the peer's publish may allocate (permit_alloc), only the receive is checked.
    let base_command_receive = each(&mut |s| {
        permit_alloc(|| {
            let _ = services::publish(&base_cmd_pub, base_cmd(s));
        });
        black_box(base_io.next_command());
    });
    let arm_command_receive = each(&mut |s| {
        permit_alloc(|| {
            let _ = services::publish(&arm_cmd_pub, arm_cmd(s));
        });
        black_box(arm_io.next_command());
    });
    let laser_receive = each(&mut |_| {
        permit_alloc(|| {
            let _ = services::publish(&laser_pub, scan);
        });
        base_io.newest_laser(|s| {
            black_box(s.count);
        });
    });
    let base_state_publish = each(&mut |_| base_io.publish_state(&BaseState::default()));
    let arm_state_publish = each(&mut |_| arm_io.publish_state(&ArmState::default()));
    let state_take_newest = each(&mut |_| {
        permit_alloc(|| {
            base_io.publish_state(&BaseState::default());
            arm_io.publish_state(&ArmState::default());
        });
        black_box(services::take_newest(&base_state_sub));
        black_box(services::take_newest(&arm_state_sub));
    });

    // Whole cycles of both layers with iceoryx2 io on the simulated CAN bus, fake cards on
    // their own endpoints of that bus, commands published by a peer (permitted).
    let mut olmra = Olmra::new(&kb, Pose2::default());
    let mut olara = Olara::new(&kb);
    let mut base_bus = SimCanBus::open(&node, &robot, agent::OLMRA).unwrap();
    let mut arm_bus = SimCanBus::open(&node, &robot, agent::OLARA).unwrap();
    let mut base_card = FakeBaseCard::new(&kb, SimCanBus::open(&node, &robot, 100).unwrap());
    let mut arm_cards = FakeArmCards::new(
        SimCanBus::open(&node, &robot, 101).unwrap(),
        [0.0; ARM_JOINTS],
    );
    let period = olmra.period_ns();
    let mut now = rt_core::cycle::now_ns();
    macro_rules! cycle {
        ($now:expr, $seq:expr) => {{
            let (now, seq): (u64, u64) = ($now, $seq);
            permit_alloc(|| {
                let v = BaseCommand {
                    header: Header::new(agent::PLMRA, seq, now),
                    kind: BaseCmdKind::Velocity.code(),
                    v: 0.1,
                    ..BaseCommand::default()
                };
                let _ = services::publish(&base_cmd_pub, v);
                let qd = ArmCommand {
                    header: Header::new(agent::PLARA, seq, now),
                    kind: ArmCmdKind::Velocity.code(),
                    qd: [0.05; ARM_JOINTS],
                    ..ArmCommand::default()
                };
                let _ = services::publish(&arm_cmd_pub, qd);
            });
            olmra.step(now, &mut base_bus, &mut base_io);
            olara.step(now, &mut arm_bus, &mut arm_io);
            base_card.process(now);
            arm_cards.process(now);
        }};
    }
    for _ in 0..50 {
        seq += 1;
        cycle!(now, seq);
        now += period;
    }
    let published = |b: &SimCanBus,
                     a: &SimCanBus,
                     bc: &SimCanBus,
                     ac: &SimCanBus,
                     bio: &IceoryxBaseIo,
                     aio: &IceoryxArmIo| {
        b.sent()
            + a.sent()
            + bc.sent()
            + ac.sent()
            + bio.link.counts.published
            + aio.link.counts.published
    };
    let before = published(
        &base_bus,
        &arm_bus,
        &base_card.bus,
        &arm_cards.bus,
        &base_io,
        &arm_io,
    );
    let (cycles, ()) = allocations(|| {
        for _ in 0..n {
            seq += 1;
            cycle!(now, seq);
            now += period;
        }
    });
    let cycles_published = published(
        &base_bus,
        &arm_bus,
        &base_card.bus,
        &arm_cards.bus,
        &base_io,
        &arm_io,
    ) - before;
    assert!(
        olmra.state().cmd_right > 0.0,
        "the base drove over iceoryx2: {:?}",
        olmra.state()
    );
    assert_eq!(
        olara.state().mode,
        Mode::Direct.code(),
        "{:?}",
        olara.state()
    );
    IceoryxFindings {
        command_publish,
        base_command_receive,
        arm_command_receive,
        laser_receive,
        base_state_publish,
        arm_state_publish,
        state_take_newest,
        cycles,
        cycles_published,
    }
}

#[test]
fn the_cycles_do_not_allocate() {
    // 1. Both layers in lockstep, memory io and loopback CAN.
    let kb = KnowledgeBase::embedded();
    let scan = wall_scan(&kb, 1.2);
    let mut base = BaseRig::new();
    let mut arm = ArmRig::new();
    base.warm_up();
    arm.warm_up();
    let (v, ()) = allocations(|| base_in_every_mode(&mut base, &scan));
    assert_eq!(v, 0, "OLMRA allocated {v} times in its cycle");
    // 1b. OLMRA as the process runs it: the planner on its own thread (which may allocate;
    //     assert_no_alloc watches this thread only), the cycle exchanging with it.
    let mut threaded = BaseRig::new();
    threaded.warm_up();
    let companion = threaded.olmra.companion().expect("OLMRA has a planner");
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let planner = {
        let stop = std::sync::Arc::clone(&stop);
        std::thread::spawn(move || (companion.run)(&stop))
    };
    let (v, followed) = allocations(|| base_with_planner_thread(&mut threaded, &scan));
    stop.store(true, std::sync::atomic::Ordering::Release);
    eprintln!("{}", planner.join().expect("the planner thread ends"));
    assert_eq!(v, 0, "OLMRA with its planner thread allocated {v} times");
    assert!(
        followed > 100,
        "the cycle followed the planner's plans in {followed} of 400 steps"
    );
    let limits = arm.kb.arm.clone();
    let (v, ()) = allocations(|| arm_in_every_mode(&mut arm, &limits));
    assert_eq!(v, 0, "OLARA allocated {v} times in its cycle");

    // 2. The iceoryx2 io and the simulated CAN bus, steady state. Finding (iceoryx2
    //    0.10.0): receiving never allocates; every loan (so every publish) allocates one
    //    48-byte `Rc` and frees it at send: 2 allocator calls per published sample. A full
    //    cycle allocates exactly that and nothing else.
    let n = 200u32;
    let f = iceoryx_findings(n as usize);
    eprintln!(
        "iceoryx2 0.10 allocator calls in {n} steady-state calls: publish {}, \
         BaseIo::next_command {}, ArmIo::next_command {}, BaseIo::newest_laser {}, \
         BaseIo::publish_state {}, ArmIo::publish_state {}, take_newest {}; \
         {n} cycles of both layers over iceoryx2 + SimCanBus: {} for {} samples published",
        f.command_publish,
        f.base_command_receive,
        f.arm_command_receive,
        f.laser_receive,
        f.base_state_publish,
        f.arm_state_publish,
        f.state_take_newest,
        f.cycles,
        f.cycles_published,
    );
    assert_eq!(
        f.base_command_receive, 0,
        "iceoryx2 receive of a base command allocates"
    );
    assert_eq!(
        f.arm_command_receive, 0,
        "iceoryx2 receive of an arm command allocates"
    );
    assert_eq!(
        f.laser_receive, 0,
        "iceoryx2 receive of a laser scan allocates"
    );
    assert_eq!(f.state_take_newest, 0, "iceoryx2 take_newest allocates");
    // Publishing: at most one allocation and one free per sample (the loan's Rc).
    assert!(f.command_publish <= 2 * n, "publish: {}", f.command_publish);
    assert!(
        f.base_state_publish <= 2 * n,
        "base state publish: {}",
        f.base_state_publish
    );
    assert!(
        f.arm_state_publish <= 2 * n,
        "arm state publish: {}",
        f.arm_state_publish
    );
    assert!(
        u64::from(f.cycles) <= 2 * f.cycles_published,
        "the cycles allocate beyond iceoryx2's loans: {} calls for {} samples",
        f.cycles,
        f.cycles_published
    );

    // 3. Positive control: an allocation inside is seen.
    let (v, b) = allocations(|| black_box(Box::new(black_box(7u64))));
    drop(b);
    assert!(
        v >= 1,
        "assert_no_alloc did not see an allocation (is this a debug build?)"
    );
}
