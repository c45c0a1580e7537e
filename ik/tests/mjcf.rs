//! Hand-written MJCF models covering every feature the loader supports, with expected values
//! computed by hand, and one test per malformed-input case checking that the error names
//! the element, its line and the problem.

use b3d_ik::mjcf::{self, JointType, MjcfError, Model};
use std::f64::consts::{FRAC_1_SQRT_2 as R2, FRAC_PI_2, PI};

fn load(xml: &str) -> Model {
    mjcf::from_str(xml).unwrap_or_else(|e| panic!("{e}"))
}

fn close(what: &str, a: &[f64], b: &[f64]) {
    assert_eq!(a.len(), b.len(), "{what}");
    for (x, y) in a.iter().zip(b) {
        assert!((x - y).abs() < 1e-12, "{what}: {a:?} vs {b:?}");
    }
}

/// Body quaternion of the single body in `<worldbody><body {attrs}/>` under `compiler`.
fn body_quat(compiler: &str, attrs: &str) -> [f64; 4] {
    load(&format!("<mujoco><compiler {compiler}/><worldbody><body name=\"b\" {attrs}/></worldbody></mujoco>")).bodies[1]
        .quat
}

// ---------------------------------------------------------------- orientation syntaxes

#[test]
fn euler_degrees_default() {
    close("euler 90 0 0", &body_quat("", "euler=\"90 0 0\""), &[R2, R2, 0.0, 0.0]);
    close("euler 0 0 -90", &body_quat("", "euler=\"0 0 -90\""), &[R2, 0.0, 0.0, -R2]);
}

#[test]
fn euler_radian() {
    let q = body_quat("angle=\"radian\"", &format!("euler=\"0 {FRAC_PI_2} 0\""));
    close("euler radian", &q, &[R2, 0.0, R2, 0.0]);
}

#[test]
fn eulerseq_intrinsic_extrinsic_mixed() {
    // x 90° then z 90°. Intrinsic (moving axes): q = qx ⊗ qz; extrinsic (fixed): q = qz ⊗ qx.
    close("xyz", &body_quat("", "euler=\"90 0 90\""), &[0.5, 0.5, -0.5, 0.5]);
    close("XYZ", &body_quat("eulerseq=\"XYZ\"", "euler=\"90 0 90\""), &[0.5, 0.5, 0.5, 0.5]);
    // "zyx" 90 0 0 is 90° about z; "zXz" with only the middle angle is 90° about x.
    close("zyx", &body_quat("eulerseq=\"zyx\"", "euler=\"90 0 0\""), &[R2, 0.0, 0.0, R2]);
    close("zXz", &body_quat("eulerseq=\"zXz\"", "euler=\"0 90 0\""), &[R2, R2, 0.0, 0.0]);
    // Mixed: "xYz" 90 90 0 = qY ⊗ qx (fixed Y applied after the x rotation).
    let (c, s) = (R2, R2);
    let qy_qx = [c * c, c * s, s * c, -s * s];
    close("xYz", &body_quat("eulerseq=\"xYz\"", "euler=\"90 90 0\""), &qy_qx);
}

#[test]
fn axisangle_quat_xyaxes_zaxis() {
    close("axisangle", &body_quat("", "axisangle=\"0 0 2 90\""), &[R2, 0.0, 0.0, R2]);
    close(
        "axisangle radian",
        &body_quat("angle=\"radian\"", &format!("axisangle=\"1 0 0 {PI}\"")),
        &[0.0, 1.0, 0.0, 0.0],
    );
    close("quat normalised", &body_quat("", "quat=\"2 0 0 2\""), &[R2, 0.0, 0.0, R2]);
    close("xyaxes z90", &body_quat("", "xyaxes=\"0 1 0 -1 0 0\""), &[R2, 0.0, 0.0, R2]);
    // y is orthogonalised against x: (1,1,0) becomes (0,1,0).
    close("xyaxes skew", &body_quat("", "xyaxes=\"2 0 0 1 1 0\""), &[1.0, 0.0, 0.0, 0.0]);
    // +z onto +y: axis z × y = -x, 90°.
    close("zaxis y", &body_quat("", "zaxis=\"0 3 0\""), &[R2, -R2, 0.0, 0.0]);
    close("zaxis -z", &body_quat("", "zaxis=\"0 0 -1\""), &[0.0, 1.0, 0.0, 0.0]);
    close("zaxis z", &body_quat("", "zaxis=\"0 0 5\""), &[1.0, 0.0, 0.0, 0.0]);
}

// ---------------------------------------------------------------- classes, frames, includes

#[test]
fn nested_classes_childclass_and_override() {
    let m = load(
        r#"<mujoco>
  <default>
    <joint axis="0 1 0" range="-10 10"/>
    <site pos="0 0 1"/>
    <default class="a">
      <joint axis="1 0 0"/>
      <default class="b"><joint type="slide" range="-1 2"/><site euler="0 0 90"/></default>
    </default>
  </default>
  <worldbody>
    <body name="p">
      <joint name="j_main"/>
      <site name="s_main"/>
      <body name="c" childclass="b">
        <joint name="j_child"/>
        <joint name="j_override" class="a" axis="0 0 1"/>
        <site name="s_child"/>
        <site name="s_child_own" quat="1 0 0 0" pos="1 2 3"/>
        <body name="g"><joint name="j_grand"/></body>
      </body>
    </body>
  </worldbody>
</mujoco>"#,
    );
    let j = |n: &str| &m.joints[m.joint_id(n).unwrap()];
    assert_eq!(j("j_main").kind, JointType::Hinge);
    close("main axis", &j("j_main").axis, &[0.0, 1.0, 0.0]);
    close("main range (deg→rad)", &j("j_main").range, &[-10f64.to_radians(), 10f64.to_radians()]);
    assert!(j("j_main").limited);
    // class b inherits a's axis and main's range, overrides type and range (slide: no conversion).
    assert_eq!(j("j_child").kind, JointType::Slide);
    close("b axis", &j("j_child").axis, &[1.0, 0.0, 0.0]);
    close("b range", &j("j_child").range, &[-1.0, 2.0]);
    // childclass is inherited by descendants.
    assert_eq!(j("j_grand").kind, JointType::Slide);
    // explicit class wins over childclass; explicit attributes win over the class.
    assert_eq!(j("j_override").kind, JointType::Hinge);
    close("override axis", &j("j_override").axis, &[0.0, 0.0, 1.0]);
    let s = |n: &str| &m.sites[m.site_id(n).unwrap()];
    close("site main pos", &s("s_main").pos, &[0.0, 0.0, 1.0]);
    close("site class orientation", &s("s_child").quat, &[R2, 0.0, 0.0, R2]);
    close("site own orientation beats class", &s("s_child_own").quat, &[1.0, 0.0, 0.0, 0.0]);
    close("site own pos", &s("s_child_own").pos, &[1.0, 2.0, 3.0]);
}

#[test]
fn frame_folds_into_children() {
    let m = load(
        r#"<mujoco><worldbody>
  <frame pos="1 0 0" euler="0 0 90">
    <body name="b" pos="1 0 0"><joint/></body>
    <site name="s" pos="0 2 0"/>
    <frame pos="0 0 1"><body name="c"/></frame>
  </frame>
</worldbody></mujoco>"#,
    );
    close("body pos", &m.bodies[1].pos, &[1.0, 1.0, 0.0]);
    close("body quat", &m.bodies[1].quat, &[R2, 0.0, 0.0, R2]);
    close("site pos", &m.sites[0].pos, &[-1.0, 0.0, 0.0]);
    assert_eq!(m.sites[0].body, 0);
    close("nested frame", &m.bodies[2].pos, &[1.0, 0.0, 1.0]);
    close("nested frame quat", &m.bodies[2].quat, &[R2, 0.0, 0.0, R2]);
}

#[test]
fn include_through_resolver() {
    let main = r#"<mujoco><include file="parts/d.xml"/><worldbody><body name="b"><include file="parts/j.xml"/></body></worldbody></mujoco>"#;
    let mut asked = Vec::new();
    let mut resolve = |p: &str| -> Result<String, String> {
        asked.push(p.to_owned());
        match p {
            "parts/d.xml" => {
                Ok(r#"<mujoco><compiler angle="radian"/><default><joint axis="1 0 0"/></default></mujoco>"#.into())
            }
            "parts/j.xml" => {
                Ok(r#"<mujocoinclude><include file="k.xml"/><joint name="j" ref="0.5"/></mujocoinclude>"#.into())
            }
            "parts/k.xml" => Ok(r#"<mujoco><site name="s"/></mujoco>"#.into()),
            _ => Err("no such file".into()),
        }
    };
    let m = mjcf::from_str_with_resolver(main, &mut resolve).unwrap();
    // k.xml is looked up beside the top-level model first, then beside parts/j.xml.
    assert_eq!(asked, ["parts/d.xml", "parts/j.xml", "k.xml", "parts/k.xml"]);
    close("axis from included default", &m.joints[0].axis, &[1.0, 0.0, 0.0]);
    assert_eq!(m.joints[0].ref_, 0.5, "radian from included compiler");
    assert_eq!(m.sites[0].body, 1);
}

// ---------------------------------------------------------------- joints, addresses, order

#[test]
fn joint_table_addresses_and_qpos0() {
    let m = load(
        r#"<mujoco model="j"><worldbody>
  <body name="root" pos="1 2 3" euler="0 0 90">
    <freejoint name="free"/>
    <body name="multi" pos="0 0 -1">
      <joint name="h1" axis="0 0 2" ref="30" pos="0.1 0 0"/>
      <joint name="sl" type="slide" axis="0 1 0" ref="0.25"/>
      <joint name="ball" type="ball" range="0 45"/>
      <site name="m0"/>
      <body name="leaf"><joint name="h2" axis="1 0 0" range="-90 0"/><site name="l0"/></body>
      <site name="m1_after_child"/>
    </body>
  </body>
  <site name="w0"/>
</worldbody></mujoco>"#,
    );
    assert_eq!(m.name.as_deref(), Some("j"));
    assert_eq!((m.nq, m.nv), (7 + 1 + 1 + 4 + 1, 6 + 1 + 1 + 3 + 1));
    let kinds: Vec<_> = m.joints.iter().map(|j| j.kind).collect();
    assert_eq!(kinds, [JointType::Free, JointType::Hinge, JointType::Slide, JointType::Ball, JointType::Hinge]);
    let qadr: Vec<_> = m.joints.iter().map(|j| j.qpos_adr).collect();
    let dadr: Vec<_> = m.joints.iter().map(|j| j.dof_adr).collect();
    assert_eq!(qadr, [0, 7, 8, 9, 13]);
    assert_eq!(dadr, [0, 6, 7, 8, 11]);
    assert_eq!(m.joints.iter().map(|j| j.nq()).collect::<Vec<_>>(), [7, 1, 1, 4, 1]);
    let b = &m.bodies[2];
    assert_eq!((b.jnt_adr, b.jnt_num), (1, 3));
    assert_eq!(m.body_joints(2).iter().map(|j| j.name.as_deref().unwrap()).collect::<Vec<_>>(), ["h1", "sl", "ball"]);
    let h1 = &m.joints[1];
    close("h1 axis normalised", &h1.axis, &[0.0, 0.0, 1.0]);
    close("h1 pos", &h1.pos, &[0.1, 0.0, 0.0]);
    assert!((h1.ref_ - PI / 6.0).abs() < 1e-15);
    assert!(!h1.limited);
    close("ball axis", &m.joints[3].axis, &[0.0, 0.0, 1.0]);
    close("ball range", &m.joints[3].range, &[0.0, PI / 4.0]);
    assert!(m.joints[3].limited && m.joints[4].limited);
    let mut q0 = vec![1.0, 2.0, 3.0, R2, 0.0, 0.0, R2, PI / 6.0, 0.25, 1.0, 0.0, 0.0, 0.0, 0.0];
    q0.truncate(m.nq);
    close("qpos0", &m.qpos0, &q0);
    // Sites by body (world first), then declaration order.
    let sites: Vec<_> = m.sites.iter().map(|s| (s.name.as_deref().unwrap(), s.body)).collect();
    assert_eq!(sites, [("w0", 0), ("m0", 2), ("m1_after_child", 2), ("l0", 3)]);
    assert_eq!(m.bodies.iter().map(|b| b.parent).collect::<Vec<_>>(), [0, 0, 1, 2]);
    assert_eq!(m.body_id("world"), Some(0));
    assert_eq!(m.body_id("leaf"), Some(3));
}

#[test]
fn limited_auto_and_explicit() {
    let m = load(
        r#"<mujoco><worldbody><body>
  <joint name="a" range="0 1"/><joint name="b" range="1 0"/><joint name="c" range="-5 5" limited="false"/>
</body></worldbody></mujoco>"#,
    );
    assert!(m.joints[0].limited);
    assert!(!m.joints[1].limited, "auto: empty range is not a limit");
    assert!(!m.joints[2].limited);
    // MuJoCo leaves the range of an unlimited hinge unconverted.
    close("unlimited range", &m.joints[2].range, &[-5.0, 5.0]);
}

#[test]
fn ignored_sections_are_accepted() {
    let m = load(
        r#"<mujoco>
  <option timestep="0.01"/><size njmax="10"/><visual><quality shadowsize="0"/></visual>
  <asset><mesh name="m" file="nowhere.stl"/></asset>
  <worldbody><body name="b"><inertial pos="0 0 0" mass="1" diaginertia="1 1 1"/><geom type="mesh" mesh="m"/>
    <camera name="c"/><joint name="j"/></body><light/></worldbody>
  <contact/><equality/><tendon/><actuator><motor joint="j"/></actuator><sensor/><keyframe/>
</mujoco>"#,
    );
    assert_eq!((m.bodies.len(), m.nq), (2, 1));
}

#[test]
fn from_file_resolves_includes() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/models");
    let m = mjcf::from_file(dir.join("include_main.xml")).unwrap();
    assert_eq!(m.body_id("arm"), Some(2));
    assert_eq!(m.site_id("hand"), Some(0));
    assert_eq!(m.site_id("palm"), Some(1), "nested include found beside the including file");
    assert!((m.joints[1].ref_ - 0.2).abs() < 1e-15, "radian from the included compiler");
    close("axis from included default", &m.joints[1].axis, &[1.0, 0.0, 0.0]);
}

// ---------------------------------------------------------------- errors

fn fails(xml: &str) -> MjcfError {
    match mjcf::from_str(xml) {
        Ok(_) => panic!("loaded but should fail:\n{xml}"),
        Err(e) => e,
    }
}

/// Asserts the error's element path, line and that both the struct and the Display text
/// carry the problem.
fn check(e: &MjcfError, path: &str, line: u32, problem: &str) {
    assert_eq!(e.path, path, "{e}");
    assert_eq!(e.line, line, "{e}");
    assert!(e.message.contains(problem), "{e}");
    let text = e.to_string();
    assert!(text.contains(path) && text.contains(&format!("line {line}")) && text.contains(problem), "{text}");
}

const HEAD: &str = "<mujoco>\n<worldbody>\n<body name=\"pelvis\">\n";
const TAIL: &str = "\n</body>\n</worldbody>\n</mujoco>";

fn in_body(inner: &str) -> MjcfError {
    fails(&format!("{HEAD}{inner}{TAIL}"))
}

#[test]
fn error_bad_number() {
    check(
        &in_body("<joint name=\"hip_r\" axis=\"0 1 x\"/>"),
        "worldbody/body[pelvis]/joint[hip_r]",
        4,
        "\"x\" is not a finite number",
    );
    check(&in_body("<site name=\"s\" pos=\"0 nan 0\"/>"), "worldbody/body[pelvis]/site[s]", 4, "not a finite number");
}

#[test]
fn error_wrong_arity() {
    check(
        &in_body("<joint name=\"hip_r\" range=\"1 2 3\"/>"),
        "worldbody/body[pelvis]/joint[hip_r]",
        4,
        "expected 2 numbers, found 3",
    );
    check(
        &in_body("<body name=\"c\" quat=\"1 0 0\"/>"),
        "worldbody/body[pelvis]/body[c]",
        4,
        "expected 4 numbers, found 3",
    );
}

#[test]
fn error_unknown_joint_type() {
    check(
        &in_body("<joint name=\"hip_r\" type=\"spherical\"/>"),
        "worldbody/body[pelvis]/joint[hip_r]",
        4,
        "unknown joint type \"spherical\"",
    );
}

#[test]
fn error_unknown_class() {
    check(
        &in_body("<joint name=\"hip_r\" class=\"nope\"/>"),
        "worldbody/body[pelvis]/joint[hip_r]",
        4,
        "unknown default class \"nope\"",
    );
    check(
        &in_body("<body name=\"c\" childclass=\"nope\"/>"),
        "worldbody/body[pelvis]/body[c]",
        4,
        "unknown childclass \"nope\"",
    );
}

#[test]
fn error_zero_axis_and_zero_quat() {
    check(
        &in_body("<joint name=\"hip_r\" axis=\"0 0 0\"/>"),
        "worldbody/body[pelvis]/joint[hip_r]",
        4,
        "zero joint axis",
    );
    check(&in_body("<body quat=\"0 0 0 0\"/>"), "worldbody/body[pelvis]/body", 4, "zero-length quaternion");
    check(&in_body("<site axisangle=\"0 0 0 30\"/>"), "worldbody/body[pelvis]/site", 4, "zero-length axisangle axis");
    check(&in_body("<site xyaxes=\"1 0 0 2 0 0\"/>"), "worldbody/body[pelvis]/site", 4, "parallel");
    check(&in_body("<site zaxis=\"0 0 0\"/>"), "worldbody/body[pelvis]/site", 4, "zero-length zaxis");
}

#[test]
fn error_multiple_orientations() {
    check(
        &in_body("<body name=\"c\" euler=\"0 0 1\" quat=\"1 0 0 0\"/>"),
        "worldbody/body[pelvis]/body[c]",
        4,
        "multiple orientation specifiers",
    );
}

#[test]
fn error_compiler_options_that_change_kinematics() {
    let e = fails("<mujoco>\n<compiler coordinate=\"global\"/>\n</mujoco>");
    check(&e, "compiler", 2, "coordinate=\"global\" is not supported");
    check(&fails("<mujoco>\n\n<compiler fusestatic=\"true\"/></mujoco>"), "compiler", 3, "fusestatic=\"true\"");
    check(&fails("<mujoco><compiler alignfree=\"true\"/></mujoco>"), "compiler", 1, "alignfree=\"true\"");
    check(&fails("<mujoco><compiler angle=\"grad\"/></mujoco>"), "compiler", 1, "expected degree or radian");
    check(&fails("<mujoco><compiler eulerseq=\"xyw\"/></mujoco>"), "compiler", 1, "eulerseq must be three of xyzXYZ");
}

#[test]
fn error_joint_rules() {
    check(
        &fails("<mujoco>\n<worldbody>\n<joint name=\"j\"/></worldbody></mujoco>"),
        "worldbody/joint[j]",
        3,
        "not allowed in worldbody",
    );
    check(
        &in_body("<joint type=\"ball\"/>\n<joint name=\"after\"/>"),
        "worldbody/body[pelvis]/joint[after]",
        5,
        "may not follow a ball joint",
    );
    check(
        &in_body("<freejoint name=\"f\"/>\n<joint name=\"h\"/>"),
        "worldbody/body[pelvis]/joint[h]",
        5,
        "more than 6 DOFs",
    );
    check(
        &in_body("<body name=\"c\">\n<freejoint name=\"f\"/></body>"),
        "worldbody/body[pelvis]/body[c]/freejoint[f]",
        5,
        "top-level body",
    );
    check(
        &in_body("<joint name=\"b\" type=\"ball\" range=\"10 20\"/>"),
        "worldbody/body[pelvis]/joint[b]",
        4,
        "range[0] must be 0",
    );
    check(
        &in_body("<joint name=\"h\" range=\"2 1\" limited=\"true\"/>"),
        "worldbody/body[pelvis]/joint[h]",
        4,
        "range[0] must be smaller than range[1]",
    );
    check(
        &fails("<mujoco><worldbody><body>\n<body name=\"m\" mocap=\"true\"/></body></worldbody></mujoco>"),
        "worldbody/body/body[m]",
        2,
        "mocap body must be a joint-less child of worldbody",
    );
    check(
        &in_body("<joint name=\"h\" limited=\"maybe\"/>"),
        "worldbody/body[pelvis]/joint[h]",
        4,
        "expected true, false or auto",
    );
    let e = fails("<mujoco><compiler autolimits=\"false\"/>\n<worldbody><body><joint name=\"h\" range=\"0 1\"/></body></worldbody></mujoco>");
    check(&e, "worldbody/body/joint[h]", 2, "autolimits is \"false\"");
}

#[test]
fn error_names_and_defaults() {
    check(
        &in_body("<site name=\"s\"/>\n<site name=\"s\"/>"),
        "worldbody/body[pelvis]/site[s]",
        5,
        "repeated site name \"s\"",
    );
    check(&in_body("<body name=\"pelvis\"/>"), "worldbody/body[pelvis]/body[pelvis]", 4, "repeated body name");
    check(
        &fails("<mujoco>\n<default>\n<default><joint/></default></default></mujoco>"),
        "default/default",
        3,
        "needs a class attribute",
    );
    check(&fails("<mujoco>\n<default class=\"x\"/></mujoco>"), "default", 2, "cannot be renamed");
    let e = fails("<mujoco><default><default class=\"a\"/>\n<default class=\"a\"/></default></mujoco>");
    check(&e, "default/default", 2, "repeated default class \"a\"");
}

#[test]
fn error_unknown_and_unsupported_elements() {
    check(&in_body("<bogus/>"), "worldbody/body[pelvis]/bogus", 4, "unknown element <bogus>");
    check(&in_body("<composite type=\"grid\"/>"), "worldbody/body[pelvis]/composite", 4, "not supported");
    check(&in_body("<replicate count=\"2\"/>"), "worldbody/body[pelvis]/replicate", 4, "not supported");
    check(
        &in_body("<site name=\"s\" fromto=\"0 0 0 1 0 0\"/>"),
        "worldbody/body[pelvis]/site[s]",
        4,
        "fromto is not supported",
    );
    check(&fails("<mujoco>\n<worldbodyy/></mujoco>"), "worldbodyy", 2, "unknown element <worldbodyy>");
    check(&fails("<robot/>"), "robot", 1, "root element must be <mujoco>");
}

#[test]
fn error_xml_syntax_gives_line() {
    let e = fails("<mujoco>\n<worldbody>\n<body name=\"a\">\n</worldbody></mujoco>");
    assert_eq!(e.line, 4, "{e}");
    assert!(e.message.contains("XML syntax error"), "{e}");
}

#[test]
fn error_include_without_resolver() {
    let e = fails("<mujoco>\n<worldbody>\n<include file=\"legs.xml\"/></worldbody></mujoco>");
    check(&e, "worldbody/include", 3, "without an include resolver");
}

#[test]
fn error_in_included_file_names_that_file() {
    let mut resolve = |p: &str| -> Result<String, String> {
        match p {
            "legs.xml" => {
                Ok("<mujoco>\n<body name=\"thigh\">\n<joint name=\"hip\" type=\"cardan\"/></body></mujoco>".into())
            }
            _ => Err("no such file".into()),
        }
    };
    let e = mjcf::from_str_with_resolver(
        "<mujoco><worldbody><include file=\"legs.xml\"/></worldbody></mujoco>",
        &mut resolve,
    )
    .unwrap_err();
    check(&e, "worldbody/body[thigh]/joint[hip]", 3, "unknown joint type \"cardan\"");
    assert_eq!(e.file.as_deref(), Some("legs.xml"));
    assert!(e.to_string().starts_with("legs.xml: "), "{e}");
    let e = mjcf::from_str_with_resolver(
        "<mujoco><worldbody><include file=\"arms.xml\"/></worldbody></mujoco>",
        &mut resolve,
    )
    .unwrap_err();
    check(&e, "worldbody/include", 1, "cannot read included file \"arms.xml\": no such file");
    assert_eq!("<mujoco><include file=\"x.xml\"/></mujoco>".parse::<Model>().unwrap_err().path, "include");
}
