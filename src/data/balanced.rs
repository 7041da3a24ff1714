//! Balanced point draws for training: each target (C, F, R, B) read on its own segment, half
//! of it inside the target and half outside, as the loss expects
//! ([`crate::model::loss::SegmentLabels`]).
//!
//! A set is indexed once; a draw costs O(points drawn): common sides are drawn by rejection,
//! rare sides (under 1/[`RARE_SIDE`] of the points) from an explicit index list, so memory stays
//! a fraction of the samples. Draws are with replacement, as in the reference's random-index
//! sampling.

use rand::Rng;

use crate::data::samples::{
    LABEL_BREAK, LABEL_COMPLETE, LABEL_FRACTURED, LABEL_RESTORATION, SampleError, SampleSet,
};

/// The targets in segment order, with their label bits.
pub const TARGETS: [u8; 4] = [
    LABEL_COMPLETE,
    LABEL_FRACTURED,
    LABEL_RESTORATION,
    LABEL_BREAK,
];

/// A side of a target (inside or outside) holding fewer than 1/RARE_SIDE of a set's points keeps
/// an explicit index list; other sides are drawn by rejection (at most RARE_SIDE tries per point
/// on average).
const RARE_SIDE: usize = 8;

/// Balanced draws from one sample set, indexed once.
pub struct BalancedSampler {
    /// Label bits per point, copied from the set.
    pub labels: Vec<u8>,
    /// The set's points.
    pub points: Vec<[f32; 3]>,
    /// Per target (segment order): inside count, and index lists of rare sides.
    sides: [SideIndex; 4],
}

struct SideIndex {
    bit: u8,
    inside: usize,
    rare_inside: Option<Vec<u32>>,
    rare_outside: Option<Vec<u32>>,
}

impl BalancedSampler {
    /// Indexes a sample set (which must be non-empty with one label per point).
    pub fn new(set: &SampleSet) -> Result<Self, SampleError> {
        if set.points.is_empty() {
            return Err(SampleError::EmptySet);
        }
        if set.points.len() != set.labels.len() {
            return Err(SampleError::MismatchedLengths {
                points: set.points.len(),
                labels: set.labels.len(),
            });
        }
        if u32::try_from(set.points.len()).is_err() {
            return Err(SampleError::TooManyPoints(set.points.len()));
        }
        if let Some(index) = set
            .points
            .iter()
            .position(|p| !p.iter().all(|c| c.is_finite()))
        {
            return Err(SampleError::NonFinitePoint(index));
        }
        let n = set.points.len();
        let sides = TARGETS.map(|bit| {
            let inside = set.labels.iter().filter(|&&l| l & bit != 0).count();
            let list = |want_inside: bool| -> Vec<u32> {
                (0..n as u32)
                    .filter(|&i| (set.labels[i as usize] & bit != 0) == want_inside)
                    .collect()
            };
            SideIndex {
                bit,
                inside,
                rare_inside: (inside * RARE_SIDE < n).then(|| list(true)),
                rare_outside: ((n - inside) * RARE_SIDE < n).then(|| list(false)),
            }
        });
        Ok(Self {
            labels: set.labels.clone(),
            points: set.points.clone(),
            sides,
        })
    }

    /// `count` indices for segment `target` (0 C, 1 F, 2 R, 3 B): `count / 2` inside, the rest
    /// outside; all from one side when the other is empty.
    pub fn draw(&self, target: usize, count: usize, rng: &mut impl Rng, out: &mut Vec<u32>) {
        let side = &self.sides[target];
        let n = self.labels.len();
        let (inside, outside) = match (side.inside, n - side.inside) {
            (0, _) => (0, count),
            (_, 0) => (count, 0),
            _ => (count / 2, count - count / 2),
        };
        for (want_inside, wanted, list) in [
            (true, inside, &side.rare_inside),
            (false, outside, &side.rare_outside),
        ] {
            for _ in 0..wanted {
                let index = match list {
                    Some(list) => list[rng.random_range(0..list.len())],
                    None => loop {
                        let candidate = rng.random_range(0..n as u32);
                        if (self.labels[candidate as usize] & side.bit != 0) == want_inside {
                            break candidate;
                        }
                    },
                };
                out.push(index);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    use super::*;

    fn set(labels: Vec<u8>) -> SampleSet {
        SampleSet {
            points: (0..labels.len()).map(|i| [i as f32, 0.0, 0.0]).collect(),
            labels,
            ..SampleSet::default()
        }
    }

    #[test]
    fn draws_are_half_inside_half_outside_also_for_rare_sides() {
        // C inside on 90 % of the points; F (inside C and B) on 2 %: a rare side.
        let labels: Vec<u8> = (0..1000)
            .map(|i| match i {
                0..20 => LABEL_COMPLETE | LABEL_FRACTURED | LABEL_BREAK,
                20..900 => LABEL_COMPLETE | LABEL_RESTORATION,
                _ => 0,
            })
            .collect();
        let sampler = BalancedSampler::new(&set(labels)).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for (target, bit) in TARGETS.iter().enumerate() {
            // An odd count: the inside half gets the smaller share.
            let mut drawn = Vec::new();
            sampler.draw(target, 201, &mut rng, &mut drawn);
            assert_eq!(drawn.len(), 201);
            let inside = drawn
                .iter()
                .filter(|&&i| sampler.labels[i as usize] & bit != 0)
                .count();
            assert_eq!(inside, 100, "target {target}");
        }
    }

    #[test]
    fn a_target_without_inside_points_is_drawn_from_outside_and_bad_sets_are_refused() {
        let sampler =
            BalancedSampler::new(&set(vec![LABEL_COMPLETE | LABEL_RESTORATION; 10])).unwrap();
        let mut drawn = Vec::new();
        sampler.draw(3, 64, &mut ChaCha8Rng::seed_from_u64(0), &mut drawn);
        assert_eq!(drawn.len(), 64);
        assert!(
            drawn
                .iter()
                .all(|&i| sampler.labels[i as usize] & LABEL_BREAK == 0)
        );
        assert!(matches!(
            BalancedSampler::new(&SampleSet::default()),
            Err(SampleError::EmptySet)
        ));
        let mut mismatched = set(vec![0; 4]);
        mismatched.labels.pop();
        assert!(matches!(
            BalancedSampler::new(&mismatched),
            Err(SampleError::MismatchedLengths { .. })
        ));
        let mut nan = set(vec![0; 4]);
        nan.points[2][1] = f32::NAN;
        assert!(matches!(
            BalancedSampler::new(&nan),
            Err(SampleError::NonFinitePoint(2))
        ));
    }
}
