//! `scq play`: records greedy episodes of a policy with the real engine (agents deciding by
//! messages, the env-server stepping its world) and turns them into [`viz::Episode`]s.
//!
//! The env-server records what its test lanes did ([`env_server::EnvServer::record_tests`]);
//! the coordination edges of each state are the member sets of every agent's rules whose state
//! context holds there, worked out from the same compiled rules the agents use.

use anyhow::{anyhow, bail, Context, Result};
use coordinator::policy::PolicyFile;
use coordinator::schedule::ScheduleConfig;
use env_server::{EpisodeRecord, PredatorPrey, WorldSnapshot};
use rand::SeedableRng;
use viz::{Episode, Frame};
use world::{DerivedFeatures, Pos, StartConfig};

use crate::config::ExperimentConfig;
use crate::experiment::{self, InProcess};

/// Where the episodes start.
#[derive(Clone, Debug, PartialEq)]
pub enum Starts {
    /// This start for every episode (the prey's moves differ with the episode).
    Fixed(StartConfig),
    /// Random starts drawn from this seed.
    Random(u64),
}

/// What `scq play` records.
#[derive(Clone, Debug)]
pub struct PlayOptions {
    /// Where the episodes start.
    pub starts: Starts,
    /// Seed of the prey's moves.
    pub seed: u64,
    /// Number of episodes.
    pub episodes: u32,
    /// Step cap of an episode.
    pub max_steps: u32,
}

/// A start written as `prey_x,prey_y,pred0_x,pred0_y,…` for the world of `cfg`.
pub fn parse_start(text: &str, cfg: &ExperimentConfig) -> Result<StartConfig> {
    let csv = format!("{}\n{text}\n", env_server::starts_header(cfg.world.prey as usize, cfg.world.predators as usize));
    let starts = env_server::parse_starts(&csv, "--start", &cfg.world).map_err(|e| anyhow!("{e}"))?;
    starts.into_iter().next().ok_or_else(|| anyhow!("--start: no start given"))
}

/// Loads `policy`'s values into run 0 of `ip`'s agents, after checking that they fit the
/// rules rebuilt from the policy's configuration.
pub fn load_policy(ip: &mut InProcess, policy: &PolicyFile) -> Result<()> {
    let rules: Vec<usize> = (0..ip.agents.len()).map(|i| ip.compiled.get(i).map_or(0, |c| c.len())).collect();
    policy.check_fits(&rules).map_err(|e| anyhow!("the policy does not fit the rules of its configuration: {e}"))?;
    for (i, (agent, table)) in ip.agents.iter_mut().zip(&policy.tables).enumerate() {
        if table.is_empty() {
            continue;
        }
        let compiled = ip.compiled[i].from_definition_order(table);
        agent.set_table(0, compiled).map_err(|e| anyhow!("the policy does not fit agent {i}'s rules: {e}"))?;
    }
    Ok(())
}

/// Runs the greedy policy of `cfg` (with `policy`'s values, or the rules' initial values
/// without one) for the episodes of `opts`, and returns them titled `title`.
pub fn record(
    cfg: &ExperimentConfig,
    policy: Option<&PolicyFile>,
    title: &str,
    opts: &PlayOptions,
) -> Result<Vec<Episode>> {
    if opts.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    let mut cfg = cfg.clone();
    cfg.seed = opts.seed;
    let (starts, repeats) = match &opts.starts {
        Starts::Fixed(s) => (vec![*s], opts.episodes),
        Starts::Random(seed) => (env_server::random_starts(&cfg.world, opts.episodes as usize, *seed), 1),
    };
    let schedule = ScheduleConfig {
        runs: 1,
        episodes: 0,
        test_repeats: repeats,
        test_max_steps: opts.max_steps,
        ..ScheduleConfig::default()
    };
    schedule.validate("", cfg.world.predators as usize)?;
    schedule.check_test_lanes("--episodes: ", starts.len())?;
    let mut ip = InProcess::new(&cfg, schedule, starts)?;
    if let Some(p) = policy {
        load_policy(&mut ip, p)?;
    }
    ip.env.record_tests();
    ip.run(|_| {})?;
    let records = ip.env.take_records();
    let outcome = ip.schedule.results().first().and_then(|r| r.points.first()).map(|p| p.episodes);
    if outcome != Some(records.len() as u32) {
        bail!("recorded {} episodes but the test phase ran {outcome:?}", records.len());
    }
    records.iter().map(|r| episode(&cfg, &ip, r, title)).collect()
}

/// Turns one recorded test lane into an [`Episode`] with the coordination edges of every
/// state in which the predators acted.
fn episode(cfg: &ExperimentConfig, ip: &InProcess, rec: &EpisodeRecord, title: &str) -> Result<Episode> {
    let n = cfg.world.predators as usize;
    let grid = cfg.world.grid();
    let view = cfg.world.view();
    let radius = cfg.rules.coordination_radius;
    let edges = |prey: &[Pos], predators: &[Pos]| -> Result<Vec<(u8, u8)>> {
        let snapshot = WorldSnapshot {
            prey: prey.to_vec(),
            predators: predators.to_vec(),
            rng: rand_chacha::ChaCha8Rng::seed_from_u64(0),
        };
        let world = PredatorPrey::from_snapshot(&cfg.world, snapshot).context("a recorded state")?;
        let mut pairs = Vec::new();
        for (i, rules) in ip.compiled.iter().enumerate().take(n) {
            let features = world.observe(i).features_for(&view, DerivedFeatures::all(radius));
            for members in rules.active_member_sets(&features) {
                for (a, &x) in members.iter().enumerate() {
                    pairs.extend(members[a + 1..].iter().map(|&y| (x, y)));
                }
            }
        }
        pairs.sort_unstable();
        pairs.dedup();
        Ok(pairs)
    };
    let mut frames = Vec::with_capacity(rec.steps.len() + 1);
    let start_predators = rec.start.predators[..n].to_vec();
    frames.push(Frame {
        step: 0,
        prey: rec.start.prey[..cfg.world.prey as usize].to_vec(),
        predators: start_predators,
        actions: None,
        rewards: None,
        edges: Vec::new(),
        captured: false,
        penalised: false,
    });
    for (k, s) in rec.steps.iter().enumerate() {
        frames[k].actions = Some(s.actions.clone());
        frames.push(Frame {
            step: k as u32 + 1,
            prey: s.prey.clone(),
            predators: s.predators.clone(),
            actions: None,
            rewards: Some(s.rewards.clone()),
            edges: Vec::new(),
            captured: s.captured,
            penalised: s.penalised,
        });
    }
    for f in frames.iter_mut().filter(|f| f.actions.is_some()) {
        f.edges = edges(&f.prey, &f.predators)?;
    }
    let ep = Episode { title: title.to_string(), width: grid.width, height: grid.height, frames };
    ep.validate().map_err(|e| anyhow!("{e}"))?;
    Ok(ep)
}

/// The configuration and values a `scq play` plays: a policy file's, or (without one) the
/// given configuration untrained (the manual policy needs no values).
pub fn source(
    policy: Option<&std::path::Path>,
    cfg: Option<ExperimentConfig>,
) -> Result<(ExperimentConfig, Option<PolicyFile>, String)> {
    match (policy, cfg) {
        (Some(path), _) => {
            let p = PolicyFile::load(path)?;
            let cfg = experiment::policy_config(&p)?;
            let name =
                path.file_name().map_or_else(|| path.display().to_string(), |n| n.to_string_lossy().into_owned());
            let title = format!("{} ({name})", coordinator::results::method_label(&cfg.method));
            Ok((cfg, Some(p), title))
        }
        (None, Some(cfg)) => {
            let label = coordinator::results::method_label(&cfg.method).to_string();
            let title = if cfg.method == "manual" { label } else { format!("{label} (untrained)") };
            Ok((cfg, None, title))
        }
        (None, None) => bail!("give --policy FILE or --method M"),
    }
}
