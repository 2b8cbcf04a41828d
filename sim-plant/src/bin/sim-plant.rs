//! `sim-plant run|lockstep|replay ...`: the simulated RobuTER/ULM. The logic is in
//! `sim_plant::cli`.

#[global_allocator]
static ALLOC: rt_core::rt_alloc::RtAllocator = rt_core::rt_alloc::RtAllocator::new();

fn main() -> anyhow::Result<()> {
    sim_plant::cli::main_with_args(std::env::args_os().collect())
}
