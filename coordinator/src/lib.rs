//! Experiment schedule, test protocol, results and plots.

pub mod outputs;
pub mod plot;
pub mod policy;
pub mod process;
pub mod results;
pub mod schedule;
