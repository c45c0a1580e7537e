//! The cohort deployment examples (examples/cohort/, Dockerfile, docs/cohorts.md) against the
//! code they describe, without a scheduler, a cluster or network: each Slurm script runs under
//! bash with stand-ins for `b3d-wgpu` and `apptainer` and its environment resolves to the task's
//! shard; the Kubernetes Job's index and `--shards` cover every row once; the example manifests
//! read with the project's reader; the Dockerfile copies only what the build context has; the
//! guide names every manifest column and every anchor the examples link to.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use b3d_wgpu::cohort::manifest::COLUMNS;
use b3d_wgpu::cohort::{Manifest, Shard};

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn read(rel: &str) -> String {
    std::fs::read_to_string(root().join(rel)).unwrap_or_else(|e| panic!("{rel}: {e}"))
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("b3d-cohort-examples-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

const SBATCH: [(&str, &str); 2] =
    [("examples/cohort/slurm-fit.sbatch", "fit"), ("examples/cohort/slurm-infer.sbatch", "infer")];

/// The `#SBATCH` directives of a script, in order.
fn directives(text: &str) -> Vec<&str> {
    text.lines().filter_map(|l| l.strip_prefix("#SBATCH ")).map(str::trim).collect()
}

#[test]
fn sbatch_scripts_are_gpu_arrays_with_a_dependent_merge() {
    for (file, command) in SBATCH {
        let text = read(file);
        let d = directives(&text);
        for want in ["--array=0-15", "--gres=gpu:1"] {
            assert!(d.contains(&want), "{file}: no #SBATCH {want} in {d:?}");
        }
        // The explicit mapping, for arrays that start at 0, is shown beside the env one.
        assert!(
            text.contains(r#"--shard "${SLURM_ARRAY_TASK_ID}/${SLURM_ARRAY_TASK_COUNT}""#),
            "{file}: the explicit --shard variant is missing"
        );
        // The command that runs takes the shard from the environment: no --shard on it.
        let run: Vec<&str> = text.lines().filter(|l| l.starts_with("exec ")).collect();
        assert_eq!(run.len(), 1, "{file}: expected one exec line, got {run:?}");
        assert!(run[0].contains(&format!(" {command} --manifest ")), "{file}: {}", run[0]);
        assert!(!run[0].contains("--shard"), "{file}: {}", run[0]);
        // The merge waits for every task, failed ones too.
        assert!(text.contains("--dependency=afterany:$ARRAY_JOB"), "{file}: no afterany dependency");
        assert!(text.contains("b3d-wgpu merge --manifest"), "{file}: no merge job");
    }
}

/// A stand-in for a program: records its arguments (one per line) and the Slurm environment.
#[cfg(unix)]
fn stub(dir: &Path, name: &str) {
    use std::os::unix::fs::PermissionsExt;
    let rec = dir.join(format!("{name}.calls"));
    let script = format!(
        "#!/bin/sh\n{{ echo '---'; for a in \"$@\"; do echo \"arg $a\"; done; env | grep -E '^(SLURM_ARRAY_|B3D_)' | sed 's/^/env /'; }} >> '{}'\n",
        rec.display()
    );
    let p = dir.join(name);
    std::fs::write(&p, script).unwrap();
    std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o755)).unwrap();
}

/// The calls a stand-in recorded: (arguments, environment).
#[cfg(unix)]
fn calls(dir: &Path, name: &str) -> Vec<(Vec<String>, BTreeMap<String, String>)> {
    let text = std::fs::read_to_string(dir.join(format!("{name}.calls"))).unwrap_or_default();
    let mut out = Vec::new();
    for call in text.split("---\n").filter(|c| !c.is_empty()) {
        let mut args = Vec::new();
        let mut env = BTreeMap::new();
        for l in call.lines() {
            if let Some(a) = l.strip_prefix("arg ") {
                args.push(a.to_string());
            } else if let Some((k, v)) = l.strip_prefix("env ").and_then(|e| e.split_once('=')) {
                env.insert(k.to_string(), v.to_string());
            }
        }
        out.push((args, env));
    }
    out
}

#[cfg(unix)]
fn run_sbatch(file: &str, bin: &Path, vars: &[(&str, String)]) -> std::process::Output {
    let path = format!("{}:{}", bin.display(), std::env::var("PATH").unwrap_or_default());
    let mut c = std::process::Command::new("bash");
    c.arg(root().join(file)).current_dir(bin).env("PATH", path);
    for k in ["COHORT", "WEIGHTS", "B3D_SIF", "B3D_REDO", "MANIFEST", "OUT", "HEAD", "RIG", "B3D_SHARDS"] {
        c.env_remove(k);
    }
    for (k, v) in vars {
        c.env(k, v);
    }
    c.output().unwrap()
}

/// Each script, run as task 5 of a 16-task array (and as task 7 of an array numbered from 3),
/// calls `b3d-wgpu <command> --manifest … --out …` with the Slurm variables intact, and they
/// give the shard the task stands for; through Apptainer the same call follows `exec --nv`.
#[cfg(unix)]
#[test]
fn sbatch_scripts_run_their_task_as_its_shard() {
    if std::process::Command::new("bash").arg("-c").arg("true").status().is_err() {
        eprintln!("no bash: skipped");
        return;
    }
    for (file, command) in SBATCH {
        for (sif, id, min, want) in [(false, 5, 0, 5), (true, 5, 0, 5), (false, 10, 3, 7)] {
            let bin = tmp(&format!("{command}-{sif}-{id}"));
            stub(&bin, "b3d-wgpu");
            stub(&bin, "apptainer");
            let cohort = bin.join("cohort");
            let mut vars = vec![
                ("COHORT", cohort.display().to_string()),
                ("WEIGHTS", bin.join("w/sam3d.safetensors").display().to_string()),
                ("SLURM_ARRAY_TASK_ID", id.to_string()),
                ("SLURM_ARRAY_TASK_MIN", min.to_string()),
                ("SLURM_ARRAY_TASK_COUNT", "16".to_string()),
            ];
            if sif {
                vars.push(("B3D_SIF", bin.join("b3d-wgpu.sif").display().to_string()));
            }
            let o = run_sbatch(file, &bin, &vars);
            assert!(o.status.success(), "{file}: {}", String::from_utf8_lossy(&o.stderr));
            let (program, other) = if sif { ("apptainer", "b3d-wgpu") } else { ("b3d-wgpu", "apptainer") };
            assert!(calls(&bin, other).is_empty(), "{file}: {other} was called");
            let c = calls(&bin, program);
            let (args, env) = c.last().unwrap_or_else(|| panic!("{file}: {program} never called"));
            let args: Vec<&str> = args.iter().map(String::as_str).collect();
            let tail = if sif {
                assert_eq!(&args[..2], ["exec", "--nv"], "{file}: {args:?}");
                let at = args.iter().position(|a| *a == "b3d-wgpu").unwrap_or_else(|| panic!("{args:?}"));
                assert_eq!(args[at - 1], bin.join("b3d-wgpu.sif").display().to_string());
                assert!(args[..at].contains(&cohort.to_str().unwrap()), "{file}: the cohort is not bound: {args:?}");
                &args[at + 1..]
            } else {
                &args[..]
            };
            let manifest =
                format!("{}/manifest-{command}.{}", cohort.display(), if command == "fit" { "csv" } else { "txt" });
            let out = format!("{}/out/{command}", cohort.display());
            assert_eq!(&tail[..5], [command, "--manifest", manifest.as_str(), "--out", out.as_str()], "{file}");
            assert!(!tail.iter().any(|a| a.starts_with("--shard")), "{file}: {tail:?}");
            let shard = Shard::resolve_with(None, None, |k| env.get(k).cloned()).unwrap();
            assert_eq!(shard, Shard { index: want, count: 16 }, "{file}: task {id} from {min}");
            let _ = std::fs::remove_dir_all(&bin);
        }
        // Without the cohort folder the script stops before running anything.
        let bin = tmp(&format!("{command}-unset"));
        stub(&bin, "b3d-wgpu");
        let o = run_sbatch(file, &bin, &[("SLURM_ARRAY_TASK_ID", "0".into()), ("SLURM_ARRAY_TASK_COUNT", "16".into())]);
        assert!(!o.status.success(), "{file} ran without COHORT");
        assert!(
            String::from_utf8_lossy(&o.stderr).contains("COHORT"),
            "{file}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        assert!(calls(&bin, "b3d-wgpu").is_empty(), "{file}: b3d-wgpu ran without COHORT");
        let _ = std::fs::remove_dir_all(&bin);
    }
}

/// One YAML document of the Kubernetes example, read as far as this test needs: `key: value`
/// lines by key (trimmed, first occurrence) and every `args:` list in order.
struct Doc {
    values: BTreeMap<String, String>,
    args: Vec<Vec<String>>,
    text: String,
}

fn k8s_docs() -> Vec<Doc> {
    let text = read("examples/cohort/k8s-indexed-job.yaml");
    let mut docs = Vec::new();
    for part in text.split("\n---\n") {
        let mut values = BTreeMap::new();
        let mut args: Vec<Vec<String>> = Vec::new();
        let mut in_args: Option<usize> = None;
        for line in part.lines().filter(|l| !l.trim_start().starts_with('#') && !l.trim().is_empty()) {
            let indent = line.len() - line.trim_start().len();
            let t = line.trim();
            if let Some(at) = in_args {
                if indent >= at && t.starts_with("- ") {
                    let v = t[2..].trim().trim_matches('"').to_string();
                    args.last_mut().unwrap().push(v);
                    continue;
                }
                in_args = None;
            }
            if t == "args:" {
                args.push(Vec::new());
                in_args = Some(indent);
                continue;
            }
            if let Some((k, v)) = t.trim_start_matches("- ").split_once(": ") {
                values.entry(k.trim().to_string()).or_insert_with(|| v.trim().trim_matches('"').to_string());
            }
        }
        if values.contains_key("kind") {
            docs.push(Doc { values, args, text: part.to_string() });
        }
    }
    docs
}

fn value<'a>(d: &'a Doc, k: &str) -> &'a str {
    d.values.get(k).map(String::as_str).unwrap_or_else(|| panic!("no `{k}:` in\n{}", d.text))
}

/// The value after `flag` in an argument list.
fn flag<'a>(args: &'a [String], flag: &str) -> Option<&'a str> {
    args.iter().position(|a| a == flag).and_then(|i| args.get(i + 1)).map(String::as_str)
}

#[test]
fn the_indexed_job_gives_every_row_to_exactly_one_pod() {
    let docs = k8s_docs();
    let jobs: Vec<&Doc> = docs.iter().filter(|d| value(d, "kind") == "Job").collect();
    assert_eq!(jobs.len(), 2, "a shard Job and a merge Job");
    let (fit, merge) = (jobs[0], jobs[1]);
    assert_eq!(value(fit, "completionMode"), "Indexed");
    let completions: usize = value(fit, "completions").parse().unwrap();
    let parallelism: usize = value(fit, "parallelism").parse().unwrap();
    assert_eq!(completions, 16);
    assert!((1..=completions).contains(&parallelism), "parallelism {parallelism} of {completions}");
    assert!(value(fit, "backoffLimitPerIndex").parse::<u32>().unwrap() >= 1);
    // Per-index retries require pods that are not restarted in place.
    assert_eq!(value(fit, "restartPolicy"), "Never");
    assert_eq!(value(fit, "nvidia.com/gpu"), "1");
    assert!(
        fit.text.contains("metadata.annotations['batch.kubernetes.io/job-completion-index']"),
        "JOB_COMPLETION_INDEX is not taken from the pod's index"
    );
    assert!(fit.text.contains("- name: JOB_COMPLETION_INDEX"));
    // `graphics` is what mounts the NVIDIA Vulkan driver (Dockerfile).
    assert!(fit.text.contains("value: compute,utility,graphics"));

    let fit_args = &fit.args[0];
    assert_eq!(fit_args[0], "fit");
    let shards: usize = flag(fit_args, "--shards").expect("--shards").parse().unwrap();
    assert_eq!(shards, completions, "--shards must equal completions");
    assert!(flag(fit_args, "--shard").is_none());

    // Pod k resolves to shard k of 16, and the 16 pods own every row of a manifest once.
    let rows = 1693;
    let mut owners = vec![0usize; rows];
    for k in 0..completions {
        let env = |v: &str| (v == "JOB_COMPLETION_INDEX").then(|| k.to_string());
        let s = Shard::resolve_with(None, Some(shards), env).unwrap();
        assert_eq!(s, Shard { index: k, count: 16 });
        for (r, o) in owners.iter_mut().enumerate() {
            *o += usize::from(s.owns(r));
        }
    }
    assert!(owners.iter().all(|&o| o == 1), "rows owned other than once");

    // The merge reads the same manifest and output folder on the same volume, without a GPU.
    let merge_args = &merge.args[0];
    assert_eq!(merge_args[0], "merge");
    assert_eq!(flag(merge_args, "--manifest"), flag(fit_args, "--manifest"));
    assert_eq!(flag(merge_args, "--out"), flag(fit_args, "--out"));
    assert!(!merge.text.contains("nvidia.com/gpu"));
    let pvc = docs.iter().find(|d| value(d, "kind") == "PersistentVolumeClaim").expect("a PVC");
    for job in [fit, merge] {
        assert_eq!(value(job, "claimName"), value(pvc, "name"));
        assert!(flag(&job.args[0], "--manifest").unwrap().starts_with(value(job, "mountPath")));
    }
    // `kubectl apply -l` picks the steps: the volume with the shards, the merge after them.
    for (d, step) in [(pvc, "run"), (fit, "run"), (merge, "merge")] {
        assert_eq!(value(d, "b3d-wgpu/step"), step, "{}", value(d, "name"));
    }
}

#[test]
fn example_manifests_read_as_their_comments_say() {
    let fit = Manifest::read(&root().join("examples/cohort/manifest-fit.csv")).unwrap();
    let names: Vec<&str> = fit.rows.iter().map(|r| r.name.as_str()).collect();
    assert_eq!(names, ["S01_walk", "S02_walk", "S03_walk"]);
    let walk = root().join("data/walk.trc").canonicalize().unwrap();
    for r in &fit.rows {
        assert_eq!(r.input.canonicalize().unwrap(), walk, "{}", r.name);
        assert_eq!(r.subject.as_deref(), Some(&r.name[..3]));
        assert_eq!((&r.markerset, &r.static_trial), (&None, &None), "empty cells are the defaults");
    }
    // "--shard 0/2 fits rows 0 and 2 (S01_walk, S03_walk), --shard 1/2 row 1 (S02_walk)".
    for (shard, want) in [("0/2", vec!["S01_walk", "S03_walk"]), ("1/2", vec!["S02_walk"])] {
        let s = Shard::parse(shard).unwrap();
        let got: Vec<&str> = fit.rows.iter().filter(|r| s.owns(r.index)).map(|r| r.name.as_str()).collect();
        assert_eq!(got, want, "{shard}");
    }

    let infer = Manifest::read(&root().join("examples/cohort/manifest-infer.txt")).unwrap();
    let names: Vec<&str> = infer.rows.iter().map(|r| r.name.as_str()).collect();
    assert_eq!(names, ["S01_walk_01", "S01_walk_02", "S01_standing", "S02_walk_01", "S02_standing"]);
    let base = root().join("examples/cohort");
    assert!(infer.rows.iter().all(|r| r.input.starts_with(&base)), "inputs resolve against the manifest's folder");
    assert!(infer.rows.iter().all(|r| r.boxes.is_none() && r.fps.is_none() && r.reference.is_none()));
}

#[test]
fn the_dockerfile_builds_the_binary_and_ships_the_vulkan_loader() {
    let text = read("Dockerfile");
    let code: Vec<&str> = text.lines().map(str::trim).filter(|l| !l.starts_with('#')).collect();
    let code = code.join("\n");
    for want in [
        "FROM rust:1-bookworm AS builder",
        "cargo build --release --locked -p b3d-wgpu",
        "FROM debian:bookworm-slim",
        "libvulkan1 mesa-vulkan-drivers ca-certificates",
        "ENV NVIDIA_DRIVER_CAPABILITIES=compute,utility,graphics",
        "/usr/local/bin/b3d-wgpu",
        r#"ENTRYPOINT ["b3d-wgpu"]"#,
    ] {
        assert!(code.contains(want), "Dockerfile: no `{want}`");
    }
    // Every file the image copies from the context exists and is not ignored.
    let ignore = read(".dockerignore");
    let ignored: Vec<&str> = ignore.lines().map(str::trim).filter(|l| !l.is_empty() && !l.starts_with('#')).collect();
    for want in ["target/", "fuzz/target", "fuzz/corpus", "tools/.venv", "out/"] {
        assert!(ignored.contains(&want), ".dockerignore: no {want}");
    }
    // The worktree's cargo config points the target folder elsewhere: inside the image the
    // binary must land in target/release, where the Dockerfile takes it from.
    assert!(ignored.contains(&".cargo/config.toml"));
    for line in code.lines().filter(|l| l.starts_with("COPY ") && !l.contains("--from=")) {
        let parts: Vec<&str> = line.split_whitespace().collect();
        for src in &parts[1..parts.len() - 1] {
            if *src == "." {
                continue;
            }
            assert!(root().join(src).exists(), "Dockerfile copies {src}, which is not in the repository");
            assert!(!ignored.iter().any(|i| src.starts_with(i.trim_end_matches('/'))), "{src} is ignored");
        }
    }
    // The image's self-check manifest names ../../data/walk.trc: both are copied, side by side.
    assert!(code.contains("COPY data/walk.trc /usr/local/share/b3d-wgpu/data/walk.trc"));
    assert!(code.contains("COPY examples/cohort /usr/local/share/b3d-wgpu/examples/cohort"));
}

/// GitHub's anchor of a Markdown heading.
fn anchor(heading: &str) -> String {
    heading
        .trim()
        .to_lowercase()
        .chars()
        .filter_map(|c| match c {
            ' ' => Some('-'),
            c if c.is_alphanumeric() || c == '-' || c == '_' => Some(c),
            _ => None,
        })
        .collect()
}

#[test]
fn the_guide_names_every_column_and_every_linked_section() {
    let guide = read("docs/cohorts.md");
    for c in COLUMNS {
        assert!(guide.contains(&format!("| `{c}` |")), "docs/cohorts.md: no table row for column `{c}`");
    }
    let anchors: Vec<String> =
        guide.lines().filter_map(|l| l.strip_prefix("## ").or_else(|| l.strip_prefix("### "))).map(anchor).collect();
    let files = [
        "Dockerfile",
        "examples/cohort/README.md",
        "examples/cohort/slurm-fit.sbatch",
        "examples/cohort/slurm-infer.sbatch",
        "examples/cohort/k8s-indexed-job.yaml",
        "examples/cohort/manifest-fit.csv",
        "examples/cohort/manifest-infer.txt",
        "README.md",
        "docs/README.md",
    ];
    let mut links = 0;
    for f in files {
        let text = read(f);
        for (i, _) in text.match_indices("cohorts.md#") {
            let a: String = text[i + "cohorts.md#".len()..]
                .chars()
                .take_while(|c| c.is_alphanumeric() || *c == '-' || *c == '_')
                .collect();
            assert!(anchors.contains(&a), "{f}: docs/cohorts.md#{a} is no heading (have {anchors:?})");
            links += 1;
        }
    }
    assert!(links >= 8, "only {links} links into the guide");
    assert!(read("docs/README.md").contains("[cohorts.md](cohorts.md)"));
    assert!(read("README.md").contains("docs/cohorts.md"));
}
