//! Expands the table into the list of bodies in MJCF (depth-first) order.

use super::table::*;

/// Joint kinds of a generated body.
#[derive(Debug, Clone, PartialEq)]
pub enum JointRow {
    /// The floating root.
    Free(String),
    /// A ball joint with its cone limit (rad).
    Ball(String, f64),
    /// A hinge: name, unit axis, range (rad), locked at 0.
    Hinge(String, [f64; 3], [f64; 2], bool),
}

/// One generated body.
#[derive(Debug, Clone, PartialEq)]
pub struct BodyRow {
    /// Full name (with `_r`/`_l`).
    pub name: String,
    /// Index of the parent row; `None` for the pelvis (child of the world).
    pub parent: Option<usize>,
    /// Origin in the parent frame.
    pub pos: [f64; 3],
    /// Joints in application order.
    pub joints: Vec<JointRow>,
    /// Scale group index into [`GROUPS`].
    pub group: usize,
    /// Mass (kg).
    pub mass: f64,
    /// Drawn radius (m).
    pub radius: f64,
    /// Sites declared on this body: name and position in the body frame.
    pub sites: Vec<(String, [f64; 3])>,
}

fn mirror_pos(p: [f64; 3], right: bool) -> [f64; 3] {
    if right {
        p
    } else {
        [p[0], p[1], -p[2]]
    }
}

fn mirror_axis(a: [f64; 3], right: bool) -> [f64; 3] {
    if right {
        a
    } else {
        [-a[0], -a[1], a[2]]
    }
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn scale(a: [f64; 3], s: f64) -> [f64; 3] {
    [a[0] * s, a[1] * s, a[2] * s]
}

fn unit(a: [f64; 3]) -> [f64; 3] {
    let n = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
    scale(a, 1.0 / n)
}

struct Builder {
    rows: Vec<BodyRow>,
}

impl Builder {
    fn index(&self, name: &str) -> Option<usize> {
        self.rows.iter().position(|r| r.name == name)
    }

    // One argument per table column keeps the call sites reading like the table rows.
    #[allow(clippy::too_many_arguments)]
    fn push(
        &mut self,
        name: String,
        parent: &str,
        pos: [f64; 3],
        joints: Vec<JointRow>,
        group: usize,
        mass: f64,
        radius: f64,
    ) {
        let parent = self.index(parent);
        self.rows.push(BodyRow { name, parent, pos, joints, group, mass, radius, sites: Vec::new() });
    }

    fn hinges(spec: &[HingeSpec], sfx: &str, right: bool) -> Vec<JointRow> {
        spec.iter()
            .map(|j| JointRow::Hinge(format!("{}{sfx}", j.name), mirror_axis(j.axis, right), j.range, j.locked))
            .collect()
    }

    fn leg(&mut self, right: bool) {
        let sfx = if right { "_r" } else { "_l" };
        for (name, parent, pos, group, mass, radius) in LEG {
            let joints = match name {
                "femur" => vec![JointRow::Ball(format!("hip{sfx}"), HIP_CONE)],
                "toes" => Vec::new(),
                other => Self::hinges(fixed_joint(other).unwrap_or(&[]), sfx, right),
            };
            let parent = if parent == "pelvis" { parent.to_string() } else { format!("{parent}{sfx}") };
            self.push(
                format!("{name}{sfx}"),
                &parent,
                mirror_pos(pos, right),
                joints,
                group.index(right),
                mass,
                radius,
            );
        }
    }

    fn arm(&mut self, right: bool) {
        let sfx = if right { "_r" } else { "_l" };
        let spine_top: f64 = LUMBAR_HEIGHT.iter().sum();
        for (name, parent, pos, group, mass, radius) in ARM {
            let (pos, joints) = match name {
                "humerus" => (
                    sub(SHOULDER_FROM_L5S1, [0.0, spine_top, 0.0]),
                    vec![JointRow::Ball(format!("shoulder{sfx}"), SHOULDER_CONE)],
                ),
                other => (pos, Self::hinges(fixed_joint(other).unwrap_or(&[]), sfx, right)),
            };
            let parent = if parent == "thorax" { parent.to_string() } else { format!("{parent}{sfx}") };
            self.push(
                format!("{name}{sfx}"),
                &parent,
                mirror_pos(pos, right),
                joints,
                group.index(right),
                mass,
                radius,
            );
        }
        let hand = format!("hand{sfx}");
        let g = Group::Hand.index(right);
        // Thumb: metacarpal, proximal, distal along one ray from the CMC joint.
        let dir = unit(THUMB_DIR);
        let len = BUCHHOLZ[0].map(|f| f * HAND_LENGTH);
        let names = ["thumb_mc", "thumb_prox", "thumb_dist"];
        let offsets = [THUMB_CMC, scale(dir, len[0]), scale(dir, len[1])];
        for (k, joints) in thumb_joints().into_iter().enumerate() {
            let parent = if k == 0 { hand.clone() } else { format!("{}{sfx}", names[k - 1]) };
            self.push(
                format!("{}{sfx}", names[k]),
                &parent,
                mirror_pos(offsets[k], right),
                Self::hinges(joints, sfx, right),
                g,
                PHALANX_MASS,
                0.01,
            );
        }
        let tip = format!("{}_tip1", &sfx[1..]);
        self.site(&format!("thumb_dist{sfx}"), &tip, mirror_pos(scale(dir, len[3]), right));
        for i in 0..4 {
            let f = FINGERS[i + 1];
            let len = BUCHHOLZ[i + 1].map(|x| x * HAND_LENGTH);
            let mcp = [MCP_X, -(CARPUS + len[0]), MCP_Z[i]];
            let offsets = [mcp, [0.0, -len[1], 0.0], [0.0, -len[2], 0.0]];
            let names = [format!("{f}_prox{sfx}"), format!("{f}_mid{sfx}"), format!("{f}_dist{sfx}")];
            for (k, joints) in finger_joints(i).into_iter().enumerate() {
                let parent = if k == 0 { hand.clone() } else { names[k - 1].clone() };
                self.push(
                    names[k].clone(),
                    &parent,
                    mirror_pos(offsets[k], right),
                    Self::hinges(joints, sfx, right),
                    g,
                    PHALANX_MASS,
                    0.008,
                );
            }
            let tip = format!("{}_tip{}", &sfx[1..], i + 2);
            self.site(&names[2], &tip, [0.0, -len[3], 0.0]);
        }
    }

    fn site(&mut self, body: &str, name: &str, pos: [f64; 3]) {
        if let Some(b) = self.index(body) {
            self.rows[b].sites.push((name.to_string(), pos));
        }
    }
}

/// Mirror a left-side marker name to the right (`lknem`→`rknem`, `LHeel`→`RHeel`).
pub fn right_name(left: &str) -> String {
    let mut c = left.chars();
    match c.next() {
        Some('l') => format!("r{}", c.as_str()),
        Some('L') => format!("R{}", c.as_str()),
        _ => left.to_string(),
    }
}

fn right_body(left: &str) -> String {
    match left.strip_suffix("_l") {
        Some(stem) => format!("{stem}_r"),
        None => left.to_string(),
    }
}

/// The 102 markers in the model's order (docs/b3d99.md#markers): name, body, position in the body frame.
pub fn markers() -> Vec<(String, String, [f64; 3])> {
    let mut out = Vec::with_capacity(102);
    let put = |out: &mut Vec<_>, m: &MarkerSpec| out.push((m.name.to_string(), m.body.to_string(), m.pos));
    MIDLINE_MARKERS.iter().for_each(|m| put(&mut out, m));
    LEFT_MARKERS.iter().for_each(|m| put(&mut out, m));
    for m in &LEFT_MARKERS {
        out.push((right_name(m.name), right_body(m.body), mirror_pos(m.pos, false)));
    }
    VIRTUAL_MIDLINE.iter().for_each(|m| put(&mut out, m));
    LEFT_VIRTUAL.iter().for_each(|m| put(&mut out, m));
    for m in &LEFT_VIRTUAL {
        out.push((right_name(m.name), right_body(m.body), mirror_pos(m.pos, false)));
    }
    // Fingertips and face; the fingertip positions live on the distal bodies (see `arm`).
    for side in ["r", "l"] {
        for k in 1..=5 {
            out.push((format!("{side}_tip{k}"), String::new(), [0.0; 3]));
        }
    }
    FACE.iter().for_each(|m| put(&mut out, m));
    out
}

/// All bodies of B3D-99 in MJCF order, with their sites.
pub fn bodies() -> Vec<BodyRow> {
    let mut b = Builder { rows: Vec::new() };
    let [m_pelvis, m_lumbar, m_thorax, m_head] = TRUNK_MASS;
    b.push(
        "pelvis".into(),
        "world",
        [0.0, 0.0, PELVIS_HEIGHT],
        vec![JointRow::Free("root".into())],
        Group::Trunk.index(true),
        m_pelvis,
        0.08,
    );
    b.leg(true);
    b.leg(false);
    let mut parent = "pelvis".to_string();
    let mut pos = L5S1;
    for (k, level) in LUMBAR_LEVELS.iter().enumerate() {
        let name = format!("lumbar{}", 5 - k);
        let joints = lumbar_level()
            .iter()
            .map(|j| JointRow::Hinge(format!("{level}_{}", j.name), j.axis, j.range, j.locked))
            .collect();
        b.push(name.clone(), &parent, pos, joints, Group::Trunk.index(true), m_lumbar, 0.05);
        pos = [LUMBAR_X[k], LUMBAR_HEIGHT[k], 0.0];
        parent = name;
    }
    b.push("thorax".into(), &parent, pos, Vec::new(), Group::Trunk.index(true), m_thorax, 0.11);
    let spine_top: f64 = LUMBAR_HEIGHT.iter().sum();
    let neck = Builder::hinges(fixed_joint("head").unwrap_or(&[]), "", true);
    b.push(
        "head".into(),
        "thorax",
        sub(NECK_FROM_L5S1, [0.0, spine_top, 0.0]),
        neck,
        Group::Trunk.index(true),
        m_head,
        0.05,
    );
    b.arm(true);
    b.arm(false);
    for (name, body, pos) in markers() {
        if !body.is_empty() {
            b.site(&body, &name, pos);
        }
    }
    b.rows
}
