//! The JavaScript API (wasm-bindgen). Everything that touches the GPU returns a Promise: the
//! browser cannot block on a device or a read-back.
//!
//! ```js
//! import initWasm, { connect, example_trc } from "./pkg/b3d_web.js";
//! await initWasm();
//! const b3d = await connect(true);            // false: no WebGPU, CPU only
//! const fit = await b3d.fit("walk.trc", example_trc(), "", [], "", [], false, (phase, done, total) => {});
//! fit.columns; fit.values;                     // the native .mot's columns and numbers
//! const fk = await b3d.fk(new Float32Array(b3d.neutral_qpos()));   // batched GPU FK
//! ```

use std::rc::Rc;

use b3d_engine::{Batch, Gpu, GpuOptions, Tensor};
use b3d_ik::b3d99::B3d99;
use b3d_ik::fit::{fit_trajectory_async, CpuSolver, Yielding};
use b3d_ik::fk::gpu::GpuModel;
use js_sys::{Function, Promise};
use wasm_bindgen::prelude::*;
use wasm_bindgen_futures::{future_to_promise, JsFuture};

use crate::{FitOutput, GpuFrameSolver, WebError};

// A panic (e.g. wgpu's handler of an uncaptured WebGPU validation error: a kernel that does not
// compile) leaves the module unusable and its promises pending; the page is told at once.
#[wasm_bindgen(inline_js = "export function b3d_yield() { return new Promise((r) => setTimeout(r, 0)); }\n\
export function b3d_panic(s) { console.error(s); if (globalThis.b3dState) globalThis.b3dState.error = s; \
if (typeof WorkerGlobalScope !== \"undefined\" && globalThis instanceof WorkerGlobalScope) globalThis.postMessage({ type: \"panic\", message: s }); }")]
extern "C" {
    fn b3d_yield() -> Promise;
    fn b3d_panic(s: &str);
}

fn js_err(e: impl std::fmt::Display) -> JsValue {
    JsError::new(&e.to_string()).into()
}

/// Hands the event loop back to the page between frames, so progress is drawn and the tab
/// stays responsive through a fit of many seconds.
async fn yield_to_page() {
    // A rejected timer promise only means the yield did not happen; the solve goes on.
    let _ = JsFuture::from(b3d_yield()).await;
}

struct Inner {
    gpu: Option<(Gpu, GpuModel)>,
}

/// The library in a page: the WebGPU device (if any) and B3D-99 prepared for it.
#[wasm_bindgen]
pub struct B3d {
    inner: Rc<Inner>,
    adapter: String,
    gpu_error: Option<String>,
}

/// Open the WebGPU device and prepare B3D-99 on it. With `webgpu` false (the page found no
/// `navigator.gpu` adapter) or when the device cannot be opened, the instance is CPU-only and
/// [`B3d::gpu_error`] says why.
#[wasm_bindgen]
pub async fn connect(webgpu: bool) -> B3d {
    std::panic::set_hook(Box::new(|info| b3d_panic(&format!("b3d-web panicked: {info}"))));
    let opened = if webgpu {
        match Gpu::new_async(GpuOptions::default()).await {
            Ok(gpu) => {
                let b = B3d99::get();
                match GpuModel::new(&gpu, &b.model, &b.scale) {
                    Ok(gm) => Ok((gpu, gm)),
                    Err(e) => Err(e.to_string()),
                }
            }
            Err(e) => Err(e.to_string()),
        }
    } else {
        Err("this browser offers no WebGPU adapter (navigator.gpu is missing or returned none)".to_string())
    };
    match opened {
        Ok((gpu, gm)) => {
            let i = gpu.info();
            // wgpu's WebGPU backend leaves the name empty; the page adds the browser's GPUAdapterInfo.
            let name = if i.name.is_empty() { String::new() } else { format!("{}, ", i.name) };
            let adapter =
                format!("{name}{:?}{}", i.backend, if i.default_limits { ", WebGPU default limits" } else { "" });
            B3d { inner: Rc::new(Inner { gpu: Some((gpu, gm)) }), adapter, gpu_error: None }
        }
        Err(e) => B3d { inner: Rc::new(Inner { gpu: None }), adapter: String::new(), gpu_error: Some(e) },
    }
}

/// The shipped example trajectory (`data/walk.trc`).
#[wasm_bindgen]
pub fn example_trc() -> String {
    crate::EXAMPLE_TRC.to_string()
}

#[wasm_bindgen]
impl B3d {
    /// The adapter's name and backend; empty without a GPU.
    #[wasm_bindgen(getter)]
    pub fn adapter(&self) -> String {
        self.adapter.clone()
    }

    /// Why there is no GPU, if there is none.
    #[wasm_bindgen(getter)]
    pub fn gpu_error(&self) -> Option<String> {
        self.gpu_error.clone()
    }

    /// The engine's report of the device (limits, features); empty without a GPU.
    pub fn report(&self) -> String {
        self.inner.gpu.as_ref().map(|(g, _)| g.report()).unwrap_or_default()
    }

    /// B3D-99's generalized coordinates per pose.
    #[wasm_bindgen(getter)]
    pub fn nq(&self) -> usize {
        B3d99::get().model.nq
    }

    /// B3D-99's bodies (world first).
    pub fn body_names(&self) -> Vec<String> {
        B3d99::get()
            .model
            .bodies
            .iter()
            .enumerate()
            .map(|(i, b)| b.name.clone().unwrap_or_else(|| format!("body{i}")))
            .collect()
    }

    /// Parent of each body (the world is its own).
    pub fn parents(&self) -> Vec<u32> {
        B3d99::get().model.bodies.iter().map(|b| b.parent as u32).collect()
    }

    /// B3D-99's 102 marker names in model order.
    pub fn marker_names(&self) -> Vec<String> {
        b3d_ik::markerset::MarkerSet::movi().names()
    }

    /// The neutral pose.
    pub fn neutral_qpos(&self) -> Vec<f64> {
        B3d99::get().neutral()
    }

    /// Batched GPU FK of unscaled B3D-99: `qpos` holds `B × nq` values; resolves to an
    /// [`FkBatch`] with body origins and site positions.
    pub fn fk(&self, qpos: Vec<f32>) -> Promise {
        let inner = self.inner.clone();
        future_to_promise(async move {
            let Some((gpu, gm)) = &inner.gpu else {
                return Err(js_err("no WebGPU device: FK on the GPU is unavailable"));
            };
            if qpos.is_empty() || !qpos.len().is_multiple_of(gm.nq) {
                return Err(js_err(format!(
                    "fk: qpos has {} values, expected a multiple of nq = {}",
                    qpos.len(),
                    gm.nq
                )));
            }
            let n = qpos.len() / gm.nq;
            let q = Tensor::from_f32(gpu, &[n, gm.nq], &qpos).map_err(js_err)?;
            let mut batch = Batch::new(gpu);
            let out = b3d_ik::fk::gpu::forward(
                &mut batch,
                gm,
                &b3d_ik::fk::gpu::Inputs { qpos: &q, delta: None, offsets: None },
            )
            .map_err(js_err)?;
            batch.submit();
            let xpos = out.xpos.read_f32_async().await.map_err(js_err)?;
            let site_xpos = out.site_xpos.read_f32_async().await.map_err(js_err)?;
            Ok(FkBatch { batch: n, xpos, site_xpos }.into())
        })
    }

    /// Fit a marker file's bytes (`name` picks the reader: `.trc`, `.c3d`, `.csv`, `.json`) as
    /// `b3d-wgpu fit --markerset M --weights W` does, with the optional OpenSim marker set
    /// (`.xml`/`.osim`) and IK task file given as name and bytes (empty name: none); with
    /// `gpu_lm` the per-frame LM runs on the batched GPU solver, else on the f64 CPU reference.
    /// A trial below the observability threshold is refused (the promise rejects, naming the
    /// unobserved segments). `progress(phase, done, total)` names the phase (`compile`, `scale`,
    /// `pose`, `fk`) with its frame counts. Resolves to a [`Fit`].
    #[allow(clippy::too_many_arguments)]
    pub fn fit(
        &self,
        name: String,
        data: Vec<u8>,
        markerset_name: String,
        markerset: Vec<u8>,
        tasks_name: String,
        tasks: Vec<u8>,
        gpu_lm: bool,
        progress: Option<Function>,
    ) -> Promise {
        let inner = self.inner.clone();
        future_to_promise(async move {
            let text = |what: &str, file: &str, bytes: &[u8]| {
                std::str::from_utf8(bytes)
                    .map(str::to_string)
                    .map_err(|e| js_err(format!("{what} {file}: not UTF-8 text ({e})")))
            };
            let ms =
                if markerset_name.is_empty() { None } else { Some(text("marker set", &markerset_name, &markerset)?) };
            let ts = if tasks_name.is_empty() { None } else { Some(text("IK task file", &tasks_name, &tasks)?) };
            let protocol = crate::protocol(
                ms.as_deref().map(|t| (markerset_name.as_str(), t)),
                ts.as_deref().map(|t| (tasks_name.as_str(), t)),
            )
            .map_err(js_err)?;
            let traj = crate::parse_markers(&name, &data).map_err(js_err)?;
            crate::check_observability(&protocol, &traj).map_err(js_err)?;
            let opts = crate::fit_options_for(&protocol);
            let phase = |p: &str, done: usize, total: usize| {
                if let Some(f) = &progress {
                    // A throwing progress callback must not abort the fit.
                    let _ = f.call3(
                        &JsValue::NULL,
                        &JsValue::from_str(p),
                        &JsValue::from(done as u32),
                        &JsValue::from(total as u32),
                    );
                }
            };
            // `fit_trajectory_async` counts the shared-scale frames into its total and reports
            // them at once when the scaling ends; the page shows them as their own phase.
            let n = traj.len();
            let k =
                if opts.shared_scale && opts.placement.is_none() { opts.scale_frames.clamp(1, n.max(1)) } else { 0 };
            let posing = std::cell::Cell::new(false);
            let report = |done: usize, _total: usize| {
                posing.set(true);
                if done >= k && done < k + n {
                    phase("pose", done - k, n);
                } else if done >= k + n {
                    phase("pose", n, n);
                }
            };
            let t0 = js_sys::Date::now();
            let (fit, solver) = match (&inner.gpu, gpu_lm) {
                (Some((gpu, _)), true) => {
                    // The first solve builds the solver's kernels (seconds to a minute on a
                    // software adapter), then scales the subject.
                    let s = GpuFrameSolver::new(gpu);
                    let first = std::cell::Cell::new(true);
                    let pause = || {
                        if first.replace(false) {
                            phase("compile", 0, k);
                        } else if !posing.get() {
                            phase("scale", 0, k);
                        }
                        yield_to_page()
                    };
                    (fit_trajectory_async(&traj, &opts, &Yielding::new(&s, pause), report).await, "gpu")
                }
                (None, true) => return Err(js_err("the GPU LM was asked for, but there is no WebGPU device")),
                _ => {
                    phase("scale", 0, k);
                    (fit_trajectory_async(&traj, &opts, &Yielding::new(&CpuSolver, yield_to_page), report).await, "cpu")
                }
            };
            let fit = fit.map_err(|e| js_err(WebError::from(e)))?;
            let t1 = js_sys::Date::now();
            // The GPU FK check of the fitted frames runs with the GPU LM only: on the CPU path
            // (the default on software adapters) its kernel build would cost more than the fit.
            let gpu_fk = match (&inner.gpu, solver) {
                (Some((gpu, gm)), "gpu") => {
                    phase("fk", 0, fit.frames.len());
                    let own = crate::gpu_model_for(gpu, gm, &opts).map_err(js_err)?;
                    Some(crate::gpu_fk(gpu, own.as_ref().unwrap_or(gm), &fit).await.map_err(js_err)?)
                }
                _ => None,
            };
            let fk_seconds = (js_sys::Date::now() - t1) / 1e3;
            let stem = std::path::Path::new(&name)
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| "fit".into());
            let mut out = crate::output(&traj, &fit, gpu_fk, solver, &stem, &opts).map_err(js_err)?;
            let mut notes = protocol.report.clone();
            notes.append(&mut out.notes);
            out.notes = notes;
            Ok(Fit { out, fit_seconds: (t1 - t0) / 1e3, fk_seconds }.into())
        })
    }
}

/// The LM solver the page uses by default for an adapter (`crate::default_solver`): `cpu` on
/// software adapters, `gpu` otherwise.
#[wasm_bindgen]
pub fn default_solver(adapter: &str, is_fallback: bool) -> String {
    crate::default_solver(adapter, is_fallback).to_string()
}

/// Output of [`B3d::fk`].
#[wasm_bindgen]
pub struct FkBatch {
    batch: usize,
    xpos: Vec<f32>,
    site_xpos: Vec<f32>,
}

#[wasm_bindgen]
impl FkBatch {
    /// Poses.
    #[wasm_bindgen(getter)]
    pub fn batch(&self) -> usize {
        self.batch
    }
    /// Body origins [B × bodies × 3] (m).
    #[wasm_bindgen(getter)]
    pub fn xpos(&self) -> Vec<f32> {
        self.xpos.clone()
    }
    /// Site positions [B × sites × 3] (m).
    #[wasm_bindgen(getter)]
    pub fn site_xpos(&self) -> Vec<f32> {
        self.site_xpos.clone()
    }
}

/// A finished fit ([`FitOutput`]'s arrays as typed arrays).
#[wasm_bindgen]
pub struct Fit {
    out: FitOutput,
    fit_seconds: f64,
    fk_seconds: f64,
}

#[wasm_bindgen]
impl Fit {
    /// Frames.
    #[wasm_bindgen(getter)]
    pub fn frames(&self) -> usize {
        self.out.frames
    }
    /// Frame times (s).
    #[wasm_bindgen(getter)]
    pub fn times(&self) -> Vec<f64> {
        self.out.times.clone()
    }
    /// qpos per frame [frames × nq].
    #[wasm_bindgen(getter)]
    pub fn qpos(&self) -> Vec<f64> {
        self.out.qpos.clone()
    }
    /// Length of a qpos row.
    #[wasm_bindgen(getter)]
    pub fn nq(&self) -> usize {
        self.out.nq
    }
    /// The native `.mot`'s column names.
    #[wasm_bindgen(getter)]
    pub fn columns(&self) -> Vec<String> {
        self.out.columns.clone()
    }
    /// The `.mot` values [frames × columns] (degrees; pelvis_tx/ty/tz in metres).
    #[wasm_bindgen(getter)]
    pub fn values(&self) -> Vec<f64> {
        self.out.values.clone()
    }
    /// Marker names in the order of `observed` and `fitted`.
    #[wasm_bindgen(getter)]
    pub fn marker_names(&self) -> Vec<String> {
        self.out.marker_names.clone()
    }
    /// Observed markers [frames × markers × 3] (m; NaN = missing).
    #[wasm_bindgen(getter)]
    pub fn observed(&self) -> Vec<f64> {
        self.out.observed.clone()
    }
    /// Fitted marker sites [frames × markers × 3] (m).
    #[wasm_bindgen(getter)]
    pub fn fitted(&self) -> Vec<f64> {
        self.out.fitted.clone()
    }
    /// Body names (world first).
    #[wasm_bindgen(getter)]
    pub fn body_names(&self) -> Vec<String> {
        self.out.body_names.clone()
    }
    /// Parent of each body.
    #[wasm_bindgen(getter)]
    pub fn parents(&self) -> Vec<u32> {
        self.out.parents.clone()
    }
    /// Body origins [frames × bodies × 3] (m).
    #[wasm_bindgen(getter)]
    pub fn body_xpos(&self) -> Vec<f64> {
        self.out.body_xpos.clone()
    }
    /// Marker RMS per frame (m).
    #[wasm_bindgen(getter)]
    pub fn rms(&self) -> Vec<f64> {
        self.out.rms.clone()
    }
    /// Flagged frames.
    #[wasm_bindgen(getter)]
    pub fn flags(&self) -> Vec<String> {
        self.out.flags.clone()
    }
    /// Largest |GPU FK − f64 FK| (m); NaN without a GPU.
    #[wasm_bindgen(getter)]
    pub fn fk_max_error(&self) -> f64 {
        self.out.fk_max_error
    }
    /// `cpu` or `gpu`: where the per-frame LM ran.
    #[wasm_bindgen(getter)]
    pub fn solver(&self) -> String {
        self.out.solver.clone()
    }
    /// Seconds spent in the fit itself.
    #[wasm_bindgen(getter)]
    pub fn fit_seconds(&self) -> f64 {
        self.fit_seconds
    }
    /// Seconds of the GPU FK of the fitted frames (its first call includes the kernel's compile).
    #[wasm_bindgen(getter)]
    pub fn fk_seconds(&self) -> f64 {
        self.fk_seconds
    }
    /// One line for the page.
    #[wasm_bindgen(getter)]
    pub fn summary(&self) -> String {
        self.out.summary.clone()
    }
    /// Flags grouped by reason (`"151/151 frames (t=…): reason"`).
    #[wasm_bindgen(getter)]
    pub fn flag_groups(&self) -> Vec<String> {
        self.out.flag_groups.clone()
    }
    /// Markers of the set the file supplies.
    #[wasm_bindgen(getter)]
    pub fn matched(&self) -> usize {
        self.out.matched
    }
    /// File columns matching no marker of the set.
    #[wasm_bindgen(getter)]
    pub fn unknown(&self) -> Vec<String> {
        self.out.unknown.clone()
    }
    /// Markers of the set the file lacks.
    #[wasm_bindgen(getter)]
    pub fn absent(&self) -> Vec<String> {
        self.out.absent.clone()
    }
    /// Ignored duplicate columns, `file → marker`.
    #[wasm_bindgen(getter)]
    pub fn duplicates(&self) -> Vec<String> {
        self.out.duplicates.clone()
    }
    /// The observability warning (docs/fit.md#observability), empty when every segment is seen.
    #[wasm_bindgen(getter)]
    pub fn warning(&self) -> String {
        self.out.observability.as_ref().and_then(|r| r.message()).unwrap_or_default()
    }
    /// Segments with no seen marker.
    #[wasm_bindgen(getter)]
    pub fn unobserved(&self) -> Vec<String> {
        self.out.observability.as_ref().map(|r| r.unobserved.clone()).unwrap_or_default()
    }
    /// The import report and the fit's notes.
    #[wasm_bindgen(getter)]
    pub fn notes(&self) -> Vec<String> {
        self.out.notes.clone()
    }
    /// Right heel strikes (s) from the fitted heel speed.
    #[wasm_bindgen(getter)]
    pub fn strikes_right(&self) -> Vec<f64> {
        self.out.strikes.0.clone()
    }
    /// Left heel strikes (s).
    #[wasm_bindgen(getter)]
    pub fn strikes_left(&self) -> Vec<f64> {
        self.out.strikes.1.clone()
    }
    /// `<stem>.mot`, byte for byte what `b3d-wgpu fit` writes.
    #[wasm_bindgen(getter)]
    pub fn mot(&self) -> String {
        self.out.mot.clone()
    }
    /// `<stem>.json`, as `b3d-wgpu fit` writes it.
    #[wasm_bindgen(getter)]
    pub fn json(&self) -> String {
        self.out.json.clone()
    }
    /// The output stem.
    #[wasm_bindgen(getter)]
    pub fn stem(&self) -> String {
        self.out.stem.clone()
    }
}
