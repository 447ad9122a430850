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

use serde::{Deserialize, Serialize};
use world::{Action, AgentId, Feature, Grid, Offset, WorldConfig};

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
    #[serde(default, deserialize_with = "unique_keys")]
    pub state: BTreeMap<String, StateValue>,
    /// Action context: agent (as a string key) → action name.
    #[serde(deserialize_with = "unique_keys")]
    pub actions: BTreeMap<String, String>,
    /// Payoff.
    pub value: f64,
}

/// A map whose keys must be distinct: JSON allows `{"prey": [0, 1], "prey": [1, 0]}` and a
/// plain map keeps the last silently; here it is an error that names the key.
fn unique_keys<'de, D, V>(d: D) -> Result<BTreeMap<String, V>, D::Error>
where
    D: serde::Deserializer<'de>,
    V: Deserialize<'de>,
{
    struct Unique<V>(std::marker::PhantomData<V>);
    impl<'de, V: Deserialize<'de>> serde::de::Visitor<'de> for Unique<V> {
        type Value = BTreeMap<String, V>;
        fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
            f.write_str("a map with distinct keys")
        }
        fn visit_map<A: serde::de::MapAccess<'de>>(self, mut map: A) -> Result<Self::Value, A::Error> {
            let mut out = BTreeMap::new();
            while let Some((k, v)) = map.next_entry::<String, V>()? {
                if out.contains_key(&k) {
                    return Err(serde::de::Error::custom(format!("key `{k}` appears twice")));
                }
                out.insert(k, v);
            }
            Ok(out)
        }
    }
    d.deserialize_map(Unique(std::marker::PhantomData))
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
    if file.rules.is_empty() {
        return Err("has no rules: every Q-value would be 0 and nothing could be learned".into());
    }
    for (r, fr) in file.rules.iter().enumerate() {
        if fr.owner >= n {
            return Err(format!("rules[{r}]: owner {} does not exist ({n} predators)", fr.owner));
        }
        let mut state = Vec::new();
        for (name, v) in &fr.state {
            let f = Feature::parse(name).ok_or_else(|| format!("rules[{r}]: unknown feature `{name}`"))?;
            let value = match (f, v) {
                (Feature::Coordinated, StateValue::Flag(b)) => *b as u16,
                (Feature::Prey | Feature::Predator(_) | Feature::NearestPredator, StateValue::Offset([dx, dy])) => {
                    let (w, h) = (grid.width as i64, grid.height as i64);
                    let (x, y) = (*dx as i64, *dy as i64);
                    if x.abs() >= w || y.abs() >= h {
                        return Err(format!("rules[{r}]: offset [{dx}, {dy}] of `{name}` is outside the {w}×{h} grid"));
                    }
                    let off = Offset { dx: x as i16, dy: y as i16 };
                    if !grid.is_offset(off) {
                        // Offsets are seen centred: on a torus [dx, dy] and [dx ± w, dy ± h] are one cell.
                        let centred =
                            grid.offset(world::Pos { x: 0, y: 0 }, grid.apply(world::Pos { x: 0, y: 0 }, off));
                        return Err(format!(
                            "rules[{r}]: offset [{dx}, {dy}] of `{name}` is never observed: on the {w}×{h} torus \
                             it is the cell [{}, {}], write that",
                            centred.dx, centred.dy
                        ));
                    }
                    if off == Offset::default() {
                        return Err(format!(
                            "rules[{r}]: offset [0, 0] of `{name}` can never hold: a predator never sees {} on its own cell",
                            if f == Feature::Prey { "the prey" } else { "another predator" }
                        ));
                    }
                    grid.offset_index(off)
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

    #[test]
    fn offsets_that_can_never_be_observed_are_refused() {
        let w = WorldConfig::default();
        let rule = |prey: &str| -> Result<Vec<RuleSet>, String> {
            let f: RuleFile = serde_json::from_str(&format!(
                r#"{{"rules":[{{"owner":0,"state":{{"prey":{prey}}},"actions":{{"0":"none"}},"value":1}}]}}"#
            ))
            .map_err(|e| e.to_string())?;
            rule_sets(&f, &w)
        };
        assert!(rule("[-5, 4]").is_ok());
        assert!(rule("[0, 0]").unwrap_err().contains("can never hold"));
        assert!(rule("[5, 0]").unwrap_err().contains("it is the cell [-5, 0]"));
        assert!(rule("[10, 0]").unwrap_err().contains("outside the 10×10 grid"));
        assert!(rule("[-2147483648, 0]").unwrap_err().contains("outside"));
    }

    #[test]
    fn a_key_twice_is_refused() {
        let e = serde_json::from_str::<RuleFile>(
            r#"{"rules":[{"owner":0,"state":{"prey":[0,1],"prey":[1,0]},"actions":{"0":"none"},"value":1}]}"#,
        )
        .unwrap_err();
        assert!(e.to_string().contains("key `prey` appears twice"), "{e}");
        let e =
            serde_json::from_str::<RuleFile>(r#"{"rules":[{"owner":0,"actions":{"0":"none","0":"west"},"value":1}]}"#)
                .unwrap_err();
        assert!(e.to_string().contains("key `0` appears twice"), "{e}");
        let e = serde_json::from_str::<RuleFile>(r#"{"rules":[{"owner":0,"actions":{},"value":1,"value":2}]}"#)
            .unwrap_err();
        assert!(e.to_string().contains("duplicate field `value`"), "{e}");
    }
}
