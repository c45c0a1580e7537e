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

/// Cache of built compute pipelines.
#[derive(Default)]
pub struct PipelineCache {
    map: Mutex<HashMap<Key, Arc<wgpu::ComputePipeline>>>,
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
        let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some(&label),
            layout: None,
            module: &module,
            entry_point: Some(entry),
            compilation_options: Default::default(),
            cache: None,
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
        Ok(p)
    }

    /// Number of pipelines built so far.
    pub fn pipelines_built(&self) -> usize {
        self.inner.pipelines.map.lock().map(|m| m.len()).unwrap_or(0)
    }
}

#[cfg(test)]
mod tests {
    use super::preprocess;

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
