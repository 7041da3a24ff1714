//! Test-time training (METHOD §5): adapt a private copy of the networks, and the codes, to the
//! one object being restored.
//!
//! Pseudo-labels are fixed once at the start from the latent fit: Ĉ = (o_C > 0.5) at the
//! observed sample points (the reference extracts the o_C = 0.5 mesh and tests its inside; the
//! threshold at the points is the same set without the meshing step), and R̂ = Ĉ ∧ ¬F, or the
//! caller's own R̂ (the job passes its join's restoration, so that Ĉ's overshoot over F's skin is
//! not trained as restoration: [`test_time_train_engine`]). Then every
//! weight and both codes are trained with dropout on against
//! `BCE(ô_F, F) + α·BCE(ô_R, R̂) + 1e-10·(−log mean ô_R)`, by Adam with a linear warm-up to the
//! peak rate over the first tenth of the steps and a cosine from 4e-3 down to 1e-3 after it.
//! The model passed in never changes, so one loaded model can serve many jobs at once.
//!
//! **Ours: a stopping rule without ground truth.** The reference runs a fixed 3000 steps, and
//! with small models long runs over-fit F and grow restoration volume away from the break. A
//! share of the observed points ([`TttConfig::holdout_fraction`]) is held back from the steps;
//! every [`TttConfig::check_every`] steps the TTT objective is measured on them (balanced by side
//! of F, dropout off), the best state so far is kept, and training stops after
//! [`TttConfig::patience`] checks without a new best. The result is the best state, which may be
//! the fitted one itself: then test-time training changes nothing.

use glam::Vec3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::fit::{Draw, Latents, ObservedSamples, OptimiseError, Part, Sides};
use crate::model::decoder::{DecoderError, ShapeDecoder};
use crate::model::engine::{Engine, Rates};
use crate::model::fused::{GradientScope, Kernel, Objective};

/// Settings of a test-time training; the defaults are the reference's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TttConfig {
    /// Adam steps (3000).
    pub steps: usize,
    /// Observed points per step (16384, "one object per step"), half inside F.
    pub points_per_step: usize,
    /// Weight α of the pseudo-label term (0.1).
    pub alpha: f32,
    /// Learning rate reached at the end of the warm-up (5e-3).
    pub peak_lr: f64,
    /// Share of the steps spent warming up (0.1: 300 of 3000).
    pub warmup_fraction: f64,
    /// Rate at the start of the cosine (4e-3).
    pub cosine_start_lr: f64,
    /// Rate at the last step (1e-3).
    pub final_lr: f64,
    /// o_C above this counts as inside the predicted completion Ĉ (0.5).
    pub complete_threshold: f32,
    /// Seed of the draws and the dropout masks.
    pub seed: u64,
    /// Which implementation runs the training.
    #[serde(default)]
    pub kernel: Kernel,
    /// Share of the observed points held back to decide when to stop (0: no stopping rule,
    /// all `steps` run and the last state is the result).
    #[serde(default)]
    pub holdout_fraction: f64,
    /// Steps between two measurements of the held-back loss.
    #[serde(default = "default_check_every")]
    pub check_every: usize,
    /// Measurements without a new best after which training stops.
    #[serde(default = "default_patience")]
    pub patience: usize,
}

fn default_check_every() -> usize {
    DEFAULT_CHECK_EVERY
}

fn default_patience() -> usize {
    DEFAULT_PATIENCE
}

/// Default [`TttConfig::holdout_fraction`] of the interactive settings.
pub const DEFAULT_HOLDOUT_FRACTION: f64 = 0.1;
/// Default [`TttConfig::check_every`].
pub const DEFAULT_CHECK_EVERY: usize = 10;
/// Default [`TttConfig::patience`].
pub const DEFAULT_PATIENCE: usize = 3;
/// Most held-back points measured per side of F at a check.
const MAX_HELD_OUT_PER_SIDE: usize = 2048;

impl Default for TttConfig {
    fn default() -> Self {
        Self {
            steps: 3000,
            points_per_step: 16_384,
            alpha: 0.1,
            peak_lr: 5e-3,
            warmup_fraction: 0.1,
            cosine_start_lr: 4e-3,
            final_lr: 1e-3,
            complete_threshold: 0.5,
            seed: 0,
            kernel: Kernel::Auto,
            holdout_fraction: 0.0,
            check_every: DEFAULT_CHECK_EVERY,
            patience: DEFAULT_PATIENCE,
        }
    }
}

impl TttConfig {
    /// Learning rate of 0-based `step`: linear from `peak_lr / warm-up` to `peak_lr` over the
    /// warm-up, then a half cosine from `cosine_start_lr` to `final_lr` at the last step.
    pub fn learning_rate(&self, step: usize) -> f64 {
        let warmup = ((self.steps as f64 * self.warmup_fraction).round() as usize).min(self.steps);
        if step < warmup {
            return self.peak_lr * (step + 1) as f64 / warmup as f64;
        }
        let span = self.steps.saturating_sub(warmup + 1).max(1);
        let t = ((step - warmup) as f64 / span as f64).min(1.0);
        self.final_lr
            + (self.cosine_start_lr - self.final_lr)
                * 0.5
                * (1.0 + (std::f64::consts::PI * t).cos())
    }
}

/// Pseudo-restoration labels R̂ = (o_C > threshold) ∧ ¬F at the observed points.
pub fn pseudo_restoration(
    model: &ShapeDecoder,
    latents: &Latents,
    observed: &ObservedSamples,
    threshold: f32,
) -> Result<Vec<bool>, OptimiseError> {
    let points: Vec<Vec3> = observed.points.iter().map(|&p| p.into()).collect();
    let complete = model.occupancy(latents, &points, Part::Complete)?;
    Ok(label_pseudo_restoration(&complete, observed, threshold))
}

fn label_pseudo_restoration(
    complete: &[f32],
    observed: &ObservedSamples,
    threshold: f32,
) -> Vec<bool> {
    complete
        .iter()
        .zip(&observed.fractured)
        .map(|(&c, &f)| c > threshold && !f)
        .collect()
}

/// The observed points held back from the steps, balanced by side of F, with their labels.
struct HeldOut {
    points: Vec<Vec3>,
    fractured: Vec<bool>,
    pseudo_restoration: Vec<bool>,
    alpha: f32,
}

impl HeldOut {
    /// Splits `inside` and `outside` (indices of observed points): returns the indices left for
    /// training and the held-back set (None when the fraction holds nothing back on a side).
    fn split(
        sides: Sides<'_>,
        pseudo: &[bool],
        config: &TttConfig,
    ) -> (Vec<u32>, Vec<u32>, Option<HeldOut>) {
        let fraction = if config.holdout_fraction.is_finite() {
            config.holdout_fraction.clamp(0.0, 0.5)
        } else {
            0.0
        };
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed ^ HOLDOUT_SEED_STREAM);
        let mut split_side = |side: &[u32]| {
            let held = ((side.len() as f64 * fraction) as usize).min(MAX_HELD_OUT_PER_SIDE);
            let mut order = side.to_vec();
            // A partial Fisher–Yates shuffle picks the held-back points uniformly.
            for k in 0..held {
                let j = rng.random_range(k..order.len());
                order.swap(k, j);
            }
            let train = order.split_off(held);
            (train, order)
        };
        let (train_inside, held_inside) = split_side(sides.inside);
        let (train_outside, held_outside) = split_side(sides.outside);
        if held_inside.is_empty()
            || held_outside.is_empty()
            || train_inside.is_empty()
            || train_outside.is_empty()
        {
            return (sides.inside.to_vec(), sides.outside.to_vec(), None);
        }
        let held: Vec<u32> = held_inside.into_iter().chain(held_outside).collect();
        let held_out = HeldOut {
            points: held
                .iter()
                .map(|&i| sides.observed.points[i as usize].into())
                .collect(),
            fractured: held
                .iter()
                .map(|&i| sides.observed.fractured[i as usize])
                .collect(),
            pseudo_restoration: held.iter().map(|&i| pseudo[i as usize]).collect(),
            alpha: config.alpha,
        };
        (train_inside, train_outside, Some(held_out))
    }

    /// The TTT objective on the held-back points from their o_F and o_R: BCE(ô_F, F) averaged
    /// per side of F, plus α·BCE(ô_R, R̂).
    fn loss(&self, fractured: &[f32], restoration: &[f32]) -> f32 {
        let bce = |p: f32, label: bool| {
            let p = p.clamp(1e-6, 1.0 - 1e-6);
            -(if label { p.ln() } else { (1.0 - p).ln() })
        };
        let mut side_sum = [0.0f64; 2];
        let mut side_count = [0usize; 2];
        let mut pseudo = 0.0f64;
        for k in 0..self.points.len() {
            let side = usize::from(self.fractured[k]);
            side_sum[side] += f64::from(bce(fractured[k], self.fractured[k]));
            side_count[side] += 1;
            pseudo += f64::from(bce(restoration[k], self.pseudo_restoration[k]));
        }
        let data = (0..2)
            .map(|s| side_sum[s] / side_count[s].max(1) as f64)
            .sum::<f64>()
            / 2.0;
        (data + f64::from(self.alpha) * pseudo / self.points.len().max(1) as f64) as f32
    }
}

/// What one test-time training did: how far it ran and which state it returned.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct TttRun {
    /// Steps trained before the run ended (the configured steps, or fewer when the stopping
    /// rule ended it).
    pub steps: usize,
    /// The step whose state is the result: 0 is the fitted state itself (no check improved on
    /// it), `steps` the last one (always so without the stopping rule).
    pub kept_step: usize,
}

/// Stream mixed into the seed of the held-back split, so it differs from the step draws.
const HOLDOUT_SEED_STREAM: u64 = 0x7e1d_0b0c;

/// The stopping rule's bookkeeping: the best held-back loss and how long ago it was seen.
struct Plateau {
    best: f32,
    checks_since_best: usize,
    patience: usize,
}

impl Plateau {
    fn new(initial: f32, patience: usize) -> Self {
        Self {
            best: initial,
            checks_since_best: 0,
            patience: patience.max(1),
        }
    }

    /// Records a measurement; returns whether it is a new best.
    fn improved(&mut self, loss: f32) -> bool {
        if loss.is_finite() && loss < self.best {
            self.best = loss;
            self.checks_since_best = 0;
            true
        } else {
            self.checks_since_best += 1;
            false
        }
    }

    fn exhausted(&self) -> bool {
        self.checks_since_best >= self.patience
    }
}

/// Whether 0-based `step` ends with a check of the held-back loss: every `check_every` steps
/// and the last step, so no trained step goes unjudged.
fn is_check_step(config: &TttConfig, step: usize) -> bool {
    (step + 1).is_multiple_of(config.check_every.max(1)) || step + 1 == config.steps
}

/// Trains a private copy of `model` and the codes `latents` on the observed object and returns
/// both (the networks without autodiff, ready for extraction).
///
/// `progress(step, total, loss)` runs after every step; returning `false` cancels at once. A
/// model without a break network cannot be test-time trained.
pub fn test_time_train(
    model: &ShapeDecoder,
    latents: &Latents,
    observed: &ObservedSamples,
    config: &TttConfig,
    progress: &mut dyn FnMut(usize, usize, f32) -> bool,
) -> Result<(ShapeDecoder, Latents), OptimiseError> {
    let (engine, _) = test_time_train_engine(model, latents, observed, config, None, progress)?;
    Ok((engine.decoder()?, engine.latents_of(0)))
}

/// [`test_time_train`], returning the engine that holds the result (code row 0), so that a
/// restore extracts from the networks it trained without converting them, and what the run did.
///
/// `restoration_labels` (one per observed point) replaces the pseudo-restoration R̂ = Ĉ ∧ ¬F
/// of the fitted codes, for a caller that knows better where the restoration lies (the job's
/// join, [`crate::restore::job`]); labels inside F are ignored (R̂ is false there).
pub fn test_time_train_engine(
    model: &ShapeDecoder,
    latents: &Latents,
    observed: &ObservedSamples,
    config: &TttConfig,
    restoration_labels: Option<&[bool]>,
    progress: &mut dyn FnMut(usize, usize, f32) -> bool,
) -> Result<(Engine, TttRun), OptimiseError> {
    if model.break_.is_none() {
        return Err(DecoderError::NoBreakNetwork(Part::Restoration).into());
    }
    if config.points_per_step < 2 || !(config.peak_lr.is_finite() && config.peak_lr > 0.0) {
        return Err(OptimiseError::InvalidConfig(
            "points_per_step must be at least 2 and peak_lr positive".into(),
        ));
    }
    let (inside, outside) = observed.split()?;
    if let Some(labels) = restoration_labels
        && labels.len() != observed.points.len()
    {
        return Err(OptimiseError::InvalidSamples(format!(
            "{} restoration labels for {} points",
            labels.len(),
            observed.points.len()
        )));
    }
    latents.check(&model.config())?;
    let sides = Sides {
        observed,
        inside: &inside,
        outside: &outside,
    };
    let mut engine = Engine::new(
        model,
        std::slice::from_ref(latents),
        config.kernel,
        GradientScope::All,
    )?;
    let pseudo = match restoration_labels {
        Some(labels) => labels
            .iter()
            .zip(&observed.fractured)
            .map(|(&r, &f)| r && !f)
            .collect(),
        None => {
            let points: Vec<Vec3> = observed.points.iter().map(|&p| p.into()).collect();
            let complete = engine.occupancy(0, &points, Part::Complete)?;
            label_pseudo_restoration(&complete, observed, config.complete_threshold)
        }
    };
    let (train_inside, train_outside, held_out) = HeldOut::split(sides, &pseudo, config);
    let sides = Sides {
        observed,
        inside: &train_inside,
        outside: &train_outside,
    };
    let held_loss = |engine: &mut Engine| -> Result<f32, OptimiseError> {
        let Some(held) = &held_out else {
            return Ok(f32::NAN);
        };
        let fractured = engine.occupancy(0, &held.points, Part::Fractured)?;
        let restoration = engine.occupancy(0, &held.points, Part::Restoration)?;
        Ok(held.loss(&fractured, &restoration))
    };
    let mut plateau = Plateau::new(held_loss(&mut engine)?, config.patience);
    // The best state and the step it was seen at. The fitted state (step 0) is the fallback:
    // without a better check TTT changes nothing. Without the rule the last step is the result.
    let mut best = held_out.is_some().then(|| (engine.snapshot(), 0));
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let mut draw = Draw::default();
    let mut steps = 0;
    for step in 0..config.steps {
        draw_step(sides, &mut draw, config, &mut rng, &pseudo);
        let objective = Objective::Ttt {
            fractured: &draw.fractured,
            pseudo_restoration: &draw.pseudo_restoration,
            alpha: config.alpha,
        };
        let lr = config.learning_rate(step);
        let rates = Rates {
            network: lr,
            code: lr,
        };
        let report = engine.step(&[0], &draw.xyz, &objective, rates, Some(&mut rng))?;
        if !report.total.is_finite() {
            return Err(OptimiseError::Diverged(step + 1));
        }
        if !progress(step + 1, config.steps, report.total) {
            return Err(OptimiseError::Cancelled);
        }
        steps = step + 1;
        if held_out.is_some() && is_check_step(config, step) {
            if plateau.improved(held_loss(&mut engine)?) {
                best = Some((engine.snapshot(), steps));
            } else if plateau.exhausted() {
                break;
            }
        }
    }
    let kept_step = match best {
        Some((state, kept)) => {
            engine.restore(state);
            kept
        }
        None => steps,
    };
    Ok((engine, TttRun { steps, kept_step }))
}

/// Draws a TTT step's points and fills their R̂ labels from `pseudo`.
fn draw_step(
    sides: Sides<'_>,
    draw: &mut Draw,
    config: &TttConfig,
    rng: &mut ChaCha8Rng,
    pseudo: &[bool],
) {
    draw.balanced(sides, config.points_per_step, rng);
    draw.pseudo_restoration.clear();
    draw.pseudo_restoration.extend(
        draw.indices
            .iter()
            .map(|&i| f32::from(u8::from(pseudo[i as usize]))),
    );
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::restore::fit::tests::{assert_losses_match, code_difference};
    use crate::restore::fit::tests::{observed_sphere, quick_fit};
    use crate::restore::fit::{fit_latents, fractured_bce};
    use crate::train::test_support::trained_tiny;

    fn quick_ttt() -> TttConfig {
        TttConfig {
            steps: 80,
            points_per_step: 512,
            seed: 4,
            ..TttConfig::default()
        }
    }

    #[test]
    fn the_schedule_warms_up_then_follows_a_cosine() {
        let config = TttConfig::default();
        assert!((config.learning_rate(0) - 5e-3 / 300.0).abs() < 1e-12);
        assert!((config.learning_rate(299) - 5e-3).abs() < 1e-12);
        assert!((config.learning_rate(300) - 4e-3).abs() < 1e-12);
        assert!((config.learning_rate(2999) - 1e-3).abs() < 1e-12);
        let middle = config.learning_rate(300 + 1349);
        assert!((middle - 2.5e-3).abs() < 1e-5, "{middle}");
    }

    #[test]
    fn ttt_lowers_the_fractured_loss_and_leaves_the_model_alone() {
        let (model, _) = trained_tiny();
        let observed = observed_sphere();
        let fitted = fit_latents(model, &observed, &quick_fit(), &mut |_, _, _| true).unwrap();
        let before_weights = model.named_tensors();
        let before = fractured_bce(model, &fitted, &observed).unwrap();
        let (adapted, latents) =
            test_time_train(model, &fitted, &observed, &quick_ttt(), &mut |_, _, _| true).unwrap();
        let after = fractured_bce(&adapted, &latents, &observed).unwrap();
        assert!(after < 0.9 * before, "BCE(F) {before} → {after}");
        assert_eq!(model.named_tensors(), before_weights);
        assert_ne!(adapted.named_tensors(), before_weights);
    }

    #[test]
    fn both_kernels_train_the_same_networks() {
        let (model, latents) = trained_tiny();
        let observed = observed_sphere();
        let run = |kernel| {
            let config = TttConfig {
                steps: 20,
                kernel,
                ..quick_ttt()
            };
            let mut losses = Vec::new();
            let (decoder, codes) =
                test_time_train(model, &latents[0], &observed, &config, &mut |_, _, loss| {
                    losses.push(loss);
                    true
                })
                .unwrap();
            (decoder.named_tensors(), codes, losses)
        };
        let (burn_weights, burn_codes, burn_losses) = run(Kernel::Burn);
        let (fused_weights, fused_codes, fused_losses) = run(Kernel::Fused);
        assert_losses_match(&burn_losses, &fused_losses);
        let codes = code_difference(&burn_codes, &fused_codes);
        assert!(codes < 1e-4, "codes differ by {codes}");
        for (a, b) in burn_weights.iter().zip(&fused_weights) {
            assert_eq!((&a.name, &a.shape), (&b.name, &b.shape));
            let difference = a
                .values
                .iter()
                .zip(&b.values)
                .map(|(x, y)| (x - y).abs())
                .fold(0.0, f32::max);
            assert!(difference < 1e-4, "{} differs by {difference}", a.name);
        }
    }

    #[test]
    fn ttt_cancels_within_one_step_and_needs_a_break_network() {
        let (model, latents) = trained_tiny();
        let observed = observed_sphere();
        let mut calls = 0;
        let result = test_time_train(
            model,
            &latents[0],
            &observed,
            &quick_ttt(),
            &mut |_, _, _| {
                calls += 1;
                false
            },
        );
        assert_eq!(result.err(), Some(OptimiseError::Cancelled));
        assert_eq!(calls, 1);

        let baseline = model
            .config()
            .without_break()
            .init(&model.device(), &mut ChaCha8Rng::seed_from_u64(1))
            .unwrap();
        let only_c = Latents {
            complete: latents[0].complete.clone(),
            break_: Vec::new(),
        };
        assert!(matches!(
            test_time_train(
                &baseline,
                &only_c,
                &observed,
                &quick_ttt(),
                &mut |_, _, _| true
            ),
            Err(OptimiseError::Model(DecoderError::NoBreakNetwork(_)))
        ));
    }

    #[test]
    fn given_restoration_labels_need_one_per_point() {
        let (model, _) = trained_tiny();
        let observed = observed_sphere();
        let fitted = fit_latents(model, &observed, &quick_fit(), &mut |_, _, _| true).unwrap();
        let labels = vec![false; observed.points.len() - 1];
        let result = test_time_train_engine(
            model,
            &fitted,
            &observed,
            &quick_ttt(),
            Some(&labels),
            &mut |_, _, _| true,
        );
        assert!(matches!(result, Err(OptimiseError::InvalidSamples(_))));
    }

    /// The stopping rule on with a rate far too high for the tiny networks: training soon makes
    /// things worse, so the rule must end it.
    fn runaway_config() -> TttConfig {
        TttConfig {
            steps: 150,
            peak_lr: 5e-2,
            cosine_start_lr: 5e-2,
            final_lr: 1e-2,
            holdout_fraction: 0.2,
            check_every: 5,
            patience: 2,
            ..quick_ttt()
        }
    }

    #[test]
    fn the_run_reports_its_steps_and_the_kept_state() {
        let (model, _) = trained_tiny();
        let observed = observed_sphere();
        let fitted = fit_latents(model, &observed, &quick_fit(), &mut |_, _, _| true).unwrap();
        let run = |config: &TttConfig| {
            test_time_train_engine(model, &fitted, &observed, config, None, &mut |_, _, _| true)
                .unwrap()
                .1
        };
        // Without the stopping rule every step runs and the last state is the result.
        let plain = TttConfig {
            steps: 30,
            ..quick_ttt()
        };
        assert_eq!(
            run(&plain),
            TttRun {
                steps: 30,
                kept_step: 30
            }
        );
        // A rate far too high: the rule ends the run early and keeps an earlier check's state.
        let wild = runaway_config();
        let stopped = run(&wild);
        assert!(stopped.steps < 150, "{stopped:?}");
        assert!(stopped.kept_step < stopped.steps, "{stopped:?}");
        assert!(stopped.kept_step.is_multiple_of(5), "{stopped:?}");
    }

    #[test]
    fn the_plateau_stops_after_patience_checks_without_a_new_best() {
        let mut plateau = Plateau::new(1.0, 2);
        assert!(plateau.improved(0.9));
        assert!(!plateau.improved(0.95));
        assert!(!plateau.exhausted());
        assert!(!plateau.improved(f32::NAN));
        assert!(plateau.exhausted());
        assert!(plateau.improved(0.5));
        assert!(!plateau.exhausted());
    }

    #[test]
    fn the_stopping_rule_never_raises_the_held_back_loss() {
        let (model, _) = trained_tiny();
        let observed = observed_sphere();
        let fitted = fit_latents(model, &observed, &quick_fit(), &mut |_, _, _| true).unwrap();
        let config = runaway_config();
        let mut steps = 0;
        let (adapted, latents) =
            test_time_train(model, &fitted, &observed, &config, &mut |_, _, _| {
                steps += 1;
                true
            })
            .unwrap();
        let pseudo = pseudo_restoration(model, &fitted, &observed, 0.5).unwrap();
        let (inside, outside) = observed.split().unwrap();
        let sides = Sides {
            observed: &observed,
            inside: &inside,
            outside: &outside,
        };
        let held = HeldOut::split(sides, &pseudo, &config).2.unwrap();
        let loss = |decoder: &ShapeDecoder, codes: &Latents| {
            let f = decoder
                .occupancy(codes, &held.points, Part::Fractured)
                .unwrap();
            let r = decoder
                .occupancy(codes, &held.points, Part::Restoration)
                .unwrap();
            held.loss(&f, &r)
        };
        let (before, after) = (loss(model, &fitted), loss(&adapted, &latents));
        assert!(after <= before + 1e-4, "held-back loss {before} → {after}");
        assert!(steps <= 150, "{steps} steps");
    }
}
