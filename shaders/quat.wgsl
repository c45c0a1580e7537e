// Quaternion helpers shared by the FK and LM kernels (an include: ik/src/fk/gpu.rs `QUAT`).
// Quaternions here are MuJoCo's (w, x, y, z), held in a vec4's .xyzw (so .x is w); every helper
// says so in its name. The MHR kernels use (x, y, z, w) and `_xyzw` names (shaders/mhr.wgsl);
// see docs/conventions.md.

fn qmul_wxyz(a: vec4<f32>, b: vec4<f32>) -> vec4<f32> {
    return vec4<f32>(
        a.x * b.x - a.y * b.y - a.z * b.z - a.w * b.w,
        a.x * b.y + a.y * b.x + a.z * b.w - a.w * b.z,
        a.x * b.z - a.y * b.w + a.z * b.x + a.w * b.y,
        a.x * b.w + a.y * b.z - a.z * b.y + a.w * b.x,
    );
}

fn qrot_wxyz(q: vec4<f32>, v: vec3<f32>) -> vec3<f32> {
    let t = 2.0 * cross(q.yzw, v);
    return v + q.x * t + cross(q.yzw, t);
}

fn qrot_t_wxyz(q: vec4<f32>, v: vec3<f32>) -> vec3<f32> {
    return qrot_wxyz(vec4<f32>(q.x, -q.yzw), v);
}

// Rotation matrix of a unit quaternion (columns are the rotated axes).
fn qmat_wxyz(q: vec4<f32>) -> mat3x3<f32> {
    let w = q.x;
    let x = q.y;
    let y = q.z;
    let z = q.w;
    return mat3x3<f32>(
        vec3<f32>(1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z), 2.0 * (x * z - w * y)),
        vec3<f32>(2.0 * (x * y - w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z + w * x)),
        vec3<f32>(2.0 * (x * z + w * y), 2.0 * (y * z - w * x), 1.0 - 2.0 * (x * x + y * y)),
    );
}

fn hinge_wxyz(axis: vec3<f32>, angle: f32) -> vec4<f32> {
    let h = 0.5 * angle;
    return vec4<f32>(cos(h), sin(h) * axis);
}

// A zero quaternion (invalid input) reads as the identity instead of NaN.
fn unit_quat_wxyz(q: vec4<f32>) -> vec4<f32> {
    let n2 = dot(q, q);
    if (n2 < 1e-30) {
        return vec4<f32>(1.0, 0.0, 0.0, 0.0);
    }
    return q * inverseSqrt(n2);
}
