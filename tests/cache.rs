//! `b3d-wgpu cache` end to end with the tiny random SAM-3D-Body checkpoint of the infer tests:
//! shards in the documented format, K jitter variants per crop, subjects by folder, a bad image
//! skipped by name, and the same values from the same seed.

mod common;

use std::path::Path;
use std::process::Command;

use b3d_wgpu::model::marker_map::MarkerMap;
use b3d_wgpu::model::shards::{read_dir, MARKERS, MHR_POSE_DIM};
use common::tiny_sam3d::{checkpoint, token_dim};

const IMAGE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/infer/figure.png");

fn s(p: &Path) -> String {
    p.display().to_string()
}

#[test]
fn cache_writes_jittered_shards_by_subject_and_skips_a_bad_image() {
    let dir = std::env::temp_dir().join(format!("b3d-cache-cli-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    for sub in ["alice", "bob"] {
        std::fs::create_dir_all(dir.join(sub)).unwrap();
    }
    std::fs::copy(IMAGE, dir.join("alice/a.png")).unwrap();
    std::fs::copy(IMAGE, dir.join("bob/b.png")).unwrap();
    std::fs::write(dir.join("bob/broken.png"), b"not a png").unwrap();
    std::fs::write(dir.join("list.txt"), "# two people\nalice/a.png 90,30,250,390\nbob/broken.png\nbob/b.png\n")
        .unwrap();
    let sam3d = checkpoint(&dir);
    let map = dir.join("map.json");
    MarkerMap::b3d99_default().remap_vertices(500).save(&map).unwrap();
    let with_cmd = |out: &Path| {
        let o = Command::new(env!("CARGO_BIN_EXE_b3d-wgpu"))
            .arg("cache")
            .args(run_args(&dir, &sam3d, &map, out))
            .env("RUST_BACKTRACE", "0")
            .output()
            .unwrap();
        let text = format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
        (o.status.success(), text)
    };
    let (ok, text) = with_cmd(&dir.join("out1"));
    assert!(ok, "{text}");
    assert!(text.contains("skipped") && text.contains("broken.png"), "{text}");
    assert!(text.contains("cached 6 rows"), "{text}");

    let reads = read_dir(&dir.join("out1")).unwrap();
    // 6 rows, 4 per shard.
    assert_eq!(reads.iter().map(|r| r.shard.n).collect::<Vec<_>>(), [4, 2]);
    let d = token_dim();
    let mut subjects = Vec::new();
    let mut tokens = Vec::new();
    for r in &reads {
        assert!(r.masked.is_empty());
        let sh = &r.shard;
        assert_eq!(sh.token_width, d);
        assert_eq!((sh.mhr_pose.len(), sh.targets.len()), (sh.n * MHR_POSE_DIM, sh.n * MARKERS * 3));
        assert!(sh.target_weight.iter().all(|w| *w == 1.0));
        subjects.extend_from_slice(&sh.subject);
        tokens.extend(sh.pose_token.chunks(d).map(<[f32]>::to_vec));
    }
    // alice (sorted first) then bob; three variants each.
    assert_eq!(subjects, [0, 0, 0, 1, 1, 1]);
    // Variant 0 and the jittered ones see different pixels and boxes: different tokens.
    assert_ne!(tokens[0], tokens[1]);
    assert_ne!(tokens[1], tokens[2]);

    // The same seed gives the same shards; the folder is refused once it holds shards.
    let (ok, text) = with_cmd(&dir.join("out2"));
    assert!(ok, "{text}");
    // The values, not the bytes: the writer's header metadata is a hash map, in no fixed order.
    let (a, b) = (read_dir(&dir.join("out1")).unwrap(), read_dir(&dir.join("out2")).unwrap());
    assert_eq!(a.iter().map(|r| &r.shard).collect::<Vec<_>>(), b.iter().map(|r| &r.shard).collect::<Vec<_>>());
    let (ok, text) = with_cmd(&dir.join("out1"));
    assert!(!ok && text.contains("already holds"), "{text}");
    std::fs::remove_dir_all(&dir).unwrap();
}

fn run_args(dir: &Path, sam3d: &Path, map: &Path, out: &Path) -> Vec<String> {
    [
        s(&dir.join("list.txt")),
        "--weights".into(),
        s(sam3d),
        "--mapping".into(),
        s(map),
        "--heads".into(),
        "2".into(),
        "--jitter".into(),
        "2".into(),
        "--seed".into(),
        "5".into(),
        "--shard-size".into(),
        "4".into(),
        "--out".into(),
        s(out),
    ]
    .to_vec()
}
