// Adam, fused: one invocation per parameter reads its gradient, updates both moments and the
// parameter in place. The bias corrections and the learning rate come in p (the host keeps the
// step count and the schedule). Gradient-norm clipping reads the squared global norm that the
// SUMSQ pass left in `norm2` (no host round trip) and scales the gradient by
// min(1, max_norm / ‖g‖). SUMSQ entries write per-workgroup partial sums of g² and then add the
// partials in order: a two-pass reduction, deterministic run to run (no float atomics).

@group(0) @binding(0) var<uniform> p: Params;
#if SUMSQ
@group(0) @binding(1) var<storage, read> gs: array<f32>;
@group(0) @binding(2) var<storage, read_write> part: array<f32>;

var<workgroup> red: array<f32, 256>;

// Partial sums of g² (of g with p.acc = 1) over 1024-element chunks, one per workgroup, written at part[p.off_o + chunk].
@compute @workgroup_size(256)
fn partial(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let chunk = wid.x + wid.y * nwg.x;
    let first = chunk * 1024u + lid * 4u;
    var v = 0.0;
    for (var i = first; i < min(first + 4u, p.n); i++) {
        let g = gs[p.off_g + i];
        // A second level sums partial sums that are squares already (p.acc = 1).
        v += select(g * g, g, p.acc == 1u);
    }
    red[lid] = v;
    workgroupBarrier();
    for (var s = 128u; s > 0u; s >>= 1u) {
        if (lid < s) {
            red[lid] = red[lid] + red[lid + s];
        }
        workgroupBarrier();
    }
    if (lid == 0u && chunk * 1024u < p.n) {
        part[p.off_o + chunk] = red[0];
    }
}

#endif
#if TOTAL
@group(0) @binding(1) var<storage, read_write> part: array<f32>;

// part[p.off_o] (+)= Σ part[p.off_p .. p.off_p + p.n] in order (p.acc = 1 adds to the total so
// far: several tensors into one norm).
@compute @workgroup_size(1)
fn total() {
    var s = 0.0;
    for (var i = 0u; i < p.n; i++) {
        s += part[p.off_p + i];
    }
    if (p.acc == 1u) {
        part[p.off_o] = part[p.off_o] + s;
    } else {
        part[p.off_o] = s;
    }
}
#endif
#if !SUMSQ
#if !TOTAL
@group(0) @binding(1) var<storage, read> gs: array<f32>;
@group(0) @binding(2) var<storage, read> norm2: array<f32>;
@group(0) @binding(3) var<storage, read_write> ws: array<f32>;
@group(0) @binding(4) var<storage, read_write> ms: array<f32>;
@group(0) @binding(5) var<storage, read_write> vs: array<f32>;

// Four consecutive parameters per invocation (llvmpipe's cost is per invocation).
@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let first = ((wid.x + wid.y * nwg.x) * 256u + lid) * 4u;
    var scale = 1.0;
    if (p.max_norm > 0.0) {
        let norm = sqrt(norm2[p.off_p]);
        if (norm > p.max_norm) {
            scale = p.max_norm / norm;
        }
    }
    for (var i = first; i < min(first + 4u, p.n); i++) {
        var g = gs[p.off_g + i];
        if (scale != 1.0) {
            g = g * scale;
        }
        let m = p.beta1 * ms[p.off_m + i] + (1.0 - p.beta1) * g;
        let v = p.beta2 * vs[p.off_v + i] + (1.0 - p.beta2) * g * g;
        ms[p.off_m + i] = m;
        vs[p.off_v + i] = v;
        let mhat = m / p.bc1;
        let vhat = v / p.bc2;
        ws[p.off_w + i] = ws[p.off_w + i] - p.lr * mhat / (sqrt(vhat) + p.eps);
    }
}
#endif
#endif
