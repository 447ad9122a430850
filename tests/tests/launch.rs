//! `scq launch`: every agent its own process over iceoryx2 — the same bits as `scq train`,
//! per-process logs, a crashed process stops the run, two runs at once do not cross.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use scq_tests::{alive, run_ok, scq, scratch, Spawned, SHORT_PROTOCOL};

/// A cap on training episodes: untrained independent and MDP learners wander for thousands of
/// steps an episode (6.4 M steps for 2 × 400 IL episodes uncapped), which made these tests most
/// of CI's time without testing more. Capped episodes are a path of their own to compare.
const TRAINING_CAP: [&str; 2] = ["--set", "schedule.train_max_steps=200"];

/// Runs `train` and `launch` with the same flags and compares the policy files and the curve
/// byte for byte.
fn same_as_train(name: &str, method: &str, predators: &str, episodes: &str, runs: usize) {
    same_as_train_with(name, method, predators, episodes, runs, &[]);
}

/// [`same_as_train`] with more flags.
fn same_as_train_with(name: &str, method: &str, predators: &str, episodes: &str, runs: usize, more: &[&str]) {
    let dir = scratch(name);
    let mut flags =
        vec!["--method", method, "--predators", predators, "--episodes", episodes, "--seed", "11", "--quiet"];
    flags.extend(SHORT_PROTOCOL);
    flags.extend(TRAINING_CAP);
    flags.extend(more);
    let runs = runs.to_string();
    let mut results = Vec::new();
    for command in ["train", "launch"] {
        let out = dir.join(command);
        let mut args = vec![command, "--runs", &runs, "--out", out.to_str().unwrap()];
        args.extend(&flags);
        run_ok(&args);
        let mut files = vec![std::fs::read(out.join("curve.csv")).unwrap()];
        for r in 0..runs.parse().unwrap() {
            files.push(std::fs::read(out.join(format!("policy-{r}.bin"))).unwrap());
        }
        results.push(files);
    }
    assert_eq!(results[0].len(), results[1].len());
    for (k, (a, b)) in results[0].iter().zip(&results[1]).enumerate() {
        assert!(a == b, "{method} with {predators} predators: file {k} differs between train and launch");
    }
}

#[test]
fn launch_equals_train_for_every_method_with_two_predators() {
    for method in ["scq", "il", "mdp", "hybrid", "dvf", "manual"] {
        same_as_train(&format!("eq2-{method}"), method, "2", "400", 2);
    }
}

#[test]
fn launch_equals_train_with_three_and_four_predators() {
    same_as_train("eq3", "scq", "3", "300", 2);
    same_as_train("eq4", "scq", "4", "200", 1);
    same_as_train("eq4-manual", "manual", "4", "0", 1);
}

#[test]
fn launch_equals_train_with_random_ties() {
    let ties = ["--set", "learning.ties=\"random\""];
    same_as_train_with("eq-ties-scq", "scq", "2", "400", 2, &ties);
    same_as_train_with("eq-ties-mdp", "mdp", "2", "300", 1, &ties);
    same_as_train_with("eq-ties-3", "scq", "3", "200", 1, &ties);
}

#[test]
fn launch_equals_train_with_max_plus() {
    let mp = ["--set", "learning.maximizer=\"max-plus\""];
    same_as_train_with("eq-mp-2", "scq", "2", "300", 2, &mp);
    // The env-server process counts each step's iterations for the agents, as in one process.
    let dir = std::env::temp_dir().join(format!("scq-test-{}-eq-mp-2", std::process::id()));
    let log = std::fs::read_to_string(dir.join("launch/logs/env-server.log")).unwrap();
    assert!(log.contains("counting each step's max-plus iterations"), "{log}");
    // Three predators: every pair coordinates, so the graph is a cycle.
    same_as_train_with("eq-mp-3", "scq", "3", "150", 1, &mp);
    let mp_ties = ["--set", "learning.maximizer=\"max-plus\"", "--set", "learning.ties=\"random\""];
    same_as_train_with("eq-mp-ties", "scq", "2", "200", 1, &mp_ties);
}

#[test]
fn launch_equals_train_with_8_and_16_predator_processes() {
    // 10 and 18 processes on the machine's cores, coordinating by max-plus.
    let small = [
        "--set",
        "learning.maximizer=\"max-plus\"",
        "--set",
        "world.width=8",
        "--set",
        "world.height=8",
        "--set",
        "schedule.train_max_steps=100",
    ];
    same_as_train_with("eq-8", "scq", "8", "20", 1, &small);
    same_as_train_with("eq-16", "scq", "16", "10", 1, &small);
    // VE at 16: its planned table (5^16 a lane) does not fit, but it runs on each step's
    // actual graph, and refuses only a step whose tables would not fit (20×20, 2 starts).
    let ve = [
        "--set",
        "world.width=20",
        "--set",
        "world.height=20",
        "--set",
        "world.view_radius=4",
        "--set",
        "rules.partners=\"place\"",
        "--set",
        "schedule.train_max_steps=100",
        "--set",
        "starts.count=2",
    ];
    same_as_train_with("eq-16-ve", "scq", "16", "10", 1, &ve);
}

#[test]
fn launch_equals_train_with_a_view_radius() {
    let view = ["--set", "world.view_radius=4", "--set", "world.width=12", "--set", "world.height=12"];
    same_as_train_with("eq-view-3", "scq", "3", "150", 1, &view);
    same_as_train_with("eq-view-il", "il", "2", "200", 1, &view);
    // Independent learners that see the nearest other predator, whichever it is.
    let nearest = [&view[..], &["--set", "rules.il_state=\"nearest\"", "--set", "world.prey=2"]].concat();
    same_as_train_with("eq-view-il-nearest", "il", "4", "60", 1, &nearest);
}

#[test]
fn launch_equals_train_with_several_prey() {
    let prey = ["--set", "world.prey=2", "--set", "world.view_radius=4"];
    same_as_train_with("eq-prey-scq", "scq", "4", "100", 1, &prey);
    same_as_train_with("eq-prey-manual", "manual", "3", "20", 1, &["--set", "world.prey=3"]);
}

#[test]
fn launch_equals_train_with_partners_named_by_place() {
    // Agent 0's pair values serve partners 1–3 (VE), and the edge update keys its errors by
    // member set, not by value (max-plus).
    let place = ["--set", "rules.partners=\"place\""];
    same_as_train_with("eq-place-4", "scq", "4", "150", 1, &place);
    let edge = [
        "--set",
        "rules.partners=\"place\"",
        "--set",
        "learning.update=\"edge\"",
        "--set",
        "learning.maximizer=\"max-plus\"",
    ];
    same_as_train_with("eq-place-edge-3", "scq", "3", "150", 1, &edge);
}

#[test]
fn launch_equals_train_with_the_2006_updates() {
    // Three predators: agent 0 has two neighbours, so |Γ(0)| = 2 travels in the contributions.
    same_as_train_with("eq-agent-3", "scq", "3", "150", 1, &["--set", "learning.update=\"agent\""]);
    let edge = ["--set", "learning.update=\"edge\"", "--set", "learning.maximizer=\"max-plus\""];
    same_as_train_with("eq-edge-3", "scq", "3", "150", 1, &edge);
}

/// `launch --groups`: the runs split into groups of processes side by side (3 runs in 2 groups
/// of 2 and 1; 5 groups asked for 3 runs give 3) write what `train` writes, byte for byte, with
/// one log per process of every group and nothing of the groups left but their logs.
#[test]
fn launch_in_groups_equals_train() {
    let dir = scratch("groups");
    for (method, groups, made) in [("scq", "2", 2), ("il", "5", 3)] {
        let mut flags = vec!["--method", method, "--runs", "3", "--episodes", "200", "--seed", "13", "--quiet"];
        flags.extend(SHORT_PROTOCOL);
        flags.extend(TRAINING_CAP);
        // Untrained test episodes of independent learners run to the cap: a short one.
        flags.extend(["--set", "schedule.test_max_steps=200"]);
        let train = dir.join(format!("{method}-train"));
        let launched = dir.join(format!("{method}-launch"));
        run_ok(&[&["train", "--out", train.to_str().unwrap()][..], &flags].concat());
        let said = run_ok(&[&["launch", "--groups", groups, "--out", launched.to_str().unwrap()][..], &flags].concat());
        assert!(said.contains(&format!("{} processes", 4 * made)), "{method}: {said}");
        for f in ["curve.csv", "policy-0.bin", "policy-1.bin", "policy-2.bin"] {
            assert!(
                std::fs::read(train.join(f)).unwrap() == std::fs::read(launched.join(f)).unwrap(),
                "{method} in {groups} groups: {f} differs from train's"
            );
        }
        let (a, b) = (scq_tests::json(&train.join("summary.json")), scq_tests::json(&launched.join("summary.json")));
        for k in ["final_per_run", "capped_test_episodes", "training_steps", "q_values"] {
            assert_eq!(a[k], b[k], "{method}: {k}");
        }
        for g in 1..=made {
            for name in ["coordinator", "env-server", "agent-0", "agent-1"] {
                let log = launched.join(format!("logs/group-{g}/{name}.log"));
                assert!(log.is_file(), "{} is missing", log.display());
            }
        }
        assert!(!launched.join("groups").exists(), "the groups' folders are removed once the outputs are written");
    }
    let r = scq_tests::run(&["launch", "--groups", "0", "--runs", "2", "--out", dir.join("none").to_str().unwrap()]);
    assert!(!r.status.success() && String::from_utf8_lossy(&r.stderr).contains("--groups 0"));
    let r = scq_tests::run(&["train", "--groups", "2", "--runs", "2", "--out", dir.join("none").to_str().unwrap()]);
    assert!(!r.status.success() && String::from_utf8_lossy(&r.stderr).contains("--groups is for launch"));
}

fn log_field(log: &Path, needle: &str) -> Option<String> {
    let text = std::fs::read_to_string(log).ok()?;
    let line = text.lines().find(|l| l.contains(needle))?;
    let rest = &line[line.find(needle)? + needle.len()..];
    Some(rest.split(|c: char| c.is_whitespace()).next()?.trim_matches('"').to_string())
}

#[test]
fn every_process_logs_what_it_did() {
    let dir = scratch("logs");
    run_ok(&[
        "launch",
        "--runs",
        "1",
        "--episodes",
        "300",
        "--quiet",
        "--set",
        "starts.count=5",
        "--set",
        "ipc.step_timeout_ms=20000",
        "--out",
        dir.to_str().unwrap(),
    ]);
    for (name, words) in [
        ("coordinator", &["coordinator started", "hello", "test point", "results written", "shutdown"][..]),
        // `scq bench --ipc` reads the rounds of the training phases off "phase done".
        ("env-server", &["env-server started", "phase done", " kind=\"train\"", " rounds=", "shutdown"][..]),
        ("agent-0", &["agent started", "rules=31695", "phase", "learned tables sent", "shutdown"][..]),
        ("agent-1", &["agent started", "rules=495", "phase", "shutdown"][..]),
    ] {
        let log = std::fs::read_to_string(dir.join("logs").join(format!("{name}.log"))).unwrap();
        for w in words {
            assert!(log.contains(w), "{name}.log lacks `{w}`:\n{log}");
        }
    }
}

#[test]
fn killing_an_agent_stops_the_run_and_names_it() {
    let dir = scratch("kill");
    let mut child = Spawned::new(
        Command::new(scq())
            .args(["launch", "--runs", "2", "--episodes", "1000000", "--quiet", "--out", dir.to_str().unwrap()])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped()),
    );
    let coordinator_log = dir.join("logs/coordinator.log");
    let start = Instant::now();
    let mut pids = Vec::new();
    while pids.len() < 3 && start.elapsed() < Duration::from_secs(60) {
        std::thread::sleep(Duration::from_millis(100));
        pids = ["env-server", "agent-0", "agent-1"]
            .iter()
            .filter_map(|n| log_field(&coordinator_log, &format!("from={n} pid=")))
            .filter_map(|p| p.parse::<u32>().ok())
            .collect();
    }
    assert_eq!(pids.len(), 3, "the processes did not start");
    let coordinator_pid: u32 = std::fs::read_to_string(&coordinator_log)
        .ok()
        .and_then(|_| {
            let out =
                Command::new("pgrep").args(["-f", &format!("{}/run/coordinator.json", dir.display())]).output().ok()?;
            String::from_utf8_lossy(&out.stdout).split_whitespace().next()?.parse().ok()
        })
        .unwrap_or(0);
    let run_id = log_field(&coordinator_log, "run_id=").unwrap();
    std::thread::sleep(Duration::from_millis(500));
    let victim = pids[2];
    Command::new("kill").args(["-9", &victim.to_string()]).status().unwrap();
    let killed = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(killed.elapsed() < Duration::from_secs(10), "scq launch did not stop after agent-1 was killed");
        std::thread::sleep(Duration::from_millis(20));
    };
    let took = killed.elapsed();
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!status.success());
    assert!(stderr.contains("agent-1"), "the error does not name agent-1: {stderr}");
    assert!(took < Duration::from_secs(5), "took {took:?}");
    for pid in pids.iter().chain(std::iter::once(&coordinator_pid)).filter(|&&p| p != 0) {
        assert!(!alive(*pid), "process {pid} of the run is still alive");
    }
    // No iceoryx2 file of the run is left.
    let hex = u64::from_str_radix(run_id.trim_start_matches("0x"), 16).unwrap();
    let prefix = format!("scq{:012x}_", hex & 0xFFFF_FFFF_FFFF);
    let left: Vec<String> = std::fs::read_dir("/dev/shm")
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(&prefix))
        .collect();
    assert!(left.is_empty(), "files of the run left in /dev/shm: {left:?}");
}

#[test]
fn two_launches_at_once_do_not_cross() {
    let dir = scratch("concurrent");
    // The same experiment for `launch` (both at once) and for `train` (alone).
    let experiment = |seed| ["--runs", "2", "--episodes", "600", "--seed", seed, "--quiet", "--set", "starts.count=10"];
    let spawn = |name: &str, seed: &'static str| {
        Spawned::new(
            Command::new(scq())
                .arg("launch")
                .args(experiment(seed))
                .args(["--set", "ipc.step_timeout_ms=20000"])
                .arg("--out")
                .arg(dir.join(name))
                .stdout(Stdio::null())
                .stderr(Stdio::piped()),
        )
    };
    let a = spawn("a", "1");
    let b = spawn("b", "2");
    for (c, name) in [(a, "a"), (b, "b")] {
        let out = c.wait_with_output().unwrap();
        assert!(out.status.success(), "launch {name} failed: {}", String::from_utf8_lossy(&out.stderr));
    }
    for (name, seed) in [("a", "1"), ("b", "2")] {
        let alone = dir.join(format!("{name}-alone"));
        run_ok(&[&["train"][..], &experiment(seed), &["--out", alone.to_str().unwrap()]].concat());
        for f in ["curve.csv", "policy-0.bin", "policy-1.bin"] {
            assert_eq!(
                std::fs::read(dir.join(name).join(f)).unwrap(),
                std::fs::read(alone.join(f)).unwrap(),
                "{name}/{f}"
            );
        }
    }
}

#[test]
fn agent_processes_allocate_nothing_per_training_step() {
    for method in ["scq", "mdp", "il"] {
        let dir = scratch(&format!("alloc-{method}"));
        run_ok(&[
            "launch",
            "--method",
            method,
            "--runs",
            "2",
            "--episodes",
            "600",
            "--quiet",
            "--set",
            "schedule.test_interval=100",
            "--set",
            "schedule.test_repeats=1",
            "--set",
            "schedule.train_max_steps=200",
            "--set",
            "starts.count=2",
            // Phases end at checkpoints: six of them (a test point and training each), the
            // last three counted.
            "--checkpoint-every",
            "100",
            "--out",
            dir.to_str().unwrap(),
        ]);
        for agent in ["agent-0", "agent-1"] {
            let log = dir.join("logs").join(format!("{agent}.log"));
            let field = |name: &str| -> u64 {
                log_field(&log, name).and_then(|v| v.parse().ok()).unwrap_or_else(|| panic!("{agent}.log lacks {name}"))
            };
            let (steps, allocations) = (field("steady_steps="), field("steady_allocations="));
            assert!(steps > 1_000, "{method} {agent}: only {steps} steps counted");
            // The count is live: starting up (rules, topology, logs) allocates.
            assert!(field(" allocations=") > 1_000, "{method} {agent}: the allocation counter is not installed");
            // A phase's own bookkeeping allocates a little; none may come per step. (iceoryx2
            // 0.10 allocates once per loaned sample and when listing nodes for the liveness
            // check; the agent counts those apart and logs them.)
            assert!(field("steady_iceoryx2_allocations=") > 0, "{method} {agent}: iceoryx2's allocations not counted");
            assert!(
                (allocations as f64) < 0.01 * steps as f64,
                "{method} {agent}: {allocations} heap allocations in {steps} training steps"
            );
        }
    }
}
