//! `shapemend_model`: a loaded, immutable model shared by any number of jobs and threads.

use std::ffi::{CString, c_char};
use std::sync::Arc;

use burn::prelude::Device;

use crate::model::decoder::ShapeDecoder;
use crate::model::file::{ModelFile, RestoreDefaults};

use super::guard::{c_path, check_out, guard, guard_void, write_out};
use super::status::{FfiError, SHAPEMEND_ERR_IO, SHAPEMEND_ERR_OUT_OF_MEMORY, shapemend_status};

/// Largest model file accepted: the paper's network is a few megabytes, so a larger size is a
/// wrong file or a wrong length, refused before anything is read or allocated.
pub(crate) const MAX_MODEL_BYTES: u64 = 1 << 30;

// `const shapemend_model *` is used from many threads at once (C_API.md), and jobs on other
// threads keep the networks alive: both need a `Send + Sync` decoder.
const _: () = {
    const fn send_and_sync<T: Send + Sync>() {}
    send_and_sync::<ShapeDecoder>();
};

/// An opaque trained model. Jobs hold the networks by reference count, so a model freed while
/// jobs made from it live stays usable by them.
#[allow(non_camel_case_types)]
pub struct shapemend_model {
    pub(crate) decoder: Arc<ShapeDecoder>,
    /// The restore settings the file recommends, applied to each job's options.
    pub(crate) restore_defaults: RestoreDefaults,
    /// F's longest side in the frame the model was trained in.
    pub(crate) frame_side: f32,
    class_name: CString,
}

impl shapemend_model {
    /// The handle of a loaded model file.
    fn from_file(file: ModelFile) -> Self {
        // A JSON string may hold U+0000; C sees the name up to it.
        let name = file.header().class_name.as_bytes();
        let name = name.split(|&b| b == 0).next().unwrap_or_default();
        let class_name = CString::new(name).unwrap_or_default();
        Self {
            restore_defaults: file.header().restore_defaults,
            frame_side: file.frame_side(),
            decoder: Arc::new(file.into_decoder()),
            class_name,
        }
    }
}

fn too_large(len: u64) -> FfiError {
    FfiError::new(
        SHAPEMEND_ERR_OUT_OF_MEMORY,
        format!("a model of {len} bytes exceeds the limit of {MAX_MODEL_BYTES} bytes"),
    )
}

/// Loads a model file (`.smm`): missing or unreadable is `SHAPEMEND_ERR_IO`, corrupt
/// `SHAPEMEND_ERR_FORMAT`, another format version or architecture `..._MODEL_INCOMPATIBLE`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn shapemend_model_load(
    path: *const c_char,
    out: *mut *mut shapemend_model,
) -> shapemend_status {
    guard(|| {
        check_out(out, "out")?;
        // SAFETY: per the function's contract.
        let path = unsafe { c_path(path, "path") }?;
        let io_error =
            |e: std::io::Error| FfiError::new(SHAPEMEND_ERR_IO, format!("model file {path}: {e}"));
        let len = std::fs::metadata(path).map_err(io_error)?.len();
        if len > MAX_MODEL_BYTES {
            return Err(too_large(len));
        }
        let bytes = std::fs::read(path).map_err(io_error)?;
        let file = ModelFile::load_from_bytes(&bytes, &Device::flex())?;
        let handle = Box::into_raw(Box::new(shapemend_model::from_file(file)));
        // SAFETY: checked non-NULL above.
        unsafe { write_out(out, handle) };
        Ok(())
    })
}

/// Loads a model from the `len` bytes of a model file in memory (copied during the call);
/// errors as `shapemend_model_load`, without I/O.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn shapemend_model_load_from_memory(
    data: *const u8,
    len: usize,
    out: *mut *mut shapemend_model,
) -> shapemend_status {
    guard(|| {
        check_out(out, "out")?;
        if data.is_null() {
            return Err(FfiError::null("data"));
        }
        if len as u64 > MAX_MODEL_BYTES {
            return Err(too_large(len as u64));
        }
        // SAFETY: the caller provides `len` readable bytes at `data`.
        let bytes = unsafe { std::slice::from_raw_parts(data, len) };
        let file = ModelFile::load_from_bytes(bytes, &Device::flex())?;
        let handle = Box::into_raw(Box::new(shapemend_model::from_file(file)));
        // SAFETY: checked non-NULL above.
        unsafe { write_out(out, handle) };
        Ok(())
    })
}

/// The class the model was trained on, e.g. "mug" (borrowed until the model is freed); NULL
/// for a NULL model.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn shapemend_model_class_name(m: *const shapemend_model) -> *const c_char {
    // SAFETY: per the function's contract.
    match unsafe { m.as_ref() } {
        Some(model) => model.class_name.as_ptr(),
        None => std::ptr::null(),
    }
}

/// Frees a model handle; jobs made from it stay usable.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn shapemend_model_free(m: *mut shapemend_model) {
    guard_void(|| {
        if !m.is_null() {
            // SAFETY: created by Box::into_raw in this module and not yet freed.
            drop(unsafe { Box::from_raw(m) });
        }
    })
}

/// Test models: the tiny network trained once per test process, as model-file bytes.
#[cfg(test)]
pub(crate) mod test_support {
    use crate::model::file::{ModelFile, TrainingSummary};
    use crate::train::test_support::trained_tiny;
    use std::sync::OnceLock;

    /// The bytes of a model file holding the tiny test model, class "sphere".
    pub(crate) fn tiny_model_bytes() -> &'static [u8] {
        static BYTES: OnceLock<Vec<u8>> = OnceLock::new();
        BYTES.get_or_init(|| {
            let (decoder, _) = trained_tiny();
            ModelFile::new(decoder.clone(), "sphere", 1.0, TrainingSummary::default())
                .save_to_bytes()
                .expect("the tiny model serialises")
        })
    }
}

#[cfg(test)]
mod tests {
    use super::test_support::tiny_model_bytes;
    use super::*;
    use crate::ffi::status::*;
    use std::ffi::{CStr, CString};
    use std::ptr::{null, null_mut};

    fn from_memory(bytes: &[u8]) -> (shapemend_status, *mut shapemend_model) {
        let sentinel = 0x40 as *mut shapemend_model;
        let mut out = sentinel;
        let status =
            unsafe { shapemend_model_load_from_memory(bytes.as_ptr(), bytes.len(), &mut out) };
        if status != SHAPEMEND_OK {
            assert_eq!(out, sentinel, "output written on failure");
        }
        (status, out)
    }

    /// `bytes` with its trailing checksum recomputed, so only the change made is wrong.
    fn resealed(mut bytes: Vec<u8>) -> Vec<u8> {
        let body = bytes.len() - 4;
        let checksum = crc32fast::hash(&bytes[..body]);
        bytes[body..].copy_from_slice(&checksum.to_le_bytes());
        bytes
    }

    #[test]
    fn a_model_loads_from_memory_and_file_and_names_its_class() {
        let bytes = tiny_model_bytes();
        let (status, model) = from_memory(bytes);
        assert_eq!(status, SHAPEMEND_OK);
        let name = unsafe { CStr::from_ptr(shapemend_model_class_name(model)) };
        assert_eq!(name.to_str().unwrap(), "sphere");
        unsafe { shapemend_model_free(model) };

        let path =
            std::env::temp_dir().join(format!("shapemend-ffi-model-{}.smm", std::process::id()));
        std::fs::write(&path, bytes).unwrap();
        let c_path = CString::new(path.to_str().unwrap()).unwrap();
        let mut model = null_mut();
        assert_eq!(
            unsafe { shapemend_model_load(c_path.as_ptr(), &mut model) },
            SHAPEMEND_OK
        );
        assert!(!model.is_null());
        unsafe { shapemend_model_free(model) };
        std::fs::remove_file(&path).ok();

        assert!(unsafe { shapemend_model_class_name(null()) }.is_null());
        unsafe { shapemend_model_free(null_mut()) };
    }

    #[test]
    fn damaged_and_foreign_models_get_their_codes() {
        let bytes = tiny_model_bytes();
        assert_eq!(
            from_memory(&bytes[..bytes.len() / 2]).0,
            SHAPEMEND_ERR_FORMAT
        );
        assert_eq!(from_memory(&bytes[..3]).0, SHAPEMEND_ERR_FORMAT);
        assert_eq!(from_memory(b"not a model at all").0, SHAPEMEND_ERR_FORMAT);
        let mut flipped = bytes.to_vec();
        let middle = flipped.len() / 2;
        flipped[middle] ^= 0x55;
        assert_eq!(from_memory(&flipped).0, SHAPEMEND_ERR_FORMAT);

        let mut newer = bytes.to_vec();
        newer[8..12].copy_from_slice(&99u32.to_le_bytes());
        assert_eq!(from_memory(&newer).0, SHAPEMEND_ERR_MODEL_INCOMPATIBLE);

        // Another architecture: the header declares a wider network than the weights hold.
        let header_len = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
        let header = std::str::from_utf8(&bytes[16..16 + header_len]).unwrap();
        let width = header.find("\"width\":").expect("the header names a width") + 8;
        assert!(header.as_bytes()[width].is_ascii_digit());
        let mut wider = bytes.to_vec();
        // Same length: only the leading digit changes, so the file stays well formed.
        let lead = &mut wider[16 + width];
        *lead = if *lead == b'9' { b'8' } else { *lead + 1 };
        assert_eq!(
            from_memory(&resealed(wider)).0,
            SHAPEMEND_ERR_MODEL_INCOMPATIBLE
        );

        let mut out = null_mut();
        assert_eq!(
            unsafe { shapemend_model_load_from_memory(null(), 10, &mut out) },
            SHAPEMEND_ERR_NULL_ARGUMENT
        );
        assert_eq!(
            unsafe { shapemend_model_load_from_memory(bytes.as_ptr(), bytes.len(), null_mut()) },
            SHAPEMEND_ERR_NULL_ARGUMENT
        );
        // The length is checked before the bytes are touched.
        assert_eq!(
            unsafe { shapemend_model_load_from_memory(bytes.as_ptr(), usize::MAX, &mut out) },
            SHAPEMEND_ERR_OUT_OF_MEMORY
        );
        let missing = CString::new("/nonexistent/shapemend/model.smm").unwrap();
        assert_eq!(
            unsafe { shapemend_model_load(missing.as_ptr(), &mut out) },
            SHAPEMEND_ERR_IO
        );
        assert_eq!(
            unsafe { shapemend_model_load(null(), &mut out) },
            SHAPEMEND_ERR_NULL_ARGUMENT
        );
        let not_utf8 = [0xc3u8, 0x28, 0];
        assert_eq!(
            unsafe { shapemend_model_load(not_utf8.as_ptr().cast(), &mut out) },
            SHAPEMEND_ERR_INVALID_ARGUMENT
        );
        assert!(out.is_null());
    }
}
