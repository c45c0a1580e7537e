//! `b3d-wgpu fk` on degenerate models and bad inputs: the GPU path runs a model without joints,
//! and refuses exactly what `--cpu` refuses, with the same message.

use std::path::PathBuf;
use std::process::Command;

use b3d_wgpu::tensorio::{write_f32, OutTensor, TensorFile};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("b3d-robust-gpu-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

fn fk(model: &PathBuf, qpos: &PathBuf, out: &PathBuf, cpu: bool) -> (Option<i32>, String) {
    let mut c = Command::new(env!("CARGO_BIN_EXE_b3d-wgpu"));
    c.env("WGPU_BACKEND", std::env::var("WGPU_BACKEND").unwrap_or_else(|_| "vulkan".into()));
    c.arg("fk").arg(model).arg("--qpos").arg(qpos).arg("--out").arg(out);
    if cpu {
        c.arg("--cpu");
    }
    let o = c.output().unwrap();
    (o.status.code(), String::from_utf8_lossy(&o.stderr).into_owned())
}

#[test]
fn fk_of_a_model_without_joints_runs_on_the_gpu() {
    // Before: a wgpu validation panic (the bind group had one binding more than the layout).
    let model = tmp("nojoint.xml");
    std::fs::write(
        &model,
        r#"<mujoco><worldbody><body name="a" pos="0 0 1"><geom size="0.1"/><site name="s" pos="0.1 0 0"/></body></worldbody></mujoco>"#,
    )
    .unwrap();
    let q = tmp("nojoint_q.safetensors");
    write_f32(&q, &[OutTensor { name: "qpos".into(), shape: vec![2, 0], data: vec![] }]).unwrap();
    let out = tmp("nojoint_out.safetensors");
    let (code, err) = fk(&model, &q, &out, false);
    assert_eq!(code, Some(0), "{err}");
    let site = TensorFile::open(&out).unwrap().get("site_xpos").unwrap();
    assert_eq!(site.shape, vec![2, 1, 3]);
    let want = [0.1, 0.0, 1.0, 0.1, 0.0, 1.0];
    assert!(site.data.iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-6), "{:?}", site.data);
}

#[test]
fn gpu_and_cpu_fk_refuse_a_zero_quaternion_with_the_same_message() {
    // Before: the GPU path took it (and wrote garbage) while --cpu refused it.
    let model = tmp("ball.xml");
    std::fs::write(
        &model,
        r#"<mujoco><worldbody><body name="arm"><joint name="sh" type="ball"/><geom size="0.1"/><site name="hand" pos="0 0 0.3"/></body></worldbody></mujoco>"#,
    )
    .unwrap();
    let q = tmp("ball_q.safetensors");
    write_f32(
        &q,
        &[OutTensor { name: "qpos".into(), shape: vec![2, 4], data: vec![1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0] }],
    )
    .unwrap();
    let (gpu_code, gpu_err) = fk(&model, &q, &tmp("ball_gpu.safetensors"), false);
    let (cpu_code, cpu_err) = fk(&model, &q, &tmp("ball_cpu.safetensors"), true);
    assert_eq!((gpu_code, cpu_code), (Some(1), Some(1)), "{gpu_err}\n{cpu_err}");
    assert!(gpu_err.contains("pose 1: qpos[0..4] (joint `sh`): quaternion has zero length"), "{gpu_err}");
    assert_eq!(gpu_err, cpu_err);
    assert!(!tmp("ball_gpu.safetensors").exists());
}
