//! Each kernel against its reference at awkward sizes, and the packing options.

use super::*;
use b3d_engine::rng::Rng;

use crate::mhr::synth::{random_rig, uniform_vec, SynthSpec};
use b3d_engine::testing::{assert_close, gpu};

fn up_f32(gpu: &Gpu, shape: &[usize], d: &[f32]) -> Tensor {
    Tensor::from_f32(gpu, shape, d).unwrap()
}

#[test]
fn sparse_rows_match_reference_at_awkward_sizes() {
    let (_g, gpu) = gpu();
    let mut rng = Rng::new(5);
    for &(rows, cols, batch) in &[(1usize, 1usize, 1usize), (7, 3, 7), (29, 13, 2), (140, 40, 5)] {
        let csr = Csr::from_rows(
            "t",
            (0..rows).map(|r| {
                (0..(r % 4)).map(|_| (rng.below(cols), rng.uniform_f64_as_f32(-1.0, 1.0))).collect::<Vec<_>>()
            }),
        )
        .unwrap();
        let x = uniform_vec(&mut rng, batch * cols, -2.0, 2.0);
        for relu in [false, true] {
            let mut bt = Batch::new(&gpu);
            let tx = up_f32(&gpu, &[batch, cols], &x);
            let (tp, te) = (
                Tensor::from_u32(&gpu, &[csr.ptr.len()], &csr.ptr).unwrap(),
                Tensor::from_u32(&gpu, &[csr.ent.len()], &csr.ent).unwrap(),
            );
            let y = record_sparse(&mut bt, &tx, &tp, &te, rows, relu).unwrap();
            bt.submit();
            let want = reference::sparse_rows(&csr, &x, cols, batch, relu);
            assert_close(
                &format!("sparse {rows}x{cols} b{batch} relu {relu}"),
                &y.read_f32().unwrap(),
                &want,
                1e-6,
                1e-5,
            );
        }
    }
}

/// Every kernel of one small random rig against its reference, with the rig's own inputs.
fn kernels_on(spec: SynthSpec, seed: u64, batch: usize, ablation: Ablation) {
    let (_g, gpu) = gpu();
    let rig = random_rig(&spec, seed);
    let p = PackedRig::new(&rig, &UploadOptions::default()).unwrap();
    let grig = GpuRig::upload_packed(&gpu, &p).unwrap();
    let mut rng = Rng::new(seed + 100);
    let j = rig.joints();
    let jp = uniform_vec(&mut rng, batch * 7 * j, -0.8, 0.8);
    let nv = p.vertices();
    let rest = uniform_vec(&mut rng, batch * 3 * nv, -50.0, 50.0);
    let corr = uniform_vec(&mut rng, 3 * nv * batch, -1.0, 1.0);

    let mut bt = Batch::new(&gpu);
    let tjp = up_f32(&gpu, &[batch, 7 * j], &jp);
    let sk = record_skeleton(&mut bt, &tjp, &grig.skeleton, &grig.parents, j, ablation).unwrap();
    let trest = up_f32(&gpu, &[batch, 3 * nv], &rest);
    let tcorr = up_f32(&gpu, &[3 * nv, batch], &corr);
    let (verts, restc) = record_skin(
        &mut bt,
        &SkinArgs {
            rest: &trest,
            rest_stride: 3 * nv,
            corr: Some(&tcorr),
            ptr: &grig.skin_ptr,
            ent: &grig.skin_ent,
            xf: &sk.skin,
            verts: nv,
            joints: j,
            batch,
            write_rest: true,
        },
    )
    .unwrap();
    let (kp_ptr, kp_ent) = grig.keypoints.as_ref().unwrap();
    let kp = record_keypoints(&mut bt, &verts, &sk.global, kp_ptr, kp_ent, grig.keypoint_rows, nv, j, batch).unwrap();
    let cam = record_camera(&mut bt, &sk.global, 8, batch * j).unwrap();
    bt.submit();

    let [local, global, skin, feats] = reference::skeleton(&p.skeleton, &p.parents, &jp, batch, ablation);
    let what = format!("J={j} V={nv} B={batch} {ablation:?}");
    // f32 FK loses about one rounding of the largest translation per chain level.
    let fk_tol = |w: &[f32]| 1e-5 + 2e-7 * j as f32 * w.iter().fold(0.0f32, |m, x| m.max(x.abs()));
    assert_close(&format!("local {what}"), &sk.local.read_f32().unwrap(), &local, 1e-5, 1e-5);
    assert_close(&format!("global {what}"), &sk.global.read_f32().unwrap(), &global, fk_tol(&global), 1e-5);
    assert_close(&format!("skin xf {what}"), &sk.skin.read_f32().unwrap(), &skin, fk_tol(&skin), 1e-5);
    assert_close(&format!("features {what}"), &sk.features.read_f32().unwrap(), &feats, 1e-6, 1e-5);
    // Downstream kernels get the GPU's own transforms, so each is checked in isolation.
    let gxf = sk.skin.read_f32().unwrap();
    let gglob = sk.global.read_f32().unwrap();
    let (v_ref, rc_ref) = reference::skin(&p.skin, &gxf, &rest, 3 * nv, Some(&corr), j, batch);
    assert_close(&format!("skin {what}"), &verts.read_f32().unwrap(), &v_ref, 1e-4, 1e-5);
    assert_close(&format!("rest corrected {what}"), &restc.unwrap().read_f32().unwrap(), &rc_ref, 1e-5, 1e-6);
    let gv = verts.read_f32().unwrap();
    let kp_ref = reference::keypoints(p.keypoints.as_ref().unwrap(), &gv, &gglob, nv, j, batch);
    assert_close(&format!("keypoints {what}"), &kp.read_f32().unwrap(), &kp_ref, 1e-4, 1e-5);
    assert_close(
        &format!("camera {what}"),
        &cam.read_f32().unwrap(),
        &reference::camera(&gglob, 8, batch * j),
        0.0,
        0.0,
    );
}

#[test]
fn rig_kernels_match_reference_at_awkward_sizes() {
    kernels_on(SynthSpec::TINY, 1, 1, Ablation::default());
    kernels_on(SynthSpec { joints: 3, vertices: 1, keypoint_rows: 1, ..SynthSpec::TINY }, 2, 7, Ablation::default());
    kernels_on(SynthSpec { joints: 31, vertices: 67, parent_span: 1, ..SynthSpec::TINY }, 3, 3, Ablation::default());
    // The test-only switches reach the kernel.
    kernels_on(SynthSpec::TINY, 4, 2, Ablation { no_prerotations: true, no_scale_propagation: false });
    kernels_on(SynthSpec::TINY, 5, 2, Ablation { no_prerotations: false, no_scale_propagation: true });
}

#[test]
fn skin_shares_one_rest_row_and_skips_correctives() {
    let (_g, gpu) = gpu();
    let rig = random_rig(&SynthSpec { vertices: 9, ..SynthSpec::TINY }, 8);
    let p = PackedRig::new(&rig, &UploadOptions::default()).unwrap();
    let grig = GpuRig::upload_packed(&gpu, &p).unwrap();
    let (j, nv, batch) = (rig.joints(), p.vertices(), 3);
    let mut rng = Rng::new(9);
    let xf: Vec<f32> = (0..batch * j)
        .flat_map(|_| {
            let q = [
                rng.uniform_f64_as_f32(-1.0, 1.0),
                rng.uniform_f64_as_f32(-1.0, 1.0),
                rng.uniform_f64_as_f32(-1.0, 1.0),
                1.0f32,
            ];
            let n = q.iter().map(|x| x * x).sum::<f32>().sqrt();
            [
                rng.uniform_f64_as_f32(-5.0, 5.0),
                rng.uniform_f64_as_f32(-5.0, 5.0),
                rng.uniform_f64_as_f32(-5.0, 5.0),
                q[0] / n,
                q[1] / n,
                q[2] / n,
                q[3] / n,
                rng.uniform_f64_as_f32(0.5, 2.0),
            ]
        })
        .collect();
    let rest = uniform_vec(&mut rng, 3 * nv, -30.0, 30.0);
    let mut bt = Batch::new(&gpu);
    let txf = up_f32(&gpu, &[batch, j, 8], &xf);
    let trest = up_f32(&gpu, &[1, 3 * nv], &rest);
    let (verts, none) = record_skin(
        &mut bt,
        &SkinArgs {
            rest: &trest,
            rest_stride: 0,
            corr: None,
            ptr: &grig.skin_ptr,
            ent: &grig.skin_ent,
            xf: &txf,
            verts: nv,
            joints: j,
            batch,
            write_rest: false,
        },
    )
    .unwrap();
    bt.submit();
    assert!(none.is_none());
    let (want, _) = reference::skin(&p.skin, &xf, &rest, 0, None, j, batch);
    assert_close("shared rest, no correctives", &verts.read_f32().unwrap(), &want, 1e-4, 1e-5);
}

#[test]
fn keypoint_support_packs_only_the_needed_vertices() {
    let rig = random_rig(&SynthSpec { vertices: 50, keypoint_rows: 6, ..SynthSpec::TINY }, 11);
    let reg = rig.keypoints.as_ref().unwrap();
    let p =
        PackedRig::new(&rig, &UploadOptions { vertices: VertexSet::KeypointSupport, keypoint_rows: Some(4) }).unwrap();
    let mut want: Vec<u32> = reg.rows[..4].iter().flatten().filter(|(c, _)| *c < 50).map(|(c, _)| *c as u32).collect();
    want.sort_unstable();
    want.dedup();
    assert_eq!(p.vertex_ids, want);
    assert_eq!(p.corr_dense.len(), 3 * want.len() * rig.correctives.hidden);
    assert_eq!(p.keypoints.as_ref().unwrap().rows(), 4);
    // Remapped columns point at the same vertex or joint.
    for r in 0..4 {
        for ((c, w), &(c0, w0)) in p.keypoints.as_ref().unwrap().row(r).zip(&reg.rows[r]) {
            assert_eq!(w, w0);
            if c0 < 50 {
                assert_eq!(p.vertex_ids[c], c0 as u32);
            } else {
                assert_eq!(c - p.vertices(), c0 - 50);
            }
        }
    }
    let err = PackedRig::new(&rig, &UploadOptions { keypoint_rows: Some(7), ..Default::default() }).unwrap_err();
    assert!(err.to_string().contains("7 keypoint rows"), "{err}");
    let mut bare = rig.clone();
    bare.keypoints = None;
    let err = PackedRig::new(&bare, &UploadOptions { vertices: VertexSet::KeypointSupport, keypoint_rows: None })
        .unwrap_err();
    assert!(err.to_string().contains("keypoint regressor"), "{err}");
}

#[test]
fn dense_correctives_split_into_binding_sized_chunks() {
    let (_g, _) = gpu();
    // A device that allows only 64 KiB per binding: 9·V·H floats must go in several chunks
    // and still give the same offsets as one run.
    let small =
        Gpu::new(b3d_engine::GpuOptions { max_binding: Some(65536), ..b3d_engine::GpuOptions::default().with_env() })
            .unwrap();
    let rig = random_rig(&SynthSpec { vertices: 200, hidden: 40, ..SynthSpec::TINY }, 12);
    let grig = GpuRig::upload(&small, &rig, &UploadOptions::default()).unwrap();
    assert!(grig.corrective_chunks() > 1, "{} chunks", grig.corrective_chunks());
    let mut rng = Rng::new(13);
    let b = 3;
    let mp = uniform_vec(&mut rng, b * rig.model_params, -0.5, 0.5);
    let id = uniform_vec(&mut rng, rig.identity_count, -1.0, 1.0);
    let tmp = up_f32(&small, &[b, rig.model_params], &mp);
    let tid = up_f32(&small, &[1, rig.identity_count], &id);
    let mut bt = Batch::new(&small);
    let out = grig
        .forward(&mut bt, &MhrInputs { identity: &tid, model_params: &tmp, expr: None }, &ForwardOptions::default())
        .unwrap();
    bt.submit();
    let got = out.corr_offsets.unwrap().read_f32().unwrap();
    for bi in 0..b {
        let jp = rig
            .joint_params(
                &mp[bi * rig.model_params..(bi + 1) * rig.model_params].iter().map(|&x| x as f64).collect::<Vec<_>>(),
            )
            .unwrap();
        let want = rig.correctives(&jp).unwrap().offsets;
        let col: Vec<f32> = (0..want.len()).map(|r| got[r * b + bi]).collect();
        let want32: Vec<f32> = want.iter().map(|&x| x as f32).collect();
        assert_close("chunked corrective offsets", &col, &want32, 2e-5, 1e-4);
    }
}

#[test]
fn inconsistent_hand_built_rigs_are_refused() {
    let rig = random_rig(&SynthSpec::TINY, 21);
    let mut bad = rig.clone();
    bad.correctives.dense.pop();
    let err = PackedRig::new(&bad, &UploadOptions::default()).unwrap_err();
    assert!(err.to_string().contains("correctives.dense"), "{err}");
    let mut bad = rig.clone();
    bad.skinning.influences[0].joint = rig.joints();
    let err = PackedRig::new(&bad, &UploadOptions::default()).unwrap_err();
    assert!(err.to_string().contains("skinning.influences"), "{err}");
    let mut bad = rig;
    bad.skeleton.parents[2] = Some(5);
    let err = PackedRig::new(&bad, &UploadOptions::default()).unwrap_err();
    assert!(err.to_string().contains("skeleton.parents"), "{err}");
}
