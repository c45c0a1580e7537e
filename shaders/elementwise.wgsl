// Element-wise kernels: o = EXPR(x[, y]) with y broadcast by repetition (y index = i mod nb).
// Specialised by {{EXPR}} (an expression of x, y, p.alpha, p.beta) and BINARY.

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> xs: array<f32>;
#if BINARY
@group(0) @binding(2) var<storage, read> ys: array<f32>;
@group(0) @binding(3) var<storage, read_write> os: array<f32>;
#else
@group(0) @binding(2) var<storage, read_write> os: array<f32>;
#endif

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let i = (wid.x + wid.y * nwg.x) * 256u + lid;
    if (i >= p.n) {
        return;
    }
    let x = xs[p.off_x + i];
#if BINARY
    let y = ys[p.off_y + i % p.nb];
#endif
    os[p.off_o + i] = {{EXPR}};
}
