//! File output shared by the marker writer, the fit's outputs and the root crate's metrics.

use std::io::Write;
use std::path::{Path, PathBuf};

/// A file could not be written.
#[derive(Debug, thiserror::Error)]
#[error("{file}: {source}")]
pub struct WriteError {
    /// The file.
    pub file: PathBuf,
    /// What the operating system said.
    #[source]
    pub source: std::io::Error,
}

/// Write `bytes` to `path` atomically: a temporary file in the same directory, then a rename,
/// so a reader never sees a half-written table or plot.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), WriteError> {
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "out".into());
    // Two writers in one process (parallel tests, say) must not share a temporary name.
    static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let n = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let tmp = dir.join(format!(".{name}.tmp-{}-{n}", std::process::id()));
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        // Best effort: a stale temp file is harmless but untidy.
        let _ = std::fs::remove_file(&tmp);
    }
    result.map_err(|source| WriteError { file: path.to_path_buf(), source })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_the_bytes_and_names_the_file_it_could_not_write() {
        let dir = std::env::temp_dir().join(format!("b3d-io-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("a.txt");
        write_atomic(&path, b"one").unwrap();
        write_atomic(&path, b"two").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"two");
        let leftovers: Vec<_> = std::fs::read_dir(&dir).unwrap().filter_map(|e| e.ok()).collect();
        assert_eq!(leftovers.len(), 1, "temporary files left: {leftovers:?}");
        let bad = dir.join("missing/b.txt");
        let e = write_atomic(&bad, b"x").unwrap_err();
        assert_eq!(e.file, bad);
        assert!(e.to_string().starts_with(&bad.display().to_string()), "{e}");
    }
}
