//! Every decoder of scq, fed damaged input, answers with a result and never panics: the
//! experiment file, a starts CSV, rule files (JSON and TOML), `scq solve` input, policy files,
//! checkpoints of `train` and of each `launch` process, wire messages and frames of them. Each starts from a
//! valid input and changes, deletes or inserts bytes at random (a cheap fuzzer; `cargo fuzz`
//! needs a nightly toolchain these machines do not have).
//!
//! CI runs `PROPTEST_CASES` cases per decoder (256 by default); `scripts/fuzz` runs many more.
//! A failing case is saved by proptest under `launch/tests/proptest-regressions/` and replayed
//! first from then on, in CI too: commit it with the fix.

use agent::rule_file::{rule_sets, RuleFile};
use agent::solve::Problem;
use coordinator::policy::PolicyFile;
use launch::checkpoint::PartCheckpoint;
use launch::config::ExperimentConfig;
use launch::experiment::InProcess;
use proptest::prelude::*;
use protocol::{codec, Message};
use world::WorldConfig;

/// A damage: (kind, position fraction, byte).
fn damages() -> impl Strategy<Value = Vec<(u8, f64, u8)>> {
    proptest::collection::vec((0u8..4, 0.0f64..1.0, any::<u8>()), 1..6)
}

/// `bytes` with the damages applied: 0 overwrite, 1 delete, 2 insert, 3 truncate.
fn damage(mut bytes: Vec<u8>, how: &[(u8, f64, u8)]) -> Vec<u8> {
    for &(kind, at, b) in how {
        let i = ((at * bytes.len() as f64) as usize).min(bytes.len());
        match kind {
            0 if i < bytes.len() => bytes[i] = b,
            1 if i < bytes.len() => {
                bytes.remove(i);
            }
            2 => bytes.insert(i, b),
            _ => bytes.truncate(i),
        }
    }
    bytes
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

const CONFIG: &str = include_str!("../../experiments/paper.toml");

const STARTS: &str = "prey_x,prey_y,pred0_x,pred0_y,pred1_x,pred1_y\n0,0,3,3,5,5\n9,9,1,2,2,1\n";

const RULES_JSON: &str = r#"{"rules": [
  {"owner": 0, "state": {"prey": [0, -1], "pred1": [1, -1]}, "actions": {"0": "none", "1": "west"}, "value": 75.0},
  {"owner": 1, "state": {"coordinated": false}, "actions": {"1": "north"}, "value": -2.5}
]}"#;

const RULES_TOML: &str = r#"
[[rules]]
owner = 0
state = { prey = [0, -1], pred1 = [1, -1] }
actions = { "0" = "none", "1" = "west" }
value = 75.0
"#;

const PROBLEM: &str = r#"{"agents":[{"actions":2},{"actions":3},{"actions":2}],
  "rules":[{"actions":[[0,1],[2,0]],"value":4},{"actions":[[2,1],[1,2]],"value":5},{"actions":[[0,1],[1,0]],"value":7}],
  "order":[2,1,0]}"#;

/// A real policy file and a real checkpoint of a short run.
fn real_files() -> (Vec<u8>, Vec<u8>, String) {
    use coordinator::schedule::ScheduleConfig;
    let cfg = ExperimentConfig { seed: 2, ..ExperimentConfig::default() };
    let schedule = ScheduleConfig {
        runs: 2,
        episodes: 4,
        test_interval: 2,
        test_repeats: 1,
        final_window: 1,
        ..ScheduleConfig::default()
    };
    let starts = env_server::random_starts(&cfg.world, 2, 1);
    let mut ip = InProcess::new(&cfg, schedule, starts).expect("experiment");
    for _ in 0..2 {
        ip.run_phase().expect("phase");
    }
    let json = cfg.to_json().to_string();
    let ckpt = PartCheckpoint::of(&ip, &json, 1.0).expect("checkpoint").to_bytes().expect("bytes");
    let policy = PolicyFile::new(json.clone(), 0, ip.tables()[0].clone()).to_bytes().expect("policy");
    (policy, ckpt, json)
}

/// A frame as an agent sends one to a peer: contribution tables and the conditional payoff
/// they go with, then δs and an assignment.
fn real_frame() -> (Vec<u8>, Vec<Message>) {
    use protocol::{Assignment, ContributionTables, Deltas, FactorBatch, FactorRound, Factors, Header, NO_ACTION};
    let header = Header::new(7, 1, 3);
    let mut batch = FactorBatch::default();
    batch.clear();
    batch.push(&[1], &[0.5, -1.0, 2.0, 0.0, 3.5]);
    batch.end_lane(0.25);
    let messages = vec![
        Message::ContributionTables(Box::new(ContributionTables { header, from: 0, to: 1, batch: batch.clone() })),
        // With agent 0's strategy riding along: explored action 2, responses to agent 1.
        Message::Factors(Box::new(Factors {
            header,
            from: 0,
            to: 1,
            round: FactorRound::Bundle,
            batch,
            riding: vec![0, 2, 4, 3, 2, 1, 0],
        })),
        Message::Deltas(Deltas { header, from: 1, to: 0, lanes: vec![0.125] }),
        Message::Assignment(Assignment { header, from: 1, to: 0, lanes: vec![[NO_ACTION; world::MAX_AGENTS]] }),
    ];
    let mut frame = Vec::new();
    for m in &messages {
        codec::encode_append(m, &mut frame, "message").expect("encode");
    }
    (frame, messages)
}

proptest! {

    #[test]
    fn experiment_files(how in damages()) {
        let _ = ExperimentConfig::from_toml(&text(&damage(CONFIG.as_bytes().to_vec(), &how)), None, &[]);
    }

    #[test]
    fn starts_csv(how in damages()) {
        let _ = env_server::parse_starts(&text(&damage(STARTS.as_bytes().to_vec(), &how)), "starts.csv", &WorldConfig::default());
    }

    #[test]
    fn rule_files(how in damages()) {
        let w = WorldConfig::default();
        if let Ok(f) = serde_json::from_str::<RuleFile>(&text(&damage(RULES_JSON.as_bytes().to_vec(), &how))) {
            let _ = rule_sets(&f, &w);
        }
        if let Ok(f) = toml::from_str::<RuleFile>(&text(&damage(RULES_TOML.as_bytes().to_vec(), &how))) {
            let _ = rule_sets(&f, &w);
        }
    }

    #[test]
    fn solve_input(how in damages()) {
        if let Ok(p) = serde_json::from_str::<Problem>(&text(&damage(PROBLEM.as_bytes().to_vec(), &how))) {
            let _ = p.solve();
        }
    }

    #[test]
    fn random_bytes_as_a_message(bytes in proptest::collection::vec(any::<u8>(), 0..400)) {
        let _ = codec::decode::<Message>(&bytes, "message");
    }

    #[test]
    fn damaged_message_frames(how in damages()) {
        let (frame, messages) = real_frame();
        let mut whole = std::collections::VecDeque::new();
        codec::decode_frame::<Message>(&frame, "message", &mut whole).expect("the undamaged frame decodes");
        prop_assert_eq!(Vec::from(whole), messages);
        let mut got = std::collections::VecDeque::new();
        let _ = codec::decode_frame::<Message>(&damage(frame, &how), "message", &mut got);
    }
}

/// The sealed files are built once (a short real run) and damaged many times.
#[test]
fn policy_files_and_checkpoints() {
    let (policy, ckpt, json) = real_files();
    assert!(PolicyFile::from_bytes(&policy).is_ok() && PartCheckpoint::from_bytes(&ckpt, &json).is_ok());
    let cases = std::env::var("PROPTEST_CASES").ok().and_then(|c| c.parse().ok()).unwrap_or(256u32);
    // Failures are saved beside this file (proptest-regressions/) and replayed first.
    let mut runner = proptest::test_runner::TestRunner::new(ProptestConfig {
        cases,
        source_file: Some(file!()),
        ..ProptestConfig::default()
    });
    runner
        .run(&damages(), |how| {
            if let Ok(p) = PolicyFile::from_bytes(&damage(policy.clone(), &how)) {
                let _ = p.check_fits(&[31_695, 495]);
            }
            let _ = PartCheckpoint::from_bytes(&damage(ckpt.clone(), &how), &json);
            // The payloads decode without their seal too (a forged checksum): no panic either.
            let raw = damage(codec::open(&launch::checkpoint::CHECKPOINT_FILE, &ckpt).unwrap().payload.to_vec(), &how);
            let _ = PartCheckpoint::from_payload(&raw);
            let _ = codec::decode::<agent::process::AgentCheckpoint>(&raw, "agent checkpoint");
            let _ = codec::decode::<coordinator::process::CoordinatorCheckpoint>(&raw, "coordinator checkpoint");
            let _ = codec::decode::<Vec<Option<env_server::WorldSnapshot>>>(&raw, "env checkpoint");
            Ok(())
        })
        .unwrap();
}
