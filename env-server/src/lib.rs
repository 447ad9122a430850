//! The env-server: the world's lanes stepped in lock step, as a state machine of the protocol.
//!
//! * [`server`]: [`EnvServer`], the transport-free env-server. It turns a
//!   [`PhaseStart`](protocol::PhaseStart) and the agents' [`Actions`](protocol::Actions) into
//!   [`Observations`](protocol::Observations) and, at the end of a phase, a
//!   [`PhaseDone`](protocol::PhaseDone), running many lanes (world instances) in lock step.
//! * [`starts`]: the start configurations of the test protocol — random generation and a
//!   small CSV format.
//! * The world itself ([`PredatorPrey`]: one instance of the paper's §7 world with every
//!   semantic option of [`WorldConfig`](::world::WorldConfig)) is the `world` crate's,
//!   re-exported here as [`world`].

#![warn(missing_docs)]

pub mod process;
pub mod server;
pub mod starts;

/// The world's dynamics (the `world` crate's [`::world::dynamics`]).
pub use ::world::dynamics as world;
pub use ::world::{PredatorPrey, StepOutcome, WorldError, WorldSnapshot};
pub use server::{EnvError, EnvServer, EpisodeRecord, RecordedStep};
pub use starts::*;
