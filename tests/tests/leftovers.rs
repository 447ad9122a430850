//! Nothing left behind, nothing crossed: a SIGKILLed `scq launch` cannot clean up, so the next
//! launch removes what the dead run left in `/dev/shm` and `/tmp/iceoryx2`; two runs on one
//! `--out` folder never run at once.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use scq_tests::{alive, run, run_ok, scq, scratch, Spawned};

/// Every file or folder under `/dev/shm` and `/tmp/iceoryx2` whose name starts with `prefix`.
fn files_with_prefix(prefix: &str) -> Vec<String> {
    let mut found = Vec::new();
    let mut stack = vec![std::path::PathBuf::from("/dev/shm"), std::path::PathBuf::from("/tmp/iceoryx2")];
    while let Some(dir) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&dir) else { continue };
        for e in entries.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if name.starts_with(prefix) {
                found.push(e.path().display().to_string());
            } else if e.file_type().is_ok_and(|t| t.is_dir()) && dir != std::path::Path::new("/dev/shm") {
                stack.push(e.path());
            }
        }
    }
    found
}

/// The prefix and recorded processes of the run `scq launch` with pid `pid` owns, once all
/// its processes are recorded.
fn run_of(pid: u32) -> Option<(String, Vec<u32>)> {
    for e in std::fs::read_dir("/dev/shm").ok()?.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let Some(prefix) = name.strip_suffix("owner") else { continue };
        let text = std::fs::read_to_string(e.path()).unwrap_or_default();
        let pids: Vec<u32> = text.lines().filter_map(|l| l.split(' ').next()?.parse().ok()).collect();
        if pids.first() == Some(&pid) && pids.len() == 5 {
            return Some((prefix.to_string(), pids));
        }
    }
    None
}

#[test]
fn a_killed_launch_leaves_nothing_once_the_next_launch_starts() {
    let dir = scratch("killed-launch");
    let mut victim = Spawned::new(
        Command::new(scq())
            .args(["launch", "--runs", "2", "--episodes", "1000000", "--quiet", "--out"])
            .arg(dir.join("killed"))
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    );
    let started = Instant::now();
    let (prefix, pids) = loop {
        if let Some(r) = run_of(victim.id()) {
            break r;
        }
        assert!(started.elapsed() < Duration::from_secs(60), "the launch did not record its processes");
        std::thread::sleep(Duration::from_millis(50));
    };
    // Let the run get going, so that every process has created its services.
    std::thread::sleep(Duration::from_millis(1500));
    assert!(!files_with_prefix(&prefix).is_empty());
    victim.kill().unwrap();
    victim.wait().unwrap();
    // Its children die with it (they asked for SIGKILL when their parent dies).
    let killed = Instant::now();
    while pids.iter().any(|&p| alive(p)) {
        assert!(killed.elapsed() < Duration::from_secs(5), "children of a killed launch live on");
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(!files_with_prefix(&prefix).is_empty(), "a SIGKILLed launch cannot clean up after itself");
    run_ok(&["launch", "--runs", "1", "--episodes", "20", "--quiet", "--out", dir.join("next").to_str().unwrap()]);
    let left = files_with_prefix(&prefix);
    assert!(left.is_empty(), "files of the killed run are left: {left:?}");
}

#[test]
fn a_second_run_on_the_same_out_folder_refuses() {
    for command in ["train", "launch"] {
        let dir = scratch(&format!("same-out-{command}"));
        let out = dir.to_str().unwrap();
        let mut first = Spawned::new(
            Command::new(scq())
                .args([command, "--runs", "1", "--episodes", "1000000", "--quiet", "--out", out])
                .stdout(Stdio::null())
                .stderr(Stdio::null()),
        );
        let lock = dir.join(".scq-lock");
        let started = Instant::now();
        while std::fs::read_to_string(&lock).map_or(true, |s| s.trim() != first.id().to_string()) {
            assert!(started.elapsed() < Duration::from_secs(30), "{command} took no lock");
            std::thread::sleep(Duration::from_millis(20));
        }
        for second in ["train", "launch"] {
            let r = run(&[second, "--runs", "1", "--episodes", "10", "--quiet", "--out", out]);
            let stderr = String::from_utf8_lossy(&r.stderr);
            assert!(!r.status.success(), "{second} ran while {command} wrote into the same folder");
            assert!(
                stderr.contains(&format!("pid {}", first.id())) && stderr.contains("is writing into this folder"),
                "{second} beside {command}: {stderr}"
            );
        }
        first.kill().unwrap();
        first.wait().unwrap();
        // The lock dies with its holder.
        run_ok(&["train", "--runs", "1", "--episodes", "10", "--quiet", "--out", out, "--set", "starts.count=2"]);
    }
}
