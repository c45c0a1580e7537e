// Layout kernels on raw 32-bit words (so one pipeline serves f32 and u32 tensors).
// Default: strided copy over an index space of RANK axes, stored innermost first:
//   out[off_o + Σ c_k·ostride_k] = x[off_x + Σ c_k·xstride_k].
// Permute, slice and concat differ only in the strides and offsets the host passes.
// GATHER: out[r, :] = table[idx[r], :], zeros for an index ≥ rows (dims[0].x = cols, .y = rows).

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> xs: array<u32>;
#if GATHER
@group(0) @binding(2) var<storage, read> idx: array<u32>;
@group(0) @binding(3) var<storage, read_write> os: array<u32>;
#else
@group(0) @binding(2) var<storage, read_write> os: array<u32>;
#endif

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let i = (wid.x + wid.y * nwg.x) * 256u + lid;
    if (i >= p.n) {
        return;
    }
#if GATHER
    let cols = p.dims[0].x;
    let r = i / cols;
    let c = i - r * cols;
    let t = idx[p.off_i + r];
    var v = 0u;
    if (t < p.dims[0].y) {
        v = xs[p.off_x + t * cols + c];
    }
    os[p.off_o + i] = v;
#else
    var rem = i;
    var sx = p.off_x;
    var so = p.off_o;
    for (var k = 0u; k < {{RANK}}u; k += 1u) {
        let d = p.dims[k / 4u][k % 4u];
        let q = rem / d;
        let c = rem - q * d;
        rem = q;
        sx += c * p.xstride[k / 4u][k % 4u];
        so += c * p.ostride[k / 4u][k % 4u];
    }
    os[so] = xs[sx];
#endif
}
