//! `scq launch`: the experiment as separate processes — one env-server, one agent per
//! predator, one coordinator — talking over iceoryx2. This process only spawns, watches and
//! cleans up: it reaps every child, forwards Ctrl-C / SIGTERM, stops the whole run as soon as
//! one child fails (naming it), and removes the run's iceoryx2 files.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use agent::process::AgentProcessConfig;
use anyhow::{anyhow, bail, Context, Result};
use coordinator::process::CoordinatorProcessConfig;
use coordinator::results::Summary;
use env_server::process::EnvProcessConfig;
use nix::sys::signal::{kill, Signal};
use nix::unistd::Pid;
use transport::remove_run_files;

use crate::config::ExperimentConfig;
use crate::experiment::{agent_setup, starts};

/// One child process of the run.
pub struct Process {
    /// Its name (`coordinator`, `env-server`, `agent-0`, …).
    pub name: String,
    /// The child.
    pub child: Child,
    /// Its log file.
    pub log: PathBuf,
    /// Its exit status once reaped.
    pub status: Option<ExitStatus>,
}

/// What a launched run produced.
pub struct LaunchOutput {
    /// The summary the coordinator wrote.
    pub summary: Summary,
    /// The processes' names and pids.
    pub processes: Vec<(String, u32)>,
}

/// Where the process binaries are: next to this executable.
fn binary(name: &str) -> Result<PathBuf> {
    let exe = std::env::current_exe().context("cannot locate the scq executable")?;
    let dir = exe.parent().ok_or_else(|| anyhow!("the scq executable has no folder"))?;
    let path = dir.join(name);
    if !path.exists() {
        bail!("{} not found next to {} (build the whole workspace: cargo build --release)", name, exe.display());
    }
    Ok(path)
}

/// A run id unique to this launch (so that two launches never share iceoryx2 services).
fn unique_run_id(cfg: &ExperimentConfig) -> u64 {
    let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64);
    protocol::derive_seed(crate::experiment::run_id(cfg), std::process::id() as u64, nanos)
}

fn write_json(path: &Path, value: &impl serde::Serialize) -> Result<()> {
    let text = serde_json::to_string_pretty(value)?;
    // The run's id (and so its iceoryx2 prefix) is in here: for this user only.
    transport::write_private(path, text.as_bytes()).with_context(|| format!("cannot write {}", path.display()))
}

fn spawn(name: &str, bin: &str, config: &Path, log: &Path, session: u64) -> Result<Process> {
    let file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(log)
        .with_context(|| format!("cannot open {}", log.display()))?;
    let child = Command::new(binary(bin)?)
        .arg("--config")
        .arg(config)
        // In the environment, not in the configuration file: never on disk.
        .env(transport::SESSION_ENV, format!("{session:016x}"))
        .stdin(Stdio::null())
        .stdout(file.try_clone()?)
        .stderr(file)
        .spawn()
        .with_context(|| format!("cannot start {name}"))?;
    Ok(Process { name: name.into(), child, log: log.into(), status: None })
}

/// The last error a process wrote into its log (its own last words on stderr, or its last
/// `ERROR` line), so that `launch` can show why it failed without sending the user to the log.
pub fn last_error(log: &Path) -> Option<String> {
    use std::io::{Read as _, Seek as _, SeekFrom};
    let mut f = std::fs::File::open(log).ok()?;
    let len = f.metadata().ok()?.len();
    f.seek(SeekFrom::Start(len.saturating_sub(64 * 1024))).ok()?;
    let mut tail = Vec::new();
    f.read_to_end(&mut tail).ok()?;
    let tail = String::from_utf8_lossy(&tail);
    let strip = |line: &str| -> String {
        // Drop terminal colour codes.
        let mut out = String::with_capacity(line.len());
        let mut chars = line.chars();
        while let Some(c) = chars.next() {
            if c == '\u{1b}' {
                for d in chars.by_ref() {
                    if d.is_ascii_alphabetic() {
                        break;
                    }
                }
            } else {
                out.push(c);
            }
        }
        out
    };
    let line = tail.lines().rev().map(strip).find(|l| l.contains(" ERROR ") || l.starts_with("scq-"))?;
    let line = match line.split_once(" ERROR ") {
        Some((_, rest)) => rest.trim().to_string(),
        None => line.trim().to_string(),
    };
    Some(crate::cut_middle(&line, 400))
}

/// A child's scheduler state and CPU time (user + system, clock ticks) from `/proc/PID/stat`.
fn proc_state(pid: u32) -> Option<(char, u64)> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let mut fields = stat[stat.rfind(')')? + 2..].split(' ');
    let state = fields.next()?.chars().next()?;
    // Fields 14 and 15 of the file; 3 is the state, just read.
    let utime: u64 = fields.nth(10)?.parse().ok()?;
    let stime: u64 = fields.next()?.parse().ok()?;
    Some((state, utime + stime))
}

/// How long a child may stay stopped (SIGSTOP, a debugger) before the run is given up: it
/// cannot answer, and naming it beats waiting for a peer's timeout that blames the wrong one.
const STOPPED_LIMIT: Duration = Duration::from_millis(400);

/// Watches the children between polls: which one is stopped, and which burn CPU.
#[derive(Default)]
struct Watch {
    /// Per child: since when it is stopped.
    stopped_since: Vec<Option<Instant>>,
    /// Per child: CPU ticks a second ago and now.
    cpu: Vec<(u64, u64)>,
    last_sample: Option<Instant>,
}

impl Watch {
    /// Looks at every running child; names one stopped for longer than [`STOPPED_LIMIT`].
    fn check(&mut self, procs: &[Process]) -> Option<String> {
        self.stopped_since.resize(procs.len(), None);
        self.cpu.resize(procs.len(), (0, 0));
        let sample = self.last_sample.is_none_or(|t| t.elapsed() >= Duration::from_secs(1));
        if sample {
            self.last_sample = Some(Instant::now());
        }
        for (k, p) in procs.iter().enumerate() {
            if p.status.is_some() {
                continue;
            }
            let Some((state, cpu)) = proc_state(p.child.id()) else { continue };
            if sample {
                self.cpu[k] = (self.cpu[k].1, cpu);
            }
            if state == 'T' || state == 't' {
                let since = *self.stopped_since[k].get_or_insert_with(Instant::now);
                if since.elapsed() >= STOPPED_LIMIT {
                    return Some(format!(
                        "process {} (pid {}) is stopped (SIGSTOP or a debugger) and cannot answer its peers",
                        p.name,
                        p.child.id()
                    ));
                }
            } else {
                self.stopped_since[k] = None;
            }
        }
        None
    }

    /// The running children that used most of a core over the last second while a peer waited
    /// for them in vain: the likely culprits of a stall.
    fn busy(&self, procs: &[Process]) -> Vec<String> {
        // USER_HZ: 100 on every Linux ABI we build for.
        let ticks = 100u64;
        procs
            .iter()
            .zip(&self.cpu)
            .filter(|(p, (before, now))| p.status.is_none() && *before > 0 && now.saturating_sub(*before) * 2 > ticks)
            .map(|(p, _)| format!("{} (pid {})", p.name, p.child.id()))
            .collect()
    }
}

fn describe(status: ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (status.code(), status.signal()) {
        (Some(c), _) => format!("exited with status {c}"),
        (None, Some(s)) => format!("was killed by signal {s}"),
        _ => "ended".into(),
    }
}

/// Stops every process still running: SIGTERM, then SIGKILL after a grace period; reaps all.
fn stop_all(procs: &mut [Process], grace: Duration) {
    for p in procs.iter_mut().filter(|p| p.status.is_none()) {
        let pid = Pid::from_raw(p.child.id() as i32);
        let _ = kill(pid, Signal::SIGTERM);
        // A stopped process handles its SIGTERM only once it runs again.
        let _ = kill(pid, Signal::SIGCONT);
    }
    let deadline = Instant::now() + grace;
    while Instant::now() < deadline && procs.iter().any(|p| p.status.is_none()) {
        for p in procs.iter_mut().filter(|p| p.status.is_none()) {
            if let Ok(Some(s)) = p.child.try_wait() {
                p.status = Some(s);
            }
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    for p in procs.iter_mut().filter(|p| p.status.is_none()) {
        let _ = p.child.kill();
        p.status = p.child.wait().ok();
    }
}

/// How `scq launch` runs (beside the experiment's configuration).
#[derive(Clone, Debug)]
pub struct LaunchOptions {
    /// Show a progress bar and the processes.
    pub progress: bool,
    /// Training episodes between checkpoints (0: none).
    pub checkpoint_every: u64,
    /// Continue from the newest complete checkpoint in the output folder.
    pub resume: bool,
    /// After a crash, resume from the newest complete checkpoint up to this many times.
    pub restart_on_crash: u32,
}

impl Default for LaunchOptions {
    fn default() -> Self {
        LaunchOptions {
            progress: false,
            checkpoint_every: crate::checkpoint::DEFAULT_EVERY,
            resume: false,
            restart_on_crash: 0,
        }
    }
}

/// The process names of a run with `n` agents, as their checkpoint files are named.
fn process_names(n: u8) -> Vec<String> {
    let mut v = vec!["coordinator".to_string(), "env-server".to_string()];
    v.extend((0..n).map(|i| format!("agent-{i}")));
    v
}

/// Launch checkpoint folders of `out`, newest first, with whether each is complete (every
/// process's file is there).
fn launch_checkpoints(out: &Path, n: u8) -> Vec<(PathBuf, bool)> {
    let dirs = crate::checkpoint::checkpoints(out);
    let names = process_names(n);
    dirs.into_iter()
        .map(|d| {
            let complete = names.iter().all(|name| d.join(format!("{name}.ckpt")).is_file());
            (d, complete)
        })
        .collect()
}

/// Keeps the newest two complete checkpoints (and any newer incomplete one being written).
fn prune_checkpoints(out: &Path, n: u8) {
    let mut complete = 0;
    for (dir, is_complete) in launch_checkpoints(out, n) {
        if complete >= 2 || (complete > 0 && !is_complete) {
            let _ = std::fs::remove_dir_all(&dir);
        } else if is_complete {
            complete += 1;
        }
    }
}

/// The newest complete checkpoint whose every file is sealed intact and of this
/// configuration; damaged ones are reported and skipped.
fn newest_launch_checkpoint(out: &Path, n: u8, config_crc: u32) -> Result<PathBuf> {
    let kinds = [
        ("coordinator".to_string(), coordinator::process::COORDINATOR_CHECKPOINT),
        ("env-server".to_string(), env_server::process::ENV_CHECKPOINT),
    ];
    let agents = (0..n).map(|i| (format!("agent-{i}"), agent::process::AGENT_CHECKPOINT));
    let all: Vec<(String, protocol::codec::FileKind)> = kinds.into_iter().chain(agents).collect();
    let mut refusals = Vec::new();
    for (dir, complete) in launch_checkpoints(out, n) {
        if !complete {
            continue;
        }
        let check = || -> Result<(), String> {
            for (name, kind) in &all {
                let path = dir.join(format!("{name}.ckpt"));
                let bytes = std::fs::read(&path).map_err(|e| format!("{}: {e}", path.display()))?;
                let sealed = protocol::codec::open(kind, &bytes).map_err(|e| format!("{}: {e}", path.display()))?;
                if sealed.config_crc != config_crc {
                    return Err(format!(
                        "{}: written by a run of another configuration (resume with the options of the interrupted run)",
                        path.display()
                    ));
                }
            }
            Ok(())
        };
        match check() {
            Ok(()) => return Ok(dir),
            Err(e) => {
                eprintln!("warning: checkpoint {e}; trying an older one");
                refusals.push(e);
            }
        }
    }
    if refusals.is_empty() {
        let finished =
            if out.join("summary.json").exists() { " (the run there finished: its outputs are complete)" } else { "" };
        bail!("no complete checkpoint in {} to resume from{finished}", crate::checkpoint::folder(out).display())
    }
    bail!("no usable checkpoint in {}: {}", crate::checkpoint::folder(out).display(), refusals.join("; "))
}

/// `scq launch`: [`launch_once`], resumed from its newest checkpoint after a crash up to
/// `opts.restart_on_crash` times.
pub fn launch(cfg: &ExperimentConfig, out: &Path, opts: &LaunchOptions) -> Result<LaunchOutput> {
    let mut opts = opts.clone();
    let mut restarts = 0;
    loop {
        match launch_once(cfg, out, &opts) {
            Ok(o) => return Ok(o),
            Err(e) if restarts < opts.restart_on_crash && !e.to_string().starts_with("interrupted") => {
                let crc = protocol::codec::config_crc(&cfg.to_json().to_string());
                if newest_launch_checkpoint(out, cfg.world.predators, crc).is_err() {
                    return Err(e.context("no checkpoint to restart from"));
                }
                restarts += 1;
                eprintln!(
                    "error: {}\nrestarting from the newest checkpoint ({restarts} of {})",
                    crate::error_report(&e),
                    opts.restart_on_crash
                );
                opts.resume = true;
            }
            Err(e) => return Err(e),
        }
    }
}

/// Runs the experiment as processes and waits for it; outputs and `logs/` go into `out`.
pub fn launch_once(cfg: &ExperimentConfig, out: &Path, opts: &LaunchOptions) -> Result<LaunchOutput> {
    let progress = opts.progress;
    let method = cfg.method()?;
    let n = cfg.world.predators;
    // Before any work: the folder is writable and no other run writes into it.
    let _lock = coordinator::outputs::lock_out_dir(out)?;
    let stale = transport::remove_stale_runs();
    if stale.removed_runs > 0 {
        tracing::warn!(
            runs = stale.removed_runs,
            files = stale.removed_files,
            "removed the shared-memory files of earlier runs whose processes are all dead"
        );
    }
    let logs = out.join("logs");
    let run_dir = out.join("run");
    std::fs::create_dir_all(&logs).with_context(|| format!("cannot create {}", logs.display()))?;
    std::fs::create_dir_all(&run_dir)?;
    for stale in ["summary.json", "progress.json"] {
        let _ = std::fs::remove_file(out.join(stale));
    }
    // What would stop a child at start-up is reported here, before any process starts: a rule
    // file is read and checked (and dropped: each agent builds only its own rules).
    if let Some(f) = &cfg.rule_file {
        agent::rule_file::load_rule_file(f, &cfg.world).map_err(|e| anyhow!(e))?;
    }
    let config_crc = protocol::codec::config_crc(&cfg.to_json().to_string());
    let resume_from = if opts.resume {
        Some(newest_launch_checkpoint(out, n, config_crc)?)
    } else {
        let _ = std::fs::remove_dir_all(crate::checkpoint::folder(out));
        None
    };
    let plan = transport::checkpoint::CheckpointPlan {
        root: crate::checkpoint::folder(out),
        config_crc,
        every: opts.checkpoint_every,
        resume_from: resume_from.clone(),
    };
    let run_id = unique_run_id(cfg);
    transport::write_run_owners(run_id, &[std::process::id()]).context("cannot record the run's owner in /dev/shm")?;
    let wait = cfg.ipc.clone();
    let progress_file = out.join("progress.json");

    // One configuration file per process: each gets what it needs, no agent another's rules.
    let coord = CoordinatorProcessConfig {
        run_id,
        seed: cfg.seed,
        agents: n,
        method: method.key().into(),
        schedule: cfg.schedule.clone(),
        starts: starts(cfg)?,
        config: cfg.to_json(),
        out: out.to_path_buf(),
        progress: progress_file.clone(),
        wait: wait.clone(),
        log: logs.join("coordinator.log"),
        checkpoint: plan.clone(),
    };
    write_json(&run_dir.join("coordinator.json"), &coord)?;
    let env = EnvProcessConfig {
        run_id,
        seed: cfg.seed,
        world: cfg.world.clone(),
        wait: wait.clone(),
        log: logs.join("env-server.log"),
        runs: cfg.schedule.runs,
        checkpoint: plan.clone(),
        plan_steps: agent_setup(cfg, 0, run_id, cfg.schedule.runs as usize).eliminates_by_ve()?,
    };
    write_json(&run_dir.join("env-server.json"), &env)?;
    for i in 0..n {
        let a = AgentProcessConfig {
            setup: agent_setup(cfg, i, run_id, cfg.schedule.runs as usize),
            wait: wait.clone(),
            log: logs.join(format!("agent-{i}.log")),
            checkpoint: plan.clone(),
        };
        write_json(&run_dir.join(format!("agent-{i}.json")), &a)?;
    }

    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, stop.clone()).context("cannot install signal handlers")?;
    }
    let session = transport::new_session_token().context("cannot draw the run's session token")?;
    let mut procs: Vec<Process> = Vec::new();
    let mut spawn_all = || -> Result<()> {
        procs.push(spawn(
            "coordinator",
            "scq-coordinator",
            &run_dir.join("coordinator.json"),
            &logs.join("coordinator.log"),
            session,
        )?);
        procs.push(spawn(
            "env-server",
            "scq-env-server",
            &run_dir.join("env-server.json"),
            &logs.join("env-server.log"),
            session,
        )?);
        for i in 0..n {
            let name = format!("agent-{i}");
            procs.push(spawn(
                &name,
                "scq-agent",
                &run_dir.join(format!("{name}.json")),
                &logs.join(format!("{name}.log")),
                session,
            )?);
        }
        Ok(())
    };
    if let Err(e) = spawn_all() {
        stop_all(&mut procs, Duration::from_millis(500));
        remove_run_files(run_id);
        return Err(e);
    }
    let listing: Vec<(String, u32)> = procs.iter().map(|p| (p.name.clone(), p.child.id())).collect();
    if let Some(from) = &resume_from {
        if progress {
            eprintln!("resuming from {}", from.display());
        }
    }
    let mut owners = vec![std::process::id()];
    owners.extend(listing.iter().map(|(_, pid)| *pid));
    if let Err(e) = transport::write_run_owners(run_id, &owners) {
        tracing::warn!("cannot record the run's processes in /dev/shm: {e}");
    }
    if progress {
        for (name, pid) in &listing {
            eprintln!("started {name:<12} pid {pid:<8} log {}", logs.join(format!("{name}.log")).display());
        }
    }

    let mut total = 0;
    let bar = crate::progress::bar(0, &format!("{} launch", method.key()), progress);
    let mut coordinator_done: Option<Instant> = None;
    let mut watch = Watch::default();
    let mut last_prune = Instant::now();
    let result = loop {
        if stop.load(Ordering::Relaxed) {
            break Err(anyhow!("interrupted: stopped every process of the run"));
        }
        let mut failure = watch.check(&procs);
        let busy = watch.busy(&procs);
        for p in procs.iter_mut().filter(|p| p.status.is_none()) {
            match p.child.try_wait() {
                Ok(Some(s)) => {
                    p.status = Some(s);
                    if !s.success() && failure.is_none() {
                        let why = last_error(&p.log).map_or(String::new(), |e| format!(": {e}"));
                        let why = if why.contains("no message for") && !busy.is_empty() {
                            format!("{why} (busy without answering: {})", busy.join(", "))
                        } else {
                            why
                        };
                        failure = Some(format!(
                            "process {} (pid {}) {}{why}; see {}",
                            p.name,
                            p.child.id(),
                            describe(s),
                            p.log.display()
                        ));
                    } else if p.name == "coordinator" {
                        coordinator_done = Some(Instant::now());
                    }
                }
                Ok(None) => {}
                Err(e) => failure = Some(format!("cannot watch process {}: {e}", p.name)),
            }
        }
        if let Some(f) = failure {
            break Err(anyhow!(f));
        }
        if procs.iter().all(|p| p.status.is_some()) {
            break Ok(());
        }
        if let Some(t) = coordinator_done {
            if t.elapsed() > Duration::from_secs(5) {
                let left: Vec<&str> = procs.iter().filter(|p| p.status.is_none()).map(|p| p.name.as_str()).collect();
                break Err(anyhow!("the coordinator finished but {} did not exit", left.join(", ")));
            }
        }
        if let Ok(text) = std::fs::read_to_string(&progress_file) {
            if let Ok(v) = serde_json::from_str::<serde_json::Value>(&text) {
                let t = v["total"].as_u64().unwrap_or(0);
                if t != total {
                    total = t;
                    bar.set_length(t);
                }
                bar.set_position(v["points"].as_u64().unwrap_or(0));
                bar.set_message(format!(
                    "episode {} capture time {:.2}",
                    v["episode"].as_u64().unwrap_or(0),
                    v["capture_time"].as_f64().unwrap_or(0.0)
                ));
            }
        }
        if last_prune.elapsed() >= Duration::from_secs(1) {
            prune_checkpoints(out, n);
            last_prune = Instant::now();
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    bar.finish_and_clear();
    stop_all(&mut procs, Duration::from_secs(1));
    remove_run_files(run_id);
    if let Err(e) = result {
        prune_checkpoints(out, n);
        let resume = match newest_launch_checkpoint(out, n, config_crc) {
            Ok(dir) => format!(
                "; the newest checkpoint is {}: continue with the same command and --resume {}",
                dir.display(),
                out.display()
            ),
            Err(_) => String::new(),
        };
        return Err(anyhow!("{}{resume}", crate::error_report(&e)));
    }
    // The outputs are complete: the checkpoints are of no further use.
    let _ = std::fs::remove_dir_all(crate::checkpoint::folder(out));
    let summary = coordinator::results::read_summary_json(out.join("summary.json"))?;
    Ok(LaunchOutput { summary, processes: listing })
}
