//! Shared helpers of the integration tests.

pub mod mp4;
pub mod tiny_sam3d;
