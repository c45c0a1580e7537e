//! Training steps of the biomechanical head (`b3d-wgpu train`, model/src/train) at batch 16
//! with the released widths (D = 1024, H = 2048): the head's forward, loss, backward and Adam
//! alone (`step_no_ik`, the SPIN-off ablation's step), and whole steps with the inline LM at the
//! paper's cold schedule [133, 133, 134] on the f64 CPU solver (`step_cpu_lm`) and, with
//! `B3D_TRAIN_GPU_LM=1`, on the batched GPU solver (`step_gpu_lm`; its kernel is compiled before
//! the timings). Each sample is whole steps ending in a device sync; the share of each step
//! spent in the inline LM is printed (from the steps' own timers). Data: the synthetic
//! distillation set (model/src/train/data.rs), 64 rows.

mod common;

use std::time::{Duration, Instant};

use b3d_wgpu::ik::lm::cpu::IkModel;
use b3d_wgpu::model::biomech_head::{HeadConfig, HeadWeights};
use b3d_wgpu::model::train::{synthetic, IkSolver, TrainConfig, Trainer};
use common::open;
use criterion::{criterion_group, criterion_main, Criterion, Throughput};

fn bench_train(c: &mut Criterion) {
    let gpu = open();
    let syn = synthetic(&IkModel::b3d99(), 64, HeadConfig::RELEASED.token, 1.0, 0.005, 1).expect("synthetic set");
    let head = HeadWeights::random(HeadConfig::RELEASED, 42);
    let mut cases = vec![("step_no_ik", true, IkSolver::Cpu), ("step_cpu_lm", false, IkSolver::Cpu)];
    if std::env::var_os("B3D_TRAIN_GPU_LM").is_some() {
        cases.push(("step_gpu_lm", false, IkSolver::Gpu));
    }
    let mut g = c.benchmark_group("train_b16");
    g.sample_size(10).warm_up_time(Duration::from_millis(1)).measurement_time(Duration::from_secs(1));
    g.throughput(Throughput::Elements(1));
    for (name, no_ik, solver) in cases {
        let cfg = TrainConfig { no_ik, solver, cold_warm_step: u64::MAX, ..TrainConfig::paper(1_000_000) };
        let mut t = Trainer::new(&gpu, &head, cfg, syn.set.n).expect("trainer");
        // Pipelines (and the LM kernel) compile in the first step, outside the timings.
        t.step(&syn.set).expect("first step");
        let (mut ik, mut all) = (0.0, 0.0);
        g.bench_function(name, |b| {
            b.iter_custom(|iters| {
                let start = Instant::now();
                for _ in 0..iters {
                    let l = t.step(&syn.set).expect("step");
                    ik += l.ik_seconds;
                    all += l.ik_seconds + l.head_seconds;
                }
                start.elapsed()
            })
        });
        eprintln!("{name}: {:.1} % of the step time in the inline LM", 100.0 * ik / all.max(1e-12));
    }
    g.finish();
}

criterion_group!(benches, bench_train);
criterion_main!(benches);
