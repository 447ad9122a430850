//! Variable elimination as a message protocol between agents (paper §5).
//!
//! Each agent runs an [`Eliminator`]: a transport-free state machine. Given its conditioned
//! local payoff functions (one [`FactorBatch`] lane per environment instance), it
//! 1. sends each local payoff function whose first member in the elimination order is an
//!    earlier agent to that agent (the pre-round; none when owners come first in the order),
//! 2. waits for the conditional payoffs sent to it, eliminates itself —
//!    `f(x) = max_{a_me} Σ_{φ ∋ me} φ(x, a_me)`, keeping its conditional strategy `a_me*(x)` —
//!    and sends `f`, with the payoffs that do not involve it, to the next agent in its scope,
//! 3. in the backward pass fixes its action once the agents of its scope have sent theirs,
//!    and sends its action to the agents whose scope contains it.
//!
//! Who sends what to whom is planned once, from the rules' member sets alone (the
//! [`Topology`], which holds no rule): the *possible* scopes are eliminated symbolically, so
//! every agent knows which messages to wait for, and agents that never share a payoff exchange
//! none (independent learners decide without any message). In a given context the actual
//! scopes are subsets of the planned ones. The result is exact for any number of agents and any
//! elimination order. Ties go to the lowest action index, or (`learning.ties = random`) to a
//! tied action drawn from a seeded stream of the lane: either way every transport gets the
//! same answer, and any tied choice keeps the joint action a maximiser.

use protocol::{
    riding_record_len, AgentSet, Assignment, Endpoint, Envelope, FactorBatch, FactorRound, Factors, Header, Message,
    Outbox, PlanPart, ProtocolError, NO_ACTION, NO_ORIGIN, PENDING,
};
use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use smallvec::SmallVec;
use world::{AgentId, MAX_AGENTS, NUM_ACTIONS};

use crate::maxplus::{bits, PairDistances};
use crate::rules::Scope;

/// The static shape of the coordination problem: action counts and the member sets of every
/// agent's rules. Known to every agent; holds no rule.
#[derive(Clone, Debug, PartialEq)]
pub struct Topology {
    /// Action count of every agent.
    pub actions: Vec<u8>,
    /// `scopes[k]`: the distinct member sets (ascending agents) of agent k's rules.
    pub scopes: Vec<Vec<Vec<AgentId>>>,
    /// `reach[k][s]`: how far apart (toroidal Manhattan distance) the members of `scopes[k][s]`
    /// can be for one of agent k's rules over them to hold (`u32::MAX`: unbounded; see
    /// [`crate::rules::CompiledRules::scope_reach`]). Empty: every reach unbounded.
    pub reach: Vec<Vec<u32>>,
}

impl Topology {
    /// A topology without reaches (every member set may hold anywhere).
    pub fn new(actions: Vec<u8>, scopes: Vec<Vec<Vec<AgentId>>>) -> Topology {
        Topology { actions, scopes, reach: Vec::new() }
    }

    /// A topology with the reach of every member set, checked to match `scopes`.
    pub fn with_reach(
        actions: Vec<u8>,
        scopes: Vec<Vec<Vec<AgentId>>>,
        reach: Vec<Vec<u32>>,
    ) -> Result<Topology, String> {
        if reach.len() != scopes.len() || reach.iter().zip(&scopes).any(|(r, s)| r.len() != s.len()) {
            return Err("the topology's reaches do not match its member sets".into());
        }
        Ok(Topology { actions, scopes, reach })
    }

    /// The topology of compiled rule sets, one per agent, with their reaches.
    pub fn of<C: std::borrow::Borrow<crate::rules::CompiledRules>>(actions: Vec<u8>, compiled: &[C]) -> Topology {
        Topology {
            actions,
            scopes: compiled.iter().map(|c| c.borrow().member_sets()).collect(),
            reach: compiled.iter().map(|c| c.borrow().scope_reach.clone()).collect(),
        }
    }

    /// The reach of agent `k`'s member set `s` (an index into `scopes[k]`).
    pub fn reach_of(&self, k: usize, s: usize) -> u32 {
        self.reach.get(k).and_then(|r| r.get(s)).copied().unwrap_or(u32::MAX)
    }

    /// Number of agents.
    pub fn agents(&self) -> usize {
        self.actions.len()
    }

    /// Agents other than `k` that appear in k's rules.
    pub fn members_of(&self, k: AgentId) -> Vec<AgentId> {
        let mut m: Vec<AgentId> = self.scopes[k as usize].iter().flatten().copied().filter(|&a| a != k).collect();
        m.sort();
        m.dedup();
        m
    }

    /// Agents other than `k` whose rules mention k.
    pub fn owners_of(&self, k: AgentId) -> Vec<AgentId> {
        (0..self.agents() as AgentId)
            .filter(|&o| o != k && self.scopes[o as usize].iter().any(|s| s.contains(&k)))
            .collect()
    }

    /// Whether some pair's rules hold only within a distance, so that a step's coordination
    /// graph can be smaller than the possible one.
    pub fn bounded_reach(&self) -> bool {
        self.scopes
            .iter()
            .enumerate()
            .any(|(k, s)| s.iter().enumerate().any(|(i, s)| s.len() == 2 && self.reach_of(k, i) != u32::MAX))
    }

    /// Plans the messages of variable elimination in `order` by eliminating the possible
    /// scopes symbolically.
    pub fn plan(&self, order: &[AgentId]) -> Result<Vec<AgentPlan>, String> {
        let n = self.agents();
        let mut seen = vec![false; n];
        for &a in order {
            if a as usize >= n || std::mem::replace(&mut seen[a as usize], true) {
                return Err(format!("elimination order {order:?} is not a permutation of 0..{n}"));
            }
        }
        if order.len() != n {
            return Err(format!("elimination order {order:?} is not a permutation of 0..{n}"));
        }
        let mut scratch = PlanScratch::default();
        scratch.set_order(order, n);
        let pos = &scratch.pos;
        let sets: Vec<(usize, u32)> = self
            .scopes
            .iter()
            .enumerate()
            .flat_map(|(k, scopes)| scopes.iter().map(move |s| (k, positions(pos, mask(s)))))
            .collect();
        self.plan_into(order, sets, None, &mut scratch);
        Ok(scratch.parts.iter().map(|part| AgentPlan::of_part(part, scratch.learning_on_the_way)).collect())
    }

    /// The planning of [`Topology::plan`] and of [`StepPlanner`]: symbolic elimination of
    /// `sets`, each an owner and its members as a bit per position in `order` (so that a
    /// set's first member is its lowest bit; see [`positions`]), with `scratch`'s positions
    /// set for `order` ([`PlanScratch::set_order`]); `on_the_way` `None` decides learning on
    /// the way here. A step's plan passes only the member sets that can hold somewhere in the
    /// step, so that agents that do not coordinate in it exchange nothing and a conditional
    /// payoff goes to the agent that eliminates it, not along a chain planned for every state
    /// at once; its learning on the way is the phase's (decided once, from the whole plan).
    /// `order` must be a valid order (see [`Topology::plan`]). Writes `scratch.parts` and
    /// `scratch.learning_on_the_way`; allocates nothing once the buffers are warm.
    fn plan_into(
        &self,
        order: &[AgentId],
        sets: impl IntoIterator<Item = (usize, u32)>,
        on_the_way: Option<bool>,
        scratch: &mut PlanScratch,
    ) {
        let n = self.agents();
        let PlanScratch { pos, held, parts, forwards, learning_on_the_way } = scratch;
        let pos = &pos[..];
        // Member sets are masks over positions in the order, so that a set's first member is
        // its lowest bit; the plan's sets are a bit per agent (this runs every step).
        let first = |m: u32| order[m.trailing_zeros() as usize] as usize;
        let agents_of = |mut m: u32| {
            let mut agents = 0u32;
            while m != 0 {
                agents |= 1 << order[m.trailing_zeros() as usize];
                m &= m - 1;
            }
            agents as AgentSet
        };
        let bit = |a: usize| (1u32 << a) as AgentSet;
        parts.clear();
        parts.resize(n, PlanPart { bundle_to: protocol::NO_AGENT, ..PlanPart::default() });
        held.resize_with(n, Vec::new);
        for h in held.iter_mut() {
            h.clear();
        }
        for (k, m) in sets {
            if m == 0 {
                continue;
            }
            let f = first(m);
            if pos[f] < pos[k] {
                parts[k].local_to |= bit(f);
                parts[f].local_from |= bit(k);
                held[f].push(m);
            } else {
                held[k].push(m);
            }
        }
        for (p, &k) in order.iter().enumerate() {
            let k = k as usize;
            let me = 1u32 << p;
            let mut scope = 0u32;
            let mut outgoing = 0u32;
            forwards.clear();
            for &m in &held[k] {
                if m & me != 0 {
                    scope |= m;
                } else {
                    forwards.push(m);
                    outgoing |= m;
                }
            }
            scope &= !me;
            if scope != 0 {
                forwards.push(scope);
                outgoing |= scope;
            }
            if outgoing != 0 {
                let t = first(outgoing);
                parts[k].bundle_to = t as AgentId;
                parts[t].bundle_from |= bit(k);
                held[t].extend_from_slice(forwards);
            }
            let scope_agents = agents_of(scope);
            parts[k].scope = scope_agents;
            for j in bits(u32::from(scope_agents)) {
                parts[j].actions_to |= bit(k);
                parts[j].in_scope_of |= bit(k);
            }
        }
        let on_the_way = on_the_way.unwrap_or_else(|| {
            (0..n).all(|k| {
                let members = self.members_of(k as AgentId);
                members.len() <= 1 && members.iter().all(|&m| pos[m as usize] > pos[k] && parts[k].bundle_to == m)
            })
        });
        // The backward pass: an agent's message carries every action it knows, so my action
        // need not go to an agent j that hears it from another agent i that gets it from me and
        // whose action j waits for (i decides after me and before j). With a dense possible
        // graph this turns the n(n−1)/2 messages of a step into a chain of n−1. (Learning on
        // the way adds each member's δ to the message to its owner: every message stays.)
        if !on_the_way {
            for k in 0..n {
                let to = parts[k].actions_to;
                let mut kept = 0;
                for j in bits(u32::from(to)) {
                    if to & parts[j].scope == 0 {
                        kept |= bit(j);
                    }
                }
                parts[k].actions_to = kept;
            }
        }
        for k in 0..n {
            for j in bits(u32::from(parts[k].actions_to)) {
                parts[j].actions_from |= bit(k);
            }
        }
        *learning_on_the_way = on_the_way;
    }
}

/// A payoff function: its scope and its table.
type Payoff<'a> = (&'a [AgentId], &'a [f64]);

/// Plans steps over their own coordination graph: each step, only the member sets that can
/// hold in it — those of more than two agents, and the pairs within their reach of each other
/// in some lane — instead of every possible one. The env-server
/// runs one for all agents (it knows every lane's world) and sends each agent its part; an
/// [`Eliminator`] can also plan its own steps from its observations
/// ([`Eliminator::plan_step`], for `solve` and the tests). Allocates nothing once warm.
#[derive(Clone, Debug, PartialEq)]
pub struct StepPlanner {
    topology: Topology,
    /// Every member set of the topology, as a step's plan reads them.
    sets: Vec<StepSet>,
    /// The order the sets below were made for (empty: none yet).
    order: Vec<AgentId>,
    /// The member sets that can hold anywhere (not pairs within a reach), as (owner, members
    /// as a bit per position in `order`), in `sets` order: made once per order (a phase's),
    /// not per set in every step.
    anywhere: Vec<(usize, u32)>,
    /// The pairs' member sets with a reach, as (owner, members as a bit per position in
    /// `order`, reach), grouped by pair: `pair_sets[pair_start[a * MAX_AGENTS + b]..][..]`
    /// for the pair a < b, so that a step visits only the pairs near enough for some set.
    pair_sets: Vec<(usize, u32, u32)>,
    /// Where each pair's sets start in `pair_sets` (one more entry at the end).
    pair_start: Vec<u32>,
    /// The largest reach of a pair's set: pairs farther apart in every lane have none.
    max_reach: u32,
    /// The sets a step keeps (a buffer kept from step to step).
    kept: Vec<(usize, u32)>,
    scratch: PlanScratch,
    distances: PairDistances,
}

impl StepPlanner {
    /// A planner for `topology`.
    pub fn new(topology: Topology) -> StepPlanner {
        let mut sets = Vec::new();
        for (k, scopes) in topology.scopes.iter().enumerate() {
            for (i, scope) in scopes.iter().enumerate() {
                let reach = topology.reach_of(k, i);
                let pair = match scope.as_slice() {
                    &[a, b] => (a, b, reach),
                    _ => (0, 0, u32::MAX),
                };
                sets.push((k, mask(scope), pair));
            }
        }
        StepPlanner {
            topology,
            sets,
            order: Vec::new(),
            anywhere: Vec::new(),
            pair_sets: Vec::new(),
            pair_start: Vec::new(),
            max_reach: 0,
            kept: Vec::new(),
            scratch: PlanScratch::default(),
            distances: PairDistances::far(),
        }
    }

    /// For a phase with elimination `order`: whether its steps are worth planning one by one
    /// (some pair's rules hold only within a distance, and learning does not ride on the
    /// phase's plan, which then must stay as it is; see [`AgentPlan::learning_on_the_way`]),
    /// and the agents that send their own actions in every step that follows the phase's plan,
    /// a bit each ([`roots`]: those without a forward message, whose strategies cannot ride to
    /// another agent; see [`Eliminator::set_riding`]). Errors if `order` is not a permutation
    /// of the agents.
    pub fn plans_phase(&self, order: &[AgentId]) -> Result<(bool, u32), String> {
        let plans = self.topology.plan(order)?;
        let step_by_step = self.topology.bounded_reach() && !plans.first().is_some_and(|p| p.learning_on_the_way);
        let parts: Vec<PlanPart> = plans.iter().map(AgentPlan::part).collect();
        Ok((step_by_step, roots(&parts)))
    }

    /// Starts a step: no lane added yet.
    pub fn clear_lanes(&mut self) {
        self.distances = PairDistances::far();
    }

    /// Adds one lane: the cells of the agents (`cells[a]`: agent a's) on `grid`.
    pub fn add_lane_cells(&mut self, grid: world::Grid, cells: &[world::Pos]) {
        self.distances.add_lane_cells_above(grid, cells);
    }

    /// Plans the step in `order` (a valid order, see [`Topology::plan`]) over the lanes added
    /// since [`StepPlanner::clear_lanes`] and returns every agent's part.
    pub fn plan(&mut self, order: &[AgentId]) -> &[PlanPart] {
        self.plan_with(order, None, false)
    }

    /// [`StepPlanner::plan`] over `distances` (`None`: the lanes added) with learning on the
    /// way taken as `on_the_way`.
    fn plan_with(&mut self, order: &[AgentId], distances: Option<&PairDistances>, on_the_way: bool) -> &[PlanPart] {
        if self.order != order {
            self.sets_for(order);
        }
        let d = distances.unwrap_or(&self.distances);
        let n = self.topology.agents();
        // The sets of the pairs within the largest reach, visited by pair (the order of the
        // sets does not change the plan: a plan's sets of agents are unions, its lists sorted).
        let kept = &mut self.kept;
        kept.clear();
        kept.extend_from_slice(&self.anywhere);
        for (a, row) in d.0[..n].iter().enumerate() {
            for (b, &within) in row[..n].iter().enumerate().skip(a + 1) {
                let within = u32::from(within);
                if within <= self.max_reach {
                    let p = a * MAX_AGENTS + b;
                    let sets = &self.pair_sets[self.pair_start[p] as usize..self.pair_start[p + 1] as usize];
                    kept.extend(sets.iter().filter(|&&(_, _, reach)| within <= reach).map(|&(k, m, _)| (k, m)));
                }
            }
        }
        let sets = self.kept.iter().copied();
        self.topology.plan_into(order, sets, Some(on_the_way), &mut self.scratch);
        &self.scratch.parts
    }

    /// Makes the sets in positions of `order`, grouped as a step reads them.
    fn sets_for(&mut self, order: &[AgentId]) {
        self.scratch.set_order(order, self.topology.agents());
        let pos = &self.scratch.pos;
        self.anywhere.clear();
        self.pair_sets.clear();
        self.pair_start.clear();
        self.max_reach = 0;
        for &(k, m, (_, _, reach)) in &self.sets {
            if reach == u32::MAX {
                self.anywhere.push((k, positions(pos, m)));
            }
        }
        for p in 0..MAX_AGENTS * MAX_AGENTS {
            self.pair_start.push(self.pair_sets.len() as u32);
            let (a, b) = ((p / MAX_AGENTS) as AgentId, (p % MAX_AGENTS) as AgentId);
            for &(k, m, (x, y, reach)) in &self.sets {
                if reach != u32::MAX && (x.min(y), x.max(y)) == (a, b) {
                    self.pair_sets.push((k, positions(pos, m), reach));
                    self.max_reach = self.max_reach.max(reach);
                }
            }
        }
        self.pair_start.push(self.pair_sets.len() as u32);
        self.order.clear();
        self.order.extend_from_slice(order);
    }
}

/// The agents of `parts` (one per agent) without a forward message, a bit each: whatever
/// rides, each of them sends the env its own actions.
pub fn roots(parts: &[PlanPart]) -> u32 {
    parts.iter().enumerate().filter(|(_, p)| p.bundle_to == protocol::NO_AGENT).fold(0, |m, (k, _)| m | 1 << k)
}

/// A set of agents as a bit per agent.
pub(crate) fn mask(s: &[AgentId]) -> u32 {
    s.iter().fold(0u32, |m, &a| m | 1 << a)
}

/// A set of agents (a bit per agent) as a bit per position, `pos[a]` being agent a's.
fn positions(pos: &[usize], mut agents: u32) -> u32 {
    let mut m = 0u32;
    while agents != 0 {
        m |= 1 << pos[agents.trailing_zeros() as usize];
        agents &= agents - 1;
    }
    m
}

/// The topology's member sets as a step's plan reads them (see [`Eliminator::plan_step`]):
/// (owner, members as a bit per agent, and for a pair whose rules hold only within a
/// distance, the pair and that reach; `u32::MAX`: the set can hold anywhere).
type StepSet = (usize, u32, (AgentId, AgentId, u32));

/// Buffers for planning, kept from step to step so that planning every step allocates
/// nothing once they are warm (see [`StepPlanner`]).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PlanScratch {
    pos: Vec<usize>,
    held: Vec<Vec<u32>>,
    /// Every agent's part of the last plan made, as sets of agents.
    pub parts: Vec<PlanPart>,
    forwards: Vec<u32>,
    /// Whether learning rides on the last plan's messages (see
    /// [`AgentPlan::learning_on_the_way`]).
    pub learning_on_the_way: bool,
}

impl PlanScratch {
    /// Sets every agent's position in `order` (of `agents` agents).
    fn set_order(&mut self, order: &[AgentId], agents: usize) {
        self.pos.clear();
        self.pos.resize(agents, 0);
        for (p, &a) in order.iter().enumerate() {
            self.pos[a as usize] = p;
        }
    }
}

/// One agent's part of the elimination plan.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct AgentPlan {
    /// Earlier agents that get some of my local payoff functions (pre-round).
    pub local_to: Vec<AgentId>,
    /// Later agents that send me some of theirs.
    pub local_from: Vec<AgentId>,
    /// Agents that send me conditional payoffs.
    pub bundle_from: Vec<AgentId>,
    /// The next agent in my (possible) scope, which gets my conditional payoff.
    pub bundle_to: Option<AgentId>,
    /// My possible scope after eliminating me: the agents whose actions I need.
    pub scope: Vec<AgentId>,
    /// Agents that get the actions I know once I have decided: those whose scope contains me,
    /// less those that hear my action from another of them (see [`Topology::plan`]).
    pub actions_to: Vec<AgentId>,
    /// Agents whose actions message I wait for (their `actions_to` has me): together they
    /// know every action of my scope.
    pub actions_from: Vec<AgentId>,
    /// Agents whose scope contains me, a bit per agent (a set, never walked: no buffer to
    /// allocate when a phase plans anew): each knows my action once it has decided, from my
    /// actions message or relayed by another agent.
    pub in_scope_of: u32,
    /// Whether learning can ride on the elimination messages (the same for every agent): every
    /// owner comes before the other members of its rules in the order and sends its conditional
    /// payoff to the one other member there is. Then contributions go along with the forward
    /// pass and deltas with the backward pass (each in a message of its own, just before the
    /// elimination's message to the same agent), and a step needs no round of its own.
    pub learning_on_the_way: bool,
}

/// The most table entries (payoff values of all lanes together) one agent's elimination may
/// build in a step: 2^27, 1 GB of values. A step whose induced tables would exceed it is
/// refused (see [`Eliminator::take_refusal`]) instead of running out of memory.
pub const MAX_ELIMINATION_ENTRIES: u64 = 1 << 27;

impl AgentPlan {
    /// The plan `part` describes (its lists ascending), with `learning_on_the_way`.
    fn of_part(part: &PlanPart, learning_on_the_way: bool) -> AgentPlan {
        let mut plan = AgentPlan { learning_on_the_way, ..AgentPlan::default() };
        plan.set_part(part);
        plan
    }

    /// The plan as sets of agents (for the wire: see [`protocol::PlanPart`]).
    pub fn part(&self) -> protocol::PlanPart {
        // Agent ids are below MAX_AGENTS, which an AgentSet holds (asserted in protocol).
        let set = |s: &[AgentId]| mask(s) as protocol::AgentSet;
        protocol::PlanPart {
            local_to: set(&self.local_to),
            local_from: set(&self.local_from),
            bundle_from: set(&self.bundle_from),
            bundle_to: self.bundle_to.unwrap_or(protocol::NO_AGENT),
            scope: set(&self.scope),
            actions_to: set(&self.actions_to),
            actions_from: set(&self.actions_from),
            in_scope_of: self.in_scope_of as protocol::AgentSet,
        }
    }

    /// Becomes the plan `part` describes (its lists ascending), keeping `learning_on_the_way`
    /// and the buffers.
    fn set_part(&mut self, part: &protocol::PlanPart) {
        fn fill(list: &mut Vec<AgentId>, mut set: protocol::AgentSet) {
            list.clear();
            while set != 0 {
                list.push(set.trailing_zeros() as AgentId);
                set &= set - 1;
            }
        }
        fill(&mut self.local_to, part.local_to);
        fill(&mut self.local_from, part.local_from);
        fill(&mut self.bundle_from, part.bundle_from);
        self.bundle_to = (part.bundle_to != protocol::NO_AGENT).then_some(part.bundle_to);
        fill(&mut self.scope, part.scope);
        fill(&mut self.actions_to, part.actions_to);
        fill(&mut self.actions_from, part.actions_from);
        self.in_scope_of = part.in_scope_of as u32;
    }

    /// Whether the plan exchanges nothing: no rule of mine is shared and none of others has me.
    fn exchanges_nothing(&self) -> bool {
        self.local_to.is_empty()
            && self.local_from.is_empty()
            && self.bundle_from.is_empty()
            && self.bundle_to.is_none()
            && self.scope.is_empty()
            && self.actions_to.is_empty()
    }

    /// Entries of the table agent `me` maximises over when it eliminates itself, per lane: its
    /// possible scope and itself.
    pub fn table_entries(&self, me: AgentId, actions: &[u8]) -> u64 {
        self.scope
            .iter()
            .chain(std::iter::once(&me))
            .map(|&a| actions[a as usize] as u64)
            .fold(1u64, u64::saturating_mul)
    }
}

/// How an elimination chooses among actions of equal value.
pub trait TieBreak {
    /// Called for an action whose value equals the best so far, the `n`-th such action
    /// (counting the first best as 1): whether it replaces the one chosen so far. Choosing the
    /// `n`-th with probability 1/n picks uniformly among all tied actions.
    fn take_tie(&mut self, n: u32) -> bool;
}

/// Ties go to the lowest action index (the default).
#[derive(Clone, Copy, Debug, Default)]
pub struct LowestAction;

impl TieBreak for LowestAction {
    #[inline(always)]
    fn take_tie(&mut self, _: u32) -> bool {
        false
    }
}

/// Ties go to a uniformly drawn tied action; the stream is only drawn from when there is a tie.
impl TieBreak for ChaCha8Rng {
    #[inline]
    fn take_tie(&mut self, n: u32) -> bool {
        self.random_range(0..n) == 0
    }
}

/// The running best of a maximisation over actions, with how many actions tie with it, so
/// that `ties` picks uniformly among equals (the lowest with [`LowestAction`]).
#[derive(Clone, Copy, Debug)]
pub(crate) struct BestAction {
    pub(crate) value: f64,
    pub(crate) action: u8,
    tied: u32,
}

impl BestAction {
    pub(crate) fn new() -> BestAction {
        BestAction { value: f64::NEG_INFINITY, action: 0, tied: 0 }
    }

    /// Considers action `a` worth `v`.
    #[inline(always)]
    pub(crate) fn offer<T: TieBreak>(&mut self, a: u8, v: f64, ties: &mut T) {
        // Selects, not a branch, where a value beats the best: which of a few learnt values
        // is the largest is what a branch predictor cannot guess (`perf` put a third of
        // `maximise_rows`'s time on the instruction after that branch). The same comparisons
        // as a branch: `v > best` takes v (`maxsd`), equal or NaN keeps the best.
        let better = v > self.value;
        if !better && v == self.value {
            self.tied += 1;
            if ties.take_tie(self.tied) {
                self.action = a;
            }
        }
        self.action = if better { a } else { self.action };
        self.tied = if better { 1 } else { self.tied };
        self.value = greater_or(v, self.value);
    }
}

/// `v` where it is greater than `best`, else `best` (equal, or either is NaN): exactly what
/// `if v > best { v } else { best }` gives, as one `maxsd` on x86-64 (`MAXSD a, b` is
/// `a > b ? a : b`). Written as a comparison, the compiler branches on it again.
#[inline(always)]
fn greater_or(v: f64, best: f64) -> f64 {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: SSE2 is part of every x86-64 target (safe to call since Rust 1.87; `unsafe` for
    // the older compilers `rust-version` allows).
    #[allow(unused_unsafe)]
    unsafe {
        use std::arch::x86_64::{_mm_cvtsd_f64, _mm_max_sd, _mm_set_sd};
        _mm_cvtsd_f64(_mm_max_sd(_mm_set_sd(v), _mm_set_sd(best)))
    }
    #[cfg(not(target_arch = "x86_64"))]
    if v > best {
        v
    } else {
        best
    }
}

/// The tie-breaking streams of a phase's lanes (`learning.ties = random`), shared by VE and
/// max-plus: one per lane of the phase, and which phase lane each lane of the current step is.
#[derive(Clone, Debug, Default)]
pub struct TieStreams {
    streams: Vec<ChaCha8Rng>,
    step_lanes: Vec<u32>,
}

impl TieStreams {
    /// One stream per lane of the phase (empty: ties go to the lowest action).
    pub fn new(streams: Vec<ChaCha8Rng>) -> TieStreams {
        TieStreams { streams, step_lanes: Vec::new() }
    }

    /// The phase lanes of the next step's lanes (a step carries only the lanes still running).
    pub fn set_step_lanes(&mut self, lane_ids: &[u32]) {
        if !self.streams.is_empty() {
            self.step_lanes.clear();
            self.step_lanes.extend_from_slice(lane_ids);
        }
    }

    /// Whether ties are random (drawn from the lanes' streams).
    pub fn are_random(&self) -> bool {
        !self.streams.is_empty()
    }

    /// The stream of the step's lane `l`, if ties are random.
    pub fn of_lane(&mut self, l: usize) -> Option<&mut ChaCha8Rng> {
        let phase_lane = self.step_lanes.get(l).map_or(l, |&p| p as usize);
        self.streams.get_mut(phase_lane)
    }
}

/// Computes `max_{a_me}` of the sum of `factors` (each a scope and a row-major table) and the
/// conditional strategy. Returns the remaining scope; writes its table to `values` and the best
/// action per entry to `best` (both appended). `ties` chooses among equally good actions.
pub fn eliminate<T: TieBreak>(
    me: AgentId,
    actions: &[u8],
    factors: &[(&[AgentId], &[f64])],
    values: &mut Vec<f64>,
    best: &mut Vec<u8>,
    ties: &mut T,
) -> Scope {
    // Remaining scope: union of scopes without me (a bit per agent, read off ascending).
    let mut present = 0u32;
    for (scope, _) in factors {
        for &a in scope.iter() {
            present |= 1 << a;
        }
    }
    present &= !(1u32 << me);
    let mut rest = Scope::default();
    while present != 0 {
        rest.agents[rest.len as usize] = present.trailing_zeros() as AgentId;
        rest.len += 1;
        present &= present - 1;
    }
    const INLINE: usize = 8;
    let n = factors.len();
    if rest.len <= 1 && n <= INLINE {
        // The usual case, one neighbour or none: one stride per factor for me and one for the
        // neighbour, on the stack (a full stride matrix would be zeroed on every call).
        let mut me_stride = [0usize; INLINE];
        let mut rest_stride = [0usize; INLINE];
        let neighbour = rest.as_slice().first().copied();
        for (f, (scope, _)) in factors.iter().enumerate() {
            let mut s = 1usize;
            for &a in scope.iter().rev() {
                if a == me {
                    me_stride[f] = s;
                } else if Some(a) == neighbour {
                    rest_stride[f] = s;
                }
                s *= actions[a as usize] as usize;
            }
        }
        let n_rest = neighbour.map_or(1, |u| actions[u as usize] as usize);
        maximise_rows(
            actions[me as usize] as usize,
            n_rest,
            factors,
            &me_stride[..n],
            &rest_stride[..n],
            values,
            best,
            ties,
        );
        return rest;
    }
    // Per factor: my stride, the strides of the remaining agents, and the offset of the
    // current assignment of the remaining agents; on the stack for the usual few factors.
    if n <= INLINE {
        let mut me_stride = [0usize; INLINE];
        let mut rest_stride = [[0usize; MAX_AGENTS]; INLINE];
        let mut base = [0usize; INLINE];
        eliminate_with(
            me,
            actions,
            factors,
            &rest,
            (&mut me_stride[..n], &mut rest_stride[..n], &mut base[..n]),
            values,
            best,
            ties,
        );
    } else {
        let (mut me_stride, mut rest_stride, mut base) = (vec![0; n], vec![[0; MAX_AGENTS]; n], vec![0; n]);
        eliminate_with(me, actions, factors, &rest, (&mut me_stride, &mut rest_stride, &mut base), values, best, ties);
    }
    rest
}

/// The body of [`eliminate`], with per-factor scratch (zeroed, one entry per factor).
#[allow(clippy::too_many_arguments)]
fn eliminate_with<T: TieBreak>(
    me: AgentId,
    actions: &[u8],
    factors: &[(&[AgentId], &[f64])],
    rest: &Scope,
    (me_stride, rest_stride, base): (&mut [usize], &mut [[usize; MAX_AGENTS]], &mut [usize]),
    values: &mut Vec<f64>,
    best: &mut Vec<u8>,
    ties: &mut T,
) {
    let rest_agents = rest.as_slice();
    for (f, (scope, _)) in factors.iter().enumerate() {
        let mut s = 1usize;
        for &a in scope.iter().rev() {
            if a == me {
                me_stride[f] = s;
            } else if let Some(k) = rest_agents.iter().position(|&u| u == a) {
                rest_stride[f][k] = s;
            }
            s *= actions[a as usize] as usize;
        }
    }
    let n_me = actions[me as usize] as usize;
    if rest_agents.len() <= 1 {
        let n_rest = rest_agents.first().map_or(1, |&u| actions[u as usize] as usize);
        let rest_stride: SmallVec<[usize; 8]> = rest_stride.iter().map(|r| r[0]).collect();
        maximise_rows(n_me, n_rest, factors, me_stride, &rest_stride, values, best, ties);
        return;
    }
    let mut x = [0u8; MAX_AGENTS];
    let total = rest.table_len(actions);
    for _ in 0..total {
        for (f, b) in base.iter_mut().enumerate() {
            *b = (0..rest_agents.len()).map(|k| x[k] as usize * rest_stride[f][k]).sum();
        }
        let mut b = BestAction::new();
        for a in 0..n_me {
            let mut v = 0.0;
            for (f, (_, table)) in factors.iter().enumerate() {
                v += table[base[f] + a * me_stride[f]];
            }
            b.offer(a as u8, v, ties);
        }
        values.push(b.value);
        best.push(b.action);
        // Advance the row-major counter over the remaining scope (last agent fastest).
        for k in (0..rest_agents.len()).rev() {
            x[k] += 1;
            if (x[k] as usize) < actions[rest_agents[k] as usize] as usize {
                break;
            }
            x[k] = 0;
        }
    }
}

/// For each of `n_rest` values `x` of at most one remaining agent: the best of my `n_me`
/// actions for `Σ_f table_f[x·rest_stride_f + a·me_stride_f]` (summed in factor order) and
/// its value, appended to `best` and `values`.
#[allow(clippy::too_many_arguments)]
#[inline]
fn maximise_rows<T: TieBreak>(
    n_me: usize,
    n_rest: usize,
    factors: &[(&[AgentId], &[f64])],
    me_stride: &[usize],
    rest_stride: &[usize],
    values: &mut Vec<f64>,
    best: &mut Vec<u8>,
    ties: &mut T,
) {
    // One and two factors are the usual cases (an agent's own table and one sent to it, or a
    // pair table): their loops without the walk over a factor list. Each sum starts at 0.0
    // and adds the factors in order, as the general loop does, so the bits are the same.
    match (factors, me_stride, rest_stride) {
        ([(_, t0)], &[m0], &[r0]) => {
            for x in 0..n_rest {
                let row0 = &t0[x * r0..];
                let mut b = BestAction::new();
                for a in 0..n_me {
                    b.offer(a as u8, 0.0 + row0[a * m0], ties);
                }
                values.push(b.value);
                best.push(b.action);
            }
        }
        ([(_, t0), (_, t1)], &[m0, m1], &[r0, r1]) => {
            for x in 0..n_rest {
                let (row0, row1) = (&t0[x * r0..], &t1[x * r1..]);
                let mut b = BestAction::new();
                for a in 0..n_me {
                    b.offer(a as u8, 0.0 + row0[a * m0] + row1[a * m1], ties);
                }
                values.push(b.value);
                best.push(b.action);
            }
        }
        _ => {
            for x in 0..n_rest {
                let mut b = BestAction::new();
                for a in 0..n_me {
                    let mut v = 0.0;
                    for ((_, table), (&st_me, &st_rest)) in factors.iter().zip(me_stride.iter().zip(rest_stride)) {
                        v += table[x * st_rest + a * st_me];
                    }
                    b.offer(a as u8, v, ties);
                }
                values.push(b.value);
                best.push(b.action);
            }
        }
    }
}

/// Where an [`Eliminator`] stands in the current step.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum VeState {
    /// No step in progress.
    Idle,
    /// Waiting for payoff functions (pre-round or predecessor).
    Collecting,
    /// Eliminated; waiting for the backward pass.
    Eliminated,
    /// The own greedy action is known for every lane.
    Decided,
}

/// An agent alone in its plan whose payoff functions are all over itself or constant: per lane,
/// the one table over its actions and the constant that a [`FactorBatch`] of conditioned
/// payoffs would carry, without the headers (see [`Eliminator::start_dense`]).
#[derive(Clone, Debug, Default)]
pub struct DenseLanes {
    /// Entries a lane: the agent's actions.
    n: usize,
    /// `n` entries per lane, lane after lane.
    values: Vec<f64>,
    /// One per lane.
    constants: Vec<f64>,
}

impl DenseLanes {
    /// No lanes yet, of `actions` entries each.
    pub fn new(actions: u8) -> DenseLanes {
        DenseLanes { n: actions as usize, ..DenseLanes::default() }
    }

    /// Lanes filled so far.
    pub fn lanes(&self) -> usize {
        self.constants.len()
    }

    /// Sizes this step's lanes: `lanes` tables of zeros (one entry per action) and constants
    /// of 0.0, for [`DenseLanes::lane_mut`] to fill. One fill for all lanes (a lane at a time
    /// it cost a lone learner about 60 instructions a lane).
    #[inline]
    pub fn reset(&mut self, lanes: usize) {
        self.values.clear();
        self.values.resize(lanes * self.n, 0.0);
        self.constants.clear();
        self.constants.resize(lanes, 0.0);
    }

    /// Lane `l`'s table and constant.
    ///
    /// # Panics
    ///
    /// If `l` is not below the lanes of the last [`DenseLanes::reset`].
    #[inline]
    pub fn lane_mut(&mut self, l: usize) -> (&mut [f64], &mut f64) {
        (&mut self.values[l * self.n..(l + 1) * self.n], &mut self.constants[l])
    }
}

/// One agent's side of distributed variable elimination.
#[derive(Clone, Debug)]
pub struct Eliminator {
    me: AgentId,
    actions: Vec<u8>,
    order: Vec<AgentId>,
    plan: AgentPlan,
    state: VeState,
    header: Header,
    active: Vec<bool>,
    own: FactorBatch,
    received_local: Vec<Option<FactorBatch>>,
    received_bundle: Vec<Option<FactorBatch>>,
    received_actions: Vec<bool>,
    strategy_scope: Vec<Scope>,
    strategy_offset: Vec<u32>,
    best: Vec<u8>,
    assignment: Vec<[u8; MAX_AGENTS]>,
    payoff: Vec<f64>,
    scratch_values: Vec<f64>,
    /// The most entries of one lane's table maximised over so far (see `largest_table`).
    largest_table: u64,
    hold: bool,
    held: Vec<Envelope>,
    /// Per lane, the stream that breaks ties (none: ties go to the lowest action).
    ties: TieStreams,
    /// The plan exchanges nothing (no rule of mine is shared, none of others has me): each
    /// lane is a local maximisation (see [`Eliminator::eliminate_alone`]).
    alone: bool,
    /// With `alone`: steps start from [`DenseLanes`] (see [`Eliminator::use_dense`]).
    dense_on: bool,
    /// Where [`Eliminator::eliminate_alone`] sums a batch (kept for its buffers).
    alone_lanes: DenseLanes,
    /// Why the current step was not eliminated (its tables would exceed the bound).
    refusal: Option<String>,
    /// The most table entries a step may build (all lanes together).
    max_entries: u64,
    /// Plans this eliminator's own steps (see [`Eliminator::plan_step`]; built at the first).
    planner: Option<Box<StepPlanner>>,
    /// The plan made once for the phase, whether a step's plan has replaced it, and the part
    /// that the last plan from the env-server was made from.
    phase_plan: AgentPlan,
    step_planned: bool,
    step_part: protocol::PlanPart,
    /// Each agent's position in the order.
    pos: Vec<u8>,
    /// Whether strategies may ride with the forward pass (see [`Eliminator::set_riding`]).
    riding: bool,
    /// This step's executed action per lane where exploration chose it, [`PENDING`] where it
    /// is the greedy action ([`NO_ACTION`] in idle lanes); empty: my strategy cannot ride.
    coins: Vec<u8>,
    /// Strategies that rode to me this step, over my actions ([`Factors::riding`]), and
    /// their agents (a bit each).
    ride_in: Vec<u8>,
    ride_in_agents: u32,
    /// This step my strategy (and those that rode to me) rode on with my forward message.
    ridden: bool,
    /// Once decided without riding on: the actions of the agents whose strategies rode to me,
    /// as [`Actions::lanes`] carries them, and those agents.
    carried: Vec<u8>,
    carried_agents: u32,
}

impl Eliminator {
    /// An eliminator for agent `me` with elimination `order` (a permutation of all agents).
    pub fn new(me: AgentId, topology: &Topology, order: &[AgentId]) -> Result<Eliminator, String> {
        let plan = topology.plan(order)?.swap_remove(me as usize);
        let alone = plan.exchanges_nothing();
        Ok(Eliminator {
            planner: None,
            phase_plan: plan.clone(),
            step_planned: false,
            step_part: protocol::PlanPart::default(),
            pos: {
                let mut pos = vec![0u8; order.len()];
                for (p, &a) in order.iter().enumerate() {
                    pos[a as usize] = p as u8;
                }
                pos
            },
            alone,
            dense_on: false,
            alone_lanes: DenseLanes::default(),
            me,
            actions: topology.actions.clone(),
            order: order.to_vec(),
            received_local: vec![None; plan.local_from.len()],
            received_bundle: vec![None; plan.bundle_from.len()],
            received_actions: vec![false; plan.actions_from.len()],
            plan,
            state: VeState::Idle,
            header: Header::new(0, 0, 0),
            active: Vec::new(),
            own: FactorBatch::default(),
            strategy_scope: Vec::new(),
            strategy_offset: Vec::new(),
            best: Vec::new(),
            assignment: Vec::new(),
            payoff: Vec::new(),
            scratch_values: Vec::new(),
            largest_table: 0,
            hold: false,
            held: Vec::new(),
            ties: TieStreams::default(),
            refusal: None,
            max_entries: MAX_ELIMINATION_ENTRIES,
            riding: false,
            coins: Vec::new(),
            ride_in: Vec::new(),
            ride_in_agents: 0,
            ridden: false,
            carried: Vec::new(),
            carried_agents: 0,
        })
    }

    /// Breaks ties in lane `l` with `streams[l]` from now on (one stream per lane of the phase;
    /// empty: ties go to the lowest action).
    pub fn set_tie_streams(&mut self, streams: Vec<ChaCha8Rng>) {
        self.ties = TieStreams::new(streams);
    }

    /// Says which lane of the phase each lane of the next step is (the steps of a phase carry
    /// only the lanes still running), so that every lane breaks its ties with its own stream.
    pub fn set_step_lanes(&mut self, lane_ids: &[u32]) {
        self.ties.set_step_lanes(lane_ids);
    }

    /// Refuses a phase of `lanes` lanes whose elimination tables could exceed
    /// [`MAX_ELIMINATION_ENTRIES`] in the worst case the plan allows (every possible scope at
    /// once), saying what it would need: for a one-off problem (`scq solve`). Training does not
    /// refuse on the plan; it refuses a step whose actual tables exceed the bound.
    pub fn check_size(&self, lanes: usize) -> Result<(), String> {
        let per_lane = self.plan.table_entries(self.me, &self.actions);
        let total = per_lane.saturating_mul(lanes as u64);
        if total > MAX_ELIMINATION_ENTRIES {
            return Err(format!(
                "agent {} would eliminate itself over a table of {per_lane} joint actions (its scope {:?} and \
                 itself) in each of {lanes} lanes: {:.1} GB, more than the {} GB allowed. The coordination graph \
                 is too dense for exact variable elimination: use fewer predators, a smaller \
                 rules.coordination_radius, fewer runs or test episodes per phase, or max-plus (learning.maximizer = \"max-plus\"; scq solve --maximizer max-plus)",
                self.me,
                self.plan.scope,
                total as f64 * 9.0 / 1e9,
                MAX_ELIMINATION_ENTRIES * 9 / 1_000_000_000
            ));
        }
        Ok(())
    }

    /// Plans the next step over the member sets that can hold in it — those of more than two
    /// agents, and the pairs within their reach of each other in some lane of `distances` —
    /// instead of every possible one (see [`StepPlanner`]); every agent plans the step from the
    /// same distances, so all make the same plan. Called before [`Eliminator::start`], with the
    /// topology this eliminator was made with. Learning on the way stays as planned for the
    /// phase. (Training and launched runs get their step plans from the env-server instead:
    /// [`Eliminator::use_step_plan`].)
    pub fn plan_step(&mut self, topology: &Topology, distances: &PairDistances, out: &mut Outbox) {
        let planner = self.planner.get_or_insert_with(|| Box::new(StepPlanner::new(topology.clone())));
        let on_the_way = self.plan.learning_on_the_way;
        let Some(&part) = planner.plan_with(&self.order, Some(distances), on_the_way).get(self.me as usize) else {
            return;
        };
        self.plan.set_part(&part);
        self.adopt_plan(out);
        self.step_planned = true;
        self.step_part = part;
    }

    /// Follows `part` in the next step: this agent's part of the step's plan, made by the
    /// env-server over the step's own coordination graph (a [`StepPlanner`] there). Called
    /// before [`Eliminator::start`]. Errors if the part names agents that do not exist, or if
    /// learning rides on the phase's plan (which a step's plan must not replace).
    pub fn use_step_plan(&mut self, part: &protocol::PlanPart, out: &mut Outbox) -> Result<(), String> {
        if self.step_planned && *part == self.step_part {
            // The same graph as the last step's (predators move a cell a step): nothing to do.
            return Ok(());
        }
        part.validate(self.me, self.order.len())?;
        if self.phase_plan.learning_on_the_way {
            return Err(format!("agent {} got a step plan, but its learning rides on the phase's plan", self.me));
        }
        self.plan.set_part(part);
        self.adopt_plan(out);
        self.step_planned = true;
        self.step_part = *part;
        Ok(())
    }

    /// Follows the plan made once for the phase in the next step (after steps planned one by
    /// one: a step whose observations carry no plan).
    pub fn use_phase_plan(&mut self, out: &mut Outbox) {
        if std::mem::take(&mut self.step_planned) {
            self.plan.clone_from(&self.phase_plan);
            self.adopt_plan(out);
        }
    }

    /// Makes `self.plan` the plan of the next step.
    fn adopt_plan(&mut self, out: &mut Outbox) {
        self.recycle_received(out);
        let plan = &self.plan;
        self.received_local.resize(plan.local_from.len(), None);
        self.received_bundle.resize(plan.bundle_from.len(), None);
        self.received_actions.resize(plan.actions_from.len(), false);
        self.alone = plan.exchanges_nothing();
    }

    /// Gives the payoffs received in the last step back to `out.spares`.
    fn recycle_received(&mut self, out: &mut Outbox) {
        for r in self.received_local.iter_mut().chain(self.received_bundle.iter_mut()) {
            if let Some(b) = r.take() {
                out.spares.give(b);
            }
        }
    }

    /// With `on`, an agent whose best response depends in every lane on at most
    /// the agent its forward message goes to sends its strategy along with that message
    /// ([`Factors::riding`]), with those that rode to it composed in; the receiver fixes their
    /// actions once it knows its own, and sends them to the env with its own
    /// ([`Actions::carries`]). Only the agents that end a chain of strategies write to the
    /// env, and the actions are the same.
    pub fn set_riding(&mut self, on: bool) {
        self.riding = on;
    }

    /// This step's exploration, drawn before the elimination: per lane the executed action
    /// where exploration chose it, [`PENDING`] where it is the greedy action, [`NO_ACTION`] in
    /// lanes that do not act. Given before [`Eliminator::start`] of each step in which my
    /// strategy may ride; without it, it does not.
    pub fn set_coins(&mut self, coins: impl IntoIterator<Item = u8>) {
        self.coins.clear();
        self.coins.extend(coins);
    }

    /// Whether my strategy rode with my forward message this step: my actions reach the env
    /// through an agent after me, and I send it none.
    pub fn ridden(&self) -> bool {
        self.ridden
    }

    /// Whether strategies rode to me this step (I must fix their actions, so mine cannot go to
    /// the env before I know my own).
    pub fn carrying(&self) -> bool {
        self.ride_in_agents != 0
    }

    /// Once decided: the agents whose actions I carry (a bit each) and their actions as
    /// [`Actions::lanes`] carries them after mine.
    pub fn carried(&self) -> (u32, &[u8]) {
        (self.carried_agents, &self.carried)
    }

    /// This agent's part of the message plan.
    pub fn plan(&self) -> &AgentPlan {
        &self.plan
    }

    /// With `hold`, the forward and backward messages are kept for [`Eliminator::take_held_into`]
    /// instead of being sent, so that the caller can send its own messages ahead of them (the
    /// learning that goes along with each; the eliminator's messages are sent as they are).
    pub fn set_hold(&mut self, hold: bool) {
        self.hold = hold;
    }

    /// Moves the held forward and backward messages (see [`Eliminator::set_hold`]) to the
    /// end of `into`.
    pub fn take_held_into(&mut self, into: &mut Vec<Envelope>) {
        into.append(&mut self.held);
    }

    /// Per lane, the scope of this agent's conditional strategy and its best action for every
    /// assignment of that scope (row-major), valid once eliminated.
    pub fn strategy(&self, l: usize) -> (&Scope, &[u8]) {
        let scope = &self.strategy_scope[l];
        let start = self.strategy_offset[l] as usize;
        let len = if self.active[l] { scope.table_len(&self.actions) } else { 1 };
        (scope, &self.best[start..start + len])
    }

    /// The most entries of one lane's table this eliminator has maximised over since its phase
    /// began (the joint actions of its step scope and itself): what VE actually built, where
    /// [`AgentPlan::table_entries`] is what the plan allows.
    pub fn largest_table(&self) -> u64 {
        self.largest_table
    }

    /// Current state.
    pub fn state(&self) -> VeState {
        self.state
    }

    /// The batch to fill with this agent's conditioned payoff functions before [`start`]:
    /// cleared here, one lane per environment instance (reused across steps).
    ///
    /// [`start`]: Eliminator::start
    pub fn local_mut(&mut self) -> &mut FactorBatch {
        self.own.clear();
        &mut self.own
    }

    /// Takes the batch of conditioned payoff functions out, cleared (its buffers kept), to be
    /// filled and given back with [`Eliminator::put_local`] before [`Eliminator::start`].
    pub fn take_local(&mut self) -> FactorBatch {
        let mut b = std::mem::take(&mut self.own);
        b.clear();
        b
    }

    /// Gives back the batch taken with [`Eliminator::take_local`], filled.
    pub fn put_local(&mut self, batch: FactorBatch) {
        self.own = batch;
    }

    /// For an agent alone in its plan whose payoff functions are all over itself or constant
    /// (an independent learner's, DVF's): from now on its steps start from one table a lane
    /// ([`Eliminator::start_dense`]) instead of a batch, and are maximised where they lie, with
    /// the same bits as through a batch. False (nothing changed) if this agent's plan
    /// exchanges something.
    pub fn use_dense(&mut self) -> bool {
        self.dense_on = self.alone;
        self.dense_on
    }

    /// Whether steps start from [`DenseLanes`] (after [`Eliminator::use_dense`] agreed).
    pub fn is_dense(&self) -> bool {
        self.dense_on
    }

    /// Starts a step with the payoff functions written into [`Eliminator::local_mut`], one lane
    /// per entry of `active` (inactive lanes have no factors and get no action).
    pub fn start(&mut self, header: Header, active: &[bool], out: &mut Outbox) {
        self.begin(header, active, out);
        // Pre-round: factors whose first member in the order comes before me go to that member.
        if !self.plan.local_to.is_empty() {
            self.send_local(header, out);
        }
        self.state = VeState::Collecting;
        self.try_eliminate(out);
    }

    /// [`Eliminator::start`] for an agent that [`Eliminator::use_dense`]: the step's payoffs
    /// are `dense`, one lane per entry of `active`, and the step is decided at once. Refuses
    /// (see [`Eliminator::take_refusal`]) lanes that do not fit the step.
    pub fn start_dense(&mut self, header: Header, active: &[bool], dense: &DenseLanes, out: &mut Outbox) {
        self.begin(header, active, out);
        self.state = VeState::Collecting;
        if !self.dense_on {
            self.refusal = Some(format!("agent {} was given dense payoffs but exchanges payoffs", self.me));
        } else if self.eliminate_dense(dense) {
            self.state = VeState::Decided;
        }
    }

    /// A step's resets, shared by both starts.
    #[inline(always)]
    fn begin(&mut self, header: Header, active: &[bool], out: &mut Outbox) {
        self.header = header;
        self.active.clear();
        self.active.extend_from_slice(active);
        let lanes = active.len();
        self.assignment.clear();
        self.assignment.resize(lanes, [NO_ACTION; MAX_AGENTS]);
        self.payoff.clear();
        self.payoff.resize(lanes, 0.0);
        self.recycle_received(out);
        for r in self.received_actions.iter_mut() {
            *r = false;
        }
        self.ride_in.clear();
        self.ride_in_agents = 0;
        self.ridden = false;
        self.carried.clear();
        self.carried_agents = 0;
    }

    /// The pre-round: sends my factors whose first member in the order comes before me to
    /// that member, and keeps the rest.
    fn send_local(&mut self, header: Header, out: &mut Outbox) {
        let lanes = self.active.len();
        let local = std::mem::take(&mut self.own);
        let mut keep: FactorBatch = out.spares.take();
        keep.clear();
        let mut sends: SmallVec<[FactorBatch; 4]> = self
            .plan
            .local_to
            .iter()
            .map(|_| {
                let mut b: FactorBatch = out.spares.take();
                b.clear();
                b
            })
            .collect();
        for l in 0..lanes {
            for h in local.lane(l) {
                let scope = h.agents();
                let len: usize = scope.iter().map(|&a| self.actions[a as usize] as usize).product();
                let table = local.table(h, len);
                let first = scope.iter().copied().min_by_key(|&a| self.position(a));
                match first.and_then(|f| self.plan.local_to.iter().position(|&t| t == f)) {
                    Some(k) => sends[k].push(scope, table),
                    None => keep.push(scope, table),
                }
            }
            keep.end_lane(local.constants[l]);
            for s in sends.iter_mut() {
                s.end_lane(0.0);
            }
        }
        for (k, batch) in sends.into_iter().enumerate() {
            let msg = Message::Factors(out.spares.boxed(Factors {
                header,
                from: self.me,
                to: self.plan.local_to[k],
                round: FactorRound::Local,
                batch,
                riding: Vec::new(),
            }));
            out.send(Endpoint::Agent(self.plan.local_to[k]), msg);
        }
        out.spares.give(local);
        self.own = keep;
    }

    fn position(&self, a: AgentId) -> usize {
        self.order.iter().position(|&o| o == a).unwrap_or(usize::MAX)
    }

    /// Handles a [`Factors`] message of the current step.
    pub fn on_factors(&mut self, m: &mut Factors, out: &mut Outbox) -> Result<(), ProtocolError> {
        let from = Endpoint::Agent(m.from);
        let bad = |what: String| ProtocolError::Malformed { from, what };
        if self.state != VeState::Collecting {
            return Err(bad(format!("payoff functions arrived while agent {} is {:?}", self.me, self.state)));
        }
        m.batch.validate(&self.actions, self.active.len()).map_err(bad)?;
        match m.round {
            FactorRound::Local => {
                if !m.riding.is_empty() {
                    return Err(bad("strategies riding with local payoffs (they ride only forward)".into()));
                }
                let k = self
                    .plan
                    .local_from
                    .iter()
                    .position(|&o| o == m.from)
                    .ok_or_else(|| bad(format!("agent {} expects no local payoffs from it", self.me)))?;
                if self.received_local[k].replace(std::mem::take(&mut m.batch)).is_some() {
                    return Err(bad("local payoffs sent twice in one step".into()));
                }
            }
            FactorRound::Bundle => {
                let k = self
                    .plan
                    .bundle_from
                    .iter()
                    .position(|&o| o == m.from)
                    .ok_or_else(|| bad(format!("agent {} expects no conditional payoffs from it", self.me)))?;
                if self.received_bundle[k].is_some() {
                    return Err(bad("conditional payoffs sent twice in one step".into()));
                }
                if !m.riding.is_empty() {
                    let agents =
                        self.check_riding(&m.riding).map_err(|what| bad(format!("riding strategies: {what}")))?;
                    self.ride_in.extend_from_slice(&m.riding);
                    self.ride_in_agents |= agents;
                }
                self.received_bundle[k] = Some(std::mem::take(&mut m.batch));
            }
        }
        self.try_eliminate(out);
        Ok(())
    }

    fn try_eliminate(&mut self, out: &mut Outbox) {
        if self.state != VeState::Collecting
            || self.received_bundle.iter().any(Option::is_none)
            || self.received_local.iter().any(Option::is_none)
        {
            return;
        }
        if self.alone && self.eliminate_alone() {
            self.state = VeState::Decided;
            return;
        }
        // Only a plan whose worst case exceeds the bound needs the step's actual tables counted.
        let planned = self.plan.table_entries(self.me, &self.actions).saturating_mul(self.active.len() as u64);
        if planned > self.max_entries {
            if let Some(why) = self.induced_too_large() {
                // Nothing is built and nothing sent: the caller takes the refusal and stops the run.
                self.refusal = Some(why);
                return;
            }
        }
        let lanes = self.active.len();
        let mut forward: FactorBatch = out.spares.take();
        forward.clear();
        self.strategy_scope.clear();
        self.strategy_offset.clear();
        self.best.clear();
        for l in 0..lanes {
            self.strategy_offset.push(self.best.len() as u32);
            if !self.active[l] {
                self.strategy_scope.push(Scope::default());
                self.best.push(0);
                forward.end_lane(0.0);
                continue;
            }
            let mut constant = self.own.constants[l];
            let mut mine: SmallVec<[(&[AgentId], &[f64]); 16]> = SmallVec::new();
            // The conditional payoffs sent to me, with the position of their origin: they are
            // summed in that order, whatever path they took (the order a chain delivers them in).
            let mut sent: SmallVec<[(u8, Payoff<'_>); 16]> = SmallVec::new();
            let n_local = self.received_local.len();
            let sources = std::iter::once(&self.own)
                .chain(self.received_local.iter().flatten())
                .chain(self.received_bundle.iter().flatten());
            for (i, batch) in sources.enumerate() {
                if batch.lanes() == 0 {
                    continue;
                }
                if i > 0 {
                    constant += batch.constants[l];
                }
                for h in batch.lane(l) {
                    let scope = h.agents();
                    let len: usize = scope.iter().map(|&a| self.actions[a as usize] as usize).product();
                    let table = batch.table(h, len);
                    if scope.contains(&self.me) {
                        if i > n_local {
                            let at = self.pos.get(h.origin as usize).copied().unwrap_or(u8::MAX);
                            // Insertion keeps equal origins in the order they came.
                            let k = sent.iter().rposition(|e| e.0 <= at).map_or(0, |k| k + 1);
                            sent.insert(k, (at, (scope, table)));
                        } else {
                            mine.push((scope, table));
                        }
                    } else if scope.is_empty() {
                        constant += table[0];
                    } else {
                        let origin = if h.origin == NO_ORIGIN { self.me } else { h.origin };
                        forward.push_from(origin, scope, table);
                    }
                }
            }
            mine.extend(sent.iter().map(|&(_, payoff)| payoff));
            self.scratch_values.clear();
            let rest = match self.ties.of_lane(l) {
                Some(stream) => {
                    eliminate(self.me, &self.actions, &mine, &mut self.scratch_values, &mut self.best, stream)
                }
                None => eliminate(
                    self.me,
                    &self.actions,
                    &mine,
                    &mut self.scratch_values,
                    &mut self.best,
                    &mut LowestAction,
                ),
            };
            self.strategy_scope.push(rest);
            let maximised = self.scratch_values.len() as u64 * self.actions[self.me as usize] as u64;
            self.largest_table = self.largest_table.max(maximised);
            if rest.len == 0 {
                constant += self.scratch_values[0];
            } else {
                forward.push_from(self.me, rest.as_slice(), &self.scratch_values);
            }
            forward.end_lane(constant);
            // A constant goes along with the conditional payoff; where none is sent, it stays.
            self.payoff[l] = if self.plan.bundle_to.is_none() { constant } else { 0.0 };
        }
        self.state = VeState::Eliminated;
        if let Some(next) = self.plan.bundle_to {
            let mut riding = Vec::new();
            if self.may_ride(next) {
                riding = out.spares.take();
                self.write_riding(&mut riding);
                self.ridden = true;
            }
            let env = Envelope {
                to: Endpoint::Agent(next),
                msg: Message::Factors(out.spares.boxed(Factors {
                    header: self.header,
                    from: self.me,
                    to: next,
                    round: FactorRound::Bundle,
                    batch: forward,
                    riding,
                })),
            };
            if self.hold {
                self.held.push(env);
            } else {
                out.push(env);
            }
        } else {
            if !forward.factors.is_empty() {
                // A plan that holds every factor's scope never gets here (see `plan_step`).
                self.refusal = Some(format!(
                    "phase {} step {}: agent {} holds conditional payoffs over other agents, but its plan for \
                     this step sends none: the step's plan left out a member set that holds",
                    self.header.phase, self.header.step, self.me
                ));
            }
            out.spares.give(forward);
        }
        self.try_decide(out);
    }

    /// Whether my strategy can ride with my forward message to `next`: riding is on, my
    /// exploration is drawn, and in every acting lane my best response depends on nothing or
    /// on `next` alone.
    fn may_ride(&self, next: AgentId) -> bool {
        let lanes = self.active.len();
        // A scope is ascending without repeats: all of it `next` means `next` or nothing.
        self.riding
            && self.coins.len() == lanes
            && (self.actions[next as usize] as usize) <= NUM_ACTIONS
            && (0..lanes).all(|l| !self.active[l] || self.strategy_scope[l].as_slice().iter().all(|&a| a == next))
    }

    /// My best response in lane `l` to each action of the agent my strategy rides to (padded
    /// to [`NUM_ACTIONS`] with its first entry, never read for actions that agent lacks).
    fn response_row(&self, l: usize) -> [u8; NUM_ACTIONS] {
        let start = self.strategy_offset[l] as usize;
        let mut row = [self.best[start]; NUM_ACTIONS];
        if self.strategy_scope[l].len == 1 {
            let n = self.actions[self.strategy_scope[l].agents[0] as usize] as usize;
            row[..n].copy_from_slice(&self.best[start..start + n]);
        }
        row
    }

    /// Writes my strategy over the actions of the agent it rides to into `riding`, then every
    /// strategy that rode to me, composed with mine so that it too is a function of that
    /// agent's greedy action.
    fn write_riding(&self, riding: &mut Vec<u8>) {
        let lanes = self.active.len();
        riding.clear();
        riding.push(self.me);
        riding.extend_from_slice(&self.coins);
        for l in 0..lanes {
            riding.extend_from_slice(&if self.active[l] { self.response_row(l) } else { [0; NUM_ACTIONS] });
        }
        let len = riding_record_len(lanes);
        for record in self.ride_in.chunks_exact(len) {
            let start = riding.len();
            riding.extend_from_slice(&record[..1 + lanes]);
            let responses = &record[1 + lanes..];
            for l in 0..lanes {
                let theirs = &responses[l * NUM_ACTIONS..(l + 1) * NUM_ACTIONS];
                if self.active[l] {
                    let mine = self.response_row(l);
                    riding.extend(mine.iter().map(|&x| theirs[x as usize]));
                } else {
                    riding.extend_from_slice(theirs);
                }
            }
            debug_assert_eq!(riding.len() - start, len);
        }
    }

    /// Checks strategies that rode to me: whole records, each of an agent before me in the
    /// order that has not ridden to me yet this step, with valid actions and responses over my
    /// actions. Returns their agents, a bit each.
    fn check_riding(&self, riding: &[u8]) -> Result<u32, String> {
        let lanes = self.active.len();
        let len = riding_record_len(lanes);
        if !riding.len().is_multiple_of(len) {
            return Err(format!("{} bytes, not whole records of {len} for {lanes} lanes", riding.len()));
        }
        let mine = self.actions[self.me as usize];
        let mut agents = 0u32;
        for record in riding.chunks_exact(len) {
            let a = record[0];
            let before = self.pos.get(a as usize).is_some_and(|&p| p < self.pos[self.me as usize]);
            if !before {
                return Err(format!("agent {a} is not an agent before {} in the elimination order", self.me));
            }
            if (agents | self.ride_in_agents) & (1 << a) != 0 {
                return Err(format!("agent {a}'s strategy rode twice"));
            }
            agents |= 1 << a;
            let n = self.actions[a as usize];
            for l in 0..lanes {
                let coin = record[1 + l];
                let fine = if self.active[l] { coin == PENDING || coin < n } else { coin == NO_ACTION };
                let responses = &record[1 + lanes + l * NUM_ACTIONS..][..NUM_ACTIONS];
                if !fine || (self.active[l] && responses[..mine as usize].iter().any(|&r| r >= n)) {
                    return Err(format!("lane {l}: agent {a}'s action {coin} or responses {responses:?} out of range"));
                }
            }
        }
        Ok(agents)
    }

    /// Fixes the actions of the agents whose strategies rode to me from my greedy actions, as
    /// [`Actions::lanes`] carries them: per agent in ascending order, its executed actions,
    /// then its greedy ones.
    fn resolve_riding(&mut self) {
        let lanes = self.active.len();
        let len = riding_record_len(lanes);
        self.carried.clear();
        let mut agents = self.ride_in_agents;
        while agents != 0 {
            let a = agents.trailing_zeros() as AgentId;
            agents &= agents - 1;
            let Some(record) = self.ride_in.chunks_exact(len).find(|r| r[0] == a) else { continue };
            let greedy = |l: usize| {
                if self.active[l] {
                    record[1 + lanes + l * NUM_ACTIONS + self.assignment[l][self.me as usize] as usize]
                } else {
                    NO_ACTION
                }
            };
            self.carried.extend((0..lanes).map(|l| if record[1 + l] == PENDING { greedy(l) } else { record[1 + l] }));
            self.carried.extend((0..lanes).map(greedy));
        }
        self.carried_agents = self.ride_in_agents;
    }

    /// Whether this step's elimination would build more than the bound: per lane, the table over
    /// my actual scope (the agents of the functions I hold there, which in a given context is
    /// a subset of the planned scope) kept for the backward pass, summed over the lanes, and the
    /// largest table over that scope and me, maximised one lane at a time. `Some(why)` if so.
    fn induced_too_large(&self) -> Option<String> {
        let lanes = self.active.len();
        let (mut total, mut largest, mut largest_scope) = (0u64, 0u64, 0u32);
        for l in (0..lanes).filter(|&l| self.active[l]) {
            let mut mask = 1u32 << self.me;
            let sources = std::iter::once(&self.own)
                .chain(self.received_local.iter().flatten())
                .chain(self.received_bundle.iter().flatten());
            for batch in sources.filter(|b| b.lanes() > 0) {
                for h in batch.lane(l) {
                    let scope = h.agents();
                    if scope.contains(&self.me) {
                        mask |= scope.iter().fold(0u32, |m, &a| m | 1 << a);
                    }
                }
            }
            let entries = (0..MAX_AGENTS)
                .filter(|&a| mask & (1 << a) != 0)
                .map(|a| self.actions[a] as u64)
                .fold(1u64, u64::saturating_mul);
            if entries > largest {
                (largest, largest_scope) = (entries, mask & !(1u32 << self.me));
            }
            // What stays for the backward pass: the table over the rest, per lane.
            total = total.saturating_add(entries / self.actions[self.me as usize].max(1) as u64);
        }
        // … and the one lane's table being maximised.
        total = total.saturating_add(largest);
        if total <= self.max_entries {
            return None;
        }
        let scope: Vec<AgentId> = (0..MAX_AGENTS as AgentId).filter(|&a| largest_scope & (1 << a) != 0).collect();
        Some(format!(
            "phase {} step {}: agent {} would eliminate itself over tables of {total} entries in all ({} lanes; the \
             largest, {largest} joint actions, over agents {scope:?} and itself), more than the {} allowed ({} GB). The \
             coordination graph of this step is too dense for exact variable elimination: use max-plus \
             (learning.maximizer = \"max-plus\"), fewer predators, a smaller rules.coordination_radius, or \
             fewer runs or test episodes per phase",
            self.header.phase,
            self.header.step,
            self.me,
            self.active.iter().filter(|&&a| a).count(),
            self.max_entries,
            self.max_entries * 9 / 1_000_000_000
        ))
    }

    /// The refusal of the current step, if its elimination would have exceeded the bound on
    /// table entries: the step is then stopped, and the caller must stop the phase with it.
    pub fn take_refusal(&mut self) -> Option<String> {
        self.refusal.take()
    }

    /// Sets the bound on the table entries of one step (all lanes together; default
    /// [`MAX_ELIMINATION_ENTRIES`]).
    pub fn set_max_entries(&mut self, entries: u64) {
        self.max_entries = entries;
    }

    /// An agent that exchanges nothing, given a batch (`scq solve`; agents condition densely,
    /// see [`Eliminator::use_dense`]): its factors over me alone summed per lane into one table
    /// and its constants into one, in the batch's order, then maximised as
    /// [`Eliminator::eliminate_dense`] does, without building the forward batch that nobody
    /// would get. False (nothing changed) if some lane has a factor over other agents: the
    /// general path then handles it.
    fn eliminate_alone(&mut self) -> bool {
        let me = self.me;
        let n = self.actions[me as usize] as usize;
        if !self.own.factors.iter().all(|h| h.len == 0 || (h.len == 1 && h.scope[0] == me)) {
            return false;
        }
        let mut dense = std::mem::take(&mut self.alone_lanes);
        dense.n = n;
        dense.reset(self.active.len());
        for l in 0..self.active.len() {
            let (table, constant) = dense.lane_mut(l);
            *constant = self.own.constants[l];
            if !self.active[l] {
                continue;
            }
            for h in self.own.lane(l) {
                if h.len == 0 {
                    *constant += self.own.values[h.offset as usize];
                } else {
                    for (t, &v) in table.iter_mut().zip(self.own.table(h, n)) {
                        *t += v;
                    }
                }
            }
        }
        let decided = self.eliminate_dense(&dense);
        self.alone_lanes = dense;
        decided
    }

    /// Per lane, the best of my actions for the lane's table in `dense` (each entry offered as
    /// `0.0 + v`, what a sum over a zeroed table holds, ties broken by the lane's stream as
    /// [`eliminate`] breaks them), worth that plus the lane's constant. False, with a refusal,
    /// if the caller filled another number of lanes than the step has.
    #[inline(always)]
    fn eliminate_dense(&mut self, dense: &DenseLanes) -> bool {
        let lanes = self.active.len();
        let (me, n) = (self.me as usize, dense.n);
        if dense.lanes() != lanes || dense.values.len() != lanes * n {
            self.refusal = Some(format!(
                "phase {} step {}: agent {me} was given payoffs for {} lanes of {n} actions, the step has {lanes} lanes",
                self.header.phase,
                self.header.step,
                dense.lanes(),
            ));
            return false;
        }
        self.strategy_scope.clear();
        self.strategy_offset.clear();
        self.best.clear();
        self.largest_table = self.largest_table.max(n as u64);
        for l in 0..lanes {
            self.strategy_offset.push(self.best.len() as u32);
            self.strategy_scope.push(Scope::default());
            if !self.active[l] {
                self.best.push(0);
                continue;
            }
            // The lane's constant as a sum from zero holds it (a conditioned batch's lane
            // constant is 0.0).
            let constant = 0.0 + dense.constants[l];
            let table = &dense.values[l * n..(l + 1) * n];
            let mut b = BestAction::new();
            match self.ties.of_lane(l) {
                Some(stream) => table.iter().enumerate().for_each(|(a, &v)| b.offer(a as u8, 0.0 + v, stream)),
                None => table.iter().enumerate().for_each(|(a, &v)| b.offer(a as u8, 0.0 + v, &mut LowestAction)),
            }
            self.best.push(b.action);
            self.assignment[l][me] = b.action;
            self.payoff[l] = constant + b.value;
        }
        true
    }

    fn try_decide(&mut self, out: &mut Outbox) {
        if self.state == VeState::Eliminated && self.received_actions.iter().all(|&r| r) {
            self.decide(out);
        }
    }

    fn decide(&mut self, out: &mut Outbox) {
        for l in 0..self.active.len() {
            if self.active[l] {
                let scope = &self.strategy_scope[l];
                let idx = scope.index_of(&self.actions, &self.assignment[l]);
                self.assignment[l][self.me as usize] = self.best[self.strategy_offset[l] as usize + idx];
            }
        }
        self.state = VeState::Decided;
        if self.ride_in_agents != 0 && !self.ridden {
            self.resolve_riding();
        }
        for &to in &self.plan.actions_to {
            let env = Envelope {
                to: Endpoint::Agent(to),
                msg: Message::Assignment(Assignment {
                    header: self.header,
                    from: self.me,
                    to,
                    lanes: out.spares.copy_of(&self.assignment),
                }),
            };
            if self.hold {
                self.held.push(env);
            } else {
                out.push(env);
            }
        }
    }

    /// Handles the backward pass: the action of an agent of my scope.
    pub fn on_assignment(&mut self, m: &Assignment, out: &mut Outbox) -> Result<(), ProtocolError> {
        let from = Endpoint::Agent(m.from);
        let bad = |what: String| ProtocolError::Malformed { from, what };
        let k = self
            .plan
            .actions_from
            .iter()
            .position(|&a| a == m.from)
            .ok_or_else(|| bad(format!("agent {} does not wait for the actions of agent {}", self.me, m.from)))?;
        if !matches!(self.state, VeState::Collecting | VeState::Eliminated) {
            return Err(bad(format!("unexpected action for agent {} ({:?})", self.me, self.state)));
        }
        if m.lanes.len() != self.active.len() {
            return Err(bad(format!("assignment has {} lanes, expected {}", m.lanes.len(), self.active.len())));
        }
        if std::mem::replace(&mut self.received_actions[k], true) {
            return Err(bad("action sent twice in one step".into()));
        }
        let j = m.from as usize;
        let n = self.actions.len();
        for (l, joint) in m.lanes.iter().enumerate() {
            if !self.active[l] {
                continue;
            }
            if joint[j] >= self.actions[j] {
                return Err(bad(format!("lane {l}: action of agent {j} missing or out of range")));
            }
            // Every action the sender knows, which I may pass on (see `Topology::plan`).
            for (a, (&x, known)) in joint.iter().zip(self.assignment[l].iter_mut()).enumerate().take(n) {
                if x != NO_ACTION {
                    if x >= self.actions[a] {
                        return Err(bad(format!("lane {l}: action {x} of agent {a} is out of range")));
                    }
                    *known = x;
                }
            }
        }
        self.try_decide(out);
        Ok(())
    }

    /// Per lane, the actions known here after deciding: this agent's and its scope's.
    pub fn assignment(&self) -> &[[u8; MAX_AGENTS]] {
        &self.assignment
    }

    /// This agent's greedy action in lane `l` ([`NO_ACTION`] for inactive lanes).
    pub fn greedy(&self, l: usize) -> u8 {
        if self.active[l] {
            self.assignment[l][self.me as usize]
        } else {
            NO_ACTION
        }
    }

    /// Per lane, the payoff maximised out here (the constants this agent received and
    /// produced); summed over all agents it is the maximal total payoff. Valid once decided,
    /// until the next start (also after [`Eliminator::finish`]).
    pub fn payoff(&self) -> &[f64] {
        &self.payoff
    }

    /// Marks the step as finished (the caller has read the results).
    pub fn finish(&mut self) {
        self.state = VeState::Idle;
        self.coins.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_phase_too_large_for_exact_elimination_is_refused() {
        // SCQ with 8 predators and a pairwise rule set per agent over every later agent.
        let n = 8u8;
        let scopes: Vec<Vec<Vec<AgentId>>> =
            (0..n).map(|i| (i + 1..n).map(|j| vec![i, j]).chain(std::iter::once(vec![i])).collect()).collect();
        let t = Topology::new(vec![5; n as usize], scopes);
        let order: Vec<AgentId> = (0..n).collect();
        let e = Eliminator::new(0, &t, &order).unwrap();
        assert_eq!(e.plan().table_entries(0, &t.actions), 5u64.pow(8));
        assert!(e.check_size(1).is_ok());
        let err = e.check_size(500).unwrap_err();
        assert!(err.contains("390625") && err.contains("max-plus"), "{err}");
        // The last agent to be eliminated has nobody left: a table over itself only.
        assert!(Eliminator::new(7, &t, &order).unwrap().check_size(1_000_000).is_ok());
    }

    #[test]
    fn the_backward_pass_relays_actions_along_a_chain() {
        // Every pair of 6 agents coordinates: each agent's scope is every later agent, which
        // used to get n(n−1)/2 action messages a step; relayed, agent k hears only k + 1.
        let n = 6u8;
        let scopes: Vec<Vec<Vec<AgentId>>> =
            (0..n).map(|i| (i + 1..n).map(|j| vec![i, j]).chain(std::iter::once(vec![i])).collect()).collect();
        let t = Topology::new(vec![3; n as usize], scopes.clone());
        let order: Vec<AgentId> = (0..n).collect();
        let plans = t.plan(&order).unwrap();
        for (k, p) in plans.iter().enumerate() {
            let k = k as AgentId;
            assert_eq!(p.scope, (k + 1..n).collect::<Vec<_>>());
            assert_eq!(p.actions_to, if k == 0 { vec![] } else { vec![k - 1] }, "agent {k}");
            assert_eq!(p.actions_from, if k + 1 == n { vec![] } else { vec![k + 1] }, "agent {k}");
        }
        // … and the joint action is still the maximiser, on random tables.
        use rand::SeedableRng;
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for _ in 0..20 {
            let factors: Vec<Vec<(Vec<AgentId>, Vec<f64>)>> = scopes
                .iter()
                .map(|own| {
                    own.iter()
                        .map(|s| (s.clone(), (0..3usize.pow(s.len() as u32)).map(|_| rng.random::<f64>()).collect()))
                        .collect()
                })
                .collect();
            let total = |joint: &[u8]| -> f64 {
                factors
                    .iter()
                    .flatten()
                    .map(|(s, table)| table[s.iter().fold(0, |i, &a| i * 3 + joint[a as usize] as usize)])
                    .sum()
            };
            let got = one_step(&t, &factors, MAX_ELIMINATION_ENTRIES).unwrap();
            let best = (0..3usize.pow(n as u32))
                .map(|x| {
                    let joint: Vec<u8> = (0..n).map(|a| (x / 3usize.pow((n - 1 - a) as u32) % 3) as u8).collect();
                    total(&joint)
                })
                .fold(f64::NEG_INFINITY, f64::max);
            assert!((total(&got) - best).abs() < 1e-9, "{got:?}: {} against {best}", total(&got));
        }
    }

    /// The step planner visits only the pairs within the largest reach, grouped by pair; its
    /// plans are those of planning over every member set that can hold, filtered one by one
    /// (as it did before), on random topologies, orders and distances (several steps and two
    /// orders per planner, so that its sets made for one order are remade for the next).
    #[test]
    fn a_step_plan_visits_the_near_pairs_and_plans_as_every_set_filtered() {
        use rand::SeedableRng;
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut kept_fewer = 0;
        for case in 0..300 {
            let n = rng.random_range(2..=MAX_AGENTS);
            let mut scopes: Vec<Vec<Vec<AgentId>>> = vec![Vec::new(); n];
            let mut reach: Vec<Vec<u32>> = vec![Vec::new(); n];
            for k in 0..n {
                scopes[k].push(vec![k as AgentId]);
                reach[k].push(u32::MAX);
                for j in 0..n {
                    if j != k && rng.random_bool(0.3) {
                        scopes[k].push(vec![k.min(j) as AgentId, k.max(j) as AgentId]);
                        reach[k].push(if rng.random_bool(0.2) { u32::MAX } else { rng.random_range(0..6) });
                    }
                }
                if n > 2 && rng.random_bool(0.1) {
                    let (a, b) = ((k + 1) % n, (k + 2) % n);
                    let mut three = vec![k as AgentId, a as AgentId, b as AgentId];
                    three.sort_unstable();
                    scopes[k].push(three);
                    reach[k].push(u32::MAX);
                }
            }
            let t = Topology::with_reach(vec![3; n], scopes, reach).unwrap();
            let mut planner = StepPlanner::new(t.clone());
            for _ in 0..2 {
                let mut order: Vec<AgentId> = (0..n as AgentId).collect();
                for i in (1..n).rev() {
                    order.swap(i, rng.random_range(0..=i));
                }
                let on_the_way = false;
                for _ in 0..3 {
                    let mut d = PairDistances::far();
                    for a in 0..n {
                        for b in a + 1..n {
                            if rng.random_bool(0.7) {
                                let v = rng.random_range(0..9u16);
                                (d.0[a][b], d.0[b][a]) = (v, v);
                            }
                        }
                    }
                    let got = planner.plan_with(&order, Some(&d), on_the_way).to_vec();
                    let mut scratch = PlanScratch::default();
                    scratch.set_order(&order, n);
                    let pos = scratch.pos.clone();
                    let every: Vec<(usize, u32)> = planner
                        .sets
                        .iter()
                        .filter(|(_, _, (a, b, r))| d.pair_within(*a, *b, *r))
                        .map(|&(k, m, _)| (k, positions(&pos, m)))
                        .collect();
                    kept_fewer += usize::from(every.len() < planner.sets.len());
                    t.plan_into(&order, every, Some(on_the_way), &mut scratch);
                    let want = scratch.parts.clone();
                    assert_eq!(got, want, "case {case}, order {order:?}");
                }
            }
        }
        assert!(kept_fewer > 1000, "{kept_fewer} steps left some set out");
    }

    /// One eliminator per agent of `topology`, eliminating in the order 0, 1, …, n−1.
    fn eliminators_in_order(topology: &Topology) -> Vec<Eliminator> {
        let order: Vec<AgentId> = (0..topology.agents() as AgentId).collect();
        (0..order.len()).map(|k| Eliminator::new(k as AgentId, topology, &order).unwrap()).collect()
    }

    /// [`one_step`] with every agent planning the step over the pairs within reach in
    /// `distances` (`None`: the plan made once): the joint action and the messages sent.
    fn one_planned_step(
        topology: &Topology,
        factors: &[Vec<(Vec<AgentId>, Vec<f64>)>],
        distances: Option<&PairDistances>,
    ) -> (Vec<u8>, Vec<Vec<u8>>, usize) {
        let mut elim = eliminators_in_order(topology);
        let mut router = protocol::Router::new();
        for (k, e) in elim.iter_mut().enumerate() {
            if let Some(d) = distances {
                e.plan_step(topology, d, &mut router.outbox);
            }
            let batch = e.local_mut();
            for (scope, table) in &factors[k] {
                batch.push(scope, table);
            }
            batch.end_lane(0.0);
            e.start(Header::new(0, 0, 0), &[true], &mut router.outbox);
            assert_eq!(e.take_refusal(), None);
        }
        let mut messages = 0;
        router
            .run_until_quiet(|env, out| {
                messages += 1;
                let Endpoint::Agent(to) = env.to else { return Err("message to a non-agent".to_string()) };
                let e = &mut elim[to as usize];
                match &mut env.msg {
                    Message::Factors(m) => e.on_factors(m, out).map_err(|e| e.to_string())?,
                    Message::Assignment(m) => e.on_assignment(m, out).map_err(|e| e.to_string())?,
                    _ => return Err("unexpected message".into()),
                }
                e.take_refusal().map_or(Ok(()), Err)
            })
            .unwrap();
        // Every agent's conditional strategy: its best action in each row of its table.
        let strategies = elim.iter().map(|e| e.strategy(0).1.to_vec()).collect();
        (elim.iter().map(|e| e.greedy(0)).collect(), strategies, messages)
    }

    #[test]
    fn a_step_planned_over_its_own_graph_gives_the_same_actions_with_fewer_messages() {
        use rand::SeedableRng;
        let mut rng = ChaCha8Rng::seed_from_u64(23);
        let grid = world::Grid { width: 9, height: 9 };
        const STEPS: usize = 2_000;
        let (mut fewer, mut planned_once, mut per_step) = (0, 0, 0);
        for _ in 0..STEPS {
            // Each agent owns its own table and pairs with some later agents, within a reach.
            let n = rng.random_range(3..=8usize);
            let mut scopes = vec![Vec::new(); n];
            let mut reach = vec![Vec::new(); n];
            for k in 0..n {
                scopes[k].push(vec![k as AgentId]);
                reach[k].push(u32::MAX);
                for j in k + 1..n {
                    if rng.random_bool(0.6) {
                        scopes[k].push(vec![k as AgentId, j as AgentId]);
                        reach[k].push(rng.random_range(1..=4));
                    }
                }
            }
            let topology = Topology::with_reach(vec![3; n], scopes.clone(), reach.clone()).unwrap();
            let cells: Vec<world::Pos> = (0..n)
                .map(|_| world::Pos { x: rng.random_range(0..grid.width), y: rng.random_range(0..grid.height) })
                .collect();
            let offsets: Vec<world::Offset> = cells.iter().map(|&c| grid.offset(cells[0], c)).collect();
            let mut distances = PairDistances::far();
            distances.add_lane_centred(grid, &offsets);
            // The rules of a pair beyond its reach do not hold: no payoff over it; within it,
            // some hold (then payoffs are relayed past agents they do not involve). Tables of
            // tenths, so that equal payoffs summed in another order could differ in the last bit.
            let mut factors: Vec<Vec<(Vec<AgentId>, Vec<f64>)>> = vec![Vec::new(); n];
            for k in 0..n {
                for (s, &r) in scopes[k].iter().zip(&reach[k]) {
                    if s.len() == 1 || (distances.pair_within(s[0], s[1], r) && rng.random_bool(0.6)) {
                        let table = (0..3usize.pow(s.len() as u32)).map(|_| rng.random_range(1..=3) as f64 / 10.0);
                        factors[k].push((s.clone(), table.collect()));
                    }
                }
            }
            let (once, strategies_once, m_once) = one_planned_step(&topology, &factors, None);
            let (step, strategies_step, m_step) = one_planned_step(&topology, &factors, Some(&distances));
            assert_eq!(once, step, "{scopes:?} {reach:?} {cells:?}");
            // The same sums in the same order: the same best action in every row, ties included.
            assert_eq!(strategies_once, strategies_step, "{scopes:?} {reach:?} {cells:?}");
            assert!(m_step <= m_once, "{m_step} messages per step's graph against {m_once}");
            fewer += usize::from(m_step < m_once);
            (planned_once, per_step) = (planned_once + m_once, per_step + m_step);
        }
        assert!(
            fewer > STEPS / 3,
            "fewer messages in only {fewer} of {STEPS} steps ({per_step} against {planned_once})"
        );
    }

    /// Per agent, per lane, the payoff functions it holds (scope and table).
    type LaneFactors = Vec<Vec<Vec<(Vec<AgentId>, Vec<f64>)>>>;

    /// One step of VE over `lanes` lanes (`factors[k][l]`: agent k's functions in lane l; lanes
    /// not `active` have none) with each agent's exploration `coins`, riding on or off. Returns
    /// per agent and lane what reaches the env (its executed action, from its own message or
    /// carried by another) and its greedy action from the backward pass, with how many agents
    /// write to the env and the bytes of strategies that rode.
    #[allow(clippy::type_complexity)]
    fn one_riding_step(
        topology: &Topology,
        factors: &LaneFactors,
        active: &[bool],
        coins: &[Vec<u8>],
        riding: bool,
    ) -> (Vec<Vec<u8>>, Vec<Vec<u8>>, usize, usize) {
        let n = topology.agents();
        let lanes = active.len();
        let mut elim = eliminators_in_order(topology);
        let mut router = protocol::Router::new();
        for (k, e) in elim.iter_mut().enumerate() {
            e.set_riding(riding);
            e.set_coins(coins[k].iter().copied());
            let batch = e.local_mut();
            for (l, &on) in active.iter().enumerate() {
                for (scope, table) in factors[k].get(l).filter(|_| on).into_iter().flatten() {
                    batch.push(scope, table);
                }
                batch.end_lane(0.0);
            }
            e.start(Header::new(0, 0, 0), active, &mut router.outbox);
        }
        let mut rode = 0;
        router
            .run_until_quiet(|env, out| {
                let Endpoint::Agent(to) = env.to else { return Err("message to a non-agent".to_string()) };
                let e = &mut elim[to as usize];
                match &mut env.msg {
                    Message::Factors(m) => {
                        rode += m.riding.len();
                        e.on_factors(m, out).map_err(|e| e.to_string())?
                    }
                    Message::Assignment(m) => e.on_assignment(m, out).map_err(|e| e.to_string())?,
                    _ => return Err("unexpected message".into()),
                }
                Ok(())
            })
            .unwrap();
        // Not reported (neither an action, nor NO_ACTION, nor PENDING).
        const UNSEEN: u8 = 200;
        let mut executed = vec![vec![UNSEEN; lanes]; n];
        let mut writers = 0;
        for (k, e) in elim.iter().enumerate() {
            assert_eq!(e.state(), VeState::Decided, "agent {k}");
            if e.ridden() {
                continue;
            }
            writers += 1;
            for l in 0..lanes {
                executed[k][l] = if coins[k][l] == PENDING { e.greedy(l) } else { coins[k][l] };
            }
            let (carries, carried) = e.carried();
            let mut parts = carried.chunks_exact(2 * lanes);
            for a in (0..n).filter(|&a| carries & (1 << a) != 0) {
                let part = parts.next().expect("an array pair per carried agent");
                assert!(executed[a].iter().all(|&x| x == UNSEEN), "agent {a} reported twice");
                executed[a].copy_from_slice(&part[..lanes]);
                assert_eq!(&part[lanes..], (0..lanes).map(|l| elim[a].greedy(l)).collect::<Vec<_>>(), "agent {a}");
            }
            assert!(parts.next().is_none());
        }
        let greedy = elim.iter().map(|e| (0..lanes).map(|l| e.greedy(l)).collect()).collect();
        (executed, greedy, writers, rode)
    }

    #[test]
    fn strategies_riding_with_the_forward_pass_give_every_agent_its_action_once() {
        use rand::SeedableRng;
        let mut rng = ChaCha8Rng::seed_from_u64(41);
        let (mut fewer, mut chained) = (0, 0);
        const STEPS: usize = 1_000;
        for _ in 0..STEPS {
            // Random pairs over 2–7 agents of 2–5 actions, three lanes, the middle one idle at times.
            let n = rng.random_range(2..=7usize);
            let actions: Vec<u8> = (0..n).map(|_| rng.random_range(2..=5)).collect();
            let mut scopes = vec![Vec::new(); n];
            for (k, mine) in scopes.iter_mut().enumerate() {
                mine.push(vec![k as AgentId]);
                for j in k + 1..n {
                    if rng.random_bool(0.4) {
                        mine.push(vec![k as AgentId, j as AgentId]);
                    }
                }
            }
            let topology = Topology::new(actions.clone(), scopes.clone());
            let lanes = 3;
            let active = [true, rng.random_bool(0.7), true];
            let mut factors: LaneFactors = vec![vec![Vec::new(); lanes]; n];
            for k in 0..n {
                for lane in factors[k].iter_mut() {
                    for s in scopes[k].iter() {
                        if s.len() == 1 || rng.random_bool(0.7) {
                            let len: usize = s.iter().map(|&a| actions[a as usize] as usize).product();
                            lane.push((s.clone(), (0..len).map(|_| rng.random_range(0..4) as f64 / 4.0).collect()));
                        }
                    }
                }
            }
            let coins: Vec<Vec<u8>> = (0..n)
                .map(|k| {
                    (0..lanes)
                        .map(|l| match (active[l], rng.random_bool(0.3)) {
                            (false, _) => NO_ACTION,
                            (true, true) => rng.random_range(0..actions[k]),
                            (true, false) => PENDING,
                        })
                        .collect()
                })
                .collect();
            let (off, greedy_off, writers_off, rode_off) = one_riding_step(&topology, &factors, &active, &coins, false);
            let (on, greedy_on, writers_on, rode_on) = one_riding_step(&topology, &factors, &active, &coins, true);
            assert_eq!(writers_off, n);
            assert_eq!(rode_off, 0);
            assert_eq!(greedy_on, greedy_off, "{scopes:?}");
            assert_eq!(on, off, "{scopes:?} {coins:?}");
            assert!(on.iter().flatten().all(|&x| x < 5 || x == NO_ACTION), "{on:?}");
            fewer += usize::from(writers_on < n);
            // A strategy composed on its way: more than one record in some forward message.
            chained += usize::from(rode_on > (n - writers_on) * riding_record_len(lanes));
        }
        assert!(fewer > STEPS / 2, "riding saved messages in only {fewer} of {STEPS} steps");
        assert!(chained > STEPS / 10, "strategies rode on composed in only {chained} of {STEPS} steps");
    }

    #[test]
    fn malformed_riding_strategies_are_refused() {
        // Agents 0 → 1 over a pair: agent 1 gets agent 0's payoffs with a riding strategy.
        let topology = Topology::new(vec![5, 5], vec![vec![vec![0], vec![0, 1]], vec![vec![1]]]);
        let order = [0, 1];
        let send_as = |riding: Vec<u8>, round: FactorRound| -> Result<(), String> {
            let mut e0 = Eliminator::new(0, &topology, &order).unwrap();
            let mut e1 = Eliminator::new(1, &topology, &order).unwrap();
            let mut out = Outbox::new();
            e0.set_riding(true);
            e0.set_coins([PENDING]);
            let b = e0.local_mut();
            b.push(&[0, 1], &[1.0; 25]);
            b.end_lane(0.0);
            e0.start(Header::new(0, 0, 0), &[true], &mut out);
            assert!(e0.ridden());
            let b = e1.local_mut();
            b.push(&[1], &[0.0; 5]);
            b.end_lane(0.0);
            e1.start(Header::new(0, 0, 0), &[true], &mut out);
            let Some(Message::Factors(mut f)) = out.drain().map(|e| e.msg).find(|m| matches!(m, Message::Factors(_)))
            else {
                panic!("no payoffs sent")
            };
            assert_eq!(f.riding.len(), riding_record_len(1));
            (f.riding, f.round) = (riding, round);
            e1.on_factors(&mut f, &mut out).map_err(|e| e.to_string())
        };
        let send = |riding| send_as(riding, FactorRound::Bundle);
        let local = send_as(vec![0, PENDING, 0, 1, 2, 3, 4], FactorRound::Local);
        assert!(local.as_ref().is_err_and(|e| e.contains("riding with local payoffs")), "{local:?}");
        assert_eq!(send(vec![0, PENDING, 0, 1, 2, 3, 4]), Ok(()));
        assert_eq!(send(vec![]), Ok(()));
        for (riding, why) in [
            (vec![0, PENDING, 0, 1, 2, 3], "not whole records"),
            (vec![1, PENDING, 0, 1, 2, 3, 4], "not an agent before 1"),
            (vec![7, PENDING, 0, 1, 2, 3, 4], "not an agent before 1"),
            (vec![0, 5, 0, 1, 2, 3, 4], "out of range"),
            (vec![0, PENDING, 0, 1, 9, 3, 4], "out of range"),
            (vec![0, PENDING, 0, 1, 2, 3, 4, 0, PENDING, 0, 1, 2, 3, 4], "rode twice"),
        ] {
            let err = send(riding.clone()).expect_err(why);
            assert!(err.contains(why), "{riding:?}: {err}");
        }
    }

    /// Runs one step of VE over `factors` (per agent: the functions it holds) with the plan of
    /// `topology` and a bound of `max_entries`: the joint action, or the first refusal.
    fn one_step(
        topology: &Topology,
        factors: &[Vec<(Vec<AgentId>, Vec<f64>)>],
        max_entries: u64,
    ) -> Result<Vec<u8>, String> {
        let mut elim = eliminators_in_order(topology);
        let mut router = protocol::Router::new();
        for (k, e) in elim.iter_mut().enumerate() {
            e.set_max_entries(max_entries);
            let batch = e.local_mut();
            for (scope, table) in &factors[k] {
                batch.push(scope, table);
            }
            batch.end_lane(0.0);
            e.start(Header::new(0, 0, 0), &[true], &mut router.outbox);
            if let Some(why) = e.take_refusal() {
                return Err(why);
            }
        }
        router.run_until_quiet(|env, out| {
            let Endpoint::Agent(to) = env.to else { return Err("message to a non-agent".to_string()) };
            let e = &mut elim[to as usize];
            match &mut env.msg {
                Message::Factors(m) => e.on_factors(m, out).map_err(|e| e.to_string())?,
                Message::Assignment(m) => e.on_assignment(m, out).map_err(|e| e.to_string())?,
                _ => return Err("unexpected message".into()),
            }
            e.take_refusal().map_or(Ok(()), Err)
        })?;
        Ok(elim.iter().map(|e| e.greedy(0)).collect())
    }

    #[test]
    fn a_step_is_refused_by_its_actual_tables_not_by_the_plan() {
        // Every pair may coordinate (agent 0's planned scope is {1, 2}: 125 entries), but a
        // step in which only 0 and 1 do builds 25; with a bound of 30 that step runs and is exact.
        let t = Topology::new(vec![5; 3], vec![vec![vec![0, 1], vec![0, 2]], vec![vec![1, 2]], vec![]]);
        assert_eq!(Eliminator::new(0, &t, &[0, 1, 2]).unwrap().plan().table_entries(0, &t.actions), 125);
        let pair = |best: usize| -> Vec<f64> { (0..25).map(|e| if e == best { 1.0 } else { 0.0 }).collect() };
        let sparse = vec![vec![(vec![0, 1], pair(3 * 5 + 4))], vec![], vec![(vec![2], vec![0.0, 0.0, 2.0, 0.0, 0.0])]];
        assert_eq!(one_step(&t, &sparse, 30), Ok(vec![3, 4, 2]));
        // A step in which 0 coordinates with both: 125 entries, refused with what and where.
        let dense = vec![vec![(vec![0, 1], pair(0)), (vec![0, 2], pair(1))], vec![], vec![]];
        let err = one_step(&t, &dense, 30).unwrap_err();
        assert!(
            err.contains("agent 0") && err.contains("125") && err.contains("[1, 2]") && err.contains("max-plus"),
            "{err}"
        );
        assert_eq!(one_step(&t, &dense, 150), Ok(vec![0, 0, 1]));
    }

    /// An agent alone with rules over itself and constants: conditioning densely and starting
    /// from one table a lane gives the bits of conditioning into a batch and eliminating it
    /// (payoff and action, with random ties), on random rule sets with incomplete groups,
    /// constants and −0.0, some lanes idle; without constants the payoff is Q_i(s', a*) as
    /// the rule walk sums it. Lanes that do not fit the step are refused.
    #[test]
    fn a_lone_agents_dense_step_gives_the_bits_of_its_batch() -> Result<(), String> {
        use crate::rules::{CompiledRules, ConditionScratch, RuleSet, ValueRule};
        use rand::SeedableRng;
        use world::{Feature, View};
        let grid = world::Grid { width: 5, height: 5 };
        let topology = Topology::new(vec![5, 5], vec![vec![vec![0]], vec![vec![1]]]);
        let mut rng = ChaCha8Rng::seed_from_u64(53);
        let (mut compared, mut ties) = (0, 0);
        for case in 0..200 {
            let constants = case % 2 == 0;
            let rules: Vec<ValueRule> = (0..rng.random_range(1..40))
                .map(|_| {
                    let mut state = vec![];
                    if rng.random_bool(0.7) {
                        state.push((Feature::Prey, rng.random_range(0..4u16)));
                    }
                    if rng.random_bool(0.5) {
                        state.push((Feature::Predator(1), rng.random_range(0..4u16)));
                    }
                    let actions =
                        if constants && rng.random_bool(0.2) { vec![] } else { vec![(0, rng.random_range(0..5u8))] };
                    // Few distinct values, so that ties happen; −0.0 among them.
                    let value = [-0.0, 0.0, 1.5, -2.25, 0.125][rng.random_range(0..5usize)];
                    ValueRule { state, actions, value }
                })
                .collect();
            let c =
                CompiledRules::compile(0, &RuleSet { rules }, &[5, 5], &View::full(grid)).map_err(|e| e.to_string())?;
            assert!(c.over_owner_only());
            let values: Vec<f64> = c.initial.iter().map(|&v| if rng.random_bool(0.5) { v } else { v + 0.5 }).collect();
            let lanes = 6;
            let active: Vec<bool> = (0..lanes).map(|_| rng.random_bool(0.8)).collect();
            let mut buckets = vec![vec![0u32; c.patterns()]; lanes];
            for b in &mut buckets {
                let mut f = [world::NO_VALUE; world::FEATURE_SLOTS];
                f[0] = rng.random_range(0..4);
                f[2] = rng.random_range(0..4);
                c.matching(&f, b);
            }
            let streams =
                |seed: u64| (0..lanes as u64).map(|l| ChaCha8Rng::seed_from_u64(seed + l)).collect::<Vec<_>>();
            let mut out = Outbox::default();
            let header = Header::new(1, 0, 0);
            // Through a batch.
            let mut batch_way = Eliminator::new(0, &topology, &[0, 1])?;
            batch_way.set_tie_streams(streams(case));
            let mut local = batch_way.take_local();
            let mut scratch = ConditionScratch::default();
            for l in 0..lanes {
                if active[l] {
                    c.condition_into(&buckets[l], &values, &mut local, &mut scratch);
                }
                local.end_lane(0.0);
            }
            batch_way.put_local(local);
            batch_way.start(header, &active, &mut out);
            // Densely.
            let mut dense_way = Eliminator::new(0, &topology, &[0, 1])?;
            dense_way.set_tie_streams(streams(case));
            assert!(dense_way.use_dense());
            let mut dense = DenseLanes::new(5);
            dense.reset(lanes);
            for l in 0..lanes {
                let (table, constant) = dense.lane_mut(l);
                if active[l] {
                    *constant = c.condition_alone(&buckets[l], &values, table);
                }
            }
            dense_way.start_dense(header, &active, &dense, &mut out);
            assert_eq!(batch_way.state(), VeState::Decided);
            assert_eq!(dense_way.state(), VeState::Decided);
            for l in 0..lanes {
                assert_eq!(dense_way.greedy(l), batch_way.greedy(l), "case {case} lane {l}");
                let (p, q) = (dense_way.payoff()[l], batch_way.payoff()[l]);
                assert_eq!(p.to_bits(), q.to_bits(), "case {case} lane {l}: {p} against {q}");
                if active[l] {
                    compared += 1;
                    let table = &dense.values[l * 5..(l + 1) * 5];
                    ties += usize::from(table.iter().filter(|&&v| v == p - (0.0 + dense.constants[l])).count() > 1);
                }
                if active[l] && !constants {
                    let mut q_next = 0.0;
                    c.for_each_active_with(&buckets[l], &batch_way.assignment()[l], 0, |r, s| {
                        q_next += values[r] / s.len as f64
                    });
                    assert_eq!(q_next.to_bits(), p.to_bits(), "case {case} lane {l}: Q(s', a*) {q_next} against {p}");
                }
            }
            assert!(out.is_empty(), "an agent alone sends nothing");
        }
        assert!(compared > 500 && ties > 50, "{compared} lanes compared, {ties} with ties");
        // Lanes that do not fit the step are refused, not read.
        let mut e = Eliminator::new(0, &topology, &[0, 1])?;
        assert!(e.use_dense());
        let mut out = Outbox::default();
        e.start_dense(Header::new(1, 0, 3), &[true, true], &DenseLanes::new(5), &mut out);
        let why = e.take_refusal().ok_or("no refusal")?;
        assert!(why.contains("payoffs for 0 lanes") && why.contains("the step has 2 lanes"), "{why}");
        assert_ne!(e.state(), VeState::Decided);
        Ok(())
    }
}
