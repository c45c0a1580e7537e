//! Per-frame aligned joint-position errors: PA-MPJPE (similarity fit) and rigid MPJPE, on the
//! point-set alignment of [`b3d_ik::procrustes`] (shared with the marker fit's root start).

pub use b3d_ik::procrustes::{fit_rigid, fit_similarity, Point, ProcrustesError, Transform};

use super::{MetricsError, Result};

impl From<ProcrustesError> for MetricsError {
    fn from(e: ProcrustesError) -> Self {
        // Same categories, same messages: eval adds the trial to Shape and NonFinite errors.
        match e {
            ProcrustesError::Shape(m) => MetricsError::Shape(m),
            ProcrustesError::Empty(m) => MetricsError::Empty(m),
            ProcrustesError::NonFinite(m) => MetricsError::NonFinite(m),
        }
    }
}

fn dist(a: &Point, b: &Point) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

fn aligned_error(
    pred: &[Point],
    reference: &[Point],
    fit_set: &[usize],
    eval_set: &[usize],
    with_scale: bool,
) -> Result<f64> {
    if pred.len() != reference.len() {
        return Err(MetricsError::Shape(format!(
            "{} predicted joints vs {} reference joints",
            pred.len(),
            reference.len()
        )));
    }
    if eval_set.is_empty() {
        return Err(MetricsError::Empty("evaluation joint set".into()));
    }
    if let Some(&i) = fit_set.iter().chain(eval_set).find(|&&i| i >= pred.len()) {
        return Err(MetricsError::Shape(format!("joint index {i} out of range for {} joints", pred.len())));
    }
    let a: Vec<Point> = fit_set.iter().map(|&i| pred[i]).collect();
    let b: Vec<Point> = fit_set.iter().map(|&i| reference[i]).collect();
    let t = if with_scale { fit_similarity(&a, &b)? } else { fit_rigid(&a, &b)? };
    Ok(eval_set.iter().map(|&i| dist(&t.apply(&pred[i]), &reference[i])).sum::<f64>() / eval_set.len() as f64)
}

/// One frame's PA-MPJPE: similarity fitted on `fit_set`, mean residual over `eval_set` (input units).
pub fn pa_mpjpe_frame(pred: &[Point], reference: &[Point], fit_set: &[usize], eval_set: &[usize]) -> Result<f64> {
    aligned_error(pred, reference, fit_set, eval_set, true)
}

/// One frame's rigid MPJPE: rotation + translation fitted on `fit_set`, mean residual over `eval_set`.
pub fn rigid_mpjpe_frame(pred: &[Point], reference: &[Point], fit_set: &[usize], eval_set: &[usize]) -> Result<f64> {
    aligned_error(pred, reference, fit_set, eval_set, false)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pa_mpjpe_absorbs_a_similarity_and_rigid_mpjpe_does_not() {
        let src: Vec<Point> = vec![[0.0, 0.0, 0.0], [1.0, 0.2, 0.0], [0.3, 1.0, 0.1], [0.1, 0.4, 1.0], [0.7, 0.7, 0.7]];
        let (c, s) = (0.6f64.cos(), 0.6f64.sin());
        let truth = Transform {
            scale: 1.7,
            rotation: [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]],
            translation: [0.5, -2.0, 3.0],
        };
        let dst: Vec<Point> = src.iter().map(|p| truth.apply(p)).collect();
        let all: Vec<usize> = (0..5).collect();
        assert!(pa_mpjpe_frame(&src, &dst, &all, &all).unwrap() < 1e-12);
        // A rigid fit cannot absorb the scale, so it leaves a residual.
        assert!(rigid_mpjpe_frame(&src, &dst, &all, &all).unwrap() > 0.1);
    }

    #[test]
    fn alignment_errors_keep_their_metrics_category() {
        let p: Vec<Point> = vec![[0.0; 3]; 2];
        assert!(matches!(MetricsError::from(fit_rigid(&p, &p).unwrap_err()), MetricsError::Empty(_)));
        let q: Vec<Point> = vec![[0.0, 0.0, f64::NAN], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
        let e = rigid_mpjpe_frame(&q, &q, &[0, 1, 2], &[0]).unwrap_err();
        assert!(matches!(e, MetricsError::NonFinite(_)), "{e}");
    }
}
