//! Micro-benchmarks of the agent's hot path: conditioning the paper's SCQ rules on a state,
//! and eliminating one agent from its payoff functions. End-to-end throughput is `scq bench`.

use criterion::{criterion_group, criterion_main, Criterion};
use std::hint::black_box;

use agent::generators::{paper_rules, Method, RuleConfig};
use agent::rules::{CompiledRules, ConditionScratch, NO_BUCKET};
use agent::ve::{eliminate, LowestAction};
use protocol::FactorBatch;
use world::{Observation, Offset, WorldConfig};

fn scq_rules(me: u8) -> CompiledRules {
    let world = WorldConfig::default();
    let set = paper_rules(Method::Scq, &world, &RuleConfig::default(), me).expect("paper rules");
    CompiledRules::compile(me, &set, &[5, 5], &world.view()).expect("compiled rules")
}

/// A coordinated state: the prey next to agent 0, agent 1 two cells away.
fn observation(me: u8) -> Observation {
    let mut o = Observation::with_prey(me, 2, Offset { dx: 1, dy: 0 });
    o.others[1 - me as usize] = Offset { dx: 1, dy: 1 };
    o
}

fn conditioning(c: &mut Criterion) {
    let world = WorldConfig::default();
    let rules = scq_rules(0);
    let features = observation(0).features(world.grid(), RuleConfig::default().coordination_radius);
    let mut buckets = vec![NO_BUCKET; rules.patterns()];
    let mut batch = FactorBatch::default();
    let mut scratch = ConditionScratch::default();
    c.bench_function("match and condition agent 0's SCQ rules", |b| {
        b.iter(|| {
            rules.matching(black_box(&features), &mut buckets);
            batch.clear();
            rules.condition_into(&buckets, &rules.initial, &mut batch, &mut scratch);
            black_box(batch.values.len())
        })
    });
}

fn elimination(c: &mut Criterion) {
    let actions = [5u8, 5];
    let own: Vec<f64> = (0..5).map(|a| a as f64 * 0.5).collect();
    let joint: Vec<f64> = (0..25).map(|k| ((k * 7) % 11) as f64).collect();
    let factors: [(&[u8], &[f64]); 2] = [(&[0], &own), (&[0, 1], &joint)];
    let (mut values, mut best) = (Vec::with_capacity(25), Vec::with_capacity(25));
    c.bench_function("eliminate agent 0 from f(a0) + f(a0, a1)", |b| {
        b.iter(|| {
            values.clear();
            best.clear();
            black_box(eliminate(0, &actions, black_box(&factors), &mut values, &mut best, &mut LowestAction))
        })
    });
}

criterion_group!(benches, conditioning, elimination);
criterion_main!(benches);
