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
//! - [`seed`]: the one way sub-seeds are derived.
//!
//! Evaluation tables, benchmarks and pictures belong to the `shapemend` command line tool
//! (src/bin/shapemend/: eval, bench, render), so the C library carries none of them.

#![warn(missing_docs)]

pub mod data;
pub mod ffi;
pub mod geometry;
pub mod model;
pub mod restore;
pub mod seed;
pub mod train;
