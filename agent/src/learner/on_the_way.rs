//! Learning on the way: when every owner comes before the other members of its rules in the
//! elimination order, contributions to the members' Q ride on the forward pass of variable
//! elimination and δs on the backward pass, so a training step needs no other message.

use super::*;

impl Agent {
    /// Adds learning to the eliminator's held messages and sends them: contributions to the
    /// forward pass (my share of the receiver's Q in (s, a), and in (s', a*) as a table over my
    /// scope with my best response filled in), my δ to the backward pass.
    pub(super) fn release_held(&mut self, out: &mut Outbox) -> Result<(), AgentError> {
        let Some(e) = self.elim.as_mut() else { return Ok(()) };
        let mut held = std::mem::take(&mut self.held);
        e.take_held_into(&mut held);
        let decided = e.state() == VeState::Decided;
        if self.on_the_way && decided && !self.own_delta_done {
            self.own_deltas_on_the_way()?;
            self.own_delta_done = true;
        }
        for mut env in held.drain(..) {
            match &mut env.msg {
                Message::Factors(f) if self.members.contains(&f.to) => {
                    self.contributions_on_the_way(f.to, &mut f.contributions);
                }
                Message::Assignment(a) if self.owners.contains(&a.to) => {
                    a.deltas.clear();
                    a.deltas.extend(self.lanes.iter().map(|l| l.delta[self.me as usize]));
                }
                _ => {}
            }
            out.push(env);
        }
        self.held = held;
        Ok(())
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
                let values = &self.tables[lane.run as usize];
                rules.for_each_active_with(&self.cur_buckets[l * np..(l + 1) * np], &joint, self.me, |r, s| {
                    q_next += values[r] / s.len as f64
                });
            }
            for c in self.got_on_the_way.iter() {
                let c = c.as_ref().ok_or_else(|| {
                    AgentError::Protocol(ProtocolError::Malformed {
                        from: Endpoint::Agent(self.me),
                        what: "an owner's contributions did not come with its payoffs".into(),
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
