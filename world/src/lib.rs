//! The predator-prey world of scq (paper §7), with nothing of the protocol in it.
//!
//! Grid geometry ([`Grid`], toroidal offsets), the world's configuration ([`WorldConfig`]),
//! what a predator observes and how that becomes rule features ([`Observation`],
//! [`Feature`], partial observation through a [`View`]), the start configurations of test
//! episodes ([`StartConfig`]) and the dynamics ([`PredatorPrey`]: moves, captures, penalties).
//! The protocol's messages carry these types; the env-server steps the world; the agents and
//! the manual policy read observations.

pub mod config;
pub mod dynamics;
pub mod grid;
pub mod observation;

pub use config::{CaptureSupport, ConfigError, MoveOrder, PenaltyReplacement, WorldConfig};
pub use dynamics::{validate_start, PredatorPrey, StepOutcome, WorldError, WorldSnapshot};
pub use grid::{Action, Grid, Offset, Pos, NUM_ACTIONS};
pub use observation::{
    DerivedFeatures, Feature, FeatureVec, Observation, View, FEATURE_SLOTS, NO_VALUE, VIEW_DIRECTIONS,
};
use serde::{Deserialize, Serialize};

/// Largest number of predators (agents) in one world, and so in the protocol. Fixed so that
/// per-lane records are plain fixed-size data that can be sent without serialisation.
pub const MAX_AGENTS: usize = 16;

/// Largest number of prey in one world (`world.prey`).
pub const MAX_PREY: usize = 8;

// Sets of agents are handled as bit masks of a `u32` in places (VE's planning and scopes).
const _: () = assert!(MAX_AGENTS <= 32);

/// The first of `items` that is not `ok`, if any. For checking what came in a message, where
/// every item is almost always good: one pass without early exits decides, and the offender is
/// looked for only if there is one.
#[inline]
pub fn first_not_ok<I: Iterator + Clone>(items: I, ok: impl Fn(&I::Item) -> bool) -> Option<I::Item> {
    if items.clone().fold(true, |all, x| all & ok(&x)) {
        None
    } else {
        items.into_iter().find(|x| !ok(x))
    }
}

/// Index of an agent (predator), `0..predators`.
pub type AgentId = u8;

/// The initial positions of a test episode: prey, then predators.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[repr(C)]
pub struct StartConfig {
    /// The prey's cells (first `world.prey` used).
    pub prey: [Pos; MAX_PREY],
    /// The predators' cells (first `predators` used).
    pub predators: [Pos; MAX_AGENTS],
}

impl StartConfig {
    /// The start with these prey and predators (the rest of each array at (0, 0)).
    ///
    /// # Panics
    ///
    /// If there are more than [`MAX_PREY`] prey or [`MAX_AGENTS`] predators.
    pub fn new(prey: &[Pos], predators: &[Pos]) -> StartConfig {
        let mut s = StartConfig { prey: [Pos::default(); MAX_PREY], predators: [Pos::default(); MAX_AGENTS] };
        s.prey[..prey.len()].copy_from_slice(prey);
        s.predators[..predators.len()].copy_from_slice(predators);
        s
    }
}
