//! `scq bench`: single-thread training throughput per method, next to hand-written tabular
//! Q-learning baselines measured in the same run (the ratio is what to read: these machines are
//! shared and noisy).

use std::time::Instant;

use anyhow::{anyhow, Result};
use coordinator::schedule::ScheduleConfig;
use env_server::PredatorPrey;
use protocol::PhaseKind;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use world::{Action, Grid, WorldConfig, NUM_ACTIONS};

use crate::config::ExperimentConfig;
use crate::experiment::InProcess;

/// One measurement.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Throughput {
    /// What was measured.
    pub name: String,
    /// Lanes (runs) per message.
    pub lanes: u16,
    /// Training steps (summed over lanes).
    pub steps: u64,
    /// Seconds spent in training phases.
    pub seconds: f64,
    /// Steps per second.
    pub steps_per_second: f64,
    /// Heap allocations per training step after the first training phase (`None` where not
    /// measured, or when the counting allocator is not installed).
    pub allocations_per_step: Option<f64>,
}

/// How this binary was built, printed above every benchmark's figures (figures of different
/// builds are not comparable): `scripts/build-pgo` sets `SCQ_BUILD` when it builds with
/// profile-guided optimisation.
pub fn build_kind() -> &'static str {
    match option_env!("SCQ_BUILD") {
        Some(kind) if !kind.is_empty() => kind,
        _ if cfg!(debug_assertions) => "debug (unoptimised)",
        _ => "release",
    }
}

/// Training throughput of `method` through the agent state machines (in-process driver).
pub fn engine_throughput(method: &str, episodes: u64, runs: u16) -> Result<Throughput> {
    let cfg = ExperimentConfig { method: method.into(), ..ExperimentConfig::default() };
    let schedule = ScheduleConfig {
        runs,
        episodes,
        // A few training phases, so that allocations are counted after the first.
        test_interval: (episodes / 4).max(1),
        test_repeats: 1,
        ..ScheduleConfig::default()
    };
    let starts = env_server::random_starts(&cfg.world, 1, 1);
    let mut ip = InProcess::new(&cfg, schedule, starts)?;
    let mut seconds = 0.0;
    let (mut allocations, mut counted_steps, mut phases) = (0u64, 0u64, 0u32);
    loop {
        let (a0, s0) = (protocol::alloc_count::allocations(), ip.training_steps());
        let t = Instant::now();
        let Some(kind) = ip.run_next_phase()? else { break };
        if matches!(kind, PhaseKind::Train { .. }) {
            seconds += t.elapsed().as_secs_f64();
            phases += 1;
            // The first training phase sizes the buffers.
            if phases > 1 {
                allocations += protocol::alloc_count::allocations() - a0;
                counted_steps += ip.training_steps() - s0;
            }
        }
    }
    let steps = ip.training_steps();
    let counting = protocol::alloc_count::allocations() > 0;
    Ok(Throughput {
        name: method.into(),
        lanes: runs,
        steps,
        seconds,
        steps_per_second: steps as f64 / seconds,
        allocations_per_step: (counting && counted_steps > 0).then(|| allocations as f64 / counted_steps as f64),
    })
}

/// Hand-written tabular Q-learning on the same world, without rules, messages or lanes:
/// `joint` = one table over (state, joint action) (MDP learners), else one table per agent
/// over (state, own action) (independent learners).
pub fn table_baseline(joint: bool, episodes: u64, seed: u64) -> Throughput {
    let world = WorldConfig::default();
    let grid: Grid = world.grid();
    let cells = grid.cells();
    let states = cells * cells;
    let (alpha, gamma, eps) = (0.3, 0.9, 0.2);
    let width = if joint { NUM_ACTIONS * NUM_ACTIONS } else { NUM_ACTIONS };
    let tables = if joint { 1 } else { 2 };
    let mut q = vec![vec![75.0f64; states * width]; tables];
    let mut w = PredatorPrey::new(&world, seed);
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xBA5E);
    let state_of = |w: &PredatorPrey, i: usize| {
        let o = w.observe(i);
        grid.offset_index(o.prey[0]) as usize * cells + grid.offset_index(o.others[1 - i]) as usize
    };
    let argmax = |row: &[f64]| {
        let mut b = 0;
        for (k, v) in row.iter().enumerate() {
            if *v > row[b] {
                b = k;
            }
        }
        b
    };
    let t = Instant::now();
    let mut steps = 0u64;
    for _ in 0..episodes {
        w.reset_random();
        loop {
            let s = [state_of(&w, 0), state_of(&w, 1)];
            let mut acts = [0usize; 2];
            if joint {
                let a = argmax(&q[0][s[0] * width..(s[0] + 1) * width]);
                acts = [a / NUM_ACTIONS, a % NUM_ACTIONS];
                for act in acts.iter_mut() {
                    if rng.random_bool(eps) {
                        *act = rng.random_range(0..NUM_ACTIONS);
                    }
                }
            } else {
                for i in 0..2 {
                    acts[i] = argmax(&q[i][s[i] * width..(s[i] + 1) * width]);
                    if rng.random_bool(eps) {
                        acts[i] = rng.random_range(0..NUM_ACTIONS);
                    }
                }
            }
            let out = w.step(&[Action::ALL[acts[0]], Action::ALL[acts[1]]]);
            steps += 1;
            let s2 = [state_of(&w, 0), state_of(&w, 1)];
            if joint {
                let r = out.rewards[0] + out.rewards[1];
                let next = if out.done {
                    0.0
                } else {
                    q[0][s2[0] * width..(s2[0] + 1) * width].iter().cloned().fold(f64::MIN, f64::max)
                };
                let e = &mut q[0][s[0] * width + acts[0] * NUM_ACTIONS + acts[1]];
                *e += alpha * (r + gamma * next - *e);
            } else {
                for i in 0..2 {
                    let next = if out.done {
                        0.0
                    } else {
                        q[i][s2[i] * width..(s2[i] + 1) * width].iter().cloned().fold(f64::MIN, f64::max)
                    };
                    let e = &mut q[i][s[i] * width + acts[i]];
                    *e += alpha * (out.rewards[i] + gamma * next - *e);
                }
            }
            if out.done {
                break;
            }
        }
    }
    let seconds = t.elapsed().as_secs_f64();
    let name = if joint { "table-mdp (hand-written)" } else { "table-il (hand-written)" };
    Throughput {
        name: name.into(),
        lanes: 1,
        steps,
        seconds,
        steps_per_second: steps as f64 / seconds,
        allocations_per_step: None,
    }
}

/// A hand-written SCQ loop for 2 predators: the same world, the same compiled rules and the
/// same update (Eq. 9 and Eq. 10, one greedy joint action a step serving both the update and
/// the next action) written directly, without messages, lanes or state machines. The greedy
/// joint action comes from summing both agents' conditioned payoff functions into one table
/// over the joint actions. What the engine's SCQ costs above this is the engine.
pub fn scq_baseline(episodes: u64, seed: u64) -> Result<Throughput> {
    use agent::rules::{ConditionScratch, NO_BUCKET};
    use protocol::FactorBatch;
    use world::MAX_AGENTS;
    let cfg = ExperimentConfig { method: "scq".into(), ..ExperimentConfig::default() };
    let compiled = crate::experiment::compile_all(&cfg)?;
    if compiled.len() != 2 {
        return Err(anyhow!("the hand-written SCQ loop is written for 2 predators"));
    }
    let grid = cfg.world.grid();
    let radius = cfg.rules.coordination_radius;
    let (alpha, gamma, eps) = (cfg.learning.alpha, cfg.learning.gamma, cfg.learning.epsilon);
    let mut values: Vec<Vec<f64>> = compiled.iter().map(|c| c.initial.clone()).collect();
    let np: Vec<usize> = compiled.iter().map(|c| c.patterns()).collect();
    let mut buckets: Vec<Vec<u32>> = np.iter().map(|&p| vec![NO_BUCKET; p]).collect();
    let mut next_buckets = buckets.clone();
    let mut batch = FactorBatch::default();
    let mut scratch = ConditionScratch::default();
    let mut w = PredatorPrey::new(&cfg.world, seed);
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5C0);
    let na = NUM_ACTIONS;
    let observe = |w: &PredatorPrey, b: &mut [Vec<u32>]| {
        for (i, c) in compiled.iter().enumerate() {
            c.matching(&w.observe(i).features(grid, radius), &mut b[i]);
        }
    };
    // The greedy joint action in the state of `b`: the conditioned payoffs summed over a 5×5 table.
    let mut greedy = |b: &[Vec<u32>], values: &[Vec<f64>]| -> [u8; MAX_AGENTS] {
        let mut q = [0.0f64; NUM_ACTIONS * NUM_ACTIONS];
        for (i, c) in compiled.iter().enumerate() {
            batch.clear();
            c.condition_into(&b[i], &values[i], &mut batch, &mut scratch);
            for h in &batch.factors {
                let t = &batch.values[h.offset as usize..];
                match h.agents() {
                    [] => q.iter_mut().for_each(|x| *x += t[0]),
                    [a] => {
                        for (k, x) in q.iter_mut().enumerate() {
                            *x += t[if *a == 0 { k / na } else { k % na }];
                        }
                    }
                    _ => q.iter_mut().zip(t).for_each(|(x, v)| *x += v),
                }
            }
        }
        let mut best = 0;
        for k in 1..q.len() {
            if q[k] > q[best] {
                best = k;
            }
        }
        let mut joint = [0u8; MAX_AGENTS];
        joint[0] = (best / na) as u8;
        joint[1] = (best % na) as u8;
        joint
    };
    // Eq. 9: every agent's Q_i in the state of `b` and joint action `joint`.
    let q_of = |b: &[Vec<u32>], values: &[Vec<f64>], joint: &[u8]| -> [f64; 2] {
        let mut q = [0.0; 2];
        for (i, c) in compiled.iter().enumerate() {
            c.for_each_active(&b[i], joint, |r, scope| {
                let share = values[i][r] / scope.len as f64;
                for &m in scope.as_slice() {
                    q[m as usize] += share;
                }
            });
        }
        q
    };
    let t = Instant::now();
    let mut steps = 0u64;
    for _ in 0..episodes {
        w.reset_random();
        observe(&w, &mut buckets);
        let mut a_star = greedy(&buckets, &values);
        loop {
            let mut joint = a_star;
            for a in joint[..2].iter_mut() {
                if rng.random_bool(eps) {
                    *a = rng.random_range(0..na) as u8;
                }
            }
            let out = w.step(&[Action::ALL[joint[0] as usize], Action::ALL[joint[1] as usize]]);
            steps += 1;
            let q = q_of(&buckets, &values, &joint);
            let mut delta = [out.rewards[0] - q[0], out.rewards[1] - q[1]];
            if !out.done {
                observe(&w, &mut next_buckets);
                a_star = greedy(&next_buckets, &values);
                let q_next = q_of(&next_buckets, &values, &a_star);
                for i in 0..2 {
                    delta[i] += gamma * q_next[i];
                }
            }
            // Eq. 10 on the rules active in (s, a).
            for (i, c) in compiled.iter().enumerate() {
                let v = &mut values[i];
                c.for_each_active(&buckets[i], &joint, |r, scope| {
                    let sum: f64 = scope.as_slice().iter().map(|&m| delta[m as usize]).sum();
                    v[r] += alpha * sum;
                });
            }
            if out.done {
                break;
            }
            std::mem::swap(&mut buckets, &mut next_buckets);
        }
    }
    let seconds = t.elapsed().as_secs_f64();
    Ok(Throughput {
        name: "scq (hand-written)".into(),
        lanes: 1,
        steps,
        seconds,
        steps_per_second: steps as f64 / seconds,
        allocations_per_step: None,
    })
}

/// A measurement of `method`'s hand-written counterpart, if it has one.
fn hand_written(method: &str, episodes: u64) -> Result<Option<Throughput>> {
    Ok(match method {
        "scq" => Some(scq_baseline(episodes, 7)?),
        "mdp" => Some(table_baseline(true, episodes, 7)),
        "il" => Some(table_baseline(false, episodes, 7)),
        _ => None,
    })
}

/// The fastest of several measurements of the same work (the least disturbed by other load).
fn fastest(measured: Vec<Throughput>) -> Option<Throughput> {
    measured.into_iter().min_by(|a, b| a.seconds.total_cmp(&b.seconds))
}

/// A row of `scq bench`'s table: a measurement, its speed against the hand-written loop, and
/// the range of the ratios of the pairs measured back to back.
type BenchRow = (Throughput, Option<f64>, Option<(f64, f64)>);

/// `scq bench`: each method at 1 lane and at `runs` lanes, and next to it its hand-written
/// counterpart. On a shared machine one measurement's time can vary twofold, so the 1-lane
/// measurement and its counterpart run `repeats` times, alternating, and the table gives the
/// fastest of each, their ratio, and the range of the ratios of the pairs measured back to back.
pub fn bench(methods: &[String], episodes: u64, runs: u16, full: bool, repeats: u32) -> Result<()> {
    println!("build: {}", build_kind());
    let repeats = repeats.max(1);
    let mut rows: Vec<BenchRow> = Vec::new();
    let mut baselines = Vec::new();
    for m in methods {
        agent::generators::Method::parse(m).ok_or_else(|| anyhow!("unknown method `{m}`"))?;
        let (mut engine, mut hand, mut ratios) = (Vec::new(), Vec::new(), Vec::new());
        for _ in 0..repeats {
            let e = engine_throughput(m, episodes, 1)?;
            if let Some(h) = hand_written(m, episodes)? {
                ratios.push(e.steps_per_second / h.steps_per_second);
                hand.push(h);
            }
            engine.push(e);
        }
        let (engine, hand) = (fastest(engine), fastest(hand));
        let ratio = engine.as_ref().zip(hand.as_ref()).map(|(e, h)| e.steps_per_second / h.steps_per_second);
        let range = (!ratios.is_empty()).then(|| {
            (ratios.iter().copied().fold(f64::INFINITY, f64::min), ratios.iter().copied().fold(0.0, f64::max))
        });
        rows.extend(engine.map(|e| (e, ratio, range)));
        if runs != 1 {
            let per_lane = (episodes / runs as u64).max(1);
            rows.push((engine_throughput(m, per_lane, runs)?, None, None));
        }
        baselines.extend(hand);
    }
    rows.extend(baselines.into_iter().map(|h| (h, None, None)));
    println!(
        "{:<28} {:>6} {:>12} {:>9} {:>11} {:>15} {:>13} {:>13}",
        "method", "lanes", "steps", "seconds", "M steps/s", "× hand-written", "pairs' range", "allocs/step"
    );
    for (r, ratio, range) in &rows {
        let ratio = ratio.map_or(String::new(), |x| format!("{x:.2}"));
        let range = range.map_or(String::new(), |(lo, hi)| format!("{lo:.2}–{hi:.2}"));
        let allocs = r.allocations_per_step.map_or(String::new(), |a| format!("{a:.3}"));
        println!(
            "{:<28} {:>6} {:>12} {:>9.3} {:>11.2} {:>15} {:>13} {:>13}",
            r.name,
            r.lanes,
            r.steps,
            r.seconds,
            r.steps_per_second / 1e6,
            ratio,
            range,
            allocs
        );
    }
    if repeats > 1 {
        println!(
            "(1 lane: the fastest of {repeats} measurements each, the method and its hand-written loop alternating; \
             the range is that of the {repeats} ratios measured back to back)"
        );
    }
    if full {
        let cfg = ExperimentConfig {
            schedule: ScheduleConfig { runs: 1, ..ScheduleConfig::default() },
            ..ExperimentConfig::default()
        };
        let starts = crate::experiment::starts(&cfg)?;
        let t = Instant::now();
        let mut ip = InProcess::new(&cfg, cfg.schedule.clone(), starts)?;
        ip.run(|_| {})?;
        let seconds = t.elapsed().as_secs_f64();
        println!(
            "full SCQ protocol run (500,000 episodes, 1,001 test points, 1 run): {seconds:.2} s, {} training steps",
            ip.training_steps()
        );
        // The floor under that figure on this machine: the hand-written loop through the same
        // training episodes, without the test points (a full run cannot take less on one thread).
        let floor = scq_baseline(cfg.schedule.episodes, 7)?;
        println!(
            "hand-written SCQ loop, the same {} training episodes without test points: {:.2} s, {} steps; the full run takes {:.1}× it",
            cfg.schedule.episodes,
            floor.seconds,
            floor.steps,
            seconds / floor.seconds
        );
    }
    Ok(())
}

/// The echo side of `scq bench --ipc` (a hidden subcommand): answers every message in kind.
pub fn ipc_echo(run_id: u64) -> Result<()> {
    use protocol::Endpoint;
    use transport::{Transport, WaitConfig};
    let mut t = Transport::open(Endpoint::Env, run_id, 1, WaitConfig::default())?;
    let long = Duration::from_secs(30);
    loop {
        let bytes = t.recv_bytes(long, &|| "a ping".into())?;
        match bytes.first() {
            Some(0) => t.send_bytes(Endpoint::Coordinator, &bytes, "raw")?,
            Some(1) => {
                // A real message: decode it, encode it again, send it back.
                let msg: protocol::Message = protocol::codec::decode(&bytes[1..], "message")?;
                let mut back = vec![1u8];
                back.extend(protocol::codec::encode(&msg, "message")?);
                t.send_bytes(Endpoint::Coordinator, &back, "message")?;
            }
            _ => return Ok(()),
        }
    }
}

/// A token of `scq bench --ring`: its first byte says what it is.
const RING_LAP: u8 = 0;
/// Every member appends its context switches so far (voluntary, involuntary: 16 bytes).
const RING_REPORT: u8 = 1;
/// Every member passes it on and ends.
const RING_QUIT: u8 = 2;

/// Ring member `index`'s endpoint: the agents', then the env-server's (a ring of 18
/// processes has 17 members).
fn ring_endpoint(index: u8) -> protocol::Endpoint {
    if (index as usize) < world::MAX_AGENTS {
        protocol::Endpoint::Agent(index)
    } else {
        protocol::Endpoint::Env
    }
}

/// The endpoint after ring member `index` of `members` (the last passes back to the bench,
/// the coordinator's endpoint).
fn ring_next(index: u8, members: u8) -> protocol::Endpoint {
    if index + 1 < members {
        ring_endpoint(index + 1)
    } else {
        protocol::Endpoint::Coordinator
    }
}

/// The processes of a launch with `predators` agents: theirs, the env-server's and the
/// coordinator's (a ring of as many measures the floor under its hops).
fn launch_processes(predators: u8) -> usize {
    predators as usize + 2
}

/// The most members a ring can have: every endpoint but the bench's.
const RING_MEMBERS: u8 = world::MAX_AGENTS as u8 + 1;

/// The transport's waits in a ring: the launch's, yielding `yield_micros` before blocking
/// (`None`: the launch's default, `ipc.yield_micros`).
fn ring_wait(yield_micros: Option<u64>) -> transport::WaitConfig {
    let launch = transport::WaitConfig::default();
    transport::WaitConfig { yield_micros: yield_micros.unwrap_or(launch.yield_micros), ..launch }
}

/// A member of `scq bench --ring` (a hidden subcommand): passes every token on to the next.
pub fn ring_member(run_id: u64, index: u8, members: u8, yield_micros: u64) -> Result<()> {
    use transport::Transport;
    if index >= members || members > RING_MEMBERS {
        return Err(anyhow!("ring member {index} of {members}: no such member (at most {RING_MEMBERS})"));
    }
    let agents = members.min(world::MAX_AGENTS as u8) as usize;
    let mut t = Transport::open(ring_endpoint(index), run_id, agents, ring_wait(Some(yield_micros)))?;
    let next = ring_next(index, members);
    let long = Duration::from_secs(30);
    loop {
        let mut token = t.recv_bytes(long, &|| format!("the token from ring member {index}'s predecessor"))?;
        match token.first().copied() {
            Some(RING_LAP) => t.send_bytes(next, &token, "token")?,
            Some(RING_REPORT) => {
                let (voluntary, involuntary) = transport::process::context_switches().unwrap_or_default();
                token.extend(voluntary.to_le_bytes());
                token.extend(involuntary.to_le_bytes());
                t.send_bytes(next, &token, "report")?;
            }
            Some(RING_QUIT) => {
                t.send_bytes(next, &token, "quit")?;
                return Ok(());
            }
            other => return Err(anyhow!("ring member {index}: a token of unknown kind {other:?}")),
        }
    }
}

/// One row of `scq bench --ring`.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RingRow {
    /// Processes in the ring, the bench's own included.
    pub processes: usize,
    /// Median over the measurements of µs per hop.
    pub micros_per_hop: f64,
    /// Context switches of the ring's members per hop (voluntary + involuntary), over all
    /// measurements.
    pub switches_per_hop: f64,
}

/// Sums the context switches that a report token collected, one (voluntary, involuntary) pair
/// of little-endian u64 per member.
fn ring_switches(token: &[u8], members: usize) -> Result<u64> {
    let counts = token
        .get(1..)
        .filter(|c| c.len() == 16 * members)
        .ok_or_else(|| anyhow!("a report token of {} bytes, not 1 + 16 × {members}", token.len()))?;
    Ok(counts.chunks_exact(8).map(|b| u64::from_le_bytes(b.try_into().unwrap_or_default())).sum())
}

/// `scq bench --ring`: a token of 64 bytes passed around a ring of processes through the
/// transport (the same waits as a launch: yield, then block on the futex), for each count of
/// processes. On a machine with fewer cores than processes, every hop must hand a core to the
/// next process; this is the floor under a launched step round with as many processes, whose
/// hops are as many as its messages.
pub fn bench_ring(process_counts: &[usize], hops: usize, yield_micros: Option<u64>) -> Result<Vec<RingRow>> {
    println!("build: {}", build_kind());
    let cores = crate::experiment::thread_count(None);
    println!(
        "a token of 64 bytes around a ring of processes through the transport (yield {} µs, then block on the futex), {cores} cores",
        ring_wait(yield_micros).yield_micros
    );
    println!("{:>10} {:>12} {:>16} {:>22}", "processes", "µs per hop", "switches / hop", "µs per hop × processes");
    let mut rows = Vec::new();
    for &processes in process_counts {
        let row = ring_hop(processes, hops, yield_micros)?;
        println!(
            "{:>10} {:>12.2} {:>16.2} {:>22.1}",
            row.processes,
            row.micros_per_hop,
            row.switches_per_hop,
            row.micros_per_hop * processes as f64
        );
        rows.push(row);
    }
    Ok(rows)
}

/// One measurement of `scq bench --ring`: about `hops` hops around a ring of `processes`
/// processes (this one and its children), timed in five parts (the median is the result).
pub fn ring_hop(processes: usize, hops: usize, yield_micros: Option<u64>) -> Result<RingRow> {
    use protocol::Endpoint;
    use transport::{remove_run_files, Transport};
    let members = u8::try_from(processes.saturating_sub(1))
        .ok()
        .filter(|&m| (1..=RING_MEMBERS).contains(&m))
        .ok_or_else(|| anyhow!("--ring {processes}: a ring has 2 to {} processes", RING_MEMBERS + 1))?;
    let run_id = protocol::derive_seed(std::process::id() as u64, 0x21_96, processes as u64);
    let agents = members.min(world::MAX_AGENTS as u8) as usize;
    // A member that fails to start never opens its inbox: the bench gives up on it after a
    // few seconds instead of a launch's ten minutes of start-up.
    let wait = transport::WaitConfig { idle_timeout_s: 10, ..ring_wait(yield_micros) };
    let member_yield = wait.yield_micros.to_string();
    let mut t = Transport::open(Endpoint::Coordinator, run_id, agents, wait)?;
    let exe = std::env::current_exe()?;
    let mut children = Vec::new();
    let mut spawned = Ok(());
    for i in 0..members {
        match std::process::Command::new(&exe)
            .args(["bench-ring", "--run-id", &run_id.to_string(), "--index", &i.to_string()])
            .args(["--members", &members.to_string(), "--yield-micros", &member_yield])
            .spawn()
        {
            Ok(c) => children.push(c),
            Err(e) => {
                spawned = Err(anyhow!("starting ring member {i}: {e}"));
                break;
            }
        }
    }
    let measured = spawned.and_then(|()| ring_laps(&mut t, processes, members, hops));
    // Ends the ring (or, if it broke, its members end on their own when the bench's node is gone).
    let quit = measured.is_ok() && ring_around(&mut t, &[RING_QUIT]).is_ok();
    for mut c in children {
        if !quit {
            let _ = c.kill();
        }
        let _ = c.wait();
    }
    drop(t);
    remove_run_files(run_id);
    measured
}

/// Sends `token` around the ring and returns it as it comes back.
fn ring_around(t: &mut transport::Transport, token: &[u8]) -> Result<Vec<u8>> {
    t.send_bytes(protocol::Endpoint::Agent(0), token, "token")?;
    Ok(t.recv_bytes(Duration::from_secs(30), &|| "the token back from the ring".into())?)
}

/// The timed laps of [`ring_hop`], between two reports of the members' context switches.
fn ring_laps(t: &mut transport::Transport, processes: usize, members: u8, hops: usize) -> Result<RingRow> {
    let mut lap = [RING_LAP; 64];
    let laps = (hops / processes / 5).max(4);
    let mut timed = |t: &mut transport::Transport, n: usize| -> Result<f64> {
        let t0 = Instant::now();
        for k in 0..n {
            lap[1..9].copy_from_slice(&(k as u64).to_le_bytes());
            if ring_around(t, &lap)? != lap {
                return Err(anyhow!("the ring of {processes} returned another token than it was given"));
            }
        }
        Ok(t0.elapsed().as_secs_f64() * 1e6 / (n * processes) as f64)
    };
    timed(t, laps / 2 + 1)?; // every member connected and warm
    let before = ring_switches(&ring_around(t, &[RING_REPORT])?, members as usize)?;
    let mut times: Vec<f64> = (0..5).map(|_| timed(t, laps)).collect::<Result<_>>()?;
    let after = ring_switches(&ring_around(t, &[RING_REPORT])?, members as usize)?;
    Ok(RingRow {
        processes,
        micros_per_hop: median(&mut times),
        // The members' switches (the bench's own left out) over the timed hops; the report
        // laps' own hops are few beside them.
        switches_per_hop: after.saturating_sub(before) as f64 / (5 * laps * processes) as f64,
    })
}

use std::time::Duration;

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// `scq bench --ipc`: the raw round trip of 64 bytes through the transport (an iceoryx2 sample
/// each way, waited for by the transport's yields and futex: the floor),
/// the round trip of real step messages of 1, 10 and 100 lanes, and multi-process against
/// in-process training throughput for 1, 10 and 100 lanes.
pub fn bench_ipc(round_trips: usize, episodes: u64) -> Result<()> {
    use protocol::{Endpoint, Header, LaneObservation, Message, Observations};
    use transport::{remove_run_files, Transport, WaitConfig};
    println!("build: {}", build_kind());
    let run_id = protocol::derive_seed(std::process::id() as u64, 0xBE_4C, 1);
    let mut t = Transport::open(Endpoint::Coordinator, run_id, 1, WaitConfig::default())?;
    let exe = std::env::current_exe()?;
    let mut child = std::process::Command::new(exe).args(["bench-echo", "--run-id", &run_id.to_string()]).spawn()?;
    let long = Duration::from_secs(30);
    let mut ping = |payload: &[u8], n: usize| -> Result<f64> {
        let mut times = Vec::with_capacity(n);
        for _ in 0..n {
            let t0 = Instant::now();
            t.send_bytes(Endpoint::Env, payload, "ping")?;
            t.recv_bytes(long, &|| "the echo".into())?;
            times.push(t0.elapsed().as_secs_f64() * 1e6);
        }
        Ok(median(&mut times))
    };
    let mut raw = vec![0u8; 64];
    raw[0] = 0;
    ping(&raw, 1000)?; // warm up
    let floor = ping(&raw, round_trips)?;
    println!(
        "raw round trip, 64 bytes through the transport (iceoryx2 samples; yield {} µs, then block on the futex): {floor:.2} µs (one hop {:.2} µs)",
        WaitConfig::default().yield_micros,
        floor / 2.0
    );
    for lanes in [1usize, 10, 100] {
        let obs = Message::Observations(Observations {
            header: Header::new(run_id, 0, 0),
            to: 0,
            lane_ids: (0..lanes as u32).collect(),
            lanes: vec![LaneObservation::idle(); lanes],
            plan: None,
            max_plus_iterations: 0,
            last: false,
        });
        let mut bytes = vec![1u8];
        bytes.extend(protocol::codec::encode(&obs, "message")?);
        let rt = ping(&bytes, round_trips / 2)?;
        println!(
            "observations of {lanes:>3} lanes ({:>5} bytes), encoded, sent, decoded both ways: {rt:.2} µs round trip = {:.2}× the raw floor",
            bytes.len(),
            rt / floor
        );
    }
    t.send_bytes(Endpoint::Env, &[2u8], "quit")?;
    let _ = child.wait();
    drop(t);
    remove_run_files(run_id);

    // Hops on a step's critical path: observations out, the elimination chain forward, and
    // actions in; back along the chain too unless every agent of the chain sends its
    // strategy to the env (possible where its scope holds at most one agent).
    let cfg = ExperimentConfig::default();
    let compiled = crate::experiment::compile_all(&cfg)?;
    let order: Vec<u8> = (0..cfg.world.predators).collect();
    let plans = crate::experiment::topology(&compiled).plan(&order).map_err(|e| anyhow!(e))?;
    let chain = plans.iter().filter(|p| p.bundle_to.is_some()).count();
    let strategies = plans.iter().filter(|p| p.bundle_to.is_some()).all(|p| p.scope.len() <= 1);
    let hops = if strategies { 2 + chain } else { 2 + 2 * chain };
    let one_way = floor / 2.0;
    println!(
        "hops on the critical path of an SCQ step with {} predators: {hops} (one-way floor {one_way:.2} µs)",
        cfg.world.predators
    );
    // Between two processes a hop finds its receiver still yielding on the other core; a
    // training round has the env-server and every agent taking turns on the cores (the
    // coordinator waits for the phase's end), and a hop among as many costs more.
    let active = cfg.world.predators as usize + 1;
    let ring = ring_hop(active, FLOOR_RING_HOPS, None)?;
    println!(
        "a hop around a ring of {active} processes (the env-server and the agents): {:.2} µs ({:.2} context switches a hop)",
        ring.micros_per_hop, ring.switches_per_hop
    );
    // `launch --groups` with a group per core, where there are runs to split: on a machine with
    // a core for each busy process, groups run side by side at the speed of one.
    let cores = crate::experiment::thread_count(None);
    let grouped = format!("in {cores} groups");
    println!(
        "\n{:<8} {:>14} {:>14} {:>8} {:>16} {:>22} {:>22} {:>20} {:>16}",
        "lanes",
        "train steps/s",
        "launch steps/s",
        "ratio",
        "µs/step round",
        "× (hops × one-way)",
        "× (hops × ring hop)",
        "rounds ÷ balanced",
        grouped
    );
    for lanes in [1u16, 10, 100] {
        let per_lane = (episodes / lanes as u64).max(20);
        let mut cfg = ExperimentConfig {
            schedule: ScheduleConfig {
                runs: lanes,
                episodes: per_lane,
                test_interval: per_lane,
                test_repeats: 1,
                ..ScheduleConfig::default()
            },
            ..ExperimentConfig::default()
        };
        cfg.starts.count = 1;
        let dir = std::env::temp_dir().join(format!("scq-bench-ipc-{}-{lanes}", std::process::id()));
        let train = crate::experiment::train(
            &cfg,
            &dir.join("train"),
            &crate::experiment::TrainOptions { threads: Some(1), checkpoint_every: 0, ..Default::default() },
        )?;
        let launch = crate::multiprocess::launch(
            &cfg,
            &dir.join("launch"),
            &crate::multiprocess::LaunchOptions { checkpoint_every: 0, ..Default::default() },
        )?;
        let (a, b) = (train.summary.training_steps_per_second, launch.summary.training_steps_per_second);
        // A round steps every lane still in its phase: a phase's last rounds carry the runs that
        // take longest, so there are more rounds than steps over lanes ("balanced").
        let (rounds, train_rounds, train_steps) = rounds_of(&dir.join("launch").join("logs"))?;
        let round = 1e6 * launch.summary.wall_seconds / rounds.max(1) as f64;
        let unbalanced = train_rounds as f64 * lanes as f64 / train_steps.max(1) as f64;
        let in_groups = if cores > 1 && lanes > 1 {
            let grouped = crate::multiprocess::launch(
                &cfg,
                &dir.join("groups"),
                &crate::multiprocess::LaunchOptions { checkpoint_every: 0, groups: cores, ..Default::default() },
            )?;
            format!("{:.0}", grouped.summary.training_steps_per_second)
        } else {
            "–".into()
        };
        println!(
            "{lanes:<8} {:>14.0} {:>14.0} {:>8.2} {:>16.2} {:>22.2} {:>22.2} {:>20.2} {:>16}",
            a,
            b,
            a / b,
            round,
            round / (hops as f64 * one_way),
            round / (hops as f64 * ring.micros_per_hop),
            unbalanced,
            in_groups
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
    Ok(())
}

/// One row of `scq bench --scale`: SCQ with `predators` predators and one maximiser.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ScaleRow {
    /// Predators (agents).
    pub predators: u8,
    /// `ve` or `max-plus`.
    pub maximizer: String,
    /// Rules of the agent holding the fewest and the most, and in all.
    pub rules_min: usize,
    /// See `rules_min`.
    pub rules_max: usize,
    /// See `rules_min`.
    pub rules_total: usize,
    /// VE: the largest table one agent maximises over, per lane (its planned scope and
    /// itself); max-plus: the largest message (one value per action).
    pub largest_table: u64,
    /// Why the row was not measured (VE refused), if it was not.
    pub refused: Option<String>,
    /// Training steps measured, and per second (one lane, in one process).
    pub steps: u64,
    /// See `steps`.
    pub steps_per_second: f64,
    /// Messages and encoded bytes between the nodes per training step (every hop, as the
    /// processes would send them).
    pub messages_per_step: f64,
    /// See `messages_per_step`.
    pub bytes_per_step: f64,
    /// `messages_per_step` by kind of message ([`protocol::Message::kind`]), most first.
    pub messages_by_kind: Vec<(&'static str, f64)>,
    /// Training steps/s of the same experiment under `scq launch` (one process per agent, the
    /// env-server and the coordinator), when measured.
    pub launched_steps_per_second: Option<f64>,
    /// Messages a training step under `scq launch` (all processes, less those of the same
    /// launch without training: start-up and one test phase; the trained launch has one test
    /// phase more, a few dozen messages), when measured.
    pub launched_messages_per_step: Option<f64>,
    /// Context switches a training step under `scq launch` (all processes, less those of the
    /// same launch without training), when measured.
    pub launched_switches_per_step: Option<f64>,
    /// Launched: the floor of one hop with as many processes, measured just before
    /// (`scq bench --ring`, µs).
    pub hop_floor_micros: Option<f64>,
    /// With VE: the most entries of one lane's table an agent maximised over in the training
    /// phases (what the steps' graphs needed, where `largest_table` is what the plan allows).
    pub largest_built: Option<u64>,
    /// With max-plus: the mean iterations of an agent's decision in the training phases, as
    /// the env-server counted them for each step's graph, and the phase's
    /// (`learning.max_plus_iterations`).
    pub max_plus_iterations: Option<(f64, u32)>,
}

/// A launch's step rounds (every phase's steps with all its lanes at once), and the rounds in
/// which a training lane stepped with the training lanes' steps, from the env-server's "phase
/// done" lines.
fn rounds_of(logs: &std::path::Path) -> Result<(u64, u64, u64)> {
    let path = logs.join("env-server.log");
    let text = std::fs::read_to_string(&path).map_err(|e| anyhow!("{}: {e}", path.display()))?;
    let (mut all, mut train_rounds, mut train_steps) = (0u64, 0u64, 0u64);
    for line in text.lines().filter(|l| l.contains("phase done")) {
        let field = |name: &str| {
            log_number(line, name)
                .ok_or_else(|| anyhow!("{}: a \"phase done\" line without{name}N: {line}", path.display()))
        };
        all += field(" rounds=")?;
        train_rounds += field(" train_rounds=")?;
        train_steps += field(" train_steps=")?;
    }
    Ok((all, train_rounds, train_steps))
}

/// The number after `name` (such as `" sent="`) in a log line, if there is one.
fn log_number(line: &str, name: &str) -> Option<u64> {
    let at = line.find(name)? + name.len();
    line[at..].chars().take_while(char::is_ascii_digit).collect::<String>().parse().ok()
}

/// Messages sent by every process of a launch, from the `sent=` of each log's last line that
/// has one (each process logs its count when it shuts down).
fn messages_sent(logs: &std::path::Path) -> Result<u64> {
    logged_total(logs, " sent=", "the messages sent (sent=N)")
}

/// Context switches of every process of a launch, voluntary and involuntary, from each log's
/// shutdown line.
fn context_switches(logs: &std::path::Path) -> Result<u64> {
    Ok(logged_total(logs, " switches_voluntary=", "its context switches (switches_voluntary=N)")?
        + logged_total(logs, " switches_involuntary=", "its context switches (switches_involuntary=N)")?)
}

/// The sum over the logs in `logs` of the number after `name` in each log's last line that has
/// one; a log without one is an error that says it has no `what`.
fn logged_total(logs: &std::path::Path, name: &str, what: &str) -> Result<u64> {
    let mut total = 0u64;
    let entries = std::fs::read_dir(logs).map_err(|e| anyhow!("{}: {e}", logs.display()))?;
    for entry in entries {
        let path = entry.map_err(|e| anyhow!("{}: {e}", logs.display()))?.path();
        let text = std::fs::read_to_string(&path).map_err(|e| anyhow!("{}: {e}", path.display()))?;
        let count = text
            .lines()
            .rev()
            .find_map(|line| log_number(line, name))
            .ok_or_else(|| anyhow!("{}: no line with {what}", path.display()))?;
        total += count;
    }
    Ok(total)
}

/// Hops around the ring that measures the floor beside the launches of `--scale` and `--ipc`.
const FLOOR_RING_HOPS: usize = 60_000;

/// How the launched step a process and the floor's hop grew from the smallest to the largest
/// predator count of the study, per maximiser (empty without two measured launched rows).
fn floor_growth(rows: &[ScaleRow]) -> String {
    let measured = |r: &&ScaleRow| r.refused.is_none() && r.launched_steps_per_second.is_some();
    let mut lines = Vec::new();
    for maximizer in ["ve", "max-plus"] {
        let of: Vec<&ScaleRow> = rows.iter().filter(|r| r.maximizer == maximizer).filter(measured).collect();
        let (Some(first), Some(last)) = (of.first(), of.last()) else { continue };
        if first.predators == last.predators {
            continue;
        }
        let per_process =
            |r: &ScaleRow| 1e6 / r.launched_steps_per_second.unwrap_or(f64::NAN) / launch_processes(r.predators) as f64;
        let (a, b) = (per_process(first), per_process(last));
        let mut line = format!(
            "{maximizer}: µs a step launched a process {a:.1} → {b:.1} ({:.1}×) from {} to {} processes",
            b / a,
            launch_processes(first.predators),
            launch_processes(last.predators)
        );
        if let (Some(h0), Some(h1)) = (first.hop_floor_micros, last.hop_floor_micros) {
            line += &format!("; the ring's hop {h0:.2} → {h1:.2} µs ({:.1}×)", h1 / h0);
        }
        lines.push(line);
    }
    if lines.is_empty() {
        return String::new();
    }
    format!(
        "\nLaunched, beside the floor (a step round that grows linearly has a constant µs a process): {}.\n",
        lines.join("; ")
    )
}

/// Random starting states per predator count in the scaling study's max-plus gap.
const GAP_STATES: usize = 200;

/// `scq bench --scale`: SCQ (the paper's pairwise rules for every pair) with 2, 4, 8, … predators
/// on a `size`×`size` torus, with VE and with max-plus: rules per agent, the largest table VE
/// would build, training steps/s in one process, messages and bytes per step. Training
/// episodes are capped at `max_steps` steps so that untrained many-predator episodes stay
/// bounded. With `curves`, also the learning curves of [`bench_scale_curves`] for that many
/// episodes (their figure next to `out`, as .svg). Writes the table to `out` (markdown) when
/// given.
pub fn bench_scale(scale: &Scale, episodes: u64, curves: Option<u64>, out: Option<&std::path::Path>) -> Result<()> {
    use agent::learner::Maximizer;
    println!("build: {}", build_kind());
    let (predators, max_steps) = (&scale.predators[..], scale.max_steps);
    let mut rows = Vec::new();
    for &n in predators {
        let mut cfg = scale.config("scq", n);
        cfg.starts.count = 1;
        cfg.schedule = ScheduleConfig {
            runs: 1,
            episodes,
            test_interval: episodes,
            test_repeats: 1,
            test_max_steps: 1,
            train_max_steps: max_steps,
            final_window: 1,
            ..ScheduleConfig::default()
        };
        cfg.validate().map_err(|e| anyhow!("{e}"))?;
        let compiled = crate::experiment::compile_all(&cfg)?;
        let counts: Vec<usize> = compiled.iter().map(|c| c.len()).collect();
        let topology = agent::ve::Topology::of(vec![NUM_ACTIONS as u8; n as usize], &compiled);
        let order: Vec<world::AgentId> = (0..n).collect();
        let plans = topology.plan(&order).map_err(|e| anyhow!("{e}"))?;
        let ve_table =
            plans.iter().enumerate().map(|(k, p)| p.table_entries(k as u8, &topology.actions)).max().unwrap_or(1);
        // The floor under a launched step's hops with as many processes (n agents, the
        // env-server, the coordinator), measured beside the launches it explains.
        let hop_floor = if scale.launched {
            let ring = ring_hop(launch_processes(n), FLOOR_RING_HOPS, None)?;
            println!(
                "{n} predators: a hop around a ring of {} processes {:.2} µs ({:.2} context switches)",
                ring.processes, ring.micros_per_hop, ring.switches_per_hop
            );
            Some(ring.micros_per_hop)
        } else {
            None
        };
        for maximizer in [Maximizer::Ve, Maximizer::MaxPlus] {
            let mut cfg = cfg.clone();
            cfg.learning.maximizer = maximizer;
            let mut row = ScaleRow {
                predators: n,
                maximizer: if maximizer == Maximizer::Ve { "ve" } else { "max-plus" }.into(),
                rules_min: counts.iter().copied().min().unwrap_or(0),
                rules_max: counts.iter().copied().max().unwrap_or(0),
                rules_total: counts.iter().sum(),
                largest_table: if maximizer == Maximizer::Ve { ve_table } else { NUM_ACTIONS as u64 },
                refused: None,
                steps: 0,
                steps_per_second: 0.0,
                messages_per_step: 0.0,
                bytes_per_step: 0.0,
                messages_by_kind: Vec::new(),
                launched_steps_per_second: None,
                launched_messages_per_step: None,
                launched_switches_per_step: None,
                hop_floor_micros: hop_floor,
                largest_built: None,
                max_plus_iterations: None,
            };
            let starts = env_server::random_starts(&cfg.world, 1, 1);
            // Timed, counting messages only.
            let mut ip = InProcess::new(&cfg, cfg.schedule.clone(), starts.clone())?;
            let (mut seconds, mut messages, mut training) = (0.0, 0u64, false);
            loop {
                let s0 = ip.training_steps();
                let t = Instant::now();
                let mut m = 0u64;
                let phase = ip.run_next_phase_with(|_| {
                    m += 1;
                    true
                });
                let kind = match phase {
                    Ok(Some(kind)) => kind,
                    Ok(None) => break,
                    // VE runs on each step's actual graph and refuses a step whose tables would
                    // exceed its bound: that is this row's result.
                    Err(e) if maximizer == Maximizer::Ve && format!("{e:#}").contains("too dense") => {
                        let e = format!("{e:#}");
                        let at = e.find("phase ").map_or(e.as_str(), |i| &e[i..]);
                        row.refused = Some(at.split(". ").next().unwrap_or(at).to_string());
                        break;
                    }
                    Err(e) => return Err(e),
                };
                if matches!(kind, PhaseKind::Train { .. }) {
                    seconds += t.elapsed().as_secs_f64();
                    messages += m;
                    training |= ip.training_steps() > s0;
                    let built = ip.agents.iter().filter_map(|a| a.largest_ve_table()).max();
                    row.largest_built = row.largest_built.max(built);
                }
            }
            if let Some(why) = &row.refused {
                println!("{n} predators, ve: refused ({why})");
                rows.push(row);
                continue;
            }
            let steps = ip.training_steps();
            // Bytes, on a second run of the same seed (the same messages), encoding each.
            let mut ip = InProcess::new(&cfg, cfg.schedule.clone(), starts)?;
            let (mut bytes, mut buf) = (0u64, Vec::new());
            let mut by_kind = std::collections::BTreeMap::<&'static str, u64>::new();
            let (mut decisions, mut iterations) = (0u64, 0u64);
            loop {
                let mut b = 0u64;
                let mut failed = None;
                let mut phase_kinds = std::collections::BTreeMap::<&'static str, u64>::new();
                let (mut phase_decisions, mut phase_iterations) = (0u64, 0u64);
                let Some(kind) = ip.run_next_phase_with(|e| {
                    *phase_kinds.entry(e.msg.kind()).or_default() += 1;
                    if let protocol::Message::Observations(o) = &e.msg {
                        if o.max_plus_iterations > 0 {
                            phase_decisions += 1;
                            phase_iterations += u64::from(o.max_plus_iterations);
                        }
                    }
                    buf.clear();
                    match protocol::codec::encode_into(&e.msg, &mut buf, "message") {
                        Ok(()) => b += buf.len() as u64,
                        Err(err) => failed = Some(err),
                    }
                    true
                })?
                else {
                    break;
                };
                if let Some(err) = failed {
                    return Err(anyhow!("{err}"));
                }
                if matches!(kind, PhaseKind::Train { .. }) {
                    bytes += b;
                    for (k, m) in phase_kinds {
                        *by_kind.entry(k).or_default() += m;
                    }
                    decisions += phase_decisions;
                    iterations += phase_iterations;
                }
            }
            if maximizer == Maximizer::MaxPlus && decisions > 0 {
                row.max_plus_iterations =
                    Some((iterations as f64 / decisions as f64, cfg.learning.max_plus_iterations));
            }
            if !training || steps == 0 {
                return Err(anyhow!("{n} predators: no training step was measured"));
            }
            row.steps = steps;
            row.steps_per_second = steps as f64 / seconds;
            row.messages_per_step = messages as f64 / steps as f64;
            row.bytes_per_step = bytes as f64 / steps as f64;
            row.messages_by_kind = by_kind.into_iter().map(|(k, m)| (k, m as f64 / steps as f64)).collect();
            row.messages_by_kind.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(b.0)));
            println!(
                "{n} predators, {}: {steps} steps, {:.0} steps/s, {:.1} messages and {:.0} bytes a step",
                row.maximizer, row.steps_per_second, row.messages_per_step, row.bytes_per_step
            );
            if scale.launched {
                // The same experiment as processes: n agents, the env-server and the coordinator;
                // and once with no training episode, whose wall time (start-up, rule building,
                // the test phase) is taken off, so that what remains is the training.
                let run = |cfg: &ExperimentConfig, tag: &str| {
                    let dir = std::env::temp_dir().join(format!(
                        "scq-bench-scale-{}-{n}-{}-{tag}",
                        std::process::id(),
                        row.maximizer
                    ));
                    let launched = crate::multiprocess::launch(
                        cfg,
                        &dir,
                        &crate::multiprocess::LaunchOptions { checkpoint_every: 0, ..Default::default() },
                    )
                    .and_then(|l| Ok((messages_sent(&dir.join("logs"))?, context_switches(&dir.join("logs"))?, l)));
                    let _ = std::fs::remove_dir_all(&dir);
                    launched
                };
                let mut idle = cfg.clone();
                idle.schedule.episodes = 0;
                let (fixed_messages, fixed_switches, fixed) = run(&idle, "fixed")?;
                let fixed = fixed.summary.wall_seconds;
                let (messages, switches, launched) = run(&cfg, "train")?;
                row.launched_switches_per_step = Some(switches.saturating_sub(fixed_switches) as f64 / steps as f64);
                // What the processes sent beyond the launch without training (start-up and one
                // test phase; the trained launch tests once more, a few dozen messages): with VE
                // they plan each step over its own graph, so this differs from the in-process count.
                row.launched_messages_per_step = Some(messages.saturating_sub(fixed_messages) as f64 / steps as f64);
                if launched.summary.training_steps != steps {
                    return Err(anyhow!(
                        "{n} predators, {}: launch took {} training steps where train took {steps}",
                        row.maximizer,
                        launched.summary.training_steps
                    ));
                }
                // A difference lost in start-up jitter would give a speed out of nothing: then the
                // whole wall time counts (a lower bound of the speed).
                let wall = launched.summary.wall_seconds;
                let seconds = if wall - fixed > 0.1 * wall { wall - fixed } else { wall };
                row.launched_steps_per_second = Some(steps as f64 / seconds);
                println!(
                    "{n} predators, {}: launched {:.0} steps/s, {:.1} messages and {:.1} context switches a step ({} processes; {fixed:.2} s of start-up and testing taken off)",
                    row.maximizer,
                    steps as f64 / seconds,
                    row.launched_messages_per_step.unwrap_or(0.0),
                    row.launched_switches_per_step.unwrap_or(0.0),
                    launch_processes(n)
                );
            }
            rows.push(row);
        }
    }
    let (torus, seen, flag) = (scale.torus(), scale.seen(), scale.flags());
    let mut md = format!(
        "SCQ on {torus}{seen}, one lane in one process, {episodes} training episodes capped at \
         {max_steps} steps (`scq bench --scale{flag}`){}:\n\n| predators | rules per agent (min–max) | rules in all | maximiser | largest \
         table a lane (VE: planned / built) | training steps/s | messages / step | bytes / step |{}\n|---:|---:|---:|---|---:|---:|---:|---:|{}\n",
        if scale.launched { "; launched: the same as processes, one per agent with the env-server and the coordinator, and µs per step round" } else { "" },
        if scale.launched {
            " launched steps/s | train / launch | µs per step launched | messages / step launched | context switches / step launched | \
             µs a hop around a ring of as many processes | µs a step ÷ (messages × hop) |"
        } else {
            ""
        },
        if scale.launched { "---:|---:|---:|---:|---:|---:|---:|" } else { "" },
    );
    for r in &rows {
        let measured = |v: String| if r.refused.is_some() { "–".to_string() } else { v };
        md.push_str(&format!(
            "| {} | {}–{} | {} | {} | {} | {} | {} | {} |\n",
            scale.label(r.predators),
            r.rules_min,
            r.rules_max,
            r.rules_total,
            r.maximizer,
            match (&r.refused, r.largest_built) {
                (Some(why), _) => format!("{} (refused: {why})", r.largest_table),
                (None, Some(built)) => format!("{} / {built}", r.largest_table),
                (None, None) => r.largest_table.to_string(),
            },
            measured(format!("{:.0}", r.steps_per_second)),
            measured(format!("{:.1}", r.messages_per_step)),
            measured(format!("{:.0}", r.bytes_per_step)),
        ));
        if scale.launched {
            md.pop();
            md.push_str(
                &match (r.launched_steps_per_second, r.launched_messages_per_step, r.launched_switches_per_step) {
                    (Some(l), Some(m), Some(c)) => {
                        let floor = match r.hop_floor_micros {
                            Some(h) => format!("{h:.2} | {:.2}", 1e6 / l / (m * h)),
                            None => "– | –".into(),
                        };
                        format!(
                            " {l:.0} | {:.1} | {:.0} | {m:.1} | {c:.1} | {floor} |\n",
                            r.steps_per_second / l,
                            1e6 / l
                        )
                    }
                    _ => " – | – | – | – | – | – | – |\n".to_string(),
                },
            );
        }
    }
    if scale.launched {
        md.push_str(&floor_growth(&rows));
    }
    // What the messages are: the step's observations and actions are one each per agent; the
    // rest is the maximiser's and the learning rounds'.
    md.push_str("\nMessages a training step by kind, in one process (kinds below 0.05 a step left out):\n\n");
    for r in rows.iter().filter(|r| r.refused.is_none()) {
        let kinds: Vec<String> =
            r.messages_by_kind.iter().filter(|(_, m)| *m >= 0.05).map(|(k, m)| format!("{k} {m:.1}")).collect();
        let iterations = match r.max_plus_iterations {
            Some((mean, of)) => format!("; {mean:.2} iterations a decision of {of} (counted for each step's graph)"),
            None => String::new(),
        };
        md.push_str(&format!("- {}, {}: {}{iterations}\n", scale.label(r.predators), r.maximizer, kinds.join(", ")));
    }
    // Max-plus against exact VE on the study's coordination graphs, with random values.
    md.push_str(
        "\nMax-plus against exact VE on the study's coordination graphs (states of the manual policy's hunts from random \
         starts; every rule a random value in [−1, 1); VE in a min-degree order; the gap is (VE − max-plus) / |VE| on the states whose graph has \
         a cycle, max-plus being exact on the others):\n\n",
    );
    for &n in predators {
        let mut cfg = scale.config("scq", n);
        cfg.learning.maximizer = Maximizer::MaxPlus;
        let g = max_plus_gap(&cfg, GAP_STATES, 1)?;
        let mean = if g.gaps.is_empty() { 0.0 } else { g.gaps.iter().sum::<f64>() / g.gaps.len() as f64 };
        md.push_str(&format!(
            "- {}: {} of {} states with a cycle; max-plus optimal in {} of them; gap median {:.3}%, mean {:.3}%, worst {:.3}%\n",
            scale.label(n),
            g.cyclic,
            g.states,
            g.optimal,
            100.0 * g.median(),
            100.0 * mean,
            100.0 * g.gaps.last().copied().unwrap_or(0.0),
        ));
    }
    if let Some(budget) = curves {
        let svg = out.map(|p| p.with_extension("svg"));
        md.push_str(&bench_scale_curves(scale, budget, svg.as_deref())?);
    }
    println!("\n{md}");
    if let Some(path) = out {
        std::fs::write(path, &md).map_err(|e| anyhow!("{}: {e}", path.display()))?;
        println!("written to {}", path.display());
    }
    Ok(())
}

/// Max-plus against exact VE on the scaling study's own coordination graphs (issue: "VE
/// against max-plus, payoff gap"): in each of `states` states of `cfg`'s world met while the
/// manual policy hunts (episodes from random starts, where the predators crowd around the prey
/// as a learned policy's do), every agent conditions its rules, holding random values in
/// [−1, 1), on its observation; the state's payoff functions make one
/// [`agent::solve::Problem`], which VE (in a min-degree order) solves exactly and max-plus with
/// `cfg`'s iterations.
#[derive(Clone, Debug, Default)]
pub struct MaxPlusGap {
    /// States drawn.
    pub states: usize,
    /// Of those, the states whose coordination graph has a cycle (on the others, a forest,
    /// max-plus is exact).
    pub cyclic: usize,
    /// Of the cyclic states, those where max-plus found the optimum.
    pub optimal: usize,
    /// Relative gaps `(exact − max-plus) / |exact|` on the cyclic states, ascending.
    pub gaps: Vec<f64>,
}

impl MaxPlusGap {
    /// The median gap on the cyclic states (0 without any).
    pub fn median(&self) -> f64 {
        self.gaps.get(self.gaps.len() / 2).copied().unwrap_or(0.0)
    }
}

/// Measures [`MaxPlusGap`] for `cfg` (pairwise rules) in `states` states of the manual policy's
/// hunts, with world and rule values seeded by `seed`.
pub fn max_plus_gap(cfg: &ExperimentConfig, states: usize, seed: u64) -> Result<MaxPlusGap> {
    use agent::rules::{ConditionScratch, NO_BUCKET};
    use agent::solve::{Problem, ProblemAgent, ProblemRule};
    let compiled = crate::experiment::compile_all(cfg)?;
    let n = compiled.len();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let values: Vec<Vec<f64>> =
        compiled.iter().map(|c| (0..c.len()).map(|_| rng.random_range(-1.0..1.0)).collect()).collect();
    let (view, radius) = (cfg.world.view(), cfg.rules.coordination_radius);
    let mut world = PredatorPrey::new(&cfg.world, seed);
    let mut scratch = ConditionScratch::default();
    let mut batch = protocol::FactorBatch::default();
    let mut gap = MaxPlusGap { states, ..MaxPlusGap::default() };
    let (grid, mut episode_steps) = (cfg.world.grid(), None::<u32>);
    for _ in 0..states {
        // The next state of the manual policy's hunt (a new episode after a capture or 100 steps).
        match episode_steps {
            Some(k) if k < 100 => {
                let joint = agent::manual::manual_joint_action(&world.observe(0), grid);
                episode_steps = if world.step(&joint[..n]).done { None } else { Some(k + 1) };
            }
            _ => episode_steps = None,
        }
        if episode_steps.is_none() {
            world.reset_random();
            episode_steps = Some(0);
        }
        let mut rules = Vec::new();
        let mut scopes: Vec<Vec<Vec<world::AgentId>>> = vec![Vec::new(); n];
        for (i, c) in compiled.iter().enumerate() {
            let mut buckets = vec![NO_BUCKET; c.patterns()];
            c.matching(&world.observe(i).features_for(&view, world::DerivedFeatures::all(radius)), &mut buckets);
            batch.clear();
            c.condition_into(&buckets, &values[i], &mut batch, &mut scratch);
            for h in &batch.factors {
                let scope = h.agents();
                scopes[i].push(scope.to_vec());
                let len = NUM_ACTIONS.pow(scope.len() as u32);
                for (e, &value) in batch.values[h.offset as usize..][..len].iter().enumerate() {
                    // Row-major over the scope, its last agent fastest.
                    let mut rest = e;
                    let mut actions: Vec<(usize, usize)> = scope
                        .iter()
                        .rev()
                        .map(|&a| {
                            let x = rest % NUM_ACTIONS;
                            rest /= NUM_ACTIONS;
                            (a as usize, x)
                        })
                        .collect();
                    actions.reverse();
                    if !actions.is_empty() {
                        rules.push(ProblemRule { actions, value, owner: Some(i) });
                    }
                }
            }
        }
        // A cycle: more edges than a forest over the agents they join holds.
        let mut parent: Vec<usize> = (0..n).collect();
        fn root(parent: &mut [usize], mut a: usize) -> usize {
            while parent[a] != a {
                parent[a] = parent[parent[a]];
                a = parent[a];
            }
            a
        }
        let mut edges: Vec<(usize, usize)> =
            scopes.iter().flatten().filter(|s| s.len() == 2).map(|s| (s[0] as usize, s[1] as usize)).collect();
        edges.sort_unstable();
        edges.dedup();
        let cyclic = edges.iter().any(|&(a, b)| {
            let (ra, rb) = (root(&mut parent, a), root(&mut parent, b));
            parent[ra] = rb;
            ra == rb
        });
        if !cyclic {
            continue;
        }
        let order = coordinator::schedule::min_degree_order(&scopes);
        let problem = Problem {
            agents: vec![ProblemAgent { actions: NUM_ACTIONS as u8 }; n],
            rules,
            order: Some(order.iter().map(|&a| a as usize).collect()),
        };
        let exact = problem.solve().map_err(|e| anyhow!("VE on a state of {n} predators: {e}"))?;
        let mp = problem
            .solve_max_plus(cfg.learning.max_plus_iterations)
            .map_err(|e| anyhow!("max-plus on a state of {n} predators: {e}"))?;
        if mp.payoff > exact.payoff + 1e-9 * (1.0 + exact.payoff.abs()) {
            return Err(anyhow!("max-plus claims {} above VE's optimum {}", mp.payoff, exact.payoff));
        }
        gap.cyclic += 1;
        let g = (exact.payoff - mp.payoff).max(0.0) / exact.payoff.abs().max(1e-12);
        if g <= 1e-12 {
            gap.optimal += 1;
        }
        gap.gaps.push(g);
    }
    gap.gaps.sort_by(f64::total_cmp);
    Ok(gap)
}

/// The scaling study's experiment: `method` with `n` predators on a `size`×`size` torus seen
/// through `view_radius`, seed 1.
/// The worlds of a scaling study (`scq bench --scale`).
#[derive(Clone, Debug)]
pub struct Scale {
    /// Predator counts.
    pub predators: Vec<u8>,
    /// Grid side.
    pub size: u16,
    /// Instead of `size`: a grid per predator count with about this many cells per predator
    /// (a fixed neighbourhood; see [`Scale::side`]).
    pub cells_per_predator: Option<u32>,
    /// `world.view_radius` (absent: full observation).
    pub view_radius: Option<u32>,
    /// One prey per this many predators (at least one prey); 0: always one prey.
    pub predators_per_prey: u8,
    /// Training step cap (untrained episodes with many predators run long).
    pub max_steps: u32,
    /// How SCQ's pair rules name the partner (`rules.partners`).
    pub partners: agent::generators::Partners,
    /// Also measure every row under `scq launch` (as processes).
    pub launched: bool,
}

impl Scale {
    /// The number of prey with `n` predators.
    pub fn prey(&self, n: u8) -> u8 {
        n.checked_div(self.predators_per_prey).map_or(1, |k| k.clamp(1, world::MAX_PREY as u8))
    }

    /// The grid side with `n` predators: `size`, or with a fixed number of cells per predator
    /// the least side whose square holds that many cells for each.
    pub fn side(&self, n: u8) -> u16 {
        match self.cells_per_predator {
            None => self.size,
            Some(c) => {
                let cells = c as u64 * n as u64;
                let mut side = (cells as f64).sqrt().floor() as u64;
                while side * side < cells {
                    side += 1;
                }
                // Beyond the largest grid, the world's validation says so.
                side.min(u16::MAX as u64) as u16
            }
        }
    }

    /// The torus of the study's headline: one side, or the sides per predator count.
    fn torus(&self) -> String {
        match self.cells_per_predator {
            None => format!("a {0}×{0} torus", self.size),
            Some(c) => {
                let sides: Vec<String> =
                    self.predators.iter().map(|&n| format!("{0}×{0} for {n}", self.side(n))).collect();
                format!("tori of about {c} cells per predator ({})", sides.join(", "))
            }
        }
    }

    /// `n` in the study's tables, with the prey when there are several (and the grid, when it
    /// changes with `n`).
    fn label(&self, n: u8) -> String {
        let mut s = match self.prey(n) {
            1 => n.to_string(),
            k => format!("{n} ({k} prey)"),
        };
        if self.cells_per_predator.is_some() {
            s += &format!(", {0}×{0}", self.side(n));
        }
        s
    }

    /// What the predators see and hunt, for the study's headline.
    fn seen(&self) -> String {
        let mut s = String::new();
        if let Some(r) = self.view_radius {
            s += &format!(", each predator seeing cells within {r} (`world.view_radius = {r}`)");
        }
        if self.predators_per_prey > 0 {
            s += &format!(", one prey per {} predators (`world.prey`)", self.predators_per_prey);
        }
        if self.partners == agent::generators::Partners::Place {
            s += ", pair rules naming the partner by its cell (`rules.partners = \"place\"`)";
        }
        s
    }

    /// The options of `scq bench --scale` that give this study.
    fn flags(&self) -> String {
        let mut s = String::new();
        match self.cells_per_predator {
            Some(c) => s += &format!(" --cells-per-predator {c}"),
            None if self.size != 20 => s += &format!(" --size {}", self.size),
            None => {}
        }
        if let Some(r) = self.view_radius {
            s += &format!(" --view-radius {r}");
        }
        if self.predators_per_prey > 0 {
            s += &format!(" --predators-per-prey {}", self.predators_per_prey);
        }
        if self.partners == agent::generators::Partners::Place {
            s += " --partners place";
        }
        if self.launched {
            s += " --launched";
        }
        s
    }

    /// The experiment of `method` with `n` predators (seed 1).
    fn config(&self, method: &str, n: u8) -> ExperimentConfig {
        let mut cfg = ExperimentConfig { method: method.into(), seed: 1, ..ExperimentConfig::default() };
        cfg.world.predators = n;
        cfg.world.prey = self.prey(n);
        cfg.world.width = self.side(n);
        cfg.world.height = self.side(n);
        cfg.world.view_radius = self.view_radius;
        cfg.rules.partners = self.partners;
        cfg
    }
}

/// One trained cell of the scaling study's learning curves.
struct CurveCell {
    predators: u8,
    label: &'static str,
    /// Why it was not trained (its rules or VE's tables would not fit).
    refused: Option<String>,
    summary: Option<coordinator::results::Summary>,
}

/// The learning half of `scq bench --scale --curves EPISODES`: at every predator count, SCQ with
/// VE (where its tables fit) and with max-plus, independent learners over the whole state (where
/// their rules fit) and over the nearest prey and predator (`rules.il_state = nearest`, at every
/// size), and
/// the manual policy, trained for `episodes` episodes of at most `max_steps` steps (one run,
/// seed 1, tested every tenth of the budget greedily on 50 starts capped at 500 steps). Writes
/// a markdown table of the final capture times (returned) and, with `svg`, one panel of curves
/// per predator count.
pub fn bench_scale_curves(scale: &Scale, episodes: u64, svg: Option<&std::path::Path>) -> Result<String> {
    let (predators, max_steps) = (&scale.predators[..], scale.max_steps);
    use agent::learner::Maximizer;
    use coordinator::plot::Series;
    let scratch = std::env::temp_dir().join(format!("scq-scale-curves-{}", std::process::id()));
    let mut cells = Vec::new();
    let mut panels = Vec::new();
    for &n in predators {
        let mut series = Vec::new();
        use agent::generators::IlState;
        let methods: [(&'static str, &str, Maximizer, IlState); 5] = [
            ("SCQ, VE", "scq", Maximizer::Ve, IlState::Full),
            ("SCQ, max-plus", "scq", Maximizer::MaxPlus, IlState::Full),
            ("IL", "il", Maximizer::Ve, IlState::Full),
            ("IL, nearest", "il", Maximizer::Ve, IlState::Nearest),
            ("manual", "manual", Maximizer::Ve, IlState::Full),
        ];
        for (label, method, maximizer, il_state) in methods {
            let mut cfg = scale.config(method, n);
            cfg.learning.maximizer = maximizer;
            cfg.rules.il_state = il_state;
            // Independent learners' full-state rules grow as cells^n: refused beyond 4 M an agent.
            cfg.rules.max_rules_per_agent = 4_000_000;
            cfg.starts.count = 50;
            cfg.schedule = ScheduleConfig {
                runs: 1,
                episodes: if method == "manual" { 0 } else { episodes },
                test_interval: (episodes / 10).max(1),
                test_repeats: 1,
                test_max_steps: 500,
                train_max_steps: max_steps,
                final_window: 1,
                ..ScheduleConfig::default()
            };
            cfg.validate().map_err(|e| anyhow!("{e}"))?;
            let out = scratch.join(format!("{n}-{method}-{maximizer:?}-{il_state:?}"));
            let trained = crate::experiment::train(&cfg, &out, &crate::experiment::TrainOptions::default());
            let cell = match trained {
                Ok(t) => {
                    let curve = coordinator::results::read_curve_csv(out.join("curve.csv"))?;
                    let mut s = Series::from_curve(label, &curve);
                    if method == "manual" {
                        // One test point; drawn as a level line across the budget.
                        let v = s.values.first().copied().unwrap_or(f64::NAN);
                        s = Series { label: label.into(), episodes: vec![0, episodes], values: vec![v, v] };
                    }
                    series.push(s);
                    println!(
                        "{n} predators, {label}: capture time {:.1} after {} episodes ({:.0} s)",
                        t.summary.final_capture_time_mean, t.summary.episodes, t.summary.wall_seconds
                    );
                    CurveCell { predators: n, label, refused: None, summary: Some(t.summary) }
                }
                Err(e) => {
                    let why = format!("{e:#}");
                    // The refusals say what they would need; keep that part.
                    let short = if let Some(k) = why.find("needs about ") {
                        why[k..].split(", more than").next().unwrap_or("").to_string()
                    } else if let (Some(k), true) = (why.find("phase "), why.contains("too dense")) {
                        // VE refused a step whose tables would not fit.
                        format!("VE refused {}", why[k..].split(" in all").next().unwrap_or(""))
                    } else if let Some(k) = why.find("a table of ") {
                        format!("VE would build {}", why[k..].split(" (").next().unwrap_or(""))
                    } else {
                        why.lines().next().unwrap_or("").chars().take(160).collect()
                    };
                    println!("{n} predators, {label}: not trained ({short})");
                    CurveCell { predators: n, label, refused: Some(short), summary: None }
                }
            };
            let _ = std::fs::remove_dir_all(&out);
            cells.push(cell);
        }
        panels.push((format!("{n} predators"), series));
    }
    let _ = std::fs::remove_dir_all(&scratch);
    let (torus, flag) = (scale.torus(), scale.flags());
    let mut md = format!(
        "\nLearning on {torus}, as above: one run (seed 1) of {episodes} training episodes capped at \
         {max_steps} steps, the greedy policy tested on 50 starts capped at 500 steps (`scq bench --scale{flag} \
         --curves {episodes}`):\n\n| predators | method | rules in all | final capture time | capped test episodes | \
         training steps | wall s |\n|---:|---|---:|---:|---:|---:|---:|\n"
    );
    for c in &cells {
        match (&c.summary, &c.refused) {
            (Some(s), _) => md.push_str(&format!(
                "| {} | {} | {} | {:.1} | {} | {} | {:.0} |\n",
                scale.label(c.predators),
                c.label,
                s.q_values,
                s.final_capture_time_mean,
                s.capped_test_episodes,
                s.training_steps,
                s.wall_seconds
            )),
            (None, why) => md.push_str(&format!(
                "| {} | {} | – | not trained: {} | – | – | – |\n",
                scale.label(c.predators),
                c.label,
                why.as_deref().unwrap_or("").replace('|', "/")
            )),
        }
    }
    if let Some(path) = svg {
        let title = match scale.cells_per_predator {
            None => format!("Capture time while learning, {0}×{0}, by number of predators", scale.size),
            Some(c) => format!("Capture time while learning, {c} cells per predator, by number of predators"),
        };
        let figure = coordinator::plot::panels_svg(&title, &panels, 2, &coordinator::plot::PlotOptions::default())?;
        std::fs::write(path, figure).map_err(|e| anyhow!("{}: {e}", path.display()))?;
        println!("figure: {}", path.display());
    }
    Ok(md)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A report token holds each ring member's two switch counts; one of another length is an
    /// error that says what was expected.
    #[test]
    fn a_ring_report_sums_every_members_switches() -> Result<()> {
        let mut token = vec![RING_REPORT];
        for v in [3u64, 4, 10, 20] {
            token.extend(v.to_le_bytes());
        }
        assert_eq!(ring_switches(&token, 2)?, 37);
        let err = ring_switches(&token[..30], 2).err().map(|e| e.to_string()).unwrap_or_default();
        assert!(err.contains("not 1 + 16 × 2"), "{err}");
        assert_eq!(ring_next(0, 2), protocol::Endpoint::Agent(1));
        assert_eq!(ring_next(1, 2), protocol::Endpoint::Coordinator);
        assert_eq!(ring_endpoint(RING_MEMBERS - 1), protocol::Endpoint::Env);
        Ok(())
    }

    /// The launched message count sums every process's last logged `sent=`, and a log without
    /// one is an error that names it.
    #[test]
    fn messages_sent_sums_the_last_count_of_every_log() -> Result<()> {
        let dir = std::env::temp_dir().join(format!("scq-bench-messages-sent-{}", std::process::id()));
        std::fs::create_dir_all(&dir)?;
        std::fs::write(dir.join("agent-0.log"), "INFO phase sent=3 x\nINFO shutdown phases=2 sent=120 received=7\n")?;
        std::fs::write(dir.join("env-server.log"), "INFO shutdown sent=45\n")?;
        let summed = messages_sent(&dir);
        let no_switches = context_switches(&dir);
        std::fs::write(
            dir.join("agent-0.log"),
            "INFO shutdown sent=120 switches_voluntary=10 switches_involuntary=5\n",
        )?;
        std::fs::write(
            dir.join("env-server.log"),
            "INFO shutdown sent=45 switches_voluntary=2 switches_involuntary=1\n",
        )?;
        let switches = context_switches(&dir);
        std::fs::write(dir.join("coordinator.log"), "INFO started\n")?;
        let missing = messages_sent(&dir);
        std::fs::remove_dir_all(&dir)?;
        assert_eq!(summed?, 165);
        assert_eq!(switches?, 18);
        let e = no_switches.expect_err("logs without switch counts must be refused").to_string();
        assert!(e.contains("switches_voluntary=N"), "{e}");
        let e = missing.expect_err("a log without a count must be refused").to_string();
        assert!(e.contains("coordinator.log") && e.contains("sent=N"), "{e}");
        Ok(())
    }

    /// On the states of 6 predators' hunts (15×15, view 4, partners by place) many graphs have
    /// cycles; max-plus never claims more than VE's optimum, finds it in most of them, and its
    /// median gap is below 1%. On 2 predators there is no cycle to find.
    #[test]
    fn max_plus_comes_close_to_exact_ve_on_the_studys_graphs() -> Result<()> {
        let scale = Scale {
            predators: vec![2, 6],
            size: 15,
            cells_per_predator: None,
            view_radius: Some(4),
            predators_per_prey: 0,
            max_steps: 200,
            partners: agent::generators::Partners::Place,
            launched: false,
        };
        let mut cfg = scale.config("scq", 6);
        cfg.learning.maximizer = agent::learner::Maximizer::MaxPlus;
        let g = max_plus_gap(&cfg, 120, 3)?;
        assert!(g.cyclic >= 20, "{g:?}");
        assert!(g.optimal * 2 > g.cyclic && g.median() < 0.01, "{g:?}");
        assert!(g.gaps.iter().all(|&x| (0.0..1.0).contains(&x)), "{g:?}");
        let two = max_plus_gap(&scale.config("scq", 2), 50, 3)?;
        assert_eq!((two.cyclic, two.states), (0, 50));
        Ok(())
    }

    /// A fixed neighbourhood: the least side whose square holds the cells for every predator.
    #[test]
    fn cells_per_predator_give_the_least_side_that_holds_them() {
        let scale = |cells| Scale {
            predators: vec![2, 4, 8, 16],
            size: 20,
            cells_per_predator: cells,
            view_radius: Some(4),
            predators_per_prey: 4,
            max_steps: 200,
            partners: agent::generators::Partners::Place,
            launched: false,
        };
        let fixed = scale(Some(50));
        let sides: Vec<u16> = fixed.predators.iter().map(|&n| fixed.side(n)).collect();
        assert_eq!(sides, vec![10, 15, 20, 29]);
        assert_eq!(fixed.config("scq", 16).world.width, 29);
        assert!(fixed.flags().contains("--cells-per-predator 50"));
        let one = scale(None);
        assert!(one.predators.iter().all(|&n| one.side(n) == 20));
        assert_eq!(one.config("scq", 16).world.height, 20);
    }
}
