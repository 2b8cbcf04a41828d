//! `operative base|arm [--config FILE] [--can sim|socketcan] [--record FILE] [--rate HZ]
//! [--priority P] [--cpu N] [--initial-pose X Y THETA_DEG] [--robot ID]`: runs OLMRA or
//! OLARA as an RT loop. The logic is in `operative::run`.

use std::process::ExitCode;

#[global_allocator]
static ALLOC: rt_core::rt_alloc::RtAllocator = rt_core::rt_alloc::RtAllocator::new();

fn main() -> ExitCode {
    match operative::run::main_with_args(std::env::args_os().collect()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            // The messages name their cause themselves.
            eprintln!("operative: {e}");
            ExitCode::FAILURE
        }
    }
}
