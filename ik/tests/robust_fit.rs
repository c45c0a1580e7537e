//! The fit never hands back non-finite numbers as a fit (issue 22): coordinates so large that
//! their squares overflow are refused or every frame is flagged, never written unflagged.

use b3d_ik::fit::{self, example, FitOptions};
use b3d_ik::lm::Config;

#[test]
fn overflowing_coordinates_are_refused_or_flagged() {
    let mut t = example::trajectory();
    t.times.truncate(3);
    t.frames.truncate(3);
    for p in t.frames.iter_mut().flatten() {
        for c in p.iter_mut() {
            *c *= 1e200;
        }
    }
    let opts = FitOptions {
        cold: Config::cold().with_iterations(&[5, 5, 5]),
        warm: Config::warm().with_iterations(&[3, 3, 3]),
        scale_frames: 2,
        ..FitOptions::default()
    };
    match fit::fit_trajectory(&t, &opts, |_, _| {}) {
        Err(e) => assert!(!e.to_string().is_empty()),
        Ok(r) => {
            for (f, s) in r.frames.iter().enumerate() {
                let finite = s.rms.is_finite() && s.state.qpos.iter().all(|v| v.is_finite());
                assert!(!finite || s.flag.is_some() || s.rms < 1.0, "frame {f}: rms {} unflagged", s.rms);
                assert!(finite || s.flag.is_some(), "frame {f}: non-finite and unflagged");
            }
        }
    }
}
