//! Tests of the procedural classes: determinism, variety, signs, bounds, Lipschitz bounds and
//! the meshed result (watertight, one piece, normalised, thick enough).

use std::collections::{BTreeMap, BTreeSet};

use glam::Vec3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde_json::Value;

use super::*;

/// Seeds every non-meshing test runs per class.
const SEEDS: u64 = 20;
/// Seeds per class that are meshed (meshing dominates the test time).
const MESHED_SEEDS: u64 = SEEDS;
/// Nodes per axis of the test meshes.
const TEST_NODES: usize = 96;

fn all_shapes(seeds: u64) -> Vec<ProceduralShape> {
    ShapeClass::ALL
        .iter()
        .flat_map(|&c| (0..seeds).map(move |s| (c, s)))
        .collect::<Vec<_>>()
        .into_par_iter()
        .map(|(c, s)| ProceduralShape::generate(c, s))
        .collect()
}

fn label(shape: &ProceduralShape) -> String {
    format!("{} seed {}", shape.class(), shape.seed())
}

fn random_point(rng: &mut ChaCha8Rng, half_extent: f32) -> Vec3 {
    Vec3::new(
        rng.random_range(-half_extent..half_extent),
        rng.random_range(-half_extent..half_extent),
        rng.random_range(-half_extent..half_extent),
    )
}

#[test]
fn class_names_round_trip_and_unknown_names_list_the_valid_ones() {
    for class in ShapeClass::ALL {
        assert_eq!(ShapeClass::from_name(class.name()), Ok(class));
        assert_eq!(class.name().to_uppercase().parse::<ShapeClass>(), Ok(class));
        assert_eq!(class.to_string(), class.name());
    }
    let err = "teapot".parse::<ShapeClass>().unwrap_err();
    let message = err.to_string();
    assert!(message.contains("teapot"), "{message}");
    for class in ShapeClass::ALL {
        assert!(message.contains(class.name()), "{message}");
    }
}

#[test]
fn generation_is_deterministic_per_seed() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let points: Vec<Vec3> = (0..64).map(|_| random_point(&mut rng, 0.6)).collect();
    for class in ShapeClass::ALL {
        for seed in [0, 1, 17, u64::MAX] {
            let a = ProceduralShape::generate(class, seed);
            let b = ProceduralShape::generate(class, seed);
            assert_eq!(a.parameters(), b.parameters());
            assert_eq!(a.bounds(), b.bounds());
            for &p in &points {
                assert_eq!(
                    a.signed_distance(p).to_bits(),
                    b.signed_distance(p).to_bits()
                );
            }
        }
    }
}

#[test]
fn parameters_vary_across_seeds_with_every_variant_drawn() {
    for class in ShapeClass::ALL {
        let params: Vec<serde_json::Map<String, Value>> = (0..60)
            .map(|s| {
                let Value::Object(mut map) = ProceduralShape::generate(class, s).parameters()
                else {
                    panic!("parameters of {class} are not an object");
                };
                map.remove("seed");
                map
            })
            .collect();
        let distinct: BTreeSet<String> = params.iter().map(|m| format!("{m:?}")).collect();
        assert_eq!(
            distinct.len(),
            params.len(),
            "{class}: repeated parameter sets"
        );

        let mut values: BTreeMap<&str, BTreeSet<String>> = BTreeMap::new();
        for map in &params {
            for (k, v) in map {
                values.entry(k.as_str()).or_default().insert(v.to_string());
            }
        }
        let continuous = values
            .iter()
            .filter(|(k, v)| {
                v.len() > 30
                    && params
                        .iter()
                        .all(|m| m.get(**k).is_none_or(Value::is_number))
            })
            .count();
        assert!(
            continuous >= 6,
            "{class}: only {continuous} continuous parameters vary: {values:?}"
        );
        let variants: Vec<(&str, usize)> = values
            .iter()
            .filter(|(_, v)| v.iter().all(|s| s.starts_with('"')))
            .map(|(k, v)| (*k, v.len()))
            .filter(|(k, _)| *k != "class")
            .collect();
        assert!(
            variants.len() >= 2,
            "{class}: fewer than two discrete variants: {variants:?}"
        );
        for (name, count) in variants {
            assert!(
                count >= 2,
                "{class}: variant {name} never changes in 60 seeds"
            );
        }
    }
}

/// What a check found wrong, or nothing.
type Check = Result<(), String>;

/// Runs `check` on every shape in parallel and fails with every problem found.
fn assert_all(shapes: &[ProceduralShape], check: impl Fn(&ProceduralShape) -> Check + Sync) {
    let failures: Vec<String> = shapes.par_iter().filter_map(|s| check(s).err()).collect();
    assert!(
        failures.is_empty(),
        "{} failures:\n{}",
        failures.len(),
        failures.join("\n")
    );
}

/// Fails with `message` unless `ok`.
fn ensure(ok: bool, message: impl FnOnce() -> String) -> Check {
    if ok { Ok(()) } else { Err(message()) }
}

/// The class's own inside and outside points have the right sign.
fn check_probes(shape: &ProceduralShape) -> Check {
    let probes = shape.geometry.as_raw().probes();
    let to_model = |p: Vec3| p * shape.scale + shape.translation;
    for (points, inside) in [(probes.inside, true), (probes.outside, false)] {
        for p in points {
            let q = to_model(p);
            ensure(shape.contains(q) == inside, || {
                format!(
                    "{}: {p} (raw) should be {}, sdf {}",
                    label(shape),
                    if inside { "inside" } else { "outside" },
                    shape.signed_distance(q)
                )
            })?;
        }
    }
    Ok(())
}

/// The box is centred with longest side 1, and points just beyond it are outside.
fn check_bounds_hold(shape: &ProceduralShape) -> Check {
    let b = shape.bounds();
    ensure(
        b.center().length() < 1e-5 && (b.longest_side() - 1.0).abs() < 1e-5,
        || format!("{}: bounds {b:?}", label(shape)),
    )?;
    let mut rng = ChaCha8Rng::seed_from_u64(shape.seed() ^ 0x5eed);
    for _ in 0..3000 {
        let mut p = random_point(&mut rng, 0.5);
        let axis = rng.random_range(0..3);
        let max_side = rng.random::<bool>();
        let beyond = rng.random_range(1e-4..0.05f32);
        p[axis] = if max_side {
            b.max[axis] + beyond
        } else {
            b.min[axis] - beyond
        };
        ensure(!shape.contains(p), || {
            format!("{}: {p} beyond the bounds is inside", label(shape))
        })?;
    }
    Ok(())
}

/// True when some point within `depth` of the given face of the bounds is inside the solid:
/// a grid over the face's plane, pushed inward by `depth`.
fn face_is_reached(shape: &ProceduralShape, axis: usize, max_side: bool, depth: f32) -> bool {
    let b = shape.bounds();
    let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
    let steps = 120;
    let mut p = Vec3::ZERO;
    p[axis] = if max_side {
        b.max[axis] - depth
    } else {
        b.min[axis] + depth
    };
    (0..=steps).any(|i| {
        (0..=steps).any(|j| {
            let mut q = p;
            q[u] = b.min[u] + (b.max[u] - b.min[u]) * i as f32 / steps as f32;
            q[v] = b.min[v] + (b.max[v] - b.min[v]) * j as f32 / steps as f32;
            shape.contains(q)
        })
    })
}

/// The solid comes within 0.004 of every face of its box (the box is tight).
fn check_bounds_tight(shape: &ProceduralShape) -> Check {
    for axis in 0..3 {
        for max_side in [false, true] {
            ensure(face_is_reached(shape, axis, max_side, 0.004), || {
                format!(
                    "{}: nothing within 0.004 of face axis {axis} max {max_side}: {:?}",
                    label(shape),
                    shape.bounds()
                )
            })?;
        }
    }
    Ok(())
}

/// `|sdf(p) − sdf(q)| ≤ |p − q|` on random pairs at several distances.
fn check_lipschitz(shape: &ProceduralShape) -> Check {
    let mut rng = ChaCha8Rng::seed_from_u64(shape.seed() + 100);
    for i in 0..3000 {
        let p = random_point(&mut rng, 0.7);
        let scale = [2e-3, 2e-2, 0.2, 1.0][i % 4];
        let q = p + random_point(&mut rng, scale);
        let (a, b) = (shape.signed_distance(p), shape.signed_distance(q));
        ensure((a - b).abs() <= (p - q).length() * 1.001 + 1e-6, || {
            format!(
                "{}: |sdf({p}) - sdf({q})| = |{a} - {b}| > {}",
                label(shape),
                (p - q).length()
            )
        })?;
    }
    Ok(())
}

/// Meshes at `nodes` and checks the mesh: watertight, one component, centred with longest side
/// 1 and standing on the box's floor; every surface point has material 90 % of
/// [`MIN_FEATURE_THICKNESS`] behind it; the field never exceeds the distance to the surface.
fn check_mesh(shape: &ProceduralShape, nodes: usize) -> Check {
    let name = label(shape);
    let grid = shape.mesh_grid(nodes);
    ensure(grid.nodes.iter().all(|&n| n <= nodes), || {
        format!("{name}: grid {:?}", grid.nodes)
    })?;
    let mesh = shape.mesh(nodes);
    let stats = mesh.topology();
    ensure(stats.is_watertight() && stats.components == 1, || {
        format!("{name}: {stats:?}")
    })?;
    ensure(mesh.volume() > 0.0, || format!("{name}: inside out"))?;

    let b = mesh.bbox();
    let bounds = shape.bounds();
    ensure(b.center().length() < 0.01, || {
        format!("{name}: mesh box {b:?} not centred")
    })?;
    ensure((b.longest_side() - 1.0).abs() < 0.01, || {
        format!("{name}: mesh box {b:?}")
    })?;
    ensure((b.min.y - bounds.min.y).abs() < 0.01, || {
        format!("{name}: base {} vs {}", b.min.y, bounds.min.y)
    })?;
    for axis in 0..3 {
        let near = (b.min[axis] - bounds.min[axis]).abs() < 0.01
            && (b.max[axis] - bounds.max[axis]).abs() < 0.01;
        ensure(near, || {
            format!("{name}: mesh box {b:?} vs bounds {bounds:?}")
        })?;
    }

    let depth = 0.9 * MIN_FEATURE_THICKNESS;
    let h = 1e-3;
    let gradient = |p: Vec3| {
        Vec3::new(
            shape.signed_distance(p + Vec3::X * h) - shape.signed_distance(p - Vec3::X * h),
            shape.signed_distance(p + Vec3::Y * h) - shape.signed_distance(p - Vec3::Y * h),
            shape.signed_distance(p + Vec3::Z * h) - shape.signed_distance(p - Vec3::Z * h),
        ) / (2.0 * h)
    };
    for (i, v) in mesh.positions.iter().enumerate().step_by(5) {
        let v = Vec3::from(*v);
        let g = gradient(v);
        let n = g.normalize_or_zero();
        if n == Vec3::ZERO {
            continue;
        }
        // Onto the surface first: marching cubes' vertices are only near it.
        let mut s = v;
        for _ in 0..4 {
            s -= n * shape.signed_distance(s) / g.length().max(0.2);
        }
        // Straight in along the normal, or tilted by 25° (near an acute edge, such as a splayed
        // leg's foot, the straight step leaves through the side; a thin wall fails every way).
        let (u, w) = n.any_orthonormal_pair();
        let tilt = 25f32.to_radians();
        let thick = std::iter::once(-n)
            .chain((0..6).map(|k| {
                let phi = k as f32 * std::f32::consts::TAU / 6.0;
                -n * tilt.cos() + (u * phi.cos() + w * phi.sin()) * tilt.sin()
            }))
            .any(|dir| shape.signed_distance(s + dir * (depth / dir.dot(-n))) < 0.0);
        ensure(thick, || {
            format!(
                "{name}: thin at vertex {i} {v} (normal {n}): sdf {} at depth {depth}",
                shape.signed_distance(s - n * depth)
            )
        })?;
    }

    let mut rng = ChaCha8Rng::seed_from_u64(shape.seed());
    let surface = crate::geometry::winding::WindingNumber::new(&mesh);
    for _ in 0..16 {
        let p = random_point(&mut rng, 0.65);
        let (_, d) = surface.closest_point(p);
        let s = shape.signed_distance(p);
        ensure(s.abs() <= d + grid.spacing, || {
            format!(
                "{name}: |sdf({p})| = {} > distance to the mesh {d}",
                s.abs()
            )
        })?;
    }
    Ok(())
}

#[test]
fn known_points_have_the_right_sign() {
    assert_all(&all_shapes(SEEDS), check_probes);
}

#[test]
fn bounds_are_centred_unit_and_hold_the_solid() {
    assert_all(&all_shapes(SEEDS), check_bounds_hold);
}

#[test]
fn bounds_are_tight_on_every_face() {
    assert_all(&all_shapes(SEEDS), check_bounds_tight);
}

#[test]
fn signed_distance_is_one_lipschitz() {
    assert_all(&all_shapes(SEEDS), check_lipschitz);
}

#[test]
fn meshes_are_watertight_single_normalised_thick_and_bounded_by_the_sdf() {
    assert_all(&all_shapes(MESHED_SEEDS), |s| check_mesh(s, TEST_NODES));
}

#[test]
fn meshes_at_128_nodes_pass_the_same_checks() {
    let shapes: Vec<ProceduralShape> = ShapeClass::ALL
        .iter()
        .map(|&c| ProceduralShape::generate(c, 1000))
        .collect();
    assert_all(&shapes, |s| check_mesh(s, 128));
}

/// Every check on many seeds: `SHAPE_STRESS_SEEDS=500 cargo test --lib data::shapes --
/// --ignored stress --nocapture`.
#[test]
#[ignore = "slow; run by hand"]
fn stress_many_seeds() {
    let seeds: u64 = std::env::var("SHAPE_STRESS_SEEDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(200);
    let shapes = all_shapes(seeds);
    let failures: Vec<String> = shapes
        .par_iter()
        .flat_map_iter(|s| {
            [
                check_probes(s),
                check_bounds_hold(s),
                check_bounds_tight(s),
                check_lipschitz(s),
                check_mesh(s, TEST_NODES),
            ]
            .into_iter()
            .filter_map(Result::err)
        })
        .collect();
    println!("{} shapes, {} failures", shapes.len(), failures.len());
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// Grey-level ray-marched view of a shape from `eye` towards the origin, as binary PGM.
fn render_pgm(shape: &ProceduralShape, size: usize, eye: Vec3) -> Vec<u8> {
    let forward = (-eye).normalize();
    let right = forward.cross(Vec3::Y).normalize();
    let up = right.cross(forward);
    let light = Vec3::new(0.6, 1.0, -0.4).normalize();
    let mut out = format!("P5\n{size} {size}\n255\n").into_bytes();
    for j in 0..size {
        for i in 0..size {
            let u = (i as f32 + 0.5) / size as f32 * 2.0 - 1.0;
            let v = 1.0 - (j as f32 + 0.5) / size as f32 * 2.0;
            let dir = (forward * 2.2 + right * u + up * v).normalize();
            let mut t = 0.5;
            let mut shade = 40u8;
            for _ in 0..400 {
                let p = eye + dir * t;
                let d = shape.signed_distance(p);
                if d < 1e-4 {
                    let h = 1e-3;
                    let n = Vec3::new(
                        shape.signed_distance(p + Vec3::X * h)
                            - shape.signed_distance(p - Vec3::X * h),
                        shape.signed_distance(p + Vec3::Y * h)
                            - shape.signed_distance(p - Vec3::Y * h),
                        shape.signed_distance(p + Vec3::Z * h)
                            - shape.signed_distance(p - Vec3::Z * h),
                    )
                    .normalize_or_zero();
                    shade = (60.0 + 190.0 * n.dot(light).max(0.0)) as u8;
                    break;
                }
                t += d.max(2e-4);
                if t > 5.0 {
                    break;
                }
            }
            out.push(shade);
        }
    }
    out
}

/// Writes STL meshes and PGM renders of the first seeds of every class into
/// `target/shape-previews/` for a look: `cargo test --lib data::shapes -- --ignored previews`.
#[test]
#[ignore = "writes preview files; run by hand"]
fn write_previews() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("target/shape-previews");
    std::fs::create_dir_all(&dir).unwrap();
    let count: u64 = std::env::var("SHAPE_PREVIEWS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(4);
    all_shapes(count).par_iter().for_each(|shape| {
        let stem = format!("{}-{:04}", shape.class(), shape.seed());
        let size = std::env::var("SHAPE_PREVIEW_SIZE")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(200);
        let views = [
            ("", Vec3::new(1.3, 1.0, -1.8)),
            ("-side", Vec3::new(2.2, 0.3, 0.4)),
        ];
        for (suffix, eye) in views {
            let image = render_pgm(shape, size, eye);
            std::fs::write(dir.join(format!("{stem}{suffix}.pgm")), image).unwrap();
        }
        let mesh = shape.mesh(128);
        let triangles: Vec<stl_io::Triangle> = mesh
            .corners()
            .map(|[a, b, c]| stl_io::Triangle {
                normal: stl_io::Normal::new((b - a).cross(c - a).normalize_or_zero().to_array()),
                vertices: [a, b, c].map(|v| stl_io::Vertex::new(v.to_array())),
            })
            .collect();
        let mut file = std::fs::File::create(dir.join(format!("{stem}.stl"))).unwrap();
        stl_io::write_stl(&mut file, triangles.iter()).unwrap();
        let json = serde_json::to_string_pretty(&shape.parameters()).unwrap();
        std::fs::write(dir.join(format!("{stem}.json")), json).unwrap();
    });
}

/// Nanoseconds this thread has run on a CPU, from Linux's schedstat (None elsewhere).
fn thread_cpu_ns() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    text.split_whitespace().next()?.parse().ok()
}

/// Query cost of the signed distance per class (prints nanoseconds per query).
#[test]
#[ignore = "timing; run by hand with --nocapture"]
fn query_speed() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let points: Vec<Vec3> = (0..200_000).map(|_| random_point(&mut rng, 0.6)).collect();
    for class in ShapeClass::ALL {
        let shapes: Vec<ProceduralShape> = (0..8)
            .map(|s| ProceduralShape::generate(class, s))
            .collect();
        // Time on the CPU where Linux reports it (the machine is shared, wall time would
        // measure the neighbours too); the fastest of three rounds.
        let mut sum = 0.0f32;
        let mut ns = f64::INFINITY;
        for _ in 0..3 {
            let (start, cpu_start) = (std::time::Instant::now(), thread_cpu_ns());
            for shape in &shapes {
                for &p in &points {
                    sum += shape.signed_distance(p);
                }
            }
            let spent = match (cpu_start, thread_cpu_ns()) {
                (Some(a), Some(b)) => (b - a) as f64,
                _ => start.elapsed().as_nanos() as f64,
            };
            ns = ns.min(spent / (shapes.len() * points.len()) as f64);
        }
        println!("{class}: {ns:.0} ns per query (single thread; checksum {sum:.1})");
        assert!(ns < 1000.0, "{class}: {ns:.0} ns per query");
    }
}

/// Every discrete variant value (and handle, slat and flute count) is drawn in a fair share of
/// 200 seeds: at least 5 % (prints the table with `--nocapture`).
#[test]
fn variants_are_drawn_in_fair_shares() {
    for class in ShapeClass::ALL {
        let mut counts: BTreeMap<String, BTreeMap<String, usize>> = BTreeMap::new();
        for seed in 0..200 {
            let Value::Object(map) = ProceduralShape::generate(class, seed).parameters() else {
                panic!("parameters of {class} are not an object");
            };
            for (k, v) in map {
                if (v.is_string() && k != "class")
                    || k.ends_with("count")
                    || k == "handles"
                    || k == "back_parts"
                {
                    *counts
                        .entry(k)
                        .or_default()
                        .entry(v.to_string())
                        .or_default() += 1;
                }
            }
        }
        println!("{class}: {counts:?}");
        for (name, values) in &counts {
            assert!(
                values.len() >= 2,
                "{class}: {name} never varies: {values:?}"
            );
            for (value, &n) in values {
                assert!(
                    n >= 10,
                    "{class}: {name} = {value} drawn only {n} times in 200"
                );
            }
        }
    }
}
