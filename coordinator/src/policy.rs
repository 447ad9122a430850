//! Policy files: the learned rule values of one run, with the configuration that generated
//! the rules, so that `scq eval` can rebuild and run the greedy policy.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::results::ResultsError;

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
    /// A policy of `run` of the experiment configured by `config_json`.
    pub fn new(config_json: String, run: u32, tables: Vec<Vec<f64>>) -> PolicyFile {
        PolicyFile { magic: MAGIC.into(), version: VERSION, config_json, run, tables }
    }

    /// Writes the file (atomically: a temporary file, then a rename).
    pub fn save(&self, path: &Path) -> Result<(), ResultsError> {
        let bytes = protocol::codec::encode(self, "policy file")
            .map_err(|e| ResultsError::Inconsistent { path: path.into(), message: e.to_string() })?;
        let tmp = path.with_extension("bin.tmp");
        std::fs::write(&tmp, &bytes).map_err(|e| ResultsError::io(&tmp, e))?;
        std::fs::rename(&tmp, path).map_err(|e| ResultsError::io(path, e))?;
        Ok(())
    }

    /// Reads and checks a policy file.
    pub fn load(path: &Path) -> Result<PolicyFile, ResultsError> {
        let bytes = std::fs::read(path).map_err(|e| ResultsError::io(path, e))?;
        let bad = |message: String| ResultsError::Inconsistent { path: path.into(), message };
        let p: PolicyFile = protocol::codec::decode(&bytes, "policy file")
            .map_err(|e| bad(format!("not a complete scq policy file ({e})")))?;
        if p.magic != MAGIC {
            return Err(bad("not an scq policy file".into()));
        }
        if p.version != VERSION {
            return Err(bad(format!("policy format version {} is not supported (this is {VERSION})", p.version)));
        }
        Ok(p)
    }
}
