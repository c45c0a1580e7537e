//! Static-trial marker placement (`fit --static`, `--static-frames`): the subject's scales and
//! marker offsets are fitted on a standing trial first, then frozen for the dynamic trial (no
//! shared-scale refit), as OpenSim users scale and place markers before IK.
//!
//! The fit is the shared-subject E/M of [`crate::lm::shared`] on a few static frames, with:
//! - a per-marker offset prior ([`shared::fit_shared_weighted`]): a marker the set marks
//!   `fixed` (OpenSim's `<fixed>true</fixed>`: a bony landmark) keeps its location
//!   ([`Placement::w_fixed`], strong), every other one is placed ([`Placement::w_placed`],
//!   weak), so the scales come from the landmarks and the skin markers' offsets from the rest;
//! - a pose prior toward neutral for the standing pose: every free hinge held at its neutral
//!   value with [`Placement::w_neutral`] (`IkModel::prior`, `hold`). A placed marker cannot
//!   tell its own offset from a rotation of its segment, so the directions only placed markers
//!   see (a thigh's axial rotation with one thigh wand, the split between lumbar levels) would
//!   be free; standing close to the anatomical pose is what a static trial asks of the subject.
//!   Data-determined directions barely feel it (1° costs 3·10⁻⁶ against a marker's 1 mm of
//!   10⁻⁶ m², per frame);
//! - the first pose pass weighting placed markers 10⁻³ × their weight: with generic locations
//!   they would pull the pose by their unknown offsets, so the pose comes from the landmarks,
//!   then the offsets, then both alternate.
//!
//! A set with no fixed marker (the built-in MoVi set, or OpenSim's own generic sets, which carry
//! no `<fixed>`) is placed as OpenSim's marker placer does: the scales and the standing pose come
//! from every marker at its generic location (the usual offset prior, `Config::w_offset`), then
//! every marker moves to where the static frames saw it in its body frame, with the poses and
//! scales frozen ([`place_all`], closed form under the weak [`Placement::w_placed`] prior). A
//! note says which of the two was done.
//!
//! Outputs: [`PlacementFit`] on the [`FitResult`] (the JSON's `placement`, [`json`]) and an
//! OpenSim 4 marker set with the placed locations ([`write_markerset`], `<stem>_markers.xml`)
//! that `--markerset` reads back. A placed location is in the B3D-99 body frame at unit scale
//! (`location + offset / body scale`), so the same fit scales it back onto the subject.

use std::path::PathBuf;

use super::{root, FitError, FitResult};
use crate::lm::{self, shared, Config, IkModel, Solution, State, Targets};
use crate::markers::MarkerTrajectory;
use crate::markerset::{opensim, MarkerSet};
use crate::mjcf::JointType;

/// Where the static trial comes from.
#[derive(Debug, Clone, PartialEq)]
pub enum StaticTrial {
    /// A separate marker file (`--static FILE`), its columns matched to the set by name.
    Trajectory(MarkerTrajectory),
    /// Frames `start..end` of the fitted trial itself (`--static-frames`).
    Frames(std::ops::Range<usize>),
}

/// Settings of the static-trial placement (see the module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct Placement {
    /// The standing trial.
    pub trial: StaticTrial,
    /// At most this many of its frames are used (evenly spaced).
    pub frames: usize,
    /// E/M rounds.
    pub rounds: usize,
    /// Offset prior of fixed markers (on o², metres).
    pub w_fixed: f64,
    /// Offset prior of placed markers (on o², metres).
    pub w_placed: f64,
    /// Prior holding each free hinge at neutral during the static fit (on rad²).
    pub w_neutral: f64,
}

impl Placement {
    /// The defaults for `trial`: 10 frames, 10 rounds, fixed 10⁴, placed 10⁻³, neutral 10⁻².
    pub fn new(trial: StaticTrial) -> Self {
        Placement { trial, frames: 10, rounds: 10, w_fixed: 1e4, w_placed: 1e-3, w_neutral: 1e-2 }
    }
}

/// One marker's placement.
#[derive(Debug, Clone, PartialEq)]
pub struct PlacedMarker {
    /// Marker name.
    pub name: String,
    /// Its B3D-99 body.
    pub body: String,
    /// Whether the set marks it fixed (kept in place).
    pub fixed: bool,
    /// The set's location (body frame, unit scale, m).
    pub generic: [f64; 3],
    /// The placed location (body frame, unit scale, m): `generic + offset / body scale`.
    pub placed: [f64; 3],
    /// The fitted offset on the scaled subject (body frame, m).
    pub offset: [f64; 3],
    /// How far the marker moved on the subject (mm, `|offset|`).
    pub moved_mm: f64,
}

/// What the static trial gave.
#[derive(Debug, Clone, PartialEq)]
pub struct PlacementFit {
    /// The scales and offsets the dynamic trial uses, frozen.
    pub shared: shared::Shared,
    /// Per marker of the set, in set order.
    pub markers: Vec<PlacedMarker>,
    /// The set with the placed locations (written as `<stem>_markers.xml`).
    pub set: MarkerSet,
    /// Static frames used.
    pub frames: Vec<usize>,
    /// Marker RMS of each used static frame after the placement (m).
    pub rms: Vec<f64>,
    /// What a lab should know about the placement.
    pub notes: Vec<String>,
}

fn targets_of(set: &MarkerSet, traj: &MarkerTrajectory, range: std::ops::Range<usize>) -> Vec<Targets> {
    let map = crate::markers::names::map_names(&traj.names, &set.names());
    let w = set.weights();
    range.map(|f| super::targets(&map, traj, f, &w)).collect()
}

/// Fit the subject's scales and marker offsets on the static trial of `p` (`dynamic_all`: the
/// targets of the fitted trial, for [`StaticTrial::Frames`]) with the f64 CPU solver (a static
/// fit is a few frames, and its model carries the neutral prior a batched solver need not know).
pub fn fit_static(
    ik: &IkModel,
    set: &MarkerSet,
    cold: &Config,
    p: &Placement,
    dynamic_all: &[Targets],
) -> Result<PlacementFit, FitError> {
    let all: Vec<Targets> = match &p.trial {
        StaticTrial::Trajectory(t) => {
            if t.is_empty() {
                return Err(FitError::Placement("the static trial has no frames".into()));
            }
            targets_of(set, t, 0..t.len())
        }
        StaticTrial::Frames(r) => {
            if r.start >= r.end || r.end > dynamic_all.len() {
                return Err(FitError::Placement(format!(
                    "static frames {}..{}: the trial has frames 0..{}",
                    r.start,
                    r.end,
                    dynamic_all.len()
                )));
            }
            dynamic_all[r.clone()].to_vec()
        }
    };
    let offset_of = match &p.trial {
        StaticTrial::Frames(r) => r.start,
        StaticTrial::Trajectory(_) => 0,
    };
    let used = |t: &Targets| t.weights.iter().zip(&t.positions).filter(|(w, x)| **w > 0.0 && x[0].is_finite()).count();
    if all.iter().all(|t| used(t) == 0) {
        return Err(FitError::Placement("no marker of the static trial matches a name of the marker set".into()));
    }
    let n = all.len();
    let k = p.frames.clamp(1, n);
    let picks: Vec<usize> = (0..k).map(|i| i * n / k).collect();
    let frames: Vec<&Targets> = picks.iter().map(|&f| &all[f]).collect();
    let mut notes = Vec::new();

    // The standing-pose prior: every free hinge held at its neutral value.
    let mut ik_s = ik.clone();
    let m = &ik.model;
    for j in m.joints.iter().filter(|j| j.kind == JointType::Hinge) {
        if !ik.locked_dofs.contains(&j.dof_adr) {
            ik_s.prior
                .hold(m, j.dof_adr, m.qpos0[j.qpos_adr], p.w_neutral)
                .map_err(|e| FitError::Placement(e.to_string()))?;
        }
    }
    let any_fixed = set.markers().iter().any(|mk| mk.fixed);
    let w_off: Vec<f64> = set
        .markers()
        .iter()
        .map(|mk| match (any_fixed, mk.fixed) {
            (false, _) => cold.w_offset,
            (true, true) => p.w_fixed,
            (true, false) => p.w_placed,
        })
        .collect();
    if !any_fixed {
        notes.push(
            "static trial: no marker of the set is fixed (OpenSim <fixed>true</fixed>): as OpenSim's marker placer \
             does, the scales and the standing pose come from every marker at its generic location, then every marker \
             is moved to where the static trial saw it"
                .to_string(),
        );
    }
    let cold_pose = shared::pose_only(cold);
    let warm_pose = shared::pose_only(&Config::warm());
    let ns = ik.model.sites.len();
    let mut sh =
        shared::Shared { delta: vec![0.0; ik.scale.ngroups()], offsets: vec![0.0; 3 * ns], cost: f64::INFINITY };
    let mut poses: Vec<State> = Vec::new();
    let mut sols: Vec<Solution> = Vec::new();
    for round in 0..=p.rounds {
        sols = frames
            .iter()
            .enumerate()
            .map(|(i, t)| {
                let mut t = Targets::clone(t);
                let start = if round == 0 {
                    if any_fixed {
                        for (w, mk) in t.weights.iter_mut().zip(set.markers()) {
                            if !mk.fixed {
                                *w *= 1e-3;
                            }
                        }
                    }
                    root::initialise(&ik_s, &t)
                } else {
                    poses[i].clone()
                };
                let start = State { delta: sh.delta.clone(), offsets: sh.offsets.clone(), ..start };
                lm::solve(&ik_s, if round == 0 { &cold_pose } else { &warm_pose }, &t, &start)
            })
            .collect::<Result<_, _>>()?;
        poses = sols.iter().map(|s| s.state.clone()).collect();
        if round == p.rounds {
            break;
        }
        let fixed: Vec<(&[f64], &Targets)> = poses.iter().zip(&frames).map(|(s, t)| (s.qpos.as_slice(), *t)).collect();
        sh = shared::fit_shared_weighted(&ik_s, cold, &fixed, &sh, 50, Some(&w_off))?;
    }

    if !any_fixed {
        place_all(ik, &frames, &sols, &mut sh, p.w_placed)?;
        // The standing poses once more with the markers where they now are (the report's RMS).
        sols = frames
            .iter()
            .zip(&poses)
            .map(|(t, st)| {
                let start = State { delta: sh.delta.clone(), offsets: sh.offsets.clone(), ..st.clone() };
                lm::solve(&ik_s, &warm_pose, t, &start)
            })
            .collect::<Result<_, _>>()?;
    }
    let scales = ik.scale.body_scales(&sh.delta).map_err(|e| FitError::Placement(e.to_string()))?;
    let mut placed_set = set.clone();
    let mut markers = Vec::with_capacity(set.len());
    for (mk, &site) in set.markers().iter().zip(&ik.marker_sites) {
        let o = [sh.offsets[3 * site], sh.offsets[3 * site + 1], sh.offsets[3 * site + 2]];
        let s = scales[ik.model.sites[site].body];
        let placed = [0, 1, 2].map(|i| mk.location[i] + o[i] / s);
        if let Some(pm) = placed_set.get_mut(&mk.name) {
            pm.location = placed;
        }
        markers.push(PlacedMarker {
            name: mk.name.clone(),
            body: mk.body.clone(),
            fixed: mk.fixed,
            generic: mk.location,
            placed,
            offset: o,
            moved_mm: 1e3 * (o[0] * o[0] + o[1] * o[1] + o[2] * o[2]).sqrt(),
        });
    }
    let rms: Vec<f64> = sols.iter().map(|s| s.rms).collect();
    let mut sorted: Vec<f64> = rms.iter().copied().filter(|v| v.is_finite()).collect();
    sorted.sort_by(f64::total_cmp);
    let moved: Vec<f64> = markers.iter().filter(|mk| !mk.fixed).map(|mk| mk.moved_mm).collect();
    notes.push(format!(
        "static trial: scales and offsets from {k} frame(s), frozen for the trial; static marker RMS median {:.1} mm; \
         {} marker(s) placed (moved median {:.1} mm, max {:.1} mm), {} fixed; free hinges held at neutral (weight {}) \
         for the standing pose",
        1e3 * sorted.get(sorted.len() / 2).copied().unwrap_or(f64::NAN),
        moved.len(),
        median(&moved),
        moved.iter().copied().fold(0.0, f64::max),
        markers.len() - moved.len(),
        p.w_neutral
    ));
    Ok(PlacementFit {
        shared: sh,
        markers,
        set: placed_set,
        frames: picks.iter().map(|&f| f + offset_of).collect(),
        rms,
        notes,
    })
}

/// OpenSim's marker placement with the poses `sols` and the scales of `sh` frozen: each
/// marker's body-frame offset minimises its squared distance to its targets over the static
/// frames plus `w_placed`·|o|², in closed form (`∂x/∂o` is the body rotation R, so
/// `o = Σ w (Rᵀ r + o_now) / (Σ w + w_placed)` with `r` the residual at the current offset).
fn place_all(
    ik: &IkModel,
    frames: &[&Targets],
    sols: &[Solution],
    sh: &mut shared::Shared,
    w_placed: f64,
) -> Result<(), FitError> {
    let m = &ik.model;
    let scales = ik.scale.body_scales(&sh.delta).map_err(|e| FitError::Placement(e.to_string()))?;
    let ns = m.sites.len();
    let mut acc = vec![[0.0f64; 3]; ns];
    let mut wsum = vec![0.0f64; ns];
    for (t, sol) in frames.iter().zip(sols) {
        let params = crate::fk::Params { scales: Some(&scales), offsets: Some(&sh.offsets) };
        let out = crate::fk::forward(m, &sol.state.qpos, &params).map_err(|e| FitError::Placement(e.to_string()))?;
        for (k, &site) in ik.marker_sites.iter().enumerate() {
            let w = t.weights[k];
            if !(w > 0.0 && t.positions[k].iter().all(|v| v.is_finite())) {
                continue;
            }
            let (_, rot) = crate::fk::site_param_jacobian(m, &out, site);
            let x = out.site_xpos[site];
            let r = [t.positions[k][0] - x[0], t.positions[k][1] - x[1], t.positions[k][2] - x[2]];
            for j in 0..3 {
                acc[site][j] += w * (rot[j] * r[0] + rot[3 + j] * r[1] + rot[6 + j] * r[2] + sh.offsets[3 * site + j]);
            }
            wsum[site] += w;
        }
    }
    for (site, (a, w)) in acc.iter().zip(&wsum).enumerate().filter(|(_, (_, w))| **w > 0.0) {
        for (o, v) in sh.offsets[3 * site..3 * site + 3].iter_mut().zip(a) {
            *o = v / (w + w_placed);
        }
    }
    Ok(())
}

fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    s.get(s.len() / 2).copied().unwrap_or(f64::NAN)
}

/// The JSON `placement` block of a fit (`null` without a static trial).
pub fn json(fit: &FitResult) -> serde_json::Value {
    let Some(p) = &fit.placement else { return serde_json::Value::Null };
    let markers: Vec<serde_json::Value> = p
        .markers
        .iter()
        .map(|mk| {
            serde_json::json!({
                "name": mk.name,
                "body": mk.body,
                "fixed": mk.fixed,
                "generic_location_m": mk.generic,
                "placed_location_m": mk.placed,
                "offset_m": mk.offset,
                "moved_mm": mk.moved_mm,
            })
        })
        .collect();
    serde_json::json!({
        "static_frames": p.frames,
        "static_rms_m": p.rms.iter().map(|v| v.is_finite().then_some(*v)).collect::<Vec<_>>(),
        "delta": p.shared.delta,
        "markers": markers,
    })
}

/// Stage the placed marker set as `<stem>_markers.xml` (OpenSim 4 MarkerSet) in a run's output
/// set; `None` without a static trial.
pub fn stage_markerset(
    fit: &FitResult,
    set: &mut crate::io::OutputSet,
    stem: &str,
) -> Result<Option<PathBuf>, FitError> {
    let Some(p) = &fit.placement else { return Ok(None) };
    let text = opensim::markerset_xml(&p.set, &format!("{stem}_placed"));
    Ok(Some(set.add(&format!("{stem}_markers.xml"), text.as_bytes())?))
}
