//! The `jitter` bench from end to end: options, the optional load, the turns (the
//! deployed processes at work, then cyclictest with the same period, priority and CPU),
//! the tables, the targets and `jitter.json` (`jitter-load.json` under `--load`).
//!
//! A loop whose states did the work in less than [`MIN_WORKING_SHARE`] of its measured
//! cycles is not reported: its row says REFUSED, its JSON figures are null, and the bench
//! exits with [`EXIT_REFUSED`].

use super::work::{Share, Work};
use super::{Layer, LoopParams, LoopResult, Placement, placements, proc, run_turn};
use crate::args::BenchArgs;
use crate::cyclictest::{self, Cyclictest, CyclictestError, Params};
use crate::load::Load;
use crate::plot::{self, Panel, Series};
use crate::report::{self, Table, Us, percentiles_json, ratio, ratio_value};
use rt_core::config::KnowledgeBase;
use rt_core::requests::Detail;
use rt_core::stats::{AtomicHistogram, HistogramSnapshot, Percentiles};
use serde_json::{Map, Value, json};

const USAGE: &str = "\
jitter: wake-up latency and compute time of OLMRA and OLARA as deployed, at work, beside cyclictest
  cargo build --release -p robot   # the launcher the bench starts (once, and after changes)
  cargo bench -p benches --bench jitter -- [--quick] [--period-us 1000] [--duration 60]
      [--slices 6] [--priority P] [--base-priority P] [--arm-priority P] [--cpu N]
      [--load] [--no-cyclictest] [--idle] [--robot-bin PATH] [--ablation]
  each turn starts `robot sim-plant run --world corridor_box`, `robot operative base` and
  `robot operative arm` (own processes, a robot id of their own, --rate from --period-us),
  keeps the base navigating and the arm on profiles (targets renewed every 50 ms, the next
  given when one is reached), stops the loops and reads their AgentStatus; then cyclictest
  runs as long at the same period, priority (the higher loop's) and CPU
  priorities and CPUs: the knowledge base's (rate-monotonic) unless --priority (both),
  --base-priority, --arm-priority or --cpu (both) are given
  --idle: give the loops no targets (OS latency only; the work share is not checked)
  --ablation: instead of the loops, an empty loop with one realtime setting added at a time
      (plain, timer slack, FIFO, pinning, mlockall, DMA latency), each for --duration s,
      then cyclictest: what cyclictest does that a plain clock_nanosleep loop does not";

/// A loop is reported only if at least this share of its measured cycles did the work.
pub const MIN_WORKING_SHARE: f64 = 0.9;

/// Exit code when a loop was not reported (its work share too low).
pub const EXIT_REFUSED: i32 = 3;

/// Targets of the issue, on the ratio ours / cyclictest.
const TARGET_P99: f64 = 1.1;
const TARGET_MAX: f64 = 1.5;
/// Targets of the issue on OLMRA's compute time (ns).
const TARGET_BASE_COMPUTE_P99_NS: u64 = 100_000;
const TARGET_BASE_COMPUTE_MAX_NS: u64 = 250_000;

/// Runs the bench; returns the exit code.
pub fn main(args: &BenchArgs) -> i32 {
    if args.flag("--help") {
        println!("{USAGE}");
        return 0;
    }
    let quick = args.quick();
    let period_us: u64 = args.value_or("--period-us", 1000);
    let duration_s: u64 = args.value_or("--duration", if quick { 10 } else { 60 });
    let both: Option<u8> = args.value("--priority");
    let p = LoopParams {
        period_ns: period_us.max(1) * 1000,
        priority: [
            args.value("--base-priority").or(both),
            args.value("--arm-priority").or(both),
        ],
        cpu: args.value("--cpu"),
        idle: args.flag("--idle"),
        duration_s: duration_s as f64,
    };
    let kb = KnowledgeBase::embedded();
    let placed = placements(&kb, &p);
    // cyclictest runs as the higher of the two loops, on OLARA's CPU.
    let ct_priority = placed.iter().filter_map(|x| x.priority).max().unwrap_or(80);
    let ct_cpu = placed[Layer::Arm.index()].cpu;
    let under_load = args.flag("--load");
    let bench = if under_load { "jitter-load" } else { "jitter" };
    let before = report::warn_disturbances();
    if args.flag("--ablation") {
        let duration_s: u64 = args.value_or("--duration", if quick { 5 } else { 20 });
        return ablation_main(period_us, ct_priority, ct_cpu, duration_s, under_load);
    }
    let exe = match proc::robot_binary(args.text("--robot-bin")) {
        Ok(e) => e,
        Err(e) => {
            eprintln!("jitter: {e}");
            return 1;
        }
    };

    let load = if under_load {
        match Load::start() {
            Ok(l) => {
                println!("load: {}", l.describe());
                Some(l)
            }
            Err(e) => {
                eprintln!("cannot start the load: {e}");
                return 1;
            }
        }
    } else {
        None
    };

    let slices: u64 = args
        .value_or("--slices", if quick { 2 } else { 6 })
        .clamp(1, duration_s.max(1));
    let slice_s = duration_s.div_ceil(slices);
    let cpus = proc::online_cpus();
    let loop_cpus: Vec<usize> = placed.iter().filter_map(|x| x.cpu).collect();
    let plant_cpu = kb.agents.sim_plant.cpu;
    let bench_cpu = plant_cpu
        .filter(|c| !loop_cpus.contains(c) && *c < cpus)
        .or_else(|| (0..cpus).find(|c| !loop_cpus.contains(c)));
    println!(
        "{bench}: OLMRA {} and OLARA {} at {period_us} µs, each in its own process ({}{}), \
         sim plant FIFO {} on CPU {}, the bench on CPU {}; {} s in {slices} turn(s) of \
         {slice_s} s, each followed by cyclictest{}",
        placement_text(&placed[0]),
        placement_text(&placed[1]),
        exe.display(),
        proc::age(&exe)
            .map(|a| format!(", built {} min ago", a.as_secs() / 60))
            .unwrap_or_default(),
        kb.agents.sim_plant.priority.unwrap_or(0),
        cpu_text(plant_cpu),
        cpu_text(bench_cpu),
        slices * slice_s,
        if p.idle { "; loops idle (--idle)" } else { "" }
    );
    let throttling = rt_throttling();
    if let Some(t) = &throttling {
        println!("{t}");
    }
    let slice = LoopParams {
        duration_s: slice_s as f64,
        ..p.clone()
    };
    let params = Params {
        priority: ct_priority,
        period_us,
        duration_s: slice_s,
        cpu: ct_cpu,
        histogram_us: (20 * period_us).max(20_000),
    };
    let mut ct: Result<CtAcc, CyclictestError> = if args.flag("--no-cyclictest") {
        Err(CyclictestError::Failed("skipped (--no-cyclictest)".into()))
    } else if !cyclictest::available() {
        Err(CyclictestError::Missing)
    } else {
        println!(
            "cyclictest {} after each turn (the sim plant still running beside it)",
            cyclictest::args(&params).join(" ")
        );
        Ok(CtAcc::default())
    };
    let mut acc: Vec<Acc> = Layer::ALL.iter().map(|&l| Acc::new(l)).collect();
    let mut work = Work::default();
    for turn in 1..=slices {
        let robot = format!("bj{}t{turn}", std::process::id());
        let t = match run_turn(&exe, &kb, &slice, &robot, bench_cpu) {
            Ok(t) => t,
            Err(e) => {
                eprintln!("turn {turn}: the loops failed: {e}");
                return 1;
            }
        };
        if turn == 1 {
            for l in &t.start_lines {
                println!("  {l}");
            }
        }
        work.add(&t.work);
        for (a, r) in acc.iter_mut().zip(&t.loops) {
            a.add(r);
        }
        let mut line = format!("  turn {turn}/{slices}:");
        for r in &t.loops {
            let s = &r.status;
            line.push_str(&format!(
                " {} {} cycles, {} overruns, wake-up p99/max {}/{} µs, compute p99/max {}/{} µs, \
                 working {:.1} %{};",
                r.layer.name().to_uppercase(),
                s.cycles,
                s.overruns,
                Us(s.wakeup_ns[2]),
                Us(s.wakeup_ns[4]),
                Us(s.compute_ns[1]),
                Us(s.compute_ns[2]),
                100.0 * r.share.ratio(),
                if r.final_status {
                    ""
                } else {
                    " (no final status)"
                }
            ));
        }
        if let Ok(sum) = &mut ct {
            match sum.run(&params) {
                Ok(c) => {
                    let w = c.hist.percentiles();
                    line.push_str(&format!(
                        " cyclictest wake-up p99/max {}/{} µs",
                        Us(w.p99),
                        Us(w.max)
                    ));
                }
                Err(e) => ct = Err(e),
            }
        }
        println!("{line}");
        let plant = t.plant;
        plant.terminate();
        let _ = plant.finish(std::time::Duration::from_secs(3));
    }
    drop(load);
    println!(
        "work done while measured: OLMRA navigating in {} of {} states read, drove {:.2} m, \
         {} targets given, {} reached, {} failed; OLARA on a profile in {} of {} states, {} \
         targets given, {} reached, {} failed; {} commands rejected (last reasons: OLMRA {}, \
         OLARA {})",
        work.base_navigating,
        work.base_states,
        work.base_distance_m,
        work.base_targets,
        work.base_reached,
        work.base_failed,
        work.arm_profiling,
        work.arm_states,
        work.arm_targets,
        work.arm_reached,
        work.arm_failed,
        work.rejected,
        detail_name(work.last_rejection[0]),
        detail_name(work.last_rejection[1])
    );
    let ct = ct.and_then(|c| {
        if c.turns == 0 {
            Err(CyclictestError::Failed("no turn ran".into()))
        } else {
            Ok(c)
        }
    });
    if let Err(e) = &ct {
        eprintln!("no cyclictest figures: {e}");
    }
    let ct = ct.ok();
    let reports: Vec<Reported<'_>> = acc
        .iter()
        .map(|a| Reported {
            acc: a,
            refusal: a.refusal(p.idle),
        })
        .collect();
    print_tables(&reports, ct.as_ref(), p.period_ns);
    for r in &reports {
        if let Some(why) = &r.refusal {
            println!("{}: REFUSED: {why}", r.acc.layer.name().to_uppercase());
        }
    }
    // Under --load the load average is ours: only what was there before counts.
    let disturbed = if under_load {
        before
    } else {
        report::disturbances_since(before)
    };
    let mut json = to_json(
        bench,
        &reports,
        ct.as_ref(),
        &p,
        &placed,
        under_load,
        period_us,
    );
    json["disturbances"] = json!(disturbed);
    json["turns"] = json!(slices);
    json["duration_s"] = json!(slices * slice_s);
    json["robot_binary"] = json!(exe.display().to_string());
    json["rt_throttling"] = json!(throttling);
    json["last_rejection"] = json!({
        "olmra": detail_name(work.last_rejection[0]),
        "olara": detail_name(work.last_rejection[1]),
    });
    json["work"] = json!({
        "base_states": work.base_states,
        "base_navigating_states": work.base_navigating,
        "base_distance_m": work.base_distance_m,
        "base_targets_given": work.base_targets,
        "base_targets_reached": work.base_reached,
        "base_targets_failed": work.base_failed,
        "arm_states": work.arm_states,
        "arm_profiling_states": work.arm_profiling,
        "arm_targets_given": work.arm_targets,
        "arm_targets_reached": work.arm_reached,
        "arm_targets_failed": work.arm_failed,
        "commands_rejected": work.rejected,
    });
    match report::write_json(bench, &json) {
        Ok(path) => println!("\nJSON: {}", path.display()),
        Err(e) => eprintln!("cannot write {bench}.json: {e}"),
    }
    if reports.iter().any(|r| r.refusal.is_some()) {
        EXIT_REFUSED
    } else {
        0
    }
}

/// The name of a `Detail` code (`-` for none).
fn detail_name(code: u32) -> String {
    Detail::try_from(code).map_or_else(|e| e.to_string(), |d| d.name().to_owned())
}

/// The kernel's cap on SCHED_FIFO time per CPU (`sched_rt_runtime_us` of
/// `sched_rt_period_us`), when it has one: a FIFO loop that never sleeps is stopped for
/// the rest of each period, and so is every other FIFO thread of its CPU.
fn rt_throttling() -> Option<String> {
    let read = |f: &str| -> Option<i64> {
        std::fs::read_to_string(format!("/proc/sys/kernel/{f}"))
            .ok()?
            .trim()
            .parse()
            .ok()
    };
    let (runtime, period) = (read("sched_rt_runtime_us")?, read("sched_rt_period_us")?);
    (runtime >= 0 && runtime < period).then(|| {
        format!(
            "RT throttling on: SCHED_FIFO threads get at most {runtime} µs of every {period} µs \
             per CPU (sched_rt_runtime_us)"
        )
    })
}

fn placement_text(p: &Placement) -> String {
    match p.priority {
        Some(pr) => format!("FIFO {pr} on CPU {}", cpu_text(p.cpu)),
        None => format!("(no FIFO) on CPU {}", cpu_text(p.cpu)),
    }
}

/// cyclictest over the turns: each turn's percentiles (combined as ours are, see [`Acc`]),
/// and all its samples merged.
#[derive(Default)]
struct CtAcc {
    turns: u64,
    worst: Percentiles,
    merged: AtomicHistogram,
    late: u64,
    min_ns: u64,
    max_ns: u64,
    avg_sum_ns: u64,
    overflows: u64,
    command: String,
}

impl CtAcc {
    /// Runs one turn of cyclictest; returns what it measured.
    fn run(&mut self, params: &Params) -> Result<Cyclictest, CyclictestError> {
        let hist = AtomicHistogram::new();
        let c = cyclictest::run_into(params, &hist)?;
        let w = c.hist.percentiles();
        self.worst = if self.turns == 0 {
            w
        } else {
            combine(&self.worst, &w)
        };
        merge_into(&self.merged, &c.hist);
        let period_ns = params.period_us * 1000;
        self.late += c
            .hist
            .buckets()
            .filter(|b| b.low_ns >= period_ns)
            .map(|b| b.count)
            .sum::<u64>();
        self.min_ns = if self.turns == 0 {
            c.min_ns
        } else {
            self.min_ns.min(c.min_ns)
        };
        self.max_ns = self.max_ns.max(c.max_ns);
        self.avg_sum_ns += c.avg_ns;
        self.overflows += c.overflows;
        self.command.clone_from(&c.command);
        self.turns += 1;
        Ok(c)
    }

    fn samples(&self) -> u64 {
        self.merged.len()
    }
}

/// Several turns' percentiles as one: the lowest minimum, the highest of every other
/// percentile (the worst turn's; exact for the maximum, an upper bound for the rest).
fn combine(a: &Percentiles, b: &Percentiles) -> Percentiles {
    Percentiles {
        min: a.min.min(b.min),
        p50: a.p50.max(b.p50),
        p99: a.p99.max(b.p99),
        p999: a.p999.max(b.p999),
        max: a.max.max(b.max),
    }
}

/// The figures of one loop over all turns, from the status each turn ended with.
struct Acc {
    layer: Layer,
    turns: u64,
    final_statuses: u64,
    cycles: u64,
    overruns: u64,
    over_budget: u64,
    budget_ns: u64,
    priority: u32,
    realtime: bool,
    wakeup: Percentiles,
    compute: Percentiles,
    share: Share,
}

impl Acc {
    fn new(layer: Layer) -> Self {
        Self {
            layer,
            turns: 0,
            final_statuses: 0,
            cycles: 0,
            overruns: 0,
            over_budget: 0,
            budget_ns: 0,
            priority: 0,
            realtime: true,
            wakeup: Percentiles::default(),
            compute: Percentiles::default(),
            share: Share::default(),
        }
    }

    fn add(&mut self, r: &LoopResult) {
        let s = &r.status;
        let w = Percentiles {
            min: s.wakeup_ns[0],
            p50: s.wakeup_ns[1],
            p99: s.wakeup_ns[2],
            p999: s.wakeup_ns[3],
            max: s.wakeup_ns[4],
        };
        // The status gives compute p50, p99 and max only.
        let c = Percentiles {
            min: 0,
            p50: s.compute_ns[0],
            p99: s.compute_ns[1],
            p999: s.compute_ns[1],
            max: s.compute_ns[2],
        };
        if self.turns == 0 {
            (self.wakeup, self.compute) = (w, c);
        } else {
            self.wakeup = combine(&self.wakeup, &w);
            self.compute = combine(&self.compute, &c);
        }
        self.turns += 1;
        self.final_statuses += u64::from(r.final_status);
        self.cycles += s.cycles;
        self.overruns += s.overruns;
        self.over_budget += s.over_budget;
        self.budget_ns = s.budget_ns;
        self.priority = s.priority;
        self.realtime &= s.realtime != 0;
        self.share.add(&r.share);
    }

    /// Why the loop's figures are not reported, if they are not.
    fn refusal(&self, idle: bool) -> Option<String> {
        let what = match self.layer {
            Layer::Base => "navigating (mode TARGET, target not reached, cards up)",
            Layer::Arm => "on a profile (mode TARGET, target not reached, q_cmd moving, cards up)",
        };
        if idle {
            return None;
        }
        if self.share.sampled == 0 {
            return Some("no state read: the work it did is unknown".into());
        }
        let share = self.share.ratio();
        (share < MIN_WORKING_SHARE).then(|| {
            format!(
                "{what} in {:.1} % of its states read ({} of {}), below {:.0} %",
                100.0 * share,
                self.share.working,
                self.share.sampled,
                100.0 * MIN_WORKING_SHARE
            )
        })
    }
}

/// A loop's figures and, when they are not reported, why.
struct Reported<'a> {
    acc: &'a Acc,
    refusal: Option<String>,
}

/// Adds a snapshot's values to `acc`: each bucket's count at the bucket's middle (the same
/// bucket), the minimum and maximum at their exact values.
fn merge_into(acc: &AtomicHistogram, s: &HistogramSnapshot) {
    let (mut min_done, mut max_done) = (false, false);
    for b in s.buckets() {
        let mut n = b.count;
        if !min_done && (b.low_ns..=b.high_ns).contains(&s.min()) {
            acc.record(s.min());
            n -= 1;
            min_done = true;
        }
        if n > 0 && !max_done && (b.low_ns..=b.high_ns).contains(&s.max()) {
            acc.record(s.max());
            n -= 1;
            max_done = true;
        }
        for _ in 0..n {
            acc.record(b.value_ns());
        }
    }
}

fn cpu_text(cpu: Option<usize>) -> String {
    cpu.map_or_else(|| "any".to_owned(), |c| c.to_string())
}

fn verdict(ok: bool) -> &'static str {
    if ok { "met" } else { "MISSED" }
}

/// `met`, or `MISSED by …` when `value` is above `limit` (ns).
fn verdict_at_most(value: u64, limit: u64) -> String {
    if value <= limit {
        "met".into()
    } else {
        format!(
            "MISSED by {} µs ({:.2}× the target)",
            Us(value - limit),
            value as f64 / limit as f64
        )
    }
}

fn print_tables(reports: &[Reported<'_>], ct: Option<&CtAcc>, period_ns: u64) {
    let mut t = Table::new(&[
        "loop",
        "FIFO",
        "cycles",
        "working",
        "overruns",
        "over budget",
        "wake-up min µs",
        "p50",
        "p99",
        "p99.9",
        "max",
        "compute p50 µs",
        "p99",
        "max",
    ]);
    for r in reports {
        let a = r.acc;
        let mut row = vec![
            a.layer.name().to_uppercase(),
            a.priority.to_string(),
            a.cycles.to_string(),
            format!("{:.1} %", 100.0 * a.share.ratio()),
        ];
        if r.refusal.is_some() {
            row.push("REFUSED".into());
            row.extend(std::iter::repeat_n("-".to_owned(), 9));
        } else {
            let (w, c) = (&a.wakeup, &a.compute);
            row.extend([
                a.overruns.to_string(),
                format!("{} (> {} µs)", a.over_budget, Us(a.budget_ns)),
                Us(w.min).to_string(),
                Us(w.p50).to_string(),
                Us(w.p99).to_string(),
                Us(w.p999).to_string(),
                Us(w.max).to_string(),
                Us(c.p50).to_string(),
                Us(c.p99).to_string(),
                Us(c.max).to_string(),
            ]);
        }
        t.row(&row);
    }
    if let Some(c) = ct {
        let w = &c.worst;
        let mut row = vec![
            "cyclictest".to_owned(),
            String::new(),
            c.samples().to_string(),
            "-".into(),
            format!("{} late", c.late),
            "-".into(),
        ];
        row.extend([w.min, w.p50, w.p99, w.p999, w.max].map(|v| Us(v).to_string()));
        row.extend(["-", "-", "-"].map(str::to_owned));
        t.row(&row);
    }
    println!(
        "\nPer loop, from its AgentStatus (every cycle of its process); percentiles of several \
         turns: the worst turn's (cyclictest alike)\n{t}"
    );
    for r in reports {
        let a = r.acc;
        println!(
            "{}: working share over {} states read of {} published ({:.0} % read); {} of {} \
             turns ended with the status published at the stop{}",
            a.layer.name().to_uppercase(),
            a.share.sampled,
            a.share.published,
            100.0 * a.share.coverage(),
            a.final_statuses,
            a.turns,
            if a.realtime {
                ""
            } else {
                "; SCHED_FIFO or mlockall was REFUSED (status.realtime 0)"
            }
        );
    }
    let Some(c) = ct else {
        println!("(no cyclictest figures, see above)");
        return;
    };
    let ref_p = &c.worst;
    let mut t = Table::new(&[
        "ours / cyclictest",
        "min",
        "p50",
        "p99",
        "p99.9",
        "max",
        "p99 ≤ 1.1×",
        "max ≤ 1.5×",
        "0 overruns",
    ]);
    for r in reports.iter().filter(|r| r.refusal.is_none()) {
        let w = &r.acc.wakeup;
        let p99 = ratio_value(w.p99, ref_p.p99).unwrap_or(f64::INFINITY);
        let max = ratio_value(w.max, ref_p.max).unwrap_or(f64::INFINITY);
        t.row(&[
            r.acc.layer.name().to_uppercase(),
            ratio(w.min, ref_p.min),
            ratio(w.p50, ref_p.p50),
            ratio(w.p99, ref_p.p99),
            ratio(w.p999, ref_p.p999),
            ratio(w.max, ref_p.max),
            verdict(p99 <= TARGET_P99).to_owned(),
            verdict(max <= TARGET_MAX).to_owned(),
            verdict(r.acc.overruns == 0).to_owned(),
        ]);
    }
    println!("Wake-up ratios at each percentile (same period, priority, CPU and duration)\n{t}");
    println!(
        "cyclictest's own summary (over the turns): min {} µs, avg {} µs, max {} µs, {} \
         samples past its {} ms histogram, {} wake-ups later than one period ({} µs)",
        Us(c.min_ns),
        Us(c.avg_sum_ns / c.turns.max(1)),
        Us(c.max_ns),
        c.overflows,
        (20 * period_ns / 1000).max(20_000) / 1000,
        c.late,
        Us(period_ns)
    );
    print_targets(reports, c);
}

/// The targets, each with its verdict and by how much it is missed.
fn print_targets(reports: &[Reported<'_>], ct: &CtAcc) {
    let find = |l: Layer| {
        reports
            .iter()
            .find(|r| r.acc.layer == l && r.refusal.is_none())
    };
    let mut t = Table::new(&["target", "measured", ""]);
    if let Some(b) = find(Layer::Base) {
        let c = &b.acc.compute;
        t.row(&[
            "OLMRA compute p99 ≤ 100 µs".to_owned(),
            format!("{} µs", Us(c.p99)),
            verdict_at_most(c.p99, TARGET_BASE_COMPUTE_P99_NS),
        ]);
        t.row(&[
            "OLMRA compute max ≤ 250 µs".to_owned(),
            format!("{} µs", Us(c.max)),
            verdict_at_most(c.max, TARGET_BASE_COMPUTE_MAX_NS),
        ]);
    }
    if let (Some(a), Some(b)) = (find(Layer::Arm), find(Layer::Base)) {
        let (n, late) = (a.acc.overruns, ct.late);
        let above = a.acc.priority > b.acc.priority;
        let v = if !above {
            format!(
                "NOT SHOWN: OLARA's FIFO {} does not preempt OLMRA's {}",
                a.acc.priority, b.acc.priority
            )
        } else if n <= late {
            "met (OLARA preempts OLMRA; no more overruns than cyclictest's late wake-ups)".into()
        } else {
            format!(
                "MISSED?: {} overruns beyond cyclictest's late wake-ups",
                n - late
            )
        };
        t.row(&[
            "OLARA: 0 overruns caused by OLMRA".to_owned(),
            format!("{n} overruns; cyclictest {late} wake-ups > 1 period"),
            v,
        ]);
    }
    for r in reports.iter().filter(|r| r.refusal.is_none()) {
        let (w, c) = (r.acc.wakeup.p99, ct.worst.p99);
        let x = ratio_value(w, c).unwrap_or(f64::INFINITY);
        let v = if x <= TARGET_P99 {
            "met".to_owned()
        } else {
            format!(
                "MISSED by {} µs ({:.2}× instead of ≤ 1.1×)",
                Us(w.saturating_sub((c as f64 * TARGET_P99) as u64)),
                x
            )
        };
        t.row(&[
            format!(
                "{} wake-up p99 ≤ 1.1× cyclictest",
                r.acc.layer.name().to_uppercase()
            ),
            format!("{} µs vs {} µs: {}", Us(w), Us(c), ratio(w, c)),
            v,
        ]);
    }
    println!("Targets of the issue\n{t}");
}

fn to_json(
    bench: &str,
    reports: &[Reported<'_>],
    ct: Option<&CtAcc>,
    p: &LoopParams,
    placed: &[Placement; 2],
    under_load: bool,
    period_us: u64,
) -> Value {
    let mut loops = Map::new();
    for r in reports {
        let a = r.acc;
        let share = a.share.ratio();
        let mut v = json!({
            "report": if r.refusal.is_some() { "REFUSED" } else { "ok" },
            "refusal": r.refusal,
            "working_share": share,
            "states_read": a.share.sampled,
            "states_working": a.share.working,
            "states_published": a.share.published,
            "priority": a.priority,
            "cpu": placed[a.layer.index()].cpu,
            "cycles": a.cycles,
            "realtime": a.realtime,
            "refused": if a.realtime { Vec::<String>::new() } else { vec!["SCHED_FIFO or mlockall (status.realtime 0)".to_owned()] },
            "turns_with_final_status": a.final_statuses,
            "budget_ns": a.budget_ns,
        });
        let figures = json!({
            "samples": a.cycles,
            "overruns": a.overruns,
            "over_budget": a.over_budget,
            "wakeup_ns": percentiles_json(&a.wakeup),
            "compute_ns": { "p50": a.compute.p50, "p99": a.compute.p99, "max": a.compute.max },
        });
        for (k, x) in figures.as_object().into_iter().flatten() {
            v[k] = if r.refusal.is_some() {
                Value::Null
            } else {
                x.clone()
            };
        }
        if let Some(c) = ct.filter(|_| r.refusal.is_none()) {
            let (w, c) = (&a.wakeup, &c.worst);
            v["vs_cyclictest"] = json!({
                "min": ratio_value(w.min, c.min),
                "p50": ratio_value(w.p50, c.p50),
                "p99": ratio_value(w.p99, c.p99),
                "p999": ratio_value(w.p999, c.p999),
                "max": ratio_value(w.max, c.max),
                "target_p99_met": ratio_value(w.p99, c.p99).is_some_and(|x| x <= TARGET_P99),
                "target_max_met": ratio_value(w.max, c.max).is_some_and(|x| x <= TARGET_MAX),
            });
        }
        loops.insert(a.layer.name().to_owned(), v);
    }
    let prio = |l: Layer| placed[l.index()].priority;
    let mut out = json!({
        "bench": bench,
        "machine": report::machine(),
        "period_us": period_us,
        "priority": prio(Layer::Base).max(prio(Layer::Arm)),
        "base_priority": prio(Layer::Base),
        "arm_priority": prio(Layer::Arm),
        "priorities": { "olmra": prio(Layer::Base), "olara": prio(Layer::Arm), "source": if p.priority.iter().any(Option::is_some) { "given" } else { "knowledge base" } },
        "idle": p.idle,
        "cpu": placed[Layer::Arm.index()].cpu,
        "duration_s": p.duration_s,
        "warmup_s": 0.0,
        "window": "every cycle of each loop process, from its start to its stop (the AgentStatus it publishes when it stops)",
        "percentiles_over_turns": "worst turn (min: lowest)",
        "min_working_share": MIN_WORKING_SHARE,
        "load": under_load,
        "loops": loops,
    });
    match ct {
        Some(c) => {
            let mut v = percentiles_json(&c.worst);
            v["samples"] = json!(c.samples());
            v["avg"] = json!(c.avg_sum_ns / c.turns.max(1));
            v["overflows"] = json!(c.overflows);
            v["late_wakeups"] = json!(c.late);
            v["command"] = json!(c.command);
            v["merged"] = percentiles_json(&c.merged.snapshot().percentiles());
            out["cyclictest"] = v;
        }
        None => out["cyclictest"] = Value::Null,
    }
    out
}

/// `--ablation`: the settings one at a time, then cyclictest; `jitter-ablation.*`.
fn ablation_main(
    period_us: u64,
    priority: u8,
    cpu: Option<usize>,
    duration_s: u64,
    under_load: bool,
) -> i32 {
    let bench = if under_load {
        "jitter-ablation-load"
    } else {
        "jitter-ablation"
    };
    let _load = if under_load { Load::start().ok() } else { None };
    println!(
        "{bench}: an empty loop at {period_us} µs, one realtime setting added per step, {duration_s} s \
         each in 1 s turns with cyclictest, FIFO {} on CPU {}",
        priority,
        cpu_text(cpu)
    );
    let (steps, ct) = super::ablation::run(period_us * 1000, priority, cpu, duration_s);
    let reference = ct.as_ref().map(|c| c.percentiles());
    let mut t = Table::new(&[
        "loop",
        "samples",
        "p50 µs",
        "p99 µs",
        "p99.9 µs",
        "max µs",
        "p50 / ct",
        "p99 / ct",
        "max / ct",
    ]);
    let mut json_steps = Vec::new();
    for s in &steps {
        let w = s.wakeup.percentiles();
        let r = reference.unwrap_or_default();
        t.row(&[
            s.name.to_owned(),
            s.wakeup.len().to_string(),
            Us(w.p50).to_string(),
            Us(w.p99).to_string(),
            Us(w.p999).to_string(),
            Us(w.max).to_string(),
            ratio(w.p50, r.p50),
            ratio(w.p99, r.p99),
            ratio(w.max, r.max),
        ]);
        json_steps.push(json!({
            "step": s.name,
            "samples": s.wakeup.len(),
            "wakeup_ns": percentiles_json(&w),
            "refused": s.refused,
        }));
        for r in &s.refused {
            println!("  {}: refused {r}", s.name);
        }
    }
    if let (Some(c), Some(w)) = (&ct, reference) {
        t.row(&[
            "cyclictest -m -p (reference)".to_owned(),
            c.len().to_string(),
            Us(w.p50).to_string(),
            Us(w.p99).to_string(),
            Us(w.p999).to_string(),
            Us(w.max).to_string(),
            "1.00×".into(),
            "1.00×".into(),
            "1.00×".into(),
        ]);
    }
    println!("\nWake-up latency, one setting added per row (cumulative)\n{t}");
    let v = json!({
        "bench": bench,
        "machine": report::machine(),
        "disturbances": report::disturbances(),
        "period_us": period_us,
        "priority": priority,
        "cpu": cpu,
        "duration_s_per_step": duration_s,
        "load": under_load,
        "steps": json_steps,
        "cyclictest": reference.map(|r| percentiles_json(&r)),
    });
    match report::write_json(bench, &v) {
        Ok(path) => println!("JSON: {}", path.display()),
        Err(e) => eprintln!("cannot write {bench}.json: {e}"),
    }
    let svg = report::result_path(&format!("{bench}.svg"));
    let mut series: Vec<Series<'_>> = [0, steps.len().saturating_sub(1)]
        .into_iter()
        .filter_map(|i| steps.get(i))
        .map(|s| Series {
            name: s.name.to_owned(),
            hist: &s.wakeup,
        })
        .collect();
    if let Some(c) = &ct {
        series.push(Series {
            name: "cyclictest".into(),
            hist: c,
        });
    }
    let title = format!(
        "Wake-up latency of an empty loop at {period_us} µs: plain vs all settings vs cyclictest"
    );
    match plot::latency_svg(&svg, &[Panel { title, series }]) {
        Ok(()) => println!("SVG:  {}", svg.display()),
        Err(e) => eprintln!("cannot draw {}: {e}", svg.display()),
    }
    0
}
