use std::f32::consts::{PI, TAU};
use std::path::Path;

use glam::{DVec3, Vec3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::bvh::MAX_LEAF_TRIANGLES;
use super::expansion::Coefficients;
use super::triangle::{atan2, closest_point_on_triangle, solid_angle_f64};
use super::*;
use crate::geometry::mesh::tests::unit_cube;

/// Largest |fast − exact| accepted anywhere, the brief's bound.
const FAST_VS_EXACT: f32 = 1e-3;

/// The upper half (z ≥ 0) of the unit sphere, open along the equator, outward triangles.
fn hemisphere(rings: u32, segments: u32) -> Mesh {
    let mut positions = vec![[0.0, 0.0, 1.0]];
    for ring in 1..=rings {
        let theta = ring as f32 / rings as f32 * PI / 2.0;
        for segment in 0..segments {
            let phi = segment as f32 / segments as f32 * TAU;
            positions.push([
                theta.sin() * phi.cos(),
                theta.sin() * phi.sin(),
                theta.cos(),
            ]);
        }
    }
    let at = |ring: u32, segment: u32| 1 + (ring - 1) * segments + segment % segments;
    let mut triangles = Vec::new();
    for segment in 0..segments {
        triangles.push([0, at(1, segment), at(1, segment + 1)]);
    }
    for ring in 1..rings {
        for segment in 0..segments {
            let (a, b) = (at(ring, segment), at(ring + 1, segment));
            let (c, d) = (at(ring + 1, segment + 1), at(ring, segment + 1));
            triangles.push([a, b, c]);
            triangles.push([a, c, d]);
        }
    }
    Mesh::new(positions, triangles).unwrap()
}

/// Points in and around `mesh`: half uniform in its box grown by 20 %, half near the surface
/// (a random surface point moved along the triangle normal by ±1e-4 to ±5e-2 of the diagonal,
/// log-uniformly), so both the expansion and the exact near field are exercised.
fn points_in_and_around(mesh: &Mesh, count: usize, seed: u64) -> Vec<Vec3> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let bounds = mesh.bbox();
    let grown_min = bounds.min - bounds.extent() * 0.2;
    let grown_extent = bounds.extent() * 1.4;
    let diagonal = bounds.diagonal();
    (0..count)
        .map(|i| {
            if i % 2 == 0 {
                grown_min + grown_extent * Vec3::new(rng.random(), rng.random(), rng.random())
            } else {
                let [a, b, c] = mesh.triangle_corners(rng.random_range(0..mesh.triangles.len()));
                let (mut u, mut v) = (rng.random::<f32>(), rng.random::<f32>());
                if u + v > 1.0 {
                    (u, v) = (1.0 - u, 1.0 - v);
                }
                let on_surface = a + (b - a) * u + (c - a) * v;
                let normal = (b - a).cross(c - a).normalize_or_zero();
                let magnitude = diagonal * 10f32.powf(rng.random_range(-4.0..-1.3));
                let sign = if rng.random::<bool>() { 1.0 } else { -1.0 };
                on_surface + normal * magnitude * sign
            }
        })
        .collect()
}

/// Largest |fast − exact| over `points`, and the point where it occurs.
fn worst_error(winding: &WindingNumber, points: &[Vec3]) -> (f32, Vec3) {
    let fast = winding.winding_numbers(points);
    points
        .iter()
        .zip(&fast)
        .map(|(&p, &w)| ((w - winding.exact_winding_number(p)).abs(), p))
        .fold(
            (0.0, Vec3::ZERO),
            |worst, e| if e.0 > worst.0 { e } else { worst },
        )
}

fn assert_fast_matches_exact(mesh: &Mesh, count: usize, seed: u64, what: &str) {
    let winding = WindingNumber::new(mesh);
    let points = points_in_and_around(mesh, count, seed);
    let (error, at) = worst_error(&winding, &points);
    println!("{what}: max |fast - exact| = {error:.2e} over {count} points");
    assert!(
        error <= FAST_VS_EXACT,
        "{what}: fast vs exact {error} at {at}"
    );
}

/// Loads an OBJ of the shared real-mesh set, or `None` (with a message) when the set is absent.
fn real_mesh(relative: &str) -> Option<Mesh> {
    let root = Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../shared/data/real-meshes"
    ));
    if !root.is_dir() {
        println!("skipped: real meshes not found at {}", root.display());
        return None;
    }
    let options = tobj::LoadOptions {
        triangulate: true,
        single_index: true,
        ..Default::default()
    };
    let (models, _) = tobj::load_obj(root.join(relative), &options).expect("read real mesh");
    let mut mesh = Mesh::default();
    for model in models {
        let part = Mesh::new(
            model
                .mesh
                .positions
                .chunks_exact(3)
                .map(|p| [p[0], p[1], p[2]])
                .collect(),
            model
                .mesh
                .indices
                .chunks_exact(3)
                .map(|t| [t[0], t[1], t[2]])
                .collect(),
        )
        .expect("valid real mesh");
        mesh.append(&part);
    }
    Some(mesh)
}

#[test]
fn icosahedron_table_is_outward() {
    let sphere = Mesh::icosphere(Vec3::ZERO, 1.0, 2);
    assert!(sphere.topology().is_watertight());
    assert!(sphere.volume() > 3.9, "volume {}", sphere.volume());
}

/// Asserts that `mesh`'s winding number at each point is `expected`: exactly (brute force, to
/// 1e-5) and fast (to the expansion's bound).
fn assert_winding(mesh: &Mesh, expected: f32, points: &[Vec3]) {
    let winding = WindingNumber::new(mesh);
    for &p in points {
        let exact = winding.exact_winding_number(p);
        let fast = winding.winding_number(p);
        assert!(
            (exact - expected).abs() < 1e-5,
            "exact w({p}) = {exact}, expected {expected}"
        );
        assert!(
            (fast - expected).abs() <= FAST_VS_EXACT,
            "fast w({p}) = {fast}, expected {expected}"
        );
    }
}

#[test]
fn closed_meshes_are_one_inside_and_zero_outside() {
    let sphere = Mesh::icosphere(Vec3::ZERO, 1.0, 3);
    assert_winding(
        &sphere,
        1.0,
        &[
            Vec3::ZERO,
            Vec3::new(0.3, -0.5, 0.2),
            Vec3::new(0.0, 0.0, 0.9),
        ],
    );
    assert_winding(
        &sphere,
        0.0,
        &[
            Vec3::new(1.2, 0.0, 0.0),
            Vec3::new(3.0, -2.0, 5.0),
            Vec3::splat(0.7),
        ],
    );

    let cube = unit_cube();
    assert_winding(&cube, 1.0, &[Vec3::splat(0.5), Vec3::new(0.05, 0.95, 0.5)]);
    assert_winding(
        &cube,
        0.0,
        &[Vec3::new(1.05, 0.5, 0.5), Vec3::new(-4.0, 9.0, 2.0)],
    );

    let ring = Mesh::torus(1.0, 0.3, 48, 24);
    assert!(ring.topology().is_watertight() && ring.volume() > 0.0);
    assert_winding(
        &ring,
        1.0,
        &[Vec3::new(1.0, 0.0, 0.0), Vec3::new(0.0, -1.1, 0.1)],
    );
    // The hole and the space above it are outside.
    assert_winding(&ring, 0.0, &[Vec3::ZERO, Vec3::new(0.0, 0.0, 0.5)]);

    let mut pair = Mesh::icosphere(Vec3::new(-1.0, 0.0, 0.0), 0.5, 2);
    pair.append(&Mesh::icosphere(Vec3::new(1.0, 0.0, 0.0), 0.5, 2));
    assert_winding(
        &pair,
        1.0,
        &[Vec3::new(-1.0, 0.1, 0.0), Vec3::new(1.2, 0.0, -0.1)],
    );
    assert_winding(&pair, 0.0, &[Vec3::ZERO, Vec3::new(0.0, 2.0, 0.0)]);
}

#[test]
fn fast_matches_exact_on_closed_meshes() {
    assert_fast_matches_exact(&Mesh::icosphere(Vec3::ZERO, 1.0, 4), 3000, 1, "icosphere");
    assert_fast_matches_exact(&unit_cube(), 3000, 2, "cube");
    assert_fast_matches_exact(&Mesh::torus(1.0, 0.3, 96, 32), 3000, 3, "torus");
    let mut pair = Mesh::icosphere(Vec3::new(-0.6, 0.0, 0.0), 0.5, 3);
    pair.append(&Mesh::icosphere(Vec3::new(0.6, 0.1, 0.0), 0.5, 3));
    assert_fast_matches_exact(&pair, 3000, 4, "two spheres");
}

#[test]
fn open_hemisphere_is_one_half_across_its_opening() {
    let cap = hemisphere(24, 64);
    assert_fast_matches_exact(&cap, 3000, 5, "hemisphere");
    let winding = WindingNumber::new(&cap);
    for p in [
        Vec3::ZERO,
        Vec3::new(0.3, 0.2, 0.0),
        Vec3::new(-0.5, 0.0, 0.0),
        Vec3::new(0.0, -0.6, 0.0),
    ] {
        let w = winding.winding_number(p);
        // Only the polygonal equator differs from the circle, by a tessellation-sized amount.
        assert!((w - 0.5).abs() < 5e-3, "w({p}) = {w}");
    }
    // Farther below the opening the cap covers less than half the sphere of directions.
    let below = winding.winding_number(Vec3::new(0.0, 0.0, -1.0));
    assert!(below > 0.0 && below < 0.2, "below = {below}");
}

#[test]
fn flipping_negates_and_duplicating_doubles() {
    let ring = Mesh::torus(1.0, 0.4, 40, 20);
    let points = points_in_and_around(&ring, 1000, 6);
    let original = WindingNumber::new(&ring);
    let flipped = WindingNumber::new(&ring.flipped());
    let mut doubled_mesh = ring.clone();
    doubled_mesh.append(&ring);
    let doubled = WindingNumber::new(&doubled_mesh);
    let w = original.winding_numbers(&points);
    let w_flipped = flipped.winding_numbers(&points);
    let w_doubled = doubled.winding_numbers(&points);
    for (i, &p) in points.iter().enumerate() {
        assert!((w_flipped[i] + w[i]).abs() < 1e-5, "flipped at {p}");
        // An inside-out mesh (all triangles facing inwards) has the same inside.
        assert_eq!(
            flipped.is_inside(p),
            original.is_inside(p),
            "flipped at {p}"
        );
        let exact = original.exact_winding_number(p);
        assert!((doubled.exact_winding_number(p) - 2.0 * exact).abs() < 1e-5);
        // Each side carries its own expansion error.
        assert!(
            (w_doubled[i] - 2.0 * w[i]).abs() <= 3.0 * FAST_VS_EXACT,
            "doubled at {p}"
        );
    }
}

#[test]
fn sphere_signed_distance_matches_the_analytic_one() {
    let sphere = Mesh::icosphere(Vec3::ZERO, 1.0, 4);
    // Every vertex lies on the sphere; the faces sag inward by at most this much.
    let sag = sphere
        .corners()
        .map(|[a, b, c]| 1.0 - (b - a).cross(c - a).normalize().dot(a).abs())
        .fold(0.0f32, f32::max);
    let winding = WindingNumber::new(&sphere);
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let points: Vec<Vec3> = (0..2000)
        .map(|_| Vec3::new(rng.random(), rng.random(), rng.random()) * 4.0 - 2.0)
        .collect();
    let batched = winding.signed_distances(&points);
    for (&p, &d) in points.iter().zip(&batched) {
        let analytic = p.length() - 1.0;
        assert!(
            (d - analytic).abs() <= sag + 1e-5,
            "sdf({p}) = {d}, |p| - 1 = {analytic}"
        );
        assert_eq!(d, winding.signed_distance(p));
        assert_eq!(d < 0.0, winding.contains(p) && d != 0.0);
    }
    assert!(sag > 0.0 && sag < 0.01, "sag {sag}");
}

#[test]
fn closest_point_matches_brute_force() {
    let ring = Mesh::torus(1.0, 0.3, 40, 16);
    let winding = WindingNumber::new(&ring);
    for p in points_in_and_around(&ring, 1000, 8) {
        let brute = ring
            .corners()
            .map(|corners| closest_point_on_triangle(p, &corners).distance(p))
            .fold(f32::INFINITY, f32::min);
        let (point, distance) = winding.closest_point(p);
        assert!(
            (distance - brute).abs() <= 1e-6,
            "at {p}: {distance} vs {brute}"
        );
        assert!((point.distance(p) - distance).abs() <= 1e-6);
    }
}

#[test]
fn closest_point_on_triangle_regions() {
    let corners = [Vec3::ZERO, Vec3::X, Vec3::Y];
    let cases = [
        (Vec3::new(0.2, 0.2, 1.0), Vec3::new(0.2, 0.2, 0.0)), // face
        (Vec3::new(-1.0, -1.0, 0.5), Vec3::ZERO),             // vertex a
        (Vec3::new(2.0, -0.5, 0.0), Vec3::X),                 // vertex b
        (Vec3::new(0.5, -1.0, 0.0), Vec3::new(0.5, 0.0, 0.0)), // edge ab
        (Vec3::new(1.0, 1.0, 0.0), Vec3::new(0.5, 0.5, 0.0)), // edge bc
        (Vec3::new(-1.0, 0.5, 3.0), Vec3::new(0.0, 0.5, 0.0)), // edge ca
    ];
    for (p, expected) in cases {
        let got = closest_point_on_triangle(p, &corners);
        assert!(got.distance(expected) < 1e-6, "{p}: {got} vs {expected}");
    }
    // Degenerate triangles fall back to their edges instead of dividing by zero.
    let collinear = [Vec3::ZERO, Vec3::X, Vec3::X * 2.0];
    let got = closest_point_on_triangle(Vec3::new(1.5, 1.0, 0.0), &collinear);
    assert!(got.distance(Vec3::new(1.5, 0.0, 0.0)) < 1e-6, "{got}");
    let point = [Vec3::ONE; 3];
    assert_eq!(closest_point_on_triangle(Vec3::ZERO, &point), Vec3::ONE);
}

#[test]
fn fast_arctangent_matches_the_library() {
    let mut rng = ChaCha8Rng::seed_from_u64(13);
    let mut worst = 0.0f64;
    for _ in 0..200_000 {
        let mut draw = || {
            let magnitude = 10f32.powf(rng.random_range(-6.0..6.0));
            if rng.random::<bool>() {
                magnitude
            } else {
                -magnitude
            }
        };
        let (y, x) = (draw(), draw());
        let error = (f64::from(atan2(y, x)) - f64::from(y).atan2(f64::from(x))).abs();
        worst = worst.max(error);
    }
    assert!(worst < 4e-7, "worst {worst}");
    for (y, x) in [
        (1.0f32, 0.0f32),
        (-1.0, 0.0),
        (1.0, -0.0),
        (2.0, -1e-30),
        (-3.0, -1e30),
    ] {
        let error = (atan2(y, x) - y.atan2(x)).abs();
        assert!(
            error < 4e-7,
            "atan2({y}, {x}): {} vs {}",
            atan2(y, x),
            y.atan2(x)
        );
    }
}

#[test]
fn surface_points_and_degenerate_triangles_stay_finite() {
    let mut cube = unit_cube();
    let clean = WindingNumber::new(&cube);
    // A repeated index, a collinear sliver and a zero-size triangle at a corner.
    cube.positions.push([0.5, 0.5, 2.0]);
    cube.positions.push([0.5, 0.5, 3.0]);
    cube.triangles.push([0, 0, 1]);
    cube.triangles.push([8, 9, 8]);
    cube.triangles.push([7, 7, 7]);
    let messy = WindingNumber::new(&cube);
    // On the surface the winding number is the fraction of directions that point into the solid.
    let mut on_surface: Vec<(Vec3, f32)> = (0..8)
        .map(|i| {
            let corner = Vec3::new((i & 1) as f32, ((i >> 1) & 1) as f32, ((i >> 2) & 1) as f32);
            (corner, 0.125)
        })
        .collect();
    on_surface.extend([
        (Vec3::new(0.5, 0.0, 0.0), 0.25),
        (Vec3::new(1.0, 0.5, 1.0), 0.25),
        (Vec3::new(0.5, 0.5, 0.0), 0.5), // on a face diagonal, shared by two triangles
        (Vec3::new(0.25, 0.5, 1.0), 0.5),
        (Vec3::new(0.5, 0.5, 2.5), 0.0), // on the degenerate segment
    ]);
    for &(p, expected) in &on_surface {
        for w in [messy.winding_number(p), messy.exact_winding_number(p)] {
            assert!(
                w.is_finite() && (w - expected).abs() < 1e-4,
                "w({p}) = {w}, expected {expected}"
            );
        }
        let (point, distance) = messy.closest_point(p);
        assert!(
            point.is_finite() && distance.abs() < 1e-6,
            "{p}: {point} {distance}"
        );
        assert!(messy.signed_distance(p).is_finite());
    }
    for p in points_in_and_around(&unit_cube(), 500, 9) {
        let exact = clean.exact_winding_number(p);
        assert!(
            (messy.exact_winding_number(p) - exact).abs() < 1e-5,
            "at {p}"
        );
        assert!(
            (messy.winding_number(p) - exact).abs() < FAST_VS_EXACT,
            "at {p}"
        );
    }
}

#[test]
fn empty_mesh_is_outside_everywhere() {
    let winding = WindingNumber::new(&Mesh::default());
    let p = Vec3::new(0.1, 0.2, 0.3);
    assert_eq!(winding.node_count(), 0);
    assert_eq!(winding.winding_number(p), 0.0);
    assert_eq!(winding.exact_winding_number(p), 0.0);
    assert_eq!(winding.winding_numbers(&[p, -p]), vec![0.0, 0.0]);
    assert_eq!(winding.closest_point(p), (p, f32::INFINITY));
    assert_eq!(winding.signed_distance(p), f32::INFINITY);
    assert!(!winding.contains(p));
    assert!(winding.bounds().is_empty());
}

#[test]
fn invalid_indices_and_odd_beta_do_not_panic() {
    let mut cube = unit_cube();
    cube.triangles.push([0, 1, 99]);
    let winding = WindingNumber::with_beta(&cube, f32::NAN);
    assert_eq!(winding.beta(), DEFAULT_BETA);
    assert_eq!(winding.triangle_count(), 12);
    assert!((winding.winding_number(Vec3::splat(0.5)) - 1.0).abs() < 1e-5);
    assert_eq!(WindingNumber::with_beta(&cube, -3.0).beta(), 1.0);
    let exact_everywhere = WindingNumber::with_beta(&cube, f32::INFINITY);
    let p = Vec3::new(5.0, 0.2, -3.0);
    assert!(
        (exact_everywhere.winding_number(p) - exact_everywhere.exact_winding_number(p)).abs()
            < 1e-6
    );
}

#[test]
fn batches_do_not_depend_on_thread_count() {
    let sphere = Mesh::icosphere(Vec3::ZERO, 1.0, 3);
    let winding = WindingNumber::new(&sphere);
    let points = points_in_and_around(&sphere, 5000, 10);
    let sequential: Vec<f32> = points.iter().map(|&p| winding.winding_number(p)).collect();
    for threads in [1, 3] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        let (w, inside, sdf) = pool.install(|| {
            (
                winding.winding_numbers(&points),
                winding.contains_batch(&points),
                winding.signed_distances(&points),
            )
        });
        assert_eq!(w, sequential, "{threads} threads");
        let expected_inside: Vec<bool> = sequential.iter().map(|&w| w.abs() >= 0.5).collect();
        assert_eq!(inside, expected_inside);
        assert!(
            sdf.iter()
                .zip(&points)
                .all(|(&d, &p)| d == winding.signed_distance(p))
        );
    }
}

#[test]
fn evaluator_is_shareable_and_outlives_its_mesh() {
    fn assert_send_sync_static<T: Send + Sync + 'static>(_: &T) {}
    let winding = {
        let mesh = Mesh::icosphere(Vec3::ZERO, 1.0, 1);
        WindingNumber::new(&mesh)
    };
    assert_send_sync_static(&winding);
    let handle = std::thread::spawn(move || winding.winding_number(Vec3::ZERO));
    assert!((handle.join().unwrap() - 1.0).abs() < 1e-4);
}

#[test]
fn bvh_partitions_the_triangles() {
    let mut mesh = Mesh::torus(1.0, 0.3, 60, 30);
    // Coincident triangles: no plane separates their centroids.
    for _ in 0..50 {
        mesh.triangles.push([0, 1, 2]);
    }
    let winding = WindingNumber::new(&mesh);
    let nodes = &winding.bvh.nodes;
    assert_eq!(winding.winding_nodes.len(), nodes.len());
    assert_eq!(winding.expansions.len(), nodes.len());
    let mut covered = vec![0u32; mesh.triangles.len()];
    let mut stack = vec![0usize];
    while let Some(index) = stack.pop() {
        let node = nodes[index];
        let range = node.first as usize..(node.first + node.count) as usize;
        for corners in &winding.bvh.triangles[range.clone()] {
            for v in corners {
                assert!(node.bounds.contains(*v));
            }
        }
        if node.is_leaf() {
            assert!(
                node.count as usize <= MAX_LEAF_TRIANGLES,
                "leaf of {}",
                node.count
            );
            for slot in &mut covered[range] {
                *slot += 1;
            }
        } else {
            let (left, right) = (nodes[node.left as usize], nodes[node.left as usize + 1]);
            assert_eq!(left.first, node.first);
            assert_eq!(left.first + left.count, right.first);
            assert_eq!(left.count + right.count, node.count);
            stack.extend([node.left as usize, node.left as usize + 1]);
        }
    }
    assert!(
        covered.iter().all(|&c| c == 1),
        "every triangle in exactly one leaf"
    );
}

#[test]
fn expansion_matches_the_series_through_the_fifth_term() {
    // A curved, asymmetric patch, so every moment of the expansion is non-zero.
    let patch: Vec<[Vec3; 3]> = Mesh::icosphere(Vec3::ZERO, 1.0, 2)
        .corners()
        .filter(|[a, _, _]| a.z > 0.4 && a.x > -0.2)
        .collect();
    let (center, radius, coefficients) = Coefficients::<f64>::of(&patch);
    let single = coefficients.narrowed();
    for direction in [
        DVec3::new(0.3, -0.5, 0.8),
        DVec3::new(0.0, 0.0, -1.0), // from the concave side, through the sphere's centre
        DVec3::new(0.1, 0.2, -1.0),
        DVec3::X,
        DVec3::new(1.0, 1.0, 0.2),
    ] {
        let direction = direction.normalize();
        // Along a ray r = t·u the series term in the m-th moment scales exactly as t^−(m+2), so
        // when the first five terms are right, t⁷·(exact − expansion) tends to a constant (the
        // sixth term's); a wrong term j would make it grow as t^(5−j), doubling or more per step.
        let scaled_error = |t: f64| {
            let r = direction * t * radius;
            let exact: f64 = patch.iter().map(|c| solid_angle_f64(center - r, c)).sum();
            (exact - coefficients.evaluate(r.to_array())) * (t * t * t) * (t * t * t) * t
        };
        let scaled = [4.0, 8.0, 16.0, 32.0, 64.0].map(scaled_error);
        for pair in scaled.windows(2) {
            assert!(
                pair[1].abs() <= 1.6 * pair[0].abs() + 1e-9,
                "{direction}: {scaled:?}"
            );
        }
        // The single-precision copy the queries use agrees to its rounding.
        let r = direction * 3.0 * radius;
        let double = coefficients.evaluate(r.to_array());
        let narrow = f64::from(single.solid_angle(r.as_vec3()));
        assert!(
            (narrow - double).abs() <= 1e-6 * double.abs().max(1e-3),
            "{direction}"
        );
    }
}

#[test]
fn shifted_child_moments_match_direct_ones() {
    // Inner nodes combine their children's moments moved to the parent's centre; every node must
    // agree with the expansion computed from its own triangles directly.
    let mut mesh = Mesh::torus(1.0, 0.3, 30, 12);
    mesh.append(&hemisphere(6, 12).mapped(|v| v * 0.5 + Vec3::new(0.2, 0.1, 0.4)));
    let winding = WindingNumber::new(&mesh);
    for (index, node) in winding.bvh.nodes.iter().enumerate() {
        let range = node.first as usize..(node.first + node.count) as usize;
        let (center, radius, direct) = Coefficients::<f64>::of(&winding.bvh.triangles[range]);
        let built = &winding.winding_nodes[index];
        assert!(
            built.center.as_dvec3().distance(center) < 1e-5,
            "node {index} centre"
        );
        let reach = f64::from(built.far_distance_sq).sqrt() / f64::from(winding.beta());
        assert!((reach - radius).abs() < 1e-5, "node {index} radius");
        for direction in [Vec3::new(0.3, -0.5, 0.8), Vec3::new(-1.0, 0.2, 0.1)] {
            let r = direction.normalize() * 3.0 * radius as f32;
            let expected = direct.evaluate(r.as_dvec3().to_array());
            let got = f64::from(winding.expansions[index].solid_angle(r));
            assert!(
                (got - expected).abs() <= 1e-5 * expected.abs().max(1e-2),
                "node {index}"
            );
        }
    }
}

#[test]
fn sphere_seen_from_inside_is_well_within_budget() {
    // The five-term series must leave margin on a sphere seen from inside, the case where a
    // four-term one overshoots (see the expansion module's notes).
    let sphere = Mesh::icosphere(Vec3::ZERO, 1.0, 4);
    let winding = WindingNumber::new(&sphere);
    let points = points_in_and_around(&sphere, 1000, 12);
    let (error, at) = worst_error(&winding, &points);
    assert!(error < 4e-4, "{error} at {at}");
}

#[test]
fn real_meshes_fast_matches_exact() {
    // A closed two-part mug, one with 203 inconsistently oriented edges, and an open bottle.
    for file in ["Mug/D00321.obj", "Mug/D00745.obj", "Bottle/D00711.obj"] {
        let Some(mesh) = real_mesh(file) else {
            return;
        };
        assert_fast_matches_exact(&mesh, 2000, 11, file);
    }
    let Some(mug) = real_mesh("Mug/D00321.obj") else {
        return;
    };
    let winding = WindingNumber::new(&mug);
    let outside = mug.bbox().max + Vec3::splat(0.1);
    assert!(winding.winding_number(outside).abs() < 1e-3);
}
