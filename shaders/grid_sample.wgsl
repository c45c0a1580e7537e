// Bilinear sampling as PyTorch's F.grid_sample(mode='bilinear', padding_mode='zeros',
// align_corners=False). Input [B, C, H, W], grid [B, Ho, Wo, 2] of (x, y) in [-1, 1], output
// [B, C, Ho, Wo]; one invocation per output element. The arithmetic follows ATen's order
// (unnormalise, floor, corner weights) so results agree to rounding.

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> xs: array<f32>;
@group(0) @binding(2) var<storage, read> gs: array<f32>;
@group(0) @binding(3) var<storage, read_write> os: array<f32>;

// Pixel (iy, ix) of plane `base`, 0 outside the image (padding_mode='zeros').
fn tap(base: u32, iy: i32, ix: i32) -> f32 {
    if (ix < 0 || iy < 0 || ix >= i32(p.w) || iy >= i32(p.h)) {
        return 0.0;
    }
    return xs[base + u32(iy) * p.w + u32(ix)];
}

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let i = (wid.x + wid.y * nwg.x) * 256u + lid;
    if (i >= p.n) {
        return;
    }
    let bc = i / p.hw_out;
    let pt = i - bc * p.hw_out;
    let b = bc / p.c;
    let g = p.off_g + 2u * (b * p.hw_out + pt);
    let fw = f32(p.w);
    let fh = f32(p.h);
    // Far outside the image every tap is zero anyway; the clamp keeps the i32 casts in range.
    let ix = clamp(((gs[g] + 1.0) * fw - 1.0) / 2.0, -2.0, fw + 1.0);
    let iy = clamp(((gs[g + 1u] + 1.0) * fh - 1.0) / 2.0, -2.0, fh + 1.0);
    let x0 = floor(ix);
    let y0 = floor(iy);
    let x1 = x0 + 1.0;
    let y1 = y0 + 1.0;
    let nw = (x1 - ix) * (y1 - iy);
    let ne = (ix - x0) * (y1 - iy);
    let sw = (x1 - ix) * (iy - y0);
    let se = (ix - x0) * (iy - y0);
    let base = p.off_x + bc * p.h * p.w;
    let xi = i32(x0);
    let yi = i32(y0);
    var v = tap(base, yi, xi) * nw;
    v += tap(base, yi, xi + 1) * ne;
    v += tap(base, yi + 1, xi) * sw;
    v += tap(base, yi + 1, xi + 1) * se;
    os[p.off_o + i] = v;
}
