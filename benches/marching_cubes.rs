//! Marching cubes on a sphere field at 256³ nodes: shapemend against scikit-image's
//! `measure.marching_cubes` (Lewiner) on the same array.
//!
//! The field is written raw for the peer (`u64` nx, ny, nz, then little-endian `f32` values,
//! x-fastest); the peer writes its mesh back so the two outputs can be compared: triangle counts
//! and the Chamfer distance between the surfaces.

mod common;

use std::path::PathBuf;

use glam::Vec3;
use shapemend::geometry::marching_cubes::marching_cubes;
use shapemend::geometry::metrics::{chamfer, chamfer_points, sampling_floor};
use shapemend::geometry::{GridSpec, Mesh};

const NODES: usize = 256;
const RADIUS: f32 = 0.8;
const REPS: usize = 5;

fn main() {
    let grid = GridSpec::cube(1.0, NODES);
    // Positive inside, as the occupancy convention wants (inside where value > iso).
    let values: Vec<f32> = grid
        .positions()
        .iter()
        .map(|p| RADIUS - p.length())
        .collect();

    let mut ours = Mesh::default();
    let all_threads = common::median_seconds(REPS, || ours = marching_cubes(&grid, &values, 0.0));
    let one_thread = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("a one-thread pool")
        .install(|| {
            common::median_seconds(REPS, || {
                std::hint::black_box(marching_cubes(&grid, &values, 0.0));
            })
        });

    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("bench-marching-cubes");
    std::fs::create_dir_all(&dir).expect("create the bench folder");
    let field_path = dir.join("sphere-256.f32");
    let peer_mesh_path = dir.join("skimage-mesh.raw");
    let _ = std::fs::remove_file(&peer_mesh_path);
    write_raw_field(&field_path, &grid, &values);
    let args = [
        field_path.display().to_string(),
        format!("{},{},{}", grid.origin.x, grid.origin.y, grid.origin.z),
        format!("{}", grid.spacing),
        peer_mesh_path.display().to_string(),
        REPS.to_string(),
    ];
    let peer = common::run_peer("mc_skimage.py", &args);

    let name = format!("marching cubes, sphere {NODES}³");
    println!("rayon threads: {}", rayon::current_num_threads());
    common::report(
        &format!("{name} ({} threads)", rayon::current_num_threads()),
        all_threads,
        "skimage",
        peer.clone(),
    );
    common::report(&format!("{name} (1 thread)"), one_thread, "skimage", peer);

    let stats = ours.topology();
    println!(
        "shapemend: {} vertices, {} triangles, watertight {}, volume {:.6} (exact {:.6})",
        ours.positions.len(),
        ours.triangles.len(),
        stats.is_watertight(),
        ours.volume(),
        4.0 / 3.0 * std::f64::consts::PI * f64::from(RADIUS).powi(3)
    );
    match read_raw_mesh(&peer_mesh_path) {
        Some(theirs) => {
            println!(
                "skimage:   {} vertices, {} triangles, watertight {} (after welding {}), volume {:.6}",
                theirs.positions.len(),
                theirs.triangles.len(),
                theirs.topology().is_watertight(),
                theirs.welded(0.0).topology().is_watertight(),
                theirs.volume().abs()
            );
            println!(
                "triangle ratio shapemend / skimage: {:.4}",
                ours.triangles.len() as f64 / theirs.triangles.len() as f64
            );
            // Both put one vertex on every crossed grid edge, so the vertex sets should coincide
            // up to rounding: a much sharper check than sampled surfaces.
            let as_points = |m: &Mesh| {
                m.positions
                    .iter()
                    .map(|&p| Vec3::from(p))
                    .collect::<Vec<_>>()
            };
            let vertices = chamfer_points(&as_points(&ours), &as_points(&theirs));
            println!(
                "Chamfer between the vertex sets: {:.3e} (a→b {:.3e}, b→a {:.3e}; spacing² = {:.3e})",
                vertices.chamfer,
                vertices.a_to_b,
                vertices.b_to_a,
                grid.spacing * grid.spacing
            );
            match chamfer(&ours, &theirs, 30_000, 1) {
                Ok(r) => println!(
                    "Chamfer between the surfaces, 30k samples: {:.3e} (sampling floor {:.3e}), normal consistency {:.5}",
                    r.chamfer,
                    sampling_floor(&ours, 30_000, 1),
                    r.normal_consistency
                ),
                Err(e) => println!("Chamfer(shapemend, skimage) failed: {e}"),
            }
        }
        None => println!("skimage mesh not available for comparison"),
    }
}

/// `u64` node counts x, y, z, then the values as little-endian `f32`, x-fastest.
fn write_raw_field(path: &std::path::Path, grid: &GridSpec, values: &[f32]) {
    let mut bytes = Vec::with_capacity(24 + values.len() * 4);
    for n in grid.nodes {
        bytes.extend((n as u64).to_le_bytes());
    }
    for v in values {
        bytes.extend(v.to_le_bytes());
    }
    std::fs::write(path, bytes).expect("write the raw field for the peer");
}

/// Reads the layout of `common::write_raw_mesh`; `None` when the file is missing or malformed.
fn read_raw_mesh(path: &std::path::Path) -> Option<Mesh> {
    let bytes = std::fs::read(path).ok()?;
    let word = |at: usize| -> Option<[u8; 4]> { bytes.get(at..at + 4)?.try_into().ok() };
    let count = |at: usize| -> Option<usize> {
        Some(u64::from_le_bytes(bytes.get(at..at + 8)?.try_into().ok()?) as usize)
    };
    let (nv, nt) = (count(0)?, count(8)?);
    let mut at = 16;
    let mut positions = Vec::with_capacity(nv);
    for _ in 0..nv {
        let mut p = [0.0f32; 3];
        for c in &mut p {
            *c = f32::from_le_bytes(word(at)?);
            at += 4;
        }
        positions.push(p);
    }
    let mut triangles = Vec::with_capacity(nt);
    for _ in 0..nt {
        let mut t = [0u32; 3];
        for i in &mut t {
            *i = u32::from_le_bytes(word(at)?);
            at += 4;
        }
        triangles.push(t);
    }
    Mesh::new(positions, triangles).ok()
}
