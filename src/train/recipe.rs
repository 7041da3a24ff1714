//! The training recipe the shipped models follow ([`TrainRecipe::SHIPPED`], docs in
//! models/README.md): what data to make and how to train on it. `shapemend train`'s defaults and
//! `models/train.sh` both read it from here, so a user's `shapemend train --class mug` trains the
//! way the shipped mug was trained.

use super::TrainConfig;
use crate::model::fused::Kernel;

/// A whole training recipe: the procedural data (for a procedural class) and the run on it.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainRecipe {
    /// Architecture preset name ([`crate::model::decoder::ShapeDecoderConfig::preset`]).
    pub preset: &'static str,
    /// Procedural training shapes, one fracture each (seeds `seed .. seed + shapes`).
    pub shapes: usize,
    /// Labelled samples per training shape.
    pub samples: usize,
    /// Validation shapes (never trained on) scored by [`super::validation_score`].
    pub validation_shapes: usize,
    /// Epochs between validations (and after the last).
    pub validate_every: usize,
    /// Epochs.
    pub epochs: usize,
    /// Shapes per step.
    pub shapes_per_batch: usize,
    /// Points per shape and step.
    pub points_per_shape: usize,
    /// Adam learning rate of the networks at epoch 1.
    pub network_lr: f64,
    /// Adam learning rate of the codes at epoch 1.
    pub code_lr: f64,
    /// Both rates halve every this many epochs.
    pub lr_halving_epochs: usize,
}

impl TrainRecipe {
    /// The shipped models' recipe: 256 shapes × 30k samples, 8 × 1024 points per step, 125
    /// epochs (4000 steps, 33M labelled points), Adam 1e-3 / 2e-3 halved every 40 epochs, 5
    /// validation shapes every 25 epochs; 16–21 minutes per class on one thread of the 2-core
    /// machine (models/README.md).
    pub const SHIPPED: TrainRecipe = TrainRecipe {
        preset: "cpu",
        shapes: 256,
        samples: 30_000,
        validation_shapes: 5,
        validate_every: 25,
        epochs: 125,
        shapes_per_batch: 8,
        points_per_shape: 1024,
        network_lr: 1e-3,
        code_lr: 2e-3,
        lr_halving_epochs: 40,
    };

    /// The run's settings for `seed` on `threads` threads (no checkpoints; a validation only
    /// where there are validation shapes).
    pub fn train_config(&self, seed: u64, threads: usize, kernel: Kernel) -> TrainConfig {
        TrainConfig {
            epochs: self.epochs,
            shapes_per_batch: self.shapes_per_batch,
            points_per_shape: self.points_per_shape,
            seed,
            threads,
            network_lr: self.network_lr,
            code_lr: self.code_lr,
            lr_halving_epochs: self.lr_halving_epochs,
            checkpoint_every: 0,
            checkpoint_path: None,
            validate_every: if self.validation_shapes > 0 {
                self.validate_every
            } else {
                0
            },
            kernel,
            keep_last: false,
            fourier_warmup_epochs: 0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::decoder::ShapeDecoderConfig;

    #[test]
    fn the_shipped_recipe_names_a_preset_and_gives_a_valid_run() {
        let recipe = TrainRecipe::SHIPPED;
        assert!(ShapeDecoderConfig::preset(recipe.preset).is_some());
        let config = recipe.train_config(3, 1, Kernel::Auto);
        config.validate().unwrap();
        assert_eq!(
            (config.epochs, config.validate_every, config.seed),
            (125, 25, 3)
        );
        // 256 shapes in batches of 8 for 125 epochs: the 4000 steps models/README.md states.
        assert_eq!(
            recipe.shapes / recipe.shapes_per_batch * recipe.epochs,
            4000
        );
        let unvalidated = TrainRecipe {
            validation_shapes: 0,
            ..TrainRecipe::SHIPPED
        };
        assert_eq!(
            unvalidated.train_config(0, 0, Kernel::Auto).validate_every,
            0
        );
    }
}
