// FMA-bound microkernel: NACC independent vec4 accumulators per invocation, ITERS rounds of
// acc = fma(acc, x, y). It measures the adapter's practical arithmetic peak, the yardstick the
// matmul and attention benches are quoted against.

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> xs: array<f32>;
@group(0) @binding(2) var<storage, read_write> out: array<f32>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if (i >= p.n) {
        return;
    }
    let x = vec4<f32>(xs[i]);
    let y = vec4<f32>(0.5);
{{DECL}}
    for (var it = 0u; it < p.iters; it += 1u) {
{{BODY}}
    }
    out[i] = {{SUM}};
}
