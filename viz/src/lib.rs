//! Pictures of predator-prey episodes, for people to watch what a policy does.
//!
//! An [`Episode`] is what the world did, state by state: where every piece stood, what each
//! predator chose, what it was paid, and which predators were coordinating (the edges of the
//! context-specific coordination graph: pairs that share a joint rule whose state context
//! holds). It is drawn as
//! * [`text`]: one text frame per state, plain or coloured;
//! * [`terminal`]: the same frames animated in place on a terminal, with keys;
//! * [`svg`]: an animated SVG (SMIL, no script) that loops in a browser;
//! * [`gif`](mod@gif): an animated GIF.
//!
//! Nothing here runs a policy: `scq play` records episodes with the real engine and hands
//! them over.

#![warn(missing_docs)]

pub mod font;
pub mod gif;
pub mod svg;
pub mod terminal;
pub mod text;

use serde::{Deserialize, Serialize};
use world::{Action, Pos};

/// One state of an episode, with what happened around it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Frame {
    /// Steps taken before this state (0 for the start).
    pub step: u32,
    /// The cells of the prey on the grid (one in the paper's world), in prey order.
    pub prey: Vec<Pos>,
    /// Predator `i`'s cell at `i`.
    pub predators: Vec<Pos>,
    /// The joint action chosen in this state (none in an episode's last state).
    pub actions: Option<Vec<u8>>,
    /// Each predator's reward for the step into this state (none at the start).
    pub rewards: Option<Vec<f64>>,
    /// Pairs of predators coordinating in this state, `(i, j)` with `i < j`, ascending.
    pub edges: Vec<(u8, u8)>,
    /// The step into this state captured a prey.
    pub captured: bool,
    /// The step into this state penalised some predator.
    pub penalised: bool,
}

/// A recorded episode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Episode {
    /// What is playing, e.g. "Sparse cooperative (policy-0.bin)".
    pub title: String,
    /// Grid width in cells.
    pub width: u16,
    /// Grid height in cells.
    pub height: u16,
    /// The states, from the start to the last (capture or step cap).
    pub frames: Vec<Frame>,
}

impl Episode {
    /// Number of steps the episode took.
    pub fn steps(&self) -> u32 {
        self.frames.last().map_or(0, |f| f.step)
    }

    /// Whether the episode ended with a capture.
    pub fn captured(&self) -> bool {
        self.frames.last().is_some_and(|f| f.captured)
    }

    /// The cells where the step into frame `k` captured a prey: those of frame `k − 1`'s prey
    /// that a predator now stands on.
    pub fn captured_cells(&self, k: usize) -> Vec<Pos> {
        match (k.checked_sub(1).and_then(|j| self.frames.get(j)), self.frames.get(k)) {
            (Some(before), Some(f)) if f.captured => {
                before.prey.iter().copied().filter(|c| f.predators.contains(c)).collect()
            }
            _ => Vec::new(),
        }
    }

    /// The prey paths of the step into frame `j`: (from, to) for each prey that moved by one
    /// cell (none when a capture changed the number of prey, or for a move that wraps around).
    pub fn prey_moves(&self, j: usize) -> Vec<(Pos, Pos)> {
        match (j.checked_sub(1).and_then(|i| self.frames.get(i)), self.frames.get(j)) {
            (Some(a), Some(b)) if a.prey.len() == b.prey.len() => a
                .prey
                .iter()
                .zip(&b.prey)
                .filter(|(p, q)| (p.x as i32 - q.x as i32).abs() + (p.y as i32 - q.y as i32).abs() == 1)
                .map(|(&p, &q)| (p, q))
                .collect(),
            _ => Vec::new(),
        }
    }

    /// Number of predators.
    pub fn predators(&self) -> usize {
        self.frames.first().map_or(0, |f| f.predators.len())
    }

    /// Checks that the episode can be drawn: at least one frame, every frame with the same
    /// number of predators, every cell on the grid, actions and rewards one per predator and
    /// edges between existing predators.
    pub fn validate(&self) -> Result<(), VizError> {
        let bad = |k: usize, what: String| Err(VizError::Episode(format!("frame {k}: {what}")));
        if self.width == 0 || self.height == 0 {
            return Err(VizError::Episode(format!("a {}×{} grid", self.width, self.height)));
        }
        let n = self.predators();
        if self.frames.is_empty() || n == 0 {
            return Err(VizError::Episode("no frames or no predators".into()));
        }
        for (k, f) in self.frames.iter().enumerate() {
            if f.predators.len() != n {
                return bad(k, format!("{} predators, the first frame has {n}", f.predators.len()));
            }
            if let Some(p) = f.prey.iter().chain(&f.predators).find(|p| p.x >= self.width || p.y >= self.height) {
                return bad(k, format!("cell ({}, {}) is off the {}×{} grid", p.x, p.y, self.width, self.height));
            }
            if f.actions.as_ref().is_some_and(|a| a.len() != n || a.iter().any(|&a| a as usize >= Action::ALL.len())) {
                return bad(k, "actions are not one valid action per predator".into());
            }
            if f.rewards.as_ref().is_some_and(|r| r.len() != n) {
                return bad(k, "rewards are not one per predator".into());
            }
            if let Some(&(i, j)) = f.edges.iter().find(|&&(i, j)| i >= j || j as usize >= n) {
                return bad(k, format!("edge ({i}, {j}) between predators that do not exist or are the same"));
            }
        }
        Ok(())
    }
}

/// Errors of drawing.
#[derive(Debug, thiserror::Error)]
pub enum VizError {
    /// An episode that cannot be drawn.
    #[error("cannot draw the episode: {0}")]
    Episode(String),
    /// Encoding the GIF failed.
    #[error("cannot encode the GIF: {0}")]
    Gif(String),
    /// Terminal or file I/O.
    #[error("{0}")]
    Io(#[from] std::io::Error),
}

/// `s` with `&`, `<`, `>` and `"` escaped, for XML and HTML text and attributes.
pub fn escape_xml(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

/// The name shown for action index `a` (`stay`, `north`, …).
pub fn action_name(a: u8) -> &'static str {
    match Action::from_index(a as usize) {
        Some(Action::None) => "stay",
        Some(other) => other.name(),
        None => "?",
    }
}

/// The glyph of predator `i`: `0`–`9`, then `a`–`z`.
pub fn predator_glyph(i: usize) -> char {
    std::char::from_digit(i as u32 % 36, 36).unwrap_or('?')
}

/// A distinct colour per predator (RGB), the same in every picture.
pub fn predator_colour(i: usize) -> [u8; 3] {
    const PALETTE: [[u8; 3]; 8] = [
        [31, 119, 180],
        [214, 39, 40],
        [44, 160, 44],
        [148, 103, 189],
        [255, 127, 14],
        [23, 190, 207],
        [227, 119, 194],
        [140, 86, 75],
    ];
    PALETTE[i % PALETTE.len()]
}

/// The prey's colour (RGB).
pub const PREY_COLOUR: [u8; 3] = [20, 20, 20];

/// The shortest displacement from `a` to `b` on a torus of `size` cells (in `[-size/2, size/2]`).
pub fn torus_delta(a: u16, b: u16, size: u16) -> i32 {
    let (a, b, n) = (a as i32, b as i32, size as i32);
    let d = (b - a).rem_euclid(n);
    if d > n / 2 {
        d - n
    } else {
        d
    }
}

/// The coordination edges of a frame as text: `0-1 1-2`, or `-` when there are none.
pub fn edges_text(f: &Frame) -> String {
    if f.edges.is_empty() {
        return "-".into();
    }
    let es: Vec<String> = f
        .edges
        .iter()
        .map(|&(i, j)| format!("{}-{}", predator_glyph(i as usize), predator_glyph(j as usize)))
        .collect();
    es.join(" ")
}

/// One line about a frame: step, actions, rewards and coordination.
pub fn status_line(ep: &Episode, k: usize) -> String {
    let f = &ep.frames[k];
    let mut s = format!("step {}", f.step);
    if let Some(a) = &f.actions {
        let acts: Vec<String> =
            a.iter().enumerate().map(|(i, &a)| format!("{}:{}", predator_glyph(i), action_name(a))).collect();
        s.push_str(&format!("  actions {}", acts.join(" ")));
    }
    if let Some(r) = &f.rewards {
        let rs: Vec<String> = r.iter().map(|r| format!("{r:+}")).collect();
        s.push_str(&format!("  rewards {}", rs.join(" ")));
    }
    s.push_str("  coordinating ");
    s.push_str(&edges_text(f));
    if f.captured {
        s.push_str("  CAPTURED");
    } else if f.penalised {
        s.push_str("  penalty");
    }
    s
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A small hand-made episode: two predators close in on a prey that stays, and capture.
    pub fn sample() -> Episode {
        let p = |x, y| Pos { x, y };
        let frame = |step, prey, predators: Vec<Pos>, actions: Option<Vec<u8>>, edges: Vec<(u8, u8)>, captured| Frame {
            step,
            prey: vec![prey],
            predators,
            actions,
            rewards: (step > 0).then(|| vec![if captured { 37.5 } else { -0.5 }; 2]),
            edges,
            captured,
            penalised: false,
        };
        Episode {
            title: "sample".into(),
            width: 6,
            height: 5,
            frames: vec![
                frame(0, p(2, 2), vec![p(0, 2), p(5, 2)], Some(vec![2, 4]), vec![], false),
                frame(1, p(2, 2), vec![p(1, 2), p(4, 2)], Some(vec![0, 4]), vec![(0, 1)], false),
                frame(2, p(2, 2), vec![p(1, 2), p(3, 2)], Some(vec![0, 4]), vec![(0, 1)], false),
                frame(3, p(2, 2), vec![p(1, 2), p(2, 2)], None, vec![], true),
            ],
        }
    }

    #[test]
    fn validation_names_the_frame() {
        let ep = sample();
        ep.validate().expect("valid");
        assert_eq!((ep.steps(), ep.captured(), ep.predators()), (3, true, 2));
        let mut bad = ep.clone();
        bad.frames[2].predators[1] = Pos { x: 6, y: 0 };
        assert!(bad.validate().expect_err("off grid").to_string().contains("frame 2"));
        let mut bad = ep.clone();
        bad.frames[1].edges = vec![(1, 1)];
        assert!(bad.validate().is_err());
        let mut bad = ep;
        bad.frames[0].actions = Some(vec![9, 0]);
        assert!(bad.validate().is_err());
    }

    #[test]
    fn torus_delta_is_shortest() {
        assert_eq!(torus_delta(0, 9, 10), -1);
        assert_eq!(torus_delta(9, 0, 10), 1);
        assert_eq!(torus_delta(2, 5, 10), 3);
        assert_eq!(torus_delta(0, 5, 10), 5);
        assert_eq!(torus_delta(3, 3, 10), 0);
    }

    #[test]
    fn status_line_says_what_happened() {
        let ep = sample();
        assert_eq!(status_line(&ep, 0), "step 0  actions 0:east 1:west  coordinating -");
        assert!(status_line(&ep, 1).contains("coordinating 0-1"));
        assert!(status_line(&ep, 3).ends_with("CAPTURED"));
    }
}
