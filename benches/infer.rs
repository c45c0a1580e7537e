//! The image → biomechanics path stage by stage at release widths on the default adapter, batch 1
//! and 4 crops (issue 16): person crop of a 1920×1080 image, DINOv3 ViT-H+/16 at 512², the
//! SAM-3D-Body decoder with the MHR rig after every layer, the biomechanical head, B3D-99 FK, and
//! the warm [100, 100, 100] and cold [133, 133, 134] staged LM. All weights are seeded random at
//! the released sizes (`sam3d::random::release_config`, `SynthSpec::FULL`, `Variant::HPlus16`);
//! speed does not depend on the values.
//!
//! Fast stages (crop, head, FK) run under criterion with `iter_custom` (each iteration records,
//! submits and syncs); the slow ones are timed by hand (one untimed call first, then
//! `B3D_BENCH_INFER_*_RUNS` timed calls, median): on lavapipe a ViT-H+ forward takes minutes, a
//! decoder pass seconds and an LM solve several seconds, below criterion's 10 samples.
//! The FMA peak is measured at the start, in the middle and at the end, so stages with known
//! FLOPs (ViT, decoder, head) are quoted as % of a peak from the same run.
//!
//! Environment: `B3D_BENCH_INFER_VIT_RUNS` (default 1; 0 skips the ViT), `B3D_BENCH_INFER_VIT_BATCH4`
//! (1 also times a batch of 4 crops; off by default, 4× the minutes), `B3D_BENCH_INFER_DEC_RUNS`
//! (default 3; 0 skips), `B3D_BENCH_INFER_LM_RUNS` (default 3; 0 skips).

mod common;

use std::cell::RefCell;
use std::time::{Duration, Instant};

use b3d_engine::testing::Rng;
use b3d_engine::{Gpu, Tensor};
use b3d_model::biomech_head::{GpuHead, HeadConfig, HeadWeights, MHR_POSE, NET, NOFFSETS, NSCALE};
use b3d_model::dinov3::{Dinov3, Variant};
use b3d_model::mhr::synth::{random_rig, SynthSpec};
use b3d_model::sam3d::crop::{self, Intrinsics, RgbImage, BODY_PADDING, CROP_SIZE};
use b3d_model::sam3d::random::{random_weights, release_config};
use b3d_model::sam3d::{CropCamera, Decoder, GpuDecoder, PersonInputs, Sam3dConfig};
use b3d_wgpu::ik::b3d99::B3d99;
use b3d_wgpu::ik::fk::gpu as fkg;
use b3d_wgpu::ik::lm::{gpu::GpuSolver, Config, IkModel, State, Targets};
use common::{env_count, hand_timed, lm_problem, median, open, peak, poses, timed};
use criterion::{criterion_group, criterion_main, Criterion, Throughput};

const BATCHES: [usize; 2] = [1, 4];
const IMAGE: (usize, usize) = (1920, 1080);
/// Four standing-person boxes (xyxy pixels) spread over the 1920×1080 frame.
const BOXES: [[f32; 4]; 4] = [
    [700.0, 100.0, 1000.0, 1000.0],
    [100.0, 200.0, 400.0, 1050.0],
    [1200.0, 150.0, 1500.0, 1000.0],
    [1550.0, 300.0, 1850.0, 1070.0],
];

/// One measured stage for the summary.
struct Row {
    stage: &'static str,
    batch: usize,
    /// Seconds per call (criterion: median of the per-iteration times of its samples; by hand:
    /// median of the timed runs).
    secs: f64,
    /// FLOPs per call, where counted.
    flops: Option<f64>,
    /// The peak the call is compared with (GFLOP/s, measured in the same part of the run).
    peak: f64,
    how: String,
}

#[derive(Default)]
struct Summary {
    rows: Vec<Row>,
}

impl Summary {
    fn get(&self, stage: &str, batch: usize) -> Option<f64> {
        self.rows.iter().find(|r| r.stage == stage && r.batch == batch).map(|r| r.secs)
    }

    fn print(&self) {
        println!("\ninfer: per-stage times");
        println!("| stage | batch | time per call | per frame | GFLOP per call | GFLOP/s | % of FMA peak | timing |");
        println!("|---|---|---|---|---|---|---|---|");
        for r in &self.rows {
            let (g, rate, pct) = match r.flops {
                Some(f) => {
                    let rate = f / r.secs / 1e9;
                    (format!("{:.3}", f / 1e9), format!("{rate:.1}"), format!("{:.0}%", 100.0 * rate / r.peak))
                }
                None => ("—".into(), "—".into(), "—".into()),
            };
            println!(
                "| {} | {} | {} | {} | {g} | {rate} | {pct} | {} |",
                r.stage,
                r.batch,
                fmt_secs(r.secs),
                fmt_secs(r.secs / r.batch as f64),
                r.how
            );
        }
        let n = 4;
        match (self.get("head", n), self.get("fk", n), self.get("lm_cold", n)) {
            (Some(h), Some(f), Some(c)) => {
                let (ff, cold) = ((h + f) / n as f64, c / n as f64);
                println!(
                    "\nhead + FK vs cold LM, per frame at batch {n}: {} vs {} ({:.3}× the cold solve's time, {:.0}× faster); \
                     paper (NVIDIA L40S, full network at a full batch): 41 ms vs 180 ms (0.228×, 4.4× faster)",
                    fmt_secs(ff),
                    fmt_secs(cold),
                    ff / cold,
                    cold / ff
                );
            }
            _ => println!("\nhead + FK vs cold LM: not all three stages ran at batch {n}"),
        }
        let shared: Option<f64> = ["crop", "vit", "decoder"]
            .iter()
            .map(|s| self.get(s, n).or_else(|| self.get(s, 1).map(|t| t * n as f64)))
            .sum();
        if let (Some(s), Some(h), Some(f), Some(c)) =
            (shared, self.get("head", n), self.get("fk", n), self.get("lm_cold", n))
        {
            println!(
                "whole path per frame at batch {n} (crop + ViT + decoder, ViT from batch 1 × {n} unless batch {n} ran): head mode {}, ik mode {}",
                fmt_secs((s + h + f) / n as f64),
                fmt_secs((s + c) / n as f64)
            );
        }
    }
}

fn fmt_secs(s: f64) -> String {
    if s >= 1.0 {
        format!("{s:.2} s")
    } else if s >= 1e-3 {
        format!("{:.2} ms", s * 1e3)
    } else {
        format!("{:.1} µs", s * 1e6)
    }
}

/// Per-iteration seconds of every criterion sample of one bench (its warm-up included, which
/// the median shrugs off).
#[derive(Default)]
struct Samples(RefCell<Vec<f64>>);

impl Samples {
    fn record(&self, d: Duration, iters: u64) -> Duration {
        self.0.borrow_mut().push(d.as_secs_f64() / iters.max(1) as f64);
        d
    }

    fn median(&self) -> f64 {
        median(&self.0.borrow())
    }
}

fn criterion_row(stage: &'static str, batch: usize, s: &Samples, flops: Option<f64>, peak: f64) -> Row {
    let k = s.0.borrow().len();
    Row { stage, batch, secs: s.median(), flops, peak, how: format!("criterion, {k} samples") }
}

fn hand_row(stage: &'static str, batch: usize, times: &[f64], flops: Option<f64>, peak: f64) -> Row {
    let shown: Vec<String> = times.iter().map(|t| format!("{t:.2}")).collect();
    Row { stage, batch, secs: median(times), flops, peak, how: format!("by hand, runs [{}] s", shown.join(", ")) }
}

fn group<'a>(c: &'a mut Criterion, name: &str) -> criterion::BenchmarkGroup<'a, criterion::measurement::WallTime> {
    let mut g = c.benchmark_group(name);
    g.sample_size(10).warm_up_time(Duration::from_millis(500)).measurement_time(Duration::from_secs(3));
    g
}

fn image() -> Vec<u8> {
    let (w, h) = IMAGE;
    (0..w * h * 3).map(|i| ((i * 2_654_435_761) >> 13) as u8).collect()
}

/// (a) Crop, warp and normalise each person box of a 1920×1080 frame (host only).
fn bench_crop(c: &mut Criterion, sum: &mut Summary, pk: f64) {
    let px = image();
    let img = RgbImage::new(IMAGE.0, IMAGE.1, &px).expect("image");
    let mut g = group(c, "infer_crop");
    for n in BATCHES {
        let s = Samples::default();
        g.throughput(Throughput::Elements(n as u64));
        g.bench_function(format!("batch_{n}"), |b| {
            b.iter_custom(|it| {
                let t = Instant::now();
                for _ in 0..it {
                    for (i, bx) in BOXES[..n].iter().enumerate() {
                        std::hint::black_box(crop::crop_person(&img, i, *bx, BODY_PADDING, CROP_SIZE).expect("crop"));
                    }
                }
                s.record(t.elapsed(), it)
            })
        });
        sum.rows.push(criterion_row("crop", n, &s, None, pk));
    }
    g.finish();
}

/// (e) B3D-99 FK on the device (qpos and scale deltas in, bodies and sites out).
fn bench_fk(c: &mut Criterion, gpu: &Gpu, sum: &mut Summary, pk: f64) {
    let b = B3d99::get();
    let m = &b.model;
    let gm = fkg::GpuModel::new(gpu, m, &b.scale).expect("upload model");
    let mut rng = Rng::new(3);
    let mut g = group(c, "infer_fk");
    for n in BATCHES {
        let q = Tensor::from_f32(gpu, &[n, m.nq], &poses(m, n, &mut rng)).expect("upload");
        let d = Tensor::from_f32(gpu, &[n, 14], &rng.vec(n * 14, -0.1, 0.1)).expect("upload");
        let inp = fkg::Inputs { qpos: &q, delta: Some(&d), offsets: None };
        timed(gpu, 1, |bt| drop(fkg::forward(bt, &gm, &inp).expect("fk")));
        let s = Samples::default();
        g.throughput(Throughput::Elements(n as u64));
        g.bench_function(format!("batch_{n}"), |bch| {
            bch.iter_custom(|it| s.record(timed(gpu, it, |bt| drop(fkg::forward(bt, &gm, &inp).expect("fk"))), it))
        });
        sum.rows.push(criterion_row("fk", n, &s, None, pk));
    }
    g.finish();
}

/// FLOPs of one person's head forward (2 × multiply-adds of `mhr_proj` and the three MLPs).
fn head_flops(cfg: HeadConfig) -> f64 {
    let (d, h) = (cfg.token as f64, cfg.hidden as f64);
    let outs = (NET + NSCALE + NOFFSETS) as f64;
    2.0 * (MHR_POSE as f64 * d + 3.0 * 2.0 * d * h + h * outs)
}

/// (d) The biomechanical head at the released widths (D 1024, H 2048), host rows in and out as
/// the pipeline calls it: upload, one submission, read-back of the four outputs.
fn bench_head(c: &mut Criterion, gpu: &Gpu, sum: &mut Summary, pk: f64) {
    let cfg = HeadConfig::RELEASED;
    let head = GpuHead::upload(gpu, &HeadWeights::random(cfg, 13)).expect("upload head");
    let mut rng = Rng::new(17);
    let mut g = group(c, "infer_head");
    for n in BATCHES {
        let tok = rng.vec(n * cfg.token, -1.0, 1.0);
        let mp = rng.vec(n * MHR_POSE, -0.5, 0.5);
        drop(head.forward(&tok, &mp, n).expect("head"));
        let s = Samples::default();
        g.throughput(Throughput::Elements(n as u64));
        g.bench_function(format!("batch_{n}"), |b| {
            b.iter_custom(|it| {
                let t = Instant::now();
                for _ in 0..it {
                    std::hint::black_box(head.forward(&tok, &mp, n).expect("head"));
                }
                s.record(t.elapsed(), it)
            })
        });
        sum.rows.push(criterion_row("head", n, &s, Some(head_flops(cfg) * n as f64), pk));
    }
    g.finish();
}

/// (f, g) The staged LM from the warm start (every joint 10° off the truth) and the cold one
/// (neutral, root at the truth's as the trunk fit gives), on synthetic targets with 5 mm noise.
fn bench_lm(gpu: &Gpu, sum: &mut Summary, pk: f64) {
    let runs = env_count("B3D_BENCH_INFER_LM_RUNS", 3);
    if runs == 0 {
        return;
    }
    let ik = IkModel::b3d99();
    let mut rng = Rng::new(5);
    let all: Vec<(Targets, State, State)> = (0..4).map(|_| lm_problem(&ik, &mut rng)).collect();
    for (stage, cfg) in [("lm_warm", Config::warm()), ("lm_cold", Config::cold())] {
        let solver = GpuSolver::new(gpu, &ik, &cfg).expect("solver");
        for n in BATCHES {
            let problems: Vec<(Targets, State)> = all[..n]
                .iter()
                .map(|(t, c0, w0)| (t.clone(), if stage == "lm_cold" { c0.clone() } else { w0.clone() }))
                .collect();
            let mut rms = 0.0f64;
            let times = hand_timed(runs, || {
                let sols = solver.solve(gpu, &problems).expect("solve");
                rms = sols.iter().map(|s| s.rms).fold(0.0, f64::max);
            });
            eprintln!("infer/{stage}/batch_{n}: {times:?} s (worst marker RMS {:.1} mm)", rms * 1e3);
            sum.rows.push(hand_row(stage, n, &times, None, pk));
        }
    }
}

/// FLOPs of one person's decoder pass (2 × multiply-adds of every linear and both attention
/// matmuls; the host pieces and the rig not counted).
fn decoder_flops(cfg: &Sam3dConfig, hw: usize) -> f64 {
    let (n, m) = (cfg.tokens(1) as f64, hw as f64);
    let (d, c, a, f) = (cfg.dim as f64, cfg.context_dim as f64, cfg.attn_dim() as f64, cfg.mlp_dim as f64);
    let layer = 4.0 * n * d * a + 2.0 * n * n * a // self-attention
        + 2.0 * n * d * a + 2.0 * m * c * a + 2.0 * n * m * a // cross-attention
        + 2.0 * n * d * f; // FFN
    let heads = d * cfg.pose_hidden as f64
        + cfg.pose_hidden as f64 * 519.0
        + d * cfg.cam_hidden as f64
        + cfg.cam_hidden as f64 * 3.0;
    let k = cfg.keypoints as f64;
    let kh = cfg.kp_hidden as f64;
    let update = k * (2.0 * kh + kh * d) + k * (3.0 * kh + kh * d) + k * c * d;
    let l = cfg.layers as f64;
    2.0 * (l * (layer + heads) + (l - 1.0) * update)
}

/// (c) The decoder at release widths with the MHR rig (LOD1 sizes) after every layer: keypoint
/// vertices for the intermediate layers, every vertex after the last.
fn bench_decoder(gpu: &Gpu, sum: &mut Summary, pk: f64) {
    let runs = env_count("B3D_BENCH_INFER_DEC_RUNS", 3);
    if runs == 0 {
        return;
    }
    let t0 = Instant::now();
    let cfg = release_config();
    let w = random_weights(&cfg, 21).expect("random release checkpoint");
    let rig = random_rig(&SynthSpec::FULL, 7);
    let host = Decoder::load(&w, rig).expect("decoder");
    drop(w);
    let dec = GpuDecoder::upload(gpu, host).expect("upload decoder");
    gpu.sync().expect("device sync");
    eprintln!(
        "infer/decoder: random release checkpoint and rig built and uploaded in {:.1} s",
        t0.elapsed().as_secs_f64()
    );
    let (gh, gw) = (CROP_SIZE / 16, CROP_SIZE / 16);
    let hw = gh * gw;
    let mut rng = Rng::new(9);
    let context: Vec<Vec<f32>> = (0..4).map(|_| rng.vec(cfg.context_dim * hw, -1.5, 1.5)).collect();
    let dense_pe = rng.vec(cfg.context_dim * hw, -1.0, 1.0);
    let k = Intrinsics::default_for(IMAGE.0, IMAGE.1);
    let geoms: Vec<_> = BOXES
        .iter()
        .enumerate()
        .map(|(i, b)| crop::CropGeometry::new(i, *b, BODY_PADDING, CROP_SIZE).expect("box"))
        .collect();
    let persons: Vec<PersonInputs> = geoms
        .iter()
        .zip(&context)
        .map(|(g, ctx)| {
            let camera = CropCamera {
                bbox_center: g.center,
                bbox_scale: g.scale,
                affine: g.affine_f32(),
                cam_int: k.k,
                img_size: [CROP_SIZE as f32; 2],
            };
            PersonInputs::body(ctx, &dense_pe, [gh, gw], crop::cliff_condition(g, &k), camera)
        })
        .collect();
    let per = decoder_flops(&cfg, hw);
    for n in BATCHES {
        let times = hand_timed(runs, || drop(std::hint::black_box(dec.run(&persons[..n]).expect("decoder"))));
        eprintln!("infer/decoder/batch_{n}: {times:?} s");
        sum.rows.push(hand_row("decoder", n, &times, Some(per * n as f64), pk));
    }
}

/// (b) DINOv3 ViT-H+/16 at 512² with f16 matrices (as SAM-3D-Body runs it), by hand.
fn bench_vit(gpu: &Gpu, sum: &mut Summary, pk: f64) {
    let runs = env_count("B3D_BENCH_INFER_VIT_RUNS", 1);
    if runs == 0 {
        return;
    }
    let cfg = Variant::HPlus16.config();
    let t = Instant::now();
    let model = Dinov3::random(gpu, &cfg, 2, true).expect("ViT-H+/16");
    eprintln!("infer/vit: random f16 ViT-H+/16 uploaded in {:.1} s", t.elapsed().as_secs_f64());
    let batches: &[usize] = if env_count("B3D_BENCH_INFER_VIT_BATCH4", 0) == 1 { &BATCHES } else { &BATCHES[..1] };
    for &n in batches {
        let s = CROP_SIZE;
        let px: Vec<f32> = (0..n * 3 * s * s).map(|i| ((i * 7919) % 1000) as f32 / 500.0 - 1.0).collect();
        let x = Tensor::from_f32(gpu, &[n, 3, s, s], &px).expect("upload");
        let times = hand_timed(runs, || {
            let out = model.forward(&x).expect("forward");
            gpu.sync().expect("device sync");
            drop(out);
        });
        eprintln!("infer/vit/batch_{n}: {times:?} s");
        sum.rows.push(hand_row("vit", n, &times, Some(cfg.flops(s, s) * n as f64), pk));
    }
}

fn benches(c: &mut Criterion) {
    let gpu = open();
    println!("bench device: {}", gpu.info());
    let mut sum = Summary::default();
    let p0 = peak(&gpu);
    println!("FMA peak at the start: {p0:.1} GFLOP/s");
    bench_crop(c, &mut sum, p0);
    bench_head(c, &gpu, &mut sum, p0);
    bench_fk(c, &gpu, &mut sum, p0);
    let p1 = peak(&gpu);
    println!("FMA peak after the fast stages: {p1:.1} GFLOP/s");
    bench_lm(&gpu, &mut sum, p1);
    bench_decoder(&gpu, &mut sum, p1);
    let p2 = peak(&gpu);
    println!("FMA peak after the decoder: {p2:.1} GFLOP/s");
    bench_vit(&gpu, &mut sum, p2);
    let p3 = peak(&gpu);
    println!("FMA peak at the end: {p3:.1} GFLOP/s");
    sum.print();
}

criterion_group!(infer, benches);
criterion_main!(infer);
