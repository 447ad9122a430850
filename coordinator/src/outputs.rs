//! Everything an experiment writes into its output folder, from one place — so that one
//! process (`scq train`) and the coordinator process of `scq launch` write the same bytes.

use std::path::{Path, PathBuf};

use crate::plot::{write_curves_svg, Series};
use crate::policy::PolicyFile;
use crate::results::{self, ResultsError, RunResult};

/// What the outputs are made from.
pub struct Outputs<'a> {
    /// Method key.
    pub method: &'a str,
    /// The whole configuration (into summary.json and the policy files).
    pub config: &'a serde_json::Value,
    /// Per-run results.
    pub runs: &'a [RunResult],
    /// Per run, per agent: learned values in definition order.
    pub tables: &'a [Vec<Vec<f64>>],
    /// Number of rules (Q-values).
    pub q_values: u64,
    /// Wall time of the experiment.
    pub wall_seconds: f64,
    /// Last test points averaged for the final number.
    pub final_window: usize,
}

/// Where the policy of `run` is written.
pub fn policy_path(out: &Path, run: usize) -> PathBuf {
    out.join(format!("policy-{run}.bin"))
}

/// Writes `summary.json`, `curve.csv`, `curve.svg` and `policy-<run>.bin` into `out`.
pub fn write_outputs(out: &Path, o: &Outputs) -> Result<results::Summary, ResultsError> {
    std::fs::create_dir_all(out).map_err(|e| ResultsError::io(out, e))?;
    let summary = results::summarize(o.method, o.runs, o.final_window, o.q_values, o.wall_seconds, o.config.clone());
    results::write_summary_json(out.join("summary.json"), &summary)?;
    results::write_curve_csv(out.join("curve.csv"), o.runs)?;
    let curve = results::read_curve_csv(out.join("curve.csv"))?;
    let mut all = vec![Series::from_curve("mean", &curve)];
    if o.runs.len() > 1 {
        all.extend(o.runs.iter().map(|r| Series {
            label: format!("run {}", r.run),
            episodes: r.points.iter().map(|p| p.episode).collect(),
            values: r.points.iter().map(|p| p.capture_time).collect(),
        }));
    }
    write_curves_svg(
        out.join("curve.svg"),
        &format!("{} — capture time of the greedy policy", results::method_label(o.method)),
        &all,
        None,
    )?;
    let config_json = o.config.to_string();
    for (run, tables) in o.tables.iter().enumerate() {
        PolicyFile::new(config_json.clone(), run as u32, tables.clone()).save(&policy_path(out, run))?;
    }
    Ok(summary)
}
