//! The evaluation report: the paper-format per-joint table, per-trial counts, CSV and Markdown.

use std::fmt::Write as _;
use std::path::Path;

use super::angles::CohortStat;
use b3d_ik::io::OutputSet;

use super::Result;

/// One joint's cohort row.
#[derive(Debug, Clone)]
pub struct JointRow {
    /// Joint-angle name.
    pub joint: String,
    /// Pooled per-(method, joint) offset in degrees (median signed error over all trials).
    pub bias: f64,
    /// Per-trial MJAE without bias correction.
    pub raw: CohortStat,
    /// Per-trial MJAE after subtracting `bias`.
    pub corrected: CohortStat,
}

/// One trial's row: matched-instant count and its per-joint MJAE.
#[derive(Debug, Clone)]
pub struct TrialRow {
    /// Trial name.
    pub trial: String,
    /// Prediction file.
    pub pred_file: String,
    /// Reference file.
    pub ref_file: String,
    /// Samples in the prediction.
    pub pred_samples: usize,
    /// Samples in the reference.
    pub ref_samples: usize,
    /// Instants present in both series, i.e. scored.
    pub instants: usize,
    /// Raw MJAE per joint, in [`EvalReport::joints`] order (degrees).
    pub mjae_raw: Vec<f64>,
    /// Bias-corrected MJAE per joint (degrees).
    pub mjae_corrected: Vec<f64>,
    /// Mean per-frame PA-MPJPE (mm), when both sides have joint centres.
    pub pa_mpjpe: Option<f64>,
    /// Mean per-frame rigid MPJPE (mm) over all shared centres.
    pub rigid_mpjpe: Option<f64>,
    /// Frames the position metrics were computed over.
    pub centre_frames: usize,
}

/// Matched-instant series of one trial, for waveform plots.
#[derive(Debug, Clone)]
pub struct Waveform {
    /// Trial name.
    pub trial: String,
    /// Matched time stamps (prediction clock).
    pub time: Vec<f64>,
    /// Prediction per joint at the matched instants (raw, degrees).
    pub pred: Vec<Vec<f64>>,
    /// Reference per joint at the matched instants (degrees).
    pub reference: Vec<Vec<f64>>,
    /// Full reference time base (s), to draw the reference as a continuous curve.
    pub ref_time: Vec<f64>,
    /// Full reference per joint (degrees).
    pub ref_full: Vec<Vec<f64>>,
    /// The (method, joint) bias offsets, in joint order, to draw the corrected prediction.
    pub bias: Vec<f64>,
}

/// Everything `evaluate` computes.
#[derive(Debug, Clone)]
pub struct EvalReport {
    /// Method label.
    pub method: String,
    /// Time-matching tolerance used (s).
    pub tolerance: f64,
    /// Per-joint cohort rows.
    pub joints: Vec<JointRow>,
    /// Per-trial rows.
    pub trials: Vec<TrialRow>,
    /// Mean over joints of the raw cohort median MJAE (the paper's "Avg MJAE, uncorrected").
    pub avg_raw: f64,
    /// Mean over joints of the bias-corrected cohort median MJAE (the paper's "Avg MJAE").
    pub avg_corrected: f64,
    /// Cohort PA-MPJPE (mm) over trials with joint centres.
    pub pa_mpjpe: Option<CohortStat>,
    /// Cohort rigid MPJPE (mm).
    pub rigid_mpjpe: Option<CohortStat>,
    /// Centres the similarity was fitted on.
    pub centre_fit: Vec<String>,
    /// Centres PA-MPJPE was averaged over.
    pub centre_eval: Vec<String>,
    /// Matched series for plots.
    pub waveforms: Vec<Waveform>,
}

fn cell(s: &CohortStat) -> String {
    format!("{:.2} ({:.2})", s.median, s.niqr)
}

fn opt(v: Option<f64>) -> String {
    v.map_or_else(|| "—".into(), |v| format!("{v:.2}"))
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_owned()
    }
}

impl EvalReport {
    /// Rows of the summary table: (label, raw, bias-corrected, bias) as display strings.
    fn summary_rows(&self) -> Vec<[String; 4]> {
        let mut rows: Vec<[String; 4]> = self
            .joints
            .iter()
            .map(|j| [j.joint.clone(), cell(&j.raw), cell(&j.corrected), format!("{:+.2}", j.bias)])
            .collect();
        rows.push([
            "Avg MJAE (°)".into(),
            format!("{:.2}", self.avg_raw),
            format!("{:.2}", self.avg_corrected),
            String::new(),
        ]);
        if let Some(p) = &self.pa_mpjpe {
            rows.push(["PA-MPJPE (mm)".into(), cell(p), String::new(), String::new()]);
        }
        if let Some(p) = &self.rigid_mpjpe {
            rows.push(["Rigid MPJPE (mm)".into(), cell(p), String::new(), String::new()]);
        }
        rows
    }

    fn trial_rows(&self) -> Vec<[String; 6]> {
        self.trials
            .iter()
            .map(|t| {
                let mean = t.mjae_corrected.iter().sum::<f64>() / t.mjae_corrected.len().max(1) as f64;
                [
                    t.trial.clone(),
                    t.instants.to_string(),
                    format!("{}/{}", t.pred_samples, t.ref_samples),
                    format!("{mean:.2}"),
                    opt(t.pa_mpjpe),
                    opt(t.rigid_mpjpe),
                ]
            })
            .collect()
    }

    /// The console table: per-joint MJAE (nIQR) raw and bias-corrected, then per-trial counts.
    pub fn to_text(&self) -> String {
        let mut s = String::new();
        let n = self.trials.len();
        let _ = writeln!(s, "method `{}`: {n} trial(s); MJAE in degrees as median (nIQR) over trials", self.method);
        let head = ["joint", "MJAE raw", "MJAE bias-corr.", "bias (°)"];
        let rows = self.summary_rows();
        let w: Vec<usize> = (0..4)
            .map(|c| rows.iter().map(|r| r[c].chars().count()).chain([head[c].len()]).max().unwrap_or(0))
            .collect();
        let line = |s: &mut String, r: &[String]| {
            let _ = writeln!(
                s,
                "{:<a$}  {:>b$}  {:>c$}  {:>d$}",
                r[0],
                r[1],
                r[2],
                r[3],
                a = w[0],
                b = w[1],
                c = w[2],
                d = w[3]
            );
        };
        line(&mut s, &head.map(String::from));
        for r in &rows {
            line(&mut s, r);
        }
        let _ = writeln!(s);
        let head = ["trial", "instants scored", "samples pred/ref", "mean MJAE corr.", "PA-MPJPE", "rigid MPJPE"];
        let rows = self.trial_rows();
        let w: Vec<usize> = (0..6)
            .map(|c| rows.iter().map(|r| r[c].chars().count()).chain([head[c].len()]).max().unwrap_or(0))
            .collect();
        let line = |s: &mut String, r: &[String]| {
            let mut l = format!("{:<a$}", r[0], a = w[0]);
            for c in 1..6 {
                let _ = write!(l, "  {:>x$}", r[c], x = w[c]);
            }
            let _ = writeln!(s, "{}", l.trim_end());
        };
        line(&mut s, &head.map(String::from));
        for r in &rows {
            line(&mut s, r);
        }
        s
    }

    /// Markdown version of both tables, as in the paper's Appendix A.1.
    pub fn to_markdown(&self) -> String {
        let mut s = format!(
            "# Evaluation: `{}`\n\n{} trial(s), scored at instants present in both series (±{} s). \
             Joint-angle cells are MJAE (deg) as median (nIQR) over trials; nIQR = IQR / 1.349.\n\n",
            self.method,
            self.trials.len(),
            self.tolerance
        );
        s.push_str("| Metric | raw | bias-corrected | bias (°) |\n|---|---|---|---|\n");
        for r in self.summary_rows() {
            let _ = writeln!(s, "| {} | {} | {} | {} |", r[0], r[1], r[2], r[3]);
        }
        if !self.centre_eval.is_empty() {
            let _ = writeln!(
                s,
                "\nPA-MPJPE: similarity fitted per frame on {} centre(s), residual averaged over {} ({}).",
                self.centre_fit.len(),
                self.centre_eval.len(),
                self.centre_eval.join(", ")
            );
        }
        s.push_str("\n| Trial | instants scored | samples pred/ref | mean MJAE corr. (°) | PA-MPJPE (mm) | Rigid MPJPE (mm) |\n|---|---|---|---|---|---|\n");
        for r in self.trial_rows() {
            let _ = writeln!(s, "| {} |", r.join(" | "));
        }
        s
    }

    /// `joints.csv`: one row per joint with full-precision cohort numbers.
    pub fn joints_csv(&self) -> String {
        let mut s = String::from("method,joint,trials,bias_deg,mjae_raw_median,mjae_raw_niqr,mjae_raw_mean,mjae_corr_median,mjae_corr_niqr,mjae_corr_mean\n");
        for j in &self.joints {
            let _ = writeln!(
                s,
                "{},{},{},{},{},{},{},{},{},{}",
                csv_field(&self.method),
                csv_field(&j.joint),
                j.raw.n,
                j.bias,
                j.raw.median,
                j.raw.niqr,
                j.raw.mean,
                j.corrected.median,
                j.corrected.niqr,
                j.corrected.mean
            );
        }
        s
    }

    /// `trials.csv`: long format, one row per (trial, joint), with the scored-instant count.
    pub fn trials_csv(&self) -> String {
        let mut s = String::from("method,trial,joint,instants,mjae_raw,mjae_corr,pa_mpjpe_mm,rigid_mpjpe_mm\n");
        for t in &self.trials {
            let pa = t.pa_mpjpe.map_or(String::new(), |v| v.to_string());
            let rigid = t.rigid_mpjpe.map_or(String::new(), |v| v.to_string());
            for (k, j) in self.joints.iter().enumerate() {
                let _ = writeln!(
                    s,
                    "{},{},{},{},{},{},{},{}",
                    csv_field(&self.method),
                    csv_field(&t.trial),
                    csv_field(&j.joint),
                    t.instants,
                    t.mjae_raw[k],
                    t.mjae_corrected[k],
                    pa,
                    rigid
                );
            }
        }
        s
    }

    /// Write `joints.csv`, `trials.csv`, `report.md` (and PNGs under `plots/`) into `dir` as one
    /// output set: a failure leaves the previous report whole (docs/robustness.md#output-sets).
    pub fn write(&self, dir: &Path, plots: bool) -> Result<()> {
        let mut set = OutputSet::begin(dir)?;
        self.stage(&mut set, plots)?;
        set.publish()?;
        Ok(())
    }

    /// Stage the report's files in `set` (see [`EvalReport::write`]).
    pub fn stage(&self, set: &mut OutputSet, plots: bool) -> Result<()> {
        set.add("joints.csv", self.joints_csv().as_bytes())?;
        set.add("trials.csv", self.trials_csv().as_bytes())?;
        set.add("report.md", self.to_markdown().as_bytes())?;
        if plots {
            super::plot::stage_plots(self, set, "plots")?;
        }
        Ok(())
    }
}
