// Row-wise kernels over the last axis, one 64-invocation workgroup per row:
// LAYERNORM: y = (x − mean) / sqrt(var + eps) · gamma + beta (biased variance, two passes);
// SOFTMAX:   y = exp(x − max) / Σ exp(x − max).

struct Params {
    rows: u32,
    cols: u32,
    off_x: u32,
    off_y: u32,
    off_g: u32,
    off_b: u32,
    eps: f32,
    _pad: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> xs: array<f32>;
@group(0) @binding(2) var<storage, read_write> ys: array<f32>;
#if LAYERNORM
@group(0) @binding(3) var<storage, read> gamma: array<f32>;
@group(0) @binding(4) var<storage, read> beta: array<f32>;
#endif

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let row = wid.x + wid.y * nwg.x;
    if (row >= p.rows) {
        return;
    }
    let xb = p.off_x + row * p.cols;
    let yb = p.off_y + row * p.cols;
#if LAYERNORM
    var s = 0.0;
    for (var c = lid; c < p.cols; c += 64u) {
        s += xs[xb + c];
    }
    let mean = wg_sum(s, lid) / f32(p.cols);
    var q = 0.0;
    for (var c = lid; c < p.cols; c += 64u) {
        let d = xs[xb + c] - mean;
        q = fma(d, d, q);
    }
    let inv = inverseSqrt(wg_sum(q, lid) / f32(p.cols) + p.eps);
    for (var c = lid; c < p.cols; c += 64u) {
        ys[yb + c] = (xs[xb + c] - mean) * inv * gamma[p.off_g + c] + beta[p.off_b + c];
    }
#else
    var m = -3.4028235e38;
    for (var c = lid; c < p.cols; c += 64u) {
        m = max(m, xs[xb + c]);
    }
    let mx = wg_max(m, lid);
    var s = 0.0;
    for (var c = lid; c < p.cols; c += 64u) {
        s += exp(xs[xb + c] - mx);
    }
    let inv = 1.0 / wg_sum(s, lid);
    for (var c = lid; c < p.cols; c += 64u) {
        ys[yb + c] = exp(xs[xb + c] - mx) * inv;
    }
#endif
}
