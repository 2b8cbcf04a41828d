//! The planner's cost, round by round, in lockstep runs of the shipped worlds: the
//! navigation function repaired (the default) against recomputed whole every round, on the
//! same deterministic run (the repaired field is bit for bit the recomputed one, so the two
//! runs take the same decisions), the round's cost against the cells that changed in it,
//! and the lockstep real-time factor of each run.
//! `--world NAME` runs one of the worlds; `--repair-only` or `--recompute-only` runs one
//! mode and prints a line for it (`--rounds`: and one per round).

use crate::args::BenchArgs;
use crate::report;
use harness::lockstep::Lockstep;
use operative::OperativeLayer as _;
use operative::navigation::{FIELD_CELLS, FieldMode, FieldRound};
use rt_core::config::KnowledgeBase;
use rt_core::frames::status;
use serde_json::{Map, Value, json};
use sim_plant::World;
use std::time::Instant;

/// The worlds measured: the corridor and building, and the open floor.
const WORLDS: [&str; 3] = ["open_floor", "corridor_box", "building"];
/// Bins of changed cells per round (upper bounds, inclusive) for the cost table.
const BINS: [usize; 6] = [0, 50, 200, 1000, 5000, usize::MAX];

/// One round of one run: what the field did, and the planner's and the field's wall time.
#[derive(Debug, Clone, Copy)]
struct Round {
    field: FieldRound,
    plan_ns: u64,
}

/// One lockstep run of a world in a mode.
struct Run {
    rounds: Vec<Round>,
    virtual_s: f64,
    wall_s: f64,
    reached: bool,
}

fn run(world: &World, mode: FieldMode, virtual_s: f64) -> Run {
    let kb = KnowledgeBase::embedded();
    let mut ls = Lockstep::new(&kb, world, 7);
    let planner = |ls: &mut Lockstep| {
        ls.olmra_mut()
            .navigator_mut()
            .planner_mut()
            .expect("the planner runs inline in lockstep")
            .field_totals()
            .rounds
    };
    ls.olmra_mut()
        .navigator_mut()
        .planner_mut()
        .expect("inline")
        .set_field_mode(mode);
    let period = ls.olmra().period_ns();
    let started = Instant::now();
    ls.run_for(100_000_000);
    if let Some(t) = world.target {
        ls.drive_to(t, 1);
    }
    let end = ls.time_ns() + (virtual_s * 1e9) as u64;
    let mut rounds = Vec::new();
    let mut seen = planner(&mut ls);
    let mut reached = false;
    while ls.time_ns() < end {
        ls.run_for(period);
        let now = planner(&mut ls);
        if now != seen {
            seen = now;
            let p = ls
                .olmra_mut()
                .navigator_mut()
                .planner_mut()
                .expect("inline");
            rounds.push(Round {
                field: p.field_round(),
                plan_ns: p.last_round_ns(),
            });
        }
        if ls.base_state().flags & status::TARGET_REACHED != 0 {
            reached = true;
            break;
        }
    }
    Run {
        rounds,
        virtual_s: ls.time_ns() as f64 * 1e-9,
        wall_s: started.elapsed().as_secs_f64(),
        reached,
    }
}

/// The q-quantile of `v` (sorted here).
fn quantile(v: &mut [u64], q: f64) -> u64 {
    if v.is_empty() {
        return 0;
    }
    v.sort_unstable();
    v[((v.len() - 1) as f64 * q).round() as usize]
}

fn us(ns: u64) -> f64 {
    ns as f64 * 1e-3
}

/// One run's summary line (and with `rounds`, a line per round): the planner's round, its
/// navigation function and the rest of it (the grid, the local search, the candidates).
fn print_single(name: &str, label: &str, r: &Run, rounds: bool) {
    if rounds {
        for (k, x) in r.rounds.iter().enumerate() {
            println!(
                "round {k}: planner {} field {} µs, changed {}, expanded {}{}",
                x.plan_ns / 1000,
                x.field.ns / 1000,
                x.field.changed,
                x.field.expanded,
                if x.field.whole { " (whole)" } else { "" }
            );
        }
    }
    let mut plan: Vec<u64> = r.rounds.iter().map(|x| x.plan_ns).collect();
    let mut field: Vec<u64> = r.rounds.iter().map(|x| x.field.ns).collect();
    let mut rest: Vec<u64> = r
        .rounds
        .iter()
        .map(|x| x.plan_ns.saturating_sub(x.field.ns))
        .collect();
    let mut expanded: Vec<u64> = r.rounds.iter().map(|x| x.field.expanded as u64).collect();
    println!(
        "\n{name} ({label} only): {} rounds, planner p50 {:.0} p99 {:.0}, field p50 {:.0} p99 {:.0}, \
         rest of the round p50 {:.0} p99 {:.0} µs; cells expanded p50 {}; lockstep {:.1}× real time",
        r.rounds.len(),
        us(quantile(&mut plan, 0.5)),
        us(quantile(&mut plan, 0.99)),
        us(quantile(&mut field, 0.5)),
        us(quantile(&mut field, 0.99)),
        us(quantile(&mut rest, 0.5)),
        us(quantile(&mut rest, 0.99)),
        quantile(&mut expanded, 0.5),
        r.virtual_s / r.wall_s
    );
}

/// Runs the bench; the exit code.
pub fn main(args: &BenchArgs) -> i32 {
    let before = report::warn_disturbances();
    let virtual_s = args.value_or("--virtual-seconds", if args.quick() { 20.0 } else { 60.0 });
    println!(
        "planner: lockstep runs of {virtual_s} s (or to the target), window {FIELD_CELLS}² cells, \
         planner inline every plan period; µs of wall time per round"
    );
    let only = args.text("--world");
    let mut worlds = Map::new();
    for name in WORLDS.into_iter().filter(|w| only.is_none_or(|o| o == *w)) {
        let world = match World::resolve(name) {
            Ok(w) => w,
            Err(e) => {
                eprintln!("{name}: {e}");
                return 2;
            }
        };
        let mut modes = Map::new();
        let single = [
            ("--repair-only", FieldMode::Repair, "repaired"),
            ("--recompute-only", FieldMode::Recompute, "recomputed"),
        ]
        .into_iter()
        .find(|(flag, _, _)| args.flag(flag));
        if let Some((_, mode, label)) = single {
            print_single(
                name,
                label,
                &run(&world, mode, virtual_s),
                args.flag("--rounds"),
            );
            continue;
        }
        let repair = run(&world, FieldMode::Repair, virtual_s);
        let whole = run(&world, FieldMode::Recompute, virtual_s);
        println!(
            "\n{name}: {} rounds ({} whole: first, new target, re-anchor), target {}",
            repair.rounds.len(),
            repair.rounds.iter().filter(|r| r.field.whole).count(),
            if repair.reached {
                "reached"
            } else {
                "not reached in time"
            }
        );
        println!(
            "| field | rounds | planner p50 | p99 | max | field p50 | p99 | max | rest p50 | p99 | lockstep × real time |"
        );
        println!("|---|---|---|---|---|---|---|---|---|---|---|");
        for (label, r) in [("repaired", &repair), ("recomputed", &whole)] {
            let mut plan: Vec<u64> = r.rounds.iter().map(|x| x.plan_ns).collect();
            let mut field: Vec<u64> = r.rounds.iter().map(|x| x.field.ns).collect();
            let p = [0.5, 0.99, 1.0].map(|q| quantile(&mut plan, q));
            let f = [0.5, 0.99, 1.0].map(|q| quantile(&mut field, q));
            let mut rest: Vec<u64> = r
                .rounds
                .iter()
                .map(|x| x.plan_ns.saturating_sub(x.field.ns))
                .collect();
            let o = [0.5, 0.99].map(|q| quantile(&mut rest, q));
            let rt = r.virtual_s / r.wall_s;
            println!(
                "| {label} | {} | {:.0} | {:.0} | {:.0} | {:.0} | {:.0} | {:.0} | {:.0} | {:.0} | {rt:.1} |",
                r.rounds.len(),
                us(p[0]),
                us(p[1]),
                us(p[2]),
                us(f[0]),
                us(f[1]),
                us(f[2]),
                us(o[0]),
                us(o[1])
            );
            modes.insert(
                label.into(),
                json!({
                    "rounds": r.rounds.len(),
                    "planner_ns": {"p50": p[0], "p99": p[1], "max": p[2]},
                    "field_ns": {"p50": f[0], "p99": f[1], "max": f[2]},
                    "rest_ns": {"p50": o[0], "p99": o[1]},
                    "realtime_factor": rt, "virtual_s": r.virtual_s, "wall_s": r.wall_s,
                    "reached": r.reached,
                }),
            );
        }
        // The same rounds of the two runs (same decisions), by cells changed in the round.
        println!(
            "\n| cells changed | rounds | field repaired p50 | recomputed p50 | cells expanded p50 (repair) |"
        );
        println!("|---|---|---|---|---|");
        let mut bins = Vec::new();
        let mut low = 0;
        for high in BINS {
            let pick = |r: &Run| -> Vec<Round> {
                r.rounds
                    .iter()
                    .zip(&repair.rounds)
                    .filter(|(_, k)| !k.field.whole && (low..=high).contains(&k.field.changed))
                    .map(|(x, _)| *x)
                    .collect()
            };
            let (a, b) = (pick(&repair), pick(&whole));
            if !a.is_empty() {
                let mut fa: Vec<u64> = a.iter().map(|x| x.field.ns).collect();
                let mut fb: Vec<u64> = b.iter().map(|x| x.field.ns).collect();
                let mut ex: Vec<u64> = a.iter().map(|x| x.field.expanded as u64).collect();
                let (ma, mb, me) = (
                    quantile(&mut fa, 0.5),
                    quantile(&mut fb, 0.5),
                    quantile(&mut ex, 0.5),
                );
                let range = if high == usize::MAX {
                    format!("> {}", low.saturating_sub(1))
                } else {
                    format!("{low}–{high}")
                };
                println!(
                    "| {range} | {} | {:.0} | {:.0} | {me} |",
                    a.len(),
                    us(ma),
                    us(mb)
                );
                bins.push(
                    json!({"changed_min": low, "changed_max": high.min(FIELD_CELLS * FIELD_CELLS),
                    "rounds": a.len(), "repaired_field_p50_ns": ma, "recomputed_field_p50_ns": mb,
                    "expanded_p50": me}),
                );
            }
            low = high.saturating_add(1);
        }
        let mut w = Map::new();
        w.insert("modes".into(), Value::Object(modes));
        w.insert("by_changed_cells".into(), Value::Array(bins));
        worlds.insert(name.into(), Value::Object(w));
    }
    let out = json!({
        "machine": report::machine(),
        "window_cells": FIELD_CELLS * FIELD_CELLS,
        "worlds": worlds,
        "disturbances": before,
    });
    match report::write_json("planner", &out) {
        Ok(p) => println!("\n{}", p.display()),
        Err(e) => eprintln!("cannot write the results: {e}"),
    }
    0
}
