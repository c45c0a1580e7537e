//! b3d-wgpu: one photo of a person to clinical biomechanics, on any GPU.
//!
//! The pipeline (image → DINOv3 → SAM-3D-Body decoder → MHR rig → marker map → biomechanical
//! head → FK/IK) is assembled from three crates: [`engine`] (GPU context, tensors, WGSL
//! kernels), [`model`] (networks, body rig, head, marker map) and [`ik`] (body model,
//! kinematics, Levenberg–Marquardt, marker files and the trajectory fit). This crate is the
//! façade over them: the pipeline API (`pipeline`), the validation [`metrics`], the fit's
//! waveform plot ([`fit_plot`]), the overlay ([`overlay`]) and the `b3d-wgpu` CLI.

#![cfg_attr(not(test), warn(clippy::unwrap_used))]

pub use b3d_engine as engine;
pub use b3d_ik as ik;
#[cfg(feature = "model")]
pub use b3d_model as model;

/// Marker files (`.trc`/`.c3d`/`.csv`/`.json`) and the trajectory fit live in `b3d-ik`, the
/// marker-fitting library the browser build shares; re-exported here under their former paths
/// (`b3d_wgpu::markers`, `b3d_wgpu::fit`) for existing users.
pub use b3d_ik::{fit, markers};

pub mod charts;
pub mod cohort;
pub mod fit_plot;
pub mod image_input;
pub mod metrics;
pub mod overlay;
// Tensor files go through the model crate's weights reader, so they come with `model`.
#[cfg(feature = "model")]
pub mod tensorio;
// The image pipeline needs the networks; the browser build (web/, fits only) has no `model`.
#[cfg(feature = "model")]
pub mod body;
// Photos → training shards (docs/train_data.md).
#[cfg(feature = "model")]
pub mod cache;
// Photo → B3D-99: SAM-3D-Body, the marker map, the biomechanical head and the IK.
#[cfg(feature = "model")]
pub mod pipeline;
// MP4/H.264 frames for infer (the decoder comes with the image pipeline's feature).
#[cfg(feature = "model")]
pub mod video;

/// Open a GPU for the pipeline, honouring `B3D_ADAPTER`, `B3D_LIMITS` and `WGPU_BACKEND`.
#[cfg(not(target_arch = "wasm32"))]
pub fn open_gpu(adapter: Option<String>) -> engine::Result<engine::Gpu> {
    let opts = engine::GpuOptions { adapter, ..Default::default() }.with_env();
    engine::Gpu::new(opts)
}
