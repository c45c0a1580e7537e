// The distillation loss of the biomechanical head (docs/train.md#loss) and its backward, one
// invocation per person. Three entries, three builds:
//
// - LOSS: every term of one person's loss from the FK sites, the head's prediction and the
//   labels (MHR targets, stop-gradient LM solution), with its gradient with respect to the sites
//   (for FK's VJP) and the prediction (tangent-space pose, 6D blocks, scale deltas, offsets);
// - NETGRAD (8 storage buffers, WebGPU's default maximum): adds FK's VJP to those gradients, scales by the person's seed ∂L/∂L_b and maps the
//   tangent-space pose gradient to the 6D network space through Gram–Schmidt's backward;
// - LOCK: writes the model's value into each locked coordinate of qpos (as inference does).
//
// Rows (widths in p): pred = [qpos nq | net | delta ng | offsets 3nm], labels = [targets 3nm |
// weights nm | qpos~ nq | delta~ ng | offsets~ 3nm], direct = [tangent nv | net | delta ng |
// offsets 3nm], vjp = [qvel nv | delta ng | site offsets 3 nsite]. Table: JOINT_W words per joint
// (kind, qpos adr, dof adr, net adr, flags, lo, hi, qpos0 as f32 bits), then nm marker sites.
// The CPU reference is model/src/train/distill.rs and does the same arithmetic.

@group(0) @binding(0) var<uniform> p: DistillParams;
#if LOSS
@group(0) @binding(1) var<storage, read> sites: array<f32>;
@group(0) @binding(2) var<storage, read> pred: array<f32>;
@group(0) @binding(3) var<storage, read> labels: array<f32>;
@group(0) @binding(4) var<storage, read> tab: array<u32>;
@group(0) @binding(5) var<storage, read_write> gsite: array<f32>;
@group(0) @binding(6) var<storage, read_write> direct: array<f32>;
@group(0) @binding(7) var<storage, read_write> terms: array<f32>;
#endif
#if NETGRAD
@group(0) @binding(1) var<storage, read> pred: array<f32>;
@group(0) @binding(2) var<storage, read> vjp: array<f32>;
@group(0) @binding(3) var<storage, read> direct: array<f32>;
@group(0) @binding(4) var<storage, read> tab: array<u32>;
@group(0) @binding(5) var<storage, read> seed: array<f32>;
@group(0) @binding(6) var<storage, read_write> gnet: array<f32>;
@group(0) @binding(7) var<storage, read_write> gdelta: array<f32>;
@group(0) @binding(8) var<storage, read_write> goff: array<f32>;
#endif
#if LOCK
@group(0) @binding(1) var<storage, read> tab: array<u32>;
@group(0) @binding(2) var<storage, read_write> qpos: array<f32>;
#endif

fn jword(j: u32, k: u32) -> u32 {
    return tab[p.off_tab + j * JOINT_W + k];
}

fn jf32(j: u32, k: u32) -> f32 {
    return bitcast<f32>(jword(j, k));
}

#if LOSS
fn pr(b: u32, i: u32) -> f32 {
    return pred[p.off_pred + b * p.pred_w + i];
}

fn lab(b: u32, i: u32) -> f32 {
    return labels[p.off_lab + b * p.lab_w + i];
}

fn quat4(b: u32, at: u32) -> vec4<f32> {
    return vec4<f32>(pr(b, at), pr(b, at + 1u), pr(b, at + 2u), pr(b, at + 3u));
}

fn label_quat4(b: u32, at: u32) -> vec4<f32> {
    let o = 4u * p.nm + at;
    return vec4<f32>(lab(b, o), lab(b, o + 1u), lab(b, o + 2u), lab(b, o + 3u));
}

fn add_dir(b: u32, i: u32, v: f32) {
    let o = p.off_dir + b * p.dir_w + i;
    direct[o] = direct[o] + v;
}

// ∂/∂ω (body-frame tangent, q' = q ⊗ exp(ω/2)) of a function with gradient g in (w, x, y, z).
fn tangent_of(q: vec4<f32>, g: vec4<f32>) -> vec3<f32> {
    let qv = q.yzw;
    let gv = g.yzw;
    return 0.5 * (q.x * gv - g.x * qv + cross(gv, qv));
}

// The quaternion distance 1 − (q·q̃)² (sign-blind) and its tangent gradient, times `w`; adds
// the gradient at tangent index `dof`.
fn quat_term(b: u32, q: vec4<f32>, ql: vec4<f32>, dof: u32, w: f32) -> f32 {
    let d = dot(q, ql);
    let g = tangent_of(q, -2.0 * d * ql) * w;
    add_dir(b, dof, g.x);
    add_dir(b, dof + 1u, g.y);
    add_dir(b, dof + 2u, g.z);
    return 1.0 - d * d;
}

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let b = (wid.x + wid.y * nwg.x) * 64u + lid;
    if (b >= p.batch) {
        return;
    }
    for (var i = 0u; i < p.dir_w; i++) {
        direct[p.off_dir + b * p.dir_w + i] = 0.0;
    }
    for (var i = 0u; i < 3u * p.nsite; i++) {
        gsite[p.off_gsite + b * 3u * p.nsite + i] = 0.0;
    }
    let at_net = p.nq;
    let at_delta = p.nq + p.net;
    let at_off = at_delta + p.ng;
    let dir_net = p.nv;
    let dir_delta = p.nv + p.net;
    let dir_off = dir_delta + p.ng;

    // Marker residual: Σ w_k ‖x_k − t_k‖² / Σ w_k over markers with a finite target and w_k > 0.
    var wsum = 0.0;
    for (var k = 0u; k < p.nm; k++) {
        let w = lab(b, 3u * p.nm + k);
        if (w > 0.0) {
            wsum += w;
        }
    }
    var marker = 0.0;
    if (wsum > 0.0) {
        for (var k = 0u; k < p.nm; k++) {
            let w = lab(b, 3u * p.nm + k);
            if (!(w > 0.0)) {
                continue;
            }
            let s = tab[p.off_tab + p.njoint * JOINT_W + k];
            let so = p.off_sites + (b * p.nsite + s) * 3u;
            let go = p.off_gsite + (b * p.nsite + s) * 3u;
            for (var c = 0u; c < 3u; c++) {
                let r = sites[so + c] - lab(b, 3u * k + c);
                marker += w * r * r / wsum;
                gsite[go + c] = gsite[go + c] + p.w_marker * 2.0 * w * r / wsum;
            }
        }
    }

    // Pseudo-labels, joint limits and the ball cone over the joints.
    var joint = 0.0;
    var njoint = 0.0;
    var root = 0.0;
    var limit = 0.0;
    var nlimit = 0.0;
    for (var j = 0u; j < p.njoint; j++) {
        let flags = jword(j, 4u);
        if ((flags & FLAG_LOCKED) != 0u) {
            continue;
        }
        let kind = jword(j, 0u);
        let qa = jword(j, 1u);
        let da = jword(j, 2u);
        if ((flags & FLAG_LIMITED) != 0u) {
            nlimit += 1.0;
        }
        if (kind == KIND_FREE) {
            for (var c = 0u; c < 3u; c++) {
                let r = pr(b, qa + c) - lab(b, 4u * p.nm + qa + c);
                root += r * r;
                add_dir(b, da + c, p.w_root * 2.0 * r);
            }
            root += quat_term(b, quat4(b, qa + 3u), label_quat4(b, qa + 3u), da + 3u, p.w_root);
        } else if (kind == KIND_BALL) {
            let q = quat4(b, qa);
            joint += quat_term(b, q, label_quat4(b, qa), da, p.w_joint / f32(p.njoint_sup));
            njoint += 1.0;
            if ((flags & FLAG_LIMITED) != 0u) {
                // Rotation angle 2·atan2(|v|, |w|); its tangent gradient is the unit axis (w ≥ 0).
                let sgn = select(1.0, -1.0, q.x < 0.0);
                let v = q.yzw * sgn;
                let s = length(v);
                let angle = 2.0 * atan2(s, abs(q.x));
                let over = max(angle - jf32(j, 6u), 0.0);
                limit += over * over;
                if (over > 0.0 && s > 0.0) {
                    let g = (p.w_limit / f32(p.nlimit_all)) * 2.0 * over * v / s;
                    add_dir(b, da, g.x);
                    add_dir(b, da + 1u, g.y);
                    add_dir(b, da + 2u, g.z);
                }
            }
        } else {
            let q = pr(b, qa);
            let r = q - lab(b, 4u * p.nm + qa);
            joint += r * r;
            njoint += 1.0;
            var g = (p.w_joint / f32(p.njoint_sup)) * 2.0 * r;
            if ((flags & FLAG_LIMITED) != 0u) {
                let over = max(q - jf32(j, 6u), 0.0) + min(q - jf32(j, 5u), 0.0);
                limit += over * over;
                g += (p.w_limit / f32(p.nlimit_all)) * 2.0 * over;
            }
            add_dir(b, da, g);
        }
    }

    // 6D column norms: ((|a1| − 1)² + (|a2| − 1)²) per block, averaged over blocks.
    var quat_reg = 0.0;
    for (var j = 0u; j < p.njoint; j++) {
        let kind = jword(j, 0u);
        if (kind == KIND_PASS) {
            continue;
        }
        var na = jword(j, 3u);
        if (kind == KIND_FREE) {
            na += 3u;
        }
        for (var c = 0u; c < 2u; c++) {
            let base = na + 3u * c;
            let a = vec3<f32>(pr(b, at_net + base), pr(b, at_net + base + 1u), pr(b, at_net + base + 2u));
            let l = length(a);
            quat_reg += (l - 1.0) * (l - 1.0);
            if (l > 0.0) {
                let g = (p.w_quat_reg / f32(p.nblock6)) * 2.0 * (l - 1.0) * a / l;
                add_dir(b, dir_net + base, g.x);
                add_dir(b, dir_net + base + 1u, g.y);
                add_dir(b, dir_net + base + 2u, g.z);
            }
        }
    }

    // Scale and offset labels and priors.
    var scale = 0.0;
    var scale_reg = 0.0;
    for (var g = 0u; g < p.ng; g++) {
        let d = pr(b, at_delta + g);
        let r = d - lab(b, 4u * p.nm + p.nq + g);
        scale += r * r;
        scale_reg += d * d;
        add_dir(b, dir_delta + g, (2.0 / f32(p.ng)) * (p.w_scale * r + p.w_scale_reg * d));
    }
    var off_sup = 0.0;
    var off_reg = 0.0;
    let no = 3u * p.nm;
    for (var i = 0u; i < no; i++) {
        let o = pr(b, at_off + i);
        let r = o - lab(b, 4u * p.nm + p.nq + p.ng + i);
        off_sup += r * r;
        off_reg += o * o;
        add_dir(b, dir_off + i, (2.0 / f32(no)) * (p.w_offset_sup * r + p.w_offset_reg * o));
    }

    let t = p.off_terms + b * NTERMS;
    terms[t + 0u] = marker;
    terms[t + 1u] = joint / f32(p.njoint_sup);
    terms[t + 2u] = root;
    terms[t + 3u] = scale / f32(p.ng);
    terms[t + 4u] = off_sup / f32(no);
    terms[t + 5u] = limit / f32(p.nlimit_all);
    terms[t + 6u] = quat_reg / f32(p.nblock6);
    terms[t + 7u] = scale_reg / f32(p.ng);
    terms[t + 8u] = off_reg / f32(no);
    terms[t + 9u] = p.w_marker * terms[t + 0u] + p.w_joint * terms[t + 1u] + p.w_root * terms[t + 2u]
        + p.w_scale * terms[t + 3u] + p.w_offset_sup * terms[t + 4u] + p.w_limit * terms[t + 5u]
        + p.w_quat_reg * terms[t + 6u] + p.w_scale_reg * terms[t + 7u] + p.w_offset_reg * terms[t + 8u];
}
#endif

#if NETGRAD
fn tan_total(b: u32, d: u32) -> f32 {
    return vjp[p.off_vjp + b * p.vjp_w + d] + direct[p.off_dir + b * p.dir_w + d];
}

// Gram–Schmidt's backward: from the tangent gradient g (body frame) of R = [b1 b2 b3] built
// from (a1, a2), the gradient with respect to a1 and a2 (docs/train.md#rotations). Zero for a
// degenerate block (the forward's fallbacks are locally constant).
fn sixd_backward(b: u32, at: u32, dof: u32, s: f32) {
    let a1 = vec3<f32>(pred[p.off_pred + b * p.pred_w + p.nq + at], pred[p.off_pred + b * p.pred_w + p.nq + at + 1u], pred[p.off_pred + b * p.pred_w + p.nq + at + 2u]);
    let a2 = vec3<f32>(pred[p.off_pred + b * p.pred_w + p.nq + at + 3u], pred[p.off_pred + b * p.pred_w + p.nq + at + 4u], pred[p.off_pred + b * p.pred_w + p.nq + at + 5u]);
    let g = vec3<f32>(tan_total(b, dof), tan_total(b, dof + 1u), tan_total(b, dof + 2u)) * s;
    let o = p.off_gnet + b * p.net + at;
    let l1 = length(a1);
    var ga1 = vec3<f32>(0.0);
    var ga2 = vec3<f32>(0.0);
    if (l1 > 0.0) {
        let b1 = a1 / l1;
        let d = dot(b1, a2);
        let u2 = a2 - d * b1;
        let l2 = length(u2);
        if (l2 > PARALLEL_COPY * length(a2)) {
            let b2 = u2 / l2;
            let b3 = cross(b1, b2);
            // ∂L/∂R column j = (R g) × b_j / 2.
            let w = b1 * g.x + b2 * g.y + b3 * g.z;
            let g1 = 0.5 * cross(w, b1);
            let g2 = 0.5 * cross(w, b2);
            let g3 = 0.5 * cross(w, b3);
            // b3 = b1 × b2.
            let gb1 = g1 + cross(b2, g3);
            let gb2 = g2 + cross(g3, b1);
            // b2 = u2 / |u2|, u2 = a2 − (b1·a2) b1.
            let gu2 = (gb2 - dot(gb2, b2) * b2) / l2;
            ga2 = gu2 - dot(b1, gu2) * b1;
            let gb1_all = gb1 - d * gu2 - dot(b1, gu2) * a2;
            ga1 = (gb1_all - dot(gb1_all, b1) * b1) / l1;
        }
    }
    gnet[o] = gnet[o] + ga1.x;
    gnet[o + 1u] = gnet[o + 1u] + ga1.y;
    gnet[o + 2u] = gnet[o + 2u] + ga1.z;
    gnet[o + 3u] = gnet[o + 3u] + ga2.x;
    gnet[o + 4u] = gnet[o + 4u] + ga2.y;
    gnet[o + 5u] = gnet[o + 5u] + ga2.z;
}

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let b = (wid.x + wid.y * nwg.x) * 64u + lid;
    if (b >= p.batch) {
        return;
    }
    let s = seed[p.off_seed + b];
    // The direct 6D gradient (column norms) first, then each joint's share.
    for (var i = 0u; i < p.net; i++) {
        gnet[p.off_gnet + b * p.net + i] = s * direct[p.off_dir + b * p.dir_w + p.nv + i];
    }
    for (var j = 0u; j < p.njoint; j++) {
        let kind = jword(j, 0u);
        let da = jword(j, 2u);
        let na = jword(j, 3u);
        let locked = (jword(j, 4u) & FLAG_LOCKED) != 0u;
        if (kind == KIND_FREE) {
            for (var c = 0u; c < 3u; c++) {
                let o = p.off_gnet + b * p.net + na + c;
                gnet[o] = gnet[o] + s * tan_total(b, da + c);
            }
            sixd_backward(b, na + 3u, da + 3u, s);
        } else if (kind == KIND_BALL) {
            sixd_backward(b, na, da, s);
        } else if (!locked) {
            let o = p.off_gnet + b * p.net + na;
            gnet[o] = gnet[o] + s * tan_total(b, da);
        }
    }
    // Scale deltas and marker offsets: s · (VJP + direct), offsets through the marker sites.
    for (var g = 0u; g < p.ng; g++) {
        gdelta[p.off_gd + b * p.ng + g] = s * (vjp[p.off_vjp + b * p.vjp_w + p.nv + g] + direct[p.off_dir + b * p.dir_w + p.nv + p.net + g]);
    }
    for (var k = 0u; k < p.nm; k++) {
        let site = tab[p.off_tab + p.njoint * JOINT_W + k];
        for (var c = 0u; c < 3u; c++) {
            let v = vjp[p.off_vjp + b * p.vjp_w + p.nv + p.ng + 3u * site + c];
            let d = direct[p.off_dir + b * p.dir_w + p.nv + p.net + p.ng + 3u * k + c];
            goff[p.off_go + b * 3u * p.nm + 3u * k + c] = s * (v + d);
        }
    }
}
#endif

#if LOCK
@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let b = (wid.x + wid.y * nwg.x) * 64u + lid;
    if (b >= p.batch) {
        return;
    }
    for (var j = 0u; j < p.njoint; j++) {
        if ((jword(j, 4u) & FLAG_LOCKED) != 0u) {
            qpos[p.off_pred + b * p.nq + jword(j, 1u)] = jf32(j, 7u);
        }
    }
}
#endif
