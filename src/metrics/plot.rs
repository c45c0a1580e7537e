//! `eval`'s plots staged into its output set (the charts are [`crate::charts`]'), and the two
//! pixel primitives the photo overlay draws with ([`crate::overlay`]).

use image::{Rgb, RgbImage};

use super::report::EvalReport;
use b3d_ik::io::OutputSet;

use super::{MetricsError, Result};

/// Set one pixel if it is inside the image.
pub(crate) fn put(img: &mut RgbImage, x: i64, y: i64, c: Rgb<u8>) {
    if x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
        img.put_pixel(x as u32, y as u32, c);
    }
}

/// A one-pixel line from `(x0, y0)` to `(x1, y1)`, clipped to the image.
pub(crate) fn line(img: &mut RgbImage, (x0, y0): (i64, i64), (x1, y1): (i64, i64), c: Rgb<u8>) {
    // Bresenham: integer steps keep thin lines crisp without anti-aliasing.
    let (dx, dy) = ((x1 - x0).abs(), -(y1 - y0).abs());
    let (sx, sy) = (if x0 < x1 { 1 } else { -1 }, if y0 < y1 { 1 } else { -1 });
    let (mut x, mut y, mut err) = (x0, y0, dx + dy);
    loop {
        put(img, x, y, c);
        if x == x1 && y == y1 {
            break;
        }
        let e2 = 2 * err;
        if e2 >= dy {
            err += dy;
            x += sx;
        }
        if e2 <= dx {
            err += dx;
            y += sy;
        }
    }
}

fn file_safe(name: &str) -> String {
    name.chars().map(|c| if c.is_ascii_alphanumeric() || c == '-' || c == '_' { c } else { '_' }).collect()
}

/// Stage `mjae_boxplot.{png,svg}` and one `waveforms_<trial>.{png,svg}` per trial under `sub` in
/// `set` (drawn by [`crate::charts`]; the SVGs are for papers and slides).
pub fn stage_plots(report: &EvalReport, set: &mut OutputSet, sub: &str) -> Result<()> {
    use crate::charts::{eval_waveforms, mjae_boxplot, Format};
    let mut add = |name: String, bytes: std::result::Result<Vec<u8>, crate::charts::ChartError>| -> Result<()> {
        let bytes = bytes.map_err(|e| MetricsError::Plot { file: set.path(&name), msg: e.to_string() })?;
        set.add(&name, &bytes)?;
        Ok(())
    };
    for fmt in [Format::Png, Format::Svg] {
        add(format!("{sub}/mjae_boxplot.{}", fmt.ext()), mjae_boxplot(report, fmt))?;
    }
    let mut used = std::collections::HashSet::new();
    for k in 0..report.trials.len() {
        if report.waveforms.get(k).is_none() {
            continue;
        }
        // Trial names that differ only in characters a file name cannot hold stay apart.
        let base = file_safe(&report.trials[k].trial);
        let mut name = base.clone();
        let mut n = 2;
        while !used.insert(name.clone()) {
            name = format!("{base}_{n}");
            n += 1;
        }
        for fmt in [Format::Png, Format::Svg] {
            if let Some(bytes) = eval_waveforms(report, k, fmt) {
                add(format!("{sub}/waveforms_{name}.{}", fmt.ext()), bytes)?;
            }
        }
    }
    Ok(())
}
