//! Safetensors weights for every model of the crate: one reader ([`WeightsFile`]), one writer
//! ([`WeightsWriter`]) and one error type ([`WeightsError`]) that names the file, the tensor and
//! what was expected.
//!
//! The reader parses the header once, checks shapes against patterns such as `"[N, 3]"`
//! ([`Shape`]), converts any float dtype (F32, F64, F16, BF16) or integer dtype to the element
//! type the caller asks for ([`Element`]) and can put a prefix before every name. On native
//! targets [`WeightsFile::open`] maps the file into memory instead of copying it, so a
//! multi-gigabyte checkpoint costs only the pages that are read; on wasm the caller hands over the
//! bytes. The writer stores string metadata in the header (`__metadata__`) and writes files
//! atomically, for checkpoints that must never be left half-written.
//!
//! ```
//! # fn main() -> Result<(), b3d_model::weights::WeightsError> {
//! use b3d_model::weights::{WeightsFile, WeightsWriter};
//! let mut w = WeightsWriter::new();
//! w.f32("points", &[2, 3], &[0.0, 1.0, 2.0, 3.0, 4.0, 5.0])?.metadata("step", "7");
//! let file = WeightsFile::from_vec(w.to_bytes()?, "in-memory")?;
//! let (shape, values) = file.read::<f64>("points", "[N, 3]")?;
//! assert_eq!((shape, values[5]), (vec![2, 3], 5.0));
//! # Ok(()) }
//! ```

mod error;
mod reader;
mod shape;
mod writer;

pub use error::WeightsError;
pub use reader::{Element, Shaped, TensorRef, WeightsFile};
pub use shape::{Dim, Shape};
pub use writer::WeightsWriter;
