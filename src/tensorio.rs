//! Reading and writing named tensors in safetensors files for the command line's debugging
//! commands (`fk`, `backbone`, …): f32/f64/f16/bf16 in, f32 out, written atomically.

use std::path::{Path, PathBuf};

use safetensors::{Dtype, SafeTensors};

/// Errors of tensor file I/O, each naming the file and, where it applies, the tensor.
#[derive(Debug, thiserror::Error)]
pub enum TensorIoError {
    /// The file could not be read or written.
    #[error("{file}: {source}")]
    Io {
        /// The file.
        file: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The bytes are not a complete safetensors file.
    #[error("{file}: not a valid safetensors file (truncated or corrupt): {msg}")]
    Format {
        /// The file.
        file: PathBuf,
        /// What the parser said.
        msg: String,
    },
    /// A tensor the command needs is absent.
    #[error("{file}: no tensor named `{name}` (found: {found})")]
    Missing {
        /// The file.
        file: PathBuf,
        /// The tensor looked for.
        name: String,
        /// The tensors the file has.
        found: String,
    },
    /// A tensor has the wrong dtype or shape.
    #[error("{file}: tensor `{name}`: expected {expected}, found {found}")]
    Mismatch {
        /// The file.
        file: PathBuf,
        /// The tensor.
        name: String,
        /// What was expected.
        expected: String,
        /// What was found.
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
    path: PathBuf,
    bytes: Vec<u8>,
}

impl TensorFile {
    /// Read `path` and check that it parses as safetensors.
    pub fn open(path: &Path) -> Result<Self, TensorIoError> {
        let bytes = std::fs::read(path).map_err(|source| TensorIoError::Io { file: path.to_path_buf(), source })?;
        SafeTensors::deserialize(&bytes)
            .map_err(|e| TensorIoError::Format { file: path.to_path_buf(), msg: e.to_string() })?;
        Ok(Self { path: path.to_path_buf(), bytes })
    }

    fn parsed(&self) -> SafeTensors<'_> {
        // Parsed successfully in `open`; the bytes are immutable since.
        SafeTensors::deserialize(&self.bytes).unwrap_or_else(|_| unreachable!("checked in TensorFile::open"))
    }

    /// Names of the tensors in the file, sorted.
    pub fn names(&self) -> Vec<String> {
        let mut n: Vec<String> = self.parsed().names().into_iter().map(|s| s.to_string()).collect();
        n.sort();
        n
    }

    /// The tensor `name` as f64, whatever float dtype it is stored in.
    pub fn get(&self, name: &str) -> Result<Loaded, TensorIoError> {
        let st = self.parsed();
        let view = st.tensor(name).map_err(|_| TensorIoError::Missing {
            file: self.path.clone(),
            name: name.into(),
            found: self.names().join(", "),
        })?;
        let raw = view.data();
        let data: Vec<f64> = match view.dtype() {
            Dtype::F64 => raw.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().unwrap_or([0; 8]))).collect(),
            Dtype::F32 => {
                raw.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap_or([0; 4])) as f64).collect()
            }
            Dtype::F16 => raw.chunks_exact(2).map(|c| half::f16::from_le_bytes([c[0], c[1]]).to_f64()).collect(),
            Dtype::BF16 => raw.chunks_exact(2).map(|c| half::bf16::from_le_bytes([c[0], c[1]]).to_f64()).collect(),
            other => {
                return Err(TensorIoError::Mismatch {
                    file: self.path.clone(),
                    name: name.into(),
                    expected: "a float dtype (f64, f32, f16 or bf16)".into(),
                    found: format!("{other:?}"),
                })
            }
        };
        Ok(Loaded { shape: view.shape().to_vec(), data })
    }

    /// The tensor `name`, required to be 2-D with `cols` columns (any number of rows).
    pub fn get_matrix(&self, name: &str, cols: usize) -> Result<Loaded, TensorIoError> {
        let t = self.get(name)?;
        let ok = match t.shape.as_slice() {
            [_, c] => *c == cols,
            [c] => *c == cols,
            _ => false,
        };
        if !ok {
            return Err(TensorIoError::Mismatch {
                file: self.path.clone(),
                name: name.into(),
                expected: format!("shape [N, {cols}]"),
                found: format!("{:?}", t.shape),
            });
        }
        let shape = if t.shape.len() == 1 { vec![1, cols] } else { t.shape };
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

/// Write `tensors` as f32 safetensors to `path` atomically (temp file + rename).
pub fn write_f32(path: &Path, tensors: &[OutTensor]) -> Result<(), TensorIoError> {
    write_f32_with_metadata(path, tensors, None)
}

/// [`write_f32`] with string metadata in the file header (e.g. body and site names).
pub fn write_f32_with_metadata(
    path: &Path,
    tensors: &[OutTensor],
    metadata: Option<std::collections::HashMap<String, String>>,
) -> Result<(), TensorIoError> {
    let bytes: Vec<Vec<u8>> = tensors.iter().map(|t| bytemuck_f32(&t.data)).collect();
    let mut views = Vec::with_capacity(tensors.len());
    for (t, b) in tensors.iter().zip(&bytes) {
        let v = safetensors::tensor::TensorView::new(Dtype::F32, t.shape.clone(), b).map_err(|e| {
            TensorIoError::Mismatch {
                file: path.to_path_buf(),
                name: t.name.clone(),
                expected: format!("{} values for shape {:?}", t.shape.iter().product::<usize>(), t.shape),
                found: format!("{} values ({e})", t.data.len()),
            }
        })?;
        views.push((t.name.clone(), v));
    }
    let out = safetensors::serialize(views, metadata)
        .map_err(|e| TensorIoError::Format { file: path.to_path_buf(), msg: e.to_string() })?;
    crate::metrics::write_atomic(path, &out)
        .map_err(|e| TensorIoError::Io { file: path.to_path_buf(), source: std::io::Error::other(e.to_string()) })
}

fn bytemuck_f32(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_errors() {
        let dir = std::env::temp_dir().join(format!("b3d-tensorio-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("t.safetensors");
        write_f32(&p, &[OutTensor { name: "qpos".into(), shape: vec![2, 3], data: vec![1., 2., 3., 4., 5., 6.] }])
            .unwrap();
        let f = TensorFile::open(&p).unwrap();
        let t = f.get_matrix("qpos", 3).unwrap();
        assert_eq!(t.shape, vec![2, 3]);
        assert_eq!(t.data[5], 6.0);
        let e = f.get_matrix("qpos", 4).unwrap_err().to_string();
        assert!(e.contains("qpos") && e.contains("[N, 4]"), "{e}");
        let e = f.get("nope").unwrap_err().to_string();
        assert!(e.contains("nope") && e.contains("qpos"), "{e}");
        let bad = write_f32(&p, &[OutTensor { name: "x".into(), shape: vec![4], data: vec![1.0] }]);
        assert!(bad.is_err());
        let bytes = std::fs::read(&p).unwrap();
        std::fs::write(dir.join("cut.safetensors"), &bytes[..bytes.len() - 3]).unwrap();
        let e = TensorFile::open(&dir.join("cut.safetensors")).err().unwrap().to_string();
        assert!(e.contains("cut.safetensors") && e.contains("truncated"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
