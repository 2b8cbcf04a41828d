//! Golden traces: for each shipped world, the CAN trace of one fixed lockstep run is
//! committed (`harness/golden/<world>.log`), and a test compares a fresh run with it byte
//! for byte, as RTIC compares each example with its expected output. Any drift in the
//! controller's or the plant's behaviour shows up as a diff to review; a change made on
//! purpose is re-recorded with `cargo run -p harness -- golden --record`.
//!
//! The run: the world's start pose, seed 7, at 100 ms the world's demo target for the
//! base and [`GOLDEN_ARM`] for the arm, [`GOLDEN_DURATION_NS`] of simulated time.

use crate::lockstep::{Demo, Lockstep, LockstepOptions, run_demo};
use rt_core::can::trace::TraceRecord;
use rt_core::config::KnowledgeBase;
use sim_plant::{World, world::EMBEDDED_WORLDS};
use std::path::{Path, PathBuf};

/// Simulated time of a golden run (ns).
pub const GOLDEN_DURATION_NS: u64 = 6_000_000_000;
/// The seed of the plant's noise in a golden run.
pub const GOLDEN_SEED: u64 = 7;
/// The arm target of a golden run (rad).
pub const GOLDEN_ARM: [f64; 6] = [0.5, 0.4, 0.9, -0.3, 0.2, 0.6];

/// The shipped worlds, by name.
pub fn worlds() -> impl Iterator<Item = &'static str> {
    EMBEDDED_WORLDS.iter().map(|(n, _)| *n)
}

/// Where the golden trace of `world` is kept.
pub fn path(world: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("golden")
        .join(format!("{world}.log"))
}

/// The golden run of `world` on the embedded knowledge base: its candump text.
pub fn run(world: &World) -> String {
    let kb = KnowledgeBase::embedded();
    let o = LockstepOptions {
        record: true,
        ..LockstepOptions::default()
    };
    let mut ls = Lockstep::with_options(&kb, world, GOLDEN_SEED, o);
    let demo = Demo {
        base: world.target,
        arm: Some(GOLDEN_ARM),
        start_ns: 100_000_000,
        duration_ns: GOLDEN_DURATION_NS,
    };
    run_demo(&mut ls, &demo, |_| {});
    ls.run_for(GOLDEN_DURATION_NS.saturating_sub(ls.time_ns()));
    to_text(ls.trace())
}

fn to_text(records: &[TraceRecord]) -> String {
    rt_core::can::replay::to_text(records)
}

/// The first line where `fresh` and `golden` differ (1-based), with both lines; `None`
/// when they are the same.
pub fn first_difference(golden: &str, fresh: &str) -> Option<(usize, String, String)> {
    let (mut g, mut f) = (golden.lines(), fresh.lines());
    let mut n = 0;
    loop {
        n += 1;
        match (g.next(), f.next()) {
            (None, None) => return None,
            (a, b) if a == b => {}
            (a, b) => {
                return Some((
                    n,
                    a.unwrap_or("<end of golden trace>").to_owned(),
                    b.unwrap_or("<end of fresh trace>").to_owned(),
                ));
            }
        }
    }
}
