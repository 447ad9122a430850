//! `scq-coordinator --config FILE`: the coordinator process (started by `scq launch`).

/// Counts heap allocations, so that the process can report what its steps cost.
#[global_allocator]
static ALLOCATOR: protocol::alloc_count::CountingAllocator = protocol::alloc_count::CountingAllocator;

fn main() -> std::process::ExitCode {
    transport::process::main_with_config(coordinator::process::run)
}
