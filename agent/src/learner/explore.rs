//! ε-greedy exploration: per agent, or jointly from identically seeded streams; and sending
//! the executed actions, or the strategy they follow from, to the env.

use protocol::{NO_AGENT, PENDING};
use world::NUM_ACTIONS;

use super::*;

impl Agent {
    /// Draws this step's exploration coin (and random action) of every acting lane, once per
    /// step and in lane order, whether the greedy action is known yet or not: the draws do not
    /// depend on it, so drawing early or late gives the same streams.
    #[inline]
    pub(super) fn draw_exploration(&mut self) {
        if self.explored {
            return;
        }
        self.explored = true;
        let eps = self.learn.epsilon;
        if !self.training() || eps <= 0.0 {
            return;
        }
        let n = self.topology.agents();
        let my_actions = self.topology.actions[self.me as usize] as u32;
        for lane in self.lanes.iter_mut().filter(|l| l.act && l.trains) {
            let rng = &mut self.explore[lane.run as usize];
            match self.learn.exploration() {
                Exploration::PerAgent => {
                    if rng.random_bool(eps) {
                        lane.explore = rng.random_range(0..my_actions) as u8;
                    }
                }
                Exploration::Joint => {
                    if rng.random_bool(eps) {
                        for j in 0..n {
                            let r = rng.random_range(0..self.topology.actions[j] as u32) as u8;
                            if j == self.me as usize {
                                lane.explore = r;
                            }
                        }
                    }
                }
            }
        }
    }

    /// Once my greedy actions are known: the executed actions, sent to the env unless my
    /// strategy went there already. With agents whose strategy may depend on mine, my greedy
    /// actions go along.
    pub(super) fn act(&mut self, out: &mut Outbox) {
        self.draw_exploration();
        for lane in self.lanes.iter_mut() {
            lane.executed = if !lane.act {
                NO_ACTION
            } else if lane.explore != NO_ACTION {
                lane.explore
            } else {
                lane.greedy
            };
        }
        let ridden = self.riding && self.elim.as_ref().is_some_and(|e| e.ridden());
        if self.strategy_sent || ridden || !self.lanes.iter().any(|l| l.act) {
            return;
        }
        let mut actions: Vec<u8> = out.spares.take();
        actions.extend(self.lanes.iter().map(|l| l.executed));
        // Strategies that rode to me (whether mine may ride or not): their actions go with mine.
        let (carries, carried) = self.elim.as_ref().map_or((0, &[][..]), |e| e.carried());
        if carries != 0 {
            // The carried agents' greedy actions matter only to strategies sent to the env.
            let n = self.lanes.len();
            if self.strategies {
                actions.extend_from_slice(carried);
            } else {
                carried.chunks_exact(2 * n.max(1)).for_each(|c| actions.extend_from_slice(&c[..n]));
            }
        }
        let mut msg = Actions::fixed(self.header, self.me, actions);
        msg.carries = carries;
        msg.carries_greedy = self.strategies && carries != 0;
        if self.strategies && self.elim.as_ref().is_some_and(|e| !e.plan().actions_to.is_empty()) {
            msg.strategy = out.spares.take();
            msg.strategy.extend(self.lanes.iter().map(|l| if l.act { l.greedy } else { NO_ACTION }));
        }
        out.send(Endpoint::Env, Message::Actions(msg));
    }

    /// Once I have eliminated myself and wait only for later agents' actions: if in every
    /// acting lane my best response depends on at most one agent (of at most [`NUM_ACTIONS`]
    /// actions), sends it to the env as my
    /// strategy (see [`Actions`]) with my exploration drawn, so that the env need not wait for
    /// the backward pass to reach me. The backward pass still comes, for learning.
    pub(super) fn send_strategy(&mut self, out: &mut Outbox) {
        if !self.strategies || self.strategy_sent {
            return;
        }
        let Some(e) = self.elim.as_ref() else { return };
        if e.state() != VeState::Eliminated || !self.lanes.iter().any(|l| l.act) || e.ridden() || e.carrying() {
            // A strategy that rode on, or one that others' strategies ride on: its actions go
            // with the actions of the agent that fixes them.
            return;
        }
        // Greedy actions, dependencies, then the responses (see `Actions::strategy`).
        let n = self.lanes.len();
        let mut strategy: Vec<u8> = out.spares.take();
        strategy.resize(2 * n, NO_ACTION);
        for (l, lane) in self.lanes.iter().enumerate() {
            strategy[n + l] = NO_AGENT;
            if !lane.act {
                continue;
            }
            let (scope, best) = e.strategy(l);
            match scope.as_slice() {
                [] => strategy[l] = best[0],
                [j] if best.len() <= NUM_ACTIONS => {
                    strategy[l] = PENDING;
                    strategy[n + l] = *j;
                    strategy.extend_from_slice(best);
                    // Padding for an agent with fewer actions: never read.
                    strategy.extend(std::iter::repeat_n(best[0], NUM_ACTIONS - best.len()));
                }
                _ => {
                    // A best response to several agents: the actions go when they are known.
                    out.spares.give(strategy);
                    return;
                }
            }
        }
        self.draw_exploration();
        let mut actions: Vec<u8> = out.spares.take();
        actions.extend(self.lanes.iter().zip(&strategy).map(|(lane, &g)| {
            if !lane.act {
                NO_ACTION
            } else if lane.explore != NO_ACTION {
                lane.explore
            } else {
                g
            }
        }));
        let mut msg = Actions::fixed(self.header, self.me, actions);
        msg.strategy = strategy;
        out.send(Endpoint::Env, Message::Actions(msg));
        self.strategy_sent = true;
    }
}
