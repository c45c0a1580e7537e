//! Shared helpers of the integration tests.

pub mod tiny_sam3d;
