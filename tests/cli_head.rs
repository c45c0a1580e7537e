//! `b3d-wgpu head` end to end: `head init` writes a small random head, the command runs it on the
//! GPU and with `--cpu`, both agree with each other and with the library's CPU reference, and bad
//! inputs are refused naming the file and tensor.

use std::path::PathBuf;
use std::process::Command;

use b3d_wgpu::engine::testing::{assert_close, Rng};
use b3d_wgpu::model::biomech_head::{forward_cpu, HeadWeights, MHR_POSE};
use b3d_wgpu::tensorio::{write_f32, OutTensor, TensorFile};

fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_b3d-wgpu"));
    c.env("WGPU_BACKEND", std::env::var("WGPU_BACKEND").unwrap_or_else(|_| "vulkan".into()));
    c
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("b3d-cli-head-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

#[track_caller]
fn ok(c: &mut Command) -> String {
    let o = c.output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn values(f: &TensorFile, name: &str) -> (Vec<usize>, Vec<f32>) {
    let t = f.get(name).unwrap();
    (t.shape, t.data.iter().map(|&v| v as f32).collect())
}

#[test]
fn head_command_matches_the_cpu_reference_on_gpu_and_cpu() {
    let (d, n) = (12, 3);
    let head = tmp("head.safetensors");
    let init = ok(bin().args(["head", "init", "--seed", "7", "--token", "12", "--hidden", "20", "--out"]).arg(&head));
    assert!(init.contains("D 12, H 20"), "{init}");
    let w = HeadWeights::load(&head).unwrap();
    assert_eq!(w, HeadWeights::random(w.config(), 7), "head init is the seeded initialisation");
    let mut rng = Rng::new(4);
    let (tok, mp) = (rng.normal(n * d), rng.vec(n * MHR_POSE, -1.0, 1.0));
    let input = tmp("in.safetensors");
    write_f32(
        &input,
        &[
            OutTensor { name: "pose_token".into(), shape: vec![n, d], data: tok.clone() },
            OutTensor { name: "mhr_pose".into(), shape: vec![n, MHR_POSE], data: mp.clone() },
        ],
    )
    .unwrap();
    let want = forward_cpu(&w, &tok, &mp, n).unwrap();
    for cpu in [true, false] {
        let out = tmp(if cpu { "cpu.safetensors" } else { "gpu.safetensors" });
        let mut c = bin();
        c.arg("head").arg("--weights").arg(&head).arg("--input").arg(&input).arg("--out").arg(&out);
        if cpu {
            c.arg("--cpu");
        }
        ok(&mut c);
        let got = TensorFile::open(&out).unwrap();
        for (name, shape, w) in [
            ("net", vec![n, 109], &want.net),
            ("qpos", vec![n, 99], &want.qpos),
            ("scale_delta", vec![n, 14], &want.scale_delta),
            ("offsets", vec![n, 102, 3], &want.offsets),
        ] {
            let (s, v) = values(&got, name);
            assert_eq!(s, shape, "{name}");
            let tol = if cpu { 0.0 } else { 1e-5 * w.iter().fold(1.0f32, |m, x| m.max(x.abs())) };
            assert_close(
                &format!("{name} ({})", if cpu { "cpu" } else { "gpu" }),
                &v,
                w,
                tol,
                if cpu { 0.0 } else { 1e-5 },
            );
        }
    }
}

#[test]
fn head_command_names_bad_inputs() {
    let head = tmp("bad_head.safetensors");
    ok(bin().args(["head", "init", "--token", "4", "--hidden", "6", "--out"]).arg(&head));
    let input = tmp("bad_in.safetensors");
    write_f32(
        &input,
        &[
            OutTensor { name: "pose_token".into(), shape: vec![2, 5], data: vec![0.0; 10] },
            OutTensor { name: "mhr_pose".into(), shape: vec![2, MHR_POSE], data: vec![0.0; 2 * MHR_POSE] },
        ],
    )
    .unwrap();
    let run = |weights: &PathBuf| {
        let o = bin()
            .arg("head")
            .arg("--weights")
            .arg(weights)
            .arg("--input")
            .arg(&input)
            .arg("--out")
            .arg(tmp("x.safetensors"))
            .arg("--cpu")
            .output()
            .unwrap();
        assert!(!o.status.success());
        String::from_utf8_lossy(&o.stderr).into_owned()
    };
    let e = run(&head);
    assert!(e.contains("bad_in.safetensors") && e.contains("pose_token") && e.contains("[N, 4]"), "{e}");
    // A file that is not a head at all.
    let e = run(&input);
    assert!(e.contains("bad_in.safetensors") && e.contains("format"), "{e}");
    let o = bin().arg("head").arg("--input").arg(&input).output().unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && e.contains("--weights"), "{e}");
    assert!(!tmp("x.safetensors").exists(), "nothing is written on failure");
}
