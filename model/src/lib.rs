//! b3d-model: safetensors weights, the DINOv3 backbone, the SAM-3D-Body decoder and heads and the
//! MHR body rig, built on `b3d-engine` kernels.
//!
//! The biomechanical head (`biomech_head`: pose token and MHR pose → B3D-99 coordinates, scales
//! and marker offsets) lives here too, on top of `b3d-ik`.

#![cfg_attr(not(test), warn(clippy::unwrap_used))]

pub use b3d_engine as engine;
pub mod biomech_head;
pub mod dinov3;
pub mod em;
pub mod marker_map;
pub mod mhr;
pub mod sam3d;
pub mod shards;
pub mod train;
pub mod weights;
