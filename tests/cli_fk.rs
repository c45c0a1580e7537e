//! `b3d-wgpu fk` end to end: MuJoCo's fixture poses in, MuJoCo's answers out (GPU and CPU),
//! and bad inputs named in the error.

use std::path::{Path, PathBuf};
use std::process::Command;

use b3d_wgpu::tensorio::{write_f32, OutTensor, TensorFile};

fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_b3d-wgpu"));
    c.env("WGPU_BACKEND", std::env::var("WGPU_BACKEND").unwrap_or_else(|_| "vulkan".into()));
    c
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("b3d-cli-fk-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn worst(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
}

#[test]
fn fk_command_reproduces_mujoco_on_gpu_and_cpu() {
    let fixture = root().join("ik/tests/fixtures/fk_joints.safetensors");
    let model = root().join("ik/tests/models/joints.xml");
    let want = TensorFile::open(&fixture).unwrap();
    for cpu in [false, true] {
        let out = tmp(if cpu { "cpu.safetensors" } else { "gpu.safetensors" });
        let mut c = bin();
        c.arg("fk").arg(&model).arg("--qpos").arg(&fixture).arg("--out").arg(&out).arg("--jac");
        if cpu {
            c.arg("--cpu");
        }
        let o = c.output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let got = TensorFile::open(&out).unwrap();
        for (name, tol) in [("xpos", 1e-5), ("site_xpos", 1e-5), ("site_jacp", 1e-4)] {
            let (g, w) = (got.get(name).unwrap(), want.get(name).unwrap());
            assert_eq!(g.shape, w.shape, "{name}");
            let e = worst(&g.data, &w.data);
            assert!(e < tol, "{name} ({}) off by {e:e}", if cpu { "cpu" } else { "gpu" });
        }
        assert_eq!(got.get("xquat").unwrap().shape, want.get("xquat").unwrap().shape);
    }
}

#[test]
fn fk_command_defaults_to_b3d99_with_scales() {
    let fixture = root().join("ik/tests/fixtures/fk_b3d99.safetensors");
    let want = TensorFile::open(&fixture).unwrap();
    let out = tmp("b3d99.safetensors");
    let o = bin().arg("fk").arg("--qpos").arg(&fixture).arg("--out").arg(&out).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    // The fixture carries `delta` and `offsets`, so the output is the scaled FK.
    let got = TensorFile::open(&out).unwrap();
    let e = worst(&got.get("site_xpos").unwrap().data, &want.get("scaled_site_xpos").unwrap().data);
    assert!(e < 1e-5, "scaled B3D-99 sites off by {e:e}");
}

#[test]
fn fk_command_names_bad_inputs() {
    let q = tmp("bad.safetensors");
    write_f32(&q, &[OutTensor { name: "qpos".into(), shape: vec![2, 5], data: vec![0.0; 10] }]).unwrap();
    let model = root().join("ik/tests/models/joints.xml");
    let o = bin().arg("fk").arg(&model).arg("--qpos").arg(&q).arg("--out").arg(tmp("x.safetensors")).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && err.contains("qpos") && err.contains("[N, 23]") && err.contains("bad.safetensors"),
        "{err}"
    );
    write_f32(&q, &[OutTensor { name: "q".into(), shape: vec![1, 23], data: vec![0.0; 23] }]).unwrap();
    let o = bin().arg("fk").arg(&model).arg("--qpos").arg(&q).arg("--out").arg(tmp("x.safetensors")).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("no tensor named `qpos`"), "{err}");
    let bad_model = tmp("bad.xml");
    std::fs::write(
        &bad_model,
        "<mujoco>\n<worldbody>\n<body name=\"a\">\n<joint type=\"spiral\"/>\n</body>\n</worldbody>\n</mujoco>\n",
    )
    .unwrap();
    let o =
        bin().arg("fk").arg(&bad_model).arg("--qpos").arg(&q).arg("--out").arg(tmp("x.safetensors")).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("line 4") && err.contains("spiral"), "{err}");
}
