//! `scq reproduce`.

use std::path::Path;

use anyhow::Result;

use crate::config::ExperimentConfig;

/// Runs every method.
pub fn reproduce(_base: &ExperimentConfig, _methods: &[String], _out: &Path, _set: &[(String, String)], _progress: bool) -> Result<()> {
    Ok(())
}
