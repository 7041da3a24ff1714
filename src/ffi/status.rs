//! Status codes of the C API and the one place that maps library errors onto them.
//!
//! The values are part of the ABI (C_API.md): they never change meaning.

use std::ffi::c_char;

/// Result of every fallible C API function (`SHAPEMEND_OK` or an error code).
#[allow(non_camel_case_types)]
pub type shapemend_status = u32;

/// Success.
pub const SHAPEMEND_OK: shapemend_status = 0;
/// A required pointer was NULL.
pub const SHAPEMEND_ERR_NULL_ARGUMENT: shapemend_status = 1;
/// Bad value: NaN/Inf coordinate, index out of range, zero count, unknown enum or key, ...
pub const SHAPEMEND_ERR_INVALID_ARGUMENT: shapemend_status = 2;
/// A file could not be read or written.
pub const SHAPEMEND_ERR_IO: shapemend_status = 3;
/// File content is malformed or of an unknown format.
pub const SHAPEMEND_ERR_FORMAT: shapemend_status = 4;
/// Model file of another format version or architecture.
pub const SHAPEMEND_ERR_MODEL_INCOMPATIBLE: shapemend_status = 5;
/// Call out of order (extract before infer, ttt before infer, infer without input).
pub const SHAPEMEND_ERR_BAD_STATE: shapemend_status = 6;
/// Cancelled by a progress callback or `shapemend_job_cancel`.
pub const SHAPEMEND_CANCELLED: shapemend_status = 7;
/// The operation produced nothing (e.g. an empty mesh).
pub const SHAPEMEND_ERR_EMPTY_RESULT: shapemend_status = 8;
/// An allocation failed or a size limit was exceeded.
pub const SHAPEMEND_ERR_OUT_OF_MEMORY: shapemend_status = 9;
/// A bug: a caught panic or a broken invariant.
pub const SHAPEMEND_ERR_INTERNAL: shapemend_status = 10;

/// Static, NUL-terminated name and meaning of a status code.
pub(crate) fn status_text(status: shapemend_status) -> &'static [u8] {
    match status {
        SHAPEMEND_OK => b"ok\0",
        SHAPEMEND_ERR_NULL_ARGUMENT => b"a required pointer was NULL\0",
        SHAPEMEND_ERR_INVALID_ARGUMENT => b"invalid argument\0",
        SHAPEMEND_ERR_IO => b"file could not be read or written\0",
        SHAPEMEND_ERR_FORMAT => b"malformed or unknown file format\0",
        SHAPEMEND_ERR_MODEL_INCOMPATIBLE => b"model file of another version or architecture\0",
        SHAPEMEND_ERR_BAD_STATE => b"call out of order\0",
        SHAPEMEND_CANCELLED => b"cancelled\0",
        SHAPEMEND_ERR_EMPTY_RESULT => b"the operation produced nothing\0",
        SHAPEMEND_ERR_OUT_OF_MEMORY => b"out of memory or size limit exceeded\0",
        SHAPEMEND_ERR_INTERNAL => b"internal error\0",
        _ => b"unknown status\0",
    }
}

/// A static description of `status`; "unknown status" for values the library does not define.
#[unsafe(no_mangle)]
pub extern "C" fn shapemend_status_str(status: shapemend_status) -> *const c_char {
    status_text(status).as_ptr().cast()
}

/// An error on its way to C: the status code and the message stored for
/// `shapemend_last_error_message`.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct FfiError {
    /// The status code returned to the caller.
    pub status: shapemend_status,
    /// Human-readable cause.
    pub message: String,
}

impl FfiError {
    /// An error with the given code and message.
    pub fn new(status: shapemend_status, message: impl Into<String>) -> Self {
        Self {
            status,
            message: message.into(),
        }
    }

    /// `SHAPEMEND_ERR_NULL_ARGUMENT` naming the argument.
    pub fn null(argument: &str) -> Self {
        Self::new(SHAPEMEND_ERR_NULL_ARGUMENT, format!("{argument} is NULL"))
    }

    /// `SHAPEMEND_ERR_INVALID_ARGUMENT` with a message.
    pub fn invalid(message: impl Into<String>) -> Self {
        Self::new(SHAPEMEND_ERR_INVALID_ARGUMENT, message)
    }
}

impl From<crate::geometry::io::IoError> for FfiError {
    fn from(e: crate::geometry::io::IoError) -> Self {
        use crate::geometry::io::IoError as E;
        let status = match &e {
            E::Io { .. } => SHAPEMEND_ERR_IO,
            _ => SHAPEMEND_ERR_FORMAT,
        };
        Self::new(status, e.to_string())
    }
}

impl From<crate::geometry::mesh::MeshError> for FfiError {
    fn from(e: crate::geometry::mesh::MeshError) -> Self {
        Self::invalid(e.to_string())
    }
}

impl From<crate::restore::job::JobError> for FfiError {
    fn from(e: crate::restore::job::JobError) -> Self {
        use crate::model::decoder::DecoderError as D;
        use crate::restore::extract::ExtractError as X;
        use crate::restore::fit::OptimiseError as O;
        use crate::restore::job::JobError as E;
        let status = match &e {
            E::BadState(_) => SHAPEMEND_ERR_BAD_STATE,
            E::InvalidInput(_) => SHAPEMEND_ERR_INVALID_ARGUMENT,
            E::Cancelled | E::Optimise(O::Cancelled) | E::Extract(X::Cancelled) => {
                SHAPEMEND_CANCELLED
            }
            E::EmptyResult | E::Extract(X::Empty) => SHAPEMEND_ERR_EMPTY_RESULT,
            // Settings are checked when set, so these come from input the job was given: a part
            // this model lacks, samples it cannot use.
            E::Optimise(O::InvalidSamples(_) | O::InvalidConfig(_))
            | E::Optimise(O::Model(D::NoBreakNetwork(_) | D::NonFinitePoint(_)))
            | E::Extract(X::InvalidConfig(_)) => SHAPEMEND_ERR_INVALID_ARGUMENT,
            // A diverged fit or network yields no shape for this input and these settings (a
            // lower learning rate may help): nothing was produced, and nothing is broken.
            E::Optimise(O::Diverged(_)) | E::Extract(X::NonFiniteOccupancy { .. }) => {
                SHAPEMEND_ERR_EMPTY_RESULT
            }
            E::Extract(X::TooLarge { .. }) => SHAPEMEND_ERR_OUT_OF_MEMORY,
            // Codes, weights and meshes the library made itself that do not fit: a bug.
            E::Optimise(O::Model(_))
            | E::Extract(X::EvaluatorLength { .. } | X::InvalidMesh(_)) => SHAPEMEND_ERR_INTERNAL,
        };
        Self::new(status, e.to_string())
    }
}

impl From<crate::model::file::ModelFileError> for FfiError {
    fn from(e: crate::model::file::ModelFileError) -> Self {
        use crate::model::file::ModelFileError as E;
        let status = match &e {
            E::Io(_) => SHAPEMEND_ERR_IO,
            E::Format(_) => SHAPEMEND_ERR_FORMAT,
            E::Incompatible(_) => SHAPEMEND_ERR_MODEL_INCOMPATIBLE,
        };
        Self::new(status, e.to_string())
    }
}
