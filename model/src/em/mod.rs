//! EM refinement of the marker map Π_M (docs/em.md): the per-marker template site offsets and
//! confidence weights w_k, fitted to cached targets without labels.
//!
//! - **E-step**: per subject, the shared-subject LM ([`b3d_ik::lm::shared::fit_subject_batched`]:
//!   one scale set and marker offsets per subject, one pose per frame) on B3D-99 with the current
//!   template shifts applied to its sites and the current weights on its markers; the pose
//!   solves go to any [`FrameSolver`] (the batched GPU solver or the f64 CPU one).
//! - **M-step**: every frame's residual of marker k, taken into the marker's body frame, plus the
//!   subject's own offset of that marker, divided by the body's scale, is one sample of where
//!   the target sits relative to the template site. The template moves by the Huber mean of
//!   the samples pooled across subjects; w_k follows from how consistent they are (see
//!   [`update_weights`]).
//!
//! Everything works from in-memory targets ([`Subject`]), so the step is testable without
//! SAM-3D-Body weights; `b3d-wgpu em` feeds it the shards of `b3d-wgpu cache`.

use b3d_ik::fit::{root, FitError, FrameSolver};
use b3d_ik::fk::{self, Params};
use b3d_ik::lm::{shared, Config, IkModel, LmError, State, Targets};

use crate::marker_map::{MapError, MarkerMap};
use crate::shards::{Shard, MARKERS};

/// Why an EM run failed.
#[derive(Debug, thiserror::Error)]
pub enum EmError {
    /// The E-step's solver failed.
    #[error(transparent)]
    Fit(#[from] FitError),
    /// The marker map is unusable for B3D-99.
    #[error(transparent)]
    Map(#[from] MapError),
    /// There is nothing to fit (no subject, or no frame with usable targets).
    #[error("no data for EM: {0}")]
    NoData(String),
}

impl From<LmError> for EmError {
    fn from(e: LmError) -> Self {
        EmError::Fit(FitError::from(e))
    }
}

/// The frames of one subject (in the body model's marker order; weights from the shards).
#[derive(Debug, Clone, PartialEq)]
pub struct Subject {
    /// The subject id of the shards.
    pub id: i64,
    /// One target set per frame; the weights are the shards' `target_weight`.
    pub frames: Vec<Targets>,
}

/// Groups the rows of a shard by subject id (ascending), keeping row order within a subject.
pub fn subjects_from_shard(s: &Shard) -> Vec<Subject> {
    let mut ids: Vec<i64> = s.subject.clone();
    ids.sort_unstable();
    ids.dedup();
    ids.into_iter()
        .map(|id| {
            let frames = (0..s.n)
                .filter(|&r| s.subject[r] == id)
                .map(|r| Targets {
                    positions: s.row_targets(r),
                    weights: s.target_weight[r * MARKERS..(r + 1) * MARKERS].iter().map(|&w| w as f64).collect(),
                })
                .collect();
            Subject { id, frames }
        })
        .collect()
}

/// Settings of [`refine`]; [`EmOptions::default`] is what `b3d-wgpu em` runs.
#[derive(Debug, Clone, PartialEq)]
pub struct EmOptions {
    /// EM rounds (E-step + M-step each); one more E-step measures the result.
    pub rounds: usize,
    /// Alternations of pose solves and the shared scale/offset fit inside each subject's E-step.
    pub subject_rounds: usize,
    /// The cold LM schedule of the E-step's first pose solve.
    pub lm: Config,
    /// Huber threshold of the robust mean, as a multiple of the samples' median distance from
    /// their median.
    pub huber: f64,
    /// The range raw weights are clamped to before normalising (see [`update_weights`]).
    pub weight_range: (f64, f64),
    /// At most this many frames per subject, evenly spaced (0 = all).
    pub max_frames: usize,
    /// Fewer samples than this leave a marker's template and weight as they were.
    pub min_samples: usize,
}

impl Default for EmOptions {
    fn default() -> Self {
        EmOptions {
            rounds: 3,
            subject_rounds: 1,
            lm: Config::cold(),
            huber: 1.5,
            weight_range: (0.05, 4.0),
            max_frames: 0,
            min_samples: 3,
        }
    }
}

/// Per-marker figures of one E-step.
#[derive(Debug, Clone, PartialEq)]
pub struct MarkerStats {
    /// Median distance between fitted site and target over all frames (metres; NaN: no sample).
    pub median_residual_m: Vec<f64>,
    /// The weights w_k the E-step ran with.
    pub weights: Vec<f64>,
    /// Frames that gave the marker a sample.
    pub samples: Vec<usize>,
}

impl MarkerStats {
    /// The median over markers of [`MarkerStats::median_residual_m`] (metres; NaN if none).
    pub fn overall_m(&self) -> f64 {
        median(&self.median_residual_m.iter().copied().filter(|v| v.is_finite()).collect::<Vec<_>>())
    }
}

/// One EM round's summary.
#[derive(Debug, Clone, PartialEq)]
pub struct RoundLog {
    /// Round number (1-based).
    pub round: usize,
    /// [`MarkerStats::overall_m`] of the round's E-step.
    pub median_residual_m: f64,
    /// Largest template move of the round's M-step (metres).
    pub max_shift_m: f64,
}

/// What [`refine`] returns.
#[derive(Debug, Clone, PartialEq)]
pub struct EmResult {
    /// The refined map: `version` + 1, new site offsets and weights.
    pub map: MarkerMap,
    /// The first E-step, with the input map.
    pub before: MarkerStats,
    /// The E-step after the last M-step, with the refined map.
    pub after: MarkerStats,
    /// One line per round.
    pub rounds: Vec<RoundLog>,
}

/// E-step output: per marker, the body-frame samples and the world distances.
struct Pooled {
    samples: Vec<Vec<[f64; 3]>>,
    dist: Vec<Vec<f64>>,
}

/// Median of `v` (NaN when empty).
pub fn median(v: &[f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let n = s.len();
    if n % 2 == 1 {
        s[n / 2]
    } else {
        0.5 * (s[n / 2 - 1] + s[n / 2])
    }
}

fn dist3(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// Huber mean of 3D points (IRLS from the component-wise median): a point farther than
/// `k` × the median distance from the median weighs `threshold / distance`, so a few wild
/// frames (a bad crop) cannot drag the template.
pub fn huber_mean(points: &[[f64; 3]], k: f64) -> [f64; 3] {
    if points.is_empty() {
        return [0.0; 3];
    }
    let mut m = [0, 1, 2].map(|c| median(&points.iter().map(|p| p[c]).collect::<Vec<_>>()));
    let scale = median(&points.iter().map(|p| dist3(p, &m)).collect::<Vec<_>>());
    let threshold = (k * scale).max(1e-12);
    for _ in 0..50 {
        let (mut acc, mut wsum) = ([0.0; 3], 0.0);
        for p in points {
            let d = dist3(p, &m);
            let w = if d <= threshold { 1.0 } else { threshold / d };
            for c in 0..3 {
                acc[c] += w * p[c];
            }
            wsum += w;
        }
        let next = acc.map(|a| a / wsum);
        let moved = dist3(&next, &m);
        m = next;
        if moved < 1e-10 {
            break;
        }
    }
    m
}

/// The weight update from residual consistency. With `v_k` the median squared distance of
/// marker k's samples from their Huber mean (its dispersion), `raw_k = median_j(v_j) / v_k`,
/// clamped to `range`, then all updated weights scaled so their mean is 1: a marker as
/// consistent as the typical one weighs about 1, one twice as spread (in distance) about ¼.
/// `None` entries (too few samples) keep `old`.
pub fn update_weights(dispersion: &[Option<f64>], old: &[f64], range: (f64, f64)) -> Vec<f64> {
    let known: Vec<f64> = dispersion.iter().flatten().copied().collect();
    let med = median(&known);
    let mut w: Vec<f64> = old.to_vec();
    let mut touched = Vec::new();
    for (k, v) in dispersion.iter().enumerate() {
        if let Some(v) = v {
            w[k] = (med / v.max(1e-18)).clamp(range.0, range.1);
            touched.push(k);
        }
    }
    let mean = touched.iter().map(|&k| w[k]).sum::<f64>() / touched.len().max(1) as f64;
    if mean > 0.0 && mean.is_finite() {
        for &k in &touched {
            w[k] /= mean;
        }
    }
    w
}

/// B3D-99 with the map's template shifts on its marker sites (body frame, before scaling), as
/// the pipeline applies them (docs/marker_map.md).
pub fn shifted_model(map: &MarkerMap) -> Result<IkModel, EmError> {
    let mut ik = IkModel::b3d99();
    let names: Vec<String> = b3d_ik::b3d99::B3d99::get().marker_names.clone();
    map.check_markers(&names)?;
    for (k, off) in map.site_offsets.iter().enumerate() {
        let site = ik.marker_sites[k];
        for (c, v) in off.iter().enumerate() {
            ik.model.sites[site].pos[c] += v;
        }
    }
    Ok(ik)
}

fn pick(n: usize, max: usize) -> Vec<usize> {
    if max == 0 || n <= max {
        (0..n).collect()
    } else {
        (0..max).map(|i| i * n / max).collect()
    }
}

fn usable(t: &Targets, k: usize) -> bool {
    t.weights[k] > 0.0 && t.weights[k].is_finite() && t.positions[k].iter().all(|v| v.is_finite())
}

/// One E-step over every subject with the template of `map`.
async fn estep(
    map: &MarkerMap,
    subjects: &[Subject],
    opts: &EmOptions,
    solver: &impl FrameSolver,
    progress: &mut impl FnMut(usize, usize),
    done: &mut usize,
    total: usize,
) -> Result<Pooled, EmError> {
    let ik = shifted_model(map)?;
    let nm = ik.nmarkers();
    let w_map = map.weights();
    let mut pooled = Pooled { samples: vec![Vec::new(); nm], dist: vec![Vec::new(); nm] };
    for s in subjects {
        // The LM sees the shard weight times the map's w_k; the samples use the shard weight.
        let kept: Vec<&Targets> = pick(s.frames.len(), opts.max_frames)
            .into_iter()
            .map(|f| &s.frames[f])
            .filter(|t| (0..nm).filter(|&k| usable(t, k) && w_map[k] > 0.0).count() >= 3)
            .collect();
        if kept.is_empty() {
            continue;
        }
        let frames: Vec<Targets> = kept
            .iter()
            .map(|t| Targets {
                positions: t.positions.clone(),
                weights: t.weights.iter().zip(&w_map).map(|(a, b)| a * b).collect(),
            })
            .collect();
        let starts: Vec<(State, &Targets)> = frames.iter().map(|t| (root::initialise(&ik, t), t)).collect();
        let (_, sols) = shared::fit_subject_batched(
            &ik,
            &opts.lm,
            &starts,
            opts.subject_rounds,
            async |c: &Config, p: &[(Targets, State)]| solver.solve(&ik, c, p).await,
        )
        .await?;
        for (sol, t) in sols.iter().zip(&kept) {
            if sol.flag.is_some() {
                continue;
            }
            let st = &sol.state;
            let scales = ik.scale.body_scales(&st.delta).map_err(|_| LmError::NotFinite { what: "delta", index: 0 })?;
            let out = fk::forward(&ik.model, &st.qpos, &Params { scales: Some(&scales), offsets: Some(&st.offsets) })
                .map_err(|_| LmError::NotFinite { what: "qpos", index: 0 })?;
            for k in 0..nm {
                if !usable(t, k) {
                    continue;
                }
                let site = ik.marker_sites[k];
                let b = ik.model.sites[site].body;
                let x = out.site_xpos[site];
                let p = t.positions[k];
                let r = [p[0] - x[0], p[1] - x[1], p[2] - x[2]];
                let m = &out.xmat[b];
                // Rᵀ r: the world residual in the body frame (xmat is row-major, x = R·local).
                let local = [0, 1, 2].map(|j| m[j] * r[0] + m[3 + j] * r[1] + m[6 + j] * r[2]);
                let o = &st.offsets[3 * site..3 * site + 3];
                let s_b = scales[b].max(1e-6);
                pooled.samples[k].push([0, 1, 2].map(|j| (local[j] + o[j]) / s_b));
                pooled.dist[k].push(dist3(&p, &x));
            }
        }
        *done += frames.len();
        progress(*done, total);
    }
    Ok(pooled)
}

fn stats(p: &Pooled, weights: &[f64]) -> MarkerStats {
    MarkerStats {
        median_residual_m: p.dist.iter().map(|d| median(d)).collect(),
        weights: weights.to_vec(),
        samples: p.dist.iter().map(Vec::len).collect(),
    }
}

/// Runs `opts.rounds` EM rounds on `subjects` from `map`, the pose solves on `solver`;
/// `progress(done, total)` counts solved subject-frames.
pub async fn refine(
    map: &MarkerMap,
    subjects: &[Subject],
    opts: &EmOptions,
    solver: &impl FrameSolver,
    mut progress: impl FnMut(usize, usize),
) -> Result<EmResult, EmError> {
    map.validate()?;
    if subjects.iter().all(|s| s.frames.is_empty()) {
        return Err(EmError::NoData(format!("{} subjects, no frames", subjects.len())));
    }
    for s in subjects {
        for (f, t) in s.frames.iter().enumerate() {
            if t.positions.len() != map.entries.len() || t.weights.len() != map.entries.len() {
                return Err(EmError::NoData(format!(
                    "subject {} frame {f}: {} targets for {} markers",
                    s.id,
                    t.positions.len(),
                    map.entries.len()
                )));
            }
        }
    }
    let per_round: usize = subjects.iter().map(|s| pick(s.frames.len(), opts.max_frames).len()).sum();
    let total = per_round * (opts.rounds + 1);
    let mut done = 0;
    let mut cur = map.clone();
    let mut before = None;
    let mut rounds = Vec::new();
    for round in 1..=opts.rounds {
        let pooled = estep(&cur, subjects, opts, solver, &mut progress, &mut done, total).await?;
        let st = stats(&pooled, &cur.weights());
        if pooled.samples.iter().all(Vec::is_empty) {
            return Err(EmError::NoData("no frame had three usable markers".into()));
        }
        let mut max_shift: f64 = 0.0;
        let mut dispersion = vec![None; cur.entries.len()];
        for (k, samples) in pooled.samples.iter().enumerate() {
            if samples.len() < opts.min_samples.max(1) {
                continue;
            }
            let m = huber_mean(samples, opts.huber);
            for (o, v) in cur.site_offsets[k].iter_mut().zip(m) {
                *o += v;
            }
            max_shift = max_shift.max(dist3(&m, &[0.0; 3]));
            let sq: Vec<f64> = samples.iter().map(|p| dist3(p, &m).powi(2)).collect();
            dispersion[k] = Some(median(&sq));
        }
        let w = update_weights(&dispersion, &cur.weights(), opts.weight_range);
        for (e, w) in cur.entries.iter_mut().zip(w) {
            e.weight = w;
        }
        rounds.push(RoundLog { round, median_residual_m: st.overall_m(), max_shift_m: max_shift });
        if before.is_none() {
            before = Some(st);
        }
    }
    let pooled = estep(&cur, subjects, opts, solver, &mut progress, &mut done, total).await?;
    let after = stats(&pooled, &cur.weights());
    let before = before.unwrap_or_else(|| after.clone());
    cur.version = map.version.saturating_add(1);
    cur.validate()?;
    Ok(EmResult { map: cur, before, after, rounds })
}

/// [`refine`] with the f64 CPU solver.
pub fn refine_cpu(
    map: &MarkerMap,
    subjects: &[Subject],
    opts: &EmOptions,
    progress: impl FnMut(usize, usize),
) -> Result<EmResult, EmError> {
    b3d_ik::lm::run_ready(refine(map, subjects, opts, &b3d_ik::fit::CpuSolver, progress))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn huber_mean_ignores_a_few_wild_points_and_median_is_the_middle() {
        let mut pts: Vec<[f64; 3]> = (0..20).map(|i| [0.01 + 1e-4 * (i % 5) as f64, -0.02, 0.0]).collect();
        pts.push([5.0, 5.0, 5.0]);
        pts.push([-4.0, 3.0, 9.0]);
        let m = huber_mean(&pts, 1.5);
        assert!((m[0] - 0.0102).abs() < 2e-3 && (m[1] + 0.02).abs() < 2e-3, "{m:?}");
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), 2.5);
        assert!(median(&[]).is_nan());
    }

    #[test]
    fn weights_fall_with_dispersion_and_average_one() {
        let d = [Some(1e-6), Some(1e-6), Some(4e-6), None, Some(1e-4)];
        let w = update_weights(&d, &[1.0, 1.0, 1.0, 0.7, 1.0], (0.05, 4.0));
        assert_eq!(w[3], 0.7);
        assert!(w[0] > w[2] && w[2] > w[4], "{w:?}");
        let mean = (w[0] + w[1] + w[2] + w[4]) / 4.0;
        assert!((mean - 1.0).abs() < 1e-12, "{w:?}");
    }
}

#[cfg(test)]
mod synthetic;
