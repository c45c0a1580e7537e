//! PNG plots: per-joint MJAE box plots and per-trial waveform overlays.
//!
//! Drawn pixel by pixel with `image` and an embedded 3×5 bitmap font, so the tool needs no font
//! files or plotting stack and produces the same bytes everywhere.

use std::path::Path;

use image::{Rgb, RgbImage};

use super::report::EvalReport;
use b3d_ik::io::OutputSet;

use super::{MetricsError, Result};

const WHITE: Rgb<u8> = Rgb([255, 255, 255]);
const BLACK: Rgb<u8> = Rgb([20, 20, 20]);
const GRID: Rgb<u8> = Rgb([225, 225, 225]);
const RAW: Rgb<u8> = Rgb([214, 96, 77]);
const CORR: Rgb<u8> = Rgb([33, 102, 172]);
const REF: Rgb<u8> = Rgb([40, 40, 40]);

/// 3×5 glyphs, rows top to bottom, '#' = ink. Lower case is drawn as upper case.
const FONT: &[(char, &str)] = &[
    ('0', "####.##.##.####"),
    ('1', ".#.##..#..#.###"),
    ('2', "###..#####..###"),
    ('3', "###..####..####"),
    ('4', "#.##.####..#..#"),
    ('5', "####..###..####"),
    ('6', "####..####.####"),
    ('7', "###..#..#.#..#."),
    ('8', "####.#####.####"),
    ('9', "####.####..####"),
    ('A', ".#.#.#####.##.#"),
    ('B', "##.#.###.#.###."),
    ('C', ".###..#..#...##"),
    ('D', "##.#.##.##.###."),
    ('E', "####..##.#..###"),
    ('F', "####..##.#..#.."),
    ('G', ".###..#.##.#.##"),
    ('H', "#.##.#####.##.#"),
    ('I', "###.#..#..#.###"),
    ('J', "..#..#..##.#.#."),
    ('K', "#.##.###.#.##.#"),
    ('L', "#..#..#..#..###"),
    ('M', "#.########.##.#"),
    ('N', "##.#.##.##.##.#"),
    ('O', ".#.#.##.##.#.#."),
    ('P', "##.#.###.#..#.."),
    ('Q', ".#.#.##.###..##"),
    ('R', "##.#.###.#.##.#"),
    ('S', ".###...#...###."),
    ('T', "###.#..#..#..#."),
    ('U', "#.##.##.##.####"),
    ('V', "#.##.##.##.#.#."),
    ('W', "#.##.########.#"),
    ('X', "#.##.#.#.#.##.#"),
    ('Y', "#.##.#.#..#..#."),
    ('Z', "###..#.#.#..###"),
    ('_', "............###"),
    ('.', ".............#."),
    ('-', "......###......"),
    ('+', "....#.###.#...."),
    ('(', ".#.#..#..#...#."),
    (')', ".#...#..#..#.#."),
    (':', "....#.....#...."),
    ('/', "..#..#.#.#..#.."),
    ('#', "#.#####.#####.#"),
    (',', "..........#.#.."),
    ('?', "###..#.#.....#."),
    (' ', "..............."),
];

/// Pixels per font cell.
const PX: u32 = 2;
/// Advance per character (3 cells + 1 gap).
const ADV: u32 = 4 * PX;

fn glyph(c: char) -> &'static str {
    let c = c.to_ascii_uppercase();
    FONT.iter().find(|(g, _)| *g == c).or_else(|| FONT.iter().find(|(g, _)| *g == '?')).map_or("", |(_, s)| s)
}

pub(crate) fn put(img: &mut RgbImage, x: i64, y: i64, c: Rgb<u8>) {
    if x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
        img.put_pixel(x as u32, y as u32, c);
    }
}

fn text(img: &mut RgbImage, x: i64, y: i64, s: &str, c: Rgb<u8>) {
    for (k, ch) in s.chars().enumerate() {
        let g: Vec<bool> = glyph(ch).chars().map(|b| b == '#').collect();
        for (i, &on) in g.iter().enumerate() {
            if on {
                let (gx, gy) = ((i % 3) as i64, (i / 3) as i64);
                for dx in 0..PX as i64 {
                    for dy in 0..PX as i64 {
                        put(img, x + k as i64 * ADV as i64 + gx * PX as i64 + dx, y + gy * PX as i64 + dy, c);
                    }
                }
            }
        }
    }
}

fn text_width(s: &str) -> i64 {
    (s.chars().count() as u32 * ADV) as i64
}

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

fn rect(img: &mut RgbImage, x0: i64, y0: i64, x1: i64, y1: i64, fill: Option<Rgb<u8>>, edge: Rgb<u8>) {
    let (x0, x1) = (x0.min(x1), x0.max(x1));
    let (y0, y1) = (y0.min(y1), y0.max(y1));
    if let Some(f) = fill {
        for x in x0..=x1 {
            for y in y0..=y1 {
                put(img, x, y, f);
            }
        }
    }
    line(img, (x0, y0), (x1, y0), edge);
    line(img, (x1, y0), (x1, y1), edge);
    line(img, (x1, y1), (x0, y1), edge);
    line(img, (x0, y1), (x0, y0), edge);
}

fn dot(img: &mut RgbImage, x: i64, y: i64, c: Rgb<u8>) {
    for dx in -2..=2 {
        for dy in -2..=2 {
            if dx * dx + dy * dy <= 5 {
                put(img, x + dx, y + dy, c);
            }
        }
    }
}

fn lighten(c: Rgb<u8>) -> Rgb<u8> {
    // Two thirds of the way to white: fills and connecting lines stay behind the marks.
    Rgb(c.0.map(|v| ((v as u16 + 2 * 255) / 3) as u8))
}

/// A "nice" tick step (1, 2 or 5 × 10^k) giving about `n` ticks over `span`.
fn tick_step(span: f64, n: f64) -> f64 {
    let raw = (span / n).max(f64::MIN_POSITIVE);
    let mag = 10f64.powf(raw.log10().floor());
    let f = raw / mag;
    mag * if f <= 1.0 {
        1.0
    } else if f <= 2.0 {
        2.0
    } else if f <= 5.0 {
        5.0
    } else {
        10.0
    }
}

/// Most ticks one axis draws: a bound on the work whatever the data (about `n` are asked for).
const MAX_TICKS: usize = 64;

/// Most panels (joints) one image draws: an image's memory stays bounded (tens of MB) however
/// many columns the recordings hold; the title says when some are left out.
const MAX_PANELS: usize = 48;

/// The title's note when only the first `shown` of `total` panels are drawn.
fn first_of(shown: usize, total: usize) -> String {
    if shown < total {
        format!(" (FIRST {shown} OF {total} JOINTS)")
    } else {
        String::new()
    }
}

/// Tick values over `[lo, hi]` (about `n` of them) and their step. Ticks are counted by an
/// integer index, never accumulated: an accumulated step below the float spacing of `lo` (times
/// around 1e16 s with 2 s steps) never advances, and a loop over it never ends.
fn ticks(lo: f64, hi: f64, n: f64) -> (Vec<f64>, f64) {
    if !(lo.is_finite() && hi.is_finite()) || hi < lo {
        return (Vec::new(), 1.0);
    }
    if hi == lo {
        return (vec![lo], 1.0);
    }
    let step = tick_step(hi - lo, n);
    let (k0, k1) = ((lo / step).ceil(), (hi / step + 1e-9).floor());
    if !(step.is_finite() && step > 0.0 && k0.is_finite() && k1.is_finite()) || k1 < k0 {
        return (Vec::new(), step);
    }
    let count = ((k1 - k0) as usize).saturating_add(1).min(MAX_TICKS);
    let mut out: Vec<f64> = Vec::with_capacity(count);
    for i in 0..count {
        let v = (k0 + i as f64) * step;
        // Where the step is below the spacing of the values, neighbours round to one value.
        if out.last() != Some(&v) {
            out.push(v);
        }
    }
    (out, step)
}

fn fmt_tick(v: f64, step: f64) -> String {
    // Ticks land a hair off zero; never print "-0".
    let v = if v.abs() < step * 1e-6 { 0.0 } else { v };
    let decimals = if step >= 1.0 { 0 } else { ((-step.log10().floor()) as usize).min(12) };
    format!("{v:.decimals$}")
}

/// Linear map of a data range onto a pixel range, with y growing downwards.
struct Axis {
    lo: f64,
    hi: f64,
    p0: i64,
    p1: i64,
}

impl Axis {
    fn px(&self, v: f64) -> i64 {
        let t = if self.hi > self.lo { (v - self.lo) / (self.hi - self.lo) } else { 0.5 };
        // Clamped a little beyond the axis: a value far outside it (or an axis whose span
        // overflows) must not become a line of 2^63 pixels.
        let t = if t.is_finite() { t.clamp(-1.0, 2.0) } else { 0.5 };
        (self.p0 as f64 + t * (self.p1 - self.p0) as f64).round() as i64
    }
}

fn y_axis(img: &mut RgbImage, ax: &Axis, x_left: i64, x_right: i64, label: &str) {
    let (vals, step) = ticks(ax.lo, ax.hi, 5.0);
    for v in vals {
        let y = ax.px(v);
        line(img, (x_left, y), (x_right, y), GRID);
        let s = fmt_tick(v, step);
        text(img, x_left - 6 - text_width(&s), y - 5, &s, BLACK);
    }
    line(img, (x_left, ax.p0), (x_left, ax.p1), BLACK);
    text(img, 4, ax.p1.min(ax.p0) - 16, label, BLACK);
}

/// Time ticks along the bottom at row `y`, with the axis label ending at `x_right`.
fn time_axis(img: &mut RgbImage, xa: &Axis, y: i64, x_right: i64) {
    let (vals, step) = ticks(xa.lo, xa.hi, 8.0);
    for t in vals {
        let x = xa.px(t);
        line(img, (x, y - 4), (x, y), BLACK);
        let s = fmt_tick(t, step);
        text(img, x - text_width(&s) / 2, y + 4, &s, BLACK);
    }
    text(img, x_right - text_width("TIME (S)"), y + 20, "TIME (S)", BLACK);
}

fn png(img: &RgbImage, file: &Path) -> Result<Vec<u8>> {
    let mut bytes = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut bytes), image::ImageFormat::Png)
        .map_err(|e| MetricsError::Plot { file: file.to_path_buf(), msg: e.to_string() })?;
    Ok(bytes)
}

/// Tukey box statistics: quartiles (NumPy linear rule), whiskers at the extreme data within 1.5 IQR.
fn box_stats(v: &[f64]) -> Option<(f64, f64, f64, f64, f64, Vec<f64>)> {
    let q = |p| super::angles::quantile(v, p).ok();
    let (q1, med, q3) = (q(0.25)?, q(0.5)?, q(0.75)?);
    let (lo_f, hi_f) = (q1 - 1.5 * (q3 - q1), q3 + 1.5 * (q3 - q1));
    let inside: Vec<f64> = v.iter().copied().filter(|x| (lo_f..=hi_f).contains(x)).collect();
    let lo = inside.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = inside.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let out = v.iter().copied().filter(|x| !(lo_f..=hi_f).contains(x)).collect();
    Some((lo, q1, med, q3, hi, out))
}

/// Per-joint box plots of per-trial MJAE, raw next to bias-corrected.
pub fn boxplot(report: &EvalReport) -> RgbImage {
    let slot = 150i64;
    let (left, right, top, bottom) = (70i64, 20i64, 50i64, 60i64);
    let shown = report.joints.len().min(MAX_PANELS);
    let w = (left + right + slot * shown as i64).max(420);
    let h = 420i64;
    let mut img = RgbImage::from_pixel(w as u32, h as u32, WHITE);
    let all = report.trials.iter().flat_map(|t| t.mjae_raw.iter().chain(&t.mjae_corrected)).copied();
    let max = all.fold(0.0f64, f64::max);
    let ax = Axis { lo: 0.0, hi: if max > 0.0 { max * 1.08 } else { 1.0 }, p0: h - bottom, p1: top };
    y_axis(&mut img, &ax, left, w - right, "MJAE (DEG) PER TRIAL");
    let title = format!("{}: {} TRIAL(S){}", report.method, report.trials.len(), first_of(shown, report.joints.len()));
    text(&mut img, left, 8, &title, BLACK);
    text(&mut img, w - right - 150, 8, "RAW", RAW);
    text(&mut img, w - right - 110, 8, "BIAS-CORR.", CORR);
    for (k, j) in report.joints.iter().take(shown).enumerate() {
        let cx = left + slot * k as i64 + slot / 2;
        for (side, colour) in [(0usize, RAW), (1, CORR)] {
            let vals: Vec<f64> =
                report.trials.iter().map(|t| if side == 0 { t.mjae_raw[k] } else { t.mjae_corrected[k] }).collect();
            let Some((lo, q1, med, q3, hi, out)) = box_stats(&vals) else { continue };
            let x = cx + if side == 0 { -30 } else { 30 };
            let half = 22;
            line(&mut img, (x, ax.px(lo)), (x, ax.px(q1)), colour);
            line(&mut img, (x, ax.px(q3)), (x, ax.px(hi)), colour);
            line(&mut img, (x - 10, ax.px(lo)), (x + 10, ax.px(lo)), colour);
            line(&mut img, (x - 10, ax.px(hi)), (x + 10, ax.px(hi)), colour);
            rect(&mut img, x - half, ax.px(q1), x + half, ax.px(q3), Some(lighten(colour)), colour);
            for d in -1..=1 {
                line(&mut img, (x - half, ax.px(med) + d), (x + half, ax.px(med) + d), colour);
            }
            for o in out {
                dot(&mut img, x, ax.px(o), colour);
            }
        }
        let mut name = j.joint.clone();
        while text_width(&name) > slot - 8 {
            name.pop();
        }
        text(&mut img, cx - text_width(&name) / 2, h - bottom + 12, &name, BLACK);
    }
    img
}

/// One trial's waveforms: reference curve, raw and bias-corrected prediction at the scored instants.
pub fn waveforms(report: &EvalReport, trial: usize) -> Option<RgbImage> {
    let wf = report.waveforms.get(trial)?;
    let (panel_h, left, right, top) = (170i64, 70i64, 20i64, 40i64);
    let w = 900i64;
    let shown = report.joints.len().min(MAX_PANELS);
    let h = top + panel_h * shown as i64 + 44;
    let mut img = RgbImage::from_pixel(w as u32, h as u32, WHITE);
    let title = format!(
        "{} ({}): {} INSTANTS SCORED{}",
        wf.trial,
        report.method,
        wf.time.len(),
        first_of(shown, report.joints.len())
    );
    text(&mut img, left, 8, &title, BLACK);
    text(&mut img, w - right - 330, 8, "REFERENCE", REF);
    text(&mut img, w - right - 240, 8, "PRED. RAW", RAW);
    text(&mut img, w - right - 150, 8, "PRED. BIAS-CORR.", CORR);
    let (mut t0, mut t1) = (f64::INFINITY, f64::NEG_INFINITY);
    for t in wf.time.iter().chain(&wf.ref_time) {
        t0 = t0.min(*t);
        t1 = t1.max(*t);
    }
    let xa = Axis { lo: t0, hi: t1, p0: left, p1: w - right };
    let mut dts: Vec<f64> = wf.ref_time.windows(2).map(|t| t[1] - t[0]).collect();
    dts.sort_by(f64::total_cmp);
    let max_gap = dts.get(dts.len() / 2).map_or(f64::INFINITY, |m| 3.0 * m);
    for (k, j) in report.joints.iter().take(shown).enumerate() {
        let y_top = top + panel_h * k as i64 + 14;
        let y_bot = top + panel_h * (k as i64 + 1) - 18;
        let corr: Vec<f64> = wf.pred[k].iter().map(|v| v - wf.bias[k]).collect();
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for v in wf.ref_full[k].iter().chain(&wf.pred[k]).chain(&corr) {
            lo = lo.min(*v);
            hi = hi.max(*v);
        }
        if !lo.is_finite() {
            continue;
        }
        let pad = ((hi - lo) * 0.05).max(0.5);
        let ya = Axis { lo: lo - pad, hi: hi + pad, p0: y_bot, p1: y_top };
        y_axis(&mut img, &ya, left, w - right, "");
        text(&mut img, left + 6, y_top - 12, &format!("{} (DEG)", j.joint), BLACK);
        line(&mut img, (left, y_bot), (w - right, y_bot), BLACK);
        let pts = |vals: &[f64], ts: &[f64]| -> Vec<(i64, i64)> {
            ts.iter().zip(vals).map(|(t, v)| (xa.px(*t), ya.px(*v))).collect()
        };
        let r = pts(&wf.ref_full[k], &wf.ref_time);
        for (s, t) in r.windows(2).zip(wf.ref_time.windows(2)) {
            // A hole in the reference stays a hole: drawing across it would show data that is not there.
            if t[1] - t[0] <= max_gap {
                line(&mut img, s[0], s[1], REF);
            }
        }
        for (vals, colour) in [(&wf.pred[k], RAW), (&corr, CORR)] {
            let p = pts(vals, &wf.time);
            for s in p.windows(2) {
                line(&mut img, s[0], s[1], lighten(colour));
            }
            for &(x, y) in &p {
                dot(&mut img, x, y, colour);
            }
        }
    }
    // Time ticks under the last panel.
    time_axis(&mut img, &xa, h - 38, w - right);
    Some(img)
}

fn file_safe(name: &str) -> String {
    name.chars().map(|c| if c.is_ascii_alphanumeric() || c == '-' || c == '_' { c } else { '_' }).collect()
}

/// Stage `mjae_boxplot.png` and one `waveforms_<trial>.png` per trial under `sub` in `set`.
pub fn stage_plots(report: &EvalReport, set: &mut OutputSet, sub: &str) -> Result<()> {
    let mut add = |name: String, img: &RgbImage| -> Result<()> {
        let bytes = png(img, &set.path(&name))?;
        set.add(&name, &bytes)?;
        Ok(())
    };
    add(format!("{sub}/mjae_boxplot.png"), &boxplot(report))?;
    let mut used = std::collections::HashSet::new();
    for k in 0..report.trials.len() {
        if let Some(img) = waveforms(report, k) {
            // Trial names that differ only in characters a file name cannot hold stay apart.
            let base = file_safe(&report.trials[k].trial);
            let mut name = base.clone();
            let mut n = 2;
            while !used.insert(name.clone()) {
                name = format!("{base}_{n}");
                n += 1;
            }
            add(format!("{sub}/waveforms_{name}.png"), &img)?;
        }
    }
    Ok(())
}

/// Waveform panels for any named series over one time base: one panel per group, each group a
/// pair of curves (right in red, left in blue, as gait reports draw them). NaN samples are holes.
pub fn series_panels(title: &str, time: &[f64], panels: &[(&str, &[f64], &[f64])]) -> RgbImage {
    let (panel_h, left, right, top) = (150i64, 70i64, 20i64, 40i64);
    let w = 900i64;
    let panels = &panels[..panels.len().min(MAX_PANELS)];
    let h = top + panel_h * panels.len().max(1) as i64 + 44;
    let mut img = RgbImage::from_pixel(w as u32, h as u32, WHITE);
    text(&mut img, left, 8, title, BLACK);
    text(&mut img, w - right - 160, 8, "RIGHT", RAW);
    text(&mut img, w - right - 90, 8, "LEFT", CORR);
    let (t0, t1) = time.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &t| (a.min(t), b.max(t)));
    if !t0.is_finite() {
        return img;
    }
    let xa = Axis { lo: t0, hi: t1, p0: left, p1: w - right };
    for (k, (name, r, l)) in panels.iter().enumerate() {
        let y_top = top + panel_h * k as i64 + 14;
        let y_bot = top + panel_h * (k as i64 + 1) - 18;
        let (lo, hi) = r
            .iter()
            .chain(l.iter())
            .filter(|v| v.is_finite())
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| (a.min(v), b.max(v)));
        text(&mut img, left + 6, y_top - 12, &format!("{name} (DEG)"), BLACK);
        if !lo.is_finite() {
            continue;
        }
        let pad = ((hi - lo) * 0.05).max(0.5);
        let ya = Axis { lo: lo - pad, hi: hi + pad, p0: y_bot, p1: y_top };
        y_axis(&mut img, &ya, left, w - right, "");
        line(&mut img, (left, y_bot), (w - right, y_bot), BLACK);
        for (vals, colour) in [(r, RAW), (l, CORR)] {
            let pts: Vec<Option<(i64, i64)>> =
                time.iter().zip(vals.iter()).map(|(&t, &v)| v.is_finite().then(|| (xa.px(t), ya.px(v)))).collect();
            for s in pts.windows(2) {
                if let (Some(a), Some(b)) = (s[0], s[1]) {
                    line(&mut img, a, b, colour);
                }
            }
        }
    }
    time_axis(&mut img, &xa, h - 38, w - right);
    img
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_glyph_is_three_by_five() {
        for (c, g) in FONT {
            assert_eq!(g.len(), 15, "glyph {c:?}");
        }
        assert_eq!(tick_step(10.0, 5.0), 2.0);
        assert_eq!(fmt_tick(0.25, 0.05), "0.25");
    }

    #[test]
    fn ticks_end_for_any_finite_range() {
        // Times around 1e16 s with 2 s steps: the step is below half the float spacing, so an
        // accumulating loop never advanced (issue 22).
        let (t, _) = ticks(1e16, 1e16 + 2.0, 8.0);
        assert!(!t.is_empty() && t.len() <= MAX_TICKS, "{t:?}");
        assert!(t.windows(2).all(|w| w[1] > w[0]), "{t:?}");
        let (t, _) = ticks(1e300, 1e300 + 1e285, 8.0);
        assert!(t.len() <= MAX_TICKS);
        for (lo, hi) in [(-f64::MAX, f64::MAX), (0.0, f64::MIN_POSITIVE), (5.0, 5.0), (f64::NAN, 1.0), (1.0, -1.0)] {
            assert!(ticks(lo, hi, 5.0).0.len() <= MAX_TICKS, "{lo} {hi}");
        }
        assert_eq!(ticks(0.0, 10.0, 5.0).0, vec![0.0, 2.0, 4.0, 6.0, 8.0, 10.0]);
    }

    #[test]
    fn series_panels_draw_huge_times_and_values() {
        let time: Vec<f64> = (0..50).map(|i| 1e16 + 2.0 * (i / 25) as f64).collect();
        let r: Vec<f64> = (0..50).map(|i| if i == 7 { 1e308 } else { i as f64 }).collect();
        let l = vec![-1e308; 50];
        let img = series_panels("huge", &time, &[("x", &r, &l)]);
        assert_eq!(img.width(), 900);
    }

    #[test]
    fn panels_are_bounded() {
        let time = [0.0, 1.0];
        let v = [0.0, 1.0];
        let panels: Vec<(&str, &[f64], &[f64])> = (0..10_000).map(|_| ("j", &v[..], &v[..])).collect();
        let img = series_panels("many", &time, &panels);
        assert!(img.height() as usize <= 40 + 150 * MAX_PANELS + 44);
    }
}
