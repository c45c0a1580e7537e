//! b3d-ik: the MJCF loader, the B3D-99 body model, segment scaling, forward kinematics,
//! Jacobians and Levenberg–Marquardt inverse kinematics, built on `b3d-engine`; and the
//! marker-fitting library on top of them: marker files in and out ([`markers`]), the fit of a
//! whole trajectory with its `.mot`/JSON outputs ([`fit`]), and the point-set alignment of its
//! root start ([`procrustes`]). Progress is reported through a callback, so the library needs no
//! terminal or CLI crate and runs in the browser build as it does natively.

#![cfg_attr(not(test), warn(clippy::unwrap_used))]

pub use b3d_engine as engine;
pub mod angles;
pub mod anim;
pub mod b3d99;
pub mod cycles;
pub mod export;
pub mod filter;
pub mod fit;
pub mod fk;
pub mod io;
pub mod lm;
pub mod markers;
pub mod markerset;
pub mod mjcf;
pub mod procrustes;
pub mod scale;
pub mod text;
pub mod xml_guard;
