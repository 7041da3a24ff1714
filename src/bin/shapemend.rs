//! The `shapemend` command line: generate, fracture, dataset, chamfer (and, as the engine lands,
//! train, restore, eval, render, bench). Thin: it parses, calls the library, prints.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;

use shapemend::data::fracture::{FractureConfig, fracture_mesh};
use shapemend::data::shapes::{ProceduralShape, ShapeClass};
use shapemend::geometry::io::{MeshFormat, read_mesh, write_mesh};
use shapemend::geometry::metrics::{DEFAULT_CHAMFER_SAMPLES, chamfer};

#[derive(Parser)]
#[command(name = "shapemend", version, about = "Restore broken 3D objects", long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Write procedurally generated shapes of a class as DIR/<class>-NNNN.stl plus DIR/manifest.json.
    Generate {
        /// Shape class: mug, bottle, vase, table or chair.
        #[arg(long)]
        class: ShapeClass,
        /// Number of shapes.
        #[arg(long, default_value_t = 8)]
        count: usize,
        /// Seed of the first shape (shape i uses seed + i).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Marching-cubes nodes per axis for the exported meshes.
        #[arg(long, default_value_t = 128)]
        resolution: usize,
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
    },
    /// Break a mesh: writes complete.stl, fractured.stl, restoration.stl, samples.bin, fracture.json.
    Fracture {
        /// The mesh to break (STL, OBJ, PLY, OFF or 3MF).
        input: PathBuf,
        /// Range of the removed volume fraction, e.g. 0.05..0.20 (Dataset 1) or 0.45..0.55.
        #[arg(long, default_value = "0.05..0.20", value_parser = parse_range)]
        removed: (f32, f32),
        /// Seed of the fracture.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Labelled samples to write.
        #[arg(long, default_value_t = 100_000)]
        samples: usize,
        /// Marching-cubes nodes along the longest side for the output meshes.
        #[arg(long, default_value_t = FractureConfig::default().resolution)]
        resolution: usize,
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
    },
    /// Generate a train/val/test split of fractured procedural shapes of one class.
    Dataset {
        /// Shape class: mug, bottle, vase, table or chair.
        #[arg(long)]
        class: ShapeClass,
        /// Number of shapes in all splits together (70/15/15).
        #[arg(long, default_value_t = 100)]
        count: usize,
        /// Range of the removed volume fraction.
        #[arg(long, default_value = "0.05..0.20", value_parser = parse_range)]
        removed: (f32, f32),
        /// Labelled samples per shape.
        #[arg(long, default_value_t = 100_000)]
        samples: usize,
        /// Base seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
    },
    /// Chamfer distance and normal consistency of two meshes, as one JSON object.
    Chamfer {
        /// First mesh.
        a: PathBuf,
        /// Second mesh.
        b: PathBuf,
        /// Surface samples per mesh.
        #[arg(long, default_value_t = DEFAULT_CHAMFER_SAMPLES)]
        samples: usize,
        /// Sampling seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
}

/// Parses `A..B` into an ordered pair of fractions in [0, 1].
fn parse_range(s: &str) -> Result<(f32, f32), String> {
    let (a, b) = s
        .split_once("..")
        .ok_or_else(|| format!("expected a range like 0.05..0.20, got {s:?}"))?;
    let parse = |t: &str| {
        t.trim()
            .trim_start_matches('=')
            .parse::<f32>()
            .map_err(|e| format!("{t:?} is not a number: {e}"))
    };
    let (a, b) = (parse(a)?, parse(b)?);
    if !(0.0 < a && a <= b && b < 1.0) {
        return Err(format!("need 0 < min <= max < 1, got {a}..{b}"));
    }
    Ok((a, b))
}

fn progress_bar(len: u64, what: &str) -> ProgressBar {
    let bar = ProgressBar::new(len);
    bar.set_style(
        ProgressStyle::with_template(
            "{msg:>12} [{bar:40}] {pos}/{len} {elapsed_precise} ETA {eta}",
        )
        .expect("static template")
        .progress_chars("=> "),
    );
    bar.set_message(what.to_string());
    bar
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli.command) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("shapemend: {e}");
            ExitCode::FAILURE
        }
    }
}

type CliResult = Result<(), Box<dyn std::error::Error>>;

fn run(command: Command) -> CliResult {
    match command {
        Command::Generate {
            class,
            count,
            seed,
            resolution,
            out,
        } => generate(class, count, seed, resolution, &out),
        Command::Fracture {
            input,
            removed,
            seed,
            samples,
            resolution,
            out,
        } => fracture(&input, removed, seed, samples, resolution, &out),
        Command::Dataset {
            class,
            count,
            removed,
            samples,
            seed,
            out,
        } => dataset(class, count, removed, samples, seed, &out),
        Command::Chamfer {
            a,
            b,
            samples,
            seed,
        } => {
            let report = chamfer(&read_mesh(&a)?, &read_mesh(&b)?, samples, seed)?;
            println!("{}", serde_json::to_string(&report)?);
            Ok(())
        }
    }
}

fn generate(
    class: ShapeClass,
    count: usize,
    seed: u64,
    resolution: usize,
    out: &Path,
) -> CliResult {
    std::fs::create_dir_all(out)?;
    let bar = progress_bar(count as u64, "generate");
    let entries: Vec<serde_json::Value> = (0..count)
        .into_par_iter()
        .map(|i| {
            let shape_seed = seed + i as u64;
            let shape = ProceduralShape::generate(class, shape_seed);
            let mesh = shape.mesh(resolution);
            let file = format!("{}-{i:04}.stl", class.name());
            write_mesh(&mesh, &out.join(&file), Some(MeshFormat::Stl))?;
            bar.inc(1);
            Ok(serde_json::json!({
                "file": file,
                "class": class.name(),
                "seed": shape_seed,
                "parameters": shape.parameters(),
                "triangles": mesh.triangles.len(),
                "volume": mesh.volume(),
            }))
        })
        .collect::<Result<_, shapemend::geometry::io::IoError>>()?;
    bar.finish();
    let manifest = serde_json::json!({
        "class": class.name(),
        "count": count,
        "seed": seed,
        "resolution": resolution,
        "shapes": entries,
    });
    std::fs::write(
        out.join("manifest.json"),
        serde_json::to_string_pretty(&manifest)?,
    )?;
    println!("wrote {count} {} shapes to {}", class.name(), out.display());
    Ok(())
}

fn fracture(
    input: &Path,
    removed: (f32, f32),
    seed: u64,
    samples: usize,
    resolution: usize,
    out: &Path,
) -> CliResult {
    let start = Instant::now();
    let mesh = read_mesh(input)?;
    let config = FractureConfig {
        removed: removed.0..=removed.1,
        samples,
        resolution,
        ..FractureConfig::default()
    };
    let result = fracture_mesh(&mesh, &config, seed)?;
    std::fs::create_dir_all(out)?;
    write_mesh(
        &result.complete,
        &out.join("complete.stl"),
        Some(MeshFormat::Stl),
    )?;
    write_mesh(
        &result.fractured,
        &out.join("fractured.stl"),
        Some(MeshFormat::Stl),
    )?;
    write_mesh(
        &result.restoration,
        &out.join("restoration.stl"),
        Some(MeshFormat::Stl),
    )?;
    result.samples.write(&out.join("samples.bin"))?;
    std::fs::write(
        out.join("fracture.json"),
        serde_json::to_string_pretty(&result.summary)?,
    )?;
    println!(
        "removed {:.1} % of the volume in {:.1} s; wrote {}",
        100.0 * result.summary.removed_fraction,
        start.elapsed().as_secs_f64(),
        out.display()
    );
    Ok(())
}

fn dataset(
    class: ShapeClass,
    count: usize,
    removed: (f32, f32),
    samples: usize,
    seed: u64,
    out: &Path,
) -> CliResult {
    let config = FractureConfig {
        removed: removed.0..=removed.1,
        samples,
        ..FractureConfig::default()
    };
    let bar = progress_bar(count as u64, "dataset");
    shapemend::data::dataset::generate_split(class, count, &config, seed, out, &|| bar.inc(1))?;
    bar.finish();
    println!(
        "wrote {count} fractured {} shapes to {}",
        class.name(),
        out.display()
    );
    Ok(())
}
