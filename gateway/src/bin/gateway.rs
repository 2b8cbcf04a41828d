//! The `gateway` binary: see [`gateway::cli`].

fn main() -> anyhow::Result<()> {
    gateway::cli::main_with_args(std::env::args_os().collect())
}
