//! Animated SVG: one `<g class="frame">` per state, shown in turn by SMIL `<animate>` on its
//! visibility, looping; no script, so it plays wherever SVG animation does (browsers, and
//! GitHub's image view).
//!
//! Each frame draws the prey's path so far (faint), the coordination edges as lines between
//! the predators that share an active joint rule (across the torus' edge when that is
//! shorter), the pieces and a status line. The last frame holds for a moment before the loop
//! starts again; a capture is ringed.

use std::fmt::Write as _;

use crate::{predator_colour, predator_glyph, status_line, torus_delta, Episode, PREY_COLOUR};

/// Size of a cell in SVG pixels.
const CELL: f64 = 36.0;
/// Space around the grid.
const MARGIN: f64 = 16.0;
/// Height of the title above the grid.
const TITLE: f64 = 28.0;
/// Height of the status lines below the grid.
const STATUS: f64 = 46.0;

/// How an animation is timed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Timing {
    /// Frames per second.
    pub fps: f64,
    /// Seconds the last frame stays before the loop restarts.
    pub hold: f64,
}

impl Default for Timing {
    fn default() -> Self {
        Timing { fps: 4.0, hold: 1.5 }
    }
}

use crate::escape_xml as esc;

fn rgb([r, g, b]: [u8; 3]) -> String {
    format!("#{r:02x}{g:02x}{b:02x}")
}

/// The animated SVG of `episodes` (their frames played in a row).
pub fn animate(episodes: &[Episode], timing: Timing) -> Result<String, crate::VizError> {
    animate_with_id(episodes, timing, "scq")
}

/// Like [`animate`], with the ids inside the SVG starting with `id` (several animations in
/// one HTML page need distinct ids).
pub fn animate_with_id(episodes: &[Episode], timing: Timing, id: &str) -> Result<String, crate::VizError> {
    let first = episodes.first().ok_or_else(|| crate::VizError::Episode("no episode to draw".into()))?;
    for ep in episodes {
        ep.validate()?;
        if (ep.width, ep.height) != (first.width, first.height) {
            return Err(crate::VizError::Episode("episodes of different grids in one animation".into()));
        }
    }
    if !(timing.fps.is_finite() && timing.fps > 0.0 && timing.hold.is_finite() && timing.hold >= 0.0) {
        return Err(crate::VizError::Episode(format!("fps {} and hold {} s", timing.fps, timing.hold)));
    }
    let (w, h) = (first.width as f64 * CELL, first.height as f64 * CELL);
    let (width, height) = (w + 2.0 * MARGIN, TITLE + h + STATUS + MARGIN);
    let frames: Vec<(&Episode, usize)> =
        episodes.iter().flat_map(|ep| (0..ep.frames.len()).map(move |k| (ep, k))).collect();
    let n = frames.len();
    let step = 1.0 / timing.fps;
    let total = (n - 1) as f64 * step + timing.hold.max(step);
    let mut s = String::new();
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" viewBox="0 0 {width} {height}" font-family="sans-serif">"#
    );
    let _ = writeln!(s, "<title>{}</title>", esc(&first.title));
    let _ = writeln!(
        s,
        r#"<defs><clipPath id="{id}-grid-clip"><rect x="{MARGIN}" y="{TITLE}" width="{w}" height="{h}"/></clipPath></defs>"#
    );
    let _ = writeln!(s, r##"<rect width="{width}" height="{height}" fill="#ffffff"/>"##);
    // The grid: cells, and a dashed border because the world wraps around.
    let _ = writeln!(s, r##"<g class="grid" stroke="#e0e0e0" stroke-width="1">"##);
    for x in 0..=first.width {
        let gx = MARGIN + x as f64 * CELL;
        let _ = writeln!(s, r#"<line x1="{gx}" y1="{TITLE}" x2="{gx}" y2="{}"/>"#, TITLE + h);
    }
    for y in 0..=first.height {
        let gy = TITLE + y as f64 * CELL;
        let _ = writeln!(s, r#"<line x1="{MARGIN}" y1="{gy}" x2="{}" y2="{gy}"/>"#, MARGIN + w);
    }
    let _ = writeln!(
        s,
        r##"<rect x="{MARGIN}" y="{TITLE}" width="{w}" height="{h}" fill="none" stroke="#888888" stroke-width="2" stroke-dasharray="6 4"><title>the grid is a torus: its edges wrap around</title></rect></g>"##
    );

    for (idx, &(ep, k)) in frames.iter().enumerate() {
        let f = &ep.frames[k];
        let visible = if idx == 0 { "visible" } else { "hidden" };
        let _ = writeln!(s, r#"<g class="frame" data-step="{}" visibility="{visible}">"#, f.step);
        if n > 1 {
            let a = idx as f64 * step / total;
            let b = (idx + 1) as f64 * step / total;
            let (values, times) = if idx == 0 {
                ("visible;hidden".to_string(), format!("0;{b:.6}"))
            } else if idx == n - 1 {
                ("hidden;visible".to_string(), format!("0;{a:.6}"))
            } else {
                ("hidden;visible;hidden".to_string(), format!("0;{a:.6};{b:.6}"))
            };
            let _ = writeln!(
                s,
                r#"<animate attributeName="visibility" values="{values}" keyTimes="{times}" calcMode="discrete" dur="{total:.3}s" repeatCount="indefinite"/>"#
            );
        }
        let centre = |x: f64, y: f64| (MARGIN + (x + 0.5) * CELL, TITLE + (y + 0.5) * CELL);
        // Each prey's path so far in this episode (by its place in the prey order), broken
        // where it wraps around or a capture renumbered the prey.
        let most = ep.frames[..=k].iter().map(|f| f.prey.len()).max().unwrap_or(0);
        for q in 0..most {
            let mut path = String::new();
            for j in (0..=k).filter(|&j| q < ep.frames[j].prey.len()) {
                let p = ep.frames[j].prey[q];
                let (cx, cy) = centre(p.x as f64, p.y as f64);
                let joined = j > 0 && ep.frames[j - 1].prey.len() == ep.frames[j].prey.len() && {
                    let q = ep.frames[j - 1].prey[q];
                    (p.x as i32 - q.x as i32).abs() + (p.y as i32 - q.y as i32).abs() <= 1
                };
                let _ = write!(path, "{}{cx} {cy} ", if joined { "L" } else { "M" });
            }
            let _ = writeln!(
                s,
                r##"<path class="prey-path" d="{}" fill="none" stroke="#000000" stroke-opacity="0.18" stroke-width="5" stroke-linecap="round" stroke-linejoin="round"/>"##,
                path.trim_end()
            );
        }
        // Coordination edges, drawn from both ends so that a wrapped edge shows on both sides.
        let _ = writeln!(
            s,
            r##"<g class="edges" clip-path="url(#{id}-grid-clip)" stroke="#f0a020" stroke-width="4" stroke-opacity="0.8">"##
        );
        for &(i, j) in &f.edges {
            let (pi, pj) = (f.predators[i as usize], f.predators[j as usize]);
            let dx = torus_delta(pi.x, pj.x, ep.width) as f64;
            let dy = torus_delta(pi.y, pj.y, ep.height) as f64;
            let (x1, y1) = centre(pi.x as f64, pi.y as f64);
            let (x2, y2) = centre(pj.x as f64, pj.y as f64);
            let _ = writeln!(
                s,
                r#"<line class="edge" data-pair="{i}-{j}" x1="{x1}" y1="{y1}" x2="{}" y2="{}"/>"#,
                x1 + dx * CELL,
                y1 + dy * CELL
            );
            if (x1 + dx * CELL, y1 + dy * CELL) != (x2, y2) {
                let _ = writeln!(s, r#"<line x1="{x2}" y1="{y2}" x2="{}" y2="{}"/>"#, x2 - dx * CELL, y2 - dy * CELL);
            }
        }
        let _ = writeln!(s, "</g>");
        for p in &f.prey {
            let (px, py) = centre(p.x as f64, p.y as f64);
            let _ = writeln!(
                s,
                r#"<circle class="prey" cx="{px}" cy="{py}" r="{}" fill="{}"/>"#,
                CELL * 0.28,
                rgb(PREY_COLOUR)
            );
        }
        for (i, p) in f.predators.iter().enumerate() {
            let (cx, cy) = centre(p.x as f64, p.y as f64);
            let _ = writeln!(
                s,
                r##"<g class="predator"><circle cx="{cx}" cy="{cy}" r="{}" fill="{}"/><text x="{cx}" y="{}" text-anchor="middle" font-size="{}" font-weight="bold" fill="#ffffff">{}</text></g>"##,
                CELL * 0.36,
                rgb(predator_colour(i)),
                cy + CELL * 0.17,
                CELL * 0.45,
                predator_glyph(i)
            );
        }
        for c in ep.captured_cells(k) {
            let (px, py) = centre(c.x as f64, c.y as f64);
            let _ = writeln!(
                s,
                r##"<g class="capture"><circle cx="{px}" cy="{py}" r="{}" fill="none" stroke="#e0b000" stroke-width="4"/></g>"##,
                CELL * 0.48
            );
        }
        let end = ep.frames.last().map_or(0, |l| l.step);
        let headline = if f.captured {
            format!("{} · step {}/{end} · captured", ep.title, f.step)
        } else {
            format!("{} · step {}/{end}", ep.title, f.step)
        };
        let _ = writeln!(s, r##"<text x="{MARGIN}" y="19" font-size="15" fill="#222222">{}</text>"##, esc(&headline));
        let status = status_line(ep, k);
        let (acts, coord) = match status.find("  coordinating") {
            Some(i) => (status[..i].to_string(), status[i + 2..].to_string()),
            None => (status.clone(), String::new()),
        };
        let _ = writeln!(
            s,
            r##"<text x="{MARGIN}" y="{}" font-size="12" fill="#333333">{}</text><text x="{MARGIN}" y="{}" font-size="12" fill="#333333">{}</text>"##,
            TITLE + h + 18.0,
            esc(&acts),
            TITLE + h + 36.0,
            esc(&coord)
        );
        let _ = writeln!(s, "</g>");
    }
    s.push_str("</svg>\n");
    Ok(s)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tests::sample;

    #[test]
    fn one_frame_group_per_state_and_the_last_shows_the_capture() {
        let ep = sample();
        let svg = animate(std::slice::from_ref(&ep), Timing::default()).expect("svg");
        let doc = roxmltree::Document::parse(&svg).expect("well-formed XML");
        let frames: Vec<_> = doc.descendants().filter(|n| n.attribute("class") == Some("frame")).collect();
        assert_eq!(frames.len(), ep.frames.len());
        let last = frames.last().expect("frames");
        assert!(last.descendants().any(|n| n.attribute("class") == Some("capture")));
        assert!(!frames[0].descendants().any(|n| n.attribute("class") == Some("capture")));
        // Frame 1 has the coordination edge 0-1.
        assert!(frames[1].descendants().any(|n| n.attribute("data-pair") == Some("0-1")));
        // Every frame's animation has the same duration, and the frames follow each other.
        let anims: Vec<_> = doc.descendants().filter(|n| n.has_tag_name("animate")).collect();
        assert_eq!(anims.len(), ep.frames.len());
        assert!(anims.iter().all(|a| a.attribute("dur") == anims[0].attribute("dur")));
    }

    #[test]
    fn wrapped_edges_are_drawn_from_both_ends() {
        let mut ep = sample();
        ep.frames[0].predators = vec![world::Pos { x: 0, y: 0 }, world::Pos { x: 5, y: 0 }];
        ep.frames[0].edges = vec![(0, 1)];
        let svg = animate(&[ep], Timing::default()).expect("svg");
        let doc = roxmltree::Document::parse(&svg).expect("xml");
        let f0 = doc.descendants().find(|n| n.attribute("class") == Some("frame")).expect("frame");
        let lines = f0.descendants().filter(|n| n.has_tag_name("line")).count();
        assert_eq!(lines, 2);
    }

    #[test]
    fn bad_input_is_refused() {
        assert!(animate(&[], Timing::default()).is_err());
        assert!(animate(&[sample()], Timing { fps: 0.0, hold: 1.0 }).is_err());
        let mut ep = sample();
        ep.title = "a <b> & c".into();
        let svg = animate(&[ep], Timing::default()).expect("svg");
        roxmltree::Document::parse(&svg).expect("title escaped");
    }
}
