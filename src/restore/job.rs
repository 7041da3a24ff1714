//! The restore pipeline as one state machine: input → latent fit → test-time training → meshes.
//!
//! A [`RestoreJob`] borrows a loaded model and never changes it (test-time training adapts a
//! private copy), so one model can serve many jobs. Input arrives in the caller's frame and is
//! normalised from the fractured part alone; every mesh goes back in the caller's frame. The CLI
//! and the C API are thin wrappers around this type, which is why its states, errors, stages and
//! cancellation mirror the C API's (docs/C_API.md).

use std::cell::RefCell;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use glam::Vec3;
use thiserror::Error;

use super::extract::{
    ExtractConfig, ExtractError, MAX_RESOLUTION, MIN_OFFSET_RESOLUTION, extract_multires,
    largest_components, offset_solid_mesh, reaches_domain_edge,
};
use super::fit::{FitConfig, Latents, ObservedSamples, OptimiseError, Part, fit_latents_engine};
use super::join::{FractureJoin, JoinConfig, NetworkOccupancies, TriangleSides};
pub use super::options::{
    FAST_GRID_RESOLUTION, FAST_INFER_ITERATIONS, FAST_POINTS_PER_ITERATION, FAST_SAMPLE_COUNT,
    FAST_TTT_ITERATIONS, FAST_TTT_LEARNING_RATE, InvalidOptions, RestoreOptions,
};
use super::ttt::{DEFAULT_HOLDOUT_FRACTION, TttConfig, TttRun, test_time_train_engine};
use crate::geometry::sampling::{sample_box, sample_near_surface};
use crate::geometry::transform::MODEL_DOMAIN_HALF_EXTENT;
use crate::geometry::winding::WindingNumber;
use crate::geometry::{Aabb, Mesh, Occupancy, Similarity};
use crate::model::decoder::ShapeDecoder;
use crate::model::engine::{Engine, EngineError};
use crate::model::fused::GradientScope;

/// Share of the mesh samples drawn uniformly in the model domain; the rest lie near the surface.
const UNIFORM_SAMPLE_SHARE: f64 = 0.2;

/// Standard deviation (model units) of the near-surface samples of a fractured mesh.
const NEAR_SURFACE_SIGMA: f32 = 0.01;

/// The component share that keeps only the largest piece of a restoration (the printable part;
/// decoders leave blobs away from the break that a user would not print). An enclosed void's
/// surface is a piece of its own and is dropped with the rest, so a single piece is solid.
const SINGLE_PIECE: f32 = 1.0;

/// A stage of the pipeline, numbered as the C API's `SHAPEMEND_STAGE_*`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    /// Sampling the fractured input (0).
    Sampling = 0,
    /// Fitting the latent codes (1).
    Infer = 1,
    /// Test-time training (2).
    Ttt = 2,
    /// Mesh extraction (3).
    Extract = 3,
}

/// One progress report.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Progress {
    /// The running stage.
    pub stage: Stage,
    /// 0-based index of the step just finished (extraction also reports step 0 before it starts).
    pub step: usize,
    /// Steps in this stage.
    pub total_steps: usize,
    /// Loss of the step; NaN where the stage has none.
    pub loss: f32,
}

/// Progress callback; returning `false` cancels the job.
pub type ProgressFn<'a> = dyn FnMut(&Progress) -> bool + 'a;

/// Wall-clock time spent in each stage by the latest call that ran it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StageTimings {
    /// Normalising and sampling the input.
    pub sampling: Duration,
    /// The latent fit.
    pub infer: Duration,
    /// Test-time training.
    pub ttt: Duration,
    /// The latest extraction.
    pub extract: Duration,
}

/// Why a job call failed.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum JobError {
    /// The call came out of order (no input yet, or extract/ttt before infer).
    #[error("call out of order: {0}")]
    BadState(&'static str),
    /// The input or a setting cannot be used.
    #[error("invalid input: {0}")]
    InvalidInput(String),
    /// The progress callback or the cancel flag stopped the job.
    #[error("cancelled")]
    Cancelled,
    /// The operation produced nothing (e.g. no surface).
    #[error("the result is empty")]
    EmptyResult,
    /// The latent fit or test-time training failed.
    #[error(transparent)]
    Optimise(OptimiseError),
    /// Extraction or the clearance offset failed.
    #[error(transparent)]
    Extract(ExtractError),
}

impl From<OptimiseError> for JobError {
    fn from(error: OptimiseError) -> Self {
        match error {
            OptimiseError::Cancelled => Self::Cancelled,
            other => Self::Optimise(other),
        }
    }
}

impl From<ExtractError> for JobError {
    fn from(error: ExtractError) -> Self {
        match error {
            ExtractError::Cancelled => Self::Cancelled,
            ExtractError::Empty => Self::EmptyResult,
            other => Self::Extract(other),
        }
    }
}

/// The fractured input in the model frame and the transform back to the caller's.
#[derive(Debug, Clone)]
struct Input {
    observed: ObservedSamples,
    frame: Similarity,
    /// The fractured mesh's inside test in the model frame (mesh input only), for the join.
    fractured: Option<Arc<WindingNumber>>,
    /// The sides of F's triangles, found by the first join and kept for the later ones.
    triangle_sides: Option<Arc<TriangleSides>>,
}

impl Input {
    /// The join of a restoration to F (mesh input only) with `config`, classifying F's
    /// triangles with `networks`; their sides are found by the first join and reused by the
    /// later ones while the sliver stays the same ([`FractureJoin::with_sides`]).
    fn join(
        &mut self,
        config: JoinConfig,
        networks: &mut NetworkOccupancies<'_>,
    ) -> Option<FractureJoin> {
        let fractured = Arc::clone(self.fractured.as_ref()?);
        let join =
            FractureJoin::with_sides(fractured, self.triangle_sides.take(), config, networks);
        self.triangle_sides = Some(join.sides());
        Some(join)
    }
}

/// Where the job stands; each state keeps what the next calls need.
#[derive(Debug, Default)]
enum State {
    /// No input yet.
    #[default]
    Empty,
    /// Input set, nothing fitted.
    HasInput(Input),
    /// Codes fitted. `evaluator` is the engine extraction evaluates, kept from the optimisation
    /// that made it: the fit's (the model's networks, the fitted codes) or, once test-time
    /// training ran (`tuned` says what that run did), the TTT's. As an evaluator it holds no
    /// optimizer states and frees its buffers after each extraction, so a C host's many
    /// long-lived jobs hold weights and codes only.
    Inferred {
        input: Input,
        fitted: Latents,
        evaluator: Box<Engine>,
        tuned: Option<TttRun>,
    },
}

/// One restoration: set the fractured input, [`RestoreJob::run`], then [`RestoreJob::extract`]
/// the parts wanted.
#[derive(Debug)]
pub struct RestoreJob<'m> {
    model: ModelRef<'m>,
    options: RestoreOptions,
    state: State,
    cancel: Arc<AtomicBool>,
    timings: StageTimings,
    /// Whether the last extraction's surface reached the model domain's edge.
    reached_domain_edge: bool,
}

/// The job's model: borrowed from the caller, or shared with other owners (the C API's jobs,
/// which outlive any borrow).
#[derive(Debug, Clone)]
enum ModelRef<'m> {
    Borrowed(&'m ShapeDecoder),
    Shared(Arc<ShapeDecoder>),
}

impl std::ops::Deref for ModelRef<'_> {
    type Target = ShapeDecoder;

    fn deref(&self) -> &ShapeDecoder {
        match self {
            Self::Borrowed(model) => model,
            Self::Shared(model) => model,
        }
    }
}

impl RestoreJob<'static> {
    /// A job that shares ownership of `model` (it lives as long as the job needs it).
    pub fn with_shared_model(model: Arc<ShapeDecoder>, options: RestoreOptions) -> Self {
        Self::with_model(ModelRef::Shared(model), options)
    }
}

impl<'m> RestoreJob<'m> {
    /// A job without input that will restore with `model` and `options`. The options are
    /// checked ([`RestoreOptions::validate`]) when input is set, before any work.
    pub fn new(model: &'m ShapeDecoder, options: RestoreOptions) -> Self {
        Self::with_model(ModelRef::Borrowed(model), options)
    }

    fn with_model(model: ModelRef<'m>, options: RestoreOptions) -> Self {
        Self {
            model,
            options,
            state: State::Empty,
            reached_domain_edge: false,
            cancel: Arc::new(AtomicBool::new(false)),
            timings: StageTimings::default(),
        }
    }

    /// The job's settings.
    pub fn options(&self) -> &RestoreOptions {
        &self.options
    }

    /// Changes how later restorations are joined to the fractured mesh. The join is read only
    /// by [`RestoreJob::extract`], so one fit and one test-time training serve several joins.
    pub fn set_join(&mut self, join: JoinConfig) -> Result<(), JobError> {
        let previous = std::mem::replace(&mut self.options.join, join);
        self.check_options()
            .inspect_err(|_| self.options.join = previous)
    }

    /// [`RestoreOptions::validate`] as a job error.
    fn check_options(&self) -> Result<(), JobError> {
        self.options
            .validate()
            .map_err(|e| JobError::InvalidInput(format!("options: {e}")))
    }

    /// The flag that cancels the job from anywhere (another thread included): set it to `true`
    /// and the running stage stops after its current step. It stays set, and every stage
    /// refuses to start, until the next [`RestoreJob::infer`] or [`RestoreJob::run`] clears it.
    pub fn cancel_flag(&self) -> Arc<AtomicBool> {
        Arc::clone(&self.cancel)
    }

    /// Time spent in each stage.
    pub fn timings(&self) -> &StageTimings {
        &self.timings
    }

    /// True once codes have been fitted to the current input.
    pub fn is_inferred(&self) -> bool {
        matches!(self.state, State::Inferred { .. })
    }

    /// Sets the fractured part as a closed mesh in the caller's frame.
    ///
    /// The mesh is normalised ([`Similarity::normalizing_mesh`] with the job's up axis), then
    /// sampled in the model frame: a fifth of the points uniformly in the model domain, the rest
    /// near the surface, each labelled by the mesh's winding number. Drops any earlier fit.
    pub fn set_fractured_mesh(&mut self, mesh: &Mesh) -> Result<(), JobError> {
        let started = Instant::now();
        self.check_options()?;
        mesh.validate()
            .map_err(|e| JobError::InvalidInput(format!("fractured mesh: {e}")))?;
        if mesh.is_empty() {
            return Err(JobError::InvalidInput("the fractured mesh is empty".into()));
        }
        let frame =
            Similarity::normalizing_mesh_to(mesh, self.options.up_axis, self.options.frame_side)
                .ok_or_else(|| JobError::InvalidInput("the fractured mesh has no extent".into()))?;
        let model_mesh = frame.mesh_to_model(mesh);
        let uniform_count =
            ((self.options.sample_count as f64 * UNIFORM_SAMPLE_SHARE).round() as usize).max(1);
        let near_count = self.options.sample_count - uniform_count;
        let seed = self.options.seed;
        let (observed, winding) = in_pool(self.options.threads, || {
            let domain = Aabb::new(
                Vec3::splat(-MODEL_DOMAIN_HALF_EXTENT),
                Vec3::splat(MODEL_DOMAIN_HALF_EXTENT),
            );
            let mut points = sample_box(domain, uniform_count, seed);
            points.extend(sample_near_surface(
                &model_mesh,
                near_count,
                NEAR_SURFACE_SIGMA,
                seed,
            ));
            let winding = WindingNumber::new(&model_mesh);
            let fractured = winding.contains_batch(&points);
            let observed = ObservedSamples {
                points: points.iter().map(|p| p.to_array()).collect(),
                fractured,
            };
            (observed, winding)
        })?;
        // A flat or inside-out mesh labels no point inside; the fit could not use it.
        observed
            .split()
            .map_err(|e| JobError::InvalidInput(format!("fractured mesh: {e}")))?;
        self.state = State::HasInput(Input {
            observed,
            frame,
            fractured: Some(Arc::new(winding)),
            triangle_sides: None,
        });
        self.timings.sampling = started.elapsed();
        Ok(())
    }

    /// Sets the fractured part as occupancy samples in the caller's frame: `occupancy[i]` in
    /// `[0, 1]` at `points[i]`, inside F where it exceeds 0.5. Points inside and outside are
    /// both needed; the frame is normalised from the inside points' box. Drops any earlier fit.
    pub fn set_fractured_occupancy(
        &mut self,
        points: &[Vec3],
        occupancy: &[f32],
    ) -> Result<(), JobError> {
        let started = Instant::now();
        self.check_options()?;
        if points.len() != occupancy.len() {
            return Err(JobError::InvalidInput(format!(
                "{} points with {} occupancies",
                points.len(),
                occupancy.len()
            )));
        }
        if let Some(i) = points.iter().position(|p| !p.is_finite()) {
            return Err(JobError::InvalidInput(format!("point {i} is not finite")));
        }
        if let Some(i) = occupancy.iter().position(|o| !(0.0..=1.0).contains(o)) {
            return Err(JobError::InvalidInput(format!(
                "occupancy {i} ({}) is not in [0, 1]",
                occupancy[i]
            )));
        }
        let fractured: Vec<bool> = occupancy.iter().map(|&o| o > 0.5).collect();
        let inside = points
            .iter()
            .zip(&fractured)
            .filter(|(_, inside)| **inside)
            .map(|(p, _)| *p);
        let frame =
            Similarity::normalizing_to(inside, self.options.up_axis, self.options.frame_side)
                .ok_or_else(|| {
                    JobError::InvalidInput(
                        "the inside points have no extent (or there are none)".into(),
                    )
                })?;
        let observed = ObservedSamples {
            points: points
                .iter()
                .map(|&p| frame.to_model(p).to_array())
                .collect(),
            fractured,
        };
        observed
            .split()
            .map_err(|e| JobError::InvalidInput(e.to_string()))?;
        self.state = State::HasInput(Input {
            observed,
            frame,
            fractured: None,
            triangle_sides: None,
        });
        self.timings.sampling = started.elapsed();
        Ok(())
    }

    /// Fits the latent codes to the input (dropping an earlier fit and test-time training).
    /// Clears the cancel flag first. On failure the job is back to "has input".
    pub fn infer(&mut self, progress: &mut ProgressFn<'_>) -> Result<(), JobError> {
        let input = match std::mem::take(&mut self.state) {
            State::Empty => return Err(JobError::BadState("infer needs input first")),
            State::HasInput(input) | State::Inferred { input, .. } => input,
        };
        self.cancel.store(false, Ordering::SeqCst);
        let config = FitConfig {
            iterations: self.options.infer_iterations,
            points_per_iteration: self.options.points_per_iteration,
            learning_rate: self.options.infer_learning_rate,
            seed: self.options.seed,
            kernel: self.options.kernel,
            // Left to a model that was never asked (bare networks): one start.
            starts: self.options.infer_starts.max(1),
            start_iterations: self.options.infer_iterations / 3,
            ..FitConfig::default()
        };
        let started = Instant::now();
        let result = fit_latents_engine(
            &self.model,
            &input.observed,
            &config,
            &mut optimiser_callback(Stage::Infer, &self.cancel, progress),
        );
        self.timings.infer = started.elapsed();
        match result {
            Ok(engine) => {
                self.state = State::Inferred {
                    input,
                    fitted: engine.latents_of(0),
                    evaluator: Box::new(engine.into_evaluator()),
                    tuned: None,
                };
                Ok(())
            }
            Err(error) => {
                self.state = State::HasInput(input);
                Err(error.into())
            }
        }
    }

    /// Test-time trains a private copy of the networks and the fitted codes (replacing an earlier
    /// test-time training). Needs [`RestoreJob::infer`]; returns at once with
    /// `ttt_iterations == 0`. On failure the fitted codes stay usable.
    pub fn ttt(&mut self, progress: &mut ProgressFn<'_>) -> Result<(), JobError> {
        let State::Inferred {
            input,
            fitted,
            evaluator,
            tuned,
        } = &mut self.state
        else {
            return Err(JobError::BadState("ttt needs infer first"));
        };
        if self.cancel.load(Ordering::SeqCst) {
            return Err(JobError::Cancelled);
        }
        if tuned.is_some() {
            // Back to the fitted codes on the model first: what a failed or cancelled TTT leaves.
            **evaluator = Engine::new(
                &self.model,
                std::slice::from_ref(fitted),
                self.options.kernel,
                GradientScope::LatentsOnly,
            )
            .map_err(OptimiseError::from)?
            .into_evaluator();
            *tuned = None;
        }
        if self.options.ttt_iterations == 0 {
            return Ok(());
        }
        let defaults = TttConfig::default();
        let rate_scale = self.options.ttt_learning_rate / defaults.peak_lr;
        let config = TttConfig {
            steps: self.options.ttt_iterations,
            points_per_step: self.options.points_per_iteration,
            alpha: self.options.ttt_alpha,
            peak_lr: self.options.ttt_learning_rate,
            cosine_start_lr: defaults.cosine_start_lr * rate_scale,
            final_lr: defaults.final_lr * rate_scale,
            seed: self.options.seed,
            kernel: self.options.kernel,
            holdout_fraction: if self.options.ttt_early_stop {
                DEFAULT_HOLDOUT_FRACTION
            } else {
                0.0
            },
            ..defaults
        };
        let started = Instant::now();
        let labels = if self.options.join_fracture && self.options.ttt_joined_labels {
            joined_restoration_labels(evaluator, input, self.options.join)?
        } else {
            None
        };
        let result = test_time_train_engine(
            &self.model,
            fitted,
            &input.observed,
            &config,
            labels.as_deref(),
            &mut optimiser_callback(Stage::Ttt, &self.cancel, progress),
        );
        self.timings.ttt = started.elapsed();
        let (engine, run) = result?;
        **evaluator = engine.into_evaluator();
        *tuned = Some(run);
        Ok(())
    }

    /// What the last successful [`RestoreJob::ttt`] did (steps run, the step whose state it
    /// kept); `None` before test-time training, after a new fit, with `ttt_iterations == 0`,
    /// and after a failed or cancelled one.
    pub fn ttt_run(&self) -> Option<TttRun> {
        match &self.state {
            State::Inferred { tuned, .. } => *tuned,
            _ => None,
        }
    }

    /// [`RestoreJob::infer`], then [`RestoreJob::ttt`].
    pub fn run(&mut self, progress: &mut ProgressFn<'_>) -> Result<(), JobError> {
        self.infer(progress)?;
        self.ttt(progress)
    }

    /// Whether the surface of the last [`RestoreJob::extract`] came within a grid cell of the
    /// model domain's boundary: the predicted shape goes on past what the model frame holds, so
    /// the part is cut off there (a break larger than the model was trained for; README.md,
    /// "Large breaks"). False before any extraction.
    pub fn reached_domain_edge(&self) -> bool {
        self.reached_domain_edge
    }

    /// The mesh of `part` in the caller's frame, from the test-time trained networks when that
    /// ran and the fitted codes on the loaded model otherwise. Needs [`RestoreJob::infer`].
    ///
    /// A restoration from mesh input is joined to the fractured mesh (unless
    /// `join_fracture` is off), keeps only its largest piece (unless `keep_all_pieces`) and is
    /// offset by the clearance when that is not zero. The mesh is closed and outward-oriented.
    pub fn extract(&mut self, part: Part, progress: &mut ProgressFn<'_>) -> Result<Mesh, JobError> {
        let Self {
            options,
            state,
            cancel,
            timings,
            reached_domain_edge,
            ..
        } = self;
        *reached_domain_edge = false;
        let State::Inferred {
            input, evaluator, ..
        } = state
        else {
            return Err(JobError::BadState("extract needs infer first"));
        };
        if cancel.load(Ordering::SeqCst) {
            return Err(JobError::Cancelled);
        }
        if !options.clearance.is_finite() {
            return Err(JobError::InvalidInput(
                "the clearance must be finite".into(),
            ));
        }
        let engine: &mut Engine = evaluator;
        let config = ExtractConfig {
            resolution: options.grid_resolution,
            ..ExtractConfig::default()
        };
        let frame = input.frame;
        let clearance = options.clearance;
        let offset_resolution = options
            .grid_resolution
            .clamp(MIN_OFFSET_RESOLUTION, MAX_RESOLUTION);
        let cancel = &*cancel;
        let started = Instant::now();
        let result = (|| {
            // The evaluator cannot return an error: keep the first one and hand back NaN, which
            // makes the extraction stop, then report the kept error instead.
            let model_error = RefCell::new(None);
            // o_C and o_B (the part's occupancy in the first slot when `part` is not the
            // join's pair): one forward pass on the fused kernel.
            let mut network = |points: &[Vec3], part: Option<Part>| {
                let values = match part {
                    None => engine.complete_and_break(0, points),
                    Some(part) => engine
                        .occupancy(0, points, part)
                        .map(|values| (values, Vec::new())),
                };
                values_or_nan(values, points.len(), &model_error)
            };
            let join = if part == Part::Restoration && options.join_fracture {
                input.join(options.join, &mut |points: &[Vec3]| network(points, None))
            } else {
                None
            };
            let mut evaluate = |points: &[Vec3]| match &join {
                Some(join) => {
                    let (complete, break_) = network(points, None);
                    join.restoration_occupancy(points, &complete, &break_)
                }
                None => network(points, Some(part)).0,
            };
            let mut report = |done: usize, total: usize| {
                step_allowed(
                    cancel,
                    progress,
                    &Progress {
                        stage: Stage::Extract,
                        step: done.saturating_sub(1),
                        total_steps: total,
                        loss: f32::NAN,
                    },
                )
            };
            let extracted = extract_multires(&config, &mut evaluate, &mut report);
            if let Some(error) = model_error.borrow_mut().take() {
                return Err(JobError::Optimise(error));
            }
            let mut mesh = extracted?.mesh;
            *reached_domain_edge = reaches_domain_edge(&mesh, &config);
            if part == Part::Restoration && !options.keep_all_pieces {
                mesh = if let Some(join) = &join {
                    join.piece_that_continues_f(&mesh, options.seed)
                } else {
                    largest_components(&mesh, SINGLE_PIECE)
                };
            }
            if part == Part::Restoration && clearance != 0.0 {
                let distance = frame.length_to_model(clearance);
                mesh = in_pool(options.threads, || {
                    offset_solid_mesh(&mesh, distance, offset_resolution)
                })??;
            }
            if mesh.is_empty() {
                return Err(JobError::EmptyResult);
            }
            Ok(frame.mesh_to_caller(&mesh))
        })();
        engine.release_buffers();
        timings.extract = started.elapsed();
        result
    }
}

/// The networks' `values` at `count` points, or NaN at every point after keeping the first
/// error in `error`: the join's classification and the extraction take plain closures, and NaN
/// stops an extraction, after which the caller reports the kept error.
fn values_or_nan(
    values: Result<(Vec<f32>, Vec<f32>), EngineError>,
    count: usize,
    error: &RefCell<Option<OptimiseError>>,
) -> (Vec<f32>, Vec<f32>) {
    values.unwrap_or_else(|e| {
        error.borrow_mut().get_or_insert(e.into());
        (vec![f32::NAN; count], vec![f32::NAN; count])
    })
}

/// The fitted state's joined restoration at the observed points: TTT's pseudo-restoration
/// labels when F is a mesh (`None` for occupancy input). Ĉ ∧ ¬F alone labels Ĉ's overshoot over
/// F's skin as restoration, and TTT then thickens it: on examples/cup a 0.15-deep layer over the
/// bowl's floor turned the floor into fracture face and the restoration gained a disc there
/// (models/README.md).
fn joined_restoration_labels(
    evaluator: &mut Engine,
    input: &mut Input,
    join: JoinConfig,
) -> Result<Option<Vec<bool>>, JobError> {
    let error = RefCell::new(None);
    let mut networks = |points: &[Vec3]| {
        values_or_nan(
            evaluator.complete_and_break(0, points),
            points.len(),
            &error,
        )
    };
    let Some(join) = input.join(join, &mut networks) else {
        return Ok(None);
    };
    let observed = &input.observed;
    // Points inside F are never restoration: only the others are evaluated.
    let outside: Vec<usize> = (0..observed.points.len())
        .filter(|&i| !observed.fractured[i])
        .collect();
    let points: Vec<Vec3> = outside.iter().map(|&i| observed.points[i].into()).collect();
    let (complete, break_) = networks(&points);
    if let Some(error) = error.into_inner() {
        return Err(JobError::Optimise(error));
    }
    let joined = join.restoration_occupancy_outside_f(&points, &complete, &break_);
    let mut labels = vec![false; observed.points.len()];
    for (&i, &r) in outside.iter().zip(&joined) {
        labels[i] = r > 0.5;
    }
    Ok(Some(labels))
}

/// Runs `work` on a pool of `threads` workers (rayon's global pool for 0).
fn in_pool<T: Send>(threads: usize, work: impl FnOnce() -> T + Send) -> Result<T, JobError> {
    if threads == 0 {
        return Ok(work());
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| JobError::InvalidInput(format!("threads: {e}")))?;
    Ok(pool.install(work))
}

/// Reports `progress` and says whether the job may go on: not when the cancel flag is set or
/// the callback declines (which sets the flag, so the cancel is sticky).
fn step_allowed(cancel: &AtomicBool, callback: &mut ProgressFn<'_>, progress: &Progress) -> bool {
    if cancel.load(Ordering::SeqCst) {
        return false;
    }
    if !callback(progress) {
        cancel.store(true, Ordering::SeqCst);
        return false;
    }
    !cancel.load(Ordering::SeqCst)
}

/// The `(step, total, loss)` callback of the optimisers for `stage`.
fn optimiser_callback<'c>(
    stage: Stage,
    cancel: &'c AtomicBool,
    callback: &'c mut ProgressFn<'_>,
) -> impl FnMut(usize, usize, f32) -> bool + 'c {
    move |step, total, loss| {
        step_allowed(
            cancel,
            callback,
            &Progress {
                stage,
                step: step.saturating_sub(1),
                total_steps: total,
                loss,
            },
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::GridSpec;
    use crate::geometry::UpAxis;
    use crate::geometry::marching_cubes::mesh_solid;
    use crate::geometry::{Occupancy, Solid};
    use crate::train::test_support::trained_tiny;

    /// A sphere of `radius` at the origin broken by the plane x = `cut`: the part x < cut, as
    /// the tiny model's training shapes.
    struct CutSphere {
        radius: f32,
        cut: f32,
    }

    impl Occupancy for CutSphere {
        fn contains(&self, p: Vec3) -> bool {
            self.signed_distance(p) < 0.0
        }
    }

    impl Solid for CutSphere {
        fn signed_distance(&self, p: Vec3) -> f32 {
            (p.length() - self.radius).max(p.x - self.cut)
        }

        fn bounds(&self) -> Aabb {
            Aabb::new(Vec3::splat(-self.radius), Vec3::splat(self.radius))
        }
    }

    /// The broken sphere in a caller frame with Z up, in "millimetres" (×100) and shifted by
    /// 50 mm, so the job has to undo all three.
    fn caller_broken_sphere() -> Mesh {
        let model_like = mesh_solid(
            &CutSphere {
                radius: 0.33,
                cut: 0.08,
            },
            &GridSpec::cube(0.5, 41),
        );
        let to_y_up = UpAxis::Z.rotation_to_y_up();
        model_like.mapped(|p| to_y_up.transpose() * p * 100.0 + Vec3::splat(50.0))
    }

    fn quick_options() -> RestoreOptions {
        RestoreOptions {
            seed: 3,
            infer_iterations: 150,
            ttt_iterations: 20,
            points_per_iteration: 512,
            grid_resolution: 65,
            up_axis: UpAxis::Z,
            sample_count: 20_000,
            ..RestoreOptions::default()
        }
    }

    fn keep_going(_: &Progress) -> bool {
        true
    }

    /// A restoration is a non-empty watertight solid near its input in the caller's frame:
    /// inside the input's box grown by half its size (the model domain reaches 0.2 of F's size
    /// past F's box on every side).
    fn assert_printable_near_input(restoration: &Mesh, input: &Mesh) {
        assert!(!restoration.is_empty());
        assert!(restoration.topology().is_watertight());
        assert!(restoration.volume() > 0.0);
        let bbox = input.bbox();
        let grown = Aabb::new(
            bbox.min - bbox.extent() * 0.5,
            bbox.max + bbox.extent() * 0.5,
        );
        let found = restoration.bbox();
        assert!(
            grown.contains(found.min) && grown.contains(found.max),
            "{found:?} vs input {bbox:?}"
        );
    }

    #[test]
    fn calls_out_of_order_are_bad_state() {
        let (model, _) = trained_tiny();
        let mut job = RestoreJob::new(model, quick_options());
        assert!(matches!(
            job.infer(&mut keep_going),
            Err(JobError::BadState(_))
        ));
        assert!(matches!(
            job.run(&mut keep_going),
            Err(JobError::BadState(_))
        ));
        job.set_fractured_mesh(&caller_broken_sphere()).unwrap();
        assert!(matches!(
            job.ttt(&mut keep_going),
            Err(JobError::BadState(_))
        ));
        assert!(matches!(
            job.extract(Part::Restoration, &mut keep_going),
            Err(JobError::BadState(_))
        ));
        assert!(!job.is_inferred());
    }

    #[test]
    fn unusable_input_is_refused() {
        let (model, _) = trained_tiny();
        let mut job = RestoreJob::new(model, quick_options());
        let points = [Vec3::ZERO, Vec3::X, Vec3::Y, Vec3::new(3.0, 3.0, 3.0)];
        let nan = job.set_fractured_occupancy(&points, &[1.0, f32::NAN, 1.0, 0.0]);
        assert!(matches!(nan, Err(JobError::InvalidInput(_))), "{nan:?}");
        let all_inside = job.set_fractured_occupancy(&points, &[1.0; 4]);
        assert!(matches!(all_inside, Err(JobError::InvalidInput(_))));
        let short = job.set_fractured_occupancy(&points, &[1.0; 3]);
        assert!(matches!(short, Err(JobError::InvalidInput(_))));
        let empty = job.set_fractured_mesh(&Mesh::default());
        assert!(matches!(empty, Err(JobError::InvalidInput(_))));
        let flat = Mesh::new(vec![[0.0; 3]; 3], vec![[0, 1, 2]]).unwrap();
        assert!(matches!(
            job.set_fractured_mesh(&flat),
            Err(JobError::InvalidInput(_))
        ));
        // None of the refusals left input behind.
        assert!(matches!(
            job.infer(&mut keep_going),
            Err(JobError::BadState(_))
        ));
        // Valid occupancy samples are accepted.
        job.set_fractured_occupancy(&points, &[1.0, 0.9, 1.0, 0.0])
            .unwrap();
    }

    #[test]
    fn a_full_run_restores_the_sphere_in_the_caller_frame() {
        let (model, _) = trained_tiny();
        let before = model.named_tensors();
        let input = caller_broken_sphere();
        let options = RestoreOptions {
            infer_starts: 4,
            ..quick_options()
        };
        let mut job = RestoreJob::new(model, options);
        job.set_fractured_mesh(&input).unwrap();
        assert_eq!(job.ttt_run(), None);
        let mut stages = Vec::new();
        job.run(&mut |p: &Progress| {
            stages.push((p.stage, p.step, p.total_steps));
            p.loss.is_finite()
        })
        .unwrap();
        // Four starts: 150 iterations and a trial of 50 for each further start.
        let infer = 150 + 3 * 50;
        assert_eq!(stages.len(), infer + 20);
        assert_eq!(stages[0], (Stage::Infer, 0, infer));
        assert_eq!(stages[infer + 19], (Stage::Ttt, 19, 20));
        let run = job.ttt_run().expect("test-time training ran");
        assert_eq!(run.steps, 20);
        assert!(
            run.kept_step <= run.steps && run.kept_step.is_multiple_of(10),
            "{run:?}"
        );
        assert!(!job.reached_domain_edge(), "nothing extracted yet");
        let restoration = job.extract(Part::Restoration, &mut keep_going).unwrap();
        assert_printable_near_input(&restoration, &input);
        // The sphere lies well inside the model domain.
        assert!(!job.reached_domain_edge());
        let bbox = input.bbox();
        let fractured = job.extract(Part::Fractured, &mut keep_going).unwrap();
        let overlap = Aabb::new(
            fractured.bbox().min.max(bbox.min),
            fractured.bbox().max.min(bbox.max),
        );
        assert!(!overlap.is_empty(), "{:?} vs {bbox:?}", fractured.bbox());
        assert_eq!(model.named_tensors(), before);
        let timings = job.timings();
        assert!(timings.infer > Duration::ZERO && timings.extract > Duration::ZERO);
    }

    /// A model trained in a smaller frame (large breaks) sees F at that size: the job's frame
    /// scales with the frame side, and F's samples stay centred in the model domain.
    #[test]
    fn the_frame_side_sets_the_size_of_f_in_the_model_frame() {
        let (model, _) = trained_tiny();
        let input = caller_broken_sphere();
        let frame_of = |side: f32| {
            let mut job = RestoreJob::new(
                model,
                RestoreOptions {
                    frame_side: side,
                    ..quick_options()
                },
            );
            job.set_fractured_mesh(&input).unwrap();
            match &job.state {
                State::HasInput(input) => input.frame,
                _ => unreachable!("the input was just set"),
            }
        };
        let (one, half) = (frame_of(1.0), frame_of(0.5));
        assert!((half.scale - 0.5 * one.scale).abs() < 1e-6 * one.scale);
        assert!((half.translation - 0.5 * one.translation).length() < 1e-5);
    }

    #[test]
    fn cancelling_stops_within_one_step_and_a_new_run_works() {
        let (model, _) = trained_tiny();
        let options = RestoreOptions {
            infer_iterations: 40,
            ttt_iterations: 0,
            ..quick_options()
        };
        let mut job = RestoreJob::new(model, options);
        job.set_fractured_mesh(&caller_broken_sphere()).unwrap();
        let mut calls = 0;
        let result = job.run(&mut |_: &Progress| {
            calls += 1;
            calls < 3
        });
        assert_eq!(result, Err(JobError::Cancelled));
        assert_eq!(calls, 3);
        assert!(!job.is_inferred());

        job.run(&mut keep_going).unwrap();
        // The flag cancels from outside and stays set until the next run.
        job.cancel_flag().store(true, Ordering::SeqCst);
        assert_eq!(
            job.extract(Part::Complete, &mut keep_going),
            Err(JobError::Cancelled)
        );
        assert_eq!(job.ttt(&mut keep_going), Err(JobError::Cancelled));
        job.run(&mut keep_going).unwrap();
        let mut extract_calls = 0;
        let cancelled = job.extract(Part::Complete, &mut |p: &Progress| {
            assert_eq!(p.stage, Stage::Extract);
            extract_calls += 1;
            false
        });
        assert_eq!(cancelled, Err(JobError::Cancelled));
        assert_eq!(extract_calls, 1);
        job.infer(&mut keep_going).unwrap();
        let complete = job.extract(Part::Complete, &mut keep_going).unwrap();
        assert!(complete.topology().is_watertight());
    }

    #[test]
    fn a_negative_clearance_shrinks_the_restoration() {
        let (model, _) = trained_tiny();
        let input = caller_broken_sphere();
        let restore = |clearance: f32| {
            let options = RestoreOptions {
                ttt_iterations: 0,
                clearance,
                ..quick_options()
            };
            let mut job = RestoreJob::new(model, options);
            job.set_fractured_mesh(&input).unwrap();
            job.run(&mut keep_going).unwrap();
            job.extract(Part::Restoration, &mut keep_going).unwrap()
        };
        let plain = restore(0.0);
        // 1 mm on a part some 60 mm across.
        let shrunk = restore(-1.0);
        assert!(shrunk.topology().is_watertight());
        assert!(
            shrunk.volume() < plain.volume(),
            "{} vs {}",
            shrunk.volume(),
            plain.volume()
        );
        let (plain_box, shrunk_box) = (plain.bbox(), shrunk.bbox());
        assert!(shrunk_box.extent().max_element() < plain_box.extent().max_element());
    }

    /// The ground-truth restoration of [`caller_broken_sphere`]: the cap x > cut, in the same
    /// caller frame.
    fn caller_sphere_cap() -> Mesh {
        struct Cap;
        impl Occupancy for Cap {
            fn contains(&self, p: Vec3) -> bool {
                self.signed_distance(p) < 0.0
            }
        }
        impl Solid for Cap {
            fn signed_distance(&self, p: Vec3) -> f32 {
                (p.length() - 0.33).max(0.08 - p.x)
            }
            fn bounds(&self) -> Aabb {
                Aabb::new(Vec3::splat(-0.33), Vec3::splat(0.33))
            }
        }
        let to_y_up = UpAxis::Z.rotation_to_y_up();
        mesh_solid(&Cap, &GridSpec::cube(0.5, 41))
            .mapped(|p| to_y_up.transpose() * p * 100.0 + Vec3::splat(50.0))
    }

    #[test]
    fn ttt_lowers_the_restoration_chamfer_distance() {
        use crate::geometry::metrics::chamfer;
        let truth = caller_sphere_cap();
        let options = RestoreOptions {
            ttt_iterations: 60,
            ..quick_options()
        };
        let mut job = inferred_broken_sphere(options);
        let score = |job: &mut RestoreJob| {
            let mesh = job.extract(Part::Restoration, &mut keep_going).unwrap();
            chamfer(&mesh, &truth, 2000, 5).unwrap().chamfer
        };
        let before = score(&mut job);
        job.ttt(&mut keep_going).unwrap();
        let after = score(&mut job);
        assert!(after < before, "CD(R) after TTT {after} vs before {before}");
    }

    /// A job on the tiny trained model with `options`, fitted to the caller's broken sphere.
    fn inferred_broken_sphere(options: RestoreOptions) -> RestoreJob<'static> {
        let (model, _) = trained_tiny();
        let mut job = RestoreJob::new(model, options);
        job.set_fractured_mesh(&caller_broken_sphere()).unwrap();
        job.infer(&mut keep_going).unwrap();
        job
    }

    #[test]
    fn the_sides_of_f_are_found_once_for_every_extraction_of_an_input() {
        let mut job = inferred_broken_sphere(quick_options());
        let sides = |job: &RestoreJob<'_>| match &job.state {
            State::Inferred { input, .. } => input.triangle_sides.clone(),
            _ => panic!("infer leaves the job inferred"),
        };
        assert!(sides(&job).is_none(), "no join has run yet");
        let first = job.extract(Part::Restoration, &mut keep_going).unwrap();
        let found = sides(&job).expect("the join keeps the sides");
        let second = job.extract(Part::Restoration, &mut keep_going).unwrap();
        assert!(Arc::ptr_eq(&found, &sides(&job).unwrap()), "found again");
        assert_eq!(first.positions, second.positions);
        // Another sliver needs sides of its own.
        let join = JoinConfig {
            sliver: 0.5 * job.options.join.sliver,
            ..job.options.join
        };
        job.set_join(join).unwrap();
        job.extract(Part::Restoration, &mut keep_going).unwrap();
        assert_eq!(sides(&job).unwrap().sliver(), join.sliver);
    }

    #[test]
    fn ttt_labels_from_the_join_are_the_completion_outside_f_less_the_skin_overshoot() {
        let mut job = inferred_broken_sphere(quick_options());
        let join = job.options.join;
        let State::Inferred {
            input, evaluator, ..
        } = &mut job.state
        else {
            panic!("infer leaves the job inferred");
        };
        let joined = joined_restoration_labels(evaluator, input, join)
            .unwrap()
            .expect("mesh input has a join");
        assert!(input.triangle_sides.is_some(), "the sides are kept");
        let points: Vec<Vec3> = input.observed.points.iter().map(|&p| p.into()).collect();
        let complete = evaluator.occupancy(0, &points, Part::Complete).unwrap();
        let mut completion_count = 0;
        for ((&r, &c), &f) in joined.iter().zip(&complete).zip(&input.observed.fractured) {
            assert!(
                !(r && (f || c <= 0.5)),
                "a joined label inside F or outside Ĉ"
            );
            completion_count += usize::from(c > 0.5 && !f);
        }
        let joined_count = joined.iter().filter(|&&r| r).count();
        // The cap is missing, so the join labels restoration; Ĉ's skin overshoot it leaves out.
        assert!(joined_count > 0, "no restoration labels");
        assert!(
            joined_count < completion_count,
            "{joined_count} joined labels, {completion_count} of Ĉ outside F"
        );
    }

    #[test]
    fn a_real_mesh_broken_by_the_fracture_tool_restores_in_its_frame() {
        use crate::data::fracture::{FractureConfig, fracture_mesh};
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../shared/data/real-meshes/Mug/D00172.obj"
        );
        if !std::path::Path::new(path).exists() {
            eprintln!("skipped: {path} is absent (the shared data is not part of a clone)");
            return;
        }
        // The shipped mug model (committed beside the code), on a real mug.
        let model_path = concat!(env!("CARGO_MANIFEST_DIR"), "/models/mug.smm");
        let file = crate::model::file::ModelFile::load(
            std::path::Path::new(model_path),
            &burn::tensor::Device::flex(),
        )
        .unwrap();
        let model = file.decoder();
        let mesh = crate::geometry::io::read_mesh(std::path::Path::new(path)).unwrap();
        // The caller's frame: millimetres, Z up, off the origin.
        let to_y_up = UpAxis::Z.rotation_to_y_up();
        let scale = 120.0 / mesh.bbox().extent().max_element();
        let caller = mesh.mapped(|p| to_y_up.transpose() * p * scale + Vec3::new(30.0, -20.0, 5.0));
        let config = FractureConfig {
            resolution: 64,
            samples: 1000,
            ..FractureConfig::default()
        };
        let broken = fracture_mesh(&caller, &config, 2).unwrap();
        let mut job = RestoreJob::new(model, quick_options());
        job.set_fractured_mesh(&broken.fractured).unwrap();
        job.run(&mut keep_going).unwrap();
        let restoration = job.extract(Part::Restoration, &mut keep_going).unwrap();
        assert_printable_near_input(&restoration, &broken.fractured);
    }
}
