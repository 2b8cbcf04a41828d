//! The `robot` binary, built inside the system-test crate so the tests can start it as a
//! process (`CARGO_BIN_EXE_robot-test`): the same code as `supervisor`'s `robot`.

#[global_allocator]
static ALLOC: rt_core::rt_alloc::RtAllocator = rt_core::rt_alloc::RtAllocator::new();

fn main() -> anyhow::Result<()> {
    robot::launcher::main_with_args(std::env::args_os().collect())
}
