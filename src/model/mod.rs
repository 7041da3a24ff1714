//! The networks: the complete-shape decoder f, the break decoder g, their presets, and the
//! self-describing model file.

pub mod decoder;
pub mod device;
pub mod engine;
pub mod file;
pub mod fused;
pub mod loss;
