//! Rule files: rule sets written by hand, in JSON or TOML.
//!
//! ```toml
//! [[rules]]
//! owner = 0                                   # the agent that holds the rule
//! state = { prey = [0, -1], pred1 = [1, -1] } # offsets [dx, dy]; also `coordinated = false`
//! actions = { "0" = "none", "1" = "west" }    # agent → action (none/north/east/south/west)
//! value = 75.0
//! ```
//! The same in JSON: `{"rules": [{"owner": 0, "state": {"prey": [0, -1]}, "actions": {"0": "none"}, "value": 75}]}`.
//! A rule whose `state` is empty applies in every state.

use std::collections::BTreeMap;
use std::path::Path;

use protocol::{Action, AgentId, Feature, Grid, Offset, WorldConfig};
use serde::{Deserialize, Serialize};

use crate::rules::{RuleSet, ValueRule};

/// A state-context value in a rule file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum StateValue {
    /// An offset `[dx, dy]` (features `prey`, `pred<j>`).
    Offset([i32; 2]),
    /// A flag (feature `coordinated`).
    Flag(bool),
}

/// One rule as written in a file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FileRule {
    /// Holder of the rule.
    pub owner: usize,
    /// State context.
    #[serde(default)]
    pub state: BTreeMap<String, StateValue>,
    /// Action context: agent (as a string key) → action name.
    pub actions: BTreeMap<String, String>,
    /// Payoff.
    pub value: f64,
}

/// A rule file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RuleFile {
    /// The rules of all agents.
    pub rules: Vec<FileRule>,
}

/// Reads a rule file (`.json` or `.toml`) into one rule set per agent.
pub fn load_rule_file(path: &Path, world: &WorldConfig) -> Result<Vec<RuleSet>, String> {
    let where_ = path.display();
    let text = std::fs::read_to_string(path).map_err(|e| format!("cannot read rule file {where_}: {e}"))?;
    let file: RuleFile = if path.extension().is_some_and(|e| e == "toml") {
        toml::from_str(&text).map_err(|e| format!("rule file {where_}: {e}"))?
    } else {
        serde_json::from_str(&text).map_err(|e| format!("rule file {where_}: {e}"))?
    };
    rule_sets(&file, world).map_err(|e| format!("rule file {where_}: {e}"))
}

/// Converts a parsed rule file into per-agent rule sets.
pub fn rule_sets(file: &RuleFile, world: &WorldConfig) -> Result<Vec<RuleSet>, String> {
    let n = world.predators as usize;
    let grid: Grid = world.grid();
    let mut sets = vec![RuleSet::default(); n];
    for (r, fr) in file.rules.iter().enumerate() {
        if fr.owner >= n {
            return Err(format!("rules[{r}]: owner {} does not exist ({n} predators)", fr.owner));
        }
        let mut state = Vec::new();
        for (name, v) in &fr.state {
            let f = Feature::parse(name).ok_or_else(|| format!("rules[{r}]: unknown feature `{name}`"))?;
            let value = match (f, v) {
                (Feature::Coordinated, StateValue::Flag(b)) => *b as u16,
                (Feature::Prey | Feature::Predator(_), StateValue::Offset([dx, dy])) => {
                    let (w, h) = (grid.width as i32, grid.height as i32);
                    if dx.abs() > w || dy.abs() > h {
                        return Err(format!("rules[{r}]: offset [{dx}, {dy}] of `{name}` is outside the grid"));
                    }
                    grid.offset_index(Offset { dx: *dx as i16, dy: *dy as i16 })
                }
                _ => {
                    return Err(format!(
                        "rules[{r}]: `{name}` needs {}",
                        if f == Feature::Coordinated { "true or false" } else { "an offset [dx, dy]" }
                    ))
                }
            };
            state.push((f, value));
        }
        let mut actions = Vec::new();
        for (agent, act) in &fr.actions {
            let a: usize = agent.parse().map_err(|_| format!("rules[{r}]: `{agent}` is not an agent number"))?;
            if a >= n {
                return Err(format!("rules[{r}]: agent {a} does not exist ({n} predators)"));
            }
            let action = Action::parse(act).ok_or_else(|| format!("rules[{r}]: `{act}` is not an action"))?;
            actions.push((a as AgentId, action as u8));
        }
        if !fr.value.is_finite() {
            return Err(format!("rules[{r}]: value {} is not finite", fr.value));
        }
        sets[fr.owner].rules.push(ValueRule { state, actions, value: fr.value });
    }
    Ok(sets)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn toml_and_json_forms_agree_and_errors_name_the_rule() {
        let w = WorldConfig::default();
        let t: RuleFile = toml::from_str(
            r#"
            [[rules]]
            owner = 0
            state = { prey = [0, -1], pred1 = [1, -1] }
            actions = { "0" = "none", "1" = "west" }
            value = 75.0
            "#,
        )
        .unwrap();
        let j: RuleFile = serde_json::from_str(
            r#"{"rules":[{"owner":0,"state":{"prey":[0,-1],"pred1":[1,-1]},"actions":{"0":"move_none","1":"west"},"value":75}]}"#,
        )
        .unwrap();
        let a = rule_sets(&t, &w).unwrap();
        assert_eq!(a, rule_sets(&j, &w).unwrap());
        assert_eq!(a[0].rules[0].actions, vec![(0, 0), (1, 4)]);
        let bad: RuleFile =
            serde_json::from_str(r#"{"rules":[{"owner":0,"state":{"prey":true},"actions":{"0":"none"},"value":1}]}"#)
                .unwrap();
        let e = rule_sets(&bad, &w).unwrap_err();
        assert!(e.contains("rules[0]") && e.contains("prey"), "{e}");
    }
}
