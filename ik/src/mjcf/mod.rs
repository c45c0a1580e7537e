//! MJCF (MuJoCo XML) loader for the subset forward kinematics needs.
//!
//! The model is compiled to a flat kinematic tree laid out exactly like MuJoCo's `mjModel`:
//! bodies in depth-first order with the world as body 0, joints numbered by body and then
//! declaration order, sites likewise, and `qpos`/`qvel` addresses as MuJoCo assigns them.
//! Elements that do not affect kinematics (geoms, inertials, assets, actuators, tendons,
//! sensors, contact, options, visual…) are accepted and ignored; anything that would change
//! the kinematics in a way this loader does not reproduce is refused with an error that
//! names the element, its line and the problem.

pub mod orient;
mod parse;
mod tree;

pub use orient::{QuatWxyz, Vec3};
pub use parse::Resolver;

use std::sync::Arc;

/// A loading error: which element (path like `worldbody/body[pelvis]/joint[hip_r]`), where
/// (line, and file for included files), and what is wrong.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "{}{} (line {line}): {}",
    file.as_deref().map(|f| format!("{f}: ")).unwrap_or_default(),
    crate::text::escape_controls(path),
    crate::text::escape_controls(message)
)]
pub struct MjcfError {
    /// Element path from the root, each step `tag` or `tag[name]`.
    pub path: String,
    /// 1-based line of the element's start tag.
    pub line: u32,
    /// The file the element came from; `None` for text loaded from a string.
    pub file: Option<String>,
    /// What is wrong.
    pub message: String,
}

impl MjcfError {
    pub(crate) fn at(elem: &parse::Elem, path: &str, message: String) -> Self {
        MjcfError { path: path.to_owned(), line: elem.line, file: elem.file.as_deref().map(str::to_owned), message }
    }
}

/// Appends an element step to a path; the root element `mujoco` is left out.
pub(crate) fn join_path(parent: &str, e: &parse::Elem) -> String {
    if parent.is_empty() && e.tag == "mujoco" {
        return String::new();
    }
    let step = match e.attr("name").filter(|n| !n.is_empty()) {
        Some(n) => format!("{}[{}]", e.tag, crate::text::sanitize(n)),
        None => e.tag.clone(),
    };
    if parent.is_empty() {
        step
    } else {
        format!("{parent}/{step}")
    }
}

/// Joint kind, numbered as MuJoCo's `mjtJoint`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointType {
    /// 6-DOF floating joint: qpos = position (3) + quaternion w,x,y,z (4).
    Free = 0,
    /// 3-DOF rotation: qpos = quaternion w,x,y,z.
    Ball = 1,
    /// 1-DOF translation along `axis`.
    Slide = 2,
    /// 1-DOF rotation about `axis`.
    Hinge = 3,
}

impl JointType {
    /// Number of qpos entries (free 7, ball 4, hinge/slide 1).
    pub fn nq(self) -> usize {
        match self {
            JointType::Free => 7,
            JointType::Ball => 4,
            JointType::Slide | JointType::Hinge => 1,
        }
    }
    /// Number of velocity DOFs (free 6, ball 3, hinge/slide 1).
    pub fn nv(self) -> usize {
        match self {
            JointType::Free => 6,
            JointType::Ball => 3,
            JointType::Slide | JointType::Hinge => 1,
        }
    }
}

/// One body of the compiled tree.
#[derive(Debug, Clone, PartialEq)]
pub struct Body {
    /// Name (`"world"` for body 0); `None` when unnamed.
    pub name: Option<String>,
    /// Parent body index (0 for the world and its children).
    pub parent: usize,
    /// Position in the parent frame (enclosing `frame`s folded in).
    pub pos: Vec3,
    /// Unit orientation quaternion (w, x, y, z) relative to the parent.
    pub quat: QuatWxyz,
    /// First joint index of this body in [`Model::joints`].
    pub jnt_adr: usize,
    /// Number of joints of this body.
    pub jnt_num: usize,
    /// `mocap="true"`: FK takes its pose from mocap data instead of the tree.
    pub mocap: bool,
}

/// One joint of the compiled tree; angles in radians.
#[derive(Debug, Clone, PartialEq)]
pub struct Joint {
    /// Name; `None` when unnamed.
    pub name: Option<String>,
    /// Kind.
    pub kind: JointType,
    /// Body the joint moves.
    pub body: usize,
    /// Anchor in the body frame.
    pub pos: Vec3,
    /// Unit axis in the body frame ((0,0,1) for ball and free, as MuJoCo sets it).
    pub axis: Vec3,
    /// Reference value (qpos at which the body is in its model pose); hinge/slide only.
    pub ref_: f64,
    /// Range in qpos units: radians for a limited hinge, `[0, max angle]` for a ball. As in
    /// MuJoCo, the range of an unlimited joint is kept as written (no degree conversion).
    pub range: [f64; 2],
    /// Whether the joint is limited (after `limited="auto"` resolution).
    pub limited: bool,
    /// First qpos index.
    pub qpos_adr: usize,
    /// First velocity DOF index.
    pub dof_adr: usize,
}

impl Joint {
    /// qpos width.
    pub fn nq(&self) -> usize {
        self.kind.nq()
    }
    /// DOF width.
    pub fn nv(&self) -> usize {
        self.kind.nv()
    }
}

/// One site of the compiled tree.
#[derive(Debug, Clone, PartialEq)]
pub struct Site {
    /// Name; `None` when unnamed.
    pub name: Option<String>,
    /// Body the site is fixed to.
    pub body: usize,
    /// Position in the body frame.
    pub pos: Vec3,
    /// Unit orientation (w, x, y, z) in the body frame.
    pub quat: QuatWxyz,
}

/// A compiled MJCF model: the flat kinematic tree in MuJoCo's order.
#[derive(Debug, Clone, PartialEq)]
pub struct Model {
    /// `<mujoco model="…">`.
    pub name: Option<String>,
    /// Bodies, world first, depth-first.
    pub bodies: Vec<Body>,
    /// Joints in body order, then declaration order.
    pub joints: Vec<Joint>,
    /// Sites in body order, then declaration order.
    pub sites: Vec<Site>,
    /// Number of generalized coordinates.
    pub nq: usize,
    /// Number of velocity DOFs.
    pub nv: usize,
    /// Default pose (MuJoCo `qpos0`): `ref` for hinge/slide, identity for ball, the body's
    /// model pose for free joints.
    pub qpos0: Vec<f64>,
}

impl Model {
    /// Index of the body with this name.
    pub fn body_id(&self, name: &str) -> Option<usize> {
        self.bodies.iter().position(|b| b.name.as_deref() == Some(name))
    }
    /// Index of the joint with this name.
    pub fn joint_id(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name.as_deref() == Some(name))
    }
    /// Index of the site with this name.
    pub fn site_id(&self, name: &str) -> Option<usize> {
        self.sites.iter().position(|s| s.name.as_deref() == Some(name))
    }
    /// Joints of body `b`.
    pub fn body_joints(&self, b: usize) -> &[Joint] {
        let body = &self.bodies[b];
        &self.joints[body.jnt_adr..body.jnt_adr + body.jnt_num]
    }
}

/// Loads a model from MJCF text; any `<include>` is an error (there is no file system to
/// resolve it against — use [`from_str_with_resolver`] or [`from_file`]).
pub fn from_str(xml: &str) -> Result<Model, MjcfError> {
    load(xml, None, None)
}

impl std::str::FromStr for Model {
    type Err = MjcfError;
    /// Same as [`from_str`]: `<include>` is refused.
    fn from_str(xml: &str) -> Result<Model, MjcfError> {
        load(xml, None, None)
    }
}

/// Loads a model from MJCF text, fetching `<include file=…>` through `resolver`. The text
/// counts as lying in the current directory: the resolver is asked for the path as written,
/// then (for nested includes, if that fails) for it joined to the including file's directory.
pub fn from_str_with_resolver(xml: &str, resolver: &mut Resolver<'_>) -> Result<Model, MjcfError> {
    load(xml, None, Some(resolver))
}

/// Loads a model from a file; includes are looked up relative to the model file's directory,
/// then relative to the including file's, as MuJoCo does.
pub fn from_file(path: impl AsRef<std::path::Path>) -> Result<Model, MjcfError> {
    let path = path.as_ref().to_string_lossy().into_owned();
    let text = std::fs::read_to_string(&path).map_err(|e| MjcfError {
        path: String::new(),
        line: 0,
        file: Some(path.clone()),
        message: format!("cannot read model file: {e}"),
    })?;
    let mut read = |p: &str| std::fs::read_to_string(p).map_err(|e| e.to_string());
    load(&text, Some(Arc::from(path.as_str())), Some(&mut read))
}

fn load(xml: &str, file: Option<Arc<str>>, resolver: Option<&mut Resolver<'_>>) -> Result<Model, MjcfError> {
    let mut resolver = resolver;
    let main_dir = parse::dir_of(file.as_deref()).to_owned();
    let root = parse::parse_document(xml, file, &main_dir, &mut resolver, 0, 0)?;
    tree::compile(&root)
}
