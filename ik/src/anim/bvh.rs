//! BVH (Biovision hierarchy) of a fitted skeleton: every B3D-99 body a joint under the pelvis
//! root, OFFSETs from the subject's scaled model, the root with position and rotation channels
//! and every other joint with rotation channels (`Zrotation Xrotation Yrotation`: the rotation
//! is Rz · Rx · Ry, degrees), metres, Y-up (docs/fit.md#animation). B3D-99's joints sit at their
//! bodies' origins, so a body's offset from its parent does not change with the pose and the
//! rotation channels reproduce forward kinematics exactly; scales that change over the frames
//! cannot be written (a BVH has one set of offsets) and are refused. Frames the fit could not
//! solve repeat the previous solved frame (BVH needs every frame). Markers are not part of BVH.

use super::{AnimError, Skeleton};
use crate::mjcf::orient::quat_mul_wxyz;

/// Rotation matrix (row-major) of a unit quaternion (w, x, y, z).
fn matrix(q: &[f64; 4]) -> [[f64; 3]; 3] {
    let [w, x, y, z] = *q;
    [
        [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)],
        [2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)],
        [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)],
    ]
}

/// Angles (z, x, y) in degrees with `R = Rz(z) · Rx(x) · Ry(y)`.
pub fn zxy_degrees(q: &[f64; 4]) -> [f64; 3] {
    let m = matrix(q);
    let sx = m[2][1].clamp(-1.0, 1.0);
    let x = sx.asin();
    let (z, y) = if sx.abs() < 1.0 - 1e-12 {
        ((-m[0][1]).atan2(m[1][1]), (-m[2][0]).atan2(m[2][2]))
    } else {
        // Gimbal lock: only z ± y is defined; put it all in z.
        (m[1][0].atan2(m[0][0]), 0.0)
    };
    [z.to_degrees(), x.to_degrees(), y.to_degrees()]
}

/// The BVH text of `sk`: times from the fit (the frame time is the median step).
pub fn write(sk: &Skeleton) -> Result<String, AnimError> {
    let nb = sk.bodies.len();
    if nb < 2 {
        return Err(AnimError::Unsupported { format: "BVH", msg: "the model has no body".into() });
    }
    let first = &sk.frames[0];
    // One set of offsets: every solved frame's must be the first's.
    for fr in &sk.frames {
        for b in 2..nb {
            let d: f64 = (0..3).map(|i| (fr.local_pos[b][i] - first.local_pos[b][i]).abs()).fold(0.0, f64::max);
            if d > 1e-9 {
                return Err(AnimError::Unsupported {
                    format: "BVH",
                    msg: format!(
                        "body {} is {d:.2e} m off its first-frame offset at frame {} (scales that change over frames, e.g. --per-frame-scale, need the glTF export)",
                        sk.bodies[b], fr.frame
                    ),
                });
            }
        }
    }
    let children: Vec<Vec<usize>> =
        (0..nb).map(|b| (1..nb).filter(|&c| c != b && sk.parent[c] == b).collect()).collect();
    let roots = &children[0];
    if roots.len() != 1 {
        return Err(AnimError::Unsupported {
            format: "BVH",
            msg: format!("{} bodies hang from the world; BVH has one root", roots.len()),
        });
    }
    let root = roots[0];
    let mut out = String::from("HIERARCHY\n");
    let mut order = Vec::new();
    // Six decimals (µm, 1e-6°); no "-0.000000".
    let f6 = |v: f64| {
        let t = format!("{v:.6}");
        if t == "-0.000000" {
            "0.000000".to_string()
        } else {
            t
        }
    };
    fn node(
        b: usize,
        depth: usize,
        sk: &Skeleton,
        children: &[Vec<usize>],
        out: &mut String,
        order: &mut Vec<usize>,
        f6: &dyn Fn(f64) -> String,
    ) {
        let pad = "  ".repeat(depth);
        let first = &sk.frames[0];
        let o = if depth == 0 { [0.0; 3] } else { first.local_pos[b] };
        let kind = if depth == 0 { "ROOT" } else { "JOINT" };
        out.push_str(&format!("{pad}{kind} {}\n{pad}{{\n", sk.bodies[b].replace(char::is_whitespace, "_")));
        out.push_str(&format!("{pad}  OFFSET {} {} {}\n", f6(o[0]), f6(o[1]), f6(o[2])));
        if depth == 0 {
            out.push_str(&format!("{pad}  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"));
        } else {
            out.push_str(&format!("{pad}  CHANNELS 3 Zrotation Xrotation Yrotation\n"));
        }
        order.push(b);
        if children[b].is_empty() {
            out.push_str(&format!(
                "{pad}  End Site\n{pad}  {{\n{pad}    OFFSET 0.000000 0.000000 0.000000\n{pad}  }}\n"
            ));
        }
        for &c in &children[b] {
            node(c, depth + 1, sk, children, out, order, f6);
        }
        out.push_str(&format!("{pad}}}\n"));
    }
    node(root, 0, sk, &children, &mut out, &mut order, &f6);
    let mut steps: Vec<f64> =
        sk.frames.windows(2).map(|w| (w[1].time - w[0].time) / (w[1].frame - w[0].frame) as f64).collect();
    steps.sort_by(f64::total_cmp);
    let dt = steps.get(steps.len() / 2).copied().unwrap_or(1.0 / 30.0);
    out.push_str(&format!("MOTION\nFrames: {}\nFrame Time: {:.9}\n", sk.total_frames, dt));
    let mut next = 0;
    for f in 0..sk.total_frames {
        while next + 1 < sk.frames.len() && sk.frames[next + 1].frame <= f {
            next += 1;
        }
        let fr = &sk.frames[next];
        let mut vals: Vec<String> = Vec::with_capacity(3 + 3 * order.len());
        for &b in &order {
            if b == root {
                // The root's pose in the Y-up frame: the world body's transform folded in.
                let w = (fr.local_pos[0], fr.local_quat[0]);
                let x = super::rotate(&w.1, &fr.local_pos[b]);
                let x = sk.to_export(&[x[0] + w.0[0], x[1] + w.0[1], x[2] + w.0[2]]);
                vals.extend(x.iter().map(|&v| f6(v)));
                let q = quat_mul_wxyz(&sk.up, &quat_mul_wxyz(&w.1, &fr.local_quat[b]));
                vals.extend(zxy_degrees(&q).iter().map(|&v| f6(v)));
            } else {
                vals.extend(zxy_degrees(&fr.local_quat[b]).iter().map(|&v| f6(v)));
            }
        }
        out.push_str(&vals.join(" "));
        out.push('\n');
    }
    Ok(out)
}
