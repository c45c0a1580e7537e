//! b3d-engine: the GPU layer of b3d-wgpu.
//!
//! A [`Gpu`] opens an adapter (any backend, native or browser); [`Tensor`]s live in pooled
//! device buffers; kernels are WGSL files from `shaders/`, specialised and cached by the
//! [`registry`]; a [`Batch`] records many kernels into one submission. Every kernel in [`ops`]
//! has a plain-Rust reference next to its dispatch code.

#![cfg_attr(not(test), warn(clippy::unwrap_used))]

pub mod autodiff;
pub mod batch;
pub mod contract;
pub mod dump;
pub mod error;
pub mod gpu;
pub mod ops;
pub mod pool;
pub mod registry;
pub mod rng;
pub mod tensor;
#[cfg(not(target_arch = "wasm32"))]
pub mod testing;

pub use batch::Batch;
pub use error::{EngineError, Result};
pub use gpu::{Gpu, GpuFeatures, GpuInfo, GpuOptions, LimitsRequest};
pub use tensor::{DType, Tensor};
pub use wgpu;
