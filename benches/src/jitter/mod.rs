//! Wake-up latency and compute time of the real operative loops, beside cyclictest.
//!
//! The loops are OLMRA and OLARA from the `operative` crate, each stepped by
//! `rt_core::cycle::spawn_rt` with its iceoryx2 ports ([`IceoryxBaseIo`], [`IceoryxArmIo`])
//! and the simulated CAN bus ([`SimCanBus`]), exactly as the `operative` binary builds them
//! (`operative::run`); the sim plant (`sim_plant::realtime::run`) answers on the same bus
//! from another CPU. Both loops run on one CPU at one SCHED_FIFO priority, as the knowledge
//! base deploys them; OLARA starts half a period out of phase with OLMRA, so that neither
//! loop's compute time shows up as the other's wake-up latency. While they run, this
//! thread sends them work: a base target across the corridor world and arm targets that
//! alternate, so that navigation and the joint profile compute every cycle.

pub mod ablation;
pub mod run;

use harness::lockstep::{arm_target, base_target};
use iceoryx2::node::Node;
use operative::{IceoryxArmIo, IceoryxBaseIo, Olara, Olmra};
use rt_core::can::sim::SimCanBus;
use rt_core::config::KnowledgeBase;
use rt_core::cycle::{CycleBody, GrantSummary, RtSettings, now_ns, spawn_rt};
use rt_core::frames::{
    ARM_JOINTS, ArmCommand, ArmState, BaseCommand, BaseState, Header, agent, status,
};
use rt_core::odometry::Pose2;
use rt_core::services::{
    self, ArmCommandTopic, ArmStateTopic, BaseCommandTopic, BaseStateTopic, Ipc, Pub, Sub,
};
use rt_core::stats::{CycleStats, HistogramSnapshot, LoopStatsSnapshot};
use sim_plant::World;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

/// What the loops are run with.
#[derive(Debug, Clone)]
pub struct LoopParams {
    /// Period of both loops (ns).
    pub period_ns: u64,
    /// SCHED_FIFO priority of both loops.
    pub priority: u8,
    /// SCHED_FIFO priority of OLARA when it differs from `priority`.
    pub arm_priority: Option<u8>,
    /// Send the loops no work (no targets): they only read CAN and publish.
    pub idle: bool,
    /// CPU of both loops.
    pub cpu: Option<usize>,
    /// Measured time (after the warm-up), s.
    pub duration_s: f64,
    /// Time run before the statistics are cleared, s.
    pub warmup_s: f64,
}

/// What one loop measured.
#[derive(Debug)]
pub struct LoopResult {
    /// `olmra` or `olara`.
    pub name: &'static str,
    /// Cycles, overruns, percentiles.
    pub stats: LoopStatsSnapshot,
    /// Wake-up latency (actual wake − deadline), ns.
    pub wakeup: HistogramSnapshot,
    /// Compute time of the cycle body, ns.
    pub compute: HistogramSnapshot,
    /// What the OS granted the loop thread.
    pub grant: Option<GrantSummary>,
}

/// OLMRA with its ports and bus, as `operative::run` steps it; also notes its wake-up
/// time for OLARA's phase.
struct BaseBody {
    olmra: Box<Olmra>,
    bus: SimCanBus,
    io: IceoryxBaseIo,
    last_wake: Arc<AtomicU64>,
    _node: Node<Ipc>,
}

impl CycleBody for BaseBody {
    fn step(&mut self, now_ns: u64) {
        self.last_wake.store(now_ns, Ordering::Relaxed);
        self.olmra.step(now_ns, &mut self.bus, &mut self.io);
    }
}

impl Drop for BaseBody {
    fn drop(&mut self) {
        self.olmra.shutdown(&mut self.bus);
    }
}

/// OLARA with its ports and bus, as `operative::run` steps it.
struct ArmBody {
    olara: Box<Olara>,
    bus: SimCanBus,
    io: IceoryxArmIo,
    _node: Node<Ipc>,
}

impl CycleBody for ArmBody {
    fn step(&mut self, now_ns: u64) {
        self.olara.step(now_ns, &mut self.bus, &mut self.io);
    }
}

impl Drop for ArmBody {
    fn drop(&mut self) {
        self.olara.shutdown(&mut self.bus);
    }
}

/// Sleeps until the next instant that is half a period after `anchor` modulo the period
/// (at least 2 periods from now), so that a loop started then runs out of phase with the
/// loop whose wake-up `anchor` is.
fn wait_for_opposite_phase(anchor: u64, period: u64) {
    let now = now_ns();
    let mut t = anchor + period / 2;
    if t < now + 2 * period {
        t += (now + 2 * period - t).div_ceil(period) * period;
    }
    std::thread::sleep(Duration::from_nanos(t.saturating_sub(now_ns())));
}

/// The two loops and the plant, running.
pub struct Running {
    stop_loops: Arc<AtomicBool>,
    stop_plant: Arc<AtomicBool>,
    base: Option<JoinHandle<Result<rt_core::cycle::RunReport, String>>>,
    arm: Option<JoinHandle<Result<rt_core::cycle::RunReport, String>>>,
    plant: Option<JoinHandle<Result<rt_core::cycle::RunReport, String>>>,
    base_stats: Arc<CycleStats>,
    arm_stats: Arc<CycleStats>,
    kb: KnowledgeBase,
    world: World,
}

/// The knowledge base the bench runs: the embedded one with both loops at the bench's
/// period, priority and CPU, a robot id of its own, and the plant on another CPU.
pub fn bench_kb(p: &LoopParams) -> KnowledgeBase {
    let hz = 1e9 / p.period_ns as f64;
    let mut kb = KnowledgeBase::embedded().with_loop_rates(hz, hz);
    kb.robot_id = format!("bench-jitter-{}", std::process::id());
    for a in [&mut kb.agents.olmra, &mut kb.agents.olara] {
        a.priority = Some(p.priority);
        a.cpu = p.cpu;
    }
    kb.agents.olara.priority = Some(p.arm_priority.unwrap_or(p.priority));
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    let plant_cpu = kb.agents.sim_plant.cpu;
    if cpus > 1 && (plant_cpu == p.cpu || plant_cpu.is_none_or(|c| c >= cpus)) {
        kb.agents.sim_plant.cpu = (0..cpus).find(|&c| Some(c) != p.cpu);
    }
    kb
}

/// Starts the plant, OLMRA, then OLARA half a period later in phase.
pub fn start(p: &LoopParams) -> Result<Running, String> {
    services::quiet_iceoryx2();
    let kb = bench_kb(p);
    let world = World::embedded("corridor_box").ok_or("embedded world corridor_box missing")?;

    let stop_plant = Arc::new(AtomicBool::new(false));
    let plant = {
        let (kb, world, stop) = (kb.clone(), world.clone(), Arc::clone(&stop_plant));
        std::thread::Builder::new()
            .name("plant-runner".into())
            .spawn(move || {
                let cfg = sim_plant::realtime::RunConfig::new(&kb);
                sim_plant::realtime::run(&kb, &world, &cfg, stop).map_err(|e| e.to_string())
            })
            .map_err(|e| e.to_string())?
    };
    // Let the plant open the bus before the loops send on it.
    std::thread::sleep(Duration::from_millis(200));

    let settings = RtSettings {
        priority: Some(p.priority),
        cpu: p.cpu,
        ..RtSettings::new(p.period_ns)
    };
    let stop_loops = Arc::new(AtomicBool::new(false));
    let base_stats = Arc::new(CycleStats::new());
    let arm_stats = Arc::new(CycleStats::new());
    let last_wake = Arc::new(AtomicU64::new(0));

    let base = {
        let (kb, start, last_wake) = (kb.clone(), world.start, Arc::clone(&last_wake));
        spawn_rt(
            "olmra",
            settings.clone(),
            Arc::clone(&base_stats),
            Arc::clone(&stop_loops),
            move || -> Result<BaseBody, String> {
                let node = services::node(&format!("bench-olmra-{}", kb.robot_id))
                    .map_err(|e| e.to_string())?;
                let bus = SimCanBus::open(&node, &kb.robot_id, kb.agents.olmra.id)
                    .map_err(|e| e.to_string())?;
                let io = IceoryxBaseIo::open(&node, &kb.robot_id).map_err(|e| e.to_string())?;
                Ok(BaseBody {
                    olmra: Box::new(Olmra::new(&kb, start)),
                    bus,
                    io,
                    last_wake,
                    _node: node,
                })
            },
        )
        .map_err(|e| e.to_string())?
    };

    let t0 = now_ns();
    while last_wake.load(Ordering::Relaxed) == 0 {
        if base.is_finished() || now_ns() - t0 > 10_000_000_000 {
            let why = match base.join() {
                Ok(Err(e)) => e,
                _ => "OLMRA did not start".into(),
            };
            stop_plant.store(true, Ordering::Release);
            let _ = plant.join();
            return Err(why);
        }
        std::thread::sleep(Duration::from_millis(5));
    }

    let arm = {
        let kb = kb.clone();
        let (last_wake, period) = (Arc::clone(&last_wake), p.period_ns);
        let settings = RtSettings {
            priority: Some(p.arm_priority.unwrap_or(p.priority)),
            ..settings
        };
        spawn_rt(
            "olara",
            settings,
            Arc::clone(&arm_stats),
            Arc::clone(&stop_loops),
            move || -> Result<ArmBody, String> {
                let node = services::node(&format!("bench-olara-{}", kb.robot_id))
                    .map_err(|e| e.to_string())?;
                let bus = SimCanBus::open(&node, &kb.robot_id, kb.agents.olara.id)
                    .map_err(|e| e.to_string())?;
                let io = IceoryxArmIo::open(&node, &kb.robot_id).map_err(|e| e.to_string())?;
                let body = ArmBody {
                    olara: Box::new(Olara::new(&kb)),
                    bus,
                    io,
                    _node: node,
                };
                // `run_cycle` starts right after this returns: its first deadline is one
                // period from then.
                wait_for_opposite_phase(last_wake.load(Ordering::Relaxed), period);
                Ok(body)
            },
        )
        .map_err(|e| e.to_string())?
    };

    Ok(Running {
        stop_loops,
        stop_plant,
        base: Some(base),
        arm: Some(arm),
        plant: Some(plant),
        base_stats,
        arm_stats,
        kb,
        world,
    })
}

/// What the loops did while measured, as their published states tell.
#[derive(Debug, Clone, Copy, Default)]
pub struct Work {
    /// Base states received.
    pub base_states: u64,
    /// Distance the base's odometry moved (m).
    pub base_distance_m: f64,
    /// Base states in mode TARGET (navigating).
    pub base_navigating: u64,
    /// Arm states received.
    pub arm_states: u64,
    /// Arm states in mode TARGET (on a profile).
    pub arm_profiling: u64,
    /// Arm targets reached (the reached flag rising).
    pub arm_reached: u64,
    /// Commands rejected by OLMRA and OLARA (last published counts).
    pub rejected: u64,
    last_base: Option<(f64, f64)>,
    arm_was_reached: bool,
}

impl Work {
    /// Adds another turn's work.
    pub fn add(&mut self, o: &Work) {
        self.base_states += o.base_states;
        self.base_distance_m += o.base_distance_m;
        self.base_navigating += o.base_navigating;
        self.arm_states += o.arm_states;
        self.arm_profiling += o.arm_profiling;
        self.arm_reached += o.arm_reached;
        self.rejected += o.rejected;
    }
}

/// Sends the loops their work: a base target and arm targets; watches their states.
pub struct Commander {
    base: Pub<BaseCommand>,
    arm: Pub<ArmCommand>,
    base_state: Sub<BaseState>,
    arm_state: Sub<ArmState>,
    work: Work,
    rejected: (u64, u64),
    seq: u64,
    arm_targets: [[f64; ARM_JOINTS]; 2],
    base_targets: [Pose2; 2],
    next: usize,
    _node: Node<Ipc>,
}

impl Commander {
    /// Opens the command ports of the bench's robot.
    pub fn open(r: &Running) -> Result<Commander, String> {
        let node = services::node(&format!("bench-commander-{}", r.kb.robot_id))
            .map_err(|e| e.to_string())?;
        let base = services::publisher::<BaseCommandTopic>(&node, &r.kb.robot_id)
            .map_err(|e| e.to_string())?;
        let arm = services::publisher::<ArmCommandTopic>(&node, &r.kb.robot_id)
            .map_err(|e| e.to_string())?;
        let base_state = services::subscriber::<BaseStateTopic>(&node, &r.kb.robot_id)
            .map_err(|e| e.to_string())?;
        let arm_state = services::subscriber::<ArmStateTopic>(&node, &r.kb.robot_id)
            .map_err(|e| e.to_string())?;
        let a = &r.kb.arm;
        let mid: [f64; ARM_JOINTS] = std::array::from_fn(|k| 0.5 * (a.q_min[k] + a.q_max[k]));
        let far: [f64; ARM_JOINTS] = std::array::from_fn(|k| mid[k] + 0.4 * (a.q_max[k] - mid[k]));
        let goal = r.world.target.unwrap_or(Pose2 {
            x: 3.0,
            ..r.world.start
        });
        Ok(Commander {
            base,
            arm,
            base_state,
            arm_state,
            work: Work::default(),
            rejected: (0, 0),
            seq: 0,
            arm_targets: [far, mid],
            base_targets: [goal, r.world.start],
            next: 0,
            _node: node,
        })
    }

    /// Sends the next base target and arm target (they alternate between two each).
    pub fn send_next(&mut self) {
        self.seq += 1;
        let mut b = base_target(self.base_targets[self.next % 2], self.seq);
        b.header = Header::new(agent::HARNESS, self.seq, now_ns());
        let _ = services::publish(&self.base, b);
        let mut a = arm_target(self.arm_targets[self.next % 2], self.seq);
        a.header = Header::new(agent::HARNESS, self.seq, now_ns());
        let _ = services::publish(&self.arm, a);
        self.next += 1;
    }

    /// Reads the states published since the last call (call it often: the queues keep only
    /// a few).
    pub fn observe(&mut self) {
        let w = &mut self.work;
        while let Ok(Some(s)) = self.base_state.receive() {
            let s = s.payload();
            w.base_states += 1;
            if let Some((x, y)) = w.last_base {
                w.base_distance_m += (s.x - x).hypot(s.y - y);
            }
            w.last_base = Some((s.x, s.y));
            w.base_navigating += u64::from(s.mode == rt_core::requests::Mode::Target.code());
            self.rejected.0 = s.rejected;
        }
        while let Ok(Some(s)) = self.arm_state.receive() {
            let s = s.payload();
            w.arm_states += 1;
            w.arm_profiling += u64::from(s.mode == rt_core::requests::Mode::Target.code());
            let reached = s.flags & status::TARGET_REACHED != 0;
            w.arm_reached += u64::from(reached && !w.arm_was_reached);
            w.arm_was_reached = reached;
            self.rejected.1 = s.rejected;
        }
        w.rejected = self.rejected.0 + self.rejected.1;
    }

    /// What the loops did since the last [`reset_work`](Self::reset_work).
    pub fn work(&self) -> Work {
        self.work
    }

    /// Starts counting the work again (the end of the warm-up).
    pub fn reset_work(&mut self) {
        self.observe();
        self.work = Work {
            last_base: self.work.last_base,
            arm_was_reached: self.work.arm_was_reached,
            ..Work::default()
        };
    }

    /// Sends a new arm target only (the base keeps driving to its target).
    pub fn send_arm(&mut self) {
        self.seq += 1;
        self.next += 1;
        let mut a = arm_target(self.arm_targets[self.next % 2], self.seq);
        a.header = Header::new(agent::HARNESS, self.seq, now_ns());
        let _ = services::publish(&self.arm, a);
    }
}

impl Running {
    /// Clears both loops' statistics (the end of the warm-up).
    pub fn reset_stats(&self) {
        self.base_stats.reset();
        self.arm_stats.reset();
    }

    /// Whether a loop thread has ended (an error while building it, or a panic).
    pub fn loop_ended(&self) -> bool {
        self.base.as_ref().is_none_or(JoinHandle::is_finished)
            || self.arm.as_ref().is_none_or(JoinHandle::is_finished)
    }

    /// Stops both loops and returns what they measured (the plant keeps running).
    pub fn stop_loops(&mut self) -> Result<Vec<LoopResult>, String> {
        // Read before the stop, so the cycles of the shutdown are not in the figures.
        let snap = |s: &CycleStats| (s.snapshot(), s.wakeup().snapshot(), s.compute().snapshot());
        let (b, a) = (snap(&self.base_stats), snap(&self.arm_stats));
        self.stop_loops.store(true, Ordering::Release);
        let join = |h: Option<JoinHandle<Result<rt_core::cycle::RunReport, String>>>| match h {
            Some(h) => match h.join() {
                Ok(Ok(r)) => Ok(r.grant),
                Ok(Err(e)) => Err(e),
                Err(_) => Err("loop thread panicked".to_owned()),
            },
            None => Err("loop already stopped".to_owned()),
        };
        let base_grant = join(self.base.take())?;
        let arm_grant = join(self.arm.take())?;
        Ok(vec![
            LoopResult {
                name: "olmra",
                stats: b.0,
                wakeup: b.1,
                compute: b.2,
                grant: base_grant,
            },
            LoopResult {
                name: "olara",
                stats: a.0,
                wakeup: a.1,
                compute: a.2,
                grant: arm_grant,
            },
        ])
    }

    /// Stops the plant.
    pub fn stop_plant(&mut self) {
        self.stop_plant.store(true, Ordering::Release);
        if let Some(h) = self.plant.take() {
            let _ = h.join();
        }
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        self.stop_loops.store(true, Ordering::Release);
        for h in [self.base.take(), self.arm.take()].into_iter().flatten() {
            let _ = h.join();
        }
        self.stop_plant();
    }
}
