//! The error catalogue (docs/robustness.md#error-catalogue): one test per user-facing error
//! class, each running the command a user would run on a bad input and asserting that the
//! message names the file and the item (line, element, attribute, marker, column, tensor,
//! element index) and what was expected, that the exit status is 1 (not a panic's 101 or a
//! signal), and that nothing is written.

use std::path::{Path, PathBuf};
use std::process::Command;

use b3d_wgpu::tensorio::{write_f32, OutTensor};

mod common;

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("b3d-errcat-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// Run `b3d-wgpu args…`; assert a clean failure whose stderr holds every one of `needles`
/// (case-insensitive); returns stderr.
fn fails_naming(args: &[&str], needles: &[&str]) -> String {
    let o = Command::new(env!("CARGO_BIN_EXE_b3d-wgpu")).args(args).env("RUST_BACKTRACE", "0").output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert_eq!(o.status.code(), Some(1), "{args:?}: expected a clean error (exit 1), got {:?}:\n{err}", o.status);
    assert!(!err.contains("panicked"), "{args:?}: a panic:\n{err}");
    let lower = err.to_lowercase();
    for n in needles {
        assert!(lower.contains(&n.to_lowercase()), "{args:?}: the message does not name `{n}`:\n{err}");
    }
    err
}

fn write(dir: &Path, name: &str, bytes: impl AsRef<[u8]>) -> String {
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p.to_str().unwrap().to_string()
}

/// The example trial's text.
fn walk() -> String {
    std::fs::read_to_string(root().join("data/walk.trc")).unwrap()
}

/// `fit FILE --out DIR` failing with `needles`; the output folder stays empty.
fn fit_fails(dir: &Path, file: &str, extra: &[&str], needles: &[&str]) -> String {
    let out = dir.join("out");
    let mut args = vec!["fit", file, "--out", out.to_str().unwrap(), "--no-plot"];
    args.extend_from_slice(extra);
    let err = fails_naming(&args, needles);
    if out.exists() {
        assert_eq!(std::fs::read_dir(&out).unwrap().count(), 0, "{args:?}: the failed run left files");
    }
    err
}

#[test]
fn missing_marker_file() {
    let d = scratch("missing");
    let f = d.join("nowhere.trc");
    fit_fails(&d, f.to_str().unwrap(), &[], &["nowhere.trc"]);
}

#[test]
fn unknown_marker_file_extension() {
    let d = scratch("ext");
    let f = write(&d, "walk.c3x", walk());
    fit_fails(&d, &f, &[], &["walk.c3x", ".trc"]);
}

#[test]
fn trc_malformed_number() {
    let d = scratch("trcnum");
    // Frame 1's first coordinate.
    let text = walk().replacen("-159.86993467979428", "-159.8x", 1);
    let f = write(&d, "bad.trc", text);
    fit_fails(&d, &f, &[], &["bad.trc:7", "backneck", "-159.8x"]);
}

#[test]
fn c3d_truncated_names_the_file_and_the_section() {
    let d = scratch("c3dcut");
    let full = std::fs::read(root().join("ik/tests/fixtures/c3d/walk_float.c3d")).unwrap();
    let f = write(&d, "cut.c3d", &full[..full.len() - 700]);
    fit_fails(&d, &f, &[], &["cut.c3d", "C3D data section", "truncated"]);
}

#[test]
fn output_folder_is_a_file() {
    let d = scratch("outfile");
    let out = write(&d, "taken", "x");
    let trc = root().join("data/walk.trc");
    fails_naming(&["fit", trc.to_str().unwrap(), "--out", &out], &["taken", "is a file, expected a folder"]);
}

/// A safetensors file of f32 tensors.
fn tensors(dir: &Path, name: &str, ts: Vec<(&str, Vec<usize>, Vec<f32>)>) -> String {
    let p = dir.join(name);
    let ts: Vec<OutTensor> = ts.into_iter().map(|(n, shape, data)| OutTensor { name: n.into(), shape, data }).collect();
    write_f32(&p, &ts).unwrap();
    p.to_str().unwrap().to_string()
}

/// A small PNG.
fn png(dir: &Path, name: &str, w: u32, h: u32) -> String {
    let p = dir.join(name);
    image::RgbImage::from_pixel(w, h, image::Rgb([90, 120, 150])).save(&p).unwrap();
    p.to_str().unwrap().to_string()
}

#[test]
fn truncated_safetensors() {
    let d = scratch("trunc");
    let full = tensors(&d, "full.safetensors", vec![("pixel_values", vec![1, 3, 16, 16], vec![0.5; 768])]);
    let bytes = std::fs::read(&full).unwrap();
    let cut = write(&d, "cut.safetensors", &bytes[..bytes.len() - 100]);
    let out = d.join("o.safetensors");
    fails_naming(
        &["backbone", "--weights", &cut, "--input", &full, "--out", out.to_str().unwrap()],
        &["cut.safetensors"],
    );
    assert!(!out.exists());
}

#[test]
fn missing_tensor() {
    let d = scratch("missingtensor");
    let w = tensors(&d, "w.safetensors", vec![("not_a_backbone", vec![2], vec![1.0, 2.0])]);
    let px = tensors(&d, "px.safetensors", vec![("pixel_values", vec![1, 3, 16, 16], vec![0.5; 768])]);
    let out = d.join("o.safetensors");
    fails_naming(
        &["backbone", "--weights", &w, "--input", &px, "--out", out.to_str().unwrap()],
        &["w.safetensors", "embeddings"],
    );
}

#[test]
fn non_finite_tensor_values() {
    let d = scratch("nantensor");
    let mut q = vec![0.0f32; 99];
    q[3] = 1.0;
    q[17] = f32::NAN;
    let qpos = tensors(&d, "q.safetensors", vec![("qpos", vec![1, 99], q)]);
    let out = d.join("o.safetensors");
    fails_naming(&["fk", "--cpu", "--qpos", &qpos, "--out", out.to_str().unwrap()], &["q.safetensors", "qpos", "17"]);
}

#[test]
fn tensor_of_the_wrong_shape() {
    let d = scratch("shape");
    let qpos = tensors(&d, "q.safetensors", vec![("qpos", vec![1, 3], vec![0.0; 3])]);
    let out = d.join("o.safetensors");
    fails_naming(&["fk", "--cpu", "--qpos", &qpos, "--out", out.to_str().unwrap()], &["q.safetensors", "qpos", "99"]);
}

#[test]
fn zero_quaternion_in_a_pose() {
    let d = scratch("quat");
    let qpos = tensors(&d, "q.safetensors", vec![("qpos", vec![2, 99], vec![0.0; 198])]);
    let out = d.join("o.safetensors");
    fails_naming(
        &["fk", "--cpu", "--qpos", &qpos, "--out", out.to_str().unwrap()],
        &["pose 0", "qpos[3..7]", "zero length"],
    );
}

#[test]
fn unreadable_image() {
    let d = scratch("img");
    let bad = write(&d, "photo.png", "these are not pixels");
    fails_naming(&["mhr", &bad, "--weights", "absent.safetensors"], &["photo.png"]);
}

#[test]
fn image_above_the_pixel_limit() {
    let d = scratch("imglimit");
    let p = png(&d, "wide.png", 40, 30);
    fails_naming(
        &["mhr", &p, "--weights", "absent.safetensors", "--max-image-pixels", "1000"],
        &["wide.png", "40×30", "1000"],
    );
}

#[test]
fn tensor_too_large_for_the_run() {
    let d = scratch("size");
    let p = png(&d, "p.png", 32, 32);
    let out = d.join("o.safetensors");
    fails_naming(
        &[
            "backbone",
            "--weights",
            "absent.safetensors",
            "--input",
            &p,
            "--size",
            "65536",
            "--out",
            out.to_str().unwrap(),
        ],
        &["--size 65536", "8192"],
    );
}

#[test]
fn trc_header_count_that_the_file_cannot_hold() {
    let d = scratch("numframes");
    let text = walk().replacen("20\t20\t40\t102", "20\t20\t18446744073709551615\t102", 1);
    let f = write(&d, "count.trc", text);
    fit_fails(&d, &f, &[], &["count.trc:3", "NumFrames", "18446744073709551615"]);
}

#[test]
fn marker_coordinate_beyond_the_lab() {
    let d = scratch("far");
    let text = walk().replacen("-159.86993467979428", "1e308", 1);
    let f = write(&d, "far.trc", text);
    fit_fails(&d, &f, &[], &["far.trc:7", "backneck", "frame"]);
}

#[test]
fn marker_named_twice() {
    let d = scratch("twice");
    let text = walk().replacen("upperback", "backneck", 1);
    let f = write(&d, "twice.trc", text);
    fit_fails(&d, &f, &[], &["twice.trc", "`backneck`", "twice"]);
}

#[test]
fn malformed_json_markers() {
    let d = scratch("json");
    let f = write(&d, "m.json", "{\"units\": \"mm\",\n \"markers\": {\"A\": [[1, 2, 3]],\n}");
    fit_fails(&d, &f, &[], &["m.json:3"]);
}

/// An OpenSim marker set around `markers`.
fn markerset(dir: &Path, name: &str, markers: &str) -> String {
    write(dir, name, format!("<?xml version=\"1.0\"?>\n<OpenSimDocument Version=\"40000\">\n<MarkerSet name=\"s\">\n<objects>\n{markers}</objects>\n</MarkerSet>\n</OpenSimDocument>\n"))
}

#[test]
fn malformed_opensim_xml() {
    let d = scratch("xml");
    let set = markerset(&d, "bad.xml", "<Marker name=\"A\">\n<location>0 0 0</location>\n</Mraker>\n");
    let trc = root().join("data/walk.trc");
    fit_fails(&d, trc.to_str().unwrap(), &["--markerset", &set], &["bad.xml:", "Mraker"]);
}

#[test]
fn xml_nested_too_deep() {
    let d = scratch("deep");
    let set = markerset(&d, "deep.xml", &format!("{}{}", "<a>".repeat(7000), "</a>".repeat(7000)));
    let trc = root().join("data/walk.trc");
    fit_fails(&d, trc.to_str().unwrap(), &["--markerset", &set], &["deep.xml", "256"]);
}

#[test]
fn marker_on_an_unknown_body() {
    let d = scratch("body");
    let set = markerset(
        &d,
        "set.xml",
        "<Marker name=\"RASI\">\n<socket_parent_frame>/bodyset/wing_r</socket_parent_frame>\n<location>0 0 0</location>\n</Marker>\n",
    );
    let trc = root().join("data/walk.trc");
    fit_fails(&d, trc.to_str().unwrap(), &["--markerset", &set], &["set.xml", "RASI", "wing_r"]);
}

#[test]
fn ik_task_weight_that_is_not_a_number() {
    let d = scratch("weight");
    let setup = write(
        &d,
        "setup.xml",
        "<OpenSimDocument><IKTool><IKTaskSet><objects>\n<IKMarkerTask name=\"backneck\">\n<apply>true</apply>\n<weight>heavy</weight>\n</IKMarkerTask>\n</objects></IKTaskSet></IKTool></OpenSimDocument>\n",
    );
    let trc = root().join("data/walk.trc");
    fit_fails(&d, trc.to_str().unwrap(), &["--weights", &setup], &["setup.xml", "backneck", "<weight>", "heavy"]);
}

/// `fk MODEL` on a one-pose batch, failing with `needles`.
fn fk_model_fails(d: &Path, model: &str, needles: &[&str]) {
    let qpos = tensors(d, "q.safetensors", vec![("qpos", vec![1, 1], vec![0.0])]);
    let out = d.join("o.safetensors");
    fails_naming(&["fk", "--cpu", model, "--qpos", &qpos, "--out", out.to_str().unwrap()], needles);
    assert!(!out.exists());
}

#[test]
fn mjcf_value_that_overflows() {
    let d = scratch("mjcfinf");
    let model = write(
        &d,
        "inf.xml",
        "<mujoco>\n<worldbody>\n<body name=\"b\" pos=\"1e400 0 0\">\n<joint name=\"j\" type=\"hinge\"/>\n</body>\n</worldbody>\n</mujoco>\n",
    );
    fk_model_fails(&d, &model, &["inf.xml", "line 3", "body[b]", "pos", "1e400"]);
}

#[test]
fn mjcf_nested_too_deep() {
    let d = scratch("mjcfdeep");
    let bodies = format!("{}{}", "<body>".repeat(7000), "</body>".repeat(7000));
    let model = write(&d, "deep.xml", format!("<mujoco><worldbody>{bodies}</worldbody></mujoco>"));
    fk_model_fails(&d, &model, &["deep.xml", "256"]);
}

/// `eval --pred PRED --ref REF` failing with `needles`.
fn eval_fails(d: &Path, pred: &str, needles: &[&str]) {
    let reference = root().join("tests/fixtures/metrics/trial0_ref.mot");
    let out = d.join("report");
    fails_naming(
        &["eval", "--pred", pred, "--ref", reference.to_str().unwrap(), "--out", out.to_str().unwrap()],
        needles,
    );
    assert_eq!(std::fs::read_dir(&out).map(|r| r.count()).unwrap_or(0), 0, "the failed run left files");
}

#[test]
fn mot_column_label_repeated() {
    let d = scratch("motdup");
    let mot = write(&d, "dup.mot", "name\nendheader\ntime\tknee_angle_r\tknee_angle_r\n0\t1\t2\n");
    eval_fails(&d, &mot, &["dup.mot:3", "`knee_angle_r`", "columns 2 and 3"]);
}

#[test]
fn mot_malformed_number() {
    let d = scratch("motnum");
    let mot = write(&d, "num.mot", "name\nendheader\ntime\tknee_angle_r\n0\t1\n0.01\tone\n");
    eval_fails(&d, &mot, &["num.mot:5", "knee_angle_r", "one"]);
}

#[test]
fn output_file_is_a_folder() {
    let d = scratch("outdir");
    let qpos = tensors(&d, "q.safetensors", vec![("qpos", vec![1, 99], vec![0.0; 99])]);
    fails_naming(
        &["fk", "--cpu", "--qpos", &qpos, "--out", d.to_str().unwrap()],
        &["--out", "is a folder, expected a file name"],
    );
}

#[test]
fn image_that_breaks_the_decoder() {
    // The fuzzer's PNG whose palette is not whole entries: png 0.18.1 panics inside its decoder.
    // The user sees this file's decode error, and no panic message.
    let d = scratch("decoder");
    let bytes = std::fs::read(root().join("fuzz/regressions/image/png_plte_length_4")).unwrap();
    let p = write(&d, "palette.png", bytes);
    fails_naming(&["mhr", &p, "--weights", "absent.safetensors"], &["palette.png", "cannot decode"]);
}

/// `infer IMAGE --out DIR` with `extra` arguments failing with `needles`; nothing written.
fn infer_fails(d: &Path, extra: &[&str], needles: &[&str]) {
    let out = d.join("out");
    let image = root().join("tests/fixtures/infer/figure.png");
    let mut args = vec!["infer", image.to_str().unwrap(), "--out", out.to_str().unwrap()];
    args.extend_from_slice(extra);
    fails_naming(&args, needles);
    if out.exists() {
        assert_eq!(std::fs::read_dir(&out).unwrap().count(), 0, "{args:?}: the failed run left files");
    }
}

#[test]
fn truncated_head_weights() {
    let d = scratch("headtrunc");
    let p = d.join("head.safetensors");
    let cfg = b3d_wgpu::model::biomech_head::HeadConfig { token: 16, hidden: 8 };
    b3d_wgpu::model::biomech_head::HeadWeights::random(cfg, 1).save(&p).unwrap();
    let bytes = std::fs::read(&p).unwrap();
    let f = write(&d, "cut.safetensors", &bytes[..bytes.len() / 2]);
    infer_fails(&d, &["--weights", "unused.safetensors", "--head", &f], &["cut.safetensors"]);
}

#[test]
fn head_for_another_body_model() {
    let d = scratch("headbody");
    let p = d.join("head.safetensors");
    let cfg = b3d_wgpu::model::biomech_head::HeadConfig { token: 16, hidden: 8 };
    b3d_wgpu::model::biomech_head::HeadWeights::random(cfg, 1).save(&p).unwrap();
    // The same bytes with the metadata's body model renamed (same length, so offsets hold).
    let text = std::fs::read(&p).unwrap();
    let at = text.windows(6).position(|w| w == b"b3d-99").expect("the metadata names the body");
    let mut other = text.clone();
    other[at..at + 6].copy_from_slice(b"smpl-x");
    let f = write(&d, "smplx_head.safetensors", other);
    infer_fails(
        &d,
        &["--weights", "unused.safetensors", "--head", &f],
        &["smplx_head.safetensors", "body", "smpl-x", "b3d-99"],
    );
}

#[test]
fn head_mode_without_head_weights() {
    let d = scratch("nohead");
    infer_fails(&d, &["--weights", "unused.safetensors", "--mode", "head+ik"], &["head+ik", "head weights", "ik"]);
}

#[test]
fn marker_map_index_beyond_the_rig() {
    let d = scratch("mapidx");
    let ckpt = common::tiny_sam3d::checkpoint(&d);
    // The full-size map against the 500-vertex test rig.
    let map = d.join("map.json");
    b3d_wgpu::model::marker_map::MarkerMap::b3d99_default().save(&map).unwrap();
    let args = ["--weights", ckpt.to_str().unwrap(), "--heads", "2", "--mapping", map.to_str().unwrap()];
    infer_fails(&d, &args, &["backneck", "5770", "500"]);
}
