//! The validation score that picks the epoch a training run keeps: restores of held-out shapes
//! from their fractured part alone, scored by Chamfer distance against the truth. The CLI, the
//! recipe of models/train.sh and any library user validate with this one function, through
//! [`super::TrainHooks::validate`].

use crate::data::dataset::TrainingShape;
use crate::geometry::metrics::{DEFAULT_CHAMFER_SAMPLES, chamfer};
use crate::model::decoder::{Part, ShapeDecoder};
use crate::restore::job::{Progress, RestoreJob, RestoreOptions};

/// Latent-fit settings of a validation of a model trained with F-side `frame_side`: a fraction
/// of a restore's, enough to rank epochs, in the model's frame.
pub fn validation_options(seed: u64, frame_side: f32) -> RestoreOptions {
    RestoreOptions {
        seed,
        infer_iterations: 100,
        ttt_iterations: 0,
        points_per_iteration: 2000,
        // 40 nodes (spacing 0.03) cannot resolve a vase's wall: 65 can, at F's full size; a
        // smaller frame needs proportionally more nodes for the same spacing on the shape.
        grid_resolution: (64.0 / frame_side).round() as usize + 1,
        sample_count: 20_000,
        frame_side,
        ..RestoreOptions::default()
    }
}

/// Chamfer distance a validation charges for a restore that produced no surface (far above any
/// real distance of shapes inside the unit cube).
pub const VALIDATION_FAILURE_CD: f64 = 1.0;

/// Means over `shapes` of CD(C) and CD(R) (2000 points, METHOD §7) after a latent fit to F
/// alone ([`validation_options`] in the model's frame of F-side `frame_side`, the join on);
/// CD(R) is 0 for a model without a break network, which predicts no R. The kept epoch
/// minimises their sum.
pub fn validation_score(
    model: &ShapeDecoder,
    shapes: &[TrainingShape],
    seed: u64,
    frame_side: f32,
) -> (f64, f64) {
    let mut totals = [0.0f64; 2];
    for shape in shapes {
        let mut parts = vec![(Part::Complete, &shape.meshes.complete)];
        if model.break_.is_some() {
            parts.push((Part::Restoration, &shape.meshes.restoration));
        }
        let mut job = RestoreJob::new(model, validation_options(seed, frame_side));
        let mut quiet = |_: &Progress| true;
        if job.set_fractured_mesh(&shape.meshes.fractured).is_err()
            || job.infer(&mut quiet).is_err()
        {
            for total in totals.iter_mut().take(parts.len()) {
                *total += VALIDATION_FAILURE_CD;
            }
            continue;
        }
        for (total, (part, truth)) in totals.iter_mut().zip(parts) {
            *total += job
                .extract(part, &mut quiet)
                .ok()
                .and_then(|mesh| chamfer(&mesh, truth, DEFAULT_CHAMFER_SAMPLES, seed).ok())
                .map_or(VALIDATION_FAILURE_CD, |report| report.chamfer);
        }
    }
    let count = shapes.len().max(1) as f64;
    (totals[0] / count, totals[1] / count)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::dataset::make_training_shape;
    use crate::data::fracture::FractureConfig;
    use crate::data::shapes::ShapeClass;
    use crate::train::test_support::trained_tiny;

    #[test]
    fn a_model_that_cannot_restore_scores_the_failure_distance_and_no_shapes_score_zero() {
        let model = &trained_tiny().0;
        assert_eq!(validation_score(model, &[], 0, 1.0), (0.0, 0.0));
        let config = FractureConfig {
            resolution: 48,
            samples: 2000,
            ..FractureConfig::default()
        };
        let shape = make_training_shape(ShapeClass::Mug, 11, &config, 2000).unwrap();
        let (complete, restoration) = validation_score(model, std::slice::from_ref(&shape), 0, 1.0);
        // A real distance or the failure charge, never more and never NaN.
        for cd in [complete, restoration] {
            assert!(cd > 0.0 && cd <= VALIDATION_FAILURE_CD, "{cd}");
        }
        let mut empty = shape;
        empty.meshes.fractured = crate::geometry::Mesh::default();
        let failed = validation_score(model, std::slice::from_ref(&empty), 0, 1.0);
        assert_eq!(failed.0, VALIDATION_FAILURE_CD);
    }
}
