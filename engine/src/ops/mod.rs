//! The kernels: one module per op family, each with its dispatch, CPU reference and tests.

pub mod elementwise;

pub use elementwise::{add, gelu, mul, relu, scale, silu, swiglu, Binary, Unary};

/// Shared WGSL activation functions (erf, GELU, SiLU, ReLU).
pub(crate) const ACTIVATIONS: &str = include_str!("../../../shaders/activations.wgsl");

/// View a Pod parameter struct as bytes.
pub(crate) fn bytes_of<T: bytemuck::Pod>(p: &T) -> &[u8] {
    bytemuck::bytes_of(p)
}
