//! What independent learners see (`rules.il_state`): the paper's whole relative state, the
//! nearest prey and the nearest other predator, or the nearest prey only. The bounded ones
//! keep the same rules at any number of predators, so that SCQ can be compared with
//! independent learners where the whole state would not fit.

use agent::generators::IlState;
use coordinator::schedule::ScheduleConfig;
use launch::config::ExperimentConfig;
use launch::experiment::{train, TrainOptions};

/// Trains `method` with `il_state` for `episodes` (seed 3, 2 runs, episodes capped at
/// `cap` steps) and returns the summary, the curve file and both runs' learned values.
fn run(
    method: &str,
    il_state: IlState,
    predators: u8,
    side: u16,
    episodes: u64,
    cap: u32,
) -> (coordinator::results::Summary, Vec<u8>, Vec<Vec<Vec<f64>>>) {
    let mut cfg = ExperimentConfig { method: method.into(), seed: 3, ..ExperimentConfig::default() };
    cfg.world.predators = predators;
    cfg.world.width = side;
    cfg.world.height = side;
    cfg.rules.il_state = il_state;
    cfg.starts.count = 40;
    cfg.schedule = ScheduleConfig {
        runs: 2,
        episodes,
        test_interval: episodes / 2,
        test_repeats: 1,
        final_window: 1,
        train_max_steps: cap,
        test_max_steps: cap,
        ..ScheduleConfig::default()
    };
    let out =
        std::env::temp_dir().join(format!("scq-il-state-{method}-{il_state:?}-{predators}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let summary =
        train(&cfg, &out, &TrainOptions { threads: Some(1), ..Default::default() }).expect("training runs").summary;
    let curve = std::fs::read(out.join("curve.csv")).expect("curve.csv");
    // The policy files differ in the configuration they carry; their values are compared.
    let values = (0..2)
        .map(|r| coordinator::policy::PolicyFile::load(&out.join(format!("policy-{r}.bin"))).expect("policy").tables)
        .collect();
    let _ = std::fs::remove_dir_all(&out);
    (summary, curve, values)
}

#[test]
fn with_two_predators_the_nearest_predator_is_the_papers_state_bit_for_bit() {
    for method in ["il", "dvf"] {
        let (full, full_curve, full_values) = run(method, IlState::Full, 2, 6, 1500, 300);
        let (nearest, nearest_curve, nearest_values) = run(method, IlState::Nearest, 2, 6, 1500, 300);
        // 35 · 34 states × 5 actions, twice.
        assert_eq!(full.q_values, 2 * 35 * 34 * 5);
        assert_eq!(nearest.q_values, full.q_values);
        assert_eq!(nearest_curve, full_curve, "{method}: the curve");
        assert!(nearest_values == full_values, "{method}: the learned values differ");
        assert_eq!(nearest.final_capture_time_mean, full.final_capture_time_mean);
        // Untrained greedy policies stay put and run to the cap of 300.
        assert!(full.final_capture_time_mean < 260.0, "{method}: {}", full.final_capture_time_mean);
    }
}

#[test]
fn bounded_independent_learners_learn_with_four_predators() {
    let (nearest, ..) = run("il", IlState::Nearest, 4, 8, 4000, 300);
    let (prey, ..) = run("il", IlState::Prey, 4, 8, 4000, 300);
    // Per agent: the prey and the nearest other predator on distinct cells (63 · 62), or the
    // prey alone (63), × 5 actions; the same at any number of predators.
    assert_eq!(nearest.q_values, 4 * 63 * 62 * 5);
    assert_eq!(prey.q_values, 4 * 63 * 5);
    // Untrained greedy policies stay put and run to the cap of 300.
    for (what, s) in [("nearest", &nearest), ("prey", &prey)] {
        assert!(s.final_capture_time_mean < 280.0, "{what}: {}", s.final_capture_time_mean);
    }
}
