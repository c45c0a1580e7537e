//! Manifests (docs/cohorts.md#manifests): one input per line, or a CSV with a header naming
//! the columns; every row gets an output name, unique in the manifest.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use super::CohortError;

/// Columns a CSV manifest may have.
pub const COLUMNS: [&str; 8] = ["input", "name", "subject", "reference", "boxes", "fps", "markerset", "static"];

/// One input of a cohort.
#[derive(Clone, Debug, PartialEq)]
pub struct Row {
    /// 1-based line in the manifest.
    pub line: usize,
    /// 0-based position among the rows (what sharding partitions).
    pub index: usize,
    /// The input (marker file, image, folder, list, prediction), resolved against the
    /// manifest's folder.
    pub input: PathBuf,
    /// Output stem: the `name` column, else the input's file stem.
    pub name: String,
    /// Subject label (shared-subject fits, EM).
    pub subject: Option<String>,
    /// Reference series for scoring (`eval`, `merge`).
    pub reference: Option<PathBuf>,
    /// `infer`: a boxes JSON for this input.
    pub boxes: Option<PathBuf>,
    /// `infer`: frame rate of a sequence.
    pub fps: Option<f64>,
    /// `fit`: the marker set.
    pub markerset: Option<PathBuf>,
    /// `fit`: a static trial.
    pub static_trial: Option<PathBuf>,
}

/// The rows of a manifest file.
#[derive(Clone, Debug, PartialEq)]
pub struct Manifest {
    /// The file, as given.
    pub file: PathBuf,
    /// Rows in file order.
    pub rows: Vec<Row>,
}

/// Fields of one CSV line (RFC 4180 quoting: `"a, b"`, `""` for a quote).
fn fields(line: &str) -> Result<Vec<String>, String> {
    let mut out = Vec::new();
    let mut cur = String::new();
    let mut chars = line.chars().peekable();
    let mut quoted = false;
    let mut was_quoted = false;
    while let Some(c) = chars.next() {
        match (quoted, c) {
            (true, '"') if chars.peek() == Some(&'"') => {
                cur.push('"');
                chars.next();
            }
            (true, '"') => quoted = false,
            (true, c) => cur.push(c),
            (false, '"') if cur.trim().is_empty() && !was_quoted => {
                cur.clear();
                quoted = true;
                was_quoted = true;
            }
            (false, ',') => {
                out.push(if was_quoted {
                    std::mem::take(&mut cur)
                } else {
                    std::mem::take(&mut cur).trim().to_string()
                });
                was_quoted = false;
            }
            (false, c) if was_quoted && !c.is_whitespace() => return Err("text after a closing quote".into()),
            (false, c) => cur.push(c),
        }
    }
    if quoted {
        return Err("a quote is not closed".into());
    }
    out.push(if was_quoted { cur } else { cur.trim().to_string() });
    Ok(out)
}

/// Manifest lines are read whole: a cohort of a million inputs is a 100 MB file at most.
const MAX_BYTES: u64 = 256 << 20;

impl Manifest {
    /// Read and check a manifest; paths are resolved against its folder.
    pub fn read(path: &Path) -> Result<Manifest, CohortError> {
        let file = path.display().to_string();
        let meta = std::fs::metadata(path).map_err(|e| CohortError::Read { file: file.clone(), source: e })?;
        if meta.len() > MAX_BYTES {
            return Err(CohortError::Manifest {
                file,
                line: 0,
                message: format!("{} bytes; a manifest is at most {MAX_BYTES}", meta.len()),
            });
        }
        let text = std::fs::read_to_string(path).map_err(|e| CohortError::Read { file: file.clone(), source: e })?;
        Self::parse(&text, path)
    }

    /// Parse manifest text named `path` (its folder resolves relative inputs).
    pub fn parse(text: &str, path: &Path) -> Result<Manifest, CohortError> {
        let file = path.display().to_string();
        let base = path.parent().unwrap_or(Path::new(""));
        let bad = |line: usize, message: String| CohortError::Manifest { file: file.clone(), line, message };
        let resolve = |s: &str| if Path::new(s).is_absolute() { PathBuf::from(s) } else { base.join(s) };
        let lines: Vec<(usize, &str)> = text
            .lines()
            .enumerate()
            .map(|(i, l)| (i + 1, l.trim_end_matches('\r')))
            .filter(|(_, l)| !l.trim().is_empty() && !l.trim_start().starts_with('#'))
            .collect();
        let mut rows = Vec::with_capacity(lines.len());
        let header: Option<Vec<String>> = match lines.first() {
            Some((n, l)) => {
                let f = fields(l).map_err(|m| bad(*n, m))?;
                f.iter().any(|c| c.eq_ignore_ascii_case("input")).then_some(f)
            }
            None => None,
        };
        match header {
            None => {
                for (line, l) in &lines {
                    let input = l.trim();
                    rows.push(Row {
                        line: *line,
                        index: rows.len(),
                        input: resolve(input),
                        name: stem(input),
                        subject: None,
                        reference: None,
                        boxes: None,
                        fps: None,
                        markerset: None,
                        static_trial: None,
                    });
                }
            }
            Some(cols) => {
                let hline = lines[0].0;
                let mut at: HashMap<&str, usize> = HashMap::new();
                for (i, c) in cols.iter().enumerate() {
                    let c = c.to_ascii_lowercase();
                    let Some(known) = COLUMNS.iter().find(|k| **k == c) else {
                        return Err(bad(hline, format!("unknown column `{c}` (columns: {})", COLUMNS.join(", "))));
                    };
                    if at.insert(known, i).is_some() {
                        return Err(bad(hline, format!("column `{c}` given twice")));
                    }
                }
                for (line, l) in &lines[1..] {
                    let f = fields(l).map_err(|m| bad(*line, m))?;
                    if f.len() != cols.len() {
                        return Err(bad(*line, format!("{} fields, the header has {}", f.len(), cols.len())));
                    }
                    let get = |c: &str| at.get(c).map(|&i| f[i].as_str()).filter(|v| !v.is_empty());
                    let Some(input) = get("input") else { return Err(bad(*line, "the `input` field is empty".into())) };
                    let fps = match get("fps") {
                        Some(v) => match v.parse::<f64>() {
                            Ok(x) if x.is_finite() && x > 0.0 => Some(x),
                            _ => return Err(bad(*line, format!("fps `{v}`: expected a positive frame rate"))),
                        },
                        None => None,
                    };
                    rows.push(Row {
                        line: *line,
                        index: rows.len(),
                        input: resolve(input),
                        name: get("name").map(str::to_string).unwrap_or_else(|| stem(input)),
                        subject: get("subject").map(str::to_string),
                        reference: get("reference").map(resolve),
                        boxes: get("boxes").map(resolve),
                        fps,
                        markerset: get("markerset").map(resolve),
                        static_trial: get("static").map(resolve),
                    });
                }
            }
        }
        if rows.is_empty() {
            return Err(bad(0, "no input (blank lines and # comments only)".into()));
        }
        let mut seen: HashMap<&str, usize> = HashMap::new();
        for r in &rows {
            check_name(&r.name).map_err(|m| bad(r.line, m))?;
            if let Some(first) = seen.insert(r.name.as_str(), r.line) {
                return Err(bad(
                    r.line,
                    format!("output name `{}` is also line {first}'s: give one of them a `name`", r.name),
                ));
            }
        }
        Ok(Manifest { file: path.to_path_buf(), rows })
    }
}

/// The file stem of an input as written.
fn stem(input: &str) -> String {
    Path::new(input).file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default()
}

/// An output name is one plain file name: it must not leave the output folder or hide.
fn check_name(name: &str) -> Result<(), String> {
    if name.is_empty() {
        return Err("empty output name".into());
    }
    if name.starts_with('.') || name.contains(['/', '\\', '\0']) || name.chars().any(char::is_control) {
        return Err(format!(
            "output name `{}` must be a plain file name (no path, no leading dot)",
            name.escape_debug()
        ));
    }
    if name.len() > 200 {
        return Err(format!("output name of {} bytes; at most 200", name.len()));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Manifest, CohortError> {
        Manifest::parse(text, Path::new("/data/cohort/m.csv"))
    }

    #[test]
    fn plain_lists_take_stems_and_resolve_against_the_manifest() {
        let m = parse("# trials\n\na.trc\nsub/b.trc\n/abs/c.trc\n").unwrap();
        let names: Vec<&str> = m.rows.iter().map(|r| r.name.as_str()).collect();
        assert_eq!(names, ["a", "b", "c"]);
        assert_eq!(m.rows[1].input, PathBuf::from("/data/cohort/sub/b.trc"));
        assert_eq!(m.rows[2].input, PathBuf::from("/abs/c.trc"));
        assert_eq!((m.rows[0].line, m.rows[2].index), (3, 2));
    }

    #[test]
    fn csv_columns_in_any_order_with_quotes() {
        let m = parse("name,input,fps,reference\n\"s1, walk\",a.trc,,ref/a.mot\ns2,\"b \"\"x\"\".trc\",60,\n").unwrap();
        assert_eq!(m.rows[0].name, "s1, walk");
        assert_eq!(m.rows[0].reference, Some(PathBuf::from("/data/cohort/ref/a.mot")));
        assert_eq!(m.rows[1].input, PathBuf::from("/data/cohort/b \"x\".trc"));
        assert_eq!((m.rows[0].fps, m.rows[1].fps), (None, Some(60.0)));
    }

    #[test]
    fn bad_manifests_name_the_line() {
        for (text, want) in [
            ("input,speed\na,1\n", "m.csv:1: unknown column `speed`"),
            ("input,name\na.trc\n", "m.csv:2: 1 fields, the header has 2"),
            ("input,fps\na.trc,-3\n", "m.csv:2: fps `-3`"),
            ("a/x.trc\nb/x.trc\n", "m.csv:2: output name `x` is also line 1's"),
            ("input,name\na.trc,../up\n", "m.csv:2: output name `../up` must be a plain file name"),
            ("input,name\n,a\n", "m.csv:2: the `input` field is empty"),
            ("input\n\"a.trc\n", "m.csv:2: a quote is not closed"),
            ("# nothing\n\n", "no input"),
        ] {
            let e = parse(text).unwrap_err().to_string();
            assert!(e.contains(want), "{text:?}: {e}");
        }
    }
}
