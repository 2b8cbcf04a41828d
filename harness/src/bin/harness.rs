//! The `harness` binary: lockstep simulation, controller replay and golden traces; the
//! logic is in `harness::cli`.

fn main() -> anyhow::Result<()> {
    harness::cli::main_with_args(std::env::args_os().collect())
}
