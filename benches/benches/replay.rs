//! `replay` bench: CAN throughput of lockstep simulation and trace replay, and the
//! simulator's real-time factor (see `benches::replay`).
//!
//! `cargo bench -p benches --bench replay -- [--quick] [--virtual-seconds 120] [--runs 5]`.

fn main() {
    let args = benches::args::BenchArgs::from_env();
    std::process::exit(benches::replay::main(&args));
}
