//! The error catalogue (docs/robustness.md#error-catalogue): one test per user-facing error
//! class, each running the command a user would run on a bad input and asserting that the
//! message names the file and the item (line, element, attribute, marker, column, tensor,
//! element index) and what was expected, that the exit status is 1 (not a panic's 101 or a
//! signal), and that nothing is written.

use std::path::{Path, PathBuf};
use std::process::Command;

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
fn output_folder_is_a_file() {
    let d = scratch("outfile");
    let out = write(&d, "taken", "x");
    let trc = root().join("data/walk.trc");
    fails_naming(&["fit", trc.to_str().unwrap(), "--out", &out], &["taken", "is a file, expected a folder"]);
}
