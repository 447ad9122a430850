//! The predator-prey world's configuration: every semantic choice the paper leaves open is
//! an option here, with the default documented on the field.

use serde::{Deserialize, Serialize};

use crate::grid::Grid;
use crate::MAX_AGENTS;

/// A configuration value that is out of range; names the key.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("config key `{key}`: {message}")]
pub struct ConfigError {
    /// The offending key, dotted (`world.width`).
    pub key: String,
    /// What is wrong with it.
    pub message: String,
}

impl ConfigError {
    /// A new error for `key`.
    pub fn new(key: impl Into<String>, message: impl Into<String>) -> Self {
        ConfigError { key: key.into(), message: message.into() }
    }
}

/// What counts as "support" for a predator that moves onto the prey.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum CaptureSupport {
    /// Another predator is adjacent to the prey and stays in place (the paper's IL discussion:
    /// the partner "remains on its current position"). Default.
    #[default]
    AdjacentAndStaying,
    /// Another predator was adjacent to the prey before the move, whatever it does now
    /// (unless it also moves onto the prey, which is a collision).
    AdjacentBefore,
}

/// Who is re-placed at random after a penalty (collision or unsupported move onto the prey).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum PenaltyReplacement {
    /// Only the penalised predators (both colliders; the unsupported mover). Default.
    #[default]
    Offenders,
    /// Every predator.
    AllPredators,
}

/// Who moves first in a step.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum MoveOrder {
    /// Predators move simultaneously, captures and penalties are judged, then the prey moves.
    /// Default.
    #[default]
    PredatorsFirst,
    /// The prey moves first, then the predators move and are judged against its new cell.
    PreyFirst,
}

/// The predator-prey world (paper §7); defaults are the paper's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WorldConfig {
    /// Grid columns (10).
    pub width: u16,
    /// Grid rows (10).
    pub height: u16,
    /// Number of predators, 2..=16 (2).
    pub predators: u8,
    /// Number of prey, 1..=8 (1: the paper's world). Each prey is captured by the paper's rule
    /// on its own (one predator moves onto it, another adjacent one supports it) and then
    /// leaves the grid; the episode ends when every prey is captured. Left out of written
    /// configurations when 1.
    #[serde(skip_serializing_if = "is_one")]
    pub prey: u8,
    /// Probability that the prey stays put (0.2); otherwise it moves to a uniformly chosen
    /// free adjacent cell (staying if none is free).
    pub prey_stay_probability: f64,
    /// Order of moves within a step (`predators_first`).
    pub move_order: MoveOrder,
    /// What supports a capture (`adjacent_and_staying`).
    pub capture_support: CaptureSupport,
    /// Who is re-placed after a penalty (`offenders`).
    pub penalty_replacement: PenaltyReplacement,
    /// Whether a penalty ends the episode (false: the episode goes on).
    pub penalty_ends_episode: bool,
    /// Reward of each predator that helped a capture (37.5).
    pub capture_reward: f64,
    /// Reward of each predator in a collision (−50).
    pub collision_reward: f64,
    /// Reward of a predator moving onto the prey without support (−5).
    pub unsupported_reward: f64,
    /// Reward of every other predator in every other step (−0.5).
    pub step_reward: f64,
    /// Partial observation: a predator's rules tell apart the prey's and the other predators'
    /// cells only within this Manhattan distance, and see only a coarse direction beyond it
    /// (see [`crate::View`]), so that rule sets stay bounded as the grid grows. Absent: full
    /// observation (the paper's). Left out of written configurations when absent.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub view_radius: Option<u32>,
}

fn is_one(n: &u8) -> bool {
    *n == 1
}

impl Default for WorldConfig {
    fn default() -> Self {
        WorldConfig {
            width: 10,
            height: 10,
            predators: 2,
            prey: 1,
            prey_stay_probability: 0.2,
            move_order: MoveOrder::PredatorsFirst,
            capture_support: CaptureSupport::AdjacentAndStaying,
            penalty_replacement: PenaltyReplacement::Offenders,
            penalty_ends_episode: false,
            capture_reward: 37.5,
            collision_reward: -50.0,
            unsupported_reward: -5.0,
            step_reward: -0.5,
            view_radius: None,
        }
    }
}

impl WorldConfig {
    /// The grid of this world.
    pub fn grid(&self) -> Grid {
        Grid { width: self.width, height: self.height }
    }

    /// What a predator's rules see of this world (`view_radius`).
    pub fn view(&self) -> crate::View {
        crate::View::new(self.grid(), self.view_radius)
    }

    /// Checks every field; the error names the key (prefixed by `prefix`, e.g. `world.`).
    pub fn validate(&self, prefix: &str) -> Result<(), ConfigError> {
        let key = |k: &str| format!("{prefix}{k}");
        if !(3..=64).contains(&self.width) {
            return Err(ConfigError::new(key("width"), format!("{} is not in 3..=64", self.width)));
        }
        if !(3..=64).contains(&self.height) {
            return Err(ConfigError::new(key("height"), format!("{} is not in 3..=64", self.height)));
        }
        if !(2..=MAX_AGENTS as u8).contains(&self.predators) {
            return Err(ConfigError::new(key("predators"), format!("{} is not in 2..={MAX_AGENTS}", self.predators)));
        }
        if !(1..=crate::MAX_PREY as u8).contains(&self.prey) {
            return Err(ConfigError::new(key("prey"), format!("{} is not in 1..={}", self.prey, crate::MAX_PREY)));
        }
        if (self.predators as usize + self.prey as usize) * 2 > self.grid().cells() {
            return Err(ConfigError::new(
                key("predators"),
                format!(
                    "{} predators and {} prey do not fit a {}x{} grid (at most half its cells are taken)",
                    self.predators, self.prey, self.width, self.height
                ),
            ));
        }
        if !(0.0..=1.0).contains(&self.prey_stay_probability) {
            return Err(ConfigError::new(
                key("prey_stay_probability"),
                format!("{} is not a probability", self.prey_stay_probability),
            ));
        }
        if let Some(r) = self.view_radius {
            if !(1..=(self.width.max(self.height) as u32)).contains(&r) {
                return Err(ConfigError::new(
                    key("view_radius"),
                    format!("{r} is not in 1..={} (the larger side of the grid)", self.width.max(self.height)),
                ));
            }
        }
        for (k, v) in [
            ("capture_reward", self.capture_reward),
            ("collision_reward", self.collision_reward),
            ("unsupported_reward", self.unsupported_reward),
            ("step_reward", self.step_reward),
        ] {
            if !v.is_finite() {
                return Err(ConfigError::new(key(k), format!("{v} is not a finite number")));
            }
        }
        Ok(())
    }
}
