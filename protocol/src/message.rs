//! Messages of the scq protocol.
//!
//! Every message carries a [`Header`] (protocol version, run id, step) and many **lanes**:
//! independent environment instances that advance in lock step, so that the cost of one hop is
//! paid once per step for all of them. The per-lane records are fixed-size plain data.
//!
//! One step of the protocol, for an elimination order `o₀ … oₙ₋₁`:
//! 1. env → every agent: [`Observations`] (the new observation, the reward and the executed
//!    joint action of the previous transition).
//! 2. pre-round: an agent sends the local payoff functions whose first member in the order is an
//!    earlier agent to that agent ([`Factors`] with [`FactorRound::Local`]); with the usual order
//!    (owners first) these messages are empty and skipped.
//! 3. forward pass: `oₖ` eliminates itself from the payoff functions it holds and forwards
//!    the pending conditional payoffs to `oₖ₊₁` ([`Factors`], [`FactorRound::Bundle`]).
//! 4. backward pass: `oₙ₋₁` fixes its action; each agent sends the growing [`Assignment`] back.
//!    Every agent sends its executed action to the env ([`Actions`]); an agent waiting for
//!    later agents' actions may send its strategy instead, as soon as it has eliminated itself.
//! 5. learning (Eq. 10): [`Decisions`] (greedy actions) to the owners of rules one is a member
//!    of, [`Contributions`] (ρ_j/n_j summed per member) from owners to members, [`Deltas`]
//!    (`R_i + γQ_i(s',a*) − Q_i(s,a)`) from members back to owners, who then write.

use serde::{Deserialize, Serialize};

use crate::{AgentId, StartConfig, MAX_AGENTS, PROTOCOL_VERSION};
use world::observation::Observation;

/// "No action" marker in per-lane action arrays.
pub const NO_ACTION: u8 = u8::MAX;

/// Who sends or receives a message.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Endpoint {
    /// The coordinator process.
    Coordinator,
    /// The env-server process.
    Env,
    /// Agent process `i`.
    Agent(AgentId),
}

impl std::fmt::Display for Endpoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Endpoint::Coordinator => write!(f, "coordinator"),
            Endpoint::Env => write!(f, "env-server"),
            Endpoint::Agent(i) => write!(f, "agent-{i}"),
        }
    }
}

/// Header of every message.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[repr(C)]
pub struct Header {
    /// [`PROTOCOL_VERSION`] of the sender.
    pub version: u32,
    /// The run (experiment) this message belongs to.
    pub run_id: u64,
    /// Phase counter (one per training or test phase).
    pub phase: u32,
    /// Step within the phase.
    pub step: u32,
}

/// A message that must not be acted on.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProtocolError {
    /// Sent by a process speaking another protocol version.
    #[error("message from {from} has protocol version {got}, expected {expected}")]
    Version {
        /// Sender.
        from: Endpoint,
        /// Its version.
        got: u32,
        /// Ours.
        expected: u32,
    },
    /// Sent by a process of another run.
    #[error("message from {from} belongs to run {got:#x}, this is run {expected:#x}")]
    Run {
        /// Sender.
        from: Endpoint,
        /// Its run id.
        got: u64,
        /// Ours.
        expected: u64,
    },
    /// Structurally wrong for this receiver (wrong lane count, unexpected sender, …).
    #[error("malformed message from {from}: {what}")]
    Malformed {
        /// Sender.
        from: Endpoint,
        /// What is wrong.
        what: String,
    },
}

impl Header {
    /// A header of this protocol version.
    pub fn new(run_id: u64, phase: u32, step: u32) -> Self {
        Header { version: PROTOCOL_VERSION, run_id, phase, step }
    }

    /// Rejects a header of another version or run.
    pub fn check(&self, from: Endpoint, run_id: u64) -> Result<(), ProtocolError> {
        if self.version != PROTOCOL_VERSION {
            return Err(ProtocolError::Version { from, got: self.version, expected: PROTOCOL_VERSION });
        }
        if self.run_id != run_id {
            return Err(ProtocolError::Run { from, got: self.run_id, expected: run_id });
        }
        Ok(())
    }
}

/// What a lane does with the previous transition.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[repr(u8)]
pub enum Learn {
    /// Nothing to learn (first state of an episode, or a test lane).
    Nothing = 0,
    /// Learn from the transition, bootstrapping from this observation.
    Bootstrap = 1,
    /// Learn from the transition, which ended the episode (no bootstrap).
    Terminal = 2,
}

/// One lane of an [`Observations`] message.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[repr(C)]
pub struct LaneObservation {
    /// The reward of the previous transition for the receiving agent.
    pub reward: f64,
    /// What to learn from the previous transition.
    pub learn: Learn,
    /// Whether the agent acts in `obs` (false: the lane is idle after the learning).
    pub act: bool,
    /// The executed joint action of the previous transition ([`NO_ACTION`] past `predators`).
    pub joint_action: [u8; MAX_AGENTS],
    /// The observation (the start of a new episode after a terminal transition).
    pub obs: Observation,
}

impl LaneObservation {
    /// An idle lane.
    pub fn idle() -> Self {
        LaneObservation {
            reward: 0.0,
            learn: Learn::Nothing,
            act: false,
            joint_action: [NO_ACTION; MAX_AGENTS],
            obs: Observation::default(),
        }
    }
}

/// env → agent: the step's observations.
///
/// Only the lanes that act or still have a transition to learn are present: `lane_ids[k]` is
/// the phase lane of `lanes[k]`, ascending. Every other message of the step (actions, payoffs,
/// assignments, decisions, contributions, deltas) lists its lanes in this same order, so a lane
/// that has finished its episodes costs nothing in later steps.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Observations {
    /// Header.
    pub header: Header,
    /// Receiving agent.
    pub to: AgentId,
    /// The phase lanes present in this step, ascending.
    #[serde(with = "crate::wire::lanes")]
    pub lane_ids: Vec<u32>,
    /// One record per present lane.
    #[serde(with = "crate::wire::lanes")]
    pub lanes: Vec<LaneObservation>,
    /// The receiver's part of this step's elimination plan, when the env-server plans each
    /// step over the pairs within reach in it (see [`PlanPart`]); `None`: the receiver follows
    /// the plan made once for the phase.
    pub plan: Option<PlanPart>,
    /// With max-plus, the iterations of this step's decision for the receiver and every agent
    /// connected to it in the step, when the env-server counts them from the lanes' worlds (a
    /// forest of short trees needs fewer than the phase's, with the same results; see
    /// `agent::maxplus::IterationCounter`); 0: the phase's `learning.max_plus_iterations`.
    pub max_plus_iterations: u32,
    /// The phase's last step: no lane acts in it, nor will any (the agents end the phase with
    /// it). A step without acting lanes that is not the last only learns transitions, while a
    /// run's next stage waits for them to be learnt (see [`PhaseStart`]).
    pub last: bool,
}

/// A set of agents, a bit per agent (every agent id is below [`MAX_AGENTS`]).
pub type AgentSet = u16;
const _: () = assert!(MAX_AGENTS <= AgentSet::BITS as usize);

/// One agent's part of a step's variable-elimination plan, as sets of agents. The env-server
/// knows every lane's world, so it plans each step once for all agents instead of every agent
/// planning the same from its own observations. The agents' lists are these sets in ascending
/// order. (Sixteen-bit sets keep [`Observations`], the largest message, at its old size.)
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct PlanPart {
    /// Earlier agents that get some of my local payoff functions (pre-round).
    pub local_to: AgentSet,
    /// Later agents that send me some of theirs.
    pub local_from: AgentSet,
    /// Agents that send me conditional payoffs.
    pub bundle_from: AgentSet,
    /// The agent that gets my conditional payoff ([`NO_AGENT`]: none).
    pub bundle_to: AgentId,
    /// My scope after eliminating me: the agents whose actions I need.
    pub scope: AgentSet,
    /// Agents that get the actions I know once I have decided.
    pub actions_to: AgentSet,
    /// Agents whose actions message I wait for.
    pub actions_from: AgentSet,
    /// Agents whose scope holds me: each knows my action once it has decided, from me or
    /// relayed (`actions_to` is this set less the agents that hear my action through another).
    pub in_scope_of: AgentSet,
}

impl PlanPart {
    /// Checks that the part names only agents below `agents` other than `me`, so that a
    /// corrupt plan is an error, never a wait for a message no one sends.
    pub fn validate(&self, me: AgentId, agents: usize) -> Result<(), String> {
        let all = if agents >= AgentSet::BITS as usize { AgentSet::MAX } else { (1 << agents) - 1 };
        let allowed = all & !(1 << (me as u32 % AgentSet::BITS));
        let sets = [
            ("local_to", self.local_to),
            ("local_from", self.local_from),
            ("bundle_from", self.bundle_from),
            ("scope", self.scope),
            ("actions_to", self.actions_to),
            ("actions_from", self.actions_from),
            ("in_scope_of", self.in_scope_of),
        ];
        for (name, set) in sets {
            if set & !allowed != 0 {
                return Err(format!(
                    "step plan for agent {me}: {name} {set:#b} names an agent that is not one of the other {} agents",
                    agents.saturating_sub(1)
                ));
            }
        }
        if self.bundle_to != NO_AGENT && (self.bundle_to as usize >= agents || self.bundle_to == me) {
            return Err(format!("step plan for agent {me}: bundle_to {} is not another agent", self.bundle_to));
        }
        Ok(())
    }
}

/// agent → env: executed actions, one per present lane of the step's [`Observations`]
/// ([`NO_ACTION`] for lanes that only learn).
///
/// An agent that has eliminated itself but waits for the actions of the agents after it may
/// send its **strategy** instead of waiting: per lane its greedy action as a function of one
/// later agent's greedy action (its best response, [`Actions::responses`]), and its executed
/// action if its exploration coin has already chosen another one. The env-server then resolves
/// it from that agent's greedy action ([`resolve_lane`]), so a step's critical path skips the
/// hop back to the earlier agent.
///
/// An agent may also **carry** the actions of agents whose strategies rode to it with their
/// conditional payoffs ([`Factors::riding`]): it resolved them once it knew its own greedy
/// action, so those agents send no message to the env at all.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Actions {
    /// Header.
    pub header: Header,
    /// Sending agent.
    pub from: AgentId,
    /// The agents whose actions this message carries besides the sender's, a bit each.
    pub carries: u32,
    /// Whether the carried agents' greedy actions go along (for strategies sent to the env that
    /// depend on them; see [`Actions::carried`]).
    pub carries_greedy: bool,
    /// One executed action per lane, or [`PENDING`]: the greedy action, once resolved. Then,
    /// for each carried agent in ascending order, its executed actions and, with
    /// [`Actions::carries_greedy`], its greedy actions, one per lane each ([`Actions::own`],
    /// [`Actions::carried`]).
    #[serde(with = "crate::wire::lanes")]
    pub lanes: Vec<u8>,
    /// Empty; or, with `n` lanes, `n` bytes: the sender's greedy action per lane (for the agents
    /// whose strategy depends on it); or `2n` bytes and more: the greedy actions ([`PENDING`]
    /// where they follow from the strategy), per lane the agent whose greedy action picks the
    /// sender's ([`NO_AGENT`] where none does), and for every lane with such an agent, in lane
    /// order, [`NUM_ACTIONS`] entries: the sender's greedy action for each of its actions. One
    /// array, so that the message stays as small as the others; read it with
    /// [`Actions::greedy`], [`Actions::depends`] and [`Actions::responses`].
    ///
    /// [`NUM_ACTIONS`]: world::NUM_ACTIONS
    #[serde(with = "crate::wire::lanes")]
    pub strategy: Vec<u8>,
}

impl Actions {
    /// Fixed actions, one per lane, without a strategy.
    pub fn fixed(header: Header, from: AgentId, lanes: Vec<u8>) -> Actions {
        Actions { header, from, carries: 0, carries_greedy: false, lanes, strategy: Vec::new() }
    }

    /// The lanes of the step: [`Actions::lanes`] holds the sender's actions and one array per
    /// carried agent (two with [`Actions::carries_greedy`]), one action per lane each. `None`
    /// if its length does not divide so.
    #[inline]
    pub fn lane_count(&self) -> Option<usize> {
        if self.carries == 0 {
            return Some(self.lanes.len());
        }
        let parts = 1 + (1 + self.carries_greedy as usize) * self.carries.count_ones() as usize;
        self.lanes.len().is_multiple_of(parts).then_some(self.lanes.len() / parts)
    }

    /// The sender's executed actions (all of [`Actions::lanes`] when it carries nothing).
    #[inline]
    pub fn own(&self) -> &[u8] {
        &self.lanes[..self.lane_count().unwrap_or(0)]
    }

    /// The carried agents in ascending order, each with its executed actions and its greedy
    /// actions (empty without [`Actions::carries_greedy`]).
    #[inline]
    pub fn carried(&self) -> impl Iterator<Item = (AgentId, &[u8], &[u8])> + Clone + '_ {
        let n = self.lane_count().unwrap_or(0);
        let width = if self.carries_greedy { 2 * n } else { n };
        let agents = Bits(if n == 0 { 0 } else { self.carries });
        let parts = self.lanes[n.min(self.lanes.len())..].chunks_exact(width.max(1));
        agents.zip(parts).map(move |(a, p)| (a, &p[..n], &p[n..]))
    }

    /// The greedy actions, one per lane, or none.
    pub fn greedy(&self) -> &[u8] {
        strategy_parts(&self.strategy, self.own().len()).0
    }

    /// The agents the sender's greedy actions depend on, one per lane, or none.
    pub fn depends(&self) -> &[u8] {
        strategy_parts(&self.strategy, self.own().len()).1
    }

    /// The best responses of the lanes with a dependency, [`world::NUM_ACTIONS`] each.
    pub fn responses(&self) -> &[u8] {
        strategy_parts(&self.strategy, self.own().len()).2
    }
}

/// The agents of a mask (bit `a` for agent `a`), ascending.
#[derive(Clone, Copy, Debug)]
pub struct Bits(pub u32);

impl Iterator for Bits {
    type Item = AgentId;
    fn next(&mut self) -> Option<AgentId> {
        (self.0 != 0).then(|| {
            let a = self.0.trailing_zeros() as AgentId;
            self.0 &= self.0 - 1;
            a
        })
    }
}

/// A strategy array of `n` lanes (see [`Actions::strategy`]) split into its greedy actions,
/// the agents they depend on and the responses; each empty where the array holds none.
#[inline]
pub fn strategy_parts(strategy: &[u8], n: usize) -> (&[u8], &[u8], &[u8]) {
    if n == 0 || strategy.len() < n {
        return (&[], &[], &[]);
    }
    if strategy.len() < 2 * n {
        return (&strategy[..n], &[], &[]);
    }
    (&strategy[..n], &strategy[n..2 * n], &strategy[2 * n..])
}

/// In [`Actions::lanes`] and [`Actions::greedy`]: not known yet, follows from the strategy.
pub const PENDING: u8 = u8::MAX - 1;

/// In [`Actions::depends`] and [`PlanPart::bundle_to`]: no agent.
pub const NO_AGENT: u8 = u8::MAX;

/// Resolves one lane's strategies: `executed[k]` and `greedy[k]` of every agent `k`, where
/// [`PENDING`] values follow from `depends[k]`'s greedy action through `responses[k]`; an
/// executed [`PENDING`] is the agent's greedy action. An agent depends only on agents after
/// it in the elimination `order`, so one pass in reverse order resolves every chain. An error
/// names the agent left unresolved and why (it depends on an agent that gave no greedy action,
/// or on one not after it in the order).
pub fn resolve_lane(
    executed: &mut [u8],
    greedy: &mut [u8],
    depends: &[u8],
    responses: &[[u8; world::NUM_ACTIONS]],
    order: &[AgentId],
) -> Result<(), (AgentId, String)> {
    for &k in order.iter().rev() {
        let k = k as usize;
        if greedy[k] == PENDING {
            let j = depends[k];
            match greedy.get(j as usize).copied() {
                Some(g) if (g as usize) < world::NUM_ACTIONS => greedy[k] = responses[k][g as usize],
                Some(PENDING) => {
                    return Err((
                        k as AgentId,
                        format!(
                            "its action depends on agent {j}, which is not after it in the elimination order {order:?}"
                        ),
                    ))
                }
                _ => {
                    return Err((
                        k as AgentId,
                        format!("its action depends on agent {j}'s greedy action, which was not sent"),
                    ))
                }
            }
        }
        if executed[k] == PENDING {
            executed[k] = greedy[k];
        }
    }
    Ok(())
}

/// A payoff function's scope and where its table starts in [`FactorBatch::values`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[repr(C)]
pub struct FactorHeader {
    /// Agents of the scope, ascending; the table is row-major over them (first slowest).
    pub scope: [AgentId; MAX_AGENTS],
    /// Number of agents in the scope.
    pub len: u8,
    /// The agent whose elimination made this payoff function (or that sent it on from its own
    /// rules), [`NO_ORIGIN`] for a conditioned rule table. A receiver sums the payoffs it is
    /// sent in the order of their origins, so that the sum does not depend on the path they
    /// took (see `agent::ve`).
    pub origin: AgentId,
    /// Offset of the table in `values`.
    pub offset: u32,
}

/// [`FactorHeader::origin`] of a payoff function no elimination made.
pub const NO_ORIGIN: AgentId = AgentId::MAX;

impl FactorHeader {
    /// The scope's agents.
    pub fn agents(&self) -> &[AgentId] {
        // A header from the wire is checked on decoding; never index past the array anyway.
        &self.scope[..(self.len as usize).min(MAX_AGENTS)]
    }
}

/// Payoff functions of many lanes, flattened.
#[derive(Clone, Debug, PartialEq, Default, Serialize, Deserialize)]
pub struct FactorBatch {
    /// Lane `l`'s factors are `factors[lane_start[l]..lane_start[l+1]]`.
    #[serde(with = "crate::wire::lanes")]
    pub lane_start: Vec<u32>,
    /// Factor headers.
    #[serde(with = "crate::wire::lanes")]
    pub factors: Vec<FactorHeader>,
    /// All tables, concatenated.
    #[serde(with = "crate::wire::lanes")]
    pub values: Vec<f64>,
    /// Per lane: payoff already maximised out (from eliminations with an empty remaining scope).
    #[serde(with = "crate::wire::lanes")]
    pub constants: Vec<f64>,
}

impl FactorBatch {
    /// Empties the batch, keeping capacity.
    pub fn clear(&mut self) {
        self.lane_start.clear();
        self.lane_start.push(0);
        self.factors.clear();
        self.values.clear();
        self.constants.clear();
    }

    /// Number of lanes.
    pub fn lanes(&self) -> usize {
        self.lane_start.len().saturating_sub(1)
    }

    /// The factors of lane `l`.
    pub fn lane(&self, l: usize) -> &[FactorHeader] {
        &self.factors[self.lane_start[l] as usize..self.lane_start[l + 1] as usize]
    }

    /// The table of a factor (its length is given by the action counts of its scope).
    pub fn table(&self, h: &FactorHeader, len: usize) -> &[f64] {
        &self.values[h.offset as usize..h.offset as usize + len]
    }

    /// Appends a factor no elimination made ([`NO_ORIGIN`]) to the lane being built.
    pub fn push(&mut self, scope: &[AgentId], table: &[f64]) {
        self.push_from(NO_ORIGIN, scope, table);
    }

    /// Appends a factor made by `origin`'s elimination to the lane being built.
    pub fn push_from(&mut self, origin: AgentId, scope: &[AgentId], table: &[f64]) {
        let mut s = [0; MAX_AGENTS];
        s[..scope.len()].copy_from_slice(scope);
        self.factors.push(FactorHeader { scope: s, len: scope.len() as u8, origin, offset: self.values.len() as u32 });
        self.values.extend_from_slice(table);
    }

    /// Closes the lane being built.
    pub fn end_lane(&mut self, constant: f64) {
        self.lane_start.push(self.factors.len() as u32);
        self.constants.push(constant);
    }

    /// Checks internal consistency against the action counts (for messages from outside).
    pub fn validate(&self, actions: &[u8], lanes: usize) -> Result<(), String> {
        if self.lane_start.len() != lanes + 1 || self.constants.len() != lanes {
            return Err(format!("factor batch has {} lanes, expected {lanes}", self.lanes()));
        }
        if self.lane_start.windows(2).any(|w| w[0] > w[1]) || self.lane_start[lanes] as usize != self.factors.len() {
            return Err("factor batch lane offsets are inconsistent".into());
        }
        for h in &self.factors {
            if h.len as usize > MAX_AGENTS {
                return Err(format!("factor scope of {} agents, at most {MAX_AGENTS} exist", h.len));
            }
            let scope = h.agents();
            if scope.windows(2).any(|w| w[0] >= w[1]) {
                return Err("factor scope is not ascending".into());
            }
            if h.origin != NO_ORIGIN && h.origin as usize >= actions.len() {
                return Err(format!("factor made by unknown agent {}", h.origin));
            }
            let mut len = 1usize;
            for &a in scope {
                len *= *actions.get(a as usize).ok_or_else(|| format!("factor names unknown agent {a}"))? as usize;
            }
            if h.offset as usize + len > self.values.len() {
                return Err("factor table runs past the values".into());
            }
        }
        Ok(())
    }
}

/// Which round of variable elimination a [`Factors`] message belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum FactorRound {
    /// Pre-round: local payoff functions sent to their first member in the order.
    Local,
    /// Forward pass: the pending conditional payoffs, from one agent to the next in the order.
    Bundle,
}

/// agent → agent: payoff functions.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Factors {
    /// Header.
    pub header: Header,
    /// Sender.
    pub from: AgentId,
    /// Receiver.
    pub to: AgentId,
    /// Round.
    pub round: FactorRound,
    /// Payload.
    pub batch: FactorBatch,
    /// Strategies riding with a forward message: the sender's and those that rode to it, each
    /// a function of the receiver's greedy action, so that the receiver fixes their actions
    /// once it knows its own (see [`Actions::carries`]). Per agent [`riding_record_len`] bytes:
    /// the agent, then per lane its executed action ([`PENDING`]: its greedy action;
    /// [`NO_ACTION`] in a lane that does not act), then per lane [`world::NUM_ACTIONS`]
    /// entries: its greedy action for each action of the receiver.
    #[serde(with = "crate::wire::lanes")]
    pub riding: Vec<u8>,
}

/// The bytes of one agent's strategy in [`Factors::riding`], for `lanes` lanes.
pub const fn riding_record_len(lanes: usize) -> usize {
    1 + lanes * (1 + world::NUM_ACTIONS)
}

/// agent → agent (backward pass): the actions fixed so far, per lane.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Assignment {
    /// Header.
    pub header: Header,
    /// Sender.
    pub from: AgentId,
    /// Receiver.
    pub to: AgentId,
    /// Per lane, the action of each agent fixed so far ([`NO_ACTION`] otherwise).
    #[serde(with = "crate::wire::lanes")]
    pub lanes: Vec<[u8; MAX_AGENTS]>,
}

/// One lane of a [`Decisions`] message.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[repr(C)]
pub struct LaneDecision {
    /// The sender's greedy action a*_i in the new state ([`NO_ACTION`] if it does not act).
    pub greedy: u8,
    /// The sender's own rules' part of its Q_i(s', a*) (used by value-mixing learners).
    pub value: f64,
}

/// agent → agent: greedy actions, for the owners of rules the sender is a member of.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Decisions {
    /// Header.
    pub header: Header,
    /// Sender.
    pub from: AgentId,
    /// Receiver.
    pub to: AgentId,
    /// Per lane.
    #[serde(with = "crate::wire::lanes")]
    pub lanes: Vec<LaneDecision>,
}

/// One lane of a [`Contributions`] message: Σ ρ_j / n_j over the sender's rules j that
/// contain the receiver, in (s, a) and in (s', a*).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, Default)]
#[repr(C)]
pub struct LaneContribution {
    /// Part of Q_i(s, a).
    pub current: f64,
    /// Part of Q_i(s', a*).
    pub next: f64,
    /// How many distinct pairs {owner's rules' members} with the receiver have an active rule
    /// of the sender in (s, a): the sender's part of |Γ_i| (the 2006 agent- and edge-based
    /// updates).
    pub edges: u32,
}

/// owner → member: contributions to the member's Q_i (Eq. 9).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Contributions {
    /// Header.
    pub header: Header,
    /// Sender (an owner).
    pub from: AgentId,
    /// Receiver (a member of some of the sender's rules).
    pub to: AgentId,
    /// Whether the sender needs the receiver's δ this step: some rule of the sender's over the
    /// receiver held in (s, a) in a lane that learns. Otherwise the receiver sends it none.
    pub deltas_wanted: bool,
    /// Per lane.
    #[serde(with = "crate::wire::lanes")]
    pub lanes: Vec<LaneContribution>,
}

/// owner → member, with the forward pass of variable elimination, when a training step's
/// learning rides on it (every owner eliminated before the members of its rules): per lane,
/// the sender's contribution to the receiver's Q_i(s, a) as the lane's constant, and its
/// contribution to Q_i(s', a*) as one table over the sender's remaining scope, the sender's
/// action in each entry being its best response there. The sender sends it just before the
/// [`Factors`] it goes with, to the same agent: learning adds messages of its own to the
/// elimination's, which it never edits, and the transport carries both in one frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ContributionTables {
    /// Header.
    pub header: Header,
    /// Sender (an owner).
    pub from: AgentId,
    /// Receiver (a member of some of the sender's rules).
    pub to: AgentId,
    /// Per lane one table (empty scope: a lane that does not bootstrap) and the constant.
    pub batch: FactorBatch,
}

/// member → owner: `R_i + γ Q_i(s', a*) − Q_i(s, a)` per lane (the summand of Eq. 10). In a
/// learning round, or, when learning rides on variable elimination, just before the
/// [`Assignment`] the member sends the owner.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Deltas {
    /// Header.
    pub header: Header,
    /// Sender (a member).
    pub from: AgentId,
    /// Receiver (an owner).
    pub to: AgentId,
    /// Per lane.
    #[serde(with = "crate::wire::lanes")]
    pub lanes: Vec<f64>,
}

/// What a phase does.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum PhaseKind {
    /// Training: explore and learn; each lane runs `episodes` episodes of its run's
    /// persistent world stream.
    Train {
        /// Episodes per lane.
        episodes: u32,
        /// Step cap of a training episode (0: none). A capped episode ends without a terminal
        /// transition: its last transition bootstraps from the state it reached, then the
        /// world is reset.
        max_steps: u32,
    },
    /// Testing: greedy, no learning; each lane runs one episode from its start, capped.
    Test {
        /// Step cap of an episode (a capped episode counts as its cap).
        max_steps: u32,
    },
}

/// One lane of a phase.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct LaneSpec {
    /// Which run's rule table (and, in training, world and exploration streams) this lane uses.
    pub run: u16,
    /// Which of the phase's [`PhaseStart::stages`] the lane belongs to.
    pub stage: u16,
    /// Test lanes: the start configuration.
    pub start: Option<StartConfig>,
    /// Test lanes: seed of the lane's own random stream (prey moves, re-placements).
    pub seed: u64,
}

/// coordinator → env and agents: start a phase.
///
/// A phase is one or more *stages* in a row (a test point, then training, then the next test
/// point, …), which every run goes through at its own pace: the lanes of a run's stage `s`
/// start in the step after the last lane of its stage `s − 1` has ended (for a training lane,
/// after the step that learns its last transition). The runs share nothing, so a run that is
/// done with a stage does not wait for the others, and a launch's steps carry the lanes of
/// every run still at work, instead of the phase waiting on its slowest run at every stage.
/// Stage `s` is numbered `header.phase + s` wherever a phase's number seeds a stream, so a
/// phase of several stages draws what its stages would draw as phases of their own, and the
/// next phase's number is at least `header.phase + stages.len()`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PhaseStart {
    /// Header (step 0).
    pub header: Header,
    /// What each stage does (at least one).
    pub stages: Vec<PhaseKind>,
    /// The elimination order for this phase.
    pub order: Vec<AgentId>,
    /// The lanes, each in one stage.
    pub lanes: Vec<LaneSpec>,
}

impl PhaseStart {
    /// The kind of lane `spec`'s stage (`None`: the stage does not exist).
    pub fn kind_of(&self, spec: &LaneSpec) -> Option<PhaseKind> {
        self.stages.get(spec.stage as usize).copied()
    }

    /// Whether some stage trains.
    pub fn trains(&self) -> bool {
        self.stages.iter().any(|k| matches!(k, PhaseKind::Train { .. }))
    }

    /// Checks that there is a stage and that every lane names one; the error says what is
    /// wrong.
    pub fn check_stages(&self) -> Result<(), String> {
        if self.stages.is_empty() {
            return Err(format!("phase {} has no stage", self.header.phase));
        }
        if let Some((l, spec)) = self.lanes.iter().enumerate().find(|(_, s)| s.stage as usize >= self.stages.len()) {
            return Err(format!(
                "lane {l} of phase {} is in stage {}, but the phase has {}",
                self.header.phase,
                spec.stage,
                self.stages.len()
            ));
        }
        Ok(())
    }
}

/// Outcome of one lane of a phase.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
pub struct LaneOutcome {
    /// Episodes finished (captured or capped).
    pub episodes: u32,
    /// Total steps taken.
    pub steps: u64,
    /// Episodes that hit the step cap.
    pub capped: u32,
}

/// env → coordinator: a phase has ended.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PhaseDone {
    /// Header (its step: the phase's step rounds).
    pub header: Header,
    /// Per lane.
    pub lanes: Vec<LaneOutcome>,
    /// The rounds in which a training lane acted, and the training lanes' steps (a phase of
    /// several stages steps test and training lanes in the same rounds).
    pub train_rounds: u32,
    /// See `train_rounds`.
    pub train_steps: u64,
}

/// agent → coordinator: the agent has finished all work of a phase.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AgentDone {
    /// Header.
    pub header: Header,
    /// Sender.
    pub from: AgentId,
}

/// Any process → coordinator, at start-up: ready, with what the coordinator must know.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Hello {
    /// Header (phase 0, step 0).
    pub header: Header,
    /// Sender.
    pub from: Endpoint,
    /// Agents: the member sets of its rules (not the rules).
    pub scopes: Vec<Vec<AgentId>>,
    /// Agents: per member set, how far apart its members can be for one of its rules to hold
    /// (`u32::MAX`: unbounded).
    pub reach: Vec<u32>,
    /// Agents: number of rules.
    pub rules: u64,
    /// Process id (for logs and liveness messages).
    pub pid: u32,
}

/// coordinator → agents: the member sets of every agent's rules, from which each agent plans
/// its variable-elimination messages.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TopologyInfo {
    /// Header.
    pub header: Header,
    /// Action count of every agent.
    pub actions: Vec<u8>,
    /// Per agent, the member sets of its rules.
    pub scopes: Vec<Vec<Vec<AgentId>>>,
    /// Per agent and member set, how far apart its members can be for one of its rules to hold.
    pub reach: Vec<Vec<u32>>,
}

/// agent → coordinator at the end of the run: the learned values, per run, in definition order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Tables {
    /// Header.
    pub header: Header,
    /// Sender.
    pub from: AgentId,
    /// One table per run.
    pub tables: Vec<Vec<f64>>,
}

/// What the coordinator asks of every process outside the phases.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Control {
    /// Agents: send your [`Tables`].
    Export,
    /// Env-server and agents: write your checkpoint of the state after this many training
    /// episodes (between phases).
    Checkpoint {
        /// Training episodes done per run.
        trained: u64,
    },
    /// Everyone: the run is over, exit.
    Shutdown,
}

/// coordinator → processes: a [`Control`] request.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ControlMsg {
    /// Header.
    pub header: Header,
    /// The request.
    pub control: Control,
}

/// env-server → coordinator during a phase, every `ipc.heartbeat_ms` (the transport's
/// `WaitConfig`): still stepping.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Heartbeat {
    /// Header (the current phase and step).
    pub header: Header,
    /// Sender.
    pub from: Endpoint,
    /// From the env-server, in a phase: how many of its first stages every run has finished
    /// (see [`PhaseStart`]), so that progress shows within a phase of several stages.
    pub stages_done: u32,
}

/// agent → agent: one message of max-plus (payoff propagation, Kok & Vlassis 2006) on a
/// pairwise coordination graph.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MaxPlusMsg {
    /// Header.
    pub header: Header,
    /// Sender.
    pub from: AgentId,
    /// Receiver.
    pub to: AgentId,
    /// What it carries.
    pub body: MaxPlusBody,
}

/// The parts of a max-plus decision; every array holds all lanes of the step, lane-major.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum MaxPlusBody {
    /// The owner of a payoff function over `scope` that the receiver is in shares it,
    /// conditioned on each lane's state (tables, not the rules; zeros where no rule holds).
    Share {
        /// Its agents, ascending (the receiver among them; at most two).
        scope: Vec<AgentId>,
        /// Per lane, a table row-major over `scope` (first agent slowest).
        tables: Vec<f64>,
    },
    /// μ_from→to of one iteration, per lane over the receiver's actions.
    Mu {
        /// 1-based iteration.
        iteration: u32,
        /// Per lane, one value per action of the receiver.
        values: Vec<f64>,
        /// The sender's last μ to the receiver this step: every later iteration's would be the
        /// same bits (it depends only on μ that cannot change any more), so none is sent and
        /// the receiver reads this one in their place.
        last: bool,
    },
    /// The sender's action decoded along the spanning tree of the graph (after the last
    /// iteration): sent by a parent to its children there, per lane.
    Fixed {
        /// Per lane, the sender's action.
        actions: Vec<u8>,
    },
    /// The sender's action after every iteration, then its decoded action (for the anytime
    /// choice).
    History {
        /// Per lane, one action per iteration.
        actions: Vec<u8>,
    },
    /// The payoff of the sender's own functions at the joint action of every iteration.
    Payoffs {
        /// Per lane, one value per iteration.
        values: Vec<f64>,
        /// Whether the sender needs the best iterations: not when its candidates are one
        /// action in every lane and it reads no other agent's history, so that it plays that
        /// action whichever is chosen.
        wants_best: bool,
    },
    /// Per lane, the iteration whose joint action is best: everyone plays its action of it.
    Best {
        /// Per lane, a 1-based iteration.
        iterations: Vec<u32>,
    },
}

/// Any message, with its destination.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Message {
    /// coordinator → env, agents.
    PhaseStart(PhaseStart),
    /// env → agent.
    Observations(Observations),
    /// agent → env.
    Actions(Actions),
    /// agent → agent. Boxed: the largest message by far, which would make every message as
    /// large; the boxes are recycled like the lane arrays (see [`crate::outbox::Boxed`]).
    #[serde(deserialize_with = "crate::wire::boxed")]
    Factors(Box<Factors>),
    /// agent → agent.
    Assignment(Assignment),
    /// agent → agent.
    Decisions(Decisions),
    /// agent → agent.
    Contributions(Contributions),
    /// agent → agent. Boxed, like [`Message::Factors`].
    #[serde(deserialize_with = "crate::wire::boxed")]
    ContributionTables(Box<ContributionTables>),
    /// agent → agent.
    Deltas(Deltas),
    /// env → coordinator.
    PhaseDone(PhaseDone),
    /// agent → coordinator.
    AgentDone(AgentDone),
    /// any → coordinator, at start-up.
    Hello(Hello),
    /// coordinator → agents, at start-up.
    Topology(TopologyInfo),
    /// agent → coordinator, at the end.
    Tables(Tables),
    /// coordinator → processes.
    Control(ControlMsg),
    /// env-server → coordinator.
    Heartbeat(Heartbeat),
    /// agent → agent.
    MaxPlus(MaxPlusMsg),
}

impl Message {
    /// The header.
    pub fn header(&self) -> &Header {
        match self {
            Message::PhaseStart(m) => &m.header,
            Message::Observations(m) => &m.header,
            Message::Actions(m) => &m.header,
            Message::Factors(m) => &m.header,
            Message::Assignment(m) => &m.header,
            Message::Decisions(m) => &m.header,
            Message::Contributions(m) => &m.header,
            Message::ContributionTables(m) => &m.header,
            Message::Deltas(m) => &m.header,
            Message::PhaseDone(m) => &m.header,
            Message::AgentDone(m) => &m.header,
            Message::Hello(m) => &m.header,
            Message::Topology(m) => &m.header,
            Message::Tables(m) => &m.header,
            Message::Control(m) => &m.header,
            Message::Heartbeat(m) => &m.header,
            Message::MaxPlus(m) => &m.header,
        }
    }

    /// The sender.
    pub fn from(&self) -> Endpoint {
        match self {
            Message::PhaseStart(_) | Message::Topology(_) | Message::Control(_) => Endpoint::Coordinator,
            Message::Hello(m) => m.from,
            Message::Heartbeat(m) => m.from,
            Message::Tables(m) => Endpoint::Agent(m.from),
            Message::Observations(_) | Message::PhaseDone(_) => Endpoint::Env,
            Message::Actions(m) => Endpoint::Agent(m.from),
            Message::Factors(m) => Endpoint::Agent(m.from),
            Message::Assignment(m) => Endpoint::Agent(m.from),
            Message::Decisions(m) => Endpoint::Agent(m.from),
            Message::Contributions(m) => Endpoint::Agent(m.from),
            Message::ContributionTables(m) => Endpoint::Agent(m.from),
            Message::Deltas(m) => Endpoint::Agent(m.from),
            Message::AgentDone(m) => Endpoint::Agent(m.from),
            Message::MaxPlus(m) => Endpoint::Agent(m.from),
        }
    }

    /// A short name of the message's kind (for logs and errors).
    pub fn kind(&self) -> &'static str {
        match self {
            Message::PhaseStart(_) => "phase start",
            Message::Observations(_) => "observations",
            Message::Actions(_) => "actions",
            Message::Factors(_) => "payoff functions",
            Message::Assignment(_) => "assignment",
            Message::Decisions(_) => "decisions",
            Message::Contributions(_) => "contributions",
            Message::ContributionTables(_) => "contribution tables",
            Message::Deltas(_) => "deltas",
            Message::PhaseDone(_) => "phase done",
            Message::AgentDone(_) => "agent done",
            Message::Hello(_) => "hello",
            Message::Topology(_) => "topology",
            Message::Tables(_) => "tables",
            Message::Control(_) => "control",
            Message::Heartbeat(_) => "heartbeat",
            Message::MaxPlus(_) => "max-plus",
        }
    }

    /// Checks version and run id.
    pub fn check(&self, run_id: u64) -> Result<(), ProtocolError> {
        self.header().check(self.from(), run_id)
    }
}

/// A message and where it goes (a [`Message::PhaseStart`] goes to env and every agent).
#[derive(Clone, Debug, PartialEq)]
pub struct Envelope {
    /// Destination.
    pub to: Endpoint,
    /// The message.
    pub msg: Message,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrong_run_or_version_is_rejected() {
        let ok = Message::Deltas(Deltas { header: Header::new(7, 0, 0), from: 1, to: 0, lanes: vec![] });
        assert!(ok.check(7).is_ok());
        match ok.check(8) {
            Err(ProtocolError::Run { got: 7, expected: 8, from: Endpoint::Agent(1) }) => {}
            other => panic!("expected a run error, got {other:?}"),
        }
        let mut h = Header::new(7, 0, 0);
        h.version = PROTOCOL_VERSION + 1;
        let bad = Message::Actions(Actions::fixed(h, 0, vec![]));
        let err = bad.check(7).unwrap_err();
        assert!(matches!(err, ProtocolError::Version { .. }));
        assert!(err.to_string().contains("protocol version"), "{err}");
    }

    #[test]
    fn strategies_resolve_along_a_chain() {
        // Agent 0 responds to agent 1, agent 1 to agent 2, whose action is fixed; agent 1
        // explores (executes 4 whatever its greedy action).
        let mut executed = [PENDING, 4, 2];
        let mut greedy = [PENDING, PENDING, 2];
        let depends = [1, 2, NO_AGENT];
        let responses = [[0, 1, 2, 3, 4], [3, 3, 1, 3, 3], [0; world::NUM_ACTIONS]];
        resolve_lane(&mut executed, &mut greedy, &depends, &responses, &[0, 1, 2]).unwrap();
        // Agent 1's greedy is 1 (its response to 2), agent 0's follows greedy 1, not executed 4.
        assert_eq!((executed, greedy), ([1, 4, 2], [1, 1, 2]));
        // The same chain in another elimination order: agent 2 first, then 0, then 1.
        let mut executed = [PENDING, 2, PENDING];
        let mut greedy = [PENDING, 2, PENDING];
        let depends = [1, NO_AGENT, 0];
        resolve_lane(&mut executed, &mut greedy, &depends, &responses, &[2, 0, 1]).unwrap();
        assert_eq!((executed, greedy), ([2, 2, 0], [2, 2, 0]));
        // A dependency on an earlier agent, and on one that sent no greedy action, name the agent.
        let (mut e, mut g) = ([PENDING, PENDING, 0], [PENDING, PENDING, 0]);
        let err = resolve_lane(&mut e, &mut g, &[1, 0, NO_AGENT], &responses, &[0, 1, 2]).unwrap_err();
        assert_eq!(err.0, 1);
        assert!(err.1.contains("not after it"), "{}", err.1);
        let (mut e, mut g) = ([0, PENDING, 0], [NO_ACTION, PENDING, 0]);
        let err = resolve_lane(&mut e, &mut g, &[NO_AGENT, 0, NO_AGENT], &responses, &[0, 1, 2]).unwrap_err();
        assert_eq!(err.0, 1);
        assert!(err.1.contains("was not sent"), "{}", err.1);
    }

    /// Every step moves envelopes through the outbox and the router: the bodies with payoff
    /// tables are boxed so that a message stays this small.
    #[test]
    fn a_message_stays_small() {
        assert!(std::mem::size_of::<Message>() <= 104, "{} bytes", std::mem::size_of::<Message>());
    }

    #[test]
    fn factor_batch_validation_catches_bad_tables() {
        let mut b = FactorBatch::default();
        b.clear();
        b.push(&[0, 1], &[0.0; 25]);
        b.end_lane(0.0);
        assert!(b.validate(&[5, 5], 1).is_ok());
        assert!(b.validate(&[5, 6], 1).is_err());
        assert!(b.validate(&[5], 1).is_err());
        assert!(b.validate(&[5, 5], 2).is_err());
    }
}
