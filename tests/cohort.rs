//! A cohort run as two shards in two processes into one output folder, one of them killed
//! midway and re-run: its merged result equals the unsharded run's, nothing finished is
//! processed again, nothing is lost (docs/cohorts.md).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const WALK: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/data/walk.trc");

fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_b3d-wgpu"));
    c.env("RUST_BACKTRACE", "0");
    c
}

fn s(p: &Path) -> String {
    p.display().to_string()
}

/// Frames `a..b` of the shipped walk as a TRC of their own.
fn cut(to: &Path, a: usize, b: usize) {
    let text = std::fs::read_to_string(WALK).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    let mut header: Vec<String> = lines[..5].iter().map(|l| l.to_string()).collect();
    let mut f: Vec<String> = header[2].split('\t').map(str::to_string).collect();
    f[2] = (b - a).to_string();
    f[7] = (b - a).to_string();
    header[2] = f.join("\t");
    let data: Vec<&str> = lines[5..].iter().copied().filter(|l| !l.trim().is_empty()).collect();
    let mut out = header.join("\n") + "\n";
    for (i, l) in data[a..b].iter().enumerate() {
        let mut c: Vec<&str> = l.split('\t').collect();
        let n = (i + 1).to_string();
        c[0] = &n;
        out += &c.join("\t");
        out.push('\n');
    }
    std::fs::write(to, out).unwrap();
}

/// `fit` flags that keep each trial at a second or two.
const QUICK: [&str; 7] =
    ["--no-plot", "--scale-frames", "3", "--cold-iterations", "40,40,40", "--warm-iterations", "25,25,25"];

fn fit(args: &[&str]) -> std::process::Output {
    bin().arg("fit").args(args).args(QUICK).output().unwrap()
}

fn status(out: &Path, name: &str) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(out.join(".b3d-status").join(format!("{name}.json"))).unwrap()).unwrap()
}

#[test]
fn two_shards_one_killed_and_rerun_equal_the_unsharded_run() {
    let dir = std::env::temp_dir().join(format!("b3d-cohort-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(dir.join("trials")).unwrap();
    let n = 5;
    let mut csv = String::from("input,name,reference\n");
    for k in 0..n {
        let (a, b) = (k * 7, k * 7 + 10);
        cut(&dir.join(format!("trials/t{k}.trc")), a, b);
        csv += &format!("trials/t{k}.trc,subject{k},refs/subject{k}.mot\n");
    }
    std::fs::write(dir.join("m.csv"), &csv).unwrap();
    // References: the same trials fitted with per-frame scales (a different, honest answer).
    let refs = dir.join("refs");
    for k in 0..n {
        let o = fit(&[&s(&dir.join(format!("trials/t{k}.trc"))), "--per-frame-scale", "--out", &s(&refs)]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        std::fs::rename(refs.join(format!("t{k}.mot")), refs.join(format!("subject{k}.mot"))).unwrap();
    }
    let manifest = s(&dir.join("m.csv"));

    // The unsharded run.
    let whole = dir.join("whole");
    let o = fit(&["--manifest", &manifest, "--out", &s(&whole)]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));

    // Two shards into one folder at once; shard 1 is killed once its first row is done.
    let split = dir.join("split");
    let mut shard0 = bin()
        .arg("fit")
        .args(["--manifest", &manifest, "--out", &s(&split), "--shard", "0/2"])
        .args(QUICK)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut shard1 = bin()
        .arg("fit")
        .args(["--manifest", &manifest, "--out", &s(&split)])
        .args(QUICK)
        .env("SLURM_ARRAY_TASK_ID", "1")
        .env("SLURM_ARRAY_TASK_COUNT", "2")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    loop {
        let first_done =
            split.join(".b3d-status/subject1.json").exists() && status(&split, "subject1")["state"] == "done";
        if first_done {
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(300), "shard 1 never finished its first row");
        assert!(shard1.try_wait().unwrap().is_none(), "shard 1 ended before its first row was done");
        std::thread::sleep(Duration::from_millis(5));
    }
    shard1.kill().unwrap();
    shard1.wait().unwrap();
    assert!(shard0.wait().unwrap().success());
    // The kill landed midway: shard 1's second row (subject3) is not done.
    let s3 = split.join(".b3d-status/subject3.json");
    assert!(!s3.exists() || status(&split, "subject3")["state"] != "done", "shard 1 finished before the kill");

    // merge sees the gap and says so.
    let o = bin().args(["merge", "--manifest", &manifest, "--out", &s(&split), "--no-plots"]).output().unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && e.contains("1 input(s) not done") && e.contains("t3.trc"), "{e}");

    // The re-run of shard 1 skips its done row and finishes the other.
    let o = bin()
        .arg("fit")
        .args(["--manifest", &manifest, "--out", &s(&split), "--shard", "1/2"])
        .args(QUICK)
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(out.contains("1 to process, 1 done before") && out.contains("skipped") && out.contains("t1.trc"), "{out}");

    // Every row once (the killed one twice), and the same files as the unsharded run.
    for k in 0..n {
        let name = format!("subject{k}");
        let st = status(&split, &name);
        assert_eq!(st["state"], "done", "{name}");
        let want_attempts = if k == 3 { [1, 2] } else { [1, 1] };
        let a = st["attempts"].as_u64().unwrap();
        assert!(want_attempts.contains(&a), "{name}: {a} attempts");
        assert_eq!(st["shard"], if k % 2 == 0 { "0/2" } else { "1/2" }, "{name}");
        for ext in ["mot", "json"] {
            let f = format!("{name}.{ext}");
            assert_eq!(std::fs::read(whole.join(&f)).unwrap(), std::fs::read(split.join(&f)).unwrap(), "{f} differs");
        }
    }
    // No staging leftovers of the killed process.
    let hidden: Vec<String> = std::fs::read_dir(&split)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(".b3d-staging") || n.starts_with(".b3d-publish"))
        .collect();
    // The re-run's OutputSet::begin recovered the killed shard's staging folder.
    assert!(hidden.is_empty(), "{hidden:?}");

    // The cohort tables of both runs are the same.
    for out in [&whole, &split] {
        let o = bin().args(["merge", "--manifest", &manifest, "--out", &s(out), "--no-plots"]).output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    for f in ["trials.csv", "joints.csv", "report.md"] {
        let (a, b) = (
            std::fs::read(whole.join("cohort").join(f)).unwrap(),
            std::fs::read(split.join("cohort").join(f)).unwrap(),
        );
        assert_eq!(a, b, "{f} differs between the unsharded and the sharded run");
    }
    let trials = std::fs::read_to_string(split.join("cohort/trials.csv")).unwrap();
    let names: std::collections::BTreeSet<&str> = trials.lines().skip(1).filter_map(|l| l.split(',').nth(1)).collect();
    assert_eq!(names.len(), n, "{trials}");
    let cohort = std::fs::read_to_string(split.join("cohort/cohort.csv")).unwrap();
    assert_eq!(cohort.lines().filter(|l| l.contains(",done,")).count(), n, "{cohort}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn manifest_errors_name_the_line_and_flags_need_a_manifest() {
    let dir = std::env::temp_dir().join(format!("b3d-cohort-bad-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let m = dir.join("m.csv");
    std::fs::write(&m, "input,name\na.trc,x\nb.trc,x\n").unwrap();
    let o = bin().args(["fit", "--manifest", &s(&m), "--out", &s(&dir.join("o"))]).output().unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && e.contains("m.csv:3") && e.contains("output name `x` is also line 2's"), "{e}");
    let o = bin().args(["fit", WALK, "--shard", "0/2", "--out", &s(&dir.join("o"))]).output().unwrap();
    assert!(String::from_utf8_lossy(&o.stderr).contains("--shard applies to a --manifest run"));
    // A failing row is recorded, the others go on, the run ends non-zero.
    std::fs::write(&m, format!("input,name\nmissing.trc,gone\n{WALK},walk\n")).unwrap();
    let out: PathBuf = dir.join("o");
    let o = fit(&["--manifest", &s(&m), "--out", &s(&out)]);
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && e.contains("1 of 2 input(s)") && e.contains("missing.trc"), "{e}");
    assert_eq!(status(&out, "gone")["state"], "failed");
    assert_eq!(status(&out, "walk")["state"], "done");
    assert!(out.join("walk.mot").is_file());
    // eval refuses shards: its bias offsets pool over the cohort.
    let o = bin().args(["eval", "--manifest", &s(&m), "--shard", "0/2", "--out", &s(&out)]).output().unwrap();
    assert!(String::from_utf8_lossy(&o.stderr).contains("pool over every trial"));
    std::fs::remove_dir_all(&dir).ok();
}
