//! Max-plus (payoff propagation; Kok & Vlassis, JMLR 2006) as a message-driven state machine
//! per agent, on a pairwise coordination graph: an approximate maximiser whose messages are one
//! value per action of the receiver, however densely the agents coordinate.
//!
//! For agent `i` with local payoff `f_i` and pairwise payoffs `f_ij` towards its neighbours
//! `Γ(i)`, one iteration sends every neighbour `j`
//!
//! `μ_ij(a_j) = max_{a_i} [ f_i(a_i) + f_ij(a_i, a_j) + Σ_{k ∈ Γ(i)∖{j}} μ_ki(a_i) ] − c_ij`
//!
//! with `c_ij` the mean of the message (normalisation, so values stay bounded on cycles), all
//! agents in lockstep on the previous iteration's messages (deterministic). After iteration `t`,
//! `a_i^t = argmax g_i` with `g_i(a_i) = f_i(a_i) + Σ_j μ_ji(a_i)` (ties to the lowest action).
//! On a tree the joint action is optimal once the messages have crossed it.
//!
//! **Anytime** without a global payoff per iteration: after the last iteration every agent
//! sends its actions of all iterations to the owners of the payoff functions it is in; each
//! agent evaluates the functions it owns at every iteration's joint action and sends those
//! payoffs to agent 0, which sums them, picks the best iteration (the earliest of equals) and
//! tells everyone, who then play their action of that iteration.
//!
//! Each agent holds only its own functions (conditioned tables: the owner of a function over
//! two agents shares its table with the other one, never its rules).

use protocol::{AgentId, Endpoint, Header, MaxPlusBody, MaxPlusMsg, Message, Outbox};

/// The most iterations of one decision (each agent keeps its action of every iteration).
pub const MAX_ITERATIONS: u32 = 100_000;

/// A conditioned payoff function: a table over ascending agents (row-major, first agent
/// slowest; the empty scope is a constant).
#[derive(Clone, Debug, PartialEq)]
pub struct Factor {
    /// The agents, ascending.
    pub scope: Vec<AgentId>,
    /// The table.
    pub table: Vec<f64>,
}

/// Where an agent stands.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Stage {
    /// Waiting for the tables shared with it.
    Shares,
    /// Waiting for the messages of this iteration.
    Iterate(u32),
    /// Waiting for the action histories of the members of its functions.
    Histories,
    /// Agent 0: waiting for every agent's payoffs.
    Payoffs,
    /// Waiting for the best iteration.
    Best,
    /// Decided.
    Done,
}

/// One agent's part of max-plus (one decision).
pub struct MaxPlusAgent {
    me: AgentId,
    header: Header,
    actions: Vec<u8>,
    iterations: u32,
    /// The functions it owns (evaluated for the anytime choice).
    owned: Vec<Factor>,
    /// f_me, summed over every function over {me} (own and shared).
    unary: Vec<f64>,
    /// Neighbours, ascending, and per neighbour the sum of the functions over {me, j} as a
    /// table [a_me][a_j].
    neighbours: Vec<AgentId>,
    pair: Vec<Vec<f64>>,
    /// Shares still expected.
    shares_due: usize,
    /// Per neighbour: the messages of the current and of the next iteration.
    mu_now: Vec<Option<Vec<f64>>>,
    mu_next: Vec<Option<Vec<f64>>>,
    /// My action after every iteration so far.
    history: Vec<u8>,
    /// Per agent whose actions my functions need: its history.
    histories: Vec<Option<Vec<u8>>>,
    histories_due: Vec<AgentId>,
    /// Agent 0: per agent, its payoffs per iteration.
    payoffs: Vec<Option<Vec<f64>>>,
    /// Agents that must hear my history (owners of functions I am in).
    history_to: Vec<AgentId>,
    stage: Stage,
    decision: Option<u8>,
    best_payoff: Option<f64>,
}

impl MaxPlusAgent {
    /// Agent `me` among agents with `actions` actions each, owning `owned`; `scopes[k]` are the
    /// scopes of agent k's functions (what every agent knows of the others). Functions over
    /// more than two agents are refused: max-plus here runs on pairwise graphs.
    pub fn new(
        me: AgentId,
        actions: &[u8],
        owned: Vec<Factor>,
        scopes: &[Vec<Vec<AgentId>>],
        iterations: u32,
        header: Header,
    ) -> Result<MaxPlusAgent, String> {
        let n = actions.len();
        if iterations == 0 || iterations > MAX_ITERATIONS {
            return Err(format!("max-plus needs 1..={MAX_ITERATIONS} iterations, not {iterations}"));
        }
        for (k, s) in scopes.iter().enumerate() {
            if let Some(big) = s.iter().find(|s| s.len() > 2) {
                return Err(format!(
                    "agent {k} has a payoff function over {} agents {big:?}: max-plus here runs on pairwise \
                     coordination graphs (functions over at most two agents); use variable elimination",
                    big.len()
                ));
            }
        }
        let me_u = me as usize;
        let mut neighbours: Vec<AgentId> = scopes
            .iter()
            .flatten()
            .filter(|s| s.len() == 2 && s.contains(&me))
            .map(|s| if s[0] == me { s[1] } else { s[0] })
            .collect();
        neighbours.sort_unstable();
        neighbours.dedup();
        let shares_due = scopes
            .iter()
            .enumerate()
            .filter(|&(k, _)| k != me_u)
            .map(|(_, s)| s.iter().filter(|s| s.contains(&me)).count())
            .sum();
        // Who must hear my history: owners (other than me) of functions with me and another.
        let mut history_to: Vec<AgentId> = scopes
            .iter()
            .enumerate()
            .filter(|&(k, s)| k != me_u && s.iter().any(|s| s.contains(&me)))
            .map(|(k, _)| k as AgentId)
            .collect();
        history_to.sort_unstable();
        // Whose histories my functions need.
        let mut histories_due: Vec<AgentId> = owned.iter().flat_map(|f| f.scope.clone()).filter(|&a| a != me).collect();
        histories_due.sort_unstable();
        histories_due.dedup();
        let mut a = MaxPlusAgent {
            me,
            header,
            actions: actions.to_vec(),
            iterations,
            unary: vec![0.0; actions[me_u] as usize],
            pair: neighbours
                .iter()
                .map(|&j| vec![0.0; actions[me_u] as usize * actions[j as usize] as usize])
                .collect(),
            mu_now: vec![None; neighbours.len()],
            mu_next: vec![None; neighbours.len()],
            neighbours,
            shares_due,
            owned: Vec::new(),
            history: Vec::with_capacity(iterations as usize),
            histories: vec![None; n],
            histories_due,
            payoffs: vec![None; n],
            history_to,
            stage: Stage::Shares,
            decision: None,
            best_payoff: None,
        };
        for f in &owned {
            a.check(f)?;
            a.absorb(&f.scope, &f.table);
        }
        a.owned = owned;
        Ok(a)
    }

    fn check(&self, f: &Factor) -> Result<(), String> {
        let len: usize = f.scope.iter().map(|&a| self.actions.get(a as usize).map_or(0, |&c| c as usize)).product();
        if f.scope.windows(2).any(|w| w[0] >= w[1]) || f.table.len() != len || f.scope.len() > 2 {
            return Err(format!("agent {}: a payoff function over {:?} of {} values", self.me, f.scope, f.table.len()));
        }
        Ok(())
    }

    /// Adds a function over `scope` (which contains me, or is empty) to my local payoffs.
    fn absorb(&mut self, scope: &[AgentId], table: &[f64]) {
        let me = self.me;
        match scope {
            [a] if *a == me => self.unary.iter_mut().zip(table).for_each(|(u, v)| *u += v),
            [a, b] if *a == me || *b == me => {
                let j = if *a == me { *b } else { *a };
                let Some(k) = self.neighbours.iter().position(|&x| x == j) else { return };
                let (ni, nj) = (self.actions[me as usize] as usize, self.actions[j as usize] as usize);
                let p = &mut self.pair[k];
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

    /// The action decided, once done.
    pub fn decision(&self) -> Option<u8> {
        self.decision
    }

    /// Agent 0, once done: the payoff of the chosen joint action.
    pub fn best_payoff(&self) -> Option<f64> {
        self.best_payoff
    }

    fn send(&self, to: AgentId, body: MaxPlusBody, out: &mut Outbox) {
        out.send(Endpoint::Agent(to), Message::MaxPlus(MaxPlusMsg { header: self.header, from: self.me, to, body }));
    }

    /// Starts the decision: shares the tables of my functions with their other members.
    pub fn start(&mut self, out: &mut Outbox) {
        for f in &self.owned {
            for &a in f.scope.iter().filter(|&&a| a != self.me) {
                self.send(a, MaxPlusBody::Share { scope: f.scope.clone(), table: f.table.clone() }, out);
            }
        }
        self.advance(out);
    }

    /// The message to neighbour `k` (index into `neighbours`) from the messages of `mu`.
    fn message_to(&self, k: usize, mu: &[Option<Vec<f64>>]) -> Vec<f64> {
        let j = self.neighbours[k];
        let (ni, nj) = (self.actions[self.me as usize] as usize, self.actions[j as usize] as usize);
        let mut belief = self.unary.clone();
        for (m, msg) in mu.iter().enumerate() {
            if m != k {
                if let Some(v) = msg {
                    belief.iter_mut().zip(v).for_each(|(b, x)| *b += x);
                }
            }
        }
        let p = &self.pair[k];
        let mut out: Vec<f64> = (0..nj)
            .map(|aj| (0..ni).map(|ai| belief[ai] + p[ai * nj + aj]).fold(f64::NEG_INFINITY, f64::max))
            .collect();
        let mean = out.iter().sum::<f64>() / nj as f64;
        out.iter_mut().for_each(|x| *x -= mean);
        out
    }

    fn local_action(&self) -> u8 {
        let mut g = self.unary.clone();
        for v in self.mu_now.iter().flatten() {
            g.iter_mut().zip(v).for_each(|(b, x)| *b += x);
        }
        // Ties to the lowest action, as VE.
        let mut best = 0;
        for (a, &v) in g.iter().enumerate() {
            if v > g[best] {
                best = a;
            }
        }
        best as u8
    }

    fn advance(&mut self, out: &mut Outbox) {
        loop {
            match self.stage {
                Stage::Shares => {
                    if self.shares_due > 0 {
                        return;
                    }
                    let none = vec![None; self.neighbours.len()];
                    for k in 0..self.neighbours.len() {
                        let values = self.message_to(k, &none);
                        self.send(self.neighbours[k], MaxPlusBody::Mu { iteration: 1, values }, out);
                    }
                    self.stage = Stage::Iterate(1);
                }
                Stage::Iterate(t) => {
                    if self.mu_now.iter().any(Option::is_none) {
                        return;
                    }
                    self.history.push(self.local_action());
                    if t < self.iterations {
                        for k in 0..self.neighbours.len() {
                            let values = self.message_to(k, &self.mu_now);
                            self.send(self.neighbours[k], MaxPlusBody::Mu { iteration: t + 1, values }, out);
                        }
                        self.mu_now = std::mem::replace(&mut self.mu_next, vec![None; self.neighbours.len()]);
                        self.stage = Stage::Iterate(t + 1);
                    } else {
                        for &o in &self.history_to {
                            self.send(o, MaxPlusBody::History { actions: self.history.clone() }, out);
                        }
                        self.stage = Stage::Histories;
                    }
                }
                Stage::Histories => {
                    if self.histories_due.iter().any(|&a| self.histories[a as usize].is_none()) {
                        return;
                    }
                    let payoffs: Vec<f64> = (0..self.iterations as usize).map(|t| self.owned_payoff(t)).collect();
                    if self.me == 0 {
                        self.payoffs[0] = Some(payoffs);
                        self.stage = Stage::Payoffs;
                    } else {
                        self.send(0, MaxPlusBody::Payoffs { values: payoffs }, out);
                        self.stage = Stage::Best;
                    }
                }
                Stage::Payoffs => {
                    if self.payoffs.iter().any(Option::is_none) {
                        return;
                    }
                    let total = |t: usize| self.payoffs.iter().flatten().map(|p| p[t]).sum::<f64>();
                    let mut best = 0;
                    for t in 1..self.iterations as usize {
                        if total(t) > total(best) {
                            best = t;
                        }
                    }
                    self.best_payoff = Some(total(best));
                    for a in 1..self.actions.len() as AgentId {
                        self.send(a, MaxPlusBody::Best { iteration: best as u32 + 1 }, out);
                    }
                    self.decision = Some(self.history[best]);
                    self.stage = Stage::Done;
                }
                Stage::Best | Stage::Done => return,
            }
        }
    }

    /// The payoff of my functions at the joint action of iteration `t` (0-based).
    fn owned_payoff(&self, t: usize) -> f64 {
        let action = |a: AgentId| -> usize {
            if a == self.me {
                self.history[t] as usize
            } else {
                self.histories[a as usize].as_ref().map_or(0, |h| h[t] as usize)
            }
        };
        self.owned
            .iter()
            .map(|f| {
                let idx = f.scope.iter().fold(0, |i, &a| i * self.actions[a as usize] as usize + action(a));
                f.table[idx]
            })
            .sum()
    }

    /// Handles a max-plus message for this agent.
    pub fn on_message(&mut self, m: &MaxPlusMsg, out: &mut Outbox) -> Result<(), String> {
        let from = m.from;
        let bad = |what: String| Err(format!("agent {}: max-plus message from {from}: {what}", self.me));
        if m.to != self.me || from as usize >= self.actions.len() {
            return bad(format!("addressed to {}", m.to));
        }
        match &m.body {
            MaxPlusBody::Share { scope, table } => {
                if self.stage != Stage::Shares || self.shares_due == 0 {
                    return bad("a table after all were shared".into());
                }
                let f = Factor { scope: scope.clone(), table: table.clone() };
                if !scope.contains(&self.me) || !scope.iter().all(|&a| a == self.me || self.neighbours.contains(&a)) {
                    return bad(format!("a function over {scope:?} that is not mine"));
                }
                self.check(&f)?;
                self.absorb(scope, table);
                self.shares_due -= 1;
            }
            MaxPlusBody::Mu { iteration, values } => {
                let Some(k) = self.neighbours.iter().position(|&j| j == from) else {
                    return bad("not a neighbour".into());
                };
                if values.len() != self.actions[self.me as usize] as usize || values.iter().any(|v| !v.is_finite()) {
                    return bad(format!("a message of {} values", values.len()));
                }
                let slot = match self.stage {
                    Stage::Shares if *iteration == 1 => &mut self.mu_now[k],
                    Stage::Iterate(t) if *iteration == t => &mut self.mu_now[k],
                    Stage::Iterate(t) if *iteration == t + 1 => &mut self.mu_next[k],
                    _ => return bad(format!("iteration {iteration} at {:?}", self.stage)),
                };
                if slot.replace(values.clone()).is_some() {
                    return bad(format!("iteration {iteration} twice"));
                }
            }
            MaxPlusBody::History { actions } => {
                if actions.len() != self.iterations as usize
                    || actions.iter().any(|&a| a >= self.actions[from as usize])
                    || self.histories[from as usize].replace(actions.clone()).is_some()
                {
                    return bad("a bad or second history".into());
                }
            }
            MaxPlusBody::Payoffs { values } => {
                if self.me != 0
                    || values.len() != self.iterations as usize
                    || self.payoffs[from as usize].replace(values.clone()).is_some()
                {
                    return bad("payoffs not for agent 0 or twice".into());
                }
            }
            MaxPlusBody::Best { iteration } => {
                if self.stage != Stage::Best || *iteration == 0 || *iteration > self.iterations || from != 0 {
                    return bad(format!("best iteration {iteration} at {:?}", self.stage));
                }
                self.decision = Some(self.history[*iteration as usize - 1]);
                self.stage = Stage::Done;
            }
        }
        self.advance(out);
        Ok(())
    }
}
