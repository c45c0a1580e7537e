//! Shared helpers of the FK tests: reading the MuJoCo fixtures.
#![allow(dead_code)]

/// A MuJoCo fixture of `tests/fixtures/fk_<name>.safetensors` (the engine's fixture reader).
pub struct Fixture(b3d_engine::testing::Fixture);

impl Fixture {
    pub fn load(name: &str) -> Fixture {
        Fixture(b3d_engine::testing::Fixture::load(format!(
            "{}/tests/fixtures/fk_{name}.safetensors",
            env!("CARGO_MANIFEST_DIR")
        )))
    }

    /// Poses recorded (rows of `qpos`).
    pub fn poses(&self) -> usize {
        self.0.shape("qpos")[0]
    }
}

impl std::ops::Deref for Fixture {
    type Target = b3d_engine::testing::Fixture;
    fn deref(&self) -> &Self::Target {
        &self.0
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

#[allow(unused_imports)]
pub use b3d_engine::testing::max_abs_diff as max_diff;
