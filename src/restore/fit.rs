//! Latent fitting (METHOD §4): find z_C and z_B that explain the fractured part F.
//!
//! Only the two codes are optimised (Adam, lr 5e-3 then ×0.1 from the middle iteration on); the
//! networks are frozen and dropout is off. Every iteration draws `points_per_iteration` of the
//! observed samples, half inside F and half outside (with replacement, as the reference's random
//! indices), and minimises the four-term loss of [`crate::model::loss::fit_loss`] with the
//! reference weights (see [`FitLossWeights`] for the point-count quirk).

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::{Device, Tensor, TensorData};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::model::decoder::{DecoderError, LatentCodes, ShapeDecoder};
pub use crate::model::decoder::{Latents, Part};
use crate::model::loss::{FitLossWeights, fit_loss, scalar};

/// Adam's ε (PyTorch's default; burn's 1e-5 would swamp the tiny gradients of the scaled loss).
pub const ADAM_EPSILON: f32 = 1e-8;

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
}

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
        }
    }
}

/// Draws `count` point indices, half from `inside` and the rest from `outside`, with
/// replacement, into a `[1, count, 3]` point tensor and `[1, count]` 0/1 labels.
pub(crate) fn draw_balanced(
    observed: &ObservedSamples,
    inside: &[u32],
    outside: &[u32],
    count: usize,
    rng: &mut ChaCha8Rng,
    device: &Device,
) -> (Vec<u32>, Tensor<3>, Tensor<2>) {
    let mut indices = Vec::with_capacity(count);
    for k in 0..count {
        let side = if k < count / 2 { inside } else { outside };
        indices.push(side[rng.random_range(0..side.len())]);
    }
    let xyz: Vec<f32> = indices
        .iter()
        .flat_map(|&i| observed.points[i as usize])
        .collect();
    let labels: Vec<f32> = indices
        .iter()
        .map(|&i| f32::from(u8::from(observed.fractured[i as usize])))
        .collect();
    (
        indices,
        Tensor::<3>::from_data(TensorData::new(xyz, [1, count, 3]), device),
        Tensor::<2>::from_data(TensorData::new(labels, [1, count]), device),
    )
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
    if config.points_per_iteration < 2
        || !(config.learning_rate.is_finite() && config.learning_rate > 0.0)
    {
        return Err(OptimiseError::InvalidConfig(
            "points_per_iteration must be at least 2 and learning_rate positive".into(),
        ));
    }
    let normal = Normal::new(0.0f32, config.init_std)
        .map_err(|e| OptimiseError::InvalidConfig(e.to_string()))?;
    let (inside, outside) = observed.split()?;
    // Frozen networks on the plain device: gradients flow only into the codes.
    let frozen = model.valid();
    let plain = frozen.device().without_autodiff();
    let train_device = plain.clone().autodiff();
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let architecture = frozen.config();
    let mut codes = LatentCodes::init(&architecture, 1, || normal.sample(&mut rng), &train_device);
    let mut optimizer = AdamConfig::new().with_epsilon(ADAM_EPSILON).init();
    let decay_from = config.iterations / 2;
    for iteration in 0..config.iterations {
        let (_, xyz, fractured) = draw_balanced(
            observed,
            &inside,
            &outside,
            config.points_per_iteration,
            &mut rng,
            &plain,
        );
        let (zc, zb) = codes.tensors();
        let logits = frozen.forward(zc.clone(), zb.clone(), xyz);
        let loss = fit_loss(&logits, fractured, zc, zb, &config.weights);
        let value = scalar(&loss.total);
        if !value.is_finite() {
            return Err(OptimiseError::Diverged(iteration + 1));
        }
        let mut grads = loss.total.backward();
        let code_grads = GradientsParams::from_module(&mut grads, &codes);
        let lr = if iteration >= decay_from {
            config.learning_rate * config.decay_factor
        } else {
            config.learning_rate
        };
        codes = optimizer.step(lr, codes, code_grads);
        if !progress(iteration + 1, config.iterations, value) {
            return Err(OptimiseError::Cancelled);
        }
    }
    codes
        .to_latents()
        .pop()
        .ok_or_else(|| OptimiseError::InvalidConfig("no codes".into()))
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
