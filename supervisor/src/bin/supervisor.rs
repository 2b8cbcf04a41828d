//! `supervisor`: the Supervisory Agent process and its mission commands (see
//! `supervisor::cli`).

fn main() -> anyhow::Result<()> {
    supervisor::cli::main_with_args(std::env::args_os().collect())
}
