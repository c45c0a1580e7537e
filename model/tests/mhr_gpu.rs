//! MHR rig GPU forward (f32) against the upstream float64 forward of the small rig
//! (`tests/fixtures/mhr/rig_small*.safetensors`), stage by stage, plus the pieces that must each
//! matter (scale propagation, pre-rotations, correctives), the keypoint-only vertex subset, the
//! camera-frame outputs and the WebGPU default limits.

use std::path::PathBuf;

use b3d_engine::testing::{gpu, max_abs_diff, Fixture};
use b3d_engine::{Batch, Gpu, GpuOptions, LimitsRequest, Tensor};
use b3d_model::mhr::{
    to_camera_metres, Ablation, ForwardOptions, GpuRig, LoadOptions, MhrError, MhrInputs, MhrOutputs, MhrRig,
    UploadOptions, VertexSet,
};

/// Vertices and keypoints in cm (the acceptance bound; the fixture's own f32 run is ~5e-5 off).
const TOL_CM: f64 = 2e-4;
const BATCH: usize = 4;

fn fixture_path(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/mhr").join(name)
}

fn rig() -> MhrRig {
    MhrRig::load(fixture_path("rig_small.safetensors"), &LoadOptions::default()).unwrap()
}

/// An io fixture (the engine's reader) and its batch, the rows of `model_parameters`.
struct Io {
    fx: Fixture,
    batch: usize,
}

impl Io {
    fn load() -> Self {
        Self::load_file("rig_small.io.safetensors")
    }

    fn load_file(name: &str) -> Self {
        let fx = Fixture::load(fixture_path(name));
        let batch = fx.shape("model_parameters")[0];
        Io { fx, batch }
    }

    fn row(&self, name: &str, b: usize) -> &[f64] {
        assert_eq!(self.fx.shape(name)[0], self.batch, "{name}");
        self.fx.row(name, b)
    }

    /// Rows `rows` of a batch-first tensor, stacked.
    fn rows(&self, name: &str, rows: &[usize]) -> Vec<f64> {
        rows.iter().flat_map(|&b| self.row(name, b).to_vec()).collect()
    }
}

fn f32s(x: &[f64]) -> Vec<f32> {
    x.iter().map(|&v| v as f32).collect()
}

fn read(t: &Tensor) -> Vec<f64> {
    t.read_f32().unwrap().into_iter().map(f64::from).collect()
}

/// (translation/scale, quaternion up to sign) deviation of packed `[t, q, s]` rows.
fn state_dev(got: &[f64], want: &[f64]) -> (f64, f64) {
    assert_eq!(got.len(), want.len());
    let (mut dt, mut dq) = (0.0f64, 0.0f64);
    for (g, w) in got.chunks_exact(8).zip(want.chunks_exact(8)) {
        dt = dt.max(max_abs_diff(&g[..3], &w[..3])).max((g[7] - w[7]).abs());
        let same = (3..7).map(|k| (g[k] - w[k]).abs()).fold(0.0, f64::max);
        let flip = (3..7).map(|k| (g[k] + w[k]).abs()).fold(0.0, f64::max);
        dq = dq.max(same.min(flip));
    }
    (dt, dq)
}

fn check(stage: &str, dev: f64, tol: f64) {
    eprintln!("{stage:<32} max |Δ| = {dev:.3e} (tol {tol:.0e})");
    assert!(dev <= tol, "{stage}: max deviation {dev:e} > {tol:e}");
}

/// Runs the forward on fixture rows `rows` (repeats allowed, so any batch size can be built).
fn run(gpu: &Gpu, grig: &GpuRig, io: &Io, rows: &[usize], options: &ForwardOptions) -> MhrOutputs {
    let b = rows.len();
    let id = Tensor::from_f32(gpu, &[b, 45], &f32s(&io.rows("identity_coeffs", rows))).unwrap();
    let mp = Tensor::from_f32(gpu, &[b, 40], &f32s(&io.rows("model_parameters", rows))).unwrap();
    let ex = Tensor::from_f32(gpu, &[b, 72], &f32s(&io.rows("expr_coeffs", rows))).unwrap();
    let mut bt = Batch::new(gpu);
    let out = grig.forward(&mut bt, &MhrInputs { identity: &id, model_params: &mp, expr: Some(&ex) }, options).unwrap();
    bt.submit();
    out
}

/// Max deviation of the posed vertices and joints of fixture rows 1.. (row 0 is the rest pose).
fn posed_dev(out: &MhrOutputs, io: &Io) -> (f64, f64) {
    let v = read(&out.vertices);
    let g = read(&out.skel_state);
    let posed = |name: &str, got: &[f64]| {
        let n = got.len() / BATCH;
        max_abs_diff(&got[n..], &io.rows(name, &[1, 2, 3]))
    };
    (posed("vertices", &v), state_dev(&g[g.len() / BATCH..], &io.rows("skel_state", &[1, 2, 3])).0)
}

#[test]
fn every_stage_matches_fixture_in_f32() {
    let (_g, gpu) = gpu();
    let rig = rig();
    let io = Io::load();
    let grig = GpuRig::upload(&gpu, &rig, &UploadOptions::default()).unwrap();
    assert_eq!((grig.vertex_ids().len(), grig.keypoint_rows()), (300, 16));
    let all = [0, 1, 2, 3];
    let out = run(&gpu, &grig, &io, &all, &ForwardOptions { trace: true, camera: true, ..Default::default() });
    let want = |n: &str| io.rows(n, &all);
    check("joint_params", max_abs_diff(&read(&out.joint_params), &want("joint_params")), 1e-5);
    let (dt, dq) = state_dev(&read(&out.local_state), &want("local_skel_state"));
    check("local_skel_state (t, s)", dt, 1e-5);
    check("local_skel_state (q up to sign)", dq, 1e-6);
    let (dt, dq) = state_dev(&read(&out.skel_state), &want("skel_state"));
    check("skel_state (t, s)", dt, 1e-4);
    check("skel_state (q up to sign)", dq, 1e-6);
    check("rest_identity", max_abs_diff(&read(&out.rest_identity), &want("rest_identity")), 1e-4);
    check("rest_blendshaped", max_abs_diff(&read(&out.rest_blendshaped), &want("rest_blendshaped")), 1e-4);
    check("pose_corr_features", max_abs_diff(&read(&out.corr_features), &want("pose_corr_features")), 1e-6);
    check("pose_corr_hidden", max_abs_diff(&read(out.corr_hidden.as_ref().unwrap()), &want("pose_corr_hidden")), 1e-5);
    // The GPU leaves the offsets transposed, [3V, B].
    let off_t = read(out.corr_offsets.as_ref().unwrap());
    let off: Vec<f64> =
        (0..BATCH).flat_map(|b| (0..900).map(move |r| (b, r))).map(|(b, r)| off_t[r * BATCH + b]).collect();
    check("pose_corr_offsets", max_abs_diff(&off, &want("pose_corr_offsets")), 1e-5);
    check("rest_corrected", max_abs_diff(&read(out.rest_corrected.as_ref().unwrap()), &want("rest_corrected")), 1e-4);
    let (dt, dq) = state_dev(&read(&out.skin_transforms), &want("skin_joint_transforms"));
    // `G.t + G.s·R·ibp.t` cancels two ~100 cm terms, so its f32 error is the vertices' scale.
    check("skin_joint_transforms (t, s)", dt, TOL_CM);
    check("skin_joint_transforms (q)", dq, 1e-6);
    let v = read(&out.vertices);
    check("vertices (cm)", max_abs_diff(&v, &want("vertices")), TOL_CM);
    let kp = read(out.keypoints.as_ref().unwrap());
    check("keypoints (cm)", max_abs_diff(&kp, &want("keypoints")), TOL_CM);

    // Metres in SAM-3D-Body's camera axes.
    let cam = out.camera.as_ref().unwrap();
    check(
        "camera vertices (m)",
        max_abs_diff(&read(&cam.vertices), &to_camera_metres(&want("vertices"))),
        TOL_CM / 100.0,
    );
    check(
        "camera keypoints (m)",
        max_abs_diff(&read(cam.keypoints.as_ref().unwrap()), &to_camera_metres(&want("keypoints"))),
        TOL_CM / 100.0,
    );
    let joints_cm: Vec<f64> = want("skel_state").chunks_exact(8).flat_map(|s| s[..3].to_vec()).collect();
    check("camera joints (m)", max_abs_diff(&read(&cam.joints), &to_camera_metres(&joints_cm)), TOL_CM / 100.0);
    let cv = read(&cam.vertices);
    assert!(
        (cv[1] + v[1] / 100.0).abs() < 2e-7 && (cv[0] - v[0] / 100.0).abs() < 2e-7 && v[1].abs() > 1e-3,
        "y is negated, x is not"
    );
}

#[test]
fn vertices_without_correctives_match_fixture() {
    let (_g, gpu) = gpu();
    let io = Io::load();
    let grig = GpuRig::upload(&gpu, &rig(), &UploadOptions::default()).unwrap();
    let all = [0, 1, 2, 3];
    let out = run(&gpu, &grig, &io, &all, &ForwardOptions { correctives: false, trace: true, ..Default::default() });
    assert!(out.corr_offsets.is_none() && out.corr_hidden.is_none());
    assert_eq!(
        read(out.rest_corrected.as_ref().unwrap()),
        read(&out.rest_blendshaped),
        "without correctives the skinning input is the blendshaped rest"
    );
    check(
        "vertices_no_correctives",
        max_abs_diff(&read(&out.vertices), &io.rows("vertices_no_correctives", &all)),
        TOL_CM,
    );
}

#[test]
fn batch_of_one_seven_and_sixty_five() {
    let (_g, gpu) = gpu();
    let io = Io::load();
    let grig = GpuRig::upload(&gpu, &rig(), &UploadOptions::default()).unwrap();
    // 65 rows take the matmuls' default tiles (the small batches get narrow ones).
    let many: Vec<usize> = (0..65).map(|i| (i * 7 + 1) % 4).collect();
    for rows in [&[2usize][..], &[3, 1, 0, 2, 2, 1, 3][..], &many[..]] {
        let out = run(&gpu, &grig, &io, rows, &ForwardOptions::default());
        check(
            &format!("vertices, batch {}", rows.len()),
            max_abs_diff(&read(&out.vertices), &io.rows("vertices", rows)),
            TOL_CM,
        );
        check(
            &format!("keypoints, batch {}", rows.len()),
            max_abs_diff(&read(out.keypoints.as_ref().unwrap()), &io.rows("keypoints", rows)),
            TOL_CM,
        );
        let (dt, dq) = state_dev(&read(&out.skel_state), &io.rows("skel_state", rows));
        check(&format!("skel_state, batch {}", rows.len()), dt.max(dq), 1e-4);
    }
}

/// The GPU path must fail the fixture when a piece is removed, and pass it when it is kept.
fn ablated(ablation: Ablation, correctives: bool) -> (f64, f64) {
    let (_g, gpu) = gpu();
    let io = Io::load();
    let grig = GpuRig::upload(&gpu, &rig(), &UploadOptions::default()).unwrap();
    let out = run(&gpu, &grig, &io, &[0, 1, 2, 3], &ForwardOptions { correctives, ablation, ..Default::default() });
    posed_dev(&out, &io)
}

#[test]
fn gpu_forward_depends_on_scale_propagation() {
    let (v0, j0) = ablated(Ablation::default(), true);
    assert!(v0 <= TOL_CM && j0 <= 1e-4, "{v0:e} {j0:e}");
    let (v, j) = ablated(Ablation { no_scale_propagation: true, ..Default::default() }, true);
    eprintln!("GPU without scale propagation: vertices off by {v:.3e} cm, joints by {j:.3e}");
    assert!(v > 1e-2 && j > 1e-2, "removing scale propagation went unnoticed: {v:e} {j:e}");
}

#[test]
fn gpu_forward_depends_on_prerotations() {
    let (v, j) = ablated(Ablation { no_prerotations: true, ..Default::default() }, true);
    eprintln!("GPU without pre-rotations: vertices off by {v:.3e} cm, joints by {j:.3e}");
    assert!(v > 1e-2 && j > 1e-2, "removing pre-rotations went unnoticed: {v:e} {j:e}");
}

#[test]
fn gpu_forward_depends_on_correctives() {
    let (v, j) = ablated(Ablation::default(), false);
    eprintln!("GPU without correctives: vertices off by {v:.3e} cm (joints {j:.3e})");
    assert!(v > 1e-2, "removing correctives went unnoticed: {v:e}");
    assert!(j <= 1e-4, "correctives must not move joints: {j:e}");
}

#[test]
fn shared_identity_row_and_absent_expression() {
    let (_g, gpu) = gpu();
    let io = Io::load();
    let grig = GpuRig::upload(&gpu, &rig(), &UploadOptions::default()).unwrap();
    // One identity row for a batch of three, expressions as zeros or left out.
    let id = f32s(io.row("identity_coeffs", 1));
    let mp = f32s(&io.rows("model_parameters", &[1, 2, 3]));
    let tid1 = Tensor::from_f32(&gpu, &[1, 45], &id).unwrap();
    let tid3 = Tensor::from_f32(&gpu, &[3, 45], &id.repeat(3)).unwrap();
    let tmp = Tensor::from_f32(&gpu, &[3, 40], &mp).unwrap();
    let zeros = Tensor::from_f32(&gpu, &[3, 72], &[0.0; 3 * 72]).unwrap();
    let mut bt = Batch::new(&gpu);
    let o = ForwardOptions::default();
    let shared = grig.forward(&mut bt, &MhrInputs { identity: &tid1, model_params: &tmp, expr: None }, &o).unwrap();
    let full =
        grig.forward(&mut bt, &MhrInputs { identity: &tid3, model_params: &tmp, expr: Some(&zeros) }, &o).unwrap();
    bt.submit();
    assert_eq!(shared.rest_blendshaped.shape()[0], 1);
    check("shared identity vs repeated", max_abs_diff(&read(&shared.vertices), &read(&full.vertices)), 1e-5);
    // And against the f64 CPU forward of the same inputs.
    let r = rig();
    let cpu: Vec<f64> = (0..3)
        .flat_map(|b| {
            let mpb: Vec<f64> = mp[b * 40..(b + 1) * 40].iter().map(|&x| x as f64).collect();
            let idb: Vec<f64> = id.iter().map(|&x| x as f64).collect();
            r.forward_cpu(&idb, &mpb, &[0.0; 72], &Default::default()).unwrap().vertices
        })
        .collect();
    check("shared identity vs CPU f64", max_abs_diff(&read(&shared.vertices), &cpu), TOL_CM);
}

#[test]
fn keypoint_support_subset_gives_the_same_keypoints() {
    let (_g, gpu) = gpu();
    let io = Io::load();
    let rig = rig();
    let sub =
        GpuRig::upload(&gpu, &rig, &UploadOptions { vertices: VertexSet::KeypointSupport, keypoint_rows: Some(10) })
            .unwrap();
    let n = sub.vertex_ids().len();
    assert!(n > 0 && n < rig.vertices, "subset of {n} vertices");
    let all = [0, 1, 2, 3];
    let out = run(&gpu, &sub, &io, &all, &ForwardOptions::default());
    let kp = read(out.keypoints.as_ref().unwrap());
    let want: Vec<f64> = all.iter().flat_map(|&b| io.row("keypoints", b)[..30].to_vec()).collect();
    check("subset keypoints (10 rows)", max_abs_diff(&kp, &want), TOL_CM);
    let v = read(&out.vertices);
    let mut want_v = Vec::new();
    for &b in &all {
        for &i in sub.vertex_ids() {
            want_v.extend_from_slice(&io.row("vertices", b)[3 * i as usize..3 * i as usize + 3]);
        }
    }
    check("subset vertices", max_abs_diff(&v, &want_v), TOL_CM);
}

#[test]
fn runs_within_webgpu_default_limits() {
    let (_g, _) = gpu();
    let web =
        Gpu::new(GpuOptions { limits: LimitsRequest::WebGpuDefaults, ..GpuOptions::default().with_env() }).unwrap();
    assert!(web.limits().max_storage_buffers_per_shader_stage <= 8);
    let io = Io::load();
    let grig = GpuRig::upload(&web, &rig(), &UploadOptions::default()).unwrap();
    let out = run(&web, &grig, &io, &[0, 1, 2, 3], &ForwardOptions { trace: true, camera: true, ..Default::default() });
    check(
        "vertices at WebGPU default limits",
        max_abs_diff(&read(&out.vertices), &io.rows("vertices", &[0, 1, 2, 3])),
        TOL_CM,
    );
}

#[test]
fn forward_refuses_wrong_inputs() {
    let (_g, gpu) = gpu();
    let grig = GpuRig::upload(&gpu, &rig(), &UploadOptions::default()).unwrap();
    let id = Tensor::from_f32(&gpu, &[2, 45], &[0.0; 90]).unwrap();
    let bad_mp = Tensor::from_f32(&gpu, &[2, 41], &[0.0; 82]).unwrap();
    let mp = Tensor::from_f32(&gpu, &[2, 40], &[0.0; 80]).unwrap();
    let bad_id = Tensor::from_f32(&gpu, &[3, 45], &[0.0; 135]).unwrap();
    let mut bt = Batch::new(&gpu);
    let o = ForwardOptions::default();
    let err = grig.forward(&mut bt, &MhrInputs { identity: &id, model_params: &bad_mp, expr: None }, &o).unwrap_err();
    assert!(
        matches!(err, MhrError::InputShape { input: "model_params", .. }) && err.to_string().contains("[2, 40]"),
        "{err}"
    );
    let err = grig.forward(&mut bt, &MhrInputs { identity: &bad_id, model_params: &mp, expr: None }, &o).unwrap_err();
    assert!(err.to_string().contains("identity") && err.to_string().contains("[1 or 2, 45]"), "{err}");
    let err = grig.forward(&mut bt, &MhrInputs { identity: &id, model_params: &mp, expr: Some(&id) }, &o).unwrap_err();
    assert!(err.to_string().contains("expr") && err.to_string().contains("[2, 72]"), "{err}");
}

/// Our own fixtures (tools/fixtures/mhr.py, rigs in our layout): the f64 CPU forward to 1e-8 and
/// the GPU forward to the f32 bounds, at every stage.
#[test]
fn own_fixtures_in_our_layout_cpu_and_gpu() {
    let (_g, gpu) = gpu();
    for case in ["synth_deep", "synth_star"] {
        let rig = MhrRig::load(fixture_path(&format!("{case}.safetensors")), &LoadOptions::default()).unwrap();
        let io = Io::load_file(&format!("{case}.io.safetensors"));
        let (b, n, i, e) = (io.batch, rig.model_params, rig.identity_count, rig.expr_count);
        let rows: Vec<usize> = (0..b).collect();
        // CPU f64.
        let (mut dv, mut dk, mut ds) = (0.0f64, 0.0f64, 0.0f64);
        for r in 0..b {
            let tr = rig
                .forward_cpu(
                    io.row("identity_coeffs", r),
                    io.row("model_parameters", r),
                    io.row("expr_coeffs", r),
                    &Default::default(),
                )
                .unwrap();
            dv = dv
                .max(max_abs_diff(&tr.vertices, io.row("vertices", r)))
                .max(max_abs_diff(&tr.corr_offsets, io.row("pose_corr_offsets", r)));
            dk = dk.max(max_abs_diff(tr.keypoints.as_ref().unwrap(), io.row("keypoints", r)));
            let packed: Vec<f64> = tr.global_state.iter().flat_map(|s| s.packed()).collect();
            let (t, q) = state_dev(&packed, io.row("skel_state", r));
            ds = ds.max(t).max(q);
        }
        check(&format!("{case} CPU f64 vertices/offsets"), dv, 1e-8);
        check(&format!("{case} CPU f64 keypoints"), dk, 1e-8);
        check(&format!("{case} CPU f64 skel_state"), ds, 1e-8);
        // GPU f32, with the identity shared as one row when the fixture repeats it.
        let ids = io.rows("identity_coeffs", &rows);
        let shared = (1..b).all(|r| io.row("identity_coeffs", r) == io.row("identity_coeffs", 0));
        let id = if shared {
            Tensor::from_f32(&gpu, &[1, i], &f32s(io.row("identity_coeffs", 0))).unwrap()
        } else {
            Tensor::from_f32(&gpu, &[b, i], &f32s(&ids)).unwrap()
        };
        let mp = Tensor::from_f32(&gpu, &[b, n], &f32s(&io.rows("model_parameters", &rows))).unwrap();
        let ex = Tensor::from_f32(&gpu, &[b, e], &f32s(&io.rows("expr_coeffs", &rows))).unwrap();
        let grig = GpuRig::upload(&gpu, &rig, &UploadOptions::default()).unwrap();
        let mut bt = Batch::new(&gpu);
        let out = grig
            .forward(
                &mut bt,
                &MhrInputs { identity: &id, model_params: &mp, expr: Some(&ex) },
                &ForwardOptions::default(),
            )
            .unwrap();
        let nsp = grig
            .forward(
                &mut bt,
                &MhrInputs { identity: &id, model_params: &mp, expr: Some(&ex) },
                &ForwardOptions {
                    ablation: Ablation { no_scale_propagation: true, ..Default::default() },
                    ..Default::default()
                },
            )
            .unwrap();
        bt.submit();
        check(
            &format!("{case} GPU vertices (cm)"),
            max_abs_diff(&read(&out.vertices), &io.rows("vertices", &rows)),
            TOL_CM,
        );
        check(
            &format!("{case} GPU keypoints (cm)"),
            max_abs_diff(&read(out.keypoints.as_ref().unwrap()), &io.rows("keypoints", &rows)),
            TOL_CM,
        );
        let (t, q) = state_dev(&read(&out.skel_state), &io.rows("skel_state", &rows));
        check(&format!("{case} GPU skel_state (t, s)"), t, 1e-4);
        check(&format!("{case} GPU skel_state (q)"), q, 1e-6);
        let dv = max_abs_diff(&read(&nsp.vertices), &io.rows("vertices", &rows));
        eprintln!("{case} GPU without scale propagation: vertices off by {dv:.3e} cm");
        assert!(dv > 1e-1, "{case}: removing scale propagation went unnoticed ({dv:e})");
    }
}
