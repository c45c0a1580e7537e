//! Typed errors of the engine.

use thiserror::Error;

/// Everything the engine can refuse or fail at.
#[derive(Debug, Error)]
pub enum EngineError {
    /// No adapter matched the request (or none exists at all).
    #[error("no GPU adapter found{}: {hint}", if .wanted.is_empty() { String::new() } else { format!(" matching '{}'", .wanted) })]
    NoAdapter {
        /// The name filter that was asked for (empty when none).
        wanted: String,
        /// What the user can do about it.
        hint: String,
    },
    /// `request_device` failed with both the adapter's and the default limits.
    #[error("could not create a device on adapter '{adapter}': {source}")]
    RequestDevice {
        /// Adapter name.
        adapter: String,
        /// The wgpu error.
        #[source]
        source: wgpu::RequestDeviceError,
    },
    /// Two shapes that had to agree do not.
    #[error("shape mismatch in {op}: {detail}")]
    Shape {
        /// Operation that checked the shapes.
        op: &'static str,
        /// Which shapes and what was expected.
        detail: String,
    },
    /// A tensor does not fit in one storage binding (or one buffer) of this device.
    #[error("tensor '{what}' needs {bytes} bytes but the device allows at most {limit} bytes per {kind}")]
    TooLarge {
        /// Which tensor or operand.
        what: String,
        /// Its size in bytes.
        bytes: u64,
        /// The device limit in bytes.
        limit: u64,
        /// "storage binding" or "buffer".
        kind: &'static str,
    },
    /// The kernel needs a device feature the adapter does not have.
    #[error("kernel '{kernel}' needs the device feature {feature}, which adapter '{adapter}' lacks")]
    MissingFeature {
        /// Kernel name.
        kernel: &'static str,
        /// Feature name.
        feature: &'static str,
        /// Adapter name.
        adapter: String,
    },
    /// A tensor has a dtype the operation cannot take.
    #[error("{op}: tensor '{what}' has dtype {got:?}, expected {expected}")]
    DType {
        /// Operation.
        op: &'static str,
        /// Which operand.
        what: &'static str,
        /// Its dtype.
        got: crate::DType,
        /// What the operation takes.
        expected: &'static str,
    },
    /// Host data given to upload does not match the shape.
    #[error("upload of '{what}': shape {shape:?} holds {expected} elements but {got} were given")]
    DataLength {
        /// Which tensor.
        what: String,
        /// Its shape.
        shape: Vec<usize>,
        /// Elements the shape holds.
        expected: usize,
        /// Elements given.
        got: usize,
    },
    /// `B3D_DUMP_WGSL` asked for kernel texts that could not be written.
    #[error("B3D_DUMP_WGSL: could not write {path}: {source}")]
    DumpWgsl {
        /// The dump file.
        path: String,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// A WGSL kernel failed to compile or a pipeline failed validation.
    #[error("kernel '{kernel}' failed to build: {message}")]
    Kernel {
        /// Kernel name.
        kernel: String,
        /// The compiler's or validator's message.
        message: String,
    },
    /// A kernel declares more bindings of a kind than the device allows per shader stage.
    #[error("kernel '{kernel}' needs {needs} bindings but the device allows {limit} ({what})")]
    KernelLimit {
        /// Kernel and entry point.
        kernel: String,
        /// Bindings the kernel declares.
        needs: u32,
        /// The device limit.
        limit: u32,
        /// Which limit (the `wgpu::Limits` field name).
        what: &'static str,
    },
    /// The preprocessor found an unbalanced `#if`/`#endif` or a missing `{{NAME}}` value.
    #[error("kernel '{kernel}': preprocessing failed: {message}")]
    Preprocess {
        /// Kernel name.
        kernel: String,
        /// What went wrong.
        message: String,
    },
    /// Writing the persistent pipeline cache failed (reported as a warning: the run goes on).
    #[error("writing the pipeline cache {path}: {source}")]
    PipelineCacheFile {
        /// The file.
        path: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// Mapping a buffer for readback failed, or the device was lost while waiting.
    #[error("readback failed: {0}")]
    Readback(String),
    /// A parameter is out of the range the operation takes.
    #[error("{op}: {detail}")]
    Invalid {
        /// Operation.
        op: &'static str,
        /// What is wrong.
        detail: String,
    },
}

/// Result with [`EngineError`].
pub type Result<T, E = EngineError> = std::result::Result<T, E>;
