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
    /// Worker threads of in-process training (default: every core); see [`run_cells`].
    pub threads: Option<usize>,
    /// Reuse a method folder whose `summary.json` holds the same configuration instead of
    /// training again (an interrupted grid continues where it stopped).
    pub reuse: bool,
}

/// One cell of a reproduction to train: its configuration, its folder and the spec it was
/// configured from (`scq-everywhere`, a method key) for [`expected_cost`].
pub struct Cell {
    /// The cell's whole configuration.
    pub cfg: ExperimentConfig,
    /// Where its outputs go.
    pub dir: PathBuf,
    /// The method or variant it trains.
    pub spec: String,
}

/// About how long a method of the reproduction trains, relative to the others (seconds of
/// one thread for the paper's protocol, 10 runs × 500,000 episodes, measured on 2026-12-25):
/// only the order in which [`run_cells`] starts cells depends on it, longest first, so that
/// the last cells to finish are short ones. Not a result: any order gives the same outputs.
pub fn expected_cost(spec: &str) -> u32 {
    match spec {
        "dvf" => 330,
        "il" => 310,
        "scq-everywhere" => 170,
        "mdp" => 150,
        "hybrid" => 135,
        "scq" => 130,
        "manual" => 0,
        _ => 100,
    }
}

/// How many threads each cell trains with when `cells` cells share `threads` worker threads:
/// one each when there are at least as many cells as threads (a cell's runs are then lanes
/// of one thread, which costs a tenth to a quarter less than the same runs split over two
/// threads beside another cell split so: more lanes a step share each step's messages, and
/// their cache misses overlap), else the threads divided among the cells.
pub fn threads_per_cell(cells: usize, threads: usize) -> usize {
    if cells == 0 {
        return threads.max(1);
    }
    (threads / cells).max(1)
}

/// Trains (or, with `mode.reuse`, reuses) every cell and returns their summaries in the
/// order given. In this process the cells share `mode.threads` worker threads (default:
/// every core): as many cells train side by side as there are threads, each on
/// [`threads_per_cell`] threads, the longest first ([`expected_cost`]), and the next starts
/// when one ends. As processes they run one after the other, each launch using the cores.
/// `done` is called as each cell finishes, with its index (any order). After a failure no
/// further cell starts, and the first failure in the cells' order is returned; a cell whose
/// thread panics fails so.
pub fn run_cells(
    cells: &[Cell],
    mode: &RunMode,
    done: impl Fn(usize, &results::Summary) + Sync,
) -> Result<Vec<results::Summary>> {
    let threads = experiment::thread_count(mode.threads);
    // As processes a launch uses the cores itself: one cell at a time.
    let (workers, per_cell) = if mode.processes {
        (1, None)
    } else {
        let per_cell = threads_per_cell(cells.len(), threads);
        ((threads / per_cell).clamp(1, cells.len().max(1)), Some(per_cell))
    };
    let mut order: Vec<usize> = (0..cells.len()).collect();
    if workers > 1 {
        // Longest first; equal costs in the cells' own order.
        order.sort_by_key(|&k| std::cmp::Reverse(expected_cost(&cells[k].spec)));
    }
    let next = std::sync::atomic::AtomicUsize::new(0);
    let failed = std::sync::atomic::AtomicBool::new(false);
    // One cell at a time draws its own bar, as `train` and `launch` do.
    let bars = (mode.progress && workers > 1).then(indicatif::MultiProgress::new);
    let outcomes: Vec<std::sync::Mutex<Option<Result<results::Summary>>>> =
        cells.iter().map(|_| std::sync::Mutex::new(None)).collect();
    let record = |k: usize, outcome: Result<results::Summary>| {
        *outcomes[k].lock().unwrap_or_else(|e| e.into_inner()) = Some(outcome);
    };
    std::thread::scope(|scope| {
        let workers: Vec<_> = (0..workers)
            .map(|_| {
                scope.spawn(|| {
                    use std::sync::atomic::Ordering::SeqCst;
                    while !failed.load(SeqCst) {
                        let Some(&k) = order.get(next.fetch_add(1, SeqCst)) else { break };
                        // What the cell reports if its thread panics before it ends.
                        record(k, Err(anyhow!("its training thread panicked")));
                        let outcome = run_cell(&cells[k], mode, per_cell, bars.as_ref());
                        match &outcome {
                            Ok(s) => match &bars {
                                Some(b) => b.suspend(|| done(k, s)),
                                None => done(k, s),
                            },
                            Err(_) => failed.store(true, SeqCst),
                        }
                        record(k, outcome);
                    }
                })
            })
            .collect();
        // Joined here, a panicked worker is its cell's error (recorded above), not a panic of
        // the whole reproduction.
        for w in workers {
            let _ = w.join();
        }
    });
    let mut summaries = Vec::with_capacity(cells.len());
    for (k, outcome) in outcomes.into_iter().enumerate() {
        match outcome.into_inner().unwrap_or_else(|e| e.into_inner()) {
            Some(Ok(s)) => summaries.push(s),
            Some(Err(e)) => return Err(e.context(format!("cell {}", cells[k].dir.display()))),
            // Not started because another cell failed: that failure comes later in the order.
            None => continue,
        }
    }
    if summaries.len() < cells.len() {
        anyhow::bail!("a cell failed, but its error was lost");
    }
    Ok(summaries)
}

/// Trains one cell into its folder (or reuses what is there, with `mode.reuse`) and returns
/// its summary; in this process on `threads` threads.
fn run_cell(
    cell: &Cell,
    mode: &RunMode,
    threads: Option<usize>,
    bars: Option<&indicatif::MultiProgress>,
) -> Result<results::Summary> {
    let (cfg, dir) = (&cell.cfg, cell.dir.as_path());
    if mode.reuse {
        if let Ok(s) = results::read_summary_json(dir.join("summary.json")) {
            if s.config == cfg.to_json() {
                let say = || println!("reusing {} (same configuration)", dir.display());
                match bars {
                    Some(b) => b.suspend(say),
                    None => say(),
                }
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
            &experiment::TrainOptions { progress: mode.progress, bars: bars.cloned(), threads, ..Default::default() },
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
    let mut cells = Vec::with_capacity(methods.len());
    let mut labels = Vec::with_capacity(methods.len());
    for spec in methods {
        let (cfg, label) = configure(base, spec)?;
        cells.push(Cell { cfg, dir: out.join(spec), spec: spec.clone() });
        labels.push(label);
    }
    let summaries = run_cells(&cells, mode, |k, s| {
        println!(
            "{}: capture time {:.2} ± {:.2} ({} runs, {:.0} s)",
            labels[k], s.final_capture_time_mean, s.final_capture_time_sd, s.runs, s.wall_seconds
        );
    })?;
    let mut rows = Vec::new();
    let mut done = Vec::new();
    for ((cell, label), summary) in cells.into_iter().zip(labels).zip(summaries) {
        let (spec, s) = (&cell.spec, &summary);
        let (paper, paper_q) = if spec == "scq-everywhere" { (None, None) } else { results::paper_reference(spec) };
        rows.push(TableRow {
            method: label.clone(),
            mean: s.final_capture_time_mean,
            sd: s.final_capture_time_sd,
            q_values: if cell.cfg.method == "manual" { None } else { Some(s.q_values) },
            paper,
            paper_q_values: paper_q,
            capped: s.capped_in_final_window,
        });
        done.push((cell.spec, label, summary, cell.dir));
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
    // Every cell to train, in the grid's order, and for each row which cell stands for each
    // method: its own, or the default's where the change cannot matter to the method.
    let mut cells: Vec<Cell> = Vec::new();
    let mut names: Vec<String> = Vec::new();
    let mut plan: Vec<PlannedRow> = Vec::new();
    for (key, label, reading) in all {
        let mut row = Vec::new();
        for (k, spec) in methods.iter().enumerate() {
            let (mut cfg, method_label) = configure(base, spec)?;
            if let Some(r) = reading {
                if !(r.affects)(&cfg.method) {
                    // The default row comes first: its cell k is the method's.
                    row.push((spec.clone(), method_label, plan[0].3[k].2));
                    continue;
                }
                (r.apply)(&mut cfg)?;
                cfg.validate()?;
            }
            row.push((spec.clone(), method_label.clone(), cells.len()));
            names.push(format!("{key} · {method_label}"));
            cells.push(Cell { cfg, dir: out.join(key).join(spec), spec: spec.clone() });
        }
        plan.push((key, label, reading.is_some(), row));
    }
    let summaries = run_cells(&cells, mode, |k, s| {
        println!(
            "{}: capture time {:.2} ± {:.2} ({} capped, {:.0} s)",
            names[k], s.final_capture_time_mean, s.final_capture_time_sd, s.capped_in_final_window, s.wall_seconds
        );
    })?;
    let default_row: Vec<usize> = plan.first().map(|p| p.3.iter().map(|c| c.2).collect()).unwrap_or_default();
    for (key, label, is_reading, row) in plan {
        let done: Vec<_> = row
            .iter()
            .map(|(spec, method_label, c)| {
                (spec.clone(), method_label.clone(), summaries[*c].clone(), cells[*c].dir.clone())
            })
            .collect();
        panels.push((key.to_string(), series_of(&done, base.schedule.episodes)?));
        let cells = row
            .into_iter()
            .enumerate()
            .map(|(k, (m, _, c))| (m, summaries[c].clone(), is_reading && default_row.get(k) == Some(&c)))
            .collect();
        rows.push((key.to_string(), label.to_string(), cells));
    }
    let threads = threads_per_cell(cells.len(), experiment::thread_count(mode.threads));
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

/// A row of the ablation grid before training: reading key, label, whether it is a reading
/// (not the default), and per method its spec, label and the cell that stands for it.
type PlannedRow<'a> = (&'a str, &'a str, bool, Vec<(String, String, usize)>);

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
    fn cells_take_one_thread_each_when_they_are_at_least_as_many_as_the_threads() {
        assert_eq!(threads_per_cell(7, 2), 1);
        assert_eq!(threads_per_cell(2, 2), 1);
        assert_eq!(threads_per_cell(1, 2), 2);
        assert_eq!(threads_per_cell(3, 8), 2);
        assert_eq!(threads_per_cell(0, 4), 4);
        assert_eq!(threads_per_cell(5, 0), 1);
        // Longest first: the slow learners start before the fast ones.
        let mut specs = ["il", "manual", "scq", "scq-everywhere", "mdp", "hybrid", "dvf"];
        specs.sort_by_key(|s| std::cmp::Reverse(expected_cost(s)));
        assert_eq!(specs, ["dvf", "il", "scq-everywhere", "mdp", "hybrid", "scq", "manual"]);
    }

    /// A few small cells of different methods, in a fresh folder.
    fn small_cells(name: &str) -> Result<(PathBuf, Vec<Cell>)> {
        let root = std::env::temp_dir().join(format!("scq-cells-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let mut base = ExperimentConfig::default();
        base.schedule.runs = 2;
        base.schedule.episodes = 60;
        base.schedule.test_interval = 30;
        base.schedule.test_repeats = 1;
        base.schedule.test_max_steps = 100;
        base.schedule.final_window = 1;
        base.schedule.train_max_steps = 200;
        base.starts.count = 3;
        let cells = ["il", "manual", "scq", "dvf"]
            .iter()
            .map(|spec| {
                let (cfg, _) = configure(&base, spec)?;
                Ok(Cell { cfg, dir: root.join(spec), spec: spec.to_string() })
            })
            .collect::<Result<_>>()?;
        Ok((root, cells))
    }

    /// A cell's method, capture time, curve and a policy file.
    type CellOutputs = (String, f64, Vec<u8>, Vec<u8>);

    #[test]
    fn cells_side_by_side_give_the_same_outputs_as_one_after_the_other() -> Result<()> {
        let outputs = |threads: usize| -> Result<Vec<CellOutputs>> {
            let (root, cells) = small_cells(&format!("threads-{threads}"))?;
            let mode = RunMode { threads: Some(threads), ..RunMode::default() };
            let finished = std::sync::Mutex::new(Vec::new());
            // A poisoned lock loses the report, which the count below catches.
            let summaries = run_cells(&cells, &mode, |k, _| {
                if let Ok(mut f) = finished.lock() {
                    f.push(k);
                }
            })?;
            let mut finished = finished.into_inner().map_err(|_| anyhow!("a report panicked"))?;
            finished.sort_unstable();
            assert_eq!(finished, [0, 1, 2, 3], "every cell reported once");
            let files: Vec<CellOutputs> = cells
                .iter()
                .zip(&summaries)
                .map(|(c, s)| {
                    assert_eq!(s.method, c.cfg.method, "summaries in the cells' order");
                    let read =
                        |f: &str| std::fs::read(c.dir.join(f)).with_context(|| c.dir.join(f).display().to_string());
                    Ok((s.method.clone(), s.final_capture_time_mean, read("curve.csv")?, read("policy-1.bin")?))
                })
                .collect::<Result<_>>()?;
            let _ = std::fs::remove_dir_all(root);
            Ok(files)
        };
        let one = outputs(1)?;
        assert_eq!(outputs(2)?, one);
        assert_eq!(outputs(3)?, one);
        Ok(())
    }

    #[test]
    fn a_failing_cell_is_reported_with_its_folder() -> Result<()> {
        for threads in [1, 2] {
            let (root, mut cells) = small_cells(&format!("failing-{threads}"))?;
            std::fs::create_dir_all(&root)?;
            // A cell whose folder is inside a file cannot write its outputs.
            let blocked = root.join("blocked");
            std::fs::write(&blocked, "not a folder")?;
            cells[2].dir = blocked.join("scq");
            let mode = RunMode { threads: Some(threads), ..RunMode::default() };
            let err = run_cells(&cells, &mode, |_, _| {}).unwrap_err();
            let text = format!("{err:#}");
            assert!(text.contains("blocked"), "{threads} thread(s): {text}");
            let _ = std::fs::remove_dir_all(root);
        }
        Ok(())
    }

    #[test]
    fn a_panicking_cell_thread_is_that_cells_error_not_a_panic_of_the_reproduction() -> Result<()> {
        let (root, cells) = small_cells("panicking")?;
        let mode = RunMode { threads: Some(2), ..RunMode::default() };
        let manual = cells.iter().position(|c| c.spec == "manual").context("no manual cell")?;
        let err = run_cells(&cells, &mode, |k, _| assert_ne!(k, manual, "a report that panics")).unwrap_err();
        let text = format!("{err:#}");
        assert!(text.contains("panicked") && text.contains(&cells[manual].dir.display().to_string()), "{text}");
        let _ = std::fs::remove_dir_all(root);
        Ok(())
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
