//! The stable C API (see include/shapemend.h and docs/C_API.md).
//!
//! One module per C type, as in rustls-ffi; every export goes through [`guard::guard`], so no panic
//! crosses the boundary and outputs are written only on success. Nothing else in the crate talks C.
//!
//! # Safety
//!
//! The rules every export shares, stated once here and in the header's preamble instead of per
//! function: each pointer argument is NULL (refused with `SHAPEMEND_ERR_NULL_ARGUMENT`, or a
//! no-op for `_free` and `cancel`) or valid for what the call reads or writes (a live handle of
//! this library not yet freed, a NUL-terminated string, an array of the stated length, a
//! writable output); a handle other than a model is used by one thread at a time, except
//! `shapemend_job_cancel`; `_free` is called once per handle with no call on it in flight; a
//! callback accepts the `userdata` passed with it.
#![allow(clippy::missing_safety_doc)]

pub mod guard;
pub mod job;
pub mod mesh;
pub mod model;
pub mod options;
pub mod progress;
pub mod status;
pub mod version;
