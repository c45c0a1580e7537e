//! A run's files are published as a set (docs/robustness.md#output-sets): a kill at any point
//! of the writing leaves the previous outputs or the complete new set, an error leaves no
//! temporary file, and a bad `--out` fails before the work.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use b3d_wgpu::ik::io::{recover, ABORT_AT_ENV};

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("b3d-outputs-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// `fit` of the example with few iterations (`cold` sets the outputs apart), aborting at output
/// step `abort_at` when given.
fn fit(out: &Path, cold: &str, abort_at: Option<usize>) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_b3d-wgpu"));
    c.args(["fit", root().join("data/walk.trc").to_str().unwrap(), "--out", out.to_str().unwrap()]).args([
        "--cold-iterations",
        cold,
        "--warm-iterations",
        "3,3,3",
        "--scale-frames",
        "2",
    ]);
    if let Some(k) = abort_at {
        c.env(ABORT_AT_ENV, k.to_string());
    }
    c.output().unwrap()
}

/// Every entry of `dir` (hidden ones included) with its bytes.
fn listing(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut v: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| {
            let e = e.unwrap();
            let bytes = if e.path().is_dir() { b"<dir>".to_vec() } else { std::fs::read(e.path()).unwrap() };
            (e.file_name().to_string_lossy().into_owned(), bytes)
        })
        .collect();
    v.sort();
    v
}

fn names(l: &[(String, Vec<u8>)]) -> Vec<&str> {
    l.iter().map(|(n, _)| n.as_str()).collect()
}

#[test]
fn a_kill_at_any_step_of_the_writing_leaves_the_old_set_or_the_new_one() {
    let (old_dir, new_dir) = (tmp("old"), tmp("new"));
    assert!(fit(&old_dir, "4,4,4", None).status.success());
    assert!(fit(&new_dir, "6,6,6", None).status.success());
    let (old, new) = (listing(&old_dir), listing(&new_dir));
    assert_eq!(names(&old), ["walk.json", "walk.mot", "walk.png"]);
    assert_eq!(names(&old), names(&new));
    assert_ne!(old, new, "the two runs must write different files for the test to tell them apart");
    let dir = tmp("killed");
    // Three staged files, the journal, three renames.
    for k in 1..=7 {
        for (name, bytes) in &old {
            std::fs::write(dir.join(name), bytes).unwrap();
        }
        let o = fit(&dir, "6,6,6", Some(k));
        assert!(!o.status.success(), "step {k}: the run was to be killed");
        let after = listing(&dir);
        let visible: Vec<_> = after.iter().filter(|(n, _)| !n.starts_with('.')).cloned().collect();
        if k <= 4 {
            assert_eq!(visible, old, "step {k}: killed before publishing, the previous outputs stay as they were");
        }
        // What the killed run left is cleared (before the journal) or finished (after it) by the
        // next run in the folder, which starts with this.
        recover(&dir).unwrap();
        let expected = if k <= 4 { &old } else { &new };
        assert_eq!(&listing(&dir), expected, "step {k}");
    }
}

#[test]
fn a_bad_out_fails_before_the_fit_and_an_error_leaves_no_temporary_file() {
    let dir = tmp("badout");
    let file = dir.join("not-a-folder");
    std::fs::write(&file, "x").unwrap();
    let o = fit(&file, "4,4,4", None);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(err.contains("not-a-folder") && err.contains("is a file, expected a folder"), "{err}");
    assert!(!String::from_utf8_lossy(&o.stdout).contains("frames fitted"), "the fit ran before --out was checked");

    // An error after the output set was begun (a static trial that cannot be read).
    let out = tmp("error-after-begin");
    let o = Command::new(env!("CARGO_BIN_EXE_b3d-wgpu"))
        .args(["fit", root().join("data/walk.trc").to_str().unwrap(), "--out", out.to_str().unwrap()])
        .args(["--static", dir.join("missing.trc").to_str().unwrap()])
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("missing.trc"));
    assert_eq!(listing(&out), vec![], "an error leaves nothing behind");
}
