//! `B3D_DUMP_WGSL=DIR`: every kernel's final WGSL text (after includes, specialisation and
//! generation) written to `DIR/<kernel>-<entry>-<hash>.wgsl` when its pipeline is first built,
//! so a shader compiler's complaint or a driver's miscompile can be read against the exact
//! text it was given (docs/kernels.md).

use std::path::{Path, PathBuf};

use crate::error::{EngineError, Result};

/// The environment variable naming the dump folder.
pub const DUMP_ENV: &str = "B3D_DUMP_WGSL";

/// 64-bit FNV-1a: stable across builds and platforms, so a dump's name identifies its text.
pub fn text_hash(text: &str) -> u64 {
    text.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3))
}

/// The dump file for `kernel`'s `entry` with this text, inside `dir`.
pub fn dump_path(dir: &Path, kernel: &str, entry: &str, text: &str) -> PathBuf {
    let clean =
        |s: &str| s.chars().map(|c| if c.is_ascii_alphanumeric() || c == '_' { c } else { '_' }).collect::<String>();
    dir.join(format!("{}-{}-{:016x}.wgsl", clean(kernel), clean(entry), text_hash(text)))
}

/// Write the text to `dir` (created if missing); the error names the file.
pub fn dump_to(dir: &Path, kernel: &str, entry: &str, text: &str) -> Result<PathBuf> {
    let path = dump_path(dir, kernel, entry, text);
    let io = |source| EngineError::DumpWgsl { path: path.display().to_string(), source };
    std::fs::create_dir_all(dir).map_err(io)?;
    std::fs::write(&path, text).map_err(io)?;
    Ok(path)
}

/// Dump when `B3D_DUMP_WGSL` is set (native builds; the browser has no file system).
pub fn dump_if_asked(kernel: &str, entry: &str, text: &str) -> Result<()> {
    #[cfg(not(target_arch = "wasm32"))]
    if let Some(dir) = std::env::var_os(DUMP_ENV).filter(|d| !d.is_empty()) {
        dump_to(Path::new(&dir), kernel, entry, text)?;
    }
    #[cfg(target_arch = "wasm32")]
    let _ = (kernel, entry, text);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dumps_are_named_by_kernel_entry_and_text() {
        let dir = std::env::temp_dir().join(format!("b3d-dump-{}", std::process::id()));
        let a = dump_to(&dir, "fk::b3d99", "main", "fn a() {}").unwrap();
        let b = dump_to(&dir, "fk::b3d99", "main", "fn b() {}").unwrap();
        assert_ne!(a, b, "different texts get different files");
        let name = a.file_name().unwrap().to_string_lossy().into_owned();
        assert!(name.starts_with("fk__b3d99-main-") && name.ends_with(".wgsl"), "{name}");
        assert_eq!(std::fs::read_to_string(&a).unwrap(), "fn a() {}");
        // FNV-1a of "a" is a published test vector.
        assert_eq!(text_hash("a"), 0xaf63_dc4c_8601_ec8c);
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn an_unwritable_folder_is_named_in_the_error() {
        let file = std::env::temp_dir().join(format!("b3d-dump-file-{}", std::process::id()));
        std::fs::write(&file, "not a folder").unwrap();
        let e = dump_to(&file, "k", "main", "x").unwrap_err().to_string();
        assert!(e.contains("b3d-dump-file") && e.contains("B3D_DUMP_WGSL"), "{e}");
        std::fs::remove_file(&file).ok();
    }
}
