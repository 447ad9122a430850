//! Policy files: the learned rule values of one run, with the configuration that generated
//! the rules, so that `scq eval` can rebuild and run the greedy policy.

use std::path::Path;

use anyhow::{anyhow, bail, Context, Result};
use serde::{Deserialize, Serialize};

use crate::config::ExperimentConfig;

const MAGIC: &str = "scq-policy";
const VERSION: u32 = 1;

/// One run's learned policy.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PolicyFile {
    /// Always `scq-policy`.
    pub magic: String,
    /// Format version.
    pub version: u32,
    /// The experiment configuration, as JSON (rules are regenerated from it).
    pub config_json: String,
    /// Which run of the experiment.
    pub run: u32,
    /// Per agent, the rule values in definition order (empty for rule-less agents).
    pub tables: Vec<Vec<f64>>,
}

impl PolicyFile {
    /// A policy of `run` of `cfg`.
    pub fn new(cfg: &ExperimentConfig, run: u32, tables: Vec<Vec<f64>>) -> PolicyFile {
        PolicyFile { magic: MAGIC.into(), version: VERSION, config_json: cfg.to_json().to_string(), run, tables }
    }

    /// The configuration it was learned with.
    pub fn config(&self) -> Result<ExperimentConfig> {
        let cfg: ExperimentConfig =
            serde_json::from_str(&self.config_json).context("the policy's embedded configuration is unreadable")?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Writes the file (atomically: a temporary file, then a rename).
    pub fn save(&self, path: &Path) -> Result<()> {
        let bytes = protocol::codec::encode(self, "policy file")?;
        let tmp = path.with_extension("bin.tmp");
        std::fs::write(&tmp, &bytes).with_context(|| format!("cannot write {}", tmp.display()))?;
        std::fs::rename(&tmp, path).with_context(|| format!("cannot write {}", path.display()))?;
        Ok(())
    }

    /// Reads and checks a policy file.
    pub fn load(path: &Path) -> Result<PolicyFile> {
        let bytes = std::fs::read(path).with_context(|| format!("cannot read policy {}", path.display()))?;
        let p: PolicyFile = protocol::codec::decode(&bytes, "policy file")
            .map_err(|e| anyhow!("{}: not a complete scq policy file ({e})", path.display()))?;
        if p.magic != MAGIC {
            bail!("{}: not an scq policy file", path.display());
        }
        if p.version != VERSION {
            bail!("{}: policy format version {} is not supported (this is {VERSION})", path.display(), p.version);
        }
        Ok(p)
    }
}
