//! The stable C API (see include/shapemend.h and docs/C_API.md).
//!
//! One module per C type, as in rustls-ffi; every export goes through [`guard::guard`], so no panic
//! crosses the boundary and outputs are written only on success. Nothing else in the crate talks C.

pub mod guard;
pub mod job;
pub mod mesh;
pub mod model;
pub mod options;
pub mod progress;
pub mod status;
pub mod version;
