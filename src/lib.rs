//! shapemend restores broken 3D objects.
//!
//! Given the fractured part F of an object (a triangle mesh or occupancy samples), shapemend predicts
//! the missing restoration part R, following "3D Shape Completion with Test-Time Training"
//! (DeepMend auto-decoders plus test-time training). The crate is organised like the pipeline:
//!
//! - [`geometry`]: meshes, file formats, transforms, inside tests, sampling, marching cubes, metrics;
//! - [`data`]: procedural shape classes, fractures and labelled sample sets;
//! - [`model`], [`train`], [`restore`]: the networks, their training and the restore pipeline;
//! - [`ffi`]: the stable C API;
//! - [`eval`], [`bench`], [`render`]: evaluation tables, benchmarks and pictures (the CLI's);
//! - [`seed`]: the one way sub-seeds are derived.

#![warn(missing_docs)]

pub mod bench;
pub mod data;
pub mod eval;
pub mod ffi;
pub mod geometry;
pub mod model;
pub mod render;
pub mod restore;
pub mod seed;
pub mod train;
