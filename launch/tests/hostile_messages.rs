//! Nothing a message contains crashes a node. Real runs of every method are driven in one
//! process; in each trial one message, at a random point of the run, is encoded, has random
//! bytes changed, and is decoded again — as a process would receive a corrupted write. If it
//! no longer decodes, or belongs to another run, it is dropped (what the transport does); if it
//! decodes, it is delivered in place of the original. Each node must then answer with a
//! result — carry on, or an error — and never panic. The run goes on until it ends, stalls or
//! reports the error.

use std::panic::{catch_unwind, AssertUnwindSafe};

use coordinator::schedule::ScheduleConfig;
use launch::config::ExperimentConfig;
use launch::experiment::{run_id, InProcess};
use protocol::{codec, Message};

/// Trials per method.
const TRIALS: usize = 60;

/// Messages of a run that the trials probe (the first ones; early episodes are long).
const PROBED: u64 = 200_000;

/// A small deterministic generator (xorshift64*), so that a failing trial can be replayed.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    fn below(&mut self, n: u64) -> u64 {
        self.next() % n.max(1)
    }
}

/// How a trial ended.
#[derive(Debug, Default)]
struct Tally {
    dropped: u32,
    delivered: u32,
    errors: u32,
    finished: u32,
}

fn experiment(method: &str, order: Option<Vec<u8>>) -> (ExperimentConfig, ScheduleConfig) {
    let cfg = ExperimentConfig { method: method.into(), seed: 11, ..ExperimentConfig::default() };
    let schedule = ScheduleConfig {
        runs: 2,
        episodes: 6,
        test_interval: 3,
        test_repeats: 1,
        final_window: 1,
        elimination_order: order,
        ..ScheduleConfig::default()
    };
    (cfg, schedule)
}

/// Changes 1 to 4 random bytes of the message's encoding; `None` if it no longer decodes or is
/// of another run (the transport drops it).
fn corrupt(msg: &Message, run: u64, rng: &mut Rng) -> Option<Message> {
    let mut bytes = codec::encode(msg, "message").expect("encodes");
    for _ in 0..1 + rng.below(4) {
        let at = rng.below(bytes.len() as u64) as usize;
        bytes[at] = match rng.below(3) {
            0 => bytes[at] ^ (1 << rng.below(8)),
            1 => 0xFF,
            _ => rng.next() as u8,
        };
    }
    let m: Message = codec::decode(&bytes, "message").ok()?;
    m.check(run).ok()?;
    Some(m)
}

/// One trial: message number `victim` of the run is corrupted.
fn trial(method: &str, order: Option<Vec<u8>>, victim: u64, rng: &mut Rng, tally: &mut Tally) {
    let (cfg, schedule) = experiment(method, order);
    let starts = env_server::random_starts(&cfg.world, 3, 1);
    let mut ip = InProcess::new(&cfg, schedule, starts).expect("experiment");
    let run = run_id(&cfg);
    let mut seen = 0u64;
    let mut dropped = false;
    // A corrupted phase length could make a phase very long: bound the deliveries.
    let mut budget = victim + 100_000;
    let outcome = catch_unwind(AssertUnwindSafe(|| loop {
        let phase = ip.run_next_phase_with(|env| {
            seen += 1;
            budget = budget.saturating_sub(1);
            if budget == 0 {
                return false;
            }
            if seen != victim {
                return true;
            }
            match corrupt(&env.msg, run, rng) {
                Some(m) => {
                    env.msg = m;
                    true
                }
                None => {
                    dropped = true;
                    false
                }
            }
        });
        match phase {
            Ok(Some(_)) if budget > 0 => continue,
            Ok(Some(_)) => return "budget",
            Ok(None) => return "finished",
            Err(_) => return "error",
        }
    }));
    let outcome = outcome.unwrap_or_else(|_| panic!("{method}: a corrupted message {victim} made a node panic"));
    if dropped {
        tally.dropped += 1;
    } else if seen >= victim {
        tally.delivered += 1;
    }
    match outcome {
        "error" => tally.errors += 1,
        "finished" => tally.finished += 1,
        _ => {}
    }
}

/// Messages delivered by a whole uncorrupted run.
fn messages_of_a_run(method: &str, order: Option<Vec<u8>>) -> u64 {
    let (cfg, schedule) = experiment(method, order);
    let starts = env_server::random_starts(&cfg.world, 3, 1);
    let mut ip = InProcess::new(&cfg, schedule, starts).expect("experiment");
    let mut n = 0;
    while ip
        .run_next_phase_with(|_| {
            n += 1;
            true
        })
        .expect("phase")
        .is_some()
    {}
    n
}

/// Phase starts reach the nodes from the schedule directly in one process; over iceoryx2 they
/// are messages like the others. Corrupted ones must not crash the agents or the env-server.
#[test]
fn corrupted_phase_starts_never_crash_a_node() {
    use protocol::{Node, Outbox};
    let mut rng = Rng(0xC0FF_EE00);
    for method in ["scq", "mdp", "il", "manual"] {
        let (cfg, schedule) = experiment(method, None);
        let starts = env_server::random_starts(&cfg.world, 3, 1);
        let run = run_id(&cfg);
        let compiled = launch::experiment::compile_all(&cfg).expect("rules");
        let build =
            || InProcess::part(&cfg, schedule.clone(), starts.clone(), compiled.clone(), 0).expect("experiment");
        let first = Message::PhaseStart(build().schedule.next_phase().expect("a first phase"));
        let mut delivered = 0;
        for _ in 0..300 {
            let Some(mut m) = corrupt(&first, run, &mut rng) else { continue };
            delivered += 1;
            let mut fresh = build();
            let mut out = Outbox::default();
            let r = catch_unwind(AssertUnwindSafe(|| {
                for a in fresh.agents.iter_mut() {
                    let _ = a.on(&mut m, &mut out);
                }
                let _ = fresh.env.on(&mut m, &mut out);
            }));
            assert!(r.is_ok(), "{method}: a corrupted phase start made a node panic: {m:?}");
        }
        assert!(delivered > 50, "{method}: only {delivered} corrupted phase starts decoded");
    }
}

#[test]
fn corrupted_messages_never_crash_a_node() {
    let cases: [(&str, Option<Vec<u8>>); 6] =
        [("scq", None), ("scq", Some(vec![1, 0])), ("il", None), ("mdp", None), ("dvf", None), ("manual", None)];
    let mut rng = Rng(0x5EED_F00D);
    for (method, order) in cases {
        let total = messages_of_a_run(method, order.clone());
        assert!(total > 100, "{method}: a run of {total} messages is too short to probe");
        let mut tally = Tally::default();
        for _ in 0..TRIALS {
            let victim = 1 + rng.below(total.min(PROBED));
            trial(method, order.clone(), victim, &mut rng, &mut tally);
        }
        eprintln!("{method} {order:?}: {total} messages a run, {TRIALS} trials: {tally:?}");
        // The probe reaches both paths: corruptions caught by decoding and ones delivered.
        assert!(tally.dropped > 0 && tally.delivered > 0, "{method}: {tally:?}");
    }
}
