//! Partial observation (`world.view_radius`): the rules see the prey and the other predators
//! cell by cell only within the view, and a coarse direction beyond, so a rule set stays the
//! same size however large the grid. On a grid larger than the view it still learns, and on a
//! small budget faster than with the full observation's four times as many rules.

use coordinator::schedule::ScheduleConfig;
use launch::config::ExperimentConfig;
use launch::experiment::{train, TrainOptions};

/// (final capture time, rules) of SCQ with 2 predators on a 14×14 grid after `episodes`.
fn scq_on_14x14(view_radius: Option<u32>, episodes: u64, name: &str) -> (f64, u64) {
    let mut cfg = ExperimentConfig { method: "scq".into(), seed: 5, ..ExperimentConfig::default() };
    cfg.world.width = 14;
    cfg.world.height = 14;
    cfg.world.view_radius = view_radius;
    cfg.starts.count = 40;
    cfg.schedule = ScheduleConfig {
        runs: 2,
        episodes,
        test_interval: episodes / 2,
        test_repeats: 1,
        final_window: 1,
        train_max_steps: 500,
        ..ScheduleConfig::default()
    };
    let out = std::env::temp_dir().join(format!("scq-view-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let summary =
        train(&cfg, &out, &TrainOptions { threads: Some(1), ..Default::default() }).expect("training runs").summary;
    let _ = std::fs::remove_dir_all(&out);
    (summary.final_capture_time_mean, summary.q_values)
}

#[test]
fn a_view_radius_bounds_the_rules_and_learns_on_a_larger_grid() {
    let (with_view, view_rules) = scq_on_14x14(Some(4), 6000, "view");
    let (full, full_rules) = scq_on_14x14(None, 6000, "full");
    // 220 + 588 × 25 rules for agent 0 and 220 for agent 1, against 975 + 2,400 × 25 and 975
    // (195 cells × 5 actions each, and the 2,400 coordinated states of 14×14).
    assert_eq!(view_rules, 15_140);
    assert_eq!(full_rules, 61_950);
    // Untrained greedy policies stay put and run to the 1,000-step cap.
    assert!(with_view < 200.0, "with a view radius of 4: {with_view}");
    assert!(with_view < full, "with a view radius of 4: {with_view}; full observation: {full}");
}
