//! Every WGSL file in `shaders/` belongs to a kernel whose contract is checked: it is the source
//! or an include of one of the contracts the engine, ik and model crates publish, and each of
//! those contracts holds (see `b3d_engine::contract`). A new kernel without a contract fails here.
#![cfg(feature = "model")]

use std::path::PathBuf;

use b3d_engine::contract::{check, Contract};
use b3d_ik::b3d99::B3d99;
use b3d_ik::lm::{Config, IkModel};

fn contracts() -> Vec<Contract> {
    let b = B3d99::get();
    let mut all = b3d_engine::ops::contracts();
    all.push(b3d_ik::fk::gpu::contract(&b.model, &b.scale));
    all.push(b3d_ik::lm::band_pcg::contract());
    match b3d_ik::lm::gpu::contract(&IkModel::b3d99(), &Config::cold()) {
        Ok(c) => all.push(c),
        Err(e) => panic!("LM contract for B3D-99: {e}"),
    }
    all.push(b3d_model::mhr::gpu::contract());
    all.push(b3d_model::biomech_head::gpu::contract());
    all.extend(b3d_model::train::distill::contracts());
    all
}

#[test]
fn every_shader_file_is_covered_by_a_checked_contract() {
    let all = contracts();
    for c in &all {
        if let Err(e) = check(c) {
            panic!("{e}");
        }
    }
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("shaders");
    let mut files = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().and_then(|e| e.to_str()) != Some("wgsl") {
            continue;
        }
        let text = std::fs::read_to_string(&path).unwrap();
        let covered = all.iter().any(|c| c.kernel.source == text || c.kernel.includes.contains(&text.as_str()));
        assert!(covered, "{} is no checked kernel's source or include", path.display());
        files += 1;
    }
    assert!(files >= 15, "only {files} WGSL files found in {}", dir.display());
}
