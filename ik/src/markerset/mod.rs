//! Marker sets: a lab's named markers, each fixed to a B3D-99 body at a location in that
//! body's frame (metres, OpenSim-style axes: +X anterior, +Y up, +Z to the subject's right, the
//! same on both sides), with an optional IK weight.
//!
//! The built-in set ([`MarkerSet::movi`]) is B3D-99's own 102 sites (BML-MoVi 87 + 10
//! fingertips + 5 face). A lab set can replace it or be merged into it ([`MarkerSet::insert`],
//! [`MarkerSet::merge`]: a marker of the same name is replaced). [`MarkerSet::ik_model`] turns
//! a set into the [`IkModel`] that FK, the Jacobians and LM use: each marker becomes a site of
//! a copy of B3D-99 (appended after the model's own sites; a marker identical in name, body and
//! location to a B3D-99 site reuses that site), so its body-frame offset is refined in stage
//! iii under the offset prior like any B3D-99 marker.
//!
//! [`aliases`] lists the lab spellings of the built-in markers (`R.ASIS`, `RASI` → `rasis`).
//! [`opensim`] imports OpenSim MarkerSet files, the `<MarkerSet>` of `.osim` models and IK task
//! weight files.

pub mod aliases;
pub mod opensim;

use std::collections::{HashMap, HashSet};

use crate::b3d99::B3d99;
use crate::lm::IkModel;
use crate::mjcf::Site;
use crate::text::sanitize;

/// Locations closer than this (m) to a B3D-99 site of the same name and body reuse the site.
const SAME_SITE: f64 = 1e-9;

/// The farthest a marker may sit from its body's origin (m): a skin marker is centimetres
/// from its segment, so anything beyond this is a unit mistake or a corrupt file, and a
/// finite 1e300 would overflow the solver's squared distances.
pub const MAX_LOCATION_M: f64 = 10.0;

/// Errors of marker sets and their import.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MarkerSetError {
    /// The XML is malformed or lacks a required element.
    #[error("{file}:{line}: {}", crate::text::escape_controls(message))]
    Xml {
        /// File (or label) the text came from.
        file: String,
        /// 1-based line of the offending element (0 when unknown).
        line: u32,
        /// What is wrong, naming the element.
        message: String,
    },
    /// A marker is attached to a body that is neither a B3D-99 body nor a mapped OpenSim body.
    #[error(
        "{file}:{line}: <Marker name=\"{}\">: body `{}` is neither a B3D-99 body nor an OpenSim gait-model body \
         (known: pelvis, femur_*, patella_*, tibia_*, talus_*, calcn_*, toes_*, torso, humerus_*, ulna_*, radius_*, hand_*, ground)",
        sanitize(marker),
        sanitize(body)
    )]
    UnknownBody {
        /// File (or label) the marker came from.
        file: String,
        /// 1-based line of the `<Marker>` element.
        line: u32,
        /// Marker name.
        marker: String,
        /// The body as written.
        body: String,
    },
    /// A marker of a set is attached to a body B3D-99 does not have.
    #[error("marker `{}`: `{}` is not a B3D-99 body", sanitize(marker), sanitize(body))]
    NotB3d99Body {
        /// Marker name.
        marker: String,
        /// The body as given.
        body: String,
    },
    /// A marker's location has a non-finite coordinate, or one beyond [`MAX_LOCATION_M`].
    #[error(
        "marker `{}`: location {location:?} is not finite or lies beyond {MAX_LOCATION_M} m from its body's origin",
        sanitize(marker)
    )]
    BadLocation {
        /// Marker name.
        marker: String,
        /// The location as given.
        location: [f64; 3],
    },
    /// A marker's weight is negative or not finite.
    #[error("marker `{}`: weight {weight} must be finite and ≥ 0", sanitize(marker))]
    BadWeight {
        /// Marker name.
        marker: String,
        /// The weight as given.
        weight: f64,
    },
    /// No marker with a positive weight.
    #[error("the marker set has no marker with a positive weight: nothing to fit")]
    Empty,
    /// Every weighted marker lies on one body, so the joints are unobservable.
    #[error(
        "all {count} weighted markers lie on `{}`: markers on one rigid body fix only that body's pose, so every joint \
         angle would be unobservable; add markers on at least one other segment",
        sanitize(body)
    )]
    OneBody {
        /// The one body.
        body: String,
        /// How many weighted markers it carries.
        count: usize,
    },
}

/// One marker of a set.
#[derive(Debug, Clone, PartialEq)]
pub struct Marker {
    /// Name, matched against the marker file's column names.
    pub name: String,
    /// The B3D-99 body it is fixed to.
    pub body: String,
    /// Location in the body's frame (m).
    pub location: [f64; 3],
    /// IK weight on the squared distance (`None` = 1).
    pub weight: Option<f64>,
    /// On a bony landmark: a static-trial placement keeps its location (OpenSim's
    /// `<fixed>true</fixed>`; see [`crate::fit::placement`]); other markers are placed.
    pub fixed: bool,
    /// The OpenSim body the marker was imported from when the import moved it onto another
    /// B3D-99 body (`torso`, `patella_*`; [`opensim::map_body`]), so a written marker set
    /// ([`opensim::markerset_xml`]) puts it back there; `None` = its B3D-99 body.
    pub opensim_body: Option<String>,
}

impl Marker {
    /// The weight the solver uses (1 unless set).
    pub fn effective_weight(&self) -> f64 {
        self.weight.unwrap_or(1.0)
    }
}

/// A named, ordered set of markers on B3D-99 bodies; names are unique.
///
/// Lookups by name go through a hash index, so building, merging and querying a set of n
/// markers costs O(n), not O(n²) (a lab file with tens of thousands of names stays instant).
#[derive(Debug, Clone, Default)]
pub struct MarkerSet {
    markers: Vec<Marker>,
    /// Position of each name in `markers`.
    index: HashMap<String, usize>,
}

/// Two sets are equal when their markers are, in order (the index follows from them).
impl PartialEq for MarkerSet {
    fn eq(&self, other: &Self) -> bool {
        self.markers == other.markers
    }
}

impl MarkerSet {
    /// An empty set.
    pub fn new() -> Self {
        Self::default()
    }

    /// The built-in set: B3D-99's 102 marker sites (87 MoVi, 10 fingertips, 5 face), in
    /// B3D-99's marker order.
    pub fn movi() -> Self {
        let b = B3d99::get();
        let markers = b
            .marker_names
            .iter()
            .zip(&b.marker_sites)
            .map(|(name, &s)| {
                let site = &b.model.sites[s];
                let body = b.model.bodies[site.body].name.clone().unwrap_or_default();
                Marker { name: name.clone(), body, location: site.pos, weight: None, fixed: false, opensim_body: None }
            })
            .collect();
        MarkerSet::from_markers(markers)
    }

    /// A set of `markers` in this order; of two markers with the same name the later one
    /// wins, in the place of the first (as [`MarkerSet::insert`] does).
    pub fn from_markers(markers: Vec<Marker>) -> Self {
        let mut set = MarkerSet::new();
        for m in markers {
            set.insert(m);
        }
        set
    }

    /// Where the marker named `name` is; a hit is checked against the marker itself, in case
    /// a caller renamed one through [`MarkerSet::get_mut`].
    fn position(&self, name: &str) -> Option<usize> {
        self.index.get(name).copied().filter(|&i| self.markers.get(i).is_some_and(|m| m.name == name))
    }

    /// The markers in set order.
    pub fn markers(&self) -> &[Marker] {
        &self.markers
    }

    /// Marker names in set order.
    pub fn names(&self) -> Vec<String> {
        self.markers.iter().map(|m| m.name.clone()).collect()
    }

    /// Solver weights in set order.
    pub fn weights(&self) -> Vec<f64> {
        self.markers.iter().map(Marker::effective_weight).collect()
    }

    /// Number of markers.
    pub fn len(&self) -> usize {
        self.markers.len()
    }

    /// Whether the set has no markers.
    pub fn is_empty(&self) -> bool {
        self.markers.is_empty()
    }

    /// The marker named `name`.
    pub fn get(&self, name: &str) -> Option<&Marker> {
        self.position(name).map(|i| &self.markers[i])
    }

    /// Mutable access to the marker named `name` (its name is the set's key: change the
    /// location, body or weight through it, and rename by [`MarkerSet::remove`] and
    /// [`MarkerSet::insert`]).
    pub fn get_mut(&mut self, name: &str) -> Option<&mut Marker> {
        self.position(name).map(|i| &mut self.markers[i])
    }

    /// Add `marker`, or replace the marker of the same name in place (keeping its position in
    /// the order); returns the replaced marker.
    pub fn insert(&mut self, marker: Marker) -> Option<Marker> {
        match self.position(&marker.name) {
            Some(i) => Some(std::mem::replace(&mut self.markers[i], marker)),
            None => {
                self.index.insert(marker.name.clone(), self.markers.len());
                self.markers.push(marker);
                None
            }
        }
    }

    /// Insert every marker of `other` (add or replace by name); returns the replaced names.
    pub fn merge(&mut self, other: &MarkerSet) -> Vec<String> {
        other.markers.iter().filter_map(|m| self.insert(m.clone()).map(|old| old.name)).collect()
    }

    /// Remove the marker named `name`.
    pub fn remove(&mut self, name: &str) -> Option<Marker> {
        let i = self.position(name)?;
        let m = self.markers.remove(i);
        self.index = self.markers.iter().enumerate().map(|(k, m)| (m.name.clone(), k)).collect();
        Some(m)
    }

    /// Check bodies, locations and weights, and refuse a set the pose cannot be recovered from
    /// (no weighted marker, or all weighted markers on one body).
    pub fn validate(&self) -> Result<(), MarkerSetError> {
        let b = B3d99::get();
        for m in &self.markers {
            if b.model.body_id(&m.body).is_none() {
                return Err(MarkerSetError::NotB3d99Body { marker: m.name.clone(), body: m.body.clone() });
            }
            if m.location.iter().any(|v| !v.is_finite() || v.abs() > MAX_LOCATION_M) {
                return Err(MarkerSetError::BadLocation { marker: m.name.clone(), location: m.location });
            }
            if let Some(w) = m.weight {
                if !w.is_finite() || w < 0.0 {
                    return Err(MarkerSetError::BadWeight { marker: m.name.clone(), weight: w });
                }
            }
        }
        let weighted: Vec<&Marker> = self.markers.iter().filter(|m| m.effective_weight() > 0.0).collect();
        let Some(first) = weighted.first() else { return Err(MarkerSetError::Empty) };
        if weighted.iter().all(|m| m.body == first.body) {
            return Err(MarkerSetError::OneBody { body: first.body.clone(), count: weighted.len() });
        }
        Ok(())
    }

    /// The IK model of this set: a copy of B3D-99 whose markers are this set's, in set order
    /// (validated first, see [`MarkerSet::validate`]).
    pub fn ik_model(&self) -> Result<IkModel, MarkerSetError> {
        self.validate()?;
        let b = B3d99::get();
        let mut ik = IkModel::b3d99();
        let mut sites = Vec::with_capacity(self.markers.len());
        // Every site name so far, kept up to date as markers add sites (a linear lookup per
        // marker made large sets quadratic).
        let mut site_names: HashSet<String> = ik.model.sites.iter().filter_map(|s| s.name.clone()).collect();
        for m in &self.markers {
            let body = b
                .model
                .body_id(&m.body)
                .ok_or_else(|| MarkerSetError::NotB3d99Body { marker: m.name.clone(), body: m.body.clone() })?;
            let reuse = b.marker(&m.name).map(|k| b.marker_sites[k]).filter(|&s| {
                let site = &b.model.sites[s];
                site.body == body && (0..3).all(|i| (site.pos[i] - m.location[i]).abs() < SAME_SITE)
            });
            let site = match reuse {
                Some(s) => s,
                None => {
                    // A name already used by a site would make `site_id` lookups ambiguous.
                    let taken = site_names.contains(&m.name);
                    let name = if taken { format!("markerset:{}", m.name) } else { m.name.clone() };
                    site_names.insert(name.clone());
                    ik.model.sites.push(Site { name: Some(name), body, pos: m.location, quat: [1.0, 0.0, 0.0, 0.0] });
                    ik.model.sites.len() - 1
                }
            };
            sites.push(site);
        }
        ik.marker_sites = sites;
        Ok(ik)
    }
}
