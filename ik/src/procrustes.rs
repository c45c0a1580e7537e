//! Point-set alignment: Umeyama similarity and rigid fits (the root start of a marker fit, and
//! the PA-MPJPE / rigid MPJPE of the root crate's metrics).
//!
//! The optimal rotation comes from Horn's quaternion method: the eigenvector of the largest
//! eigenvalue of a symmetric 4×4 matrix built from the cross-covariance. A unit quaternion is
//! always a proper rotation, which is exactly Umeyama's reflection guard (det R = +1), and the
//! 4×4 symmetric eigenproblem is solved robustly by cyclic Jacobi rotations in f64.

/// Why two point sets cannot be aligned (the categories of the root crate's metrics errors).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProcrustesError {
    /// The two sets differ in length, or the source points all coincide.
    #[error("shape mismatch: {0}")]
    Shape(String),
    /// Fewer than three points.
    #[error("empty input: {0}")]
    Empty(String),
    /// A NaN or infinite coordinate.
    #[error("non-finite value: {0}")]
    NonFinite(String),
}

/// Result type of the alignment.
pub type Result<T> = std::result::Result<T, ProcrustesError>;

/// A point in 3-D.
pub type Point = [f64; 3];

/// `x ↦ scale · rotation · x + translation`, mapping prediction points onto the reference.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transform {
    /// Isotropic scale (1 for a rigid fit).
    pub scale: f64,
    /// Proper rotation, row-major.
    pub rotation: [[f64; 3]; 3],
    /// Translation.
    pub translation: Point,
}

impl Transform {
    /// Apply the transform to one point.
    pub fn apply(&self, p: &Point) -> Point {
        let r = &self.rotation;
        let mut out = [0.0; 3];
        for (i, o) in out.iter_mut().enumerate() {
            *o = self.scale * (r[i][0] * p[0] + r[i][1] * p[1] + r[i][2] * p[2]) + self.translation[i];
        }
        out
    }
}

fn centroid(p: &[Point]) -> Point {
    let mut c = [0.0; 3];
    for q in p {
        for k in 0..3 {
            c[k] += q[k];
        }
    }
    c.map(|v| v / p.len() as f64)
}

/// Eigen-decomposition of a symmetric 4×4 matrix by cyclic Jacobi; returns (values, vectors as columns).
// Index loops mirror the textbook row/column rotation, which is easier to check than iterators.
#[allow(clippy::needless_range_loop)]
fn jacobi4(mut a: [[f64; 4]; 4]) -> ([f64; 4], [[f64; 4]; 4]) {
    let mut v = [[0.0; 4]; 4];
    for (i, row) in v.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    for _sweep in 0..64 {
        let off: f64 = (0..4)
            .flat_map(|i| (0..4).filter(move |&j| j != i).map(move |j| (i, j)))
            .map(|(i, j)| a[i][j] * a[i][j])
            .sum();
        let scale: f64 = (0..4).map(|i| a[i][i] * a[i][i]).sum::<f64>() + off;
        if off <= f64::EPSILON * f64::EPSILON * scale || off == 0.0 {
            break;
        }
        for p in 0..3 {
            for q in p + 1..4 {
                if a[p][q] == 0.0 {
                    continue;
                }
                // Rutishauser's stable form of the rotation angle.
                let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for k in 0..4 {
                    let (akp, akq) = (a[k][p], a[k][q]);
                    a[k][p] = c * akp - s * akq;
                    a[k][q] = s * akp + c * akq;
                }
                for k in 0..4 {
                    let (apk, aqk) = (a[p][k], a[q][k]);
                    a[p][k] = c * apk - s * aqk;
                    a[q][k] = s * apk + c * aqk;
                }
                for row in v.iter_mut() {
                    let (vkp, vkq) = (row[p], row[q]);
                    row[p] = c * vkp - s * vkq;
                    row[q] = s * vkp + c * vkq;
                }
            }
        }
    }
    ([a[0][0], a[1][1], a[2][2], a[3][3]], v)
}

fn fit(src: &[Point], dst: &[Point], with_scale: bool) -> Result<Transform> {
    if src.len() != dst.len() {
        return Err(ProcrustesError::Shape(format!(
            "alignment: {} predicted points vs {} reference points",
            src.len(),
            dst.len()
        )));
    }
    if src.len() < 3 {
        return Err(ProcrustesError::Empty(format!("alignment needs at least 3 points, got {}", src.len())));
    }
    if let Some(p) = src.iter().chain(dst).find(|p| p.iter().any(|v| !v.is_finite())) {
        return Err(ProcrustesError::NonFinite(format!("alignment point {p:?}")));
    }
    let (ca, cb) = (centroid(src), centroid(dst));
    let mut s = [[0.0; 3]; 3];
    let mut var_a = 0.0;
    for (a, b) in src.iter().zip(dst) {
        let a = [a[0] - ca[0], a[1] - ca[1], a[2] - ca[2]];
        let b = [b[0] - cb[0], b[1] - cb[1], b[2] - cb[2]];
        for i in 0..3 {
            var_a += a[i] * a[i];
            for j in 0..3 {
                s[i][j] += a[i] * b[j];
            }
        }
    }
    if var_a <= f64::MIN_POSITIVE {
        return Err(ProcrustesError::Shape("alignment: predicted points all coincide".into()));
    }
    let [[sxx, sxy, sxz], [syx, syy, syz], [szx, szy, szz]] = s;
    let n = [
        [sxx + syy + szz, syz - szy, szx - sxz, sxy - syx],
        [syz - szy, sxx - syy - szz, sxy + syx, szx + sxz],
        [szx - sxz, sxy + syx, -sxx + syy - szz, syz + szy],
        [sxy - syx, szx + sxz, syz + szy, -sxx - syy + szz],
    ];
    let (vals, vecs) = jacobi4(n);
    let best = (0..4).fold(0, |b, i| if vals[i] > vals[b] { i } else { b });
    let q = [vecs[0][best], vecs[1][best], vecs[2][best], vecs[3][best]];
    let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    let [w, x, y, z] = q.map(|v| v / norm);
    let rotation = [
        [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)],
        [2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)],
        [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)],
    ];
    // Given R, the least-squares scale is Σ b·(R a) / Σ |a|², i.e. Umeyama's tr(DS)/σ².
    let scale = if with_scale {
        let mut num = 0.0;
        for i in 0..3 {
            for j in 0..3 {
                num += rotation[i][j] * s[j][i];
            }
        }
        num / var_a
    } else {
        1.0
    };
    let mut translation = [0.0; 3];
    for i in 0..3 {
        let ra = rotation[i][0] * ca[0] + rotation[i][1] * ca[1] + rotation[i][2] * ca[2];
        translation[i] = cb[i] - scale * ra;
    }
    Ok(Transform { scale, rotation, translation })
}

/// Umeyama similarity fit (scale, proper rotation, translation) mapping `pred` onto `reference`.
pub fn fit_similarity(pred: &[Point], reference: &[Point]) -> Result<Transform> {
    fit(pred, reference, true)
}

/// Rigid fit (proper rotation and translation, no scale) mapping `pred` onto `reference`.
pub fn fit_rigid(pred: &[Point], reference: &[Point]) -> Result<Transform> {
    fit(pred, reference, false)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    #[allow(clippy::needless_range_loop)]
    fn recovers_known_similarity() {
        let src: Vec<Point> = vec![[0.0, 0.0, 0.0], [1.0, 0.2, 0.0], [0.3, 1.0, 0.1], [0.1, 0.4, 1.0], [0.7, 0.7, 0.7]];
        let (c, s) = (0.6f64.cos(), 0.6f64.sin());
        let r = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]];
        let truth = Transform { scale: 1.7, rotation: r, translation: [0.5, -2.0, 3.0] };
        let dst: Vec<Point> = src.iter().map(|p| truth.apply(p)).collect();
        let t = fit_similarity(&src, &dst).unwrap();
        assert!((t.scale - 1.7).abs() < 1e-12);
        for i in 0..3 {
            for j in 0..3 {
                assert!((t.rotation[i][j] - r[i][j]).abs() < 1e-12);
            }
        }
        // A rigid fit cannot absorb the scale: same rotation, unit scale.
        let rigid = fit_rigid(&src, &dst).unwrap();
        assert_eq!(rigid.scale, 1.0);
        for i in 0..3 {
            for j in 0..3 {
                assert!((rigid.rotation[i][j] - r[i][j]).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn reflection_is_not_fitted() {
        let src: Vec<Point> = vec![[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 1.0, 1.0]];
        let dst: Vec<Point> = src.iter().map(|p| [-p[0], p[1], p[2]]).collect();
        let t = fit_similarity(&src, &dst).unwrap();
        let r = t.rotation;
        let det = r[0][0] * (r[1][1] * r[2][2] - r[1][2] * r[2][1]) - r[0][1] * (r[1][0] * r[2][2] - r[1][2] * r[2][0])
            + r[0][2] * (r[1][0] * r[2][1] - r[1][1] * r[2][0]);
        assert!((det - 1.0).abs() < 1e-12);
    }
}
