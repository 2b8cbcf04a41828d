//! The `ipc` bench from end to end: options, every case and the memcpy baseline, the
//! table, the pixel-work shares, the ratios and targets, `target/bench-results/ipc.json`
//! and `ipc.svg`.

use super::memcpy::{self, MEMCPY_CAMERA};
use super::{
    Budget, Case, CaseResult, Cpus, Payload, PingStats, comparisons, meets, pin, row, run_case,
    target_text,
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

    let mut cases: Vec<(Case, AtomicHistogram, PingStats)> = Case::all()
        .into_iter()
        .filter(|c| only.is_none_or(|o| c.name().contains(o)))
        .map(|c| (c, AtomicHistogram::new(), PingStats::default()))
        .collect();
    let memcpy_hist = (cases.iter().any(|(c, ..)| c.payload == Payload::Camera)
        || only.is_none_or(|o| MEMCPY_CAMERA.contains(o)))
    .then(AtomicHistogram::new);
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
        for (case, hist, totals) in &mut cases {
            if failed.iter().any(|(n, _)| *n == case.name()) {
                continue;
            }
            match run_case(*case, &budget, cpus, hist) {
                Ok(stats) => {
                    totals.add(&stats);
                    println!(
                        "  round {round}: {:<22} p50 so far {:>8} µs",
                        case.name(),
                        Us(hist.snapshot().percentiles().p50)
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
        .filter(|(c, h, _)| !h.is_empty() && !failed.iter().any(|(n, _)| *n == c.name()))
        .map(|(case, h, totals)| CaseResult {
            case: *case,
            one_way: h.snapshot(),
            totals: *totals,
        })
        .collect();
    let measured = Measured {
        cases: &results,
        memcpy: memcpy_hist.as_ref().map(AtomicHistogram::snapshot),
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
    let panels = panels(&results, measured.memcpy.as_ref());
    match plot::latency_svg(&svg, &panels) {
        Ok(()) => println!("SVG:  {}", svg.display()),
        Err(e) => eprintln!("cannot draw {}: {e}", svg.display()),
    }
    i32::from(!failed.is_empty())
}

/// Everything measured: the cases and the memcpy baseline.
struct Measured<'a> {
    cases: &'a [CaseResult],
    memcpy: Option<HistogramSnapshot>,
}

impl Measured<'_> {
    /// The one-way latencies of a case, or the copy times of the baseline, by name.
    fn find(&self, name: &str) -> Option<&HistogramSnapshot> {
        if name == MEMCPY_CAMERA {
            return self.memcpy.as_ref();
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
    println!("\nOne-way latency (half round trip)\n{t}");

    let mut t = Table::new(&[
        "case",
        "pixel work µs / one-way",
        "mean one-way µs",
        "share pixel work",
    ]);
    let mut shares = 0;
    for r in results {
        let (Some(share), Some(px)) = (r.totals.pixel_share(), r.totals.pixel_ns_per_one_way())
        else {
            continue;
        };
        t.row(&[
            r.case.name(),
            format!("{:.1}", px / 1000.0),
            format!("{:.1}", r.one_way.mean() / 1000.0),
            format!("{:.0} %", share * 100.0),
        ]);
        shares += 1;
    }
    if shares > 0 {
        println!(
            "Camera frames: pixel work (sender paints every pixel, receiver reads and checks \
             every pixel; both sides' timers) as a share of the measured round trips\n{t}"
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
        if let (Some(share), Some(px)) = (r.totals.pixel_share(), r.totals.pixel_ns_per_one_way()) {
            v["pixel_work"] = json!({
                "share": share,
                "ns_per_one_way": px,
                "mean_one_way_ns": r.one_way.mean(),
            });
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
        "camera_pixels": "sender writes pixel (x, y) = (x + y + seq) mod 256 in place; the receiver sums every pixel (u64 words) and checks the sum before answering",
        "ratios": ratios,
        "failed": failed.iter().map(|(n, e)| json!({ "case": n, "error": e })).collect::<Vec<_>>(),
    })
}

fn panels<'a>(results: &'a [CaseResult], memcpy: Option<&'a HistogramSnapshot>) -> Vec<Panel<'a>> {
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
                memcpy
                    .filter(|_| payload == Payload::Camera)
                    .map(|h| Series {
                        name: MEMCPY_CAMERA.to_owned(),
                        hist: h,
                    }),
            )
            .collect(),
    })
    .filter(|p| !p.series.is_empty())
    .collect()
}
