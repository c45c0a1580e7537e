//! Zero-lag Butterworth low-pass filtering as gait labs use it (docs/filters.md): the digital
//! Butterworth design of SciPy's `butter(N, fc, fs=rate)` (analog prototype, pre-warped
//! bilinear transform) run forward and backward like SciPy's `filtfilt` (odd extension of
//! 3·max(len a, len b) samples at each end, steady-state initial conditions), so the result is
//! SciPy's to rounding. Missing samples are never filtered across: each run of finite samples
//! is filtered on its own.

/// Why a filter could not be designed or applied.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FilterError {
    /// Order, cutoff or rate out of range.
    #[error("Butterworth low-pass: {0}")]
    Design(String),
}

/// A digital low-pass Butterworth filter: transfer-function coefficients, `a[0] = 1`.
#[derive(Debug, Clone, PartialEq)]
pub struct Butterworth {
    /// Order N.
    pub order: usize,
    /// Numerator, N + 1 coefficients.
    pub b: Vec<f64>,
    /// Denominator, N + 1 coefficients, `a[0] = 1`.
    pub a: Vec<f64>,
}

/// Highest order offered: beyond 8 the transfer-function form loses digits at low cutoffs.
pub const MAX_ORDER: usize = 8;

#[derive(Clone, Copy, Debug, PartialEq)]
struct C(f64, f64);

impl C {
    fn mul(self, o: C) -> C {
        C(self.0 * o.0 - self.1 * o.1, self.0 * o.1 + self.1 * o.0)
    }
    fn div(self, o: C) -> C {
        let d = o.0 * o.0 + o.1 * o.1;
        C((self.0 * o.0 + self.1 * o.1) / d, (self.1 * o.0 - self.0 * o.1) / d)
    }
}

/// Coefficients of `∏ (s − r)` (highest power first), real parts.
fn poly(roots: &[C]) -> Vec<f64> {
    let mut c = vec![C(1.0, 0.0)];
    for &r in roots {
        let mut next = vec![C(0.0, 0.0); c.len() + 1];
        for (i, &ci) in c.iter().enumerate() {
            next[i] = C(next[i].0 + ci.0, next[i].1 + ci.1);
            let t = ci.mul(r);
            next[i + 1] = C(next[i + 1].0 - t.0, next[i + 1].1 - t.1);
        }
        c = next;
    }
    c.into_iter().map(|v| v.0).collect()
}

impl Butterworth {
    /// Order-`order` low-pass at `cutoff_hz` for samples at `rate_hz`.
    pub fn lowpass(order: usize, cutoff_hz: f64, rate_hz: f64) -> Result<Butterworth, FilterError> {
        if !(1..=MAX_ORDER).contains(&order) {
            return Err(FilterError::Design(format!("order {order}: expected 1 to {MAX_ORDER}")));
        }
        if !(rate_hz.is_finite() && rate_hz > 0.0) {
            return Err(FilterError::Design(format!("sample rate {rate_hz} Hz: expected a positive rate")));
        }
        let nyquist = rate_hz / 2.0;
        if !(cutoff_hz.is_finite() && cutoff_hz > 0.0 && cutoff_hz < nyquist) {
            return Err(FilterError::Design(format!(
                "cutoff {cutoff_hz} Hz: expected above 0 and below the Nyquist frequency {nyquist:.3} Hz of {rate_hz:.3} Hz samples"
            )));
        }
        let n = order as f64;
        // Analog prototype poles on the unit circle's left half, pre-warped to the cutoff
        // (SciPy works at fs = 2 with the cutoff as a fraction of Nyquist).
        let wn = cutoff_hz / nyquist;
        let warped = 4.0 * (std::f64::consts::PI * wn / 2.0).tan();
        let poles: Vec<C> = (0..order)
            .map(|k| {
                let m = -(n - 1.0) + 2.0 * k as f64;
                let ang = std::f64::consts::PI * m / (2.0 * n);
                C(-ang.cos() * warped, -ang.sin() * warped)
            })
            .collect();
        let gain = warped.powi(order as i32);
        // Bilinear transform at fs2 = 4: every analog zero at infinity lands at z = −1.
        let fs2 = C(4.0, 0.0);
        let zpoles: Vec<C> = poles.iter().map(|&p| C(fs2.0 + p.0, p.1).div(C(fs2.0 - p.0, -p.1))).collect();
        let mut denom = C(1.0, 0.0);
        for &p in &poles {
            denom = denom.mul(C(fs2.0 - p.0, -p.1));
        }
        let k = gain * C(1.0, 0.0).div(denom).0;
        let b: Vec<f64> = poly(&vec![C(-1.0, 0.0); order]).into_iter().map(|v| v * k).collect();
        let a = poly(&zpoles);
        Ok(Butterworth { order, b, a })
    }

    /// Samples of odd extension at each end (SciPy's default `padlen`).
    pub fn padlen(&self) -> usize {
        3 * self.a.len().max(self.b.len())
    }

    /// Steady-state initial conditions of the transposed direct form (SciPy's `lfilter_zi`):
    /// the state that a constant input of 1 settles in.
    fn zi(&self) -> Vec<f64> {
        let m = self.a.len() - 1;
        // (I − Cᵀ) zi = b[1..] − a[1..]·b[0], C the companion matrix of a.
        let mut mat = vec![vec![0.0; m]; m];
        let mut rhs: Vec<f64> = (0..m).map(|i| self.b[i + 1] - self.a[i + 1] * self.b[0]).collect();
        for (i, row) in mat.iter_mut().enumerate() {
            row[i] = 1.0;
            row[0] += self.a[i + 1];
            if i + 1 < m {
                row[i + 1] -= 1.0;
            }
        }
        // Gaussian elimination with partial pivoting on a system of at most 8 unknowns.
        for col in 0..m {
            let piv = (col..m).max_by(|&x, &y| mat[x][col].abs().total_cmp(&mat[y][col].abs())).unwrap_or(col);
            mat.swap(col, piv);
            rhs.swap(col, piv);
            let (top, below) = mat.split_at_mut(col + 1);
            let pivot_row = &top[col];
            for (k, row) in below.iter_mut().enumerate() {
                let f = row[col] / pivot_row[col];
                for (v, p) in row[col..].iter_mut().zip(&pivot_row[col..]) {
                    *v -= f * p;
                }
                rhs[col + 1 + k] -= f * rhs[col];
            }
        }
        let mut zi = vec![0.0; m];
        for r in (0..m).rev() {
            let s: f64 = (r + 1..m).map(|c| mat[r][c] * zi[c]).sum();
            zi[r] = (rhs[r] - s) / mat[r][r];
        }
        zi
    }

    /// One pass of the filter over `x` from state `z` (transposed direct form II).
    fn pass(&self, x: &[f64], mut z: Vec<f64>) -> Vec<f64> {
        let m = self.a.len() - 1;
        x.iter()
            .map(|&xi| {
                let y = self.b[0] * xi + z[0];
                for i in 0..m {
                    let next = if i + 1 < m { z[i + 1] } else { 0.0 };
                    z[i] = self.b[i + 1] * xi + next - self.a[i + 1] * y;
                }
                y
            })
            .collect()
    }

    /// Forward-backward filtering of one run of finite samples (zero phase, squared magnitude
    /// response). `None` when the run is not longer than [`Butterworth::padlen`] (SciPy refuses
    /// such inputs; callers keep them unfiltered).
    pub fn filtfilt(&self, x: &[f64]) -> Option<Vec<f64>> {
        let p = self.padlen();
        let n = x.len();
        if n <= p {
            return None;
        }
        let mut ext = Vec::with_capacity(n + 2 * p);
        ext.extend((1..=p).rev().map(|i| 2.0 * x[0] - x[i]));
        ext.extend_from_slice(x);
        ext.extend((1..=p).map(|i| 2.0 * x[n - 1] - x[n - 1 - i]));
        let zi = self.zi();
        let fwd = self.pass(&ext, zi.iter().map(|z| z * ext[0]).collect());
        let rev: Vec<f64> = fwd.iter().rev().copied().collect();
        let back = self.pass(&rev, zi.iter().map(|z| z * rev[0]).collect());
        Some(back.iter().rev().skip(p).take(n).copied().collect())
    }

    /// Filter a series with missing samples (non-finite): every run of finite samples on its
    /// own, so nothing is smeared across a gap. Returns the series and the number of samples in
    /// runs too short to filter (left as they are).
    pub fn filter_gappy(&self, x: &[f64]) -> (Vec<f64>, usize) {
        self.filter_bridged(x, 0)
    }

    /// [`Butterworth::filter_gappy`], except that an interior gap of at most `max_gap` missing
    /// samples is bridged by linear interpolation for the filter's sake, so the runs on both
    /// sides are filtered as one; the bridged samples stay missing in the output. Longer gaps,
    /// and gaps at either end, split the series.
    pub fn filter_bridged(&self, x: &[f64], max_gap: usize) -> (Vec<f64>, usize) {
        let n = x.len();
        let mut filled = x.to_vec();
        if max_gap > 0 {
            let mut i = 0;
            while i < n {
                if x[i].is_finite() {
                    i += 1;
                    continue;
                }
                let start = i;
                while i < n && !x[i].is_finite() {
                    i += 1;
                }
                if start > 0 && i < n && i - start <= max_gap {
                    let (a, b) = (x[start - 1], x[i]);
                    let len = (i - start + 1) as f64;
                    for (k, v) in filled[start..i].iter_mut().enumerate() {
                        *v = a + (b - a) * (k + 1) as f64 / len;
                    }
                }
            }
        }
        let mut out = filled.clone();
        let mut short = 0;
        let mut i = 0;
        while i < n {
            if !filled[i].is_finite() {
                i += 1;
                continue;
            }
            let start = i;
            while i < n && filled[i].is_finite() {
                i += 1;
            }
            match self.filtfilt(&filled[start..i]) {
                Some(y) => out[start..i].copy_from_slice(&y),
                None => short += (start..i).filter(|&k| x[k].is_finite()).count(),
            }
        }
        for (o, v) in out.iter_mut().zip(x) {
            if !v.is_finite() {
                *o = *v;
            }
        }
        (out, short)
    }
}

/// The sample rate of frames at `times` for a Butterworth design: they must be evenly spaced
/// (within 1% of the median step); `declared` (a file's rate) wins where the times agree with
/// it, since it is exact and the differences of rounded time stamps are not.
pub fn rate_of(times: &[f64], declared: Option<f64>) -> Result<f64, FilterError> {
    let n = times.len();
    if n < 2 {
        return Err(FilterError::Design(format!("{n} frame(s): nothing to filter")));
    }
    let mut steps: Vec<f64> = times.windows(2).map(|w| w[1] - w[0]).collect();
    steps.sort_by(f64::total_cmp);
    let median = steps[steps.len() / 2];
    let (lo, hi) = (steps[0], steps[steps.len() - 1]);
    if median.is_nan() || median <= 0.0 || hi - lo > 0.01 * median {
        return Err(FilterError::Design(format!(
            "the frames are not evenly spaced (steps {lo:.6}–{hi:.6} s); a Butterworth filter needs a fixed rate"
        )));
    }
    Ok(declared.filter(|r| (r * median - 1.0).abs() < 1e-6).unwrap_or(1.0 / median))
}

/// Gap length in samples for a limit in seconds at `rate_hz` (a limit below one sample: 0).
fn gap_samples(max_gap_s: f64, rate_hz: f64) -> Result<usize, FilterError> {
    if !(max_gap_s.is_finite() && max_gap_s >= 0.0) {
        return Err(FilterError::Design(format!("gap limit {max_gap_s} s: expected a finite limit ≥ 0")));
    }
    Ok((max_gap_s * rate_hz + 1e-9).floor().min(u32::MAX as f64) as usize)
}

/// What filtering a marker trajectory did.
#[derive(Debug, Clone, PartialEq)]
pub struct MarkerFilterReport {
    /// The sample rate the filter was designed for (Hz, from the frame times).
    pub rate_hz: f64,
    /// Marker coordinates left unfiltered because their run of samples between gaps was too
    /// short (at most [`Butterworth::padlen`] samples), per marker name.
    pub unfiltered: Vec<(String, usize)>,
    /// The filter's padding: runs of at most this many samples are left unfiltered.
    pub padlen: usize,
    /// Longest gap (samples) bridged for the filter.
    pub max_gap: usize,
}

/// Low-pass every marker coordinate of `traj` in place (order `order`, `cutoff_hz`), each run
/// between gaps on its own; gaps of at most `max_gap_s` seconds are bridged for the filter
/// ([`Butterworth::filter_bridged`]) and stay gaps. The frames must be evenly spaced
/// ([`rate_of`]): a Butterworth filter assumes a fixed rate.
pub fn filter_markers(
    traj: &mut crate::markers::MarkerTrajectory,
    order: usize,
    cutoff_hz: f64,
    max_gap_s: f64,
) -> Result<MarkerFilterReport, FilterError> {
    let rate_hz = rate_of(&traj.times, traj.rate)?;
    let max_gap = gap_samples(max_gap_s, rate_hz)?;
    let f = Butterworth::lowpass(order, cutoff_hz, rate_hz)?;
    let mut unfiltered = Vec::new();
    for (m, name) in traj.names.iter().enumerate() {
        let mut short = 0;
        for c in 0..3 {
            let x: Vec<f64> = traj.frames.iter().map(|fr| fr[m][c]).collect();
            let (y, s) = f.filter_bridged(&x, max_gap);
            short = short.max(s);
            for (fr, v) in traj.frames.iter_mut().zip(y) {
                fr[m][c] = v;
            }
        }
        if short > 0 {
            unfiltered.push((name.clone(), short));
        }
    }
    Ok(MarkerFilterReport { rate_hz, unfiltered, padlen: f.padlen(), max_gap })
}

/// What filtering a trajectory of joint coordinates did.
#[derive(Debug, Clone, PartialEq)]
pub struct CoordFilterReport {
    /// The sample rate the filter was designed for (Hz, from the frame times).
    pub rate_hz: f64,
    /// Frames that are gaps (a non-finite coordinate), left as they are.
    pub gaps: usize,
    /// Frames left unfiltered because their run between gaps was too short.
    pub unfiltered: usize,
    /// Joints filtered (a joint whose coordinates never change, e.g. a locked one, is not).
    pub joints: usize,
}

/// Low-pass the joint coordinates `qpos` (one vector per frame at `times`, the layout of
/// `model`) in place, zero lag, each run between gaps (frames with a non-finite coordinate) on
/// its own, gaps of at most `max_gap_s` bridged as [`filter_markers`] does. Hinges, slides and
/// the free joint's translation are filtered as they are; a rotation (ball or free) as its unit
/// quaternion: signs made continuous along each run first (q and −q are one rotation), the four
/// components filtered, the result normalised — for the small steps between frames this is the
/// filter of the rotation itself (docs/filters.md#angles).
pub fn filter_coordinates(
    model: &crate::mjcf::Model,
    times: &[f64],
    qpos: &mut [Vec<f64>],
    order: usize,
    cutoff_hz: f64,
    max_gap_s: f64,
) -> Result<CoordFilterReport, FilterError> {
    use crate::mjcf::JointType;
    let n = times.len();
    if qpos.len() != n {
        return Err(FilterError::Design(format!("{} coordinate frames for {n} frame times", qpos.len())));
    }
    if let Some((f, q)) = qpos.iter().enumerate().find(|(_, q)| q.len() != model.nq) {
        return Err(FilterError::Design(format!("frame {f} has {} coordinates, the model {}", q.len(), model.nq)));
    }
    let rate_hz = rate_of(times, None)?;
    let max_gap = gap_samples(max_gap_s, rate_hz)?;
    let f = Butterworth::lowpass(order, cutoff_hz, rate_hz)?;
    let gap: Vec<bool> = qpos.iter().map(|q| q.iter().any(|v| !v.is_finite())).collect();
    let series = |a: usize, qpos: &[Vec<f64>]| -> Vec<f64> {
        qpos.iter().zip(&gap).map(|(q, &g)| if g { f64::NAN } else { q[a] }).collect()
    };
    let mut unfiltered = 0;
    let mut joints = 0;
    let mut run = |addrs: std::ops::Range<usize>, qpos: &mut [Vec<f64>]| {
        let cols: Vec<Vec<f64>> = addrs.clone().map(|a| series(a, qpos)).collect();
        let moves = cols.iter().any(|c| {
            let mut finite = c.iter().filter(|v| v.is_finite());
            finite.next().is_some_and(|&v0| finite.any(|&v| v != v0))
        });
        if !moves {
            return;
        }
        joints += 1;
        for (a, c) in addrs.zip(cols) {
            let (y, s) = f.filter_bridged(&c, max_gap);
            unfiltered = unfiltered.max(s);
            for (q, (v, &g)) in qpos.iter_mut().zip(y.iter().zip(&gap)) {
                if !g {
                    q[a] = *v;
                }
            }
        }
    };
    for j in &model.joints {
        let a = j.qpos_adr;
        let rot = match j.kind {
            JointType::Hinge | JointType::Slide => {
                run(a..a + 1, qpos);
                None
            }
            JointType::Ball => Some(a),
            JointType::Free => {
                run(a..a + 3, qpos);
                Some(a + 3)
            }
        };
        let Some(r) = rot else { continue };
        // Sign continuity across each run and across bridged gaps (the last finite frame).
        let mut prev: Option<[f64; 4]> = None;
        for (q, &g) in qpos.iter_mut().zip(&gap) {
            if g {
                continue;
            }
            let mut v = [q[r], q[r + 1], q[r + 2], q[r + 3]];
            let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
            if norm > 0.0 {
                v.iter_mut().for_each(|x| *x /= norm);
            }
            if prev.is_some_and(|p| p.iter().zip(&v).map(|(a, b)| a * b).sum::<f64>() < 0.0) {
                v.iter_mut().for_each(|x| *x = -*x);
            }
            q[r..r + 4].copy_from_slice(&v);
            prev = Some(v);
        }
        run(r..r + 4, qpos);
        for (q, &g) in qpos.iter_mut().zip(&gap) {
            let norm = q[r..r + 4].iter().map(|x| x * x).sum::<f64>().sqrt();
            if !g && norm > 0.0 {
                q[r..r + 4].iter_mut().for_each(|x| *x /= norm);
            }
        }
    }
    Ok(CoordFilterReport { rate_hz, gaps: gap.iter().filter(|&&g| g).count(), unfiltered, joints })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_constant_passes_unchanged_and_gaps_are_not_crossed() {
        let f = Butterworth::lowpass(4, 6.0, 100.0).unwrap();
        assert!((f.b.iter().sum::<f64>() / f.a.iter().sum::<f64>() - 1.0).abs() < 1e-12, "DC gain 1");
        let y = f.filtfilt(&[2.5; 40]).unwrap();
        assert!(y.iter().all(|v| (v - 2.5).abs() < 1e-12), "{y:?}");
        // A step across a gap: each side keeps its own level.
        let mut x = vec![0.0; 30];
        x.extend([f64::NAN; 3]);
        x.extend(vec![10.0; 30]);
        // A run too short to filter, after another gap: left as it is.
        x.push(f64::NAN);
        x.extend([1.0, 4.0, 1.0, 4.0, 1.0]);
        let (y, short) = f.filter_gappy(&x);
        assert!(y[..30].iter().all(|v| v.abs() < 1e-9) && y[33..63].iter().all(|v| (v - 10.0).abs() < 1e-9));
        assert!(y[30..33].iter().all(|v| v.is_nan()) && y[63].is_nan());
        assert_eq!(short, 5);
        assert_eq!(y[64..], [1.0, 4.0, 1.0, 4.0, 1.0]);
    }

    #[test]
    fn bad_designs_say_why() {
        for (o, fc, fs, want) in [
            (0, 6.0, 100.0, "order 0"),
            (9, 6.0, 100.0, "order 9"),
            (4, 50.0, 100.0, "below the Nyquist frequency 50.000 Hz"),
            (4, 0.0, 100.0, "cutoff 0 Hz"),
            (4, 6.0, f64::NAN, "sample rate NaN"),
        ] {
            let e = Butterworth::lowpass(o, fc, fs).unwrap_err().to_string();
            assert!(e.contains(want), "{e}");
        }
        let f = Butterworth::lowpass(2, 6.0, 100.0).unwrap();
        assert_eq!(f.padlen(), 9);
        assert!(f.filtfilt(&[1.0; 9]).is_none());
        assert_eq!(f.filter_gappy(&[1.0, 2.0, f64::NAN, 3.0]).1, 3);
    }
}
