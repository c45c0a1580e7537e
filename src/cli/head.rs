//! `b3d-wgpu head`: the biomechanical head on a batch of persons (pose tokens and MHR pose
//! parameters in, B3D-99 coordinates, scale deltas and marker offsets out), on the GPU or with
//! `--cpu` the f32 reference, for parity checks; `b3d-wgpu head init` writes a freshly
//! initialised head (docs/head.md).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Context};
use b3d_wgpu::model::biomech_head::{
    forward_cpu, GpuHead, HeadConfig, HeadWeights, MHR_POSE, NET, NMARKERS, NQ, NSCALE,
};
use b3d_wgpu::tensorio::{check_outputs_finite, write_f32, OutTensor, TensorFile};

/// Arguments of `head`.
#[derive(clap::Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct Args {
    /// `init`: write a randomly initialised head instead of running one.
    #[command(subcommand)]
    command: Option<Sub>,
    /// Head weights (.safetensors, format b3d-head; f32, f16 or bf16).
    #[arg(long)]
    weights: Option<PathBuf>,
    /// Input .safetensors: `pose_token` [N, D] and `mhr_pose` [N, 136].
    #[arg(long)]
    input: Option<PathBuf>,
    /// Output .safetensors: net [N, 109], qpos [N, 99], scale_delta [N, 14], offsets [N, 102, 3].
    #[arg(long)]
    out: Option<PathBuf>,
    /// Use the CPU reference (f32, f64 accumulation) instead of the GPU.
    #[arg(long)]
    cpu: bool,
}

/// Subcommands of `head`.
#[derive(clap::Subcommand)]
enum Sub {
    /// Write a randomly initialised head (PyTorch's default Linear initialisation, seeded).
    Init(InitArgs),
}

/// Arguments of `head init`.
#[derive(clap::Args)]
struct InitArgs {
    /// Output head file (.safetensors), written atomically.
    #[arg(long)]
    out: PathBuf,
    /// Seed of the initialisation.
    #[arg(long, default_value_t = 42)]
    seed: u64,
    /// Pose-token width D (1024 in the released SAM-3D-Body).
    #[arg(long, default_value_t = HeadConfig::RELEASED.token)]
    token: usize,
    /// Hidden width H of each MLP.
    #[arg(long, default_value_t = HeadConfig::RELEASED.hidden)]
    hidden: usize,
}

/// Run the head (or `head init`).
pub fn run(args: &Args, adapter: Option<String>) -> anyhow::Result<()> {
    if let Some(Sub::Init(a)) = &args.command {
        return init(a);
    }
    let need = |v: &Option<PathBuf>, flag: &str| {
        v.clone().with_context(|| format!("{flag} is required (or use `b3d-wgpu head init --out FILE`)"))
    };
    let (weights, input, out) =
        (need(&args.weights, "--weights")?, need(&args.input, "--input")?, need(&args.out, "--out")?);
    b3d_wgpu::ik::io::check_output_file(&out).context("--out")?;
    let w = HeadWeights::load(&weights).with_context(|| format!("loading the head {}", weights.display()))?;
    let cfg = w.config();
    let file = TensorFile::open(&input).with_context(|| format!("reading the input {}", input.display()))?;
    let tok = file.get_matrix("pose_token", cfg.token).context("the head's input")?;
    let mp = file.get_matrix("mhr_pose", MHR_POSE).context("the head's input")?;
    let n = tok.shape[0];
    if mp.shape[0] != n {
        bail!(
            "{}: pose_token has {n} rows but mhr_pose has {} (one row per person in both)",
            input.display(),
            mp.shape[0]
        );
    }
    let f32s = |v: &[f64]| v.iter().map(|&x| x as f32).collect::<Vec<f32>>();
    let (tok, mp) = (f32s(&tok.data), f32s(&mp.data));
    let t0 = Instant::now();
    let (o, device) = if args.cpu {
        (forward_cpu(&w, &tok, &mp, n).context("running the head on the CPU")?, "the CPU".to_string())
    } else {
        let gpu = b3d_wgpu::open_gpu(adapter).context("opening a GPU")?;
        let head = GpuHead::upload(&gpu, &w).context("uploading the head")?;
        (head.forward(&tok, &mp, n).context("running the head on the GPU")?, gpu.info().name.clone())
    };
    println!("head D {} H {}: {n} person(s) on {device} in {:.3} s", cfg.token, cfg.hidden, t0.elapsed().as_secs_f64());
    let tensors = vec![
        OutTensor { name: "net".into(), shape: vec![n, NET], data: o.net },
        OutTensor { name: "qpos".into(), shape: vec![n, NQ], data: o.qpos },
        OutTensor { name: "scale_delta".into(), shape: vec![n, NSCALE], data: o.scale_delta },
        OutTensor { name: "offsets".into(), shape: vec![n, NMARKERS, 3], data: o.offsets },
    ];
    check_outputs_finite(&tensors).context("the head produced non-finite outputs; nothing written")?;
    write_f32(&out, &tensors).with_context(|| format!("writing {}", out.display()))?;
    println!("wrote {} tensors to {}", tensors.len(), out.display());
    Ok(())
}

fn init(a: &InitArgs) -> anyhow::Result<()> {
    if a.token == 0 || a.hidden == 0 {
        bail!("--token and --hidden must be positive (got {} and {})", a.token, a.hidden);
    }
    b3d_wgpu::ik::io::check_output_file(&a.out).context("--out")?;
    let cfg = HeadConfig { token: a.token, hidden: a.hidden };
    HeadWeights::random(cfg, a.seed).save(&a.out).with_context(|| format!("writing {}", a.out.display()))?;
    println!("wrote a random head (D {}, H {}, seed {}) to {}", a.token, a.hidden, a.seed, a.out.display());
    Ok(())
}
