//! Shared-subject mode (the paper's EM E-step / video mode): one set of scale deltas and marker
//! offsets for T frames of a subject, each frame with its own pose. The M-step below fits the
//! shared parameters with every frame's pose held fixed; [`fit_subject`] alternates it with
//! per-frame pose solves.

use super::cpu::{cholesky_solve, IkModel, LmError};
use super::{Config, Solution, Stage, State, Targets};
use crate::fk::{self, Params};

/// Shared scale deltas and offsets fitted to several frames with fixed poses.
#[derive(Debug, Clone, PartialEq)]
pub struct Shared {
    /// Scale-group deltas.
    pub delta: Vec<f64>,
    /// Marker offsets (nsite × 3).
    pub offsets: Vec<f64>,
    /// Final objective of the M-step (markers over all frames + priors).
    pub cost: f64,
}

fn used(t: &Targets) -> Vec<usize> {
    (0..t.weights.len())
        .filter(|&k| t.weights[k] > 0.0 && t.weights[k].is_finite() && t.positions[k].iter().all(|v| v.is_finite()))
        .collect()
}

fn cost(
    ik: &IkModel,
    cfg: &Config,
    frames: &[(&[f64], &Targets)],
    delta: &[f64],
    offsets: &[f64],
    w_site: &[f64],
) -> f64 {
    let m = &ik.model;
    let Ok(scales) = ik.scale.body_scales(delta) else { return f64::INFINITY };
    let mut c = cfg.w_scale * delta.iter().map(|d| d * d).sum::<f64>()
        + offsets.chunks(3).zip(w_site).map(|(o, w)| w * o.iter().map(|v| v * v).sum::<f64>()).sum::<f64>();
    for (q, t) in frames {
        let Ok(out) = fk::forward(m, q, &Params { scales: Some(&scales), offsets: Some(offsets) }) else {
            return f64::INFINITY;
        };
        for k in used(t) {
            let x = out.site_xpos[ik.marker_sites[k]];
            let p = t.positions[k];
            c += t.weights[k] * ((x[0] - p[0]).powi(2) + (x[1] - p[1]).powi(2) + (x[2] - p[2]).powi(2));
        }
    }
    c
}

/// M-step: LM over the shared deltas and offsets with each frame's qpos fixed.
pub fn fit_shared(
    ik: &IkModel,
    cfg: &Config,
    frames: &[(&[f64], &Targets)],
    start: &Shared,
    iterations: usize,
) -> Result<Shared, LmError> {
    fit_shared_weighted(ik, cfg, frames, start, iterations, None)
}

/// [`fit_shared`] with a per-marker offset prior: `offset_weights[k]` (on o², metres) for
/// marker `k` instead of `cfg.w_offset` (a static-trial placement trusts markers on bony
/// landmarks more, [`crate::fit::placement`]); `None` = `cfg.w_offset` for all.
pub fn fit_shared_weighted(
    ik: &IkModel,
    cfg: &Config,
    frames: &[(&[f64], &Targets)],
    start: &Shared,
    iterations: usize,
    offset_weights: Option<&[f64]>,
) -> Result<Shared, LmError> {
    let m = &ik.model;
    let (ng, ns, nb) = (ik.scale.ngroups(), m.sites.len(), m.bodies.len());
    let mut w_site = vec![cfg.w_offset; ns];
    if let Some(w) = offset_weights {
        if w.len() != ik.nmarkers() {
            return Err(LmError::Length { what: "offset weights", expected: ik.nmarkers(), got: w.len() });
        }
        for (k, &s) in ik.marker_sites.iter().enumerate() {
            if !w[k].is_finite() || w[k] < 0.0 {
                return Err(LmError::NotFinite { what: "offset weights", index: k });
            }
            w_site[s] = w[k];
        }
    }
    for (q, t) in frames {
        if q.len() != m.nq {
            return Err(LmError::Length { what: "qpos", expected: m.nq, got: q.len() });
        }
        if t.positions.len() != ik.nmarkers() || t.weights.len() != ik.nmarkers() {
            return Err(LmError::Length {
                what: "targets",
                expected: ik.nmarkers(),
                got: t.positions.len().min(t.weights.len()),
            });
        }
    }
    let mut delta = start.delta.clone();
    let mut offsets = start.offsets.clone();
    let mut c = cost(ik, cfg, frames, &delta, &offsets, &w_site);
    let mut lambda = cfg.damping;
    for _ in 0..iterations {
        let scales = ik.scale.body_scales(&delta).map_err(|_| LmError::NotFinite { what: "delta", index: 0 })?;
        let mut h = vec![0.0; ng * ng];
        let mut g = vec![0.0; ng];
        // Offset blocks per site: A = Jδᵀ Jo (ng × 3), go, d (scalar: Σ w + w_offset).
        let mut a_blk = vec![[0.0f64; 3]; ns * ng];
        let mut go = vec![[0.0f64; 3]; ns];
        let mut dsum = vec![0.0f64; ns];
        let mut touched = vec![false; ns];
        for (q, t) in frames {
            let out = fk::forward(m, q, &Params { scales: Some(&scales), offsets: Some(&offsets) })
                .map_err(|_| LmError::NotFinite { what: "qpos", index: 0 })?;
            for k in used(t) {
                let site = ik.marker_sites[k];
                let w = t.weights[k];
                let x = out.site_xpos[site];
                let p = t.positions[k];
                let r = [x[0] - p[0], x[1] - p[1], x[2] - p[2]];
                let (js, rot) = fk::site_param_jacobian(m, &out, site);
                let mut cols = vec![[0.0; 3]; ng];
                for b in 0..nb {
                    let raw = 1.0 + ik.scale.groups_of(b).iter().map(|&q| delta[q]).sum::<f64>();
                    if raw <= crate::scale::MIN_SCALE || raw >= crate::scale::MAX_SCALE {
                        continue;
                    }
                    for &gi in ik.scale.groups_of(b) {
                        for rr in 0..3 {
                            cols[gi][rr] += js[rr * nb + b];
                        }
                    }
                }
                for a in 0..ng {
                    g[a] += w * (cols[a][0] * r[0] + cols[a][1] * r[1] + cols[a][2] * r[2]);
                    for b in 0..ng {
                        h[a * ng + b] +=
                            w * (cols[a][0] * cols[b][0] + cols[a][1] * cols[b][1] + cols[a][2] * cols[b][2]);
                    }
                    for j in 0..3 {
                        a_blk[site * ng + a][j] +=
                            w * (cols[a][0] * rot[j] + cols[a][1] * rot[3 + j] + cols[a][2] * rot[6 + j]);
                    }
                }
                for j in 0..3 {
                    go[site][j] += w * (r[0] * rot[j] + r[1] * rot[3 + j] + r[2] * rot[6 + j]);
                }
                dsum[site] += w;
                touched[site] = true;
            }
        }
        for a in 0..ng {
            h[a * ng + a] += cfg.w_scale;
            g[a] += cfg.w_scale * delta[a];
        }
        let mut s = h.clone();
        for a in 0..ng {
            s[a * ng + a] += lambda * h[a * ng + a].max(1e-9);
        }
        let mut rhs: Vec<f64> = g.iter().map(|v| -v).collect();
        let mut dd = vec![0.0; ns];
        for site in (0..ns).filter(|&i| touched[i]) {
            for j in 0..3 {
                go[site][j] += w_site[site] * offsets[3 * site + j];
            }
            dd[site] = (dsum[site] + w_site[site]) * (1.0 + lambda);
            for a in 0..ng {
                let ga = a_blk[site * ng + a];
                rhs[a] += (ga[0] * go[site][0] + ga[1] * go[site][1] + ga[2] * go[site][2]) / dd[site];
                for b in 0..ng {
                    let gb = a_blk[site * ng + b];
                    s[a * ng + b] -= (ga[0] * gb[0] + ga[1] * gb[1] + ga[2] * gb[2]) / dd[site];
                }
            }
        }
        let Some(dp) = cholesky_solve(&s, &rhs, ng) else {
            lambda *= 10.0;
            continue;
        };
        let mut nd = delta.clone();
        for a in 0..ng {
            nd[a] += dp[a];
        }
        let mut no = offsets.clone();
        for site in (0..ns).filter(|&i| touched[i]) {
            for j in 0..3 {
                let atdp: f64 = (0..ng).map(|a| a_blk[site * ng + a][j] * dp[a]).sum();
                no[3 * site + j] -= (go[site][j] + atdp) / dd[site];
            }
        }
        let nc = cost(ik, cfg, frames, &nd, &no, &w_site);
        if nc < c {
            let rel = (c - nc) / c.max(1e-300);
            delta = nd;
            offsets = no;
            c = nc;
            lambda = (lambda * 0.3).max(1e-9);
            if rel < cfg.tolerance {
                break;
            }
        } else {
            lambda *= 10.0;
            if lambda > 1e12 {
                break;
            }
        }
    }
    Ok(Shared { delta, offsets, cost: c })
}

/// Pose-only version of a schedule: the same iterations, scale and offsets frozen.
pub fn pose_only(cfg: &Config) -> Config {
    Config { stages: cfg.stages.iter().map(|s| Stage { scale: false, offsets: false, ..*s }).collect(), ..cfg.clone() }
}

/// Fit one subject: alternate per-frame pose solves (scale and offsets frozen) with the shared
/// M-step `rounds` times (then a last pose pass), over `frames` (starting states per frame, e.g.
/// root-initialised), with the f64 CPU solver. Returns the shared parameters and the per-frame
/// solutions of the last round.
pub fn fit_subject(
    ik: &IkModel,
    cfg: &Config,
    frames: &[(State, &Targets)],
    rounds: usize,
) -> Result<(Shared, Vec<Solution>), LmError> {
    let fut = fit_subject_batched(ik, cfg, frames, rounds, async |c: &Config, p: &[(Targets, State)]| {
        p.iter().map(|(t, s)| super::solve(ik, c, t, s)).collect::<Result<Vec<_>, LmError>>()
    });
    super::run_ready(fut)
}

/// [`fit_subject`] with each round's pose solves (the E-step: independent frames) handed to
/// `solve` as one batch, e.g. the batched GPU solver; the M-step stays on the f64 CPU path.
pub async fn fit_subject_batched<E: From<LmError>>(
    ik: &IkModel,
    cfg: &Config,
    frames: &[(State, &Targets)],
    rounds: usize,
    mut solve: impl AsyncFnMut(&Config, &[(Targets, State)]) -> Result<Vec<Solution>, E>,
) -> Result<(Shared, Vec<Solution>), E> {
    let ns = ik.model.sites.len();
    let mut shared = Shared { delta: vec![0.0; ik.scale.ngroups()], offsets: vec![0.0; 3 * ns], cost: f64::INFINITY };
    let mut starts: Vec<State> = frames.iter().map(|(s, _)| s.clone()).collect();
    let mut sols = Vec::new();
    let cold = pose_only(cfg);
    let warm = pose_only(&Config::warm());
    // E, M, E, M, …, E: the returned poses are solved against the final shared parameters.
    for round in 0..=rounds {
        let batch: Vec<(Targets, State)> = starts
            .iter()
            .zip(frames)
            .map(|(s, (_, t))| {
                (Targets::clone(t), State { delta: shared.delta.clone(), offsets: shared.offsets.clone(), ..s.clone() })
            })
            .collect();
        sols = solve(if round == 0 { &cold } else { &warm }, &batch).await?;
        if sols.len() != batch.len() {
            return Err(LmError::Length { what: "E-step solutions", expected: batch.len(), got: sols.len() }.into());
        }
        for (start, sol) in starts.iter_mut().zip(&sols) {
            *start = sol.state.clone();
        }
        if round == rounds {
            break;
        }
        let fixed: Vec<(&[f64], &Targets)> =
            starts.iter().zip(frames).map(|(s, (_, t))| (s.qpos.as_slice(), *t)).collect();
        shared = fit_shared(ik, cfg, &fixed, &shared, 50)?;
    }
    Ok((shared, sols))
}
