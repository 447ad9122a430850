//! Coordination problems without state context: the input of `scq solve`, solved by the
//! distributed [`Eliminator`]s with an in-process message queue, and by brute force (for tests).

use protocol::{Endpoint, Header, Message, Router};
use serde::{Deserialize, Serialize};
use world::{AgentId, Grid, FEATURE_SLOTS, MAX_AGENTS, NO_VALUE};

use crate::rules::{CompiledRules, ConditionScratch, RuleSet, ValueRule};
use crate::ve::{Eliminator, Topology};

/// The largest table variable elimination may build for `scq solve` (8 bytes an entry: 1 GB).
pub const MAX_TABLE_ENTRIES: u64 = 1 << 27;

/// One agent of a problem file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProblemAgent {
    /// Number of actions, 1..=255.
    pub actions: u8,
}

/// One rule of a problem file: its value counts when every (agent, action) pair holds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProblemRule {
    /// The action context as `[agent, action]` pairs.
    pub actions: Vec<(usize, usize)>,
    /// The payoff.
    pub value: f64,
    /// Which agent holds the rule (default: its lowest-numbered member, or agent 0).
    #[serde(default)]
    pub owner: Option<usize>,
}

/// A coordination problem: `{"agents": [{"actions": 5}, …], "rules": [{"actions": [[0, 1]], "value": 2}]}`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Problem {
    /// The agents.
    pub agents: Vec<ProblemAgent>,
    /// The rules.
    pub rules: Vec<ProblemRule>,
    /// Elimination order (default `0..n`; `scq solve` gives a problem without one the
    /// coordinator's min-degree order instead).
    #[serde(default)]
    pub order: Option<Vec<usize>>,
}

/// The answer: a maximising joint action and its payoff.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Solution {
    /// One action per agent.
    pub actions: Vec<u8>,
    /// The total payoff of `actions`.
    pub payoff: f64,
}

impl Problem {
    fn action_counts(&self) -> Result<Vec<u8>, String> {
        if self.agents.is_empty() || self.agents.len() > MAX_AGENTS {
            return Err(format!("a problem needs 1..={MAX_AGENTS} agents, this one has {}", self.agents.len()));
        }
        self.agents
            .iter()
            .enumerate()
            .map(|(i, a)| {
                if a.actions == 0 {
                    Err(format!("agents[{i}]: an agent needs at least one action"))
                } else {
                    Ok(a.actions)
                }
            })
            .collect()
    }

    /// The most entries any table of variable elimination over `order` holds (a rule's table
    /// over its agents, or a conditional payoff while an agent is eliminated), computed from
    /// the rules' scopes alone, before anything is allocated.
    pub fn largest_table(&self, counts: &[u8], order: &[AgentId]) -> f64 {
        let size = |agents: &[usize]| agents.iter().map(|&a| counts[a] as f64).product::<f64>();
        let mut scopes: Vec<Vec<usize>> = self
            .rules
            .iter()
            .map(|r| {
                let mut s: Vec<usize> = r.actions.iter().map(|a| a.0).filter(|&a| a < counts.len()).collect();
                s.sort_unstable();
                s.dedup();
                s
            })
            .collect();
        let mut largest = scopes.iter().map(|s| size(s)).fold(1.0, f64::max);
        for &a in order {
            let a = a as usize;
            let (with, without): (Vec<Vec<usize>>, Vec<Vec<usize>>) = scopes.into_iter().partition(|s| s.contains(&a));
            let mut joined: Vec<usize> = with.into_iter().flatten().collect();
            joined.sort_unstable();
            joined.dedup();
            // Eliminating `a` maximises over a table of its joined scope.
            largest = largest.max(size(&joined));
            joined.retain(|&b| b != a);
            scopes = without;
            scopes.push(joined);
        }
        largest
    }

    /// Each agent's rules of the problem, compiled (validated against the action counts).
    fn compile(&self, counts: &[u8]) -> Result<Vec<CompiledRules>, String> {
        let n = counts.len();
        let mut sets = vec![RuleSet::default(); n];
        for (r, rule) in self.rules.iter().enumerate() {
            let mut actions = Vec::with_capacity(rule.actions.len());
            for &(a, act) in &rule.actions {
                if a >= n {
                    return Err(format!("rules[{r}]: agent {a} does not exist ({n} agents)"));
                }
                if act >= counts[a] as usize {
                    return Err(format!("rules[{r}]: agent {a} has no action {act} (it has {})", counts[a]));
                }
                actions.push((a as AgentId, act as u8));
            }
            let owner = rule.owner.unwrap_or_else(|| rule.actions.iter().map(|a| a.0).min().unwrap_or(0));
            if owner >= n {
                return Err(format!("rules[{r}]: owner {owner} does not exist ({n} agents)"));
            }
            sets[owner].rules.push(ValueRule { state: vec![], actions, value: rule.value });
        }
        let grid = Grid { width: 3, height: 3 };
        sets.iter()
            .enumerate()
            .map(|(k, s)| {
                CompiledRules::compile(k as AgentId, s, counts, &world::View::full(grid))
                    .map_err(|e| format!("agent {k}: {e}"))
            })
            .collect()
    }

    /// Each agent's functions of the problem as one lane: its rules summed into one table per
    /// member set.
    fn factors(compiled: &[CompiledRules]) -> Vec<protocol::FactorBatch> {
        let features = [NO_VALUE; FEATURE_SLOTS];
        let mut scratch = ConditionScratch::default();
        compiled
            .iter()
            .map(|c| {
                let mut buckets = vec![0u32; c.patterns()];
                c.matching(&features, &mut buckets);
                let mut batch = protocol::FactorBatch::default();
                batch.clear();
                c.condition_into(&buckets, &c.initial, &mut batch, &mut scratch);
                batch.end_lane(0.0);
                batch
            })
            .collect()
    }

    /// Approximately maximises the payoff by max-plus with `iterations` iterations, run as
    /// messages between the agents (see [`crate::maxplus`]); rules over at most two agents.
    pub fn solve_max_plus(&self, iterations: u32) -> Result<Solution, String> {
        let counts = self.action_counts()?;
        let compiled = self.compile(&counts)?;
        let topology = Topology::of(counts.clone(), &compiled);
        let header = Header::new(0, 0, 0);
        let mut agents: Vec<crate::maxplus::MaxPlus> = (0..counts.len())
            .map(|k| crate::maxplus::MaxPlus::new(k as AgentId, &topology, iterations))
            .collect::<Result<_, _>>()?;
        let mut router = Router::new();
        for (a, batch) in agents.iter_mut().zip(Self::factors(&compiled)) {
            a.put_local(batch);
            a.start(header, &[true], None, &mut router.outbox);
        }
        router.run_until_quiet(|env, out| {
            let Endpoint::Agent(to) = env.to else { return Err("message to a non-agent".to_string()) };
            let a = agents.get_mut(to as usize).ok_or_else(|| format!("message to unknown agent {to}"))?;
            match &env.msg {
                Message::MaxPlus(m) => a.on_message(m, out).map_err(|e| e.to_string()),
                other => Err(format!("unexpected message {}", other.kind())),
            }
        })?;
        if !agents.iter().all(|a| a.decided()) {
            return Err("max-plus did not finish".into());
        }
        let actions: Vec<u8> = agents.iter().map(|a| a.greedy(0)).collect();
        let payoff = self.payoff(&actions);
        let summed = agents[0].best_payoff(0).unwrap_or(f64::NAN);
        if (summed - payoff).abs() > 1e-9 * (1.0 + payoff.abs()) {
            return Err(format!("internal error: the agents' summed payoff {summed} differs from {payoff}"));
        }
        Ok(Solution { actions, payoff })
    }

    /// The payoff of a joint action: the sum of the values of the rules that hold.
    pub fn payoff(&self, joint: &[u8]) -> f64 {
        self.rules
            .iter()
            .filter(|r| r.actions.iter().all(|&(a, act)| joint.get(a).is_some_and(|&x| x as usize == act)))
            .map(|r| r.value)
            .sum()
    }

    /// Exhaustive search (lowest joint action in row-major order wins ties).
    pub fn brute_force(&self) -> Result<Solution, String> {
        let counts = self.action_counts()?;
        let mut joint = vec![0u8; counts.len()];
        let mut best = Solution { actions: joint.clone(), payoff: f64::NEG_INFINITY };
        loop {
            let p = self.payoff(&joint);
            if p > best.payoff {
                best = Solution { actions: joint.clone(), payoff: p };
            }
            let mut i = counts.len();
            loop {
                if i == 0 {
                    return Ok(best);
                }
                i -= 1;
                joint[i] += 1;
                if joint[i] < counts[i] {
                    break;
                }
                joint[i] = 0;
            }
        }
    }

    /// Solves by distributed variable elimination: every agent gets only its own rules and the
    /// agents exchange messages through an in-process queue.
    pub fn solve(&self) -> Result<Solution, String> {
        self.solve_with_ties(None)
    }

    /// Like [`Problem::solve`], with ties broken by streams seeded from `seed` (one per agent)
    /// instead of going to the lowest action (`learning.ties = random`); the result is still a
    /// maximiser.
    pub fn solve_with_ties(&self, seed: Option<u64>) -> Result<Solution, String> {
        let counts = self.action_counts()?;
        let n = counts.len();
        let order: Vec<AgentId> = match &self.order {
            Some(o) => {
                let mut sorted = o.clone();
                sorted.sort_unstable();
                if sorted != (0..n).collect::<Vec<_>>() {
                    return Err(format!("order {o:?} is not a permutation of the {n} agents 0..{n}"));
                }
                o.iter().map(|&a| a as AgentId).collect()
            }
            None => (0..n as AgentId).collect(),
        };
        let largest = self.largest_table(&counts, &order);
        if largest > MAX_TABLE_ENTRIES as f64 {
            return Err(format!(
                "variable elimination in the order {order:?} needs a table of {largest:.3e} entries ({:.1} GB), more \
                 than the {MAX_TABLE_ENTRIES} entries ({} GB) allowed; an elimination order that removes \
                 weakly connected agents first may need far less, and for densely connected problems an \
                 approximate method such as max-plus is the way",
                largest * 8.0 / 1e9,
                MAX_TABLE_ENTRIES * 8 / 1_000_000_000
            ));
        }
        let compiled = self.compile(&counts)?;
        let topology = Topology::of(counts.clone(), &compiled);
        let mut elim: Vec<Eliminator> =
            (0..n).map(|k| Eliminator::new(k as AgentId, &topology, &order)).collect::<Result<_, _>>()?;
        if let Some(seed) = seed {
            for (k, e) in elim.iter_mut().enumerate() {
                e.set_tie_streams(vec![rand::SeedableRng::seed_from_u64(protocol::derive_seed(
                    seed, k as u64, 0x71E5,
                ))]);
            }
        }
        let header = Header::new(0, 0, 0);
        let mut router = Router::new();
        let features = [NO_VALUE; FEATURE_SLOTS];
        let mut scratch = ConditionScratch::default();
        for (k, c) in compiled.iter().enumerate() {
            let mut buckets = vec![0u32; c.patterns()];
            c.matching(&features, &mut buckets);
            let batch = elim[k].local_mut();
            c.condition_into(&buckets, &c.initial, batch, &mut scratch);
            batch.end_lane(0.0);
            elim[k].start(header, &[true], &mut router.outbox);
            if let Some(why) = elim[k].take_refusal() {
                return Err(why);
            }
        }
        router.run_until_quiet(|env, out| {
            let Endpoint::Agent(to) = env.to else { return Err("message to a non-agent".to_string()) };
            let e = elim.get_mut(to as usize).ok_or_else(|| format!("message to unknown agent {to}"))?;
            match &mut env.msg {
                Message::Factors(m) => e.on_factors(m, out),
                Message::Assignment(m) => e.on_assignment(m, out),
                other => return Err(format!("unexpected message {other:?}")),
            }
            .map_err(|e| e.to_string())?;
            e.take_refusal().map_or(Ok(()), Err)
        })?;
        let actions: Vec<u8> = (0..n).map(|k| elim[k].greedy(0)).collect();
        if actions.contains(&protocol::NO_ACTION) {
            return Err("variable elimination did not finish".into());
        }
        let payoff = self.payoff(&actions);
        let ve_payoff: f64 = elim.iter().map(|e| e.payoff()[0]).sum();
        if (ve_payoff - payoff).abs() > 1e-9 * (1.0 + payoff.abs()) {
            return Err(format!("internal error: VE payoff {ve_payoff} differs from the chosen action's {payoff}"));
        }
        Ok(Solution { actions, payoff })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// The example of the paper's Fig. 2 (after conditioning on s = true): the optimum is
    /// {a1, ā2, ā3} with payoff 11 (true = action 1).
    #[test]
    fn paper_figure_2() {
        let p: Problem = serde_json::from_str(
            r#"{"agents":[{"actions":2},{"actions":2},{"actions":2}],
                "rules":[{"actions":[[0,1],[2,0]],"value":4},
                         {"actions":[[2,1],[1,1]],"value":5},
                         {"actions":[[0,1],[1,0]],"value":7},
                         {"actions":[[0,0],[1,1]],"value":0}],
                "order":[2,1,0]}"#,
        )
        .unwrap();
        let s = p.solve().unwrap();
        assert_eq!(s, Solution { actions: vec![1, 0, 0], payoff: 11.0 });
        // Max-plus finds it too, on this graph with a cycle.
        assert_eq!(p.solve_max_plus(10).unwrap(), s);
        assert_eq!(p.brute_force().unwrap().payoff, 11.0);
    }

    /// A random pairwise problem: `n` agents with 2 to 5 actions, a unary rule per agent and
    /// action, and one rule per joint action of each edge, owned by either end.
    fn pairwise(n: usize, edges: &[(usize, usize)], rng: &mut rand_chacha::ChaCha8Rng) -> Problem {
        use rand::RngExt;
        let counts: Vec<u8> = (0..n).map(|_| rng.random_range(2..=5u8)).collect();
        let mut rules = vec![];
        for (i, &c) in counts.iter().enumerate() {
            for a in 0..c as usize {
                rules.push(ProblemRule { actions: vec![(i, a)], value: rng.random_range(-5.0..5.0), owner: None });
            }
        }
        for &(i, j) in edges {
            let owner = if rng.random_bool(0.5) { i } else { j };
            for a in 0..counts[i] as usize {
                for b in 0..counts[j] as usize {
                    let value = rng.random_range(-10.0..10.0);
                    rules.push(ProblemRule { actions: vec![(i, a), (j, b)], value, owner: Some(owner) });
                }
            }
        }
        Problem { agents: counts.iter().map(|&actions| ProblemAgent { actions }).collect(), rules, order: None }
    }

    /// Random trees of 1 to 16 agents: max-plus, given one iteration more than the agents,
    /// finds the optimum.
    #[test]
    fn max_plus_is_exact_on_trees() {
        use rand::{RngExt, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(31);
        for case in 0..200 {
            let n = rng.random_range(1..=16usize);
            // A random tree: each agent after the first hangs on an earlier one.
            let edges: Vec<(usize, usize)> = (1..n).map(|j| (rng.random_range(0..j), j)).collect();
            let mut p = pairwise(n, &edges, &mut rng);
            // Exact: brute force where it is cheap, else VE in a min-degree order (on a tree its
            // tables are over one other agent).
            let exact = if n <= 8 {
                p.brute_force().unwrap().payoff
            } else {
                p.order = Some(min_degree_order(n, &edges));
                p.solve().unwrap().payoff
            };
            let mp = p.solve_max_plus(n as u32 + 1).unwrap();
            assert!((mp.payoff - exact).abs() < 1e-9, "case {case}: max-plus {} against {exact} on a tree", mp.payoff);
            assert!((p.payoff(&mp.actions) - mp.payoff).abs() < 1e-12);
        }
    }

    /// The coordinator's min-degree elimination order for the graph of `edges` over `n` agents.
    fn min_degree_order(n: usize, edges: &[(usize, usize)]) -> Vec<usize> {
        let mut scopes = vec![Vec::new(); n];
        scopes[0] = edges.iter().map(|&(i, j)| vec![i as AgentId, j as AgentId]).collect();
        coordinator::schedule::min_degree_order(&scopes).into_iter().map(usize::from).collect()
    }

    /// Held-out random graphs with cycles of 8 to 16 agents (each pair an edge with probability
    /// 0.3, plus a spanning chain so that the graph is connected): max-plus never claims more
    /// than the optimum, and its median relative gap to the exact payoff is below 1% at every
    /// size. The exact payoff comes from VE in a min-degree order, checked against brute force
    /// where that is cheap (8 agents).
    #[test]
    fn max_plus_on_graphs_with_cycles_is_close_to_exact() {
        use rand::{RngExt, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(77);
        let mut all = vec![];
        for n in [8, 10, 12, 14, 16] {
            let mut gaps = vec![];
            for _ in 0..20 {
                let mut edges: Vec<(usize, usize)> = (1..n).map(|j| (j - 1, j)).collect();
                for i in 0..n {
                    for j in i + 2..n {
                        if rng.random_bool(0.3) {
                            edges.push((i, j));
                        }
                    }
                }
                let mut p = pairwise(n, &edges, &mut rng);
                p.order = Some(min_degree_order(n, &edges));
                let exact = p.solve().unwrap();
                assert!((p.payoff(&exact.actions) - exact.payoff).abs() < 1e-9);
                if n <= 8 {
                    assert!((p.brute_force().unwrap().payoff - exact.payoff).abs() < 1e-9);
                }
                let mp = p.solve_max_plus(30).unwrap();
                assert!(mp.payoff <= exact.payoff + 1e-9);
                gaps.push((exact.payoff - mp.payoff) / exact.payoff.abs().max(1e-9));
            }
            gaps.sort_by(f64::total_cmp);
            let median = gaps[gaps.len() / 2];
            eprintln!(
                "max-plus on cyclic graphs of {n} agents: median gap {:.4}%, mean {:.4}%, worst {:.4}%, optimal in {} of {}",
                100.0 * median,
                100.0 * gaps.iter().sum::<f64>() / gaps.len() as f64,
                100.0 * gaps[gaps.len() - 1],
                gaps.iter().filter(|&&g| g < 1e-12).count(),
                gaps.len()
            );
            assert!(median < 0.01, "{n} agents: median gap {median}");
            all.extend(gaps);
        }
        all.sort_by(f64::total_cmp);
        eprintln!("all {} graphs: median gap {:.4}%", all.len(), 100.0 * all[all.len() / 2]);
    }

    #[test]
    fn max_plus_refuses_functions_over_three_agents() {
        let p = Problem {
            agents: vec![ProblemAgent { actions: 2 }; 3],
            rules: vec![ProblemRule { actions: vec![(0, 1), (1, 1), (2, 1)], value: 1.0, owner: None }],
            order: None,
        };
        assert!(p.solve_max_plus(10).unwrap_err().contains("pairwise"));
    }

    #[test]
    fn tables_too_large_are_refused_before_anything_is_built() {
        // One rule over 8 agents with 255 actions each: a table of 1.8e19 entries.
        let agents = vec![ProblemAgent { actions: 255 }; 8];
        let rule = ProblemRule { actions: (0..8).map(|a| (a, 254)).collect(), value: 1.0, owner: None };
        let p = Problem { agents, rules: vec![rule], order: None };
        let e = p.solve().unwrap_err();
        assert!(e.contains("entries") && e.contains("max-plus"), "{e}");
        // A chain of pairs is cheap in its natural order, a full pairwise graph is not.
        let chain = |all_pairs: bool| {
            let mut rules = vec![];
            for i in 0..8 {
                for j in i + 1..8 {
                    if all_pairs || j == i + 1 {
                        rules.push(ProblemRule { actions: vec![(i, 1), (j, 1)], value: 1.0, owner: None });
                    }
                }
            }
            Problem { agents: vec![ProblemAgent { actions: 40 }; 8], rules, order: None }
        };
        assert_eq!(chain(false).largest_table(&[40; 8], &[0, 1, 2, 3, 4, 5, 6, 7]), 1600.0);
        assert!(chain(false).solve().is_ok());
        assert_eq!(chain(true).largest_table(&[40; 8], &[0, 1, 2, 3, 4, 5, 6, 7]), 40f64.powi(8));
        assert!(chain(true).solve().unwrap_err().contains("entries"));
        let bad_order = Problem { order: Some(vec![0, 0]), ..chain(false) };
        assert!(bad_order.solve().unwrap_err().contains("not a permutation"));
    }

    fn problem() -> impl Strategy<Value = Problem> {
        (2usize..=8)
            .prop_flat_map(|n| {
                let agents = proptest::collection::vec(2u8..=5, n);
                agents.prop_flat_map(move |counts| {
                    let counts2 = counts.clone();
                    let rule =
                        (proptest::sample::subsequence((0..n).collect::<Vec<_>>(), 0..=3.min(n)), -10i32..10, 0..n)
                            .prop_flat_map(move |(members, value, owner)| {
                                let c = counts2.clone();
                                let acts: Vec<_> = members.iter().map(|&m| (Just(m), 0..c[m] as usize)).collect();
                                (acts, Just(value), Just(owner))
                            })
                            .prop_map(|(actions, value, owner)| ProblemRule {
                                actions,
                                value: value as f64 / 2.0,
                                owner: Some(owner),
                            });
                    let order = Just((0..n).collect::<Vec<_>>()).prop_shuffle();
                    (Just(counts), proptest::collection::vec(rule, 0..24), order)
                })
            })
            .prop_map(|(counts, rules, order)| Problem {
                agents: counts.into_iter().map(|actions| ProblemAgent { actions }).collect(),
                rules,
                order: Some(order),
            })
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 300, ..ProptestConfig::default() })]
        /// Distributed VE finds the optimum for random graphs, owners and elimination orders.
        #[test]
        fn distributed_ve_equals_brute_force(p in problem()) {
            let ve = p.solve().unwrap();
            let bf = p.brute_force().unwrap();
            prop_assert!((ve.payoff - bf.payoff).abs() < 1e-9, "ve {:?} bf {:?}", ve, bf);
            prop_assert_eq!(p.payoff(&ve.actions), ve.payoff);
        }

        /// With random tie-breaking, VE still finds a maximiser, on problems full of ties
        /// (values 0 and 1 only).
        #[test]
        fn random_ties_still_give_a_maximiser(p in problem(), seed in 0u64..1_000) {
            let mut p = p;
            for r in p.rules.iter_mut() {
                r.value = (r.value > 0.0) as u8 as f64;
            }
            let ve = p.solve_with_ties(Some(seed)).unwrap();
            let bf = p.brute_force().unwrap();
            prop_assert!((ve.payoff - bf.payoff).abs() < 1e-9, "ve {:?} bf {:?}", ve, bf);
            prop_assert_eq!(p.payoff(&ve.actions), ve.payoff);
        }
    }

    #[test]
    fn random_ties_spread_over_the_tied_actions() {
        // No rule: every joint action is optimal. Lowest ties give all zeros; random ties give
        // every action of every agent for some seed, and the same seed gives the same actions.
        let p = Problem { agents: vec![ProblemAgent { actions: 5 }; 3], rules: vec![], order: None };
        assert_eq!(p.solve().unwrap().actions, vec![0, 0, 0]);
        let mut seen = [[false; 5]; 3];
        for seed in 0..60 {
            let s = p.solve_with_ties(Some(seed)).unwrap();
            assert_eq!(s, p.solve_with_ties(Some(seed)).unwrap());
            for (k, &a) in s.actions.iter().enumerate() {
                seen[k][a as usize] = true;
            }
        }
        assert!(seen.iter().all(|agent| agent.iter().all(|&x| x)), "{seen:?}");
        // Ties among some actions only: the chosen one is always among them.
        let rule = |agent, action| ProblemRule { actions: vec![(agent, action)], value: 1.0, owner: None };
        let p = Problem { agents: vec![ProblemAgent { actions: 5 }], rules: vec![rule(0, 1), rule(0, 3)], order: None };
        let picks: std::collections::BTreeSet<u8> =
            (0..40).map(|s| p.solve_with_ties(Some(s)).unwrap().actions[0]).collect();
        assert_eq!(picks, [1, 3].into_iter().collect());
    }
}
