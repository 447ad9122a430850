//! The shared vocabulary of scq.
//!
//! Everything two of the other crates must agree on lives here and nowhere else: agent and
//! run ids, the grid geometry and the world's configuration, what a predator observes and how
//! it is turned into rule features, the messages of the variable-elimination and learning
//! protocol (each carrying many *lanes*), and the one codec module.

pub mod alloc_count;
pub mod codec;
pub mod config;
pub mod grid;
pub mod message;
pub mod observation;
pub mod outbox;
pub mod router;
pub mod wire;

pub use config::{CaptureSupport, ConfigError, PenaltyReplacement, WorldConfig};
pub use grid::{Action, Grid, Offset, Pos, NUM_ACTIONS};
pub use message::*;
pub use observation::{Feature, FeatureVec, Observation, View, FEATURE_SLOTS, NO_VALUE, VIEW_DIRECTIONS};
pub use outbox::{Outbox, Spare, Spares};
pub use router::{Flow, Node, RouteError, Router};

/// Largest number of predators (agents) the protocol carries. Fixed so that per-lane records
/// are plain fixed-size data that can later be sent without serialisation.
pub const MAX_AGENTS: usize = 16;

/// Largest number of prey in one world (`world.prey`).
pub const MAX_PREY: usize = 8;

// Sets of agents are handled as bit masks of a `u32` in places (VE's planning and scopes).
const _: () = assert!(MAX_AGENTS <= 32);

/// Version of the message protocol; a message of another version is rejected.
pub const PROTOCOL_VERSION: u32 = 6;

/// Index of an agent (predator), `0..predators`.
pub type AgentId = u8;

/// Derives a seed for one purpose (`a`, `b`) from a run seed: splitmix64 of a mix. Portable,
/// so every process derives the same streams from the same run seed.
pub fn derive_seed(seed: u64, a: u64, b: u64) -> u64 {
    let mut z = seed ^ a.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ b.wrapping_mul(0xD1B5_4A32_D192_ED03);
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}
