//! Max-plus (payoff propagation; Kok & Vlassis, JMLR 2006) as a message-driven state machine
//! per agent, on a pairwise coordination graph: an approximate maximiser whose messages are one
//! value per action of the receiver and lane, however densely the agents coordinate. It serves
//! `scq solve --maximizer max-plus` (one lane) and training with `learning.maximizer =
//! max-plus` (every lane of a step at once), in one process and across processes alike.
//!
//! For agent `i` with local payoff `f_i` and pairwise payoffs `f_ij` towards its neighbours
//! `Γ(i)`, one iteration sends every neighbour `j`
//!
//! `μ_ij(a_j) = max_{a_i} [ f_i(a_i) + f_ij(a_i, a_j) + Σ_{k ∈ Γ(i)∖{j}} μ_ki(a_i) ] − c_ij`
//!
//! with `c_ij` the mean of the message (normalisation, so values stay bounded on cycles), all
//! agents in lockstep on the previous iteration's messages (deterministic). After iteration `t`,
//! `a_i^t = argmax g_i` with `g_i(a_i) = f_i(a_i) + Σ_j μ_ji(a_i)` (ties as VE breaks them).
//! On a tree the joint action is optimal once the messages have crossed it.
//!
//! The graph is the static one of the rules' member sets (the [`Topology`]), made
//! context-specific per step: in a lane where no rule of a pair holds, its shared table is zero
//! and its messages are zero (what they would be, a normalised constant, without the rounding),
//! and a pair whose table is zero in every lane of the step exchanges no messages at all — both
//! ends know it from the table.
//!
//! **Decoding.** Independent argmaxes can mismatch where the optimum is tied (common when
//! learning starts: every rule holds the same value), so after the last iteration the agents
//! also decode one joint action along a BFS spanning tree of the graph: a root takes its best
//! action on its messages, every other agent its best action given its parent's (the pairwise
//! table at the parent's action, instead of the parent's message) and sends it on to its
//! children. On a tree whose messages have converged this is an optimum, ties or not.
//!
//! **Anytime** without a global payoff per iteration: after the last iteration every agent
//! sends its actions of all iterations and its decoded action to the owners of the payoff functions it is in; each
//! agent evaluates the functions it owns at every iteration's joint action and sends those
//! payoffs to agent 0, which sums them, picks per lane the best iteration (the earliest of
//! equals) and tells everyone, who then play their action of that iteration.
//!
//! Each agent holds only its own rules: the owner of a function over two agents shares its
//! conditioned table with the other one, never its rules.

use protocol::{Endpoint, FactorBatch, Header, MaxPlusBody, MaxPlusMsg, Message, Outbox, ProtocolError, NO_ACTION};
use rand_chacha::ChaCha8Rng;
use world::AgentId;

use crate::ve::{BestAction, LowestAction, TieBreak, TieStreams, Topology};

/// The most iterations of one decision (each agent keeps its action of every iteration).
pub const MAX_ITERATIONS: u32 = 100_000;

/// Per pair of agents, the smallest toroidal Manhattan distance between them over the lanes of
/// a step: with the reach of every member set (see [`Topology::reach`]) it says which pairs
/// can have a rule that holds in some lane, so that only those exchange tables and histories.
/// Every agent computes the same from its own observations (which place every predator).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct PairDistances(pub [[u16; world::MAX_AGENTS]; world::MAX_AGENTS]);

impl PairDistances {
    /// Everyone infinitely far apart (before the lanes are added).
    pub fn far() -> PairDistances {
        PairDistances([[u16::MAX; world::MAX_AGENTS]; world::MAX_AGENTS])
    }

    /// Everyone on one cell: every pair within any reach (when nothing is known).
    pub fn near() -> PairDistances {
        PairDistances([[0; world::MAX_AGENTS]; world::MAX_AGENTS])
    }

    /// Adds one lane: the agents' offsets from one observer (`offsets[a]`, the observer's own
    /// being zero) on `grid`.
    pub fn add_lane(&mut self, grid: world::Grid, offsets: &[world::Offset]) {
        for (a, &oa) in offsets.iter().enumerate() {
            for (b, &ob) in offsets.iter().enumerate().skip(a + 1) {
                self.add_pair(grid, (a, oa), (b, ob));
            }
        }
    }

    /// [`PairDistances::add_lane`] for offsets that are centred, as a validated observation's
    /// are: each axis of a pair's difference is at most a lap away, so its toroidal length is
    /// `min(|d|, n − |d|)`, without the division re-centring takes. A step's elimination plan
    /// reads every pair, in every agent, every step.
    pub fn add_lane_centred(&mut self, grid: world::Grid, offsets: &[world::Offset]) {
        debug_assert!(offsets.iter().all(|&o| grid.is_offset(o)));
        self.add_lane_within_a_lap(grid, offsets.iter().map(|o| (o.dx as i32, o.dy as i32)));
    }

    /// Adds one lane from points whose pairwise differences are within a lap on each axis (the
    /// cells on the grid, or centred offsets from one observer): an axis's toroidal length is
    /// then `min(|d|, n − |d|)`.
    #[inline]
    fn add_lane_within_a_lap(&mut self, grid: world::Grid, points: impl ExactSizeIterator<Item = (i32, i32)>) {
        let (w, h) = (grid.width as u32, grid.height as u32);
        let mut xy = [(0i32, 0i32); world::MAX_AGENTS];
        let n = points.len().min(world::MAX_AGENTS);
        for (slot, p) in xy.iter_mut().zip(points) {
            *slot = p;
        }
        for a in 0..n {
            let (xa, ya) = xy[a];
            for b in a + 1..n {
                let (xb, yb) = xy[b];
                let dx = (xa - xb).unsigned_abs();
                let dy = (ya - yb).unsigned_abs();
                let d = (dx.min(w - dx) + dy.min(h - dy)).min(u16::MAX as u32) as u16;
                let row = &mut self.0[a];
                if d < row[b] {
                    row[b] = d;
                    self.0[b][a] = d;
                }
            }
        }
    }

    /// Adds one lane for the pairs of the observer `me` only (`offsets[me]` is zero, and every
    /// offset is centred, as a validated observation's are): the distances an agent reads when
    /// every pair it looks up has it as a member — O(n) a lane instead of
    /// [`PairDistances::add_lane`]'s O(n²), which with 16 predators was a seventh of a step's
    /// work. The pairs it writes get exactly `add_lane`'s values: a centred offset from the
    /// observer needs no re-centring, its length is the distance (which with 16 predators
    /// saves most of this loop's work).
    pub fn add_lane_of(&mut self, grid: world::Grid, me: AgentId, offsets: &[world::Offset]) {
        let a = me as usize;
        debug_assert!(offsets[a] == world::Offset::default() && offsets.iter().all(|&o| grid.is_offset(o)));
        // My row in one straight pass, which the compiler vectorises (a length capped at
        // u16::MAX as `keep` caps it; my own entry stays as it is), then my column.
        let n = offsets.len().min(world::MAX_AGENTS);
        let own = self.0[a][a];
        let row = &mut self.0[a];
        for (r, o) in row[..n].iter_mut().zip(&offsets[..n]) {
            *r = (*r).min(o.dx.unsigned_abs().saturating_add(o.dy.unsigned_abs()));
        }
        row[a] = own;
        for b in 0..n {
            self.0[b][a] = self.0[a][b];
        }
    }

    /// Adds one lane from the agents' cells (`cells[a]`: agent a's), as the env-server sees
    /// them: the same distances [`PairDistances::add_lane_centred`] reads off one agent's
    /// offsets to the others.
    pub fn add_lane_cells(&mut self, grid: world::Grid, cells: &[world::Pos]) {
        debug_assert!(cells.iter().all(|p| p.x < grid.width && p.y < grid.height));
        self.add_lane_within_a_lap(grid, cells.iter().map(|p| (p.x as i32, p.y as i32)));
    }

    /// [`PairDistances::add_lane_cells`] for the pairs a < b only, in row a (the entries below
    /// the diagonal are left as they are): what a step's planner reads. Without the mirrored
    /// store the loop over b is straight-line arithmetic the compiler can vectorise, where the
    /// full matrix took a step of 16 predators about 4,000 instructions.
    pub fn add_lane_cells_above(&mut self, grid: world::Grid, cells: &[world::Pos]) {
        debug_assert!(cells.iter().all(|p| p.x < grid.width && p.y < grid.height));
        // Grids are at most 64 a side, so cells and distances fit 16 bits, in which the
        // machine's vector instructions take minima.
        debug_assert!(grid.width <= i16::MAX as u16 / 2 && grid.height <= i16::MAX as u16 / 2);
        let (w, h) = (grid.width as i16, grid.height as i16);
        let n = cells.len().min(world::MAX_AGENTS);
        let (mut xs, mut ys) = ([0i16; world::MAX_AGENTS], [0i16; world::MAX_AGENTS]);
        for (k, p) in cells[..n].iter().enumerate() {
            (xs[k], ys[k]) = (p.x as i16, p.y as i16);
        }
        for a in 0..n {
            let (xa, ya) = (xs[a], ys[a]);
            let row = &mut self.0[a];
            for ((d, &xb), &yb) in row[a + 1..n].iter_mut().zip(&xs[a + 1..n]).zip(&ys[a + 1..n]) {
                let (dx, dy) = (xa.max(xb) - xa.min(xb), ya.max(yb) - ya.min(yb));
                *d = (*d).min((dx.min(w - dx) + dy.min(h - dy)) as u16);
            }
        }
    }

    /// Keeps the lesser of the pair's distance so far and its distance in this lane.
    #[inline]
    fn add_pair(&mut self, grid: world::Grid, (a, oa): (usize, world::Offset), (b, ob): (usize, world::Offset)) {
        self.keep(a, b, world::Grid::manhattan(grid.sub(ob, oa)));
    }

    /// Keeps the lesser of pair (a, b)'s distance so far and `d`, both ways.
    #[inline]
    fn keep(&mut self, a: usize, b: usize, d: u32) {
        let m = self.0[a][b].min(d.min(u16::MAX as u32) as u16);
        self.0[a][b] = m;
        self.0[b][a] = m;
    }

    /// Whether a member set with `reach` can hold in some lane.
    fn within(d: Option<&PairDistances>, scope: &[AgentId], reach: u32) -> bool {
        match (d, scope) {
            (Some(d), &[a, b]) => d.pair_within(a, b, reach),
            _ => true,
        }
    }

    /// Whether agents `a` and `b` are within `reach` of each other in some lane.
    pub fn pair_within(&self, a: AgentId, b: AgentId, reach: u32) -> bool {
        reach == u32::MAX || u32::from(self.0[a as usize][b as usize]) <= reach
    }
}

/// The iterations max-plus needs in one step, per agent, counted once for all agents by the
/// env-server from the cells of every acting lane (it sends each agent its count with its
/// observations; see [`protocol::Observations::max_plus_iterations`]).
///
/// In lockstep on a tree, a message from `i` to `j` depends only on the part of the tree
/// behind `i`, and is fixed from the iteration after the messages into `i` are: on a tree of
/// diameter D (in edges) every message, hence every action, is the same from iteration D on,
/// bit for bit (the same operations on the same values). Later iterations repeat iteration D,
/// so the anytime choice, which takes the earliest of equal payoffs, never picks one of them,
/// and the decoded action reads the same messages. A step's graph in a lane is within the pairs
/// inside their rules' reach there, so a component of those that is a tree of diameter D
/// needs at most D iterations; one with a cycle needs them all. Agents that exchange messages
/// in some lane must iterate alike: each agent gets the largest need of the agents it is
/// connected to over all the step's lanes. A step of lanes that are all forests of short
/// trees — two predators, or predators spread over several prey — then takes one to a few
/// iterations instead of `learning.max_plus_iterations`, with the same results.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct IterationCounter {
    agents: usize,
    iterations: u32,
    /// Per agent a, the agents b > a with a function over both (a bit each): the pairs.
    pairs_above: [u32; world::MAX_AGENTS],
    /// For a pair a < b, the largest reach of its functions in `reach[a][b]` (the pair is an
    /// edge in a lane if any of them can hold there), capped at `i16::MAX`, which is above
    /// any distance on a grid (an unbounded reach: anywhere).
    reach: Box<[[i16; world::MAX_AGENTS]; world::MAX_AGENTS]>,
    /// Per agent, its need so far (largest over the lanes added), and the union of the
    /// lanes' edges.
    need: [u32; world::MAX_AGENTS],
    joined: [u32; world::MAX_AGENTS],
    counts: Vec<u32>,
}

impl IterationCounter {
    /// A counter for the agents of `topology`, `iterations` being the most a decision runs.
    pub fn new(topology: &Topology, iterations: u32) -> IterationCounter {
        let mut pairs_above = [0u32; world::MAX_AGENTS];
        let mut reach = Box::new([[0i16; world::MAX_AGENTS]; world::MAX_AGENTS]);
        for (k, scopes) in topology.scopes.iter().enumerate() {
            for (i, scope) in scopes.iter().enumerate() {
                if let &[a, b] = scope.as_slice() {
                    let (a, b) = (a.min(b) as usize, a.max(b) as usize);
                    if a == b || b >= world::MAX_AGENTS {
                        continue;
                    }
                    let r = topology.reach_of(k, i).min(i16::MAX as u32) as i16;
                    reach[a][b] = if pairs_above[a] >> b & 1 != 0 { reach[a][b].max(r) } else { r };
                    pairs_above[a] |= 1 << b;
                }
            }
        }
        let agents = topology.agents().min(world::MAX_AGENTS);
        IterationCounter {
            agents,
            iterations: iterations.max(1),
            pairs_above,
            reach,
            need: [1; world::MAX_AGENTS],
            joined: [0; world::MAX_AGENTS],
            counts: vec![0; agents],
        }
    }

    /// Starts a step: no lane added yet.
    pub fn clear_lanes(&mut self) {
        self.need = [1; world::MAX_AGENTS];
        self.joined = [0; world::MAX_AGENTS];
    }

    /// Adds one acting lane: the agents' cells (`cells[a]`: agent a's) on `grid`.
    pub fn add_lane_cells(&mut self, grid: world::Grid, cells: &[world::Pos]) {
        let n = self.agents.min(cells.len());
        // Grids are at most 64 a side, so cells and distances fit 16 bits, in which the
        // machine's vector instructions take minima and compares.
        debug_assert!(grid.width <= i16::MAX as u16 / 2 && grid.height <= i16::MAX as u16 / 2);
        let (w, h) = (grid.width as i16, grid.height as i16);
        let (mut xs, mut ys) = ([0i16; world::MAX_AGENTS], [0i16; world::MAX_AGENTS]);
        for (k, p) in cells[..n].iter().enumerate() {
            (xs[k], ys[k]) = (p.x as i16, p.y as i16);
        }
        let mut adjacent = [0u32; world::MAX_AGENTS];
        let present = if n >= 32 { u32::MAX } else { (1u32 << n) - 1 };
        for a in 0..n {
            // Every other agent's distance in one pass of fixed length, which the compiler
            // vectorises (what `PairDistances::pair_within` decides from the same lane: cells
            // are within a lap of each other on each axis, as in `PairDistances::add_lane_cells`,
            // and an unbounded reach is above any distance), then only the pairs kept.
            let (xa, ya, reach) = (xs[a], ys[a], &self.reach[a]);
            let mut within_each = [false; world::MAX_AGENTS];
            for (((within, &xb), &yb), &r) in within_each.iter_mut().zip(&xs).zip(&ys).zip(reach) {
                let (dx, dy) = (xa.max(xb) - xa.min(xb), ya.max(yb) - ya.min(yb));
                *within = dx.min(w - dx) + dy.min(h - dy) <= r;
            }
            let within = within_each.iter().enumerate().fold(0u32, |m, (b, &i)| m | u32::from(i) << b);
            let mut edges = within & self.pairs_above[a] & present;
            adjacent[a] |= edges;
            while edges != 0 {
                adjacent[edges.trailing_zeros() as usize] |= 1 << a;
                edges &= edges - 1;
            }
        }
        let mut seen = 0u32;
        for a in 0..n {
            if seen >> a & 1 != 0 {
                continue;
            }
            let component = reachable(&adjacent, 1 << a);
            seen |= component;
            let size = component.count_ones();
            let edges: u32 = bits(component).map(|x| (adjacent[x] & component).count_ones()).sum::<u32>() / 2;
            let need = if size == 1 {
                1
            } else if edges == size - 1 {
                // A tree: its diameter is the eccentricity of a node farthest from any node.
                let (far, _) = eccentricity(&adjacent, a);
                eccentricity(&adjacent, far).1.min(self.iterations)
            } else {
                self.iterations
            };
            for x in bits(component) {
                self.need[x] = self.need[x].max(need);
                self.joined[x] |= adjacent[x];
            }
        }
    }

    /// Every agent's iterations for the step of the lanes added: the largest need among the
    /// agents it is connected to in some lane (1 for an agent alone in every lane).
    pub fn counts(&mut self) -> &[u32] {
        let mut seen = 0u32;
        for a in 0..self.agents {
            if seen >> a & 1 != 0 {
                continue;
            }
            let group = reachable(&self.joined, 1 << a);
            seen |= group;
            let need = bits(group).map(|x| self.need[x]).max().unwrap_or(1);
            for x in bits(group) {
                self.counts[x] = need;
            }
        }
        &self.counts
    }
}

/// The agents of a bit mask, ascending.
pub(crate) fn bits(mut m: u32) -> impl Iterator<Item = usize> {
    std::iter::from_fn(move || {
        (m != 0).then(|| {
            let x = m.trailing_zeros() as usize;
            m &= m - 1;
            x
        })
    })
}

/// The agents connected to `from` (a mask) through `adjacent`, `from` included.
fn reachable(adjacent: &[u32; world::MAX_AGENTS], from: u32) -> u32 {
    let (mut all, mut frontier) = (from, from);
    while frontier != 0 {
        let next = bits(frontier).fold(0, |m, x| m | adjacent[x]) & !all;
        all |= next;
        frontier = next;
    }
    all
}

/// The lowest of the agents farthest from `a` (in edges) through `adjacent`, and that distance.
fn eccentricity(adjacent: &[u32; world::MAX_AGENTS], a: usize) -> (usize, u32) {
    let (mut all, mut frontier, mut depth) = (1u32 << a, 1u32 << a, 0);
    let mut last = frontier;
    loop {
        let next = bits(frontier).fold(0, |m, x| m | adjacent[x]) & !all;
        if next == 0 {
            return (last.trailing_zeros() as usize, depth);
        }
        all |= next;
        frontier = next;
        last = next;
        depth += 1;
    }
}

/// A conditioned payoff function: a table over ascending agents (row-major, first agent
/// slowest; the empty scope is a constant).
#[derive(Clone, Debug, PartialEq)]
pub struct Factor {
    /// The agents, ascending.
    pub scope: Vec<AgentId>,
    /// The table.
    pub table: Vec<f64>,
}

/// Where an agent stands in the current step.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Stage {
    /// No step in progress.
    Idle,
    /// Waiting for the tables shared with it.
    Shares,
    /// Waiting for the messages of this iteration.
    Iterate(u32),
    /// Waiting for the parent's decoded action.
    Decode,
    /// Waiting for the action histories of the members of its functions.
    Histories,
    /// Agent 0: waiting for every agent's payoffs.
    Payoffs,
    /// Waiting for the best iterations.
    Best,
    /// Decided.
    Done,
}

/// One agent's part of max-plus, for all lanes of a step.
#[derive(Clone, Debug)]
pub struct MaxPlus {
    me: AgentId,
    agents: usize,
    actions: Vec<u8>,
    iterations: u32,
    /// This step's iterations (see [`MaxPlus::set_step_iterations`]).
    step_iterations: u32,
    /// The member sets of my functions (shared with their other members every step).
    my_scopes: Vec<Vec<AgentId>>,
    /// Every agent's member sets (to check what is shared with me).
    scopes: Vec<Vec<Vec<AgentId>>>,
    /// Neighbours (agents I share a function over two agents with), ascending.
    neighbours: Vec<AgentId>,
    /// Shares expected this step.
    shares_due_now: usize,
    /// The reach of each of my member sets (aligned with `my_scopes`).
    my_reach: Vec<u32>,
    /// Every other owner's member sets that contain me: (owner, members, reach).
    with_me: Vec<(AgentId, Vec<AgentId>, u32)>,
    /// This step's agents that must hear my history: the owners, other than me, of functions
    /// I am in that can hold this step.
    history_to_now: Vec<AgentId>,
    /// Agents whose histories my functions need.
    histories_due: Vec<AgentId>,
    /// My parent in the BFS spanning forest of the graph (an index into `neighbours`), and my
    /// children there (agents).
    parent: Option<usize>,
    children: Vec<AgentId>,
    // The step.
    header: Header,
    stage: Stage,
    active: Vec<bool>,
    /// My conditioned functions, one lane per environment instance.
    own: FactorBatch,
    /// Per lane, f_me over my actions.
    unary: Vec<f64>,
    /// Per neighbour, per lane, the pairwise table as [a_me][a_j].
    pair: Vec<Vec<f64>>,
    shares_got: usize,
    /// Per neighbour, the messages of the current and of the next iteration (per lane over my
    /// actions) and whether they came.
    mu_now: Vec<Vec<f64>>,
    mu_next: Vec<Vec<f64>>,
    got_now: Vec<bool>,
    got_next: Vec<bool>,
    /// Per neighbour, the iteration of its last μ this step (see [`MaxPlusBody::Mu`]; 0: not
    /// yet), and that μ, read in place of the later ones that are not sent.
    last_from: Vec<u32>,
    last_mu: Vec<Vec<f64>>,
    /// Per neighbour, whether my last μ to it this step went.
    last_sent: Vec<bool>,
    /// Whether μ that can no longer change are sent once, marked last (see
    /// [`MaxPlus::set_last_messages`]).
    send_last: bool,
    /// How many of this step's edges have not sent the current iteration's μ, and the next's
    /// (counted, not searched for, on every message).
    missing_now: usize,
    missing_next: usize,
    /// Per agent, its index in `neighbours` (`usize::MAX`: not a neighbour).
    neighbour_slot: [usize; world::MAX_AGENTS],
    /// The neighbours whose pairwise table got a function this step, ascending once the tables
    /// are in: the only pairs that can be active, and the only tables to clear for the next
    /// step (scanning and clearing every possible neighbour's made a step's cost grow with the
    /// square of the agents).
    touched: Vec<usize>,
    /// Lanes of the previous step (the per-neighbour arrays have that length).
    lanes_before: usize,
    /// Per neighbour, per lane: whether the pair's table is not zero; and whether it is not
    /// zero in some lane (else no messages are exchanged with it this step).
    edge_active: Vec<Vec<bool>>,
    edge_any: Vec<bool>,
    /// The neighbours with `edge_any`, ascending: the only μ that are not zero this step, so
    /// the only ones the beliefs sum (a zero added changes no value; summing every possible
    /// neighbour made a step's cost grow with the square of the agents).
    edges_now: Vec<usize>,
    /// Per agent, its index in `histories_due` (`usize::MAX`: none).
    history_slot: [usize; world::MAX_AGENTS],
    /// Per lane, my action after every iteration, then my decoded action.
    history: Vec<u8>,
    /// Per lane, the parent's decoded action, once it came.
    parent_action: Vec<u8>,
    got_parent: bool,
    /// Per agent of `histories_due`, its history.
    histories: Vec<Vec<u8>>,
    got_histories: Vec<bool>,
    /// Agent 0: per agent, the payoffs of its functions per lane and iteration, and how many
    /// candidates per lane it sent (its step's iterations and the decoded action).
    payoffs: Vec<Vec<f64>>,
    payoff_candidates: Vec<usize>,
    got_payoffs: Vec<bool>,
    /// Agent 0: per agent, whether it wants the best iterations (see [`MaxPlusBody::Payoffs`]).
    wants_best: Vec<bool>,
    /// Per lane, the action decided.
    decision: Vec<u8>,
    /// Per lane, the candidate chosen (0-based; see [`MaxPlus::action_of`]).
    best: Vec<u32>,
    /// This step's histories, a bit per agent: those I send mine to, and those whose I get.
    histories_to_now: u32,
    histories_from_now: u32,
    /// Agent 0, per lane: the payoff of the chosen joint action.
    best_payoff: Vec<f64>,
    belief: Vec<f64>,
    /// Per lane, the stream that breaks ties (none: ties go to the lowest action).
    ties: TieStreams,
}

impl MaxPlus {
    /// Agent `me`'s part of max-plus with `iterations` iterations per decision on the graph of
    /// `topology`. Functions over more than two agents are refused: max-plus here runs on
    /// pairwise graphs.
    pub fn new(me: AgentId, topology: &Topology, iterations: u32) -> Result<MaxPlus, String> {
        let n = topology.agents();
        if iterations == 0 || iterations > MAX_ITERATIONS {
            return Err(format!("max-plus needs 1..={MAX_ITERATIONS} iterations, not {iterations}"));
        }
        if me as usize >= n {
            return Err(format!("agent {me} does not exist ({n} agents)"));
        }
        for (k, s) in topology.scopes.iter().enumerate() {
            if let Some(big) = s.iter().find(|s| s.len() > 2) {
                return Err(format!(
                    "agent {k} has rules over {} agents' actions {big:?}: max-plus here runs on pairwise \
                     coordination graphs (rules over at most two agents); use variable elimination \
                     (learning.maximizer = ve)",
                    big.len()
                ));
            }
        }
        let me_u = me as usize;
        let mut neighbours: Vec<AgentId> = topology
            .scopes
            .iter()
            .flatten()
            .filter(|s| s.len() == 2 && s.contains(&me))
            .map(|s| if s[0] == me { s[1] } else { s[0] })
            .collect();
        neighbours.sort_unstable();
        neighbours.dedup();
        let shares_due = topology
            .scopes
            .iter()
            .enumerate()
            .filter(|&(k, _)| k != me_u)
            .map(|(_, s)| s.iter().filter(|s| s.contains(&me)).count())
            .sum();
        let mut histories_due: Vec<AgentId> =
            topology.scopes[me_u].iter().flatten().copied().filter(|&a| a != me).collect();
        histories_due.sort_unstable();
        histories_due.dedup();
        let mut history_slot = [usize::MAX; world::MAX_AGENTS];
        for (k, &a) in histories_due.iter().enumerate() {
            if let Some(slot) = history_slot.get_mut(a as usize) {
                *slot = k;
            }
        }
        let (parent, children) = spanning_forest(n, &topology.scopes, me);
        let my_reach = (0..topology.scopes[me_u].len()).map(|s| topology.reach_of(me_u, s)).collect();
        let with_me = topology
            .scopes
            .iter()
            .enumerate()
            .filter(|&(k, _)| k != me_u)
            .flat_map(|(k, s)| {
                s.iter()
                    .enumerate()
                    .filter(|(_, s)| s.contains(&me))
                    .map(move |(i, s)| (k as AgentId, s.clone(), topology.reach_of(k, i)))
            })
            .collect();
        let parent = parent.map(|p| neighbours.iter().position(|&j| j == p).unwrap_or(usize::MAX));
        let mut neighbour_slot = [usize::MAX; world::MAX_AGENTS];
        for (k, &j) in neighbours.iter().enumerate() {
            if let Some(slot) = neighbour_slot.get_mut(j as usize) {
                *slot = k;
            }
        }
        let k = neighbours.len();
        Ok(MaxPlus {
            parent,
            children,
            parent_action: Vec::new(),
            got_parent: false,
            me,
            agents: n,
            actions: topology.actions.clone(),
            iterations,
            step_iterations: iterations,
            my_scopes: topology.scopes[me_u].clone(),
            scopes: topology.scopes.clone(),
            shares_due_now: shares_due,
            my_reach,
            with_me,
            history_to_now: Vec::new(),
            got_histories: vec![false; histories_due.len()],
            histories: vec![Vec::new(); histories_due.len()],
            histories_due,
            header: Header::new(0, 0, 0),
            stage: Stage::Idle,
            active: Vec::new(),
            own: FactorBatch::default(),
            unary: Vec::new(),
            pair: vec![Vec::new(); k],
            shares_got: 0,
            mu_now: vec![Vec::new(); k],
            mu_next: vec![Vec::new(); k],
            got_now: vec![false; k],
            got_next: vec![false; k],
            last_from: vec![0; k],
            last_mu: vec![Vec::new(); k],
            last_sent: vec![false; k],
            send_last: true,
            missing_now: 0,
            missing_next: 0,
            neighbour_slot,
            touched: Vec::with_capacity(k),
            lanes_before: usize::MAX,
            edge_active: vec![Vec::new(); k],
            edge_any: vec![false; k],
            edges_now: Vec::with_capacity(k),
            history_slot,
            neighbours,
            history: Vec::new(),
            payoffs: vec![Vec::new(); n],
            payoff_candidates: vec![0; n],
            wants_best: vec![true; n],
            got_payoffs: vec![false; n],
            decision: Vec::new(),
            best: Vec::new(),
            histories_to_now: 0,
            histories_from_now: 0,
            best_payoff: Vec::new(),
            belief: Vec::new(),
            ties: TieStreams::default(),
        })
    }

    /// Whether a μ that can no longer change is sent once, marked last, and not again in later
    /// iterations (on by default): a leaf's μ to its one neighbour is the same every iteration,
    /// and a μ all of whose inputs are last is last too. The receiver reads the last one in
    /// place of the later ones, so the values, and the actions, are the same bits either way;
    /// off, every iteration sends every μ (for comparisons). Every agent of a step must agree.
    pub fn set_last_messages(&mut self, on: bool) {
        self.send_last = on;
    }

    /// Breaks ties in lane `l` with `streams[l]` from now on (one stream per lane of the phase;
    /// empty: ties go to the lowest action).
    pub fn set_tie_streams(&mut self, streams: Vec<ChaCha8Rng>) {
        self.ties = TieStreams::new(streams);
    }

    /// Runs the next step's decision for `iterations` iterations, as the env-server counted
    /// them for the agents connected to me in the step (see [`IterationCounter`]; 0: all of
    /// them). A count the step needs gives the same actions as all of them. With random ties
    /// the step keeps all: every iteration's choice draws from the lanes' streams. Errors on
    /// a count above the configured iterations.
    pub fn set_step_iterations(&mut self, iterations: u32) -> Result<(), String> {
        if iterations > self.iterations {
            return Err(format!("{iterations} max-plus iterations for a step, above the phase's {}", self.iterations));
        }
        self.step_iterations = if iterations == 0 || self.ties.are_random() { self.iterations } else { iterations };
        Ok(())
    }

    /// Says which lane of the phase each lane of the next step is (see
    /// [`crate::ve::Eliminator::set_step_lanes`]).
    pub fn set_step_lanes(&mut self, lane_ids: &[u32]) {
        self.ties.set_step_lanes(lane_ids);
    }

    /// Takes the batch of conditioned payoff functions out, cleared (its buffers kept), to be
    /// filled and given back with [`MaxPlus::put_local`] before [`MaxPlus::start`].
    pub fn take_local(&mut self) -> FactorBatch {
        let mut b = std::mem::take(&mut self.own);
        b.clear();
        b
    }

    /// Gives back the batch taken with [`MaxPlus::take_local`], filled.
    pub fn put_local(&mut self, batch: FactorBatch) {
        self.own = batch;
    }

    /// Whether every lane's action is decided.
    pub fn decided(&self) -> bool {
        self.stage == Stage::Done
    }

    /// My action in lane `l` once decided ([`NO_ACTION`] for inactive lanes).
    pub fn greedy(&self, l: usize) -> u8 {
        if self.active[l] {
            self.decision[l]
        } else {
            NO_ACTION
        }
    }

    /// The agents I send my history to this step, a bit per agent: each of them learns my
    /// decision from it (see [`MaxPlus::action_of`]).
    pub fn histories_to(&self) -> u32 {
        self.histories_to_now
    }

    /// The agents whose history I get this step, a bit per agent.
    pub fn histories_from(&self) -> u32 {
        self.histories_from_now
    }

    /// Once decided: agent `a`'s decision in lane `l` ([`NO_ACTION`] for inactive lanes, or
    /// for an agent whose history I did not get): its action of the chosen candidate, which
    /// its history holds, so that it need not be told.
    pub fn action_of(&self, l: usize, a: AgentId) -> u8 {
        if a == self.me {
            return self.greedy(l);
        }
        let k = self.history_slot.get(a as usize).copied().unwrap_or(usize::MAX);
        let at = l * self.candidates() + self.best.get(l).copied().unwrap_or(0) as usize;
        match self.histories.get(k).and_then(|h| h.get(at)) {
            Some(&action) if self.active[l] && self.histories_from_now >> a & 1 != 0 => action,
            _ => NO_ACTION,
        }
    }

    /// Agent 0, once decided: the payoff of the chosen joint action in lane `l`.
    pub fn best_payoff(&self, l: usize) -> Option<f64> {
        (self.me == 0 && self.stage == Stage::Done).then(|| self.best_payoff[l])
    }

    /// Marks the step as finished (the caller has read the results).
    pub fn finish(&mut self) {
        self.stage = Stage::Idle;
    }

    fn n_me(&self) -> usize {
        self.actions[self.me as usize] as usize
    }

    fn lanes(&self) -> usize {
        self.active.len()
    }

    /// Joint actions of this step's history: one per iteration, then the decoded one.
    fn candidates(&self) -> usize {
        self.step_iterations as usize + 1
    }

    /// Joint actions the anytime choice compares: one per configured iteration, then the
    /// decoded one (agents that stopped earlier repeat their last iteration's).
    fn all_candidates(&self) -> usize {
        self.iterations as usize + 1
    }

    fn send(&self, to: AgentId, body: MaxPlusBody, out: &mut Outbox) {
        out.send(Endpoint::Agent(to), Message::MaxPlus(MaxPlusMsg { header: self.header, from: self.me, to, body }));
    }

    /// Adds lane `l`'s function over `scope` (which contains me, or does not concern my
    /// messages) to my local payoffs.
    fn absorb(&mut self, l: usize, scope: &[AgentId], table: &[f64]) {
        let me = self.me;
        let ni = self.n_me();
        match *scope {
            [a] if a == me => {
                self.unary[l * ni..(l + 1) * ni].iter_mut().zip(table).for_each(|(u, v)| *u += v);
            }
            [a, b] if a == me || b == me => {
                let j = if a == me { b } else { a };
                let k = self.neighbour_slot.get(j as usize).copied().unwrap_or(usize::MAX);
                if k == usize::MAX {
                    return;
                }
                if !self.touched.contains(&k) {
                    self.touched.push(k);
                }
                let nj = self.actions[j as usize] as usize;
                let p = &mut self.pair[k][l * ni * nj..(l + 1) * ni * nj];
                for ai in 0..ni {
                    for aj in 0..nj {
                        // The table is row-major over (lower, higher); mine is [a_me][a_j].
                        let idx = if me < j { ai * nj + aj } else { aj * ni + ai };
                        p[ai * nj + aj] += table[idx];
                    }
                }
            }
            _ => {}
        }
    }

    fn table_len(&self, scope: &[AgentId]) -> usize {
        scope.iter().map(|&a| self.actions[a as usize] as usize).product()
    }

    /// Starts a step with the functions given back by [`MaxPlus::put_local`], one lane per entry
    /// of `active` (inactive lanes have no functions and get no action): shares the tables of
    /// my functions with their other members.
    /// With `distances`, a pair whose rules cannot hold in any lane (its members farther apart
    /// than its reach) exchanges no table and no history this step.
    pub fn start(&mut self, header: Header, active: &[bool], distances: Option<&PairDistances>, out: &mut Outbox) {
        self.header = header;
        self.active.clear();
        self.active.extend_from_slice(active);
        let lanes = active.len();
        let ni = self.n_me();
        let t = self.candidates();
        self.got_parent = false;
        self.parent_action.clear();
        self.parent_action.resize(lanes, 0);
        self.unary.clear();
        self.unary.resize(lanes * ni, 0.0);
        if lanes == self.lanes_before {
            // Only the tables that got a function last step are not zero. (A μ is read only
            // over this step's edges, after it came: stale ones stay unread.)
            for &k in &self.touched {
                self.pair[k].iter_mut().for_each(|v| *v = 0.0);
            }
        } else {
            for k in 0..self.neighbours.len() {
                let len = lanes * ni * self.actions[self.neighbours[k] as usize] as usize;
                for v in [&mut self.pair[k], &mut self.mu_now[k], &mut self.mu_next[k]] {
                    v.clear();
                }
                self.pair[k].resize(len, 0.0);
                self.mu_now[k].resize(lanes * ni, 0.0);
                self.mu_next[k].resize(lanes * ni, 0.0);
            }
            self.lanes_before = lanes;
        }
        self.touched.clear();
        self.got_now.iter_mut().chain(self.got_next.iter_mut()).for_each(|g| *g = false);
        self.last_from.iter_mut().for_each(|f| *f = 0);
        self.last_sent.iter_mut().for_each(|s| *s = false);
        self.got_payoffs.iter_mut().for_each(|g| *g = false);
        self.shares_got = 0;
        // This step's graph: the pairs within their rules' reach in some lane.
        // One pass over each list (they are per agent, so a search per entry made a step's
        // cost grow with the square of the agents): `with_me` is in owner order, so the owners
        // come out ascending.
        self.shares_due_now = 0;
        self.history_to_now.clear();
        for (o, s, r) in &self.with_me {
            if PairDistances::within(distances, s, *r) {
                self.shares_due_now += 1;
                if self.history_to_now.last() != Some(o) {
                    self.history_to_now.push(*o);
                }
            }
        }
        // A history is needed if one of my functions with its agent can hold; the others'
        // actions are never read.
        self.got_histories.iter_mut().for_each(|g| *g = true);
        for (s, &r) in self.my_scopes.iter().zip(&self.my_reach) {
            if PairDistances::within(distances, s, r) {
                for &a in s.iter().filter(|&&a| a != self.me) {
                    self.got_histories[self.history_slot[a as usize]] = false;
                }
            }
        }
        for (got, history) in self.got_histories.iter().zip(self.histories.iter_mut()) {
            if *got {
                history.clear();
            }
        }
        self.histories_to_now = crate::ve::mask(&self.history_to_now);
        self.histories_from_now = 0;
        for (k, &a) in self.histories_due.iter().enumerate() {
            if !self.got_histories[k] {
                self.histories_from_now |= 1 << a;
            }
        }
        self.history.clear();
        self.history.resize(lanes * t, 0);
        self.decision.clear();
        self.decision.resize(lanes, NO_ACTION);
        self.best.clear();
        self.best.resize(lanes, 0);
        self.best_payoff.clear();
        self.best_payoff.resize(lanes, 0.0);
        let own = std::mem::take(&mut self.own);
        for l in 0..lanes {
            for h in own.lane(l) {
                let scope = h.agents();
                let table = own.table(h, self.table_len(scope));
                self.absorb(l, scope, table);
            }
        }
        for (si, scope) in self.my_scopes.iter().enumerate() {
            if !PairDistances::within(distances, scope, self.my_reach[si]) {
                continue;
            }
            let len = self.table_len(scope);
            for &m in scope.iter().filter(|&&a| a != self.me) {
                let mut tables: Vec<f64> = out.spares.take();
                tables.resize(lanes * len, 0.0);
                for l in 0..lanes {
                    if let Some(h) = own.lane(l).iter().find(|h| h.agents() == scope.as_slice()) {
                        tables[l * len..(l + 1) * len].copy_from_slice(own.table(h, len));
                    }
                }
                let mut s: Vec<AgentId> = out.spares.take();
                s.extend_from_slice(scope);
                self.send(m, MaxPlusBody::Share { scope: s, tables }, out);
            }
        }
        self.own = own;
        self.stage = Stage::Shares;
        self.advance(out);
    }

    /// The message to neighbour `k` in lane `l` (written to `out`, over j's actions), from my
    /// received messages of this iteration (`with_mu`) or from none.
    // Out of line, as are the other per-lane helpers of a step below: inlined into `advance`
    // they made a 16-predator step about 1% dearer (callgrind).
    #[inline(never)]
    fn message_to(&mut self, k: usize, l: usize, with_mu: bool, out: &mut [f64]) {
        let ni = self.n_me();
        let nj = self.actions[self.neighbours[k] as usize] as usize;
        if !self.edge_active[k][l] {
            out.iter_mut().for_each(|x| *x = 0.0);
            return;
        }
        self.belief.clear();
        self.belief.extend_from_slice(&self.unary[l * ni..(l + 1) * ni]);
        if with_mu {
            for &m in &self.edges_now {
                if m != k {
                    self.belief.iter_mut().zip(&self.mu_now[m][l * ni..(l + 1) * ni]).for_each(|(b, x)| *b += x);
                }
            }
        }
        let p = &self.pair[k][l * ni * nj..(l + 1) * ni * nj];
        // out[aj] = max over ai of belief[ai] + p[ai][aj], row by row: each out[aj] takes the
        // same maxima in the same order (ai ascending, from −∞) as a fold over ai would, so
        // the values are the same bits, without an index check per entry.
        let out = &mut out[..nj];
        if !max_over_rows::<{ world::NUM_ACTIONS }, { world::NUM_ACTIONS }>(&self.belief, p, out) {
            out.fill(f64::NEG_INFINITY);
            for (&b, row) in self.belief.iter().zip(p.chunks_exact(nj)) {
                for (o, &v) in out.iter_mut().zip(row) {
                    *o = f64::max(*o, b + v);
                }
            }
        }
        let mean = out.iter().sum::<f64>() / nj as f64;
        out.iter_mut().for_each(|x| *x -= mean);
    }

    /// Once every table is in: which pairs hold a rule in which lanes. A μ of iteration 1 can
    /// only have come over an active pair (its sender knows the same table).
    #[inline(never)]
    fn find_active_edges(&mut self) {
        let lanes = self.lanes();
        let ni = self.n_me();
        self.edges_now.clear();
        // A pair no function came for is zero in every lane: no edge.
        self.edge_any.iter_mut().for_each(|a| *a = false);
        self.touched.sort_unstable();
        for &k in &self.touched {
            let len = ni * self.actions[self.neighbours[k] as usize] as usize;
            let pair = &self.pair[k];
            let active = &mut self.edge_active[k];
            active.clear();
            active.extend((0..lanes).map(|l| pair[l * len..(l + 1) * len].iter().any(|&v| v != 0.0)));
            self.edge_any[k] = active.iter().any(|&a| a);
            if self.edge_any[k] {
                self.edges_now.push(k);
            }
        }
        self.missing_now = 0;
        for (k, (now, next)) in self.got_now.iter_mut().zip(self.got_next.iter_mut()).enumerate() {
            if self.edge_any[k] {
                self.missing_now += usize::from(!*now);
            } else {
                (*now, *next) = (true, true);
            }
        }
        self.missing_next = self.edges_now.len();
    }

    /// Sends iteration `t`'s messages to every neighbour it has an active pair with.
    fn send_messages(&mut self, t: u32, with_mu: bool, out: &mut Outbox) {
        let lanes = self.lanes();
        // This step's edges, ascending: the neighbours with `edge_any`, in neighbour order.
        for e in 0..self.edges_now.len() {
            let k = self.edges_now[e];
            if self.last_sent[k] {
                continue;
            }
            // Iteration t's μ to k reads the others' μ of iteration t − 1 (the first reads none):
            // if every one of those is last, so is this one, and it repeats from now on.
            let others_last = if with_mu {
                self.edges_now.iter().all(|&m| m == k || (self.last_from[m] != 0 && self.last_from[m] < t))
            } else {
                self.edges_now.len() == 1
            };
            let last = self.send_last && others_last;
            self.last_sent[k] = last;
            let nj = self.actions[self.neighbours[k] as usize] as usize;
            let mut values: Vec<f64> = out.spares.take();
            values.resize(lanes * nj, 0.0);
            for l in 0..lanes {
                if self.active[l] {
                    self.message_to(k, l, with_mu, &mut values[l * nj..(l + 1) * nj]);
                }
            }
            self.send(self.neighbours[k], MaxPlusBody::Mu { iteration: t, values, last }, out);
        }
    }

    /// My best action in lane `l` on this iteration's messages.
    #[inline(never)]
    fn local_action(&mut self, l: usize) -> u8 {
        let ni = self.n_me();
        self.belief.clear();
        self.belief.extend_from_slice(&self.unary[l * ni..(l + 1) * ni]);
        for &k in &self.edges_now {
            self.belief.iter_mut().zip(&self.mu_now[k][l * ni..(l + 1) * ni]).for_each(|(b, x)| *b += x);
        }
        match self.ties.of_lane(l) {
            Some(stream) => argmax(&self.belief, stream),
            None => argmax(&self.belief, &mut LowestAction),
        }
    }

    /// My decoded action in lane `l`: the best on the last messages, with the pairwise table
    /// at the parent's decoded action in place of the parent's message.
    #[inline(never)]
    fn decoded_action(&mut self, l: usize) -> u8 {
        let ni = self.n_me();
        self.belief.clear();
        self.belief.extend_from_slice(&self.unary[l * ni..(l + 1) * ni]);
        for (k, mu) in self.mu_now.iter().enumerate() {
            if Some(k) != self.parent && !self.edge_any[k] {
                // Its μ is zero this step.
                continue;
            }
            if Some(k) == self.parent {
                let nj = self.actions[self.neighbours[k] as usize] as usize;
                let ap = self.parent_action[l] as usize;
                let p = &self.pair[k][l * ni * nj..(l + 1) * ni * nj];
                self.belief.iter_mut().enumerate().for_each(|(ai, b)| *b += p[ai * nj + ap]);
            } else {
                self.belief.iter_mut().zip(&mu[l * ni..(l + 1) * ni]).for_each(|(b, x)| *b += x);
            }
        }
        match self.ties.of_lane(l) {
            Some(stream) => argmax(&self.belief, stream),
            None => argmax(&self.belief, &mut LowestAction),
        }
    }

    /// Whether the pair with agent `a` holds a rule in some lane of this step.
    fn edge_active_with(&self, a: AgentId) -> bool {
        let k = self.neighbour_slot.get(a as usize).copied().unwrap_or(usize::MAX);
        self.edge_any.get(k).copied().unwrap_or(false)
    }

    /// Whether my parent's decoded action counts in this step: the pair with it holds a rule
    /// in some lane. Otherwise its pairwise table is zero in every lane, so my decoded action is
    /// the same with any action of the parent's: the parent sends none and I do not wait for
    /// it (with partners possible everywhere the spanning tree is a star around agent 0, whose
    /// 15 decoded actions a step at 16 predators were mostly of this kind).
    fn parent_active(&self) -> bool {
        self.parent.is_some_and(|k| self.edge_any.get(k).copied().unwrap_or(false))
    }

    /// Appends the payoff of my functions in lane `l` at every candidate joint action of this
    /// step (0-based, in order). Each candidate's sum adds my functions in their order, from
    /// 0.0, then the lane's constant, as a sum per candidate would; function by function, the
    /// scope and table are looked up once for all candidates.
    #[inline(never)]
    fn owned_payoffs_into(&self, l: usize, values: &mut Vec<f64>) {
        let iters = self.candidates();
        let base = values.len();
        values.resize(base + iters, 0.0);
        let sums = &mut values[base..];
        // Per agent, its actions in lane `l` by candidate (none: read as action 0).
        let history_of = |a: AgentId| -> Option<&[u8]> {
            let h = if a == self.me {
                &self.history
            } else {
                let k = self.history_slot.get(a as usize).copied().unwrap_or(usize::MAX);
                self.histories.get(k)?
            };
            h.get(l * iters..(l + 1) * iters)
        };
        for h in self.own.lane(l) {
            let scope = h.agents();
            let table = self.own.table(h, self.table_len(scope));
            let mut histories: [Option<&[u8]>; world::MAX_AGENTS] = [None; world::MAX_AGENTS];
            for (slot, &a) in histories.iter_mut().zip(scope) {
                *slot = history_of(a);
            }
            for (t, sum) in sums.iter_mut().enumerate() {
                let idx = scope
                    .iter()
                    .zip(&histories)
                    .fold(0, |i, (&a, h)| i * self.actions[a as usize] as usize + h.map_or(0, |h| h[t] as usize));
                *sum += table[idx];
            }
        }
        let constant = self.own.constants[l];
        sums.iter_mut().for_each(|s| *s += constant);
    }

    fn advance(&mut self, out: &mut Outbox) {
        let lanes = self.lanes();
        let iters = self.candidates();
        loop {
            match self.stage {
                Stage::Idle | Stage::Best | Stage::Done => return,
                Stage::Shares => {
                    if self.shares_got < self.shares_due_now {
                        return;
                    }
                    self.find_active_edges();
                    self.send_messages(1, false, out);
                    self.stage = Stage::Iterate(1);
                }
                Stage::Iterate(t) => {
                    if self.missing_now > 0 {
                        return;
                    }
                    for l in 0..lanes {
                        if self.active[l] {
                            self.history[l * iters + t as usize - 1] = self.local_action(l);
                        }
                    }
                    if t < self.step_iterations {
                        self.send_messages(t + 1, true, out);
                        std::mem::swap(&mut self.mu_now, &mut self.mu_next);
                        std::mem::swap(&mut self.got_now, &mut self.got_next);
                        // Nothing comes over a pair that is zero in every lane, nor after a last μ.
                        for (g, &any) in self.got_next.iter_mut().zip(&self.edge_any) {
                            *g = !any;
                        }
                        let (mut missing_now, mut missing_next) = (0, 0);
                        for &k in &self.edges_now {
                            if self.last_from[k] != 0 {
                                if self.last_from[k] <= t {
                                    // Iteration t + 1's μ from k is its last one, not sent again.
                                    self.mu_now[k].copy_from_slice(&self.last_mu[k]);
                                    self.got_now[k] = true;
                                }
                                self.got_next[k] = true;
                            }
                            missing_now += usize::from(!self.got_now[k]);
                            missing_next += usize::from(!self.got_next[k]);
                        }
                        self.missing_now = missing_now;
                        self.missing_next = missing_next;
                        self.stage = Stage::Iterate(t + 1);
                    } else {
                        self.stage = Stage::Decode;
                    }
                }
                Stage::Decode => {
                    if self.parent_active() && !self.got_parent {
                        return;
                    }
                    let mut fixed: Vec<u8> = out.spares.take();
                    for l in 0..lanes {
                        let a = if self.active[l] { self.decoded_action(l) } else { 0 };
                        self.history[l * iters + iters - 1] = a;
                        fixed.push(a);
                    }
                    for &c in &self.children {
                        // Over a pair that is zero in every lane the action would change nothing.
                        if self.edge_active_with(c) {
                            let actions = out.spares.copy_of(&fixed);
                            self.send(c, MaxPlusBody::Fixed { actions }, out);
                        }
                    }
                    out.spares.give(fixed);
                    for &o in &self.history_to_now {
                        let actions = out.spares.copy_of(&self.history);
                        self.send(o, MaxPlusBody::History { actions }, out);
                    }
                    self.stage = Stage::Histories;
                }
                Stage::Histories => {
                    if self.got_histories.iter().any(|&g| !g) {
                        return;
                    }
                    let mut values: Vec<f64> = out.spares.take();
                    for l in 0..lanes {
                        if self.active[l] {
                            self.owned_payoffs_into(l, &mut values);
                        } else {
                            values.resize(values.len() + iters, 0.0);
                        }
                    }
                    if self.me == 0 {
                        self.payoffs[0] = values;
                        self.payoff_candidates[0] = iters;
                        self.got_payoffs[0] = true;
                        self.stage = Stage::Payoffs;
                    } else {
                        // Candidates that are all one action, with no history of another's to
                        // read: the choice cannot change what I play or what I learn.
                        let settled = self.histories_from_now == 0
                            && (0..lanes).all(|l| {
                                let h = &self.history[l * iters..(l + 1) * iters];
                                !self.active[l] || h.iter().all(|&a| a == h[0])
                            });
                        if settled {
                            for l in 0..lanes {
                                self.decision[l] = self.history[l * iters];
                                self.best[l] = 0;
                            }
                        }
                        self.send(0, MaxPlusBody::Payoffs { values, wants_best: !settled }, out);
                        self.stage = if settled { Stage::Done } else { Stage::Best };
                    }
                }
                Stage::Payoffs => {
                    if self.got_payoffs.iter().any(|&g| !g) {
                        return;
                    }
                    let mut best_of: Vec<u32> = out.spares.take();
                    let all = self.all_candidates();
                    for l in 0..lanes {
                        // Every agent's candidate t, as if all had run every iteration.
                        let total = |t: usize| {
                            let sent = self.payoffs.iter().zip(&self.payoff_candidates);
                            sent.map(|(p, &c)| p[l * c + candidate_of(t, all, c)]).sum::<f64>()
                        };
                        let mut best = 0;
                        let mut best_total = total(0);
                        for t in 1..all {
                            let v = total(t);
                            if v > best_total {
                                best = t;
                                best_total = v;
                            }
                        }
                        self.best_payoff[l] = best_total;
                        let mine = candidate_of(best, all, iters);
                        self.decision[l] = self.history[l * iters + mine];
                        self.best[l] = mine as u32;
                        best_of.push(best as u32 + 1);
                    }
                    for a in 1..self.agents as AgentId {
                        if self.wants_best[a as usize] {
                            let iterations = out.spares.copy_of(&best_of);
                            self.send(a, MaxPlusBody::Best { iterations }, out);
                        }
                    }
                    out.spares.give(best_of);
                    self.stage = Stage::Done;
                }
            }
        }
    }

    /// Handles a max-plus message of the current step.
    pub fn on_message(&mut self, m: &MaxPlusMsg, out: &mut Outbox) -> Result<(), ProtocolError> {
        let from = m.from;
        let bad = |what: String| ProtocolError::Malformed {
            from: Endpoint::Agent(from),
            what: format!("max-plus to agent {}: {what}", m.to),
        };
        if m.to != self.me || from as usize >= self.agents || from == self.me {
            return Err(bad(format!("addressed to {} (this is agent {})", m.to, self.me)));
        }
        if self.stage == Stage::Idle {
            return Err(bad("no decision under way".into()));
        }
        let lanes = self.lanes();
        let iters = self.candidates();
        let ni = self.n_me();
        match &m.body {
            MaxPlusBody::Fixed { actions } => {
                let parent = self.parent.map(|k| self.neighbours[k]);
                if parent != Some(from)
                    || !self.parent_active()
                    || actions.len() != lanes
                    || actions.iter().any(|&a| a >= self.actions[from as usize])
                {
                    return Err(bad(format!(
                        "a decoded action from {from}, whose child this agent is not in this step's graph, or of bad size"
                    )));
                }
                if std::mem::replace(&mut self.got_parent, true) {
                    return Err(bad("a decoded action twice".into()));
                }
                self.parent_action.copy_from_slice(actions);
            }
            MaxPlusBody::Share { scope, tables } => {
                if self.stage != Stage::Shares || self.shares_got >= self.shares_due_now {
                    return Err(bad("a table after all were shared".into()));
                }
                let known = self.scopes[from as usize].iter().any(|s| s == scope);
                if !known || !scope.contains(&self.me) {
                    return Err(bad(format!("a function over {scope:?} that agent {from} does not share with me")));
                }
                let len = self.table_len(scope);
                if tables.len() != lanes * len || tables.iter().any(|v| !v.is_finite()) {
                    return Err(bad(format!("{} values for {lanes} tables of {len}", tables.len())));
                }
                for l in 0..lanes {
                    self.absorb(l, scope, &tables[l * len..(l + 1) * len]);
                }
                self.shares_got += 1;
            }
            MaxPlusBody::Mu { iteration, values, last } => {
                let k = self.neighbour_slot[from as usize];
                if k == usize::MAX {
                    return Err(bad("not a neighbour".into()));
                }
                if self.last_from[k] != 0 {
                    return Err(bad(format!(
                        "iteration {iteration} after its last, of iteration {}",
                        self.last_from[k]
                    )));
                }
                if self.stage != Stage::Shares && !self.edge_any[k] {
                    return Err(bad("a message over a pair without an active rule".into()));
                }
                if values.len() != lanes * ni || values.iter().any(|v| !v.is_finite()) {
                    return Err(bad(format!("a message of {} values for {lanes} lanes of {ni}", values.len())));
                }
                // Before the tables are in, nothing is counted yet (`find_active_edges` counts).
                let (slot, got, missing) = match self.stage {
                    Stage::Shares if *iteration == 1 => (&mut self.mu_now[k], &mut self.got_now[k], None),
                    Stage::Iterate(t) if *iteration == t => {
                        (&mut self.mu_now[k], &mut self.got_now[k], Some(&mut self.missing_now))
                    }
                    Stage::Iterate(t) if *iteration == t + 1 => {
                        (&mut self.mu_next[k], &mut self.got_next[k], Some(&mut self.missing_next))
                    }
                    _ => return Err(bad(format!("iteration {iteration} at {:?}", self.stage))),
                };
                if std::mem::replace(got, true) {
                    return Err(bad(format!("iteration {iteration} twice")));
                }
                if let Some(m) = missing {
                    *m -= 1;
                }
                slot.copy_from_slice(values);
                if *last {
                    self.last_from[k] = *iteration;
                    self.last_mu[k].clear();
                    self.last_mu[k].extend_from_slice(values);
                }
            }
            MaxPlusBody::History { actions } => {
                let Some(k) = self.histories_due.iter().position(|&a| a == from) else {
                    return Err(bad("a history nobody asked for".into()));
                };
                if actions.len() != lanes * iters
                    || actions.iter().any(|&a| a >= self.actions[from as usize])
                    || std::mem::replace(&mut self.got_histories[k], true)
                {
                    return Err(bad("a bad or second history".into()));
                }
                self.histories[k].clear();
                self.histories[k].extend_from_slice(actions);
            }
            MaxPlusBody::Payoffs { values, wants_best } => {
                // One per candidate of the sender's step: 1..=iterations and the decoded one.
                let candidates = values.len().checked_div(lanes).unwrap_or(self.all_candidates());
                if self.me != 0
                    || values.len() != lanes * candidates
                    || !(2..=self.all_candidates()).contains(&candidates)
                    || values.iter().any(|v| !v.is_finite())
                    || std::mem::replace(&mut self.got_payoffs[from as usize], true)
                {
                    return Err(bad("payoffs not for agent 0, of the wrong size, or twice".into()));
                }
                self.payoff_candidates[from as usize] = candidates;
                self.wants_best[from as usize] = *wants_best;
                self.payoffs[from as usize].clear();
                self.payoffs[from as usize].extend_from_slice(values);
            }
            MaxPlusBody::Best { iterations } => {
                if self.stage != Stage::Best
                    || from != 0
                    || iterations.len() != lanes
                    || iterations.iter().any(|&t| t == 0 || t as usize > self.all_candidates())
                {
                    return Err(bad(format!("best iterations at {:?}", self.stage)));
                }
                let all = self.all_candidates();
                for (l, &t) in iterations.iter().enumerate() {
                    let mine = candidate_of(t as usize - 1, all, iters);
                    self.decision[l] = self.history[l * iters + mine];
                    self.best[l] = mine as u32;
                }
                self.stage = Stage::Done;
            }
        }
        self.advance(out);
        Ok(())
    }
}

/// An agent's own candidate (0-based, of `candidates`: its iterations, then its decoded action)
/// for candidate `t` of `all` (every configured iteration, then the decoded action): an agent
/// that stopped iterating early repeats its last iteration.
fn candidate_of(t: usize, all: usize, candidates: usize) -> usize {
    if t + 1 < all {
        t.min(candidates - 2)
    } else {
        candidates - 1
    }
}

/// The BFS spanning forest of the pairwise graph of `scopes` (roots: the lowest agent of each
/// component; neighbours visited in ascending order): `me`'s parent and children.
fn spanning_forest(n: usize, scopes: &[Vec<Vec<AgentId>>], me: AgentId) -> (Option<AgentId>, Vec<AgentId>) {
    let mut adjacent = vec![Vec::new(); n];
    for s in scopes.iter().flatten().filter(|s| s.len() == 2) {
        adjacent[s[0] as usize].push(s[1]);
        adjacent[s[1] as usize].push(s[0]);
    }
    for a in adjacent.iter_mut() {
        a.sort_unstable();
        a.dedup();
    }
    let mut parent: Vec<Option<AgentId>> = vec![None; n];
    let mut seen = vec![false; n];
    for root in 0..n {
        if seen[root] {
            continue;
        }
        seen[root] = true;
        let mut queue = std::collections::VecDeque::from([root as AgentId]);
        while let Some(i) = queue.pop_front() {
            for &j in &adjacent[i as usize] {
                if !std::mem::replace(&mut seen[j as usize], true) {
                    parent[j as usize] = Some(i);
                    queue.push_back(j);
                }
            }
        }
    }
    let children = (0..n as AgentId).filter(|&j| parent[j as usize] == Some(me)).collect();
    (parent[me as usize], children)
}

/// The best action of `values`, ties broken by `ties` (as VE breaks them).
/// `out[aj] = max over ai of belief[ai] + p[ai · NJ + aj]` for tables of NI × NJ entries (the
/// world's 5 × 5, unrolled by the compiler), each maximum taken in the order of the general loop
/// in [`MaxPlus::message_to`] (ai ascending from −∞), so the bits are the same. False, with
/// `out` untouched, for tables of other sizes.
#[inline]
fn max_over_rows<const NI: usize, const NJ: usize>(belief: &[f64], p: &[f64], out: &mut [f64]) -> bool {
    let (Ok(belief), Ok(out)) = (<&[f64; NI]>::try_from(belief), <&mut [f64; NJ]>::try_from(out)) else {
        return false;
    };
    if p.len() != NI * NJ {
        return false;
    }
    let mut acc = [f64::NEG_INFINITY; NJ];
    for (ai, &b) in belief.iter().enumerate() {
        for (aj, a) in acc.iter_mut().enumerate() {
            *a = f64::max(*a, b + p[ai * NJ + aj]);
        }
    }
    *out = acc;
    true
}

#[inline(never)]
fn argmax<T: TieBreak>(values: &[f64], ties: &mut T) -> u8 {
    let mut b = BestAction::new();
    for (a, &v) in values.iter().enumerate() {
        b.offer(a as u8, v, ties);
    }
    b.action
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::Router;
    use rand::{RngExt, SeedableRng};

    /// Runs max-plus for every agent of `topology` on per-agent batches; returns per lane the
    /// joint action and agent 0's payoff of it.
    fn run(topology: &Topology, batches: Vec<FactorBatch>, lanes: usize, iterations: u32) -> Vec<(Vec<u8>, f64)> {
        run_with(topology, batches, lanes, iterations, None, None, true).0
    }

    /// [`run`] on the step graph of `distances`, each agent iterating `counts[a]` times (none:
    /// all iterations), a μ that cannot change sent once (`last`) or every μ in every
    /// iteration; also counts the messages.
    fn run_with(
        topology: &Topology,
        batches: Vec<FactorBatch>,
        lanes: usize,
        iterations: u32,
        distances: Option<&PairDistances>,
        counts: Option<&[u32]>,
        last: bool,
    ) -> (Vec<(Vec<u8>, f64)>, usize) {
        let mut agents: Vec<MaxPlus> =
            (0..topology.agents()).map(|k| MaxPlus::new(k as AgentId, topology, iterations).unwrap()).collect();
        agents.iter_mut().for_each(|a| a.set_last_messages(last));
        let mut router = Router::new();
        let active = vec![true; lanes];
        let mut messages = 0;
        for (k, (a, b)) in agents.iter_mut().zip(batches).enumerate() {
            a.set_step_iterations(counts.map_or(0, |c| c[k])).unwrap();
            a.put_local(b);
            a.start(Header::new(0, 0, 0), &active, distances, &mut router.outbox);
        }
        router
            .run_until_quiet(|env, out| {
                messages += 1;
                let Endpoint::Agent(to) = env.to else { return Err("not an agent".to_string()) };
                match &env.msg {
                    Message::MaxPlus(m) => agents[to as usize].on_message(m, out).map_err(|e| e.to_string()),
                    other => Err(format!("unexpected {}", other.kind())),
                }
            })
            .unwrap();
        assert!(agents.iter().all(MaxPlus::decided));
        let results = (0..lanes)
            .map(|l| (agents.iter().map(|a| a.greedy(l)).collect(), agents[0].best_payoff(l).unwrap()))
            .collect();
        (results, messages)
    }

    #[test]
    fn the_observers_the_centred_and_the_cells_distances_are_those_of_all_pairs() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        for _ in 0..2_000 {
            let grid = world::Grid { width: rng.random_range(3..=64), height: rng.random_range(3..=64) };
            let n = rng.random_range(2..=world::MAX_AGENTS);
            let me = rng.random_range(0..n);
            let lanes = rng.random_range(1..=3);
            let (mut all, mut mine) = (PairDistances::far(), PairDistances::far());
            let (mut centred, mut from_cells) = (PairDistances::far(), PairDistances::far());
            let mut above = PairDistances::far();
            for _ in 0..lanes {
                let cell = |rng: &mut rand_chacha::ChaCha8Rng| world::Pos {
                    x: rng.random_range(0..grid.width),
                    y: rng.random_range(0..grid.height),
                };
                let cells: Vec<world::Pos> = (0..n).map(|_| cell(&mut rng)).collect();
                let offsets: Vec<world::Offset> = cells.iter().map(|&c| grid.offset(cells[me], c)).collect();
                all.add_lane(grid, &offsets);
                mine.add_lane_of(grid, me as AgentId, &offsets);
                centred.add_lane_centred(grid, &offsets);
                from_cells.add_lane_cells(grid, &cells);
                above.add_lane_cells_above(grid, &cells);
            }
            for a in 0..n {
                assert_eq!(above.0[a][a + 1..n], all.0[a][a + 1..n], "{grid:?} row {a}");
            }
            for b in 0..n {
                assert_eq!((mine.0[me][b], mine.0[b][me]), (all.0[me][b], all.0[b][me]), "{grid:?} {me} {b}");
            }
            assert_eq!(centred.0, all.0, "{grid:?}");
            // The env-server's view (cells) plans the same step as the agents' (offsets).
            assert_eq!(from_cells.0, all.0, "{grid:?}");
        }
    }

    #[test]
    fn pairs_beyond_their_reach_exchange_nothing_and_change_nothing() {
        // 0 owns f0, f01, f02; 1 owns f1, f13; 2 and 3 their own. Pair rules hold within 2.
        let scopes =
            vec![vec![vec![0], vec![0, 1], vec![0, 2]], vec![vec![1], vec![1, 3]], vec![vec![2]], vec![vec![3]]];
        let reach = vec![vec![0, 2, 2], vec![0, 2], vec![0], vec![0]];
        let topology = Topology::with_reach(vec![5; 4], scopes.clone(), reach).unwrap();
        assert!(Topology::with_reach(vec![5; 4], scopes, vec![vec![0]]).is_err());
        // One lane: 1 is next to 0; 2 and 3 are far from their partners, so no rule of theirs holds.
        let grid = world::Grid { width: 20, height: 20 };
        let at = |dx, dy| world::Offset { dx, dy };
        let mut distances = PairDistances::far();
        distances.add_lane(grid, &[at(0, 0), at(1, 0), at(3, 0), at(-8, 0)]);
        assert_eq!((distances.0[0][1], distances.0[0][2], distances.0[1][3], distances.0[3][2]), (1, 3, 9, 9));
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let mut table = |len: usize| -> Vec<f64> { (0..len).map(|_| rng.random_range(-1.0..1.0)).collect() };
        let batches = || {
            let mut b: Vec<FactorBatch> = (0..4).map(|_| FactorBatch::default()).collect();
            b.iter_mut().for_each(FactorBatch::clear);
            b
        };
        let mut given = batches();
        let (f0, f01, f1, f2, f3) = (table(5), table(25), table(5), table(5), table(5));
        given[0].push(&[0], &f0);
        given[0].push(&[0, 1], &f01);
        given[1].push(&[1], &f1);
        given[2].push(&[2], &f2);
        given[3].push(&[3], &f3);
        given.iter_mut().for_each(|b| b.end_lane(0.0));
        let (everywhere, all_messages) = run_with(&topology, given.clone(), 1, 5, None, None, true);
        let (within, fewer) = run_with(&topology, given, 1, 5, Some(&distances), None, true);
        assert_eq!(everywhere, within);
        // The shares to 2 (from 0) and to 3 (from 1), and the histories back, are not sent; nor
        // the best iterations to 1, which then reads no history and whose candidates here are
        // one action (2 and 3 read none either way).
        assert_eq!(all_messages - fewer, 5, "{all_messages} against {fewer}");
    }

    #[test]
    fn every_lane_of_a_pair_gets_its_own_optimum() {
        // Agent 0 owns f0 and f01, agent 1 owns f1 (the 2-predator SCQ shape); many lanes.
        let topology = Topology::new(vec![5, 5], vec![vec![vec![0], vec![0, 1]], vec![vec![1]]]);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let lanes = 40;
        let mut b0 = FactorBatch::default();
        let mut b1 = FactorBatch::default();
        b0.clear();
        b1.clear();
        let mut tables = Vec::new();
        for l in 0..lanes {
            let f0: Vec<f64> = (0..5).map(|_| rng.random_range(-5..5) as f64).collect();
            let f1: Vec<f64> = (0..5).map(|_| rng.random_range(-5..5) as f64).collect();
            let f01: Vec<f64> = (0..25).map(|_| rng.random_range(-5..5) as f64).collect();
            b0.push(&[0], &f0);
            // Some lanes have no joint rule active (the context-specific graph is empty there).
            if l % 3 != 0 {
                b0.push(&[0, 1], &f01);
            }
            b1.push(&[1], &f1);
            b0.end_lane(0.0);
            b1.end_lane(0.0);
            tables.push((f0, f1, if l % 3 != 0 { f01 } else { vec![0.0; 25] }));
        }
        let got = run(&topology, vec![b0, b1], lanes, 3);
        for (l, ((f0, f1, f01), (joint, payoff))) in tables.iter().zip(got).enumerate() {
            let value = |a0: usize, a1: usize| f0[a0] + f1[a1] + f01[a0 * 5 + a1];
            let best = (0..25).map(|i| value(i / 5, i % 5)).fold(f64::NEG_INFINITY, f64::max);
            assert_eq!(value(joint[0] as usize, joint[1] as usize), best, "lane {l}: {joint:?}");
            assert_eq!(payoff, best, "lane {l}");
        }
    }

    /// A topology of `n` agents whose pairs `pairs` (owned by their first agent) hold within 2.
    fn pairs_within_two(n: usize, pairs: &[(AgentId, AgentId)]) -> Topology {
        let mut scopes: Vec<Vec<Vec<AgentId>>> = (0..n as AgentId).map(|a| vec![vec![a]]).collect();
        let mut reach: Vec<Vec<u32>> = vec![vec![0]; n];
        for &(o, m) in pairs {
            scopes[o as usize].push(if o < m { vec![o, m] } else { vec![m, o] });
            reach[o as usize].push(2);
        }
        Topology::with_reach(vec![5; n], scopes, reach).unwrap()
    }

    /// The counter's edges in a lane are the pairs with a function over both that
    /// `PairDistances::pair_within` puts within their largest reach there: on random
    /// topologies (pairs owned either way, several functions a pair, unbounded reaches),
    /// grids and cells.
    #[test]
    fn the_counters_edges_are_the_pairs_within_reach() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(29);
        let mut edges_seen = 0;
        for case in 0..2_000 {
            let n = rng.random_range(2..=world::MAX_AGENTS);
            let grid = world::Grid { width: rng.random_range(3..=64), height: rng.random_range(3..=64) };
            let mut scopes: Vec<Vec<Vec<AgentId>>> = (0..n as AgentId).map(|a| vec![vec![a]]).collect();
            let mut reach: Vec<Vec<u32>> = vec![vec![0]; n];
            for _ in 0..rng.random_range(0..3 * n) {
                let (o, m) = (rng.random_range(0..n as AgentId), rng.random_range(0..n as AgentId));
                if o != m {
                    scopes[o as usize].push(vec![o.min(m), o.max(m)]);
                    reach[o as usize].push(if rng.random_bool(0.1) { u32::MAX } else { rng.random_range(0..12) });
                }
            }
            let topology = Topology::with_reach(vec![5; n], scopes.clone(), reach).unwrap();
            let mut counter = IterationCounter::new(&topology, 10);
            let cells: Vec<world::Pos> = (0..n)
                .map(|_| world::Pos { x: rng.random_range(0..grid.width), y: rng.random_range(0..grid.height) })
                .collect();
            counter.clear_lanes();
            counter.add_lane_cells(grid, &cells);
            let mut d = PairDistances::far();
            d.add_lane_cells(grid, &cells);
            let mut want = [0u32; world::MAX_AGENTS];
            for (k, own) in scopes.iter().enumerate() {
                for (i, s) in own.iter().enumerate() {
                    if let &[a, b] = s.as_slice() {
                        if d.pair_within(a, b, topology.reach_of(k, i)) {
                            want[a as usize] |= 1 << b;
                            want[b as usize] |= 1 << a;
                        }
                    }
                }
            }
            edges_seen += want.iter().map(|m| m.count_ones()).sum::<u32>();
            assert_eq!(counter.joined, want, "case {case}");
        }
        assert!(edges_seen > 2_000, "{edges_seen}");
    }

    #[test]
    fn the_iterations_counted_are_each_trees_diameter_and_all_on_a_cycle() {
        let topology = pairs_within_two(6, &[(0, 1), (1, 2), (0, 2), (3, 4), (4, 5)]);
        let grid = world::Grid { width: 20, height: 20 };
        let at = |x, y| world::Pos { x, y };
        // 0 – 1 – 2 a path (0 and 2 are 4 apart), 3 – 4 a pair, 5 alone.
        let path = [at(0, 0), at(2, 0), at(4, 0), at(10, 10), at(11, 10), at(15, 15)];
        // 0, 1 and 2 a triangle; the others as before.
        let triangle = [at(0, 0), at(2, 0), at(1, 1), at(10, 10), at(11, 10), at(15, 15)];
        let mut c = IterationCounter::new(&topology, 10);
        let count = |lanes: &[&[world::Pos]], c: &mut IterationCounter| {
            c.clear_lanes();
            lanes.iter().for_each(|cells| c.add_lane_cells(grid, cells));
            c.counts().to_vec()
        };
        assert_eq!(count(&[&path], &mut c), [2, 2, 2, 1, 1, 1]);
        assert_eq!(count(&[&path, &triangle], &mut c), [10, 10, 10, 1, 1, 1]);
        // Lanes whose trees are short: agents connected only across lanes iterate alike.
        let left = [at(0, 0), at(2, 0), at(9, 0), at(10, 10), at(18, 10), at(19, 10)];
        let right = [at(0, 0), at(5, 0), at(6, 0), at(10, 10), at(11, 10), at(19, 19)];
        assert_eq!(count(&[&left, &right], &mut c), [1, 1, 1, 1, 1, 1]);
        // 3 – 4 – 5 a path in one lane, 4 – 5 in the other.
        let chain = [at(0, 0), at(9, 9), at(18, 18), at(10, 10), at(11, 10), at(12, 10)];
        assert_eq!(count(&[&left, &chain], &mut c), [1, 1, 1, 2, 2, 2]);
        // Never more than the phase's.
        let mut one = IterationCounter::new(&topology, 1);
        assert_eq!(count(&[&path, &triangle], &mut one), [1; 6]);
    }

    #[test]
    fn decoded_actions_and_best_iterations_go_only_where_they_count() {
        // A star around 0 (the spanning tree of every pair possible); only 0's pair with 1 has
        // a table this step, so 2 and 3 decode without 0's action and 0 sends only 1 its own.
        let topology = pairs_within_two(4, &[(0, 1), (0, 2), (0, 3)]);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let mut table = |len: usize| -> Vec<f64> { (0..len).map(|_| rng.random_range(-1.0..1.0)).collect() };
        let mut batches: Vec<FactorBatch> = (0..4).map(|_| FactorBatch::default()).collect();
        batches.iter_mut().for_each(FactorBatch::clear);
        batches[0].push(&[0, 1], &table(25));
        for (k, b) in batches.iter_mut().enumerate() {
            b.push(&[k as AgentId], &table(5));
            b.end_lane(0.0);
        }
        let mut agents: Vec<MaxPlus> = (0..4).map(|k| MaxPlus::new(k, &topology, 4).unwrap()).collect();
        let mut router = Router::new();
        for (a, b) in agents.iter_mut().zip(batches) {
            a.put_local(b);
            a.start(Header::new(0, 0, 0), &[true], None, &mut router.outbox);
        }
        let (mut fixed, mut best) = (Vec::new(), Vec::new());
        router
            .run_until_quiet(|env, out| {
                let Endpoint::Agent(to) = env.to else { return Err("not an agent".to_string()) };
                let Message::MaxPlus(m) = &env.msg else { return Err("not max-plus".to_string()) };
                match m.body {
                    MaxPlusBody::Fixed { .. } => fixed.push((m.from, to)),
                    MaxPlusBody::Best { .. } => best.push(to),
                    _ => {}
                }
                agents[to as usize].on_message(m, out).map_err(|e| e.to_string())
            })
            .unwrap();
        assert!(agents.iter().all(MaxPlus::decided));
        assert_eq!(fixed, [(0, 1)]);
        // 2 and 3 exchange nothing: every candidate is one action, and they read no history,
        // so agent 0 does not send them the best iterations.
        assert!(!best.contains(&2) && !best.contains(&3), "{best:?}");
        for (k, a) in agents.iter().enumerate().skip(2) {
            let alone = argmax(&a.unary[..5], &mut LowestAction);
            assert_eq!(a.greedy(0), alone, "agent {k}");
        }
    }

    #[test]
    fn a_step_count_above_the_phases_is_refused_and_random_ties_keep_them_all() {
        let topology = pairs_within_two(2, &[(0, 1)]);
        let mut m = MaxPlus::new(0, &topology, 10).unwrap();
        let err = m.set_step_iterations(11).unwrap_err();
        assert!(err.contains("11 max-plus iterations for a step, above the phase's 10"), "{err}");
        m.set_step_iterations(3).unwrap();
        assert_eq!(m.candidates(), 4);
        m.set_step_iterations(0).unwrap();
        assert_eq!(m.candidates(), 11);
        m.set_tie_streams(vec![rand_chacha::ChaCha8Rng::seed_from_u64(1)]);
        m.set_step_iterations(3).unwrap();
        assert_eq!(m.candidates(), 11, "random ties draw at every iteration");
    }

    /// On a path 0 – 1 – 2 with all four iterations, each leaf's μ is last from the first and
    /// the middle's from the second: 6 μ instead of 16, the same actions and payoff; a μ after
    /// a neighbour's last one is refused.
    #[test]
    fn a_last_mu_is_sent_once_and_nothing_after_it_is_taken() {
        let topology = pairs_within_two(3, &[(0, 1), (1, 2)]);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(17);
        let mut table = |len: usize| -> Vec<f64> { (0..len).map(|_| rng.random_range(-1.0..1.0)).collect() };
        let mut batches: Vec<FactorBatch> = (0..3).map(|_| FactorBatch::default()).collect();
        batches.iter_mut().for_each(FactorBatch::clear);
        batches[0].push(&[0, 1], &table(25));
        batches[1].push(&[1, 2], &table(25));
        for (k, b) in batches.iter_mut().enumerate() {
            b.push(&[k as AgentId], &table(5));
            b.end_lane(0.0);
        }
        let run = |last: bool| {
            let mut agents: Vec<MaxPlus> = (0..3).map(|k| MaxPlus::new(k, &topology, 4).unwrap()).collect();
            let mut router = Router::new();
            for (a, b) in agents.iter_mut().zip(batches.clone()) {
                a.set_last_messages(last);
                a.put_local(b);
                a.start(Header::new(0, 0, 0), &[true], None, &mut router.outbox);
            }
            let mut mus = Vec::new();
            router
                .run_until_quiet(|env, out| {
                    let Endpoint::Agent(to) = env.to else { return Err("not an agent".to_string()) };
                    let Message::MaxPlus(m) = &env.msg else { return Err("not max-plus".to_string()) };
                    if let MaxPlusBody::Mu { iteration, last, .. } = m.body {
                        mus.push((m.from, to, iteration, last));
                    }
                    agents[to as usize].on_message(m, out).map_err(|e| e.to_string())
                })
                .unwrap();
            let actions: Vec<u8> = agents.iter().map(|a| a.greedy(0)).collect();
            (actions, agents[0].best_payoff(0).unwrap().to_bits(), mus, agents)
        };
        let (actions, payoff, every, _) = run(false);
        let (last_actions, last_payoff, mut once, mut agents) = run(true);
        assert_eq!((actions, payoff), (last_actions, last_payoff));
        assert_eq!(every.len(), 16);
        once.sort_unstable();
        assert_eq!(
            once,
            vec![
                (0, 1, 1, true),
                (1, 0, 1, false),
                (1, 0, 2, true),
                (1, 2, 1, false),
                (1, 2, 2, true),
                (2, 1, 1, true)
            ]
        );
        let again = MaxPlusMsg {
            header: Header::new(0, 0, 0),
            from: 0,
            to: 1,
            body: MaxPlusBody::Mu { iteration: 2, values: vec![0.0; 5], last: false },
        };
        let err = agents[1].on_message(&again, &mut Router::new().outbox).unwrap_err().to_string();
        assert!(err.contains("iteration 2 after its last, of iteration 1"), "{err}");
    }

    /// A μ is last only from the iteration after its inputs' last ones, even when a
    /// neighbour's last μ of iteration t arrives before mine of t goes out (between processes
    /// senders are not ordered). On the tree 3 – 2 – 1 – 0 with a leaf 4 at 1, agent 4's first
    /// μ to 1 is held back until 2's second, last, μ to 1 has arrived: 1's second μ to 0 reads
    /// 2's first, not its last, so it must not be marked last. The actions and payoff must be
    /// those of every iteration sent in plain order, on random tables.
    #[test]
    fn a_last_mu_that_arrives_early_does_not_make_the_next_one_last() {
        use std::collections::VecDeque;
        let topology = pairs_within_two(5, &[(0, 1), (1, 2), (2, 3), (1, 4)]);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(23);
        for case in 0..200 {
            let mut table = |len: usize| -> Vec<f64> { (0..len).map(|_| rng.random_range(-1.0..1.0)).collect() };
            let mut batches: Vec<FactorBatch> = (0..5).map(|_| FactorBatch::default()).collect();
            batches.iter_mut().for_each(FactorBatch::clear);
            for (o, m) in [(0, 1), (1, 2), (2, 3), (1, 4)] {
                batches[o as usize].push(&[o.min(m), o.max(m)], &table(25));
            }
            for (k, b) in batches.iter_mut().enumerate() {
                b.push(&[k as AgentId], &table(5));
                b.end_lane(0.0);
            }
            // (from, to, iteration) of the μ held back, and of the μ whose arrival releases it.
            type Mu = (AgentId, AgentId, u32);
            let run = |last: bool, hold: Option<(Mu, Mu)>| {
                let mut agents: Vec<MaxPlus> = (0..5).map(|k| MaxPlus::new(k, &topology, 4).unwrap()).collect();
                let mut out = Outbox::new();
                for (a, b) in agents.iter_mut().zip(batches.clone()) {
                    a.set_last_messages(last);
                    a.put_local(b);
                    a.start(Header::new(0, 0, 0), &[true], None, &mut out);
                }
                let mut queue: VecDeque<protocol::Envelope> = out.drain().collect();
                let (mut held, mut released_early) = (Vec::new(), false);
                while let Some(env) = queue.pop_front() {
                    let Endpoint::Agent(to) = env.to else { panic!("not an agent") };
                    let Message::MaxPlus(m) = &env.msg else { panic!("not max-plus") };
                    let mu = match m.body {
                        MaxPlusBody::Mu { iteration, .. } => Some((m.from, to, iteration)),
                        _ => None,
                    };
                    if hold.is_some_and(|(held_mu, _)| mu == Some(held_mu)) && !released_early {
                        held.push(env);
                        continue;
                    }
                    agents[to as usize].on_message(m, &mut out).unwrap();
                    queue.extend(out.drain());
                    if let Some((_, release)) = hold {
                        if mu == Some(release) && !held.is_empty() {
                            released_early = true;
                            held.drain(..).rev().for_each(|e| queue.push_front(e));
                        }
                    }
                }
                assert!(agents.iter().all(MaxPlus::decided), "case {case}");
                assert!(hold.is_none() || released_early, "case {case}: the held μ was never overtaken");
                let actions: Vec<u8> = agents.iter().map(|a| a.greedy(0)).collect();
                (actions, agents[0].best_payoff(0).unwrap().to_bits())
            };
            let every = run(false, None);
            assert_eq!(run(true, None), every, "case {case}");
            assert_eq!(run(true, Some(((4, 1, 1), (2, 1, 2)))), every, "case {case}: out of order");
        }
    }

    /// The unrolled 5 × 5 kernel gives the general loop's maxima bit for bit, ties, signed
    /// zeros and infinities included, and declines other sizes.
    #[test]
    fn the_unrolled_kernel_is_the_general_loop() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let pick = [0.0, -0.0, 1.5, -1.5, 2.0, f64::NEG_INFINITY, f64::INFINITY, 1e-300];
        for case in 0..2_000 {
            let mut value = || -> f64 {
                if case % 2 == 0 {
                    pick[rng.random_range(0..pick.len())]
                } else {
                    rng.random_range(-3.0..3.0)
                }
            };
            let belief: Vec<f64> = (0..5).map(|_| value()).collect();
            let p: Vec<f64> = (0..25).map(|_| value()).collect();
            let general: Vec<f64> = (0..5)
                .map(|aj| (0..5).map(|ai| belief[ai] + p[ai * 5 + aj]).fold(f64::NEG_INFINITY, f64::max))
                .collect();
            let mut out = [9.0; 5];
            assert!(max_over_rows::<5, 5>(&belief, &p, &mut out));
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&out), bits(&general), "case {case}: {belief:?} {p:?}");
        }
        let mut out = [9.0; 4];
        assert!(!max_over_rows::<5, 5>(&[0.0; 5], &[0.0; 20], &mut out));
        assert!(!max_over_rows::<5, 5>(&[0.0; 4], &[0.0; 25], &mut [0.0; 5]));
        assert_eq!(out, [9.0; 4]);
    }

    #[test]
    fn the_iterations_counted_give_the_same_actions_and_payoffs_as_all_of_them() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(29);
        let (mut shorter, mut cyclic, mut saved, mut saved_by_last, mut total) = (0, 0, 0, 0, 0);
        for case in 0..300 {
            let n = rng.random_range(2..=10usize);
            let mut pairs = Vec::new();
            for a in 0..n as AgentId {
                for b in a + 1..n as AgentId {
                    if rng.random_bool(0.5) {
                        pairs.push(if rng.random_bool(0.5) { (a, b) } else { (b, a) });
                    }
                }
            }
            let topology = pairs_within_two(n, &pairs);
            let grid = world::Grid { width: 8, height: 8 };
            let lanes = rng.random_range(1..=3);
            let cells: Vec<Vec<world::Pos>> = (0..lanes)
                .map(|_| {
                    (0..n)
                        .map(|_| world::Pos { x: rng.random_range(0..grid.width), y: rng.random_range(0..grid.height) })
                        .collect()
                })
                .collect();
            let iterations = rng.random_range(1..=12);
            let mut counter = IterationCounter::new(&topology, iterations);
            counter.clear_lanes();
            let mut distances = PairDistances::far();
            for c in &cells {
                counter.add_lane_cells(grid, c);
                distances.add_lane_cells(grid, c);
            }
            let counts = counter.counts().to_vec();
            // Every agent's functions, a pair's only in the lanes where its members are within
            // its reach (where its rules can hold); ties common, as when learning starts.
            let mut batches: Vec<FactorBatch> = (0..n).map(|_| FactorBatch::default()).collect();
            batches.iter_mut().for_each(FactorBatch::clear);
            for (l, c) in cells.iter().enumerate() {
                for (k, b) in batches.iter_mut().enumerate() {
                    for scope in &topology.scopes[k] {
                        let near = scope.len() == 1 || grid.distance(c[scope[0] as usize], c[scope[1] as usize]) <= 2;
                        if near {
                            let len = 5usize.pow(scope.len() as u32);
                            let table: Vec<f64> = (0..len).map(|_| rng.random_range(-3..3) as f64 * 0.5).collect();
                            b.push(scope, &table);
                        }
                    }
                    b.end_lane(l as f64);
                }
            }
            // The reference: every iteration, every μ sent in each.
            let d = Some(&distances);
            let (all, all_messages) = run_with(&topology, batches.clone(), lanes, iterations, d, None, false);
            let (counted, counted_messages) =
                run_with(&topology, batches.clone(), lanes, iterations, d, Some(&counts), false);
            let (all_last, _) = run_with(&topology, batches.clone(), lanes, iterations, d, None, true);
            let (counted_last, messages) = run_with(&topology, batches, lanes, iterations, d, Some(&counts), true);
            for (variant, got) in [("counted", &counted), ("last", &all_last), ("counted, last", &counted_last)] {
                for (l, (a, b)) in all.iter().zip(got).enumerate() {
                    assert_eq!(a.0, b.0, "case {case}, lane {l}, {variant}: counts {counts:?} of {iterations}");
                    assert_eq!(a.1.to_bits(), b.1.to_bits(), "case {case}, lane {l}, {variant}");
                }
            }
            shorter += usize::from(counts.iter().any(|&c| c < iterations));
            cyclic += usize::from(counts.iter().any(|&c| c == iterations && iterations > 2));
            saved += all_messages - counted_messages;
            saved_by_last += counted_messages - messages;
            total += all_messages;
        }
        assert!(shorter > 100 && cyclic > 30, "{shorter} steps with fewer iterations, {cyclic} with a cycle");
        assert!(saved > 1_000, "{saved} messages saved by the counts");
        assert!(saved_by_last > 300, "{saved_by_last} more saved by the last μ (of {total} messages)");
    }
}
