//! Label-free distillation of the biomechanical head (docs/train.md): every step runs the head on
//! a batch of cached rows, an inline staged LM on the same MHR marker targets for stop-gradient
//! pseudo-labels (cold from the neutral pose, then warm from the head's own prediction), the
//! loss of [`distill`] through differentiable FK, reverse-mode gradients on the engine's tape and
//! one fused Adam update, all on the device but the LM's host round trip.

pub mod checkpoint;
pub mod data;
pub mod distill;

use std::sync::Arc;
use std::time::Instant;

use b3d_engine::autodiff::{Tape, Var};
use b3d_engine::ops::{self, adam, Act};
use b3d_engine::rng::Rng;
use b3d_engine::{Batch, EngineError, Gpu, Tensor};
use b3d_ik::fk::gpu::{self as fkgpu, GpuModel};
use b3d_ik::lm::cpu::IkModel;
use b3d_ik::lm::gpu::GpuSolver;
use b3d_ik::lm::{Config, Solution, State, Targets};

pub use data::{synthetic, DistillSet, Synthetic};
pub use distill::{LossModel, LossWeights, TERMS};

use crate::biomech_head::gpu::{record_rot6d, table as rot6d_table};
use crate::biomech_head::{HeadConfig, HeadError, HeadWeights, Linear, Mlp, NetLayout, MHR_POSE};

/// What training refuses or fails at.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// The data rows are unusable (sizes, non-finite values), naming the row and element.
    #[error("training data: {0}")]
    Data(String),
    /// A setting is out of range.
    #[error("training setting {what}: {detail}")]
    Config {
        /// The setting.
        what: &'static str,
        /// What is wrong.
        detail: String,
    },
    /// A checkpoint cannot be used.
    #[error("checkpoint {file}: {detail}")]
    Checkpoint {
        /// The file.
        file: String,
        /// What is wrong and what was expected.
        detail: String,
    },
    /// The head's weights.
    #[error(transparent)]
    Head(#[from] HeadError),
    /// A safetensors file could not be read or written.
    #[error(transparent)]
    Weights(#[from] crate::weights::WeightsError),
    /// The inline LM failed.
    #[error("inline LM: {0}")]
    Lm(String),
    /// FK refused its inputs.
    #[error(transparent)]
    Fk(#[from] b3d_ik::fk::FkError),
    /// The device.
    #[error(transparent)]
    Engine(#[from] EngineError),
    /// The loss became non-finite (the step is not applied).
    #[error("step {step}: the loss is {value} (not finite); lower the learning rate or clip the gradient norm")]
    NonFinite {
        /// The step.
        step: u64,
        /// The value.
        value: f64,
    },
}

/// Which LM solves the inline pseudo-label problems.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum IkSolver {
    /// The batched f32 GPU solver (the paper's setting).
    Gpu,
    /// The f64 CPU solver, one thread per core.
    Cpu,
}

/// Training settings; [`TrainConfig::paper`] gives A.8's.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainConfig {
    /// Optimiser steps.
    pub steps: u64,
    /// Rows per step.
    pub batch: usize,
    /// Peak learning rate.
    pub lr: f64,
    /// Linear warm-up steps.
    pub warmup: u64,
    /// Final learning rate as a fraction of `lr` (cosine decay).
    pub floor: f64,
    /// Steps solved cold (from the neutral pose); warm from the head's prediction after.
    pub cold_warm_step: u64,
    /// LM iterations per stage, cold.
    pub cold_iterations: [usize; 3],
    /// LM iterations per stage, warm.
    pub warm_iterations: [usize; 3],
    /// The SPIN-off ablation: no inner solve, no pseudo-label terms.
    pub no_ik: bool,
    /// Data order, initialisation.
    pub seed: u64,
    /// Loss weights.
    pub weights: LossWeights,
    /// Adam's constants and the optional gradient-norm clip.
    pub adam: adam::AdamConfig,
    /// The inline LM.
    pub solver: IkSolver,
}

impl TrainConfig {
    /// The paper's schedule (A.8) for `steps` steps.
    pub fn paper(steps: u64) -> Self {
        TrainConfig {
            steps,
            batch: 16,
            lr: 3e-4,
            warmup: 50,
            floor: 1e-3,
            cold_warm_step: 8000,
            cold_iterations: [133, 133, 134],
            warm_iterations: [100, 100, 100],
            no_ik: false,
            seed: 42,
            weights: LossWeights::default(),
            adam: adam::AdamConfig::default(),
            solver: IkSolver::Gpu,
        }
    }

    fn check(&self) -> Result<(), TrainError> {
        let bad = |what, detail: String| Err(TrainError::Config { what, detail });
        if self.batch == 0 {
            return bad("batch", "must be at least 1".into());
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return bad("lr", format!("{} is not a positive number", self.lr));
        }
        if !(self.floor.is_finite() && (0.0..=1.0).contains(&self.floor)) {
            return bad("floor", format!("{} is outside [0, 1]", self.floor));
        }
        if let Some(c) = self.adam.max_norm.filter(|c| !(c.is_finite() && *c > 0.0)) {
            return bad("clip-norm", format!("{c} is not a positive number"));
        }
        Ok(())
    }

    /// The loss weights in use (the ablation zeroes the pseudo-label terms).
    pub fn loss_weights(&self) -> LossWeights {
        if self.no_ik {
            self.weights.without_ik()
        } else {
            self.weights
        }
    }
}

/// What one step measured.
#[derive(Clone, Debug, PartialEq)]
pub struct StepLog {
    /// The step (1-based).
    pub step: u64,
    /// Its learning rate.
    pub lr: f64,
    /// The batch mean of each of [`TERMS`] (unweighted).
    pub terms: [f64; 9],
    /// The batch mean of the weighted loss.
    pub loss: f64,
    /// The head's marker RMS error (metres; √ of the marker term's batch mean).
    pub head_rms: f64,
    /// The inline LM's marker RMS error (metres; NaN without the LM).
    pub ik_rms: f64,
    /// Whether the LM started from the head's prediction.
    pub warm: bool,
    /// The global gradient norm before clipping.
    pub grad_norm: f64,
    /// Seconds in the inline LM.
    pub ik_seconds: f64,
    /// Seconds in the head's forward, loss, backward and update.
    pub head_seconds: f64,
}

impl StepLog {
    /// Head-to-IK marker error ratio (NaN without the LM).
    pub fn ratio(&self) -> f64 {
        self.head_rms / self.ik_rms
    }
}

/// A parameter's name (head-file naming) and its gradient.
pub type NamedGrad = (String, Vec<f32>);

/// One trainable tensor with its Adam moments.
struct Param {
    name: String,
    shape: Vec<usize>,
    w: Tensor,
    m: Tensor,
    v: Tensor,
}

/// The head's outputs of one forward on the tape.
struct Forward {
    tape: Tape,
    net: Var,
    scale: Var,
    offsets: Var,
    qpos: Tensor,
    params: Vec<Var>,
}

/// A training run: the head's parameters and Adam state on the device, the data order, the LM.
pub struct Trainer {
    gpu: Gpu,
    cfg: TrainConfig,
    head_cfg: HeadConfig,
    ik: IkModel,
    layout: NetLayout,
    lm: LossModel,
    table: Tensor,
    rot6d: Tensor,
    gm: Arc<GpuModel>,
    params: Vec<Param>,
    step: u64,
    rng: Rng,
    order: Vec<usize>,
    cursor: usize,
    rows: usize,
    solvers: Option<(GpuSolver, GpuSolver)>,
    site_marker: Vec<usize>,
}

fn linears(w: &HeadWeights) -> Vec<(String, &Linear)> {
    let mut out = vec![("mhr_proj".to_string(), &w.mhr_proj)];
    for (name, m) in w.mlps() {
        out.push((format!("{name}.0"), &m.l0));
        out.push((format!("{name}.2"), &m.l2));
    }
    out
}

impl Trainer {
    /// Starts a run from `head` (e.g. [`HeadWeights::random`]) over `rows` data rows, on B3D-99.
    pub fn new(gpu: &Gpu, head: &HeadWeights, cfg: TrainConfig, rows: usize) -> Result<Self, TrainError> {
        Self::with_model(gpu, head, cfg, rows, IkModel::b3d99())
    }

    /// [`Trainer::new`] on `ik`: B3D-99 with a marker map's template shifts on its sites
    /// (`em::shifted_model`), the model both the inline LM and the loss's FK use.
    pub fn with_model(
        gpu: &Gpu,
        head: &HeadWeights,
        cfg: TrainConfig,
        rows: usize,
        ik: IkModel,
    ) -> Result<Self, TrainError> {
        cfg.check()?;
        head.check()?;
        if rows == 0 {
            return Err(TrainError::Data("no rows to train on".into()));
        }
        let layout = NetLayout::of(&ik.model);
        let lm = LossModel::new(&ik, &layout)?;
        // The head's offsets are per marker and FK's per site: every B3D-99 site is one marker's
        // (a permutation), so each step gathers the head's rows into site order.
        let mut site_marker = vec![usize::MAX; lm.nsite];
        for (k, &s) in lm.marker_sites.iter().enumerate() {
            if s < lm.nsite {
                site_marker[s] = k;
            }
        }
        if lm.nsite != lm.nm() || site_marker.contains(&usize::MAX) {
            return Err(TrainError::Config {
                what: "model",
                detail: format!("{} markers do not cover the {} sites one to one", lm.nm(), lm.nsite),
            });
        }
        let gm = Arc::new(GpuModel::new(gpu, &ik.model, &ik.scale)?);
        let mut params = Vec::new();
        for (name, l) in linears(head) {
            for (suffix, shape, data) in [("weight", vec![l.out, l.inp], &l.weight), ("bias", vec![l.out], &l.bias)] {
                let zeros = vec![0.0f32; data.len()];
                params.push(Param {
                    name: format!("{name}.{suffix}"),
                    w: Tensor::from_f32(gpu, &shape, data)?,
                    m: Tensor::from_f32(gpu, &shape, &zeros)?,
                    v: Tensor::from_f32(gpu, &shape, &zeros)?,
                    shape,
                });
            }
        }
        let solvers = match (cfg.no_ik, cfg.solver) {
            (false, IkSolver::Gpu) => Some((
                GpuSolver::new(gpu, &ik, &Config::cold().with_iterations(&cfg.cold_iterations))
                    .map_err(|e| TrainError::Lm(e.to_string()))?,
                GpuSolver::new(gpu, &ik, &Config::warm().with_iterations(&cfg.warm_iterations))
                    .map_err(|e| TrainError::Lm(e.to_string()))?,
            )),
            _ => None,
        };
        let mut t = Trainer {
            gpu: gpu.clone(),
            head_cfg: head.config(),
            table: Tensor::from_u32(gpu, &[lm.table().len()], &lm.table())?,
            rot6d: rot6d_table(gpu, &layout)?,
            rng: Rng::new(cfg.seed),
            cfg,
            ik,
            layout,
            lm,
            gm,
            params,
            step: 0,
            order: Vec::new(),
            cursor: 0,
            rows,
            solvers,
            site_marker,
        };
        t.reshuffle();
        Ok(t)
    }

    /// Steps taken so far.
    pub fn step_count(&self) -> u64 {
        self.step
    }

    /// The settings.
    pub fn config(&self) -> &TrainConfig {
        &self.cfg
    }

    fn reshuffle(&mut self) {
        self.order = (0..self.rows).collect();
        for i in (1..self.rows).rev() {
            let j = self.rng.below(i + 1);
            self.order.swap(i, j);
        }
        self.cursor = 0;
    }

    fn next_rows(&mut self) -> Vec<usize> {
        let mut rows = Vec::with_capacity(self.cfg.batch);
        while rows.len() < self.cfg.batch {
            if self.cursor >= self.order.len() {
                self.reshuffle();
            }
            rows.push(self.order[self.cursor]);
            self.cursor += 1;
        }
        rows
    }

    fn upload_rows(&self, data: &DistillSet, rows: &[usize]) -> Result<(Tensor, Tensor), TrainError> {
        let d = data.token_width;
        if d != self.head_cfg.token {
            return Err(TrainError::Data(format!("pose tokens are {d} wide, the head reads {}", self.head_cfg.token)));
        }
        let tok: Vec<f32> = rows.iter().flat_map(|&r| data.pose_token[r * d..(r + 1) * d].iter().copied()).collect();
        let mp: Vec<f32> =
            rows.iter().flat_map(|&r| data.mhr_pose[r * MHR_POSE..(r + 1) * MHR_POSE].iter().copied()).collect();
        Ok((
            Tensor::from_f32(&self.gpu, &[rows.len(), d], &tok)?,
            Tensor::from_f32(&self.gpu, &[rows.len(), MHR_POSE], &mp)?,
        ))
    }

    /// The head's per-marker offsets `[B, 3nm]` as FK's per-site offsets `[B, nsite, 3]`.
    fn site_offsets(&self, batch: &mut Batch, offsets: &Tensor) -> Result<Tensor, TrainError> {
        let b = offsets.dim(0);
        let (nm, ns) = (self.lm.nm(), self.lm.nsite);
        let idx: Vec<u32> = (0..b).flat_map(|i| self.site_marker.iter().map(move |&k| (i * nm + k) as u32)).collect();
        let idx = Tensor::from_u32(&self.gpu, &[b * ns], &idx)?;
        let rows = ops::gather_rows(batch, &offsets.reshape(&[b * nm, 3])?, &idx)?;
        Ok(rows.reshape(&[b, ns, 3])?)
    }

    /// The head's forward on the tape (parameters as leaves), qpos locked as inference does.
    fn forward(&self, batch: &mut Batch, tok: Tensor, mp: Tensor) -> Result<Forward, TrainError> {
        let mut tape = Tape::new();
        let params: Vec<Var> = self.params.iter().map(|p| tape.param(p.w.clone())).collect();
        let tok = tape.constant(tok);
        let mp = tape.constant(mp);
        let proj = tape.linear(batch, mp, params[0], Some(params[1]), Act::None)?;
        let z = tape.concat_cols(batch, tok, proj)?;
        let mut outs = Vec::with_capacity(3);
        for k in 0..3 {
            let at = 2 + 4 * k;
            let h = tape.linear(batch, z, params[at], Some(params[at + 1]), Act::Relu)?;
            outs.push(tape.linear(batch, h, params[at + 2], Some(params[at + 3]), Act::None)?);
        }
        let qpos = record_rot6d(batch, tape.value(outs[0]), &self.rot6d, &self.layout)?;
        distill::record_lock(batch, &self.lm, &self.table, &qpos)?;
        Ok(Forward { net: outs[0], scale: outs[1], offsets: outs[2], qpos, tape, params })
    }

    fn targets(&self, data: &DistillSet, rows: &[usize]) -> Vec<Targets> {
        let nm = self.lm.nm();
        rows.iter()
            .map(|&r| Targets {
                positions: (0..nm)
                    .map(|k| {
                        let t = &data.targets[(r * nm + k) * 3..(r * nm + k) * 3 + 3];
                        [f64::from(t[0]), f64::from(t[1]), f64::from(t[2])]
                    })
                    .collect(),
                weights: data.target_weight[r * nm..(r + 1) * nm].iter().map(|&w| f64::from(w)).collect(),
            })
            .collect()
    }

    fn solve(&self, warm: bool, problems: &[(Targets, State)]) -> Result<Vec<Solution>, TrainError> {
        let lm_err = |e: String| TrainError::Lm(e);
        if let Some((cold, hot)) = &self.solvers {
            let s = if warm { hot } else { cold };
            return s.solve(&self.gpu, problems).map_err(|e| lm_err(e.to_string()));
        }
        let cfg = if warm {
            Config::warm().with_iterations(&self.cfg.warm_iterations)
        } else {
            Config::cold().with_iterations(&self.cfg.cold_iterations)
        };
        let threads = std::thread::available_parallelism().map_or(1, |n| n.get()).min(problems.len().max(1));
        let per = problems.len().div_ceil(threads);
        let ik = &self.ik;
        let parts: Vec<Result<Vec<Solution>, String>> = std::thread::scope(|s| {
            let handles: Vec<_> = problems
                .chunks(per.max(1))
                .map(|chunk| {
                    let cfg = &cfg;
                    s.spawn(move || {
                        chunk
                            .iter()
                            .map(|(t, st)| b3d_ik::lm::solve(ik, cfg, t, st).map_err(|e| e.to_string()))
                            .collect::<Result<Vec<_>, _>>()
                    })
                })
                .collect();
            handles.into_iter().map(|h| h.join().unwrap_or_else(|_| Err("an LM thread panicked".into()))).collect()
        });
        let mut out = Vec::with_capacity(problems.len());
        for p in parts {
            out.extend(p.map_err(lm_err)?);
        }
        Ok(out)
    }

    /// A head prediction as an LM start (locked coordinates held, quaternions normalised).
    fn state_of(&self, qpos: &[f32], delta: &[f32], offsets: &[f32]) -> State {
        let m = &self.ik.model;
        let mut q: Vec<f64> = qpos.iter().map(|&v| f64::from(v)).collect();
        b3d_ik::lm::cpu::normalize_quats(m, &mut q);
        let clean = |v: f32| if v.is_finite() { f64::from(v) } else { 0.0 };
        State {
            qpos: q,
            delta: delta.iter().map(|&v| clean(v)).collect(),
            offsets: offsets.iter().map(|&v| clean(v)).collect(),
        }
    }

    /// Label rows: the targets, their weights and the stop-gradient LM solution (zeros
    /// without it; a missing target gets weight 0).
    fn labels(&self, targets: &[Targets], states: Option<&[State]>) -> Result<Tensor, TrainError> {
        let (nq, ng, nm) = (self.lm.nq, self.lm.ng, self.lm.nm());
        let mut labels = Vec::with_capacity(targets.len() * self.lm.lab_w());
        for (i, t) in targets.iter().enumerate() {
            let ok: Vec<bool> =
                t.positions.iter().zip(&t.weights).map(|(p, &w)| w > 0.0 && p.iter().all(|v| v.is_finite())).collect();
            for (p, &ok) in t.positions.iter().zip(&ok) {
                labels.extend(p.iter().map(|&v| if ok { v as f32 } else { 0.0 }));
            }
            labels.extend(t.weights.iter().zip(&ok).map(|(&w, &ok)| if ok { w as f32 } else { 0.0 }));
            match states {
                Some(s) => {
                    let st = &s[i];
                    labels.extend(st.qpos.iter().map(|&v| v as f32));
                    labels.extend(st.delta.iter().map(|&v| v as f32));
                    labels.extend(
                        self.lm
                            .marker_sites
                            .iter()
                            .flat_map(|&s| st.offsets[3 * s..3 * s + 3].iter().map(|&v| v as f32)),
                    );
                }
                None => labels.extend(std::iter::repeat_n(0.0f32, nq + ng + 3 * nm)),
            }
        }
        Ok(Tensor::from_f32(&self.gpu, &[targets.len(), self.lm.lab_w()], &labels)?)
    }

    /// Records FK, the loss and the backward of one forward; returns the per-person terms
    /// `[B, NTERMS]` and one gradient per parameter (the batch mean's).
    fn record_grads(
        &self,
        batch: &mut Batch,
        fw: Forward,
        labels: &Tensor,
    ) -> Result<(Tensor, Vec<Tensor>), TrainError> {
        let w = self.cfg.loss_weights();
        let Forward { mut tape, net, scale, offsets, qpos, params } = fw;
        let b = qpos.dim(0);
        let off_sites = self.site_offsets(batch, tape.value(offsets))?;
        let delta = tape.value(scale).clone();
        let inp = fkgpu::Inputs { qpos: &qpos, delta: Some(&delta), offsets: Some(&off_sites) };
        let fk = fkgpu::forward(batch, &self.gm, &inp)?;
        let pred = ops::concat(batch, &[&qpos, tape.value(net), &delta, tape.value(offsets)], 1)?;
        let out = distill::record_loss(batch, &self.lm, &w, &self.table, &fk.site_xpos, &pred, labels)?;
        let total = ops::slice(batch, &out.terms, 1, distill::NTERMS as usize - 1, 1)?;
        let terms = out.terms.clone();
        let node = distill::DistillBackward {
            lm: self.lm.clone(),
            table: self.table.clone(),
            gm: self.gm.clone(),
            fk: [qpos, delta, off_sites],
            pred,
            out,
        };
        let loss = tape.record(&[net, scale, offsets], total, node);
        let seed = Tensor::from_f32(&self.gpu, &[b, 1], &vec![1.0 / b as f32; b])?;
        let grads = tape.backward(batch, loss, seed)?;
        let mut gs = Vec::with_capacity(params.len());
        for (p, v) in self.params.iter().zip(&params) {
            let g = grads.get(*v).ok_or_else(|| TrainError::Config {
                what: "head",
                detail: format!("no gradient reaches `{}`", p.name),
            })?;
            gs.push(g.clone());
        }
        Ok((terms, gs))
    }

    /// The batch-mean loss of `rows` of `data` against fixed pseudo-labels `states` (`None`:
    /// none) and its gradient with respect to every parameter, by name, without an update: for
    /// gradient checks.
    pub fn gradients(
        &self,
        data: &DistillSet,
        rows: &[usize],
        states: Option<&[State]>,
    ) -> Result<(f64, Vec<NamedGrad>), TrainError> {
        let (tok, mp) = self.upload_rows(data, rows)?;
        let labels = self.labels(&self.targets(data, rows), states)?;
        let mut batch = Batch::new(&self.gpu);
        let fw = self.forward(&mut batch, tok, mp)?;
        let (terms, gs) = self.record_grads(&mut batch, fw, &labels)?;
        batch.submit();
        let tv = terms.read_f32()?;
        let nt = distill::NTERMS as usize;
        let loss = (0..rows.len()).map(|r| f64::from(tv[r * nt + nt - 1])).sum::<f64>() / rows.len() as f64;
        let mut out = Vec::with_capacity(gs.len());
        for (p, g) in self.params.iter().zip(gs) {
            out.push((p.name.clone(), g.read_f32()?));
        }
        Ok((loss, out))
    }

    /// One optimiser step on the next batch of `data`.
    pub fn step(&mut self, data: &DistillSet) -> Result<StepLog, TrainError> {
        if data.n != self.rows {
            return Err(TrainError::Data(format!(
                "the run was set up for {} rows, the data has {}",
                self.rows, data.n
            )));
        }
        let step = self.step + 1;
        let t0 = Instant::now();
        let rows = self.next_rows();
        let b = rows.len();
        let (tok, mp) = self.upload_rows(data, &rows)?;
        let mut batch = Batch::new(&self.gpu);
        let fw = self.forward(&mut batch, tok, mp)?;
        batch.submit();
        let targets = self.targets(data, &rows);
        let warm = step > self.cfg.cold_warm_step;
        let (nq, ng, nm) = (self.lm.nq, self.lm.ng, self.lm.nm());
        let t_ik = Instant::now();
        let sols = if self.cfg.no_ik {
            None
        } else {
            let starts: Vec<State> = if warm {
                let (q, d, o) =
                    (fw.qpos.read_f32()?, fw.tape.value(fw.scale).read_f32()?, fw.tape.value(fw.offsets).read_f32()?);
                (0..b)
                    .map(|i| {
                        self.state_of(
                            &q[i * nq..(i + 1) * nq],
                            &d[i * ng..(i + 1) * ng],
                            &o[i * 3 * nm..(i + 1) * 3 * nm],
                        )
                    })
                    .collect()
            } else {
                (0..b).map(|_| self.ik.neutral()).collect()
            };
            let problems: Vec<(Targets, State)> = targets.iter().cloned().zip(starts).collect();
            Some(self.solve(warm, &problems)?)
        };
        let ik_seconds = t_ik.elapsed().as_secs_f64();
        let states: Option<Vec<State>> = sols.as_ref().map(|s| s.iter().map(|x| x.state.clone()).collect());
        let labels = self.labels(&targets, states.as_deref())?;
        let lr = adam::schedule(self.cfg.lr, self.cfg.warmup, self.cfg.steps, self.cfg.floor, step) as f32;
        let mut batch = Batch::new(&self.gpu);
        let (terms, gs) = self.record_grads(&mut batch, fw, &labels)?;
        let refs: Vec<&Tensor> = gs.iter().collect();
        let norm2 = adam::norm2(&mut batch, &refs)?;
        batch.submit();
        // The update waits for the loss: a non-finite step is refused before it touches the head.
        let tv = terms.read_f32()?;
        let nt = distill::NTERMS as usize;
        let mean = |i: usize| (0..b).map(|r| f64::from(tv[r * nt + i])).sum::<f64>() / b as f64;
        let loss = mean(nt - 1);
        if !loss.is_finite() {
            return Err(TrainError::NonFinite { step, value: loss });
        }
        let grad_norm = f64::from(norm2.read_f32()?[0]).sqrt();
        let mut batch = Batch::new(&self.gpu);
        for (p, g) in self.params.iter().zip(&gs) {
            adam::step(&mut batch, &self.cfg.adam, lr, step, &p.w, g, &p.m, &p.v, &norm2)?;
        }
        batch.submit();
        self.gpu.sync()?;
        self.step = step;
        let terms: [f64; 9] = std::array::from_fn(mean);
        let ik_rms = sols.as_ref().map_or(f64::NAN, |s| s.iter().map(|x| x.rms).sum::<f64>() / s.len() as f64);
        let total_s = t0.elapsed().as_secs_f64();
        Ok(StepLog {
            step,
            lr: f64::from(lr),
            terms,
            loss,
            head_rms: terms[0].sqrt(),
            ik_rms,
            warm,
            grad_norm,
            ik_seconds,
            head_seconds: total_s - ik_seconds,
        })
    }

    /// The head's marker RMS error (metres, over every weighted marker of every row) on `data`,
    /// without the LM: what the head alone gives at inference.
    pub fn marker_rms(&self, data: &DistillSet) -> Result<f64, TrainError> {
        let nm = self.lm.nm();
        let (mut se, mut wsum) = (0.0f64, 0.0f64);
        for chunk in (0..data.n).collect::<Vec<_>>().chunks(256) {
            let (tok, mp) = self.upload_rows(data, chunk)?;
            let mut batch = Batch::new(&self.gpu);
            let fw = self.forward(&mut batch, tok, mp)?;
            let off = self.site_offsets(&mut batch, fw.tape.value(fw.offsets))?;
            let inp = fkgpu::Inputs { qpos: &fw.qpos, delta: Some(fw.tape.value(fw.scale)), offsets: Some(&off) };
            let fk = fkgpu::forward(&mut batch, &self.gm, &inp)?;
            batch.submit();
            let sites = fk.site_xpos.read_f32()?;
            for (i, &r) in chunk.iter().enumerate() {
                for k in 0..nm {
                    let w = f64::from(data.target_weight[r * nm + k]);
                    if w.is_nan() || w <= 0.0 {
                        continue;
                    }
                    let s = self.lm.marker_sites[k];
                    for c in 0..3 {
                        let d = f64::from(sites[(i * self.lm.nsite + s) * 3 + c])
                            - f64::from(data.targets[(r * nm + k) * 3 + c]);
                        se += w * d * d;
                    }
                    wsum += w;
                }
            }
        }
        Ok((se / wsum.max(1e-300)).sqrt())
    }

    /// The head's prediction for every row of `data` as B3D-99 states (locked coordinates
    /// held, quaternions normalised, offsets per site).
    pub fn predict(&self, data: &DistillSet) -> Result<Vec<State>, TrainError> {
        let (nq, ng, nm) = (self.lm.nq, self.lm.ng, self.lm.nm());
        let mut out = Vec::with_capacity(data.n);
        for chunk in (0..data.n).collect::<Vec<_>>().chunks(256) {
            let (tok, mp) = self.upload_rows(data, chunk)?;
            let mut batch = Batch::new(&self.gpu);
            let fw = self.forward(&mut batch, tok, mp)?;
            batch.submit();
            let (q, d, o) =
                (fw.qpos.read_f32()?, fw.tape.value(fw.scale).read_f32()?, fw.tape.value(fw.offsets).read_f32()?);
            for i in 0..chunk.len() {
                out.push(self.state_of(
                    &q[i * nq..(i + 1) * nq],
                    &d[i * ng..(i + 1) * ng],
                    &o[i * 3 * nm..(i + 1) * 3 * nm],
                ));
            }
        }
        Ok(out)
    }

    /// The head's current weights, read back.
    pub fn weights(&self) -> Result<HeadWeights, TrainError> {
        let mut vals = Vec::with_capacity(self.params.len());
        for p in &self.params {
            vals.push(p.w.read_f32()?);
        }
        let lin = |k: usize, vals: &mut Vec<Vec<f32>>| -> Linear {
            let s = &self.params[2 * k].shape;
            Linear {
                out: s[0],
                inp: s[1],
                weight: std::mem::take(&mut vals[2 * k]),
                bias: std::mem::take(&mut vals[2 * k + 1]),
            }
        };
        let mhr_proj = lin(0, &mut vals);
        let mut mlp = |k: usize| Mlp { l0: lin(k, &mut vals), l2: lin(k + 1, &mut vals) };
        let (qpos, scale, offset) = (mlp(1), mlp(3), mlp(5));
        let w = HeadWeights { cfg: self.head_cfg, mhr_proj, qpos, scale, offset };
        w.check()?;
        Ok(w)
    }
}
