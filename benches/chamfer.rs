//! Chamfer distance between a ~30k-triangle sphere and a perturbed copy, 30k surface samples
//! each: shapemend's `chamfer_points` (kiddo k-d trees) against scipy's `cKDTree` on the same
//! point sets, checking that both give the same number.

mod common;

use std::path::PathBuf;

use glam::Vec3;
use shapemend::geometry::GridSpec;
use shapemend::geometry::marching_cubes::marching_cubes;
use shapemend::geometry::metrics::{chamfer, chamfer_points};
use shapemend::geometry::sampling::sample_surface;

const SAMPLES: usize = 30_000;
const REPS: usize = 7;

fn main() {
    let grid = GridSpec::cube(1.2, 70);
    let values: Vec<f32> = grid.positions().iter().map(|p| 1.0 - p.length()).collect();
    let sphere = marching_cubes(&grid, &values, 0.0);
    // A smooth radial bump field, up to 2 % of the radius.
    let perturbed = sphere.mapped(|p| {
        p * (1.0 + 0.02 * (5.0 * p.x).sin() * (4.0 * p.y).sin() * (3.0 * p.z + 0.5).sin())
    });
    let points_a: Vec<Vec3> = sample_surface(&sphere, SAMPLES, 1)
        .iter()
        .map(|s| s.position)
        .collect();
    let points_b: Vec<Vec3> = sample_surface(&perturbed, SAMPLES, 2)
        .iter()
        .map(|s| s.position)
        .collect();

    let mut ours = None;
    let all_threads =
        common::median_seconds(REPS, || ours = Some(chamfer_points(&points_a, &points_b)));
    let one_thread = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("a one-thread pool")
        .install(|| {
            common::median_seconds(REPS, || {
                std::hint::black_box(chamfer_points(&points_a, &points_b));
            })
        });
    let with_sampling = common::median_seconds(REPS, || {
        std::hint::black_box(
            chamfer(&sphere, &perturbed, SAMPLES, 1).expect("both meshes have area"),
        );
    });
    let ours = ours.expect("the timed closure ran");

    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("bench-chamfer");
    std::fs::create_dir_all(&dir).expect("create the bench folder");
    let (path_a, path_b, path_out) = (
        dir.join("a.pts"),
        dir.join("b.pts"),
        dir.join("scipy-chamfer.txt"),
    );
    let _ = std::fs::remove_file(&path_out);
    common::write_raw_points(
        &path_a,
        &points_a.iter().map(|p| p.to_array()).collect::<Vec<_>>(),
    );
    common::write_raw_points(
        &path_b,
        &points_b.iter().map(|p| p.to_array()).collect::<Vec<_>>(),
    );
    let args = [path_a, path_b, path_out.clone()].map(|p| p.display().to_string());
    let args = [args.to_vec(), vec![REPS.to_string()]].concat();
    let peer = common::run_peer("chamfer_scipy.py", &args);

    println!(
        "meshes: {} and {} triangles, {SAMPLES} samples each; rayon threads: {}",
        sphere.triangles.len(),
        perturbed.triangles.len(),
        rayon::current_num_threads()
    );
    let name = format!("Chamfer, {}k points each way", SAMPLES / 1000);
    common::report(
        &format!("{name} ({} threads)", rayon::current_num_threads()),
        all_threads,
        "scipy cKDTree",
        peer.clone(),
    );
    common::report(
        &format!("{name} (1 thread)"),
        one_thread,
        "scipy cKDTree",
        peer,
    );
    println!("shapemend chamfer() including sampling both meshes: {with_sampling:.4} s");
    println!(
        "shapemend: chamfer {:.9e} (a→b {:.9e}, b→a {:.9e})",
        ours.chamfer, ours.a_to_b, ours.b_to_a
    );
    match std::fs::read_to_string(&path_out)
        .ok()
        .and_then(|s| s.trim().parse::<f64>().ok())
    {
        Some(theirs) => println!(
            "scipy:     chamfer {theirs:.9e}; relative difference {:.2e}",
            (ours.chamfer - theirs).abs() / theirs.abs()
        ),
        None => println!("scipy value not available for comparison"),
    }
}
