//! SAM-3D-Body body decoder, heads and MHR-in-the-loop on the CPU against every stage the
//! upstream run recorded in `tests/fixtures/sam3d/decoder_small.io.safetensors` (made with
//! facebookresearch/sam-3d-body): ≤ 1e-4 relative on tensors, ≤ 1e-3 px on 2D keypoints.

mod sam3d_decoder_common;

use sam3d_decoder_common::{compare, decoder, inputs, prompts, Io, Report};

#[test]
fn cpu_decoder_matches_every_recorded_stage() {
    let io = Io::load();
    let dec = decoder();
    let mut rep = Report::default();
    let mut invalid = 0;
    for b in 0..2 {
        let pr = prompts(&io, b);
        let t = dec.trace(&inputs(&io, b, &pr)).unwrap();
        compare(&io, b, &t, &mut rep, true);
        invalid += t.updates[1].valid.iter().filter(|v| !**v).count();
    }
    // The fixture's second update masks 8 of the 140 keypoints: the masking path is exercised.
    assert_eq!(invalid, 8);
    rep.finish();
}

#[test]
fn body_output_is_the_last_layer() {
    let io = Io::load();
    let dec = decoder();
    let pr = prompts(&io, 1);
    let o = dec.run(&inputs(&io, 1, &pr)).unwrap();
    let mut rep = Report::default();
    rep.abs("pred_keypoints_2d", &o.keypoints_2d, io.row("layer2.pred_keypoints_2d", 1), sam3d_decoder_common::PX);
    rep.rel("pred_cam_t", &o.cam_t, io.row("layer2.pred_cam_t", 1), sam3d_decoder_common::REL);
    rep.rel("mhr_model_params", &o.mhr_model_params, io.row("layer2.mhr_model_params", 1), sam3d_decoder_common::REL);
    rep.abs("hand_box_right_xyxy", &o.hand_boxes[1], io.row("hand_box_right_xyxy", 1), sam3d_decoder_common::PX);
    rep.finish();
    assert_eq!(o.expr_params, vec![0.0; 72]);
    assert_eq!(o.joint_global_rots.len(), 127);
}

#[test]
fn point_prompts_use_their_embeddings() {
    let io = Io::load();
    let dec = decoder();
    // A keypoint prompt is PE(x, y) + its label's embedding; "not a point" ignores coordinates.
    let e = dec.encode_prompts(&[[0.25, 0.75, 3.0], [0.1, 0.9, -1.0], [0.5, 0.5, -2.0]]).unwrap();
    let c = 48;
    let pe = dec.point_pe(0.25, 0.75);
    let not_a_point = dec.encode_prompts(&[[0.7, 0.2, -1.0]]).unwrap();
    assert_eq!(&e[c..2 * c], &not_a_point[..]);
    let w = b3d_model::sam3d::Sam3dWeights::open(
        std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("tests/fixtures/sam3d/decoder_small.weights.safetensors"),
        &b3d_model::sam3d::LoadOptions { heads: Some(2) },
    )
    .unwrap();
    let emb3 = w.tensor("prompt_encoder.point_embeddings.3.weight", &[1, c]).unwrap();
    let want: Vec<f32> = pe.iter().zip(&emb3).map(|(a, b)| a + b).collect();
    assert_eq!(&e[..c], &want[..]);
    // PE of the crop centre: u = 0.5 maps to c = 0, so every sin is 0 and every cos is 1.
    let centre = dec.point_pe(0.5, 0.5);
    assert!(centre[..c / 2].iter().all(|v| v.abs() < 1e-7) && centre[c / 2..].iter().all(|v| (v - 1.0).abs() < 1e-7));
    let invalid = dec.encode_prompts(&[[0.0, 0.0, -2.0]]).unwrap();
    assert_eq!(&invalid[..], io.row("prompt_embeddings", 0));
    // More prompts make more tokens; the pass still runs.
    let prompts = [[0.25f32, 0.75, 3.0], [0.0, 0.0, -2.0]];
    let t = dec.trace(&inputs(&io, 0, &prompts)).unwrap();
    assert_eq!(t.tokens_init.len(), 146 * 64);
    let err = dec.encode_prompts(&[[0.0, 0.0, 70.0]]).unwrap_err().to_string();
    assert!(err.contains("label 70") && err.contains("0..70"), "{err}");
    let err = dec.encode_prompts(&[[0.0, 0.0, 0.5]]).unwrap_err().to_string();
    assert!(err.contains("not an integer"), "{err}");
}

#[test]
fn bad_inputs_are_refused_with_the_input_named() {
    let io = Io::load();
    let dec = decoder();
    let pr = prompts(&io, 0);
    let mut p = inputs(&io, 0, &pr);
    let short = &io.row("context", 0)[1..];
    p.context = short;
    let e = dec.run(&p).unwrap_err().to_string();
    assert!(e.contains("`context`") && e.contains("49152"), "{e}");
    let mut p = inputs(&io, 0, &pr);
    p.prompts = &[];
    let e = dec.run(&p).unwrap_err().to_string();
    assert!(e.contains("`prompts`"), "{e}");
    let mut p = inputs(&io, 0, &pr);
    let prev = [0.0f32; 10];
    p.prev_estimate = Some(&prev);
    let e = dec.run(&p).unwrap_err().to_string();
    assert!(e.contains("`prev_estimate`") && e.contains("522"), "{e}");
}
