//! MHR rig loader and f64 CPU forward against the upstream float64 forward of the small rig
//! (`tests/fixtures/mhr/rig_small*.safetensors`, recorded with the upstream MHR code).

use std::path::PathBuf;

use b3d_engine::testing::{max_abs_diff, Fixture};
use b3d_model::mhr::{Ablation, CpuOptions, LoadOptions, MhrError, MhrRig, MhrTrace, SkelState};
use b3d_model::weights::WeightsError;
use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensors};

const TOL: f64 = 1e-8;
const BATCH: usize = 4;

fn fixture_path(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/mhr").join(name)
}

fn rig_bytes() -> Vec<u8> {
    std::fs::read(fixture_path("rig_small.safetensors")).unwrap()
}

fn rig() -> MhrRig {
    MhrRig::load(fixture_path("rig_small.safetensors"), &LoadOptions::default()).unwrap()
}

/// The io fixture (the engine's reader); its rows are checked to be the batch.
struct Io(Fixture);

impl Io {
    fn load() -> Self {
        Io(Fixture::load(fixture_path("rig_small.io.safetensors")))
    }

    /// Row `b` of a tensor whose first axis is the batch.
    fn row(&self, name: &str, b: usize) -> &[f64] {
        assert_eq!(self.0.shape(name)[0], BATCH, "{name}");
        self.0.row(name, b)
    }

    fn all(&self, name: &str) -> &[f64] {
        self.0.f64(name)
    }
}

fn traces(rig: &MhrRig, io: &Io, options: &CpuOptions) -> Vec<MhrTrace> {
    (0..BATCH)
        .map(|b| {
            rig.forward_cpu(
                io.row("identity_coeffs", b),
                io.row("model_parameters", b),
                io.row("expr_coeffs", b),
                options,
            )
            .unwrap()
        })
        .collect()
}

/// Max deviation of states from packed `[t, q, s]` rows, as (translation/scale, quaternion up to sign).
fn state_dev(states: &[SkelState], packed: &[f64]) -> (f64, f64) {
    assert_eq!(states.len() * 8, packed.len());
    let mut dt: f64 = 0.0;
    let mut dq: f64 = 0.0;
    for (s, p) in states.iter().zip(packed.chunks_exact(8)) {
        dt = dt.max(max_abs_diff(&s.t, &p[..3]));
        dt = dt.max((s.s - p[7]).abs());
        let same = (0..4).map(|k| (s.q[k] - p[3 + k]).abs()).fold(0.0, f64::max);
        let flip = (0..4).map(|k| (s.q[k] + p[3 + k]).abs()).fold(0.0, f64::max);
        dq = dq.max(same.min(flip));
    }
    (dt, dq)
}

fn check(stage: &str, dev: f64) {
    eprintln!("{stage:<28} max |Δ| = {dev:.3e}");
    assert!(dev <= TOL, "{stage}: max deviation {dev:e} > {TOL:e}");
}

fn check_per_batch(stage: &str, io: &Io, name: &str, got: impl Fn(usize) -> Vec<f64>) {
    let dev = (0..BATCH).map(|b| max_abs_diff(&got(b), io.row(name, b))).fold(0.0, f64::max);
    check(stage, dev);
}

fn check_states(stage: &str, io: &Io, name: &str, got: impl Fn(usize) -> Vec<SkelState>) {
    let (mut dt, mut dq) = (0.0f64, 0.0f64);
    for b in 0..BATCH {
        let (t, q) = state_dev(&got(b), io.row(name, b));
        dt = dt.max(t);
        dq = dq.max(q);
    }
    check(&format!("{stage} (t, s)"), dt);
    check(&format!("{stage} (q up to sign)"), dq);
}

#[test]
fn loads_small_rig() {
    let rig = rig();
    assert_eq!(rig.joints(), 20);
    assert_eq!(rig.vertices, 300);
    assert_eq!(rig.model_params, 40);
    assert_eq!((rig.identity_count, rig.expr_count), (45, 72));
    assert_eq!(rig.param_transform.len(), 140 * 40);
    assert_eq!(rig.skinning.influences.len(), 755);
    assert_eq!(rig.skinning.vertex_start.len(), 301);
    assert_eq!(rig.skinning.vertex_start[300], 755);
    assert_eq!((rig.correctives.features, rig.correctives.hidden), (108, 54));
    assert_eq!(rig.correctives.sparse.len(), 380);
    let sizes: Vec<usize> = rig.skeleton.pmi_levels.iter().map(Vec::len).collect();
    assert_eq!(sizes, [10, 11, 11, 2]);
    let kp = rig.keypoints.as_ref().unwrap();
    assert_eq!((kp.rows.len(), kp.columns), (16, 320));
    // From bytes and from a path must agree.
    let from_bytes = MhrRig::from_bytes(&rig_bytes(), "rig_small", &LoadOptions { model_params: Some(40) }).unwrap();
    assert_eq!(from_bytes.param_transform, rig.param_transform);
    assert_eq!(from_bytes.skinning.influences, rig.skinning.influences);
}

#[test]
fn rest_skeleton_state() {
    let rig = rig();
    let io = Io::load();
    let (dt, dq) = state_dev(&rig.rest_states(), io.all("rest_skel_state"));
    check("rest_skel_state (t, s)", dt);
    check("rest_skel_state (q)", dq);
    // The stored inverse bind pose inverts the rest pose (to f32 storage precision).
    let rest = rig.rest_states();
    let m = rig.skin_transforms(&rest).unwrap();
    let (dt, dq) = state_dev(&m, &SkelState::IDENTITY.packed().repeat(rig.joints()));
    assert!(dt < 1e-4 && dq < 1e-6, "rest ∘ inverse bind pose is not the identity: {dt:e} {dq:e}");
}

#[test]
fn every_stage_matches_fixture() {
    let rig = rig();
    let io = Io::load();
    let tr = traces(&rig, &io, &CpuOptions::default());
    check_per_batch("joint_params", &io, "joint_params", |b| tr[b].joint_params.clone());
    check_states("local_skel_state", &io, "local_skel_state", |b| tr[b].local_state.clone());
    check_states("skel_state", &io, "skel_state", |b| tr[b].global_state.clone());
    check_per_batch("rest_identity", &io, "rest_identity", |b| tr[b].rest_identity.clone());
    check_per_batch("rest_blendshaped", &io, "rest_blendshaped", |b| tr[b].rest_blendshaped.clone());
    check_per_batch("pose_corr_features", &io, "pose_corr_features", |b| tr[b].corr_features.clone());
    check_per_batch("pose_corr_hidden", &io, "pose_corr_hidden", |b| tr[b].corr_hidden.clone());
    check_per_batch("pose_corr_offsets", &io, "pose_corr_offsets", |b| tr[b].corr_offsets.clone());
    check_per_batch("rest_corrected", &io, "rest_corrected", |b| tr[b].rest_corrected.clone());
    check_states("skin_joint_transforms", &io, "skin_joint_transforms", |b| tr[b].skin_transforms.clone());
    check_per_batch("vertices", &io, "vertices", |b| tr[b].vertices.clone());
    check_per_batch("keypoints", &io, "keypoints", |b| tr[b].keypoints.clone().unwrap());
}

#[test]
fn level_fk_matches_serial_fk_and_fixture() {
    let rig = rig();
    let io = Io::load();
    let tr = traces(&rig, &io, &CpuOptions::default());
    let levels = |b: usize| rig.global_states_levels(&tr[b].local_state).unwrap();
    check_states("skel_state by FK levels", &io, "skel_state", levels);
    for (b, t) in tr.iter().enumerate() {
        let (dt, dq) = state_dev(&levels(b), &t.global_state.iter().flat_map(|s| s.packed()).collect::<Vec<_>>());
        assert!(dt < 1e-12 && dq < 1e-14, "levels vs serial: {dt:e} {dq:e}");
    }
}

#[test]
fn vertices_without_correctives_match_fixture() {
    let rig = rig();
    let io = Io::load();
    let tr = traces(&rig, &io, &CpuOptions { correctives: false, ..Default::default() });
    check_per_batch("vertices_no_correctives", &io, "vertices_no_correctives", |b| tr[b].vertices.clone());
    // Row 0 is the rest pose: its features are zero, so correctives must be inactive there.
    assert!(io.row("pose_corr_features", 0).iter().all(|x| x.abs() < 1e-12));
}

#[test]
fn keypoint_rows_that_are_joints() {
    let rig = rig();
    let io = Io::load();
    let tr = traces(&rig, &io, &CpuOptions::default());
    for t in &tr {
        let kp = t.keypoints.as_ref().unwrap();
        for (row, joint) in [(0, 1), (1, 11), (2, 19)] {
            let t = t.global_state[joint].t;
            assert!(max_abs_diff(&kp[3 * row..3 * row + 3], &t) < 1e-9, "keypoint {row} is joint {joint}");
        }
    }
}

/// Max vertex deviation of an ablated forward from the fixture over the posed rows.
fn ablated_dev(ablation: Ablation, correctives: bool) -> (f64, f64) {
    let rig = rig();
    let io = Io::load();
    let tr = traces(&rig, &io, &CpuOptions { correctives, ablation });
    let v = (1..BATCH).map(|b| max_abs_diff(&tr[b].vertices, io.row("vertices", b))).fold(0.0, f64::max);
    let j = (1..BATCH).map(|b| state_dev(&tr[b].global_state, io.row("skel_state", b)).0).fold(0.0, f64::max);
    (v, j)
}

#[test]
fn fixture_depends_on_scale_propagation() {
    let io = Io::load();
    let rig = rig();
    // The fixture's poses give joints with children a non-trivial scale.
    let is_parent: Vec<bool> = (0..rig.joints()).map(|j| rig.skeleton.parents.contains(&Some(j))).collect();
    let sc_max = (1..BATCH)
        .flat_map(|b| {
            let jp = io.row("joint_params", b);
            (1..rig.joints()).filter(|&j| is_parent[j]).map(move |j| jp[7 * j + 6].abs())
        })
        .fold(0.0, f64::max);
    assert!(sc_max > 0.05, "fixture has no scale to propagate ({sc_max})");
    let (v, j) = ablated_dev(Ablation { no_scale_propagation: true, ..Default::default() }, true);
    eprintln!("without scale propagation: vertices off by {v:.3e} cm, joints by {j:.3e}");
    assert!(v > 1e-2 && j > 1e-2, "removing scale propagation went unnoticed: {v:e} {j:e}");
}

#[test]
fn fixture_depends_on_prerotations() {
    let rig = rig();
    let nontrivial = rig.skeleton.prerotations.iter().filter(|q| (q[3].abs() - 1.0).abs() > 1e-6).count();
    assert!(nontrivial >= 16, "{nontrivial} non-trivial pre-rotations");
    let (v, j) = ablated_dev(Ablation { no_prerotations: true, ..Default::default() }, true);
    eprintln!("without pre-rotations: vertices off by {v:.3e} cm, joints by {j:.3e}");
    assert!(v > 1e-2 && j > 1e-2, "removing pre-rotations went unnoticed: {v:e} {j:e}");
}

#[test]
fn fixture_depends_on_correctives() {
    let io = Io::load();
    let (v, _) = ablated_dev(Ablation::default(), false);
    let offsets = (1..BATCH)
        .map(|b| io.row("pose_corr_offsets", b).iter().fold(0.0f64, |m, x| m.max(x.abs())))
        .fold(0.0, f64::max);
    eprintln!("without correctives: vertices off by {v:.3e} cm (largest offset {offsets:.3e})");
    assert!(v > 1e-2, "removing correctives went unnoticed: {v:e}");
}

#[test]
fn forward_refuses_wrong_input_lengths() {
    let rig = rig();
    let err = rig.forward_cpu(&[0.0; 45], &[0.0; 41], &[0.0; 72], &CpuOptions::default()).unwrap_err();
    assert!(matches!(err, MhrError::InputLength { input: "model_parameters", found: 41, expected: 40 }), "{err}");
    let err = rig.forward_cpu(&[0.0; 44], &[0.0; 40], &[0.0; 72], &CpuOptions::default()).unwrap_err();
    assert!(matches!(err, MhrError::InputLength { input: "identity_coeffs", .. }), "{err}");
}

// ---- broken files -------------------------------------------------------------------------

/// A tensor to write: dtype, shape, little-endian bytes.
type Owned = (Dtype, Vec<usize>, Vec<u8>);

/// The fixture rig's tensors, editable.
fn rig_tensors() -> Vec<(String, Owned)> {
    let bytes = rig_bytes();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let mut out: Vec<(String, Owned)> =
        st.tensors().into_iter().map(|(n, v)| (n, (v.dtype(), v.shape().to_vec(), v.data().to_vec()))).collect();
    out.sort_by(|a, b| a.0.cmp(&b.0));
    out
}

fn serialize(tensors: &[(String, Owned)]) -> Vec<u8> {
    let views: Vec<(String, TensorView<'_>)> =
        tensors.iter().map(|(n, (d, s, b))| (n.clone(), TensorView::new(*d, s.clone(), b).unwrap())).collect();
    safetensors::serialize(views, None).unwrap()
}

/// Writes a broken file into a temp dir and loads it through the path API.
fn load_broken(name: &str, bytes: &[u8], options: &LoadOptions) -> MhrError {
    let dir = std::env::temp_dir().join(format!("b3d-mhr-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(format!("{name}.safetensors"));
    std::fs::write(&path, bytes).unwrap();
    let err = MhrRig::load(&path, options).unwrap_err();
    let msg = err.to_string();
    eprintln!("{name}: {msg}");
    assert!(msg.contains(&path.display().to_string()), "error does not name the file: {msg}");
    std::fs::remove_file(&path).unwrap();
    err
}

fn edit<'a>(tensors: &'a mut [(String, Owned)], name: &str) -> &'a mut Owned {
    &mut tensors.iter_mut().find(|(n, _)| n == name).unwrap().1
}

#[test]
fn refuses_truncated_file() {
    let bytes = rig_bytes();
    let err = load_broken("truncated", &bytes[..bytes.len() - 100], &LoadOptions::default());
    assert!(matches!(err, MhrError::Weights(WeightsError::Format { .. })), "{err}");
    let err = load_broken("truncated_header", &bytes[..20], &LoadOptions::default());
    assert!(matches!(err, MhrError::Weights(WeightsError::Format { .. })), "{err}");
}

#[test]
fn refuses_missing_tensor() {
    let mut t = rig_tensors();
    t.retain(|(n, _)| n != "mhr.lbs_inverse_bind_pose");
    let err = load_broken("missing", &serialize(&t), &LoadOptions::default());
    let msg = err.to_string();
    assert!(matches!(err, MhrError::Weights(WeightsError::MissingTensor { .. })), "{err}");
    assert!(msg.contains("mhr.lbs_inverse_bind_pose") && msg.contains("[J=20, 8]"), "{msg}");
}

#[test]
fn refuses_wrong_shape() {
    let mut t = rig_tensors();
    let (_, shape, data) = edit(&mut t, "mhr.skel_joint_translation_offsets");
    *shape = vec![19, 3];
    data.truncate(19 * 3 * 4);
    let err = load_broken("wrong_shape", &serialize(&t), &LoadOptions::default());
    let msg = err.to_string();
    assert!(matches!(err, MhrError::Weights(WeightsError::Shape { .. })), "{err}");
    assert!(
        msg.contains("mhr.skel_joint_translation_offsets") && msg.contains("[19, 3]") && msg.contains("[J=20, 3]"),
        "{msg}"
    );
}

#[test]
fn refuses_wrong_dtype() {
    let mut t = rig_tensors();
    let (dtype, _, _) = edit(&mut t, "mhr.base_shape");
    *dtype = Dtype::I32;
    let err = load_broken("wrong_dtype", &serialize(&t), &LoadOptions::default());
    let msg = err.to_string();
    assert!(
        matches!(err, MhrError::Weights(WeightsError::Dtype { .. }))
            && msg.contains("mhr.base_shape")
            && msg.contains("F32"),
        "{msg}"
    );
}

#[test]
fn refuses_param_transform_width_mismatch() {
    // The caller's model-parameter count disagrees with the file's width.
    let err = load_broken("pt_count", &rig_bytes(), &LoadOptions { model_params: Some(41) });
    let msg = err.to_string();
    assert!(matches!(err, MhrError::Weights(WeightsError::Shape { .. })), "{err}");
    assert!(msg.contains("mhr.param_transform") && msg.contains("[140, 85]") && msg.contains("N + I=86"), "{msg}");

    // A transform one column narrower: inferred N = 39 would push model parameter 39 into the
    // identity columns, which must be refused rather than silently dropped.
    let mut t = rig_tensors();
    let (_, shape, data) = edit(&mut t, "mhr.param_transform");
    let narrow: Vec<u8> = data.chunks_exact(85 * 4).flat_map(|row| row[..84 * 4].to_vec()).collect();
    *shape = vec![140, 84];
    *data = narrow;
    let bytes = serialize(&t);
    let err = load_broken("pt_narrow", &bytes, &LoadOptions::default());
    assert!(
        matches!(err, MhrError::Weights(WeightsError::Invalid { ref tensor, .. }) if tensor == "mhr.param_transform"),
        "{err}"
    );
    assert!(err.to_string().contains("width does not match the model-parameter count"), "{err}");
    let err = load_broken("pt_narrow_explicit", &bytes, &LoadOptions { model_params: Some(40) });
    assert!(err.to_string().contains("[140, 84]") && err.to_string().contains("N + I=85"), "{err}");
}

#[test]
fn refuses_inconsistent_fk_plan_and_indices() {
    // A prefix-multiplication pair pointing at the wrong ancestor would silently break FK.
    let mut t = rig_tensors();
    let (_, _, data) = edit(&mut t, "mhr.skel_pmi");
    let n = data.len() / 16;
    let mut pmi: Vec<i64> = data.chunks_exact(8).map(|b| i64::from_le_bytes(b.try_into().unwrap())).collect();
    pmi[n] = (pmi[n] + 1) % 20;
    *data = pmi.iter().flat_map(|x| x.to_le_bytes()).collect();
    let err = load_broken("bad_pmi", &serialize(&t), &LoadOptions::default());
    assert!(
        matches!(err, MhrError::Weights(WeightsError::Invalid { ref tensor, .. }) if tensor == "mhr.skel_pmi"),
        "{err}"
    );

    let mut t = rig_tensors();
    let (_, _, data) = edit(&mut t, "mhr.lbs_skin_indices");
    data[..4].copy_from_slice(&20i32.to_le_bytes());
    let err = load_broken("bad_skin_joint", &serialize(&t), &LoadOptions::default());
    assert!(err.to_string().contains("mhr.lbs_skin_indices") && err.to_string().contains("0..20"), "{err}");
}

#[test]
fn loads_f16_storage() {
    // Half-precision storage is accepted and widened.
    let mut t = rig_tensors();
    let (dtype, _, data) = edit(&mut t, "mhr.base_shape");
    let halves: Vec<u8> = data
        .chunks_exact(4)
        .flat_map(|b| half::f16::from_f32(f32::from_le_bytes(b.try_into().unwrap())).to_le_bytes())
        .collect();
    *dtype = Dtype::F16;
    *data = halves;
    let rig16 = MhrRig::from_bytes(&serialize(&t), "f16", &LoadOptions::default()).unwrap();
    let dev = rig16
        .base_shape
        .iter()
        .zip(&rig().base_shape)
        .map(|(a, b)| (a - b).abs() / b.abs().max(1.0))
        .fold(0.0f32, f32::max);
    assert!(dev < 1e-3, "{dev}");
}

#[test]
fn keypoint_regressor_from_its_own_tensor() {
    let rig = rig();
    let reg =
        b3d_model::mhr::KeypointRegressor::from_bytes(&rig_bytes(), "rig_small", "aux.keypoint_regressor", 300, 20)
            .unwrap();
    assert_eq!(reg.rows, rig.keypoints.as_ref().unwrap().rows);
    let err =
        b3d_model::mhr::KeypointRegressor::from_bytes(&rig_bytes(), "rig_small", "aux.keypoint_regressor", 300, 21)
            .unwrap_err();
    assert!(err.to_string().contains("[R, V + J=321]"), "{err}");
}

#[test]
fn camera_metres_flip_y_and_z() {
    let m = b3d_model::mhr::cpu::to_camera_metres(&[100.0, 50.0, -20.0]);
    assert_eq!(m, [1.0, -0.5, 0.2]);
}

#[test]
fn stage_functions_refuse_wrong_lengths() {
    let rig = rig();
    let err = rig.local_states(&[0.0; 139], Ablation::default()).unwrap_err();
    assert!(matches!(err, MhrError::InputLength { input: "joint_params", found: 139, expected: 140 }), "{err}");
    let err = rig.skin(&rig.rest_states(), &[0.0; 3]).unwrap_err();
    assert!(matches!(err, MhrError::InputLength { expected: 900, .. }), "{err}");
}
