//! The kernels: one module per op family, each with its dispatch, CPU reference and tests.

pub mod adam;
pub mod attention;
pub mod conv;
pub mod elementwise;
pub mod grid_sample;
pub mod layout;
pub mod linear_grad;
pub mod matmul;
pub mod norm;
pub mod peak;
pub mod rope;

pub use attention::attention;
pub use conv::patch_embed;
pub use elementwise::{add, gelu, mul, relu, scale, silu, swiglu, Binary, Unary};
pub use grid_sample::grid_sample;
pub use layout::{concat, gather_rows, permute, slice, transpose};
pub use matmul::{linear, matmul, matmul_with, Act, Epilogue, Layout, Tile};
pub use norm::{layer_norm, softmax};
pub use rope::{rope, rope_tables, HeadView};

/// The contracts of every engine kernel, for the contract test (`tests/contracts.rs`).
pub fn contracts() -> Vec<crate::contract::Contract> {
    let mut all = vec![
        attention::contract(),
        conv::contract(),
        elementwise::contract(),
        grid_sample::contract(),
        layout::contract(),
        linear_grad::contract(),
        matmul::contract(),
        norm::contract(),
        peak::contract(),
        rope::contract(),
    ];
    all.extend(adam::contracts());
    all
}

/// Shared WGSL activation functions (erf, GELU, SiLU, ReLU).
pub(crate) const ACTIVATIONS: &str = include_str!("../../../shaders/activations.wgsl");

/// A size or offset as the `u32` kernels index with, or an error naming it.
pub(crate) fn index_u32(op: &'static str, what: &str, v: usize) -> crate::Result<u32> {
    u32::try_from(v)
        .map_err(|_| crate::EngineError::Invalid { op, detail: format!("{what} = {v} exceeds the 32-bit index range") })
}

/// View a Pod parameter struct as bytes.
pub(crate) fn bytes_of<T: bytemuck::Pod>(p: &T) -> &[u8] {
    bytemuck::bytes_of(p)
}
