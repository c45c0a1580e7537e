//! The MHR kernels parse and validate with naga in every build the host compiles, each of the
//! five entry points exists, and every parameter struct they bind matches its Rust declaration
//! (size, field names, offsets, types; see `b3d_engine::contract`). No GPU needed.

#[test]
fn mhr_kernels_match_their_rust_structs() {
    let c = b3d_model::mhr::gpu::contract();
    assert_eq!(c.entries.len(), 5, "sparse rows, skeleton, skinning, keypoints, camera");
    if let Err(e) = b3d_engine::contract::check(&c) {
        panic!("{e}");
    }
}
