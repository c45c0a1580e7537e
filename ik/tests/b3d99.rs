//! B3D-99: the committed MJCF is the table's output, and the model has the shape docs/b3d99.md states.

use b3d_ik::b3d99::{self, B3d99};

#[test]
fn committed_mjcf_matches_the_table() {
    let generated = b3d99::generate_mjcf();
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/data/b3d99.xml");
    if std::env::var_os("B3D_BLESS").is_some() {
        std::fs::write(path, &generated).unwrap();
        return;
    }
    let committed = std::fs::read_to_string(path).unwrap();
    assert!(committed == generated, "ik/data/b3d99.xml is stale: rerun with B3D_BLESS=1 and commit it");
    assert_eq!(b3d99::MJCF, generated, "rebuild: the embedded copy differs from the file");
}

#[test]
fn shape_is_as_specified() {
    let b = B3d99::get();
    let m = &b.model;
    assert_eq!((m.nq, m.nv), (b3d99::NQ, b3d99::NV));
    assert_eq!(m.nq, 99);
    assert_eq!(m.sites.len(), 102);
    assert_eq!(b.marker_names.len(), 102);
    assert_eq!(b.scale.ngroups(), 14);
    // The model's marker order (docs/b3d99.md#markers): MoVi 0–86, right then left fingertips, face.
    let expect = [
        (0, "backneck"),
        (4, "umbilicus"),
        (5, "lfronthead"),
        (35, "lbum"),
        (36, "rfronthead"),
        (52, "RHeel"),
        (66, "rbum"),
        (67, "Head"),
        (68, "mhip"),
        (69, "CHip"),
        (70, "Neck"),
        (71, "LAnkle"),
        (78, "LFoot"),
        (79, "RAnkle"),
        (86, "RFoot"),
        (87, "r_tip1"),
        (91, "r_tip5"),
        (92, "l_tip1"),
        (96, "l_tip5"),
        (97, "nose"),
        (98, "l_eye"),
        (99, "r_eye"),
        (100, "l_ear"),
        (101, "r_ear"),
    ];
    for (i, n) in expect {
        assert_eq!(b.marker_names[i], n, "marker {i}");
    }
    let mut sorted = b.marker_names.clone();
    sorted.sort();
    sorted.dedup();
    assert_eq!(sorted.len(), 102, "marker names are unique");
    // Markers sit on the bodies the MoVi table names (torso → thorax or a lumbar segment).
    let on = |marker: &str| {
        let s = b.marker_sites[b.marker(marker).unwrap()];
        m.bodies[m.sites[s].body].name.clone().unwrap()
    };
    for (marker, body) in [
        ("lasis", "pelvis"),
        ("rknem", "tibia_r"),
        ("lankm", "talus_l"),
        ("RHeel", "calcn_r"),
        ("LBigToe", "toes_l"),
        ("lelbm", "ulna_l"),
        ("rforearm", "radius_r"),
        ("lfin", "hand_l"),
        ("rupperarm", "humerus_r"),
        ("Head", "head"),
        ("Neck", "thorax"),
        ("r_tip1", "thumb_dist_r"),
        ("l_tip5", "little_dist_l"),
        ("nose", "head"),
    ] {
        assert_eq!(on(marker), body, "{marker}");
    }
    // Locked: knee rotation and adduction, both sides.
    let locked: Vec<String> = b
        .locked_qpos
        .iter()
        .map(|&a| m.joints.iter().find(|j| j.qpos_adr == a).unwrap().name.clone().unwrap())
        .collect();
    assert_eq!(locked, ["knee_rotation_r", "knee_adduction_r", "knee_rotation_l", "knee_adduction_l"]);
    // qpos layout of the module doc.
    for (joint, adr) in [
        ("root", 0),
        ("hip_r", 7),
        ("knee_angle_r", 11),
        ("ankle_angle_r", 14),
        ("subtalar_angle_r", 15),
        ("hip_l", 16),
        ("l5s1_extension", 25),
        ("l1l2_rotation", 39),
        ("neck_extension", 40),
        ("shoulder_r", 43),
        ("elbow_flex_r", 47),
        ("pro_sup_r", 48),
        ("wrist_flex_r", 49),
        ("thumb_cmc_flex_r", 51),
        ("little_dip_flex_r", 70),
        ("shoulder_l", 71),
        ("little_dip_flex_l", 98),
    ] {
        assert_eq!(b.qpos_of(joint), Some(adr), "{joint}");
    }
    // 14 groups: every body except the world is in exactly one segment group plus "overall".
    for body in 1..m.bodies.len() {
        let g = b.scale.groups_of(body);
        assert_eq!(g.len(), 2, "body {body}");
        assert!(g.contains(&13));
    }
    assert!(b.scale.groups_of(0).is_empty());
}

#[test]
fn neutral_pose_stands_on_the_floor_facing_x() {
    let b = B3d99::get();
    let out = b3d_ik::fk::forward(&b.model, &b.neutral(), &Default::default()).unwrap();
    let site = |n: &str| out.site_xpos[b.marker_sites[b.marker(n).unwrap()]];
    let lowest = out.site_xpos.iter().map(|p| p[2]).fold(f64::INFINITY, f64::min);
    assert!((0.0..0.06).contains(&lowest), "lowest marker at {lowest} m");
    let top = site("lfronthead")[2];
    assert!((1.6..1.85).contains(&top), "forehead at {top} m");
    // Subject faces +X, right side at −Y, symmetric.
    assert!(site("RBigToe")[0] > site("RHeel")[0] + 0.2);
    assert!(site("rasis")[1] < -0.1 && site("lasis")[1] > 0.1);
    let (r, l) = (site("r_tip3"), site("l_tip3"));
    assert!((r[0] - l[0]).abs() < 1e-12 && (r[1] + l[1]).abs() < 1e-12 && (r[2] - l[2]).abs() < 1e-12);
}

fn angle(b: &B3d99, q: &[f64], name: &str) -> f64 {
    let names = b3d_ik::angles::names();
    let i = names.iter().position(|n| n == name).unwrap();
    b3d_ik::angles::clinical_angles(b, q).unwrap()[i]
}

fn set_quat(q: &mut [f64], at: usize, v: [f64; 4]) {
    q[at..at + 4].copy_from_slice(&v);
}

#[test]
fn clinical_angles_read_as_clinicians_expect_on_both_sides() {
    use b3d_ik::mjcf::orient::{axis_angle, quat_mul_wxyz};
    let b = B3d99::get();
    let m = &b.model;
    let zxy = |a: f64, x: f64, c: f64| {
        quat_mul_wxyz(
            &quat_mul_wxyz(&axis_angle(&[0.0, 0.0, 1.0], a), &axis_angle(&[1.0, 0.0, 0.0], x)),
            &axis_angle(&[0.0, 1.0, 0.0], c),
        )
    };
    let mut q = b.neutral();
    let r = zxy(0.5, 0.15, 0.25);
    set_quat(&mut q, b.qpos_of("hip_r").unwrap(), r);
    set_quat(&mut q, b.qpos_of("hip_l").unwrap(), b3d_ik::angles::mirror(&r));
    q[b.qpos_of("knee_angle_r").unwrap()] = 1.1;
    q[b.qpos_of("elbow_flex_l").unwrap()] = 0.8;
    for side in ["r", "l"] {
        assert!((angle(b, &q, &format!("hip_flexion_{side}")) - 0.5).abs() < 1e-12);
        assert!((angle(b, &q, &format!("hip_adduction_{side}")) - 0.15).abs() < 1e-12);
        assert!((angle(b, &q, &format!("hip_rotation_{side}")) - 0.25).abs() < 1e-12);
    }
    assert!((angle(b, &q, "knee_flexion_r") - 1.1).abs() < 1e-12);
    assert!((angle(b, &q, "elbow_flexion_l") - 0.8).abs() < 1e-12);
    // Mirrored hips put the knees symmetrically: flexion forward (+X), adduction toward the midline.
    let out = b3d_ik::fk::forward(m, &q, &Default::default()).unwrap();
    let knee = |s: &str| out.xpos[m.body_id(&format!("tibia_{s}")).unwrap()];
    let hip = |s: &str| out.xpos[m.body_id(&format!("femur_{s}")).unwrap()];
    let (kr, kl) = (knee("r"), knee("l"));
    assert!((kr[0] - kl[0]).abs() < 1e-12 && (kr[1] + kl[1]).abs() < 1e-12 && (kr[2] - kl[2]).abs() < 1e-12);
    assert!(kr[0] > hip("r")[0] + 0.15, "hip flexion swings the knee forward");
    assert!(kr[1].abs() < hip("r")[1].abs(), "adduction brings the knee toward the midline");
    // Knee flexion 1.1 rad with the hip flexed 0.5: the shank leans 0.6 rad backward, so the
    // ankle is behind the knee.
    let ankle = out.xpos[m.body_id("talus_r").unwrap()];
    assert!(ankle[0] < kr[0] - 0.15, "ankle {ankle:?} knee {kr:?}");
    // Shoulder: raising the right arm sideways (about −X) reads as elevation in plane 0.
    let mut q = b.neutral();
    set_quat(&mut q, b.qpos_of("shoulder_r").unwrap(), axis_angle(&[1.0, 0.0, 0.0], -1.2));
    set_quat(&mut q, b.qpos_of("shoulder_l").unwrap(), b3d_ik::angles::mirror(&axis_angle(&[1.0, 0.0, 0.0], -1.2)));
    for side in ["r", "l"] {
        assert!(angle(b, &q, &format!("shoulder_elevation_plane_{side}")).abs() < 1e-9);
        assert!((angle(b, &q, &format!("shoulder_elevation_{side}")) - 1.2).abs() < 1e-9);
    }
    let out = b3d_ik::fk::forward(m, &q, &Default::default()).unwrap();
    let hand = out.xpos[m.body_id("hand_r").unwrap()];
    let shoulder = out.xpos[m.body_id("humerus_r").unwrap()];
    assert!(hand[1] < shoulder[1] - 0.3, "the right hand moves out to the right (−Y)");
    // Neutral: every angle zero.
    for (n, v) in b3d_ik::angles::names().iter().zip(b3d_ik::angles::clinical_angles(b, &b.neutral()).unwrap()) {
        assert!(v.abs() < 1e-12, "{n} = {v} at the neutral pose");
    }
}
