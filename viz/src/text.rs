//! Text frames: the grid drawn with characters, one frame per state.
//!
//! The border is dashed because the grid is a torus: a piece leaving on one side comes back
//! on the other. The prey is `@`, predator `i` its [`predator_glyph`](crate::predator_glyph);
//! after a capture the capturing predator stands on the prey's cell and is shown there,
//! highlighted.

use crossterm::style::{Attribute, Color, Stylize};

use crate::{predator_colour, predator_glyph, status_line, Episode};

/// Frame `k` of `ep` as lines of text (no trailing newline); with `colour`, predators are
/// drawn in their colours with ANSI escapes.
pub fn frame(ep: &Episode, k: usize, colour: bool) -> String {
    let f = &ep.frames[k];
    let (w, h) = (ep.width as usize, ep.height as usize);
    // One cell is a glyph and a space; the glyph of each cell, then who stands there.
    let mut cells: Vec<Option<(char, Option<usize>)>> = vec![None; w * h];
    for p in &f.prey {
        cells[p.y as usize * w + p.x as usize] = Some(('@', None));
    }
    for (i, p) in f.predators.iter().enumerate() {
        cells[p.y as usize * w + p.x as usize] = Some((predator_glyph(i), Some(i)));
    }
    let mut s = String::new();
    let end = ep.frames.last().map_or(0, |l| l.step);
    s.push_str(&format!("{}  ·  step {}/{}\n", ep.title, f.step, end));
    s.push('┌');
    s.push_str(&"╌".repeat(2 * w + 1));
    s.push_str("┐\n");
    for y in 0..h {
        s.push('┆');
        s.push(' ');
        for x in 0..w {
            let c = cells[y * w + x];
            match c {
                None => s.push('·'),
                Some((g, None)) => {
                    if colour {
                        s.push_str(&format!("{}", g.attribute(Attribute::Bold)));
                    } else {
                        s.push(g);
                    }
                }
                Some((g, Some(i))) => {
                    if colour {
                        let [r, gg, b] = predator_colour(i);
                        let mut styled = g.with(Color::Rgb { r, g: gg, b }).attribute(Attribute::Bold);
                        if f.captured && f.prey.contains(&f.predators[i]) {
                            styled = styled.attribute(Attribute::Reverse);
                        }
                        s.push_str(&format!("{styled}"));
                    } else {
                        s.push(g);
                    }
                }
            }
            s.push(' ');
        }
        s.push_str("┆\n");
    }
    s.push('└');
    s.push_str(&"╌".repeat(2 * w + 1));
    s.push_str("┘\n");
    s.push_str(&status_line(ep, k));
    s
}

/// Every frame of `ep`, plain, separated by blank lines: what `scq play` prints when its
/// output is not a terminal.
pub fn all_frames(ep: &Episode) -> String {
    let frames: Vec<String> = (0..ep.frames.len()).map(|k| frame(ep, k, false)).collect();
    frames.join("\n\n") + "\n"
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tests::sample;

    #[test]
    fn plain_frame_shows_pieces_and_status() {
        let ep = sample();
        let f = frame(&ep, 0, false);
        let lines: Vec<&str> = f.lines().collect();
        assert_eq!(lines.len(), 1 + 1 + 5 + 1 + 1, "{f}");
        // Row 2: predator 0 at x=0, prey at x=2, predator 1 at x=5.
        assert_eq!(lines[4], "┆ 0 · @ · · 1 ┆");
        assert!(lines[8].starts_with("step 0"));
        let last = frame(&ep, 3, false);
        assert!(last.contains("┆ · 0 1 · · · ┆"), "the capturing predator stands on the prey's cell:\n{last}");
        assert!(last.ends_with("CAPTURED"));
        assert_eq!(all_frames(&ep).matches("step ").count(), 2 * 4);
    }

    #[test]
    fn coloured_frame_has_escapes() {
        let f = frame(&sample(), 1, true);
        assert!(f.contains("\u{1b}["));
    }
}
