//! The subject's scaled B3D-99 as MJCF (docs/fit.md#exports): the compiled model with the fit's
//! scales and marker offsets baked in, so stock MuJoCo (and [`crate::mjcf`]) loaded with no
//! scaling reproduces our scaled FK ([`crate::fk`]) for any qpos of the fit.
//!
//! What is baked in, following the FK's scaling (docs/b3d99.md#scale-groups):
//!
//! - a body's `pos` is `s_parent · pos` (its parent's scale sets the segment length);
//! - a site's `pos` is `s_body · pos + offset` (the fitted marker offset, in the body frame);
//! - body and site orientations, joint axes, anchors (`pos`), `ref` and ranges are unchanged,
//!   since the FK does not scale them (B3D-99's anchors are all at the body origin);
//! - the drawn capsules run to the scaled child origins (or fingertip sites) with radius
//!   `s_body · r`, and the inertia is B3D-99's rod of the scaled segment with mass `s³ · m`
//!   (uniform density); the masses are only there so MuJoCo accepts moving bodies and are not
//!   a subject's measured inertia.
//!
//! Numbers are written in Rust's shortest exact decimal form, so MuJoCo reads back the f64
//! values our FK used, bit for bit. The qpos layout (joint order and types) is B3D-99's, so the
//! qpos of the `.mot`'s JSON replays unchanged; sites keep their names (marker-set sites that
//! are not B3D-99's own are placed on their bodies after B3D-99's sites).

use std::fmt::Write;

use super::ExportError;
use crate::b3d99::{self, JointRow};
use crate::lm::IkModel;
use crate::mjcf::{JointType, Model};

/// A number in its shortest form that reads back to the same f64.
fn num(x: f64) -> String {
    if x == 0.0 {
        "0".into()
    } else {
        format!("{x}")
    }
}

fn vec3(v: &[f64; 3]) -> String {
    format!("{} {} {}", num(v[0]), num(v[1]), num(v[2]))
}

fn scaled(v: &[f64; 3], s: f64) -> [f64; 3] {
    [v[0] * s, v[1] * s, v[2] * s]
}

fn norm(v: &[f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

/// Escapes a name for a double-quoted XML attribute.
fn attr(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

fn is_identity(q: &[f64; 4]) -> bool {
    q == &[1.0, 0.0, 0.0, 0.0]
}

/// What the writer needs besides the compiled tree: scales, offsets and B3D-99's drawing table.
struct Ctx<'a> {
    m: &'a Model,
    scales: Vec<f64>,
    offsets: &'a [f64],
    rows: Vec<b3d99::BodyRow>,
}

impl Ctx<'_> {
    fn row(&self, b: usize) -> Option<&b3d99::BodyRow> {
        let name = self.m.bodies[b].name.as_deref()?;
        self.rows.iter().find(|r| r.name == name)
    }

    fn children(&self, b: usize) -> Vec<usize> {
        (1..self.m.bodies.len()).filter(|&c| self.m.bodies[c].parent == b).collect()
    }

    fn body(&self, s: &mut String, b: usize, depth: usize) -> Result<(), ExportError> {
        let m = self.m;
        let body = &m.bodies[b];
        let pad = "  ".repeat(depth);
        let sb = self.scales[b];
        let name = body.name.as_deref().map(|n| format!(" name=\"{}\"", attr(n))).unwrap_or_default();
        let quat = if is_identity(&body.quat) {
            String::new()
        } else {
            let q = body.quat;
            format!(" quat=\"{} {} {} {}\"", num(q[0]), num(q[1]), num(q[2]), num(q[3]))
        };
        let pos = scaled(&body.pos, self.scales[body.parent]);
        let _ = writeln!(s, "{pad}<body{name} pos=\"{}\"{quat}>", vec3(&pos));
        for j in &m.joints[body.jnt_adr..body.jnt_adr + body.jnt_num] {
            let jname = j.name.as_deref().map(|n| format!(" name=\"{}\"", attr(n))).unwrap_or_default();
            if j.kind == JointType::Free {
                let _ = writeln!(s, "{pad}  <freejoint{jname}/>");
                continue;
            }
            let kind = match j.kind {
                JointType::Ball => "ball",
                JointType::Slide => "slide",
                _ => "hinge",
            };
            let mut e = format!("{pad}  <joint{jname} type=\"{kind}\"");
            if j.pos != [0.0; 3] {
                let _ = write!(e, " pos=\"{}\"", vec3(&j.pos));
            }
            if j.kind != JointType::Ball {
                let _ = write!(e, " axis=\"{}\"", vec3(&j.axis));
                if j.ref_ != 0.0 {
                    let _ = write!(e, " ref=\"{}\"", num(j.ref_));
                }
            }
            // Explicit, so no compiler default (autolimits) decides it for MuJoCo.
            if j.limited {
                let _ = write!(e, " limited=\"true\" range=\"{} {}\"", num(j.range[0]), num(j.range[1]));
            } else {
                e.push_str(" limited=\"false\"");
            }
            e.push_str("/>");
            let _ = writeln!(s, "{e}");
        }
        let children = self.children(b);
        let row = self.row(b);
        let (mass, radius) = row.map_or((1e-3, 0.01), |r| (r.mass, r.radius));
        let (mass, radius) = (mass * sb * sb * sb, radius * sb);
        let ends: Vec<[f64; 3]> = children.iter().map(|&c| scaled(&m.bodies[c].pos, sb)).collect();
        // B3D-99's rod inertia (ik/src/b3d99/writer.rs) of the scaled segment.
        let length = ends.iter().map(norm).fold(2.0 * radius, f64::max);
        let inertia = (mass * length * length / 12.0).max(1e-6 * sb.powi(5));
        let _ = writeln!(
            s,
            "{pad}  <inertial pos=\"0 0 0\" mass=\"{}\" diaginertia=\"{i} {i} {i}\"/>",
            num(mass),
            i = num(inertia)
        );
        let mut drew = false;
        for e in ends.iter().filter(|e| norm(e) > 0.02 * sb) {
            let _ =
                writeln!(s, "{pad}  <geom type=\"capsule\" fromto=\"0 0 0 {}\" size=\"{}\"/>", vec3(e), num(radius));
            drew = true;
        }
        if !drew {
            let tip = row.and_then(|r| r.sites.iter().find(|(n, _)| n.contains("_tip"))).map(|(_, p)| scaled(p, sb));
            match tip.filter(|p| norm(p) > 0.0) {
                Some(p) => {
                    let _ = writeln!(
                        s,
                        "{pad}  <geom type=\"capsule\" fromto=\"0 0 0 {}\" size=\"{}\"/>",
                        vec3(&p),
                        num(radius)
                    );
                }
                None => {
                    let _ = writeln!(s, "{pad}  <geom type=\"sphere\" size=\"{}\"/>", num(radius));
                }
            }
        }
        for (i, site) in m.sites.iter().enumerate().filter(|(_, site)| site.body == b) {
            let o = &self.offsets[3 * i..3 * i + 3];
            let p = scaled(&site.pos, sb);
            let p = [p[0] + o[0], p[1] + o[1], p[2] + o[2]];
            let sname = site.name.as_deref().map(|n| format!(" name=\"{}\"", attr(n))).unwrap_or_default();
            let quat = if is_identity(&site.quat) {
                String::new()
            } else {
                let q = site.quat;
                format!(" quat=\"{} {} {} {}\"", num(q[0]), num(q[1]), num(q[2]), num(q[3]))
            };
            let _ = writeln!(s, "{pad}  <site{sname} pos=\"{}\"{quat}/>", vec3(&p));
        }
        for c in children {
            self.body(s, c, depth + 1)?;
        }
        let _ = writeln!(s, "{pad}</body>");
        Ok(())
    }
}

/// The MJCF document of `ik`'s model (B3D-99 with the marker set's sites) scaled by the group
/// deltas `delta` and with the marker offsets `offsets` (nsite × 3, body frames, metres) moved
/// into the sites; `name` becomes the model's name. See the module docs for what is scaled.
pub fn scaled_mjcf(ik: &IkModel, delta: &[f64], offsets: &[f64], name: &str) -> Result<String, ExportError> {
    let m = &ik.model;
    if offsets.len() != 3 * m.sites.len() {
        return Err(ExportError::Mismatch(format!(
            "{} marker offsets, expected 3 per site of the model ({})",
            offsets.len(),
            3 * m.sites.len()
        )));
    }
    if let Some(i) = offsets.iter().position(|v| !v.is_finite()) {
        return Err(ExportError::Mismatch(format!("marker offset {i} is not finite ({})", offsets[i])));
    }
    let scales = ik.scale.body_scales(delta)?;
    let ctx = Ctx { m, scales, offsets, rows: b3d99::bodies() };
    let mut s = String::new();
    s.push_str(
        "<!-- A subject's scaled B3D-99, written by b3d-wgpu fit (ik/src/export/mjcf.rs): the fit's scales and \
         marker offsets are baked into the body and site positions, so the fit's qpos replays on it unscaled. -->\n",
    );
    let _ = writeln!(s, "<mujoco model=\"{}\">", attr(name));
    crate::b3d99::mjcf_preamble(&mut s);
    for b in ctx.children(0) {
        ctx.body(&mut s, b, 2)?;
    }
    s.push_str("  </worldbody>\n");
    // B3D-99's locked joints (knee rotation and adduction), held at 0 in simulation as in
    // ik/data/b3d99.xml.
    let locked: Vec<&String> = ctx
        .rows
        .iter()
        .flat_map(|r| r.joints.iter())
        .filter_map(|j| match j {
            JointRow::Hinge(name, _, _, true) => Some(name),
            _ => None,
        })
        .filter(|n| m.joint_id(n).is_some())
        .collect();
    if !locked.is_empty() {
        s.push_str("  <equality>\n");
        for n in locked {
            let n = attr(n);
            let _ = writeln!(s, "    <joint name=\"lock_{n}\" joint1=\"{n}\" polycoef=\"0 0 0 0 0\"/>");
        }
        s.push_str("  </equality>\n");
    }
    s.push_str("</mujoco>\n");
    Ok(s)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fk::{self, Params};

    /// Our loader reads the export back, and FK of it unscaled equals the scaled FK of B3D-99.
    fn check(delta: &[f64], offsets: &[f64]) {
        let ik = IkModel::b3d99();
        let xml = scaled_mjcf(&ik, delta, offsets, "t").unwrap();
        let back = crate::mjcf::from_str(&xml).unwrap();
        assert_eq!((back.nq, back.nv, back.bodies.len()), (ik.model.nq, ik.model.nv, ik.model.bodies.len()));
        let scales = ik.scale.body_scales(delta).unwrap();
        let mut q = ik.model.qpos0.clone();
        for (i, v) in q.iter_mut().enumerate().skip(7) {
            *v += 0.05 * ((i as f64) * 1.7).sin();
        }
        let want = fk::forward(&ik.model, &q, &Params { scales: Some(&scales), offsets: Some(offsets) }).unwrap();
        let got = fk::forward(&back, &q, &Params::default()).unwrap();
        for (s, site) in ik.model.sites.iter().enumerate() {
            let name = site.name.as_deref().unwrap();
            let t = back.site_id(name).unwrap();
            let e = (0..3).map(|k| (got.site_xpos[t][k] - want.site_xpos[s][k]).abs()).fold(0.0, f64::max);
            assert!(e < 1e-12, "site {name}: {e:e}");
        }
    }

    #[test]
    fn neutral_export_reproduces_b3d99() {
        let ik = IkModel::b3d99();
        check(&vec![0.0; ik.scale.ngroups()], &vec![0.0; 3 * ik.model.sites.len()]);
    }

    #[test]
    fn scaled_export_reproduces_scaled_fk() {
        let ik = IkModel::b3d99();
        let delta: Vec<f64> = (0..ik.scale.ngroups()).map(|g| 0.03 * ((g as f64) * 2.3).cos()).collect();
        let offsets: Vec<f64> = (0..3 * ik.model.sites.len()).map(|i| 0.01 * ((i as f64) * 0.9).sin()).collect();
        check(&delta, &offsets);
    }

    #[test]
    fn names_are_escaped_and_bad_offsets_refused() {
        let ik = IkModel::b3d99();
        let d = vec![0.0; ik.scale.ngroups()];
        let o = vec![0.0; 3 * ik.model.sites.len()];
        let xml = scaled_mjcf(&ik, &d, &o, "a\"<&>").unwrap();
        assert!(xml.contains("model=\"a&quot;&lt;&amp;&gt;\""));
        assert!(matches!(scaled_mjcf(&ik, &d, &o[1..], "t"), Err(ExportError::Mismatch(_))));
        let mut bad = o.clone();
        bad[4] = f64::NAN;
        let e = scaled_mjcf(&ik, &d, &bad, "t").unwrap_err().to_string();
        assert!(e.contains("offset 4"), "{e}");
        assert_eq!(num(0.1), "0.1");
        assert_eq!(num(-0.0), "0");
    }
}
