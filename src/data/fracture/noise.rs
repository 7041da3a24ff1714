//! Smooth, seeded 3-D value noise for the fracture tool's rough surface.
//!
//! Value noise on a hashed integer lattice, blended with Perlin's quintic fade so the field is C²
//! (no visible lattice creases on the break surface), summed over a few octaves (fractal Brownian
//! motion). Everything is a pure function of the point and the seed: the same tool gives the same
//! break on every machine and thread count, and a tool read back from `fracture.json` is exact.
//!
//! The tool turns its field into a distance bound by dividing by a Lipschitz constant, so the noise
//! states a rigorous bound on its gradient ([`VALUE_NOISE_GRADIENT_BOUND`],
//! [`FractalNoise::gradient_bound`]).

use glam::Vec3;
use serde::{Deserialize, Serialize};

/// Largest slope of the quintic fade `6t⁵ − 15t⁴ + 10t³`: its derivative `30t²(1 − t)²` peaks at
/// t = ½ with 30/16.
const FADE_SLOPE_MAX: f32 = 1.875;

/// A bound on the Euclidean norm of the gradient of [`value_noise`].
///
/// Along one axis the noise is a fade-blend of two values in [−1, 1], so a partial derivative is at
/// most `FADE_SLOPE_MAX · 2`; the gradient norm is at most √3 times that.
pub const VALUE_NOISE_GRADIENT_BOUND: f32 = FADE_SLOPE_MAX * 2.0 * 1.732_050_8;

/// Quintic fade: 0 at 0, 1 at 1, first and second derivatives zero at both ends.
fn fade(t: f32) -> f32 {
    t * t * t * (t * (t * 6.0 - 15.0) + 10.0)
}

/// A well-mixed 32-bit hash of a lattice node and a seed (murmur3's finaliser over a linear mix),
/// so neighbouring nodes and neighbouring seeds give unrelated values.
fn hash_node(x: i32, y: i32, z: i32, seed: u32) -> u32 {
    let mut h = seed
        ^ (x as u32).wrapping_mul(0x8da6_b343)
        ^ (y as u32).wrapping_mul(0xd816_3841)
        ^ (z as u32).wrapping_mul(0xcb1a_b31f);
    h ^= h >> 16;
    h = h.wrapping_mul(0x85eb_ca6b);
    h ^= h >> 13;
    h = h.wrapping_mul(0xc2b2_ae35);
    h ^= h >> 16;
    h
}

/// The lattice value of a node, uniform in [−1, 1].
fn node_value(x: i32, y: i32, z: i32, seed: u32) -> f32 {
    // 24 high bits map exactly onto f32's mantissa, so the value is a multiple of 2⁻²³ in [−1, 1].
    let bits = hash_node(x, y, z, seed) >> 8;
    bits as f32 * (2.0 / 16_777_215.0) - 1.0
}

/// Value noise at `p`: a C² blend of the lattice values around `p`, in [−1, 1].
pub fn value_noise(p: Vec3, seed: u32) -> f32 {
    let cell = p.floor();
    let t = p - cell;
    let (x, y, z) = (cell.x as i32, cell.y as i32, cell.z as i32);
    let (fx, fy, fz) = (fade(t.x), fade(t.y), fade(t.z));
    let lerp = |a: f32, b: f32, w: f32| a + (b - a) * w;
    let v = |dx: i32, dy: i32, dz: i32| {
        node_value(
            x.wrapping_add(dx),
            y.wrapping_add(dy),
            z.wrapping_add(dz),
            seed,
        )
    };
    let x00 = lerp(v(0, 0, 0), v(1, 0, 0), fx);
    let x10 = lerp(v(0, 1, 0), v(1, 1, 0), fx);
    let x01 = lerp(v(0, 0, 1), v(1, 0, 1), fx);
    let x11 = lerp(v(0, 1, 1), v(1, 1, 1), fx);
    lerp(lerp(x00, x10, fy), lerp(x01, x11, fy), fz)
}

/// Fractal value noise: `octaves` layers of [`value_noise`], each `lacunarity` times finer and
/// `gain` times weaker, normalised by the total weight so the result stays in [−1, 1].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FractalNoise {
    /// Seed of the lattice hash; each octave derives its own from it.
    pub seed: u32,
    /// Lattice cells per unit length of the input at the first octave.
    pub frequency: f32,
    /// Number of layers (at least one is used).
    pub octaves: u32,
    /// Frequency ratio between consecutive octaves.
    pub lacunarity: f32,
    /// Amplitude ratio between consecutive octaves.
    pub gain: f32,
}

impl FractalNoise {
    /// Three octaves, each twice as fine and half as strong as the last.
    pub fn new(seed: u32, frequency: f32) -> Self {
        Self {
            seed,
            frequency,
            octaves: 3,
            lacunarity: 2.0,
            gain: 0.5,
        }
    }

    /// The noise at `p`, in [−1, 1].
    pub fn sample(&self, p: Vec3) -> f32 {
        let mut frequency = self.frequency;
        let mut amplitude = 1.0;
        let mut total = 0.0;
        let mut weight = 0.0;
        for octave in 0..self.octaves.max(1) {
            // A golden-ratio step decorrelates the octaves' lattices, and a per-octave shift keeps
            // their nodes from all coinciding at the origin.
            let seed = self.seed.wrapping_add(octave.wrapping_mul(0x9e37_79b9));
            let shift = Vec3::new(0.317, 0.593, 0.851) * octave as f32;
            total += amplitude * value_noise(p * frequency + shift, seed);
            weight += amplitude;
            frequency *= self.lacunarity;
            amplitude *= self.gain;
        }
        if weight > 0.0 { total / weight } else { 0.0 }
    }

    /// A bound on the gradient norm of [`FractalNoise::sample`]: each octave contributes its
    /// weight times its frequency times [`VALUE_NOISE_GRADIENT_BOUND`].
    pub fn gradient_bound(&self) -> f32 {
        let mut frequency = self.frequency.abs();
        let mut amplitude = 1.0_f32;
        let mut slope = 0.0;
        let mut weight = 0.0;
        for _ in 0..self.octaves.max(1) {
            slope += amplitude.abs() * frequency;
            weight += amplitude;
            frequency *= self.lacunarity.abs();
            amplitude *= self.gain;
        }
        if weight > 0.0 {
            VALUE_NOISE_GRADIENT_BOUND * slope / weight.abs()
        } else {
            0.0
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_point(rng: &mut ChaCha8Rng, half: f32) -> Vec3 {
        Vec3::new(
            rng.random_range(-half..half),
            rng.random_range(-half..half),
            rng.random_range(-half..half),
        )
    }

    #[test]
    fn noise_is_bounded_deterministic_and_seed_dependent() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let noise = FractalNoise::new(7, 1.7);
        let other = FractalNoise::new(8, 1.7);
        let mut differ = 0;
        let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
        for _ in 0..5000 {
            let p = random_point(&mut rng, 20.0);
            let v = noise.sample(p);
            assert!((-1.0..=1.0).contains(&v), "{v} at {p}");
            assert_eq!(v.to_bits(), noise.sample(p).to_bits());
            lo = lo.min(v);
            hi = hi.max(v);
            if (v - other.sample(p)).abs() > 1e-3 {
                differ += 1;
            }
        }
        assert!(differ > 4900, "seeds 7 and 8 agree too often: {differ}");
        // A smooth noise that uses its range: neither constant nor stuck on one side.
        assert!(lo < -0.4 && hi > 0.4, "range [{lo}, {hi}]");
    }

    #[test]
    fn lattice_values_are_interpolated_exactly_at_nodes() {
        for (x, y, z) in [(0, 0, 0), (3, -2, 5), (-7, -7, 1)] {
            let p = Vec3::new(x as f32, y as f32, z as f32);
            assert_eq!(value_noise(p, 11), node_value(x, y, z, 11));
        }
    }

    #[test]
    fn slopes_respect_the_gradient_bound_and_noise_is_continuous() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let noise = FractalNoise::new(3, 2.3);
        let bound = noise.gradient_bound();
        let mut steepest = 0.0_f32;
        for _ in 0..20_000 {
            let a = random_point(&mut rng, 5.0);
            let step = random_point(&mut rng, 1.0).normalize_or_zero() * 1e-2;
            let slope = (noise.sample(a + step) - noise.sample(a)).abs() / step.length().max(1e-12);
            steepest = steepest.max(slope);
        }
        assert!(steepest <= bound, "slope {steepest} exceeds bound {bound}");
        // The bound is conservative but not absurd: within a factor of ~10 of what is seen.
        assert!(steepest > bound / 10.0, "slope {steepest}, bound {bound}");
    }
}
