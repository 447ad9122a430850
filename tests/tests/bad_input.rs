//! Bad input, tried as a new user would: every case must end with exit status 1, an error
//! line that says what was wrong (the expected words), no panic, no abort, no hang, and a
//! message of bounded length. One table, grouped by class; the counts go into the notes.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use scq_tests::{run_ok, scq, scratch, Spawned};

/// Runs `scq` with `args` (at most 60 s) and checks the refusal.
fn refused(class: &str, args: &[&str], expect: &[&str]) {
    // The binary first: the time limit is for scq, not for building it.
    let bin = scq();
    let started = Instant::now();
    let mut child = Spawned::new(Command::new(bin).args(args).stdout(Stdio::piped()).stderr(Stdio::piped()));
    loop {
        if child.try_wait().unwrap().is_some() {
            break;
        }
        if started.elapsed() > Duration::from_secs(60) {
            let _ = child.kill();
            panic!("{class}: scq {args:?} did not end within 60 s");
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{class}: scq {args:?} exited with {:?}: {stderr}", out.status);
    assert!(!stderr.contains("panicked") && !stderr.contains("RUST_BACKTRACE"), "{class}: a panic: {stderr}");
    assert!(stderr.len() < 4_000, "{class}: {} bytes of error", stderr.len());
    for e in expect {
        assert!(stderr.contains(e), "{class}: scq {args:?}: `{e}` is not in: {stderr}");
    }
}

fn write(dir: &Path, name: &str, bytes: &[u8]) -> String {
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p.to_str().unwrap().to_string()
}

#[test]
fn every_class_of_bad_input_gets_a_clear_error() {
    let dir = scratch("bad-input");
    let out = dir.join("out");
    let out = out.to_str().unwrap();
    let starts = write(&dir, "starts.csv", b"prey_x,prey_y,pred0_x,pred0_y,pred1_x,pred1_y\n0,0,3,3,5,5\n");
    let train = |extra: &[&str]| -> Vec<String> {
        let mut v: Vec<String> = ["train", "--runs", "1", "--episodes", "10", "--quiet", "--out", out]
            .iter()
            .map(|s| s.to_string())
            .collect();
        v.extend(extra.iter().map(|s| s.to_string()));
        v
    };
    let mut tried = 0;
    let mut check = |class: &str, args: Vec<String>, expect: &[&str]| {
        let a: Vec<&str> = args.iter().map(String::as_str).collect();
        refused(class, &a, expect);
        tried += 1;
    };

    // Settings: names the key, once.
    for (set, key) in [
        ("learning.alpha=2", "learning.alpha"),
        ("learning.epsilon=-1", "learning.epsilon"),
        ("world.width=0", "world.width"),
        ("world.width=99999999", "world.width"),
        ("world.predators=0", "world.predators"),
        ("world.predators=300", "world.predators"),
        ("world.prey=0", "world.prey"),
        ("world.prey=9", "world.prey"),
        ("schedule.test_interval=0", "schedule.test_interval"),
        ("schedule.test_repeats=4000000000", "schedule.test_repeats"),
        ("starts.count=100000000", "test lanes"),
        ("schedule.final_window=0", "schedule.final_window"),
        ("schedule.elimination_order=[0,0]", "schedule.elimination_order"),
        ("nonsense.key=1", "nonsense"),
        ("ipc.step_timeout_ms=0", "ipc.step_timeout_ms"),
        ("ipc.heartbeat_ms=5000", "ipc.heartbeat_ms"),
        ("ipc.pin_cpu=999", "ipc.pin_cpu"),
        ("method=\"sarsa\"", "method"),
        ("rules.partners=friend", "rules.partners"),
    ] {
        check("setting", train(&["--set", set]), &[key]);
    }
    let crowded = ["--set", "world.prey=8", "--set", "world.width=4", "--set", "world.height=4"];
    check("setting", train(&crowded), &["world.predators", "8 prey do not fit"]);
    check("setting", train(&["--method", "hybrid", "--set", "world.prey=2"]), &["hybrid", "world.prey = 2"]);
    // VE runs on each step's actual graph; a step too dense for it is refused, suggesting max-plus.
    let dense = ["--predators", "16", "--set", "world.width=6", "--set", "world.height=6"];
    check("dense step", train(&dense), &["phase 0 step 0", "too dense", "max-plus"]);
    check("never ends", train(&["--set", "learning.alpha=0", "--set", "learning.epsilon=0"]), &["never ends"]);
    // A megabyte of a value is quoted cut short.
    let huge = format!("world.width={}", "9".repeat(100_000));
    check("long input", train(&["--set", &huge]), &["left out"]);
    let big = write(&dir, "big.toml", format!("[world]\nwidth = \"{}\"\n", "w".repeat(1_000_000)).as_bytes());
    check("long input", train(&["--config", &big]), &["left out", "world"]);
    let toml = write(&dir, "bad.toml", b"[world\nwidth = 10\n");
    check("experiment file", train(&["--config", &toml]), &["bad.toml"]);
    check("experiment file", train(&["--config", "/nonexistent/x.toml"]), &["cannot read config"]);

    // Rule files.
    for (name, text, expect) in [
        (
            "dup.json",
            &br#"{"rules":[{"owner":0,"state":{"prey":[0,1],"prey":[1,0]},"actions":{"0":"none"},"value":1}]}"#[..],
            "appears twice",
        ),
        (
            "zero.json",
            br#"{"rules":[{"owner":0,"state":{"prey":[0,0]},"actions":{"0":"none"},"value":1}]}"#,
            "can never hold",
        ),
        (
            "far.json",
            br#"{"rules":[{"owner":0,"state":{"prey":[-2147483648,0]},"actions":{"0":"none"},"value":1}]}"#,
            "outside",
        ),
        ("empty.json", br#"{"rules":[]}"#, "has no rules"),
        ("owner.json", br#"{"rules":[{"owner":7,"actions":{"0":"none"},"value":1}]}"#, "owner 7"),
        ("action.json", br#"{"rules":[{"owner":0,"actions":{"0":"jump"},"value":1}]}"#, "jump"),
        ("garbage.json", b"\x00\xff\xfe not json", "rule file"),
    ] {
        let f = write(&dir, name, text);
        check("rule file", train(&["--set", &format!("rule_file=\"{f}\"")]), &[expect]);
        let mut l = train(&["--set", &format!("rule_file=\"{f}\"")]);
        l[0] = "launch".into();
        check("rule file under launch", l, &[expect]);
    }

    // Starts files.
    for (name, text, expect) in [
        ("short.csv", &b"prey_x,prey_y,pred0_x\n1,2,3\n"[..], "short.csv"),
        ("off.csv", b"prey_x,prey_y,pred0_x,pred0_y,pred1_x,pred1_y\n0,0,30,3,5,5\n", "30 is not in 0..10"),
        ("same.csv", b"prey_x,prey_y,pred0_x,pred0_y,pred1_x,pred1_y\n0,0,3,3,3,3\n", "same.csv"),
        ("binary.csv", b"\x00\x01\x02", "binary.csv"),
    ] {
        let f = write(&dir, name, text);
        check("starts file", train(&["--set", &format!("starts.file=\"{f}\"")]), &[expect]);
    }

    // Policy files: other kinds, truncated, corrupted, not fitting.
    let good = dir.join("good");
    run_ok(&[
        "train",
        "--runs",
        "1",
        "--episodes",
        "10",
        "--quiet",
        "--set",
        "starts.count=2",
        "--out",
        good.to_str().unwrap(),
    ]);
    let policy = std::fs::read(good.join("policy-0.bin")).unwrap();
    let eval = |p: &str| -> Vec<String> {
        ["eval", "--policy", p, "--starts", &starts].iter().map(|s| s.to_string()).collect()
    };
    for (name, bytes, expect) in [
        ("summary", std::fs::read(good.join("summary.json")).unwrap(), "not an scq policy file"),
        ("curve", std::fs::read(good.join("curve.csv")).unwrap(), "not an scq policy file"),
        ("empty", vec![], "not a complete policy file"),
        ("truncated", policy[..policy.len() / 3].to_vec(), "truncated"),
        (
            "flipped",
            {
                let mut b = policy.clone();
                let n = b.len();
                b[n - 9] ^= 4;
                b
            },
            "corrupt",
        ),
        (
            "length",
            {
                let mut b = policy.clone();
                b[20] = 0xFF;
                b
            },
            "truncated",
        ),
    ] {
        let f = write(&dir, &format!("{name}.bin"), &bytes);
        check("policy file", eval(&f), &[expect]);
    }
    check("policy file", eval("/nonexistent/policy.bin"), &["policy.bin"]);
    let mut e = eval(&good.join("policy-0.bin").display().to_string());
    e.extend(["--repeats".to_string(), "4000000000".to_string()]);
    check("work size", e, &["test lanes"]);

    // solve input.
    for (name, text, expect) in [
        ("huge.json", &br#"{"agents":[{"actions":255},{"actions":255},{"actions":255},{"actions":255},{"actions":255},{"actions":255},{"actions":255},{"actions":255}],"rules":[{"actions":[[0,1],[1,1],[2,1],[3,1],[4,1],[5,1],[6,1],[7,1]],"value":1}]}"#[..], "max-plus"),
        ("noagents.json", br#"{"agents":[],"rules":[]}"#, "agents"),
        ("badorder.json", br#"{"agents":[{"actions":2},{"actions":2}],"rules":[],"order":[1,1]}"#, "permutation"),
        ("badaction.json", br#"{"agents":[{"actions":2}],"rules":[{"actions":[[0,5]],"value":1}]}"#, "no action 5"),
        ("text.json", b"hello", "not a valid problem"),
    ] {
        let f = write(&dir, name, text);
        check("solve input", vec!["solve".into(), f], &[expect]);
    }

    // Resume: nothing to resume, another configuration.
    check("resume", train(&["--resume", out]), &["no complete checkpoint"]);
    let mut both = train(&["--resume", "/tmp/elsewhere"]);
    both.push("--checkpoint-every".into());
    both.push("5".into());
    check("resume", both, &["two folders"]);

    // An unwritable --out is noticed before any work.
    let file_as_dir = write(&dir, "plainfile", b"x");
    let mut t = train(&[]);
    let pos = t.iter().position(|a| a == "--out").unwrap();
    t[pos + 1] = format!("{file_as_dir}/sub");
    check("output folder", t, &["plainfile"]);

    eprintln!("{tried} bad inputs, each refused with a clear error");
    assert!(tried >= 50, "{tried}");
}

#[test]
fn scq_rules_prints_the_counts_without_training() {
    let out = run_ok(&["rules", "--method", "scq", "--predators", "3"]);
    // 99 prey offsets × 5 actions each, and 1,248 coordinated states × 25 joint actions per pair.
    let rows: Vec<Vec<&str>> = out.lines().skip(1).map(|l| l.split_whitespace().collect()).collect();
    assert_eq!(rows[0][..2], ["0", "62895"], "{out}");
    assert_eq!(rows[1][..2], ["1", "31695"], "{out}");
    assert_eq!(rows[2][..2], ["2", "495"], "{out}");
    assert_eq!(rows[3][..3], ["all", "95085", "95085"], "{out}");
    // Partners named by their place: agent 0's one set of pair rules applies to both partners.
    let out = run_ok(&["rules", "--method", "scq", "--predators", "3", "--set", "rules.partners=place"]);
    let rows: Vec<Vec<&str>> = out.lines().skip(1).map(|l| l.split_whitespace().collect()).collect();
    assert_eq!(rows[0][..3], ["0", "31695", "62895"], "{out}");
    assert_eq!(rows[1][..3], ["1", "31695", "31695"], "{out}");
    assert_eq!(rows[2][..3], ["2", "495", "495"], "{out}");
    assert_eq!(rows[3][..3], ["all", "63885", "95085"], "{out}");
}
