//! The bits do not change: for fixed seeds and configurations, `scq train` writes exactly the
//! curve, policy files and capture times that the engine wrote before the data-plane rewrite
//! (recorded in `tests/golden/bits.txt` from the main of 2026-12-13). Policy files are compared by
//! the values they hold (every value's bits), so that their container format (magic, checksum)
//! and the configuration they embed may grow while the learned values may not.
//!
//! Deliberate changes so far: on 2026-12-15 `mdp` began to explore jointly by default (§3.1 of
//! the paper); its recorded bits are those recorded before for `mdp` with
//! `learning.exploration = "joint"`, and the per-agent case keeps the old default's bits.
//!
//! A deliberate change of results (a documented bug fix) regenerates the file with
//! `SCQ_BLESS=1 cargo test --profile test-release -p scq-tests --test bits` and says why in its commit.

use std::fmt::Write as _;

use scq_tests::{json, run_ok, scratch, workspace};

/// The configurations under regression: every method, 3 and 4 predators, joint exploration, an
/// elimination order that needs the pre-round and the separate learning rounds, and `--threads`.
/// (case, runs, training episodes, flags). The cases before the training step cap existed run
/// without it (`schedule.train_max_steps = 0`), so their bits are still those of 2026-12-13; the
/// `-capped` cases run with the default cap.
const CASES: &[(&str, &str, &str, &[&str])] = &[
    ("scq", "3", "600", &["--method", "scq"]),
    ("scq-everywhere", "3", "600", &["--method", "scq", "--set", "rules.individual_rules=\"everywhere\""]),
    ("il", "3", "600", &["--method", "il"]),
    ("mdp", "3", "600", &["--method", "mdp"]),
    ("mdp-per-agent", "3", "600", &["--method", "mdp", "--set", "learning.exploration=\"per_agent\""]),
    ("hybrid", "3", "600", &["--method", "hybrid"]),
    ("dvf", "3", "600", &["--method", "dvf"]),
    ("manual", "3", "600", &["--method", "manual"]),
    ("scq-order-10", "3", "600", &["--method", "scq", "--set", "schedule.elimination_order=[1,0]"]),
    ("scq-3", "1", "600", &["--method", "scq", "--predators", "3"]),
    ("scq-4", "1", "200", &["--method", "scq", "--predators", "4"]),
    (
        "scq-3-order",
        "1",
        "400",
        &["--method", "scq", "--predators", "3", "--set", "schedule.elimination_order=[2,0,1]"],
    ),
    ("scq-capped", "3", "600", &["--method", "scq", "--set", "schedule.train_max_steps=1000"]),
    ("il-capped", "3", "600", &["--method", "il", "--set", "schedule.train_max_steps=1000"]),
    ("scq-random-ties", "3", "600", &["--method", "scq", "--set", "learning.ties=\"random\""]),
    ("mdp-random-ties", "3", "600", &["--method", "mdp", "--set", "learning.ties=\"random\""]),
    // Recorded on 2026-12-18 (max-plus's bits checked equal to the build before pair reaches).
    (
        "scq-3-max-plus",
        "1",
        "300",
        &["--method", "scq", "--predators", "3", "--set", "learning.maximizer=\"max-plus\""],
    ),
    (
        "scq-4-place-view-max-plus",
        "1",
        "200",
        &[
            "--method",
            "scq",
            "--predators",
            "4",
            "--set",
            "rules.partners=\"place\"",
            "--set",
            "world.view_radius=4",
            "--set",
            "world.prey=2",
            "--set",
            "learning.maximizer=\"max-plus\"",
        ],
    ),
    ("scq-4-place", "1", "200", &["--method", "scq", "--predators", "4", "--set", "rules.partners=\"place\""]),
];

/// FNV-1a, 64 bit: enough to tell two files apart, no dependency.
fn fnv(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| (h ^ b as u64).wrapping_mul(0x0100_0000_01b3))
}

/// What a policy file holds, independent of its container format and of configuration keys
/// added later: the run and every table's values as IEEE bits.
fn policy_bits(path: &std::path::Path) -> Vec<u8> {
    let p = coordinator::policy::PolicyFile::load(path).unwrap();
    let mut bytes = p.run.to_le_bytes().to_vec();
    for t in &p.tables {
        bytes.extend_from_slice(&(t.len() as u64).to_le_bytes());
        for v in t {
            bytes.extend_from_slice(&v.to_bits().to_le_bytes());
        }
    }
    bytes
}

/// One line per output file of a case: `case file hash`, plus the capture times as written.
fn record(case: &str, runs: &str, episodes: &str, flags: &[&str], threads: Option<&str>) -> String {
    let dir = scratch(&format!("bits-{case}-{}", threads.unwrap_or("d")));
    let out = dir.to_str().unwrap();
    let mut args = vec![
        "train",
        "--out",
        out,
        "--quiet",
        "--seed",
        "5",
        "--runs",
        runs,
        "--episodes",
        episodes,
        "--set",
        "starts.count=10",
        "--set",
        "schedule.test_interval=200",
        "--set",
        "schedule.test_repeats=2",
        "--set",
        "schedule.final_window=2",
        "--set",
        "schedule.train_max_steps=0",
    ];
    args.extend_from_slice(flags);
    if let Some(t) = threads {
        args.extend_from_slice(&["--threads", t]);
    }
    run_ok(&args);
    let mut lines = String::new();
    let mut names: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n == "curve.csv" || (n.starts_with("policy-") && n.ends_with(".bin")))
        .collect();
    names.sort();
    for n in &names {
        let bytes = if n.ends_with(".bin") { policy_bits(&dir.join(n)) } else { std::fs::read(dir.join(n)).unwrap() };
        writeln!(lines, "{case} {n} {:016x}", fnv(&bytes)).unwrap();
    }
    let s = json(&dir.join("summary.json"));
    for key in
        ["final_capture_time_mean", "final_capture_time_sd", "final_per_run", "capped_test_episodes", "training_steps"]
    {
        writeln!(lines, "{case} {key} {}", s[key]).unwrap();
    }
    let _ = std::fs::remove_dir_all(&dir);
    lines
}

#[test]
fn train_writes_the_recorded_bits() {
    let golden_path = workspace().join("tests/golden/bits.txt");
    let got: String =
        CASES.iter().map(|(case, runs, episodes, flags)| record(case, runs, episodes, flags, None)).collect();
    if std::env::var_os("SCQ_BLESS").is_some() {
        std::fs::create_dir_all(golden_path.parent().unwrap()).unwrap();
        std::fs::write(&golden_path, &got).unwrap();
        return;
    }
    let want = std::fs::read_to_string(&golden_path).expect("tests/golden/bits.txt is missing");
    let diff: Vec<String> = want
        .lines()
        .zip(got.lines())
        .filter(|(w, g)| w != g)
        .map(|(w, g)| format!("  recorded: {w}\n  now:      {g}"))
        .collect();
    assert!(diff.is_empty() && want.lines().count() == got.lines().count(), "the bits changed:\n{}", diff.join("\n"));
}

#[test]
fn any_thread_count_gives_the_same_bits() {
    for &(case, runs, episodes, flags) in
        CASES.iter().filter(|c| ["scq", "mdp", "dvf", "scq-random-ties"].contains(&c.0))
    {
        let one = record(case, runs, episodes, flags, Some("1"));
        for threads in ["2", "3"] {
            assert_eq!(record(case, runs, episodes, flags, Some(threads)), one, "{case} with {threads} threads");
        }
    }
}
