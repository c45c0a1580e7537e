// Gradients of a Linear layer y = x·Wᵀ + b for the weight and the bias (the input gradient is a
// plain dY·W matmul). dW = dYᵀ·X is read straight from the row-major dY [M, N] and X [M, K], so
// no transposed copy is made; each output element is summed over M in a fixed order by one
// invocation (no atomics), so the result is the same run to run. With p.acc = 1 the sums are added
// to what the output holds (row chunks of a long M, gradient accumulation).

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> dy: array<f32>;
#if WEIGHT
@group(0) @binding(2) var<storage, read> xs: array<f32>;
@group(0) @binding(3) var<storage, read_write> os: array<f32>;
#else
@group(0) @binding(2) var<storage, read_write> os: array<f32>;
#endif

#if WEIGHT
const T: u32 = 16u;
var<workgroup> s_dy: array<f32, 256>;
var<workgroup> s_x: array<f32, 256>;

// One 16×16 tile of dW per workgroup: invocation (ty, tx) owns dW[n0 + ty, k0 + tx]; each step
// stages 16 rows of dY[:, n0..n0+16] and X[:, k0..k0+16].
@compute @workgroup_size(16, 16)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let tiles_k = (p.k + T - 1u) / T;
    let t = wid.x + wid.y * nwg.x;
    let n0 = (t / tiles_k) * T;
    let k0 = (t % tiles_k) * T;
    if (n0 >= p.n) {
        return;
    }
    let tx = lid.x;
    let ty = lid.y;
    var acc = 0.0;
    for (var m0 = 0u; m0 < p.m; m0 += T) {
        let row = m0 + ty;
        var a = 0.0;
        var b = 0.0;
        if (row < p.m && n0 + tx < p.n) {
            a = dy[p.off_dy + row * p.n + n0 + tx];
        }
        if (row < p.m && k0 + tx < p.k) {
            b = xs[p.off_x + row * p.k + k0 + tx];
        }
        // s_dy[i][j] = dY[m0 + i, n0 + j], s_x[i][j] = X[m0 + i, k0 + j].
        s_dy[ty * T + tx] = a;
        s_x[ty * T + tx] = b;
        workgroupBarrier();
        let rows = min(T, p.m - m0);
        for (var i = 0u; i < rows; i++) {
            acc = fma(s_dy[i * T + ty], s_x[i * T + tx], acc);
        }
        workgroupBarrier();
    }
    let n = n0 + ty;
    let k = k0 + tx;
    if (n < p.n && k < p.k) {
        let o = p.off_o + n * p.k + k;
        if (p.acc == 1u) {
            os[o] = os[o] + acc;
        } else {
            os[o] = acc;
        }
    }
}
#else
// One output column sum per invocation.
@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let n = (wid.x + wid.y * nwg.x) * 256u + lid;
    if (n >= p.n) {
        return;
    }
    var acc = 0.0;
    for (var m = 0u; m < p.m; m++) {
        acc += dy[p.off_dy + m * p.n + n];
    }
    let o = p.off_o + n;
    if (p.acc == 1u) {
        os[o] = os[o] + acc;
    } else {
        os[o] = acc;
    }
}
#endif
