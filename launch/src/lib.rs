//! The `scq` command's library: configuration, the in-process wiring of env-server, agents and
//! coordinator, policy files, reproduction tables and benchmarks.

pub mod bench;
pub mod config;
pub mod experiment;
pub mod multiprocess;
pub mod progress;
pub mod reproduce;
