// The biomechanical head's network space -> B3D-99 qpos, one invocation per (person, joint
// block): positions and hinges are copied, each 6D block (a1, a2) (the first two columns of a
// rotation) becomes the unit quaternion (w, x, y, z), w >= 0, of R = [b1 b2 b3] (Zhou et al.
// 2019). Degenerate blocks follow docs/head.md#degenerate-blocks; the CPU reference is
// `sixd_to_quat` in model/src/biomech_head/rot6d.rs and does the same operations in order.
//
// Bindings: table of (kind, net offset, qpos offset) per block, the network rows [n, NET] and
// the qpos rows [n, NQ].

@group(0) @binding(0) var<uniform> p: Rot6dParams;
@group(0) @binding(1) var<storage, read> tab: array<u32>;
@group(0) @binding(2) var<storage, read> net: array<f32>;
@group(0) @binding(3) var<storage, read_write> qpos: array<f32>;

// A column divided by its largest |component|; .w = 0 when that is below TINY (a zero column).
fn rescaled(a: vec3<f32>) -> vec4<f32> {
    let m = max(max(abs(a.x), abs(a.y)), abs(a.z));
    if (m >= TINY) {
        return vec4<f32>(a.x / m, a.y / m, a.z / m, 1.0);
    }
    return vec4<f32>(0.0);
}

fn dot3(a: vec3<f32>, b: vec3<f32>) -> f32 {
    return a.x * b.x + a.y * b.y + a.z * b.z;
}

fn unit3(a: vec3<f32>) -> vec3<f32> {
    let l = sqrt(dot3(a, a));
    return vec3<f32>(a.x / l, a.y / l, a.z / l);
}

fn reject3(a: vec3<f32>, b: vec3<f32>) -> vec3<f32> {
    let d = dot3(b, a);
    return vec3<f32>(a.x - d * b.x, a.y - d * b.y, a.z - d * b.z);
}

// Shepperd's method on the columns c0, c1, c2; returns (w, x, y, z) in .xyzw, w >= 0.
fn quat_of_columns_wxyz(c0: vec3<f32>, c1: vec3<f32>, c2: vec3<f32>) -> vec4<f32> {
    let m00 = c0.x; let m10 = c0.y; let m20 = c0.z;
    let m01 = c1.x; let m11 = c1.y; let m21 = c1.z;
    let m02 = c2.x; let m12 = c2.y; let m22 = c2.z;
    let t = m00 + m11 + m22;
    var q: vec4<f32>;
    if (t > 0.0) {
        let s = sqrt(t + 1.0) * 2.0;
        q = vec4<f32>(0.25 * s, (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s);
    } else if (m00 > m11 && m00 > m22) {
        let s = sqrt(1.0 + m00 - m11 - m22) * 2.0;
        q = vec4<f32>((m21 - m12) / s, 0.25 * s, (m01 + m10) / s, (m02 + m20) / s);
    } else if (m11 > m22) {
        let s = sqrt(1.0 + m11 - m00 - m22) * 2.0;
        q = vec4<f32>((m02 - m20) / s, (m01 + m10) / s, 0.25 * s, (m12 + m21) / s);
    } else {
        let s = sqrt(1.0 + m22 - m00 - m11) * 2.0;
        q = vec4<f32>((m10 - m01) / s, (m02 + m20) / s, (m12 + m21) / s, 0.25 * s);
    }
    let l = sqrt(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w);
    var sign = 1.0;
    if (q.x < 0.0) {
        sign = -1.0;
    }
    return vec4<f32>(sign * q.x / l, sign * q.y / l, sign * q.z / l, sign * q.w / l);
}

fn sixd_to_quat_wxyz(a1: vec3<f32>, a2: vec3<f32>) -> vec4<f32> {
    var r1 = rescaled(a1);
    if (r1.w == 0.0) {
        r1 = vec4<f32>(1.0, 0.0, 0.0, 1.0);
    }
    let b1 = unit3(r1.xyz);
    let r2 = rescaled(a2);
    var v = vec3<f32>(0.0);
    if (r2.w != 0.0) {
        v = reject3(r2.xyz, b1);
    }
    if (!(sqrt(dot3(v, v)) >= PARALLEL)) {
        let ax = abs(b1.x);
        let ay = abs(b1.y);
        let az = abs(b1.z);
        var e = vec3<f32>(0.0, 0.0, 1.0);
        if (ax <= ay && ax <= az) {
            e = vec3<f32>(1.0, 0.0, 0.0);
        } else if (ay <= az) {
            e = vec3<f32>(0.0, 1.0, 0.0);
        }
        v = reject3(e, b1);
    }
    let b2 = unit3(v);
    let b3 = vec3<f32>(b1.y * b2.z - b1.z * b2.y, b1.z * b2.x - b1.x * b2.z, b1.x * b2.y - b1.y * b2.x);
    return quat_of_columns_wxyz(b1, b2, b3);
}

@compute @workgroup_size({{WG}})
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let i = (wid.x + wid.y * nwg.x) * {{WG}}u + lid;
    if (i >= p.persons * p.blocks) {
        return;
    }
    let person = i / p.blocks;
    let b = i % p.blocks;
    let kind = tab[p.off_tab + 3u * b];
    let zn = p.off_net + person * p.net_len + tab[p.off_tab + 3u * b + 1u];
    let qo = p.off_q + person * p.nq + tab[p.off_tab + 3u * b + 2u];
    if (kind == KIND_PASS) {
        qpos[qo] = net[zn];
        return;
    }
    var r = 0u;
    if (kind == KIND_FREE) {
        qpos[qo] = net[zn];
        qpos[qo + 1u] = net[zn + 1u];
        qpos[qo + 2u] = net[zn + 2u];
        r = 3u;
    }
    let s = zn + r;
    let q = sixd_to_quat_wxyz(vec3<f32>(net[s], net[s + 1u], net[s + 2u]),
                              vec3<f32>(net[s + 3u], net[s + 4u], net[s + 5u]));
    qpos[qo + r] = q.x;
    qpos[qo + r + 1u] = q.y;
    qpos[qo + r + 2u] = q.z;
    qpos[qo + r + 3u] = q.w;
}
