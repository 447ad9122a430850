//! Checkpoints of `scq train`: everything a run carries from phase to phase — each agent's
//! values and exploration stream, the env-server's training world, the schedule's position and
//! results so far — written at the same phase boundary by every part of the experiment, so
//! that a run killed at any moment and resumed gives the bits of the run never interrupted.
//!
//! Layout: `OUT/checkpoints/<trained episodes>/runs-<first>-<count>.ckpt`, one sealed file
//! ([`protocol::codec::seal`]) per part (thread) of the experiment. A checkpoint is complete
//! when its parts' runs cover every run of the experiment exactly once; the parts store runs,
//! not threads, so a run resumes with any thread count. The newest two complete checkpoints
//! are kept; a damaged one (truncated, a flipped byte) is skipped for the one before.

use std::path::{Path, PathBuf};

use agent::learner::AgentRunSnapshot;
use anyhow::{anyhow, bail, Context, Result};
use coordinator::policy::write_atomic;
use coordinator::results::RunResult;
use coordinator::schedule::ScheduleProgress;
use env_server::WorldSnapshot;
use protocol::codec::{self, FileKind};
use serde::{Deserialize, Serialize};

use crate::experiment::InProcess;

/// The checkpoint file format.
pub const CHECKPOINT_FILE: FileKind = FileKind { magic: *b"SCQCKPT\0", version: 2, name: "checkpoint" };

/// Default training episodes between checkpoints (about 6 s of the paper's SCQ protocol on 2
/// cores, 40 s of its independent learners).
pub const DEFAULT_EVERY: u64 = 50_000;

/// What one run carries between phases.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunCheckpoint {
    /// Its results so far (test points, training steps); `result.run` is its global index.
    pub result: RunResult,
    /// Per agent: its values and exploration stream for this run.
    pub agents: Vec<AgentRunSnapshot>,
    /// Its training world (`None` before its first training phase).
    pub world: Option<WorldSnapshot>,
}

/// One part's checkpoint file.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PartCheckpoint {
    /// The experiment configuration (as in `summary.json`).
    pub config_json: String,
    /// Where the schedule stands (the same for every part).
    pub progress: ScheduleProgress,
    /// Its runs, ascending.
    pub runs: Vec<RunCheckpoint>,
    /// Wall time of the experiment so far.
    pub wall_seconds: f64,
}

/// [`PartCheckpoint`] as read: the configuration is borrowed from the file's bytes, so no
/// length in the file decides an allocation (an owned string would be allocated at the length
/// the file claims before a byte of it is read).
#[derive(Deserialize)]
struct PartCheckpointIn<'a> {
    #[serde(borrow)]
    config_json: &'a str,
    progress: ScheduleProgress,
    runs: Vec<RunCheckpoint>,
    wall_seconds: f64,
}

impl PartCheckpoint {
    /// Decodes a checkpoint's payload (what follows the seal).
    pub fn from_payload(payload: &[u8]) -> Result<PartCheckpoint> {
        let p: PartCheckpointIn = codec::decode(payload, "checkpoint")?;
        Ok(PartCheckpoint {
            config_json: p.config_json.to_owned(),
            progress: p.progress,
            runs: p.runs,
            wall_seconds: p.wall_seconds,
        })
    }

    /// Everything `ip` (between phases) carries.
    pub fn of(ip: &InProcess, config_json: &str, wall_seconds: f64) -> Result<PartCheckpoint> {
        let runs = ip.schedule.results().len();
        let mut out = Vec::with_capacity(runs);
        for (r, result) in ip.schedule.results().iter().enumerate() {
            let agents = ip
                .agents
                .iter()
                .map(|a| a.run_snapshot(r))
                .collect::<Result<Vec<_>, _>>()
                .map_err(|e| anyhow!("{e}"))?;
            out.push(RunCheckpoint { result: result.clone(), agents, world: ip.env.run_world(r as u16) });
        }
        Ok(PartCheckpoint {
            config_json: config_json.to_string(),
            progress: ip.schedule.progress(),
            runs: out,
            wall_seconds,
        })
    }

    /// The file's bytes.
    pub fn to_bytes(&self) -> Result<Vec<u8>> {
        let payload = codec::encode(self, "checkpoint")?;
        Ok(codec::seal(&CHECKPOINT_FILE, codec::config_crc(&self.config_json), &payload))
    }

    /// Reads a part file, checking its seal and that it belongs to `config_json`.
    pub fn from_bytes(bytes: &[u8], config_json: &str) -> Result<PartCheckpoint> {
        let sealed = codec::open(&CHECKPOINT_FILE, bytes)?;
        if sealed.config_crc != codec::config_crc(config_json) {
            bail!("it was written by a run of another configuration{}", config_difference(bytes, config_json));
        }
        let p = PartCheckpoint::from_payload(sealed.payload)?;
        if p.config_json != config_json {
            bail!("it was written by a run of another configuration");
        }
        Ok(p)
    }
}

/// The first configuration key in which a checkpoint differs from `config_json`, if it can be
/// read (for the refusal's message).
fn config_difference(bytes: &[u8], config_json: &str) -> String {
    let Ok(sealed) = codec::open(&CHECKPOINT_FILE, bytes) else { return String::new() };
    let Ok(p) = PartCheckpoint::from_payload(sealed.payload) else { return String::new() };
    let (Ok(theirs), Ok(ours)) = (
        serde_json::from_str::<serde_json::Value>(&p.config_json),
        serde_json::from_str::<serde_json::Value>(config_json),
    ) else {
        return String::new();
    };
    fn first_diff(a: &serde_json::Value, b: &serde_json::Value, path: &str) -> Option<String> {
        match (a, b) {
            (serde_json::Value::Object(x), serde_json::Value::Object(y)) => {
                let mut keys: Vec<&String> = x.keys().chain(y.keys()).collect();
                keys.sort();
                keys.dedup();
                keys.into_iter().find_map(|k| {
                    let p = if path.is_empty() { k.clone() } else { format!("{path}.{k}") };
                    match (x.get(k), y.get(k)) {
                        (Some(u), Some(v)) => first_diff(u, v, &p),
                        (u, v) => Some(format!(
                            "{p} = {} there, {} here",
                            u.map_or("(unset)".into(), |u| u.to_string()),
                            v.map_or("(unset)".into(), |v| v.to_string())
                        )),
                    }
                })
            }
            _ if a != b => Some(format!("{path} = {a} there, {b} here")),
            _ => None,
        }
    }
    first_diff(&theirs, &ours, "")
        .map_or(String::new(), |d| format!(": {d} (resume with the options of the interrupted run)"))
}

/// Where the checkpoints of an output folder live.
pub fn folder(out: &Path) -> PathBuf {
    out.join("checkpoints")
}

/// The folder of the checkpoint after `trained` training episodes.
fn checkpoint_dir(out: &Path, trained: u64) -> PathBuf {
    folder(out).join(format!("{trained:012}"))
}

/// Writes one part's checkpoint, then removes checkpoints older than the newest two
/// complete ones (`runs`: runs of the whole experiment). Parts call this under one lock.
pub fn write_part(out: &Path, part: &PartCheckpoint, runs: u16) -> Result<()> {
    let dir = checkpoint_dir(out, part.progress.trained);
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let first = part.runs.first().map_or(0, |r| r.result.run);
    let path = dir.join(format!("runs-{first}-{}.ckpt", part.runs.len()));
    write_atomic(&path, &part.to_bytes()?)?;
    prune(out, runs);
    Ok(())
}

/// The part files of a checkpoint folder and whether their runs cover `0..runs` exactly.
fn parts_of(dir: &Path, runs: u16) -> (Vec<PathBuf>, bool) {
    let mut covered = vec![0u32; runs as usize];
    let mut files = Vec::new();
    let mut ok = true;
    for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let Some(range) = name.strip_prefix("runs-").and_then(|n| n.strip_suffix(".ckpt")) else { continue };
        let Some((first, count)) = range.split_once('-') else { continue };
        let (Ok(first), Ok(count)) = (first.parse::<usize>(), count.parse::<usize>()) else { continue };
        for r in first..first + count {
            match covered.get_mut(r) {
                Some(c) => *c += 1,
                None => ok = false,
            }
        }
        files.push(e.path());
    }
    files.sort();
    (files, ok && covered.iter().all(|&c| c == 1))
}

/// What the newest readable checkpoint of a running or interrupted experiment in `out` says,
/// without its configuration (for `scq progress`).
#[derive(Debug)]
pub struct Progress {
    /// The checkpoint folder.
    pub folder: PathBuf,
    /// Where the schedule stands.
    pub progress: ScheduleProgress,
    /// The runs' results so far (test points, training steps), in run order.
    pub runs: Vec<RunResult>,
    /// Wall time of the experiment when the checkpoint was written.
    pub wall_seconds: f64,
    /// The configuration it was written by (JSON; empty for a launch's).
    pub config_json: String,
}

/// The newest complete checkpoint of `out` (parts covering every run) whose parts all read
/// back (sealed and whole), or `None` if there is none; a damaged one is skipped with a
/// warning on stderr.
pub fn progress(out: &Path) -> Result<Option<Progress>> {
    if let Some(groups) = launch_groups(out) {
        return groups_progress(&groups);
    }
    for dir in checkpoints(out) {
        // A launch: the coordinator's file holds the schedule and the results.
        let coordinator = dir.join("coordinator.ckpt");
        if coordinator.is_file() {
            let read = std::fs::read(&coordinator)
                .with_context(|| format!("cannot read {}", coordinator.display()))
                .and_then(|bytes| {
                    let sealed = codec::open(&coordinator::process::COORDINATOR_CHECKPOINT, &bytes)?;
                    let c: coordinator::process::CoordinatorCheckpoint =
                        codec::decode(sealed.payload, "coordinator checkpoint")?;
                    Ok(c)
                });
            match read {
                Ok(c) => {
                    return Ok(Some(Progress {
                        folder: dir,
                        progress: c.progress,
                        runs: c.results,
                        wall_seconds: c.wall_seconds,
                        config_json: String::new(),
                    }))
                }
                Err(e) => {
                    eprintln!("warning: checkpoint {e:#}; trying an older one");
                    continue;
                }
            }
        }
        let (files, _) = parts_of(&dir, u16::MAX);
        let mut read = Vec::new();
        for f in &files {
            let part = std::fs::read(f)
                .with_context(|| format!("cannot read {}", f.display()))
                .and_then(|bytes| {
                    let sealed = codec::open(&CHECKPOINT_FILE, &bytes)?;
                    PartCheckpoint::from_payload(sealed.payload)
                })
                .with_context(|| f.display().to_string());
            match part {
                Ok(p) => read.push(p),
                Err(e) => {
                    eprintln!("warning: checkpoint {e:#}; trying an older one");
                    break;
                }
            }
        }
        if read.is_empty() || read.len() != files.len() {
            continue;
        }
        // Parts are written one per worker thread: a folder some of whose parts are not yet
        // written is skipped for the one before.
        let runs = serde_json::from_str::<serde_json::Value>(&read[0].config_json)
            .ok()
            .and_then(|c| c["schedule"]["runs"].as_u64())
            .and_then(|r| u16::try_from(r).ok());
        if !runs.is_some_and(|r| parts_of(&dir, r).1) {
            continue;
        }
        let first = &read[0];
        let (progress, config_json) = (first.progress, first.config_json.clone());
        let wall_seconds = read.iter().map(|p| p.wall_seconds).fold(0.0, f64::max);
        let mut runs: Vec<RunResult> = read.into_iter().flat_map(|p| p.runs).map(|r| r.result).collect();
        runs.sort_by_key(|r| r.run);
        return Ok(Some(Progress { folder: dir, progress, runs, wall_seconds, config_json }));
    }
    Ok(None)
}

/// The folder name of group `k` (from 1) of `of` groups of a launch in groups: `1-of-2`.
pub(crate) fn group_folder(k: usize, of: usize) -> String {
    format!("{k}-of-{of}")
}

/// The group number and count of a [`group_folder`] name.
pub(crate) fn parse_group_folder(name: &str) -> Option<(usize, usize)> {
    let (k, of) = name.split_once("-of-")?;
    Some((k.parse().ok()?, of.parse().ok()?))
}

/// The group folders of a launch in groups (`scq launch --groups`) in `out`, in group order, if
/// `out` holds such a launch (one split: the newest folder's count).
fn launch_groups(out: &Path) -> Option<Vec<PathBuf>> {
    let mut found: Vec<(usize, usize, PathBuf, std::time::SystemTime)> = std::fs::read_dir(out.join("groups"))
        .ok()?
        .flatten()
        .filter_map(|e| {
            let (k, of) = parse_group_folder(&e.file_name().to_string_lossy())?;
            let modified = e.metadata().and_then(|m| m.modified()).ok()?;
            Some((of, k, e.path(), modified))
        })
        .collect();
    let newest = found.iter().max_by_key(|g| g.3)?.0;
    found.retain(|g| g.0 == newest);
    found.sort_by_key(|g| g.1);
    (found.len() == newest).then(|| found.into_iter().map(|g| g.2).collect())
}

/// The progress of a launch in groups: every group's newest checkpoint, cut to the test points
/// of the group that has come least far (the groups advance alike, but checkpoint apart).
fn groups_progress(groups: &[PathBuf]) -> Result<Option<Progress>> {
    let mut parts = Vec::new();
    for g in groups {
        match progress(g)? {
            Some(p) => parts.push(p),
            None => return Ok(None),
        }
    }
    let Some(least) = parts.iter().min_by_key(|p| p.progress.trained).map(|p| (p.progress, p.folder.clone())) else {
        return Ok(None);
    };
    let wall_seconds = parts.iter().map(|p| p.wall_seconds).fold(0.0, f64::max);
    let mut runs: Vec<RunResult> = parts.into_iter().flat_map(|p| p.runs).collect();
    for r in &mut runs {
        r.points.truncate(least.0.point as usize);
    }
    runs.sort_by_key(|r| r.run);
    Ok(Some(Progress { folder: least.1, progress: least.0, runs, wall_seconds, config_json: String::new() }))
}

/// Checkpoint folders of `out` (of `train` or of `launch`), newest first.
pub fn checkpoints(out: &Path) -> Vec<PathBuf> {
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(folder(out))
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            p.is_dir() && p.file_name().is_some_and(|n| n.to_string_lossy().bytes().all(|b| b.is_ascii_digit()))
        })
        .collect();
    dirs.sort();
    dirs.reverse();
    dirs
}

fn prune(out: &Path, runs: u16) {
    let mut complete = 0;
    for dir in checkpoints(out) {
        if complete >= 2 {
            let _ = std::fs::remove_dir_all(&dir);
        } else if parts_of(&dir, runs).1 {
            complete += 1;
        } else if complete > 0 {
            // Older than a complete one and incomplete: never of use.
            let _ = std::fs::remove_dir_all(&dir);
        }
    }
}

/// The newest complete checkpoint of `out` that reads back whole, as its runs in order; a
/// damaged one is reported on stderr and the one before it is tried.
pub fn load_newest(
    out: &Path,
    config_json: &str,
    runs: u16,
) -> Result<Option<(ScheduleProgress, Vec<RunCheckpoint>, f64)>> {
    let mut refusals = Vec::new();
    for dir in checkpoints(out) {
        let (files, complete) = parts_of(&dir, runs);
        if !complete {
            continue;
        }
        match load_dir(&files, config_json) {
            Ok(c) => return Ok(Some(c)),
            Err(e) => {
                let e = format!("{}: {e:#}", dir.display());
                eprintln!("warning: checkpoint {e}; trying an older one");
                refusals.push(e);
            }
        }
    }
    if refusals.is_empty() {
        Ok(None)
    } else {
        bail!("no usable checkpoint in {}: {}", folder(out).display(), refusals.join("; "))
    }
}

fn load_dir(files: &[PathBuf], config_json: &str) -> Result<(ScheduleProgress, Vec<RunCheckpoint>, f64)> {
    let mut progress = None;
    let mut runs = Vec::new();
    let mut wall: f64 = 0.0;
    for f in files {
        let bytes = std::fs::read(f).with_context(|| format!("cannot read {}", f.display()))?;
        let part = PartCheckpoint::from_bytes(&bytes, config_json).with_context(|| f.display().to_string())?;
        if *progress.get_or_insert(part.progress) != part.progress {
            bail!("{} is at another point of the schedule than its sibling parts", f.display());
        }
        wall = wall.max(part.wall_seconds);
        runs.extend(part.runs);
    }
    runs.sort_by_key(|r| r.result.run);
    let progress = progress.ok_or_else(|| anyhow!("an empty checkpoint"))?;
    Ok((progress, runs, wall))
}

/// Restores runs `first_run..` of `ip` (a fresh part) from `runs` (all runs, in order).
pub fn restore_part(
    ip: &mut InProcess,
    progress: ScheduleProgress,
    runs: &[RunCheckpoint],
    first_run: u16,
) -> Result<()> {
    let n = ip.schedule.results().len();
    let mine =
        runs.get(first_run as usize..first_run as usize + n).ok_or_else(|| anyhow!("the checkpoint lacks runs"))?;
    for (r, run) in mine.iter().enumerate() {
        if run.agents.len() != ip.agents.len() {
            bail!(
                "run {}: the checkpoint has {} agents, the experiment {}",
                run.result.run,
                run.agents.len(),
                ip.agents.len()
            );
        }
        for (a, snapshot) in ip.agents.iter_mut().zip(&run.agents) {
            a.restore_run(r, snapshot.clone()).map_err(|e| anyhow!("run {}: {e}", run.result.run))?;
        }
        if let Some(w) = &run.world {
            ip.env.restore_run_world(r as u16, w.clone())?;
        }
    }
    ip.schedule.restore(progress, mine.iter().map(|r| r.result.clone()).collect()).map_err(|e| anyhow!(e))?;
    Ok(())
}
