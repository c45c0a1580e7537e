//! Joint-angle statistics: MJAE, quantiles (NumPy's default linear rule), nIQR and bias offsets.

use super::{MetricsError, Result};

/// The normal-consistency constant: IQR / 1.349 estimates σ for Gaussian data.
pub const NIQR_DIVISOR: f64 = 1.349;

fn check_finite(values: &[f64], what: &str) -> Result<()> {
    if values.is_empty() {
        return Err(MetricsError::Empty(format!("{what}: no values")));
    }
    if let Some(i) = values.iter().position(|v| !v.is_finite()) {
        return Err(MetricsError::NonFinite(format!("{what}: value {} at index {i}", values[i])));
    }
    Ok(())
}

fn sorted(values: &[f64]) -> Vec<f64> {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    v
}

/// NumPy's default `linear` interpolation on already-sorted finite data (Hyndman–Fan type 7).
fn quantile_sorted(v: &[f64], q: f64) -> f64 {
    let n = v.len();
    let h = (n as f64 - 1.0) * q;
    let lo = (h.floor() as usize).min(n - 1);
    let hi = (lo + 1).min(n - 1);
    let t = h - lo as f64;
    let (a, b) = (v[lo], v[hi]);
    // Same two-sided lerp as numpy's `_lerp`, so results agree to the last bit or two.
    if t >= 0.5 {
        b - (b - a) * (1.0 - t)
    } else {
        a + (b - a) * t
    }
}

/// Quantile `q` in [0, 1] with NumPy's default (`method="linear"`) rule.
pub fn quantile(values: &[f64], q: f64) -> Result<f64> {
    check_finite(values, "quantile")?;
    if !(0.0..=1.0).contains(&q) {
        return Err(MetricsError::Shape(format!("quantile {q} outside [0, 1]")));
    }
    Ok(quantile_sorted(&sorted(values), q))
}

/// Median (mean of the two middle values for an even count, as `numpy.median`).
pub fn median(values: &[f64]) -> Result<f64> {
    check_finite(values, "median")?;
    let v = sorted(values);
    let n = v.len();
    Ok(if n % 2 == 1 { v[n / 2] } else { (v[n / 2 - 1] + v[n / 2]) / 2.0 })
}

/// Normalised inter-quartile range: (Q75 − Q25) / 1.349, quartiles by NumPy's linear rule.
pub fn niqr(values: &[f64]) -> Result<f64> {
    check_finite(values, "nIQR")?;
    let v = sorted(values);
    Ok((quantile_sorted(&v, 0.75) - quantile_sorted(&v, 0.25)) / NIQR_DIVISOR)
}

/// Signed errors `pred − reference − offset` at already-matched instants.
pub fn signed_errors(pred: &[f64], reference: &[f64], offset: f64) -> Result<Vec<f64>> {
    if pred.len() != reference.len() {
        return Err(MetricsError::Shape(format!(
            "prediction has {} values, reference {}",
            pred.len(),
            reference.len()
        )));
    }
    let e: Vec<f64> = pred.iter().zip(reference).map(|(p, r)| p - r - offset).collect();
    check_finite(&e, "signed error")?;
    Ok(e)
}

/// Per-trial MJAE: median over matched instants of |pred − reference − offset| (degrees).
pub fn mjae(pred: &[f64], reference: &[f64], offset: f64) -> Result<f64> {
    let abs: Vec<f64> = signed_errors(pred, reference, offset)?.iter().map(|e| e.abs()).collect();
    median(&abs)
}

/// Bias offset for one (method, joint): median of the signed errors pooled over all trials.
pub fn bias_offset<'a>(trials: impl IntoIterator<Item = (&'a [f64], &'a [f64])>) -> Result<f64> {
    let mut pooled = Vec::new();
    for (p, r) in trials {
        pooled.extend(signed_errors(p, r, 0.0)?);
    }
    median(&pooled)
}

/// A cohort summary: median and nIQR of per-trial values.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CohortStat {
    /// Median of the per-trial values.
    pub median: f64,
    /// nIQR of the per-trial values.
    pub niqr: f64,
    /// Mean of the per-trial values (reported for PA-MPJPE).
    pub mean: f64,
    /// Number of trials.
    pub n: usize,
}

/// Cohort statistic of per-trial values: median, nIQR, mean and count.
pub fn cohort(per_trial: &[f64]) -> Result<CohortStat> {
    Ok(CohortStat {
        median: median(per_trial)?,
        niqr: niqr(per_trial)?,
        mean: per_trial.iter().sum::<f64>() / per_trial.len() as f64,
        n: per_trial.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_match_numpy_linear() {
        // np.quantile([1, 2, 3, 4], [0.25, 0.75]) == [1.75, 3.25]
        let v = [4.0, 1.0, 3.0, 2.0];
        assert_eq!(quantile(&v, 0.25).unwrap(), 1.75);
        assert_eq!(quantile(&v, 0.75).unwrap(), 3.25);
        assert_eq!(median(&v).unwrap(), 2.5);
        assert!((niqr(&v).unwrap() - 1.5 / 1.349).abs() < 1e-15);
        assert_eq!(quantile(&[7.0], 0.3).unwrap(), 7.0);
    }

    #[test]
    fn rejects_empty_and_nan() {
        assert!(matches!(median(&[]), Err(MetricsError::Empty(_))));
        assert!(matches!(median(&[1.0, f64::NAN]), Err(MetricsError::NonFinite(_))));
        assert!(matches!(mjae(&[1.0], &[1.0, 2.0], 0.0), Err(MetricsError::Shape(_))));
    }
}
