//! Writes the straight-line WGSL body of `shaders/fk.wgsl` for one model: the kinematic tree
//! unrolled in MuJoCo order with its constants inlined (see the shader's header for why).

use std::fmt::Write;

use crate::mjcf::{JointType, Model};
use crate::scale::ScaleMatrix;

/// Which kernel to write.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Variant {
    /// Body poses and site positions.
    Forward,
    /// Site Jacobians.
    Jacobian,
    /// Reverse-mode vector–Jacobian product.
    Vjp,
    /// Everything the LM solver's Jacobian needs, stored to its scratch (see [`LmLayout`]).
    LmFrames,
    /// Site positions only (what the LM and training consume), stored two floats at a time.
    Sites,
}

/// Where [`Variant::LmFrames`] stores each quantity in a problem's scratch block (f32 words),
/// every vector on a 4-word boundary so the LM reads it as one `vec4` word: DOF frames (axis
/// and rotational flag, then anchor: 8 per DOF), site positions (4 per site), body rotations
/// (3 columns of 4 per body), link vectors `R_parent · body_pos` (4 per body: the derivative of
/// the body's subtree with respect to the parent's scale) and site vectors `R_body · site_pos`
/// (4 per site: the derivative with respect to the body's own scale).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LmLayout {
    /// First word of the DOF frames.
    pub dof: usize,
    /// First word of the site positions.
    pub site: usize,
    /// First word of the body rotations.
    pub rot: usize,
    /// First word of the link vectors.
    pub link: usize,
    /// First word of the site vectors.
    pub sloc: usize,
    /// First word of the body positions (3 per body; only the LM's table-driven FK uses them).
    pub xpos: usize,
    /// First word of the body orientations (4 per body, w x y z; likewise).
    pub xquat: usize,
    /// Words used.
    pub len: usize,
}

impl LmLayout {
    /// The layout for a model.
    pub fn of(m: &Model) -> Self {
        let (nv, ns, nb) = (m.nv, m.sites.len(), m.bodies.len());
        let dof = 0;
        let site = dof + 8 * nv;
        let rot = site + 4 * ns;
        let link = rot + 12 * nb;
        let sloc = link + 4 * nb;
        let xpos = sloc + 4 * ns;
        let xquat = xpos + 4 * nb;
        LmLayout { dof, site, rot, link, sloc, xpos, xquat, len: xquat + 4 * nb }
    }
}

/// An f32 literal WGSL reads back to the same f32.
fn lit(x: f64) -> String {
    let v = x as f32;
    if v == 0.0 {
        return "0.0".into();
    }
    let s = format!("{v:?}");
    if s.contains('.') || s.contains('e') {
        s
    } else {
        format!("{s}.0")
    }
}

fn v3(v: &[f64; 3]) -> String {
    format!("vec3<f32>({}, {}, {})", lit(v[0]), lit(v[1]), lit(v[2]))
}

fn is_zero(v: &[f64; 3]) -> bool {
    v.iter().all(|&x| x == 0.0)
}

fn free(m: &Model, b: usize) -> bool {
    let body = &m.bodies[b];
    body.jnt_num == 1 && m.joints[body.jnt_adr].kind == JointType::Free
}

/// The generated `{{BODY}}` text and the constants the template needs.
pub fn defines(m: &Model, scale: &ScaleMatrix, variant: Variant) -> Vec<(&'static str, String)> {
    vec![
        ("NQ", m.nq.to_string()),
        ("NV", m.nv.to_string()),
        ("NBODY", m.bodies.len().to_string()),
        ("NSITE", m.sites.len().to_string()),
        ("NGROUPS", scale.ngroups().to_string()),
        ("NGROUPS_ARRAY", scale.ngroups().max(1).to_string()),
        ("BODY", body(m, scale, variant)),
    ]
}

fn body(m: &Model, scale: &ScaleMatrix, variant: Variant) -> String {
    let mut s = String::new();
    let w = &mut s;
    let dofs = !matches!(variant, Variant::Forward | Variant::Sites);
    let nb = m.bodies.len();
    // Per-body scales (raw value kept for the VJP's clip test).
    for b in 1..nb {
        let groups = scale.groups_of(b);
        if groups.is_empty() {
            let _ = writeln!(w, "    let raw{b} = 1.0;");
        } else {
            let sum: Vec<String> = groups.iter().map(|g| format!("dl[{g}]")).collect();
            let _ = writeln!(w, "    let raw{b} = 1.0 + {};", sum.join(" + "));
        }
        let _ = writeln!(w, "    let s{b} = clamp(raw{b}, MIN_SCALE, MAX_SCALE);");
    }
    let mut dof_rot = vec![false; m.nv];
    for b in 1..nb {
        let body = &m.bodies[b];
        let par = body.parent;
        let joints = &m.joints[body.jnt_adr..body.jnt_adr + body.jnt_num];
        let _ = writeln!(w, "    // body {b} {}", body.name.as_deref().unwrap_or(""));
        if free(m, b) {
            let j = &joints[0];
            let (a, d) = (j.qpos_adr, j.dof_adr);
            let _ =
                writeln!(w, "    var pos{b} = vec3<f32>(q_at(qb, {a}u), q_at(qb, {}u), q_at(qb, {}u));", a + 1, a + 2);
            let _ =
                writeln!(w, "    var rot{b} = unit_quat_wxyz(q4(qb, {}u));\n    let m{b} = qmat_wxyz(rot{b});", a + 3);
            if dofs {
                for i in 0..6 {
                    dof_rot[d + i] = i >= 3;
                    let _ = writeln!(w, "    let an{} = pos{b};", d + i);
                }
                let e = ["vec3<f32>(1.0, 0.0, 0.0)", "vec3<f32>(0.0, 1.0, 0.0)", "vec3<f32>(0.0, 0.0, 1.0)"];
                for (i, e) in e.iter().enumerate() {
                    let _ = writeln!(w, "    let ax{} = {};", d + i, e);
                    let _ = writeln!(w, "    let ax{} = m{b}[{i}];", d + 3 + i);
                }
            }
        } else {
            let (pp, pr) = if par == 0 { (None, None) } else { (Some(format!("pos{par}")), Some(format!("rot{par}"))) };
            let offset = match &pr {
                Some(_) => format!("m{par} * (s{par} * {})", v3(&body.pos)),
                None => v3(&body.pos),
            };
            match pp {
                Some(pp) => {
                    let _ = writeln!(w, "    var pos{b} = {pp} + {offset};");
                }
                None => {
                    let _ = writeln!(w, "    var pos{b} = {offset};");
                }
            }
            let q = body.quat;
            let identity = q == [1.0, 0.0, 0.0, 0.0];
            let qc = format!("vec4<f32>({}, {}, {}, {})", lit(q[0]), lit(q[1]), lit(q[2]), lit(q[3]));
            let rot = match (&pr, identity) {
                (Some(r), true) => r.clone(),
                (Some(r), false) => format!("qmul_wxyz({r}, {qc})"),
                (None, true) => "vec4<f32>(1.0, 0.0, 0.0, 0.0)".into(),
                (None, false) => qc,
            };
            let _ = writeln!(w, "    var rot{b} = {rot};");
            let mut balls = Vec::new();
            for j in joints {
                let (a, d) = (j.qpos_adr, j.dof_adr);
                let jp = v3(&j.pos);
                let off_centre = !is_zero(&j.pos);
                let anchor = if off_centre { format!("pos{b} + qrot_wxyz(rot{b}, {jp})") } else { format!("pos{b}") };
                let angle = if j.ref_ == 0.0 {
                    format!("q_at(qb, {a}u)")
                } else {
                    format!("(q_at(qb, {a}u) - {})", lit(j.ref_))
                };
                match j.kind {
                    JointType::Slide => {
                        let _ = writeln!(w, "    let sax{d} = qrot_wxyz(rot{b}, {});", v3(&j.axis));
                        if dofs {
                            let _ = writeln!(w, "    let ax{d} = sax{d};\n    let an{d} = {anchor};");
                        }
                        let _ = writeln!(w, "    pos{b} = pos{b} + sax{d} * {angle};");
                    }
                    JointType::Hinge => {
                        if dofs {
                            dof_rot[d] = true;
                            let _ = writeln!(
                                w,
                                "    let ax{d} = qrot_wxyz(rot{b}, {});\n    let an{d} = {anchor};",
                                v3(&j.axis)
                            );
                        }
                        if off_centre {
                            let _ = writeln!(w, "    let anc{d} = {anchor};");
                        }
                        let _ = writeln!(w, "    rot{b} = qmul_wxyz(rot{b}, hinge_wxyz({}, {angle}));", v3(&j.axis));
                        if off_centre {
                            let _ = writeln!(w, "    pos{b} = anc{d} - qrot_wxyz(rot{b}, {jp});");
                        }
                    }
                    JointType::Ball => {
                        let _ = writeln!(w, "    let anc{d} = {anchor};");
                        let _ = writeln!(w, "    rot{b} = qmul_wxyz(rot{b}, unit_quat_wxyz(q4(qb, {a}u)));");
                        if off_centre {
                            let _ = writeln!(w, "    pos{b} = anc{d} - qrot_wxyz(rot{b}, {jp});");
                        }
                        balls.push(d);
                    }
                    // The loader only accepts a free joint as a top-level body's sole joint.
                    JointType::Free => {}
                }
            }
            let _ = writeln!(w, "    rot{b} = unit_quat_wxyz(rot{b});\n    let m{b} = qmat_wxyz(rot{b});");
            if dofs {
                for d in balls {
                    for i in 0..3 {
                        dof_rot[d + i] = true;
                        let _ = writeln!(w, "    let ax{} = m{b}[{i}];\n    let an{} = anc{d};", d + i, d + i);
                    }
                }
            }
        }
    }
    // Site positions.
    for (k, site) in m.sites.iter().enumerate() {
        let b = site.body;
        let local = if b == 0 {
            format!("{} + offset_of(pose, {k}u)", v3(&site.pos))
        } else {
            format!("s{b} * {} + offset_of(pose, {k}u)", v3(&site.pos))
        };
        if b == 0 {
            let _ = writeln!(w, "    let site{k} = {local};");
        } else {
            let _ = writeln!(w, "    let site{k} = pos{b} + m{b} * ({local});");
        }
    }
    match variant {
        Variant::Forward => forward_stores(w, m),
        Variant::Jacobian => jacobian_frames(w, m, &dof_rot),
        Variant::Vjp => vjp_sweep(w, m, scale, &dof_rot),
        Variant::LmFrames => lm_frames(w, m, &dof_rot),
        Variant::Sites => sites_stores(w, m),
    }
    s
}

fn forward_stores(w: &mut String, m: &Model) {
    let nb = m.bodies.len();
    let _ = writeln!(w, "    let xb = p.off_a + pose * {}u;\n    let qo = p.off_b + pose * {}u;", 3 * nb, 4 * nb);
    let _ = writeln!(w, "    xpos[xb] = 0.0;\n    xpos[xb + 1u] = 0.0;\n    xpos[xb + 2u] = 0.0;");
    let _ = writeln!(
        w,
        "    xquat[qo] = 1.0;\n    xquat[qo + 1u] = 0.0;\n    xquat[qo + 2u] = 0.0;\n    xquat[qo + 3u] = 0.0;"
    );
    for b in 1..nb {
        for (i, c) in ["x", "y", "z"].iter().enumerate() {
            let _ = writeln!(w, "    xpos[xb + {}u] = pos{b}.{c};", 3 * b + i);
        }
        for (i, c) in ["x", "y", "z", "w"].iter().enumerate() {
            let _ = writeln!(w, "    xquat[qo + {}u] = rot{b}.{c};", 4 * b + i);
        }
    }
    let _ = writeln!(w, "    let sb = p.off_c + pose * {}u;", 3 * m.sites.len());
    for k in 0..m.sites.len() {
        for (i, c) in ["x", "y", "z"].iter().enumerate() {
            let _ = writeln!(w, "    site_xpos[sb + {}u] = site{k}.{c};", 3 * k + i);
        }
    }
}

/// The site rows as `vec2` stores: on llvmpipe every store of a lane-varying address is a
/// per-lane scatter, so one 8-byte store costs what one 4-byte store did (the FK is store-bound,
/// benches/RESULTS.md). A pose's row is 3·nsite floats, so with an even nsite every row starts
/// 8-byte aligned (the host runs [`Variant::Forward`] for an odd one); the row is padded to an
/// even count for the text's sake either way.
fn sites_stores(w: &mut String, m: &Model) {
    let ns = m.sites.len();
    let row = sites_row(ns);
    let _ = writeln!(w, "    let sb = (p.off_c + pose * {row}u) / 2u;");
    let comps: Vec<String> = (0..ns)
        .flat_map(|k| ["x", "y", "z"].map(|c| format!("site{k}.{c}")))
        .chain((3 * ns..row).map(|_| "0.0".into()))
        .collect();
    for (i, pair) in comps.chunks(2).enumerate() {
        let _ = writeln!(w, "    site_xy[sb + {i}u] = vec2<f32>({}, {});", pair[0], pair[1]);
    }
}

/// Floats per pose of the sites-only output: 3·nsite rounded up to even (see [`Variant::Sites`]).
pub fn sites_row(nsite: usize) -> usize {
    (3 * nsite).div_ceil(2) * 2
}

fn jacobian_frames(w: &mut String, m: &Model, dof_rot: &[bool]) {
    let (nv, ns) = (m.nv, m.sites.len());
    let _ = writeln!(w, "    let fb0 = p.off_b + pose * {}u;", 7 * nv + 3 * ns);
    for (d, &rot) in dof_rot.iter().enumerate().take(nv) {
        for (i, c) in ["x", "y", "z"].iter().enumerate() {
            let _ = writeln!(w, "    scratch[fb0 + {}u] = ax{d}.{c};", 7 * d + i);
            let _ = writeln!(w, "    scratch[fb0 + {}u] = an{d}.{c};", 7 * d + 3 + i);
        }
        let _ = writeln!(w, "    scratch[fb0 + {}u] = {};", 7 * d + 6, if rot { "1.0" } else { "0.0" });
    }
    for k in 0..ns {
        for (i, c) in ["x", "y", "z"].iter().enumerate() {
            let _ = writeln!(w, "    scratch[fb0 + {}u] = site{k}.{c};", 7 * nv + 3 * k + i);
        }
    }
}

// The LM binds its scratch as vec4 words and stores through `put3`/`put_dof` (shaders/lm.wgsl).
fn lm_frames(w: &mut String, m: &Model, dof_rot: &[bool]) {
    let l = LmLayout::of(m);
    let put3 = |w: &mut String, at: usize, v: &str| {
        let _ = writeln!(w, "    put3(fb + {at}u, {v});");
    };
    for (d, &rot) in dof_rot.iter().enumerate().take(m.nv) {
        let _ = writeln!(w, "    put_dof(fb, {d}u, ax{d}, an{d}, {rot});");
    }
    for (k, site) in m.sites.iter().enumerate() {
        put3(w, l.site + 4 * k, &format!("site{k}"));
        if site.body != 0 {
            put3(w, l.sloc + 4 * k, &format!("(m{} * {})", site.body, v3(&site.pos)));
        }
    }
    for b in 1..m.bodies.len() {
        for c in 0..3 {
            put3(w, l.rot + 12 * b + 4 * c, &format!("m{b}[{c}]"));
        }
        let par = m.bodies[b].parent;
        if par != 0 && !free(m, b) {
            put3(w, l.link + 4 * b, &format!("(m{par} * {})", v3(&m.bodies[b].pos)));
        }
    }
}

/// The ancestry table the Jacobian loop reads: site bodies, DOF bodies, subtree ends.
pub fn jacobian_tables(m: &Model) -> Vec<u32> {
    let nb = m.bodies.len();
    let mut end: Vec<usize> = (0..nb).map(|b| b + 1).collect();
    for b in (1..nb).rev() {
        let p = m.bodies[b].parent;
        end[p] = end[p].max(end[b]);
    }
    let mut t: Vec<u32> = m.sites.iter().map(|s| s.body as u32).collect();
    let mut dof_body = vec![0u32; m.nv];
    for j in &m.joints {
        dof_body[j.dof_adr..j.dof_adr + j.nv()].fill(j.body as u32);
    }
    t.extend(dof_body);
    t.extend(end.iter().map(|&e| e as u32));
    t
}

fn vjp_sweep(w: &mut String, m: &Model, scale: &ScaleMatrix, dof_rot: &[bool]) {
    let (nb, ns, nv, ng) = (m.bodies.len(), m.sites.len(), m.nv, scale.ngroups());
    let _ = writeln!(w, "    let gsb = p.off_e + pose * {}u;\n    let gxb = p.off_a + pose * {}u;", 3 * ns, 3 * nb);
    let _ = writeln!(w, "    let g0 = p.off_c + pose * {}u;", nv + ng + 3 * ns);
    // Per body: S = Σ g over its subtree's points, T = Σ x × g, and dL/ds of its own scale.
    for b in 1..nb {
        let _ = writeln!(
            w,
            "    var S{b} = g3(false, gxb, {b}u);\n    var T{b} = cross(pos{b}, S{b});\n    var gs{b} = 0.0;"
        );
    }
    for (k, site) in m.sites.iter().enumerate() {
        let b = site.body;
        let _ = writeln!(w, "    let gk{k} = g3(true, gsb, {k}u);");
        let go = nv + ng + 3 * k;
        if b == 0 {
            let _ = writeln!(
                w,
                "    grad[g0 + {go}u] = gk{k}.x;\n    grad[g0 + {}u] = gk{k}.y;\n    grad[g0 + {}u] = gk{k}.z;",
                go + 1,
                go + 2
            );
            continue;
        }
        let _ = writeln!(w, "    let gl{k} = gk{k} * m{b};");
        let _ = writeln!(
            w,
            "    grad[g0 + {go}u] = gl{k}.x;\n    grad[g0 + {}u] = gl{k}.y;\n    grad[g0 + {}u] = gl{k}.z;",
            go + 1,
            go + 2
        );
        let _ = writeln!(w, "    S{b} = S{b} + gk{k};\n    T{b} = T{b} + cross(site{k}, gk{k});");
        if !is_zero(&site.pos) {
            let _ = writeln!(w, "    gs{b} = gs{b} + dot(m{b} * {}, gk{k});", v3(&site.pos));
        }
    }
    // Children follow parents in MuJoCo order: one reverse sweep completes each subtree
    // before its own joints read it.
    for b in (1..nb).rev() {
        let body = &m.bodies[b];
        for j in &m.joints[body.jnt_adr..body.jnt_adr + body.jnt_num] {
            for (d, &rot) in dof_rot.iter().enumerate().skip(j.dof_adr).take(j.nv()) {
                let g =
                    if rot { format!("dot(ax{d}, T{b} - cross(an{d}, S{b}))") } else { format!("dot(ax{d}, S{b})") };
                let _ = writeln!(w, "    grad[g0 + {d}u] = {g};");
            }
        }
        let par = body.parent;
        if par != 0 {
            if !free(m, b) && !is_zero(&body.pos) {
                let _ = writeln!(w, "    gs{par} = gs{par} + dot(m{par} * {}, S{b});", v3(&body.pos));
            }
            let _ = writeln!(w, "    S{par} = S{par} + S{b};\n    T{par} = T{par} + T{b};");
        }
    }
    // Body-scale gradients to group deltas; the clip is flat, so clipped bodies pass nothing.
    for g in 0..ng {
        let terms: Vec<String> = (1..nb)
            .filter(|&b| scale.groups_of(b).contains(&g))
            .map(|b| format!("select(0.0, gs{b}, raw{b} > MIN_SCALE && raw{b} < MAX_SCALE)"))
            .collect();
        let sum = if terms.is_empty() { "0.0".to_string() } else { terms.join("\n        + ") };
        let _ = writeln!(w, "    grad[g0 + {}u] = {sum};", nv + g);
    }
}
