//! MHR rig forward on a full-size random rig (18,439 vertices, 127 joints, ~51k skin influences,
//! 3000-wide correctives, 45 + 72 blendshapes, 889×249 parameter transform): GPU forwards per
//! second at batch 1 and 64 (all vertices, and only the keypoints' vertices), beside the f64 CPU
//! reference at batch 1. Criterion's "elem/s" counts rig forwards (batch items) here. Each GPU
//! iteration records one batch, submits it, and the timing ends with a device sync.

mod common;

use std::time::{Duration, Instant};

use b3d_engine::{Batch, Gpu, Tensor};
use b3d_model::engine::rng::Rng;
use b3d_model::mhr::synth::{random_rig, uniform_vec, SynthSpec};
use b3d_model::mhr::{CpuOptions, ForwardOptions, GpuRig, MhrInputs, MhrRig, UploadOptions, VertexSet};
use common::open;
use criterion::{criterion_group, criterion_main, Criterion, Throughput};

struct Inputs {
    identity: Tensor,
    model_params: Tensor,
    expr: Tensor,
}

fn inputs(gpu: &Gpu, rig: &MhrRig, b: usize, rng: &mut Rng) -> Inputs {
    let t = |shape: &[usize], d: Vec<f32>| Tensor::from_f32(gpu, shape, &d).expect("upload");
    Inputs {
        identity: t(&[b, rig.identity_count], uniform_vec(rng, b * rig.identity_count, -1.0, 1.0)),
        model_params: t(&[b, rig.model_params], uniform_vec(rng, b * rig.model_params, -0.5, 0.5)),
        expr: t(&[b, rig.expr_count], uniform_vec(rng, b * rig.expr_count, 0.0, 0.5)),
    }
}

fn timed(gpu: &Gpu, grig: &GpuRig, x: &Inputs, options: &ForwardOptions, iters: u64) -> Duration {
    let start = Instant::now();
    for _ in 0..iters {
        let mut b = Batch::new(gpu);
        let out = grig
            .forward(
                &mut b,
                &MhrInputs { identity: &x.identity, model_params: &x.model_params, expr: Some(&x.expr) },
                options,
            )
            .expect("forward");
        b.submit();
        drop(out);
    }
    gpu.sync().expect("device sync");
    start.elapsed()
}

fn bench_mhr(c: &mut Criterion) {
    let gpu = open();
    let t0 = Instant::now();
    let rig = random_rig(&SynthSpec::FULL, 7);
    eprintln!(
        "rig: {} vertices, {} joints, {} skin influences, {} hidden, {} sparse corrective entries, {}×{} parameter transform (+{} identity columns), generated in {:.1?}",
        rig.vertices,
        rig.joints(),
        rig.skinning.influences.len(),
        rig.correctives.hidden,
        rig.correctives.sparse.len(),
        7 * rig.joints(),
        rig.model_params,
        rig.identity_count,
        t0.elapsed()
    );
    let t0 = Instant::now();
    let full = GpuRig::upload(&gpu, &rig, &UploadOptions::default()).expect("upload");
    gpu.sync().expect("sync");
    eprintln!("upload (all vertices): {:.1?}, dense correctives in {} chunks", t0.elapsed(), full.corrective_chunks());
    let sub = GpuRig::upload(&gpu, &rig, &UploadOptions { vertices: VertexSet::KeypointSupport, keypoint_rows: None })
        .expect("upload");
    eprintln!(
        "keypoint support: {} of {} vertices for {} keypoint rows",
        sub.vertex_ids().len(),
        rig.vertices,
        sub.keypoint_rows()
    );

    let mut rng = Rng::new(11);
    let mut g = c.benchmark_group("mhr");
    g.sample_size(10).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(6));
    for b in [1usize, 64] {
        let x = inputs(&gpu, &rig, b, &mut rng);
        g.throughput(Throughput::Elements(b as u64));
        let on = ForwardOptions::default();
        let off = ForwardOptions { correctives: false, ..Default::default() };
        g.bench_function(format!("gpu_forward/b{b}"), |bn| bn.iter_custom(|it| timed(&gpu, &full, &x, &on, it)));
        // Without the 3000→3V layer, to show what the dense correctives cost.
        g.bench_function(format!("gpu_forward_no_correctives/b{b}"), |bn| {
            bn.iter_custom(|it| timed(&gpu, &full, &x, &off, it))
        });
        g.bench_function(format!("gpu_forward_keypoint_vertices/b{b}"), |bn| {
            bn.iter_custom(|it| timed(&gpu, &sub, &x, &on, it))
        });
    }
    let id: Vec<f64> = uniform_vec(&mut rng, rig.identity_count, -1.0, 1.0).into_iter().map(f64::from).collect();
    let mp: Vec<f64> = uniform_vec(&mut rng, rig.model_params, -0.5, 0.5).into_iter().map(f64::from).collect();
    let ex: Vec<f64> = uniform_vec(&mut rng, rig.expr_count, 0.0, 0.5).into_iter().map(f64::from).collect();
    g.throughput(Throughput::Elements(1));
    g.bench_function("cpu_f64_forward/b1", |bn| {
        bn.iter(|| rig.forward_cpu(&id, &mp, &ex, &CpuOptions::default()).expect("cpu forward"))
    });
    g.finish();
}

criterion_group!(benches, bench_mhr);
criterion_main!(benches);
