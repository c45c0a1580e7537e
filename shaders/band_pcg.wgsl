// Block-Jacobi preconditioned conjugate gradients on a batch of independent block-pentadiagonal
// SPD systems (the Gauss–Newton matrices of the sequence refinement, ik/src/lm/temporal.rs),
// every right-hand-side column its own CG. Host, layout and CPU reference:
// ik/src/lm/band_pcg.rs (`reference` does the same operations in the same order, in f64).
//
// Frames of all systems are concatenated (F in all); blocks are padded to PP = 4·Q4 rows so
// every load is a vec4 (padded entries are 0 and stay 0).
// Bindings:
// - band: per frame f, five PP × PP row-major blocks, block k coupling f to f + k − 2;
// - minv: per frame the inverse of its damped diagonal block (PP × PP);
// - tab: per frame (system, frame in system, frames of system, first frame), then per system
//   (first frame, frames);
// - vecs: five slots (X, R, Z, P, Q), each [column][frame][PP];
// - tchol: per (frame, row) the scalar banded Cholesky factor (l(t,t), l(t,t−1), l(t,t−2)) of
//   that row's coordinate over time (the band's diagonal entries);
// - scal: per (column, frame) a partial dot product, then per (column, system) STATS words
//   (⟨r,z⟩, ⟨r,z⟩ at the start, α, β).
// One dispatch per step, a fixed number of iterations in one submission: the α/β a step needs
// are read from `scal`, never from the host.

@group(0) @binding(0) var<uniform> p: PcgParams;
@group(0) @binding(1) var<storage, read> band: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> minv: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> tab: array<u32>;
@group(0) @binding(4) var<storage, read_write> vecs: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read_write> scal: array<f32>;
@group(0) @binding(6) var<storage, read> tchol: array<vec4<f32>>;

fn index(wid: vec3<u32>, nwg: vec3<u32>, lid: u32) -> u32 {
    return (wid.x + wid.y * nwg.x) * WG + lid;
}

// vec4 index of (slot, column, frame, quad).
fn vi(slot: u32, c: u32, f: u32, q: u32) -> u32 {
    return ((slot * p.cols + c) * p.frames + f) * p.q4 + q;
}

fn stat(c: u32, s: u32, k: u32) -> u32 {
    return p.off_scal + p.cols * p.frames + (c * p.systems + s) * STATS + k;
}

// 4 rows (quad `q`) of M·x for M one PP × PP block starting at vec4 `m0`, x at vec4 `x0`.
fn rows4(src_is_band: bool, m0: u32, x0: u32, q: u32) -> vec4<f32> {
    var acc = vec4<f32>(0.0);
    let r0 = m0 + 4u * q * p.q4;
    for (var j = 0u; j < p.q4; j++) {
        let x = vecs[x0 + j];
        if (src_is_band) {
            acc += vec4<f32>(dot(band[r0 + j], x), dot(band[r0 + p.q4 + j], x),
                             dot(band[r0 + 2u * p.q4 + j], x), dot(band[r0 + 3u * p.q4 + j], x));
        } else {
            acc += vec4<f32>(dot(minv[r0 + j], x), dot(minv[r0 + p.q4 + j], x),
                             dot(minv[r0 + 2u * p.q4 + j], x), dot(minv[r0 + 3u * p.q4 + j], x));
        }
    }
    return acc;
}

// slot vb = A · slot va, one invocation per (column, frame, quad of rows).
@compute @workgroup_size(WG)
fn matvec(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_index) lid: u32) {
    let i = index(wid, nwg, lid);
    if (i >= p.n) {
        return;
    }
    let q = i % p.q4;
    let f = (i / p.q4) % p.frames;
    let c = i / (p.q4 * p.frames);
    let t = tab[p.off_tab + 4u * f + 1u];
    let nf = tab[p.off_tab + 4u * f + 2u];
    let blk = p.q4 * 4u * p.q4;
    var acc = vec4<f32>(0.0);
    for (var k = 0u; k < 5u; k++) {
        // Neighbour frame f + k − 2 inside the same system.
        if (t + k < 2u || t + k - 2u >= nf) {
            continue;
        }
        let g = f + k - 2u;
        acc += rows4(true, p.off_band + (5u * f + k) * blk, p.off_vec + vi(p.va, c, g, 0u), q);
    }
    vecs[p.off_vec + vi(p.vb, c, f, q)] = acc;
}

// Per (column, frame): scal[c·F + f] = ⟨slot va, slot vb⟩ over the frame's rows.
@compute @workgroup_size(WG)
fn dot_frames(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
              @builtin(local_invocation_index) lid: u32) {
    let i = index(wid, nwg, lid);
    if (i >= p.n) {
        return;
    }
    let f = i % p.frames;
    let c = i / p.frames;
    let a0 = p.off_vec + vi(p.va, c, f, 0u);
    let b0 = p.off_vec + vi(p.vb, c, f, 0u);
    var s = 0.0;
    for (var j = 0u; j < p.q4; j++) {
        s += dot(vecs[a0 + j], vecs[b0 + j]);
    }
    scal[p.off_scal + c * p.frames + f] = s;
}

// Per (column, system): the frame partials summed, then by mode the start (⟨r,z⟩, β = 0), α or
// β. A column whose ⟨r,z⟩ fell below STOP of its start (or whose denominators are not
// positive) gets α = β = 0 and stays where it is.
@compute @workgroup_size(WG)
fn reduce(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_index) lid: u32) {
    let i = index(wid, nwg, lid);
    if (i >= p.n) {
        return;
    }
    let s = i % p.systems;
    let c = i / p.systems;
    let f0 = tab[p.off_tab + 4u * p.frames + 2u * s];
    let nf = tab[p.off_tab + 4u * p.frames + 2u * s + 1u];
    var sum = 0.0;
    for (var f = 0u; f < nf; f++) {
        sum += scal[p.off_scal + c * p.frames + f0 + f];
    }
    let rz = scal[stat(c, s, 0u)];
    let rz0 = scal[stat(c, s, 1u)];
    if (p.mode == MODE_START) {
        scal[stat(c, s, 0u)] = sum;
        scal[stat(c, s, 1u)] = sum;
        scal[stat(c, s, 2u)] = 0.0;
        scal[stat(c, s, 3u)] = 0.0;
    } else if (p.mode == MODE_ALPHA) {
        var alpha = 0.0;
        if (rz > STOP * rz0 && sum > TINY) {
            alpha = rz / sum;
        }
        scal[stat(c, s, 2u)] = alpha;
    } else {
        var beta = 0.0;
        if (rz > TINY && sum > STOP * rz0) {
            beta = sum / rz;
        }
        scal[stat(c, s, 0u)] = sum;
        scal[stat(c, s, 3u)] = beta;
    }
}

fn sys_of(f: u32) -> u32 {
    return tab[p.off_tab + 4u * f];
}

// X += α P, R −= α Q per (column, frame, quad).
@compute @workgroup_size(WG)
fn axpy(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let i = index(wid, nwg, lid);
    if (i >= p.n) {
        return;
    }
    let q = i % p.q4;
    let f = (i / p.q4) % p.frames;
    let c = i / (p.q4 * p.frames);
    let alpha = scal[stat(c, sys_of(f), 2u)];
    let xi = p.off_vec + vi(SLOT_X, c, f, q);
    let ri = p.off_vec + vi(SLOT_R, c, f, q);
    vecs[xi] = vecs[xi] + alpha * vecs[p.off_vec + vi(SLOT_P, c, f, q)];
    vecs[ri] = vecs[ri] - alpha * vecs[p.off_vec + vi(SLOT_Q, c, f, q)];
}

// Z = M⁻¹ R per (column, frame, quad).
@compute @workgroup_size(WG)
fn precond(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
           @builtin(local_invocation_index) lid: u32) {
    let i = index(wid, nwg, lid);
    if (i >= p.n) {
        return;
    }
    let q = i % p.q4;
    let f = (i / p.q4) % p.frames;
    let c = i / (p.q4 * p.frames);
    let z = rows4(false, p.off_minv + f * p.q4 * 4u * p.q4, p.off_vec + vi(SLOT_R, c, f, 0u), q);
    vecs[p.off_vec + vi(SLOT_Z, c, f, q)] = z;
}

// P = Z + β P per (column, frame, quad).
@compute @workgroup_size(WG)
fn direction(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
             @builtin(local_invocation_index) lid: u32) {
    let i = index(wid, nwg, lid);
    if (i >= p.n) {
        return;
    }
    let q = i % p.q4;
    let f = (i / p.q4) % p.frames;
    let c = i / (p.q4 * p.frames);
    let beta = scal[stat(c, sys_of(f), 3u)];
    let pi = p.off_vec + vi(SLOT_P, c, f, q);
    vecs[pi] = vecs[p.off_vec + vi(SLOT_Z, c, f, q)] + beta * vecs[pi];
}

// Z += the temporal part of the preconditioner: per (column, system, row) the row's coordinate
// solved over the system's frames with its scalar banded Cholesky (forward into Q, back into Z).
@compute @workgroup_size(WG)
fn temporal(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
            @builtin(local_invocation_index) lid: u32) {
    let i = index(wid, nwg, lid);
    if (i >= p.n) {
        return;
    }
    let pp = 4u * p.q4;
    let row = i % pp;
    let s = (i / pp) % p.systems;
    let c = i / (pp * p.systems);
    let f0 = tab[p.off_tab + 4u * p.frames + 2u * s];
    let nf = tab[p.off_tab + 4u * p.frames + 2u * s + 1u];
    let q = row / 4u;
    let k = row % 4u;
    var y1 = 0.0;
    var y2 = 0.0;
    for (var t = 0u; t < nf; t++) {
        let f = f0 + t;
        let l = tchol[p.off_tchol + f * pp + row];
        let y = (vecs[p.off_vec + vi(SLOT_R, c, f, q)][k] - l.y * y1 - l.z * y2) / l.x;
        vecs[p.off_vec + vi(SLOT_Q, c, f, q)][k] = y;
        y2 = y1;
        y1 = y;
    }
    var x1 = 0.0;
    var x2 = 0.0;
    var l1 = vec4<f32>(0.0);
    var l2 = vec4<f32>(0.0);
    for (var u = 0u; u < nf; u++) {
        let f = f0 + nf - 1u - u;
        let l = tchol[p.off_tchol + f * pp + row];
        let x = (vecs[p.off_vec + vi(SLOT_Q, c, f, q)][k] - l1.y * x1 - l2.z * x2) / l.x;
        let zi = p.off_vec + vi(SLOT_Z, c, f, q);
        vecs[zi][k] = vecs[zi][k] + x;
        x2 = x1;
        x1 = x;
        l2 = l1;
        l1 = l;
    }
}
