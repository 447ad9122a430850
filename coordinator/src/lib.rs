//! Experiment schedule, test protocol, results and plots.

pub mod plot;
pub mod results;
pub mod schedule;
pub mod outputs;
pub mod policy;
