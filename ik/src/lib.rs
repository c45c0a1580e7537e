//! b3d-ik: the MJCF loader, the B3D-99 body model, segment scaling, forward kinematics,
//! Jacobians and Levenberg–Marquardt inverse kinematics, built on `b3d-engine`.

pub use b3d_engine as engine;
pub mod angles;
pub mod b3d99;
pub mod fk;
pub mod io;
pub mod lm;
pub mod markerset;
pub mod mjcf;
pub mod procrustes;
pub mod scale;
