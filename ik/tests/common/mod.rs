//! Shared helpers of the FK tests: reading the MuJoCo fixtures.
#![allow(dead_code)]

use std::collections::HashMap;

/// A fixture file's tensors as f64 with shapes.
pub struct Fixture {
    pub tensors: HashMap<String, (Vec<usize>, Vec<f64>)>,
}

impl Fixture {
    pub fn load(name: &str) -> Fixture {
        let path = format!("{}/tests/fixtures/fk_{name}.safetensors", env!("CARGO_MANIFEST_DIR"));
        let bytes = std::fs::read(&path).unwrap();
        let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        let mut tensors = HashMap::new();
        for (n, v) in st.tensors() {
            let data: Vec<f64> = match v.dtype() {
                safetensors::Dtype::F64 => {
                    v.data().chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().unwrap())).collect()
                }
                safetensors::Dtype::F32 => {
                    v.data().chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap()) as f64).collect()
                }
                d => panic!("{n}: dtype {d:?}"),
            };
            tensors.insert(n.to_string(), (v.shape().to_vec(), data));
        }
        Fixture { tensors }
    }

    pub fn get(&self, n: &str) -> &(Vec<usize>, Vec<f64>) {
        &self.tensors[n]
    }

    /// Row `i` (first axis) of tensor `n`.
    pub fn row(&self, n: &str, i: usize) -> &[f64] {
        let (shape, data) = self.get(n);
        let w: usize = shape[1..].iter().product();
        &data[i * w..(i + 1) * w]
    }

    pub fn poses(&self) -> usize {
        self.get("qpos").0[0]
    }
}

/// Every fixture model: name and its compiled model.
pub fn models() -> Vec<(String, b3d_ik::mjcf::Model)> {
    let mut out = vec![("b3d99".to_string(), b3d_ik::b3d99::B3d99::get().model.clone())];
    let dir = format!("{}/tests/models", env!("CARGO_MANIFEST_DIR"));
    let mut names: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".xml"))
        .collect();
    names.sort();
    for n in names {
        let m = b3d_ik::mjcf::from_file(format!("{dir}/{n}")).unwrap();
        out.push((n.trim_end_matches(".xml").to_string(), m));
    }
    out
}

pub fn flat3(v: &[[f64; 3]]) -> Vec<f64> {
    v.iter().flatten().copied().collect()
}

pub fn max_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
}
