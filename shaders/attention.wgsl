// Fused multi-head scaled-dot-product attention, flash style: o = softmax(scale·q·kᵀ)·v per
// (batch, head), with an online softmax (running max and sum) so no score matrix is stored.
// Each invocation owns ROWS query rows (q and the output accumulator in registers, as vec4
// chunks); all invocations of a workgroup walk the same keys, KB at a time (the last block is
// padded with zero-weight keys). The host writes the unrolled code (DECL, BLOCK, STORE).
// SUBGROUP: a K or V row is loaded once per subgroup, each lane taking some vec4 chunks of it,
// and handed to every lane by subgroupBroadcast — on llvmpipe each per-lane load is a scalar loop
// over the SIMD lanes, a broadcast with a constant lane is one shuffle.
// VEC4: q, k and v are read as vec4 words (all offsets and strides are multiples of 4).
#if SUBGROUP
enable subgroups;
#endif

@group(0) @binding(0) var<uniform> p: Params;
#if VEC4
@group(0) @binding(1) var<storage, read> qs: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> ks: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> vs: array<vec4<f32>>;
fn ldq(i: u32) -> vec4<f32> {
    return qs[i >> 2u];
}
fn ldk(i: u32) -> vec4<f32> {
    return ks[i >> 2u];
}
fn ldv(i: u32) -> vec4<f32> {
    return vs[i >> 2u];
}
#else
@group(0) @binding(1) var<storage, read> qs: array<f32>;
@group(0) @binding(2) var<storage, read> ks: array<f32>;
@group(0) @binding(3) var<storage, read> vs: array<f32>;
fn ldq(i: u32) -> vec4<f32> {
    return vec4<f32>(qs[i], qs[i + 1u], qs[i + 2u], qs[i + 3u]);
}
fn ldk(i: u32) -> vec4<f32> {
    return vec4<f32>(ks[i], ks[i + 1u], ks[i + 2u], ks[i + 3u]);
}
fn ldv(i: u32) -> vec4<f32> {
    return vec4<f32>(vs[i], vs[i + 1u], vs[i + 2u], vs[i + 3u]);
}
#endif
@group(0) @binding(4) var<storage, read_write> o: array<f32>;

// One-dimensional workgroup (subgroup builtins require it); every invocation runs the key loop
// to the end, also past the last query row, so subgroup operations see all lanes.
@compute @workgroup_size({{WG}}, 1, 1)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) li: u32
#if SUBGROUP
    , @builtin(subgroup_invocation_id) lane: u32
#endif
) {
    let h = wid.y;
    let b = wid.z;
    let q0 = wid.x * {{ROWS_PER_WG}}u + li;
    let qlast = p.nq - 1u;
    let qbase = p.off_q + b * p.q_bs + h * p.q_hs;
    let kbase = p.off_k + b * p.k_bs + h * p.k_hs;
    let vbase = p.off_v + b * p.v_bs + h * p.v_hs;
    let sc = p.scale;
{{DECL}}
    let nk = p.nk;
    for (var j = 0u; j < nk; j += {{KB}}u) {
{{BLOCK}}
    }
    let obase = p.off_o + (b * p.nq * p.heads + h) * {{DH}}u;
{{STORE}}
}
