//! Photo → B3D-99 end to end (docs/infer.md) with tiny random weights: a SAM-3D-Body checkpoint
//! of small widths (every stage), its 500-vertex rig with a marker map for it, and a random
//! biomechanical head, on the shipped image `tests/fixtures/infer/figure.png`.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use b3d_wgpu::body::{BodyError, BodyOptions, ImageRequest};
use b3d_wgpu::engine::testing::gpu;
use b3d_wgpu::ik::lm::Config;
use b3d_wgpu::model::biomech_head::{HeadConfig, HeadWeights};
use b3d_wgpu::model::marker_map::MarkerMap;
use b3d_wgpu::model::sam3d::crop::RgbImage;
use b3d_wgpu::pipeline::{IkDevice, Mode, PersonOutcome, Pipeline, PipelineError, PipelineOptions};
use common::tiny_sam3d::{checkpoint, token_dim};

const IMAGE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/infer/figure.png");
/// Vertices of the decoder fixture's rig.
const RIG_VERTICES: usize = 500;

struct Files {
    dir: PathBuf,
    sam3d: PathBuf,
    head: PathBuf,
    map: PathBuf,
}

fn files(tag: &str) -> Files {
    let dir = std::env::temp_dir().join(format!("b3d-infer-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let sam3d = checkpoint(&dir);
    let head = dir.join("head.safetensors");
    HeadWeights::random(HeadConfig { token: token_dim(), hidden: 48 }, 7).save(&head).unwrap();
    let map = dir.join("map.json");
    MarkerMap::b3d99_default().remap_vertices(RIG_VERTICES).save(&map).unwrap();
    Files { dir, sam3d, head, map }
}

/// Short schedules: the tests check directions (lower residuals), not convergence.
fn options(f: &Files, mode: Mode, device: IkDevice) -> PipelineOptions {
    PipelineOptions {
        body: BodyOptions { decoder_heads: Some(2), ..Default::default() },
        head: Some(f.head.clone()),
        mapping: Some(f.map.clone()),
        mode: Some(mode),
        warm: Config::warm().with_iterations(&[8, 8, 8]),
        cold: Config::cold().with_iterations(&[15, 15, 15]),
        ik_device: device,
    }
}

fn image() -> image::RgbImage {
    image::open(IMAGE).unwrap().to_rgb8()
}

fn run(p: &Pipeline, img: &image::RgbImage, boxes: &[[f32; 4]]) -> Vec<PersonOutcome> {
    let rgb = RgbImage::new(img.width() as usize, img.height() as usize, img.as_raw()).unwrap();
    let mut out = p.run(&[ImageRequest { image: rgb, boxes, intrinsics: None }]).unwrap();
    assert_eq!(out.len(), 1);
    out.pop().unwrap()
}

#[test]
fn every_mode_runs_and_the_ik_lowers_the_head_residual() {
    let (_g, gpu) = gpu();
    let f = files("modes");
    let img = image();
    let boxes = [[90.0, 30.0, 250.0, 390.0], [60.0, 20.0, 280.0, 395.0]];
    let mut head_rms = Vec::new();
    for (mode, device) in [(Mode::Head, IkDevice::Gpu), (Mode::HeadIk, IkDevice::Gpu), (Mode::Ik, IkDevice::Gpu)] {
        let p = Pipeline::load(&gpu, &f.sam3d, &options(&f, mode, device)).unwrap();
        assert_eq!(p.mode(), mode);
        let a = run(&p, &img, &boxes);
        assert_eq!(a.len(), 2, "{mode}");
        for (j, r) in a.iter().enumerate() {
            let r = r.as_ref().unwrap_or_else(|e| panic!("{mode} person {j}: {e}"));
            let s = &r.fitted.solution.state;
            assert_eq!(s.qpos.len(), 99);
            assert_eq!(s.delta.len(), 14);
            assert_eq!(r.targets.len(), 102);
            assert_eq!(r.fitted.sites.len(), 102);
            assert_eq!(r.fitted.angles.len(), b3d_wgpu::ik::angles::names().len());
            assert!(r.fitted.solution.rms.is_finite() && r.fitted.solution.rms > 0.0, "{mode}");
            assert!(r.fitted.angles.iter().all(|a| a.is_finite()), "{mode}");
            let json = r.to_json("given");
            assert_eq!(json["b3d99"]["markers"].as_array().unwrap().len(), 102);
            assert_eq!(json["b3d99"]["joint_centres"].as_object().unwrap().len(), 19);
            assert_eq!(json["b3d99"]["scale_groups"].as_object().unwrap().len(), 14);
            assert!(json["b3d99"]["angles_deg"]["knee_flexion_r"].is_number(), "{json}");
            match mode {
                Mode::Head => {
                    assert!(r.head.is_some());
                    head_rms.push(r.fitted.solution.rms);
                }
                Mode::HeadIk => {
                    // The warm IK starts at the head's answer and never ends above it: checked
                    // on the solver's own result (a kept head answer would leave a note).
                    let h = r.head.as_ref().unwrap();
                    assert_eq!(h.solution.rms, head_rms[j], "head evaluation differs between modes");
                    assert!(r.notes.is_empty(), "{:?}", r.notes);
                    assert!(
                        r.fitted.solution.cost <= h.solution.cost,
                        "{} > {}",
                        r.fitted.solution.cost,
                        h.solution.cost
                    );
                    assert!(
                        r.fitted.solution.rms < h.solution.rms,
                        "head+ik {} vs head {}",
                        r.fitted.solution.rms,
                        h.solution.rms
                    );
                }
                Mode::Ik => {
                    assert!(r.head.is_none());
                    assert!(
                        r.fitted.solution.rms < head_rms[j],
                        "ik {} vs head {}",
                        r.fitted.solution.rms,
                        head_rms[j]
                    );
                }
            }
        }
        // Bit-identical on a second run.
        let b = run(&p, &img, &boxes);
        for (x, y) in a.iter().zip(&b) {
            let (x, y) = (x.as_ref().unwrap(), y.as_ref().unwrap());
            assert_eq!(x.to_json("given").to_string(), y.to_json("given").to_string(), "{mode}: runs differ");
        }
    }
    std::fs::remove_dir_all(&f.dir).ok();
}

#[test]
fn the_warm_ik_never_increases_the_objective() {
    let (_g, gpu) = gpu();
    let f = files("warm");
    let img = image();
    let boxes = [[90.0, 30.0, 250.0, 390.0], [40.0, 10.0, 300.0, 395.0], [120.0, 200.0, 220.0, 380.0]];
    for seed in [1u64, 2, 3] {
        let head = f.dir.join(format!("head{seed}.safetensors"));
        HeadWeights::random(HeadConfig { token: token_dim(), hidden: 32 }, seed).save(&head).unwrap();
        // The paper's warm schedule [100, 100, 100].
        let opts =
            PipelineOptions { head: Some(head), warm: Config::warm(), ..options(&f, Mode::HeadIk, IkDevice::Gpu) };
        let p = Pipeline::load(&gpu, &f.sam3d, &opts).unwrap();
        for (j, r) in run(&p, &img, &boxes).into_iter().enumerate() {
            let r = r.unwrap();
            let h = r.head.as_ref().unwrap();
            // A solve that ended above its start would have been replaced by the head's answer,
            // with a note saying so.
            assert!(r.notes.is_empty(), "seed {seed} person {j}: {:?}", r.notes);
            assert!(
                r.fitted.solution.cost <= h.solution.cost,
                "seed {seed} person {j}: {} > {}",
                r.fitted.solution.cost,
                h.solution.cost
            );
        }
    }
    std::fs::remove_dir_all(&f.dir).ok();
}

#[test]
fn the_cpu_and_gpu_ik_agree() {
    let (_g, gpu) = gpu();
    let f = files("devices");
    let img = image();
    let rms: Vec<f64> = [IkDevice::Gpu, IkDevice::Cpu]
        .into_iter()
        .map(|d| {
            let p = Pipeline::load(&gpu, &f.sam3d, &options(&f, Mode::HeadIk, d)).unwrap();
            run(&p, &img, &[]).remove(0).unwrap().fitted.solution.rms
        })
        .collect();
    // f32 on the device, f64 on the host, the same schedule: the same basin to a millimetre.
    assert!((rms[0] - rms[1]).abs() < 1e-3, "gpu {} vs cpu {}", rms[0], rms[1]);
    std::fs::remove_dir_all(&f.dir).ok();
}

#[test]
fn a_box_outside_the_image_fails_alone() {
    let (_g, gpu) = gpu();
    let f = files("outside");
    let p = Pipeline::load(&gpu, &f.sam3d, &options(&f, Mode::Head, IkDevice::Gpu)).unwrap();
    let img = image();
    let out = run(&p, &img, &[[1000.0, 1000.0, 1200.0, 1300.0], [90.0, 30.0, 250.0, 390.0], [5.0, 5.0, 5.0, 9.0]]);
    assert_eq!(out.len(), 3);
    match &out[0] {
        Err(PipelineError::Body(BodyError::Outside { index: 0, width: 320, height: 400, .. })) => {}
        other => panic!("{:?}", other.as_ref().map(|_| ())),
    }
    assert!(out[0].as_ref().unwrap_err().to_string().contains("outside the 320x400 image"));
    assert!(out[1].is_ok());
    let e = out[2].as_ref().unwrap_err().to_string();
    assert!(e.contains("person box 2"), "{e}");
    std::fs::remove_dir_all(&f.dir).ok();
}

#[test]
fn bad_combinations_are_refused_by_name() {
    let (_g, gpu) = gpu();
    let f = files("bad");
    // A head mode without head weights.
    let opts = PipelineOptions { head: None, ..options(&f, Mode::HeadIk, IkDevice::Gpu) };
    let e = Pipeline::load(&gpu, &f.sam3d, &opts).err().unwrap();
    assert!(matches!(e, PipelineError::NoHead { mode: Mode::HeadIk }), "{e}");
    assert!(e.to_string().contains("use the `ik` mode"), "{e}");
    // No head and no mode: ik.
    let opts = PipelineOptions { head: None, mode: None, ..options(&f, Mode::Ik, IkDevice::Gpu) };
    assert_eq!(Pipeline::load(&gpu, &f.sam3d, &opts).unwrap().mode(), Mode::Ik);
    // A head for another token width.
    let wide = f.dir.join("wide.safetensors");
    HeadWeights::random(HeadConfig { token: token_dim() + 8, hidden: 16 }, 1).save(&wide).unwrap();
    let opts = PipelineOptions { head: Some(wide.clone()), ..options(&f, Mode::Head, IkDevice::Gpu) };
    let e = Pipeline::load(&gpu, &f.sam3d, &opts).err().unwrap().to_string();
    assert!(e.contains(&wide.display().to_string()) && e.contains(&format!("{}", token_dim() + 8)), "{e}");
    // The full-size marker map against the 500-vertex rig: the marker and index are named.
    let opts = PipelineOptions { mapping: None, ..options(&f, Mode::Ik, IkDevice::Gpu) };
    let e = Pipeline::load(&gpu, &f.sam3d, &opts).err().unwrap().to_string();
    assert!(e.contains("500"), "{e}");
    std::fs::remove_dir_all(&f.dir).ok();
}

fn bin(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_b3d-wgpu")).args(args).env("RUST_BACKTRACE", "0").output().unwrap()
}

fn s(p: &Path) -> String {
    p.display().to_string()
}

#[test]
fn infer_writes_every_output_and_skips_what_it_cannot_read() {
    let f = files("cli");
    let out = f.dir.join("out");
    let common = ["--weights", &s(&f.sam3d), "--mapping", &s(&f.map), "--heads", "2", "--iterations", "5,5,5"];
    let head = s(&f.head);
    let o = bin(&[&["infer", IMAGE, "--head", &head, "--out", &s(&out)], &common[..]].concat());
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("mode head+ik"), "{stdout}");
    for name in ["figure.b3d.json", "figure.obj", "figure.overlay.png"] {
        assert!(out.join(name).is_file(), "{name} missing");
    }
    let doc: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("figure.b3d.json")).unwrap()).unwrap();
    let p0 = &doc["persons"][0];
    assert_eq!(p0["box_source"], "whole image (no box given)");
    assert_eq!(p0["box"], serde_json::json!([0.0, 0.0, 320.0, 400.0]));
    assert!(p0["b3d99"]["marker_rms_m"].as_f64().unwrap() < p0["head"]["marker_rms_m"].as_f64().unwrap());
    let overlay = image::open(out.join("figure.overlay.png")).unwrap();
    assert_eq!((overlay.width(), overlay.height()), (320, 400));
    // The same command again: the same bytes.
    let first = std::fs::read(out.join("figure.b3d.json")).unwrap();
    let o = bin(&[&["infer", IMAGE, "--head", &head, "--out", &s(&out)], &common[..]].concat());
    assert!(o.status.success());
    assert_eq!(first, std::fs::read(out.join("figure.b3d.json")).unwrap(), "two runs differ");

    // A folder of frames (PNG and JPEG) with an unreadable one, in ik mode without a head.
    let frames = f.dir.join("walk");
    std::fs::create_dir_all(&frames).unwrap();
    std::fs::copy(IMAGE, frames.join("f000.png")).unwrap();
    image::open(IMAGE).unwrap().to_rgb8().save(frames.join("f001.jpg")).unwrap();
    std::fs::write(frames.join("f002.png"), b"not a png").unwrap();
    let seq_out = f.dir.join("seq");
    let o = bin(&[&["infer", &s(&frames), "--mode", "ik", "--out", &s(&seq_out)], &common[..]].concat());
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "an unreadable frame must fail the run");
    assert!(stderr.contains("1 failure") && stderr.contains("f002.png"), "{stderr}");
    for name in ["f000.b3d.json", "f000.obj", "f000.overlay.png", "f001.b3d.json", "walk.mot", "walk.json", "walk.png"]
    {
        assert!(seq_out.join(name).is_file(), "{name} missing");
    }
    assert!(!seq_out.join("f002.b3d.json").exists());
    let mot = std::fs::read_to_string(seq_out.join("walk.mot")).unwrap();
    assert!(mot.contains("nRows=2"), "{mot}");
    assert!(mot.contains("knee_angle_r"), "{mot}");
    let doc: serde_json::Value =
        serde_json::from_slice(&std::fs::read(seq_out.join("f001.b3d.json")).unwrap()).unwrap();
    assert_eq!(doc["mode"], "ik");
    assert!(doc["persons"][0]["head"].is_null());

    // A box outside the image fails that person only: the other is written, the run says so.
    let boxed = f.dir.join("boxed");
    let o = bin(&[
        &[
            "infer",
            IMAGE,
            "--mode",
            "ik",
            "--bbox",
            "900,900,1000,1100",
            "--bbox",
            "90,30,250,390",
            "--out",
            &s(&boxed),
        ],
        &common[..],
    ]
    .concat());
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && stderr.contains("figure.png person 0") && stderr.contains("outside"), "{stderr}");
    let doc: serde_json::Value =
        serde_json::from_slice(&std::fs::read(boxed.join("figure.b3d.json")).unwrap()).unwrap();
    assert!(doc["persons"][0]["error"].as_str().unwrap().contains("outside the 320x400 image"), "{doc}");
    assert_eq!(doc["persons"][1]["box_source"], "given");
    assert!(doc["persons"][1]["b3d99"]["marker_rms_m"].is_number());

    // Named errors: a head mode without a head, a bad box list.
    let o = bin(&[&["infer", IMAGE, "--mode", "head", "--out", &s(&seq_out)], &common[..]].concat());
    assert!(String::from_utf8_lossy(&o.stderr).contains("needs biomechanical head weights"));
    let boxes = f.dir.join("boxes.json");
    std::fs::write(&boxes, r#"{"figure.png": [[1, 2, 3]]}"#).unwrap();
    let o = bin(&[&["infer", IMAGE, "--boxes", &s(&boxes), "--out", &s(&seq_out)], &common[..]].concat());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("boxes.json") && e.contains("`figure.png` box 0 has 3 numbers"), "{e}");
    std::fs::remove_dir_all(&f.dir).ok();
}

/// A SAM-3D-Body estimate whose "joints" are exactly B3D-99's markers on a known subject: the
/// subject faces the camera 3 m away, knees, hips and elbows flexed, segments scaled. The cold
/// IK of the `ik` mode must recover the pose and the joint centres through the target frame.
#[test]
fn the_ik_mode_recovers_a_known_subject_seen_by_the_camera() {
    use b3d_wgpu::ik::b3d99::B3d99;
    use b3d_wgpu::model::marker_map::{target_to_camera, Source};
    use b3d_wgpu::model::sam3d::crop::CropGeometry;
    use b3d_wgpu::model::sam3d::decoder::BodyOutput;

    let (_g, gpu) = gpu();
    let f = files("known");
    let b = B3d99::get();
    let m = &b.model;
    let mut q = b.neutral();
    let set = |q: &mut Vec<f64>, j: &str, v: f64| q[b.qpos_of(j).unwrap()] = v;
    set(&mut q, "knee_angle_r", 0.6);
    set(&mut q, "knee_angle_l", 0.25);
    set(&mut q, "elbow_flex_r", 0.9);
    set(&mut q, "elbow_flex_l", 0.4);
    set(&mut q, "ankle_angle_r", 0.15);
    // Hips flexed about the femur's z (ball joints: w, x, y, z).
    for (hip, a) in [("hip_r", 0.35f64), ("hip_l", -0.1)] {
        let i = b.qpos_of(hip).unwrap();
        q[i..i + 4].copy_from_slice(&[(a / 2.0).cos(), 0.0, 0.0, (a / 2.0).sin()]);
    }
    // Facing the camera (the model's anterior +x turned to −y), 3 m in front of it, and turned
    // a little further so the pose is not axis-aligned.
    let yaw = -std::f64::consts::FRAC_PI_2 + 0.3;
    q[0..3].copy_from_slice(&[0.2, 3.0, 0.1]);
    q[3..7].copy_from_slice(&[(yaw / 2.0).cos(), 0.0, 0.0, (yaw / 2.0).sin()]);
    let mut delta = vec![0.0; 14];
    delta[13] = 0.06; // overall
    delta[1] = 0.03; // thigh r
    let scales = b.scale.body_scales(&delta).unwrap();
    let truth =
        b3d_wgpu::ik::fk::forward(m, &q, &b3d_wgpu::ik::fk::Params { scales: Some(&scales), offsets: None }).unwrap();

    // The estimate: 127 joints, the first 102 at the markers (camera frame, minus cam_t).
    let cam_t = [0.05, -0.1, 0.2];
    let mut joints = vec![0.0; 127 * 3];
    for (k, &s) in b.marker_sites.iter().enumerate() {
        let c = target_to_camera(truth.site_xpos[s]);
        for i in 0..3 {
            joints[3 * k + i] = c[i] - cam_t[i];
        }
    }
    let body = BodyOutput { joint_coords: joints, cam_t, ..BodyOutput::zeros(RIG_VERTICES, 127, 70, token_dim()) };
    let mut map = MarkerMap::b3d99_default();
    for (k, e) in map.entries.iter_mut().enumerate() {
        e.source = Source::Joint(k);
    }
    let opts = PipelineOptions { cold: Config::cold(), ..options(&f, Mode::Ik, IkDevice::Gpu) };
    let p = Pipeline::with_map(&gpu, &f.sam3d, &opts, Mode::Ik, map).unwrap();
    let crop = CropGeometry::new(0, [0.0, 0.0, 100.0, 200.0], 1.25, 512).unwrap();
    let est = b3d_wgpu::body::PersonEstimate { bbox: [0.0, 0.0, 100.0, 200.0], crop, condition: [0.0; 3], body };
    let r = p.fit_estimates(vec![vec![Ok(est)]]).unwrap().remove(0).remove(0).unwrap();

    assert!(r.fitted.solution.rms < 0.002, "marker RMS {} m", r.fitted.solution.rms);
    let names = b3d_wgpu::ik::angles::names();
    let want = b3d_wgpu::ik::angles::clinical_angles(b, &q).unwrap();
    for n in [
        "hip_flexion_r",
        "hip_flexion_l",
        "knee_flexion_r",
        "knee_flexion_l",
        "ankle_dorsiflexion_r",
        "elbow_flexion_r",
        "elbow_flexion_l",
    ] {
        let i = names.iter().position(|x| x == n).unwrap();
        let (got, exp) = (r.fitted.angles[i].to_degrees(), want[i].to_degrees());
        assert!((got - exp).abs() < 1.0, "{n}: {got:.2}° vs {exp:.2}°");
    }
    for n in b3d_wgpu::metrics::eval::COMMON_19 {
        let i = m.body_id(n).unwrap();
        let (g, w) = (r.fitted.bodies[i], truth.xpos[i]);
        let d = ((g[0] - w[0]).powi(2) + (g[1] - w[1]).powi(2) + (g[2] - w[2]).powi(2)).sqrt();
        assert!(d < 0.005, "{n}: {d} m off");
    }
    std::fs::remove_dir_all(&f.dir).ok();
}

#[test]
fn infer_runs_a_manifest_and_skips_what_is_done() {
    let f = files("manifest");
    let frames = f.dir.join("clip");
    std::fs::create_dir_all(&frames).unwrap();
    std::fs::copy(IMAGE, frames.join("f000.png")).unwrap();
    std::fs::copy(IMAGE, frames.join("f001.png")).unwrap();
    std::fs::copy(IMAGE, f.dir.join("photo.png")).unwrap();
    let manifest = f.dir.join("m.csv");
    std::fs::write(&manifest, "input,name,fps\nphoto.png,subject1_photo,\nclip,subject1_clip,50\n").unwrap();
    let out = f.dir.join("out");
    let args = [
        "infer",
        "--manifest",
        &s(&manifest),
        "--mode",
        "ik",
        "--out",
        &s(&out),
        "--weights",
        &s(&f.sam3d),
        "--mapping",
        &s(&f.map),
        "--heads",
        "2",
        "--iterations",
        "5,5,5",
    ];
    let o = bin(&args);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}\n{stdout}", String::from_utf8_lossy(&o.stderr));
    for name in [
        "subject1_photo.b3d.json",
        "subject1_photo.overlay.png",
        "subject1_clip/f000.b3d.json",
        "subject1_clip/f001.obj",
        "subject1_clip.mot",
        "subject1_clip.json",
        "subject1_clip.png",
        ".b3d-status/subject1_clip.json",
    ] {
        assert!(out.join(name).is_file(), "{name} missing:\n{stdout}");
    }
    // The row's fps sets the sequence's time column (1 / 50 s).
    let mot = std::fs::read_to_string(out.join("subject1_clip.mot")).unwrap();
    assert!(mot.lines().any(|l| l.starts_with("0.020000\t")), "{mot}");
    let status: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join(".b3d-status/subject1_clip.json")).unwrap()).unwrap();
    assert_eq!(status["state"], "done");
    assert_eq!(status["outputs"].as_array().unwrap().len(), 2 * 3 + 3, "{status}");
    // Again: nothing is processed, both rows are skipped.
    let o = bin(&args);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success());
    assert!(stdout.contains("0 to process, 2 done before") && stdout.matches("skipped").count() == 2, "{stdout}");
    std::fs::remove_dir_all(&f.dir).ok();
}

#[test]
fn a_list_with_times_sets_the_sequence_times_and_folders_sort_naturally() {
    let f = files("times");
    let clip = f.dir.join("clip");
    std::fs::create_dir_all(&clip).unwrap();
    for n in ["f10.png", "f9.png"] {
        std::fs::copy(IMAGE, clip.join(n)).unwrap();
    }
    let list = f.dir.join("walk.txt");
    std::fs::write(&list, "# frame  time (s)\nclip/f9.png 0.125\nclip/f10.png 0.2\n").unwrap();
    let out = f.dir.join("out");
    let common =
        ["--mode", "ik", "--weights", &s(&f.sam3d), "--mapping", &s(&f.map), "--heads", "2", "--iterations", "3,3,3"];
    let o = bin(&[&["infer", &s(&list), "--out", &s(&out)], &common[..]].concat());
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let mot = std::fs::read_to_string(out.join("walk.mot")).unwrap();
    let times: Vec<&str> =
        mot.lines().skip_while(|l| !l.starts_with("time")).skip(1).map(|l| l.split('\t').next().unwrap()).collect();
    assert_eq!(times, ["0.125000", "0.200000"], "{mot}");
    // The folder itself: time = frame / fps (its natural order, f9 before f10, is unit-tested).
    let o = bin(&[&["infer", &s(&clip), "--fps", "10", "--out", &s(&out)], &common[..]].concat());
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let doc: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("f9.b3d.json")).unwrap()).unwrap();
    assert!(doc["image"].as_str().unwrap().ends_with("f9.png"));
    let mot = std::fs::read_to_string(out.join("clip.mot")).unwrap();
    assert!(mot.contains("\n0.000000\t") && mot.contains("\n0.100000\t"), "{mot}");
    // A list whose times go back is refused with the line.
    std::fs::write(&list, "clip/f9.png 0.2\nclip/f10.png 0.1\n").unwrap();
    let o = bin(&[&["infer", &s(&list), "--out", &s(&out)], &common[..]].concat());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && e.contains("walk.txt:2") && e.contains("not after"), "{e}");
    std::fs::remove_dir_all(&f.dir).ok();
}

#[test]
fn a_sequence_without_boxes_tracks_the_person_from_the_previous_frame() {
    let f = files("track");
    let clip = f.dir.join("clip");
    std::fs::create_dir_all(&clip).unwrap();
    for n in ["f1.png", "f2.png", "f3.png"] {
        std::fs::copy(IMAGE, clip.join(n)).unwrap();
    }
    let out = f.dir.join("out");
    let common =
        ["--mode", "ik", "--weights", &s(&f.sam3d), "--mapping", &s(&f.map), "--heads", "2", "--iterations", "3,3,3"];
    let o = bin(&[&["infer", &s(&clip), "--out", &s(&out)], &common[..]].concat());
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let doc = |n: &str| -> serde_json::Value {
        serde_json::from_slice(&std::fs::read(out.join(format!("{n}.b3d.json"))).unwrap()).unwrap()
    };
    let (d1, d2) = (doc("f1"), doc("f2"));
    assert_eq!(d1["persons"][0]["box_source"], "whole image (no box given)");
    // The box frame 2 got is frame 1's keypoint box, 10% wider each side, clipped to the image.
    let kp: Vec<[f64; 2]> = d1["persons"][0]["mhr"]["keypoints_2d_px"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| [p[0].as_f64().unwrap(), p[1].as_f64().unwrap()])
        .filter(|p| (0.0..=320.0).contains(&p[0]) && (0.0..=400.0).contains(&p[1]))
        .collect();
    assert!(kp.len() >= 3, "the test weights put fewer than 3 keypoints in the image: nothing to track");
    let (x0, x1) = kp.iter().fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p[0]), b.max(p[0])));
    let (y0, y1) = kp.iter().fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p[1]), b.max(p[1])));
    let want = [
        (x0 - 0.1 * (x1 - x0)).max(0.0),
        (y0 - 0.1 * (y1 - y0)).max(0.0),
        (x1 + 0.1 * (x1 - x0)).min(320.0),
        (y1 + 0.1 * (y1 - y0)).min(400.0),
    ];
    let got: Vec<f64> = d2["persons"][0]["box"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    assert_eq!(d2["persons"][0]["box_source"], "tracked: the previous frame's keypoints", "{d2}");
    for (g, w) in got.iter().zip(want) {
        assert!((g - w).abs() < 1e-3, "{got:?} vs {want:?}");
    }
    // --no-track: every frame is the whole image again.
    let o = bin(&[&["infer", &s(&clip), "--no-track", "--out", &s(&out)], &common[..]].concat());
    assert!(o.status.success());
    assert_eq!(doc("f3")["persons"][0]["box_source"], "whole image (no box given)");
    std::fs::remove_dir_all(&f.dir).ok();
}

#[test]
fn infer_reads_an_h264_video_as_a_sequence() {
    let f = files("video");
    let img = image();
    let frames: Vec<image::RgbImage> = (0..3).map(|_| img.clone()).collect();
    let video = f.dir.join("walk.mp4");
    common::mp4::write(&video, &frames, 25);
    let out = f.dir.join("out");
    let common =
        ["--mode", "ik", "--weights", &s(&f.sam3d), "--mapping", &s(&f.map), "--heads", "2", "--iterations", "3,3,3"];
    let o = bin(&[&["infer", &s(&video), "--out", &s(&out)], &common[..]].concat());
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for n in ["walk_00000.b3d.json", "walk_00002.overlay.png", "walk.mot", "walk.png"] {
        assert!(out.join(n).is_file(), "{n} missing");
    }
    let mot = std::fs::read_to_string(out.join("walk.mot")).unwrap();
    let times: Vec<&str> =
        mot.lines().skip_while(|l| !l.starts_with("time")).skip(1).map(|l| l.split('\t').next().unwrap()).collect();
    assert_eq!(times, ["0.000000", "0.040000", "0.080000"], "{mot}");
    let overlay = image::open(out.join("walk_00001.overlay.png")).unwrap();
    assert_eq!((overlay.width(), overlay.height()), (320, 400));
    // Not a video the decoder reads: refused up front, naming the file and the conversion.
    let bad = f.dir.join("bad.mp4");
    std::fs::write(&bad, b"\0\0\0\x18ftypisomnot a movie at all").unwrap();
    let o = bin(&[&["infer", &s(&bad), "--out", &s(&out)], &common[..]].concat());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && e.contains("bad.mp4") && e.contains("ffmpeg"), "{e}");
    std::fs::remove_dir_all(&f.dir).ok();
}

/// Sum over frames of the squared second differences of the scalar coordinates (hinges and
/// slides): how much a trajectory jitters.
fn jitter(q: &[Vec<f64>]) -> f64 {
    use b3d_wgpu::ik::mjcf::JointType;
    let m = &b3d_wgpu::ik::b3d99::B3d99::get().model;
    let scalars: Vec<usize> =
        m.joints.iter().filter(|j| matches!(j.kind, JointType::Hinge | JointType::Slide)).map(|j| j.qpos_adr).collect();
    q.windows(3).map(|w| scalars.iter().map(|&a| (w[0][a] - 2.0 * w[1][a] + w[2][a]).powi(2)).sum::<f64>()).sum()
}

#[test]
fn a_sequence_is_refined_over_time_with_one_scale_and_its_angles_filtered() {
    let f = files("temporal");
    let frames = f.dir.join("walk");
    std::fs::create_dir_all(&frames).unwrap();
    // The figure slides 5 px per frame, so every frame's answer differs a little.
    let img = image();
    let n = 10;
    for k in 0..n {
        let dx = 5 * k as i64 - 20;
        let shifted = image::RgbImage::from_fn(img.width(), img.height(), |x, y| {
            let sx = (x as i64 - dx).clamp(0, img.width() as i64 - 1) as u32;
            *img.get_pixel(sx, y)
        });
        shifted.save(frames.join(format!("f{k:03}.png"))).unwrap();
    }
    let out = f.dir.join("out");
    let o = bin(&[
        "infer",
        &s(&frames),
        "--weights",
        &s(&f.sam3d),
        "--mapping",
        &s(&f.map),
        "--heads",
        "2",
        "--head",
        &s(&f.head),
        "--iterations",
        "4,4,4",
        "--temporal",
        "--filter-angles",
        "4",
        "--filter-order",
        "1",
        "--out",
        &s(&out),
    ]);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}\n{stdout}", String::from_utf8_lossy(&o.stderr));
    let doc: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("walk.json")).unwrap()).unwrap();
    let notes = doc["notes"].to_string();
    assert!(notes.contains("temporal refinement over 10 frames") && notes.contains("low-passed at 4 Hz"), "{notes}");
    // One scale for the subject, written once; no frame carries its own.
    assert_eq!(doc["shared"]["delta"].as_array().unwrap().len(), 14);
    let seq = doc["frames"].as_array().unwrap();
    assert_eq!(seq.len(), n);
    assert!(seq.iter().all(|fr| fr.get("delta").is_none()));
    let qpos =
        |v: &serde_json::Value| -> Vec<f64> { v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect() };
    let refined: Vec<Vec<f64>> = seq.iter().map(|fr| qpos(&fr["qpos"])).collect();
    // Each frame's own file keeps its single-image answer, which jitters more.
    let single: Vec<Vec<f64>> = (0..n)
        .map(|k| {
            let d: serde_json::Value =
                serde_json::from_slice(&std::fs::read(out.join(format!("f{k:03}.b3d.json"))).unwrap()).unwrap();
            qpos(&d["persons"][0]["b3d99"]["qpos"])
        })
        .collect();
    let (a, b) = (jitter(&single), jitter(&refined));
    eprintln!("jitter: per frame {a:e}, refined and filtered {b:e}");
    assert!(b < 0.5 * a, "jitter (Σ second differences²) per frame {a:e} → refined and filtered {b:e}");
    // Times come from --fps (30 by default) and the refinement keeps them.
    let t: Vec<f64> = seq.iter().map(|fr| fr["time"].as_f64().unwrap()).collect();
    assert!((t[3] - 0.1).abs() < 1e-12, "{t:?}");
    std::fs::remove_dir_all(&f.dir).ok();
}
