//! Shape metrics: Chamfer distance with k-d trees, normal consistency, volume IoU.
//!
//! Chamfer follows METHOD.md §7: squared nearest-neighbour distances, the mean in each direction,
//! the two means summed (tables print it ×1e-4). Distances are recomputed in `f64` from the
//! stored `f32` coordinates and accumulated in `f64`, sequentially in query order, so results are
//! identical for any thread count.

use glam::Vec3;
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rayon::prelude::*;
use thiserror::Error;

use super::Mesh;
use super::Occupancy;
use super::mesh::MeshError;
use super::sampling::{SurfaceSample, sample_box, sample_surface};
use super::winding::WindingNumber;
use crate::seed::mix_seed;

/// Surface samples per mesh in the paper's evaluation tables.
pub const DEFAULT_CHAMFER_SAMPLES: usize = 2000;

/// Why a mesh-level metric could not be computed.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum MetricsError {
    /// A mesh's arrays are not a valid triangle mesh.
    #[error("mesh {which} is invalid: {source}")]
    InvalidMesh {
        /// Which argument: "a", "b" or (for a join report's truth) "c".
        which: &'static str,
        /// What is wrong with it.
        source: MeshError,
    },
    /// A mesh has no triangles or no area, so it has no surface to sample.
    #[error("mesh {which} has no surface to sample")]
    EmptySurface {
        /// Which argument: "a", "b" or (for a join report's truth) "c".
        which: &'static str,
    },
    /// Zero samples were requested.
    #[error("at least one surface sample per mesh is needed")]
    NoSamples,
}

/// The two directed terms of a Chamfer distance and their sum.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct ChamferTerms {
    /// `a_to_b + b_to_a`.
    pub chamfer: f64,
    /// Mean over points of `a` of the squared distance to the nearest point of `b`.
    pub a_to_b: f64,
    /// Mean over points of `b` of the squared distance to the nearest point of `a`.
    pub b_to_a: f64,
}

/// Chamfer distance and normal consistency between two meshes, from surface samples.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct ChamferReport {
    /// `a_to_b + b_to_a`.
    pub chamfer: f64,
    /// Mean squared distance from samples of `a` to the nearest sample of `b`.
    pub a_to_b: f64,
    /// Mean squared distance from samples of `b` to the nearest sample of `a`.
    pub b_to_a: f64,
    /// Mean over both directions of `|n · n_nearest|`: 1 for perfectly aligned surfaces,
    /// insensitive to orientation flips.
    pub normal_consistency: f64,
    /// Samples drawn on each mesh.
    pub samples: usize,
}

/// Chamfer distance between two point sets (METHOD.md §7): squared nearest-neighbour distances,
/// mean in each direction, both directions summed.
///
/// Non-finite points are skipped. Two empty sets are identical (all terms 0); when exactly one
/// set is empty every term is infinite.
pub fn chamfer_points(a: &[Vec3], b: &[Vec3]) -> ChamferTerms {
    let a = finite_points(a);
    let b = finite_points(b);
    match (a.is_empty(), b.is_empty()) {
        (true, true) => {
            return ChamferTerms {
                chamfer: 0.0,
                a_to_b: 0.0,
                b_to_a: 0.0,
            };
        }
        (true, false) | (false, true) => {
            return ChamferTerms {
                chamfer: f64::INFINITY,
                a_to_b: f64::INFINITY,
                b_to_a: f64::INFINITY,
            };
        }
        (false, false) => {}
    }
    let (tree_a, tree_b) = (NearestIndex::new(&a), NearestIndex::new(&b));
    let a_to_b = mean(tree_b.nearest_all(&a).iter().map(|n| n.1));
    let b_to_a = mean(tree_a.nearest_all(&b).iter().map(|n| n.1));
    ChamferTerms {
        chamfer: a_to_b + b_to_a,
        a_to_b,
        b_to_a,
    }
}

/// Chamfer distance and normal consistency between the surfaces of `a` and `b`, each sampled
/// with `samples` uniform surface points ([`sample_surface`]; the two sample sets use
/// independent streams derived from `seed`).
pub fn chamfer(
    a: &Mesh,
    b: &Mesh,
    samples: usize,
    seed: u64,
) -> Result<ChamferReport, MetricsError> {
    if samples == 0 {
        return Err(MetricsError::NoSamples);
    }
    let samples_a = surface_samples(a, "a", samples, mix_seed(seed, 0))?;
    let samples_b = surface_samples(b, "b", samples, mix_seed(seed, 1))?;
    let points_a: Vec<[f32; 3]> = samples_a.iter().map(|s| s.position.to_array()).collect();
    let points_b: Vec<[f32; 3]> = samples_b.iter().map(|s| s.position.to_array()).collect();
    let (tree_a, tree_b) = (NearestIndex::new(&points_a), NearestIndex::new(&points_b));
    let directed =
        |from: &[SurfaceSample], points: &[[f32; 3]], to: &[SurfaceSample], tree: &NearestIndex| {
            let nearest = tree.nearest_all(points);
            let distance = mean(nearest.iter().map(|n| n.1));
            let alignment = mean(
                nearest
                    .iter()
                    .zip(from)
                    .map(|(n, s)| f64::from(s.normal.dot(to[n.0].normal).abs())),
            );
            (distance, alignment)
        };
    let (a_to_b, normals_ab) = directed(&samples_a, &points_a, &samples_b, &tree_b);
    let (b_to_a, normals_ba) = directed(&samples_b, &points_b, &samples_a, &tree_a);
    Ok(ChamferReport {
        chamfer: a_to_b + b_to_a,
        a_to_b,
        b_to_a,
        normal_consistency: 0.5 * (normals_ab + normals_ba),
        samples,
    })
}

/// Distance (in the frame's units; the shape's longest side is 1 in evaluations) within which a
/// point of the true restoration's surface lies on the break interface with F.
pub const INTERFACE_EPSILON: f32 = 0.01;

/// Distance within which a predicted restoration's surface counts as touching a point of F's
/// outer (non-fracture) surface: MendNet's `connected_artifacts` radius.
pub const ARTEFACT_RADIUS: f32 = 0.02;

/// How a predicted restoration joins the fractured part F it was predicted for (all distances
/// in the meshes' frame).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct JoinReport {
    /// vol(R_pred ∩ F) / vol(R_pred), estimated with uniform points in R_pred's bounding box
    /// (NaN when none of them falls inside R_pred).
    pub overlap: f64,
    /// Mean distance from points of the true break interface (points of R's true surface
    /// within [`INTERFACE_EPSILON`] of F) to R_pred's surface; NaN without interface points.
    pub interface_mean: f64,
    /// The 95th percentile of the same distances.
    pub interface_p95: f64,
    /// Share of F's non-fracture surface points (farther than [`ARTEFACT_RADIUS`] from the
    /// true R, so that the true R itself scores 0) that have R_pred's surface within
    /// [`ARTEFACT_RADIUS`].
    pub artefact_score: f64,
    /// Connected pieces of R_pred.
    pub pieces: usize,
    /// R_pred is closed and consistently oriented.
    pub watertight: bool,
}

/// Measures how `predicted` (a restoration) joins `fractured`, with the true restoration
/// `truth` defining the break interface: overlap with F, interface fit, artefacts and
/// topology ([`JoinReport`]). `samples` points are drawn for each estimate (at least 1000 are
/// sensible), from streams derived from `seed`.
pub fn join_report(
    predicted: &Mesh,
    fractured: &Mesh,
    truth: &Mesh,
    samples: usize,
    seed: u64,
) -> Result<JoinReport, MetricsError> {
    if samples == 0 {
        return Err(MetricsError::NoSamples);
    }
    for (mesh, which) in [(predicted, "a"), (fractured, "b"), (truth, "c")] {
        mesh.validate()
            .map_err(|source| MetricsError::InvalidMesh { which, source })?;
        if mesh.is_empty() {
            return Err(MetricsError::EmptySurface { which });
        }
    }
    let predicted_solid = WindingNumber::new(predicted);
    let fractured_solid = WindingNumber::new(fractured);
    let truth_solid = WindingNumber::new(truth);

    // Overlap: points in R_pred's box, those inside R_pred, and of those the ones inside F.
    let in_box = sample_box(predicted.bbox(), 4 * samples, mix_seed(seed, 10));
    let inside_predicted = predicted_solid.contains_batch(&in_box);
    let inside_points: Vec<Vec3> = in_box
        .iter()
        .zip(&inside_predicted)
        .filter(|(_, inside)| **inside)
        .map(|(p, _)| *p)
        .collect();
    let overlap = if inside_points.is_empty() {
        f64::NAN
    } else {
        let in_f = fractured_solid.contains_batch(&inside_points);
        in_f.iter().filter(|&&b| b).count() as f64 / inside_points.len() as f64
    };

    // Interface fit: true interface points to R_pred's surface.
    let truth_points: Vec<Vec3> = sample_surface(truth, samples, mix_seed(seed, 11))
        .iter()
        .map(|s| s.position)
        .collect();
    let mut interface: Vec<f64> = truth_points
        .par_iter()
        .filter(|&&p| fractured_solid.closest_point(p).1 <= INTERFACE_EPSILON)
        .map(|&p| f64::from(predicted_solid.closest_point(p).1))
        .collect();
    interface.sort_by(f64::total_cmp);
    let (interface_mean, interface_p95) = if interface.is_empty() {
        (f64::NAN, f64::NAN)
    } else {
        let p95 = interface[((interface.len() as f64 * 0.95) as usize).min(interface.len() - 1)];
        (mean(interface.iter().copied()), p95)
    };

    // Artefacts: F's outer surface points with R_pred close by. The band within the artefact
    // radius of the true R is left out: there a restoration that meets the break exactly comes
    // within the radius too (with the interface's 0.01 the truth itself scored 1.3 % on a vase).
    let f_points: Vec<Vec3> = sample_surface(fractured, samples, mix_seed(seed, 12))
        .iter()
        .map(|s| s.position)
        .collect();
    let outer: Vec<bool> = f_points
        .par_iter()
        .filter(|&&p| truth_solid.closest_point(p).1 > ARTEFACT_RADIUS)
        .map(|&p| predicted_solid.closest_point(p).1 <= ARTEFACT_RADIUS)
        .collect();
    let artefact_score = if outer.is_empty() {
        0.0
    } else {
        outer.iter().filter(|&&b| b).count() as f64 / outer.len() as f64
    };
    let topology = predicted.topology();
    Ok(JoinReport {
        overlap,
        interface_mean,
        interface_p95,
        artefact_score,
        pieces: topology.components,
        watertight: topology.is_watertight(),
    })
}

/// Volume intersection over union from inside flags at the same sample points.
///
/// When neither set has an inside point the two (empty) solids agree and the IoU is 1. Slices of
/// different lengths do not describe the same points: the result is NaN.
pub fn occupancy_iou(predicted: &[bool], truth: &[bool]) -> f64 {
    if predicted.len() != truth.len() {
        return f64::NAN;
    }
    let (mut both, mut either) = (0usize, 0usize);
    for (&p, &t) in predicted.iter().zip(truth) {
        both += usize::from(p && t);
        either += usize::from(p || t);
    }
    if either == 0 {
        1.0
    } else {
        both as f64 / either as f64
    }
}

/// Chamfer distance of a mesh against itself with two independent sample sets: the floor below
/// which the sampled estimator cannot resolve differences, printed beside result tables.
/// NaN when the mesh cannot be sampled (empty, zero area, invalid) or `samples` is 0.
pub fn sampling_floor(mesh: &Mesh, samples: usize, seed: u64) -> f64 {
    chamfer(mesh, mesh, samples, seed).map_or(f64::NAN, |r| r.chamfer)
}

fn surface_samples(
    mesh: &Mesh,
    which: &'static str,
    samples: usize,
    seed: u64,
) -> Result<Vec<SurfaceSample>, MetricsError> {
    mesh.validate()
        .map_err(|source| MetricsError::InvalidMesh { which, source })?;
    let drawn = sample_surface(mesh, samples, seed);
    if drawn.is_empty() {
        return Err(MetricsError::EmptySurface { which });
    }
    Ok(drawn)
}

fn finite_points(points: &[Vec3]) -> Vec<[f32; 3]> {
    points
        .iter()
        .filter(|p| p.is_finite())
        .map(|p| p.to_array())
        .collect()
}

fn mean(values: impl Iterator<Item = f64>) -> f64 {
    let (sum, count) = values.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    sum / count as f64
}

/// A k-d tree over a point set, answering nearest-neighbour queries.
struct NearestIndex<'a> {
    points: &'a [[f32; 3]],
    tree: ImmutableKdTree<f32, 3>,
}

impl<'a> NearestIndex<'a> {
    fn new(points: &'a [[f32; 3]]) -> Self {
        Self {
            points,
            tree: ImmutableKdTree::new_from_slice(points),
        }
    }

    /// For every query point (in order): the index of its nearest point and the squared
    /// distance to it, recomputed in `f64`.
    fn nearest_all(&self, queries: &[[f32; 3]]) -> Vec<(usize, f64)> {
        queries
            .par_iter()
            .map(|q| {
                let item = self.tree.nearest_one::<SquaredEuclidean>(q).item as usize;
                let p = self.points[item];
                let d2 = (0..3)
                    .map(|d| (f64::from(q[d]) - f64::from(p[d])).powi(2))
                    .sum::<f64>();
                (item, d2)
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    use super::*;
    use crate::geometry::GridSpec;
    use crate::geometry::marching_cubes::marching_cubes;

    fn random_points(n: usize, seed: u64) -> Vec<Vec3> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| Vec3::new(rng.random(), rng.random(), rng.random()))
            .collect()
    }

    fn unit_sphere() -> Mesh {
        let grid = GridSpec::cube(1.2, 72);
        let values: Vec<f32> = grid.positions().iter().map(|p| 1.0 - p.length()).collect();
        marching_cubes(&grid, &values, 0.0)
    }

    #[test]
    fn identical_point_sets_have_zero_chamfer() {
        let a = random_points(3000, 1);
        let terms = chamfer_points(&a, &a);
        assert_eq!(
            terms,
            ChamferTerms {
                chamfer: 0.0,
                a_to_b: 0.0,
                b_to_a: 0.0
            }
        );
        // Many duplicates of one point must not trouble the tree.
        let same = vec![Vec3::splat(0.25); 500];
        assert_eq!(chamfer_points(&same, &same).chamfer, 0.0);
    }

    #[test]
    fn a_small_shift_costs_twice_its_square() {
        // A lattice of spacing 0.1 shifted by far less than the spacing: every point's nearest
        // neighbour is its own twin, so each direction is |s|² and the sum 2|s|².
        let lattice: Vec<Vec3> = (0..1000)
            .map(|i| Vec3::new((i % 10) as f32, (i / 10 % 10) as f32, (i / 100) as f32) * 0.1)
            .collect();
        let shift = Vec3::new(0.003, -0.002, 0.001);
        let moved: Vec<Vec3> = lattice.iter().map(|&p| p + shift).collect();
        let terms = chamfer_points(&lattice, &moved);
        let expected = f64::from(shift.length_squared());
        assert!(
            (terms.a_to_b - expected).abs() < 1e-3 * expected,
            "{terms:?}"
        );
        assert!(
            (terms.b_to_a - expected).abs() < 1e-3 * expected,
            "{terms:?}"
        );
        assert!((terms.chamfer - 2.0 * expected).abs() < 2e-3 * expected);
    }

    #[test]
    fn directed_terms_follow_the_definition() {
        let a = [Vec3::ZERO];
        let b = [Vec3::X, Vec3::X * 3.0];
        let terms = chamfer_points(&a, &b);
        assert_eq!((terms.a_to_b, terms.b_to_a, terms.chamfer), (1.0, 5.0, 6.0));
        // Against brute force on random sets.
        let (a, b) = (random_points(300, 2), random_points(200, 3));
        let brute = |from: &[Vec3], to: &[Vec3]| {
            from.iter()
                .map(|p| {
                    to.iter()
                        .map(|q| (p.as_dvec3() - q.as_dvec3()).length_squared())
                        .fold(f64::INFINITY, f64::min)
                })
                .sum::<f64>()
                / from.len() as f64
        };
        let terms = chamfer_points(&a, &b);
        assert!((terms.a_to_b - brute(&a, &b)).abs() < 1e-12);
        assert!((terms.b_to_a - brute(&b, &a)).abs() < 1e-12);
    }

    #[test]
    fn empty_and_non_finite_point_sets() {
        let a = random_points(10, 4);
        assert_eq!(chamfer_points(&[], &[]).chamfer, 0.0);
        assert_eq!(chamfer_points(&a, &[]).chamfer, f64::INFINITY);
        assert_eq!(chamfer_points(&[], &a).a_to_b, f64::INFINITY);
        let mut dirty = a.clone();
        dirty.push(Vec3::new(f32::NAN, 0.0, 0.0));
        dirty.push(Vec3::splat(f32::INFINITY));
        assert_eq!(chamfer_points(&dirty, &a).chamfer, 0.0);
    }

    #[test]
    fn sphere_against_a_slightly_larger_sphere() {
        let sphere = unit_sphere();
        let epsilon = 0.02f32;
        let larger = sphere.mapped(|p| p * (1.0 + epsilon));
        let samples = 20_000;
        let report = chamfer(&sphere, &larger, samples, 11).unwrap();
        let floor = sampling_floor(&sphere, samples, 11);
        let excess = report.chamfer - floor;
        let expected = 2.0 * f64::from(epsilon).powi(2);
        assert!(
            (excess - expected).abs() < 0.1 * expected,
            "{report:?}, floor {floor}"
        );
        assert!(report.normal_consistency > 0.98, "{report:?}");
        assert_eq!(report.samples, samples);
    }

    #[test]
    fn sampling_floor_matches_poisson_nearest_neighbours() {
        // For n uniform points on area A, E[d²] to the nearest of n others is A / (π n), so the
        // two directions sum to 2A / (π n).
        let sphere = unit_sphere();
        let area = sphere.area();
        for n in [1000, 4000] {
            let floor = sampling_floor(&sphere, n, 5);
            let expected = 2.0 * area / (std::f64::consts::PI * n as f64);
            assert!(
                (floor - expected).abs() < 0.15 * expected,
                "n {n}: {floor} vs {expected}"
            );
        }
        let self_report = chamfer(&sphere, &sphere, 5000, 6).unwrap();
        assert!(self_report.normal_consistency > 0.99, "{self_report:?}");
    }

    #[test]
    fn mesh_chamfer_is_deterministic_and_checks_its_inputs() {
        let sphere = unit_sphere();
        let shifted = sphere.mapped(|p| p + Vec3::X * 0.01);
        let run = |threads: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| chamfer(&sphere, &shifted, 9000, 1).unwrap())
        };
        assert_eq!(run(1), run(2));
        assert_eq!(
            chamfer(&Mesh::default(), &sphere, 10, 0),
            Err(MetricsError::EmptySurface { which: "a" })
        );
        assert_eq!(
            chamfer(&sphere, &sphere, 0, 0),
            Err(MetricsError::NoSamples)
        );
        let broken = Mesh {
            positions: vec![[0.0; 3]],
            triangles: vec![[0, 0, 1]],
        };
        assert!(matches!(
            chamfer(&sphere, &broken, 10, 0),
            Err(MetricsError::InvalidMesh { which: "b", .. })
        ));
        assert!(sampling_floor(&Mesh::default(), 100, 0).is_nan());
    }

    /// The first mesh of every class in the shared real-mesh folder, merged into one mesh each;
    /// `None` (with a message) where the folder is absent, as in a fresh clone.
    fn real_meshes() -> Option<Vec<(String, Mesh)>> {
        let root = std::path::Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../shared/data/real-meshes"
        ));
        if !root.is_dir() {
            eprintln!("skipping: no real meshes at {}", root.display());
            return None;
        }
        let mut classes: Vec<_> = std::fs::read_dir(root)
            .ok()?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_dir())
            .collect();
        classes.sort();
        let mut meshes = Vec::new();
        for class in classes {
            let mut files: Vec<_> = std::fs::read_dir(&class)
                .ok()?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.extension().is_some_and(|x| x == "obj"))
                .collect();
            files.sort();
            let Some(file) = files.first() else { continue };
            let (models, _) = tobj::load_obj(file, &tobj::GPU_LOAD_OPTIONS).ok()?;
            let mut mesh = Mesh::default();
            for model in models {
                let part = Mesh {
                    positions: model
                        .mesh
                        .positions
                        .chunks_exact(3)
                        .map(|c| [c[0], c[1], c[2]])
                        .collect(),
                    triangles: model
                        .mesh
                        .indices
                        .chunks_exact(3)
                        .map(|c| [c[0], c[1], c[2]])
                        .collect(),
                };
                mesh.append(&part);
            }
            meshes.push((file.display().to_string(), mesh));
        }
        Some(meshes)
    }

    #[test]
    fn real_meshes_have_a_small_floor_and_aligned_normals() {
        let Some(meshes) = real_meshes() else { return };
        assert!(!meshes.is_empty());
        for (name, mesh) in meshes {
            let samples = 4000;
            let report = chamfer(&mesh, &mesh, samples, 3).unwrap();
            // Poisson spacing on a flat surface gives 2A / (π n); thin walls and creases only
            // bring nearest neighbours closer (measured: 0.79–1.0 of it on these meshes).
            let poisson = 2.0 * mesh.area() / (std::f64::consts::PI * samples as f64);
            assert!(
                report.chamfer > 0.6 * poisson && report.chamfer < 1.1 * poisson,
                "{name}: floor {} vs Poisson {poisson}",
                report.chamfer
            );
            // Intersecting parts and thin sheets pair some samples with a differently facing
            // surface; 0.84 is the lowest measured.
            assert!(report.normal_consistency > 0.8, "{name}: {report:?}");
            // Moving one copy by a tenth of the diagonal must show up far above the floor.
            let shift = Vec3::ONE.normalize() * 0.1 * mesh.bbox().diagonal();
            let moved = chamfer(&mesh, &mesh.mapped(|p| p + shift), samples, 3).unwrap();
            assert!(moved.chamfer > 10.0 * report.chamfer, "{name}: {moved:?}");
            assert!(moved.chamfer > 10.0 * report.chamfer, "{name}: {moved:?}");
        }
    }

    #[test]
    fn iou_of_inside_flags() {
        let p = [true, true, false, false];
        let t = [true, false, true, false];
        assert!((occupancy_iou(&p, &t) - 1.0 / 3.0).abs() < 1e-12);
        assert_eq!(occupancy_iou(&p, &p), 1.0);
        assert_eq!(occupancy_iou(&[false; 3], &[false; 3]), 1.0);
        assert_eq!(occupancy_iou(&[], &[]), 1.0);
        assert_eq!(occupancy_iou(&[true], &[false]), 0.0);
        assert!(occupancy_iou(&[true], &[true, true]).is_nan());
    }

    /// A sphere of radius 0.4 split by the plane x = 0.15: F (x ≤ 0.15) and R (the cap), both
    /// closed meshes (the cut vertices flattened onto the plane).
    fn split_sphere() -> (Mesh, Mesh) {
        let sphere = Mesh::icosphere(Vec3::ZERO, 0.4, 4);
        let cut = 0.15;
        let part = |keep_below: bool| Mesh {
            positions: sphere
                .positions
                .iter()
                .map(|&[x, y, z]| {
                    let x = if keep_below { x.min(cut) } else { x.max(cut) };
                    [x, y, z]
                })
                .collect(),
            triangles: sphere.triangles.clone(),
        };
        (part(true), part(false))
    }

    #[test]
    fn join_report_of_the_true_part_and_of_a_shifted_one() {
        let (fractured, restoration) = split_sphere();
        let exact = join_report(&restoration, &fractured, &restoration, 4000, 1).unwrap();
        assert!(exact.overlap < 0.01, "{exact:?}");
        assert!(exact.interface_mean < 1e-3, "{exact:?}");
        assert!(exact.interface_p95 < 2e-3, "{exact:?}");
        assert_eq!(exact.artefact_score, 0.0, "{exact:?}");
        assert_eq!(exact.pieces, 1);
        // Pushed 0.05 into F: a large overlap, and the interface is 0.05 away.
        let shifted = restoration.mapped(|p| p - Vec3::new(0.05, 0.0, 0.0));
        let moved = join_report(&shifted, &fractured, &restoration, 4000, 1).unwrap();
        assert!(moved.overlap > 0.2, "{moved:?}");
        // The flat face is 0.05 away; interface points on the cap's rim are nearer.
        assert!(
            moved.interface_mean > 0.025 && moved.interface_mean <= 0.051,
            "{moved:?}"
        );
        assert!((moved.interface_p95 - 0.05).abs() < 0.005, "{moved:?}");
        assert!(moved.artefact_score > exact.artefact_score, "{moved:?}");
        // An extra piece far away counts as one more piece.
        let mut two = restoration.clone();
        two.append(&Mesh::icosphere(Vec3::new(-0.8, 0.0, 0.0), 0.05, 1));
        assert_eq!(
            join_report(&two, &fractured, &restoration, 1000, 1)
                .unwrap()
                .pieces,
            2
        );
        assert!(matches!(
            join_report(&Mesh::default(), &fractured, &restoration, 1000, 1),
            Err(MetricsError::EmptySurface { .. })
        ));
    }
}
