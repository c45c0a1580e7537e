//! Animated glTF 2.0 binary (`.glb`) of a fitted skeleton, written through `gltf-json`'s typed
//! schema: one node per B3D-99 body in the model's hierarchy under a `lab` node that turns the
//! lab's vertical into glTF's +Y, one node per marker under its body, and one animation with a
//! keyframe per solved frame (linear interpolation bridges the frames the fit could not solve):
//! every body's translation and rotation and every marker's translation relative to its parent
//! (so per-frame scales are kept), metres, seconds from the fit's times (docs/fit.md#animation).
//! The skeleton has no mesh: viewers (Blender, three.js, Unity) show the node hierarchy.

use gltf_json as json;
use json::validation::{Checked, USize64};

use super::{AnimError, Skeleton};

/// Accessor of `count` f32 elements of `kind` at `offset` (bytes) in buffer view `view`.
fn accessor(
    root: &mut json::Root,
    view: json::Index<json::buffer::View>,
    count: usize,
    kind: json::accessor::Type,
    min_max: Option<(f32, f32)>,
) -> json::Index<json::Accessor> {
    root.push(json::Accessor {
        buffer_view: Some(view),
        byte_offset: Some(USize64(0)),
        count: USize64::from(count),
        component_type: Checked::Valid(json::accessor::GenericComponentType(json::accessor::ComponentType::F32)),
        extensions: None,
        extras: Default::default(),
        type_: Checked::Valid(kind),
        min: min_max.map(|(a, _)| serde_json::json!([a])),
        max: min_max.map(|(_, b)| serde_json::json!([b])),
        name: None,
        normalized: false,
        sparse: None,
    })
}

/// The GLB bytes of `sk`.
pub fn write(sk: &Skeleton) -> Result<Vec<u8>, AnimError> {
    let nb = sk.bodies.len();
    let mut root = json::Root {
        asset: json::Asset { generator: Some("b3d-wgpu fit".into()), ..Default::default() },
        ..Default::default()
    };
    let mut bin: Vec<u8> = Vec::new();
    let mut view = |root: &mut json::Root, data: &[f32]| -> json::Index<json::buffer::View> {
        let offset = bin.len();
        bin.extend(data.iter().flat_map(|v| v.to_le_bytes()));
        root.push(json::buffer::View {
            buffer: json::Index::new(0),
            byte_length: USize64::from(data.len() * 4),
            byte_offset: Some(USize64::from(offset)),
            byte_stride: None,
            name: None,
            target: None,
            extensions: None,
            extras: Default::default(),
        })
    };
    let first = &sk.frames[0];
    let f3 = |v: &[f64; 3]| [v[0] as f32, v[1] as f32, v[2] as f32];
    // glTF quaternions are (x, y, z, w).
    let q4 = |q: &[f64; 4]| [q[1] as f32, q[2] as f32, q[3] as f32, q[0] as f32];
    // Nodes: 0 = lab, 1..nb = bodies 1..nb (body b at node b), then the markers.
    let body_children: Vec<Vec<usize>> =
        (0..nb).map(|b| (1..nb).filter(|&c| c != b && sk.parent[c] == b).collect()).collect();
    let mut nodes: Vec<json::Node> = Vec::with_capacity(nb + sk.markers.len());
    let w = (first.local_pos[0], first.local_quat[0]);
    nodes.push(json::Node {
        name: Some("lab".into()),
        rotation: Some(json::scene::UnitQuaternion(q4(&crate::mjcf::orient::quat_mul_wxyz(&sk.up, &w.1)))),
        translation: Some(f3(&sk.to_export(&w.0))),
        ..Default::default()
    });
    for b in 1..nb {
        nodes.push(json::Node {
            name: Some(sk.bodies[b].clone()),
            translation: Some(f3(&first.local_pos[b])),
            rotation: Some(json::scene::UnitQuaternion(q4(&first.local_quat[b]))),
            ..Default::default()
        });
    }
    let mut marker_children: Vec<Vec<usize>> = vec![Vec::new(); nb];
    for (k, name) in sk.markers.iter().enumerate() {
        marker_children[sk.marker_body[k]].push(nodes.len());
        nodes.push(json::Node {
            name: Some(format!("marker:{name}")),
            translation: Some(f3(&first.marker_pos[k])),
            ..Default::default()
        });
    }
    for b in 0..nb {
        let kids: Vec<json::Index<json::Node>> =
            body_children[b].iter().chain(&marker_children[b]).map(|&n| json::Index::new(n as u32)).collect();
        if !kids.is_empty() {
            nodes[b].children = Some(kids);
        }
    }
    for n in nodes {
        root.push(n);
    }
    let scene = root.push(json::Scene {
        extensions: None,
        extras: Default::default(),
        name: Some("B3D-99".into()),
        nodes: vec![json::Index::new(0)],
    });
    root.scene = Some(scene);

    // Keyframes.
    let times: Vec<f32> = sk.frames.iter().map(|f| f.time as f32).collect();
    let (t0, t1) = (times[0], times[times.len() - 1]);
    let tv = view(&mut root, &times);
    let input = accessor(&mut root, tv, times.len(), json::accessor::Type::Scalar, Some((t0, t1)));
    let mut samplers = Vec::new();
    let mut channels = Vec::new();
    let mut channel = |root: &mut json::Root, node: usize, path: json::animation::Property, data: Vec<f32>, kind| {
        let width = if matches!(path, json::animation::Property::Rotation) { 4 } else { 3 };
        let v = view(root, &data);
        let output = accessor(root, v, data.len() / width, kind, None);
        samplers.push(json::animation::Sampler {
            extensions: None,
            extras: Default::default(),
            input,
            interpolation: Checked::Valid(json::animation::Interpolation::Linear),
            output,
        });
        channels.push(json::animation::Channel {
            sampler: json::Index::new(samplers.len() as u32 - 1),
            target: json::animation::Target {
                extensions: None,
                extras: Default::default(),
                node: json::Index::new(node as u32),
                path: Checked::Valid(path),
            },
            extensions: None,
            extras: Default::default(),
        });
    };
    use json::accessor::Type::{Vec3, Vec4};
    use json::animation::Property::{Rotation, Translation};
    let lab_t: Vec<f32> = sk.frames.iter().flat_map(|f| f3(&sk.to_export(&f.local_pos[0]))).collect();
    let lab_r: Vec<f32> =
        sk.frames.iter().flat_map(|f| q4(&crate::mjcf::orient::quat_mul_wxyz(&sk.up, &f.local_quat[0]))).collect();
    channel(&mut root, 0, Translation, lab_t, Vec3);
    channel(&mut root, 0, Rotation, lab_r, Vec4);
    for b in 1..nb {
        let t: Vec<f32> = sk.frames.iter().flat_map(|f| f3(&f.local_pos[b])).collect();
        let r: Vec<f32> = sk.frames.iter().flat_map(|f| q4(&f.local_quat[b])).collect();
        channel(&mut root, b, Translation, t, Vec3);
        channel(&mut root, b, Rotation, r, Vec4);
    }
    for k in 0..sk.markers.len() {
        let t: Vec<f32> = sk.frames.iter().flat_map(|f| f3(&f.marker_pos[k])).collect();
        channel(&mut root, nb + k, Translation, t, Vec3);
    }
    root.push(json::Animation {
        extensions: None,
        extras: Default::default(),
        channels,
        name: Some("fit".into()),
        samplers,
    });
    root.push(json::Buffer {
        byte_length: USize64::from(bin.len()),
        name: None,
        uri: None,
        extensions: None,
        extras: Default::default(),
    });
    let mut text = root.to_vec().map_err(|e| AnimError::Layout(format!("glTF JSON: {e}")))?;
    // GLB: 12-byte header, a JSON chunk padded with spaces, a BIN chunk padded with zeros.
    while !text.len().is_multiple_of(4) {
        text.push(b' ');
    }
    while !bin.len().is_multiple_of(4) {
        bin.push(0);
    }
    let total = 12 + 8 + text.len() + 8 + bin.len();
    let total = u32::try_from(total).map_err(|_| AnimError::Unsupported {
        format: "GLB",
        msg: format!("{total} bytes is over the 4 GiB GLB limit"),
    })?;
    let mut out = Vec::with_capacity(total as usize);
    out.extend(b"glTF");
    out.extend(2u32.to_le_bytes());
    out.extend(total.to_le_bytes());
    out.extend((text.len() as u32).to_le_bytes());
    out.extend(b"JSON");
    out.extend(&text);
    out.extend((bin.len() as u32).to_le_bytes());
    out.extend(b"BIN\0");
    out.extend(&bin);
    Ok(out)
}
