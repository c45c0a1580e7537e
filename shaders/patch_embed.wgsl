// im2col for a convolution whose stride equals its kernel size P (a ViT patch embedding).
// Input x is NCHW [B, C, H, W]; output row t = (b·Hp + py)·Wp + px holds the patch at
// (py, px) flattened as c·P·P + ky·P + kx, the order of a [D, C, P, P] weight's rows, so the
// convolution becomes one matmul with the weight viewed as [D, C·P·P].

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> xs: array<f32>;
@group(0) @binding(2) var<storage, read_write> os: array<f32>;

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let i = (wid.x + wid.y * nwg.x) * 256u + lid;
    if (i >= p.n) {
        return;
    }
    let row = i / p.k;
    let col = i - row * p.k;
    let tokens = p.hp * p.wp;
    let b = row / tokens;
    let t = row - b * tokens;
    let py = t / p.wp;
    let px = t - py * p.wp;
    let pp = p.p * p.p;
    let c = col / pp;
    let r = col - c * pp;
    let ky = r / p.p;
    let kx = r - ky * p.p;
    let y = py * p.p + ky;
    let x = px * p.p + kx;
    os[p.off_o + i] = xs[p.off_x + ((b * p.c + c) * p.h + y) * p.w + x];
}
