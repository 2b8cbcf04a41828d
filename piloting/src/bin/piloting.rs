//! `piloting base|arm|both [--config FILE] [--robot ID]`: runs PLMRA, PLARA or both. The
//! logic is in `piloting::run`.

use std::process::ExitCode;

fn main() -> ExitCode {
    match piloting::run::main_with_args(std::env::args_os().collect()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("piloting: {e:#}");
            ExitCode::FAILURE
        }
    }
}
