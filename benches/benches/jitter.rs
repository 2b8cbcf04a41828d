//! `jitter` bench: wake-up latency of the real operative loops beside cyclictest (see
//! `benches::jitter`).
//!
//! `cargo bench -p benches --bench jitter -- [--quick] [--period-us 1000] [--duration 60]
//! [--priority 80] [--cpu 1] [--load]`.

use benches::args::BenchArgs;
use benches::{jitter, load};

fn main() {
    let args = BenchArgs::from_env();
    if args.flag(load::WORKER_ARG) {
        load::worker_main(args.value_or(load::WORKER_ARG, 1));
    }
    std::process::exit(jitter::run::main(&args));
}
