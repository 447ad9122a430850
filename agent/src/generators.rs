//! The paper's rule sets (§7 and §3–4), all as value rules for the one engine.
//!
//! | method | agent 0 | other agents | Eq. 10 becomes |
//! |---|---|---|---|
//! | `scq` | 495 individual + 25 joint per coordinated state (31,695) | 495 individual | SCQ |
//! | `il` | individual rules over the full relative state (48,510) | same | Q-learning per agent |
//! | `mdp` | one joint rule per state and joint action (242,550) | none | Q-learning on ΣR |
//! | `hybrid` | joint in coordinated states + individual full-state in the others | individual | Eqs. 4, 5 |
//!
//! Joint rules of a pair are owned by its lower-numbered predator; with more than two
//! predators `scq` has them for every pair.

use serde::{Deserialize, Serialize};
use world::{AgentId, Feature, Grid, Observation, Offset, View, WorldConfig, NUM_ACTIONS};

use crate::rules::{RuleSet, ValueRule};

/// The learning methods of the paper.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// Sparse cooperative Q-learning (§6, §7).
    Scq,
    /// Independent learners (§3.2).
    Il,
    /// MDP learners: one joint table (§3.1).
    Mdp,
    /// The §4 coordinated-states hybrid.
    Hybrid,
    /// Distributed value functions (Schneider et al. 1999, §8) on the IL rule set.
    Dvf,
    /// The hand-written policy of §7.
    Manual,
}

impl Method {
    /// All methods.
    pub const ALL: [Method; 6] = [Method::Il, Method::Manual, Method::Scq, Method::Mdp, Method::Hybrid, Method::Dvf];

    /// The key used on the command line and in files.
    pub fn key(self) -> &'static str {
        match self {
            Method::Scq => "scq",
            Method::Il => "il",
            Method::Mdp => "mdp",
            Method::Hybrid => "hybrid",
            Method::Dvf => "dvf",
            Method::Manual => "manual",
        }
    }

    /// How the method explores unless `learning.exploration` says otherwise: MDP learners
    /// jointly — "the same random number generator (and the same seed) in every agent", §3.1 —
    /// so that the joint action explores with probability ε; every other method per agent (the
    /// paper says nothing else for them).
    pub fn default_exploration(self) -> crate::learner::Exploration {
        match self {
            Method::Mdp => crate::learner::Exploration::Joint,
            _ => crate::learner::Exploration::PerAgent,
        }
    }

    /// Parses [`Method::key`].
    pub fn parse(s: &str) -> Option<Method> {
        Method::ALL.into_iter().find(|m| m.key() == s)
    }
}

/// Whether SCQ's individual rules also apply in coordinated states.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum IndividualRules {
    /// Only in uncoordinated states ("495 for the 99 uncoordinated states"): their state
    /// context includes `coordinated = false`. Default.
    #[default]
    Uncoordinated,
    /// In every state.
    Everywhere,
}

/// How SCQ's pair rules name the partner.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Partners {
    /// By id, as the paper: a pair's rules name both predators, and every pair has its own
    /// values (so the values grow with the pairs, n²). Default.
    #[default]
    Id,
    /// By place: the owner's pair rules read "the predator on cell q" for any predator numbered
    /// above it ([`crate::rules::PARTNER`]), with one value per (prey, cell, joint action) that
    /// all such partners share. Every agent but the last then learns the same number of values,
    /// whatever the number of predators (linear in all), and what it learns with one partner
    /// serves with every other.
    Place,
}

impl Partners {
    fn is_id(&self) -> bool {
        *self == Partners::Id
    }
}

/// What an independent learner's (and DVF's) rules see of the state.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum IlState {
    /// The whole relative state, as the paper (§3.2): the prey and every other predator, through
    /// the view if there is one. Default. Grows as cells^n, so it does not fit beyond a few
    /// predators.
    #[default]
    Full,
    /// The nearest prey and the nearest other predator (through the view if there is one),
    /// whichever predator that is ([`Feature::NearestPredator`]): with two predators the
    /// paper's state, with more a bounded one (values² × 5 rules an agent).
    Nearest,
    /// The nearest prey only (through the view if there is one), the state SCQ's individual
    /// rules see: one rule per (prey value, own action) whatever the number of predators, so
    /// that independent learners can be compared with SCQ at any size. They do not see the
    /// other predators at all.
    Prey,
}

impl IlState {
    fn is_full(&self) -> bool {
        *self == IlState::Full
    }
}

/// Parameters of the rule construction.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RuleConfig {
    /// Initial payoff of every rule (75, the maximal reward of an episode).
    pub initial_value: f64,
    /// Distance that makes two predators coordinated (2).
    pub coordination_radius: u32,
    /// Where SCQ's individual rules apply.
    pub individual_rules: IndividualRules,
    /// Largest number of rules one agent may be given (guards against exponential sets).
    pub max_rules_per_agent: usize,
    /// How SCQ's pair rules name the partner (`id` or `place`); no effect on other methods.
    #[serde(skip_serializing_if = "Partners::is_id")]
    pub partners: Partners,
    /// What the rules of `il` and `dvf` see (`full` or `prey`); no effect on other methods.
    #[serde(skip_serializing_if = "IlState::is_full")]
    pub il_state: IlState,
}

impl Default for RuleConfig {
    fn default() -> Self {
        RuleConfig {
            initial_value: 75.0,
            coordination_radius: 2,
            individual_rules: IndividualRules::Uncoordinated,
            max_rules_per_agent: 20_000_000,
            partners: Partners::Id,
            il_state: IlState::Full,
        }
    }
}

fn valid_offsets(grid: Grid) -> Vec<Offset> {
    (1..grid.cells() as u16).map(|i| grid.offset_from_index(i)).collect()
}

/// Every observation predator `me` can have (prey and other predators on distinct cells,
/// none on `me`'s cell), calling `f` with it.
fn for_each_state(world: &WorldConfig, me: AgentId, mut f: impl FnMut(&Observation)) {
    let grid = world.grid();
    let offs = valid_offsets(grid);
    let n = world.predators;
    let others: Vec<AgentId> = (0..n).filter(|&j| j != me).collect();
    let mut obs = Observation { me, predators: n, ..Default::default() };
    fn rec(
        k: usize,
        others: &[AgentId],
        offs: &[Offset],
        obs: &mut Observation,
        used: &mut Vec<Offset>,
        f: &mut dyn FnMut(&Observation),
    ) {
        if k == others.len() {
            f(obs);
            return;
        }
        for &q in offs {
            if used.contains(&q) {
                continue;
            }
            obs.others[others[k] as usize] = q;
            used.push(q);
            rec(k + 1, others, offs, obs, used, f);
            used.pop();
        }
    }
    for &p in &offs {
        obs.prey[0] = p;
        let mut used = vec![p];
        rec(0, &others, &offs, &mut obs, &mut used, &mut f);
    }
}

/// The (prey, other) offset pairs of the coordinated states of a pair, seen from one of them
/// (1,248 on the paper's 10×10 grid with radius 2).
pub fn coordinated_pairs(grid: Grid, radius: u32) -> Vec<(Offset, Offset)> {
    let offs = valid_offsets(grid);
    let mut out = Vec::new();
    for &p in &offs {
        for &q in &offs {
            if q == p {
                continue;
            }
            let mut obs = Observation::with_prey(0, 2, p);
            obs.others[1] = q;
            if obs.pair_coordinated(grid, 0, 1, radius) {
                out.push((p, q));
            }
        }
    }
    out
}

fn joint_actions(agents: &[AgentId]) -> Vec<Vec<(AgentId, u8)>> {
    let mut out = vec![vec![]];
    for &a in agents {
        out = out
            .into_iter()
            .flat_map(|prefix| {
                (0..NUM_ACTIONS as u8).map(move |act| {
                    let mut v = prefix.clone();
                    v.push((a, act));
                    v
                })
            })
            .collect();
    }
    out
}

fn full_state(obs: &Observation, view: &View) -> Vec<(Feature, u16)> {
    let mut s = vec![(Feature::Prey, view.value(obs.nearest_prey()))];
    for j in 0..obs.predators {
        if j != obs.me {
            s.push((Feature::Predator(j), view.value(obs.others[j as usize])));
        }
    }
    s
}

/// A state context: (feature, value) pairs.
type StateContext = [(Feature, u16)];

/// Every state context over the whole observation that predator `me` can have, calling `f`
/// with it: with full observation one per observation (in [`for_each_state`]'s order); through
/// a view radius one per distinct feature vector (the prey's and the others' values, the
/// visible ones on distinct cells), enumerated over the view's values directly.
fn for_each_full_state(world: &WorldConfig, me: AgentId, view: &View, mut f: impl FnMut(&StateContext)) {
    if view.radius().is_none() {
        return for_each_state(world, me, |obs| f(&full_state(obs, view)));
    }
    let features: Vec<Feature> = std::iter::once(Feature::Prey)
        .chain((0..world.predators).filter(|&j| j != me).map(Feature::Predator))
        .collect();
    for_each_context(&features, view, f);
}

/// Every state context over `features` (offset features) that an observer can have through
/// `view`, calling `f` with it: each feature on a value other than the observer's own cell, the
/// visible ones on distinct cells.
fn for_each_context(features: &[Feature], view: &View, mut f: impl FnMut(&StateContext)) {
    let centre = view.value(Offset::default());
    let visible_end = view.value_count_visible();
    let values: Vec<u16> = (0..view.domain() as u16).filter(|&v| v != centre).collect();
    fn rec(
        k: usize,
        features: &[Feature],
        values: &[u16],
        visible_end: u16,
        state: &mut Vec<(Feature, u16)>,
        f: &mut dyn FnMut(&StateContext),
    ) {
        if k == features.len() {
            f(state);
            return;
        }
        for &v in values {
            // Two things on one visible cell cannot be; in one direction beyond the view they can.
            if v < visible_end && state.iter().any(|&(_, u)| u == v) {
                continue;
            }
            state.push((features[k], v));
            rec(k + 1, features, values, visible_end, state, f);
            state.pop();
        }
    }
    rec(0, features, &values, visible_end, &mut Vec::new(), &mut f);
}

/// The distinct values `offsets` take through `view`, in first-seen order.
fn distinct_values(view: &View, offsets: impl IntoIterator<Item = Offset>) -> Vec<u16> {
    let mut seen = std::collections::HashSet::new();
    offsets.into_iter().map(|o| view.value(o)).filter(|&v| seen.insert(v)).collect()
}

/// The (prey, other) feature values of the coordinated states of a pair through `view`, each
/// once, in [`coordinated_pairs`]' order (with full observation: its offsets' indices).
fn coordinated_values(view: &View, radius: u32) -> Vec<(u16, u16)> {
    let mut seen = std::collections::HashSet::new();
    coordinated_pairs(view.grid(), radius)
        .into_iter()
        .map(|(p, q)| (view.value(p), view.value(q)))
        .filter(|&pq| seen.insert(pq))
        .collect()
}

/// The rules agent `me` owns under `method` (empty for the manual policy).
pub fn paper_rules(method: Method, world: &WorldConfig, rc: &RuleConfig, me: AgentId) -> Result<RuleSet, String> {
    let grid = world.grid();
    let view = world.view();
    let n = world.predators;
    let v = rc.initial_value;
    // Values an offset feature takes besides the observer's own cell: the grid's other cells,
    // or through a view radius the visible ones and the directions beyond.
    let others = view.domain() as f64 - 1.0;
    let states_full = match view.radius() {
        None => (1..n as u32).fold(others, |acc, k| acc * (others - k as f64)),
        Some(_) => others.powi(n as i32),
    };
    if method == Method::Hybrid && view.radius().is_some() {
        return Err("the §4 hybrid needs full observation (world.view_radius is set)".into());
    }
    if method == Method::Hybrid && world.prey > 1 {
        return Err(format!("the §4 hybrid is defined for the paper's one prey, not world.prey = {}", world.prey));
    }
    // Counted before anything is built, so that a size that would not fit is refused at once.
    let scq_pairs = match method {
        Method::Scq => coordinated_values(&view, rc.coordination_radius),
        _ => Vec::new(),
    };
    let estimate = match method {
        Method::Il | Method::Dvf if rc.il_state == IlState::Prey => others * NUM_ACTIONS as f64,
        Method::Il | Method::Dvf if rc.il_state == IlState::Nearest => others * others * NUM_ACTIONS as f64,
        Method::Il | Method::Dvf | Method::Hybrid => states_full * NUM_ACTIONS as f64,
        Method::Mdp if me == 0 => states_full * (NUM_ACTIONS as f64).powi(n as i32),
        Method::Scq => {
            // Rule instances, what building them costs: with partners by place each of the
            // owner's pair rules applies once per partner, as by id.
            others * NUM_ACTIONS as f64
                + (n - 1 - me) as f64 * scq_pairs.len() as f64 * (NUM_ACTIONS * NUM_ACTIONS) as f64
        }
        _ => 0.0,
    };
    if estimate > rc.max_rules_per_agent as f64 {
        return Err(format!(
            "method {} with {n} predators needs about {estimate:.0} rules for agent {me}, more than \
             rules.max_rules_per_agent = {}",
            method.key(),
            rc.max_rules_per_agent
        ));
    }
    let mut rules = Vec::new();
    match method {
        Method::Manual => {}
        Method::Scq => {
            for p in distinct_values(&view, valid_offsets(grid)) {
                for a in 0..NUM_ACTIONS as u8 {
                    let mut state = vec![(Feature::Prey, p)];
                    if rc.individual_rules == IndividualRules::Uncoordinated {
                        state.push((Feature::Coordinated, 0));
                    }
                    rules.push(ValueRule { state, actions: vec![(me, a)], value: v });
                }
            }
            let partners: Vec<AgentId> = match rc.partners {
                Partners::Id => (me + 1..n).collect(),
                Partners::Place if me + 1 < n => vec![crate::rules::PARTNER],
                Partners::Place => vec![],
            };
            for j in partners {
                for &(p, q) in &scq_pairs {
                    for acts in joint_actions(&[me, j]) {
                        rules.push(ValueRule {
                            state: vec![(Feature::Prey, p), (Feature::Predator(j), q)],
                            actions: acts,
                            value: v,
                        });
                    }
                }
            }
        }
        Method::Il | Method::Dvf if rc.il_state == IlState::Prey => {
            for p in distinct_values(&view, valid_offsets(grid)) {
                for a in 0..NUM_ACTIONS as u8 {
                    rules.push(ValueRule { state: vec![(Feature::Prey, p)], actions: vec![(me, a)], value: v });
                }
            }
        }
        Method::Il | Method::Dvf if rc.il_state == IlState::Nearest => {
            if n < 2 {
                return Err("rules.il_state = nearest needs another predator to be near".into());
            }
            for_each_context(&[Feature::Prey, Feature::NearestPredator], &view, |state| {
                for a in 0..NUM_ACTIONS as u8 {
                    rules.push(ValueRule { state: state.to_vec(), actions: vec![(me, a)], value: v });
                }
            });
        }
        Method::Il | Method::Dvf => {
            for_each_full_state(world, me, &view, |state| {
                for a in 0..NUM_ACTIONS as u8 {
                    rules.push(ValueRule { state: state.to_vec(), actions: vec![(me, a)], value: v });
                }
            });
        }
        Method::Mdp => {
            if me == 0 {
                let all: Vec<AgentId> = (0..n).collect();
                let joints = joint_actions(&all);
                for_each_full_state(world, me, &view, |state| {
                    for acts in &joints {
                        rules.push(ValueRule { state: state.to_vec(), actions: acts.clone(), value: v });
                    }
                });
            }
        }
        Method::Hybrid => {
            if n != 2 {
                return Err(format!("the §4 hybrid is defined here for 2 predators, not {n}"));
            }
            let coordinated = |obs: &Observation| obs.coordinated(grid, rc.coordination_radius);
            for_each_state(world, me, |obs| {
                if coordinated(obs) {
                    if me == 0 {
                        for acts in joint_actions(&[0, 1]) {
                            rules.push(ValueRule { state: full_state(obs, &view), actions: acts, value: v });
                        }
                    }
                } else {
                    for a in 0..NUM_ACTIONS as u8 {
                        rules.push(ValueRule { state: full_state(obs, &view), actions: vec![(me, a)], value: v });
                    }
                }
            });
        }
    }
    Ok(RuleSet { rules })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn count(method: Method) -> Vec<usize> {
        let w = WorldConfig::default();
        (0..2).map(|i| paper_rules(method, &w, &RuleConfig::default(), i).unwrap().len()).collect()
    }

    #[test]
    fn coordinated_state_count_is_the_papers() {
        assert_eq!(coordinated_pairs(Grid { width: 10, height: 10 }, 2).len(), 1_248);
    }

    #[test]
    fn rule_counts_are_the_papers() {
        assert_eq!(count(Method::Scq), vec![31_695, 495]);
        assert_eq!(count(Method::Scq).iter().sum::<usize>(), 32_190);
        assert_eq!(count(Method::Il), vec![48_510, 48_510]);
        assert_eq!(count(Method::Il).iter().sum::<usize>(), 97_020);
        assert_eq!(count(Method::Mdp), vec![242_550, 0]);
        // §4 hybrid: 1,248 coordinated states × 25 joint + 8,454 uncoordinated × 5 per agent.
        assert_eq!(count(Method::Hybrid), vec![31_200 + 42_270, 42_270]);
        assert_eq!(99 * 98 - 1_248, 8_454);
    }

    #[test]
    fn with_a_view_radius_rule_counts_do_not_grow_with_the_grid() {
        let rc = RuleConfig::default();
        let counts = |n: u8, side: u16| -> Vec<usize> {
            let w = WorldConfig { predators: n, width: side, height: side, view_radius: Some(4), ..Default::default() };
            (0..n).map(|i| paper_rules(Method::Scq, &w, &rc, i).unwrap().len()).collect()
        };
        // Individual rules: the 41 cells of the radius-4 diamond and 4 directions, less the own
        // cell, × 5 actions = 220. A pair's coordinated states through the view: the other
        // within 2 (12 cells) with the prey on one of the other 39 visible cells or in one of
        // the 4 directions (516), or the prey within 2 and the other within 2 of it but not of
        // me (72): 588, × 25 joint actions.
        let (individual, pair) = (220, 588 * 25);
        assert_eq!(counts(4, 12), vec![individual + 3 * pair, individual + 2 * pair, individual + pair, individual]);
        assert_eq!(counts(4, 30), counts(4, 12));
        let sixteen = counts(16, 12);
        assert_eq!(sixteen.iter().sum::<usize>(), 16 * individual + 120 * pair);
        assert_eq!(sixteen.iter().sum::<usize>(), 1_767_520);
        assert_eq!(counts(16, 40), sixteen);
        // Independent learners see the prey and the other predator through the view: 44 values
        // each, visible ones on distinct cells (44 · 43 + 4 shared directions) × 5 actions.
        let w = WorldConfig { width: 20, height: 20, view_radius: Some(4), ..Default::default() };
        assert_eq!(paper_rules(Method::Il, &w, &rc, 0).unwrap().len(), (44 * 43 + 4) * 5);
        assert!(paper_rules(Method::Hybrid, &w, &rc, 0).unwrap_err().contains("full observation"));
    }

    #[test]
    fn independent_learners_over_a_bounded_state_have_the_same_rules_at_every_size() {
        let prey = RuleConfig { il_state: IlState::Prey, ..RuleConfig::default() };
        // The paper's 10×10 with full observation: the prey on one of the 99 other cells × 5
        // actions, SCQ's 495 individual rules without `coordinated = false`.
        let paper = WorldConfig::default();
        for method in [Method::Il, Method::Dvf] {
            for me in 0..2 {
                let rules = paper_rules(method, &paper, &prey, me).unwrap();
                assert_eq!(rules.len(), 495);
                assert!(rules.rules.iter().all(|r| r.state.len() == 1
                    && r.state[0].0 == Feature::Prey
                    && r.actions.len() == 1
                    && r.actions[0].0 == me));
            }
        }
        // Through a view of 4: 44 values of the prey × 5 = 220 an agent, at 4 and 16 predators,
        // on any grid, where the full state would not fit (44^16 · 5 at 16).
        for (n, side) in [(4u8, 12u16), (16, 20), (16, 64)] {
            let w = WorldConfig {
                predators: n,
                width: side,
                height: side,
                view_radius: Some(4),
                prey: 4,
                ..Default::default()
            };
            let counts: Vec<usize> = (0..n).map(|i| paper_rules(Method::Il, &w, &prey, i).unwrap().len()).collect();
            assert_eq!(counts, vec![220; n as usize]);
            if n == 16 {
                let full = paper_rules(Method::Il, &w, &RuleConfig::default(), 0);
                assert!(full.unwrap_err().contains("max_rules_per_agent"));
            }
        }
        // The nearest prey and the nearest other predator: with two predators the paper's
        // 99 · 98 states × 5; through a view of 4, 44 · 43 visible pairs + 4 shared directions
        // × 5 = 9,480 an agent, at 4 and 16 predators alike.
        let nearest = RuleConfig { il_state: IlState::Nearest, ..RuleConfig::default() };
        assert_eq!(paper_rules(Method::Il, &paper, &nearest, 1).unwrap().len(), 48_510);
        for n in [4u8, 16] {
            let w = WorldConfig {
                predators: n,
                width: 20,
                height: 20,
                view_radius: Some(4),
                prey: 4,
                ..Default::default()
            };
            let rules = paper_rules(Method::Dvf, &w, &nearest, n - 1).unwrap();
            assert_eq!(rules.len(), (44 * 43 + 4) * 5);
            assert!(rules.rules.iter().all(|r| r.state.len() == 2 && r.state[1].0 == Feature::NearestPredator));
        }
        // Other methods do not read it.
        let scq = |rc: &RuleConfig| paper_rules(Method::Scq, &paper, rc, 0).unwrap().len();
        assert_eq!(scq(&prey), scq(&RuleConfig::default()));
    }

    #[test]
    fn partners_by_place_make_the_rule_count_linear_in_the_predators() {
        let place = RuleConfig { partners: Partners::Place, ..RuleConfig::default() };
        let counts = |n: u8, side: u16, rc: &RuleConfig| -> Vec<(usize, usize)> {
            let w = WorldConfig { predators: n, width: side, height: side, view_radius: Some(4), ..Default::default() };
            let actions = vec![NUM_ACTIONS as u8; n as usize];
            (0..n)
                .map(|i| {
                    let c = crate::rules::CompiledRules::compile(
                        i,
                        &paper_rules(Method::Scq, &w, rc, i).unwrap(),
                        &actions,
                        &w.view(),
                    )
                    .unwrap();
                    (c.len(), c.instances)
                })
                .collect()
        };
        // The same 220 individual and 588 × 25 pair rules as by id, but one set for all partners.
        let (individual, pair) = (220, 588 * 25);
        let four = counts(4, 12, &place);
        assert_eq!(
            four.iter().map(|c| c.0).collect::<Vec<_>>(),
            vec![individual + pair, individual + pair, individual + pair, individual]
        );
        // Each applies where the rules by id do: once per partner.
        assert_eq!(
            four,
            counts(4, 12, &RuleConfig::default())
                .iter()
                .enumerate()
                .map(|(i, c)| (if i < 3 { individual + pair } else { individual }, c.1))
                .collect::<Vec<_>>()
        );
        // A pair's rules hold only with the partner within 4 (within 2 of me, or of the prey
        // within 2 of me): the reach max-plus uses to leave out pairs farther apart.
        let w = WorldConfig { predators: 4, width: 12, height: 12, view_radius: Some(4), ..Default::default() };
        let c = crate::rules::CompiledRules::compile(
            0,
            &paper_rules(Method::Scq, &w, &place, 0).unwrap(),
            &[5; 4],
            &w.view(),
        )
        .unwrap();
        assert_eq!(
            (c.member_sets(), c.scope_reach.clone()),
            (vec![vec![0], vec![0, 1], vec![0, 2], vec![0, 3]], vec![0, 4, 4, 4])
        );
        let sixteen: usize = counts(16, 20, &place).iter().map(|c| c.0).sum();
        assert_eq!(sixteen, 15 * (individual + pair) + individual);
        assert_eq!(sixteen, 224_020);
        let eight: usize = counts(8, 20, &place).iter().map(|c| c.0).sum();
        assert_eq!(sixteen - eight, 8 * (individual + pair), "each predator more adds one agent's rules");
        // With two predators there is one partner: the very rules by id.
        let w = WorldConfig::default();
        for i in 0..2 {
            let by_id = paper_rules(Method::Scq, &w, &RuleConfig::default(), i).unwrap();
            let by_place = paper_rules(Method::Scq, &w, &place, i).unwrap();
            let actions = [5u8; 2];
            let (a, b) = (
                crate::rules::CompiledRules::compile(i, &by_id, &actions, &w.view()).unwrap(),
                crate::rules::CompiledRules::compile(i, &by_place, &actions, &w.view()).unwrap(),
            );
            assert_eq!(
                (a.len(), a.instances, &a.initial, &a.entry, &a.definition_index),
                (b.len(), b.instances, &b.initial, &b.entry, &b.definition_index)
            );
        }
    }

    #[test]
    fn scq_for_more_predators_has_rules_for_every_pair() {
        let w = WorldConfig { predators: 3, ..WorldConfig::default() };
        let rc = RuleConfig::default();
        let n: Vec<usize> = (0..3).map(|i| paper_rules(Method::Scq, &w, &rc, i).unwrap().len()).collect();
        assert_eq!(n, vec![495 + 2 * 31_200, 495 + 31_200, 495]);
        assert!(paper_rules(Method::Mdp, &w, &RuleConfig { max_rules_per_agent: 1_000_000, ..rc }, 0).is_err());
        // The bound applies to sparse cooperative rules too, before they are built.
        let small = RuleConfig { max_rules_per_agent: 31_694, ..RuleConfig::default() };
        let e = paper_rules(Method::Scq, &WorldConfig::default(), &small, 0).unwrap_err();
        assert!(e.contains("rules.max_rules_per_agent"), "{e}");
        assert!(paper_rules(Method::Scq, &WorldConfig::default(), &small, 1).is_ok());
    }
}
