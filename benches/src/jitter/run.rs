//! The `jitter` bench from end to end: options, the optional load, our loops, cyclictest
//! with the same settings, the side-by-side table, `jitter.json` and `jitter.svg`
//! (`jitter-load.*` under `--load`).

use super::{Commander, LoopParams, LoopResult, Work, start};
use crate::args::BenchArgs;
use crate::cyclictest::{self, Cyclictest, CyclictestError, Params};
use crate::load::Load;
use crate::plot::{self, Panel, Series};
use crate::report::{self, Table, Us, percentiles_json, ratio, ratio_value};
use rt_core::cycle::GrantSummary;
use rt_core::stats::{AtomicHistogram, HistogramSnapshot, LoopStatsSnapshot, Percentiles};
use serde_json::{Map, Value, json};
use std::time::{Duration, Instant};

const USAGE: &str = "\
jitter: wake-up latency of the real OLMRA and OLARA loops beside cyclictest
  cargo bench -p benches --bench jitter -- [--quick] [--period-us 1000] [--duration 60]
      [--priority 80] [--cpu 1] [--load] [--warmup 2] [--no-cyclictest] [--idle]
      [--arm-priority P] [--slices 6]
  ours and cyclictest take turns (--slices turns, 6 by default, 2 with --quick), so that
  what else the machine does (the host's throttling, a build) falls on both alike
  --idle: send the loops no targets (no navigation, no joint profile): OS latency only
  --arm-priority: OLARA's SCHED_FIFO priority when it should differ from OLMRA's
  --ablation: instead of the loops, an empty loop with one realtime setting added at a time
      (plain, timer slack, FIFO, pinning, mlockall, DMA latency), each for --duration s,
      then cyclictest: what cyclictest does that a plain clock_nanosleep loop does not";

/// Interval between two arm targets (the base drives to its target meanwhile).
const ARM_TARGET_EVERY: Duration = Duration::from_secs(2);
/// Interval between two base targets (there and back through the corridor).
const BASE_TARGET_EVERY: Duration = Duration::from_secs(30);

/// Targets of the issue, on the ratio ours / cyclictest.
const TARGET_P99: f64 = 1.1;
const TARGET_MAX: f64 = 1.5;

/// Runs the bench; returns the exit code.
pub fn main(args: &BenchArgs) -> i32 {
    if args.flag("--help") {
        println!("{USAGE}");
        return 0;
    }
    let quick = args.quick();
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    let period_us: u64 = args.value_or("--period-us", 1000);
    let duration_s: u64 = args.value_or("--duration", if quick { 10 } else { 60 });
    let p = LoopParams {
        period_ns: period_us.max(1) * 1000,
        priority: args.value_or("--priority", 80),
        arm_priority: args.value("--arm-priority"),
        idle: args.flag("--idle"),
        cpu: Some(args.value_or("--cpu", if cpus > 1 { 1 } else { 0 })),
        duration_s: duration_s as f64,
        warmup_s: args.value_or("--warmup", if quick { 1.0 } else { 2.0 }),
    };
    let under_load = args.flag("--load");
    let bench = if under_load { "jitter-load" } else { "jitter" };
    let before = report::warn_disturbances();
    if args.flag("--ablation") {
        let duration_s: u64 = args.value_or("--duration", if quick { 5 } else { 20 });
        return ablation_main(&p, period_us, duration_s, under_load);
    }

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
    println!(
        "{bench}: OLMRA + OLARA at {} µs, SCHED_FIFO {}{} on CPU {}, sim plant on CPU {}, \
         {} s in {slices} turn(s) of {slice_s} s with cyclictest, each after {} s of warm-up{}",
        period_us,
        p.priority,
        p.arm_priority
            .map(|a| format!(" (OLARA {a})"))
            .unwrap_or_default(),
        cpu_text(p.cpu),
        cpu_text(super::bench_kb(&p).agents.sim_plant.cpu),
        slices * slice_s,
        p.warmup_s,
        if p.idle { ", loops idle (--idle)" } else { "" }
    );
    let slice = LoopParams {
        duration_s: slice_s as f64,
        ..p.clone()
    };
    let params = Params {
        priority: p.priority,
        period_us,
        duration_s: slice_s,
        cpu: p.cpu,
        histogram_us: (20 * period_us).max(20_000),
    };
    let mut ct: Result<Option<Cyclictest>, CyclictestError> = if args.flag("--no-cyclictest") {
        Err(CyclictestError::Failed("skipped (--no-cyclictest)".into()))
    } else if !cyclictest::available() {
        Err(CyclictestError::Missing)
    } else {
        println!(
            "cyclictest {} in each turn (the sim plant still running beside it)",
            cyclictest::args(&params).join(" ")
        );
        Ok(None)
    };
    let ct_hist = AtomicHistogram::new();
    let mut acc: Vec<Acc> = Vec::new();
    let mut work = Work::default();
    for turn in 1..=slices {
        let (results, mut running, w) = match run_loops(&slice) {
            Ok(l) => l,
            Err(e) => {
                eprintln!("the loops failed: {e}");
                return 1;
            }
        };
        work.add(&w);
        if acc.is_empty() {
            acc = results.iter().map(|r| Acc::new(r.name)).collect();
        }
        for (a, r) in acc.iter_mut().zip(&results) {
            a.add(r);
        }
        if let Ok(sum) = &mut ct {
            match cyclictest::run_into(&params, &ct_hist) {
                Ok(c) => {
                    *sum = Some(match sum.take() {
                        None => c,
                        Some(prev) => Cyclictest {
                            min_ns: prev.min_ns.min(c.min_ns),
                            max_ns: prev.max_ns.max(c.max_ns),
                            avg_ns: (prev.avg_ns * (turn - 1) + c.avg_ns) / turn,
                            overflows: prev.overflows + c.overflows,
                            ..c
                        },
                    })
                }
                Err(e) => ct = Err(e),
            }
        }
        running.stop_plant();
        println!("  turn {turn}/{slices} done");
    }
    drop(load);
    let results: Vec<LoopResult> = acc.iter().map(Acc::result).collect();
    println!(
        "work done while measured: OLMRA navigating in {} of {} published states, drove {:.2} m; \
         OLARA on a profile in {} of {} states, {} targets reached; {} commands rejected",
        work.base_navigating,
        work.base_states,
        work.base_distance_m,
        work.arm_profiling,
        work.arm_states,
        work.arm_reached,
        work.rejected
    );
    let ct = ct.and_then(|c| c.ok_or(CyclictestError::Failed("no turn ran".into())));

    if let Err(e) = &ct {
        eprintln!("no cyclictest figures: {e}");
    }
    let ct = ct.ok();
    print_tables(&results, ct.as_ref(), &p);
    // Under --load the load average is ours: only what was there before counts.
    let disturbed = if under_load {
        before
    } else {
        report::disturbances_since(before)
    };
    let mut json = to_json(bench, &results, ct.as_ref(), &p, under_load, period_us);
    json["disturbances"] = json!(disturbed);
    json["turns"] = json!(slices);
    json["duration_s"] = json!(slices * slice_s);
    json["work"] = json!({
        "base_states": work.base_states,
        "base_navigating_states": work.base_navigating,
        "base_distance_m": work.base_distance_m,
        "arm_states": work.arm_states,
        "arm_profiling_states": work.arm_profiling,
        "arm_targets_reached": work.arm_reached,
        "commands_rejected": work.rejected,
    });
    match report::write_json(bench, &json) {
        Ok(path) => println!("\nJSON: {}", path.display()),
        Err(e) => eprintln!("cannot write {bench}.json: {e}"),
    }
    let svg = report::result_path(&format!("{bench}.svg"));
    let mut series: Vec<Series<'_>> = results
        .iter()
        .map(|r| Series {
            name: format!("{} wake-up", r.name.to_uppercase()),
            hist: &r.wakeup,
        })
        .collect();
    if let Some(c) = &ct {
        series.push(Series {
            name: "cyclictest".into(),
            hist: &c.hist,
        });
    }
    let title = format!(
        "Wake-up latency at {period_us} µs, SCHED_FIFO {}, CPU {}{}: ours vs cyclictest",
        p.priority,
        cpu_text(p.cpu),
        if under_load { ", under load" } else { "" }
    );
    match plot::latency_svg(&svg, &[Panel { title, series }]) {
        Ok(()) => println!("SVG:  {}", svg.display()),
        Err(e) => eprintln!("cannot draw {}: {e}", svg.display()),
    }
    0
}

/// The figures of one loop over all turns.
struct Acc {
    name: &'static str,
    wakeup: AtomicHistogram,
    compute: AtomicHistogram,
    cycles: u64,
    overruns: u64,
    grant: Option<GrantSummary>,
}

impl Acc {
    fn new(name: &'static str) -> Self {
        Self {
            name,
            wakeup: AtomicHistogram::new(),
            compute: AtomicHistogram::new(),
            cycles: 0,
            overruns: 0,
            grant: None,
        }
    }

    fn add(&mut self, r: &LoopResult) {
        merge_into(&self.wakeup, &r.wakeup);
        merge_into(&self.compute, &r.compute);
        self.cycles += r.stats.cycles;
        self.overruns += r.stats.overruns;
        if self.grant.is_none() {
            self.grant = r.grant.clone();
        }
    }

    fn result(&self) -> LoopResult {
        LoopResult {
            name: self.name,
            stats: LoopStatsSnapshot {
                cycles: self.cycles,
                overruns: self.overruns,
                ..LoopStatsSnapshot::default()
            },
            wakeup: self.wakeup.snapshot(),
            compute: self.compute.snapshot(),
            grant: self.grant.clone(),
        }
    }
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

/// Starts everything, warms up, measures, stops the loops (the plant keeps running).
fn run_loops(p: &LoopParams) -> Result<(Vec<LoopResult>, super::Running, Work), String> {
    let mut running = start(p)?;
    let mut cmd = Commander::open(&running)?;
    if !p.idle {
        cmd.send_next();
    }
    let warm_end = Instant::now() + Duration::from_secs_f64(p.warmup_s);
    while Instant::now() < warm_end {
        std::thread::sleep(Duration::from_millis(20));
        cmd.observe();
    }
    running.reset_stats();
    cmd.reset_work();
    let t0 = Instant::now();
    let (mut next_arm, mut next_base) = (t0 + ARM_TARGET_EVERY, t0 + BASE_TARGET_EVERY);
    let end = t0 + Duration::from_secs_f64(p.duration_s);
    while Instant::now() < end {
        if running.loop_ended() {
            return Err(running
                .stop_loops()
                .err()
                .unwrap_or_else(|| "a loop ended early".into()));
        }
        std::thread::sleep(
            Duration::from_millis(20).min(end.saturating_duration_since(Instant::now())),
        );
        cmd.observe();
        let now = Instant::now();
        if !p.idle && now >= next_base {
            cmd.send_next();
            next_base += BASE_TARGET_EVERY;
            next_arm = now + ARM_TARGET_EVERY;
        } else if !p.idle && now >= next_arm {
            cmd.send_arm();
            next_arm += ARM_TARGET_EVERY;
        }
    }
    let results = running.stop_loops()?;
    cmd.observe();
    Ok((results, running, cmd.work()))
}

fn cpu_text(cpu: Option<usize>) -> String {
    cpu.map_or_else(|| "any".to_owned(), |c| c.to_string())
}

fn verdict(ok: bool) -> &'static str {
    if ok { "met" } else { "MISSED" }
}

fn print_tables(results: &[LoopResult], ct: Option<&Cyclictest>, p: &LoopParams) {
    let mut t = Table::new(&[
        "loop",
        "samples",
        "overruns",
        "min µs",
        "p50 µs",
        "p99 µs",
        "p99.9 µs",
        "max µs",
        "compute p50",
        "p99",
        "max",
    ]);
    for r in results {
        let (w, c) = (r.wakeup.percentiles(), r.compute.percentiles());
        t.row(&[
            r.name.to_uppercase(),
            r.wakeup.len().to_string(),
            r.stats.overruns.to_string(),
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
    if let Some(c) = ct {
        let w = c.hist.percentiles();
        t.row(&[
            "cyclictest".to_owned(),
            c.hist.len().to_string(),
            "-".into(),
            Us(w.min).to_string(),
            Us(w.p50).to_string(),
            Us(w.p99).to_string(),
            Us(w.p999).to_string(),
            Us(w.max).to_string(),
            "-".into(),
            "-".into(),
            "-".into(),
        ]);
    }
    println!("\nWake-up latency (actual wake − deadline) and compute time per cycle\n{t}");
    for r in results {
        match &r.grant {
            Some(g) if g.realtime && g.refused.is_empty() => {}
            Some(g) => println!(
                "{}: realtime {}, refused: {}",
                r.name,
                g.realtime,
                g.refused.join("; ")
            ),
            None => {}
        }
    }
    let Some(c) = ct else {
        println!("(no cyclictest figures, see above)");
        return;
    };
    let ref_p = c.hist.percentiles();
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
    for r in results {
        let w = r.wakeup.percentiles();
        let p99 = ratio_value(w.p99, ref_p.p99).unwrap_or(f64::INFINITY);
        let max = ratio_value(w.max, ref_p.max).unwrap_or(f64::INFINITY);
        t.row(&[
            r.name.to_uppercase(),
            ratio(w.min, ref_p.min),
            ratio(w.p50, ref_p.p50),
            ratio(w.p99, ref_p.p99),
            ratio(w.p999, ref_p.p999),
            ratio(w.max, ref_p.max),
            verdict(p99 <= TARGET_P99).to_owned(),
            verdict(max <= TARGET_MAX).to_owned(),
            verdict(r.stats.overruns == 0).to_owned(),
        ]);
    }
    println!("Ratios at each percentile (same period, priority, CPU and duration)\n{t}");
    println!(
        "cyclictest's own summary (over the turns): min {} µs, avg {} µs, max {} µs, {} samples past its {} ms histogram",
        Us(c.min_ns),
        Us(c.avg_ns),
        Us(c.max_ns),
        c.overflows,
        (20 * p.period_ns / 1000).max(20_000) / 1000
    );
}

fn compute_json(c: &Percentiles) -> Value {
    json!({ "p50": c.p50, "p99": c.p99, "max": c.max })
}

fn to_json(
    bench: &str,
    results: &[LoopResult],
    ct: Option<&Cyclictest>,
    p: &LoopParams,
    under_load: bool,
    period_us: u64,
) -> Value {
    let mut loops = Map::new();
    for r in results {
        let mut v = json!({
            "samples": r.wakeup.len(),
            "cycles": r.stats.cycles,
            "overruns": r.stats.overruns,
            "realtime": r.grant.as_ref().is_some_and(|g| g.realtime),
            "refused": r.grant.as_ref().map(|g| g.refused.clone()).unwrap_or_default(),
            "wakeup_ns": percentiles_json(&r.wakeup.percentiles()),
            "compute_ns": compute_json(&r.compute.percentiles()),
        });
        if let Some(c) = ct {
            let (w, c) = (r.wakeup.percentiles(), c.hist.percentiles());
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
        loops.insert(r.name.to_owned(), v);
    }
    let mut out = json!({
        "bench": bench,
        "machine": report::machine(),
        "period_us": period_us,
        "priority": p.priority,
        "arm_priority": p.arm_priority.unwrap_or(p.priority),
        "idle": p.idle,
        "cpu": p.cpu,
        "duration_s": p.duration_s,
        "warmup_s": p.warmup_s,
        "load": under_load,
        "loops": loops,
    });
    match ct {
        Some(c) => {
            let mut v = percentiles_json(&c.hist.percentiles());
            v["samples"] = json!(c.hist.len());
            v["avg"] = json!(c.avg_ns);
            v["overflows"] = json!(c.overflows);
            v["command"] = json!(c.command);
            out["cyclictest"] = v;
        }
        None => out["cyclictest"] = Value::Null,
    }
    out
}

/// `--ablation`: the settings one at a time, then cyclictest; `jitter-ablation.*`.
fn ablation_main(p: &LoopParams, period_us: u64, duration_s: u64, under_load: bool) -> i32 {
    let bench = if under_load {
        "jitter-ablation-load"
    } else {
        "jitter-ablation"
    };
    let _load = if under_load { Load::start().ok() } else { None };
    println!(
        "{bench}: an empty loop at {period_us} µs, one realtime setting added per step, {duration_s} s \
         each in 1 s turns with cyclictest, FIFO {} on CPU {}",
        p.priority,
        cpu_text(p.cpu)
    );
    let (steps, ct) = super::ablation::run(p.period_ns, p.priority, p.cpu, duration_s);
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
        "priority": p.priority,
        "cpu": p.cpu,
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
