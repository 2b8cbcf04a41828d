//! `jitter` bench: the deployed OLMRA and OLARA processes at work, their wake-up latency and
//! compute time beside cyclictest (see `benches::jitter`).
//!
//! `cargo build --release -p robot` first (the launcher it starts), then
//! `cargo bench -p benches --bench jitter -- [--quick] [--period-us 1000] [--duration 60]
//! [--priority P] [--base-priority P] [--arm-priority P] [--cpu N] [--load] [--idle]`.

use benches::args::BenchArgs;
use benches::{jitter, load};

fn main() {
    let args = BenchArgs::from_env();
    if args.flag(load::WORKER_ARG) {
        load::worker_main(args.value_or(load::WORKER_ARG, 1));
    }
    std::process::exit(jitter::run::main(&args));
}
