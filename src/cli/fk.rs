//! `b3d-wgpu fk`: forward kinematics of any MJCF model for a batch of poses, written in
//! MuJoCo's body and site order so results can be held against MuJoCo directly.

use std::collections::HashMap;
use std::path::PathBuf;

use anyhow::{bail, Context};
use b3d_wgpu::engine::{Batch, Tensor};
use b3d_wgpu::ik::b3d99::B3d99;
use b3d_wgpu::ik::fk::{self, gpu as fkg};
use b3d_wgpu::ik::mjcf::{self, Model};
use b3d_wgpu::ik::scale::ScaleMatrix;
use b3d_wgpu::tensorio::{write_f32_with_metadata, OutTensor, TensorFile};

/// Arguments of `fk`.
#[derive(clap::Args)]
pub struct Args {
    /// MJCF model file (default: the built-in B3D-99).
    model: Option<PathBuf>,
    /// Safetensors file with `qpos` [N, nq]; optional `delta` [N, groups] (B3D-99 only) and
    /// `offsets` [N, nsite, 3] (metres, site body frames).
    #[arg(long)]
    qpos: PathBuf,
    /// Output safetensors: xpos [N, nbody, 3], xquat [N, nbody, 4] (w, x, y, z),
    /// site_xpos [N, nsite, 3], and site_jacp [N, nsite, 3, nv] with --jac.
    #[arg(long)]
    out: PathBuf,
    /// Also write the site Jacobians (mj_jacSite's jacp).
    #[arg(long)]
    jac: bool,
    /// Use the f64 CPU reference instead of the GPU kernel (f32).
    #[arg(long)]
    cpu: bool,
}

struct Loaded {
    model: Model,
    scale: ScaleMatrix,
    n: usize,
    qpos: Vec<f64>,
    delta: Option<Vec<f64>>,
    offsets: Option<Vec<f64>>,
}

fn load(args: &Args) -> anyhow::Result<Loaded> {
    let (model, scale) = match &args.model {
        Some(p) => {
            let m = mjcf::from_file(p).with_context(|| format!("loading the model {}", p.display()))?;
            let s = ScaleMatrix::none(m.bodies.len());
            (m, s)
        }
        None => {
            let b = B3d99::get();
            (b.model.clone(), b.scale.clone())
        }
    };
    let file = TensorFile::open(&args.qpos)?;
    let q = file.get_matrix("qpos", model.nq)?;
    let n = q.shape[0];
    let names = file.names();
    let delta = if names.iter().any(|s| s == "delta") {
        if scale.ngroups() == 0 {
            bail!(
                "{}: `delta` given, but the model {} has no scale groups (only B3D-99 does)",
                args.qpos.display(),
                model.name.as_deref().unwrap_or("?")
            );
        }
        let d = file.get_matrix("delta", scale.ngroups())?;
        if d.shape[0] != n {
            bail!("{}: `delta` has {} rows for {n} poses", args.qpos.display(), d.shape[0]);
        }
        Some(d.data)
    } else {
        None
    };
    let offsets = if names.iter().any(|s| s == "offsets") {
        let o = file.get("offsets")?;
        if o.shape != [n, model.sites.len(), 3] {
            bail!(
                "{}: `offsets` has shape {:?}, expected [{n}, {}, 3]",
                args.qpos.display(),
                o.shape,
                model.sites.len()
            );
        }
        Some(o.data)
    } else {
        None
    };
    // One validation for both paths (the GPU path used to take NaN deltas and offsets and
    // zero quaternions that the CPU refused).
    fk::check_batch(&model, &scale, n, &q.data, delta.as_deref(), offsets.as_deref())
        .with_context(|| format!("{}: bad input", args.qpos.display()))?;
    Ok(Loaded { model, scale, n, qpos: q.data, delta, offsets })
}

fn run_cpu(l: &Loaded, jac: bool) -> anyhow::Result<Vec<Vec<f64>>> {
    let m = &l.model;
    let (nq, ns, ng) = (m.nq, m.sites.len(), l.scale.ngroups());
    let mut out = vec![Vec::new(); 4];
    for i in 0..l.n {
        let scales = match &l.delta {
            Some(d) => Some(l.scale.body_scales(&d[i * ng..(i + 1) * ng]).with_context(|| format!("pose {i}"))?),
            None => None,
        };
        let p = fk::Params {
            scales: scales.as_deref(),
            offsets: l.offsets.as_ref().map(|o| &o[i * 3 * ns..(i + 1) * 3 * ns]),
        };
        let r = fk::forward(m, &l.qpos[i * nq..(i + 1) * nq], &p).with_context(|| format!("pose {i}"))?;
        out[0].extend(r.xpos.iter().flatten());
        out[1].extend(r.xquat.iter().flatten());
        out[2].extend(r.site_xpos.iter().flatten());
        if jac {
            for s in 0..ns {
                out[3].extend(fk::jac_site(m, &r, s));
            }
        }
    }
    Ok(out)
}

fn run_gpu(l: &Loaded, jac: bool, adapter: Option<String>) -> anyhow::Result<Vec<Vec<f64>>> {
    let m = &l.model;
    let gpu = b3d_wgpu::open_gpu(adapter).context("opening a GPU (use --cpu for the CPU reference)")?;
    let gm = fkg::GpuModel::new(&gpu, m, &l.scale)?;
    let host = fkg::HostInputs::upload(&gpu, &gm, l.n, &l.qpos, l.delta.as_deref(), l.offsets.as_deref())?;
    let inp = host.inputs();
    let mut batch = Batch::new(&gpu);
    let r = fkg::forward(&mut batch, &gm, &inp)?;
    let j = if jac { Some(fkg::jacobian(&mut batch, &gm, &inp)?) } else { None };
    batch.submit();
    let back = |t: &Tensor| -> anyhow::Result<Vec<f64>> { Ok(t.read_f32()?.into_iter().map(f64::from).collect()) };
    Ok(vec![
        back(&r.xpos)?,
        back(&r.xquat)?,
        back(&r.site_xpos)?,
        match &j {
            Some(t) => back(t)?,
            None => Vec::new(),
        },
    ])
}

/// Run FK for every pose and write the output file.
pub fn run(args: &Args, adapter: Option<String>) -> anyhow::Result<()> {
    let l = load(args)?;
    let m = &l.model;
    let res = if args.cpu { run_cpu(&l, args.jac)? } else { run_gpu(&l, args.jac, adapter)? };
    let (n, nb, ns) = (l.n, m.bodies.len(), m.sites.len());
    let mut t = vec![
        OutTensor::from_f64("xpos", vec![n, nb, 3], &res[0]),
        OutTensor::from_f64("xquat", vec![n, nb, 4], &res[1]),
        OutTensor::from_f64("site_xpos", vec![n, ns, 3], &res[2]),
    ];
    if args.jac {
        t.push(OutTensor::from_f64("site_jacp", vec![n, ns, 3, m.nv], &res[3]));
    }
    b3d_wgpu::tensorio::check_outputs_finite(&t).context("FK produced non-finite output; nothing written")?;
    let names = |v: Vec<String>| serde_json::to_string(&v).unwrap_or_default();
    let mut meta = HashMap::new();
    meta.insert(
        "body_names".into(),
        names(m.bodies.iter().enumerate().map(|(i, b)| b.name.clone().unwrap_or_else(|| format!("#{i}"))).collect()),
    );
    meta.insert(
        "site_names".into(),
        names(m.sites.iter().enumerate().map(|(i, s)| s.name.clone().unwrap_or_else(|| format!("#{i}"))).collect()),
    );
    meta.insert("precision".into(), if args.cpu { "f64 CPU reference, stored as f32" } else { "f32 GPU" }.into());
    write_f32_with_metadata(&args.out, &t, Some(meta))?;
    println!(
        "{n} pose(s), {nb} bodies, {ns} sites{} -> {}",
        if args.jac { ", with Jacobians" } else { "" },
        args.out.display()
    );
    Ok(())
}
