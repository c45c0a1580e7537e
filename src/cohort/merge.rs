//! The cohort summary (`b3d-wgpu merge`, docs/cohorts.md#merge): every manifest row with its
//! status across all shards, what is missing or failed, and the pairs the cohort tables score.

use std::path::{Path, PathBuf};

use super::{Manifest, Row, State, Status, StatusDir};

/// Where a row stands, all shards together.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Standing {
    /// Done, outputs unchanged.
    Done,
    /// Recorded done, but an output is gone or changed since.
    Changed,
    /// Ended with an error.
    Failed,
    /// Started and never finished (killed, or still going).
    Running,
    /// Never started.
    Missing,
}

impl Standing {
    /// The word in the tables.
    pub fn name(self) -> &'static str {
        match self {
            Standing::Done => "done",
            Standing::Changed => "changed",
            Standing::Failed => "failed",
            Standing::Running => "running",
            Standing::Missing => "missing",
        }
    }
}

/// One row of the summary.
#[derive(Clone, Debug)]
pub struct Entry {
    /// The manifest row.
    pub row: Row,
    /// Its record, if any.
    pub status: Option<Status>,
    /// Where it stands.
    pub standing: Standing,
}

/// Every row of a manifest with its standing.
#[derive(Clone, Debug)]
pub struct Summary {
    /// In manifest order.
    pub entries: Vec<Entry>,
}

/// Read every row's record.
pub fn summarize(manifest: &Manifest, status: &StatusDir) -> Summary {
    let entries = manifest
        .rows
        .iter()
        .map(|r| {
            let s = status.read(&r.name);
            let standing = match s.as_ref().map(|s| s.state) {
                None => Standing::Missing,
                Some(State::Running) => Standing::Running,
                Some(State::Failed) => Standing::Failed,
                Some(State::Done) if status.done(&r.name).is_some() => Standing::Done,
                Some(State::Done) => Standing::Changed,
            };
            Entry { row: r.clone(), status: s, standing }
        })
        .collect();
    Summary { entries }
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

impl Summary {
    /// Rows with `standing`.
    pub fn with(&self, standing: Standing) -> Vec<&Entry> {
        self.entries.iter().filter(|e| e.standing == standing).collect()
    }

    /// Rows that are not done (failed, missing, running, changed).
    pub fn unfinished(&self) -> Vec<&Entry> {
        self.entries.iter().filter(|e| e.standing != Standing::Done).collect()
    }

    /// `cohort.csv`: name, input, state, attempts, shard, outputs (`;`-separated), message.
    pub fn csv(&self) -> String {
        let mut s = String::from("name,input,state,attempts,shard,outputs,message\n");
        for e in &self.entries {
            let st = e.status.as_ref();
            let outputs: Vec<&str> =
                st.map(|s| s.outputs.iter().map(|o| o.file.as_str()).collect()).unwrap_or_default();
            let fields = [
                csv_field(&e.row.name),
                csv_field(&e.row.input.display().to_string()),
                e.standing.name().to_string(),
                st.map_or(0, |s| s.attempts).to_string(),
                st.map(|s| s.shard.clone()).unwrap_or_default(),
                csv_field(&outputs.join(";")),
                csv_field(st.and_then(|s| s.message.as_deref()).unwrap_or("")),
            ];
            s.push_str(&fields.join(","));
            s.push('\n');
        }
        s
    }

    /// `cohort.json`: the counts and every row with its record.
    pub fn json(&self) -> serde_json::Value {
        let count = |k: Standing| self.with(k).len();
        serde_json::json!({
            "rows": self.entries.len(),
            "done": count(Standing::Done),
            "failed": count(Standing::Failed),
            "missing": count(Standing::Missing),
            "running": count(Standing::Running),
            "changed": count(Standing::Changed),
            "inputs": self.entries.iter().map(|e| serde_json::json!({
                "name": e.row.name,
                "input": e.row.input.display().to_string(),
                "line": e.row.line,
                "subject": e.row.subject,
                "reference": e.row.reference.as_ref().map(|p| p.display().to_string()),
                "state": e.standing.name(),
                "status": e.status,
            })).collect::<Vec<_>>(),
        })
    }

    /// (prediction, reference) of every done row that has a reference and a `.mot` output, for
    /// the cohort tables.
    pub fn eval_pairs(&self, out: &Path) -> Vec<(PathBuf, PathBuf)> {
        self.entries
            .iter()
            .filter(|e| e.standing == Standing::Done)
            .filter_map(|e| {
                let reference = e.row.reference.clone()?;
                let mot = e.status.as_ref()?.outputs.iter().find(|o| o.file.ends_with(".mot"))?;
                Some((out.join(&mot.file), reference))
            })
            .collect()
    }
}
