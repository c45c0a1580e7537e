//! The safetensors reader: the header parsed once, tensors looked up by name (after an optional
//! prefix), checked against an expected [`Shape`] and converted to the caller's element type.

use std::collections::HashMap;
use std::fmt;
use std::ops::Deref;

use safetensors::tensor::{Metadata, TensorInfo};
use safetensors::{Dtype, SafeTensors};

use super::error::WeightsError;
use super::shape::Shape;

/// A tensor's shape and its values.
pub type Shaped<T> = (Vec<usize>, Vec<T>);

/// Length of the little-endian header size that starts every safetensors file.
const HEADER_LEN_BYTES: usize = 8;

/// An element type tensors can be converted to.
pub trait Element: Copy + Sized {
    /// The stored dtypes this type is read from, for messages.
    const ACCEPTS: &'static str;

    /// Whether values stored as `dtype` convert to this type.
    fn accepts(dtype: Dtype) -> bool;

    /// Converts little-endian values of an accepted `dtype`; `Err` says which value does not fit.
    fn decode(dtype: Dtype, bytes: &[u8]) -> Result<Vec<Self>, String>;
}

fn le<const N: usize>(bytes: &[u8]) -> impl Iterator<Item = [u8; N]> + '_ {
    bytes.chunks_exact(N).map(|c| {
        let mut a = [0u8; N];
        a.copy_from_slice(c);
        a
    })
}

fn is_float(dtype: Dtype) -> bool {
    matches!(dtype, Dtype::F32 | Dtype::F64 | Dtype::F16 | Dtype::BF16)
}

fn not_accepted(dtype: Dtype) -> String {
    format!("dtype {dtype:?} is not accepted")
}

/// Collects converted floats, refusing the first non-finite one by its flat index: a NaN or
/// infinite weight (or input) would otherwise turn every output into NaN. One pass, no copy.
fn finite<T: Copy + Into<f64>>(values: impl Iterator<Item = (f64, T)>) -> Result<Vec<T>, String> {
    let mut out = Vec::with_capacity(values.size_hint().0);
    for (i, (stored, v)) in values.enumerate() {
        if !v.into().is_finite() {
            return Err(if stored.is_finite() {
                format!("element {i} = {stored:e} does not fit in f32")
            } else {
                format!("element {i} is {stored} (non-finite values are refused)")
            });
        }
        out.push(v);
    }
    Ok(out)
}

impl Element for f32 {
    const ACCEPTS: &'static str = "F32, F64, F16 or BF16";

    fn accepts(dtype: Dtype) -> bool {
        is_float(dtype)
    }

    fn decode(dtype: Dtype, bytes: &[u8]) -> Result<Vec<f32>, String> {
        let f = |v: f32| (v as f64, v);
        match dtype {
            Dtype::F32 => finite(le::<4>(bytes).map(|b| f(f32::from_le_bytes(b)))),
            // Every model here computes in f32; an f64 file is rounded to it.
            Dtype::F64 => finite(le::<8>(bytes).map(|b| {
                let v = f64::from_le_bytes(b);
                (v, v as f32)
            })),
            Dtype::F16 => finite(le::<2>(bytes).map(|b| f(half::f16::from_le_bytes(b).to_f32()))),
            Dtype::BF16 => finite(le::<2>(bytes).map(|b| f(half::bf16::from_le_bytes(b).to_f32()))),
            other => Err(not_accepted(other)),
        }
    }
}

impl Element for f64 {
    const ACCEPTS: &'static str = "F32, F64, F16 or BF16";

    fn accepts(dtype: Dtype) -> bool {
        is_float(dtype)
    }

    fn decode(dtype: Dtype, bytes: &[u8]) -> Result<Vec<f64>, String> {
        let f = |v: f64| (v, v);
        match dtype {
            Dtype::F32 => finite(le::<4>(bytes).map(|b| f(f32::from_le_bytes(b) as f64))),
            Dtype::F64 => finite(le::<8>(bytes).map(|b| f(f64::from_le_bytes(b)))),
            Dtype::F16 => finite(le::<2>(bytes).map(|b| f(half::f16::from_le_bytes(b).to_f64()))),
            Dtype::BF16 => finite(le::<2>(bytes).map(|b| f(half::bf16::from_le_bytes(b).to_f64()))),
            other => Err(not_accepted(other)),
        }
    }
}

impl Element for i64 {
    const ACCEPTS: &'static str = "I8, I16, I32, I64, U8, U16, U32 or U64";

    fn accepts(dtype: Dtype) -> bool {
        matches!(
            dtype,
            Dtype::I8 | Dtype::I16 | Dtype::I32 | Dtype::I64 | Dtype::U8 | Dtype::U16 | Dtype::U32 | Dtype::U64
        )
    }

    fn decode(dtype: Dtype, bytes: &[u8]) -> Result<Vec<i64>, String> {
        Ok(match dtype {
            Dtype::I8 => bytes.iter().map(|&b| b as i8 as i64).collect(),
            Dtype::U8 => bytes.iter().map(|&b| b as i64).collect(),
            Dtype::I16 => le::<2>(bytes).map(|b| i16::from_le_bytes(b) as i64).collect(),
            Dtype::U16 => le::<2>(bytes).map(|b| u16::from_le_bytes(b) as i64).collect(),
            Dtype::I32 => le::<4>(bytes).map(|b| i32::from_le_bytes(b) as i64).collect(),
            Dtype::U32 => le::<4>(bytes).map(|b| u32::from_le_bytes(b) as i64).collect(),
            Dtype::I64 => le::<8>(bytes).map(i64::from_le_bytes).collect(),
            Dtype::U64 => le::<8>(bytes)
                .enumerate()
                .map(|(i, b)| {
                    let v = u64::from_le_bytes(b);
                    i64::try_from(v).map_err(|_| format!("entry {i} = {v} does not fit a signed 64-bit integer"))
                })
                .collect::<Result<_, _>>()?,
            other => return Err(not_accepted(other)),
        })
    }
}

/// The bytes behind a [`WeightsFile`].
enum Storage<'a> {
    Borrowed(&'a [u8]),
    Owned(Vec<u8>),
    #[cfg(not(target_arch = "wasm32"))]
    Mapped(memmap2::Mmap),
}

impl Deref for Storage<'_> {
    type Target = [u8];

    fn deref(&self) -> &[u8] {
        match self {
            Storage::Borrowed(b) => b,
            Storage::Owned(v) => v,
            #[cfg(not(target_arch = "wasm32"))]
            Storage::Mapped(m) => m,
        }
    }
}

/// One tensor of a [`WeightsFile`]: name, dtype, shape and raw little-endian bytes.
#[derive(Clone, Debug)]
pub struct TensorRef<'a> {
    file: &'a str,
    name: String,
    info: &'a TensorInfo,
    data: &'a [u8],
}

impl<'a> TensorRef<'a> {
    /// Name as stored in the file (prefix included).
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Stored dtype.
    pub fn dtype(&self) -> Dtype {
        self.info.dtype
    }

    /// Shape, outermost first.
    pub fn shape(&self) -> &'a [usize] {
        &self.info.shape
    }

    /// Raw little-endian bytes.
    pub fn data(&self) -> &'a [u8] {
        self.data
    }

    /// The values converted to `T`; the error names the file, the tensor and the accepted dtypes.
    pub fn to<T: Element>(&self) -> Result<Vec<T>, WeightsError> {
        if !T::accepts(self.dtype()) {
            return Err(WeightsError::Dtype {
                file: self.file.into(),
                tensor: self.name.clone(),
                found: self.dtype(),
                expected: T::ACCEPTS,
            });
        }
        T::decode(self.dtype(), self.data).map_err(|reason| WeightsError::Invalid {
            file: self.file.into(),
            tensor: self.name.clone(),
            reason,
        })
    }
}

/// A parsed safetensors file (mapped, owned or borrowed bytes) with an optional name prefix.
pub struct WeightsFile<'a> {
    file: String,
    data: Storage<'a>,
    header_end: usize,
    meta: Metadata,
    names: Vec<String>,
    prefix: String,
}

impl fmt::Debug for WeightsFile<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("WeightsFile")
            .field("file", &self.file)
            .field("prefix", &self.prefix)
            .field("tensors", &self.names.len())
            .finish()
    }
}

impl WeightsFile<'static> {
    /// Opens and parses `path`, memory-mapped (not available on wasm32; use [`Self::from_vec`]).
    #[cfg(not(target_arch = "wasm32"))]
    pub fn open(path: impl AsRef<std::path::Path>) -> Result<Self, WeightsError> {
        let path = path.as_ref();
        let file = path.display().to_string();
        let io = |err| WeightsError::Io { file: file.clone(), err };
        let f = std::fs::File::open(path).map_err(io)?;
        let len = f.metadata().map_err(io)?.len();
        let data = if len == 0 {
            Storage::Owned(Vec::new())
        } else {
            // SAFETY: the map is read-only and lives as long as this value; as with any mapped
            // file, another process truncating it while it is loaded would fault the reader,
            // which is why a checkpoint is only ever replaced by rename (see WeightsWriter).
            match unsafe { memmap2::Mmap::map(&f) } {
                Ok(m) => Storage::Mapped(m),
                // Some file systems cannot map; reading works everywhere.
                Err(_) => Storage::Owned(std::fs::read(path).map_err(io)?),
            }
        };
        Self::parse(data, file)
    }

    /// Parses owned bytes; `file` names the source in errors.
    pub fn from_vec(bytes: Vec<u8>, file: impl Into<String>) -> Result<Self, WeightsError> {
        Self::parse(Storage::Owned(bytes), file.into())
    }
}

impl<'a> WeightsFile<'a> {
    /// Parses borrowed bytes; `file` names the source in errors.
    pub fn from_slice(bytes: &'a [u8], file: impl Into<String>) -> Result<Self, WeightsError> {
        Self::parse(Storage::Borrowed(bytes), file.into())
    }

    fn parse(data: Storage<'a>, file: String) -> Result<Self, WeightsError> {
        let (n, meta) = match SafeTensors::read_metadata(&data) {
            Ok(m) => m,
            Err(err) => return Err(WeightsError::Format { file, err }),
        };
        let mut names: Vec<String> = meta.tensors().into_keys().collect();
        names.sort();
        Ok(Self { file, data, header_end: HEADER_LEN_BYTES + n, meta, names, prefix: String::new() })
    }

    /// The same file with `prefix` put before every name given to the lookups.
    pub fn with_prefix(mut self, prefix: impl Into<String>) -> Self {
        self.prefix = prefix.into();
        self
    }

    /// The same file under another prefix, borrowing its bytes (nothing is copied or re-parsed).
    pub fn reprefixed(&self, prefix: impl Into<String>) -> WeightsFile<'_> {
        WeightsFile {
            file: self.file.clone(),
            data: Storage::Borrowed(&self.data),
            header_end: self.header_end,
            meta: self.meta.clone(),
            names: self.names.clone(),
            prefix: prefix.into(),
        }
    }

    /// The prefix put before every name given to the lookups.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// The file name used in errors.
    pub fn file(&self) -> &str {
        &self.file
    }

    /// The whole file.
    pub fn bytes(&self) -> &[u8] {
        &self.data
    }

    /// Every tensor name in the file, sorted, as stored (the prefix is not removed).
    pub fn names(&self) -> &[String] {
        &self.names
    }

    /// The string metadata of the header (`__metadata__`), if any.
    pub fn metadata(&self) -> Option<&HashMap<String, String>> {
        self.meta.metadata().as_ref()
    }

    /// `name` with the prefix, as stored in the file.
    pub fn full_name(&self, name: &str) -> String {
        format!("{}{name}", self.prefix)
    }

    /// Tensor `name` (after the prefix) without any check, `None` when absent.
    pub fn get(&self, name: &str) -> Option<TensorRef<'_>> {
        let full = self.full_name(name);
        let info = self.meta.info(&full)?;
        let (start, end) = info.data_offsets;
        // read_metadata checked that the offsets tile the data section exactly.
        let data = self.data.get(self.header_end + start..self.header_end + end)?;
        Some(TensorRef { file: &self.file, name: full, info, data })
    }

    /// Whether tensor `name` exists.
    pub fn contains(&self, name: &str) -> bool {
        self.meta.info(&self.full_name(name)).is_some()
    }

    /// Shape of tensor `name`, `None` when absent.
    pub fn shape(&self, name: &str) -> Option<&[usize]> {
        self.meta.info(&self.full_name(name)).map(|i| i.shape.as_slice())
    }

    /// Tensor `name` when present, checked against `shape` and the dtypes `T` is read from.
    pub fn find<T: Element>(&self, name: &str, shape: impl Into<Shape>) -> Result<Option<TensorRef<'_>>, WeightsError> {
        let Some(t) = self.get(name) else {
            return Ok(None);
        };
        let shape = shape.into();
        if !shape.matches(t.shape()) {
            return Err(WeightsError::Shape {
                file: self.file.clone(),
                tensor: t.name,
                found: t.info.shape.clone(),
                expected: shape.to_string(),
            });
        }
        if !T::accepts(t.dtype()) {
            return Err(WeightsError::Dtype {
                file: self.file.clone(),
                tensor: t.name,
                found: t.info.dtype,
                expected: T::ACCEPTS,
            });
        }
        Ok(Some(t))
    }

    /// Tensor `name`, which must exist with `shape` and a dtype `T` is read from.
    pub fn require<T: Element>(&self, name: &str, shape: impl Into<Shape>) -> Result<TensorRef<'_>, WeightsError> {
        let shape = shape.into();
        self.find::<T>(name, &shape)?.ok_or_else(|| WeightsError::MissingTensor {
            file: self.file.clone(),
            tensor: self.full_name(name),
            expected: shape.to_string(),
            dtype: T::ACCEPTS,
        })
    }

    /// Shape and values of the required tensor `name` as `T`.
    pub fn read<T: Element>(&self, name: &str, shape: impl Into<Shape>) -> Result<Shaped<T>, WeightsError> {
        let t = self.require::<T>(name, shape)?;
        Ok((t.shape().to_vec(), t.to()?))
    }

    /// Shape and values of tensor `name` as `T` when present.
    pub fn read_optional<T: Element>(
        &self,
        name: &str,
        shape: impl Into<Shape>,
    ) -> Result<Option<Shaped<T>>, WeightsError> {
        match self.find::<T>(name, shape)? {
            Some(t) => Ok(Some((t.shape().to_vec(), t.to()?))),
            None => Ok(None),
        }
    }

    /// Values of the required tensor `name` as `T`.
    pub fn values<T: Element>(&self, name: &str, shape: impl Into<Shape>) -> Result<Vec<T>, WeightsError> {
        self.read(name, shape).map(|(_, v)| v)
    }

    /// `values` of tensor `name` as indices, refusing any outside `0..bound` (`what` names the kind).
    pub fn indices(&self, name: &str, values: &[i64], bound: usize, what: &str) -> Result<Vec<usize>, WeightsError> {
        values
            .iter()
            .enumerate()
            .map(|(i, &x)| {
                usize::try_from(x)
                    .ok()
                    .filter(|&u| u < bound)
                    .ok_or_else(|| self.invalid(name, format!("entry {i} = {x} is not a {what} index in 0..{bound}")))
            })
            .collect()
    }

    /// An error saying that tensor `name` holds unusable contents.
    pub fn invalid(&self, name: &str, reason: impl Into<String>) -> WeightsError {
        WeightsError::Invalid { file: self.file.clone(), tensor: self.full_name(name), reason: reason.into() }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::weights::WeightsWriter;

    fn sample() -> Vec<u8> {
        let mut w = WeightsWriter::new();
        w.f32("net.a", &[2, 3], &[1.0, 2.0, 3.0, 4.0, 5.0, 6.5]).unwrap();
        w.f16("net.h", &[2], &[0.5, -2.0]).unwrap();
        w.i64("net.idx", &[3], &[0, 4, 2]).unwrap();
        w.i32("net.small", &[2], &[-1, 7]).unwrap();
        w.metadata("format", "test");
        w.to_bytes().unwrap()
    }

    #[test]
    fn non_finite_values_are_refused_by_file_tensor_and_element() {
        let mut w = WeightsWriter::new();
        w.f32("blocks.0.w", &[2, 2], &[1.0, 2.0, 3.0, f32::NAN]).unwrap();
        w.f16("h", &[3], &[0.5, f32::INFINITY, 1.0]).unwrap();
        w.raw("big", Dtype::F64, &[2], [1.0f64, 1e300].iter().flat_map(|v| v.to_le_bytes()).collect()).unwrap();
        let bytes = w.to_bytes().unwrap();
        let f = WeightsFile::from_slice(&bytes, "bad.safetensors").unwrap();
        let e = f.read::<f32>("blocks.0.w", Shape::any()).unwrap_err().to_string();
        assert_eq!(e, "bad.safetensors: tensor `blocks.0.w`: element 3 is NaN (non-finite values are refused)");
        let e = f.read::<f64>("h", Shape::any()).unwrap_err().to_string();
        assert!(e.contains("`h`") && e.contains("element 1 is inf"), "{e}");
        // Finite in f64 but infinite once rounded to f32.
        let e = f.read::<f32>("big", Shape::any()).unwrap_err().to_string();
        assert!(e.contains("`big`") && e.contains("element 1 = 1e300 does not fit in f32"), "{e}");
        assert_eq!(f.values::<f64>("big", [2]).unwrap(), [1.0, 1e300]);
    }

    #[test]
    fn reads_converts_and_checks_under_a_prefix() {
        let bytes = sample();
        let f = WeightsFile::from_slice(&bytes, "sample.safetensors").unwrap().with_prefix("net.");
        assert_eq!(f.names(), ["net.a", "net.h", "net.idx", "net.small"]);
        assert_eq!(f.metadata().and_then(|m| m.get("format")).map(String::as_str), Some("test"));
        let (shape, a) = f.read::<f64>("a", "[N, 3]").unwrap();
        assert_eq!((shape, a[5]), (vec![2, 3], 6.5));
        assert_eq!(f.values::<f32>("h", [2]).unwrap(), [0.5, -2.0]);
        assert_eq!(f.values::<i64>("small", "[2]").unwrap(), [-1, 7]);
        let idx = f.values::<i64>("idx", "[K]").unwrap();
        assert_eq!(f.indices("idx", &idx, 5, "joint").unwrap(), [0, 4, 2]);
        assert!(f.read_optional::<f32>("absent", "[1]").unwrap().is_none());
        let bare = f.reprefixed("");
        assert_eq!((bare.prefix(), bare.contains("net.a"), bare.contains("a")), ("", true, false));

        let e = f.read::<f32>("a", "[N, 4]").unwrap_err();
        assert!(matches!(&e, WeightsError::Shape { tensor, found, .. } if tensor == "net.a" && found == &[2, 3]));
        assert_eq!(e.to_string(), "sample.safetensors: tensor `net.a` has shape [2, 3], expected [N, 4]");
        let e = f.read::<f32>("idx", "[3]").unwrap_err().to_string();
        assert!(e.contains("`net.idx`") && e.contains("I64") && e.contains("F32, F64, F16 or BF16"), "{e}");
        let e = f.read::<i64>("a", Shape::any()).unwrap_err().to_string();
        assert!(e.contains("`net.a`") && e.contains("F32") && e.contains("I32"), "{e}");
        let e = f.read::<f32>("b", "[V, 3]").unwrap_err();
        assert_eq!(e.tensor(), Some("net.b"));
        assert_eq!(
            e.to_string(),
            "sample.safetensors: missing tensor `net.b` (expected shape [V, 3], dtype F32, F64, F16 or BF16)"
        );
        let e = f.indices("idx", &idx, 4, "joint").unwrap_err().to_string();
        assert!(e.contains("`net.idx`") && e.contains("entry 1 = 4") && e.contains("0..4"), "{e}");
    }

    #[test]
    fn a_truncated_file_names_the_file() {
        let bytes = sample();
        let e = WeightsFile::from_slice(&bytes[..bytes.len() - 2], "cut.safetensors").unwrap_err();
        assert!(matches!(e, WeightsError::Format { .. }));
        assert_eq!(e.file(), "cut.safetensors");
        assert!(e.to_string().contains("truncated or corrupt"), "{e}");
        let e = WeightsFile::from_vec(vec![1, 2, 3], "tiny").unwrap_err();
        assert!(e.to_string().starts_with("tiny: not a valid safetensors file"), "{e}");
    }

    #[cfg(not(target_arch = "wasm32"))]
    #[test]
    fn open_maps_the_file_and_names_a_missing_one() {
        let dir = std::env::temp_dir().join(format!("b3d-weights-reader-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("sample.safetensors");
        std::fs::write(&p, sample()).unwrap();
        let f = WeightsFile::open(&p).unwrap();
        assert_eq!(f.values::<f64>("net.h", [2]).unwrap(), [0.5, -2.0]);
        assert_eq!(f.bytes().len(), std::fs::metadata(&p).unwrap().len() as usize);
        let e = WeightsFile::open(dir.join("absent.safetensors")).unwrap_err();
        assert!(matches!(e, WeightsError::Io { .. }) && e.to_string().contains("absent.safetensors"), "{e}");
        std::fs::write(&p, b"").unwrap();
        assert!(matches!(WeightsFile::open(&p).unwrap_err(), WeightsError::Format { .. }));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
