//! The in-process data plane allocates nothing per training step once warmed up: a counting
//! global allocator measures the heap allocations of training phases after the first ones.

use coordinator::schedule::ScheduleConfig;
use launch::config::ExperimentConfig;
use launch::experiment::InProcess;
use protocol::alloc_count::{self, CountingAllocator};
use protocol::PhaseKind;

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

/// Heap allocations per training step of `method` in steady state (training phases after the
/// first few, which size the buffers), and the number of steps measured.
fn allocations_per_step(method: &str, runs: u16) -> (f64, u64) {
    let cfg = ExperimentConfig { method: method.into(), seed: 3, ..ExperimentConfig::default() };
    // Test phases between training phases: the buffers must survive the switch too.
    let schedule = ScheduleConfig {
        runs,
        episodes: 400,
        test_interval: 50,
        test_repeats: 1,
        final_window: 1,
        ..ScheduleConfig::default()
    };
    let starts = env_server::random_starts(&cfg.world, 4, 1);
    let mut ip = InProcess::new(&cfg, schedule, starts).expect("in-process experiment");
    let (mut allocations, mut steps, mut phases) = (0, 0, 0);
    loop {
        let before_steps = ip.training_steps();
        let before = alloc_count::allocations();
        let Some(kind) = ip.run_next_phase().expect("phase") else { break };
        let spent = alloc_count::allocations() - before;
        if matches!(kind, PhaseKind::Train { .. }) {
            phases += 1;
            // The first training phases warm the buffers up; results are stored at phase ends.
            if phases > 3 {
                allocations += spent;
                steps += ip.training_steps() - before_steps;
            }
        }
    }
    assert!(steps > 1000, "{method}: only {steps} steps measured");
    (allocations as f64 / steps as f64, steps)
}

#[test]
fn training_steps_allocate_nothing_in_one_process() {
    for method in ["scq", "mdp", "il"] {
        for runs in [1, 3] {
            let (per_step, steps) = allocations_per_step(method, runs);
            println!("{method} {runs} lanes: {per_step:.3} allocations per training step over {steps} steps");
            // A phase's own bookkeeping (its start message, its results) costs a few
            // allocations a phase, not a step: below 0.01 per step means none per step.
            assert!(per_step < 0.01, "{method} with {runs} lanes: {per_step:.2} heap allocations per training step");
        }
    }
}
