//! The in-process data plane allocates nothing per training step once warmed up: a counting
//! global allocator measures the heap allocations of training phases after the first ones.

use coordinator::schedule::ScheduleConfig;
use launch::config::ExperimentConfig;
use launch::experiment::InProcess;
use protocol::alloc_count::{self, CountingAllocator};
use protocol::PhaseKind;

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

/// Training phases of each measurement: the first [`WARM_UP`] size the buffers, the rest are
/// counted.
const PHASES: u64 = 8;
const WARM_UP: u64 = 3;

/// Heap allocations and training steps of `method`'s training phases in steady state (after
/// the first few, which size the buffers), with `interval` training episodes a phase.
fn steady_state(method: &str, runs: u16, interval: u64) -> (u64, u64) {
    let cfg = ExperimentConfig { method: method.into(), seed: 3, ..ExperimentConfig::default() };
    // Test phases between training phases: the buffers must survive the switch too.
    let schedule = ScheduleConfig {
        runs,
        episodes: interval * PHASES,
        test_interval: interval,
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
            if phases > WARM_UP {
                allocations += spent;
                steps += ip.training_steps() - before_steps;
            }
        }
    }
    assert_eq!(phases, PHASES, "{method}: training phases");
    assert!(steps > 1000, "{method}: only {steps} steps measured");
    (allocations, steps)
}

/// A phase costs a few allocations of its own (its start message, the elimination's plans,
/// its results), whatever its length; a step costs none. Two measurements with the same
/// phases, one with twice the episodes a phase, tell the two apart: their difference in
/// allocations over their difference in steps is what a step costs.
#[test]
fn training_steps_allocate_nothing_in_one_process() {
    for method in ["scq", "mdp", "il"] {
        for runs in [1, 3] {
            let (a_short, s_short) = steady_state(method, runs, 50);
            let (a_long, s_long) = steady_state(method, runs, 100);
            let per_phase = a_short as f64 / (PHASES - WARM_UP) as f64;
            println!(
                "{method} {runs} lanes: {a_short} allocations in {s_short} steps, {a_long} in {s_long} with phases twice as long"
            );
            assert!(s_long > s_short + 1000, "{method} with {runs} lanes: {s_long} steps against {s_short}");
            let per_step = (a_long as f64 - a_short as f64) / (s_long - s_short) as f64;
            assert!(per_step < 0.001, "{method} with {runs} lanes: {per_step:.4} heap allocations per training step");
            // The phase's own: bounded, so that it cannot hide per-step costs in a short phase.
            assert!(per_phase < 200.0, "{method} with {runs} lanes: {per_phase:.0} heap allocations per phase");
        }
    }
}
