//! The `shapemend` command line: generate, fracture, dataset, train, restore, eval, render, bench,
//! join, chamfer. The commands parse, call the library and print; what only the tool needs —
//! evaluation reports ([`eval`]), benchmarks ([`bench`]) and pictures ([`render`]) — lives here,
//! out of the C library.

mod bench;
mod eval;
mod render;

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;

use crate::bench::{DecoderBenchOptions, bench_decoder};
use crate::eval::{
    EvalConfig, EvalDataset, EvalMethod, EvalProgress, EvalStage, MeshObject, evaluate,
    parse_manifest, write_report,
};
use burn::prelude::Device;
use shapemend::data::dataset::{
    TrainingShape, VALIDATION_SEED_OFFSET, make_mesh_training_shapes, make_training_shape,
};
use shapemend::data::fracture::{FractureConfig, fracture_mesh};
use shapemend::data::mesh_files::{
    MeshEntry, list_mesh_files, parse_manifest as parse_mesh_manifest, parse_signed_axis,
    read_upright_unit,
};
use shapemend::data::shapes::{ProceduralShape, ShapeClass};
use shapemend::geometry::Mesh;
use shapemend::geometry::io::{MeshFormat, read_mesh, write_mesh};
use shapemend::geometry::metrics::{DEFAULT_CHAMFER_SAMPLES, chamfer, join_report};
use shapemend::geometry::transform::UpAxis;
use shapemend::model::decoder::{PRESET_NAMES, Part, ShapeDecoder, ShapeDecoderConfig};
use shapemend::model::device::device_by_name;
use shapemend::model::file::{ModelFile, RestoreDefaults};
use shapemend::model::fused::Kernel;
use shapemend::restore::job::{Progress, RestoreJob, RestoreOptions, Stage};
use shapemend::restore::join::{JoinConfig, SkinDepth};
use shapemend::seed::mix_seed;
use shapemend::train::{TrainConfig, TrainHooks, TrainProgress, TrainRecipe, validation_score};

#[derive(Parser)]
#[command(name = "shapemend", version, about = "Restore broken 3D objects", long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// What `shapemend bench` measures.
#[derive(Subcommand)]
enum BenchCommand {
    /// Points per second of the decoder pair for train, ttt, infer and forward steps: the fused
    /// CPU kernel, burn's autodiff path and (when a Python with torch is found) PyTorch, in one run.
    Decoder {
        /// Architecture preset.
        #[arg(long, default_value = "cpu")]
        preset: String,
        /// Points per step.
        #[arg(long, default_value_t = 16_384)]
        points: usize,
        /// Timed steps per round.
        #[arg(long, default_value_t = 5)]
        steps: usize,
        /// Rounds (medians are reported).
        #[arg(long, default_value_t = 3)]
        rounds: usize,
        /// Worker threads.
        #[arg(long, default_value_t = 2)]
        threads: usize,
        /// Octaves of a Fourier encoding of the point in both networks' first layer (`train
        /// --fourier-octaves`; 0, the presets': none). No PyTorch figures with an encoding (the
        /// reference script reads the raw point); `torch_note` says so.
        #[arg(long, default_value_t = 0)]
        fourier_octaves: usize,
        /// Print one JSON object instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Whole restores of a shipped example: time per stage, CD(R) against its ground truth and
    /// peak memory, for the fast settings on the fused kernel (with and without TTT), on burn,
    /// and (with `--reference`) the reference settings.
    Restore {
        /// Model file.
        #[arg(long, default_value = "models/mug.smm")]
        model: PathBuf,
        /// Example directory with fractured.stl and restoration.stl (the ground truth).
        #[arg(long, default_value = "examples/mug")]
        example: PathBuf,
        /// Settings to run, comma-separated: fast, fast-no-ttt, fast-burn, reference (the
        /// reference counts and rates, about 25 minutes on two cores), reference-counts (the
        /// reference counts with the fast TTT rate, as long).
        #[arg(
            long,
            value_delimiter = ',',
            default_value = "fast,fast-no-ttt,fast-burn"
        )]
        variants: Vec<String>,
        /// Print JSON instead of a Markdown table.
        #[arg(long)]
        json: bool,
    },
    /// Everything for the README's performance table: the decoder at the cpu and paper presets,
    /// then the restores of `bench restore --reference`, as Markdown (or JSON).
    All {
        /// Model file of the restores.
        #[arg(long, default_value = "models/mug.smm")]
        model: PathBuf,
        /// Example directory of the restores.
        #[arg(long, default_value = "examples/mug")]
        example: PathBuf,
        /// Points per step of the paper preset (smaller than the cpu preset's 16384 to keep the
        /// burn and torch runs of 3.2M parameters short).
        #[arg(long, default_value_t = 4096)]
        paper_points: usize,
        /// Skip the two reference-count restores (about 50 minutes of the run).
        #[arg(long)]
        no_reference: bool,
        /// Print JSON instead of Markdown.
        #[arg(long)]
        json: bool,
    },
}

#[derive(Subcommand)]
enum Command {
    /// Write procedurally generated shapes of a class as DIR/<class>-NNNN.stl plus DIR/manifest.json.
    Generate {
        /// Shape class: mug, bottle, vase, table, chair or cup.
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
        /// Shape class: mug, bottle, vase, table, chair or cup.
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
    /// Train a model for one class on freshly generated fractured shapes (procedural, or your
    /// own meshes with `--meshes`) and write a .smm file.
    Train {
        /// Class: mug, bottle, vase, table, chair or cup for procedural shapes; with `--meshes` any
        /// name (the model's class name).
        #[arg(long)]
        class: String,
        /// Architecture preset (paper, deepmend, deepmend-cpu, cpu, cpu-192, cpu-256, cpu-wide, tiny,
        /// deepsdf).
        #[arg(long, default_value = TrainRecipe::SHIPPED.preset)]
        preset: String,
        /// Procedural training shapes to generate (default: the shipped recipe's 256, or 0 with
        /// `--meshes`: give a count to mix procedural shapes of the class into a mesh folder's).
        #[arg(long)]
        shapes: Option<usize>,
        /// Train on your own meshes: every mesh file under DIR (any readable format and units),
        /// or the files of `--manifest` relative to DIR. Unreadable files are skipped and counted.
        #[arg(long)]
        meshes: Option<PathBuf>,
        /// With `--meshes`: a CSV manifest of `file,class,up` lines; the lines of `--class` are
        /// used, each standing up along its own axis.
        #[arg(long)]
        manifest: Option<PathBuf>,
        /// With `--meshes` and no manifest: the files' up direction (x, -x, y, -y, z or -z).
        #[arg(long, default_value = "y", value_parser = parse_signed_up)]
        up: glam::Vec3,
        /// Fractures (training shapes) made of each mesh file.
        #[arg(long, default_value_t = 8)]
        fractures_per_mesh: usize,
        /// Range of the removed volume fraction.
        #[arg(long, default_value = "0.05..0.20", value_parser = parse_range)]
        removed: (f32, f32),
        /// F's longest side in the model frame (0 < side <= 1; default 1). A model for large
        /// breaks (e.g. --removed 0.45..0.55) needs less than 1 so that the missing part, which
        /// can reach twice F's size past F's box, fits the model domain [-0.7, 0.7]^3; the file
        /// records it and restores use it.
        #[arg(long, default_value_t = 1.0)]
        frame_side: f32,
        /// Labelled samples per training shape.
        #[arg(long, default_value_t = TrainRecipe::SHIPPED.samples)]
        samples: usize,
        /// Training epochs.
        #[arg(long, default_value_t = TrainRecipe::SHIPPED.epochs)]
        epochs: usize,
        /// Shapes per step.
        #[arg(long, default_value_t = TrainRecipe::SHIPPED.shapes_per_batch)]
        shapes_per_batch: usize,
        /// Points per shape and step.
        #[arg(long, default_value_t = TrainRecipe::SHIPPED.points_per_shape)]
        points_per_shape: usize,
        /// Seed of data and training.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Both learning rates halve every this many epochs (0: never).
        #[arg(long, default_value_t = TrainRecipe::SHIPPED.lr_halving_epochs)]
        lr_halving: usize,
        /// Validation shapes (never trained on) whose Chamfer distance after a latent fit picks
        /// the epoch that is kept; 0 keeps the last epoch. With `--meshes`, this many mesh files
        /// (at most a quarter) are held out of training for it.
        #[arg(long, default_value_t = TrainRecipe::SHIPPED.validation_shapes)]
        validation_shapes: usize,
        /// Validate every this many epochs (and after the last).
        #[arg(long, default_value_t = TrainRecipe::SHIPPED.validate_every)]
        validate_every: usize,
        /// Write a resumable checkpoint here every `--checkpoint-every` epochs.
        #[arg(long)]
        checkpoint: Option<PathBuf>,
        /// Epochs between checkpoints.
        #[arg(long, default_value_t = 10)]
        checkpoint_every: usize,
        /// Continue the run saved in `--checkpoint` (same data flags; `--epochs` may be raised).
        #[arg(long)]
        resume: bool,
        /// Keep the last epoch's networks instead of the best-validated ones (validations are
        /// still run and printed). With `--resume` at the checkpoint's epoch, writes its last
        /// networks without training further.
        #[arg(long)]
        keep_last: bool,
        /// Train only the complete-shape network (the DeepSDF-style baseline of `eval`).
        #[arg(long)]
        no_break: bool,
        /// Octaves of the Fourier encoding of the point that the complete network's first layer
        /// reads (sin and cos of 2^k·π·x for k below N; 0: the raw point only). Default: the
        /// preset's.
        #[arg(long)]
        fourier_octaves: Option<usize>,
        /// The same for the break network. Default: the preset's.
        #[arg(long)]
        break_fourier_octaves: Option<usize>,
        /// Open the Fourier encodings coarse to fine over this many epochs (octave by octave,
        /// from the coarsest; 0: all octaves from the start).
        #[arg(long, default_value_t = 0)]
        fourier_warmup: usize,
        /// Adam learning rate of the networks at epoch 1 (reference 5e-4).
        #[arg(long, default_value_t = TrainRecipe::SHIPPED.network_lr)]
        network_lr: f64,
        /// Adam learning rate of the training codes at epoch 1 (reference 1e-3).
        #[arg(long, default_value_t = TrainRecipe::SHIPPED.code_lr)]
        code_lr: f64,
        /// Worker threads (0: all cores).
        #[arg(long, default_value_t = 0)]
        threads: usize,
        /// Compute device: cpu, or gpu / gpu:N in a build with the `wgpu` feature.
        #[arg(long, default_value = "cpu", value_parser = device_by_name)]
        device: Device,
        /// Implementation of the training steps: auto (the fused CPU kernel for a decoder pair
        /// on the CPU), burn or fused. `--resume` needs the kernel that wrote the checkpoint.
        #[arg(long, default_value = "auto")]
        kernel: Kernel,
        /// Record this depth of the join's skin cut in the model file as its recommendation to
        /// restores (see `restore --join-skin-depth`); default: none.
        #[arg(long)]
        join_skin_depth: Option<f32>,
        /// Record this number of latent-fit starts in the model file as its recommendation to
        /// restores (see `restore --starts`); 0 or absent: none (one start).
        #[arg(long)]
        infer_starts: Option<usize>,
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
        /// Learning rate of the latent fit (divided by 10 from its middle iteration on).
        #[arg(long)]
        infer_learning_rate: Option<f64>,
        /// Latent-fit starts: each runs a third of the iterations and the one with the lowest
        /// fit loss runs on (default: the model file's recommendation, one without one or with
        /// --reference).
        #[arg(long)]
        starts: Option<usize>,
        /// Test-time-training steps.
        #[arg(long)]
        ttt_iterations: Option<usize>,
        /// Marching-cubes nodes per axis of the extraction.
        #[arg(long)]
        resolution: Option<usize>,
        /// Offset of the restoration surface in input units (negative shrinks it to fit).
        #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
        clearance: f32,
        /// The input's up axis: x, y or z.
        #[arg(long, default_value = "y", value_parser = parse_up)]
        up: UpAxis,
        /// Seed of the restore.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Peak learning rate of test-time training.
        #[arg(long)]
        ttt_learning_rate: Option<f64>,
        /// Start from the reference settings (1600 fit iterations, 3000 TTT steps, 257³ grid,
        /// 500k samples: hours on a CPU) instead of the interactive ones.
        #[arg(long)]
        reference: bool,
        /// Worker threads (0: all cores).
        #[arg(long, default_value_t = 0)]
        threads: usize,
        /// Implementation of the network work: auto (the fused CPU kernel where it applies),
        /// burn or fused.
        #[arg(long, default_value = "auto")]
        kernel: Kernel,
        /// Compute device: cpu, or gpu / gpu:N in a build with the `wgpu` feature.
        #[arg(long, default_value = "cpu", value_parser = device_by_name)]
        device: Device,
        /// Take the networks' restoration o_C·(1 − o_B) as it is instead of joining it to the
        /// fractured mesh (completion minus F, no slivers over F's skin).
        #[arg(long)]
        no_join: bool,
        /// Keep every piece of the restoration, not only the largest.
        #[arg(long)]
        keep_pieces: bool,
        /// Confine the joined part to the break network's restoration region dilated by this
        /// shift of the break logit (e.g. 2.2: where o_B < 0.9); default: no confinement.
        #[arg(long)]
        join_margin: Option<f32>,
        /// Thickness (model units, longest side 1) of the completion's overshoot over F's
        /// skin that the join cuts away.
        #[arg(long, default_value_t = shapemend::restore::join::DEFAULT_SLIVER)]
        join_sliver: f32,
        /// Also cut the completion's overshoot up to this depth (model units) along the
        /// outward normal of F's skin (see docs/METHOD.md §8); 0: the sliver only; default: the
        /// depth the model file recommends for its class (`shapemend model FILE` shows it).
        #[arg(long)]
        join_skin_depth: Option<f32>,
        /// Run every test-time training step instead of stopping when the loss on held-back
        /// samples stops falling.
        #[arg(long)]
        no_ttt_stop: bool,
        /// Label test-time training's pseudo-restoration as the fitted completion minus F
        /// (the reference's R̂) instead of the fitted joined restoration.
        #[arg(long)]
        ttt_completion_labels: bool,
        /// A model trained for large breaks in a larger frame (models/bottle-large.smm,
        /// models/cup-large.smm): when the restore with --model predicts a shape that reaches
        /// the edge of its frame, restore again with this one and write its parts instead.
        #[arg(long)]
        large_break_model: Option<PathBuf>,
    },
    /// Evaluate restoration methods on procedural test shapes (never trained on): Markdown
    /// tables, a CSV row per object and method, and cumulative error curves (PNG).
    Eval {
        /// Classes, comma-separated.
        #[arg(long, value_delimiter = ',', default_value = "mug,vase,bottle,table")]
        classes: Vec<ShapeClass>,
        /// Data sets, comma-separated: 1 (5–20 % removed), 2 (45–55 %).
        #[arg(long, value_delimiter = ',', default_value = "1,2")]
        datasets: Vec<u32>,
        /// Test objects per class and data set.
        #[arg(long, default_value_t = 10)]
        objects: usize,
        /// Our model per class; `{class}` is replaced by the class name.
        #[arg(long, default_value = "models/{class}.smm")]
        model: String,
        /// The DeepSDF-style baseline model per class (trained with `train --no-break`).
        #[arg(long)]
        baseline: Option<String>,
        /// The DeepMend model per class (trained with `train --preset deepmend-cpu`, or the
        /// GPU-size `deepmend`), restored without test-time training.
        #[arg(long)]
        deepmend: Option<String>,
        /// Latent-fit iterations (default: the interactive setting).
        #[arg(long)]
        iterations: Option<usize>,
        /// Learning rate of the latent fit (default: the interactive setting).
        #[arg(long)]
        infer_learning_rate: Option<f64>,
        /// Latent-fit starts (default: each model file's recommendation).
        #[arg(long)]
        starts: Option<usize>,
        /// Test-time-training steps (default: the interactive setting).
        #[arg(long)]
        ttt_iterations: Option<usize>,
        /// Weight α of test-time training's pseudo-label term (default: the interactive setting).
        #[arg(long)]
        ttt_alpha: Option<f32>,
        /// Peak test-time-training rate (default: the interactive setting).
        #[arg(long)]
        ttt_learning_rate: Option<f64>,
        /// Label test-time training's pseudo-restoration as the fitted completion minus F
        /// instead of the fitted joined restoration (see `restore --ttt-completion-labels`).
        #[arg(long)]
        ttt_completion_labels: bool,
        /// Marching-cubes nodes per axis.
        #[arg(long)]
        resolution: Option<usize>,
        /// Base seed of the test shapes (below 2^32).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Test on mesh files instead of procedural shapes: a CSV manifest of `file,class,up`
        /// lines (up: x, -x, y, -y, z or -z), files relative to `--mesh-root`.
        #[arg(long)]
        manifest: Option<PathBuf>,
        /// Directory the manifest's files are relative to (default: the manifest's own);
        /// without `--manifest`, every mesh file under it is a test object of the one class of
        /// `--classes`, standing up along `--up`.
        #[arg(long, alias = "meshes")]
        mesh_root: Option<PathBuf>,
        /// With `--meshes` and no manifest: the files' up direction (x, -x, y, -y, z or -z).
        #[arg(long, default_value = "y", value_parser = parse_signed_up)]
        up: glam::Vec3,
        /// Score the networks' restoration o_C·(1 − o_B) instead of the joined one.
        #[arg(long)]
        no_join: bool,
        /// Confine the joined restoration by the break network (see `restore --join-margin`).
        #[arg(long)]
        join_margin: Option<f32>,
        /// Cut the completion's overshoot over F's skin up to this depth (see `restore
        /// --join-skin-depth`; 0: no cut; default: each model file's recommendation).
        #[arg(long)]
        join_skin_depth: Option<f32>,
        /// Also score ours w/o and w/ TTT with the join's skin cut at each of these depths
        /// (comma-separated), on the same fits and test-time trained networks (methods "ours …,
        /// skin D").
        #[arg(long, value_delimiter = ',')]
        compare_join_skin_depth: Vec<f32>,
        /// A large-break model per class for ours (`{class}` is replaced by the class name;
        /// classes without the file have none): an object whose restoration reaches the edge of
        /// the model's frame is restored again with it, as `restore --large-break-model` does.
        #[arg(long)]
        large_break_model: Option<String>,
        /// Also write every object's meshes (F, the truth, each method's C and R) and pictures
        /// (each method's R on F, and the true R) under this directory, one folder per object.
        #[arg(long)]
        save_meshes: Option<PathBuf>,
        /// Output directory (eval.md, eval.csv, eval-curves.png).
        #[arg(long)]
        out: PathBuf,
    },
    /// Render a fractured part (grey) and its restoration (coloured) from four views to a PNG.
    Render {
        /// The fractured mesh.
        fractured: PathBuf,
        /// The restoration mesh.
        restoration: PathBuf,
        /// Output PNG.
        #[arg(short = 'o', long = "output")]
        output: PathBuf,
        /// The meshes' up axis: x, y or z.
        #[arg(long, default_value = "y", value_parser = parse_up)]
        up: UpAxis,
        /// Image width and height in pixels.
        #[arg(long, default_value_t = 800)]
        size: u32,
    },
    /// Benchmarks (`shapemend bench decoder --preset cpu --json`).
    Bench {
        #[command(subcommand)]
        what: BenchCommand,
    },
    /// How a restoration joins its fractured part, as one JSON object: overlap with F,
    /// distance of the true break interface, artefacts near F's outer surface, pieces.
    Join {
        /// The predicted restoration.
        restoration: PathBuf,
        /// The fractured part it was predicted for.
        fractured: PathBuf,
        /// The true restoration (defines the break interface).
        truth: PathBuf,
        /// Sample points per estimate.
        #[arg(long, default_value_t = 10_000)]
        samples: usize,
        /// Sampling seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// Show a model file's header as JSON (architecture, class, training, recommended restore
    /// settings), or write a copy that recommends other restore settings.
    Model {
        /// Model file (.smm).
        file: PathBuf,
        /// Recommend this depth of the join's skin cut to restores (0: none).
        #[arg(long, requires = "out", allow_negative_numbers = true)]
        join_skin_depth: Option<f32>,
        /// Recommend this number of latent-fit starts to restores (0: none, one start).
        #[arg(long, requires = "out")]
        infer_starts: Option<usize>,
        /// Write the changed model here (may be FILE itself).
        #[arg(long)]
        out: Option<PathBuf>,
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

/// The skin cut a `--join-skin-depth` flag asks for: absent leaves it to the model, 0 is none.
fn skin_depth_choice(flag: Option<f32>) -> SkinDepth {
    flag.map_or(SkinDepth::Model, SkinDepth::from_depth)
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

/// Parses a signed up direction: x, -x, y, -y, z or -z.
fn parse_signed_up(s: &str) -> Result<glam::Vec3, String> {
    parse_signed_axis(s).ok_or_else(|| format!("up must be x, -x, y, -y, z or -z, got {s:?}"))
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

/// A line above the bar, or on stderr when the bar is hidden (no terminal), so logs keep it.
fn say(bar: &ProgressBar, line: String) {
    if bar.is_hidden() {
        eprintln!("{line}");
    } else {
        bar.println(line);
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

/// Writes `json` and a newline to stdout; a reader that closed the pipe early (`| head`) is not
/// an error.
fn print_json(json: &str) -> CliResult {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    match writeln!(out, "{json}").and_then(|()| out.flush()) {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(e.into()),
        _ => Ok(()),
    }
}

/// The fit starts that `train|model --infer-starts N` record: 0 is none (one start).
fn recommended_starts(starts: usize) -> Option<usize> {
    (starts > 0).then_some(starts)
}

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
            meshes,
            manifest,
            up,
            fractures_per_mesh,
            removed,
            frame_side,
            samples,
            epochs,
            shapes_per_batch,
            points_per_shape,
            seed,
            lr_halving,
            validation_shapes,
            validate_every,
            checkpoint,
            checkpoint_every,
            resume,
            keep_last,
            no_break,
            fourier_octaves,
            break_fourier_octaves,
            fourier_warmup,
            network_lr,
            code_lr,
            threads,
            device,
            kernel,
            join_skin_depth,
            infer_starts,
            out,
        } => {
            let recommended = RestoreDefaults {
                join_skin_depth: join_skin_depth.and_then(|d| SkinDepth::from_depth(d).depth()),
                infer_starts: infer_starts.and_then(recommended_starts),
            };
            recommended.check()?;
            let procedural = ShapeClass::from_name(&class).ok();
            let shapes = shapes.unwrap_or(if meshes.is_some() {
                0
            } else {
                TrainRecipe::SHIPPED.shapes
            });
            if procedural.is_none() && (meshes.is_none() || shapes > 0) {
                return Err(format!(
                    "{class:?} is not a procedural class ({}): train on your own meshes with \
                     --meshes DIR (and --shapes 0)",
                    ShapeClass::ALL.map(ShapeClass::name).join(", ")
                )
                .into());
            }
            let meshes = match meshes {
                Some(root) => Some(mesh_entries(&root, manifest.as_deref(), &class, up)?),
                None if manifest.is_some() => return Err("--manifest needs --meshes DIR".into()),
                None => None,
            };
            let data = TrainData {
                class,
                procedural,
                shapes,
                meshes,
                fractures_per_mesh,
                validation_shapes,
                removed,
                frame_side,
                samples,
                seed,
            };
            let config = TrainConfig {
                epochs,
                shapes_per_batch,
                points_per_shape,
                seed,
                threads,
                network_lr,
                code_lr,
                lr_halving_epochs: lr_halving,
                validate_every: if validation_shapes > 0 {
                    validate_every
                } else {
                    0
                },
                checkpoint_every: if checkpoint.is_some() {
                    checkpoint_every
                } else {
                    0
                },
                checkpoint_path: checkpoint,
                kernel,
                keep_last,
                fourier_warmup_epochs: fourier_warmup,
            };
            if resume && config.checkpoint_path.is_none() {
                return Err("--resume needs --checkpoint".into());
            }
            train(
                &data,
                &preset,
                Architecture {
                    no_break,
                    fourier_octaves,
                    break_fourier_octaves,
                },
                &config,
                resume,
                &device,
                recommended,
                &out,
            )
        }
        Command::Restore {
            model,
            fractured,
            output,
            complete,
            no_ttt,
            iterations,
            infer_learning_rate,
            starts,
            ttt_iterations,
            resolution,
            clearance,
            up,
            seed,
            reference,
            threads,
            ttt_learning_rate,
            kernel,
            device,
            no_join,
            keep_pieces,
            join_margin,
            join_sliver,
            join_skin_depth,
            no_ttt_stop,
            ttt_completion_labels,
            large_break_model,
        } => {
            let defaults = if reference {
                RestoreOptions::reference()
            } else {
                RestoreOptions::default()
            };
            let options = RestoreOptions {
                seed,
                threads,
                up_axis: up,
                clearance,
                infer_iterations: iterations.unwrap_or(defaults.infer_iterations),
                infer_learning_rate: infer_learning_rate.unwrap_or(defaults.infer_learning_rate),
                infer_starts: starts.unwrap_or(defaults.infer_starts),
                ttt_iterations: if no_ttt {
                    0
                } else {
                    ttt_iterations.unwrap_or(defaults.ttt_iterations)
                },
                grid_resolution: resolution.unwrap_or(defaults.grid_resolution),
                ttt_learning_rate: ttt_learning_rate.unwrap_or(defaults.ttt_learning_rate),
                kernel,
                join_fracture: !no_join,
                keep_all_pieces: keep_pieces,
                join: JoinConfig {
                    sliver: join_sliver,
                    break_margin: join_margin.filter(|m| m.is_finite()),
                    skin_depth: skin_depth_choice(join_skin_depth),
                    ..JoinConfig::default()
                },
                ttt_early_stop: !no_ttt_stop,
                ttt_joined_labels: !ttt_completion_labels,
                ..defaults
            };
            restore(
                &model,
                large_break_model.as_deref(),
                &fractured,
                &output,
                complete.as_deref(),
                options,
                &device,
            )
        }
        Command::Eval {
            classes,
            datasets,
            objects,
            model,
            baseline,
            deepmend,
            iterations,
            infer_learning_rate,
            starts,
            ttt_iterations,
            ttt_alpha,
            ttt_learning_rate,
            ttt_completion_labels,
            resolution,
            seed,
            manifest,
            mesh_root,
            up,
            no_join,
            join_margin,
            join_skin_depth,
            compare_join_skin_depth,
            large_break_model,
            save_meshes,
            out,
        } => {
            let meshes = match (manifest, mesh_root) {
                (Some(path), root) => {
                    let text = std::fs::read_to_string(&path)
                        .map_err(|e| format!("{}: {e}", path.display()))?;
                    let objects =
                        parse_manifest(&text).map_err(|e| format!("{}: {e}", path.display()))?;
                    let root = root.unwrap_or_else(|| {
                        path.parent().map(Path::to_path_buf).unwrap_or_default()
                    });
                    Some((root, objects))
                }
                (None, Some(root)) => {
                    let [class] = classes[..] else {
                        return Err(
                            "--meshes DIR without a manifest needs one class in --classes".into(),
                        );
                    };
                    let objects = list_mesh_files(&root, class.name(), up)?
                        .into_iter()
                        .map(MeshObject::try_from)
                        .collect::<Result<Vec<_>, _>>()?;
                    Some((root, objects))
                }
                (None, None) => None,
            };
            let defaults = RestoreOptions::default();
            let options = RestoreOptions {
                infer_iterations: iterations.unwrap_or(defaults.infer_iterations),
                infer_learning_rate: infer_learning_rate.unwrap_or(defaults.infer_learning_rate),
                infer_starts: starts.unwrap_or(defaults.infer_starts),
                ttt_iterations: ttt_iterations.unwrap_or(defaults.ttt_iterations),
                ttt_alpha: ttt_alpha.unwrap_or(defaults.ttt_alpha),
                ttt_learning_rate: ttt_learning_rate.unwrap_or(defaults.ttt_learning_rate),
                ttt_joined_labels: !ttt_completion_labels,
                grid_resolution: resolution.unwrap_or(defaults.grid_resolution),
                join_fracture: !no_join,
                join: JoinConfig {
                    break_margin: join_margin.filter(|m| m.is_finite()),
                    skin_depth: skin_depth_choice(join_skin_depth),
                    ..defaults.join
                },
                ..defaults
            };
            let datasets = datasets
                .iter()
                .map(|&n| {
                    EvalDataset::from_number(n)
                        .ok_or_else(|| format!("unknown data set {n}: use 1 or 2"))
                })
                .collect::<Result<Vec<_>, _>>()?;
            let config = EvalConfig {
                classes,
                datasets,
                objects_per_class: objects,
                base_seed: seed,
                meshes,
                save_meshes,
                ..EvalConfig::default()
            };
            let mut methods = EvalMethod::standard(
                baseline.as_deref(),
                deepmend.as_deref(),
                Some(&model),
                &options,
            );
            options.validate()?;
            for depth in compare_join_skin_depth {
                let variant = RestoreOptions {
                    join: JoinConfig {
                        skin_depth: skin_depth_choice(Some(depth)),
                        ..options.join
                    },
                    ..options.clone()
                };
                variant.validate()?;
                methods.extend(EvalMethod::ours_variant(
                    &format!("skin {depth}"),
                    Some(&model),
                    &variant,
                ));
            }
            if let Some(pattern) = &large_break_model {
                methods = methods
                    .into_iter()
                    .map(|method| {
                        let ours = [EvalMethod::OURS_WITHOUT_TTT, EvalMethod::OURS_WITH_TTT]
                            .iter()
                            .any(|label| method.label.starts_with(label));
                        if ours {
                            method.with_large_break_model(pattern)
                        } else {
                            method
                        }
                    })
                    .collect();
            }
            eval(&config, &mut methods, &out)
        }
        Command::Render {
            fractured,
            restoration,
            output,
            up,
            size,
        } => {
            let fractured = read_mesh(&fractured)?;
            let restoration = read_mesh(&restoration)?;
            crate::render::render_restoration_png(
                &fractured,
                &restoration,
                up,
                size,
                size,
                &output,
            )?;
            println!("wrote {}", output.display());
            Ok(())
        }
        Command::Bench {
            what:
                BenchCommand::Decoder {
                    preset,
                    points,
                    steps,
                    rounds,
                    threads,
                    fourier_octaves,
                    json,
                },
        } => {
            let architecture = preset_by_name(&preset)?.with_fourier_octaves(fourier_octaves);
            architecture.validate()?;
            let options = DecoderBenchOptions {
                points,
                steps,
                rounds,
                threads,
                ..DecoderBenchOptions::default()
            };
            let bench = bench_decoder(&architecture, &options)?;
            print_json(&if json {
                serde_json::to_string(&bench)?
            } else {
                serde_json::to_string_pretty(&bench)?
            })
        }
        Command::Bench {
            what:
                BenchCommand::Restore {
                    model,
                    example,
                    variants,
                    json,
                },
        } => {
            let runs = bench_restores(&model, &example, &variants)?;
            if json {
                print_json(&serde_json::to_string(&runs)?)?;
            } else {
                println!("{}", bench::restore::markdown_table(&runs));
            }
            Ok(())
        }
        Command::Bench {
            what:
                BenchCommand::All {
                    model,
                    example,
                    paper_points,
                    no_reference,
                    json,
                },
        } => {
            let machine = bench::machine_description();
            let mut variants = vec!["fast", "fast-no-ttt", "fast-burn"];
            if !no_reference {
                variants.extend(["reference", "reference-counts"]);
            }
            let variants: Vec<String> = variants.into_iter().map(String::from).collect();
            // Restores first: their peak-RSS figures then do not include the paper preset's
            // benchmark buffers.
            let restores = bench_restores(&model, &example, &variants)?;
            let mut decoders = Vec::new();
            for (preset, points) in [("cpu", 16_384), ("paper", paper_points)] {
                eprintln!("decoder bench: {preset} preset, {points} points");
                let options = DecoderBenchOptions {
                    points,
                    ..DecoderBenchOptions::default()
                };
                decoders.push((preset, bench_decoder(&preset_by_name(preset)?, &options)?));
            }
            if json {
                let decoder: serde_json::Map<String, serde_json::Value> = decoders
                    .iter()
                    .map(|(preset, b)| Ok(((*preset).to_string(), serde_json::to_value(b)?)))
                    .collect::<Result<_, serde_json::Error>>()?;
                println!(
                    "{}",
                    serde_json::json!({"machine": machine, "decoder": decoder, "restore": restores})
                );
            } else {
                println!("Machine: {machine}; 2 threads per path.");
                if let Some((_, b)) = decoders.first()
                    && let (Some(peak), Some(isa)) = (b.peak_gflops, &b.peak_isa)
                {
                    println!(
                        "fp32 FMA peak on those threads: {peak:.1} GFLOP/s ({isa}); the modes \
                         count 6 (train, ttt), 4 (infer) and 2 (forward) flops per multiply-add \
                         of the forward pass."
                    );
                }
                println!();
                print!("{}", bench::decoder::MARKDOWN_HEADER);
                for (preset, b) in &decoders {
                    print!("{}", bench::decoder::markdown_rows(b, preset));
                }
                println!();
                print!("{}", bench::restore::markdown_table(&restores));
            }
            Ok(())
        }
        Command::Join {
            restoration,
            fractured,
            truth,
            samples,
            seed,
        } => {
            let report = join_report(
                &read_mesh(&restoration)?,
                &read_mesh(&fractured)?,
                &read_mesh(&truth)?,
                samples,
                seed,
            )?;
            print_json(&serde_json::to_string(&report)?)
        }
        Command::Model {
            file,
            join_skin_depth,
            infer_starts,
            out,
        } => {
            let model = ModelFile::load(&file, &burn::prelude::Device::flex())?;
            let Some(out) = out else {
                return print_json(&serde_json::to_string_pretty(model.header())?);
            };
            let mut recommended = model.header().restore_defaults;
            if let Some(depth) = join_skin_depth {
                recommended.join_skin_depth = SkinDepth::from_depth(depth).depth();
            }
            if let Some(starts) = infer_starts {
                recommended.infer_starts = recommended_starts(starts);
            }
            model.with_restore_defaults(recommended)?.save(&out)?;
            println!("wrote {}", out.display());
            Ok(())
        }
        Command::Chamfer {
            a,
            b,
            samples,
            seed,
        } => {
            let report = chamfer(&read_mesh(&a)?, &read_mesh(&b)?, samples, seed)?;
            print_json(&serde_json::to_string(&report)?)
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

/// The architecture preset `name`, or an error listing the known ones.
fn preset_by_name(name: &str) -> Result<ShapeDecoderConfig, String> {
    ShapeDecoderConfig::preset(name).ok_or_else(|| {
        format!(
            "unknown preset {name:?}; presets: {}",
            PRESET_NAMES.join(", ")
        )
    })
}

/// How `train` departs from its preset's architecture.
struct Architecture {
    /// Train f alone (the DeepSDF-style baseline).
    no_break: bool,
    /// Octaves of f's Fourier encoding, replacing the preset's.
    fourier_octaves: Option<usize>,
    /// Octaves of g's Fourier encoding, replacing the preset's.
    break_fourier_octaves: Option<usize>,
}

/// What to generate for training.
struct TrainData {
    /// The model's class name.
    class: String,
    /// The procedural class of `class`, if it is one.
    procedural: Option<ShapeClass>,
    /// Procedural shapes.
    shapes: usize,
    /// A user's mesh files.
    meshes: Option<MeshSource>,
    fractures_per_mesh: usize,
    validation_shapes: usize,
    removed: (f32, f32),
    /// F's longest side in the model frame.
    frame_side: f32,
    samples: usize,
    seed: u64,
}

impl TrainData {
    fn fracture_config(&self) -> FractureConfig {
        FractureConfig {
            removed: self.removed.0..=self.removed.1,
            frame_side: self.frame_side,
            ..FractureConfig::default()
        }
    }
}

/// Mesh files to train on: their root directory and the entries under it.
struct MeshSource {
    root: PathBuf,
    entries: Vec<MeshEntry>,
}

/// The mesh files of `class` under `root`: a manifest's lines of that class, or every mesh file.
fn mesh_entries(
    root: &Path,
    manifest: Option<&Path>,
    class: &str,
    up: glam::Vec3,
) -> Result<MeshSource, Box<dyn std::error::Error>> {
    let entries = match manifest {
        Some(path) => {
            let text =
                std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
            parse_mesh_manifest(&text)
                .map_err(|e| format!("{}: {e}", path.display()))?
                .into_iter()
                .filter(|entry| entry.class.eq_ignore_ascii_case(class))
                .collect()
        }
        None => list_mesh_files(root, class, up)?,
    };
    if entries.is_empty() {
        return Err(format!("no mesh files of class {class:?} under {}", root.display()).into());
    }
    Ok(MeshSource {
        root: root.to_path_buf(),
        entries,
    })
}

/// The mesh files of `source`, read, stood up and normalised; a file that cannot be read is
/// skipped with a message, and the count of both is printed.
fn read_mesh_source(source: &MeshSource) -> NamedMeshes {
    let results: Vec<_> = source
        .entries
        .par_iter()
        .map(|entry| {
            (
                entry.path.display().to_string(),
                read_upright_unit(&source.root, entry),
            )
        })
        .collect();
    let mut meshes = Vec::new();
    let mut skipped = 0;
    for (name, result) in results {
        match result {
            Ok(mesh) => meshes.push((name, mesh)),
            Err(error) => {
                eprintln!("skipped {error}");
                skipped += 1;
            }
        }
    }
    eprintln!(
        "mesh files: {} read, {skipped} skipped, under {}",
        meshes.len(),
        source.root.display()
    );
    meshes
}

/// Mesh files by name, stood up and normalised.
type NamedMeshes = Vec<(String, Mesh)>;

/// Splits `meshes` into training and held-out validation files: `wanted` files (at most a
/// quarter), spread evenly over the sorted list.
fn hold_out(meshes: NamedMeshes, wanted: usize) -> (NamedMeshes, NamedMeshes) {
    let held = wanted.min(meshes.len() / 4);
    let chosen: Vec<usize> = (0..held)
        .map(|j| ((2 * j + 1) * meshes.len()) / (2 * held))
        .collect();
    let (mut train, mut validation) = (Vec::new(), Vec::new());
    for (i, mesh) in meshes.into_iter().enumerate() {
        if chosen.contains(&i) {
            validation.push(mesh);
        } else {
            train.push(mesh);
        }
    }
    (train, validation)
}

/// Seed streams of the fractures of mesh files: training and validation never share one.
const MESH_TRAIN_STREAM: u64 = 0x7a11_0001;
const MESH_VALIDATION_STREAM: u64 = 0x7a11_0002;

/// `per_mesh` fractures of each mesh, the meshes in parallel; a mesh or fracture that fails is
/// skipped with a message (and counted).
fn fracture_mesh_files(
    data: &TrainData,
    meshes: &[(String, Mesh)],
    per_mesh: usize,
    stream: u64,
    what: &str,
) -> Vec<TrainingShape> {
    let config = data.fracture_config();
    let bar = progress_bar(meshes.len() as u64, what);
    let results: Vec<Vec<Result<TrainingShape, String>>> = meshes
        .par_iter()
        .map(|(name, mesh)| {
            let name_key = name.bytes().fold(0u64, |h, b| mix_seed(h, u64::from(b)));
            let seeds: Vec<u64> = (0..per_mesh as u64)
                .map(|k| mix_seed(mix_seed(name_key, stream ^ data.seed), k))
                .collect();
            let shapes = match make_mesh_training_shapes(mesh, name, &seeds, &config, data.samples)
            {
                Ok(shapes) => shapes
                    .into_iter()
                    .enumerate()
                    .map(|(k, shape)| shape.map_err(|e| format!("{name} (fracture {k}): {e}")))
                    .collect(),
                Err(e) => vec![Err(format!("{name}: {e}")); per_mesh],
            };
            bar.inc(1);
            shapes
        })
        .collect();
    bar.finish();
    let wanted = meshes.len() * per_mesh;
    let mut shapes = Vec::new();
    for result in results.into_iter().flatten() {
        match result {
            Ok(shape) => shapes.push(shape),
            Err(error) => say(&bar, format!("skipped {error}")),
        }
    }
    if shapes.len() < wanted {
        say(
            &bar,
            format!(
                "{what}: {} of {wanted} fractures failed",
                wanted - shapes.len()
            ),
        );
    }
    shapes
}

/// Generates and fractures `count` shapes of `class` with seeds `first_seed + i`, in parallel.
fn make_shapes(
    data: &TrainData,
    class: ShapeClass,
    first_seed: u64,
    count: usize,
    what: &str,
) -> Result<Vec<TrainingShape>, Box<dyn std::error::Error>> {
    let fracture = data.fracture_config();
    let bar = progress_bar(count as u64, what);
    let shapes = (0..count)
        .into_par_iter()
        .map(|i| {
            let shape = make_training_shape(class, first_seed + i as u64, &fracture, data.samples);
            bar.inc(1);
            shape
        })
        .collect::<Result<Vec<_>, _>>()?;
    bar.finish();
    Ok(shapes)
}

#[allow(clippy::too_many_arguments)]
fn train(
    data: &TrainData,
    preset: &str,
    Architecture {
        no_break,
        fourier_octaves,
        break_fourier_octaves,
    }: Architecture,
    config: &TrainConfig,
    resume: bool,
    device: &Device,
    recommended: RestoreDefaults,
    out: &Path,
) -> CliResult {
    let mut architecture = preset_by_name(preset)?;
    if no_break {
        architecture = architecture.without_break();
    }
    if let Some(octaves) = fourier_octaves {
        architecture.complete.fourier_octaves = octaves;
    }
    if let (Some(octaves), Some(break_)) = (break_fourier_octaves, &mut architecture.break_) {
        break_.fourier_octaves = octaves;
    }
    architecture.validate()?;
    let mut shapes = match data.procedural {
        Some(class) if data.shapes > 0 => make_shapes(data, class, data.seed, data.shapes, "data")?,
        _ => Vec::new(),
    };
    let mut validation = Vec::new();
    if let Some(source) = &data.meshes {
        let meshes = read_mesh_source(source);
        let (train_meshes, held_out) = hold_out(meshes, data.validation_shapes);
        shapes.extend(fracture_mesh_files(
            data,
            &train_meshes,
            data.fractures_per_mesh,
            MESH_TRAIN_STREAM,
            "mesh data",
        ));
        validation = fracture_mesh_files(data, &held_out, 1, MESH_VALIDATION_STREAM, "validation");
        eprintln!(
            "training on {} shapes ({} procedural, {} fractures of {} mesh files); {} mesh files held out for validation",
            shapes.len(),
            data.shapes,
            shapes.len() - data.shapes,
            train_meshes.len(),
            held_out.len()
        );
    }
    if shapes.is_empty() {
        return Err("no training shapes: every mesh file or fracture failed".into());
    }
    if let (Some(class), true) = (data.procedural, validation.is_empty()) {
        validation = make_shapes(
            data,
            class,
            VALIDATION_SEED_OFFSET + data.seed,
            data.validation_shapes,
            "validation",
        )?;
    }
    let sets: Vec<_> = shapes.into_iter().map(|shape| shape.samples).collect();
    let start = Instant::now();
    let bar = progress_bar(config.epochs as u64, "train");
    let mut on_step = |p: &TrainProgress| {
        bar.set_position(p.epoch as u64 - 1);
        bar.set_message(format!("loss {:.4}", p.loss));
        if p.step == p.steps_per_epoch && (p.epoch.is_multiple_of(10) || p.epoch == p.epochs) {
            say(
                &bar,
                format!(
                    "epoch {}: loss {:.4} ({:.0} s)",
                    p.epoch,
                    p.loss,
                    start.elapsed().as_secs_f64()
                ),
            );
        }
    };
    let score_name = if no_break { "CD(C)" } else { "CD(C)+CD(R)" };
    let mut best: Option<(usize, f64)> = None;
    let mut validate = |model: &ShapeDecoder, epoch: usize| {
        let (complete, restoration) =
            validation_score(model, &validation, data.seed, data.frame_side);
        let score = complete + restoration;
        if best.is_none_or(|(_, b)| score < b) {
            best = Some((epoch, score));
        }
        say(
            &bar,
            format!(
                "epoch {epoch}: validation {score_name} {:.2} ×1e-4 (C {:.2}, R {:.2}; {:.0} s)",
                score * 1e4,
                complete * 1e4,
                restoration * 1e4,
                start.elapsed().as_secs_f64()
            ),
        );
        score
    };
    let hooks = TrainHooks {
        progress: Some(&mut on_step),
        cancel: None,
        validate: (!validation.is_empty()).then_some(&mut validate as _),
    };
    let outcome = match (&config.checkpoint_path, resume) {
        (Some(path), true) => shapemend::train::resume(path, &sets, config, device, hooks)?,
        _ => shapemend::train::train(&sets, &architecture, config, device, hooks)?,
    };
    bar.finish();
    let summary = outcome.summary.clone();
    let file = ModelFile::new(
        outcome.decoder,
        data.class.as_str(),
        data.frame_side,
        outcome.summary,
    )
    .with_restore_defaults(recommended)?;
    file.save(out)?;
    println!(
        "trained {} ({preset}, {} parameters) on {} shapes for {} epochs in {:.0} s; kept epoch {}{}; wrote {}",
        data.class,
        architecture.parameter_count(),
        sets.len(),
        summary.epochs,
        start.elapsed().as_secs_f64(),
        summary.kept_epoch,
        summary
            .validation_cd
            .map(|cd| format!(" (validation {score_name} {:.2} ×1e-4)", cd * 1e4))
            .unwrap_or_default(),
        out.display()
    );
    Ok(())
}

fn eval(config: &EvalConfig, methods: &mut [EvalMethod], out: &Path) -> CliResult {
    let bar = progress_bar(0, "eval");
    let report = evaluate(config, methods, &mut |p: &EvalProgress| {
        bar.set_length(p.objects_total as u64);
        bar.set_position(p.objects_done as u64);
        let doing = match p.stage {
            EvalStage::Preparing => "fracturing".to_string(),
            EvalStage::Restoring { methods, progress } => format!(
                "{methods}: {:?} {}/{}",
                progress.stage,
                progress.step + 1,
                progress.total_steps
            ),
            EvalStage::Scoring { method } => format!("scoring {method}"),
            EvalStage::ObjectDone => "done".to_string(),
        };
        bar.set_message(format!(
            "{} {} {}: {doing}",
            p.dataset.name(),
            p.class.name(),
            p.object
        ));
        true
    })?;
    bar.finish();
    let files = write_report(&report, out)?;
    println!("{}", report.markdown());
    println!(
        "wrote {}, {}, {}",
        files.markdown.display(),
        files.csv.display(),
        files.curves.display()
    );
    Ok(())
}

/// The restores of `bench restore` on the example in `example` (fractured.stl, restoration.stl).
fn bench_restores(
    model_path: &Path,
    example: &Path,
    variants: &[String],
) -> Result<Vec<bench::RestoreBenchRun>, Box<dyn std::error::Error>> {
    let variants = variants
        .iter()
        .map(|name| bench::RestoreVariant::by_name(name))
        .collect::<Result<Vec<_>, _>>()?;
    let model = ModelFile::load(model_path, &burn::prelude::Device::flex())?;
    let fractured = read_mesh(&example.join("fractured.stl"))?;
    let truth = read_mesh(&example.join("restoration.stl"))?;
    Ok(bench::bench_restore(
        model.decoder(),
        &fractured,
        &truth,
        &variants,
        &mut |label| eprintln!("restore bench: {label}"),
    )?)
}

/// The parts of one restore and what it reported.
struct RestoreRun {
    restoration: Mesh,
    complete: Option<Mesh>,
    reached_domain_edge: bool,
    timings: shapemend::restore::job::StageTimings,
    ttt: Option<shapemend::restore::ttt::TttRun>,
}

/// Restores `fractured` with `model`: the restoration, and the complete shape when `complete`
/// asks for it.
fn restore_once(
    model: &ModelFile,
    fractured: &Mesh,
    options: &RestoreOptions,
    complete: bool,
    on_progress: &mut dyn FnMut(&Progress) -> bool,
) -> Result<RestoreRun, Box<dyn std::error::Error>> {
    let options = options.for_model(&model.header().restore_defaults, model.frame_side());
    let mut job = RestoreJob::new(model.decoder(), options);
    job.set_fractured_mesh(fractured)?;
    job.run(on_progress)?;
    let restoration = job.extract(Part::Restoration, on_progress)?;
    let reached_domain_edge = job.reached_domain_edge();
    let complete = if complete {
        Some(job.extract(Part::Complete, on_progress)?)
    } else {
        None
    };
    Ok(RestoreRun {
        restoration,
        complete,
        reached_domain_edge,
        timings: *job.timings(),
        ttt: job.ttt_run(),
    })
}

fn restore(
    model_path: &Path,
    large_break_model: Option<&Path>,
    fractured_path: &Path,
    output: &Path,
    complete: Option<&Path>,
    options: RestoreOptions,
    device: &Device,
) -> CliResult {
    let start = Instant::now();
    options.validate()?;
    let model = ModelFile::load(model_path, device)?;
    // Loaded before the first restore, so a wrong file fails at once, not minutes later.
    let large_break_model = large_break_model
        .map(|path| ModelFile::load(path, device).map(|model| (path, model)))
        .transpose()?;
    let fractured = read_mesh(fractured_path)?;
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
    let mut run = restore_once(
        &model,
        &fractured,
        &options,
        complete.is_some(),
        &mut on_progress,
    )?;
    let mut used = model_path;
    if let (true, Some((path, large))) = (run.reached_domain_edge, &large_break_model) {
        eprintln!(
            "the predicted shape reaches the edge of the model's frame: restoring again with the \
             large-break model {}",
            path.display()
        );
        match restore_once(
            large,
            &fractured,
            &options,
            complete.is_some(),
            &mut on_progress,
        ) {
            Ok(again) => {
                run = again;
                used = path;
            }
            Err(error) => eprintln!(
                "warning: the restore with the large-break model failed ({error}); writing the \
                 first restoration"
            ),
        }
    }
    write_mesh(&run.restoration, output, None)?;
    if let (Some(path), Some(mesh)) = (complete, &run.complete) {
        write_mesh(mesh, path, None)?;
    }
    if let Some((_, b)) = bar.take() {
        b.finish();
    }
    let t = run.timings;
    // Says whether the stopping rule ended test-time training early, and which state it kept.
    let ttt_steps = run.ttt.map_or(String::new(), |r| {
        format!(" ({} steps, kept step {})", r.steps, r.kept_step)
    });
    println!(
        "sampling {:.1} s, infer {:.1} s, ttt {:.1} s{}, extract {:.1} s ({}), total {:.1} s; \
         wrote {}",
        t.sampling.as_secs_f64(),
        t.infer.as_secs_f64(),
        t.ttt.as_secs_f64(),
        ttt_steps,
        t.extract.as_secs_f64(),
        used.display(),
        start.elapsed().as_secs_f64(),
        output.display()
    );
    if run.reached_domain_edge {
        eprintln!(
            "warning: the predicted shape reaches the edge of the model's frame, so the \
             restoration is cut off there: the break is larger than this model was trained for \
             (README.md, \"Large breaks\"{})",
            if used == model_path {
                "; a model trained for large breaks may restore it: --large-break-model"
            } else {
                ""
            }
        );
    }
    Ok(())
}
