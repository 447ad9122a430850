//! VE planned every step over that step's coordination graph (by the env-server, which sends
//! each agent its part: `EnvServer::plan_steps`, on by default) gives the same bits as the plan made once over every possible
//! member set, with fewer messages: agents that do not coordinate in a step exchange nothing,
//! and a conditional payoff goes straight to the agent that eliminates it.

use coordinator::schedule::ScheduleConfig;
use launch::config::ExperimentConfig;
use launch::experiment::InProcess;
use protocol::{Endpoint, Message};

/// Per phase lane the learned tables, the test points and the training steps of `cfg`, and
/// the number of messages between agents, with or without step plans.
fn run(cfg: &ExperimentConfig, step_plans: bool) -> (Vec<Vec<Vec<f64>>>, String, u64, u64) {
    let starts = launch::experiment::starts(cfg).expect("starts");
    let mut ip = InProcess::new(cfg, cfg.schedule.clone(), starts).expect("in-process experiment");
    if !step_plans {
        ip.env.stop_planning_steps();
    }
    let mut between_agents = 0u64;
    while ip
        .run_next_phase_with(|e| {
            if matches!(e.to, Endpoint::Agent(_)) && matches!(e.msg, Message::Factors(_) | Message::Assignment(_)) {
                between_agents += 1;
            }
            true
        })
        .expect("phase")
        .is_some()
    {}
    let points = format!("{:?}", ip.schedule.results());
    (ip.tables(), points, ip.training_steps(), between_agents)
}

fn config(predators: u8, prey: u8, side: u16, runs: u16, episodes: u64) -> ExperimentConfig {
    let mut cfg = ExperimentConfig { method: "scq".into(), seed: 7, ..ExperimentConfig::default() };
    cfg.world.predators = predators;
    cfg.world.prey = prey;
    cfg.world.width = side;
    cfg.world.height = side;
    cfg.starts.count = 6;
    cfg.schedule = ScheduleConfig {
        runs,
        episodes,
        test_interval: episodes / 2,
        test_repeats: 1,
        final_window: 1,
        train_max_steps: 100,
        test_max_steps: 60,
        ..ScheduleConfig::default()
    };
    cfg
}

fn same_bits_fewer_messages(cfg: &ExperimentConfig, name: &str) {
    let (tables, points, steps, chain) = run(cfg, false);
    let (step_tables, step_points, step_steps, graph) = run(cfg, true);
    println!("{name}: {steps} training steps; VE messages between agents: {chain} planned once, {graph} per step");
    assert!(steps > 1_000, "{name}: only {steps} training steps");
    assert_eq!(steps, step_steps, "{name}: training steps");
    assert_eq!(points, step_points, "{name}: test points");
    // Bit for bit: compare the bits, not the values (a NaN would equal nothing).
    let bits = |t: &Vec<Vec<Vec<f64>>>| -> Vec<u64> { t.iter().flatten().flatten().map(|v| v.to_bits()).collect() };
    assert!(bits(&tables) == bits(&step_tables), "{name}: the learned tables differ");
    assert!(graph < chain, "{name}: {graph} messages per step's graph against {chain} planned once");
}

#[test]
fn step_plans_give_the_same_bits_with_fewer_messages() {
    // 8 predators and 2 prey on 16×16, seeing within 4, pair rules naming the partner by its
    // cell: every pair may coordinate somewhere, so the plan made once is a chain through all.
    let mut many = config(8, 2, 16, 2, 60);
    many.world.view_radius = Some(4);
    many.rules.partners = agent::generators::Partners::Place;
    same_bits_fewer_messages(&many, "8 predators");
    // 3 predators on the paper's grid, ties broken at random (the streams must be drawn in the
    // same order however the payoffs travel).
    let mut three = config(3, 1, 10, 2, 150);
    three.learning.ties = agent::learner::Ties::Random;
    same_bits_fewer_messages(&three, "3 predators, random ties");
}
