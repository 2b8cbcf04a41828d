//! `gateway` bench: one-way latency through the gateway pair against bare Zenoh (see
//! `benches::gateway`).
//!
//! `cargo bench -p benches --bench gateway -- [--quick] [--state N] [--images N]`. The
//! gateways are this binary re-executed with `--gateway-run FILE`.

fn main() {
    let args = benches::args::BenchArgs::from_env();
    std::process::exit(benches::gateway::main(&args));
}
