//! Data sets of fractured procedural shapes: generation to disk (train/val/test), loading for
//! training, and an in-memory path that skips the files.
//!
//! Layout of a generated directory `DIR`:
//! ```text
//! DIR/manifest.json                      class, seeds, configuration, every shape's figures
//! DIR/<split>/<class>-NNNN/complete.stl  C, in the shape's frame (longest side 1)
//! DIR/<split>/<class>-NNNN/fractured.stl F
//! DIR/<split>/<class>-NNNN/restoration.stl R
//! DIR/<split>/<class>-NNNN/samples.bin   labelled samples, model frame (see `data::samples`)
//! DIR/<split>/<class>-NNNN/fracture.json the fracture's summary (`FractureSummary`)
//! ```
//! Shape `i` (0-based, `NNNN`) is `ProceduralShape::generate(class, seed + i)`, the same shape the
//! `generate` command writes for that seed, and it is fractured with [`fracture_seed`] of its
//! shape seed, so [`make_training_shape`] rebuilds any shape of a data set in memory. The first
//! 70 % of the indices form the training split, the next 15 % validation, the rest test
//! ([`split_counts`]). Shapes are independent draws, so a contiguous split is an unbiased one.
//!
//! Shapes are processed in parallel (rayon); every shape depends only on its own seeds, so the
//! directory is identical for any thread count. A shape that cannot be fractured within the
//! configured attempts is listed under `failed` in the manifest instead of aborting the run.

use std::path::{Component, Path, PathBuf};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::data::fracture::{
    Fracture, FractureConfig, FractureError, FractureOutput, FractureSummary, PartMeshes,
    fracture_mesh_seeds, fracture_solid,
};
use crate::data::samples::{SampleError, SampleSet};
use crate::data::shapes::{ProceduralShape, ShapeClass};
use crate::geometry::Mesh;
use crate::geometry::io::{IoError, MeshFormat, write_mesh};
use crate::seed::mix_seed;

/// Version of the manifest layout.
pub const MANIFEST_FORMAT: u32 = 1;

/// Name of the manifest file in a data set directory.
pub const MANIFEST_FILE: &str = "manifest.json";

/// Shape seeds of data made on the fly (training, `shapemend train` and `shapemend eval` without
/// a data set directory): training shape `i` of base seed `s` has seed `s + i`, validation shape
/// `i` has `VALIDATION_SEED_OFFSET + s + i`, test shape `i` has `TEST_SEED_OFFSET + s + i`, so the
/// three never overlap for any base seed below 2³² and any count below 2³².
pub const VALIDATION_SEED_OFFSET: u64 = 1 << 32;

/// See [`VALIDATION_SEED_OFFSET`]; the shipped examples are test shapes of this range too.
pub const TEST_SEED_OFFSET: u64 = 2 << 32;

/// Stream of [`mix_seed`] that turns a shape seed into its fracture seed.
const FRACTURE_SEED_STREAM: u64 = 0x000f_7ac7;

/// Why a data set could not be generated or loaded.
#[derive(Debug, Error)]
pub enum DatasetError {
    /// Creating a directory or reading/writing a file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// What the operating system said.
        source: std::io::Error,
    },
    /// Writing a mesh failed.
    #[error(transparent)]
    Mesh(#[from] IoError),
    /// A samples file could not be written or read.
    #[error(transparent)]
    Samples(#[from] SampleError),
    /// A JSON file could not be written or parsed.
    #[error("{path}: {source}")]
    Json {
        /// The file.
        path: PathBuf,
        /// The parse or write error.
        source: serde_json::Error,
    },
    /// The manifest is readable JSON but does not describe a usable data set.
    #[error("{path}: {message}")]
    Manifest {
        /// The manifest.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A shape could not be fractured (only [`make_training_shape`] reports this; generation
    /// records failed shapes in the manifest).
    #[error("{class} shape with seed {seed}: {source}")]
    Fracture {
        /// The class.
        class: ShapeClass,
        /// The shape seed.
        seed: u64,
        /// Why.
        source: FractureError,
    },
}

/// One of the three parts of a data set.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    /// Training shapes (70 %).
    Train,
    /// Validation shapes (15 %), for choosing the epoch.
    Val,
    /// Test shapes (the remaining 15 %).
    Test,
}

impl Split {
    /// All splits, in index order.
    pub const ALL: [Split; 3] = [Split::Train, Split::Val, Split::Test];

    /// Directory name: `train`, `val` or `test`.
    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Val => "val",
            Split::Test => "test",
        }
    }
}

impl std::fmt::Display for Split {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Shapes per split for `count` shapes: train `round(0.7·count)`, val `round(0.15·count)`,
/// test the rest (so 100 → 70/15/15, 240 → 168/36/36).
pub fn split_counts(count: usize) -> [usize; 3] {
    let train = (count * 70 + 50) / 100;
    let val = ((count * 15 + 50) / 100).min(count - train);
    [train, val, count - train - val]
}

/// The split of shape `index` among `count`.
pub fn split_of(index: usize, count: usize) -> Split {
    let [train, val, _] = split_counts(count);
    if index < train {
        Split::Train
    } else if index < train + val {
        Split::Val
    } else {
        Split::Test
    }
}

/// The fracture seed of a shape seed (a data set's shapes and [`make_training_shape`] agree).
pub fn fracture_seed(shape_seed: u64) -> u64 {
    mix_seed(shape_seed, FRACTURE_SEED_STREAM)
}

/// Shape counts of the three splits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct SplitCounts {
    /// Training shapes.
    pub train: usize,
    /// Validation shapes.
    pub val: usize,
    /// Test shapes.
    pub test: usize,
}

/// One fractured shape in the manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShapeEntry {
    /// Index among the data set's shapes (the `NNNN` of its directory).
    pub index: usize,
    /// `<class>-NNNN`.
    pub name: String,
    /// Its split.
    pub split: Split,
    /// Its directory relative to the data set directory (`<split>/<name>`).
    pub directory: String,
    /// Seed of `ProceduralShape::generate`.
    pub shape_seed: u64,
    /// Seed of the fracture.
    pub fracture_seed: u64,
    /// The shape's parameters, as `ProceduralShape::parameters` gives them.
    pub parameters: serde_json::Value,
    /// The fraction drawn from the configured range.
    pub target_fraction: f64,
    /// vol(R) / vol(C) on the Monte Carlo volume set.
    pub removed_fraction: f64,
    /// vol(R) / vol(C) from the meshes.
    pub mesh_removed_fraction: f64,
    /// Tool placements tried.
    pub attempts: u32,
    /// Labelled samples in `samples.bin`.
    pub samples: usize,
}

/// A shape that could not be fractured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FailedShape {
    /// Index among the data set's shapes.
    pub index: usize,
    /// `<class>-NNNN`.
    pub name: String,
    /// The split it would have been in.
    pub split: Split,
    /// Seed of the shape.
    pub shape_seed: u64,
    /// Seed of the fracture.
    pub fracture_seed: u64,
    /// Why it failed.
    pub error: String,
}

/// `manifest.json`: how a data set was made and what it holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetManifest {
    /// [`MANIFEST_FORMAT`].
    pub format: u32,
    /// The shape class.
    pub class: ShapeClass,
    /// Shapes requested.
    pub count: usize,
    /// Base seed: shape `i` has shape seed `seed + i`.
    pub seed: u64,
    /// The fracture configuration (removed range, resolution, samples per shape, tool).
    pub config: FractureConfig,
    /// Shapes per split, as planned (failed shapes included).
    pub splits: SplitCounts,
    /// Every fractured shape, in index order.
    pub shapes: Vec<ShapeEntry>,
    /// Shapes that could not be fractured, in index order.
    pub failed: Vec<FailedShape>,
}

impl DatasetManifest {
    /// Reads and checks `DIR/manifest.json`.
    pub fn read(dir: &Path) -> Result<Self, DatasetError> {
        let path = dir.join(MANIFEST_FILE);
        let text = std::fs::read_to_string(&path).map_err(|source| DatasetError::Io {
            path: path.clone(),
            source,
        })?;
        let manifest: DatasetManifest =
            serde_json::from_str(&text).map_err(|source| DatasetError::Json {
                path: path.clone(),
                source,
            })?;
        let bad = |message: String| DatasetError::Manifest {
            path: path.clone(),
            message,
        };
        if manifest.format != MANIFEST_FORMAT {
            return Err(bad(format!(
                "manifest format {} (this build reads {MANIFEST_FORMAT})",
                manifest.format
            )));
        }
        for entry in &manifest.shapes {
            if !is_plain_relative(&entry.directory) {
                return Err(bad(format!(
                    "shape directory {:?} must be relative and stay inside the data set",
                    entry.directory
                )));
            }
        }
        Ok(manifest)
    }
}

/// True for a relative path of normal components only (no `..`, no root, no prefix).
fn is_plain_relative(path: &str) -> bool {
    let path = Path::new(path);
    path.components().count() > 0 && path.components().all(|c| matches!(c, Component::Normal(_)))
}

/// A fractured shape in memory: what one data set directory entry holds.
#[derive(Debug, Clone)]
pub struct TrainingShape {
    /// The procedural class; None for a mesh file's shape.
    pub class: Option<ShapeClass>,
    /// Seed of the procedural shape (0 for a mesh file's).
    pub shape_seed: u64,
    /// Seed of the fracture.
    pub fracture_seed: u64,
    /// The shape's parameters.
    pub parameters: serde_json::Value,
    /// Labelled samples in the model frame; `model_from_frame` maps the meshes' frame there.
    pub samples: SampleSet,
    /// C, F and R in the shape's frame.
    pub meshes: PartMeshes,
    /// The fracture.
    pub fracture: Fracture,
    /// Its summary (`fracture.json`).
    pub summary: FractureSummary,
}

impl TrainingShape {
    /// The shape of one fracture's output, described by its class, seeds and parameters.
    fn from_output(
        class: Option<ShapeClass>,
        shape_seed: u64,
        fracture_seed: u64,
        parameters: serde_json::Value,
        out: FractureOutput,
    ) -> Self {
        Self {
            class,
            shape_seed,
            fracture_seed,
            parameters,
            samples: out.samples,
            meshes: PartMeshes {
                complete: out.complete,
                fractured: out.fractured,
                restoration: out.restoration,
            },
            fracture: out.fracture,
            summary: out.summary,
        }
    }

    /// C, F and R in the model frame (where the samples and the networks live), e.g. as ground
    /// truth for validation Chamfer distances.
    pub fn meshes_in_model_frame(&self) -> PartMeshes {
        let to_model = self.samples.model_from_frame;
        self.meshes.mapped(|p| to_model.to_model(p))
    }
}

/// Generates and fractures shape `seed` of `class` in memory: the shape is
/// `ProceduralShape::generate(class, seed)`, fractured with [`fracture_seed`]`(seed)` and
/// `config`, with `samples` labelled samples (overriding `config.samples`). Equal to shape `i` of
/// a data set generated with base seed `seed − i` and the same configuration.
pub fn make_training_shape(
    class: ShapeClass,
    seed: u64,
    config: &FractureConfig,
    samples: usize,
) -> Result<TrainingShape, DatasetError> {
    let config = FractureConfig {
        samples,
        ..config.clone()
    };
    let shape = ProceduralShape::generate(class, seed);
    let fracture_seed = fracture_seed(seed);
    let out = fracture_solid(&shape, &config, fracture_seed).map_err(|source| {
        DatasetError::Fracture {
            class,
            seed,
            source,
        }
    })?;
    Ok(TrainingShape::from_output(
        Some(class),
        seed,
        fracture_seed,
        shape.parameters(),
        out,
    ))
}

/// Training shapes of a mesh file, one per fracture seed: `mesh` (upright, any units; its inside
/// is the generalised winding number, so open or messy meshes work) is broken with `config` and
/// each seed, with `samples` labelled samples; `source` names it in `parameters`. The mesh's
/// winding numbers on the meshing grid are computed once for all seeds. The outer error is about
/// the mesh; each fracture has its own result.
pub fn make_mesh_training_shapes(
    mesh: &Mesh,
    source: &str,
    fracture_seeds: &[u64],
    config: &FractureConfig,
    samples: usize,
) -> Result<Vec<Result<TrainingShape, FractureError>>, FractureError> {
    let config = FractureConfig {
        samples,
        ..config.clone()
    };
    let outputs = fracture_mesh_seeds(mesh, &config, fracture_seeds)?;
    Ok(outputs
        .into_iter()
        .zip(fracture_seeds)
        .map(|(output, &fracture_seed)| {
            let parameters = serde_json::json!({ "file": source });
            Ok(TrainingShape::from_output(
                None,
                0,
                fracture_seed,
                parameters,
                output?,
            ))
        })
        .collect())
}

/// Writes `value` as pretty JSON to `path`.
fn write_json(path: &Path, value: &impl Serialize) -> Result<(), DatasetError> {
    let text = serde_json::to_string_pretty(value).map_err(|source| DatasetError::Json {
        path: path.to_path_buf(),
        source,
    })?;
    std::fs::write(path, text).map_err(|source| DatasetError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// The five files of one shape in `dir`.
fn write_shape(dir: &Path, shape: &TrainingShape) -> Result<(), DatasetError> {
    std::fs::create_dir_all(dir).map_err(|source| DatasetError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let meshes: [(&Mesh, &str); 3] = [
        (&shape.meshes.complete, "complete.stl"),
        (&shape.meshes.fractured, "fractured.stl"),
        (&shape.meshes.restoration, "restoration.stl"),
    ];
    for (mesh, file) in meshes {
        write_mesh(mesh, &dir.join(file), Some(MeshFormat::Stl))?;
    }
    shape.samples.write(&dir.join("samples.bin"))?;
    write_json(&dir.join("fracture.json"), &shape.summary)
}

/// Generates `count` fractured shapes of `class` into `out` (layout in the module docs), with
/// `config.samples` samples each, calling `progress` once per finished shape (from any thread).
/// Returns the manifest it wrote to `out/manifest.json`.
///
/// Files and directory errors abort; a shape that cannot be fractured is listed under `failed`.
pub fn generate_split(
    class: ShapeClass,
    count: usize,
    config: &FractureConfig,
    seed: u64,
    out: &Path,
    progress: &(dyn Fn() + Sync),
) -> Result<DatasetManifest, DatasetError> {
    config.validate().map_err(|source| DatasetError::Fracture {
        class,
        seed,
        source,
    })?;
    std::fs::create_dir_all(out).map_err(|source| DatasetError::Io {
        path: out.to_path_buf(),
        source,
    })?;
    let outcomes: Vec<Result<Result<ShapeEntry, FailedShape>, DatasetError>> = (0..count)
        .into_par_iter()
        .map(|index| {
            let shape_seed = seed.wrapping_add(index as u64);
            let split = split_of(index, count);
            let name = format!("{}-{index:04}", class.name());
            let outcome = match make_training_shape(class, shape_seed, config, config.samples) {
                Ok(shape) => {
                    let directory = format!("{}/{name}", split.name());
                    write_shape(&out.join(&directory), &shape)?;
                    Ok(ShapeEntry {
                        index,
                        name,
                        split,
                        directory,
                        shape_seed,
                        fracture_seed: shape.fracture_seed,
                        parameters: shape.parameters,
                        target_fraction: shape.summary.target_fraction,
                        removed_fraction: shape.summary.removed_fraction,
                        mesh_removed_fraction: shape.summary.mesh_removed_fraction,
                        attempts: shape.summary.attempts,
                        samples: shape.samples.len(),
                    })
                }
                Err(DatasetError::Fracture { source, .. }) => Err(FailedShape {
                    index,
                    name,
                    split,
                    shape_seed,
                    fracture_seed: fracture_seed(shape_seed),
                    error: source.to_string(),
                }),
                Err(other) => return Err(other),
            };
            progress();
            Ok(outcome)
        })
        .collect();
    let [train, val, test] = split_counts(count);
    let mut manifest = DatasetManifest {
        format: MANIFEST_FORMAT,
        class,
        count,
        seed,
        config: config.clone(),
        splits: SplitCounts { train, val, test },
        shapes: Vec::new(),
        failed: Vec::new(),
    };
    for outcome in outcomes {
        match outcome? {
            Ok(entry) => manifest.shapes.push(entry),
            Err(failed) => manifest.failed.push(failed),
        }
    }
    write_json(&out.join(MANIFEST_FILE), &manifest)?;
    Ok(manifest)
}

/// One shape of a split read back from disk.
#[derive(Debug, Clone)]
pub struct LoadedShape {
    /// Its manifest entry.
    pub entry: ShapeEntry,
    /// Its labelled samples.
    pub samples: SampleSet,
}

/// Reads every shape of `split` from a data set directory: the manifest's entries in index
/// order with their validated `samples.bin`.
pub fn load_split(dir: &Path, split: Split) -> Result<Vec<LoadedShape>, DatasetError> {
    let manifest = DatasetManifest::read(dir)?;
    manifest
        .shapes
        .into_iter()
        .filter(|entry| entry.split == split)
        .map(|entry| {
            let samples = SampleSet::read(&dir.join(&entry.directory).join("samples.bin"))?;
            Ok(LoadedShape { entry, samples })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small_config() -> FractureConfig {
        FractureConfig {
            resolution: 48,
            volume_points: 8000,
            samples: 2000,
            ..FractureConfig::DATASET_1
        }
    }

    fn temp_dir(tag: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("shapemend-dataset-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        dir
    }

    #[test]
    fn splits_are_70_15_15_and_cover_every_shape() {
        assert_eq!(split_counts(100), [70, 15, 15]);
        assert_eq!(split_counts(240), [168, 36, 36]);
        assert_eq!(split_counts(7), [5, 1, 1]);
        assert_eq!(split_counts(1), [1, 0, 0]);
        assert_eq!(split_counts(0), [0, 0, 0]);
        for count in 0..300 {
            let [a, b, c] = split_counts(count);
            assert_eq!(a + b + c, count);
            let tally = Split::ALL.map(|s| (0..count).filter(|&i| split_of(i, count) == s).count());
            assert_eq!(tally, [a, b, c]);
        }
    }

    #[test]
    fn every_class_fractures_for_both_datasets() {
        for class in ShapeClass::ALL {
            for preset in [FractureConfig::DATASET_1, FractureConfig::DATASET_2] {
                let config = FractureConfig {
                    resolution: 48,
                    volume_points: 16_000,
                    samples: 1000,
                    ..preset
                };
                let shape = make_training_shape(class, 3, &config, 1000)
                    .unwrap_or_else(|e| panic!("{class} {:?}: {e}", config.removed));
                let f = shape.summary.removed_fraction;
                assert!(config.removed.contains(&(f as f32)), "{class}: {f}");
                println!(
                    "{class:>6} {:.2}..{:.2}: removed {f:.3} (meshes {:.3}) after {} attempts",
                    config.removed.start(),
                    config.removed.end(),
                    shape.summary.mesh_removed_fraction,
                    shape.summary.attempts
                );
            }
        }
    }

    #[test]
    fn generated_sets_load_back_and_match_the_in_memory_path() {
        let dir = temp_dir("roundtrip");
        let config = small_config();
        let calls = std::sync::atomic::AtomicUsize::new(0);
        let manifest = generate_split(ShapeClass::Bottle, 4, &config, 10, &dir, &|| {
            calls.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        })
        .unwrap();
        assert_eq!(calls.into_inner(), 4);
        assert_eq!(manifest.shapes.len() + manifest.failed.len(), 4);
        // serde_json parses floats to within an ulp, not always bit for bit: compare the rest
        // exactly and the fractions closely.
        let read = DatasetManifest::read(&dir).unwrap();
        assert_eq!(read.shapes.len(), manifest.shapes.len());
        for (a, b) in read.shapes.iter().zip(&manifest.shapes) {
            assert_eq!(
                (
                    &a.name,
                    a.split,
                    &a.directory,
                    a.shape_seed,
                    a.fracture_seed,
                    a.attempts
                ),
                (
                    &b.name,
                    b.split,
                    &b.directory,
                    b.shape_seed,
                    b.fracture_seed,
                    b.attempts
                )
            );
            assert!((a.removed_fraction - b.removed_fraction).abs() < 1e-12);
        }
        assert_eq!(
            (read.class, read.count, read.seed, read.splits),
            (manifest.class, 4, 10, manifest.splits)
        );
        for entry in &manifest.shapes {
            let shape_dir = dir.join(&entry.directory);
            for file in [
                "complete.stl",
                "fractured.stl",
                "restoration.stl",
                "samples.bin",
                "fracture.json",
            ] {
                assert!(
                    shape_dir.join(file).is_file(),
                    "{}/{file} missing",
                    entry.directory
                );
            }
            assert!(config.removed.contains(&(entry.removed_fraction as f32)));
        }
        let mut loaded = 0;
        for split in Split::ALL {
            for shape in load_split(&dir, split).unwrap() {
                assert_eq!(shape.entry.split, split);
                let again = make_training_shape(
                    ShapeClass::Bottle,
                    shape.entry.shape_seed,
                    &config,
                    config.samples,
                )
                .unwrap();
                assert_eq!(shape.samples, again.samples, "{}", shape.entry.name);
                loaded += 1;
            }
        }
        assert_eq!(loaded, manifest.shapes.len());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn generation_does_not_depend_on_the_thread_count() {
        let config = small_config();
        let (a, b) = (temp_dir("threads-a"), temp_dir("threads-b"));
        generate_split(ShapeClass::Mug, 2, &config, 3, &a, &|| {}).unwrap();
        rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap()
            .install(|| generate_split(ShapeClass::Mug, 2, &config, 3, &b, &|| {}))
            .unwrap();
        let read = |d: &Path, f: &str| std::fs::read(d.join(f)).unwrap();
        assert_eq!(read(&a, MANIFEST_FILE), read(&b, MANIFEST_FILE));
        for entry in DatasetManifest::read(&a).unwrap().shapes {
            for file in ["samples.bin", "fractured.stl", "fracture.json"] {
                let f = format!("{}/{file}", entry.directory);
                assert_eq!(read(&a, &f), read(&b, &f), "{f}");
            }
        }
        std::fs::remove_dir_all(&a).unwrap();
        std::fs::remove_dir_all(&b).unwrap();
    }

    #[test]
    fn manifests_that_escape_the_directory_or_are_missing_are_rejected() {
        let dir = temp_dir("escape");
        assert!(matches!(
            load_split(&dir, Split::Train),
            Err(DatasetError::Io { .. })
        ));
        std::fs::create_dir_all(&dir).unwrap();
        let entry = ShapeEntry {
            index: 0,
            name: "mug-0000".into(),
            split: Split::Train,
            directory: "../outside".into(),
            shape_seed: 0,
            fracture_seed: 0,
            parameters: serde_json::Value::Null,
            target_fraction: 0.1,
            removed_fraction: 0.1,
            mesh_removed_fraction: 0.1,
            attempts: 1,
            samples: 0,
        };
        let manifest = DatasetManifest {
            format: MANIFEST_FORMAT,
            class: ShapeClass::Mug,
            count: 1,
            seed: 0,
            config: small_config(),
            splits: SplitCounts {
                train: 1,
                val: 0,
                test: 0,
            },
            shapes: vec![entry],
            failed: vec![],
        };
        write_json(&dir.join(MANIFEST_FILE), &manifest).unwrap();
        assert!(matches!(
            load_split(&dir, Split::Train),
            Err(DatasetError::Manifest { .. })
        ));
        std::fs::write(dir.join(MANIFEST_FILE), "{ not json").unwrap();
        assert!(matches!(
            load_split(&dir, Split::Train),
            Err(DatasetError::Json { .. })
        ));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
