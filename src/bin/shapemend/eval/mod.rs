//! Evaluation of restoration methods on procedural test shapes: the paper's tables on our data
//! (METHOD.md §7).
//!
//! For every class, every data set (Dataset 1: 5–20 % of the volume removed, Dataset 2: 45–55 %)
//! and every test object, each method restores the fractured part F alone; its predicted
//! complete shape C and restoration R are compared with the ground truth by the Chamfer distance
//! at [`EvalConfig::table_samples`] surface points (2000 in the paper) and at
//! [`EvalConfig::dense_samples`] (30k), with the normal consistency at the dense count. Beside
//! each result the sampling floor is recorded: the ground truth against an independent
//! resampling of itself, below which the estimator cannot tell shapes apart. The perfect
//! prediction scores exactly the floor, because a prediction and the floor are sampled with the
//! same seeds (the prediction takes the floor's first sample set).
//!
//! Test objects are shapes no model is trained on: test shape `i` of base seed `s` has shape
//! seed [`TEST_SEED_OFFSET`]` + s + i` (the on-the-fly convention of [`shapemend::data::dataset`]),
//! fractured with [`fracture_seed`] of it, so Dataset 1 and Dataset 2 break the same shapes
//! differently. A model whose recorded training shapes (seeds `seed..seed + shapes` of its
//! training summary, as `shapemend train` makes them) overlap the test seeds is refused (its rows
//! say so). Distances are measured in the shape's own frame, where C's longest side is 1.
//!
//! Methods ([`EvalMethod`]): (a) a DeepSDF-style baseline, a model without break network fitted
//! to F alone, whose restoration is its complete shape minus F (F's inside by the winding number
//! of the input mesh); (b) DeepMend, a `deepmend`-preset model without test-time training;
//! (c) ours without and (d) ours with test-time training. Each is a model file (a path pattern
//! with `{class}`) plus restore options; an absent method is skipped, and its rows say so. (c)
//! and (d) of the same model share one latent fit. A restore that fails (an empty result, say)
//! is a failure row, never dropped; the curves count it as never below any error.
//!
//! Objects are evaluated one after another: each restore uses every core itself.

mod baseline;
mod curves;
mod meshes;
mod methods;
mod report;

#[cfg(test)]
mod tests;

use std::fmt;
use std::path::{Path, PathBuf};

use thiserror::Error;

use shapemend::data::dataset::{
    DatasetError, TEST_SEED_OFFSET, fracture_seed, make_training_shape,
};
use shapemend::data::fracture::{FractureConfig, PartMeshes};
use shapemend::data::shapes::ShapeClass;
use shapemend::geometry::io::{MeshFormat, write_mesh};
use shapemend::geometry::metrics::{DEFAULT_CHAMFER_SAMPLES, JoinReport, chamfer, join_report};
use shapemend::geometry::sampling::sample_surface;
use shapemend::geometry::transform::{MODEL_DOMAIN_HALF_EXTENT, Similarity};
use shapemend::geometry::{Mesh, UpAxis};
use shapemend::restore::job::{JobError, Progress, ProgressFn, RestoreOptions};
use shapemend::restore::ttt::TttRun;
use shapemend::seed::mix_seed;

pub use curves::{CURVES_HEIGHT, CURVES_WIDTH, write_curves_png};
pub use meshes::{MeshObject, make_mesh_object, parse_manifest};
pub use methods::EvalMethod;
pub use report::write_report;

/// Surface samples of the dense Chamfer estimate beside the paper's 2000.
pub const DENSE_CHAMFER_SAMPLES: usize = 30_000;

/// Labelled samples asked of the fracture tool per test object: the evaluation samples the
/// fractured mesh itself, so the tool's sample set is not used and is kept tiny.
const FRACTURE_SAMPLES: usize = 16;

/// Sample points of each estimate of the join metrics.
const JOIN_SAMPLES: usize = 10_000;

/// Stream of [`mix_seed`] giving an object's metric seed.
const METRIC_SEED_STREAM: u64 = 0x00e7_a100;

/// Why an evaluation could not run to its end.
#[derive(Debug, Error)]
pub enum EvalError {
    /// A setting is out of range.
    #[error("invalid evaluation configuration: {0}")]
    InvalidConfig(String),
    /// The progress callback asked to stop.
    #[error("cancelled")]
    Cancelled,
    /// Creating a directory or writing a file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// What the operating system said.
        source: std::io::Error,
    },
    /// Drawing the error curves failed.
    #[error("plot: {0}")]
    Plot(String),
    /// Writing the curves' PNG failed.
    #[error(transparent)]
    Png(#[from] crate::render::RenderError),
}

/// One of the paper's two data sets, defined by the share of the volume removed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum EvalDataset {
    /// 5–20 % of the volume removed ([`FractureConfig::DATASET_1`]).
    One,
    /// 45–55 % of the volume removed ([`FractureConfig::DATASET_2`]).
    Two,
}

impl EvalDataset {
    /// Both data sets, in order.
    pub const ALL: [EvalDataset; 2] = [EvalDataset::One, EvalDataset::Two];

    /// "Dataset 1" or "Dataset 2".
    pub fn name(self) -> &'static str {
        match self {
            Self::One => "Dataset 1",
            Self::Two => "Dataset 2",
        }
    }

    /// "dataset1" or "dataset2", for file and CSV columns.
    pub fn key(self) -> &'static str {
        match self {
            Self::One => "dataset1",
            Self::Two => "dataset2",
        }
    }

    /// Data set by number (1 or 2).
    pub fn from_number(number: u32) -> Option<Self> {
        match number {
            1 => Some(Self::One),
            2 => Some(Self::Two),
            _ => None,
        }
    }

    /// The removed-volume range of the paper's data set.
    pub fn removed(self) -> std::ops::RangeInclusive<f32> {
        match self {
            Self::One => FractureConfig::DATASET_1.removed,
            Self::Two => FractureConfig::DATASET_2.removed,
        }
    }

    /// `base` with this data set's removed-volume range (and a token sample count: the
    /// evaluation samples the fractured mesh, not the tool's sample set).
    pub fn fracture_config(self, base: &FractureConfig) -> FractureConfig {
        FractureConfig {
            removed: self.removed(),
            samples: FRACTURE_SAMPLES,
            ..base.clone()
        }
    }
}

impl fmt::Display for EvalDataset {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let removed = self.removed();
        write!(
            f,
            "{} ({:.0}–{:.0} % removed)",
            self.name(),
            100.0 * removed.start(),
            100.0 * removed.end()
        )
    }
}

/// What to evaluate on and how to measure.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalConfig {
    /// Classes, in table order.
    pub classes: Vec<ShapeClass>,
    /// Data sets, in table order.
    pub datasets: Vec<EvalDataset>,
    /// Test objects per class and data set.
    pub objects_per_class: usize,
    /// Base seed `s` of the test shapes: object `i` has shape seed
    /// [`TEST_SEED_OFFSET`]` + s + i`. Below 2³², so test seeds stay clear of training and
    /// validation seeds.
    pub base_seed: u64,
    /// Fracture settings of the test objects (resolution of the ground-truth meshes, tool,
    /// attempts); the removed range comes from each data set.
    pub fracture: FractureConfig,
    /// Surface samples per mesh of the table's Chamfer distance (the paper's 2000).
    pub table_samples: usize,
    /// Surface samples per mesh of the dense Chamfer distance and the normal consistency.
    pub dense_samples: usize,
    /// Seed of the surface samples of the metrics.
    pub metric_seed: u64,
    /// Test objects from mesh files instead of procedural shapes (`objects_per_class` and
    /// `base_seed` are then unused): the root directory and the objects under it.
    pub meshes: Option<(PathBuf, Vec<MeshObject>)>,
    /// Write every object's meshes and pictures under this directory: per object a folder
    /// `<dataset>-<class>-<index>` with F, the true C and R, and each method's C, R and a
    /// picture of F with its R (`shapemend render`'s four views).
    pub save_meshes: Option<PathBuf>,
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self {
            classes: ShapeClass::ALL.to_vec(),
            datasets: EvalDataset::ALL.to_vec(),
            objects_per_class: 10,
            base_seed: 0,
            fracture: FractureConfig::DATASET_1,
            table_samples: DEFAULT_CHAMFER_SAMPLES,
            dense_samples: DENSE_CHAMFER_SAMPLES,
            metric_seed: 0,
            meshes: None,
            save_meshes: None,
        }
    }
}

impl EvalConfig {
    /// Checks the settings.
    pub fn validate(&self) -> Result<(), EvalError> {
        let bad = |what: &str| Err(EvalError::InvalidConfig(what.into()));
        if self.classes.is_empty() || self.datasets.is_empty() || self.objects_per_class == 0 {
            return bad("at least one class, one data set and one object per class are needed");
        }
        if self.meshes.is_some() && self.classes.iter().all(|&c| self.objects_of(c) == 0) {
            return bad("no mesh object belongs to a listed class");
        }
        if self.base_seed >= 1 << 32 || self.objects_per_class >= 1 << 32 {
            return bad("base_seed and objects_per_class must be below 2^32");
        }
        if self.table_samples == 0 || self.dense_samples == 0 {
            return bad("table_samples and dense_samples must be positive");
        }
        for dataset in &self.datasets {
            dataset
                .fracture_config(&self.fracture)
                .validate()
                .map_err(|e| EvalError::InvalidConfig(format!("fracture: {e}")))?;
        }
        Ok(())
    }

    /// Test objects of `class` per data set.
    pub fn objects_of(&self, class: ShapeClass) -> usize {
        match &self.meshes {
            Some((_, objects)) => objects.iter().filter(|o| o.class == class).count(),
            None => self.objects_per_class,
        }
    }

    /// Test object `index` of `class` for `dataset`, procedural or from a mesh file.
    pub fn make_object(
        &self,
        dataset: EvalDataset,
        class: ShapeClass,
        index: usize,
    ) -> Result<TestObject, String> {
        match &self.meshes {
            Some((root, objects)) => {
                let object = objects
                    .iter()
                    .filter(|o| o.class == class)
                    .nth(index)
                    .ok_or_else(|| format!("no mesh object {index} of class {class}"))?;
                make_mesh_object(root, object, dataset, index, &self.fracture)
            }
            None => make_test_object(self, dataset, class, index).map_err(|e| e.to_string()),
        }
    }

    /// Shape seeds of the procedural test objects, in object order (empty for mesh objects,
    /// which no model was trained on).
    pub fn test_seeds(&self) -> std::ops::Range<u64> {
        if self.meshes.is_some() {
            return 0..0;
        }
        let first = test_shape_seed(self.base_seed, 0);
        first..first + self.objects_per_class as u64
    }
}

/// Shape seed of test object `index` of base seed `base_seed`.
pub fn test_shape_seed(base_seed: u64, index: usize) -> u64 {
    TEST_SEED_OFFSET + base_seed + index as u64
}

/// One test object: a procedural shape broken for one data set, with its ground truth in the
/// shape's frame.
#[derive(Debug, Clone)]
pub struct TestObject {
    /// The data set it belongs to.
    pub dataset: EvalDataset,
    /// Its class.
    pub class: ShapeClass,
    /// Index among the class's test objects.
    pub index: usize,
    /// Seed of its shape.
    pub shape_seed: u64,
    /// Seed of its fracture.
    pub fracture_seed: u64,
    /// vol(R) / vol(C) of the fracture.
    pub removed_fraction: f64,
    /// C, F and R.
    pub meshes: PartMeshes,
}

/// Surface samples of [`TestObject::complete_beyond_domain`].
const DOMAIN_SAMPLES: usize = 20_000;

impl TestObject {
    /// Share of the true C's surface (by area) that lies outside the model domain
    /// [−[`MODEL_DOMAIN_HALF_EXTENT`], +…]³ once the object is in the model frame a restore builds
    /// from F alone: no model can predict that part of C, whatever its training.
    pub fn complete_beyond_domain(&self) -> f64 {
        let Some(frame) = Similarity::normalizing_mesh(&self.meshes.fractured, UpAxis::Y) else {
            return f64::NAN;
        };
        let samples = sample_surface(&self.meshes.complete, DOMAIN_SAMPLES, self.shape_seed);
        if samples.is_empty() {
            return f64::NAN;
        }
        let outside = samples
            .iter()
            .filter(|s| frame.to_model(s.position).abs().max_element() > MODEL_DOMAIN_HALF_EXTENT)
            .count();
        outside as f64 / samples.len() as f64
    }
}

/// Builds test object `index` of `class` for `dataset`.
pub fn make_test_object(
    config: &EvalConfig,
    dataset: EvalDataset,
    class: ShapeClass,
    index: usize,
) -> Result<TestObject, DatasetError> {
    let shape_seed = test_shape_seed(config.base_seed, index);
    let fracture = dataset.fracture_config(&config.fracture);
    let shape = make_training_shape(class, shape_seed, &fracture, FRACTURE_SAMPLES)?;
    Ok(TestObject {
        dataset,
        class,
        index,
        shape_seed,
        fracture_seed: fracture_seed(shape_seed),
        removed_fraction: shape.summary.removed_fraction,
        meshes: shape.meshes,
    })
}

/// What a method predicts from F: its complete shape and its restoration, each or both of which
/// may have failed (an empty extraction, say) while the other is still scored.
#[derive(Debug, Clone)]
pub struct Prediction {
    /// The predicted complete shape C.
    pub complete: Result<Mesh, JobError>,
    /// The predicted restoration R.
    pub restoration: Result<Mesh, JobError>,
    /// Whether the restoration reached the edge of the model's frame, and what was done then.
    pub frame_edge: FrameEdge,
    /// What the test-time training behind these parts did (`None` without one).
    pub ttt: Option<TttRun>,
}

/// A restoration against the edge of the model's frame (README.md, "Large breaks").
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FrameEdge {
    /// The method's model predicted a shape that reaches the edge of its frame
    /// ([`RestoreJob::reached_domain_edge`](shapemend::restore::job::RestoreJob::reached_domain_edge)).
    pub reached: bool,
    /// So the object was restored again with the method's large-break model, and this is that
    /// restoration.
    pub large_break_model: bool,
}

/// A restoration method other than the model-file ones (a calibration oracle, an external
/// tool): it sees only the fractured mesh, in the shape's frame, and returns meshes in that frame.
pub trait Restorer {
    /// Restores `fractured`. An error fails both parts of this object's row.
    fn restore(
        &mut self,
        fractured: &Mesh,
        progress: &mut ProgressFn<'_>,
    ) -> Result<Prediction, JobError>;
}

/// Scores of one predicted part against its ground truth. Chamfer distances are raw (tables
/// print them ×1e-4).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PartScore {
    /// Chamfer distance at [`EvalConfig::table_samples`] points.
    pub chamfer: f64,
    /// Chamfer distance at [`EvalConfig::dense_samples`] points.
    pub chamfer_dense: f64,
    /// Normal consistency at [`EvalConfig::dense_samples`] points (1 is perfect).
    pub normal_consistency: f64,
    /// Enclosed volume of the predicted mesh in the shape's frame (C's longest side 1).
    pub volume: f64,
}

/// Sampling floors of one object's ground truth: each mesh against an independent resampling
/// of itself, with the seeds the predictions are scored with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Floors {
    /// C's floor at the table's sample count.
    pub complete: f64,
    /// R's floor at the table's sample count.
    pub restoration: f64,
    /// C's floor at the dense sample count.
    pub complete_dense: f64,
    /// R's floor at the dense sample count.
    pub restoration_dense: f64,
    /// C's normal consistency against its resampling at the dense count, what the perfect
    /// prediction scores (below 1: nearest samples' normals differ a little).
    pub complete_normals: f64,
    /// R's normal consistency against its resampling at the dense count.
    pub restoration_normals: f64,
    /// The true C's enclosed volume in the shape's frame.
    pub complete_volume: f64,
    /// The true R's enclosed volume in the shape's frame.
    pub restoration_volume: f64,
}

/// How a method fared on an object.
#[derive(Debug, Clone, PartialEq)]
pub enum RowStatus {
    /// Both parts were predicted and scored.
    Ok,
    /// The restore failed, or a part came out empty or unscorable; the scores that could be
    /// computed are kept.
    Failed(String),
    /// The method did not run (no model given, an unusable model, or an object that could not
    /// be made).
    Skipped(String),
}

impl RowStatus {
    /// "ok", "failed" or "skipped".
    pub fn name(&self) -> &'static str {
        match self {
            Self::Ok => "ok",
            Self::Failed(_) => "failed",
            Self::Skipped(_) => "skipped",
        }
    }

    /// Why it failed or was skipped (empty for ok).
    pub fn reason(&self) -> &str {
        match self {
            Self::Ok => "",
            Self::Failed(reason) | Self::Skipped(reason) => reason,
        }
    }
}

/// One object and one method: the unit of the CSV.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectRow {
    /// The data set.
    pub dataset: EvalDataset,
    /// The class.
    pub class: ShapeClass,
    /// Index among the class's test objects.
    pub index: usize,
    /// Seed of the shape.
    pub shape_seed: u64,
    /// Seed of the fracture.
    pub fracture_seed: u64,
    /// vol(R) / vol(C); NaN when the object could not be made.
    pub removed_fraction: f64,
    /// Share of the true C's surface outside the model domain in F's frame
    /// ([`TestObject::complete_beyond_domain`]); NaN when the object could not be made.
    pub complete_beyond_domain: f64,
    /// The method's label.
    pub method: String,
    /// How it went.
    pub status: RowStatus,
    /// Scores of the predicted complete shape.
    pub complete: Option<PartScore>,
    /// Scores of the predicted restoration.
    pub restoration: Option<PartScore>,
    /// How the predicted restoration joins F ([`join_report`]), when there is one.
    pub join: Option<JoinReport>,
    /// The object's sampling floors (`None` when the object could not be made).
    pub floors: Option<Floors>,
    /// The frame-edge report of the prediction (default when nothing was predicted).
    pub frame_edge: FrameEdge,
    /// What the prediction's test-time training did (`None` without one).
    pub ttt: Option<TttRun>,
    /// Wall-clock seconds of the restore, extraction included (for two methods sharing one
    /// latent fit, each is charged the fit, as if it had run alone).
    pub seconds: f64,
}

/// Where an evaluation stands, for a progress bar.
#[derive(Debug, Clone, Copy)]
pub struct EvalProgress<'a> {
    /// Objects finished (all methods run and scored), over all classes and data sets.
    pub objects_done: usize,
    /// Objects in the whole evaluation.
    pub objects_total: usize,
    /// The data set of the current object.
    pub dataset: EvalDataset,
    /// The class of the current object.
    pub class: ShapeClass,
    /// Index of the current object among its class's.
    pub object: usize,
    /// What is happening.
    pub stage: EvalStage<'a>,
}

/// The step an evaluation is at.
#[derive(Debug, Clone, Copy)]
pub enum EvalStage<'a> {
    /// Generating and fracturing the test object.
    Preparing,
    /// A restore runs; `methods` names the method(s) it serves.
    Restoring {
        /// The label(s) of the method(s) served by this restore.
        methods: &'a str,
        /// The restore's own progress.
        progress: &'a Progress,
    },
    /// Measuring a method's prediction.
    Scoring {
        /// The method's label.
        method: &'a str,
    },
    /// Every method has been run and scored on the object.
    ObjectDone,
}

/// Progress callback of [`evaluate`]; returning `false` cancels the evaluation.
pub type EvalProgressFn<'a> = dyn FnMut(&EvalProgress<'_>) -> bool + 'a;

/// What an evaluation found.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalReport {
    /// The configuration it ran with.
    pub config: EvalConfig,
    /// Per method: its label and what it ran, one line per class (model file, options).
    pub methods: Vec<(String, String)>,
    /// One row per object and method, in the order data set, class, object, method.
    pub rows: Vec<ObjectRow>,
}

/// Runs every method on every test object and scores the predictions (see the module docs).
///
/// Model files are loaded once per class. Errors that concern one method or one object become
/// rows; only an invalid configuration or a cancel ends the evaluation early.
pub fn evaluate(
    config: &EvalConfig,
    methods: &mut [EvalMethod],
    progress: &mut EvalProgressFn<'_>,
) -> Result<EvalReport, EvalError> {
    config.validate()?;
    if methods.is_empty() {
        return Err(EvalError::InvalidConfig("no method to evaluate".into()));
    }
    for method in methods.iter() {
        method.validate()?;
    }
    let labels: Vec<String> = methods.iter().map(|m| m.label.clone()).collect();
    for (i, label) in labels.iter().enumerate() {
        if labels[..i].contains(label) {
            return Err(EvalError::InvalidConfig(format!(
                "two methods are labelled {label:?}"
            )));
        }
    }
    let mut rows = Vec::new();
    let objects_total: usize = config.datasets.len()
        * config
            .classes
            .iter()
            .map(|&c| config.objects_of(c))
            .sum::<usize>();
    let mut objects_done = 0;
    let seeds = config.test_seeds();
    let mut descriptions: Vec<Vec<String>> = vec![Vec::new(); methods.len()];
    for &class in &config.classes {
        let mut prepared = methods::prepare(methods, class, &seeds);
        for (lines, description) in descriptions.iter_mut().zip(prepared.descriptions()) {
            lines.push(format!("{class}: {description}"));
        }
        for &dataset in &config.datasets {
            for index in 0..config.objects_of(class) {
                let mut report = |stage: EvalStage<'_>| {
                    progress(&EvalProgress {
                        objects_done,
                        objects_total,
                        dataset,
                        class,
                        object: index,
                        stage,
                    })
                };
                if !report(EvalStage::Preparing) {
                    return Err(EvalError::Cancelled);
                }
                let object = config.make_object(dataset, class, index);
                let object_rows = match object {
                    Ok(object) => evaluate_object(
                        config,
                        &object,
                        methods,
                        &mut prepared,
                        &labels,
                        &mut report,
                    )?,
                    Err(error) => {
                        let shape_seed = test_shape_seed(config.base_seed, index);
                        labels
                            .iter()
                            .map(|label| ObjectRow {
                                dataset,
                                class,
                                index,
                                shape_seed,
                                fracture_seed: fracture_seed(shape_seed),
                                removed_fraction: f64::NAN,
                                complete_beyond_domain: f64::NAN,
                                method: label.clone(),
                                status: RowStatus::Skipped(format!(
                                    "the test object could not be made: {error}"
                                )),
                                complete: None,
                                restoration: None,
                                join: None,
                                floors: None,
                                frame_edge: FrameEdge::default(),
                                ttt: None,
                                seconds: 0.0,
                            })
                            .collect()
                    }
                };
                rows.extend(object_rows);
                objects_done += 1;
                let finished = progress(&EvalProgress {
                    objects_done,
                    objects_total,
                    dataset,
                    class,
                    object: index,
                    stage: EvalStage::ObjectDone,
                });
                if !finished {
                    return Err(EvalError::Cancelled);
                }
            }
        }
    }
    Ok(EvalReport {
        config: config.clone(),
        methods: labels
            .into_iter()
            .zip(descriptions)
            .map(|(label, lines)| (label, lines.join("\n")))
            .collect(),
        rows,
    })
}

/// Runs and scores every method on one object.
fn evaluate_object(
    config: &EvalConfig,
    object: &TestObject,
    methods: &mut [EvalMethod],
    prepared: &mut methods::PreparedMethods,
    labels: &[String],
    report: &mut dyn FnMut(EvalStage<'_>) -> bool,
) -> Result<Vec<ObjectRow>, EvalError> {
    let seeds = MetricSeeds::of(config.metric_seed, object);
    let [complete, restoration, complete_dense, restoration_dense] = [
        (
            &object.meshes.complete,
            config.table_samples,
            seeds.complete,
        ),
        (
            &object.meshes.restoration,
            config.table_samples,
            seeds.restoration,
        ),
        (
            &object.meshes.complete,
            config.dense_samples,
            seeds.complete_dense,
        ),
        (
            &object.meshes.restoration,
            config.dense_samples,
            seeds.restoration_dense,
        ),
    ]
    .map(|(truth, samples, seed)| floor(truth, samples, seed));
    let floors = Floors {
        complete: complete.0,
        restoration: restoration.0,
        complete_dense: complete_dense.0,
        restoration_dense: restoration_dense.0,
        complete_normals: complete_dense.1,
        restoration_normals: restoration_dense.1,
        complete_volume: object.meshes.complete.volume(),
        restoration_volume: object.meshes.restoration.volume(),
    };
    let beyond_domain = object.complete_beyond_domain();
    let outcomes = prepared.run(methods, &object.meshes.fractured, report)?;
    if let Some(root) = &config.save_meshes {
        save_object(root, object, labels, &outcomes)?;
    }
    let mut rows = Vec::with_capacity(labels.len());
    for (label, outcome) in labels.iter().zip(outcomes) {
        if !report(EvalStage::Scoring { method: label }) {
            return Err(EvalError::Cancelled);
        }
        let mut row = ObjectRow {
            dataset: object.dataset,
            class: object.class,
            index: object.index,
            shape_seed: object.shape_seed,
            fracture_seed: object.fracture_seed,
            removed_fraction: object.removed_fraction,
            complete_beyond_domain: beyond_domain,
            method: label.clone(),
            status: RowStatus::Ok,
            complete: None,
            restoration: None,
            join: None,
            floors: Some(floors),
            frame_edge: FrameEdge::default(),
            ttt: None,
            seconds: 0.0,
        };
        match outcome {
            methods::Outcome::Skipped(reason) => row.status = RowStatus::Skipped(reason),
            methods::Outcome::Failed { error, seconds } => {
                row.status = RowStatus::Failed(error.to_string());
                row.seconds = seconds;
            }
            methods::Outcome::Predicted {
                prediction,
                seconds,
            } => {
                row.seconds = seconds;
                row.frame_edge = prediction.frame_edge;
                row.ttt = prediction.ttt;
                let mut problems = Vec::new();
                row.complete = score_part(
                    "complete",
                    &prediction.complete,
                    &object.meshes.complete,
                    config,
                    [seeds.complete, seeds.complete_dense],
                    &mut problems,
                );
                row.restoration = score_part(
                    "restoration",
                    &prediction.restoration,
                    &object.meshes.restoration,
                    config,
                    [seeds.restoration, seeds.restoration_dense],
                    &mut problems,
                );
                if let Ok(restoration) = &prediction.restoration {
                    row.join = join_report(
                        restoration,
                        &object.meshes.fractured,
                        &object.meshes.restoration,
                        JOIN_SAMPLES,
                        seeds.restoration,
                    )
                    .ok();
                }
                if !problems.is_empty() {
                    row.status = RowStatus::Failed(problems.join("; "));
                }
            }
        }
        rows.push(row);
    }
    Ok(rows)
}

/// Writes one object's meshes and pictures to `root/<dataset>-<class>-<index>/`: `fractured.stl`,
/// `complete.stl` and `restoration.stl` (the truth), and per method that predicted, its
/// `<method>-complete.stl` and `<method>-restoration.stl` (method labels made file-safe) and
/// `<method>.png` ([`crate::render::render_restoration_png`]: F grey, its restoration coloured),
/// beside `truth.png`, so a table's numbers can be looked at.
fn save_object(
    root: &Path,
    object: &TestObject,
    labels: &[String],
    outcomes: &[methods::Outcome],
) -> Result<(), EvalError> {
    let dir = root.join(format!(
        "{}-{}-{:02}",
        object.dataset.key(),
        object.class.name(),
        object.index
    ));
    std::fs::create_dir_all(&dir).map_err(|source| EvalError::Io {
        path: dir.clone(),
        source,
    })?;
    let write = |mesh: &Mesh, name: &str| -> Result<(), EvalError> {
        let path = dir.join(name);
        write_mesh(mesh, &path, Some(MeshFormat::Stl)).map_err(|e| EvalError::Io {
            path,
            source: std::io::Error::other(e.to_string()),
        })
    };
    let picture = |restoration: &Mesh, name: &str| -> Result<(), EvalError> {
        let path = dir.join(name);
        crate::render::render_restoration_png(
            &object.meshes.fractured,
            restoration,
            UpAxis::Y,
            SAVED_PICTURE_SIZE,
            SAVED_PICTURE_SIZE,
            &path,
        )?;
        Ok(())
    };
    write(&object.meshes.fractured, "fractured.stl")?;
    write(&object.meshes.complete, "complete.stl")?;
    write(&object.meshes.restoration, "restoration.stl")?;
    picture(&object.meshes.restoration, "truth.png")?;
    for (label, outcome) in labels.iter().zip(outcomes) {
        let methods::Outcome::Predicted { prediction, .. } = outcome else {
            continue;
        };
        let slug: String = label
            .chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || c == '.' {
                    c
                } else {
                    '-'
                }
            })
            .collect();
        if let Ok(complete) = &prediction.complete {
            write(complete, &format!("{slug}-complete.stl"))?;
        }
        if let Ok(restoration) = &prediction.restoration {
            write(restoration, &format!("{slug}-restoration.stl"))?;
            picture(restoration, &format!("{slug}.png"))?;
        }
    }
    Ok(())
}

/// Width and height of the pictures [`save_object`] draws.
const SAVED_PICTURE_SIZE: u32 = 600;

/// Scores a predicted part, or records why it cannot be scored.
fn score_part(
    part: &str,
    predicted: &Result<Mesh, JobError>,
    truth: &Mesh,
    config: &EvalConfig,
    [seed, dense_seed]: [u64; 2],
    problems: &mut Vec<String>,
) -> Option<PartScore> {
    let mesh = match predicted {
        Ok(mesh) => mesh,
        Err(error) => {
            problems.push(format!("{part}: {error}"));
            return None;
        }
    };
    let scored = chamfer(mesh, truth, config.table_samples, seed).and_then(|table| {
        chamfer(mesh, truth, config.dense_samples, dense_seed).map(|dense| PartScore {
            chamfer: table.chamfer,
            chamfer_dense: dense.chamfer,
            normal_consistency: dense.normal_consistency,
            volume: mesh.volume(),
        })
    });
    match scored {
        Ok(score) if score.chamfer.is_finite() && score.chamfer_dense.is_finite() => Some(score),
        Ok(_) => {
            problems.push(format!("{part}: the Chamfer distance is not finite"));
            None
        }
        Err(error) => {
            problems.push(format!("{part}: {error}"));
            None
        }
    }
}

/// Chamfer distance and normal consistency of `truth` against itself with the seeds its
/// predictions are scored with; NaN for a mesh that cannot be sampled.
fn floor(truth: &Mesh, samples: usize, seed: u64) -> (f64, f64) {
    chamfer(truth, truth, samples, seed)
        .map_or((f64::NAN, f64::NAN), |r| (r.chamfer, r.normal_consistency))
}

/// The four metric seeds of an object: the same for every method, so all are scored against the
/// same ground-truth samples.
struct MetricSeeds {
    complete: u64,
    restoration: u64,
    complete_dense: u64,
    restoration_dense: u64,
}

impl MetricSeeds {
    fn of(metric_seed: u64, object: &TestObject) -> Self {
        let dataset = match object.dataset {
            EvalDataset::One => 1,
            EvalDataset::Two => 2,
        };
        let class = ShapeClass::ALL
            .iter()
            .position(|&c| c == object.class)
            .unwrap_or(ShapeClass::ALL.len()) as u64;
        // Test shape seeds stay below 2³⁵ (see `EvalConfig::validate`), so the data set and the
        // class, in the top bits, keep every object's key distinct.
        let object_key = object.shape_seed ^ (dataset << 62) ^ (class << 58);
        let base = mix_seed(mix_seed(metric_seed, METRIC_SEED_STREAM), object_key);
        Self {
            complete: mix_seed(base, 0),
            restoration: mix_seed(base, 1),
            complete_dense: mix_seed(base, 2),
            restoration_dense: mix_seed(base, 3),
        }
    }
}

/// Restore options with test-time training switched off.
fn without_ttt(options: &RestoreOptions) -> RestoreOptions {
    RestoreOptions {
        ttt_iterations: 0,
        ..options.clone()
    }
}
