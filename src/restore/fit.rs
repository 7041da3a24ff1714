//! Latent fitting (METHOD §4): find z_C and z_B that explain the fractured part F.
//!
//! Only the two codes are optimised (Adam, lr 5e-3 then ×0.1 from the middle iteration on); the
//! networks are frozen and dropout is off. Every iteration draws `points_per_iteration` of the
//! observed samples, half inside F and half outside (with replacement, as the reference's random
//! indices), and minimises the four-term loss of [`crate::model::loss::fit_loss`] with the
//! reference weights (see [`FitLossWeights`] for the point-count quirk).
//!
//! **Ours: several starts.** The reference starts once near the mean code. With
//! [`FitConfig::starts`] > 1 further starts from wider random codes each run a few iterations,
//! and the one with the lowest fit loss runs on: on Dataset-1 bottles the single start ended in
//! a short, wide bottle for 4 of 10 tall ones (models/README.md, "Several starts").

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::model::decoder::{DecoderError, ShapeDecoder, ShapeDecoderConfig};
pub use crate::model::decoder::{Latents, Part};
use crate::model::engine::{Engine, EngineError, Rates};
use crate::model::fused::{FusedError, GradientScope, Kernel, Objective};
use crate::model::loss::FitLossWeights;

/// Why a latent fit or a test-time training stopped without a result.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum OptimiseError {
    /// The progress callback asked to stop.
    #[error("cancelled")]
    Cancelled,
    /// The observed samples cannot be used.
    #[error("invalid observed samples: {0}")]
    InvalidSamples(String),
    /// A setting is out of range.
    #[error("invalid settings: {0}")]
    InvalidConfig(String),
    /// The model does not support the operation or the codes do not fit it.
    #[error(transparent)]
    Model(#[from] DecoderError),
    /// The loss became NaN or infinite.
    #[error("the optimisation diverged at step {0}")]
    Diverged(usize),
}

impl From<EngineError> for OptimiseError {
    fn from(error: EngineError) -> Self {
        match error {
            EngineError::Fused(error) => error.into(),
            EngineError::OptimizerStates(message) | EngineError::Unsupported(message) => {
                Self::InvalidConfig(message)
            }
        }
    }
}

impl From<FusedError> for OptimiseError {
    fn from(error: FusedError) -> Self {
        match error {
            FusedError::Decoder(error) => Self::Model(error),
            FusedError::NoBreakNetwork => {
                Self::Model(DecoderError::NoBreakNetwork(Part::Restoration))
            }
            FusedError::InvalidBatch(message) => Self::InvalidSamples(message),
            other => Self::InvalidConfig(other.to_string()),
        }
    }
}

/// What is known of the broken object: points in the model frame and whether each lies inside
/// the fractured part F.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ObservedSamples {
    /// Model-frame points.
    pub points: Vec<[f32; 3]>,
    /// `fractured[i]`: `points[i]` is inside F.
    pub fractured: Vec<bool>,
}

impl ObservedSamples {
    /// Checks lengths and finiteness and that both sides of F are present; returns the indices
    /// inside and outside F.
    pub fn split(&self) -> Result<(Vec<u32>, Vec<u32>), OptimiseError> {
        if self.points.len() != self.fractured.len() {
            return Err(OptimiseError::InvalidSamples(format!(
                "{} points with {} labels",
                self.points.len(),
                self.fractured.len()
            )));
        }
        if u32::try_from(self.points.len()).is_err() {
            return Err(OptimiseError::InvalidSamples("more than 2³² points".into()));
        }
        if let Some(i) = self
            .points
            .iter()
            .position(|p| !p.iter().all(|c| c.is_finite()))
        {
            return Err(OptimiseError::InvalidSamples(format!(
                "point {i} is not finite"
            )));
        }
        let (inside, outside): (Vec<u32>, Vec<u32>) =
            (0..self.points.len() as u32).partition(|&i| self.fractured[i as usize]);
        if inside.is_empty() || outside.is_empty() {
            return Err(OptimiseError::InvalidSamples(format!(
                "need points inside and outside F, got {} inside and {} outside",
                inside.len(),
                outside.len()
            )));
        }
        Ok((inside, outside))
    }
}

/// Settings of a latent fit; the defaults are the reference's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FitConfig {
    /// Adam iterations (1600).
    pub iterations: usize,
    /// Points drawn per iteration (8000), half inside F.
    pub points_per_iteration: usize,
    /// Initial learning rate (5e-3).
    pub learning_rate: f64,
    /// The rate is multiplied by this from iteration `iterations / 2` on (0.1).
    pub decay_factor: f64,
    /// Standard deviation of the initial codes (0.01).
    pub init_std: f32,
    /// Seed of the initial codes and the draws.
    pub seed: u64,
    /// Loss weights.
    pub weights: FitLossWeights,
    /// Which implementation runs the fit.
    #[serde(default)]
    pub kernel: Kernel,
    /// Initial codes tried (1: the reference's single start near the mean code). Every start
    /// runs `start_iterations`; the one with the lowest mean loss over the second half of them
    /// runs on to `iterations`.
    #[serde(default = "one_start")]
    pub starts: usize,
    /// Standard deviation of the codes of every start but the first (which uses `init_std`):
    /// far enough from the mean code to reach the class's other modes.
    #[serde(default = "default_start_std")]
    pub start_std: f32,
    /// Iterations each start runs before the best one is kept (at most `iterations`).
    #[serde(default)]
    pub start_iterations: usize,
}

fn one_start() -> usize {
    1
}

fn default_start_std() -> f32 {
    DEFAULT_START_STD
}

/// Default [`FitConfig::start_std`].
pub const DEFAULT_START_STD: f32 = 0.3;

impl Default for FitConfig {
    fn default() -> Self {
        Self {
            iterations: 1600,
            points_per_iteration: 8000,
            learning_rate: 5e-3,
            decay_factor: 0.1,
            init_std: 0.01,
            seed: 0,
            weights: FitLossWeights::default(),
            kernel: Kernel::Auto,
            starts: 1,
            start_std: DEFAULT_START_STD,
            start_iterations: 0,
        }
    }
}

/// Points drawn for one optimisation step: indices into the observed samples, their model-frame
/// coordinates (`[count, 3]` flat) and their F labels as 0/1.
#[derive(Debug, Clone, Default)]
pub(crate) struct Draw {
    pub indices: Vec<u32>,
    pub xyz: Vec<f32>,
    pub fractured: Vec<f32>,
    /// R̂ labels of test-time training as 0/1 (filled by its caller).
    pub pseudo_restoration: Vec<f32>,
}

impl Draw {
    /// Draws `count` point indices, half from the side inside F and the rest from the side
    /// outside, with replacement (as the reference's random indices), reusing this draw's
    /// buffers.
    pub fn balanced(&mut self, sides: Sides<'_>, count: usize, rng: &mut ChaCha8Rng) {
        let Sides {
            observed,
            inside,
            outside,
        } = sides;
        self.indices.clear();
        for k in 0..count {
            let side = if k < count / 2 { inside } else { outside };
            self.indices.push(side[rng.random_range(0..side.len())]);
        }
        self.xyz.clear();
        self.xyz.extend(
            self.indices
                .iter()
                .flat_map(|&i| observed.points[i as usize]),
        );
        self.fractured.clear();
        self.fractured.extend(
            self.indices
                .iter()
                .map(|&i| f32::from(u8::from(observed.fractured[i as usize]))),
        );
    }
}

/// The starting codes of a fit: every value drawn from N(0, init_std) by `rng`, z_C first (the
/// order of [`LatentCodes::init`], so both kernels start from the same codes).
fn initial_codes(
    architecture: &ShapeDecoderConfig,
    std: f32,
    rng: &mut ChaCha8Rng,
) -> Result<Latents, OptimiseError> {
    let normal =
        Normal::new(0.0f32, std).map_err(|e| OptimiseError::InvalidConfig(e.to_string()))?;
    let mut draw = |dim: usize| (0..dim).map(|_| normal.sample(rng)).collect();
    Ok(Latents {
        complete: draw(architecture.complete.latent_dim),
        break_: draw(architecture.break_latent_dim()),
    })
}

/// The learning rate of 0-based `iteration`: the initial rate, times the decay factor from the
/// middle iteration on.
fn fit_learning_rate(config: &FitConfig, iteration: usize) -> f64 {
    if iteration >= config.iterations / 2 {
        config.learning_rate * config.decay_factor
    } else {
        config.learning_rate
    }
}

/// Fits z_C and z_B of `model` to the observed fractured part.
///
/// `progress(step, total, loss)` runs after every iteration (step 1-based); returning `false`
/// cancels at once with [`OptimiseError::Cancelled`]. The model is not changed.
pub fn fit_latents(
    model: &ShapeDecoder,
    observed: &ObservedSamples,
    config: &FitConfig,
    progress: &mut dyn FnMut(usize, usize, f32) -> bool,
) -> Result<Latents, OptimiseError> {
    Ok(fit_latents_engine(model, observed, config, progress)?.latents_of(0))
}

/// [`fit_latents`], returning the engine that holds the fitted codes (row 0) on the model's
/// networks, so that a restore evaluates them without building another.
///
/// With several [`FitConfig::starts`] the progress total counts every start's iterations.
pub fn fit_latents_engine(
    model: &ShapeDecoder,
    observed: &ObservedSamples,
    config: &FitConfig,
    progress: &mut dyn FnMut(usize, usize, f32) -> bool,
) -> Result<Engine, OptimiseError> {
    if config.points_per_iteration < 2
        || !(config.learning_rate.is_finite() && config.learning_rate > 0.0)
    {
        return Err(OptimiseError::InvalidConfig(
            "points_per_iteration must be at least 2 and learning_rate positive".into(),
        ));
    }
    if config.starts == 0 || !(config.start_std.is_finite() && config.start_std >= 0.0) {
        return Err(OptimiseError::InvalidConfig(
            "starts must be at least 1 and start_std finite and not negative".into(),
        ));
    }
    let (inside, outside) = observed.split()?;
    let sides = Sides {
        observed,
        inside: &inside,
        outside: &outside,
    };
    // Short runs from every start, compared by the fit loss itself (no ground truth): the
    // mean code alone lands some shapes in a wrong mode of the class (a short, wide bottle for
    // a tall, narrow one) whose break network then carves a sleeve around F.
    let trial = if config.starts > 1 {
        config.start_iterations.min(config.iterations)
    } else {
        0
    };
    let total = config.iterations + (config.starts - 1) * trial;
    let mut done = 0;
    let mut best: Option<(f64, FitRun)> = None;
    for start in 0..config.starts {
        let mut run = FitRun::new(model, config, start)?;
        let tail = run.iterate(sides, config, trial, &mut done, total, progress)?;
        if best.as_ref().is_none_or(|(lowest, _)| tail < *lowest) {
            best = Some((tail, run));
        }
    }
    let (_, mut run) = best.expect("at least one start");
    run.iterate(sides, config, config.iterations, &mut done, total, progress)?;
    Ok(run.engine)
}

/// One start of the latent fit: its engine, draws and iteration count.
struct FitRun {
    engine: Engine,
    rng: ChaCha8Rng,
    draw: Draw,
    iteration: usize,
}

impl FitRun {
    /// Start `index`: the first from `init_std` and the config's seed (the reference's single
    /// start), the others from `start_std` and their own derived seeds.
    fn new(model: &ShapeDecoder, config: &FitConfig, index: usize) -> Result<Self, OptimiseError> {
        let (seed, std) = if index == 0 {
            (config.seed, config.init_std)
        } else {
            let derived = config.seed ^ (index as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
            (derived, config.start_std)
        };
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let start = initial_codes(&model.config(), std, &mut rng)?;
        let engine = Engine::new(
            model,
            std::slice::from_ref(&start),
            config.kernel,
            GradientScope::LatentsOnly,
        )?;
        Ok(Self {
            engine,
            rng,
            draw: Draw::default(),
            iteration: 0,
        })
    }

    /// Runs on until iteration `until` (0-based count, the rate schedule of the whole fit);
    /// returns the mean loss over the second half of the iterations run in this call.
    fn iterate(
        &mut self,
        sides: Sides<'_>,
        config: &FitConfig,
        until: usize,
        done: &mut usize,
        total: usize,
        progress: &mut dyn FnMut(usize, usize, f32) -> bool,
    ) -> Result<f64, OptimiseError> {
        let first = self.iteration;
        let tail_from = first + (until.saturating_sub(first)) / 2;
        let (mut tail, mut tail_count) = (0.0f64, 0usize);
        while self.iteration < until {
            self.draw
                .balanced(sides, config.points_per_iteration, &mut self.rng);
            let objective = Objective::Fit {
                fractured: &self.draw.fractured,
                weights: config.weights,
            };
            let rates = Rates {
                network: 0.0,
                code: fit_learning_rate(config, self.iteration),
            };
            let report = self
                .engine
                .step(&[0], &self.draw.xyz, &objective, rates, None)?;
            if !report.total.is_finite() {
                return Err(OptimiseError::Diverged(*done + 1));
            }
            if self.iteration >= tail_from {
                tail += f64::from(report.total);
                tail_count += 1;
            }
            self.iteration += 1;
            *done += 1;
            if !progress(*done, total, report.total) {
                return Err(OptimiseError::Cancelled);
            }
        }
        Ok(if tail_count > 0 {
            tail / tail_count as f64
        } else {
            f64::INFINITY
        })
    }
}

/// The observed samples split by side of F.
#[derive(Clone, Copy)]
pub(crate) struct Sides<'a> {
    pub observed: &'a ObservedSamples,
    pub inside: &'a [u32],
    pub outside: &'a [u32],
}

/// Occupancy of `part` at model-frame `points` (batched, no autodiff, dropout off); what mesh
/// extraction evaluates.
pub fn occupancy(
    model: &ShapeDecoder,
    latents: &Latents,
    points: &[glam::Vec3],
    part: Part,
) -> Result<Vec<f32>, OptimiseError> {
    Ok(model.occupancy(latents, points, part)?)
}

/// Balanced BCE(ô_F, F) of `latents` over all observed samples (dropout off): the mean of the
/// BCE over the points inside F and the BCE over the points outside, which is what the
/// half-inside draws of the fit and of test-time training estimate. How well codes (and
/// networks) explain the input; for tests and diagnostics.
pub fn fractured_bce(
    model: &ShapeDecoder,
    latents: &Latents,
    observed: &ObservedSamples,
) -> Result<f64, OptimiseError> {
    observed.split()?;
    let points: Vec<glam::Vec3> = observed.points.iter().map(|&p| p.into()).collect();
    let part = if model.break_.is_some() {
        Part::Fractured
    } else {
        Part::Complete
    };
    let probabilities = model.occupancy(latents, &points, part)?;
    let mut sums = [0.0f64; 2];
    let mut counts = [0usize; 2];
    for (&p, &inside) in probabilities.iter().zip(&observed.fractured) {
        let p = f64::from(p).clamp(1e-7, 1.0 - 1e-7);
        let side = usize::from(inside);
        sums[side] += if inside { -p.ln() } else { -(1.0 - p).ln() };
        counts[side] += 1;
    }
    Ok(0.5 * (sums[0] / counts[0] as f64 + sums[1] / counts[1] as f64))
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::data::samples::LABEL_FRACTURED;
    use crate::train::test_support::{sphere_samples, trained_tiny};

    /// The observed part of a broken sphere that was not in the training set.
    pub(crate) fn observed_sphere() -> ObservedSamples {
        let set = sphere_samples(0.33, 0.08, 3000, 99);
        ObservedSamples {
            fractured: set
                .labels
                .iter()
                .map(|l| l & LABEL_FRACTURED != 0)
                .collect(),
            points: set.points,
        }
    }

    pub(crate) fn quick_fit() -> FitConfig {
        FitConfig {
            iterations: 200,
            points_per_iteration: 512,
            seed: 3,
            ..FitConfig::default()
        }
    }

    #[test]
    fn fitting_beats_a_random_latent() {
        let (model, _) = trained_tiny();
        let observed = observed_sphere();
        let mut losses = Vec::new();
        let fitted = fit_latents(model, &observed, &quick_fit(), &mut |_, _, loss| {
            losses.push(loss);
            true
        })
        .unwrap();
        assert_eq!(losses.len(), 200);
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let normal = Normal::new(0.0f32, 1.0 / 8f32.sqrt()).unwrap();
        let random = Latents {
            complete: (0..8).map(|_| normal.sample(&mut rng)).collect(),
            break_: (0..8).map(|_| normal.sample(&mut rng)).collect(),
        };
        let fitted_bce = fractured_bce(model, &fitted, &observed).unwrap();
        let random_bce = fractured_bce(model, &random, &observed).unwrap();
        assert!(
            fitted_bce < 0.8 * random_bce,
            "fitted {fitted_bce} vs random {random_bce}"
        );
        // Same seed, same fit.
        let again = fit_latents(model, &observed, &quick_fit(), &mut |_, _, _| true).unwrap();
        assert_eq!(again, fitted);
    }

    /// Largest absolute difference of two code pairs.
    pub(crate) fn code_difference(a: &Latents, b: &Latents) -> f32 {
        a.complete
            .iter()
            .zip(&b.complete)
            .chain(a.break_.iter().zip(&b.break_))
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max)
    }

    /// Asserts that two kernels' per-step losses agree to 1e-4 (relative above 1).
    pub(crate) fn assert_losses_match(burn: &[f32], fused: &[f32]) {
        assert_eq!(burn.len(), fused.len());
        for (a, b) in burn.iter().zip(fused) {
            assert!((a - b).abs() <= 1e-4 * a.abs().max(1.0), "loss {a} vs {b}");
        }
    }

    #[test]
    fn both_kernels_fit_the_same_codes() {
        let (model, _) = trained_tiny();
        let observed = observed_sphere();
        let run = |kernel| {
            let config = FitConfig {
                iterations: 40,
                kernel,
                ..quick_fit()
            };
            let mut losses = Vec::new();
            let codes = fit_latents(model, &observed, &config, &mut |_, _, loss| {
                losses.push(loss);
                true
            })
            .unwrap();
            (codes, losses)
        };
        let (burn, burn_losses) = run(Kernel::Burn);
        let (fused, fused_losses) = run(Kernel::Fused);
        let (auto, _) = run(Kernel::Auto);
        assert_eq!(auto, fused, "Auto picks the fused kernel on the CPU");
        assert_losses_match(&burn_losses, &fused_losses);
        let difference = code_difference(&burn, &fused);
        assert!(difference < 1e-4, "codes differ by {difference}");
        assert_ne!(
            fused,
            initial_codes(
                &model.config(),
                quick_fit().init_std,
                &mut ChaCha8Rng::seed_from_u64(3)
            )
            .unwrap()
        );
    }

    #[test]
    fn several_starts_try_each_and_continue_the_one_with_the_lowest_loss() {
        let (model, _) = trained_tiny();
        let observed = observed_sphere();
        let (starts, trial) = (3, 40);
        let config = FitConfig {
            starts,
            start_iterations: trial,
            start_std: 1.0,
            ..quick_fit()
        };
        let mut steps = Vec::new();
        let engine = fit_latents_engine(model, &observed, &config, &mut |step, total, loss| {
            steps.push((step, total, loss));
            true
        })
        .unwrap();
        let total = config.iterations + (starts - 1) * trial;
        assert_eq!(steps.len(), total);
        assert!(
            steps
                .iter()
                .enumerate()
                .all(|(i, &(step, all, _))| step == i + 1 && all == total)
        );
        // Each start's trial is one block of the progress; its second half decides.
        let tail = |start: usize| -> f64 {
            let block = &steps[start * trial + trial / 2..(start + 1) * trial];
            block.iter().map(|s| f64::from(s.2)).sum::<f64>() / block.len() as f64
        };
        let winner = (0..starts)
            .min_by(|&a, &b| tail(a).total_cmp(&tail(b)))
            .unwrap();
        // The result is that start run alone to the end: the trial pauses it, nothing else.
        let (inside, outside) = observed.split().unwrap();
        let sides = Sides {
            observed: &observed,
            inside: &inside,
            outside: &outside,
        };
        let mut alone = FitRun::new(model, &config, winner).unwrap();
        let mut done = 0;
        alone
            .iterate(
                sides,
                &config,
                config.iterations,
                &mut done,
                total,
                &mut |_, _, _| true,
            )
            .unwrap();
        assert_eq!(engine.latents_of(0), alone.engine.latents_of(0));
        // The starts really differ: the wide ones begin far from the mean code.
        assert!(tail(1) != tail(0) && tail(2) != tail(0));
        for bad in [
            FitConfig {
                starts: 0,
                ..quick_fit()
            },
            FitConfig {
                start_std: f32::NAN,
                ..quick_fit()
            },
        ] {
            assert!(matches!(
                fit_latents(model, &observed, &bad, &mut |_, _, _| true),
                Err(OptimiseError::InvalidConfig(_))
            ));
        }
    }

    #[test]
    fn cancelling_stops_within_one_step() {
        let (model, _) = trained_tiny();
        let mut calls = 0;
        let result = fit_latents(
            model,
            &observed_sphere(),
            &quick_fit(),
            &mut |step, total, _| {
                calls += 1;
                assert_eq!(total, 200);
                step < 5
            },
        );
        assert_eq!(result, Err(OptimiseError::Cancelled));
        assert_eq!(calls, 5);
    }

    #[test]
    fn unusable_samples_are_refused() {
        let (model, _) = trained_tiny();
        let mut all_inside = observed_sphere();
        all_inside.fractured.iter_mut().for_each(|f| *f = true);
        assert!(matches!(
            fit_latents(model, &all_inside, &quick_fit(), &mut |_, _, _| true),
            Err(OptimiseError::InvalidSamples(_))
        ));
        let mut nan = observed_sphere();
        nan.points[3][1] = f32::NAN;
        assert!(matches!(
            fit_latents(model, &nan, &quick_fit(), &mut |_, _, _| true),
            Err(OptimiseError::InvalidSamples(_))
        ));
        assert!(
            fit_latents(
                model,
                &ObservedSamples::default(),
                &quick_fit(),
                &mut |_, _, _| true
            )
            .is_err()
        );
    }
}
