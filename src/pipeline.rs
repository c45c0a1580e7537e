//! Photo → clinical biomechanics (docs/infer.md): SAM-3D-Body per person ([`crate::body`]), the
//! MHR targets of B3D-99's 102 markers ([`marker_map`]), the biomechanical head's feed-forward
//! B3D-99 parameters ([`biomech_head`]) and the staged Levenberg–Marquardt IK, warm from the
//! head's prediction or cold from the rigid root start.
//!
//! Every stage runs batched over the persons of one [`Pipeline::run`] call: crops through the
//! backbone and decoder, the head over all pose tokens, the LM over all problems. A person that
//! fails (a box outside its image, a non-finite estimate) fails alone.

use std::path::{Path, PathBuf};

use crate::body::{BodyError, BodyEstimator, BodyOptions, ImageRequest, PersonEstimate};
use crate::engine::Gpu;
use crate::ik::angles;
use crate::ik::b3d99::B3d99;
use crate::ik::fk::{self, FkError};
use crate::ik::lm::gpu::{GpuLmError, GpuSolver};
use crate::ik::lm::{self, Config, IkModel, LmError, Solution, State, Targets};
use crate::metrics::eval::COMMON_19;
use crate::model::biomech_head::{self, GpuHead, HeadError, HeadOutput, HeadWeights};
use crate::model::marker_map::{self, MapError, MarkerMap};

/// What turns the MHR estimate into B3D-99 parameters.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// The biomechanical head alone (feed-forward).
    Head,
    /// The head's prediction refined by the warm staged LM (the paper's "Ours+IK").
    HeadIk,
    /// The cold staged LM on the MHR marker targets; needs no head weights.
    Ik,
}

impl Mode {
    /// The name used on the command line and in the outputs.
    pub fn name(self) -> &'static str {
        match self {
            Mode::Head => "head",
            Mode::HeadIk => "head+ik",
            Mode::Ik => "ik",
        }
    }

    /// Whether the mode needs head weights.
    pub fn needs_head(self) -> bool {
        self != Mode::Ik
    }
}

impl std::fmt::Display for Mode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Mode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "head" => Ok(Mode::Head),
            "head+ik" => Ok(Mode::HeadIk),
            "ik" => Ok(Mode::Ik),
            _ => Err(format!("unknown mode `{s}`: expected head, head+ik or ik")),
        }
    }
}

/// Where the LM runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum IkDevice {
    /// The batched GPU solver (f32).
    #[default]
    Gpu,
    /// The f64 CPU reference, one problem at a time.
    Cpu,
}

/// Options of [`Pipeline::load`].
#[derive(Clone, Debug)]
pub struct PipelineOptions {
    /// Rig file, decoder heads, backbone precision and batch.
    pub body: BodyOptions,
    /// Biomechanical head weights (`None`: only the `ik` mode is available).
    pub head: Option<PathBuf>,
    /// MHR→B3D-99 marker map (`None`: the built-in one, docs/marker_map.md).
    pub mapping: Option<PathBuf>,
    /// `None`: `head+ik` with head weights, else `ik`.
    pub mode: Option<Mode>,
    /// Schedule of the warm LM (`head+ik`).
    pub warm: Config,
    /// Schedule of the cold LM (`ik`).
    pub cold: Config,
    /// Where the LM runs.
    pub ik_device: IkDevice,
}

impl Default for PipelineOptions {
    fn default() -> Self {
        PipelineOptions {
            body: BodyOptions::default(),
            head: None,
            mapping: None,
            mode: None,
            warm: Config::warm(),
            cold: Config::cold(),
            ik_device: IkDevice::Gpu,
        }
    }
}

/// Why the pipeline could not be built, or a person could not be processed.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// SAM-3D-Body could not be loaded or run, or refused a person.
    #[error(transparent)]
    Body(#[from] BodyError),
    /// The head weights were refused or the head failed.
    #[error(transparent)]
    Head(#[from] HeadError),
    /// The marker map was refused.
    #[error(transparent)]
    Map(#[from] MapError),
    /// A mode that needs head weights, without them.
    #[error("mode `{mode}` needs biomechanical head weights; without them use the `ik` mode")]
    NoHead {
        /// The mode asked for.
        mode: Mode,
    },
    /// Head and decoder disagree on the pose token.
    #[error("the head {head} reads a {head_dim}-wide pose token, but the SAM-3D-Body decoder of {sam3d} emits {decoder_dim}")]
    TokenWidth {
        /// Head weights file.
        head: String,
        /// Its token width.
        head_dim: usize,
        /// SAM-3D-Body checkpoint.
        sam3d: String,
        /// The decoder's token width.
        decoder_dim: usize,
    },
    /// The GPU LM failed.
    #[error(transparent)]
    GpuLm(#[from] GpuLmError),
    /// The CPU LM refused a problem.
    #[error(transparent)]
    Lm(#[from] LmError),
    /// Forward kinematics refused a pose.
    #[error(transparent)]
    Fk(#[from] FkError),
    /// The scale deltas were refused.
    #[error(transparent)]
    Scale(#[from] crate::ik::scale::ScaleError),
    /// A person's MHR estimate or head prediction is not finite.
    #[error("the {what} is not finite ({detail})")]
    NotFinite {
        /// Which output.
        what: &'static str,
        /// The first offending element.
        detail: String,
    },
}

/// B3D-99 parameters of one person with what they put on the body.
#[derive(Clone, Debug)]
pub struct Fitted {
    /// qpos, scale deltas, offsets; cost and per-marker residuals against the MHR targets
    /// (the LM objective, evaluated in f64 whichever device solved).
    pub solution: Solution,
    /// Fitted marker sites, target frame, metres (marker order).
    pub sites: Vec<[f64; 3]>,
    /// Every body origin, target frame, metres (model order).
    pub bodies: Vec<[f64; 3]>,
    /// Named clinical angles, radians, in [`angles::names`] order.
    pub angles: Vec<f64>,
}

/// Everything the pipeline knows about one person.
#[derive(Clone, Debug)]
pub struct PersonResult {
    /// The SAM-3D-Body estimate (MHR parameters, mesh, keypoints, camera).
    pub mhr: PersonEstimate,
    /// How `fitted` was obtained.
    pub mode: Mode,
    /// MHR targets of the 102 markers, target frame (docs/marker_map.md), metres.
    pub targets: Vec<[f64; 3]>,
    /// The marker map's confidence weights.
    pub weights: Vec<f64>,
    /// The head's own prediction, when a head ran.
    pub head: Option<Fitted>,
    /// The final result.
    pub fitted: Fitted,
    /// What a lab should know about this person (one sentence each).
    pub notes: Vec<String>,
}

/// A person whose estimate produced targets: (image, box) slot, estimate, targets.
type Live = ((usize, usize), PersonEstimate, Vec<[f64; 3]>);

/// One person's outcome of a [`Pipeline::run`] call.
pub type PersonOutcome = Result<PersonResult, PipelineError>;

/// SAM-3D-Body, the marker map, the head and the LM, loaded on one device.
pub struct Pipeline {
    body: BodyEstimator,
    map: MarkerMap,
    head: Option<(GpuHead, String)>,
    ik: IkModel,
    mode: Mode,
    warm: Config,
    cold: Config,
    solver: Option<GpuSolver>,
}

impl Pipeline {
    /// Load SAM-3D-Body from `sam3d`, the head (if any) and the marker map, and check that they
    /// fit together: the head's token width against the decoder's, the map's sources against
    /// the rig and its markers against B3D-99's.
    pub fn load(gpu: &Gpu, sam3d: &Path, opts: &PipelineOptions) -> Result<Pipeline, PipelineError> {
        let mode = opts.mode.unwrap_or(if opts.head.is_some() { Mode::HeadIk } else { Mode::Ik });
        if mode.needs_head() && opts.head.is_none() {
            return Err(PipelineError::NoHead { mode });
        }
        let map = match &opts.mapping {
            Some(p) => MarkerMap::load(p)?,
            None => MarkerMap::b3d99_default(),
        };
        Self::with_map(gpu, sam3d, opts, mode, map)
    }

    /// [`Pipeline::load`] with a marker map given in memory (a small test rig needs its own).
    pub fn with_map(
        gpu: &Gpu,
        sam3d: &Path,
        opts: &PipelineOptions,
        mode: Mode,
        map: MarkerMap,
    ) -> Result<Pipeline, PipelineError> {
        if mode.needs_head() && opts.head.is_none() {
            return Err(PipelineError::NoHead { mode });
        }
        let b3d = B3d99::get();
        map.check_markers(&b3d.marker_names)?;
        // The head (small) is read before the backbone (large), so a wrong head fails fast.
        let head_weights = match (&opts.head, mode.needs_head()) {
            (Some(p), true) => Some((HeadWeights::load(p)?, p.display().to_string())),
            _ => None,
        };
        let body = BodyEstimator::load(gpu, sam3d, &opts.body)?;
        let sizes = body.rig_sizes();
        map.check_rig(sizes.vertices, sizes.joints, sizes.keypoints)?;
        let head = match head_weights {
            Some((w, file)) => {
                let token = w.config().token;
                if token != body.token_dim() {
                    return Err(PipelineError::TokenWidth {
                        head: file,
                        head_dim: token,
                        sam3d: body.file().to_string(),
                        decoder_dim: body.token_dim(),
                    });
                }
                Some((GpuHead::upload(gpu, &w)?, file))
            }
            None => None,
        };
        let mut ik = IkModel::b3d99();
        // The map's template shifts move B3D-99's sites (in their body frames, before scaling),
        // so every solve and the readout see the same model (docs/marker_map.md).
        for (k, off) in map.site_offsets.iter().enumerate() {
            if let Some(&site) = ik.marker_sites.get(k) {
                for (c, v) in off.iter().enumerate() {
                    ik.model.sites[site].pos[c] += v;
                }
            }
        }
        let schedule = match mode {
            Mode::Head => None,
            Mode::HeadIk => Some(&opts.warm),
            Mode::Ik => Some(&opts.cold),
        };
        let solver = match (schedule, opts.ik_device) {
            (Some(cfg), IkDevice::Gpu) => Some(GpuSolver::new(gpu, &ik, cfg)?),
            _ => None,
        };
        Ok(Pipeline { body, map, head, ik, mode, warm: opts.warm.clone(), cold: opts.cold.clone(), solver })
    }

    /// The mode every person is processed in.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// The SAM-3D-Body part (checkpoint name, mesh faces).
    pub fn body(&self) -> &BodyEstimator {
        &self.body
    }

    /// The marker map in use.
    pub fn map(&self) -> &MarkerMap {
        &self.map
    }

    /// The body model the IK fits.
    pub fn ik(&self) -> &IkModel {
        &self.ik
    }

    /// The warm IK's settings (its weights are the objective every mode is read out with).
    pub fn warm_config(&self) -> &Config {
        &self.warm
    }

    /// Process the persons of several images: per image, one outcome per person (box order).
    /// The outer error is a failure of the whole call (the device, a kernel).
    pub fn run(&self, images: &[ImageRequest]) -> Result<Vec<Vec<PersonOutcome>>, PipelineError> {
        self.fit_estimates(self.body.estimate_many(images)?)
    }

    /// The biomechanical part of [`Pipeline::run`] on SAM-3D-Body estimates already made (per
    /// image, per person): marker targets, head, LM and readout, batched over every person.
    pub fn fit_estimates(
        &self,
        estimates: Vec<Vec<crate::body::PersonResult>>,
    ) -> Result<Vec<Vec<PersonOutcome>>, PipelineError> {
        // Persons that got this far, with their slot.
        let mut out: Vec<Vec<Option<PersonOutcome>>> = Vec::with_capacity(estimates.len());
        let mut live: Vec<Live> = Vec::new();
        for (i, persons) in estimates.into_iter().enumerate() {
            let mut slots = Vec::with_capacity(persons.len());
            for (j, p) in persons.into_iter().enumerate() {
                match p.map_err(PipelineError::from).and_then(|e| self.targets(&e).map(|t| (e, t))) {
                    Ok((e, t)) => {
                        live.push(((i, j), e, t));
                        slots.push(None);
                    }
                    Err(e) => slots.push(Some(Err(e))),
                }
            }
            out.push(slots);
        }
        let weights = self.map.weights();
        let targets: Vec<Targets> =
            live.iter().map(|(_, _, t)| Targets { positions: t.clone(), weights: weights.clone() }).collect();

        // The head over every live person at once.
        let head_states: Vec<Option<Result<State, PipelineError>>> = match &self.head {
            Some((head, _)) if !live.is_empty() => {
                let d = self.body.token_dim();
                let mut tokens = Vec::with_capacity(live.len() * d);
                let mut poses = Vec::with_capacity(live.len() * biomech_head::MHR_POSE);
                for (_, e, _) in &live {
                    tokens.extend_from_slice(&e.body.pose_token);
                    poses.extend_from_slice(&biomech_head::mhr_pose(&e.body.mhr_model_params)?);
                }
                let h = head.forward(&tokens, &poses, live.len())?;
                (0..live.len()).map(|k| Some(self.head_state(&h, k))).collect()
            }
            _ => live.iter().map(|_| None).collect(),
        };

        // Start states of the LM problems: the head's prediction (warm) or the rigid root
        // start (cold).
        let starts: Vec<Option<State>> = head_states
            .iter()
            .enumerate()
            .map(|(k, hs)| match (self.mode, hs) {
                (Mode::Ik, _) => Some(crate::ik::fit::root::initialise(&self.ik, &targets[k])),
                (Mode::HeadIk, Some(Ok(s))) => Some(s.clone()),
                _ => None,
            })
            .collect();
        let solved = self.solve(&targets, &starts)?;
        for (k, ((slot, est, tgt), hs)) in live.into_iter().zip(head_states).enumerate() {
            let outcome = match hs {
                Some(Err(e)) => Err(e),
                hs => self.finish(est, tgt, &targets[k], hs.and_then(Result::ok), solved[k].as_ref()),
            };
            out[slot.0][slot.1] = Some(outcome);
        }
        Ok(out.into_iter().map(|slots| slots.into_iter().flatten().collect()).collect())
    }

    /// The MHR targets of one person, checked finite.
    fn targets(&self, e: &PersonEstimate) -> Result<Vec<[f64; 3]>, PipelineError> {
        let b = &e.body;
        for (what, v) in [
            ("MHR mesh", &b.vertices),
            ("MHR joint positions", &b.joint_coords),
            ("MHR keypoints", &b.keypoints_3d),
            ("MHR model parameters", &b.mhr_model_params),
        ] {
            if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                return Err(PipelineError::NotFinite { what, detail: format!("element {i} is {}", v[i]) });
            }
        }
        if let Some(i) = b.cam_t.iter().position(|x| !x.is_finite()) {
            return Err(PipelineError::NotFinite { what: "camera translation", detail: format!("component {i}") });
        }
        Ok(self.map.targets(b)?)
    }

    /// Person `k`'s head prediction as an LM state: quaternions normalised, locked DOFs at
    /// their locked value, the 102 marker offsets on their sites.
    fn head_state(&self, h: &HeadOutput, k: usize) -> Result<State, PipelineError> {
        let m = &self.ik.model;
        let nm = self.ik.nmarkers();
        let (nq, ng) = (m.nq, self.ik.scale.ngroups());
        let q = &h.qpos[k * nq..(k + 1) * nq];
        let d = &h.scale_delta[k * ng..(k + 1) * ng];
        let o = &h.offsets[k * 3 * nm..(k + 1) * 3 * nm];
        for (what, v) in [("head's qpos", q), ("head's scale deltas", d), ("head's marker offsets", o)] {
            if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                return Err(PipelineError::NotFinite { what, detail: format!("element {i} is {}", v[i]) });
            }
        }
        let mut qpos: Vec<f64> = q.iter().map(|&v| v as f64).collect();
        // Locked coordinates (knee rotation and adduction) are not free in B3D-99: whatever the
        // network emits there, the model holds them.
        for &dof in &self.ik.locked_dofs {
            if let Some(j) = m.joints.iter().find(|j| j.dof_adr == dof) {
                qpos[j.qpos_adr] = m.qpos0[j.qpos_adr];
            }
        }
        lm::cpu::normalize_quats(m, &mut qpos);
        let mut offsets = vec![0.0; 3 * m.sites.len()];
        for (kk, &s) in self.ik.marker_sites.iter().enumerate() {
            for c in 0..3 {
                offsets[3 * s + c] = o[3 * kk + c] as f64;
            }
        }
        Ok(State { qpos, delta: d.iter().map(|&v| v as f64).collect(), offsets })
    }

    /// Run the mode's LM over every problem with a start (batched on the GPU).
    fn solve(&self, targets: &[Targets], starts: &[Option<State>]) -> Result<Vec<Option<Solution>>, PipelineError> {
        let cfg = match self.mode {
            Mode::Head => return Ok(starts.iter().map(|_| None).collect()),
            Mode::HeadIk => &self.warm,
            Mode::Ik => &self.cold,
        };
        let idx: Vec<usize> = (0..starts.len()).filter(|&k| starts[k].is_some()).collect();
        let problems: Vec<(Targets, State)> =
            idx.iter().filter_map(|&k| starts[k].clone().map(|s| (targets[k].clone(), s))).collect();
        let sols: Vec<Solution> = match &self.solver {
            _ if problems.is_empty() => Vec::new(),
            Some(solver) => solver.solve(self.body.gpu(), &problems)?,
            None => problems.iter().map(|(t, s)| lm::solve(&self.ik, cfg, t, s)).collect::<Result<_, _>>()?,
        };
        let mut out: Vec<Option<Solution>> = starts.iter().map(|_| None).collect();
        for (k, s) in idx.into_iter().zip(sols) {
            out[k] = Some(s);
        }
        Ok(out)
    }

    /// Evaluate `state` against the targets (the LM objective in f64) and read it out.
    fn evaluate(&self, t: &Targets, state: &State, accepted: Vec<usize>) -> Result<Fitted, PipelineError> {
        let cfg = Config { stages: Vec::new(), ..self.warm.clone() };
        let mut solution = lm::solve(&self.ik, &cfg, t, state)?;
        solution.accepted = accepted;
        let m = &self.ik.model;
        let scales = self.ik.scale.body_scales(&solution.state.delta)?;
        let out = fk::forward(
            m,
            &solution.state.qpos,
            &fk::Params { scales: Some(&scales), offsets: Some(&solution.state.offsets) },
        )?;
        let sites = self.ik.marker_sites.iter().map(|&s| out.site_xpos[s]).collect();
        let angles = angles::clinical_angles(B3d99::get(), &solution.state.qpos)?;
        Ok(Fitted { solution, sites, bodies: out.xpos, angles })
    }

    fn finish(
        &self,
        mhr: PersonEstimate,
        targets: Vec<[f64; 3]>,
        t: &Targets,
        head: Option<State>,
        solved: Option<&Solution>,
    ) -> PersonOutcome {
        let mut notes = Vec::new();
        let head = match head {
            Some(s) => Some(self.evaluate(t, &s, Vec::new())?),
            None => None,
        };
        let fitted = match (self.mode, solved, &head) {
            (Mode::Head, _, Some(h)) => h.clone(),
            (_, Some(s), _) => {
                let f = self.evaluate(t, &s.state, s.accepted.clone())?;
                match &head {
                    // The warm solve refines the head's answer; its stages that leave the
                    // hands out can trade hand residuals for body ones, so on the rare problem
                    // where the full objective ends higher the head's answer is kept.
                    Some(h)
                        if self.mode == Mode::HeadIk
                            && (f.solution.cost.is_nan() || f.solution.cost > h.solution.cost) =>
                    {
                        notes.push(format!(
                            "the warm IK ended at objective {:.6e}, above the head's {:.6e}: the head's prediction is kept",
                            f.solution.cost, h.solution.cost
                        ));
                        h.clone()
                    }
                    _ => f,
                }
            }
            _ => return Err(PipelineError::NotFinite { what: "result", detail: "no solution was produced".into() }),
        };
        if let Some(flag) = &fitted.solution.flag {
            notes.push(flag.clone());
        }
        Ok(PersonResult { mhr, mode: self.mode, weights: t.weights.clone(), targets, head, fitted, notes })
    }
}

/// `None` for NaN and infinities (JSON has no such numbers).
fn num(v: f64) -> serde_json::Value {
    if v.is_finite() {
        v.into()
    } else {
        serde_json::Value::Null
    }
}

fn point(p: &[f64; 3]) -> serde_json::Value {
    serde_json::Value::Array(p.iter().map(|&v| num(v)).collect())
}

impl Fitted {
    /// The B3D-99 part of the per-person JSON (docs/infer.md#outputs).
    pub fn to_json(&self, targets: &[[f64; 3]], weights: &[f64]) -> serde_json::Value {
        let b = B3d99::get();
        let m = &b.model;
        let st = &self.solution.state;
        let angle_names = angles::names();
        let angles: serde_json::Map<String, serde_json::Value> =
            angle_names.iter().zip(&self.angles).map(|(n, a)| (n.clone(), num(a.to_degrees()))).collect();
        let groups = b.scale.names();
        let scales: serde_json::Map<String, serde_json::Value> = groups
            .iter()
            .zip(&st.delta)
            .map(|(g, d)| (g.to_string(), serde_json::json!({ "delta": num(*d), "scale": num(1.0 + d) })))
            .collect();
        let body_scales = b.scale.body_scales(&st.delta).unwrap_or_default();
        let markers: Vec<serde_json::Value> = b
            .marker_names
            .iter()
            .enumerate()
            .map(|(k, n)| {
                let s = b.marker_sites[k];
                serde_json::json!({
                    "name": n,
                    "fitted": point(&self.sites[k]),
                    "target": point(&targets[k]),
                    "residual_m": num(self.solution.residuals[k]),
                    "weight": num(weights[k]),
                    "offset_m": [num(st.offsets[3 * s]), num(st.offsets[3 * s + 1]), num(st.offsets[3 * s + 2])],
                })
            })
            .collect();
        let centres: serde_json::Map<String, serde_json::Value> =
            COMMON_19.iter().filter_map(|n| m.body_id(n).map(|i| (n.to_string(), point(&self.bodies[i])))).collect();
        serde_json::json!({
            "qpos": st.qpos.iter().map(|&v| num(v)).collect::<Vec<_>>(),
            "qpos_names": m.joints.iter().map(|j| (j.name.clone(), j.qpos_adr, j.nq())).collect::<Vec<_>>(),
            "angles_deg": angles,
            "scale_groups": scales,
            "body_scales": m.bodies.iter().zip(&body_scales).map(|(body, s)| (body.name.clone().unwrap_or_default(), *s)).collect::<std::collections::BTreeMap<_, _>>(),
            "markers": markers,
            "joint_centres": centres,
            "marker_rms_m": num(self.solution.rms),
            "objective": num(self.solution.cost),
            "marker_objective": num(self.solution.marker_cost),
            "used_markers": self.solution.used_markers,
            "lm_accepted_steps": self.solution.accepted,
        })
    }
}

impl PersonResult {
    /// The person's entry in `<image>.b3d.json` (docs/infer.md#outputs).
    /// `box_source` says where the box came from (given, the whole image, tracked).
    pub fn to_json(&self, box_source: &str) -> serde_json::Value {
        let b = &self.mhr.body;
        let mut v = serde_json::json!({
            "box": self.mhr.bbox,
            "box_source": box_source,
            "mode": self.mode.name(),
            "b3d99": self.fitted.to_json(&self.targets, &self.weights),
            "mhr": {
                "model_params": b.mhr_model_params,
                "shape_params": b.shape_params,
                "scale_params": b.scale_params,
                "camera_translation_m": b.cam_t,
                "focal_length_px": b.focal_length,
                "keypoints_2d_px": b.keypoints_2d.chunks(2).map(|r| r.to_vec()).collect::<Vec<_>>(),
                "crop": { "center": self.mhr.crop.center, "scale": self.mhr.crop.scale },
            },
            "notes": self.notes,
        });
        if let Some(h) = &self.head {
            v["head"] = serde_json::json!({
                "marker_rms_m": num(h.solution.rms),
                "objective": num(h.solution.cost),
            });
        }
        v
    }

    /// The overlay's layers in the camera frame ([`crate::overlay`]): B3D-99 bones (body origin
    /// to parent origin), fitted marker sites, their MHR targets, the MHR 2-D keypoints.
    pub fn overlay_layers(&self) -> crate::overlay::Layers {
        let m = &B3d99::get().model;
        let cam = marker_map::target_to_camera;
        let bones = m
            .bodies
            .iter()
            .enumerate()
            // Body 0 is the world; a bone from it would join the pelvis to the camera origin.
            .filter(|(i, body)| *i != 0 && body.parent != 0)
            .map(|(i, body)| (cam(self.fitted.bodies[body.parent]), cam(self.fitted.bodies[i])))
            .collect();
        crate::overlay::Layers {
            bones,
            sites: self.fitted.sites.iter().map(|&p| cam(p)).collect(),
            targets: self.targets.iter().map(|&p| cam(p)).collect(),
            keypoints_2d: self.mhr.body.keypoints_2d.chunks_exact(2).map(|r| [r[0], r[1]]).collect(),
        }
    }
}
