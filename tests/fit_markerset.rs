//! `b3d-wgpu fit --markerset`: a Plug-in-Gait-style OpenSim marker set with no BML-MoVi
//! marker, written by the test as a 4.x `.osim` (and a 3.x standalone file), markers made by
//! B3D-99 FK through that set with noise, fitted through the command line; the OpenSim-named
//! `.mot` columns recover the generating angles and `eval` pairs them with an OpenSim-style
//! reference `.mot` column by column.

#[path = "fixtures/markerset/pig.rs"]
mod pig;

use std::path::{Path, PathBuf};
use std::process::Command;

use b3d_wgpu::fit::{example, opensim_angles, opensim_names, MotStyle};

use b3d_wgpu::ik::engine::testing::Rng;
use b3d_wgpu::ik::lm::{State, Targets};
use b3d_wgpu::ik::markerset::opensim::{self, ImportOptions};
use b3d_wgpu::ik::mjcf::orient::{axis_angle, quat_mul_wxyz};
use b3d_wgpu::markers::{self, MarkerTrajectory, Units};
use pig::Form;

/// Marker noise (m, per coordinate, roughly normal).
const NOISE: f64 = 0.001;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("b3d-fitms-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Six frames of the example walk, re-expressed in an OpenSim lab frame (X forward, Y up,
/// Z right) so the pelvis coordinates mean what OpenSim's do.
fn truth_lab() -> (Vec<Vec<f64>>, Vec<f64>, Vec<f64>) {
    let states = example::truth();
    let to_lab = axis_angle(&[1.0, 0.0, 0.0], -std::f64::consts::FRAC_PI_2);
    let picks = [0usize, 2, 4, 6, 8, 10];
    let qs = picks
        .iter()
        .map(|&f| {
            let mut q = states[f].qpos.clone();
            let (p, r) = ([q[0], q[1], q[2]], [q[3], q[4], q[5], q[6]]);
            q[..3].copy_from_slice(&[p[0], p[2], -p[1]]);
            q[3..7].copy_from_slice(&quat_mul_wxyz(&to_lab, &r));
            q
        })
        .collect();
    let times = picks.iter().map(|&f| f as f64 / example::RATE).collect();
    (qs, times, states[0].delta.clone())
}

fn write_inputs(dir: &Path) -> (PathBuf, PathBuf, PathBuf) {
    let osim = dir.join("pig.osim");
    std::fs::write(&osim, pig::osim_xml(Form::V4)).unwrap();
    let tasks = dir.join("ik_tasks.xml");
    std::fs::write(&tasks, pig::ik_tasks_xml()).unwrap();
    let set = opensim::read_markerset(&osim, ImportOptions::default()).unwrap().set;
    let ik = set.ik_model().unwrap();
    let (qs, times, delta) = truth_lab();
    let mut rng = Rng::new(7);
    let frames = qs
        .iter()
        .map(|q| {
            let truth = State { qpos: q.clone(), delta: delta.clone(), offsets: Vec::new() };
            let mut f = Targets::synthetic(&ik, &truth, NOISE, &mut rng).unwrap().positions;
            // An extra column no marker of the set names: reported, not fatal.
            f.push([0.0, 0.0, 0.0]);
            f
        })
        .collect();
    let mut names = set.names();
    names.push("EXTRA".into());
    let traj = MarkerTrajectory { names, times, rate: Some(example::RATE / 2.0), frames, meta: None };
    let trc = dir.join("pig.trc");
    markers::write_trc(&trc, &traj, Units::Millimetres).unwrap();
    (trc, osim, tasks)
}

/// The reference an OpenSim IK run on gait2392 would write: its coordinate names only, knee
/// flexion negative.
fn write_reference(path: &Path) {
    let (qs, times, _) = truth_lab();
    let names = opensim_names();
    let style = MotStyle { knee_flexion_negative: true, ..MotStyle::default() };
    let mut s = format!(
        "Coordinates\nversion=1\nnRows={}\nnColumns={}\ninDegrees=yes\nendheader\ntime",
        qs.len(),
        names.len() + 1
    );
    for n in &names {
        s += &format!("\t{n}");
    }
    s.push('\n');
    for (t, q) in times.iter().zip(&qs) {
        s += &format!("{t:.6}");
        for v in opensim_angles(q, style).unwrap() {
            s += &format!("\t{:.6}", v.to_degrees());
        }
        s.push('\n');
    }
    std::fs::write(path, s).unwrap();
}

#[test]
fn opensim_marker_set_round_trip_recovers_the_angles_and_eval_pairs_the_columns() {
    let dir = tmp("roundtrip");
    let (trc, osim, tasks) = write_inputs(&dir);
    let out = dir.join("out");
    let o = Command::new(env!("CARGO_BIN_EXE_b3d-wgpu"))
        .args([
            "fit",
            trc.to_str().unwrap(),
            "--markerset",
            osim.to_str().unwrap(),
            "--weights",
            tasks.to_str().unwrap(),
        ])
        .args(["--out", out.to_str().unwrap(), "--no-plot", "--knee-flexion-negative", "--scale-frames", "3"])
        .args(["--cold-iterations", "80,80,80", "--warm-iterations", "50,50,50"])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    // The import report names every marker; the unmatched column is reported.
    for (n, _, _) in pig::markers() {
        assert!(stderr.contains(&n), "{n} missing from the report:\n{stderr}");
    }
    assert!(stderr.contains("LAB1") && stderr.contains("re-expressed") && stderr.contains("EXTRA"), "{stderr}");
    let fit = b3d_wgpu::metrics::io::read_recording(&out.join("pig.mot")).unwrap();
    let reference = dir.join("reference.mot");
    write_reference(&reference);
    let truth = b3d_wgpu::metrics::io::read_recording(&reference).unwrap();
    assert_eq!(fit.time.len(), truth.time.len());
    let mut report = Vec::new();
    let mut worst: (String, f64) = (String::new(), 0.0);
    for n in opensim_names() {
        let f = fit.angle(&n).unwrap_or_else(|| panic!("{n} missing from the fit's .mot"));
        let t = truth.angle(&n).unwrap();
        let mut err: Vec<f64> = f.iter().zip(t).map(|(a, b)| (a - b).abs()).collect();
        err.sort_by(f64::total_cmp);
        let median = err[err.len() / 2];
        report.push(format!("{n}: {median:.2}°"));
        if median > worst.1 {
            worst = (n.clone(), median);
        }
    }
    eprintln!("median errors: {}", report.join(", "));
    assert!(worst.1 < 2.0, "worst median error {} {:.2}°; all: {}", worst.0, worst.1, report.join(", "));
    // Knee flexion is written negative, as the reference (gait2392) has it.
    assert!(fit.angle("knee_angle_r").unwrap().iter().all(|v| *v < 0.0));
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("pig.json")).unwrap()).unwrap();
    assert_eq!(json["marker_names"].as_array().unwrap().len(), pig::markers().len());

    let eval = dir.join("eval");
    let o = Command::new(env!("CARGO_BIN_EXE_b3d-wgpu"))
        .args(["eval", "--pred", out.join("pig.mot").to_str().unwrap(), "--ref", reference.to_str().unwrap()])
        .args(["--out", eval.to_str().unwrap(), "--no-plots"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let csv = std::fs::read_to_string(eval.join("joints.csv")).unwrap();
    let scored: Vec<&str> = csv.lines().skip(1).map(|l| l.split(',').nth(1).unwrap()).collect();
    for n in opensim_names() {
        assert!(scored.contains(&n.as_str()), "eval did not pair {n}: {scored:?}");
    }
    for line in csv.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let mjae: f64 = f[4].parse().unwrap();
        assert!(mjae < 2.0, "{line}");
    }
}

#[test]
fn unusable_marker_sets_fail_before_fitting_with_the_reason() {
    let dir = tmp("errors");
    let trc = dir.join("walk.trc");
    std::fs::copy(Path::new(env!("CARGO_MANIFEST_DIR")).join("data/walk.trc"), &trc).unwrap();
    let run = |set: &str, name: &str| {
        let p = dir.join(name);
        std::fs::write(&p, set).unwrap();
        let o = Command::new(env!("CARGO_BIN_EXE_b3d-wgpu"))
            .args(["fit", trc.to_str().unwrap(), "--markerset", p.to_str().unwrap(), "--out", dir.to_str().unwrap()])
            .output()
            .unwrap();
        assert!(!o.status.success());
        String::from_utf8_lossy(&o.stderr).into_owned()
    };
    let unknown = pig::markerset_xml(Form::V3).replacen("<body>calcn_r</body>", "<body>foot_r</body>", 1);
    let err = run(&unknown, "unknown.xml");
    assert!(err.contains("unknown.xml:") && err.contains("RHEE") && err.contains("foot_r"), "{err}");
    let one = "<OpenSimDocument Version=\"30000\"><MarkerSet><objects>\
        <Marker name=\"A\"><body>femur_r</body><location>0 -0.1 0.05</location></Marker>\
        <Marker name=\"B\"><body>femur_r</body><location>0 -0.3 0.05</location></Marker>\
        </objects></MarkerSet></OpenSimDocument>";
    let err = run(one, "one.xml");
    assert!(err.contains("femur_r") && err.contains("unobservable"), "{err}");
    let err = run("<OpenSimDocument><MarkerSet><objects><Marker name=\"A\">", "cut.xml");
    assert!(err.contains("cut.xml:1") && err.contains("malformed"), "{err}");
}

/// The Plug-in-Gait-style `.osim` with its bony landmarks marked `<fixed>true</fixed>`.
fn osim_with_fixed() -> String {
    const FIXED: &[&str] = &["ASI", "PSI", "KNE", "ANK", "HEE", "MT5", "TOE", "SHO", "ELB", "WRA", "WRB", "C7", "CLAV"];
    let text = pig::osim_xml(Form::V4);
    let mut parts = text.split("<Marker name=\"");
    let mut out = parts.next().unwrap().to_string();
    for p in parts {
        let name = &p[..p.find('"').unwrap()];
        let fixed = FIXED.iter().any(|f| name.trim_start_matches(['R', 'L']) == *f || name == *f);
        out += "<Marker name=\"";
        out += &if fixed { p.replacen("<fixed>false</fixed>", "<fixed>true</fixed>", 1) } else { p.to_string() };
    }
    out
}

#[test]
fn static_trial_through_the_command_line_writes_a_marker_set_that_reads_back() {
    let dir = tmp("static");
    let osim = dir.join("pig.osim");
    std::fs::write(&osim, osim_with_fixed()).unwrap();
    let set = opensim::read_markerset(&osim, ImportOptions::default()).unwrap().set;
    let ik = set.ik_model().unwrap();
    let (qs, times, delta) = truth_lab();
    // Skin markers 25 mm off the set's locations, the same in both trials.
    let mut offsets = vec![0.0; 3 * ik.model.sites.len()];
    for (m, &s) in set.markers().iter().zip(&ik.marker_sites) {
        if !m.fixed {
            offsets[3 * s + 1] = 0.025;
        }
    }
    let mut rng = Rng::new(11);
    let mut frames = |qs: &[Vec<f64>]| -> Vec<Vec<[f64; 3]>> {
        qs.iter()
            .map(|q| {
                let st = State { qpos: q.clone(), delta: delta.clone(), offsets: offsets.clone() };
                Targets::synthetic(&ik, &st, NOISE, &mut rng).unwrap().positions
            })
            .collect()
    };
    let standing: Vec<Vec<f64>> = (0..4)
        .map(|_| {
            let mut q = qs[0].clone();
            let b = b3d_wgpu::ik::b3d99::B3d99::get();
            for j in &b.model.joints {
                if j.kind == b3d_wgpu::ik::mjcf::JointType::Hinge {
                    q[j.qpos_adr] = b.model.qpos0[j.qpos_adr];
                }
                if j.kind == b3d_wgpu::ik::mjcf::JointType::Ball {
                    q[j.qpos_adr..j.qpos_adr + 4].copy_from_slice(&[1.0, 0.0, 0.0, 0.0]);
                }
            }
            q
        })
        .collect();
    let write = |name: &str, f: Vec<Vec<[f64; 3]>>, times: Vec<f64>| {
        let traj =
            MarkerTrajectory { names: set.names(), times, rate: Some(example::RATE / 2.0), frames: f, meta: None };
        let p = dir.join(name);
        markers::write_trc(&p, &traj, Units::Millimetres).unwrap();
        p
    };
    let stat = write("static.trc", frames(&standing), vec![0.0, 0.1, 0.2, 0.3]);
    let walk = write("walk.trc", frames(&qs), times);
    let fit = |extra: &[&str], set: &Path, out: &Path| {
        Command::new(env!("CARGO_BIN_EXE_b3d-wgpu"))
            .args(["fit", walk.to_str().unwrap(), "--markerset", set.to_str().unwrap()])
            .args(["--out", out.to_str().unwrap(), "--no-plot", "--scale-frames", "2"])
            .args(["--cold-iterations", "40,40,40", "--warm-iterations", "30,30,30"])
            .args(extra)
            .output()
            .unwrap()
    };
    // The two ways of giving a static trial exclude each other; a bad range says what it wants.
    let o = fit(&["--static", stat.to_str().unwrap(), "--static-frames", "0:2"], &osim, &dir);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("--static") && err.contains("--static-frames"), "{err}");
    for bad in ["3", "2:1", "0:99", "0:1.5s"] {
        let o = fit(&["--static-frames", bad], &osim, &dir);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && err.contains("--static-frames"), "{bad}: {err}");
    }
    let out = dir.join("out");
    let o = fit(&["--static", stat.to_str().unwrap()], &osim, &out);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(err.contains("static trial"), "{err}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("walk.json")).unwrap()).unwrap();
    let placed = json["placement"]["markers"].as_array().unwrap();
    assert_eq!(placed.len(), set.len());
    for m in placed {
        let moved = m["moved_mm"].as_f64().unwrap();
        let want = if m["fixed"].as_bool().unwrap() { 0.0 } else { 25.0 };
        assert!((moved - want).abs() < 8.0, "{}: moved {moved:.1} mm, placed {want} mm off", m["name"]);
    }
    // The placed set goes back in through --markerset.
    let xml = out.join("walk_markers.xml");
    let back = opensim::read_markerset(&xml, ImportOptions::default()).unwrap().set;
    assert_eq!(back.names(), set.names());
    let o = fit(&[], &xml, &dir.join("again"));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // A frame range of the trial itself works too.
    let o = fit(&["--static-frames", "0:1"], &osim, &dir.join("frames"));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}
