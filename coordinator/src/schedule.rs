//! The experiment schedule and the paper's test protocol, as a transport-free state machine.
//!
//! Phases alternate: a test point (greedy, no learning: every run's policy on each of the fixed
//! starting configurations, `repeats` times, each episode capped), then `test_interval`
//! training episodes per run, … The first test point is before any training (episode 0), so
//! 500,000 episodes with interval 500 give 1,001 test points. The runs of the experiment are
//! lanes of the same messages: in training one lane per run, in testing one lane per run,
//! start and repeat.

use protocol::{derive_seed, Endpoint, Header, LaneSpec, Message, PhaseDone, PhaseKind, PhaseStart, ProtocolError};
use serde::{Deserialize, Serialize};
use world::{AgentId, StartConfig};

use crate::results::{RunResult, TestPoint};

/// The schedule's parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScheduleConfig {
    /// Independent runs (10).
    pub runs: u16,
    /// Training episodes per run (500,000).
    pub episodes: u64,
    /// Training episodes between test points (500).
    pub test_interval: u64,
    /// How often each starting configuration is run per test point (5).
    pub test_repeats: u32,
    /// Step cap of a test episode (1,000); a capped episode counts as its cap.
    pub test_max_steps: u32,
    /// Step cap of a training episode (0: none, the default). A capped training episode ends
    /// without a terminal transition (its last transition bootstraps from the state it reached)
    /// and is counted in the summary's `capped_training_episodes`. The paper sets no cap, and
    /// any cap changes its protocol's results: independent learners have training episodes of
    /// more than 100,000 steps, and a cap of 1,000 moves their capture time from 62 to 139.
    pub train_max_steps: u32,
    /// Number of last test points averaged for the final number (10).
    pub final_window: usize,
    /// Elimination order (default: the min-degree order of the rules' member sets, computed once
    /// the agents have said what they hold; see [`Schedule::set_default_order`]).
    pub elimination_order: Option<Vec<AgentId>>,
}

impl Default for ScheduleConfig {
    fn default() -> Self {
        ScheduleConfig {
            runs: 10,
            episodes: 500_000,
            test_interval: 500,
            test_repeats: 5,
            test_max_steps: 1_000,
            train_max_steps: 0,
            final_window: 10,
            elimination_order: None,
        }
    }
}

impl ScheduleConfig {
    /// Checks ranges; the error names the key (prefixed by `prefix`).
    pub fn validate(&self, prefix: &str, agents: usize) -> Result<(), world::ConfigError> {
        let err = |k: &str, m: String| Err(world::ConfigError::new(format!("{prefix}{k}"), m));
        if self.runs == 0 || self.runs > 1000 {
            return err("runs", format!("{} is not in 1..=1000", self.runs));
        }
        if self.test_interval == 0 || self.test_interval > u32::MAX as u64 {
            return err("test_interval", format!("{} is not in 1..={}", self.test_interval, u32::MAX));
        }
        if self.test_repeats == 0 {
            return err("test_repeats", "must be at least 1".into());
        }
        if self.test_max_steps == 0 {
            return err("test_max_steps", "must be at least 1".into());
        }
        if self.final_window == 0 {
            return err("final_window", "must be at least 1".into());
        }
        if let Some(order) = &self.elimination_order {
            let mut sorted = order.clone();
            sorted.sort();
            if sorted != (0..agents as AgentId).collect::<Vec<_>>() {
                return err("elimination_order", format!("{order:?} is not a permutation of 0..{agents}"));
            }
        }
        Ok(())
    }
}

/// The most lanes a phase of several stages takes on (see [`Schedule::set_stages_per_phase`]);
/// a phase of one stage may have more. Each lane is a world and a record per agent.
pub const MAX_PHASE_LANES: usize = 50_000;

/// The most lanes a test phase may have (runs × starting configurations × repeats): each is
/// a world and a record per agent in every message of the phase. The paper's protocol has
/// 10 × 100 × 5 = 5,000.
pub const MAX_TEST_LANES: u64 = 1_000_000;

impl ScheduleConfig {
    /// Checks that a test phase over `starts` starting configurations stays within
    /// [`MAX_TEST_LANES`]; the error names the keys (prefixed by `prefix`).
    pub fn check_test_lanes(&self, prefix: &str, starts: usize) -> Result<(), world::ConfigError> {
        let lanes = self.runs as u64 * starts as u64 * self.test_repeats as u64;
        if lanes > MAX_TEST_LANES {
            return Err(world::ConfigError::new(
                format!("{prefix}test_repeats"),
                format!(
                    "{} runs × {starts} starting configurations × {} repeats = {lanes} test lanes, more \
                     than the {MAX_TEST_LANES} a test phase may hold; use fewer starts, repeats or runs \
                     (several experiments with other seeds give the same statistics)",
                    self.runs, self.test_repeats
                ),
            ));
        }
        Ok(())
    }
}

/// An elimination order by the min-degree heuristic on the graph of the agents' member sets
/// (`scopes[k]`: those of agent k's rules)
/// (two agents are adjacent when some rule involves both): repeatedly the agent with the
/// fewest remaining neighbours (the lowest of equals), whose neighbours then become adjacent
/// to each other. Agents that coordinate with everyone (the paper's rule sets, where every
/// pair coordinates) or with no one keep the order 0, 1, …, n−1; on a star, the leaves go
/// first and the tables stay over one agent instead of all leaves.
pub fn min_degree_order(scopes: &[Vec<Vec<AgentId>>]) -> Vec<AgentId> {
    let n = scopes.len();
    let mut adjacent = vec![0u32; n];
    for s in scopes.iter().flatten() {
        let m = s.iter().fold(0u32, |m, &a| m | 1 << a);
        for &a in s {
            adjacent[a as usize] |= m & !(1 << a);
        }
    }
    let mut left = if n >= 32 { u32::MAX } else { (1u32 << n) - 1 };
    let mut order = Vec::with_capacity(n);
    while left != 0 {
        let next = (0..n)
            .filter(|&a| left & (1 << a) != 0)
            .min_by_key(|&a| ((adjacent[a] & left).count_ones(), a))
            .unwrap_or(0);
        let neighbours = adjacent[next] & left & !(1 << next);
        for (a, adj) in adjacent.iter_mut().enumerate() {
            if neighbours & (1 << a) != 0 {
                *adj |= neighbours & !(1 << a);
            }
        }
        left &= !(1 << next);
        order.push(next as AgentId);
    }
    order
}

/// Where a schedule stands between two phases.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ScheduleProgress {
    /// The next phase's id.
    pub phase: u32,
    /// Training episodes done per run.
    pub trained: u64,
    /// Test points done.
    pub point: u64,
    /// Whether the next phase is a test point.
    pub test_due: bool,
}

/// What the schedule is waiting for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ScheduleState {
    /// Ready to start the next phase.
    Ready,
    /// A phase is running.
    Running,
    /// All phases are done.
    Finished,
}

/// The coordinator's schedule.
pub struct Schedule {
    run_id: u64,
    seed: u64,
    agents: usize,
    /// Global index of this schedule's run 0 (see [`Schedule::new_part`]).
    first_run: u16,
    cfg: ScheduleConfig,
    starts: Vec<StartConfig>,
    order: Vec<AgentId>,
    phase: u32,
    trained: u64,
    point: u64,
    test_due: bool,
    /// The running phase's stages (empty between phases).
    current: Vec<PhaseKind>,
    /// See [`Schedule::set_stages_per_phase`].
    stages_per_phase: u32,
    checkpoint_every: u64,
    env_done: Option<PhaseDone>,
    agents_done: Vec<bool>,
    state: ScheduleState,
    results: Vec<RunResult>,
}

impl Schedule {
    /// The elimination order to use unless the configuration names one (the coordinator
    /// computes it from the agents' member sets before the first phase).
    pub fn set_default_order(&mut self, order: Vec<AgentId>) {
        if self.cfg.elimination_order.is_none() && order.len() == self.agents {
            self.order = order;
        }
    }

    /// The elimination order of the phases.
    pub fn order(&self) -> &[AgentId] {
        &self.order
    }

    /// A schedule for `agents` agents testing on `starts`.
    pub fn new(run_id: u64, seed: u64, agents: usize, cfg: ScheduleConfig, starts: Vec<StartConfig>) -> Self {
        Self::new_part(run_id, seed, agents, cfg, starts, 0)
    }

    /// The schedule of one part of a larger experiment: its `cfg.runs` runs are the runs
    /// `first_run..first_run + cfg.runs` of the whole, with the seeds, test starts and results
    /// those runs have there, so that parts run on separate threads give the whole's bits.
    pub fn new_part(
        run_id: u64,
        seed: u64,
        agents: usize,
        cfg: ScheduleConfig,
        starts: Vec<StartConfig>,
        first_run: u16,
    ) -> Self {
        let order = cfg.elimination_order.clone().unwrap_or_else(|| (0..agents as AgentId).collect());
        let results = (0..cfg.runs)
            .map(|r| RunResult {
                run: (first_run + r) as u32,
                seed: derive_seed(seed, 0x5EED, (first_run + r) as u64),
                points: vec![],
                training_steps: 0,
                capped_training_episodes: 0,
            })
            .collect();
        Schedule {
            run_id,
            seed,
            agents,
            first_run,
            cfg,
            starts,
            order,
            phase: 0,
            trained: 0,
            point: 0,
            test_due: true,
            current: Vec::new(),
            stages_per_phase: 1,
            checkpoint_every: 0,
            env_done: None,
            agents_done: vec![false; agents],
            state: ScheduleState::Ready,
            results,
        }
    }

    /// Whether a checkpoint is due now, after a phase that began with `trained_before` training
    /// episodes done, when checkpointing every `every` episodes (0: never): after a training
    /// phase that reaches a multiple of `every`, unless training is over. `scq train` and the
    /// coordinator of `scq launch` checkpoint at these same boundaries.
    pub fn checkpoint_due(&self, every: u64, trained_before: u64) -> bool {
        every > 0
            && self.trained != trained_before
            && self.trained.is_multiple_of(every)
            && self.trained < self.cfg.episodes
    }

    /// Where the schedule stands between phases, for a checkpoint.
    pub fn progress(&self) -> ScheduleProgress {
        ScheduleProgress { phase: self.phase, trained: self.trained, point: self.point, test_due: self.test_due }
    }

    /// Continues from a checkpoint: its position and the results its runs had then (one per
    /// run of this schedule, in order). Only before the first phase.
    pub fn restore(&mut self, progress: ScheduleProgress, results: Vec<RunResult>) -> Result<(), String> {
        if self.phase != 0 || !self.current.is_empty() {
            return Err("a schedule is restored before it starts".into());
        }
        if results.len() != self.results.len()
            || results.iter().zip(&self.results).any(|(a, b)| a.run != b.run || a.seed != b.seed)
        {
            return Err(format!(
                "the checkpoint's runs {:?} are not this schedule's {:?}",
                results.iter().map(|r| r.run).collect::<Vec<_>>(),
                self.results.iter().map(|r| r.run).collect::<Vec<_>>()
            ));
        }
        if progress.trained > self.cfg.episodes || results.iter().any(|r| r.points.len() as u64 != progress.point) {
            return Err("the checkpoint's position does not fit its results or this schedule".into());
        }
        self.phase = progress.phase;
        self.trained = progress.trained;
        self.point = progress.point;
        self.test_due = progress.test_due;
        self.results = results;
        self.state = if !self.test_due && self.trained >= self.cfg.episodes && self.point > 0 {
            ScheduleState::Finished
        } else {
            ScheduleState::Ready
        };
        Ok(())
    }

    /// The state.
    pub fn state(&self) -> ScheduleState {
        self.state
    }

    /// Training episodes done per run so far.
    pub fn trained(&self) -> u64 {
        self.trained
    }

    /// Number of test points the whole schedule has.
    pub fn total_points(&self) -> u64 {
        self.cfg.episodes.div_ceil(self.cfg.test_interval) + 1
    }

    /// Results so far.
    pub fn results(&self) -> &[RunResult] {
        &self.results
    }

    /// The configuration.
    pub fn config(&self) -> &ScheduleConfig {
        &self.cfg
    }

    /// Lets a phase hold up to `stages` stages (test points and training between them, see
    /// [`PhaseStart`]) instead of one, within [`MAX_PHASE_LANES`] lanes, ending where a
    /// checkpoint every `checkpoint_every` training episodes (0: none) is due. Every run then
    /// goes through a phase's stages at its own pace: as processes, a step's round costs about
    /// the same whatever lanes it carries, and one stage a phase waits at every stage for the
    /// slowest run. The results are the same for any number of stages.
    pub fn set_stages_per_phase(&mut self, stages: u32, checkpoint_every: u64) {
        self.stages_per_phase = stages.max(1);
        self.checkpoint_every = checkpoint_every;
    }

    /// Test points and training episodes per run done once the running phase's first
    /// `stages_done` stages are (between phases: those done).
    pub fn progress_within_phase(&self, stages_done: u32) -> (u64, u64) {
        let (mut points, mut trained) = (self.point, self.trained);
        for kind in self.current.iter().take(stages_done as usize) {
            match kind {
                PhaseKind::Test { .. } => points += 1,
                PhaseKind::Train { episodes, .. } => trained += *episodes as u64,
            }
        }
        (points, trained)
    }

    /// The next phase to start, or `None` when finished (or while a phase runs).
    pub fn next_phase(&mut self) -> Option<PhaseStart> {
        if self.state != ScheduleState::Ready {
            return None;
        }
        // A test point comes before training starts and after every training stage.
        let (mut test_due, mut trained, mut point) = (self.test_due, self.trained, self.point);
        let mut stages = Vec::new();
        let mut lanes: Vec<LaneSpec> = Vec::new();
        let per_run = self.starts.len() * self.cfg.test_repeats as usize;
        let test_lanes = per_run * self.cfg.runs as usize;
        while (stages.len() as u32) < self.stages_per_phase {
            let stage = stages.len() as u16;
            if test_due {
                if !stages.is_empty() && lanes.len() + test_lanes > MAX_PHASE_LANES {
                    break;
                }
                stages.push(PhaseKind::Test { max_steps: self.cfg.test_max_steps });
                lanes.reserve(test_lanes);
                for run in 0..self.cfg.runs {
                    for (s, start) in self.starts.iter().enumerate() {
                        for rep in 0..self.cfg.test_repeats {
                            let idx = (s * self.cfg.test_repeats as usize + rep as usize) as u64;
                            let seed = derive_seed(
                                self.seed ^ derive_seed((self.first_run + run) as u64, point, 0x7E57),
                                idx,
                                0x7E57,
                            );
                            lanes.push(LaneSpec { run, stage, start: Some(*start), seed });
                        }
                    }
                }
                point += 1;
                test_due = false;
                if trained >= self.cfg.episodes {
                    break;
                }
            } else if trained < self.cfg.episodes {
                let episodes = (self.cfg.episodes - trained).min(self.cfg.test_interval) as u32;
                stages.push(PhaseKind::Train { episodes, max_steps: self.cfg.train_max_steps });
                lanes.extend((0..self.cfg.runs).map(|run| LaneSpec { run, stage, start: None, seed: 0 }));
                trained += episodes as u64;
                test_due = true;
                let every = self.checkpoint_every;
                if every > 0 && trained.is_multiple_of(every) && trained < self.cfg.episodes {
                    break;
                }
            } else {
                break;
            }
        }
        if stages.is_empty() {
            self.state = ScheduleState::Finished;
            return None;
        }
        self.test_due = test_due;
        self.current = stages.clone();
        self.env_done = None;
        self.agents_done.iter_mut().for_each(|d| *d = false);
        self.state = ScheduleState::Running;
        Some(PhaseStart { header: Header::new(self.run_id, self.phase, 0), stages, order: self.order.clone(), lanes })
    }

    /// Handles a message for the coordinator ([`Message::PhaseDone`], [`Message::AgentDone`]).
    /// Returns true when the running phase has completed.
    pub fn on_message(&mut self, msg: &Message) -> Result<bool, ProtocolError> {
        msg.check(self.run_id)?;
        let from = msg.from();
        let bad = |what: String| ProtocolError::Malformed { from, what };
        if self.state != ScheduleState::Running || msg.header().phase != self.phase {
            return Err(bad(format!(
                "message for phase {} while phase {} is {:?}",
                msg.header().phase,
                self.phase,
                self.state
            )));
        }
        match msg {
            Message::PhaseDone(d) => {
                if self.env_done.replace(d.clone()).is_some() {
                    return Err(bad("phase reported done twice".into()));
                }
            }
            Message::AgentDone(d) => {
                let slot = self
                    .agents_done
                    .get_mut(d.from as usize)
                    .ok_or_else(|| bad(format!("unknown agent {}", d.from)))?;
                if std::mem::replace(slot, true) {
                    return Err(bad("agent reported done twice".into()));
                }
            }
            _ => return Err(bad("the coordinator takes only phase reports".into())),
        }
        if self.env_done.is_none() || self.agents_done.iter().any(|d| !d) {
            return Ok(false);
        }
        let done = self.env_done.take().ok_or_else(|| bad("no phase report".into()))?;
        self.finish_phase(&done).map_err(bad)?;
        Ok(true)
    }

    fn finish_phase(&mut self, done: &PhaseDone) -> Result<(), String> {
        let stages = &self.current;
        if stages.is_empty() {
            return Err("no phase was running".into());
        }
        let per_run = self.starts.len() * self.cfg.test_repeats as usize;
        let runs = self.cfg.runs as usize;
        let expected: usize =
            stages.iter().map(|k| if matches!(k, PhaseKind::Test { .. }) { per_run * runs } else { runs }).sum();
        if done.lanes.len() != expected {
            return Err(format!("the phase reported {} lanes, expected {expected}", done.lanes.len()));
        }
        // Checked whole before anything is counted, so that a bad report changes nothing.
        let mut at = 0;
        for kind in stages {
            match *kind {
                PhaseKind::Test { .. } => at += per_run * runs,
                PhaseKind::Train { episodes, .. } => {
                    if let Some((run, o)) =
                        done.lanes[at..at + runs].iter().enumerate().find(|(_, o)| o.episodes != episodes)
                    {
                        return Err(format!("run {run} trained {} episodes, expected {episodes}", o.episodes));
                    }
                    at += runs;
                }
            }
        }
        let stages = std::mem::take(&mut self.current);
        let mut lanes = &done.lanes[..];
        for kind in &stages {
            match *kind {
                PhaseKind::Test { max_steps } => {
                    let (these, rest) = lanes.split_at(per_run * runs);
                    lanes = rest;
                    for (run, chunk) in these.chunks(per_run.max(1)).enumerate().take(runs) {
                        let total: u64 = chunk.iter().map(|o| o.steps.min(max_steps as u64)).sum();
                        let capped = chunk.iter().map(|o| o.capped).sum();
                        self.results[run].points.push(TestPoint {
                            episode: self.trained,
                            capture_time: total as f64 / per_run as f64,
                            capped,
                            episodes: per_run as u32,
                        });
                    }
                    self.point += 1;
                }
                PhaseKind::Train { episodes, .. } => {
                    let (these, rest) = lanes.split_at(runs);
                    lanes = rest;
                    for (run, o) in these.iter().enumerate() {
                        self.results[run].training_steps += o.steps;
                        self.results[run].capped_training_episodes += u64::from(o.capped);
                    }
                    self.trained += episodes as u64;
                }
            }
            self.phase += 1;
        }
        let final_test = matches!(stages.last(), Some(PhaseKind::Test { .. }));
        self.state = if final_test && self.trained >= self.cfg.episodes {
            ScheduleState::Finished
        } else {
            ScheduleState::Ready
        };
        Ok(())
    }

    /// Number of agents.
    pub fn agents(&self) -> usize {
        self.agents
    }

    /// Where phase starts go.
    pub fn phase_targets(&self) -> Vec<Endpoint> {
        std::iter::once(Endpoint::Env).chain((0..self.agents as AgentId).map(Endpoint::Agent)).collect()
    }
}

#[cfg(test)]
mod tests {
    use protocol::LaneOutcome;

    use super::*;

    #[test]
    fn a_phase_of_several_stages_counts_its_progress_stage_by_stage() {
        let cfg = ScheduleConfig { runs: 2, episodes: 250, test_interval: 100, test_repeats: 1, ..Default::default() };
        let starts = vec![StartConfig::new(&[], &[]); 3];
        let mut s = Schedule::new(1, 2, 2, cfg, starts);
        s.set_stages_per_phase(u32::MAX, 200);
        let p = s.next_phase().expect("a phase");
        // Test, 100, test, 200, then a checkpoint is due.
        assert_eq!(p.stages.len(), 4);
        assert_eq!(p.lanes.len(), 2 * 3 + 2 + 2 * 3 + 2);
        assert!(p.lanes.windows(2).all(|w| w[0].stage <= w[1].stage));
        let at: Vec<(u64, u64)> = (0..=4).map(|k| s.progress_within_phase(k)).collect();
        assert_eq!(at, vec![(0, 0), (1, 0), (1, 100), (2, 100), (2, 200)]);
        assert_eq!(s.progress_within_phase(9), (2, 200), "past the last stage");
        assert!(s.next_phase().is_none(), "one phase at a time");
        // A report whose last training stage is short changes nothing.
        let mut lanes: Vec<LaneOutcome> =
            p.lanes.iter().map(|_| LaneOutcome { episodes: 100, steps: 7, capped: 0 }).collect();
        let last = lanes.len() - 1;
        lanes[last].episodes = 99;
        let done = PhaseDone { header: p.header, lanes, train_rounds: 0, train_steps: 0 };
        let err = s.finish_phase(&done).expect_err("a short training stage");
        assert!(err.contains("run 1 trained 99 episodes, expected 100"), "{err}");
        assert!(s.results().iter().all(|r| r.points.is_empty() && r.training_steps == 0));
        assert_eq!((s.trained(), s.progress().point), (0, 0));
        assert_eq!(s.progress_within_phase(4), (2, 200), "the phase is still running");
    }

    #[test]
    fn min_degree_keeps_the_paper_order_and_puts_the_leaves_of_a_star_first() {
        let all_pairs = |n: u8| -> Vec<Vec<Vec<AgentId>>> {
            (0..n).map(|i| std::iter::once(vec![i]).chain((i + 1..n).map(|j| vec![i, j])).collect()).collect()
        };
        assert_eq!(min_degree_order(&all_pairs(4)), vec![0, 1, 2, 3]);
        let independent: Vec<Vec<Vec<AgentId>>> = (0..3).map(|i| vec![vec![i]]).collect();
        assert_eq!(min_degree_order(&independent), vec![0, 1, 2]);
        assert_eq!(min_degree_order(&[vec![vec![0, 1, 2]], vec![], vec![]]), vec![0, 1, 2]);
        // Agent 0 coordinates with each of 1, 2, 3: eliminating 0 first would leave a table
        // over all three; leaves first leave tables over one agent (with one leaf left, it and
        // the centre tie).
        let star = vec![vec![vec![0], vec![0, 1], vec![0, 2], vec![0, 3]], vec![vec![1]], vec![], vec![]];
        assert_eq!(min_degree_order(&star), vec![1, 2, 0, 3]);
        // A chain 3 - 1 - 0 - 2: an end first, then along it.
        let chain = vec![vec![vec![0, 1], vec![0, 2]], vec![vec![1, 3]], vec![], vec![]];
        assert_eq!(min_degree_order(&chain), vec![2, 0, 1, 3]);
    }
}
