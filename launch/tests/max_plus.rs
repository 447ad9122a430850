//! Training with max-plus between the agents (`learning.maximizer = max-plus`) learns as
//! training with VE does: with two predators the coordination graph is one edge (a tree), where
//! max-plus with its spanning-tree decoding is exact, so both go from the 1,000-step cap of the
//! untrained policy to short capture times on the same budget; with four predators (every pair coordinating, a graph with cycles) max-plus
//! still learns. The iterations the env-server counts for each step give the same bits as all
//! of them, with fewer messages.

use agent::learner::Maximizer;
use coordinator::schedule::ScheduleConfig;
use launch::config::ExperimentConfig;
use launch::experiment::{train, InProcess, TrainOptions};
use protocol::{Endpoint, MaxPlusBody, Message};

/// SCQ with `predators` predators and `prey` prey on a `side`×`side` torus, deciding by
/// `maximizer`, from `starts` test starts (the schedule is each test's own).
fn scq(seed: u64, predators: u8, prey: u8, side: u16, maximizer: Maximizer, starts: usize) -> ExperimentConfig {
    let mut cfg = ExperimentConfig { method: "scq".into(), seed, ..ExperimentConfig::default() };
    cfg.world.predators = predators;
    cfg.world.prey = prey;
    cfg.world.width = side;
    cfg.world.height = side;
    cfg.learning.maximizer = maximizer;
    cfg.starts.count = starts;
    cfg
}

fn final_capture_time(predators: u8, size: u16, maximizer: Maximizer, episodes: u64, name: &str) -> f64 {
    let mut cfg = scq(3, predators, 1, size, maximizer, 20);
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

/// The learned tables, the test points and the training steps of `cfg`, and the number of μ
/// messages, with or without the iterations counted for each step, and with or without the
/// last μ sent only once.
fn run_counting(cfg: &ExperimentConfig, counted: bool, last: bool) -> (Vec<Vec<Vec<f64>>>, String, u64, u64) {
    let starts = launch::experiment::starts(cfg).expect("starts");
    let mut ip = InProcess::new(cfg, cfg.schedule.clone(), starts).expect("in-process experiment");
    if !counted {
        ip.env.stop_counting_max_plus_iterations();
    }
    ip.agents.iter_mut().for_each(|a| a.set_max_plus_last_messages(last));
    let mut mu = 0u64;
    while ip
        .run_next_phase_with(|e| {
            if let (Endpoint::Agent(_), Message::MaxPlus(m)) = (e.to, &e.msg) {
                mu += u64::from(matches!(m.body, MaxPlusBody::Mu { .. }));
            }
            true
        })
        .expect("phase")
        .is_some()
    {}
    let points = format!("{:?}", ip.schedule.results());
    (ip.tables(), points, ip.training_steps(), mu)
}

/// The same bits with the iterations counted, with at most `share` of the μ messages, and
/// with the last μ sent once, with at most `last_share` of those.
fn same_bits_fewer_iterations(cfg: &ExperimentConfig, name: &str, share: f64, last_share: f64) {
    let (tables, points, steps, all) = run_counting(cfg, false, false);
    let (counted_tables, counted_points, counted_steps, counted) = run_counting(cfg, true, false);
    let (last_tables, last_points, last_steps, last) = run_counting(cfg, true, true);
    println!(
        "{name}: {steps} training steps; μ messages: {all} with every iteration, {counted} counted, {last} with the last ones sent once"
    );
    assert!(steps > 1_000, "{name}: only {steps} training steps");
    let bits = |t: &Vec<Vec<Vec<f64>>>| -> Vec<u64> { t.iter().flatten().flatten().map(|v| v.to_bits()).collect() };
    for (variant, (t, p, s)) in [
        ("counted", (&counted_tables, &counted_points, counted_steps)),
        ("last", (&last_tables, &last_points, last_steps)),
    ] {
        assert_eq!(steps, s, "{name}, {variant}: training steps");
        assert_eq!(&points, p, "{name}, {variant}: test points");
        assert!(bits(&tables) == bits(t), "{name}, {variant}: the learned tables differ");
    }
    assert!(
        counted < all && counted as f64 <= share * all as f64,
        "{name}: {counted} μ messages counted against {all}"
    );
    assert!(
        last as f64 <= last_share * counted as f64,
        "{name}: {last} μ messages with the last ones sent once against {counted}"
    );
}

#[test]
fn counted_iterations_give_the_same_bits_with_fewer_messages() {
    let config = |predators: u8, prey: u8, side: u16, episodes: u64| {
        let mut cfg = scq(7, predators, prey, side, Maximizer::MaxPlus, 6);
        cfg.schedule = ScheduleConfig {
            runs: 2,
            episodes,
            test_interval: episodes / 2,
            test_repeats: 1,
            final_window: 1,
            train_max_steps: 100,
            test_max_steps: 60,
            ..ScheduleConfig::default()
        };
        cfg
    };
    // The paper's two predators: one edge, one iteration instead of ten.
    same_bits_fewer_iterations(&config(2, 1, 10, 150), "2 predators", 0.1, 1.0);
    // 8 predators and 2 prey on 16×16 seeing within 4, partners by place: crowded, so most
    // steps have a cycle somewhere among the two runs' lanes (then all iterate), some do not;
    // the μ of leaves, and of agents whose other μ are last, are sent once (497,026 → 250,796).
    let mut many = config(8, 2, 16, 60);
    many.world.view_radius = Some(4);
    many.rules.partners = agent::generators::Partners::Place;
    same_bits_fewer_iterations(&many, "8 predators", 0.95, 0.6);
}
