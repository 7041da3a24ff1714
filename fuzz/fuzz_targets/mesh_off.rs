//! Fuzzes bytes of a off file, as `shapemend_mesh_load` reads them, then what the C API does with the mesh.
#![no_main]

use shapemend::geometry::io::MeshFormat;
use shapemend_fuzz::Target;

libfuzzer_sys::fuzz_target!(|data: &[u8]| Target::Mesh(MeshFormat::Off).run(data));
