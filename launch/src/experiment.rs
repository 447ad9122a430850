//! Wiring: builds the env-server, the agents and the schedule from an experiment
//! configuration and runs them in one process, delivering their messages through a queue.

use std::collections::VecDeque;
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use agent::generators::Method;
use agent::learner::Agent;
use agent::rules::CompiledRules;
use agent::setup::AgentSetup;
use agent::ve::Topology;
use anyhow::{anyhow, bail, Context, Result};
use coordinator::results::{RunResult, Summary};
use coordinator::schedule::{Schedule, ScheduleConfig, ScheduleState};
use env_server::EnvServer;
use protocol::{AgentId, Endpoint, Envelope, Message, StartConfig};

use crate::config::ExperimentConfig;
use coordinator::policy::PolicyFile;

/// The setup of agent `me` for this experiment (`runs` value tables, messages tagged `run_id`).
pub fn agent_setup(cfg: &ExperimentConfig, me: AgentId, run_id: u64, runs: usize) -> AgentSetup {
    AgentSetup {
        me,
        run_id,
        seed: cfg.seed,
        runs,
        method: cfg.method.clone(),
        world: cfg.world.clone(),
        rules: cfg.rules.clone(),
        learning: cfg.learning.clone(),
        rule_file: cfg.rule_file.clone(),
    }
}

/// The static topology (which agents' rules have which member sets).
pub fn topology(compiled: &[Arc<CompiledRules>]) -> Topology {
    Topology {
        actions: compiled.first().map_or(vec![], |c| c.actions.clone()),
        scopes: compiled.iter().map(|c| c.member_sets()).collect(),
    }
}

/// The starting configurations of the test protocol.
pub fn starts(cfg: &ExperimentConfig) -> Result<Vec<StartConfig>> {
    match &cfg.starts.file {
        Some(f) => Ok(env_server::load_starts(f, &cfg.world)?),
        None => Ok(env_server::random_starts(&cfg.world, cfg.starts.count, cfg.starts.seed)),
    }
}

/// A run id for a seed and method: what tags every message of this experiment.
pub fn run_id(cfg: &ExperimentConfig) -> u64 {
    let m = cfg.method.bytes().fold(0u64, |h, b| h.wrapping_mul(31).wrapping_add(b as u64));
    protocol::derive_seed(cfg.seed, m, 0x5C9)
}

/// All the parts of an experiment in one process.
pub struct InProcess {
    /// The env-server state machine.
    pub env: EnvServer,
    /// One agent state machine per predator.
    pub agents: Vec<Agent>,
    /// The coordinator's schedule.
    pub schedule: Schedule,
    /// Compiled rules (for policy export).
    pub compiled: Vec<Arc<CompiledRules>>,
    queue: VecDeque<Envelope>,
    /// Messages delivered so far.
    pub messages: u64,
}

impl InProcess {
    /// Builds everything for `cfg` with `schedule` (runs = lanes) and test `starts`.
    pub fn new(cfg: &ExperimentConfig, schedule: ScheduleConfig, starts: Vec<StartConfig>) -> Result<InProcess> {
        let id = run_id(cfg);
        let runs = schedule.runs as usize;
        let setups: Vec<AgentSetup> = (0..cfg.world.predators).map(|i| agent_setup(cfg, i, id, runs)).collect();
        let compiled = setups
            .iter()
            .map(|s| s.compile_rules().map(Arc::new).map_err(|e| anyhow!("agent {}: {e}", s.me)))
            .collect::<Result<Vec<_>>>()?;
        let topo = topology(&compiled);
        let agents = setups
            .iter()
            .zip(&compiled)
            .map(|(s, c)| s.build(c.clone(), topo.clone()).map_err(|e| anyhow!("agent {}: {e}", s.me)))
            .collect::<Result<Vec<_>>>()?;
        let env = EnvServer::try_new(id, cfg.world.clone(), cfg.seed, cfg.world.predators)?;
        let schedule = Schedule::new(id, cfg.seed, cfg.world.predators as usize, schedule, starts);
        Ok(InProcess { env, agents, schedule, compiled, queue: VecDeque::new(), messages: 0 })
    }

    /// Runs the next phase to completion; false when the schedule is finished.
    pub fn run_phase(&mut self) -> Result<bool> {
        Ok(self.run_next_phase()?.is_some())
    }

    /// Runs the next phase to completion and says what it was; `None` when finished.
    pub fn run_next_phase(&mut self) -> Result<Option<protocol::PhaseKind>> {
        let Some(start) = self.schedule.next_phase() else {
            if self.schedule.state() != ScheduleState::Finished {
                bail!("the schedule has no next phase but is not finished");
            }
            return Ok(None);
        };
        let kind = start.kind;
        let msg = Message::PhaseStart(start);
        let mut out = Vec::new();
        for a in self.agents.iter_mut() {
            a.on_message(msg.clone(), &mut out).map_err(|e| anyhow!("agent {}: {e}", a.id()))?;
        }
        self.queue.extend(out);
        self.queue.extend(self.env.on_message(&msg)?);
        while let Some(env) = self.queue.pop_front() {
            self.messages += 1;
            match env.to {
                Endpoint::Env => {
                    let out = self.env.on_message(&env.msg)?;
                    self.queue.extend(out);
                }
                Endpoint::Agent(i) => {
                    let agent =
                        self.agents.get_mut(i as usize).ok_or_else(|| anyhow!("message to unknown agent {i}"))?;
                    let mut out = Vec::new();
                    agent.on_message(env.msg, &mut out).map_err(|e| anyhow!("agent {i}: {e}"))?;
                    self.queue.extend(out);
                }
                Endpoint::Coordinator => {
                    if self.schedule.on_message(&env.msg)? {
                        if !self.queue.is_empty() {
                            bail!("{} messages still in flight at the end of a phase", self.queue.len());
                        }
                        return Ok(Some(kind));
                    }
                }
            }
        }
        bail!("the phase stalled: no message in flight and the phase is not done")
    }

    /// Runs every phase, calling `progress` after each.
    pub fn run(&mut self, mut progress: impl FnMut(&Schedule)) -> Result<()> {
        while self.run_phase()? {
            progress(&self.schedule);
        }
        Ok(())
    }

    /// The learned tables, per run, per agent, in definition order.
    pub fn tables(&self) -> Vec<Vec<Vec<f64>>> {
        let per_agent: Vec<Vec<Vec<f64>>> = self.agents.iter().map(|a| a.export_tables()).collect();
        (0..self.schedule.config().runs as usize).map(|r| per_agent.iter().map(|t| t[r].clone()).collect()).collect()
    }

    /// Training steps summed over runs.
    pub fn training_steps(&self) -> u64 {
        self.schedule.results().iter().map(|r| r.training_steps).sum()
    }
}

/// What `scq train` produced.
pub struct TrainOutput {
    /// The summary written to `summary.json`.
    pub summary: Summary,
    /// Per-run results.
    pub runs: Vec<RunResult>,
}

/// Number of Q-values (rules) of a method, as the paper counts them (0 for manual).
pub fn q_values(compiled: &[Arc<CompiledRules>], method: Method) -> u64 {
    if method == Method::Manual {
        0
    } else {
        compiled.iter().map(|c| c.len() as u64).sum()
    }
}

/// `scq train`: runs the experiment in one process and writes every output into `out`.
pub fn train(cfg: &ExperimentConfig, out: &Path, progress: bool) -> Result<TrainOutput> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create output folder {}", out.display()))?;
    let method = cfg.method()?;
    let starts = starts(cfg)?;
    let t0 = Instant::now();
    let mut ip = InProcess::new(cfg, cfg.schedule.clone(), starts)?;
    let bar = crate::progress::bar(ip.schedule.total_points(), &format!("{} training", method.key()), progress);
    ip.run(|s| {
        bar.set_position(s.results().first().map_or(0, |r| r.points.len() as u64));
        if let Some(p) = s.results().first().and_then(|r| r.points.last()) {
            let mean: f64 = s.results().iter().filter_map(|r| r.points.last()).map(|p| p.capture_time).sum::<f64>()
                / s.results().len() as f64;
            bar.set_message(format!("episode {} capture time {mean:.2}", p.episode));
        }
    })?;
    bar.finish_and_clear();
    let wall = t0.elapsed().as_secs_f64();
    let runs = ip.schedule.results().to_vec();
    let tables = ip.tables();
    let summary = coordinator::outputs::write_outputs(
        out,
        &coordinator::outputs::Outputs {
            method: method.key(),
            config: &cfg.to_json(),
            runs: &runs,
            tables: &tables,
            q_values: q_values(&ip.compiled, method),
            wall_seconds: wall,
            final_window: cfg.schedule.final_window,
        },
    )?;
    Ok(TrainOutput { summary, runs })
}

/// The experiment configuration a policy file was learned with.
pub fn policy_config(policy: &PolicyFile) -> Result<ExperimentConfig> {
    let cfg: ExperimentConfig =
        serde_json::from_str(&policy.config_json).context("the policy's embedded configuration is unreadable")?;
    cfg.validate()?;
    Ok(cfg)
}

/// Result of `scq eval`.
#[derive(Debug, serde::Serialize)]
pub struct EvalResult {
    /// Mean capture time over all episodes (a capped episode counts as its cap).
    pub mean_capture_time: f64,
    /// Number of episodes.
    pub episodes: u64,
    /// Episodes that hit the cap.
    pub capped: u64,
}

/// `scq eval`: the greedy policy of a policy file on the given starts.
pub fn eval(
    policy: &PolicyFile,
    starts: Vec<StartConfig>,
    repeats: u32,
    seed: u64,
    max_steps: u32,
) -> Result<EvalResult> {
    let mut cfg = policy_config(policy)?;
    cfg.seed = seed;
    let schedule = ScheduleConfig {
        runs: 1,
        episodes: 0,
        test_repeats: repeats,
        test_max_steps: max_steps,
        ..ScheduleConfig::default()
    };
    schedule.validate("", cfg.world.predators as usize)?;
    let mut ip = InProcess::new(&cfg, schedule, starts)?;
    for (i, (agent, table)) in ip.agents.iter_mut().zip(&policy.tables).enumerate() {
        if table.is_empty() {
            continue;
        }
        let compiled = ip.compiled[i].from_definition_order(table);
        agent.set_table(0, compiled).map_err(|e| anyhow!("policy does not fit its rules: {e}"))?;
    }
    ip.run(|_| {})?;
    let point = ip.schedule.results()[0].points.first().ok_or_else(|| anyhow!("no test point was run"))?;
    Ok(EvalResult {
        mean_capture_time: point.capture_time,
        episodes: point.episodes as u64,
        capped: point.capped as u64,
    })
}
