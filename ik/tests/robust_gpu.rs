//! Robustness of FK on both paths: degenerate models and batches run cleanly on the GPU, and the
//! CPU and GPU paths accept and refuse exactly the same inputs with the same message.

use b3d_engine::testing::gpu;
use b3d_engine::{Batch, Tensor};
use b3d_ik::fk::{self, gpu as fkg};
use b3d_ik::mjcf;
use b3d_ik::scale::ScaleMatrix;

/// A body without joints but with a site: the kernel never reads qpos (nq = 0).
const NO_JOINTS: &str = r#"<mujoco><worldbody>
  <body name="a" pos="0 0 1"><geom size="0.1"/><site name="s" pos="0.1 0 0"/></body>
</worldbody></mujoco>"#;

/// Only the world body: no bodies, joints or sites of its own.
const EMPTY: &str = "<mujoco><worldbody/></mujoco>";

/// A free root and a ball joint, so zero quaternions are possible.
const BALL: &str = r#"<mujoco><worldbody>
  <body name="root"><freejoint name="root"/><geom size="0.1"/>
    <body name="arm" pos="0 0 0.5"><joint name="sh" type="ball"/><geom size="0.1"/><site name="hand" pos="0 0 0.3"/></body>
  </body>
</worldbody></mujoco>"#;

fn gpu_forward(m: &mjcf::Model, qpos: &[f32], n: usize) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let (_lock, g) = gpu();
    let gm = fkg::GpuModel::new(&g, m, &ScaleMatrix::none(m.bodies.len())).unwrap();
    let q = Tensor::from_f32(&g, &[n, m.nq], qpos).unwrap();
    let mut batch = Batch::new(&g);
    let inp = fkg::Inputs { qpos: &q, delta: None, offsets: None };
    let out = fkg::forward(&mut batch, &gm, &inp).unwrap();
    let jac = fkg::jacobian(&mut batch, &gm, &inp).unwrap();
    batch.submit();
    assert_eq!(jac.shape(), &[n, m.sites.len(), 3, m.nv]);
    (out.xpos.read_f32().unwrap(), out.xquat.read_f32().unwrap(), out.site_xpos.read_f32().unwrap())
}

#[test]
fn a_model_without_joints_runs_on_the_gpu() {
    // Before: wgpu validation panic, the bind group had one binding more than the layout
    // derived from a shader that never read qpos.
    let m = mjcf::from_str(NO_JOINTS).unwrap();
    assert_eq!(m.nq, 0);
    let (xpos, _, site) = gpu_forward(&m, &[], 3);
    assert_eq!(xpos.len(), 3 * 2 * 3);
    assert_eq!(&xpos[3..6], &[0.0, 0.0, 1.0]);
    assert_eq!(&site[..3], &[0.1, 0.0, 1.0]);
}

#[test]
fn a_model_with_only_the_world_body_and_an_empty_batch_run_on_the_gpu() {
    let m = mjcf::from_str(EMPTY).unwrap();
    let (xpos, xquat, site) = gpu_forward(&m, &[], 2);
    assert_eq!((xpos.len(), xquat.len(), site.len()), (6, 8, 0));
    assert_eq!(&xquat[..4], &[1.0, 0.0, 0.0, 0.0]);
    let m = mjcf::from_str(BALL).unwrap();
    let (xpos, _, site) = gpu_forward(&m, &[], 0);
    assert!(xpos.is_empty() && site.is_empty());
}

/// A refusal case: what, qpos, offsets, the expected message.
type Case<'a> = (&'a str, &'a [f64], Option<&'a [f64]>, &'a str);

/// One pose of BALL: free root at the origin, identity quaternions.
fn ball_pose() -> Vec<f64> {
    vec![0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]
}

#[test]
fn cpu_and_gpu_refuse_the_same_inputs_with_the_same_message() {
    let m = mjcf::from_str(BALL).unwrap();
    let (_lock, g) = gpu();
    let gm = fkg::GpuModel::new(&g, &m, &ScaleMatrix::none(m.bodies.len())).unwrap();
    let scale = ScaleMatrix::none(m.bodies.len());
    let good = [ball_pose(), ball_pose()].concat();
    let mut zero_quat = good.clone();
    zero_quat[m.nq + 7..m.nq + 11].fill(0.0);
    let mut nan_q = good.clone();
    nan_q[m.nq + 2] = f64::NAN;
    let nan_off = vec![0.0, 0.0, 0.0, 0.0, f64::NAN, 0.0];
    let cases: [Case; 3] = [
        ("zero quaternion", &zero_quat, None, "pose 1: qpos[7..11] (joint `sh`): quaternion has zero length"),
        ("NaN qpos", &nan_q, None, "pose 1: qpos[2] (joint `root`) is not finite: NaN"),
        ("NaN offset", &good, Some(&nan_off), "pose 1: offsets[1] is not finite: NaN"),
    ];
    for (what, q, off, want) in cases {
        let cpu = fk::check_batch(&m, &scale, 2, q, None, off).unwrap_err().to_string();
        let q32: Vec<f32> = q.iter().map(|&v| v as f32).collect();
        let o32: Option<Vec<f32>> = off.map(|o| o.iter().map(|&v| v as f32).collect());
        let gpu_err = match fkg::HostInputs::upload(&g, &gm, 2, &q32, None, o32.as_deref()) {
            Ok(_) => panic!("{what}: the GPU path accepted it"),
            Err(e) => e.to_string(),
        };
        assert_eq!(cpu, want, "{what}");
        assert_eq!(gpu_err, want, "{what}");
    }
    // The single-pose CPU entry point refuses a zero quaternion with the same words.
    let e = fk::forward(&m, &zero_quat[m.nq..], &fk::Params::default()).unwrap_err().to_string();
    assert!(e.contains("quaternion has zero length"), "{e}");
    // A finite f64 that overflows f32 is refused by the GPU upload, not turned into inf.
    let mut huge = good.clone();
    huge[0] = 1e300;
    assert!(fk::check_batch(&m, &scale, 2, &huge, None, None).is_ok());
    let e = fkg::HostInputs::upload(&g, &gm, 2, &huge, None, None).err().map(|e| e.to_string());
    assert_eq!(e.as_deref(), Some("pose 0: qpos[0] (joint `root`) = 1e300 does not fit in f32"));
    // Good inputs are taken by both.
    assert!(fk::check_batch(&m, &scale, 2, &good, None, None).is_ok());
    assert!(fkg::HostInputs::upload(&g, &gm, 2, &good, None, None).is_ok());
}

#[test]
fn fk_on_a_device_with_too_few_storage_buffers_is_refused_by_kernel_and_limit() {
    let _lock = gpu();
    let g =
        b3d_engine::Gpu::new(b3d_engine::GpuOptions { max_storage_buffers: Some(4), ..Default::default() }.with_env())
            .unwrap();
    let m = mjcf::from_str(BALL).unwrap();
    let gm = fkg::GpuModel::new(&g, &m, &ScaleMatrix::none(m.bodies.len())).unwrap();
    let host = fkg::HostInputs::upload(&g, &gm, 1, &ball_pose(), None, None).unwrap();
    let mut batch = Batch::new(&g);
    let e = match fkg::forward(&mut batch, &gm, &host.inputs()) {
        Ok(_) => panic!("FK binds 6 storage buffers; a 4-buffer device cannot run it"),
        Err(e) => e.to_string(),
    };
    assert!(
        e.contains("fk::main") && e.contains("needs 6") && e.contains("max_storage_buffers_per_shader_stage"),
        "{e}"
    );
}

mod lm {
    use super::*;
    use b3d_engine::rng::Rng;
    use b3d_ik::lm::gpu::{GpuLmError, GpuSolver};
    use b3d_ik::lm::{self, Config, IkModel, Targets};

    fn problem(ik: &IkModel) -> (Targets, lm::State) {
        let st = ik.neutral();
        (Targets::synthetic(ik, &st, 0.0, &mut Rng::new(3)).unwrap(), st)
    }

    #[test]
    fn the_gpu_solver_refuses_what_the_cpu_solver_refuses_naming_the_problem() {
        let (_lock, g) = gpu();
        let ik = IkModel::b3d99();
        let cfg = Config::cold().with_iterations(&[1, 1, 1]);
        let solver = GpuSolver::new(&g, &ik, &cfg).unwrap();
        let good = problem(&ik);
        let mut bad = good.clone();
        bad.1.qpos[3] = f64::NAN;
        let cpu = lm::solve(&ik, &cfg, &bad.0, &bad.1).unwrap_err().to_string();
        let e = solver.solve(&g, &[good.clone(), bad]).map(|_| ()).unwrap_err();
        assert!(matches!(e, GpuLmError::Problem { index: 1, .. }), "{e}");
        assert_eq!(e.to_string(), format!("problem 1: {cpu}"));
        // Finite for the f64 CPU solver, infinite in f32: refused before upload.
        let mut huge = good.clone();
        huge.1.offsets[4] = 1e300;
        let e = solver.solve(&g, &[huge]).map(|_| ()).unwrap_err().to_string();
        assert_eq!(e, "problem 0: offsets[4] = 1e300 does not fit in f32");
    }

    #[test]
    fn a_problem_larger_than_one_binding_is_refused_before_the_kernel_is_built() {
        let _lock = gpu();
        let g = b3d_engine::Gpu::new(
            b3d_engine::GpuOptions { max_binding: Some(32 * 1024), ..Default::default() }.with_env(),
        )
        .unwrap();
        let ik = IkModel::b3d99();
        let solver = GpuSolver::new(&g, &ik, &Config::cold().with_iterations(&[1, 1, 1])).unwrap();
        let e = solver.solve(&g, &[problem(&ik)]).map(|_| ()).unwrap_err().to_string();
        assert!(e.contains("LM scratch of one problem") && e.contains("32768"), "{e}");
        assert_eq!(g.pipelines_built(), 0, "refused before any kernel was compiled");
    }
}
