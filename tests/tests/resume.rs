//! A run killed at any moment and resumed gives the bits of the run never interrupted:
//! `scq train` is SIGKILLed at random moments (several seeds and thread counts), resumed
//! (with another thread count), and its curve, policy files and capture times are compared
//! byte for byte with an uninterrupted run. Damaged checkpoints are skipped for older ones or
//! refused clearly; a checkpoint of another configuration is refused, naming the key.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use scq_tests::{json, run, run_ok, scq, scratch, Spawned, SHORT_PROTOCOL};

/// How long a run may take to reach the point a test waits for (a checkpoint, a finished
/// group) before the test gives up: a guard against a stalled run, not a speed target. On a
/// loaded 2-core VM (33–42% of the CPU stolen by the host, measured with `vmstat`) a launch's
/// first checkpoint took more than 60 s.
const PROGRESS_WAIT: Duration = Duration::from_secs(300);

const OUTPUTS: [&str; 4] = ["curve.csv", "policy-0.bin", "policy-1.bin", "policy-2.bin"];

fn args<'a>(seed: &'a str, out: &'a str) -> Vec<&'a str> {
    let mut a = vec!["train", "--method", "scq", "--runs", "3", "--episodes", "4000", "--seed", seed, "--quiet"];
    a.extend(SHORT_PROTOCOL);
    a.extend(["--set", "schedule.final_window=3", "--checkpoint-every", "300", "--out", out]);
    a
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

/// Number of complete checkpoints in `out`: folders whose parts (`runs-<first>-<count>.ckpt`)
/// cover the 3 runs of [`args`].
fn complete_checkpoints(out: &Path) -> usize {
    let runs_of = |name: &str| -> u32 {
        let Some(part) = name.strip_prefix("runs-").and_then(|n| n.strip_suffix(".ckpt")) else { return 0 };
        part.rsplit('-').next().and_then(|c| c.parse().ok()).unwrap_or(0)
    };
    std::fs::read_dir(out.join("checkpoints")).map_or(0, |d| {
        d.flatten()
            .filter(|e| {
                let covered: u32 = std::fs::read_dir(e.path())
                    .map(|f| f.flatten().map(|f| runs_of(&f.file_name().to_string_lossy())).sum())
                    .unwrap_or(0);
                covered == 3
            })
            .count()
    })
}

/// When a run is SIGKILLed: after a fixed time, or a time after its first complete checkpoint
/// (so that the kill finds something to resume from however busy the machine is).
#[derive(Clone, Copy)]
enum Kill {
    After(Duration),
    AfterCheckpoint(Duration),
}

/// Starts a run and SIGKILLs it at `kill`; false if it finished before.
fn kill_at(seed: &str, out: &Path, kill: Kill, threads: &str) -> bool {
    let out_s = out.to_str().unwrap();
    let mut a = args(seed, out_s);
    a.extend_from_slice(&["--threads", threads]);
    let mut child = Spawned::new(Command::new(scq()).args(&a).stdout(Stdio::null()).stderr(Stdio::null()));
    let mut started = Instant::now();
    let mut after = match kill {
        Kill::After(d) => Some(d),
        Kill::AfterCheckpoint(_) => None,
    };
    loop {
        if child.try_wait().unwrap().is_some() {
            return false;
        }
        match (after, kill) {
            (Some(d), _) if started.elapsed() >= d => break,
            (None, Kill::AfterCheckpoint(d)) if complete_checkpoints(out) > 0 => {
                started = Instant::now();
                after = Some(d);
            }
            _ => assert!(started.elapsed() < PROGRESS_WAIT, "no checkpoint within {PROGRESS_WAIT:?}"),
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    true
}

/// `scq progress` of an interrupted run shows test points that the uninterrupted run `whole`
/// also has (its curve.csv: point, episode, run0.., mean).
fn progress_is_a_prefix_of(shown: &str, whole: &Path) {
    let curve = std::fs::read_to_string(whole.join("curve.csv")).unwrap();
    let curve: Vec<Vec<f64>> =
        curve.lines().skip(1).map(|l| l.split(',').map(|v| v.parse().unwrap()).collect()).collect();
    let mut lines = shown.lines();
    assert!(lines.next().is_some_and(|l| l.contains("training episodes a run")), "{shown}");
    let columns = curve.first().map_or(0, Vec::len);
    let last_run = format!("run{}", columns.saturating_sub(4));
    assert!(lines.next().is_some_and(|l| l.contains(&last_run) && l.contains("mean")), "{shown}");
    let rows: Vec<Vec<f64>> = lines.map(|l| l.split_whitespace().map(|v| v.parse().unwrap()).collect()).collect();
    assert!(!rows.is_empty() && rows.len() <= curve.len(), "{shown}");
    for (row, c) in rows.iter().zip(&curve) {
        assert_eq!(row[0], c[1], "{shown}");
        assert_eq!(row.len(), columns - 1, "{shown}");
        for k in 1..columns - 1 {
            assert!((row[k] - c[k + 1]).abs() < 0.006, "column {k}: {shown}");
        }
    }
}

#[test]
fn a_train_killed_at_any_moment_resumes_to_the_same_bits() {
    let dir = scratch("resume");
    let mut cycles = 0;
    for (k, seed) in ["1", "2", "3"].iter().enumerate() {
        let whole = dir.join(format!("whole-{seed}"));
        run_ok(&args(seed, whole.to_str().unwrap()));
        // Kill moments spread over the run: very early (most likely before a checkpoint), and
        // at two moments after the first checkpoint.
        let shift = Duration::from_millis(97 * k as u64);
        let kills = [
            Kill::After(Duration::from_millis(150) + shift),
            Kill::AfterCheckpoint(shift),
            Kill::AfterCheckpoint(Duration::from_millis(500) + shift),
        ];
        for (m, kill) in kills.into_iter().enumerate() {
            let cut = dir.join(format!("cut-{seed}-{m}"));
            let threads = if (k + m) % 2 == 0 { "2" } else { "1" };
            let when = match kill {
                Kill::After(d) => format!("{} ms", d.as_millis()),
                Kill::AfterCheckpoint(d) => format!("{} ms after its first checkpoint", d.as_millis()),
            };
            if !kill_at(seed, &cut, kill, threads) {
                // Finished before the kill: nothing to resume; the outputs must still agree.
                same_outputs(&whole, &cut, "unkilled");
                continue;
            }
            if complete_checkpoints(&cut) > 0 {
                progress_is_a_prefix_of(&run_ok(&["progress", cut.to_str().unwrap()]), &whole);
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
                eprintln!("seed {seed}, killed after {when}: {}", stderr.trim());
                continue;
            }
            same_outputs(&whole, &cut, &format!("seed {seed}, killed after {when} with {threads} threads"));
            assert!(!cut.join("checkpoints").exists(), "checkpoints are removed once the outputs are written");
            cycles += 1;
        }
    }
    eprintln!("{cycles} kill/resume cycles gave the uninterrupted bits");
    assert!(cycles >= 6, "only {cycles} of 9 kills left a checkpoint to resume from");
}

/// A run with checkpoints (one thread: one part file each), killed after its second complete
/// checkpoint; returns its folder.
fn interrupted(name: &str) -> std::path::PathBuf {
    let dir = scratch(name);
    let out = dir.to_str().unwrap().to_string();
    let mut a = args("4", &out);
    a.extend_from_slice(&["--threads", "1"]);
    let mut child = Spawned::new(Command::new(scq()).args(&a).stdout(Stdio::null()).stderr(Stdio::null()));
    let started = Instant::now();
    loop {
        if complete_checkpoints(&dir) >= 2 {
            break;
        }
        assert!(started.elapsed() < PROGRESS_WAIT, "no second checkpoint");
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

fn launch_args<'a>(seed: &'a str, out: &'a str) -> Vec<&'a str> {
    let mut a = args(seed, out);
    a[0] = "launch";
    // Two runs: policy-2.bin is not written.
    a[4] = "2";
    a[6] = "1200";
    a
}

/// Whether some checkpoint folder of `dir` is complete for a launch of two agents.
fn launch_checkpoint_written(dir: &Path) -> bool {
    std::fs::read_dir(dir.join("checkpoints")).is_ok_and(|d| {
        d.flatten().any(|e| {
            ["coordinator", "env-server", "agent-0", "agent-1"]
                .iter()
                .all(|n| e.path().join(format!("{n}.ckpt")).is_file())
        })
    })
}

#[test]
fn a_launch_with_any_process_killed_resumes_to_the_same_bits() {
    let dir = scratch("resume-launch");
    let mut cycles = 0;
    for (k, (seed, victim)) in
        [("1", "agent-1"), ("2", "env-server"), ("3", "coordinator"), ("1", "agent-0")].iter().enumerate()
    {
        let whole = dir.join(format!("whole-{k}"));
        let mut w = launch_args(seed, whole.to_str().unwrap());
        w[0] = "train";
        run_ok(&w);
        let cut = dir.join(format!("cut-{k}"));
        let out = cut.to_str().unwrap().to_string();
        let mut child = Spawned::new(
            Command::new(scq()).args(launch_args(seed, &out)).stdout(Stdio::null()).stderr(Stdio::piped()),
        );
        let started = Instant::now();
        while !launch_checkpoint_written(&cut) {
            assert!(started.elapsed() < PROGRESS_WAIT, "no checkpoint");
            std::thread::sleep(Duration::from_millis(5));
        }
        // A moment after the first checkpoint, different per case.
        std::thread::sleep(Duration::from_millis(40 + 170 * k as u64));
        let pgrep = Command::new("pgrep").args(["-f", &format!("{out}/run/{victim}.json")]).output().unwrap();
        let pid = String::from_utf8_lossy(&pgrep.stdout).split_whitespace().next().map(str::to_string);
        let Some(pid) = pid else {
            // The run finished first.
            assert!(child.wait().unwrap().success());
            continue;
        };
        Command::new("kill").args(["-9", &pid]).status().unwrap();
        let failed = child.wait_with_output().unwrap();
        if failed.status.success() {
            continue;
        }
        let stderr = String::from_utf8_lossy(&failed.stderr);
        assert!(stderr.contains(&format!("--resume {out}")), "the resume command is not shown: {stderr}");
        progress_is_a_prefix_of(&run_ok(&["progress", &out]), &whole);
        let a = launch_args(seed, &out);
        run_ok(&[&a[..a.len() - 2], &["--resume", &out]].concat());
        same_launch_outputs(&whole, &cut, &format!("{victim} killed (case {k})"));
        cycles += 1;
    }
    eprintln!("{cycles} launch kill/resume cycles gave the uninterrupted bits");
    assert!(cycles >= 3, "only {cycles} of 4 kills could be resumed");
}

fn same_launch_outputs(a: &Path, b: &Path, what: &str) {
    for f in ["curve.csv", "policy-0.bin", "policy-1.bin"] {
        assert_eq!(std::fs::read(a.join(f)).unwrap(), std::fs::read(b.join(f)).unwrap(), "{what}: {f}");
    }
    let (x, y) = (json(&a.join("summary.json")), json(&b.join("summary.json")));
    for k in ["final_capture_time_mean", "final_per_run", "capped_test_episodes", "training_steps"] {
        assert_eq!(x[k], y[k], "{what}: {k}");
    }
}

#[test]
fn a_launch_restarts_itself_after_a_crash() {
    let dir = scratch("restart-on-crash");
    let whole = dir.join("whole");
    let mut w = launch_args("6", whole.to_str().unwrap());
    w[0] = "train";
    run_ok(&w);
    let cut = dir.join("cut");
    let out = cut.to_str().unwrap().to_string();
    let mut a = launch_args("6", &out);
    a.extend_from_slice(&["--restart-on-crash", "2"]);
    let child = Spawned::new(Command::new(scq()).args(&a).stdout(Stdio::null()).stderr(Stdio::piped()));
    let started = Instant::now();
    while !launch_checkpoint_written(&cut) {
        assert!(started.elapsed() < PROGRESS_WAIT, "no checkpoint");
        std::thread::sleep(Duration::from_millis(5));
    }
    Command::new("pkill").args(["-9", "-f", &format!("{out}/run/agent-0.json")]).status().unwrap();
    let done = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&done.stderr);
    assert!(done.status.success(), "{stderr}");
    assert!(stderr.contains("restarting from the newest checkpoint (1 of 2)"), "{stderr}");
    same_launch_outputs(&whole, &cut, "restarted");
}

/// `train`'s flags of [`args`] as a launch in `groups` groups into `out`; with `resume`, of the
/// launch interrupted there.
fn groups_args<'a>(seed: &'a str, out: &'a str, groups: &'a str, resume: bool) -> Vec<&'a str> {
    let mut a = args(seed, out);
    a[0] = "launch";
    if resume {
        a.truncate(a.len() - 2);
        a.extend_from_slice(&["--resume", out]);
    }
    a.extend_from_slice(&["--groups", groups]);
    a
}

/// For seed `seed` under `dir`: the uninterrupted outputs (`train`, in `whole`), and a launch
/// of the same in 2 groups started into `cut` (its folder, the folder as a string, the child).
fn whole_and_launch_in_two_groups(dir: &Path, seed: &str) -> (std::path::PathBuf, std::path::PathBuf, String, Spawned) {
    let whole = dir.join("whole");
    run_ok(&args(seed, whole.to_str().unwrap()));
    let cut = dir.join("cut");
    let out = cut.to_str().unwrap().to_string();
    let child = spawn_in_two_groups(seed, &out);
    (whole, cut, out, child)
}

/// SIGKILLs the process whose configuration is `config` (a path under `out`) and waits for
/// the launch `child`: its output if it failed; `None` if it had finished first (then its
/// outputs must be those of `whole`).
fn kill_and_wait(child: Spawned, config: &str, whole: &Path, cut: &Path) -> Option<std::process::Output> {
    Command::new("pkill").args(["-9", "-f", config]).status().unwrap();
    let failed = child.wait_with_output().unwrap();
    if failed.status.success() {
        eprintln!("the launch finished before the kill");
        same_outputs(whole, cut, "unkilled launch in groups");
        return None;
    }
    Some(failed)
}

/// Starts a launch of [`args`] in 2 groups into `out`.
fn spawn_in_two_groups(seed: &str, out: &str) -> Spawned {
    Spawned::new(
        Command::new(scq()).args(groups_args(seed, out, "2", false)).stdout(Stdio::null()).stderr(Stdio::piped()),
    )
}

/// A launch in groups (`--groups 2`: 3 runs as 2 + 1) with an agent of the second group killed
/// after both groups checkpointed: `scq progress` reads the groups, a resume with another group
/// count is refused naming the right one, and the resume with it gives the bits of `train`.
#[test]
fn a_launch_in_groups_killed_resumes_to_the_same_bits() {
    let (whole, cut, out, child) = whole_and_launch_in_two_groups(&scratch("resume-groups"), "4");
    let started = Instant::now();
    let written = |g: &str| launch_checkpoint_written(&cut.join("groups").join(g));
    while !(written("1-of-2") && written("2-of-2")) {
        assert!(started.elapsed() < PROGRESS_WAIT, "no checkpoint in both groups");
        std::thread::sleep(Duration::from_millis(5));
    }
    std::thread::sleep(Duration::from_millis(100));
    let config = format!("{out}/groups/2-of-2/run/agent-0.json");
    let Some(failed) = kill_and_wait(child, &config, &whole, &cut) else { return };
    let stderr = String::from_utf8_lossy(&failed.stderr);
    assert!(stderr.contains("group-2/agent-0") && stderr.contains(&format!("--resume {out}")), "{stderr}");
    progress_is_a_prefix_of(&run_ok(&["progress", &out]), &whole);
    let resume = |groups: &str| run(&groups_args("4", &out, groups, true));
    let wrong = resume("3");
    let why = String::from_utf8_lossy(&wrong.stderr);
    assert!(!wrong.status.success() && why.contains("resume it with --groups 2"), "{why}");
    let right = resume("2");
    assert!(right.status.success(), "{}", String::from_utf8_lossy(&right.stderr));
    same_outputs(&whole, &cut, "a launch in groups, killed and resumed");
    assert!(!cut.join("groups").exists());
}

/// A launch in groups interrupted after one group finished: the resume keeps that group's
/// results (its processes are not started again) and runs the other from its checkpoint, to
/// the bits of `train`.
#[test]
fn a_launch_in_groups_resumed_keeps_a_finished_group() {
    let (whole, cut, out, child) = whole_and_launch_in_two_groups(&scratch("resume-groups-finished"), "5");
    let started = Instant::now();
    let results = |g: &str| cut.join("groups").join(g).join("results.bin");
    let (done, other) = loop {
        assert!(started.elapsed() < PROGRESS_WAIT, "no group finished");
        if results("1-of-2").is_file() {
            break ("1-of-2", "2-of-2");
        }
        if results("2-of-2").is_file() {
            break ("2-of-2", "1-of-2");
        }
        std::thread::sleep(Duration::from_millis(1));
    };
    let config = format!("{out}/groups/{other}/run/agent-1.json");
    if kill_and_wait(child, &config, &whole, &cut).is_none() {
        return;
    }
    let resumed = run(&groups_args("5", &out, "2", true));
    assert!(resumed.status.success(), "{}", String::from_utf8_lossy(&resumed.stderr));
    same_outputs(&whole, &cut, "a launch in groups resumed after one group finished");
    let k = &done[..1];
    let log = std::fs::read_to_string(cut.join(format!("logs/group-{k}/coordinator.log"))).unwrap();
    assert_eq!(log.matches("coordinator started").count(), 1, "the finished group ran again:\n{log}");
}
