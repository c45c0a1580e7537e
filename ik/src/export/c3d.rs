//! A marker trajectory as a float C3D file (Intel layout; docs/fit.md#exports), for
//! `fit --export-c3d`: the observed and the fitted markers in one file that gait-lab tools
//! (Vicon, Visual3D, Mokka, ezc3d) open.
//!
//! What is written: the 512-byte header (points, first and last frame, scale −1 for float
//! points, the data block, the rate), a parameter section with `POINT` (`USED`, `SCALE`, `RATE`,
//! `DATA_START`, `FRAMES`, `UNITS`, `LABELS` and blank `DESCRIPTIONS`, then `LABELS2`, … per
//! 255 points), `ANALOG` (`USED` 0: no analog channels; `RATE` the point rate) and `TRIAL`
//! (`ACTUAL_START_FIELD`/`ACTUAL_END_FIELD`, two 16-bit words each, for trials longer than the
//! header's 65 535 frames), then per frame and point x, y, z and the residual word as IEEE f32.
//! A missing sample has residual −1 (the format's "invalid") and zero coordinates; a valid one
//! residual 0. Coordinates are f32 in `units`: about 7 significant digits (0.1 µm at 1.5 m).
//!
//! Time is frame-based in C3D: frame `k` (1-based) is at `(k − 1) / rate`, so the first frame
//! written is `round(t₀ · rate) + 1` and the trajectory must be evenly sampled from there.

use super::ExportError;
use crate::markers::{MarkerTrajectory, Units};

/// Point labels per `LABELS` parameter (a dimension is one byte).
const LABELS_PER_PARAM: usize = 255;

/// The parameter records of one group, written in order.
struct Section {
    bytes: Vec<u8>,
    /// Start of the previous record's "next" word, patched when the next record is added.
    last_next: Option<usize>,
}

enum Data<'a> {
    Char(&'a [String], usize),
    Int(Vec<i16>),
    Float(Vec<f32>),
}

impl Section {
    fn link(&mut self) {
        if let Some(at) = self.last_next {
            // The offset counts from the start of the word itself.
            let next = (self.bytes.len() - at) as i16;
            self.bytes[at..at + 2].copy_from_slice(&next.to_le_bytes());
        }
    }

    fn head(&mut self, name: &str, id: i8) {
        self.link();
        self.bytes.push(name.len() as u8);
        self.bytes.push(id as u8);
        self.bytes.extend_from_slice(name.as_bytes());
        self.last_next = Some(self.bytes.len());
        self.bytes.extend_from_slice(&[0, 0]);
    }

    fn group(&mut self, name: &str, id: i8) {
        self.head(name, -id);
        self.bytes.push(0);
    }

    fn param(&mut self, group: i8, name: &str, data: Data<'_>) {
        self.head(name, group);
        match data {
            Data::Char(texts, width) => {
                self.bytes.push((-1i8) as u8);
                if texts.len() == 1 && width == texts[0].len() {
                    self.bytes.extend_from_slice(&[1, width as u8]);
                } else {
                    self.bytes.extend_from_slice(&[2, width as u8, texts.len() as u8]);
                }
                for t in texts {
                    let mut b = t.as_bytes().to_vec();
                    b.resize(width, b' ');
                    self.bytes.extend_from_slice(&b);
                }
            }
            Data::Int(v) => {
                self.bytes.extend_from_slice(&[2, 1, v.len() as u8]);
                v.iter().for_each(|x| self.bytes.extend_from_slice(&x.to_le_bytes()));
            }
            Data::Float(v) => {
                self.bytes.extend_from_slice(&[4, 1, v.len() as u8]);
                v.iter().for_each(|x| self.bytes.extend_from_slice(&x.to_le_bytes()));
            }
        }
        self.bytes.push(0);
    }
}

fn content(msg: String) -> ExportError {
    ExportError::Content { file: Default::default(), msg }
}

/// The C3D bytes of `traj` in `units` (see the module docs); the trajectory needs a rate (its
/// own, else its evenly spaced times), times ≥ 0, names of at most 255 bytes and at most
/// 65 535 points.
pub fn format_c3d(traj: &MarkerTrajectory, units: Units) -> Result<Vec<u8>, ExportError> {
    traj.validate().map_err(content)?;
    let n = traj.len();
    let np = traj.n_markers();
    if n == 0 {
        return Err(content("no frames to write".into()));
    }
    if np > usize::from(u16::MAX) {
        return Err(content(format!("{np} markers; a C3D holds at most 65535 points")));
    }
    let rate = traj.rate.unwrap_or_else(|| (n - 1) as f64 / (traj.times[n - 1] - traj.times[0]));
    if !(rate.is_finite() && rate > 0.0) {
        return Err(content("a C3D needs a frame rate: the trajectory declares none and has one frame".into()));
    }
    let t0 = traj.times[0];
    if t0.is_nan() || t0 < 0.0 {
        return Err(content(format!("the first frame is at {t0} s; C3D frames start at time 0 or later")));
    }
    let first = (t0 * rate).round() as u64 + 1;
    let last = first + n as u64 - 1;
    if last >= 1 << 32 {
        return Err(content(format!("frames {first} to {last} do not fit the format's 32-bit frame numbers")));
    }
    if let Some(name) = traj.names.iter().find(|s| s.len() > 255) {
        return Err(content(format!("marker `{}` has a name longer than 255 bytes", crate::text::sanitize(name))));
    }

    let mut s = Section { bytes: Vec::new(), last_next: None };
    s.group("POINT", 1);
    s.param(1, "USED", Data::Int(vec![np as u16 as i16]));
    s.param(1, "SCALE", Data::Float(vec![-1.0]));
    s.param(1, "RATE", Data::Float(vec![rate as f32]));
    // Patched below, once the parameter section's size is known.
    s.param(1, "DATA_START", Data::Int(vec![0]));
    let data_start_at = s.bytes.len() - 3;
    s.param(1, "FRAMES", Data::Int(vec![n.min(usize::from(u16::MAX)) as u16 as i16]));
    let unit = [units.label().to_string()];
    s.param(1, "UNITS", Data::Char(&unit, unit[0].len()));
    let width = traj.names.iter().map(String::len).max().unwrap_or(1).max(1);
    for (k, chunk) in traj.names.chunks(LABELS_PER_PARAM).enumerate() {
        let name = if k == 0 { "LABELS".to_string() } else { format!("LABELS{}", k + 1) };
        s.param(1, &name, Data::Char(chunk, width));
        let blank = vec![String::new(); chunk.len()];
        let name = if k == 0 { "DESCRIPTIONS".to_string() } else { format!("DESCRIPTIONS{}", k + 1) };
        s.param(1, &name, Data::Char(&blank, 1));
    }
    s.group("ANALOG", 2);
    s.param(2, "USED", Data::Int(vec![0]));
    s.param(2, "RATE", Data::Float(vec![rate as f32]));
    s.group("TRIAL", 3);
    let words = |f: u64| Data::Int(vec![(f & 0xffff) as u16 as i16, (f >> 16) as u16 as i16]);
    s.param(3, "ACTUAL_START_FIELD", words(first));
    s.param(3, "ACTUAL_END_FIELD", words(last));
    let param_blocks = (4 + s.bytes.len()).div_ceil(512);
    if param_blocks > 255 {
        return Err(content(format!("the parameter section needs {param_blocks} blocks; the format allows 255")));
    }
    let data_block = 2 + param_blocks;
    if data_block > usize::from(u16::MAX) {
        return Err(content("the parameter section is too large".into()));
    }
    s.bytes[data_start_at..data_start_at + 2].copy_from_slice(&(data_block as u16).to_le_bytes());

    let mut out = vec![0u8; 512];
    out[0] = 2;
    out[1] = 0x50;
    let h16 = |out: &mut Vec<u8>, word: usize, v: u16| out[2 * word - 2..2 * word].copy_from_slice(&v.to_le_bytes());
    h16(&mut out, 2, np as u16);
    h16(&mut out, 3, 0);
    h16(&mut out, 4, first.min(u64::from(u16::MAX)) as u16);
    h16(&mut out, 5, last.min(u64::from(u16::MAX)) as u16);
    h16(&mut out, 6, 0);
    out[12..16].copy_from_slice(&(-1.0f32).to_le_bytes());
    h16(&mut out, 9, data_block as u16);
    // One analog sample per frame at the point rate (ANALOG:RATE) with no channels: readers check
    // that the header's samples per frame equal the analog over the point rate.
    h16(&mut out, 10, 1);
    out[20..24].copy_from_slice(&(rate as f32).to_le_bytes());
    out.extend_from_slice(&[1, 0x50, param_blocks as u8, 84]);
    out.extend_from_slice(&s.bytes);
    out.resize(512 * (data_block - 1), 0);

    let per_metre = units.per_metre();
    out.reserve(n * np * 16);
    for frame in &traj.frames {
        for p in frame {
            let valid = p.iter().all(|c| c.is_finite());
            let words = if valid {
                [(p[0] * per_metre) as f32, (p[1] * per_metre) as f32, (p[2] * per_metre) as f32, 0.0]
            } else {
                [0.0, 0.0, 0.0, -1.0]
            };
            words.iter().for_each(|w| out.extend_from_slice(&w.to_le_bytes()));
        }
    }
    // Whole blocks, as readers that map the file by blocks expect.
    out.resize(out.len().div_ceil(512) * 512, 0);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn traj(np: usize, n: usize) -> MarkerTrajectory {
        let names = (0..np).map(|k| format!("m{k}")).collect();
        let times = (0..n).map(|f| (f + 3) as f64 / 50.0).collect();
        let frames = (0..n)
            .map(|f| {
                (0..np)
                    .map(|k| {
                        if (f + k) % 7 == 3 {
                            [f64::NAN; 3]
                        } else {
                            [0.001 * k as f64, 1.0 + f as f64 * 0.01, -0.25]
                        }
                    })
                    .collect()
            })
            .collect();
        MarkerTrajectory { names, times, rate: Some(50.0), frames, meta: None }
    }

    #[test]
    fn reads_back_with_gaps_labels_and_time_including_more_than_255_points() {
        for (np, n) in [(1, 1), (7, 5), (300, 3)] {
            let t = traj(np, n);
            let bytes = format_c3d(&t, Units::Millimetres).unwrap();
            let back = crate::markers::parse_c3d(&bytes, std::path::Path::new("t.c3d"), None).unwrap();
            assert_eq!(back.names, t.names);
            assert_eq!(back.rate, Some(50.0));
            for (f, (a, b)) in back.frames.iter().zip(&t.frames).enumerate() {
                assert!((back.times[f] - t.times[f]).abs() < 1e-12);
                for (p, q) in a.iter().zip(b) {
                    for i in 0..3 {
                        let ok = (p[i].is_nan() && q[i].is_nan()) || (p[i] - q[i]).abs() <= 2e-7 * q[i].abs().max(1e-3);
                        assert!(ok, "{p:?} vs {q:?}");
                    }
                }
            }
        }
    }

    #[test]
    fn refuses_what_c3d_cannot_hold() {
        let mut t = traj(2, 1);
        t.rate = None;
        assert!(format_c3d(&t, Units::Metres).unwrap_err().to_string().contains("frame rate"));
        let mut t = traj(2, 2);
        t.times = vec![-1.0, -0.98];
        assert!(format_c3d(&t, Units::Metres).unwrap_err().to_string().contains("time 0"));
    }
}
