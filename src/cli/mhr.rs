//! `b3d-wgpu mhr`: one image → SAM-3D-Body "body" estimate per person (upstream's per-person outputs)
//! as JSON, plus the meshes as a Wavefront OBJ in the camera frame.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context};
use b3d_wgpu::body::{mesh_obj, BodyEstimator};
use b3d_wgpu::ik::io::OutputSet;
use b3d_wgpu::model::sam3d::crop::RgbImage;

/// Arguments of `mhr`.
#[derive(clap::Args)]
pub struct Args {
    /// The photo (PNG or JPEG; RGB, grey or with alpha, converted to RGB).
    image: PathBuf,
    #[command(flatten)]
    sam: super::SamArgs,
    /// Output JSON (default: the image path with `.mhr.json`).
    #[arg(long)]
    json: Option<PathBuf>,
    /// Output OBJ mesh (default: the image path with `.mhr.obj`).
    #[arg(long)]
    obj: Option<PathBuf>,
}

fn with_suffix(image: &Path, suffix: &str) -> PathBuf {
    let mut s = image.as_os_str().to_owned();
    s.push(suffix);
    PathBuf::from(s)
}

/// Load, estimate, write JSON and OBJ.
pub fn run(args: &Args, adapter: Option<String>) -> anyhow::Result<()> {
    let boxes = args.sam.boxes()?;
    let img = b3d_wgpu::image_input::read_rgb8(&args.image, &args.sam.limits())?;
    let (w, h) = (img.width() as usize, img.height() as usize);
    let rgb = RgbImage::new(w, h, img.as_raw()).with_context(|| format!("reading {}", args.image.display()))?;
    let k = args.sam.intrinsics()?;
    let json_path = args.json.clone().unwrap_or_else(|| with_suffix(&args.image, ".mhr.json"));
    let obj_path = args.obj.clone().unwrap_or_else(|| with_suffix(&args.image, ".mhr.obj"));
    // Both files are one output set where they share a folder (published together, and the
    // folder checked before the model loads); docs/robustness.md#output-sets.
    let folder = |p: &Path| p.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new(".")).to_path_buf();
    let file_name = |p: &Path| p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let (json_dir, obj_dir) = (folder(&json_path), folder(&obj_path));
    let mut sets = vec![OutputSet::begin(&json_dir).with_context(|| format!("--json {}", json_path.display()))?];
    if obj_dir != json_dir {
        sets.push(OutputSet::begin(&obj_dir).with_context(|| format!("--obj {}", obj_path.display()))?);
    }

    let gpu = b3d_wgpu::open_gpu(adapter).context("opening a GPU")?;
    let t0 = Instant::now();
    let est = BodyEstimator::load(&gpu, &args.sam.weights, &args.sam.body_options())
        .with_context(|| format!("loading SAM-3D-Body from {}", args.sam.weights.display()))?;
    println!("loaded {} on {} ({:.1} s)", est.file(), gpu.info().name, t0.elapsed().as_secs_f64());
    let t1 = Instant::now();
    let persons =
        est.estimate(&rgb, &boxes, k).with_context(|| format!("estimating the bodies in {}", args.image.display()))?;
    println!("{} person(s) in {:.2} s", persons.len(), t1.elapsed().as_secs_f64());
    for (i, p) in persons.iter().enumerate() {
        let t = p.body.cam_t;
        println!(
            "  person {i}: box {:?}, crop side {:.1} px, cam_t ({:.3}, {:.3}, {:.3}) m, focal {:.1}",
            p.bbox, p.crop.scale, t[0], t[1], t[2], p.body.focal_length
        );
    }
    for (i, p) in persons.iter().enumerate() {
        check_finite(&p.body).with_context(|| {
            format!("person {i}: the estimate is not finite; nothing written for {}", args.image.display())
        })?;
    }
    let doc = serde_json::json!({
        "image": args.image.display().to_string(),
        "image_size": [w, h],
        "weights": args.sam.weights.display().to_string(),
        "inference_type": "body",
        "persons": persons.iter().map(|p| p.to_json()).collect::<Vec<_>>(),
    });
    let text = serde_json::to_vec_pretty(&doc).context("serialising the outputs")?;
    sets[0].add(&file_name(&json_path), &text).with_context(|| format!("writing {}", json_path.display()))?;
    if est.faces().is_empty() {
        println!("the checkpoint has no `head_pose.faces`: the OBJ holds vertices only");
    }
    let obj = mesh_obj(&persons, est.faces());
    let last = sets.len() - 1;
    sets[last].add(&file_name(&obj_path), obj.as_bytes()).with_context(|| format!("writing {}", obj_path.display()))?;
    for set in sets {
        set.publish().context("publishing the outputs")?;
    }
    println!("wrote {} and {}", json_path.display(), obj_path.display());
    Ok(())
}

/// Refuses an estimate with a NaN or infinite output, naming the output and the element: JSON
/// would write them as `null` and the OBJ as `NaN`, both with exit status 0.
fn check_finite(b: &b3d_wgpu::model::sam3d::decoder::BodyOutput) -> anyhow::Result<()> {
    let f32s = |v: &[f32]| v.iter().map(|&x| x as f64).collect::<Vec<f64>>();
    let outputs: [(&str, Vec<f64>); 12] = [
        ("focal_length", vec![b.focal_length]),
        ("pred_cam_t", b.cam_t.to_vec()),
        ("pred_vertices", b.vertices.clone()),
        ("pred_keypoints_3d", b.keypoints_3d.clone()),
        ("pred_keypoints_2d", b.keypoints_2d.clone()),
        ("pred_joint_coords", b.joint_coords.clone()),
        ("global_rot", b.global_rot.to_vec()),
        ("body_pose_params", b.body_pose_params.clone()),
        ("hand_pose_params", f32s(&b.hand_pose_params)),
        ("shape_params", f32s(&b.shape_params)),
        ("scale_params", f32s(&b.scale_params)),
        ("mhr_model_params", b.mhr_model_params.clone()),
    ];
    for (name, v) in outputs {
        if let Some(i) = v.iter().position(|x| !x.is_finite()) {
            bail!("output `{name}`: element {i} is {} (not finite)", v[i]);
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cli::numbers;

    #[test]
    fn boxes_and_intrinsics_parse_or_say_why_not() {
        assert_eq!(numbers::<4>("--bbox", "1, 2.5,3,4").unwrap(), [1.0, 2.5, 3.0, 4.0]);
        let e = numbers::<4>("--bbox", "1,2,3").unwrap_err().to_string();
        assert!(e.contains("expected 4") && e.contains("got 3"), "{e}");
        let e = numbers::<4>("--bbox", "1,x,3,4").unwrap_err().to_string();
        assert!(e.contains("`x` is not a number"), "{e}");
        assert!(numbers::<4>("--bbox", "1,inf,3,4").is_err());
        assert_eq!(with_suffix(Path::new("a/b.png"), ".mhr.json"), PathBuf::from("a/b.png.mhr.json"));
    }
}
