//! The experiment file (TOML) and its command-line overrides.
//!
//! Every field can be set in the file and overridden on the command line, either by a named
//! flag (`--runs 3`) or generically (`--set world.width=12`). Unknown keys and out-of-range
//! values are errors that name the key.

use std::path::{Path, PathBuf};

use agent::generators::{Method, RuleConfig};
use agent::learner::LearnConfig;
use coordinator::schedule::ScheduleConfig;
use serde::{Deserialize, Serialize};
use transport::WaitConfig;
use world::WorldConfig;

/// Where the test protocol's starting configurations come from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StartsConfig {
    /// A CSV file (`prey_x,prey_y,pred0_x,pred0_y,…`); if absent, `count` random ones.
    pub file: Option<PathBuf>,
    /// How many random starting configurations (100).
    pub count: usize,
    /// Seed of the random starting configurations (fixed across runs: 2004).
    pub seed: u64,
}

impl Default for StartsConfig {
    fn default() -> Self {
        StartsConfig { file: None, count: 100, seed: 2004 }
    }
}

/// A whole experiment.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExperimentConfig {
    /// Learning method: scq, il, mdp, hybrid, dvf or manual.
    pub method: String,
    /// Seed of everything random in the experiment.
    pub seed: u64,
    /// A rule file (JSON or TOML, see README) used instead of the method's generated rules.
    pub rule_file: Option<PathBuf>,
    /// The world.
    pub world: WorldConfig,
    /// Rule construction.
    pub rules: RuleConfig,
    /// Learning parameters.
    pub learning: LearnConfig,
    /// Schedule and test protocol.
    pub schedule: ScheduleConfig,
    /// Starting configurations of the test protocol.
    pub starts: StartsConfig,
    /// How the processes of `scq launch` wait for each other (no effect on results).
    pub ipc: WaitConfig,
}

impl Default for ExperimentConfig {
    fn default() -> Self {
        ExperimentConfig {
            method: "scq".into(),
            seed: 1,
            rule_file: None,
            world: WorldConfig::default(),
            rules: RuleConfig::default(),
            learning: LearnConfig::default(),
            schedule: ScheduleConfig::default(),
            starts: StartsConfig::default(),
            ipc: WaitConfig::default(),
        }
    }
}

/// A configuration that cannot be used; says where and what.
#[derive(Debug, thiserror::Error)]
pub enum ConfigFileError {
    /// Could not read the file.
    #[error("cannot read config {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// Cause.
        source: std::io::Error,
    },
    /// Not valid TOML, or unknown keys, or wrong types.
    #[error("config {origin}: {message}")]
    Parse {
        /// File or `--set`.
        origin: String,
        /// The parser's message (names the key).
        message: String,
    },
    /// A value out of range.
    #[error("config {origin}: {source}")]
    Range {
        /// File or flags.
        origin: String,
        /// Names the key.
        source: world::ConfigError,
    },
}

impl ExperimentConfig {
    /// The method.
    pub fn method(&self) -> Result<Method, world::ConfigError> {
        Method::parse(&self.method).ok_or_else(|| {
            world::ConfigError::new(
                "method",
                format!("`{}` is not one of scq, il, mdp, hybrid, dvf, manual", self.method),
            )
        })
    }

    /// Checks every range.
    pub fn validate(&self) -> Result<(), world::ConfigError> {
        let method = self.method()?;
        self.world.validate("world.")?;
        self.ipc.validate("ipc.")?;
        self.learning.validate("learning.")?;
        self.schedule.validate("schedule.", self.world.predators as usize)?;
        if method != Method::Manual
            && self.learning.alpha == 0.0
            && self.learning.epsilon == 0.0
            && self.schedule.train_max_steps == 0
        {
            return Err(world::ConfigError::new(
                "learning.epsilon",
                "0 together with learning.alpha = 0: nothing learns and nothing explores, so the greedy \
                 policy never changes and a training episode it does not capture never ends; set \
                 learning.epsilon or learning.alpha above 0, or cap training episodes with \
                 schedule.train_max_steps",
            ));
        }
        if self.starts.file.is_none() {
            self.schedule.check_test_lanes("schedule.", self.starts.count)?;
        }
        if !self.rules.initial_value.is_finite() {
            return Err(world::ConfigError::new("rules.initial_value", "must be a finite number"));
        }
        if self.rules.coordination_radius > 64 {
            return Err(world::ConfigError::new("rules.coordination_radius", "must be at most 64"));
        }
        if let Some(view) = self.world.view_radius {
            if method == Method::Hybrid {
                return Err(world::ConfigError::new(
                    "world.view_radius",
                    "the §4 hybrid needs full observation; leave world.view_radius out",
                ));
            }
            if method == Method::Scq && view < 2 * self.rules.coordination_radius {
                return Err(world::ConfigError::new(
                    "world.view_radius",
                    format!(
                        "{view} is less than twice rules.coordination_radius ({}): whether two predators are \
                         coordinated (both within the radius of the prey) would depend on cells the predator \
                         does not see",
                        self.rules.coordination_radius
                    ),
                ));
            }
            if self.rule_file.is_some() {
                return Err(world::ConfigError::new(
                    "world.view_radius",
                    "rule files give exact offsets; with a view radius use the generated rules",
                ));
            }
        }
        if self.starts.file.is_none() && self.starts.count == 0 {
            return Err(world::ConfigError::new("starts.count", "must be at least 1"));
        }
        Ok(())
    }

    /// Loads `file` (if any), applies `key=value` overrides, and validates. Relative paths in the
    /// file are taken relative to the file's folder.
    pub fn load(file: Option<&Path>, overrides: &[(String, String)]) -> Result<ExperimentConfig, ConfigFileError> {
        let text = match file {
            Some(p) => std::fs::read_to_string(p).map_err(|source| ConfigFileError::Read { path: p.into(), source })?,
            None => String::new(),
        };
        Self::from_toml(&text, file, overrides)
    }

    /// Like [`ExperimentConfig::load`], from the text of an experiment file (`file` names it
    /// in errors and is where relative paths start).
    pub fn from_toml(
        text: &str,
        file: Option<&Path>,
        overrides: &[(String, String)],
    ) -> Result<ExperimentConfig, ConfigFileError> {
        let origin = file.map_or("(defaults)".to_string(), |p| p.display().to_string());
        let mut table: toml::Table = text
            .parse()
            .map_err(|e: toml::de::Error| ConfigFileError::Parse { origin: origin.clone(), message: e.to_string() })?;
        for (key, value) in overrides {
            set_key(&mut table, key, value)
                .map_err(|message| ConfigFileError::Parse { origin: format!("override {key}={value}"), message })?;
        }
        let mut cfg: ExperimentConfig = ExperimentConfig::deserialize(toml::Value::Table(table))
            .map_err(|e| ConfigFileError::Parse { origin: origin.clone(), message: e.to_string() })?;
        if let Some(dir) = file.and_then(Path::parent) {
            for p in [&mut cfg.rule_file, &mut cfg.starts.file].into_iter().flatten() {
                if p.is_relative() && !dir.as_os_str().is_empty() {
                    *p = dir.join(&*p);
                }
            }
        }
        cfg.validate().map_err(|source| ConfigFileError::Range { origin, source })?;
        Ok(cfg)
    }

    /// The configuration as JSON (for `summary.json` and policy files), without the `ipc`
    /// section: how processes wait changes no result, so `scq train` and `scq launch` write the
    /// same bytes.
    pub fn to_json(&self) -> serde_json::Value {
        let mut v = serde_json::to_value(self).unwrap_or(serde_json::Value::Null);
        if let Some(m) = v.as_object_mut() {
            m.remove("ipc");
        }
        v
    }
}

/// Sets `a.b.c = value` in a TOML table; the value is parsed as TOML, or taken as a string.
fn set_key(table: &mut toml::Table, key: &str, value: &str) -> Result<(), String> {
    let parts: Vec<&str> = key.split('.').collect();
    if parts.iter().any(|p| p.is_empty()) {
        return Err(format!("`{key}` is not a key"));
    }
    let parsed: toml::Value = match format!("v = {value}").parse::<toml::Table>() {
        Ok(mut t) => t.remove("v").unwrap_or_else(|| toml::Value::String(value.into())),
        Err(_) => toml::Value::String(value.into()),
    };
    let mut t = table;
    for p in &parts[..parts.len() - 1] {
        let entry = t.entry(p.to_string()).or_insert_with(|| toml::Value::Table(toml::Table::new()));
        t = entry.as_table_mut().ok_or_else(|| format!("`{p}` in `{key}` is not a table"))?;
    }
    t.insert(parts[parts.len() - 1].to_string(), parsed);
    Ok(())
}

/// Parses `key=value`.
pub fn parse_override(s: &str) -> Result<(String, String), String> {
    let (k, v) = s.split_once('=').ok_or_else(|| format!("`{s}` is not key=value"))?;
    Ok((k.trim().to_string(), v.trim().to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unknown_keys_and_bad_values_name_the_key() {
        let e = ExperimentConfig::load(None, &[("world.widht".into(), "12".into())]).unwrap_err();
        assert!(e.to_string().contains("widht"), "{e}");
        let e = ExperimentConfig::load(None, &[("world.width".into(), "1".into())]).unwrap_err();
        assert!(e.to_string().contains("world.width"), "{e}");
        let e = ExperimentConfig::load(None, &[("learning.alpha".into(), "1.5".into())]).unwrap_err();
        assert!(e.to_string().contains("learning.alpha"), "{e}");
        let e = ExperimentConfig::load(None, &[("method".into(), "sarsa".into())]).unwrap_err();
        assert!(e.to_string().contains("method"), "{e}");
        let ok = ExperimentConfig::load(None, &[("world.width".into(), "12".into()), ("method".into(), "il".into())])
            .unwrap();
        assert_eq!(ok.world.width, 12);
        assert_eq!(ok.method, "il");
    }

    #[test]
    fn a_view_radius_is_checked_against_the_method_and_the_grid() {
        let load = |kv: &[(&str, &str)]| {
            let kv: Vec<(String, String)> = kv.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect();
            ExperimentConfig::load(None, &kv)
        };
        let e = load(&[("world.view_radius", "0")]).unwrap_err().to_string();
        assert!(e.contains("world.view_radius") && e.contains("1..=10"), "{e}");
        let e = load(&[("world.view_radius", "11")]).unwrap_err().to_string();
        assert!(e.contains("world.view_radius"), "{e}");
        let e = load(&[("world.view_radius", "3")]).unwrap_err().to_string();
        assert!(e.contains("twice rules.coordination_radius"), "{e}");
        let e = load(&[("world.view_radius", "4"), ("method", "\"hybrid\"")]).unwrap_err().to_string();
        assert!(e.contains("full observation"), "{e}");
        let e = load(&[("world.view_radius", "4"), ("rule_file", "\"rules.json\"")]).unwrap_err().to_string();
        assert!(e.contains("rule files"), "{e}");
        let ok = load(&[("world.view_radius", "4")]).unwrap();
        assert_eq!(ok.world.view().domain(), 41 + world::VIEW_DIRECTIONS);
        // Independent learners do not judge coordination: any radius of at least 1 will do.
        assert!(load(&[("world.view_radius", "1"), ("method", "\"il\"")]).is_ok());
        // Without it, the written configuration reads as before the option existed.
        let text = toml::to_string(&ExperimentConfig::default()).unwrap();
        assert!(!text.contains("view_radius"), "{text}");
    }

    #[test]
    fn the_paper_experiment_file_is_the_default() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../experiments/paper.toml");
        let cfg = ExperimentConfig::load(Some(&path), &[]).unwrap();
        let mut expected = ExperimentConfig::default();
        expected.starts.file = cfg.starts.file.clone();
        assert_eq!(cfg, expected);
    }
}
