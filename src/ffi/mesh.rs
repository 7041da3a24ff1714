//! `shapemend_mesh`: a triangle mesh handle, passed as flat float xyz plus uint32 indices.

use std::path::Path;

use crate::geometry::io::{MeshFormat, read_mesh, write_mesh};
use crate::geometry::mesh::Mesh;

use super::guard::{borrow, c_path, check_out, guard, guard_void, write_out};
use super::status::{FfiError, SHAPEMEND_ERR_OUT_OF_MEMORY, shapemend_status};

/// Mesh format: chosen by the file extension.
pub const SHAPEMEND_FORMAT_AUTO: u32 = 0;
/// Mesh format: binary STL.
pub const SHAPEMEND_FORMAT_STL: u32 = 1;
/// Mesh format: Wavefront OBJ.
pub const SHAPEMEND_FORMAT_OBJ: u32 = 2;
/// Mesh format: PLY (written as binary little-endian).
pub const SHAPEMEND_FORMAT_PLY: u32 = 3;
/// Mesh format: OFF.
pub const SHAPEMEND_FORMAT_OFF: u32 = 4;
/// Mesh format: 3MF.
pub const SHAPEMEND_FORMAT_3MF: u32 = 5;

/// Largest vertex or index count accepted from a host, so a wrong size is an error, not an
/// allocation that aborts the process.
pub(crate) const MAX_ELEMENTS: usize = 1 << 28;

/// An opaque triangle mesh owned by the library.
#[allow(non_camel_case_types)]
pub struct shapemend_mesh {
    pub(crate) mesh: Mesh,
}

impl shapemend_mesh {
    /// Moves a mesh onto the heap as a handle for C.
    pub(crate) fn into_raw(mesh: Mesh) -> *mut shapemend_mesh {
        Box::into_raw(Box::new(shapemend_mesh { mesh }))
    }
}

/// The format for a C format code; `None` means "by extension".
fn format_from_code(code: u32) -> Result<Option<MeshFormat>, FfiError> {
    Ok(match code {
        SHAPEMEND_FORMAT_AUTO => None,
        SHAPEMEND_FORMAT_STL => Some(MeshFormat::Stl),
        SHAPEMEND_FORMAT_OBJ => Some(MeshFormat::Obj),
        SHAPEMEND_FORMAT_PLY => Some(MeshFormat::Ply),
        SHAPEMEND_FORMAT_OFF => Some(MeshFormat::Off),
        SHAPEMEND_FORMAT_3MF => Some(MeshFormat::ThreeMf),
        other => return Err(FfiError::invalid(format!("unknown mesh format {other}"))),
    })
}

/// Copies a host mesh given as arrays. `stride_bytes` is the distance between vertices (0 =
/// tightly packed, 12); `index_count` must be a non-zero multiple of 3. Coordinates must be
/// finite and indices in range.
///
/// # Safety
/// `xyz` holds `vertex_count` vertices at `stride_bytes` apart (each 3 floats); `indices` holds
/// `index_count` values; `out` is writable.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn shapemend_mesh_from_arrays(
    xyz: *const f32,
    vertex_count: usize,
    stride_bytes: usize,
    indices: *const u32,
    index_count: usize,
    out: *mut *mut shapemend_mesh,
) -> shapemend_status {
    guard(|| {
        check_out(out, "out")?;
        if xyz.is_null() {
            return Err(FfiError::null("xyz"));
        }
        if indices.is_null() {
            return Err(FfiError::null("indices"));
        }
        if vertex_count == 0 || index_count == 0 {
            return Err(FfiError::invalid(
                "vertex_count and index_count must be non-zero",
            ));
        }
        if index_count % 3 != 0 {
            return Err(FfiError::invalid(format!(
                "index_count {index_count} is not a multiple of 3"
            )));
        }
        if vertex_count > MAX_ELEMENTS || index_count > MAX_ELEMENTS {
            return Err(FfiError::new(
                SHAPEMEND_ERR_OUT_OF_MEMORY,
                format!("mesh larger than the limit of {MAX_ELEMENTS} vertices or indices"),
            ));
        }
        let stride = if stride_bytes == 0 { 12 } else { stride_bytes };
        if stride < 12 || stride % std::mem::align_of::<f32>() != 0 {
            return Err(FfiError::invalid(format!(
                "stride_bytes {stride_bytes} must be 0 or a multiple of 4 that is at least 12"
            )));
        }
        let positions = (0..vertex_count)
            .map(|v| {
                // SAFETY: the caller provides vertex_count vertices at `stride` bytes apart.
                let p = unsafe { xyz.cast::<u8>().add(v * stride).cast::<f32>() };
                // SAFETY: each vertex holds three floats.
                unsafe {
                    [
                        p.read_unaligned(),
                        p.add(1).read_unaligned(),
                        p.add(2).read_unaligned(),
                    ]
                }
            })
            .collect();
        // SAFETY: the caller provides index_count indices.
        let flat = unsafe { std::slice::from_raw_parts(indices, index_count) };
        let triangles = flat.chunks_exact(3).map(|t| [t[0], t[1], t[2]]).collect();
        let mesh = Mesh::new(positions, triangles)?;
        // SAFETY: checked non-NULL above.
        unsafe { write_out(out, shapemend_mesh::into_raw(mesh)) };
        Ok(())
    })
}

/// Reads a mesh file (STL, OBJ, PLY, OFF or 3MF, by extension).
///
/// # Safety
/// `path` is a NUL-terminated string; `out` is writable.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn shapemend_mesh_load(
    path: *const std::ffi::c_char,
    out: *mut *mut shapemend_mesh,
) -> shapemend_status {
    guard(|| {
        check_out(out, "out")?;
        // SAFETY: per the function's contract.
        let path = unsafe { c_path(path, "path") }?;
        let mesh = read_mesh(Path::new(path))?;
        // SAFETY: checked non-NULL above.
        unsafe { write_out(out, shapemend_mesh::into_raw(mesh)) };
        Ok(())
    })
}

/// Borrows the vertex coordinates (`3 * vertex_count` floats), valid until the mesh is freed.
///
/// # Safety
/// `m` is NULL or a live mesh; `xyz` and `vertex_count` are writable.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn shapemend_mesh_vertices(
    m: *const shapemend_mesh,
    xyz: *mut *const f32,
    vertex_count: *mut usize,
) -> shapemend_status {
    guard(|| {
        // SAFETY: per the function's contract.
        let m = unsafe { borrow(m, "m") }?;
        check_out(xyz, "xyz")?;
        check_out(vertex_count, "vertex_count")?;
        // SAFETY: both checked non-NULL.
        unsafe {
            write_out(xyz, m.mesh.flat_positions().as_ptr());
            write_out(vertex_count, m.mesh.positions.len());
        }
        Ok(())
    })
}

/// Borrows the triangle indices (`index_count` values, a multiple of 3), valid until the mesh is
/// freed.
///
/// # Safety
/// `m` is NULL or a live mesh; `indices` and `index_count` are writable.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn shapemend_mesh_indices(
    m: *const shapemend_mesh,
    indices: *mut *const u32,
    index_count: *mut usize,
) -> shapemend_status {
    guard(|| {
        // SAFETY: per the function's contract.
        let m = unsafe { borrow(m, "m") }?;
        check_out(indices, "indices")?;
        check_out(index_count, "index_count")?;
        // SAFETY: both checked non-NULL.
        unsafe {
            write_out(indices, m.mesh.flat_indices().as_ptr());
            write_out(index_count, m.mesh.flat_indices().len());
        }
        Ok(())
    })
}

/// Writes the mesh to `path` in `format` (`SHAPEMEND_FORMAT_*`; AUTO = by extension).
///
/// # Safety
/// `m` is NULL or a live mesh; `path` is a NUL-terminated string.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn shapemend_mesh_save(
    m: *const shapemend_mesh,
    path: *const std::ffi::c_char,
    format: u32,
) -> shapemend_status {
    guard(|| {
        // SAFETY: per the function's contract.
        let m = unsafe { borrow(m, "m") }?;
        // SAFETY: per the function's contract.
        let path = unsafe { c_path(path, "path") }?;
        let format = format_from_code(format)?;
        write_mesh(&m.mesh, Path::new(path), format)?;
        Ok(())
    })
}

/// Frees a mesh; NULL is a no-op.
///
/// # Safety
/// `m` is NULL or a mesh from this library not yet freed.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn shapemend_mesh_free(m: *mut shapemend_mesh) {
    guard_void(|| {
        if !m.is_null() {
            // SAFETY: created by Box::into_raw in this module and not yet freed.
            drop(unsafe { Box::from_raw(m) });
        }
    })
}
