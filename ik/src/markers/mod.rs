//! Marker trajectories for `b3d-wgpu fit`: OpenSim `.trc`, C3D, a simple CSV and a JSON layout,
//! read into one [`MarkerTrajectory`] in metres, and the mapping of file marker names onto B3D-99's
//! 102 markers ([`names`]).
//!
//! Coordinates stay in the lab frame the file was written in. OpenSim `.trc` files are Y-up
//! (X forward, Y up, Z to the subject's right), B3D-99 and MuJoCo are Z-up; no axis swap is
//! applied here because the solver fits the root rigidly and so absorbs any orientation, and a
//! guessed swap would be wrong for the many files that do not follow the convention.
//!
//! Missing samples are NaN in all three coordinates of the marker, never a partial point. Files
//! are read with [`read`] (or [`read_with_gaps`], which also returns the [`GapReport`]), which
//! dispatch on the extension:
//!
//! | extension | layout | units | missing samples |
//! |---|---|---|---|
//! | `.trc` | OpenSim PathFileType 4 ([`trc`]) | the header's `Units` (`mm`, `cm`, `m`) | empty fields, a row that stops early, `NaN`, (0, 0, 0) |
//! | `.c3d` | C3D point data, Intel/DEC/MIPS, float or scaled integer ([`c3d`]); analog summary and events in [`MarkerTrajectory::meta`] | `POINT:UNITS` (`mm` when absent) | a negative residual word, NaN, (0, 0, 0) |
//! | `.csv` | `time` (or `frame,time`), then `<marker>_x,<marker>_y,<marker>_z` ([`table`]) | metres unless overridden | empty fields, `NaN`, (0, 0, 0) |
//! | `.json` | `{"units", "rate", "time", "markers": {name: [[x,y,z] or null, …]}}` ([`table`]) | its `units` (default metres) | `null` (as a point or a coordinate), `NaN`, `[0, 0, 0]` |
//!
//! A sample of exactly (0, 0, 0) is how many exporters write "not seen"; it is read as missing,
//! never as a point at the lab origin, and counted as zero-filled in the [`GapReport`] ([`gaps`]).
//!
//! Untrusted input is bounded: a coordinate beyond [`MAX_COORDINATE_M`] (after unit conversion)
//! or written as `inf` is an error, header counts are checked against the rows and never size
//! an allocation, repeated marker names are errors, and every name in a message goes through
//! [`crate::text::sanitize`].

pub mod c3d;
pub mod gaps;
pub mod names;
pub mod table;
pub mod trc;

use std::fmt;
use std::path::{Path, PathBuf};

pub use c3d::{parse_c3d, read_c3d, C3dAnalog, C3dChannel, C3dEvent, C3dMeta, C3dSection};
pub use gaps::{GapReport, MarkerGaps};
pub use names::{map_b3d99, map_names, MatchKind, NameMap};
pub use table::{parse_csv, parse_json, read_csv, read_json};
pub use trc::{format_trc, parse_trc, read_trc, write_trc};

/// Marker trajectories of one recording, in metres, in the file's own lab frame.
///
/// `frames[f][m]` is marker `names[m]` at time `times[f]`; a missing sample is `[NaN; 3]`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct MarkerTrajectory {
    /// Marker names in file order, unique and non-empty.
    pub names: Vec<String>,
    /// Time stamps in seconds, strictly increasing, one per frame.
    pub times: Vec<f64>,
    /// Sampling rate in Hz as declared by the file, if it declares one.
    pub rate: Option<f64>,
    /// Per frame, one point per marker (metres); NaN where the marker was not seen.
    pub frames: Vec<Vec<[f64; 3]>>,
    /// What a C3D file holds besides the trajectories (events, analog summary, first frame),
    /// passed through to `fit`'s JSON; None for the other formats.
    pub meta: Option<Box<C3dMeta>>,
}

impl MarkerTrajectory {
    /// Number of frames.
    pub fn len(&self) -> usize {
        self.times.len()
    }

    /// Whether there are no frames.
    pub fn is_empty(&self) -> bool {
        self.times.is_empty()
    }

    /// Number of markers.
    pub fn n_markers(&self) -> usize {
        self.names.len()
    }

    /// Index of a marker by its exact file name.
    pub fn marker_index(&self, name: &str) -> Option<usize> {
        self.names.iter().position(|n| n == name)
    }

    /// Whether marker `m` was seen in frame `f` (all three coordinates finite).
    pub fn is_present(&self, f: usize, m: usize) -> bool {
        self.frames.get(f).and_then(|fr| fr.get(m)).is_some_and(|p| p.iter().all(|c| c.is_finite()))
    }

    /// How many frames each marker was seen in, in marker order.
    pub fn present_counts(&self) -> Vec<usize> {
        (0..self.names.len()).map(|m| (0..self.len()).filter(|&f| self.is_present(f, m)).count()).collect()
    }

    /// Check the invariants the readers guarantee, so hand-built trajectories can be checked
    /// before they are written or solved.
    pub fn validate(&self) -> std::result::Result<(), String> {
        let mut seen = std::collections::HashSet::new();
        for n in &self.names {
            if n.is_empty() {
                return Err("a marker name is empty".into());
            }
            if n.chars().any(|c| c == '\t' || c == '\n' || c == '\r') {
                return Err(format!("marker name `{}` contains a tab or line break", crate::text::sanitize(n)));
            }
            if !seen.insert(n.as_str()) {
                return Err(format!("marker `{}` appears twice", crate::text::sanitize(n)));
            }
        }
        if self.frames.len() != self.times.len() {
            return Err(format!("{} frames but {} time stamps", self.frames.len(), self.times.len()));
        }
        for (f, fr) in self.frames.iter().enumerate() {
            if fr.len() != self.names.len() {
                return Err(format!("frame {f} has {} points but there are {} markers", fr.len(), self.names.len()));
            }
            for (m, p) in fr.iter().enumerate() {
                let finite = p.iter().filter(|c| c.is_finite()).count();
                let nan = p.iter().filter(|c| c.is_nan()).count();
                if finite + nan != 3 || (finite != 3 && nan != 3) {
                    return Err(format!(
                        "frame {f}, marker `{}`: {p:?} is neither a finite point nor [NaN; 3]",
                        crate::text::sanitize(&self.names[m])
                    ));
                }
            }
        }
        if let Some(t) = self.times.iter().find(|t| !t.is_finite()) {
            return Err(format!("non-finite time stamp {t}"));
        }
        for (f, w) in self.times.windows(2).enumerate() {
            // Finite by the check above, so `<=` is the negation of `>`.
            if w[1] <= w[0] {
                return Err(format!("time stamps not strictly increasing at frame {}: {} then {}", f + 1, w[0], w[1]));
            }
        }
        if let Some(r) = self.rate.filter(|r| !(r.is_finite() && *r > 0.0)) {
            return Err(format!("rate {r} Hz is not a positive number"));
        }
        Ok(())
    }
}

/// Length units of marker coordinates in a file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Units {
    /// Metres.
    #[default]
    Metres,
    /// Centimetres.
    Centimetres,
    /// Millimetres.
    Millimetres,
}

impl Units {
    /// Parse a units label (`m`, `cm`, `mm`, or the spelled-out names), case-insensitively.
    pub fn parse(s: &str) -> Option<Units> {
        match s.trim().to_ascii_lowercase().as_str() {
            "m" | "meter" | "meters" | "metre" | "metres" => Some(Units::Metres),
            "cm" | "centimeter" | "centimeters" | "centimetre" | "centimetres" => Some(Units::Centimetres),
            "mm" | "millimeter" | "millimeters" | "millimetre" | "millimetres" => Some(Units::Millimetres),
            _ => None,
        }
    }

    /// How many of these units make one metre (a file value divided by this is metres).
    pub fn per_metre(self) -> f64 {
        match self {
            Units::Metres => 1.0,
            Units::Centimetres => 100.0,
            Units::Millimetres => 1000.0,
        }
    }

    /// The label OpenSim writes in a `.trc` header.
    pub fn label(self) -> &'static str {
        match self {
            Units::Metres => "m",
            Units::Centimetres => "cm",
            Units::Millimetres => "mm",
        }
    }
}

impl fmt::Display for Units {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.label())
    }
}

impl std::str::FromStr for Units {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, Self::Err> {
        Units::parse(s).ok_or_else(|| format!("unknown units `{s}`: expected m, cm or mm"))
    }
}

/// Errors from reading or writing marker files; each names the file and, where there is one,
/// the 1-based line and the column or marker.
#[derive(Debug, thiserror::Error)]
pub enum MarkerError {
    /// The file could not be read or written.
    #[error("{}: {source}", file.display())]
    Io {
        /// File path.
        file: PathBuf,
        /// Underlying error.
        #[source]
        source: std::io::Error,
    },
    /// The extension is none the readers know.
    #[error("{}: unknown marker file type: expected a .trc, .c3d, .csv or .json file", file.display())]
    Extension {
        /// File path.
        file: PathBuf,
    },
    /// A line does not have the layout expected at that point of the file.
    #[error("{}:{line}: {}", file.display(), crate::text::escape_controls(msg))]
    Syntax {
        /// File path.
        file: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What was expected and what was found.
        msg: String,
    },
    /// A field that must be a finite number is not.
    #[error(
        "{}:{line}: column {column} ({}): expected a finite number, found `{}`",
        file.display(),
        crate::text::escape_controls(what),
        crate::text::sanitize(found)
    )]
    NotANumber {
        /// File path.
        file: PathBuf,
        /// 1-based line number.
        line: usize,
        /// 1-based column (field) number.
        column: usize,
        /// What the column holds, e.g. "Time" or "marker `LASI` Y".
        what: String,
        /// The offending text.
        found: String,
    },
    /// A coordinate that is a finite number but farther than [`MAX_COORDINATE_M`] from the
    /// lab origin once converted to metres.
    #[error(
        "{}:{line}: frame {frame}, column {column} ({what}): `{found}` is beyond the {MAX_COORDINATE_M} m a lab can span (after unit \
         conversion); wrong units or a corrupt file?",
        file.display()
    )]
    OutOfRange {
        /// File path.
        file: PathBuf,
        /// 1-based line number.
        line: usize,
        /// 1-based frame (data row).
        frame: usize,
        /// 1-based column (field) number.
        column: usize,
        /// What the value is, e.g. "marker `LASI` Y" (the name sanitised).
        what: String,
        /// The offending text.
        found: String,
    },
    /// A data row has a number of fields no missing marker can explain.
    #[error("{}:{line}: {found} fields, expected {}", file.display(), crate::text::escape_controls(expected))]
    FieldCount {
        /// File path.
        file: PathBuf,
        /// 1-based line number.
        line: usize,
        /// Number of fields on the line.
        found: usize,
        /// What the line should have held.
        expected: String,
    },
    /// A units label that is not m, cm or mm.
    #[error("{}:{line}: unknown units `{}`: expected mm, cm or m", file.display(), crate::text::sanitize(found))]
    UnknownUnits {
        /// File path.
        file: PathBuf,
        /// 1-based line number (0 when the units came from elsewhere than a line).
        line: usize,
        /// The offending label.
        found: String,
    },
    /// A header count disagrees with the data.
    #[error("{}:{line}: header says {key} = {declared} but {actual}", file.display())]
    CountMismatch {
        /// File path.
        file: PathBuf,
        /// 1-based line number of the header value.
        line: usize,
        /// Header key (`NumFrames`, `NumMarkers`).
        key: &'static str,
        /// Value in the header.
        declared: String,
        /// What the data holds, as a phrase.
        actual: String,
    },
    /// A JSON file is malformed or does not have the expected layout.
    #[error("{}:{line}:{column}: {}", file.display(), crate::text::escape_controls(msg))]
    Json {
        /// File path.
        file: PathBuf,
        /// 1-based line number (0 when the problem is not at one place).
        line: usize,
        /// 1-based column.
        column: usize,
        /// What was wrong.
        msg: String,
    },
    /// A C3D file is malformed: truncated, a section pointer or count that does not fit the
    /// file, a parameter of the wrong type.
    #[error("{}: C3D {section}: {}", file.display(), crate::text::escape_controls(msg))]
    C3d {
        /// File path.
        file: PathBuf,
        /// The part of the file the problem is in.
        section: C3dSection,
        /// What was wrong and what was expected.
        msg: String,
    },
    /// The contents are well-formed but inconsistent (lengths, duplicate names, time order).
    #[error("{}: {}", file.display(), crate::text::escape_controls(msg))]
    Content {
        /// File path.
        file: PathBuf,
        /// What was wrong, naming the marker or frame.
        msg: String,
    },
}

/// Result type of the marker readers and writers.
pub type Result<T> = std::result::Result<T, MarkerError>;

/// Read a marker file, choosing the reader by extension (`.trc`, `.c3d`, `.csv`, `.json`).
///
/// `units_override` replaces the units the file declares (TRC header, C3D `POINT:UNITS`, JSON
/// `units`) or, for CSV,
/// which declares none, the default of metres.
pub fn read(path: &Path, units_override: Option<Units>) -> Result<MarkerTrajectory> {
    read_with_gaps(path, units_override).map(|(t, _)| t)
}

/// [`read`], with the file's [`GapReport`] (zero-filled samples counted before they were masked).
pub fn read_with_gaps(path: &Path, units_override: Option<Units>) -> Result<(MarkerTrajectory, GapReport)> {
    if extension(path).is_none() {
        return Err(MarkerError::Extension { file: path.to_path_buf() });
    }
    let bytes = std::fs::read(path).map_err(|source| MarkerError::Io { file: path.to_path_buf(), source })?;
    parse_bytes_with_gaps(&bytes, path, units_override)
}

/// Parse the bytes of a marker file by the extension of `file` (used in messages too), with its
/// [`GapReport`]: what [`read_with_gaps`] does once the file is read. Text formats are decoded
/// as [`parse_with_gaps`] describes.
pub fn parse_bytes_with_gaps(
    bytes: &[u8],
    file: &Path,
    units_override: Option<Units>,
) -> Result<(MarkerTrajectory, GapReport)> {
    match extension(file) {
        Some(Ext::C3d) => {
            let (traj, zeros) = c3d::parse_counted(bytes, file, units_override)?;
            let report = GapReport::with_zero_filled(&traj, &zeros);
            Ok((traj, report))
        }
        Some(_) => parse_with_gaps(&decode_text(bytes), file, units_override),
        None => Err(MarkerError::Extension { file: file.to_path_buf() }),
    }
}

/// Parse marker text by the extension of `file` (`.trc`, `.csv`, `.json`; used in messages
/// too), with its [`GapReport`]. A `.c3d` name parses the text's bytes as a C3D file (binary
/// files are read with [`parse_bytes_with_gaps`]).
pub fn parse_with_gaps(
    text: &str,
    file: &Path,
    units_override: Option<Units>,
) -> Result<(MarkerTrajectory, GapReport)> {
    let (traj, zeros) = match extension(file) {
        Some(Ext::Trc) => trc::parse_counted(text, file, units_override)?,
        Some(Ext::Csv) => table::parse_csv_counted(text, file, units_override)?,
        Some(Ext::Json) => table::parse_json_counted(text, file, units_override)?,
        Some(Ext::C3d) => c3d::parse_counted(text.as_bytes(), file, units_override)?,
        None => return Err(MarkerError::Extension { file: file.to_path_buf() }),
    };
    let report = GapReport::with_zero_filled(&traj, &zeros);
    Ok((traj, report))
}

enum Ext {
    Trc,
    C3d,
    Csv,
    Json,
}

fn extension(path: &Path) -> Option<Ext> {
    match path.extension().and_then(|e| e.to_str()).map(|e| e.to_ascii_lowercase()).as_deref() {
        Some("trc") => Some(Ext::Trc),
        Some("c3d") => Some(Ext::C3d),
        Some("csv") => Some(Ext::Csv),
        Some("json") => Some(Ext::Json),
        _ => None,
    }
}

/// Read a whole file as text, dropping a UTF-8 byte-order mark that some exporters write.
///
/// Bytes that are not UTF-8 (Latin-1 marker names from older lab software) become U+FFFD
/// rather than failing the whole file; numbers are ASCII either way.
pub(crate) fn read_text(path: &Path) -> Result<String> {
    let bytes = std::fs::read(path).map_err(|source| MarkerError::Io { file: path.to_path_buf(), source })?;
    Ok(decode_text(&bytes))
}

/// Marker text from a file's bytes: lossy UTF-8 without a byte-order mark ([`read_text`]).
fn decode_text(bytes: &[u8]) -> String {
    let text = String::from_utf8_lossy(bytes);
    text.strip_prefix('\u{feff}').unwrap_or(&text).to_string()
}

/// The largest coordinate magnitude the readers accept, in metres after unit conversion: a
/// gait lab spans tens of metres, so a value beyond 10 km is a corrupt or mis-scaled file
/// (1e308 mm would otherwise reach the solver and turn every cost into NaN).
pub const MAX_COORDINATE_M: f64 = 1e4;

/// The first repeated name of `names`: `(name, first index, second index)`. Linear (a hash
/// set), where comparing every pair made a header of 50 000 names take minutes.
pub(crate) fn check_unique(names: &[String]) -> std::result::Result<(), (&str, usize, usize)> {
    let mut seen = std::collections::HashMap::with_capacity(names.len());
    for (i, n) in names.iter().enumerate() {
        if let Some(&j) = seen.get(n.as_str()) {
            return Err((n.as_str(), j, i));
        }
        seen.insert(n.as_str(), i);
    }
    Ok(())
}

/// Parse one coordinate field: `Ok(None)` for an empty or NaN field (a missing sample).
pub(crate) fn parse_coord(s: &str) -> std::result::Result<Option<f64>, ()> {
    let s = s.trim();
    if s.is_empty() {
        return Ok(None);
    }
    match s.parse::<f64>() {
        Ok(v) if v.is_nan() => Ok(None),
        Ok(v) if v.is_finite() => Ok(Some(v)),
        _ => Err(()),
    }
}

/// One marker's point from the three (column, axis name) fields `cols` of data row `frame`
/// (1-based), divided by `scale` and within [`MAX_COORDINATE_M`]: all
/// three present, or none (empty, beyond the row's end, or NaN) for a missing marker, which
/// reads as NaN. `what` names the marker in messages (e.g. "marker `lasis`"); `span` is added
/// to the partial-point message (e.g. " (columns 3–5)").
pub(crate) fn parse_point(
    row: &[&str],
    cols: [(usize, &str); 3],
    scale: f64,
    file: &Path,
    (line, frame): (usize, usize),
    what: &str,
    span: &str,
) -> Result<[f64; 3]> {
    let mut p = [f64::NAN; 3];
    let mut given = 0;
    let mut nan = false;
    for (a, &(c, axis)) in cols.iter().enumerate() {
        let s = row.get(c).copied().unwrap_or("");
        match parse_coord(s) {
            Ok(Some(v)) if (v / scale).abs() > MAX_COORDINATE_M => {
                return Err(MarkerError::OutOfRange {
                    file: file.to_path_buf(),
                    line,
                    frame,
                    column: c + 1,
                    what: format!("{what} {axis}"),
                    found: s.to_string(),
                })
            }
            Ok(Some(v)) => {
                p[a] = v / scale;
                given += 1;
            }
            Ok(None) => nan |= !s.is_empty(),
            Err(()) => {
                return Err(MarkerError::NotANumber {
                    file: file.to_path_buf(),
                    line,
                    column: c + 1,
                    what: format!("{what} {axis}"),
                    found: s.to_string(),
                })
            }
        }
    }
    if given != 0 && given != 3 && !nan {
        return Err(MarkerError::Syntax {
            file: file.to_path_buf(),
            line,
            msg: format!(
                "{what}{span} has {given} of its 3 coordinates; expected all of {}, {}, {} or none (a missing marker)",
                cols[0].1, cols[1].1, cols[2].1
            ),
        });
    }
    Ok(if given == 3 { p } else { [f64::NAN; 3] })
}

/// A parsed trajectory and, per marker, how many zero-filled samples were masked in it.
pub(crate) type Counted = (MarkerTrajectory, Vec<usize>);

/// The readers' common last step: mask zero-filled samples ([`gaps::mask_zero_filled`]), then
/// check the trajectory, reporting a failure against `file`.
pub(crate) fn checked(file: &Path, mut traj: MarkerTrajectory) -> Result<Counted> {
    let zeros = gaps::mask_zero_filled(&mut traj);
    traj.validate().map_err(|msg| MarkerError::Content { file: file.to_path_buf(), msg })?;
    Ok((traj, zeros))
}
