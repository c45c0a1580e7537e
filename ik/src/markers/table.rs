//! The simple CSV and JSON marker layouts.
//!
//! CSV: a header row, then one row per frame. The first column is `time` (seconds), or `frame`
//! then `time`; every marker has three columns named `<marker>_x`, `<marker>_y`, `<marker>_z`
//! (`<marker>.x` and `<marker>:X` work too, in any case and any column order). Fields are
//! separated by commas, or by tabs or semicolons when the header has no comma; surrounding
//! double quotes are dropped (quoted fields may not contain the separator). An empty field,
//! `NaN`, or a point written as exactly (0, 0, 0) ([`super::gaps`]) is a missing sample; lines
//! starting with `#` are comments.
//!
//! ```text
//! time,LASI_x,LASI_y,LASI_z,RASI_x,RASI_y,RASI_z
//! 0.00,0.01,0.95,-0.12,0.012,0.951,0.12
//! 0.01,0.0105,0.9502,-0.1201,,,
//! ```
//!
//! JSON (`units` defaults to metres; `time` may be left out when `rate` is given, and then
//! starts at 0; `NaN` as written by Python's `json` module reads as `null`; `null` and
//! `[0, 0, 0]` are missing samples):
//!
//! ```json
//! { "units": "mm", "rate": 100,
//!   "time": [0.0, 0.01],
//!   "markers": { "LASI": [[10.0, 950.0, -120.0], null] } }
//! ```

use std::fmt;
use std::path::Path;

use serde::de::{self, Deserializer, MapAccess, Visitor};
use serde::Deserialize;

use super::{checked, read_text, Counted, MarkerError, MarkerTrajectory, Result, Units, MAX_COORDINATE_M};
use crate::text::sanitize;
use std::collections::{HashMap, HashSet};

/// Read a CSV marker file; its values are in `units` (default metres).
pub fn read_csv(path: &Path, units: Option<Units>) -> Result<MarkerTrajectory> {
    let text = read_text(path)?;
    parse_csv(&text, path, units)
}

/// Read a JSON marker file; `units_override` replaces its `units`.
pub fn read_json(path: &Path, units_override: Option<Units>) -> Result<MarkerTrajectory> {
    let text = read_text(path)?;
    parse_json(&text, path, units_override)
}

/// Split a marker column header into marker name and axis (0, 1, 2).
fn split_axis(header: &str) -> Option<(&str, usize)> {
    let mut it = header.char_indices().rev();
    let (_, axis) = it.next()?;
    let (sep_at, sep) = it.next()?;
    let a = match axis.to_ascii_lowercase() {
        'x' => 0,
        'y' => 1,
        'z' => 2,
        _ => return None,
    };
    let name = &header[..sep_at];
    (matches!(sep, '_' | '.' | ':') && !name.is_empty()).then_some((name, a))
}

fn unquote(s: &str) -> &str {
    let s = s.trim();
    s.strip_prefix('"').and_then(|r| r.strip_suffix('"')).unwrap_or(s).trim()
}

/// Parse CSV text in `units` (default metres); `file` is used in messages only. Zero-filled
/// samples read as missing ([`super::gaps`]).
pub fn parse_csv(text: &str, file: &Path, units: Option<Units>) -> Result<MarkerTrajectory> {
    parse_csv_counted(text, file, units).map(|(t, _)| t)
}

/// [`parse_csv`], with how many zero-filled samples each marker had.
pub(crate) fn parse_csv_counted(text: &str, file: &Path, units: Option<Units>) -> Result<Counted> {
    let syntax = |line: usize, msg: String| MarkerError::Syntax { file: file.to_path_buf(), line, msg };
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim_end_matches('\r')))
        .filter(|(_, l)| !l.trim().is_empty() && !l.trim_start().starts_with('#'));
    let Some((hn, header_line)) = lines.next() else {
        return Err(syntax(1, "empty file: expected a header row `time,<marker>_x,<marker>_y,<marker>_z,…`".into()));
    };
    let delim = if header_line.contains(',') {
        ','
    } else if header_line.contains('\t') {
        '\t'
    } else if header_line.contains(';') {
        ';'
    } else {
        ','
    };
    let header: Vec<&str> = header_line.split(delim).map(unquote).collect();
    let is = |i: usize, want: &[&str]| header.get(i).is_some_and(|h| want.iter().any(|w| h.eq_ignore_ascii_case(w)));
    let time_col = if is(0, &["time", "t", "time_s"]) {
        0
    } else if is(0, &["frame", "frame#"]) && is(1, &["time", "t", "time_s"]) {
        1
    } else {
        return Err(syntax(
            hn,
            format!(
                "column 1: expected the first column to be `time` (or `frame` then `time`), found `{}`",
                sanitize(header.first().copied().unwrap_or(""))
            ),
        ));
    };

    let mut names: Vec<String> = Vec::new();
    let mut cols: Vec<[Option<usize>; 3]> = Vec::new();
    // Marker name → its index in `names` (a linear search per column was quadratic).
    let mut marker_of: HashMap<&str, usize> = HashMap::new();
    // Trailing empty header fields come from a trailing separator, not from columns.
    let last = header.iter().rposition(|h| !h.is_empty()).map_or(0, |i| i + 1);
    for (c, h) in header.iter().enumerate().take(last).skip(time_col + 1) {
        let Some((name, axis)) = split_axis(h) else {
            return Err(syntax(
                hn,
                format!(
                    "column {}: expected a marker coordinate `<marker>_x`, `<marker>.y` or `<marker>:Z`, found `{}`",
                    c + 1,
                    sanitize(h)
                ),
            ));
        };
        let m = *marker_of.entry(name).or_insert_with(|| {
            names.push(name.to_string());
            cols.push([None; 3]);
            names.len() - 1
        });
        if let Some(prev) = cols[m][axis] {
            return Err(syntax(
                hn,
                format!(
                    "column {}: `{}` repeats column {} (`{}`)",
                    c + 1,
                    sanitize(h),
                    prev + 1,
                    sanitize(header[prev])
                ),
            ));
        }
        cols[m][axis] = Some(c);
    }
    let mut triplets = Vec::with_capacity(names.len());
    for (name, c) in names.iter().zip(&cols) {
        match c {
            [Some(x), Some(y), Some(z)] => triplets.push([*x, *y, *z]),
            _ => {
                let lacking: Vec<&str> =
                    ["x", "y", "z"].iter().zip(c).filter(|(_, c)| c.is_none()).map(|(a, _)| *a).collect();
                return Err(syntax(
                    hn,
                    format!(
                        "marker `{name}` has no {} column; expected `{name}_x`, `{name}_y` and `{name}_z`",
                        lacking.join(", "),
                        name = sanitize(name)
                    ),
                ));
            }
        }
    }

    let scale = units.unwrap_or_default().per_metre();
    let mut times: Vec<f64> = Vec::new();
    let mut frames = Vec::new();
    let mut prev_line = 0;
    for (n, line) in lines {
        let row: Vec<&str> = line.split(delim).map(unquote).collect();
        let used = row.iter().rposition(|f| !f.is_empty()).map_or(0, |i| i + 1);
        if used > last || row.len() <= time_col {
            return Err(MarkerError::FieldCount {
                file: file.to_path_buf(),
                line: n,
                found: if used > last { used } else { row.len() },
                expected: format!("at least {} and at most {last}, one per header column (line {hn})", time_col + 1),
            });
        }
        let number = |c: usize, what: &str| -> Result<f64> {
            match row[c].parse::<f64>() {
                Ok(v) if v.is_finite() => Ok(v),
                _ => Err(MarkerError::NotANumber {
                    file: file.to_path_buf(),
                    line: n,
                    column: c + 1,
                    what: what.into(),
                    found: row[c].to_string(),
                }),
            }
        };
        if time_col == 1 {
            number(0, "frame")?;
        }
        let t = number(time_col, "time")?;
        if let Some(&prev) = times.last() {
            // Both are finite, so `<=` is the negation of `>`.
            if t <= prev {
                return Err(syntax(
                    n,
                    format!("time {t} is not after {prev} on line {prev_line}; expected strictly increasing times"),
                ));
            }
        }
        let mut frame = Vec::with_capacity(names.len());
        for (name, tri) in names.iter().zip(&triplets) {
            let p = super::parse_point(
                &row,
                [(tri[0], "x"), (tri[1], "y"), (tri[2], "z")],
                scale,
                file,
                (n, frames.len() + 1),
                &format!("marker `{}`", sanitize(name)),
                "",
            )?;
            frame.push(p);
        }
        times.push(t);
        frames.push(frame);
        prev_line = n;
    }
    checked(file, MarkerTrajectory { names, times, rate: None, frames, meta: None })
}

/// One marker's samples as written: a point, or null; a null coordinate marks the point missing.
type Samples = Vec<Option<[Option<f64>; 3]>>;

/// The `markers` object, keeping the file's key order (serde_json's map would sort it).
struct OrderedMarkers(Vec<(String, Samples)>);

impl<'de> Deserialize<'de> for OrderedMarkers {
    fn deserialize<D: Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = OrderedMarkers;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("an object mapping marker names to arrays of [x, y, z] or null")
            }
            fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> std::result::Result<Self::Value, A::Error> {
                let mut out: Vec<(String, Samples)> = Vec::new();
                let mut seen: HashSet<String> = HashSet::new();
                while let Some(name) = map.next_key::<String>()? {
                    if !seen.insert(name.clone()) {
                        return Err(de::Error::custom(format!(
                            "marker `{}` appears twice in `markers`",
                            sanitize(&name)
                        )));
                    }
                    let samples: Samples = map
                        .next_value()
                        .map_err(|e| de::Error::custom(format!("marker `{}`: {e}", sanitize(&name))))?;
                    out.push((name, samples));
                }
                Ok(OrderedMarkers(out))
            }
        }
        d.deserialize_map(V)
    }
}

#[derive(Deserialize)]
struct JsonDoc {
    units: Option<String>,
    rate: Option<f64>,
    time: Option<Vec<f64>>,
    markers: OrderedMarkers,
}

/// serde_json appends " at line L column C" to its messages; the error carries them as fields.
fn strip_position(msg: &str) -> &str {
    let mut m = msg;
    while let Some(i) = m.rfind(" at line ") {
        let tail = &m[i + " at line ".len()..];
        let mut parts = tail.split(" column ");
        let ok = matches!((parts.next(), parts.next(), parts.next()), (Some(l), Some(c), None)
            if l.chars().all(|ch| ch.is_ascii_digit()) && c.chars().all(|ch| ch.is_ascii_digit()));
        if !ok {
            break;
        }
        m = &m[..i];
    }
    m
}

/// Python's `json` writes NaN as a bare `NaN`, which is not JSON; read it as null (missing).
fn nan_to_null(text: &str) -> std::borrow::Cow<'_, str> {
    if !text.contains("NaN") {
        return text.into();
    }
    let mut out = String::with_capacity(text.len() + 16);
    let mut in_string = false;
    let mut escaped = false;
    let mut rest = text;
    while let Some(ch) = rest.chars().next() {
        if in_string {
            if escaped {
                escaped = false;
            } else if ch == '\\' {
                escaped = true;
            } else if ch == '"' {
                in_string = false;
            }
        } else if ch == '"' {
            in_string = true;
        } else if let Some(after) = rest.strip_prefix("NaN") {
            out.push_str("null");
            rest = after;
            continue;
        }
        out.push(ch);
        rest = &rest[ch.len_utf8()..];
    }
    out.into()
}

/// 1-based line and column of the first occurrence of `needle`, for messages about a key.
fn locate(text: &str, needle: &str) -> (usize, usize) {
    match text.find(needle) {
        None => (0, 0),
        Some(at) => {
            let before = &text[..at];
            let line = before.matches('\n').count() + 1;
            let col = before.rfind('\n').map_or(at, |nl| at - nl - 1) + 1;
            (line, col)
        }
    }
}

/// Parse JSON marker text; `file` is used in messages only. Zero-filled samples read as
/// missing ([`super::gaps`]).
pub fn parse_json(text: &str, file: &Path, units_override: Option<Units>) -> Result<MarkerTrajectory> {
    parse_json_counted(text, file, units_override).map(|(t, _)| t)
}

/// [`parse_json`], with how many zero-filled samples each marker had.
pub(crate) fn parse_json_counted(text: &str, file: &Path, units_override: Option<Units>) -> Result<Counted> {
    let json_err =
        |(line, column): (usize, usize), msg: String| MarkerError::Json { file: file.to_path_buf(), line, column, msg };
    let doc: JsonDoc = serde_json::from_str(&nan_to_null(text)).map_err(|e| {
        let msg = e.to_string();
        let msg = strip_position(&msg);
        // A marker's own error already says what its samples should be; the layout hint is for
        // files that are not marker JSON at all.
        let msg = if msg.starts_with("marker `") {
            msg.to_string()
        } else {
            format!("{msg}; expected {{\"units\", \"rate\", \"time\", \"markers\": {{name: [[x, y, z] or null, …]}}}}")
        };
        json_err((e.line(), e.column()), msg)
    })?;
    let units = match (units_override, &doc.units) {
        (Some(u), _) => u,
        (None, None) => Units::Metres,
        (None, Some(s)) => Units::parse(s).ok_or_else(|| MarkerError::UnknownUnits {
            file: file.to_path_buf(),
            line: locate(text, "\"units\"").0,
            found: s.clone(),
        })?,
    };
    if let Some(r) = doc.rate.filter(|r| !(r.is_finite() && *r > 0.0)) {
        return Err(json_err(locate(text, "\"rate\""), format!("`rate` is {r}; expected a positive number of Hz")));
    }
    let n = match (&doc.time, doc.markers.0.first()) {
        (Some(t), _) => t.len(),
        (None, Some((_, s))) => s.len(),
        (None, None) => 0,
    };
    let times = match (doc.time, doc.rate) {
        (Some(t), _) => t,
        (None, Some(r)) => (0..n).map(|i| i as f64 / r).collect(),
        (None, None) => {
            return Err(json_err(
                (0, 0),
                "no `time` array and no `rate`; expected one of them to give the time stamps".into(),
            ))
        }
    };
    let scale = units.per_metre();
    let names: Vec<String> = doc.markers.0.iter().map(|(name, _)| name.clone()).collect();
    // Every length is checked before `frames` is sized: a long `time` array with short
    // markers must not reserve time × markers points first.
    for (name, samples) in &doc.markers.0 {
        if samples.len() != n {
            return Err(json_err(
                locate(text, &format!("\"{name}\"")),
                format!(
                    "marker `{}` has {} samples but there are {n} time stamps; expected one [x, y, z] or null per time stamp",
                    sanitize(name),
                    samples.len()
                ),
            ));
        }
    }
    let mut frames = vec![Vec::with_capacity(names.len()); n];
    for (name, samples) in &doc.markers.0 {
        for (f, (frame, s)) in frames.iter_mut().zip(samples).enumerate() {
            let p = match s {
                Some([Some(x), Some(y), Some(z)]) => [x / scale, y / scale, z / scale],
                _ => [f64::NAN; 3],
            };
            if let Some(a) = p.iter().position(|c| c.abs() > MAX_COORDINATE_M) {
                return Err(json_err(
                    locate(text, &format!("\"{name}\"")),
                    format!(
                        "marker `{}`, frame {} ({}): {} {units} is beyond the {MAX_COORDINATE_M} m a lab can span; \
                         wrong units or a corrupt file?",
                        sanitize(name),
                        f + 1,
                        ["x", "y", "z"][a],
                        p[a] * scale
                    ),
                ));
            }
            frame.push(p);
        }
    }
    checked(file, MarkerTrajectory { names, times, rate: doc.rate, frames, meta: None })
}
