//! Value rules, variable elimination by message passing, and the SCQ learner.
//!
//! An agent owns only its own [`rules::RuleSet`]. It conditions the rules on its observation
//! (an index lookup), takes part in variable elimination through the [`ve::Eliminator`] state
//! machine, and learns by Eq. 10 through the [`learner::Agent`] state machine; neither does any
//! I/O, so an in-process driver and the iceoryx2 transport give the same results.

pub mod generators;
pub mod learner;
pub mod manual;
pub mod maxplus;
pub mod process;
pub mod rule_file;
pub mod rules;
pub mod setup;
pub mod solve;
pub mod ve;
