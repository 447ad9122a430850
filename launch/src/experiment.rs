//! Wiring: builds the env-server, the agents and the schedule from an experiment
//! configuration and runs them in one process, delivering their messages through the one
//! in-process [`Router`].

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
use protocol::{Endpoint, Flow, Message, Node, RouteError, Router};
use world::{AgentId, StartConfig};

use crate::config::ExperimentConfig;
use coordinator::policy::PolicyFile;

/// The setup of agent `me` for this experiment (`runs` value tables, messages tagged `run_id`).
pub fn agent_setup(cfg: &ExperimentConfig, me: AgentId, run_id: u64, runs: usize) -> AgentSetup {
    AgentSetup {
        me,
        run_id,
        seed: cfg.seed,
        runs,
        first_run: 0,
        method: cfg.method.clone(),
        world: cfg.world.clone(),
        rules: cfg.rules.clone(),
        learning: cfg.learning.clone(),
        rule_file: cfg.rule_file.clone(),
    }
}

/// The static topology (which agents' rules have which member sets).
pub fn topology(compiled: &[Arc<CompiledRules>]) -> Topology {
    Topology::of(compiled.first().map_or(vec![], |c| c.actions.clone()), compiled)
}

/// The starting configurations of the test protocol.
pub fn starts(cfg: &ExperimentConfig) -> Result<Vec<StartConfig>> {
    match &cfg.starts.file {
        Some(f) => {
            let starts = env_server::load_starts(f, &cfg.world)?;
            cfg.schedule.check_test_lanes("schedule.", starts.len()).with_context(|| format!("{}", f.display()))?;
            Ok(starts)
        }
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
    /// Delivers the nodes' messages; its outbox's spare buffers circulate between them.
    router: Router,
}

impl InProcess {
    /// Builds everything for `cfg` with `schedule` (runs = lanes) and test `starts`.
    pub fn new(cfg: &ExperimentConfig, schedule: ScheduleConfig, starts: Vec<StartConfig>) -> Result<InProcess> {
        let compiled = compile_all(cfg)?;
        Self::part(cfg, schedule, starts, compiled, 0)
    }

    /// Builds one part of an experiment: its `schedule.runs` runs are the runs
    /// `first_run..first_run + schedule.runs` of the whole (same seeds, worlds and test
    /// episodes), with the agents' rules already compiled (shared between parts).
    pub fn part(
        cfg: &ExperimentConfig,
        schedule: ScheduleConfig,
        starts: Vec<StartConfig>,
        compiled: Vec<Arc<CompiledRules>>,
        first_run: u16,
    ) -> Result<InProcess> {
        let id = run_id(cfg);
        let runs = schedule.runs as usize;
        let topo = topology(&compiled);
        let agents = (0..cfg.world.predators)
            .zip(&compiled)
            .map(|(i, c)| {
                let s = AgentSetup { first_run, ..agent_setup(cfg, i, id, runs) };
                s.build(c.clone(), topo.clone()).map_err(|e| anyhow!("agent {i}: {e}"))
            })
            .collect::<Result<Vec<_>>>()?;
        let mut env =
            EnvServer::try_new(id, cfg.world.clone(), cfg.seed, cfg.world.predators)?.with_first_run(first_run);
        let setup = agent_setup(cfg, 0, id, runs);
        if setup.eliminates_by_ve()? {
            env.plan_steps(topo.clone())?;
        }
        if let Some(iterations) = setup.max_plus_iterations()? {
            env.count_max_plus_iterations(&topo, iterations)?;
        }
        let mut schedule = Schedule::new_part(id, cfg.seed, cfg.world.predators as usize, schedule, starts, first_run);
        schedule.set_default_order(coordinator::schedule::min_degree_order(&topo.scopes));
        Ok(InProcess { env, agents, schedule, compiled, router: Router::new() })
    }

    /// Runs the next phase to completion; false when the schedule is finished.
    pub fn run_phase(&mut self) -> Result<bool> {
        Ok(self.run_next_phase()?.is_some())
    }

    /// Runs the next phase to completion and says what it was (for a phase of several stages,
    /// its first training stage, if any); `None` when finished.
    pub fn run_next_phase(&mut self) -> Result<Option<protocol::PhaseKind>> {
        self.run_next_phase_with(|_| true)
    }

    /// Like [`InProcess::run_next_phase`], with every message passed to `pass` before it is
    /// delivered: `pass` may change it, or drop it by returning false. For fault injection
    /// (what a process does with a corrupted or lost message); `|_| true` is the plain run.
    pub fn run_next_phase_with(
        &mut self,
        mut pass: impl FnMut(&mut protocol::Envelope) -> bool,
    ) -> Result<Option<protocol::PhaseKind>> {
        let Some(start) = self.schedule.next_phase() else {
            if self.schedule.state() != ScheduleState::Finished {
                bail!("the schedule has no next phase but is not finished");
            }
            return Ok(None);
        };
        // What a phase of several stages was: training if some stage trains.
        let kind = start.stages.iter().copied().find(|k| matches!(k, protocol::PhaseKind::Train { .. }));
        let kind = kind.unwrap_or(start.stages[0]);
        let mut msg = Message::PhaseStart(start);
        let InProcess { env, agents, schedule, router, .. } = self;
        for a in agents.iter_mut() {
            a.on(&mut msg, &mut router.outbox).map_err(|e| anyhow!("agent {}: {e}", a.id()))?;
        }
        env.on(&mut msg, &mut router.outbox)?;
        router
            .run(|envelope, out| -> Result<Flow> {
                if !pass(envelope) {
                    return Ok(Flow::Continue);
                }
                match envelope.to {
                    Endpoint::Env => env.on(&mut envelope.msg, out)?,
                    Endpoint::Agent(i) => {
                        let agent =
                            agents.get_mut(i as usize).ok_or_else(|| anyhow!("message to unknown agent {i}"))?;
                        agent.on(&mut envelope.msg, out).map_err(|e| anyhow!("agent {i}: {e}"))?;
                    }
                    Endpoint::Coordinator => {
                        if schedule.on_message(&envelope.msg)? {
                            return Ok(Flow::Done);
                        }
                    }
                }
                Ok(Flow::Continue)
            })
            .map_err(|e| match e {
                RouteError::Node(e) => e,
                RouteError::Stalled => anyhow!("the phase stalled: no message in flight and the phase is not done"),
                RouteError::InFlight(n) => anyhow!("{n} messages still in flight at the end of a phase"),
            })?;
        Ok(Some(kind))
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

/// Every agent's compiled rules for `cfg` (each agent builds only its own).
pub fn compile_all(cfg: &ExperimentConfig) -> Result<Vec<Arc<CompiledRules>>> {
    (0..cfg.world.predators)
        .map(|i| {
            let s = agent_setup(cfg, i, run_id(cfg), 0);
            s.compile_rules().map(Arc::new).map_err(|e| anyhow!("agent {i}: {e}"))
        })
        .collect()
}

/// The number of worker threads to use: `requested`, or every core of the machine.
pub fn thread_count(requested: Option<usize>) -> usize {
    requested.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get())).max(1)
}

/// Splits `runs` runs into at most `parts` contiguous groups of nearly equal size:
/// `(first_run, runs)` each.
pub fn split_runs(runs: u16, parts: usize) -> Vec<(u16, u16)> {
    let parts = parts.clamp(1, runs.max(1) as usize) as u16;
    let (base, extra) = (runs / parts, runs % parts);
    let mut first = 0;
    (0..parts)
        .map(|p| {
            let n = base + u16::from(p < extra);
            let part = (first, n);
            first += n;
            part
        })
        .collect()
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

/// How `scq train` runs (beside the experiment's configuration, which decides its results).
#[derive(Clone, Debug)]
pub struct TrainOptions {
    /// Show a progress bar.
    pub progress: bool,
    /// Draw the progress bar among these (a reproduction's cells side by side).
    pub bars: Option<indicatif::MultiProgress>,
    /// Worker threads (default: one per core).
    pub threads: Option<usize>,
    /// Training episodes between checkpoints (0: none); see [`crate::checkpoint`].
    pub checkpoint_every: u64,
    /// Continue from the newest complete checkpoint in the output folder.
    pub resume: bool,
}

impl Default for TrainOptions {
    fn default() -> Self {
        TrainOptions {
            progress: false,
            bars: None,
            threads: None,
            checkpoint_every: crate::checkpoint::DEFAULT_EVERY,
            resume: false,
        }
    }
}

/// `scq train`: runs the experiment in this process and writes every output into `out`. The
/// runs are split into `threads` parts (default: one per core) that train side by side; the
/// results are the same for any thread count. Checkpoints are written into `out` as it goes
/// and removed once the outputs are written; with `resume`, the run continues from the newest
/// complete one (same bits as a run never interrupted).
pub fn train(cfg: &ExperimentConfig, out: &Path, opts: &TrainOptions) -> Result<TrainOutput> {
    // Before any work: the folder is writable and no other run writes into it.
    let _lock = coordinator::outputs::lock_out_dir(out)?;
    let method = cfg.method()?;
    let starts = starts(cfg)?;
    let t0 = Instant::now();
    let config_json = cfg.to_json().to_string();
    let total_runs = cfg.schedule.runs;
    let resumed = if opts.resume {
        let found = crate::checkpoint::load_newest(out, &config_json, total_runs)?;
        if found.is_none() {
            let finished = if out.join("summary.json").exists() {
                " (the run there finished: its outputs are complete)"
            } else {
                ""
            };
            bail!("no complete checkpoint in {} to resume from{finished}", crate::checkpoint::folder(out).display());
        }
        found
    } else {
        let _ = std::fs::remove_dir_all(crate::checkpoint::folder(out));
        None
    };
    let wall_before = resumed.as_ref().map_or(0.0, |r| r.2);
    let compiled = compile_all(cfg)?;
    let parts = split_runs(cfg.schedule.runs, thread_count(opts.threads));
    let total_points = cfg.schedule.episodes.div_ceil(cfg.schedule.test_interval) + 1;
    let bar =
        crate::progress::bar_in(opts.bars.as_ref(), total_points, &format!("{} training", method.key()), opts.progress);
    let checkpoint_lock = std::sync::Mutex::new(());
    let every = opts.checkpoint_every;
    let results: Vec<Result<InProcess>> = std::thread::scope(|scope| {
        let handles: Vec<_> = parts
            .iter()
            .enumerate()
            .map(|(k, &(first_run, runs))| {
                let schedule = ScheduleConfig { runs, ..cfg.schedule.clone() };
                let (starts, compiled, bar) = (starts.clone(), compiled.clone(), &bar);
                let (resumed, config_json, checkpoint_lock) = (&resumed, &config_json, &checkpoint_lock);
                scope.spawn(move || -> Result<InProcess> {
                    let mut ip = InProcess::part(cfg, schedule, starts, compiled, first_run)?;
                    if let Some((progress, runs, _)) = resumed {
                        crate::checkpoint::restore_part(&mut ip, *progress, runs, first_run)?;
                    }
                    loop {
                        let before = ip.schedule.trained();
                        if !ip.run_phase()? {
                            break;
                        }
                        // The first part speaks for all: the parts advance alike.
                        if k == 0 {
                            show_progress(bar, &ip.schedule);
                        }
                        // Every part reaches the same boundaries: all write the same checkpoint.
                        if ip.schedule.checkpoint_due(every, before) {
                            let took = Instant::now();
                            let wall = wall_before + t0.elapsed().as_secs_f64();
                            let part = crate::checkpoint::PartCheckpoint::of(&ip, config_json, wall)?;
                            let _held = checkpoint_lock.lock().unwrap_or_else(|e| e.into_inner());
                            crate::checkpoint::write_part(out, &part, total_runs)?;
                            tracing::debug!(
                                trained = ip.schedule.trained(),
                                first_run,
                                seconds = took.elapsed().as_secs_f64(),
                                "checkpoint written"
                            );
                        }
                    }
                    Ok(ip)
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap_or_else(|_| Err(anyhow!("a training thread panicked")))).collect()
    });
    bar.finish_and_clear();
    let parts = results.into_iter().collect::<Result<Vec<InProcess>>>()?;
    let wall = wall_before + t0.elapsed().as_secs_f64();
    let runs: Vec<RunResult> = parts.iter().flat_map(|ip| ip.schedule.results().to_vec()).collect();
    let tables: Vec<Vec<Vec<f64>>> = parts.iter().flat_map(|ip| ip.tables()).collect();
    let summary = coordinator::outputs::write_outputs(
        out,
        &coordinator::outputs::Outputs {
            method: method.key(),
            config: &cfg.to_json(),
            runs: &runs,
            tables: &tables,
            q_values: q_values(&compiled, method),
            wall_seconds: wall,
            final_window: cfg.schedule.final_window,
        },
    )?;
    // The outputs are complete: the checkpoints are of no further use.
    let _ = std::fs::remove_dir_all(crate::checkpoint::folder(out));
    Ok(TrainOutput { summary, runs })
}

fn show_progress(bar: &indicatif::ProgressBar, s: &Schedule) {
    bar.set_position(s.results().first().map_or(0, |r| r.points.len() as u64));
    if let Some(p) = s.results().first().and_then(|r| r.points.last()) {
        let mean: f64 = s.results().iter().filter_map(|r| r.points.last()).map(|p| p.capture_time).sum::<f64>()
            / s.results().len() as f64;
        bar.set_message(format!("episode {} capture time {mean:.2}", p.episode));
    }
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
    schedule.check_test_lanes("--repeats: ", starts.len())?;
    let mut ip = InProcess::new(&cfg, schedule, starts)?;
    crate::play::load_policy(&mut ip, policy)?;
    ip.run(|_| {})?;
    let point = ip.schedule.results()[0].points.first().ok_or_else(|| anyhow!("no test point was run"))?;
    Ok(EvalResult {
        mean_capture_time: point.capture_time,
        episodes: point.episodes as u64,
        capped: point.capped as u64,
    })
}
