//! Tests of the fracture search, the tool and the pipeline, on exact procedural solids written
//! here (a ball, a box and a comb of thin plates), plus one real mesh when the data folder exists.

use std::time::Instant;

use glam::Vec3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::*;
use crate::data::samples::{LABEL_BREAK, LABEL_COMPLETE, LABEL_FRACTURED, LABEL_RESTORATION};

/// An exact ball.
struct Ball {
    centre: Vec3,
    radius: f32,
}

impl Occupancy for Ball {
    fn contains(&self, p: Vec3) -> bool {
        self.signed_distance(p) < 0.0
    }
}

impl Solid for Ball {
    fn signed_distance(&self, p: Vec3) -> f32 {
        (p - self.centre).length() - self.radius
    }
    fn bounds(&self) -> Aabb {
        Aabb::new(
            self.centre - Vec3::splat(self.radius),
            self.centre + Vec3::splat(self.radius),
        )
    }
}

/// An exact axis-aligned box centred at the origin.
struct Cuboid {
    half: Vec3,
}

impl Occupancy for Cuboid {
    fn contains(&self, p: Vec3) -> bool {
        self.signed_distance(p) < 0.0
    }
}

impl Solid for Cuboid {
    fn signed_distance(&self, p: Vec3) -> f32 {
        let q = p.abs() - self.half;
        q.max(Vec3::ZERO).length() + q.max_element().min(0.0)
    }
    fn bounds(&self) -> Aabb {
        Aabb::new(-self.half, self.half)
    }
}

/// Thin plates normal to x (thickness 0.03, pitch 0.1) filling [−0.4, 0.4] × [−0.5, 0.5]²: any
/// tool that removes half of it cuts several plates, so R cannot be one piece.
struct Comb;

impl Occupancy for Comb {
    fn contains(&self, p: Vec3) -> bool {
        self.signed_distance(p) < 0.0
    }
}

impl Solid for Comb {
    fn signed_distance(&self, p: Vec3) -> f32 {
        let envelope = Cuboid {
            half: Vec3::new(0.4, 0.5, 0.5),
        }
        .signed_distance(p);
        let pitch = 0.1;
        let nearest_plate = ((p.x - 0.05) / pitch).round() * pitch + 0.05;
        let slab = (p.x - nearest_plate).abs() - 0.015;
        envelope.max(slab)
    }
    fn bounds(&self) -> Aabb {
        Aabb::new(Vec3::new(-0.4, -0.5, -0.5), Vec3::new(0.4, 0.5, 0.5))
    }
}

/// Nothing inside, but a box to look in.
struct Nothing;

impl Occupancy for Nothing {
    fn contains(&self, _: Vec3) -> bool {
        false
    }
}

impl Solid for Nothing {
    fn signed_distance(&self, _: Vec3) -> f32 {
        1.0
    }
    fn bounds(&self) -> Aabb {
        Aabb::new(Vec3::splat(-1.0), Vec3::ONE)
    }
}

/// A preset with a 64³ one-piece grid: the search tests exercise the search, not the resolution.
fn quick(preset: FractureConfig) -> FractureConfig {
    FractureConfig {
        resolution: 64,
        ..preset
    }
}

fn unit_ball() -> Ball {
    Ball {
        centre: Vec3::ZERO,
        radius: 0.5,
    }
}

fn flat_box() -> Cuboid {
    Cuboid {
        half: Vec3::new(0.5, 0.2, 0.35),
    }
}

fn uniform_in(bounds: &Aabb, count: usize, seed: u64) -> Vec<Vec3> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..count)
        .map(|_| bounds.min + bounds.extent() * Vec3::new(rng.random(), rng.random(), rng.random()))
        .collect()
}

/// Independent Monte Carlo estimate of vol(R) / vol(C), with its standard error, after checking
/// that F and R partition C exactly at every point.
fn independent_fraction(complete: &dyn Solid, fracture: &Fracture, seed: u64) -> (f64, f64) {
    let points = uniform_in(&complete.bounds(), 100_000, seed);
    let c = complete.contains_batch(&points);
    let f = fracture.fractured_part(complete).contains_batch(&points);
    let r = fracture.restoration_part(complete).contains_batch(&points);
    let b = fracture.break_set(complete).contains_batch(&points);
    let t = fracture.tool.contains_batch(&points);
    for i in 0..points.len() {
        assert_eq!(f[i], c[i] && b[i], "F != C ∧ B at {}", points[i]);
        assert_eq!(r[i], c[i] && !b[i], "R != C ∧ ¬B at {}", points[i]);
        assert_eq!(b[i], !t[i]);
    }
    let n_c = c.iter().filter(|&&x| x).count() as f64;
    let n_r = r.iter().filter(|&&x| x).count() as f64;
    let n_f = f.iter().filter(|&&x| x).count() as f64;
    assert_eq!(
        n_f + n_r,
        n_c,
        "vol(F) + vol(R) must equal vol(C) point for point"
    );
    let p = n_r / n_c;
    (p, (p * (1.0 - p) / n_c).sqrt())
}

#[test]
fn removed_fraction_lies_in_range_for_both_datasets() {
    let ball = unit_ball();
    let cuboid = flat_box();
    for config in [
        quick(FractureConfig::DATASET_1),
        quick(FractureConfig::DATASET_2),
    ] {
        let (lo, hi) = (
            f64::from(*config.removed.start()),
            f64::from(*config.removed.end()),
        );
        let mut targets = Vec::new();
        for seed in 0..8u64 {
            let solid: &dyn Solid = if seed % 2 == 0 { &ball } else { &cuboid };
            let fracture = fracture(solid, &config, seed).expect("a fracture");
            assert!(
                (lo..=hi).contains(&fracture.removed_fraction),
                "seed {seed}: {} outside {lo}..={hi}",
                fracture.removed_fraction
            );
            assert!((lo..=hi).contains(&fracture.target_fraction));
            assert!(
                (fracture.removed_fraction - fracture.target_fraction).abs()
                    <= 1.0 / config.volume_points as f64,
                "the offset search hits the target to one point"
            );
            // On points the search never saw, the fraction agrees to Monte Carlo precision.
            let (independent, error) = independent_fraction(solid, &fracture, 1000 + seed);
            let p = fracture.removed_fraction;
            let slack = 4.0 * error + 4.0 * (p * (1.0 - p) / config.volume_points as f64).sqrt();
            assert!(
                (independent - fracture.removed_fraction).abs() < slack,
                "seed {seed}: independent {independent} vs measured {}",
                fracture.removed_fraction
            );
            targets.push(fracture.target_fraction);
        }
        // Targets spread over the range rather than sitting at one end.
        let spread = targets.iter().cloned().fold(f64::NEG_INFINITY, f64::max)
            - targets.iter().cloned().fold(f64::INFINITY, f64::min);
        assert!(spread > 0.3 * (hi - lo), "targets {targets:?}");
    }
}

#[test]
fn restoration_is_one_piece_on_its_mesh_and_on_an_independent_grid() {
    let ball = unit_ball();
    let cuboid = flat_box();
    for seed in 0..6u64 {
        let solid: &dyn Solid = if seed % 2 == 0 { &ball } else { &cuboid };
        let preset = if seed < 3 {
            FractureConfig::DATASET_1
        } else {
            FractureConfig::DATASET_2
        };
        let config = FractureConfig {
            resolution: 64,
            samples: 3000,
            ..preset
        };
        let out = fracture_solid(solid, &config, seed).unwrap();
        assert_eq!(
            out.summary.restoration.components, 1,
            "seed {seed}: R's mesh"
        );
        // 97 nodes, another lattice than the search's: a different sampling of the same R.
        let field = NodeField::new(solid, meshing_grid(&solid.bounds(), 97));
        let pieces = field.restoration_pieces(&field.tool_values(&out.fracture.tool), usize::MAX);
        assert_eq!(pieces, 1, "seed {seed}");
    }
}

#[test]
fn pieces_are_counted_with_six_connectivity_and_no_speck_is_ignored() {
    let dims = [5, 4, 3];
    let index = |i: usize, j: usize, k: usize| i + 5 * (j + 4 * k);
    let mut grid = vec![false; 60];
    grid[index(0, 0, 0)] = true;
    grid[index(1, 1, 0)] = true; // touches the first only along an edge: separate
    assert_eq!(count_pieces(&mut grid.clone(), dims, usize::MAX), 2);
    grid[index(1, 0, 0)] = true; // now a face-connected L
    assert_eq!(count_pieces(&mut grid.clone(), dims, usize::MAX), 1);
    grid[index(4, 3, 2)] = true; // a single far voxel is a second piece
    assert_eq!(count_pieces(&mut grid.clone(), dims, usize::MAX), 2);
    grid[index(4, 3, 0)] = true;
    assert_eq!(
        count_pieces(&mut grid.clone(), dims, 2),
        2,
        "counting stops at the limit"
    );
    assert_eq!(count_pieces(&mut grid, dims, usize::MAX), 3);
    assert_eq!(count_pieces(&mut [false; 60], dims, usize::MAX), 0);
}

#[test]
fn a_comb_cannot_lose_half_its_volume_in_one_piece() {
    let config = FractureConfig {
        max_attempts: 6,
        ..quick(FractureConfig::DATASET_2)
    };
    match fracture(&Comb, &config, 3) {
        Err(FractureError::NoValidFracture {
            attempts,
            disconnected,
            unreachable,
        }) => {
            assert_eq!(attempts, 6);
            assert_eq!(disconnected + unreachable, 6);
            assert!(
                disconnected > 0,
                "the one-piece test must reject some attempts"
            );
        }
        other => panic!("expected NoValidFracture, got {other:?}"),
    }
    // A small removal from the same comb can stay inside one plate region and succeed or fail,
    // but never panics and never returns a fraction outside the range.
    if let Ok(f) = fracture(&Comb, &quick(FractureConfig::DATASET_1), 3) {
        assert!((0.05..=0.20).contains(&f.removed_fraction));
    }
}

#[test]
fn fractures_are_deterministic_across_thread_counts_and_differ_between_seeds() {
    let ball = unit_ball();
    let config = quick(FractureConfig::DATASET_1);
    let a = fracture(&ball, &config, 42).unwrap();
    let b = fracture(&ball, &config, 42).unwrap();
    assert_eq!(a, b);
    let single = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap()
        .install(|| fracture(&ball, &config, 42).unwrap());
    assert_eq!(a, single);
    let others: Vec<Fracture> = (43..47)
        .map(|s| fracture(&ball, &config, s).unwrap())
        .collect();
    for other in &others {
        assert_ne!(a.tool, other.tool);
        assert_ne!(a.tool.centre, other.tool.centre);
        assert_ne!(a.target_fraction, other.target_fraction);
    }
}

#[test]
fn tool_field_respects_its_lipschitz_bound_and_stays_in_its_bounds() {
    let ball = unit_ball();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for seed in 0..6 {
        let config = if seed % 2 == 0 {
            quick(FractureConfig::DATASET_1)
        } else {
            FractureConfig {
                box_probability: 1.0,
                cubic_warp: 0.25..=0.25,
                noise_amplitude: 0.08..=0.08,
                ..quick(FractureConfig::DATASET_2)
            }
        };
        let tool = fracture(&ball, &config, seed).unwrap().tool;
        let lipschitz = tool.lipschitz_bound();
        let bounds = tool.bounds();
        let around = Aabb::new(bounds.min - Vec3::splat(0.1), bounds.max + Vec3::splat(0.1));
        let mut inside = 0;
        for _ in 0..20_000 {
            let a =
                around.min + around.extent() * Vec3::new(rng.random(), rng.random(), rng.random());
            let step = Vec3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            ) * 0.05;
            let b = a + step;
            let slope = (tool.field(a) - tool.field(b)).abs() / (a - b).length().max(1e-9);
            assert!(
                slope <= lipschitz * 1.001 + 1e-3,
                "slope {slope} > bound {lipschitz}"
            );
            // The signed distance is a lower bound of the distance to the surface: no surface
            // point lies within |d| of a.
            let d = tool.signed_distance(a);
            if d.abs() > 1e-4 {
                let probe = a + step.normalize_or_zero() * (d.abs() * 0.999);
                assert_eq!(
                    tool.contains(probe),
                    tool.contains(a),
                    "surface within |d| of {a}"
                );
            }
            if tool.contains(a) {
                inside += 1;
                assert!(
                    bounds.contains(a),
                    "{a} inside the tool but outside {bounds:?}"
                );
                assert!(d < 0.0);
            } else {
                assert!(d >= 0.0);
            }
        }
        assert!(
            inside > 400,
            "the probe box should catch the tool ({inside} hits)"
        );
    }
}

#[test]
fn part_fields_agree_with_part_occupancy() {
    let cuboid = flat_box();
    let fracture = fracture(&cuboid, &quick(FractureConfig::DATASET_2), 9).unwrap();
    let points = uniform_in(&cuboid.bounds(), 20_000, 77);
    for kind in [
        PartKind::Fractured,
        PartKind::Restoration,
        PartKind::BreakSet,
    ] {
        let part = fracture.part(&cuboid, kind);
        let inside = part.contains_batch(&points);
        let distances = part.signed_distances(&points);
        for (i, &p) in points.iter().enumerate() {
            assert_eq!(inside[i], part.contains(p));
            assert_eq!(distances[i].to_bits(), part.signed_distance(p).to_bits());
            if distances[i] != 0.0 {
                assert_eq!(inside[i], distances[i] < 0.0, "{kind:?} at {p}");
            }
            if inside[i] && kind != PartKind::BreakSet {
                assert!(part.bounds().contains(p));
            }
        }
    }
}

#[test]
fn a_fracture_survives_json_bit_for_bit() {
    let fracture = fracture(&unit_ball(), &quick(FractureConfig::DATASET_1), 11).unwrap();
    let json = serde_json::to_string(&fracture).unwrap();
    let back: Fracture = serde_json::from_str(&json).unwrap();
    assert_eq!(back, fracture);
    for p in uniform_in(&unit_ball().bounds(), 1000, 3) {
        assert_eq!(
            back.tool.field(p).to_bits(),
            fracture.tool.field(p).to_bits()
        );
    }
    let config: FractureConfig =
        serde_json::from_str(&serde_json::to_string(&FractureConfig::DATASET_2).unwrap()).unwrap();
    assert_eq!(config, FractureConfig::DATASET_2);
}

#[test]
fn bad_configurations_and_solids_are_reported() {
    let ball = unit_ball();
    let bad = [
        FractureConfig {
            removed: 0.3..=0.2,
            ..FractureConfig::DATASET_1
        },
        FractureConfig {
            removed: 0.0..=0.2,
            ..FractureConfig::DATASET_1
        },
        FractureConfig {
            removed: 0.5..=1.0,
            ..FractureConfig::DATASET_1
        },
        FractureConfig {
            volume_points: 10,
            ..FractureConfig::DATASET_1
        },
        FractureConfig {
            max_attempts: 0,
            ..FractureConfig::DATASET_1
        },
        FractureConfig {
            tool_size: 0.0..=0.5,
            ..FractureConfig::DATASET_1
        },
        FractureConfig {
            box_probability: f32::NAN,
            ..FractureConfig::DATASET_1
        },
    ];
    for config in bad {
        assert!(
            matches!(
                fracture(&ball, &config, 0),
                Err(FractureError::InvalidConfig(_))
            ),
            "{config:?}"
        );
    }
    assert!(matches!(
        fracture(&Nothing, &FractureConfig::DATASET_1, 0),
        Err(FractureError::EmptySolid { found: 0, .. })
    ));
    let flat = Cuboid { half: Vec3::ZERO };
    assert!(matches!(
        fracture(&flat, &FractureConfig::DATASET_1, 0),
        Err(FractureError::InvalidBounds { .. })
    ));
    assert!(matches!(
        fracture_mesh(&Mesh::default(), &FractureConfig::DATASET_1, 0),
        Err(FractureError::DegenerateMesh)
    ));
}

#[test]
fn part_meshes_add_up_and_match_the_monte_carlo_fraction() {
    let ball = unit_ball();
    let smaller = FractureConfig {
        resolution: 96,
        samples: 20_000,
        ..FractureConfig::DATASET_2
    };
    // The first at the full default settings, which also gives the timing figure.
    for (seed, config) in [(1, FractureConfig::DATASET_1), (2, smaller)] {
        let start = Instant::now();
        let out = fracture_solid(&ball, &config, seed).unwrap();
        println!(
            "fracture_solid at {}³ with {} samples: {:.2} s",
            config.resolution,
            config.samples,
            start.elapsed().as_secs_f64()
        );
        let s = &out.summary;
        let (vc, vf, vr) = (s.complete.volume, s.fractured.volume, s.restoration.volume);
        let exact = 4.0 / 3.0 * std::f64::consts::PI * 0.125;
        assert!(
            (vc - exact).abs() / exact < 0.01,
            "ball mesh volume {vc} vs {exact}"
        );
        assert!(
            ((vf + vr) - vc).abs() / vc < 0.01,
            "F {vf} + R {vr} vs C {vc}"
        );
        assert!(
            (s.mesh_removed_fraction - s.removed_fraction).abs() < 0.01,
            "mesh fraction {} vs Monte Carlo {}",
            s.mesh_removed_fraction,
            s.removed_fraction
        );
        for (name, mesh) in [
            ("complete", &out.complete),
            ("fractured", &out.fractured),
            ("restoration", &out.restoration),
        ] {
            assert!(
                mesh.topology().is_watertight(),
                "{name} mesh not watertight"
            );
        }
        assert_eq!(s.restoration.components, 1, "R's mesh is one piece");
        assert_eq!(out.samples.len(), config.samples);
        // The model frame is F-normalised: F's box is centred with its longest side 1.
        let f_model = out.samples.model_from_frame.mesh_to_model(&out.fractured);
        let bbox = f_model.bbox();
        assert!(bbox.center().length() < 1e-4 && (bbox.longest_side() - 1.0).abs() < 1e-4);
    }
}

/// A mesh of a ball in unusual units and place, Z up.
fn ball_mesh(centre: Vec3, radius: f32) -> Mesh {
    let ball = Ball { centre, radius };
    let grid = meshing_grid(&ball.bounds(), 40);
    crate::geometry::marching_cubes::mesh_solid(&ball, &grid)
}

#[test]
fn fracture_mesh_returns_meshes_and_samples_in_the_input_frame() {
    let centre = Vec3::new(120.0, -30.0, 55.0);
    let radius = 40.0;
    let mesh = ball_mesh(centre, radius);
    let config = FractureConfig {
        resolution: 48,
        volume_points: 8000,
        samples: 6000,
        ..FractureConfig::DATASET_1
    };
    let out = fracture_mesh(&mesh, &config, 4).unwrap();
    let input_box = mesh.bbox();
    let complete_box = out.complete.bbox();
    assert!(
        (complete_box.min - input_box.min).abs().max_element() < 0.05 * radius
            && (complete_box.max - input_box.max).abs().max_element() < 0.05 * radius,
        "{complete_box:?} vs {input_box:?}"
    );
    let volume_ratio = (out.fractured.volume() + out.restoration.volume()) / out.complete.volume();
    assert!((volume_ratio - 1.0).abs() < 0.02, "{volume_ratio}");
    assert!((0.04..=0.21).contains(&out.summary.mesh_removed_fraction));
    // Labels, mapped back to the input frame, agree with the input ball (away from its surface,
    // where the meshed sphere and the exact one may differ by a cell).
    let back = out.samples.model_from_frame;
    let mut checked = 0;
    for (q, &label) in out.samples.points.iter().zip(&out.samples.labels) {
        let p = back.to_caller(Vec3::from(*q));
        let d = (p - centre).length() - radius;
        if d.abs() > 0.05 * radius {
            assert_eq!(label & LABEL_COMPLETE != 0, d < 0.0, "at {p}");
            checked += 1;
        }
        let b = label & LABEL_BREAK != 0;
        let c = label & LABEL_COMPLETE != 0;
        assert_eq!(label & LABEL_FRACTURED != 0, c && b);
        assert_eq!(label & LABEL_RESTORATION != 0, c && !b);
    }
    assert!(checked > 1000);
    // The tool lives in the normalised frame: its bounds there meet the unit shape.
    let tool_box = out.fracture.tool.bounds();
    assert!(tool_box.distance_squared(Vec3::ZERO) < 1.0);
}

#[test]
fn a_real_mesh_breaks_into_watertight_parts() {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data/real-meshes");
    let path = std::path::Path::new(dir).join("Bottle/m488.obj");
    if !path.exists() {
        println!("skipping: {} is absent", path.display());
        return;
    }
    let (models, _) = tobj::load_obj(&path, &tobj::GPU_LOAD_OPTIONS).unwrap();
    let mut mesh = Mesh::default();
    for model in models {
        let m = &model.mesh;
        let part = Mesh {
            positions: m
                .positions
                .chunks_exact(3)
                .map(|c| [c[0], c[1], c[2]])
                .collect(),
            triangles: m
                .indices
                .chunks_exact(3)
                .map(|c| [c[0], c[1], c[2]])
                .collect(),
        };
        mesh.append(&part);
    }
    let config = FractureConfig {
        resolution: 64,
        samples: 6000,
        volume_points: 16_000,
        ..FractureConfig::DATASET_2
    };
    let start = Instant::now();
    let out = fracture_mesh(&mesh, &config, 0).unwrap();
    println!(
        "real bottle ({} triangles) fractured at 64³ in {:.2} s",
        mesh.triangles.len(),
        start.elapsed().as_secs_f64()
    );
    assert!((0.45..=0.55).contains(&out.summary.removed_fraction));
    assert!((out.summary.mesh_removed_fraction - out.summary.removed_fraction).abs() < 0.03);
    for part in [&out.complete, &out.fractured, &out.restoration] {
        assert!(part.topology().is_watertight());
    }
    assert!(out.samples.validate().is_ok());
}

#[test]
fn several_fractures_of_one_mesh_share_its_field_and_stay_in_range() {
    let mesh = ball_mesh(Vec3::new(3.0, 1.0, -2.0), 2.0);
    let config = FractureConfig {
        resolution: 40,
        volume_points: 8000,
        samples: 3000,
        ..FractureConfig::DATASET_1
    };
    let outputs = fracture_mesh_seeds(&mesh, &config, &[7, 8, 9]).unwrap();
    assert_eq!(outputs.len(), 3);
    let mut tools = Vec::new();
    for output in outputs {
        let output = output.unwrap();
        assert!(
            config
                .removed
                .contains(&(output.summary.removed_fraction as f32))
        );
        assert!(!output.fractured.is_empty() && !output.restoration.is_empty());
        tools.push(output.fracture.tool.centre);
    }
    assert!(
        tools[0] != tools[1] && tools[1] != tools[2],
        "each seed its own fracture"
    );
    // One seed is exactly `fracture_mesh` (its own inside points, as before).
    let single = fracture_mesh_seeds(&mesh, &config, &[7])
        .unwrap()
        .pop()
        .unwrap()
        .unwrap();
    let direct = fracture_mesh(&mesh, &config, 7).unwrap();
    assert_eq!(
        single.summary.removed_fraction,
        direct.summary.removed_fraction
    );
    assert_eq!(single.fractured.positions, direct.fractured.positions);
}
