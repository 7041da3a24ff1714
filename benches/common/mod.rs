//! Shared helpers of the bench binaries: median timing, the Python peer runner, result lines.
//!
//! Peers are Python scripts under `benches/peers/` that print one line `SECONDS=<median seconds>`.
//! They run with `$SHAPEMEND_BENCH_PYTHON`, else `.venv-bench/bin/python` when that exists, else
//! `python3`; a peer whose packages are missing is reported as skipped, never faked.

#![allow(dead_code)]

use std::path::Path;
use std::process::Command;
use std::time::Instant;

/// Median wall-clock seconds of `reps` runs of `f`, after one warm-up run.
pub fn median_seconds(reps: usize, mut f: impl FnMut()) -> f64 {
    f();
    let mut times: Vec<f64> = (0..reps.max(1))
        .map(|_| {
            let start = Instant::now();
            f();
            start.elapsed().as_secs_f64()
        })
        .collect();
    times.sort_by(f64::total_cmp);
    times[times.len() / 2]
}

/// The Python interpreter that runs the peers.
pub fn python() -> String {
    if let Ok(p) = std::env::var("SHAPEMEND_BENCH_PYTHON") {
        return p;
    }
    let venv = Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv-bench/bin/python");
    if venv.exists() {
        return venv.display().to_string();
    }
    "python3".into()
}

/// Runs `benches/peers/<script>` with `args`; its median seconds, or why it could not run.
pub fn run_peer(script: &str, args: &[String]) -> Result<f64, String> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("benches/peers")
        .join(script);
    let out = Command::new(python())
        .arg(&path)
        .args(args)
        .output()
        .map_err(|e| format!("cannot start {}: {e}", python()))?;
    let stdout = String::from_utf8_lossy(&out.stdout);
    stdout
        .lines()
        .find_map(|l| l.strip_prefix("SECONDS="))
        .and_then(|s| s.trim().parse().ok())
        .ok_or_else(|| {
            let err = String::from_utf8_lossy(&out.stderr);
            format!(
                "peer {script} gave no result: {}",
                err.lines().last().unwrap_or("")
            )
        })
}

/// Prints one result line: our time, the peer's, and the speed ratio (peer time / our time).
pub fn report(name: &str, ours_s: f64, peer_name: &str, peer: Result<f64, String>) {
    match peer {
        Ok(p) => println!(
            "{name:<40} shapemend {ours_s:>9.4} s   {peer_name} {p:>9.4} s   speedup {:>6.2}x",
            p / ours_s
        ),
        Err(why) => println!("{name:<40} shapemend {ours_s:>9.4} s   {peer_name} skipped ({why})"),
    }
}

/// Writes a mesh as raw arrays: a `u64` vertex count, a `u64` triangle count, then positions and
/// triangles as little-endian `f32`/`u32`, so Python peers can load it with `numpy.fromfile`.
pub fn write_raw_mesh(path: &Path, positions: &[[f32; 3]], triangles: &[[u32; 3]]) {
    let mut bytes = Vec::new();
    bytes.extend((positions.len() as u64).to_le_bytes());
    bytes.extend((triangles.len() as u64).to_le_bytes());
    for p in positions.iter().flatten() {
        bytes.extend(p.to_le_bytes());
    }
    for i in triangles.iter().flatten() {
        bytes.extend(i.to_le_bytes());
    }
    std::fs::write(path, bytes).expect("write raw mesh for the peer");
}

/// Writes points as little-endian `f32` triples with a `u64` count in front.
pub fn write_raw_points(path: &Path, points: &[[f32; 3]]) {
    let mut bytes = Vec::new();
    bytes.extend((points.len() as u64).to_le_bytes());
    for p in points.iter().flatten() {
        bytes.extend(p.to_le_bytes());
    }
    std::fs::write(path, bytes).expect("write raw points for the peer");
}
