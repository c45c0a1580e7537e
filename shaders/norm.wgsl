// Row-wise kernels over the last axis, one 64-invocation workgroup per row:
// LAYERNORM: y = (x − mean) / sqrt(var + eps) · gamma + beta (biased variance, two passes);
// SOFTMAX:   y = exp(x − max) / Σ exp(x − max).
// VEC4 (columns and all offsets multiples of 4) moves vec4 words: on llvmpipe every load is a
// per-lane loop, so four values per load is most of the speed.

#if VEC4
alias V = vec4<f32>;
fn hsum(v: V) -> f32 {
    return v.x + v.y + v.z + v.w;
}
fn hmax(v: V) -> f32 {
    return max(max(v.x, v.y), max(v.z, v.w));
}
const W: u32 = 4u;
#else
alias V = f32;
fn hsum(v: V) -> f32 {
    return v;
}
fn hmax(v: V) -> f32 {
    return v;
}
const W: u32 = 1u;
#endif

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> xs: array<V>;
@group(0) @binding(2) var<storage, read_write> ys: array<V>;
#if LAYERNORM
@group(0) @binding(3) var<storage, read> gamma: array<V>;
@group(0) @binding(4) var<storage, read> beta: array<V>;
#endif

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let row = wid.x + wid.y * nwg.x;
    if (row >= p.rows) {
        return;
    }
    // Everything below counts in words of W floats.
    let n = p.cols / W;
    let xb = (p.off_x + row * p.cols) / W;
    let yb = (p.off_y + row * p.cols) / W;
#if LAYERNORM
    var s = V(0.0);
    for (var c = lid; c < n; c += 64u) {
        s += xs[xb + c];
    }
    let mean = wg_sum(hsum(s), lid) / f32(p.cols);
    var q = V(0.0);
    for (var c = lid; c < n; c += 64u) {
        let d = xs[xb + c] - V(mean);
        q = fma(d, d, q);
    }
    let inv = inverseSqrt(wg_sum(hsum(q), lid) / f32(p.cols) + p.eps);
    let gb = p.off_g / W;
    let bb = p.off_b / W;
    for (var c = lid; c < n; c += 64u) {
        ys[yb + c] = (xs[xb + c] - V(mean)) * inv * gamma[gb + c] + beta[bb + c];
    }
#else
    var m = V(-3.4028235e38);
    for (var c = lid; c < n; c += 64u) {
        m = max(m, xs[xb + c]);
    }
    let mx = wg_max(hmax(m), lid);
    var s = V(0.0);
    for (var c = lid; c < n; c += 64u) {
        s += exp(xs[xb + c] - V(mx));
    }
    let inv = 1.0 / wg_sum(hsum(s), lid);
    for (var c = lid; c < n; c += 64u) {
        ys[yb + c] = exp(xs[xb + c] - V(mx)) * inv;
    }
#endif
}
