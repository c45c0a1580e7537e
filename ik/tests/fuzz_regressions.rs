//! Replays the committed fuzz inputs of the `b3d-ik` readers (`fuzz/regressions/<target>/`,
//! minimised inputs that once crashed, hung or exhausted memory) through the same entry points
//! the fuzz targets call, on stable: each must return (an `Err` from the reader is fine), not
//! panic. The entry points are `fuzz/src/ik.rs` itself, compiled in here with `#[path]`, so the
//! fuzzer and this test cannot drift apart. How to add an input: docs/fuzzing.md.

#[path = "../../fuzz/src/ik.rs"]
mod entries;
// The fuzz targets' allocator, so an input that reserves absurd amounts of memory fails here too.
#[path = "../../fuzz/src/alloc_cap.rs"]
mod alloc_cap;
#[global_allocator]
static ALLOC: alloc_cap::Capped = alloc_cap::Capped;

use std::io::Write;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};

fn regressions() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../fuzz/regressions")
}

/// Every input under `fuzz/regressions/<target>/` of `targets`, sorted.
fn inputs(targets: &[&str]) -> Vec<(String, PathBuf)> {
    let mut out = Vec::new();
    for &t in targets {
        let Ok(dir) = std::fs::read_dir(regressions().join(t)) else { continue };
        let mut files: Vec<PathBuf> = dir.map(|e| e.unwrap().path()).filter(|p| p.is_file()).collect();
        files.sort();
        out.extend(files.into_iter().map(|p| (t.to_string(), p)));
    }
    out
}

/// Runs every input of `targets`, and fails naming each one that panicked.
fn replay(targets: &[&str]) -> usize {
    let all = inputs(targets);
    let failed: Vec<String> = all
        .iter()
        .filter_map(|(t, p)| {
            let data = std::fs::read(p).unwrap();
            // Straight to stderr, past the test harness's capture: an input that aborts the
            // process (stack overflow, refused allocation) is then still named.
            let _ = writeln!(std::io::stderr(), "replaying {t}: {}", p.display());
            let ran = catch_unwind(AssertUnwindSafe(|| assert!(entries::run(t, &data), "unknown target {t}")));
            ran.is_err().then(|| format!("{t}: {}", p.display()))
        })
        .collect();
    assert!(failed.is_empty(), "fuzz regressions panicked (the panic messages are above):\n{}", failed.join("\n"));
    all.len()
}

#[test]
fn fuzz_regressions_of_the_ik_readers_do_not_panic() {
    replay(entries::TARGETS);
}

#[test]
fn fuzz_entry_points_take_every_seed() {
    // The seeds are valid files; running them keeps the entry points exercised on stable even
    // where no crash input is committed yet.
    let seeds = Path::new(env!("CARGO_MANIFEST_DIR")).join("../fuzz/seeds");
    let mut n = 0;
    for &t in entries::TARGETS {
        for e in std::fs::read_dir(seeds.join(t)).unwrap() {
            let data = std::fs::read(e.unwrap().path()).unwrap();
            assert!(entries::run(t, &data));
            n += 1;
        }
    }
    assert!(n > 0);
}
