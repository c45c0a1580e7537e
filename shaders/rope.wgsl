// DINOv3 2-D axial rotary embedding (rotate-half form), in place on a strided head view:
// for i < dh/2, j = i + dh/2:  x'_i = x_i·cos_i − x_j·sin_i,  x'_j = x_j·cos_j + x_i·sin_j,
// with cos/sin the table row of the token (tokens prefix.. of each batch; the prefix is untouched).
// One invocation owns one (i, j) pair, so the in-place update has no read/write race.

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read_write> x: array<f32>;
@group(0) @binding(2) var<storage, read> cs: array<f32>;
@group(0) @binding(3) var<storage, read> sn: array<f32>;

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let idx = (wid.x + wid.y * nwg.x) * 256u + lid;
    if (idx >= p.n) {
        return;
    }
    let i = idx % p.half;
    var rest = idx / p.half;
    let h = rest % p.heads;
    rest = rest / p.heads;
    let t = rest % p.hw;
    let b = rest / p.hw;
    let xi = p.off_x + b * p.batch_stride + (t + p.prefix) * p.token_stride + h * p.head_stride + i;
    let xj = xi + p.half;
    let row = t * p.dh + i;
    let a = x[xi];
    let c = x[xj];
    x[xi] = a * cs[p.off_cos + row] - c * sn[p.off_sin + row];
    x[xj] = c * cs[p.off_cos + row + p.half] + a * sn[p.off_sin + row + p.half];
}
