//! B3D-99: the committed MJCF is the table's output, and the model has the specified shape.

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
    // Spec §A.2 order: MoVi 0–86, right then left fingertips, face.
    let expect = [
        (0, "backneck"), (4, "umbilicus"), (5, "lfronthead"), (35, "lbum"), (36, "rfronthead"),
        (52, "RHeel"), (66, "rbum"), (67, "Head"), (68, "mhip"), (69, "CHip"), (70, "Neck"),
        (71, "LAnkle"), (78, "LFoot"), (79, "RAnkle"), (86, "RFoot"), (87, "r_tip1"), (91, "r_tip5"),
        (92, "l_tip1"), (96, "l_tip5"), (97, "nose"), (98, "l_eye"), (99, "r_eye"), (100, "l_ear"), (101, "r_ear"),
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
        ("lasis", "pelvis"), ("rknem", "tibia_r"), ("lankm", "talus_l"), ("RHeel", "calcn_r"), ("LBigToe", "toes_l"),
        ("lelbm", "ulna_l"), ("rforearm", "radius_r"), ("lfin", "hand_l"), ("rupperarm", "humerus_r"),
        ("Head", "head"), ("Neck", "thorax"), ("r_tip1", "thumb_dist_r"), ("l_tip5", "little_dist_l"), ("nose", "head"),
    ] {
        assert_eq!(on(marker), body, "{marker}");
    }
    // Locked: knee rotation and adduction, both sides.
    let locked: Vec<String> = b.locked_qpos.iter().map(|&a| {
        m.joints.iter().find(|j| j.qpos_adr == a).unwrap().name.clone().unwrap()
    }).collect();
    assert_eq!(locked, ["knee_rotation_r", "knee_adduction_r", "knee_rotation_l", "knee_adduction_l"]);
    // qpos layout of the module doc.
    for (joint, adr) in [("root", 0), ("hip_r", 7), ("knee_angle_r", 11), ("ankle_angle_r", 14), ("subtalar_angle_r", 15),
        ("hip_l", 16), ("l5s1_extension", 25), ("l1l2_rotation", 39), ("neck_extension", 40), ("shoulder_r", 43),
        ("elbow_flex_r", 47), ("pro_sup_r", 48), ("wrist_flex_r", 49), ("thumb_cmc_flex_r", 51), ("little_dip_flex_r", 70),
        ("shoulder_l", 71), ("little_dip_flex_l", 98)] {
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
