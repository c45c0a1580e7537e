//! The FK and LM kernels generated for B3D-99 and for every test model parse and validate with
//! naga in every build the host compiles, and the parameter structs they bind match the Rust
//! declarations (size, field names, offsets, types; see `b3d_engine::contract`). No GPU needed.

mod common;

use b3d_engine::contract::check;
use b3d_ik::b3d99::B3d99;
use b3d_ik::fk::gpu as fkg;
use b3d_ik::lm::{self, Config, IkModel};
use b3d_ik::scale::ScaleMatrix;

#[test]
fn fk_kernel_matches_its_rust_struct_for_b3d99_and_the_test_models() {
    let b = B3d99::get();
    let c = fkg::contract(&b.model, &b.scale);
    assert_eq!(c.builds.len(), 4, "forward, Jacobian, VJP and sites only");
    if let Err(e) = check(&c) {
        panic!("B3D-99: {e}");
    }
    for (name, m) in common::models() {
        if let Err(e) = check(&fkg::contract(&m, &ScaleMatrix::none(m.bodies.len()))) {
            panic!("{name}: {e}");
        }
    }
}

#[test]
fn lm_kernel_matches_its_rust_struct_for_b3d99() {
    let ik = IkModel::b3d99();
    // The generated FK and sizes depend on the model only; the stages change the tables.
    for cfg in [Config::cold(), Config::warm()] {
        let c = lm::gpu::contract(&ik, &cfg).unwrap();
        if let Err(e) = check(&c) {
            panic!("{e}");
        }
    }
}

#[test]
fn band_pcg_kernel_matches_its_rust_struct() {
    if let Err(e) = check(&lm::band_pcg::contract()) {
        panic!("{e}");
    }
}
