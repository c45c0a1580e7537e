// Batched staged Levenberg–Marquardt IK, one invocation per problem (see ik/src/lm/mod.rs for
// the objective and ik/src/lm/cpu.rs for the f64 reference this mirrors step for step).
// Six entry points, each its own small pipeline; the host records, for every iteration, in one
// command buffer so no iteration waits on it:
//   frames   (mode MODE_BUILD)  → FK of the state into the scratch frames;
//   build                       → its cost, H and g cleared, each marker's residual-Jacobian
//                                 columns from the stored DOF frames;
//   assemble                    → JᵀJ, Jᵀr of a chunk of markers (one or more), their offset
//                                 blocks eliminated in stages that fit offsets;
//   priors                      → limit, scale and coordinate priors, damping;
//   solve                       → Cholesky of a chunk of rows; the last chunk → Δ → trial;
//   frames   (mode MODE_ACCEPT) → FK of the trial;
//   accept                      → the trial's cost, keep it if lower (λ · 0.3) or reject it
//                                 (λ · 10).
// Why separate pipelines and a table-driven FK (docs/kernels.md, "Compile time"): llvmpipe
// inlines every function into its entry point and compiles it at the first dispatch; one entry
// point holding the FK unrolled per model (ik/src/fk/codegen.rs, ~2000 straight-line stores) and
// all six steps took ≈ 90 s cold on a quiet machine, nearly all of it the unrolled FK.
// Why the chunks: llvmpipe ends every loop of an invocation once the loops together have run
// 65535 iterations (Mesa's LP_MAX_TGSI_LOOP_ITERATIONS, one budget per invocation), and one
// problem's assembly or factorisation needs more; the host splits them into dispatches that
// each stay well inside it (see ik/src/lm/gpu.rs `LOOP_BUDGET`).
//
// Per problem:
//   states:  [state | trial], each qpos (NQ), δ (NG), offsets (3·NSITE);
//   targets: NMARK × (x, y, z, w), w = 0 for a missing marker;
//   control: CONTROL_WORDS floats at the CTL_* slots (λ, cost of the state, trial valid, stage
//            done, accepted steps, trial cost), the rest 0;
//   scratch: FK frames (LM layout), marker columns (NMARK × KMAX × 3), H (P × P), g, Δ (P),
//            raw body scales (NBODY);
//   tables (u32, built by `GpuSolver::new` in ik/src/lm/gpu.rs): laid out as the T_* constants
//            below say.
// The parameter struct `Params` and the constants come from ik/src/lm/gpu.rs (gpu_struct! and
// wgsl_consts!), MIN_SCALE/MAX_SCALE from ik/src/fk/gpu.rs.

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read_write> states: array<f32>;
@group(0) @binding(2) var<storage, read> targets: array<f32>;
@group(0) @binding(3) var<storage, read_write> control: array<f32>;
@group(0) @binding(4) var<storage, read_write> scratch: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read> tables: array<u32>;
@group(0) @binding(6) var<storage, read> consts: array<f32>;

const NQ: u32 = {{NQ}}u;
const NV: u32 = {{NV}}u;
const NBODY: u32 = {{NBODY}}u;
const NSITE: u32 = {{NSITE}}u;
const NGROUPS: u32 = {{NGROUPS}}u;
const NMARK: u32 = {{NMARK}}u;
const NJNT: u32 = {{NJNT}}u;
const KMAX: u32 = {{KMAX}}u;
const PMAX: u32 = {{PMAX}}u;
// H's side, padded to whole 4 × 4 tiles for the blocked factorisation (pad rows are identity).
const PMAX4: u32 = (PMAX + 3u) / 4u * 4u;
const SW: u32 = NQ + NGROUPS + 3u * NSITE;
const L_DOF: u32 = {{L_DOF}}u;
const L_SITE: u32 = {{L_SITE}}u;
const L_ROT: u32 = {{L_ROT}}u;
const L_LINK: u32 = {{L_LINK}}u;
const L_SLOC: u32 = {{L_SLOC}}u;
const L_XPOS: u32 = {{L_XPOS}}u;
const L_XQUAT: u32 = {{L_XQUAT}}u;
// tables at T_FK (f32 words stored as bits): per body (FK_BODY_WORDS) its first joint, joint
// count, position (3) and orientation (w x y z); per joint (FK_JOINT_WORDS) axis (3), anchor (3)
// and reference angle; per site its position (3), all in the parent/body frame.
const T_FK: u32 = {{T_FK}}u;
const FK_BODY_WORDS: u32 = 9u;
const FK_JOINT_WORDS: u32 = 7u;
const T_FKJ: u32 = T_FK + FK_BODY_WORDS * NBODY;
const T_FKS: u32 = T_FKJ + FK_JOINT_WORDS * NJNT;
// Whole vec4 words from here on (scratch is bound as vec4s, see `sget`): each marker column is
// one word (x, y, z, 0), and H is stored in 4-row panels so a tile column is one word.
const L_COLS: u32 = ({{L_LEN}}u + 3u) / 4u * 4u;
const L_H: u32 = L_COLS + NMARK * KMAX * 4u;
// g, Δ and the offset elimination's share of H's diagonal (kept apart until the damping has
// read the undamped diagonal, see `assemble`): PMAX4 each, whole words.
const L_G: u32 = L_H + PMAX4 * PMAX4;
const L_DP: u32 = L_G + PMAX4;
const L_SD: u32 = L_DP + PMAX4;
// Each body's unclipped scale 1 + Σ δ (its Jacobian column is zero where clipped).
const L_RAW: u32 = L_SD + PMAX4;
// Per body and scale group, one word: the sum of the link vectors on the body's chain whose
// parent is in the group (the scale column of a site on the body, less its own site vector).
const L_SCOL: u32 = (L_RAW + NBODY + 3u) / 4u * 4u;
const SCRATCH: u32 = L_SCOL + 4u * NBODY * NGROUPS;
// tables: marker site (NMARK), site body (NSITE), body parent (NBODY), body group mask
// (NBODY), body flags (NBODY: FLAG_FREE), joint kind (JOINT_*) / qpos / dof / limited
// (JOINT_WORDS · NJNT), then per stage (at p.stage):
// column of each DOF (NV, NONE = fixed in the stage) and whether each marker counts in the
// stage (NMARK), per-marker column lists (start per marker (NMARK + 1), then entries: column
// (ENTRY_COL_MASK) | ENTRY_SCALE_BIT for a scale group | DOF or group id << ENTRY_ID_SHIFT).
const T_MSITE: u32 = 0u;
const T_SBODY: u32 = T_MSITE + NMARK;
const T_PARENT: u32 = T_SBODY + NSITE;
const T_MASK: u32 = T_PARENT + NBODY;
const T_FLAGS: u32 = T_MASK + NBODY;
const T_JOINT: u32 = T_FLAGS + NBODY;
// tables at p.prior_at: the coordinate prior's entries (ik/src/lm/prior.rs), p.prior_n of them,
// each T_PRIOR_WORDS words: DOF a, DOF b, qpos of a, qpos of b.
const T_PRIOR_WORDS: u32 = 4u;
// consts: joint range lo/hi (2 · NJNT), then per prior entry its value and the targets of its
// two DOFs (C_PRIOR_WORDS each, from C_PRIOR).
const C_PRIOR: u32 = 2u * NJNT;
const C_PRIOR_WORDS: u32 = 3u;

var<private> sbase: u32;

fn q_at(base: u32, i: u32) -> f32 {
    return states[base + i];
}

fn q4(base: u32, i: u32) -> vec4<f32> {
    return vec4<f32>(states[base + i], states[base + i + 1u], states[base + i + 2u], states[base + i + 3u]);
}

fn offset_of(pose: u32, k: u32) -> vec3<f32> {
    let o = sbase + NQ + NGROUPS + 3u * k;
    return vec3<f32>(states[o], states[o + 1u], states[o + 2u]);
}

fn target_of(tb: u32, k: u32) -> vec3<f32> {
    return vec3<f32>(targets[tb + 4u * k], targets[tb + 4u * k + 1u], targets[tb + 4u * k + 2u]);
}

// Body b's rotation (columns) from the frames at fb.
fn body_rot(fb: u32, b: u32) -> mat3x3<f32> {
    return mat3x3<f32>(s3(fb + L_ROT + 12u * b), s3(fb + L_ROT + 12u * b + 4u), s3(fb + L_ROT + 12u * b + 8u));
}

// Marker k's offset gradient w·Rᵀr + w_offset·o, its offset block's damped diagonal, and R.
struct OffsetBlock {
    rm: mat3x3<f32>,
    g: vec3<f32>,
    dd: f32,
}

fn offset_block(fb: u32, tb: u32, k: u32, w: f32, lambda: f32) -> OffsetBlock {
    let site = tables[T_MSITE + k];
    let rm = body_rot(fb, tables[T_SBODY + site]);
    let r = s3(fb + L_SITE + 4u * site) - target_of(tb, k);
    return OffsetBlock(rm, w * (r * rm) + p.w_offset * offset_of(0u, site), (w + p.w_offset) * (1.0 + lambda));
}

// Scalar access to the vec4-word scratch.
fn sget(i: u32) -> f32 {
    return scratch[i >> 2u][i & 3u];
}

fn sset(i: u32, v: f32) {
    scratch[i >> 2u][i & 3u] = v;
}

fn sadd(i: u32, v: f32) {
    let w = i >> 2u;
    let c = i & 3u;
    scratch[w][c] = scratch[w][c] + v;
}

// A marker column (one word).
fn col_of(i: u32) -> vec3<f32> {
    return scratch[i >> 2u].xyz;
}

// A vec3 at a word boundary of the scratch (every FK frame quantity starts on one, see
// `LmLayout` in ik/src/fk/codegen.rs): one load.
fn s3(i: u32) -> vec3<f32> {
    return scratch[i >> 2u].xyz;
}

// FK of the state at `qb` into the frames at `fb` (generated).
fn tf(i: u32) -> f32 {
    return bitcast<f32>(tables[i]);
}

fn tf3(i: u32) -> vec3<f32> {
    return vec3<f32>(tf(i), tf(i + 1u), tf(i + 2u));
}

fn put3(i: u32, v: vec3<f32>) {
    scratch[i >> 2u] = vec4<f32>(v, 0.0);
}

// DOF d's frame: (axis, rotational flag) and (anchor, 0), two words.
fn put_dof(fb: u32, d: u32, axis: vec3<f32>, anchor: vec3<f32>, rot: bool) {
    let i = (fb + L_DOF + 8u * d) >> 2u;
    scratch[i] = vec4<f32>(axis, select(0.0, 1.0, rot));
    scratch[i + 1u] = vec4<f32>(anchor, 0.0);
}

fn body_scale(qb: u32, b: u32) -> f32 {
    return clamp(raw_scale(qb, b), MIN_SCALE, MAX_SCALE);
}

// FK of the state at `qb` into the frames at `fb`, walking the tree from tables (bodies in
// MuJoCo order, parents first) as ik/src/fk/codegen.rs writes it unrolled for the FK kernel.
// Why a loop here (docs/kernels.md, "Compile time"): llvmpipe's compile of the unrolled tree
// with its ~2000 stores was minutes cold, while the FK is a small part of an LM iteration
// (the assembly and the Cholesky dominate), so the loop costs little at run time.
fn fk_frames(pose: u32, qb: u32, fb: u32) {
#if UNROLLED_FK
    // The per-model unrolled tree (ik/src/fk/codegen.rs, variant LmFrames), kept for the
    // compile-time bench's same-run comparison (`GpuSolver::with_unrolled_fk`).
    var dl: array<f32, {{NGROUPS_ARRAY}}>;
    for (var g = 0u; g < NGROUPS; g++) {
        dl[g] = states[qb + NQ + g];
    }
{{FK}}
#else
    for (var b = 1u; b < NBODY; b++) {
        let bt = T_FK + FK_BODY_WORDS * b;
        let j0 = tables[bt];
        let nj = tables[bt + 1u];
        var pos: vec3<f32>;
        var rot: vec4<f32>;
        if ((tables[T_FLAGS + b] & FLAG_FREE) != 0u) {
            let a = tables[T_JOINT + JOINT_WORDS * j0 + 1u];
            let d = tables[T_JOINT + JOINT_WORDS * j0 + 2u];
            pos = vec3<f32>(q_at(qb, a), q_at(qb, a + 1u), q_at(qb, a + 2u));
            rot = unit_quat_wxyz(q4(qb, a + 3u));
            let m = qmat_wxyz(rot);
            put_dof(fb, d, vec3<f32>(1.0, 0.0, 0.0), pos, false);
            put_dof(fb, d + 1u, vec3<f32>(0.0, 1.0, 0.0), pos, false);
            put_dof(fb, d + 2u, vec3<f32>(0.0, 0.0, 1.0), pos, false);
            put_dof(fb, d + 3u, m[0], pos, true);
            put_dof(fb, d + 4u, m[1], pos, true);
            put_dof(fb, d + 5u, m[2], pos, true);
        } else {
            let par = tables[T_PARENT + b];
            let bpos = tf3(bt + 2u);
            let bquat = vec4<f32>(tf(bt + 5u), tf(bt + 6u), tf(bt + 7u), tf(bt + 8u));
            if (par == 0u) {
                pos = bpos;
                rot = bquat;
            } else {
                let pq = scratch[(fb + L_XQUAT + 4u * par) >> 2u];
                pos = s3(fb + L_XPOS + 4u * par) + body_rot(fb, par) * (body_scale(qb, par) * bpos);
                rot = qmul_wxyz(pq, bquat);
                put3(fb + L_LINK + 4u * b, body_rot(fb, par) * bpos);
            }
            for (var j = j0; j < j0 + nj; j++) {
                let kind = tables[T_JOINT + JOINT_WORDS * j];
                let a = tables[T_JOINT + JOINT_WORDS * j + 1u];
                let d = tables[T_JOINT + JOINT_WORDS * j + 2u];
                let jt = T_FKJ + FK_JOINT_WORDS * j;
                let axis = tf3(jt);
                let jp = tf3(jt + 3u);
                let anchor = pos + qrot_wxyz(rot, jp);
                let angle = q_at(qb, a) - tf(jt + 6u);
                if (kind == JOINT_SLIDE) {
                    let sax = qrot_wxyz(rot, axis);
                    put_dof(fb, d, sax, anchor, false);
                    pos = pos + sax * angle;
                } else if (kind == JOINT_HINGE) {
                    put_dof(fb, d, qrot_wxyz(rot, axis), anchor, true);
                    rot = qmul_wxyz(rot, hinge_wxyz(axis, angle));
                    pos = anchor - qrot_wxyz(rot, jp);
                } else {
                    // Ball: its axes are the body's final frame, written below.
                    put_dof(fb, d, vec3<f32>(0.0), anchor, true);
                    rot = qmul_wxyz(rot, unit_quat_wxyz(q4(qb, a)));
                    pos = anchor - qrot_wxyz(rot, jp);
                }
            }
            rot = unit_quat_wxyz(rot);
        }
        let m = qmat_wxyz(rot);
        for (var j = j0; j < j0 + nj; j++) {
            if (tables[T_JOINT + JOINT_WORDS * j] == JOINT_BALL) {
                let d = tables[T_JOINT + JOINT_WORDS * j + 2u];
                for (var c = 0u; c < 3u; c++) {
                    put_dof(fb, d + c, m[c], s3(fb + L_DOF + 8u * d + 4u), true);
                }
            }
        }
        put3(fb + L_XPOS + 4u * b, pos);
        scratch[(fb + L_XQUAT + 4u * b) >> 2u] = rot;
        put3(fb + L_ROT + 12u * b, m[0]);
        put3(fb + L_ROT + 12u * b + 4u, m[1]);
        put3(fb + L_ROT + 12u * b + 8u, m[2]);
    }
    for (var k = 0u; k < NSITE; k++) {
        let b = tables[T_SBODY + k];
        let sp = tf3(T_FKS + 3u * k);
        if (b == 0u) {
            put3(fb + L_SITE + 4u * k, sp + offset_of(pose, k));
        } else {
            let m = body_rot(fb, b);
            put3(fb + L_SITE + 4u * k, s3(fb + L_XPOS + 4u * b) + m * (body_scale(qb, b) * sp + offset_of(pose, k)));
            put3(fb + L_SLOC + 4u * k, m * sp);
        }
    }
#endif
}

fn raw_scale(qb: u32, b: u32) -> f32 {
    var s = 1.0;
    let mask = tables[T_MASK + b];
    for (var g = 0u; g < NGROUPS; g++) {
        if ((mask & (1u << g)) != 0u) {
            s += states[qb + NQ + g];
        }
    }
    return s;
}

fn ball_angle(q: vec4<f32>) -> vec4<f32> {
    // (angle, unit axis) of a rotation quaternion, on the w ≥ 0 branch.
    let s = select(1.0, -1.0, q.x < 0.0);
    let v = s * q.yzw;
    let n = length(v);
    let angle = 2.0 * atan2(n, s * q.x);
    if (n < 1e-12) {
        return vec4<f32>(angle, 0.0, 0.0, 0.0);
    }
    return vec4<f32>(angle, v / n);
}

// Objective at the state `qb` whose FK frames are at `fb`.
fn objective(qb: u32, fb: u32, tb: u32, usek: u32) -> f32 {
    var c = 0.0;
    for (var k = 0u; k < NMARK; k++) {
        let w = targets[tb + 4u * k + 3u];
        if (w > 0.0 && tables[usek + k] != 0u) {
            let site = tables[T_MSITE + k];
            let r = s3(fb + L_SITE + 4u * site) - target_of(tb, k);
            c += w * dot(r, r);
        }
    }
    for (var g = 0u; g < NGROUPS; g++) {
        let d = states[qb + NQ + g];
        c += p.w_scale * d * d;
    }
    var o2 = 0.0;
    for (var i = 0u; i < 3u * NSITE; i++) {
        let o = states[qb + NQ + NGROUPS + i];
        o2 += o * o;
    }
    c += p.w_offset * o2;
    // The coordinate prior Σ v · e_a · e_b, e = q − target.
    for (var i = 0u; i < p.prior_n; i++) {
        let t = p.prior_at + T_PRIOR_WORDS * i;
        let k = C_PRIOR + C_PRIOR_WORDS * i;
        let ea = states[qb + tables[t + 2u]] - consts[k + 1u];
        let eb = states[qb + tables[t + 3u]] - consts[k + 2u];
        c += consts[k] * ea * eb;
    }
    for (var j = 0u; j < NJNT; j++) {
        let kind = tables[T_JOINT + JOINT_WORDS * j];
        let qa = tables[T_JOINT + JOINT_WORDS * j + 1u];
        if (tables[T_JOINT + JOINT_WORDS * j + 3u] == 0u) {
            continue;
        }
        if (kind == JOINT_SLIDE || kind == JOINT_HINGE) {
            let q = states[qb + qa];
            let v = max(q - consts[2u * j + 1u], 0.0) + min(q - consts[2u * j], 0.0);
            c += p.w_limit * v * v;
        } else if (kind == JOINT_BALL) {
            let v = max(ball_angle(q4(qb, qa)).x - consts[2u * j + 1u], 0.0);
            c += p.w_limit * v * v;
        }
    }
    return c;
}

fn hidx(a: u32, b: u32) -> u32 {
    // 4-row panels: entry (a, b) at panel a / 4, word b, lane a % 4.
    return L_H + (a >> 2u) * 4u * PMAX4 + 4u * b + (a & 3u);
}

// Where one problem's blocks start: control, state, trial, targets, scratch.
struct Problem {
    cb: u32,
    qs: u32,
    qt: u32,
    tb: u32,
    fb: u32,
}

// Per body b and group g, Σ link(h) over the bodies h on b's chain (b and its ancestors) whose
// link counts: not hanging on the world or a free joint, parent in g and unclipped. Bodies come
// parents first, so one pass down the tree builds them from the parent's sums.
fn chain_sums(fb: u32) {
    for (var g = 0u; g < NGROUPS; g++) {
        put3(fb + L_SCOL + 4u * g, vec3<f32>(0.0));
    }
    for (var b = 1u; b < NBODY; b++) {
        let par = tables[T_PARENT + b];
        let rp = sget(fb + L_RAW + par);
        let counts = par != 0u && (tables[T_FLAGS + b] & FLAG_FREE) == 0u && rp > MIN_SCALE && rp < MAX_SCALE;
        var link = vec3<f32>(0.0);
        if (counts) {
            link = s3(fb + L_LINK + 4u * b);
        }
        let mask = tables[T_MASK + par];
        for (var g = 0u; g < NGROUPS; g++) {
            let up = s3(fb + L_SCOL + 4u * (NGROUPS * par + g));
            put3(fb + L_SCOL + 4u * (NGROUPS * b + g), select(up, up + link, (mask & (1u << g)) != 0u));
        }
    }
}

// `build` (after `frames` of the state): the state's cost, H and g cleared, each body's raw
// scale, and every used marker's nonzero residual-Jacobian columns from the stored DOF frames.
fn build_jacobian_columns(pr: Problem) {
    let cb = pr.cb;
    let qs = pr.qs;
    let qt = pr.qt;
    let tb = pr.tb;
    let fb = pr.fb;
    control[cb + CTL_COST] = objective(qs, fb, tb, p.stage + NV);
    // H's lower triangle, g, Δ and the diagonal share cleared a word at a time; the pad rows up
    // to whole tiles are identity, so the factor is blockdiag(L, I).
    let n4 = (p.np + 3u) / 4u * 4u;
    for (var a = 0u; a < n4; a += 4u) {
        let w = (fb + hidx(a, 0u)) >> 2u;
        for (var b = 0u; b < a + 4u; b++) {
            scratch[w + b] = vec4<f32>(0.0);
        }
        scratch[((fb + L_G) >> 2u) + a / 4u] = vec4<f32>(0.0);
        scratch[((fb + L_DP) >> 2u) + a / 4u] = vec4<f32>(0.0);
        scratch[((fb + L_SD) >> 2u) + a / 4u] = vec4<f32>(0.0);
    }
    for (var a = p.np; a < n4; a++) {
        sset(fb + hidx(a, a), 1.0);
    }
    // Stored once: per scale entry and chain link it would cost a loop over the groups,
    // too many iterations for llvmpipe's budget (see the top).
    for (var b = 0u; b < NBODY; b++) {
        sset(fb + L_RAW + b, raw_scale(qs, b));
    }
    if (p.scale_on != 0u) {
        chain_sums(fb);
    }
    let usek = p.stage + NV;
    let mstart = usek + NMARK;
    let ents = mstart + NMARK + 1u;
    // Each used marker's nonzero residual-Jacobian columns, stored for the assembly.
    for (var k = 0u; k < NMARK; k++) {
        let w = targets[tb + 4u * k + 3u];
        if (w <= 0.0 || tables[usek + k] == 0u) {
            continue;
        }
        let site = tables[T_MSITE + k];
        let sbody = tables[T_SBODY + site];
        let x = s3(fb + L_SITE + 4u * site);
        let e0 = tables[mstart + k];
        let e1 = tables[mstart + k + 1u];
        let cbase = fb + L_COLS + k * KMAX * 4u;
        for (var e = e0; e < e1; e++) {
            let ent = tables[ents + e];
            let id = ent >> ENTRY_ID_SHIFT;
            var c = vec3<f32>(0.0);
            if ((ent & ENTRY_SCALE_BIT) == 0u) {
                let di = fb + L_DOF + 8u * id;
                let axis = s3(di);
                if (sget(di + 3u) != 0.0) {
                    c = cross(axis, x - s3(di + 4u));
                } else {
                    c = axis;
                }
            } else {
                // Scale group `id`: the site's own body and every link on its chain (summed
                // per body by `chain_sums`).
                let bit = 1u << id;
                let rs = sget(fb + L_RAW + sbody);
                if ((tables[T_MASK + sbody] & bit) != 0u && rs > MIN_SCALE && rs < MAX_SCALE) {
                    c += s3(fb + L_SLOC + 4u * site);
                }
                c += s3(fb + L_SCOL + 4u * (NGROUPS * sbody + id));
            }
            scratch[(cbase + 4u * (e - e0)) >> 2u] = vec4<f32>(c, 0.0);
        }
    }
}

// `assemble`: JᵀJ and Jᵀr of the marker chunk [k0, k1), and in stages that fit offsets the
// elimination of those markers' offset blocks (Schur complement) in the same pass.
// Marker k's offset block is dd·I, dd = (w + w_offset)(1 + λ), coupled to the pose through
// w·Rᵀ·J_k (R its body's rotation), so it subtracts (w²/dd)·J_kᵀR·RᵀJ_k = (w²/dd)·J_kᵀJ_k from
// H: the same pairs as JᵀJ with another weight, since R·Rᵀ = I. Its share of the diagonal goes
// to L_SD, because the damping (in `priors`) scales the diagonal before the elimination; its
// right-hand side share (w/dd)·J_kᵀ·R·g_o goes to Δ's slot, which `priors` then adds −g to.
fn assemble_normal_equations(pr: Problem) {
    for (var k = p.k0; k < p.k1; k++) {
        assemble_marker_tiled(pr, k);
    }
}

// What a used marker adds to the normal equations: its weight w, the weights of its JᵀJ
// off the diagonal (wh) and of its diagonal share in L_SD (ws), its residual r, its
// right-hand side share u (so that Δ's slot gains J_kᵀu) and where its columns are.
struct MarkerTerms {
    live: bool,
    w: f32,
    wh: f32,
    ws: f32,
    r: vec3<f32>,
    u: vec3<f32>,
    e0: u32,
    e1: u32,
    cbase: u32,
}

fn marker_terms(pr: Problem, k: u32) -> MarkerTerms {
    let tb = pr.tb;
    let fb = pr.fb;
    let usek = p.stage + NV;
    let mstart = usek + NMARK;
    let w = targets[tb + 4u * k + 3u];
    var mt = MarkerTerms(false, w, w, 0.0, vec3<f32>(0.0), vec3<f32>(0.0), tables[mstart + k], tables[mstart + k + 1u],
        fb + L_COLS + k * KMAX * 4u);
    if (w <= 0.0 || tables[usek + k] == 0u) {
        return mt;
    }
    mt.live = true;
    let site = tables[T_MSITE + k];
    mt.r = s3(fb + L_SITE + 4u * site) - target_of(tb, k);
    // Without offsets: no elimination (weights w and 0).
    if (p.offsets_on != 0u) {
        sbase = pr.qs;
        let ob = offset_block(fb, tb, k, w, control[pr.cb + CTL_LAMBDA]);
        mt.ws = w * w / ob.dd;
        mt.wh = w - mt.ws;
        mt.u = (w / ob.dd) * (ob.rm * ob.g);
    }
    return mt;
}

// Column entry e's H column and its stored Jacobian column.
fn entry_col(e: u32) -> u32 {
    return tables[p.stage + NV + 2u * NMARK + 1u + e] & ENTRY_COL_MASK;
}

// A column's own terms: Jᵀr, the offsets' right-hand side and diagonal shares, JᵀJ's diagonal.
fn column_terms(fb: u32, ca: u32, va: vec3<f32>, mt: MarkerTerms) {
    sadd(fb + L_G + ca, mt.w * dot(va, mt.r));
    sadd(fb + hidx(ca, ca), mt.w * dot(va, va));
    // Zero without offsets (u = 0, ws = 0): skipped, a uniform branch.
    if (p.offsets_on != 0u) {
        sadd(fb + L_DP + ca, dot(va, mt.u));
        sadd(fb + L_SD + ca, mt.ws * dot(va, va));
    }
}

// Marker k's terms, its columns four at a time: each earlier column is loaded once for four
// products (llvmpipe's loads, not its multiply-adds, bound this; see `factor_rows`). Entries are
// sorted by column, so an earlier entry is a lower column and every product lands in the
// lower triangle.
fn assemble_marker_tiled(pr: Problem, k: u32) {
    let mt = marker_terms(pr, k);
    if (!mt.live) {
        return;
    }
    let fb = pr.fb;
    let e0 = mt.e0;
    var e = e0;
    for (; e + 4u <= mt.e1; e += 4u) {
        let c = vec4<u32>(entry_col(e), entry_col(e + 1u), entry_col(e + 2u), entry_col(e + 3u));
        let b = mt.cbase + 4u * (e - e0);
        let v0 = col_of(b);
        let v1 = col_of(b + 4u);
        let v2 = col_of(b + 8u);
        let v3 = col_of(b + 12u);
        for (var f = e0; f < e; f++) {
            let cf = entry_col(f);
            let vf = col_of(mt.cbase + 4u * (f - e0));
            sadd(fb + hidx(c.x, cf), mt.wh * dot(v0, vf));
            sadd(fb + hidx(c.y, cf), mt.wh * dot(v1, vf));
            sadd(fb + hidx(c.z, cf), mt.wh * dot(v2, vf));
            sadd(fb + hidx(c.w, cf), mt.wh * dot(v3, vf));
        }
        sadd(fb + hidx(c.y, c.x), mt.wh * dot(v1, v0));
        sadd(fb + hidx(c.z, c.x), mt.wh * dot(v2, v0));
        sadd(fb + hidx(c.z, c.y), mt.wh * dot(v2, v1));
        sadd(fb + hidx(c.w, c.x), mt.wh * dot(v3, v0));
        sadd(fb + hidx(c.w, c.y), mt.wh * dot(v3, v1));
        sadd(fb + hidx(c.w, c.z), mt.wh * dot(v3, v2));
        column_terms(fb, c.x, v0, mt);
        column_terms(fb, c.y, v1, mt);
        column_terms(fb, c.z, v2, mt);
        column_terms(fb, c.w, v3, mt);
    }
    for (; e < mt.e1; e++) {
        assemble_entry(fb, e, mt);
    }
}

// One entry's products with the entries before it, and its own terms.
fn assemble_entry(fb: u32, e: u32, mt: MarkerTerms) {
    let ca = entry_col(e);
    let va = col_of(mt.cbase + 4u * (e - mt.e0));
    column_terms(fb, ca, va, mt);
    for (var f = mt.e0; f < e; f++) {
        sadd(fb + hidx(ca, entry_col(f)), mt.wh * dot(va, col_of(mt.cbase + 4u * (f - mt.e0))));
    }
}

// Marker k's terms over its columns whose H row is `own` modulo `every` (the cooperative
// assembly: each invocation its rows, so no two write one entry).
fn assemble_marker_rows(pr: Problem, k: u32, own: u32, every: u32) {
    let mt = marker_terms(pr, k);
    if (!mt.live) {
        return;
    }
    for (var e = mt.e0; e < mt.e1; e++) {
        if (entry_col(e) % every == own) {
            assemble_entry(pr.fb, e, mt);
        }
    }
}

// `priors`: joint-limit, scale and coordinate priors, Marquardt damping, right-hand side −g.
fn add_priors_and_damping(pr: Problem) {
    let cb = pr.cb;
    let qs = pr.qs;
    let qt = pr.qt;
    let tb = pr.tb;
    let fb = pr.fb;
    // Priors on the active columns, Marquardt damping, right-hand side −g.
    let lambda = control[cb + CTL_LAMBDA];
    let colmap = p.stage;
    for (var j = 0u; j < NJNT; j++) {
        let kind = tables[T_JOINT + JOINT_WORDS * j];
        let qa = tables[T_JOINT + JOINT_WORDS * j + 1u];
        let da = tables[T_JOINT + JOINT_WORDS * j + 2u];
        if (tables[T_JOINT + JOINT_WORDS * j + 3u] == 0u) {
            continue;
        }
        let col = tables[colmap + da];
        if (col == NONE) {
            continue;
        }
        if (kind == JOINT_SLIDE || kind == JOINT_HINGE) {
            let q = states[qs + qa];
            let v = max(q - consts[2u * j + 1u], 0.0) + min(q - consts[2u * j], 0.0);
            if (v != 0.0) {
                sadd(fb + hidx(col, col), p.w_limit);
                sadd(fb + L_G + col, p.w_limit * v);
            }
        } else if (kind == JOINT_BALL) {
            let ba = ball_angle(q4(qs, qa));
            let v = max(ba.x - consts[2u * j + 1u], 0.0);
            if (v > 0.0) {
                let axis = ba.yzw;
                for (var a = 0u; a < 3u; a++) {
                    sadd(fb + L_G + col + a, p.w_limit * v * axis[a]);
                    for (var b = 0u; b <= a; b++) {
                        sadd(fb + hidx(col + a, col + b), p.w_limit * axis[a] * axis[b]);
                    }
                }
            }
        }
    }
    // The coordinate prior: C into JᵀJ (its lower triangle, the one the factorisation reads),
    // C·e into Jᵀr, over the DOFs free in the stage.
    for (var i = 0u; i < p.prior_n; i++) {
        let t = p.prior_at + T_PRIOR_WORDS * i;
        let ca = tables[colmap + tables[t]];
        if (ca == NONE) {
            continue;
        }
        let k = C_PRIOR + C_PRIOR_WORDS * i;
        let eb = states[qs + tables[t + 3u]] - consts[k + 2u];
        sadd(fb + L_G + ca, consts[k] * eb);
        let cb2 = tables[colmap + tables[t + 1u]];
        if (cb2 != NONE && cb2 <= ca) {
            sadd(fb + hidx(ca, cb2), consts[k]);
        }
    }
    if (p.scale_on != 0u) {
        for (var g = 0u; g < NGROUPS; g++) {
            let c = p.ndof_cols + g;
            sadd(fb + hidx(c, c), p.w_scale);
            sadd(fb + L_G + c, p.w_scale * states[qs + NQ + g]);
        }
    }
    // The diagonal damped before the offsets' share leaves it; Δ's slot holds their share of
    // the right-hand side already (see `assemble`).
    for (var a = 0u; a < p.np; a++) {
        let d = sget(fb + hidx(a, a));
        sset(fb + hidx(a, a), d + lambda * max(d, 1e-9) - sget(fb + L_SD + a));
        sadd(fb + L_DP + a, -(sget(fb + L_G + a)));
    }
}

// Rows a..a+3 of H at column k (a a multiple of 4): one word of a panel.
fn col4(fb: u32, a: u32, k: u32) -> vec4<f32> {
    return scratch[(fb + hidx(a, k)) >> 2u];
}

// The 4 × 4 tile of rows a..a+3, columns b..b+3: column j is tile[j].
fn tile(fb: u32, a: u32, b: u32) -> mat4x4<f32> {
    return mat4x4<f32>(col4(fb, a, b), col4(fb, a, b + 1u), col4(fb, a, b + 2u), col4(fb, a, b + 3u));
}

fn put_col4(fb: u32, a: u32, k: u32, v: vec4<f32>) {
    scratch[(fb + hidx(a, k)) >> 2u] = v;
}

// √s of a pivot; a pivot that is not positive marks the system unfactorisable (and uses 1).
fn pivot(s: f32, ok: ptr<function, bool>) -> f32 {
    if (!(s > 0.0)) {
        *ok = false;
        return 1.0;
    }
    return sqrt(s);
}

// Left-looking Cholesky of the tile rows [r0, r1) (multiples of 4) in place, 4 × 4 tiles in
// registers. Why tiles (docs/kernels.md, "LM on llvmpipe"): llvmpipe runs every storage access
// of an invocation as a loop over the SIMD lanes, so the untiled kernel's two loads per
// multiply-add bounded it; a tile does 16 multiply-adds per 8 loads.
fn factor_rows(fb: u32, r0: u32, r1: u32) -> bool {
    var ok = true;
    for (var a = r0; a < r1; a += 4u) {
        // Tiles left of the diagonal: t[j][i] = entry (a + i, b + j).
        for (var b = 0u; b < a; b += 4u) {
            var t = tile(fb, a, b);
            for (var k = 0u; k < b; k++) {
                let la = col4(fb, a, k);
                let lb = col4(fb, b, k);
                t[0] -= la * lb.x;
                t[1] -= la * lb.y;
                t[2] -= la * lb.z;
                t[3] -= la * lb.w;
            }
            // The tile's own columns against the finished diagonal tile of rows b..b+3.
            let d = tile(fb, b, b);
            t[0] = t[0] / d[0].x;
            t[1] = (t[1] - t[0] * d[0].y) / d[1].y;
            t[2] = (t[2] - t[0] * d[0].z - t[1] * d[1].z) / d[2].z;
            t[3] = (t[3] - t[0] * d[0].w - t[1] * d[1].w - t[2] * d[2].w) / d[3].w;
            put_col4(fb, a, b, t[0]);
            put_col4(fb, a, b + 1u, t[1]);
            put_col4(fb, a, b + 2u, t[2]);
            put_col4(fb, a, b + 3u, t[3]);
        }
        // The diagonal tile: its lower triangle less the rows' products, then a 4 × 4 Cholesky.
        var t = tile(fb, a, a);
        for (var k = 0u; k < a; k++) {
            let la = col4(fb, a, k);
            t[0] -= la * la.x;
            t[1] -= la * la.y;
            t[2] -= la * la.z;
            t[3] -= la * la.w;
        }
        let l00 = pivot(t[0].x, &ok);
        let c0 = t[0] / l00;
        let l11 = pivot(t[1].y - c0.y * c0.y, &ok);
        let c1 = (t[1] - c0 * c0.y) / l11;
        let l22 = pivot(t[2].z - c0.z * c0.z - c1.z * c1.z, &ok);
        let c2 = (t[2] - c0 * c0.z - c1 * c1.z) / l22;
        let l33 = pivot(t[3].w - c0.w * c0.w - c1.w * c1.w - c2.w * c2.w, &ok);
        sset(fb + hidx(a, a), l00);
        sset(fb + hidx(a + 1u, a), c0.y);
        sset(fb + hidx(a + 2u, a), c0.z);
        sset(fb + hidx(a + 3u, a), c0.w);
        sset(fb + hidx(a + 1u, a + 1u), l11);
        sset(fb + hidx(a + 2u, a + 1u), c1.z);
        sset(fb + hidx(a + 3u, a + 1u), c1.w);
        sset(fb + hidx(a + 2u, a + 2u), l22);
        sset(fb + hidx(a + 3u, a + 2u), c2.w);
        sset(fb + hidx(a + 3u, a + 3u), l33);
    }
    return ok;
}

// `solve`: Cholesky of the row chunk [r0, r1); the last chunk substitutes into Δ and writes
// the trial state.
fn factor_and_step(pr: Problem) {
    let cb = pr.cb;
    let fb = pr.fb;
    // Cholesky rows [r0, r1) (lower, in place, left-looking); the last chunk then
    // substitutes into Δ and forms the trial state.
    if (p.r0 == 0u) {
        control[cb + CTL_TRIAL_OK] = 1.0;
    }
    if (control[cb + CTL_TRIAL_OK] == 0.0) {
        return;
    }
    let ok = factor_rows(fb, p.r0, p.r1);
    if (!ok) {
        control[cb + CTL_TRIAL_OK] = 0.0;
        return;
    }
    if (p.last != 0u) {
        step_from_factor(pr);
    }
}

// Δ ← (L·Lᵀ)⁻¹·Δ for the factor L of the n × n (n a multiple of 4) H, four rows at a time: each
// panel word of L is one load for four multiply-adds (the pad rows are identity and their Δ 0).
fn substitute(fb: u32, n: u32) {
    let dw = (fb + L_DP) >> 2u;
    for (var a = 0u; a < n; a += 4u) {
        var acc = scratch[dw + a / 4u];
        for (var c = 0u; c < a; c += 4u) {
            acc -= tile(fb, a, c) * scratch[dw + c / 4u];
        }
        // The diagonal tile (its lower part).
        let d = tile(fb, a, a);
        let y0 = acc.x / d[0].x;
        let y1 = (acc.y - d[0].y * y0) / d[1].y;
        let y2 = (acc.z - d[0].z * y0 - d[1].z * y1) / d[2].z;
        let y3 = (acc.w - d[0].w * y0 - d[1].w * y1 - d[2].w * y2) / d[3].w;
        scratch[dw + a / 4u] = vec4<f32>(y0, y1, y2, y3);
    }
    var a = n;
    loop {
        if (a == 0u) {
            break;
        }
        a -= 4u;
        var acc = scratch[dw + a / 4u];
        for (var r = a + 4u; r < n; r += 4u) {
            // Entry j: the dot of tile column j (rows r..r+3 of column a + j) with x.
            acc -= scratch[dw + r / 4u] * tile(fb, r, a);
        }
        let d = tile(fb, a, a);
        let x3 = acc.w / d[3].w;
        let x2 = (acc.z - d[2].w * x3) / d[2].z;
        let x1 = (acc.y - d[1].z * x2 - d[1].w * x3) / d[1].y;
        let x0 = (acc.x - d[0].y * x1 - d[0].z * x2 - d[0].w * x3) / d[0].x;
        scratch[dw + a / 4u] = vec4<f32>(x0, x1, x2, x3);
    }
}

// The substitution into Δ through the factor of H, and the trial state moved by it.
fn step_from_factor(pr: Problem) {
    let cb = pr.cb;
    let qs = pr.qs;
    let qt = pr.qt;
    let tb = pr.tb;
    let fb = pr.fb;
    let lambda = control[cb + CTL_LAMBDA];
    sbase = qs;
    let np = p.np;
    let colmap = p.stage;
    let usek = p.stage + NV;
    let mstart = usek + NMARK;
    let ents = mstart + NMARK + 1u;
    substitute(fb, (np + 3u) / 4u * 4u);
    // Trial = state moved by Δ (tangent-space pose, additive δ, offsets back-substituted).
    for (var w = 0u; w < SW; w++) {
        states[qt + w] = states[qs + w];
    }
    for (var j = 0u; j < NJNT; j++) {
        let kind = tables[T_JOINT + JOINT_WORDS * j];
        let qa = tables[T_JOINT + JOINT_WORDS * j + 1u];
        let da = tables[T_JOINT + JOINT_WORDS * j + 2u];
        var v = vec3<f32>(0.0);
        var lin = vec3<f32>(0.0);
        let nd = select(select(1u, 3u, kind == JOINT_BALL), 6u, kind == JOINT_FREE);
        var any = false;
        for (var c = 0u; c < nd; c++) {
            let col = tables[colmap + da + c];
            if (col != NONE) {
                any = true;
                let step = sget(fb + L_DP + col);
                if (kind == JOINT_FREE && c < 3u) {
                    lin[c] = step;
                } else if (kind == JOINT_FREE) {
                    v[c - 3u] = step;
                } else {
                    v[c] = step;
                }
            }
        }
        if (!any) {
            continue;
        }
        if (kind == JOINT_SLIDE || kind == JOINT_HINGE) {
            states[qt + qa] += v.x;
        } else {
            var qo = qa;
            if (kind == JOINT_FREE) {
                states[qt + qa] += lin.x;
                states[qt + qa + 1u] += lin.y;
                states[qt + qa + 2u] += lin.z;
                qo = qa + 3u;
            }
            let angle = length(v);
            if (angle > 0.0) {
                let q = unit_quat_wxyz(qmul_wxyz(q4(qt, qo), hinge_wxyz(v / angle, angle)));
                states[qt + qo] = q.x;
                states[qt + qo + 1u] = q.y;
                states[qt + qo + 2u] = q.z;
                states[qt + qo + 3u] = q.w;
            }
        }
    }
    if (p.scale_on != 0u) {
        for (var g = 0u; g < NGROUPS; g++) {
            states[qt + NQ + g] += sget(fb + L_DP + p.ndof_cols + g);
        }
    }
    if (p.offsets_on != 0u) {
        for (var k = 0u; k < NMARK; k++) {
            let w = targets[tb + 4u * k + 3u];
            if (w <= 0.0 || tables[usek + k] == 0u) {
                continue;
            }
            let ob = offset_block(fb, tb, k, w, lambda);
            let rm = ob.rm;
            var acc = ob.g;
            let dd = ob.dd;
            let site = tables[T_MSITE + k];
            let e0 = tables[mstart + k];
            let e1 = tables[mstart + k + 1u];
            let cbase = fb + L_COLS + k * KMAX * 4u;
            for (var e = e0; e < e1; e++) {
                let ca = tables[ents + e] & ENTRY_COL_MASK;
                acc += w * (col_of(cbase + 4u * (e - e0)) * rm) * sget(fb + L_DP + ca);
            }
            let o = qt + NQ + NGROUPS + 3u * site;
            states[o] -= acc.x / dd;
            states[o + 1u] -= acc.y / dd;
            states[o + 2u] -= acc.z / dd;
        }
    }
}

// `accept` (after `frames` of the trial): the trial's cost; keep it if lower (λ · 0.3) or
// reject it (λ · 10); flag the stage done on convergence or a runaway λ.
fn accept_or_reject(pr: Problem) {
    let cb = pr.cb;
    let qs = pr.qs;
    let qt = pr.qt;
    let tb = pr.tb;
    let fb = pr.fb;
    let lambda = control[cb + CTL_LAMBDA];
    let c = objective(qt, fb, tb, p.stage + NV);
    control[cb + CTL_TRIAL_COST] = c;
    let cur = control[cb + CTL_COST];
    if (c < cur) {
        for (var w = 0u; w < SW; w++) {
            states[qs + w] = states[qt + w];
        }
        // f32 normal equations: a floor on λ keeps the damped system factorisable.
        control[cb + CTL_LAMBDA] = max(lambda * 0.3, 1e-4);
        control[cb + CTL_ACCEPTED] += 1.0;
        if ((cur - c) / max(cur, 1e-30) < p.tolerance) {
            control[cb + CTL_DONE] = 1.0;
        }
    } else {
        control[cb + CTL_LAMBDA] = lambda * 10.0;
        if (lambda * 10.0 > 1e12) {
            control[cb + CTL_DONE] = 1.0;
        }
    }
}

// Where problem `i`'s blocks start; `live` is false past the batch's end and for a finished
// stage (converged, or λ ran away), which skips every step.
struct Start {
    live: bool,
    pr: Problem,
}

fn start(gid: vec3<u32>, nwg: vec3<u32>) -> Start {
    return problem_start(gid.x + gid.y * nwg.x * PROBLEMS_PER_WG);
}

fn problem_start(i: u32) -> Start {
    let cb = i * CONTROL_WORDS;
    let qs = i * 2u * SW;
    let pr = Problem(cb, qs, qs + SW, i * 4u * NMARK, i * SCRATCH);
    if (i >= p.batch) {
        return Start(false, pr);
    }
    return Start(control[cb + CTL_DONE] == 0.0, pr);
}

// 16 problems a workgroup: small batches still spread over several workgroups (llvmpipe runs
// one workgroup on one thread), at the price of half-filled 32-wide warps on discrete GPUs.
// The FK of the state (p.mode == MODE_BUILD, the first step of an iteration) or of the trial
// (MODE_ACCEPT). The first iteration of a stage also resets its λ and done flag here.
@compute @workgroup_size(PROBLEMS_PER_WG)
fn frames(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * PROBLEMS_PER_WG;
    if (i >= p.batch) {
        return;
    }
    let cb = i * CONTROL_WORDS;
    if (p.mode == MODE_BUILD && p.first != 0u) {
        control[cb + CTL_LAMBDA] = p.damping;
        control[cb + CTL_DONE] = 0.0;
    }
    if (control[cb + CTL_DONE] != 0.0) {
        return;
    }
    // No trial when the damped system did not factorise (`accept` then raises λ).
    if (p.mode == MODE_ACCEPT && control[cb + CTL_TRIAL_OK] == 0.0) {
        return;
    }
    let qs = i * 2u * SW;
    let qb = select(qs, qs + SW, p.mode == MODE_ACCEPT);
    sbase = qb;
    fk_frames(i, qb, i * SCRATCH);
}

@compute @workgroup_size(PROBLEMS_PER_WG)
fn build(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let s = start(gid, nwg);
    if (s.live) {
        build_jacobian_columns(s.pr);
    }
}

@compute @workgroup_size(PROBLEMS_PER_WG)
fn assemble(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let s = start(gid, nwg);
    if (s.live) {
        assemble_normal_equations(s.pr);
    }
}

@compute @workgroup_size(PROBLEMS_PER_WG)
fn priors(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let s = start(gid, nwg);
    if (s.live) {
        add_priors_and_damping(s.pr);
    }
}

@compute @workgroup_size(PROBLEMS_PER_WG)
fn solve(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let s = start(gid, nwg);
    if (s.live) {
        factor_and_step(s.pr);
    }
}

@compute @workgroup_size(PROBLEMS_PER_WG)
fn accept(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let s = start(gid, nwg);
    if (!s.live) {
        return;
    }
    let cb = s.pr.cb;
    if (control[cb + CTL_TRIAL_OK] == 0.0) {
        // The damped system did not factorise: no trial, more damping.
        control[cb + CTL_LAMBDA] *= 10.0;
        if (control[cb + CTL_LAMBDA] > 1e12) {
            control[cb + CTL_DONE] = 1.0;
        }
        return;
    }
    accept_or_reject(s.pr);
}

// The variant for discrete GPUs (`ProblemMapping::Workgroup` in ik/src/lm/gpu.rs): one
// workgroup of COOP_WG invocations per problem for the assembly and the factorisation, where
// one invocation per problem would leave most of a GPU idle and walk H alone. The other steps
// stay one invocation per problem. Each invocation owns the H rows ≡ its index (mod COOP_WG),
// so the assembly needs no barrier and no atomics; the factorisation is right-looking, one
// barrier per column. Control flow around the barriers depends only on uniforms and the
// workgroup's problem, so every invocation reaches them.
var<workgroup> coop_diag: array<f32, PMAX4>;

fn coop_problem(wid: vec3<u32>, nwg: vec3<u32>) -> Start {
    return problem_start(wid.x + wid.y * nwg.x);
}

@compute @workgroup_size(COOP_WG)
fn assemble_coop(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) t: u32) {
    let s = coop_problem(wid, nwg);
    if (s.live) {
        for (var k = p.k0; k < p.k1; k++) {
            assemble_marker_rows(s.pr, k, t, COOP_WG);
        }
    }
}

@compute @workgroup_size(COOP_WG)
fn solve_coop(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) t: u32) {
    let s = coop_problem(wid, nwg);
    let fb = s.pr.fb;
    let n = (p.np + 3u) / 4u * 4u;
    // Every invocation reads the same pivots, so all agree on `ok`.
    var ok = true;
    for (var j = 0u; j < n; j++) {
        storageBarrier();
        if (s.live) {
            let d = sget(fb + hidx(j, j));
            let l = pivot(d, &ok);
            if (t == 0u) {
                coop_diag[j] = l;
            }
            // Column j stays unscaled until the end: the update below divides by d = l².
            let dd = select(1.0, d, d > 0.0);
            for (var i = j + 1u + (t + COOP_WG - (j + 1u) % COOP_WG) % COOP_WG; i < n; i += COOP_WG) {
                let cij = sget(fb + hidx(i, j)) / dd;
                for (var k = j + 1u; k <= i; k++) {
                    sadd(fb + hidx(i, k), -(cij * sget(fb + hidx(k, j))));
                }
            }
        }
    }
    workgroupBarrier();
    storageBarrier();
    if (s.live) {
        for (var i = t; i < n; i += COOP_WG) {
            for (var j = 0u; j < i; j++) {
                sset(fb + hidx(i, j), sget(fb + hidx(i, j)) / (coop_diag[j]));
            }
            sset(fb + hidx(i, i), coop_diag[i]);
        }
    }
    storageBarrier();
    if (s.live && t == 0u) {
        control[s.pr.cb + CTL_TRIAL_OK] = select(0.0, 1.0, ok);
        if (ok) {
            step_from_factor(s.pr);
        }
    }
}
