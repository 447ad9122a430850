//! Phases of several stages give the results of one stage a phase, bit for bit: every run goes
//! through a phase's test points and training at its own pace (see `PhaseStart`), which
//! changes which lanes share a step, not what any lane does. Checked in one process for the
//! paper's SCQ, max-plus with random ties, independent learners, capped training episodes and
//! a rule set whose learning rides on the elimination's messages, against phases of one stage.

use agent::learner::{Maximizer, Ties};
use coordinator::schedule::ScheduleConfig;
use launch::config::ExperimentConfig;
use launch::experiment::InProcess;

/// Every run's test points and training counts, and the learned tables, after the whole
/// schedule with phases of up to `stages` stages; and the number of phases it took.
fn run(cfg: &ExperimentConfig, stages: u32, checkpoint_every: u64) -> (String, Vec<Vec<Vec<f64>>>, u32) {
    let starts = env_server::random_starts(&cfg.world, cfg.starts.count, cfg.seed);
    let mut ip = InProcess::new(cfg, cfg.schedule.clone(), starts).expect("in-process experiment");
    ip.schedule.set_stages_per_phase(stages, checkpoint_every);
    let mut phases = 0;
    while ip.run_phase().expect("phase runs") {
        phases += 1;
    }
    (format!("{:?}", ip.schedule.results()), ip.tables(), phases)
}

fn config(method: &str, predators: u8, size: u16) -> ExperimentConfig {
    let mut cfg = ExperimentConfig { method: method.into(), seed: 5, ..ExperimentConfig::default() };
    cfg.world.predators = predators;
    cfg.world.width = size;
    cfg.world.height = size;
    cfg.starts.count = 6;
    cfg.schedule = ScheduleConfig {
        runs: 3,
        episodes: 300,
        test_interval: 50,
        test_repeats: 2,
        test_max_steps: 60,
        final_window: 1,
        ..ScheduleConfig::default()
    };
    cfg
}

fn assert_same_for_any_stages(cfg: &ExperimentConfig, name: &str) {
    let (results, tables, phases) = run(cfg, 1, 0);
    assert_eq!(phases, 13, "{name}: 7 test points and 6 training phases");
    for (stages, every) in [(u32::MAX, 0), (3, 0), (u32::MAX, 100)] {
        let (r, t, p) = run(cfg, stages, every);
        assert!(p < phases, "{name}: {stages} stages a phase still took {p} phases");
        assert_eq!(r, results, "{name}: results with up to {stages} stages a phase, checkpoints every {every}");
        assert!(t == tables, "{name}: tables with up to {stages} stages a phase, checkpoints every {every}");
    }
    assert!(results.contains("capture_time"), "{name}: {results}");
}

#[test]
fn the_paper_scq_gives_the_same_bits_in_phases_of_several_stages() {
    assert_same_for_any_stages(&config("scq", 2, 7), "scq");
}

#[test]
fn max_plus_with_random_ties_and_capped_training_gives_the_same_bits() {
    let mut cfg = config("scq", 3, 7);
    cfg.learning.maximizer = Maximizer::MaxPlus;
    cfg.learning.ties = Ties::Random;
    cfg.schedule.train_max_steps = 40;
    assert_same_for_any_stages(&cfg, "max-plus");
}

#[test]
fn ve_with_random_ties_and_independent_learners_give_the_same_bits() {
    let mut cfg = config("scq", 3, 6);
    cfg.learning.ties = Ties::Random;
    cfg.schedule.train_max_steps = 30;
    assert_same_for_any_stages(&cfg, "ve, random ties");
    assert_same_for_any_stages(&config("il", 2, 5), "il");
}

#[test]
fn several_stages_take_fewer_phases_and_end_where_checkpoints_are_due() {
    let cfg = config("mdp", 2, 5);
    // 13 stages; phases of at most 3: 5 of them. All in one phase without checkpoints.
    assert_eq!(run(&cfg, 3, 0).2, 5);
    assert_eq!(run(&cfg, u32::MAX, 0).2, 1);
    // A checkpoint every 100 episodes: phases end after training to 100 and 200 episodes.
    assert_eq!(run(&cfg, u32::MAX, 100).2, 3);
}
