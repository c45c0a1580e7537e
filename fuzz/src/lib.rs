//! The entry points of the fuzz targets, one function per target.
//!
//! Each `fuzz_targets/<target>.rs` is a one-line call into these, and the stable replay tests
//! (`ik/tests/fuzz_regressions.rs`, `tests/fuzz_regressions.rs`) compile the same source files
//! with `#[path]`, so a committed crash input under `regressions/<target>/` goes through exactly
//! the code the fuzzer ran. Readers of `b3d-ik` are in [`ik`], the root crate's (and the
//! weights and image readers it uses) in [`root`], because `b3d-ik`'s tests cannot see the
//! root crate.

pub mod alloc_cap;
pub mod ik;
pub mod root;

#[global_allocator]
static ALLOC: alloc_cap::Capped = alloc_cap::Capped;
