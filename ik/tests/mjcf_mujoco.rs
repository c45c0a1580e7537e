//! The loader against real MuJoCo: tools/fixtures/mujoco_model.py compiles every model in
//! tests/models/ with pip `mujoco` and stores the compiled tree in tests/fixtures/.

use b3d_ik::mjcf::{self, Model};
use serde_json::Value;
use std::path::Path;

const TOL: f64 = 1e-12;

fn arr(v: &Value, key: &str) -> Vec<Value> {
    v[key].as_array().unwrap_or_else(|| panic!("fixture lacks {key}")).clone()
}

fn ints(v: &Value, key: &str) -> Vec<i64> {
    arr(v, key).iter().map(|x| x.as_i64().unwrap()).collect()
}

fn floats(v: &Value, key: &str) -> Vec<f64> {
    arr(v, key).iter().map(|x| x.as_f64().unwrap()).collect()
}

fn matrix(v: &Value, key: &str) -> Vec<Vec<f64>> {
    arr(v, key).iter().map(|r| r.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect()).collect()
}

fn names(v: &Value, key: &str) -> Vec<Option<String>> {
    arr(v, key).iter().map(|x| x.as_str().map(str::to_owned)).collect()
}

/// Largest absolute difference between rows; panics past TOL so the failing field is named.
fn dev(what: &str, ours: &[Vec<f64>], theirs: &[Vec<f64>]) -> f64 {
    assert_eq!(ours.len(), theirs.len(), "{what}: count");
    let mut worst = 0.0f64;
    for (i, (a, b)) in ours.iter().zip(theirs).enumerate() {
        for (x, y) in a.iter().zip(b) {
            let d = (x - y).abs();
            assert!(d <= TOL, "{what}[{i}]: ours {a:?}, MuJoCo {b:?}");
            worst = worst.max(d);
        }
    }
    worst
}

fn compare(model: &str) -> f64 {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests");
    let m: Model = mjcf::from_file(dir.join("models").join(format!("{model}.xml"))).unwrap();
    let text = std::fs::read_to_string(dir.join("fixtures").join(format!("mjcf_{model}.json"))).unwrap();
    let f: Value = serde_json::from_str(&text).unwrap();

    assert_eq!(m.nq as i64, f["nq"].as_i64().unwrap(), "{model}: nq");
    assert_eq!(m.nv as i64, f["nv"].as_i64().unwrap(), "{model}: nv");
    let body_names: Vec<_> = m.bodies.iter().map(|b| b.name.clone()).collect();
    assert_eq!(body_names, names(&f, "body_names"), "{model}: body order");
    let parents: Vec<i64> = m.bodies.iter().map(|b| b.parent as i64).collect();
    assert_eq!(parents, ints(&f, "body_parentid"), "{model}: parents");
    // MuJoCo stores -1 as the joint address of a joint-less body.
    let jntadr: Vec<i64> = m.bodies.iter().map(|b| if b.jnt_num == 0 { -1 } else { b.jnt_adr as i64 }).collect();
    assert_eq!(jntadr, ints(&f, "body_jntadr"), "{model}: body_jntadr");
    assert_eq!(
        m.bodies.iter().map(|b| b.jnt_num as i64).collect::<Vec<_>>(),
        ints(&f, "body_jntnum"),
        "{model}: body_jntnum"
    );

    let mocap: Vec<bool> = ints(&f, "body_mocapid").iter().map(|&id| id >= 0).collect();
    assert_eq!(m.bodies.iter().map(|b| b.mocap).collect::<Vec<_>>(), mocap, "{model}: mocap");
    let jnames: Vec<_> = m.joints.iter().map(|j| j.name.clone()).collect();
    assert_eq!(jnames, names(&f, "jnt_names"), "{model}: joint order");
    let jtype: Vec<i64> = m.joints.iter().map(|j| j.kind as i64).collect();
    assert_eq!(jtype, ints(&f, "jnt_type"), "{model}: jnt_type");
    assert_eq!(
        m.joints.iter().map(|j| j.body as i64).collect::<Vec<_>>(),
        ints(&f, "jnt_bodyid"),
        "{model}: jnt_bodyid"
    );
    assert_eq!(
        m.joints.iter().map(|j| j.qpos_adr as i64).collect::<Vec<_>>(),
        ints(&f, "jnt_qposadr"),
        "{model}: jnt_qposadr"
    );
    assert_eq!(
        m.joints.iter().map(|j| j.dof_adr as i64).collect::<Vec<_>>(),
        ints(&f, "jnt_dofadr"),
        "{model}: jnt_dofadr"
    );
    assert_eq!(
        m.joints.iter().map(|j| j.limited as i64).collect::<Vec<_>>(),
        ints(&f, "jnt_limited"),
        "{model}: jnt_limited"
    );

    let snames: Vec<_> = m.sites.iter().map(|s| s.name.clone()).collect();
    assert_eq!(snames, names(&f, "site_names"), "{model}: site order");
    assert_eq!(
        m.sites.iter().map(|s| s.body as i64).collect::<Vec<_>>(),
        ints(&f, "site_bodyid"),
        "{model}: site_bodyid"
    );

    let mut worst = 0.0f64;
    worst = worst.max(dev(
        "body_pos",
        &m.bodies.iter().map(|b| b.pos.to_vec()).collect::<Vec<_>>(),
        &matrix(&f, "body_pos"),
    ));
    worst = worst.max(dev(
        "body_quat",
        &m.bodies.iter().map(|b| b.quat.to_vec()).collect::<Vec<_>>(),
        &matrix(&f, "body_quat"),
    ));
    worst =
        worst.max(dev("jnt_pos", &m.joints.iter().map(|j| j.pos.to_vec()).collect::<Vec<_>>(), &matrix(&f, "jnt_pos")));
    worst = worst.max(dev(
        "jnt_axis",
        &m.joints.iter().map(|j| j.axis.to_vec()).collect::<Vec<_>>(),
        &matrix(&f, "jnt_axis"),
    ));
    worst = worst.max(dev(
        "jnt_range",
        &m.joints.iter().map(|j| j.range.to_vec()).collect::<Vec<_>>(),
        &matrix(&f, "jnt_range"),
    ));
    worst = worst.max(dev("qpos0", std::slice::from_ref(&m.qpos0), &[floats(&f, "qpos0")]));
    worst = worst.max(dev(
        "site_pos",
        &m.sites.iter().map(|s| s.pos.to_vec()).collect::<Vec<_>>(),
        &matrix(&f, "site_pos"),
    ));
    worst = worst.max(dev(
        "site_quat",
        &m.sites.iter().map(|s| s.quat.to_vec()).collect::<Vec<_>>(),
        &matrix(&f, "site_quat"),
    ));
    println!("{model}: max deviation from MuJoCo {worst:e}");
    worst
}

macro_rules! fixture_tests {
    ($($name:ident),*) => {$(
        #[test]
        fn $name() {
            compare(stringify!($name));
        }
    )*};
}

fixture_tests!(
    classes,
    frames,
    include_main,
    joints,
    orient_degree,
    orient_mixed_seq,
    orient_radian_zyx,
    random_1,
    random_2,
    random_3,
    random_4,
    random_5,
    random_6,
    random_7,
    random_8
);
