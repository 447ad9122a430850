//! What a predator observes, and the features that value rules condition on.
//!
//! A predator sees the prey and every other predator relative to itself. Rules condition on
//! *features*: `prey` (the prey's offset; with several prey, the nearest one's), `pred<j>`
//! (predator j's offset) and the derived boolean `coordinated`. Offsets are encoded by the
//! predator's [`View`]: with full observation (the paper's) by [`Grid::offset_index`]; with a view radius, the cells within it are told
//! apart and everything beyond is only a coarse direction, so that the features' domains, and
//! the rule sets over them, do not grow with the grid.

use serde::{Deserialize, Serialize};

use crate::grid::{Grid, Offset};
use crate::{AgentId, MAX_AGENTS, MAX_PREY};

/// A value that a feature does not have (e.g. the observer's own `pred<self>` slot).
pub const NO_VALUE: u16 = u16::MAX;

/// How a predator's features encode offsets: every cell of the grid apart (full observation,
/// the paper's), or only the cells within a Manhattan view radius, with anything farther
/// reduced to one of four coarse directions (east, west, south, north of the observer, by the
/// larger displacement; east and west win ties).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct View {
    grid: Grid,
    radius: Option<u32>,
    /// With a radius: the feature value of every offset, by [`Grid::offset_index`].
    value_of: Vec<u16>,
    /// How many cells are within the view (all of them with full observation).
    visible: u32,
}

/// Number of coarse directions a [`View`] tells apart beyond its radius.
pub const VIEW_DIRECTIONS: u32 = 4;

impl View {
    /// The paper's full observation of `grid`.
    pub fn full(grid: Grid) -> View {
        View { grid, radius: None, value_of: Vec::new(), visible: grid.cells() as u32 }
    }

    /// A view of `grid` within Manhattan `radius` (`None`: full observation). The visible
    /// cells keep their [`Grid::offset_index`] order.
    pub fn new(grid: Grid, radius: Option<u32>) -> View {
        let Some(r) = radius else { return View::full(grid) };
        let mut value_of = vec![0u16; grid.cells()];
        let mut visible = 0u32;
        for i in 0..grid.cells() as u16 {
            if Grid::manhattan(grid.offset_from_index(i)) <= r {
                value_of[i as usize] = visible as u16;
                visible += 1;
            }
        }
        for i in 0..grid.cells() as u16 {
            let off = grid.offset_from_index(i);
            if Grid::manhattan(off) > r {
                value_of[i as usize] = (visible + Self::direction(off)) as u16;
            }
        }
        View { grid, radius, value_of, visible }
    }

    fn direction(off: Offset) -> u32 {
        if off.dx.unsigned_abs() >= off.dy.unsigned_abs() {
            if off.dx > 0 {
                0
            } else {
                1
            }
        } else if off.dy > 0 {
            2
        } else {
            3
        }
    }

    /// The grid seen.
    pub fn grid(&self) -> Grid {
        self.grid
    }

    /// The view radius (`None`: full observation).
    pub fn radius(&self) -> Option<u32> {
        self.radius
    }

    /// The feature value of an offset of the grid.
    #[inline]
    pub fn value(&self, off: Offset) -> u16 {
        let i = self.grid.offset_index(off);
        if self.radius.is_none() {
            i
        } else {
            self.value_of[i as usize]
        }
    }

    /// How many values are visible cells (they come first; the directions follow).
    pub fn value_count_visible(&self) -> u16 {
        self.visible as u16
    }

    /// Whether an offset is within the view.
    pub fn sees(&self, off: Offset) -> bool {
        self.radius.is_none_or(|r| Grid::manhattan(off) <= r)
    }

    /// Number of values an offset feature takes: the visible cells, and with a radius the
    /// directions beyond it.
    pub fn domain(&self) -> u32 {
        if self.visible == self.grid.cells() as u32 {
            self.visible
        } else {
            self.visible + VIEW_DIRECTIONS
        }
    }
}

/// A feature a value rule can condition on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum Feature {
    /// The prey's offset from the observer; with several prey, that of the nearest one still on
    /// the grid (the lowest-numbered among equally near ones).
    Prey,
    /// Predator `j`'s offset from the observer.
    Predator(AgentId),
    /// Whether the observer is in a coordinated state with some other predator: the toroidal
    /// Manhattan distance between them is ≤ r, or both are within r of the prey (paper §7, r=2;
    /// with several prey, of the same prey).
    Coordinated,
    /// The offset of the other predator nearest to the observer (the lowest-numbered among
    /// equally near ones), whichever it is: what an independent learner that sees one
    /// neighbour sees (`rules.il_state = nearest`). With two predators, the other one.
    NearestPredator,
}

/// Number of feature slots in a [`FeatureVec`].
pub const FEATURE_SLOTS: usize = MAX_AGENTS + 3;

impl Feature {
    /// The slot of this feature in a [`FeatureVec`].
    pub fn slot(self) -> usize {
        match self {
            Feature::Prey => 0,
            Feature::Predator(j) => 1 + j as usize,
            Feature::Coordinated => 1 + MAX_AGENTS,
            Feature::NearestPredator => 2 + MAX_AGENTS,
        }
    }

    /// Number of values the feature takes through `view`.
    pub fn domain(self, view: &View) -> u32 {
        match self {
            Feature::Prey | Feature::Predator(_) | Feature::NearestPredator => view.domain(),
            Feature::Coordinated => 2,
        }
    }

    /// Name used in rule files: `prey`, `pred1`, `coordinated`, `nearest_pred`.
    pub fn name(self) -> String {
        match self {
            Feature::Prey => "prey".into(),
            Feature::Predator(j) => format!("pred{j}"),
            Feature::Coordinated => "coordinated".into(),
            Feature::NearestPredator => "nearest_pred".into(),
        }
    }

    /// Parses [`Feature::name`].
    pub fn parse(s: &str) -> Option<Feature> {
        match s {
            "prey" => Some(Feature::Prey),
            "coordinated" => Some(Feature::Coordinated),
            "nearest_pred" => Some(Feature::NearestPredator),
            _ => {
                s.strip_prefix("pred")?.parse::<u8>().ok().filter(|j| (*j as usize) < MAX_AGENTS).map(Feature::Predator)
            }
        }
    }
}

/// The feature values of one observation, indexed by [`Feature::slot`].
pub type FeatureVec = [u16; FEATURE_SLOTS];

/// One predator's observation: the prey's and the other predators' offsets from it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[repr(C)]
pub struct Observation {
    /// The observer.
    pub me: AgentId,
    /// Number of predators.
    pub predators: u8,
    /// Number of prey still on the grid, 1..=[`MAX_PREY`].
    pub prey_count: u8,
    /// Offsets of the prey still on the grid, in the world's prey order (the first
    /// `prey_count` are used), so that every predator names the same prey alike.
    pub prey: [Offset; MAX_PREY],
    /// Offsets of every predator (own slot is (0,0)).
    pub others: [Offset; MAX_AGENTS],
}

impl Default for Observation {
    /// Observer 0 of 0 predators, with one prey on its cell.
    fn default() -> Self {
        Observation {
            me: 0,
            predators: 0,
            prey_count: 1,
            prey: [Offset::default(); MAX_PREY],
            others: [Offset::default(); MAX_AGENTS],
        }
    }
}

impl Observation {
    /// An observation of a world with one prey, at offset `prey`.
    pub fn with_prey(me: AgentId, predators: u8, prey: Offset) -> Observation {
        let mut o = Observation { me, predators, ..Default::default() };
        o.prey[0] = prey;
        o
    }

    /// The offsets of the prey still on the grid, in the world's order.
    #[inline]
    pub fn prey(&self) -> &[Offset] {
        &self.prey[..self.prey_count as usize]
    }

    /// The offset of the nearest prey (Manhattan on the torus; the lowest-numbered of equally
    /// near ones): the one the `prey` feature and the coordination test read.
    #[inline]
    pub fn nearest_prey(&self) -> Offset {
        self.nearest_by(Grid::manhattan)
    }

    /// The prey with the least `distance` (the lowest-numbered of equally near ones).
    #[inline]
    fn nearest_by(&self, distance: impl Fn(Offset) -> u32) -> Offset {
        let mut best = self.prey[0];
        if self.prey_count > 1 {
            let mut best_d = distance(best);
            for &p in self.prey().iter().skip(1) {
                let d = distance(p);
                if d < best_d {
                    (best, best_d) = (p, d);
                }
            }
        }
        best
    }

    /// Checks an observation that came in a message: the observer and the predator count are
    /// in range and every offset is one of the grid's.
    #[inline]
    pub fn validate(&self, grid: Grid) -> Result<(), String> {
        // Every observation of a step is checked on arrival: the check is inlined where it is
        // made, and only a failing one goes on to find what is wrong.
        let n = self.predators as usize;
        let counts_ok =
            n != 0 && n <= MAX_AGENTS && (self.me as usize) < n && (1..=MAX_PREY).contains(&(self.prey_count as usize));
        if counts_ok
            && self.prey().iter().chain(&self.others[..n]).fold(true, |all, o| all & grid.is_offset(*o))
            && self.others[self.me as usize] == Offset::default()
        {
            return Ok(());
        }
        self.why_invalid(grid)
    }

    /// What [`Observation::validate`] found wrong (`Ok` if nothing).
    #[cold]
    #[inline(never)]
    fn why_invalid(&self, grid: Grid) -> Result<(), String> {
        let n = self.predators as usize;
        if n == 0 || n > MAX_AGENTS || self.me as usize >= n {
            return Err(format!("observer {} among {} predators", self.me, self.predators));
        }
        if !(1..=MAX_PREY).contains(&(self.prey_count as usize)) {
            return Err(format!("{} prey is not in 1..={MAX_PREY}", self.prey_count));
        }
        let all = self.prey().iter().chain(&self.others[..n]);
        if let Some(off) = crate::first_not_ok(all, |o| grid.is_offset(**o)) {
            return Err(format!("offset ({}, {}) is not on the {}×{} grid", off.dx, off.dy, grid.width, grid.height));
        }
        let own = self.others[self.me as usize];
        if own != Offset::default() {
            return Err(format!("the observer's own offset is ({}, {}), not (0, 0)", own.dx, own.dy));
        }
        Ok(())
    }

    /// The offset (from the observer) of the prey nearest to predator `i` (the lowest-numbered
    /// of equally near ones); for the observer itself, [`Observation::nearest_prey`].
    #[inline]
    pub fn nearest_prey_to(&self, grid: Grid, i: AgentId) -> Offset {
        let pi = self.others[i as usize];
        self.nearest_by(|p| Grid::manhattan(grid.sub(p, pi)))
    }

    /// Whether predators `i` and `j` (both seen from this observer) are in a coordinated
    /// state: distance ≤ r between them, or both within r of the prey. With several prey,
    /// "the prey" is the one nearest to the lower-numbered of the two: the pair's coordination
    /// rules belong to that predator and see its nearest prey, so every predator judges a pair
    /// as its rules do (no state is left without an active rule).
    pub fn pair_coordinated(&self, grid: Grid, i: AgentId, j: AgentId, radius: u32) -> bool {
        let pi = self.others[i as usize];
        let pj = self.others[j as usize];
        let d_ij = Grid::manhattan(grid.sub(pj, pi));
        if d_ij <= radius {
            return true;
        }
        let prey = self.nearest_prey_to(grid, i.min(j));
        Grid::manhattan(grid.sub(prey, pi)) <= radius && Grid::manhattan(grid.sub(prey, pj)) <= radius
    }

    /// Whether the observer is coordinated with any other predator. For an observation that
    /// [`Observation::validate`] accepts (every one the world makes): its offsets are centred and
    /// its own is (0, 0), so an offset's length is the distance from the observer.
    pub fn coordinated(&self, grid: Grid, radius: u32) -> bool {
        self.coordinated_given(grid, radius, self.nearest_prey())
    }

    /// [`Observation::coordinated`] given the observer's [`Observation::nearest_prey`] (the
    /// features have it already).
    #[inline]
    fn coordinated_given(&self, grid: Grid, radius: u32, nearest_prey: Offset) -> bool {
        // [`Observation::pair_coordinated`] for every pair with me, sharing its work: a pair
        // coordinated by a prey needs that prey within `radius` of me, so without any such
        // prey only the pairs' own distances count; and the pairs with higher-numbered
        // predators all judge by the prey nearest to me. Every pair gets the same answer.
        debug_assert_eq!(self.validate(grid), Ok(()));
        let me = self.me;
        let near = |p: Offset| Grid::manhattan(p) <= radius;
        let some_prey_near = self.prey().iter().any(|&p| near(p));
        let my_prey = if some_prey_near { nearest_prey } else { Offset::default() };
        let my_prey_near = some_prey_near && near(my_prey);
        (0..self.predators).filter(|&j| j != me).any(|j| {
            let pj = self.others[j as usize];
            let d = Grid::manhattan(pj);
            if d <= radius {
                return true;
            }
            // A prey within `radius` of both is at most 2 × `radius` from each (the torus's
            // Manhattan distance is a metric), so a pair farther apart needs no prey search.
            if !some_prey_near || d > 2 * radius {
                return false;
            }
            let (prey_near_me, prey) = if j > me {
                (my_prey_near, my_prey)
            } else {
                let prey = self.nearest_prey_to(grid, j);
                (near(prey), prey)
            };
            prey_near_me && Grid::manhattan(grid.sub(prey, pj)) <= radius
        })
    }

    /// The feature vector rules condition on, with full observation (every feature).
    pub fn features(&self, grid: Grid, radius: u32) -> FeatureVec {
        self.features_for(&View::full(grid), DerivedFeatures::all(radius))
    }

    /// The feature vector through `view`, with the derived features `derived` asks for (the
    /// others are [`NO_VALUE`]): for rule sets that never read [`Feature::Coordinated`] it is
    /// the dearest feature to compute, and [`Feature::NearestPredator`] is one more pass over
    /// the predators. `coordinated` and the nearest predator are judged on the exact offsets.
    #[inline]
    pub fn features_for(&self, view: &View, derived: DerivedFeatures) -> FeatureVec {
        let grid = view.grid();
        let mut f = [NO_VALUE; FEATURE_SLOTS];
        let nearest_prey = self.nearest_prey();
        f[Feature::Prey.slot()] = view.value(nearest_prey);
        for j in 0..self.predators {
            if j != self.me {
                f[Feature::Predator(j).slot()] = view.value(self.others[j as usize]);
            }
        }
        if let Some(radius) = derived.coordination_radius {
            f[Feature::Coordinated.slot()] = self.coordinated_given(grid, radius, nearest_prey) as u16;
        }
        if derived.nearest_predator {
            let others = (0..self.predators).filter(|&j| j != self.me).map(|j| self.others[j as usize]);
            // `min_by_key` keeps the first of equally near ones: the lowest-numbered.
            if let Some(o) = others.min_by_key(|&o| Grid::manhattan(o)) {
                f[Feature::NearestPredator.slot()] = view.value(o);
            }
        }
        f
    }
}

/// Which derived features [`Observation::features_for`] computes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct DerivedFeatures {
    /// [`Feature::Coordinated`] with this coordination radius.
    pub coordination_radius: Option<u32>,
    /// [`Feature::NearestPredator`].
    pub nearest_predator: bool,
}

impl DerivedFeatures {
    /// Every derived feature, `coordinated` with `radius`.
    pub fn all(radius: u32) -> DerivedFeatures {
        DerivedFeatures { coordination_radius: Some(radius), nearest_predator: true }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn off(dx: i16, dy: i16) -> Offset {
        Offset { dx, dy }
    }

    /// The shared-work `coordinated` answers as the pairwise definition does, on random
    /// observations with 2–16 predators, 1–4 prey and several radii and grids.
    #[test]
    fn coordinated_is_any_pair_coordinated() {
        let mut x = 0x9E37_79B9_7F4A_7C15u64;
        let mut next = |n: u32| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x % n as u64) as i32
        };
        let (mut yes, mut no) = (0, 0);
        for _ in 0..20_000 {
            let side = [5, 10, 20][next(3) as usize];
            let g = Grid { width: side, height: side };
            let n = 2 + next(15) as u8;
            let mut o = Observation {
                me: next(n as u32) as u8,
                predators: n,
                prey_count: 1 + next(4) as u8,
                ..Default::default()
            };
            let cell = |k: i32| g.offset_from_index(k as u16);
            for p in o.prey.iter_mut().take(o.prey_count as usize) {
                *p = cell(next(side as u32 * side as u32));
            }
            for (j, q) in o.others.iter_mut().take(n as usize).enumerate() {
                *q = if j == o.me as usize { Offset::default() } else { cell(next(side as u32 * side as u32)) };
            }
            let radius = next(4) as u32;
            let pairwise = (0..n).any(|j| j != o.me && o.pair_coordinated(g, o.me, j, radius));
            assert_eq!(o.coordinated(g, radius), pairwise, "{o:?} radius {radius}");
            if pairwise {
                yes += 1
            } else {
                no += 1
            }
        }
        assert!(yes > 1000 && no > 1000, "both answers are exercised: {yes} coordinated, {no} not");
    }

    #[test]
    fn full_view_is_the_grid_index() {
        let g = Grid { width: 10, height: 10 };
        let v = View::full(g);
        assert_eq!(v.domain(), 100);
        for i in 0..100u16 {
            assert_eq!(v.value(g.offset_from_index(i)), i);
        }
        // A radius that covers the whole grid sees every cell apart, with no directions.
        assert_eq!(View::new(g, Some(10)).domain(), 100);
    }

    #[test]
    fn a_view_tells_cells_apart_within_its_radius_and_directions_beyond() {
        for side in [12u16, 20, 64] {
            let g = Grid { width: side, height: side };
            let v = View::new(g, Some(3));
            // The Manhattan diamond of radius 3 holds 2·3² + 2·3 + 1 = 25 cells.
            assert_eq!(v.value_count_visible(), 25);
            assert_eq!(v.domain(), 25 + VIEW_DIRECTIONS, "{side}x{side}: the domain does not grow with the grid");
            let mut visible = std::collections::HashSet::new();
            for i in 0..g.cells() as u16 {
                let o = g.offset_from_index(i);
                let value = v.value(o);
                assert!((value as u32) < v.domain());
                if v.sees(o) {
                    assert!(value < 25);
                    assert!(visible.insert(value), "two visible cells share value {value}");
                } else {
                    assert!(value >= 25);
                }
            }
            assert_eq!(visible.len(), 25);
            // The four directions, by the larger displacement (east and west win ties).
            assert_eq!(v.value(off(5, 1)), 25);
            assert_eq!(v.value(off(-4, 0)), 26);
            assert_eq!(v.value(off(1, 4)), 27);
            assert_eq!(v.value(off(0, -5)), 28);
            assert_eq!(v.value(off(-2, 2)), 26);
            assert_eq!(v.value(off(2, -2)), 25);
        }
    }

    #[test]
    fn with_several_prey_the_rules_see_the_nearest_and_a_pair_the_owners_nearest() {
        let g = Grid { width: 20, height: 20 };
        let mut o = Observation::with_prey(1, 3, off(5, 5));
        o.prey_count = 3;
        o.prey[1] = off(-1, 2);
        o.prey[2] = off(2, 1);
        // (−1,2) and (2,1) are both 3 away: the lower-numbered wins.
        assert_eq!(o.nearest_prey(), off(-1, 2));
        assert_eq!(
            o.features_for(&View::full(g), DerivedFeatures::default())[Feature::Prey.slot()],
            g.offset_index(off(-1, 2))
        );
        // Predator 0 at (6,5) is next to prey 0, predator 2 at (4,6) is 2 from it, and the two
        // are 3 apart.
        o.others[0] = off(6, 5);
        o.others[2] = off(4, 6);
        assert_eq!(o.nearest_prey_to(g, 0), off(5, 5));
        assert_eq!(o.nearest_prey_to(g, 2), off(5, 5));
        // Pair (0, 2): owner 0's nearest prey (5,5) is within 2 of both.
        assert!(o.pair_coordinated(g, 0, 2, 2));
        assert!(o.pair_coordinated(g, 2, 0, 2), "symmetric");
        // Pair (1, 2): owner 1 (the observer) sees (−1,2) nearest; predator 2 is 6 from it.
        assert!(!o.pair_coordinated(g, 1, 2, 2));
        // Pair (1, 0) judged by owner 0's nearest prey (5,5): the observer is 10 from it.
        assert!(!o.pair_coordinated(g, 1, 0, 2));
        assert!(!o.coordinated(g, 2), "the observer coordinates with nobody");
        // The last prey on the grid: one, wherever it is in the order.
        o.prey_count = 1;
        assert_eq!(o.nearest_prey(), off(5, 5));
        assert!(o.validate(g).is_ok());
        o.prey_count = 0;
        assert!(o.validate(g).unwrap_err().contains("prey"));
        // The observer stands at (0, 0) of its own view.
        o.prey_count = 1;
        o.others[1] = off(1, 0);
        assert!(o.validate(g).unwrap_err().contains("own offset is (1, 0)"));
    }

    /// The inlined check of `validate` accepts exactly what the full one accepts, on random
    /// observations near and beyond every bound (counts, offsets, the observer's own).
    #[test]
    fn the_quick_check_accepts_what_the_full_check_accepts() {
        let g = Grid { width: 7, height: 4 };
        let mut x = 0x2545_F491_4F6C_DD1Du64;
        let mut next = |n: u64| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x % n
        };
        let (mut ok, mut bad) = (0, 0);
        for _ in 0..50_000 {
            let mut o = Observation {
                me: next(6) as u8,
                predators: if next(50) == 0 { MAX_AGENTS as u8 + 1 } else { next(8) as u8 },
                prey_count: next(MAX_PREY as u64 + 2) as u8,
                ..Observation::default()
            };
            // Offsets on the grid (−3..=3, −2..=1), now and then one step beyond it.
            let mut offset = || {
                if next(40) == 0 {
                    [off(-4, 0), off(4, 0), off(0, -3), off(0, 2)][next(4) as usize]
                } else {
                    off(next(7) as i16 - 3, next(4) as i16 - 2)
                }
            };
            for p in o.prey.iter_mut() {
                *p = offset();
            }
            for q in o.others.iter_mut() {
                *q = offset();
            }
            if next(4) != 0 {
                o.others[o.me as usize] = Offset::default();
            }
            let full = o.why_invalid(g);
            assert_eq!(o.validate(g), full, "{o:?}");
            if full.is_ok() {
                ok += 1;
            } else {
                bad += 1;
            }
        }
        assert!(ok > 100 && bad > 100, "{ok} valid, {bad} invalid");
    }

    #[test]
    fn features_through_a_view_hide_what_is_far() {
        let g = Grid { width: 20, height: 20 };
        let v = View::new(g, Some(4));
        let mut o = Observation::with_prey(0, 3, off(1, 1));
        o.others[1] = off(-9, 2);
        o.others[2] = off(0, 2);
        let f = o.features_for(&v, DerivedFeatures { nearest_predator: true, ..DerivedFeatures::default() });
        assert_eq!(f[Feature::Prey.slot()], v.value(off(1, 1)));
        assert!(f[Feature::Prey.slot()] < v.value_count_visible());
        assert_eq!(f[Feature::Predator(1).slot()], v.value_count_visible() + 1, "far west");
        assert!(f[Feature::Predator(2).slot()] < v.value_count_visible());
        assert_eq!(f[Feature::Coordinated.slot()], NO_VALUE, "not asked for");
        assert_eq!(o.features_for(&v, DerivedFeatures::all(2))[Feature::Coordinated.slot()], 1);
        assert_eq!(
            o.features_for(&v, DerivedFeatures::default())[Feature::NearestPredator.slot()],
            NO_VALUE,
            "not asked for"
        );
        // Full observation is the paper's encoding.
        assert_eq!(o.features(g, 2)[Feature::Predator(1).slot()], g.offset_index(off(-9, 2)));
        // The nearest other predator is 2, 2 away (1 is 11 away, beyond the view).
        assert_eq!(f[Feature::NearestPredator.slot()], f[Feature::Predator(2).slot()]);
        // Equally near: the lower-numbered; the observer itself is never its own neighbour.
        o.others[1] = off(2, 0);
        assert_eq!(o.features_for(&v, DerivedFeatures::all(2))[Feature::NearestPredator.slot()], v.value(off(2, 0)));
        // With two predators, the other one.
        let mut two = Observation::with_prey(1, 2, off(1, 1));
        two.others[0] = off(-9, 2);
        let f = two.features(g, 2);
        assert_eq!(f[Feature::NearestPredator.slot()], f[Feature::Predator(0).slot()]);
        assert_eq!(Feature::parse(&Feature::NearestPredator.name()), Some(Feature::NearestPredator));
    }
}
