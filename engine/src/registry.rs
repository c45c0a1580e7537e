//! WGSL kernel sources, a small preprocessor for specialisation, and the lazy pipeline cache.
//!
//! Sources live in `shaders/` and are pulled in with `include_str!`. A kernel is specialised by
//! `(NAME, value)` pairs: `{{NAME}}` in the text is replaced by the value, and lines between
//! `#if NAME` / `#else` / `#endif` are kept when `NAME` is defined and not `0` (`#if !NAME`
//! negates). A kernel's includes (shared functions, and the parameter structs and constants
//! generated from Rust by [`crate::contract`]) are placed before its source. Pipelines are built
//! on first use and cached by (kernel, entry point, values); `B3D_DUMP_WGSL=DIR` writes the final
//! text of every build to `DIR`.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use crate::error::{EngineError, Result};
use crate::gpu::Gpu;

/// A WGSL source file compiled into the binary.
#[derive(Clone, Copy, Debug)]
pub struct Kernel {
    /// Name used in errors and the cache key.
    pub name: &'static str,
    /// The WGSL text (before preprocessing).
    pub source: &'static str,
    /// WGSL snippets (shared functions) placed before `source`.
    pub includes: &'static [&'static str],
    /// Every index the kernel forms is in bounds by construction (clamped rows, guarded
    /// stores), so naga's per-access clamps are left out; only for kernels whose tests cover
    /// every tail case.
    pub unchecked: bool,
}

/// Specialisation values for one kernel build.
pub type Defines = Vec<(&'static str, String)>;

#[derive(Clone, Debug, PartialEq, Eq, Hash)]
struct Key {
    kernel: &'static str,
    entry: &'static str,
    defines: Defines,
}

/// Cache of built compute pipelines: per device in memory, and (Vulkan, native) the driver's
/// compiled pipelines persisted across runs in a [`DiskCache`] file.
#[derive(Default)]
pub struct PipelineCache {
    map: Mutex<HashMap<Key, Arc<wgpu::ComputePipeline>>>,
    pub(crate) disk: Option<DiskCache>,
    pub(crate) status: DiskCacheStatus,
}

impl PipelineCache {
    pub(crate) fn new(disk: Option<DiskCache>, status: DiskCacheStatus) -> Self {
        PipelineCache { map: Mutex::default(), disk, status }
    }
}

/// What became of the persistent pipeline cache when the device was opened.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum DiskCacheStatus {
    /// Not used: the reason (switched off, not Vulkan, no cache directory, …).
    Off(String),
    /// No file yet: one is written at this path as pipelines are built.
    Fresh(std::path::PathBuf),
    /// The file was read and handed to the driver.
    Loaded {
        /// The file.
        path: std::path::PathBuf,
        /// Its size.
        bytes: usize,
    },
    /// The file was unreadable, corrupt or from another adapter, driver or wgpu: ignored (with a
    /// warning on stderr) and replaced as pipelines are built.
    Ignored {
        /// The file.
        path: std::path::PathBuf,
        /// Why it was not used.
        why: String,
    },
}

impl Default for DiskCacheStatus {
    fn default() -> Self {
        DiskCacheStatus::Off("not opened".into())
    }
}

/// The driver's pipeline cache and the file it is kept in between runs.
pub(crate) struct DiskCache {
    pub(crate) cache: wgpu::PipelineCache,
    pub(crate) path: std::path::PathBuf,
    /// The adapter + driver + wgpu identity the file is valid for (also inside the file).
    pub(crate) key: String,
    /// One writer at a time (pipelines may be built on several threads).
    pub(crate) save: Mutex<()>,
}

/// First bytes of a cache file written by [`encode_cache_file`].
const CACHE_MAGIC: &[u8; 8] = b"B3DPLC01";

/// 64-bit FNV-1a: a checksum of the cache file's payload (not a security boundary: the file is
/// the user's own; this catches truncation and stray writes before the driver sees the data).
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| (h ^ b as u64).wrapping_mul(0x0100_0000_01b3))
}

/// The cache file's bytes: magic, key length, key, payload length, payload checksum, payload.
pub fn encode_cache_file(key: &str, payload: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(payload.len() + key.len() + 32);
    out.extend_from_slice(CACHE_MAGIC);
    out.extend_from_slice(&(key.len() as u32).to_le_bytes());
    out.extend_from_slice(key.as_bytes());
    out.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    out.extend_from_slice(&fnv1a(payload).to_le_bytes());
    out.extend_from_slice(payload);
    out
}

/// The payload of a cache file written for `key`, or why it cannot be used.
pub fn decode_cache_file<'a>(key: &str, file: &'a [u8]) -> std::result::Result<&'a [u8], String> {
    let rest = file.strip_prefix(CACHE_MAGIC.as_slice()).ok_or("not a b3d-wgpu pipeline cache (bad magic)")?;
    let take = |r: &'a [u8], n: usize| if r.len() >= n { Ok(r.split_at(n)) } else { Err("truncated".to_string()) };
    let (kl, rest) = take(rest, 4)?;
    let kl = u32::from_le_bytes([kl[0], kl[1], kl[2], kl[3]]) as usize;
    let (k, rest) = take(rest, kl)?;
    if k != key.as_bytes() {
        return Err(format!(
            "written for another adapter, driver or wgpu ({:?}; this one is {key:?})",
            String::from_utf8_lossy(k)
        ));
    }
    let (n, rest) = take(rest, 8)?;
    let n = u64::from_le_bytes(n.try_into().map_err(|_| "truncated")?) as usize;
    let (h, payload) = take(rest, 8)?;
    let h = u64::from_le_bytes(h.try_into().map_err(|_| "truncated")?);
    if payload.len() != n {
        return Err(format!("payload of {} bytes where the header says {n}", payload.len()));
    }
    if fnv1a(payload) != h {
        return Err("checksum mismatch (corrupt)".into());
    }
    Ok(payload)
}

/// Expand `#if`/`#else`/`#endif` and `{{NAME}}` in `source`.
pub fn preprocess(kernel: &str, source: &str, defines: &[(&'static str, String)]) -> Result<String> {
    let err = |message: String| EngineError::Preprocess { kernel: kernel.to_string(), message };
    let truthy = |name: &str| defines.iter().any(|(k, v)| *k == name && v != "0" && !v.is_empty());
    // Each frame: (this branch is taken, any branch of this #if was taken, parent is active).
    let mut stack: Vec<(bool, bool)> = Vec::new();
    let mut out = String::with_capacity(source.len());
    for (lineno, line) in source.lines().enumerate() {
        let t = line.trim_start();
        let active = stack.iter().all(|f| f.0);
        if let Some(rest) = t.strip_prefix("#if ") {
            let name = rest.trim();
            let val = match name.strip_prefix('!') {
                Some(n) => !truthy(n.trim()),
                None => truthy(name),
            };
            stack.push((val, val));
            continue;
        }
        if t.starts_with("#else") {
            let f = stack.last_mut().ok_or_else(|| err(format!("line {}: #else without #if", lineno + 1)))?;
            f.0 = !f.1;
            f.1 = true;
            continue;
        }
        if t.starts_with("#endif") {
            stack.pop().ok_or_else(|| err(format!("line {}: #endif without #if", lineno + 1)))?;
            continue;
        }
        if !active {
            continue;
        }
        let mut l = line.to_string();
        while let Some(s) = l.find("{{") {
            let e = l[s..].find("}}").ok_or_else(|| err(format!("line {}: unclosed {{{{", lineno + 1)))? + s;
            let name = &l[s + 2..e];
            let val = defines
                .iter()
                .find(|(k, _)| *k == name)
                .map(|(_, v)| v.clone())
                .ok_or_else(|| err(format!("line {}: no value for {{{{{name}}}}}", lineno + 1)))?;
            l.replace_range(s..e + 2, &val);
        }
        out.push_str(&l);
        out.push('\n');
    }
    if !stack.is_empty() {
        return Err(err("unterminated #if".into()));
    }
    Ok(out)
}

/// WGSL wants `enable` directives before any declaration, also before included snippets.
/// naga 30 rejects `enable subgroups;` (it enables subgroups from the device's features), while
/// browsers require it, so it is kept for the WebGPU backend only.
fn hoist_directives(text: &str, web: bool) -> String {
    let (dirs, rest): (Vec<&str>, Vec<&str>) = text.lines().partition(|l| l.trim_start().starts_with("enable "));
    let dirs: Vec<&str> = dirs.into_iter().filter(|d| web || !d.contains("subgroups")).collect();
    let mut out = dirs.join("\n");
    out.push('\n');
    out.push_str(&rest.join("\n"));
    out
}

/// The WGSL text the device compiles for `kernel` under `defines` (generated values included):
/// the includes, then the source, preprocessed, with `enable` directives first. `web` keeps
/// `enable subgroups;` for browsers (see [`hoist_directives`]).
pub fn kernel_text(kernel: &Kernel, defines: &[(&'static str, String)], web: bool) -> Result<String> {
    let mut full = kernel.includes.concat();
    full.push_str(kernel.source);
    Ok(hoist_directives(&preprocess(kernel.name, &full, defines)?, web))
}

impl Gpu {
    /// The pipeline for `kernel`'s `entry` under `defines`, built on first use.
    pub fn pipeline(
        &self,
        kernel: &Kernel,
        entry: &'static str,
        defines: &[(&'static str, String)],
    ) -> Result<Arc<wgpu::ComputePipeline>> {
        self.pipeline_generated(kernel, entry, defines, Vec::new)
    }

    /// Like [`Gpu::pipeline`] for kernels whose host writes part of the WGSL: `key` identifies the
    /// build, and `generate` (called only on a cache miss) adds the generated values, so a cached
    /// dispatch does not rebuild kilobytes of source just to look itself up.
    pub fn pipeline_generated(
        &self,
        kernel: &Kernel,
        entry: &'static str,
        key: &[(&'static str, String)],
        generate: impl FnOnce() -> Defines,
    ) -> Result<Arc<wgpu::ComputePipeline>> {
        let key = Key { kernel: kernel.name, entry, defines: key.to_vec() };
        if let Some(p) = self.inner.pipelines.map.lock().ok().and_then(|m| m.get(&key).cloned()) {
            return Ok(p);
        }
        let mut defines = key.defines.clone();
        defines.extend(generate());
        let web = self.info().backend == wgpu::Backend::BrowserWebGpu;
        let text = kernel_text(kernel, &defines, web)?;
        crate::dump::dump_if_asked(kernel.name, entry, &text)?;
        let label = format!("{}::{entry}", kernel.name);
        // Before the error scope opens, so an early return leaves none behind.
        let decl = bindings(&label, &text, entry)?;
        self.check_binding_limits(&label, &decl)?;
        let device = self.device();
        #[cfg(not(target_arch = "wasm32"))]
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let desc = wgpu::ShaderModuleDescriptor { label: Some(&label), source: wgpu::ShaderSource::Wgsl(text.into()) };
        let module = if kernel.unchecked {
            // SAFETY: `unchecked` kernels clamp or guard every storage index themselves (see
            // the field's doc); their tests run every tail and view case against a CPU reference.
            unsafe { device.create_shader_module_trusted(desc, wgpu::ShaderRuntimeChecks::unchecked()) }
        } else {
            device.create_shader_module(desc)
        };
        // An explicit layout of every declared binding: a layout derived from the shader drops
        // the bindings a specialisation never reads (a model without joints never reads qpos),
        // and the dispatch's bind group would then no longer match it.
        let entries: Vec<wgpu::BindGroupLayoutEntry> = decl
            .iter()
            .map(|b| wgpu::BindGroupLayoutEntry {
                binding: b.index,
                visibility: wgpu::ShaderStages::COMPUTE,
                ty: wgpu::BindingType::Buffer { ty: b.ty, has_dynamic_offset: false, min_binding_size: None },
                count: None,
            })
            .collect();
        let bgl = device
            .create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor { label: Some(&label), entries: &entries });
        let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some(&label),
            bind_group_layouts: &[Some(&bgl)],
            immediate_size: 0,
        });
        let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some(&label),
            layout: Some(&layout),
            module: &module,
            entry_point: Some(entry),
            compilation_options: Default::default(),
            cache: self.inner.pipelines.disk.as_ref().map(|d| &d.cache),
        });
        // Native callers get compile errors as values; the browser reports them asynchronously.
        #[cfg(not(target_arch = "wasm32"))]
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(EngineError::Kernel { kernel: label, message: e.to_string() });
        }
        let p = Arc::new(pipeline);
        if let Ok(mut m) = self.inner.pipelines.map.lock() {
            m.insert(key, p.clone());
        }
        // Persisted after every build: a run may end (or be killed) at any point, and a cache
        // of what was built so far already spares the next run that compile.
        if let Err(e) = self.save_pipeline_cache() {
            eprintln!("warning: {e}");
        }
        Ok(p)
    }

    /// What became of the persistent pipeline cache (see [`DiskCacheStatus`]).
    pub fn pipeline_cache_status(&self) -> &DiskCacheStatus {
        &self.inner.pipelines.status
    }

    /// Writes the driver's pipeline cache to its file (atomically: a temporary file renamed
    /// over it); a no-op without a persistent cache.
    pub fn save_pipeline_cache(&self) -> Result<()> {
        let Some(d) = self.inner.pipelines.disk.as_ref() else { return Ok(()) };
        let Some(data) = d.cache.get_data() else { return Ok(()) };
        let _one = d.save.lock();
        let err = |source| EngineError::PipelineCacheFile { path: d.path.display().to_string(), source };
        if let Some(dir) = d.path.parent() {
            std::fs::create_dir_all(dir).map_err(err)?;
        }
        // Unique per process and call: two devices of one process may save at once.
        static SAVES: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
        let n = SAVES.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let tmp = d.path.with_extension(format!("tmp{}-{n}", std::process::id()));
        std::fs::write(&tmp, encode_cache_file(&d.key, &data)).map_err(err)?;
        std::fs::rename(&tmp, &d.path).map_err(err)
    }

    /// Refuses a kernel that declares more buffers per stage than the device allows, naming
    /// the kernel, the count and the limit (wgpu would report it as a validation error).
    fn check_binding_limits(&self, label: &str, decl: &[Binding]) -> Result<()> {
        let l = self.limits();
        let storage = decl.iter().filter(|b| b.is_storage()).count() as u32;
        let uniform = decl.len() as u32 - storage;
        for (needs, limit, what) in [
            (storage, l.max_storage_buffers_per_shader_stage, "max_storage_buffers_per_shader_stage"),
            (uniform, l.max_uniform_buffers_per_shader_stage, "max_uniform_buffers_per_shader_stage"),
            (decl.len() as u32, l.max_bindings_per_bind_group, "max_bindings_per_bind_group"),
        ] {
            if needs > limit {
                return Err(EngineError::KernelLimit { kernel: label.to_string(), needs, limit, what });
            }
        }
        Ok(())
    }

    /// Number of pipelines built so far.
    pub fn pipelines_built(&self) -> usize {
        self.inner.pipelines.map.lock().map(|m| m.len()).unwrap_or(0)
    }
}

/// One `@group(0) @binding(N) var<…>` buffer declaration of a kernel's final text.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Binding {
    /// The binding number.
    pub index: u32,
    /// Uniform, read-only or read-write storage.
    pub ty: wgpu::BufferBindingType,
}

impl Binding {
    /// Whether this is a storage buffer (what `max_storage_buffers_per_shader_stage` counts).
    pub fn is_storage(&self) -> bool {
        matches!(self.ty, wgpu::BufferBindingType::Storage { .. })
    }
}

/// The buffer bindings `entry` of `text` binds, in binding order. Every kernel binds its
/// parameters (uniform) and tensors (storage) in group 0; anything else is refused by name.
/// A module whose binding numbers are all distinct binds all of them at every entry point; one
/// that reuses numbers (several entry points, each with its own bindings: `shaders/mhr.wgsl`)
/// gives each entry point the bindings declared between the previous entry point and itself.
pub fn bindings(kernel: &str, text: &str, entry: &str) -> Result<Vec<Binding>> {
    let err = |line: usize, message: &str| EngineError::Kernel {
        kernel: kernel.to_string(),
        message: format!("line {}: {message}", line + 1),
    };
    // (entry point or None while still pending, binding).
    let mut all: Vec<(Option<String>, Binding)> = Vec::new();
    let mut compute_next = false;
    for (no, line) in text.lines().enumerate() {
        let code = line.split("//").next().unwrap_or("");
        if code.contains("@compute") {
            compute_next = true;
        }
        if compute_next {
            if let Some(rest) = code.split("fn ").nth(1) {
                let name = rest.split('(').next().unwrap_or("").trim().to_string();
                for b in all.iter_mut().filter(|b| b.0.is_none()) {
                    b.0 = Some(name.clone());
                }
                compute_next = false;
            }
        }
        let Some(at) = code.find("@binding(") else { continue };
        if !code.contains("@group(0)") {
            return Err(err(no, "only bind group 0 is supported"));
        }
        let rest = &code[at + "@binding(".len()..];
        let index: u32 = rest
            .split(')')
            .next()
            .and_then(|n| n.trim().parse().ok())
            .ok_or_else(|| err(no, "unreadable binding number"))?;
        let space = code
            .split("var<")
            .nth(1)
            .and_then(|r| r.split('>').next())
            .map(|s| s.split(',').map(str::trim).collect::<Vec<_>>())
            .ok_or_else(|| err(no, "only buffer bindings (var<uniform> / var<storage, …>) are supported"))?;
        let ty = match space.as_slice() {
            ["uniform"] => wgpu::BufferBindingType::Uniform,
            ["storage"] | ["storage", "read"] => wgpu::BufferBindingType::Storage { read_only: true },
            ["storage", "read_write"] => wgpu::BufferBindingType::Storage { read_only: false },
            _ => return Err(err(no, "unsupported address space")),
        };
        all.push((None, Binding { index, ty }));
    }
    let mut numbers: Vec<u32> = all.iter().map(|b| b.1.index).collect();
    numbers.sort_unstable();
    let shared = numbers.windows(2).all(|w| w[0] != w[1]);
    let mut out: Vec<Binding> =
        all.into_iter().filter(|(e, _)| shared || e.as_deref() == Some(entry)).map(|(_, b)| b).collect();
    out.sort_by_key(|b| b.index);
    if let Some(w) = out.windows(2).find(|w| w[0].index == w[1].index) {
        return Err(EngineError::Kernel {
            kernel: kernel.to_string(),
            message: format!("entry point `{entry}`: binding {} declared twice", w[0].index),
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::{bindings, decode_cache_file, encode_cache_file, preprocess, Binding, DiskCacheStatus, Kernel};
    use crate::gpu::{Gpu, GpuOptions, PipelineCacheDir};

    #[test]
    fn a_cache_file_is_refused_when_cut_flipped_or_foreign() {
        let f = encode_cache_file("key-a", b"payload bytes");
        assert_eq!(decode_cache_file("key-a", &f).unwrap(), b"payload bytes");
        assert!(decode_cache_file("key-b", &f).unwrap_err().contains("another adapter"));
        assert!(decode_cache_file("key-a", &f[..f.len() - 1]).is_err());
        let mut flipped = f.clone();
        let last = flipped.len() - 1;
        flipped[last] ^= 1;
        assert!(decode_cache_file("key-a", &flipped).unwrap_err().contains("checksum"));
        assert!(decode_cache_file("key-a", b"garbage").unwrap_err().contains("magic"));
        assert!(decode_cache_file("key-a", b"").is_err());
    }

    const TOY: Kernel = Kernel {
        name: "toy_cache",
        source: "@group(0) @binding(0) var<storage, read_write> o: array<f32>;\n\
                 @compute @workgroup_size(1)\nfn main() { o[0] = 1.0; }\n",
        includes: &[],
        unchecked: false,
    };

    /// A device whose persistent cache lives in `dir`, with the toy kernel built on it.
    fn open_and_build(dir: &std::path::Path) -> DiskCacheStatus {
        let opts =
            GpuOptions { pipeline_cache: PipelineCacheDir::Dir(dir.to_path_buf()), ..GpuOptions::default().with_env() };
        let gpu = Gpu::new(opts).unwrap();
        gpu.pipeline(&TOY, "main", &[]).unwrap();
        gpu.pipeline_cache_status().clone()
    }

    #[test]
    fn a_corrupt_or_foreign_pipeline_cache_is_ignored_and_replaced() {
        let _g = crate::testing::gpu();
        let dir = std::env::temp_dir().join(format!("b3d-plc-test-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let path = match open_and_build(&dir) {
            DiskCacheStatus::Fresh(p) => p,
            // Only Vulkan keeps one; nothing more to check elsewhere.
            DiskCacheStatus::Off(why) => return eprintln!("no pipeline cache here: {why}"),
            other => panic!("an empty directory gave {other:?}"),
        };
        let good = std::fs::read(&path).unwrap();
        assert!(matches!(open_and_build(&dir), DiskCacheStatus::Loaded { .. }));
        // Corrupt: random bytes, a flipped payload byte, a cut file.
        let mut flipped = good.clone();
        let last = flipped.len() - 1;
        flipped[last] ^= 0x55;
        for bad in [b"not a cache at all".to_vec(), flipped, good[..good.len() / 2].to_vec()] {
            std::fs::write(&path, &bad).unwrap();
            let st = open_and_build(&dir);
            assert!(matches!(st, DiskCacheStatus::Ignored { .. }), "{st:?}");
            // Replaced by a good one.
            assert!(matches!(open_and_build(&dir), DiskCacheStatus::Loaded { .. }));
        }
        // Foreign: another adapter's key around this file's payload; and a payload that passes
        // our checksum but that wgpu refuses (not its header).
        let key_len = u32::from_le_bytes([good[8], good[9], good[10], good[11]]) as usize;
        let key = String::from_utf8(good[12..12 + key_len].to_vec()).unwrap();
        let payload = decode_cache_file(&key, &good).unwrap().to_vec();
        for (k, pl) in [(format!("{key}-other-driver"), payload.clone()), (key.clone(), b"WGPUPLCH junk".to_vec())] {
            std::fs::write(&path, encode_cache_file(&k, &pl)).unwrap();
            let st = open_and_build(&dir);
            assert!(matches!(st, DiskCacheStatus::Ignored { .. }), "{st:?}");
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn declared_bindings_are_read_from_the_text() {
        let t = "@group(0) @binding(0) var<uniform> p: P;\n// @binding(9) in a comment\n\
                 @group(0) @binding(2) var<storage, read_write> o: array<f32>;\n\
                 @group(0) @binding(1) var<storage, read> a: array<f32>;\n\
                 @compute @workgroup_size(1)\nfn main() {}\n@compute @workgroup_size(1)\nfn other() {}";
        let ro = wgpu::BufferBindingType::Storage { read_only: true };
        let rw = wgpu::BufferBindingType::Storage { read_only: false };
        let want = vec![
            Binding { index: 0, ty: wgpu::BufferBindingType::Uniform },
            Binding { index: 1, ty: ro },
            Binding { index: 2, ty: rw },
        ];
        // Distinct numbers: every entry point binds them all, used or not.
        assert_eq!(bindings("k", t, "main").unwrap(), want);
        assert_eq!(bindings("k", t, "other").unwrap(), want);
        // Reused numbers: each entry point binds the ones declared just before it.
        let t = "@group(0) @binding(0) var<uniform> p: P;\n@compute @workgroup_size(1)\nfn a() {}\n\
                 @group(0) @binding(0) var<uniform> q: Q;\n@group(0) @binding(1) var<storage> x: array<f32>;\n\
                 @compute @workgroup_size(1)\nfn b() {}";
        assert_eq!(bindings("k", t, "a").unwrap(), want[..1]);
        assert_eq!(bindings("k", t, "b").unwrap(), want[..2]);
        assert!(bindings("k", "@group(1) @binding(0) var<uniform> p: P;", "main").is_err());
        assert!(bindings("k", "@group(0) @binding(0) var t: texture_2d<f32>;", "main").is_err());
    }

    #[test]
    fn preprocess_branches_and_values() {
        let src = "a\n#if X\nb {{N}}\n#else\nc\n#endif\n#if !X\nd\n#endif\ne";
        let on = preprocess("t", src, &[("X", "1".into()), ("N", "7".into())]).unwrap();
        assert_eq!(on, "a\nb 7\ne\n");
        let off = preprocess("t", src, &[("N", "7".into())]).unwrap();
        assert_eq!(off, "a\nc\nd\ne\n");
        assert!(preprocess("t", "#if X\n", &[]).is_err());
        assert!(preprocess("t", "{{M}}", &[]).is_err());
        assert!(preprocess("t", "#endif", &[]).is_err());
    }

    #[test]
    fn nested_if_inside_inactive_branch_stays_inactive() {
        let src = "#if A\n#if B\nx\n#else\ny\n#endif\n#endif\nz";
        assert_eq!(preprocess("t", src, &[("B", "1".into())]).unwrap(), "z\n");
        assert_eq!(preprocess("t", src, &[("A", "1".into())]).unwrap(), "y\nz\n");
    }
}
