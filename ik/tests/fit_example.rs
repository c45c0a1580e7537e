//! The shipped synthetic example `data/walk.trc` is what the generator (`b3d_ik::fit::example`)
//! writes; `B3D_BLESS=1` rewrites it.

use std::path::Path;

use b3d_ik::fit::example;
use b3d_ik::markers::{self, Units};

/// The workspace root, where `data/` is.
fn root() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

#[test]
fn shipped_example_is_what_the_generator_writes() {
    let path = root().join("data/walk.trc");
    let traj = example::trajectory();
    if std::env::var_os("B3D_BLESS").is_some() {
        markers::write_trc(&path, &traj, Units::Millimetres).unwrap();
    }
    let back = markers::read(&path, None).unwrap();
    assert_eq!(back.names, traj.names);
    assert_eq!(back.len(), example::FRAMES);
    for (a, b) in back.frames.iter().zip(&traj.frames) {
        for (p, q) in a.iter().zip(b) {
            for k in 0..3 {
                assert!(
                    (p[k].is_nan() && q[k].is_nan()) || (p[k] - q[k]).abs() < 1e-6,
                    "data/walk.trc is stale: rerun with B3D_BLESS=1"
                );
            }
        }
    }
}
