//! Shader compile time of the kernels users wait on first: the LM's seven pipelines (each timed
//! alone, then all seven built in parallel as the solver does), the FK variants, and the first
//! dispatch after the build (llvmpipe may finish its JIT there). Each measurement opens a fresh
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

/// The pre-split entry point: every step behind one `main`, the FK called once for the state
/// or the trial (as `shaders/lm.wgsl` was before its steps became pipelines).
const MONOLITHIC: &str = r#"
@compute @workgroup_size(PROBLEMS_PER_WG)
fn main_all(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let s = start(gid, nwg);
    if (!s.live) {
        return;
    }
    let pr = s.pr;
    if (p.mode == 0u || p.mode == 1u) {
        let qb = select(pr.qs, pr.qt, p.mode == 1u);
        sbase = qb;
        fk_frames(0u, qb, pr.fb);
    }
    if (p.mode == 0u) {
        build_jacobian_columns(pr);
    } else if (p.mode == 3u) {
        assemble_normal_equations(pr);
    } else if (p.mode == 4u) {
        add_priors_and_damping(pr);
    } else if (p.mode == 5u) {
        eliminate_offsets(pr);
    } else if (p.mode == 2u) {
        factor_and_step(pr);
    } else {
        accept_or_reject(pr);
    }
}
"#;

/// Builds `entry` of `text` on `gpu` and dispatches one workgroup of an empty batch (zeroed
/// parameters: batch = 0), returning the seconds to the built pipeline and to the dispatch's end
/// (llvmpipe compiles part of a pipeline only at its first dispatch).
fn build_and_dispatch(gpu: &Gpu, text: &str, entry: &str) -> (f64, f64) {
    use b3d_engine::wgpu;
    use wgpu::util::DeviceExt;
    let d = gpu.device();
    let t0 = Instant::now();
    let module = d.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some(entry),
        source: wgpu::ShaderSource::Wgsl(text.to_string().into()),
    });
    // Every declared binding, as the registry lays them out.
    let decl = b3d_engine::registry::bindings(entry, text, entry).expect("bindings");
    let layout_entries: Vec<wgpu::BindGroupLayoutEntry> = decl
        .iter()
        .map(|b| wgpu::BindGroupLayoutEntry {
            binding: b.index,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: wgpu::BindingType::Buffer { ty: b.ty, has_dynamic_offset: false, min_binding_size: None },
            count: None,
        })
        .collect();
    let bgl = d.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor { label: None, entries: &layout_entries });
    let pl = d.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
        label: None,
        bind_group_layouts: &[Some(&bgl)],
        immediate_size: 0,
    });
    let pipe = d.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
        label: Some(entry),
        layout: Some(&pl),
        module: &module,
        entry_point: Some(entry),
        compilation_options: Default::default(),
        cache: None,
    });
    gpu.sync().expect("sync");
    let built = t0.elapsed().as_secs_f64();
    let buf =
        |usage| d.create_buffer_init(&wgpu::util::BufferInitDescriptor { label: None, contents: &[0u8; 256], usage });
    let uniform = buf(wgpu::BufferUsages::UNIFORM);
    let storage: Vec<_> = (0..6).map(|_| buf(wgpu::BufferUsages::STORAGE)).collect();
    let entries: Vec<wgpu::BindGroupEntry> = decl
        .iter()
        .map(|b| b.index)
        .map(|i| wgpu::BindGroupEntry {
            binding: i,
            resource: if i == 0 { uniform.as_entire_binding() } else { storage[i as usize - 1].as_entire_binding() },
        })
        .collect();
    let scope = d.push_error_scope(wgpu::ErrorFilter::Validation);
    let bg = d.create_bind_group(&wgpu::BindGroupDescriptor { label: None, layout: &bgl, entries: &entries });
    let mut enc = d.create_command_encoder(&Default::default());
    {
        let mut pass = enc.begin_compute_pass(&Default::default());
        pass.set_pipeline(&pipe);
        pass.set_bind_group(0, &bg, &[]);
        pass.dispatch_workgroups(1, 1, 1);
    }
    gpu.queue().submit([enc.finish()]);
    if let Some(e) = pollster::block_on(scope.pop()) {
        panic!("{entry}: {e}");
    }
    gpu.sync().expect("sync");
    (built, t0.elapsed().as_secs_f64())
}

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
    for (entry, dt) in solver.compile_times(&gpu).expect("compile") {
        println!("compile lm::{entry:<9} {:8.2} s (alone)", dt.as_secs_f64());
        total += dt.as_secs_f64();
    }
    println!("compile lm (sum of 7)  {total:8.2} s");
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
    s1.solve(&gpu, &[(t.clone(), c0.clone())]).expect("solve");
    println!("lm second dispatch     {:8.2} s", t0.elapsed().as_secs_f64());
    drop(gpu);

    // The kernel as it was before the split, for a same-run ratio: one entry point running
    // every step by mode, with the FK inlined (the `frames` build holds every function).
    if std::env::var("B3D_COMPILE_MONOLITHIC").map(|v| v != "0").unwrap_or(true) {
        let gpu = fresh();
        let text = solver.kernel_text("frames").expect("text") + MONOLITHIC;
        let (built, total) = build_and_dispatch(&gpu, &text, "main_all");
        println!("compile lm (one entry)  {total:8.2} s (the pre-split kernel; {built:.2} s of it before the first dispatch)");
        // Each split pipeline the same way, so both sides pay the same first dispatch.
        for e in ["frames", "build", "assemble", "priors", "schur", "solve", "accept"] {
            let gpu = fresh();
            let (built, total) = build_and_dispatch(&gpu, &solver.kernel_text(e).expect("text"), e);
            println!("compile lm::{e:<9} {total:8.2} s (build {built:.2} s + first dispatch)");
        }
    }

    // All seven in parallel on a fresh device, as `GpuSolver::solve` builds them.
    let gpu = fresh();
    let solver = GpuSolver::new(&gpu, &ik, &cfg).expect("solver");
    let dt = solver.warm_up(&gpu).expect("compile");
    println!("compile lm (parallel)  {:8.2} s", dt.as_secs_f64());
    drop(gpu);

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
