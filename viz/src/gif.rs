//! Animated GIF: the same picture as the SVG, drawn into an indexed frame buffer (one global
//! palette) and encoded with the `gif` crate; loops forever.

use crate::{font, predator_colour, predator_glyph, torus_delta, Episode, VizError, PREY_COLOUR};

/// Cell size in pixels.
const CELL: usize = 28;
/// Space around the grid.
const MARGIN: usize = 8;
/// Height of the title bar.
const TITLE: usize = 18;
/// Height of the two status lines.
const STATUS: usize = 30;
/// Text scale: font pixels are this many pixels wide.
const TEXT: usize = 2;

// Palette indices.
const WHITE: u8 = 0;
const GRID: u8 = 1;
const BORDER: u8 = 2;
const PREY: u8 = 3;
const PATH: u8 = 4;
const EDGE: u8 = 5;
const INK: u8 = 6;
const GOLD: u8 = 7;
const FIRST_PREDATOR: u8 = 8;
/// Predator colours in the palette (then they repeat).
const PREDATOR_COLOURS: usize = 8;

fn palette() -> Vec<u8> {
    let mut p = vec![255, 255, 255, 226, 226, 226, 140, 140, 140];
    p.extend_from_slice(&PREY_COLOUR);
    p.extend_from_slice(&[205, 205, 205, 240, 160, 32, 40, 40, 40, 224, 176, 0]);
    for i in 0..PREDATOR_COLOURS {
        p.extend_from_slice(&predator_colour(i));
    }
    p
}

struct Canvas {
    w: usize,
    h: usize,
    px: Vec<u8>,
}

impl Canvas {
    fn set(&mut self, x: usize, y: usize, c: u8) {
        if x < self.w && y < self.h {
            self.px[y * self.w + x] = c;
        }
    }

    fn rect(&mut self, x0: usize, y0: usize, w: usize, h: usize, c: u8) {
        for y in y0..y0 + h {
            for x in x0..x0 + w {
                self.set(x, y, c);
            }
        }
    }

    /// A disc (`inner` = 0) or a ring between radii `inner` and `outer`, centred at (cx, cy).
    fn disc(&mut self, cx: i64, cy: i64, inner: i64, outer: i64, c: u8) {
        for y in cy - outer..=cy + outer {
            for x in cx - outer..=cx + outer {
                let d = (x - cx) * (x - cx) + (y - cy) * (y - cy);
                if d <= outer * outer && d >= inner * inner && x >= 0 && y >= 0 {
                    self.set(x as usize, y as usize, c);
                }
            }
        }
    }

    /// A line `thick` pixels wide, kept inside the clip rectangle.
    fn line(&mut self, (x0, y0): (i64, i64), (x1, y1): (i64, i64), thick: i64, clip: (i64, i64, i64, i64), c: u8) {
        let steps = (x1 - x0).abs().max((y1 - y0).abs()).max(1);
        for t in 0..=steps {
            let x = x0 + (x1 - x0) * t / steps;
            let y = y0 + (y1 - y0) * t / steps;
            for dy in -thick / 2..=thick / 2 {
                for dx in -thick / 2..=thick / 2 {
                    let (px, py) = (x + dx, y + dy);
                    if px >= clip.0 && px < clip.2 && py >= clip.1 && py < clip.3 {
                        self.set(px as usize, py as usize, c);
                    }
                }
            }
        }
    }

    fn text(&mut self, s: &str, x: usize, y: usize, c: u8) {
        let max = self.w.saturating_sub(x) / ((font::GLYPH_W + 1) * TEXT);
        let s: String = s.chars().take(max).collect();
        let mut lit = Vec::new();
        font::draw(&s, x, y, TEXT, |x, y| lit.push((x, y)));
        for (x, y) in lit {
            self.set(x, y, c);
        }
    }
}

fn action_letter(a: u8) -> char {
    match a {
        1 => 'N',
        2 => 'E',
        3 => 'S',
        4 => 'W',
        _ => '.',
    }
}

/// Encodes `episodes` (played in a row) as an animated GIF at `fps`, the last frame held for
/// `hold` seconds.
pub fn animate(episodes: &[Episode], fps: f64, hold: f64) -> Result<Vec<u8>, VizError> {
    let first = episodes.first().ok_or_else(|| VizError::Episode("no episode to draw".into()))?;
    for ep in episodes {
        ep.validate()?;
        if (ep.width, ep.height) != (first.width, first.height) {
            return Err(VizError::Episode("episodes of different grids in one animation".into()));
        }
    }
    if !(fps.is_finite() && fps > 0.0 && hold.is_finite() && hold >= 0.0) {
        return Err(VizError::Episode(format!("fps {fps} and hold {hold} s")));
    }
    let (gw, gh) = (first.width as usize * CELL, first.height as usize * CELL);
    let (w, h) = (gw + 2 * MARGIN, TITLE + gh + STATUS + MARGIN / 2);
    if w > u16::MAX as usize || h > u16::MAX as usize {
        return Err(VizError::Episode(format!("a {w}×{h} picture is too large for a GIF")));
    }
    let mut bytes = Vec::new();
    {
        let mut enc =
            gif::Encoder::new(&mut bytes, w as u16, h as u16, &palette()).map_err(|e| VizError::Gif(e.to_string()))?;
        enc.set_repeat(gif::Repeat::Infinite).map_err(|e| VizError::Gif(e.to_string()))?;
        let total: usize = episodes.iter().map(|e| e.frames.len()).sum();
        let mut done = 0;
        let delay = (100.0 / fps).round().clamp(2.0, 65_535.0) as u16;
        let last_delay = ((hold * 100.0).round().clamp(0.0, 65_535.0) as u16).max(delay);
        for ep in episodes {
            for k in 0..ep.frames.len() {
                let c = draw(ep, k, w, h);
                let mut frame = gif::Frame::from_indexed_pixels(w as u16, h as u16, c.px, None);
                done += 1;
                frame.delay = if done == total { last_delay } else { delay };
                enc.write_frame(&frame).map_err(|e| VizError::Gif(e.to_string()))?;
            }
        }
    }
    Ok(bytes)
}

fn draw(ep: &Episode, k: usize, w: usize, h: usize) -> Canvas {
    let f = &ep.frames[k];
    let mut c = Canvas { w, h, px: vec![WHITE; w * h] };
    let (gw, gh) = (ep.width as usize * CELL, ep.height as usize * CELL);
    let (gx, gy) = (MARGIN, TITLE);
    for x in 0..=ep.width as usize {
        c.rect(gx + x * CELL, gy, 1, gh, GRID);
    }
    for y in 0..=ep.height as usize {
        c.rect(gx, gy + y * CELL, gw, 1, GRID);
    }
    // Dashed border: the world wraps around.
    for t in (0..gw).step_by(8) {
        c.rect(gx + t, gy, 5.min(gw - t), 2, BORDER);
        c.rect(gx + t, gy + gh - 1, 5.min(gw - t), 2, BORDER);
    }
    for t in (0..gh).step_by(8) {
        c.rect(gx, gy + t, 2, 5.min(gh - t), BORDER);
        c.rect(gx + gw - 1, gy + t, 2, 5.min(gh - t), BORDER);
    }
    let centre =
        |x: u16, y: u16| ((gx + x as usize * CELL + CELL / 2) as i64, (gy + y as usize * CELL + CELL / 2) as i64);
    let clip = (gx as i64 + 2, gy as i64 + 2, (gx + gw) as i64 - 1, (gy + gh) as i64 - 1);
    for j in 1..=k {
        for (p, q) in ep.prey_moves(j) {
            c.line(centre(p.x, p.y), centre(q.x, q.y), 5, clip, PATH);
        }
    }
    for &(i, j) in &f.edges {
        let (pi, pj) = (f.predators[i as usize], f.predators[j as usize]);
        let dx = torus_delta(pi.x, pj.x, ep.width) as i64 * CELL as i64;
        let dy = torus_delta(pi.y, pj.y, ep.height) as i64 * CELL as i64;
        let (a, b) = (centre(pi.x, pi.y), centre(pj.x, pj.y));
        c.line(a, (a.0 + dx, a.1 + dy), 4, clip, EDGE);
        c.line(b, (b.0 - dx, b.1 - dy), 4, clip, EDGE);
    }
    let r = CELL as i64 / 2;
    for p in &f.prey {
        let prey = centre(p.x, p.y);
        c.disc(prey.0, prey.1, 0, r * 5 / 9, PREY);
    }
    for (i, p) in f.predators.iter().enumerate() {
        let (cx, cy) = centre(p.x, p.y);
        c.disc(cx, cy, 0, r * 5 / 7, FIRST_PREDATOR + (i % PREDATOR_COLOURS) as u8);
        let g = predator_glyph(i).to_string();
        let gw = font::width(&g, TEXT) - TEXT;
        c.text(&g, (cx as usize).saturating_sub(gw / 2), (cy as usize).saturating_sub(font::GLYPH_H * TEXT / 2), WHITE);
    }
    for p in ep.captured_cells(k) {
        let at = centre(p.x, p.y);
        c.disc(at.0, at.1, r - 3, r, GOLD);
    }
    let end = ep.frames.last().map_or(0, |l| l.step);
    c.text(&format!("STEP {}/{end}", f.step), MARGIN, 4, INK);
    let y1 = gy + gh + 6;
    let line1 = match &f.actions {
        Some(a) => a
            .iter()
            .enumerate()
            .map(|(i, &a)| format!("{}:{}", predator_glyph(i), action_letter(a)))
            .collect::<Vec<_>>()
            .join(" "),
        None if f.captured => "CAPTURED".to_string(),
        None => "STEP CAP".to_string(),
    };
    c.text(&line1, MARGIN, y1, INK);
    let line2 = format!("COORD {}", crate::edges_text(f));
    c.text(&line2, MARGIN, y1 + 13, EDGE);
    c
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tests::sample;

    #[test]
    fn one_gif_frame_per_state() {
        let ep = sample();
        let bytes = animate(std::slice::from_ref(&ep), 4.0, 1.5).expect("gif");
        let mut opts = gif::DecodeOptions::new();
        opts.set_color_output(gif::ColorOutput::Indexed);
        let mut dec = opts.read_info(bytes.as_slice()).expect("decodes");
        let mut delays = Vec::new();
        while let Some(f) = dec.read_next_frame().expect("frame") {
            delays.push(f.delay);
        }
        assert_eq!(delays.len(), ep.frames.len());
        assert_eq!(delays[0], 25);
        assert_eq!(*delays.last().expect("frames"), 150);
    }

    #[test]
    fn the_capture_is_ringed_in_gold() {
        let ep = sample();
        let last = draw(&ep, 3, 6 * CELL + 2 * MARGIN, TITLE + 5 * CELL + STATUS + MARGIN / 2);
        assert!(last.px.contains(&GOLD));
        let first = draw(&ep, 0, last.w, last.h);
        assert!(!first.px.contains(&GOLD));
        // Frame 1: predators 0 and 1 at (1, 2) and (4, 2) coordinate; the edge crosses cell (3, 2).
        let f1 = draw(&ep, 1, last.w, last.h);
        let (x, y) = (MARGIN + 3 * CELL + CELL / 2, TITLE + 2 * CELL + CELL / 2);
        assert_eq!(f1.px[y * f1.w + x], EDGE);
        assert_eq!(first.px[y * first.w + x], WHITE);
    }
}
