//! `b3d-wgpu infer`: photos → B3D-99 joint angles, scales and markers per person
//! (docs/infer.md): per image a JSON, the MHR mesh and an overlay; per folder or list of frames
//! also a `.mot` and the waveform PNG of the first (or `--person`) person.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context};
use b3d_wgpu::body::{mesh_obj, ImageRequest};
use b3d_wgpu::fit::FitResult;
use b3d_wgpu::ik::b3d99::B3d99;
use b3d_wgpu::ik::io::OutputSet;
use b3d_wgpu::ik::lm::temporal::{refine, TemporalOptions, W_ACC_DEFAULT};
use b3d_wgpu::ik::lm::{shared::Shared, Solution, State, Targets};
use b3d_wgpu::markers::{MatchKind, NameMap};
use b3d_wgpu::model::sam3d::crop::{Intrinsics, RgbImage};
use b3d_wgpu::pipeline::{IkDevice, Mode, PersonOutcome, Pipeline, PipelineOptions};

/// Arguments of `infer`.
#[derive(clap::Args)]
pub struct Args {
    /// Images (PNG, JPEG), H.264 videos (.mp4, .m4v, .mov), folders of images (natural order)
    /// or `.txt` lists of image paths (one per line, relative to the list, optionally with a time
    /// in seconds); every video, folder and list is one sequence.
    #[arg(required_unless_present = "manifest", conflicts_with = "manifest")]
    inputs: Vec<PathBuf>,
    #[command(flatten)]
    cohort: super::cohort::CohortArgs,
    #[command(flatten)]
    sam: super::SamArgs,
    /// Biomechanical head weights (.safetensors, `format = b3d-head`).
    #[arg(long)]
    head: Option<PathBuf>,
    /// head (feed-forward), head+ik (warm IK from the head) or ik (cold IK on the MHR markers,
    /// no head needed); default head+ik with --head, else ik.
    #[arg(long)]
    mode: Option<Mode>,
    /// JSON object: image file name (or path as given) → list of `[x0, y0, x1, y1]` boxes.
    #[arg(long)]
    boxes: Option<PathBuf>,
    /// MHR→B3D-99 marker map (default: the built-in one, docs/marker_map.md).
    #[arg(long)]
    mapping: Option<PathBuf>,
    /// Output folder.
    #[arg(long)]
    out: PathBuf,
    /// Person (box index) whose angles go into a sequence's `.mot` and plot.
    #[arg(long, default_value_t = 0)]
    person: usize,
    /// In a sequence without boxes, do not carry the person box from the previous frame's
    /// keypoints: every frame is the whole image (and frames share backbone batches).
    #[arg(long)]
    no_track: bool,
    /// Frame rate of a sequence (the `.mot` time column).
    #[arg(long, default_value_t = 30.0)]
    fps: f64,
    /// Images per pipeline call (their crops share backbone passes, their persons one LM batch).
    #[arg(long, default_value_t = 4)]
    batch: usize,
    /// LM iterations of the three IK stages `N1,N2,N3` (default: 100,100,100 warm for head+ik,
    /// 133,133,134 cold for ik).
    #[arg(long, value_name = "N1,N2,N3")]
    iterations: Option<String>,
    /// Run the IK on the CPU (f64 reference) instead of the GPU.
    #[arg(long)]
    cpu_ik: bool,
    /// Refine each sequence's person over all its frames at once: one set of scales and marker
    /// offsets, per-frame poses, and a prior `W · Σ‖acceleration‖²` on every coordinate from
    /// the frame times (W in m²·s⁴/rad², default 5e-7; docs/infer.md#sequences). The sequence's
    /// .mot, .json and plot are the refined answer; each frame's .b3d.json stays its own.
    #[arg(long, value_name = "W", num_args = 0..=1)]
    temporal: Option<Option<f64>>,
    #[command(flatten)]
    filter: super::FilterArgs,
}

/// One image to process.
struct Frame {
    path: PathBuf,
    /// Output stem, unique within the run.
    stem: String,
    /// Time stamp from a list file or the video (seconds), if it gives one.
    time: Option<f64>,
    /// Frame index in the video `path` names, for a video frame.
    video: Option<usize>,
}

/// A folder or list of frames.
struct Sequence {
    name: String,
    frames: Vec<usize>,
}

fn is_image(p: &Path) -> bool {
    p.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| matches!(e.to_ascii_lowercase().as_str(), "png" | "jpg" | "jpeg"))
}

fn stem_of(p: &Path) -> String {
    p.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "image".into())
}

/// A list line: `path`, or `path time` (seconds, the last whitespace-separated field) when the
/// rest names an image; a path with spaces and no time stays whole.
fn list_line(l: &str) -> (&str, Option<f64>) {
    if let Some((rest, last)) = l.rsplit_once(char::is_whitespace) {
        let rest = rest.trim_end();
        if let Ok(t) = last.parse::<f64>() {
            if t.is_finite() && is_image(Path::new(rest)) {
                return (rest, Some(t));
            }
        }
    }
    (l, None)
}

/// Orders names with their digit runs compared as numbers (`f2` < `f10`).
fn natural_cmp(a: &str, b: &str) -> std::cmp::Ordering {
    let (mut x, mut y) = (a.chars().peekable(), b.chars().peekable());
    loop {
        match (x.peek().copied(), y.peek().copied()) {
            (None, None) => return a.cmp(b),
            (None, Some(_)) => return std::cmp::Ordering::Less,
            (Some(_), None) => return std::cmp::Ordering::Greater,
            (Some(c), Some(d)) if c.is_ascii_digit() && d.is_ascii_digit() => {
                let take = |it: &mut std::iter::Peekable<std::str::Chars>| {
                    let mut s = String::new();
                    while let Some(c) = it.peek().copied().filter(char::is_ascii_digit) {
                        s.push(c);
                        it.next();
                    }
                    s
                };
                let (m, n) = (take(&mut x), take(&mut y));
                let (m0, n0) = (m.trim_start_matches('0'), n.trim_start_matches('0'));
                let o = m0.len().cmp(&n0.len()).then_with(|| m0.cmp(n0));
                if o != std::cmp::Ordering::Equal {
                    return o;
                }
            }
            (Some(c), Some(d)) => {
                if c != d {
                    return c.cmp(&d);
                }
                x.next();
                y.next();
            }
        }
    }
}

/// A frame path with the time stamp its list gave it.
type Timed = (PathBuf, Option<f64>);

/// Expand folders and lists into frames, with unique output stems.
fn expand(
    inputs: &[PathBuf],
    limits: &b3d_wgpu::image_input::ImageLimits,
) -> anyhow::Result<(Vec<Frame>, Vec<Sequence>)> {
    // (frame path and time, sequence index)
    let mut paths: Vec<(Timed, Option<usize>)> = Vec::new();
    let mut seqs: Vec<Sequence> = Vec::new();
    let mut videos: Vec<(usize, Vec<f64>)> = Vec::new();
    for input in inputs {
        if b3d_wgpu::video::is_video(input) {
            // A video is a sequence of its frames, time-stamped by the file (docs/infer.md#video).
            let v = b3d_wgpu::video::VideoReader::open(input, limits)?;
            if v.is_empty() {
                bail!("{}: the video has no frames", input.display());
            }
            seqs.push(Sequence { name: stem_of(input), frames: Vec::new() });
            videos.push((paths.len(), v.times()));
            paths.extend(v.times().into_iter().map(|t| ((input.clone(), Some(t)), Some(seqs.len() - 1))));
            continue;
        }
        let listed: Option<Vec<Timed>> = if input.is_dir() {
            let mut v: Vec<PathBuf> = std::fs::read_dir(input)
                .with_context(|| format!("reading the folder {}", input.display()))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.is_file() && is_image(p))
                .collect();
            // frame2 before frame10, as a camera or ffmpeg numbers them.
            v.sort_by(|a, b| natural_cmp(&a.to_string_lossy(), &b.to_string_lossy()));
            if v.is_empty() {
                bail!("{}: the folder holds no .png, .jpg or .jpeg image", input.display());
            }
            Some(v.into_iter().map(|p| (p, None)).collect())
        } else if input.extension().is_some_and(|e| e.eq_ignore_ascii_case("txt")) {
            let text =
                std::fs::read_to_string(input).with_context(|| format!("reading the list {}", input.display()))?;
            let base = input.parent().unwrap_or(Path::new(""));
            let mut v: Vec<Timed> = Vec::new();
            for (k, l) in text.lines().enumerate().map(|(k, l)| (k + 1, l.trim())) {
                if l.is_empty() || l.starts_with('#') {
                    continue;
                }
                let (path, time) = list_line(l);
                if let (Some(t), Some((_, prev))) = (time, v.last()) {
                    if prev.is_some_and(|p| t <= p) {
                        bail!("{}:{k}: time {t} s is not after the previous frame's", input.display());
                    }
                }
                let p = if Path::new(path).is_absolute() { PathBuf::from(path) } else { base.join(path) };
                v.push((p, time));
            }
            if v.is_empty() {
                bail!("{}: the list names no image", input.display());
            }
            if v.iter().any(|(_, t)| t.is_some()) && v.iter().any(|(_, t)| t.is_none()) {
                bail!("{}: give a time on every line or on none", input.display());
            }
            Some(v)
        } else {
            None
        };
        match listed {
            Some(v) => {
                let s = seqs.len();
                seqs.push(Sequence { name: stem_of(input), frames: Vec::new() });
                paths.extend(v.into_iter().map(|p| (p, Some(s))));
            }
            None => paths.push(((input.clone(), None), None)),
        }
    }
    let mut used: HashMap<String, usize> = HashMap::new();
    let mut frames = Vec::with_capacity(paths.len());
    let video_frame = |i: usize| videos.iter().find(|(at, t)| (*at..at + t.len()).contains(&i)).map(|(at, _)| i - at);
    for (i, ((path, time), sequence)) in paths.into_iter().enumerate() {
        let video = video_frame(i);
        // A video's frames are named by the video and their number.
        let base = match video {
            Some(k) => format!("{}_{k:05}", stem_of(&path)),
            None => stem_of(&path),
        };
        let n = used.entry(base.clone()).or_insert(0);
        *n += 1;
        // Two frames with one file name (from two folders) would overwrite each other's outputs.
        let stem = if *n == 1 { base } else { format!("{base}-{n}") };
        if let Some(s) = sequence {
            seqs[s].frames.push(frames.len());
        }
        frames.push(Frame { path, stem, time, video });
    }
    for s in &mut seqs {
        let n = used.entry(s.name.clone()).or_insert(0);
        *n += 1;
        if *n > 1 {
            s.name = format!("{}-{n}", s.name);
        }
    }
    Ok((frames, seqs))
}

/// The boxes file: image name (or path as given) → boxes.
fn read_boxes(path: &Path) -> anyhow::Result<HashMap<String, Vec<[f32; 4]>>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let v: BTreeMap<String, Vec<Vec<f64>>> = serde_json::from_str(&text).with_context(|| {
        format!("{}: expected a JSON object of image name → list of [x0, y0, x1, y1] boxes", path.display())
    })?;
    let mut out = HashMap::new();
    for (name, boxes) in v {
        let mut bs = Vec::with_capacity(boxes.len());
        for (i, b) in boxes.iter().enumerate() {
            let arr: [f64; 4] = b.as_slice().try_into().map_err(|_| {
                anyhow::anyhow!(
                    "{}: `{name}` box {i} has {} numbers, expected 4 (x0, y0, x1, y1)",
                    path.display(),
                    b.len()
                )
            })?;
            if arr.iter().any(|x| !x.is_finite()) {
                bail!("{}: `{name}` box {i} has a non-finite coordinate", path.display());
            }
            bs.push(arr.map(|x| x as f32));
        }
        out.insert(name, bs);
    }
    Ok(out)
}

/// What happened to one person, for the summary.
struct Failure {
    what: String,
    why: String,
}

/// Load, process every frame, write the outputs; non-zero exit if anything failed.
pub fn run(args: &Args, adapter: Option<String>) -> anyhow::Result<()> {
    if args.cohort.manifest.is_none() {
        args.cohort.check_single()?;
    }
    let cli_boxes = args.sam.boxes()?;
    let file_boxes = args.boxes.as_deref().map(read_boxes).transpose()?.unwrap_or_default();
    let k_given = args.sam.intrinsics()?;
    if !(args.fps.is_finite() && args.fps > 0.0) {
        bail!("--fps {}: expected a positive frame rate", args.fps);
    }
    args.filter.check(false)?;
    let iterations = match &args.iterations {
        Some(s) => {
            let v: Vec<usize> = s
                .split(',')
                .map(|p| p.trim().parse::<usize>().with_context(|| format!("--iterations `{s}`: `{p}` is not a count")))
                .collect::<anyhow::Result<_>>()?;
            if v.len() != 3 {
                bail!("--iterations `{s}`: expected 3 comma-separated counts (one per stage), got {}", v.len());
            }
            Some(v)
        }
        None => None,
    };
    // The inputs are read and the folder is checked (and a dead run's leftovers recovered)
    // before the model loads.
    let single = match &args.cohort.manifest {
        None => Some(expand(&args.inputs, &args.sam.limits())?),
        Some(_) => None,
    };
    drop(OutputSet::begin(&args.out).with_context(|| format!("--out {}", args.out.display()))?);

    let gpu = b3d_wgpu::open_gpu(adapter).context("opening a GPU")?;
    let t0 = Instant::now();
    let opts = PipelineOptions {
        body: args.sam.body_options(),
        head: args.head.clone(),
        mapping: args.mapping.clone(),
        mode: args.mode,
        ik_device: if args.cpu_ik { IkDevice::Cpu } else { IkDevice::Gpu },
        ..Default::default()
    };
    let opts = match &iterations {
        Some(n) => PipelineOptions { warm: opts.warm.with_iterations(n), cold: opts.cold.with_iterations(n), ..opts },
        None => opts,
    };
    let pipe = Pipeline::load(&gpu, &args.sam.weights, &opts).with_context(|| {
        format!(
            "loading SAM-3D-Body from {}{}",
            args.sam.weights.display(),
            args.head.as_ref().map(|h| format!(" and the head from {}", h.display())).unwrap_or_default()
        )
    })?;
    println!(
        "loaded {} on {} ({:.1} s); mode {}{}",
        pipe.body().file(),
        gpu.info().name,
        t0.elapsed().as_secs_f64(),
        pipe.mode(),
        if args.mode.is_none() && args.head.is_none() { " (no --head given)" } else { "" }
    );
    if cli_boxes.is_empty() {
        println!(
            "{}: the whole image is one person box (no detector; give --bbox or --boxes)",
            if file_boxes.is_empty() && args.cohort.manifest.is_none() {
                "every image"
            } else {
                "images without boxes in a boxes file"
            }
        );
    }
    let ctx = Runner { args, pipe: &pipe, cli_boxes: &cli_boxes, k_given };
    let Some((frames, seqs)) = single else {
        // A manifest: one row at a time, each with its status record (docs/cohorts.md).
        let manifest = args.cohort.manifest.clone().unwrap_or_default();
        return super::cohort::run(&args.cohort, &manifest, &args.out, |row| {
            let (mut frames, mut seqs) = expand(std::slice::from_ref(&row.input), &args.sam.limits())?;
            let row_boxes = row.boxes.as_deref().map(read_boxes).transpose()?;
            let boxes = row_boxes.as_ref().unwrap_or(&file_boxes);
            let fps = row.fps.unwrap_or(args.fps);
            // An image row's files carry the row's name; a sequence row's frames go into a folder
            // of that name, its .mot and plot beside the folder, so shards never collide.
            let frame_out = if seqs.is_empty() {
                for f in &mut frames {
                    f.stem = row.name.clone();
                }
                args.out.clone()
            } else {
                for s in &mut seqs {
                    s.name = row.name.clone();
                }
                args.out.join(&row.name)
            };
            let job = Job { frames, seqs, frame_out, seq_out: args.out.clone(), file_boxes: boxes, fps };
            let done = ctx.process(&job)?;
            if !done.failures.is_empty() {
                let list: Vec<String> = done.failures.iter().map(|f| format!("{}: {}", f.what, f.why)).collect();
                bail!("{} failure(s): {}", list.len(), list.join("; "));
            }
            Ok(done.files)
        });
    };
    let job = Job {
        frames,
        seqs,
        frame_out: args.out.clone(),
        seq_out: args.out.clone(),
        file_boxes: &file_boxes,
        fps: args.fps,
    };
    let done = ctx.process(&job)?;
    println!(
        "{} image(s), {} person(s) processed in {:.1} s; outputs in {}",
        job.frames.len(),
        done.persons_ok,
        t0.elapsed().as_secs_f64(),
        args.out.display()
    );
    if !done.failures.is_empty() {
        let list: Vec<String> = done.failures.iter().map(|f| format!("  {}: {}", f.what, f.why)).collect();
        bail!("{} failure(s):\n{}", done.failures.len(), list.join("\n"));
    }
    Ok(())
}

/// What one run of the pipeline over a set of frames needs besides them.
struct Runner<'a> {
    args: &'a Args,
    pipe: &'a Pipeline,
    cli_boxes: &'a [[f32; 4]],
    k_given: Option<Intrinsics>,
}

/// Frames and sequences to process, and where their outputs go.
struct Job<'a> {
    frames: Vec<Frame>,
    seqs: Vec<Sequence>,
    /// Folder of the per-image outputs.
    frame_out: PathBuf,
    /// Folder of the sequences' .mot and plot.
    seq_out: PathBuf,
    file_boxes: &'a HashMap<String, Vec<[f32; 4]>>,
    fps: f64,
}

/// What a job did.
struct Done {
    failures: Vec<Failure>,
    files: Vec<PathBuf>,
    persons_ok: usize,
}

impl Runner<'_> {
    /// Run the pipeline over the job's frames in batches and write every output; failures of
    /// images and persons are collected, not returned as errors (the device failing is).
    fn process(&self, job: &Job) -> anyhow::Result<Done> {
        let (args, pipe, k_given) = (self.args, self.pipe, self.k_given);
        let frames = &job.frames;
        let bar = super::progress_bar(frames.len() as u64, "images", false);
        let mut failures: Vec<Failure> = Vec::new();
        let mut files: Vec<PathBuf> = Vec::new();
        let mut persons_ok = 0usize;
        // Per frame, the solution of the sequence person and its targets (for the .mot).
        let mut seq_rows: Vec<Option<(Solution, Targets)>> = vec![None; frames.len()];
        let limits = args.sam.limits();
        let ids: Vec<usize> = (0..frames.len()).collect();
        // A sequence frame without a box takes one from the previous frame's keypoints of the
        // sequence person: frames then go one at a time (docs/infer.md#tracking).
        let mut seq_of: Vec<Option<usize>> = vec![None; frames.len()];
        for (k, sq) in job.seqs.iter().enumerate() {
            for &i in &sq.frames {
                seq_of[i] = Some(k);
            }
        }
        let given_boxes = |f: &Frame| -> Option<Vec<[f32; 4]>> {
            let name = f.path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
            let given = f.path.display().to_string();
            job.file_boxes.get(&name).or_else(|| job.file_boxes.get(&given)).cloned()
        };
        let tracking = !args.no_track && self.cli_boxes.is_empty() && seq_of.iter().any(Option::is_some);
        let mut tracked: Vec<Option<[f32; 4]>> = vec![None; job.seqs.len()];
        let batch = if tracking { 1 } else { args.batch.max(1) };
        let mut videos: HashMap<PathBuf, Result<b3d_wgpu::video::VideoReader, String>> = HashMap::new();
        for chunk in ids.chunks(batch) {
            let mut loaded: Vec<(usize, image::RgbImage, Vec<[f32; 4]>, BoxSource)> = Vec::new();
            for &i in chunk {
                let f = &frames[i];
                match read_frame(f, &limits, &mut videos) {
                    Ok(img) => {
                        let carried = seq_of[i].and_then(|k| tracked[k]).filter(|_| tracking);
                        let (boxes, source) = match (given_boxes(f), carried) {
                            (Some(b), _) if !b.is_empty() => (b, BoxSource::Given),
                            (_, Some(b)) => (vec![b], BoxSource::Tracked),
                            _ if !self.cli_boxes.is_empty() => (self.cli_boxes.to_vec(), BoxSource::Given),
                            _ => (Vec::new(), BoxSource::WholeImage),
                        };
                        loaded.push((i, img, boxes, source));
                    }
                    Err(e) => {
                        bar.println(format!("skipped {}: {e}", f.path.display()));
                        failures.push(Failure { what: f.path.display().to_string(), why: e.to_string() });
                        bar.inc(1);
                    }
                }
            }
            if loaded.is_empty() {
                continue;
            }
            let rgbs: Vec<RgbImage> = loaded
                .iter()
                .map(|(_, img, _, _)| RgbImage::new(img.width() as usize, img.height() as usize, img.as_raw()))
                .collect::<Result<_, _>>()?;
            let requests: Vec<ImageRequest> = loaded
                .iter()
                .zip(&rgbs)
                .map(|((_, _, boxes, _), rgb)| ImageRequest { image: *rgb, boxes, intrinsics: k_given })
                .collect();
            let results = pipe.run(&requests).context("running the pipeline")?;
            for ((i, img, _, source), persons) in loaded.iter().zip(results) {
                let f = &frames[*i];
                let k = k_given.unwrap_or_else(|| Intrinsics::default_for(img.width() as usize, img.height() as usize));
                for (j, p) in persons.iter().enumerate() {
                    match p {
                        Ok(r) => {
                            persons_ok += 1;
                            for n in &r.notes {
                                bar.println(format!("{} person {j}: {n}", f.path.display()));
                            }
                        }
                        Err(e) => {
                            bar.println(format!("{} person {j}: failed: {e}", f.path.display()));
                            failures
                                .push(Failure { what: format!("{} person {j}", f.path.display()), why: e.to_string() });
                        }
                    }
                }
                // A tracked frame has one box: its person is the sequence person.
                let person = if *source == BoxSource::Tracked { 0 } else { args.person };
                if let Some(Ok(r)) = persons.get(person) {
                    let targets = Targets { positions: r.targets.clone(), weights: r.weights.clone() };
                    seq_rows[*i] = Some((r.fitted.solution.clone(), targets));
                    if let Some(k) = seq_of[*i].filter(|_| tracking) {
                        if let Some(b) = keypoint_box(&r.mhr.body.keypoints_2d, img.width(), img.height()) {
                            tracked[k] = Some(b);
                        }
                    }
                }
                let shown = ImageShown { source: *source, k: &k, k_given: k_given.is_some() };
                match write_image(args, pipe, &job.frame_out, f, img, &shown, &persons) {
                    Ok(mut written) => files.append(&mut written),
                    Err(e) => {
                        bar.println(format!("{}: outputs not written: {e:#}", f.path.display()));
                        failures.push(Failure { what: f.path.display().to_string(), why: format!("{e:#}") });
                    }
                }
                bar.inc(1);
            }
        }
        bar.finish_and_clear();
        for s in &job.seqs {
            match write_sequence(args, pipe, &job.seq_out, job.fps, s, &job.frames, &seq_rows) {
                Ok(mut written) => files.append(&mut written),
                Err(e) => failures.push(Failure { what: format!("sequence {}", s.name), why: format!("{e:#}") }),
            }
        }
        Ok(Done { failures, files, persons_ok })
    }
}

/// The pixels of one frame: an image file, or the next frame of its video (frames of a job
/// come in order). After a frame that does not decode, the rest of that video fails with it.
fn read_frame(
    f: &Frame,
    limits: &b3d_wgpu::image_input::ImageLimits,
    videos: &mut HashMap<PathBuf, Result<b3d_wgpu::video::VideoReader, String>>,
) -> anyhow::Result<image::RgbImage> {
    let Some(k) = f.video else { return Ok(b3d_wgpu::image_input::read_rgb8(&f.path, limits)?) };
    let entry = videos
        .entry(f.path.clone())
        .or_insert_with(|| b3d_wgpu::video::VideoReader::open(&f.path, limits).map_err(|e| e.to_string()));
    let reader = match entry {
        Ok(r) => r,
        Err(m) => bail!("{m}"),
    };
    let got = match reader.next_frame() {
        Ok(Some(img)) => Ok(img),
        Ok(None) => Err(format!("{}: frame {k} is past the video's end", f.path.display())),
        Err(e) => Err(format!("{e} (the video's later frames are skipped)")),
    };
    got.map_err(|m| {
        *entry = Err(m.clone());
        anyhow::anyhow!(m)
    })
}

/// Where a frame's person boxes came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum BoxSource {
    /// `--bbox` or a boxes file.
    Given,
    /// None given: the whole image.
    WholeImage,
    /// The previous frame's keypoints of the sequence person.
    Tracked,
}

impl BoxSource {
    fn label(self) -> &'static str {
        match self {
            BoxSource::Given => "given",
            BoxSource::WholeImage => "whole image (no box given)",
            BoxSource::Tracked => "tracked: the previous frame's keypoints",
        }
    }
}

/// The box of a person's finite 2-D keypoints, widened by 10% of its size on each side and
/// clipped to the image; `None` when fewer than 3 keypoints are inside or it has no area.
fn keypoint_box(kp: &[f64], width: u32, height: u32) -> Option<[f32; 4]> {
    let (w, h) = (width as f64, height as f64);
    let inside: Vec<[f64; 2]> = kp
        .chunks_exact(2)
        .map(|p| [p[0], p[1]])
        .filter(|p| p.iter().all(|v| v.is_finite()) && (0.0..=w).contains(&p[0]) && (0.0..=h).contains(&p[1]))
        .collect();
    if inside.len() < 3 {
        return None;
    }
    let fold = |c: usize, f: fn(f64, f64) -> f64, init: f64| inside.iter().map(|p| p[c]).fold(init, f);
    let (x0, x1) = (fold(0, f64::min, f64::INFINITY), fold(0, f64::max, f64::NEG_INFINITY));
    let (y0, y1) = (fold(1, f64::min, f64::INFINITY), fold(1, f64::max, f64::NEG_INFINITY));
    let (mx, my) = (0.1 * (x1 - x0), 0.1 * (y1 - y0));
    let b = [(x0 - mx).max(0.0), (y0 - my).max(0.0), (x1 + mx).min(w), (y1 + my).min(h)];
    (b[2] - b[0] >= 2.0 && b[3] - b[1] >= 2.0).then(|| b.map(|v| v as f32))
}

/// How an image was seen: where its boxes came from, and the intrinsics.
struct ImageShown<'a> {
    source: BoxSource,
    k: &'a Intrinsics,
    k_given: bool,
}

/// `<stem>.b3d.json`, `<stem>.obj`, `<stem>.overlay.png` in `out`, published together;
/// returns their paths.
fn write_image(
    args: &Args,
    pipe: &Pipeline,
    out: &Path,
    f: &Frame,
    img: &image::RgbImage,
    shown: &ImageShown,
    persons: &[PersonOutcome],
) -> anyhow::Result<Vec<PathBuf>> {
    let (k, k_given) = (shown.k, shown.k_given);
    let mut set = OutputSet::begin(out)?;
    let kk = [k.k[0][0] as f64, k.k[1][1] as f64, k.k[0][2] as f64, k.k[1][2] as f64];
    let doc = serde_json::json!({
        "image": f.path.display().to_string(),
        "image_size": [img.width(), img.height()],
        "weights": args.sam.weights.display().to_string(),
        "head": args.head.as_ref().map(|h| h.display().to_string()),
        "mode": pipe.mode().name(),
        "intrinsics": { "fx": kk[0], "fy": kk[1], "cx": kk[2], "cy": kk[3], "source": if k_given { "given" } else { "default: focal = image diagonal, principal point at the centre" } },
        "frame": "positions in metres; origin at the camera centre, x right, y forward (away from the camera), z up (docs/infer.md#frame)",
        "angle_units": "degrees",
        "persons": persons.iter().enumerate().map(|(j, p)| match p {
            Ok(r) => { let mut v = r.to_json(shown.source.label()); v["index"] = j.into(); v }
            Err(e) => serde_json::json!({ "index": j, "error": e.to_string() }),
        }).collect::<Vec<_>>(),
    });
    set.add(&format!("{}.b3d.json", f.stem), &serde_json::to_vec_pretty(&doc)?)?;
    let ok: Vec<_> = persons.iter().filter_map(|p| p.as_ref().ok()).collect();
    let estimates: Vec<_> = ok.iter().map(|r| r.mhr.clone()).collect();
    set.add(&format!("{}.obj", f.stem), mesh_obj(&estimates, pipe.body().faces()).as_bytes())?;
    let mut canvas = img.clone();
    for r in &ok {
        canvas = b3d_wgpu::overlay::draw(&canvas, kk, &r.overlay_layers());
    }
    let mut png = Vec::new();
    canvas.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)?;
    set.add(&format!("{}.overlay.png", f.stem), &png)?;
    Ok(set.publish()?)
}

/// `<sequence>.mot`, `.json` and `.png` in `out` over the frames where the sequence person was
/// fitted (time = the list's or video's time stamp, else frame / `fps`), refined over time and
/// filtered when asked; returns their paths.
fn write_sequence(
    args: &Args,
    pipe: &Pipeline,
    out: &Path,
    fps: f64,
    s: &Sequence,
    frames: &[Frame],
    rows: &[Option<(Solution, Targets)>],
) -> anyhow::Result<Vec<PathBuf>> {
    let b = B3d99::get();
    let all_times: Vec<f64> =
        s.frames.iter().enumerate().map(|(n, &i)| frames[i].time.unwrap_or(n as f64 / fps)).collect();
    let mut times = Vec::new();
    let mut sols = Vec::new();
    let mut targets = Vec::new();
    for (n, &i) in s.frames.iter().enumerate() {
        if let Some((sol, t)) = &rows[i] {
            times.push(all_times[n]);
            sols.push(sol.clone());
            targets.push(t.clone());
        }
    }
    if sols.is_empty() {
        bail!("no frame of {} has a result for person {}: no .mot written", s.name, args.person);
    }
    let mut notes = Vec::new();
    let mut shared = None;
    if let Some(w) = args.temporal {
        let topts = TemporalOptions {
            w_acc: w.unwrap_or(W_ACC_DEFAULT),
            lm: pipe.warm_config().clone(),
            ..TemporalOptions::default()
        };
        let start: Vec<State> = sols.iter().map(|x| x.state.clone()).collect();
        let t0 = Instant::now();
        let r = refine(pipe.ik(), &times, &targets, &start, &topts)
            .with_context(|| format!("--temporal on sequence {}", s.name))?;
        let rel = if r.cost_before > 0.0 { 100.0 * (r.cost_before - r.cost_after) / r.cost_before } else { 0.0 };
        notes.push(format!(
            "temporal refinement over {} frames (w_acc = {:e} m²·s⁴/rad²): sequence objective {:.6e} → {:.6e} ({rel:.1} % lower), {} steps, {:.1} s; one set of scales for all frames",
            sols.len(),
            topts.w_acc,
            r.cost_before,
            r.cost_after,
            r.accepted,
            t0.elapsed().as_secs_f64()
        ));
        for (old, new) in sols.iter_mut().zip(r.frames) {
            let flag = old.flag.take().or(new.flag.clone());
            *old = Solution { flag, ..new };
        }
        shared = Some(Shared { delta: r.delta, offsets: r.offsets, cost: r.cost_after });
    }
    if let Some(f) = args.filter.angles() {
        // The filter needs the frame grid: frames without a result are gaps in it.
        let mut grid_sols = Vec::with_capacity(s.frames.len());
        let mut grid_targets = Vec::with_capacity(s.frames.len());
        let mut it = sols.iter().zip(&targets);
        for &i in &s.frames {
            if rows[i].is_some() {
                let (sol, t) = it.next().context("sequence rows out of step")?;
                grid_sols.push(sol.clone());
                grid_targets.push(t.clone());
            } else {
                let mut gap = sols[0].clone();
                gap.state.qpos.iter_mut().for_each(|v| *v = f64::NAN);
                grid_sols.push(gap);
                grid_targets.push(targets[0].clone());
            }
        }
        let (report, note) = b3d_wgpu::fit::smooth::filter_solutions(
            pipe.ik(),
            pipe.warm_config(),
            &all_times,
            &grid_targets,
            &mut grid_sols,
            &f,
        )
        .with_context(|| format!("--filter-angles {} on sequence {}", f.cutoff_hz, s.name))?;
        println!("{}: {}", s.name, super::FilterArgs::summary(&f, &report));
        notes.push(note);
        sols = s.frames.iter().zip(grid_sols).filter(|(&i, _)| rows[i].is_some()).map(|(_, x)| x).collect();
    }
    let skipped = s.frames.len() - sols.len();
    let nm = b.marker_names.len();
    if skipped > 0 {
        notes.push(format!(
            "{skipped} of {} frames have no result for person {} and are left out",
            s.frames.len(),
            args.person
        ));
    }
    let fit = FitResult {
        times,
        frames: sols,
        shared,
        names: NameMap {
            index: (0..nm).map(Some).collect(),
            kind: vec![Some(MatchKind::Exact); nm],
            unknown: Vec::new(),
            duplicates: Vec::new(),
            absent: Vec::new(),
            n_targets: nm,
        },
        marker_names: b.marker_names.clone(),
        marker_sites: b.marker_sites.clone(),
        marker_bodies: b.marker_sites.iter().map(|&st| b.model.sites[st].body).collect(),
        mot: Default::default(),
        observability: Default::default(),
        placement: None,
        notes,
        meta: None,
    };
    let mut set = OutputSet::begin(out)?;
    b3d_wgpu::fit::stage_outputs(&fit, &mut set, &s.name)?;
    b3d_wgpu::fit_plot::stage_png(&fit, &mut set, &s.name)?;
    let files = set.publish()?;
    for n in &fit.notes {
        println!("{}: {n}", s.name);
    }
    Ok(files)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_sort_naturally_and_list_lines_may_carry_times() {
        let mut v = vec!["f10.png", "f2.png", "f1.png", "f02b.png", "g.png", "f100.png"];
        v.sort_by(|a, b| natural_cmp(a, b));
        assert_eq!(v, ["f1.png", "f2.png", "f02b.png", "f10.png", "f100.png", "g.png"]);
        assert_eq!(list_line("a/f1.png 0.033"), ("a/f1.png", Some(0.033)));
        assert_eq!(list_line("my frames/f1.png\t1.5"), ("my frames/f1.png", Some(1.5)));
        assert_eq!(list_line("my frames/f 12.png"), ("my frames/f 12.png", None));
        assert_eq!(list_line("clip 12"), ("clip 12", None));
    }
}
