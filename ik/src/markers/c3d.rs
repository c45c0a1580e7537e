//! C3D motion-capture files (Vicon, Qualisys, Motion Analysis), read into a
//! [`MarkerTrajectory`] with the file's analog summary and events as [`C3dMeta`].
//!
//! What is read, and how:
//!
//! - **Points**: every 3D point of the data section, in the units of `POINT:UNITS` (`mm`, `cm`,
//!   `m`; millimetres when absent, as the format's default), converted to metres. Float files
//!   (negative header scale) hold the coordinates as they are; integer files hold 16-bit values
//!   multiplied by the scale factor (`POINT:SCALE`, else the header's), in f64.
//! - **Gaps**: a sample whose residual word is negative (the format's "invalid", usually −1)
//!   is missing, NaN in all three coordinates, whatever its coordinate words hold; so is a NaN
//!   float coordinate and, as in every reader ([`super::gaps`]), a sample of exactly (0, 0, 0).
//! - **Labels**: `POINT:LABELS` (then `LABELS2`, `LABELS3`, … for files of more than 255
//!   points), trailing spaces dropped. A `Subject:` prefix (Vicon Nexus writes `Subject:LASI`)
//!   is dropped from every label, the prefix being everything up to and including the label's
//!   last `:`; if dropping it would make two labels equal (two subjects in one file) every label
//!   keeps its prefix. The prefixes dropped are listed in [`C3dMeta::prefixes`]. An empty label
//!   reads as `*<n>` (the 1-based point number, as Vicon names unlabelled points).
//! - **Model outputs**: points listed in `POINT:ANGLES`, `FORCES`, `MOMENTS`, `POWERS`, `SCALARS`
//!   or `REACTIONS` (Vicon's Plug-in Gait outputs: degrees, newtons) are not markers and are left
//!   out; [`C3dMeta::skipped_points`] names them.
//! - **Rate and time**: `POINT:RATE` (else the header's rate). The first frame is
//!   `TRIAL:ACTUAL_START_FIELD` when present, else the header's; frame `k` of the recording
//!   (1-based, as C3D numbers them) is at time `(k − 1) / rate`, so a trial that starts at frame
//!   37 at 100 Hz starts at 0.36 s, as in a TRC exported from it (`Frame#` 37, `Time` 0.36).
//!   The frame count is the header's `last − first + 1`, or `TRIAL:ACTUAL_END_FIELD` −
//!   start + 1 when present (files longer than 65 535 frames).
//! - **Metadata** ([`C3dMeta`], carried in [`MarkerTrajectory::meta`] and written to `fit`'s
//!   JSON under `c3d`): the first frame, units, scale and format, the events of the `EVENT` group
//!   (label, context, time; the header's event block when there is no group) and a summary of
//!   the analog channels (label, units, rate, min/max/mean in the channel's units after
//!   `ANALOG:OFFSET`, `SCALE` and `GEN_SCALE`). The analog samples themselves are not kept.
//!
//! Intel, DEC and SGI/MIPS processor layouts are read. Untrusted input is bounded: every count
//! is checked against the bytes the file has before anything is allocated from it (frames ×
//! points × bytes per point must fit in the data section), parameter records must stay inside
//! the parameter section, and a malformed file is a [`MarkerError::C3d`] naming the file and
//! the section (header, parameter section, data section), never a panic.
//!
//! This is the project's own reader: the `c3dio` crate was tried first and read residual bytes
//! of 128 and above in float files as invalid samples, scaled integer coordinates in f32, and
//! allocated its frame grid from the header's counts before checking them against the file.

use std::path::Path;

use serde::Serialize;

use super::{checked, Counted, MarkerError, MarkerTrajectory, Result, Units, MAX_COORDINATE_M};
use crate::text::sanitize;

/// The part of a C3D file an error is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum C3dSection {
    /// The 512-byte header block.
    Header,
    /// The parameter section (groups and parameters).
    Parameters,
    /// The data section (point and analog frames).
    Data,
}

impl std::fmt::Display for C3dSection {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            C3dSection::Header => "header",
            C3dSection::Parameters => "parameter section",
            C3dSection::Data => "data section",
        })
    }
}

/// What a C3D file holds besides its marker trajectories, passed through to `fit`'s JSON.
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct C3dMeta {
    /// The recording's first frame number (1-based).
    pub first_frame: u64,
    /// `POINT:UNITS` as the file writes it (empty when absent: millimetres).
    pub point_units: String,
    /// The point scale factor's magnitude (applied to integer coordinates and to residuals).
    pub point_scale: f64,
    /// `float` or `integer`.
    pub format: String,
    /// `intel`, `dec` or `mips`.
    pub processor: String,
    /// The `Subject:` prefixes dropped from the labels (distinct, in file order).
    pub prefixes: Vec<String>,
    /// Points that are model outputs rather than markers (labels as in the file), left out.
    pub skipped_points: Vec<String>,
    /// The file's events.
    pub events: Vec<C3dEvent>,
    /// Summary of the analog channels, when the file has any.
    pub analog: Option<C3dAnalog>,
}

/// One event of a C3D file (a heel strike, a toe off, …).
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct C3dEvent {
    /// `EVENT:LABELS` entry, e.g. `Foot Strike`.
    pub label: String,
    /// `EVENT:CONTEXTS` entry, e.g. `Left`, `Right`, `General` (empty when absent).
    pub context: String,
    /// `EVENT:DESCRIPTIONS` entry (empty when absent).
    pub description: String,
    /// Time in seconds, on the same clock as the trajectory's times.
    pub time_s: f64,
}

/// Summary of the analog channels of a C3D file.
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct C3dAnalog {
    /// Analog sampling rate in Hz (`ANALOG:RATE`, else the point rate × samples per frame).
    pub rate_hz: f64,
    /// Samples of each channel per point frame.
    pub samples_per_frame: usize,
    /// Samples of each channel in the file.
    pub samples: usize,
    /// The channels, in file order.
    pub channels: Vec<C3dChannel>,
}

/// One analog channel's summary, in its own units.
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct C3dChannel {
    /// `ANALOG:LABELS` entry.
    pub label: String,
    /// `ANALOG:UNITS` entry (empty when absent).
    pub units: String,
    /// `ANALOG:DESCRIPTIONS` entry (empty when absent).
    pub description: String,
    /// Smallest finite sample (None when there is none).
    pub min: Option<f64>,
    /// Largest finite sample.
    pub max: Option<f64>,
    /// Mean of the finite samples.
    pub mean: Option<f64>,
}

/// Read a `.c3d` file; `units_override` replaces `POINT:UNITS`.
pub fn read_c3d(path: &Path, units_override: Option<Units>) -> Result<MarkerTrajectory> {
    let bytes = std::fs::read(path).map_err(|source| MarkerError::Io { file: path.to_path_buf(), source })?;
    parse_c3d(&bytes, path, units_override)
}

/// Parse the bytes of a C3D file; `file` is used in messages only.
pub fn parse_c3d(bytes: &[u8], file: &Path, units_override: Option<Units>) -> Result<MarkerTrajectory> {
    parse_counted(bytes, file, units_override).map(|(t, _)| t)
}

/// Byte order and float layout of the file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Processor {
    Intel,
    Dec,
    Mips,
}

impl Processor {
    fn u16(self, b: [u8; 2]) -> u16 {
        match self {
            Processor::Mips => u16::from_be_bytes(b),
            _ => u16::from_le_bytes(b),
        }
    }

    fn i16(self, b: [u8; 2]) -> i16 {
        self.u16(b) as i16
    }

    fn f32(self, b: [u8; 4]) -> f32 {
        match self {
            Processor::Intel => f32::from_le_bytes(b),
            Processor::Mips => f32::from_be_bytes(b),
            // VAX F-floating: the 16-bit halves swapped and an exponent bias two higher than
            // IEEE's, so the same bits read as IEEE are 4 times the value.
            Processor::Dec => f32::from_le_bytes([b[2], b[3], b[0], b[1]]) / 4.0,
        }
    }

    fn name(self) -> &'static str {
        match self {
            Processor::Intel => "intel",
            Processor::Dec => "dec",
            Processor::Mips => "mips",
        }
    }
}

/// A parameter's element type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Char,
    Byte,
    Int,
    Float,
}

impl Kind {
    fn size(self) -> usize {
        match self {
            Kind::Char | Kind::Byte => 1,
            Kind::Int => 2,
            Kind::Float => 4,
        }
    }
}

/// One parameter record, its data borrowed from the file.
struct Param<'a> {
    group: u8,
    name: String,
    kind: Kind,
    dims: Vec<usize>,
    data: &'a [u8],
}

/// The parameter section, read.
struct Params<'a> {
    groups: Vec<(u8, String)>,
    params: Vec<Param<'a>>,
    cpu: Processor,
}

fn two(bytes: &[u8], at: usize) -> Option<[u8; 2]> {
    bytes.get(at..at.checked_add(2)?)?.try_into().ok()
}

fn four(bytes: &[u8], at: usize) -> Option<[u8; 4]> {
    bytes.get(at..at.checked_add(4)?)?.try_into().ok()
}

impl<'a> Params<'a> {
    fn get(&self, group: &str, name: &str) -> Option<&Param<'a>> {
        let id = self.groups.iter().find(|(_, g)| g.eq_ignore_ascii_case(group))?.0;
        self.params.iter().find(|p| p.group == id && p.name.eq_ignore_ascii_case(name))
    }

    /// The numbers of a numeric parameter, as f64 (integers read as signed 16-bit).
    fn numbers(&self, p: &Param<'_>) -> Vec<f64> {
        let cpu = self.cpu;
        match p.kind {
            Kind::Byte => p.data.iter().map(|&b| f64::from(b)).collect(),
            Kind::Int => p.data.chunks_exact(2).map(|c| f64::from(cpu.i16([c[0], c[1]]))).collect(),
            Kind::Float => p.data.chunks_exact(4).map(|c| f64::from(cpu.f32([c[0], c[1], c[2], c[3]]))).collect(),
            Kind::Char => Vec::new(),
        }
    }

    /// A numeric parameter's values; a character parameter is an error.
    fn floats(&self, group: &str, name: &str) -> std::result::Result<Option<Vec<f64>>, String> {
        match self.get(group, name) {
            None => Ok(None),
            Some(p) if p.kind == Kind::Char => Err(format!("{group}:{name} is text; expected a number")),
            Some(p) => Ok(Some(self.numbers(p))),
        }
    }

    /// The first value of a numeric parameter.
    fn float(&self, group: &str, name: &str) -> std::result::Result<Option<f64>, String> {
        Ok(self.floats(group, name)?.and_then(|v| v.first().copied()))
    }

    /// A count: 16-bit integers are unsigned here (the format stores counts above 32 767 so).
    fn count(&self, group: &str, name: &str) -> std::result::Result<Option<u64>, String> {
        let Some(p) = self.get(group, name) else { return Ok(None) };
        let v = match p.kind {
            Kind::Int => two(p.data, 0).map(|b| f64::from(self.cpu.u16(b))),
            Kind::Char => return Err(format!("{group}:{name} is text; expected a count")),
            _ => self.numbers(p).first().copied(),
        };
        match v {
            None => Ok(None),
            Some(v) if v.is_finite() && v >= 0.0 && v.fract() == 0.0 && v < 1e15 => Ok(Some(v as u64)),
            Some(v) => Err(format!("{group}:{name} = {v}; expected a whole number ≥ 0")),
        }
    }

    /// A text parameter as strings: one per column of a 2-D character array (trailing spaces
    /// and NULs dropped), one for a 1-D array.
    fn strings(&self, group: &str, name: &str) -> std::result::Result<Option<Vec<String>>, String> {
        let Some(p) = self.get(group, name) else { return Ok(None) };
        if p.kind != Kind::Char {
            return Err(format!("{group}:{name} is a number; expected text"));
        }
        let width = p.dims.first().copied().unwrap_or(p.data.len()).max(1);
        let text = |c: &[u8]| String::from_utf8_lossy(c).trim_end_matches([' ', '\0']).to_string();
        if p.dims.len() <= 1 {
            return Ok(Some(vec![text(p.data)]));
        }
        Ok(Some(p.data.chunks(width).map(text).collect()))
    }
}

/// `LABELS`, `LABELS2`, `LABELS3`, … of a group, concatenated.
fn labels(params: &Params<'_>, group: &str, name: &str) -> std::result::Result<Vec<String>, String> {
    let mut out = params.strings(group, name)?.unwrap_or_default();
    for k in 2.. {
        match params.strings(group, &format!("{name}{k}"))? {
            Some(more) => out.extend(more),
            None => break,
        }
    }
    Ok(out)
}

/// Read the parameter records in `bytes[start..end]` (the section, its 4-byte preamble skipped).
fn parse_params(bytes: &[u8], start: usize, end: usize, cpu: Processor) -> std::result::Result<Params<'_>, String> {
    let mut groups = Vec::new();
    let mut params = Vec::new();
    let mut pos = start;
    // Each record moves `pos` forward, so the loop ends within the section.
    while pos + 2 <= end {
        let n = usize::from((bytes[pos] as i8).unsigned_abs());
        let id = bytes[pos + 1] as i8;
        if n == 0 || id == 0 {
            break;
        }
        let at = pos;
        let name_end = pos + 2 + n;
        let name = bytes
            .get(pos + 2..name_end)
            .filter(|_| name_end + 2 <= end)
            .ok_or_else(|| format!("the record at byte {at} runs past the end of the section (byte {end})"))?;
        let name = String::from_utf8_lossy(name).into_owned();
        let next = cpu.i16(two(bytes, name_end).ok_or_else(|| format!("record `{}` is cut short", sanitize(&name)))?);
        let body = name_end + 2;
        if id < 0 {
            // -128 too: unsigned_abs cannot overflow.
            groups.push((id.unsigned_abs(), name.clone()));
        } else {
            let what = || format!("parameter `{}` (record at byte {at})", sanitize(&name));
            let head = bytes
                .get(body..body + 2)
                .filter(|_| body + 2 <= end)
                .ok_or_else(|| format!("{} is cut short", what()))?;
            let kind = match head[0] as i8 {
                -1 => Kind::Char,
                1 => Kind::Byte,
                2 => Kind::Int,
                4 => Kind::Float,
                t => return Err(format!("{} has element type {t}; expected -1, 1, 2 or 4", what())),
            };
            let nd = usize::from(head[1]);
            if nd > 7 {
                return Err(format!("{} has {nd} dimensions; the format allows at most 7", what()));
            }
            let dims: Vec<usize> = bytes
                .get(body + 2..body + 2 + nd)
                .filter(|_| body + 2 + nd <= end)
                .ok_or_else(|| format!("{} is cut short in its dimensions", what()))?
                .iter()
                .map(|&d| usize::from(d))
                .collect();
            // At most 255^7 elements of 4 bytes: fits in u64, and is checked against the section.
            let size = dims.iter().map(|&d| d as u64).product::<u64>() * kind.size() as u64;
            let data_at = body + 2 + nd;
            if size > (end - data_at) as u64 {
                return Err(format!(
                    "{} declares dimensions {dims:?} = {size} bytes, beyond the end of the section ({} bytes left)",
                    what(),
                    end - data_at
                ));
            }
            let data = &bytes[data_at..data_at + size as usize];
            params.push(Param { group: id.unsigned_abs(), name, kind, dims, data });
        }
        if next == 0 {
            break;
        }
        if next < 0 {
            return Err(format!(
                "record at byte {at} points back to byte {} for the next one",
                name_end as i64 + i64::from(next)
            ));
        }
        pos = name_end + next as usize;
    }
    Ok(Params { groups, params, cpu })
}

/// [`parse_c3d`], with how many zero-filled samples each marker had.
pub(crate) fn parse_counted(bytes: &[u8], file: &Path, units_override: Option<Units>) -> Result<Counted> {
    let err = |section: C3dSection, msg: String| MarkerError::C3d { file: file.to_path_buf(), section, msg };
    let header = |msg: String| err(C3dSection::Header, msg);
    let param = |msg: String| err(C3dSection::Parameters, msg);
    let data_err = |msg: String| err(C3dSection::Data, msg);

    if bytes.len() < 512 {
        return Err(header(format!("the file is {} bytes, shorter than the 512-byte header", bytes.len())));
    }
    if bytes[1] != 0x50 {
        return Err(header(format!("byte 2 is {}, expected 80 (0x50): not a C3D file", bytes[1])));
    }
    let param_block = usize::from(bytes[0]);
    if param_block < 2 {
        return Err(header(format!(
            "the parameter section is said to start at block {param_block}; expected 2 or later"
        )));
    }
    let p0 = 512 * (param_block - 1);
    let Some(pre) = four(bytes, p0) else {
        return Err(param(format!(
            "the header puts it at block {param_block} (byte {p0}) but the file is {} bytes",
            bytes.len()
        )));
    };
    let cpu = match pre[3] {
        84 => Processor::Intel,
        85 => Processor::Dec,
        86 => Processor::Mips,
        t => {
            return Err(param(format!(
                "processor type {t} at byte {}; expected 84 (Intel), 85 (DEC) or 86 (MIPS): a wrong parameter-section pointer?",
                p0 + 3
            )))
        }
    };
    let hu16 = |at: usize| cpu.u16([bytes[at], bytes[at + 1]]);
    let hf32 = |at: usize| cpu.f32([bytes[at], bytes[at + 1], bytes[at + 2], bytes[at + 3]]);
    let n_points = usize::from(hu16(2));
    let analog_total = usize::from(hu16(4));
    let (h_first, h_last) = (u64::from(hu16(6)), u64::from(hu16(8)));
    let h_scale = hf32(12);
    let data_block = usize::from(hu16(16));
    let h_rate = hf32(20);

    let blocks = usize::from(pre[2]);
    let p_end = p0 + 512 * blocks.max(1);
    if p_end > bytes.len() {
        return Err(param(format!(
            "{blocks} blocks from byte {p0} end at byte {p_end} but the file is {} bytes (truncated?)",
            bytes.len()
        )));
    }
    let params = parse_params(bytes, p0 + 4, p_end, cpu).map_err(param)?;

    // Point layout.
    if !h_scale.is_finite() {
        return Err(header(format!("the point scale factor is {h_scale}")));
    }
    let float = h_scale < 0.0;
    let scale = match params.float("POINT", "SCALE").map_err(param)? {
        Some(s) if s.is_finite() && s != 0.0 => {
            if (s < 0.0) != float {
                return Err(param(format!(
                    "POINT:SCALE = {s} but the header's scale {h_scale} says the points are {}",
                    if float { "floats" } else { "integers" }
                )));
            }
            s.abs()
        }
        _ => f64::from(h_scale).abs(),
    };
    if !float && scale == 0.0 {
        return Err(header("the point scale factor is 0 for integer points".into()));
    }
    if let Some(used) = params.count("POINT", "USED").map_err(param)? {
        if used != n_points as u64 {
            return Err(param(format!("POINT:USED = {used} but the header says {n_points} points")));
        }
    }
    let rate = match params.float("POINT", "RATE").map_err(param)? {
        Some(r) => (r, C3dSection::Parameters),
        None => (f64::from(h_rate), C3dSection::Header),
    };
    if !(rate.0.is_finite() && rate.0 > 0.0) {
        return Err(err(rate.1, format!("the point rate is {} Hz; expected a positive number", rate.0)));
    }
    let rate = rate.0;
    let field = |name: &str| -> std::result::Result<Option<u64>, String> {
        let v = params.floats("TRIAL", name)?;
        Ok(match (params.get("TRIAL", name).map(|p| p.kind), v.as_deref()) {
            // Two 16-bit words: low, then high.
            (Some(Kind::Int), Some(_)) => params
                .get("TRIAL", name)
                .and_then(|p| Some(u64::from(cpu.u16(two(p.data, 0)?)) + 65536 * u64::from(cpu.u16(two(p.data, 2)?)))),
            (_, Some([v, ..])) if v.is_finite() && *v >= 1.0 && v.fract() == 0.0 => Some(*v as u64),
            _ => None,
        })
    };
    let (first, n_frames) =
        match (field("ACTUAL_START_FIELD").map_err(param)?, field("ACTUAL_END_FIELD").map_err(param)?) {
            (Some(s), Some(e)) if s >= 1 && e >= s => (s, e - s + 1),
            (Some(s), Some(e)) => {
                return Err(param(format!(
                    "TRIAL:ACTUAL_START_FIELD = {s} and ACTUAL_END_FIELD = {e}; expected 1 ≤ start ≤ end"
                )))
            }
            _ if h_first >= 1 && h_last >= h_first => (h_first, h_last - h_first + 1),
            _ => return Err(header(format!("frames {h_first} to {h_last}; expected 1 ≤ first ≤ last"))),
        };

    // Labels, model outputs, prefixes.
    let mut point_labels = labels(&params, "POINT", "LABELS").map_err(param)?;
    if point_labels.len() < n_points {
        return Err(param(format!("POINT:LABELS names {} of the {n_points} points", point_labels.len())));
    }
    point_labels.truncate(n_points);
    for (i, l) in point_labels.iter_mut().enumerate() {
        if l.trim().is_empty() {
            *l = format!("*{}", i + 1);
        }
    }
    super::check_unique(&point_labels).map_err(|(n, j, i)| {
        param(format!("POINT:LABELS names `{}` twice (points {} and {})", sanitize(n), j + 1, i + 1))
    })?;
    let mut outputs = std::collections::HashSet::new();
    for g in ["ANGLES", "FORCES", "MOMENTS", "POWERS", "SCALARS", "REACTIONS"] {
        // Only character lists name points; a numeric parameter of that name is something else.
        if params.get("POINT", g).is_some_and(|p| p.kind == Kind::Char) {
            outputs.extend(labels(&params, "POINT", g).map_err(param)?);
        }
    }
    let kept: Vec<usize> = (0..n_points).filter(|&i| !outputs.contains(&point_labels[i])).collect();
    let skipped_points: Vec<String> =
        (0..n_points).filter(|&i| outputs.contains(&point_labels[i])).map(|i| point_labels[i].clone()).collect();
    let full: Vec<String> = kept.iter().map(|&i| point_labels[i].clone()).collect();
    let bare: Vec<String> = full
        .iter()
        .map(|l| match l.rsplit_once(':') {
            Some((_, b)) if !b.is_empty() => b.to_string(),
            _ => l.clone(),
        })
        .collect();
    let (names, prefixes) = if bare != full && super::check_unique(&bare).is_ok() {
        let mut prefixes: Vec<String> = Vec::new();
        for (f, b) in full.iter().zip(&bare) {
            let p = &f[..f.len() - b.len()];
            if !p.is_empty() && !prefixes.iter().any(|x| x == p) {
                prefixes.push(p.to_string());
            }
        }
        (bare, prefixes)
    } else {
        (full, Vec::new())
    };

    let units_text =
        params.strings("POINT", "UNITS").map_err(param)?.and_then(|v| v.into_iter().next()).unwrap_or_default();
    let units = match units_override {
        Some(u) => u,
        None if units_text.trim().is_empty() => Units::Millimetres,
        None => Units::parse(&units_text)
            .ok_or_else(|| param(format!("POINT:UNITS `{}`: expected mm, cm or m", sanitize(&units_text))))?,
    };

    // Analog layout.
    let channels = params.count("ANALOG", "USED").map_err(param)?.unwrap_or(0) as usize;
    let spc = match (analog_total, channels) {
        (0, _) => 0,
        (_, 0) => {
            return Err(param(format!("ANALOG:USED is 0 but the header has {analog_total} analog samples per frame")))
        }
        (t, c) if t % c != 0 => {
            return Err(param(format!(
                "ANALOG:USED = {c} channels do not divide the header's {t} analog samples per frame"
            )))
        }
        (t, c) => t / c,
    };

    // Data section: the counts must fit in the bytes the file has before anything is allocated.
    if data_block < 2 {
        return Err(header(format!("the data section is said to start at block {data_block}; expected 2 or later")));
    }
    let d0 = 512 * (data_block - 1);
    let word = if float { 4 } else { 2 };
    let per_frame = (n_points * 4 + analog_total) as u64 * word;
    let need = n_frames.saturating_mul(per_frame);
    let have = bytes.len().saturating_sub(d0) as u64;
    if d0 < p_end {
        return Err(header(format!(
            "the data section is said to start at block {data_block}, inside the parameter section (blocks {param_block} \
             to {})",
            p_end / 512
        )));
    }
    // With nothing per frame, the byte count cannot bound the frame count (the video and C3D
    // fuzz targets' lesson: a count the file cannot back must not size an allocation).
    if per_frame == 0 && n_frames > 0 {
        return Err(data_err(format!(
            "{n_frames} frames of 0 points and 0 analog samples: the file holds no data to read"
        )));
    }
    if need > have {
        return Err(data_err(format!(
            "{n_frames} frames × {per_frame} bytes ({n_points} points, {analog_total} analog samples) = {need} bytes from byte \
             {d0}, but the file has {have} (truncated?)"
        )));
    }
    let n_frames = n_frames as usize;
    let per_frame = per_frame as usize;
    let data = &bytes[d0..d0 + n_frames * per_frame];
    let num = |at: usize| -> f64 {
        if float {
            f64::from(cpu.f32([data[at], data[at + 1], data[at + 2], data[at + 3]]))
        } else {
            f64::from(cpu.i16([data[at], data[at + 1]]))
        }
    };

    let per_metre = units.per_metre();
    let times: Vec<f64> = (0..n_frames).map(|f| (first - 1 + f as u64) as f64 / rate).collect();
    let mut frames = Vec::with_capacity(n_frames);
    for f in 0..n_frames {
        let base = f * per_frame;
        let mut frame = Vec::with_capacity(kept.len());
        for (k, &i) in kept.iter().enumerate() {
            let at = base + i * 4 * word as usize;
            let residual = num(at + 3 * word as usize);
            // Negative (or NaN) residual word: the format's invalid sample.
            if residual.is_nan() || residual < 0.0 {
                frame.push([f64::NAN; 3]);
                continue;
            }
            let mut p = [0.0; 3];
            for (a, v) in p.iter_mut().enumerate() {
                let raw = num(at + a * word as usize);
                *v = if float { raw } else { raw * scale } / per_metre;
            }
            if p.iter().any(|v| v.is_nan()) {
                frame.push([f64::NAN; 3]);
                continue;
            }
            if let Some(v) = p.iter().find(|v| v.is_infinite() || v.abs() > MAX_COORDINATE_M) {
                return Err(data_err(format!(
                    "frame {}, marker `{}`: {} {} is beyond the {MAX_COORDINATE_M} m a lab can span (after unit \
                     conversion); wrong units or a corrupt file?",
                    first + f as u64,
                    sanitize(&names[k]),
                    v * per_metre,
                    units.label()
                )));
            }
            frame.push(p);
        }
        frames.push(frame);
    }

    let analog = if channels > 0 && spc > 0 {
        let labels_a = labels(&params, "ANALOG", "LABELS").map_err(param)?;
        let units_a = labels(&params, "ANALOG", "UNITS").map_err(param)?;
        let desc_a = params.strings("ANALOG", "DESCRIPTIONS").map_err(param)?.unwrap_or_default();
        let scales = params.floats("ANALOG", "SCALE").map_err(param)?.unwrap_or_default();
        let gen = params.float("ANALOG", "GEN_SCALE").map_err(param)?.unwrap_or(1.0);
        let unsigned = params
            .strings("ANALOG", "FORMAT")
            .map_err(param)?
            .and_then(|v| v.into_iter().next())
            .is_some_and(|s| s.trim().eq_ignore_ascii_case("UNSIGNED"));
        let offsets: Vec<f64> = match params.get("ANALOG", "OFFSET") {
            Some(p) if p.kind == Kind::Int && unsigned => {
                p.data.chunks_exact(2).map(|c| f64::from(cpu.u16([c[0], c[1]]))).collect()
            }
            Some(_) => params.floats("ANALOG", "OFFSET").map_err(param)?.unwrap_or_default(),
            None => Vec::new(),
        };
        let a0 = n_points * 4 * word as usize;
        let mut stats = vec![(f64::INFINITY, f64::NEG_INFINITY, 0.0, 0usize); channels];
        for f in 0..n_frames {
            for s in 0..spc {
                for (c, st) in stats.iter_mut().enumerate() {
                    let at = f * per_frame + a0 + (s * channels + c) * word as usize;
                    let raw = if !float && unsigned { f64::from(cpu.u16([data[at], data[at + 1]])) } else { num(at) };
                    let v =
                        (raw - offsets.get(c).copied().unwrap_or(0.0)) * scales.get(c).copied().unwrap_or(1.0) * gen;
                    if v.is_finite() {
                        *st = (st.0.min(v), st.1.max(v), st.2 + v, st.3 + 1);
                    }
                }
            }
        }
        let text = |v: &[String], c: usize| v.get(c).cloned().unwrap_or_default();
        let rate_hz = match params.float("ANALOG", "RATE").map_err(param)? {
            Some(r) if r.is_finite() && r > 0.0 => r,
            _ => rate * spc as f64,
        };
        Some(C3dAnalog {
            rate_hz,
            samples_per_frame: spc,
            samples: n_frames * spc,
            channels: stats
                .iter()
                .enumerate()
                .map(|(c, &(lo, hi, sum, k))| C3dChannel {
                    label: text(&labels_a, c),
                    units: text(&units_a, c),
                    description: text(&desc_a, c),
                    min: (k > 0).then_some(lo),
                    max: (k > 0).then_some(hi),
                    mean: (k > 0).then(|| sum / k as f64),
                })
                .collect(),
        })
    } else {
        None
    };

    let events = events(&params, bytes, cpu).map_err(param)?;
    let meta = C3dMeta {
        first_frame: first,
        point_units: units_text,
        point_scale: scale,
        format: if float { "float" } else { "integer" }.into(),
        processor: cpu.name().into(),
        prefixes,
        skipped_points,
        events,
        analog,
    };
    checked(file, MarkerTrajectory { names, times, rate: Some(rate), frames, meta: Some(Box::new(meta)) })
}

/// The `EVENT` group's events or, without one, the header's event block.
fn events(params: &Params<'_>, bytes: &[u8], cpu: Processor) -> std::result::Result<Vec<C3dEvent>, String> {
    if let Some(times) = params.floats("EVENT", "TIMES")? {
        let used = params.count("EVENT", "USED")?.map_or(times.len() / 2, |u| u as usize);
        if used > times.len() / 2 {
            return Err(format!(
                "EVENT:USED = {used} but EVENT:TIMES holds {} (minutes, seconds) pairs",
                times.len() / 2
            ));
        }
        let labels = params.strings("EVENT", "LABELS")?.unwrap_or_default();
        let contexts = params.strings("EVENT", "CONTEXTS")?.unwrap_or_default();
        let descriptions = params.strings("EVENT", "DESCRIPTIONS")?.unwrap_or_default();
        let text = |v: &[String], i: usize| v.get(i).cloned().unwrap_or_default();
        return Ok((0..used)
            .map(|i| C3dEvent {
                label: text(&labels, i),
                context: text(&contexts, i),
                description: text(&descriptions, i),
                time_s: times[2 * i] * 60.0 + times[2 * i + 1],
            })
            .collect());
    }
    // Header words 151 (count), 153–188 (times), 199–234 (4-character labels).
    let n = usize::from(cpu.u16([bytes[300], bytes[301]])).min(18);
    if cpu.u16([bytes[298], bytes[299]]) != 12345 {
        return Ok(Vec::new());
    }
    Ok((0..n)
        .map(|i| {
            let t = 304 + 4 * i;
            let l = 396 + 4 * i;
            C3dEvent {
                label: String::from_utf8_lossy(&bytes[l..l + 4]).trim_end_matches([' ', '\0']).to_string(),
                time_s: f64::from(cpu.f32([bytes[t], bytes[t + 1], bytes[t + 2], bytes[t + 3]])),
                ..Default::default()
            }
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dec_floats_read_as_their_value() {
        // VAX F-floating 1.0 is stored as 80 40 00 00; -2.5 as 20 C1 00 00.
        assert_eq!(Processor::Dec.f32([0x80, 0x40, 0, 0]), 1.0);
        assert_eq!(Processor::Dec.f32([0x20, 0xC1, 0, 0]), -2.5);
        assert_eq!(Processor::Mips.f32(1.5f32.to_be_bytes()), 1.5);
        assert_eq!(Processor::Mips.i16((-3i16).to_be_bytes()), -3);
    }

    #[test]
    fn short_and_foreign_files_are_header_errors() {
        for bytes in [vec![0u8; 10], vec![0u8; 600]] {
            let e = parse_c3d(&bytes, Path::new("x.c3d"), None).unwrap_err();
            assert!(matches!(e, MarkerError::C3d { section: C3dSection::Header, .. }), "{e}");
            assert!(e.to_string().starts_with("x.c3d: C3D header"), "{e}");
        }
    }
}
