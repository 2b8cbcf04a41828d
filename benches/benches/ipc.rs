//! `ipc` bench: one-way latency between two processes (see `benches::ipc`).
//!
//! `cargo bench -p benches --bench ipc -- [--quick] [--only SUBSTR]`. The pong side is this
//! binary re-executed with `--ipc-pong <case>`.

use benches::args::BenchArgs;
use benches::ipc;

fn main() {
    let args = BenchArgs::from_env();
    if args.text("--ipc-pong").is_some() {
        std::process::exit(ipc::pong_main(&args));
    }
    std::process::exit(ipc::run::main(&args));
}
