//! The coordinator process: start-up handshake, the schedule, liveness, the results. It
//! learns the member sets of the agents' rules (never the rules) and decides the elimination
//! order and the phases; at the end it collects the learned tables and writes the outputs.

use std::path::PathBuf;
use std::time::Instant;

use protocol::{Control, ControlMsg, Endpoint, Header, Message, TopologyInfo};
use serde::{Deserialize, Serialize};
use tracing::{error, info};
use transport::{Transport, WaitConfig};
use world::{AgentId, StartConfig, NUM_ACTIONS};

use crate::outputs::{write_outputs, Outputs};
use crate::schedule::{Schedule, ScheduleConfig};

/// The coordinator process's configuration (written by `scq launch`).
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CoordinatorProcessConfig {
    /// Run id of every message.
    pub run_id: u64,
    /// Seed of the experiment.
    pub seed: u64,
    /// Number of agents.
    pub agents: u8,
    /// Method key.
    pub method: String,
    /// The schedule.
    pub schedule: ScheduleConfig,
    /// Starting configurations of the test protocol.
    pub starts: Vec<StartConfig>,
    /// The whole experiment configuration (into the outputs).
    pub config: serde_json::Value,
    /// Output folder.
    pub out: PathBuf,
    /// Progress file (`{"points": k, "total": n, "episode": e, "capture_time": c}`), rewritten
    /// after every test point for the launcher's progress bar.
    pub progress: PathBuf,
    /// How to wait.
    pub wait: WaitConfig,
    /// Log file.
    pub log: PathBuf,
    /// When to checkpoint, where, and where to resume from.
    #[serde(default)]
    pub checkpoint: transport::checkpoint::CheckpointPlan,
    /// The experiment's index of this schedule's run 0 (`scq launch --groups`: each group of
    /// processes runs its own runs, with their seeds and test seeds; see
    /// [`Schedule::new_part`]).
    #[serde(default)]
    pub first_run: u16,
    /// Where to write this group's results and learned tables instead of the outputs (a sealed
    /// [`GroupResults`] file, for `scq launch --groups` to merge with the other groups'); none
    /// by default: the coordinator writes the outputs into `out`.
    #[serde(default)]
    pub results: Option<PathBuf>,
}

/// How long the coordinator waits, after sending the shutdown, for the run's other processes
/// to leave before it exits itself.
const SHUTDOWN_LINGER: std::time::Duration = std::time::Duration::from_secs(5);

/// The coordinator's checkpoint file: the schedule's position and the results so far.
pub const COORDINATOR_CHECKPOINT: protocol::codec::FileKind =
    protocol::codec::FileKind { magic: *b"SCQCKCRD", version: 1, name: "coordinator checkpoint" };

/// What the coordinator's checkpoint holds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CoordinatorCheckpoint {
    /// Where the schedule stands.
    pub progress: crate::schedule::ScheduleProgress,
    /// Every run's results so far.
    pub results: Vec<crate::results::RunResult>,
    /// Wall time of the experiment so far.
    pub wall_seconds: f64,
}

/// What the coordinator of one group of `scq launch --groups` writes instead of the outputs:
/// its runs' results and learned tables, which the launcher merges with the other groups'
/// into the outputs `scq train` writes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GroupResults {
    /// The group's runs (their `run` fields are the experiment's run indices).
    pub runs: Vec<crate::results::RunResult>,
    /// Per run, per agent: learned values in definition order.
    pub tables: Vec<Vec<Vec<f64>>>,
    /// Number of rules (Q-values) of the method.
    pub q_values: u64,
    /// Wall time of the group so far (resumed time included).
    pub wall_seconds: f64,
}

/// The file kind of [`GroupResults`].
pub const GROUP_RESULTS: protocol::codec::FileKind =
    protocol::codec::FileKind { magic: *b"SCQGROUP", version: 1, name: "launch group results" };

impl transport::process::HasProcessCommon for CoordinatorProcessConfig {
    fn log(&self) -> &std::path::Path {
        &self.log
    }
    fn wait(&self) -> &WaitConfig {
        &self.wait
    }
}

fn recv(t: &mut Transport, timeout: std::time::Duration, what: &dyn Fn() -> String) -> Result<Message, String> {
    recv_with_beats(t, timeout, what, &mut |_| {})
}

/// Like [`recv`], with every heartbeat passed to `beat`.
fn recv_with_beats(
    t: &mut Transport,
    timeout: std::time::Duration,
    what: &dyn Fn() -> String,
    beat: &mut dyn FnMut(&protocol::Heartbeat),
) -> Result<Message, String> {
    loop {
        // Coordinator messages carry no lane arrays worth recycling.
        match t.recv_valid(timeout, what, &mut protocol::Spares::default()) {
            Ok(Message::Heartbeat(h)) => beat(&h),
            other => return other.map_err(|e| e.to_string()),
        }
    }
}

/// Writes where the schedule stands, with the running phase's first `stages_done` stages
/// counted as done (the capture time is the last test point's).
fn write_progress(cfg: &CoordinatorProcessConfig, s: &Schedule, stages_done: u32) {
    let (points, trained) = s.progress_within_phase(stages_done);
    let last: Vec<f64> = s.results().iter().filter_map(|r| r.points.last().map(|p| p.capture_time)).collect();
    // Null until a phase with a test point has ended (test points are known at a phase's end).
    let mean = (!last.is_empty()).then(|| last.iter().sum::<f64>() / last.len() as f64);
    let json =
        serde_json::json!({"points": points, "total": s.total_points(), "episode": trained, "capture_time": mean});
    let tmp = cfg.progress.with_extension("tmp");
    if std::fs::write(&tmp, json.to_string()).and_then(|_| std::fs::rename(&tmp, &cfg.progress)).is_err() {
        error!("cannot write the progress file {}", cfg.progress.display());
    }
}

/// Runs the whole experiment.
pub fn run(cfg: &CoordinatorProcessConfig) -> Result<(), String> {
    let n = cfg.agents as usize;
    let started = Instant::now();
    let mut t = Transport::open(Endpoint::Coordinator, cfg.run_id, n, cfg.wait.clone()).map_err(|e| e.to_string())?;
    info!(run_id = format!("{:#x}", cfg.run_id), agents = n, method = cfg.method, "coordinator started");
    // Start-up: every process says hello; agents bring the member sets of their rules.
    let mut env_ready = false;
    let mut scopes: Vec<Option<Vec<Vec<AgentId>>>> = vec![None; n];
    let mut reach: Vec<Vec<u32>> = vec![Vec::new(); n];
    let mut rules = 0u64;
    while !env_ready || scopes.iter().any(Option::is_none) {
        let missing = || {
            let mut m: Vec<String> = (0..n).filter(|&i| scopes[i].is_none()).map(|i| format!("agent-{i}")).collect();
            if !env_ready {
                m.push("env-server".into());
            }
            format!("hello from {}", m.join(", "))
        };
        let idle = t.idle_timeout();
        match recv(&mut t, idle, &missing)? {
            Message::Hello(h) => {
                info!(from = %h.from, pid = h.pid, rules = h.rules, "hello");
                match h.from {
                    Endpoint::Env => env_ready = true,
                    Endpoint::Agent(i) if (i as usize) < n => {
                        if h.reach.len() != h.scopes.len() {
                            return Err(format!(
                                "hello from agent-{i}: {} reaches for {} member sets",
                                h.reach.len(),
                                h.scopes.len()
                            ));
                        }
                        rules += h.rules;
                        scopes[i as usize] = Some(h.scopes);
                        reach[i as usize] = h.reach;
                    }
                    other => return Err(format!("hello from unexpected {other}")),
                }
            }
            other => return Err(format!("expected hello, got {} from {}", other.kind(), other.from())),
        }
    }
    let header = Header::new(cfg.run_id, 0, 0);
    let topology = TopologyInfo {
        header,
        actions: vec![NUM_ACTIONS as u8; n],
        scopes: scopes.into_iter().map(Option::unwrap_or_default).collect(),
        reach,
    };
    for i in 0..n as AgentId {
        t.send(Endpoint::Agent(i), &Message::Topology(topology.clone())).map_err(|e| e.to_string())?;
    }
    // The env-server plans each step's elimination from it (when the agents eliminate by VE).
    t.send(Endpoint::Env, &Message::Topology(topology.clone())).map_err(|e| e.to_string())?;
    let mut schedule =
        Schedule::new_part(cfg.run_id, cfg.seed, n, cfg.schedule.clone(), cfg.starts.clone(), cfg.first_run);
    schedule.set_default_order(crate::schedule::min_degree_order(&topology.scopes));
    info!(order = ?schedule.order(), "elimination order");
    let mut wall_before = 0.0;
    if let Some(path) = cfg.checkpoint.resume_path("coordinator") {
        let c: CoordinatorCheckpoint =
            transport::checkpoint::read(&path, &COORDINATOR_CHECKPOINT, cfg.checkpoint.config_crc)?;
        schedule.restore(c.progress, c.results).map_err(|e| format!("{}: {e}", path.display()))?;
        wall_before = c.wall_seconds;
        info!(from = %path.display(), episode = schedule.trained(), "resumed from a checkpoint");
    }
    write_progress(cfg, &schedule, 0);
    let every = cfg.checkpoint.every;
    // Every run goes through the stages of a phase at its own pace (a round costs about the
    // same whatever lanes it carries); the results are those of one stage a phase.
    schedule.set_stages_per_phase(u32::MAX, every);
    while let Some(phase) = schedule.next_phase() {
        let trained_before = schedule.trained();
        let points_before = schedule.results().first().map_or(0, |r| r.points.len());
        let (p, stages, lanes) = (phase.header.phase, phase.stages.len(), phase.lanes.len());
        let msg = Message::PhaseStart(phase);
        for i in 0..n as AgentId {
            t.send(Endpoint::Agent(i), &msg).map_err(|e| e.to_string())?;
        }
        t.send(Endpoint::Env, &msg).map_err(|e| e.to_string())?;
        // Within a phase of several stages, the env-server's heartbeats tell how far every run
        // has got.
        let mut shown = 0;
        loop {
            // The env-server's heartbeats keep this wait short even in long phases.
            let step = t.step_timeout();
            let what = || format!("the env-server and the agents in phase {p} ({stages} stages, {lanes} lanes)");
            let m = recv_with_beats(&mut t, step, &what, &mut |h| {
                if h.header.phase == p && h.stages_done > shown && (h.stages_done as usize) < stages {
                    shown = h.stages_done;
                    write_progress(cfg, &schedule, shown);
                }
            })?;
            if schedule.on_message(&m).map_err(|e| e.to_string())? {
                break;
            }
        }
        let points = schedule.results().first().map_or(0, |r| r.points.len());
        for k in points_before..points {
            let at = |r: &crate::results::RunResult| r.points.get(k).map(|p| (p.episode, p.capture_time));
            let (mut episode, mut sum) = (0, 0.0);
            for (e, c) in schedule.results().iter().filter_map(at) {
                (episode, sum) = (e, sum + c);
            }
            let mean = sum / schedule.results().len() as f64;
            info!(episode, capture_time = format!("{mean:.3}"), "test point");
        }
        if points > points_before {
            write_progress(cfg, &schedule, 0);
        }
        // The same boundaries as `scq train`'s checkpoints. Every process saves its own state
        // before it takes the next phase (messages from here to each process stay in order).
        let trained = schedule.trained();
        if schedule.checkpoint_due(every, trained_before) {
            let m = Message::Control(ControlMsg { header, control: Control::Checkpoint { trained } });
            t.send(Endpoint::Env, &m).map_err(|e| e.to_string())?;
            for i in 0..n as AgentId {
                t.send(Endpoint::Agent(i), &m).map_err(|e| e.to_string())?;
            }
            let own = CoordinatorCheckpoint {
                progress: schedule.progress(),
                results: schedule.results().to_vec(),
                wall_seconds: wall_before + started.elapsed().as_secs_f64(),
            };
            let path = cfg.checkpoint.path(trained, "coordinator");
            transport::checkpoint::write(&path, &COORDINATOR_CHECKPOINT, cfg.checkpoint.config_crc, &own)?;
            info!(trained, "checkpoint requested and written");
        }
    }
    // The end: collect the learned tables, write the outputs, send everyone home.
    for i in 0..n as AgentId {
        let m = Message::Control(ControlMsg { header, control: Control::Export });
        t.send(Endpoint::Agent(i), &m).map_err(|e| e.to_string())?;
    }
    let mut per_agent: Vec<Option<Vec<Vec<f64>>>> = vec![None; n];
    while per_agent.iter().any(Option::is_none) {
        let idle = t.idle_timeout();
        match recv(&mut t, idle, &|| "the learned tables".into())? {
            Message::Tables(tb) if (tb.from as usize) < n && tb.tables.len() == cfg.schedule.runs as usize => {
                per_agent[tb.from as usize] = Some(tb.tables)
            }
            other => return Err(format!("expected tables, got {} from {}", other.kind(), other.from())),
        }
    }
    let per_agent: Vec<Vec<Vec<f64>>> = per_agent.into_iter().map(Option::unwrap_or_default).collect();
    let tables: Vec<Vec<Vec<f64>>> =
        (0..cfg.schedule.runs as usize).map(|r| per_agent.iter().map(|t| t[r].clone()).collect()).collect();
    let q_values = if cfg.method == "manual" { 0 } else { rules };
    let wall_seconds = wall_before + started.elapsed().as_secs_f64();
    if let Some(path) = &cfg.results {
        // One group of several: the launcher merges the groups' results into the outputs.
        let group = GroupResults { runs: schedule.results().to_vec(), tables, q_values, wall_seconds };
        transport::checkpoint::write(path, &GROUP_RESULTS, cfg.checkpoint.config_crc, &group)?;
        info!(runs = group.runs.len(), path = %path.display(), "group results written");
    } else {
        let summary = write_outputs(
            &cfg.out,
            &Outputs {
                method: &cfg.method,
                config: &cfg.config,
                runs: schedule.results(),
                tables: &tables,
                q_values,
                wall_seconds,
                final_window: cfg.schedule.final_window,
            },
        )
        .map_err(|e| e.to_string())?;
        info!(capture_time = summary.final_capture_time_mean, sd = summary.final_capture_time_sd, "results written");
    }
    let bye = Message::Control(ControlMsg { header, control: Control::Shutdown });
    t.send(Endpoint::Env, &bye).map_err(|e| e.to_string())?;
    for i in 0..n as AgentId {
        t.send(Endpoint::Agent(i), &bye).map_err(|e| e.to_string())?;
    }
    // Keep the publishers until every process has read its shutdown (see `Transport::linger`).
    let lingering = t.linger(SHUTDOWN_LINGER);
    if lingering > 0 {
        tracing::warn!(lingering, "processes of the run still alive {:?} after the shutdown", SHUTDOWN_LINGER);
    }
    let switches = transport::process::context_switches().unwrap_or_default();
    info!(
        sent = t.sent,
        frames_sent = t.frames_sent,
        received = t.received,
        dropped = t.dropped,
        yields = t.yields.yields,
        late_yields = t.yields.late_yields,
        switches_voluntary = switches.0,
        switches_involuntary = switches.1,
        seconds = started.elapsed().as_secs_f64(),
        "shutdown"
    );
    Ok(())
}
