//! The shared vocabulary of scq.
//!
//! Everything two of the other crates must agree on to talk lives here and nowhere else: run
//! ids and headers, the messages of the variable-elimination and learning protocol (each
//! carrying many *lanes*), their fixed layout and the one codec module, the outbox and the
//! in-process router with the one node shape. The world's types the messages carry (grid,
//! observations, the world's configuration) come from the `world` crate: import them from there.

pub mod alloc_count;
pub mod codec;
pub mod message;
pub mod outbox;
pub mod router;
pub mod wire;

pub use message::*;
pub use outbox::{Outbox, Spare, Spares};
pub use router::{Flow, Node, RouteError, Router};
// The world's types the messages carry (import them from `world`, which owns them).
use world::{AgentId, StartConfig, MAX_AGENTS};

/// Version of the message protocol; a message of another version is rejected.
pub const PROTOCOL_VERSION: u32 = 14;

/// Derives a seed for one purpose (`a`, `b`) from a run seed: splitmix64 of a mix. Portable,
/// so every process derives the same streams from the same run seed.
pub fn derive_seed(seed: u64, a: u64, b: u64) -> u64 {
    let mut z = seed ^ a.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ b.wrapping_mul(0xD1B5_4A32_D192_ED03);
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}
