//! Benchmark of the fast winding number: BVH build, 1M inside queries on 2 threads, the exact
//! brute force on a subset, and trimesh's ray-parity `contains` as the peer.
//!
//! Run with `cargo bench --bench winding`. The mesh is the ~30k-triangle closed real mug
//! `Mug/D00747.obj` when the shared real-mesh folder is present, else a 30,000-triangle torus.
//! `SHAPEMEND_BENCH_PEER_POINTS` sets how many of the points the (much slower) peer gets.

mod common;

use std::path::Path;

use glam::Vec3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use shapemend::geometry::winding::WindingNumber;
use shapemend::geometry::{Mesh, Occupancy};

const THREADS: usize = 2;
const QUERY_POINTS: usize = 1_000_000;
const EXACT_POINTS: usize = 500;
const DEFAULT_PEER_POINTS: usize = 10_000;
const REAL_MESH: &str = "Mug/D00747.obj";

/// The real mug, or `None` when the shared data folder is absent or unreadable.
fn real_mesh() -> Option<Mesh> {
    let path = Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../shared/data/real-meshes"
    ))
    .join(REAL_MESH);
    shapemend::geometry::io::read_mesh(&path).ok()
}

/// CPU seconds all threads of this process have run so far, from Linux's per-thread schedstat
/// (None elsewhere). The machine is shared, so CPU time shows the work where wall time shows the
/// wait as well.
fn process_cpu_seconds() -> Option<f64> {
    let mut nanoseconds = 0u64;
    for task in std::fs::read_dir("/proc/self/task").ok()? {
        let stat = std::fs::read_to_string(task.ok()?.path().join("schedstat")).ok()?;
        nanoseconds += stat.split_whitespace().next()?.parse::<u64>().ok()?;
    }
    Some(nanoseconds as f64 * 1e-9)
}

/// Median wall seconds of `reps` runs of `f` (after a warm-up run, as [`common::median_seconds`])
/// and the mean CPU seconds per run over all of them, when the platform reports it.
fn wall_and_cpu(reps: usize, f: impl FnMut()) -> (f64, Option<f64>) {
    let before = process_cpu_seconds();
    let wall = common::median_seconds(reps, f);
    let runs = (reps.max(1) + 1) as f64;
    let cpu = before
        .zip(process_cpu_seconds())
        .map(|(before, after)| (after - before) / runs);
    (wall, cpu)
}

/// The 1-minute load average, to judge how contended the timings were.
fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|s| s.split_whitespace().next().map(str::to_string))
        .unwrap_or_else(|| "unknown".into())
}

fn main() {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(THREADS)
        .build()
        .expect("rayon pool");
    let (mesh, name) = match real_mesh() {
        Some(mesh) => (mesh, REAL_MESH.to_string()),
        None => (
            Mesh::torus(1.0, 0.35, 200, 75),
            "synthetic torus (real meshes absent)".to_string(),
        ),
    };
    let bounds = mesh.bbox();
    let grown_min = bounds.min - bounds.extent() * 0.05;
    let grown_extent = bounds.extent() * 1.1;
    let mut rng = ChaCha8Rng::seed_from_u64(2024);
    let points: Vec<Vec3> = (0..QUERY_POINTS)
        .map(|_| grown_min + grown_extent * Vec3::new(rng.random(), rng.random(), rng.random()))
        .collect();
    println!(
        "winding bench: {name}, {} triangles, {} query points in its box grown 10%, {THREADS} threads",
        mesh.triangles.len(),
        points.len()
    );

    pool.install(|| {
        let build_s = common::median_seconds(5, || {
            std::hint::black_box(WindingNumber::new(&mesh));
        });
        let winding = WindingNumber::new(&mesh);
        println!(
            "BVH build: {:.4} s ({} nodes, beta {})",
            build_s,
            winding.node_count(),
            winding.beta()
        );

        let mut fast = Vec::new();
        let (query_s, query_cpu) = wall_and_cpu(3, || {
            fast = winding.winding_numbers(&points);
        });
        println!(
            "fast winding, {} points: {:.3} s wall ({:.2} M points/s){}; load average {}",
            points.len(),
            query_s,
            points.len() as f64 / query_s / 1e6,
            query_cpu
                .map(|cpu| format!(
                    ", {cpu:.3} CPU-s ({:.2} us per point per thread)",
                    cpu / points.len() as f64 * 1e6
                ))
                .unwrap_or_default(),
            load_average()
        );

        let subset = &points[..EXACT_POINTS];
        // Single-threaded on this thread, so CPU time is this thread's work.
        let mut exact = Vec::new();
        let (exact_wall, exact_cpu) = wall_and_cpu(1, || {
            exact = subset.iter().map(|&p| winding.exact_winding_number(p)).collect();
        });
        let mut fast_subset = Vec::new();
        let (fast_wall, fast_cpu) = wall_and_cpu(3, || {
            fast_subset = subset.iter().map(|&p| winding.winding_number(p)).collect();
        });
        let exact_per_point = exact_cpu.unwrap_or(exact_wall) / subset.len() as f64;
        let fast_per_point = fast_cpu.unwrap_or(fast_wall) / subset.len() as f64;
        let max_error = fast_subset
            .iter()
            .zip(&exact)
            .map(|(f, e)| (f - e).abs())
            .fold(0.0f32, f32::max);
        let mean_error =
            fast_subset.iter().zip(&exact).map(|(f, e)| f64::from((f - e).abs())).sum::<f64>() / subset.len() as f64;
        println!(
            "exact brute force, {} points, 1 thread: {:.1} us/point vs fast {:.2} us/point (CPU time): \
             {:.0}x; |fast - exact| max {:.2e}, mean {:.2e}",
            subset.len(),
            exact_per_point * 1e6,
            fast_per_point * 1e6,
            exact_per_point / fast_per_point,
            max_error,
            mean_error
        );
        println!(
            "exact brute force for all {} points would take about {:.0} s on {THREADS} threads",
            points.len(),
            exact_per_point * points.len() as f64 / THREADS as f64
        );

        let peer_points = std::env::var("SHAPEMEND_BENCH_PEER_POINTS")
            .ok()
            .and_then(|s| s.parse::<usize>().ok())
            .unwrap_or(DEFAULT_PEER_POINTS)
            .clamp(1, points.len());
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/bench-data");
        std::fs::create_dir_all(&dir).expect("create target/bench-data");
        let mesh_path = dir.join("winding_mesh.raw");
        let points_path = dir.join("winding_points.raw");
        let mask_path = dir.join("winding_trimesh_mask.u8");
        common::write_raw_mesh(&mesh_path, &mesh.positions, &mesh.triangles);
        let raw_points: Vec<[f32; 3]> = points[..peer_points].iter().map(|p| p.to_array()).collect();
        common::write_raw_points(&points_path, &raw_points);
        let peer_subset = &points[..peer_points];
        let ours_s = common::median_seconds(3, || {
            let fresh = WindingNumber::new(&mesh);
            std::hint::black_box(fresh.contains_batch(peer_subset));
        });
        let _ = std::fs::remove_file(&mask_path);
        let peer = common::run_peer(
            "winding_trimesh.py",
            &[
                mesh_path.display().to_string(),
                points_path.display().to_string(),
                peer_points.to_string(),
                "1".to_string(),
                mask_path.display().to_string(),
            ],
        );
        common::report(
            &format!("build + contains, first {peer_points} points"),
            ours_s,
            "trimesh ray test (1 thread)",
            peer,
        );
        if let Ok(mask) = std::fs::read(&mask_path) {
            let ours = winding.contains_batch(peer_subset);
            let agree = mask.iter().zip(&ours).filter(|(m, o)| (**m != 0) == **o).count();
            println!(
                "inside agreement with trimesh: {agree}/{} ({:.3}%)",
                ours.len(),
                100.0 * agree as f64 / ours.len() as f64
            );
        }
        beta_sweep(&mesh, &points);
        let inside = fast.iter().filter(|&&w| w >= 0.5).count();
        println!("inside fraction over all {} points: {:.4}", points.len(), inside as f64 / points.len() as f64);
    });
}

/// Time and accuracy against the opening parameter β, on a subset of the points plus points near
/// the surface (where the expansion is used for the most nodes at the edge of its validity).
fn beta_sweep(mesh: &Mesh, points: &[Vec3]) {
    const SWEEP_POINTS: usize = 200_000;
    const ERROR_POINTS: usize = 400;
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let diagonal = mesh.bbox().diagonal();
    let mut probes: Vec<Vec3> = points[..ERROR_POINTS / 2].to_vec();
    probes.extend((0..ERROR_POINTS / 2).map(|_| {
        let [a, b, c] = mesh.triangle_corners(rng.random_range(0..mesh.triangles.len()));
        let (mut u, mut v) = (rng.random::<f32>(), rng.random::<f32>());
        if u + v > 1.0 {
            (u, v) = (1.0 - u, 1.0 - v);
        }
        let normal = (b - a).cross(c - a).normalize_or_zero();
        let offset = diagonal * 10f32.powf(rng.random_range(-4.0..-1.3));
        a + (b - a) * u
            + (c - a) * v
            + normal * offset * if rng.random::<bool>() { 1.0 } else { -1.0 }
    }));
    let reference = WindingNumber::new(mesh);
    let exact: Vec<f32> = probes
        .iter()
        .map(|&p| reference.exact_winding_number(p))
        .collect();
    let subset = &points[..SWEEP_POINTS];
    println!(
        "beta sweep: time for {SWEEP_POINTS} box points; |fast - exact| over {ERROR_POINTS} box + near-surface points"
    );
    for beta in [2.0f32, 2.25, 2.5, 3.0] {
        let winding = WindingNumber::with_beta(mesh, beta);
        let (wall, cpu) = wall_and_cpu(3, || {
            std::hint::black_box(winding.winding_numbers(subset));
        });
        let fast = winding.winding_numbers(&probes);
        let errors: Vec<f32> = fast
            .iter()
            .zip(&exact)
            .map(|(f, e)| (f - e).abs())
            .collect();
        let max = errors.iter().copied().fold(0.0f32, f32::max);
        let mean = errors.iter().map(|&e| f64::from(e)).sum::<f64>() / errors.len() as f64;
        let per_million = |seconds: f64| seconds * 1e6 / SWEEP_POINTS as f64;
        println!(
            "  beta {beta:>4}: {:>7.3} s wall{} per 1M points, max error {max:.2e}, mean {mean:.2e}",
            per_million(wall),
            cpu.map(|cpu| format!(" ({:.3} CPU-s)", per_million(cpu)))
                .unwrap_or_default(),
        );
    }
}
