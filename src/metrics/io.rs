//! Readers for OpenSim `.mot` motion files and the b3d JSON recording format.
//!
//! JSON recording (angles in degrees unless `"in_degrees": false`, joint centres in metres
//! unless `"centre_unit": "mm"`):
//! ```json
//! { "time": [0.0, 0.5],
//!   "angles": { "knee_angle_r": [12.0, 30.5] },
//!   "joint_centres": { "femur_r": [[0.1, 0.9, 0.0], [0.1, 0.91, 0.0]] } }
//! ```

use std::collections::{BTreeMap, HashMap};

use b3d_ik::text::sanitize;
use std::path::{Path, PathBuf};

use super::procrustes::Point;
use super::{MetricsError, Result};

/// One recording: a time base, joint-angle columns (degrees) and optional joint centres (mm).
#[derive(Debug, Clone, Default)]
pub struct Recording {
    /// File it was read from (for messages).
    pub source: PathBuf,
    /// Time stamps in seconds, strictly increasing.
    pub time: Vec<f64>,
    /// Joint-angle columns in file order, in degrees (translation columns kept in their units).
    pub angles: Vec<(String, Vec<f64>)>,
    /// Joint-centre trajectories in millimetres, one point per time stamp.
    pub centres: Vec<(String, Vec<Point>)>,
}

impl Recording {
    /// The angle column named `name`, if present.
    pub fn angle(&self, name: &str) -> Option<&[f64]> {
        self.angles.iter().find(|(n, _)| n == name).map(|(_, v)| v.as_slice())
    }

    /// The joint-centre trajectory named `name`, if present.
    pub fn centre(&self, name: &str) -> Option<&[Point]> {
        self.centres.iter().find(|(n, _)| n == name).map(|(_, v)| v.as_slice())
    }
}

/// Whether an OpenSim coordinate is a translation (metres), which is never an angle to score.
pub fn is_translation(name: &str) -> bool {
    name.ends_with("_tx") || name.ends_with("_ty") || name.ends_with("_tz")
}

/// Read a `.mot`/`.sto` or `.json` recording, chosen by extension.
pub fn read_recording(path: &Path) -> Result<Recording> {
    let text = std::fs::read_to_string(path).map_err(|source| MetricsError::Io { file: path.to_path_buf(), source })?;
    match path.extension().and_then(|e| e.to_str()).map(|e| e.to_ascii_lowercase()).as_deref() {
        Some("json") => parse_json(&text, path),
        Some("mot") | Some("sto") => parse_mot(&text, path),
        _ => Err(MetricsError::Parse {
            file: path.to_path_buf(),
            line: 0,
            msg: "unknown extension: expected .mot, .sto or .json".into(),
        }),
    }
}

/// Parse OpenSim `.mot` text (header up to `endheader`, then a label row, then numeric rows).
pub fn parse_mot(text: &str, path: &Path) -> Result<Recording> {
    let err = |line: usize, msg: String| MetricsError::Parse { file: path.to_path_buf(), line, msg };
    let mut lines = text.lines().enumerate().map(|(i, l)| (i + 1, l));
    let mut in_degrees = true;
    let mut saw_end = false;
    // Declared counts: (value, line), checked against the table once it is read; never used
    // to size anything, so a huge or garbled count cannot ask for memory.
    let (mut n_rows, mut n_columns) = (None, None);
    for (n, l) in lines.by_ref() {
        let t = l.trim();
        if t.eq_ignore_ascii_case("endheader") {
            saw_end = true;
            break;
        }
        if let Some(v) = t.strip_prefix("inDegrees=") {
            in_degrees = !v.trim().eq_ignore_ascii_case("no");
        }
        for (key, slot) in [("nRows=", &mut n_rows), ("nColumns=", &mut n_columns)] {
            if let Some(v) = t.strip_prefix(key) {
                let count = v.trim().parse::<usize>().map_err(|_| {
                    err(n, format!("`{key}{}`: expected a whole number", b3d_ik::text::sanitize(v.trim())))
                })?;
                *slot = Some((count, n));
            }
        }
    }
    if !saw_end {
        return Err(err(0, "no `endheader` line: not an OpenSim .mot file".into()));
    }
    let (label_line, labels) = loop {
        match lines.next() {
            Some((n, l)) if !l.trim().is_empty() => {
                break (n, l.split_whitespace().map(str::to_owned).collect::<Vec<_>>())
            }
            Some(_) => continue,
            None => return Err(err(0, "no column labels after `endheader`".into())),
        }
    };
    if !labels.first().is_some_and(|l| l.eq_ignore_ascii_case("time")) {
        return Err(err(
            label_line,
            format!("first column must be `time`, found `{}`", sanitize(labels.first().map_or("", |s| s))),
        ));
    }
    // A repeated label would hide one of its columns behind the other (lookups take the
    // first), so it is refused rather than silently dropped.
    let mut first_of: HashMap<&str, usize> = HashMap::with_capacity(labels.len());
    for (k, l) in labels.iter().enumerate() {
        if let Some(&j) = first_of.get(l.as_str()) {
            return Err(err(
                label_line,
                format!(
                    "column label `{}` appears twice (columns {} and {}); labels must be unique",
                    sanitize(l),
                    j + 1,
                    k + 1
                ),
            ));
        }
        first_of.insert(l, k);
    }
    if let Some((declared, line)) = n_columns.filter(|&(c, _)| c != labels.len()) {
        return Err(err(
            line,
            format!(
                "header says nColumns={declared} but the label row (line {label_line}) has {} columns",
                labels.len()
            ),
        ));
    }
    let mut cols: Vec<Vec<f64>> = vec![Vec::new(); labels.len()];
    let mut last_row = label_line;
    for (n, l) in lines {
        if l.trim().is_empty() {
            continue;
        }
        let fields: Vec<&str> = l.split_whitespace().collect();
        if fields.len() != labels.len() {
            return Err(err(n, format!("{} values but {} column labels", fields.len(), labels.len())));
        }
        for (k, f) in fields.iter().enumerate() {
            let v: f64 = f
                .parse()
                .map_err(|_| err(n, format!("column `{}`: `{}` is not a number", sanitize(&labels[k]), sanitize(f))))?;
            // Radians beyond ~1e306 would overflow to ±inf in the conversion to degrees.
            let converted = if !in_degrees && k > 0 && !is_translation(&labels[k]) { v.to_degrees() } else { v };
            if !converted.is_finite() {
                return Err(err(n, format!("column `{}`: non-finite value `{}`", sanitize(&labels[k]), sanitize(f))));
            }
            cols[k].push(v);
        }
        last_row = n;
    }
    let rows = cols.first().map_or(0, Vec::len);
    if let Some((declared, line)) = n_rows.filter(|&(r, _)| r != rows) {
        return Err(err(
            line,
            if rows == 0 {
                format!("header says nRows={declared} but the file has no data rows")
            } else {
                format!(
                    "header says nRows={declared} but the file has {rows} data rows (lines {}–{last_row})",
                    label_line + 1
                )
            },
        ));
    }
    let mut cols = cols.into_iter();
    let time = cols.next().unwrap_or_default();
    let angles = labels[1..]
        .iter()
        .cloned()
        .zip(cols)
        .map(|(name, mut v)| {
            if !in_degrees && !is_translation(&name) {
                v.iter_mut().for_each(|x| *x = x.to_degrees());
            }
            (name, v)
        })
        .collect();
    Ok(Recording { source: path.to_path_buf(), time, angles, centres: Vec::new() })
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct JsonRecording {
    time: Vec<Option<f64>>,
    #[serde(default, deserialize_with = "unique_keys")]
    angles: BTreeMap<String, Vec<Option<f64>>>,
    #[serde(default = "yes")]
    in_degrees: bool,
    #[serde(default, deserialize_with = "unique_keys")]
    joint_centres: BTreeMap<String, Vec<[Option<f64>; 3]>>,
    #[serde(default)]
    centre_unit: Option<String>,
}

fn yes() -> bool {
    true
}

/// A JSON object as a map, refusing a repeated key: serde's own map keeps the last value
/// and silently drops the other column.
fn unique_keys<'de, D, V>(d: D) -> std::result::Result<BTreeMap<String, V>, D::Error>
where
    D: serde::Deserializer<'de>,
    V: serde::Deserialize<'de>,
{
    struct Keys<V>(std::marker::PhantomData<V>);
    impl<'de, V: serde::Deserialize<'de>> serde::de::Visitor<'de> for Keys<V> {
        type Value = BTreeMap<String, V>;
        fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            f.write_str("an object of named series")
        }
        fn visit_map<A: serde::de::MapAccess<'de>>(self, mut map: A) -> std::result::Result<Self::Value, A::Error> {
            let mut out = BTreeMap::new();
            while let Some(key) = map.next_key::<String>()? {
                if out.contains_key(&key) {
                    return Err(serde::de::Error::custom(format!(
                        "`{}` appears twice; names must be unique",
                        sanitize(&key)
                    )));
                }
                let v = map.next_value()?;
                out.insert(key, v);
            }
            Ok(out)
        }
    }
    d.deserialize_map(Keys(std::marker::PhantomData))
}

/// Parse the b3d JSON recording format (see the module docs).
pub fn parse_json(text: &str, path: &Path) -> Result<Recording> {
    let err = |line: usize, msg: String| MetricsError::Parse { file: path.to_path_buf(), line, msg };
    // serde's messages may quote the file's strings.
    let r: JsonRecording =
        serde_json::from_str(text).map_err(|e| err(e.line(), b3d_ik::text::escape_controls(&e.to_string())))?;
    // null is how JSON writers spell NaN, so it is reported as a missing value, not skipped.
    let finite = |v: Option<f64>, what: &str, i: usize| -> Result<f64> {
        v.filter(|x| x.is_finite()).ok_or_else(|| err(0, format!("{what}: sample {i} is null or non-finite")))
    };
    let time = r.time.iter().enumerate().map(|(i, &v)| finite(v, "time", i)).collect::<Result<Vec<_>>>()?;
    let mut angles = Vec::new();
    for (name, vals) in r.angles {
        if vals.len() != time.len() {
            return Err(err(
                0,
                format!("angle `{}` has {} samples but `time` has {}", sanitize(&name), vals.len(), time.len()),
            ));
        }
        let mut v = vals
            .iter()
            .enumerate()
            .map(|(i, &x)| finite(x, &format!("angle `{}`", sanitize(&name)), i))
            .collect::<Result<Vec<_>>>()?;
        if !r.in_degrees && !is_translation(&name) {
            v.iter_mut().for_each(|x| *x = x.to_degrees());
            // Radians beyond ~1e306 overflow in the conversion.
            if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                return Err(err(0, format!("angle `{}`: sample {i} overflows in degrees", sanitize(&name))));
            }
        }
        angles.push((name, v));
    }
    let to_mm = match r.centre_unit.as_deref() {
        None | Some("m") => 1000.0,
        Some("mm") => 1.0,
        Some(u) => return Err(err(0, format!("centre_unit `{u}`: expected \"m\" or \"mm\""))),
    };
    let mut centres = Vec::new();
    for (name, pts) in r.joint_centres {
        if pts.len() != time.len() {
            return Err(err(
                0,
                format!("joint centre `{}` has {} samples but `time` has {}", sanitize(&name), pts.len(), time.len()),
            ));
        }
        let what = format!("joint centre `{}`", sanitize(&name));
        // Checked after the conversion to mm, which can overflow.
        let mm = |v: Option<f64>, i: usize| finite(v.map(|x| x * to_mm), &what, i);
        let p = pts
            .iter()
            .enumerate()
            .map(|(i, q)| Ok([mm(q[0], i)?, mm(q[1], i)?, mm(q[2], i)?]))
            .collect::<Result<Vec<Point>>>()?;
        centres.push((name, p));
    }
    Ok(Recording { source: path.to_path_buf(), time, angles, centres })
}
