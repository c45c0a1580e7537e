//! `b3d-wgpu train` end to end on a small synthetic shard: the trained head loads as a head
//! file, metrics.csv has one row per step with every loss term, the plot and the checkpoint are
//! written, a resumed run continues the same metrics, and a damaged shard is refused by name.

use std::path::PathBuf;
use std::process::Command;

use b3d_wgpu::ik::lm::cpu::IkModel;
use b3d_wgpu::model::biomech_head::HeadWeights;
use b3d_wgpu::model::shards::write_shard;
use b3d_wgpu::model::train::synthetic;

fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_b3d-wgpu"));
    c.env("WGPU_BACKEND", std::env::var("WGPU_BACKEND").unwrap_or_else(|_| "vulkan".into()));
    c
}

fn tmp() -> PathBuf {
    let d = std::env::temp_dir().join(format!("b3d-cli-train-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[track_caller]
fn run(args: &[&str]) -> std::process::Output {
    bin().args(args).output().unwrap()
}

#[test]
fn train_writes_a_head_metrics_a_plot_and_resumes() {
    let dir = tmp();
    let data = dir.join("shards");
    std::fs::create_dir_all(&data).unwrap();
    let syn = synthetic(&IkModel::b3d99(), 20, 8, 1.0, 0.005, 5).unwrap();
    write_shard(&data.join("part-000.safetensors"), &syn.set).unwrap();
    let out = dir.join("run");
    let common = [
        "train",
        "--data",
        data.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--batch",
        "4",
        "--hidden",
        "16",
        "--lr",
        "1e-3",
        "--cold-warm-step",
        "3",
        "--cold-iterations",
        "2,2,2",
        "--warm-iterations",
        "2,2,2",
        "--ik-solver",
        "cpu",
        "--checkpoint-every",
        "2",
        "--quiet",
    ];
    let o = run(&[&common[..], &["--steps", "5"]].concat());
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let head = HeadWeights::load(&out.join("head.safetensors")).unwrap();
    assert_eq!(head.config().token, 8);
    let csv = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), 6, "{csv}");
    for term in ["marker", "joint", "root", "scale", "offset_sup", "limit", "quat_reg", "scale_reg", "head_ik_ratio"] {
        assert!(lines[0].split(',').any(|c| c == term), "metrics.csv lacks `{term}`: {}", lines[0]);
    }
    for (i, l) in lines[1..].iter().enumerate() {
        assert!(l.starts_with(&format!("{},", i + 1)), "row {i}: {l}");
        assert!(l.split(',').all(|v| !v.is_empty()), "{l}");
    }
    let png = std::fs::read(out.join("training.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    // Resume from step 5 to 7: the file continues, the earlier rows unchanged.
    let ck = out.join("checkpoint.safetensors");
    let o = run(&[&common[..], &["--steps", "7", "--resume", ck.to_str().unwrap()]].concat());
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let csv2 = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
    assert_eq!(csv2.lines().count(), 8, "{csv2}");
    // The first five rows are carried over as they were.
    for (a, b) in csv.lines().zip(csv2.lines()).skip(1) {
        assert_eq!(a, b);
    }
    // A shard cut short is refused naming the file.
    let bytes = std::fs::read(data.join("part-000.safetensors")).unwrap();
    std::fs::write(data.join("part-001.safetensors"), &bytes[..bytes.len() / 3]).unwrap();
    let bad = dir.join("bad");
    let mut args = common.to_vec();
    args[4] = bad.to_str().unwrap();
    let o = run(&[&args[..], &["--steps", "1"]].concat());
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("part-001.safetensors"), "{err}");
}
