//! The agent state machine: conditioning, variable elimination, exploration and the SCQ
//! update (Eq. 9, Eq. 10), driven only by messages.
//!
//! One training step for transition (s, a, R, s') at an agent `me` (all lanes at once):
//! 1. [`Observations`] arrive with s', R_me and the executed joint action a. The agent reads
//!    its rules active in (s, a) and their contributions ρ_j/n_j to every member's Q_i(s, a)
//!    (Eq. 9) — after the previous step's writes and before this step's.
//! 2. It conditions its rules on s' and runs variable elimination ([`Eliminator`]) → a*.
//!    It explores (ε-greedy) and sends its executed action to the env.
//! 3. [`Decisions`] (a*_me) go to the owners of rules `me` is in; with the members' a* the
//!    owner reads its rules active in (s', a*) → contributions to Q_i(s', a*).
//! 4. [`Contributions`] go to the members; each member sums them into Q_i(s,a), Q_i(s',a*)
//!    and returns `δ_i = R_i + γ Q_i(s',a*) − Q_i(s,a)` in [`Deltas`] (no bootstrap after a
//!    terminal transition).
//! 5. The owner writes `ρ_j += α Σ_{i∈j} δ_i` (Eq. 10) for every active rule: all deltas are
//!    complete before any rule is written.
//!
//! One variable elimination per step serves both the update of the previous transition and the
//! action in s' (the greedy action in s' is computed before the update of (s, a)).

use std::collections::VecDeque;
use std::mem::take;
use std::sync::Arc;

use protocol::{
    Actions, AgentDone, ContributionTables, Contributions, Decisions, Deltas, Endpoint, Envelope, FactorBatch, Header,
    LaneContribution, LaneDecision, Learn, Message, Observations, Outbox, PhaseKind, PhaseStart, ProtocolError, Spare,
    Spares, NO_ACTION,
};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use world::{AgentId, WorldConfig, MAX_AGENTS};

use crate::manual::manual_joint_action;
use crate::maxplus::MaxPlus;
use crate::rules::{CompiledRules, ConditionScratch, NO_BUCKET};
use crate::ve::{DenseLanes, Eliminator, Topology, VeState};
use protocol::derive_seed;

mod config;
mod explore;
mod on_the_way;
mod rounds;
mod snapshot;

pub use config::{Exploration, LearnConfig, Maximizer, Target, Ties, Update, DEFAULT_MAX_PLUS_ITERATIONS};
use rounds::{Peers, Slots};
pub use snapshot::AgentRunSnapshot;

/// How many lanes ahead of its conditioning a lane's values are asked for: enough for a miss
/// to the last-level cache to arrive, few enough that a step's thousands of test lanes do not
/// evict them before their turn (a step of ten lanes asks for all of them first).
const PREFETCH_AHEAD: usize = 16;

/// How an agent chooses actions.
#[derive(Clone, Debug)]
pub enum Behaviour {
    /// By its value rules (shared structure; values are per run).
    Rules(Arc<CompiledRules>),
    /// By the manual policy.
    Manual,
}

/// An error that stops the agent from acting on a message.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AgentError {
    /// The message was rejected.
    #[error(transparent)]
    Protocol(#[from] ProtocolError),
    /// A configuration that cannot work.
    #[error("agent configuration: {0}")]
    Config(String),
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Stage {
    Idle,
    Ve,
    Decisions,
    Contributions,
    Deltas,
}

#[derive(Clone, Copy, Debug)]
struct Lane {
    run: u16,
    /// The lane's stage trains (explores and learns).
    trains: bool,
    learn: Learn,
    act: bool,
    reward: f64,
    greedy: u8,
    executed: u8,
    /// This step's exploratory action ([`NO_ACTION`]: the greedy one), drawn once.
    explore: u8,
    /// Contributions of my active rules in (s, a) to each member's Q.
    q_current: [f64; MAX_AGENTS],
    /// Contributions of my active rules in (s', a*) to each member's Q.
    q_next: [f64; MAX_AGENTS],
    /// δ of every member of my rules.
    delta: [f64; MAX_AGENTS],
    active_start: u32,
    active_end: u32,
    /// Agent- and edge-based updates: how many pairs with me have an active rule of mine in
    /// (s, a), and what I sent my owners instead of δ (δ/|Γ| or R/|Γ|).
    own_edges: u32,
    own_share: f64,
}

impl Lane {
    const BLANK: Lane = Lane {
        run: 0,
        trains: false,
        learn: Learn::Nothing,
        act: false,
        reward: 0.0,
        greedy: NO_ACTION,
        executed: NO_ACTION,
        explore: NO_ACTION,
        q_current: [0.0; MAX_AGENTS],
        q_next: [0.0; MAX_AGENTS],
        delta: [0.0; MAX_AGENTS],
        active_start: 0,
        active_end: 0,
        own_edges: 0,
        own_share: 0.0,
    };

    /// A blank lane of `run`, in a stage that trains or not, as far as its first `agents`
    /// entries are read.
    #[inline]
    fn reset(&mut self, run: u16, trains: bool, agents: usize) {
        let b = Lane::BLANK;
        self.run = run;
        self.trains = trains;
        self.learn = b.learn;
        self.act = b.act;
        self.reward = b.reward;
        self.greedy = b.greedy;
        self.executed = b.executed;
        self.explore = b.explore;
        // One loop over the three arrays: three `fill`s were three `memset` calls a lane, for
        // a couple of entries each (a launch's test phases reset 5,000 lanes a step).
        for ((c, n), d) in
            self.q_current[..agents].iter_mut().zip(&mut self.q_next[..agents]).zip(&mut self.delta[..agents])
        {
            *c = 0.0;
            *n = 0.0;
            *d = 0.0;
        }
        self.active_start = b.active_start;
        self.active_end = b.active_end;
        self.own_edges = b.own_edges;
        self.own_share = b.own_share;
    }
}

impl protocol::Node for Agent {
    type Error = AgentError;
    fn on(&mut self, msg: &mut Message, out: &mut Outbox) -> Result<(), AgentError> {
        self.on_message(msg, out)
    }
}

/// One predator's agent: holds only its own rules, one value table per run.
pub struct Agent {
    me: AgentId,
    /// The experiment's seed (for the tie-breaking streams).
    seed: u64,
    /// Global index of this agent's run 0.
    first_run: u16,
    run_id: u64,
    world: WorldConfig,
    /// What my rules see of the world (`world.view_radius`).
    view: world::View,
    /// The derived features my rules read (the coordination radius if some rule reads
    /// [`world::Feature::Coordinated`]), computed for each observation.
    derived: world::DerivedFeatures,
    learn: LearnConfig,
    behaviour: Behaviour,
    topology: Topology,
    /// Whether some pair's rules hold only within a distance (then max-plus and the learning
    /// rounds exchange only over the pairs within reach), the distances of this step (s') and
    /// of the previous one (s; all zero after a phase start, so that nothing is left out), and
    /// per (owner, member) the reach of the owner's rules over the member.
    bounded_reach: bool,
    /// Boxed so that the swap at the end of every step moves two pointers, not 1 KB (which
    /// was 2% of a step's instructions).
    pair_distances: Box<crate::maxplus::PairDistances>,
    prev_distances: Box<crate::maxplus::PairDistances>,
    /// The peers within reach in those distances (s' and s), as bits: the learning rounds
    /// test a bit per peer instead of looking a distance and a reach up.
    near: PeersNear,
    prev_near: PeersNear,
    /// Who learns whose action from this step's maximiser, a bit per agent: `to_owners` bit o
    /// when owner o learns a*_me from it, `from_members` bit j when I learn a*_j. With VE,
    /// owner o's scope holds me (o has a*_me from me or relayed); with max-plus, o gets my
    /// history for the anytime choice. Such an owner gets no decision of mine.
    actions_by_maximiser: ActionsByMaximiser,
    /// This step's δ wanted, a bit per agent: `from_members` bit m when a rule of mine over
    /// member m held in (s, a) in a lane that learns (I told m so with my contributions),
    /// `by_owners` bit o when owner o's contributions said it wants my δ.
    deltas_wanted: DeltasWanted,
    pair_reach: Vec<[u32; MAX_AGENTS]>,
    /// `pair_reach[j][me]` for every j: the reach of the others' rules over me, in a row.
    reach_over_me: [u32; MAX_AGENTS],
    /// Whether every pair whose distance I read has me as a member (then only my own
    /// distances are computed): true unless one of my rules is over a pair without me.
    distances_of_me_only: bool,
    members: Peers,
    owners: Peers,
    decision_to: Peers,
    decision_from: Peers,
    tables: Vec<Vec<f64>>,
    explore: Vec<ChaCha8Rng>,
    // Phase.
    phase: Option<u32>,
    /// Per phase lane: whether its stage trains.
    lane_trains: Vec<bool>,
    /// Some lane of this step trains (then it explores and learns).
    step_trains: bool,
    /// This step is the phase's last (see [`Observations::last`]).
    last_step: bool,
    elim: Option<Eliminator>,
    /// With `learning.maximizer = max-plus`, instead of `elim`.
    maxplus: Option<MaxPlus>,
    // Step.
    header: Header,
    stage: Stage,
    /// In a learning round, the slots (bits, by position among the round's senders) of the
    /// messages it waits for that have not been seen to come: worked out once as the round
    /// starts, so that each message that comes costs a look at what is still due, not a pass
    /// over every possible sender (with 16 predators the passes were a tenth of a step).
    pending: u32,
    /// Per phase lane: its run.
    lane_runs: Vec<u16>,
    /// Per phase lane: the buckets its last observed state matched (`patterns` each).
    buckets: Vec<u32>,
    /// The phase lanes present in this step, and per present lane its step state.
    lane_ids: Vec<u32>,
    lanes: Vec<Lane>,
    /// Per present lane: the buckets of the new state.
    cur_buckets: Vec<u32>,
    /// The rules active in (s, a) of every lane: (value, member set).
    active_rules: Vec<(u32, u16)>,
    got_decisions: Slots<Vec<LaneDecision>>,
    got_contributions: Slots<Vec<LaneContribution>>,
    got_deltas: Slots<Vec<f64>>,
    deferred: VecDeque<Message>,
    phase_over: bool,
    /// This step's learning rides on the elimination messages (see [`AgentPlan`]).
    ///
    /// [`AgentPlan`]: crate::ve::AgentPlan
    on_the_way: bool,
    /// On the way: per owner of my rules (in `owners` order), its contributions to my Q.
    got_on_the_way: Slots<FactorBatch>,
    own_delta_done: bool,
    scratch: ConditionScratch,
    /// Per present lane: whether it acts (the eliminator's lanes).
    acting: Vec<bool>,
    /// The eliminator's held messages while learning is added to them.
    held: Vec<Envelope>,
    /// A contribution table being built, and the joint actions of its entries.
    table_scratch: Vec<f64>,
    joint_scratch: Vec<[u8; MAX_AGENTS]>,
    /// Edge-based update: per present lane and member set of my rules, the summed values of
    /// its rules active in (s', a*).
    edge_next: Vec<f64>,
    /// Agent- and edge-based updates: per present lane, how many pairs with each agent have an
    /// active rule of mine in (s, a); and per member set, a pair's error being summed.
    edge_counts: Vec<[u32; MAX_AGENTS]>,
    edge_error: Vec<f64>,
    steps_done: u64,
    /// This step's exploration is drawn; my strategy went to the env (see
    /// [`Agent::send_strategy`]).
    explored: bool,
    strategy_sent: bool,
    /// Whether to send strategies at all (see [`Agent::set_strategies`]).
    strategies: bool,
    /// Whether my strategy may ride with my forward message (see [`Agent::set_riding`]).
    riding: bool,
    /// This phase, Q_i(s', a*) is the payoff my eliminator maximised (see
    /// [`Agent::own_deltas_on_the_way`] and [`Agent::own_next_value`]): it conditions densely
    /// and every rule of mine is over me alone.
    q_next_is_payoff: bool,
    /// Where I condition each lane's one table when my eliminator starts from them (see
    /// [`Eliminator::use_dense`]; whether it does is the eliminator's to say).
    dense: DenseLanes,
    /// Whether max-plus sends a μ that can no longer change only once (see
    /// [`Agent::set_max_plus_last_messages`]).
    max_plus_last: bool,
}

/// One step's peers within reach of an agent, a bit per agent: `as_owner` bit j when a rule of
/// the agent's over j can hold, `as_member` bit j when a rule of j's over the agent can.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct PeersNear {
    as_owner: u32,
    as_member: u32,
}

impl PeersNear {
    /// Everyone within reach.
    const ALL: PeersNear = PeersNear { as_owner: u32::MAX, as_member: u32::MAX };
}

/// Whose δ is wanted this step, a bit per agent (see [`Agent::delta_to_due`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
struct DeltasWanted {
    from_members: u32,
    by_owners: u32,
}

/// Who hears whose action from this step's maximiser (VE or max-plus), a bit per agent (see
/// [`Agent::decision_due`]). Only the bits of my owners (`to_owners`) and members
/// (`from_members`) are read: decisions go between those alone.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
struct ActionsByMaximiser {
    to_owners: u32,
    from_members: u32,
}

impl Agent {
    /// A new agent `me` of run `run_id` with `runs` value tables, all seeded from `seed`; its
    /// table `r` belongs to run `first_run + r` of the experiment (exploration stream included).
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        me: AgentId,
        run_id: u64,
        seed: u64,
        first_run: u16,
        runs: usize,
        world: WorldConfig,
        radius: u32,
        learn: LearnConfig,
        behaviour: Behaviour,
        topology: Topology,
    ) -> Result<Agent, AgentError> {
        let members = topology.members_of(me);
        let owners = topology.owners_of(me);
        let n_owners = owners.len();
        let n = topology.agents() as AgentId;
        let (decision_to, decision_from) = match learn.target {
            Target::Sparse => (owners.clone(), members.clone()),
            Target::MixedValues => {
                if !members.is_empty() {
                    return Err(AgentError::Config(format!(
                        "the mixed-values target (dvf) needs rules without other members, agent {me} shares rules with {members:?}"
                    )));
                }
                let all: Vec<AgentId> = (0..n).filter(|&j| j != me).collect();
                (all.clone(), all)
            }
        };
        if learn.update != Update::Rule {
            if learn.target != Target::Sparse {
                return Err(AgentError::Config("the agent- and edge-based updates need the sparse target".into()));
            }
            for (k, sets) in topology.scopes.iter().enumerate() {
                if let Some(s) = sets.iter().find(|s| s.is_empty() || s.len() > 2 || !s.contains(&(k as AgentId))) {
                    return Err(AgentError::Config(format!(
                        "learning.update = {:?} is for pairwise rule sets (each rule over its owner's action, \
                         or over its owner's and one other agent's); agent {k} has rules over {s:?}",
                        learn.update
                    )));
                }
            }
        }
        let tables = match &behaviour {
            Behaviour::Rules(c) => vec![c.initial.clone(); runs],
            Behaviour::Manual => vec![Vec::new(); runs],
        };
        let explore = (0..runs)
            .map(|r| {
                let stream = match learn.exploration() {
                    Exploration::PerAgent => me as u64 + 1,
                    Exploration::Joint => 0,
                };
                ChaCha8Rng::seed_from_u64(derive_seed(seed, 0xE8_0000 + first_run as u64 + r as u64, stream))
            })
            .collect();
        let mut agent = Agent {
            me,
            seed,
            first_run,
            run_id,
            view: world.view(),
            world,
            derived: match &behaviour {
                Behaviour::Rules(c) => world::DerivedFeatures {
                    coordination_radius: c.reads(world::Feature::Coordinated).then_some(radius),
                    nearest_predator: c.reads(world::Feature::NearestPredator),
                },
                _ => world::DerivedFeatures::default(),
            },
            learn,
            behaviour,
            got_decisions: Slots::new(decision_from.len()),
            got_contributions: Slots::new(n_owners),
            got_deltas: Slots::new(members.len()),
            members: Peers::new(members),
            owners: Peers::new(owners),
            decision_to: Peers::new(decision_to),
            decision_from: Peers::new(decision_from),
            bounded_reach: topology.bounded_reach(),
            pair_distances: Box::new(crate::maxplus::PairDistances::far()),
            prev_distances: Box::new(crate::maxplus::PairDistances::near()),
            near: PeersNear::ALL,
            prev_near: PeersNear::ALL,
            actions_by_maximiser: ActionsByMaximiser::default(),
            deltas_wanted: DeltasWanted::default(),
            reach_over_me: [0; MAX_AGENTS],
            // The learning rounds look up pairs (owner, member) with me as one of them, and
            // max-plus the pairs of the member sets that contain me and of my own rules.
            distances_of_me_only: topology
                .scopes
                .get(me as usize)
                .is_none_or(|sets| sets.iter().all(|s| s.len() != 2 || s.contains(&me))),
            pair_reach: (0..topology.agents())
                .map(|o| {
                    let mut r = [0u32; MAX_AGENTS];
                    for (i, s) in topology.scopes[o].iter().enumerate() {
                        for &m in s {
                            let reach = if s.len() == 2 { topology.reach_of(o, i) } else { u32::MAX };
                            r[m as usize] = r[m as usize].max(reach);
                        }
                    }
                    r
                })
                .collect(),
            topology,
            tables,
            explore,
            phase: None,
            lane_trains: Vec::new(),
            step_trains: false,
            last_step: false,
            elim: None,
            maxplus: None,
            header: Header::new(run_id, 0, 0),
            stage: Stage::Idle,
            pending: 0,
            lane_runs: Vec::new(),
            buckets: Vec::new(),
            lane_ids: Vec::new(),
            lanes: Vec::new(),
            cur_buckets: Vec::new(),
            active_rules: Vec::new(),
            deferred: VecDeque::new(),
            phase_over: true,
            on_the_way: false,
            got_on_the_way: Slots::new(n_owners),
            own_delta_done: false,
            scratch: ConditionScratch::default(),
            acting: Vec::new(),
            held: Vec::new(),
            table_scratch: Vec::new(),
            joint_scratch: Vec::new(),
            edge_next: Vec::new(),
            edge_counts: Vec::new(),
            edge_error: Vec::new(),
            steps_done: 0,
            explored: false,
            strategy_sent: false,
            strategies: false,
            riding: false,
            q_next_is_payoff: false,
            dense: DenseLanes::default(),
            max_plus_last: true,
        };
        for (j, r) in agent.pair_reach.iter().enumerate() {
            agent.reach_over_me[j] = r[me as usize];
        }
        agent.near = agent.peers_near(&agent.pair_distances);
        agent.prev_near = agent.peers_near(&agent.prev_distances);
        Ok(agent)
    }

    /// With `on`, an agent that has eliminated itself sends its strategy to the env at once
    /// (see [`protocol::Actions`]) instead of its actions after the backward pass: a step's
    /// critical path loses the hops back along the elimination chain. Worth it between
    /// processes, where every hop is a wake-up; in one process a hop costs nothing and the
    /// strategy only work, so it is off by default. The results are the same bits either way.
    pub fn set_strategies(&mut self, on: bool) {
        self.strategies = on;
    }

    /// With `on`, VE's strategies ride with its forward messages where they can
    /// ([`Eliminator::set_riding`]), so that only the agents at the end of a chain of strategies
    /// send the env actions; from the next step on. In one process a message costs less than
    /// the riding (at 2 predators a training step 5.9% more instructions with it), so it is
    /// off by default; the agents' processes turn it on. The results are the same bits either
    /// way.
    pub fn set_riding(&mut self, on: bool) {
        self.riding = on;
        if let Some(e) = self.elim.as_mut() {
            e.set_riding(on);
        }
    }

    /// With `on` (the default), max-plus sends a μ that can no longer change once, marked last
    /// ([`MaxPlus::set_last_messages`]); off, every μ in every iteration, for comparisons. The
    /// results are the same bits either way; every agent of a run must agree. From the next
    /// phase on.
    pub fn set_max_plus_last_messages(&mut self, on: bool) {
        self.max_plus_last = on;
    }

    /// This agent's id.
    pub fn id(&self) -> AgentId {
        self.me
    }

    /// With VE: the most entries of one lane's table it has maximised over in the current
    /// phase ([`Eliminator::largest_table`]); `None` with another maximiser or before a phase.
    pub fn largest_ve_table(&self) -> Option<u64> {
        self.elim.as_ref().map(Eliminator::largest_table)
    }

    /// The value table of `run`, in compiled order.
    pub fn table(&self, run: usize) -> &[f64] {
        &self.tables[run]
    }

    /// The compiled rules, if any.
    pub fn rules(&self) -> Option<&CompiledRules> {
        match &self.behaviour {
            Behaviour::Rules(c) => Some(c),
            Behaviour::Manual => None,
        }
    }

    /// Whether a phase is under way (its last step not yet done): the next message is due soon.
    pub fn in_phase(&self) -> bool {
        self.phase.is_some() && !self.phase_over
    }

    /// Agent-steps processed (for throughput reports).
    pub fn steps_done(&self) -> u64 {
        self.steps_done
    }

    fn npat(&self) -> usize {
        self.rules().map_or(0, |c| c.patterns())
    }

    /// Handles one message; appends what it sends to `out`. Takes the arrays it keeps out of
    /// `msg` (the caller recycles the rest into `out.spares`).
    pub fn on_message(&mut self, msg: &mut Message, out: &mut Outbox) -> Result<(), AgentError> {
        msg.check(self.run_id)?;
        self.handle(msg, out)?;
        // Messages of a later step that arrived early, now that their step may have begun
        // (in one process there are none: the emptiness test spares the search its setup).
        while !self.deferred.is_empty() {
            let Some(pos) = self.deferred.iter().position(|m| self.ready(m)) else { break };
            let Some(mut m) = self.deferred.remove(pos) else { break };
            self.handle(&mut m, out)?;
            m.recycle(&mut out.spares);
        }
        Ok(())
    }

    fn ready(&self, m: &Message) -> bool {
        if Some(m.header().phase) != self.phase {
            return false;
        }
        match m {
            Message::Observations(_) => self.stage == Stage::Idle,
            other => self.stage != Stage::Idle && other.header().step == self.header.step,
        }
    }

    fn handle(&mut self, msg: &mut Message, out: &mut Outbox) -> Result<(), AgentError> {
        let from = msg.from();
        let malformed = |what: String| AgentError::Protocol(ProtocolError::Malformed { from, what });
        if let Message::PhaseStart(p) = msg {
            if self.stage != Stage::Idle {
                return Err(malformed(format!("agent {} got a new phase during step {}", self.me, self.header.step)));
            }
            return self.start_phase(p);
        }
        let h = *msg.header();
        if Some(h.phase) != self.phase {
            if self.phase.is_none_or(|p| h.phase > p) {
                // A peer is already in the next phase (its start reached it first): keep it.
                self.deferred.push_back(msg.take());
                return Ok(());
            }
            return Err(malformed(format!("phase {} is not the current phase {:?}", h.phase, self.phase)));
        }
        let current = self.stage != Stage::Idle && h.step == self.header.step;
        match msg {
            Message::Observations(m) => {
                if self.stage != Stage::Idle {
                    if h.step > self.header.step {
                        self.deferred.push_back(msg.take());
                        return Ok(());
                    }
                    return Err(malformed(format!(
                        "observations for step {} during step {}",
                        h.step, self.header.step
                    )));
                }
                self.on_observations(m, out)?;
            }
            other if !current => {
                if self.stage == Stage::Idle || h.step > self.header.step {
                    // Belongs to the next step (its sender is ahead of us): keep it for later.
                    // Over iceoryx2 this is common (messages of different senders are not
                    // ordered): kept without a copy.
                    self.deferred.push_back(other.take());
                    return Ok(());
                }
                return Err(malformed(format!("message for old step {} during step {}", h.step, self.header.step)));
            }
            Message::Factors(m) => {
                if self.on_the_way && m.round == protocol::FactorRound::Bundle {
                    if let Some(k) = self.owners.iter().position(|&o| o == m.from) {
                        if self.got_on_the_way.get(k).is_none() {
                            return Err(malformed("its payoffs came before its contribution tables".into()));
                        }
                    }
                }
                let elim = self.elim.as_mut().ok_or_else(|| malformed("payoffs without a phase".into()))?;
                elim.on_factors(m, out)?;
                if let Some(why) = elim.take_refusal() {
                    return Err(AgentError::Config(why));
                }
                self.release_held(out)?;
                self.send_strategy(out);
                self.advance(out)?;
            }
            Message::Assignment(m) => {
                if self.on_the_way {
                    // A member's δ comes just before its assignment (kept like a round's).
                    if let Some(k) = self.members.iter().position(|&a| a == m.from) {
                        if self.got_deltas.get(k).is_none() {
                            return Err(malformed("its assignment came before its deltas".into()));
                        }
                    }
                }
                let elim = self.elim.as_mut().ok_or_else(|| malformed("assignment without a phase".into()))?;
                elim.on_assignment(m, out)?;
                self.release_held(out)?;
                self.advance(out)?;
            }
            Message::ContributionTables(m) => self.on_contribution_tables(m)?,
            Message::MaxPlus(m) => {
                let mp = self
                    .maxplus
                    .as_mut()
                    .ok_or_else(|| malformed("max-plus message, but this agent runs VE".into()))?;
                mp.on_message(m, out)?;
                self.advance(out)?;
            }
            Message::Decisions(m) => {
                let n = self.lanes.len();
                self.got_decisions
                    .store_once(&self.decision_from, m.from, take(&mut m.lanes), n, "decisions")
                    .map_err(malformed)?;
                self.advance(out)?;
            }
            Message::Contributions(m) => {
                let n = self.lanes.len();
                self.got_contributions
                    .store_once(&self.owners, m.from, take(&mut m.lanes), n, "contributions")
                    .map_err(malformed)?;
                if m.deltas_wanted {
                    self.deltas_wanted.by_owners |= 1 << m.from;
                }
                self.advance(out)?;
            }
            Message::Deltas(m) => {
                let n = self.lanes.len();
                self.got_deltas
                    .store_once(&self.members, m.from, take(&mut m.lanes), n, "deltas")
                    .map_err(malformed)?;
                self.advance(out)?;
            }
            other => return Err(malformed(format!("agents do not take {}", other.kind()))),
        }
        Ok(())
    }

    fn start_phase(&mut self, p: &PhaseStart) -> Result<(), AgentError> {
        let from = Endpoint::Coordinator;
        p.check_stages().map_err(|what| AgentError::Protocol(ProtocolError::Malformed { from, what }))?;
        for (l, spec) in p.lanes.iter().enumerate() {
            if spec.run as usize >= self.tables.len() {
                return Err(AgentError::Protocol(ProtocolError::Malformed {
                    from,
                    what: format!("lane {l} names run {} but this agent has {} runs", spec.run, self.tables.len()),
                }));
            }
        }
        self.elim = None;
        self.q_next_is_payoff = false;
        // The first step's s is not known here: every pair counts as within reach.
        *self.prev_distances = crate::maxplus::PairDistances::near();
        self.prev_near = self.peers_near(&self.prev_distances);
        self.maxplus = None;
        if matches!(self.behaviour, Behaviour::Rules(_)) {
            match self.learn.maximizer {
                Maximizer::Ve => {
                    let mut e = Eliminator::new(self.me, &self.topology, &p.order)
                        .map_err(|what| AgentError::Protocol(ProtocolError::Malformed { from, what }))?;
                    if self.learn.ties == Ties::Random {
                        e.set_tie_streams(self.tie_streams(p));
                    }
                    // Whether learning rides on the messages is decided step by step.
                    e.set_hold(false);
                    e.set_riding(self.riding);
                    if let Behaviour::Rules(rules) = &self.behaviour {
                        // An agent alone with rules over itself (independent learners, DVF)
                        // conditions straight into one table a lane.
                        if rules.over_owner_only() && e.use_dense() {
                            self.dense = DenseLanes::new(self.topology.actions[self.me as usize]);
                            self.q_next_is_payoff = rules.scopes.iter().all(|s| s.len == 1);
                        }
                    }
                    self.elim = Some(e);
                }
                Maximizer::MaxPlus => {
                    let mut m = MaxPlus::new(self.me, &self.topology, self.learn.max_plus_iterations)
                        .map_err(AgentError::Config)?;
                    if self.learn.ties == Ties::Random {
                        m.set_tie_streams(self.tie_streams(p));
                    }
                    m.set_last_messages(self.max_plus_last);
                    self.maxplus = Some(m);
                }
            }
        }
        self.phase = Some(p.header.phase);
        self.phase_over = false;
        self.lane_runs = p.lanes.iter().map(|s| s.run).collect();
        self.lane_trains = p.lanes.iter().map(|s| matches!(p.kind_of(s), Some(PhaseKind::Train { .. }))).collect();
        let np = self.npat();
        self.buckets = vec![NO_BUCKET; p.lanes.len() * np];
        self.lane_ids.clear();
        self.lanes.clear();
        self.cur_buckets.clear();
        self.deferred.retain(|m| m.header().phase >= p.header.phase);
        Ok(())
    }

    /// One tie-breaking stream per lane of phase `p`: seeded by the run (as numbered in the
    /// whole experiment), this agent, the lane's stage (numbered from the phase's number on)
    /// and the lane's rank among the lanes of its run in its stage, so that any split of the
    /// runs over threads or processes, and of the stages over phases, draws the same.
    fn tie_streams(&self, p: &PhaseStart) -> Vec<ChaCha8Rng> {
        let mut rank = std::collections::HashMap::<(u16, u16), u64>::new();
        p.lanes
            .iter()
            .map(|spec| {
                let k = rank.entry((spec.run, spec.stage)).or_default();
                let run = self.first_run as u64 + spec.run as u64;
                let stage = p.header.phase as u64 + spec.stage as u64;
                let seed = derive_seed(derive_seed(self.seed, 0x71E5_0000 + run, self.me as u64), stage, *k);
                *k += 1;
                ChaCha8Rng::seed_from_u64(seed)
            })
            .collect()
    }

    /// Whether some lane of this step trains.
    fn training(&self) -> bool {
        self.step_trains
    }

    fn on_observations(&mut self, m: &Observations, out: &mut Outbox) -> Result<(), AgentError> {
        let from = Endpoint::Env;
        let nlanes = self.lane_runs.len();
        if m.to != self.me
            || m.lanes.len() != m.lane_ids.len()
            || m.lane_ids.windows(2).any(|w| w[0] >= w[1])
            || m.lane_ids.last().is_some_and(|&l| l as usize >= nlanes)
        {
            return Err(AgentError::Protocol(ProtocolError::Malformed {
                from,
                what: format!(
                    "observations for agent {} with {} records for lanes {:?}, this is agent {} in a phase of {nlanes} lanes",
                    m.to,
                    m.lanes.len(),
                    m.lane_ids.iter().take(8).collect::<Vec<_>>(),
                    self.me,
                ),
            }));
        }
        self.lane_ids.clone_from(&m.lane_ids);
        // Lanes are reused step after step: only the entries of the agents there are need
        // resetting (members are agents), not all MAX_AGENTS of each array.
        let n = self.topology.agents();
        self.lanes.resize(m.lane_ids.len(), Lane::BLANK);
        let mut step_trains = false;
        for (lane, &l) in self.lanes.iter_mut().zip(&m.lane_ids) {
            let trains = self.lane_trains[l as usize];
            lane.reset(self.lane_runs[l as usize], trains, n);
            step_trains |= trains;
        }
        self.step_trains = step_trains;
        self.last_step = m.last;
        self.cur_buckets.clear();
        self.cur_buckets.resize(m.lanes.len() * self.npat(), NO_BUCKET);
        self.header = m.header;
        let grid = self.world.grid();
        let np = self.npat();
        self.active_rules.clear();
        // The members of my rules that hold in (s, a) in a lane that learns: whose δ I want.
        let mut held_over = 0u32;
        // Decided per phase by the eliminator (see `start_phase`), read once a step.
        let dense = self.elim.as_ref().is_some_and(|e| e.is_dense());
        if dense {
            self.dense.reset(m.lanes.len());
        }
        let mut local = match (self.elim.as_mut(), self.maxplus.as_mut()) {
            (Some(e), _) => e.take_local(),
            (None, Some(m)) => m.take_local(),
            (None, None) => {
                let mut b: FactorBatch = out.spares.take();
                b.clear();
                b
            }
        };
        let prefetching = m.lanes.len() > 1;
        for (l, lo) in m.lanes.iter().enumerate() {
            let id = m.lane_ids[l] as usize;
            if lo.act && (lo.obs.me != self.me || lo.obs.predators as usize != self.topology.agents()) {
                return Err(AgentError::Protocol(ProtocolError::Malformed {
                    from,
                    what: format!("lane {l}: observation of agent {} among {} predators", lo.obs.me, lo.obs.predators),
                }));
            }
            if lo.act {
                lo.obs.validate(grid).map_err(|e| {
                    AgentError::Protocol(ProtocolError::Malformed { from, what: format!("lane {l}: {e}") })
                })?;
            }
            if !lo.reward.is_finite() {
                return Err(AgentError::Protocol(ProtocolError::Malformed {
                    from,
                    what: format!("lane {l}: reward {} is not a finite number", lo.reward),
                }));
            }
            let lane = &mut self.lanes[l];
            lane.learn = if lane.trains { lo.learn } else { Learn::Nothing };
            lane.act = lo.act;
            lane.reward = lo.reward;
            let Behaviour::Rules(rules) = &self.behaviour else {
                local.end_lane(0.0);
                continue;
            };
            lane.active_start = self.active_rules.len() as u32;
            if lane.learn != Learn::Nothing {
                let executed = lo.joint_action[..self.topology.agents()].iter().zip(&self.topology.actions);
                if let Some((a, (&act, _))) = world::first_not_ok(executed.enumerate(), |(_, (&act, &n))| act < n) {
                    return Err(AgentError::Protocol(ProtocolError::Malformed {
                        from,
                        what: format!("lane {l}: executed action {act} of agent {a} is out of range"),
                    }));
                }
                held_over |= rules.add_active_shares(
                    &self.buckets[id * np..(id + 1) * np],
                    &lo.joint_action,
                    &self.tables[lane.run as usize],
                    &mut lane.q_current,
                    &mut self.active_rules,
                );
            }
            lane.active_end = self.active_rules.len() as u32;
            let buckets = &mut self.cur_buckets[l * np..(l + 1) * np];
            if lo.act {
                let features = lo.obs.features_for(&self.view, self.derived);
                rules.matching(&features, buckets);
                if prefetching {
                    rules.prefetch_groups(buckets);
                }
            } else {
                buckets.fill(NO_BUCKET);
            }
        }
        // Conditioning in a pass of its own, after every lane's groups and then values were
        // asked for: a large table (an independent learner's over ten runs, MDP's) misses the
        // cache at each lane's group and values, and the misses of the lanes now overlap
        // instead of coming one after the other (`perf`: 40% of IL's time at ten lanes was on
        // the first value's load). A lone lane has no other to overlap with. A step of up to
        // `PREFETCH_AHEAD` lanes asks for all of them first; with more (a test phase's
        // thousands) those asked for first would be evicted before their turn, so each lane's
        // values are asked for `PREFETCH_AHEAD` lanes ahead of it.
        if let Behaviour::Rules(rules) = &self.behaviour {
            let lanes = m.lanes.len();
            let ahead = if prefetching { PREFETCH_AHEAD.min(lanes) } else { 0 };
            for (l, lo) in m.lanes[..ahead].iter().enumerate() {
                if lo.act {
                    rules.prefetch(&self.cur_buckets[l * np..(l + 1) * np], &self.tables[self.lanes[l].run as usize]);
                }
            }
            for (l, lo) in m.lanes.iter().enumerate() {
                let next = l + ahead;
                if next < lanes && ahead > 0 && m.lanes[next].act {
                    let buckets = &self.cur_buckets[next * np..(next + 1) * np];
                    rules.prefetch(buckets, &self.tables[self.lanes[next].run as usize]);
                }
                let buckets = &self.cur_buckets[l * np..(l + 1) * np];
                let values = &self.tables[self.lanes[l].run as usize];
                if dense {
                    let (table, constant) = self.dense.lane_mut(l);
                    if lo.act {
                        *constant = rules.condition_alone(buckets, values, table);
                    }
                } else {
                    if lo.act {
                        rules.condition_into(buckets, values, &mut local, &mut self.scratch);
                    }
                    local.end_lane(0.0);
                }
            }
        }
        match (self.elim.as_mut(), self.maxplus.as_mut()) {
            (Some(e), _) => e.put_local(local),
            (None, Some(m)) => m.put_local(local),
            (None, None) => out.spares.give(local),
        }
        self.got_decisions.recycle(&mut out.spares);
        self.got_contributions.recycle(&mut out.spares);
        self.got_deltas.recycle(&mut out.spares);
        self.got_on_the_way.recycle(&mut out.spares);
        self.own_delta_done = false;
        self.explored = false;
        self.actions_by_maximiser = ActionsByMaximiser::default();
        self.deltas_wanted = DeltasWanted { from_members: held_over & !(1 << self.me), by_owners: 0 };
        self.strategy_sent = false;
        self.on_the_way = self.training()
            && self.learn.target == Target::Sparse
            && self.lanes.iter().any(|l| l.act)
            && self.learn.update == Update::Rule
            && self.elim.as_ref().is_some_and(|e| e.plan().learning_on_the_way);
        if let Some(e) = self.elim.as_mut() {
            e.set_hold(self.on_the_way);
        }
        self.stage = Stage::Ve;
        match &self.behaviour {
            Behaviour::Manual => {
                for (l, lo) in m.lanes.iter().enumerate() {
                    if lo.act {
                        let joint = manual_joint_action(&lo.obs, grid);
                        self.lanes[l].greedy = joint[self.me as usize] as u8;
                    }
                }
            }
            Behaviour::Rules(_) => {
                self.acting.clear();
                self.acting.extend(m.lanes.iter().map(|lo| lo.act));
                if self.acting.iter().any(|&a| a) {
                    if self.riding && self.elim.is_some() {
                        // Drawn before the elimination, so that my strategy can ride with my
                        // forward message (the same draws as drawn later).
                        self.draw_exploration();
                    }
                    let rounds = self.training() && !self.on_the_way;
                    if self.bounded_reach && rounds && self.maxplus.is_none() {
                        // The rounds need only my own pairs' reach: read off my offsets.
                        self.near = self.peers_near_in(&m.lanes);
                    }
                    let distances = if self.bounded_reach && self.maxplus.is_some() {
                        // Every agent places every predator in every lane, so all compute the
                        // same step graph.
                        *self.pair_distances = crate::maxplus::PairDistances::far();
                        let n = self.topology.agents();
                        let mut offsets = [world::Offset::default(); MAX_AGENTS];
                        for lo in m.lanes.iter().filter(|lo| lo.act) {
                            offsets[..n].copy_from_slice(&lo.obs.others[..n]);
                            offsets[self.me as usize] = world::Offset::default();
                            if self.distances_of_me_only {
                                self.pair_distances.add_lane_of(grid, self.me, &offsets[..n]);
                            } else {
                                self.pair_distances.add_lane_centred(grid, &offsets[..n]);
                            }
                        }
                        self.near = self.peers_near(&self.pair_distances);
                        Some(&*self.pair_distances)
                    } else {
                        None
                    };
                    if let Some(e) = self.elim.as_mut() {
                        // The env-server plans each step over the pairs within reach in it,
                        // unless learning rides on the plan made once for the phase.
                        match &m.plan {
                            Some(part) => e.use_step_plan(part, out).map_err(|what| {
                                AgentError::Protocol(ProtocolError::Malformed { from: Endpoint::Env, what })
                            })?,
                            None => e.use_phase_plan(out),
                        }
                        e.set_step_lanes(&self.lane_ids);
                        if self.riding && e.plan().bundle_to.is_some() {
                            e.set_coins(self.lanes.iter().map(|l| match (l.act, l.explore) {
                                (false, _) => NO_ACTION,
                                (true, NO_ACTION) => protocol::PENDING,
                                (true, x) => x,
                            }));
                        }
                        if dense {
                            e.start_dense(self.header, &self.acting, &self.dense, out);
                        } else {
                            e.start(self.header, &self.acting, out);
                        }
                        if let Some(why) = e.take_refusal() {
                            return Err(AgentError::Config(why));
                        }
                        let plan = e.plan();
                        self.actions_by_maximiser = ActionsByMaximiser {
                            to_owners: plan.in_scope_of,
                            from_members: crate::ve::mask(&plan.scope),
                        };
                    }
                    let distances = distances.filter(|_| self.maxplus.is_some());
                    let iterations = m.max_plus_iterations;
                    if let Some(m) = self.maxplus.as_mut() {
                        m.set_step_iterations(iterations).map_err(|what| {
                            AgentError::Protocol(ProtocolError::Malformed { from: Endpoint::Env, what })
                        })?;
                        m.set_step_lanes(&self.lane_ids);
                        m.start(self.header, &self.acting, distances, out);
                        // The anytime choice's histories carry the decisions of their senders.
                        self.actions_by_maximiser =
                            ActionsByMaximiser { to_owners: m.histories_to(), from_members: m.histories_from() };
                    }
                    self.release_held(out)?;
                    self.send_strategy(out);
                } else {
                    // Nothing to decide this step; keep the maximiser idle.
                    *self.pair_distances = crate::maxplus::PairDistances::far();
                    self.near = self.peers_near(&self.pair_distances);
                    if let Some(e) = self.elim.as_mut() {
                        e.finish();
                    }
                    if let Some(m) = self.maxplus.as_mut() {
                        m.finish();
                    }
                }
            }
        }
        self.advance(out)
    }

    fn advance(&mut self, out: &mut Outbox) -> Result<(), AgentError> {
        loop {
            match self.stage {
                Stage::Idle => return Ok(()),
                Stage::Ve => {
                    if let (Behaviour::Rules(_), Some(e)) = (&self.behaviour, self.elim.as_ref()) {
                        let acting = self.lanes.iter().any(|l| l.act);
                        if acting && e.state() != VeState::Decided {
                            return Ok(());
                        }
                        if acting {
                            for (l, lane) in self.lanes.iter_mut().enumerate() {
                                lane.greedy = e.greedy(l);
                            }
                        }
                    }
                    if let (Behaviour::Rules(_), Some(m)) = (&self.behaviour, self.maxplus.as_ref()) {
                        let acting = self.lanes.iter().any(|l| l.act);
                        if acting && !m.decided() {
                            return Ok(());
                        }
                        if acting {
                            for (l, lane) in self.lanes.iter_mut().enumerate() {
                                lane.greedy = m.greedy(l);
                            }
                        }
                    }
                    self.act(out);
                    if let Some(e) = self.elim.as_mut() {
                        e.finish();
                    }
                    if let Some(m) = self.maxplus.as_mut() {
                        m.finish();
                    }
                    if !self.training() || matches!(self.behaviour, Behaviour::Manual) {
                        self.finish_step(out);
                        continue;
                    }
                    if self.on_the_way {
                        // Every member's δ came with its action; mine went with mine.
                        if !self.own_delta_done {
                            self.own_deltas_on_the_way()?;
                            self.own_delta_done = true;
                        }
                        self.update();
                        self.finish_step(out);
                        continue;
                    }
                    self.send_decisions(out);
                    self.stage = Stage::Decisions;
                    self.pending = self.decision_from.slots(self.decisions_due());
                }
                Stage::Decisions => {
                    if self.got_decisions.still_pending(&mut self.pending) {
                        return Ok(());
                    }
                    self.send_contributions(out);
                    self.stage = Stage::Contributions;
                    self.pending = self.owners.slots(self.contributions_from_owners_due());
                }
                Stage::Contributions => {
                    if self.got_contributions.still_pending(&mut self.pending) {
                        return Ok(());
                    }
                    self.send_deltas(out);
                    self.stage = Stage::Deltas;
                    self.pending = self.members.slots(self.deltas_from_members_due());
                }
                Stage::Deltas => {
                    if self.got_deltas.still_pending(&mut self.pending) {
                        return Ok(());
                    }
                    self.update();
                    self.finish_step(out);
                }
            }
        }
    }

    /// My rules' part of Q_me(s', a*) in lane `l` as my eliminator maximised it, where that is
    /// the rule walk's sum bit for bit: my rules are all over me alone (n_j = 1) and none is a
    /// constant, so the payoff at a* summed the same values from zero in the same order (and a
    /// sum from 0.0 + v is never −0.0). `None`: walk the rules.
    #[inline]
    fn own_q_next_maximised(&self, l: usize) -> Option<f64> {
        if !self.q_next_is_payoff {
            return None;
        }
        self.elim.as_ref().map(|e| e.payoff()[l]).filter(|p| p.is_finite())
    }

    fn update(&mut self) {
        let Behaviour::Rules(rules) = &self.behaviour else { return };
        let alpha = self.learn.alpha;
        let gamma = self.learn.gamma;
        let update = self.learn.update;
        let nscopes = rules.scopes.len();
        // The members' δ, slot by slot (an agent without members, as IL's, has none).
        for (k, d) in self.got_deltas.iter_slots() {
            let m = self.members[k] as usize;
            for (lane, &d) in self.lanes.iter_mut().zip(d) {
                lane.delta[m] = d;
            }
        }
        for l in 0..self.lanes.len() {
            let lane = &self.lanes[l];
            if lane.learn == Learn::Nothing {
                continue;
            }
            let me = self.me as usize;
            // What a pairwise rule learns from each member: δ (Eq. 10) or the member's share.
            let pair_part = |i: usize| if i == me { lane.own_share } else { lane.delta[i] };
            let active = &self.active_rules[lane.active_start as usize..lane.active_end as usize];
            let table = &mut self.tables[lane.run as usize];
            match update {
                Update::Rule => {
                    for &(r, s) in active {
                        let scope = &rules.scopes[s as usize];
                        let sum: f64 = scope.as_slice().iter().map(|&i| lane.delta[i as usize]).sum();
                        table[r as usize] += alpha * sum;
                    }
                }
                Update::Agent => {
                    for &(r, s) in active {
                        let scope = &rules.scopes[s as usize];
                        let sum: f64 = if scope.len == 2 {
                            scope.as_slice().iter().map(|&i| pair_part(i as usize)).sum()
                        } else {
                            lane.delta[me]
                        };
                        table[r as usize] += alpha * sum;
                    }
                }
                Update::Edge => {
                    // Each pair's error, from its values before any of them is written:
                    // shares + γ Q_ij(s', a*) − Q_ij(s, a).
                    let error = &mut self.edge_error;
                    error.clear();
                    error.resize(nscopes, f64::NAN);
                    for &(r, s) in active {
                        let s = s as usize;
                        if rules.scopes[s].len == 2 {
                            if error[s].is_nan() {
                                let shares: f64 =
                                    rules.scopes[s].as_slice().iter().map(|&i| pair_part(i as usize)).sum();
                                let next = if lane.learn == Learn::Bootstrap {
                                    gamma * self.edge_next[l * nscopes + s]
                                } else {
                                    0.0
                                };
                                error[s] = shares + next;
                            }
                            error[s] -= table[r as usize];
                        }
                    }
                    for &(r, s) in active {
                        let s = s as usize;
                        let e = if rules.scopes[s].len == 2 { error[s] } else { lane.delta[me] };
                        table[r as usize] += alpha * e;
                    }
                }
            }
        }
    }

    /// Whether owner `o`'s rules over member `m` can hold where the distances say (always
    /// without bounded reaches).
    fn within(&self, d: &crate::maxplus::PairDistances, o: AgentId, m: AgentId) -> bool {
        !self.bounded_reach
            || self.learn.target != Target::Sparse
            || d.pair_within(o, m, self.pair_reach[o as usize][m as usize])
    }

    /// Which peers are within reach of me in `d`, for my rules over them and for theirs over
    /// me (see [`PeersNear`]): worked out once a step, O(n).
    fn peers_near(&self, d: &crate::maxplus::PairDistances) -> PeersNear {
        if !self.bounded_reach || self.learn.target != Target::Sparse {
            return PeersNear::ALL;
        }
        // `within` unrolled: a distance (at most u16::MAX) is within an unbounded reach too.
        // My row only, in one pass of fixed length the compiler vectorises: every way my
        // distances are built keeps my row and my column alike (`PairDistances::add_lane_of`,
        // `add_lane_centred`, `far`, `near`), and the others' reaches over me are a row too.
        let me = self.me as usize;
        let row = &d.0[me];
        debug_assert!((0..self.topology.agents()).all(|j| d.0[j][me] == row[j]));
        let (mine, over_me) = (&self.pair_reach[me], &self.reach_over_me);
        let (mut as_owner, mut as_member) = ([false; MAX_AGENTS], [false; MAX_AGENTS]);
        for (j, &dj) in row.iter().enumerate() {
            as_owner[j] = u32::from(dj) <= mine[j];
            as_member[j] = u32::from(dj) <= over_me[j];
        }
        let bits =
            |within: &[bool; MAX_AGENTS]| within.iter().enumerate().fold(0u32, |m, (j, &w)| m | u32::from(w) << j);
        let all = if self.topology.agents() >= 32 { u32::MAX } else { (1u32 << self.topology.agents()) - 1 };
        let near = PeersNear { as_owner: bits(&as_owner) & all, as_member: bits(&as_member) & all };
        debug_assert!((0..self.topology.agents() as AgentId).all(|j| {
            (near.as_owner >> j & 1 != 0) == self.within(d, self.me, j)
                && (near.as_member >> j & 1 != 0) == self.within(d, j, self.me)
        }));
        near
    }

    /// [`Agent::peers_near`] of the acting lanes' distances, read straight off my offsets to
    /// the others (a validated observation's are centred, so an offset's length is the
    /// distance): what the learning rounds need when no max-plus needs every pair's distance.
    /// A pair is within reach in some lane when it is in one of them.
    fn peers_near_in(&self, lanes: &[protocol::LaneObservation]) -> PeersNear {
        if !self.bounded_reach || self.learn.target != Target::Sparse {
            return PeersNear::ALL;
        }
        let (me, n) = (self.me as usize, self.topology.agents());
        // No lane says how far I am from myself: as far as can be (as `PairDistances::far`).
        let far = u32::from(u16::MAX);
        let (mine, over_me) = (&self.pair_reach[me], &self.reach_over_me);
        let (mut as_owner, mut as_member) = (0u32, 0u32);
        for lo in lanes.iter().filter(|lo| lo.act) {
            let others = lo.obs.others[..n].iter().zip(mine).zip(over_me);
            for (j, ((&o, &r_mine), &r_over_me)) in others.enumerate() {
                let d = world::Grid::manhattan(o).min(far);
                as_owner |= u32::from(d <= r_mine) << j;
                as_member |= u32::from(d <= r_over_me) << j;
            }
        }
        // My own offset (zero) is no distance from me: my bit is that of `far`.
        let me_bit = 1u32 << me;
        let me_near = if far <= mine[me] { me_bit } else { 0 };
        let near = PeersNear { as_owner: as_owner & !me_bit | me_near, as_member: as_member & !me_bit | me_near };
        debug_assert_eq!(near, {
            let mut d = crate::maxplus::PairDistances::far();
            let grid = self.world.grid();
            for lo in lanes.iter().filter(|lo| lo.act) {
                d.add_lane_centred(grid, &lo.obs.others[..n]);
            }
            self.peers_near(&d)
        });
        near
    }

    /// The owners my decision a*_me in s' reaches this step, as bits: with the sparse target
    /// only those with a rule over me that can hold in s', and to which the maximiser does not
    /// bring my action (VE: the owner's scope holds me, so it decides after me and knows
    /// a*_me, from my actions message or relayed; max-plus: it gets my history).
    fn decisions_to_owners_due(&self) -> u32 {
        if self.learn.target != Target::Sparse {
            return u32::MAX;
        }
        self.near.as_member & !self.actions_by_maximiser.to_owners
    }

    /// The members whose decisions I (an owner) wait for this step, as bits: with the sparse
    /// target only those that a rule of mine over them can hold for in s', and whose a* the
    /// maximiser did not bring me (VE: my scope holds them; max-plus: they send me their
    /// histories), since that a* is the one their decision would carry.
    fn decisions_due(&self) -> u32 {
        if self.learn.target != Target::Sparse {
            return u32::MAX;
        }
        self.near.as_owner & !self.actions_by_maximiser.from_members
    }

    /// The members I (an owner) send my part of Q_m(s, a) and Q_m(s', a*), as bits: those a
    /// rule of mine over them can hold for in s or in s'.
    fn contributions_to_members_due(&self) -> u32 {
        self.prev_near.as_owner | self.near.as_owner
    }

    /// The owners whose contributions I (a member) wait for this step, as bits.
    fn contributions_from_owners_due(&self) -> u32 {
        self.prev_near.as_member | self.near.as_member
    }

    /// The owners I (a member) send my δ, as bits: those with a rule over me that can hold in
    /// s and did in a lane that learns (they said so with their contributions, which come
    /// first).
    fn deltas_to_owners_due(&self) -> u32 {
        self.prev_near.as_member & self.deltas_wanted.by_owners
    }

    /// The members whose δ I (an owner) wait for this step, as bits: those one of my rules
    /// over them held for in (s, a) in a lane that learns (only those rules read it in the
    /// update).
    fn deltas_from_members_due(&self) -> u32 {
        self.prev_near.as_owner & self.deltas_wanted.from_members
    }

    fn finish_step(&mut self, out: &mut Outbox) {
        std::mem::swap(&mut self.prev_distances, &mut self.pair_distances);
        std::mem::swap(&mut self.prev_near, &mut self.near);
        let np = self.npat();
        for (k, &l) in self.lane_ids.iter().enumerate() {
            let l = l as usize;
            self.buckets[l * np..(l + 1) * np].copy_from_slice(&self.cur_buckets[k * np..(k + 1) * np]);
        }
        self.steps_done += self.lanes.iter().filter(|l| l.act).count() as u64;
        self.stage = Stage::Idle;
        if self.last_step {
            self.phase_over = true;
            out.send(Endpoint::Coordinator, Message::AgentDone(AgentDone { header: self.header, from: self.me }));
        }
    }
}
