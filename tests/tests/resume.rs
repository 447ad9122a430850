//! A run killed at any moment and resumed gives the bits of the run never interrupted:
//! `scq train` is SIGKILLed at random moments (several seeds and thread counts), resumed
//! (with another thread count), and its curve, policy files and capture times are compared
//! byte for byte with an uninterrupted run. Damaged checkpoints are skipped for older ones or
//! refused clearly; a checkpoint of another configuration is refused, naming the key.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use scq_tests::{json, run, run_ok, scq, scratch};

const OUTPUTS: [&str; 4] = ["curve.csv", "policy-0.bin", "policy-1.bin", "policy-2.bin"];

fn args<'a>(seed: &'a str, out: &'a str) -> Vec<&'a str> {
    vec![
        "train",
        "--method",
        "scq",
        "--runs",
        "3",
        "--episodes",
        "4000",
        "--seed",
        seed,
        "--quiet",
        "--set",
        "starts.count=10",
        "--set",
        "schedule.test_interval=100",
        "--set",
        "schedule.test_repeats=2",
        "--set",
        "schedule.final_window=3",
        "--checkpoint-every",
        "300",
        "--out",
        out,
    ]
}

fn same_outputs(a: &Path, b: &Path, what: &str) {
    for f in OUTPUTS {
        assert_eq!(std::fs::read(a.join(f)).unwrap(), std::fs::read(b.join(f)).unwrap(), "{what}: {f}");
    }
    let (x, y) = (json(&a.join("summary.json")), json(&b.join("summary.json")));
    for k in ["final_capture_time_mean", "final_per_run", "capped_test_episodes", "training_steps"] {
        assert_eq!(x[k], y[k], "{what}: {k}");
    }
}

/// Starts a run and SIGKILLs it after `after`, once it has written at least one checkpoint.
fn kill_after(seed: &str, out: &Path, after: Duration, threads: &str) -> bool {
    let out_s = out.to_str().unwrap();
    let mut a = args(seed, out_s);
    a.extend_from_slice(&["--threads", threads]);
    let mut child = Command::new(scq()).args(&a).stdout(Stdio::null()).stderr(Stdio::null()).spawn().unwrap();
    let started = Instant::now();
    while started.elapsed() < after {
        if child.try_wait().unwrap().is_some() {
            return false;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    true
}

#[test]
fn a_train_killed_at_any_moment_resumes_to_the_same_bits() {
    let dir = scratch("resume");
    let mut cycles = 0;
    for (k, seed) in ["1", "2", "3"].iter().enumerate() {
        let whole = dir.join(format!("whole-{seed}"));
        run_ok(&args(seed, whole.to_str().unwrap()));
        // Kill moments spread over the run, including very early ones (before a checkpoint).
        for (m, millis) in [150u64, 600, 1100].iter().enumerate() {
            let cut = dir.join(format!("cut-{seed}-{m}"));
            let threads = if (k + m) % 2 == 0 { "2" } else { "1" };
            if !kill_after(seed, &cut, Duration::from_millis(*millis + 97 * k as u64), threads) {
                // Finished before the kill: nothing to resume; the outputs must still agree.
                same_outputs(&whole, &cut, "unkilled");
                continue;
            }
            let resumed_threads = if threads == "2" { "1" } else { "2" };
            let mut a = args(seed, cut.to_str().unwrap());
            a.extend_from_slice(&["--threads", resumed_threads]);
            let out_s = cut.to_str().unwrap().to_string();
            let r = run(&[&a[..a.len() - 2], &["--resume", &out_s]].concat());
            let stderr = String::from_utf8_lossy(&r.stderr);
            if !r.status.success() {
                // Killed before its first checkpoint: the refusal says so; a fresh run is the fix.
                assert!(stderr.contains("no complete checkpoint"), "seed {seed} kill {m}: {stderr}");
                continue;
            }
            same_outputs(&whole, &cut, &format!("seed {seed}, killed after {millis} ms with {threads} threads"));
            assert!(!cut.join("checkpoints").exists(), "checkpoints are removed once the outputs are written");
            cycles += 1;
        }
    }
    eprintln!("{cycles} kill/resume cycles gave the uninterrupted bits");
    assert!(cycles >= 5, "only {cycles} of 9 kills left a checkpoint to resume from");
}

/// A run with checkpoints (one thread: one part file each), killed after its second complete
/// checkpoint; returns its folder.
fn interrupted(name: &str) -> std::path::PathBuf {
    let dir = scratch(name);
    let out = dir.to_str().unwrap().to_string();
    let mut a = args("4", &out);
    a.extend_from_slice(&["--threads", "1"]);
    let mut child = Command::new(scq()).args(&a).stdout(Stdio::null()).stderr(Stdio::null()).spawn().unwrap();
    let started = Instant::now();
    loop {
        let complete = std::fs::read_dir(dir.join("checkpoints")).map_or(0, |d| {
            d.flatten()
                .filter(|e| {
                    std::fs::read_dir(e.path())
                        .map(|f| f.flatten().any(|f| f.path().extension().is_some_and(|x| x == "ckpt")))
                        .unwrap_or(false)
                })
                .count()
        });
        if complete >= 2 {
            break;
        }
        assert!(started.elapsed() < Duration::from_secs(60), "no second checkpoint");
        std::thread::sleep(Duration::from_millis(2));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    dir
}

/// The part file of the newest complete checkpoint (one thread: one part covers every run).
fn newest_part(dir: &Path) -> std::path::PathBuf {
    let mut parts: Vec<_> = std::fs::read_dir(dir.join("checkpoints"))
        .unwrap()
        .flatten()
        .flat_map(|e| std::fs::read_dir(e.path()).unwrap().flatten().map(|f| f.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "ckpt"))
        .collect();
    parts.sort();
    parts.pop().expect("a complete checkpoint")
}

#[test]
fn damaged_or_foreign_checkpoints_are_refused_or_skipped() {
    let whole = scratch("resume-whole-4");
    run_ok(&args("4", whole.to_str().unwrap()));
    for damage in ["truncate", "flip"] {
        let dir = interrupted(&format!("resume-{damage}"));
        let part = newest_part(&dir);
        let mut bytes = std::fs::read(&part).unwrap();
        match damage {
            "truncate" => bytes.truncate(bytes.len() / 2),
            _ => {
                let at = bytes.len() - 100;
                bytes[at] ^= 0x10;
            }
        }
        std::fs::write(&part, &bytes).unwrap();
        let out = dir.to_str().unwrap().to_string();
        let a = args("4", &out);
        let r = run(&[&a[..a.len() - 2], &["--resume", &out]].concat());
        let stderr = String::from_utf8_lossy(&r.stderr);
        assert!(r.status.success(), "{damage}: {stderr}");
        assert!(stderr.contains("trying an older one"), "{damage}: the damaged checkpoint is not reported: {stderr}");
        same_outputs(&whole, &dir, damage);
    }
    // The only checkpoint damaged: a clear refusal.
    let dir = interrupted("resume-only");
    let part = newest_part(&dir);
    for other in std::fs::read_dir(dir.join("checkpoints")).unwrap().flatten().map(|e| e.path()) {
        if Some(other.as_path()) != part.parent() {
            std::fs::remove_dir_all(other).unwrap();
        }
    }
    let len = std::fs::metadata(&part).unwrap().len();
    std::fs::OpenOptions::new().write(true).open(&part).unwrap().set_len(len - 1).unwrap();
    let out = dir.to_str().unwrap().to_string();
    let a = args("4", &out);
    let r = run(&[&a[..a.len() - 2], &["--resume", &out]].concat());
    let stderr = String::from_utf8_lossy(&r.stderr);
    assert!(!r.status.success());
    assert!(stderr.contains("no usable checkpoint") && stderr.contains("truncated"), "{stderr}");
    // Another configuration: refused, naming the key.
    let dir = interrupted("resume-foreign");
    let out = dir.to_str().unwrap().to_string();
    let mut a = args("4", &out);
    a[6] = "5000";
    let r = run(&[&a[..a.len() - 2], &["--resume", &out]].concat());
    let stderr = String::from_utf8_lossy(&r.stderr);
    assert!(!r.status.success());
    assert!(stderr.contains("schedule.episodes = 4000 there, 5000 here"), "{stderr}");
}
