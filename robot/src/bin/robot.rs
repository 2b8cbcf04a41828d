//! `robot`: the launcher and operator console of the RobuTER/ULM controller.

#[global_allocator]
static ALLOC: rt_core::rt_alloc::RtAllocator = rt_core::rt_alloc::RtAllocator::new();

fn main() -> anyhow::Result<()> {
    robot::launcher::main_with_args(std::env::args_os().collect())
}
