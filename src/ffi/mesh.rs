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

/// Copies a host mesh: `vertex_count` vertices of 3 floats `stride_bytes` apart (0: packed)
/// and `index_count` indices, a non-zero multiple of 3, each below `vertex_count`.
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
        if !index_count.is_multiple_of(3) {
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
        if stride < 12 || !stride.is_multiple_of(std::mem::align_of::<f32>()) {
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

/// Reads a mesh file: STL, OBJ, PLY, OFF or 3MF, chosen by the extension.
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

/// Borrows the `3 * vertex_count` vertex coordinates, valid until the mesh is freed.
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

/// Borrows the `index_count` triangle indices (a multiple of 3), valid until the mesh is freed.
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

/// Writes the mesh to `path` in `format` (`SHAPEMEND_FORMAT_*`; AUTO: by the extension).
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

/// Frees a mesh.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn shapemend_mesh_free(m: *mut shapemend_mesh) {
    guard_void(|| {
        if !m.is_null() {
            // SAFETY: created by Box::into_raw in this module and not yet freed.
            drop(unsafe { Box::from_raw(m) });
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ffi::status::*;
    use std::ffi::CString;
    use std::ptr::{null, null_mut};

    const XYZ: [f32; 12] = [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
    const TETRA: [u32; 12] = [0, 2, 1, 0, 1, 3, 0, 3, 2, 1, 2, 3];

    fn from_arrays(
        xyz: &[f32],
        stride: usize,
        indices: &[u32],
    ) -> (shapemend_status, *mut shapemend_mesh) {
        let mut out = null_mut();
        let bytes_per_vertex = if stride == 0 { 12 } else { stride };
        let count = xyz.len() * 4 / bytes_per_vertex;
        let status = unsafe {
            shapemend_mesh_from_arrays(
                xyz.as_ptr(),
                count,
                stride,
                indices.as_ptr(),
                indices.len(),
                &mut out,
            )
        };
        (status, out)
    }

    #[test]
    fn arrays_round_trip_with_and_without_stride() {
        let (status, mesh) = from_arrays(&XYZ, 0, &TETRA);
        assert_eq!(status, SHAPEMEND_OK);
        let (mut xyz, mut n) = (null(), 0usize);
        assert_eq!(
            unsafe { shapemend_mesh_vertices(mesh, &mut xyz, &mut n) },
            SHAPEMEND_OK
        );
        assert_eq!(unsafe { std::slice::from_raw_parts(xyz, 3 * n) }, &XYZ);
        let (mut idx, mut k) = (null(), 0usize);
        assert_eq!(
            unsafe { shapemend_mesh_indices(mesh, &mut idx, &mut k) },
            SHAPEMEND_OK
        );
        assert_eq!(unsafe { std::slice::from_raw_parts(idx, k) }, &TETRA);
        unsafe { shapemend_mesh_free(mesh) };

        // The same vertices interleaved with a colour (stride 24 bytes).
        let padded: Vec<f32> = XYZ
            .chunks(3)
            .flat_map(|p| [p[0], p[1], p[2], 9.0, 9.0, 9.0])
            .collect();
        let (status, mesh) = from_arrays(&padded, 24, &TETRA);
        assert_eq!(status, SHAPEMEND_OK);
        let m = unsafe { &*mesh };
        assert_eq!(m.mesh.flat_positions(), &XYZ);
        unsafe { shapemend_mesh_free(mesh) };
    }

    #[test]
    fn bad_arrays_are_rejected_and_outputs_untouched() {
        let mut nan = XYZ;
        nan[4] = f32::NAN;
        for (xyz, indices, want) in [
            (&nan[..], &TETRA[..], SHAPEMEND_ERR_INVALID_ARGUMENT),
            (&XYZ[..], &[0, 1, 4][..], SHAPEMEND_ERR_INVALID_ARGUMENT),
            (&XYZ[..], &[0, 1][..], SHAPEMEND_ERR_INVALID_ARGUMENT),
        ] {
            let sentinel = 0x1234 as *mut shapemend_mesh;
            let mut out = sentinel;
            let status = unsafe {
                shapemend_mesh_from_arrays(
                    xyz.as_ptr(),
                    4,
                    0,
                    indices.as_ptr(),
                    indices.len(),
                    &mut out,
                )
            };
            assert_eq!(status, want);
            assert_eq!(out, sentinel, "output written on failure");
        }
        let mut out = null_mut();
        let status =
            unsafe { shapemend_mesh_from_arrays(null(), 4, 0, TETRA.as_ptr(), 12, &mut out) };
        assert_eq!(status, SHAPEMEND_ERR_NULL_ARGUMENT);
        let status =
            unsafe { shapemend_mesh_from_arrays(XYZ.as_ptr(), 4, 8, TETRA.as_ptr(), 12, &mut out) };
        assert_eq!(status, SHAPEMEND_ERR_INVALID_ARGUMENT);
        let status = unsafe {
            shapemend_mesh_from_arrays(
                XYZ.as_ptr(),
                usize::MAX / 2,
                0,
                TETRA.as_ptr(),
                12,
                &mut out,
            )
        };
        assert_eq!(status, SHAPEMEND_ERR_OUT_OF_MEMORY);
        let status = unsafe {
            shapemend_mesh_from_arrays(XYZ.as_ptr(), 4, 0, TETRA.as_ptr(), 12, null_mut())
        };
        assert_eq!(status, SHAPEMEND_ERR_NULL_ARGUMENT);
        unsafe { shapemend_mesh_free(null_mut()) };
    }

    #[test]
    fn save_and_load_through_the_c_api() {
        let (_, mesh) = from_arrays(&XYZ, 0, &TETRA);
        let dir = std::env::temp_dir().join(format!("shapemend-ffi-mesh-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        for (name, format) in [
            ("a.stl", SHAPEMEND_FORMAT_AUTO),
            ("b.bin", SHAPEMEND_FORMAT_PLY),
            ("c.3mf", SHAPEMEND_FORMAT_3MF),
        ] {
            let path = CString::new(dir.join(name).to_str().unwrap()).unwrap();
            assert_eq!(
                unsafe { shapemend_mesh_save(mesh, path.as_ptr(), format) },
                SHAPEMEND_OK,
                "{name}"
            );
        }
        let path = CString::new(dir.join("a.stl").to_str().unwrap()).unwrap();
        let mut loaded = null_mut();
        assert_eq!(
            unsafe { shapemend_mesh_load(path.as_ptr(), &mut loaded) },
            SHAPEMEND_OK
        );
        assert_eq!(unsafe { &*loaded }.mesh.triangles.len(), 4);
        unsafe { shapemend_mesh_free(loaded) };

        let missing = CString::new(dir.join("missing.stl").to_str().unwrap()).unwrap();
        assert_eq!(
            unsafe { shapemend_mesh_load(missing.as_ptr(), &mut loaded) },
            SHAPEMEND_ERR_IO
        );
        let garbage = dir.join("garbage.off");
        std::fs::write(&garbage, b"OFF\n3 1 0\n0 0 0\n").unwrap();
        let garbage = CString::new(garbage.to_str().unwrap()).unwrap();
        assert_eq!(
            unsafe { shapemend_mesh_load(garbage.as_ptr(), &mut loaded) },
            SHAPEMEND_ERR_FORMAT
        );
        let path = CString::new(dir.join("d.stl").to_str().unwrap()).unwrap();
        assert_eq!(
            unsafe { shapemend_mesh_save(mesh, path.as_ptr(), 77) },
            SHAPEMEND_ERR_INVALID_ARGUMENT
        );
        let not_utf8 = [0xffu8, 0xfe, 0];
        assert_eq!(
            unsafe { shapemend_mesh_load(not_utf8.as_ptr().cast(), &mut loaded) },
            SHAPEMEND_ERR_INVALID_ARGUMENT
        );
        unsafe { shapemend_mesh_free(mesh) };
        std::fs::remove_dir_all(&dir).ok();
    }
}
