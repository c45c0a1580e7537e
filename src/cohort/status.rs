//! Per-input status records (docs/cohorts.md#status): `<out>/.b3d-status/<name>.json`, written
//! atomically when an input starts (running), and when it ends (done with the size and hash of
//! every output, or failed with the message). A run skips a row whose record says done and whose
//! outputs are still those bytes; a killed run leaves `running`, which the next run retries.

use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use serde::{Deserialize, Serialize};

use super::{CohortError, Row, Shard};

/// Folder of the records, inside the output folder.
pub const STATUS_DIR: &str = ".b3d-status";

/// Where an input stands.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum State {
    /// Started and not finished (or killed).
    Running,
    /// Every output written.
    Done,
    /// Ended with an error.
    Failed,
}

/// One output file of a done input.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct OutputRecord {
    /// Path relative to the output folder.
    pub file: String,
    /// Size in bytes.
    pub bytes: u64,
    /// FNV-1a 64 of the contents, hex.
    pub fnv1a64: String,
}

/// The record of one input.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Status {
    /// The row's output name.
    pub name: String,
    /// The input, as resolved.
    pub input: String,
    /// Where it stands.
    pub state: State,
    /// Times it was started (1 on the first run).
    pub attempts: u32,
    /// The error of a failed input.
    pub message: Option<String>,
    /// The outputs of a done input.
    pub outputs: Vec<OutputRecord>,
    /// The shard that ran it, `I/N`.
    pub shard: String,
    /// Host and process of the last attempt.
    pub host: String,
    /// Process id of the last attempt.
    pub pid: u32,
    /// Start of the last attempt, seconds since the Unix epoch.
    pub started: f64,
    /// End of the last attempt.
    pub finished: Option<f64>,
}

fn now() -> f64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0.0, |d| d.as_secs_f64())
}

/// FNV-1a 64 of `bytes`: a cheap fingerprint that tells a changed output from the recorded one.
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| (h ^ b as u64).wrapping_mul(0x0100_0000_01b3))
}

/// The status records of one output folder.
#[derive(Clone, Debug)]
pub struct StatusDir {
    out: PathBuf,
    dir: PathBuf,
}

impl StatusDir {
    /// The records of output folder `out` (the folder is made when the first is written).
    pub fn new(out: &Path) -> StatusDir {
        StatusDir { out: out.to_path_buf(), dir: out.join(STATUS_DIR) }
    }

    /// The output folder.
    pub fn out(&self) -> &Path {
        &self.out
    }

    fn path(&self, name: &str) -> PathBuf {
        self.dir.join(format!("{name}.json"))
    }

    /// The record of `name`; `None` if there is none or it cannot be read (a damaged record
    /// counts as never run, so the input is processed again).
    pub fn read(&self, name: &str) -> Option<Status> {
        let text = std::fs::read_to_string(self.path(name)).ok()?;
        serde_json::from_str(&text).ok()
    }

    /// The record of `name` if it is done and every output it lists still has its recorded
    /// size and hash.
    pub fn done(&self, name: &str) -> Option<Status> {
        let s = self.read(name)?;
        if s.state != State::Done {
            return None;
        }
        let intact = s.outputs.iter().all(|o| {
            let p = self.out.join(&o.file);
            std::fs::read(&p).is_ok_and(|b| b.len() as u64 == o.bytes && format!("{:016x}", fnv1a64(&b)) == o.fnv1a64)
        });
        intact.then_some(s)
    }

    fn write(&self, s: &Status) -> Result<(), CohortError> {
        std::fs::create_dir_all(&self.dir)
            .map_err(|source| b3d_ik::io::WriteError { file: self.dir.clone(), source })?;
        let path = self.path(&s.name);
        let text = serde_json::to_vec_pretty(s)
            .map_err(|e| CohortError::Status { file: path.display().to_string(), message: e.to_string() })?;
        b3d_ik::io::write_atomic(&path, &text)?;
        Ok(())
    }

    /// Record that `row` starts (attempts counted across runs).
    pub fn start(&self, row: &Row, shard: Shard) -> Result<Status, CohortError> {
        let attempts = self.read(&row.name).map_or(0, |s| s.attempts) + 1;
        let s = Status {
            name: row.name.clone(),
            input: row.input.display().to_string(),
            state: State::Running,
            attempts,
            message: None,
            outputs: Vec::new(),
            shard: shard.to_string(),
            host: b3d_ik::io::host_name().to_string(),
            pid: std::process::id(),
            started: now(),
            finished: None,
        };
        self.write(&s)?;
        Ok(s)
    }

    /// Record `s` as done with `outputs` (final paths inside the output folder).
    pub fn finish(&self, mut s: Status, outputs: &[PathBuf]) -> Result<Status, CohortError> {
        let mut records = Vec::with_capacity(outputs.len());
        for p in outputs {
            let bytes = std::fs::read(p).map_err(|e| CohortError::Read { file: p.display().to_string(), source: e })?;
            let rel = p.strip_prefix(&self.out).unwrap_or(p);
            records.push(OutputRecord {
                file: rel.to_string_lossy().replace('\\', "/"),
                bytes: bytes.len() as u64,
                fnv1a64: format!("{:016x}", fnv1a64(&bytes)),
            });
        }
        s.state = State::Done;
        s.outputs = records;
        s.message = None;
        s.finished = Some(now());
        self.write(&s)?;
        Ok(s)
    }

    /// Record `s` as failed with `message`.
    pub fn fail(&self, mut s: Status, message: &str) -> Result<Status, CohortError> {
        s.state = State::Failed;
        s.message = Some(message.to_string());
        s.finished = Some(now());
        self.write(&s)?;
        Ok(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(name: &str) -> Row {
        crate::cohort::Manifest::parse(&format!("input,name\nx.trc,{name}\n"), Path::new("m.csv"))
            .unwrap()
            .rows
            .remove(0)
    }

    #[test]
    fn done_means_unchanged_outputs_and_attempts_count_across_runs() {
        let out = std::env::temp_dir().join(format!("b3d-status-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&out);
        std::fs::create_dir_all(&out).unwrap();
        let st = StatusDir::new(&out);
        let r = row("t1");
        assert!(st.done("t1").is_none());
        let s = st.start(&r, Shard::ALL).unwrap();
        assert_eq!((s.state, s.attempts), (State::Running, 1));
        assert!(st.done("t1").is_none(), "a running input is not done");
        let f = out.join("t1.mot");
        std::fs::write(&f, "angles").unwrap();
        st.finish(s, std::slice::from_ref(&f)).unwrap();
        let d = st.done("t1").unwrap();
        assert_eq!(d.outputs[0].file, "t1.mot");
        // The same size with other bytes: not done any more.
        std::fs::write(&f, "ANGLES").unwrap();
        assert!(st.done("t1").is_none());
        std::fs::remove_file(&f).unwrap();
        assert!(st.done("t1").is_none());
        let s = st.start(&r, Shard { index: 1, count: 2 }).unwrap();
        assert_eq!((s.attempts, s.shard.as_str()), (2, "1/2"));
        let s = st.fail(s, "no frames").unwrap();
        assert_eq!(st.read("t1").unwrap().message.as_deref(), Some("no frames"));
        assert_eq!(s.state, State::Failed);
        // A damaged record is as if never run.
        std::fs::write(out.join(STATUS_DIR).join("t1.json"), "{").unwrap();
        assert!(st.read("t1").is_none());
        std::fs::remove_dir_all(&out).ok();
    }

    #[test]
    fn fnv_is_the_published_function() {
        // Test vectors of the FNV-1a 64-bit hash (Fowler, Noll, Vo).
        assert_eq!(fnv1a64(b""), 0xcbf29ce484222325);
        assert_eq!(fnv1a64(b"a"), 0xaf63dc4c8601ec8c);
        assert_eq!(fnv1a64(b"foobar"), 0x85944171f73967e8);
    }
}
