//! `b3d-wgpu em` end to end on shards of synthetic subjects (B3D-99 FK, no SAM-3D-Body): a
//! displaced marker's template moves toward its displacement, the map's version goes up by one,
//! the chart is written and a NaN row is reported by shard and row. The EM core's acceptance
//! test (displaced and noisy markers) is `b3d_model::em`'s unit test.

use std::path::Path;
use std::process::Command;

use b3d_wgpu::engine::rng::Rng;
use b3d_wgpu::ik::fit::example;
use b3d_wgpu::ik::lm::{IkModel, State, Targets};
use b3d_wgpu::model::marker_map::MarkerMap;
use b3d_wgpu::model::shards::{write_shard, Shard, MHR_POSE_DIM};
use b3d_wgpu::model::weights::{WeightsFile, WeightsWriter};

/// lfrontthigh, moved 25 mm in its body frame.
const MOVED: (usize, [f64; 3]) = (17, [0.025, 0.0, -0.01]);

fn shard(subjects: usize, frames: usize) -> Shard {
    let mut ik = IkModel::b3d99();
    let site = ik.marker_sites[MOVED.0];
    for (p, v) in ik.model.sites[site].pos.iter_mut().zip(MOVED.1) {
        *p += v;
    }
    let mut rng = Rng::new(3);
    let mut s = Shard::new(8);
    for sub in 0..subjects {
        let delta: Vec<f64> = (0..ik.scale.ngroups()).map(|_| rng.uniform_f64(-0.03, 0.03)).collect();
        for _ in 0..frames {
            let q = example::pose(rng.uniform_f64(0.0, 1.0));
            let t =
                Targets::synthetic(&ik, &State { qpos: q, delta: delta.clone(), offsets: Vec::new() }, 0.002, &mut rng)
                    .unwrap();
            let tg: Vec<f32> = t.positions.iter().flat_map(|p| p.map(|v| v as f32)).collect();
            s.push(&rng.vec(8, -1.0, 1.0), &[0.0; MHR_POSE_DIM], &tg, &[1.0; 102], sub as i64).unwrap();
        }
    }
    s
}

fn em(args: &[&str]) -> (bool, String) {
    let o =
        Command::new(env!("CARGO_BIN_EXE_b3d-wgpu")).arg("em").args(args).env("RUST_BACKTRACE", "0").output().unwrap();
    (o.status.success(), format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr)))
}

fn s(p: &Path) -> String {
    p.display().to_string()
}

#[test]
fn em_cli_writes_a_newer_map_and_its_chart_and_reports_masked_rows() {
    let dir = std::env::temp_dir().join(format!("b3d-em-cli-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let data = dir.join("shards");
    std::fs::create_dir_all(&data).unwrap();
    let sh = shard(2, 3);
    write_shard(&data.join("a.safetensors"), &sh).unwrap();
    // A second shard whose only row holds a NaN target: masked, named, not fitted.
    let mut bad = sh.clone();
    bad.targets[5] = f32::NAN;
    let mut w = WeightsWriter::new();
    w.metadata("format", "b3d-shard").metadata("version", "1");
    w.f32("pose_token", &[1, 8], &bad.pose_token[..8]).unwrap();
    w.f32("mhr_pose", &[1, MHR_POSE_DIM], &bad.mhr_pose[..MHR_POSE_DIM]).unwrap();
    w.f32("targets", &[1, 102, 3], &bad.targets[..306]).unwrap();
    w.f32("target_weight", &[1, 102], &bad.target_weight[..102]).unwrap();
    w.i64("subject", &[1], &[0]).unwrap();
    w.write(data.join("b.safetensors")).unwrap();
    let map = dir.join("map.json");
    MarkerMap::b3d99_default().save(&map).unwrap();
    let out = dir.join("map2.json");
    let args = [
        "--data",
        &s(&data),
        "--mapping",
        &s(&map),
        "--out",
        &s(&out),
        "--rounds",
        "2",
        "--solver",
        "cpu",
        "--iterations",
        "15,15,20",
    ];
    let (ok, text) = em(&args);
    assert!(ok, "{text}");
    assert!(text.contains("b.safetensors: row 0 masked") && text.contains("`targets`"), "{text}");
    assert!(text.contains("2 subject(s), 6 frame(s)"), "{text}");
    let m = MarkerMap::load(&out).unwrap();
    assert_eq!(m.version, 2);
    let d = MOVED.1;
    let err = |o: &[f64; 3]| ((o[0] - d[0]).powi(2) + (o[1] - d[1]).powi(2) + (o[2] - d[2]).powi(2)).sqrt();
    let (before, after) = (err(&[0.0; 3]), err(&m.site_offsets[MOVED.0]));
    assert!(after < 0.5 * before, "displacement error {before} -> {after}\n{text}");
    let png = std::fs::read(out.with_extension("png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    // A shard folder without usable subjects is refused with the folder's name.
    let none = dir.join("none");
    std::fs::create_dir_all(&none).unwrap();
    let mut s0 = sh.clone();
    s0.subject.iter_mut().for_each(|v| *v = -1);
    write_shard(&none.join("x.safetensors"), &s0).unwrap();
    let (ok, text) =
        em(&["--data", &s(&none), "--mapping", &s(&map), "--out", &s(&dir.join("m3.json")), "--solver", "cpu"]);
    assert!(!ok && text.contains("no rows with a subject"), "{text}");
    let _ = WeightsFile::open(data.join("a.safetensors")).unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The same run on the batched GPU solver: about 8 minutes on lavapipe (the LM kernels'
/// compile and 2 × 3 cold and warm solves), so it is not part of the default suite; run it with
/// `cargo test --test em -- --ignored` on a real adapter.
#[test]
#[ignore = "slow on software adapters (~8 min on lavapipe)"]
fn em_cli_on_the_gpu_solver_moves_the_template_too() {
    let dir = std::env::temp_dir().join(format!("b3d-em-gpu-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let data = dir.join("shards");
    std::fs::create_dir_all(&data).unwrap();
    write_shard(&data.join("a.safetensors"), &shard(2, 3)).unwrap();
    let map = dir.join("map.json");
    MarkerMap::b3d99_default().save(&map).unwrap();
    let out = dir.join("map_gpu.json");
    let (ok, text) = em(&[
        "--data",
        &s(&data),
        "--mapping",
        &s(&map),
        "--out",
        &s(&out),
        "--rounds",
        "2",
        "--solver",
        "gpu",
        "--iterations",
        "15,15,20",
    ]);
    assert!(ok, "{text}");
    let d = MOVED.1;
    let o = MarkerMap::load(&out).unwrap().site_offsets[MOVED.0];
    let err = ((o[0] - d[0]).powi(2) + (o[1] - d[1]).powi(2) + (o[2] - d[2]).powi(2)).sqrt();
    let before = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
    assert!(err < 0.5 * before, "GPU: {before} -> {err}\n{text}");
    std::fs::remove_dir_all(&dir).unwrap();
}
