//! b3d-wgpu: one photo of a person to clinical biomechanics, on any GPU.
//!
//! The pipeline (image → DINOv3 → SAM-3D-Body decoder → MHR rig → biomechanical head → FK/IK)
//! is assembled from three crates: [`engine`] (GPU context, tensors, WGSL kernels), [`model`]
//! (networks and body rig) and [`ik`] (body model, kinematics, Levenberg–Marquardt).

#![cfg_attr(not(test), warn(clippy::unwrap_used))]

pub use b3d_engine as engine;
pub use b3d_ik as ik;
#[cfg(feature = "model")]
pub use b3d_model as model;

pub mod fit;
pub mod markers;
pub mod metrics;
// Tensor files go through the model crate's weights reader, so they come with `model`.
#[cfg(feature = "model")]
pub mod tensorio;
// The image pipeline needs the networks; the browser build (web/, fits only) has no `model`.
#[cfg(feature = "model")]
pub mod body;

/// Open a GPU for the pipeline, honouring `B3D_ADAPTER`, `B3D_LIMITS` and `WGPU_BACKEND`.
#[cfg(not(target_arch = "wasm32"))]
pub fn open_gpu(adapter: Option<String>) -> engine::Result<engine::Gpu> {
    let opts = engine::GpuOptions { adapter, ..Default::default() }.with_env();
    engine::Gpu::new(opts)
}
