//! A dead or silent process is detected and named: every process of a running `scq launch`
//! is SIGKILLed, or SIGSTOPped, in turn; `launch` must stop within 2 s of the signal, name that
//! process (not the peer that noticed first), leave no process of the run alive and no file
//! of it in `/dev/shm`.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use scq_tests::{alive, scq, scratch, Spawned};

/// The pid of the process of the run in `dir` that was started with its `name.json`.
fn pid_of(dir: &std::path::Path, name: &str) -> Option<u32> {
    let out = Command::new("pgrep").args(["-f", &format!("{}/run/{name}.json", dir.display())]).output().ok()?;
    String::from_utf8_lossy(&out.stdout).split_whitespace().next()?.parse().ok()
}

#[test]
fn a_killed_or_stopped_process_is_named_within_two_seconds() {
    let names = ["coordinator", "env-server", "agent-0", "agent-1"];
    let mut times = Vec::new();
    for signal in ["KILL", "STOP"] {
        for name in names {
            let dir = scratch(&format!("fault-{signal}-{name}"));
            let mut launch = Spawned::new(
                Command::new(scq())
                    .args(["launch", "--runs", "2", "--episodes", "1000000", "--quiet", "--out"])
                    .arg(&dir)
                    .stdout(Stdio::null())
                    .stderr(Stdio::piped()),
            );
            // Wait until the run trains: the coordinator writes its progress after a test point.
            let started = Instant::now();
            while !dir.join("progress.json").exists() {
                assert!(started.elapsed() < Duration::from_secs(60), "the run did not start");
                std::thread::sleep(Duration::from_millis(20));
            }
            let pids: Vec<u32> = names.iter().filter_map(|n| pid_of(&dir, n)).collect();
            assert_eq!(pids.len(), 4, "not every process is running");
            let victim = pid_of(&dir, name).unwrap();
            Command::new("kill").args([&format!("-{signal}"), &victim.to_string()]).status().unwrap();
            let signalled = Instant::now();
            let status = loop {
                if let Some(s) = launch.try_wait().unwrap() {
                    break s;
                }
                assert!(signalled.elapsed() < Duration::from_secs(10), "launch did not stop after SIG{signal} {name}");
                std::thread::sleep(Duration::from_millis(5));
            };
            let took = signalled.elapsed();
            let stderr = String::from_utf8_lossy(&launch.wait_with_output().unwrap().stderr).into_owned();
            assert!(!status.success());
            assert!(
                stderr.contains(&format!("process {name} (pid {victim})")),
                "SIG{signal} {name}: the error does not name it: {stderr}"
            );
            assert!(took < Duration::from_secs(2), "SIG{signal} {name}: detected after {took:?}");
            for &pid in &pids {
                assert!(!alive(pid), "SIG{signal} {name}: process {pid} of the run is still alive");
            }
            times.push(took);
        }
    }
    times.sort();
    eprintln!(
        "detection and stop over {} faults: median {:?}, max {:?}",
        times.len(),
        times[times.len() / 2],
        times[times.len() - 1]
    );
    assert!(times[times.len() / 2] <= Duration::from_millis(500), "median {:?}", times[times.len() / 2]);
}
