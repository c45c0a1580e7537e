//! The animation exports (docs/fit.md#animation) read back by independent readers: the GLB by
//! the `gltf` crate's parser, the BVH by a replay written here from the format's definition
//! (channels Zrotation Xrotation Yrotation = Rz · Rx · Ry, degrees); both must put every body
//! (and, in the GLB, every marker) where forward kinematics puts it, within 1e-5 m.

// Index loops over parallel tables (nodes, parents, keyframes) read clearer here.
#![allow(clippy::needless_range_loop)]

use b3d_ik::anim::{bvh, glb, Skeleton};
use b3d_ik::b3d99::B3d99;
use b3d_ik::lm::{IkModel, State};
use b3d_ik::mjcf::orient::{axis_angle, quat_mul_wxyz};

/// The example's subject and gait (world frame, Z up), every 4th frame, one frame unsolved.
fn states(y_up: bool) -> (Vec<f64>, Vec<State>) {
    let truth = b3d_ik::fit::example::truth();
    let mut times = Vec::new();
    let mut out = Vec::new();
    for (f, s) in truth.into_iter().enumerate().step_by(4) {
        let mut s = s;
        if y_up {
            // The OpenSim lab frame (Y up): x, z, −y.
            let r = axis_angle(&[1.0, 0.0, 0.0], -std::f64::consts::FRAC_PI_2);
            let p = [s.qpos[0], s.qpos[1], s.qpos[2]];
            s.qpos[..3].copy_from_slice(&[p[0], p[2], -p[1]]);
            let q = quat_mul_wxyz(&r, &[s.qpos[3], s.qpos[4], s.qpos[5], s.qpos[6]]);
            s.qpos[3..7].copy_from_slice(&q);
        }
        // Marker offsets, so the markers are not the bare sites.
        for (i, o) in s.offsets.iter_mut().enumerate() {
            *o = 0.004 * ((i % 7) as f64 - 3.0);
        }
        times.push(f as f64 / b3d_ik::fit::example::RATE);
        out.push(s);
    }
    out[3].qpos[10] = f64::NAN;
    (times, out)
}

fn skeleton(y_up: bool) -> Skeleton {
    let (times, st) = states(y_up);
    Skeleton::from_states(&IkModel::b3d99(), &B3d99::get().marker_names, &times, &st).unwrap()
}

fn dist(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    (0..3).map(|i| (a[i] - b[i]).powi(2)).sum::<f64>().sqrt()
}

#[test]
fn the_lab_vertical_is_found_and_both_lab_frames_export_alike() {
    let (z, y) = (skeleton(false), skeleton(true));
    assert_eq!((z.up_axis, y.up_axis), ("+Z", "+Y"));
    assert_eq!(z.frames.len(), 9, "10 frames, one unsolved");
    assert_eq!(z.total_frames, 10);
    for (a, b) in z.frames.iter().zip(&y.frames) {
        for (xa, xb) in a.xpos.iter().zip(&b.xpos) {
            assert!(dist(&z.to_export(xa), &y.to_export(xb)) < 1e-12);
        }
    }
}

/// TRS of a glTF node as a (rotation w-first, translation) pair, composed parent · child.
type Pose = ([f64; 4], [f64; 3]);

fn compose(p: &Pose, c: &Pose) -> Pose {
    let t = b3d_ik::anim::rotate(&p.0, &c.1);
    (quat_mul_wxyz(&p.0, &c.0), [p.1[0] + t[0], p.1[1] + t[1], p.1[2] + t[2]])
}

#[test]
fn glb_reads_back_with_the_gltf_crate_and_matches_fk() {
    for y_up in [false, true] {
        let sk = skeleton(y_up);
        let bytes = glb::write(&sk).unwrap();
        let gltf = gltf::Gltf::from_slice(&bytes).unwrap();
        let blob = gltf.blob.clone().unwrap();
        let doc = &gltf.document;
        let nodes: Vec<gltf::Node> = doc.nodes().collect();
        let nb = sk.bodies.len();
        assert_eq!(nodes.len(), nb + sk.markers.len());
        assert_eq!(nodes[0].name(), Some("lab"));
        assert_eq!(nodes[1].name(), Some(sk.bodies[1].as_str()));
        assert_eq!(nodes[nb].name().unwrap(), format!("marker:{}", sk.markers[0]));
        let mut parent = vec![usize::MAX; nodes.len()];
        for n in &nodes {
            for c in n.children() {
                parent[c.index()] = n.index();
            }
        }
        for b in 2..nb {
            assert_eq!(parent[b], sk.parent[b], "body {}", sk.bodies[b]);
        }
        // The animation's keyframes, per node.
        let anim = doc.animations().next().unwrap();
        let k = sk.frames.len();
        let mut rot: Vec<Vec<[f64; 4]>> = vec![vec![[1.0, 0.0, 0.0, 0.0]; k]; nodes.len()];
        let mut pos: Vec<Vec<[f64; 3]>> = vec![vec![[0.0; 3]; k]; nodes.len()];
        let mut times = Vec::new();
        for ch in anim.channels() {
            let r = ch.reader(|_| Some(&blob[..]));
            times = r.read_inputs().unwrap().collect();
            let n = ch.target().node().index();
            match r.read_outputs().unwrap() {
                gltf::animation::util::ReadOutputs::Translations(t) => {
                    for (i, v) in t.enumerate() {
                        pos[n][i] = v.map(f64::from);
                    }
                }
                gltf::animation::util::ReadOutputs::Rotations(q) => {
                    for (i, v) in q.into_f32().enumerate() {
                        rot[n][i] = [v[3] as f64, v[0] as f64, v[1] as f64, v[2] as f64];
                    }
                }
                _ => panic!("unexpected channel"),
            }
        }
        assert_eq!(times.len(), k);
        for (i, fr) in sk.frames.iter().enumerate() {
            assert!((times[i] as f64 - fr.time).abs() < 1e-6);
            let mut world: Vec<Option<Pose>> = vec![None; nodes.len()];
            fn at(n: usize, parent: &[usize], local: &dyn Fn(usize) -> Pose, world: &mut Vec<Option<Pose>>) -> Pose {
                if let Some(p) = world[n] {
                    return p;
                }
                let l = local(n);
                let p = if parent[n] == usize::MAX { l } else { compose(&at(parent[n], parent, local, world), &l) };
                world[n] = Some(p);
                p
            }
            let local = |n: usize| (rot[n][i], pos[n][i]);
            let mut worst: f64 = 0.0;
            for b in 1..nb {
                let p = at(b, &parent, &local, &mut world);
                worst = worst.max(dist(&p.1, &sk.to_export(&fr.xpos[b])));
            }
            for m in 0..sk.markers.len() {
                let p = at(nb + m, &parent, &local, &mut world);
                worst = worst.max(dist(&p.1, &sk.to_export(&fr.marker_xpos[m])));
            }
            assert!(worst < 1e-5, "frame {}: {worst:e} m off FK", fr.frame);
            if i == 0 {
                eprintln!("GLB (lab {}): frame 0 worst {worst:.2e} m off FK", sk.up_axis);
            }
        }
    }
}

/// Rz · Rx · Ry of angles in degrees, as a quaternion (w, x, y, z).
fn zxy(z: f64, x: f64, y: f64) -> [f64; 4] {
    let q = |axis: [f64; 3], deg: f64| axis_angle(&axis, deg.to_radians());
    quat_mul_wxyz(&quat_mul_wxyz(&q([0.0, 0.0, 1.0], z), &q([1.0, 0.0, 0.0], x)), &q([0.0, 1.0, 0.0], y))
}

#[test]
fn bvh_replays_onto_fk_and_repeats_an_unsolved_frame() {
    let sk = skeleton(false);
    let text = bvh::write(&sk).unwrap();
    // Parse: joints in file order with parent, offset and channel count.
    let (hier, motion) = text.split_once("MOTION\n").unwrap();
    let mut names = Vec::new();
    let mut parents: Vec<usize> = Vec::new();
    let mut offsets: Vec<[f64; 3]> = Vec::new();
    let mut channels = Vec::new();
    let mut stack: Vec<Option<usize>> = Vec::new();
    let mut pending: Option<usize> = None;
    for line in hier.lines().map(str::trim) {
        let w: Vec<&str> = line.split_whitespace().collect();
        match w.first().copied() {
            Some("ROOT") | Some("JOINT") => {
                let parent = stack.iter().rev().flatten().next().copied().unwrap_or(usize::MAX);
                names.push(w[1].to_string());
                parents.push(parent);
                offsets.push([0.0; 3]);
                channels.push(0);
                pending = Some(names.len() - 1);
            }
            Some("End") => pending = None,
            Some("{") => stack.push(pending.take()),
            Some("}") => {
                stack.pop();
            }
            Some("OFFSET") => {
                if let Some(j) = stack.last().copied().flatten() {
                    if offsets[j] == [0.0; 3] {
                        offsets[j] = [w[1].parse().unwrap(), w[2].parse().unwrap(), w[3].parse().unwrap()];
                    }
                }
            }
            Some("CHANNELS") => {
                let j = stack.last().copied().flatten().unwrap();
                channels[j] = w[1].parse::<usize>().unwrap();
            }
            _ => {}
        }
    }
    assert_eq!(names.len(), sk.bodies.len() - 1, "every body but the world is a joint");
    let mut lines = motion.lines();
    assert_eq!(lines.next().unwrap(), format!("Frames: {}", sk.total_frames));
    let dt: f64 = lines.next().unwrap().trim_start_matches("Frame Time:").trim().parse().unwrap();
    assert!((dt - 4.0 / b3d_ik::fit::example::RATE).abs() < 1e-9);
    let rows: Vec<Vec<f64>> = lines.map(|l| l.split_whitespace().map(|v| v.parse().unwrap()).collect()).collect();
    assert_eq!(rows.len(), sk.total_frames);
    assert_eq!(rows[3], rows[2], "the unsolved frame repeats the one before");
    let body = |name: &str| sk.bodies.iter().position(|b| b == name).unwrap();
    for (row, fr) in [(0, &sk.frames[0]), (2, &sk.frames[2]), (4, &sk.frames[3]), (9, &sk.frames[8])] {
        let v = &rows[row];
        let mut at = 0;
        let mut world: Vec<Pose> = Vec::new();
        let mut worst: f64 = 0.0;
        for j in 0..names.len() {
            let (pos, ang) = if channels[j] == 6 {
                let p = [v[at], v[at + 1], v[at + 2]];
                at += 3;
                (p, [v[at], v[at + 1], v[at + 2]])
            } else {
                (offsets[j], [v[at], v[at + 1], v[at + 2]])
            };
            at += 3;
            let local = (zxy(ang[0], ang[1], ang[2]), pos);
            let w = if parents[j] == usize::MAX { local } else { compose(&world[parents[j]], &local) };
            world.push(w);
            worst = worst.max(dist(&w.1, &sk.to_export(&fr.xpos[body(&names[j])])));
        }
        assert_eq!(at, v.len());
        assert!(worst < 1e-5, "BVH row {row}: {worst:e} m off FK");
        eprintln!("BVH row {row}: worst {worst:.2e} m off FK");
    }
}

#[test]
fn bvh_refuses_scales_that_change_and_the_gltf_keeps_them() {
    let (times, mut st) = states(false);
    st[5].delta[1] += 0.05;
    let sk = Skeleton::from_states(&IkModel::b3d99(), &B3d99::get().marker_names, &times, &st).unwrap();
    let e = bvh::write(&sk).unwrap_err().to_string();
    assert!(e.contains("BVH") && e.contains("glTF"), "{e}");
    assert!(glb::write(&sk).is_ok());
    let none: Vec<State> = st.iter().map(|s| State { qpos: vec![f64::NAN; s.qpos.len()], ..s.clone() }).collect();
    let e = Skeleton::from_states(&IkModel::b3d99(), &B3d99::get().marker_names, &times, &none).unwrap_err();
    assert!(e.to_string().contains("no solved frame"), "{e}");
}
