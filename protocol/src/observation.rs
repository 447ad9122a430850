//! What a predator observes, and the features that value rules condition on.
//!
//! A predator sees the prey and every other predator relative to itself. Rules condition on
//! *features*: `prey` (the prey's offset), `pred<j>` (predator j's offset) and the derived
//! boolean `coordinated`. Offsets are encoded by [`Grid::offset_index`].

use serde::{Deserialize, Serialize};

use crate::grid::{Grid, Offset};
use crate::{AgentId, MAX_AGENTS};

/// A value that a feature does not have (e.g. the observer's own `pred<self>` slot).
pub const NO_VALUE: u16 = u16::MAX;

/// A feature a value rule can condition on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum Feature {
    /// The prey's offset from the observer.
    Prey,
    /// Predator `j`'s offset from the observer.
    Predator(AgentId),
    /// Whether the observer is in a coordinated state with some other predator: the toroidal
    /// Manhattan distance between them is ≤ r, or both are within r of the prey (paper §7, r=2).
    Coordinated,
}

/// Number of feature slots in a [`FeatureVec`].
pub const FEATURE_SLOTS: usize = MAX_AGENTS + 2;

impl Feature {
    /// The slot of this feature in a [`FeatureVec`].
    pub fn slot(self) -> usize {
        match self {
            Feature::Prey => 0,
            Feature::Predator(j) => 1 + j as usize,
            Feature::Coordinated => 1 + MAX_AGENTS,
        }
    }

    /// Number of values the feature takes on `grid`.
    pub fn domain(self, grid: Grid) -> u32 {
        match self {
            Feature::Prey | Feature::Predator(_) => grid.cells() as u32,
            Feature::Coordinated => 2,
        }
    }

    /// Name used in rule files: `prey`, `pred1`, `coordinated`.
    pub fn name(self) -> String {
        match self {
            Feature::Prey => "prey".into(),
            Feature::Predator(j) => format!("pred{j}"),
            Feature::Coordinated => "coordinated".into(),
        }
    }

    /// Parses [`Feature::name`].
    pub fn parse(s: &str) -> Option<Feature> {
        match s {
            "prey" => Some(Feature::Prey),
            "coordinated" => Some(Feature::Coordinated),
            _ => {
                s.strip_prefix("pred")?.parse::<u8>().ok().filter(|j| (*j as usize) < MAX_AGENTS).map(Feature::Predator)
            }
        }
    }
}

/// The feature values of one observation, indexed by [`Feature::slot`].
pub type FeatureVec = [u16; FEATURE_SLOTS];

/// One predator's observation: the prey's and the other predators' offsets from it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[repr(C)]
pub struct Observation {
    /// The observer.
    pub me: AgentId,
    /// Number of predators.
    pub predators: u8,
    /// The prey's offset.
    pub prey: Offset,
    /// Offsets of every predator (own slot is (0,0)).
    pub others: [Offset; MAX_AGENTS],
}

impl Observation {
    /// Checks an observation that came in a message: the observer and the predator count are
    /// in range and every offset is one of the grid's.
    pub fn validate(&self, grid: Grid) -> Result<(), String> {
        let n = self.predators as usize;
        if n == 0 || n > MAX_AGENTS || self.me as usize >= n {
            return Err(format!("observer {} among {} predators", self.me, self.predators));
        }
        let all = std::iter::once(&self.prey).chain(&self.others[..n]);
        if let Some(off) = all.into_iter().find(|o| !grid.is_offset(**o)) {
            return Err(format!("offset ({}, {}) is not on the {}×{} grid", off.dx, off.dy, grid.width, grid.height));
        }
        Ok(())
    }

    /// Whether predators `i` and `j` (both seen from this observer) are in a coordinated
    /// state: distance ≤ r between them, or both within r of the prey.
    pub fn pair_coordinated(&self, grid: Grid, i: AgentId, j: AgentId, radius: u32) -> bool {
        let pi = self.others[i as usize];
        let pj = self.others[j as usize];
        let d_ij = Grid::manhattan(grid.sub(pj, pi));
        let d_i_prey = Grid::manhattan(grid.sub(self.prey, pi));
        let d_j_prey = Grid::manhattan(grid.sub(self.prey, pj));
        d_ij <= radius || (d_i_prey <= radius && d_j_prey <= radius)
    }

    /// Whether the observer is coordinated with any other predator.
    pub fn coordinated(&self, grid: Grid, radius: u32) -> bool {
        (0..self.predators).any(|j| j != self.me && self.pair_coordinated(grid, self.me, j, radius))
    }

    /// The feature vector rules condition on.
    pub fn features(&self, grid: Grid, radius: u32) -> FeatureVec {
        self.features_for(grid, Some(radius))
    }

    /// The feature vector, with [`Feature::Coordinated`] computed only given a coordination
    /// radius (it is [`NO_VALUE`] without one): for rule sets that never read it, it is the
    /// dearest feature to compute.
    #[inline]
    pub fn features_for(&self, grid: Grid, coordination_radius: Option<u32>) -> FeatureVec {
        let mut f = [NO_VALUE; FEATURE_SLOTS];
        f[Feature::Prey.slot()] = grid.offset_index(self.prey);
        for j in 0..self.predators {
            if j != self.me {
                f[Feature::Predator(j).slot()] = grid.offset_index(self.others[j as usize]);
            }
        }
        if let Some(radius) = coordination_radius {
            f[Feature::Coordinated.slot()] = self.coordinated(grid, radius) as u16;
        }
        f
    }
}
