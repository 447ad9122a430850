//! Value rules ⟨ρ; state context ∧ action context : v⟩ and their index.
//!
//! A rule's **state context** is a conjunction over the owner's observation features
//! ([`Feature`]); its **action context** is a conjunction of (agent, action) pairs. The agents of
//! the action context are the rule's *members* (n_j of Eq. 9). An action no rule mentions is
//! worth 0.
//!
//! Conditioning on an observation is an index lookup: rules are grouped by the set of features
//! their state context mentions (a *pattern*); within a pattern, by the values of those features
//! (a *bucket*, found by a dense or hashed key); within a bucket, by member set (a *group*, whose
//! rules all fall into one payoff table over the members). Values live in a separate `Vec<f64>`
//! in compiled order, one per run, so the structure is shared.

use std::collections::HashMap;

use protocol::FactorBatch;
use serde::{Deserialize, Serialize};
use world::{AgentId, Feature, FeatureVec, View, NO_VALUE};

/// A problem in a rule set; says which rule and what.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RuleError {
    /// A rule names an agent outside `0..agents`.
    #[error("rule {rule}: agent {agent} does not exist (there are {agents} agents)")]
    UnknownAgent {
        /// Index of the rule in its set.
        rule: usize,
        /// The agent.
        agent: usize,
        /// Number of agents.
        agents: usize,
    },
    /// An action outside the agent's action count.
    #[error("rule {rule}: agent {agent} has no action {action} (it has {count})")]
    UnknownAction {
        /// Index of the rule.
        rule: usize,
        /// The agent.
        agent: usize,
        /// The action.
        action: usize,
        /// Its action count.
        count: usize,
    },
    /// The same agent twice in one action context.
    #[error("rule {rule}: agent {agent} appears twice in the action context")]
    DuplicateAgent {
        /// Index of the rule.
        rule: usize,
        /// The agent.
        agent: usize,
    },
    /// The same feature twice in one state context.
    #[error("rule {rule}: feature {feature} appears twice in the state context")]
    DuplicateFeature {
        /// Index of the rule.
        rule: usize,
        /// The feature's name.
        feature: String,
    },
    /// A feature value outside its domain.
    #[error("rule {rule}: value {value} is outside the domain of feature {feature} ({domain} values)")]
    FeatureValue {
        /// Index of the rule.
        rule: usize,
        /// The feature's name.
        feature: String,
        /// The value.
        value: u32,
        /// The domain size.
        domain: u32,
    },
    /// A value that is not a finite number.
    #[error("rule {rule}: value {value} is not finite")]
    NotFinite {
        /// Index of the rule.
        rule: usize,
        /// The value.
        value: f64,
    },
    /// Anything else, with context.
    #[error("{0}")]
    Other(String),
}

/// In a rule's definition, the partner of a pair rule named by its place rather than its id:
/// the rule applies to each predator numbered above the owner in turn (its action context names
/// that predator, and a state feature `Feature::Predator(PARTNER)` reads that predator's cell),
/// with **one value** learned from all of them. A rule set whose pair rules name their partner
/// this way has a number of values that does not grow with the number of predators.
pub const PARTNER: AgentId = 0xFE;

/// A value rule in its definition form.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ValueRule {
    /// State context: (feature, value) pairs that must all hold in the owner's observation.
    pub state: Vec<(Feature, u16)>,
    /// Action context: (agent, action) pairs that must all hold.
    pub actions: Vec<(AgentId, u8)>,
    /// The rule's payoff ρ.
    pub value: f64,
}

/// The rules one agent owns, in definition order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
pub struct RuleSet {
    /// The rules.
    pub rules: Vec<ValueRule>,
}

impl RuleSet {
    /// Number of rules.
    pub fn len(&self) -> usize {
        self.rules.len()
    }

    /// Whether the set is empty.
    pub fn is_empty(&self) -> bool {
        self.rules.is_empty()
    }
}

/// A set of agents, ascending, as a fixed array.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub struct Scope {
    /// The agents (first `len`).
    pub agents: [AgentId; world::MAX_AGENTS],
    /// How many.
    pub len: u8,
}

impl Scope {
    /// A scope from ascending agents.
    pub fn from_sorted(agents: &[AgentId]) -> Scope {
        let mut s = Scope::default();
        s.agents[..agents.len()].copy_from_slice(agents);
        s.len = agents.len() as u8;
        s
    }

    /// The agents.
    pub fn as_slice(&self) -> &[AgentId] {
        &self.agents[..self.len as usize]
    }

    /// Table length over these agents.
    pub fn table_len(&self, actions: &[u8]) -> usize {
        self.as_slice().iter().map(|&a| actions[a as usize] as usize).product()
    }

    /// Row-major table index of a joint action (first agent slowest).
    #[inline]
    pub fn index_of(&self, actions: &[u8], joint: &[u8]) -> usize {
        let mut idx = 0usize;
        for &a in self.as_slice() {
            idx = idx * actions[a as usize] as usize + joint[a as usize] as usize;
        }
        idx
    }

    /// Whether `agent` is in the scope.
    pub fn contains(&self, agent: AgentId) -> bool {
        self.as_slice().contains(&agent)
    }
}

/// A group of rules of one bucket that share a member set.
#[derive(Clone, Copy, Debug)]
pub struct Group {
    /// Index into [`CompiledRules::scopes`].
    pub scope: u16,
    /// Start of its rules' values (compiled order); the groups of a [`PARTNER`] rule's
    /// instances, one per partner, share one range.
    pub start: u32,
    /// End of the range.
    pub end: u32,
    /// Whether the group has exactly one rule per table entry, in entry order (then entry e is
    /// value `start + e`, and conditioning is a copy).
    pub complete: bool,
    /// Whether it is the last group of its bucket (a bucket's groups follow one another).
    pub last: bool,
    /// The member of a complete group over one agent (an individual rule table: rule
    /// `start + a` holds when that agent takes action `a`), else [`NO_MEMBER`].
    pub single: AgentId,
}

/// [`Group::single`] of a group that is not a complete table over one agent.
pub const NO_MEMBER: AgentId = AgentId::MAX;

/// The groups of one bucket, in order (see [`CompiledRules::bucket_groups`]).
#[derive(Clone, Debug)]
pub struct BucketGroups<'a> {
    rest: std::slice::Iter<'a, Group>,
    done: bool,
}

impl<'a> Iterator for BucketGroups<'a> {
    type Item = &'a Group;

    #[inline]
    fn next(&mut self) -> Option<&'a Group> {
        if self.done {
            return None;
        }
        let g = self.rest.next()?;
        self.done = g.last;
        Some(g)
    }
}

#[derive(Clone, Debug)]
enum KeyIndex {
    Dense(Vec<u32>),
    Sparse(HashMap<u64, u32>),
}

#[derive(Clone, Debug)]
struct Pattern {
    features: Vec<(usize, u64)>, // (slot, multiplier)
    index: KeyIndex,
    /// The feature (slot) whose value rules out most observations before the key is formed,
    /// with the values some rule of the pattern has for it (a bit each): most of a partner
    /// pattern's lookups miss (the partner is not near), and this answers them without the
    /// key or the index. `None` where every value of every feature has a rule.
    gate: Option<(usize, Vec<u64>)>,
}

/// Reusable scratch for [`CompiledRules::condition_into`].
#[derive(Clone, Debug, Default)]
pub struct ConditionScratch {
    slot: Vec<u32>,
    touched: Vec<u16>,
}

/// Bucket id meaning "no bucket".
pub const NO_BUCKET: u32 = u32::MAX;

/// `rule` with [`PARTNER`] replaced by predator `j`.
fn with_partner(rule: &ValueRule, j: AgentId) -> ValueRule {
    let state = rule
        .state
        .iter()
        .map(|&(f, v)| if f == Feature::Predator(PARTNER) { (Feature::Predator(j), v) } else { (f, v) })
        .collect();
    let actions = rule.actions.iter().map(|&(a, x)| (if a == PARTNER { j } else { a }, x)).collect();
    ValueRule { state, actions, value: rule.value }
}

/// A rule instance, validated: its features sorted, its members and their actions.
struct Norm {
    features: Vec<(Feature, u16)>,
    scope: Scope,
    joint: [u8; world::MAX_AGENTS],
    /// Its rule in the definition (instances of a `PARTNER` rule share it, and its value).
    def: u32,
}

/// Validates rule `r` (or one instance of it) owned by `owner`.
fn normalise(
    owner: AgentId,
    r: usize,
    state: &[(Feature, u16)],
    rule_actions: &[(AgentId, u8)],
    actions: &[u8],
    view: &View,
) -> Result<Norm, RuleError> {
    let agents = actions.len();
    let mut features = state.to_vec();
    features.sort_by_key(|f| f.0);
    for w in features.windows(2) {
        if w[0].0 == w[1].0 {
            return Err(RuleError::DuplicateFeature { rule: r, feature: w[0].0.name() });
        }
    }
    for &(f, v) in &features {
        if let Feature::Predator(j) = f {
            if j as usize >= agents || j == owner {
                return Err(RuleError::Other(format!(
                    "rule {r}: feature {} is not observed by agent {owner}",
                    f.name()
                )));
            }
        }
        let domain = f.domain(view);
        if v as u32 >= domain {
            return Err(RuleError::FeatureValue { rule: r, feature: f.name(), value: v as u32, domain });
        }
    }
    let mut acts = rule_actions.to_vec();
    acts.sort();
    acts.dedup();
    let mut joint = [0u8; world::MAX_AGENTS];
    let mut members = Vec::with_capacity(acts.len());
    for &(a, act) in &acts {
        if a as usize >= agents {
            return Err(RuleError::UnknownAgent { rule: r, agent: a as usize, agents });
        }
        if act >= actions[a as usize] {
            return Err(RuleError::UnknownAction {
                rule: r,
                agent: a as usize,
                action: act as usize,
                count: actions[a as usize] as usize,
            });
        }
        if members.last() == Some(&a) {
            return Err(RuleError::DuplicateAgent { rule: r, agent: a as usize });
        }
        members.push(a);
        joint[a as usize] = act;
    }
    Ok(Norm { features, scope: Scope::from_sorted(&members), joint, def: r as u32 })
}

/// A rule set compiled for conditioning by index lookup.
#[derive(Clone, Debug)]
pub struct CompiledRules {
    /// Owner.
    pub owner: AgentId,
    /// Action count of every agent.
    pub actions: Vec<u8>,
    patterns: Vec<Pattern>,
    /// All groups, bucket by bucket: a bucket is the index of its first group, so that a
    /// lookup goes from the key's index straight to the groups, without an array of bucket
    /// starts in between (one dependent load, mostly a cache miss, fewer).
    pub groups: Vec<Group>,
    /// Distinct member sets.
    pub scopes: Vec<Scope>,
    /// Per value (compiled order): its entry in its scope's table.
    pub entry: Vec<u32>,
    /// Per value: its rule in the definition.
    pub definition_index: Vec<u32>,
    /// Initial values in compiled order.
    pub initial: Vec<f64>,
    /// Every agent that is a member of some rule.
    pub members: Vec<AgentId>,
    /// Rule instances: a rule with a [`PARTNER`] counts once per partner; any other once.
    pub instances: usize,
    /// Per member set: how far apart (toroidal Manhattan distance) its members can be for one
    /// of its rules to hold — for a pair of the owner and a partner whose cell every rule of
    /// the pair names — or `u32::MAX` (unbounded); 0 for the owner alone.
    pub scope_reach: Vec<u32>,
}

impl CompiledRules {
    /// Compiles `set` owned by `owner`, validating every rule against the agents' action counts
    /// and the owner's view of the grid (for feature domains).
    pub fn compile(owner: AgentId, set: &RuleSet, actions: &[u8], view: &View) -> Result<CompiledRules, RuleError> {
        let agents = actions.len();
        // Validate and normalise each rule.
        let mut norm = Vec::with_capacity(set.rules.len());
        for (r, rule) in set.rules.iter().enumerate() {
            if !rule.value.is_finite() {
                return Err(RuleError::NotFinite { rule: r, value: rule.value });
            }
            let names_partner = rule.actions.iter().any(|&(a, _)| a == PARTNER)
                || rule.state.iter().any(|&(f, _)| f == Feature::Predator(PARTNER));
            if !names_partner {
                norm.push(normalise(owner, r, &rule.state, &rule.actions, actions, view)?);
                continue;
            }
            if !rule.actions.iter().any(|&(a, _)| a == PARTNER) {
                return Err(RuleError::Other(format!(
                    "rule {r}: reads the partner's cell but its action context names no partner"
                )));
            }
            // One instance per predator above the owner, all sharing the rule's one value.
            if owner as usize + 1 >= agents {
                // No partner: the rule applies nowhere, but is checked as if one existed.
                let mut with_one = actions.to_vec();
                with_one.push(actions.iter().copied().max().unwrap_or(0));
                let one = with_partner(rule, agents as AgentId);
                normalise(owner, r, &one.state, &one.actions, &with_one, view)?;
            }
            for j in owner + 1..agents as AgentId {
                let one = with_partner(rule, j);
                norm.push(normalise(owner, r, &one.state, &one.actions, actions, view)?);
            }
        }

        // Patterns: distinct feature sets.
        let mut pattern_of: HashMap<Vec<Feature>, usize> = HashMap::new();
        let mut pattern_feats: Vec<Vec<Feature>> = Vec::new();
        let mut scope_of: HashMap<Scope, u16> = HashMap::new();
        let mut scopes: Vec<Scope> = Vec::new();
        // (pattern, key, scope, entry, def index)
        let mut keyed: Vec<(usize, u64, u16, u32, u32)> = Vec::with_capacity(norm.len());
        // Per feature value of an offset: the distance of its cell (u32::MAX: a direction beyond
        // the view); per member set: how far apart its members can be for one of its rules to hold.
        let mut distance_of = vec![u32::MAX; view.domain() as usize];
        let grid = view.grid();
        for i in 0..grid.cells() as u16 {
            let off = grid.offset_from_index(i);
            if view.sees(off) {
                distance_of[view.value(off) as usize] = world::Grid::manhattan(off);
            }
        }
        let mut scope_reach: Vec<u32> = Vec::new();
        for n in &norm {
            let fs: Vec<Feature> = n.features.iter().map(|f| f.0).collect();
            let p = *pattern_of.entry(fs.clone()).or_insert_with(|| {
                pattern_feats.push(fs);
                pattern_feats.len() - 1
            });
            let mut key = 0u64;
            for &(f, v) in &n.features {
                key = key * f.domain(view) as u64 + v as u64;
            }
            let s = *scope_of.entry(n.scope).or_insert_with(|| {
                scopes.push(n.scope);
                (scopes.len() - 1) as u16
            });
            if scopes.len() > u16::MAX as usize {
                return Err(RuleError::Other("too many distinct member sets".into()));
            }
            let entry = n.scope.index_of(actions, &n.joint) as u32;
            keyed.push((p, key, s, entry, n.def));
            if scope_reach.len() < scopes.len() {
                scope_reach.push(0);
            }
            let reach = match *n.scope.as_slice() {
                [_] => 0,
                // A pair of the owner and a partner whose cell the rule names: they are at most
                // that far apart when it holds.
                [a, b] if a == owner || b == owner => {
                    let partner = if a == owner { b } else { a };
                    n.features
                        .iter()
                        .find(|f| f.0 == Feature::Predator(partner))
                        .map_or(u32::MAX, |&(_, v)| distance_of[v as usize])
                }
                _ => u32::MAX,
            };
            scope_reach[s as usize] = scope_reach[s as usize].max(reach);
        }
        keyed.sort_unstable();

        let mut patterns: Vec<Pattern> = pattern_feats
            .iter()
            .map(|fs| {
                let mut mult = 1u64;
                let mut features = vec![(0usize, 0u64); fs.len()];
                for (k, f) in fs.iter().enumerate().rev() {
                    features[k] = (f.slot(), mult);
                    mult = mult.saturating_mul(f.domain(view) as u64);
                }
                let index = if mult <= 1 << 22 {
                    KeyIndex::Dense(vec![NO_BUCKET; mult as usize])
                } else {
                    KeyIndex::Sparse(HashMap::new())
                };
                Pattern { features, index, gate: None }
            })
            .collect();
        // `keyed` is sorted by pattern first.
        for (p, pattern) in patterns.iter_mut().enumerate() {
            let (from, to) = (keyed.partition_point(|k| k.0 < p), keyed.partition_point(|k| k.0 <= p));
            let keys = keyed[from..to].iter().map(|k| k.1);
            pattern.gate = Self::gate_of(&pattern_feats[p], &pattern.features, view, keys);
        }

        let mut groups: Vec<Group> = Vec::new();
        // Per value (in compiled order): its entry, its definition rule and its initial value.
        // A definition rule has one value; the instances of a `PARTNER` rule are groups of other
        // buckets over the same value range.
        let mut entry = Vec::with_capacity(set.rules.len());
        let mut definition_index = Vec::with_capacity(set.rules.len());
        let mut initial = Vec::with_capacity(set.rules.len());
        let mut value_of = vec![u32::MAX; set.rules.len()];
        let mut i = 0;
        while i < keyed.len() {
            let (p, key, ..) = keyed[i];
            let bucket = groups.len() as u32;
            match &mut patterns[p].index {
                KeyIndex::Dense(v) => v[key as usize] = bucket,
                KeyIndex::Sparse(m) => {
                    m.insert(key, bucket);
                }
            }
            while i < keyed.len() && keyed[i].0 == p && keyed[i].1 == key {
                let s = keyed[i].2;
                let first = i;
                while i < keyed.len() && keyed[i].0 == p && keyed[i].1 == key && keyed[i].2 == s {
                    i += 1;
                }
                let instances = &keyed[first..i];
                let start = match value_of[instances[0].4 as usize] {
                    u32::MAX => {
                        let start = entry.len() as u32;
                        for (k, &(.., e, def)) in instances.iter().enumerate() {
                            if value_of[def as usize] != u32::MAX {
                                return Err(RuleError::Other(format!(
                                    "rule {def}: a partner rule shares its state context with rules of another"
                                )));
                            }
                            value_of[def as usize] = start + k as u32;
                            entry.push(e);
                            definition_index.push(def);
                            initial.push(set.rules[def as usize].value);
                        }
                        start
                    }
                    start => {
                        // Another partner's instance: the same rules, in the same order.
                        let same = instances.iter().enumerate().all(|(k, &(.., e, def))| {
                            value_of[def as usize] == start + k as u32 && entry[(start as usize) + k] == e
                        });
                        if !same {
                            return Err(RuleError::Other(format!(
                                "rule {}: a partner rule's instances differ between partners",
                                instances[0].4
                            )));
                        }
                        start
                    }
                };
                let end = start + instances.len() as u32;
                let len = scopes[s as usize].table_len(actions);
                let complete = instances.len() == len && (start..end).all(|k| entry[k as usize] == k - start);
                let scope = &scopes[s as usize];
                let single = if complete && scope.len == 1 { scope.agents[0] } else { NO_MEMBER };
                groups.push(Group { scope: s, start, end, complete, last: false, single });
            }
            // Every bucket has a group: it was made for a key some rule has.
            if let Some(g) = groups.last_mut() {
                g.last = true;
            }
        }
        // Rules with no instance (a `PARTNER` rule of the highest-numbered owner) keep a value.
        for (def, v) in value_of.iter_mut().enumerate() {
            if *v == u32::MAX {
                *v = entry.len() as u32;
                entry.push(0);
                definition_index.push(def as u32);
                initial.push(set.rules[def].value);
            }
        }
        let instances = keyed.len();
        let mut members: Vec<AgentId> = scopes.iter().flat_map(|s| s.as_slice().to_vec()).collect();
        members.sort();
        members.dedup();
        Ok(CompiledRules {
            owner,
            actions: actions.to_vec(),
            patterns,
            groups,
            scopes,
            entry,
            definition_index,
            initial,
            members,
            instances,
            scope_reach,
        })
    }

    /// The gate of a pattern over `feats` (slots and multipliers `features`) whose rules have
    /// `keys`: of the features whose values the rules do not all cover, the one whose rules
    /// cover the fewest (see `Pattern::gate`).
    fn gate_of(
        feats: &[Feature],
        features: &[(usize, u64)],
        view: &View,
        keys: impl Iterator<Item = u64> + Clone,
    ) -> Option<(usize, Vec<u64>)> {
        // A feature's value is read back off the key only while the keys do not overflow.
        feats.iter().try_fold(1u64, |m, f| m.checked_mul(f.domain(view) as u64))?;
        let mut best: Option<(u32, usize, Vec<u64>)> = None;
        for (k, (&f, &(_, mult))) in feats.iter().zip(features).enumerate() {
            let domain = f.domain(view) as u64;
            let mut bits = vec![0u64; (domain as usize).div_ceil(64)];
            for key in keys.clone() {
                let v = (key / mult % domain) as usize;
                bits[v / 64] |= 1 << (v % 64);
            }
            let covered: u32 = bits.iter().map(|w| w.count_ones()).sum();
            if (covered as u64) < domain && best.as_ref().is_none_or(|b| covered < b.0) {
                best = Some((covered, k, bits));
            }
        }
        best.map(|(_, k, bits)| (features[k].0, bits))
    }

    /// Number of rules, each with its one value (a [`PARTNER`] rule counts once).
    pub fn len(&self) -> usize {
        self.entry.len()
    }

    /// The distinct member sets of the rules (for the [`crate::ve::Topology`]).
    pub fn member_sets(&self) -> Vec<Vec<AgentId>> {
        self.scopes.iter().map(|s| s.as_slice().to_vec()).collect()
    }

    /// Whether there are no rules.
    pub fn is_empty(&self) -> bool {
        self.entry.is_empty()
    }

    /// Whether some rule's state context mentions `feature`.
    pub fn reads(&self, feature: Feature) -> bool {
        self.patterns.iter().any(|p| p.features.iter().any(|&(slot, _)| slot == feature.slot()))
    }

    /// Number of patterns (the most buckets one observation can match).
    pub fn patterns(&self) -> usize {
        self.patterns.len()
    }

    /// The buckets matching a feature vector, one slot per pattern ([`NO_BUCKET`] if none).
    #[inline]
    pub fn matching(&self, features: &FeatureVec, out: &mut [u32]) {
        for (p, pat) in self.patterns.iter().enumerate() {
            if let Some((slot, bits)) = &pat.gate {
                // A value no rule of the pattern has (NO_VALUE among them): no bucket.
                let v = features[*slot] as usize;
                if bits.get(v / 64).is_none_or(|w| w >> (v % 64) & 1 == 0) {
                    out[p] = NO_BUCKET;
                    continue;
                }
            }
            let mut key = 0u64;
            let mut ok = true;
            for &(slot, mult) in &pat.features {
                let v = features[slot];
                if v == NO_VALUE {
                    ok = false;
                    break;
                }
                key += v as u64 * mult;
            }
            out[p] = if !ok {
                NO_BUCKET
            } else {
                match &pat.index {
                    KeyIndex::Dense(v) => v.get(key as usize).copied().unwrap_or(NO_BUCKET),
                    KeyIndex::Sparse(m) => m.get(&key).copied().unwrap_or(NO_BUCKET),
                }
            };
        }
    }

    /// The member sets of the rules whose state context holds for `features` (each once,
    /// ascending): the agents this owner's rules couple in that state. For pictures of the
    /// coordination graph, not the hot path (it allocates).
    pub fn active_member_sets(&self, features: &FeatureVec) -> Vec<Vec<AgentId>> {
        let mut buckets = vec![NO_BUCKET; self.patterns.len()];
        self.matching(features, &mut buckets);
        let mut scopes: Vec<u16> =
            buckets.iter().filter(|&&b| b != NO_BUCKET).flat_map(|&b| self.bucket_groups(b).map(|g| g.scope)).collect();
        scopes.sort_unstable();
        scopes.dedup();
        scopes.into_iter().map(|s| self.scopes[s as usize].as_slice().to_vec()).collect()
    }

    /// Asks the cache for the first group of each matched bucket, ahead of
    /// [`CompiledRules::prefetch`] (a hint: nothing the program sees is read or changed).
    #[inline]
    pub fn prefetch_groups(&self, buckets: &[u32]) {
        for &b in buckets {
            if let Some(g) = self.groups.get(b as usize) {
                prefetch(g);
            }
        }
    }

    /// Asks the cache for the values in `values` of each matched bucket's first group (at
    /// most [`PREFETCH_LINES`] cache lines a group), ahead of conditioning on `buckets`.
    #[inline]
    pub fn prefetch(&self, buckets: &[u32], values: &[f64]) {
        for &b in buckets {
            if let Some(g) = self.groups.get(b as usize) {
                let (start, end) = (g.start as usize, (g.end as usize).min(values.len()));
                for at in (start..end).step_by(LINE_VALUES).take(PREFETCH_LINES) {
                    prefetch(&values[at]);
                }
                if let Some(last) = end.checked_sub(1).filter(|&last| last >= start) {
                    prefetch(&values[last]);
                }
            }
        }
    }

    /// The groups of a bucket (one at least).
    #[inline]
    pub fn bucket_groups(&self, bucket: u32) -> BucketGroups<'_> {
        BucketGroups { rest: self.groups[bucket as usize..].iter(), done: false }
    }

    /// Like [`CompiledRules::for_each_active`], for the rules that have `member` among their
    /// members only (the other groups are skipped before their entry is computed).
    #[inline]
    pub fn for_each_active_with(
        &self,
        buckets: &[u32],
        joint: &[u8],
        member: AgentId,
        mut f: impl FnMut(usize, &Scope),
    ) {
        self.for_each_active_where(buckets, joint, |s| s.contains(member), |r, _, s| f(r, s));
    }

    /// [`CompiledRules::for_each_active_with`] for many joint actions in one walk: calls
    /// `f(k, value, scope)` for every rule with `member` among its members whose action
    /// context holds in `joints[k]`. For each `k` the rules come in the same order as a walk
    /// for `joints[k]` alone, so that sums built per `k` are bit for bit those of separate
    /// walks; the buckets and groups are read once instead of once per joint action.
    pub fn for_each_active_with_each(
        &self,
        buckets: &[u32],
        joints: &[[u8; world::MAX_AGENTS]],
        member: AgentId,
        mut f: impl FnMut(usize, usize, &Scope),
    ) {
        for &b in buckets {
            if b == NO_BUCKET {
                continue;
            }
            for g in self.bucket_groups(b) {
                let scope = &self.scopes[g.scope as usize];
                if !scope.contains(member) {
                    continue;
                }
                for (k, joint) in joints.iter().enumerate() {
                    let e = scope.index_of(&self.actions, joint);
                    if g.complete {
                        f(k, g.start as usize + e, scope);
                    } else {
                        for r in g.start as usize..g.end as usize {
                            if self.entry[r] as usize == e {
                                f(k, r, scope);
                            }
                        }
                    }
                }
            }
        }
    }

    /// Calls `f(value, scope)` for every rule of `buckets` whose action context holds in `joint`
    /// (`value` indexes the rule's value).
    #[inline]
    pub fn for_each_active(&self, buckets: &[u32], joint: &[u8], mut f: impl FnMut(usize, &Scope)) {
        self.for_each_active_where(buckets, joint, |_| true, |r, _, s| f(r, s));
    }

    /// Like [`CompiledRules::for_each_active`], also giving the index of the rule's member set
    /// in [`CompiledRules::scopes`] (one value may serve several, see [`PARTNER`]).
    #[inline]
    pub fn for_each_active_scoped(&self, buckets: &[u32], joint: &[u8], f: impl FnMut(usize, u16, &Scope)) {
        self.for_each_active_where(buckets, joint, |_| true, f);
    }

    /// Calls `f(rule)` for every rule of `buckets` whose action context holds in `joint` and
    /// whose member set passes `keep` (in bucket, group, rule order).
    #[inline(always)]
    fn for_each_active_where(
        &self,
        buckets: &[u32],
        joint: &[u8],
        keep: impl Fn(&Scope) -> bool,
        mut f: impl FnMut(usize, u16, &Scope),
    ) {
        for &b in buckets {
            if b == NO_BUCKET {
                continue;
            }
            for g in self.bucket_groups(b) {
                let scope = &self.scopes[g.scope as usize];
                if !keep(scope) {
                    continue;
                }
                let e = scope.index_of(&self.actions, joint);
                if g.complete {
                    f(g.start as usize + e, g.scope, scope);
                } else {
                    for r in g.start as usize..g.end as usize {
                        if self.entry[r] as usize == e {
                            f(r, g.scope, scope);
                        }
                    }
                }
            }
        }
    }

    /// Eq. 9 in the state of `buckets` and joint action `joint`: adds each rule active there,
    /// its value in `values` divided by its member count, to `q` of every member, appends
    /// (rule, member set) to `active`, and returns the members met as a bit set. The same
    /// rules, order and arithmetic as [`CompiledRules::for_each_active_scoped`] with that body,
    /// but a complete table over one agent is read straight off that agent's action (its value
    /// divided by one is the value itself, exactly), without the member set's loops. The
    /// actions of `joint` that a rule's members take must be in range (checked on receipt).
    #[inline]
    pub fn add_active_shares(
        &self,
        buckets: &[u32],
        joint: &[u8],
        values: &[f64],
        q: &mut [f64; world::MAX_AGENTS],
        active: &mut Vec<(u32, u16)>,
    ) -> u32 {
        let mut members = 0u32;
        for &b in buckets {
            if b == NO_BUCKET {
                continue;
            }
            for g in self.bucket_groups(b) {
                if g.single != NO_MEMBER {
                    let m = g.single as usize;
                    debug_assert!(joint[m] < self.actions[m]);
                    let r = g.start as usize + joint[m] as usize;
                    active.push((r as u32, g.scope));
                    q[m] += values[r];
                    members |= 1 << m;
                    continue;
                }
                let scope = &self.scopes[g.scope as usize];
                let mut add = |r: usize| {
                    active.push((r as u32, g.scope));
                    let share = values[r] / scope.len as f64;
                    for &i in scope.as_slice() {
                        q[i as usize] += share;
                        members |= 1 << i;
                    }
                };
                let e = scope.index_of(&self.actions, joint);
                if g.complete {
                    add(g.start as usize + e);
                } else {
                    for r in g.start as usize..g.end as usize {
                        if self.entry[r] as usize == e {
                            add(r);
                        }
                    }
                }
            }
        }
        members
    }

    /// Appends to `batch` the payoff functions of the matched `buckets` with `values`: one
    /// table per member set, summing the rules of that set (in a fixed order). Does not close
    /// the lane.
    pub fn condition_into(
        &self,
        buckets: &[u32],
        values: &[f64],
        batch: &mut FactorBatch,
        scratch: &mut ConditionScratch,
    ) {
        if scratch.slot.len() < self.scopes.len() {
            scratch.slot.resize(self.scopes.len(), u32::MAX);
        }
        let slot = &mut scratch.slot;
        for &b in buckets {
            if b == NO_BUCKET {
                continue;
            }
            for g in self.bucket_groups(b) {
                let scope = &self.scopes[g.scope as usize];
                let len = scope.table_len(&self.actions);
                let off = match slot[g.scope as usize] {
                    u32::MAX => {
                        let off = batch.values.len();
                        batch.factors.push(protocol::FactorHeader {
                            scope: scope.agents,
                            len: scope.len,
                            origin: protocol::NO_ORIGIN,
                            offset: off as u32,
                        });
                        slot[g.scope as usize] = off as u32;
                        scratch.touched.push(g.scope);
                        if g.complete {
                            // The table's first group fills it in one pass: 0.0 + v is what
                            // adding v to a zeroed entry gives (also for v = -0.0).
                            batch.values.extend(values[g.start as usize..g.end as usize].iter().map(|&v| 0.0 + v));
                            continue;
                        }
                        batch.values.resize(off + len, 0.0);
                        off
                    }
                    off => off as usize,
                };
                self.add_group(g, values, &mut batch.values[off..off + len]);
            }
        }
        for &t in &scratch.touched {
            slot[t as usize] = u32::MAX;
        }
        scratch.touched.clear();
    }

    /// Whether every member set is the owner alone or empty: conditioning then gives one table
    /// over the owner and a constant, which [`CompiledRules::condition_alone`] writes densely.
    pub fn over_owner_only(&self) -> bool {
        self.scopes.iter().all(|s| s.len == 0 || (s.len == 1 && s.agents[0] == self.owner))
    }

    /// For a rule set [`CompiledRules::over_owner_only`]: what [`CompiledRules::condition_into`]
    /// would append for the matched `buckets`, without its headers. Adds the table over the
    /// owner into `table` (one entry per owner action, given zeroed) and returns the constant
    /// (the rules without actions). Both are summed from zero in the order `condition_into`
    /// sums them, so the bits are the same.
    #[inline]
    pub fn condition_alone(&self, buckets: &[u32], values: &[f64], table: &mut [f64]) -> f64 {
        let mut constant = 0.0;
        for &b in buckets {
            if b == NO_BUCKET {
                continue;
            }
            for g in self.bucket_groups(b) {
                if self.scopes[g.scope as usize].len == 0 {
                    // The constant is a table of one entry.
                    self.add_group(g, values, std::slice::from_mut(&mut constant));
                } else {
                    self.add_group(g, values, table);
                }
            }
        }
        constant
    }

    /// Adds group `g`'s rules with `values` into its member set's `table`, rule by rule in
    /// order (conditioning's one summation).
    #[inline(always)]
    fn add_group(&self, g: &Group, values: &[f64], table: &mut [f64]) {
        if g.complete {
            for (t, v) in table.iter_mut().zip(&values[g.start as usize..g.end as usize]) {
                *t += *v;
            }
        } else {
            for r in g.start as usize..g.end as usize {
                table[self.entry[r] as usize] += values[r];
            }
        }
    }

    /// Values in definition order (to export a learned rule set).
    pub fn to_definition_order(&self, values: &[f64]) -> Vec<f64> {
        let mut out = vec![0.0; values.len()];
        for (c, &d) in self.definition_index.iter().enumerate() {
            out[d as usize] = values[c];
        }
        out
    }

    /// Values in compiled order from definition order.
    pub fn from_definition_order(&self, values: &[f64]) -> Vec<f64> {
        self.definition_index.iter().map(|&d| values[d as usize]).collect()
    }
}

/// Values in a 64-byte cache line.
const LINE_VALUES: usize = 64 / std::mem::size_of::<f64>();

/// The most cache lines of one group [`CompiledRules::prefetch`] asks for: a joint-action
/// table of two predators (25 values) spans four or five.
pub const PREFETCH_LINES: usize = 8;

/// A hint to the cache that `x` will be read soon.
#[inline(always)]
fn prefetch<T>(x: &T) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: a prefetch reads nothing the program sees, and the address is a reference's
    // (safe to call since Rust 1.87; `unsafe` for the older compilers `rust-version` allows).
    #[allow(unused_unsafe)]
    unsafe {
        use std::arch::x86_64::{_mm_prefetch, _MM_HINT_T0};
        _mm_prefetch::<_MM_HINT_T0>((x as *const T).cast::<i8>());
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = x;
}

#[cfg(test)]
mod tests {
    use super::*;
    use world::FEATURE_SLOTS;

    fn grid() -> world::Grid {
        world::Grid { width: 10, height: 10 }
    }

    #[test]
    fn conditioning_finds_exactly_the_matching_rules() {
        let set = RuleSet {
            rules: vec![
                ValueRule { state: vec![(Feature::Prey, 3)], actions: vec![(0, 1)], value: 1.0 },
                ValueRule { state: vec![(Feature::Prey, 3)], actions: vec![(0, 2)], value: 2.0 },
                ValueRule { state: vec![(Feature::Prey, 4)], actions: vec![(0, 2)], value: 3.0 },
                ValueRule {
                    state: vec![(Feature::Prey, 3), (Feature::Predator(1), 7)],
                    actions: vec![(1, 0), (0, 2)],
                    value: 4.0,
                },
                ValueRule { state: vec![], actions: vec![(1, 4)], value: 5.0 },
            ],
        };
        let c = CompiledRules::compile(0, &set, &[5, 5], &View::full(grid())).unwrap();
        assert_eq!(c.len(), 5);
        assert_eq!(c.members, vec![0, 1]);
        let mut f = [NO_VALUE; FEATURE_SLOTS];
        f[0] = 3;
        f[2] = 7;
        let mut b = vec![0; c.patterns()];
        c.matching(&f, &mut b);
        let mut hit = vec![];
        c.for_each_active(&b, &[2, 0], |r, _| hit.push(c.initial[r]));
        hit.sort_by(f64::total_cmp);
        assert_eq!(hit, vec![2.0, 4.0]);
        let mut hit = vec![];
        c.for_each_active(&b, &[1, 4], |r, _| hit.push(c.initial[r]));
        hit.sort_by(f64::total_cmp);
        assert_eq!(hit, vec![1.0, 5.0]);
        let back = c.to_definition_order(&c.initial);
        assert_eq!(back, vec![1.0, 2.0, 3.0, 4.0, 5.0]);
    }

    /// Eq. 9's shares read straight off an individual table are those of the generic walk, bit
    /// for bit, with the same active rules in the same order and the same members met: for
    /// complete tables over agent 0 and over agent 1, an incomplete one, pairs, constants and
    /// rules that match nothing, at every joint action.
    #[test]
    fn shares_read_off_individual_tables_are_the_generic_walks() -> Result<(), RuleError> {
        let mut rules = vec![];
        let mut value = 0.1f64;
        let mut next = || {
            value = value * 1.7 % 3.3 - 0.9;
            value
        };
        for a in 0..5 {
            rules.push(ValueRule { state: vec![(Feature::Prey, 3)], actions: vec![(0, a)], value: next() });
            rules.push(ValueRule { state: vec![(Feature::Predator(1), 7)], actions: vec![(1, a)], value: next() });
        }
        rules.push(ValueRule {
            state: vec![(Feature::Prey, 3), (Feature::Predator(1), 7)],
            actions: vec![(0, 2)],
            value: next(),
        });
        for (a, b) in [(0, 1), (2, 2), (4, 0)] {
            rules.push(ValueRule {
                state: vec![(Feature::Prey, 3), (Feature::Predator(1), 7)],
                actions: vec![(0, a), (1, b)],
                value: next(),
            });
        }
        rules.push(ValueRule { state: vec![], actions: vec![(1, 3)], value: next() });
        rules.push(ValueRule { state: vec![(Feature::Prey, 3)], actions: vec![], value: next() });
        rules.push(ValueRule { state: vec![(Feature::Prey, 4)], actions: vec![(0, 1)], value: next() });
        let c = CompiledRules::compile(0, &RuleSet { rules }, &[5, 5], &View::full(grid()))?;
        assert!(c.groups.iter().any(|g| g.single == 0) && c.groups.iter().any(|g| g.single == 1));
        assert!(c.groups.iter().any(|g| g.single == NO_MEMBER && c.scopes[g.scope as usize].len == 1));
        let mut f = [NO_VALUE; FEATURE_SLOTS];
        f[0] = 3;
        f[2] = 7;
        let mut b = vec![0; c.patterns()];
        c.matching(&f, &mut b);
        for joint in (0..25u8).map(|k| [k / 5, k % 5]) {
            let (mut q, mut active, mut members) = ([0.0; world::MAX_AGENTS], vec![], 0u32);
            c.for_each_active_scoped(&b, &joint, |r, s, scope| {
                active.push((r as u32, s));
                let share = c.initial[r] / scope.len as f64;
                for &i in scope.as_slice() {
                    q[i as usize] += share;
                    members |= 1 << i;
                }
            });
            let (mut fast_q, mut fast_active) = ([0.0; world::MAX_AGENTS], vec![]);
            let fast_members = c.add_active_shares(&b, &joint, &c.initial, &mut fast_q, &mut fast_active);
            assert_eq!(fast_active, active, "{joint:?}");
            assert_eq!(fast_members, members, "{joint:?}");
            assert_eq!(fast_q.map(f64::to_bits), q.map(f64::to_bits), "{joint:?}");
            assert!(active.len() >= 3, "{joint:?}: {active:?}");
        }
        Ok(())
    }

    /// A table filled by its first, complete group holds what adding each value to a zeroed
    /// entry gives — +0.0 for a rule worth -0.0 — and a second group over the same member set
    /// adds to it; headers keep their unused scope slots zero.
    #[test]
    fn conditioning_fills_a_table_as_sums_over_zeroed_entries() -> Result<(), RuleError> {
        let rule = |state: Vec<(Feature, u16)>, a: u8, value: f64| ValueRule { state, actions: vec![(0, a)], value };
        let mut rules: Vec<ValueRule> = (0..5).map(|a| rule(vec![(Feature::Prey, 3)], a, -0.0)).collect();
        rules[1].value = 1.5;
        rules.push(rule(vec![], 2, 0.25));
        let c = CompiledRules::compile(0, &RuleSet { rules }, &[5, 5], &View::full(grid()))?;
        let mut f = [NO_VALUE; FEATURE_SLOTS];
        f[0] = 3;
        let mut b = vec![0; c.patterns()];
        c.matching(&f, &mut b);
        let (mut batch, mut scratch) = (FactorBatch::default(), ConditionScratch::default());
        batch.clear();
        c.condition_into(&b, &c.initial, &mut batch, &mut scratch);
        batch.end_lane(0.0);
        assert_eq!(batch.factors.len(), 1);
        assert_eq!(batch.factors[0].agents(), &[0]);
        assert!(batch.factors[0].scope[1..].iter().all(|&s| s == 0));
        let bits: Vec<u64> = batch.values.iter().map(|v| v.to_bits()).collect();
        let expected: Vec<u64> = [0.0, 1.5, 0.25, 0.0, 0.0].iter().map(|v: &f64| v.to_bits()).collect();
        assert_eq!(bits, expected, "{:?}", batch.values);
        Ok(())
    }

    /// Prefetching is a hint: for matched and unmatched buckets, bucket indices past the
    /// groups and value slices shorter than the groups' ranges it reads nothing out of
    /// range, and conditioning after it gives the same table.
    #[test]
    fn prefetching_reads_nothing_out_of_range_and_changes_nothing() -> Result<(), RuleError> {
        let rules: Vec<ValueRule> = (0..5)
            .map(|a| ValueRule { state: vec![(Feature::Prey, 3)], actions: vec![(0, a)], value: 0.5 * a as f64 })
            .collect();
        let c = CompiledRules::compile(0, &RuleSet { rules }, &[5, 5], &View::full(grid()))?;
        let mut f = [NO_VALUE; FEATURE_SLOTS];
        f[0] = 3;
        let mut b = vec![0; c.patterns()];
        c.matching(&f, &mut b);
        let condition = |values: &[f64]| {
            let (mut batch, mut scratch) = (FactorBatch::default(), ConditionScratch::default());
            batch.clear();
            c.condition_into(&b, values, &mut batch, &mut scratch);
            batch.values
        };
        let before = condition(&c.initial);
        let past = c.groups.len() as u32;
        for buckets in [&b[..], &[NO_BUCKET], &[past, past + 7], &[]] {
            c.prefetch_groups(buckets);
            for values in [&c.initial[..], &c.initial[..2], &[]] {
                c.prefetch(buckets, values);
            }
        }
        assert_eq!(condition(&c.initial), before);
        assert_eq!(before, [0.0, 0.5, 1.0, 1.5, 2.0]);
        Ok(())
    }

    /// The gates only answer lookups that would miss: on random feature vectors (values of
    /// every feature's domain, and `NO_VALUE`), matching with them finds the same
    /// buckets as matching without, for the paper's SCQ rules through a full view and with
    /// partners by place through a view radius, and they do cut some lookups short.
    #[test]
    fn gates_find_the_buckets_the_keys_find() {
        use crate::generators::{paper_rules, Method, Partners, RuleConfig};
        let full = world::WorldConfig::default();
        let place = world::WorldConfig { predators: 4, width: 9, height: 9, view_radius: Some(3), ..full.clone() };
        use rand::{RngExt, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut next = |n: u32| rng.random_range(0..n) as u16;
        for (w, partners) in [(full, Partners::Id), (place, Partners::Place)] {
            let rc = RuleConfig { partners, ..RuleConfig::default() };
            let view = w.view();
            for me in 0..w.predators {
                let set = paper_rules(Method::Scq, &w, &rc, me).unwrap();
                let gated = CompiledRules::compile(me, &set, &vec![5; w.predators as usize], &view).unwrap();
                let mut plain = gated.clone();
                for p in &mut plain.patterns {
                    p.gate = None;
                }
                let (mut a, mut b) = (vec![0; gated.patterns()], vec![0; gated.patterns()]);
                let mut cut = 0;
                for _ in 0..20_000 {
                    let mut f = [NO_VALUE; FEATURE_SLOTS];
                    for v in f.iter_mut().take(1 + w.predators as usize) {
                        *v = if next(20) == 0 { NO_VALUE } else { next(view.domain()) };
                    }
                    f[Feature::Coordinated.slot()] = next(2);
                    gated.matching(&f, &mut a);
                    plain.matching(&f, &mut b);
                    assert_eq!(a, b, "agent {me}, features {f:?}");
                    cut += gated
                        .patterns
                        .iter()
                        .filter(|p| {
                            p.gate.as_ref().is_some_and(|(s, bits)| {
                                let v = f[*s] as usize;
                                bits.get(v / 64).is_none_or(|w| w >> (v % 64) & 1 == 0)
                            })
                        })
                        .count();
                }
                assert!(gated.patterns.iter().any(|p| p.gate.is_some()) && cut > 0, "agent {me}: no gate closed");
            }
        }
    }

    #[test]
    fn a_partner_rule_applies_to_every_higher_partner_with_one_value() {
        // Owner 1 of 4: the partner is predator 2 or 3, whichever is on cell 7.
        let set = RuleSet {
            rules: vec![
                ValueRule { state: vec![(Feature::Prey, 3)], actions: vec![(1, 0)], value: 1.0 },
                ValueRule {
                    state: vec![(Feature::Prey, 3), (Feature::Predator(PARTNER), 7)],
                    actions: vec![(1, 2), (PARTNER, 4)],
                    value: 2.0,
                },
            ],
        };
        let c = CompiledRules::compile(1, &set, &[5; 4], &View::full(grid())).unwrap();
        assert_eq!((c.len(), c.instances), (2, 3));
        assert_eq!(c.members, vec![1, 2, 3]);
        assert_eq!(c.member_sets(), vec![vec![1], vec![1, 2], vec![1, 3]]);
        let active = |partner: usize, joint: [u8; 4]| {
            let mut f = [NO_VALUE; FEATURE_SLOTS];
            f[0] = 3;
            f[Feature::Predator(partner as AgentId).slot()] = 7;
            let other = if partner == 2 { 3 } else { 2 };
            f[Feature::Predator(other).slot()] = 9;
            let mut b = vec![0; c.patterns()];
            c.matching(&f, &mut b);
            let mut hit = vec![];
            c.for_each_active_scoped(&b, &joint, |r, s, _| hit.push((r, c.scopes[s as usize].as_slice().to_vec())));
            hit
        };
        let value = c.definition_index.iter().position(|&d| d == 1).unwrap();
        assert_eq!(active(2, [0, 2, 4, 0]), vec![(value, vec![1, 2])]);
        assert_eq!(active(3, [0, 2, 0, 4]), vec![(value, vec![1, 3])]);
        assert_eq!(active(3, [0, 2, 4, 0]), vec![], "the partner is the predator on the cell");
        // The highest-numbered owner has no partner: the rule keeps its value and applies nowhere.
        let last = CompiledRules::compile(3, &set_for(3), &[5; 4], &View::full(grid())).unwrap();
        assert_eq!((last.len(), last.instances), (1, 0));
        // … and is checked all the same.
        let mut bad = set_for(3);
        bad.rules[0].actions[1].1 = 9;
        assert!(CompiledRules::compile(3, &bad, &[5; 4], &View::full(grid()))
            .unwrap_err()
            .to_string()
            .contains("no action 9"));
        assert_eq!(last.to_definition_order(&last.initial), vec![2.0]);
        // A rule that reads the partner's cell must name the partner in its action context.
        let bad = RuleSet {
            rules: vec![ValueRule { state: vec![(Feature::Predator(PARTNER), 7)], actions: vec![(1, 0)], value: 1.0 }],
        };
        let e = CompiledRules::compile(1, &bad, &[5; 4], &View::full(grid())).unwrap_err();
        assert!(e.to_string().contains("rule 0") && e.to_string().contains("partner"), "{e}");
    }

    fn set_for(owner: AgentId) -> RuleSet {
        RuleSet {
            rules: vec![ValueRule {
                state: vec![(Feature::Prey, 3), (Feature::Predator(PARTNER), 7)],
                actions: vec![(owner, 2), (PARTNER, 4)],
                value: 2.0,
            }],
        }
    }

    #[test]
    fn bad_rules_are_rejected_with_the_rule_index() {
        let bad = RuleSet { rules: vec![ValueRule { state: vec![], actions: vec![(2, 0)], value: 1.0 }] };
        let e = CompiledRules::compile(0, &bad, &[5, 5], &View::full(grid())).unwrap_err();
        assert!(e.to_string().contains("rule 0"), "{e}");
        let bad = RuleSet { rules: vec![ValueRule { state: vec![], actions: vec![(0, 5)], value: 1.0 }] };
        assert!(matches!(
            CompiledRules::compile(0, &bad, &[5, 5], &View::full(grid())),
            Err(RuleError::UnknownAction { .. })
        ));
        let bad = RuleSet { rules: vec![ValueRule { state: vec![], actions: vec![(0, 1), (0, 2)], value: 1.0 }] };
        assert!(matches!(
            CompiledRules::compile(0, &bad, &[5, 5], &View::full(grid())),
            Err(RuleError::DuplicateAgent { .. })
        ));
        let bad = RuleSet { rules: vec![ValueRule { state: vec![(Feature::Prey, 100)], actions: vec![], value: 1.0 }] };
        assert!(matches!(
            CompiledRules::compile(0, &bad, &[5, 5], &View::full(grid())),
            Err(RuleError::FeatureValue { .. })
        ));
    }
}
