//! What an agent's runs carry from phase to phase, read and written for policy files and
//! checkpoints.

use super::*;

/// What one run of an agent carries from phase to phase: saved in checkpoints.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AgentRunSnapshot {
    /// The rule values, in compiled order.
    pub values: Vec<f64>,
    /// The exploration stream.
    pub explore: ChaCha8Rng,
}

impl Agent {
    /// Replaces the value table of `run` (compiled order), e.g. from a policy file.
    pub fn set_table(&mut self, run: usize, values: Vec<f64>) -> Result<(), AgentError> {
        let want = self.tables[run].len();
        if values.len() != want {
            return Err(AgentError::Config(format!(
                "agent {}: a table of {} values does not fit {} rules",
                self.me,
                values.len(),
                want
            )));
        }
        self.tables[run] = values;
        Ok(())
    }

    /// What run `run` of this agent has learned and drawn so far (its values in compiled
    /// order and its exploration stream), for a checkpoint; only between phases.
    pub fn run_snapshot(&self, run: usize) -> Result<AgentRunSnapshot, AgentError> {
        if self.in_phase() || self.stage != Stage::Idle {
            return Err(AgentError::Config(format!("agent {}: a snapshot is taken between phases only", self.me)));
        }
        let (Some(table), Some(explore)) = (self.tables.get(run), self.explore.get(run)) else {
            return Err(AgentError::Config(format!("agent {} has no run {run}", self.me)));
        };
        Ok(AgentRunSnapshot { values: table.clone(), explore: explore.clone() })
    }

    /// Restores run `run` from a checkpoint: the values must fit this agent's rules and be
    /// finite; only between phases.
    pub fn restore_run(&mut self, run: usize, snapshot: AgentRunSnapshot) -> Result<(), AgentError> {
        if self.in_phase() || self.stage != Stage::Idle {
            return Err(AgentError::Config(format!("agent {}: a checkpoint is restored between phases only", self.me)));
        }
        if run >= self.tables.len() {
            return Err(AgentError::Config(format!("agent {} has no run {run}", self.me)));
        }
        if let Some(i) = snapshot.values.iter().position(|v| !v.is_finite()) {
            return Err(AgentError::Config(format!("agent {}: value {i} of run {run} is not finite", self.me)));
        }
        self.set_table(run, snapshot.values)?;
        self.explore[run] = snapshot.explore;
        Ok(())
    }

    /// Every run's learned values, per run, in definition order (empty for the manual policy):
    /// what a policy file stores.
    pub fn export_tables(&self) -> Vec<Vec<f64>> {
        match &self.behaviour {
            Behaviour::Rules(c) => self.tables.iter().map(|t| c.to_definition_order(t)).collect(),
            Behaviour::Manual => vec![Vec::new(); self.tables.len()],
        }
    }
}
