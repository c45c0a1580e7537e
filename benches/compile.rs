//! Shader compile time of the kernels users wait on first: the LM's six pipelines (each timed
//! alone, then all six built in parallel as the solver does), the same kernel with the FK
//! unrolled per model as it was before (`GpuSolver::with_unrolled_fk`, the same-run baseline;
//! `B3D_COMPILE_UNROLLED=0` skips it), the FK variants (`B3D_COMPILE_FK=0` skips them), and the first dispatch after the build:
//! llvmpipe compiles a pipeline's machine code only at its first dispatch. Each measurement opens a fresh
//! device, so the in-memory pipeline cache is empty; whether the persistent caches are cold is
//! up to the caller: `MESA_SHADER_CACHE_DISABLE=true B3D_PIPELINE_CACHE=off` for cold, the
//! defaults run twice for warm (benches/gpu.sh does both). Not a criterion bench: a cold compile
//! happens once per process by definition. Prints one line per kernel.

mod common;

use std::time::Instant;

use b3d_engine::testing::Rng;
use b3d_engine::{Batch, Gpu, GpuOptions, Tensor};
use b3d_wgpu::ik::b3d99::B3d99;
use b3d_wgpu::ik::fk::gpu as fkg;
use b3d_wgpu::ik::lm::{gpu::GpuSolver, Config, IkModel, Stage};
use common::{lm_problem, poses};

fn fresh() -> Gpu {
    Gpu::new(GpuOptions::default().with_env()).expect("benches need a GPU adapter")
}

fn main() {
    let gpu = fresh();
    eprintln!("bench device: {}", gpu.info());
    eprintln!("pipeline cache: {:?}", gpu.pipeline_cache_status());
    let ik = IkModel::b3d99();
    let cfg = Config::cold();
    let solver = GpuSolver::new(&gpu, &ik, &cfg).expect("solver");
    let mut total = 0.0;
    let times = solver.compile_times(&gpu).expect("compile");
    for (entry, dt) in &times {
        println!("compile lm::{entry:<9} {:8.2} s (alone)", dt.as_secs_f64());
        total += dt.as_secs_f64();
    }
    println!("compile lm (sum of {})  {total:8.2} s", times.len());
    // The first solve of one problem for one iteration on the now-built pipelines: what the
    // driver still does at the first dispatch.
    let mut rng = Rng::new(5);
    let (t, c0, _) = lm_problem(&ik, &mut rng);
    let one = Config {
        stages: vec![Stage { iterations: 1, root: true, body: true, hands: true, scale: true, offsets: true }],
        ..cfg.clone()
    };
    let s1 = GpuSolver::new(&gpu, &ik, &one).expect("solver");
    let t0 = Instant::now();
    s1.solve(&gpu, &[(t.clone(), c0.clone())]).expect("solve");
    println!("lm first dispatch      {:8.2} s (one problem, one iteration)", t0.elapsed().as_secs_f64());
    let t0 = Instant::now();
    let table = s1.solve(&gpu, &[(t.clone(), c0.clone())]).expect("solve")[0].cost;
    println!("lm second dispatch     {:8.2} s", t0.elapsed().as_secs_f64());
    drop(gpu);

    // The same on a fresh device with the FK unrolled per model (what the LM ran before):
    // the same-run baseline of the table-driven FK.
    if std::env::var("B3D_COMPILE_UNROLLED").map(|v| v != "0").unwrap_or(true) {
        let gpu = fresh();
        let s0 = GpuSolver::new(&gpu, &ik, &one).expect("solver").with_unrolled_fk(true);
        let t0 = Instant::now();
        s0.warm_up(&gpu).expect("compile");
        let built = t0.elapsed().as_secs_f64();
        let unrolled = s0.solve(&gpu, &[(t.clone(), c0.clone())]).expect("solve")[0].cost;
        // The baseline must compute what the table walk does, or its timing means nothing.
        assert!(
            (unrolled - table).abs() <= 1e-4 * table.abs().max(1e-12),
            "unrolled-FK LM cost {unrolled} vs table-FK {table} after one iteration"
        );
        println!(
            "lm unrolled FK         {:8.2} s (build {built:.2} s + first dispatch; the pre-change kernel)",
            t0.elapsed().as_secs_f64()
        );
    }

    // All of them in parallel on a fresh device, as `GpuSolver::solve` builds them.
    let gpu = fresh();
    let solver = GpuSolver::new(&gpu, &ik, &cfg).expect("solver");
    let dt = solver.warm_up(&gpu).expect("compile");
    println!("compile lm (parallel)  {:8.2} s", dt.as_secs_f64());
    drop(gpu);

    if std::env::var("B3D_COMPILE_FK").map(|v| v == "0").unwrap_or(false) {
        return;
    }
    let gpu = fresh();
    let b = B3d99::get();
    let m = &b.model;
    let gm = fkg::GpuModel::new(&gpu, m, &b.scale).expect("model");
    let n = 64;
    let q = Tensor::from_f32(&gpu, &[n, m.nq], &poses(m, n, &mut rng)).expect("upload");
    let inp = fkg::Inputs { qpos: &q, delta: None, offsets: None };
    type Run = fn(&mut Batch, &fkg::GpuModel, &fkg::Inputs) -> Result<Tensor, b3d_wgpu::ik::fk::FkError>;
    let variants: [(&str, Run); 3] = [
        ("fk (full)", |b, g, i| fkg::forward(b, g, i).map(|o| o.site_xpos)),
        ("fk sites", fkg::forward_sites),
        ("fk jacobian", fkg::jacobian),
    ];
    for (name, f) in variants {
        let t0 = Instant::now();
        let mut batch = Batch::new(&gpu);
        let out = f(&mut batch, &gm, &inp).expect("fk");
        batch.submit();
        out.read_f32().expect("read");
        println!("compile {name:<14} {:8.2} s (build + first dispatch)", t0.elapsed().as_secs_f64());
    }
    let gs = Tensor::from_f32(&gpu, &[n, m.sites.len(), 3], &vec![0.1; n * m.sites.len() * 3]).expect("upload");
    let gx = Tensor::from_f32(&gpu, &[n, m.bodies.len(), 3], &vec![0.0; n * m.bodies.len() * 3]).expect("upload");
    let t0 = Instant::now();
    let mut batch = Batch::new(&gpu);
    let out = fkg::vjp(&mut batch, &gm, &inp, &gs, &gx).expect("vjp");
    batch.submit();
    out.read_f32().expect("read");
    println!("compile {:<14} {:8.2} s (build + first dispatch)", "fk vjp", t0.elapsed().as_secs_f64());
    if let Err(e) = gpu.save_pipeline_cache() {
        eprintln!("warning: {e}");
    }
}
