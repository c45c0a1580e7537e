//! Helpers shared by the GPU tests and benches: one serialised test device, seeded random data,
//! and tolerance checks that say where and by how much a result is off.

use std::sync::{Mutex, MutexGuard, OnceLock};

use crate::gpu::{Gpu, GpuOptions};

static LOCK: Mutex<()> = Mutex::new(());
static GPU: OnceLock<Gpu> = OnceLock::new();

/// The shared test device, with a guard that serialises GPU tests (lavapipe dislikes contention).
///
/// Panics with the engine's error (no adapter, no device) so a missing driver fails loudly.
pub fn gpu() -> (MutexGuard<'static, ()>, Gpu) {
    let guard = LOCK.lock().unwrap_or_else(|p| p.into_inner());
    let gpu = GPU.get_or_init(|| match Gpu::new(GpuOptions::default().with_env()) {
        Ok(g) => g,
        Err(e) => panic!("GPU tests need an adapter: {e}"),
    });
    (guard, gpu.clone())
}

pub use crate::rng::Rng;

/// Largest |got − want| / (atol + rtol·|want|) and where it happens; ≤ 1 means within tolerance.
pub fn worst(got: &[f32], want: &[f32], atol: f32, rtol: f32) -> (f32, usize) {
    let mut w = (0.0f32, 0usize);
    for (i, (g, e)) in got.iter().zip(want).enumerate() {
        let r = if g.is_nan() != e.is_nan() {
            f32::INFINITY
        } else if g.is_nan() || g == e {
            0.0
        } else {
            (g - e).abs() / (atol + rtol * e.abs())
        };
        if r > w.0 || r.is_nan() {
            w = (r, i);
        }
    }
    w
}

/// Assert `got` matches `want` element-wise within `atol + rtol·|want|`.
#[track_caller]
pub fn assert_close(what: &str, got: &[f32], want: &[f32], atol: f32, rtol: f32) {
    assert_eq!(got.len(), want.len(), "{what}: length {} vs {}", got.len(), want.len());
    let (r, i) = worst(got, want, atol, rtol);
    assert!(
        r <= 1.0,
        "{what}: element {i} is {} but the reference says {} (|diff| {:.3e}, {:.2}x the tolerance atol {atol:e} rtol {rtol:e})",
        got[i],
        want[i],
        (got[i] - want[i]).abs(),
        r
    );
}
