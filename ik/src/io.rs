//! File output shared by the marker writer, the fit's outputs and the root crate's metrics:
//! single files written atomically ([`write_atomic`]) and a run's files published together
//! ([`OutputSet`], docs/robustness.md#output-sets).

use std::io::Write;
use std::path::{Component, Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// A file could not be written.
#[derive(Debug, thiserror::Error)]
#[error("{file}: {source}")]
pub struct WriteError {
    /// The file.
    pub file: PathBuf,
    /// What the operating system said.
    #[source]
    pub source: std::io::Error,
}

/// Write `bytes` to `path` atomically: a temporary file in the same directory, then a rename,
/// so a reader never sees a half-written table or plot.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), WriteError> {
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "out".into());
    // Two writers in one process (parallel tests, say) must not share a temporary name.
    let n = NEXT.fetch_add(1, Ordering::Relaxed);
    let tmp = dir.join(format!(".{name}.tmp-{}-{n}", std::process::id()));
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        // Best effort: a stale temp file is harmless but untidy.
        let _ = std::fs::remove_file(&tmp);
    }
    result.map_err(|source| WriteError { file: path.to_path_buf(), source })
}

/// Check, before a run's work, that a single output file can be written at `path`: its folder
/// exists and `path` is not a folder (else the error would come after the work).
pub fn check_output_file(path: &Path) -> Result<(), WriteError> {
    if path.is_dir() {
        return Err(err(path, invalid("the output path is a folder, expected a file name".into())));
    }
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    if !dir.is_dir() {
        return Err(err(path, invalid(format!("its folder {} does not exist", dir.display()))));
    }
    Ok(())
}

/// A process-wide counter that keeps temporary names of one process apart.
static NEXT: AtomicU64 = AtomicU64::new(0);

/// Prefix of the hidden folder a run stages its files in, inside the output folder.
const STAGING_PREFIX: &str = ".b3d-staging-";
/// Prefix of the journal that lists a set being published.
const JOURNAL_PREFIX: &str = ".b3d-publish-";
/// Environment variable that makes an [`OutputSet`] stop the process at one of its steps
/// (staged file k, journal, rename k: numbered from 1); for the kill tests only.
pub const ABORT_AT_ENV: &str = "B3D_TEST_OUTPUT_ABORT_AT";

/// A failure injected into an [`OutputSet`] at a given step, for tests of the crash paths.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Fault {
    /// The step fails with an I/O error, as on a full disk.
    Error,
    /// The process stops at the step, as on a kill: no destructor runs.
    Abort,
}

/// A run's output files, written into a hidden staging folder inside the output folder and
/// published together, so that a failure or a kill at any point leaves either the previous
/// files or the complete new set.
///
/// Publishing writes a journal listing the files, renames them into place and removes the
/// journal; a kill during the renames leaves the journal, and the next [`OutputSet::begin`] (or
/// [`recover`]) on the folder finishes them. Dropping an unpublished set removes its staging
/// folder: an error leaves no temporary files.
#[derive(Debug)]
pub struct OutputSet {
    dir: PathBuf,
    staging: PathBuf,
    key: String,
    names: Vec<String>,
    published: bool,
    step: usize,
    fault: Option<(usize, Fault)>,
}

fn err(file: &Path, source: std::io::Error) -> WriteError {
    WriteError { file: file.to_path_buf(), source }
}

fn invalid(msg: String) -> std::io::Error {
    std::io::Error::new(std::io::ErrorKind::InvalidInput, msg)
}

/// Staging folders of this process's sets that are still open (others of this process were
/// abandoned by a failed publish and may be recovered).
static LIVE: std::sync::Mutex<Vec<String>> = std::sync::Mutex::new(Vec::new());

fn live() -> std::sync::MutexGuard<'static, Vec<String>> {
    // A panic elsewhere while holding the lock leaves the list usable.
    LIVE.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// Whether the run that made a staging folder or journal named `<prefix><pid>-<n>` may still be
/// going (true when that cannot be told: such files are left alone).
///
/// Keys are `<pid>-<n>@<host>`: a process id says nothing about a run on another host sharing
/// the folder (a cluster's filesystem), so another host's items are always left alone. Keys
/// without a host (written before hosts were recorded) count as this host's.
fn owner_alive(name: &str, prefix: &str) -> bool {
    let Some(key) = name.strip_prefix(prefix) else { return true };
    let (local, host) = match key.split_once('@') {
        Some((l, h)) => (l, Some(h)),
        None => (key, None),
    };
    if host.is_some_and(|h| h != host_name()) {
        return true;
    }
    let Some(pid) = local.split('-').next().and_then(|p| p.parse::<u32>().ok()) else { return true };
    if pid == std::process::id() {
        return live().iter().any(|k| k == key);
    }
    if cfg!(target_os = "linux") {
        Path::new("/proc").join(pid.to_string()).exists()
    } else {
        true
    }
}

/// This host's name as it goes into staging keys: `/proc/sys/kernel/hostname` (or `HOSTNAME`),
/// reduced to letters, digits, `.` and `_` (at most 64), so a key stays one plain file name.
pub fn host_name() -> &'static str {
    static HOST: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    HOST.get_or_init(|| {
        let raw = std::fs::read_to_string("/proc/sys/kernel/hostname")
            .ok()
            .or_else(|| std::env::var("HOSTNAME").ok())
            .unwrap_or_default();
        let clean: String =
            raw.trim().chars().map(|c| if c.is_ascii_alphanumeric() || c == '.' { c } else { '_' }).take(64).collect();
        if clean.is_empty() {
            "localhost".into()
        } else {
            clean
        }
    })
}

/// Finish or clear what killed runs left in `dir`: journals are rolled forward (their staged
/// files renamed into place), staging folders without a journal are removed. Files of runs that
/// may still be going are left alone. Returns one line per repaired item.
pub fn recover(dir: &Path) -> Result<Vec<String>, WriteError> {
    let mut notes = Vec::new();
    let entries = match std::fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(notes),
        Err(e) => return Err(err(dir, e)),
    };
    let names: Vec<String> =
        entries.filter_map(|e| e.ok()).map(|e| e.file_name().to_string_lossy().into_owned()).collect();
    for name in names.iter().filter(|n| n.starts_with(JOURNAL_PREFIX) && !owner_alive(n, JOURNAL_PREFIX)) {
        let journal = dir.join(name);
        let text = std::fs::read_to_string(&journal).map_err(|e| err(&journal, e))?;
        // The staging folder follows from the journal's own name, and only plain names inside
        // the folder are moved: a planted or damaged journal cannot reach outside it.
        let staging = dir.join(format!("{STAGING_PREFIX}{}", &name[JOURNAL_PREFIX.len()..]));
        let mut done = 0;
        for rel in text.lines().filter(|l| plain_name(l)) {
            let from = staging.join(rel);
            if from.exists() {
                std::fs::rename(&from, dir.join(rel)).map_err(|e| err(&dir.join(rel), e))?;
                done += 1;
            }
        }
        let _ = std::fs::remove_dir_all(&staging);
        std::fs::remove_file(&journal).map_err(|e| err(&journal, e))?;
        notes.push(format!("{}: finished publishing an interrupted output set ({done} file(s))", dir.display()));
    }
    for name in names.iter().filter(|n| n.starts_with(STAGING_PREFIX) && !owner_alive(n, STAGING_PREFIX)) {
        let staging = dir.join(name);
        if staging.exists() {
            std::fs::remove_dir_all(&staging).map_err(|e| err(&staging, e))?;
            notes.push(format!("{}: removed the unfinished output set of a killed run", dir.display()));
        }
    }
    Ok(notes)
}

/// Whether `name` is a relative path that stays inside the output folder (`a.mot`, `plots/a.png`).
fn plain_name(name: &str) -> bool {
    !name.is_empty() && !name.contains('\n') && Path::new(name).components().all(|c| matches!(c, Component::Normal(_)))
}

impl OutputSet {
    /// Start a set in `dir`: checks that `dir` is (or can be made) a writable folder, before the
    /// run does its work, and finishes or clears what killed runs left there ([`recover`]).
    pub fn begin(dir: &Path) -> Result<Self, WriteError> {
        if dir.exists() && !dir.is_dir() {
            return Err(err(dir, invalid("the output path is a file, expected a folder".into())));
        }
        std::fs::create_dir_all(dir).map_err(|e| err(dir, e))?;
        recover(dir)?;
        let key = format!("{}-{}@{}", std::process::id(), NEXT.fetch_add(1, Ordering::Relaxed), host_name());
        let staging = dir.join(format!("{STAGING_PREFIX}{key}"));
        std::fs::create_dir(&staging).map_err(|e| err(dir, e))?;
        live().push(key.clone());
        let fault = std::env::var(ABORT_AT_ENV).ok().and_then(|v| v.parse().ok()).map(|k| (k, Fault::Abort));
        Ok(Self { dir: dir.to_path_buf(), staging, key, names: Vec::new(), published: false, step: 0, fault })
    }

    /// Inject `fault` at step `step` (1-based: the staged files, then the journal, then each
    /// rename), for tests of the failure paths.
    pub fn inject_fault(&mut self, step: usize, fault: Fault) {
        self.fault = Some((step, fault));
    }

    /// The output folder.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The final path of `name` once published.
    pub fn path(&self, name: &str) -> PathBuf {
        self.dir.join(name)
    }

    fn tick(&mut self, file: &Path) -> Result<(), WriteError> {
        self.step += 1;
        match self.fault {
            Some((k, Fault::Abort)) if k == self.step => {
                // `exit`, not `abort`: no destructor runs either, and no core file is dumped.
                eprintln!("{ABORT_AT_ENV}: stopping the process at output step {k}");
                std::process::exit(137)
            }
            Some((k, Fault::Error)) if k == self.step => {
                Err(err(file, std::io::Error::other(format!("injected fault at step {k}"))))
            }
            _ => Ok(()),
        }
    }

    /// Stage `bytes` as `name` (a relative path such as `walk.mot` or `plots/a.png`); returns
    /// the path the file will have once published.
    pub fn add(&mut self, name: &str, bytes: &[u8]) -> Result<PathBuf, WriteError> {
        let target = self.dir.join(name);
        let rel = Path::new(name);
        if !plain_name(name) {
            return Err(err(&target, invalid(format!("`{name}` is not a file name inside the output folder"))));
        }
        if self.names.iter().any(|n| n == name) {
            return Err(err(&target, invalid(format!("`{name}` is written twice in one output set"))));
        }
        self.tick(&target)?;
        let staged = self.staging.join(rel);
        let write = || -> std::io::Result<()> {
            if let Some(parent) = staged.parent() {
                std::fs::create_dir_all(parent)?;
            }
            let mut f = std::fs::File::create(&staged)?;
            f.write_all(bytes)?;
            f.sync_all()
        };
        write().map_err(|e| err(&target, e))?;
        self.names.push(name.to_string());
        Ok(target)
    }

    /// Move every staged file into place together; returns their paths in the order added.
    pub fn publish(mut self) -> Result<Vec<PathBuf>, WriteError> {
        for name in &self.names {
            if let Some(parent) = self.dir.join(name).parent() {
                std::fs::create_dir_all(parent).map_err(|e| err(parent, e))?;
            }
        }
        let journal = self.dir.join(format!("{JOURNAL_PREFIX}{}", self.key));
        self.tick(&journal)?;
        let mut text = String::new();
        for n in &self.names {
            text.push_str(n);
            text.push('\n');
        }
        write_atomic(&journal, text.as_bytes())?;
        // From here the set is committed: what a kill or a failed rename leaves is finished by
        // the next `begin` in the folder.
        self.published = true;
        let names = std::mem::take(&mut self.names);
        let mut out = Vec::with_capacity(names.len());
        for n in &names {
            let to = self.dir.join(n);
            self.tick(&to)?;
            std::fs::rename(self.staging.join(n), &to).map_err(|e| err(&to, e))?;
            out.push(to);
        }
        // Best effort: make the renames durable before the journal goes (not every platform
        // can open a folder for syncing).
        if let Ok(d) = std::fs::File::open(&self.dir) {
            let _ = d.sync_all();
        }
        std::fs::remove_file(&journal).map_err(|e| err(&journal, e))?;
        let _ = std::fs::remove_dir_all(&self.staging);
        Ok(out)
    }
}

impl Drop for OutputSet {
    fn drop(&mut self) {
        live().retain(|k| k != &self.key);
        if !self.published {
            // An error before publishing: the previous outputs stay, and no temporary file does.
            let _ = std::fs::remove_dir_all(&self.staging);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_the_bytes_and_names_the_file_it_could_not_write() {
        let dir = std::env::temp_dir().join(format!("b3d-io-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("a.txt");
        write_atomic(&path, b"one").unwrap();
        write_atomic(&path, b"two").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"two");
        let leftovers: Vec<_> = std::fs::read_dir(&dir).unwrap().filter_map(|e| e.ok()).collect();
        assert_eq!(leftovers.len(), 1, "temporary files left: {leftovers:?}");
        let bad = dir.join("missing/b.txt");
        let e = write_atomic(&bad, b"x").unwrap_err();
        assert_eq!(e.file, bad);
        assert!(e.to_string().starts_with(&bad.display().to_string()), "{e}");
    }
    fn scratch(tag: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("b3d-outset-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    fn listing(dir: &Path) -> Vec<(String, String)> {
        let mut v: Vec<(String, String)> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| {
                let e = e.unwrap();
                let name = e.file_name().to_string_lossy().into_owned();
                let body = if e.path().is_dir() {
                    format!("{:?}", listing(&e.path()))
                } else {
                    std::fs::read_to_string(e.path()).unwrap()
                };
                (name, body)
            })
            .collect();
        v.sort();
        v
    }

    fn write_set(dir: &Path, body: &str, fault: Option<(usize, Fault)>) -> Result<Vec<PathBuf>, WriteError> {
        let mut set = OutputSet::begin(dir)?;
        if let Some((k, f)) = fault {
            set.inject_fault(k, f);
        }
        for name in ["t.mot", "t.json", "plots/t.png"] {
            set.add(name, body.as_bytes())?;
        }
        set.publish()
    }

    #[test]
    fn a_failure_at_any_step_leaves_the_old_set_or_the_new_one() {
        let dir = scratch("fault");
        write_set(&dir, "old", None).unwrap();
        let old = listing(&dir);
        let new = {
            let d = scratch("fault-ref");
            write_set(&d, "new", None).unwrap();
            listing(&d)
        };
        assert_ne!(old, new);
        // Three staged files, the journal, three renames.
        for k in 1..=7 {
            write_set(&dir, "old", None).unwrap();
            let e = write_set(&dir, "new", Some((k, Fault::Error))).unwrap_err();
            assert!(e.to_string().contains("injected fault"), "step {k}: {e}");
            if k <= 4 {
                assert_eq!(
                    listing(&dir),
                    old,
                    "step {k}: before the journal, the old set stays, with no temporary file"
                );
            } else {
                // A failed rename: the next set in the folder finishes the interrupted one first.
                let notes = recover(&dir).unwrap();
                assert_eq!(notes.len(), 1, "step {k}: {notes:?}");
                assert_eq!(listing(&dir), new, "step {k}: the new set, complete");
            }
        }
    }

    #[test]
    fn the_output_folder_is_checked_before_the_work() {
        let dir = scratch("check");
        let file = dir.join("f");
        std::fs::write(&file, "x").unwrap();
        let e = OutputSet::begin(&file).unwrap_err();
        assert_eq!(e.file, file);
        assert!(e.to_string().contains("is a file, expected a folder"), "{e}");
        let mut set = OutputSet::begin(&dir.join("deep/er")).unwrap();
        for bad in ["", "../x", "/abs", "a/../../b"] {
            assert!(set.add(bad, b"x").is_err(), "{bad:?}");
        }
        set.add("a", b"1").unwrap();
        assert!(set.add("a", b"2").unwrap_err().to_string().contains("written twice"));
        drop(set);
        assert!(listing(&dir.join("deep/er")).is_empty(), "an unpublished set leaves nothing");
    }

    #[test]
    fn a_single_output_file_is_checked_before_the_work() {
        let dir = scratch("single");
        let e = check_output_file(&dir).unwrap_err();
        assert!(e.to_string().contains("is a folder, expected a file name"), "{e}");
        let e = check_output_file(&dir.join("absent/o.safetensors")).unwrap_err();
        assert!(e.to_string().contains("does not exist"), "{e}");
        check_output_file(&dir.join("o.safetensors")).unwrap();
    }

    #[test]
    fn stale_staging_of_a_dead_run_is_cleared() {
        let dir = scratch("stale");
        // A pid that cannot be running (above Linux's pid_max).
        std::fs::create_dir_all(dir.join(format!("{STAGING_PREFIX}4194305-0/plots"))).unwrap();
        std::fs::write(dir.join(format!("{STAGING_PREFIX}4194305-0/a.mot")), "half").unwrap();
        std::fs::create_dir_all(dir.join(format!("{STAGING_PREFIX}4194306-0"))).unwrap();
        std::fs::write(dir.join(format!("{STAGING_PREFIX}4194306-0/b.mot")), "done").unwrap();
        // A damaged journal: a name that leaves the folder is not moved (the file next to the
        // staging folder stays where it is, nothing lands in the folder's parent).
        let outside = format!("escaped-{}.mot", std::process::id());
        std::fs::write(dir.join(format!("{JOURNAL_PREFIX}4194306-0")), format!("b.mot\n../{outside}\n\n")).unwrap();
        std::fs::write(dir.join(&outside), "x").unwrap();
        let set = OutputSet::begin(&dir).unwrap();
        drop(set);
        if cfg!(target_os = "linux") {
            let want = vec![("b.mot".to_string(), "done".to_string()), (outside.clone(), "x".to_string())];
            assert_eq!(listing(&dir), want);
            assert!(!dir.parent().unwrap().join(&outside).exists());
        }
    }

    #[test]
    fn another_hosts_staging_is_left_alone_and_this_hosts_dead_one_is_cleared() {
        let dir = scratch("hosts");
        // The same dead pid: on this host it is gone, on another host nothing can be told.
        let here = format!("{STAGING_PREFIX}4194305-0@{}", host_name());
        let there = format!("{STAGING_PREFIX}4194305-0@not-{}", host_name());
        for d in [&here, &there] {
            std::fs::create_dir_all(dir.join(d)).unwrap();
            std::fs::write(dir.join(d).join("a.mot"), "half").unwrap();
        }
        let set = OutputSet::begin(&dir).unwrap();
        // The set's own staging folder carries this host's name.
        assert!(set.staging.file_name().unwrap().to_string_lossy().ends_with(&format!("@{}", host_name())));
        drop(set);
        if cfg!(target_os = "linux") {
            assert!(!dir.join(&here).exists(), "this host's dead staging folder stays");
        }
        assert!(dir.join(&there).join("a.mot").exists(), "another host's staging folder was touched");
    }
}
