//! `shapemend_progress`: the progress report handed to a host's callback, and the relay that
//! runs engine work on a job's thread pool while every callback still happens on the host's
//! calling thread (C_API.md: "callbacks are called synchronously, on the calling thread").

use std::ffi::c_void;
use std::sync::mpsc;

use rayon::ThreadPool;

use crate::restore::job::{Progress, Stage};

/// Progress stage: sampling the fractured input.
pub const SHAPEMEND_STAGE_SAMPLING: u32 = 0;
/// Progress stage: fitting the latent codes.
pub const SHAPEMEND_STAGE_INFER: u32 = 1;
/// Progress stage: test-time training.
pub const SHAPEMEND_STAGE_TTT: u32 = 2;
/// Progress stage: mesh extraction.
pub const SHAPEMEND_STAGE_EXTRACT: u32 = 3;

// Literal values above, so cbindgen can write them; the engine's numbering must agree.
const _: () = assert!(
    SHAPEMEND_STAGE_SAMPLING == Stage::Sampling as u32
        && SHAPEMEND_STAGE_INFER == Stage::Infer as u32
        && SHAPEMEND_STAGE_TTT == Stage::Ttt as u32
        && SHAPEMEND_STAGE_EXTRACT == Stage::Extract as u32
);

/// One progress report. Fields are only ever added at the end; `struct_size` tells a host
/// compiled against an older header how much of it there is.
#[allow(non_camel_case_types)]
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct shapemend_progress {
    /// `sizeof(shapemend_progress)` of the library.
    pub struct_size: u32,
    /// `SHAPEMEND_STAGE_*`.
    pub stage: u32,
    /// 0-based step within the stage.
    pub step: u32,
    /// Steps in this stage.
    pub total_steps: u32,
    /// Current loss, NaN where the stage has none.
    pub loss: f32,
}

impl From<&Progress> for shapemend_progress {
    fn from(progress: &Progress) -> Self {
        let saturate = |n: usize| u32::try_from(n).unwrap_or(u32::MAX);
        Self {
            struct_size: std::mem::size_of::<Self>() as u32,
            stage: progress.stage as u32,
            step: saturate(progress.step),
            total_steps: saturate(progress.total_steps),
            loss: progress.loss,
        }
    }
}

/// A host progress callback: non-zero return cancels the running operation.
#[allow(non_camel_case_types)]
pub type shapemend_progress_fn =
    Option<unsafe extern "C" fn(userdata: *mut c_void, progress: *const shapemend_progress) -> i32>;

/// A host callback with its user data, called only on the thread that made the C call.
pub(crate) struct HostCallback {
    callback: shapemend_progress_fn,
    userdata: *mut c_void,
}

impl HostCallback {
    /// Wraps a possibly NULL callback and its opaque user data.
    pub(crate) fn new(callback: shapemend_progress_fn, userdata: *mut c_void) -> Self {
        Self { callback, userdata }
    }

    /// No callback: nothing to relay, the engine's own cancel flag is all that can stop it.
    pub(crate) fn none() -> Self {
        Self::new(None, std::ptr::null_mut())
    }

    /// Reports `progress`; true means "go on".
    fn report(&mut self, progress: &Progress) -> bool {
        match self.callback {
            None => true,
            Some(callback) => {
                let report = shapemend_progress::from(progress);
                // SAFETY: the host promised a callable function for its user data; the report
                // lives until the call returns, which is all the contract lets the host keep it.
                unsafe { callback(self.userdata, &report) == 0 }
            }
        }
    }
}

/// What the worker running engine code tells the host's thread.
enum ToHost<T> {
    /// A progress report waiting for the host's "go on?" answer.
    Progress(Progress),
    /// The work finished with this value.
    Done(T),
}

/// Runs `work` on `pool` (so the engine's rayon work, the network's matrix products included,
/// uses at most the pool's threads) and calls `host` on the calling thread for every progress
/// report, while the worker waits for the answer. Returns when `work` has finished, so no
/// callback ever runs after the C call returns.
///
/// A panic inside `work` is re-raised here, on the calling thread, where the export's guard
/// turns it into `SHAPEMEND_ERR_INTERNAL`.
pub(crate) fn run_on_pool<T: Send>(
    pool: &ThreadPool,
    host: &mut HostCallback,
    work: impl FnOnce(&mut dyn FnMut(&Progress) -> bool) -> T + Send,
) -> T {
    if host.callback.is_none() {
        return pool.install(|| work(&mut |_: &Progress| true));
    }
    pool.in_place_scope(|scope| {
        // All four channel ends live inside this closure: if the host side unwinds, its ends
        // are dropped before the scope waits for the worker, so the worker is never left
        // waiting for an answer that cannot come.
        let (to_host, from_worker) = mpsc::channel::<ToHost<T>>();
        let (to_worker, from_host) = mpsc::channel::<bool>();
        scope.spawn(move |_| {
            let mut relay = |progress: &Progress| {
                to_host.send(ToHost::Progress(*progress)).is_ok()
                    && from_host.recv().unwrap_or(false)
            };
            let value = work(&mut relay);
            // The host side only goes away by unwinding; then the value has no taker anyway.
            let _ = to_host.send(ToHost::Done(value));
        });
        loop {
            match from_worker.recv() {
                Ok(ToHost::Progress(progress)) => {
                    let go_on = host.report(&progress);
                    // The worker waits on this answer; it only hangs up by panicking.
                    let _ = to_worker.send(go_on);
                }
                Ok(ToHost::Done(value)) => return Some(value),
                // The worker panicked before finishing: the scope re-raises its panic below.
                Err(mpsc::RecvError) => return None,
            }
        }
    })
    .unwrap_or_else(|| unreachable!("a worker that stops without a value has panicked"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Mutex;
    use std::thread::ThreadId;

    fn pool(threads: usize) -> ThreadPool {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
    }

    struct Seen {
        thread: Option<ThreadId>,
        reports: Vec<shapemend_progress>,
        stop_at: u32,
    }

    unsafe extern "C" fn record(userdata: *mut c_void, progress: *const shapemend_progress) -> i32 {
        // SAFETY: the tests pass a live `Mutex<Seen>` and a valid report.
        let (seen, progress) = unsafe { (&*(userdata as *const Mutex<Seen>), *progress) };
        let mut seen = seen.lock().unwrap();
        assert!(seen.thread.is_none_or(|t| t == std::thread::current().id()));
        seen.thread = Some(std::thread::current().id());
        seen.reports.push(progress);
        i32::from(progress.step >= seen.stop_at)
    }

    fn report(step: usize) -> Progress {
        Progress {
            stage: Stage::Ttt,
            step,
            total_steps: 10,
            loss: 0.5,
        }
    }

    #[test]
    fn callbacks_run_on_the_calling_thread_and_work_on_the_pool() {
        let pool = pool(2);
        let seen = Mutex::new(Seen {
            thread: None,
            reports: Vec::new(),
            stop_at: 3,
        });
        let mut host = HostCallback::new(
            Some(record),
            (&seen as *const Mutex<Seen>).cast_mut().cast(),
        );
        let (worker, threads, answers) = run_on_pool(&pool, &mut host, |progress| {
            let answers: Vec<bool> = (0..5).map(|step| progress(&report(step))).collect();
            (
                std::thread::current().id(),
                rayon::current_num_threads(),
                answers,
            )
        });
        let seen = seen.into_inner().unwrap();
        assert_eq!(seen.thread, Some(std::thread::current().id()));
        assert_ne!(worker, std::thread::current().id());
        assert_eq!(threads, 2);
        assert_eq!(answers, [true, true, true, false, false]);
        assert_eq!(seen.reports.len(), 5);
        assert_eq!(
            seen.reports[1],
            shapemend_progress {
                struct_size: 20,
                stage: SHAPEMEND_STAGE_TTT,
                step: 1,
                total_steps: 10,
                loss: 0.5,
            }
        );
    }

    #[test]
    fn without_a_callback_work_still_runs_on_the_pool() {
        let pool = pool(3);
        let threads = run_on_pool(&pool, &mut HostCallback::none(), |progress| {
            assert!(progress(&report(0)));
            rayon::current_num_threads()
        });
        assert_eq!(threads, 3);
    }

    #[test]
    fn a_panic_on_the_pool_reaches_the_caller() {
        let pool = pool(1);
        let seen = Mutex::new(Seen {
            thread: None,
            reports: Vec::new(),
            stop_at: u32::MAX,
        });
        let mut host = HostCallback::new(
            Some(record),
            (&seen as *const Mutex<Seen>).cast_mut().cast(),
        );
        let caught = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            run_on_pool(&pool, &mut host, |progress| {
                progress(&report(0));
                panic!("engine bug");
            })
        }));
        assert!(caught.is_err());
        assert_eq!(seen.into_inner().unwrap().reports.len(), 1);
        // The pool is still usable afterwards.
        assert_eq!(run_on_pool(&pool, &mut HostCallback::none(), |_| 7), 7);
    }
}
