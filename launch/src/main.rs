//! `scq`: Sparse Cooperative Q-learning (Kok & Vlassis 2004) for predators and prey.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand};
use coordinator::policy::PolicyFile;
use launch::config::{parse_override, ExperimentConfig};
use launch::experiment;

/// Sparse Cooperative Q-learning: multiagent Q-learning with value rules and variable
/// elimination, on the paper's predator-prey world.
///
/// Start with `scq launch --runs 2 --episodes 50000 --out results/launch` (every agent its own
/// process, about 40 s) or `scq train` with the same flags (one process), then
/// `scq reproduce --runs 10 --episodes 500000 --out results/paper` for the paper's Table 1 and
/// Fig. 5.
#[derive(Parser)]
#[command(name = "scq", version, about, long_about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Train one method (all runs in this process) and write summary.json, curve.csv,
    /// curve.svg and policy-<run>.bin into --out.
    Train(TrainArgs),
    /// Like train, but as separate processes over iceoryx2 shared memory: one env-server, one
    /// agent per predator, one coordinator; logs in --out/logs. Same results as train.
    Launch(TrainArgs),
    /// Train every method and write table.md (the paper's Table 1) and curves.svg (Fig. 5).
    Reproduce(ReproduceArgs),
    /// Run a learned policy greedily on starting configurations and print JSON.
    Eval(EvalArgs),
    /// Watch the greedy policy of a policy file (or the manual policy, or an untrained
    /// method) play: animated on a terminal, or written as an animated SVG or GIF.
    Play(PlayArgs),
    /// Write DIR/report.html: one self-contained page for the output of train, launch or
    /// reproduce (configuration, Table 1, curves, finals, one animated episode per method,
    /// the processes of a launch).
    Report {
        /// The output folder.
        dir: PathBuf,
        #[command(flatten)]
        plot: PlotArgs,
        /// Leave out the animated episodes (they are recorded by running each policy once).
        #[arg(long)]
        no_episodes: bool,
    },
    /// Redraw the learning-curve figure of an output folder (curves.svg or curve.svg).
    Plot {
        /// The output folder.
        dir: PathBuf,
        #[command(flatten)]
        plot: PlotArgs,
    },
    /// Build every agent's rules for the experiment (without training) and print how many each
    /// holds, over how many member sets, and in all.
    Rules(TrainArgs),
    /// How far a running or interrupted `train` or `launch` has come, from the newest
    /// complete checkpoint in its output folder: training episodes, wall time, and the test points so
    /// far (capture time per run and their mean).
    Progress {
        /// The output folder of the run (its --out).
        dir: std::path::PathBuf,
    },
    /// Solve a coordination problem (rules without state) by variable elimination (exact) or
    /// max-plus (approximate, pairwise rules); prints {"actions": [...], "payoff": p}.
    Solve {
        /// Problem file: {"agents": [{"actions": 5}, ...], "rules": [{"actions": [[agent, action], ...], "value": v}]}.
        file: PathBuf,
        /// ve (exact variable elimination) | max-plus (payoff propagation, anytime).
        #[arg(long, default_value = "ve")]
        maximizer: String,
        /// Max-plus iterations.
        #[arg(long, default_value_t = 50)]
        iterations: u32,
    },
    /// Measure single-thread training throughput per method (steps per second); with --ipc,
    /// the cost of the processes' messages.
    Bench(BenchArgs),
    /// A member of the ring of `scq bench --ring`.
    #[command(hide = true)]
    BenchRing {
        /// Run id of the benchmark.
        #[arg(long)]
        run_id: u64,
        /// This member's place in the ring (0 first).
        #[arg(long)]
        index: u8,
        /// Members in the ring (the bench itself apart).
        #[arg(long)]
        members: u8,
        /// The members' `ipc.yield_micros`.
        #[arg(long)]
        yield_micros: u64,
    },
    /// The echo process of `scq bench --ipc`.
    #[command(hide = true)]
    BenchEcho {
        /// Run id of the benchmark.
        #[arg(long)]
        run_id: u64,
    },
}

/// Flags shared by train and reproduce; each overrides the experiment file.
#[derive(Args, Clone)]
struct ExperimentArgs {
    /// Experiment file (TOML), e.g. experiments/paper.toml. Without it, the paper's defaults.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Independent runs (schedule.runs).
    #[arg(long)]
    runs: Option<u16>,
    /// Training episodes per run (schedule.episodes).
    #[arg(long)]
    episodes: Option<u64>,
    /// Seed of everything random (seed).
    #[arg(long)]
    seed: Option<u64>,
    /// Number of predators (world.predators).
    #[arg(long)]
    predators: Option<u8>,
    /// Any other key: --set world.width=12 --set learning.epsilon=0.1 (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE", value_parser = parse_override)]
    set: Vec<(String, String)>,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
    /// Worker threads for in-process training (train, reproduce); train spreads its runs over
    /// them, reproduce its cells (one thread each, side by side, when there are at least as
    /// many cells as threads); the results are the same for any number [default: every core].
    #[arg(long)]
    threads: Option<usize>,
}

impl ExperimentArgs {
    fn load(&self, method: Option<&str>) -> Result<ExperimentConfig> {
        let mut o = self.set.clone();
        if let Some(m) = method {
            o.push(("method".into(), format!("\"{m}\"")));
        }
        if let Some(r) = self.runs {
            o.push(("schedule.runs".into(), r.to_string()));
        }
        if let Some(e) = self.episodes {
            o.push(("schedule.episodes".into(), e.to_string()));
        }
        if let Some(s) = self.seed {
            o.push(("seed".into(), s.to_string()));
        }
        if let Some(p) = self.predators {
            o.push(("world.predators".into(), p.to_string()));
        }
        Ok(ExperimentConfig::load(self.config.as_deref(), &o)?)
    }
}

#[derive(Args)]
struct TrainArgs {
    /// scq | il | mdp | hybrid | dvf | manual (method).
    #[arg(long)]
    method: Option<String>,
    /// Output folder [default: results/train or results/launch].
    #[arg(long)]
    out: Option<PathBuf>,
    /// Continue the interrupted run in DIR from its newest complete checkpoint; give the
    /// interrupted run's options again (a checkpoint of another configuration is refused).
    #[arg(long, value_name = "DIR")]
    resume: Option<PathBuf>,
    /// Training episodes between checkpoints (0: none). Checkpoints are removed once the
    /// outputs are written.
    #[arg(long, value_name = "EPISODES", default_value_t = launch::checkpoint::DEFAULT_EVERY)]
    checkpoint_every: u64,
    /// launch: after a process crashes, resume from the newest checkpoint up to N times.
    #[arg(long, value_name = "N", default_value_t = 0)]
    restart_on_crash: u32,
    /// launch: split the runs into N groups of processes (each its own env-server, agents and
    /// coordinator) that run side by side, at most one per run; the results are the same bits
    /// for any N. A resume takes the N of the interrupted launch.
    #[arg(long, value_name = "N", default_value_t = 1)]
    groups: usize,
    #[command(flatten)]
    exp: ExperimentArgs,
}

impl TrainArgs {
    /// The output folder: `--resume DIR`, or `--out`, or `default`.
    fn out(&self, default: &str) -> Result<PathBuf> {
        match (&self.resume, &self.out) {
            (Some(r), Some(o)) if r != o => {
                anyhow::bail!(
                    "--resume {} and --out {} name two folders; --resume is the output folder",
                    r.display(),
                    o.display()
                )
            }
            (Some(r), _) => Ok(r.clone()),
            (None, Some(o)) => Ok(o.clone()),
            (None, None) => Ok(PathBuf::from(default)),
        }
    }
}

#[derive(Args)]
struct ReproduceArgs {
    /// Output folder (one subfolder per method, plus table.md and curves.svg).
    #[arg(long, default_value = "results/reproduce")]
    out: PathBuf,
    /// Methods to run, comma-separated [default: il,manual,scq,scq-everywhere,mdp,hybrid,dvf;
    /// with --ablations il,manual,scq,mdp,hybrid].
    #[arg(long, value_delimiter = ',')]
    methods: Option<Vec<String>>,
    /// Run every method as separate processes over iceoryx2 (as `scq launch`).
    #[arg(long)]
    launch: bool,
    /// The ablation grid instead: the default and one change per ambiguous reading of the paper
    /// (capture support, exploration, ties, individual rules, penalty replacement, penalty ends
    /// the episode, move order), every method each; writes ablations.md and ablations.svg.
    /// Reuses finished cells (as --reuse).
    #[arg(long)]
    ablations: bool,
    /// With --ablations: only these readings (comma-separated keys; the default row always).
    #[arg(long, value_delimiter = ',', requires = "ablations")]
    readings: Option<Vec<String>>,
    /// Reuse method folders whose summary.json has the same configuration instead of training
    /// them again (an interrupted reproduction continues where it stopped).
    #[arg(long)]
    reuse: bool,
    #[command(flatten)]
    exp: ExperimentArgs,
}

#[derive(Args)]
struct EvalArgs {
    /// A policy file written by train (policy-<run>.bin).
    #[arg(long)]
    policy: PathBuf,
    /// Starting configurations (CSV: prey_x,prey_y,pred0_x,pred0_y,pred1_x,pred1_y).
    #[arg(long)]
    starts: PathBuf,
    /// Episodes per starting configuration.
    #[arg(long, default_value_t = 5)]
    repeats: u32,
    /// Seed of the prey's moves.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Step cap of an episode.
    #[arg(long, default_value_t = 1000)]
    max_steps: u32,
}

/// How learning curves are drawn.
#[derive(Args)]
struct PlotArgs {
    /// Moving mean over K test points.
    #[arg(long, value_name = "K", default_value_t = 0)]
    smooth: usize,
    /// log | linear | clip=MAX.
    #[arg(long, value_name = "AXIS", default_value = "log")]
    y_axis: coordinator::plot::YAxis,
}

impl PlotArgs {
    fn options(&self) -> coordinator::plot::PlotOptions {
        coordinator::plot::PlotOptions { smooth: self.smooth, y: self.y_axis }
    }
}

#[derive(Args)]
struct PlayArgs {
    /// A policy file written by train or launch (policy-<run>.bin).
    #[arg(long)]
    policy: Option<PathBuf>,
    /// Without --policy: manual (the hand-written policy) or a learning method, untrained.
    #[arg(long, conflicts_with = "policy")]
    method: Option<String>,
    /// Without --policy: number of predators.
    #[arg(long, conflicts_with = "policy")]
    predators: Option<u8>,
    /// Without --policy: an experiment file for the world and the rules.
    #[arg(long, conflicts_with = "policy")]
    config: Option<PathBuf>,
    /// Without --policy: any other key, e.g. --set world.width=14 (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE", value_parser = parse_override, conflicts_with = "policy")]
    set: Vec<(String, String)>,
    /// Start: prey_x,prey_y,pred0_x,pred0_y,… (cells).
    #[arg(long, conflicts_with = "starts")]
    start: Option<String>,
    /// Start: a starts CSV (as written by train), with --row.
    #[arg(long)]
    starts: Option<PathBuf>,
    /// Row of --starts (0 is the first start).
    #[arg(long, default_value_t = 0, requires = "starts")]
    row: usize,
    /// Seed of the prey's moves, and of the starts when none is given.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Episodes to play (each from the same start, or each from a new random one).
    #[arg(long, default_value_t = 1)]
    episodes: u32,
    /// Step cap of an episode.
    #[arg(long, default_value_t = 1000)]
    max_steps: u32,
    /// Frames (steps) per second.
    #[arg(long, default_value_t = 4.0)]
    fps: f64,
    /// Write the episodes instead of showing them: .svg (animated SVG), .gif (animated GIF),
    /// .txt (text frames) or .json (the recorded states); repeatable.
    #[arg(long)]
    out: Vec<PathBuf>,
}

#[derive(Args)]
struct BenchArgs {
    /// Methods to measure.
    #[arg(long, default_value = "scq,mdp,il,hybrid", value_delimiter = ',')]
    methods: Vec<String>,
    /// Training episodes per run for each measurement (20,000; with --scale 20).
    #[arg(long)]
    episodes: Option<u64>,
    /// Runs (lanes) per measurement.
    #[arg(long, default_value_t = 10)]
    runs: u16,
    /// How often each 1-lane measurement and its hand-written loop run, alternating (the table
    /// gives the fastest of each: a shared machine's load varies between measurements).
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u32).range(1..))]
    repeats: u32,
    /// Also time one full paper protocol run of SCQ (500k episodes, 1,001 test points), and the hand-written SCQ loop through the same training episodes (its floor on this machine)
    #[arg(long)]
    full: bool,
    /// Measure the inter-process messages instead: raw round trip, message round trips, and
    /// train against launch for 1, 10 and 100 lanes.
    #[arg(long)]
    ipc: bool,
    /// Measure the floor of a hop with many processes instead: a token passed around a ring
    /// of this many processes (the bench's own included) for each count given, e.g. --ring
    /// 2,4,6,10,18 (a launch of 2, 4, 8 and 16 predators has 4, 6, 10 and 18).
    #[arg(long, value_delimiter = ',', num_args = 1.., conflicts_with_all = ["scale", "ipc"])]
    ring: Option<Vec<usize>>,
    /// Hops per process count (--ring).
    #[arg(long, default_value_t = 200_000)]
    ring_hops: usize,
    /// Microseconds that a waiting ring member yields before it blocks (--ring;
    /// `ipc.yield_micros`, whose default it takes).
    #[arg(long)]
    yield_micros: Option<u64>,
    /// Round trips per measurement (--ipc).
    #[arg(long, default_value_t = 20_000)]
    round_trips: usize,
    /// Measure how SCQ scales with the number of predators instead, with VE and with max-plus
    /// (rules per agent, VE's largest table, steps/s, messages and bytes per step).
    #[arg(long)]
    scale: bool,
    /// Predator counts for --scale.
    #[arg(long, default_value = "2,4,8,16", value_delimiter = ',')]
    predators: Vec<u8>,
    /// Grid side for --scale.
    #[arg(long, default_value_t = 20)]
    size: u16,
    /// A fixed neighbourhood for --scale: instead of one --size, a grid per predator count
    /// with about this many cells per predator (side ⌈√(cells × predators)⌉: with 50, 10×10
    /// for 2 predators and 29×29 for 16), so that the density of predators stays the same.
    #[arg(long, conflicts_with = "size", value_parser = clap::value_parser!(u32).range(1..))]
    cells_per_predator: Option<u32>,
    /// Training step cap for --scale (untrained episodes with many predators run long).
    #[arg(long, default_value_t = 200)]
    max_steps: u32,
    /// Partial observation for --scale (world.view_radius; absent: full observation).
    #[arg(long)]
    view_radius: Option<u32>,
    /// Several prey for --scale: one prey per this many predators (4: 4 prey for 16
    /// predators); 0: one prey at every size.
    #[arg(long, default_value_t = 0)]
    predators_per_prey: u8,
    /// How SCQ's pair rules name the partner for --scale (rules.partners): id (every pair its
    /// own values) or place (one set of values per owner, shared by its partners).
    #[arg(long, default_value = "id", value_parser = ["id", "place"])]
    partners: String,
    /// With --scale: also run every row as processes (`scq launch`) and report its speed
    /// against one process.
    #[arg(long)]
    launched: bool,
    /// With --scale: also train SCQ (VE and max-plus), independent learners and the manual
    /// policy for this many episodes at every predator count, and draw their learning curves
    /// (next to --out, as .svg).
    #[arg(long)]
    curves: Option<u64>,
    /// Where --scale writes its markdown table.
    #[arg(long)]
    out: Option<std::path::PathBuf>,
}

/// The one-line result of `train` and `launch`.
fn print_summary(s: &coordinator::results::Summary, extra: &str, place: &str) {
    println!(
        "{}: capture time {:.2} ± {:.2} over {} runs ({} rules, {:.1} s, {extra}); {place}",
        s.method, s.final_capture_time_mean, s.final_capture_time_sd, s.runs, s.q_values, s.wall_seconds
    );
}

/// `scq play`.
fn play(a: PlayArgs) -> Result<()> {
    use launch::play;
    use std::io::IsTerminal as _;
    let given = match (&a.policy, &a.method) {
        (Some(_), _) => None,
        (None, m) => {
            let mut o = a.set.clone();
            o.push(("method".to_string(), format!("\"{}\"", m.as_deref().unwrap_or("manual"))));
            if let Some(p) = a.predators {
                o.push(("world.predators".into(), p.to_string()));
            }
            Some(ExperimentConfig::load(a.config.as_deref(), &o)?)
        }
    };
    let (cfg, policy, title) = play::source(a.policy.as_deref(), given)?;
    let starts = match (&a.start, &a.starts) {
        (Some(text), _) => play::Starts::Fixed(play::parse_start(text, &cfg)?),
        (None, Some(file)) => {
            let all = env_server::load_starts(file, &cfg.world)?;
            let n = all.len();
            play::Starts::Fixed(
                *all.get(a.row).ok_or_else(|| anyhow::anyhow!("--row {}: {} has {n} starts", a.row, file.display()))?,
            )
        }
        (None, None) => play::Starts::Random(a.seed),
    };
    let opts = play::PlayOptions { starts, seed: a.seed, episodes: a.episodes, max_steps: a.max_steps };
    let episodes = play::record(&cfg, policy.as_ref(), &title, &opts)?;
    if !(a.fps.is_finite() && a.fps > 0.0) {
        anyhow::bail!("--fps {}: must be a positive number", a.fps);
    }
    for path in &a.out {
        let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
        let bytes = match ext.as_str() {
            "svg" => viz::svg::animate(&episodes, viz::svg::Timing { fps: a.fps, hold: 1.5 })?.into_bytes(),
            "gif" => viz::gif::animate(&episodes, a.fps, 1.5)?,
            "txt" => episodes.iter().map(viz::text::all_frames).collect::<Vec<_>>().join("\n").into_bytes(),
            "json" => serde_json::to_vec_pretty(&episodes)?,
            _ => anyhow::bail!("--out {}: write .svg, .gif, .txt or .json", path.display()),
        };
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        }
        std::fs::write(path, &bytes).with_context(|| format!("cannot write {}", path.display()))?;
        println!(
            "{}: {} frames, {} bytes",
            path.display(),
            episodes.iter().map(|e| e.frames.len()).sum::<usize>(),
            bytes.len()
        );
    }
    if a.out.is_empty() {
        if std::io::stdout().is_terminal() && std::io::stdin().is_terminal() {
            viz::terminal::play(&episodes, a.fps)?;
        } else {
            for ep in &episodes {
                println!("{}", viz::text::all_frames(ep));
            }
        }
    }
    for (k, ep) in episodes.iter().enumerate() {
        let end = if ep.captured() { "captured" } else { "not captured (step cap)" };
        eprintln!("episode {}: {} steps, {end}", k + 1, ep.steps());
    }
    Ok(())
}

/// Counts heap allocations, so that processes can report what their steps cost.
#[global_allocator]
static ALLOCATOR: protocol::alloc_count::CountingAllocator = protocol::alloc_count::CountingAllocator;

fn main() {
    if let Err(e) = run() {
        eprintln!("error: {}", launch::error_report(&e));
        std::process::exit(1);
    }
}

fn run() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_env("SCQ_LOG")
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    match cli.command {
        Command::Train(a) => {
            if a.restart_on_crash > 0 {
                anyhow::bail!("--restart-on-crash is for launch; resume a train with --resume");
            }
            if a.groups != 1 {
                anyhow::bail!("--groups is for launch; train spreads its runs over --threads");
            }
            let cfg = a.exp.load(a.method.as_deref())?;
            let dir = a.out("results/train")?;
            let opts = experiment::TrainOptions {
                progress: !a.exp.quiet,
                bars: None,
                threads: a.exp.threads,
                checkpoint_every: a.checkpoint_every,
                resume: a.resume.is_some(),
            };
            let out = experiment::train(&cfg, &dir, &opts)?;
            let s = &out.summary;
            let speed = format!("{:.2} M training steps/s", s.training_steps_per_second / 1e6);
            print_summary(s, &speed, &format!("outputs in {}", dir.display()));
        }
        Command::Launch(a) => {
            if a.exp.threads.is_some() {
                anyhow::bail!("--threads is for train and reproduce; launch runs one process per agent");
            }
            let cfg = a.exp.load(a.method.as_deref())?;
            let dir = a.out("results/launch")?;
            let opts = launch::multiprocess::LaunchOptions {
                progress: !a.exp.quiet,
                checkpoint_every: a.checkpoint_every,
                resume: a.resume.is_some(),
                restart_on_crash: a.restart_on_crash,
                groups: a.groups,
            };
            if a.groups == 0 {
                anyhow::bail!("--groups 0: a launch needs at least one group of processes");
            }
            let out = launch::multiprocess::launch(&cfg, &dir, &opts)?;
            let place = format!("outputs in {}, logs in {}", dir.display(), dir.join("logs").display());
            print_summary(&out.summary, &format!("{} processes", out.processes.len()), &place);
        }
        Command::Reproduce(a) => {
            let base = a.exp.load(None)?;
            let mode = launch::reproduce::RunMode {
                processes: a.launch,
                progress: !a.exp.quiet,
                threads: a.exp.threads,
                reuse: a.reuse || a.ablations,
            };
            let defaults: &[&str] = if a.ablations {
                &launch::reproduce::ABLATION_METHODS
            } else {
                &["il", "manual", "scq", "scq-everywhere", "mdp", "hybrid", "dvf"]
            };
            let methods = a.methods.clone().unwrap_or_else(|| defaults.iter().map(|m| m.to_string()).collect());
            if a.ablations {
                launch::reproduce::ablations(&base, &methods, a.readings.as_deref(), &a.out, &mode)?;
            } else {
                launch::reproduce::reproduce(&base, &methods, &a.out, &mode)?;
            }
        }
        Command::Rules(a) => {
            if a.resume.is_some() || a.restart_on_crash > 0 || a.out.is_some() || a.groups != 1 {
                anyhow::bail!(
                    "scq rules trains nothing: --out, --resume, --restart-on-crash and --groups do not apply"
                );
            }
            let cfg = a.exp.load(a.method.as_deref())?;
            let compiled = experiment::compile_all(&cfg)?;
            // A rule whose partner is named by its place (rules.partners = "place") is one rule
            // with one value that applies once per partner: both counts are shown.
            println!("{:<8} {:>12} {:>12} {:>12}  neighbours", "agent", "rules", "applies as", "member sets");
            for (i, c) in compiled.iter().enumerate() {
                println!(
                    "{:<8} {:>12} {:>12} {:>12}  {:?}",
                    i,
                    c.len(),
                    c.instances,
                    c.member_sets().len(),
                    c.members.iter().filter(|&&m| m as usize != i).collect::<Vec<_>>()
                );
            }
            let total: usize = compiled.iter().map(|c| c.len()).sum();
            let instances: usize = compiled.iter().map(|c| c.instances).sum();
            println!("{:<8} {:>12} {:>12}", "all", total, instances);
        }
        Command::Progress { dir } => {
            let Some(p) = launch::checkpoint::progress(&dir)? else {
                anyhow::bail!(
                    "{} has no checkpoint (nothing is running there, it has finished, or it checkpoints with \
                     --checkpoint-every 0)",
                    dir.display()
                );
            };
            println!(
                "{}: {} training episodes a run, {} test points, {:.0} s of wall time",
                p.folder.display(),
                p.progress.trained,
                p.progress.point,
                p.wall_seconds
            );
            let runs = p.runs.len();
            let header: Vec<String> = (0..runs).map(|r| format!("run{r}")).collect();
            println!(
                "{:>10} {} {:>10}",
                "episode",
                header.iter().map(|h| format!("{h:>10}")).collect::<String>(),
                "mean"
            );
            let points = p.runs.iter().map(|r| r.points.len()).min().unwrap_or(0);
            for k in 0..points {
                let times: Vec<f64> = p.runs.iter().map(|r| r.points[k].capture_time).collect();
                println!(
                    "{:>10} {} {:>10.2}",
                    p.runs[0].points[k].episode,
                    times.iter().map(|t| format!("{t:>10.2}")).collect::<String>(),
                    times.iter().sum::<f64>() / runs.max(1) as f64
                );
            }
        }
        Command::Eval(a) => {
            let policy = PolicyFile::load(&a.policy)?;
            let cfg = experiment::policy_config(&policy)?;
            let starts = env_server::load_starts(&a.starts, &cfg.world)?;
            let r = experiment::eval(&policy, starts, a.repeats, a.seed, a.max_steps)?;
            println!("{}", serde_json::to_string_pretty(&r)?);
        }
        Command::Play(a) => play(a)?,
        Command::Report { dir, plot, no_episodes } => {
            let path = launch::report::report(&dir, &plot.options(), !no_episodes)?;
            println!("report: {}", path.display());
        }
        Command::Plot { dir, plot } => {
            let path = launch::report::replot(&dir, &plot.options())?;
            println!("figure: {}", path.display());
        }
        Command::Solve { file, maximizer, iterations } => {
            let text = std::fs::read_to_string(&file).with_context(|| format!("cannot read {}", file.display()))?;
            let mut problem: agent::solve::Problem =
                serde_json::from_str(&text).with_context(|| format!("{} is not a valid problem", file.display()))?;
            if problem.order.is_none() {
                problem.order = min_degree_order(&problem);
            }
            let s = match maximizer.as_str() {
                "ve" => problem.solve(),
                "max-plus" => problem.solve_max_plus(iterations),
                other => anyhow::bail!("--maximizer {other}: not one of ve, max-plus"),
            }
            .map_err(|e| anyhow::anyhow!("{}: {e}", file.display()))?;
            println!("{}", serde_json::to_string(&s)?);
        }
        Command::Bench(a) if a.scale => {
            let scale = launch::bench::Scale {
                predators: a.predators.clone(),
                size: a.size,
                cells_per_predator: a.cells_per_predator,
                view_radius: a.view_radius,
                predators_per_prey: a.predators_per_prey,
                max_steps: a.max_steps,
                launched: a.launched,
                partners: if a.partners == "place" {
                    agent::generators::Partners::Place
                } else {
                    agent::generators::Partners::Id
                },
            };
            launch::bench::bench_scale(&scale, a.episodes.unwrap_or(20), a.curves, a.out.as_deref())?
        }
        Command::Bench(BenchArgs { ring: Some(counts), ring_hops, yield_micros, .. }) => {
            launch::bench::bench_ring(&counts, ring_hops, yield_micros)?;
        }
        Command::Bench(a) if a.ipc => launch::bench::bench_ipc(a.round_trips, a.episodes.unwrap_or(20_000))?,
        Command::Bench(a) => launch::bench::bench(&a.methods, a.episodes.unwrap_or(20_000), a.runs, a.full, a.repeats)?,
        Command::BenchEcho { run_id } => launch::bench::ipc_echo(run_id)?,
        Command::BenchRing { run_id, index, members, yield_micros } => {
            launch::bench::ring_member(run_id, index, members, yield_micros)?
        }
    }
    Ok(())
}

/// `scq solve`'s elimination order for a problem that names none: the coordinator's min-degree
/// heuristic on the problem's rules, as a training run's (two agents are adjacent when a rule
/// involves both). None when the problem is malformed, so that solving reports what is wrong.
fn min_degree_order(problem: &agent::solve::Problem) -> Option<Vec<usize>> {
    let n = problem.agents.len();
    if n == 0 || n > world::MAX_AGENTS {
        return None;
    }
    // One list of member sets is enough: the heuristic reads only which agents share a rule.
    let mut sets = vec![Vec::new(); n];
    for rule in &problem.rules {
        let set: Option<Vec<world::AgentId>> =
            rule.actions.iter().map(|&(a, _)| (a < n).then_some(a as world::AgentId)).collect();
        sets[0].push(set?);
    }
    Some(coordinator::schedule::min_degree_order(&sets).into_iter().map(usize::from).collect())
}
