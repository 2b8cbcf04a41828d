//! Wake-up latency and compute time of the operative loops as deployed, at work, beside
//! cyclictest.
//!
//! Each turn starts the `robot` launcher binary in its roles, each in its own process as
//! the launcher deploys them: `robot sim-plant run --world corridor_box`, then `robot
//! operative base` and `robot operative arm` (the `operative::run::execute` path with the
//! binary's allocator, its priorities and CPUs from the knowledge base, rate-monotonic by
//! default; `--rate`, `--priority` and `--cpu` when the bench is given them), all on a
//! robot id of the turn's own. While they run, the bench is their requester
//! ([`work::Commander`]): it keeps the base navigating back and forth along the corridor
//! and the arm moving between two joint targets, renewing each running target every 50 ms.
//! Then it stops the loops (SIGTERM) and reads each loop's figures from the `AgentStatus`
//! the loop publishes when it stops (cycles, overruns, over-budget cycles, wake-up and
//! compute percentiles over all its cycles), and the share of its states that did the work.

pub mod ablation;
pub mod proc;
pub mod run;
pub mod work;

use proc::Child;
use rt_core::config::KnowledgeBase;
use rt_core::cycle::now_ns;
use rt_core::frames::AgentStatus;
use std::path::Path;
use std::time::{Duration, Instant};
use work::{Commander, Share, Work};

/// The two operative loops.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layer {
    /// OLMRA, the base.
    Base,
    /// OLARA, the arm.
    Arm,
}

impl Layer {
    /// Both, base first.
    pub const ALL: [Layer; 2] = [Layer::Base, Layer::Arm];

    /// `olmra` or `olara` (the JSON key).
    pub fn name(self) -> &'static str {
        match self {
            Layer::Base => "olmra",
            Layer::Arm => "olara",
        }
    }

    /// `base` or `arm` (the `operative` role).
    pub fn role(self) -> &'static str {
        match self {
            Layer::Base => "base",
            Layer::Arm => "arm",
        }
    }

    /// 0 for the base, 1 for the arm.
    pub fn index(self) -> usize {
        self as usize
    }
}

/// What the loops are run with.
#[derive(Debug, Clone)]
pub struct LoopParams {
    /// Period of both loops (ns), passed as `--rate`.
    pub period_ns: u64,
    /// `--priority` of OLMRA and OLARA when the bench is given one (else the knowledge
    /// base's).
    pub priority: [Option<u8>; 2],
    /// `--cpu` of both loops when the bench is given one (else the knowledge base's).
    pub cpu: Option<usize>,
    /// Give the loops no work (no targets): they only read CAN and publish.
    pub idle: bool,
    /// How long the loops run per turn, s.
    pub duration_s: f64,
}

/// Priority and CPU a loop runs at: the bench's override, else the knowledge base's.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Placement {
    /// SCHED_FIFO priority (`None`: none).
    pub priority: Option<u8>,
    /// CPU (`None`: any).
    pub cpu: Option<usize>,
}

/// Where each loop runs, as the knowledge base deploys it with the bench's overrides.
pub fn placements(kb: &KnowledgeBase, p: &LoopParams) -> [Placement; 2] {
    let agents = [&kb.agents.olmra, &kb.agents.olara];
    std::array::from_fn(|i| Placement {
        priority: p.priority[i].or(agents[i].priority),
        cpu: p.cpu.or(agents[i].cpu),
    })
}

/// What one loop measured in one turn.
#[derive(Debug, Clone)]
pub struct LoopResult {
    /// Which loop.
    pub layer: Layer,
    /// Its last status: the one published when it stopped if `final_status`.
    pub status: AgentStatus,
    /// Whether `status` is the one published at the stop (it covers every cycle); else the
    /// last periodic one (up to a second before the stop).
    pub final_status: bool,
    /// Its working states over the cycles `status` covers.
    pub share: Share,
}

/// What one turn measured; the plant still runs (cyclictest runs beside it).
pub struct Turn {
    /// OLMRA, then OLARA.
    pub loops: Vec<LoopResult>,
    /// What the loops did.
    pub work: Work,
    /// The start lines the loops printed (what each got: rate, priority, CPU, budget).
    pub start_lines: Vec<String>,
    /// The sim plant, still running.
    pub plant: Child,
}

/// How often the bench reads the loops' states (their queues hold 4, at 1 kHz).
const POLL: Duration = Duration::from_millis(2);

/// Polls `cmd` until `done` holds or `timeout` passes; the error says what it waited for.
fn wait_until(
    cmd: &mut Commander,
    timeout: Duration,
    what: &str,
    mut done: impl FnMut(&mut Commander) -> bool,
) -> Result<(), String> {
    let start = Instant::now();
    while !done(cmd) {
        if start.elapsed() > timeout {
            return Err(format!("{what} within {} s", timeout.as_secs()));
        }
        std::thread::sleep(POLL);
        cmd.poll();
    }
    Ok(())
}

/// What a child printed, for an error message.
fn tail(name: &str, out: &proc::Output) -> String {
    let text: Vec<&str> = out.stderr.lines().chain(out.stdout.lines()).collect();
    format!(
        "{name} ({}): {}",
        out.status
            .map_or_else(|| "killed".to_owned(), |s| s.to_string()),
        text[text.len().saturating_sub(6)..].join(" | ")
    )
}

/// Runs one turn on robot `robot` with the launcher `exe`: the plant, then both loops,
/// kept at work for `p.duration_s`, then stopped; `bench_cpu`: where the bench's own thread
/// runs meanwhile (off the loops' CPU).
pub fn run_turn(
    exe: &Path,
    kb: &KnowledgeBase,
    p: &LoopParams,
    robot: &str,
    bench_cpu: Option<usize>,
) -> Result<Turn, String> {
    rt_core::services::quiet_iceoryx2();
    let world = sim_plant::World::embedded("corridor_box").ok_or("no world corridor_box")?;
    let goal = world.target.unwrap_or(rt_core::odometry::Pose2 {
        x: 3.0,
        ..world.start
    });
    let mut cmd = Commander::open(robot, kb, world.start, goal, p.idle)?;
    let args = |a: &[&str]| -> Vec<String> { a.iter().map(|s| (*s).to_owned()).collect() };

    let plant = Child::spawn(
        exe,
        "sim-plant",
        &args(&[
            "sim-plant",
            "run",
            "--world",
            "corridor_box",
            "--robot",
            robot,
        ]),
    )?;
    if let Err(e) = wait_until(&mut cmd, Duration::from_secs(10), "no plant truth", |c| {
        c.plant_up()
    }) {
        plant.terminate();
        return Err(format!(
            "{e}; {}",
            tail("sim-plant", &plant.finish(Duration::from_secs(3)))
        ));
    }

    let rate = format!("{}", 1e9 / p.period_ns as f64);
    let s = world.start;
    let mut loops: Vec<Child> = Vec::new();
    for layer in Layer::ALL {
        let mut a = args(&["operative", layer.role(), "--robot", robot, "--rate", &rate]);
        if let Some(pr) = p.priority[layer.index()] {
            a.extend(["--priority".into(), pr.to_string()]);
        }
        if let Some(c) = p.cpu {
            a.extend(["--cpu".into(), c.to_string()]);
        }
        if layer == Layer::Base {
            a.extend([
                "--initial-pose".into(),
                s.x.to_string(),
                s.y.to_string(),
                s.theta.to_degrees().to_string(),
            ]);
        }
        loops.push(Child::spawn(
            exe,
            &format!("operative {}", layer.role()),
            &a,
        )?);
    }

    // The bench's thread off the loops' CPU while they run (its children are not pinned).
    let pinned = bench_cpu.is_some_and(|c| proc::pin_current_thread(std::iter::once(c)));
    let measured = run_loops(&mut cmd, &mut loops, p);
    let stopped_ns = now_ns();
    for l in &loops {
        l.terminate();
    }
    // Read until both have exited, often: the last status comes right before the exit.
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(5) && loops.iter_mut().any(Child::running) {
        cmd.poll();
        std::thread::sleep(Duration::from_micros(200));
    }
    cmd.poll();
    if pinned {
        proc::pin_current_thread(0..proc::online_cpus());
    }
    let outputs: Vec<(String, proc::Output)> = loops
        .into_iter()
        .map(|c| (c.name.clone(), c.finish(Duration::from_secs(3))))
        .collect();
    if let Err(e) = measured {
        let why: Vec<String> = outputs.iter().map(|(n, o)| tail(n, o)).collect();
        plant.terminate();
        return Err(format!("{e}: {}", why.join("; ")));
    }
    let start_lines = outputs
        .iter()
        .flat_map(|(_, o)| o.stdout.lines())
        .filter(|l| l.starts_with("operative ") && !l.starts_with("operative stopped"))
        .map(str::to_owned)
        .collect();

    let mut results = Vec::new();
    for layer in Layer::ALL {
        let Some(status) = cmd.status(layer).copied() else {
            plant.terminate();
            let (n, o) = &outputs[layer.index()];
            return Err(format!("no status from {}: {}", layer.name(), tail(n, o)));
        };
        results.push(LoopResult {
            layer,
            final_status: status.header.stamp_ns >= stopped_ns,
            share: cmd.share(layer),
            status,
        });
    }
    Ok(Turn {
        loops: results,
        work: cmd.work(),
        start_lines,
        plant,
    })
}

/// Keeps the loops at work for the turn's duration; fails when a process ends early or
/// the loops never hear their cards.
fn run_loops(cmd: &mut Commander, loops: &mut [Child], p: &LoopParams) -> Result<(), String> {
    let end = Instant::now() + Duration::from_secs_f64(p.duration_s);
    wait_until(
        cmd,
        Duration::from_secs(20),
        "the loops did not hear their cards",
        |c| c.loops_ready(),
    )?;
    while Instant::now() < end {
        for l in loops.iter_mut() {
            if !l.running() {
                return Err(format!("{} ended early", l.name));
            }
        }
        cmd.poll();
        std::thread::sleep(POLL);
    }
    Ok(())
}
