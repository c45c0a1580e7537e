//! `fit --solver auto`: which LM solver is faster for a trial of so many frames on this adapter.
//!
//! Measured (benches/RESULTS.md, "Which solver `fit` picks"): on a software adapter (llvmpipe,
//! lavapipe; wgpu's `DeviceType::Cpu`) the "GPU" is the same CPU cores running the f32 kernel,
//! and the f64 CPU fit was faster at every trial length measured (16 and 40 frames of
//! `data/walk.trc`: 3–4× per frame, still 2.9× at 40 frames after the LM kernel's 2× speed-up,
//! since the GPU fit's f64 polish alone costs more per frame than the CPU fit), so such
//! adapters always get the CPU solver. On a hardware
//! adapter the batched solver's cost is a few dependent batched solves (key frames, four waves,
//! the repair: ik/src/fit/waves.rs) almost independent of the frame count, plus the first
//! compile, while the CPU fit grows with every frame; below [`GPU_MIN_FRAMES`] the CPU fit
//! finishes before the GPU one has paid its fixed cost. That threshold is not yet measured on
//! a hardware GPU (no device was lent when it was written); `benches/gpu.sh` prints the numbers
//! that set it.

use b3d_engine::wgpu::DeviceType;
use b3d_engine::GpuInfo;

/// Shortest trial for which a hardware GPU is chosen (an estimate until measured, see above).
pub const GPU_MIN_FRAMES: usize = 64;

/// The solver `fit` runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Solver {
    /// The f64 CPU reference, frame after frame.
    Cpu,
    /// The batched f32 GPU solver.
    Gpu,
}

/// The pick and the reason `fit` prints.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Choice {
    /// The solver picked.
    pub solver: Solver,
    /// Why, in a sentence.
    pub why: String,
}

/// Name fragments of software adapters (SwiftShader, llvmpipe/lavapipe, softpipe, WARP, …), for
/// adapters that report no device type (browsers).
const SOFTWARE_NAMES: [&str; 8] =
    ["swiftshader", "llvmpipe", "lavapipe", "softpipe", "software", "warp", "basic render", "cpu"];

/// Whether an adapter runs on the CPU: its device type says so, or (type unknown, as in most
/// browsers) its name is a known software rasteriser's, or the browser flags it as a fallback.
pub fn software(name: &str, device_type: Option<DeviceType>, fallback: bool) -> bool {
    let lower = name.to_ascii_lowercase();
    fallback || device_type == Some(DeviceType::Cpu) || SOFTWARE_NAMES.iter().any(|k| lower.contains(k))
}

/// The faster solver for `frames` frames on `adapter` (`None`: no adapter could be opened).
pub fn choose(frames: usize, adapter: Option<&GpuInfo>) -> Choice {
    let cpu = |why: String| Choice { solver: Solver::Cpu, why };
    let Some(info) = adapter else {
        return cpu("no GPU adapter could be opened".into());
    };
    if software(&info.name, Some(info.device_type), false) {
        return cpu(format!(
            "{} is a software adapter ({:?}): the f64 CPU fit is about 3x faster per frame there",
            info.name, info.device_type
        ));
    }
    match info.device_type {
        DeviceType::Cpu | DeviceType::Other => cpu(format!(
            "{} is a software adapter ({:?}): the f64 CPU fit is about 3x faster per frame there",
            info.name, info.device_type
        )),
        DeviceType::DiscreteGpu | DeviceType::IntegratedGpu | DeviceType::VirtualGpu if frames < GPU_MIN_FRAMES => {
            cpu(format!("{frames} frames < {GPU_MIN_FRAMES}: too short to pay for the GPU solver's fixed cost"))
        }
        DeviceType::DiscreteGpu | DeviceType::IntegratedGpu | DeviceType::VirtualGpu => Choice {
            solver: Solver::Gpu,
            why: format!("{frames} frames >= {GPU_MIN_FRAMES} on {} ({:?})", info.name, info.device_type),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn info(t: DeviceType) -> GpuInfo {
        GpuInfo {
            name: "test adapter".into(),
            backend: b3d_engine::wgpu::Backend::Vulkan,
            driver: String::new(),
            driver_info: String::new(),
            device_type: t,
            default_limits: false,
        }
    }

    #[test]
    fn software_adapters_and_no_adapter_get_the_cpu_hardware_gets_the_gpu_for_long_trials() {
        assert_eq!(choose(10_000, None).solver, Solver::Cpu);
        assert_eq!(choose(10_000, Some(&info(DeviceType::Cpu))).solver, Solver::Cpu);
        for t in [DeviceType::DiscreteGpu, DeviceType::IntegratedGpu] {
            assert_eq!(choose(GPU_MIN_FRAMES - 1, Some(&info(t))).solver, Solver::Cpu);
            let c = choose(GPU_MIN_FRAMES, Some(&info(t)));
            assert_eq!(c.solver, Solver::Gpu);
            assert!(c.why.contains("test adapter"), "{}", c.why);
        }
        assert!(choose(5, Some(&info(DeviceType::Cpu))).why.contains("software"));
    }
}
