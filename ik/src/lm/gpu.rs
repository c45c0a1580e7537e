//! The batched GPU solver: many independent problems per dispatch, every LM iteration of every
//! stage recorded into one command buffer (kernel `shaders/lm.wgsl`, FK generated per model).
//! Same algorithm as [`super::cpu`], in f32. Each step is its own pipeline (see the shader's
//! header), natively compiled in parallel, and the FK walks the tree from tables.

use std::hash::{Hash, Hasher};
use std::sync::Arc;

use b3d_engine::wgpu::ComputePipeline;

use b3d_engine::batch::{grid, Batch};
use b3d_engine::contract::{Contract, WgslStruct};
use b3d_engine::registry::{Defines, Kernel};
use b3d_engine::{DType, EngineError, Gpu, Tensor};

use super::cpu::{IkModel, LmError};
use super::{Config, Solution, State, Targets};
use crate::fk::codegen::{self, LmLayout, Variant};

use crate::mjcf::JointType;

// Checked: the solver's loops index the scratch and tables with runtime indices whose bounds
// come from tables the host builds, so keep the runtime's bounds checks.
const KERNEL: Kernel = Kernel {
    name: "lm",
    source: include_str!("../../../shaders/lm.wgsl"),
    includes: &[<Params as WgslStruct>::WGSL, LM_WGSL, crate::fk::gpu::SCALE_WGSL, crate::fk::gpu::QUAT],
    unchecked: false,
};

b3d_engine::wgsl_consts! {
    /// Every number the LM host and `shaders/lm.wgsl` must agree on, as WGSL constants.
    LM_WGSL;
    /// Problems per workgroup.
    PROBLEMS_PER_WG: u32 = 16;
    /// Invocations per problem in the cooperative assembly and factorisation.
    COOP_WG: u32 = 64;
    /// `frames` of the state (the first step of an iteration).
    MODE_BUILD: u32 = 0;
    /// `frames` of the trial.
    MODE_ACCEPT: u32 = 1;
    /// Joint table kind of a free joint ([`JointType::Free`]).
    JOINT_FREE: u32 = 0;
    /// Joint table kind of a ball joint.
    JOINT_BALL: u32 = 1;
    /// Joint table kind of a slide joint.
    JOINT_SLIDE: u32 = 2;
    /// Joint table kind of a hinge joint.
    JOINT_HINGE: u32 = 3;
    /// Words per joint in the joint table: kind, qpos address, DOF address, limited.
    JOINT_WORDS: u32 = 4;
    /// Body flag: the body hangs on a free joint.
    FLAG_FREE: u32 = 1;
    /// Column entry bit of a scale-group column.
    ENTRY_SCALE_BIT: u32 = 0x10000;
    /// Column entry mask of the column index.
    ENTRY_COL_MASK: u32 = 0xffff;
    /// Column entry shift of the DOF or group id.
    ENTRY_ID_SHIFT: u32 = 17;
    /// Column map value of a DOF fixed in the stage.
    NONE: u32 = 0xffffffff;
    /// Control floats per problem.
    CONTROL_WORDS: u32 = 8;
    /// Control slot: the damping λ.
    CTL_LAMBDA: u32 = 0;
    /// Control slot: the state's cost.
    CTL_COST: u32 = 1;
    /// Control slot: the damped system factorised (the trial is valid).
    CTL_TRIAL_OK: u32 = 2;
    /// Control slot: the stage is done (converged or λ ran away).
    CTL_DONE: u32 = 3;
    /// Control slot: accepted steps.
    CTL_ACCEPTED: u32 = 4;
    /// Control slot: the trial's cost.
    CTL_TRIAL_COST: u32 = 5;
}

// The joint table stores `JointType` discriminants.
const _: () = assert!(
    JointType::Free as u32 == JOINT_FREE
        && JointType::Ball as u32 == JOINT_BALL
        && JointType::Slide as u32 == JOINT_SLIDE
        && JointType::Hinge as u32 == JOINT_HINGE
);
// Column and id fields of an entry must not overlap the scale bit.
const _: () = assert!(ENTRY_COL_MASK < ENTRY_SCALE_BIT && ENTRY_SCALE_BIT < 1 << ENTRY_ID_SHIFT);

b3d_engine::gpu_struct! {
    struct Params {
        batch: u32,
        mode: u32,
        first: u32,
        np: u32,
        ndof_cols: u32,
        scale_on: u32,
        offsets_on: u32,
        stage: u32,
        damping: f32,
        w_scale: f32,
        w_offset: f32,
        w_limit: f32,
        tolerance: f32,
        k0: u32,
        k1: u32,
        r0: u32,
        r1: u32,
        /// Whether this factorisation chunk is the last (it then substitutes and steps).
        last: u32,
        /// Where the coordinate prior's entries start in `tables` (see `shaders/lm.wgsl`).
        prior_at: u32,
        /// Entries of the coordinate prior.
        prior_n: u32,
    }
}

/// Loop iterations one dispatch of a problem may run: llvmpipe stops every loop of an
/// invocation after 65535 in all (Mesa's `LP_MAX_TGSI_LOOP_ITERATIONS`), so the assembly, the
/// Schur elimination and the factorisation are cut into chunks below that, with a margin for
/// the loops around them.
const LOOP_BUDGET: usize = 40_000;

/// Most entries of a coordinate prior: the objective and the prior step loop over them once per
/// dispatch, inside the loops of the FK and the markers, so they must stay a small part of
/// [`LOOP_BUDGET`] (a dense coupling of every B3D-99 hinge would be ~2500).
const MAX_PRIOR_ENTRIES: usize = 4096;

/// The size of the fewest equal parts of `n` items with at most `most` in each (the last part
/// may be smaller by less than the number of parts).
fn equal_parts(n: usize, most: usize) -> usize {
    n.div_ceil(n.div_ceil(most.max(1)).max(1)).max(1)
}

/// Consecutive ranges of `costs` whose sums stay within `budget` (one item may exceed it).
fn chunks(costs: &[usize], budget: usize) -> Vec<(u32, u32)> {
    let mut out = Vec::new();
    let (mut start, mut sum) = (0usize, 0usize);
    for (i, &c) in costs.iter().enumerate() {
        if sum + c > budget && i > start {
            out.push((start as u32, i as u32));
            start = i;
            sum = 0;
        }
        sum += c;
    }
    if start < costs.len() {
        out.push((start as u32, costs.len() as u32));
    }
    out
}

/// Errors of the GPU solver.
#[derive(Debug, thiserror::Error)]
pub enum GpuLmError {
    /// Bad problem input.
    #[error(transparent)]
    Input(#[from] LmError),
    /// Bad input of one problem of a batch (the CPU solver's checks, with the problem index).
    #[error("problem {index}: {error}")]
    Problem {
        /// Problem index in the batch.
        index: usize,
        /// What the CPU solver's validation refused.
        error: LmError,
    },
    /// A finite input that the f32 kernel cannot hold (it would become infinite).
    #[error("problem {index}: {item} = {value:e} does not fit in f32")]
    NotF32 {
        /// Problem index in the batch.
        index: usize,
        /// The element, e.g. "qpos[3]" or "target 5 position".
        item: String,
        /// The value.
        value: f64,
    },
    /// A GPU failure.
    #[error(transparent)]
    Engine(#[from] EngineError),
}

struct StageTable {
    offset: u32,
    ndof_cols: u32,
    np: u32,
    /// Marker chunks of the assembly dispatches.
    markers: Vec<(u32, u32)>,
    /// Row chunks of the factorisation.
    rows: Vec<(u32, u32)>,
}

/// A model and schedule prepared for batched GPU solves.
pub struct GpuSolver {
    ik: IkModel,
    cfg: Config,
    tables: Tensor,
    consts: Tensor,
    stages: Vec<StageTable>,
    kmax: usize,
    key: String,
    prior_at: u32,
    prior_n: u32,
    fk_at: u32,
    unrolled: bool,
    mapping: ProblemMapping,
}

fn stage_dofs(ik: &IkModel, s: &super::Stage) -> Vec<usize> {
    let m = &ik.model;
    let mut out = Vec::new();
    for j in &m.joints {
        for d in j.dof_adr..j.dof_adr + j.nv() {
            let hand = ik.hand_dofs.contains(&d);
            let take = if j.kind == JointType::Free {
                s.root
            } else if hand {
                s.hands
            } else {
                s.body
            };
            if take && !ik.locked_dofs.contains(&d) {
                out.push(d);
            }
        }
    }
    out
}

/// The host-side tables of a solver, before upload.
struct Prepared {
    tables: Vec<u32>,
    consts: Vec<f32>,
    stages: Vec<StageTable>,
    kmax: usize,
    key: String,
    prior_at: u32,
    prior_n: u32,
    fk_at: u32,
}

/// The LM kernel's build for `ik` under `cfg`'s stages, for the contract test.
pub fn contract(ik: &IkModel, cfg: &Config) -> Result<Contract, GpuLmError> {
    let prep = prepare(ik, cfg)?;
    let mut build = key_of(&prep.key, false);
    build.extend(generated(ik, prep.kmax, prep.fk_at, false));
    let mut entries = ENTRIES.to_vec();
    entries.extend(COOP_ENTRIES.iter().filter(|e| !ENTRIES.contains(e)));
    Ok(Contract { kernel: KERNEL, entries, builds: vec![build], structs: vec![Params::layout()] })
}

/// The entry points of one invocation per problem, in [`Pipelines`] order.
const ENTRIES: [&str; 6] = ["frames", "build", "assemble", "priors", "solve", "accept"];

/// The same with one workgroup per problem for the assembly and the factorisation.
const COOP_ENTRIES: [&str; 6] = ["frames", "build", "assemble_coop", "priors", "solve_coop", "accept"];

/// How the solver maps problems onto the device.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ProblemMapping {
    /// One invocation per problem, 16 problems a workgroup: a software adapter runs a workgroup
    /// on one thread with the invocations as SIMD lanes, so this is what keeps it busy.
    Invocation,
    /// One 64-invocation workgroup per problem for the assembly and the Cholesky (the other
    /// steps stay one invocation per problem): a discrete GPU then has a batch's worth of
    /// workgroups in flight instead of a few, and no thread walks a whole H alone.
    Workgroup,
}

impl ProblemMapping {
    /// The mapping for an adapter: [`Workgroup`](Self::Workgroup) on hardware GPUs (discrete,
    /// integrated, virtual), [`Invocation`](Self::Invocation) on CPU and unknown adapters.
    pub fn for_adapter(device_type: b3d_engine::wgpu::DeviceType) -> Self {
        use b3d_engine::wgpu::DeviceType as D;
        match device_type {
            D::DiscreteGpu | D::IntegratedGpu | D::VirtualGpu => ProblemMapping::Workgroup,
            D::Cpu | D::Other => ProblemMapping::Invocation,
        }
    }
}

/// The cache key of the kernel's build: the model's hash and which FK it runs.
fn key_of(model: &str, unrolled: bool) -> Defines {
    vec![("MODEL", model.to_string()), ("UNROLLED", (unrolled as u32).to_string())]
}

/// The six pipelines of one model, in [`ENTRIES`] order.
struct Pipelines {
    frames: Arc<ComputePipeline>,
    build: Arc<ComputePipeline>,
    assemble: Arc<ComputePipeline>,
    priors: Arc<ComputePipeline>,
    solve: Arc<ComputePipeline>,
    accept: Arc<ComputePipeline>,
}

impl Pipelines {
    fn of(&self, step: Step) -> &Arc<ComputePipeline> {
        match step {
            Step::Frames | Step::TrialFrames => &self.frames,
            Step::Build => &self.build,
            Step::Assemble => &self.assemble,
            Step::Priors => &self.priors,
            Step::Solve => &self.solve,
            Step::Accept => &self.accept,
        }
    }
}

/// One dispatch kind of an LM iteration, in recording order (see `shaders/lm.wgsl`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Step {
    /// FK of the state.
    Frames,
    /// The state's cost and the residual-Jacobian columns.
    Build,
    /// JᵀJ and Jᵀr of a chunk of markers (and their offsets eliminated where they are fitted).
    Assemble,
    /// Limit, scale and coordinate priors and the damping.
    Priors,
    /// Cholesky of a chunk of rows (the last also substitutes and forms the trial).
    Solve,
    /// FK of the trial.
    TrialFrames,
    /// The trial's cost; keep or reject it.
    Accept,
}

impl Step {
    /// Every step, in recording order.
    pub const ALL: [Step; 7] =
        [Step::Frames, Step::Build, Step::Assemble, Step::Priors, Step::Solve, Step::TrialFrames, Step::Accept];
    /// The step's name in reports (its entry point, `trial_frames` for the trial's FK).
    pub fn name(self) -> &'static str {
        match self {
            Step::Frames => "frames",
            Step::Build => "build",
            Step::Assemble => "assemble",
            Step::Priors => "priors",
            Step::Solve => "solve",
            Step::TrialFrames => "trial_frames",
            Step::Accept => "accept",
        }
    }
}

/// Time the device spent in one step kind over the profiled iterations (see
/// [`GpuSolver::profile`]).
#[derive(Debug, Clone)]
pub struct StepTime {
    /// The step.
    pub step: Step,
    /// Dispatches of it.
    pub dispatches: usize,
    /// Wall time of those dispatches, each submitted alone and waited for.
    pub time: std::time::Duration,
}

/// One upload of a batch: the buffers every dispatch binds, and its workgroup grid.
struct Uploaded {
    states: Tensor,
    targets: Tensor,
    control: Tensor,
    scratch: Tensor,
    groups: [u32; 3],
    /// One workgroup per problem (the cooperative steps).
    coop_groups: [u32; 3],
}

/// The model-specific WGSL values: the sizes, the scratch layout and where the FK's tables start
/// (the kernel walks the tree from tables; the unrolled body text is not used).
fn generated(ik: &IkModel, kmax: usize, fk_at: u32, unrolled: bool) -> Defines {
    let m = &ik.model;
    let l = LmLayout::of(m);
    let mut d: Defines = codegen::defines(m, &ik.scale, Variant::LmFrames)
        .into_iter()
        .map(|(k, v)| if k == "BODY" { ("FK", if unrolled { v } else { String::new() }) } else { (k, v) })
        .collect();
    d.push(("UNROLLED_FK", (unrolled as u32).to_string()));
    d.extend([
        ("NMARK", ik.nmarkers().to_string()),
        ("NJNT", m.joints.len().to_string()),
        ("KMAX", kmax.to_string()),
        ("PMAX", (m.nv + ik.scale.ngroups()).to_string()),
        ("L_DOF", l.dof.to_string()),
        ("L_SITE", l.site.to_string()),
        ("L_ROT", l.rot.to_string()),
        ("L_LINK", l.link.to_string()),
        ("L_SLOC", l.sloc.to_string()),
        ("L_XPOS", l.xpos.to_string()),
        ("L_XQUAT", l.xquat.to_string()),
        ("L_LEN", l.len.to_string()),
        ("T_FK", fk_at.to_string()),
    ]);
    d
}

/// The tables of `ik` for the stages of `cfg` (see the layout comment in `shaders/lm.wgsl`).
fn prepare(ik: &IkModel, cfg: &Config) -> Result<Prepared, GpuLmError> {
    let m = &ik.model;
    let (nm, nb, nv, ng) = (ik.nmarkers(), m.bodies.len(), m.nv, ik.scale.ngroups());
    if ng > 16 || nv + ng > ENTRY_COL_MASK as usize {
        return Err(EngineError::Invalid {
            op: "lm",
            detail: format!("{ng} groups / {nv} DOFs exceed the kernel's packing"),
        }
        .into());
    }
    let mut t: Vec<u32> = Vec::new();
    t.extend(ik.marker_sites.iter().map(|&s| s as u32));
    t.extend(m.sites.iter().map(|s| s.body as u32));
    t.extend(m.bodies.iter().map(|b| b.parent as u32));
    t.extend((0..nb).map(|b| ik.scale.groups_of(b).iter().fold(0u32, |a, &g| a | (1 << g))));
    let free = |b: usize| m.bodies[b].jnt_num == 1 && m.joints[m.bodies[b].jnt_adr].kind == JointType::Free;
    t.extend((0..nb).map(|b| if free(b) { FLAG_FREE } else { 0 }));
    for j in &m.joints {
        // JOINT_WORDS words.
        t.extend([j.kind as u32, j.qpos_adr as u32, j.dof_adr as u32, (j.limited && j.kind != JointType::Free) as u32]);
    }
    // Chains: the site's body and its ancestors (world excluded).
    let chain = |k: usize| {
        let mut v = Vec::new();
        let mut b = m.sites[ik.marker_sites[k]].body;
        while b != 0 {
            v.push(b);
            b = m.bodies[b].parent;
        }
        v
    };
    // Host-side only: the kernel sums scale columns per body (`chain_sums` in the shader).
    let chains: Vec<Vec<usize>> = (0..nm).map(chain).collect();
    // The FK's tree (see T_FK in shaders/lm.wgsl): f32 values as their bits. Before the stage
    // tables, so its offset depends only on what the pipeline's key hashes (model, markers).
    let fk_at = t.len() as u32;
    let f = |x: f64| (x as f32).to_bits();
    for b in &m.bodies {
        t.extend([b.jnt_adr as u32, b.jnt_num as u32]);
        t.extend(b.pos.iter().chain(&b.quat).map(|&x| f(x)));
    }
    for j in &m.joints {
        t.extend(j.axis.iter().chain(&j.pos).chain([&j.ref_]).map(|&x| f(x)));
    }
    for s in &m.sites {
        t.extend(s.pos.iter().map(|&x| f(x)));
    }
    let hand = ik.hand_markers();
    let dof_body: Vec<usize> = (0..nv)
        .map(|d| m.joints.iter().find(|j| j.dof_adr <= d && d < j.dof_adr + j.nv()).map_or(0, |j| j.body))
        .collect();
    // Per marker, its nonzero columns in a stage: the chain's DOFs, then the scale groups.
    let entries_of = |s: &super::Stage, dofs: &[usize], colmap: &[u32]| -> Vec<Vec<u32>> {
        chains
            .iter()
            .enumerate()
            .map(|(k, ch)| {
                let mut e = Vec::new();
                for &d in dofs {
                    if ch.contains(&dof_body[d]) {
                        e.push(colmap[d] | ((d as u32) << ENTRY_ID_SHIFT));
                    }
                }
                if s.scale {
                    let sb = m.sites[ik.marker_sites[k]].body;
                    let mut bodies = vec![sb];
                    bodies.extend(
                        ch.iter().filter(|&&c| !free(c) && m.bodies[c].parent != 0).map(|&c| m.bodies[c].parent),
                    );
                    for g in 0..ng {
                        if bodies.iter().any(|&b| ik.scale.groups_of(b).contains(&g)) {
                            e.push((dofs.len() + g) as u32 | ENTRY_SCALE_BIT | ((g as u32) << ENTRY_ID_SHIFT));
                        }
                    }
                }
                e
            })
            .collect()
    };
    let colmap_of = |dofs: &[usize]| {
        let mut colmap = vec![NONE; nv];
        for (c, &d) in dofs.iter().enumerate() {
            colmap[d] = c as u32;
        }
        colmap
    };
    // The column bound is that of a stage freeing everything, so one compiled kernel
    // serves every schedule on this model.
    let all = super::Stage { iterations: 0, root: true, body: true, hands: true, scale: true, offsets: true };
    let all_dofs = stage_dofs(ik, &all);
    let kmax = entries_of(&all, &all_dofs, &colmap_of(&all_dofs)).iter().map(Vec::len).max().unwrap_or(0).max(1);
    let mut stages = Vec::new();
    for s in &cfg.stages {
        let offset = t.len() as u32;
        let dofs = stage_dofs(ik, s);
        let colmap = colmap_of(&dofs);
        t.extend(&colmap);
        // As on the CPU: markers moved by frozen hand joints sit out the stage.
        t.extend((0..nm).map(|k| (s.hands || !hand[k]) as u32));
        let entries = entries_of(s, &dofs, &colmap);
        let mut at = 0u32;
        for e in &entries {
            t.push(at);
            at += e.len() as u32;
        }
        t.push(at);
        for e in &entries {
            t.extend(e);
        }
        let np = dofs.len() + if s.scale { ng } else { 0 };
        // Loop iterations: a marker's lower-triangle pairs; a tile row's inner products (tile
        // row A runs A tiles of 4B products each and its diagonal tile's 4A, see `factor_rows`).
        let mcost: Vec<usize> = entries.iter().map(|e| e.len() * (e.len() + 3) / 2 + 1).collect();
        let mut rcost: Vec<usize> = (0..np.div_ceil(4)).map(|a| 2 * a * a + 3 * a + 2).collect();
        // The substitution and the trial state ride with the last rows.
        rcost.push(np * np + 6 * m.joints.len() + nm * (kmax + 1) + 3 * m.sites.len());
        stages.push(StageTable {
            offset,
            ndof_cols: dofs.len() as u32,
            np: np as u32,
            markers: chunks(&mcost, LOOP_BUDGET),
            rows: chunks(&rcost, LOOP_BUDGET)
                .into_iter()
                .map(|(a, b)| (4 * a, (4 * b).min(4 * np.div_ceil(4) as u32)))
                .collect(),
        });
    }
    let mut consts: Vec<f32> = m.joints.iter().flat_map(|j| [j.range[0] as f32, j.range[1] as f32]).collect();
    // The coordinate prior (ik/src/lm/prior.rs): per entry its two DOFs and their qpos
    // addresses in `tables`, its value and the two targets in `consts`.
    let pr = &ik.prior;
    if pr.entries.len() > MAX_PRIOR_ENTRIES {
        return Err(EngineError::Invalid {
            op: "lm",
            detail: format!(
                "a coordinate prior of {} entries exceeds the kernel's {MAX_PRIOR_ENTRIES}",
                pr.entries.len()
            ),
        }
        .into());
    }
    let prior_at = t.len() as u32;
    for e in &pr.entries {
        t.extend([e.a, e.b, pr.qpos_of[e.a], pr.qpos_of[e.b]].map(|v| v as u32));
        consts.extend([e.v as f32, pr.target[e.a] as f32, pr.target[e.b] as f32]);
    }
    let mut h = std::collections::hash_map::DefaultHasher::new();
    format!("{:?}{:?}{:?}{kmax}", m, ik.scale, ik.marker_sites).hash(&mut h);
    let prior_n = pr.entries.len() as u32;
    Ok(Prepared { tables: t, consts, stages, kmax, key: format!("{:016x}", h.finish()), prior_at, prior_n, fk_at })
}

impl GpuSolver {
    /// The model the solver was built for (its tables depend on its markers, locks and prior).
    pub fn ik(&self) -> &IkModel {
        &self.ik
    }
    /// Prepares the tables of `ik` for the stages of `cfg`.
    pub fn new(gpu: &Gpu, ik: &IkModel, cfg: &Config) -> Result<Self, GpuLmError> {
        let Prepared { tables: t, consts, stages, kmax, key, prior_at, prior_n, fk_at } = prepare(ik, cfg)?;
        Ok(GpuSolver {
            ik: ik.clone(),
            cfg: cfg.clone(),
            tables: Tensor::from_u32(gpu, &[t.len()], &t)?,
            consts: Tensor::from_f32(gpu, &[consts.len().max(1)], if consts.is_empty() { &[0.0] } else { &consts })?,
            stages,
            kmax,
            key,
            prior_at,
            prior_n,
            fk_at,
            unrolled: false,
            mapping: ProblemMapping::for_adapter(gpu.info().device_type),
        })
    }

    /// The same solver running the FK unrolled per model (ik/src/fk/codegen.rs) instead of the
    /// table walk: the kernel before the compile-time work, for the benches' same-run ratios.
    pub fn with_unrolled_fk(mut self, unrolled: bool) -> Self {
        self.unrolled = unrolled;
        self
    }

    /// The same solver with problems mapped onto the device as `mapping` says (by default the
    /// adapter's, [`ProblemMapping::for_adapter`]); the tests run both on one adapter.
    pub fn with_mapping(mut self, mapping: ProblemMapping) -> Self {
        self.mapping = mapping;
        self
    }

    /// How this solver maps problems onto the device.
    pub fn mapping(&self) -> ProblemMapping {
        self.mapping
    }

    fn entries(&self) -> [&'static str; 6] {
        match self.mapping {
            ProblemMapping::Invocation => ENTRIES,
            ProblemMapping::Workgroup => COOP_ENTRIES,
        }
    }

    fn scratch_words(&self) -> usize {
        let m = &self.ik.model;
        let p = m.nv + self.ik.scale.ngroups();
        // As `SCRATCH` in the shader: vec4 words from the marker columns on (one word per
        // column), H padded to whole 4 × 4 tiles, then g, Δ, the diagonal share, the raw
        // scales and the per-body chain sums.
        let p4 = p.div_ceil(4) * 4;
        let cols = LmLayout::of(m).len.div_ceil(4) * 4;
        let nb = m.bodies.len();
        cols + self.ik.nmarkers() * self.kmax * 4
            + p4 * p4
            + 3 * p4
            + nb.div_ceil(4) * 4
            + 4 * nb * self.ik.scale.ngroups()
    }

    fn pipeline(&self, gpu: &Gpu, entry: &'static str) -> Result<Arc<ComputePipeline>, EngineError> {
        gpu.pipeline_generated(&KERNEL, entry, &key_of(&self.key, self.unrolled), || {
            generated(&self.ik, self.kmax, self.fk_at, self.unrolled)
        })
    }

    /// Builds (or fetches) the six pipelines; natively each on its own thread, since the
    /// driver's compile of one is independent of the others (docs/kernels.md, "Compile time").
    fn pipelines(&self, gpu: &Gpu) -> Result<Pipelines, EngineError> {
        #[cfg(not(target_arch = "wasm32"))]
        let built: Vec<Result<Arc<ComputePipeline>, EngineError>> = std::thread::scope(|sc| {
            let handles: Vec<_> = self.entries().iter().map(|&e| sc.spawn(move || self.pipeline(gpu, e))).collect();
            handles
                .into_iter()
                .zip(self.entries())
                .map(|(h, e)| {
                    h.join().unwrap_or_else(|_| {
                        Err(EngineError::Kernel {
                            kernel: format!("lm::{e}"),
                            message: "compile thread panicked".into(),
                        })
                    })
                })
                .collect()
        });
        #[cfg(target_arch = "wasm32")]
        let built: Vec<Result<Arc<ComputePipeline>, EngineError>> =
            self.entries().iter().map(|&e| self.pipeline(gpu, e)).collect();
        let mut it = built.into_iter();
        let mut next =
            || it.next().unwrap_or_else(|| Err(EngineError::Invalid { op: "lm", detail: "pipeline list".into() }));
        Ok(Pipelines {
            frames: next()?,
            build: next()?,
            assemble: next()?,
            priors: next()?,
            solve: next()?,
            accept: next()?,
        })
    }

    /// The final WGSL of the pipeline of `entry` (one of the shader's six), as the device gets it.
    pub fn kernel_text(&self, entry: &'static str) -> Result<String, GpuLmError> {
        let _ = entry; // one module serves every entry point
        let mut d = key_of(&self.key, self.unrolled);
        d.extend(generated(&self.ik, self.kmax, self.fk_at, self.unrolled));
        Ok(b3d_engine::registry::kernel_text(&KERNEL, &d, false)?)
    }

    /// Compiles the pipelines one after another and returns each one's build time, in the
    /// shader's entry-point order (for the compile-time bench; a device caches what it built, so
    /// only the first call on a device measures anything).
    #[cfg(not(target_arch = "wasm32"))]
    pub fn compile_times(&self, gpu: &Gpu) -> Result<Vec<(&'static str, std::time::Duration)>, GpuLmError> {
        self.entries()
            .iter()
            .map(|&e| {
                let t0 = std::time::Instant::now();
                self.pipeline(gpu, e)?;
                Ok((e, t0.elapsed()))
            })
            .collect()
    }

    /// Compiles the solver's pipelines now (otherwise the first solve does), and returns
    /// how long that took: what `fit` reports as compile time.
    #[cfg(not(target_arch = "wasm32"))]
    pub fn warm_up(&self, gpu: &Gpu) -> Result<std::time::Duration, GpuLmError> {
        let t0 = std::time::Instant::now();
        self.pipelines(gpu)?;
        Ok(t0.elapsed())
    }

    /// Solve every problem (targets and start state each) with the staged schedule, blocking.
    #[cfg(not(target_arch = "wasm32"))]
    pub fn solve(&self, gpu: &Gpu, problems: &[(Targets, State)]) -> Result<Vec<Solution>, GpuLmError> {
        pollster::block_on(self.solve_async(gpu, problems))
    }

    /// Solve every problem with the staged schedule; the read-back is awaited (browser-safe).
    pub async fn solve_async(&self, gpu: &Gpu, problems: &[(Targets, State)]) -> Result<Vec<Solution>, GpuLmError> {
        let m = &self.ik.model;
        let (ns, ng) = (m.sites.len(), self.ik.scale.ngroups());
        let sw = m.nq + ng + 3 * ns;
        for (index, (t, s)) in problems.iter().enumerate() {
            self.check(index, t, s)?;
        }
        let chunk = self.part_len(gpu, problems.len())?;
        let pipes = self.pipelines(gpu)?;
        let mut out = Vec::with_capacity(problems.len());
        for part in problems.chunks(chunk) {
            let n = part.len();
            let (states, targets) = self.pack(part);
            let bufs = self.upload(gpu, n, &states, &targets)?;
            let mut batch = Batch::new(gpu);
            for (si, s) in self.cfg.stages.iter().enumerate() {
                for it in 0..s.iterations {
                    for (step, p) in self.iteration(si, it, n) {
                        self.record(&mut batch, &pipes, &bufs, step, &p)?;
                    }
                }
            }
            batch.submit();
            let back = bufs.states.read_f32_async().await?;
            let control = bufs.control.read_f32_async().await?;
            let cw = CONTROL_WORDS as usize;
            for (i, (t, _)) in part.iter().enumerate() {
                let row = &back[i * 2 * sw..i * 2 * sw + sw];
                let state = State {
                    qpos: row[..m.nq].iter().map(|&v| v as f64).collect(),
                    delta: row[m.nq..m.nq + ng].iter().map(|&v| v as f64).collect(),
                    offsets: row[m.nq + ng..].iter().map(|&v| v as f64).collect(),
                };
                out.push(self.finish(t, state, control[i * cw + CTL_ACCEPTED as usize] as usize)?);
            }
        }
        Ok(out)
    }

    /// Problems per part of a batch of `n`: as many as one binding holds, the parts of equal
    /// size (a small last part would run every iteration nearly alone). One problem's scratch
    /// must fit a binding: refused here, by name and limit, before the kernel is compiled.
    fn part_len(&self, gpu: &Gpu, n: usize) -> Result<usize, GpuLmError> {
        let m = &self.ik.model;
        let sw = m.nq + self.ik.scale.ngroups() + 3 * m.sites.len();
        let per = (self.scratch_words() + 2 * sw + 4 * self.ik.nmarkers() + 8) * 4;
        let scratch_bytes = self.scratch_words() as u64 * 4;
        if n > 0 && scratch_bytes > gpu.max_binding() {
            return Err(EngineError::TooLarge {
                what: format!("LM scratch of one problem [{}]", self.scratch_words()),
                bytes: scratch_bytes,
                limit: gpu.max_binding(),
                kind: "storage binding",
            }
            .into());
        }
        Ok(equal_parts(n, ((gpu.max_binding() as usize) / per.max(1)).max(1)))
    }

    /// Refuses problem `index` as the CPU solver would (its checks on an empty schedule), or
    /// where a finite input overflows f32.
    fn check(&self, index: usize, t: &Targets, s: &State) -> Result<(), GpuLmError> {
        super::solve(&self.ik, &Config { stages: vec![], ..self.cfg.clone() }, t, s)
            .map_err(|error| GpuLmError::Problem { index, error })?;
        check_f32(index, t, s)
    }

    /// The upload rows of checked problems: each state twice (state, trial), and the targets
    /// with unusable markers zeroed (weight 0).
    fn pack(&self, part: &[(Targets, State)]) -> (Vec<f32>, Vec<f32>) {
        let m = &self.ik.model;
        let nm = self.ik.nmarkers();
        let mut states = Vec::new();
        let mut targets = Vec::with_capacity(part.len() * 4 * nm);
        for (t, s) in part {
            let mut st = s.clone();
            super::cpu::normalize_quats(m, &mut st.qpos);
            let row: Vec<f32> = st.qpos.iter().chain(&st.delta).chain(&st.offsets).map(|&v| v as f32).collect();
            states.extend(&row);
            states.extend(&row);
            for k in 0..nm {
                let p = t.positions[k];
                let w = t.weights[k];
                let ok = w > 0.0 && w.is_finite() && p.iter().all(|v| v.is_finite());
                targets.extend(if ok { [p[0] as f32, p[1] as f32, p[2] as f32, w as f32] } else { [0.0; 4] });
            }
        }
        (states, targets)
    }

    /// The device buffers of a batch of `n` problems (states twice: state and trial).
    fn upload(&self, gpu: &Gpu, n: usize, states: &[f32], targets: &[f32]) -> Result<Uploaded, GpuLmError> {
        let sw = states.len() / (2 * n).max(1);
        let cw = CONTROL_WORDS as usize;
        Ok(Uploaded {
            states: Tensor::from_f32(gpu, &[n, 2 * sw], states)?,
            targets: Tensor::from_f32(gpu, &[n, 4 * self.ik.nmarkers()], targets)?,
            control: Tensor::from_f32(gpu, &[n, cw], &vec![0.0; n * cw])?,
            scratch: Tensor::empty(gpu, &[n, self.scratch_words()], DType::F32)?,
            groups: grid(gpu, (n as u32).div_ceil(PROBLEMS_PER_WG)),
            coop_groups: grid(gpu, n as u32),
        })
    }

    /// The dispatches of iteration `it` of stage `si` on a batch of `n`, in order.
    fn iteration(&self, si: usize, it: usize, n: usize) -> Vec<(Step, Params)> {
        let (s, tab) = (&self.cfg.stages[si], &self.stages[si]);
        let base = Params {
            batch: n as u32,
            mode: MODE_BUILD,
            first: (it == 0) as u32,
            np: tab.np,
            ndof_cols: tab.ndof_cols,
            scale_on: s.scale as u32,
            offsets_on: s.offsets as u32,
            stage: tab.offset,
            damping: self.cfg.damping as f32,
            w_scale: self.cfg.w_scale as f32,
            w_offset: self.cfg.w_offset as f32,
            w_limit: self.cfg.w_limit as f32,
            tolerance: self.cfg.tolerance as f32,
            k0: 0,
            k1: 0,
            r0: 0,
            r1: 0,
            last: 0,
            prior_at: self.prior_at,
            prior_n: self.prior_n,
        };
        let mut plan = vec![(Step::Frames, base), (Step::Build, base)];
        if self.mapping == ProblemMapping::Workgroup {
            // Each invocation's share fits llvmpipe's loop budget in one dispatch.
            let (nm, np4) = (self.ik.nmarkers() as u32, tab.np.div_ceil(4) * 4);
            plan.push((Step::Assemble, Params { k0: 0, k1: nm, ..base }));
            plan.push((Step::Priors, base));
            plan.push((Step::Solve, Params { r0: 0, r1: np4, last: 1, ..base }));
        } else {
            plan.extend(tab.markers.iter().map(|&(k0, k1)| (Step::Assemble, Params { k0, k1, ..base })));
            plan.push((Step::Priors, base));
            let nr = tab.rows.len();
            plan.extend(
                tab.rows
                    .iter()
                    .enumerate()
                    .map(|(c, &(r0, r1))| (Step::Solve, Params { r0, r1, last: (c + 1 == nr) as u32, ..base })),
            );
        }
        let trial = Params { mode: MODE_ACCEPT, ..base };
        plan.push((Step::TrialFrames, trial));
        plan.push((Step::Accept, trial));
        plan
    }

    fn record(
        &self,
        batch: &mut Batch,
        pipes: &Pipelines,
        b: &Uploaded,
        step: Step,
        p: &Params,
    ) -> Result<(), GpuLmError> {
        let t = [
            ("states", &b.states),
            ("targets", &b.targets),
            ("control", &b.control),
            ("scratch", &b.scratch),
            ("tables", &self.tables),
            ("consts", &self.consts),
        ];
        let coop = self.mapping == ProblemMapping::Workgroup && matches!(step, Step::Assemble | Step::Solve);
        batch.dispatch(pipes.of(step), bytemuck::bytes_of(p), &t, if coop { b.coop_groups } else { b.groups })?;
        Ok(())
    }

    /// Where an LM iteration's time goes: runs the first `iterations` iterations of every stage
    /// on `problems`, each dispatch submitted alone and waited for, and sums the wall time per
    /// step kind (the per-dispatch breakdown of benches/lm.rs). The pipelines are compiled first,
    /// outside the timing.
    #[cfg(not(target_arch = "wasm32"))]
    pub fn profile(
        &self,
        gpu: &Gpu,
        problems: &[(Targets, State)],
        iterations: usize,
    ) -> Result<Vec<StepTime>, GpuLmError> {
        let pipes = self.pipelines(gpu)?;
        for (index, (t, s)) in problems.iter().enumerate() {
            self.check(index, t, s)?;
        }
        let mut out: Vec<StepTime> =
            Step::ALL.iter().map(|&step| StepTime { step, dispatches: 0, time: std::time::Duration::ZERO }).collect();
        // In the parts `solve` would run, one after another.
        for part in problems.chunks(self.part_len(gpu, problems.len())?) {
            let (states, targets) = self.pack(part);
            let n = part.len();
            let bufs = self.upload(gpu, n, &states, &targets)?;
            // One untimed iteration of each stage first: llvmpipe finishes a pipeline's compile
            // at its first dispatch.
            let mut warm = Batch::new(gpu);
            for si in 0..self.cfg.stages.len() {
                for (step, p) in self.iteration(si, 0, n) {
                    self.record(&mut warm, &pipes, &bufs, step, &p)?;
                }
            }
            warm.submit();
            gpu.sync()?;
            for (si, s) in self.cfg.stages.iter().enumerate() {
                for it in 0..s.iterations.min(iterations) {
                    for (step, p) in self.iteration(si, it, n) {
                        let t0 = std::time::Instant::now();
                        let mut batch = Batch::new(gpu);
                        self.record(&mut batch, &pipes, &bufs, step, &p)?;
                        batch.submit();
                        gpu.sync()?;
                        let row = &mut out[Step::ALL.iter().position(|&x| x == step).unwrap_or(0)];
                        row.dispatches += 1;
                        row.time += t0.elapsed();
                    }
                }
            }
        }
        Ok(out)
    }

    /// Residuals and the f64 cost of a final state (so GPU and CPU results read alike).
    fn finish(&self, t: &Targets, mut state: State, accepted: usize) -> Result<Solution, GpuLmError> {
        let m = &self.ik.model;
        super::cpu::normalize_quats(m, &mut state.qpos);
        let eval = super::solve(&self.ik, &Config { stages: vec![], ..self.cfg.clone() }, t, &state)?;
        Ok(Solution { accepted: vec![accepted], ..eval })
    }
}

/// Refuses finite inputs of problem `index` that overflow f32 (the CPU solver, in f64, takes
/// them; the kernel would see infinities). Masked targets are never uploaded, so not checked.
fn check_f32(index: usize, t: &Targets, s: &State) -> Result<(), GpuLmError> {
    let over = |v: f64| v.is_finite() && !(v as f32).is_finite();
    for (what, v) in [("qpos", &s.qpos), ("delta", &s.delta), ("offsets", &s.offsets)] {
        if let Some(i) = v.iter().position(|&x| over(x)) {
            return Err(GpuLmError::NotF32 { index, item: format!("{what}[{i}]"), value: v[i] });
        }
    }
    for (k, (p, &w)) in t.positions.iter().zip(&t.weights).enumerate() {
        let used = w > 0.0 && w.is_finite() && p.iter().all(|v| v.is_finite());
        if used {
            if over(w) {
                return Err(GpuLmError::NotF32 { index, item: format!("target {k} weight"), value: w });
            }
            if let Some(c) = p.iter().position(|&x| over(x)) {
                return Err(GpuLmError::NotF32 { index, item: format!("target {k} position[{c}]"), value: p[c] });
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn batches_split_into_equal_parts_that_fit() {
        for (n, most, want) in [(1024, 1000, 512), (1000, 1000, 1000), (10, 3, 3), (7, 1, 1), (1, 5, 1), (0, 5, 1)] {
            let part = equal_parts(n, most);
            assert_eq!(part, want, "{n} items, at most {most} a part");
            assert!(part <= most.max(1));
            if n > 0 {
                // No more parts than the fewest that fit, and the last not much smaller.
                assert_eq!(n.div_ceil(part), n.div_ceil(most));
                assert!(n - part * (n.div_ceil(part) - 1) + n.div_ceil(part) > part);
            }
        }
    }

    #[test]
    fn chunks_stay_within_the_loop_budget() {
        let costs = [5, 5, 5, 20, 1, 1];
        let c = chunks(&costs, 10);
        assert_eq!(c, vec![(0, 2), (2, 3), (3, 4), (4, 6)]);
    }
}
