//! Learning on the way: when every owner comes before the other members of its rules in the
//! elimination order, contributions to the members' Q go along with the forward pass of
//! variable elimination and δs with the backward pass, so a training step needs no round of
//! its own. Each goes in a message of its own just ahead of the elimination's message to the
//! same agent; the transport carries the two in one frame.

use super::*;

impl Agent {
    /// Sends the eliminator's held messages, each after the learning that goes along with it
    /// (the eliminator's messages are sent as they are): before a forward message to a member
    /// of my rules, my contributions to its Q in (s, a) and in (s', a*) (a table over my scope
    /// with my best response filled in); before an assignment to an owner of rules over me, my
    /// δ. One peer's messages stay in order in one process and over iceoryx2, so a receiver
    /// has the learning before the elimination message it goes with.
    pub(super) fn release_held(&mut self, out: &mut Outbox) -> Result<(), AgentError> {
        let Some(e) = self.elim.as_mut() else { return Ok(()) };
        let mut held = std::mem::take(&mut self.held);
        e.take_held_into(&mut held);
        let decided = e.state() == VeState::Decided;
        if self.on_the_way && decided && !self.own_delta_done {
            self.own_deltas_on_the_way()?;
            self.own_delta_done = true;
        }
        let me = self.me as usize;
        for env in held.drain(..) {
            if self.on_the_way {
                let header = *env.msg.header();
                match &env.msg {
                    Message::Factors(f) if f.round == protocol::FactorRound::Bundle && self.members.contains(&f.to) => {
                        let to = f.to;
                        let mut batch = out.spares.take();
                        self.contributions_on_the_way(to, &mut batch);
                        let msg = out.spares.boxed(ContributionTables { header, from: self.me, to, batch });
                        out.send(Endpoint::Agent(to), Message::ContributionTables(msg));
                    }
                    Message::Assignment(a) if self.owners.contains(&a.to) => {
                        let to = a.to;
                        let mut lanes: Vec<f64> = out.spares.take();
                        lanes.extend(self.lanes.iter().map(|l| l.delta[me]));
                        out.send(Endpoint::Agent(to), Message::Deltas(Deltas { header, from: self.me, to, lanes }));
                    }
                    _ => {}
                }
            }
            out.push(env);
        }
        self.held = held;
        Ok(())
    }

    /// Keeps an owner's contributions to my Q, which come just before its forward message.
    pub(super) fn on_contribution_tables(&mut self, m: &mut ContributionTables) -> Result<(), AgentError> {
        let malformed =
            |what: String| AgentError::Protocol(ProtocolError::Malformed { from: Endpoint::Agent(m.from), what });
        if !self.on_the_way {
            return Err(malformed(
                "contribution tables, but this step's learning does not ride on the elimination".into(),
            ));
        }
        let n = self.lanes.len();
        m.batch.validate(&self.topology.actions, n).map_err(|e| malformed(format!("contribution tables: {e}")))?;
        if (0..n).any(|l| m.batch.lane(l).len() != 1) {
            return Err(malformed("contribution tables need one table per lane".into()));
        }
        self.got_on_the_way
            .store_once(&self.owners, m.from, std::mem::take(&mut m.batch), n, "contribution tables")
            .map_err(malformed)
    }

    /// Writes into `batch` my contributions to `to`'s Q (see [`Agent::release_held`]).
    pub(super) fn contributions_on_the_way(&mut self, to: AgentId, batch: &mut FactorBatch) {
        batch.clear();
        let (Behaviour::Rules(rules), Some(e)) = (&self.behaviour, self.elim.as_ref()) else { return };
        let np = rules.patterns();
        let actions = &self.topology.actions;
        let table = &mut self.table_scratch;
        let joints = &mut self.joint_scratch;
        for (l, lane) in self.lanes.iter().enumerate() {
            table.clear();
            let (scope, best) = e.strategy(l);
            if lane.learn == Learn::Bootstrap && lane.act {
                let values = &self.tables[lane.run as usize];
                let buckets = &self.cur_buckets[l * np..(l + 1) * np];
                // Every joint action of my scope with my best response to it.
                joints.clear();
                for (x, &b) in best.iter().enumerate() {
                    let mut joint = [0u8; MAX_AGENTS];
                    let mut rest = x;
                    for &a in scope.as_slice().iter().rev() {
                        let n = actions[a as usize] as usize;
                        joint[a as usize] = (rest % n) as u8;
                        rest /= n;
                    }
                    joint[self.me as usize] = b;
                    joints.push(joint);
                }
                table.resize(best.len(), 0.0);
                rules.for_each_active_with_each(buckets, joints, to, |k, r, s| table[k] += values[r] / s.len as f64);
                batch.push(scope.as_slice(), table);
            } else {
                batch.push(&[], &[0.0]);
            }
            batch.end_lane(lane.q_current[to as usize]);
        }
    }

    /// δ_me per lane from my contributions and those that came with the forward pass, once my
    /// action and my scope's actions are known.
    pub(super) fn own_deltas_on_the_way(&mut self) -> Result<(), AgentError> {
        let (Behaviour::Rules(rules), Some(e)) = (&self.behaviour, self.elim.as_ref()) else { return Ok(()) };
        let me = self.me as usize;
        let np = rules.patterns();
        let gamma = self.learn.gamma;
        for l in 0..self.lanes.len() {
            let joint = e.assignment()[l];
            let lane = &self.lanes[l];
            let mut q = lane.q_current[me];
            let mut q_next = 0.0;
            if lane.learn == Learn::Bootstrap {
                if let Some(p) = self.own_q_next_maximised(l) {
                    q_next = p;
                } else {
                    let values = &self.tables[lane.run as usize];
                    rules.for_each_active_with(&self.cur_buckets[l * np..(l + 1) * np], &joint, self.me, |r, s| {
                        q_next += values[r] / s.len as f64
                    });
                }
            }
            for (k, &owner) in self.owners.iter().enumerate() {
                let c = self.got_on_the_way.get(k).ok_or_else(|| {
                    AgentError::Protocol(ProtocolError::Malformed {
                        from: Endpoint::Agent(owner),
                        what: "its contribution tables did not come before its payoffs".into(),
                    })
                })?;
                q += c.constants[l];
                if lane.learn == Learn::Bootstrap {
                    let h = c.lane(l)[0];
                    let scope = crate::rules::Scope::from_sorted(h.agents());
                    if scope.as_slice().iter().any(|&a| joint[a as usize] >= self.topology.actions[a as usize]) {
                        return Err(AgentError::Protocol(ProtocolError::Malformed {
                            from: Endpoint::Agent(self.me),
                            what: format!("lane {l}: contributions over agents whose actions are not known here"),
                        }));
                    }
                    let len = scope.table_len(&self.topology.actions);
                    q_next += c.table(&h, len)[scope.index_of(&self.topology.actions, &joint)];
                }
            }
            let delta = match lane.learn {
                Learn::Nothing => 0.0,
                Learn::Bootstrap => lane.reward + gamma * q_next - q,
                Learn::Terminal => lane.reward - q,
            };
            self.lanes[l].delta[me] = delta;
        }
        Ok(())
    }
}
