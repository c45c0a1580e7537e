//! Marker sets: the built-in MoVi set, add/replace, the IK model a set makes, and OpenSim
//! import in both XML forms (standalone and inside an `.osim`), IK task weights, and the
//! errors for malformed XML, unknown bodies and unobservable sets.

#[path = "../../tests/fixtures/markerset/pig.rs"]
mod pig;

use b3d_ik::b3d99::B3d99;
use b3d_ik::fk::{self, Params};
use b3d_ik::lm::IkModel;
use b3d_ik::markerset::opensim::{self, CoordinateValue, Fate, ImportOptions, HEAD_IN_TORSO, THORAX_IN_TORSO};
use b3d_ik::markerset::{Marker, MarkerSet, MarkerSetError};
use pig::Form;

fn import(text: &str) -> opensim::Import {
    opensim::parse_markerset(text, "test.xml", ImportOptions::default()).unwrap()
}

#[test]
fn builtin_set_is_b3d99s_own_markers_and_reuses_its_sites() {
    let set = MarkerSet::movi();
    let b = B3d99::get();
    assert_eq!(set.names(), b.marker_names);
    let ik = set.ik_model().unwrap();
    let plain = IkModel::b3d99();
    assert_eq!(ik.marker_sites, plain.marker_sites);
    assert_eq!(ik.model.sites.len(), plain.model.sites.len());
    assert_eq!(ik.hand_dofs, plain.hand_dofs);
}

#[test]
fn add_and_replace_by_name() {
    let mut set = MarkerSet::movi();
    let n = set.len();
    let extra = Marker {
        name: "RPAT".into(),
        body: "tibia_r".into(),
        location: [0.07, -0.02, 0.0],
        weight: Some(2.0),
        fixed: false,
        opensim_body: None,
    };
    assert!(set.insert(extra.clone()).is_none());
    assert_eq!(set.len(), n + 1);
    let moved = Marker {
        name: "lknem".into(),
        body: "tibia_l".into(),
        location: [0.0, 0.01, -0.06],
        weight: None,
        fixed: false,
        opensim_body: None,
    };
    let old = set.insert(moved.clone()).unwrap();
    assert_eq!(old.location, [0.0, 0.0, -0.05]);
    assert_eq!(set.len(), n + 1);
    assert_eq!(set.names()[B3D99_LKNEM], "lknem", "a replaced marker keeps its place");
    let ik = set.ik_model().unwrap();
    let b = B3d99::get();
    // Unchanged markers keep their site; the moved and the new one get appended sites.
    assert_eq!(ik.marker_sites[0], b.marker_sites[0]);
    let base = b.model.sites.len();
    assert!(ik.marker_sites[B3D99_LKNEM] >= base && ik.marker_sites[n] >= base);
    assert_eq!(ik.model.sites.len(), base + 2);
    assert_eq!(set.weights()[n], 2.0);
    let mut bad = set.clone();
    bad.insert(Marker {
        name: "X".into(),
        body: "femur".into(),
        location: [0.0; 3],
        weight: None,
        fixed: false,
        opensim_body: None,
    });
    assert!(matches!(bad.ik_model(), Err(MarkerSetError::NotB3d99Body { marker, .. }) if marker == "X"));
    let mut other = MarkerSet::new();
    other.insert(extra);
    assert_eq!(set.merge(&other), vec!["RPAT".to_string()]);
}

const B3D99_LKNEM: usize = 19;

#[test]
fn appended_sites_move_with_their_body() {
    let mut set = MarkerSet::new();
    set.insert(Marker {
        name: "A".into(),
        body: "tibia_r".into(),
        location: [0.05, -0.1, 0.02],
        weight: None,
        fixed: false,
        opensim_body: None,
    });
    set.insert(Marker {
        name: "B".into(),
        body: "pelvis".into(),
        location: [0.0, 0.0, 0.0],
        weight: None,
        fixed: false,
        opensim_body: None,
    });
    let ik = set.ik_model().unwrap();
    let b = B3d99::get();
    let mut q = b.neutral();
    q[b.qpos_of("knee_angle_r").unwrap()] = 0.8;
    let out = fk::forward(&ik.model, &q, &Params::default()).unwrap();
    let tib = b.model.body_id("tibia_r").unwrap();
    let r = out.xmat[tib];
    let p = [0.05, -0.1, 0.02];
    for i in 0..3 {
        let want = out.xpos[tib][i] + r[3 * i] * p[0] + r[3 * i + 1] * p[1] + r[3 * i + 2] * p[2];
        assert!((out.site_xpos[ik.marker_sites[0]][i] - want).abs() < 1e-12);
    }
    let pel = b.model.body_id("pelvis").unwrap();
    assert_eq!(out.site_xpos[ik.marker_sites[1]], out.xpos[pel]);
}

#[test]
fn both_xml_forms_standalone_and_in_osim_import_the_same_set() {
    let sets: Vec<opensim::Import> =
        [pig::markerset_xml(Form::V3), pig::markerset_xml(Form::V4), pig::osim_xml(Form::V3), pig::osim_xml(Form::V4)]
            .iter()
            .map(|t| import(t))
            .collect();
    for s in &sets[1..] {
        assert_eq!(s.set, sets[0].set);
    }
    let imp = &sets[1];
    let expected = pig::markers();
    // Every marker of the file is in the report, the ground marker skipped with its reason.
    assert_eq!(imp.report.entries.len(), expected.len() + 1);
    assert_eq!(imp.set.len(), expected.len());
    let lab = imp.report.entries.iter().find(|e| e.marker == "LAB1").unwrap();
    assert!(matches!(&lab.fate, Fate::Skipped { reason } if reason.contains("ground")));
    let b = B3d99::get();
    let movi: Vec<String> = b.marker_names.iter().map(|n| n.to_lowercase()).collect();
    for (name, body, loc) in &expected {
        assert!(!movi.contains(&name.to_lowercase()), "{name} is a MoVi name");
        let m = imp.set.get(name).unwrap();
        let e = imp.report.entries.iter().find(|e| &e.marker == name).unwrap();
        assert_eq!(&e.opensim_body, body);
        assert!(e.line > 0);
        match body.as_str() {
            "torso" if loc[1] > HEAD_IN_TORSO[1] => {
                assert_eq!(m.body, "head");
                assert!(matches!(e.fate, Fate::ReExpressed { offset } if offset == HEAD_IN_TORSO));
                assert!((m.location[1] - (loc[1] - HEAD_IN_TORSO[1])).abs() < 1e-12);
            }
            "torso" => {
                assert_eq!(m.body, "thorax");
                assert!(matches!(e.fate, Fate::ReExpressed { offset } if offset == THORAX_IN_TORSO));
                assert!((m.location[1] - (loc[1] - 0.186)).abs() < 1e-12, "{name}: {:?}", m.location);
            }
            b if b.starts_with("patella") => {
                assert_eq!(m.body, b.replace("patella", "tibia"));
                assert!(matches!(e.fate, Fate::ReExpressed { .. }));
                assert!((m.location[0] - (loc[0] + opensim::PATELLA_IN_TIBIA[0])).abs() < 1e-12);
            }
            b => {
                assert_eq!(&m.body, b);
                assert_eq!(e.fate, Fate::Mapped);
                assert_eq!(&m.location, loc);
            }
        }
    }
    let text = imp.report.to_string();
    assert!(text.contains("re-expressed") && text.contains("LAB1") && text.contains("skipped"), "{text}");
    let ik = imp.set.ik_model().unwrap();
    assert_eq!(ik.nmarkers(), expected.len());
}

#[test]
fn torso_marker_lands_where_the_opensim_torso_puts_it() {
    // At the neutral pose B3D-99's lumbar joints are 0, so a torso-frame location measured
    // from L5/S1 must land at L5/S1 + location in the world, whichever body carries it.
    let imp = import(&pig::markerset_xml(Form::V4));
    let ik = imp.set.ik_model().unwrap();
    let b = B3d99::get();
    let out = fk::forward(&ik.model, &b.neutral(), &Params::default()).unwrap();
    let l5 = b.model.body_id("lumbar5").unwrap();
    for (k, (name, body, loc)) in pig::markers().iter().enumerate() {
        if body != "torso" {
            continue;
        }
        let r = out.xmat[l5];
        for i in 0..3 {
            let want = out.xpos[l5][i] + r[3 * i] * loc[0] + r[3 * i + 1] * loc[1] + r[3 * i + 2] * loc[2];
            let got = out.site_xpos[ik.marker_sites[k]][i];
            assert!((got - want).abs() < 1e-9, "{name}: {got} vs {want}");
        }
    }
}

#[test]
fn ik_task_weights_are_applied_like_opensims() {
    let mut set = import(&pig::osim_xml(Form::V4)).set;
    let (tasks, coordinate_tasks) = opensim::parse_ik_tasks(&pig::ik_tasks_xml(), "ik.xml").unwrap();
    assert_eq!(coordinate_tasks, 1);
    assert_eq!(tasks.len(), pig::markers().len());
    let mut tasks = tasks;
    tasks.retain(|t| t.name != "RHND");
    let notes = opensim::apply_ik_tasks(&mut set, &tasks).unwrap();
    assert_eq!(set.get("RFHD").unwrap().weight, Some(0.5));
    assert_eq!(set.get("RBHD").unwrap().weight, Some(0.0));
    assert_eq!(set.get("LASI").unwrap().weight, Some(1.0));
    assert_eq!(set.get("RHND").unwrap().weight, Some(0.0), "no task: unused, as in OpenSim");
    assert!(notes.iter().any(|n| n.contains("RHND") && n.contains("no IKMarkerTask")), "{notes:?}");
    assert!(notes.iter().any(|n| n.contains("RBHD") && n.contains("apply")), "{notes:?}");
}

#[test]
fn malformed_xml_is_an_error_with_its_line() {
    let text = pig::markerset_xml(Form::V4).replacen("</location>", "</locaton>", 3);
    let e = opensim::parse_markerset(&text, "bad.xml", ImportOptions::default()).unwrap_err();
    let msg = e.to_string();
    assert!(matches!(e, MarkerSetError::Xml { line, .. } if line > 3), "{msg}");
    assert!(msg.starts_with("bad.xml:") && msg.contains("malformed"), "{msg}");
    let bad_loc = pig::markerset_xml(Form::V3).replacen(
        "<location>-0.07 0.476 0</location>",
        "<location>-0.07 abc 0</location>",
        1,
    );
    let msg = opensim::parse_markerset(&bad_loc, "loc.xml", ImportOptions::default()).unwrap_err().to_string();
    assert!(
        msg.contains("<Marker name=\"C7\">")
            && msg.contains("<location>")
            && msg.starts_with("loc.xml:7:")
            && msg.contains("abc"),
        "{msg}"
    );
    let no_body = pig::markerset_xml(Form::V3).replacen("<body>torso</body>", "", 1);
    let msg = opensim::parse_markerset(&no_body, "nb.xml", ImportOptions::default()).unwrap_err().to_string();
    assert!(msg.contains("<Marker name=\"C7\">") && msg.contains("socket_parent_frame"), "{msg}");
    let none = "<OpenSimDocument><Model/></OpenSimDocument>";
    let msg = opensim::parse_markerset(none, "m.osim", ImportOptions::default()).unwrap_err().to_string();
    assert!(msg.contains("<MarkerSet>"), "{msg}");
    let tasks = pig::ik_tasks_xml().replacen("<weight>1</weight>", "<weight>heavy</weight>", 1);
    let msg = opensim::parse_ik_tasks(&tasks, "ik.xml").unwrap_err().to_string();
    assert!(msg.contains("<IKMarkerTask name=\"C7\">") && msg.contains("heavy"), "{msg}");
}

#[test]
fn unknown_bodies_are_errors_naming_the_marker_or_skipped_on_request() {
    let text = pig::markerset_xml(Form::V4).replacen("/bodyset/humerus_r", "/bodyset/scapula_r", 1);
    let e = opensim::parse_markerset(&text, "u.xml", ImportOptions::default()).unwrap_err();
    match &e {
        MarkerSetError::UnknownBody { marker, body, line, .. } => {
            assert_eq!((marker.as_str(), body.as_str()), ("RUPA", "scapula_r"));
            let want = text.lines().position(|l| l.contains("<Marker name=\"RUPA\">")).unwrap() as u32 + 1;
            assert_eq!(*line, want);
        }
        other => panic!("{other}"),
    }
    assert!(e.to_string().contains("u.xml:") && e.to_string().contains("RUPA"));
    let imp = opensim::parse_markerset(&text, "u.xml", ImportOptions { skip_unknown_bodies: true }).unwrap();
    assert!(imp.set.get("RUPA").is_none());
    let entry = imp.report.entries.iter().find(|e| e.marker == "RUPA").unwrap();
    assert!(matches!(&entry.fate, Fate::Skipped { reason } if reason.contains("scapula_r")));
}

#[test]
fn a_set_on_one_body_is_refused_with_the_reason() {
    let text = "<OpenSimDocument Version=\"40000\"><MarkerSet><objects>\
        <Marker name=\"A\"><socket_parent_frame>/bodyset/pelvis</socket_parent_frame><location>0 0 0.1</location></Marker>\
        <Marker name=\"B\"><socket_parent_frame>/bodyset/pelvis</socket_parent_frame><location>0.1 0 0</location></Marker>\
        <Marker name=\"C\"><socket_parent_frame>/bodyset/pelvis</socket_parent_frame><location>0 0.1 0</location></Marker>\
        <Marker name=\"G\"><socket_parent_frame>/ground</socket_parent_frame><location>0 0 0</location></Marker>\
        </objects></MarkerSet></OpenSimDocument>";
    let e = opensim::parse_markerset(text, "one.xml", ImportOptions::default()).unwrap_err();
    assert!(matches!(&e, MarkerSetError::OneBody { body, count: 3 } if body == "pelvis"), "{e}");
    assert!(e.to_string().contains("unobservable"), "{e}");
    // Weights can make a set unobservable too: only the weighted markers count.
    let mut set = import(&pig::markerset_xml(Form::V4)).set;
    for m in set.names() {
        if !m.ends_with("ASI") && !m.ends_with("PSI") {
            set.get_mut(&m).unwrap().weight = Some(0.0);
        }
    }
    assert!(matches!(set.ik_model(), Err(MarkerSetError::OneBody { .. })));
    assert!(matches!(MarkerSet::new().ik_model(), Err(MarkerSetError::Empty)));
}

/// An IK setup in OpenSim 4's form with coordinate tasks of every value type (and one task
/// on a ball-joint component, one on the welded toes).
const SETUP_IK: &str = r#"<?xml version="1.0" encoding="UTF-8" ?>
<OpenSimDocument Version="40000">
	<InverseKinematicsTool name="subject01">
		<model_file>subject01.osim</model_file>
		<constraint_weight>Inf</constraint_weight>
		<accuracy>1e-05</accuracy>
		<IKTaskSet>
			<objects>
				<IKMarkerTask name="RASI">
					<apply>true</apply>
					<weight>10</weight>
				</IKMarkerTask>
				<IKCoordinateTask name="knee_angle_r">
					<apply>true</apply>
					<weight>1000</weight>
					<value_type>manual_value</value_type>
					<value>-0.5</value>
				</IKCoordinateTask>
				<IKCoordinateTask name="ankle_angle_l">
					<apply>true</apply>
					<weight>1000</weight>
					<value_type>default_value</value_type>
				</IKCoordinateTask>
				<IKCoordinateTask name="lumbar_bending">
					<apply>true</apply>
					<weight>100</weight>
					<value_type>manual_value</value_type>
					<value>0.1</value>
				</IKCoordinateTask>
				<IKCoordinateTask name="elbow_flex_l">
					<apply>true</apply>
					<weight>1</weight>
					<value_type>from_file</value_type>
				</IKCoordinateTask>
				<IKCoordinateTask name="hip_flexion_r">
					<apply>true</apply>
					<weight>1</weight>
					<value_type>manual_value</value_type>
					<value>0.2</value>
				</IKCoordinateTask>
				<IKCoordinateTask name="mtp_angle_r">
					<apply>true</apply>
					<weight>1</weight>
				</IKCoordinateTask>
				<IKCoordinateTask name="wrist_dev_r">
					<apply>false</apply>
					<weight>1</weight>
				</IKCoordinateTask>
			</objects>
			<groups />
		</IKTaskSet>
		<marker_file>subject01_walk1.trc</marker_file>
		<coordinate_file>Unassigned</coordinate_file>
		<time_range> 0.4 1.6</time_range>
	</InverseKinematicsTool>
</OpenSimDocument>
"#;

/// Joints of a 4.x `.osim` (gait2392-style CustomJoint coordinates) to put before its MarkerSet.
const JOINTS_V4: &str = r#"		<JointSet name="jointset">
			<objects>
				<CustomJoint name="subtalar_r">
					<socket_parent_frame>talus_r_offset</socket_parent_frame>
					<socket_child_frame>calcn_r_offset</socket_child_frame>
					<coordinates>
						<Coordinate name="subtalar_angle_r">
							<default_value>0.1</default_value>
							<default_speed_value>0</default_speed_value>
							<range>-0.34906585 0.34906585</range>
							<clamped>true</clamped>
							<locked>true</locked>
						</Coordinate>
					</coordinates>
				</CustomJoint>
				<CustomJoint name="ankle_l">
					<coordinates>
						<Coordinate name="ankle_angle_l">
							<default_value>0.2</default_value>
							<locked>false</locked>
						</Coordinate>
					</coordinates>
				</CustomJoint>
				<PinJoint name="mtp_r">
					<coordinates>
						<Coordinate name="mtp_angle_r">
							<default_value>0</default_value>
							<locked>true</locked>
						</Coordinate>
					</coordinates>
				</PinJoint>
			</objects>
		</JointSet>
"#;

fn osim_with_joints() -> String {
    pig::osim_xml(Form::V4).replacen("\t\t<MarkerSet", &format!("{JOINTS_V4}\t\t<MarkerSet"), 1)
}

#[test]
fn ik_setup_coordinate_tasks_of_every_value_type_and_osim_locks_are_read() {
    let s = opensim::parse_ik_setup(SETUP_IK, "setup.xml").unwrap();
    assert_eq!(s.marker_tasks.len(), 1);
    let t = |n: &str| s.coordinate_tasks.iter().find(|t| t.name == n).unwrap();
    assert_eq!((t("knee_angle_r").value, t("knee_angle_r").weight), (CoordinateValue::Manual(-0.5), 1000.0));
    assert_eq!(t("ankle_angle_l").value, CoordinateValue::Default);
    assert_eq!(t("elbow_flex_l").value, CoordinateValue::FromFile);
    // No <value_type>: OpenSim's default, the model's default value.
    assert_eq!(t("mtp_angle_r").value, CoordinateValue::Default);
    assert!(!t("wrist_dev_r").apply);
    assert_eq!(s.coordinate_tasks.len(), 7);
    // The legacy reader still counts them.
    assert_eq!(opensim::parse_ik_tasks(SETUP_IK, "setup.xml").unwrap().1, 7);
    let bad = SETUP_IK.replacen("<value_type>from_file", "<value_type>from_motion", 1);
    let e = opensim::parse_ik_setup(&bad, "setup.xml").unwrap_err().to_string();
    assert!(e.contains("setup.xml:") && e.contains("elbow_flex_l") && e.contains("from_motion"), "{e}");

    let c = opensim::parse_coordinates(&osim_with_joints(), "m.osim").unwrap();
    let names: Vec<(&str, bool, f64)> = c.iter().map(|c| (c.name.as_str(), c.locked, c.default_value)).collect();
    assert_eq!(names, [("subtalar_angle_r", true, 0.1), ("ankle_angle_l", false, 0.2), ("mtp_angle_r", true, 0.0)]);
    // A 3.x CoordinateSet reads the same way; a standalone marker set has no coordinates.
    let v3 = "<OpenSimDocument Version=\"30000\"><Model><BodySet><objects><Body name=\"calcn_r\"><Joint><CustomJoint>\
        <CoordinateSet><objects><Coordinate name=\"subtalar_angle_r\"><default_value>-0.05</default_value>\
        <locked>true</locked></Coordinate></objects></CoordinateSet></CustomJoint></Joint></Body></objects></BodySet>\
        </Model></OpenSimDocument>";
    let c3 = opensim::parse_coordinates(v3, "m3.osim").unwrap();
    assert_eq!((c3[0].name.as_str(), c3[0].locked, c3[0].default_value), ("subtalar_angle_r", true, -0.05));
    assert!(opensim::parse_coordinates(&pig::markerset_xml(Form::V4), "set.xml").unwrap().is_empty());
}

#[test]
fn locked_coordinates_stay_and_coordinate_tasks_hold_in_a_fit() {
    use b3d_ik::fit::{self, example, setup::CoordinateSetup, FitOptions};
    use b3d_ik::lm::{Config, Stage, State, Targets};
    use b3d_ik::markers::MarkerTrajectory;
    let set = opensim::parse_markerset(&osim_with_joints(), "m.osim", ImportOptions::default()).unwrap().set;
    let ik = set.ik_model().unwrap();
    let mut rng = b3d_ik::engine::rng::Rng::new(3);
    let truth: Vec<State> =
        example::truth().into_iter().step_by(4).take(3).map(|s| State { offsets: Vec::new(), ..s }).collect();
    let frames = truth.iter().map(|s| Targets::synthetic(&ik, s, 0.001, &mut rng).unwrap().positions).collect();
    let traj = MarkerTrajectory { names: set.names(), times: vec![0.0, 0.2, 0.4], rate: Some(5.0), frames, meta: None };
    let setup = CoordinateSetup {
        tasks: opensim::parse_ik_setup(SETUP_IK, "setup.xml").unwrap().coordinate_tasks,
        coordinates: opensim::parse_coordinates(&osim_with_joints(), "m.osim").unwrap(),
        knee_flexion_negative: true,
    };
    let short = |c: Config, n| Config { stages: c.stages.iter().map(|s| Stage { iterations: n, ..*s }).collect(), ..c };
    let opts = FitOptions {
        markerset: set,
        coordinates: setup,
        cold: short(Config::cold(), 60),
        warm: short(Config::warm(), 40),
        scale_frames: 2,
        rounds: 1,
        ..FitOptions::default()
    };
    let fit = fit::fit_trajectory(&traj, &opts, |_, _| {}).unwrap();
    let b = B3d99::get();
    let q = |s: &b3d_ik::lm::Solution, n: &str| s.state.qpos[b.qpos_of(n).unwrap()];
    for s in &fit.frames {
        assert_eq!(q(s, "subtalar_angle_r"), 0.1, "locked in the .osim");
        // gait2392's knee_angle_r = −0.5 is 0.5 of flexion.
        assert!((q(s, "knee_angle_r") - 0.5).abs() < 0.02, "knee {}", q(s, "knee_angle_r"));
        assert!((q(s, "ankle_angle_l") - 0.2).abs() < 0.02, "ankle (default value) {}", q(s, "ankle_angle_l"));
        let bending: f64 = b3d_ik::b3d99::table::LUMBAR_LEVELS.iter().map(|l| q(s, &format!("{l}_bending"))).sum();
        assert!((bending - 0.1).abs() < 0.01, "lumbar bending {bending}");
    }
    let notes = fit.notes.join("\n");
    eprintln!("{notes}");
    for (n, why) in [
        ("subtalar_angle_r", "locked"),
        ("elbow_flex_l", "from_file"),
        ("hip_flexion_r", "ball joint"),
        ("wrist_dev_r", "apply false"),
        ("lumbar_bending", "lumbar levels"),
    ] {
        assert!(notes.lines().any(|l| l.contains(n) && l.contains(why)), "no note on {n} ({why}):\n{notes}");
    }
    // mtp_angle_r: locked in the model and tasked, neither applicable to welded toes.
    if b.qpos_of("mtp_angle_r").is_none() {
        assert!(notes.lines().any(|l| l.contains("mtp_angle_r") && l.contains("welded")), "{notes}");
    }
}

#[test]
fn fixed_flags_are_read_and_a_written_set_reads_back_the_same() {
    let text = pig::osim_xml(Form::V4).replacen(
        "<location>-0.02 0 0.13</location>\n\t\t\t\t\t<fixed>false</fixed>",
        "<location>-0.02 0 0.13</location>\n\t\t\t\t\t<fixed>true</fixed>",
        1,
    );
    let set = import(&text).set;
    assert!(set.get("RASI").unwrap().fixed, "RASI is <fixed>true</fixed>");
    assert!(!set.get("LASI").unwrap().fixed);
    assert_eq!(set.get("RPAT").unwrap().opensim_body.as_deref(), Some("patella_r"));
    assert_eq!(set.get("C7").unwrap().opensim_body.as_deref(), Some("torso"));
    assert_eq!(set.get("RHEE").unwrap().opensim_body, None);
    let bad = text.replacen("<fixed>true</fixed>", "<fixed>yes</fixed>", 1);
    let e = opensim::parse_markerset(&bad, "b.xml", ImportOptions::default()).unwrap_err().to_string();
    assert!(e.contains("RASI") && e.contains("<fixed>"), "{e}");
    let xml = opensim::markerset_xml(&set, "placed");
    let back = import(&xml).set;
    assert_eq!(back.names(), set.names());
    for (a, b) in back.markers().iter().zip(set.markers()) {
        assert_eq!((&a.body, a.fixed, &a.opensim_body), (&b.body, b.fixed, &b.opensim_body), "{}", a.name);
        assert!((0..3).all(|k| (a.location[k] - b.location[k]).abs() < 1e-9), "{}", a.name);
    }
    // The written file names the OpenSim bodies, locations as the original file has them.
    let (body, loc) = opensim::opensim_location(set.get("C7").unwrap());
    assert_eq!(body, "torso");
    assert!((0..3).all(|k| (loc[k] - [-0.07, 0.476, 0.0][k]).abs() < 1e-12), "{loc:?}");
}
