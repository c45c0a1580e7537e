//! The acceptance test of issue 17 item 6: synthetic subjects from B3D-99 FK where a few
//! markers' targets sit at a constant body-frame displacement from their sites and a few carry
//! large noise; EM must move the template onto the displacements and give the noisy markers
//! the lowest weights.

use super::*;
use b3d_engine::rng::Rng;
use b3d_ik::fit::example;
use b3d_ik::mjcf::orient::{axis_angle, quat_mul_wxyz};

const DISPLACED: [(usize, [f64; 3]); 3] =
    [(17, [0.025, 0.0, -0.015]), (62, [-0.02, 0.01, 0.02]), (15, [0.0, 0.02, 0.02])];
const NOISY: [usize; 3] = [10, 50, 6];

fn subjects(n_subjects: usize, frames: usize, seed: u64) -> Vec<Subject> {
    let mut rng = Rng::new(seed);
    let mut truth = IkModel::b3d99();
    for (k, d) in DISPLACED {
        let site = truth.marker_sites[k];
        for (p, v) in truth.model.sites[site].pos.iter_mut().zip(d) {
            *p += v;
        }
    }
    (0..n_subjects)
        .map(|s| {
            let delta: Vec<f64> = (0..truth.scale.ngroups()).map(|_| rng.uniform_f64(-0.04, 0.04)).collect();
            let frames = (0..frames)
                .map(|_| {
                    let mut q = example::pose(rng.uniform_f64(0.0, 1.0));
                    let yaw = axis_angle(&[0.0, 0.0, 1.0], rng.uniform_f64(-3.0, 3.0));
                    let r = quat_mul_wxyz(&yaw, &[q[3], q[4], q[5], q[6]]);
                    q[3..7].copy_from_slice(&r);
                    q[0] = rng.uniform_f64(-1.0, 1.0);
                    q[1] = rng.uniform_f64(2.0, 4.0);
                    let st = State { qpos: q, delta: delta.clone(), offsets: Vec::new() };
                    let mut t = Targets::synthetic(&truth, &st, 0.002, &mut rng).unwrap();
                    for k in NOISY {
                        let n = rng.normal(3);
                        for (p, v) in t.positions[k].iter_mut().zip(n) {
                            *p += 0.03 * v as f64;
                        }
                    }
                    t
                })
                .collect();
            Subject { id: s as i64, frames }
        })
        .collect()
}

#[test]
fn em_recovers_displaced_sites_and_down_weights_noisy_markers() {
    let subs = subjects(3, 3, 17);
    let opts = EmOptions { rounds: 4, lm: Config::cold().with_iterations(&[20, 20, 30]), ..Default::default() };
    let map = MarkerMap::b3d99_default();
    let r = refine_cpu(&map, &subs, &opts, |_, _| {}).unwrap();
    assert_eq!(r.map.version, map.version + 1);
    let mut ok = true;
    for (k, d) in DISPLACED {
        let before = dist3(&map.site_offsets[k], &d);
        let after = dist3(&r.map.site_offsets[k], &d);
        eprintln!(
            "marker {k} ({}): displacement error {:.1} mm -> {:.1} mm, median residual {:.1} -> {:.1} mm",
            map.entries[k].name,
            before * 1e3,
            after * 1e3,
            r.before.median_residual_m[k] * 1e3,
            r.after.median_residual_m[k] * 1e3
        );
        ok &= after < 0.3 * before;
    }
    assert!(ok, "a displacement did not shrink below 30 % (above)");
    // Undisplaced, clean markers keep a small template shift.
    let others: Vec<usize> =
        (0..MARKERS).filter(|k| !NOISY.contains(k) && !DISPLACED.iter().any(|(j, _)| j == k)).collect();
    let worst = others.iter().map(|&k| dist3(&r.map.site_offsets[k], &[0.0; 3])).fold(0.0, f64::max);
    eprintln!("largest shift of an undisplaced marker: {:.1} mm", worst * 1e3);
    let mut order: Vec<usize> = (0..MARKERS).collect();
    order.sort_by(|&a, &b| r.map.entries[a].weight.total_cmp(&r.map.entries[b].weight));
    let names: Vec<String> = order[..5].iter().map(|&k| format!("{k}:{:.3}", r.map.entries[k].weight)).collect();
    eprintln!("lowest weights: {names:?}; rounds {:?}", r.rounds);
    let mut lowest = order[..3].to_vec();
    lowest.sort_unstable();
    let mut noisy = NOISY.to_vec();
    noisy.sort_unstable();
    assert_eq!(lowest, noisy, "lowest weights {names:?}");
    assert!(r.after.overall_m() < r.before.overall_m(), "{} -> {}", r.before.overall_m(), r.after.overall_m());
}
