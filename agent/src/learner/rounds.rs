//! The separate learning rounds, when learning cannot ride on the elimination messages (and
//! for the mixed-values target of distributed value functions): decisions a*_i to the owners,
//! contributions to Q_i(s', a*) back to the members, δ_i to the owners.

use super::*;

/// One learning round's messages of a step: a slot per possible sender (in the order of the
/// round's sender list), and which slots are filled as bits, so that waiting, reading and
/// emptying them visit only the filled ones (with 16 predators a round has 15 possible
/// senders, most of them out of reach in a given step).
#[derive(Clone, Debug)]
pub(super) struct Slots<T> {
    slots: Vec<Option<T>>,
    filled: u32,
}

impl<T> Slots<T> {
    /// Empty slots for `senders` senders (fewer than [`MAX_AGENTS`]).
    pub(super) fn new(senders: usize) -> Slots<T> {
        debug_assert!(senders < MAX_AGENTS);
        Slots { slots: (0..senders).map(|_| None).collect(), filled: 0 }
    }

    /// Drops from `pending` the slots whose message has come, and says whether any is still
    /// due.
    pub(super) fn still_pending(&self, pending: &mut u32) -> bool {
        *pending &= !self.filled;
        *pending != 0
    }

    /// Slot `k`'s message, if it has come.
    pub(super) fn get(&self, k: usize) -> Option<&T> {
        self.slots.get(k).and_then(Option::as_ref)
    }

    /// The messages that have come, in slot order.
    pub(super) fn iter(&self) -> impl Iterator<Item = &T> {
        self.iter_slots().map(|(_, m)| m)
    }

    /// The messages that have come with their slots, in slot order.
    #[inline]
    pub(super) fn iter_slots(&self) -> impl Iterator<Item = (usize, &T)> {
        let mut bits = self.filled;
        std::iter::from_fn(move || {
            while bits != 0 {
                let k = bits.trailing_zeros() as usize;
                bits &= bits - 1;
                if let Some(m) = &self.slots[k] {
                    return Some((k, m));
                }
            }
            None
        })
    }
}

/// What a learning message carries, per lane.
pub(super) trait LaneCount {
    /// How many lanes.
    fn lane_count(&self) -> usize;
}

impl<U> LaneCount for Vec<U> {
    fn lane_count(&self) -> usize {
        self.len()
    }
}

impl LaneCount for FactorBatch {
    fn lane_count(&self) -> usize {
        self.lanes()
    }
}

impl<T: LaneCount> Slots<T> {
    /// Keeps one learning message's lanes in the slot of its sender, which must be one of
    /// `senders`, send once per step, and carry `lanes` lanes.
    pub(super) fn store_once(
        &mut self,
        senders: &[AgentId],
        from: AgentId,
        data: T,
        lanes: usize,
        what: &str,
    ) -> Result<(), String> {
        let k = senders
            .iter()
            .position(|&a| a == from)
            .ok_or_else(|| format!("no {what} are expected from agent {from}"))?;
        if data.lane_count() != lanes {
            return Err(format!("{what} for {} lanes, the step has {lanes}", data.lane_count()));
        }
        if self.slots[k].replace(data).is_some() {
            return Err(format!("{what} sent twice in one step"));
        }
        self.filled |= 1 << k;
        Ok(())
    }
}

impl<T: Spare> Slots<T> {
    /// Empties the filled slots, handing what they held to `spares`. Inlined: it runs for
    /// every round every step, mostly with nothing filled (a call cost 1.5% of a step).
    #[inline]
    pub(super) fn recycle(&mut self, spares: &mut Spares) {
        while self.filled != 0 {
            let k = self.filled.trailing_zeros() as usize;
            self.filled &= self.filled - 1;
            if let Some(v) = self.slots[k].take() {
                spares.give(v);
            }
        }
    }
}

/// The peers of a learning round, ascending (a message slot each, in this order), and the
/// same as bits, so that a step visits only the peers a message is due to or from (with 16
/// predators a round has 15 possible peers, most of them out of reach in a given step).
#[derive(Clone, Debug, Default)]
pub(super) struct Peers {
    ids: Vec<AgentId>,
    bits: u32,
}

impl Peers {
    /// The peers `ids`, ascending and each once.
    pub(super) fn new(ids: Vec<AgentId>) -> Peers {
        debug_assert!(ids.windows(2).all(|w| w[0] < w[1]) && ids.len() < MAX_AGENTS);
        let bits = ids.iter().fold(0, |b, &a| b | 1 << a);
        Peers { ids, bits }
    }

    /// Those of `agents` (bits) that are peers, ascending: the order of [`Peers::new`]'s list.
    pub(super) fn among(&self, agents: u32) -> protocol::Bits {
        protocol::Bits(self.bits & agents)
    }

    /// The slot of peer `a`: its place in the list.
    pub(super) fn slot(&self, a: AgentId) -> usize {
        (self.bits & ((1u32 << a) - 1)).count_ones() as usize
    }

    /// The slots of those of `agents` (bits) that are peers, as bits.
    pub(super) fn slots(&self, agents: u32) -> u32 {
        self.among(agents).fold(0, |slots, a| slots | 1 << self.slot(a))
    }
}

impl std::ops::Deref for Peers {
    type Target = [AgentId];
    fn deref(&self) -> &[AgentId] {
        &self.ids
    }
}

impl Agent {
    /// The own rules' part of Q_me(s', a*) — used by the mixed-values target, where the own rules
    /// are all of Q_me.
    pub(super) fn own_next_value(&self, l: usize) -> f64 {
        let Behaviour::Rules(rules) = &self.behaviour else { return 0.0 };
        let lane = &self.lanes[l];
        if lane.learn != Learn::Bootstrap || lane.greedy == NO_ACTION {
            return 0.0;
        }
        if let Some(p) = self.own_q_next_maximised(l) {
            return p;
        }
        let np = rules.patterns();
        let mut joint = [0u8; MAX_AGENTS];
        joint[self.me as usize] = lane.greedy;
        let table = &self.tables[lane.run as usize];
        let mut v = 0.0;
        rules.for_each_active(&self.cur_buckets[l * np..(l + 1) * np], &joint, |r, scope| {
            v += table[r] / scope.len as f64;
        });
        v
    }

    pub(super) fn send_decisions(&mut self, out: &mut Outbox) {
        if self.decision_to.is_empty() {
            return;
        }
        let mut lanes: Vec<LaneDecision> = out.spares.take();
        lanes.extend((0..self.lanes.len()).map(|l| LaneDecision {
            greedy: self.lanes[l].greedy,
            value: if self.learn.target == Target::MixedValues { self.own_next_value(l) } else { 0.0 },
        }));
        for to in self.decision_to.among(self.decisions_to_owners_due()) {
            let lanes = out.spares.copy_of(&lanes);
            out.send(
                Endpoint::Agent(to),
                Message::Decisions(Decisions { header: self.header, from: self.me, to, lanes }),
            );
        }
        out.spares.give(lanes);
    }

    pub(super) fn send_contributions(&mut self, out: &mut Outbox) {
        let Behaviour::Rules(rules) = &self.behaviour else { return };
        let np = rules.patterns();
        let sparse = self.learn.target == Target::Sparse;
        let nscopes = rules.scopes.len();
        self.edge_next.clear();
        if self.learn.update == Update::Edge {
            self.edge_next.resize(self.lanes.len() * nscopes, 0.0);
        }
        for l in 0..self.lanes.len() {
            let lane = &self.lanes[l];
            if lane.learn != Learn::Bootstrap || !sparse {
                continue;
            }
            // a* restricted to my rules' members: mine and the decisions I received.
            let mut joint = [0u8; MAX_AGENTS];
            joint[self.me as usize] = lane.greedy;
            for (k, d) in self.got_decisions.iter_slots() {
                joint[self.decision_from[k] as usize] = d[l].greedy;
            }
            if sparse {
                // What the decisions not sent would have said (see `Agent::decisions_due`).
                let by_maximiser = self.near.as_owner & self.actions_by_maximiser.from_members;
                for j in self.decision_from.among(by_maximiser) {
                    if self.got_decisions.get(self.decision_from.slot(j)).is_none() {
                        joint[j as usize] = match (&self.elim, &self.maxplus) {
                            (Some(e), _) => e.assignment()[l][j as usize],
                            (None, Some(m)) => m.action_of(l, j),
                            (None, None) => NO_ACTION,
                        };
                    }
                }
            }
            if self.members.iter().chain(std::iter::once(&self.me)).any(|&j| joint[j as usize] == NO_ACTION) {
                continue;
            }
            let table = &self.tables[lane.run as usize];
            let mut q = [0.0; MAX_AGENTS];
            let edge = self.learn.update == Update::Edge;
            let edge_next: &mut [f64] =
                if edge { &mut self.edge_next[l * nscopes..(l + 1) * nscopes] } else { &mut [] };
            rules.for_each_active_scoped(&self.cur_buckets[l * np..(l + 1) * np], &joint, |r, s, scope| {
                let share = table[r] / scope.len as f64;
                for &i in scope.as_slice() {
                    q[i as usize] += share;
                }
                if edge {
                    edge_next[s as usize] += table[r];
                }
            });
            self.lanes[l].q_next = q;
        }
        // |Γ| counts: per lane, the member sets over two agents with an active rule in (s, a).
        let counts = &mut self.edge_counts;
        counts.clear();
        if self.learn.update != Update::Rule {
            let mut pair_scopes: smallvec::SmallVec<[u16; 16]> = smallvec::SmallVec::new();
            for lane in self.lanes.iter_mut() {
                pair_scopes.clear();
                for &(_, s) in &self.active_rules[lane.active_start as usize..lane.active_end as usize] {
                    if rules.scopes[s as usize].len == 2 && !pair_scopes.contains(&s) {
                        pair_scopes.push(s);
                    }
                }
                let mut edges = [0u32; MAX_AGENTS];
                for &s in &pair_scopes {
                    for &i in rules.scopes[s as usize].as_slice() {
                        edges[i as usize] += 1;
                    }
                }
                lane.own_edges = edges[self.me as usize];
                counts.push(edges);
            }
        }
        for to in self.members.among(self.contributions_to_members_due()) {
            let deltas_wanted = self.deltas_wanted.from_members >> to & 1 != 0;
            let mut lanes: Vec<LaneContribution> = out.spares.take();
            lanes.extend(self.lanes.iter().enumerate().map(|(l, lane)| LaneContribution {
                current: lane.q_current[to as usize],
                next: lane.q_next[to as usize],
                edges: self.edge_counts.get(l).map_or(0, |c| c[to as usize]),
            }));
            out.send(
                Endpoint::Agent(to),
                Message::Contributions(Contributions { header: self.header, from: self.me, to, deltas_wanted, lanes }),
            );
        }
    }

    pub(super) fn send_deltas(&mut self, out: &mut Outbox) {
        let me = self.me as usize;
        let gamma = self.learn.gamma;
        let n = self.topology.agents() as f64;
        let mut deltas: Vec<f64> = out.spares.take();
        for l in 0..self.lanes.len() {
            let lane = &self.lanes[l];
            let mut q = lane.q_current[me];
            let mut q_next = lane.q_next[me];
            let mut edges = lane.own_edges;
            for c in self.got_contributions.iter() {
                q += c[l].current;
                q_next += c[l].next;
                edges += c[l].edges;
            }
            if self.learn.target == Target::MixedValues {
                // f(i, j) = 1/n for every agent j, including i.
                let mut sum = self.own_next_value(l);
                for d in self.got_decisions.iter() {
                    sum += d[l].value;
                }
                q_next = sum / n;
            }
            let delta = match lane.learn {
                Learn::Nothing => 0.0,
                Learn::Bootstrap => lane.reward + gamma * q_next - q,
                Learn::Terminal => lane.reward - q,
            };
            // The 2006 updates: what a pairwise rule of mine or of my owners learns from me.
            let share = match self.learn.update {
                Update::Rule => delta,
                _ if edges == 0 || lane.learn == Learn::Nothing => delta,
                Update::Agent => delta / edges as f64,
                Update::Edge => lane.reward / edges as f64,
            };
            self.lanes[l].delta[me] = delta;
            self.lanes[l].own_share = share;
            deltas.push(share);
        }
        for to in self.owners.among(self.deltas_to_owners_due()) {
            let lanes = out.spares.copy_of(&deltas);
            out.send(Endpoint::Agent(to), Message::Deltas(Deltas { header: self.header, from: self.me, to, lanes }));
        }
        out.spares.give(deltas);
    }
}
