//! Seeded point samples on, near and around meshes: the one sampling module every stage reuses.
//!
//! Every function is deterministic for a seed and gives the same result for any rayon thread
//! count: samples are drawn in fixed chunks of [`SAMPLES_PER_CHUNK`], each from its own ChaCha8
//! stream derived from (seed, what is sampled, chunk index).

use glam::Vec3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use rayon::prelude::*;

use super::{Aabb, Mesh};

/// Samples drawn from one random stream; fixed so the output does not depend on the thread count.
pub const SAMPLES_PER_CHUNK: usize = 4096;

/// Stream families, so that the same seed gives unrelated draws for different kinds of sample.
const SURFACE_STREAMS: u64 = 1;
const NEAR_SURFACE_STREAMS: u64 = 2;
const BOX_STREAMS: u64 = 3;

/// A point on a mesh surface with the unit normal of the triangle it lies on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurfaceSample {
    /// Position on the surface.
    pub position: Vec3,
    /// Outward unit normal of the sampled triangle (counter-clockwise winding seen from outside).
    pub normal: Vec3,
}

/// `count` points uniformly distributed over the surface area of `mesh`, with their triangle
/// normals.
///
/// A triangle is picked with probability proportional to its area (a cumulative area table and a
/// binary search), then a point in it uniformly (barycentric coordinates with the square-root
/// trick). An empty mesh, a mesh of zero area, or an invalid mesh (out-of-range indices,
/// non-finite coordinates) gives no samples.
pub fn sample_surface(mesh: &Mesh, count: usize, seed: u64) -> Vec<SurfaceSample> {
    match AreaTable::new(mesh) {
        Some(table) => in_chunks(count, seed, SURFACE_STREAMS, |rng| table.draw(mesh, rng)),
        None => Vec::new(),
    }
}

/// `count` points near the surface of `mesh`: uniform surface points (as [`sample_surface`]) plus
/// isotropic Gaussian noise N(0, σ²) on each coordinate.
///
/// A `sigma` that is not a finite positive number adds no noise. Meshes that
/// [`sample_surface`] cannot sample give no points.
pub fn sample_near_surface(mesh: &Mesh, count: usize, sigma: f32, seed: u64) -> Vec<Vec3> {
    let Some(table) = AreaTable::new(mesh) else {
        return Vec::new();
    };
    let noise = Normal::new(0.0f32, sigma)
        .ok()
        .filter(|_| sigma.is_finite() && sigma > 0.0);
    in_chunks(count, seed, NEAR_SURFACE_STREAMS, |rng| {
        let on_surface = table.draw(mesh, rng).position;
        match &noise {
            Some(normal) => {
                on_surface + Vec3::new(normal.sample(rng), normal.sample(rng), normal.sample(rng))
            }
            None => on_surface,
        }
    })
}

/// `count` points uniformly distributed in `bbox`. An empty box or one with non-finite corners
/// gives no points.
pub fn sample_box(bbox: Aabb, count: usize, seed: u64) -> Vec<Vec3> {
    if bbox.is_empty() || !bbox.min.is_finite() || !bbox.max.is_finite() {
        return Vec::new();
    }
    let extent = bbox.extent();
    in_chunks(count, seed, BOX_STREAMS, |rng| {
        let unit = Vec3::new(rng.random(), rng.random(), rng.random());
        // Keep rounding from pushing a point past the far corner.
        (bbox.min + extent * unit).min(bbox.max)
    })
}

/// The random stream of one chunk: ChaCha8 keyed by the seed, one stream per (family, chunk).
fn chunk_rng(seed: u64, family: u64, chunk: usize) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(family << 40 | chunk as u64);
    rng
}

/// Draws `count` values in fixed-size chunks, in parallel, in chunk order.
fn in_chunks<T: Send>(
    count: usize,
    seed: u64,
    family: u64,
    draw: impl Fn(&mut ChaCha8Rng) -> T + Sync,
) -> Vec<T> {
    let chunks: Vec<Vec<T>> = (0..count.div_ceil(SAMPLES_PER_CHUNK))
        .into_par_iter()
        .map(|chunk| {
            let mut rng = chunk_rng(seed, family, chunk);
            let len = SAMPLES_PER_CHUNK.min(count - chunk * SAMPLES_PER_CHUNK);
            (0..len).map(|_| draw(&mut rng)).collect()
        })
        .collect();
    let mut out = Vec::with_capacity(count);
    for chunk in chunks {
        out.extend(chunk);
    }
    out
}

/// Cumulative triangle areas, for picking triangles with probability proportional to area.
struct AreaTable {
    /// `cumulative[t]` is the summed area of triangles `0..=t`, in `f64` so that small triangles
    /// late in a large mesh keep their share.
    cumulative: Vec<f64>,
}

impl AreaTable {
    /// `None` when the mesh is invalid or has no area to sample.
    fn new(mesh: &Mesh) -> Option<Self> {
        if mesh.is_empty() || mesh.validate().is_err() {
            return None;
        }
        let mut total = 0.0;
        let cumulative: Vec<f64> = mesh
            .corners()
            .map(|[a, b, c]| {
                let (a, b, c) = (a.as_dvec3(), b.as_dvec3(), c.as_dvec3());
                total += 0.5 * (b - a).cross(c - a).length();
                total
            })
            .collect();
        (total > 0.0 && total.is_finite()).then_some(Self { cumulative })
    }

    fn draw(&self, mesh: &Mesh, rng: &mut ChaCha8Rng) -> SurfaceSample {
        let total = self.cumulative[self.cumulative.len() - 1];
        let target = rng.random::<f64>() * total;
        // The first triangle whose running sum passes the target; zero-area triangles never are.
        let t = self
            .cumulative
            .partition_point(|&c| c <= target)
            .min(self.cumulative.len() - 1);
        let [a, b, c] = mesh.triangle_corners(t);
        let (r1, r2) = (rng.random::<f32>(), rng.random::<f32>());
        let s = r1.sqrt();
        let position = a * (1.0 - s) + b * (s * (1.0 - r2)) + c * (s * r2);
        let normal = (b.as_dvec3() - a.as_dvec3())
            .cross(c.as_dvec3() - a.as_dvec3())
            .normalize_or_zero();
        SurfaceSample {
            position,
            normal: normal.as_vec3(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::mesh::tests::unit_cube;

    /// Two triangles in the z = 0 plane: `[0,1]²`'s lower half (area 0.5) and a triangle of
    /// area 1.5 next to it, not sharing vertices.
    fn two_triangles() -> Mesh {
        Mesh::new(
            vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [1.0, 1.0, 0.0],
                [2.0, 0.0, 0.0],
                [5.0, 0.0, 0.0],
                [2.0, 1.0, 0.0],
            ],
            vec![[0, 1, 2], [3, 4, 5]],
        )
        .unwrap()
    }

    fn chi_square(observed: &[usize], expected: &[f64]) -> f64 {
        observed
            .iter()
            .zip(expected)
            .map(|(&o, &e)| (o as f64 - e).powi(2) / e)
            .sum()
    }

    #[test]
    fn counts_and_empty_inputs() {
        let cube = unit_cube();
        assert_eq!(sample_surface(&cube, 1000, 1).len(), 1000);
        assert_eq!(sample_surface(&cube, 10_000, 1).len(), 10_000);
        assert_eq!(sample_near_surface(&cube, 999, 0.01, 1).len(), 999);
        assert_eq!(sample_box(cube.bbox(), 5000, 1).len(), 5000);
        assert!(sample_surface(&cube, 0, 1).is_empty());
        assert!(sample_surface(&Mesh::default(), 100, 1).is_empty());
        assert!(sample_near_surface(&Mesh::default(), 100, 0.1, 1).is_empty());
        assert!(sample_box(Aabb::EMPTY, 100, 1).is_empty());
        let invalid = Mesh {
            positions: vec![[0.0; 3]; 2],
            triangles: vec![[0, 1, 2]],
        };
        assert!(sample_surface(&invalid, 100, 1).is_empty());
        let flat = Mesh {
            positions: vec![[0.0; 3], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]],
            triangles: vec![[0, 1, 2]],
        };
        assert!(sample_surface(&flat, 100, 1).is_empty());
    }

    #[test]
    fn surface_samples_lie_on_the_surface_with_outward_normals() {
        for s in sample_surface(&unit_cube(), 5000, 2) {
            let p = s.position;
            // Barycentric rounding may step a few ulps off the face.
            let slack = Vec3::splat(1e-6);
            assert!(
                p.cmpge(-slack).all() && p.cmple(Vec3::ONE + slack).all(),
                "{p}"
            );
            // On the face the normal points out of: that coordinate is 0 or 1.
            let axis = s.normal.abs().max_position();
            assert!((s.normal.abs().max_element() - 1.0).abs() < 1e-6);
            let expected = if s.normal[axis] > 0.0 { 1.0 } else { 0.0 };
            assert!(
                (p[axis] - expected).abs() < 1e-6,
                "{p} with normal {}",
                s.normal
            );
        }
    }

    #[test]
    fn samples_are_uniform_by_area() {
        let mesh = two_triangles();
        let samples = sample_surface(&mesh, 40_000, 3);
        let small = samples.iter().filter(|s| s.position.x <= 1.0).count();
        let chi = chi_square(&[small, samples.len() - small], &[10_000.0, 30_000.0]);
        assert!(
            chi < 15.0,
            "triangle choice chi-square {chi} ({small} in the small one)"
        );
        // Inside the large triangle (2,0)-(5,0)-(2,1): its four medial triangles have equal area.
        let mut regions = [0usize; 4];
        for s in samples.iter().filter(|s| s.position.x >= 2.0) {
            // p = (2, 0) + wb·(3, 0) + wc·(0, 1).
            let (wb, wc) = ((s.position.x - 2.0) / 3.0, s.position.y);
            let wa = 1.0 - wb - wc;
            let region = if wa > 0.5 {
                0
            } else if wb > 0.5 {
                1
            } else if wc > 0.5 {
                2
            } else {
                3
            };
            regions[region] += 1;
        }
        let n = regions.iter().sum::<usize>() as f64;
        let chi = chi_square(&regions, &[n / 4.0; 4]);
        assert!(chi < 20.0, "within-triangle chi-square {chi}: {regions:?}");
    }

    #[test]
    fn near_surface_noise_has_the_requested_spread() {
        let sigma = 0.05;
        let points = sample_near_surface(&two_triangles(), 20_000, sigma, 4);
        let n = points.len() as f64;
        let mean_z = points.iter().map(|p| f64::from(p.z)).sum::<f64>() / n;
        let var_z = points.iter().map(|p| f64::from(p.z).powi(2)).sum::<f64>() / n;
        assert!(
            mean_z.abs() < 4.0 * f64::from(sigma) / n.sqrt(),
            "mean {mean_z}"
        );
        let expected = f64::from(sigma).powi(2);
        assert!(
            (var_z - expected).abs() < 0.05 * expected,
            "variance {var_z} vs {expected}"
        );
        let quiet = sample_near_surface(&two_triangles(), 100, 0.0, 4);
        assert!(quiet.iter().all(|p| p.z == 0.0));
        assert_eq!(
            sample_near_surface(&two_triangles(), 100, f32::NAN, 4),
            quiet
        );
    }

    #[test]
    fn box_samples_fill_the_box() {
        let bbox = Aabb::new(Vec3::new(-1.0, 2.0, 0.0), Vec3::new(1.0, 3.0, 0.5));
        let points = sample_box(bbox, 20_000, 5);
        assert!(points.iter().all(|&p| bbox.contains(p)));
        let mean = points
            .iter()
            .fold(glam::DVec3::ZERO, |m, p| m + p.as_dvec3())
            / points.len() as f64;
        assert!(
            (mean - bbox.center().as_dvec3()).abs().max_element() < 0.01,
            "{mean}"
        );
        // Eight octants, equal volumes.
        let mut octants = [0usize; 8];
        for p in &points {
            let o = (p.cmpgt(bbox.center())).bitmask() as usize;
            octants[o] += 1;
        }
        let chi = chi_square(&octants, &[points.len() as f64 / 8.0; 8]);
        assert!(chi < 30.0, "{octants:?}");
    }

    #[test]
    fn deterministic_for_seed_and_thread_count() {
        let mesh = two_triangles();
        let run = |threads: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| {
                    (
                        sample_surface(&mesh, 10_000, 9),
                        sample_near_surface(&mesh, 10_000, 0.1, 9),
                        sample_box(mesh.bbox(), 10_000, 9),
                    )
                })
        };
        let one = run(1);
        assert_eq!(one, run(2));
        assert_eq!(one, run(3));
        assert_ne!(one.0, sample_surface(&mesh, 10_000, 10));
        // A longer draw starts with the shorter one.
        assert_eq!(sample_surface(&mesh, 5000, 9)[..], one.0[..5000]);
    }
}
