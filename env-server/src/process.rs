//! The env-server process: the [`EnvServer`] state machine in a loop around the transport.

use std::path::PathBuf;

use ::world::WorldConfig;
use protocol::{Control, Endpoint, Header, Heartbeat, Hello, Message};
use serde::{Deserialize, Serialize};
use tracing::info;
use transport::{Transport, TransportError, WaitConfig};

use agent::ve::Topology;

use crate::EnvServer;

/// The env-server process's configuration (written by `scq launch`).
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnvProcessConfig {
    /// Run id of every message.
    pub run_id: u64,
    /// Seed of the experiment.
    pub seed: u64,
    /// The world.
    pub world: WorldConfig,
    /// How to wait.
    pub wait: WaitConfig,
    /// Log file.
    pub log: PathBuf,
    /// Number of runs (lanes of a training phase).
    #[serde(default)]
    pub runs: u16,
    /// Where checkpoints go and where to resume from.
    #[serde(default)]
    pub checkpoint: transport::checkpoint::CheckpointPlan,
    /// Whether to plan each step's variable elimination for the agents (see
    /// [`EnvServer::plan_steps`]), from the topology the coordinator sends: on for agents that
    /// eliminate by VE.
    #[serde(default)]
    pub plan_steps: bool,
    /// With max-plus: the phase's iterations per decision, for counting each step's for the
    /// agents (see [`EnvServer::count_max_plus_iterations`]), from the topology the
    /// coordinator sends.
    #[serde(default)]
    pub max_plus_iterations: Option<u32>,
    /// The experiment's index of this process's run 0: `scq launch --groups` gives each group
    /// of processes its own runs, with their own seeds and worlds (see
    /// [`EnvServer::with_first_run`]).
    #[serde(default)]
    pub first_run: u16,
}

/// The env-server's checkpoint file: per run, its training world.
pub const ENV_CHECKPOINT: protocol::codec::FileKind =
    protocol::codec::FileKind { magic: *b"SCQCKENV", version: 2, name: "env-server checkpoint" };

/// Runs the env-server until the coordinator says shut down.
pub fn run(cfg: &EnvProcessConfig) -> Result<(), String> {
    let agents = cfg.world.predators as usize;
    let mut env = EnvServer::try_new(cfg.run_id, cfg.world.clone(), cfg.seed, cfg.world.predators)
        .map_err(|e| e.to_string())?
        .with_first_run(cfg.first_run);
    let mut t = Transport::open(Endpoint::Env, cfg.run_id, agents, cfg.wait.clone()).map_err(|e| e.to_string())?;
    info!(run_id = format!("{:#x}", cfg.run_id), agents, "env-server started");
    if let Some(path) = cfg.checkpoint.resume_path("env-server") {
        let worlds: Vec<Option<crate::WorldSnapshot>> =
            transport::checkpoint::read(&path, &ENV_CHECKPOINT, cfg.checkpoint.config_crc)?;
        if worlds.len() != cfg.runs as usize {
            return Err(format!("{}: {} runs, this run has {}", path.display(), worlds.len(), cfg.runs));
        }
        for (r, w) in worlds.into_iter().enumerate() {
            if let Some(w) = w {
                env.restore_run_world(r as u16, w).map_err(|e| format!("{}: {e}", path.display()))?;
            }
        }
        info!(from = %path.display(), "resumed from a checkpoint");
    }
    let hello = Hello {
        header: Header::new(cfg.run_id, 0, 0),
        from: Endpoint::Env,
        scopes: vec![],
        reach: vec![],
        rules: 0,
        pid: std::process::id(),
    };
    t.send(Endpoint::Coordinator, &Message::Hello(hello)).map_err(|e| e.to_string())?;
    let mut phases = 0u64;
    // The kind of the phase running (for its "phase done" line).
    let (mut training, mut stages) = (false, 1);
    let mut out = protocol::Outbox::new();
    let heartbeat = std::time::Duration::from_millis(cfg.wait.heartbeat_ms.max(1));
    let mut last_beat = std::time::Instant::now();
    loop {
        let in_phase = env.current_step().is_some();
        if in_phase && last_beat.elapsed() >= heartbeat {
            send_heartbeat(&mut t, cfg.run_id, &env)?;
            last_beat = std::time::Instant::now();
        }
        let msg = if in_phase {
            // Within a phase, wait in heartbeat-long slices and beat between them, so that the
            // coordinator hears from us while the agents work on a long step (many lanes,
            // large tables, a loaded machine): silence then means we are stuck or gone. We
            // give up, as before, after step_timeout_ms without a message.
            // (No clock is read here on the way to a message that comes in time.)
            let mut waited = std::time::Duration::ZERO;
            // Woken once the last awaited agent has sent, not by each agent's actions.
            t.expect_frames(env.awaited_agents());
            loop {
                let slice = heartbeat.min(t.step_timeout().saturating_sub(waited)).max(MIN_SLICE);
                match t.recv_valid(
                    slice,
                    &|| format!("the agents' actions or the next phase ({:?})", env.current_step()),
                    &mut out.spares,
                ) {
                    Err(TransportError::Stalled { who, seconds, waiting_for }) => {
                        waited += std::time::Duration::from_secs_f64(seconds);
                        if waited >= t.step_timeout() {
                            let seconds = waited.as_secs_f64();
                            return Err(TransportError::Stalled { who, seconds, waiting_for }.to_string());
                        }
                        send_heartbeat(&mut t, cfg.run_id, &env)?;
                        last_beat = std::time::Instant::now();
                    }
                    other => break other.map_err(|e| e.to_string())?,
                }
            }
        } else {
            t.expect_frames(1);
            t.recv_valid(
                t.idle_timeout(),
                &|| format!("the agents' actions or the next phase ({:?})", env.current_step()),
                &mut out.spares,
            )
            .map_err(|e| e.to_string())?
        };
        if let Message::Control(c) = &msg {
            match c.control {
                Control::Shutdown => {
                    let switches = transport::process::context_switches().unwrap_or_default();
                    info!(
                        phases,
                        sent = t.sent,
                        frames_sent = t.frames_sent,
                        received = t.received,
                        dropped = t.dropped,
                        yields = t.yields.yields,
                        late_yields = t.yields.late_yields,
                        switches_voluntary = switches.0,
                        switches_involuntary = switches.1,
                        "shutdown"
                    );
                    return Ok(());
                }
                Control::Checkpoint { trained } => {
                    let worlds: Vec<Option<crate::WorldSnapshot>> = (0..cfg.runs).map(|r| env.run_world(r)).collect();
                    let path = cfg.checkpoint.path(trained, "env-server");
                    transport::checkpoint::write(&path, &ENV_CHECKPOINT, cfg.checkpoint.config_crc, &worlds)?;
                    info!(trained, "checkpoint written");
                }
                Control::Export => {}
            }
            continue;
        }
        if let Message::Topology(info) = &msg {
            if cfg.plan_steps || cfg.max_plus_iterations.is_some() {
                let topology = Topology::with_reach(info.actions.clone(), info.scopes.clone(), info.reach.clone())
                    .map_err(|e| format!("the topology from the coordinator: {e}"))?;
                if let Some(iterations) = cfg.max_plus_iterations {
                    env.count_max_plus_iterations(&topology, iterations).map_err(|e| format!("env-server: {e}"))?;
                    info!(iterations, "counting each step's max-plus iterations for the agents");
                }
                if cfg.plan_steps {
                    env.plan_steps(topology).map_err(|e| format!("env-server: {e}"))?;
                    info!("planning each step's elimination for the agents");
                }
            }
            continue;
        }
        if let Message::PhaseStart(p) = &msg {
            training = p.trains();
            stages = p.stages.len();
        }
        env.handle(&msg, &mut out).map_err(|e| format!("env-server: {e}"))?;
        msg.recycle(&mut out.spares);
        for e in out.envelopes() {
            if let Message::PhaseDone(d) = &e.msg {
                phases += 1;
                let episodes: u64 = d.lanes.iter().map(|l| l.episodes as u64).sum();
                let steps: u64 = d.lanes.iter().map(|l| l.steps).sum();
                // `rounds`: the phase's steps as the processes take them (all lanes at once),
                // against `steps`, the lanes' steps summed.
                let rounds = d.header.step;
                let kind = if training { "train" } else { "test" };
                info!(
                    phase = d.header.phase,
                    kind,
                    stages,
                    lanes = d.lanes.len(),
                    episodes,
                    steps,
                    rounds,
                    train_rounds = d.train_rounds,
                    train_steps = d.train_steps,
                    "phase done"
                );
            }
        }
        t.send_all(&mut out).map_err(|e| e.to_string())?;
    }
}

/// The shortest wait slice between heartbeats (a slice of zero would not wait at all).
const MIN_SLICE: std::time::Duration = std::time::Duration::from_millis(1);

/// Tells the coordinator that the env-server is alive, at its current phase and step.
fn send_heartbeat(t: &mut Transport, run_id: u64, env: &EnvServer) -> Result<(), String> {
    let (phase, step) = env.current_step().unwrap_or_default();
    let stages_done = env.stages_done();
    let beat = Heartbeat { header: Header::new(run_id, phase, step), from: Endpoint::Env, stages_done };
    t.send(Endpoint::Coordinator, &Message::Heartbeat(beat)).map_err(|e| e.to_string())
}

impl transport::process::HasProcessCommon for EnvProcessConfig {
    fn log(&self) -> &std::path::Path {
        &self.log
    }
    fn wait(&self) -> &WaitConfig {
        &self.wait
    }
}
