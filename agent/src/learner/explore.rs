//! ε-greedy exploration: per agent, or jointly from identically seeded streams; and sending
//! the executed actions, or the strategy they follow from, to the env.

use protocol::{NO_AGENT, NUM_ACTIONS, PENDING};

use super::*;

impl Agent {
    /// Draws this step's exploration coin (and random action) of every acting lane, once per
    /// step and in lane order, whether the greedy action is known yet or not: the draws do not
    /// depend on it, so drawing early or late gives the same streams.
    fn draw_exploration(&mut self) {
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
        for lane in self.lanes.iter_mut().filter(|l| l.act) {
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
        if self.strategy_sent || !self.lanes.iter().any(|l| l.act) {
            return;
        }
        let mut actions: Vec<u8> = out.spares.take();
        actions.extend(self.lanes.iter().map(|l| l.executed));
        let mut greedy: Vec<u8> = out.spares.take();
        if self.elim.as_ref().is_some_and(|e| !e.plan().actions_to.is_empty()) {
            greedy.extend(self.lanes.iter().map(|l| if l.act { l.greedy } else { NO_ACTION }));
        }
        let mut msg = Actions::fixed(self.header, self.me, actions);
        msg.greedy = greedy;
        out.send(Endpoint::Env, Message::Actions(msg));
    }

    /// Once I have eliminated myself and wait only for later agents' actions: if in every
    /// acting lane my best response depends on at most one agent (of at most [`NUM_ACTIONS`]
    /// actions), sends it to the env as my
    /// strategy (see [`Actions`]) with my exploration drawn, so that the env need not wait for
    /// the backward pass to reach me. The backward pass still comes, for learning.
    pub(super) fn send_strategy(&mut self, out: &mut Outbox) {
        let Some(e) = self.elim.as_ref() else { return };
        if self.strategy_sent || e.state() != VeState::Eliminated {
            return;
        }
        let fits = self.lanes.iter().enumerate().filter(|(_, lane)| lane.act).all(|(l, _)| {
            let (scope, best) = e.strategy(l);
            scope.len == 0 || (scope.len == 1 && best.len() <= NUM_ACTIONS)
        });
        if !fits || !self.lanes.iter().any(|l| l.act) {
            return;
        }
        self.draw_exploration();
        let Some(e) = self.elim.as_ref() else { return };
        let (mut actions, mut greedy, mut depends, mut responses): (Vec<u8>, Vec<u8>, Vec<u8>, Vec<u8>) =
            (out.spares.take(), out.spares.take(), out.spares.take(), out.spares.take());
        for (l, lane) in self.lanes.iter().enumerate() {
            if !lane.act {
                actions.push(NO_ACTION);
                greedy.push(NO_ACTION);
                depends.push(NO_AGENT);
                continue;
            }
            let (scope, best) = e.strategy(l);
            let g = match scope.as_slice() {
                [] => {
                    depends.push(NO_AGENT);
                    best[0]
                }
                [j] => {
                    depends.push(*j);
                    responses.extend_from_slice(best);
                    // Padding for an agent with fewer actions: never read.
                    responses.extend(std::iter::repeat_n(best[0], NUM_ACTIONS - best.len()));
                    PENDING
                }
                _ => unreachable!("checked above: at most one agent"),
            };
            greedy.push(g);
            actions.push(if lane.explore != NO_ACTION { lane.explore } else { g });
        }
        let mut msg = Actions::fixed(self.header, self.me, actions);
        msg.greedy = greedy;
        msg.depends = depends;
        msg.responses = responses;
        out.send(Endpoint::Env, Message::Actions(msg));
        self.strategy_sent = true;
    }
}
