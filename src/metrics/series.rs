//! Time alignment: pair the instants present in both series, never interpolating or extrapolating.

use super::{MetricsError, Result};

/// Default matching tolerance (seconds). One millisecond is well under half the sample spacing
/// of the fastest reference in the paper (200 Hz → 5 ms), so no instant can match two samples,
/// yet it absorbs the rounding of time stamps printed with a few decimals in .mot files.
pub const DEFAULT_TIME_TOLERANCE: f64 = 1e-3;

fn check_increasing(t: &[f64], what: &str) -> Result<()> {
    if let Some(i) = t.iter().position(|v| !v.is_finite()) {
        return Err(MetricsError::NonFinite(format!("{what} time stamp {} at sample {i}", t[i])));
    }
    if let Some(i) = (1..t.len()).find(|&i| t[i] <= t[i - 1]) {
        return Err(MetricsError::Shape(format!(
            "{what} time stamps must increase strictly: sample {i} has t = {} after t = {}",
            t[i],
            t[i - 1]
        )));
    }
    Ok(())
}

/// Index pairs `(pred_i, ref_j)` whose time stamps agree within `tolerance` seconds, in time order.
///
/// Each prediction instant takes its nearest reference sample; a reference sample is used at most
/// once. Returns an empty list when nothing matches (the caller turns that into a named error).
pub fn match_instants(pred_t: &[f64], ref_t: &[f64], tolerance: f64) -> Result<Vec<(usize, usize)>> {
    check_increasing(pred_t, "prediction")?;
    check_increasing(ref_t, "reference")?;
    if !(tolerance.is_finite() && tolerance >= 0.0) {
        return Err(MetricsError::Shape(format!("time tolerance {tolerance} must be finite and ≥ 0")));
    }
    let mut out = Vec::new();
    let mut j = 0;
    for (i, &t) in pred_t.iter().enumerate() {
        while j < ref_t.len() && ref_t[j] < t - tolerance {
            j += 1;
        }
        // Candidates are j and j + 1 (the sorted reference brackets t); take the nearer one.
        let mut best: Option<usize> = None;
        for k in j..(j + 2).min(ref_t.len()) {
            let d = (ref_t[k] - t).abs();
            if d <= tolerance && best.is_none_or(|b| d < (ref_t[b] - t).abs()) {
                best = Some(k);
            }
        }
        if let Some(k) = best {
            out.push((i, k));
            j = k + 1;
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_subsampled_instants_only() {
        let reference: Vec<f64> = (0..121).map(|i| i as f64 / 120.0).collect();
        let pred = [0.0, 0.5 + 2e-4, 0.75, 1.0, 1.5];
        let m = match_instants(&pred, &reference, DEFAULT_TIME_TOLERANCE).unwrap();
        assert_eq!(m, vec![(0, 0), (1, 60), (2, 90), (3, 120)]);
        assert!(match_instants(&[5.0], &reference, 1e-3).unwrap().is_empty());
        assert!(match_instants(&[1.0, 0.5], &reference, 1e-3).is_err());
    }
}
