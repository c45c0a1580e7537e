//! Element tree → flat kinematic tree: compiler settings, default classes, frame folding,
//! orientation and angle-unit conversion, and MuJoCo's numbering of bodies, joints, sites
//! and qpos/dof addresses.

use super::orient::{self, OrientError, QuatWxyz, Vec3, IDENTITY};
use super::parse::Elem;
use super::{join_path, Body, Joint, JointType, MjcfError, Model, Site};
use crate::text::sanitize;
use std::collections::{HashMap, HashSet};

/// Attribute sets a default class gives each element kind this loader reads.
#[derive(Debug, Clone, Default)]
struct ClassDefaults {
    joint: Vec<(String, String)>,
    site: Vec<(String, String)>,
}

const ORIENT_KEYS: [&str; 5] = ["quat", "axisangle", "euler", "xyaxes", "zaxis"];

/// Top-level sections that do not affect kinematics.
const IGNORED_SECTIONS: [&str; 14] = [
    "option",
    "size",
    "visual",
    "statistic",
    "asset",
    "contact",
    "equality",
    "tendon",
    "actuator",
    "sensor",
    "keyframe",
    "custom",
    "extension",
    "deformable",
];

/// Body children that do not affect kinematics.
const IGNORED_BODY_CHILDREN: [&str; 5] = ["geom", "inertial", "camera", "light", "plugin"];

/// Body children that would create bodies or joints this loader does not model.
const UNSUPPORTED_BODY_CHILDREN: [&str; 4] = ["composite", "flexcomp", "replicate", "attach"];

struct Compiler {
    degrees: bool,
    eulerseq: [u8; 3],
    autolimits: bool,
}

struct PendingJoint {
    joint: Joint,
}

struct Builder {
    compiler: Compiler,
    classes: HashMap<String, ClassDefaults>,
    bodies: Vec<Body>,
    body_joints: Vec<Vec<PendingJoint>>,
    body_sites: Vec<Vec<Site>>,
    body_names: HashSet<String>,
    joint_names: HashSet<String>,
    site_names: HashSet<String>,
}

/// A frame accumulated from enclosing `<frame>` elements inside the current body.
#[derive(Clone, Copy)]
struct Frame {
    pos: Vec3,
    quat: QuatWxyz,
    inside: bool,
}

impl Frame {
    fn apply(&self, pos: &Vec3, quat: &QuatWxyz) -> (Vec3, QuatWxyz) {
        if !self.inside {
            return (*pos, *quat);
        }
        let r = orient::quat_rotate_wxyz(&self.quat, pos);
        let q = orient::quat_mul_wxyz(&self.quat, quat);
        let q = orient::normalize_quat_wxyz(&q).unwrap_or(IDENTITY);
        ([self.pos[0] + r[0], self.pos[1] + r[1], self.pos[2] + r[2]], q)
    }
}

const NO_FRAME: Frame = Frame { pos: [0.0; 3], quat: IDENTITY, inside: false };

/// One open element of [`Builder::walk`]'s explicit stack.
struct Level<'e> {
    children: std::slice::Iter<'e, Elem>,
    path: String,
    /// The body its children belong to.
    body: usize,
    /// The default class its children inherit.
    class: String,
    /// Enclosing `<frame>`s folded so far.
    frame: Frame,
    /// For a mocap body: the element and its parent body, checked once its children are read.
    mocap_check: Option<(&'e Elem, usize)>,
}

/// A position folded through enclosing frames can overflow even when each number is finite.
fn finite_pos(e: &Elem, path: &str, pos: &Vec3) -> Result<(), MjcfError> {
    if pos.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(err(e, path, format!("position {pos:?}, with the enclosing frames folded in, is not finite")))
    }
}

fn err(e: &Elem, path: &str, msg: impl Into<String>) -> MjcfError {
    MjcfError::at(e, path, msg.into())
}

/// Parses `n` finite numbers from an attribute value.
fn numbers<const N: usize>(e: &Elem, path: &str, key: &str, value: &str) -> Result<[f64; N], MjcfError> {
    let mut out = [0.0; N];
    let mut count = 0;
    for tok in value.split_whitespace() {
        let v: f64 = tok.parse().ok().filter(|v: &f64| v.is_finite()).ok_or_else(|| {
            err(
                e,
                path,
                format!("attribute {key}=\"{}\": \"{}\" is not a finite number", sanitize(value), sanitize(tok)),
            )
        })?;
        if count < N {
            out[count] = v;
        }
        count += 1;
    }
    if count != N {
        return Err(err(
            e,
            path,
            format!("attribute {key}=\"{}\": expected {N} numbers, found {count}", sanitize(value)),
        ));
    }
    Ok(out)
}

fn boolean(e: &Elem, path: &str, key: &str, value: &str) -> Result<bool, MjcfError> {
    match value {
        "true" => Ok(true),
        "false" => Ok(false),
        _ => Err(err(e, path, format!("attribute {key}=\"{value}\": expected \"true\" or \"false\""))),
    }
}

/// Element attributes over its class defaults. Orientation is one choice: an element that
/// gives any orientation attribute ignores every orientation attribute of its defaults.
fn effective<'a>(e: &'a Elem, defaults: &'a [(String, String)]) -> Vec<(&'a str, &'a str)> {
    let own_orient = e.attrs.iter().any(|(k, _)| ORIENT_KEYS.contains(&k.as_str()));
    // A set, not a scan per default: an element and a class with thousands of attributes
    // each would otherwise be quadratic.
    let own: HashSet<&str> = e.attrs.iter().map(|(k, _)| k.as_str()).collect();
    let mut out: Vec<(&str, &str)> = defaults
        .iter()
        .filter(|(k, _)| !(own_orient && ORIENT_KEYS.contains(&k.as_str())))
        .filter(|(k, _)| !own.contains(k.as_str()))
        .map(|(k, v)| (k.as_str(), v.as_str()))
        .collect();
    out.extend(e.attrs.iter().map(|(k, v)| (k.as_str(), v.as_str())));
    out
}

fn get<'a>(attrs: &[(&'a str, &'a str)], key: &str) -> Option<&'a str> {
    attrs.iter().find(|(k, _)| *k == key).map(|(_, v)| *v)
}

fn name_of(e: &Elem) -> Option<String> {
    e.attr("name").filter(|n| !n.is_empty()).map(str::to_owned)
}

impl Builder {
    fn angle(&self, v: f64) -> f64 {
        if self.compiler.degrees {
            v.to_radians()
        } else {
            v
        }
    }

    /// Reads `pos` and the orientation attributes of a body, site or frame.
    fn pose(&self, e: &Elem, path: &str, attrs: &[(&str, &str)]) -> Result<(Vec3, QuatWxyz), MjcfError> {
        let pos = match get(attrs, "pos") {
            Some(v) => numbers::<3>(e, path, "pos", v)?,
            None => [0.0; 3],
        };
        let given: Vec<&str> = ORIENT_KEYS.iter().copied().filter(|k| get(attrs, k).is_some()).collect();
        if given.len() > 1 {
            return Err(err(e, path, format!("multiple orientation specifiers: {}", given.join(", "))));
        }
        let bad = |what: &str, o: OrientError| err(e, path, format!("attribute {what}: {}", describe(o)));
        let quat = match given.first().copied() {
            None => IDENTITY,
            Some(k) => {
                let v = get(attrs, k).unwrap_or_default();
                match k {
                    "quat" => {
                        let q = numbers::<4>(e, path, k, v)?;
                        orient::normalize_quat_wxyz(&q)
                            .ok_or_else(|| bad("quat", OrientError::ZeroLength("quaternion")))?
                    }
                    "axisangle" => {
                        let a = numbers::<4>(e, path, k, v)?;
                        orient::from_axisangle(&[a[0], a[1], a[2]], self.angle(a[3])).map_err(|o| bad(k, o))?
                    }
                    "euler" => {
                        let a = numbers::<3>(e, path, k, v)?;
                        orient::from_euler(&a.map(|x| self.angle(x)), &self.compiler.eulerseq)
                    }
                    "xyaxes" => orient::from_xyaxes(&numbers::<6>(e, path, k, v)?).map_err(|o| bad(k, o))?,
                    _ => orient::from_zaxis(&numbers::<3>(e, path, k, v)?).map_err(|o| bad(k, o))?,
                }
            }
        };
        Ok((pos, quat))
    }

    fn class<'a>(&'a self, e: &Elem, path: &str, active: &str) -> Result<&'a ClassDefaults, MjcfError> {
        let name = e.attr("class").unwrap_or(active);
        self.classes.get(name).ok_or_else(|| err(e, path, format!("unknown default class \"{name}\"")))
    }

    fn childclass(&self, e: &Elem, path: &str, inherited: &str) -> Result<String, MjcfError> {
        match e.attr("childclass") {
            Some(c) if !self.classes.contains_key(c) => Err(err(e, path, format!("unknown childclass \"{c}\""))),
            Some(c) => Ok(c.to_owned()),
            None => Ok(inherited.to_owned()),
        }
    }

    fn unique(
        set: &mut HashSet<String>,
        e: &Elem,
        path: &str,
        kind: &str,
        name: &Option<String>,
    ) -> Result<(), MjcfError> {
        if let Some(n) = name {
            if !set.insert(n.clone()) {
                return Err(err(e, path, format!("repeated {kind} name \"{n}\"")));
            }
        }
        Ok(())
    }

    /// Walks the children of a body (or worldbody, or a frame inside a body), depth first in
    /// document order, with an explicit stack: nesting depth costs heap, not stack.
    fn walk(&mut self, root: &Elem, path: &str, body: usize, class: &str, frame: Frame) -> Result<(), MjcfError> {
        let mut stack = vec![Level {
            children: root.children.iter(),
            path: path.to_owned(),
            body,
            class: class.to_owned(),
            frame,
            mocap_check: None,
        }];
        while let Some(level) = stack.last_mut() {
            let Some(e) = level.children.next() else {
                if let Some(done) = stack.pop() {
                    if let Some((e, parent)) = done.mocap_check {
                        if parent != 0 || !self.body_joints[done.body].is_empty() {
                            return Err(err(e, &done.path, "a mocap body must be a joint-less child of worldbody"));
                        }
                    }
                }
                continue;
            };
            let (body, frame) = (level.body, level.frame);
            let class = level.class.clone();
            let p = join_path(&level.path, e);
            match e.tag.as_str() {
                "body" => {
                    let attrs: Vec<(&str, &str)> = e.attrs.iter().map(|(k, v)| (k.as_str(), v.as_str())).collect();
                    let (pos, quat) = self.pose(e, &p, &attrs)?;
                    let (pos, quat) = frame.apply(&pos, &quat);
                    finite_pos(e, &p, &pos)?;
                    let name = name_of(e);
                    Self::unique(&mut self.body_names, e, &p, "body", &name)?;
                    let mocap = match e.attr("mocap") {
                        Some(v) => boolean(e, &p, "mocap", v)?,
                        None => false,
                    };
                    let cc = self.childclass(e, &p, &class)?;
                    let id = self.bodies.len();
                    self.bodies.push(Body { name, parent: body, pos, quat, jnt_adr: 0, jnt_num: 0, mocap });
                    self.body_joints.push(Vec::new());
                    self.body_sites.push(Vec::new());
                    stack.push(Level {
                        children: e.children.iter(),
                        path: p,
                        body: id,
                        class: cc,
                        frame: NO_FRAME,
                        mocap_check: mocap.then_some((e, body)),
                    });
                }
                "frame" => {
                    let attrs: Vec<(&str, &str)> = e.attrs.iter().map(|(k, v)| (k.as_str(), v.as_str())).collect();
                    let (pos, quat) = self.pose(e, &p, &attrs)?;
                    let (pos, quat) = frame.apply(&pos, &quat);
                    finite_pos(e, &p, &pos)?;
                    let cc = self.childclass(e, &p, &class)?;
                    stack.push(Level {
                        children: e.children.iter(),
                        path: p,
                        body,
                        class: cc,
                        frame: Frame { pos, quat, inside: true },
                        mocap_check: None,
                    });
                }
                "joint" | "freejoint" => {
                    if body == 0 {
                        return Err(err(e, &p, "joints are not allowed in worldbody"));
                    }
                    let mut j = self.joint(e, &p, body, &class)?;
                    if j.joint.kind == JointType::Free && self.bodies[body].parent != 0 {
                        return Err(err(e, &p, "a free joint can only be used in a top-level body"));
                    }
                    if frame.inside {
                        // MuJoCo folds the frame into the joint's anchor and axis like any child.
                        let (pos, _) = frame.apply(&j.joint.pos, &IDENTITY);
                        finite_pos(e, &p, &pos)?;
                        j.joint.pos = pos;
                        if matches!(j.joint.kind, JointType::Hinge | JointType::Slide) {
                            j.joint.axis = orient::quat_rotate_wxyz(&frame.quat, &j.joint.axis);
                        }
                    }
                    self.check_joint_sequence(e, &p, body, j.joint.kind)?;
                    self.body_joints[body].push(j);
                }
                "site" => {
                    let defaults = self.class(e, &p, &class)?;
                    let attrs = effective(e, &defaults.site);
                    if get(&attrs, "fromto").is_some() {
                        return Err(err(e, &p, "site fromto is not supported (give pos and an orientation)"));
                    }
                    let (pos, quat) = self.pose(e, &p, &attrs)?;
                    let (pos, quat) = frame.apply(&pos, &quat);
                    finite_pos(e, &p, &pos)?;
                    let name = name_of(e);
                    Self::unique(&mut self.site_names, e, &p, "site", &name)?;
                    self.body_sites[body].push(Site { name, body, pos, quat });
                }
                t if IGNORED_BODY_CHILDREN.contains(&t) => {}
                t if UNSUPPORTED_BODY_CHILDREN.contains(&t) => {
                    return Err(err(e, &p, format!("<{t}> is not supported (it would add bodies or joints)")));
                }
                t => return Err(err(e, &p, format!("unknown element <{t}>"))),
            }
        }
        Ok(())
    }

    /// MuJoCo's per-body joint rules: a free joint is alone, at most 6 DOFs, and nothing
    /// rotational follows a ball joint.
    fn check_joint_sequence(&self, e: &Elem, p: &str, body: usize, kind: JointType) -> Result<(), MjcfError> {
        let earlier = &self.body_joints[body];
        let dofs: usize = earlier.iter().map(|j| j.joint.nv()).sum::<usize>() + kind.nv();
        if dofs > 6
            || (kind == JointType::Free && !earlier.is_empty())
            || earlier.iter().any(|j| j.joint.kind == JointType::Free)
        {
            return Err(err(e, p, "more than 6 DOFs in one body (a free joint must be the body's only joint)"));
        }
        if matches!(kind, JointType::Hinge | JointType::Ball) && earlier.iter().any(|j| j.joint.kind == JointType::Ball)
        {
            return Err(err(e, p, "a rotational joint may not follow a ball joint in the same body"));
        }
        Ok(())
    }

    fn joint(&mut self, e: &Elem, p: &str, body: usize, class: &str) -> Result<PendingJoint, MjcfError> {
        let is_free_elem = e.tag == "freejoint";
        // <freejoint> takes no defaults: it has no class and every other joint attribute is moot.
        let defaults: &[(String, String)] = if is_free_elem { &[] } else { &self.class(e, p, class)?.joint };
        let attrs = effective(e, defaults);
        let kind = if is_free_elem {
            JointType::Free
        } else {
            match get(&attrs, "type").unwrap_or("hinge") {
                "free" => JointType::Free,
                "ball" => JointType::Ball,
                "slide" => JointType::Slide,
                "hinge" => JointType::Hinge,
                t => {
                    return Err(err(e, p, format!("unknown joint type \"{t}\" (expected free, ball, slide or hinge)")))
                }
            }
        };
        let num = |key: &str| -> Result<Option<f64>, MjcfError> {
            get(&attrs, key).map(|v| numbers::<1>(e, p, key, v).map(|a| a[0])).transpose()
        };
        let pos = match get(&attrs, "pos") {
            Some(v) => numbers::<3>(e, p, "pos", v)?,
            None => [0.0; 3],
        };
        let axis = match get(&attrs, "axis") {
            Some(v) => numbers::<3>(e, p, "axis", v)?,
            None => [0.0, 0.0, 1.0],
        };
        let axis = match kind {
            // MuJoCo overwrites the axis of rotational multi-DOF joints.
            JointType::Free | JointType::Ball => [0.0, 0.0, 1.0],
            _ => orient::normalize_vec(&axis).ok_or_else(|| err(e, p, "zero joint axis"))?,
        };
        let rotational = matches!(kind, JointType::Hinge | JointType::Ball);
        let ref_ = match kind {
            JointType::Hinge => self.angle(num("ref")?.unwrap_or(0.0)),
            JointType::Slide => num("ref")?.unwrap_or(0.0),
            _ => 0.0,
        };
        let range_given = get(&attrs, "range");
        let mut range = match range_given {
            Some(v) => numbers::<2>(e, p, "range", v)?,
            None => [0.0, 0.0],
        };
        let limited = match get(&attrs, "limited").unwrap_or("auto") {
            "true" if kind == JointType::Free => return Err(err(e, p, "a free joint cannot be limited")),
            _ if kind == JointType::Free => false,
            "true" => true,
            "false" => false,
            // MuJoCo's rule: auto means limited iff the range is non-empty.
            "auto" if self.compiler.autolimits => range[0] < range[1],
            "auto" if range_given.is_some() => {
                return Err(err(e, p, "range is given but limited is \"auto\" and compiler autolimits is \"false\""));
            }
            "auto" => false,
            v => return Err(err(e, p, format!("attribute limited=\"{v}\": expected true, false or auto"))),
        };
        // MuJoCo converts the range of rotational joints to radians only when it is in force;
        // an unlimited joint keeps the numbers as written (checked against mujoco 4.0.1).
        if rotational && limited {
            range = range.map(|x| self.angle(x));
        }
        if limited && range[0] >= range[1] {
            return Err(err(e, p, "range[0] must be smaller than range[1]"));
        }
        if limited && kind == JointType::Ball && range[0] != 0.0 {
            return Err(err(e, p, "range[0] must be 0 for a ball joint (range is [0, max angle])"));
        }
        let name = name_of(e);
        Self::unique(&mut self.joint_names, e, p, "joint", &name)?;
        Ok(PendingJoint { joint: Joint { name, kind, body, pos, axis, ref_, range, limited, qpos_adr: 0, dof_adr: 0 } })
    }

    /// Reads one `<default>` element and its nested classes on top of `parent`, in document
    /// order, with an explicit stack.
    fn default_class(&mut self, e: &Elem, path: &str, parent: &ClassDefaults, top: bool) -> Result<(), MjcfError> {
        let mut pending = vec![(e, path.to_owned(), parent.clone(), top)];
        while let Some((e, path, parent, top)) = pending.pop() {
            let own = self.default_one(e, &path, &parent, top)?;
            for c in e.children.iter().filter(|c| c.tag == "default").rev() {
                pending.push((c, join_path(&path, c), own.clone(), false));
            }
        }
        Ok(())
    }

    /// Reads one `<default>` element alone; returns its class for the nested ones.
    fn default_one(
        &mut self,
        e: &Elem,
        path: &str,
        parent: &ClassDefaults,
        top: bool,
    ) -> Result<ClassDefaults, MjcfError> {
        let name = match (e.attr("class"), top) {
            (Some(c), true) if c != "main" => {
                return Err(err(
                    e,
                    path,
                    format!("the top-level default class is \"main\" and cannot be renamed to \"{c}\""),
                ));
            }
            (Some(c), _) => c.to_owned(),
            (None, true) => "main".to_owned(),
            (None, false) => return Err(err(e, path, "a nested <default> needs a class attribute")),
        };
        let mut own =
            if top { self.classes.get(&name).cloned().unwrap_or_else(|| parent.clone()) } else { parent.clone() };
        if !top && self.classes.contains_key(&name) {
            return Err(err(e, path, format!("repeated default class \"{name}\"")));
        }
        for c in e.children.iter().filter(|c| c.tag != "default") {
            let slot = match c.tag.as_str() {
                "joint" => &mut own.joint,
                "site" => &mut own.site,
                _ => continue,
            };
            // Each attribute replaces the class's value; for a site, an orientation replaces
            // every inherited orientation and only its last one counts. One pass with a key
            // set, where a removal per attribute was quadratic in the attribute count.
            let site = c.tag == "site";
            let last_orient =
                if site { c.attrs.iter().rposition(|(k, _)| ORIENT_KEYS.contains(&k.as_str())) } else { None };
            let keys: HashSet<&str> = c.attrs.iter().map(|(k, _)| k.as_str()).collect();
            slot.retain(|(sk, _)| {
                let replaced = keys.contains(sk.as_str());
                let reoriented = last_orient.is_some() && ORIENT_KEYS.contains(&sk.as_str());
                !(replaced || reoriented)
            });
            for (i, (k, v)) in c.attrs.iter().enumerate() {
                if site && ORIENT_KEYS.contains(&k.as_str()) && Some(i) != last_orient {
                    continue;
                }
                slot.push((k.clone(), v.clone()));
            }
        }
        self.classes.insert(name, own.clone());
        Ok(own)
    }
}

fn describe(o: OrientError) -> String {
    match o {
        OrientError::ZeroLength(what) => format!("zero-length {what}"),
        OrientError::Degenerate => "x and y axes are zero or parallel".into(),
        OrientError::BadSequence => "eulerseq must be three of xyzXYZ".into(),
    }
}

fn read_compiler(c: &mut Compiler, e: &Elem, path: &str) -> Result<(), MjcfError> {
    for (k, v) in &e.attrs {
        match k.as_str() {
            "angle" => {
                c.degrees = match v.as_str() {
                    "degree" => true,
                    "radian" => false,
                    _ => return Err(err(e, path, format!("attribute angle=\"{v}\": expected degree or radian"))),
                }
            }
            "eulerseq" => {
                c.eulerseq = orient::check_eulerseq(v)
                    .map_err(|o| err(e, path, format!("attribute eulerseq=\"{v}\": {}", describe(o))))?
            }
            "autolimits" => c.autolimits = boolean(e, path, k, v)?,
            "coordinate" if v == "local" => {}
            "coordinate" => return Err(err(e, path, format!("coordinate=\"{v}\" is not supported (only local)"))),
            "fusestatic" | "alignfree" if boolean(e, path, k, v)? => {
                return Err(err(e, path, format!("{k}=\"true\" changes the kinematic tree and is not supported")));
            }
            _ => {}
        }
    }
    Ok(())
}

pub(crate) fn compile(root: &Elem) -> Result<Model, MjcfError> {
    if root.tag != "mujoco" {
        return Err(err(root, &root.tag, format!("the root element must be <mujoco>, found <{}>", root.tag)));
    }
    let mut compiler = Compiler { degrees: true, eulerseq: *b"xyz", autolimits: true };
    // Compiler settings and defaults apply model-wide wherever they appear, so read them first.
    for e in root.children.iter().filter(|e| e.tag == "compiler") {
        read_compiler(&mut compiler, e, &join_path("", e))?;
    }
    let mut b = Builder {
        compiler,
        classes: HashMap::new(),
        bodies: vec![Body {
            name: Some("world".into()),
            parent: 0,
            pos: [0.0; 3],
            quat: IDENTITY,
            jnt_adr: 0,
            jnt_num: 0,
            mocap: false,
        }],
        body_joints: vec![Vec::new()],
        body_sites: vec![Vec::new()],
        body_names: HashSet::from(["world".to_owned()]),
        joint_names: HashSet::new(),
        site_names: HashSet::new(),
    };
    b.classes.insert("main".into(), ClassDefaults::default());
    for e in root.children.iter().filter(|e| e.tag == "default") {
        b.default_class(e, &join_path("", e), &ClassDefaults::default(), true)?;
    }
    for e in &root.children {
        let p = join_path("", e);
        match e.tag.as_str() {
            "worldbody" => {
                let cc = b.childclass(e, &p, "main")?;
                b.walk(e, &p, 0, &cc, NO_FRAME)?;
            }
            "compiler" | "default" => {}
            t if IGNORED_SECTIONS.contains(&t) => {}
            t => return Err(err(e, &p, format!("unknown element <{t}>"))),
        }
    }
    let mut model = finish(b);
    model.name = root.attr("model").map(str::to_owned);
    Ok(model)
}

fn finish(mut b: Builder) -> Model {
    let (mut joints, mut sites, mut qpos0) = (Vec::new(), Vec::new(), Vec::new());
    let (mut nq, mut nv) = (0, 0);
    for (id, (pending, body_sites)) in b.body_joints.drain(..).zip(b.body_sites.drain(..)).enumerate() {
        let body = &mut b.bodies[id];
        body.jnt_adr = joints.len();
        body.jnt_num = pending.len();
        for PendingJoint { mut joint, .. } in pending {
            joint.qpos_adr = nq;
            joint.dof_adr = nv;
            nq += joint.nq();
            nv += joint.nv();
            match joint.kind {
                JointType::Free => {
                    qpos0.extend_from_slice(&body.pos);
                    qpos0.extend_from_slice(&body.quat);
                }
                JointType::Ball => qpos0.extend_from_slice(&IDENTITY),
                _ => qpos0.push(joint.ref_),
            }
            joints.push(joint);
        }
        sites.extend(body_sites);
    }
    Model { name: None, bodies: b.bodies, joints, sites, nq, nv, qpos0 }
}
