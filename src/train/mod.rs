//! Auto-decoder training of one object class (METHOD §3).
//!
//! Every training shape gets one z_C and one z_B, rows of embedding tables initialised
//! N(0, (1/√dim)²) and held to norm ≤ 1 after every step (the reference's max-norm 1). Each step
//! takes `shapes_per_batch` shapes and draws `points_per_shape` points of each in four equal
//! segments, one per target C, F, R, B, each half inside and half outside its target (the loss
//! reads each target on its own segment, see [`crate::model::loss::SegmentLabels`]). Adam
//! (β 0.9/0.999, ε 1e-8 as in PyTorch) with lr 5e-4 for the networks and 1e-3 for the codes,
//! both halved every `lr_halving_epochs` epochs.
//!
//! Determinism: all randomness (shape order, point draws, dropout) comes from ChaCha streams
//! derived from `(seed, epoch)`, so a run is reproducible for a seed and thread count, and a run
//! resumed from a checkpoint continues exactly as the uninterrupted run would (the checkpoint
//! holds the model, the codes and both optimizers' states; see [`Checkpoint`]).
//!
//! Point draws: [`crate::data::balanced::BalancedSampler`] indexes each set once; a draw costs
//! O(points drawn). Checkpoints: [`Checkpoint`]. The recipe of the shipped models:
//! [`TrainRecipe::SHIPPED`]; the validation score that picks the kept epoch: [`validation_score`].
//!
//! Kernels: a decoder pair on the CPU trains on the fused kernel ([`crate::model::fused`]; host
//! Adam states, the same update, draws and dropout masks as burn's, so both kernels follow the
//! same run to rounding), everything else (a GPU device, the DeepSDF-style baseline without a
//! break network, or `Kernel::Burn`) on burn's autodiff path. A checkpoint holds the optimizer
//! states of the kernel that wrote it and resumes only on that kernel.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use burn::tensor::Device;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};
use thiserror::Error;

mod checkpoint;
mod recipe;
mod validation;

pub use checkpoint::Checkpoint;
pub use recipe::TrainRecipe;
pub use validation::{VALIDATION_FAILURE_CD, validation_options, validation_score};

use crate::data::balanced::{BalancedSampler, TARGETS};
use crate::data::samples::SampleSet;
use crate::model::decoder::{DecoderError, LatentCodes, Latents, ShapeDecoder, ShapeDecoderConfig};
use crate::model::engine::{Engine, EngineError, OptimizerStates, Rates};
use crate::model::file::{LossSummary, ModelFileError, TrainingSummary};
use crate::model::fused::{FusedError, GradientScope, Kernel, Objective};
use crate::model::loss::code_regulariser_weight;

/// Largest norm of a training code (the reference embedding's `max_norm`).
pub const CODE_MAX_NORM: f32 = 1.0;

/// Why training could not run.
#[derive(Debug, Error)]
pub enum TrainError {
    /// A training setting is out of range.
    #[error("invalid training configuration: {0}")]
    InvalidConfig(String),
    /// The training shapes cannot be used.
    #[error("invalid training data: {0}")]
    InvalidData(String),
    /// The model configuration is invalid or does not fit a checkpoint.
    #[error(transparent)]
    Model(#[from] DecoderError),
    /// The loss became NaN or infinite.
    #[error("training diverged at epoch {epoch}, step {step} (loss {loss})")]
    Diverged {
        /// 1-based epoch.
        epoch: usize,
        /// Step within the epoch.
        step: usize,
        /// The offending loss.
        loss: f32,
    },
    /// A checkpoint could not be written or read.
    #[error("checkpoint: {0}")]
    Checkpoint(#[from] ModelFileError),
    /// The thread pool could not be built.
    #[error("cannot build a thread pool: {0}")]
    ThreadPool(String),
}

/// Settings of a training run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    /// Epochs (passes over all training shapes); the reference trains 2001.
    pub epochs: usize,
    /// Shapes per step (38 in the reference).
    pub shapes_per_batch: usize,
    /// Points per shape and step, split into four target segments (16384 in the reference);
    /// rounded down to a multiple of 4.
    pub points_per_shape: usize,
    /// Seed of every random draw.
    pub seed: u64,
    /// Rayon threads for the tensor kernels and the draws; 0 uses the current pool.
    pub threads: usize,
    /// Adam learning rate of the networks at epoch 1.
    pub network_lr: f64,
    /// Adam learning rate of the codes at epoch 1.
    pub code_lr: f64,
    /// Both rates halve every this many epochs (0: never).
    pub lr_halving_epochs: usize,
    /// Write a checkpoint every this many epochs (0: never).
    pub checkpoint_every: usize,
    /// Where checkpoints go (required when `checkpoint_every > 0`); the previous one is
    /// replaced atomically.
    pub checkpoint_path: Option<PathBuf>,
    /// Call the validation hook every this many epochs and after the last (0: never).
    pub validate_every: usize,
    /// Which implementation runs the steps ([`Kernel::Auto`]: the fused CPU kernel for a
    /// decoder pair on the CPU, burn otherwise). A checkpoint resumes on the kernel that wrote
    /// it, whose optimizer states it holds.
    #[serde(default)]
    pub kernel: Kernel,
    /// Keep the last epoch's networks even when validations ran (they are then reported, not
    /// used): for long schedules whose validation is too coarse to rank the late epochs.
    #[serde(default)]
    pub keep_last: bool,
    /// Epochs over which the networks' Fourier encodings open, coarse to fine
    /// ([`crate::model::decoder::fourier_octave_weights`], progress growing linearly with the
    /// steps); 0: every octave at full weight from the start. Fused kernel only.
    #[serde(default)]
    pub fourier_warmup_epochs: usize,
}

impl Default for TrainConfig {
    /// The reference settings (METHOD §3), GPU scale.
    fn default() -> Self {
        Self {
            epochs: 2001,
            shapes_per_batch: 38,
            points_per_shape: 16_384,
            seed: 0,
            threads: 0,
            network_lr: 5e-4,
            code_lr: 1e-3,
            lr_halving_epochs: 500,
            checkpoint_every: 0,
            checkpoint_path: None,
            validate_every: 0,
            kernel: Kernel::Auto,
            keep_last: false,
            fourier_warmup_epochs: 0,
        }
    }
}

impl TrainConfig {
    fn validate(&self) -> Result<(), TrainError> {
        let invalid = |m: &str| Err(TrainError::InvalidConfig(m.to_string()));
        if self.epochs == 0 || self.shapes_per_batch == 0 {
            return invalid("epochs and shapes_per_batch must be at least 1");
        }
        if self.points_per_shape < 4 {
            return invalid("points_per_shape must be at least 4");
        }
        if !(self.network_lr > 0.0 && self.code_lr > 0.0) {
            return invalid("learning rates must be positive");
        }
        if self.checkpoint_every > 0 && self.checkpoint_path.is_none() {
            return invalid("checkpoint_every needs a checkpoint_path");
        }
        Ok(())
    }

    /// Learning-rate factor at a 1-based epoch: `0.5^⌊(epoch − 1) / lr_halving_epochs⌋`.
    pub fn lr_factor(&self, epoch: usize) -> f64 {
        if self.lr_halving_epochs == 0 {
            return 1.0;
        }
        let halvings = (epoch.saturating_sub(1) / self.lr_halving_epochs).min(1000);
        0.5f64.powi(halvings as i32)
    }
}

/// Where a training run is, reported after every step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrainProgress {
    /// 1-based epoch.
    pub epoch: usize,
    /// Total epochs.
    pub epochs: usize,
    /// 1-based step within the epoch.
    pub step: usize,
    /// Steps per epoch.
    pub steps_per_epoch: usize,
    /// The step's total loss.
    pub loss: f32,
}

/// A validation callback: given the current networks (no autodiff, dropout off) and the 1-based
/// epoch, returns a score, lower is better (e.g. the mean Chamfer distance after fitting
/// validation shapes). The best-scoring networks are kept.
pub type ValidationHook<'a> = &'a mut (dyn FnMut(&ShapeDecoder, usize) -> f64 + Send);

/// Callbacks of a training run; all optional.
#[derive(Default)]
pub struct TrainHooks<'a> {
    /// Called after every step.
    pub progress: Option<&'a mut (dyn FnMut(&TrainProgress) + Send)>,
    /// Checked before every step; when set, training stops and returns what it has.
    pub cancel: Option<&'a AtomicBool>,
    /// See [`ValidationHook`]; runs every `validate_every` epochs and after the last.
    pub validate: Option<ValidationHook<'a>>,
}

/// The result of a training run.
#[derive(Debug)]
pub struct TrainOutcome {
    /// The networks to keep: the best by validation if a validation ran, else the last; on the
    /// plain (non-autodiff) device, ready for [`crate::model::file::ModelFile::new`].
    pub decoder: ShapeDecoder,
    /// The training shapes' codes at the end.
    pub latents: Vec<Latents>,
    /// For the model file header.
    pub summary: TrainingSummary,
    /// True when the cancel flag stopped the run early.
    pub cancelled: bool,
}

/// Trains a new model of architecture `model` on `shapes` (one per fractured training instance).
pub fn train(
    shapes: &[SampleSet],
    model: &ShapeDecoderConfig,
    config: &TrainConfig,
    device: &Device,
    hooks: TrainHooks,
) -> Result<TrainOutcome, TrainError> {
    config.validate()?;
    model.validate()?;
    let samplers = index_shapes(shapes)?;
    with_threads(config.threads, || {
        let state = TrainState::fresh(model, shapes.len(), config, device)?;
        run(state, shapes, &samplers, config, hooks)
    })
}

/// Continues the run saved in the checkpoint at `path` with the same shapes; `config.epochs` may
/// be raised to train longer. The model configuration comes from the checkpoint.
pub fn resume(
    path: &Path,
    shapes: &[SampleSet],
    config: &TrainConfig,
    device: &Device,
    hooks: TrainHooks,
) -> Result<TrainOutcome, TrainError> {
    config.validate()?;
    let samplers = index_shapes(shapes)?;
    let checkpoint = Checkpoint::read(path)?;
    with_threads(config.threads, || {
        let state = checkpoint.into_state(shapes.len(), config, device)?;
        run(state, shapes, &samplers, config, hooks)
    })
}

fn with_threads<T: Send>(
    threads: usize,
    body: impl FnOnce() -> Result<T, TrainError> + Send,
) -> Result<T, TrainError> {
    if threads == 0 {
        return body();
    }
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| TrainError::ThreadPool(e.to_string()))?
        .install(body)
}

/// Everything a run carries from step to step (and into a checkpoint).
struct TrainState {
    engine: Engine,
    /// Epochs completed.
    epochs_done: usize,
    best: Option<Best>,
    last_losses: LossSummary,
    /// Wall-clock seconds the runs before this one (a resumed checkpoint's) trained.
    seconds_before: f64,
}

struct Best {
    score: f64,
    epoch: usize,
    decoder: ShapeDecoder,
}

impl From<EngineError> for TrainError {
    fn from(error: EngineError) -> Self {
        match error {
            EngineError::Fused(FusedError::Decoder(error)) => TrainError::Model(error),
            EngineError::Fused(other) => TrainError::InvalidConfig(other.to_string()),
            EngineError::OptimizerStates(message) => {
                TrainError::Checkpoint(ModelFileError::Incompatible(message))
            }
            EngineError::Unsupported(message) => TrainError::InvalidConfig(message),
        }
    }
}

/// The engine of a run: trainable networks and the code table, codes held to norm ≤
/// [`CODE_MAX_NORM`].
fn training_engine(
    decoder: ShapeDecoder,
    codes: LatentCodes,
    kernel: Kernel,
    optimizers: Option<OptimizerStates>,
) -> Result<Engine, TrainError> {
    Ok(
        Engine::from_parts(decoder, codes, kernel, GradientScope::All, optimizers)?
            .with_code_norm_limit(CODE_MAX_NORM),
    )
}

impl TrainState {
    fn fresh(
        model: &ShapeDecoderConfig,
        shape_count: usize,
        config: &TrainConfig,
        device: &Device,
    ) -> Result<TrainState, TrainError> {
        let train_device = device.clone().autodiff();
        let mut rng = stream_rng(config.seed, u64::MAX);
        let decoder = model.init(&train_device, &mut rng)?;
        // N(0, 1/√dim) per the reference, i.e. a standard deviation of 1/√dim per table.
        let complete_std = 1.0 / (model.complete.latent_dim as f32).sqrt();
        let break_std = 1.0 / (model.break_latent_dim().max(1) as f32).sqrt();
        let complete_values = model.complete.latent_dim * shape_count;
        let mut drawn = 0usize;
        let complete_normal = normal(complete_std)?;
        let break_normal = normal(break_std)?;
        let codes = LatentCodes::init(
            model,
            shape_count,
            || {
                drawn += 1;
                if drawn <= complete_values {
                    complete_normal.sample(&mut rng)
                } else {
                    break_normal.sample(&mut rng)
                }
            },
            &train_device,
        )
        .clamp_norms(CODE_MAX_NORM);
        Ok(Self {
            engine: training_engine(decoder, codes, config.kernel, None)?,
            epochs_done: 0,
            best: None,
            last_losses: LossSummary::default(),
            seconds_before: 0.0,
        })
    }
}

fn normal(std: f32) -> Result<Normal<f32>, TrainError> {
    Normal::new(0.0, std).map_err(|e| TrainError::InvalidConfig(e.to_string()))
}

/// The generator of one purpose within a run: stream `stream` of the seed.
fn stream_rng(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream);
    rng
}

fn run(
    mut state: TrainState,
    shapes: &[SampleSet],
    samplers: &[BalancedSampler],
    config: &TrainConfig,
    mut hooks: TrainHooks,
) -> Result<TrainOutcome, TrainError> {
    let started = Instant::now();
    let model = state.engine.config();
    if config.fourier_warmup_epochs > 0 && !model.is_fourier_encoded() {
        return Err(TrainError::InvalidConfig(
            "a Fourier warm-up needs a network with a Fourier encoding".into(),
        ));
    }
    let with_break = model.break_.is_some();
    let segment = config.points_per_shape / 4;
    let steps_per_epoch = shapes.len().div_ceil(config.shapes_per_batch);
    let mut cancelled = false;

    'epochs: for epoch in state.epochs_done + 1..=config.epochs {
        let mut rng = stream_rng(config.seed, epoch as u64);
        let mut order: Vec<usize> = (0..shapes.len()).collect();
        shuffle(&mut order, &mut rng);
        let lr = config.lr_factor(epoch);
        let rates = Rates {
            network: config.network_lr * lr,
            code: config.code_lr * lr,
        };
        let code_weight = code_regulariser_weight(epoch);
        let mut sums = [0.0f64; 6];
        let mut steps = 0usize;
        for (step, batch) in order.chunks(config.shapes_per_batch).enumerate() {
            if hooks.cancel.is_some_and(|c| c.load(Ordering::Relaxed)) {
                cancelled = true;
                break 'epochs;
            }
            if config.fourier_warmup_epochs > 0 {
                let done = (epoch - 1) as f32 + step as f32 / steps_per_epoch as f32;
                state
                    .engine
                    .set_fourier_progress(done / config.fourier_warmup_epochs as f32)?;
            }
            let drawn = draw_batch(samplers, batch, segment, with_break, &mut rng);
            let [complete, fractured, restoration, break_] = &drawn.targets;
            let objective = Objective::Train {
                segment,
                complete,
                fractured,
                restoration,
                break_,
                code_weight,
            };
            let report = state
                .engine
                .step(batch, &drawn.xyz, &objective, rates, Some(&mut rng))?;
            let terms = [
                report.total,
                report.complete,
                report.break_,
                report.fractured,
                report.restoration,
                report.code,
            ];
            if !terms[0].is_finite() {
                return Err(TrainError::Diverged {
                    epoch,
                    step: step + 1,
                    loss: terms[0],
                });
            }
            for (sum, term) in sums.iter_mut().zip(terms) {
                *sum += f64::from(term);
            }
            steps += 1;
            if let Some(progress) = hooks.progress.as_mut() {
                progress(&TrainProgress {
                    epoch,
                    epochs: config.epochs,
                    step: step + 1,
                    steps_per_epoch,
                    loss: terms[0],
                });
            }
        }
        let mean = |i: usize| (sums[i] / steps.max(1) as f64) as f32;
        state.last_losses = LossSummary {
            total: mean(0),
            complete: mean(1),
            break_: mean(2),
            fractured: mean(3),
            restoration: mean(4),
            code: mean(5),
        };
        state.epochs_done = epoch;
        let validation_due = config.validate_every > 0
            && (epoch % config.validate_every == 0 || epoch == config.epochs);
        if validation_due && let Some(validate) = hooks.validate.as_mut() {
            let snapshot = state.engine.decoder()?;
            let score = validate(&snapshot, epoch);
            let better = state.best.as_ref().is_none_or(|best| score < best.score);
            if score.is_finite() && better {
                state.best = Some(Best {
                    score,
                    epoch,
                    decoder: snapshot,
                });
            }
        }
        if config.checkpoint_every > 0
            && epoch % config.checkpoint_every == 0
            && let Some(path) = &config.checkpoint_path
        {
            let seconds = state.seconds_before + started.elapsed().as_secs_f64();
            Checkpoint::from_state(&state, config, seconds)?.write(path)?;
        }
    }

    let latents = state.engine.latents();
    let (decoder, kept_epoch, validation_cd) = match state.best {
        Some(best) if !config.keep_last => (best.decoder, best.epoch, Some(best.score)),
        _ => (state.engine.decoder()?, state.epochs_done, None),
    };
    Ok(TrainOutcome {
        decoder,
        latents,
        summary: TrainingSummary {
            epochs: state.epochs_done,
            seconds: state.seconds_before + started.elapsed().as_secs_f64(),
            shapes: shapes.len(),
            final_losses: state.last_losses,
            validation_cd,
            kept_epoch,
            seed: config.seed,
        },
        cancelled,
    })
}

/// Fisher–Yates with the run's generator (rand's `shuffle` would do, but spelling it out keeps
/// the order independent of rand's implementation across versions).
fn shuffle(order: &mut [usize], rng: &mut ChaCha8Rng) {
    for i in (1..order.len()).rev() {
        let j = rng.random_range(0..=i);
        order.swap(i, j);
    }
}

fn index_shapes(shapes: &[SampleSet]) -> Result<Vec<BalancedSampler>, TrainError> {
    if shapes.is_empty() {
        return Err(TrainError::InvalidData("no training shapes".into()));
    }
    use rayon::prelude::*;
    shapes
        .par_iter()
        .enumerate()
        .map(|(i, set)| {
            BalancedSampler::new(set)
                .map_err(|e| TrainError::InvalidData(format!("shape {i}: {e}")))
        })
        .collect()
}

/// A step's points (`[S, 4·segment, 3]`) and per-target labels (`[S, segment]` each, C, F,
/// R, B; only C without a break network).
struct DrawnBatch {
    xyz: Vec<f32>,
    targets: [Vec<f32>; 4],
}

fn draw_batch(
    samplers: &[BalancedSampler],
    batch: &[usize],
    segment: usize,
    with_break: bool,
    rng: &mut ChaCha8Rng,
) -> DrawnBatch {
    let segments = if with_break { 4 } else { 1 };
    let mut xyz = Vec::with_capacity(batch.len() * segments * segment * 3);
    let mut targets: [Vec<f32>; 4] = Default::default();
    let mut indices = Vec::with_capacity(segment);
    for &shape in batch {
        let sampler = &samplers[shape];
        for (target, labels) in targets.iter_mut().enumerate().take(segments) {
            indices.clear();
            sampler.draw(target, segment, rng, &mut indices);
            let bit = TARGETS[target];
            for &i in &indices {
                xyz.extend_from_slice(&sampler.points[i as usize]);
                labels.push(f32::from(u8::from(sampler.labels[i as usize] & bit != 0)));
            }
        }
    }
    DrawnBatch { xyz, targets }
}

/// Synthetic training data and a small trained model shared by the tests of the library and of
/// the command line tool (broken spheres; not part of the supported API).
#[doc(hidden)]
pub mod test_support {
    use super::*;
    use crate::data::samples::{SampleSource, label_for};
    use std::sync::OnceLock;

    /// A sphere of `radius` at the origin broken by the plane x = `cut`: B is x < cut.
    pub fn sphere_samples(radius: f32, cut: f32, count: usize, seed: u64) -> SampleSet {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut set = SampleSet::default();
        for i in 0..count {
            let p = if i % 2 == 0 {
                [
                    rng.random_range(-0.55..0.55),
                    rng.random_range(-0.55..0.55),
                    rng.random_range(-0.55..0.55),
                ]
            } else {
                // Near the sphere's surface.
                let direction = glam::Vec3::new(
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                )
                .normalize_or(glam::Vec3::X);
                (direction * (radius + rng.random_range(-0.05..0.05))).to_array()
            };
            let inside_c = glam::Vec3::from(p).length() < radius;
            let inside_b = p[0] < cut;
            set.points.push(p);
            set.labels
                .push(label_for(inside_c, inside_b, SampleSource::Unspecified));
        }
        set
    }

    /// Four broken spheres of different radii and cuts.
    pub fn sphere_shapes() -> Vec<SampleSet> {
        [(0.2, 0.05), (0.3, 0.1), (0.4, 0.0), (0.35, 0.15)]
            .iter()
            .enumerate()
            .map(|(i, &(r, cut))| sphere_samples(r, cut, 4000, i as u64))
            .collect()
    }

    /// A fast configuration for the tiny model.
    pub fn tiny_config(epochs: usize) -> TrainConfig {
        TrainConfig {
            epochs,
            shapes_per_batch: 2,
            points_per_shape: 256,
            seed: 7,
            threads: 2,
            network_lr: 3e-3,
            code_lr: 3e-3,
            lr_halving_epochs: 0,
            ..TrainConfig::default()
        }
    }

    /// The tiny model trained on [`sphere_shapes`], trained once per test process.
    pub fn trained_tiny() -> &'static (ShapeDecoder, Vec<Latents>) {
        static TRAINED: OnceLock<(ShapeDecoder, Vec<Latents>)> = OnceLock::new();
        TRAINED.get_or_init(|| {
            let outcome = train(
                &sphere_shapes(),
                &ShapeDecoderConfig::tiny(),
                &tiny_config(150),
                &Device::flex(),
                TrainHooks::default(),
            )
            .expect("training the tiny model");
            (outcome.decoder, outcome.latents)
        })
    }
}

#[cfg(test)]
mod tests {
    use super::test_support::*;
    use super::*;

    #[test]
    fn training_reduces_the_loss_and_is_deterministic() {
        let shapes = sphere_shapes();
        let run = || {
            let mut losses = Vec::new();
            let mut progress = |p: &TrainProgress| losses.push(p.loss);
            let outcome = train(
                &shapes,
                &ShapeDecoderConfig::tiny(),
                &tiny_config(150),
                &Device::flex(),
                TrainHooks {
                    progress: Some(&mut progress),
                    ..TrainHooks::default()
                },
            )
            .unwrap();
            (outcome, losses)
        };
        let (first, losses) = run();
        assert_eq!(losses.len(), 300);
        let start: f32 = losses[..10].iter().sum::<f32>() / 10.0;
        let end: f32 = losses[losses.len() - 10..].iter().sum::<f32>() / 10.0;
        assert!(end < 0.5 * start, "loss went from {start} to {end}");
        assert!(!first.cancelled);
        assert_eq!(first.summary.epochs, 150);
        assert_eq!(first.latents.len(), 4);
        assert!(
            first
                .latents
                .iter()
                .all(|l| l.complete.iter().map(|v| v * v).sum::<f32>() <= 1.0 + 1e-5)
        );
        let (second, _) = run();
        assert_eq!(
            first.decoder.named_tensors(),
            second.decoder.named_tensors()
        );
        assert_eq!(first.latents, second.latents);
    }

    /// Trains the tiny preset on `shapes` with `config` and the `progress` and `cancel` hooks,
    /// validating every epoch with a score equal to the epoch (so epoch 1 scores best); returns
    /// the outcome and the validated epochs.
    fn train_validating_every_epoch(
        shapes: &[SampleSet],
        config: TrainConfig,
        progress: Option<&mut (dyn FnMut(&TrainProgress) + Send)>,
        cancel: Option<&AtomicBool>,
    ) -> (TrainOutcome, Vec<usize>) {
        let mut validated = Vec::new();
        let mut validate = |_: &ShapeDecoder, epoch: usize| {
            validated.push(epoch);
            epoch as f64
        };
        let outcome = train(
            shapes,
            &ShapeDecoderConfig::tiny(),
            &TrainConfig {
                validate_every: 1,
                ..config
            },
            &Device::flex(),
            TrainHooks {
                // Mapped so that the closure's lifetime shortens to this call's (no coercion
                // reaches inside an Option).
                progress: progress.map(|p| p as &mut (dyn FnMut(&TrainProgress) + Send)),
                cancel,
                validate: Some(&mut validate),
            },
        )
        .unwrap();
        (outcome, validated)
    }

    #[test]
    fn cancel_validation_and_bad_input() {
        let shapes = sphere_shapes();
        let cancel = AtomicBool::new(false);
        let mut steps = 0;
        let mut progress = |_: &TrainProgress| {
            steps += 1;
            if steps == 3 {
                cancel.store(true, Ordering::Relaxed);
            }
        };
        let (outcome, scores) = train_validating_every_epoch(
            &shapes,
            tiny_config(10),
            Some(&mut progress),
            Some(&cancel),
        );
        assert!(outcome.cancelled);
        assert_eq!(steps, 3);
        assert_eq!(outcome.summary.epochs, 1);
        assert_eq!(scores, vec![1]);
        assert_eq!(outcome.summary.kept_epoch, 1);
        assert_eq!(outcome.summary.validation_cd, Some(1.0));

        // With `keep_last` the validations still run but the last epoch's networks are kept.
        let (last, validated) = train_validating_every_epoch(
            &shapes,
            TrainConfig {
                keep_last: true,
                ..tiny_config(3)
            },
            None,
            None,
        );
        assert_eq!(validated, vec![1, 2, 3]);
        assert_eq!(last.summary.kept_epoch, 3);
        assert_eq!(last.summary.validation_cd, None);

        let empty = train(
            &[],
            &ShapeDecoderConfig::tiny(),
            &tiny_config(1),
            &Device::flex(),
            TrainHooks::default(),
        );
        assert!(matches!(empty, Err(TrainError::InvalidData(_))));
        let mut broken = shapes[0].clone();
        broken.labels.pop();
        let mismatched = train(
            &[broken],
            &ShapeDecoderConfig::tiny(),
            &tiny_config(1),
            &Device::flex(),
            TrainHooks::default(),
        );
        assert!(matches!(mismatched, Err(TrainError::InvalidData(_))));
    }

    #[test]
    fn a_fourier_warm_up_opens_the_encoding_and_resumes_exactly() {
        let shapes = sphere_shapes();
        let encoded = ShapeDecoderConfig::tiny().with_fourier_octaves(2);
        let device = Device::flex();
        let warm = |epochs: usize| TrainConfig {
            fourier_warmup_epochs: 3,
            ..tiny_config(epochs)
        };
        let run = |model: &ShapeDecoderConfig, config: &TrainConfig| {
            train(&shapes, model, config, &device, TrainHooks::default())
        };
        let straight = run(&encoded, &warm(4)).unwrap();
        let open = run(&encoded, &tiny_config(4)).unwrap();
        assert_ne!(
            straight.decoder.named_tensors(),
            open.decoder.named_tensors()
        );
        // Interrupted inside the warm-up, the resumed run opens the encoding where it stopped.
        let path = std::env::temp_dir().join(format!("shapemend-warm-{}.ckpt", std::process::id()));
        let interrupted = TrainConfig {
            checkpoint_every: 2,
            checkpoint_path: Some(path.clone()),
            ..warm(2)
        };
        run(&encoded, &interrupted).unwrap();
        let resumed = resume(&path, &shapes, &warm(4), &device, TrainHooks::default()).unwrap();
        std::fs::remove_file(&path).unwrap();
        for (a, b) in straight
            .decoder
            .named_tensors()
            .iter()
            .zip(&resumed.decoder.named_tensors())
        {
            for (x, y) in a.values.iter().zip(&b.values) {
                assert!((x - y).abs() <= 1e-6 * x.abs().max(1.0), "{}", a.name);
            }
        }
        // Nothing to open without an encoding; burn's path cannot open one.
        let plain = run(&ShapeDecoderConfig::tiny(), &warm(1));
        assert!(matches!(plain, Err(TrainError::InvalidConfig(m)) if m.contains("Fourier")));
        let burn = TrainConfig {
            kernel: Kernel::Burn,
            ..warm(1)
        };
        let refused = run(&encoded, &burn);
        assert!(matches!(refused, Err(TrainError::InvalidConfig(m)) if m.contains("fused")));
    }

    #[test]
    fn a_resumed_run_continues_exactly() {
        let shapes = sphere_shapes();
        let model = ShapeDecoderConfig::tiny();
        let device = Device::flex();
        let straight = train(
            &shapes,
            &model,
            &tiny_config(4),
            &device,
            TrainHooks::default(),
        )
        .unwrap();
        let path = std::env::temp_dir().join(format!("shapemend-ckpt-{}.ckpt", std::process::id()));
        let interrupted = TrainConfig {
            checkpoint_every: 2,
            checkpoint_path: Some(path.clone()),
            ..tiny_config(2)
        };
        let first = train(
            &shapes,
            &model,
            &interrupted,
            &device,
            TrainHooks::default(),
        )
        .unwrap();
        let mut absurd = Checkpoint::read(&path).unwrap();
        assert_eq!(absurd.epochs_done(), 2);
        // The checkpoint carries the time trained so far, which the resumed run adds to.
        let before = absurd.header.seconds;
        assert!(before > 0.0 && before <= first.summary.seconds);
        absurd.header.model.complete.hidden_layers = 1 << 40;
        absurd.header.model.complete.width = 1 << 40;
        let refused = Checkpoint::from_bytes(&absurd.to_bytes().unwrap());
        assert!(
            matches!(&refused, Err(TrainError::Checkpoint(ModelFileError::Format(m))) if m.contains("limits")),
            "{:?}",
            refused.err()
        );
        let resumed = resume(
            &path,
            &shapes,
            &tiny_config(4),
            &device,
            TrainHooks::default(),
        )
        .unwrap();
        let mut corrupt = std::fs::read(&path).unwrap();
        let middle = corrupt.len() / 2;
        corrupt[middle] ^= 1;
        std::fs::write(&path, &corrupt).unwrap();
        let refused = resume(
            &path,
            &shapes,
            &tiny_config(4),
            &device,
            TrainHooks::default(),
        );
        std::fs::remove_file(&path).unwrap();
        assert!(matches!(refused, Err(TrainError::Checkpoint(_))));
        assert_eq!(resumed.summary.epochs, 4);
        assert!(resumed.summary.seconds > before);
        let a = straight.decoder.named_tensors();
        let b = resumed.decoder.named_tensors();
        for (a, b) in a.iter().zip(&b) {
            for (x, y) in a.values.iter().zip(&b.values) {
                assert!(
                    (x - y).abs() <= 1e-6 * x.abs().max(1.0),
                    "{}: {x} vs {y}",
                    a.name
                );
            }
        }
    }

    #[test]
    fn both_kernels_train_alike_and_checkpoints_keep_their_kernel() {
        let shapes = sphere_shapes();
        let model = ShapeDecoderConfig::tiny();
        let device = Device::flex();
        let path =
            std::env::temp_dir().join(format!("shapemend-kernels-{}.ckpt", std::process::id()));
        let run = |kernel| {
            let config = TrainConfig {
                kernel,
                checkpoint_every: 3,
                checkpoint_path: Some(path.clone()),
                ..tiny_config(3)
            };
            let outcome = train(&shapes, &model, &config, &device, TrainHooks::default()).unwrap();
            (outcome, config)
        };
        let (burn, burn_config) = run(Kernel::Burn);
        let refused = resume(
            &path,
            &shapes,
            &TrainConfig {
                kernel: Kernel::Fused,
                ..burn_config.clone()
            },
            &device,
            TrainHooks::default(),
        );
        assert!(
            matches!(&refused, Err(TrainError::Checkpoint(ModelFileError::Incompatible(m))) if m.contains("burn")),
            "{:?}",
            refused.err()
        );
        let (fused, fused_config) = run(Kernel::Fused);
        let refused = resume(
            &path,
            &shapes,
            &TrainConfig {
                kernel: Kernel::Burn,
                ..fused_config
            },
            &device,
            TrainHooks::default(),
        );
        std::fs::remove_file(&path).unwrap();
        assert!(refused.is_err());
        let relative = |a: f32, b: f32| (a - b).abs() / a.abs().max(1.0);
        let losses = [
            burn.summary.final_losses.total,
            fused.summary.final_losses.total,
        ];
        assert!(
            relative(losses[0], losses[1]) < 1e-3,
            "final losses {losses:?}"
        );
        for (a, b) in burn
            .decoder
            .named_tensors()
            .iter()
            .zip(&fused.decoder.named_tensors())
        {
            let difference = a
                .values
                .iter()
                .zip(&b.values)
                .map(|(&x, &y)| relative(x, y))
                .fold(0.0, f32::max);
            assert!(difference < 1e-3, "{} differs by {difference}", a.name);
        }
        for (a, b) in burn.latents.iter().zip(&fused.latents) {
            for (x, y) in a
                .complete
                .iter()
                .chain(&a.break_)
                .zip(b.complete.iter().chain(&b.break_))
            {
                assert!(relative(*x, *y) < 1e-3, "code {x} vs {y}");
            }
        }
    }

    #[test]
    fn host_code_clamping_matches_the_table_clamp() {
        let mut table = vec![3.0f32, 4.0, 0.3, 0.4];
        crate::model::engine::clamp_row_norms(&mut table, 2, 1.0);
        assert!((table[0] - 0.6).abs() < 1e-6 && (table[1] - 0.8).abs() < 1e-6);
        assert_eq!(&table[2..], &[0.3, 0.4]);
    }

    #[test]
    fn lr_halves_on_schedule() {
        let config = TrainConfig::default();
        assert_eq!(config.lr_factor(1), 1.0);
        assert_eq!(config.lr_factor(500), 1.0);
        assert_eq!(config.lr_factor(501), 0.5);
        assert_eq!(config.lr_factor(2001), 0.0625);
    }
}
