//! The marker correspondence Π_M: the shipped file, refusals that name what is wrong, target
//! gathering from a hand-built MHR output, the JSON round trip and the target frame.

use b3d_ik::b3d99::B3d99;
use b3d_model::marker_map::{camera_to_target, target_to_camera, MapError, MarkerMap, Source};
use b3d_model::sam3d::decoder::BodyOutput;

const SHIPPED: &str = include_str!("../data/mhr_b3d99_markers.json");

/// A BodyOutput with `nv` vertices, `nj` joints and `nk` keypoints whose coordinates encode the
/// kind and index (so a wrong gather shows up as a wrong number), and the given cam_t.
fn body(nv: usize, nj: usize, nk: usize, cam_t: [f64; 3]) -> BodyOutput {
    let fill = |n: usize, base: f64| {
        (0..n).flat_map(|i| [base + i as f64, -(i as f64) * 0.5, 2.0 + i as f64 * 0.01]).collect()
    };
    BodyOutput {
        keypoints_3d: fill(nk, 3000.0),
        vertices: fill(nv, 1000.0),
        joint_coords: fill(nj, 2000.0),
        cam_t,
        ..BodyOutput::zeros(nv, nj, nk, 0)
    }
}

/// The shipped file with one marker line's text replaced.
fn edited(from: &str, to: &str) -> String {
    assert!(SHIPPED.contains(from), "fixture text {from:?} not in the shipped file");
    SHIPPED.replacen(from, to, 1)
}

fn err_text(text: &str) -> String {
    match MarkerMap::from_json(text, "edited.json") {
        Ok(_) => panic!("an invalid map was accepted"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn default_map_matches_b3d99_markers() {
    let m = MarkerMap::b3d99_default();
    let b = B3d99::get();
    assert_eq!(m.entries.len(), b.marker_names.len());
    m.check_markers(&b.marker_names).unwrap();
    // The released MHR at LOD1: 18,439 vertices, 127 joints, 70 keypoints.
    m.check_rig(18_439, 127, 70).unwrap();
    assert_eq!(m.version, 1);
    assert!(m.weights().iter().all(|&w| w == 1.0));
    assert!(m.site_offsets.iter().all(|o| *o == [0.0; 3]));
    // Spot checks against the correspondence table (docs/marker_map.md).
    let src = |n: &str| m.entries[b.marker(n).unwrap()].source;
    assert_eq!(src("backneck"), Source::Vertex(5770));
    assert_eq!(src("Head"), Source::Joint(124));
    assert_eq!(src("Neck"), Source::Keypoint(69));
    assert_eq!(src("r_tip1"), Source::Keypoint(21));
    assert_eq!(src("l_tip5"), Source::Keypoint(58));
    assert_eq!(src("l_eye"), Source::Joint(125));
    assert_eq!(src("r_ear"), Source::Keypoint(4));
}

#[test]
fn shipped_file_is_what_to_json_writes() {
    // The EM step rewrites the file with to_json; the shipped text is in the same layout.
    assert_eq!(MarkerMap::b3d99_default().to_json(), SHIPPED);
}

#[test]
fn round_trip_keeps_weights_offsets_and_version() {
    let mut m = MarkerMap::b3d99_default();
    m.version = 7;
    m.entries[3].weight = 0.123456789012345;
    m.entries[90].weight = 0.0;
    m.site_offsets[5] = [0.001, -2.5e-7, 0.03];
    let text = m.to_json();
    let back = MarkerMap::from_json(&text, "round.json").unwrap();
    assert_eq!(back, m);
}

#[test]
fn save_and_load_through_a_file() {
    let dir = std::env::temp_dir().join(format!("b3d-marker-map-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("map.json");
    let mut m = MarkerMap::b3d99_default();
    m.entries[0].weight = 0.5;
    m.save(&path).unwrap();
    assert_eq!(MarkerMap::load(&path).unwrap(), m);
    let missing = MarkerMap::load(&dir.join("nope.json")).unwrap_err().to_string();
    assert!(missing.contains("nope.json"), "{missing}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn save_refuses_nan_or_negative_weight_naming_the_marker() {
    let dir = std::env::temp_dir().join(format!("b3d-marker-map-nan-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for w in [f64::NAN, -0.5, f64::INFINITY] {
        let mut m = MarkerMap::b3d99_default();
        m.entries[12].weight = w;
        let e = m.save(&dir.join("bad.json")).unwrap_err().to_string();
        assert!(e.contains("lwrithumbside") && e.contains("weight"), "{e}");
        assert!(m.validate().is_err());
    }
    assert!(!dir.join("bad.json").exists());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn unknown_source_kind_is_refused_with_the_marker() {
    let e = err_text(&edited(r#""name": "lelbm", "source": "vertex""#, r#""name": "lelbm", "source": "bone""#));
    assert!(e.contains("edited.json") && e.contains("lelbm") && e.contains("bone"), "{e}");
}

#[test]
fn bad_weights_in_the_file_are_refused_with_the_marker() {
    for w in ["-1.0", "null", "\"NaN\""] {
        let text = edited(
            r#""name": "lknem", "source": "vertex", "index": 11546, "weight": 1.0"#,
            &format!(r#""name": "lknem", "source": "vertex", "index": 11546, "weight": {w}"#),
        );
        let e = err_text(&text);
        assert!(e.contains("lknem") && e.contains("weight"), "{w}: {e}");
    }
    // A bare NaN is not JSON at all: the parser says where.
    let text = edited(r#""index": 11546, "weight": 1.0"#, r#""index": 11546, "weight": NaN"#);
    assert!(err_text(&text).contains("line"));
}

#[test]
fn duplicate_marker_is_refused() {
    let e = err_text(&edited(r#""name": "upperback""#, r#""name": "backneck""#));
    assert!(e.contains("backneck") && e.contains("twice"), "{e}");
}

#[test]
fn missing_or_reordered_markers_are_named_by_check_markers() {
    let names = &B3d99::get().marker_names;
    let mut m = MarkerMap::b3d99_default();
    m.entries.remove(40);
    m.site_offsets.remove(40);
    let e = m.check_markers(names).unwrap_err().to_string();
    assert!(e.contains("rupperarm") && e.contains("missing"), "{e}");

    let mut m = MarkerMap::b3d99_default();
    m.entries.swap(1, 2);
    let e = m.check_markers(names).unwrap_err().to_string();
    assert!(e.contains("upperback") && e.contains("position 2"), "{e}");

    let mut m = MarkerMap::b3d99_default();
    m.entries.pop();
    m.site_offsets.pop();
    let e = m.check_markers(names).unwrap_err().to_string();
    assert!(e.contains("r_ear"), "{e}");

    let m = MarkerMap::b3d99_default();
    let e = m.check_markers(&names[..101]).unwrap_err().to_string();
    assert!(e.contains("r_ear") && e.contains("not a marker"), "{e}");
}

#[test]
fn header_fields_are_checked() {
    let cases = [
        (r#""format": "b3d-mhr-markers""#, r#""format": "smpl-markers""#, "format"),
        (r#""schema": 1"#, r#""schema": 2"#, "schema"),
        (r#""version": 1"#, r#""version": 0"#, "version"),
        (r#""body": "b3d-99""#, r#""body": "opensim-rajagopal""#, "body"),
    ];
    for (from, to, field) in cases {
        let e = err_text(&edited(from, to));
        assert!(e.contains(field) && e.contains("edited.json"), "{field}: {e}");
    }
    let e = err_text(&edited(r#""version": 1,"#, ""));
    assert!(e.contains("version"), "{e}");
    let e = err_text(&edited(r#""weight": 1.0}"#, r#""weight": 1.0, "wieght": 2.0}"#));
    assert!(e.contains("wieght"), "{e}");
    assert!(err_text("[1, 2").contains("edited.json"));
}

#[test]
fn index_out_of_range_names_marker_index_and_count() {
    let m = MarkerMap::b3d99_default();
    let e = m.check_rig(13_000, 127, 70).unwrap_err();
    assert!(matches!(e, MapError::Index { source_kind: "vertex", count: 13_000, .. }), "{e}");
    let s = e.to_string();
    // The first vertex past 13,000 in marker order is LBigToe's 13,050.
    assert!(s.contains("LBigToe") && s.contains("13050") && s.contains("13000"), "{s}");
    let s = m.check_rig(18_439, 124, 70).unwrap_err().to_string();
    assert!(s.contains("Head") && s.contains("joint") && s.contains("124"), "{s}");
    let s = m.check_rig(18_439, 127, 69).unwrap_err().to_string();
    assert!(s.contains("Neck") && s.contains("keypoint") && s.contains("69"), "{s}");
}

#[test]
fn targets_gather_the_sources_plus_cam_t_in_the_target_frame() {
    let cam_t = [0.1, -0.2, 3.5];
    let b = body(18_439, 127, 70, cam_t);
    let m = MarkerMap::b3d99_default();
    let t = m.targets(&b).unwrap();
    assert_eq!(t.len(), 102);
    for (e, got) in m.entries.iter().zip(&t) {
        let (base, i) = match e.source {
            Source::Vertex(i) => (1000.0, i),
            Source::Joint(i) => (2000.0, i),
            Source::Keypoint(i) => (3000.0, i),
        };
        let i = i as f64;
        // Hand-computed: camera point (x, y, z) + cam_t, then (x, z, −y).
        let (x, y, z) = (base + i + 0.1, -i * 0.5 - 0.2, 2.0 + i * 0.01 + 3.5);
        let want = [x, z, -y];
        for c in 0..3 {
            assert!((got[c] - want[c]).abs() <= 1e-12 * want[c].abs().max(1.0), "{}: {got:?} vs {want:?}", e.name);
        }
    }
}

#[test]
fn targets_refuse_small_rigs_and_non_finite_values() {
    let m = MarkerMap::b3d99_default();
    let e = m.targets(&body(500, 127, 70, [0.0; 3])).unwrap_err().to_string();
    assert!(e.contains("backneck") && e.contains("5770") && e.contains("500"), "{e}");

    let mut b = body(18_439, 127, 70, [0.0; 3]);
    b.joint_coords[3 * 124 + 1] = f64::NAN;
    let e = m.targets(&b).unwrap_err().to_string();
    assert!(e.contains("Head") && e.contains("joint") && e.contains("124"), "{e}");

    let b = body(18_439, 127, 70, [0.0, f64::INFINITY, 1.0]);
    let e = m.targets(&b).unwrap_err().to_string();
    assert!(e.contains("cam_t"), "{e}");
}

#[test]
fn remap_vertices_fits_a_small_rig() {
    let m = MarkerMap::b3d99_default().remap_vertices(500);
    m.check_rig(500, 127, 70).unwrap();
    let d = MarkerMap::b3d99_default();
    for (a, b) in m.entries.iter().zip(&d.entries) {
        match (a.source, b.source) {
            (Source::Vertex(i), Source::Vertex(j)) => assert_eq!(i, j % 500),
            (x, y) => assert_eq!(x, y),
        }
    }
    let t = m.targets(&body(500, 127, 70, [0.0, 0.0, 2.0])).unwrap();
    assert_eq!(t.len(), 102);
}

#[test]
fn target_frame_is_a_proper_rotation_and_inverts() {
    let cols: Vec<[f64; 3]> =
        [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]].iter().map(|&e| camera_to_target(e)).collect();
    // Orthonormal columns…
    for a in 0..3 {
        for b in 0..3 {
            let d: f64 = (0..3).map(|c| cols[a][c] * cols[b][c]).sum();
            assert_eq!(d, if a == b { 1.0 } else { 0.0 });
        }
    }
    // …with determinant +1 (no mirror): e0 × e1 = e2.
    let (u, v) = (cols[0], cols[1]);
    let cross = [u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]];
    assert_eq!(cross, cols[2]);
    // Camera "up" is −y; it must become target +z. Camera forward +z becomes target +y.
    assert_eq!(camera_to_target([0.0, -1.0, 0.0]), [0.0, 0.0, 1.0]);
    assert_eq!(camera_to_target([0.0, 0.0, 1.0]), [0.0, 1.0, 0.0]);
    let p = [0.3, -1.7, 4.2];
    assert_eq!(target_to_camera(camera_to_target(p)), p);
    assert_eq!(camera_to_target(target_to_camera(p)), p);
}

#[test]
fn a_weight_written_with_many_digits_reads_back_as_the_same_number() {
    // Found by the `marker_map` fuzz target: serde_json's default float parsing may be one ulp
    // off for long decimals, so the map a file gave did not survive its own to_json/from_json.
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/data/mhr_b3d99_markers.json"))
        .unwrap()
        .replacen("\"weight\": 1.0", &format!("\"weight\": 1.{}0", "3".repeat(78)), 1);
    let map = MarkerMap::from_json(&text, "long.json").unwrap();
    assert_eq!(map.entries[0].weight, 4.0 / 3.0);
    let again = MarkerMap::from_json(&map.to_json(), "again.json").unwrap();
    assert_eq!(again, map);
}
