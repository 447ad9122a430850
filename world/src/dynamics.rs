//! One instance of the predator-prey world (paper §7).
//!
//! The API is shaped like a PettingZoo parallel environment: [`PredatorPrey::reset_random`] or
//! [`PredatorPrey::reset_to`] start an episode, [`PredatorPrey::observe`] gives one predator's
//! view, and [`PredatorPrey::step`] executes a joint action.
//!
//! # One step
//!
//! With [`MoveOrder::PredatorsFirst`] (the default) the predators move simultaneously, the
//! move is judged, and then — unless the prey was captured — the prey moves. With
//! [`MoveOrder::PreyFirst`] the prey moves first and the predators are judged against its new
//! cell. The judgement:
//!
//! 1. **Collision.** Two or more predators whose target cells are equal collide (this includes
//!    moving into the cell of a predator that stays; swapping cells is not a collision). Each
//!    gets `collision_reward` and is penalised. A collider that targeted the prey's cell is a
//!    collision, not a capture.
//! 2. **Capture.** The (necessarily single) non-colliding predator that targets the prey's cell
//!    captures it if another non-colliding predator supports it ([`CaptureSupport`]). The mover
//!    and every supporting predator get `capture_reward`; the episode is done.
//! 3. **Unsupported.** A predator moving onto the prey without support gets
//!    `unsupported_reward` and is penalised.
//! 4. Every other predator gets `step_reward`.
//!
//! Penalised predators are re-placed on uniformly random free cells in predator index order
//! (every predator with [`PenaltyReplacement::AllPredators`]): a cell is free if neither the
//! prey, a predator that is not re-placed, nor an already re-placed one is on it. This happens
//! in every step with a penalty, also one with a simultaneous capture (possible from four
//! predators on). With `penalty_ends_episode` a penalty also ends the episode. The prey stays with probability `prey_stay_probability`,
//! otherwise it moves to a uniformly chosen adjacent cell that no predator occupies (staying if
//! there is none).
//!
//! # Several prey (`world.prey`)
//!
//! Each prey is judged on its own by the rule above, in prey order: the non-colliding predator
//! moving onto its cell captures it if another predator adjacent to it supports the move.
//! One predator may support two prey at once. A captured prey leaves the grid; the episode
//! ends when every prey is captured (the last one stays on its cell, under its captor, until
//! the next episode starts, as the one prey of the paper's world does). Rewards: every predator that took part in a capture gets
//! `capture_reward`, except that an unsupported move onto a prey is penalised whatever else
//! the mover did. The prey still on the grid move after the predators (in prey order), each
//! onto a cell without a predator or another prey. With one prey, all of this is the paper's
//! world, draw for draw.
//!
//! All randomness (resets, re-placements, prey moves) comes from the world's own
//! [`ChaCha8Rng`], always drawn in the same order, so a seed determines the whole trajectory.

use std::fmt;

use crate::config::MoveOrder;
use crate::{
    Action, CaptureSupport, ConfigError, Grid, Observation, PenaltyReplacement, Pos, StartConfig, WorldConfig,
    MAX_AGENTS, MAX_PREY,
};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

// Captured prey are a bit mask of a `u32` in `step`.
const _: () = assert!(MAX_PREY <= 32);

/// The prey's four possible moves, in the order its free cells are enumerated.
const PREY_MOVES: [Action; 4] = [Action::North, Action::East, Action::South, Action::West];

/// A piece on the board, for error messages.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Piece {
    /// The prey (`None` in a world of one prey), or prey `k`.
    Prey(Option<u8>),
    /// Predator `i`.
    Predator(u8),
}

impl fmt::Display for Piece {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Piece::Prey(None) => write!(f, "prey"),
            Piece::Prey(Some(k)) => write!(f, "prey {k}"),
            Piece::Predator(i) => write!(f, "predator {i}"),
        }
    }
}

/// A world that cannot be built, or a start configuration that cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WorldError {
    /// The world configuration is invalid.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// A checkpoint's world does not fit this world.
    #[error("world snapshot: {0}")]
    Snapshot(String),
    /// A piece of a start configuration lies outside the grid.
    #[error("{piece} at ({}, {}) is outside the {width}x{height} grid", pos.x, pos.y)]
    OutOfGrid {
        /// The offending piece.
        piece: Piece,
        /// Its cell.
        pos: Pos,
        /// Grid columns.
        width: u16,
        /// Grid rows.
        height: u16,
    },
    /// Two pieces of a start configuration share a cell.
    #[error("{first} and {second} share the cell ({}, {})", pos.x, pos.y)]
    SharedCell {
        /// The earlier piece (prey first, then predators in index order).
        first: Piece,
        /// The later piece.
        second: Piece,
        /// The shared cell.
        pos: Pos,
    },
}

/// What one [`PredatorPrey::step`] did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepOutcome {
    /// Each predator's reward (the first `predators` entries are used, the rest are 0).
    pub rewards: [f64; MAX_AGENTS],
    /// Whether a prey was captured in this step.
    pub captured: bool,
    /// Whether some predator was penalised (collision or unsupported move onto the prey).
    pub penalised: bool,
    /// Whether the episode has ended (the last prey captured, or a penalty with
    /// `penalty_ends_episode`).
    pub done: bool,
}

/// Checks a start configuration against a grid and numbers of prey and predators: every piece
/// in the grid, no two pieces on the same cell.
pub fn validate_start(grid: Grid, prey: usize, predators: usize, start: &StartConfig) -> Result<(), WorldError> {
    let n = predators.min(MAX_AGENTS);
    let k = prey.clamp(1, MAX_PREY);
    let name = |q: usize| Piece::Prey((k > 1).then_some(q as u8));
    let pieces = start.prey[..k]
        .iter()
        .enumerate()
        .map(|(q, &p)| (name(q), p))
        .chain(start.predators[..n].iter().enumerate().map(|(i, &p)| (Piece::Predator(i as u8), p)));
    let mut seen: [(Piece, Pos); MAX_AGENTS + MAX_PREY] = [(Piece::Prey(None), Pos::default()); MAX_AGENTS + MAX_PREY];
    for (k, (piece, pos)) in pieces.enumerate() {
        if pos.x >= grid.width || pos.y >= grid.height {
            return Err(WorldError::OutOfGrid { piece, pos, width: grid.width, height: grid.height });
        }
        if let Some(&(first, _)) = seen[..k].iter().find(|(_, p)| *p == pos) {
            return Err(WorldError::SharedCell { first, second: piece, pos });
        }
        seen[k] = (piece, pos);
    }
    Ok(())
}

/// What changes in a [`PredatorPrey`] as it runs: saved in checkpoints.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct WorldSnapshot {
    /// The cells of the prey still on the grid, in prey order.
    pub prey: Vec<Pos>,
    /// The predators' cells.
    pub predators: Vec<Pos>,
    /// The world's random stream (prey moves, resets).
    pub rng: ChaCha8Rng,
}

/// One predator-prey world: the grid, the prey, the predators and the world's random stream.
#[derive(Clone, Debug, PartialEq)]
pub struct PredatorPrey {
    cfg: WorldConfig,
    grid: Grid,
    n: usize,
    /// The prey still on the grid (the first `alive`), in prey order: a captured prey is
    /// removed and the later ones move up.
    prey: [Pos; MAX_PREY],
    alive: usize,
    predators: [Pos; MAX_AGENTS],
    rng: ChaCha8Rng,
}

impl PredatorPrey {
    /// A world for `cfg` whose random stream is seeded with `seed`.
    ///
    /// The pieces start on a fixed layout (prey `k` on cell `k`, predator `i` on the cell after
    /// the prey's `i`th, in row-major order) without drawing from the random stream; call
    /// [`PredatorPrey::reset_random`] or [`PredatorPrey::reset_to`] to start an episode.
    ///
    /// # Panics
    ///
    /// If `cfg` does not pass [`WorldConfig::validate`]; see [`PredatorPrey::try_new`].
    pub fn new(cfg: &WorldConfig, seed: u64) -> Self {
        match Self::try_new(cfg, seed) {
            Ok(w) => w,
            Err(e) => panic!("invalid world configuration: {e}"),
        }
    }

    /// Like [`PredatorPrey::new`], but returns an error for an invalid configuration.
    pub fn try_new(cfg: &WorldConfig, seed: u64) -> Result<Self, WorldError> {
        cfg.validate("world.")?;
        let grid = cfg.grid();
        let cell = |k: usize| Pos { x: (k % grid.width as usize) as u16, y: (k / grid.width as usize) as u16 };
        let n = cfg.predators as usize;
        let k = cfg.prey as usize;
        let mut prey = [Pos::default(); MAX_PREY];
        for (q, p) in prey[..k].iter_mut().enumerate() {
            *p = cell(q);
        }
        let mut predators = [Pos::default(); MAX_AGENTS];
        for (i, p) in predators[..n].iter_mut().enumerate() {
            *p = cell(k + i);
        }
        Ok(PredatorPrey { cfg: cfg.clone(), grid, n, prey, alive: k, predators, rng: ChaCha8Rng::seed_from_u64(seed) })
    }

    /// The configuration.
    pub fn config(&self) -> &WorldConfig {
        &self.cfg
    }

    /// Everything that changes as the world runs (positions and the random stream), for a
    /// checkpoint.
    pub fn snapshot(&self) -> WorldSnapshot {
        WorldSnapshot {
            prey: self.prey().to_vec(),
            predators: self.predators[..self.n].to_vec(),
            rng: self.rng.clone(),
        }
    }

    /// The world of `cfg` in the state of `snapshot`; refused if the snapshot does not fit `cfg`.
    pub fn from_snapshot(cfg: &WorldConfig, snapshot: WorldSnapshot) -> Result<Self, WorldError> {
        let mut w = Self::try_new(cfg, 0)?;
        if snapshot.predators.len() != w.n {
            return Err(WorldError::Snapshot(format!(
                "{} predators in the snapshot, {} in the world",
                snapshot.predators.len(),
                w.n
            )));
        }
        if !(1..=cfg.prey as usize).contains(&snapshot.prey.len()) {
            return Err(WorldError::Snapshot(format!(
                "{} prey in the snapshot, 1..={} in the world",
                snapshot.prey.len(),
                cfg.prey
            )));
        }
        let start = StartConfig::new(&snapshot.prey, &snapshot.predators);
        // Positions between episodes may be those of a capture (predator on the prey's cell):
        // only check that they are on the grid.
        if snapshot.prey.iter().chain(&start.predators[..w.n]).any(|p| p.x >= w.grid.width || p.y >= w.grid.height) {
            return Err(WorldError::Snapshot("a position off the grid".into()));
        }
        w.prey = start.prey;
        w.alive = snapshot.prey.len();
        w.predators = start.predators;
        w.rng = snapshot.rng;
        Ok(w)
    }

    /// The grid.
    pub fn grid(&self) -> Grid {
        self.grid
    }

    /// Number of predators.
    pub fn num_predators(&self) -> usize {
        self.n
    }

    /// The cells of the prey still on the grid, in prey order.
    pub fn prey(&self) -> &[Pos] {
        &self.prey[..self.alive]
    }

    /// The predators' cells, in index order.
    pub fn predators(&self) -> &[Pos] {
        &self.predators[..self.n]
    }

    /// The current positions as a start configuration (unused slots are default; captured
    /// prey are left out).
    pub fn state(&self) -> StartConfig {
        StartConfig::new(self.prey(), self.predators())
    }

    /// Starts an episode with the prey and the predators on distinct uniformly random cells
    /// (prey first, then predators in index order), drawn from the world's random stream.
    pub fn reset_random(&mut self) {
        self.alive = self.cfg.prey as usize;
        self.prey[0] = random_cell(&mut self.rng, self.grid);
        for q in 1..self.alive {
            self.prey[q] = random_free_cell(&mut self.rng, self.grid, &self.prey[..q], &[]);
        }
        for i in 0..self.n {
            self.predators[i] =
                random_free_cell(&mut self.rng, self.grid, &self.prey[..self.alive], &self.predators[..i]);
        }
    }

    /// Starts an episode from `start`, which must have every piece in the grid and no two on
    /// the same cell; on error the world is unchanged. Draws nothing from the random stream.
    pub fn reset_to(&mut self, start: &StartConfig) -> Result<(), WorldError> {
        validate_start(self.grid, self.cfg.prey as usize, self.n, start)?;
        self.alive = self.cfg.prey as usize;
        self.prey = start.prey;
        self.predators = [Pos::default(); MAX_AGENTS];
        self.predators[..self.n].copy_from_slice(&start.predators[..self.n]);
        Ok(())
    }

    /// Predator `i`'s observation: the offsets from it of the prey still on the grid and of
    /// every predator (its own slot is (0, 0)).
    ///
    /// # Panics
    ///
    /// If `i` is not a predator index.
    pub fn observe(&self, i: usize) -> Observation {
        assert!(i < self.n, "predator {i} does not exist ({} predators)", self.n);
        let me = self.predators[i];
        let mut others = [Default::default(); MAX_AGENTS];
        for (o, &p) in others.iter_mut().zip(&self.predators[..self.n]) {
            *o = self.grid.offset(me, p);
        }
        let mut prey = [Default::default(); MAX_PREY];
        for (o, &p) in prey.iter_mut().zip(self.prey()) {
            *o = self.grid.offset(me, p);
        }
        Observation { me: i as u8, predators: self.n as u8, prey_count: self.alive as u8, prey, others }
    }

    /// Executes one joint action (`actions[i]` is predator `i`'s) and returns the rewards and
    /// what happened; see the [module docs](self) for the rules.
    ///
    /// After a step without capture no predator shares a cell with the prey or with another
    /// predator. After a capture the prey has not moved and the capturing predator stands on
    /// its cell (unless a simultaneous penalty re-placed every predator).
    ///
    /// # Panics
    ///
    /// If `actions` does not hold exactly one action per predator.
    pub fn step(&mut self, actions: &[Action]) -> StepOutcome {
        let n = self.n;
        assert_eq!(actions.len(), n, "one action per predator");
        let grid = self.grid;

        if self.cfg.move_order == MoveOrder::PreyFirst {
            self.move_prey();
        }
        let before = self.predators;

        let mut target = [Pos::default(); MAX_AGENTS];
        for i in 0..n {
            target[i] = grid.step(before[i], actions[i]);
        }

        let mut rewards = [0.0; MAX_AGENTS];
        rewards[..n].fill(self.cfg.step_reward);
        // Bit i: predator i. Masks rather than arrays of MAX_AGENTS flags, which the compiler
        // would otherwise negate and load in full (all 16) for every step of 2 predators.
        let mut penalised = 0u32;

        // 1. Collisions: equal target cells.
        let mut colliding = 0u32;
        for i in 0..n {
            for j in i + 1..n {
                if target[i] == target[j] {
                    colliding |= 1 << i | 1 << j;
                }
            }
        }
        for (i, r) in rewards[..n].iter_mut().enumerate() {
            if colliding >> i & 1 != 0 {
                *r = self.cfg.collision_reward;
            }
        }
        penalised |= colliding;

        // 2./3. For each prey, the non-colliding predator moving onto it (at most one: two
        // would collide), and its support.
        // Bit q: prey q is captured. A penalty dominates: a predator moving onto a prey without
        // support gets the penalty even where it also supports another capture.
        let mut captured = 0u32;
        let staying_needed = self.cfg.capture_support == CaptureSupport::AdjacentAndStaying;
        for q in 0..self.alive {
            let prey = self.prey[q];
            let Some(m) = (0..n).find(|&i| colliding >> i & 1 == 0 && target[i] == prey) else { continue };
            let adjacent = |j: usize| grid.distance(before[j], prey) == 1;
            let supports = |j: usize| {
                j != m && colliding >> j & 1 == 0 && adjacent(j) && (!staying_needed || actions[j] == Action::None)
            };
            for (j, r) in rewards[..n].iter_mut().enumerate() {
                if supports(j) {
                    if penalised >> j & 1 == 0 {
                        *r = self.cfg.capture_reward;
                    }
                    captured |= 1 << q;
                }
            }
            if captured & (1 << q) != 0 {
                rewards[m] = self.cfg.capture_reward;
            } else {
                rewards[m] = self.cfg.unsupported_reward;
                penalised |= 1 << m;
            }
        }
        let any_captured = captured != 0;

        self.predators[..n].copy_from_slice(&target[..n]);

        // Re-placements avoid every prey that was on the grid at the judgement, also one just
        // captured (whose cell the capturing predator holds unless it is re-placed itself).
        let any_penalised = penalised != 0;
        if any_penalised {
            let replace = if self.cfg.penalty_replacement == PenaltyReplacement::AllPredators {
                (1u32 << n) - 1
            } else {
                penalised
            };
            self.replace(replace);
        }

        // Captured prey leave the grid, except the last: it stays on its cell (under its
        // captor) until the next episode, so that the terminal state shows where it ended.
        let all_captured = captured == (1u32 << self.alive) - 1;
        if all_captured {
            self.prey[0] = self.prey[captured.trailing_zeros() as usize];
            self.alive = 1;
        } else if any_captured {
            let mut kept = 0;
            for q in 0..self.alive {
                if captured & (1 << q) == 0 {
                    self.prey[kept] = self.prey[q];
                    kept += 1;
                }
            }
            self.alive = kept;
        }

        if self.cfg.move_order == MoveOrder::PredatorsFirst && !all_captured {
            self.move_prey();
        }

        StepOutcome {
            rewards,
            captured: any_captured,
            penalised: any_penalised,
            done: all_captured || (any_penalised && self.cfg.penalty_ends_episode),
        }
    }

    /// Re-places the predators whose bits are set in `replace`, in index order, on uniformly random cells
    /// not occupied by a prey, a predator that stays, or one already re-placed.
    fn replace(&mut self, replace: u32) {
        let n = self.n;
        let mut occupied = [Pos::default(); MAX_AGENTS];
        let mut k = 0;
        for i in (0..n).filter(|&i| replace >> i & 1 == 0) {
            occupied[k] = self.predators[i];
            k += 1;
        }
        for i in (0..n).filter(|&i| replace >> i & 1 != 0) {
            let p = random_free_cell(&mut self.rng, self.grid, &self.prey[..self.alive], &occupied[..k]);
            self.predators[i] = p;
            occupied[k] = p;
            k += 1;
        }
    }

    /// The moves of the prey still on the grid, in prey order.
    fn move_prey(&mut self) {
        for q in 0..self.alive {
            self.move_one_prey(q);
        }
    }

    /// Prey `q`'s move: stays with `prey_stay_probability`, else moves to a uniformly chosen
    /// adjacent cell without a predator or another prey (stays if there is none). Always draws
    /// the stay coin, then (when moving with a choice) the cell.
    fn move_one_prey(&mut self, q: usize) {
        if self.rng.random_bool(self.cfg.prey_stay_probability) {
            return;
        }
        let mut free = [Pos::default(); PREY_MOVES.len()];
        let mut k = 0;
        for a in PREY_MOVES {
            let c = self.grid.step(self.prey[q], a);
            if !self.predators[..self.n].contains(&c) && (self.alive == 1 || !self.prey[..self.alive].contains(&c)) {
                free[k] = c;
                k += 1;
            }
        }
        if k > 0 {
            self.prey[q] = free[self.rng.random_range(0..k as u32) as usize];
        }
    }
}

/// A uniformly random cell of `grid`.
fn random_cell(rng: &mut ChaCha8Rng, grid: Grid) -> Pos {
    Pos { x: rng.random_range(0..grid.width), y: rng.random_range(0..grid.height) }
}

/// A uniformly random cell of `grid` that is in neither `prey` nor `taken` (rejection
/// sampling; a valid configuration leaves at least half the cells free).
fn random_free_cell(rng: &mut ChaCha8Rng, grid: Grid, prey: &[Pos], taken: &[Pos]) -> Pos {
    loop {
        let c = random_cell(rng, grid);
        if !prey.contains(&c) && !taken.contains(&c) {
            return c;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Offset;
    use std::collections::HashSet;
    use Action::{East, None as Stay, North, South, West};

    fn p(x: u16, y: u16) -> Pos {
        Pos { x, y }
    }

    fn start(prey: Pos, preds: &[Pos]) -> StartConfig {
        StartConfig::new(&[prey], preds)
    }

    fn cfg(n: u8) -> WorldConfig {
        WorldConfig { predators: n, ..WorldConfig::default() }
    }

    /// A world of `cfg` set to the given positions.
    fn world(cfg: &WorldConfig, prey: Pos, preds: &[Pos]) -> PredatorPrey {
        let mut w = PredatorPrey::new(cfg, 7);
        w.reset_to(&start(prey, preds)).expect("valid start");
        w
    }

    /// No predator on the prey, no two predators on a cell.
    fn assert_invariant(w: &PredatorPrey) {
        let ps = w.predators();
        for (i, a) in ps.iter().enumerate() {
            assert_ne!(*a, w.prey()[0], "predator {i} on the prey");
            for (j, b) in ps.iter().enumerate().skip(i + 1) {
                assert_ne!(a, b, "predators {i} and {j} share a cell");
            }
        }
    }

    fn rewards(o: &StepOutcome, n: usize) -> Vec<f64> {
        o.rewards[..n].to_vec()
    }

    #[test]
    fn capture_with_partner_staying() {
        // Fig. 4: prey at (5,5); predator 0 north of it stays, predator 1 east of it moves west.
        let c = cfg(2);
        let mut w = world(&c, p(5, 5), &[p(5, 4), p(6, 5)]);
        let o = w.step(&[Stay, West]);
        assert!(o.captured && o.done && !o.penalised);
        assert_eq!(rewards(&o, 2), vec![37.5, 37.5]);
        assert_eq!(w.prey()[0], p(5, 5), "the prey does not move after a capture");
        assert_eq!(w.predators(), &[p(5, 4), p(5, 5)]);
    }

    #[test]
    fn no_capture_when_partner_moves_away_but_capture_under_adjacent_before() {
        let c = cfg(2);
        let mut w = world(&c, p(5, 5), &[p(5, 4), p(6, 5)]);
        let o = w.step(&[North, West]);
        assert!(!o.captured && !o.done && o.penalised);
        assert_eq!(rewards(&o, 2), vec![-0.5, -5.0]);
        assert_invariant(&w);

        let c = WorldConfig { capture_support: CaptureSupport::AdjacentBefore, ..cfg(2) };
        let mut w = world(&c, p(5, 5), &[p(5, 4), p(6, 5)]);
        let o = w.step(&[North, West]);
        assert!(o.captured && o.done && !o.penalised);
        assert_eq!(rewards(&o, 2), vec![37.5, 37.5]);
    }

    #[test]
    fn adjacent_before_needs_adjacency_before_the_move() {
        // Predator 0 becomes adjacent only by moving: no support.
        let c = WorldConfig { capture_support: CaptureSupport::AdjacentBefore, ..cfg(2) };
        let mut w = world(&c, p(5, 5), &[p(5, 3), p(6, 5)]);
        let o = w.step(&[South, West]);
        assert!(!o.captured && o.penalised);
        assert_eq!(rewards(&o, 2), vec![-0.5, -5.0]);
        assert_invariant(&w);
    }

    #[test]
    fn staying_partner_must_be_adjacent() {
        let c = cfg(2);
        let mut w = world(&c, p(5, 5), &[p(5, 3), p(6, 5)]);
        let o = w.step(&[Stay, West]);
        assert!(!o.captured && o.penalised);
        assert_eq!(rewards(&o, 2), vec![-0.5, -5.0]);
    }

    #[test]
    fn collision_penalises_and_replaces_only_the_colliders() {
        let c = cfg(3);
        let third = p(8, 8);
        let mut cells = [HashSet::new(), HashSet::new()];
        for seed in 0..50 {
            // Predators 0 and 1 both move to (5,5); predator 2 stays far away.
            let mut w = PredatorPrey::new(&c, seed);
            w.reset_to(&start(p(0, 0), &[p(5, 4), p(5, 6), third])).unwrap();
            let o = w.step(&[South, North, Stay]);
            assert!(o.penalised && !o.captured && !o.done);
            assert_eq!(rewards(&o, 3), vec![-50.0, -50.0, -0.5]);
            assert_eq!(w.predators()[2], third, "the bystander is not re-placed");
            assert_invariant(&w);
            for (k, set) in cells.iter_mut().enumerate() {
                set.insert(w.predators()[k]);
            }
        }
        for set in &cells {
            assert!(set.len() > 30, "colliders re-placed on only {} cells", set.len());
        }
    }

    #[test]
    fn collision_with_a_staying_predator() {
        let c = cfg(2);
        let mut w = world(&c, p(0, 0), &[p(5, 5), p(6, 5)]);
        let o = w.step(&[Stay, West]);
        assert!(o.penalised);
        assert_eq!(rewards(&o, 2), vec![-50.0, -50.0]);
        assert_invariant(&w);
    }

    #[test]
    fn collision_replaces_everyone_with_all_predators() {
        let c = WorldConfig { penalty_replacement: PenaltyReplacement::AllPredators, ..cfg(3) };
        // Over many seeds the bystander must sometimes move (it is re-placed at random).
        let mut moved = 0;
        for seed in 0..50 {
            let mut w = PredatorPrey::new(&c, seed);
            w.reset_to(&start(p(0, 0), &[p(5, 4), p(5, 6), p(8, 8)])).unwrap();
            let o = w.step(&[South, North, Stay]);
            assert_eq!(rewards(&o, 3), vec![-50.0, -50.0, -0.5]);
            assert_invariant(&w);
            moved += (w.predators()[2] != p(8, 8)) as u32;
        }
        assert!(moved >= 45, "bystander moved only {moved} times out of 50");
    }

    #[test]
    fn colliding_on_the_prey_is_a_collision_not_a_capture() {
        let c = cfg(3);
        // 0 and 1 both move onto the prey at (5,5); 2 stays adjacent (would support).
        let mut w = world(&c, p(5, 5), &[p(5, 4), p(5, 6), p(4, 5)]);
        let o = w.step(&[South, North, Stay]);
        assert!(!o.captured && o.penalised);
        assert_eq!(rewards(&o, 3), vec![-50.0, -50.0, -0.5]);
        assert_invariant(&w);
    }

    #[test]
    fn colliding_partner_does_not_support() {
        let c = cfg(3);
        // 1 moves onto the prey; 0 stays adjacent but 2 moves into 0's cell.
        let mut w = world(&c, p(5, 5), &[p(5, 4), p(6, 5), p(5, 3)]);
        let o = w.step(&[Stay, West, South]);
        assert!(!o.captured && o.penalised);
        assert_eq!(rewards(&o, 3), vec![-50.0, -5.0, -50.0]);
        assert_invariant(&w);
    }

    #[test]
    fn swapping_cells_is_not_a_collision() {
        let c = cfg(2);
        let mut w = world(&c, p(0, 0), &[p(5, 5), p(6, 5)]);
        let o = w.step(&[East, West]);
        assert!(!o.penalised && !o.done);
        assert_eq!(rewards(&o, 2), vec![-0.5, -0.5]);
        assert_eq!(w.predators(), &[p(6, 5), p(5, 5)]);
    }

    #[test]
    fn following_a_moving_predator_is_not_a_collision() {
        let c = cfg(2);
        let mut w = world(&c, p(0, 0), &[p(5, 5), p(6, 5)]);
        let o = w.step(&[East, East]);
        assert!(!o.penalised);
        assert_eq!(w.predators(), &[p(6, 5), p(7, 5)]);
    }

    #[test]
    fn unsupported_move_onto_the_prey() {
        let c = cfg(2);
        let mut w = world(&c, p(5, 5), &[p(5, 4), p(9, 9)]);
        let o = w.step(&[South, Stay]);
        assert!(o.penalised && !o.captured && !o.done);
        assert_eq!(rewards(&o, 2), vec![-5.0, -0.5]);
        assert_eq!(w.predators()[1], p(9, 9));
        assert_invariant(&w);
    }

    #[test]
    fn penalty_ends_episode() {
        let c = WorldConfig { penalty_ends_episode: true, ..cfg(2) };
        let mut w = world(&c, p(5, 5), &[p(5, 4), p(9, 9)]);
        let o = w.step(&[South, Stay]);
        assert!(o.penalised && o.done && !o.captured);

        let mut w = world(&c, p(0, 0), &[p(5, 5), p(6, 5)]);
        let o = w.step(&[East, Stay]);
        assert!(o.penalised && o.done && !o.captured);

        // Without a penalty the episode goes on.
        let mut w = world(&c, p(0, 0), &[p(5, 5), p(7, 5)]);
        assert!(!w.step(&[Stay, Stay]).done);
    }

    fn prey_first(n: u8) -> WorldConfig {
        WorldConfig { move_order: MoveOrder::PreyFirst, prey_stay_probability: 0.0, ..cfg(n) }
    }

    #[test]
    fn prey_first_judges_against_the_new_cell() {
        // The prey at (5,5) is blocked north, east and south, so it always moves west to (4,5).
        // Predator 3 (north of (4,5)) moves onto the new cell; predator 4 (west of it) stays.
        let preds = [p(5, 4), p(6, 5), p(5, 6), p(4, 4), p(3, 5)];
        let acts = [Stay, Stay, Stay, South, Stay];
        let mut w = world(&prey_first(5), p(5, 5), &preds);
        let o = w.step(&acts);
        assert_eq!(w.prey()[0], p(4, 5));
        assert!(o.captured && o.done);
        assert_eq!(rewards(&o, 5), vec![-0.5, -0.5, -0.5, 37.5, 37.5]);

        // Predators first: predator 3 lands next to the prey, which is then boxed in and stays.
        let c = WorldConfig { move_order: MoveOrder::PredatorsFirst, ..prey_first(5) };
        let mut w = world(&c, p(5, 5), &preds);
        let o = w.step(&acts);
        assert!(!o.captured && !o.penalised);
        assert_eq!(w.prey()[0], p(5, 5));
        assert_eq!(rewards(&o, 5), vec![-0.5; 5]);
    }

    #[test]
    fn prey_first_escapes_a_capture() {
        // Predator 0 moves onto the prey's old cell with two staying partners adjacent to it.
        let preds = [p(5, 4), p(6, 5), p(5, 6), p(9, 9)];
        let acts = [South, Stay, Stay, Stay];
        let mut w = world(&prey_first(4), p(5, 5), &preds);
        let o = w.step(&acts);
        assert_eq!(w.prey()[0], p(4, 5));
        assert!(!o.captured && !o.penalised);
        assert_eq!(rewards(&o, 4), vec![-0.5; 4]);
        assert_eq!(w.predators()[0], p(5, 5));
        assert_invariant(&w);

        let c = WorldConfig { move_order: MoveOrder::PredatorsFirst, ..prey_first(4) };
        let mut w = world(&c, p(5, 5), &preds);
        let o = w.step(&acts);
        assert!(o.captured);
        assert_eq!(rewards(&o, 4), vec![37.5, 37.5, 37.5, -0.5]);
    }

    #[test]
    fn prey_never_moves_onto_a_predator() {
        let c = WorldConfig { prey_stay_probability: 0.0, ..cfg(3) };
        // Surrounded on three sides: must go west.
        for seed in 0..20 {
            let mut w = PredatorPrey::new(&c, seed);
            w.reset_to(&start(p(5, 5), &[p(5, 4), p(6, 5), p(5, 6)])).unwrap();
            w.step(&[Stay, Stay, Stay]);
            assert_eq!(w.prey()[0], p(4, 5));
        }
        // Surrounded on all four sides: stays.
        let c4 = WorldConfig { prey_stay_probability: 0.0, ..cfg(4) };
        let mut w = world(&c4, p(5, 5), &[p(5, 4), p(6, 5), p(5, 6), p(4, 5)]);
        let o = w.step(&[Stay, Stay, Stay, Stay]);
        assert!(!o.captured);
        assert_eq!(w.prey()[0], p(5, 5));
        // Random play: invariant holds after every step.
        let c = cfg(4);
        let mut w = PredatorPrey::new(&c, 3);
        w.reset_random();
        let mut r = ChaCha8Rng::seed_from_u64(11);
        for _ in 0..20_000 {
            let mut a = [Stay; 4];
            for x in &mut a {
                *x = Action::ALL[r.random_range(0..5u32) as usize];
            }
            let o = w.step(&a);
            if o.captured {
                w.reset_random();
            } else {
                assert_invariant(&w);
            }
        }
    }

    #[test]
    fn the_prey_moves_to_a_neighbour_or_stays() {
        let c = cfg(2);
        let mut w = PredatorPrey::new(&c, 5);
        w.reset_to(&start(p(5, 5), &[p(0, 0), p(9, 0)])).unwrap();
        let mut stays = 0;
        let mut seen = HashSet::new();
        for _ in 0..4000 {
            let before = w.prey()[0];
            w.step(&[Stay, Stay]);
            let d = w.grid().distance(before, w.prey()[0]);
            assert!(d <= 1);
            stays += (d == 0) as u32;
            seen.insert(w.grid().offset(before, w.prey()[0]));
            w.reset_to(&start(p(5, 5), &[p(0, 0), p(9, 0)])).unwrap();
        }
        assert_eq!(seen.len(), 5);
        let frac = stays as f64 / 4000.0;
        assert!((frac - 0.2).abs() < 0.03, "stay fraction {frac}");
    }

    fn three_or_four_capture(n: u8) {
        let c = cfg(n);
        // Prey (5,5); predator 0 north, stays (helper); predator 1 east, moves west (mover);
        // predator 2 far away (no help); predator 3 (if any) adjacent south but moving away.
        let mut preds = vec![p(5, 4), p(6, 5), p(0, 0)];
        let mut acts = vec![Stay, West, Stay];
        if n == 4 {
            preds.push(p(5, 6));
            acts.push(South);
        }
        let mut w = world(&c, p(5, 5), &preds);
        let o = w.step(&acts);
        assert!(o.captured && o.done);
        let mut want = vec![37.5, 37.5, -0.5];
        if n == 4 {
            want.push(-0.5);
        }
        assert_eq!(rewards(&o, n as usize), want);
    }

    #[test]
    fn three_predator_capture() {
        three_or_four_capture(3);
    }

    #[test]
    fn four_predator_capture() {
        three_or_four_capture(4);
    }

    #[test]
    fn every_staying_adjacent_predator_helps() {
        let c = cfg(4);
        let mut w = world(&c, p(5, 5), &[p(5, 4), p(6, 5), p(5, 6), p(0, 0)]);
        let o = w.step(&[Stay, West, Stay, Stay]);
        assert!(o.captured);
        assert_eq!(rewards(&o, 4), vec![37.5, 37.5, 37.5, -0.5]);
    }

    #[test]
    fn capture_and_collision_in_one_step() {
        let c = cfg(4);
        let mut w = world(&c, p(5, 5), &[p(5, 4), p(6, 5), p(0, 0), p(1, 0)]);
        let o = w.step(&[Stay, West, East, Stay]);
        assert!(o.captured && o.penalised && o.done);
        assert_eq!(rewards(&o, 4), vec![37.5, 37.5, -50.0, -50.0]);
        assert_eq!(&w.predators()[..2], &[p(5, 4), p(5, 5)]);
        assert_ne!(w.predators()[2], w.predators()[3], "the colliders are re-placed");
    }

    proptest::proptest! {
        #[test]
        fn invariant_holds_under_every_option(
            seed in 0u64..1000,
            n in 2u8..=8,
            prey_first in proptest::bool::ANY,
            before in proptest::bool::ANY,
            all in proptest::bool::ANY,
            acts in proptest::collection::vec(0usize..5, 8 * 200),
        ) {
            let c = WorldConfig {
                predators: n,
                width: 6,
                height: 5,
                move_order: if prey_first { MoveOrder::PreyFirst } else { MoveOrder::PredatorsFirst },
                capture_support: if before { CaptureSupport::AdjacentBefore } else { CaptureSupport::AdjacentAndStaying },
                penalty_replacement: if all { PenaltyReplacement::AllPredators } else { PenaltyReplacement::Offenders },
                ..WorldConfig::default()
            };
            let mut w = PredatorPrey::new(&c, seed);
            w.reset_random();
            for a in acts.chunks(8) {
                let a: Vec<Action> = a[..n as usize].iter().map(|&k| Action::ALL[k]).collect();
                let o = w.step(&a);
                proptest::prop_assert!(o.rewards[n as usize..].iter().all(|&r| r == 0.0));
                proptest::prop_assert_eq!(o.done, o.captured);
                if o.captured {
                    w.reset_random();
                } else {
                    assert_invariant(&w);
                }
            }
        }
    }

    #[test]
    fn capture_across_the_wrap() {
        let c = cfg(2);
        let mut w = world(&c, p(0, 0), &[p(9, 0), p(0, 9)]);
        let o = w.step(&[East, Stay]);
        assert!(o.captured);
        assert_eq!(rewards(&o, 2), vec![37.5, 37.5]);
    }

    #[test]
    fn same_seed_same_trajectory() {
        let run = |seed: u64| {
            let c = WorldConfig { predators: 3, ..WorldConfig::default() };
            let mut w = PredatorPrey::new(&c, seed);
            let mut r = ChaCha8Rng::seed_from_u64(99);
            w.reset_random();
            let mut trace = Vec::new();
            for _ in 0..2000 {
                let a: Vec<Action> = (0..3).map(|_| Action::ALL[r.random_range(0..5u32) as usize]).collect();
                let o = w.step(&a);
                trace.push((w.state(), o.rewards, o.done));
                if o.done {
                    w.reset_random();
                }
            }
            trace
        };
        assert_eq!(run(1), run(1));
        assert_ne!(run(1), run(2));
    }

    #[test]
    fn reset_to_validates() {
        let c = cfg(2);
        let mut w = PredatorPrey::new(&c, 0);
        let before = w.state();
        assert_eq!(
            w.reset_to(&start(p(10, 0), &[p(1, 1), p(2, 2)])),
            Err(WorldError::OutOfGrid { piece: Piece::Prey(None), pos: p(10, 0), width: 10, height: 10 })
        );
        assert!(matches!(
            w.reset_to(&start(p(0, 0), &[p(1, 1), p(2, 10)])),
            Err(WorldError::OutOfGrid { piece: Piece::Predator(1), .. })
        ));
        let e = w.reset_to(&start(p(0, 0), &[p(1, 1), p(1, 1)])).unwrap_err();
        assert_eq!(e, WorldError::SharedCell { first: Piece::Predator(0), second: Piece::Predator(1), pos: p(1, 1) });
        assert_eq!(e.to_string(), "predator 0 and predator 1 share the cell (1, 1)");
        assert!(matches!(
            w.reset_to(&start(p(3, 3), &[p(3, 3), p(1, 1)])),
            Err(WorldError::SharedCell { first: Piece::Prey(_), .. })
        ));
        assert_eq!(w.state(), before, "a rejected start changes nothing");
        // Unused slots are ignored.
        let mut s = start(p(0, 0), &[p(1, 1), p(2, 2)]);
        s.predators[5] = p(0, 0);
        assert!(w.reset_to(&s).is_ok());
        assert_eq!(w.state().predators[5], Pos::default());
    }

    #[test]
    fn invalid_config_is_an_error() {
        let c = WorldConfig { predators: crate::MAX_AGENTS as u8 + 1, ..WorldConfig::default() };
        assert!(matches!(PredatorPrey::try_new(&c, 0), Err(WorldError::Config(_))));
    }

    #[test]
    fn reset_random_places_on_distinct_cells() {
        let c = cfg(8);
        let mut w = PredatorPrey::new(&c, 4);
        for _ in 0..1000 {
            w.reset_random();
            assert_invariant(&w);
            assert!(validate_start(w.grid(), 1, 8, &w.state()).is_ok());
        }
    }

    #[test]
    fn observations_cover_every_relative_position() {
        let c = cfg(2);
        let g = c.grid();
        let mut w = PredatorPrey::new(&c, 2024);
        let mut prey = HashSet::new();
        let mut other = HashSet::new();
        let mut joint = HashSet::new();
        for _ in 0..300_000 {
            w.reset_random();
            for i in 0..2 {
                let o = w.observe(i);
                assert_eq!((o.me, o.predators), (i as u8, 2));
                assert_eq!(o.others[i], Offset::default());
                assert_eq!(g.apply(w.predators()[i], o.prey[0]), w.prey()[0]);
                let j = 1 - i;
                assert_eq!(g.apply(w.predators()[i], o.others[j]), w.predators()[j]);
                prey.insert(o.prey[0]);
                other.insert(o.others[j]);
                joint.insert((o.prey[0], o.others[j]));
            }
        }
        assert_eq!(prey.len(), 99, "the prey is never on the observer's cell");
        assert_eq!(other.len(), 99);
        // For each of the 99 prey offsets, the other predator takes 98 values.
        assert_eq!(joint.len(), 99 * 98);
        let fixed = Offset { dx: 1, dy: 0 };
        assert_eq!(joint.iter().filter(|(p, _)| *p == fixed).count(), 98);
    }

    /// A world of `cfg` (with `prey.len()` prey) set to the given positions.
    fn several(cfg: &WorldConfig, prey: &[Pos], preds: &[Pos]) -> PredatorPrey {
        let cfg = WorldConfig { prey: prey.len() as u8, ..cfg.clone() };
        let mut w = PredatorPrey::new(&cfg, 7);
        w.reset_to(&StartConfig::new(prey, preds)).expect("valid start");
        w
    }

    #[test]
    fn a_captured_prey_leaves_the_grid_and_the_episode_ends_with_the_last() {
        // Prey 0 at (5,5) with predators 0 (moving in from the west) and 1 (north of it,
        // staying); prey 1 far away at (1,8) between predators 2 and 3.
        let c = WorldConfig { prey_stay_probability: 1.0, ..cfg(4) };
        let mut w = several(&c, &[p(5, 5), p(1, 8)], &[p(4, 5), p(5, 4), p(1, 7), p(1, 9)]);
        let out = w.step(&[East, Stay, Stay, Stay]);
        assert!(out.captured && !out.done && !out.penalised);
        assert_eq!(out.rewards[..4], [37.5, 37.5, -0.5, -0.5]);
        assert_eq!(w.prey(), &[p(1, 8)], "prey 0 is off the grid, prey 1 is left");
        assert_eq!(w.observe(3).prey_count, 1);
        assert_eq!(w.observe(3).prey[0], Offset { dx: 0, dy: -1 });
        // Predator 3 moves onto prey 1 with 2's support: the last prey ends the episode.
        let out = w.step(&[Stay, Stay, Stay, North]);
        assert!(out.captured && out.done);
        assert_eq!(out.rewards[..4], [-0.5, -0.5, 37.5, 37.5]);
        assert_eq!(w.prey(), &[p(1, 8)], "the last prey stays under its captor");
        assert_eq!(w.predators()[3], p(1, 8));
    }

    #[test]
    fn one_predator_supports_two_captures_at_once() {
        // Predator 1 at (5,5) stays between prey 0 (5,4) and prey 1 (5,6); predators 0 and 2
        // move onto them.
        let c = WorldConfig { prey_stay_probability: 1.0, ..cfg(3) };
        let mut w = several(&c, &[p(5, 4), p(5, 6)], &[p(4, 4), p(5, 5), p(6, 6)]);
        let out = w.step(&[East, Stay, West]);
        assert!(out.captured && out.done && !out.penalised);
        assert_eq!(out.rewards[..3], [37.5, 37.5, 37.5]);
        assert_eq!(w.prey(), &[p(5, 4)], "of two caught at once, the first stays on the grid");
    }

    #[test]
    fn an_unsupported_move_onto_one_prey_is_penalised_beside_a_capture() {
        let c = WorldConfig { prey_stay_probability: 1.0, ..cfg(3) };
        // Predator 0 captures prey 0 with 1's support; predator 2 moves onto prey 1 alone.
        let mut w = several(&c, &[p(5, 5), p(1, 1)], &[p(4, 5), p(5, 4), p(0, 1)]);
        let out = w.step(&[East, Stay, East]);
        assert!(out.captured && out.penalised && !out.done);
        assert_eq!(out.rewards[..3], [37.5, 37.5, -5.0]);
        assert_eq!(w.prey(), &[p(1, 1)]);
        assert_ne!(w.predators()[2], p(1, 1), "the offender is re-placed off the prey");
    }

    #[test]
    fn several_prey_start_apart_and_never_share_a_cell() {
        let c = WorldConfig { predators: 6, prey: 4, width: 7, height: 7, ..WorldConfig::default() };
        let mut w = PredatorPrey::new(&c, 3);
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        for _ in 0..200 {
            w.reset_random();
            assert_eq!(w.prey().len(), 4);
            for _ in 0..30 {
                let mut cells: Vec<Pos> = w.prey().to_vec();
                cells.extend(w.predators());
                let distinct: HashSet<Pos> = cells.iter().copied().collect();
                assert_eq!(distinct.len(), cells.len(), "two pieces share a cell: {cells:?}");
                let o = w.observe(2);
                assert_eq!(o.prey_count as usize, w.prey().len());
                for (q, &at) in w.prey().iter().enumerate() {
                    assert_eq!(w.grid().apply(w.predators()[2], o.prey[q]), at, "prey {q} seen in world order");
                }
                let acts: Vec<Action> = (0..6).map(|_| Action::ALL[rng.random_range(0..5usize)]).collect();
                if w.step(&acts).done {
                    break;
                }
            }
        }
    }

    #[test]
    fn a_start_with_two_prey_on_one_cell_is_refused() {
        let e = validate_start(
            Grid { width: 10, height: 10 },
            2,
            2,
            &StartConfig::new(&[p(1, 1), p(1, 1)], &[p(2, 2), p(3, 3)]),
        );
        assert_eq!(
            e,
            Err(WorldError::SharedCell { first: Piece::Prey(Some(0)), second: Piece::Prey(Some(1)), pos: p(1, 1) })
        );
        assert_eq!(e.unwrap_err().to_string(), "prey 0 and prey 1 share the cell (1, 1)");
    }
}
