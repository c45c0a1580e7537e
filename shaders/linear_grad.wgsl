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
// Rows of dY and X staged per step, and the 64×64 output tile of a workgroup: each of its 16×16
// invocations owns a 4×4 block (register tiling: llvmpipe's cost is per invocation).
const T: u32 = 16u;
const TILE: u32 = 64u;
var<workgroup> s_dy: array<f32, 1024>;
var<workgroup> s_x: array<f32, 1024>;

@compute @workgroup_size(16, 16)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>) {
    let tiles_k = (p.k + TILE - 1u) / TILE;
    let t = wid.x + wid.y * nwg.x;
    let n0 = (t / tiles_k) * TILE;
    let k0 = (t % tiles_k) * TILE;
    if (n0 >= p.n) {
        return;
    }
    let tx = lid.x;
    let ty = lid.y;
    var acc: array<f32, 16>;
    for (var i = 0u; i < 16u; i++) {
        acc[i] = 0.0;
    }
    for (var m0 = 0u; m0 < p.m; m0 += T) {
        // Row ty of the step: columns 4·tx .. 4·tx + 3 of dY[:, n0..] and X[:, k0..].
        let row = m0 + ty;
        for (var c = 0u; c < 4u; c++) {
            let col = 4u * tx + c;
            var a = 0.0;
            var b = 0.0;
            if (row < p.m && n0 + col < p.n) {
                a = dy[p.off_dy + row * p.n + n0 + col];
            }
            if (row < p.m && k0 + col < p.k) {
                b = xs[p.off_x + row * p.k + k0 + col];
            }
            s_dy[ty * TILE + col] = a;
            s_x[ty * TILE + col] = b;
        }
        workgroupBarrier();
        let rows = min(T, p.m - m0);
        for (var r = 0u; r < rows; r++) {
            let a = vec4<f32>(s_dy[r * TILE + 4u * ty], s_dy[r * TILE + 4u * ty + 1u], s_dy[r * TILE + 4u * ty + 2u], s_dy[r * TILE + 4u * ty + 3u]);
            let b = vec4<f32>(s_x[r * TILE + 4u * tx], s_x[r * TILE + 4u * tx + 1u], s_x[r * TILE + 4u * tx + 2u], s_x[r * TILE + 4u * tx + 3u]);
            for (var i = 0u; i < 4u; i++) {
                acc[4u * i] = fma(a[i], b.x, acc[4u * i]);
                acc[4u * i + 1u] = fma(a[i], b.y, acc[4u * i + 1u]);
                acc[4u * i + 2u] = fma(a[i], b.z, acc[4u * i + 2u]);
                acc[4u * i + 3u] = fma(a[i], b.w, acc[4u * i + 3u]);
            }
        }
        workgroupBarrier();
    }
    for (var i = 0u; i < 4u; i++) {
        let n = n0 + 4u * ty + i;
        for (var j = 0u; j < 4u; j++) {
            let k = k0 + 4u * tx + j;
            if (n < p.n && k < p.k) {
                let o = p.off_o + n * p.k + k;
                if (p.acc == 1u) {
                    os[o] = os[o] + acc[4u * i + j];
                } else {
                    os[o] = acc[4u * i + j];
                }
            }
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
