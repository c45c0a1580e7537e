//! The marker correspondence Π_M (docs/marker_map.md): for each of the 102 B3D-99 markers, the MHR
//! quantity its target is read from (a mesh vertex, a skeleton joint or one of the 70 keypoints)
//! and a confidence weight w_k, stored as a small versioned JSON file
//! (`model/data/mhr_b3d99_markers.json`, embedded as [`MarkerMap::b3d99_default`]).
//!
//! Targets are metres in the *target frame* ([`camera_to_target`]): origin at the camera centre,
//! x right, y forward (away from the camera), z up.

use std::collections::HashSet;
use std::path::Path;

use serde::Deserialize;

use crate::sam3d::decoder::BodyOutput;

/// The `format` field of a marker-map file.
pub const FORMAT: &str = "b3d-mhr-markers";
/// The file layout this reader understands (the `schema` field); the mapping's own revision is
/// the separate `version` field, which the EM step of training increments.
pub const SCHEMA: u32 = 1;
/// The body model the markers belong to (the `body` field).
pub const BODY: &str = "b3d-99";

/// The mapping shipped with the project, written from the MoVi/MHR correspondence table.
const DEFAULT_JSON: &str = include_str!("../../data/mhr_b3d99_markers.json");
/// Name the embedded file is reported under in errors.
const DEFAULT_FILE: &str = "model/data/mhr_b3d99_markers.json";

/// Why a marker map was refused; every variant names the file or marker involved.
#[derive(Debug, thiserror::Error)]
pub enum MapError {
    /// The file could not be read.
    #[error("{file}: cannot read the marker map: {reason}")]
    Read {
        /// The file.
        file: String,
        /// What the operating system said.
        reason: String,
    },
    /// The file is not JSON of the expected shape (serde's message carries line and column).
    #[error("{file}: not a marker map: {reason}")]
    Parse {
        /// The file.
        file: String,
        /// What is wrong.
        reason: String,
    },
    /// A header field (`format`, `schema`, `version`, `body`) holds an unexpected value.
    #[error("{file}: field `{field}` is {found}, expected {expected}")]
    Header {
        /// The file.
        file: String,
        /// The field.
        field: &'static str,
        /// What the file holds.
        found: String,
        /// What this reader accepts.
        expected: String,
    },
    /// One marker's entry is unusable (unknown source kind, bad weight or offset, duplicate).
    #[error("{file}: marker `{marker}`: {reason}")]
    Entry {
        /// The file (or `<memory>` for a map built in code).
        file: String,
        /// The marker.
        marker: String,
        /// What is wrong.
        reason: String,
    },
    /// The map's markers are not the body model's markers in the body model's order.
    #[error("marker map does not match the body model: {reason}")]
    Markers {
        /// The first difference found.
        reason: String,
    },
    /// A source index does not exist in the rig.
    #[error("marker `{marker}`: {source_kind} index {index} is out of range (the rig has {count})")]
    Index {
        /// The marker.
        marker: String,
        /// `vertex`, `joint` or `keypoint`.
        source_kind: &'static str,
        /// The index in the map.
        index: usize,
        /// How many the rig has.
        count: usize,
    },
    /// The MHR output holds a non-finite value where a target is read.
    #[error("marker `{marker}`: {source_kind} {index} of the MHR output is not finite ({value:?})")]
    NonFinite {
        /// The marker.
        marker: String,
        /// `vertex`, `joint`, `keypoint` or `cam_t`.
        source_kind: &'static str,
        /// The index read.
        index: usize,
        /// The value found.
        value: [f64; 3],
    },
    /// The file could not be written.
    #[error(transparent)]
    Write(#[from] b3d_ik::io::WriteError),
}

/// Where a marker's MHR target is read from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Source {
    /// A mesh vertex (`BodyOutput::vertices`).
    Vertex(usize),
    /// An MHR skeleton joint (`BodyOutput::joint_coords`, 127 in the released rig).
    Joint(usize),
    /// One of the 70 MHR keypoints (`BodyOutput::keypoints_3d`).
    Keypoint(usize),
}

impl Source {
    /// The kind as written in the file: `vertex`, `joint` or `keypoint`.
    pub fn kind(&self) -> &'static str {
        match self {
            Source::Vertex(_) => "vertex",
            Source::Joint(_) => "joint",
            Source::Keypoint(_) => "keypoint",
        }
    }

    /// The index into the kind's array.
    pub fn index(&self) -> usize {
        match *self {
            Source::Vertex(i) | Source::Joint(i) | Source::Keypoint(i) => i,
        }
    }

    fn from_kind(kind: &str, index: usize) -> Option<Self> {
        match kind {
            "vertex" => Some(Source::Vertex(index)),
            "joint" => Some(Source::Joint(index)),
            "keypoint" => Some(Source::Keypoint(index)),
            _ => None,
        }
    }
}

/// One marker of the map.
#[derive(Debug, Clone, PartialEq)]
pub struct MapEntry {
    /// The B3D-99 marker name.
    pub name: String,
    /// Where its MHR target is read from.
    pub source: Source,
    /// Confidence weight w_k (finite, ≥ 0; 1 before the EM step).
    pub weight: f64,
}

/// The correspondence Π_M between B3D-99 markers and MHR outputs (docs/marker_map.md).
#[derive(Debug, Clone, PartialEq)]
pub struct MarkerMap {
    /// Revision of the mapping (1 = the shipped table; the EM step writes higher ones).
    pub version: u32,
    /// Free-text name of the rig the indices refer to (`mhr-lod1` for the released one).
    pub rig: String,
    /// One entry per marker, in the body model's marker order.
    pub entries: Vec<MapEntry>,
    /// Per-marker shift of the B3D-99 site (metres, in the marker's body frame) that the EM
    /// M-step fits as the population marker template; zero in the shipped table. Same length
    /// as `entries`. Not applied by [`MarkerMap::targets`]: it moves the site, not the target.
    pub site_offsets: Vec<[f64; 3]>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFile {
    format: String,
    schema: u32,
    version: u32,
    body: String,
    rig: String,
    markers: Vec<RawEntry>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawEntry {
    name: String,
    source: String,
    index: usize,
    // Kept as a JSON value so that `null` (what a NaN becomes when written) is refused with
    // the marker's name rather than serde's bare "invalid type".
    weight: serde_json::Value,
    #[serde(default)]
    site_offset: Option<[f64; 3]>,
}

impl MarkerMap {
    /// The shipped mapping (version 1: every weight 1, no site offsets).
    pub fn b3d99_default() -> Self {
        // The embedded file is checked by the tests; failing here means a broken build.
        match Self::from_json(DEFAULT_JSON, DEFAULT_FILE) {
            Ok(m) => m,
            Err(e) => panic!("the embedded marker map does not parse: {e}"),
        }
    }

    /// Reads and validates a marker-map file.
    pub fn load(path: &Path) -> Result<Self, MapError> {
        let file = path.display().to_string();
        let text =
            std::fs::read_to_string(path).map_err(|e| MapError::Read { file: file.clone(), reason: e.to_string() })?;
        Self::from_json(&text, &file)
    }

    /// Parses and validates marker-map JSON; `file` names it in errors.
    pub fn from_json(text: &str, file: &str) -> Result<Self, MapError> {
        let raw: RawFile =
            serde_json::from_str(text).map_err(|e| MapError::Parse { file: file.into(), reason: e.to_string() })?;
        let header =
            |field, found: String, expected: String| MapError::Header { file: file.into(), field, found, expected };
        if raw.format != FORMAT {
            return Err(header("format", format!("{:?}", raw.format), format!("{FORMAT:?}")));
        }
        if raw.schema != SCHEMA {
            return Err(header("schema", raw.schema.to_string(), SCHEMA.to_string()));
        }
        if raw.body != BODY {
            return Err(header("body", format!("{:?}", raw.body), format!("{BODY:?}")));
        }
        let mut entries = Vec::with_capacity(raw.markers.len());
        let mut site_offsets = Vec::with_capacity(raw.markers.len());
        for m in raw.markers {
            let entry_err = |reason: String| MapError::Entry { file: file.into(), marker: m.name.clone(), reason };
            let source = Source::from_kind(&m.source, m.index).ok_or_else(|| {
                entry_err(format!(
                    "unknown source kind {:?} (expected \"vertex\", \"joint\" or \"keypoint\")",
                    m.source
                ))
            })?;
            let weight = m.weight.as_f64().ok_or_else(|| entry_err(format!("weight {} is not a number", m.weight)))?;
            entries.push(MapEntry { name: m.name, source, weight });
            site_offsets.push(m.site_offset.unwrap_or([0.0; 3]));
        }
        let map = Self { version: raw.version, rig: raw.rig, entries, site_offsets };
        map.validate_in(file)?;
        Ok(map)
    }

    /// Checks what every map must satisfy: version ≥ 1, unique non-empty names, finite
    /// non-negative weights, finite site offsets, one offset per entry.
    pub fn validate(&self) -> Result<(), MapError> {
        self.validate_in("<memory>")
    }

    fn validate_in(&self, file: &str) -> Result<(), MapError> {
        if self.version == 0 {
            return Err(MapError::Header {
                file: file.into(),
                field: "version",
                found: "0".into(),
                expected: "a revision ≥ 1".into(),
            });
        }
        if self.site_offsets.len() != self.entries.len() {
            return Err(MapError::Markers {
                reason: format!("{} site offsets for {} markers", self.site_offsets.len(), self.entries.len()),
            });
        }
        let mut seen = HashSet::new();
        for (e, off) in self.entries.iter().zip(&self.site_offsets) {
            let entry_err = |reason: String| MapError::Entry { file: file.into(), marker: e.name.clone(), reason };
            if e.name.is_empty() {
                return Err(entry_err("empty marker name".into()));
            }
            if !seen.insert(e.name.as_str()) {
                return Err(entry_err("listed twice".into()));
            }
            if !e.weight.is_finite() || e.weight < 0.0 {
                return Err(entry_err(format!("weight {} is not a finite number ≥ 0", e.weight)));
            }
            if off.iter().any(|v| !v.is_finite()) {
                return Err(entry_err(format!("site offset {off:?} is not finite")));
            }
        }
        Ok(())
    }

    /// The map as JSON, one marker per line (the layout of the shipped file, so a rewrite by
    /// the EM step diffs line by line); site offsets are written only where non-zero.
    pub fn to_json(&self) -> String {
        let q = |s: &str| serde_json::to_string(s).unwrap_or_else(|_| "\"\"".into());
        let mut out = format!(
            "{{\n  \"format\": {},\n  \"schema\": {SCHEMA},\n  \"version\": {},\n  \"body\": {},\n  \"rig\": {},\n  \"markers\": [\n",
            q(FORMAT),
            self.version,
            q(BODY),
            q(&self.rig)
        );
        let zero = [0.0; 3];
        for (k, e) in self.entries.iter().enumerate() {
            // `{:?}` prints the shortest text that reads back as the same f64, with a decimal point.
            let mut line = format!(
                "    {{\"name\": {}, \"source\": \"{}\", \"index\": {}, \"weight\": {:?}",
                q(&e.name),
                e.source.kind(),
                e.source.index(),
                e.weight
            );
            let off = self.site_offsets.get(k).unwrap_or(&zero);
            if off != &zero {
                line += &format!(", \"site_offset\": [{:?}, {:?}, {:?}]", off[0], off[1], off[2]);
            }
            line += if k + 1 < self.entries.len() { "},\n" } else { "}\n" };
            out += &line;
        }
        out += "  ]\n}\n";
        out
    }

    /// Validates and writes the map atomically.
    pub fn save(&self, path: &Path) -> Result<(), MapError> {
        self.validate_in(&path.display().to_string())?;
        b3d_ik::io::write_atomic(path, self.to_json().as_bytes())?;
        Ok(())
    }

    /// The marker names, in map order.
    pub fn names(&self) -> Vec<String> {
        self.entries.iter().map(|e| e.name.clone()).collect()
    }

    /// Checks the map lists exactly `names` (the body model's markers) in the same order.
    pub fn check_markers(&self, names: &[String]) -> Result<(), MapError> {
        for (k, want) in names.iter().enumerate() {
            match self.entries.get(k) {
                Some(e) if &e.name == want => {}
                Some(e) => {
                    let reason = match self.entries.iter().position(|x| &x.name == want) {
                        Some(j) => format!(
                            "marker `{want}` is at position {j}, the body model has it at {k} (found `{}` there)",
                            e.name
                        ),
                        None => format!(
                            "marker `{want}` (position {k} of the body model) is missing (found `{}` there)",
                            e.name
                        ),
                    };
                    return Err(MapError::Markers { reason });
                }
                None => {
                    let n = self.entries.len();
                    let reason =
                        format!("marker `{want}` (position {k} of the body model) is missing: the map ends after {n}");
                    return Err(MapError::Markers { reason });
                }
            }
        }
        if let Some(extra) = self.entries.get(names.len()) {
            return Err(MapError::Markers {
                reason: format!(
                    "marker `{}` at position {} is not a marker of the body model ({} markers)",
                    extra.name,
                    names.len(),
                    names.len()
                ),
            });
        }
        Ok(())
    }

    /// Checks every source index exists in a rig of the given sizes.
    pub fn check_rig(&self, vertices: usize, joints: usize, keypoints: usize) -> Result<(), MapError> {
        for e in &self.entries {
            let count = match e.source {
                Source::Vertex(_) => vertices,
                Source::Joint(_) => joints,
                Source::Keypoint(_) => keypoints,
            };
            if e.source.index() >= count {
                return Err(MapError::Index {
                    marker: e.name.clone(),
                    source_kind: e.source.kind(),
                    index: e.source.index(),
                    count,
                });
            }
        }
        Ok(())
    }

    /// The confidence weights w_k, in marker order.
    pub fn weights(&self) -> Vec<f64> {
        self.entries.iter().map(|e| e.weight).collect()
    }

    /// The 102 targets of one person, metres in the target frame: each source point plus the
    /// camera translation, rotated by [`camera_to_target`].
    pub fn targets(&self, body: &BodyOutput) -> Result<Vec<[f64; 3]>, MapError> {
        let (nv, nj, nk) = (body.vertices.len() / 3, body.joint_coords.len() / 3, body.keypoints_3d.len() / 3);
        self.check_rig(nv, nj, nk)?;
        let t = body.cam_t;
        let mut out = Vec::with_capacity(self.entries.len());
        for e in &self.entries {
            if t.iter().any(|v| !v.is_finite()) {
                return Err(MapError::NonFinite { marker: e.name.clone(), source_kind: "cam_t", index: 0, value: t });
            }
            let (arr, i) = match e.source {
                Source::Vertex(i) => (&body.vertices, i),
                Source::Joint(i) => (&body.joint_coords, i),
                Source::Keypoint(i) => (&body.keypoints_3d, i),
            };
            // check_rig above bounds every index, so the slice exists.
            let p = [arr[3 * i], arr[3 * i + 1], arr[3 * i + 2]];
            if p.iter().any(|v| !v.is_finite()) {
                return Err(MapError::NonFinite {
                    marker: e.name.clone(),
                    source_kind: e.source.kind(),
                    index: i,
                    value: p,
                });
            }
            out.push(camera_to_target([p[0] + t[0], p[1] + t[1], p[2] + t[2]]));
        }
        Ok(out)
    }

    /// The same map with every vertex index `i` replaced by `i % vertices`: for small synthetic
    /// rigs in tests and benches (joint and keypoint indices are kept).
    pub fn remap_vertices(&self, vertices: usize) -> MarkerMap {
        let mut m = self.clone();
        for e in &mut m.entries {
            if let Source::Vertex(i) = e.source {
                e.source = Source::Vertex(i % vertices.max(1));
            }
        }
        m.rig = format!("{} (vertices mod {vertices})", self.rig);
        m
    }
}

/// Camera frame (x right, y down, z forward) → target frame (x right, y forward, z up): a
/// rotation of +90° about x, so a body upright in the image stands upright (Z up) in the
/// target frame (docs/conventions.md#camera-frame-sam-3d-body-and-mhr).
pub fn camera_to_target(p: [f64; 3]) -> [f64; 3] {
    [p[0], p[2], -p[1]]
}

/// Target frame → camera frame, the inverse of [`camera_to_target`].
pub fn target_to_camera(p: [f64; 3]) -> [f64; 3] {
    [p[0], -p[2], p[1]]
}
