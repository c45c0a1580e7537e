//! Hostile inputs to the readers (issue 22): header counts that would size huge allocations,
//! XML nested thousands deep, tens of thousands of names, coordinates and numbers that
//! overflow, repeated names, and control characters in names. Each input crashed, hung or
//! was accepted silently before; each must now be an error naming the file and the item (or,
//! for the big-but-valid ones, finish quickly).

use std::path::Path;
use std::sync::mpsc;
use std::time::Duration;

use b3d_ik::fit::setup::CoordinateSetup;
use b3d_ik::lm::IkModel;
use b3d_ik::markers::{self, map_names, MarkerError, MAX_COORDINATE_M};
use b3d_ik::markerset::opensim::{
    self, CoordinateValue, IkCoordinateTask, IkMarkerTask, ImportOptions, OsimCoordinate,
};
use b3d_ik::markerset::{MarkerSet, MarkerSetError};
use b3d_ik::mjcf;
use b3d_ik::text::sanitize;
use b3d_ik::xml_guard::MAX_DEPTH;

/// Run `f` on a thread with the default 2 MiB stack and fail if it takes over 60 s: a generous
/// watchdog for "terminates", never a timing assertion.
fn within_a_minute<T: Send + 'static>(what: &str, f: impl FnOnce() -> T + Send + 'static) -> T {
    let (tx, rx) = mpsc::channel();
    let handle = std::thread::Builder::new()
        .stack_size(2 << 20)
        .spawn(move || {
            let _ = tx.send(f());
        })
        .unwrap();
    match rx.recv_timeout(Duration::from_secs(60)) {
        Ok(v) => v,
        Err(_) => {
            // A panic (stack overflow aborts the process instead) or a hang.
            let panicked = handle.join().is_err();
            panic!("{what}: {}", if panicked { "panicked" } else { "did not finish within 60 s" })
        }
    }
}

fn trc(names: &[String], num_frames: &str, num_markers: &str, units: &str, rows: &[String]) -> String {
    let mut s = format!(
        "PathFileType\t4\t(X/Y/Z)\tx.trc\nDataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\n100\t100\t{num_frames}\t{num_markers}\t{units}\nFrame#\tTime"
    );
    for n in names {
        s += &format!("\t{n}\t\t");
    }
    s += "\n\t";
    for m in 1..=names.len() {
        s += &format!("\tX{m}\tY{m}\tZ{m}");
    }
    s += "\n\n";
    for r in rows {
        s += r;
        s += "\n";
    }
    s
}

/// Names per header in the linear-time tests. The report's 50 000 took the old pairwise TRC
/// duplicate check about 12 s in a debug build (5 000: 0.12 s); 200 000 take it over three
/// minutes, so the 60 s watchdog tells linear from quadratic.
const MANY: usize = 200_000;

fn names(n: usize) -> Vec<String> {
    (0..n).map(|i| format!("M{i}")).collect()
}

fn no_control(msg: &str) {
    assert!(!msg.chars().any(char::is_control), "control character reaches the message: {msg:?}");
}

// 1. Header counts.

#[test]
fn huge_trc_counts_are_a_mismatch_not_an_allocation() {
    let two = names(2);
    let row = "1\t0.0\t1\t2\t3\t4\t5\t6".to_string();
    for declared in ["18446744073709551615", "1000000000000"] {
        let text = trc(&two, declared, "2", "mm", std::slice::from_ref(&row));
        let e = markers::trc::parse_trc(&text, Path::new("big.trc"), None).unwrap_err();
        match &e {
            MarkerError::CountMismatch { key: "NumFrames", declared: d, .. } => assert_eq!(d, declared),
            other => panic!("{other}"),
        }
        let msg = e.to_string();
        assert!(msg.starts_with("big.trc:3:") && msg.contains("1 data rows"), "{msg}");
    }
    let text = trc(&two, "1", "18446744073709551615", "mm", &[row]);
    let e = markers::trc::parse_trc(&text, Path::new("big.trc"), None).unwrap_err();
    assert!(matches!(e, MarkerError::CountMismatch { key: "NumMarkers", .. }), "{e}");
}

// 2. Deep XML.

fn deep_mjcf(levels: usize) -> String {
    let mut s = String::from("<mujoco><worldbody>\n");
    for i in 0..levels {
        s += &format!("<body name=\"b{i}\">");
    }
    s += &"</body>".repeat(levels);
    s + "</worldbody></mujoco>"
}

#[test]
fn deeply_nested_mjcf_is_an_error_not_a_stack_overflow() {
    for levels in [7_000, 100_000] {
        let e = within_a_minute("deep MJCF", move || mjcf::from_str(&deep_mjcf(levels)).unwrap_err());
        assert!(e.message.contains(&format!("more than {MAX_DEPTH} levels")), "{e}");
        assert_eq!(e.line, 2, "{e}");
    }
    // Below the limit the (iterative) loader reads every level.
    let m = within_a_minute("200 levels", || mjcf::from_str(&deep_mjcf(200)).unwrap());
    assert_eq!(m.bodies.len(), 201);
    assert_eq!(m.bodies[200].parent, 199);
}

#[test]
fn nesting_is_counted_across_included_files() {
    let half = MAX_DEPTH / 2 + 10;
    let open: String = (0..half).map(|i| format!("<body name=\"a{i}\">")).collect();
    let main =
        format!("<mujoco><worldbody>{open}<include file=\"sub.xml\"/>{}</worldbody></mujoco>", "</body>".repeat(half));
    let inner: String = (0..half).map(|i| format!("<body name=\"c{i}\">")).collect();
    let sub = format!("<mujocoinclude>{inner}{}</mujocoinclude>", "</body>".repeat(half));
    let mut resolve = move |_: &str| -> Result<String, String> { Ok(sub.clone()) };
    let e = mjcf::from_str_with_resolver(&main, &mut resolve).unwrap_err();
    assert!(e.message.contains("included files counted") && e.file.as_deref() == Some("sub.xml"), "{e}");
}

#[test]
fn deeply_nested_opensim_xml_is_an_error_naming_file_and_line() {
    for levels in [7_000, 100_000] {
        let text = format!(
            "<OpenSimDocument>\n<MarkerSet>{}{}</MarkerSet></OpenSimDocument>",
            "<a>".repeat(levels),
            "</a>".repeat(levels)
        );
        let t = text.clone();
        let e = within_a_minute("deep marker set", move || {
            opensim::parse_markerset(&t, "deep.xml", ImportOptions::default()).unwrap_err()
        });
        match &e {
            MarkerSetError::Xml { file, line, message } => {
                assert_eq!((file.as_str(), *line), ("deep.xml", 2), "{e}");
                assert!(message.contains(&MAX_DEPTH.to_string()), "{e}");
            }
            other => panic!("{other}"),
        }
        let t = text.clone();
        assert!(within_a_minute("deep setup", move || opensim::parse_ik_setup(&t, "deep.xml").is_err()));
        assert!(within_a_minute("deep osim", move || opensim::parse_coordinates(&text, "deep.xml").is_err()));
    }
}

#[test]
fn entity_declarations_and_quotes_in_dtd_comments_do_not_hide_deep_nesting() {
    let deep = "<a>".repeat(10_000) + &"</a>".repeat(10_000);
    let entity = format!("<!DOCTYPE m [\n<!ENTITY e \"{deep}\">]><MarkerSet>&e;</MarkerSet>");
    let e = within_a_minute("entity", move || opensim::parse_markerset(&entity, "ent.xml", ImportOptions::default()))
        .unwrap_err();
    assert!(e.to_string().starts_with("ent.xml:2:") && e.to_string().contains("ENTITY"), "{e}");
    let hidden =
        format!("<!DOCTYPE mujoco [<!-- ' -->]><mujoco><worldbody>{}</worldbody></mujoco>", deep.replace('a', "body"));
    let e = within_a_minute("quote in a DTD comment", move || mjcf::from_str(&hidden).unwrap_err());
    assert!(e.message.contains(&format!("more than {MAX_DEPTH} levels")), "{e}");
}

// 3. Many names.

#[test]
fn a_trc_header_of_200_000_names_reads_in_linear_time() {
    let t = within_a_minute("200 000 TRC names", || {
        let n = names(MANY);
        let text = trc(&n, "0", &MANY.to_string(), "mm", &[]);
        let t = markers::trc::parse_trc(&text, Path::new("wide.trc"), None).unwrap();
        let map = map_names(&t.names, &t.names);
        (t.n_markers(), t.len(), map.matched(), map.summary().len())
    });
    assert_eq!((t.0, t.1, t.2), (MANY, 0, MANY));
    assert!(t.3 < 10_000, "summary of {} bytes", t.3);
}

#[test]
fn csv_and_json_headers_of_200_000_names_read_in_linear_time() {
    let (csv, json) = within_a_minute("200 000 CSV/JSON names", || {
        let n = names(MANY);
        let mut csv = String::from("time");
        for m in &n {
            csv += &format!(",{m}_x,{m}_y,{m}_z");
        }
        let c = markers::parse_csv(&(csv + "\n"), Path::new("wide.csv"), None).unwrap();
        let body: Vec<String> = n.iter().map(|m| format!("\"{m}\": []")).collect();
        let json = format!("{{\"time\": [], \"markers\": {{{}}}}}", body.join(", "));
        let j = markers::parse_json(&json, Path::new("wide.json"), None).unwrap();
        (c.n_markers(), j.n_markers())
    });
    assert_eq!((csv, json), (MANY, MANY));
}

fn markerset_xml(n: usize, dup: bool) -> String {
    let mut s = String::from("<OpenSimDocument><MarkerSet><objects>\n");
    for i in 0..n {
        let name = if dup && i == n - 1 { "K0".to_string() } else { format!("K{i}") };
        let body = if i.is_multiple_of(2) { "pelvis" } else { "femur_r" };
        s += &format!("<Marker name=\"{name}\"><body>{body}</body><location>0.01 0.02 0.03</location></Marker>\n");
    }
    s + "</objects></MarkerSet></OpenSimDocument>\n"
}

/// 50 000 markers: the old import alone (a linear duplicate search and roxmltree's
/// `text_pos_at`, which rescans the text, per marker) took 0.63 s for 5 000 in a debug build,
/// so over a minute here before the merge, the tasks and the IK model, each quadratic too.
#[test]
fn an_opensim_marker_set_of_50_000_markers_imports_merges_and_weights_in_linear_time() {
    let (len, merged, notes, sites) = within_a_minute("50 000 OpenSim markers", || {
        let imp = opensim::parse_markerset(&markerset_xml(50_000, false), "big.xml", ImportOptions::default()).unwrap();
        let mut set = MarkerSet::movi();
        let replaced = set.merge(&imp.set);
        let tasks: Vec<IkMarkerTask> =
            (0..50_000).map(|i| IkMarkerTask { name: format!("K{i}"), apply: true, weight: 1.0, line: 1 }).collect();
        let notes = opensim::apply_ik_tasks(&mut set, &tasks).unwrap();
        let ik = set.ik_model().unwrap();
        (imp.set.len(), set.len() - replaced.len(), notes.len(), ik.marker_sites.len())
    });
    assert_eq!((len, merged, sites), (50_000, 50_102, 50_102));
    // One summary note plus one per B3D-99 marker left without a task.
    assert_eq!(notes, 103);
}

// 4. Coordinates out of range.

#[test]
fn coordinates_beyond_the_lab_are_errors_naming_marker_frame_and_line() {
    let two = names(2);
    let ok = "1\t0.0\t1\t2\t3\t4\t5\t6".to_string();
    let huge = "2\t0.01\t1\t2\t3\t4\t1e308\t6".to_string();
    let e = markers::trc::parse_trc(&trc(&two, "2", "2", "mm", &[ok.clone(), huge]), Path::new("far.trc"), None)
        .unwrap_err();
    match &e {
        MarkerError::OutOfRange { line, frame, column, what, .. } => {
            assert_eq!((*line, *frame, *column), (8, 2, 7), "{e}");
            assert_eq!(what, "marker `M1` Y");
        }
        other => panic!("{other}"),
    }
    let msg = e.to_string();
    assert!(msg.starts_with("far.trc:8: frame 2") && msg.contains(&MAX_COORDINATE_M.to_string()), "{msg}");
    // In metres the bound is 10 km; inside it is fine, beyond it is not.
    let near = "2\t0.01\t1\t2\t3\t4\t9999\t6".to_string();
    assert!(markers::trc::parse_trc(&trc(&two, "2", "2", "m", &[ok.clone(), near]), Path::new("a.trc"), None).is_ok());
    let far = "2\t0.01\t1\t2\t3\t4\t10001\t6".to_string();
    let e = markers::trc::parse_trc(&trc(&two, "2", "2", "m", &[ok.clone(), far]), Path::new("a.trc"), None);
    assert!(matches!(e, Err(MarkerError::OutOfRange { .. })), "{e:?}");
    // inf is an error, NaN a gap.
    let inf = "2\t0.01\t1\t2\t3\t4\tinf\t6".to_string();
    let e = markers::trc::parse_trc(&trc(&two, "2", "2", "mm", &[ok.clone(), inf]), Path::new("a.trc"), None);
    assert!(matches!(e, Err(MarkerError::NotANumber { column: 7, .. })), "{e:?}");
    let nan = "2\t0.01\t1\t2\t3\tNaN\tNaN\tNaN".to_string();
    let t = markers::trc::parse_trc(&trc(&two, "2", "2", "mm", &[ok, nan]), Path::new("a.trc"), None).unwrap();
    assert!(!t.is_present(1, 1) && t.is_present(1, 0));

    let csv = "time,A_x,A_y,A_z\n0,1,2,3\n0.1,1,-1e308,3\n";
    let e = markers::parse_csv(csv, Path::new("far.csv"), Some(markers::Units::Millimetres)).unwrap_err();
    assert!(e.to_string().starts_with("far.csv:3: frame 2, column 3 (marker `A` y)"), "{e}");

    let json = "{\"units\": \"mm\", \"time\": [0, 0.1], \"markers\": {\"A\": [[1, 2, 3], [1, 2, 1e308]]}}";
    let e = markers::parse_json(json, Path::new("far.json"), None).unwrap_err();
    let msg = e.to_string();
    assert!(
        msg.starts_with("far.json:1:") && msg.contains("marker `A`, frame 2 (z)") && msg.contains("beyond"),
        "{msg}"
    );
}

#[test]
fn opensim_locations_weights_and_values_must_be_finite_and_plausible() {
    let one = |loc: &str| {
        format!(
            "<MarkerSet><objects>\n<Marker name=\"A\"><body>pelvis</body><location>{loc}</location></Marker>\n\
             <Marker name=\"B\"><body>femur_r</body><location>0 0 0</location></Marker></objects></MarkerSet>"
        )
    };
    for loc in ["1e400 0 0", "0 inf 0", "0 0 1e300"] {
        let e = opensim::parse_markerset(&one(loc), "loc.xml", ImportOptions::default()).unwrap_err();
        let msg = e.to_string();
        assert!(msg.starts_with("loc.xml:2:") && msg.contains("<Marker name=\"A\">"), "{loc}: {msg}");
    }
    let tasks = "<IKTaskSet><IKMarkerTask name=\"A\"><weight>1e999</weight></IKMarkerTask></IKTaskSet>";
    assert!(opensim::parse_ik_tasks(tasks, "t.xml").unwrap_err().to_string().contains("<weight>"));
    let coord = "<IKTaskSet><IKCoordinateTask name=\"knee_angle_r\"><value_type>manual_value</value_type>\
                 <value>-1e999</value><weight>1</weight></IKCoordinateTask></IKTaskSet>";
    assert!(opensim::parse_ik_setup(coord, "t.xml").unwrap_err().to_string().contains("<value>"));
    let osim = "<Model><Coordinate name=\"q\"><default_value>1e400</default_value></Coordinate></Model>";
    assert!(opensim::parse_coordinates(osim, "m.osim").unwrap_err().to_string().contains("<default_value>"));
}

// 5. Repeated names.

#[test]
fn repeated_marker_names_are_errors_in_every_reader() {
    let dup = vec!["A".to_string(), "B".to_string(), "A".to_string()];
    let e = markers::trc::parse_trc(&trc(&dup, "0", "3", "mm", &[]), Path::new("d.trc"), None).unwrap_err();
    assert!(e.to_string().contains("marker `A` is named twice (markers 1 and 3)"), "{e}");
    let e = markers::parse_csv("time,A_x,A_y,A_z,A_x\n", Path::new("d.csv"), None).unwrap_err();
    assert!(e.to_string().contains("column 5: `A_x` repeats column 2"), "{e}");
    let e = markers::parse_json("{\"time\": [], \"markers\": {\"A\": [], \"A\": []}}", Path::new("d.json"), None)
        .unwrap_err();
    assert!(e.to_string().contains("marker `A` appears twice"), "{e}");
    let e = opensim::parse_markerset(&markerset_xml(4, true), "d.xml", ImportOptions::default()).unwrap_err();
    assert!(
        e.to_string().starts_with("d.xml:5:") && e.to_string().contains("duplicate marker name (first on line 2)"),
        "{e}"
    );
}

// 6. MJCF numbers.

#[test]
fn mjcf_numbers_that_overflow_are_errors_naming_element_and_attribute() {
    let body = |attrs: &str, inner: &str| {
        format!("<mujoco><worldbody>\n<body name=\"b\" {attrs}>{inner}</body></worldbody></mujoco>")
    };
    let cases = [
        (body("pos=\"1e400 0 0\"", ""), "pos="),
        (body("quat=\"1e400 0 0 0\"", ""), "quat="),
        (body("quat=\"0 0 0 0\"", ""), "quat"),
        (body("", "<joint name=\"j\" range=\"-1e999 1\"/>"), "range="),
        (body("", "<joint name=\"j\" axis=\"0 0 0\"/>"), "zero joint axis"),
        (body("", "<site name=\"s\" pos=\"0 0 1e999\"/>"), "pos="),
        (body("", "<frame pos=\"1e308 0 0\"><site name=\"s\" pos=\"1e308 0 0\"/></frame>"), "not finite"),
    ];
    for (xml, what) in cases {
        let e = mjcf::from_str(&xml).unwrap_err();
        assert!(e.line == 2 && e.path.starts_with("worldbody/body[b]") && e.message.contains(what), "{xml}: {e}");
    }
    // A huge but finite axis is a direction like any other.
    let m = mjcf::from_str(&body("", "<joint name=\"j\" axis=\"1e200 0 0\"/>")).unwrap();
    assert_eq!(m.joints[0].axis, [1.0, 0.0, 0.0]);
}

// 7. Control characters and long names.

#[test]
fn names_in_messages_and_reports_are_sanitised() {
    let evil = "A\u{1b}[2J\u{7}B".to_string();
    let dup = vec![evil.clone(), evil.clone()];
    let e = markers::trc::parse_trc(&trc(&dup, "0", "2", "mm", &[]), Path::new("e.trc"), None).unwrap_err();
    no_control(&e.to_string());
    assert!(e.to_string().contains("A\\u{1b}[2J"), "{e}");

    let xml =
        "<MarkerSet><Marker name=\"X&#133;&#10;Y\"><body>spleen</body><location>0 0 0</location></Marker></MarkerSet>";
    let e = opensim::parse_markerset(xml, "e.xml", ImportOptions::default()).unwrap_err();
    no_control(&e.to_string());
    let imp = opensim::parse_markerset(
        "<MarkerSet><Marker name=\"X&#10;&#133;Z\"><body>spleen&#10;</body><location>0 0 0</location></Marker>\
         <Marker name=\"P\"><body>pelvis</body><location>0 0 0</location></Marker>\
         <Marker name=\"F\"><body>femur_r</body><location>0 0 0</location></Marker></MarkerSet>",
        "e.xml",
        ImportOptions { skip_unknown_bodies: true },
    )
    .unwrap();
    let report = imp.report.to_string();
    assert_eq!(report.lines().count(), 4, "{report}");
    report.lines().for_each(no_control);

    let long = "L".repeat(100_000);
    let map = map_names(&[long.clone(), evil], &["x".to_string()]);
    let s = map.summary();
    no_control(&s);
    assert!(s.len() < 1_000 && s.contains("…(100000 chars)"), "{} bytes", s.len());
    assert_eq!(sanitize("\u{7}"), "\\u{7}");

    let mut set = MarkerSet::movi();
    let mut m = set.markers()[0].clone();
    m.name = "Q\u{1b}".into();
    m.weight = Some(f64::NAN);
    set.insert(m);
    no_control(&set.validate().unwrap_err().to_string());
}

#[test]
fn a_setup_of_200_000_coordinate_tasks_applies_in_linear_time_with_sanitised_notes() {
    let notes = within_a_minute("200 000 coordinate tasks", || {
        let task = |i: usize| IkCoordinateTask {
            name: format!("q{i}\u{1b}"),
            apply: true,
            weight: 1.0,
            value: CoordinateValue::Default,
            line: 1,
        };
        let coord = |i: usize| OsimCoordinate {
            name: format!("q{i}\u{1b}"),
            default_value: 0.0,
            locked: i.is_multiple_of(2),
            line: 1,
        };
        let setup = CoordinateSetup {
            tasks: (0..MANY).map(task).collect(),
            coordinates: (0..MANY).map(coord).collect(),
            knee_flexion_negative: false,
        };
        setup.apply(&mut IkModel::b3d99()).unwrap()
    });
    // One note per locked coordinate and one per task on an unlocked one.
    assert_eq!(notes.len(), MANY + MANY / 2);
    notes.iter().for_each(|n| no_control(n));
}

#[test]
fn mjcf_messages_escape_names_and_values() {
    let xml = "<mujoco><worldbody><body name=\"a&#133;&#10;\"/><body name=\"a&#133;&#10;\" pos=\"1 2 x&#10;\"/></worldbody></mujoco>";
    let e = mjcf::from_str(xml).unwrap_err();
    no_control(&e.to_string());
    assert!(e.to_string().contains("a\\u{85}\\u{a}"), "{e}");
}

/// roxmltree compares each attribute with the element's earlier ones, so 100 000 attributes
/// on one tag took minutes before the pre-scan refused them; below the limit the loader's own
/// merging of class and element attributes is linear.
#[test]
fn elements_with_100_000_attributes_are_refused_quickly() {
    let many = |p: &str, n: usize| (0..n).map(|i| format!(" {p}{i}=\"1\"")).collect::<String>();
    let model = move |n: usize| {
        format!(
            "<mujoco><default><joint{}/><site{}/></default><worldbody>\n<body name=\"b\"><joint name=\"j\"{}/>\
             <site name=\"s\"{}/></body></worldbody></mujoco>",
            many("a", n),
            many("a", n),
            many("a", n),
            many("b", n)
        )
    };
    let (e, osim) = within_a_minute("100 000 attributes", move || {
        let e = mjcf::from_str(&model(100_000)).unwrap_err();
        let osim = format!("<MarkerSet>\n<Marker name=\"A\"{}/></MarkerSet>", many("a", 100_000));
        (e, opensim::parse_markerset(&osim, "wide.xml", ImportOptions::default()).unwrap_err())
    });
    assert!(e.line == 1 && e.message.contains("more than 1024 attributes"), "{e}");
    assert!(osim.to_string().starts_with("wide.xml:2:") && osim.to_string().contains("1024 attributes"), "{osim}");
    let m = within_a_minute("1000 attributes", move || mjcf::from_str(&model(1000)).unwrap());
    assert_eq!((m.joints.len(), m.sites.len()), (1, 1));
}
