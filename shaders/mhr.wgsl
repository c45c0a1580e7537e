// MHR (Momentum Human Rig) kernels; the dense products (blendshapes, the 3000→3V corrective
// layer) use the engine's matmul, everything sparse or per joint lives here. One entry point per
// kernel (model/src/mhr/gpu/kernels.rs dispatches each by name):
// sparse_rows:      y[b, r] = Σ_k w_k · x[b, col_k] over CSR row r (parameter transform;
//                   corrective layer 0 with RELU).
// skeleton:         one invocation per batch item walks the joints in order (parents precede
//                   children): local state, global FK with scale propagation, skinning
//                   transforms, corrective features (NO_PREROTATIONS, NO_SCALE_PROPAGATION:
//                   the test-only ablations).
// skin_vertices:    one invocation per (batch item, vertex): linear blend skinning of the
//                   corrected rest (CORR adds the correctives, WRITE_REST stores the corrected rest).
// keypoint_rows:    one invocation per (batch item, keypoint row) over [vertices; joint translations].
// to_camera_metres: cm model axes → metres camera axes (y and z negated), from points with any stride.
// Each entry point has its own parameter struct and bindings (naga checks bindings per entry
// point, so their slots may coincide); the structs and WG, RIG_WORDS, STATE_WORDS, NO_PARENT come
// from kernels.rs (gpu_struct!, wgsl_consts!).
// Sparse entries are `(column, weight bits)` vec2<u32> words so one load fetches both.
// Every storage index carries its tensor's word offset, so views work without copies.

fn linear_id(wid: vec3<u32>, nwg: vec3<u32>, lid: u32) -> u32 {
    return (wid.x + wid.y * nwg.x) * WG + lid;
}

// Hamilton product of xyzw quaternions.
fn qmul_xyzw(a: vec4<f32>, b: vec4<f32>) -> vec4<f32> {
    return vec4<f32>(
        a.w * b.x + a.x * b.w + a.y * b.z - a.z * b.y,
        a.w * b.y - a.x * b.z + a.y * b.w + a.z * b.x,
        a.w * b.z + a.x * b.y - a.y * b.x + a.z * b.w,
        a.w * b.w - a.x * b.x - a.y * b.y - a.z * b.z,
    );
}

// Upstream renormalises with torch's F.normalize (eps 1e-12) before every product.
fn qnormalize_xyzw(q: vec4<f32>) -> vec4<f32> {
    return q / max(length(q), 1e-12);
}

fn qrotate_xyzw(q: vec4<f32>, v: vec3<f32>) -> vec3<f32> {
    let av = cross(q.xyz, v);
    let aav = cross(q.xyz, av);
    return v + 2.0 * (av * q.w + aav);
}

struct State {
    t: vec3<f32>,
    q: vec4<f32>,
    s: f32,
}

// parent ∘ child; `scale_prop` false is the test-only ablation that forgets the parent's scale.
fn compose(p: State, c: State, scale_prop: bool) -> State {
    let q1 = qnormalize_xyzw(p.q);
    let q2 = qnormalize_xyzw(c.q);
    var ps = p.s;
    if (!scale_prop) {
        ps = 1.0;
    }
    return State(p.t + ps * qrotate_xyzw(q1, c.t), qmul_xyzw(q1, q2), ps * c.s);
}

// Quaternion of Rz·Ry·Rx (x applied first).
fn euler_xyz_quat_xyzw(r: vec3<f32>) -> vec4<f32> {
    let h = 0.5 * r;
    let sr = sin(h.x);
    let cr = cos(h.x);
    let sp = sin(h.y);
    let cp = cos(h.y);
    let sy = sin(h.z);
    let cy = cos(h.z);
    return vec4<f32>(
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    );
}

// ---- sparse_rows (sparse) ----
// y[b, r] = Σ_k w_k · x[b, col_k] over CSR row r; RELU clamps at 0.

@group(0) @binding(0) var<uniform> sp: SparseParams;
@group(0) @binding(1) var<storage, read> sparse_x: array<f32>;
@group(0) @binding(2) var<storage, read> sparse_ptr: array<u32>;
@group(0) @binding(3) var<storage, read> sparse_ent: array<vec2<u32>>;
@group(0) @binding(4) var<storage, read_write> sparse_y: array<f32>;

@compute @workgroup_size(WG)
fn sparse_rows(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let i = linear_id(wid, nwg, lid);
    if (i >= sp.rows * sp.batch) {
        return;
    }
    let b = i / sp.rows;
    let r = i - b * sp.rows;
    let xb = sp.off_x + b * sp.cols;
    var acc = 0.0;
    for (var k = sparse_ptr[sp.off_ptr + r]; k < sparse_ptr[sp.off_ptr + r + 1u]; k++) {
        let e = sparse_ent[sp.off_ent + k];
        acc = fma(bitcast<f32>(e.y), sparse_x[xb + e.x], acc);
    }
#if RELU
    acc = max(acc, 0.0);
#endif
    sparse_y[sp.off_y + i] = acc;
}

// ---- skeleton (skeleton) ----
// One invocation per batch item walks the joints in order (parents precede children).

@group(0) @binding(0) var<uniform> sk: SkeletonParams;
@group(0) @binding(1) var<storage, read> jp: array<f32>;
// Per joint 16 floats: offset (3), unused, pre-rotation xyzw (4), inverse bind pose [t, q, s] (8).
@group(0) @binding(2) var<storage, read> rig: array<f32>;
@group(0) @binding(3) var<storage, read> parents: array<u32>;
@group(0) @binding(4) var<storage, read_write> local_out: array<f32>;
@group(0) @binding(5) var<storage, read_write> global_out: array<f32>;
@group(0) @binding(6) var<storage, read_write> skin_out: array<f32>;
@group(0) @binding(7) var<storage, read_write> feat_out: array<f32>;

fn store_local(o: u32, s: State) {
    local_out[o] = s.t.x;
    local_out[o + 1u] = s.t.y;
    local_out[o + 2u] = s.t.z;
    local_out[o + 3u] = s.q.x;
    local_out[o + 4u] = s.q.y;
    local_out[o + 5u] = s.q.z;
    local_out[o + 6u] = s.q.w;
    local_out[o + 7u] = s.s;
}

fn store_global(o: u32, s: State) {
    global_out[o] = s.t.x;
    global_out[o + 1u] = s.t.y;
    global_out[o + 2u] = s.t.z;
    global_out[o + 3u] = s.q.x;
    global_out[o + 4u] = s.q.y;
    global_out[o + 5u] = s.q.z;
    global_out[o + 6u] = s.q.w;
    global_out[o + 7u] = s.s;
}

fn store_skin(o: u32, s: State) {
    skin_out[o] = s.t.x;
    skin_out[o + 1u] = s.t.y;
    skin_out[o + 2u] = s.t.z;
    skin_out[o + 3u] = s.q.x;
    skin_out[o + 4u] = s.q.y;
    skin_out[o + 5u] = s.q.z;
    skin_out[o + 6u] = s.q.w;
    skin_out[o + 7u] = s.s;
}

fn load_global(base: u32) -> State {
    return State(
        vec3<f32>(global_out[base], global_out[base + 1u], global_out[base + 2u]),
        vec4<f32>(global_out[base + 3u], global_out[base + 4u], global_out[base + 5u], global_out[base + 6u]),
        global_out[base + 7u],
    );
}

@compute @workgroup_size(WG)
fn skeleton(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let b = linear_id(wid, nwg, lid);
    if (b >= sk.batch) {
        return;
    }
    let nf = 6u * (sk.joints - sk.skipped);
    for (var j = 0u; j < sk.joints; j++) {
        let jb = sk.off_jp + (b * sk.joints + j) * 7u;
        let rb = sk.off_rig + j * RIG_WORDS;
        let r = vec3<f32>(jp[jb + 3u], jp[jb + 4u], jp[jb + 5u]);
        let qe = euler_xyz_quat_xyzw(r);
#if NO_PREROTATIONS
        let q = qe;
#else
        let q = qmul_xyzw(vec4<f32>(rig[rb + 4u], rig[rb + 5u], rig[rb + 6u], rig[rb + 7u]), qe);
#endif
        let t = vec3<f32>(rig[rb], rig[rb + 1u], rig[rb + 2u]) + vec3<f32>(jp[jb], jp[jb + 1u], jp[jb + 2u]);
        let loc = State(t, q, exp2(jp[jb + 6u]));
        let sb = (b * sk.joints + j) * STATE_WORDS;
        store_local(sk.off_local + sb, loc);
        let par = parents[sk.off_par + j];
        var g: State;
        if (par == NO_PARENT) {
            g = State(loc.t, qnormalize_xyzw(loc.q), loc.s);
        } else {
#if NO_SCALE_PROPAGATION
            g = compose(load_global(sk.off_global + (b * sk.joints + par) * STATE_WORDS), loc, false);
#else
            g = compose(load_global(sk.off_global + (b * sk.joints + par) * STATE_WORDS), loc, true);
#endif
        }
        store_global(sk.off_global + sb, g);
        let ibp = State(
            vec3<f32>(rig[rb + 8u], rig[rb + 9u], rig[rb + 10u]),
            vec4<f32>(rig[rb + 11u], rig[rb + 12u], rig[rb + 13u], rig[rb + 14u]),
            rig[rb + 15u],
        );
        let m = compose(g, ibp, true);
        store_skin(sk.off_skin + sb, State(m.t, qnormalize_xyzw(m.q), m.s));
        if (j >= sk.skipped) {
            // First two columns of Rz·Ry·Rx minus the identity's, so the rest pose gives zeros.
            let sx = sin(r.x);
            let cx = cos(r.x);
            let sy = sin(r.y);
            let cy = cos(r.y);
            let sz = sin(r.z);
            let cz = cos(r.z);
            let fb = sk.off_feat + b * nf + (j - sk.skipped) * 6u;
            feat_out[fb] = cy * cz - 1.0;
            feat_out[fb + 1u] = cy * sz;
            feat_out[fb + 2u] = -sy;
            feat_out[fb + 3u] = -cx * sz + sx * sy * cz;
            feat_out[fb + 4u] = cx * cz + sx * sy * sz - 1.0;
            feat_out[fb + 5u] = sx * cy;
        }
    }
}

// ---- skin_vertices (skin) ----
// One invocation per (batch item, vertex).

@group(0) @binding(0) var<uniform> sn: SkinParams;
@group(0) @binding(1) var<storage, read> rest: array<f32>;
@group(0) @binding(2) var<storage, read> skin_ptr: array<u32>;
@group(0) @binding(3) var<storage, read> skin_ent: array<vec2<u32>>;
// Skinning transforms as two vec4 words per joint, (t, qx) and (qy, qz, qw, s): on llvmpipe each
// load is a per-lane loop, so wide loads are most of this kernel's speed.
@group(0) @binding(4) var<storage, read> xf: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read_write> skinned: array<f32>;
#if CORR
// Corrective offsets as the transposed matmul leaves them: [3·V, B].
@group(0) @binding(6) var<storage, read> corr: array<f32>;
#endif
#if WRITE_REST
@group(0) @binding({{BIND_RESTC}}) var<storage, read_write> restc: array<f32>;
#endif

@compute @workgroup_size(WG)
fn skin_vertices(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let i = linear_id(wid, nwg, lid);
    if (i >= sn.verts * sn.batch) {
        return;
    }
    let b = i / sn.verts;
    let v = i - b * sn.verts;
    let rb = sn.off_rest + b * sn.rest_stride + 3u * v;
    var x = vec3<f32>(rest[rb], rest[rb + 1u], rest[rb + 2u]);
#if CORR
    let cb = sn.off_corr + 3u * v * sn.batch + b;
    x += vec3<f32>(corr[cb], corr[cb + sn.batch], corr[cb + 2u * sn.batch]);
#endif
#if WRITE_REST
    let ob = sn.off_restc + 3u * i;
    restc[ob] = x.x;
    restc[ob + 1u] = x.y;
    restc[ob + 2u] = x.z;
#endif
    var acc = vec3<f32>(0.0);
    for (var k = skin_ptr[sn.off_ptr + v]; k < skin_ptr[sn.off_ptr + v + 1u]; k++) {
        let e = skin_ent[sn.off_ent + k];
        let xb = sn.off_xf + (b * sn.joints + e.x) * 2u;
        let lo = xf[xb];
        let hi = xf[xb + 1u];
        acc += bitcast<f32>(e.y) * (lo.xyz + qrotate_xyzw(vec4<f32>(lo.w, hi.xyz), hi.w * x));
    }
    let o = sn.off_out + 3u * i;
    skinned[o] = acc.x;
    skinned[o + 1u] = acc.y;
    skinned[o + 2u] = acc.z;
}

// ---- keypoint_rows (keypoints) ----
// One invocation per (batch item, keypoint row) over [vertices; joint translations].

@group(0) @binding(0) var<uniform> kp: KeypointParams;
@group(0) @binding(1) var<storage, read> kp_verts: array<f32>;
@group(0) @binding(2) var<storage, read> kp_global: array<f32>;
@group(0) @binding(3) var<storage, read> kp_ptr: array<u32>;
@group(0) @binding(4) var<storage, read> kp_ent: array<vec2<u32>>;
@group(0) @binding(5) var<storage, read_write> kp_out: array<f32>;

@compute @workgroup_size(WG)
fn keypoint_rows(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let i = linear_id(wid, nwg, lid);
    if (i >= kp.rows * kp.batch) {
        return;
    }
    let b = i / kp.rows;
    let r = i - b * kp.rows;
    var acc = vec3<f32>(0.0);
    for (var k = kp_ptr[kp.off_ptr + r]; k < kp_ptr[kp.off_ptr + r + 1u]; k++) {
        let e = kp_ent[kp.off_ent + k];
        let c = e.x;
        let w = bitcast<f32>(e.y);
        var x: vec3<f32>;
        if (c < kp.verts) {
            let vb = kp.off_v + (b * kp.verts + c) * 3u;
            x = vec3<f32>(kp_verts[vb], kp_verts[vb + 1u], kp_verts[vb + 2u]);
        } else {
            let gb = kp.off_g + (b * kp.joints + c - kp.verts) * STATE_WORDS;
            x = vec3<f32>(kp_global[gb], kp_global[gb + 1u], kp_global[gb + 2u]);
        }
        acc = fma(vec3<f32>(w), x, acc);
    }
    let o = kp.off_out + 3u * i;
    kp_out[o] = acc.x;
    kp_out[o + 1u] = acc.y;
    kp_out[o + 2u] = acc.z;
}

// ---- to_camera_metres (camera) ----
// cm model axes → metres camera axes (y and z negated).

@group(0) @binding(0) var<uniform> cam: CameraParams;
@group(0) @binding(1) var<storage, read> cam_src: array<f32>;
@group(0) @binding(2) var<storage, read_write> cam_dst: array<f32>;

@compute @workgroup_size(WG)
fn to_camera_metres(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let i = linear_id(wid, nwg, lid);
    if (i >= cam.points) {
        return;
    }
    let s = cam.off_in + i * cam.stride;
    let d = cam.off_out + 3u * i;
    cam_dst[d] = cam_src[s] / 100.0;
    cam_dst[d + 1u] = -cam_src[s + 1u] / 100.0;
    cam_dst[d + 2u] = -cam_src[s + 2u] / 100.0;
}
