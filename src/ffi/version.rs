//! Library and ABI versions.

use std::ffi::c_char;

/// ABI major version: changes only with incompatible changes to the C API.
pub const SHAPEMEND_ABI_VERSION_MAJOR: u32 = 0;
/// ABI minor version: grows when functions, keys or codes are added.
pub const SHAPEMEND_ABI_VERSION_MINOR: u32 = 5;
/// `(major << 16) | minor` of the header the host compiled against.
pub const SHAPEMEND_ABI_VERSION: u32 =
    (SHAPEMEND_ABI_VERSION_MAJOR << 16) | SHAPEMEND_ABI_VERSION_MINOR;

/// `(major << 16) | minor` of the loaded library; compare with `SHAPEMEND_ABI_VERSION`.
#[unsafe(no_mangle)]
pub extern "C" fn shapemend_abi_version() -> u32 {
    SHAPEMEND_ABI_VERSION
}

/// The library version, e.g. "0.1.0" (static, NUL-terminated).
#[unsafe(no_mangle)]
pub extern "C" fn shapemend_version_string() -> *const c_char {
    concat!(env!("CARGO_PKG_VERSION"), "\0").as_ptr().cast()
}
