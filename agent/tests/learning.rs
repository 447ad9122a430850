//! The learner against the paper: the worked example of Fig. 3, and Eq. 10 on the IL, MDP and
//! §4 rule sets giving the textbook updates (Eq. 2, Eq. 4, Eq. 5). The agents are driven only
//! through their messages, by the in-process router, with the test standing in for the env.

use std::sync::Arc;

use agent::generators::{paper_rules, Method, RuleConfig};
use agent::learner::{Agent, Behaviour, LearnConfig};
use agent::rules::{CompiledRules, RuleSet, ValueRule};
use agent::ve::Topology;
use protocol::{
    Actions, Endpoint, Header, LaneObservation, LaneSpec, Learn, Message, Node, Observations, Outbox, PhaseKind,
    PhaseStart, Router, NO_ACTION, NO_AGENT,
};
use world::{AgentId, Feature, Grid, Observation, Offset, Pos, WorldConfig, MAX_AGENTS, NUM_ACTIONS};

const RUN: u64 = 42;

/// The messages delivered to the agents in a step, in order: (sender, receiver, kind).
type Delivered = Vec<(Endpoint, AgentId, &'static str)>;

struct Harness {
    agents: Vec<Agent>,
    compiled: Vec<Arc<CompiledRules>>,
    router: Router,
    actions: Vec<Vec<u8>>,
    /// The agents that sent the env their strategy in the last step.
    strategies: Vec<AgentId>,
    /// Last step: per agent, the agent whose message carried its actions to the env.
    carried_by: Vec<Option<AgentId>>,
}

impl Harness {
    fn new(world: &WorldConfig, sets: Vec<RuleSet>, actions: u8, learn: LearnConfig) -> Harness {
        let n = sets.len();
        let counts = vec![actions; n];
        let compiled: Vec<Arc<CompiledRules>> = sets
            .iter()
            .enumerate()
            .map(|(k, s)| Arc::new(CompiledRules::compile(k as AgentId, s, &counts, &world.view()).unwrap()))
            .collect();
        let topology = Topology::of(counts, &compiled);
        let agents = (0..n)
            .map(|k| {
                Agent::new(
                    k as AgentId,
                    RUN,
                    7,
                    0,
                    1,
                    world.clone(),
                    2,
                    learn.clone(),
                    Behaviour::Rules(compiled[k].clone()),
                    topology.clone(),
                )
                .unwrap()
            })
            .map(|mut a: Agent| {
                a.set_strategies(true);
                a
            })
            .collect();
        let mut h = Harness {
            agents,
            compiled,
            router: Router::new(),
            actions: vec![vec![]; n],
            strategies: vec![],
            carried_by: vec![],
        };
        let start = Message::PhaseStart(PhaseStart {
            header: Header::new(RUN, 0, 0),
            stages: vec![PhaseKind::Train { episodes: 1, max_steps: 0 }],
            order: (0..n as AgentId).collect(),
            lanes: vec![LaneSpec { run: 0, stage: 0, start: None, seed: 0 }],
        });
        for a in h.agents.iter_mut() {
            let mut out = Outbox::new();
            a.on_message(&mut start.clone(), &mut out).unwrap();
            assert!(out.is_empty());
        }
        h
    }

    /// Strategies ride with VE's forward messages, or go to the env (the default).
    fn set_riding(&mut self, on: bool) {
        for a in self.agents.iter_mut() {
            a.set_riding(on);
        }
    }

    fn set_values(&mut self, values: &[Vec<f64>]) {
        for (k, v) in values.iter().enumerate() {
            let c = self.compiled[k].from_definition_order(v);
            self.agents[k].set_table(0, c).unwrap();
        }
    }

    fn values(&self) -> Vec<Vec<f64>> {
        self.agents.iter().zip(&self.compiled).map(|(a, c)| c.to_definition_order(a.table(0))).collect()
    }

    /// Sends one step of observations and delivers every message until all is quiet.
    fn step(&mut self, step: u32, obs: &[Observation], learn: Learn, rewards: &[f64], joint: &[u8]) {
        self.try_step(step, obs, learn, rewards, joint, |_| true).unwrap();
    }

    /// [`Harness::step`], delivering only the agents' messages that `keep` passes; returns
    /// every message delivered to an agent as (sender, receiver, kind), in delivery order.
    fn try_step(
        &mut self,
        step: u32,
        obs: &[Observation],
        learn: Learn,
        rewards: &[f64],
        joint: &[u8],
        mut keep: impl FnMut(&Message) -> bool,
    ) -> Result<Delivered, agent::learner::AgentError> {
        for (k, o) in obs.iter().enumerate() {
            let mut ja = [NO_ACTION; MAX_AGENTS];
            ja[..joint.len()].copy_from_slice(joint);
            let lane = LaneObservation { reward: rewards[k], learn, act: true, joint_action: ja, obs: *o };
            self.router.outbox.send(
                Endpoint::Agent(k as AgentId),
                Message::Observations(Observations {
                    header: Header::new(RUN, 0, step),
                    to: k as AgentId,
                    lane_ids: vec![0],
                    lanes: vec![lane],
                    plan: None,
                    max_plus_iterations: 0,
                    last: false,
                }),
            );
        }
        let agents = &mut self.agents;
        let mut sent: Vec<Option<Actions>> = vec![None; agents.len()];
        let mut carried_by = vec![None; agents.len()];
        let mut delivered = Vec::new();
        let routed = self.router.run_until_quiet(|e, out| {
            match (e.to, &mut e.msg) {
                (Endpoint::Agent(k), msg) if keep(msg) => {
                    delivered.push((msg.from(), k, msg.kind()));
                    agents[k as usize].on(msg, out)?
                }
                (Endpoint::Env, Message::Actions(a)) => {
                    // Carried actions count as their agents' own, with their greedy actions.
                    for (c, executed, greedy) in a.carried() {
                        let mut own = Actions::fixed(a.header, c, executed.to_vec());
                        own.strategy = greedy.to_vec();
                        sent[c as usize] = Some(own);
                        carried_by[c as usize] = Some(a.from);
                    }
                    let mut own = a.clone();
                    (own.carries, own.lanes) = (0, a.own().to_vec());
                    sent[a.from as usize] = Some(own);
                }
                _ => {}
            }
            Ok::<(), agent::learner::AgentError>(())
        });
        if let Err(e) = routed {
            // Leave the router empty for whoever looks next.
            self.router.outbox.take();
            return Err(e);
        }
        // What the env-server does: resolve the strategies of the one lane.
        let n = agents.len();
        let (mut executed, mut greedy) = (vec![NO_ACTION; n], vec![NO_ACTION; n]);
        let (mut depends, mut responses) = (vec![NO_AGENT; n], vec![[0u8; NUM_ACTIONS]; n]);
        for (k, a) in sent.iter().enumerate() {
            let Some(a) = a else { continue };
            executed[k] = a.lanes[0];
            if let Some(&g) = a.greedy().first() {
                greedy[k] = g;
            }
            if let Some(&d) = a.depends().first() {
                depends[k] = d;
                if d != NO_AGENT {
                    responses[k].copy_from_slice(&a.responses()[..NUM_ACTIONS]);
                }
            }
        }
        self.strategies =
            (0..n as AgentId).filter(|&k| sent[k as usize].as_ref().is_some_and(|a| !a.depends().is_empty())).collect();
        self.carried_by = carried_by;
        if sent.iter().all(Option::is_some) {
            let order: Vec<AgentId> = (0..n as AgentId).collect();
            protocol::resolve_lane(&mut executed, &mut greedy, &depends, &responses, &order).unwrap();
            self.actions = executed.iter().map(|&a| vec![a]).collect();
        }
        Ok(delivered)
    }
}

fn obs_with_prey_index(me: AgentId, n: u8, idx: u16) -> Observation {
    let grid = Grid { width: 10, height: 10 };
    Observation::with_prey(me, n, grid.offset_from_index(idx))
}

fn rule(state: u16, actions: &[(AgentId, u8)], value: f64) -> ValueRule {
    ValueRule { state: vec![(Feature::Prey, state)], actions: actions.to_vec(), value }
}

/// Fig. 3: a = {a1, a2, a3} in s, a* = {a1, ā2, ā3} in s'; ρ1 and ρ5 after one update are as
/// in the text, and no other rule changes.
#[test]
fn paper_figure_3_worked_example() {
    let (s, s2) = (1u16, 2u16);
    // The values of [`figure_3_rules`], in its order.
    let (v1, v2, v3, v4, v5, v6) = (1.0, 2.0, 5.0, 4.0, 3.0, 6.0);
    let sets = figure_3_rules();
    let world = WorldConfig { predators: 3, ..WorldConfig::default() };
    let learn = LearnConfig { epsilon: 0.0, ..LearnConfig::default() };
    let (alpha, gamma) = (learn.alpha, learn.gamma);
    for riding in [true, false] {
        let mut h = Harness::new(&world, sets.clone(), 2, learn.clone());
        h.set_riding(riding);
        let at = |idx| (0..3).map(|k| obs_with_prey_index(k, 3, idx)).collect::<Vec<_>>();
        h.step(0, &at(s), Learn::Nothing, &[0.0; 3], &[]);
        let (r1, r2, r3) = (1.0, -0.5, 2.0);
        h.step(1, &at(s2), Learn::Bootstrap, &[r1, r2, r3], &[1, 1, 1]);
        // The greedy joint action in s' is a* = {a1, ā2, ā3}.
        assert_eq!(h.actions.iter().map(|a| a[0]).collect::<Vec<_>>(), vec![1, 0, 0]);
        if riding {
            // Agent 0's best response to agent 1's action rode with its payoffs to agent 1;
            // agent 1's (its rules do not hold in s': an action) rode on to agent 2 with agent
            // 0's composed into it; agent 2 sent all three actions to the env.
            assert_eq!(h.carried_by, vec![Some(2), Some(2), None]);
            assert!(h.strategies.is_empty(), "{:?}", h.strategies);
        } else {
            // Agents 0 and 1 sent their strategies to the env as soon as they had eliminated
            // themselves, before the actions came back to them.
            assert_eq!(h.strategies, vec![0, 1]);
            assert_eq!(h.carried_by, vec![None; 3]);
        }
        let v = h.values();
        let rho1 = v1 + alpha * (r1 + gamma * v3 / 2.0 - v1 / 1.0);
        let rho5 = v5 + alpha * (r2 + gamma * v3 / 2.0 - v5 / 2.0 + r3 + gamma * v6 / 1.0 - v5 / 2.0);
        assert_eq!(v[0], vec![rho1, v2, v3, v4]);
        assert_eq!(v[1], vec![rho5]);
        assert_eq!(v[2], vec![v6]);
    }
}

/// Fig. 3's rules: agent 0 owns rules over (0, 1), agent 1 over (1, 2), and agent 2 over itself.
fn figure_3_rules() -> Vec<RuleSet> {
    let (s, s2) = (1u16, 2u16);
    vec![
        RuleSet {
            rules: vec![
                rule(s, &[(0, 1)], 1.0),
                rule(s2, &[(0, 0), (1, 1)], 2.0),
                rule(s2, &[(0, 1), (1, 0)], 5.0),
                rule(s, &[(0, 1), (1, 0)], 4.0),
            ],
        },
        RuleSet { rules: vec![rule(s, &[(1, 1), (2, 1)], 3.0)] },
        RuleSet { rules: vec![rule(s2, &[(2, 0)], 6.0)] },
    ]
}

/// Learning goes along with variable elimination in messages of its own, never inside the
/// elimination's: each owner's contribution tables reach a member just before the owner's
/// payoffs, each member's δs reach an owner just before its assignment; and a receiver
/// refuses an elimination message whose learning did not come first.
#[test]
fn learning_travels_beside_the_elimination_messages_and_must_come_first() {
    let world = WorldConfig { predators: 3, ..WorldConfig::default() };
    let learn = LearnConfig { epsilon: 0.0, ..LearnConfig::default() };
    let at = |idx| (0..3).map(|k| obs_with_prey_index(k, 3, idx)).collect::<Vec<_>>();
    let mut h = Harness::new(&world, figure_3_rules(), 2, learn.clone());
    h.step(0, &at(1), Learn::Nothing, &[0.0; 3], &[]);
    let delivered = h.try_step(1, &at(2), Learn::Bootstrap, &[1.0, -0.5, 2.0], &[1, 1, 1], |_| true).unwrap();
    let agent = |k: AgentId| Endpoint::Agent(k);
    let before = |kind: &str| {
        let mut pairs = Vec::new();
        for (k, d) in delivered.iter().enumerate() {
            if d.2 == kind {
                let prev = delivered[..k].iter().rev().find(|p| p.1 == d.1).map(|p| (p.0, p.2));
                pairs.push((d.0, d.1, prev));
            }
        }
        pairs
    };
    // Owner 0 → member 1 and owner 1 → member 2: the forward pass, each after its tables.
    let forward = before("payoff functions");
    assert_eq!(
        forward,
        vec![
            (agent(0), 1, Some((agent(0), "contribution tables"))),
            (agent(1), 2, Some((agent(1), "contribution tables")))
        ],
        "{delivered:?}"
    );
    // The backward pass: 2 → 1 and 1 → 0, each after the member's δs.
    let backward = before("assignment");
    assert_eq!(
        backward,
        vec![(agent(2), 1, Some((agent(2), "deltas"))), (agent(1), 0, Some((agent(1), "deltas")))],
        "{delivered:?}"
    );
    assert!(!delivered.iter().any(|d| d.2 == "contributions" || d.2 == "decisions"), "no learning round");
    // Without the tables, the member refuses the payoffs; without the δs, the owner the
    // assignment.
    for (dropped, expected) in
        [("contribution tables", "came before its contribution tables"), ("deltas", "came before its deltas")]
    {
        let mut h = Harness::new(&world, figure_3_rules(), 2, learn.clone());
        h.step(0, &at(1), Learn::Nothing, &[0.0; 3], &[]);
        let err = h
            .try_step(1, &at(2), Learn::Bootstrap, &[1.0, -0.5, 2.0], &[1, 1, 1], |m| m.kind() != dropped)
            .expect_err("a step without its learning messages went through");
        assert!(err.to_string().contains(expected), "dropping {dropped}: {err}");
    }
}

/// An executed action outside an agent's actions, in a lane that learns, is refused naming the
/// lane, the agent and the action, whichever agent it is.
#[test]
fn an_executed_action_out_of_range_is_refused() {
    let world = WorldConfig { predators: 3, ..WorldConfig::default() };
    let learn = LearnConfig { epsilon: 0.0, ..LearnConfig::default() };
    let at = |idx| (0..3).map(|k| obs_with_prey_index(k, 3, idx)).collect::<Vec<_>>();
    for bad in 0..3 {
        let mut h = Harness::new(&world, figure_3_rules(), 2, learn.clone());
        h.step(0, &at(1), Learn::Nothing, &[0.0; 3], &[]);
        let mut joint = [1u8; 3];
        joint[bad] = 2;
        let err = h
            .try_step(1, &at(2), Learn::Bootstrap, &[1.0, -0.5, 2.0], &joint, |_| true)
            .expect_err("an action out of range went through");
        assert!(
            err.to_string().contains(&format!("lane 0: executed action 2 of agent {bad} is out of range")),
            "{err}"
        );
    }
    let mut h = Harness::new(&world, figure_3_rules(), 2, learn);
    h.step(0, &at(1), Learn::Nothing, &[0.0; 3], &[]);
    h.step(1, &at(2), Learn::Bootstrap, &[1.0, -0.5, 2.0], &[1, 1, 1]);
}

fn observations(grid: Grid, prey: Pos, preds: &[Pos]) -> Vec<Observation> {
    (0..preds.len())
        .map(|i| {
            let mut others = [Offset::default(); MAX_AGENTS];
            for (j, p) in preds.iter().enumerate() {
                others[j] = grid.offset(preds[i], *p);
            }
            Observation {
                others,
                ..Observation::with_prey(i as AgentId, preds.len() as u8, grid.offset(preds[i], prey))
            }
        })
        .collect()
}

/// Distinct, deterministic starting values so that the maxima are not all ties.
fn scrambled(sets: &[RuleSet]) -> Vec<Vec<f64>> {
    let mut x = 12345u64;
    sets.iter()
        .map(|s| {
            (0..s.len())
                .map(|_| {
                    x = x.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                    40.0 + (x >> 40) as f64 / (1u64 << 24) as f64 * 40.0
                })
                .collect()
        })
        .collect()
}

/// Sum of the values of agent k's rules that hold in `obs[k]` and `joint`, per agent.
fn q_of(world: &WorldConfig, sets: &[RuleSet], values: &[Vec<f64>], obs: &[Observation], joint: &[u8]) -> Vec<f64> {
    let grid = world.grid();
    sets.iter()
        .enumerate()
        .map(|(k, set)| {
            let f = obs[k].features(grid, 2);
            set.rules
                .iter()
                .zip(&values[k])
                .filter(|(r, _)| r.state.iter().all(|&(feat, v)| f[feat.slot()] == v))
                .filter(|(r, _)| r.actions.iter().all(|&(a, act)| joint[a as usize] == act))
                .map(|(_, v)| *v)
                .sum()
        })
        .collect()
}

fn changed(before: &[Vec<f64>], after: &[Vec<f64>]) -> Vec<(usize, usize, f64)> {
    let mut out = vec![];
    for k in 0..before.len() {
        for r in 0..before[k].len() {
            if before[k][r] != after[k][r] {
                out.push((k, r, after[k][r]));
            }
        }
    }
    out
}

struct Transition {
    s: Vec<Observation>,
    s2: Vec<Observation>,
    a: [u8; 2],
    rewards: [f64; 2],
}

fn transition(prey: Pos, preds: [Pos; 2], prey2: Pos, preds2: [Pos; 2], a: [u8; 2], rewards: [f64; 2]) -> Transition {
    let grid = Grid { width: 10, height: 10 };
    Transition { s: observations(grid, prey, &preds), s2: observations(grid, prey2, &preds2), a, rewards }
}

fn run_one(method: Method, t: &Transition) -> (Vec<RuleSet>, Vec<Vec<f64>>, Vec<Vec<f64>>) {
    let world = WorldConfig::default();
    let sets: Vec<RuleSet> = (0..2).map(|i| paper_rules(method, &world, &RuleConfig::default(), i).unwrap()).collect();
    let before = scrambled(&sets);
    let mut h = Harness::new(&world, sets.clone(), 5, LearnConfig { epsilon: 0.0, ..LearnConfig::default() });
    h.set_values(&before);
    h.step(0, &t.s, Learn::Nothing, &[0.0; 2], &[]);
    h.step(1, &t.s2, Learn::Bootstrap, &t.rewards, &t.a);
    (sets, before, h.values())
}

fn all_joint() -> Vec<[u8; 2]> {
    (0..25u8).map(|k| [k / 5, k % 5]).collect()
}

/// max over agent i's own actions of its own rules' value in `obs` (the other agent's action
/// does not matter for individual rules).
fn max_own(world: &WorldConfig, sets: &[RuleSet], values: &[Vec<f64>], obs: &[Observation], i: usize) -> f64 {
    (0..5u8)
        .map(|b| {
            let mut j = [0u8; 2];
            j[i] = b;
            q_of(world, sets, values, obs, &j)[i]
        })
        .fold(f64::MIN, f64::max)
}

fn coordinated(world: &WorldConfig, obs: &[Observation]) -> bool {
    obs[0].coordinated(world.grid(), 2)
}

#[test]
fn independent_learners_get_textbook_q_learning() {
    let t = transition(
        Pos { x: 5, y: 5 },
        [Pos { x: 1, y: 1 }, Pos { x: 8, y: 2 }],
        Pos { x: 5, y: 6 },
        [Pos { x: 1, y: 2 }, Pos { x: 8, y: 3 }],
        [3, 2],
        [-0.5, -5.0],
    );
    let (sets, before, after) = run_one(Method::Il, &t);
    let world = WorldConfig::default();
    let (alpha, gamma) = (0.3, 0.9);
    let ch = changed(&before, &after);
    assert_eq!(ch.len(), 2, "one rule per agent changes: {ch:?}");
    for i in 0..2 {
        let q = q_of(&world, &sets, &before, &t.s, &[t.a[0], t.a[1]])[i];
        let max_next = max_own(&world, &sets, &before, &t.s2, i);
        let expected = q + alpha * (t.rewards[i] + gamma * max_next - q);
        let got = ch.iter().find(|c| c.0 == i).unwrap().2;
        assert!((got - expected).abs() < 1e-12, "agent {i}: {got} vs textbook {expected}");
    }
}

#[test]
fn mdp_learners_get_textbook_q_learning_on_the_summed_reward() {
    let t = transition(
        Pos { x: 5, y: 5 },
        [Pos { x: 4, y: 5 }, Pos { x: 5, y: 7 }],
        Pos { x: 6, y: 5 },
        [Pos { x: 4, y: 4 }, Pos { x: 5, y: 6 }],
        [1, 4],
        [-0.5, -0.5],
    );
    let (sets, before, after) = run_one(Method::Mdp, &t);
    let world = WorldConfig::default();
    let ch = changed(&before, &after);
    assert_eq!(ch.len(), 1, "{ch:?}");
    let q = q_of(&world, &sets, &before, &t.s, &t.a)[0];
    let max_next = all_joint().iter().map(|j| q_of(&world, &sets, &before, &t.s2, j)[0]).fold(f64::MIN, f64::max);
    let expected = q + 0.3 * (t.rewards[0] + t.rewards[1] + 0.9 * max_next - q);
    assert!((ch[0].2 - expected).abs() < 1e-12, "{} vs textbook {expected}", ch[0].2);
}

#[test]
fn hybrid_gets_equations_4_and_5() {
    let world = WorldConfig::default();
    // Eq. 4: coordinated s (predators adjacent) → uncoordinated s'.
    let t = transition(
        Pos { x: 5, y: 5 },
        [Pos { x: 1, y: 1 }, Pos { x: 2, y: 1 }],
        Pos { x: 5, y: 5 },
        [Pos { x: 0, y: 1 }, Pos { x: 3, y: 8 }],
        [4, 2],
        [-0.5, -0.5],
    );
    assert!(coordinated(&world, &t.s) && !coordinated(&world, &t.s2));
    let (sets, before, after) = run_one(Method::Hybrid, &t);
    let ch = changed(&before, &after);
    assert_eq!(ch.len(), 1, "{ch:?}");
    let q = q_of(&world, &sets, &before, &t.s, &t.a)[0];
    let mut target = 0.0;
    for i in 0..2 {
        let max_i = max_own(&world, &sets, &before, &t.s2, i);
        target += t.rewards[i] + 0.9 * max_i;
    }
    let expected = (1.0 - 0.3) * q + 0.3 * target;
    assert!((ch[0].2 - expected).abs() < 1e-9, "Eq. 4: {} vs {expected}", ch[0].2);

    // Eq. 5: uncoordinated s' → coordinated s''.
    let t = transition(
        Pos { x: 5, y: 5 },
        [Pos { x: 1, y: 1 }, Pos { x: 4, y: 1 }],
        Pos { x: 5, y: 5 },
        [Pos { x: 1, y: 1 }, Pos { x: 3, y: 1 }],
        [0, 4],
        [-0.5, -0.5],
    );
    assert!(!coordinated(&world, &t.s) && coordinated(&world, &t.s2));
    let (sets, before, after) = run_one(Method::Hybrid, &t);
    let ch = changed(&before, &after);
    assert_eq!(ch.len(), 2, "{ch:?}");
    let max_joint = all_joint().iter().map(|j| q_of(&world, &sets, &before, &t.s2, j)[0]).fold(f64::MIN, f64::max);
    for i in 0..2 {
        let q = q_of(&world, &sets, &before, &t.s, &t.a)[i];
        let expected = (1.0 - 0.3) * q + 0.3 * (t.rewards[i] + 0.9 * max_joint / 2.0);
        let got = ch.iter().find(|c| c.0 == i).unwrap().2;
        assert!((got - expected).abs() < 1e-9, "Eq. 5 agent {i}: {got} vs {expected}");
    }
}

/// The 2006 updates (Kok & Vlassis, JMLR 2006) on a hand-computed step where agent 0 has two
/// neighbours: agent 0 owns A over {0, 1} and B over {0, 2}, both active in (s, a = (1, 1, 1)),
/// so |Γ(0)| = 2 and |Γ(1)| = |Γ(2)| = 1; in s' the greedy joint action is (0, 0, 0), where C
/// over {0, 1} and agent 2's E hold.
fn two_neighbours(update: agent::learner::Update) -> (Vec<Vec<f64>>, [f64; 6], [f64; 3], f64, f64) {
    let [a, b, c, d, e] = [4.0, 2.0, 5.0, 1.0, 3.0];
    let (h, _, r, alpha, gamma) = two_neighbours_step([a, b, c, d, e], update, [1, 1, 1]);
    assert_eq!(h.actions.iter().map(|a| a[0]).collect::<Vec<_>>(), vec![0, 0, 0]);
    (h.values(), [a, b, c, d, e, 0.0], r, alpha, gamma)
}

/// The step of [`two_neighbours`] with the rules' values `v` (A, B, C, D, E) and the joint
/// action `executed` in s: the agents after it, the messages delivered in it, the rewards, α
/// and γ.
fn two_neighbours_step(
    v: [f64; 5],
    update: agent::learner::Update,
    executed: [u8; 3],
) -> (Harness, Delivered, [f64; 3], f64, f64) {
    two_neighbours_step_by(v, update, executed, agent::learner::Maximizer::Ve)
}

/// [`two_neighbours_step`] with the greedy joint action found by `maximizer`.
fn two_neighbours_step_by(
    v: [f64; 5],
    update: agent::learner::Update,
    executed: [u8; 3],
    maximizer: agent::learner::Maximizer,
) -> (Harness, Delivered, [f64; 3], f64, f64) {
    let (s, s2) = (1u16, 2u16);
    let sets = vec![
        RuleSet {
            rules: vec![
                rule(s, &[(0, 1), (1, 1)], v[0]),
                rule(s, &[(0, 1), (2, 1)], v[1]),
                rule(s2, &[(0, 0), (1, 0)], v[2]),
            ],
        },
        RuleSet { rules: vec![rule(s2, &[(1, 1)], v[3])] },
        RuleSet { rules: vec![rule(s2, &[(2, 0)], v[4])] },
    ];
    let world = WorldConfig { predators: 3, ..WorldConfig::default() };
    let learn = LearnConfig { epsilon: 0.0, update, maximizer, ..LearnConfig::default() };
    let (alpha, gamma) = (learn.alpha, learn.gamma);
    let mut h = Harness::new(&world, sets, 2, learn);
    let at = |idx| (0..3).map(|k| obs_with_prey_index(k, 3, idx)).collect::<Vec<_>>();
    h.step(0, &at(s), Learn::Nothing, &[0.0; 3], &[]);
    let r = [1.0, -0.5, 2.0];
    let delivered = h.try_step(1, &at(s2), Learn::Bootstrap, &r, &executed, |_| true).unwrap();
    (h, delivered, r, alpha, gamma)
}

/// An owner eliminated before a member gets the member's action in the elimination's backward
/// pass, from the member or relayed by another agent, so that member sends it no decision.
/// Eq. 10 learns what it learns with every decision: here a*_1 = 1 (agent 1's own rule D
/// beats the pair's C), which the owner reads off the elimination's actions.
#[test]
fn no_decision_goes_to_an_owner_that_the_elimination_sends_the_action() {
    let v = [4.0, 2.0, 5.0, 6.0, 3.0]; // A, B, C, D, E
    let (h, delivered, [r0, r1, r2], alpha, gamma) = two_neighbours_step(v, agent::learner::Update::Rule, [1, 1, 1]);
    assert_eq!(h.actions.iter().map(|a| a[0]).collect::<Vec<_>>(), vec![0, 1, 0]);
    // Agent 1 (after 0) sends 0 its actions, agent 2's among them; agent 2 sends only to 1.
    let actions: Vec<_> = delivered.iter().filter(|d| d.2 == "assignment").map(|d| (d.0, d.1)).collect();
    assert_eq!(actions, vec![(Endpoint::Agent(2), 1), (Endpoint::Agent(1), 0)], "{delivered:?}");
    // Agent 0's scope holds 1 and 2: neither sends it a decision (2's action comes relayed).
    assert!(delivered.iter().all(|d| d.2 != "decisions"), "{delivered:?}");
    // Both members still get the owner's contributions and send it their δ.
    for kind in ["contributions", "deltas"] {
        assert_eq!(delivered.iter().filter(|d| d.2 == kind).count(), 2, "{kind}: {delivered:?}");
    }
    // In s' at a* = (0, 1, 0) C does not hold: Q_0 = 0, Q_1 = D, Q_2 = E.
    let [a, b, _, d, e] = v;
    let d0 = r0 - (a / 2.0 + b / 2.0);
    let d1 = r1 + gamma * d - a / 2.0;
    let d2 = r2 + gamma * e - b / 2.0;
    assert_eq!(h.values()[0], vec![a + alpha * (d0 + d1), b + alpha * (d0 + d2), v[2]]);
}

/// With max-plus the anytime choice's histories carry each member's action of every candidate,
/// and agent 0 tells everyone which candidate won: an owner that gets a member's history reads
/// a* of the member off it, and the member sends it no decision. The graph is a tree (a star
/// around 0), where max-plus is exact: the values are those of the VE test above.
#[test]
fn no_decision_goes_to_an_owner_that_has_the_members_max_plus_history() {
    use agent::learner::{Maximizer, Update};
    let v = [4.0, 2.0, 5.0, 6.0, 3.0]; // A, B, C, D, E
    let (h, delivered, _, _, _) = two_neighbours_step_by(v, Update::Rule, [1, 1, 1], Maximizer::MaxPlus);
    assert_eq!(h.actions.iter().map(|a| a[0]).collect::<Vec<_>>(), vec![0, 1, 0]);
    let of = |kind: &str| -> Vec<_> { delivered.iter().filter(|d| d.2 == kind).map(|d| (d.0, d.1)).collect() };
    assert!(of("max-plus").contains(&(Endpoint::Agent(1), 0)), "{delivered:?}");
    assert!(of("decisions").is_empty(), "{delivered:?}");
    let (by_ve, _, _, _, _) = two_neighbours_step(v, Update::Rule, [1, 1, 1]);
    assert_eq!(h.values(), by_ve.values());
}

/// A member sends its δ only to an owner whose rules over it held in (s, a): the owner says
/// so with its contributions. With (1, 1, 0) executed, agent 0's A over {0, 1} held and its B
/// over {0, 2} did not, so agent 2 (within reach, and still sent the owner's contributions)
/// sends no δ, and B keeps its value.
#[test]
fn no_delta_goes_to_an_owner_whose_rules_over_the_member_did_not_hold() {
    let v = [4.0, 2.0, 5.0, 1.0, 3.0]; // A, B, C, D, E
    let (h, delivered, [r0, r1, _], alpha, gamma) = two_neighbours_step(v, agent::learner::Update::Rule, [1, 1, 0]);
    let of = |kind: &str| -> Vec<_> { delivered.iter().filter(|d| d.2 == kind).map(|d| (d.0, d.1)).collect() };
    assert_eq!(of("contributions"), vec![(Endpoint::Agent(0), 1), (Endpoint::Agent(0), 2)], "{delivered:?}");
    assert_eq!(of("deltas"), vec![(Endpoint::Agent(1), 0)], "{delivered:?}");
    // In s: Q_0 = A/2, Q_1 = A/2; in s' at a* = (0, 0, 0): Q_0 = Q_1 = C/2.
    let [a, b, c, _, _] = v;
    let d0 = r0 + gamma * c / 2.0 - a / 2.0;
    let d1 = r1 + gamma * c / 2.0 - a / 2.0;
    assert_eq!(h.values()[0], vec![a + alpha * (d0 + d1), b, c]);
}

#[test]
fn agent_based_update_shares_each_delta_over_the_agents_edges() {
    use agent::learner::Update;
    let (got, [a, b, c, d, e, _], [r0, r1, r2], alpha, gamma) = two_neighbours(Update::Agent);
    // Q_0(s, a) = A/2 + B/2, Q_1(s, a) = A/2, Q_2(s, a) = B/2; in s': Q_0 = Q_1 = C/2, Q_2 = E.
    let d0 = r0 + gamma * c / 2.0 - (a / 2.0 + b / 2.0);
    let d1 = r1 + gamma * c / 2.0 - a / 2.0;
    let d2 = r2 + gamma * e - b / 2.0;
    assert_eq!(got[0], vec![a + alpha * (d0 / 2.0 + d1), b + alpha * (d0 / 2.0 + d2), c]);
    assert_eq!(got[1], vec![d]);
    assert_eq!(got[2], vec![e]);
    // Eq. 10 on the same step, for contrast: every member's whole δ.
    let (eq10, ..) = two_neighbours(Update::Rule);
    assert_eq!(eq10[0], vec![a + alpha * (d0 + d1), b + alpha * (d0 + d2), c]);
}

#[test]
fn edge_based_update_learns_each_edge_on_its_own_error() {
    use agent::learner::Update;
    let (got, [a, b, c, d, e, _], [r0, r1, r2], alpha, gamma) = two_neighbours(Update::Edge);
    // Q_01(s', a*) = C (C holds at a* = (0, 0)); Q_02(s', a*) = 0 (no rule of {0, 2} holds).
    let e01 = r0 / 2.0 + r1 / 1.0 + gamma * c - a;
    let e02 = r0 / 2.0 + r2 / 1.0 + gamma * 0.0 - b;
    assert_eq!(got[0], vec![a + alpha * e01, b + alpha * e02, c]);
    assert_eq!(got[1], vec![d]);
    assert_eq!(got[2], vec![e]);
}

#[test]
fn the_2006_updates_refuse_rules_over_three_agents() {
    use agent::learner::Update;
    let grid = Grid { width: 10, height: 10 };
    let set = RuleSet { rules: vec![rule(1, &[(0, 0), (1, 0), (2, 0)], 1.0)] };
    let compiled = Arc::new(CompiledRules::compile(0, &set, &[5, 5, 5], &world::View::full(grid)).unwrap());
    let topology = Topology::new(vec![5; 3], vec![compiled.member_sets(), vec![], vec![]]);
    let world = WorldConfig { predators: 3, ..WorldConfig::default() };
    let learn = LearnConfig { update: Update::Edge, ..LearnConfig::default() };
    let err = Agent::new(0, RUN, 7, 0, 1, world, 2, learn, Behaviour::Rules(compiled), topology).err().unwrap();
    assert!(err.to_string().contains("pairwise"), "{err}");
}
