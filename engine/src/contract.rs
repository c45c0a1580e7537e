//! Host↔shader contracts from one declaration.
//!
//! A kernel's parameter struct is written once, with [`gpu_struct!`](crate::gpu_struct): the
//! macro emits the `#[repr(C)]` `Pod` struct the host uploads and, from the same field list, the
//! WGSL `struct` text the kernel includes (through [`Kernel::includes`]), so neither side can be
//! edited alone. Numbers both sides must agree on (joint kinds, dispatch modes, table strides)
//! are declared with [`wgsl_consts!`](crate::wgsl_consts), which emits Rust constants and the
//! matching WGSL `const` lines.
//!
//! Rust's `repr(C)` and WGSL's host-shareable layout place fields by different rules (a
//! `vec4<u32>` is 16-byte aligned in WGSL, `[u32; 4]` only 4-byte in Rust), so the generated text
//! alone does not guarantee the same bytes: [`check`] parses and validates a kernel's
//! preprocessed source with naga and compares every uniform/storage struct with its Rust
//! declaration field by field (name, offset, type, total size). Every crate runs it over all its
//! kernels and builds in a `contracts` test; see `docs/kernels.md`.

use crate::registry::{Defines, Kernel};

/// One field of a [`WgslStruct`] as the host lays it out.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Field {
    /// Field name, the same on both sides.
    pub name: &'static str,
    /// Byte offset in the Rust struct.
    pub offset: usize,
    /// The WGSL type the field is declared with.
    pub wgsl: &'static str,
}

/// A `Pod` struct whose WGSL declaration is generated from the same source.
pub trait WgslStruct: bytemuck::Pod {
    /// Struct name, the same on both sides.
    const NAME: &'static str;
    /// The WGSL `struct` declaration.
    const WGSL: &'static str;
    /// The fields in declaration order with their Rust offsets.
    const FIELDS: &'static [Field];
    /// The Rust struct's size in bytes.
    const SIZE: usize = std::mem::size_of::<Self>();

    /// This struct's layout, for [`Contract::structs`].
    fn layout() -> StructLayout {
        StructLayout { name: Self::NAME, size: Self::SIZE, fields: Self::FIELDS }
    }
}

/// The host side of one struct a kernel reads.
#[derive(Clone, Copy, Debug)]
pub struct StructLayout {
    /// Struct name.
    pub name: &'static str,
    /// Size in bytes.
    pub size: usize,
    /// Fields in declaration order.
    pub fields: &'static [Field],
}

/// Everything a contract test needs about one kernel: its source, the entry points the host
/// dispatches, every specialisation the host builds and the Rust structs it uploads.
#[derive(Clone, Debug)]
pub struct Contract {
    /// The kernel as the host compiles it.
    pub kernel: Kernel,
    /// Entry points the host dispatches (each must exist in every build that lists it).
    pub entries: Vec<&'static str>,
    /// Each define set the host compiles the kernel with (generated values included).
    pub builds: Vec<Defines>,
    /// The Rust structs bound as uniforms or storage.
    pub structs: Vec<StructLayout>,
}

/// Declare a kernel parameter struct once: emits the `#[repr(C)]` `Pod` Rust struct and its
/// [`WgslStruct`] impl (WGSL text, field offsets).
///
/// Field types: `u32`, `i32`, `f32`, `[T; 2|3|4]` (`vec2<T>`…`vec4<T>`) and
/// `[[T; 4]; N]` (`array<vec4<T>, N>`).
///
/// ```
/// b3d_engine::gpu_struct! {
///     /// Parameters of a toy kernel.
///     pub struct ToyParams { n: u32, scale: f32, _p0: u32, _p1: u32 }
/// }
/// use b3d_engine::contract::WgslStruct;
/// assert!(ToyParams::WGSL.contains("scale: f32,"));
/// ```
#[macro_export]
macro_rules! gpu_struct {
    (
        $(#[$meta:meta])*
        $vis:vis struct $name:ident {
            $( $(#[$fmeta:meta])* $field:ident : $ty:tt ),* $(,)?
        }
    ) => {
        $(#[$meta])*
        #[repr(C)]
        #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
        $vis struct $name {
            $( $(#[$fmeta])* pub $field: $ty, )*
        }

        impl $crate::contract::WgslStruct for $name {
            const NAME: &'static str = stringify!($name);
            const WGSL: &'static str = concat!(
                "struct ", stringify!($name), " {\n",
                $( "    ", stringify!($field), ": ", $crate::wgsl_type!($ty), ",\n", )*
                "}\n"
            );
            const FIELDS: &'static [$crate::contract::Field] = &[
                $( $crate::contract::Field {
                    name: stringify!($field),
                    offset: ::core::mem::offset_of!($name, $field),
                    wgsl: $crate::wgsl_type!($ty),
                }, )*
            ];
        }
    };
}

/// The WGSL spelling of a [`gpu_struct!`](crate::gpu_struct) field type.
#[doc(hidden)]
#[macro_export]
macro_rules! wgsl_type {
    (u32) => {
        "u32"
    };
    (i32) => {
        "i32"
    };
    (f32) => {
        "f32"
    };
    // Before the vector arms, which would otherwise take `[u32; 4]` as the element type.
    ([[$t:tt; 4]; $n:literal]) => {
        concat!("array<vec4<", $crate::wgsl_type!($t), ">, ", stringify!($n), ">")
    };
    ([$t:tt; 2]) => {
        concat!("vec2<", $crate::wgsl_type!($t), ">")
    };
    ([$t:tt; 3]) => {
        concat!("vec3<", $crate::wgsl_type!($t), ">")
    };
    ([$t:tt; 4]) => {
        concat!("vec4<", $crate::wgsl_type!($t), ">")
    };
}

/// Declare constants both the host and a kernel use: emits one Rust `const` per entry and a
/// `&'static str` of the matching WGSL `const` lines to put in [`Kernel::includes`].
///
/// Values are literals (`u32`, `i32` or `f32`), so the WGSL text is built at compile time; a
/// value the host derives elsewhere (an enum discriminant) is tied to the constant by a
/// compile-time assertion next to the declaration.
///
/// ```
/// b3d_engine::wgsl_consts! {
///     /// WGSL text of the toy constants.
///     pub TOY_WGSL;
///     /// Lanes per workgroup.
///     pub TOY_WG: u32 = 64;
///     /// A tolerance.
///     pub TOY_EPS: f32 = 0.5;
/// }
/// assert_eq!(TOY_WG, 64);
/// assert_eq!(TOY_WGSL, "const TOY_WG: u32 = 64u;\nconst TOY_EPS: f32 = 0.5;\n");
/// ```
#[macro_export]
macro_rules! wgsl_consts {
    (
        $(#[$tmeta:meta])* $tvis:vis $text:ident;
        $( $(#[$meta:meta])* $vis:vis $name:ident : $ty:tt = $value:literal; )*
    ) => {
        $( $(#[$meta])* $vis const $name: $ty = $value; )*
        $(#[$tmeta])*
        $tvis const $text: &str = concat!(
            $( "const ", stringify!($name), ": ", stringify!($ty), " = ", stringify!($value),
               $crate::wgsl_suffix!($ty), ";\n", )*
        );
    };
}

/// The WGSL literal suffix of a [`wgsl_consts!`](crate::wgsl_consts) type.
#[doc(hidden)]
#[macro_export]
macro_rules! wgsl_suffix {
    (u32) => {
        "u"
    };
    (i32) => {
        "i"
    };
    (f32) => {
        ""
    };
}

/// Why a kernel does not match its Rust contract.
#[cfg(not(target_arch = "wasm32"))]
#[derive(Debug, thiserror::Error)]
pub enum ContractError {
    /// The preprocessor refused the source.
    #[error("kernel {kernel}: {source}")]
    Preprocess {
        /// Kernel name.
        kernel: &'static str,
        /// The preprocessor's error.
        source: crate::EngineError,
    },
    /// naga could not parse or validate the preprocessed source.
    #[error("kernel {kernel} with {defines}: {message}")]
    Naga {
        /// Kernel name.
        kernel: &'static str,
        /// The build's non-generated defines.
        defines: String,
        /// naga's report.
        message: String,
    },
    /// A struct or entry point differs from the host's.
    #[error("kernel {kernel} with {defines}: {what}")]
    Mismatch {
        /// Kernel name.
        kernel: &'static str,
        /// The build's non-generated defines.
        defines: String,
        /// What differs, with both sides' values.
        what: String,
    },
}

/// Short form of a build's defines for messages (generated code is left out, it can be kilobytes).
#[cfg(not(target_arch = "wasm32"))]
fn describe(defines: &Defines) -> String {
    let parts: Vec<String> =
        defines.iter().filter(|(_, v)| v.len() <= 24 && !v.contains('\n')).map(|(k, v)| format!("{k}={v}")).collect();
    format!("[{}]", parts.join(", "))
}

/// WGSL spelling of a naga type, for the types [`gpu_struct!`](crate::gpu_struct) emits.
#[cfg(not(target_arch = "wasm32"))]
fn type_name(module: &naga::Module, ty: naga::Handle<naga::Type>) -> String {
    use naga::{ArraySize, ScalarKind, TypeInner, VectorSize};
    let scalar = |s: naga::Scalar| match (s.kind, s.width) {
        (ScalarKind::Uint, 4) => "u32".to_string(),
        (ScalarKind::Sint, 4) => "i32".to_string(),
        (ScalarKind::Float, 4) => "f32".to_string(),
        (k, w) => format!("{k:?}{}", 8 * w),
    };
    match &module.types[ty].inner {
        TypeInner::Scalar(s) => scalar(*s),
        TypeInner::Vector { size, scalar: s } => {
            let n = match size {
                VectorSize::Bi => 2,
                VectorSize::Tri => 3,
                VectorSize::Quad => 4,
            };
            format!("vec{n}<{}>", scalar(*s))
        }
        TypeInner::Array { base, size: ArraySize::Constant(n), .. } => {
            format!("array<{}, {n}>", type_name(module, *base))
        }
        other => format!("{other:?}"),
    }
}

/// Compile every build of `contract` with naga (parse + validate, as the device would) and check
/// that each struct bound as a uniform or storage buffer is one of the Rust structs, with the
/// same field names, offsets and types and the same size, and that every listed entry point
/// exists.
#[cfg(not(target_arch = "wasm32"))]
pub fn check(contract: &Contract) -> Result<(), ContractError> {
    use naga::valid::{Capabilities, ValidationFlags, Validator};
    let kernel = contract.kernel.name;
    let mut used: Vec<String> = Vec::new();
    for defines in &contract.builds {
        let d = describe(defines);
        let mismatch = |what: String| ContractError::Mismatch { kernel, defines: d.clone(), what };
        let text = crate::registry::kernel_text(&contract.kernel, defines, false)
            .map_err(|source| ContractError::Preprocess { kernel, source })?;
        let module = naga::front::wgsl::parse_str(&text).map_err(|e| ContractError::Naga {
            kernel,
            defines: d.clone(),
            message: e.emit_to_string(&text),
        })?;
        Validator::new(ValidationFlags::all(), Capabilities::all())
            .validate(&module)
            .map_err(|e| ContractError::Naga { kernel, defines: d.clone(), message: e.emit_to_string(&text) })?;
        for entry in &contract.entries {
            if !module.entry_points.iter().any(|e| e.name == *entry) {
                let have: Vec<&str> = module.entry_points.iter().map(|e| e.name.as_str()).collect();
                return Err(mismatch(format!("no entry point `{entry}` (the module has {have:?})")));
            }
        }
        let mut seen = Vec::new();
        for (_, var) in module.global_variables.iter() {
            if !matches!(var.space, naga::AddressSpace::Uniform | naga::AddressSpace::Storage { .. }) {
                continue;
            }
            let naga::TypeInner::Struct { members, span } = &module.types[var.ty].inner else {
                continue;
            };
            let name = module.types[var.ty].name.clone().unwrap_or_default();
            let var_name = var.name.clone().unwrap_or_default();
            let rust = contract.structs.iter().find(|s| s.name == name).ok_or_else(|| {
                mismatch(format!("`{var_name}: {name}` is bound but has no Rust declaration (use gpu_struct!)"))
            })?;
            if *span as usize != rust.size {
                return Err(mismatch(format!("struct {name}: WGSL size {span} bytes, Rust size {} bytes", rust.size)));
            }
            let wgsl: Vec<(String, usize, String)> = members
                .iter()
                .map(|m| (m.name.clone().unwrap_or_default(), m.offset as usize, type_name(&module, m.ty)))
                .collect();
            let host: Vec<(String, usize, String)> =
                rust.fields.iter().map(|f| (f.name.to_string(), f.offset, f.wgsl.to_string())).collect();
            if wgsl != host {
                let first = wgsl.iter().zip(&host).position(|(a, b)| a != b).unwrap_or(wgsl.len().min(host.len()));
                return Err(mismatch(format!(
                    "struct {name} differs at field {first}: WGSL (name, offset, type) {:?}, Rust {:?}",
                    wgsl.get(first),
                    host.get(first)
                )));
            }
            seen.push(name);
        }
        if seen.is_empty() && !contract.structs.is_empty() {
            return Err(mismatch("no uniform or storage struct is bound".into()));
        }
        used.extend(seen);
    }
    // A declared struct no build binds is a contract nothing checks.
    if let Some(s) = contract.structs.iter().find(|s| !used.iter().any(|u| u == s.name)) {
        return Err(ContractError::Mismatch {
            kernel,
            defines: "every build".into(),
            what: format!("struct {} is declared for this kernel but no build binds it", s.name),
        });
    }
    Ok(())
}
