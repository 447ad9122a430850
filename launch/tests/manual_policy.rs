//! The manual policy (§7) is never penalised and always captures, for 2, 3 and 4 predators.

use agent::manual::manual_joint_action;
use env_server::PredatorPrey;
use protocol::{Action, WorldConfig};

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
