//! Which coordinates a marker set determines (docs/fit.md#undetermined-coordinates), decided
//! before the fit from the marker Jacobian, and what the fit does with the others: coupled
//! lumbar levels, weak coordinates pulled toward neutral by a prior, undetermined ones held at
//! neutral. A coordinate nothing observes would otherwise wander to wherever noise and model
//! mismatch push it, typically onto a joint limit.
//!
//! The test is the marginal standard deviation of each DOF under the linearised marker model
//! at the neutral pose: with `A = JᵀWJ + C` (the marker Jacobian of the markers the trial sees,
//! their weights, plus the model's coordinate prior `C`), `σ_d = σ_m · √[A⁻¹]_dd` for a marker
//! noise `σ_m`. A DOF is *determined* when `σ_d ≤` [`WEAK_DEG`], *weak* up to [`HELD_DEG`],
//! *undetermined* beyond. Coupled groups are tested as one coordinate (their ratio direction).

use crate::fk;
use crate::lm::{IkModel, PriorError};
use crate::mjcf::JointType;

/// Marker noise the test assumes (m): a lab's soft-tissue and placement error.
pub const MARKER_SIGMA: f64 = 0.01;
/// Above this marginal σ (degrees, or cm for slides) a coordinate is weak: it gets a prior.
pub const WEAK_DEG: f64 = 10.0;
/// Above this it is undetermined and held at neutral.
pub const HELD_DEG: f64 = 30.0;
/// The prior's σ on a weak coordinate (degrees): its weight is `(σ_m / σ_prior)²`.
pub const PRIOR_DEG: f64 = 20.0;
/// Weight of a coupling (cost per rad² of a level's departure from its share).
pub const COUPLING_WEIGHT: f64 = 10.0;
/// Markers seen in fewer than this fraction of the frames do not count as observing.
pub const MIN_PRESENCE: f64 = 0.5;

/// What the fit does with one DOF.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Treatment {
    /// The markers determine it: fitted freely.
    Fitted,
    /// Weakly determined: fitted with a prior toward neutral.
    Prior,
    /// Fitted as a share of its coupled group's rotation (the group's sum is determined).
    Coupled,
    /// Coupled, and the group's sum is weak: prior toward neutral too.
    CoupledPrior,
    /// Nothing determines it: held at neutral (locked for this fit).
    Held,
    /// Locked by the model or the lab's setup.
    Locked,
}

impl Treatment {
    /// Whether the markers (and the coordinate tasks) determined the coordinate's value.
    pub fn determined(self) -> bool {
        matches!(self, Treatment::Fitted | Treatment::Coupled)
    }
}

/// One DOF's verdict.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Coordinate {
    /// Name: the joint's for a hinge or slide, `<ball>.x/.y/.z` for a ball's body-frame axes.
    pub name: String,
    /// The DOF index.
    pub dof: usize,
    /// Marginal σ before any treatment (degrees; cm for slides); `None` if unbounded.
    pub sigma: Option<f64>,
    /// What the fit does with it.
    pub treatment: Treatment,
}

/// The verdicts of every non-root DOF, in DOF order.
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize)]
pub struct Observability {
    /// One per non-root DOF.
    pub coordinates: Vec<Coordinate>,
}

impl Observability {
    /// Names of the coordinates with `treatment`.
    pub fn named(&self, treatment: Treatment) -> Vec<&str> {
        self.coordinates.iter().filter(|c| c.treatment == treatment).map(|c| c.name.as_str()).collect()
    }

    /// The verdict of the DOF named `name`.
    pub fn get(&self, name: &str) -> Option<&Coordinate> {
        self.coordinates.iter().find(|c| c.name == name)
    }

    /// Whether the output column `column` (an OpenSim gait-model name, a clinical angle name or
    /// a B3D-99 coordinate, with its `_r`/`_l` suffix) shows only coordinates held at neutral:
    /// nothing the markers saw.
    pub fn column_held(&self, column: &str) -> bool {
        let held = |n: &str| self.get(n).is_some_and(|c| c.treatment == Treatment::Held);
        let (base, side) = match column.rsplit_once('_') {
            Some((b, s)) if s == "r" || s == "l" => (b, Some(s)),
            _ => (column, None),
        };
        let ball = |j: &str| side.is_some_and(|s| ["x", "y", "z"].iter().all(|a| held(&format!("{j}_{s}.{a}"))));
        let alias = |b: &str| side.map(|s| format!("{b}_{s}")).unwrap_or_else(|| b.to_string());
        match base {
            "hip_flexion" | "hip_adduction" | "hip_rotation" => ball("hip"),
            "arm_flex"
            | "arm_add"
            | "arm_rot"
            | "shoulder_elevation"
            | "shoulder_elevation_plane"
            | "shoulder_rotation" => ball("shoulder"),
            "knee_flexion" => held(&alias("knee_angle")),
            "ankle_dorsiflexion" => held(&alias("ankle_angle")),
            "subtalar_inversion" => held(&alias("subtalar_angle")),
            "elbow_flexion" => held(&alias("elbow_flex")),
            "wrist_flexion" => held(&alias("wrist_flex")),
            "wrist_deviation" => held(&alias("wrist_dev")),
            _ => match column.strip_prefix("lumbar_") {
                Some(kind) => crate::b3d99::table::LUMBAR_LEVELS.iter().all(|l| held(&format!("{l}_{kind}"))),
                None => held(column),
            },
        }
    }

    /// `names` shortened for a reader: a ball whose three axes are all listed by its joint
    /// name, a hand whose finger hinges are all listed as that hand's fingers.
    fn compact(&self, names: &[&str]) -> Vec<String> {
        let finger = |n: &str| ["thumb_", "index_", "middle_", "ring_", "little_"].iter().any(|f| n.starts_with(f));
        let side_of = |n: &str| if n.ends_with("_r") { "right" } else { "left" };
        let all_fingers = |side: &str| {
            let of_side: Vec<&Coordinate> =
                self.coordinates.iter().filter(|c| finger(&c.name) && side_of(&c.name) == side).collect();
            !of_side.is_empty() && of_side.iter().all(|c| names.contains(&c.name.as_str()))
        };
        let mut out: Vec<String> = Vec::new();
        for n in names {
            let label = if let Some((joint, _)) = n.rsplit_once('.') {
                let axes = ["x", "y", "z"].iter().all(|a| names.contains(&format!("{joint}.{a}").as_str()));
                if axes {
                    joint.to_string()
                } else {
                    n.to_string()
                }
            } else if finger(n) && all_fingers(side_of(n)) {
                format!(
                    "the {} hand's {} finger hinges",
                    side_of(n),
                    self.coordinates.iter().filter(|c| finger(&c.name) && side_of(&c.name) == side_of(n)).count()
                )
            } else {
                n.to_string()
            };
            if !out.contains(&label) {
                out.push(label);
            }
        }
        out
    }

    /// One sentence per treatment other than fitted, for [`super::FitResult::notes`].
    pub fn notes(&self) -> Vec<String> {
        let list = |t: Treatment| {
            let n = self.named(t);
            (n.len(), n.join(", "))
        };
        let mut out = Vec::new();
        let held = self.named(Treatment::Held);
        if !held.is_empty() {
            out.push(format!(
                "{} coordinate(s) not determined by the markers (σ > {HELD_DEG}°), held at neutral and not fitted: {}",
                held.len(),
                self.compact(&held).join(", ")
            ));
        }
        let (n, l) = list(Treatment::Prior);
        if n > 0 {
            out.push(format!(
                "{n} coordinate(s) weakly determined (σ {WEAK_DEG}–{HELD_DEG}°), fitted with a prior toward neutral (σ {PRIOR_DEG}°): {l}"
            ));
        }
        let coupled: Vec<&str> = self
            .coordinates
            .iter()
            .filter(|c| matches!(c.treatment, Treatment::Coupled | Treatment::CoupledPrior))
            .map(|c| c.name.as_str())
            .collect();
        if !coupled.is_empty() {
            // One name per group: the lumbar kinds by OpenSim's name, fingers by chain.
            let mut groups: Vec<String> = Vec::new();
            for n in &coupled {
                let g = match crate::b3d99::table::LUMBAR_LEVELS.iter().find_map(|l| n.strip_prefix(&format!("{l}_"))) {
                    Some(kind) => format!("lumbar_{kind}"),
                    None => n.split('_').next().map_or(n.to_string(), |f| format!("{f} flexion_{}", &n[n.len() - 1..])),
                };
                if !groups.contains(&g) {
                    groups.push(g);
                }
            }
            out.push(format!(
                "coordinates the markers cannot tell apart share their group's rotation equally (docs/fit.md#undetermined-coordinates): {}",
                groups.join(", ")
            ));
        }
        out
    }
}

fn dof_name(m: &crate::mjcf::Model, d: usize) -> String {
    let Some(j) = m.joints.iter().find(|j| j.dof_adr <= d && d < j.dof_adr + j.nv()) else {
        return format!("dof{d}");
    };
    let name = j.name.clone().unwrap_or_else(|| format!("joint{}", j.dof_adr));
    match j.kind {
        JointType::Ball => format!("{name}.{}", ["x", "y", "z"][d - j.dof_adr]),
        _ => name,
    }
}

/// Groups coupled when the markers cannot tell their members apart, each in equal ratios: per
/// lumbar DOF kind the five levels, and per finger its flexion chain (one fingertip marker
/// sees only the chain's total flexion).
fn coupling_groups(ik: &IkModel) -> Vec<Vec<usize>> {
    let m = &ik.model;
    let mut names: Vec<Vec<String>> = ["extension", "bending", "rotation"]
        .iter()
        .map(|k| crate::b3d99::table::LUMBAR_LEVELS.iter().map(|l| format!("{l}_{k}")).collect())
        .collect();
    for side in ["r", "l"] {
        names.push(
            ["thumb_cmc_flex", "thumb_mcp_flex", "thumb_ip_flex"].iter().map(|j| format!("{j}_{side}")).collect(),
        );
        for finger in ["index", "middle", "ring", "little"] {
            names.push(["mcp", "pip", "dip"].iter().map(|j| format!("{finger}_{j}_flex_{side}")).collect());
        }
    }
    names
        .iter()
        .filter_map(|g| {
            let dofs: Option<Vec<usize>> = g.iter().map(|n| m.joint_id(n).map(|j| m.joints[j].dof_adr)).collect();
            dofs.filter(|d| d.iter().all(|d| !ik.locked_dofs.contains(d)))
        })
        .collect()
}

/// Marginal σ (in the DOFs' units) of each design column `cols[i]` (a combination of DOFs)
/// under the information `a` (nv × nv); `None` where the information along it vanishes.
fn marginal_sigmas(a: &[f64], nv: usize, cols: &[Vec<(usize, f64)>]) -> Vec<Option<f64>> {
    let n = cols.len();
    let mut h = vec![0.0; n * n];
    for (i, ci) in cols.iter().enumerate() {
        for (j, cj) in cols.iter().enumerate() {
            h[i * n + j] =
                ci.iter().map(|&(a_, u)| cj.iter().map(|&(b_, v)| u * v * a[a_ * nv + b_]).sum::<f64>()).sum();
        }
    }
    // A tiny ridge keeps the inverse finite; a direction with no information then shows a σ
    // far above any threshold.
    let scale = (0..n).map(|i| h[i * n + i]).fold(0.0f64, f64::max).max(1e-12);
    for i in 0..n {
        h[i * n + i] += 1e-10 * scale;
    }
    (0..n)
        .map(|i| {
            let mut e = vec![0.0; n];
            e[i] = 1.0;
            crate::lm::cpu::cholesky_solve(&h, &e, n).map(|x| x[i]).filter(|v| v.is_finite() && *v > 0.0).map(f64::sqrt)
        })
        .collect()
}

/// Per marker, whether it observes the trial: a positive weight and a finite target in at
/// least [`MIN_PRESENCE`] of the frames.
pub fn observed(frames: &[crate::lm::Targets]) -> Vec<bool> {
    let nm = frames.first().map_or(0, |t| t.weights.len());
    let mut seen = vec![0usize; nm];
    for t in frames {
        for (k, s) in seen.iter_mut().enumerate() {
            if t.weights[k] > 0.0 && t.positions[k].iter().all(|v| v.is_finite()) {
                *s += 1;
            }
        }
    }
    seen.iter().map(|&s| s > 0 && s as f64 >= MIN_PRESENCE * frames.len() as f64).collect()
}

/// Decide every non-root DOF's treatment for the markers `observed` (per marker of `ik`).
pub fn analyse(ik: &IkModel, observed: &[bool]) -> Observability {
    let m = &ik.model;
    let nv = m.nv;
    let Ok(out) = fk::forward(m, &m.qpos0, &Default::default()) else { return Observability::default() };
    let weights = |k: usize| if observed.get(k).copied().unwrap_or(false) { 1.0 } else { 0.0 };
    let mut a = vec![0.0; nv * nv];
    for (k, &site) in ik.marker_sites.iter().enumerate() {
        let w = weights(k);
        if w == 0.0 {
            continue;
        }
        let j = fk::jac_site(m, &out, site);
        for r in 0..3 {
            let row = &j[r * nv..(r + 1) * nv];
            for (p, &jp) in row.iter().enumerate().filter(|(_, v)| **v != 0.0) {
                for (q, &jq) in row.iter().enumerate() {
                    a[p * nv + q] += w * jp * jq;
                }
            }
        }
    }
    for e in &ik.prior.entries {
        a[e.a * nv + e.b] += e.v;
    }
    let root: Vec<usize> =
        m.joints.iter().filter(|j| j.kind == JointType::Free).flat_map(|j| j.dof_adr..j.dof_adr + 6).collect();
    let free: Vec<usize> = (0..nv).filter(|d| !ik.locked_dofs.contains(d)).collect();
    let to_deg = |d: usize, s: f64| {
        let slide = m.joints.iter().any(|j| j.dof_adr == d && j.kind == JointType::Slide);
        MARKER_SIGMA * s * if slide { 100.0 } else { 180.0 / std::f64::consts::PI }
    };
    // Pass 1: every free DOF on its own.
    let cols: Vec<Vec<(usize, f64)>> = free.iter().map(|&d| vec![(d, 1.0)]).collect();
    let sig1 = marginal_sigmas(&a, nv, &cols);
    let sigma_of = |d: usize| free.iter().position(|&f| f == d).and_then(|i| sig1[i]).map(|s| to_deg(d, s));
    let is_ball = |d: usize| m.joints.iter().any(|j| j.kind == JointType::Ball && j.dof_adr <= d && d < j.dof_adr + 3);
    let weak = |s: Option<f64>| s.is_none_or(|s| s > WEAK_DEG);
    // Pass 2: groups with an indistinguishable member become one column each.
    let groups: Vec<Vec<usize>> =
        coupling_groups(ik).into_iter().filter(|g| g.iter().any(|&d| weak(sigma_of(d)))).collect();
    let in_group = |d: usize| groups.iter().position(|g| g.contains(&d));
    let mut cols2: Vec<Vec<(usize, f64)>> =
        free.iter().filter(|&&d| in_group(d).is_none()).map(|&d| vec![(d, 1.0)]).collect();
    let singles = cols2.len();
    cols2.extend(groups.iter().map(|g| g.iter().map(|&d| (d, 1.0 / g.len() as f64)).collect()));
    let sig2 = marginal_sigmas(&a, nv, &cols2);
    let singles_dofs: Vec<usize> = free.iter().copied().filter(|&d| in_group(d).is_none()).collect();
    let classify = |s: Option<f64>| match s {
        Some(s) if s <= WEAK_DEG => Treatment::Fitted,
        Some(s) if s <= HELD_DEG => Treatment::Prior,
        _ => Treatment::Held,
    };
    let mut coordinates = Vec::new();
    for d in (0..nv).filter(|d| !root.contains(d)) {
        let treatment = if ik.locked_dofs.contains(&d) {
            Treatment::Locked
        } else if let Some(g) = in_group(d) {
            // The group's column is the mean rotation of a level; σ of the group's total.
            // The group's column moves every level by 1/n: its σ is that of the total.
            let s = sig2[singles + g].map(|s| to_deg(d, s));
            match classify(s) {
                Treatment::Fitted => Treatment::Coupled,
                Treatment::Prior => Treatment::CoupledPrior,
                t => t,
            }
        } else {
            let i = singles_dofs.iter().position(|&x| x == d);
            match classify(i.and_then(|i| sig2[i]).map(|s| to_deg(d, s))) {
                // A ball's body-frame axis has no scalar coordinate to hold a prior on.
                Treatment::Prior if is_ball(d) => Treatment::Fitted,
                t => t,
            }
        };
        coordinates.push(Coordinate { name: dof_name(m, d), dof: d, sigma: sigma_of(d), treatment });
    }
    Observability { coordinates }
}

/// Apply the verdicts to `ik`: hold (lock) undetermined DOFs at neutral, couple groups, add
/// the weak coordinates' priors.
pub fn apply(ik: &mut IkModel, obs: &Observability) -> Result<(), PriorError> {
    let w_prior = (MARKER_SIGMA / PRIOR_DEG.to_radians()).powi(2);
    let groups = coupling_groups(ik);
    for c in &obs.coordinates {
        match c.treatment {
            Treatment::Held if !ik.locked_dofs.contains(&c.dof) => ik.locked_dofs.push(c.dof),
            Treatment::Prior | Treatment::CoupledPrior => {
                let adr = ik.model.joints.iter().find(|j| j.dof_adr == c.dof).map_or(0, |j| j.qpos_adr);
                let target = ik.model.qpos0[adr];
                ik.prior.hold(&ik.model, c.dof, target, w_prior)?;
            }
            _ => {}
        }
    }
    for g in groups {
        let coupled = g.iter().all(|&d| {
            obs.coordinates
                .iter()
                .any(|c| c.dof == d && matches!(c.treatment, Treatment::Coupled | Treatment::CoupledPrior))
        });
        if coupled {
            ik.prior.couple(&ik.model, &g, &vec![1.0; g.len()], COUPLING_WEIGHT)?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::markerset::MarkerSet;

    fn treatment(obs: &Observability, name: &str) -> Treatment {
        obs.get(name).unwrap_or_else(|| panic!("no coordinate {name}")).treatment
    }

    #[test]
    fn the_full_set_determines_the_body_and_couples_what_it_cannot_tell_apart() {
        let ik = MarkerSet::movi().ik_model().unwrap();
        let obs = analyse(&ik, &vec![true; ik.nmarkers()]);
        for n in
            ["hip_r.x", "hip_l.z", "knee_angle_r", "ankle_angle_l", "neck_rotation", "shoulder_r.y", "elbow_flex_l"]
        {
            assert_eq!(treatment(&obs, n), Treatment::Fitted, "{n}");
        }
        assert_eq!(treatment(&obs, "knee_rotation_r"), Treatment::Locked);
        assert!(matches!(treatment(&obs, "l3l4_extension"), Treatment::Coupled));
        assert!(matches!(treatment(&obs, "index_pip_flex_r"), Treatment::Coupled | Treatment::CoupledPrior));
        let mut applied = ik.clone();
        apply(&mut applied, &obs).unwrap();
        // Three lumbar groups of five and ten finger chains of three, each a dense block.
        assert!(applied.prior.entries.len() >= 3 * 25 + 10 * 9, "{}", applied.prior.entries.len());
        assert_eq!(applied.locked_dofs, ik.locked_dofs, "the full set holds nothing");
    }

    #[test]
    fn missing_markers_hold_their_coordinates_unless_a_task_determines_them() {
        let mut ik = MarkerSet::movi().ik_model().unwrap();
        let b = crate::b3d99::B3d99::get();
        let head = b.model.body_id("head").unwrap();
        let seen: Vec<bool> = ik.marker_sites.iter().map(|&s| ik.model.sites[s].body != head).collect();
        let obs = analyse(&ik, &seen);
        assert_eq!(treatment(&obs, "neck_rotation"), Treatment::Held);
        assert!(obs.notes().iter().any(|n| n.contains("neck_rotation")), "{:?}", obs.notes());
        let mut held = ik.clone();
        apply(&mut held, &obs).unwrap();
        let dof = obs.get("neck_rotation").unwrap().dof;
        assert!(held.locked_dofs.contains(&dof));
        // A coordinate task on it (an OpenSim IKCoordinateTask) determines it.
        ik.prior.hold(&ik.model.clone(), dof, 0.0, 1.0).unwrap();
        assert_eq!(treatment(&analyse(&ik, &seen), "neck_rotation"), Treatment::Fitted);
    }
}
