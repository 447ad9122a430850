//! Start configurations of the test protocol: random generation and a small CSV format.
//!
//! The CSV file has a header `prey_x,prey_y,pred0_x,pred0_y,pred1_x,pred1_y` (one more
//! `predK_x,predK_y` pair per further predator; with several prey, `prey0_x,prey0_y,prey1_x,…`
//! in place of `prey_x,prey_y`) and one start configuration per line. Blank
//! lines, surrounding whitespace, `\r\n` line ends and a UTF-8 byte-order mark are accepted;
//! everything else that is wrong is reported with the file, the line and what is wrong.

use std::fmt::Write as _;
use std::io::{self, Write};
use std::path::Path;

use ::world::{Pos, StartConfig, WorldConfig, MAX_AGENTS, MAX_PREY};

use crate::world::{validate_start, PredatorPrey, WorldError};

/// What is wrong with a line of a start-configuration file.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StartsProblem {
    /// The file has no header line.
    #[error("the file is empty (expected the header `{expected}`)")]
    Empty {
        /// The expected header.
        expected: String,
    },
    /// The header is not of the form `prey_x,prey_y,pred0_x,pred0_y,…`.
    #[error("wrong header `{found}`, expected `{expected}`")]
    Header {
        /// The header line as found.
        found: String,
        /// The expected header.
        expected: String,
    },
    /// The header names another number of predators than the configuration has.
    #[error("the header has {found} predators, the world has {expected}")]
    PredatorCount {
        /// Predators in the header.
        found: usize,
        /// Predators in the configuration.
        expected: usize,
    },
    /// The header names another number of prey than the configuration has.
    #[error("the header has {found} prey, the world has {expected} (world.prey)")]
    PreyCount {
        /// Prey in the header.
        found: usize,
        /// Prey in the configuration.
        expected: usize,
    },
    /// A data line has the wrong number of columns.
    #[error("{found} columns, expected {expected}")]
    ColumnCount {
        /// Columns found.
        found: usize,
        /// Columns of the header.
        expected: usize,
    },
    /// A field is not an integer.
    #[error("column `{column}`: `{value}` is not an integer")]
    NotAnInteger {
        /// The column's name.
        column: String,
        /// The field as found.
        value: String,
    },
    /// A coordinate lies outside the grid.
    #[error("column `{column}`: {value} is not in 0..{limit}")]
    OutOfGrid {
        /// The column's name.
        column: String,
        /// The coordinate.
        value: i64,
        /// The grid's width or height.
        limit: u16,
    },
    /// Two pieces share a cell.
    #[error("{0}")]
    SharedCell(WorldError),
    /// The file has a header but no start configurations.
    #[error("no start configurations after the header")]
    NoStarts,
}

/// A start-configuration file that cannot be read or parsed.
#[derive(Debug, thiserror::Error)]
pub enum StartsError {
    /// The file cannot be read or written.
    #[error("{file}: {source}")]
    Io {
        /// The file.
        file: String,
        /// The I/O error.
        source: io::Error,
    },
    /// A line of the file is wrong.
    #[error("{file}:{line}: {problem}")]
    Invalid {
        /// The file.
        file: String,
        /// The 1-based line number.
        line: usize,
        /// What is wrong.
        problem: StartsProblem,
    },
}

/// `count` start configurations for `cfg`, each with the prey and the predators on distinct
/// uniformly random cells, drawn from a stream seeded with `seed`.
///
/// # Panics
///
/// If `cfg` does not pass [`WorldConfig::validate`].
pub fn random_starts(cfg: &WorldConfig, count: usize, seed: u64) -> Vec<StartConfig> {
    let mut world = PredatorPrey::new(cfg, seed);
    (0..count)
        .map(|_| {
            world.reset_random();
            world.state()
        })
        .collect()
}

/// The CSV header for `prey` prey and `predators` predators.
pub fn starts_header(prey: usize, predators: usize) -> String {
    let mut h = if prey <= 1 {
        String::from("prey_x,prey_y")
    } else {
        (0..prey).map(|q| format!("prey{q}_x,prey{q}_y")).collect::<Vec<_>>().join(",")
    };
    for k in 0..predators {
        // Writing to a String cannot fail.
        let _ = write!(h, ",pred{k}_x,pred{k}_y");
    }
    h
}

/// Parses a start-configuration CSV text for `cfg`; `file` names the source in errors.
pub fn parse_starts(text: &str, file: &str, cfg: &WorldConfig) -> Result<Vec<StartConfig>, StartsError> {
    let n = cfg.predators as usize;
    let prey = cfg.prey as usize;
    let grid = cfg.grid();
    let invalid = |line: usize, problem| StartsError::Invalid { file: file.to_string(), line, problem };
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let mut lines = text.lines().enumerate().map(|(k, l)| (k + 1, l.trim())).filter(|(_, l)| !l.is_empty());

    let Some((header_line, header)) = lines.next() else {
        return Err(invalid(1, StartsProblem::Empty { expected: starts_header(prey, n) }));
    };
    let columns: Vec<&str> = header.split(',').map(str::trim).collect();
    let (found_prey, found) = header_pieces(&columns).ok_or_else(|| {
        invalid(header_line, StartsProblem::Header { found: header.to_string(), expected: starts_header(prey, n) })
    })?;
    if found_prey != prey {
        return Err(invalid(header_line, StartsProblem::PreyCount { found: found_prey, expected: prey }));
    }
    if found != n {
        return Err(invalid(header_line, StartsProblem::PredatorCount { found, expected: n }));
    }

    let mut starts = Vec::new();
    for (line, text) in lines {
        let fields: Vec<&str> = text.split(',').map(str::trim).collect();
        if fields.len() != columns.len() {
            return Err(invalid(line, StartsProblem::ColumnCount { found: fields.len(), expected: columns.len() }));
        }
        let mut coords = [0u16; 2 * (MAX_AGENTS + MAX_PREY)];
        for (k, (field, column)) in fields.iter().zip(&columns).enumerate() {
            let value: i64 = field.parse().map_err(|_| {
                invalid(line, StartsProblem::NotAnInteger { column: column.to_string(), value: field.to_string() })
            })?;
            let limit = if k % 2 == 0 { grid.width } else { grid.height };
            if !(0..limit as i64).contains(&value) {
                return Err(invalid(line, StartsProblem::OutOfGrid { column: column.to_string(), value, limit }));
            }
            coords[k] = value as u16;
        }
        let pos = |k: usize| Pos { x: coords[2 * k], y: coords[2 * k + 1] };
        let mut start = StartConfig::new(&[], &[]);
        for (q, p) in start.prey[..prey].iter_mut().enumerate() {
            *p = pos(q);
        }
        for (i, p) in start.predators[..n].iter_mut().enumerate() {
            *p = pos(prey + i);
        }
        validate_start(grid, prey, n, &start).map_err(|e| invalid(line, StartsProblem::SharedCell(e)))?;
        starts.push(start);
    }
    if starts.is_empty() {
        return Err(invalid(header_line, StartsProblem::NoStarts));
    }
    Ok(starts)
}

/// The numbers of prey and of predators named by a header's columns, if it is a well-formed
/// header.
fn header_pieces(columns: &[&str]) -> Option<(usize, usize)> {
    let prey = if columns.first() == Some(&"prey_x") {
        1
    } else {
        (0..MAX_PREY).take_while(|q| columns.get(2 * q) == Some(&format!("prey{q}_x").as_str())).count()
    };
    if prey == 0 {
        return None;
    }
    let (prey_columns, preds) = columns.split_at_checked(2 * prey)?;
    let pairs = preds.chunks_exact(2);
    if prey_columns != starts_header(prey, 0).split(',').collect::<Vec<_>>() || !pairs.remainder().is_empty() {
        return None;
    }
    let found = pairs.len();
    let well_formed =
        pairs.enumerate().all(|(k, pair)| pair[0] == format!("pred{k}_x") && pair[1] == format!("pred{k}_y"));
    (well_formed && found <= MAX_AGENTS).then_some((prey, found))
}

/// Reads and parses a start-configuration CSV file for `cfg`.
pub fn load_starts(path: &Path, cfg: &WorldConfig) -> Result<Vec<StartConfig>, StartsError> {
    let file = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|source| StartsError::Io { file: file.clone(), source })?;
    parse_starts(&text, &file, cfg)
}

/// Writes `starts` (the first `prey` prey and `predators` predators of each) as CSV, header
/// first.
pub fn write_starts<W: Write>(mut out: W, starts: &[StartConfig], prey: usize, predators: usize) -> io::Result<()> {
    let n = predators.min(MAX_AGENTS);
    let k = prey.clamp(1, MAX_PREY);
    writeln!(out, "{}", starts_header(k, n))?;
    for s in starts {
        for (q, p) in s.prey[..k].iter().enumerate() {
            write!(out, "{}{},{}", if q == 0 { "" } else { "," }, p.x, p.y)?;
        }
        for p in &s.predators[..n] {
            write!(out, ",{},{}", p.x, p.y)?;
        }
        writeln!(out)?;
    }
    out.flush()
}

/// Writes `starts` to a CSV file at `path` (see [`write_starts`]).
pub fn save_starts(path: &Path, starts: &[StartConfig], prey: usize, predators: usize) -> Result<(), StartsError> {
    let io_err = |source| StartsError::Io { file: path.display().to_string(), source };
    let f = std::fs::File::create(path).map_err(io_err)?;
    write_starts(io::BufWriter::new(f), starts, prey, predators).map_err(io_err)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg(n: u8) -> WorldConfig {
        WorldConfig { predators: n, ..WorldConfig::default() }
    }

    fn problem(text: &str, cfg: &WorldConfig) -> (usize, StartsProblem, String) {
        let e = parse_starts(text, "starts.csv", cfg).expect_err("a parse error");
        let msg = e.to_string();
        match e {
            StartsError::Invalid { line, problem, .. } => (line, problem, msg),
            other => panic!("expected an invalid line, got {other:?}"),
        }
    }

    #[test]
    fn random_starts_are_valid_distinct_and_reproducible() {
        for n in [2u8, 4, 8] {
            let c = cfg(n);
            let s = random_starts(&c, 500, 9);
            assert_eq!(s.len(), 500);
            for st in &s {
                validate_start(c.grid(), 1, n as usize, st).unwrap();
                assert!(st.predators[n as usize..].iter().all(|p| *p == Pos::default()));
            }
            assert_eq!(s, random_starts(&c, 500, 9));
            assert_ne!(s, random_starts(&c, 500, 10));
        }
    }

    #[test]
    fn round_trip() {
        for n in [2u8, 3, 8] {
            let c = cfg(n);
            let s = random_starts(&c, 50, 1);
            let mut buf = Vec::new();
            write_starts(&mut buf, &s, 1, n as usize).unwrap();
            let text = String::from_utf8(buf).unwrap();
            assert!(text.starts_with(&starts_header(1, n as usize)));
            assert_eq!(parse_starts(&text, "mem", &c).unwrap(), s);
        }
    }

    #[test]
    fn several_prey_round_trip_and_a_header_of_the_wrong_prey_count() {
        let c = WorldConfig { predators: 3, prey: 2, ..WorldConfig::default() };
        let s = random_starts(&c, 5, 4);
        let mut buf = Vec::new();
        write_starts(&mut buf, &s, 2, 3).unwrap();
        let text = String::from_utf8(buf).unwrap();
        assert!(text.starts_with("prey0_x,prey0_y,prey1_x,prey1_y,pred0_x,pred0_y,pred1_x,"), "{text}");
        assert_eq!(parse_starts(&text, "s.csv", &c).unwrap(), s);
        // A one-prey file for a two-prey world says so.
        let (line, p, msg) =
            problem("prey_x,prey_y,pred0_x,pred0_y,pred1_x,pred1_y,pred2_x,pred2_y\n1,2,3,4,5,6,7,8", &c);
        assert_eq!((line, p), (1, StartsProblem::PreyCount { found: 1, expected: 2 }));
        assert!(msg.contains("world.prey"), "{msg}");
        let (_, p, _) = problem(
            "prey0_x,prey0_y,prey1_x,prey1_y,pred0_x,pred0_y,pred1_x,pred1_y,pred2_x,pred2_y\n1,1,1,1,3,4,5,6,7,8",
            &c,
        );
        assert!(matches!(p, StartsProblem::SharedCell(_)), "{p:?}");
    }

    #[test]
    fn file_round_trip_and_missing_file() {
        let dir = std::env::temp_dir().join(format!("scq-starts-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("starts.csv");
        let c = cfg(2);
        let s = random_starts(&c, 20, 3);
        save_starts(&path, &s, 1, 2).unwrap();
        assert_eq!(load_starts(&path, &c).unwrap(), s);
        let missing = dir.join("missing.csv");
        let e = load_starts(&missing, &c).unwrap_err();
        assert!(matches!(e, StartsError::Io { .. }));
        assert!(e.to_string().contains("missing.csv"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn header_and_format() {
        assert_eq!(starts_header(1, 2), "prey_x,prey_y,pred0_x,pred0_y,pred1_x,pred1_y");
        let c = cfg(2);
        let text = "\u{feff}prey_x, prey_y ,pred0_x,pred0_y,pred1_x,pred1_y\r\n\r\n 1, 2,3,4,5,6 \r\n9,9,0,0,0,9\n\n";
        let s = parse_starts(text, "mem", &c).unwrap();
        assert_eq!(s.len(), 2);
        assert_eq!(s[0].prey[0], Pos { x: 1, y: 2 });
        assert_eq!(s[0].predators[..2], [Pos { x: 3, y: 4 }, Pos { x: 5, y: 6 }]);
        assert_eq!(s[1].predators[1], Pos { x: 0, y: 9 });
    }

    #[test]
    fn bad_input_names_file_line_and_problem() {
        let c = cfg(2);
        let h = starts_header(1, 2);

        let (line, p, msg) = problem("", &c);
        assert_eq!(line, 1);
        assert!(matches!(p, StartsProblem::Empty { .. }));
        assert!(msg.starts_with("starts.csv:1: "), "{msg}");

        let (line, p, msg) = problem("prey_x,prey_y,pred0_x,pred0_y,pred2_x,pred2_y\n1,2,3,4,5,6", &c);
        assert_eq!(line, 1);
        assert!(matches!(p, StartsProblem::Header { .. }), "{p:?}");
        assert!(msg.contains("wrong header"), "{msg}");

        let (_, p, _) = problem("x,y,pred0_x,pred0_y,pred1_x,pred1_y\n1,2,3,4,5,6", &c);
        assert!(matches!(p, StartsProblem::Header { .. }));

        let (line, p, msg) = problem(&format!("{}\n1,2,3,4,5,6,7,8", starts_header(1, 3)), &c);
        assert_eq!(line, 1);
        assert_eq!(p, StartsProblem::PredatorCount { found: 3, expected: 2 });
        assert!(msg.contains("3 predators"), "{msg}");

        let (line, p, msg) = problem(&format!("{h}\n1,2,3,4,5,6\n\n1,2,3,4,5"), &c);
        assert_eq!(line, 4);
        assert_eq!(p, StartsProblem::ColumnCount { found: 5, expected: 6 });
        assert!(msg.starts_with("starts.csv:4: 5 columns"), "{msg}");

        let (line, p, msg) = problem(&format!("{h}\n1,2,3,x4,5,6"), &c);
        assert_eq!(line, 2);
        assert_eq!(p, StartsProblem::NotAnInteger { column: "pred0_y".into(), value: "x4".into() });
        assert!(msg.contains("pred0_y") && msg.contains("x4"), "{msg}");

        let (_, p, _) = problem(&format!("{h}\n1,2,3,4.5,5,6"), &c);
        assert!(matches!(p, StartsProblem::NotAnInteger { .. }));
        let (_, p, _) = problem(&format!("{h}\n1,2,3,,5,6"), &c);
        assert!(matches!(p, StartsProblem::NotAnInteger { .. }));

        let (line, p, msg) = problem(&format!("{h}\n1,2,3,4,10,6"), &c);
        assert_eq!(line, 2);
        assert_eq!(p, StartsProblem::OutOfGrid { column: "pred1_x".into(), value: 10, limit: 10 });
        assert!(msg.contains("pred1_x") && msg.contains("10"), "{msg}");
        let (_, p, _) = problem(&format!("{h}\n-1,2,3,4,5,6"), &c);
        assert!(matches!(p, StartsProblem::OutOfGrid { value: -1, .. }));

        let (line, p, msg) = problem(&format!("{h}\n1,2,3,4,5,6\n1,2,3,4,1,2"), &c);
        assert_eq!(line, 3);
        assert!(matches!(p, StartsProblem::SharedCell(_)));
        assert!(msg.contains("prey and predator 1 share the cell (1, 2)"), "{msg}");

        let (line, p, _) = problem(&format!("\n{h}\n\n"), &c);
        assert_eq!((line, p), (2, StartsProblem::NoStarts));
    }

    #[test]
    fn grid_size_is_respected() {
        let c = WorldConfig { width: 12, height: 5, ..WorldConfig::default() };
        let h = starts_header(1, 2);
        assert!(parse_starts(&format!("{h}\n11,4,0,0,1,1"), "mem", &c).is_ok());
        let (_, p, _) = problem(&format!("{h}\n11,5,0,0,1,1"), &c);
        assert_eq!(p, StartsProblem::OutOfGrid { column: "prey_y".into(), value: 5, limit: 5 });
    }
}
