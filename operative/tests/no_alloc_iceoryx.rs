//! With the deployed io the RT thread never reaches the system heap: both layers run on
//! iceoryx2 ports and the simulated CAN bus, with fake cards on that bus, through every mode
//! (direct, watchdog, target with obstacles, Ruckig retarget, stop, rejected commands,
//! malformed frames, emergency stop, reset), the whole time in realtime mode, with
//! [`RtAllocator`] as the global allocator. iceoryx2 0.10 allocates one 48-byte `Rc` per
//! loaned sample; the test shows those come from the pool, never from the system heap, and
//! all go back. So do the allocations of the steps in which iceoryx2 connects the ports to
//! their peers (the first step, and the first after a peer joins: about 100 small blocks,
//! some kept until the ports close). A positive control shows a large allocation is seen.
//!
//! The global allocator is [`RtAllocator`] wrapped in a counter that sorts every call of
//! the test thread by where its memory is (pool or not), independently of the allocator's
//! own statistics. Its own binary: a global allocator is once per binary.

mod common;

use common::{FakeArmCards, FakeBaseCard, malformed_frames};
use operative::OperativeLayer as _;
use operative::{IceoryxArmIo, IceoryxBaseIo, Olara, Olmra};
use rt_core::can::CanBus;
use rt_core::can::sim::SimCanBus;
use rt_core::config::KnowledgeBase;
use rt_core::cycle::now_ns;
use rt_core::frames::{ARM_JOINTS, ArmCommand, BaseCommand, Header, LaserScan, agent};
use rt_core::odometry::Pose2;
use rt_core::requests::{ArmCmdKind, BaseCmdKind, Mode};
use rt_core::rt_alloc::{self, RtAllocStats, RtAllocator};
use rt_core::services::{self, ArmCommandTopic, BaseCommandTopic, Ipc, LaserTopic, Pub};
use std::alloc::{GlobalAlloc, Layout};
use std::cell::Cell;
use std::hint::black_box;

/// Calls of one thread into the global allocator.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
struct Calls {
    /// Allocations (and reallocations).
    allocs: u64,
    /// Frees.
    frees: u64,
    /// Of those, the ones whose memory is not in the pool (system heap).
    system: u64,
}

impl Calls {
    fn since(self, earlier: Calls) -> Calls {
        Calls {
            allocs: self.allocs - earlier.allocs,
            frees: self.frees - earlier.frees,
            system: self.system - earlier.system,
        }
    }

    fn add(&mut self, d: Calls) {
        self.allocs += d.allocs;
        self.frees += d.frees;
        self.system += d.system;
    }
}

thread_local! {
    /// This thread's calls (const, no destructor: no allocation, no recursion).
    static CALLS: Cell<Calls> = const {
        Cell::new(Calls {
            allocs: 0,
            frees: 0,
            system: 0,
        })
    };
    /// Largest allocation (or reallocation) asked for by this thread in realtime mode.
    static LARGEST: Cell<usize> = const { Cell::new(0) };
}

fn note_size(size: usize) {
    if rt_alloc::in_realtime() {
        let _ = LARGEST.try_with(|c| c.set(c.get().max(size)));
    }
}

fn calls() -> Calls {
    CALLS.with(Cell::get)
}

fn note(alloc: bool, p: *const u8) {
    let _ = CALLS.try_with(|c| {
        let mut v = c.get();
        if alloc {
            v.allocs += 1;
        } else {
            v.frees += 1;
        }
        if !INNER.owns(p) {
            v.system += 1;
        }
        c.set(v);
    });
}

/// [`RtAllocator`], counting.
struct Counting;

static INNER: RtAllocator = RtAllocator::new();

// SAFETY: every call is forwarded unchanged to `RtAllocator`; the counting only touches a
// const thread-local without destructor (no allocation, no recursion).
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        // SAFETY: our caller's contract is the inner allocator's.
        let p = unsafe { INNER.alloc(l) };
        note(true, p);
        note_size(l.size());
        p
    }

    unsafe fn alloc_zeroed(&self, l: Layout) -> *mut u8 {
        // SAFETY: as above.
        let p = unsafe { INNER.alloc_zeroed(l) };
        note(true, p);
        note_size(l.size());
        p
    }

    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        note(false, p);
        // SAFETY: as above.
        unsafe { INNER.dealloc(p, l) }
    }

    unsafe fn realloc(&self, p: *mut u8, l: Layout, new_size: usize) -> *mut u8 {
        // SAFETY: as above.
        let q = unsafe { INNER.realloc(p, l, new_size) };
        note(true, q);
        note_size(new_size);
        q
    }
}

#[global_allocator]
static A: Counting = Counting;

/// What some `step` calls did to the heap.
#[derive(Debug, Default, Clone, Copy)]
struct Acc {
    cycles: u64,
    samples: u64,
    stats: RtAllocStats,
    calls: Calls,
}

impl Acc {
    fn add(&mut self, samples: u64, d: RtAllocStats, c: Calls) {
        self.cycles += 1;
        self.samples += samples;
        self.calls.add(c);
        let t = &mut self.stats;
        t.pool_allocs += d.pool_allocs;
        t.pool_frees += d.pool_frees;
        t.system_allocs_in_realtime += d.system_allocs_in_realtime;
        t.system_frees_in_realtime += d.system_frees_in_realtime;
        t.pool_exhausted += d.pool_exhausted;
    }

    fn per_cycle(&self, n: u64) -> f64 {
        n as f64 / self.cycles.max(1) as f64
    }
}

/// One layer's steps: the steady state, and the steps where iceoryx2 connects its ports
/// to new peers (the first step, and the first after a peer joined).
#[derive(Debug, Default)]
struct Meter {
    steady: Acc,
    connect: Acc,
    /// The next step connects (set at start and when a peer joins).
    connecting: bool,
}

impl Meter {
    fn new() -> Self {
        Self {
            connecting: true,
            ..Self::default()
        }
    }

    /// Starts measuring one step.
    fn start() -> (RtAllocStats, Calls) {
        (rt_alloc::stats(), calls())
    }

    /// Ends measuring one step that published `samples` samples.
    fn record(&mut self, (s0, c0): (RtAllocStats, Calls), samples: u64) {
        let d = rt_alloc::stats().since(&s0);
        let c = calls().since(c0);
        if std::mem::take(&mut self.connecting) {
            self.connect.add(samples, d, c);
        } else {
            self.steady.add(samples, d, c);
        }
    }

    fn all(&self) -> Acc {
        let mut a = self.steady;
        a.cycles += self.connect.cycles;
        a.samples += self.connect.samples;
        a.calls.add(self.connect.calls);
        let (t, c) = (&mut a.stats, &self.connect.stats);
        t.pool_allocs += c.pool_allocs;
        t.pool_frees += c.pool_frees;
        t.system_allocs_in_realtime += c.system_allocs_in_realtime;
        t.system_frees_in_realtime += c.system_frees_in_realtime;
        t.pool_exhausted += c.pool_exhausted;
        a
    }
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

/// OLMRA on iceoryx2 io and the simulated bus of its own robot id, its fake card on the
/// same bus, and a peer publishing commands and laser scans.
struct IoxBase {
    olmra: Olmra,
    bus: SimCanBus,
    io: IceoryxBaseIo,
    card: FakeBaseCard<SimCanBus>,
    commands: Pub<BaseCommand>,
    laser: Pub<LaserScan>,
    now: u64,
    period: u64,
    seq: u64,
    meter: Meter,
}

impl IoxBase {
    fn new(kb: &KnowledgeBase, node: &iceoryx2::node::Node<Ipc>, robot: &str) -> Self {
        let olmra = Olmra::new(kb, Pose2::default());
        let period = olmra.period_ns();
        Self {
            olmra,
            bus: SimCanBus::open(node, robot, agent::OLMRA).unwrap(),
            io: IceoryxBaseIo::open(node, robot).unwrap(),
            card: FakeBaseCard::new(kb, SimCanBus::open(node, robot, 100).unwrap()),
            commands: services::publisher::<BaseCommandTopic>(node, robot).unwrap(),
            laser: services::publisher::<LaserTopic>(node, robot).unwrap(),
            now: now_ns(),
            period,
            seq: 0,
            meter: Meter::new(),
        }
    }

    fn step(&mut self) {
        let n0 = self.bus.sent() + self.io.link.counts.published;
        let m = Meter::start();
        self.olmra.step(self.now, &mut self.bus, &mut self.io);
        let n = self.bus.sent() + self.io.link.counts.published - n0;
        self.meter.record(m, n);
        self.card.process(self.now);
        self.now += self.period;
    }

    fn steps(&mut self, n: usize) {
        for _ in 0..n {
            self.step();
        }
    }

    fn command(&mut self, kind: u32) -> BaseCommand {
        self.seq += 1;
        BaseCommand {
            header: Header::new(agent::PLMRA, self.seq, self.now),
            kind,
            ..BaseCommand::default()
        }
    }

    fn velocity(&mut self, v: f64, omega: f64) -> BaseCommand {
        BaseCommand {
            v,
            omega,
            ..self.command(BaseCmdKind::Velocity.code())
        }
    }

    fn send(&self, cmd: BaseCommand) {
        services::publish(&self.commands, cmd).unwrap();
    }
}

/// OLARA on iceoryx2 io and the simulated bus of its own robot id, its fake cards on the
/// same bus, and a peer publishing commands.
struct IoxArm {
    olara: Olara,
    bus: SimCanBus,
    io: IceoryxArmIo,
    cards: FakeArmCards<SimCanBus>,
    commands: Pub<ArmCommand>,
    now: u64,
    period: u64,
    seq: u64,
    meter: Meter,
}

impl IoxArm {
    fn new(kb: &KnowledgeBase, node: &iceoryx2::node::Node<Ipc>, robot: &str) -> Self {
        let olara = Olara::new(kb);
        let period = olara.period_ns();
        Self {
            olara,
            bus: SimCanBus::open(node, robot, agent::OLARA).unwrap(),
            io: IceoryxArmIo::open(node, robot).unwrap(),
            cards: FakeArmCards::new(
                SimCanBus::open(node, robot, 101).unwrap(),
                [0.0; ARM_JOINTS],
            ),
            commands: services::publisher::<ArmCommandTopic>(node, robot).unwrap(),
            now: now_ns(),
            period,
            seq: 0,
            meter: Meter::new(),
        }
    }

    fn step(&mut self) {
        let n0 = self.bus.sent() + self.io.link.counts.published;
        let m = Meter::start();
        self.olara.step(self.now, &mut self.bus, &mut self.io);
        let n = self.bus.sent() + self.io.link.counts.published - n0;
        self.meter.record(m, n);
        self.cards.process(self.now);
        self.now += self.period;
    }

    fn steps(&mut self, n: usize) {
        for _ in 0..n {
            self.step();
        }
    }

    fn command(&mut self, kind: u32) -> ArmCommand {
        self.seq += 1;
        ArmCommand {
            header: Header::new(agent::PLARA, self.seq, self.now),
            kind,
            ..ArmCommand::default()
        }
    }

    fn velocity(&mut self, qd: [f64; ARM_JOINTS]) -> ArmCommand {
        ArmCommand {
            qd,
            ..self.command(ArmCmdKind::Velocity.code())
        }
    }

    fn target(&mut self, q: [f64; ARM_JOINTS], v_max: [f64; ARM_JOINTS]) -> ArmCommand {
        ArmCommand {
            q,
            v_max,
            ..self.command(ArmCmdKind::Target.code())
        }
    }

    fn send(&self, cmd: ArmCommand) {
        services::publish(&self.commands, cmd).unwrap();
    }
}

fn base_in_every_mode(rig: &mut IoxBase, scan: &LaserScan) {
    // Direct mode, with the watchdog firing at the end.
    for _ in 0..200 {
        let c = rig.velocity(0.3, 0.2);
        rig.send(c);
        rig.step();
    }
    assert!(rig.olmra.state().cmd_right > 0.0, "{:?}", rig.olmra.state());
    rig.steps(60);
    // Target mode with obstacles: a box on the laser, echoes on the sonar belt.
    rig.card.sonar[7] = 0.6;
    rig.card.sonar[8] = 0.7;
    rig.card.sonar[15] = 1.5;
    let mut t = rig.command(BaseCmdKind::Target.code());
    t.target = [2.0, 1.0, 0.3];
    rig.send(t);
    for i in 0..300 {
        let mut s = *scan;
        s.header.stamp_ns = rig.now;
        services::publish(&rig.laser, s).unwrap();
        if i % 10 == 9 {
            // Renew the lease, as a live requester does every 50 ms.
            let header = rig.command(BaseCmdKind::Target.code()).header;
            rig.send(BaseCommand { header, ..t });
        }
        rig.step();
    }
    assert_eq!(rig.olmra.state().mode, Mode::Target.code());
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
    assert_eq!(rig.olmra.state().mode, Mode::Estop.code());
    let c = rig.command(BaseCmdKind::Reset.code());
    rig.send(c);
    rig.steps(20);
    assert_eq!(rig.olmra.state().mode, Mode::Stopped.code());
}

fn arm_in_every_mode(rig: &mut IoxArm, kb: &KnowledgeBase) {
    let l = &kb.arm;
    for _ in 0..300 {
        let mut qd = [0.0; ARM_JOINTS];
        qd[0] = l.v_max[0];
        qd[2] = -0.2;
        let c = rig.velocity(qd);
        rig.send(c);
        rig.step();
    }
    assert_eq!(
        rig.olara.state().mode,
        Mode::Direct.code(),
        "{:?}",
        rig.olara.state()
    );
    rig.steps(120); // watchdog
    let c = rig.target(
        [0.4, 0.3, 1.0, -0.3, 0.2, 0.8],
        [0.0, 0.3, 0.0, 0.0, 0.0, 0.0],
    );
    rig.send(c);
    renewing(rig, c, 300);
    assert_eq!(rig.olara.state().mode, Mode::Target.code());
    // Retarget mid-motion (a new Ruckig plan inside the cycle).
    let c = rig.target(l.q_min, [0.0; ARM_JOINTS]);
    rig.send(c);
    renewing(rig, c, 300);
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
    assert_eq!(rig.olara.state().mode, Mode::Estop.code());
    let c = rig.command(ArmCmdKind::Reset.code());
    rig.send(c);
    rig.steps(20);
    assert_eq!(rig.olara.state().mode, Mode::Stopped.code());
}

/// Runs `n` cycles renewing the target's lease every 25 cycles (50 ms), as PLARA does.
fn renewing(rig: &mut IoxArm, target: ArmCommand, n: usize) {
    for i in 0..n {
        if i % 25 == 24 {
            let header = rig.command(ArmCmdKind::Target.code()).header;
            rig.send(ArmCommand { header, ..target });
        }
        rig.step();
    }
}

fn report(name: &str, m: &Meter) {
    let line = |what: &str, a: &Acc| {
        eprintln!(
            "{name} {what}: {} cycles, {:.2} samples published per cycle; per cycle {:.2} pool \
             allocs, {:.2} pool frees, {:.2} allocator calls, {:.3} to the system heap",
            a.cycles,
            a.per_cycle(a.samples),
            a.per_cycle(a.stats.pool_allocs),
            a.per_cycle(a.stats.pool_frees),
            a.per_cycle(a.calls.allocs + a.calls.frees),
            a.per_cycle(a.calls.system),
        )
    };
    line("steady state", &m.steady);
    line("connecting steps", &m.connect);
}

/// Runs `f` in realtime mode; what it did on this thread's heap.
fn realtime<T>(f: impl FnOnce() -> T) -> (RtAllocStats, Calls, T) {
    let (s0, c0) = Meter::start();
    let rt = rt_alloc::enter_realtime();
    assert!(rt.slot().is_some(), "no sub-pool for the test thread");
    let out = f();
    drop(rt);
    (rt_alloc::stats().since(&s0), calls().since(c0), out)
}

#[test]
fn the_rt_thread_never_reaches_the_system_heap_with_iceoryx2_io() {
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    let kb = KnowledgeBase::embedded();
    let scan = wall_scan(&kb, 1.2);
    let pid = std::process::id();
    let (base_robot, arm_robot) = (format!("rtalloc{pid}b"), format!("rtalloc{pid}a"));
    let start = rt_alloc::stats();

    // 0. Entering and asking about realtime mode does not allocate (nor recurse).
    let c0 = calls();
    let probe = rt_alloc::enter_realtime();
    assert!(rt_alloc::in_realtime() && probe.slot().is_some());
    drop(probe);
    assert!(!rt_alloc::in_realtime());
    assert_eq!(calls(), c0, "enter/leave realtime called the allocator");

    let node = services::node(&format!("rtalloc-{pid}")).expect("iceoryx2 node");
    // Each layer on its own robot id, so neither bus fills up while the other layer runs.
    let mut base = IoxBase::new(&kb, &node, &base_robot);
    let mut arm = IoxArm::new(&kb, &node, &arm_robot);

    // 1. As `run_cycle` does: realtime mode right after the set-up, no warm-up before it.
    let (w1, c1, ()) = realtime(|| base_in_every_mode(&mut base, &scan));

    // 2. A peer joins while the base runs (a sniffer on its bus and state, as the sim
    //    plant or the gateway starting late): opened outside realtime mode, the layer
    //    connects to it in its next step. Then the arm, through every mode.
    let sniffer_node = services::node(&format!("rtalloc-sniffer-{pid}")).unwrap();
    let can_sniffer =
        services::subscriber::<rt_core::services::SimCanTopic>(&sniffer_node, &base_robot).unwrap();
    let state_sniffer =
        services::subscriber::<rt_core::services::BaseStateTopic>(&sniffer_node, &base_robot)
            .unwrap();
    base.meter.connecting = true;
    let (w2, c2, ()) = realtime(|| {
        for _ in 0..100 {
            let c = base.velocity(0.2, 0.0);
            base.send(c);
            base.step();
            while let Ok(Some(f)) = can_sniffer.receive() {
                black_box(f.payload().header.seq);
            }
            black_box(services::take_newest(&state_sniffer));
        }
        assert_eq!(base.olmra.state().mode, Mode::Direct.code());
        arm_in_every_mode(&mut arm, &kb);
        base.olmra.shutdown(&mut base.bus);
        arm.olara.shutdown(&mut arm.bus);
    });

    let largest = LARGEST.with(Cell::get);
    // 3. Positive control: a large allocation inside realtime mode is seen.
    let (control, control_calls, ()) = realtime(|| {
        let v: Vec<u8> = black_box(Vec::with_capacity(10_000));
        drop(black_box(v));
    });

    report("OLMRA step", &base.meter);
    report("OLARA step", &arm.meter);
    eprintln!(
        "realtime windows (layers, fake cards, peer publishes): {w1:?} {c1:?}, then {w2:?} \
         {c2:?}; publish errors: base {}, arm {}",
        base.io.link.counts.errors, arm.io.link.counts.errors
    );
    let (base_errors, arm_errors) = (base.io.link.counts.errors, arm.io.link.counts.errors);
    let (base_meter, arm_meter) = (
        std::mem::take(&mut base.meter),
        std::mem::take(&mut arm.meter),
    );
    drop((base, arm, can_sniffer, state_sniffer, sniffer_node, node));
    let end = rt_alloc::stats().since(&start);
    eprintln!(
        "largest allocation in realtime mode before the control: {largest} B; \
         after closing every port: {end:?}"
    );

    assert_eq!(
        control.system_allocs_in_realtime, 1,
        "a 10 kB allocation in realtime mode was not counted: {control:?}"
    );
    assert_eq!(control.system_frees_in_realtime, 1, "{control:?}");
    assert_eq!(control_calls.system, 2, "{control_calls:?}");

    for w in [w1, w2] {
        assert_eq!(w.system_allocs_in_realtime, 0, "{w:?}");
        assert_eq!(w.system_frees_in_realtime, 0, "{w:?}");
        assert_eq!(w.pool_exhausted, 0, "{w:?}");
    }
    assert_eq!((c1.system, c2.system), (0, 0), "{c1:?} {c2:?}");
    assert!(largest <= rt_alloc::MAX_SIZE, "{largest}");
    for (name, m) in [("OLMRA", &base_meter), ("OLARA", &arm_meter)] {
        let all = m.all();
        assert_eq!(
            all.calls.system, 0,
            "{name} reached the system heap: {:?}",
            all.calls
        );
        assert!(
            all.stats.pool_allocs > 0,
            "{name}: the pool served nothing: {all:?}"
        );
        // Steady state: only iceoryx2's loans allocate, one block per published sample,
        // freed at send.
        let s = &m.steady;
        assert_eq!(s.stats.pool_allocs, s.samples, "{name}: {s:?}");
        assert_eq!(s.stats.pool_frees, s.stats.pool_allocs, "{name}: {s:?}");
        assert_eq!(s.calls.allocs, s.stats.pool_allocs, "{name}: {s:?}");
    }
    // The connecting steps: the first of each layer, and the base's after the join.
    assert_eq!(
        (base_meter.connect.cycles, arm_meter.connect.cycles),
        (2, 1)
    );
    // Every pool block went back (the connection state when the ports closed).
    assert_eq!(end.pool_in_use(), 0, "pool blocks not returned: {end:?}");
    assert_eq!((base_errors, arm_errors), (0, 0));
}
