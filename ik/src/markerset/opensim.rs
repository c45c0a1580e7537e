//! OpenSim marker sets on B3D-99: the 3.x form (`<Marker name=…><body>pelvis</body>
//! <location>x y z</location>`) and the 4.x form (`<socket_parent_frame>/bodyset/pelvis
//! </socket_parent_frame>`), read from a standalone MarkerSet file or from the `<MarkerSet>` of
//! an `.osim` model, and OpenSim IK task files (`<IKMarkerTask name=…><apply>…</apply>
//! <weight>…</weight>`) for the weights.
//!
//! Body mapping. OpenSim's gait models (gait2392/2354, Hamner 2010, Rajagopal 2015) and B3D-99
//! share the frame conventions (+X anterior, +Y up, +Z right, every body frame parallel to the
//! pelvis's at the default pose, left frames not mirrored), and B3D-99's joint centres are
//! OpenSim's, so most bodies map one to one and a location is kept as written:
//!
//! | OpenSim body | B3D-99 body | location in the B3D-99 frame |
//! |---|---|---|
//! | `pelvis`, `femur_*`, `tibia_*`, `talus_*`, `calcn_*`, `toes_*`, `humerus_*`, `ulna_*`, `radius_*`, `hand_*` (and any B3D-99 body name) | same name | unchanged (same origin: the proximal joint centre) |
//! | `torso`, marker below the neck joint (y ≤ 0.54146) | `thorax` | − (0, 0.186, 0): OpenSim's torso origin is the lumbar joint, B3D-99's L5/S1 (the `lumbar5` origin); the thorax origin sits on top of the five lumbar levels, 0.186 m higher ([`THORAX_IN_TORSO`]) |
//! | `torso`, marker above the neck joint (y > 0.54146) | `head` | − (0, 0.54146, 0): the gait models' torso carries the head rigidly, B3D-99 has a neck joint ([`HEAD_IN_TORSO`]) |
//! | `patella_*` | `tibia_*` | + (0.055, −0.02, 0): the patella rides on the patellar tendon, i.e. with the shank; its origin at full extension lies about there in the tibia frame ([`PATELLA_IN_TIBIA`], approximate: stage iii's offsets take up the rest) |
//! | `ground` | — | skipped: a marker fixed in the lab says nothing about the pose |
//!
//! Any other body is an error naming the `<Marker>` and its line (or, with
//! [`ImportOptions::skip_unknown_bodies`], a skipped marker in the report). Segment lengths of
//! the OpenSim model and B3D-99 differ; the shared scale and the per-marker offsets of the fit
//! absorb that, as they do for a lab's marker placement.

use std::collections::HashMap;
use std::fmt;
use std::path::Path;

use roxmltree::{Document, Node};

use super::{Marker, MarkerSet, MarkerSetError};
use crate::b3d99::table::{LUMBAR_HEIGHT, LUMBAR_X, NECK_FROM_L5S1};
use crate::b3d99::B3d99;
use crate::text::sanitize;
use crate::xml_guard::LineIndex;

/// B3D-99's thorax origin in OpenSim's torso frame (origin at the lumbar joint = L5/S1).
pub const THORAX_IN_TORSO: [f64; 3] = [
    LUMBAR_X[0] + LUMBAR_X[1] + LUMBAR_X[2] + LUMBAR_X[3] + LUMBAR_X[4],
    LUMBAR_HEIGHT[0] + LUMBAR_HEIGHT[1] + LUMBAR_HEIGHT[2] + LUMBAR_HEIGHT[3] + LUMBAR_HEIGHT[4],
    0.0,
];
/// B3D-99's head origin (the neck joint) in OpenSim's torso frame.
pub const HEAD_IN_TORSO: [f64; 3] = NECK_FROM_L5S1;
/// The patella origin at full knee extension in the tibia frame (right side; z is mirrored
/// for the left, and is 0 anyway).
pub const PATELLA_IN_TIBIA: [f64; 3] = [0.055, -0.02, 0.0];

/// How a marker was brought onto B3D-99.
#[derive(Debug, Clone, PartialEq)]
pub enum Fate {
    /// Same body, location kept.
    Mapped,
    /// Moved onto another body; `offset` (the new body's origin in the old frame, m) was
    /// subtracted from the location.
    ReExpressed {
        /// The subtracted offset.
        offset: [f64; 3],
    },
    /// Not imported.
    Skipped {
        /// Why.
        reason: String,
    },
}

/// One line of the import report.
#[derive(Debug, Clone, PartialEq)]
pub struct ReportEntry {
    /// Marker name.
    pub marker: String,
    /// 1-based line of its `<Marker>` element.
    pub line: u32,
    /// The OpenSim body (or frame path) as written.
    pub opensim_body: String,
    /// The B3D-99 body it landed on (`None` when skipped).
    pub body: Option<String>,
    /// Mapped, re-expressed or skipped.
    pub fate: Fate,
}

/// What an import did with every marker of the file.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ImportReport {
    /// File (or label) the set came from.
    pub file: String,
    /// One entry per `<Marker>`, in file order.
    pub entries: Vec<ReportEntry>,
    /// Further remarks (weights applied, tasks ignored, …).
    pub notes: Vec<String>,
}

impl ImportReport {
    /// Number of markers imported (mapped or re-expressed).
    pub fn imported(&self) -> usize {
        self.entries.iter().filter(|e| !matches!(e.fate, Fate::Skipped { .. })).count()
    }
}

impl fmt::Display for ImportReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "{}: {} of {} markers imported", self.file, self.imported(), self.entries.len())?;
        for e in &self.entries {
            let to = e.body.as_deref().unwrap_or("-");
            match &e.fate {
                Fate::Mapped => {
                    writeln!(f, "  {:<16} {} -> {to}: mapped", sanitize(&e.marker), sanitize(&e.opensim_body))?
                }
                Fate::ReExpressed { offset: o } => writeln!(
                    f,
                    "  {:<16} {} -> {to}: re-expressed (location - [{:.5}, {:.5}, {:.5}] m)",
                    sanitize(&e.marker),
                    sanitize(&e.opensim_body),
                    o[0],
                    o[1],
                    o[2]
                )?,
                Fate::Skipped { reason } => {
                    writeln!(f, "  {:<16} {}: skipped ({reason})", sanitize(&e.marker), sanitize(&e.opensim_body))?
                }
            }
        }
        for n in &self.notes {
            writeln!(f, "  note: {n}")?;
        }
        Ok(())
    }
}

/// Import settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ImportOptions {
    /// Skip (and report) markers on unknown bodies instead of failing.
    pub skip_unknown_bodies: bool,
}

/// An imported marker set with its report.
#[derive(Debug, Clone, PartialEq)]
pub struct Import {
    /// The markers on B3D-99 bodies.
    pub set: MarkerSet,
    /// What happened to each marker of the file.
    pub report: ImportReport,
}

/// Where an OpenSim body lands on B3D-99.
#[derive(Debug, Clone, PartialEq)]
pub enum BodyMapping {
    /// The same body name exists in B3D-99.
    Same(String),
    /// Another B3D-99 body; subtract `offset` from the location.
    Offset {
        /// The B3D-99 body.
        body: String,
        /// That body's origin in the OpenSim body frame (m).
        offset: [f64; 3],
    },
    /// Not a body marker; skip with this reason.
    Skip(&'static str),
    /// No counterpart.
    Unknown,
}

/// Map an OpenSim body name (and the marker's location in it) onto B3D-99 (see the module docs).
pub fn map_body(body: &str, location: [f64; 3]) -> BodyMapping {
    if body == "ground" {
        return BodyMapping::Skip("fixed to ground: a lab-fixed marker carries no pose information");
    }
    if body == "torso" {
        return if location[1] > HEAD_IN_TORSO[1] {
            BodyMapping::Offset { body: "head".into(), offset: HEAD_IN_TORSO }
        } else {
            BodyMapping::Offset { body: "thorax".into(), offset: THORAX_IN_TORSO }
        };
    }
    if let Some(side) = body.strip_prefix("patella_").filter(|s| *s == "r" || *s == "l") {
        // The subtracted offset is the tibia origin in the patella frame.
        let mut offset = PATELLA_IN_TIBIA.map(|v| 0.0 - v);
        if side == "l" {
            offset[2] = -offset[2];
        }
        return BodyMapping::Offset { body: format!("tibia_{side}"), offset };
    }
    if B3d99::get().model.body_id(body).is_some() {
        return BodyMapping::Same(body.to_string());
    }
    BodyMapping::Unknown
}

fn line_of(lines: &LineIndex, node: Node) -> u32 {
    lines.line(node.range().start)
}

fn child<'a, 'i>(node: Node<'a, 'i>, tag: &str) -> Option<Node<'a, 'i>> {
    node.children().find(|c| c.is_element() && c.tag_name().name() == tag)
}

fn child_text<'a>(node: Node<'a, '_>, tag: &str) -> Option<&'a str> {
    child(node, tag).map(|c| c.text().unwrap_or("").trim())
}

/// The body named by a 4.x frame path (`/bodyset/pelvis`, `../bodyset/pelvis`, `/ground`).
fn body_of_frame(path: &str) -> String {
    let mut p = path.trim();
    loop {
        if let Some(rest) = p.strip_prefix("../") {
            p = rest;
        } else if let Some(rest) = p.strip_prefix('/') {
            p = rest;
        } else {
            break;
        }
    }
    p.strip_prefix("bodyset/").unwrap_or(p).to_string()
}

fn parse_bool(t: &str) -> Option<bool> {
    if t.eq_ignore_ascii_case("true") {
        Some(true)
    } else if t.eq_ignore_ascii_case("false") {
        Some(false)
    } else {
        None
    }
}

fn parse_doc<'i>(text: &'i str, file: &str) -> Result<(Document<'i>, LineIndex), MarkerSetError> {
    // Before roxmltree sees it: a document nested thousands deep would overflow its stack.
    crate::xml_guard::check_depth(text, crate::xml_guard::MAX_DEPTH).map_err(|e| MarkerSetError::Xml {
        file: file.into(),
        line: e.line(),
        message: e.to_string(),
    })?;
    let doc = Document::parse(text).map_err(|e| MarkerSetError::Xml {
        file: file.into(),
        line: e.pos().row,
        message: format!("malformed XML: {e}"),
    })?;
    Ok((doc, LineIndex::new(text)))
}

/// Import the marker set of an OpenSim MarkerSet file or `.osim` model (`file` labels messages).
pub fn parse_markerset(text: &str, file: &str, opts: ImportOptions) -> Result<Import, MarkerSetError> {
    let (doc, lines) = parse_doc(text, file)?;
    let xml =
        |node: Node, message: String| MarkerSetError::Xml { file: file.into(), line: line_of(&lines, node), message };
    let set_node = doc
        .descendants()
        .find(|n| n.is_element() && n.tag_name().name() == "MarkerSet")
        .ok_or_else(|| xml(doc.root_element(), "no <MarkerSet> element: not an OpenSim marker set or model".into()))?;
    let mut set = MarkerSet::new();
    let mut report = ImportReport { file: file.into(), ..Default::default() };
    // Name → line of its first <Marker>, skipped ones included.
    let mut seen: HashMap<&str, u32> = HashMap::new();
    for node in set_node.descendants().filter(|n| n.is_element() && n.tag_name().name() == "Marker") {
        let line = line_of(&lines, node);
        let name = node
            .attribute("name")
            .map(str::trim)
            .filter(|s| !s.is_empty())
            .ok_or_else(|| xml(node, "<Marker> without a name attribute".into()))?;
        let what = format!("<Marker name=\"{}\">", sanitize(name));
        let opensim_body = match (child_text(node, "socket_parent_frame"), child_text(node, "body")) {
            (Some(frame), _) => body_of_frame(frame),
            (None, Some(body)) => body.to_string(),
            (None, None) => {
                return Err(xml(
                    node,
                    format!("{what}: neither <socket_parent_frame> (OpenSim 4) nor <body> (OpenSim 3)"),
                ))
            }
        };
        let loc_node = child(node, "location").ok_or_else(|| xml(node, format!("{what}: no <location>")))?;
        let loc_text = loc_node.text().unwrap_or("").trim();
        let values: Vec<f64> = loc_text
            .split_whitespace()
            .map(str::parse)
            .collect::<Result<_, _>>()
            .map_err(|e| xml(loc_node, format!("{what}: <location> `{}`: {e}", sanitize(loc_text))))?;
        let location: [f64; 3] = values
            .as_slice()
            .try_into()
            .ok()
            .filter(|v: &[f64; 3]| v.iter().all(|x| x.is_finite()))
            .ok_or_else(|| {
                xml(loc_node, format!("{what}: <location> needs three finite numbers, found `{}`", sanitize(loc_text)))
            })?;
        if location.iter().any(|v| v.abs() > super::MAX_LOCATION_M) {
            return Err(xml(
                loc_node,
                format!(
                    "{what}: <location> `{}` lies beyond {} m from the body's origin; expected metres",
                    sanitize(loc_text),
                    super::MAX_LOCATION_M
                ),
            ));
        }
        if let Some(first) = seen.insert(name, line) {
            return Err(xml(node, format!("{what}: duplicate marker name (first on line {first})")));
        }
        let entry = |body: Option<String>, fate: Fate| ReportEntry {
            marker: name.into(),
            line,
            opensim_body: opensim_body.clone(),
            body,
            fate,
        };
        let (body, loc, fate) = match map_body(&opensim_body, location) {
            BodyMapping::Same(b) => (b, location, Fate::Mapped),
            BodyMapping::Offset { body, offset } => (
                body,
                [location[0] - offset[0], location[1] - offset[1], location[2] - offset[2]],
                Fate::ReExpressed { offset },
            ),
            BodyMapping::Skip(reason) => {
                report.entries.push(entry(None, Fate::Skipped { reason: reason.into() }));
                continue;
            }
            BodyMapping::Unknown if opts.skip_unknown_bodies => {
                report.entries.push(entry(
                    None,
                    Fate::Skipped { reason: format!("body `{}` has no B3D-99 counterpart", sanitize(&opensim_body)) },
                ));
                continue;
            }
            BodyMapping::Unknown => {
                return Err(MarkerSetError::UnknownBody {
                    file: file.into(),
                    line,
                    marker: name.into(),
                    body: opensim_body,
                });
            }
        };
        let fixed = match child_text(node, "fixed") {
            None => false,
            Some(t) => parse_bool(t)
                .ok_or_else(|| xml(node, format!("{what}: <fixed> must be true or false, found `{}`", sanitize(t))))?,
        };
        let moved = matches!(fate, Fate::ReExpressed { .. }).then(|| opensim_body.clone());
        report.entries.push(entry(Some(body.clone()), fate));
        set.insert(Marker { name: name.into(), body, location: loc, weight: None, fixed, opensim_body: moved });
    }
    if report.entries.is_empty() {
        return Err(xml(set_node, "<MarkerSet> has no <Marker> elements".into()));
    }
    set.validate()?;
    Ok(Import { set, report })
}

/// The text of an XML file and the label its errors name it by.
fn read_text(path: &Path) -> Result<(String, String), MarkerSetError> {
    let file = path.display().to_string();
    match std::fs::read_to_string(path) {
        Ok(text) => Ok((text, file)),
        Err(e) => Err(MarkerSetError::Xml { file, line: 0, message: e.to_string() }),
    }
}

/// Read and import an OpenSim MarkerSet file or `.osim` model.
pub fn read_markerset(path: &Path, opts: ImportOptions) -> Result<Import, MarkerSetError> {
    let (text, file) = read_text(path)?;
    parse_markerset(&text, &file, opts)
}

/// One `<IKMarkerTask>` of an IK setup or task-set file.
#[derive(Debug, Clone, PartialEq)]
pub struct IkMarkerTask {
    /// Marker name.
    pub name: String,
    /// `<apply>` (OpenSim's default: true).
    pub apply: bool,
    /// `<weight>` (OpenSim's default: 0).
    pub weight: f64,
    /// 1-based line of the element.
    pub line: u32,
}

/// The marker tasks of an OpenSim IK setup (`<InverseKinematicsTool>…<IKTaskSet>`) or a
/// standalone `<IKTaskSet>` file; coordinate tasks are counted, not used.
pub fn parse_ik_tasks(text: &str, file: &str) -> Result<(Vec<IkMarkerTask>, usize), MarkerSetError> {
    let (doc, lines) = parse_doc(text, file)?;
    let xml =
        |node: Node, message: String| MarkerSetError::Xml { file: file.into(), line: line_of(&lines, node), message };
    let mut tasks = Vec::new();
    let mut coordinate_tasks = 0;
    for node in doc.descendants().filter(|n| n.is_element()) {
        match node.tag_name().name() {
            "IKCoordinateTask" => coordinate_tasks += 1,
            "IKMarkerTask" => {
                let (name, apply, weight) = task_fields(node, "IKMarkerTask").map_err(|m| xml(node, m))?;
                tasks.push(IkMarkerTask { name: name.into(), apply, weight, line: line_of(&lines, node) });
            }
            _ => {}
        }
    }
    if tasks.is_empty() {
        return Err(xml(doc.root_element(), "no <IKMarkerTask> elements: not an OpenSim IK task file".into()));
    }
    Ok((tasks, coordinate_tasks))
}

/// Set the weights of `set` from IK marker tasks the way OpenSim's IK uses them: a task's
/// weight when it applies, 0 (unused) when it does not or when a marker has no task. Returns
/// one report line per marker whose weight is not the task's plain weight, and per task
/// naming no marker of the set; the set is validated afterwards.
pub fn apply_ik_tasks(set: &mut MarkerSet, tasks: &[IkMarkerTask]) -> Result<Vec<String>, MarkerSetError> {
    let mut notes = Vec::new();
    // Of two tasks for one marker the later wins.
    let by_name: HashMap<&str, &IkMarkerTask> = tasks.iter().map(|t| (t.name.as_str(), t)).collect();
    for t in tasks {
        if set.get(&t.name).is_none() {
            notes.push(format!("task `{}` (line {}): no such marker in the set, ignored", sanitize(&t.name), t.line));
        }
    }
    let mut applied = 0;
    for m in set.markers.iter_mut() {
        match by_name.get(m.name.as_str()).copied() {
            Some(t) if !t.apply => {
                m.weight = Some(0.0);
                notes.push(format!("{}: <apply>false</apply>, not used", sanitize(&m.name)));
            }
            Some(t) => {
                m.weight = Some(t.weight);
                applied += 1;
                if t.weight == 0.0 {
                    notes.push(format!("{}: weight 0, not used", sanitize(&m.name)));
                }
            }
            None => {
                m.weight = Some(0.0);
                notes.push(format!(
                    "{}: no IKMarkerTask, not used (OpenSim IK tracks only markers with a task)",
                    sanitize(&m.name)
                ));
            }
        }
    }
    notes.insert(0, format!("{applied} of {} markers weighted from {} IK marker tasks", set.len(), tasks.len()));
    set.validate()?;
    Ok(notes)
}

/// Where a marker of `set` goes in an OpenSim file: its OpenSim body and the location in that
/// body's frame, inverting [`map_body`] for markers the import re-expressed (torso, patella).
pub fn opensim_location(marker: &Marker) -> (String, [f64; 3]) {
    let Some(body) = &marker.opensim_body else { return (marker.body.clone(), marker.location) };
    let offset = match map_body(body, marker.location) {
        // The torso mapping depends on the height: undo the one the marker's B3D-99 body says.
        BodyMapping::Offset { .. } if body == "torso" && marker.body == "head" => HEAD_IN_TORSO,
        BodyMapping::Offset { .. } if body == "torso" => THORAX_IN_TORSO,
        BodyMapping::Offset { offset, .. } => offset,
        _ => [0.0; 3],
    };
    let l = marker.location;
    (body.clone(), [l[0] + offset[0], l[1] + offset[1], l[2] + offset[2]])
}

fn xml_escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

/// `set` as an OpenSim 4 MarkerSet file (`<socket_parent_frame>/bodyset/…`, `<location>`,
/// `<fixed>`), each marker on its OpenSim body ([`opensim_location`]); [`parse_markerset`] reads
/// it back to the same set. A thorax marker placed above the neck joint's height (y > 0.54146 in
/// the torso frame) would read back onto the head: the import splits the torso there.
pub fn markerset_xml(set: &MarkerSet, name: &str) -> String {
    let mut s = format!(
        "<?xml version=\"1.0\" encoding=\"UTF-8\" ?>\n<OpenSimDocument Version=\"40000\">\n\t<MarkerSet name=\"{}\">\n\t\t<objects>\n",
        xml_escape(name)
    );
    for m in set.markers() {
        let (body, p) = opensim_location(m);
        s += &format!(
            "\t\t\t<Marker name=\"{}\">\n\t\t\t\t<socket_parent_frame>/bodyset/{}</socket_parent_frame>\n\t\t\t\t<location>{:.9} {:.9} {:.9}</location>\n\t\t\t\t<fixed>{}</fixed>\n\t\t\t</Marker>\n",
            xml_escape(&m.name),
            xml_escape(&body),
            p[0],
            p[1],
            p[2],
            m.fixed
        );
    }
    s += "\t\t</objects>\n\t\t<groups />\n\t</MarkerSet>\n</OpenSimDocument>\n";
    s
}

/// What an `IKCoordinateTask` holds its coordinate to (`<value_type>`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CoordinateValue {
    /// `default_value` (OpenSim's default): the coordinate's `<default_value>` in the model.
    Default,
    /// `manual_value`: `<value>`, in the coordinate's internal units (radians or metres).
    Manual(f64),
    /// `from_file`: a coordinate trajectory from a motion file (not supported: ignored with a note).
    FromFile,
}

/// One `<IKCoordinateTask>` of an IK setup.
#[derive(Debug, Clone, PartialEq)]
pub struct IkCoordinateTask {
    /// Coordinate name.
    pub name: String,
    /// `<apply>` (OpenSim's default: true).
    pub apply: bool,
    /// `<weight>` (OpenSim's default: 0), on (q − value)².
    pub weight: f64,
    /// `<value_type>` with `<value>`.
    pub value: CoordinateValue,
    /// 1-based line of the element.
    pub line: u32,
}

/// The tasks of an OpenSim IK setup or task-set file.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct IkSetup {
    /// `<IKMarkerTask>`s.
    pub marker_tasks: Vec<IkMarkerTask>,
    /// `<IKCoordinateTask>`s.
    pub coordinate_tasks: Vec<IkCoordinateTask>,
}

/// The name, `<apply>` (default true) and `<weight>` (default 0) of an IK task element.
fn task_fields<'a>(node: Node<'a, '_>, tag: &str) -> Result<(&'a str, bool, f64), String> {
    let name = node
        .attribute("name")
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .ok_or_else(|| format!("<{tag}> without a name attribute"))?;
    let what = format!("<{tag} name=\"{}\">", sanitize(name));
    let apply = match child_text(node, "apply") {
        None => true,
        Some(t) => {
            parse_bool(t).ok_or_else(|| format!("{what}: <apply> must be true or false, found `{}`", sanitize(t)))?
        }
    };
    Ok((name, apply, weight_of(node, &what)?))
}

fn weight_of(node: Node, what: &str) -> Result<f64, String> {
    match child_text(node, "weight") {
        None => Ok(0.0),
        Some(t) => t
            .parse::<f64>()
            .ok()
            .filter(|w| w.is_finite() && *w >= 0.0)
            .ok_or_else(|| format!("{what}: <weight> must be a finite number ≥ 0, found `{}`", sanitize(t))),
    }
}

/// Marker and coordinate tasks of an OpenSim IK setup or `<IKTaskSet>` file (at least one task
/// of either kind).
pub fn parse_ik_setup(text: &str, file: &str) -> Result<IkSetup, MarkerSetError> {
    let (doc, lines) = parse_doc(text, file)?;
    let xml =
        |node: Node, message: String| MarkerSetError::Xml { file: file.into(), line: line_of(&lines, node), message };
    let coordinate_tasks = doc
        .descendants()
        .filter(|n| n.is_element() && n.tag_name().name() == "IKCoordinateTask")
        .map(|node| {
            let (name, apply, weight) = task_fields(node, "IKCoordinateTask").map_err(|m| xml(node, m))?;
            let what = format!("<IKCoordinateTask name=\"{}\">", sanitize(name));
            let value = match child_text(node, "value_type").unwrap_or("default_value") {
                "default_value" => CoordinateValue::Default,
                "from_file" => CoordinateValue::FromFile,
                "manual_value" => {
                    let t = child_text(node, "value").unwrap_or("0");
                    let v = t.parse::<f64>().ok().filter(|v| v.is_finite()).ok_or_else(|| {
                        xml(node, format!("{what}: <value> must be a finite number, found `{}`", sanitize(t)))
                    })?;
                    CoordinateValue::Manual(v)
                }
                other => {
                    return Err(xml(
                        node,
                        format!(
                            "{what}: <value_type> must be default_value, manual_value or from_file, found `{}`",
                            sanitize(other)
                        ),
                    ))
                }
            };
            Ok(IkCoordinateTask { name: name.into(), apply, weight, value, line: line_of(&lines, node) })
        })
        .collect::<Result<Vec<_>, MarkerSetError>>()?;
    let marker_tasks = match parse_ik_tasks(text, file) {
        Ok((t, _)) => t,
        Err(_) if !coordinate_tasks.is_empty() && !text.contains("<IKMarkerTask") => Vec::new(),
        Err(e) => return Err(e),
    };
    Ok(IkSetup { marker_tasks, coordinate_tasks })
}

/// Read an OpenSim IK setup or task-set file with its coordinate tasks.
pub fn read_ik_setup(path: &Path) -> Result<IkSetup, MarkerSetError> {
    let (text, file) = read_text(path)?;
    parse_ik_setup(&text, &file)
}

/// One `<Coordinate>` of an `.osim` model.
#[derive(Debug, Clone, PartialEq)]
pub struct OsimCoordinate {
    /// Coordinate name.
    pub name: String,
    /// `<default_value>` (OpenSim's default: 0), internal units (radians or metres).
    pub default_value: f64,
    /// `<locked>` (OpenSim's default: false).
    pub locked: bool,
    /// 1-based line of the element.
    pub line: u32,
}

/// The coordinates of an `.osim` model (3.x `<CoordinateSet>` or 4.x `<coordinates>`, found
/// wherever a `<Coordinate name=…>` is); a file without any (a standalone marker set) gives none.
pub fn parse_coordinates(text: &str, file: &str) -> Result<Vec<OsimCoordinate>, MarkerSetError> {
    let (doc, lines) = parse_doc(text, file)?;
    let xml =
        |node: Node, message: String| MarkerSetError::Xml { file: file.into(), line: line_of(&lines, node), message };
    doc.descendants()
        .filter(|n| n.is_element() && n.tag_name().name() == "Coordinate" && n.attribute("name").is_some())
        .map(|node| {
            let name = node.attribute("name").unwrap_or("").trim();
            let what = format!("<Coordinate name=\"{}\">", sanitize(name));
            let default_value = match child_text(node, "default_value") {
                None => 0.0,
                Some(t) => t.parse::<f64>().ok().filter(|v| v.is_finite()).ok_or_else(|| {
                    xml(node, format!("{what}: <default_value> must be a finite number, found `{}`", sanitize(t)))
                })?,
            };
            let locked = match child_text(node, "locked") {
                None => false,
                Some(t) => parse_bool(t).ok_or_else(|| {
                    xml(node, format!("{what}: <locked> must be true or false, found `{}`", sanitize(t)))
                })?,
            };
            Ok(OsimCoordinate { name: name.into(), default_value, locked, line: line_of(&lines, node) })
        })
        .collect()
}

/// Read the coordinates of an `.osim` model.
pub fn read_coordinates(path: &Path) -> Result<Vec<OsimCoordinate>, MarkerSetError> {
    let (text, file) = read_text(path)?;
    parse_coordinates(&text, &file)
}
