//! The settings of a restore and their one validator, which the CLI, the C API and the job
//! itself call before any work: [`RestoreOptions::validate`] with the ranges of docs/C_API.md.

use thiserror::Error;

use super::extract::{ExtractConfig, MAX_RESOLUTION};
use super::fit::FitConfig;
use super::join::{JoinConfig, SkinDepth};
use super::ttt::TttConfig;
use crate::geometry::transform::NORMALIZED_LONGEST_SIDE;
use crate::geometry::{Similarity, UpAxis};
use crate::model::file::RestoreDefaults;
use crate::model::fused::Kernel;

/// Largest accepted [`RestoreOptions::threads`].
pub const MAX_THREADS: usize = 1024;
/// Largest accepted iteration or step count: a day of CPU time is far below it, a wrong value
/// (e.g. -1 cast to unsigned) far above.
pub const MAX_ITERATIONS: usize = 10_000_000;
/// Largest accepted [`RestoreOptions::points_per_iteration`]: 16 times the default test-time
/// training batch; larger batches need gigabytes of activations for the paper network.
pub const MAX_POINTS_PER_ITERATION: usize = 1 << 18;
/// Smallest accepted [`RestoreOptions::grid_resolution`].
pub const MIN_GRID_RESOLUTION: usize = 8;
/// Largest accepted [`RestoreOptions::grid_resolution`] (the extraction's own limit).
pub const MAX_GRID_RESOLUTION: usize = MAX_RESOLUTION;
/// Largest accepted [`RestoreOptions::sample_count`].
pub const MAX_SAMPLE_COUNT: usize = 1 << 24;
/// Largest accepted learning rate: well past any rate that does not diverge at once.
pub const MAX_LEARNING_RATE: f64 = 10.0;

/// A setting out of its range; the message names the setting, its range and the value.
#[derive(Debug, Clone, PartialEq, Error)]
#[error("{0}")]
pub struct InvalidOptions(pub String);

/// Settings of a job. The defaults are the interactive CPU settings (a few seconds per stage on
/// two cores with the `cpu` preset, measured in README.md); [`RestoreOptions::reference`] gives the
/// reference's iteration counts, point counts and grid (METHOD.md §4–5, §7).
#[derive(Debug, Clone, PartialEq)]
pub struct RestoreOptions {
    /// Worker threads for sampling and the clearance offset; 0 uses rayon's global pool (all
    /// cores). The network evaluations use the model device's own threads, and the meshing
    /// inside an extraction runs on the global pool because the progress callback (a C
    /// function pointer with user data, typically) cannot be sent to another pool's threads.
    pub threads: usize,
    /// Seed of the samples, the initial codes, the draws and the dropout masks.
    pub seed: u64,
    /// Adam iterations of the latent fit.
    pub infer_iterations: usize,
    /// Test-time training steps; 0 skips test-time training.
    pub ttt_iterations: usize,
    /// Observed points drawn per fit iteration and per test-time training step.
    pub points_per_iteration: usize,
    /// Nodes per axis of the extraction grid (also of the clearance offset's grid).
    pub grid_resolution: usize,
    /// The caller's up axis.
    pub up_axis: UpAxis,
    /// Weight α of the pseudo-label term of test-time training.
    pub ttt_alpha: f32,
    /// Offset of the restoration's surface in caller units; negative shrinks it so a printed
    /// part fits into the break. 0 leaves it as extracted.
    pub clearance: f32,
    /// Initial learning rate of the latent fit.
    pub infer_learning_rate: f64,
    /// Peak learning rate of test-time training; the rest of its schedule scales with it.
    pub ttt_learning_rate: f64,
    /// Points sampled from a fractured mesh (20 % uniform, 80 % near its surface).
    pub sample_count: usize,
    /// Which implementation runs the fit, test-time training and extraction
    /// ([`Kernel::Auto`]: the fused CPU kernel for a decoder pair on the CPU).
    pub kernel: Kernel,
    /// Join the restoration to the fractured mesh ([`super::join`]): the predicted completion
    /// minus the user's F, without slivers over F's skin, so the part meets F's fracture face
    /// exactly. Off, or with occupancy input (no mesh to join to), the restoration is the
    /// networks' o_C·(1 − o_B).
    pub join_fracture: bool,
    /// Settings of the join (sliver thickness, dilation of the break network's region).
    pub join: JoinConfig,
    /// Keep every piece of the restoration (specks included) instead of the largest one only.
    pub keep_all_pieces: bool,
    /// Stop test-time training when the loss on held-back observed points stops falling and
    /// keep its best state ([`super::ttt`]); off runs every step and keeps the last.
    pub ttt_early_stop: bool,
    /// With a fractured mesh and the join on, take test-time training's pseudo-restoration
    /// labels from the fitted state's joined restoration (Ĉ \ F without the overshoot over F's
    /// skin) instead of Ĉ ∧ ¬F, so that TTT does not train that overshoot into restoration.
    pub ttt_joined_labels: bool,
    /// Starts of the latent fit ([`FitConfig::starts`]): each runs a third of
    /// `infer_iterations` and the one with the lowest fit loss runs on; 1 is the reference's
    /// single start. [`INFER_STARTS_FROM_MODEL`] (0, the default) takes the model file's
    /// recommendation (one start without one), filled in by [`Self::for_model`].
    pub infer_starts: usize,
    /// F's longest side in the model frame: the frame the model was trained in
    /// (`ModelHeader::frame_side`, 1 for the shipped models), filled in by [`Self::for_model`].
    pub frame_side: f32,
}

/// Latent-fit iterations of the interactive settings (reference 1600).
pub const FAST_INFER_ITERATIONS: usize = 150;
/// Test-time training steps of the interactive settings (reference 3000).
pub const FAST_TTT_ITERATIONS: usize = 60;
/// Points per fit iteration and TTT step of the interactive settings (reference 8000 / 16384).
pub const FAST_POINTS_PER_ITERATION: usize = 4096;
/// Grid nodes per axis of the interactive settings: 128 cells (reference 256).
pub const FAST_GRID_RESOLUTION: usize = 129;
/// Samples drawn from a fractured mesh by the interactive settings.
pub const FAST_SAMPLE_COUNT: usize = 100_000;
/// [`RestoreOptions::infer_starts`] of the interactive settings: the model's recommendation
/// (models/README.md, "Several starts": the shipped vase, bottle and chair recommend 4).
pub const INFER_STARTS_FROM_MODEL: usize = 0;
/// Most latent-fit starts a job accepts.
pub const MAX_INFER_STARTS: usize = crate::model::file::MAX_RECOMMENDED_STARTS;
/// Peak test-time training rate of the interactive settings (reference 5e-3 over 3000 steps;
/// with 60 steps and a 6-step warm-up that rate wrecks the fitted networks: on the shipped mug
/// example CD(R) ×1e-4 was empty at 5e-3, 145 at 1e-3, 73 at 2e-4 against 106 without TTT).
pub const FAST_TTT_LEARNING_RATE: f64 = 2e-4;

impl Default for RestoreOptions {
    fn default() -> Self {
        Self {
            infer_iterations: FAST_INFER_ITERATIONS,
            ttt_iterations: FAST_TTT_ITERATIONS,
            points_per_iteration: FAST_POINTS_PER_ITERATION,
            grid_resolution: FAST_GRID_RESOLUTION,
            sample_count: FAST_SAMPLE_COUNT,
            infer_starts: INFER_STARTS_FROM_MODEL,
            ttt_learning_rate: FAST_TTT_LEARNING_RATE,
            ..Self::reference()
        }
    }
}

impl RestoreOptions {
    /// The reference settings: those of [`FitConfig`], [`TttConfig`] and [`ExtractConfig`]
    /// defaults (1600 fit iterations of 8000 points, 3000 TTT steps, a 257³ grid) and 500k
    /// samples of a fractured mesh. One point count serves both stages, so TTT steps draw 8000
    /// points here, not the reference's 16384.
    pub fn reference() -> Self {
        let fit = FitConfig::default();
        let ttt = TttConfig::default();
        let extract = ExtractConfig::default();
        Self {
            threads: 0,
            seed: fit.seed,
            infer_iterations: fit.iterations,
            ttt_iterations: ttt.steps,
            points_per_iteration: fit.points_per_iteration,
            grid_resolution: extract.resolution,
            up_axis: UpAxis::default(),
            ttt_alpha: ttt.alpha,
            clearance: 0.0,
            infer_learning_rate: fit.learning_rate,
            ttt_learning_rate: ttt.peak_lr,
            sample_count: 500_000,
            kernel: fit.kernel,
            join_fracture: true,
            join: JoinConfig::default(),
            keep_all_pieces: false,
            ttt_early_stop: true,
            ttt_joined_labels: true,
            infer_starts: fit.starts,
            frame_side: NORMALIZED_LONGEST_SIDE,
        }
    }
}

impl RestoreOptions {
    /// Checks every setting against its range (the C API's, docs/C_API.md §4): threads ≤
    /// [`MAX_THREADS`], 1 ≤ fit iterations ≤ [`MAX_ITERATIONS`], TTT steps ≤ [`MAX_ITERATIONS`],
    /// 2 ≤ points per iteration ≤ [`MAX_POINTS_PER_ITERATION`], grid
    /// [`MIN_GRID_RESOLUTION`]..=[`MAX_GRID_RESOLUTION`], fit starts ≤ [`MAX_INFER_STARTS`],
    /// 2 ≤ samples ≤ [`MAX_SAMPLE_COUNT`],
    /// α finite and ≥ 0, the clearance finite, learning rates in (0, [`MAX_LEARNING_RATE`]], and
    /// the join's sliver, ramp, margin and skin depth finite (sliver ≥ 0, ramp and depth > 0).
    pub fn validate(&self) -> Result<(), InvalidOptions> {
        let count = |name: &str, value: usize, min: usize, max: usize| {
            if (min..=max).contains(&value) {
                Ok(())
            } else {
                Err(InvalidOptions(format!(
                    "{name} must be between {min} and {max}, not {value}"
                )))
            }
        };
        count("threads", self.threads, 0, MAX_THREADS)?;
        count("infer_iterations", self.infer_iterations, 1, MAX_ITERATIONS)?;
        count("infer_starts", self.infer_starts, 0, MAX_INFER_STARTS)?;
        count("ttt_iterations", self.ttt_iterations, 0, MAX_ITERATIONS)?;
        count(
            "points_per_iteration",
            self.points_per_iteration,
            2,
            MAX_POINTS_PER_ITERATION,
        )?;
        count(
            "grid_resolution",
            self.grid_resolution,
            MIN_GRID_RESOLUTION,
            MAX_GRID_RESOLUTION,
        )?;
        count("sample_count", self.sample_count, 2, MAX_SAMPLE_COUNT)?;
        if !(self.ttt_alpha.is_finite() && self.ttt_alpha >= 0.0) {
            return Err(InvalidOptions(format!(
                "ttt_alpha must be finite and not negative, not {}",
                self.ttt_alpha
            )));
        }
        if !self.clearance.is_finite() {
            return Err(InvalidOptions(format!(
                "clearance must be finite, not {}",
                self.clearance
            )));
        }
        for (name, rate) in [
            ("infer_learning_rate", self.infer_learning_rate),
            ("ttt_learning_rate", self.ttt_learning_rate),
        ] {
            if !(rate > 0.0 && rate <= MAX_LEARNING_RATE) {
                return Err(InvalidOptions(format!(
                    "{name} must be in (0, {MAX_LEARNING_RATE}], not {rate}"
                )));
            }
        }
        let join = &self.join;
        if !(join.sliver.is_finite() && join.sliver >= 0.0) {
            return Err(InvalidOptions(format!(
                "join sliver must be finite and not negative, not {}",
                join.sliver
            )));
        }
        if !(join.ramp.is_finite() && join.ramp > 0.0) {
            return Err(InvalidOptions(format!(
                "join ramp must be finite and positive, not {}",
                join.ramp
            )));
        }
        if join.break_margin.is_some_and(|m| !m.is_finite()) {
            return Err(InvalidOptions("join break margin must be finite".into()));
        }
        if let SkinDepth::Depth(depth) = join.skin_depth
            && !(depth.is_finite() && depth > 0.0)
        {
            return Err(InvalidOptions(format!(
                "join skin depth must be finite and positive, not {depth}"
            )));
        }
        if !Similarity::is_frame_side(self.frame_side) {
            return Err(InvalidOptions(format!(
                "frame side must be in (0, {NORMALIZED_LONGEST_SIDE}], not {}",
                self.frame_side
            )));
        }
        Ok(())
    }

    /// These options for a model trained in the frame of F-side `frame_side`, with its
    /// recommendations filled in where they are left to the model ([`SkinDepth::Model`],
    /// [`INFER_STARTS_FROM_MODEL`]); what the caller chose stays.
    pub fn for_model(&self, recommended: &RestoreDefaults, frame_side: f32) -> Self {
        let mut options = self.clone();
        options.frame_side = frame_side;
        options.join.skin_depth = options.join.skin_depth.resolve(recommended.join_skin_depth);
        if options.infer_starts == INFER_STARTS_FROM_MODEL {
            options.infer_starts = recommended.infer_starts.unwrap_or(1);
        }
        options
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_each_range_is_checked() {
        assert_eq!(RestoreOptions::default().validate(), Ok(()));
        assert_eq!(RestoreOptions::reference().validate(), Ok(()));
        let bad = [
            RestoreOptions {
                infer_iterations: 0,
                ..Default::default()
            },
            RestoreOptions {
                frame_side: 0.0,
                ..Default::default()
            },
            RestoreOptions {
                frame_side: 1.5,
                ..Default::default()
            },
            RestoreOptions {
                frame_side: f32::NAN,
                ..Default::default()
            },
            RestoreOptions {
                points_per_iteration: 1,
                ..Default::default()
            },
            RestoreOptions {
                grid_resolution: MAX_GRID_RESOLUTION + 1,
                ..Default::default()
            },
            RestoreOptions {
                sample_count: 1,
                ..Default::default()
            },
            RestoreOptions {
                ttt_alpha: f32::NAN,
                ..Default::default()
            },
            RestoreOptions {
                clearance: f32::INFINITY,
                ..Default::default()
            },
            RestoreOptions {
                ttt_learning_rate: 0.0,
                ..Default::default()
            },
            RestoreOptions {
                threads: MAX_THREADS + 1,
                ..Default::default()
            },
            RestoreOptions {
                join: JoinConfig {
                    sliver: -0.1,
                    ..JoinConfig::default()
                },
                ..Default::default()
            },
            RestoreOptions {
                join: JoinConfig {
                    skin_depth: SkinDepth::Depth(0.0),
                    ..JoinConfig::default()
                },
                ..Default::default()
            },
        ];
        for options in bad {
            let error = options.validate().unwrap_err();
            assert!(error.0.contains("must"), "{error}");
        }
    }

    #[test]
    fn the_model_fills_in_only_what_is_left_to_it() {
        let recommends = |depth| RestoreDefaults {
            join_skin_depth: depth,
            infer_starts: None,
        };
        // Starts: the model's count where left to it, one without a recommendation.
        let four = RestoreDefaults {
            infer_starts: Some(4),
            ..RestoreDefaults::default()
        };
        assert_eq!(
            RestoreOptions::default().for_model(&four, 1.0).infer_starts,
            4
        );
        assert_eq!(
            RestoreOptions::default()
                .for_model(&RestoreDefaults::default(), 1.0)
                .infer_starts,
            1
        );
        let two = RestoreOptions {
            infer_starts: 2,
            ..Default::default()
        };
        assert_eq!(two.for_model(&four, 1.0).infer_starts, 2);
        assert_eq!(
            RestoreOptions::reference()
                .for_model(&four, 1.0)
                .infer_starts,
            1
        );
        let with = |skin_depth| RestoreOptions {
            join: JoinConfig {
                skin_depth,
                ..JoinConfig::default()
            },
            ..Default::default()
        };
        let resolved = |options: RestoreOptions, depth| options.for_model(&recommends(depth), 1.0);
        assert_eq!(RestoreOptions::default().join.skin_depth, SkinDepth::Model);
        assert_eq!(
            resolved(with(SkinDepth::Model), Some(0.05)).join.skin_depth,
            SkinDepth::Depth(0.05)
        );
        assert_eq!(
            resolved(with(SkinDepth::Model), None).join.skin_depth,
            SkinDepth::Off
        );
        assert_eq!(
            resolved(with(SkinDepth::Off), Some(0.05)).join.skin_depth,
            SkinDepth::Off
        );
        assert_eq!(
            resolved(with(SkinDepth::Depth(0.1)), Some(0.05))
                .join
                .skin_depth,
            SkinDepth::Depth(0.1)
        );
        let others = resolved(with(SkinDepth::Model), Some(0.05));
        assert_eq!(
            RestoreOptions {
                join: JoinConfig::default(),
                infer_starts: INFER_STARTS_FROM_MODEL,
                ..others
            },
            RestoreOptions::default()
        );
    }
}
