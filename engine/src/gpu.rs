//! Adapter selection, device creation and the shared per-device state.

use std::sync::Arc;

use crate::error::{EngineError, Result};
use crate::pool::BufferPool;
use crate::registry::{DiskCacheStatus, PipelineCache};

/// Environment variable naming an adapter (case-insensitive substring of its name).
pub const ADAPTER_ENV: &str = "B3D_ADAPTER";
/// Environment variable that, set to `default`, requests WebGPU default limits instead of the adapter's.
pub const LIMITS_ENV: &str = "B3D_LIMITS";

/// Environment variable for the persistent pipeline cache: `off` (or `0`) disables it, any other
/// value is the directory to keep it in (default: `$XDG_CACHE_HOME/b3d-wgpu`, else
/// `~/.cache/b3d-wgpu`).
pub const PIPELINE_CACHE_ENV: &str = "B3D_PIPELINE_CACHE";

/// Where compiled pipelines are kept between runs (Vulkan, native; see docs/kernels.md).
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum PipelineCacheDir {
    /// `B3D_PIPELINE_CACHE`, else the user's cache directory.
    Default,
    /// No persistent cache.
    Off,
    /// This directory.
    Dir(std::path::PathBuf),
}

/// Which limits to ask the device for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LimitsRequest {
    /// Everything the adapter offers, falling back to the WebGPU defaults if that request fails.
    Adapter,
    /// The WebGPU defaults (what a browser guarantees); handy to emulate the web natively.
    WebGpuDefaults,
}

/// How to pick and open a GPU.
#[derive(Clone, Debug)]
pub struct GpuOptions {
    /// Case-insensitive substring of the adapter name, or `#K` for the K-th adapter (0-based, in
    /// `list_adapters` order); `None` takes `B3D_ADAPTER` or the best adapter.
    pub adapter: Option<String>,
    /// Backends to search; defaults to all primary ones, overridden by `WGPU_BACKEND`.
    pub backends: wgpu::Backends,
    /// Limits to request.
    pub limits: LimitsRequest,
    /// Request `shader-f16` when the adapter has it.
    pub allow_f16: bool,
    /// Request subgroups when the adapter has them.
    pub allow_subgroups: bool,
    /// Ask for a smaller storage-binding limit than the adapter's (tests of the splitting and
    /// refusal paths, or emulating a small mobile GPU).
    pub max_binding: Option<u64>,
    /// Ask for fewer storage buffers per shader stage than the adapter's (tests of the
    /// refusal of kernels that declare more).
    pub max_storage_buffers: Option<u32>,
    /// Ask for a smaller largest buffer than the adapter's (tests of allocation refusals).
    pub max_buffer_size: Option<u64>,
    /// Where compiled pipelines persist between runs.
    pub pipeline_cache: PipelineCacheDir,
}

impl Default for GpuOptions {
    fn default() -> Self {
        Self {
            adapter: None,
            backends: wgpu::Backends::PRIMARY,
            limits: LimitsRequest::Adapter,
            allow_f16: true,
            allow_subgroups: true,
            max_binding: None,
            max_storage_buffers: None,
            max_buffer_size: None,
            pipeline_cache: PipelineCacheDir::Default,
        }
    }
}

impl GpuOptions {
    /// Apply `B3D_ADAPTER`, `B3D_LIMITS` and `WGPU_BACKEND` where the caller left things open.
    #[cfg_attr(target_arch = "wasm32", allow(unused_mut))]
    pub fn with_env(mut self) -> Self {
        #[cfg(not(target_arch = "wasm32"))]
        {
            if self.adapter.is_none() {
                self.adapter = std::env::var(ADAPTER_ENV).ok().filter(|s| !s.is_empty());
            }
            if std::env::var(LIMITS_ENV).map(|v| v.eq_ignore_ascii_case("default")).unwrap_or(false) {
                self.limits = LimitsRequest::WebGpuDefaults;
            }
            self.backends = wgpu::Backends::from_env().unwrap_or(self.backends);
        }
        self
    }
}

/// Optional device capabilities the kernels can use.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct GpuFeatures {
    /// `shader-f16` (f16 arithmetic in WGSL).
    pub shader_f16: bool,
    /// Subgroup operations.
    pub subgroups: bool,
    /// Timestamp queries.
    pub timestamps: bool,
    /// Smallest subgroup size the adapter reports (0 when unknown).
    pub subgroup_min_size: u32,
    /// Largest subgroup size the adapter reports (0 when unknown).
    pub subgroup_max_size: u32,
}

/// What was opened: adapter identity, granted limits and features.
#[derive(Clone, Debug)]
pub struct GpuInfo {
    /// Adapter name as the driver reports it.
    pub name: String,
    /// Backend (Vulkan, Metal, Dx12, BrowserWebGpu, Gl).
    pub backend: wgpu::Backend,
    /// Driver name.
    pub driver: String,
    /// Driver version or extra information.
    pub driver_info: String,
    /// Discrete, integrated, CPU, …
    pub device_type: wgpu::DeviceType,
    /// True when the device runs with the WebGPU default limits (adapter limits refused or not asked).
    pub default_limits: bool,
}

impl std::fmt::Display for GpuInfo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} ({:?}, {:?}, driver {} {})",
            self.name, self.backend, self.device_type, self.driver, self.driver_info
        )
    }
}

pub(crate) struct GpuInner {
    pub(crate) device: wgpu::Device,
    pub(crate) queue: wgpu::Queue,
    pub(crate) info: GpuInfo,
    pub(crate) limits: wgpu::Limits,
    pub(crate) features: GpuFeatures,
    pub(crate) pool: BufferPool,
    pub(crate) pipelines: PipelineCache,
}

/// An open GPU: device, queue, buffer pool and kernel cache. Cheap to clone.
#[derive(Clone)]
pub struct Gpu {
    pub(crate) inner: Arc<GpuInner>,
}

impl std::fmt::Debug for Gpu {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Gpu").field("info", &self.inner.info).finish_non_exhaustive()
    }
}

#[cfg(not(target_arch = "wasm32"))]
fn type_rank(t: wgpu::DeviceType) -> u32 {
    match t {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Cpu => 3,
        wgpu::DeviceType::Other => 4,
    }
}

/// Names of all adapters wgpu can see on these backends (native only; the browser offers one).
#[cfg(not(target_arch = "wasm32"))]
pub async fn list_adapters(backends: wgpu::Backends) -> Vec<wgpu::AdapterInfo> {
    let instance = make_instance(backends);
    instance.enumerate_adapters(backends).await.iter().map(|a| a.get_info()).collect()
}

fn make_instance(backends: wgpu::Backends) -> wgpu::Instance {
    let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
    desc.backends = backends;
    // Validation layers cost a lot on lavapipe; wgpu's own validation is always on.
    desc.flags = wgpu::InstanceFlags::default().with_env();
    wgpu::Instance::new(desc)
}

async fn pick_adapter(instance: &wgpu::Instance, opts: &GpuOptions) -> Result<wgpu::Adapter> {
    #[cfg(not(target_arch = "wasm32"))]
    {
        let adapters = instance.enumerate_adapters(opts.backends).await;
        let names: Vec<String> = adapters
            .iter()
            .enumerate()
            .map(|(k, a)| {
                let i = a.get_info();
                format!("#{k} {} ({:?})", i.name, i.backend)
            })
            .collect();
        let by_index = opts.adapter.as_deref().and_then(|w| w.strip_prefix('#')).and_then(|k| k.parse::<usize>().ok());
        let mut candidates: Vec<wgpu::Adapter> = match &opts.adapter {
            // `#K`: the K-th adapter in enumeration order (`b3d-wgpu info --all`), so one
            // process per GPU can be pinned by a scheduler's local rank.
            Some(_) if by_index.is_some() => adapters.into_iter().skip(by_index.unwrap_or(0)).take(1).collect(),
            Some(want) => {
                let want_l = want.to_lowercase();
                adapters.into_iter().filter(|a| a.get_info().name.to_lowercase().contains(&want_l)).collect()
            }
            None => adapters,
        };
        // wgpu lists GL adapters next to Vulkan ones for the same chip; prefer the compute-capable backends.
        candidates.sort_by_key(|a| {
            let i = a.get_info();
            (type_rank(i.device_type), matches!(i.backend, wgpu::Backend::Gl) as u32)
        });
        match candidates.into_iter().next() {
            Some(a) => Ok(a),
            None => Err(EngineError::NoAdapter {
                wanted: opts.adapter.clone().unwrap_or_default(),
                hint: if names.is_empty() {
                    "wgpu sees no adapter at all; install a Vulkan/Metal/DX12 driver (for a CPU fallback: \
                     apt-get install mesa-vulkan-drivers and set VK_DRIVER_FILES=/usr/share/vulkan/icd.d/lvp_icd.x86_64.json)"
                        .to_string()
                } else {
                    format!("available adapters: {}", names.join(", "))
                },
            }),
        }
    }
    #[cfg(target_arch = "wasm32")]
    {
        instance
            .request_adapter(&wgpu::RequestAdapterOptions {
                power_preference: wgpu::PowerPreference::HighPerformance,
                ..Default::default()
            })
            .await
            .map_err(|e| EngineError::NoAdapter {
                wanted: opts.adapter.clone().unwrap_or_default(),
                hint: format!("the browser offers no WebGPU adapter ({e}); enable WebGPU"),
            })
    }
}

impl Gpu {
    /// Open a GPU (async core; works in the browser).
    pub async fn new_async(opts: GpuOptions) -> Result<Gpu> {
        let instance = make_instance(opts.backends);
        let adapter = pick_adapter(&instance, &opts).await?;
        let ai = adapter.get_info();
        let af = adapter.features();
        let mut wanted = wgpu::Features::empty();
        if opts.allow_f16 {
            wanted |= wgpu::Features::SHADER_F16;
        }
        if opts.allow_subgroups {
            wanted |= wgpu::Features::SUBGROUP;
        }
        wanted |= wgpu::Features::TIMESTAMP_QUERY | wgpu::Features::TIMESTAMP_QUERY_INSIDE_ENCODERS;
        let cache_dir = cache_dir(&opts.pipeline_cache);
        if cache_dir.is_ok() {
            wanted |= wgpu::Features::PIPELINE_CACHE;
        }
        let features = af & wanted;
        let adapter_limits = adapter.limits();
        let mut attempts: Vec<(wgpu::Limits, bool)> = Vec::new();
        if opts.limits == LimitsRequest::Adapter {
            attempts.push((adapter_limits.clone(), false));
        }
        attempts.push((wgpu::Limits::default().or_worse_values_from(&adapter_limits), true));
        let mut last_err = None;
        for (mut limits, is_default) in attempts {
            if let Some(mb) = opts.max_binding {
                limits.max_storage_buffer_binding_size = limits.max_storage_buffer_binding_size.min(mb);
            }
            if let Some(n) = opts.max_storage_buffers {
                limits.max_storage_buffers_per_shader_stage = limits.max_storage_buffers_per_shader_stage.min(n);
            }
            if let Some(n) = opts.max_buffer_size {
                limits.max_buffer_size = limits.max_buffer_size.min(n);
                limits.max_storage_buffer_binding_size = limits.max_storage_buffer_binding_size.min(n);
            }
            let desc = wgpu::DeviceDescriptor {
                label: Some("b3d"),
                required_features: features,
                required_limits: limits.clone(),
                experimental_features: wgpu::ExperimentalFeatures::disabled(),
                memory_hints: wgpu::MemoryHints::Performance,
                trace: wgpu::Trace::Off,
            };
            match adapter.request_device(&desc).await {
                Ok((device, queue)) => {
                    let info = GpuInfo {
                        name: ai.name.clone(),
                        backend: ai.backend,
                        driver: ai.driver.clone(),
                        driver_info: ai.driver_info.clone(),
                        device_type: ai.device_type,
                        default_limits: is_default,
                    };
                    let feats = GpuFeatures {
                        shader_f16: features.contains(wgpu::Features::SHADER_F16),
                        subgroups: features.contains(wgpu::Features::SUBGROUP),
                        timestamps: features.contains(wgpu::Features::TIMESTAMP_QUERY),
                        subgroup_min_size: ai.subgroup_min_size,
                        subgroup_max_size: ai.subgroup_max_size,
                    };
                    let limits = device.limits();
                    let (disk, status) = match &cache_dir {
                        Ok(dir) if features.contains(wgpu::Features::PIPELINE_CACHE) => {
                            open_disk_cache(&device, &ai, dir)
                        }
                        Ok(_) => (None, DiskCacheStatus::Off("the adapter has no pipeline cache".into())),
                        Err(why) => (None, DiskCacheStatus::Off(why.clone())),
                    };
                    return Ok(Gpu {
                        inner: Arc::new(GpuInner {
                            pool: BufferPool::new(device.clone()),
                            pipelines: PipelineCache::new(disk, status),
                            device,
                            queue,
                            info,
                            limits,
                            features: feats,
                        }),
                    });
                }
                Err(e) => last_err = Some(e),
            }
        }
        Err(EngineError::RequestDevice {
            adapter: ai.name,
            source: last_err.expect("at least one device request was attempted"),
        })
    }

    /// Open a GPU, blocking (native callers).
    #[cfg(not(target_arch = "wasm32"))]
    pub fn new(opts: GpuOptions) -> Result<Gpu> {
        pollster::block_on(Self::new_async(opts))
    }

    /// The wgpu device.
    pub fn device(&self) -> &wgpu::Device {
        &self.inner.device
    }

    /// The wgpu queue.
    pub fn queue(&self) -> &wgpu::Queue {
        &self.inner.queue
    }

    /// Adapter identity.
    pub fn info(&self) -> &GpuInfo {
        &self.inner.info
    }

    /// Limits granted to the device.
    pub fn limits(&self) -> &wgpu::Limits {
        &self.inner.limits
    }

    /// Optional features granted to the device.
    pub fn features(&self) -> GpuFeatures {
        self.inner.features
    }

    /// The buffer pool that tensors are allocated from.
    pub fn pool(&self) -> &BufferPool {
        &self.inner.pool
    }

    /// Block until all submitted work is done (native); a no-op in the browser.
    pub fn sync(&self) -> Result<()> {
        self.inner
            .device
            .poll(wgpu::PollType::wait_indefinitely())
            .map(|_| ())
            .map_err(|e| EngineError::Readback(format!("waiting for the device: {e}")))
    }

    /// Largest number of bytes one storage binding may cover.
    pub fn max_binding(&self) -> u64 {
        self.inner.limits.max_storage_buffer_binding_size.min(self.inner.limits.max_buffer_size)
    }

    /// A multi-line report of adapter, limits and features (for `b3d-wgpu info`).
    pub fn report(&self) -> String {
        let l = &self.inner.limits;
        let f = &self.inner.features;
        format!(
            "adapter: {}\nbackend: {:?}\ndevice type: {:?}\ndriver: {} {}\nlimits: {}\n  \
             max_storage_buffer_binding_size {}\n  max_buffer_size {}\n  \
             max_compute_workgroup_storage_size {}\n  max_compute_invocations_per_workgroup {}\n  \
             max_storage_buffers_per_shader_stage {}\n  max_compute_workgroups_per_dimension {}\n\
             features: shader-f16 {}, subgroups {} (size {}..{}), timestamps {}",
            self.inner.info.name,
            self.inner.info.backend,
            self.inner.info.device_type,
            self.inner.info.driver,
            self.inner.info.driver_info,
            if self.inner.info.default_limits { "WebGPU defaults" } else { "adapter's own" },
            l.max_storage_buffer_binding_size,
            l.max_buffer_size,
            l.max_compute_workgroup_storage_size,
            l.max_compute_invocations_per_workgroup,
            l.max_storage_buffers_per_shader_stage,
            l.max_compute_workgroups_per_dimension,
            yes(f.shader_f16),
            yes(f.subgroups),
            f.subgroup_min_size,
            f.subgroup_max_size,
            yes(f.timestamps),
        )
    }
}

/// The directory of the persistent pipeline cache, or why there is none. Only Vulkan drivers
/// take wgpu's pipeline cache; the browser has no file system.
fn cache_dir(opt: &PipelineCacheDir) -> std::result::Result<std::path::PathBuf, String> {
    #[cfg(target_arch = "wasm32")]
    {
        let _ = opt;
        Err("no pipeline cache in the browser".into())
    }
    #[cfg(not(target_arch = "wasm32"))]
    {
        let env = || std::env::var(PIPELINE_CACHE_ENV).ok().filter(|v| !v.is_empty());
        match opt {
            PipelineCacheDir::Off => Err("switched off".into()),
            PipelineCacheDir::Dir(d) => Ok(d.clone()),
            PipelineCacheDir::Default => match env() {
                Some(v) if v.eq_ignore_ascii_case("off") || v == "0" => Err(format!("{PIPELINE_CACHE_ENV}={v}")),
                Some(v) => Ok(v.into()),
                None => std::env::var_os("XDG_CACHE_HOME")
                    .filter(|v| !v.is_empty())
                    .map(std::path::PathBuf::from)
                    .or_else(|| {
                        std::env::var_os("HOME")
                            .filter(|v| !v.is_empty())
                            .map(|h| std::path::Path::new(&h).join(".cache"))
                    })
                    .map(|d| d.join("b3d-wgpu"))
                    .ok_or_else(|| "neither XDG_CACHE_HOME nor HOME is set".to_string()),
            },
        }
    }
}

/// The identity a cache file is valid for: wgpu's adapter key (backend, vendor, device), the
/// driver and its version, and this wgpu; the file name is its hash, the file holds it in full.
#[cfg(not(target_arch = "wasm32"))]
fn cache_key(ai: &wgpu::AdapterInfo) -> Option<String> {
    let base = wgpu::util::pipeline_cache_key(ai)?;
    Some(format!("{base}|{}|{}|{}|wgpu-30.0.2", ai.name, ai.driver, ai.driver_info))
}

/// Opens the cache file in `dir` for this adapter and hands its data to the driver; a missing
/// file starts empty, an unusable one is ignored with a warning (never an error: the cache only
/// saves time).
#[cfg(not(target_arch = "wasm32"))]
fn open_disk_cache(
    device: &wgpu::Device,
    ai: &wgpu::AdapterInfo,
    dir: &std::path::Path,
) -> (Option<crate::registry::DiskCache>, DiskCacheStatus) {
    use crate::registry::{decode_cache_file, DiskCache};
    let Some(key) = cache_key(ai) else {
        return (None, DiskCacheStatus::Off(format!("the {:?} backend has no pipeline cache", ai.backend)));
    };
    let name = key.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ b as u64).wrapping_mul(0x0100_0000_01b3));
    let path = dir.join(format!("pipelines-{name:016x}.bin"));
    let empty = |label| {
        // SAFETY: no data is handed to the driver.
        unsafe {
            device.create_pipeline_cache(&wgpu::PipelineCacheDescriptor {
                label: Some(label),
                data: None,
                fallback: true,
            })
        }
    };
    let ignored = |why: String| {
        eprintln!("warning: pipeline cache {} ignored: {why}", path.display());
        DiskCacheStatus::Ignored { path: path.clone(), why }
    };
    let (cache, status) = match std::fs::read(&path) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => (empty("b3d"), DiskCacheStatus::Fresh(path.clone())),
        Err(e) => (empty("b3d"), ignored(format!("unreadable: {e}"))),
        Ok(file) => match decode_cache_file(&key, &file) {
            Err(why) => (empty("b3d"), ignored(why)),
            Ok(payload) => {
                let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
                // SAFETY: the payload is what `PipelineCache::get_data` returned on this
                // adapter, driver and wgpu (the key checked above, the checksum intact); wgpu
                // validates its own header and the driver its own (Vulkan requires it to).
                let cache = unsafe {
                    device.create_pipeline_cache(&wgpu::PipelineCacheDescriptor {
                        label: Some("b3d"),
                        data: Some(payload),
                        // Refused rather than silently dropped, so the status says so.
                        fallback: false,
                    })
                };
                match pollster::block_on(scope.pop()) {
                    Some(e) => (empty("b3d"), ignored(format!("refused by wgpu: {e}"))),
                    None => (cache, DiskCacheStatus::Loaded { path: path.clone(), bytes: file.len() }),
                }
            }
        },
    };
    (Some(DiskCache { cache, path, key, save: std::sync::Mutex::new(()) }), status)
}

#[cfg(target_arch = "wasm32")]
fn open_disk_cache(
    _device: &wgpu::Device,
    _ai: &wgpu::AdapterInfo,
    _dir: &std::path::Path,
) -> (Option<crate::registry::DiskCache>, DiskCacheStatus) {
    (None, DiskCacheStatus::Off("no pipeline cache in the browser".into()))
}

fn yes(b: bool) -> &'static str {
    if b {
        "yes"
    } else {
        "no"
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_unknown_adapter_name_lists_the_ones_that_exist() {
        let _g = crate::testing::gpu();
        let e =
            Gpu::new(GpuOptions { adapter: Some("no-such-adapter-xyz".into()), ..GpuOptions::default() }).unwrap_err();
        let msg = e.to_string();
        assert!(matches!(e, EngineError::NoAdapter { .. }), "{msg}");
        assert!(msg.contains("no-such-adapter-xyz") && msg.contains("available adapters"), "{msg}");
    }

    #[test]
    fn webgpu_default_limits_are_granted_on_request() {
        let _g = crate::testing::gpu();
        let gpu =
            Gpu::new(GpuOptions { limits: LimitsRequest::WebGpuDefaults, ..GpuOptions::default().with_env() }).unwrap();
        assert!(gpu.info().default_limits);
        let d = wgpu::Limits::default();
        assert!(gpu.limits().max_compute_invocations_per_workgroup <= d.max_compute_invocations_per_workgroup);
        assert!(gpu.limits().max_storage_buffer_binding_size <= d.max_storage_buffer_binding_size);
        assert!(gpu.report().contains("WebGPU defaults"));
    }
}
