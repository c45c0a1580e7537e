//! Reading and writing named tensors in safetensors files for the command line's debugging
//! commands (`fk`, `backbone`, …) through the model crate's weights reader and writer: any float
//! dtype in (as f64), f32 out, written atomically.

use std::collections::HashMap;
use std::path::Path;

use b3d_model::weights::{Shape, WeightsError, WeightsFile, WeightsWriter};

/// Errors of tensor file I/O, each naming the file and, where it applies, the tensor.
#[derive(Debug, thiserror::Error)]
pub enum TensorIoError {
    /// The file could not be read or written, or a tensor has the wrong dtype or shape.
    #[error(transparent)]
    Weights(#[from] WeightsError),
    /// An output tensor holds a NaN or infinite value.
    #[error("output tensor `{name}`: element {index} is {value} (not finite)")]
    NotFinite {
        /// The output tensor.
        name: String,
        /// Flat index of its first bad element.
        index: usize,
        /// The value.
        value: f32,
    },
    /// A tensor the command needs is absent; lists what the file has.
    #[error("{file}: no tensor named `{name}` (found: {found})")]
    Missing {
        /// The file.
        file: String,
        /// The tensor looked for.
        name: String,
        /// The tensors the file has.
        found: String,
    },
}

/// A tensor read from a file: its shape and its values widened to f64.
#[derive(Debug, Clone, PartialEq)]
pub struct Loaded {
    /// Dimensions, outermost first.
    pub shape: Vec<usize>,
    /// Row-major values.
    pub data: Vec<f64>,
}

/// The tensors of one safetensors file, parsed once.
pub struct TensorFile {
    file: WeightsFile<'static>,
}

impl TensorFile {
    /// Open `path` and check that it parses as safetensors.
    pub fn open(path: &Path) -> Result<Self, TensorIoError> {
        Ok(Self { file: WeightsFile::open(path)? })
    }

    /// Names of the tensors in the file, sorted.
    pub fn names(&self) -> Vec<String> {
        self.file.names().to_vec()
    }

    /// The tensor `name` as f64, whatever float dtype it is stored in.
    pub fn get(&self, name: &str) -> Result<Loaded, TensorIoError> {
        if !self.file.contains(name) {
            return Err(TensorIoError::Missing {
                file: self.file.file().into(),
                name: name.into(),
                found: self.file.names().join(", "),
            });
        }
        let (shape, data) = self.file.read::<f64>(name, Shape::any())?;
        Ok(Loaded { shape, data })
    }

    /// The tensor `name`, required to be 2-D with `cols` columns (any number of rows); a 1-D
    /// `[cols]` tensor is read as one row.
    pub fn get_matrix(&self, name: &str, cols: usize) -> Result<Loaded, TensorIoError> {
        let t = self.get(name)?;
        let shape = match t.shape.as_slice() {
            [rows, c] if *c == cols => vec![*rows, cols],
            [c] if *c == cols => vec![1, cols],
            _ => {
                return Err(WeightsError::Shape {
                    file: self.file.file().into(),
                    tensor: name.into(),
                    found: t.shape,
                    expected: format!("[N, {cols}] (or [{cols}] for one row)"),
                }
                .into())
            }
        };
        Ok(Loaded { shape, data: t.data })
    }
}

/// One f32 tensor to write: name, shape, values.
pub struct OutTensor {
    /// Tensor name.
    pub name: String,
    /// Dimensions, outermost first.
    pub shape: Vec<usize>,
    /// Row-major values; their count must equal the product of `shape`.
    pub data: Vec<f32>,
}

impl OutTensor {
    /// A tensor from f64 values, narrowed to f32.
    pub fn from_f64(name: &str, shape: Vec<usize>, data: &[f64]) -> Self {
        Self { name: name.into(), shape, data: data.iter().map(|&v| v as f32).collect() }
    }
}

/// Refuses outputs with a NaN or infinite value, naming the tensor and the first bad element:
/// a forward pass that produced garbage must not be written with exit status 0.
pub fn check_outputs_finite(tensors: &[OutTensor]) -> Result<(), TensorIoError> {
    for t in tensors {
        if let Some(index) = t.data.iter().position(|v| !v.is_finite()) {
            return Err(TensorIoError::NotFinite { name: t.name.clone(), index, value: t.data[index] });
        }
    }
    Ok(())
}

/// Write `tensors` as f32 safetensors to `path` atomically (temp file + rename).
pub fn write_f32(path: &Path, tensors: &[OutTensor]) -> Result<(), TensorIoError> {
    write_f32_with_metadata(path, tensors, None)
}

/// [`write_f32`] with string metadata in the file header (e.g. body and site names).
pub fn write_f32_with_metadata(
    path: &Path,
    tensors: &[OutTensor],
    metadata: Option<HashMap<String, String>>,
) -> Result<(), TensorIoError> {
    let mut w = WeightsWriter::new();
    for t in tensors {
        w.f32(&t.name, &t.shape, &t.data)?;
    }
    for (k, v) in metadata.into_iter().flatten() {
        w.metadata(k, v);
    }
    Ok(w.write(path)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_errors() {
        let dir = std::env::temp_dir().join(format!("b3d-tensorio-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("t.safetensors");
        let meta = HashMap::from([("body".to_string(), "b3d99".to_string())]);
        let t = OutTensor { name: "qpos".into(), shape: vec![2, 3], data: vec![1., 2., 3., 4., 5., 6.] };
        write_f32_with_metadata(&p, &[t], Some(meta)).unwrap();
        let f = TensorFile::open(&p).unwrap();
        let t = f.get_matrix("qpos", 3).unwrap();
        assert_eq!(t.shape, vec![2, 3]);
        assert_eq!(t.data[5], 6.0);
        assert_eq!(f.file.metadata().and_then(|m| m.get("body")).map(String::as_str), Some("b3d99"));
        let e = f.get_matrix("qpos", 4).unwrap_err().to_string();
        assert!(e.contains("qpos") && e.contains("[N, 4]") && e.contains("t.safetensors"), "{e}");
        let e = f.get("nope").unwrap_err().to_string();
        assert!(e.contains("nope") && e.contains("qpos"), "{e}");
        let bad = write_f32(&p, &[OutTensor { name: "x".into(), shape: vec![4], data: vec![1.0] }]);
        assert!(bad.unwrap_err().to_string().contains("`x`"));
        let bytes = std::fs::read(&p).unwrap();
        std::fs::write(dir.join("cut.safetensors"), &bytes[..bytes.len() - 3]).unwrap();
        let e = TensorFile::open(&dir.join("cut.safetensors")).err().unwrap().to_string();
        assert!(e.contains("cut.safetensors") && e.contains("truncated"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn non_finite_outputs_are_named() {
        let ok = OutTensor { name: "a".into(), shape: vec![2], data: vec![1.0, 2.0] };
        let bad = OutTensor { name: "tokens".into(), shape: vec![3], data: vec![1.0, 2.0, f32::NAN] };
        assert!(check_outputs_finite(&[ok]).is_ok());
        let e = check_outputs_finite(&[bad]).unwrap_err().to_string();
        assert_eq!(e, "output tensor `tokens`: element 2 is NaN (not finite)");
    }
}
