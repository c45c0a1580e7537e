//! Argument parsing of the commands: a mistyped choice is a usage error naming the choices,
//! before any file is opened or any GPU is asked for.

use std::process::Command;

#[test]
fn a_mistyped_precision_is_refused_with_the_choices() {
    for cmd in [
        ["backbone", "--weights", "w.safetensors", "--input", "x.png", "--out", "o.safetensors"].as_slice(),
        &["mhr", "x.png", "--weights", "w.safetensors"],
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_b3d-wgpu")).args(cmd).args(["--precision", "f61"]).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{cmd:?}: {err}");
        assert!(err.contains("invalid value 'f61'") && err.contains("auto, f32, f16"), "{cmd:?}: {err}");
    }
}
