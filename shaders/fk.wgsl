// Batched forward kinematics of a compiled MJCF tree, one invocation per pose, with per-pose
// scale-group deltas and marker offsets (MuJoCo mj_kinematics semantics; see ik/src/fk/mod.rs).
//   default: FK, writes xpos / xquat / site_xpos;
//   VJP:     FK into scratch, then a reverse sweep: dL/d(qvel), dL/d(delta), dL/d(offsets);
//   JAC:     FK into scratch (VJP and JAC also set SCRATCH) with every DOF's world axis and anchor, then mj_jacSite's jacp.
// The tree lives in one u32 buffer (floats bitcast) so the three variants fit in 8 bindings.
//   body  (16 words): parent, jnt_adr, jnt_num, flags (1 = free root), pos xyz, quat wxyz,
//                     group mask, subtree end (bodies b..end are b's subtree), 3 × 0;
//   joint (12 words): kind (0 free, 1 ball, 2 slide, 3 hinge), qpos_adr, dof_adr, 0,
//                     pos xyz, axis xyz, ref, 0;
//   site  (4 words):  body, pos xyz.

struct Params {
    batch: u32,
    nbody: u32,
    nsite: u32,
    nq: u32,
    nv: u32,
    ngroups: u32,
    has_delta: u32,
    has_offsets: u32,
    joint_base: u32,
    site_base: u32,
    off_q: u32,
    off_d: u32,
    off_o: u32,
    off_a: u32,
    off_b: u32,
    off_c: u32,
    off_e: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> model: array<u32>;
@group(0) @binding(2) var<storage, read> qpos: array<f32>;
@group(0) @binding(3) var<storage, read> delta: array<f32>;
@group(0) @binding(4) var<storage, read> offsets: array<f32>;
#if VJP
@group(0) @binding(5) var<storage, read> g_site: array<f32>;
@group(0) @binding(6) var<storage, read> g_xpos: array<f32>;
@group(0) @binding(7) var<storage, read_write> grad: array<f32>;
@group(0) @binding(8) var<storage, read_write> scratch: array<f32>;
#else
#if JAC
@group(0) @binding(5) var<storage, read_write> jac: array<f32>;
@group(0) @binding(6) var<storage, read_write> scratch: array<f32>;
#else
@group(0) @binding(5) var<storage, read_write> xpos: array<f32>;
@group(0) @binding(6) var<storage, read_write> xquat: array<f32>;
@group(0) @binding(7) var<storage, read_write> site_xpos: array<f32>;
#endif
#endif

const MIN_SCALE: f32 = 0.05;
const MAX_SCALE: f32 = 5.0;
// Scratch per body: pos (3), quat (4), S (3), T (3), dL/ds (1), pad (2).
const SB: u32 = 16u;

fn mf(i: u32) -> f32 {
    return bitcast<f32>(model[i]);
}

fn mv3(i: u32) -> vec3<f32> {
    return vec3<f32>(mf(i), mf(i + 1u), mf(i + 2u));
}

fn qmul(a: vec4<f32>, b: vec4<f32>) -> vec4<f32> {
    return vec4<f32>(
        a.x * b.x - a.y * b.y - a.z * b.z - a.w * b.w,
        a.x * b.y + a.y * b.x + a.z * b.w - a.w * b.z,
        a.x * b.z - a.y * b.w + a.z * b.x + a.w * b.y,
        a.x * b.w + a.y * b.z - a.z * b.y + a.w * b.x,
    );
}

// Quaternions are (w, x, y, z) in .xyzw.
fn qrot(q: vec4<f32>, v: vec3<f32>) -> vec3<f32> {
    let u = q.yzw;
    let t = 2.0 * cross(u, v);
    return v + q.x * t + cross(u, t);
}

fn qrot_t(q: vec4<f32>, v: vec3<f32>) -> vec3<f32> {
    return qrot(vec4<f32>(q.x, -q.yzw), v);
}

fn axis_angle(axis: vec3<f32>, angle: f32) -> vec4<f32> {
    let h = 0.5 * angle;
    return vec4<f32>(cos(h), sin(h) * axis);
}

fn unit_quat(q: vec4<f32>) -> vec4<f32> {
    let n = length(q);
    if (n < 1e-30) {
        return vec4<f32>(1.0, 0.0, 0.0, 0.0);
    }
    return q / n;
}

fn raw_scale(pose: u32, b: u32) -> f32 {
    var s = 1.0;
    if (p.has_delta != 0u) {
        let mask = model[b * 16u + 11u];
        for (var g = 0u; g < p.ngroups; g++) {
            if ((mask & (1u << g)) != 0u) {
                s += delta[p.off_d + pose * p.ngroups + g];
            }
        }
    }
    return s;
}

fn body_scale(pose: u32, b: u32) -> f32 {
    return clamp(raw_scale(pose, b), MIN_SCALE, MAX_SCALE);
}

fn q_at(pose: u32, i: u32) -> f32 {
    return qpos[p.off_q + pose * p.nq + i];
}

fn offset_of(pose: u32, k: u32) -> vec3<f32> {
    if (p.has_offsets == 0u) {
        return vec3<f32>(0.0);
    }
    let o = p.off_o + (pose * p.nsite + k) * 3u;
    return vec3<f32>(offsets[o], offsets[o + 1u], offsets[o + 2u]);
}

// Frame of a body and, per joint of it, the world axis and anchor its DOFs act with.
struct Frame {
    pos: vec3<f32>,
    quat: vec4<f32>,
}

#if SCRATCH
fn st(pose: u32, b: u32) -> u32 {
    return (pose * p.nbody + b) * SB;
}
fn get_pos(pose: u32, b: u32) -> vec3<f32> {
    let i = p.off_b + st(pose, b);
    return vec3<f32>(scratch[i], scratch[i + 1u], scratch[i + 2u]);
}
fn get_quat(pose: u32, b: u32) -> vec4<f32> {
    let i = p.off_b + st(pose, b) + 3u;
    return vec4<f32>(scratch[i], scratch[i + 1u], scratch[i + 2u], scratch[i + 3u]);
}
fn put_frame(pose: u32, b: u32, f: Frame) {
    let i = p.off_b + st(pose, b);
    scratch[i] = f.pos.x;
    scratch[i + 1u] = f.pos.y;
    scratch[i + 2u] = f.pos.z;
    scratch[i + 3u] = f.quat.x;
    scratch[i + 4u] = f.quat.y;
    scratch[i + 5u] = f.quat.z;
    scratch[i + 6u] = f.quat.w;
}
#else
fn get_pos(pose: u32, b: u32) -> vec3<f32> {
    let i = p.off_a + (pose * p.nbody + b) * 3u;
    return vec3<f32>(xpos[i], xpos[i + 1u], xpos[i + 2u]);
}
fn get_quat(pose: u32, b: u32) -> vec4<f32> {
    let i = p.off_b + (pose * p.nbody + b) * 4u;
    return vec4<f32>(xquat[i], xquat[i + 1u], xquat[i + 2u], xquat[i + 3u]);
}
fn put_frame(pose: u32, b: u32, f: Frame) {
    let i = p.off_a + (pose * p.nbody + b) * 3u;
    xpos[i] = f.pos.x;
    xpos[i + 1u] = f.pos.y;
    xpos[i + 2u] = f.pos.z;
    let j = p.off_b + (pose * p.nbody + b) * 4u;
    xquat[j] = f.quat.x;
    xquat[j + 1u] = f.quat.y;
    xquat[j + 2u] = f.quat.z;
    xquat[j + 3u] = f.quat.w;
}
#endif

// DOF callback targets: what a variant does with each DOF's world axis/anchor while a body's
// joints are replayed. FK ignores them; VJP turns them into gradients; JAC stores them.
#if VJP
var<private> s_acc: vec3<f32>;
var<private> t_acc: vec3<f32>;
fn on_dof(pose: u32, b: u32, d: u32, axis: vec3<f32>, anchor: vec3<f32>, rot: bool) {
    var g: f32;
    if (rot) {
        g = dot(axis, t_acc - cross(anchor, s_acc));
    } else {
        g = dot(axis, s_acc);
    }
    grad[p.off_c + pose * (p.nv + p.ngroups + 3u * p.nsite) + d] = g;
}
#else
#if JAC
// DOF frames after the body frames: per DOF axis (3), anchor (3), rot flag (1), body (1).
fn dof_base(pose: u32) -> u32 {
    return p.off_b + p.batch * p.nbody * SB + pose * p.nv * 8u;
}
fn on_dof(pose: u32, b: u32, d: u32, axis: vec3<f32>, anchor: vec3<f32>, rot: bool) {
    let i = dof_base(pose) + d * 8u;
    scratch[i] = axis.x;
    scratch[i + 1u] = axis.y;
    scratch[i + 2u] = axis.z;
    scratch[i + 3u] = anchor.x;
    scratch[i + 4u] = anchor.y;
    scratch[i + 5u] = anchor.z;
    scratch[i + 6u] = select(0.0, 1.0, rot);
    scratch[i + 7u] = f32(b);
}
#else
fn on_dof(pose: u32, b: u32, d: u32, axis: vec3<f32>, anchor: vec3<f32>, rot: bool) {
}
#endif
#endif

// Pose of body b from its parent's (already computed) frame, replaying its joints in order.
fn body_frame(pose: u32, b: u32, emit: bool) -> Frame {
    let rec = b * 16u;
    let parent = model[rec];
    let jadr = model[rec + 1u];
    let jnum = model[rec + 2u];
    var f: Frame;
    if ((model[rec + 3u] & 1u) != 0u) {
        let j = p.joint_base + jadr * 12u;
        let a = model[j + 1u];
        let d = model[j + 2u];
        f.pos = vec3<f32>(q_at(pose, a), q_at(pose, a + 1u), q_at(pose, a + 2u));
        f.quat = unit_quat(vec4<f32>(q_at(pose, a + 3u), q_at(pose, a + 4u), q_at(pose, a + 5u), q_at(pose, a + 6u)));
        if (emit) {
            on_dof(pose, b, d, vec3<f32>(1.0, 0.0, 0.0), f.pos, false);
            on_dof(pose, b, d + 1u, vec3<f32>(0.0, 1.0, 0.0), f.pos, false);
            on_dof(pose, b, d + 2u, vec3<f32>(0.0, 0.0, 1.0), f.pos, false);
            on_dof(pose, b, d + 3u, qrot(f.quat, vec3<f32>(1.0, 0.0, 0.0)), f.pos, true);
            on_dof(pose, b, d + 4u, qrot(f.quat, vec3<f32>(0.0, 1.0, 0.0)), f.pos, true);
            on_dof(pose, b, d + 5u, qrot(f.quat, vec3<f32>(0.0, 0.0, 1.0)), f.pos, true);
        }
        return f;
    }
    var ppos = vec3<f32>(0.0);
    var pquat = vec4<f32>(1.0, 0.0, 0.0, 0.0);
    if (parent != 0u) {
        ppos = get_pos(pose, parent);
        pquat = get_quat(pose, parent);
    }
    f.pos = ppos + qrot(pquat, body_scale(pose, parent) * mv3(rec + 4u));
    f.quat = qmul(pquat, vec4<f32>(mf(rec + 7u), mf(rec + 8u), mf(rec + 9u), mf(rec + 10u)));
    var ball_dof = 0xffffffffu;
    var ball_anchor = vec3<f32>(0.0);
    for (var k = 0u; k < jnum; k++) {
        let j = p.joint_base + (jadr + k) * 12u;
        let kind = model[j];
        let a = model[j + 1u];
        let d = model[j + 2u];
        let jpos = mv3(j + 4u);
        let jaxis = mv3(j + 7u);
        let anchor = f.pos + qrot(f.quat, jpos);
        let axis = qrot(f.quat, jaxis);
        if (kind == 2u) {
            f.pos += axis * (q_at(pose, a) - mf(j + 10u));
            if (emit) {
                on_dof(pose, b, d, axis, anchor, false);
            }
        } else if (kind == 3u) {
            f.quat = qmul(f.quat, axis_angle(jaxis, q_at(pose, a) - mf(j + 10u)));
            f.pos = anchor - qrot(f.quat, jpos);
            if (emit) {
                on_dof(pose, b, d, axis, anchor, true);
            }
        } else if (kind == 1u) {
            f.quat = qmul(f.quat, unit_quat(vec4<f32>(q_at(pose, a), q_at(pose, a + 1u), q_at(pose, a + 2u), q_at(pose, a + 3u))));
            f.pos = anchor - qrot(f.quat, jpos);
            ball_dof = d;
            ball_anchor = anchor;
        }
    }
    f.quat = unit_quat(f.quat);
    if (emit && ball_dof != 0xffffffffu) {
        on_dof(pose, b, ball_dof, qrot(f.quat, vec3<f32>(1.0, 0.0, 0.0)), ball_anchor, true);
        on_dof(pose, b, ball_dof + 1u, qrot(f.quat, vec3<f32>(0.0, 1.0, 0.0)), ball_anchor, true);
        on_dof(pose, b, ball_dof + 2u, qrot(f.quat, vec3<f32>(0.0, 0.0, 1.0)), ball_anchor, true);
    }
    return f;
}

fn site_world(pose: u32, k: u32) -> vec3<f32> {
    let r = p.site_base + k * 4u;
    let b = model[r];
    let local = body_scale(pose, b) * mv3(r + 1u) + offset_of(pose, k);
    if (b == 0u) {
        return local;
    }
    return get_pos(pose, b) + qrot(get_quat(pose, b), local);
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let pose = gid.x + gid.y * nwg.x * 64u;
    if (pose >= p.batch) {
        return;
    }
#if JAC
    let emit = true;
#else
    let emit = false;
#endif
    // The world body is the identity; written so every output row is defined.
    put_frame(pose, 0u, Frame(vec3<f32>(0.0), vec4<f32>(1.0, 0.0, 0.0, 0.0)));
    for (var b = 1u; b < p.nbody; b++) {
        put_frame(pose, b, body_frame(pose, b, emit));
    }
#if VJP
    let gw = p.nv + p.ngroups + 3u * p.nsite;
    let g0 = p.off_c + pose * gw;
    // Per body: S = Σ g over its points, T = Σ x × g, and dL/ds of its own scale.
    for (var b = 0u; b < p.nbody; b++) {
        let i = p.off_a + (pose * p.nbody + b) * 3u;
        let g = vec3<f32>(g_xpos[i], g_xpos[i + 1u], g_xpos[i + 2u]);
        let s = p.off_b + st(pose, b);
        var x = vec3<f32>(0.0);
        if (b != 0u) {
            x = get_pos(pose, b);
        }
        let t = cross(x, g);
        scratch[s + 7u] = g.x;
        scratch[s + 8u] = g.y;
        scratch[s + 9u] = g.z;
        scratch[s + 10u] = t.x;
        scratch[s + 11u] = t.y;
        scratch[s + 12u] = t.z;
        scratch[s + 13u] = 0.0;
    }
    for (var k = 0u; k < p.nsite; k++) {
        let i = p.off_e + (pose * p.nsite + k) * 3u;
        let g = vec3<f32>(g_site[i], g_site[i + 1u], g_site[i + 2u]);
        let r = p.site_base + k * 4u;
        let b = model[r];
        var quat = vec4<f32>(1.0, 0.0, 0.0, 0.0);
        if (b != 0u) {
            quat = get_quat(pose, b);
        }
        let x = site_world(pose, k);
        let gl = qrot_t(quat, g);
        let go = g0 + p.nv + p.ngroups + 3u * k;
        grad[go] = gl.x;
        grad[go + 1u] = gl.y;
        grad[go + 2u] = gl.z;
        let s = p.off_b + st(pose, b);
        let t = cross(x, g);
        scratch[s + 7u] += g.x;
        scratch[s + 8u] += g.y;
        scratch[s + 9u] += g.z;
        scratch[s + 10u] += t.x;
        scratch[s + 11u] += t.y;
        scratch[s + 12u] += t.z;
        scratch[s + 13u] += dot(qrot(quat, mv3(r + 1u)), g);
    }
    // Children follow parents in MuJoCo order: one reverse sweep completes every subtree
    // before its own joints read it.
    for (var b = p.nbody - 1u; b >= 1u; b--) {
        let s = p.off_b + st(pose, b);
        s_acc = vec3<f32>(scratch[s + 7u], scratch[s + 8u], scratch[s + 9u]);
        t_acc = vec3<f32>(scratch[s + 10u], scratch[s + 11u], scratch[s + 12u]);
        _ = body_frame(pose, b, true);
        let rec = b * 16u;
        let parent = model[rec];
        let ps = p.off_b + st(pose, parent);
        if ((model[rec + 3u] & 1u) == 0u) {
            var pquat = vec4<f32>(1.0, 0.0, 0.0, 0.0);
            if (parent != 0u) {
                pquat = get_quat(pose, parent);
            }
            scratch[ps + 13u] += dot(qrot(pquat, mv3(rec + 4u)), s_acc);
        }
        scratch[ps + 7u] += s_acc.x;
        scratch[ps + 8u] += s_acc.y;
        scratch[ps + 9u] += s_acc.z;
        scratch[ps + 10u] += t_acc.x;
        scratch[ps + 11u] += t_acc.y;
        scratch[ps + 12u] += t_acc.z;
    }
    // Body-scale gradients to group deltas, zero where the clip is active.
    for (var g = 0u; g < p.ngroups; g++) {
        var acc = 0.0;
        for (var b = 0u; b < p.nbody; b++) {
            let mask = model[b * 16u + 11u];
            let raw = raw_scale(pose, b);
            if ((mask & (1u << g)) != 0u && raw > MIN_SCALE && raw < MAX_SCALE) {
                acc += scratch[p.off_b + st(pose, b) + 13u];
            }
        }
        grad[g0 + p.nv + g] = acc;
    }
#else
#if JAC
    let dofs = dof_base(pose);
    for (var k = 0u; k < p.nsite; k++) {
        let x = site_world(pose, k);
        let b = model[p.site_base + k * 4u];
        let row = p.off_a + (pose * p.nsite + k) * 3u * p.nv;
        for (var d = 0u; d < p.nv; d++) {
            let i = dofs + d * 8u;
            let db = u32(scratch[i + 7u]);
            var col = vec3<f32>(0.0);
            if (db <= b && b < model[db * 16u + 12u]) {
                let axis = vec3<f32>(scratch[i], scratch[i + 1u], scratch[i + 2u]);
                let anchor = vec3<f32>(scratch[i + 3u], scratch[i + 4u], scratch[i + 5u]);
                if (scratch[i + 6u] != 0.0) {
                    col = cross(axis, x - anchor);
                } else {
                    col = axis;
                }
            }
            jac[row + d] = col.x;
            jac[row + p.nv + d] = col.y;
            jac[row + 2u * p.nv + d] = col.z;
        }
    }
#else
    for (var k = 0u; k < p.nsite; k++) {
        let x = site_world(pose, k);
        let i = p.off_c + (pose * p.nsite + k) * 3u;
        site_xpos[i] = x.x;
        site_xpos[i + 1u] = x.y;
        site_xpos[i + 2u] = x.z;
    }
#endif
#endif
}
