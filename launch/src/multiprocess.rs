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
    /// Its name (`coordinator`, `env-server`, `agent-0`, …; with several groups,
    /// `group-1/agent-0`, …).
    pub name: String,
    /// Whether it is a coordinator (its group is done when it ends well).
    pub coordinator: bool,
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
    Ok(Process { name: name.into(), coordinator: bin == "scq-coordinator", child, log: log.into(), status: None })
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
    /// Groups of processes side by side, each with its own env-server, agents and
    /// coordinator and its own share of the runs (at most one group per run): on a machine
    /// with a core per group, while one group's env-server steps another's agents decide.
    /// The runs are independent, so the results are the same bits for any number.
    pub groups: usize,
}

impl Default for LaunchOptions {
    fn default() -> Self {
        LaunchOptions {
            progress: false,
            checkpoint_every: crate::checkpoint::DEFAULT_EVERY,
            resume: false,
            restart_on_crash: 0,
            groups: 1,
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

/// One group of processes of a launch: its share of the runs and where it keeps its files.
struct Group {
    /// The experiment's index of the group's first run.
    first_run: u16,
    /// Its runs.
    runs: u16,
    /// Its folder: configurations, checkpoints, progress (the output folder itself when there
    /// is one group).
    dir: PathBuf,
    /// Its processes' logs.
    logs: PathBuf,
    /// Prefix of its process names (empty when there is one group).
    prefix: String,
}

/// The groups of a launch of `runs` runs in (at most) `groups` groups. One group keeps
/// everything in `out` as it always did; several have a folder each under `out/groups/`, named
/// by their number and the count (`1-of-2`), so that a resume with another count finds no
/// checkpoint of its own instead of a group of another split.
fn groups_of(out: &Path, runs: u16, groups: usize) -> Vec<Group> {
    let parts = crate::experiment::split_runs(runs, groups);
    let k_all = parts.len();
    parts
        .into_iter()
        .enumerate()
        .map(|(k, (first_run, runs))| {
            if k_all == 1 {
                Group { first_run, runs, dir: out.to_path_buf(), logs: out.join("logs"), prefix: String::new() }
            } else {
                Group {
                    first_run,
                    runs,
                    dir: out.join("groups").join(crate::checkpoint::group_folder(k + 1, k_all)),
                    logs: out.join("logs").join(format!("group-{}", k + 1)),
                    prefix: format!("group-{}/", k + 1),
                }
            }
        })
        .collect()
}

/// The number of groups an interrupted launch in `out` ran in, if it is not `groups` (from the
/// checkpoints it left).
fn split_there(out: &Path, groups: usize) -> Option<usize> {
    if groups > 1 && !crate::checkpoint::checkpoints(out).is_empty() {
        return Some(1);
    }
    std::fs::read_dir(out.join("groups")).ok()?.flatten().find_map(|e| {
        let (_, of) = crate::checkpoint::parse_group_folder(&e.file_name().to_string_lossy())?;
        let has_checkpoints = !crate::checkpoint::checkpoints(&e.path()).is_empty();
        (of != groups && has_checkpoints).then_some(of)
    })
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
                let groups = groups_of(out, cfg.schedule.runs, opts.groups);
                let several = groups.len() > 1;
                if !groups.iter().all(|g| resume_point(g, several, cfg.world.predators, crc).is_ok()) {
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

/// Runs the experiment as processes and waits for it; outputs and `logs/` go into `out`. With
/// `opts.groups` above one, the runs are split into groups of processes that run side by side
/// and whose results are merged into the outputs one group would write.
pub fn launch_once(cfg: &ExperimentConfig, out: &Path, opts: &LaunchOptions) -> Result<LaunchOutput> {
    let progress = opts.progress;
    let method = cfg.method()?;
    let n = cfg.world.predators;
    let started = Instant::now();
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
    let groups = groups_of(out, cfg.schedule.runs, opts.groups);
    let several = groups.len() > 1;
    for stale in ["summary.json", "progress.json"] {
        let _ = std::fs::remove_file(out.join(stale));
    }
    if !opts.resume {
        // A fresh launch: no checkpoint of an earlier one, however it was split, stays behind.
        let _ = std::fs::remove_dir_all(out.join("groups"));
        let _ = std::fs::remove_dir_all(crate::checkpoint::folder(out));
    }
    // What would stop a child at start-up is reported here, before any process starts: a rule
    // file is read and checked (and dropped: each agent builds only its own rules).
    if let Some(f) = &cfg.rule_file {
        agent::rule_file::load_rule_file(f, &cfg.world).map_err(|e| anyhow!(e))?;
    }
    let config_crc = protocol::codec::config_crc(&cfg.to_json().to_string());
    // A resumed launch in groups does not run again a group that finished before the
    // interruption: its results are written, and read back whole.
    let mut finished = Vec::new();
    let mut resume_from = Vec::new();
    for g in &groups {
        let point = if opts.resume {
            Some(resume_point(g, several, n, config_crc).map_err(|e| match split_there(out, groups.len()) {
                Some(k) => {
                    e.context(format!("the interrupted launch ran in {k} group(s): resume it with --groups {k}"))
                }
                None => e,
            })?)
        } else {
            let _ = std::fs::remove_dir_all(crate::checkpoint::folder(&g.dir));
            None
        };
        finished.push(matches!(point, Some(ResumePoint::Finished(_))));
        resume_from.push(match point {
            Some(ResumePoint::Checkpoint(dir)) => Some(dir),
            _ => None,
        });
    }
    for g in &groups {
        std::fs::create_dir_all(&g.logs).with_context(|| format!("cannot create {}", g.logs.display()))?;
        std::fs::create_dir_all(g.dir.join("run"))
            .with_context(|| format!("cannot create {}", g.dir.join("run").display()))?;
    }
    let base_run_id = unique_run_id(cfg);
    let run_ids: Vec<u64> = (0..groups.len())
        .map(|k| if k == 0 { base_run_id } else { protocol::derive_seed(base_run_id, 0x6E0, k as u64) })
        .collect();
    for &run_id in &run_ids {
        transport::write_run_owners(run_id, &[std::process::id()])
            .context("cannot record the run's owner in /dev/shm")?;
    }
    let wait = cfg.ipc.clone();
    let all_starts = starts(cfg)?;
    let setup = agent_setup(cfg, 0, base_run_id, cfg.schedule.runs as usize);
    let plan_steps = setup.eliminates_by_ve()?;
    let max_plus_iterations = setup.max_plus_iterations()?;

    // One configuration file per process: each gets what it needs, no agent another's rules.
    for (((g, &run_id), resume_from), _) in
        groups.iter().zip(&run_ids).zip(&resume_from).zip(&finished).filter(|(_, &done)| !done)
    {
        let run_dir = g.dir.join("run");
        let plan = transport::checkpoint::CheckpointPlan {
            root: crate::checkpoint::folder(&g.dir),
            config_crc,
            every: opts.checkpoint_every,
            resume_from: resume_from.clone(),
        };
        let schedule = coordinator::schedule::ScheduleConfig { runs: g.runs, ..cfg.schedule.clone() };
        let coord = CoordinatorProcessConfig {
            run_id,
            seed: cfg.seed,
            agents: n,
            method: method.key().into(),
            schedule,
            starts: all_starts.clone(),
            config: cfg.to_json(),
            out: out.to_path_buf(),
            progress: g.dir.join("progress.json"),
            wait: wait.clone(),
            log: g.logs.join("coordinator.log"),
            checkpoint: plan.clone(),
            first_run: g.first_run,
            results: several.then(|| g.dir.join("results.bin")),
        };
        write_json(&run_dir.join("coordinator.json"), &coord)?;
        let env = EnvProcessConfig {
            run_id,
            seed: cfg.seed,
            world: cfg.world.clone(),
            wait: wait.clone(),
            log: g.logs.join("env-server.log"),
            runs: g.runs,
            checkpoint: plan.clone(),
            plan_steps,
            max_plus_iterations,
            first_run: g.first_run,
        };
        write_json(&run_dir.join("env-server.json"), &env)?;
        for i in 0..n {
            let a = AgentProcessConfig {
                setup: agent::setup::AgentSetup {
                    first_run: g.first_run,
                    ..agent_setup(cfg, i, run_id, g.runs as usize)
                },
                wait: wait.clone(),
                log: g.logs.join(format!("agent-{i}.log")),
                checkpoint: plan.clone(),
            };
            write_json(&run_dir.join(format!("agent-{i}.json")), &a)?;
        }
    }

    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, stop.clone()).context("cannot install signal handlers")?;
    }
    let session = transport::new_session_token().context("cannot draw the run's session token")?;
    let mut procs: Vec<Process> = Vec::new();
    // Each group's processes, in the order they start (coordinator first).
    let mut members: Vec<std::ops::Range<usize>> = Vec::new();
    let mut spawn_all = || -> Result<()> {
        for (g, &done) in groups.iter().zip(&finished) {
            let first = procs.len();
            if done {
                members.push(first..first);
                continue;
            }
            let run_dir = g.dir.join("run");
            let mut names =
                vec![("coordinator".to_string(), "scq-coordinator"), ("env-server".to_string(), "scq-env-server")];
            names.extend((0..n).map(|i| (format!("agent-{i}"), "scq-agent")));
            for (name, bin) in names {
                procs.push(spawn(
                    &format!("{}{name}", g.prefix),
                    bin,
                    &run_dir.join(format!("{name}.json")),
                    &g.logs.join(format!("{name}.log")),
                    session,
                )?);
            }
            members.push(first..procs.len());
        }
        Ok(())
    };
    if let Err(e) = spawn_all() {
        stop_all(&mut procs, Duration::from_millis(500));
        for &run_id in &run_ids {
            remove_run_files(run_id);
        }
        return Err(e);
    }
    let listing: Vec<(String, u32)> = procs.iter().map(|p| (p.name.clone(), p.child.id())).collect();
    for from in resume_from.iter().flatten() {
        if progress {
            eprintln!("resuming from {}", from.display());
        }
    }
    for (g, _) in groups.iter().zip(&finished).filter(|(_, &done)| done) {
        if progress {
            eprintln!("{} finished before the interruption: its results are kept", g.dir.display());
        }
    }
    for (range, &run_id) in members.iter().zip(&run_ids) {
        let mut owners = vec![std::process::id()];
        owners.extend(procs[range.clone()].iter().map(|p| p.child.id()));
        if let Err(e) = transport::write_run_owners(run_id, &owners) {
            tracing::warn!("cannot record the run's processes in /dev/shm: {e}");
        }
    }
    if progress {
        for p in &procs {
            eprintln!("started {:<20} pid {:<8} log {}", p.name, p.child.id(), p.log.display());
        }
    }

    let mut total = 0;
    let bar = crate::progress::bar(0, &format!("{} launch", method.key()), progress);
    // Per group: when its coordinator finished well.
    let mut coordinator_done: Vec<Option<Instant>> = vec![None; groups.len()];
    let mut watch = Watch::default();
    let mut last_prune = Instant::now();
    // The groups advance alike: the first one's progress file speaks for all.
    let progress_file = groups[0].dir.join("progress.json");
    let result = loop {
        if stop.load(Ordering::Relaxed) {
            break Err(anyhow!("interrupted: stopped every process of the run"));
        }
        let mut failure = watch.check(&procs);
        let busy = watch.busy(&procs);
        for (k, p) in procs.iter_mut().enumerate().filter(|(_, p)| p.status.is_none()) {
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
                    } else if p.coordinator {
                        if let Some(g) = members.iter().position(|r| r.contains(&k)) {
                            coordinator_done[g] = Some(Instant::now());
                        }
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
        let lingering = coordinator_done.iter().zip(&members).find_map(|(done, range)| {
            let left: Vec<&str> =
                procs[range.clone()].iter().filter(|p| p.status.is_none()).map(|p| p.name.as_str()).collect();
            done.filter(|t| t.elapsed() > Duration::from_secs(5) && !left.is_empty()).map(|_| left.join(", "))
        });
        if let Some(left) = lingering {
            break Err(anyhow!("the coordinator finished but {left} did not exit"));
        }
        if let Ok(text) = std::fs::read_to_string(&progress_file) {
            if let Ok(v) = serde_json::from_str::<serde_json::Value>(&text) {
                let t = v["total"].as_u64().unwrap_or(0);
                if t != total {
                    total = t;
                    bar.set_length(t);
                }
                bar.set_position(v["points"].as_u64().unwrap_or(0));
                let episode = v["episode"].as_u64().unwrap_or(0);
                bar.set_message(match v["capture_time"].as_f64() {
                    Some(c) => format!("episode {episode} capture time {c:.2}"),
                    None => format!("episode {episode}"),
                });
            }
        }
        if last_prune.elapsed() >= Duration::from_secs(1) {
            for g in &groups {
                prune_checkpoints(&g.dir, n);
            }
            last_prune = Instant::now();
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    bar.finish_and_clear();
    stop_all(&mut procs, Duration::from_secs(1));
    for &run_id in &run_ids {
        remove_run_files(run_id);
    }
    if let Err(e) = result {
        let mut newest = Vec::new();
        for g in &groups {
            prune_checkpoints(&g.dir, n);
            newest.push(resume_point(g, several, n, config_crc));
        }
        let resume = if newest.iter().all(Result::is_ok) {
            let dirs: Vec<String> = newest.iter().flatten().map(|p| p.path().display().to_string()).collect();
            let what = if several { "groups resume from" } else { "newest checkpoint is" };
            format!("; the {what} {}: continue with the same command and --resume {}", dirs.join(", "), out.display())
        } else {
            String::new()
        };
        return Err(anyhow!("{}{resume}", crate::error_report(&e)));
    }
    if several {
        merge_groups(cfg, out, &groups, config_crc, started.elapsed().as_secs_f64())?;
        // The outputs are complete: the groups' folders (configurations, checkpoints, results)
        // are of no further use; their logs stay.
        let _ = std::fs::remove_dir_all(out.join("groups"));
    } else {
        // The outputs are complete: the checkpoints are of no further use.
        let _ = std::fs::remove_dir_all(crate::checkpoint::folder(out));
    }
    let summary = coordinator::results::read_summary_json(out.join("summary.json"))?;
    Ok(LaunchOutput { summary, processes: listing })
}

/// The results a group's coordinator wrote (see [`coordinator::process::GroupResults`]).
/// Where a group of an interrupted launch resumes from.
enum ResumePoint {
    /// It had finished: its results file, read back whole (the group is not run again).
    Finished(PathBuf),
    /// Its newest complete checkpoint.
    Checkpoint(PathBuf),
}

impl ResumePoint {
    fn path(&self) -> &Path {
        match self {
            ResumePoint::Finished(p) | ResumePoint::Checkpoint(p) => p,
        }
    }
}

/// Where group `g` resumes from: one rule for `--resume`, the restart after a crash and the
/// hint in the error. Only a launch in groups writes results files.
fn resume_point(g: &Group, several: bool, agents: u8, config_crc: u32) -> Result<ResumePoint> {
    if several && read_group_results(g, config_crc).is_ok() {
        return Ok(ResumePoint::Finished(g.dir.join("results.bin")));
    }
    newest_launch_checkpoint(&g.dir, agents, config_crc).map(ResumePoint::Checkpoint)
}

fn read_group_results(g: &Group, config_crc: u32) -> Result<coordinator::process::GroupResults> {
    let path = g.dir.join("results.bin");
    transport::checkpoint::read(&path, &coordinator::process::GROUP_RESULTS, config_crc).map_err(|e| anyhow!(e))
}

/// Writes the outputs of a launch in groups from the groups' results: the same files `scq
/// train` writes for the whole experiment, runs in the experiment's order.
fn merge_groups(cfg: &ExperimentConfig, out: &Path, groups: &[Group], config_crc: u32, wall: f64) -> Result<()> {
    let (mut runs, mut tables, mut q_values, mut wall_seconds) = (Vec::new(), Vec::new(), 0, wall);
    for g in groups {
        let path = g.dir.join("results.bin");
        let r = read_group_results(g, config_crc)?;
        let expected: Vec<u32> = (g.first_run..g.first_run + g.runs).map(u32::from).collect();
        let got: Vec<u32> = r.runs.iter().map(|x| x.run).collect();
        if got != expected || r.tables.len() != r.runs.len() {
            bail!(
                "{}: holds runs {got:?} with {} tables, this group ran runs {expected:?}",
                path.display(),
                r.tables.len()
            );
        }
        runs.extend(r.runs);
        tables.extend(r.tables);
        q_values = r.q_values;
        // A resumed group counts the time before the interruption too.
        wall_seconds = wall_seconds.max(r.wall_seconds);
    }
    coordinator::outputs::write_outputs(
        out,
        &coordinator::outputs::Outputs {
            method: cfg.method()?.key(),
            config: &cfg.to_json(),
            runs: &runs,
            tables: &tables,
            q_values,
            wall_seconds,
            final_window: cfg.schedule.final_window,
        },
    )?;
    Ok(())
}
