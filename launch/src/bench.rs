//! `scq bench`: single-thread training throughput per method, next to hand-written tabular
//! Q-learning baselines measured in the same run (the ratio is what to read: these machines are
//! shared and noisy).

use std::time::Instant;

use anyhow::{anyhow, Result};
use coordinator::schedule::ScheduleConfig;
use env_server::PredatorPrey;
use protocol::{Action, Grid, PhaseKind, WorldConfig, NUM_ACTIONS};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::config::ExperimentConfig;
use crate::experiment::InProcess;

/// One measurement.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Throughput {
    /// What was measured.
    pub name: String,
    /// Lanes (runs) per message.
    pub lanes: u16,
    /// Training steps (summed over lanes).
    pub steps: u64,
    /// Seconds spent in training phases.
    pub seconds: f64,
    /// Steps per second.
    pub steps_per_second: f64,
}

/// Training throughput of `method` through the agent state machines (in-process driver).
pub fn engine_throughput(method: &str, episodes: u64, runs: u16) -> Result<Throughput> {
    let cfg = ExperimentConfig { method: method.into(), ..ExperimentConfig::default() };
    let schedule =
        ScheduleConfig { runs, episodes, test_interval: episodes, test_repeats: 1, ..ScheduleConfig::default() };
    let starts = env_server::random_starts(&cfg.world, 1, 1);
    let mut ip = InProcess::new(&cfg, schedule, starts)?;
    let mut seconds = 0.0;
    loop {
        let t = Instant::now();
        let Some(kind) = ip.run_next_phase()? else { break };
        if matches!(kind, PhaseKind::Train { .. }) {
            seconds += t.elapsed().as_secs_f64();
        }
    }
    let steps = ip.training_steps();
    Ok(Throughput { name: method.into(), lanes: runs, steps, seconds, steps_per_second: steps as f64 / seconds })
}

/// Hand-written tabular Q-learning on the same world, without rules, messages or lanes:
/// `joint` = one table over (state, joint action) (MDP learners), else one table per agent
/// over (state, own action) (independent learners).
pub fn table_baseline(joint: bool, episodes: u64, seed: u64) -> Throughput {
    let world = WorldConfig::default();
    let grid: Grid = world.grid();
    let cells = grid.cells();
    let states = cells * cells;
    let (alpha, gamma, eps) = (0.3, 0.9, 0.2);
    let width = if joint { NUM_ACTIONS * NUM_ACTIONS } else { NUM_ACTIONS };
    let tables = if joint { 1 } else { 2 };
    let mut q = vec![vec![75.0f64; states * width]; tables];
    let mut w = PredatorPrey::new(&world, seed);
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xBA5E);
    let state_of = |w: &PredatorPrey, i: usize| {
        let o = w.observe(i);
        grid.offset_index(o.prey) as usize * cells + grid.offset_index(o.others[1 - i]) as usize
    };
    let argmax = |row: &[f64]| {
        let mut b = 0;
        for (k, v) in row.iter().enumerate() {
            if *v > row[b] {
                b = k;
            }
        }
        b
    };
    let t = Instant::now();
    let mut steps = 0u64;
    for _ in 0..episodes {
        w.reset_random();
        loop {
            let s = [state_of(&w, 0), state_of(&w, 1)];
            let mut acts = [0usize; 2];
            if joint {
                let a = argmax(&q[0][s[0] * width..(s[0] + 1) * width]);
                acts = [a / NUM_ACTIONS, a % NUM_ACTIONS];
                for act in acts.iter_mut() {
                    if rng.random_bool(eps) {
                        *act = rng.random_range(0..NUM_ACTIONS);
                    }
                }
            } else {
                for i in 0..2 {
                    acts[i] = argmax(&q[i][s[i] * width..(s[i] + 1) * width]);
                    if rng.random_bool(eps) {
                        acts[i] = rng.random_range(0..NUM_ACTIONS);
                    }
                }
            }
            let out = w.step(&[Action::ALL[acts[0]], Action::ALL[acts[1]]]);
            steps += 1;
            let s2 = [state_of(&w, 0), state_of(&w, 1)];
            if joint {
                let r = out.rewards[0] + out.rewards[1];
                let next = if out.done {
                    0.0
                } else {
                    q[0][s2[0] * width..(s2[0] + 1) * width].iter().cloned().fold(f64::MIN, f64::max)
                };
                let e = &mut q[0][s[0] * width + acts[0] * NUM_ACTIONS + acts[1]];
                *e += alpha * (r + gamma * next - *e);
            } else {
                for i in 0..2 {
                    let next = if out.done {
                        0.0
                    } else {
                        q[i][s2[i] * width..(s2[i] + 1) * width].iter().cloned().fold(f64::MIN, f64::max)
                    };
                    let e = &mut q[i][s[i] * width + acts[i]];
                    *e += alpha * (out.rewards[i] + gamma * next - *e);
                }
            }
            if out.done {
                break;
            }
        }
    }
    let seconds = t.elapsed().as_secs_f64();
    let name = if joint { "table-mdp (hand-written)" } else { "table-il (hand-written)" };
    Throughput { name: name.into(), lanes: 1, steps, seconds, steps_per_second: steps as f64 / seconds }
}

/// `scq bench`.
pub fn bench(methods: &[String], episodes: u64, runs: u16, full: bool) -> Result<()> {
    let mut rows = Vec::new();
    for m in methods {
        agent::generators::Method::parse(m).ok_or_else(|| anyhow!("unknown method `{m}`"))?;
        for lanes in [1, runs] {
            let per_lane = (episodes / lanes as u64).max(1);
            rows.push(engine_throughput(m, per_lane, lanes)?);
        }
    }
    rows.push(table_baseline(true, episodes, 7));
    rows.push(table_baseline(false, episodes, 7));
    println!("{:<28} {:>6} {:>12} {:>9} {:>14}", "method", "lanes", "steps", "seconds", "M steps/s");
    for r in &rows {
        println!("{:<28} {:>6} {:>12} {:>9.3} {:>14.2}", r.name, r.lanes, r.steps, r.seconds, r.steps_per_second / 1e6);
    }
    if full {
        let cfg = ExperimentConfig {
            schedule: ScheduleConfig { runs: 1, ..ScheduleConfig::default() },
            ..ExperimentConfig::default()
        };
        let starts = crate::experiment::starts(&cfg)?;
        let t = Instant::now();
        let mut ip = InProcess::new(&cfg, cfg.schedule.clone(), starts)?;
        ip.run(|_| {})?;
        println!(
            "full SCQ protocol run (500,000 episodes, 1,001 test points, 1 run): {:.2} s",
            t.elapsed().as_secs_f64()
        );
    }
    Ok(())
}
