//! Toroidal grid geometry shared by the world and the agents.

use serde::{Deserialize, Serialize};

/// Number of actions of a predator.
pub const NUM_ACTIONS: usize = 5;

/// A predator's move. The discriminant is the action index used everywhere (rules, VE tables).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[repr(u8)]
pub enum Action {
    /// Stay on the current cell.
    None = 0,
    /// y − 1.
    North = 1,
    /// x + 1.
    East = 2,
    /// y + 1.
    South = 3,
    /// x − 1.
    West = 4,
}

impl Action {
    /// All actions in index order.
    pub const ALL: [Action; NUM_ACTIONS] = [Action::None, Action::North, Action::East, Action::South, Action::West];

    /// The action with this index, if any.
    pub fn from_index(i: usize) -> Option<Action> {
        Self::ALL.get(i).copied()
    }

    /// The displacement of this action.
    pub fn delta(self) -> (i32, i32) {
        match self {
            Action::None => (0, 0),
            Action::North => (0, -1),
            Action::East => (1, 0),
            Action::South => (0, 1),
            Action::West => (-1, 0),
        }
    }

    /// Lower-case name used in rule files.
    pub fn name(self) -> &'static str {
        match self {
            Action::None => "none",
            Action::North => "north",
            Action::East => "east",
            Action::South => "south",
            Action::West => "west",
        }
    }

    /// Parses a name as written by [`Action::name`] (also `move_none`, `n`, `e`, … forms).
    pub fn parse(s: &str) -> Option<Action> {
        let s = s.trim().to_ascii_lowercase();
        let s = s.strip_prefix("move_").unwrap_or(&s);
        match s {
            "none" | "stay" | "0" => Some(Action::None),
            "north" | "n" | "1" => Some(Action::North),
            "east" | "e" | "2" => Some(Action::East),
            "south" | "s" | "3" => Some(Action::South),
            "west" | "w" | "4" => Some(Action::West),
            _ => None,
        }
    }
}

/// An absolute cell of the grid.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
pub struct Pos {
    /// Column, `0..width`.
    pub x: u16,
    /// Row, `0..height`.
    pub y: u16,
}

/// A relative position, centred: `dx` in `[-w/2, w - w/2)`, `dy` likewise.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
pub struct Offset {
    /// Horizontal displacement.
    pub dx: i16,
    /// Vertical displacement.
    pub dy: i16,
}

/// `v mod n` for `v` in `[-n, 2n)`, without a division. Every sum or difference the grid forms
/// is in that range, because a [`Pos`] is on the grid and an [`Offset`] is centred: a cell and
/// a move, a cell and an offset, two cells, two offsets. Two comparisons where the wider range
/// `(-2n, 2n)` took four; with 16 predators those were about a fifteenth of a training step.
#[inline]
fn wrap(v: i32, n: i32) -> i32 {
    debug_assert!(-n <= v && v < 2 * n, "{v} is outside [-{n}, 2 × {n})");
    if v < 0 {
        v + n
    } else if v >= n {
        v - n
    } else {
        v
    }
}

/// The centred representative of `d mod n`, in `[-n/2, n - n/2)`, for `d` in `(-n, n)`: the
/// difference of two cells or of two centred offsets.
#[inline]
fn centre(d: i32, n: i32) -> i32 {
    debug_assert!(-n < d && d < n, "{d} is outside (-{n}, {n})");
    if d < -(n / 2) {
        d + n
    } else if d >= n - n / 2 {
        d - n
    } else {
        d
    }
}

/// A W×H toroidal grid.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Grid {
    /// Number of columns.
    pub width: u16,
    /// Number of rows.
    pub height: u16,
}

impl Grid {
    /// Number of cells.
    pub fn cells(self) -> usize {
        self.width as usize * self.height as usize
    }

    /// The cell reached from `p` by `a` (wrapping around).
    #[inline]
    pub fn step(self, p: Pos, a: Action) -> Pos {
        let (dx, dy) = a.delta();
        Pos { x: wrap(p.x as i32 + dx, self.width as i32) as u16, y: wrap(p.y as i32 + dy, self.height as i32) as u16 }
    }

    /// Whether `off` is a centred offset of this grid (what [`Grid::offset`] can give).
    #[inline]
    pub fn is_offset(self, off: Offset) -> bool {
        // −⌊n/2⌋ ≤ d < n − ⌊n/2⌋, as one unsigned compare per axis (every observation's every
        // offset is checked when it arrives).
        let ok = |d: i16, n: u16| ((d as i32 + (n / 2) as i32) as u32) < n as u32;
        ok(off.dx, self.width) & ok(off.dy, self.height)
    }

    /// Centred offset of `to` as seen from `from`.
    #[inline]
    pub fn offset(self, from: Pos, to: Pos) -> Offset {
        let w = self.width as i32;
        let h = self.height as i32;
        Offset { dx: centre(to.x as i32 - from.x as i32, w) as i16, dy: centre(to.y as i32 - from.y as i32, h) as i16 }
    }

    /// The cell at `off` from `from`.
    #[inline]
    pub fn apply(self, from: Pos, off: Offset) -> Pos {
        Pos {
            x: wrap(from.x as i32 + off.dx as i32, self.width as i32) as u16,
            y: wrap(from.y as i32 + off.dy as i32, self.height as i32) as u16,
        }
    }

    /// Dense index of an offset, `0..cells()`; offset (0,0) has index 0.
    #[inline]
    pub fn offset_index(self, off: Offset) -> u16 {
        // An offset of the grid is within a lap of zero: only a negative one wraps.
        let lap = |d: i16, n: u16| {
            let (d, n) = (d as i32, n as i32);
            debug_assert!(-n <= d && d < n, "{d} is outside [-{n}, {n})");
            d + if d < 0 { n } else { 0 }
        };
        (lap(off.dx, self.width) * self.height as i32 + lap(off.dy, self.height)) as u16
    }

    /// Inverse of [`Grid::offset_index`].
    pub fn offset_from_index(self, idx: u16) -> Offset {
        let x = idx as i32 / self.height as i32;
        let y = idx as i32 % self.height as i32;
        self.offset(Pos { x: 0, y: 0 }, Pos { x: x as u16, y: y as u16 })
    }

    /// Toroidal Manhattan length of an offset (offsets are already centred).
    pub fn manhattan(off: Offset) -> u32 {
        off.dx.unsigned_abs() as u32 + off.dy.unsigned_abs() as u32
    }

    /// Toroidal Manhattan distance between two cells.
    pub fn distance(self, a: Pos, b: Pos) -> u32 {
        Self::manhattan(self.offset(a, b))
    }

    /// Difference of two offsets seen from the same origin (`b − a`), centred.
    #[inline]
    pub fn sub(self, b: Offset, a: Offset) -> Offset {
        Offset {
            dx: centre(b.dx as i32 - a.dx as i32, self.width as i32) as i16,
            dy: centre(b.dy as i32 - a.dy as i32, self.height as i32) as i16,
        }
    }

    /// Cell index `y * width + x`.
    pub fn cell_index(self, p: Pos) -> usize {
        p.y as usize * self.width as usize + p.x as usize
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn offsets_round_trip_and_wrap() {
        let g = Grid { width: 10, height: 10 };
        for i in 0..100u16 {
            assert_eq!(g.offset_index(g.offset_from_index(i)), i);
        }
        let o = g.offset(Pos { x: 9, y: 0 }, Pos { x: 0, y: 9 });
        assert_eq!(o, Offset { dx: 1, dy: -1 });
        assert_eq!(g.step(Pos { x: 0, y: 0 }, Action::West), Pos { x: 9, y: 0 });
        assert_eq!(g.distance(Pos { x: 0, y: 0 }, Pos { x: 5, y: 5 }), 10);
        for a in Action::ALL {
            assert_eq!(Action::parse(a.name()), Some(a));
        }
    }

    /// `wrap` and `centre` against the definition by Euclidean remainder, over the whole range
    /// each is for, on every grid side up to 70.
    #[test]
    fn wrap_and_centre_are_the_remainders_they_stand_for() {
        for n in 1..=70i32 {
            for v in -n..2 * n {
                assert_eq!(wrap(v, n), v.rem_euclid(n), "wrap({v}, {n})");
            }
            for d in -n + 1..n {
                let r = d.rem_euclid(n);
                let want = if r >= n - n / 2 { r - n } else { r };
                assert_eq!(centre(d, n), want, "centre({d}, {n})");
                assert!(-(n / 2) <= want && want < n - n / 2);
            }
        }
    }

    /// `is_offset` (one unsigned compare an axis) is the centred range it stands for, and
    /// `offset_index` (only negative offsets wrap) the remainder, on every side from 1 to 70.
    #[test]
    fn offset_checks_and_indices_are_the_ranges_they_stand_for() {
        for n in 1..=70u16 {
            let g = Grid { width: n, height: 3 };
            let ni = n as i32;
            for d in -2 * ni..2 * ni {
                let off = Offset { dx: d as i16, dy: 0 };
                assert_eq!(g.is_offset(off), -(ni / 2) <= d && d < ni - ni / 2, "is_offset({d}) on {n}");
                if -ni <= d && d < ni {
                    assert_eq!(g.offset_index(off) as i32, d.rem_euclid(ni) * 3, "offset_index({d}) on {n}");
                }
            }
        }
    }
}
