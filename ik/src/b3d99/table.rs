//! The documented table B3D-99 is generated from: segments, joints, marker sites.
//!
//! Frames follow OpenSim (inside every body: +Y up along the segment, +X anterior, +Z to the
//! subject's right); the pelvis is rotated +90° about world X so world Z is up and the subject
//! faces world +X. Every body quaternion other than the pelvis's is the identity, so at the
//! neutral pose (all hinges 0, balls identity) every body frame is parallel to the pelvis's and
//! the subject stands in the anatomical position (palms forward, thumbs lateral).
//!
//! Geometry (metres, for a 1.75 m / 75 kg adult):
//! - pelvis, feet, torso→head/shoulder and arm offsets: the OpenSim Rajagopal (2015) skeleton as
//!   used by the public PBL MuJoCo humanoid (docs/b3d99.md#where-the-geometry-comes-from);
//! - thigh and shank: Winter's segment fractions of stature (0.245 H, 0.246 H), split as
//!   0.41 m / 0.42 m so the pelvis height 0.975 m leaves the sole at about ground level;
//! - lumbar spine: the L5/S1→T12/L1 span (0.186 m) split over five levels of 40, 38, 37, 36,
//!   35 mm (vertebral body + disc heights, largest at L5), with a lordotic anterior bulge that
//!   peaks at L3 and returns to the line of L5/S1 at T12/L1;
//! - hand: hand length 0.19 m with Buchholz et al. (1992) metacarpal and phalanx lengths as
//!   fractions of hand length.
//!
//! Left-side entries are generated from the right-side ones by mirroring through the sagittal
//! plane: positions (x, y, z) → (x, y, −z), rotation axes (x, y, z) → (−x, −y, z) (an axis is a
//! pseudo-vector), so a positive angle means the same clinical motion on both sides.

/// Which side of the body an entry describes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Side {
    /// On the midline (pelvis, spine, head).
    Mid,
    /// Right side as written; the left entry is its mirror image.
    Both,
}

/// Scale groups (docs/b3d99.md#scale-groups), in the order of the 14 group values δ.
pub const GROUPS: [&str; 14] = [
    "trunk",
    "thigh_r",
    "thigh_l",
    "shank_r",
    "shank_l",
    "foot_r",
    "foot_l",
    "upper_arm_r",
    "upper_arm_l",
    "forearm_r",
    "forearm_l",
    "hand_r",
    "hand_l",
    "overall",
];

/// Segment families that decide a body's scale group (right group; the left one follows it).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Group {
    /// Pelvis, lumbar segments, thorax, head.
    Trunk,
    /// Femur.
    Thigh,
    /// Tibia.
    Shank,
    /// Talus, calcaneus, toes.
    Foot,
    /// Humerus.
    UpperArm,
    /// Ulna, radius.
    Forearm,
    /// Hand and finger bodies.
    Hand,
}

impl Group {
    /// Index into [`GROUPS`] for a body on side `right` (midline bodies are trunk).
    pub fn index(self, right: bool) -> usize {
        let side = usize::from(!right);
        match self {
            Group::Trunk => 0,
            Group::Thigh => 1 + side,
            Group::Shank => 3 + side,
            Group::Foot => 5 + side,
            Group::UpperArm => 7 + side,
            Group::Forearm => 9 + side,
            Group::Hand => 11 + side,
        }
    }
}

/// A hinge joint: name stem, axis in the child body frame, range (rad), locked at 0 by default.
#[derive(Debug, Clone, Copy)]
pub struct HingeSpec {
    /// Name without the side suffix.
    pub name: &'static str,
    /// Axis (right side), normalised by the MJCF compiler.
    pub axis: [f64; 3],
    /// Range in radians; positive values follow the sign convention in the joint's doc.
    pub range: [f64; 2],
    /// Present in the model but held at 0 unless the caller frees it (knee rotation and
    /// varus/valgus, the B3D paper, Methods).
    pub locked: bool,
}

/// A hinge with its range given in degrees (stored in radians).
const fn h(name: &'static str, axis: [f64; 3], lo_deg: f64, hi_deg: f64) -> HingeSpec {
    HingeSpec { name, axis, range: [lo_deg.to_radians(), hi_deg.to_radians()], locked: false }
}

/// A hinge present in the model but held at 0 by default; range in degrees.
const fn locked(name: &'static str, axis: [f64; 3], lo_deg: f64, hi_deg: f64) -> HingeSpec {
    HingeSpec { name, axis, range: [lo_deg.to_radians(), hi_deg.to_radians()], locked: true }
}

const X: [f64; 3] = [1.0, 0.0, 0.0];
const Y: [f64; 3] = [0.0, 1.0, 0.0];
const Z: [f64; 3] = [0.0, 0.0, 1.0];
const NEG_Z: [f64; 3] = [0.0, 0.0, -1.0];

/// Hand length (m) the hand rows are sized from.
pub const HAND_LENGTH: f64 = 0.19;
/// Buchholz et al. (1992) segment lengths as fractions of hand length, fingers thumb..little:
/// metacarpal, proximal, middle (thumb: none), distal.
pub const BUCHHOLZ: [[f64; 4]; 5] = [
    [0.251, 0.196, 0.0, 0.158],
    [0.374, 0.245, 0.143, 0.097],
    [0.373, 0.266, 0.170, 0.108],
    [0.336, 0.244, 0.165, 0.107],
    [0.295, 0.204, 0.117, 0.093],
];
/// Distance (m) from the wrist centre to the metacarpal bases.
pub const CARPUS: f64 = 0.025;
/// Thumb ray direction in the hand frame at the neutral pose (distal, lateral, palmar).
pub const THUMB_DIR: [f64; 3] = [0.3, -0.75, 0.55];
/// Thumb CMC joint in the hand frame.
pub const THUMB_CMC: [f64; 3] = [0.015, -0.025, 0.022];
/// Lateral (Z) position of the index..little MCP joints in the right hand frame.
pub const MCP_Z: [f64; 4] = [0.025, 0.005, -0.013, -0.030];
/// Palmar (X) offset of the MCP joints from the wrist line.
pub const MCP_X: f64 = 0.005;

/// Finger names, thumb first, as used in body and joint names.
pub const FINGERS: [&str; 5] = ["thumb", "index", "middle", "ring", "little"];

/// Heights (m) of the five lumbar levels from L5/S1 up, and the anterior (X) step of each.
pub const LUMBAR_HEIGHT: [f64; 5] = [0.040, 0.038, 0.037, 0.036, 0.035];
/// Anterior step of each level's origin from the one below (lordosis peaking at L3).
pub const LUMBAR_X: [f64; 5] = [0.010, 0.006, 0.0, -0.006, -0.010];

/// Where L5/S1 sits in the pelvis frame (the public lumbar joint).
pub const L5S1: [f64; 3] = [-0.10282, 0.08322, 0.0];
/// Neck joint above L5/S1 and shoulder centre relative to L5/S1 (the public torso frame).
pub const NECK_FROM_L5S1: [f64; 3] = [0.0, 0.54146, 0.0];
/// Right shoulder centre relative to L5/S1.
pub const SHOULDER_FROM_L5S1: [f64; 3] = [0.0034, 0.40024, 0.18315];

/// Ranges below are in degrees; the comments give the clinical sense of +.
const LUMBAR_LEVEL: [HingeSpec; 3] = [
    // + extension (trunk tilts posterior), −12°..+7° per level.
    h("extension", Z, -12.0, 7.0),
    // + bending to the right, ±8° per level.
    h("bending", X, -8.0, 8.0),
    // + axial rotation to the left (about +Y), ±4° per level.
    h("rotation", Y, -4.0, 4.0),
];

/// The five lumbar levels' joint-name stems, bottom up.
pub const LUMBAR_LEVELS: [&str; 5] = ["l5s1", "l4l5", "l3l4", "l2l3", "l1l2"];

const NECK: [HingeSpec; 3] = [
    // + extension, −50°..+60°.
    h("neck_extension", Z, -50.0, 60.0),
    // + bending to the right, ±45°.
    h("neck_bending", X, -45.0, 45.0),
    // + rotation to the left, ±80°.
    h("neck_rotation", Y, -80.0, 80.0),
];

const KNEE: [HingeSpec; 3] = [
    // + flexion (about −Z, so the shank swings posterior), −10°..+160°.
    h("knee_angle", NEG_Z, -10.0, 160.0),
    // + internal rotation, ±30°; locked at 0 by default.
    locked("knee_rotation", Y, -30.0, 30.0),
    // + adduction (varus), ±10°; locked at 0 by default.
    locked("knee_adduction", X, -10.0, 10.0),
];

// + dorsiflexion, −50° (plantarflexion)..+30°, about the oblique talocrural axis.
const ANKLE: [HingeSpec; 1] = [h("ankle_angle", [-0.105014, -0.174022, 0.979126], -50.0, 30.0)];
// + inversion, ±25°, about the oblique subtalar axis.
const SUBTALAR: [HingeSpec; 1] = [h("subtalar_angle", [0.78718, 0.604747, -0.120949], -25.0, 25.0)];
// + flexion, −5°..+150°.
const ELBOW: [HingeSpec; 1] = [h("elbow_flex", [0.226047, 0.022269, 0.973862], -5.0, 150.0)];
// + pronation (from the supinated anatomical position), −20°..+160°.
const PRO_SUP: [HingeSpec; 1] = [h("pro_sup", [0.056398, 0.998406, 0.001952], -20.0, 160.0)];
const WRIST: [HingeSpec; 2] = [
    // + flexion (palmar), ±70°.
    h("wrist_flex", Z, -70.0, 70.0),
    // + ulnar deviation, −25° (radial)..+35°.
    h("wrist_dev", X, -25.0, 35.0),
];
const THUMB_CMC_J: [HingeSpec; 2] = [
    // + flexion across the palm, −20°..+50°.
    h("thumb_cmc_flex", X, -20.0, 50.0),
    // + palmar abduction, −10°..+60°.
    h("thumb_cmc_abd", Z, -10.0, 60.0),
];
// + flexion, 0°..+60°.
const THUMB_MCP: [HingeSpec; 1] = [h("thumb_mcp_flex", X, 0.0, 60.0)];
// + flexion, −10°..+80°.
const THUMB_IP: [HingeSpec; 1] = [h("thumb_ip_flex", X, -10.0, 80.0)];

macro_rules! finger {
    ($f:literal) => {
        (
            [
                // + flexion toward the palm, −20°..+90°.
                h(concat!($f, "_mcp_flex"), Z, -20.0, 90.0),
                // + deviation toward the ulnar (little-finger) side, ±20°.
                h(concat!($f, "_mcp_abd"), X, -20.0, 20.0),
            ],
            // PIP: + flexion, 0°..+110°.
            [h(concat!($f, "_pip_flex"), Z, 0.0, 110.0)],
            // DIP: + flexion, 0°..+80°.
            [h(concat!($f, "_dip_flex"), Z, 0.0, 80.0)],
        )
    };
}

const INDEX: ([HingeSpec; 2], [HingeSpec; 1], [HingeSpec; 1]) = finger!("index");
const MIDDLE: ([HingeSpec; 2], [HingeSpec; 1], [HingeSpec; 1]) = finger!("middle");
const RING: ([HingeSpec; 2], [HingeSpec; 1], [HingeSpec; 1]) = finger!("ring");
const LITTLE: ([HingeSpec; 2], [HingeSpec; 1], [HingeSpec; 1]) = finger!("little");

/// Hinges of the three finger bodies (proximal, middle, distal) of index..little.
pub fn finger_joints(i: usize) -> [&'static [HingeSpec]; 3] {
    let f = match i {
        0 => &INDEX,
        1 => &MIDDLE,
        2 => &RING,
        _ => &LITTLE,
    };
    [&f.0, &f.1, &f.2]
}

/// Hinges of the three thumb bodies (metacarpal, proximal, distal).
pub fn thumb_joints() -> [&'static [HingeSpec]; 3] {
    [&THUMB_CMC_J, &THUMB_MCP, &THUMB_IP]
}

/// Hip cone limit (rad): 120°.
pub const HIP_CONE: f64 = 120f64.to_radians();
/// Shoulder cone limit (rad): 175°.
pub const SHOULDER_CONE: f64 = 175f64.to_radians();

/// Joints of the body `name` outside the generated spine/hand rows.
pub fn fixed_joint(name: &str) -> Option<&'static [HingeSpec]> {
    Some(match name {
        "tibia" => &KNEE,
        "talus" => &ANKLE,
        "calcn" => &SUBTALAR,
        "ulna" => &ELBOW,
        "radius" => &PRO_SUP,
        "hand" => &WRIST,
        "head" => &NECK,
        _ => return None,
    })
}

/// Hinges of one lumbar level.
pub fn lumbar_level() -> &'static [HingeSpec; 3] {
    &LUMBAR_LEVEL
}

/// A marker site of the table: name, body (with side suffix when paired), position in that
/// body's frame (left-side markers are written for the left body directly).
#[derive(Debug, Clone, Copy)]
pub struct MarkerSpec {
    /// Site name.
    pub name: &'static str,
    /// Body name, full (e.g. `femur_l`).
    pub body: &'static str,
    /// Position in the body frame (m).
    pub pos: [f64; 3],
}

const fn m(name: &'static str, body: &'static str, x: f64, y: f64, z: f64) -> MarkerSpec {
    MarkerSpec { name, body, pos: [x, y, z] }
}

/// Markers 0–4: the midline trunk markers of BML-MoVi.
pub const MIDLINE_MARKERS: [MarkerSpec; 5] = [
    m("backneck", "thorax", -0.060, 0.290, 0.0),   // C7 spinous process
    m("upperback", "thorax", -0.085, 0.120, 0.0),  // T8–T10 spinous processes
    m("clavicle", "thorax", 0.070, 0.250, 0.0),    // jugular notch
    m("sternum", "thorax", 0.115, 0.090, 0.0),     // xiphoid process
    m("umbilicus", "lumbar3", 0.117, -0.051, 0.0), // navel, at the L3/L4 level
];

/// Markers 5–35: the left-side skin markers of BML-MoVi in their order (right side 36–66 is
/// their mirror with `l`→`r`).
pub const LEFT_MARKERS: [MarkerSpec; 31] = [
    m("lfronthead", "head", 0.085, 0.160, -0.045),
    m("lbackhead", "head", -0.090, 0.130, -0.050),
    m("lback", "thorax", -0.085, 0.230, -0.060), // beside the spine, top of scapula
    m("lshom", "thorax", 0.000, 0.255, -0.195),  // acromion
    m("lupperarm", "humerus_l", 0.000, -0.150, -0.045), // lateral mid upper arm
    m("lelbm", "ulna_l", 0.000, 0.005, -0.035),  // lateral epicondyle
    m("lforearm", "radius_l", 0.020, -0.130, -0.030), // forearm shaft
    m("lwrithumbside", "hand_l", 0.005, -0.010, -0.030), // radial styloid
    m("lwripinkieside", "hand_l", -0.005, -0.010, 0.025), // ulnar styloid
    m("lfin", "hand_l", -0.015, -0.085, 0.020),  // dorsum, 4th/5th knuckles
    m("lasis", "pelvis", -0.022, -0.002, -0.144), // anterior superior iliac spine
    m("lpsis", "pelvis", -0.155, 0.025, -0.045), // posterior superior iliac spine
    m("lfrontthigh", "femur_l", 0.070, -0.210, -0.010), // anterior mid thigh
    m("lthigh", "femur_l", -0.010, -0.070, -0.090), // greater trochanter region
    m("lknem", "tibia_l", 0.000, 0.000, -0.050), // lateral knee
    m("lankm", "talus_l", -0.010, -0.010, -0.040), // lateral malleolus
    m("LHeel", "calcn_l", -0.015, 0.030, 0.000), // posterior heel
    m("lfifthmetatarsal", "calcn_l", 0.150, 0.005, -0.045),
    m("LBigToe", "toes_l", 0.055, 0.005, 0.025),
    m("lcheek", "head", 0.075, 0.050, -0.055),
    m("lbreast", "thorax", 0.130, 0.160, -0.090),  // pectoral
    m("lelbinner", "ulna_l", 0.000, 0.005, 0.045), // medial epicondyle
    m("lwaist", "lumbar3", 0.027, -0.041, -0.150), // flank above the iliac crest
    m("lthumb", "hand_l", 0.020, -0.060, -0.045),  // thumb ray (on the hand, as in MoVi)
    m("lfrontinnerthigh", "femur_l", 0.050, -0.300, 0.040),
    m("linnerknee", "tibia_l", 0.000, 0.000, 0.050), // medial knee
    m("lshin", "tibia_l", 0.045, -0.170, -0.010),    // antero-lateral tibia
    m("lfirstmetatarsal", "calcn_l", 0.170, 0.010, 0.035),
    m("lfourthtoe", "toes_l", 0.035, 0.000, -0.030),
    m("lscapula", "thorax", -0.100, 0.170, -0.100),
    m("lbum", "pelvis", -0.160, -0.090, -0.090), // buttock
];

/// Markers 67–70: midline virtual points.
pub const VIRTUAL_MIDLINE: [MarkerSpec; 4] = [
    m("Head", "head", 0.020, 0.100, 0.0),         // head centre
    m("mhip", "pelvis", -0.07219, -0.06749, 0.0), // midway between the hip centres
    m("CHip", "pelvis", -0.089, 0.012, 0.0),      // pelvis centre (ASIS/PSIS centroid)
    m("Neck", "thorax", 0.000, 0.300, 0.0),       // neck base
];

/// Markers 71–78: left virtual joint centres (79–86: right mirror, `L`→`R`).
pub const LEFT_VIRTUAL: [MarkerSpec; 8] = [
    m("LAnkle", "talus_l", 0.0, 0.0, 0.0),
    m("LElbow", "ulna_l", 0.0, 0.0, 0.0),
    m("LHip", "pelvis", -0.07219, -0.06749, -0.08526),
    m("LHand", "hand_l", 0.0, -0.075, 0.0), // mid palm
    m("LKnee", "tibia_l", 0.0, 0.0, 0.0),
    m("LShoulder", "humerus_l", 0.0, 0.0, 0.0),
    m("LWrist", "hand_l", 0.0, 0.0, 0.0),
    m("LFoot", "calcn_l", 0.170, 0.0, -0.005), // forefoot end of the foot segment
];

/// Markers 97–101: face.
pub const FACE: [MarkerSpec; 5] = [
    m("nose", "head", 0.100, 0.075, 0.0),
    m("l_eye", "head", 0.080, 0.110, -0.032),
    m("r_eye", "head", 0.080, 0.110, 0.032),
    m("l_ear", "head", -0.005, 0.095, -0.072),
    m("r_ear", "head", -0.005, 0.095, 0.072),
];

/// A segment of the leg/arm chains and the torso: name stem, parent stem, origin in the parent
/// frame (right side), scale group, mass (kg, for MuJoCo's compiler only) and drawn radius (m).
pub type Segment = (&'static str, &'static str, [f64; 3], Group, f64, f64);

/// Pelvis origin in the world at the neutral pose (and qpos0 of the root).
pub const PELVIS_HEIGHT: f64 = 0.975;
/// Leg segments (right side), proximal to distal.
pub const LEG: [Segment; 5] = [
    ("femur", "pelvis", [-0.07219, -0.06749, 0.08526], Group::Thigh, 9.3, 0.06),
    ("tibia", "femur", [-0.0045, -0.41, 0.0], Group::Shank, 3.7, 0.045),
    ("talus", "tibia", [0.0, -0.42, 0.0], Group::Foot, 0.1, 0.03),
    ("calcn", "talus", [-0.05446, -0.04684, 0.00884], Group::Foot, 1.0, 0.03),
    ("toes", "calcn", [0.19052, -0.00213, 0.00115], Group::Foot, 0.2, 0.02),
];
/// Arm segments (right side) down to the hand; the humerus origin is set from
/// [`SHOULDER_FROM_L5S1`] relative to the thorax.
pub const ARM: [Segment; 4] = [
    ("humerus", "thorax", [0.0, 0.0, 0.0], Group::UpperArm, 2.0, 0.04),
    ("ulna", "humerus", [0.01544, -0.3363, -0.01127], Group::Forearm, 0.6, 0.03),
    ("radius", "ulna", [-0.00746, -0.01442, 0.02891], Group::Forearm, 0.6, 0.025),
    ("hand", "radius", [-0.00975, -0.26138, 0.01508], Group::Hand, 0.4, 0.025),
];
/// Masses (kg) of the pelvis, each lumbar segment, thorax, head, and each finger segment.
pub const TRUNK_MASS: [f64; 4] = [11.8, 2.0, 16.0, 5.5];
/// Mass (kg) of one finger segment.
pub const PHALANX_MASS: f64 = 0.02;
