//! `scq bench`: training throughput per method.

use anyhow::Result;

/// Prints steps per second for each method.
pub fn bench(_methods: &[String], _episodes: u64, _runs: u16, _full: bool) -> Result<()> {
    Ok(())
}
