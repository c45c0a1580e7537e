//! `b3d-wgpu cache`: photos → training shards (docs/train_data.md).

use std::path::PathBuf;

use anyhow::{bail, Context};
use b3d_wgpu::body::BodyEstimator;
use b3d_wgpu::cache::{
    cache_image, read_list, subject_ids, CropSpec, JitterDraw, JitterRanges, ShardSink, SubjectFrom,
};
use b3d_wgpu::model::marker_map::MarkerMap;

/// `--subject-from`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum SubjectArg {
    /// One subject per parent directory of the image.
    Dir,
    /// One subject per image file.
    File,
    /// No subject (−1; `em` skips such rows).
    None,
}

/// Arguments of `cache`.
#[derive(clap::Args)]
pub struct Args {
    /// Images (PNG/JPEG) or list files (`.txt`/`.list`: one image per line, optionally followed
    /// by a box `x0,y0,x1,y1`; `#` comments).
    #[arg(required = true)]
    inputs: Vec<PathBuf>,
    /// SAM-3D-Body checkpoint (.safetensors).
    #[arg(long)]
    weights: PathBuf,
    /// MHR rig (.safetensors) when the checkpoint has none.
    #[arg(long)]
    rig: Option<PathBuf>,
    /// Marker map Π_M (default: the shipped one).
    #[arg(long)]
    mapping: Option<PathBuf>,
    /// Decoder attention heads, for checkpoints whose head width is not 64.
    #[arg(long)]
    heads: Option<usize>,
    /// Output folder for the shards (created; one that already holds `.safetensors` files is
    /// refused, so shards of two runs never mix).
    #[arg(long)]
    out: PathBuf,
    /// Jittered variants per crop besides the crop itself (docs/train_data.md#jitter).
    #[arg(long, default_value_t = 0)]
    jitter: usize,
    /// Seed of the jitter draws.
    #[arg(long, default_value_t = 42)]
    seed: u64,
    /// Rows per shard.
    #[arg(long, default_value_t = 4096)]
    shard_size: usize,
    /// How rows get their subject id.
    #[arg(long, value_enum, default_value_t = SubjectArg::Dir)]
    subject_from: SubjectArg,
    /// Largest photo in pixels (width × height).
    #[arg(long, default_value_t = b3d_wgpu::image_input::DEFAULT_MAX_PIXELS)]
    max_image_pixels: u64,
}

fn is_list(p: &std::path::Path) -> bool {
    p.extension().is_some_and(|e| e == "txt" || e == "list")
}

/// Read the crops, run SAM-3D-Body per crop and variant, write shards.
pub fn run(args: &Args, adapter: Option<String>) -> anyhow::Result<()> {
    let mut crops: Vec<CropSpec> = Vec::new();
    for p in &args.inputs {
        if is_list(p) {
            crops.extend(read_list(p).map_err(anyhow::Error::msg)?);
        } else {
            crops.push(CropSpec { path: p.clone(), bbox: None });
        }
    }
    if crops.is_empty() {
        bail!("no images to cache");
    }
    let subjects = subject_ids(
        &crops,
        match args.subject_from {
            SubjectArg::Dir => SubjectFrom::Dir,
            SubjectArg::File => SubjectFrom::File,
            SubjectArg::None => SubjectFrom::None,
        },
    );
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    if let Ok(old) = b3d_wgpu::model::shards::shard_paths(&args.out) {
        bail!(
            "{} already holds {} shard file(s) ({}); give a new --out",
            args.out.display(),
            old.len(),
            old[0].display()
        );
    }
    let map = match &args.mapping {
        Some(p) => MarkerMap::load(p)?,
        None => MarkerMap::b3d99_default(),
    };
    map.check_markers(&b3d_wgpu::ik::b3d99::B3d99::get().marker_names)?;
    let gpu = b3d_wgpu::open_gpu(adapter).context("opening a GPU")?;
    let opts = b3d_wgpu::body::BodyOptions { rig: args.rig.clone(), decoder_heads: args.heads, ..Default::default() };
    let est = BodyEstimator::load(&gpu, &args.weights, &opts)
        .with_context(|| format!("loading SAM-3D-Body from {}", args.weights.display()))?;
    let sizes = est.rig_sizes();
    map.check_rig(sizes.vertices, sizes.joints, sizes.keypoints)?;
    let limits = b3d_wgpu::image_input::ImageLimits { max_pixels: args.max_image_pixels };
    let ranges = JitterRanges::default();
    let variants = args.jitter + 1;
    let mut sink = ShardSink::new(&args.out, args.shard_size, est.token_dim());
    let bar = super::progress_bar((crops.len() * variants) as u64, "crops", false);
    let mut skipped = 0usize;
    for (i, c) in crops.iter().enumerate() {
        let name = c.path.display();
        // A bad image is reported by name and skipped: one unreadable file of a folder must not
        // cost the whole cache (docs/train_data.md#bad-inputs).
        let img = match b3d_wgpu::image_input::read_rgb8(&c.path, &limits) {
            Ok(img) => img,
            Err(e) => {
                bar.suspend(|| eprintln!("skipped {name}: {e}"));
                skipped += 1;
                bar.inc(variants as u64);
                continue;
            }
        };
        let draws: Vec<JitterDraw> = (0..variants).map(|v| JitterDraw::new(&ranges, args.seed, i, v)).collect();
        let size = (img.width() as usize, img.height() as usize);
        let rows = match cache_image(&est, &map, img.as_raw(), size, c.bbox, &draws) {
            Ok(r) => r,
            Err(e) => {
                bar.suspend(|| eprintln!("skipped {name}: {e}"));
                skipped += 1;
                bar.inc(variants as u64);
                continue;
            }
        };
        for (v, r) in rows.into_iter().enumerate() {
            match r {
                Ok(r) => sink.push(&r.token, &r.pose, &r.targets, &r.weight, subjects[i])?,
                Err(e) => bar.suspend(|| eprintln!("skipped {name} variant {v}: {e}")),
            }
        }
        bar.inc(variants as u64);
    }
    sink.flush()?;
    bar.finish_and_clear();
    if sink.rows() == 0 {
        bail!("no row cached ({skipped} image(s) skipped); nothing written");
    }
    println!(
        "cached {} rows ({} crops × {} variants, {} skipped) in {} shard(s) under {}",
        sink.rows(),
        crops.len(),
        variants,
        skipped,
        sink.written().len(),
        args.out.display()
    );
    Ok(())
}
