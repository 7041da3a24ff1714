//! What every fuzz target runs: the loaders a C host reaches, followed by what the C API does
//! with what they return.
//!
//! The same functions run every kept input in `tests/fuzz_corpus.rs` (which includes this file
//! by path), so this file may use only `std` and the main package's own dependencies.
//!
//! Errors are the expected outcome for most inputs. What must never happen is a panic, an
//! abort (a huge allocation, a stack overflow), a hang, or a result that breaks a promise the
//! C API makes to its host; the checks below turn a broken promise into a panic, which
//! libFuzzer reports as a crash.

use std::ffi::CStr;
use std::io::{Cursor, Write};
use std::ptr::null_mut;
use std::sync::OnceLock;

use burn::prelude::Device;
use glam::Vec3;
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;
use shapemend::ffi::guard::shapemend_last_error_message;
use shapemend::ffi::mesh::{
    shapemend_mesh, shapemend_mesh_free, shapemend_mesh_from_arrays, shapemend_mesh_indices,
    shapemend_mesh_vertices,
};
use shapemend::ffi::model::{
    shapemend_model, shapemend_model_class_name, shapemend_model_free,
    shapemend_model_load_from_memory,
};
use shapemend::ffi::status::{
    SHAPEMEND_ERR_FORMAT, SHAPEMEND_ERR_MODEL_INCOMPATIBLE, SHAPEMEND_ERR_OUT_OF_MEMORY,
    SHAPEMEND_OK,
};
use shapemend::geometry::io::{IoError, MeshFormat, read_mesh_bytes, write_mesh_bytes};
use shapemend::geometry::mesh::Mesh;
use shapemend::geometry::transform::UpAxis;
use shapemend::model::decoder::{DecoderConfig, Latents, Part, ShapeDecoder, ShapeDecoderConfig};
use shapemend::model::file::ModelFile;
use shapemend::restore::job::{RestoreJob, RestoreOptions};
use zip::CompressionMethod;
use zip::write::SimpleFileOptions;

#[path = "api_sequence.rs"]
mod api_sequence;
pub use api_sequence::{api_sequence, stages_completed};

/// The fuzz targets, by the name of their corpus folder, and the format each reads.
pub const TARGETS: [(&str, Target); 7] = [
    ("model_bytes", Target::Model),
    ("mesh_stl", Target::Mesh(MeshFormat::Stl)),
    ("mesh_obj", Target::Mesh(MeshFormat::Obj)),
    ("mesh_ply", Target::Mesh(MeshFormat::Ply)),
    ("mesh_off", Target::Mesh(MeshFormat::Off)),
    ("mesh_3mf", Target::Mesh(MeshFormat::ThreeMf)),
    ("api_sequence", Target::ApiSequence),
];

/// What a fuzz target feeds its bytes to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Target {
    /// A model file, as `shapemend_model_load_from_memory` gets it.
    Model,
    /// A mesh file in one format, as `shapemend_mesh_load` reads it.
    Mesh(MeshFormat),
    /// A program of C API calls ([`api_sequence`]).
    ApiSequence,
}

impl Target {
    /// Runs one input through the target's code path.
    pub fn run(self, data: &[u8]) {
        match self {
            Target::Model => model_bytes(data),
            Target::ApiSequence => api_sequence(data),
            Target::Mesh(MeshFormat::ThreeMf) => {
                mesh_bytes(data, MeshFormat::ThreeMf);
                if let Some(package) = threemf_package(data) {
                    mesh_bytes(&package, MeshFormat::ThreeMf);
                }
            }
            Target::Mesh(format) => mesh_bytes(data, format),
        }
    }

    /// Whether the target's loader accepts `data` as it stands (a 3MF target: as a package or
    /// as the XML of one). Seeds must, or the fuzzer would start from inputs the parser
    /// rejects at once.
    pub fn accepts(self, data: &[u8]) -> bool {
        match self {
            Target::Model => ModelFile::load_from_bytes(data, &Device::flex()).is_ok(),
            // Every byte string is a program.
            Target::ApiSequence => true,
            Target::Mesh(MeshFormat::ThreeMf) => {
                read_mesh_bytes(data, MeshFormat::ThreeMf).is_ok()
                    || threemf_package(data)
                        .is_some_and(|p| read_mesh_bytes(&p, MeshFormat::ThreeMf).is_ok())
            }
            Target::Mesh(format) => read_mesh_bytes(data, format).is_ok(),
        }
    }
}

/// Points at which a loaded model is evaluated: the domain's centre, a corner and a point
/// outside it, so every layer runs on ordinary and on large inputs.
const PROBE_POINTS: [[f32; 3]; 3] = [[0.0, 0.0, 0.0], [0.5, -0.5, 0.5], [3.0, 2.0, -4.0]];

/// One input in this many gets the 3MF round trip in the non-3MF targets.
const THREEMF_ROUND_TRIP_SHARE: usize = 8;

/// Where 3MF packages keep their model (any name ending in `.model` is read).
const THREEMF_MODEL_PART: &str = "3D/3dmodel.model";

/// Samples drawn from a loaded mesh for the restore job: enough to run the uniform and the
/// near-surface sampling and the winding numbers, few enough to keep executions fast.
const JOB_SAMPLE_COUNT: usize = 64;

/// A model file, first as given and then with its trailing checksum recomputed: random bytes
/// almost never carry a valid CRC-32, and without the second load every mutation would stop at
/// the checksum, leaving the header and tensor parsing unexplored.
pub fn model_bytes(data: &[u8]) {
    load_model_as_c_does(data);
    if let Some(resealed) = resealed(data) {
        load_model_as_c_does(&resealed);
    }
}

/// `data` with its last four bytes replaced by the CRC-32 of the rest, if it is long enough to
/// have a checksum after the magic and version.
pub fn resealed(data: &[u8]) -> Option<Vec<u8>> {
    if data.len() < 16 {
        return None;
    }
    let mut bytes = data.to_vec();
    let body = bytes.len() - 4;
    let checksum = crc32fast::hash(&bytes[..body]);
    bytes[body..].copy_from_slice(&checksum.to_le_bytes());
    Some(bytes)
}

/// `shapemend_model_load_from_memory`, the class name query and a first evaluation of the
/// networks, checking the C API's promises on the way.
fn load_model_as_c_does(bytes: &[u8]) {
    let untouched = null_mut::<shapemend_model>();
    let mut model = untouched;
    // SAFETY: `bytes` is a live slice and `model` a writable pointer.
    let status =
        unsafe { shapemend_model_load_from_memory(bytes.as_ptr(), bytes.len(), &mut model) };
    if status != SHAPEMEND_OK {
        assert_eq!(
            model, untouched,
            "output written on failure (status {status})"
        );
        let message = last_error_message();
        assert!(
            [
                SHAPEMEND_ERR_FORMAT,
                SHAPEMEND_ERR_MODEL_INCOMPATIBLE,
                SHAPEMEND_ERR_OUT_OF_MEMORY
            ]
            .contains(&status),
            "loading model bytes gave status {status}: {message}"
        );
        assert!(!message.is_empty(), "status {status} without a message");
        return;
    }
    assert!(!model.is_null(), "success without a model");
    // SAFETY: `model` is a live model; the name is valid until it is freed.
    let name = unsafe { shapemend_model_class_name(model) };
    assert!(!name.is_null(), "a loaded model has no class name");
    // SAFETY: the library returns a NUL-terminated string.
    let name = unsafe { CStr::from_ptr(name) }.to_bytes().to_vec();
    // SAFETY: created above, freed once.
    unsafe { shapemend_model_free(model) };

    // The C handle hides the networks; the Rust loader must agree with it and gives them.
    let file = ModelFile::load_from_bytes(bytes, &Device::flex())
        .expect("the Rust loader refuses bytes the C loader accepted");
    let header = file.header();
    assert!(
        header.class_name.as_bytes().starts_with(&name),
        "the C class name is not the header's"
    );
    evaluate(file.decoder(), &header.architecture);
    // A loaded model must save to a file that loads again as the same model.
    let saved = file.save_to_bytes().expect("a loaded model saves");
    let again = ModelFile::load_from_bytes(&saved, &Device::flex())
        .expect("a saved model does not load again");
    assert_eq!(again.header().architecture, header.architecture);
    assert_eq!(again.header().class_name, header.class_name);
    assert_eq!(
        again.decoder().named_tensors(),
        file.decoder().named_tensors(),
        "the weights changed on a save and load"
    );
}

/// A 3MF package whose one model part holds `xml`: ZIP checksums stop almost every mutation of
/// a packaged file before the XML, so the 3MF target also feeds its bytes in as the XML itself.
pub fn threemf_package(xml: &[u8]) -> Option<Vec<u8>> {
    let mut zip = zip::ZipWriter::new(Cursor::new(Vec::new()));
    let stored = SimpleFileOptions::default().compression_method(CompressionMethod::Stored);
    zip.start_file(THREEMF_MODEL_PART, stored).ok()?;
    zip.write_all(xml).ok()?;
    Some(zip.finish().ok()?.into_inner())
}

/// Runs the networks at [`PROBE_POINTS`] for zero codes, every part the model has.
fn evaluate(decoder: &ShapeDecoder, config: &ShapeDecoderConfig) {
    let points = PROBE_POINTS.map(Vec3::from);
    let latents = Latents::zeros(config);
    let parts: &[Part] = if config.break_.is_some() {
        &[Part::Complete, Part::Restoration]
    } else {
        &[Part::Complete]
    };
    for &part in parts {
        let occupancy = decoder
            .occupancy(&latents, &points, part)
            .expect("a loaded model evaluates");
        assert_eq!(occupancy.len(), points.len());
    }
}

/// The calling thread's last C API error message.
fn last_error_message() -> String {
    let mut buffer = [0u8; 512];
    // SAFETY: the buffer is writable for its length.
    let written = unsafe { shapemend_last_error_message(buffer.as_mut_ptr().cast(), buffer.len()) };
    let end = written.min(buffer.len() - 1);
    String::from_utf8_lossy(&buffer[..end]).into_owned()
}

/// A mesh file read as `shapemend_mesh_load` reads it, then what a host does with the handle:
/// pass it back as arrays, read its arrays, save it in every format, and hand it to a restore
/// job (validation, normalisation, sampling, winding numbers).
pub fn mesh_bytes(data: &[u8], format: MeshFormat) {
    let mesh = match read_mesh_bytes(data, format) {
        Ok(mesh) => mesh,
        Err(error) => {
            // The C API copies the message into the thread's last error.
            assert!(!error.to_string().is_empty());
            return;
        }
    };
    assert!(
        mesh.validate().is_ok(),
        "{format} reader returned an invalid mesh"
    );
    assert!(!mesh.is_empty(), "{format} reader returned an empty mesh");
    through_c_arrays(&mesh);
    save_and_reload(&mesh, format, data.len());
    let up_axis = [UpAxis::X, UpAxis::Y, UpAxis::Z][data.len() % 3];
    let mut job = RestoreJob::new(
        job_decoder(),
        RestoreOptions {
            threads: 0,
            sample_count: JOB_SAMPLE_COUNT,
            up_axis,
            ..RestoreOptions::default()
        },
    );
    // A mesh the reader accepts may still be flat or inside out: an error, never a panic.
    let _ = job.set_fractured_mesh(&mesh);
}

/// The mesh through `shapemend_mesh_from_arrays` and back out through
/// `shapemend_mesh_vertices` and `shapemend_mesh_indices`: a loaded mesh is a valid host mesh.
fn through_c_arrays(mesh: &Mesh) {
    let xyz = mesh.flat_positions();
    let indices = mesh.flat_indices();
    let mut handle = null_mut::<shapemend_mesh>();
    // SAFETY: both slices are live for their lengths, packed (stride 0 = 12 bytes).
    let status = unsafe {
        shapemend_mesh_from_arrays(
            xyz.as_ptr(),
            xyz.len() / 3,
            0,
            indices.as_ptr(),
            indices.len(),
            &mut handle,
        )
    };
    assert_eq!(
        status,
        SHAPEMEND_OK,
        "a loaded mesh is refused as arrays: {}",
        last_error_message()
    );
    let mut out_xyz = std::ptr::null::<f32>();
    let mut vertex_count = 0usize;
    let mut out_indices = std::ptr::null::<u32>();
    let mut index_count = 0usize;
    // SAFETY: `handle` is live and every output writable.
    unsafe {
        assert_eq!(
            shapemend_mesh_vertices(handle, &mut out_xyz, &mut vertex_count),
            SHAPEMEND_OK
        );
        assert_eq!(
            shapemend_mesh_indices(handle, &mut out_indices, &mut index_count),
            SHAPEMEND_OK
        );
        assert_eq!(vertex_count, mesh.positions.len());
        assert_eq!(index_count, 3 * mesh.triangles.len());
        let out_xyz = std::slice::from_raw_parts(out_xyz, 3 * vertex_count);
        let out_indices = std::slice::from_raw_parts(out_indices, index_count);
        assert!(
            out_xyz
                .iter()
                .zip(xyz)
                .all(|(a, b)| a.to_bits() == b.to_bits())
        );
        assert_eq!(out_indices, indices);
        shapemend_mesh_free(handle);
    }
}

/// `shapemend_mesh_save` in every format, each file read back. In the format it came from the
/// mesh must come back unchanged (every writer stores exact coordinates); in the others with
/// the same triangles, except that STL, which has no shared vertices, welds equal positions
/// and so drops triangles whose corners coincide.
///
/// A 3MF save and reload (a deflated ZIP, then XML) costs more than the rest of an execution,
/// so the other targets do it for one input in [`THREEMF_ROUND_TRIP_SHARE`], chosen by the
/// input's length so that replaying an input repeats its checks.
fn save_and_reload(mesh: &Mesh, source: MeshFormat, input_len: usize) {
    let welded_triangles = mesh.welded(0.0).triangles.len();
    let with_threemf =
        source == MeshFormat::ThreeMf || input_len.is_multiple_of(THREEMF_ROUND_TRIP_SHARE);
    for format in MeshFormat::ALL {
        if format == MeshFormat::ThreeMf && !with_threemf {
            continue;
        }
        let bytes = write_mesh_bytes(mesh, format)
            .unwrap_or_else(|e| panic!("a loaded {source} mesh does not save as {format}: {e}"));
        let expected_triangles = if format == MeshFormat::Stl {
            welded_triangles
        } else {
            mesh.triangles.len()
        };
        match read_mesh_bytes(&bytes, format) {
            Ok(back) => {
                if format == source {
                    assert!(
                        back == *mesh,
                        "a {format} mesh changed on a save and reload"
                    );
                }
                assert_eq!(
                    back.triangles.len(),
                    expected_triangles,
                    "{source} mesh saved as {format} reads back with other triangles"
                );
            }
            Err(IoError::Empty { .. }) if expected_triangles == 0 => {}
            Err(e) => panic!("a {source} mesh saved as {format} does not read back: {e}"),
        }
    }
}

/// A small network for restore jobs on fuzzed meshes. Setting the fractured mesh only samples
/// it, so the weights play no part; the smallest valid architecture keeps start-up quick.
fn job_decoder() -> &'static ShapeDecoder {
    static DECODER: OnceLock<ShapeDecoder> = OnceLock::new();
    DECODER.get_or_init(|| {
        let config = ShapeDecoderConfig {
            complete: DecoderConfig::plain(2, 4, 2),
            break_: Some(DecoderConfig::plain(2, 4, 1)),
        };
        config
            .init(&Device::flex(), &mut ChaCha8Rng::seed_from_u64(1))
            .expect("the fixed job architecture is valid")
    })
}
