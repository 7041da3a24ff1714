//! Call-sequence fuzzing of the C API: the input bytes are a program of C API calls on a small
//! pool of handles (two options, two models, three meshes, two jobs), valid and invalid, with
//! option values that include NaN, ±∞, 0 and huge numbers. After every call the status must be
//! one the contract (docs/C_API.md) allows for the handle's state as this interpreter tracks it,
//! and an output pointer must be written exactly on success. A broken promise panics.
//!
//! Settings that are valid but slow (many iterations, big grids and sample counts) are scaled
//! down before the call, so a program runs in milliseconds; out-of-range values pass through
//! unchanged and must be refused.

use std::ptr::null_mut;
use std::sync::OnceLock;
use std::sync::atomic::{AtomicU64, Ordering};

/// Calls that completed a stage (run, infer, ttt or extract returned OK), over all programs:
/// a coarse coverage figure for runs without libFuzzer's own.
static STAGES_COMPLETED: AtomicU64 = AtomicU64::new(0);

/// [`STAGES_COMPLETED`] so far.
pub fn stages_completed() -> u64 {
    STAGES_COMPLETED.load(Ordering::Relaxed)
}

use burn::prelude::Device;
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;
use shapemend::ffi::job::{
    shapemend_job, shapemend_job_cancel, shapemend_job_extract_mesh, shapemend_job_free,
    shapemend_job_infer, shapemend_job_new, shapemend_job_run, shapemend_job_set_fractured_mesh,
    shapemend_job_set_fractured_occupancy, shapemend_job_timings, shapemend_job_ttt,
    shapemend_timings,
};
use shapemend::ffi::mesh::{shapemend_mesh, shapemend_mesh_free, shapemend_mesh_from_arrays};
use shapemend::ffi::model::{
    shapemend_model, shapemend_model_free, shapemend_model_load_from_memory,
};
use shapemend::ffi::options::{
    SHAPEMEND_OPT_GRID_RESOLUTION, SHAPEMEND_OPT_INFER_ITERATIONS,
    SHAPEMEND_OPT_POINTS_PER_ITERATION, SHAPEMEND_OPT_SAMPLE_COUNT, SHAPEMEND_OPT_THREADS,
    SHAPEMEND_OPT_TTT_ITERATIONS, shapemend_options, shapemend_options_free, shapemend_options_new,
    shapemend_options_set_float, shapemend_options_set_int,
};
use shapemend::ffi::status::*;
use shapemend::geometry::mesh::Mesh;
use shapemend::model::decoder::{DecoderConfig, ShapeDecoderConfig};
use shapemend::model::file::{ModelFile, TrainingSummary};

/// Bytes of a valid model file with the smallest decoder pair.
fn model_file_bytes() -> &'static [u8] {
    static BYTES: OnceLock<Vec<u8>> = OnceLock::new();
    BYTES.get_or_init(|| {
        let config = ShapeDecoderConfig {
            complete: DecoderConfig::plain(2, 8, 2),
            break_: Some(DecoderConfig::plain(2, 8, 2)),
        };
        let decoder = config
            .init(&Device::flex(), &mut ChaCha8Rng::seed_from_u64(3))
            .expect("a valid architecture");
        ModelFile::new(decoder, "fuzz", 1.0, TrainingSummary::default())
            .save_to_bytes()
            .expect("a model serialises")
    })
}

/// A closed mesh (an icosphere) as flat arrays.
fn sphere_arrays() -> &'static (Vec<f32>, Vec<u32>) {
    static ARRAYS: OnceLock<(Vec<f32>, Vec<u32>)> = OnceLock::new();
    ARRAYS.get_or_init(|| {
        let mesh = Mesh::icosphere(glam::Vec3::new(0.2, -0.1, 0.3), 1.0, 1);
        let xyz = mesh.positions.iter().flatten().copied().collect();
        let indices = mesh.triangles.iter().flatten().copied().collect();
        (xyz, indices)
    })
}

/// Occupancy samples of a broken ball: a grid, inside where in the ball and below a plane.
fn ball_samples() -> &'static (Vec<f32>, Vec<f32>) {
    static SAMPLES: OnceLock<(Vec<f32>, Vec<f32>)> = OnceLock::new();
    SAMPLES.get_or_init(|| {
        let n = 10;
        let (mut xyz, mut occupancy) = (Vec::new(), Vec::new());
        for i in 0..n * n * n {
            let p =
                [i % n, (i / n) % n, i / (n * n)].map(|k| -1.2 + 2.4 * k as f32 / (n - 1) as f32);
            xyz.extend_from_slice(&p);
            let inside = p[0] * p[0] + p[1] * p[1] + p[2] * p[2] < 1.0 && p[1] < 0.3;
            occupancy.push(if inside { 1.0 } else { 0.0 });
        }
        (xyz, occupancy)
    })
}

/// What the interpreter knows of a job.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum JobState {
    Empty,
    HasInput,
    Inferred,
    /// After a run whose test-time training diverged: inferred, or not if the fit did.
    Unknown,
}

struct Job {
    handle: *mut shapemend_job,
    state: JobState,
    /// A cancel may be pending (set while no call ran, or sticky after a cancelled stage).
    cancel_pending: bool,
}

/// Reads the program.
struct Program<'a> {
    data: &'a [u8],
    at: usize,
}

impl Program<'_> {
    fn byte(&mut self) -> Option<u8> {
        let b = *self.data.get(self.at)?;
        self.at += 1;
        Some(b)
    }

    fn u64(&mut self) -> u64 {
        (0..8).fold(0u64, |v, _| (v << 8) | u64::from(self.byte().unwrap_or(0)))
    }
}

/// The allowed statuses of a call, as a set.
fn allowed(status: shapemend_status, set: &[shapemend_status], what: &str) {
    assert!(
        set.contains(&status),
        "{what}: status {status} not in the allowed {set:?}"
    );
}

/// An integer option value from the program: out-of-range and special values pass through,
/// valid but expensive ones are scaled down.
fn int_value(key: u32, raw: u64, selector: u8) -> i64 {
    let value = match selector % 8 {
        0 => 0,
        1 => -1,
        2 => i64::MAX,
        3 => i64::MIN,
        4 => 1,
        _ => raw as i64,
    };
    let cheap = |max: i64| {
        if (1..=10_000_000).contains(&value) {
            value.min(max)
        } else {
            value
        }
    };
    match key {
        SHAPEMEND_OPT_INFER_ITERATIONS => cheap(3),
        SHAPEMEND_OPT_TTT_ITERATIONS => cheap(2),
        SHAPEMEND_OPT_POINTS_PER_ITERATION => cheap(64),
        SHAPEMEND_OPT_SAMPLE_COUNT => cheap(400),
        SHAPEMEND_OPT_GRID_RESOLUTION => {
            if (8..=1025).contains(&value) {
                8 + value % 9
            } else {
                value
            }
        }
        SHAPEMEND_OPT_THREADS => cheap(2),
        _ => value,
    }
}

fn float_value(raw: u64, selector: u8) -> f64 {
    match selector % 8 {
        0 => f64::NAN,
        1 => f64::INFINITY,
        2 => f64::NEG_INFINITY,
        3 => 0.0,
        4 => 1e300,
        5 => -0.25,
        _ => (raw % 10_000) as f64 * 1e-4,
    }
}

/// Whether the options handle at `index` holds valid-but-cheap values (the interpreter sets
/// every expensive key down when it creates one).
fn make_cheap(options: *mut shapemend_options) {
    for (key, value) in [
        (SHAPEMEND_OPT_INFER_ITERATIONS, 2),
        (SHAPEMEND_OPT_TTT_ITERATIONS, 1),
        (SHAPEMEND_OPT_POINTS_PER_ITERATION, 32),
        (SHAPEMEND_OPT_SAMPLE_COUNT, 300),
        (SHAPEMEND_OPT_GRID_RESOLUTION, 9),
        (SHAPEMEND_OPT_THREADS, 1),
    ] {
        let status = unsafe { shapemend_options_set_int(options, key, value) };
        assert_eq!(status, SHAPEMEND_OK, "cheap option {key}");
    }
}

/// Runs one program of C API calls (module docs).
pub fn api_sequence(data: &[u8]) {
    let mut program = Program { data, at: 0 };
    let mut options: [*mut shapemend_options; 2] = [null_mut(); 2];
    let mut models: [*mut shapemend_model; 2] = [null_mut(); 2];
    let mut meshes: [*mut shapemend_mesh; 3] = [null_mut(); 3];
    let mut jobs: [Option<Job>; 2] = [None, None];
    // At most 24 calls per program: enough for any state, short enough to run in milliseconds.
    for _ in 0..24 {
        let Some(op) = program.byte() else { break };
        let slot = program.byte().unwrap_or(0) as usize;
        match op % 16 {
            0 => {
                let i = slot % 2;
                if options[i].is_null() {
                    let mut out = null_mut();
                    allowed(
                        unsafe { shapemend_options_new(&mut out) },
                        &[SHAPEMEND_OK],
                        "options_new",
                    );
                    assert!(!out.is_null());
                    make_cheap(out);
                    options[i] = out;
                }
            }
            1 => {
                let key = u32::from(program.byte().unwrap_or(0)) % 14;
                let selector = program.byte().unwrap_or(0);
                let value = int_value(key, program.u64(), selector);
                let status = unsafe { shapemend_options_set_int(options[slot % 2], key, value) };
                if options[slot % 2].is_null() {
                    allowed(
                        status,
                        &[SHAPEMEND_ERR_NULL_ARGUMENT],
                        "options_set_int(NULL)",
                    );
                } else {
                    allowed(
                        status,
                        &[SHAPEMEND_OK, SHAPEMEND_ERR_INVALID_ARGUMENT],
                        "options_set_int",
                    );
                }
            }
            2 => {
                let key = 98 + u32::from(program.byte().unwrap_or(0)) % 8;
                let selector = program.byte().unwrap_or(0);
                let value = float_value(program.u64(), selector);
                let status = unsafe { shapemend_options_set_float(options[slot % 2], key, value) };
                if options[slot % 2].is_null() {
                    allowed(
                        status,
                        &[SHAPEMEND_ERR_NULL_ARGUMENT],
                        "options_set_float(NULL)",
                    );
                } else {
                    if !value.is_finite() {
                        allowed(
                            status,
                            &[SHAPEMEND_ERR_INVALID_ARGUMENT],
                            "options_set_float(non-finite)",
                        );
                    }
                    allowed(
                        status,
                        &[SHAPEMEND_OK, SHAPEMEND_ERR_INVALID_ARGUMENT],
                        "options_set_float",
                    );
                }
            }
            3 => {
                unsafe { shapemend_options_free(options[slot % 2]) };
                options[slot % 2] = null_mut();
            }
            4 => {
                let i = slot % 2;
                let mut bytes = model_file_bytes().to_vec();
                let damage = program.byte().unwrap_or(0);
                if damage % 4 == 3 {
                    let at = program.u64() as usize % bytes.len();
                    bytes[at] ^= 0x5a;
                }
                let mut out = null_mut();
                let status = unsafe {
                    shapemend_model_load_from_memory(bytes.as_ptr(), bytes.len(), &mut out)
                };
                if damage % 4 == 3 {
                    allowed(
                        status,
                        &[
                            SHAPEMEND_OK,
                            SHAPEMEND_ERR_FORMAT,
                            SHAPEMEND_ERR_MODEL_INCOMPATIBLE,
                        ],
                        "model_load_from_memory(damaged)",
                    );
                } else {
                    allowed(status, &[SHAPEMEND_OK], "model_load_from_memory");
                }
                assert_eq!(
                    status == SHAPEMEND_OK,
                    !out.is_null(),
                    "model output on success only"
                );
                if status == SHAPEMEND_OK {
                    unsafe { shapemend_model_free(models[i]) };
                    models[i] = out;
                }
            }
            5 => {
                // Jobs made from it stay usable (they share its networks).
                unsafe { shapemend_model_free(models[slot % 2]) };
                models[slot % 2] = null_mut();
            }
            6 => {
                let i = slot % 3;
                let (xyz, indices) = sphere_arrays();
                let mut xyz = xyz.clone();
                let mut indices = indices.clone();
                let variant = program.byte().unwrap_or(0) % 4;
                match variant {
                    1 => xyz[4] = f32::NAN,
                    2 => indices[5] = 1_000_000,
                    3 => indices.truncate(4),
                    _ => {}
                }
                let mut out = null_mut();
                let status = unsafe {
                    shapemend_mesh_from_arrays(
                        xyz.as_ptr(),
                        xyz.len() / 3,
                        0,
                        indices.as_ptr(),
                        indices.len(),
                        &mut out,
                    )
                };
                let want = if variant == 0 {
                    SHAPEMEND_OK
                } else {
                    SHAPEMEND_ERR_INVALID_ARGUMENT
                };
                allowed(status, &[want], "mesh_from_arrays");
                assert_eq!(
                    status == SHAPEMEND_OK,
                    !out.is_null(),
                    "mesh output on success only"
                );
                if status == SHAPEMEND_OK {
                    unsafe { shapemend_mesh_free(meshes[i]) };
                    meshes[i] = out;
                }
            }
            7 => {
                unsafe { shapemend_mesh_free(meshes[slot % 3]) };
                meshes[slot % 3] = null_mut();
            }
            8 => {
                let i = slot % 2;
                let model = models[program.byte().unwrap_or(0) as usize % 2];
                let opts = options[program.byte().unwrap_or(0) as usize % 2];
                if opts.is_null() {
                    // NULL options are the defaults: far too slow for a fuzzer.
                    continue;
                }
                let mut out = null_mut();
                let status = unsafe { shapemend_job_new(model, opts, &mut out) };
                if model.is_null() {
                    allowed(
                        status,
                        &[SHAPEMEND_ERR_NULL_ARGUMENT],
                        "job_new(NULL model)",
                    );
                } else {
                    allowed(status, &[SHAPEMEND_OK], "job_new");
                }
                assert_eq!(
                    status == SHAPEMEND_OK,
                    !out.is_null(),
                    "job output on success only"
                );
                if status == SHAPEMEND_OK {
                    if let Some(old) = jobs[i].take() {
                        unsafe { shapemend_job_free(old.handle) };
                    }
                    jobs[i] = Some(Job {
                        handle: out,
                        state: JobState::Empty,
                        cancel_pending: false,
                    });
                }
            }
            9..=14 => {
                let Some(job) = jobs[slot % 2].as_mut() else {
                    // A NULL job: every job function but cancel and free says so.
                    let status = unsafe { shapemend_job_infer(null_mut(), None, null_mut()) };
                    allowed(status, &[SHAPEMEND_ERR_NULL_ARGUMENT], "job_infer(NULL)");
                    unsafe { shapemend_job_cancel(null_mut()) };
                    continue;
                };
                job_call(op % 16, job, &meshes, &mut program);
            }
            _ => {
                if let Some(job) = jobs[slot % 2].take() {
                    unsafe { shapemend_job_free(job.handle) };
                }
            }
        }
    }
    for job in jobs.into_iter().flatten() {
        unsafe { shapemend_job_free(job.handle) };
    }
    for handle in options {
        unsafe { shapemend_options_free(handle) };
    }
    for handle in models {
        unsafe { shapemend_model_free(handle) };
    }
    for handle in meshes {
        unsafe { shapemend_mesh_free(handle) };
    }
}

/// One call on a live job, checked against the state machine of docs/C_API.md §6.
fn job_call(op: u8, job: &mut Job, meshes: &[*mut shapemend_mesh; 3], program: &mut Program<'_>) {
    let h = job.handle;
    let diverged = SHAPEMEND_ERR_EMPTY_RESULT;
    match op {
        9 => {
            let mesh = meshes[program.byte().unwrap_or(0) as usize % 3];
            let status = unsafe { shapemend_job_set_fractured_mesh(h, mesh) };
            if mesh.is_null() {
                allowed(
                    status,
                    &[SHAPEMEND_ERR_NULL_ARGUMENT],
                    "set_fractured_mesh(NULL)",
                );
            } else {
                allowed(
                    status,
                    &[SHAPEMEND_OK, SHAPEMEND_ERR_INVALID_ARGUMENT],
                    "set_fractured_mesh",
                );
                if status == SHAPEMEND_OK {
                    job.state = JobState::HasInput;
                }
            }
        }
        10 => {
            let (xyz, occupancy) = ball_samples();
            let mut occupancy = occupancy.clone();
            let variant = program.byte().unwrap_or(0) % 4;
            let count = match variant {
                1 => 0,
                _ => occupancy.len(),
            };
            if variant == 2 {
                occupancy[3] = 1.5;
            }
            if variant == 3 {
                occupancy.iter_mut().for_each(|o| *o = 0.0);
            }
            let status = unsafe {
                shapemend_job_set_fractured_occupancy(h, xyz.as_ptr(), occupancy.as_ptr(), count)
            };
            if variant == 0 {
                allowed(status, &[SHAPEMEND_OK], "set_fractured_occupancy");
                job.state = JobState::HasInput;
            } else {
                allowed(
                    status,
                    &[SHAPEMEND_ERR_INVALID_ARGUMENT],
                    "set_fractured_occupancy(bad)",
                );
            }
        }
        11 | 12 => {
            let status = unsafe {
                if op == 11 {
                    shapemend_job_infer(h, None, null_mut())
                } else {
                    shapemend_job_run(h, None, null_mut())
                }
            };
            // infer and run clear a pending cancel when they start.
            job.cancel_pending = false;
            if job.state == JobState::Empty {
                allowed(
                    status,
                    &[SHAPEMEND_ERR_BAD_STATE],
                    "infer/run without input",
                );
            } else {
                allowed(status, &[SHAPEMEND_OK, diverged], "infer/run");
                if status == SHAPEMEND_OK {
                    STAGES_COMPLETED.fetch_add(1, Ordering::Relaxed);
                }
                job.state = match (status, op) {
                    (SHAPEMEND_OK, _) => JobState::Inferred,
                    // run: a diverged TTT leaves the fit, a diverged fit does not.
                    (_, 12) => JobState::Unknown,
                    _ => JobState::HasInput,
                };
            }
        }
        13 => {
            let part = u32::from(program.byte().unwrap_or(0)) % 4;
            let sentinel = 0x10 as *mut shapemend_mesh;
            let mut out = sentinel;
            let status = unsafe { shapemend_job_extract_mesh(h, part, None, null_mut(), &mut out) };
            let any = [
                SHAPEMEND_OK,
                diverged,
                SHAPEMEND_ERR_BAD_STATE,
                SHAPEMEND_CANCELLED,
            ];
            if part > 2 {
                allowed(
                    status,
                    &[SHAPEMEND_ERR_INVALID_ARGUMENT, SHAPEMEND_ERR_BAD_STATE],
                    "extract(bad part)",
                );
            } else if job.state == JobState::Unknown {
                allowed(status, &any, "extract in an unknown state");
            } else if job.state != JobState::Inferred {
                allowed(
                    status,
                    &[SHAPEMEND_ERR_BAD_STATE, SHAPEMEND_CANCELLED],
                    "extract before infer",
                );
            } else if job.cancel_pending {
                allowed(status, &[SHAPEMEND_CANCELLED], "extract after a cancel");
            } else {
                allowed(status, &[SHAPEMEND_OK, diverged], "extract");
            }
            if status == SHAPEMEND_OK {
                STAGES_COMPLETED.fetch_add(1, Ordering::Relaxed);
                assert!(!out.is_null() && out != sentinel, "a new mesh on success");
                unsafe { shapemend_mesh_free(out) };
            } else {
                assert_eq!(out, sentinel, "the output is untouched on failure");
            }
        }
        _ => {
            // ttt, cancel, timings: by the second program byte.
            match program.byte().unwrap_or(0) % 3 {
                0 => {
                    let status = unsafe { shapemend_job_ttt(h, None, null_mut()) };
                    if job.state == JobState::Unknown {
                        let any = [
                            SHAPEMEND_OK,
                            diverged,
                            SHAPEMEND_ERR_BAD_STATE,
                            SHAPEMEND_CANCELLED,
                        ];
                        allowed(status, &any, "ttt in an unknown state");
                    } else if job.state != JobState::Inferred {
                        allowed(status, &[SHAPEMEND_ERR_BAD_STATE], "ttt before infer");
                    } else if job.cancel_pending {
                        allowed(status, &[SHAPEMEND_CANCELLED], "ttt after a cancel");
                    } else {
                        allowed(status, &[SHAPEMEND_OK, diverged], "ttt");
                    }
                }
                1 => {
                    unsafe { shapemend_job_cancel(h) };
                    job.cancel_pending = true;
                }
                _ => {
                    let mut timings = shapemend_timings {
                        sampling_seconds: -1.0,
                        infer_seconds: -1.0,
                        ttt_seconds: -1.0,
                        extract_seconds: -1.0,
                    };
                    let status = unsafe { shapemend_job_timings(h, &mut timings) };
                    allowed(status, &[SHAPEMEND_OK], "timings");
                    assert!(timings.infer_seconds >= 0.0 && timings.sampling_seconds >= 0.0);
                }
            }
        }
    }
}
