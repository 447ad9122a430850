//! Training with max-plus between the agents (`learning.maximizer = max-plus`) learns as
//! training with VE does: with two predators the coordination graph is one edge (a tree), where
//! max-plus with its spanning-tree decoding is exact, so both go from the 1,000-step cap of the
//! untrained policy to short capture times on the same budget; with four predators (every pair coordinating, a graph with cycles) max-plus
//! still learns.

use agent::learner::Maximizer;
use coordinator::schedule::ScheduleConfig;
use launch::config::ExperimentConfig;
use launch::experiment::{train, TrainOptions};

fn final_capture_time(predators: u8, size: u16, maximizer: Maximizer, episodes: u64, name: &str) -> f64 {
    let mut cfg = ExperimentConfig { method: "scq".into(), seed: 3, ..ExperimentConfig::default() };
    cfg.world.predators = predators;
    cfg.world.width = size;
    cfg.world.height = size;
    cfg.learning.maximizer = maximizer;
    cfg.starts.count = 20;
    cfg.schedule = ScheduleConfig {
        runs: 2,
        episodes,
        test_interval: episodes / 4,
        test_repeats: 2,
        final_window: 1,
        ..ScheduleConfig::default()
    };
    let out = std::env::temp_dir().join(format!("scq-max-plus-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let summary =
        train(&cfg, &out, &TrainOptions { threads: Some(1), ..Default::default() }).expect("training runs").summary;
    let _ = std::fs::remove_dir_all(&out);
    summary.final_capture_time_mean
}

#[test]
fn max_plus_learns_as_ve_does_with_two_predators() {
    let ve = final_capture_time(2, 10, Maximizer::Ve, 4000, "ve2");
    let mp = final_capture_time(2, 10, Maximizer::MaxPlus, 4000, "mp2");
    // Untrained greedy policies stay put and run to the 1,000-step cap.
    assert!(ve < 150.0, "VE: {ve}");
    assert!(mp < 150.0, "max-plus: {mp}");
    // Both attain the maximal payoff in every step (unit-tested in `agent::maxplus`), but they
    // break tied optima differently, so the seeded runs part ways after the first ties.
}

#[test]
fn max_plus_learns_with_four_predators_on_a_graph_with_cycles() {
    let mp = final_capture_time(4, 6, Maximizer::MaxPlus, 1500, "mp4");
    assert!(mp < 100.0, "max-plus with 4 predators: {mp}");
}
