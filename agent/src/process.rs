//! The agent process: builds only its own rules, announces their member sets, and runs the
//! [`Agent`] state machine in a loop around the transport.

use std::path::PathBuf;
use std::sync::Arc;

use protocol::alloc_count::SteadyCount;
use protocol::{Control, Endpoint, Header, Hello, Message, Spares, Tables};
use serde::{Deserialize, Serialize};
use tracing::info;
use transport::{Transport, WaitConfig};

use crate::learner::Agent;
use crate::setup::AgentSetup;
use crate::ve::Topology;

/// The agent process's configuration (written by `scq launch`).
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AgentProcessConfig {
    /// What the agent is.
    pub setup: AgentSetup,
    /// How to wait.
    pub wait: WaitConfig,
    /// Log file.
    pub log: PathBuf,
    /// Where checkpoints go and where to resume from.
    #[serde(default)]
    pub checkpoint: transport::checkpoint::CheckpointPlan,
}

/// The agent's checkpoint file: per run, its values and exploration stream.
pub const AGENT_CHECKPOINT: protocol::codec::FileKind =
    protocol::codec::FileKind { magic: *b"SCQCKAGT", version: 1, name: "agent checkpoint" };

/// What an agent's checkpoint holds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AgentCheckpoint {
    /// The agent.
    pub me: u8,
    /// Per run of the experiment.
    pub runs: Vec<crate::learner::AgentRunSnapshot>,
}

impl transport::process::HasProcessCommon for AgentProcessConfig {
    fn log(&self) -> &std::path::Path {
        &self.log
    }
    fn wait(&self) -> &WaitConfig {
        &self.wait
    }
}

fn recv(t: &mut Transport, timeout: std::time::Duration, what: &str, spares: &mut Spares) -> Result<Message, String> {
    t.recv_valid(timeout, &|| what.to_string(), spares).map_err(|e| e.to_string())
}

/// Runs one agent until the coordinator says shut down.
pub fn run(cfg: &AgentProcessConfig) -> Result<(), String> {
    let s = &cfg.setup;
    let me = Endpoint::Agent(s.me);
    let agents = s.world.predators as usize;
    let mut t = Transport::open(me, s.run_id, agents, cfg.wait.clone()).map_err(|e| e.to_string())?;
    let rules = Arc::new(s.compile_rules().map_err(|e| e.to_string())?);
    info!(agent = s.me, method = s.method, rules = rules.len(), runs = s.runs, "agent started with its own rules");
    let hello = Hello {
        header: Header::new(s.run_id, 0, 0),
        from: me,
        scopes: rules.member_sets(),
        reach: rules.scope_reach.clone(),
        rules: rules.len() as u64,
        pid: std::process::id(),
    };
    t.send(Endpoint::Coordinator, &Message::Hello(hello)).map_err(|e| e.to_string())?;
    let mut early = Vec::new();
    let topology = loop {
        let idle = t.idle_timeout();
        match recv(&mut t, idle, "the topology from the coordinator", &mut Spares::default())? {
            Message::Topology(info) => {
                break Topology::with_reach(info.actions, info.scopes, info.reach)?;
            }
            other => early.push(other),
        }
    };
    let mut agent: Agent = s.build(rules.clone(), topology).map_err(|e| e.to_string())?;
    // Between processes a hop costs a wake-up: the env gets my strategy without waiting for
    // the backward pass, or it rides with my payoffs to the agent that fixes my action.
    agent.set_strategies(true);
    agent.set_riding(true);
    info!(members = ?agent.rules().map(|r| r.members.clone()), "topology received");
    let name = format!("agent-{}", s.me);
    if let Some(path) = cfg.checkpoint.resume_path(&name) {
        let c: AgentCheckpoint = transport::checkpoint::read(&path, &AGENT_CHECKPOINT, cfg.checkpoint.config_crc)?;
        if c.me != s.me || c.runs.len() != s.runs {
            return Err(format!(
                "{}: agent {} with {} runs, this is agent {} with {}",
                path.display(),
                c.me,
                c.runs.len(),
                s.me,
                s.runs
            ));
        }
        for (r, snapshot) in c.runs.into_iter().enumerate() {
            agent.restore_run(r, snapshot).map_err(|e| format!("{}: {e}", path.display()))?;
        }
        info!(from = %path.display(), "resumed from a checkpoint");
    }
    let mut out = protocol::Outbox::new();
    let mut steady = SteadyCount::default();
    let mut phases = 0u64;
    let mut pending = early.into_iter();
    loop {
        let mut msg = match pending.next() {
            Some(m) => m,
            None if agent.in_phase() => {
                let step = t.step_timeout();
                recv(&mut t, step, "the next message of the step", &mut out.spares)?
            }
            None => {
                let idle = t.idle_timeout();
                recv(&mut t, idle, "the next phase", &mut out.spares)?
            }
        };
        match &mut msg {
            Message::Control(c) => match c.control {
                Control::Shutdown => {
                    steady.close(agent.steps_done(), t.library_allocations);
                    // After the steady count is closed: reading the counts allocates.
                    let switches = transport::process::context_switches().unwrap_or_default();
                    info!(
                        phases,
                        agent_steps = agent.steps_done(),
                        sent = t.sent,
                        frames_sent = t.frames_sent,
                        received = t.received,
                        dropped = t.dropped,
                        wake_ups = t.wake_ups.0,
                        wake_ups_skipped = t.wake_ups.1,
                        inbox_looks = t.looks,
                        yields = t.yields.yields,
                        late_yields = t.yields.late_yields,
                        wake_ups_deferred = t.wake_ups_deferred,
                        switches_voluntary = switches.0,
                        switches_involuntary = switches.1,
                        steady_steps = steady.steps,
                        steady_allocations = steady.allocations,
                        steady_iceoryx2_allocations = steady.excluded,
                        allocations = protocol::alloc_count::allocations(),
                        "shutdown; own allocations per training step in steady state: {} (iceoryx2's sample loans and node listings apart)",
                        steady.per_step().map_or("not measured".into(), |a| format!("{a:.4}"))
                    );
                    return Ok(());
                }
                Control::Checkpoint { trained } => {
                    let runs = (0..s.runs)
                        .map(|r| agent.run_snapshot(r))
                        .collect::<Result<Vec<_>, _>>()
                        .map_err(|e| e.to_string())?;
                    let path = cfg.checkpoint.path(trained, &name);
                    transport::checkpoint::write(
                        &path,
                        &AGENT_CHECKPOINT,
                        cfg.checkpoint.config_crc,
                        &AgentCheckpoint { me: s.me, runs },
                    )?;
                    info!(trained, "checkpoint written");
                }
                Control::Export => {
                    let tables = Tables { header: c.header, from: s.me, tables: agent.export_tables() };
                    t.send(Endpoint::Coordinator, &Message::Tables(tables)).map_err(|e| e.to_string())?;
                    info!("learned tables sent to the coordinator");
                }
            },
            Message::PhaseStart(p) => {
                info!(phase = p.header.phase, stages = p.stages.len(), lanes = p.lanes.len(), "phase");
                steady.phase_start(p.trains(), agent.steps_done(), t.library_allocations);
                phases += 1;
                agent.on_message(&mut msg, &mut out).map_err(|e| format!("agent {}: {e}", s.me))?;
            }
            _ => {
                agent.on_message(&mut msg, &mut out).map_err(|e| format!("agent {}: {e}", s.me))?;
                msg.recycle(&mut out.spares);
            }
        }
        t.send_all(&mut out).map_err(|e| e.to_string())?;
        if !agent.in_phase() {
            // The phase is over: what comes before the next (a checkpoint) is not a step's.
            steady.close(agent.steps_done(), t.library_allocations);
        }
    }
}
