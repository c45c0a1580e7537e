// Batched forward kinematics, one invocation per pose, generated per model: the host
// (ik/src/fk/codegen.rs) unrolls the kinematic tree into straight-line code with the body
// offsets, orientations, joint axes and site positions as constants, so a pose costs only its
// own qpos loads and output stores (a tree walk reading the model from a buffer was 5×
// slower on llvmpipe, where every buffer load is a per-lane gather).
//   default: FK → xpos [B, nbody, 3], xquat [B, nbody, 4] (w, x, y, z), site_xpos [B, nsite, 3];
//   JAC:     site Jacobians (mj_jacSite jacp) → jac [B, nsite, 3, nv]; the unrolled part
//            only stores the DOF frames, and a loop writes the columns (unrolling the
//            nsite × nv block made the shader too large to compile quickly);
//   VJP:     reverse-mode product → grad [B, nv + ngroups + 3·nsite] (qvel, δ, offsets);
//   SITES:   site positions only → site_xy [B, 3·nsite rounded up to even] as vec2 stores (the
//            LM's and training's input: half the stores of FORWARD's sites, and no body poses).
// Per-pose scales come from group deltas δ [B, ngroups], clipped per body to [0.05, 5];
// offsets [B, nsite, 3] are added to the scaled site positions in their body frames.
// Quaternions are (w, x, y, z) held in .xyzw.

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> qpos: array<f32>;
@group(0) @binding(2) var<storage, read> delta: array<f32>;
@group(0) @binding(3) var<storage, read> offsets: array<f32>;
#if VJP
@group(0) @binding(4) var<storage, read> g_site: array<f32>;
@group(0) @binding(5) var<storage, read> g_xpos: array<f32>;
@group(0) @binding(6) var<storage, read_write> grad: array<f32>;
#else
#if SITES
@group(0) @binding(4) var<storage, read_write> site_xy: array<vec2<f32>>;
#else
#if JAC
@group(0) @binding(4) var<storage, read_write> jac: array<f32>;
// Per pose: every DOF's world axis, anchor and rotational flag (7), then the sites (3 each).
@group(0) @binding(5) var<storage, read_write> scratch: array<f32>;
// site body (nsite), DOF body (nv), subtree end per body (nbody): DOF d moves site k iff
// dof_body[d] <= site_body[k] < subtree_end[dof_body[d]] (depth-first order).
@group(0) @binding(6) var<storage, read> tables: array<u32>;
#else
@group(0) @binding(4) var<storage, read_write> xpos: array<f32>;
@group(0) @binding(5) var<storage, read_write> xquat: array<f32>;
@group(0) @binding(6) var<storage, read_write> site_xpos: array<f32>;
#endif
#endif
#endif

const NQ: u32 = {{NQ}}u;
const NV: u32 = {{NV}}u;
const NBODY: u32 = {{NBODY}}u;
const NSITE: u32 = {{NSITE}}u;
const NGROUPS: u32 = {{NGROUPS}}u;

fn q_at(base: u32, i: u32) -> f32 {
    return qpos[base + i];
}

fn q4(base: u32, i: u32) -> vec4<f32> {
    return vec4<f32>(qpos[base + i], qpos[base + i + 1u], qpos[base + i + 2u], qpos[base + i + 3u]);
}

fn offset_of(pose: u32, k: u32) -> vec3<f32> {
    if (p.has_offsets == 0u) {
        return vec3<f32>(0.0);
    }
    let o = p.off_o + (pose * NSITE + k) * 3u;
    return vec3<f32>(offsets[o], offsets[o + 1u], offsets[o + 2u]);
}

#if VJP
fn g3(buf_site: bool, base: u32, i: u32) -> vec3<f32> {
    let o = base + 3u * i;
    if (buf_site) {
        return vec3<f32>(g_site[o], g_site[o + 1u], g_site[o + 2u]);
    }
    return vec3<f32>(g_xpos[o], g_xpos[o + 1u], g_xpos[o + 2u]);
}
#endif

@compute @workgroup_size(WORKGROUP)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let pose = gid.x + gid.y * nwg.x * WORKGROUP;
    if (pose >= p.batch) {
        return;
    }
    let qb = p.off_q + pose * NQ;
    var dl: array<f32, {{NGROUPS_ARRAY}}>;
    if (p.has_delta != 0u) {
        for (var g = 0u; g < NGROUPS; g++) {
            dl[g] = delta[p.off_d + pose * NGROUPS + g];
        }
    }
{{BODY}}
#if JAC
    let fb = p.off_b + pose * (7u * NV + 3u * NSITE);
    let jb = p.off_a + pose * (3u * NSITE * NV);
    for (var k = 0u; k < NSITE; k++) {
        let si = fb + 7u * NV + 3u * k;
        let x = vec3<f32>(scratch[si], scratch[si + 1u], scratch[si + 2u]);
        let sbody = tables[k];
        let row = jb + 3u * NV * k;
        for (var d = 0u; d < NV; d++) {
            let db = tables[NSITE + d];
            var col = vec3<f32>(0.0);
            if (db <= sbody && sbody < tables[NSITE + NV + db]) {
                let i = fb + 7u * d;
                let axis = vec3<f32>(scratch[i], scratch[i + 1u], scratch[i + 2u]);
                if (scratch[i + 6u] != 0.0) {
                    col = cross(axis, x - vec3<f32>(scratch[i + 3u], scratch[i + 4u], scratch[i + 5u]));
                } else {
                    col = axis;
                }
            }
            jac[row + d] = col.x;
            jac[row + NV + d] = col.y;
            jac[row + 2u * NV + d] = col.z;
        }
    }
#endif
}
