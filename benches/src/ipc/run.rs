//! The `ipc` bench from end to end: options, every case and the memcpy baseline, the
//! table, the pixel-work shares, the ratios and targets, `target/bench-results/ipc.json`
//! and `ipc.svg`.

use super::floor::{self, THREADS_CAMERA};
use super::memcpy::{self, MEMCPY_CAMERA};
use super::{
    Budget, Case, CaseResult, Cpus, Payload, PingStats, Recorder, comparisons, meets, pin, row,
    run_case, target_text,
};
use crate::args::BenchArgs;
use crate::plot::{self, Panel, Series};
use crate::report::{self, Table, Us, percentiles_json, ratio, ratio_value};
use rt_core::stats::{AtomicHistogram, HistogramSnapshot};
use serde_json::{Map, Value, json};

const USAGE: &str = "\
ipc: one-way latency between two processes (half a ping-pong round trip)
  cargo bench -p benches --bench ipc -- [--quick] [--only SUBSTR] [--iterations N]
      [--max-seconds S] [--rounds R] [--ping-cpu N] [--pong-cpu N] [--no-dma-latency]
  every case runs once per round, rounds interleave the cases (3 by default, 1 with --quick);
  --iterations and --max-seconds are per case over all rounds; the memcpy of one image's
  pixels runs in every round in which a camera case runs";

/// Runs the bench; returns the exit code.
pub fn main(args: &BenchArgs) -> i32 {
    if args.flag("--help") {
        println!("{USAGE}");
        return 0;
    }
    let quick = args.quick();
    let rounds: u64 = args.value_or("--rounds", if quick { 1 } else { 3 }).max(1);
    let budget = Budget {
        iterations: args.value_or("--iterations", if quick { 20_000 } else { 200_000 }) / rounds,
        warmup: if quick { 1_000 } else { 5_000 },
        max_ns: (args.value_or("--max-seconds", if quick { 2.0 } else { 15.0 }) * 1e9
            / rounds as f64) as u64,
    };
    let two_cpus = std::thread::available_parallelism().is_ok_and(|n| n.get() >= 2);
    let cpus = Cpus {
        ping: args.value("--ping-cpu").or(two_cpus.then_some(0)),
        pong: args.value("--pong-cpu").or(two_cpus.then_some(1)),
    };
    let only = args.text("--only");
    let before = report::warn_disturbances();
    // Held, as the controller's realtime processes hold it (system-wide while open): without
    // it an idle vCPU halts and every blocking case pays the hypervisor's wake-up.
    let dma = (!args.flag("--no-dma-latency")).then(|| {
        let g = rt_core::cycle::prepare_realtime(&rt_core::cycle::RtSettings {
            hold_dma_latency: true,
            ..rt_core::cycle::RtSettings::best_effort(1_000_000)
        });
        if g.dma_latency_held {
            println!("/dev/cpu_dma_latency held at 0 for the whole run (--no-dma-latency: not)");
        }
        g
    });
    println!(
        "ipc: one-way latency = round trip / 2; {rounds} round(s) over all cases, each case \
         {} round trips per round (at most {:.1} s), ping on CPU {}, pong (child process) on \
         CPU {}",
        budget.iterations,
        budget.max_ns as f64 / 1e9,
        cpus.ping
            .map_or_else(|| "any".to_owned(), |c| c.to_string()),
        cpus.pong
            .map_or_else(|| "any".to_owned(), |c| c.to_string()),
    );

    let mut cases: Vec<(Case, Recorder, PingStats)> = Case::all()
        .into_iter()
        .filter(|c| only.is_none_or(|o| c.name().contains(o)))
        .map(|c| (c, Recorder::new(), PingStats::default()))
        .collect();
    let camera = cases.iter().any(|(c, ..)| c.payload == Payload::Camera);
    let memcpy_hist =
        (camera || only.is_none_or(|o| MEMCPY_CAMERA.contains(o))).then(AtomicHistogram::new);
    let mut threads = (camera || only.is_none_or(|o| THREADS_CAMERA.contains(o)))
        .then(|| (Recorder::new(), PingStats::default()));
    let mut failed: Vec<(String, String)> = Vec::new();
    for round in 1..=rounds {
        if let Some(hist) = &memcpy_hist {
            pin(cpus.ping);
            memcpy::measure(&budget, hist);
            println!(
                "  round {round}: {MEMCPY_CAMERA:<22} p50 so far {:>8} µs",
                Us(hist.snapshot().percentiles().p50)
            );
        }
        if let Some((rec, totals)) = &mut threads
            && !failed.iter().any(|(n, _)| n == THREADS_CAMERA)
        {
            match floor::measure(&budget, cpus, rec) {
                Ok(stats) => {
                    totals.add(&stats);
                    println!(
                        "  round {round}: {THREADS_CAMERA:<22} p50 so far {:>8} µs",
                        Us(rec.one_way.snapshot().percentiles().p50)
                    );
                }
                Err(e) => {
                    eprintln!("  round {round}: {THREADS_CAMERA:<22} FAILED: {e}");
                    failed.push((THREADS_CAMERA.to_owned(), e));
                }
            }
        }
        for (case, rec, totals) in &mut cases {
            if failed.iter().any(|(n, _)| *n == case.name()) {
                continue;
            }
            match run_case(*case, &budget, cpus, rec) {
                Ok(stats) => {
                    totals.add(&stats);
                    println!(
                        "  round {round}: {:<22} p50 so far {:>8} µs",
                        case.name(),
                        Us(rec.one_way.snapshot().percentiles().p50)
                    );
                }
                Err(e) => {
                    eprintln!("  round {round}: {:<22} FAILED: {e}", case.name());
                    failed.push((case.name(), e));
                }
            }
        }
    }
    let results: Vec<CaseResult> = cases
        .iter()
        .filter(|(c, r, _)| !r.one_way.is_empty() && !failed.iter().any(|(n, _)| *n == c.name()))
        .map(|(case, r, totals)| CaseResult {
            case: *case,
            one_way: r.one_way.snapshot(),
            pixel: r.pixel.snapshot(),
            totals: *totals,
        })
        .collect();
    let measured = Measured {
        cases: &results,
        memcpy: memcpy_hist.as_ref().map(AtomicHistogram::snapshot),
        threads: threads
            .as_ref()
            .filter(|(r, _)| {
                !r.one_way.is_empty() && !failed.iter().any(|(n, _)| n == THREADS_CAMERA)
            })
            .map(|(r, t)| Floor {
                one_way: r.one_way.snapshot(),
                pixel: r.pixel.snapshot(),
                totals: *t,
            }),
    };

    print_tables(&measured);
    let mut json = to_json(&measured, &failed, &budget);
    json["rounds"] = json!(rounds);
    // Only what was there before: the busy-polling cases load both CPUs themselves.
    json["disturbances"] = json!(before);
    json["dma_latency_held"] = json!(dma.is_some());
    match report::write_json("ipc", &json) {
        Ok(p) => println!("\nJSON: {}", p.display()),
        Err(e) => eprintln!("cannot write ipc.json: {e}"),
    }
    let svg = report::result_path("ipc.svg");
    let baselines: Vec<(&str, &HistogramSnapshot)> = measured
        .memcpy
        .iter()
        .map(|h| (MEMCPY_CAMERA, h))
        .chain(
            measured
                .threads
                .iter()
                .map(|f| (THREADS_CAMERA, &f.one_way)),
        )
        .collect();
    let panels = panels(&results, &baselines);
    match plot::latency_svg(&svg, &panels) {
        Ok(()) => println!("SVG:  {}", svg.display()),
        Err(e) => eprintln!("cannot draw {}: {e}", svg.display()),
    }
    i32::from(!failed.is_empty())
}

/// Everything measured: the cases, the memcpy baseline and the two-thread floor.
struct Measured<'a> {
    cases: &'a [CaseResult],
    memcpy: Option<HistogramSnapshot>,
    threads: Option<Floor>,
}

/// What the two-thread floor measured.
struct Floor {
    one_way: HistogramSnapshot,
    pixel: HistogramSnapshot,
    totals: PingStats,
}

/// The pixel work of a camera run: per one-way trip at the median (pixel p50 / one-way p50:
/// what a typical trip spent on pixels, robust to preemption) and over all the time
/// measured (sums: what the figures as a whole contain). `None` without pixel work.
struct PixelShare {
    pixel_p50_ns: u64,
    one_way_p50_ns: u64,
    share_p50: f64,
    pixel_mean_ns: f64,
    one_way_mean_ns: f64,
    share_all: f64,
}

impl PixelShare {
    fn of(one_way: &HistogramSnapshot, pixel: &HistogramSnapshot, t: &PingStats) -> Option<Self> {
        let (share_all, pixel_mean_ns) = (t.pixel_share()?, t.pixel_ns_per_one_way()?);
        let (pixel_p50_ns, one_way_p50_ns) = (pixel.percentiles().p50, one_way.percentiles().p50);
        Some(Self {
            pixel_p50_ns,
            one_way_p50_ns,
            share_p50: ratio_value(pixel_p50_ns, one_way_p50_ns)?,
            pixel_mean_ns,
            one_way_mean_ns: one_way.mean(),
            share_all,
        })
    }

    fn json(&self) -> Value {
        json!({
            "share": self.share_all,
            "ns_per_one_way": self.pixel_mean_ns,
            "mean_one_way_ns": self.one_way_mean_ns,
            "p50_ns_per_one_way": self.pixel_p50_ns,
            "p50_one_way_ns": self.one_way_p50_ns,
            "share_p50": self.share_p50,
        })
    }
}

impl Measured<'_> {
    /// The one-way latencies of a case, or the copy times of the baseline, by name.
    fn find(&self, name: &str) -> Option<&HistogramSnapshot> {
        if name == MEMCPY_CAMERA {
            return self.memcpy.as_ref();
        }
        if name == THREADS_CAMERA {
            return self.threads.as_ref().map(|f| &f.one_way);
        }
        self.cases
            .iter()
            .find(|r| r.case.name() == name)
            .map(|r| &r.one_way)
    }
}

fn print_tables(m: &Measured<'_>) {
    let results = m.cases;
    let mut t = Table::new(&[
        "case",
        "what",
        "bytes",
        "p50 µs",
        "p99 µs",
        "p99.9 µs",
        "max µs",
        "samples",
    ]);
    for r in results {
        t.row(&row(r));
    }
    if let Some(h) = &m.memcpy {
        let p = h.percentiles();
        t.row(&[
            MEMCPY_CAMERA.to_owned(),
            "one image's pixels copied, one CPU, warm".to_owned(),
            super::frames::CAMERA_PIXELS.to_string(),
            Us(p.p50).to_string(),
            Us(p.p99).to_string(),
            Us(p.p999).to_string(),
            Us(p.max).to_string(),
            h.len().to_string(),
        ]);
    }
    if let Some(Floor { one_way: h, .. }) = &m.threads {
        let p = h.percentiles();
        t.row(&[
            THREADS_CAMERA.to_owned(),
            "same pixel work, two threads, no transport".to_owned(),
            super::frames::CAMERA_PIXELS.to_string(),
            Us(p.p50).to_string(),
            Us(p.p99).to_string(),
            Us(p.p999).to_string(),
            Us(p.max).to_string(),
            h.len().to_string(),
        ]);
    }
    println!("\nOne-way latency (half round trip)\n{t}");

    let mut t = Table::new(&[
        "case",
        "pixel p50 µs",
        "one-way p50 µs",
        "share (p50)",
        "pixel mean µs",
        "one-way mean µs",
        "share (all time)",
    ]);
    let mut shares = 0;
    let rows = results
        .iter()
        .map(|r| (r.case.name(), &r.one_way, &r.pixel, &r.totals))
        .chain(
            m.threads
                .iter()
                .map(|f| (THREADS_CAMERA.to_owned(), &f.one_way, &f.pixel, &f.totals)),
        );
    for (name, one_way, pixel, totals) in rows {
        let Some(p) = PixelShare::of(one_way, pixel, totals) else {
            continue;
        };
        t.row(&[
            name,
            Us(p.pixel_p50_ns).to_string(),
            Us(p.one_way_p50_ns).to_string(),
            format!("{:.0} %", p.share_p50 * 100.0),
            format!("{:.1}", p.pixel_mean_ns / 1000.0),
            format!("{:.1}", p.one_way_mean_ns / 1000.0),
            format!("{:.0} %", p.share_all * 100.0),
        ]);
        shares += 1;
    }
    if shares > 0 {
        println!(
            "Camera frames: pixel work per one-way trip (the sender paints every pixel, the \
             receiver reads and checks every pixel; both sides' timers) and its share of the \
             one-way time\n{t}"
        );
    }

    let mut t = Table::new(&["ratio", "p50", "p99", "p99.9", "max", "target (p50)", ""]);
    for c in comparisons() {
        let (Some(n), Some(d)) = (m.find(c.num), m.find(c.den)) else {
            continue;
        };
        let (a, b) = (n.percentiles(), d.percentiles());
        let verdict = match (c.target, ratio_value(a.p50, b.p50)) {
            (Some(t), Some(r)) => {
                if meets(t, r) {
                    "met"
                } else {
                    "MISSED"
                }
            }
            _ => "",
        };
        t.row(&[
            c.what.to_owned(),
            ratio(a.p50, b.p50),
            ratio(a.p99, b.p99),
            ratio(a.p999, b.p999),
            ratio(a.max, b.max),
            c.target.map(target_text).unwrap_or_default(),
            verdict.to_owned(),
        ]);
    }
    println!("Ratios (numerator / denominator at each percentile)\n{t}");
}

fn to_json(m: &Measured<'_>, failed: &[(String, String)], budget: &Budget) -> Value {
    let mut cases = Map::new();
    for r in m.cases {
        let mut v = json!({
            "what": r.case.describe(),
            "payload_bytes": r.case.payload_bytes(),
            "samples": r.one_way.len(),
            "one_way_ns": percentiles_json(&r.one_way.percentiles()),
        });
        if let Some(p) = PixelShare::of(&r.one_way, &r.pixel, &r.totals) {
            v["pixel_work"] = p.json();
        }
        cases.insert(r.case.name(), v);
    }
    let mut baselines = Map::new();
    if let Some(h) = &m.memcpy {
        baselines.insert(
            MEMCPY_CAMERA.to_owned(),
            json!({
                "what": "copy_from_slice of one image's pixels, one CPU, both buffers warm",
                "bytes": super::frames::CAMERA_PIXELS,
                "samples": h.len(),
                "copy_ns": percentiles_json(&h.percentiles()),
            }),
        );
    }
    if let Some(f) = &m.threads {
        baselines.insert(
            THREADS_CAMERA.to_owned(),
            json!({
                "what": "the camera ping-pong with the same pixel work between two threads on the ping and pong CPUs, plain buffers and an atomic hand-over: no transport",
                "bytes": super::frames::CAMERA_PIXELS,
                "samples": f.one_way.len(),
                "one_way_ns": percentiles_json(&f.one_way.percentiles()),
                "pixel_work": PixelShare::of(&f.one_way, &f.pixel, &f.totals).map(|p| p.json()),
            }),
        );
    }
    let mut ratios = Map::new();
    for c in comparisons() {
        let (Some(n), Some(d)) = (m.find(c.num), m.find(c.den)) else {
            continue;
        };
        let (a, b) = (n.percentiles(), d.percentiles());
        let mut v = json!({
            "numerator": c.num,
            "denominator": c.den,
            "p50": ratio_value(a.p50, b.p50),
            "p99": ratio_value(a.p99, b.p99),
            "p999": ratio_value(a.p999, b.p999),
            "max": ratio_value(a.max, b.max),
        });
        if let (Some(t), Some(r)) = (c.target, ratio_value(a.p50, b.p50)) {
            v["target_p50"] = json!({ "at_most": t.0, "value": t.1, "met": meets(t, r) });
        }
        ratios.insert(c.key.to_owned(), v);
    }
    json!({
        "bench": "ipc",
        "machine": report::machine(),
        "iterations_per_round": budget.iterations,
        "max_seconds_per_round": budget.max_ns as f64 / 1e9,
        "cases": cases,
        "baselines": baselines,
        "camera_pixels": "the sender writes every pixel in place (group w of 8 pixels = the LE word seq*K + w); the receiver sums every pixel (u64 words) and checks the sum against seq before answering",
        "ratios": ratios,
        "failed": failed.iter().map(|(n, e)| json!({ "case": n, "error": e })).collect::<Vec<_>>(),
    })
}

fn panels<'a>(
    results: &'a [CaseResult],
    baselines: &[(&str, &'a HistogramSnapshot)],
) -> Vec<Panel<'a>> {
    [
        (Payload::State, "base state frame"),
        (Payload::Camera, "640×480 camera frame"),
    ]
    .into_iter()
    .map(|(payload, what)| Panel {
        title: format!("One-way latency, {what}: ours vs bare iceoryx2 vs TCP"),
        series: results
            .iter()
            .filter(|r| r.case.payload == payload)
            .map(|r| Series {
                name: r.case.name(),
                hist: &r.one_way,
            })
            .chain(
                baselines
                    .iter()
                    .filter(|_| payload == Payload::Camera)
                    .map(|(name, h)| Series {
                        name: (*name).to_owned(),
                        hist: h,
                    }),
            )
            .collect(),
    })
    .filter(|p| !p.series.is_empty())
    .collect()
}
