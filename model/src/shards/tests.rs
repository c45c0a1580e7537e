use super::*;
use crate::weights::WeightsWriter;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("b3d-shards-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn sample(n: usize, d: usize, seed: u32) -> Shard {
    let v =
        |i: usize, k: u32| ((i as u32).wrapping_mul(2654435761).wrapping_add(k * 97 + seed) % 1000) as f32 * 1e-3 - 0.5;
    let mut s = Shard::new(d);
    for r in 0..n {
        let tok: Vec<f32> = (0..d).map(|i| v(i + r * d, 1)).collect();
        let pose: Vec<f32> = (0..MHR_POSE_DIM).map(|i| v(i + r * 300, 2)).collect();
        let tg: Vec<f32> = (0..MARKERS * 3).map(|i| v(i + r * 400, 3)).collect();
        let w: Vec<f32> = (0..MARKERS).map(|i| 0.5 + v(i + r, 4).abs()).collect();
        s.push(&tok, &pose, &tg, &w, (r % 3) as i64 + seed as i64).unwrap();
    }
    s
}

/// Writes the tensors of `s` by hand, so a test can put NaNs or wrong shapes in a file.
fn raw_writer(s: &Shard) -> WeightsWriter {
    let mut w = WeightsWriter::new();
    w.metadata("format", FORMAT).metadata("version", "1");
    w.f32("pose_token", &[s.n, s.token_width], &s.pose_token).unwrap();
    w.f32("mhr_pose", &[s.n, MHR_POSE_DIM], &s.mhr_pose).unwrap();
    w.f32("targets", &[s.n, MARKERS, 3], &s.targets).unwrap();
    w.f32("target_weight", &[s.n, MARKERS], &s.target_weight).unwrap();
    w
}

#[test]
fn round_trip_keeps_every_value_and_the_metadata() {
    let d = tmp("rt");
    let s = sample(7, 5, 1);
    let p = d.join("a.safetensors");
    write_shard(&p, &s).unwrap();
    let r = read_shard(&p).unwrap();
    assert_eq!(r.shard, s);
    assert!(r.masked.is_empty());
    let f = WeightsFile::open(&p).unwrap();
    let m = f.metadata().unwrap();
    assert_eq!((m["format"].as_str(), m["version"].as_str()), ("b3d-shard", "1"));
    assert_eq!(f.get("subject").unwrap().dtype(), Dtype::I64);
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn nan_and_inf_rows_are_masked_with_shard_row_and_tensor() {
    let d = tmp("nan");
    let mut s = sample(6, 4, 2);
    s.targets[2 * MARKERS * 3 + 7] = f32::NAN;
    s.pose_token[4 * 4 + 1] = f32::INFINITY;
    s.target_weight[5 * MARKERS + 3] = -1.0;
    let p = d.join("bad.safetensors");
    let mut w = raw_writer(&s);
    w.i64("subject", &[s.n], &s.subject).unwrap();
    w.write(&p).unwrap();
    let r = read_shard(&p).unwrap();
    assert_eq!(r.shard.n, 3);
    let rows: Vec<(usize, &str)> = r.masked.iter().map(|m| (m.row, m.tensor.as_str())).collect();
    assert_eq!(rows, [(2, "targets"), (4, "pose_token"), (5, "target_weight")]);
    let msg = r.masked[0].to_string();
    assert!(msg.contains("bad.safetensors") && msg.contains("row 2") && msg.contains("element 7"), "{msg}");
    // The kept rows are rows 0, 1 and 3, unchanged.
    assert_eq!(r.shard.subject, [s.subject[0], s.subject[1], s.subject[3]]);
    assert_eq!(&r.shard.mhr_pose[2 * MHR_POSE_DIM..], &s.mhr_pose[3 * MHR_POSE_DIM..4 * MHR_POSE_DIM]);
    // The writer never produces such a file.
    let e = write_shard(&d.join("w.safetensors"), &s).unwrap_err().to_string();
    assert!(e.contains("pose_token") && e.contains("row 4"), "{e}");
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn wrong_shape_dtype_missing_tensor_and_row_count_are_refused_by_name() {
    let d = tmp("shape");
    let s = sample(3, 4, 3);
    type AddSubject = Box<dyn Fn(&mut WeightsWriter)>;
    let cases: Vec<(&str, AddSubject, &str)> = vec![
        ("missing", Box::new(|_w: &mut WeightsWriter| {}), "`subject`"),
        (
            "dtype",
            Box::new(|w: &mut WeightsWriter| {
                w.f32("subject", &[3], &[0.0, 1.0, 2.0]).unwrap();
            }),
            "dtype F32, expected I64",
        ),
        (
            "rows",
            Box::new(|w: &mut WeightsWriter| {
                w.i64("subject", &[4], &[0, 1, 2, 3]).unwrap();
            }),
            "n = 4 rows",
        ),
    ];
    for (name, add, want) in cases {
        let p = d.join(format!("{name}.safetensors"));
        let mut w = raw_writer(&s);
        add(&mut w);
        w.write(&p).unwrap();
        let e = read_shard(&p).unwrap_err().to_string();
        assert!(e.contains(&format!("{name}.safetensors")) && e.contains(want), "{name}: {e}");
    }
    // targets stored as [n, 3, 102] instead of [n, 102, 3]
    let mut w = WeightsWriter::new();
    w.metadata("format", FORMAT).metadata("version", "1");
    w.f32("pose_token", &[3, 4], &s.pose_token).unwrap();
    w.f32("mhr_pose", &[3, MHR_POSE_DIM], &s.mhr_pose).unwrap();
    w.f32("targets", &[3, 3, MARKERS], &s.targets).unwrap();
    w.f32("target_weight", &[3, MARKERS], &s.target_weight).unwrap();
    w.i64("subject", &[3], &s.subject).unwrap();
    let p = d.join("transposed.safetensors");
    w.write(&p).unwrap();
    let e = read_shard(&p).unwrap_err().to_string();
    assert!(e.contains("transposed.safetensors") && e.contains("`targets`") && e.contains("[3, 102, 3]"), "{e}");
    // another format
    let mut w = raw_writer(&s);
    w.i64("subject", &[3], &s.subject).unwrap();
    w.metadata("format", "b3d-checkpoint");
    let p = d.join("fmt.safetensors");
    w.write(&p).unwrap();
    let e = read_shard(&p).unwrap_err().to_string();
    assert!(e.contains("fmt.safetensors") && e.contains("b3d-checkpoint"), "{e}");
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn read_dir_is_sorted_refuses_empty_dirs_and_mixed_widths() {
    let d = tmp("dir");
    let e = read_dir(&d).unwrap_err();
    assert!(matches!(e, ShardError::NoShards { .. }), "{e}");
    write_shard(&d.join("b.safetensors"), &sample(2, 3, 5)).unwrap();
    write_shard(&d.join("a.safetensors"), &sample(4, 3, 6)).unwrap();
    std::fs::write(d.join("notes.txt"), "not a shard").unwrap();
    let r = read_dir(&d).unwrap();
    assert_eq!(r.iter().map(|r| r.shard.n).collect::<Vec<_>>(), [4, 2]);
    assert!(r[0].file.ends_with("a.safetensors"));
    let (all, masked) = read_dir_merged(&d).unwrap();
    assert_eq!((all.n, all.subject.len(), all.pose_token.len(), masked.len()), (6, 6, 18, 0));
    write_shard(&d.join("c.safetensors"), &sample(1, 8, 7)).unwrap();
    let e = read_dir(&d).unwrap_err().to_string();
    assert!(e.contains("c.safetensors") && e.contains("width 8"), "{e}");
    std::fs::remove_dir_all(&d).unwrap();
}
