//! Every engine kernel, in every build its host code compiles, parses and validates with naga, and
//! each parameter struct the shader binds has the Rust declaration's size, field names, offsets
//! and types (see `b3d_engine::contract`).

use b3d_engine::contract::{check, Contract, WgslStruct};

#[test]
fn every_engine_kernel_matches_its_rust_structs() {
    let contracts = b3d_engine::ops::contracts();
    let names: Vec<&str> = contracts.iter().map(|c| c.kernel.name).collect();
    for expected in
        ["attention", "patch_embed", "elementwise", "fma_peak", "grid_sample", "layout", "matmul", "norm", "rope"]
    {
        assert!(names.contains(&expected), "no contract for kernel {expected} (have {names:?})");
    }
    let mut builds = 0;
    for c in &contracts {
        assert!(!c.builds.is_empty(), "kernel {} lists no build", c.kernel.name);
        if let Err(e) = check(c) {
            panic!("{e}");
        }
        builds += c.builds.len();
    }
    eprintln!("{} kernels, {builds} builds checked", contracts.len());
}

b3d_engine::gpu_struct! {
    /// A struct whose `[u32; 4]` Rust places at byte 4 and WGSL's `vec4<u32>` at byte 16.
    struct Misaligned {
        n: u32,
        v: [u32; 4],
        _p0: u32,
        _p1: u32,
        _p2: u32,
    }
}

const TOY: &str = "@group(0) @binding(0) var<uniform> p: Misaligned;\n\
    @group(0) @binding(1) var<storage, read_write> o: array<u32>;\n\
    @compute @workgroup_size(1) fn main() { o[0] = p.n; }\n";

fn toy(structs: Vec<b3d_engine::contract::StructLayout>, includes: &'static [&'static str]) -> Contract {
    let kernel = b3d_engine::registry::Kernel { name: "toy", source: TOY, includes, unchecked: false };
    Contract { kernel, entries: vec!["main"], builds: vec![vec![]], structs }
}

#[test]
fn a_layout_rust_and_wgsl_place_differently_is_reported() {
    let err = check(&toy(vec![Misaligned::layout()], &[Misaligned::WGSL])).unwrap_err().to_string();
    assert!(err.contains("struct Misaligned"), "{err}");
    assert!(err.contains("differs at field 1") || err.contains("size"), "{err}");
}

b3d_engine::gpu_struct! {
    /// The same struct as `Misaligned` but with the field named differently on the host.
    struct Renamed {
        n: u32,
        w: u32,
        _p0: u32,
        _p1: u32,
    }
}

const HAND_WRITTEN: &str = "struct Misaligned {\n    n: u32,\n    v: u32,\n    _p0: u32,\n    _p1: u32,\n}\n";

#[test]
fn a_hand_written_shader_struct_is_reported() {
    // The shader declares its own struct under a name no Rust struct carries.
    let err = check(&toy(vec![Renamed::layout()], &[HAND_WRITTEN])).unwrap_err().to_string();
    assert!(err.contains("has no Rust declaration"), "{err}");
}

#[test]
fn wgsl_text_follows_the_rust_fields() {
    assert_eq!(Renamed::WGSL, "struct Renamed {\n    n: u32,\n    w: u32,\n    _p0: u32,\n    _p1: u32,\n}\n");
    let offsets: Vec<usize> = Renamed::FIELDS.iter().map(|f| f.offset).collect();
    assert_eq!(offsets, [0, 4, 8, 12]);
    assert_eq!(Renamed::SIZE, 16);
}
