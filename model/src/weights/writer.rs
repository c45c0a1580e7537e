//! The safetensors writer: f32, f16 and integer tensors plus string metadata, serialised in
//! memory or written atomically (a temporary file in the target's directory, then a rename), so
//! a reader never sees a half-written checkpoint.

use std::collections::HashMap;

use safetensors::tensor::TensorView;
use safetensors::Dtype;

use super::error::WeightsError;

/// Where errors point before the tensors are written to a path.
const IN_MEMORY: &str = "(in memory)";

/// Tensors and metadata collected for one safetensors file.
#[derive(Clone, Debug, Default)]
pub struct WeightsWriter {
    tensors: Vec<(String, Dtype, Vec<usize>, Vec<u8>)>,
    metadata: HashMap<String, String>,
}

impl WeightsWriter {
    /// No tensors, no metadata.
    pub fn new() -> WeightsWriter {
        WeightsWriter::default()
    }

    /// Sets the header metadata entry `key` (written under `__metadata__`).
    pub fn metadata(&mut self, key: impl Into<String>, value: impl Into<String>) -> &mut Self {
        self.metadata.insert(key.into(), value.into());
        self
    }

    /// Number of tensors added.
    pub fn len(&self) -> usize {
        self.tensors.len()
    }

    /// Whether no tensor was added.
    pub fn is_empty(&self) -> bool {
        self.tensors.is_empty()
    }

    /// Adds raw little-endian `bytes` of `dtype`; refuses a repeated name or a byte count that is
    /// not the shape's.
    pub fn raw(
        &mut self,
        name: &str,
        dtype: Dtype,
        shape: &[usize],
        bytes: Vec<u8>,
    ) -> Result<&mut Self, WeightsError> {
        let fail = |reason: String| WeightsError::WriteTensor { file: IN_MEMORY.into(), tensor: name.into(), reason };
        if self.tensors.iter().any(|t| t.0 == name) {
            return Err(fail("the name is used twice".into()));
        }
        let elements = shape.iter().try_fold(1usize, |a, &d| a.checked_mul(d));
        let want = elements.and_then(|n| n.checked_mul(dtype.bitsize())).map(|bits| bits.div_ceil(8));
        if want != Some(bytes.len()) {
            return Err(fail(format!(
                "{} bytes of {dtype:?} given for shape {shape:?} ({} values)",
                bytes.len(),
                elements.map_or_else(|| "too many".to_string(), |n| n.to_string())
            )));
        }
        self.tensors.push((name.into(), dtype, shape.to_vec(), bytes));
        Ok(self)
    }

    /// Adds an F32 tensor.
    pub fn f32(&mut self, name: &str, shape: &[usize], values: &[f32]) -> Result<&mut Self, WeightsError> {
        self.raw(name, Dtype::F32, shape, values.iter().flat_map(|v| v.to_le_bytes()).collect())
    }

    /// Adds an F16 tensor, rounding each value to the nearest half.
    pub fn f16(&mut self, name: &str, shape: &[usize], values: &[f32]) -> Result<&mut Self, WeightsError> {
        self.raw(name, Dtype::F16, shape, values.iter().flat_map(|v| half::f16::from_f32(*v).to_le_bytes()).collect())
    }

    /// Adds an I32 tensor.
    pub fn i32(&mut self, name: &str, shape: &[usize], values: &[i32]) -> Result<&mut Self, WeightsError> {
        self.raw(name, Dtype::I32, shape, values.iter().flat_map(|v| v.to_le_bytes()).collect())
    }

    /// Adds an I64 tensor.
    pub fn i64(&mut self, name: &str, shape: &[usize], values: &[i64]) -> Result<&mut Self, WeightsError> {
        self.raw(name, Dtype::I64, shape, values.iter().flat_map(|v| v.to_le_bytes()).collect())
    }

    fn serialize(&self, file: &str) -> Result<Vec<u8>, WeightsError> {
        let views =
            self.tensors
                .iter()
                .map(|(n, d, s, b)| {
                    TensorView::new(*d, s.clone(), b).map(|v| (n.as_str(), v)).map_err(|err| {
                        WeightsError::WriteTensor { file: file.into(), tensor: n.clone(), reason: err.to_string() }
                    })
                })
                .collect::<Result<Vec<_>, _>>()?;
        let metadata = (!self.metadata.is_empty()).then(|| self.metadata.clone());
        safetensors::serialize(views, metadata).map_err(|err| WeightsError::Serialize { file: file.into(), err })
    }

    /// The file's bytes.
    pub fn to_bytes(&self) -> Result<Vec<u8>, WeightsError> {
        self.serialize(IN_MEMORY)
    }

    /// Writes the file to `path` atomically: into a temporary file in the same directory, synced,
    /// then renamed over `path` (not available on wasm32; use [`Self::to_bytes`]).
    #[cfg(not(target_arch = "wasm32"))]
    pub fn write(&self, path: impl AsRef<std::path::Path>) -> Result<(), WeightsError> {
        let path = path.as_ref();
        let file = path.display().to_string();
        let bytes = self.serialize(&file)?;
        b3d_ik::io::write_atomic(path, &bytes).map_err(|e| WeightsError::WriteIo { file, err: e.source })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::weights::WeightsFile;

    #[test]
    fn refuses_wrong_sizes_and_repeated_names() {
        let mut w = WeightsWriter::new();
        let e = w.f32("x", &[4], &[1.0]).unwrap_err().to_string();
        assert!(e.contains("`x`") && e.contains("4 bytes of F32") && e.contains("shape [4] (4 values)"), "{e}");
        w.f32("x", &[1], &[1.0]).unwrap();
        let e = w.i32("x", &[1], &[1]).unwrap_err().to_string();
        assert!(e.contains("`x`") && e.contains("twice"), "{e}");
        assert_eq!(w.len(), 1);
    }

    #[cfg(not(target_arch = "wasm32"))]
    #[test]
    fn round_trip_through_a_file_keeps_values_shapes_and_metadata() {
        let dir = std::env::temp_dir().join(format!("b3d-weights-writer-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("ckpt.safetensors");
        let a: Vec<f32> = (0..24).map(|i| (i as f32 - 11.5) * 0.37).collect();
        let h = [0.25f32, -1.5, 3.0e-3];
        let mut w = WeightsWriter::new();
        w.f32("head.w", &[2, 3, 4], &a).unwrap().f16("head.b", &[3], &h).unwrap().i64("step", &[], &[1234]).unwrap();
        w.metadata("format", "b3d-checkpoint").metadata("optimizer", "adam");
        w.write(&p).unwrap();
        // A second write replaces the file whole; no temporary file stays behind.
        w.metadata("format", "b3d-checkpoint-v2");
        w.write(&p).unwrap();
        let left: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(left, ["ckpt.safetensors"]);

        let f = WeightsFile::open(&p).unwrap();
        assert_eq!(f.names(), ["head.b", "head.w", "step"]);
        assert_eq!(f.read::<f32>("head.w", [2, 3, 4]).unwrap(), (vec![2, 3, 4], a.clone()));
        let hb = f.values::<f32>("head.b", [3]).unwrap();
        let want: Vec<f32> = h.iter().map(|v| half::f16::from_f32(*v).to_f32()).collect();
        assert_eq!(hb, want);
        assert_eq!(f.get("head.b").unwrap().dtype(), Dtype::F16);
        assert_eq!(f.values::<i64>("step", "[]").unwrap(), [1234]);
        let m = f.metadata().unwrap();
        assert_eq!((m["format"].as_str(), m["optimizer"].as_str()), ("b3d-checkpoint-v2", "adam"));

        // The safetensors crate's own parser reads the same file.
        let bytes = std::fs::read(&p).unwrap();
        let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        let v = st.tensor("head.w").unwrap();
        assert_eq!((v.dtype(), v.shape()), (Dtype::F32, &[2usize, 3, 4][..]));
        let back: Vec<f32> = v.data().chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().unwrap())).collect();
        assert_eq!(back, a);
        let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
        assert_eq!(meta.metadata().as_ref().unwrap()["optimizer"], "adam");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[cfg(not(target_arch = "wasm32"))]
    #[test]
    fn a_failed_write_names_the_file_and_leaves_nothing() {
        let dir = std::env::temp_dir().join(format!("b3d-weights-writer-fail-{}", std::process::id()));
        let p = dir.join("missing-dir").join("x.safetensors");
        let mut w = WeightsWriter::new();
        w.f32("x", &[1], &[1.0]).unwrap();
        let e = w.write(&p).unwrap_err();
        assert!(matches!(e, WeightsError::WriteIo { .. }) && e.to_string().contains("x.safetensors"), "{e}");
        assert!(!p.exists());
    }
}
