//! Learning-curve figures in the style of the paper's Fig. 5 (Kok & Vlassis
//! 2004): capture time of the greedy policy (y, in steps) against training
//! episodes (x), one line per method, with a legend.
//!
//! Figures are SVG files drawn with the plotters SVG backend; text is
//! emitted as SVG `<text>` elements, so no system fonts are needed.

use std::path::Path;

use plotters::coord::Shift;
use plotters::prelude::*;

use crate::results::{write_file, Curve, ResultsError};

/// Width of the figures in pixels.
const WIDTH: u32 = 900;
/// Height of the figures in pixels.
const HEIGHT: u32 = 560;

/// One line of a learning-curve figure.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// Legend label.
    pub label: String,
    /// Training episodes of the test points (x values).
    pub episodes: Vec<u64>,
    /// Capture times at the test points (y values); same length as
    /// `episodes`.
    pub values: Vec<f64>,
}

impl Series {
    /// The mean curve of a [`Curve`] (e.g. read back with
    /// [`crate::results::read_curve_csv`]) as a series with the given label.
    pub fn from_curve(label: impl Into<String>, curve: &Curve) -> Self {
        Series { label: label.into(), episodes: curve.episodes.clone(), values: curve.mean.clone() }
    }
}

/// The default upper end of the y axis for `series`:
/// `min(max value, 4 × median of the last quarter of the values)`.
///
/// The last quarter (rounded up, at least one value) is taken from each
/// series and the median is over all those values together, so that the
/// huge capture times of the first test points (up to the episode cap) do
/// not flatten the converged part of the curves. Non-finite and negative
/// values are ignored; without any usable positive value the result is 1.
pub fn auto_y_max(series: &[Series]) -> f64 {
    let mut max = f64::NEG_INFINITY;
    let mut tail = Vec::new();
    for s in series {
        let vals: Vec<f64> = s.values.iter().copied().filter(|v| v.is_finite() && *v >= 0.0).collect();
        if vals.is_empty() {
            continue;
        }
        max = vals.iter().copied().fold(max, f64::max);
        let q = vals.len().div_ceil(4);
        tail.extend_from_slice(&vals[vals.len() - q..]);
    }
    if tail.is_empty() || max <= 0.0 {
        return 1.0;
    }
    tail.sort_by(f64::total_cmp);
    let n = tail.len();
    let median = if n % 2 == 1 { tail[n / 2] } else { 0.5 * (tail[n / 2 - 1] + tail[n / 2]) };
    let top = max.min(4.0 * median);
    if top > 0.0 && top.is_finite() {
        top
    } else {
        max
    }
}

/// Writes an SVG learning-curve figure with one line per series.
///
/// x: training episodes (from 0 to the largest episode), y: capture time in
/// steps from 0 to `y_max`, or by default to [`auto_y_max`]; values above
/// the range are clamped to its top (and below 0 to 0), non-finite values
/// are skipped. Each series gets a distinct colour and a legend entry. An
/// empty `series` slice or empty/one-point series give a valid (trivial)
/// figure. Errors: a series whose `episodes` and `values` differ in length
/// or a `y_max` that is not a positive finite number
/// ([`ResultsError::Inconsistent`]), drawing errors ([`ResultsError::Plot`])
/// and I/O errors ([`ResultsError::Io`]), all naming `path`. The parent
/// directory is created if needed.
pub fn write_curves_svg(
    path: impl AsRef<Path>,
    title: &str,
    series: &[Series],
    y_max: Option<f64>,
) -> Result<(), ResultsError> {
    let path = path.as_ref();
    let inconsistent = |message: String| ResultsError::Inconsistent { path: path.to_path_buf(), message };
    for s in series {
        if s.episodes.len() != s.values.len() {
            return Err(inconsistent(format!(
                "series `{}` has {} episodes but {} values",
                s.label,
                s.episodes.len(),
                s.values.len()
            )));
        }
    }
    let y_top = match y_max {
        Some(y) if y.is_finite() && y > 0.0 => y,
        Some(y) => return Err(inconsistent(format!("y_max must be positive, got {y}"))),
        None => auto_y_max(series),
    };
    let x_top = series.iter().flat_map(|s| s.episodes.iter().copied()).max().filter(|&x| x > 0).unwrap_or(1) as f64;

    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (WIDTH, HEIGHT)).into_drawing_area();
        let plot_err =
            |e: &dyn std::fmt::Display| ResultsError::Plot { path: path.to_path_buf(), message: e.to_string() };
        draw_chart(&root, title, series, x_top, y_top).map_err(|e| plot_err(&e))?;
        root.present().map_err(|e| plot_err(&e))?;
    }
    write_file(path, &svg)
}

/// Draws the chart onto `root`; the y range is `0 .. 1.05 × y_top`.
fn draw_chart<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    series: &[Series],
    x_top: f64,
    y_top: f64,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(root)
        .caption(title, ("sans-serif", 22))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..x_top, 0.0..y_top * 1.05)?;

    let x_fmt = |x: &f64| format!("{x:.0}");
    let y_fmt = |y: &f64| {
        if y_top >= 10.0 {
            format!("{y:.0}")
        } else {
            format!("{y:.2}")
        }
    };
    chart
        .configure_mesh()
        .x_desc("Training episodes")
        .y_desc("Capture time (steps)")
        .x_label_formatter(&x_fmt)
        .y_label_formatter(&y_fmt)
        .light_line_style(WHITE.mix(0.0))
        .draw()?;

    for (i, s) in series.iter().enumerate() {
        let style = Palette99::pick(i).stroke_width(2);
        let points: Vec<(f64, f64)> = s
            .episodes
            .iter()
            .zip(&s.values)
            .filter(|(_, v)| v.is_finite())
            .map(|(&e, &v)| (e as f64, v.clamp(0.0, y_top)))
            .collect();
        // A single point would be invisible as a line: mark it.
        let point_size = if points.len() == 1 { 3 } else { 0 };
        chart
            .draw_series(LineSeries::new(points, style).point_size(point_size))?
            .label(s.label.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
    }

    if !series.is_empty() {
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .draw()?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::fs;
    use std::path::PathBuf;

    fn temp_dir(tag: &str) -> PathBuf {
        crate::test_dir(&format!("plot-{tag}"))
    }

    fn series(label: &str, start: f64, end: f64, n: u64) -> Series {
        let episodes: Vec<u64> = (1..=n).map(|k| 500 * k).collect();
        let values = (0..n).map(|k| end + (start - end) * (-(k as f64) / 5.0).exp()).collect();
        Series { label: label.to_string(), episodes, values }
    }

    #[test]
    fn writes_svg_with_two_series() {
        let dir = temp_dir("two");
        let path = dir.join("fig").join("curves.svg");
        let s = vec![series("Sparse cooperative", 1000.0, 13.14, 40), series("MDP learners", 1000.0, 12.87, 40)];
        write_curves_svg(&path, "Capture times (Fig. 5)", &s, None).expect("write svg");
        let text = fs::read_to_string(&path).expect("read svg");
        assert!(text.contains("<svg"));
        assert!(text.contains("Sparse cooperative"));
        assert!(text.contains("MDP learners"));
        assert!(text.contains("Training episodes"));
        let _ = fs::remove_dir_all(&dir);
    }

    #[test]
    fn trivial_inputs_do_not_panic() {
        let dir = temp_dir("trivial");
        let empty = dir.join("empty.svg");
        write_curves_svg(&empty, "empty", &[], None).expect("no series");
        assert!(fs::read_to_string(&empty).expect("read").contains("<svg"));

        let one = vec![
            Series { label: "one point".to_string(), episodes: vec![500], values: vec![42.0] },
            Series { label: "no points".to_string(), episodes: vec![], values: vec![] },
            Series { label: "at zero".to_string(), episodes: vec![0], values: vec![f64::NAN] },
        ];
        let p = dir.join("one.svg");
        write_curves_svg(&p, "one", &one, None).expect("one point");
        assert!(fs::read_to_string(&p).expect("read").contains("one point"));
        write_curves_svg(&p, "one", &one, Some(100.0)).expect("explicit y_max");

        let bad = vec![Series { label: "bad".to_string(), episodes: vec![1, 2], values: vec![1.0] }];
        let err = write_curves_svg(dir.join("bad.svg"), "bad", &bad, None).expect_err("lengths");
        assert!(err.to_string().contains("bad.svg"));
        assert!(write_curves_svg(dir.join("bad.svg"), "bad", &one, Some(0.0)).is_err());
        let _ = fs::remove_dir_all(&dir);
    }

    #[test]
    fn auto_range_ignores_early_peaks() {
        // Last quarter of 8 values = [10, 10]; median 10 -> 4 × 10 = 40 < 1000.
        let s = Series {
            label: "a".to_string(),
            episodes: (1..=8).collect(),
            values: vec![1000.0, 500.0, 100.0, 50.0, 20.0, 12.0, 10.0, 10.0],
        };
        assert_eq!(auto_y_max(std::slice::from_ref(&s)), 40.0);
        // Flat curve: max wins.
        let flat = Series { label: "b".to_string(), episodes: vec![1, 2], values: vec![5.0, 5.0] };
        assert_eq!(auto_y_max(&[flat]), 5.0);
        assert_eq!(auto_y_max(&[]), 1.0);
    }
}
