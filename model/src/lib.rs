//! b3d-model: weights, the DINOv3 backbone, the SAM-3D-Body decoder and heads, the MHR body rig
//! and the biomechanical head, built on `b3d-engine` kernels.
//!
//! Filled by the DINOv3, SAM-3D-Body and MHR issues; the engine's ops are its building blocks.

#![cfg_attr(not(test), warn(clippy::unwrap_used))]

pub use b3d_engine as engine;
pub mod dinov3;
pub mod mhr;
pub mod sam3d;
