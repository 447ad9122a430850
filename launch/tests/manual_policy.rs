//! The manual policy (§7) is never penalised and always captures, for 2, 3 and 4 predators,
//! and with several prey up to 16 predators.

use agent::manual::manual_joint_action;
use env_server::PredatorPrey;
use world::{Action, WorldConfig};

#[test]
fn manual_policy_is_never_penalised_and_always_captures() {
    for predators in [2u8, 3, 4] {
        let cfg = WorldConfig { predators, ..WorldConfig::default() };
        let n = predators as usize;
        let mut world = PredatorPrey::new(&cfg, 11 + predators as u64);
        let mut total_steps = 0u64;
        for episode in 0..2_000 {
            world.reset_random();
            let mut steps = 0;
            loop {
                let joint = manual_joint_action(&world.observe(0), cfg.grid());
                // Every predator computes the same joint action from its own observation.
                for i in 1..n {
                    assert_eq!(manual_joint_action(&world.observe(i), cfg.grid())[..n], joint[..n]);
                }
                let acts: Vec<Action> = joint[..n].to_vec();
                let out = world.step(&acts);
                steps += 1;
                assert!(!out.penalised, "{predators} predators, episode {episode}: penalised at step {steps}");
                for r in &out.rewards[..n] {
                    assert!(*r == cfg.step_reward || *r == cfg.capture_reward, "reward {r}");
                }
                if out.done {
                    assert!(out.captured);
                    break;
                }
                assert!(steps < 1_000, "{predators} predators, episode {episode}: no capture in 1,000 steps");
            }
            total_steps += steps;
        }
        let mean = total_steps as f64 / 2_000.0;
        assert!(mean < 25.0, "{predators} predators: mean capture time {mean}");
    }
}

/// With several prey the predators split into hunting groups: never penalised, every prey
/// captured, and every predator computes the same joint action, up to 16 predators and 4 prey.
#[test]
fn manual_policy_hunts_several_prey_without_a_penalty() {
    for (predators, prey, side, episodes) in
        [(2u8, 2u8, 10u16, 500u32), (3, 2, 10, 500), (4, 2, 10, 500), (6, 3, 12, 300), (16, 4, 20, 60)]
    {
        let cfg = WorldConfig { predators, prey, width: side, height: side, ..WorldConfig::default() };
        let n = predators as usize;
        let mut world = PredatorPrey::new(&cfg, 5 + predators as u64);
        let mut total_steps = 0u64;
        let mut captures = 0u32;
        for episode in 0..episodes {
            world.reset_random();
            assert_eq!(world.prey().len(), prey as usize);
            let mut steps = 0;
            loop {
                let joint = manual_joint_action(&world.observe(0), cfg.grid());
                for i in 1..n {
                    assert_eq!(manual_joint_action(&world.observe(i), cfg.grid())[..n], joint[..n]);
                }
                let left = world.prey().len();
                let out = world.step(&joint[..n]);
                steps += 1;
                let what = format!("{predators} predators, {prey} prey, episode {episode}, step {steps}");
                assert!(!out.penalised, "{what}: penalised");
                if out.captured {
                    captures += 1;
                    // A capture takes a prey off the grid, but the last one stays under its captor.
                    assert!(out.done || world.prey().len() < left, "{what}: the captured prey is still there");
                }
                if out.done {
                    assert!(out.captured, "{what}: ended without a capture");
                    break;
                }
                assert!(steps < 2_000, "{what}: not every prey captured in 2,000 steps");
            }
            total_steps += steps;
        }
        // Every episode ends with a capture step, and with several prey there are more.
        assert!(captures > episodes, "{predators} predators, {prey} prey: {captures} captures");
        let mean = total_steps as f64 / episodes as f64;
        eprintln!("{predators} predators, {prey} prey on {side}x{side}: mean capture time {mean:.1}");
        assert!(mean < 100.0, "{predators} predators, {prey} prey: mean capture time {mean}");
    }
}
