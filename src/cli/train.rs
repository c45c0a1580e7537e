//! `b3d-wgpu train`: label-free distillation of the biomechanical head on cached shards
//! (docs/train.md): the inline LM, the loss through FK, Adam; writes the trained head (the head
//! format `infer --head` reads), checkpoints, `metrics.csv` and the training-dynamics plot.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use super::LmSolverArg;
use anyhow::{bail, Context};
use b3d_wgpu::charts::{step_panels, Format};
use b3d_wgpu::ik::io::write_atomic;
use b3d_wgpu::model::biomech_head::{HeadConfig, HeadWeights};
use b3d_wgpu::model::em::shifted_model;
use b3d_wgpu::model::engine::ops::adam::AdamConfig;
use b3d_wgpu::model::marker_map::MarkerMap;
use b3d_wgpu::model::shards;
use b3d_wgpu::model::train::{IkSolver, StepLog, TrainConfig, Trainer, TERMS};

/// Arguments of `train`.
#[derive(clap::Args)]
pub struct Args {
    /// Directory of shards written by `b3d-wgpu cache` (every *.safetensors in it).
    #[arg(long)]
    data: PathBuf,
    /// Output directory: head.safetensors, checkpoint.safetensors, metrics.csv, training.png.
    #[arg(long)]
    out: PathBuf,
    /// Optimiser steps (default: the paper's 35 epochs × 4 111 steps).
    #[arg(long, default_value_t = 143_885)]
    steps: u64,
    /// Rows per step.
    #[arg(long, default_value_t = 16)]
    batch: usize,
    /// Peak learning rate (linear warm-up over 50 steps, cosine decay to 1e-3 × lr).
    #[arg(long, default_value_t = 3e-4)]
    lr: f64,
    /// Steps with the LM started cold from the neutral pose; warm from the head's prediction after.
    #[arg(long, default_value_t = 8000)]
    cold_warm_step: u64,
    /// LM iterations of the three stages when cold.
    #[arg(long, value_delimiter = ',', default_values_t = [133, 133, 134])]
    cold_iterations: Vec<usize>,
    /// LM iterations of the three stages when warm.
    #[arg(long, value_delimiter = ',', default_values_t = [100, 100, 100])]
    warm_iterations: Vec<usize>,
    /// The SPIN-off ablation: no inner solve, no pseudo-label terms.
    #[arg(long)]
    no_ik: bool,
    /// Seed of the initialisation and the data order.
    #[arg(long, default_value_t = 42)]
    seed: u64,
    /// Continue from a checkpoint written by an earlier run with the same settings.
    #[arg(long)]
    resume: Option<PathBuf>,
    /// The marker map (default: the shipped one): its weights w_k scale every row's marker
    /// weights and its template shifts move B3D-99's sites, as `em` fitted them.
    #[arg(long)]
    mapping: Option<PathBuf>,
    /// Start from this head instead of a random one.
    #[arg(long, conflicts_with = "resume")]
    init: Option<PathBuf>,
    /// Hidden width of a fresh head's MLPs.
    #[arg(long, default_value_t = HeadConfig::RELEASED.hidden)]
    hidden: usize,
    /// Write a checkpoint (and the metrics and plot) every N steps, and at the end.
    #[arg(long, default_value_t = 1000)]
    checkpoint_every: u64,
    /// Clip the global gradient norm to this.
    #[arg(long)]
    clip_norm: Option<f32>,
    /// The inline LM's solver.
    #[arg(long, value_enum, default_value_t = LmSolverArg::Gpu)]
    ik_solver: LmSolverArg,
    /// No progress bar (logs one line per checkpoint instead).
    #[arg(long)]
    quiet: bool,
}

fn three(v: &[usize], flag: &str) -> anyhow::Result<[usize; 3]> {
    match *v {
        [a, b, c] => Ok([a, b, c]),
        _ => bail!("{flag} takes three counts (root, pose + scale, full), got {v:?}"),
    }
}

const HEADER: &str = "step,lr,loss,marker,joint,root,scale,offset_sup,limit,quat_reg,scale_reg,offset_reg,head_rms_mm,ik_rms_mm,head_ik_ratio,warm,grad_norm,ik_s,head_s";

fn csv_row(l: &StepLog) -> String {
    let mut s = format!("{},{:e},{:e}", l.step, l.lr, l.loss);
    for t in l.terms {
        let _ = write!(s, ",{t:e}");
    }
    let _ = write!(
        s,
        ",{:.3},{:.3},{:.4},{},{:e},{:.4},{:.4}",
        1e3 * l.head_rms,
        1e3 * l.ik_rms,
        l.ratio(),
        u8::from(l.warm),
        l.grad_norm,
        l.ik_seconds,
        l.head_seconds
    );
    s
}

/// The rows of an earlier run's metrics.csv up to `step` (a resumed run continues the file).
fn earlier_rows(path: &Path, step: u64) -> Vec<String> {
    let Ok(text) = std::fs::read_to_string(path) else { return Vec::new() };
    text.lines()
        .skip(1)
        .filter(|l| l.split(',').next().and_then(|s| s.parse::<u64>().ok()).is_some_and(|s| s <= step))
        .map(str::to_string)
        .collect()
}

fn plot(rows: &[String], cold_warm: u64) -> anyhow::Result<Vec<u8>> {
    let col = |i: usize| -> Vec<f64> {
        rows.iter().map(|r| r.split(',').nth(i).and_then(|v| v.parse().ok()).unwrap_or(f64::NAN)).collect()
    };
    let (steps, head, ik, ratio, loss) = (col(0), col(12), col(13), col(14), col(2));
    let panels = vec![
        ("(a) marker residual", "mm", true, vec![("head", head.as_slice()), ("inline LM", ik.as_slice())]),
        ("(b) head-to-IK error ratio", "ratio", true, vec![("head / LM", ratio.as_slice())]),
        ("(c) loss", "loss", true, vec![("weighted total", loss.as_slice())]),
    ];
    Ok(step_panels(
        "Training dynamics (dashed: cold → warm LM start)",
        &steps,
        &panels,
        Some(cold_warm as f64),
        Format::Png,
    )?)
}

fn publish(out: &Path, t: &Trainer, rows: &[String], cold_warm: u64) -> anyhow::Result<()> {
    t.save_checkpoint(&out.join("checkpoint.safetensors")).context("writing the checkpoint")?;
    let mut csv = String::from(HEADER);
    csv.push('\n');
    for r in rows {
        csv.push_str(r);
        csv.push('\n');
    }
    write_atomic(&out.join("metrics.csv"), csv.as_bytes()).context("writing metrics.csv")?;
    if rows.len() >= 2 {
        write_atomic(&out.join("training.png"), &plot(rows, cold_warm)?).context("writing training.png")?;
    }
    Ok(())
}

/// Run `train`.
pub fn run(args: &Args, adapter: Option<String>) -> anyhow::Result<()> {
    let cfg = TrainConfig {
        steps: args.steps,
        batch: args.batch,
        lr: args.lr,
        cold_warm_step: args.cold_warm_step,
        cold_iterations: three(&args.cold_iterations, "--cold-iterations")?,
        warm_iterations: three(&args.warm_iterations, "--warm-iterations")?,
        no_ik: args.no_ik,
        seed: args.seed,
        adam: AdamConfig { max_norm: args.clip_norm, ..AdamConfig::default() },
        solver: match args.ik_solver {
            LmSolverArg::Gpu => IkSolver::Gpu,
            LmSolverArg::Cpu => IkSolver::Cpu,
        },
        ..TrainConfig::paper(args.steps)
    };
    let (mut data, masked) = shards::read_dir_merged(&args.data)
        .with_context(|| format!("reading the shards in {}", args.data.display()))?;
    let map = match &args.mapping {
        Some(p) => MarkerMap::load(p).with_context(|| format!("loading the marker map {}", p.display()))?,
        None => MarkerMap::b3d99_default(),
    };
    let ik = shifted_model(&map).context("the marker map")?;
    let w = map.weights();
    for row in data.target_weight.chunks_exact_mut(w.len().max(1)) {
        row.iter_mut().zip(&w).for_each(|(v, &wk)| *v *= wk as f32);
    }
    for m in masked.iter().take(20) {
        eprintln!("warning: {m}");
    }
    if masked.len() > 20 {
        eprintln!("warning: … and {} more rows masked", masked.len() - 20);
    }
    data.check(b3d_wgpu::ik::lm::cpu::IkModel::b3d99().nmarkers())
        .with_context(|| format!("the shards in {}", args.data.display()))?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let gpu = b3d_wgpu::open_gpu(adapter).context("training needs an adapter")?;
    let mut t = match (&args.resume, &args.init) {
        (Some(ck), _) => Trainer::resume_with_model(&gpu, ck, cfg.clone(), data.n, ik)?,
        (None, Some(init)) => {
            let w = HeadWeights::load(init).with_context(|| format!("loading the head {}", init.display()))?;
            Trainer::with_model(&gpu, &w, cfg.clone(), data.n, ik)?
        }
        (None, None) => {
            let head = HeadWeights::random(HeadConfig { token: data.token_width, hidden: args.hidden }, cfg.seed);
            Trainer::with_model(&gpu, &head, cfg.clone(), data.n, ik)?
        }
    };
    let start = t.step_count();
    let mut rows = earlier_rows(&args.out.join("metrics.csv"), start);
    eprintln!(
        "training on {} rows ({} masked) from {}, steps {}..{}, batch {}, {} LM",
        data.n,
        masked.len(),
        args.data.display(),
        start + 1,
        cfg.steps,
        cfg.batch,
        if cfg.no_ik { "no".to_string() } else { format!("{:?}", cfg.solver).to_lowercase() }
    );
    let bar = if args.quiet { indicatif::ProgressBar::hidden() } else { super::progress_bar(cfg.steps, "steps", true) };
    bar.set_position(start);
    while t.step_count() < cfg.steps {
        let l = t.step(&data)?;
        bar.set_message(format!(
            "loss {:.4} (marker {:.4} joint {:.4} root {:.4}) head {:.1} mm, LM {:.1} mm",
            l.loss,
            l.terms[0],
            l.terms[1],
            l.terms[2],
            1e3 * l.head_rms,
            1e3 * l.ik_rms
        ));
        bar.inc(1);
        rows.push(csv_row(&l));
        if l.step % args.checkpoint_every.max(1) == 0 || l.step == cfg.steps {
            publish(&args.out, &t, &rows, cfg.cold_warm_step)?;
            if args.quiet {
                eprintln!("step {}: loss {:.5}, head {:.1} mm", l.step, l.loss, 1e3 * l.head_rms);
            }
        }
    }
    bar.finish();
    let head = t.weights()?;
    head.save(&args.out.join("head.safetensors")).context("writing head.safetensors")?;
    publish(&args.out, &t, &rows, cfg.cold_warm_step)?;
    eprintln!(
        "wrote {}/head.safetensors ({} terms per step in metrics.csv: {})",
        args.out.display(),
        TERMS.len(),
        TERMS.join(", ")
    );
    Ok(())
}
