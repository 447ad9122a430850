//! Policy files: the learned rule values of one run, with the configuration that generated
//! the rules, so that `scq eval` can rebuild and run the greedy policy.
//!
//! A policy file is a sealed file ([`protocol::codec::seal`]): magic `SCQPOLCY`, format
//! version, the CRC-32 of the embedded configuration, the payload's length and checksum. It is
//! refused — never half-loaded — if any of these do not match, if a value is not finite, or
//! (in [`PolicyFile::check_fits`]) if its tables do not match the rule set rebuilt from its
//! configuration.

use std::path::Path;

use protocol::codec::{self, FileKind};
use serde::{Deserialize, Serialize};

use crate::results::ResultsError;

/// The policy file format.
pub const POLICY_FILE: FileKind = FileKind { magic: *b"SCQPOLCY", version: 2, name: "policy file" };

/// One run's learned policy.
#[derive(Clone, Debug, PartialEq)]
pub struct PolicyFile {
    /// The experiment configuration, as JSON (rules are regenerated from it).
    pub config_json: String,
    /// Which run of the experiment.
    pub run: u32,
    /// Per agent, the rule values in definition order (empty for rule-less agents).
    pub tables: Vec<Vec<f64>>,
}

/// The payload as written.
#[derive(Serialize)]
struct PayloadOut<'a> {
    config_json: &'a str,
    run: u32,
    tables: &'a [Vec<f64>],
}

/// The payload as read: the configuration is borrowed from the file's bytes, so no length in
/// the file decides an allocation (sequences grow only as their elements are actually read).
#[derive(Deserialize)]
struct PayloadIn<'a> {
    #[serde(borrow)]
    config_json: &'a str,
    run: u32,
    tables: Vec<Vec<f64>>,
}

/// Writes `bytes` to `path` atomically (see [`transport::checkpoint::write_atomic`]).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), ResultsError> {
    transport::checkpoint::write_atomic(path, bytes).map_err(|e| ResultsError::io(path, e))
}

impl PolicyFile {
    /// A policy of `run` of the experiment configured by `config_json`.
    pub fn new(config_json: String, run: u32, tables: Vec<Vec<f64>>) -> PolicyFile {
        PolicyFile { config_json, run, tables }
    }

    /// The file's bytes.
    pub fn to_bytes(&self) -> Result<Vec<u8>, codec::CodecError> {
        let payload = codec::encode(
            &PayloadOut { config_json: &self.config_json, run: self.run, tables: &self.tables },
            "policy file",
        )?;
        Ok(codec::seal(&POLICY_FILE, codec::config_crc(&self.config_json), &payload))
    }

    /// Reads a policy from a file's bytes; every check but [`PolicyFile::check_fits`].
    pub fn from_bytes(bytes: &[u8]) -> Result<PolicyFile, String> {
        // Format 1 (unsealed) began with the length-prefixed string "scq-policy".
        if bytes.len() > 18 && bytes[..8] == 10u64.to_le_bytes() && &bytes[8..18] == b"scq-policy" {
            return Err("a policy file of format version 1, which this build no longer reads (it had no \
                        checksum): train again to write version 2"
                .into());
        }
        let sealed = codec::open(&POLICY_FILE, bytes).map_err(|e| e.to_string())?;
        let p: PayloadIn = codec::decode(sealed.payload, "policy file")
            .map_err(|e| format!("the payload does not decode although its checksum matches ({e})"))?;
        if codec::config_crc(p.config_json) != sealed.config_crc {
            return Err("the embedded configuration does not match the header's configuration checksum".into());
        }
        for (agent, table) in p.tables.iter().enumerate() {
            if let Some(i) = table.iter().position(|v| !v.is_finite()) {
                return Err(format!("agent {agent}'s value {i} is {}, not a finite number", table[i]));
            }
        }
        Ok(PolicyFile { config_json: p.config_json.to_owned(), run: p.run, tables: p.tables })
    }

    /// Writes the file (atomically).
    pub fn save(&self, path: &Path) -> Result<(), ResultsError> {
        let bytes =
            self.to_bytes().map_err(|e| ResultsError::Inconsistent { path: path.into(), message: e.to_string() })?;
        write_atomic(path, &bytes)
    }

    /// Reads and checks a policy file.
    pub fn load(path: &Path) -> Result<PolicyFile, ResultsError> {
        let bytes = std::fs::read(path).map_err(|e| ResultsError::io(path, e))?;
        PolicyFile::from_bytes(&bytes).map_err(|message| ResultsError::Refused { path: path.into(), message })
    }

    /// Checks that the tables fit a rule set with `rules[i]` rules at agent `i`: one table per
    /// agent, each exactly as long as its rules (or empty, for an agent without rules).
    pub fn check_fits(&self, rules: &[usize]) -> Result<(), String> {
        if self.tables.len() != rules.len() {
            return Err(format!(
                "it holds tables for {} agents, its configuration has {} predators",
                self.tables.len(),
                rules.len()
            ));
        }
        for (agent, (table, &want)) in self.tables.iter().zip(rules).enumerate() {
            if table.len() != want {
                return Err(format!(
                    "agent {agent}'s table has {} values, the rules rebuilt from its configuration number {want}",
                    table.len()
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn policy() -> PolicyFile {
        PolicyFile::new(r#"{"method":"scq"}"#.into(), 3, vec![vec![1.5, -2.0, 0.25], vec![], vec![7.0]])
    }

    #[test]
    fn round_trip() {
        let p = policy();
        assert_eq!(PolicyFile::from_bytes(&p.to_bytes().unwrap()).unwrap(), p);
        assert!(p.check_fits(&[3, 0, 1]).is_ok());
        assert!(p.check_fits(&[3, 0]).unwrap_err().contains("3 agents"));
        assert!(p.check_fits(&[4, 0, 1]).unwrap_err().contains("agent 0's table has 3 values"));
    }

    #[test]
    fn any_damage_is_refused_without_a_panic() {
        let bytes = policy().to_bytes().unwrap();
        for n in 0..bytes.len() {
            assert!(PolicyFile::from_bytes(&bytes[..n]).is_err(), "truncated to {n} bytes");
        }
        for i in 0..bytes.len() {
            let mut bad = bytes.clone();
            bad[i] ^= 0x40;
            assert!(PolicyFile::from_bytes(&bad).is_err(), "byte {i} flipped");
        }
        let nan = PolicyFile::new("{}".into(), 0, vec![vec![f64::NAN]]);
        assert!(PolicyFile::from_bytes(&nan.to_bytes().unwrap()).unwrap_err().contains("not a finite number"));
        let mut v1 = 10u64.to_le_bytes().to_vec();
        v1.extend_from_slice(b"scq-policy\x01\x00\x00\x00");
        assert!(PolicyFile::from_bytes(&v1).unwrap_err().contains("format version 1"));
        let e = PolicyFile::from_bytes(br#"{"method": "scq", "final_capture_time_mean": 13.2}"#).unwrap_err();
        assert!(e.contains("not an scq policy file"), "{e}");
    }

    #[test]
    fn a_forged_length_inside_a_valid_checksum_allocates_nothing_big() {
        // A payload whose table claims 2^60 values, sealed with a correct checksum.
        let mut payload = codec::encode(&PayloadOut { config_json: "{}", run: 0, tables: &[] }, "t").unwrap();
        let n = payload.len();
        payload[n - 8..].copy_from_slice(&1u64.to_le_bytes()); // one table …
        payload.extend_from_slice(&(1u64 << 60).to_le_bytes()); // … of 2^60 values
        payload.extend_from_slice(&1.0f64.to_le_bytes());
        let file = codec::seal(&POLICY_FILE, codec::config_crc("{}"), &payload);
        assert!(PolicyFile::from_bytes(&file).is_err());
    }
}
