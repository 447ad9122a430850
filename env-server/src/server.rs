//! The env-server's transport-free state machine.
//!
//! [`EnvServer::on_message`] takes one incoming message and returns the envelopes to send.
//! A phase goes:
//!
//! 1. coordinator → env: [`PhaseStart`]. Every lane gets a world: a training lane uses the
//!    persistent world of its run (created on first use, seeded by [`run_world_seed`]) and runs
//!    `episodes` episodes, each started with [`PredatorPrey::reset_random`]; a test lane gets a
//!    fresh world seeded with its [`LaneSpec::seed`](protocol::LaneSpec::seed), starts from its [`LaneSpec::start`](protocol::LaneSpec::start) and
//!    runs one episode of at most `max_steps` steps. The env replies with step 0's
//!    [`Observations`] to every agent.
//! 2. every agent → env: [`Actions`] for the current step. Once all agents have sent theirs,
//!    every acting lane's world executes the joint action and the env replies with the next
//!    [`Observations`] (reward, executed joint action, what to learn, whether to act).
//! 3. When no lane acts any more, the final [`Observations`] (carrying the terminal
//!    transitions) go out together with a [`PhaseDone`] to the coordinator.
//!
//! A message that is rejected (an [`EnvError`]) changes nothing.

use std::collections::BTreeMap;

use ::world::{Action, WorldConfig, MAX_AGENTS, NUM_ACTIONS};
use agent::maxplus::IterationCounter;
use agent::ve::{StepPlanner, Topology};
use protocol::{resolve_lane, strategy_parts};
use protocol::{
    Actions, Endpoint, Envelope, Header, LaneObservation, LaneOutcome, Learn, Message, Observations, Outbox, PhaseDone,
    PhaseKind, PhaseStart, ProtocolError, NO_ACTION, NO_AGENT, PENDING,
};

use crate::world::{PredatorPrey, WorldError};

/// A message the env-server rejects.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EnvError {
    /// Another protocol version or run (from [`Message::check`]), or a malformed message.
    #[error(transparent)]
    Protocol(#[from] ProtocolError),
    /// The server cannot be built: the world configuration is invalid.
    #[error("invalid world configuration: {0}")]
    World(#[from] WorldError),
    /// The server cannot be built: the number of agents is not the number of predators.
    #[error("{agents} agents for a world of {predators} predators")]
    AgentCount {
        /// Agents asked for.
        agents: u8,
        /// Predators of the world.
        predators: u8,
    },
    /// A kind of message the env-server does not handle.
    #[error("unexpected {kind} message from {from}")]
    Unexpected {
        /// The message kind.
        kind: &'static str,
        /// Its sender.
        from: Endpoint,
    },
    /// A phase start while another phase is still running.
    #[error("phase {running} is still running, cannot start phase {requested}")]
    PhaseRunning {
        /// The running phase.
        running: u32,
        /// The phase that was to start.
        requested: u32,
    },
    /// Actions while no phase is running.
    #[error("actions from agent {agent} for phase {phase} step {step}, but no phase is running")]
    NoPhase {
        /// The sender.
        agent: u8,
        /// The message's phase.
        phase: u32,
        /// The message's step.
        step: u32,
    },
    /// Actions for another phase or step than the current one.
    #[error(
        "actions from agent {agent} for phase {got_phase} step {got_step}, \
         expected phase {phase} step {step}"
    )]
    WrongStep {
        /// The sender.
        agent: u8,
        /// The message's phase.
        got_phase: u32,
        /// The message's step.
        got_step: u32,
        /// The current phase.
        phase: u32,
        /// The current step.
        step: u32,
    },
    /// Actions from an agent that does not exist.
    #[error("actions from agent {agent}, but there are only {agents} agents")]
    UnknownAgent {
        /// The sender.
        agent: u8,
        /// Number of agents.
        agents: u8,
    },
    /// A second set of actions from the same agent in one step.
    #[error("agent {agent} already sent its actions for step {step}")]
    DuplicateActions {
        /// The sender.
        agent: u8,
        /// The current step.
        step: u32,
    },
    /// A phase's elimination order that is not a permutation of the agents.
    #[error("elimination order {order:?} is not an order of the {agents} agents")]
    Order {
        /// The order received.
        order: Vec<u8>,
        /// Agents of the world.
        agents: u8,
    },
    /// Carried actions (see [`Actions::carries`]) that name agents that cannot be carried, or
    /// whose arrays do not fit the step's lanes.
    #[error("agent {agent}: carried actions {what}")]
    CarriedActions {
        /// The sender.
        agent: u8,
        /// What was wrong.
        what: String,
    },
    /// A message with another number of lanes than the phase has.
    #[error("{from} sent {got} lanes, the step has {expected} present lanes")]
    LaneCount {
        /// The sender.
        from: Endpoint,
        /// Lanes in the message.
        got: usize,
        /// Lanes of the phase.
        expected: usize,
    },
    /// An action value that is not valid for its lane.
    #[error(
        "agent {agent} lane {lane}: action {value} is invalid for {} lane",
        if *acting { "an acting" } else { "an idle" }
    )]
    InvalidAction {
        /// The sender.
        agent: u8,
        /// The lane.
        lane: usize,
        /// The value sent.
        value: u8,
        /// Whether the lane acts (then the value must be an action index, else [`NO_ACTION`]).
        acting: bool,
    },
    /// A strategy (see [`Actions`]) that is malformed or cannot be resolved.
    #[error("agent {agent}: strategy {what}")]
    Strategy {
        /// The sender, or the agent that did not send the greedy actions a strategy needs.
        agent: u8,
        /// What is wrong, and in which lane.
        what: String,
    },
    /// A test lane without a start configuration.
    #[error("test lane {lane} has no start configuration")]
    MissingStart {
        /// The lane.
        lane: usize,
    },
    /// A checkpoint that cannot be restored.
    #[error("checkpoint: {0}")]
    Checkpoint(String),
    /// A test lane whose start configuration is invalid.
    #[error("test lane {lane}: {source}")]
    BadStart {
        /// The lane.
        lane: usize,
        /// What is wrong.
        source: WorldError,
    },
    /// Two training lanes of one phase use the same run (and so the same world).
    #[error("training lanes {first} and {second} both use run {run}")]
    DuplicateRun {
        /// The run.
        run: u16,
        /// The first lane using it.
        first: usize,
        /// The second lane using it.
        second: usize,
    },
    /// A test phase with a step cap of 0.
    #[error("a test phase needs max_steps ≥ 1")]
    ZeroStepCap,
    /// A phase without stages, or a lane in a stage the phase does not have.
    #[error("{0}")]
    Stages(String),
    /// Step planning cannot start: a topology of another size, or a phase's elimination order
    /// that is not a permutation of the agents.
    #[error("step plans: {0}")]
    Plan(String),
}

/// Purpose tag of the training worlds' seeds in [`protocol::derive_seed`].
pub const WORLD_SEED_PURPOSE: u64 = 0x3011D;

/// The seed of run `run`'s persistent training world, derived from the server's seed with
/// [`protocol::derive_seed`]`(seed, WORLD_SEED_PURPOSE, run)`.
pub fn run_world_seed(seed: u64, run: u16) -> u64 {
    protocol::derive_seed(seed, WORLD_SEED_PURPOSE, run as u64)
}

/// The name of a message's kind, for errors.
fn kind_name(msg: &Message) -> &'static str {
    msg.kind()
}

/// One lane of the running phase.
#[derive(Clone, Debug, PartialEq)]
struct Lane {
    /// The run (for returning a training world).
    run: u16,
    /// What the lane's stage does.
    kind: PhaseKind,
    /// The lane's world (a training lane's is its run's from the start of its stage on).
    world: PredatorPrey,
    /// Whether the agents act in the lane this step.
    acting: bool,
    /// The lane's index in the recorder (test lanes, when recording; `usize::MAX`: none).
    record: usize,
    /// Steps of the current episode.
    episode_steps: u32,
    /// The current training episode hit its step cap: the agents have its last state (to
    /// bootstrap from); the next step resets the world instead of moving in it.
    truncated: bool,
    /// What the lane has done so far.
    outcome: LaneOutcome,
}

/// The lanes of one run's stage in a phase: `Phase::group_lanes[start..end]`, of which `left`
/// have not ended.
#[derive(Clone, Copy, Debug, PartialEq)]
struct StageGroup {
    run: u16,
    stage: u16,
    start: u32,
    end: u32,
    left: u32,
}

/// The running phase.
#[derive(Clone, Debug, PartialEq)]
struct Phase {
    /// Phase counter.
    id: u32,
    /// Current step.
    step: u32,
    /// The lanes.
    lanes: Vec<Lane>,
    /// Each run's stages that have lanes, in stage order per run (runs ascending).
    groups: Vec<StageGroup>,
    /// The lanes of the groups, group after group.
    group_lanes: Vec<u32>,
    /// Per lane, its group.
    lane_group: Vec<u32>,
    /// Groups whose lanes have not started.
    groups_waiting: usize,
    /// Some lane acts in the current step (every acting lane is present).
    acting: bool,
    /// Steps in which a training lane acts (see [`PhaseDone::train_rounds`]).
    train_rounds: u32,
    /// The number of stages.
    stages: u32,
    /// Lanes that ended and lanes that started in the step being built (buffers kept).
    ended: Vec<u32>,
    started: Vec<u32>,
    /// Per lane, the actions received for the current step ([`PENDING`] until resolved).
    joint: Vec<[u8; MAX_AGENTS]>,
    /// Per lane, the greedy actions received, the agents they depend on and the strategies
    /// (see [`Actions`]); only read in steps where some agent sent a strategy.
    greedy: Vec<[u8; MAX_AGENTS]>,
    depends: Vec<[u8; MAX_AGENTS]>,
    responses: Vec<[[u8; NUM_ACTIONS]; MAX_AGENTS]>,
    /// This step: the agents that sent greedy actions, and those some strategy depends on.
    gave_greedy: u32,
    needs_greedy: u32,
    /// Some action received this step is [`PENDING`]: it follows from a strategy.
    pending: bool,
    /// The agents that send their own actions in a step that follows the phase's plan (the
    /// others' may ride with another's: [`Actions::carries`]), and those of the current step.
    phase_roots: u32,
    roots: u32,
    /// The phase's elimination order, and each agent's place in it (`u8::MAX` for agents it
    /// does not name: they cannot be depended on).
    order: [u8; MAX_AGENTS],
    rank: [u8; MAX_AGENTS],
    /// Which agents have sent their actions for the current step.
    received: [bool; MAX_AGENTS],
    /// The lanes present in the current step's observations (acting or learning), ascending.
    present: Vec<u32>,
    /// Whether each step's observations carry the agents' parts of its elimination plan.
    plans_steps: bool,
}

/// Where a training lane takes its run's world from when its stage starts, and returns it to
/// when its stage ends.
struct RunWorlds<'a> {
    worlds: &'a mut BTreeMap<u16, PredatorPrey>,
    cfg: &'a WorldConfig,
    seed: u64,
    first_run: u16,
}

impl RunWorlds<'_> {
    /// Run `run`'s training world (built from the run's seed before its first training).
    fn take(&mut self, run: u16) -> PredatorPrey {
        self.worlds
            .remove(&run)
            .unwrap_or_else(|| PredatorPrey::new(self.cfg, run_world_seed(self.seed, self.first_run + run)))
    }
}

impl Phase {
    /// Starts group `g`'s lanes (pushing those that act to `started`); a group whose lanes
    /// all end at once (training of no episodes) starts its run's next group in turn.
    fn start_group(&mut self, mut g: usize, worlds: &mut RunWorlds) {
        loop {
            self.groups_waiting -= 1;
            let StageGroup { run, start, end, .. } = self.groups[g];
            for k in start..end {
                let l = self.group_lanes[k as usize];
                let lane = &mut self.lanes[l as usize];
                match lane.kind {
                    PhaseKind::Train { episodes, .. } => {
                        lane.world = worlds.take(run);
                        lane.acting = episodes > 0;
                        if lane.acting {
                            lane.world.reset_random();
                        } else {
                            worlds.worlds.insert(run, lane.world.clone());
                            self.groups[g].left -= 1;
                        }
                    }
                    PhaseKind::Test { .. } => lane.acting = true,
                }
                if lane.acting {
                    self.started.push(l);
                }
            }
            if self.groups[g].left > 0 {
                return;
            }
            match self.groups.get(g + 1) {
                Some(next) if next.run == run => g += 1,
                _ => return,
            }
        }
    }

    /// Counts the lanes in `ended` out of their stages: returns a training lane's world to its
    /// run, and starts a run's next stage once the last lane of its stage has ended.
    fn end_lanes(&mut self, worlds: &mut RunWorlds) {
        let ended = std::mem::take(&mut self.ended);
        for &l in &ended {
            let lane = &self.lanes[l as usize];
            if matches!(lane.kind, PhaseKind::Train { .. }) {
                worlds.worlds.insert(lane.run, lane.world.clone());
            }
            let g = self.lane_group[l as usize] as usize;
            self.groups[g].left -= 1;
            if self.groups[g].left == 0 && self.groups.get(g + 1).is_some_and(|n| n.run == self.groups[g].run) {
                self.start_group(g + 1, worlds);
            }
        }
        self.ended = ended;
        self.ended.clear();
    }

    /// Adds the lanes that started (`started`, emptied) to the step being built: their ids to
    /// `present` and their first observations to `per_agent`, in ascending lane order. Returns
    /// whether one of them trains.
    fn add_started(&mut self, present: &mut Vec<u32>, per_agent: &mut [Vec<LaneObservation>]) -> bool {
        let mut trains = false;
        for &l in &self.started {
            let lane = &self.lanes[l as usize];
            trains |= matches!(lane.kind, PhaseKind::Train { .. });
            present.push(l);
            for (i, obs) in per_agent.iter_mut().enumerate() {
                obs.push(LaneObservation { act: true, obs: lane.world.observe(i), ..LaneObservation::idle() });
            }
        }
        self.started.clear();
        merge_started(present, per_agent);
        trains
    }

    /// Whether some lane still acts or waits for its stage.
    fn busy(&self) -> bool {
        self.groups_waiting > 0 || self.acting
    }
}

/// Puts `present` and the observations in `per_agent` (one per present lane, in the same
/// order) in ascending lane order, after lanes that started were added at their ends. Only in
/// steps where a run moved on to its next stage (and at a phase's start).
fn merge_started(present: &mut Vec<u32>, per_agent: &mut [Vec<LaneObservation>]) {
    if present.windows(2).all(|w| w[0] < w[1]) {
        return;
    }
    let mut order: Vec<usize> = (0..present.len()).collect();
    order.sort_unstable_by_key(|&k| present[k]);
    *present = order.iter().map(|&k| present[k]).collect();
    for obs in per_agent {
        *obs = order.iter().map(|&k| obs[k]).collect();
    }
}

/// The env-server: the worlds of every lane, driven by [`Message`]s.
#[derive(Clone, Debug, PartialEq)]
pub struct EnvServer {
    run_id: u64,
    cfg: WorldConfig,
    seed: u64,
    agents: u8,
    /// Global index of lane run 0 (see [`EnvServer::with_first_run`]).
    first_run: u16,
    /// The persistent training worlds of the runs not in the running phase.
    run_worlds: BTreeMap<u16, PredatorPrey>,
    phase: Option<Phase>,
    /// When set ([`EnvServer::record_tests`]): every test lane's episode, step by step.
    recorder: Option<Vec<EpisodeRecord>>,
    /// When set ([`EnvServer::plan_steps`]): plans each step's variable elimination for all
    /// agents.
    planner: Option<Box<StepPlanner>>,
    /// When set ([`EnvServer::count_max_plus_iterations`]): counts each step's max-plus
    /// iterations for all agents.
    iteration_counter: Option<Box<IterationCounter>>,
}

/// What happened in one step of a recorded test episode, as the world saw it.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RecordedStep {
    /// The joint action executed (predator `i`'s at `i`).
    pub actions: Vec<u8>,
    /// Each predator's reward for it.
    pub rewards: Vec<f64>,
    /// The cells of the prey still on the grid after the step.
    pub prey: Vec<::world::Pos>,
    /// The predators' cells after the step.
    pub predators: Vec<::world::Pos>,
    /// Whether the step captured a prey.
    pub captured: bool,
    /// Whether some predator was penalised.
    pub penalised: bool,
}

/// One test lane's episode: where it started and every step (for `scq play`).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EpisodeRecord {
    /// The lane's start (absolute cells).
    pub start: ::world::StartConfig,
    /// The steps, in order.
    pub steps: Vec<RecordedStep>,
}

impl protocol::Node for EnvServer {
    type Error = EnvError;
    fn on(&mut self, msg: &mut Message, out: &mut Outbox) -> Result<(), EnvError> {
        self.handle(msg, out)
    }
}

impl EnvServer {
    /// A server for run `run_id`, worlds of `cfg`, seed `seed` (mixed per run for the training
    /// worlds) and `agents` agents (one per predator).
    ///
    /// # Panics
    ///
    /// If `cfg` is invalid or `agents` is not `cfg.predators`; see [`EnvServer::try_new`].
    pub fn new(run_id: u64, cfg: WorldConfig, seed: u64, agents: u8) -> Self {
        match Self::try_new(run_id, cfg, seed, agents) {
            Ok(s) => s,
            Err(e) => panic!("cannot build the env-server: {e}"),
        }
    }

    /// Like [`EnvServer::new`], but returns an error for an invalid configuration.
    pub fn try_new(run_id: u64, cfg: WorldConfig, seed: u64, agents: u8) -> Result<Self, EnvError> {
        cfg.validate("world.").map_err(WorldError::from)?;
        if agents != cfg.predators {
            return Err(EnvError::AgentCount { agents, predators: cfg.predators });
        }
        Ok(EnvServer {
            run_id,
            cfg,
            seed,
            agents,
            first_run: 0,
            run_worlds: BTreeMap::new(),
            phase: None,
            recorder: None,
            planner: None,
            iteration_counter: None,
        })
    }

    /// Records every test lane's episode from now on (see [`EnvServer::take_records`]). For
    /// watching a policy: training is not recorded, and without this nothing is kept.
    pub fn record_tests(&mut self) {
        self.recorder = Some(Vec::new());
    }

    /// The episodes recorded since the last call, one per test lane of the phases run, in lane
    /// order (empty unless [`EnvServer::record_tests`] was called).
    pub fn take_records(&mut self) -> Vec<EpisodeRecord> {
        self.recorder.as_mut().map(std::mem::take).unwrap_or_default()
    }

    /// Makes lane run `r` the run `first_run + r` of a larger experiment (its training world
    /// is that run's), for one part of an experiment split over threads.
    pub fn with_first_run(mut self, first_run: u16) -> Self {
        self.first_run = first_run;
        self
    }

    /// The training world of lane run `run` between phases (`None` before its first training
    /// phase: it is then built from the run's seed), for a checkpoint.
    pub fn run_world(&self, run: u16) -> Option<crate::world::WorldSnapshot> {
        self.run_worlds.get(&run).map(PredatorPrey::snapshot)
    }

    /// Restores the training world of lane run `run` from a checkpoint; only between phases.
    pub fn restore_run_world(&mut self, run: u16, snapshot: crate::world::WorldSnapshot) -> Result<(), EnvError> {
        if let Some(p) = &self.phase {
            return Err(EnvError::Checkpoint(format!("cannot restore a world during phase {}", p.id)));
        }
        let world = PredatorPrey::from_snapshot(&self.cfg, snapshot)
            .map_err(|e| EnvError::Checkpoint(format!("run {}: {e}", self.first_run + run)))?;
        self.run_worlds.insert(run, world);
        Ok(())
    }

    /// The run id.
    pub fn run_id(&self) -> u64 {
        self.run_id
    }

    /// The world configuration.
    pub fn config(&self) -> &WorldConfig {
        &self.cfg
    }

    /// The running phase and its current step, if a phase is running.
    pub fn current_step(&self) -> Option<(u32, u32)> {
        self.phase.as_ref().map(|p| (p.id, p.step))
    }

    /// How many of the running phase's first stages every run has finished (0 outside a
    /// phase; a stage in which a run has no lanes counts as finished once the run is past it).
    pub fn stages_done(&self) -> u32 {
        let Some(p) = self.phase.as_ref() else { return 0 };
        let mut done = u32::MAX;
        let mut g = 0;
        while g < p.groups.len() {
            let run = p.groups[g].run;
            // The run's first stage with lanes not ended (or past its last).
            let mut at = u32::MAX;
            while g < p.groups.len() && p.groups[g].run == run {
                if p.groups[g].left > 0 && at == u32::MAX {
                    at = p.groups[g].stage as u32;
                }
                g += 1;
            }
            done = done.min(at);
        }
        done.min(p.stages)
    }

    /// How many messages the current step still waits for at least (0 outside a phase): one
    /// from each awaited agent that sends its own actions in any case (the roots of the step's
    /// elimination plan; every agent without a plan), since the others' may ride with theirs;
    /// one while any agent is awaited. The step cannot go on before that many come.
    pub fn awaited_agents(&self) -> u32 {
        let agents = self.agents as usize;
        self.phase.as_ref().map_or(0, |p| {
            let awaited = (0..agents).filter(|&k| !p.received[k]);
            // Only the roots of the step's plan surely send a message of their own (the others'
            // actions may be carried); one at least while any is awaited.
            let (all, roots) = awaited.fold((0, 0), |(a, r), k| (a + 1, r + (p.roots >> k & 1)));
            if all > 0 {
                roots.max(1)
            } else {
                0
            }
        })
    }

    /// Handles one message and returns what to send: [`Observations`] to the agents in index
    /// order, then (at the end of a phase) a [`PhaseDone`] to the coordinator. On error nothing
    /// changes. (Allocates the returned `Vec`; the data plane uses [`EnvServer::handle`].)
    pub fn on_message(&mut self, msg: &Message) -> Result<Vec<Envelope>, EnvError> {
        let mut out = Outbox::new();
        self.handle(msg, &mut out)?;
        Ok(out.take())
    }

    /// Handles one message and writes what to send into `out`, its buffers taken from
    /// `out.spares`: [`Observations`] to the agents in index order, then (at the end of a
    /// phase) a [`PhaseDone`] to the coordinator. On error nothing changes and nothing is sent.
    pub fn handle(&mut self, msg: &Message, out: &mut Outbox) -> Result<(), EnvError> {
        msg.check(self.run_id)?;
        match msg {
            Message::PhaseStart(p) => self.start_phase(p, out),
            Message::Actions(a) => self.on_actions(a, out),
            other => Err(EnvError::Unexpected { kind: kind_name(other), from: other.from() }),
        }
    }

    /// Sets up the lanes of a phase and sends step 0's observations.
    fn start_phase(&mut self, p: &PhaseStart, out: &mut Outbox) -> Result<(), EnvError> {
        let id = p.header.phase;
        if let Some(running) = &self.phase {
            return Err(EnvError::PhaseRunning { running: running.id, requested: id });
        }
        p.check_stages().map_err(EnvError::Stages)?;
        let seen = p.order.iter().filter(|&&k| k < self.agents).fold(0u32, |m, &k| m | 1 << k);
        let permutation = p.order.len() == self.agents as usize && seen.count_ones() == self.agents as u32;
        if !permutation {
            return Err(EnvError::Order { order: p.order.clone(), agents: self.agents });
        }
        // Validate everything before touching the persistent worlds.
        // Without a plan (max-plus), every agent sends its own actions.
        let (plans_steps, roots) = match &self.planner {
            Some(planner) => planner.plans_phase(&p.order).map_err(EnvError::Plan)?,
            None => (false, (1u32 << self.agents) - 1),
        };
        let mut first_lane = BTreeMap::new();
        let mut lanes = Vec::with_capacity(p.lanes.len());
        let recording = self.recorder.as_ref().map_or(0, Vec::len);
        let mut records = Vec::new();
        for (l, spec) in p.lanes.iter().enumerate() {
            let kind = p.stages[spec.stage as usize];
            let world = match kind {
                PhaseKind::Train { .. } => {
                    if let Some(&first) = first_lane.get(&(spec.run, spec.stage)) {
                        return Err(EnvError::DuplicateRun { run: spec.run, first, second: l });
                    }
                    first_lane.insert((spec.run, spec.stage), l);
                    // A stand-in until the stage starts and the lane takes its run's world.
                    PredatorPrey::new(&self.cfg, 0)
                }
                PhaseKind::Test { max_steps } => {
                    if max_steps == 0 {
                        return Err(EnvError::ZeroStepCap);
                    }
                    let start = spec.start.ok_or(EnvError::MissingStart { lane: l })?;
                    let mut world = PredatorPrey::new(&self.cfg, spec.seed);
                    world.reset_to(&start).map_err(|source| EnvError::BadStart { lane: l, source })?;
                    world
                }
            };
            let mut record = usize::MAX;
            if self.recorder.is_some() && matches!(kind, PhaseKind::Test { .. }) {
                record = recording + records.len();
                records.push(EpisodeRecord { start: world.state(), steps: Vec::new() });
            }
            lanes.push(Lane {
                run: spec.run,
                kind,
                world,
                acting: false,
                record,
                episode_steps: 0,
                truncated: false,
                outcome: LaneOutcome::default(),
            });
        }
        if let Some(r) = self.recorder.as_mut() {
            r.extend(records);
        }
        // Each run's stages, in order: a run starts its first at once, each next one when
        // the last lane of the one before has ended.
        let mut by_group: Vec<u32> = (0..p.lanes.len() as u32).collect();
        by_group.sort_by_key(|&l| (p.lanes[l as usize].run, p.lanes[l as usize].stage));
        let mut groups: Vec<StageGroup> = Vec::new();
        let mut lane_group = vec![0u32; p.lanes.len()];
        for (k, &l) in by_group.iter().enumerate() {
            let spec = &p.lanes[l as usize];
            let same = k > 0 && {
                let prev = &p.lanes[by_group[k - 1] as usize];
                (prev.run, prev.stage) == (spec.run, spec.stage)
            };
            if !same {
                groups.push(StageGroup { run: spec.run, stage: spec.stage, start: k as u32, end: k as u32, left: 0 });
            }
            if let Some(g) = groups.last_mut() {
                g.end += 1;
                g.left += 1;
            }
            lane_group[l as usize] = groups.len() as u32 - 1;
        }
        tracing::debug!(phase = id, stages = ?p.stages, lanes = lanes.len(), "phase start");

        let nlanes = lanes.len();
        let (mut order, mut rank) = ([NO_AGENT; MAX_AGENTS], [u8::MAX; MAX_AGENTS]);
        for (i, &k) in p.order.iter().enumerate().take(MAX_AGENTS) {
            if (k as usize) < MAX_AGENTS && rank[k as usize] == u8::MAX {
                order[i] = k;
                rank[k as usize] = i as u8;
            }
        }
        let mut phase = Phase {
            id,
            step: 0,
            lanes,
            groups_waiting: groups.len(),
            acting: false,
            train_rounds: 0,
            groups,
            stages: p.stages.len() as u32,
            group_lanes: by_group,
            lane_group,
            ended: Vec::new(),
            started: Vec::new(),
            joint: vec![[NO_ACTION; MAX_AGENTS]; nlanes],
            greedy: vec![[NO_ACTION; MAX_AGENTS]; nlanes],
            depends: vec![[NO_AGENT; MAX_AGENTS]; nlanes],
            responses: vec![[[0; NUM_ACTIONS]; MAX_AGENTS]; nlanes],
            gave_greedy: 0,
            needs_greedy: 0,
            pending: false,
            phase_roots: roots,
            roots,
            order,
            rank,
            received: [false; MAX_AGENTS],
            present: Vec::new(),
            plans_steps,
        };
        let mut worlds =
            RunWorlds { worlds: &mut self.run_worlds, cfg: &self.cfg, seed: self.seed, first_run: self.first_run };
        for g in 0..phase.groups.len() {
            if g == 0 || phase.groups[g - 1].run != phase.groups[g].run {
                phase.start_group(g, &mut worlds);
            }
        }
        let mut per_agent: [Vec<LaneObservation>; MAX_AGENTS] = Default::default();
        for obs in per_agent[..self.agents as usize].iter_mut() {
            *obs = out.spares.take();
        }
        let mut present: Vec<u32> = out.spares.take();
        phase.acting = !phase.started.is_empty();
        phase.train_rounds = u32::from(phase.add_started(&mut present, &mut per_agent[..self.agents as usize]));
        phase.present = present;
        self.phase = Some(phase);
        self.send(&mut per_agent, out);
        // A phase without acting lanes (no lanes, or zero episodes) ends at once.
        self.finish_if_idle(out);
        Ok(())
    }

    /// Stores one agent's actions; steps the lanes once every agent's are in.
    fn on_actions(&mut self, a: &Actions, out: &mut Outbox) -> Result<(), EnvError> {
        let agent = a.from;
        let Some(phase) = self.phase.as_mut() else {
            return Err(EnvError::NoPhase { agent, phase: a.header.phase, step: a.header.step });
        };
        if (a.header.phase, a.header.step) != (phase.id, phase.step) {
            return Err(EnvError::WrongStep {
                agent,
                got_phase: a.header.phase,
                got_step: a.header.step,
                phase: phase.id,
                step: phase.step,
            });
        }
        if agent >= self.agents {
            return Err(EnvError::UnknownAgent { agent, agents: self.agents });
        }
        if phase.received[agent as usize] {
            return Err(EnvError::DuplicateActions { agent, step: phase.step });
        }
        let n = phase.present.len();
        if a.carries != 0 {
            let carried = |what: String| EnvError::CarriedActions { agent, what };
            let known = (1u32 << self.agents) - 1;
            if a.carries & !known != 0 || a.carries & (1 << agent) != 0 {
                return Err(carried(format!(
                    "carries agents {:#b}: itself or agents that do not exist ({} agents)",
                    a.carries, self.agents
                )));
            }
            if a.lane_count() != Some(n) {
                return Err(carried(format!(
                    "{} action bytes for {n} lanes and {} carried agents{}",
                    a.lanes.len(),
                    a.carries.count_ones(),
                    if a.carries_greedy { " with their greedy actions" } else { "" }
                )));
            }
            if let Some(c) = (0..self.agents).find(|&c| a.carries & (1 << c) != 0 && phase.received[c as usize]) {
                return Err(EnvError::DuplicateActions { agent: c, step: phase.step });
            }
        } else if a.lanes.len() != n {
            return Err(EnvError::LaneCount { from: Endpoint::Agent(agent), got: a.lanes.len(), expected: n });
        }
        // Every part is checked before any is kept: a rejected message changes nothing.
        let own = &a.lanes[..n];
        let (mut needs, has_greedy) = check_part(phase, self.agents, agent, own, &a.strategy)?;
        needs |= phase.needs_greedy;
        let mut gave = phase.gave_greedy | if has_greedy { 1 << agent } else { 0 };
        if a.carries != 0 {
            for (k, lanes, strategy) in a.carried() {
                let (needed, has_greedy) = check_part(phase, self.agents, k, lanes, strategy)?;
                needs |= needed;
                if has_greedy {
                    gave |= 1 << k;
                }
            }
        }
        let agents = self.agents as usize;
        let sending = a.carries | 1 << agent;
        let last = (0..agents).all(|k| sending & (1 << k) != 0 || phase.received[k]);
        if last && needs & !gave != 0 {
            let j = (needs & !gave).trailing_zeros() as u8;
            return Err(EnvError::Strategy {
                agent: j,
                what: "another agent's strategy depends on its greedy actions, which it did not send".into(),
            });
        }
        phase.pending |= commit_part(phase, agent, own, &a.strategy);
        if a.carries != 0 {
            for (k, lanes, strategy) in a.carried() {
                phase.pending |= commit_part(phase, k, lanes, strategy);
            }
        }
        phase.gave_greedy = gave;
        phase.needs_greedy = needs;
        if last {
            if gave != 0 {
                let order = &phase.order[..agents];
                for &l in &phase.present {
                    let l = l as usize;
                    // Without a pending action every executed action is known already.
                    if phase.pending && phase.lanes[l].acting {
                        // Validated on receipt (dependencies only on later agents, each of
                        // which sent its greedy actions): cannot fail.
                        resolve_lane(
                            &mut phase.joint[l][..agents],
                            &mut phase.greedy[l][..agents],
                            &phase.depends[l][..agents],
                            &phase.responses[l][..agents],
                            order,
                        )
                        .map_err(|(k, what)| EnvError::Strategy { agent: k, what: format!("lane {l}: {what}") })?;
                    }
                    phase.greedy[l] = [NO_ACTION; MAX_AGENTS];
                    phase.depends[l] = [NO_AGENT; MAX_AGENTS];
                }
            }
            phase.gave_greedy = 0;
            phase.needs_greedy = 0;
            phase.pending = false;
            self.advance(out);
        }
        Ok(())
    }

    /// Executes the stored joint actions in every acting lane and sends the next step. A step
    /// in which no lane acts but the phase goes on (it learns the last transition of a run's
    /// stage, and that run's next stage starts after it) gets no actions: the step after it
    /// follows at once.
    fn advance(&mut self, out: &mut Outbox) {
        loop {
            self.step_lanes(out);
            self.finish_if_idle(out);
            let Some(p) = self.phase.as_ref() else { return };
            if p.acting {
                return;
            }
        }
    }

    /// One step of every acting lane, and the next step's observations sent.
    fn step_lanes(&mut self, out: &mut Outbox) {
        let agents = self.agents as usize;
        let Some(phase) = self.phase.as_mut() else {
            return;
        };
        let mut per_agent: [Vec<LaneObservation>; MAX_AGENTS] = Default::default();
        for obs in per_agent[..agents].iter_mut() {
            *obs = out.spares.take();
        }
        let mut present: Vec<u32> = out.spares.take();
        let (mut acting, mut trains) = (false, false);
        for &l in &phase.present {
            let (lane, joint) = (&mut phase.lanes[l as usize], &mut phase.joint[l as usize]);
            if !lane.acting {
                // It only had a transition to learn; it has left the step.
                phase.ended.push(l);
                continue;
            }
            if lane.truncated {
                // The capped episode's last transition has been learnt; the actions chosen in
                // its last state are not executed. The next episode starts without a
                // transition to learn.
                lane.truncated = false;
                *joint = [NO_ACTION; MAX_AGENTS];
                let PhaseKind::Train { episodes, .. } = lane.kind else { continue };
                lane.acting = lane.outcome.episodes < episodes;
                if !lane.acting {
                    phase.ended.push(l);
                    continue;
                }
                lane.world.reset_random();
                lane.episode_steps = 0;
                acting = true;
                trains = true;
                present.push(l);
                for (i, obs) in per_agent[..agents].iter_mut().enumerate() {
                    obs.push(LaneObservation {
                        reward: 0.0,
                        learn: Learn::Nothing,
                        act: true,
                        joint_action: [NO_ACTION; MAX_AGENTS],
                        obs: lane.world.observe(i),
                    });
                }
                continue;
            }
            let mut actions = [Action::None; MAX_AGENTS];
            for (a, &v) in actions.iter_mut().zip(&joint[..agents]) {
                // Validated on receipt: `v < NUM_ACTIONS`.
                *a = Action::ALL[v as usize];
            }
            let stepped = lane.world.step(&actions[..agents]);
            if let Some(records) = self.recorder.as_mut() {
                if let Some(r) = records.get_mut(lane.record) {
                    r.steps.push(RecordedStep {
                        actions: joint[..agents].to_vec(),
                        rewards: stepped.rewards[..agents].to_vec(),
                        prey: lane.world.prey().to_vec(),
                        predators: lane.world.predators().to_vec(),
                        captured: stepped.captured,
                        penalised: stepped.penalised,
                    });
                }
            }
            lane.outcome.steps += 1;
            lane.episode_steps += 1;

            let learn = match lane.kind {
                PhaseKind::Train { episodes, max_steps } => {
                    if stepped.done {
                        lane.outcome.episodes += 1;
                        lane.acting = lane.outcome.episodes < episodes;
                        if lane.acting {
                            lane.world.reset_random();
                            lane.episode_steps = 0;
                        }
                        Learn::Terminal
                    } else {
                        if max_steps > 0 && lane.episode_steps >= max_steps {
                            // Time is up, the state is not terminal: bootstrap from it.
                            lane.outcome.episodes += 1;
                            lane.outcome.capped += 1;
                            lane.truncated = true;
                        }
                        Learn::Bootstrap
                    }
                }
                PhaseKind::Test { max_steps } => {
                    if stepped.done {
                        lane.outcome.episodes += 1;
                        lane.acting = false;
                    } else if lane.episode_steps >= max_steps {
                        lane.outcome.episodes += 1;
                        lane.outcome.capped += 1;
                        lane.acting = false;
                    }
                    Learn::Nothing
                }
            };

            let executed = *joint;
            *joint = [NO_ACTION; MAX_AGENTS];
            if !lane.acting && learn == Learn::Nothing {
                phase.ended.push(l);
                continue;
            }
            acting |= lane.acting;
            trains |= lane.acting && matches!(lane.kind, PhaseKind::Train { .. });
            present.push(l);
            for (i, obs) in per_agent[..agents].iter_mut().enumerate() {
                obs.push(LaneObservation {
                    reward: stepped.rewards[i],
                    learn,
                    act: lane.acting,
                    joint_action: executed,
                    obs: lane.world.observe(i),
                });
            }
        }
        if !phase.ended.is_empty() {
            // Runs whose stage is over move on to their next stage, if any, in this step.
            let mut worlds =
                RunWorlds { worlds: &mut self.run_worlds, cfg: &self.cfg, seed: self.seed, first_run: self.first_run };
            phase.end_lanes(&mut worlds);
            if !phase.started.is_empty() {
                acting = true;
                trains |= phase.add_started(&mut present, &mut per_agent[..agents]);
            }
        }
        phase.step += 1;
        phase.received = [false; MAX_AGENTS];
        phase.acting = acting;
        phase.train_rounds += u32::from(trains);
        out.spares.give(std::mem::replace(&mut phase.present, present));

        self.send(&mut per_agent, out);
    }

    /// Wraps per-agent lane observations into messages for the current phase and step, each
    /// with the receiver's part of the step's elimination plan when the phase plans its steps.
    fn send(&mut self, per_agent: &mut [Vec<LaneObservation>; MAX_AGENTS], out: &mut Outbox) {
        let (phase, step) = self.current_step().unwrap_or_default();
        let header = Header::new(self.run_id, phase, step);
        let agents = self.agents as usize;
        let (mut plans, mut counts) = (None, None);
        if let Some(p) = self.phase.as_ref() {
            // The lanes whose agents act in this step, as the agents see them: every agent
            // places every predator, so the pairs within reach are the same from here. They
            // give VE's step plan and max-plus's iterations, whichever the agents need.
            let mut planner = self.planner.as_deref_mut().filter(|_| p.plans_steps);
            let mut counter = self.iteration_counter.as_deref_mut();
            if planner.is_some() || counter.is_some() {
                if let Some(planner) = planner.as_deref_mut() {
                    planner.clear_lanes();
                }
                if let Some(counter) = counter.as_deref_mut() {
                    counter.clear_lanes();
                }
                let grid = self.cfg.grid();
                let mut acting = false;
                for &l in &p.present {
                    let lane = &p.lanes[l as usize];
                    if lane.acting {
                        let cells = &lane.world.predators()[..agents];
                        if let Some(planner) = planner.as_deref_mut() {
                            planner.add_lane_cells(grid, cells);
                        }
                        if let Some(counter) = counter.as_deref_mut() {
                            counter.add_lane_cells(grid, cells);
                        }
                        acting = true;
                    }
                }
                if acting {
                    plans = planner.map(|planner| planner.plan(&p.order[..agents]));
                    counts = counter.map(IterationCounter::counts);
                }
            }
        }
        if let Some(p) = self.phase.as_mut() {
            p.roots = plans.map_or(p.phase_roots, agent::ve::roots);
        }
        let present = self.phase.as_ref().map_or(&[][..], |p| &p.present[..]);
        let last = !self.phase.as_ref().is_some_and(Phase::busy);
        for (i, lanes) in per_agent[..agents].iter_mut().enumerate() {
            let lanes = std::mem::take(lanes);
            let lane_ids = out.spares.copy_of(present);
            let plan = plans.and_then(|p| p.get(i)).copied();
            let max_plus_iterations = counts.and_then(|c| c.get(i)).copied().unwrap_or(0);
            out.send(
                Endpoint::Agent(i as u8),
                Message::Observations(Observations {
                    header,
                    to: i as u8,
                    lane_ids,
                    lanes,
                    plan,
                    max_plus_iterations,
                    last,
                }),
            );
        }
    }

    /// Plans every step's variable elimination over the pairs within reach in it, for the
    /// agents of `topology` (those of this server), and sends each agent its part with its
    /// observations, instead of every agent planning the same step from its own. Only phases
    /// where it pays are planned step by step (see [`StepPlanner::plans_phase`]); the others
    /// follow the plan the agents made for the phase. For agents that eliminate by VE; leave
    /// it off for max-plus.
    pub fn plan_steps(&mut self, topology: Topology) -> Result<(), EnvError> {
        if topology.agents() != self.agents as usize {
            return Err(EnvError::Plan(format!(
                "a topology of {} agents for a server of {}",
                topology.agents(),
                self.agents
            )));
        }
        self.planner = Some(Box::new(StepPlanner::new(topology)));
        Ok(())
    }

    /// Counts each step's max-plus iterations for the agents of `topology` (those of this
    /// server), `iterations` being the phase's, from the pairs within reach in every acting
    /// lane, and sends each agent its count with its observations (see
    /// [`IterationCounter`]): a step whose graph is a forest of short trees then takes fewer
    /// iterations, with the same results. For agents that decide by max-plus.
    pub fn count_max_plus_iterations(&mut self, topology: &Topology, iterations: u32) -> Result<(), EnvError> {
        if topology.agents() != self.agents as usize {
            return Err(EnvError::Plan(format!(
                "a topology of {} agents for a server of {}",
                topology.agents(),
                self.agents
            )));
        }
        self.iteration_counter = Some(Box::new(IterationCounter::new(topology, iterations)));
        Ok(())
    }

    /// Stops counting max-plus iterations: from the next step on every decision runs the
    /// phase's (the same results, more messages; for comparisons).
    pub fn stop_counting_max_plus_iterations(&mut self) {
        self.iteration_counter = None;
    }

    /// Stops planning steps: from the next step on the agents follow the plan made once for
    /// the phase (the same results, more messages; for comparisons).
    pub fn stop_planning_steps(&mut self) {
        self.planner = None;
    }

    /// Ends the phase if no lane acts any more: returns the training worlds to their runs and
    /// gives the [`PhaseDone`] for the coordinator.
    fn finish_if_idle(&mut self, out: &mut Outbox) {
        let Some(running) = self.phase.as_ref() else { return };
        if running.busy() {
            return;
        }
        let Some(phase) = self.phase.take() else { return };
        let header = Header::new(self.run_id, phase.id, phase.step);
        // Each run keeps the world of its last training stage (groups are in stage order).
        for g in &phase.groups {
            for &l in &phase.group_lanes[g.start as usize..g.end as usize] {
                let lane = &phase.lanes[l as usize];
                if matches!(lane.kind, PhaseKind::Train { .. }) {
                    self.run_worlds.insert(lane.run, lane.world.clone());
                }
            }
        }
        let outcomes: Vec<LaneOutcome> = phase.lanes.iter().map(|l| l.outcome).collect();
        let train_steps =
            phase.lanes.iter().filter(|l| matches!(l.kind, PhaseKind::Train { .. })).map(|l| l.outcome.steps).sum();
        tracing::debug!(phase = phase.id, steps = phase.step, "phase done");
        out.send(
            Endpoint::Coordinator,
            Message::PhaseDone(PhaseDone { header, lanes: outcomes, train_rounds: phase.train_rounds, train_steps }),
        );
    }
}

/// Checks one agent's part of an [`Actions`] message — its executed actions, one per present
/// lane, and its strategy array (see [`Actions::strategy`]) — against the step, without
/// changing it. Returns the agents its strategy depends on (a bit each) and whether it gives
/// its greedy actions.
#[inline(always)]
fn check_part(phase: &Phase, agents: u8, agent: u8, lanes: &[u8], strategy: &[u8]) -> Result<(u32, bool), EnvError> {
    let n = lanes.len();
    let bad_strategy = |what: String| EnvError::Strategy { agent, what };
    let (greedy, depends, responses) = strategy_parts(strategy, n);
    let has_greedy = !greedy.is_empty();
    let responding = depends.iter().filter(|&&d| d != NO_AGENT).count();
    let whole = match strategy.len() {
        0 => true,
        len if len == n => true,
        len => len == 2 * n + responding * NUM_ACTIONS,
    };
    if !whole {
        return Err(bad_strategy(format!(
            "of {} bytes for {n} lanes with {responding} dependent ones",
            strategy.len()
        )));
    }
    if let Some(bad) = responses.iter().position(|&x| x as usize >= NUM_ACTIONS) {
        return Err(bad_strategy(format!("response {bad} is action {}", responses[bad])));
    }
    // Agents this part's strategy depends on (each must send its greedy actions).
    let mut needs = 0u32;
    for (k, (&l, &value)) in phase.present.iter().zip(lanes).enumerate() {
        let lane = &phase.lanes[l as usize];
        let valid = if lane.acting {
            (value as usize) < NUM_ACTIONS || (value == PENDING && has_greedy)
        } else {
            value == NO_ACTION
        };
        if !valid {
            return Err(EnvError::InvalidAction { agent, lane: l as usize, value, acting: lane.acting });
        }
        if !has_greedy {
            continue;
        }
        let (greedy, depends) = (greedy[k], depends.get(k).copied().unwrap_or(NO_AGENT));
        let fine = match (lane.acting, depends) {
            (false, NO_AGENT) => greedy == NO_ACTION,
            (true, NO_AGENT) => (greedy as usize) < NUM_ACTIONS,
            // Only on an agent after the sender in the elimination order: no cycles.
            (true, j) => greedy == PENDING && j < agents && phase.rank[j as usize] > phase.rank[agent as usize],
            (false, _) => false,
        };
        if !fine {
            return Err(bad_strategy(format!(
                "lane {l}: greedy action {greedy} depending on {depends} (elimination order {:?})",
                &phase.order[..agents as usize]
            )));
        }
        if depends != NO_AGENT {
            needs |= 1 << depends;
        }
    }
    Ok((needs, has_greedy))
}

/// Keeps one agent's part of an [`Actions`] message, checked by [`check_part`]. Returns
/// whether some lane's action is [`PENDING`] (to be resolved from a strategy).
#[inline(always)]
fn commit_part(phase: &mut Phase, agent: u8, lanes: &[u8], strategy: &[u8]) -> bool {
    let (greedy, depends, responses) = strategy_parts(strategy, lanes.len());
    let has_greedy = !greedy.is_empty();
    let mut responses = responses.chunks_exact(NUM_ACTIONS);
    for (k, &l) in phase.present.iter().enumerate() {
        let l = l as usize;
        phase.joint[l][agent as usize] = lanes[k];
        if has_greedy {
            phase.greedy[l][agent as usize] = greedy[k];
            let depends = depends.get(k).copied().unwrap_or(NO_AGENT);
            phase.depends[l][agent as usize] = depends;
            if depends != NO_AGENT {
                if let Some(r) = responses.next() {
                    phase.responses[l][agent as usize].copy_from_slice(r);
                }
            }
        }
    }
    phase.received[agent as usize] = true;
    has_greedy && lanes.contains(&PENDING)
}

#[cfg(test)]
mod tests {
    use ::world::{Pos, StartConfig};
    use protocol::LaneSpec;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;
    use crate::starts::random_starts;

    const RUN: u64 = 0x5C0_0001;

    fn cfg(width: u16) -> WorldConfig {
        WorldConfig { width, height: width, ..WorldConfig::default() }
    }

    fn server(cfg: &WorldConfig, seed: u64) -> EnvServer {
        EnvServer::new(RUN, cfg.clone(), seed, cfg.predators)
    }

    fn phase_start(phase: u32, kind: PhaseKind, lanes: Vec<LaneSpec>) -> Message {
        Message::PhaseStart(PhaseStart {
            header: Header::new(RUN, phase, 0),
            stages: vec![kind],
            order: vec![0, 1],
            lanes,
        })
    }

    fn train(phase: u32, episodes: u32, runs: impl IntoIterator<Item = u16>) -> Message {
        let lanes = runs.into_iter().map(|run| LaneSpec { run, stage: 0, start: None, seed: 0 }).collect();
        phase_start(phase, PhaseKind::Train { episodes, max_steps: 0 }, lanes)
    }

    fn test(phase: u32, max_steps: u32, starts: &[StartConfig], seeds: &[u64]) -> Message {
        let lanes =
            starts.iter().zip(seeds).map(|(s, &seed)| LaneSpec { run: 0, stage: 0, start: Some(*s), seed }).collect();
        phase_start(phase, PhaseKind::Test { max_steps }, lanes)
    }

    fn actions(phase: u32, step: u32, from: u8, lanes: Vec<u8>) -> Message {
        Message::Actions(Actions::fixed(Header::new(RUN, phase, step), from, lanes))
    }

    /// How the scripted agents act.
    #[derive(Clone, Copy)]
    enum Policy {
        /// Always [`Action::None`].
        Stay,
        /// Uniformly random valid actions, from a stream per agent and lane seeded by the salt
        /// and the lane's spec (so a lane's actions do not depend on the other lanes).
        Random(u64),
    }

    /// The scripted agents' random streams, per agent and phase lane.
    fn policy_rngs(start: &Message, agents: u8, policy: Policy) -> Vec<Vec<ChaCha8Rng>> {
        let Message::PhaseStart(p) = start else { panic!("not a phase start") };
        let salt = match policy {
            Policy::Stay => 0,
            Policy::Random(salt) => salt,
        };
        (0..agents as u64)
            .map(|i| {
                p.lanes
                    .iter()
                    .map(|l| {
                        let lane = protocol::derive_seed(salt, l.seed, l.run as u64);
                        let key = protocol::derive_seed(lane, i, 0);
                        ChaCha8Rng::seed_from_u64(key)
                    })
                    .collect()
            })
            .collect()
    }

    /// A scripted agent's answer to its observations: one action per present lane, in the
    /// order of `lane_ids`, drawn from that phase lane's stream ([`NO_ACTION`] where it does
    /// not act).
    fn respond(o: &Observations, rngs: &mut [ChaCha8Rng], policy: Policy) -> Vec<u8> {
        o.lane_ids
            .iter()
            .zip(&o.lanes)
            .map(|(&l, r)| match (r.act, policy) {
                (false, _) => NO_ACTION,
                (true, Policy::Stay) => Action::None as u8,
                (true, Policy::Random(_)) => rngs[l as usize].random_range(0..NUM_ACTIONS as u8),
            })
            .collect()
    }

    /// The record of phase lane `l` in an agent's observations, if the lane is present.
    fn record(o: &Observations, l: usize) -> Option<&LaneObservation> {
        o.lane_ids.iter().position(|&id| id as usize == l).map(|k| &o.lanes[k])
    }

    fn is_idle(l: &LaneObservation) -> bool {
        *l == LaneObservation::idle()
    }

    /// Whether phase lane `l` is absent from (or idle in) an agent's observations.
    fn absent_or_idle(o: &Observations, l: usize) -> bool {
        record(o, l).is_none_or(is_idle)
    }

    /// What the agents received in one phase: per step, one message per agent.
    struct Trace {
        steps: Vec<Vec<Observations>>,
        /// Per step but the last, per agent, the actions sent (in the order of the step's
        /// `lane_ids`).
        sent: Vec<Vec<Vec<u8>>>,
        done: PhaseDone,
    }

    impl Trace {
        /// Agent `i`'s records of phase lane `l`, per step. A lane is present in a prefix of
        /// the steps (checked here: once absent, it never comes back), so entry `k` is step `k`.
        fn lane(&self, i: usize, l: usize) -> Vec<LaneObservation> {
            let present: Vec<Option<LaneObservation>> = self.steps.iter().map(|s| record(&s[i], l).copied()).collect();
            let n = present.iter().take_while(|r| r.is_some()).count();
            assert!(present[n..].iter().all(Option::is_none), "lane {l} came back after leaving");
            present.into_iter().flatten().collect()
        }

        /// The actions agent `i` sent for phase lane `l`, per step (entry `k` is step `k`).
        fn sent(&self, i: usize, l: usize) -> Vec<u8> {
            self.steps
                .iter()
                .zip(&self.sent)
                .map_while(|(s, a)| s[i].lane_ids.iter().position(|&id| id as usize == l).map(|k| a[i][k]))
                .collect()
        }
    }

    /// Splits replies into the agents' observations and the coordinator's phase-done, checking
    /// their order and headers.
    fn split(replies: Vec<Envelope>, agents: u8) -> (Vec<Observations>, Option<PhaseDone>) {
        let mut obs = Vec::new();
        let mut done = None;
        for (k, e) in replies.into_iter().enumerate() {
            match (e.to, e.msg) {
                (Endpoint::Agent(i), Message::Observations(o)) => {
                    assert_eq!((i as usize, o.to), (k, i));
                    assert!(done.is_none(), "agents before coordinator");
                    obs.push(o);
                }
                (Endpoint::Coordinator, Message::PhaseDone(d)) => done = Some(d),
                other => panic!("unexpected reply {other:?}"),
            }
        }
        assert_eq!(obs.len(), agents as usize);
        let h = obs[0].header;
        assert!(obs.iter().all(|o| o.header == h));
        if let Some(d) = &done {
            assert_eq!(d.header, h);
        }
        (obs, done)
    }

    /// Checks the sparse-lane contract of one step's observations: given the phase, the
    /// previous step's observations and the actions answered to them (none at step 0), and
    /// whether the phase ended with this step.
    fn check_step(p: &PhaseStart, obs: &[Observations], prev: Option<(&[Observations], &[Vec<u8>])>, done: bool) {
        let agents = obs.len();
        let train = matches!(p.stages[..], [PhaseKind::Train { .. }]);
        let ids = &obs[0].lane_ids;
        assert!(ids.windows(2).all(|w| w[0] < w[1]), "lane ids ascending: {ids:?}");
        assert!(ids.iter().all(|&l| (l as usize) < p.lanes.len()), "lane ids within the phase: {ids:?}");
        for o in obs {
            assert_eq!(o.lane_ids, *ids, "every agent gets the same lanes");
            assert_eq!(o.lanes.len(), ids.len(), "one record per present lane");
        }
        for (k, &l) in ids.iter().enumerate() {
            let r = obs[0].lanes[k];
            for o in obs {
                assert_eq!((o.lanes[k].act, o.lanes[k].learn), (r.act, r.learn), "lane {l}: agents agree");
            }
            assert!(!is_idle(&r), "lane {l}: a present lane acts or learns");
            if !r.act {
                assert!(train && r.learn == Learn::Terminal, "lane {l}: present without acting only to learn");
            }
            if !train {
                assert_eq!(r.learn, Learn::Nothing, "lane {l}: test lanes do not learn");
            }
        }
        match prev {
            None => {
                let all: Vec<u32> = match p.stages[0] {
                    PhaseKind::Train { episodes: 0, .. } => Vec::new(),
                    _ => (0..p.lanes.len() as u32).collect(),
                };
                assert_eq!(*ids, all, "step 0 has every acting lane");
                for o in obs {
                    assert!(o
                        .lanes
                        .iter()
                        .all(|r| *r == LaneObservation { act: true, obs: r.obs, ..LaneObservation::idle() }));
                }
            }
            Some((prev, sent)) => {
                let acted: Vec<u32> =
                    prev[0].lane_ids.iter().zip(&prev[0].lanes).filter(|(_, r)| r.act).map(|(&l, _)| l).collect();
                if train {
                    // Present while acting and once more with the terminal transition; a lane
                    // whose last episode hit the step cap leaves after its last bootstrapped
                    // transition.
                    let capped_out: Vec<u32> = acted.iter().copied().filter(|l| !ids.contains(l)).collect();
                    assert!(ids.iter().all(|l| acted.contains(l)), "train lanes {ids:?} did not act before");
                    for l in capped_out {
                        let pk = prev[0].lane_ids.iter().position(|&id| id == l).expect("present before");
                        assert_eq!(prev[0].lanes[pk].learn, Learn::Bootstrap, "lane {l} left without its transition");
                    }
                } else {
                    // Present only while acting.
                    assert!(ids.iter().all(|l| acted.contains(l)), "test lanes {ids:?} did not act before");
                }
                for (k, &l) in ids.iter().enumerate() {
                    let pk = prev[0].lane_ids.iter().position(|&id| id == l).expect("present before");
                    for o in obs {
                        let joint = &o.lanes[k].joint_action;
                        if train && o.lanes[k].learn == Learn::Nothing {
                            // A restart after a capped episode: nothing was executed.
                            assert_eq!(*joint, [NO_ACTION; MAX_AGENTS], "lane {l}: a restart executes nothing");
                            continue;
                        }
                        assert!((0..agents).all(|i| joint[i] == sent[i][pk]), "lane {l}: executed what was sent");
                        assert!(joint[agents..].iter().all(|&a| a == NO_ACTION));
                    }
                }
            }
        }
        assert_eq!(done, obs[0].lanes.iter().all(|r| !r.act), "the phase ends when no lane acts");
    }

    /// Runs a phase to its end with scripted agents, checking every step's lanes.
    fn drive(server: &mut EnvServer, start: &Message, policy: Policy) -> Trace {
        let Message::PhaseStart(p) = start else { panic!("not a phase start") };
        let agents = server.config().predators;
        let mut rngs = policy_rngs(start, agents, policy);
        let mut replies = server.on_message(start).expect("phase start accepted");
        let mut steps: Vec<Vec<Observations>> = Vec::new();
        let mut sent: Vec<Vec<Vec<u8>>> = Vec::new();
        loop {
            let (obs, done) = split(replies, agents);
            assert_eq!(obs[0].header.step as usize, steps.len());
            let prev = steps.last().zip(sent.last()).map(|(o, a)| (&o[..], &a[..]));
            check_step(p, &obs, prev, done.is_some());
            steps.push(obs);
            if let Some(done) = done {
                assert_eq!(server.current_step(), None);
                assert_eq!(done.lanes.len(), p.lanes.len());
                return Trace { steps, sent, done };
            }
            replies = Vec::new();
            let mut answers = Vec::new();
            for o in steps.last().expect("a step") {
                assert!(replies.is_empty(), "replies only after the last agent");
                let lanes = respond(o, &mut rngs[o.to as usize], policy);
                answers.push(lanes.clone());
                let msg = Message::Actions(Actions::fixed(o.header, o.to, lanes));
                replies = server.on_message(&msg).expect("actions accepted");
            }
            sent.push(answers);
            assert!(steps.len() < 1_000_000, "phase does not end");
        }
    }

    #[test]
    fn train_lanes_complete_exactly_their_episodes() {
        let c = cfg(5);
        let mut s = server(&c, 1);
        let episodes = 4;
        let t = drive(&mut s, &train(0, episodes, 0..5), Policy::Random(1));
        let rewards = [37.5, -50.0, -5.0, -0.5];
        for (l, outcome) in t.done.lanes.iter().enumerate() {
            assert_eq!(outcome.episodes, episodes);
            assert_eq!(outcome.capped, 0);
            for i in 0..2 {
                let lane = t.lane(i, l);
                assert_eq!(lane[0].learn, Learn::Nothing);
                assert!(lane[0].act);
                assert_eq!(lane[0].reward, 0.0);
                assert_eq!(lane[0].joint_action, [NO_ACTION; MAX_AGENTS]);
                let terminals = lane.iter().filter(|o| o.learn == Learn::Terminal).count();
                assert_eq!(terminals, episodes as usize);
                // Steps are the transitions out of acting observations.
                let acted = lane.iter().filter(|o| o.act).count();
                assert_eq!(acted as u64, outcome.steps);
                // Present at every step up to the last terminal transition, which is there
                // exactly once more without acting; absent from then on.
                let last = lane.len() - 1;
                assert_eq!(last as u64, outcome.steps);
                assert_eq!(lane[last].learn, Learn::Terminal);
                assert!(!lane[last].act);
                assert_eq!(lane.iter().filter(|o| !o.act).count(), 1);
                assert!(t.steps[last + 1..].iter().all(|s| record(&s[i], l).is_none()));
                for (k, o) in lane.iter().enumerate().skip(1) {
                    assert!(o.learn != Learn::Nothing);
                    assert!(rewards.contains(&o.reward), "reward {}", o.reward);
                    assert!(o.joint_action[..2].iter().all(|&a| a < 5));
                    assert!(o.joint_action[2..].iter().all(|&a| a == NO_ACTION));
                    assert_eq!(o.act, k < last);
                    assert_eq!((o.obs.me as usize, o.obs.predators), (i, 2));
                }
            }
        }
        // The phase ends with the last lane, whose terminal transition is all that is left.
        let longest = t.done.lanes.iter().map(|o| o.steps).max().unwrap_or(0);
        assert_eq!(t.done.header.step as u64, longest);
        assert_eq!(t.steps.len() as u64, longest + 1);
        let last = &t.steps[longest as usize][0];
        assert!(!last.lane_ids.is_empty() && last.lanes.iter().all(|o| !o.act && o.learn == Learn::Terminal));
        // Lanes finish at different steps, so some steps carry only some of the lanes.
        assert!(t.steps.iter().any(|s| s[0].lane_ids.len() < 5 && !s[0].lane_ids.is_empty()));
    }

    #[test]
    fn captures_and_penalties_end_train_episodes() {
        let c = WorldConfig { penalty_ends_episode: true, ..cfg(6) };
        let mut s = server(&c, 2);
        let t = drive(&mut s, &train(0, 10, [7, 8]), Policy::Random(2));
        for l in 0..2 {
            assert_eq!(t.done.lanes[l].episodes, 10);
            let (a, b) = (t.lane(0, l), t.lane(1, l));
            assert_eq!(a.len(), b.len());
            for (x, y) in a.iter().zip(&b).filter(|(x, _)| x.learn == Learn::Terminal) {
                assert_eq!(y.learn, Learn::Terminal);
                assert!(x.reward != -0.5 || y.reward != -0.5, "a capture or a penalty ends the episode");
            }
        }
    }

    #[test]
    fn capped_training_episodes_bootstrap_then_restart() {
        // Predators that stay never capture: every episode runs into the cap of 5 steps.
        let c = cfg(10);
        let mut s = server(&c, 2);
        let lanes = vec![
            LaneSpec { run: 0, stage: 0, start: None, seed: 0 },
            LaneSpec { run: 1, stage: 0, start: None, seed: 0 },
        ];
        let start = phase_start(0, PhaseKind::Train { episodes: 3, max_steps: 5 }, lanes);
        let t = drive(&mut s, &start, Policy::Stay);
        for l in 0..2 {
            assert_eq!(t.done.lanes[l], LaneOutcome { episodes: 3, steps: 15, capped: 3 });
            let lane = t.lane(0, l);
            // Per episode: a start without a transition, then 5 bootstrapped transitions; the
            // actions chosen in the capped state are not executed. Absent after the last one.
            assert_eq!(lane.len(), 18);
            for (k, o) in lane.iter().enumerate() {
                assert!(o.act, "step {k}");
                let want = if k % 6 == 0 { Learn::Nothing } else { Learn::Bootstrap };
                assert_eq!(o.learn, want, "step {k}");
            }
            // A restart shows a fresh world, not one step on from the capped state.
            assert_ne!(lane[6].obs, lane[5].obs);
        }
        assert_eq!(t.steps.len(), 19);
        assert!(t.steps[18].iter().all(|o| o.lane_ids.is_empty()));
    }

    #[test]
    fn test_lanes_stop_at_the_cap() {
        let c = cfg(10);
        let starts = random_starts(&c, 3, 5);
        let mut s = server(&c, 3);
        let t = drive(&mut s, &test(0, 7, &starts, &[1, 2, 3]), Policy::Stay);
        assert_eq!(t.steps.len(), 8);
        for (l, outcome) in t.done.lanes.iter().enumerate() {
            assert_eq!(*outcome, LaneOutcome { episodes: 1, steps: 7, capped: 1 });
            let lane = t.lane(1, l);
            // Present while it acts (steps 0 to 6), absent from the capped step on.
            assert_eq!(lane.len(), 7);
            assert!(lane.iter().all(|o| o.learn == Learn::Nothing && o.act));
            assert!(lane[1..].iter().all(|o| o.reward == -0.5));
        }
        assert!(t.steps[7].iter().all(|o| o.lane_ids.is_empty() && o.lanes.is_empty()));
        // Step 0 shows the configured start.
        let o = t.lane(0, 2)[0].obs;
        let g = c.grid();
        assert_eq!(o.prey[0], g.offset(starts[2].predators[0], starts[2].prey[0]));
        assert_eq!(o.others[1], g.offset(starts[2].predators[0], starts[2].predators[1]));
    }

    #[test]
    fn test_lanes_end_at_capture_or_cap() {
        let c = cfg(5);
        let starts = random_starts(&c, 40, 6);
        let seeds: Vec<u64> = (0..40).collect();
        let mut s = server(&c, 4);
        let cap = 200;
        let t = drive(&mut s, &test(0, cap, &starts, &seeds), Policy::Random(3));
        let mut captured = 0;
        for (l, outcome) in t.done.lanes.iter().enumerate() {
            assert_eq!(outcome.episodes, 1);
            assert!(outcome.steps <= cap as u64);
            let steps = outcome.steps as usize;
            // Present exactly while it acts, absent once it has ended.
            let lanes: Vec<Vec<LaneObservation>> = (0..2).map(|i| t.lane(i, l)).collect();
            for (i, lane) in lanes.iter().enumerate() {
                assert_eq!(lane.len(), steps);
                assert!(lane.iter().all(|o| o.act && o.learn == Learn::Nothing));
                assert!(t.steps[steps..].iter().all(|s| record(&s[i], l).is_none()));
                assert!(t.steps[steps..].iter().all(|s| absent_or_idle(&s[i], l)));
            }
            // The agents no longer see how it ended: replay its world with the actions sent.
            let sent: Vec<Vec<u8>> = (0..2).map(|i| t.sent(i, l)).collect();
            assert!(sent.iter().all(|a| a.len() == steps));
            let mut world = PredatorPrey::new(&c, seeds[l]);
            world.reset_to(&starts[l]).expect("a valid start");
            let mut last = None;
            for k in 0..steps {
                for (i, lane) in lanes.iter().enumerate() {
                    assert_eq!(lane[k].obs, world.observe(i), "lane {l} step {k}");
                }
                let joint: Vec<Action> = sent.iter().map(|a| Action::ALL[a[k] as usize]).collect();
                let out = world.step(&joint);
                if k + 1 < steps {
                    assert!(!out.done);
                    assert!(lanes.iter().enumerate().all(|(i, lane)| lane[k + 1].reward == out.rewards[i]));
                }
                last = Some(out);
            }
            let last = last.expect("at least one step");
            if outcome.capped == 1 {
                assert_eq!(outcome.steps, cap as u64);
                assert!(!last.done);
            } else {
                assert!(last.done && last.captured);
                assert_eq!(last.rewards[..2], [37.5, 37.5]);
                captured += 1;
            }
        }
        assert!(captured > 0, "some lane captures in {cap} steps");
    }

    #[test]
    fn a_lane_does_not_depend_on_the_other_lanes() {
        let c = cfg(6);
        // Training: run 3 alone vs runs 0..=5.
        let alone = drive(&mut server(&c, 9), &train(0, 3, [3]), Policy::Random(4));
        let shared = drive(&mut server(&c, 9), &train(0, 3, 0..6), Policy::Random(4));
        assert_eq!(alone.done.lanes[0], shared.done.lanes[3]);
        for i in 0..2 {
            // The same records, and absent (or idle) once done.
            let a = alone.lane(i, 0);
            let b = shared.lane(i, 3);
            assert_eq!(a, b);
            assert!(shared.steps[a.len()..].iter().all(|s| absent_or_idle(&s[i], 3)));
        }
        // Testing: a lane alone vs among others.
        let starts = random_starts(&c, 6, 1);
        let seeds = [10, 11, 12, 13, 14, 15];
        let alone = drive(&mut server(&c, 9), &test(0, 40, &starts[3..4], &seeds[3..4]), Policy::Random(5));
        let shared = drive(&mut server(&c, 9), &test(0, 40, &starts, &seeds), Policy::Random(5));
        assert_eq!(alone.done.lanes[0], shared.done.lanes[3]);
        for i in 0..2 {
            let a = alone.lane(i, 0);
            let b = shared.lane(i, 3);
            assert_eq!(a, b);
            assert!(shared.steps[a.len()..].iter().all(|s| absent_or_idle(&s[i], 3)));
        }
    }

    #[test]
    fn same_seed_same_observations() {
        let c = cfg(6);
        let run = |seed: u64| {
            let mut s = server(&c, seed);
            let a = drive(&mut s, &train(0, 3, 0..3), Policy::Random(6));
            let starts = random_starts(&c, 4, 2);
            let b = drive(&mut s, &test(1, 25, &starts, &[1, 2, 3, 4]), Policy::Random(6));
            (a.steps, a.done, b.steps, b.done)
        };
        assert_eq!(run(5), run(5));
        assert_ne!(run(5).0, run(6).0);
    }

    #[test]
    fn training_worlds_persist_across_phases() {
        // Two phases of 2 episodes continue run 3's stream exactly like one phase of 4: the
        // first two episodes are the same, and the second phase starts where the third episode
        // of the long phase starts.
        let c = cfg(5);
        let mut split_server = server(&c, 8);
        let first = drive(&mut split_server, &train(0, 2, [3]), Policy::Random(7));
        let other = drive(&mut split_server, &train(1, 2, [4]), Policy::Random(7));
        let second = drive(&mut split_server, &train(2, 2, [3]), Policy::Random(7));
        let whole = drive(&mut server(&c, 8), &train(0, 4, [3]), Policy::Random(7));
        for i in 0..2 {
            let a = first.lane(i, 0);
            let w = whole.lane(i, 0);
            let n = a.len() - 1;
            assert_eq!(a[..n], w[..n]);
            assert_eq!((a[n].learn, w[n].learn), (Learn::Terminal, Learn::Terminal));
            assert_eq!(a[n].reward, w[n].reward);
            assert_eq!(second.lane(i, 0)[0].obs, w[n].obs, "episode 3 starts alike");
        }
        // Different runs get different worlds.
        assert_ne!(first.lane(0, 0)[0].obs, other.lane(0, 0)[0].obs);
        assert_ne!(run_world_seed(8, 3), run_world_seed(8, 4));
        assert_ne!(run_world_seed(8, 3), run_world_seed(9, 3));
    }

    /// Drives a phase (of any stages) with agents that act at random, and returns per step
    /// agent 0's observations (every agent gets the same lanes, checked) and the outcome; also
    /// checks that the stages every run has finished only grow, and gives the most seen.
    fn drive_stages(server: &mut EnvServer, start: &Message) -> (Vec<Observations>, PhaseDone, u32) {
        let mut stages_done = 0;
        let agents = server.config().predators as usize;
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut replies = server.on_message(start).expect("phase start accepted");
        let mut steps: Vec<Observations> = Vec::new();
        loop {
            let mut done = None;
            let mut obs = Vec::new();
            for e in replies.drain(..) {
                match (e.to, e.msg) {
                    (Endpoint::Agent(_), Message::Observations(o)) => obs.push(o),
                    (Endpoint::Coordinator, Message::PhaseDone(d)) => done = Some(d),
                    other => panic!("unexpected reply {other:?}"),
                }
            }
            assert_eq!(obs.len() % agents, 0, "whole steps");
            for step in obs.chunks(agents) {
                assert_eq!(step[0].header.step as usize, steps.len(), "steps in order");
                assert!(step.iter().all(|o| o.lane_ids == step[0].lane_ids && o.last == step[0].last));
                assert!(step[0].lane_ids.windows(2).all(|w| w[0] < w[1]), "ascending: {:?}", step[0].lane_ids);
                steps.push(step[0].clone());
            }
            if let Some(done) = done {
                let last = steps.last().expect("a step");
                assert!(last.last && last.lanes.iter().all(|l| !l.act), "the phase ends with its last step");
                assert_eq!(server.current_step(), None);
                assert_eq!(server.stages_done(), 0, "outside a phase");
                return (steps, done, stages_done);
            }
            assert!(server.stages_done() >= stages_done, "stages done only grow");
            stages_done = server.stages_done();
            let step = &obs[obs.len() - agents..];
            assert!(!step[0].last, "a last step ends the phase");
            assert!(step[0].lanes.iter().any(|l| l.act), "the env-server waits only on steps in which a lane acts");
            for o in step {
                let lanes = o
                    .lanes
                    .iter()
                    .map(|l| if l.act { rng.random_range(0..NUM_ACTIONS as u8) } else { NO_ACTION })
                    .collect();
                replies = server.on_message(&actions(o.header.phase, o.header.step, o.to, lanes)).expect("actions");
            }
            assert!(steps.len() < 1_000_000, "phase does not end");
        }
    }

    #[test]
    fn each_run_goes_through_the_stages_of_a_phase_on_its_own() {
        let c = cfg(4);
        let starts = random_starts(&c, 3, 4);
        let stages = vec![
            PhaseKind::Train { episodes: 2, max_steps: 0 },
            PhaseKind::Test { max_steps: 6 },
            PhaseKind::Train { episodes: 1, max_steps: 5 },
        ];
        for runs in [vec![0u16], vec![0, 1, 2]] {
            // Lanes by stage, then run: train 1 lane a run, test one per start.
            let mut lanes = Vec::new();
            for (stage, kind) in stages.iter().enumerate() {
                for &run in &runs {
                    let stage = stage as u16;
                    match kind {
                        PhaseKind::Train { .. } => lanes.push(LaneSpec { run, stage, start: None, seed: 0 }),
                        PhaseKind::Test { .. } => lanes.extend(starts.iter().enumerate().map(|(k, s)| LaneSpec {
                            run,
                            stage,
                            start: Some(*s),
                            seed: k as u64,
                        })),
                    }
                }
            }
            let p = PhaseStart { header: Header::new(RUN, 10, 0), stages: stages.clone(), order: vec![0, 1], lanes };
            let (steps, done, stages_done) = drive_stages(&mut server(&c, 8), &Message::PhaseStart(p.clone()));
            // Every run gets to its last stage before the phase ends; none is finished then.
            assert_eq!(stages_done, 2, "stages every run has finished");
            let trains = |l: &usize| p.lanes[*l].stage != 1;
            let train_steps: u64 = (0..p.lanes.len()).filter(trains).map(|l| done.lanes[l].steps).sum();
            assert_eq!(done.train_steps, train_steps);
            let stepped =
                |o: &Observations| o.lanes.iter().zip(&o.lane_ids).any(|(r, &l)| r.act && trains(&(l as usize)));
            let rounds = steps.iter().filter(|o| stepped(o)).count() as u32;
            assert_eq!(done.train_rounds, rounds, "rounds in which a training lane acted");
            assert!(done.train_rounds < done.header.step, "the tests take rounds of their own");
            // Each lane is present in one run of steps.
            let span = |l: usize| {
                let at: Vec<usize> = (0..steps.len()).filter(|&k| steps[k].lane_ids.contains(&(l as u32))).collect();
                assert!(!at.is_empty() && at.windows(2).all(|w| w[1] == w[0] + 1), "lane {l} at steps {at:?}");
                (at[0], at[at.len() - 1])
            };
            let rec = |k: usize, l: usize| record(&steps[k], l).copied().expect("present");
            let mut mixed = false;
            for &run in &runs {
                let of = |stage: u16| -> Vec<usize> {
                    (0..p.lanes.len()).filter(|&l| p.lanes[l].run == run && p.lanes[l].stage == stage).collect()
                };
                let (train, test, more) = (of(0)[0], of(1), of(2)[0]);
                let (a0, b0) = span(train);
                assert_eq!(a0, 0, "run {run} starts at once");
                assert_eq!((rec(b0, train).act, rec(b0, train).learn), (false, Learn::Terminal), "run {run}");
                // The tests start in the step after the one that learns the last transition.
                let mut tests_end = 0;
                for &l in &test {
                    let (a, b) = span(l);
                    assert_eq!(a, b0 + 1, "run {run}: test lane {l} starts after training");
                    assert_eq!((rec(a, l).act, rec(a, l).learn), (true, Learn::Nothing));
                    tests_end = tests_end.max(b);
                }
                let (a2, _) = span(more);
                assert_eq!(a2, tests_end + 1, "run {run}: training goes on after its last test lane");
                assert_eq!(rec(a2, more).learn, Learn::Nothing, "a new episode");
                assert_eq!(done.lanes[train].episodes, 2);
                assert_eq!(done.lanes[more].episodes, 1);
                assert!(test.iter().all(|&l| done.lanes[l].episodes == 1));
                mixed |= steps.iter().any(|o| {
                    let stage_of = |l: &u32| p.lanes[*l as usize].stage;
                    o.lane_ids.iter().any(|l| stage_of(l) == 0) && o.lane_ids.iter().any(|l| stage_of(l) == 1)
                });
            }
            if runs.len() == 1 {
                // Nothing acts while the last transition is learnt: that step gets no actions.
                assert!(steps[..steps.len() - 1].iter().any(|o| o.lanes.iter().all(|l| !l.act)));
            } else {
                assert!(mixed, "some run tested while another trained");
            }
        }
    }

    #[test]
    fn empty_phases_end_at_once() {
        let c = cfg(5);
        let mut s = server(&c, 1);
        let t = drive(&mut s, &train(0, 0, [0, 1]), Policy::Stay);
        assert_eq!(t.steps.len(), 1);
        assert!(t.steps[0].iter().all(|o| o.lane_ids.is_empty() && o.lanes.is_empty()));
        assert!(t.steps[0].iter().all(|o| (0..2).all(|l| absent_or_idle(o, l))));
        assert_eq!(t.done.lanes, vec![LaneOutcome::default(); 2]);
        let t = drive(&mut s, &test(1, 5, &[], &[]), Policy::Stay);
        assert!(t.steps[0].iter().all(|o| o.lane_ids.is_empty() && o.lanes.is_empty()));
        assert!(t.done.lanes.is_empty());
        assert_eq!(s.current_step(), None);
    }

    /// Asserts that `msg` is rejected with an error matching `want` and changes nothing.
    fn rejected(s: &mut EnvServer, msg: &Message, want: impl Fn(&EnvError) -> bool) {
        let before = s.clone();
        match s.on_message(msg) {
            Err(e) => {
                assert!(want(&e), "unexpected error {e:?}");
                assert!(!e.to_string().is_empty());
            }
            Ok(r) => panic!("accepted {msg:?}: {r:?}"),
        }
        assert_eq!(*s, before, "a rejected message changed the server");
    }

    #[test]
    fn wrong_run_or_version_is_rejected() {
        let c = cfg(10);
        let mut s = server(&c, 1);
        let mut bad = train(0, 1, [0]);
        if let Message::PhaseStart(p) = &mut bad {
            p.header.run_id = RUN + 1;
        }
        rejected(&mut s, &bad, |e| matches!(e, EnvError::Protocol(ProtocolError::Run { .. })));
        s.on_message(&train(0, 1, [0])).unwrap();
        let mut bad = actions(0, 0, 0, vec![0]);
        if let Message::Actions(a) = &mut bad {
            a.header.run_id = RUN + 1;
        }
        rejected(&mut s, &bad, |e| {
            matches!(e, EnvError::Protocol(ProtocolError::Run { from: Endpoint::Agent(0), .. }))
        });
        if let Message::Actions(a) = &mut bad {
            a.header.run_id = RUN;
            a.header.version += 1;
        }
        rejected(&mut s, &bad, |e| matches!(e, EnvError::Protocol(ProtocolError::Version { .. })));
        // The phase goes on unaffected.
        assert!(s.on_message(&actions(0, 0, 0, vec![0])).unwrap().is_empty());
        assert_eq!(s.on_message(&actions(0, 0, 1, vec![0])).unwrap().len(), 2);
        assert_eq!(s.current_step(), Some((0, 1)));
    }

    #[test]
    fn bad_actions_are_rejected() {
        let c = cfg(10);
        let mut s = server(&c, 1);
        assert_eq!(s.awaited_agents(), 0, "no phase, no step to wait for");
        s.on_message(&train(3, 1, [0, 1])).unwrap();
        assert_eq!(s.awaited_agents(), 2);
        s.on_message(&actions(3, 0, 0, vec![0, 4])).unwrap();
        assert_eq!(s.awaited_agents(), 1);
        rejected(&mut s, &actions(3, 0, 0, vec![0, 4]), |e| *e == EnvError::DuplicateActions { agent: 0, step: 0 });
        rejected(&mut s, &actions(3, 1, 1, vec![0, 0]), |e| {
            matches!(e, EnvError::WrongStep { got_step: 1, step: 0, .. })
        });
        rejected(&mut s, &actions(2, 0, 1, vec![0, 0]), |e| {
            matches!(e, EnvError::WrongStep { got_phase: 2, phase: 3, .. })
        });
        rejected(&mut s, &actions(3, 0, 2, vec![0, 0]), |e| *e == EnvError::UnknownAgent { agent: 2, agents: 2 });
        rejected(&mut s, &actions(3, 0, 1, vec![0]), |e| matches!(e, EnvError::LaneCount { got: 1, expected: 2, .. }));
        rejected(&mut s, &actions(3, 0, 1, vec![0, 0, 0]), |e| {
            matches!(e, EnvError::LaneCount { got: 3, expected: 2, .. })
        });
        rejected(&mut s, &actions(3, 0, 1, vec![0, 5]), |e| {
            matches!(e, EnvError::InvalidAction { lane: 1, value: 5, acting: true, .. })
        });
        rejected(&mut s, &actions(3, 0, 1, vec![NO_ACTION, 0]), |e| {
            matches!(e, EnvError::InvalidAction { lane: 0, acting: true, .. })
        });
        let deltas =
            Message::Deltas(protocol::Deltas { header: Header::new(RUN, 3, 0), from: 1, to: 0, lanes: vec![] });
        rejected(&mut s, &deltas, |e| matches!(e, EnvError::Unexpected { kind: "deltas", .. }));
        rejected(&mut s, &train(4, 1, [0]), |e| *e == EnvError::PhaseRunning { running: 3, requested: 4 });
        assert_eq!(s.awaited_agents(), 1, "rejected messages count for nothing");
        assert_eq!(s.on_message(&actions(3, 0, 1, vec![0, 0])).unwrap().len(), 2);
        assert_eq!(s.awaited_agents(), 2, "the next step waits for both again");

        // Actions after the phase is over (a test cap of one step).
        let mut w = server(&c, 1);
        let starts = random_starts(&c, 2, 1);
        w.on_message(&test(0, 1, &starts, &[0, 1])).unwrap();
        w.on_message(&actions(0, 0, 0, vec![0, 0])).unwrap();
        let r = w.on_message(&actions(0, 0, 1, vec![0, 0])).unwrap();
        let (obs, done) = split(r, 2);
        assert!(done.is_some());
        assert_eq!(w.awaited_agents(), 0, "the phase is over");
        assert!(obs.iter().all(|o| o.lane_ids.is_empty() && o.lanes.is_empty()));
        rejected(&mut w, &actions(0, 1, 0, vec![]), |e| matches!(e, EnvError::NoPhase { agent: 0, step: 1, .. }));
        rejected(&mut w, &actions(0, 1, 0, vec![0, 0]), |e| matches!(e, EnvError::NoPhase { agent: 0, step: 1, .. }));
    }

    /// An agent's strategy: per lane, executed (or PENDING), greedy (or PENDING), the agent it
    /// depends on (or NO_AGENT) and its best responses.
    fn strategy(phase: u32, step: u32, from: u8, lanes: &[(u8, u8, u8, [u8; NUM_ACTIONS])]) -> Message {
        let mut a = Actions::fixed(Header::new(RUN, phase, step), from, lanes.iter().map(|l| l.0).collect());
        a.strategy = lanes.iter().map(|l| l.1).chain(lanes.iter().map(|l| l.2)).collect();
        a.strategy.extend(lanes.iter().filter(|l| l.2 != NO_AGENT).flat_map(|l| l.3));
        Message::Actions(a)
    }

    #[test]
    fn strategies_resolve_to_the_greedy_or_the_explored_action() {
        let c = cfg(10);
        let mut s = server(&c, 1);
        s.on_message(&train(0, 1, [0, 1])).unwrap();
        // Agent 0's best response to agent 1's greedy action; in lane 1 it explores (action 2).
        let responses = [[4, 3, 2, 1, 0], [0, 0, 0, 0, 1]];
        let zero = strategy(0, 0, 0, &[(PENDING, PENDING, 1, responses[0]), (2, PENDING, 1, responses[1])]);
        assert!(s.on_message(&zero).unwrap().is_empty());
        // Agent 1 must say its greedy action, which differs from its executed one in lane 1.
        rejected(
            &mut s,
            &actions(0, 0, 1, vec![3, 0]),
            |e| matches!(e, EnvError::Strategy { agent: 1, what } if what.contains("did not send")),
        );
        let mut one = actions(0, 0, 1, vec![3, 0]);
        if let Message::Actions(a) = &mut one {
            a.strategy = vec![3, 4];
        }
        let (obs, _) = split(s.on_message(&one).unwrap(), 2);
        let joint = |l: usize| obs[0].lanes[l].joint_action[..2].to_vec();
        // Lane 0: agent 0's greedy response to 3 is 1. Lane 1: explored 2 (its greedy, 1, is not executed).
        assert_eq!((joint(0), joint(1)), (vec![1, 3], vec![2, 0]));
        assert_eq!(obs[1].lanes[0].joint_action, obs[0].lanes[0].joint_action);

        // Malformed strategies change nothing.
        let r = responses[0];
        let bad = |lanes: &[(u8, u8, u8, [u8; NUM_ACTIONS])]| strategy(0, 1, 0, lanes);
        let is_strategy = |e: &EnvError| matches!(e, EnvError::Strategy { agent: 0, .. });
        rejected(&mut s, &bad(&[(PENDING, PENDING, 0, r), (0, 0, NO_AGENT, r)]), is_strategy);
        rejected(&mut s, &bad(&[(PENDING, PENDING, 2, r), (0, 0, NO_AGENT, r)]), is_strategy);
        rejected(&mut s, &bad(&[(PENDING, PENDING, 1, [0, 0, 0, 0, 5]), (0, 0, NO_AGENT, r)]), is_strategy);
        rejected(&mut s, &bad(&[(PENDING, 3, 1, r), (0, 0, NO_AGENT, r)]), is_strategy);
        rejected(&mut s, &bad(&[(PENDING, PENDING, NO_AGENT, r), (0, 0, NO_AGENT, r)]), is_strategy);
        let mut short = bad(&[(PENDING, PENDING, 1, r), (0, 0, NO_AGENT, r)]);
        if let Message::Actions(a) = &mut short {
            a.strategy.pop();
        }
        rejected(&mut s, &short, is_strategy);
        let mut pending_alone = actions(0, 1, 0, vec![PENDING, 0]);
        rejected(&mut s, &pending_alone, |e| matches!(e, EnvError::InvalidAction { lane: 0, value: PENDING, .. }));
        // A strategy may depend only on an agent after its sender in the elimination order
        // (0, 1): no two strategies can wait for each other.
        s.on_message(&bad(&[(PENDING, PENDING, 1, r), (0, 0, NO_AGENT, r)])).unwrap();
        let cycle = strategy(0, 1, 1, &[(PENDING, PENDING, 0, r), (0, 0, NO_AGENT, r)]);
        rejected(
            &mut s,
            &cycle,
            |e| matches!(e, EnvError::Strategy { agent: 1, what } if what.contains("elimination order [0, 1]")),
        );
        if let Message::Actions(a) = &mut pending_alone {
            a.from = 1;
            a.lanes = vec![0, 0];
            a.strategy = vec![0, 0];
        }
        let (obs, _) = split(s.on_message(&pending_alone).unwrap(), 2);
        assert_eq!(obs[0].lanes[0].joint_action[..2], [4, 0]);
    }

    /// Agent `from`'s executed actions with those of the agents it `carries`, each given as
    /// (executed, greedy) per lane.
    fn carrying(phase: u32, step: u32, from: u8, own: Vec<u8>, carried: &[(u8, Vec<u8>, Vec<u8>)]) -> Message {
        let mut a = Actions::fixed(Header::new(RUN, phase, step), from, own);
        for (agent, executed, greedy) in carried {
            a.carries |= 1 << agent;
            a.carries_greedy |= !greedy.is_empty();
            a.lanes.extend_from_slice(executed);
            a.lanes.extend_from_slice(greedy);
        }
        Message::Actions(a)
    }

    #[test]
    fn an_agent_may_carry_the_actions_of_agents_whose_strategies_rode_to_it() {
        let c = WorldConfig { predators: 3, ..cfg(10) };
        let mut s = EnvServer::new(RUN, c.clone(), 1, 3);
        let mut start = train(0, 1, [0, 1]);
        // The helper's order is of two agents: refused for three.
        rejected(&mut s, &start, |e| matches!(e, EnvError::Order { agents: 3, .. }));
        if let Message::PhaseStart(p) = &mut start {
            p.order = vec![0, 1, 0];
            rejected(&mut s, &Message::PhaseStart(p.clone()), |e| matches!(e, EnvError::Order { agents: 3, .. }));
            p.order = vec![0, 1, 2];
        }
        s.on_message(&start).unwrap();
        // Agent 2 carries agent 0 (explored 4 in lane 1) and agent 1; nothing else is awaited.
        let both = carrying(0, 0, 2, vec![3, 2], &[(0, vec![1, 4], vec![1, 0]), (1, vec![0, 2], vec![0, 2])]);
        let (obs, _) = split(s.on_message(&both).unwrap(), 3);
        assert_eq!(obs[0].lanes[0].joint_action[..3], [1, 0, 3]);
        assert_eq!(obs[2].lanes[1].joint_action[..3], [4, 2, 2]);

        // Carried and own messages mix: agent 1 alone, then agent 2 carrying agent 0.
        s.on_message(&actions(0, 1, 1, vec![1, 1])).unwrap();
        // Malformed carried actions change nothing.
        let is_carried = |e: &EnvError| matches!(e, EnvError::CarriedActions { agent: 2, .. });
        rejected(&mut s, &carrying(0, 1, 2, vec![0, 0], &[(2, vec![0, 0], vec![0, 0])]), is_carried);
        rejected(&mut s, &carrying(0, 1, 2, vec![0, 0], &[(5, vec![0, 0], vec![0, 0])]), is_carried);
        rejected(&mut s, &carrying(0, 1, 2, vec![0, 0], &[(0, vec![0], vec![0, 0])]), is_carried);
        rejected(&mut s, &carrying(0, 1, 2, vec![0, 0], &[(1, vec![0, 0], vec![0, 0])]), |e| {
            matches!(e, EnvError::DuplicateActions { agent: 1, step: 1 })
        });
        // A bad action of the carried agent is refused as that agent's, and the sender's own part
        // (valid) is not kept either.
        rejected(&mut s, &carrying(0, 1, 2, vec![0, 0], &[(0, vec![0, 7], vec![0, 0])]), |e| {
            matches!(e, EnvError::InvalidAction { agent: 0, lane: 1, value: 7, .. })
        });
        let (obs, _) = split(s.on_message(&carrying(0, 1, 2, vec![3, 3], &[(0, vec![2, 2], vec![2, 2])])).unwrap(), 3);
        assert_eq!(obs[1].lanes[0].joint_action[..3], [2, 1, 3]);
        // Without the greedy actions (nothing depends on them): one array per carried agent.
        rejected(&mut s, &carrying(0, 2, 2, vec![0, 0], &[(0, vec![1, 1], vec![]), (1, vec![0], vec![])]), is_carried);
        let two = carrying(0, 2, 2, vec![0, 4], &[(0, vec![1, 1], vec![]), (1, vec![3, 0], vec![])]);
        let (obs, _) = split(s.on_message(&two).unwrap(), 3);
        assert_eq!(obs[0].lanes[1].joint_action[..3], [1, 0, 4]);
        // A strategy that depends on a carried agent needs its greedy actions.
        let zero = strategy(0, 3, 0, &[(PENDING, PENDING, 1, [0, 1, 2, 3, 4]), (1, 1, NO_AGENT, [0; NUM_ACTIONS])]);
        s.on_message(&zero).unwrap();
        rejected(
            &mut s,
            &carrying(0, 3, 2, vec![0, 0], &[(1, vec![3, 0], vec![])]),
            |e| matches!(e, EnvError::Strategy { agent: 1, what } if what.contains("did not send")),
        );
        let (obs, _) = split(s.on_message(&carrying(0, 3, 2, vec![0, 0], &[(1, vec![3, 0], vec![4, 0])])).unwrap(), 3);
        // Lane 0: agent 0's response to agent 1's greedy 4 is 4, though agent 1 executes 3.
        assert_eq!(obs[0].lanes[0].joint_action[..3], [4, 3, 0]);
    }

    #[test]
    fn idle_lanes_take_only_no_action() {
        // Training: a lane that has finished its episodes is present once more (to learn its
        // terminal transition) and takes only NO_ACTION while other lanes go on acting; after
        // that it is absent and an old-style dense message is refused.
        let c = WorldConfig { penalty_ends_episode: true, ..cfg(5) };
        let mut s = server(&c, 1);
        let policy = Policy::Random(8);
        let start = train(0, 1, 0..4);
        let mut rngs = policy_rngs(&start, 2, policy);
        let (mut obs, done) = split(s.on_message(&start).unwrap(), 2);
        assert!(done.is_none());
        let (mut learning, mut left) = (false, false);
        loop {
            let o = &obs[0];
            let (phase, step) = (o.header.phase, o.header.step);
            let answers: Vec<Vec<u8>> = obs.iter().map(|o| respond(o, &mut rngs[o.to as usize], policy)).collect();
            let stopped = o.lanes.iter().position(|r| !r.act);
            if let (Some(k), Some(m)) = (stopped, o.lanes.iter().position(|r| r.act)) {
                learning = true;
                assert_eq!(o.lanes[k].learn, Learn::Terminal);
                let (l, lm) = (o.lane_ids[k] as usize, o.lane_ids[m] as usize);
                let mut bad = answers[0].clone();
                bad[k] = 0;
                rejected(&mut s, &actions(phase, step, 0, bad), |e| {
                    *e == EnvError::InvalidAction { agent: 0, lane: l, value: 0, acting: false }
                });
                let mut bad = answers[0].clone();
                bad[m] = NO_ACTION;
                rejected(&mut s, &actions(phase, step, 0, bad), |e| {
                    *e == EnvError::InvalidAction { agent: 0, lane: lm, value: NO_ACTION, acting: true }
                });
            }
            if o.lane_ids.len() < 4 {
                // Some lane has left: one action per phase lane is the wrong length.
                left = true;
                let dense: Vec<u8> =
                    (0..4).map(|l| record(o, l).map_or(NO_ACTION, |r| if r.act { 0 } else { NO_ACTION })).collect();
                rejected(&mut s, &actions(phase, step, 1, dense), |e| {
                    *e == EnvError::LaneCount { from: Endpoint::Agent(1), got: 4, expected: o.lane_ids.len() }
                });
            }
            assert!(s.on_message(&actions(phase, step, 0, answers[0].clone())).unwrap().is_empty());
            let (next, done) = split(s.on_message(&actions(phase, step, 1, answers[1].clone())).unwrap(), 2);
            // A lane that was present without acting has left.
            for (&l, _) in o.lane_ids.iter().zip(&o.lanes).filter(|(_, r)| !r.act) {
                assert!(next.iter().all(|n| record(n, l as usize).is_none()), "lane {l} left");
            }
            if done.is_some() {
                break;
            }
            obs = next;
        }
        assert!(learning && left, "the phase shows a learning-only lane and a lane that has left");

        // Testing: lane 0 captures at once and is absent from then on; lane 1 goes on.
        let c = cfg(10);
        let p = |x, y| Pos { x, y };
        let mut capture = StartConfig::new(&[p(5, 5)], &[]);
        capture.predators[0] = p(5, 4);
        capture.predators[1] = p(6, 5);
        let mut far = capture;
        far.predators[1] = p(0, 0);
        let mut s = server(&c, 1);
        s.on_message(&test(0, 10, &[capture, far], &[0, 1])).unwrap();
        s.on_message(&actions(0, 0, 0, vec![0, 0])).unwrap();
        let r = s.on_message(&actions(0, 0, 1, vec![4, 0])).unwrap();
        let (obs, done) = split(r, 2);
        assert!(done.is_none());
        for o in &obs {
            assert_eq!(o.lane_ids, [1]);
            assert!(absent_or_idle(o, 0));
            assert!(o.lanes[0].act);
            assert_eq!(o.lanes[0].joint_action[..2], [0, 0]);
        }
        // The old dense format (NO_ACTION for the finished lane) is refused.
        rejected(&mut s, &actions(0, 1, 0, vec![NO_ACTION, 0]), |e| {
            *e == EnvError::LaneCount { from: Endpoint::Agent(0), got: 2, expected: 1 }
        });
        rejected(&mut s, &actions(0, 1, 0, vec![NO_ACTION]), |e| {
            *e == EnvError::InvalidAction { agent: 0, lane: 1, value: NO_ACTION, acting: true }
        });
        // Lane 1 stays in place to its cap; lane 0 ended with its capture in one step.
        let mut step = 1;
        let done = loop {
            s.on_message(&actions(0, step, 0, vec![0])).unwrap();
            let (obs, done) = split(s.on_message(&actions(0, step, 1, vec![0])).unwrap(), 2);
            step += 1;
            if let Some(done) = done {
                assert!(obs.iter().all(|o| o.lane_ids.is_empty()));
                break done;
            }
            assert!(obs.iter().all(|o| o.lane_ids == [1] && absent_or_idle(o, 0)));
        };
        assert_eq!(step, 10);
        assert_eq!(
            done.lanes,
            [LaneOutcome { episodes: 1, steps: 1, capped: 0 }, LaneOutcome { episodes: 1, steps: 10, capped: 1 }]
        );
    }

    /// 4 predators, each owning its own rules and pair rules with every later one that hold
    /// within `reach` (`u32::MAX`: anywhere).
    fn pair_topology(reach: u32) -> Topology {
        let n = 4;
        let scopes = (0..n).map(|k| (k..n).map(|j| if j == k { vec![k] } else { vec![k, j] }).collect()).collect();
        let reaches = (0..n).map(|k| (k..n).map(|j| if j == k { u32::MAX } else { reach }).collect()).collect();
        Topology::with_reach(vec![NUM_ACTIONS as u8; n as usize], scopes, reaches).expect("topology")
    }

    #[test]
    fn planned_steps_give_each_agent_the_part_it_would_plan_itself() {
        let cfg = WorldConfig { predators: 4, ..cfg(9) };
        let topology = pair_topology(3);
        let mut s = server(&cfg, 5);
        s.plan_steps(topology.clone()).expect("a topology of 4 agents");
        let order = vec![2, 0, 3, 1];
        let Message::PhaseStart(mut p) = train(0, 6, 0..3) else { unreachable!() };
        p.order = order.clone();
        let start = Message::PhaseStart(p);
        let trace = drive(&mut s, &start, Policy::Random(3));
        let (mut planned, mut differ) = (0, 0);
        for step in &trace.steps {
            let acting = step[0].lanes.iter().any(|l| l.act);
            for o in step {
                let Some(part) = o.plan else {
                    assert!(!acting, "step {} has acting lanes but no plan", o.header.step);
                    continue;
                };
                // What agent o.to plans from its own observations (offsets to the others).
                let mut distances = agent::maxplus::PairDistances::far();
                for l in o.lanes.iter().filter(|l| l.act) {
                    distances.add_lane_centred(cfg.grid(), &l.obs.others[..4]);
                }
                let mut e = agent::ve::Eliminator::new(o.to, &topology, &order).expect("eliminator");
                let phase_part = e.plan().part();
                e.plan_step(&topology, &distances, &mut Outbox::new());
                assert_eq!(part, e.plan().part(), "agent {} step {}", o.to, o.header.step);
                planned += 1;
                differ += usize::from(part != phase_part);
            }
        }
        assert!(planned > 100, "{planned} planned parts");
        // Predators far apart exchange less than the plan for every possible pair.
        assert!(differ > planned / 4, "{differ} of {planned} parts differ from the phase's plan");

        // Unbounded pairs: nothing to gain, the agents keep the phase's plan.
        let mut s = server(&cfg, 5);
        s.plan_steps(pair_topology(u32::MAX)).expect("a topology of 4 agents");
        let trace = drive(&mut s, &start, Policy::Random(3));
        assert!(trace.steps.iter().flatten().all(|o| o.plan.is_none()));
    }

    #[test]
    fn step_plans_need_a_matching_topology_and_order() {
        let cfg = WorldConfig { predators: 4, ..cfg(9) };
        let mut s = server(&cfg, 5);
        let three =
            Topology::with_reach(vec![5; 3], vec![vec![vec![0, 1]], vec![], vec![]], vec![vec![2], vec![], vec![]]);
        assert!(matches!(s.plan_steps(three.expect("topology")), Err(EnvError::Plan(_))));
        s.plan_steps(pair_topology(3)).expect("a topology of 4 agents");
        let Message::PhaseStart(mut p) = train(0, 6, 0..1) else { unreachable!() };
        p.order = vec![0, 1, 1, 3];
        rejected(&mut s, &Message::PhaseStart(p), |e| matches!(e, EnvError::Order { agents: 4, .. }));
    }

    #[test]
    fn bad_phase_starts_are_rejected() {
        let c = cfg(10);
        let mut s = server(&c, 1);
        let starts = random_starts(&c, 2, 1);
        let mut no_start = test(0, 10, &starts, &[0, 1]);
        if let Message::PhaseStart(p) = &mut no_start {
            p.lanes[1].start = None;
        }
        rejected(&mut s, &no_start, |e| *e == EnvError::MissingStart { lane: 1 });
        let mut bad = starts.clone();
        bad[0].predators[1] = bad[0].prey[0];
        rejected(&mut s, &test(0, 10, &bad, &[0, 1]), |e| {
            matches!(e, EnvError::BadStart { lane: 0, source: WorldError::SharedCell { .. } })
        });
        bad[0].predators[1] = Pos { x: 10, y: 0 };
        rejected(&mut s, &test(0, 10, &bad, &[0, 1]), |e| {
            matches!(e, EnvError::BadStart { source: WorldError::OutOfGrid { .. }, .. })
        });
        rejected(&mut s, &test(0, 0, &starts, &[0, 1]), |e| *e == EnvError::ZeroStepCap);
        rejected(&mut s, &train(0, 1, [0, 2, 0]), |e| *e == EnvError::DuplicateRun { run: 0, first: 0, second: 2 });
        // A persistent world survives a rejected phase start untouched.
        s.on_message(&train(0, 1, [0])).unwrap();
    }

    #[test]
    fn construction_is_checked() {
        let c = cfg(10);
        assert!(matches!(
            EnvServer::try_new(RUN, c.clone(), 0, 3),
            Err(EnvError::AgentCount { agents: 3, predators: 2 })
        ));
        let bad = WorldConfig { width: 2, ..c.clone() };
        assert!(matches!(EnvServer::try_new(RUN, bad, 0, 2), Err(EnvError::World(WorldError::Config(_)))));
        assert_eq!(EnvServer::new(RUN, c, 0, 2).run_id(), RUN);
    }
}
