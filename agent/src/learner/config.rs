//! Learning parameters: α, γ, ε, how exploration is drawn and what the update bootstraps from.

use serde::{Deserialize, Serialize};

/// How ε-greedy exploration is drawn.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Exploration {
    /// Each agent explores on its own: with probability ε it takes a uniformly random action.
    /// Default.
    #[default]
    PerAgent,
    /// With probability ε the whole joint action is random; every agent draws from an identical
    /// stream seeded alike (the paper's "same random number generator" for MDP learners).
    Joint,
}

/// How the greedy action is chosen among actions of equal value.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Ties {
    /// The lowest action index ("stay" first). Default.
    #[default]
    Lowest,
    /// A uniformly drawn tied action, from a stream seeded per run, agent, phase and lane (the
    /// same in one process and across processes).
    Random,
}

/// How the greedy joint action is found.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Maximizer {
    /// Variable elimination by messages (exact; §5). Default.
    #[default]
    Ve,
    /// Max-plus by messages (Kok & Vlassis 2006; approximate on graphs with cycles, exact on
    /// trees, anytime): for rules over at most two agents' actions.
    MaxPlus,
}

impl Maximizer {
    fn is_ve(&self) -> bool {
        *self == Maximizer::Ve
    }
}

/// Which temporal-difference errors a rule learns from (for pairwise rule sets, Kok & Vlassis
/// 2006, §5; `Γ(k)`: the agents k shares an active pairwise rule with in (s, a)).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Update {
    /// Eq. 10: `ρ += α Σ_{k ∈ members} δ_k`. Default.
    #[default]
    Rule,
    /// Agent-based: a pairwise rule takes `Σ_k δ_k / |Γ(k)|`; a rule over one agent its δ.
    Agent,
    /// Edge-based: a pairwise rule over {i, j} takes
    /// `R_i/|Γ(i)| + R_j/|Γ(j)| + γ Q_ij(s', a*) − Q_ij(s, a)`, with `Q_ij` the summed values of
    /// the pair's active rules; a rule over one agent its δ.
    Edge,
}

impl Update {
    fn is_rule(&self) -> bool {
        *self == Update::Rule
    }
}

/// Iterations of one max-plus decision unless `learning.max_plus_iterations` says otherwise.
pub const DEFAULT_MAX_PLUS_ITERATIONS: u32 = 10;

fn is_default_iterations(n: &u32) -> bool {
    *n == DEFAULT_MAX_PLUS_ITERATIONS
}

/// What the bootstrap term of the update is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Target {
    /// Eq. 10: `γ Q_i(s', a*)`. Default.
    #[default]
    Sparse,
    /// Distributed value functions (Schneider et al. 1999, as in §8): `γ Σ_j f(i,j) Q_j(s', a*)`
    /// with f averaging evenly over all agents. Needs rules without shared members.
    MixedValues,
}

/// Learning parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LearnConfig {
    /// Learning rate α (0.3).
    pub alpha: f64,
    /// Discount γ (0.9).
    pub gamma: f64,
    /// Exploration probability ε (0.2).
    pub epsilon: f64,
    /// Exploration mode; absent: the method's own (`joint` for `mdp`, as §3.1 says, `per_agent`
    /// for the others).
    pub exploration: Option<Exploration>,
    /// Tie-breaking of the greedy action (`lowest`).
    pub ties: Ties,
    /// How the greedy joint action is found (`ve`). Left out of written configurations when
    /// it is the default, so that they read as before it existed.
    #[serde(skip_serializing_if = "Maximizer::is_ve")]
    pub maximizer: Maximizer,
    /// Iterations of each max-plus decision (10; the anytime choice keeps the best of them).
    #[serde(skip_serializing_if = "is_default_iterations")]
    pub max_plus_iterations: u32,
    /// The update of the rules (`rule`: Eq. 10; `agent`, `edge`: the 2006 updates).
    #[serde(skip_serializing_if = "Update::is_rule")]
    pub update: Update,
    /// Update target: Eq. 10, or mixed values for `dvf` (set by the method, not by the file).
    #[serde(skip)]
    pub target: Target,
}

impl Default for LearnConfig {
    fn default() -> Self {
        LearnConfig {
            alpha: 0.3,
            gamma: 0.9,
            epsilon: 0.2,
            exploration: None,
            ties: Ties::Lowest,
            maximizer: Maximizer::Ve,
            max_plus_iterations: DEFAULT_MAX_PLUS_ITERATIONS,
            update: Update::Rule,
            target: Target::Sparse,
        }
    }
}

impl LearnConfig {
    /// The exploration mode in force (the configured one, else `per_agent`; the agent setup
    /// fills in the method's own before an agent is built).
    pub fn exploration(&self) -> Exploration {
        self.exploration.unwrap_or_default()
    }

    /// Checks ranges; the error names the key (prefixed by `prefix`).
    pub fn validate(&self, prefix: &str) -> Result<(), world::ConfigError> {
        for (k, v, lo, hi) in
            [("alpha", self.alpha, 0.0, 1.0), ("gamma", self.gamma, 0.0, 1.0), ("epsilon", self.epsilon, 0.0, 1.0)]
        {
            if !(lo..=hi).contains(&v) {
                return Err(world::ConfigError::new(format!("{prefix}{k}"), format!("{v} is not in [{lo}, {hi}]")));
            }
        }
        let max = crate::maxplus::MAX_ITERATIONS;
        if !(1..=max).contains(&self.max_plus_iterations) {
            return Err(world::ConfigError::new(
                format!("{prefix}max_plus_iterations"),
                format!("{} is not in 1..={max}", self.max_plus_iterations),
            ));
        }
        Ok(())
    }
}
