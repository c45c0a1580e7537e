//! OpenSim `.trc` marker files (PathFileType 4).
//!
//! ```text
//! PathFileType  4  (X/Y/Z)  walk.trc
//! DataRate  CameraRate  NumFrames  NumMarkers  Units  OrigDataRate  OrigDataStartFrame  OrigNumFrames
//! 100       100         2          2           mm     100           1                   2
//! Frame#  Time   LASI               RASI
//!                X1    Y1    Z1     X2    Y2    Z2
//!
//! 1       0.00   10.0  950.0  -120.0  12.0  951.0  120.0
//! 2       0.01   10.5  950.2  -120.1              <- RASI missing
//! ```
//!
//! Fields are separated by tabs or, in files without tabs, by runs of spaces. With tabs an empty
//! field is a missing coordinate; with either, a row may stop early, and the markers it leaves
//! out are missing. A marker is missing as a whole: a triplet with some coordinates given and
//! others empty is an error, since no exporter writes that on purpose. `NaN` also reads as
//! missing, and so does a sample written as exactly (0, 0, 0), the exporters' "not seen"
//! ([`super::gaps`]). Blank lines are skipped anywhere.

use std::fmt::Write as _;
use std::path::Path;

use super::{checked, read_text, Counted, MarkerError, MarkerTrajectory, Result, Units};
use crate::text::sanitize;

/// Read a `.trc` file; `units_override` replaces the header's `Units`.
pub fn read_trc(path: &Path, units_override: Option<Units>) -> Result<MarkerTrajectory> {
    let text = read_text(path)?;
    parse_trc(&text, path, units_override)
}

/// Split a line into fields: on tabs when it has any (keeping empty fields), else on whitespace.
fn fields(line: &str) -> Vec<&str> {
    if line.contains('\t') {
        line.split('\t').map(str::trim).collect()
    } else {
        line.split_whitespace().collect()
    }
}

/// The non-empty fields of a header line (tab-separated headers pad with empty fields).
fn tokens(line: &str) -> Vec<&str> {
    fields(line).into_iter().filter(|f| !f.is_empty()).collect()
}

/// Parse `.trc` text; `file` is used in messages only. Zero-filled samples read as missing
/// ([`super::gaps`]).
pub fn parse_trc(text: &str, file: &Path, units_override: Option<Units>) -> Result<MarkerTrajectory> {
    parse_counted(text, file, units_override).map(|(t, _)| t)
}

/// [`parse_trc`], with how many zero-filled samples each marker had.
pub(crate) fn parse_counted(text: &str, file: &Path, units_override: Option<Units>) -> Result<Counted> {
    let syntax = |line: usize, msg: String| MarkerError::Syntax { file: file.to_path_buf(), line, msg };
    let mut lines =
        text.lines().enumerate().map(|(i, l)| (i + 1, l.trim_end_matches('\r'))).filter(|(_, l)| !l.trim().is_empty());
    let mut last_line = 0;
    let mut next_header = |what: &str| -> Result<(usize, &str)> {
        match lines.next() {
            Some((n, l)) => {
                last_line = n;
                Ok((n, l))
            }
            None => Err(syntax(last_line + 1, format!("file ends before the {what}"))),
        }
    };

    let (n1, l1) = next_header("`PathFileType 4 (X/Y/Z) <file>` line")?;
    if !tokens(l1).first().is_some_and(|t| t.eq_ignore_ascii_case("PathFileType")) {
        return Err(syntax(
            n1,
            format!("expected the `PathFileType 4 (X/Y/Z) <file>` line of a .trc file, found `{}`", clip(l1)),
        ));
    }

    let (n2, l2) = next_header("header keys (`DataRate CameraRate NumFrames NumMarkers Units …`)")?;
    let keys = tokens(l2);
    let (n3, l3) = next_header("header values")?;
    let values = tokens(l3);
    if values.len() != keys.len() {
        return Err(MarkerError::FieldCount {
            file: file.to_path_buf(),
            line: n3,
            found: values.len(),
            expected: format!("one value per header key of line {n2} ({}: {})", keys.len(), keys.join(" ")),
        });
    }
    let find = |key: &str| keys.iter().position(|k| k.eq_ignore_ascii_case(key));
    let need = |key: &str| {
        find(key).ok_or_else(|| syntax(n2, format!("expected header key `{key}` (keys found: {})", keys.join(" "))))
    };
    let count = |key: &str| -> Result<usize> {
        let j = need(key)?;
        values[j].parse::<usize>().map_err(|_| {
            syntax(n3, format!("column {} ({key}): expected a whole number, found `{}`", j + 1, values[j]))
        })
    };
    let num_frames = count("NumFrames")?;
    let num_markers = count("NumMarkers")?;
    let units_col = need("Units")?;
    let units = match units_override {
        Some(u) => u,
        None => Units::parse(values[units_col]).ok_or_else(|| MarkerError::UnknownUnits {
            file: file.to_path_buf(),
            line: n3,
            found: values[units_col].to_string(),
        })?,
    };
    let rate = match find("DataRate") {
        None => None,
        Some(j) => match values[j].parse::<f64>() {
            // OpenSim writes 0 when the rate is unknown; a time column is always there.
            Ok(0.0) => None,
            Ok(r) if r.is_finite() && r > 0.0 => Some(r),
            _ => {
                return Err(MarkerError::NotANumber {
                    file: file.to_path_buf(),
                    line: n3,
                    column: j + 1,
                    what: "DataRate, in Hz, ≥ 0".into(),
                    found: values[j].to_string(),
                })
            }
        },
    };

    let (n4, l4) = next_header("marker-name row (`Frame# Time <marker> …`)")?;
    let head = fields(l4);
    let named = |i: usize, want: &[&str]| head.get(i).is_some_and(|h| want.iter().any(|w| h.eq_ignore_ascii_case(w)));
    if !named(0, &["Frame#", "Frame"]) || !named(1, &["Time"]) {
        return Err(syntax(n4, format!("expected the marker-name row `Frame# Time <marker> …`, found `{}`", clip(l4))));
    }
    let names: Vec<String> = head[2..].iter().filter(|h| !h.is_empty()).map(|h| h.to_string()).collect();
    super::check_unique(&names).map_err(|(n, j, i)| {
        syntax(
            n4,
            format!("marker `{}` is named twice (markers {} and {}); names must be unique", sanitize(n), j + 1, i + 1),
        )
    })?;
    if names.len() != num_markers {
        return Err(MarkerError::CountMismatch {
            file: file.to_path_buf(),
            line: n4,
            key: "NumMarkers",
            declared: num_markers.to_string(),
            actual: format!("the marker-name row names {} markers", names.len()),
        });
    }
    let nm = names.len();

    let (n5, l5) = next_header("coordinate-label row (`X1 Y1 Z1 …`)")?;
    let axes = tokens(l5);
    if axes.first().is_some_and(|a| a.parse::<f64>().is_ok()) {
        return Err(syntax(
            n5,
            format!("expected the coordinate-label row `X1 Y1 Z1 …` for {nm} markers, found a data row"),
        ));
    }
    if axes.len() != 3 * nm {
        return Err(MarkerError::FieldCount {
            file: file.to_path_buf(),
            line: n5,
            found: axes.len(),
            expected: format!("3 coordinate labels (X1 Y1 Z1 …) for each of the {nm} markers = {}", 3 * nm),
        });
    }

    let scale = units.per_metre();
    // The header's count is unchecked until the rows are read: reserve no more than the lines
    // left could hold, so `NumFrames = 10^12` cannot ask for terabytes.
    let room = num_frames.min(text.bytes().filter(|&b| b == b'\n').count() + 1);
    let mut times: Vec<f64> = Vec::with_capacity(room);
    let mut frames = Vec::with_capacity(room);
    let mut first_data = None;
    let mut prev_line = 0;
    for (n, line) in lines {
        first_data.get_or_insert(n);
        let tabbed = line.contains('\t');
        let row = fields(line);
        let mut full = 2 + 3 * nm;
        // Tab-separated writers often end rows with a tab; extra fields are fine while empty.
        if tabbed {
            while row.len() > full && row[full].is_empty() {
                full += 1;
            }
        }
        if row.len() < 2 || row.len() > full {
            return Err(MarkerError::FieldCount {
                file: file.to_path_buf(),
                line: n,
                found: row.len(),
                expected: format!(
                    "Frame#, Time and at most 3 coordinates for each of the {nm} markers = {}",
                    2 + 3 * nm
                ),
            });
        }
        let coords = row.len() - 2;
        if !tabbed && !coords.is_multiple_of(3) {
            return Err(MarkerError::FieldCount {
                file: file.to_path_buf(),
                line: n,
                found: row.len(),
                expected: format!(
                    "Frame#, Time and 3 coordinates per marker (2 + 3k for k ≤ {nm} markers); a space-separated row can \
                     leave out only whole trailing markers"
                ),
            });
        }
        let number = |col: usize, what: &str| -> Result<f64> {
            match row[col].parse::<f64>() {
                Ok(v) if v.is_finite() => Ok(v),
                _ => Err(MarkerError::NotANumber {
                    file: file.to_path_buf(),
                    line: n,
                    column: col + 1,
                    what: what.into(),
                    found: row[col].to_string(),
                }),
            }
        };
        number(0, "Frame#")?;
        let t = number(1, "Time")?;
        if let Some(&prev) = times.last() {
            // Both are finite, so `<=` is the negation of `>`.
            if t <= prev {
                return Err(syntax(
                    n,
                    format!("Time {t} is not after {prev} on line {prev_line}; expected strictly increasing times"),
                ));
            }
        }
        let mut frame = Vec::with_capacity(nm);
        for (m, name) in names.iter().enumerate() {
            let cols = [(2 + 3 * m, "X"), (3 + 3 * m, "Y"), (4 + 3 * m, "Z")];
            let span = format!(" (columns {}–{})", 3 + 3 * m, 5 + 3 * m);
            let p = super::parse_point(
                &row,
                cols,
                scale,
                file,
                (n, frames.len() + 1),
                &format!("marker `{}`", sanitize(name)),
                &span,
            )?;
            frame.push(p);
        }
        times.push(t);
        frames.push(frame);
        prev_line = n;
    }
    if frames.len() != num_frames {
        let rows = match (first_data, frames.len()) {
            (_, 0) | (None, _) => "the file has no data rows".to_string(),
            (Some(a), k) => format!("the file has {k} data rows (lines {a}–{prev_line})"),
        };
        return Err(MarkerError::CountMismatch {
            file: file.to_path_buf(),
            line: n3,
            key: "NumFrames",
            declared: num_frames.to_string(),
            actual: rows,
        });
    }
    checked(file, MarkerTrajectory { names, times, rate, frames, meta: None })
}

/// The start of a line, for messages about lines that may be long.
fn clip(line: &str) -> String {
    let t = line.trim().replace('\t', " ");
    let t = match t.char_indices().nth(60) {
        Some((i, _)) => format!("{}…", &t[..i]),
        None => t,
    };
    sanitize(&t)
}

/// Render a trajectory as `.trc` text in `units`; `file_name` goes on the first line.
///
/// Without a declared rate, `DataRate` is estimated from the time span (0 for a single frame).
/// Values are written in their shortest exact form, so metres survive a round trip bit for bit.
pub fn format_trc(traj: &MarkerTrajectory, units: Units, file_name: &str) -> std::result::Result<String, String> {
    traj.validate()?;
    let n = traj.len();
    let rate = traj.rate.unwrap_or_else(|| match (traj.times.first(), traj.times.last()) {
        (Some(a), Some(b)) if n > 1 => (n - 1) as f64 / (b - a),
        _ => 0.0,
    });
    let mut s = String::with_capacity(64 * (n + 6) * (1 + traj.n_markers()));
    // Writing into a String cannot fail; the results are discarded for that reason.
    let _ = writeln!(s, "PathFileType\t4\t(X/Y/Z)\t{file_name}");
    let _ = writeln!(
        s,
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames"
    );
    let _ = writeln!(s, "{rate}\t{rate}\t{n}\t{}\t{}\t{rate}\t1\t{n}", traj.n_markers(), units.label());
    s.push_str("Frame#\tTime");
    for name in &traj.names {
        let _ = write!(s, "\t{name}\t\t");
    }
    s.push_str("\n\t");
    for m in 1..=traj.n_markers() {
        let _ = write!(s, "\tX{m}\tY{m}\tZ{m}");
    }
    s.push_str("\n\n");
    let scale = units.per_metre();
    for (f, (t, frame)) in traj.times.iter().zip(&traj.frames).enumerate() {
        let _ = write!(s, "{}\t{t}", f + 1);
        for p in frame {
            if p.iter().all(|c| c.is_finite()) {
                let _ = write!(s, "\t{}\t{}\t{}", p[0] * scale, p[1] * scale, p[2] * scale);
            } else {
                s.push_str("\t\t\t");
            }
        }
        s.push('\n');
    }
    Ok(s)
}

/// Write a trajectory as a `.trc` file in `units`, atomically (temporary file, then rename).
pub fn write_trc(path: &Path, traj: &MarkerTrajectory, units: Units) -> Result<()> {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let text = format_trc(traj, units, &name).map_err(|msg| MarkerError::Content { file: path.to_path_buf(), msg })?;
    crate::io::write_atomic(path, text.as_bytes()).map_err(|e| MarkerError::Io { file: e.file, source: e.source })
}
