//! Test support shared by every crate's tests and the benches: one serialised test device, the
//! seeded generator, tolerance checks that say where and by how much a result is off, a
//! finite-difference gradient checker and a safetensors fixture reader.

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

/// |a − b| for a checker: NaN against a number is infinitely far (so a NaN output never passes a
/// bound), NaN against NaN (a gap in both) is no difference.
fn gap(a: f64, b: f64) -> f64 {
    match (a.is_nan(), b.is_nan()) {
        (true, true) => 0.0,
        (false, false) => (a - b).abs(),
        _ => f64::INFINITY,
    }
}

/// Largest |a − b| over two equally long slices (0 for empty ones; NaN on one side only is ∞).
#[track_caller]
pub fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len(), "max_abs_diff: length {} vs {}", a.len(), b.len());
    a.iter().zip(b).map(|(&x, &y)| gap(x, y)).fold(0.0, f64::max)
}

/// Largest |got − want| / max(|want|, floor): a relative error that does not blow up at zero
/// (NaN on one side only is ∞).
#[track_caller]
pub fn max_rel_err(got: &[f64], want: &[f64], floor: f64) -> f64 {
    assert_eq!(got.len(), want.len(), "max_rel_err: length {} vs {}", got.len(), want.len());
    got.iter().zip(want).map(|(&g, &w)| gap(g, w) / w.abs().max(floor)).fold(0.0, f64::max)
}

/// Assert `got` matches `want` element-wise within `atol + rtol·|want|` (f64), naming the worst element.
#[track_caller]
pub fn assert_close_f64(what: &str, got: &[f64], want: &[f64], atol: f64, rtol: f64) {
    assert_eq!(got.len(), want.len(), "{what}: length {} vs {}", got.len(), want.len());
    let mut worst = (0.0f64, 0usize);
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        let r = if g.is_nan() != w.is_nan() { f64::INFINITY } else { (g - w).abs() / (atol + rtol * w.abs()) };
        if r > worst.0 {
            worst = (r, i);
        }
    }
    let (r, i) = worst;
    assert!(
        r <= 1.0,
        "{what}: element {i} is {} but the reference says {} (|diff| {:.3e}, {r:.2}x the tolerance atol {atol:e} rtol {rtol:e})",
        got[i],
        want[i],
        (got[i] - want[i]).abs(),
    );
}

/// Central difference `(f(h) − f(−h)) / 2h` of a function of the step.
pub fn central_diff(h: f64, mut f: impl FnMut(f64) -> f64) -> f64 {
    (f(h) - f(-h)) / (2.0 * h)
}

/// Central-difference Jacobian column of a vector function of the step: `(f(h) − f(−h)) / 2h`.
pub fn central_diff_vec(h: f64, mut f: impl FnMut(f64) -> Vec<f64>) -> Vec<f64> {
    let (p, m) = (f(h), f(-h));
    p.iter().zip(&m).map(|(a, b)| (a - b) / (2.0 * h)).collect()
}

/// Check an analytic gradient against central differences, one coordinate at a time.
///
/// `loss_at(k, t)` evaluates the loss with coordinate `k` moved by `t` (a plain add, or a
/// tangent-space step for quaternion coordinates); each `|fd − analytic[k]|` must stay below
/// `tol · (1 + |fd|)`. Panics naming `what`, the coordinate and both values.
#[track_caller]
pub fn check_gradient(what: &str, analytic: &[f64], h: f64, tol: f64, mut loss_at: impl FnMut(usize, f64) -> f64) {
    for (k, &g) in analytic.iter().enumerate() {
        let fd = central_diff(h, |t| loss_at(k, t));
        assert!((fd - g).abs() < tol * (1.0 + fd.abs()), "{what} {k}: finite difference {fd}, analytic {g}");
    }
}

/// Check analytic Jacobian columns against central differences.
///
/// `value_at(k, t)` evaluates the vector function with coordinate `k` moved by `t`; `column(k)`
/// is the analytic ∂f/∂x_k. Each row must agree within `atol`. Panics naming `what`, the
/// coordinate, the row and both values.
#[track_caller]
pub fn check_jacobian(
    what: &str,
    ncols: usize,
    h: f64,
    atol: f64,
    mut column: impl FnMut(usize) -> Vec<f64>,
    mut value_at: impl FnMut(usize, f64) -> Vec<f64>,
) {
    for k in 0..ncols {
        let fd = central_diff_vec(h, |t| value_at(k, t));
        let an = column(k);
        assert_eq!(fd.len(), an.len(), "{what} column {k}: {} rows by differences, {} analytic", fd.len(), an.len());
        for (r, (f, a)) in fd.iter().zip(&an).enumerate() {
            assert!((f - a).abs() < atol, "{what} column {k} row {r}: finite difference {f}, analytic {a}");
        }
    }
}

/// A test fixture file (safetensors): every tensor widened to f64, with its shape.
///
/// Tests take sizes from the fixture's shapes, never from constants, so another fixture of
/// the same layout can be swapped in.
pub struct Fixture {
    path: String,
    tensors: std::collections::HashMap<String, (Vec<usize>, Vec<f64>)>,
}

impl Fixture {
    /// Read `path`; panics naming the file (and the tensor with an unsupported dtype).
    #[track_caller]
    pub fn load(path: impl AsRef<std::path::Path>) -> Fixture {
        let path = path.as_ref().display().to_string();
        let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("fixture {path}: {e}"));
        let st = safetensors::SafeTensors::deserialize(&bytes).unwrap_or_else(|e| panic!("fixture {path}: {e}"));
        let mut tensors = std::collections::HashMap::new();
        for (name, v) in st.tensors() {
            let data = widen(v.dtype(), v.data())
                .unwrap_or_else(|| panic!("fixture {path}: {name} has dtype {:?}", v.dtype()));
            tensors.insert(name.to_string(), (v.shape().to_vec(), data));
        }
        Fixture { path, tensors }
    }

    /// Whether the fixture holds `name`.
    pub fn has(&self, name: &str) -> bool {
        self.tensors.contains_key(name)
    }

    /// Tensor names, sorted.
    pub fn names(&self) -> Vec<&str> {
        let mut n: Vec<&str> = self.tensors.keys().map(String::as_str).collect();
        n.sort_unstable();
        n
    }

    /// Shape and values of `name`; panics naming the file and the tensors it does hold.
    #[track_caller]
    pub fn get(&self, name: &str) -> (&[usize], &[f64]) {
        match self.tensors.get(name) {
            Some((s, d)) => (s, d),
            None => panic!("fixture {} has no tensor {name} (it holds {:?})", self.path, self.names()),
        }
    }

    /// Shape of `name`.
    #[track_caller]
    pub fn shape(&self, name: &str) -> &[usize] {
        self.get(name).0
    }

    /// Values of `name` as f64.
    #[track_caller]
    pub fn f64(&self, name: &str) -> &[f64] {
        self.get(name).1
    }

    /// Values of `name` narrowed to f32 (for GPU inputs).
    #[track_caller]
    pub fn f32(&self, name: &str) -> Vec<f32> {
        self.f64(name).iter().map(|&x| x as f32).collect()
    }

    /// Values of `name` as bytes (images, masks); panics naming the first value that is not an
    /// integer in 0..=255, so a float tensor is not silently truncated.
    #[track_caller]
    pub fn u8(&self, name: &str) -> Vec<u8> {
        let data = self.f64(name);
        if let Some(i) = data.iter().position(|&x| !(x.fract() == 0.0 && (0.0..=255.0).contains(&x))) {
            panic!("fixture {}: {name} element {i} is {}, not a byte", self.path, data[i]);
        }
        data.iter().map(|&x| x as u8).collect()
    }

    /// Row `i` of `name` along its first axis.
    #[track_caller]
    pub fn row(&self, name: &str, i: usize) -> &[f64] {
        let (shape, data) = self.get(name);
        let w: usize = shape.iter().skip(1).product();
        assert!(i < shape.first().copied().unwrap_or(0), "fixture {}: {name} {shape:?} has no row {i}", self.path);
        &data[i * w..(i + 1) * w]
    }
}

fn widen(dtype: safetensors::Dtype, b: &[u8]) -> Option<Vec<f64>> {
    use safetensors::Dtype as D;
    Some(match dtype {
        D::F64 => {
            b.chunks_exact(8).map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]])).collect()
        }
        D::F32 => b.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f64).collect(),
        D::F16 => b.chunks_exact(2).map(|c| half::f16::from_le_bytes([c[0], c[1]]).to_f64()).collect(),
        D::BF16 => b.chunks_exact(2).map(|c| half::bf16::from_le_bytes([c[0], c[1]]).to_f64()).collect(),
        D::I64 => b
            .chunks_exact(8)
            .map(|c| i64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]) as f64)
            .collect(),
        D::I32 => b.chunks_exact(4).map(|c| i32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f64).collect(),
        D::U32 => b.chunks_exact(4).map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f64).collect(),
        D::U8 => b.iter().map(|&x| x as f64).collect(),
        D::BOOL => b.iter().map(|&x| (x != 0) as u8 as f64).collect(),
        _ => return None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gradient_checker_accepts_a_right_gradient_and_rejects_a_wrong_one() {
        let x = [0.3f64, -1.2, 2.0];
        let loss = |x: &[f64]| x[0] * x[0] * x[1] + x[2].sin();
        let grad = [2.0 * x[0] * x[1], x[0] * x[0], x[2].cos()];
        let at = |k: usize, t: f64| {
            let mut y = x;
            y[k] += t;
            loss(&y)
        };
        check_gradient("toy", &grad, 1e-6, 1e-6, at);
        let wrong = [grad[0], grad[1] * 1.01, grad[2]];
        let r = std::panic::catch_unwind(|| check_gradient("toy", &wrong, 1e-6, 1e-6, at));
        let msg = r.err().and_then(|e| e.downcast::<String>().ok()).map(|s| *s).unwrap_or_default();
        assert!(msg.contains("toy 1"), "{msg}");
    }

    #[test]
    fn jacobian_checker_compares_every_row() {
        let x = [0.5f64, 0.25];
        let f = |x: &[f64]| vec![x[0] * x[1], x[0] + 3.0 * x[1], x[1].exp()];
        let cols = |k: usize| if k == 0 { vec![x[1], 1.0, 0.0] } else { vec![x[0], 3.0, x[1].exp()] };
        let at = |k: usize, t: f64| {
            let mut y = x;
            y[k] += t;
            f(&y)
        };
        check_jacobian("toy", 2, 1e-6, 1e-8, cols, at);
        let r = std::panic::catch_unwind(|| {
            check_jacobian("toy", 2, 1e-6, 1e-8, |k| cols(k).iter().map(|v| v * 1.001).collect(), at)
        });
        assert!(r.is_err());
    }

    #[test]
    fn fixtures_widen_every_dtype_and_name_what_is_missing() {
        let dir = std::env::temp_dir().join(format!("b3d-fixture-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("f.safetensors");
        let a: Vec<u8> = [1.5f64, -2.0, 3.25, 4.0, 5.0, 6.5].iter().flat_map(|v| v.to_le_bytes()).collect();
        let b: Vec<u8> =
            [half::f16::from_f32(0.5), half::f16::from_f32(-1.0)].iter().flat_map(|v| v.to_le_bytes()).collect();
        let c: Vec<u8> = [7i64, -3].iter().flat_map(|v| v.to_le_bytes()).collect();
        let views = vec![
            ("a", safetensors::tensor::TensorView::new(safetensors::Dtype::F64, vec![2, 3], &a).unwrap()),
            ("b", safetensors::tensor::TensorView::new(safetensors::Dtype::F16, vec![2], &b).unwrap()),
            ("c", safetensors::tensor::TensorView::new(safetensors::Dtype::I64, vec![2], &c).unwrap()),
        ];
        safetensors::serialize_to_file(views, None, &path).unwrap();
        let fx = Fixture::load(&path);
        assert_eq!(fx.shape("a"), &[2, 3]);
        assert_eq!(fx.row("a", 1), &[4.0, 5.0, 6.5]);
        assert_eq!(fx.f64("b"), &[0.5, -1.0]);
        assert_eq!(fx.f32("c"), vec![7.0, -3.0]);
        assert_eq!(fx.names(), vec!["a", "b", "c"]);
        let r = std::panic::catch_unwind(|| fx.get("missing").0.len());
        let msg = r.err().and_then(|e| e.downcast::<String>().ok()).map(|s| *s).unwrap_or_default();
        assert!(msg.contains("no tensor missing") && msg.contains("f.safetensors"), "{msg}");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn bytes_survive_the_widening_and_a_non_byte_is_named() {
        let dir = std::env::temp_dir().join(format!("b3d-fixture-u8-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("u8.safetensors");
        let px: Vec<u8> = vec![0, 1, 127, 128, 254, 255];
        let f: Vec<u8> = [3.0f32, 0.5].iter().flat_map(|v| v.to_le_bytes()).collect();
        let views = vec![
            ("px", safetensors::tensor::TensorView::new(safetensors::Dtype::U8, vec![2, 3], &px).unwrap()),
            ("f", safetensors::tensor::TensorView::new(safetensors::Dtype::F32, vec![2], &f).unwrap()),
        ];
        safetensors::serialize_to_file(views, None, &path).unwrap();
        let fx = Fixture::load(&path);
        assert_eq!(fx.u8("px"), px);
        assert_eq!(fx.shape("px"), &[2, 3]);
        let r = std::panic::catch_unwind(|| fx.u8("f"));
        let msg = r.err().and_then(|e| e.downcast::<String>().ok()).map(|s| *s).unwrap_or_default();
        assert!(msg.contains("f element 1 is 0.5"), "{msg}");
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn close_checks_name_the_worst_element() {
        assert_close_f64("v", &[1.0, 2.0], &[1.0, 2.0 + 1e-9], 1e-8, 0.0);
        let r = std::panic::catch_unwind(|| assert_close_f64("v", &[1.0, 2.5], &[1.0, 2.0], 1e-8, 1e-3));
        let msg = r.err().and_then(|e| e.downcast::<String>().ok()).map(|s| *s).unwrap_or_default();
        assert!(msg.contains("element 1"), "{msg}");
        assert_eq!(max_abs_diff(&[1.0, -2.0], &[1.5, -2.0]), 0.5);
        assert!((max_rel_err(&[0.0, 110.0], &[1e-12, 100.0], 1.0) - 0.1).abs() < 1e-12);
        // A NaN output never passes; a gap recorded on both sides is no difference.
        assert_eq!(max_abs_diff(&[f64::NAN, 1.0], &[1.0, 1.0]), f64::INFINITY);
        assert_eq!(max_abs_diff(&[1.0], &[f64::NAN]), f64::INFINITY);
        assert_eq!(max_abs_diff(&[f64::NAN, 2.0], &[f64::NAN, 2.5]), 0.5);
        assert_eq!(max_rel_err(&[f64::NAN], &[3.0], 1.0), f64::INFINITY);
    }
}
