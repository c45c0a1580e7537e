//! Charts drawn with `plotters` (docs/plots.md): the waveform panels of `fit` and `infer`
//! sequences, and `eval`'s per-joint MJAE box plots and per-trial waveform overlays, as PNG
//! (plotters' bitmap backend) or SVG, with axis ticks, units and legends. Text is set in the
//! embedded DejaVu Sans (assets/fonts, Bitstream Vera licence), so a chart renders the same on
//! every machine, with no system fonts.
//!
//! Inputs come from fits and files, so nothing here may panic on odd numbers: non-finite samples
//! are holes, an empty or flat range gets a unit's padding, huge values are clamped into a range
//! whose span is finite, and time axes run from the first sample (`time − t₀`) so a clock of 1e16 s
//! still has distinct ticks.

use plotters::coord::Shift;
use plotters::prelude::*;

use crate::metrics::report::EvalReport;

/// Most panels in one chart (the rest are named in the title).
pub const MAX_PANELS: usize = 48;

/// Output format of a chart.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// PNG bytes (bitmap backend, RGB).
    Png,
    /// SVG text.
    Svg,
}

impl Format {
    /// The file extension.
    pub fn ext(self) -> &'static str {
        match self {
            Format::Png => "png",
            Format::Svg => "svg",
        }
    }
}

/// Why a chart could not be drawn or encoded.
#[derive(Debug, thiserror::Error)]
#[error("chart: {0}")]
pub struct ChartError(String);

const FAMILY: &str = "b3d-sans";
const FONT: &[u8] = include_bytes!("../assets/fonts/DejaVuSans.ttf");

fn font() -> Result<(), ChartError> {
    static ONCE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    let ok = *ONCE.get_or_init(|| plotters::style::register_font(FAMILY, FontStyle::Normal, FONT).is_ok());
    if ok {
        Ok(())
    } else {
        Err(ChartError("the embedded font did not load".into()))
    }
}

const RIGHT: RGBColor = RGBColor(200, 60, 45);
const LEFT: RGBColor = RGBColor(33, 102, 172);
const REFERENCE: RGBColor = RGBColor(40, 40, 40);

fn err<E: std::fmt::Display>(e: E) -> ChartError {
    ChartError(e.to_string())
}

/// A chart drawn on a bitmap canvas.
type DrawPng<'a> = &'a dyn Fn(&DrawingArea<BitMapBackend, Shift>) -> Result<(), ChartError>;
/// The same chart drawn on an SVG canvas.
type DrawSvg<'a> = &'a dyn Fn(&DrawingArea<SVGBackend, Shift>) -> Result<(), ChartError>;

/// The legend of the labelled series, in the upper right corner.
fn legend<'a, DB: DrawingBackend + 'a>(
    chart: &mut ChartContext<
        'a,
        DB,
        Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
    >,
) -> Result<(), ChartError> {
    chart
        .configure_series_labels()
        .label_font((FAMILY, 12))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.3))
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(err)
}

/// Draw with `f` (PNG) or `g` (SVG) on a `w` × `h` canvas and encode it.
fn render(w: u32, h: u32, fmt: Format, f: DrawPng, g: DrawSvg) -> Result<Vec<u8>, ChartError> {
    font()?;
    match fmt {
        Format::Png => {
            let mut buf = vec![255u8; w as usize * h as usize * 3];
            {
                let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
                f(&root)?;
                root.present().map_err(err)?;
            }
            let img = image::RgbImage::from_raw(w, h, buf).ok_or_else(|| ChartError("canvas size".into()))?;
            let mut png = Vec::new();
            img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png).map_err(err)?;
            Ok(png)
        }
        Format::Svg => {
            let mut s = String::new();
            {
                let root = SVGBackend::with_string(&mut s, (w, h)).into_drawing_area();
                g(&root)?;
                root.present().map_err(err)?;
            }
            Ok(s.into_bytes())
        }
    }
}

/// A plotting range for the finite values of `v`: padded by 5% (at least `min_pad`), never
/// empty, its span finite.
fn range(v: impl Iterator<Item = f64>, min_pad: f64) -> Option<(f64, f64)> {
    let lim = f64::MAX / 8.0;
    let (lo, hi) = v
        .filter(|x| x.is_finite())
        .map(|x| x.clamp(-lim, lim))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| (a.min(x), b.max(x)));
    if !lo.is_finite() {
        return None;
    }
    let pad = ((hi - lo) * 0.05).max(min_pad).min(lim);
    Some(((lo - pad).max(-lim * 2.0), (hi + pad).min(lim * 2.0)))
}

/// Runs of consecutive finite points (a NaN is a hole in the curve).
fn runs(t: &[f64], v: &[f64]) -> Vec<Vec<(f64, f64)>> {
    let lim = f64::MAX / 8.0;
    let mut out = vec![Vec::new()];
    for (&x, &y) in t.iter().zip(v) {
        if x.is_finite() && y.is_finite() {
            if let Some(r) = out.last_mut() {
                r.push((x, y.clamp(-lim, lim)));
            }
        } else if out.last().is_some_and(|r| !r.is_empty()) {
            out.push(Vec::new());
        }
    }
    out.retain(|r| !r.is_empty());
    out
}

/// Times from the first finite one, with the x-axis caption that says so.
fn relative(time: &[f64]) -> (Vec<f64>, String) {
    let t0 = time.iter().copied().find(|t| t.is_finite()).unwrap_or(0.0);
    if t0.abs() < 1e4 {
        (time.to_vec(), "time (s)".into())
    } else {
        (time.iter().map(|t| t - t0).collect(), format!("time − {t0:.6e} s (s)"))
    }
}

fn label_panels(shown: usize, total: usize) -> String {
    if total > shown {
        format!(" (first {shown} of {total} shown)")
    } else {
        String::new()
    }
}

/// Waveform panels of named right/left pairs over one time base (right red, left blue, as gait
/// reports draw them), degrees; NaN samples are holes. `title` heads the chart.
pub fn series_panels(
    title: &str,
    time: &[f64],
    panels: &[(&str, &[f64], &[f64])],
    fmt: Format,
) -> Result<Vec<u8>, ChartError> {
    let shown = &panels[..panels.len().min(MAX_PANELS)];
    let (w, ph) = (900u32, 190u32);
    let h = 50 + ph * shown.len().max(1) as u32;
    let title = format!("{title}{}", label_panels(shown.len(), panels.len()));
    macro_rules! draw {
        ($root:expr) => {{
            let root = $root;
            root.fill(&WHITE).map_err(err)?;
            let (head, body) = root.split_vertically(50);
            head.draw_text(&title, &(FAMILY, 20).into_font().color(&BLACK), (70, 14)).map_err(err)?;
            let (t, xdesc) = relative(time);
            let Some((t0, t1)) = range(t.iter().copied(), 0.0) else { return Ok(()) };
            let areas = body.split_evenly((shown.len().max(1), 1));
            for (k, ((name, r, l), area)) in shown.iter().zip(&areas).enumerate() {
                let yr = range(r.iter().chain(l.iter()).copied(), 0.5).unwrap_or((-1.0, 1.0));
                let mut chart = ChartBuilder::on(area)
                    .caption(format!("{name}"), (FAMILY, 15))
                    .margin_left(10)
                    .margin_right(20)
                    .x_label_area_size(if k + 1 == shown.len() { 36 } else { 22 })
                    .y_label_area_size(56)
                    .build_cartesian_2d(t0..t1, yr.0..yr.1)
                    .map_err(err)?;
                let mut mesh = chart.configure_mesh();
                mesh.label_style((FAMILY, 12))
                    .y_desc("deg")
                    .y_labels(6)
                    .x_labels(12)
                    .light_line_style(RGBColor(240, 240, 240));
                if k + 1 == shown.len() {
                    mesh.x_desc(xdesc.as_str());
                }
                mesh.draw().map_err(err)?;
                for (vals, colour, side) in [(r, RIGHT, "right"), (l, LEFT, "left")] {
                    for (i, run) in runs(&t, vals).into_iter().enumerate() {
                        let s = chart.draw_series(LineSeries::new(run, colour.stroke_width(2))).map_err(err)?;
                        if i == 0 && k == 0 {
                            s.label(side).legend(move |(x, y)| {
                                PathElement::new(vec![(x, y), (x + 18, y)], colour.stroke_width(2))
                            });
                        }
                    }
                }
                if k == 0 {
                    legend(&mut chart)?;
                }
            }
            Ok(())
        }};
    }
    render(w, h, fmt, &|root| draw!(root), &|root| draw!(root))
}

/// Three significant digits, without an exponent for everyday magnitudes.
fn sig3(x: f64) -> String {
    let a = x.abs();
    match a {
        _ if a == 0.0 || !a.is_finite() => format!("{x}"),
        _ if !(1e-3..1e5).contains(&a) => format!("{x:.2e}"),
        _ if a >= 100.0 => format!("{x:.0}"),
        _ if a >= 10.0 => format!("{x:.1}"),
        _ if a >= 1.0 => format!("{x:.2}"),
        _ => format!("{x:.3}"),
    }
}

/// One panel of [`step_panels`]: title, y unit, log-scale y, and named series (NaN = hole).
pub type StepPanel<'a> = (&'a str, &'a str, bool, Vec<(&'a str, &'a [f64])>);

const SERIES: [RGBColor; 4] =
    [RGBColor(200, 60, 45), RGBColor(33, 102, 172), RGBColor(40, 40, 40), RGBColor(90, 160, 60)];

/// Training dynamics over optimiser steps (docs/plots.md#training): one panel per quantity with
/// its series, an optional dashed vertical line at `switch` (the cold → warm LM start).
pub fn step_panels(
    title: &str,
    steps: &[f64],
    panels: &[StepPanel],
    switch: Option<f64>,
    fmt: Format,
) -> Result<Vec<u8>, ChartError> {
    let shown = &panels[..panels.len().min(MAX_PANELS)];
    let (w, ph) = (900u32, 220u32);
    let h = 50 + ph * shown.len().max(1) as u32;
    macro_rules! draw {
        ($root:expr) => {{
            let root = $root;
            root.fill(&WHITE).map_err(err)?;
            let (head, body) = root.split_vertically(50);
            head.draw_text(title, &(FAMILY, 20).into_font().color(&BLACK), (70, 14)).map_err(err)?;
            let Some((s0, s1)) = range(steps.iter().copied(), 0.5) else { return Ok(()) };
            let areas = body.split_evenly((shown.len().max(1), 1));
            for (k, ((name, unit, log, series), area)) in shown.iter().zip(&areas).enumerate() {
                // A log axis plots log10 of the positive values; its ticks name the powers.
                let tr = |v: f64| {
                    if *log {
                        if v > 0.0 {
                            v.log10()
                        } else {
                            f64::NAN
                        }
                    } else {
                        v
                    }
                };
                let yr = range(series.iter().flat_map(|(_, v)| v.iter().map(|&x| tr(x))), 0.05).unwrap_or((0.0, 1.0));
                let mut chart = ChartBuilder::on(area)
                    .caption(name.to_string(), (FAMILY, 15))
                    .margin_left(10)
                    .margin_right(20)
                    .x_label_area_size(if k + 1 == shown.len() { 36 } else { 22 })
                    .y_label_area_size(64)
                    .build_cartesian_2d(s0..s1, yr.0..yr.1)
                    .map_err(err)?;
                let fmt_y = |v: &f64| sig3(if *log { 10f64.powf(*v) } else { *v });
                let mut mesh = chart.configure_mesh();
                mesh.label_style((FAMILY, 12))
                    .y_desc(if *log { format!("{unit} (log)") } else { unit.to_string() })
                    .y_labels(6)
                    .y_label_formatter(&fmt_y)
                    .x_labels(12)
                    .light_line_style(RGBColor(240, 240, 240));
                if k + 1 == shown.len() {
                    mesh.x_desc("step");
                }
                mesh.draw().map_err(err)?;
                if let Some(sw) = switch.filter(|s| s.is_finite() && (s0..=s1).contains(s)) {
                    let dash =
                        DashedLineSeries::new(vec![(sw, yr.0), (sw, yr.1)], 6, 4, RGBColor(120, 120, 120).into());
                    chart.draw_series(dash).map_err(err)?;
                }
                for (i, (label, vals)) in series.iter().enumerate() {
                    let colour = SERIES[i % SERIES.len()];
                    let v: Vec<f64> = vals.iter().map(|&x| tr(x)).collect();
                    for (j, run) in runs(steps, &v).into_iter().enumerate() {
                        let s = chart.draw_series(LineSeries::new(run, colour.stroke_width(2))).map_err(err)?;
                        if j == 0 {
                            let label = label.to_string();
                            s.label(label).legend(move |(x, y)| {
                                PathElement::new(vec![(x, y), (x + 18, y)], colour.stroke_width(2))
                            });
                        }
                    }
                }
                legend(&mut chart)?;
            }
            Ok(())
        }};
    }
    render(w, h, fmt, &|root| draw!(root), &|root| draw!(root))
}

/// One gait-cycle panel: its title and the right and left cycles (each 0–100 %, degrees).
pub type CyclePanel<'a> = (&'a str, &'a [Cycle], &'a [Cycle]);
/// One gait cycle resampled to 0, 1, …, 100 %.
pub type Cycle = [f64; crate::ik::cycles::POINTS];

/// Mean ± SD over gait cycles, one panel per angle: per side the mean curve over its cycles
/// (0–100 % from heel strike to the next) and a band of one standard deviation, degrees.
pub fn cycle_panels(title: &str, panels: &[CyclePanel], fmt: Format) -> Result<Vec<u8>, ChartError> {
    use crate::ik::cycles::mean_sd;
    let shown = &panels[..panels.len().min(MAX_PANELS)];
    let (w, ph) = (900u32, 190u32);
    let h = 50 + ph * shown.len().max(1) as u32;
    let title = format!("{title}{}", label_panels(shown.len(), panels.len()));
    macro_rules! draw {
        ($root:expr) => {{
            let root = $root;
            root.fill(&WHITE).map_err(err)?;
            let (head, body) = root.split_vertically(50);
            head.draw_text(&title, &(FAMILY, 20).into_font().color(&BLACK), (70, 14)).map_err(err)?;
            let areas = body.split_evenly((shown.len().max(1), 1));
            for (k, ((name, r, l), area)) in shown.iter().zip(&areas).enumerate() {
                let stats = [(mean_sd(r), RIGHT, "right", r.len()), (mean_sd(l), LEFT, "left", l.len())];
                let all =
                    stats.iter().flat_map(|((m, sd), ..)| m.iter().zip(sd.iter()).flat_map(|(m, s)| [m - s, m + s]));
                let yr = range(all, 0.5).unwrap_or((-1.0, 1.0));
                let mut chart = ChartBuilder::on(area)
                    .caption(format!("{name}"), (FAMILY, 15))
                    .margin_left(10)
                    .margin_right(20)
                    .x_label_area_size(if k + 1 == shown.len() { 36 } else { 22 })
                    .y_label_area_size(56)
                    .build_cartesian_2d(0.0..100.0, yr.0..yr.1)
                    .map_err(err)?;
                let mut mesh = chart.configure_mesh();
                mesh.label_style((FAMILY, 12))
                    .y_desc("deg")
                    .y_labels(6)
                    .x_labels(11)
                    .light_line_style(RGBColor(240, 240, 240));
                if k + 1 == shown.len() {
                    mesh.x_desc("% gait cycle (heel strike to heel strike)");
                }
                mesh.draw().map_err(err)?;
                for ((mean, sd), colour, side, n) in stats {
                    if n == 0 {
                        continue;
                    }
                    let x = |i: usize| i as f64;
                    let mut band: Vec<(f64, f64)> = (0..mean.len()).map(|i| (x(i), mean[i] + sd[i])).collect();
                    band.extend((0..mean.len()).rev().map(|i| (x(i), mean[i] - sd[i])));
                    chart.draw_series([Polygon::new(band, colour.mix(0.18).filled())]).map_err(err)?;
                    let s = chart
                        .draw_series(LineSeries::new((0..mean.len()).map(|i| (x(i), mean[i])), colour.stroke_width(2)))
                        .map_err(err)?;
                    if k == 0 {
                        s.label(format!("{side}: mean ± SD of {n} cycle(s)"))
                            .legend(move |(a, b)| PathElement::new(vec![(a, b), (a + 18, b)], colour.stroke_width(2)));
                    }
                }
                if k == 0 {
                    legend(&mut chart)?;
                }
            }
            Ok(())
        }};
    }
    render(w, h, fmt, &|root| draw!(root), &|root| draw!(root))
}

/// Quartiles, whiskers (the furthest values within 1.5 IQR) and the outliers of `v`.
fn box_stats(v: &[f64]) -> Option<(f64, f64, f64, f64, f64, Vec<f64>)> {
    let v: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    let q = |p| crate::metrics::angles::quantile(&v, p).ok();
    let (q1, med, q3) = (q(0.25)?, q(0.5)?, q(0.75)?);
    let (lo_f, hi_f) = (q1 - 1.5 * (q3 - q1), q3 + 1.5 * (q3 - q1));
    let inside: Vec<f64> = v.iter().copied().filter(|x| (lo_f..=hi_f).contains(x)).collect();
    let lo = inside.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = inside.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let out = v.iter().copied().filter(|x| !(lo_f..=hi_f).contains(x)).collect();
    Some((lo, q1, med, q3, hi, out))
}

/// Per-joint box plots of the per-trial MJAE, raw beside bias-corrected.
pub fn mjae_boxplot(report: &EvalReport, fmt: Format) -> Result<Vec<u8>, ChartError> {
    let shown = report.joints.len().min(MAX_PANELS);
    let w = (110 + 120 * shown as u32).max(480);
    let h = 460u32;
    let title = format!(
        "{}: MJAE per trial, {} trial(s){}",
        report.method,
        report.trials.len(),
        label_panels(shown, report.joints.len())
    );
    let names: Vec<String> = report.joints.iter().take(shown).map(|j| j.joint.clone()).collect();
    let vals = |k: usize, side: usize| -> Vec<f64> {
        report.trials.iter().map(|t| if side == 0 { t.mjae_raw[k] } else { t.mjae_corrected[k] }).collect()
    };
    macro_rules! draw {
        ($root:expr) => {{
            let root = $root;
            root.fill(&WHITE).map_err(err)?;
            let all = (0..shown).flat_map(|k| vals(k, 0).into_iter().chain(vals(k, 1)));
            let (_, hi) = range(all.chain([0.0]), 0.5).unwrap_or((0.0, 1.0));
            let fmt_x = |x: &f64| {
                let k = x.round();
                if (x - k).abs() < 1e-6 && k >= 0.0 && (k as usize) < names.len() {
                    names[k as usize].clone()
                } else {
                    String::new()
                }
            };
            let mut chart = ChartBuilder::on(&root)
                .caption(&title, (FAMILY, 18))
                .margin(14)
                .x_label_area_size(60)
                .y_label_area_size(60)
                .build_cartesian_2d(-0.5..(shown.max(1) as f64 - 0.5), 0.0..hi)
                .map_err(err)?;
            chart
                .configure_mesh()
                .disable_x_mesh()
                .x_labels(shown.max(1))
                .x_label_formatter(&fmt_x)
                .label_style((FAMILY, 12))
                .y_desc("MJAE (deg)")
                .draw()
                .map_err(err)?;
            for (side, colour, label) in [(0usize, RIGHT, "raw"), (1, LEFT, "bias-corrected")] {
                let dx = if side == 0 { -0.18 } else { 0.18 };
                let mut first = true;
                for k in 0..shown {
                    let Some((lo, q1, med, q3, whi, out)) = box_stats(&vals(k, side)) else { continue };
                    let x = k as f64 + dx;
                    let half = 0.14;
                    let s = chart
                        .draw_series([Rectangle::new([(x - half, q1), (x + half, q3)], colour.mix(0.25).filled())])
                        .map_err(err)?;
                    if first {
                        s.label(label).legend(move |(a, b)| {
                            Rectangle::new([(a, b - 5), (a + 14, b + 5)], colour.mix(0.5).filled())
                        });
                        first = false;
                    }
                    let st = colour.stroke_width(2);
                    chart
                        .draw_series([
                            PathElement::new(
                                vec![(x - half, q1), (x + half, q1), (x + half, q3), (x - half, q3), (x - half, q1)],
                                st,
                            ),
                            PathElement::new(vec![(x - half, med), (x + half, med)], colour.stroke_width(3)),
                            PathElement::new(vec![(x, q1), (x, lo)], st),
                            PathElement::new(vec![(x, q3), (x, whi)], st),
                            PathElement::new(vec![(x - half / 2.0, lo), (x + half / 2.0, lo)], st),
                            PathElement::new(vec![(x - half / 2.0, whi), (x + half / 2.0, whi)], st),
                        ])
                        .map_err(err)?;
                    chart.draw_series(out.into_iter().map(|o| Circle::new((x, o), 3, colour.filled()))).map_err(err)?;
                }
            }
            legend(&mut chart)?;
            Ok(())
        }};
    }
    render(w, h, fmt, &|root| draw!(root), &|root| draw!(root))
}

/// One `eval` trial: the reference curve, the raw and the bias-corrected prediction at the
/// scored instants, one panel per joint; `None` if the report has no waveforms for `trial`.
pub fn eval_waveforms(report: &EvalReport, trial: usize, fmt: Format) -> Option<Result<Vec<u8>, ChartError>> {
    let wf = report.waveforms.get(trial)?;
    let shown = report.joints.len().min(MAX_PANELS);
    let (w, ph) = (900u32, 190u32);
    let h = 50 + ph * shown.max(1) as u32;
    let title = format!(
        "{} ({}): {} instants scored{}",
        wf.trial,
        report.method,
        wf.time.len(),
        label_panels(shown, report.joints.len())
    );
    // A hole in the reference stays a hole: drawing across it would show data that is not there.
    let mut dts: Vec<f64> = wf.ref_time.windows(2).map(|t| t[1] - t[0]).collect();
    dts.sort_by(f64::total_cmp);
    let max_gap = dts.get(dts.len() / 2).map_or(f64::INFINITY, |m| 3.0 * m);
    macro_rules! draw {
        ($root:expr) => {{
            let root = $root;
            root.fill(&WHITE).map_err(err)?;
            let (head, body) = root.split_vertically(50);
            head.draw_text(&title, &(FAMILY, 18).into_font().color(&BLACK), (70, 14)).map_err(err)?;
            let t0 = wf.time.iter().chain(&wf.ref_time).copied().find(|t| t.is_finite()).unwrap_or(0.0);
            let shift = if t0.abs() < 1e4 { 0.0 } else { t0 };
            let xdesc = if shift == 0.0 { "time (s)".to_string() } else { format!("time − {shift:.6e} s (s)") };
            let rel = |v: &[f64]| -> Vec<f64> { v.iter().map(|t| t - shift).collect() };
            let (tp, tr) = (rel(&wf.time), rel(&wf.ref_time));
            let Some((x0, x1)) = range(tp.iter().chain(&tr).copied(), 0.0) else { return Ok(()) };
            let areas = body.split_evenly((shown.max(1), 1));
            for (k, (j, area)) in report.joints.iter().take(shown).zip(&areas).enumerate() {
                let corr: Vec<f64> = wf.pred[k].iter().map(|v| v - wf.bias[k]).collect();
                let yr =
                    range(wf.ref_full[k].iter().chain(&wf.pred[k]).chain(&corr).copied(), 0.5).unwrap_or((-1.0, 1.0));
                let mut chart = ChartBuilder::on(area)
                    .caption(&j.joint, (FAMILY, 15))
                    .margin_left(10)
                    .margin_right(20)
                    .x_label_area_size(if k + 1 == shown { 36 } else { 22 })
                    .y_label_area_size(56)
                    .build_cartesian_2d(x0..x1, yr.0..yr.1)
                    .map_err(err)?;
                let mut mesh = chart.configure_mesh();
                mesh.label_style((FAMILY, 12))
                    .y_desc("deg")
                    .y_labels(6)
                    .x_labels(12)
                    .light_line_style(RGBColor(240, 240, 240));
                if k + 1 == shown {
                    mesh.x_desc(xdesc.as_str());
                }
                mesh.draw().map_err(err)?;
                // The reference, split at its holes and at gaps longer than three steps.
                let mut segs: Vec<Vec<(f64, f64)>> = vec![Vec::new()];
                for (i, (&t, &v)) in tr.iter().zip(&wf.ref_full[k]).enumerate() {
                    let jump = i > 0 && tr[i] - tr[i - 1] > max_gap;
                    if !v.is_finite() || jump {
                        segs.push(Vec::new());
                    }
                    if v.is_finite() {
                        if let Some(s) = segs.last_mut() {
                            s.push((t, v));
                        }
                    }
                }
                for (i, s) in segs.into_iter().filter(|s| !s.is_empty()).enumerate() {
                    let d = chart.draw_series(LineSeries::new(s, REFERENCE.stroke_width(2))).map_err(err)?;
                    if i == 0 && k == 0 {
                        d.label("reference")
                            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], REFERENCE.stroke_width(2)));
                    }
                }
                for (vals, colour, label) in
                    [(&wf.pred[k], RIGHT, "prediction, raw"), (&corr, LEFT, "prediction, bias-corrected")]
                {
                    for run in runs(&tp, vals) {
                        chart.draw_series(LineSeries::new(run, colour.mix(0.45).stroke_width(1))).map_err(err)?;
                    }
                    let pts: Vec<(f64, f64)> = runs(&tp, vals).into_iter().flatten().collect();
                    let d =
                        chart.draw_series(pts.into_iter().map(|p| Circle::new(p, 2, colour.filled()))).map_err(err)?;
                    if k == 0 {
                        d.label(label).legend(move |(x, y)| Circle::new((x + 9, y), 3, colour.filled()));
                    }
                }
                if k == 0 {
                    legend(&mut chart)?;
                }
            }
            Ok(())
        }};
    }
    Some(render(w, h, fmt, &|root| draw!(root), &|root| draw!(root)))
}

/// `em`'s per-marker chart (docs/em.md): the median residual (mm, top) and the weight w_k
/// (bottom) of every marker, before (grey) and after (red) the EM rounds; the x axis is the
/// marker index, every tenth named.
pub fn em_markers(
    names: &[String],
    residual_mm: [&[f64]; 2],
    weights: [&[f64]; 2],
    fmt: Format,
) -> Result<Vec<u8>, ChartError> {
    let n = names.len();
    let (w, h) = ((16 * n as u32 + 140).max(640), 640u32);
    let tick = |x: &f64| {
        let k = x.round();
        if (x - k).abs() < 1e-6 && k >= 0.0 && (k as usize) < n && (k as usize).is_multiple_of(10) {
            format!("{} {}", k as usize, names[k as usize])
        } else {
            String::new()
        }
    };
    macro_rules! draw {
        ($root:expr) => {{
            let root = $root;
            root.fill(&WHITE).map_err(err)?;
            let panels = root.split_evenly((2, 1));
            let rows: [(&str, [&[f64]; 2], f64); 2] =
                [("median residual (mm)", residual_mm, 0.5), ("weight w_k", weights, 0.05)];
            for (area, (label, series, pad)) in panels.iter().zip(rows) {
                let (lo, hi) =
                    range(series.iter().flat_map(|s| s.iter().copied()).chain([0.0]), pad).unwrap_or((0.0, 1.0));
                let mut chart = ChartBuilder::on(area)
                    .caption(format!("EM: {label} per marker"), (FAMILY, 16))
                    .margin(12)
                    .x_label_area_size(40)
                    .y_label_area_size(60)
                    .build_cartesian_2d(-0.5..(n.max(1) as f64 - 0.5), lo.min(0.0)..hi)
                    .map_err(err)?;
                chart
                    .configure_mesh()
                    .disable_x_mesh()
                    .x_labels(n.clamp(1, 12))
                    .x_label_formatter(&tick)
                    .label_style((FAMILY, 11))
                    .y_desc(label)
                    .x_desc("marker")
                    .draw()
                    .map_err(err)?;
                for (s, colour, name) in
                    [(series[0], REFERENCE.mix(0.5), "before"), (series[1], RIGHT.mix(1.0), "after")]
                {
                    let pts: Vec<(f64, f64)> =
                        s.iter().enumerate().filter(|(_, v)| v.is_finite()).map(|(k, v)| (k as f64, *v)).collect();
                    chart
                        .draw_series(pts.iter().map(|p| Circle::new(*p, 3, colour.filled())))
                        .map_err(err)?
                        .label(name)
                        .legend(move |(a, b)| Circle::new((a + 7, b), 4, colour.filled()));
                }
                legend(&mut chart)?;
            }
            Ok(())
        }};
    }
    render(w, h, fmt, &|root| draw!(root), &|root| draw!(root))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn png_size(bytes: &[u8]) -> (u32, u32) {
        let img = image::load_from_memory(bytes).unwrap();
        (img.width(), img.height())
    }

    #[test]
    fn series_panels_render_png_and_svg_with_text() {
        let t: Vec<f64> = (0..100).map(|i| i as f64 / 50.0).collect();
        let r: Vec<f64> = t.iter().map(|x| 30.0 * (std::f64::consts::TAU * x).sin()).collect();
        let mut l: Vec<f64> =
            t.iter().map(|x| 30.0 * (std::f64::consts::TAU * x + std::f64::consts::PI).sin()).collect();
        l[40..45].iter_mut().for_each(|v| *v = f64::NAN);
        let png = series_panels("walk", &t, &[("knee_flexion", &r, &l)], Format::Png).unwrap();
        assert_eq!(png_size(&png), (900, 240));
        let svg =
            String::from_utf8(series_panels("walk", &t, &[("knee_flexion", &r, &l)], Format::Svg).unwrap()).unwrap();
        for s in ["<svg", "knee_flexion", "deg", "time (s)", "right", "left"] {
            assert!(svg.contains(s), "{s} missing from the SVG");
        }
    }

    #[test]
    fn odd_numbers_never_panic() {
        let time: Vec<f64> = (0..50).map(|i| 1e16 + 2.0 * (i / 25) as f64).collect();
        let r: Vec<f64> = (0..50).map(|i| if i == 7 { 1e308 } else { i as f64 }).collect();
        let l = vec![-1e308; 50];
        for fmt in [Format::Png, Format::Svg] {
            series_panels("huge", &time, &[("x", &r, &l)], fmt).unwrap();
            let nan = vec![f64::NAN; 50];
            series_panels("nan", &time, &[("x", &nan, &nan)], fmt).unwrap();
            series_panels("empty", &[], &[], fmt).unwrap();
            let flat = vec![3.0; 50];
            series_panels("flat", &vec![5.0; 50], &[("x", &flat, &flat)], fmt).unwrap();
        }
    }

    #[test]
    fn cycle_panels_draw_bands_and_a_side_without_cycles() {
        let c: Vec<[f64; crate::ik::cycles::POINTS]> =
            (0..3).map(|k| std::array::from_fn(|i| (i as f64 / 16.0).sin() * 20.0 + k as f64)).collect();
        let png = cycle_panels("cycles", &[("knee flexion", &c, &[])], Format::Png).unwrap();
        assert_eq!(png_size(&png), (900, 240));
        let svg =
            String::from_utf8(cycle_panels("cycles", &[("knee flexion", &c, &[])], Format::Svg).unwrap()).unwrap();
        for s in ["% gait cycle", "right: mean ± SD of 3 cycle(s)", "<polygon"] {
            assert!(svg.contains(s), "{s} missing from the SVG");
        }
        assert!(!svg.contains("left: mean"));
    }

    #[test]
    fn panels_are_bounded() {
        let time = [0.0, 1.0];
        let v = [0.0, 1.0];
        let panels: Vec<(&str, &[f64], &[f64])> = (0..10_000).map(|_| ("j", &v[..], &v[..])).collect();
        let png = series_panels("many", &time, &panels, Format::Png).unwrap();
        assert_eq!(png_size(&png).1, 50 + 190 * MAX_PANELS as u32);
    }
}
