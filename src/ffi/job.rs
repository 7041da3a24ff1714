//! `shapemend_job`: one restoration on a shared model, wrapping [`RestoreJob`].
//!
//! Every call runs on the job's own rayon pool of `SHAPEMEND_OPT_THREADS` workers: the engine's
//! sampling, winding numbers, meshing and the network's matrix products (burn's flex backend
//! multiplies with gemm on rayon's *current* pool) all stay inside it, so the library never uses
//! more workers per job than the host allowed, and never the host's threads. Progress callbacks
//! still run on the host's calling thread ([`run_on_pool`]).
//!
//! The cancel flag lives beside the engine, not inside the lock that guards it, so
//! `shapemend_job_cancel` works from any thread while a call is in flight.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, TryLockError};

use glam::Vec3;
use rayon::ThreadPool;

use crate::restore::fit::Part;
use crate::restore::job::{JobError, Progress, RestoreJob, RestoreOptions};

use super::guard::{borrow, check_out, guard, guard_void, write_out};
use super::mesh::{MAX_ELEMENTS, shapemend_mesh};
use super::model::shapemend_model;
use super::options::shapemend_options;
use super::progress::{HostCallback, run_on_pool, shapemend_progress_fn};
use super::status::{
    FfiError, SHAPEMEND_ERR_BAD_STATE, SHAPEMEND_ERR_INTERNAL, SHAPEMEND_ERR_OUT_OF_MEMORY,
    shapemend_status,
};

/// Part to extract: the predicted complete object.
pub const SHAPEMEND_PART_COMPLETE: u32 = 0;
/// Part to extract: the fractured part as the model sees it.
pub const SHAPEMEND_PART_FRACTURED: u32 = 1;
/// Part to extract: the missing piece that restores the object.
pub const SHAPEMEND_PART_RESTORATION: u32 = 2;

// The closure that carries `&mut RestoreJob` onto a pool worker needs it to be `Send`.
const _: () = {
    const fn send<T: Send>() {}
    send::<RestoreJob<'static>>();
};

/// Seconds spent in each stage by the latest call that ran it (extension of C_API.md).
#[allow(non_camel_case_types)]
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct shapemend_timings {
    /// Normalising and sampling the fractured input (the latest `set_fractured_*`).
    pub sampling_seconds: f64,
    /// The latent fit (the latest infer or run).
    pub infer_seconds: f64,
    /// Test-time training (the latest ttt or run).
    pub ttt_seconds: f64,
    /// The latest extraction.
    pub extract_seconds: f64,
}

/// An opaque restore job. Used by one thread at a time, except for `shapemend_job_cancel`; a
/// call made while another call on the same job is in flight (from a progress callback, say)
/// returns `SHAPEMEND_ERR_BAD_STATE` instead of racing it.
#[allow(non_camel_case_types)]
pub struct shapemend_job {
    cancel: Arc<AtomicBool>,
    /// The job's workers; `None` only while the job is being dropped.
    pool: Option<ThreadPool>,
    /// The workers' threads, joined when the job is freed: rayon does not wait for a dropped
    /// pool's threads, and a host that frees its jobs and unloads the library must not have
    /// them running (or holding their thread-local buffers) afterwards.
    workers: Arc<Mutex<Vec<std::thread::JoinHandle<()>>>>,
    /// Shares ownership of the model's networks, so freeing the model first is safe.
    engine: Mutex<RestoreJob<'static>>,
}

impl Drop for shapemend_job {
    fn drop(&mut self) {
        // Dropping the pool tells its threads to finish; then wait for them.
        drop(self.pool.take());
        let workers = match self.workers.lock() {
            Ok(mut workers) => std::mem::take(&mut *workers),
            Err(poisoned) => std::mem::take(&mut *poisoned.into_inner()),
        };
        for worker in workers {
            let _ = worker.join();
        }
    }
}

impl shapemend_job {
    /// A job on `model`'s networks with `options` and a pool of `options.threads` workers.
    fn new(model: &shapemend_model, options: RestoreOptions) -> Result<Self, FfiError> {
        let threads = match options.threads {
            0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
            n => n,
        };
        let workers: Arc<Mutex<Vec<std::thread::JoinHandle<()>>>> = Arc::default();
        let spawned = Arc::clone(&workers);
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .spawn_handler(move |thread| {
                let mut builder =
                    std::thread::Builder::new().name(format!("shapemend-{}", thread.index()));
                if let Some(size) = thread.stack_size() {
                    builder = builder.stack_size(size);
                }
                let handle = builder.spawn(|| thread.run())?;
                match spawned.lock() {
                    Ok(mut handles) => handles.push(handle),
                    Err(poisoned) => poisoned.into_inner().push(handle),
                }
                Ok(())
            })
            .build()
            .map_err(|e| {
                FfiError::new(
                    SHAPEMEND_ERR_OUT_OF_MEMORY,
                    format!("cannot start {threads} worker threads: {e}"),
                )
            })?;
        // The pool already bounds the threads; the engine's own pools would only nest inside it.
        let engine = RestoreJob::with_shared_model(
            Arc::clone(&model.decoder),
            RestoreOptions {
                threads: 0,
                ..options.for_model(&model.restore_defaults, model.frame_side)
            },
        );
        Ok(Self {
            cancel: engine.cancel_flag(),
            pool: Some(pool),
            workers,
            engine: Mutex::new(engine),
        })
    }

    /// Runs `work` on the engine inside the job's pool, relaying progress to `host`.
    fn with_engine<T: Send>(
        &self,
        host: &mut HostCallback,
        work: impl FnOnce(
            &mut RestoreJob<'static>,
            &mut dyn FnMut(&Progress) -> bool,
        ) -> Result<T, JobError>
        + Send,
    ) -> Result<T, FfiError> {
        let mut engine = match self.engine.try_lock() {
            Ok(engine) => engine,
            // An earlier call panicked (and returned SHAPEMEND_ERR_INTERNAL); the engine's state
            // is still one of its valid states, so the job stays usable.
            Err(TryLockError::Poisoned(poisoned)) => poisoned.into_inner(),
            Err(TryLockError::WouldBlock) => {
                return Err(FfiError::new(
                    SHAPEMEND_ERR_BAD_STATE,
                    "the job is busy in another call (use a job from one thread at a time)",
                ));
            }
        };
        let engine: &mut RestoreJob<'static> = &mut engine;
        let pool = self
            .pool
            .as_ref()
            .ok_or_else(|| FfiError::new(SHAPEMEND_ERR_INTERNAL, "the job's workers are gone"))?;
        run_on_pool(pool, host, move |progress| work(engine, progress)).map_err(FfiError::from)
    }
}

/// The engine's part for a C part code.
fn part_from_code(code: u32) -> Result<Part, FfiError> {
    match code {
        SHAPEMEND_PART_COMPLETE => Ok(Part::Complete),
        SHAPEMEND_PART_FRACTURED => Ok(Part::Fractured),
        SHAPEMEND_PART_RESTORATION => Ok(Part::Restoration),
        other => Err(FfiError::invalid(format!("unknown part {other}"))),
    }
}

/// A job reference from a possibly NULL pointer. Shared, so that a concurrent
/// `shapemend_job_cancel` never aliases a unique borrow.
///
/// # Safety
/// `job` is NULL or a live job.
unsafe fn job_ref<'a>(job: *const shapemend_job) -> Result<&'a shapemend_job, FfiError> {
    // SAFETY: per the caller.
    unsafe { borrow(job, "job") }
}

/// The body of `shapemend_job_infer`, `_ttt` and `_run`: one engine call on the job's pool,
/// reporting to the host's callback, behind the guard.
///
/// # Safety
/// `job` is NULL or a live job; `cb` is NULL or a function that accepts `userdata`.
unsafe fn run_stage(
    job: *mut shapemend_job,
    cb: shapemend_progress_fn,
    userdata: *mut std::ffi::c_void,
    stage: impl FnOnce(
        &mut RestoreJob<'static>,
        &mut dyn FnMut(&Progress) -> bool,
    ) -> Result<(), JobError>
    + Send,
) -> shapemend_status {
    guard(|| {
        // SAFETY: per the caller.
        let job = unsafe { job_ref(job) }?;
        job.with_engine(&mut HostCallback::new(cb, userdata), stage)
    })
}

/// Creates a job that restores with `model` and a copy of `options` (NULL: the defaults); it
/// shares the model's networks, so the model may be freed first.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn shapemend_job_new(
    model: *const shapemend_model,
    options: *const shapemend_options,
    out: *mut *mut shapemend_job,
) -> shapemend_status {
    guard(|| {
        check_out(out, "out")?;
        // SAFETY: per the function's contract.
        let model = unsafe { borrow(model, "model") }?;
        // SAFETY: per the function's contract.
        let options = match unsafe { options.as_ref() } {
            Some(options) => options.options.clone(),
            None => RestoreOptions::default(),
        };
        let job = Box::into_raw(Box::new(shapemend_job::new(model, options)?));
        // SAFETY: checked non-NULL above.
        unsafe { write_out(out, job) };
        Ok(())
    })
}

/// Sets the fractured part as a closed mesh in the caller's frame (sampled with
/// `SHAPEMEND_OPT_SAMPLE_COUNT` points); drops any earlier fit. Empty, flat or inside-out
/// without inside: `SHAPEMEND_ERR_INVALID_ARGUMENT`.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn shapemend_job_set_fractured_mesh(
    job: *mut shapemend_job,
    fractured: *const shapemend_mesh,
) -> shapemend_status {
    guard(|| {
        // SAFETY: per the function's contract.
        let job = unsafe { job_ref(job) }?;
        // SAFETY: per the function's contract.
        let fractured = unsafe { borrow(fractured, "fractured") }?;
        job.with_engine(&mut HostCallback::none(), |engine, _| {
            engine.set_fractured_mesh(&fractured.mesh)
        })
    })
}

/// Sets the fractured part as `point_count` occupancy samples (`xyz` packed, `occupancy` in
/// [0, 1], inside where > 0.5; both sides needed) in the caller's frame; drops any earlier fit.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn shapemend_job_set_fractured_occupancy(
    job: *mut shapemend_job,
    xyz: *const f32,
    occupancy: *const f32,
    point_count: usize,
) -> shapemend_status {
    guard(|| {
        // SAFETY: per the function's contract.
        let job = unsafe { job_ref(job) }?;
        if xyz.is_null() {
            return Err(FfiError::null("xyz"));
        }
        if occupancy.is_null() {
            return Err(FfiError::null("occupancy"));
        }
        if point_count == 0 {
            return Err(FfiError::invalid("point_count must be non-zero"));
        }
        if point_count > MAX_ELEMENTS {
            return Err(FfiError::new(
                SHAPEMEND_ERR_OUT_OF_MEMORY,
                format!("{point_count} points exceed the limit of {MAX_ELEMENTS}"),
            ));
        }
        // SAFETY: the caller provides 3 * point_count floats (no overflow below MAX_ELEMENTS).
        let flat = unsafe { std::slice::from_raw_parts(xyz, 3 * point_count) };
        // SAFETY: the caller provides point_count floats.
        let occupancy = unsafe { std::slice::from_raw_parts(occupancy, point_count) };
        if let Some(i) = flat.iter().position(|c| !c.is_finite()) {
            return Err(FfiError::invalid(format!(
                "point {} has a non-finite coordinate",
                i / 3
            )));
        }
        if let Some(i) = occupancy.iter().position(|o| !(0.0..=1.0).contains(o)) {
            return Err(FfiError::invalid(format!(
                "occupancy {i} ({}) is not in [0, 1]",
                occupancy[i]
            )));
        }
        let points: Vec<Vec3> = flat.chunks_exact(3).map(Vec3::from_slice).collect();
        let inside = occupancy.iter().filter(|&&o| o > 0.5).count();
        if inside == 0 || inside == point_count {
            return Err(FfiError::invalid(format!(
                "the samples need points inside and outside the fractured part ({inside} of \
                 {point_count} are inside)"
            )));
        }
        job.with_engine(&mut HostCallback::none(), |engine, _| {
            engine.set_fractured_occupancy(&points, occupancy)
        })
    })
}

/// Fits the latent codes to the input (stage INFER), clearing a sticky cancel first.
/// Cancelled: `SHAPEMEND_CANCELLED`, the job back to "has input".
#[unsafe(no_mangle)]
pub unsafe extern "C" fn shapemend_job_infer(
    job: *mut shapemend_job,
    cb: shapemend_progress_fn,
    userdata: *mut std::ffi::c_void,
) -> shapemend_status {
    // SAFETY: per the function's contract.
    unsafe { run_stage(job, cb, userdata, |engine, progress| engine.infer(progress)) }
}

/// Test-time trains a private copy of the networks (stage TTT); needs infer. With
/// `SHAPEMEND_OPT_TTT_ITERATIONS` 0 it returns at once; on failure the fit stays usable.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn shapemend_job_ttt(
    job: *mut shapemend_job,
    cb: shapemend_progress_fn,
    userdata: *mut std::ffi::c_void,
) -> shapemend_status {
    // SAFETY: per the function's contract.
    unsafe { run_stage(job, cb, userdata, |engine, progress| engine.ttt(progress)) }
}

/// `shapemend_job_infer`, then `shapemend_job_ttt`, with one callback for both stages.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn shapemend_job_run(
    job: *mut shapemend_job,
    cb: shapemend_progress_fn,
    userdata: *mut std::ffi::c_void,
) -> shapemend_status {
    // SAFETY: per the function's contract.
    unsafe { run_stage(job, cb, userdata, |engine, progress| engine.run(progress)) }
}

/// Cancels the running (or next) stage from any thread, after its current step. Sticky: ttt
/// and extract refuse to start until the next infer or run.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn shapemend_job_cancel(job: *mut shapemend_job) {
    guard_void(|| {
        // SAFETY: per the function's contract; only the atomic flag is touched.
        if let Some(job) = unsafe { job.cast_const().as_ref() } {
            job.cancel.store(true, Ordering::SeqCst);
        }
    })
}

/// Meshes `part` (`SHAPEMEND_PART_*`, stage EXTRACT) in the caller's frame into a new `*out`;
/// needs infer. The restoration is joined to a mesh input, one piece, offset by the clearance.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn shapemend_job_extract_mesh(
    job: *mut shapemend_job,
    part: u32,
    cb: shapemend_progress_fn,
    userdata: *mut std::ffi::c_void,
    out: *mut *mut shapemend_mesh,
) -> shapemend_status {
    guard(|| {
        // SAFETY: per the function's contract.
        let job = unsafe { job_ref(job) }?;
        check_out(out, "out")?;
        let part = part_from_code(part)?;
        let mesh = job.with_engine(&mut HostCallback::new(cb, userdata), |engine, progress| {
            engine.extract(part, progress)
        })?;
        // SAFETY: checked non-NULL above.
        unsafe { write_out(out, shapemend_mesh::into_raw(mesh)) };
        Ok(())
    })
}

/// The seconds each stage took in its latest call (extension of docs/C_API.md).
#[unsafe(no_mangle)]
pub unsafe extern "C" fn shapemend_job_timings(
    job: *const shapemend_job,
    out: *mut shapemend_timings,
) -> shapemend_status {
    guard(|| {
        // SAFETY: per the function's contract.
        let job = unsafe { job_ref(job) }?;
        check_out(out, "out")?;
        let timings =
            job.with_engine(&mut HostCallback::none(), |engine, _| Ok(*engine.timings()))?;
        let timings = shapemend_timings {
            sampling_seconds: timings.sampling.as_secs_f64(),
            infer_seconds: timings.infer.as_secs_f64(),
            ttt_seconds: timings.ttt.as_secs_f64(),
            extract_seconds: timings.extract.as_secs_f64(),
        };
        // SAFETY: checked non-NULL above.
        unsafe { write_out(out, timings) };
        Ok(())
    })
}

/// `*out` = 1 when the latest extraction's surface reached the edge of the model's frame (the
/// part is cut off there: a break larger than the model was trained for; restore again with a
/// large-break model), else 0 (extension of docs/C_API.md).
#[unsafe(no_mangle)]
pub unsafe extern "C" fn shapemend_job_reached_frame_edge(
    job: *const shapemend_job,
    out: *mut i32,
) -> shapemend_status {
    guard(|| {
        // SAFETY: per the function's contract.
        let job = unsafe { job_ref(job) }?;
        check_out(out, "out")?;
        let reached = job.with_engine(&mut HostCallback::none(), |engine, _| {
            Ok(engine.reached_domain_edge())
        })?;
        // SAFETY: checked non-NULL above.
        unsafe { write_out(out, i32::from(reached)) };
        Ok(())
    })
}

/// Frees a job and waits for its worker threads to stop; no call on it may be in flight.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn shapemend_job_free(job: *mut shapemend_job) {
    guard_void(|| {
        if !job.is_null() {
            // SAFETY: created by Box::into_raw in shapemend_job_new and not yet freed.
            drop(unsafe { Box::from_raw(job) });
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ffi::guard::shapemend_last_error_message;
    use crate::ffi::mesh::shapemend_mesh_free;
    use crate::ffi::model::test_support::tiny_model_bytes;
    use crate::ffi::model::{shapemend_model_free, shapemend_model_load_from_memory};
    use crate::ffi::options::*;
    use crate::ffi::progress::{
        SHAPEMEND_STAGE_EXTRACT, SHAPEMEND_STAGE_INFER, SHAPEMEND_STAGE_TTT, shapemend_progress,
    };
    use crate::ffi::status::*;
    use crate::geometry::Mesh;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use std::ffi::c_void;
    use std::ptr::{null, null_mut};

    /// A raw pointer that may cross threads: the tests keep the pointee alive and use
    /// `const shapemend_model *` from many threads, as C_API.md allows.
    struct Shared<T>(*mut T);
    // Not derived: a derive would demand `T: Copy` of the opaque handle types.
    impl<T> Clone for Shared<T> {
        fn clone(&self) -> Self {
            *self
        }
    }
    impl<T> Copy for Shared<T> {}
    // SAFETY: only used for handles the C API declares usable from any thread.
    unsafe impl<T> Send for Shared<T> {}
    // SAFETY: as above.
    unsafe impl<T> Sync for Shared<T> {}

    fn load_model() -> *mut shapemend_model {
        let bytes = tiny_model_bytes();
        let mut model = null_mut();
        assert_eq!(
            unsafe { shapemend_model_load_from_memory(bytes.as_ptr(), bytes.len(), &mut model) },
            SHAPEMEND_OK
        );
        model
    }

    /// Small settings so a whole restore takes a fraction of a second with the tiny model.
    fn quick_options(seed: i64, ttt_iterations: i64) -> *mut shapemend_options {
        let mut o = null_mut();
        assert_eq!(unsafe { shapemend_options_new(&mut o) }, SHAPEMEND_OK);
        for (key, value) in [
            (SHAPEMEND_OPT_THREADS, 2),
            (SHAPEMEND_OPT_SEED, seed),
            (SHAPEMEND_OPT_INFER_ITERATIONS, 60),
            (SHAPEMEND_OPT_TTT_ITERATIONS, ttt_iterations),
            (SHAPEMEND_OPT_POINTS_PER_ITERATION, 256),
            (SHAPEMEND_OPT_GRID_RESOLUTION, 33),
            (SHAPEMEND_OPT_UP_AXIS, 2),
            (SHAPEMEND_OPT_SAMPLE_COUNT, 4000),
        ] {
            assert_eq!(
                unsafe { shapemend_options_set_int(o, key, value) },
                SHAPEMEND_OK
            );
        }
        o
    }

    fn new_job(
        model: *const shapemend_model,
        options: *const shapemend_options,
    ) -> *mut shapemend_job {
        let mut job = null_mut();
        assert_eq!(
            unsafe { shapemend_job_new(model, options, &mut job) },
            SHAPEMEND_OK
        );
        job
    }

    /// A job follows the model file's recommended skin cut unless the options choose one.
    #[test]
    fn jobs_follow_the_models_recommendation_unless_the_options_choose() {
        use crate::model::file::{ModelFile, RestoreDefaults};
        use crate::restore::join::SkinDepth;
        let recommending =
            ModelFile::load_from_bytes(tiny_model_bytes(), &burn::tensor::Device::flex())
                .unwrap()
                .with_restore_defaults(RestoreDefaults {
                    join_skin_depth: Some(0.05),
                    infer_starts: Some(4),
                })
                .unwrap()
                .save_to_bytes()
                .unwrap();
        let load = |bytes: &[u8]| {
            let mut model = null_mut();
            assert_eq!(
                unsafe {
                    shapemend_model_load_from_memory(bytes.as_ptr(), bytes.len(), &mut model)
                },
                SHAPEMEND_OK
            );
            model
        };
        let (table, plain) = (load(&recommending), load(tiny_model_bytes()));
        let chosen = quick_options(1, 0);
        assert_eq!(
            unsafe { shapemend_options_set_float(chosen, SHAPEMEND_OPT_JOIN_SKIN_DEPTH, 0.0) },
            SHAPEMEND_OK
        );
        assert_eq!(
            unsafe { shapemend_options_set_int(chosen, SHAPEMEND_OPT_INFER_STARTS, 2) },
            SHAPEMEND_OK
        );
        for (model, options, want, starts) in [
            (table, null(), SkinDepth::Depth(0.05), 4),
            (plain, null(), SkinDepth::Off, 1),
            (table, chosen.cast_const(), SkinDepth::Off, 2),
        ] {
            let job = new_job(model, options);
            let chosen = unsafe { &*job }.engine.lock().unwrap().options().clone();
            assert_eq!(
                (chosen.join.skin_depth, chosen.infer_starts),
                (want, starts)
            );
            unsafe { shapemend_job_free(job) };
        }
        unsafe {
            shapemend_options_free(chosen);
            shapemend_model_free(table);
            shapemend_model_free(plain);
        }
    }

    /// Occupancy samples of a sphere of radius 0.33 cut by the plane x = `cut` (the tiny
    /// model's training shapes), in a caller frame with Z up, scaled ×100 and shifted by 50.
    fn broken_sphere_samples(cut: f32, seed: u64) -> (Vec<f32>, Vec<f32>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut xyz = Vec::new();
        let mut occupancy = Vec::new();
        for _ in 0..3000 {
            let p = Vec3::new(
                rng.random_range(-0.5..0.5),
                rng.random_range(-0.5..0.5),
                rng.random_range(-0.5..0.5),
            );
            let inside = p.length() < 0.33 && p.x < cut;
            // Model frame Y up → caller frame Z up.
            let caller = Vec3::new(p.x, -p.z, p.y) * 100.0 + Vec3::splat(50.0);
            xyz.extend(caller.to_array());
            occupancy.push(if inside { 1.0 } else { 0.0 });
        }
        (xyz, occupancy)
    }

    fn set_samples(
        job: *mut shapemend_job,
        (xyz, occupancy): &(Vec<f32>, Vec<f32>),
    ) -> shapemend_status {
        unsafe {
            shapemend_job_set_fractured_occupancy(
                job,
                xyz.as_ptr(),
                occupancy.as_ptr(),
                occupancy.len(),
            )
        }
    }

    fn extract(job: *mut shapemend_job, part: u32) -> Result<Mesh, shapemend_status> {
        let mut out = null_mut();
        let status = unsafe { shapemend_job_extract_mesh(job, part, None, null_mut(), &mut out) };
        if status != SHAPEMEND_OK {
            assert!(out.is_null(), "output written on failure");
            return Err(status);
        }
        let mesh = unsafe { &*out }.mesh.clone();
        unsafe { shapemend_mesh_free(out) };
        Ok(mesh)
    }

    fn last_error() -> String {
        let mut buf = vec![0u8; 512];
        let n = unsafe { shapemend_last_error_message(buf.as_mut_ptr().cast(), buf.len()) };
        String::from_utf8_lossy(&buf[..n.min(511)]).into_owned()
    }

    #[derive(Default)]
    struct Recorder {
        reports: Vec<shapemend_progress>,
        /// Cancel (return non-zero) at this report count.
        stop_after: Option<usize>,
        /// Call shapemend_job_cancel on this job at that count instead of returning non-zero.
        cancel_job: Option<*mut shapemend_job>,
    }

    unsafe extern "C" fn record(userdata: *mut c_void, progress: *const shapemend_progress) -> i32 {
        // SAFETY: the tests pass a live Recorder and the library a valid report.
        let (recorder, progress) = unsafe { (&mut *userdata.cast::<Recorder>(), *progress) };
        recorder.reports.push(progress);
        if recorder.stop_after == Some(recorder.reports.len()) {
            if let Some(job) = recorder.cancel_job {
                // SAFETY: the job is live; cancel may be called at any time.
                unsafe { shapemend_job_cancel(job) };
                return 0;
            }
            return 1;
        }
        0
    }

    fn recorder_ptr(recorder: &mut Recorder) -> *mut c_void {
        (recorder as *mut Recorder).cast()
    }

    #[test]
    fn calls_out_of_order_are_bad_state_and_outputs_stay_untouched() {
        let model = load_model();
        let options = quick_options(1, 0);
        let job = new_job(model, options);
        // The engine's work sees the job's pool of THREADS workers as rayon's current pool.
        let threads = unsafe { &*job }.with_engine(&mut HostCallback::none(), |_, _| {
            Ok(rayon::current_num_threads())
        });
        assert_eq!(threads, Ok(2));
        assert_eq!(
            unsafe { shapemend_job_infer(job, None, null_mut()) },
            SHAPEMEND_ERR_BAD_STATE
        );
        assert!(
            last_error().contains("infer needs input"),
            "{}",
            last_error()
        );
        assert_eq!(
            unsafe { shapemend_job_run(job, None, null_mut()) },
            SHAPEMEND_ERR_BAD_STATE
        );
        assert_eq!(
            unsafe { shapemend_job_ttt(job, None, null_mut()) },
            SHAPEMEND_ERR_BAD_STATE
        );
        assert_eq!(
            extract(job, SHAPEMEND_PART_COMPLETE),
            Err(SHAPEMEND_ERR_BAD_STATE)
        );
        assert_eq!(
            set_samples(job, &broken_sphere_samples(0.08, 1)),
            SHAPEMEND_OK
        );
        assert_eq!(
            unsafe { shapemend_job_ttt(job, None, null_mut()) },
            SHAPEMEND_ERR_BAD_STATE
        );
        assert_eq!(
            extract(job, SHAPEMEND_PART_RESTORATION),
            Err(SHAPEMEND_ERR_BAD_STATE)
        );
        let sentinel = 0x99 as *mut shapemend_mesh;
        let mut out = sentinel;
        assert_eq!(
            unsafe {
                shapemend_job_extract_mesh(job, SHAPEMEND_PART_COMPLETE, None, null_mut(), &mut out)
            },
            SHAPEMEND_ERR_BAD_STATE
        );
        assert_eq!(out, sentinel);
        // With TTT_ITERATIONS 0, ttt after infer returns at once.
        assert_eq!(
            unsafe { shapemend_job_infer(job, None, null_mut()) },
            SHAPEMEND_OK
        );
        assert_eq!(
            unsafe { shapemend_job_ttt(job, None, null_mut()) },
            SHAPEMEND_OK
        );
        // An unknown part is refused before any work, leaving the output alone.
        assert_eq!(
            unsafe { shapemend_job_extract_mesh(job, 3, None, null_mut(), &mut out) },
            SHAPEMEND_ERR_INVALID_ARGUMENT
        );
        assert_eq!(out, sentinel);
        let mut timings = shapemend_timings {
            sampling_seconds: -1.0,
            ..shapemend_timings::default()
        };
        assert_eq!(
            unsafe { shapemend_job_timings(job, &mut timings) },
            SHAPEMEND_OK
        );
        assert!(timings.sampling_seconds >= 0.0 && timings.infer_seconds > 0.0);
        assert_eq!(
            unsafe { shapemend_job_timings(job, null_mut()) },
            SHAPEMEND_ERR_NULL_ARGUMENT
        );
        // Nothing extracted yet: no edge reached.
        let mut reached = -1;
        assert_eq!(
            unsafe { shapemend_job_reached_frame_edge(job, &mut reached) },
            SHAPEMEND_OK
        );
        assert_eq!(reached, 0);
        unsafe {
            shapemend_job_free(job);
            shapemend_options_free(options);
            shapemend_model_free(model);
        }
    }

    #[test]
    fn bad_input_is_refused_with_its_code() {
        let model = load_model();
        let job = new_job(model, null());
        let (xyz, occupancy) = broken_sphere_samples(0.08, 2);
        let n = occupancy.len();
        let occupancy_set = |xyz: &[f32], occupancy: &[f32], n: usize| unsafe {
            shapemend_job_set_fractured_occupancy(job, xyz.as_ptr(), occupancy.as_ptr(), n)
        };
        let mut nan = xyz.clone();
        nan[7] = f32::NAN;
        assert_eq!(
            occupancy_set(&nan, &occupancy, n),
            SHAPEMEND_ERR_INVALID_ARGUMENT
        );
        let mut infinite = xyz.clone();
        infinite[0] = f32::INFINITY;
        assert_eq!(
            occupancy_set(&infinite, &occupancy, n),
            SHAPEMEND_ERR_INVALID_ARGUMENT
        );
        for bad in [1.5, -0.1, f32::NAN] {
            let mut o = occupancy.clone();
            o[3] = bad;
            assert_eq!(
                occupancy_set(&xyz, &o, n),
                SHAPEMEND_ERR_INVALID_ARGUMENT,
                "{bad}"
            );
        }
        assert_eq!(
            occupancy_set(&xyz, &vec![1.0; n], n),
            SHAPEMEND_ERR_INVALID_ARGUMENT
        );
        assert_eq!(
            occupancy_set(&xyz, &vec![0.0; n], n),
            SHAPEMEND_ERR_INVALID_ARGUMENT
        );
        assert!(last_error().contains("inside and outside"));
        assert_eq!(
            occupancy_set(&xyz, &occupancy, 0),
            SHAPEMEND_ERR_INVALID_ARGUMENT
        );
        // Sizes are checked before the arrays are read.
        assert_eq!(
            occupancy_set(&xyz, &occupancy, usize::MAX / 4),
            SHAPEMEND_ERR_OUT_OF_MEMORY
        );
        assert_eq!(
            unsafe { shapemend_job_set_fractured_occupancy(job, null(), occupancy.as_ptr(), n) },
            SHAPEMEND_ERR_NULL_ARGUMENT
        );
        assert_eq!(
            unsafe { shapemend_job_set_fractured_occupancy(job, xyz.as_ptr(), null(), n) },
            SHAPEMEND_ERR_NULL_ARGUMENT
        );
        assert_eq!(
            unsafe {
                shapemend_job_set_fractured_occupancy(
                    null_mut(),
                    xyz.as_ptr(),
                    occupancy.as_ptr(),
                    n,
                )
            },
            SHAPEMEND_ERR_NULL_ARGUMENT
        );
        // A flat mesh has no inside.
        let flat = shapemend_mesh::into_raw(
            Mesh::new(
                vec![[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
                vec![[0, 1, 2]],
            )
            .unwrap(),
        );
        assert_eq!(
            unsafe { shapemend_job_set_fractured_mesh(job, flat) },
            SHAPEMEND_ERR_INVALID_ARGUMENT
        );
        assert_eq!(
            unsafe { shapemend_job_set_fractured_mesh(job, null()) },
            SHAPEMEND_ERR_NULL_ARGUMENT
        );
        assert_eq!(
            unsafe { shapemend_job_set_fractured_mesh(null_mut(), flat) },
            SHAPEMEND_ERR_NULL_ARGUMENT
        );
        // None of the refusals left input behind.
        assert_eq!(
            unsafe { shapemend_job_infer(job, None, null_mut()) },
            SHAPEMEND_ERR_BAD_STATE
        );
        for status in [
            unsafe { shapemend_job_infer(null_mut(), None, null_mut()) },
            unsafe { shapemend_job_ttt(null_mut(), None, null_mut()) },
            unsafe { shapemend_job_run(null_mut(), None, null_mut()) },
            unsafe { shapemend_job_extract_mesh(null_mut(), 0, None, null_mut(), &mut null_mut()) },
            unsafe { shapemend_job_extract_mesh(job, 0, None, null_mut(), null_mut()) },
            unsafe { shapemend_job_timings(null(), &mut shapemend_timings::default()) },
            unsafe { shapemend_job_reached_frame_edge(null(), &mut 0) },
            unsafe { shapemend_job_reached_frame_edge(job, null_mut()) },
        ] {
            assert_eq!(status, SHAPEMEND_ERR_NULL_ARGUMENT);
        }
        let mut out = 0x77 as *mut shapemend_job;
        assert_eq!(
            unsafe { shapemend_job_new(null(), null(), &mut out) },
            SHAPEMEND_ERR_NULL_ARGUMENT
        );
        assert_eq!(out, 0x77 as *mut shapemend_job);
        assert_eq!(
            unsafe { shapemend_job_new(model, null(), null_mut()) },
            SHAPEMEND_ERR_NULL_ARGUMENT
        );
        unsafe {
            shapemend_job_cancel(null_mut());
            shapemend_job_free(null_mut());
            shapemend_mesh_free(flat);
            shapemend_job_free(job);
            shapemend_model_free(model);
        }
    }

    #[test]
    fn a_run_reports_every_step_cancels_and_runs_again() {
        let model = load_model();
        let options = quick_options(4, 8);
        assert_eq!(
            unsafe { shapemend_options_set_int(options, SHAPEMEND_OPT_INFER_STARTS, 4) },
            SHAPEMEND_OK
        );
        let job = new_job(model, options);
        // The job keeps its own copy of the options and the model's networks.
        unsafe {
            shapemend_options_free(options);
            shapemend_model_free(model);
        }
        assert_eq!(
            set_samples(job, &broken_sphere_samples(0.08, 4)),
            SHAPEMEND_OK
        );

        let mut recorder = Recorder {
            stop_after: Some(5),
            ..Recorder::default()
        };
        assert_eq!(
            unsafe { shapemend_job_run(job, Some(record), recorder_ptr(&mut recorder)) },
            SHAPEMEND_CANCELLED
        );
        assert_eq!(
            recorder.reports.len(),
            5,
            "the callback's answer stops the next step"
        );
        // Cancelled during infer: extract has nothing to work on yet.
        assert_eq!(
            extract(job, SHAPEMEND_PART_COMPLETE),
            Err(SHAPEMEND_ERR_BAD_STATE)
        );

        // The infer stage counts every start: 60 iterations plus a trial of 20 for each of the
        // three further starts.
        let infer = 60 + 3 * 20;
        // shapemend_job_cancel from the callback's thread stops at the same point.
        let mut recorder = Recorder {
            stop_after: Some(infer + 2),
            cancel_job: Some(job),
            ..Recorder::default()
        };
        assert_eq!(
            unsafe { shapemend_job_run(job, Some(record), recorder_ptr(&mut recorder)) },
            SHAPEMEND_CANCELLED
        );
        assert_eq!(recorder.reports.len(), infer + 2);
        assert_eq!(recorder.reports[infer + 1].stage, SHAPEMEND_STAGE_TTT);
        // Sticky until the next run.
        assert_eq!(
            extract(job, SHAPEMEND_PART_COMPLETE),
            Err(SHAPEMEND_CANCELLED)
        );

        let mut recorder = Recorder::default();
        assert_eq!(
            unsafe { shapemend_job_run(job, Some(record), recorder_ptr(&mut recorder)) },
            SHAPEMEND_OK
        );
        let reports = &recorder.reports;
        assert_eq!(reports.len(), infer + 8);
        for (i, r) in reports.iter().enumerate() {
            let (stage, step, total) = if i < infer {
                (SHAPEMEND_STAGE_INFER, i, infer as u32)
            } else {
                (SHAPEMEND_STAGE_TTT, i - infer, 8)
            };
            assert_eq!(
                (r.stage, r.step as usize, r.total_steps),
                (stage, step, total),
                "report {i}"
            );
            assert_eq!(
                r.struct_size as usize,
                std::mem::size_of::<shapemend_progress>()
            );
            assert!(r.loss.is_finite());
        }

        let mut recorder = Recorder::default();
        let mut out = null_mut();
        assert_eq!(
            unsafe {
                shapemend_job_extract_mesh(
                    job,
                    SHAPEMEND_PART_COMPLETE,
                    Some(record),
                    recorder_ptr(&mut recorder),
                    &mut out,
                )
            },
            SHAPEMEND_OK
        );
        assert!(!recorder.reports.is_empty());
        assert!(
            recorder
                .reports
                .iter()
                .all(|r| r.stage == SHAPEMEND_STAGE_EXTRACT && r.loss.is_nan())
        );
        let complete = unsafe { &*out }.mesh.clone();
        unsafe { shapemend_mesh_free(out) };
        assert!(complete.topology().is_watertight());
        // In the caller's frame: around the samples' centre (50, 50, 50), some 66 across.
        let bbox = complete.bbox();
        assert!(
            (bbox.center() - Vec3::splat(50.0)).length() < 25.0,
            "{bbox:?}"
        );
        assert!(
            bbox.longest_side() > 30.0 && bbox.longest_side() < 120.0,
            "{bbox:?}"
        );

        // A cancelled extraction leaves the output untouched and the job usable.
        let mut recorder = Recorder {
            stop_after: Some(1),
            ..Recorder::default()
        };
        let sentinel = 0x55 as *mut shapemend_mesh;
        let mut out = sentinel;
        assert_eq!(
            unsafe {
                shapemend_job_extract_mesh(
                    job,
                    SHAPEMEND_PART_COMPLETE,
                    Some(record),
                    recorder_ptr(&mut recorder),
                    &mut out,
                )
            },
            SHAPEMEND_CANCELLED
        );
        assert_eq!(out, sentinel);
        unsafe { shapemend_job_free(job) };
    }

    #[test]
    fn cancel_from_another_thread_stops_a_run_in_flight() {
        let model = load_model();
        let options = quick_options(5, 0);
        assert_eq!(
            unsafe {
                shapemend_options_set_int(options, SHAPEMEND_OPT_INFER_ITERATIONS, 1_000_000)
            },
            SHAPEMEND_OK
        );
        let job = new_job(model, options);
        assert_eq!(
            set_samples(job, &broken_sphere_samples(0.1, 5)),
            SHAPEMEND_OK
        );
        let (started_tx, started_rx) = std::sync::mpsc::channel::<()>();
        struct Started(std::sync::mpsc::Sender<()>);
        unsafe extern "C" fn notify(userdata: *mut c_void, _: *const shapemend_progress) -> i32 {
            // SAFETY: the test passes a live Started.
            let _ = unsafe { &*userdata.cast::<Started>() }.0.send(());
            0
        }
        let shared = Shared(job);
        let canceller = std::thread::spawn(move || {
            started_rx.recv().unwrap();
            let job = shared;
            // SAFETY: the job lives until the run returns, which needs this cancel.
            unsafe { shapemend_job_cancel(job.0) };
        });
        let mut started = Started(started_tx);
        let status =
            unsafe { shapemend_job_run(job, Some(notify), (&mut started as *mut Started).cast()) };
        canceller.join().unwrap();
        assert_eq!(status, SHAPEMEND_CANCELLED);
        unsafe {
            shapemend_job_free(job);
            shapemend_options_free(options);
            shapemend_model_free(model);
        }
    }

    /// Restores `samples` and returns the complete and restoration meshes (or their codes).
    fn restore(
        model: Shared<shapemend_model>,
        seed: i64,
        cut: f32,
    ) -> [Result<Mesh, shapemend_status>; 2] {
        let options = quick_options(seed, 5);
        let job = new_job(model.0, options);
        unsafe { shapemend_options_free(options) };
        assert_eq!(
            set_samples(job, &broken_sphere_samples(cut, seed as u64)),
            SHAPEMEND_OK
        );
        assert_eq!(
            unsafe { shapemend_job_run(job, None, null_mut()) },
            SHAPEMEND_OK
        );
        let meshes = [
            extract(job, SHAPEMEND_PART_COMPLETE),
            extract(job, SHAPEMEND_PART_RESTORATION),
        ];
        unsafe { shapemend_job_free(job) };
        meshes
    }

    #[test]
    fn one_model_on_four_threads_matches_the_jobs_run_in_turn() {
        let model = Shared(load_model());
        let jobs = [(11, 0.0), (12, 0.05), (13, 0.1), (14, 0.15)];
        let in_turn: Vec<_> = jobs
            .iter()
            .map(|&(seed, cut)| restore(model, seed, cut))
            .collect();
        let at_once: Vec<_> = std::thread::scope(|scope| {
            let handles: Vec<_> = jobs
                .iter()
                .map(|&(seed, cut)| scope.spawn(move || restore(model, seed, cut)))
                .collect();
            handles.into_iter().map(|h| h.join().unwrap()).collect()
        });
        for (i, (a, b)) in in_turn.iter().zip(&at_once).enumerate() {
            let complete = a[0].as_ref().expect("the complete shape is never empty");
            assert!(!complete.is_empty());
            assert_eq!(a, b, "job {i}");
        }
        // Different inputs give different shapes: the comparison is not vacuous.
        assert_ne!(in_turn[0][0], in_turn[3][0]);
        unsafe { shapemend_model_free(model.0) };
    }

    #[test]
    fn a_clearance_that_swallows_the_part_is_an_empty_result() {
        let model = load_model();
        let options = quick_options(6, 0);
        assert_eq!(
            unsafe { shapemend_options_set_float(options, SHAPEMEND_OPT_CLEARANCE, -1e4) },
            SHAPEMEND_OK
        );
        let job = new_job(model, options);
        assert_eq!(
            set_samples(job, &broken_sphere_samples(0.0, 6)),
            SHAPEMEND_OK
        );
        assert_eq!(
            unsafe { shapemend_job_infer(job, None, null_mut()) },
            SHAPEMEND_OK
        );
        assert_eq!(
            extract(job, SHAPEMEND_PART_RESTORATION),
            Err(SHAPEMEND_ERR_EMPTY_RESULT)
        );
        // The complete shape has no clearance and is still there.
        assert!(extract(job, SHAPEMEND_PART_COMPLETE).is_ok());
        unsafe {
            shapemend_job_free(job);
            shapemend_options_free(options);
            shapemend_model_free(model);
        }
    }

    #[test]
    fn a_mesh_input_restores_and_panics_on_the_pool_are_internal_errors() {
        let model = load_model();
        let options = quick_options(7, 0);
        let job = new_job(model, options);
        // A closed sphere, Z-up caller frame: accepted and sampled.
        let sphere = shapemend_mesh::into_raw(Mesh::icosphere(Vec3::new(10.0, 20.0, 30.0), 5.0, 2));
        assert_eq!(
            unsafe { shapemend_job_set_fractured_mesh(job, sphere) },
            SHAPEMEND_OK
        );
        assert_eq!(
            unsafe { shapemend_job_run(job, None, null_mut()) },
            SHAPEMEND_OK
        );
        // The fractured part is what the samples came from: the model sees a shape there.
        let fractured = extract(job, SHAPEMEND_PART_FRACTURED).expect("a fractured part");
        let centre = fractured.bbox().center();
        assert!(
            (centre - Vec3::new(10.0, 20.0, 30.0)).length() < 5.0,
            "{centre}"
        );

        // The engine's code runs on the pool; a panic there comes back as INTERNAL with its
        // message, and the job still works afterwards.
        let status = guard(|| {
            unsafe { &*job }
                .with_engine(&mut HostCallback::none(), |_, _| -> Result<(), JobError> {
                    panic!("broken invariant in the engine")
                })
        });
        assert_eq!(status, SHAPEMEND_ERR_INTERNAL);
        assert!(last_error().contains("broken invariant in the engine"));
        assert_eq!(
            unsafe { shapemend_job_infer(job, None, null_mut()) },
            SHAPEMEND_OK
        );
        unsafe {
            shapemend_mesh_free(sphere);
            shapemend_job_free(job);
            shapemend_options_free(options);
            shapemend_model_free(model);
        }
    }

    #[test]
    fn engine_errors_map_onto_the_documented_codes() {
        use crate::restore::extract::ExtractError;
        use crate::restore::fit::OptimiseError;
        let code = |e: JobError| FfiError::from(e).status;
        assert_eq!(code(JobError::BadState("x")), SHAPEMEND_ERR_BAD_STATE);
        assert_eq!(
            code(JobError::InvalidInput("x".into())),
            SHAPEMEND_ERR_INVALID_ARGUMENT
        );
        assert_eq!(code(JobError::Cancelled), SHAPEMEND_CANCELLED);
        assert_eq!(code(JobError::EmptyResult), SHAPEMEND_ERR_EMPTY_RESULT);
        assert_eq!(
            code(JobError::Optimise(OptimiseError::Diverged(3))),
            SHAPEMEND_ERR_EMPTY_RESULT
        );
        assert_eq!(
            code(JobError::Optimise(OptimiseError::InvalidSamples(
                "x".into()
            ))),
            SHAPEMEND_ERR_INVALID_ARGUMENT
        );
        assert_eq!(
            code(JobError::Extract(ExtractError::EvaluatorLength {
                expected: 2,
                got: 1
            })),
            SHAPEMEND_ERR_INTERNAL
        );
        assert_eq!(
            code(JobError::Extract(ExtractError::InvalidConfig("x"))),
            SHAPEMEND_ERR_INVALID_ARGUMENT
        );
    }
}
