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
use shapemend::geometry::transform::UpAxis;
use shapemend::model::decoder::{PRESET_NAMES, Part, ShapeDecoderConfig};
use shapemend::model::file::ModelFile;
use shapemend::restore::job::{Progress, RestoreJob, RestoreOptions, Stage};
use shapemend::train::{TrainConfig, TrainHooks, TrainProgress};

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
    /// Train a model for one class on freshly generated fractured shapes and write a .smm file.
    Train {
        /// Shape class: mug, bottle, vase, table or chair.
        #[arg(long)]
        class: ShapeClass,
        /// Architecture preset (paper, deepmend, cpu, tiny, deepsdf).
        #[arg(long, default_value = "cpu")]
        preset: String,
        /// Fractured training shapes to generate.
        #[arg(long, default_value_t = 64)]
        shapes: usize,
        /// Range of the removed volume fraction.
        #[arg(long, default_value = "0.05..0.20", value_parser = parse_range)]
        removed: (f32, f32),
        /// Labelled samples per training shape.
        #[arg(long, default_value_t = 100_000)]
        samples: usize,
        /// Training epochs.
        #[arg(long, default_value_t = 200)]
        epochs: usize,
        /// Shapes per step.
        #[arg(long, default_value_t = 8)]
        shapes_per_batch: usize,
        /// Points per shape and step.
        #[arg(long, default_value_t = 4096)]
        points_per_shape: usize,
        /// Seed of data and training.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Output model file (.smm).
        #[arg(long)]
        out: PathBuf,
    },
    /// Restore a fractured mesh with a trained model: writes the restoration part.
    Restore {
        /// Model file (.smm).
        #[arg(long)]
        model: PathBuf,
        /// The fractured mesh, in any units.
        fractured: PathBuf,
        /// Output restoration mesh (STL, OBJ, PLY, OFF or 3MF by extension).
        #[arg(short = 'o', long = "output")]
        output: PathBuf,
        /// Also write the predicted complete shape here.
        #[arg(long)]
        complete: Option<PathBuf>,
        /// Skip test-time training.
        #[arg(long)]
        no_ttt: bool,
        /// Latent-fit iterations.
        #[arg(long)]
        iterations: Option<usize>,
        /// Test-time-training steps.
        #[arg(long)]
        ttt_iterations: Option<usize>,
        /// Marching-cubes nodes per axis of the extraction.
        #[arg(long)]
        resolution: Option<usize>,
        /// Offset of the restoration surface in input units (negative shrinks it to fit).
        #[arg(long, default_value_t = 0.0)]
        clearance: f32,
        /// The input's up axis: x, y or z.
        #[arg(long, default_value = "y", value_parser = parse_up)]
        up: UpAxis,
        /// Seed of the restore.
        #[arg(long, default_value_t = 0)]
        seed: u64,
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

/// Parses an up axis name.
fn parse_up(s: &str) -> Result<UpAxis, String> {
    match s.to_ascii_lowercase().as_str() {
        "x" => Ok(UpAxis::X),
        "y" => Ok(UpAxis::Y),
        "z" => Ok(UpAxis::Z),
        _ => Err(format!("up axis must be x, y or z, got {s:?}")),
    }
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
        Command::Train {
            class,
            preset,
            shapes,
            removed,
            samples,
            epochs,
            shapes_per_batch,
            points_per_shape,
            seed,
            out,
        } => {
            let data = TrainData {
                class,
                shapes,
                removed,
                samples,
                seed,
            };
            let config = TrainConfig {
                epochs,
                shapes_per_batch,
                points_per_shape,
                seed,
                ..TrainConfig::default()
            };
            train(&data, &preset, &config, &out)
        }
        Command::Restore {
            model,
            fractured,
            output,
            complete,
            no_ttt,
            iterations,
            ttt_iterations,
            resolution,
            clearance,
            up,
            seed,
        } => {
            let defaults = RestoreOptions::default();
            let options = RestoreOptions {
                seed,
                up_axis: up,
                clearance,
                infer_iterations: iterations.unwrap_or(defaults.infer_iterations),
                ttt_iterations: if no_ttt {
                    0
                } else {
                    ttt_iterations.unwrap_or(defaults.ttt_iterations)
                },
                grid_resolution: resolution.unwrap_or(defaults.grid_resolution),
                ..defaults
            };
            restore(&model, &fractured, &output, complete.as_deref(), options)
        }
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

/// What to generate for training.
struct TrainData {
    class: ShapeClass,
    shapes: usize,
    removed: (f32, f32),
    samples: usize,
    seed: u64,
}

fn train(data: &TrainData, preset: &str, config: &TrainConfig, out: &Path) -> CliResult {
    let architecture = ShapeDecoderConfig::preset(preset).ok_or_else(|| {
        format!(
            "unknown preset {preset:?}; presets: {}",
            PRESET_NAMES.join(", ")
        )
    })?;
    let fracture = FractureConfig {
        removed: data.removed.0..=data.removed.1,
        ..FractureConfig::default()
    };
    let bar = progress_bar(data.shapes as u64, "data");
    let sets = (0..data.shapes)
        .into_par_iter()
        .map(|i| {
            let shape = shapemend::data::dataset::make_training_shape(
                data.class,
                data.seed + i as u64,
                &fracture,
                data.samples,
            );
            bar.inc(1);
            shape.map(|s| s.samples)
        })
        .collect::<Result<Vec<_>, _>>()?;
    bar.finish();
    let start = Instant::now();
    let bar = progress_bar(config.epochs as u64, "train");
    let mut on_step = |p: &TrainProgress| {
        bar.set_position(p.epoch as u64 - 1);
        bar.set_message(format!("loss {:.4}", p.loss));
    };
    let hooks = TrainHooks {
        progress: Some(&mut on_step),
        cancel: None,
        validate: None,
    };
    let outcome = shapemend::train::train(
        &sets,
        &architecture,
        config,
        &burn::prelude::Device::flex(),
        hooks,
    )?;
    bar.finish();
    let file = ModelFile::new(
        outcome.decoder,
        data.class.name(),
        "fractured-bbox-longest-side-1-y-up",
        outcome.summary,
    );
    file.save(out)?;
    println!(
        "trained {} ({preset}) on {} shapes in {:.0} s; wrote {}",
        data.class.name(),
        sets.len(),
        start.elapsed().as_secs_f64(),
        out.display()
    );
    Ok(())
}

fn restore(
    model_path: &Path,
    fractured_path: &Path,
    output: &Path,
    complete: Option<&Path>,
    options: RestoreOptions,
) -> CliResult {
    let start = Instant::now();
    let model = ModelFile::load(model_path, &burn::prelude::Device::flex())?;
    let fractured = read_mesh(fractured_path)?;
    let mut job = RestoreJob::new(model.decoder(), options);
    job.set_fractured_mesh(&fractured)?;
    let mut bar: Option<(Stage, ProgressBar)> = None;
    let mut on_progress = |p: &Progress| {
        if bar.as_ref().is_none_or(|(stage, _)| *stage != p.stage) {
            if let Some((_, old)) = bar.take() {
                old.finish();
            }
            bar = Some((
                p.stage,
                progress_bar(p.total_steps as u64, &format!("{:?}", p.stage)),
            ));
        }
        if let Some((_, b)) = &bar {
            b.set_position(p.step as u64 + 1);
        }
        true
    };
    job.run(&mut on_progress)?;
    let restoration = job.extract(Part::Restoration, &mut on_progress)?;
    write_mesh(&restoration, output, None)?;
    if let Some(path) = complete {
        let mesh = job.extract(Part::Complete, &mut on_progress)?;
        write_mesh(&mesh, path, None)?;
    }
    if let Some((_, b)) = bar.take() {
        b.finish();
    }
    let t = job.timings();
    println!(
        "sampling {:.1} s, infer {:.1} s, ttt {:.1} s, extract {:.1} s, total {:.1} s; wrote {}",
        t.sampling.as_secs_f64(),
        t.infer.as_secs_f64(),
        t.ttt.as_secs_f64(),
        t.extract.as_secs_f64(),
        start.elapsed().as_secs_f64(),
        output.display()
    );
    Ok(())
}
