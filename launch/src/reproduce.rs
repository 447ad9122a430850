//! `scq reproduce`: every method of the paper with the same schedule, then Table 1
//! (`table.md`) and Fig. 5 (`curves.svg`).

use std::path::{Path, PathBuf};

use anyhow::{anyhow, Context, Result};
use coordinator::plot::Series;
use coordinator::results::{self, TableRow};

use crate::config::ExperimentConfig;
use crate::experiment;

/// A method of the reproduction: a method key, optionally with a variant
/// (`scq-everywhere`: SCQ whose individual rules also apply in coordinated states).
fn configure(base: &ExperimentConfig, spec: &str) -> Result<(ExperimentConfig, String)> {
    let mut cfg = base.clone();
    let label = spec_label(spec).unwrap_or_else(|| results::method_label(spec).to_string());
    let method = match spec {
        "scq-everywhere" => {
            cfg.rules.individual_rules = agent::generators::IndividualRules::Everywhere;
            "scq"
        }
        m => m,
    };
    agent::generators::Method::parse(method).ok_or_else(|| anyhow!("unknown method `{spec}`"))?;
    cfg.method = method.into();
    if method == "manual" {
        // The manual policy does not learn: one test point is its whole curve.
        cfg.schedule.episodes = 0;
        cfg.schedule.final_window = 1;
    }
    cfg.validate()?;
    Ok((cfg, label))
}

/// The label of a reproduction's variant of a method (`scq-everywhere`), if `spec` is one.
pub fn spec_label(spec: &str) -> Option<String> {
    (spec == "scq-everywhere").then(|| "Sparse cooperative (individual rules everywhere)".to_string())
}

/// How the cells of a reproduction run.
#[derive(Clone, Copy, Debug, Default)]
pub struct RunMode {
    /// Every method as processes (as `scq launch`) instead of in this process.
    pub processes: bool,
    /// Progress bars.
    pub progress: bool,
    /// Worker threads of in-process training (default: every core).
    pub threads: Option<usize>,
    /// Reuse a method folder whose `summary.json` holds the same configuration instead of
    /// training again (an interrupted grid continues where it stopped).
    pub reuse: bool,
}

/// Trains `cfg` into `dir` (or reuses what is there, with `mode.reuse`) and returns its summary.
fn run_cell(cfg: &ExperimentConfig, dir: &Path, mode: &RunMode) -> Result<results::Summary> {
    if mode.reuse {
        if let Ok(s) = results::read_summary_json(dir.join("summary.json")) {
            if s.config == cfg.to_json() {
                println!("reusing {} (same configuration)", dir.display());
                return Ok(s);
            }
        }
    }
    Ok(if mode.processes {
        crate::multiprocess::launch(
            cfg,
            dir,
            &crate::multiprocess::LaunchOptions { progress: mode.progress, ..Default::default() },
        )?
        .summary
    } else {
        experiment::train(
            cfg,
            dir,
            &experiment::TrainOptions { progress: mode.progress, threads: mode.threads, ..Default::default() },
        )?
        .summary
    })
}

/// The curves of a finished set of methods, given as (label, summary, folder): one series per
/// learning method, the manual policy as a flat line (to `fallback_episodes` without others).
pub fn method_series<'a>(
    cells: impl IntoIterator<Item = (&'a str, &'a results::Summary, &'a Path)>,
    fallback_episodes: u64,
) -> Result<Vec<Series>> {
    let mut series = Vec::new();
    let mut manual = None;
    for (label, s, dir) in cells {
        if s.method == "manual" {
            manual = Some((label.to_string(), s.final_capture_time_mean));
        } else {
            let curve = results::read_curve_csv(dir.join("curve.csv"))?;
            series.push(Series::from_curve(label, &curve));
        }
    }
    if let Some((label, v)) = manual {
        let last = series.iter().filter_map(|s| s.episodes.last().copied()).max().unwrap_or(fallback_episodes);
        series.push(Series { label, episodes: vec![0, last], values: vec![v, v] });
    }
    Ok(series)
}

/// [`method_series`] of cells as the runs below keep them (spec, label, summary, folder).
fn series_of(done: &[(String, String, results::Summary, PathBuf)], fallback_episodes: u64) -> Result<Vec<Series>> {
    method_series(done.iter().map(|(_, l, s, d)| (l.as_str(), s, d.as_path())), fallback_episodes)
}

/// Runs `methods` (in this process, or with `processes` each as `scq launch` does) and writes
/// `out/<method>/…`, `out/table.md` and `out/curves.svg`.
pub fn reproduce(base: &ExperimentConfig, methods: &[String], out: &Path, mode: &RunMode) -> Result<()> {
    std::fs::create_dir_all(out)?;
    let mut rows = Vec::new();
    let mut done = Vec::new();
    for spec in methods {
        let (cfg, label) = configure(base, spec)?;
        let dir = out.join(spec);
        let summary = run_cell(&cfg, &dir, mode)?;
        let s = &summary;
        println!(
            "{label}: capture time {:.2} ± {:.2} ({} runs, {:.0} s)",
            s.final_capture_time_mean, s.final_capture_time_sd, s.runs, s.wall_seconds
        );
        let (paper, paper_q) = if spec == "scq-everywhere" { (None, None) } else { results::paper_reference(spec) };
        rows.push(TableRow {
            method: label.clone(),
            mean: s.final_capture_time_mean,
            sd: s.final_capture_time_sd,
            q_values: if cfg.method == "manual" { None } else { Some(s.q_values) },
            paper,
            paper_q_values: paper_q,
            capped: s.capped_in_final_window,
        });
        done.push((spec.clone(), label, summary, dir));
    }
    let series = series_of(&done, base.schedule.episodes)?;
    let note = format!(
        "Capture time: mean number of steps of the greedy policy per test episode, averaged over the last {} \
         test points (each: {} fixed starting configurations × {} episodes, capped at {} steps) and then over {} runs of \
         {} training episodes; ± is the sample standard deviation over runs. The last column counts capped test \
         episodes in that window. Paper: Kok & Vlassis (2004), Table 1; DVF from its §8 (\"oscillated around 33.25\").",
        base.schedule.final_window,
        base.starts.count,
        base.schedule.test_repeats,
        base.schedule.test_max_steps,
        base.schedule.runs,
        base.schedule.episodes,
    );
    results::write_table_md(out.join("table.md"), &rows, &note)?;
    coordinator::plot::write_curves_svg(
        out.join("curves.svg"),
        "Capture times of the greedy policies (cf. Kok & Vlassis 2004, Fig. 5)",
        &series,
        &coordinator::plot::PlotOptions::default(),
    )?;
    println!("table: {}\nfigure: {}", out.join("table.md").display(), out.join("curves.svg").display());
    Ok(())
}

/// One reading of an ambiguous choice of the paper: one change against the default
/// configuration.
pub struct Reading {
    /// Short name, also the folder of its cells.
    pub key: &'static str,
    /// What the reading changes, for the table.
    pub label: &'static str,
    /// Applies the change to a method's configuration.
    pub apply: fn(&mut ExperimentConfig) -> Result<()>,
    /// Whether the change can matter to a method (otherwise its cell is the default's).
    pub affects: fn(&str) -> bool,
}

/// Every method: a change of the world.
fn every_method(_: &str) -> bool {
    true
}

/// Every learning method: a change of how the learners act or learn.
fn learners(m: &str) -> bool {
    m != "manual"
}

/// The readings `scq reproduce --ablations` compares with the default, one change each.
pub const READINGS: &[Reading] = &[
    Reading {
        key: "capture_support",
        label: "world.capture_support = adjacent_before (support counted before the moves)",
        apply: |c| {
            c.world.capture_support = world::CaptureSupport::AdjacentBefore;
            Ok(())
        },
        affects: every_method,
    },
    Reading {
        key: "exploration",
        label: "learning.exploration the other way (mdp per agent, the others joint)",
        apply: |c| {
            let default = c.method()?.default_exploration();
            c.learning.exploration = Some(match default {
                agent::learner::Exploration::Joint => agent::learner::Exploration::PerAgent,
                agent::learner::Exploration::PerAgent => agent::learner::Exploration::Joint,
            });
            Ok(())
        },
        affects: learners,
    },
    Reading {
        key: "ties",
        label: "learning.ties = random (a tied greedy action drawn at random, not \"stay\")",
        apply: |c| {
            c.learning.ties = agent::learner::Ties::Random;
            Ok(())
        },
        affects: learners,
    },
    Reading {
        key: "individual_rules",
        label: "rules.individual_rules = everywhere (SCQ's individual rules also in coordinated states)",
        apply: |c| {
            c.rules.individual_rules = agent::generators::IndividualRules::Everywhere;
            Ok(())
        },
        affects: |m| m == "scq",
    },
    Reading {
        key: "penalty_replacement",
        label: "world.penalty_replacement = all_predators (every predator re-placed after a penalty)",
        apply: |c| {
            c.world.penalty_replacement = world::PenaltyReplacement::AllPredators;
            Ok(())
        },
        affects: every_method,
    },
    Reading {
        key: "penalty_ends_episode",
        label: "world.penalty_ends_episode = true",
        apply: |c| {
            c.world.penalty_ends_episode = true;
            Ok(())
        },
        affects: every_method,
    },
    Reading {
        key: "move_order",
        label: "world.move_order = prey_first (the prey moves before the predators)",
        apply: |c| {
            c.world.move_order = world::config::MoveOrder::PreyFirst;
            Ok(())
        },
        affects: every_method,
    },
];

/// The methods of the ablation grid.
pub const ABLATION_METHODS: [&str; 5] = ["il", "manual", "scq", "mdp", "hybrid"];

/// The mean absolute log ratio of our capture times to the paper's Table 1 over the methods
/// it reports (IL, manual, SCQ, MDP); 0 is the paper exactly, 0.1 about 10% off on average.
pub fn distance_to_paper(cells: &[(String, f64)]) -> Option<f64> {
    let logs: Vec<f64> = cells
        .iter()
        .filter(|(m, _)| ["il", "manual", "scq", "mdp"].contains(&m.as_str()))
        .filter_map(|(m, v)| results::paper_reference(m).0.map(|p| (v / p).ln().abs()))
        .collect();
    (logs.len() == 4).then(|| logs.iter().sum::<f64>() / 4.0)
}

/// `scq reproduce --ablations`: the default and the [`READINGS`] entries named in `readings`
/// (all when `None`) for `methods`, into `out/<reading>/<method>/`; writes `out/ablations.md`
/// and `out/ablations.svg`.
pub fn ablations(
    base: &ExperimentConfig,
    methods: &[String],
    readings: Option<&[String]>,
    out: &Path,
    mode: &RunMode,
) -> Result<()> {
    if let Some(names) = readings {
        if let Some(bad) = names.iter().find(|n| !READINGS.iter().any(|r| r.key == n.as_str())) {
            let known: Vec<&str> = READINGS.iter().map(|r| r.key).collect();
            anyhow::bail!("--readings: `{bad}` is not one of {}", known.join(", "));
        }
    }
    let chosen = |r: &&Reading| readings.is_none_or(|names| names.iter().any(|n| n == r.key));
    std::fs::create_dir_all(out)?;
    let t0 = std::time::Instant::now();
    let mut rows: Vec<AblationRow> = Vec::new();
    let mut panels = Vec::new();
    let defaults: [(&str, &str, Option<&Reading>); 1] = [("default", "every choice as the README's defaults", None)];
    let all = defaults.into_iter().chain(READINGS.iter().filter(chosen).map(|r| (r.key, r.label, Some(r))));
    let mut default_cells: Vec<(results::Summary, PathBuf)> = Vec::new();
    for (key, label, reading) in all {
        let mut done = Vec::new();
        for (k, spec) in methods.iter().enumerate() {
            let (mut cfg, method_label) = configure(base, spec)?;
            let method = cfg.method.clone();
            if let Some(r) = reading {
                if !(r.affects)(&method) {
                    // The change cannot matter here: the default's cell stands for it.
                    let (s, dir) = default_cells[k].clone();
                    done.push((spec.clone(), method_label, s, dir));
                    continue;
                }
                (r.apply)(&mut cfg)?;
                cfg.validate()?;
            }
            let dir = out.join(key).join(spec);
            let s = run_cell(&cfg, &dir, mode)?;
            if reading.is_none() {
                default_cells.push((s.clone(), dir.clone()));
            }
            println!(
                "{key} · {method_label}: capture time {:.2} ± {:.2} ({} capped, {:.0} s)",
                s.final_capture_time_mean, s.final_capture_time_sd, s.capped_in_final_window, s.wall_seconds
            );
            done.push((spec.clone(), method_label, s, dir));
        }
        panels.push((key.to_string(), series_of(&done, base.schedule.episodes)?));
        let default_dir = |k: usize| default_cells.get(k).map(|(_, d)| d.clone());
        let cells = done
            .into_iter()
            .enumerate()
            .map(|(k, (m, _, s, dir))| {
                let same = reading.is_some() && default_dir(k).as_ref() == Some(&dir);
                (m, s, same)
            })
            .collect();
        rows.push((key.to_string(), label.to_string(), cells));
    }
    let threads = experiment::thread_count(mode.threads);
    // The cells' own wall times (reused cells count with the time they took when trained).
    let trained: f64 =
        rows.iter().flat_map(|(_, _, cells)| cells.iter().filter(|c| !c.2).map(|c| c.1.wall_seconds)).sum();
    write_ablations_md(
        &out.join("ablations.md"),
        base,
        methods,
        &rows,
        (trained, t0.elapsed().as_secs_f64()),
        threads,
    )?;
    let svg = coordinator::plot::panels_svg(
        "Capture time of the greedy policies under each reading (one change against the default)",
        &panels,
        4,
        &coordinator::plot::PlotOptions::default(),
    )?;
    std::fs::write(out.join("ablations.svg"), svg)?;
    println!("table: {}\nfigure: {}", out.join("ablations.md").display(), out.join("ablations.svg").display());
    Ok(())
}

/// A row of the ablation table: reading key, label, and per method its summary and whether
/// the default's cell stands for it.
type AblationRow = (String, String, Vec<(String, results::Summary, bool)>);

fn write_ablations_md(
    path: &Path,
    base: &ExperimentConfig,
    methods: &[String],
    rows: &[AblationRow],
    (trained, now): (f64, f64),
    threads: usize,
) -> Result<()> {
    use std::fmt::Write as _;
    let mut md = String::new();
    let head: Vec<String> = methods.iter().map(|m| results::method_label(m).to_string()).collect();
    let _ = writeln!(md, "| reading | {} | distance to Table 1 |", head.join(" | "));
    let _ = writeln!(md, "|---|{}---:|", "---:|".repeat(methods.len()));
    let paper: Vec<String> =
        methods.iter().map(|m| results::paper_reference(m).0.map_or("–".to_string(), |v| format!("{v:.2}"))).collect();
    let _ = writeln!(md, "| **paper (Table 1)** | {} | 0 |", paper.join(" | "));
    for (key, label, cells) in rows {
        let shown: Vec<String> = cells
            .iter()
            .map(|(_, s, same)| {
                if *same {
                    return "= default".to_string();
                }
                let capped = if s.capped_in_final_window > 0 {
                    format!(" ({} capped)", s.capped_in_final_window)
                } else {
                    String::new()
                };
                format!("{:.2} ± {:.2}{capped}", s.final_capture_time_mean, s.final_capture_time_sd)
            })
            .collect();
        let means: Vec<(String, f64)> = cells.iter().map(|(m, s, _)| (m.clone(), s.final_capture_time_mean)).collect();
        let d = distance_to_paper(&means).map_or("–".to_string(), |d| format!("{d:.3}"));
        let name = if key == "default" { format!("**default** ({label})") } else { format!("`{key}`: {label}") };
        let _ = writeln!(md, "| {name} | {} | {d} |", shown.join(" | "));
    }
    let _ = writeln!(
        md,
        "\nEach row changes one choice against the default; cells: final capture time, mean ± sd over {} runs of {} \
         training episodes (the mean of the last {} test points of {} starts × {} episodes, capped at {} steps), with \
         the capped test episodes of that window in parentheses; \"= default\": the change cannot matter to that \
         method (its configuration would differ only in keys it does not read), so the default's cell stands for it. Distance: the mean over IL, manual, SCQ and MDP of \
         |ln(ours / paper)|. Its cells took {trained:.0} s of wall time in all (each trained with {threads} \
         thread(s)); this table was written in {now:.0} s.",
        base.schedule.runs,
        base.schedule.episodes,
        base.schedule.final_window,
        base.starts.count,
        base.schedule.test_repeats,
        base.schedule.test_max_steps,
    );
    std::fs::write(path, md).with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distance_is_the_mean_absolute_log_ratio_over_the_four_reported_methods() {
        let paper = [("il", 16.86), ("manual", 14.43), ("scq", 13.14), ("mdp", 12.87), ("hybrid", 99.0)];
        let cells: Vec<(String, f64)> = paper.iter().map(|(m, v)| (m.to_string(), *v)).collect();
        assert_eq!(distance_to_paper(&cells), Some(0.0));
        let doubled: Vec<(String, f64)> = cells.iter().map(|(m, v)| (m.clone(), 2.0 * v)).collect();
        assert!((distance_to_paper(&doubled).unwrap() - 2f64.ln()).abs() < 1e-12);
        // Half and double are equally far.
        let mixed: Vec<(String, f64)> = cells
            .iter()
            .enumerate()
            .map(|(k, (m, v))| (m.clone(), if k % 2 == 0 { v / 2.0 } else { v * 2.0 }))
            .collect();
        assert!((distance_to_paper(&mixed).unwrap() - 2f64.ln()).abs() < 1e-12);
        assert_eq!(distance_to_paper(&cells[..3]), None);
    }

    #[test]
    fn every_reading_changes_the_configuration_of_the_methods_it_affects() {
        let base = ExperimentConfig::default();
        for r in READINGS {
            for m in ABLATION_METHODS {
                let (cfg, _) = configure(&base, m).unwrap();
                let mut changed = cfg.clone();
                (r.apply)(&mut changed).unwrap();
                changed.validate().unwrap();
                assert_ne!(changed.to_json(), cfg.to_json(), "{} does not change {m}", r.key);
                assert!((r.affects)(m) || m == "manual" || r.key == "individual_rules", "{} skips {m}", r.key);
            }
        }
    }
}
