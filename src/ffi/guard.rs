//! The single guard every export goes through: NULL checks, panic catching, the thread-local
//! last-error message, and writing outputs only on success.

use std::cell::RefCell;
use std::ffi::{CStr, c_char};
use std::panic::{AssertUnwindSafe, catch_unwind};

use super::status::{FfiError, SHAPEMEND_ERR_INTERNAL, SHAPEMEND_OK, shapemend_status};

thread_local! {
    static LAST_ERROR: RefCell<String> = const { RefCell::new(String::new()) };
}

fn set_last_error(message: &str) {
    LAST_ERROR.with(|e| {
        let mut e = e.borrow_mut();
        e.clear();
        e.push_str(message);
    });
}

/// Runs `body`, turning its error or a panic into a status code and the thread's last message.
/// Every fallible export is written as `guard(|| { ... })`.
pub(crate) fn guard(body: impl FnOnce() -> Result<(), FfiError>) -> shapemend_status {
    match catch_unwind(AssertUnwindSafe(body)) {
        Ok(Ok(())) => SHAPEMEND_OK,
        Ok(Err(e)) => {
            set_last_error(&e.message);
            e.status
        }
        Err(panic) => {
            let what = panic
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| panic.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "unknown panic".into());
            set_last_error(&format!("internal error (caught panic): {what}"));
            SHAPEMEND_ERR_INTERNAL
        }
    }
}

/// Runs `body` for an export that returns no status (the `_free` functions, cancel): a panic is
/// caught and recorded, never unwound into C.
pub(crate) fn guard_void(body: impl FnOnce()) {
    let _ = guard(|| {
        body();
        Ok(())
    });
}

/// A shared reference from a possibly NULL pointer.
///
/// # Safety
/// `ptr` is NULL or points to a live `T` that nobody mutates for `'a`.
pub(crate) unsafe fn borrow<'a, T>(ptr: *const T, name: &str) -> Result<&'a T, FfiError> {
    // SAFETY: the caller guarantees a NULL or valid pointer.
    unsafe { ptr.as_ref() }.ok_or_else(|| FfiError::null(name))
}

/// Checks that an out-parameter is not NULL before any work is done.
pub(crate) fn check_out<T>(out: *mut T, name: &str) -> Result<(), FfiError> {
    if out.is_null() {
        Err(FfiError::null(name))
    } else {
        Ok(())
    }
}

/// Writes `value` to a checked out-parameter; called last, so outputs change only on success.
///
/// # Safety
/// `out` was checked non-NULL by [`check_out`] and is valid for writes.
pub(crate) unsafe fn write_out<T>(out: *mut T, value: T) {
    // SAFETY: checked non-NULL; the caller guarantees it is writable.
    unsafe { out.write(value) }
}

/// A UTF-8 path from a C string.
///
/// # Safety
/// `ptr` is NULL or a NUL-terminated string.
pub(crate) unsafe fn c_path<'a>(ptr: *const c_char, name: &str) -> Result<&'a str, FfiError> {
    if ptr.is_null() {
        return Err(FfiError::null(name));
    }
    // SAFETY: non-NULL and NUL-terminated per the caller.
    unsafe { CStr::from_ptr(ptr) }
        .to_str()
        .map_err(|_| FfiError::invalid(format!("{name} is not valid UTF-8")))
}

/// Copies the calling thread's last error message into `buf` (truncated to `cap`, NUL-
/// terminated) and returns its full length without the NUL, 0 if none; NULL `buf` or `cap` 0:
/// length only.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn shapemend_last_error_message(buf: *mut c_char, cap: usize) -> usize {
    catch_unwind(AssertUnwindSafe(|| {
        LAST_ERROR.with(|e| {
            let e = e.borrow();
            let bytes = e.as_bytes();
            if !buf.is_null() && cap > 0 {
                let n = bytes.len().min(cap - 1);
                // SAFETY: `buf` holds `cap` bytes and n + 1 <= cap.
                unsafe {
                    std::ptr::copy_nonoverlapping(bytes.as_ptr(), buf.cast::<u8>(), n);
                    *buf.add(n) = 0;
                }
            }
            bytes.len()
        })
    }))
    .unwrap_or(0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ffi::status::*;

    fn last_error() -> String {
        let mut buf = [0 as c_char; 256];
        let n = unsafe { shapemend_last_error_message(buf.as_mut_ptr(), buf.len()) };
        let s = unsafe { CStr::from_ptr(buf.as_ptr()) }
            .to_str()
            .unwrap()
            .to_string();
        assert_eq!(n, s.len());
        s
    }

    #[test]
    fn panics_become_internal_errors() {
        let status = guard(|| panic!("boom"));
        assert_eq!(status, SHAPEMEND_ERR_INTERNAL);
        assert!(last_error().contains("boom"));
    }

    #[test]
    fn errors_set_the_message_and_truncate() {
        assert_eq!(
            guard(|| Err(FfiError::invalid("bad value 42"))),
            SHAPEMEND_ERR_INVALID_ARGUMENT
        );
        assert_eq!(last_error(), "bad value 42");
        let mut small = [0 as c_char; 4];
        let n = unsafe { shapemend_last_error_message(small.as_mut_ptr(), small.len()) };
        assert_eq!(n, 12);
        assert_eq!(unsafe { CStr::from_ptr(small.as_ptr()) }.to_bytes(), b"bad");
        assert_eq!(
            unsafe { shapemend_last_error_message(std::ptr::null_mut(), 0) },
            12
        );
    }

    #[test]
    fn status_strings_are_static_and_total() {
        for s in 0..=10 {
            let text = unsafe { CStr::from_ptr(shapemend_status_str(s)) };
            assert_ne!(text.to_str().unwrap(), "unknown status");
        }
        let unknown = unsafe { CStr::from_ptr(shapemend_status_str(99)) };
        assert_eq!(unknown.to_str().unwrap(), "unknown status");
    }
}
