//! The methods under evaluation: model files with restore options, or custom restorers; and how
//! they are run on one object (two methods on one model share a latent fit).

use std::collections::HashMap;
use std::path::PathBuf;
use std::time::Instant;

use burn::tensor::Device;

use super::baseline::baseline_restoration;
use super::{EvalError, FrameEdge, Prediction, Restorer, without_ttt};
use shapemend::data::shapes::ShapeClass;
use shapemend::geometry::{Mesh, UpAxis};
use shapemend::model::decoder::Part;
use shapemend::model::file::ModelFile;
use shapemend::restore::job::{JobError, Progress, RestoreJob, RestoreOptions};
use shapemend::restore::join::JoinConfig;

/// Replaced by the class name in a model path pattern (`models/{class}.smm`).
pub const CLASS_PLACEHOLDER: &str = "{class}";

/// How a model file's networks turn F into C and R.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ModelKind {
    /// A model without break network (DeepSDF-style): the latent fit explains F with the complete
    /// network alone; R is the extracted C minus F.
    Baseline,
    /// A model with both networks: C and R are extracted from o_C and o_R.
    Networks,
}

/// A method given by a model file per class and restore options.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelMethod {
    /// How the model is used.
    pub kind: ModelKind,
    /// Path of the model file; [`CLASS_PLACEHOLDER`] is replaced by the class name.
    pub model: String,
    /// Restore settings. The evaluation overrides the up axis (test shapes are Y-up) and the
    /// clearance (0: the extracted surface is what is scored).
    pub options: RestoreOptions,
    /// A model file per class, trained for large breaks in a larger frame, that restores the
    /// object again when the method's restoration reaches the edge of its model's frame (as
    /// `restore --large-break-model` does); [`CLASS_PLACEHOLDER`] is replaced by the class
    /// name, and a class without such a file has no second restore.
    pub large_break_model: Option<String>,
}

impl ModelMethod {
    /// The model file of `class`.
    pub fn path_for(&self, class: ShapeClass) -> PathBuf {
        PathBuf::from(self.model.replace(CLASS_PLACEHOLDER, class.name()))
    }

    /// The large-break model file of `class`, where one is given and exists.
    fn large_break_path_for(&self, class: ShapeClass) -> Option<PathBuf> {
        let pattern = self.large_break_model.as_deref()?;
        let path = PathBuf::from(pattern.replace(CLASS_PLACEHOLDER, class.name()));
        path.exists().then_some(path)
    }

    /// The options a restore with `file` runs with (its recommendations filled in).
    fn effective_options(&self, file: &ModelFile) -> RestoreOptions {
        let options = RestoreOptions {
            up_axis: UpAxis::Y,
            clearance: 0.0,
            ..self
                .options
                .for_model(&file.header().restore_defaults, file.frame_side())
        };
        match self.kind {
            ModelKind::Baseline => without_ttt(&options),
            ModelKind::Networks => options,
        }
    }
}

/// Where a method's predictions come from.
pub enum MethodSource {
    /// A model file per class.
    Model(ModelMethod),
    /// Not available; every row of the method is skipped with this reason.
    Absent(String),
    /// Another restorer (the tests plug in their own; no command does).
    #[cfg_attr(not(test), allow(dead_code))]
    Custom(Box<dyn Restorer>),
}

impl std::fmt::Debug for MethodSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Model(method) => f.debug_tuple("Model").field(method).finish(),
            Self::Absent(reason) => f.debug_tuple("Absent").field(reason).finish(),
            Self::Custom(_) => f.write_str("Custom(..)"),
        }
    }
}

/// A method of the comparison: a label for the tables and where its predictions come from.
#[derive(Debug)]
pub struct EvalMethod {
    /// Name in tables, CSV and legends (unique within an evaluation).
    pub label: String,
    /// Its predictions' source.
    pub source: MethodSource,
}

impl EvalMethod {
    /// Label of the DeepSDF-style baseline.
    pub const BASELINE: &'static str = "DeepSDF-style";
    /// Label of DeepMend.
    pub const DEEPMEND: &'static str = "DeepMend";
    /// Label of our method without test-time training.
    pub const OURS_WITHOUT_TTT: &'static str = "ours w/o TTT";
    /// Label of our method with test-time training.
    pub const OURS_WITH_TTT: &'static str = "ours w/ TTT";

    /// (a) The DeepSDF-style baseline: `model` has no break network; never test-time trained.
    pub fn deepsdf_baseline(model: Option<&str>, options: &RestoreOptions) -> Self {
        Self::from_model(Self::BASELINE, ModelKind::Baseline, model, options)
    }

    /// (b) DeepMend: a `deepmend`-preset model, restored without test-time training.
    pub fn deepmend(model: Option<&str>, options: &RestoreOptions) -> Self {
        Self::from_model(
            Self::DEEPMEND,
            ModelKind::Networks,
            model,
            &without_ttt(options),
        )
    }

    /// (c) Ours without test-time training.
    pub fn ours_without_ttt(model: Option<&str>, options: &RestoreOptions) -> Self {
        Self::from_model(
            Self::OURS_WITHOUT_TTT,
            ModelKind::Networks,
            model,
            &without_ttt(options),
        )
    }

    /// (d) Ours with test-time training; absent when `options` asks for no steps, since it
    /// would only repeat (c).
    pub fn ours_with_ttt(model: Option<&str>, options: &RestoreOptions) -> Self {
        if model.is_some() && options.ttt_iterations == 0 {
            return Self {
                label: Self::OURS_WITH_TTT.into(),
                source: MethodSource::Absent("the options ask for 0 test-time steps".into()),
            };
        }
        Self::from_model(Self::OURS_WITH_TTT, ModelKind::Networks, model, options)
    }

    /// The paper's four methods, (a)–(d), each present where its model pattern is given; (c)
    /// and (d) use the same model, `ours`.
    pub fn standard(
        baseline: Option<&str>,
        deepmend: Option<&str>,
        ours: Option<&str>,
        options: &RestoreOptions,
    ) -> Vec<Self> {
        vec![
            Self::deepsdf_baseline(baseline, options),
            Self::deepmend(deepmend, options),
            Self::ours_without_ttt(ours, options),
            Self::ours_with_ttt(ours, options),
        ]
    }

    /// (c) and (d) again under the labels `"<label>, <variant>"`, with `options` that differ
    /// from theirs only in the join: they share (c) and (d)'s latent fit and test-time training,
    /// so a join is compared on the very same networks at the cost of its extractions.
    pub fn ours_variant(variant: &str, model: Option<&str>, options: &RestoreOptions) -> Vec<Self> {
        let mut methods = vec![
            Self::ours_without_ttt(model, options),
            Self::ours_with_ttt(model, options),
        ];
        for method in &mut methods {
            method.label = format!("{}, {variant}", method.label);
        }
        methods
    }

    /// The same method with a large-break model per class (see
    /// [`ModelMethod::large_break_model`]); methods without a break network are unchanged.
    pub fn with_large_break_model(mut self, pattern: &str) -> Self {
        if let MethodSource::Model(spec) = &mut self.source
            && spec.kind == ModelKind::Networks
        {
            spec.large_break_model = Some(pattern.to_string());
        }
        self
    }

    /// A method whose predictions come from `restorer`.
    #[cfg_attr(not(test), allow(dead_code))]
    pub fn custom(label: impl Into<String>, restorer: Box<dyn Restorer>) -> Self {
        Self {
            label: label.into(),
            source: MethodSource::Custom(restorer),
        }
    }

    fn from_model(
        label: &str,
        kind: ModelKind,
        model: Option<&str>,
        options: &RestoreOptions,
    ) -> Self {
        let source = match model {
            Some(model) => MethodSource::Model(ModelMethod {
                kind,
                model: model.to_string(),
                options: options.clone(),
                large_break_model: None,
            }),
            None => MethodSource::Absent("no model file given".into()),
        };
        Self {
            label: label.to_string(),
            source,
        }
    }

    /// Checks the label.
    pub(super) fn validate(&self) -> Result<(), EvalError> {
        if self.label.trim().is_empty() {
            return Err(EvalError::InvalidConfig(
                "a method has an empty label".into(),
            ));
        }
        Ok(())
    }
}

/// What became of one method on one object.
pub(super) enum Outcome {
    /// The method did not run.
    Skipped(String),
    /// The restore failed before anything could be extracted.
    Failed { error: JobError, seconds: f64 },
    /// Meshes (or per-part errors) to score.
    Predicted {
        prediction: Prediction,
        seconds: f64,
    },
}

/// How each method runs for one class.
enum Entry {
    Skipped(String),
    Custom,
    Model { group: usize },
}

/// Methods that run in one restore job: the same model file and options up to the number of
/// test-time steps and the join (which only the extraction reads); the trained members share
/// one test-time training, so they ask for the same number of steps.
struct Group {
    model: usize,
    kind: ModelKind,
    /// Options of the job; `ttt_iterations` is the trained members' (0 without one).
    options: RestoreOptions,
    /// The large-break model and the options of its job, for the members whose restoration
    /// reaches the edge of the model's frame.
    large_break: Option<(usize, RestoreOptions)>,
    /// Each member's join for the large-break model: its method's settings with the large-break
    /// file's recommendations (a skin cut left to the model is that file's, not the first's).
    large_break_joins: Vec<(usize, JoinConfig)>,
    /// Untrained members and the join each extracts its restoration with.
    without_ttt: Vec<(usize, JoinConfig)>,
    /// Test-time trained members and their joins.
    with_ttt: Vec<(usize, JoinConfig)>,
    /// The members' labels, for progress reports.
    label: String,
}

/// The methods made ready for one class: model files loaded and checked, shared fits found.
pub(super) struct PreparedMethods {
    entries: Vec<Entry>,
    groups: Vec<Group>,
    models: Vec<ModelFile>,
    descriptions: Vec<String>,
}

/// Loads and checks every method's model for `class` (test shapes `test_seeds`).
pub(super) fn prepare(
    methods: &[EvalMethod],
    class: ShapeClass,
    test_seeds: &std::ops::Range<u64>,
) -> PreparedMethods {
    let device = Device::flex();
    let mut prepared = PreparedMethods {
        entries: Vec::with_capacity(methods.len()),
        groups: Vec::new(),
        models: Vec::new(),
        descriptions: Vec::with_capacity(methods.len()),
    };
    let mut loaded: HashMap<PathBuf, Result<usize, String>> = HashMap::new();
    let mut load = |models: &mut Vec<ModelFile>, path: &PathBuf| {
        loaded
            .entry(path.clone())
            .or_insert_with(|| match ModelFile::load(path, &device) {
                Ok(file) => {
                    models.push(file);
                    Ok(models.len() - 1)
                }
                Err(error) => Err(format!("model file {}: {error}", path.display())),
            })
            .clone()
    };
    for (index, method) in methods.iter().enumerate() {
        let (entry, description) = match &method.source {
            MethodSource::Absent(reason) => {
                (Entry::Skipped(reason.clone()), format!("absent ({reason})"))
            }
            MethodSource::Custom(_) => (Entry::Custom, "custom restorer".to_string()),
            MethodSource::Model(spec) => {
                let path = spec.path_for(class);
                let large_break_path = spec.large_break_path_for(class);
                let mut usable = |path: &PathBuf| {
                    load(&mut prepared.models, path).and_then(|m| {
                        check_model(&prepared.models[m], spec.kind, class, test_seeds).map(|()| m)
                    })
                };
                let models = usable(&path).and_then(|model| {
                    let large_break = large_break_path
                        .as_ref()
                        .map(|large| {
                            usable(large).map_err(|reason| {
                                format!("large-break model {}: {reason}", large.display())
                            })
                        })
                        .transpose()?;
                    Ok((model, large_break))
                });
                match models {
                    Err(reason) => (
                        Entry::Skipped(reason.clone()),
                        format!("{} (skipped: {reason})", path.display()),
                    ),
                    Ok((model, large_break)) => {
                        let mut description = describe(&path, &prepared.models[model], spec);
                        if let (Some(large), Some(_)) = (&large_break_path, large_break) {
                            description.push_str(&format!(
                                "; restored again with {} where the prediction reaches the edge \
                                 of the model's frame",
                                large.display()
                            ));
                        }
                        let group =
                            prepared.join_group(index, &method.label, model, large_break, spec);
                        (Entry::Model { group }, description)
                    }
                }
            }
        };
        prepared.entries.push(entry);
        prepared.descriptions.push(description);
    }
    prepared
}

/// Why a model cannot serve as `kind` for `class`, if it cannot.
fn check_model(
    file: &ModelFile,
    kind: ModelKind,
    class: ShapeClass,
    test_seeds: &std::ops::Range<u64>,
) -> Result<(), String> {
    let header = file.header();
    let has_break = header.architecture.break_.is_some();
    match (kind, has_break) {
        (ModelKind::Baseline, true) => {
            return Err(
                "the DeepSDF-style baseline needs a model without a break network".to_string(),
            );
        }
        (ModelKind::Networks, false) => {
            return Err("this method needs a model with a break network".to_string());
        }
        _ => {}
    }
    if header.class_name != class.name() {
        return Err(format!(
            "the model was trained for class {:?}, not {class}",
            header.class_name
        ));
    }
    let first = header.training.seed;
    let end = first.saturating_add(header.training.shapes as u64);
    if first < test_seeds.end && test_seeds.start < end {
        return Err(format!(
            "the model's training shapes (seeds {first}..{end}) overlap the test shapes \
             (seeds {}..{})",
            test_seeds.start, test_seeds.end
        ));
    }
    Ok(())
}

/// One line on what a method runs: the model and the options that matter for the numbers.
fn describe(path: &std::path::Path, file: &ModelFile, spec: &ModelMethod) -> String {
    let header = file.header();
    let options = spec.effective_options(file);
    format!(
        "{} ({} parameters, {}, trained {} epochs on {} shapes); fit {} iterations at rate {}, \
         test-time training {} steps at peak rate {}, α {}, {} points per step, {} samples of \
         F, grid {}, seed {}, skin cut {}",
        path.display(),
        header.parameter_count,
        if header.architecture.break_.is_some() {
            "with break network"
        } else {
            "no break network"
        },
        header.training.epochs,
        header.training.shapes,
        options.infer_iterations,
        options.infer_learning_rate,
        options.ttt_iterations,
        options.ttt_learning_rate,
        options.ttt_alpha,
        options.points_per_iteration,
        options.sample_count,
        options.grid_resolution,
        options.seed,
        options
            .join
            .skin_depth
            .depth()
            .map_or_else(|| "none".to_string(), |d| d.to_string()),
    )
}

impl PreparedMethods {
    /// The description of every method, in method order.
    pub(super) fn descriptions(&self) -> &[String] {
        &self.descriptions
    }

    /// Puts method `index` into a job with other methods it can share a latent fit with, or a
    /// new one; returns the group.
    fn join_group(
        &mut self,
        index: usize,
        label: &str,
        model: usize,
        large_break: Option<usize>,
        spec: &ModelMethod,
    ) -> usize {
        let options = spec.effective_options(&self.models[model]);
        let large_break_options =
            large_break.map(|large| (large, spec.effective_options(&self.models[large])));
        let trains = options.ttt_iterations > 0;
        let shareable = |group: &Group| {
            group.kind == ModelKind::Networks
                && spec.kind == ModelKind::Networks
                && group.model == model
                && group.large_break.as_ref().map(|(large, _)| *large) == large_break
                && fit_and_training(&group.options) == fit_and_training(&options)
                && !(trains
                    && !group.with_ttt.is_empty()
                    && group.options.ttt_iterations != options.ttt_iterations)
        };
        let found = self.groups.iter().position(shareable);
        let group = match found {
            Some(group) => group,
            None => {
                self.groups.push(Group {
                    model,
                    kind: spec.kind,
                    options: without_ttt(&options),
                    large_break: large_break_options
                        .as_ref()
                        .map(|(large, options)| (*large, without_ttt(options))),
                    large_break_joins: Vec::new(),
                    without_ttt: Vec::new(),
                    with_ttt: Vec::new(),
                    label: String::new(),
                });
                self.groups.len() - 1
            }
        };
        let entry = &mut self.groups[group];
        let join = options.join;
        if let Some((_, large_options)) = &large_break_options {
            entry.large_break_joins.push((index, large_options.join));
        }
        if trains {
            entry.with_ttt.push((index, join));
            entry.options = options;
            entry.large_break = large_break_options;
        } else {
            entry.without_ttt.push((index, join));
        }
        if !entry.label.is_empty() {
            entry.label.push_str(" + ");
        }
        entry.label.push_str(label);
        group
    }

    /// Runs every method on `fractured`; one outcome per method, in method order. Fails only
    /// when `report` asks to stop.
    pub(super) fn run(
        &mut self,
        methods: &mut [EvalMethod],
        fractured: &Mesh,
        report: &mut dyn FnMut(super::EvalStage<'_>) -> bool,
    ) -> Result<Vec<Outcome>, EvalError> {
        let mut outcomes: Vec<Option<Outcome>> = (0..methods.len()).map(|_| None).collect();
        let mut cancelled = false;
        for index in 0..methods.len() {
            if outcomes[index].is_some() {
                continue;
            }
            match &self.entries[index] {
                Entry::Skipped(reason) => outcomes[index] = Some(Outcome::Skipped(reason.clone())),
                Entry::Custom => {
                    let MethodSource::Custom(restorer) = &mut methods[index].source else {
                        unreachable!("custom entries are made from custom sources");
                    };
                    let label = methods[index].label.as_str();
                    let started = Instant::now();
                    let result = restorer.restore(fractured, &mut |p: &Progress| {
                        let go_on = report(super::EvalStage::Restoring {
                            methods: label,
                            progress: p,
                        });
                        cancelled |= !go_on;
                        go_on
                    });
                    let seconds = started.elapsed().as_secs_f64();
                    outcomes[index] = Some(match result {
                        Ok(prediction) => Outcome::Predicted {
                            prediction,
                            seconds,
                        },
                        Err(error) => Outcome::Failed { error, seconds },
                    });
                }
                &Entry::Model { group } => {
                    let group = &self.groups[group];
                    let results = run_group(group, &self.models, fractured, &mut |p: &Progress| {
                        let go_on = report(super::EvalStage::Restoring {
                            methods: &group.label,
                            progress: p,
                        });
                        cancelled |= !go_on;
                        go_on
                    });
                    for (member, outcome) in results {
                        outcomes[member] = Some(outcome);
                    }
                }
            }
            if cancelled {
                return Err(EvalError::Cancelled);
            }
        }
        Ok(outcomes
            .into_iter()
            .map(|o| o.unwrap_or_else(|| Outcome::Skipped("not run".into())))
            .collect())
    }
}

/// The options that decide the latent fit and the test-time training's start: all but the
/// number of test-time steps and the join.
fn fit_and_training(options: &RestoreOptions) -> RestoreOptions {
    RestoreOptions {
        join: JoinConfig::default(),
        ..without_ttt(options)
    }
}

/// One restore job serving every member of `group`: the latent fit once, the untrained
/// members' meshes, then test-time training once and the trained members' meshes; then, where
/// the group has a large-break model, one more job with it for the members whose restoration
/// reached the edge of the frame ([`restore_large_breaks`]).
fn run_group(
    group: &Group,
    models: &[ModelFile],
    fractured: &Mesh,
    progress: &mut dyn FnMut(&Progress) -> bool,
) -> Vec<(usize, Outcome)> {
    let outcomes = run_job(group, &models[group.model], fractured, progress);
    match &group.large_break {
        Some(large_break) => {
            restore_large_breaks(group, large_break, outcomes, models, fractured, progress)
        }
        None => outcomes,
    }
}

/// Restores the members of `group` whose prediction reached the edge of its model's frame again
/// with the large-break model (one job, as [`run_job`]) and takes that prediction, charged
/// both restores' time; where the second restore fails, the first prediction stays.
fn restore_large_breaks(
    group: &Group,
    (large_break, options): &(usize, RestoreOptions),
    mut outcomes: Vec<(usize, Outcome)>,
    models: &[ModelFile],
    fractured: &Mesh,
    progress: &mut dyn FnMut(&Progress) -> bool,
) -> Vec<(usize, Outcome)> {
    let reached = |member: usize| {
        outcomes.iter().any(|(m, outcome)| {
            *m == member
                && matches!(outcome, Outcome::Predicted { prediction, .. } if prediction.frame_edge.reached)
        })
    };
    let large_join = |member: usize, first: JoinConfig| {
        group
            .large_break_joins
            .iter()
            .find(|(m, _)| *m == member)
            .map_or(first, |(_, join)| *join)
    };
    let pick = |members: &[(usize, JoinConfig)]| -> Vec<(usize, JoinConfig)> {
        members
            .iter()
            .filter(|&&(member, _)| reached(member))
            .map(|&(member, join)| (member, large_join(member, join)))
            .collect()
    };
    let (without, with) = (pick(&group.without_ttt), pick(&group.with_ttt));
    if without.is_empty() && with.is_empty() {
        return outcomes;
    }
    let again = Group {
        model: *large_break,
        kind: group.kind,
        options: if with.is_empty() {
            without_ttt(options)
        } else {
            options.clone()
        },
        large_break: None,
        large_break_joins: Vec::new(),
        without_ttt: without,
        with_ttt: with,
        label: format!("{} (large-break model)", group.label),
    };
    for (member, outcome) in run_job(&again, &models[*large_break], fractured, progress) {
        let Outcome::Predicted {
            mut prediction,
            seconds,
        } = outcome
        else {
            continue;
        };
        if prediction.restoration.is_err() {
            continue;
        }
        if let Some((_, slot)) = outcomes.iter_mut().find(|(m, _)| *m == member)
            && let Outcome::Predicted { seconds: first, .. } = slot
        {
            prediction.frame_edge = FrameEdge {
                reached: true,
                large_break_model: true,
            };
            *slot = Outcome::Predicted {
                prediction,
                seconds: seconds + *first,
            };
        }
    }
    outcomes
}

/// The restore job of [`run_group`] with `model`.
fn run_job(
    group: &Group,
    model: &ModelFile,
    fractured: &Mesh,
    progress: &mut dyn FnMut(&Progress) -> bool,
) -> Vec<(usize, Outcome)> {
    let members: Vec<usize> = group
        .without_ttt
        .iter()
        .chain(&group.with_ttt)
        .map(|&(member, _)| member)
        .collect();
    let started = Instant::now();
    let mut job = RestoreJob::new(model.decoder(), group.options.clone());
    let fitted = job
        .set_fractured_mesh(fractured)
        .and_then(|()| job.infer(progress));
    if let Err(error) = fitted {
        let seconds = started.elapsed().as_secs_f64();
        return members
            .into_iter()
            .map(|m| {
                let error = error.clone();
                (m, Outcome::Failed { error, seconds })
            })
            .collect();
    }
    let fit_time = started.elapsed();
    if group.kind == ModelKind::Baseline {
        let complete = job.extract(Part::Complete, progress);
        let restoration = match &complete {
            Ok(complete) => {
                baseline_restoration(complete, fractured, group.options.grid_resolution)
            }
            Err(error) => Err(error.clone()),
        };
        let prediction = Prediction {
            complete,
            restoration,
            frame_edge: FrameEdge::default(),
            ttt: None,
        };
        let seconds = started.elapsed().as_secs_f64();
        return members
            .into_iter()
            .map(|m| {
                let prediction = prediction.clone();
                (
                    m,
                    Outcome::Predicted {
                        prediction,
                        seconds,
                    },
                )
            })
            .collect();
    }
    let mut outcomes = extract_members(&mut job, &group.without_ttt, fit_time, progress);
    if !group.with_ttt.is_empty() {
        let tuned = Instant::now();
        match job.ttt(progress) {
            Ok(()) => {
                let trained = fit_time + tuned.elapsed();
                outcomes.extend(extract_members(
                    &mut job,
                    &group.with_ttt,
                    trained,
                    progress,
                ));
            }
            Err(error) => {
                let seconds = (fit_time + tuned.elapsed()).as_secs_f64();
                outcomes.extend(group.with_ttt.iter().map(|&(member, _)| {
                    let error = error.clone();
                    (member, Outcome::Failed { error, seconds })
                }));
            }
        }
    }
    outcomes
}

/// C once and R with each member's join from the job's current state; a member's time is
/// `before` plus its own extractions.
fn extract_members(
    job: &mut RestoreJob<'_>,
    members: &[(usize, JoinConfig)],
    before: std::time::Duration,
    progress: &mut dyn FnMut(&Progress) -> bool,
) -> Vec<(usize, Outcome)> {
    if members.is_empty() {
        return Vec::new();
    }
    let extracted = Instant::now();
    let complete = job.extract(Part::Complete, progress);
    let complete_time = extracted.elapsed();
    // Members with the same join share one extraction (and its time).
    let mut done: Vec<(
        JoinConfig,
        Result<Mesh, JobError>,
        bool,
        std::time::Duration,
    )> = Vec::new();
    members
        .iter()
        .map(|&(member, join)| {
            let index = match done.iter().position(|(j, ..)| *j == join) {
                Some(index) => index,
                None => {
                    let own = Instant::now();
                    let restoration = job
                        .set_join(join)
                        .and_then(|()| job.extract(Part::Restoration, progress));
                    let reached = job.reached_domain_edge();
                    done.push((join, restoration, reached, own.elapsed()));
                    done.len() - 1
                }
            };
            let (_, restoration, reached, own) = &done[index];
            let prediction = Prediction {
                complete: complete.clone(),
                restoration: restoration.clone(),
                frame_edge: FrameEdge {
                    reached: *reached,
                    large_break_model: false,
                },
                ttt: job.ttt_run(),
            };
            let seconds = (before + complete_time + *own).as_secs_f64();
            (
                member,
                Outcome::Predicted {
                    prediction,
                    seconds,
                },
            )
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::super::tests::{summary, temp_dir, with_skin_depth};
    use super::*;
    use shapemend::data::dataset::TEST_SEED_OFFSET;
    use shapemend::model::file::RestoreDefaults;
    use shapemend::train::test_support::trained_tiny;

    /// Writes the tiny model as `dir/name` recommending the skin cut `depth` (none for `None`).
    fn save(dir: &std::path::Path, name: &str, depth: Option<f32>) {
        let defaults = RestoreDefaults {
            join_skin_depth: depth,
            ..RestoreDefaults::default()
        };
        ModelFile::new(trained_tiny().0.clone(), "mug", 1.0, summary(7, 4))
            .with_restore_defaults(defaults)
            .unwrap()
            .save(dir.join(name))
            .unwrap();
    }

    #[test]
    fn a_large_break_restore_takes_the_large_break_files_own_skin_cut() {
        let dir = temp_dir("large-break-joins");
        save(&dir, "mug.smm", Some(0.15));
        save(&dir, "mug-large.smm", None);
        let ours = dir.join("{class}.smm").display().to_string();
        let large = dir.join("{class}-large.smm").display().to_string();
        let options = RestoreOptions::default();
        let explicit = with_skin_depth(&options, 0.05);
        let mut methods = EvalMethod::standard(None, None, Some(&ours), &options);
        methods.extend(EvalMethod::ours_variant(
            "skin 0.05",
            Some(&ours),
            &explicit,
        ));
        let methods: Vec<EvalMethod> = methods
            .into_iter()
            .map(|m| m.with_large_break_model(&large))
            .collect();
        let seeds = TEST_SEED_OFFSET..TEST_SEED_OFFSET + 10;
        let prepared = prepare(&methods, ShapeClass::Mug, &seeds);
        let [group] = prepared.groups.as_slice() else {
            panic!("one shared fit: {}", prepared.groups.len());
        };
        let first: Vec<Option<f32>> = (group.without_ttt.iter().chain(&group.with_ttt))
            .map(|(_, join)| join.skin_depth.depth())
            .collect();
        let mut again: Vec<(usize, Option<f32>)> = group
            .large_break_joins
            .iter()
            .map(|(member, join)| (*member, join.skin_depth.depth()))
            .collect();
        again.sort_by_key(|(member, _)| *member);
        // The first restore cuts at the first file's 0.15; the large-break file recommends no
        // cut; the variant's explicit 0.05 holds for both.
        assert_eq!(first, [Some(0.15), Some(0.05), Some(0.15), Some(0.05)]);
        let ours_members: Vec<usize> = methods
            .iter()
            .enumerate()
            .filter(|(_, m)| m.label.starts_with("ours"))
            .map(|(i, _)| i)
            .collect();
        let expected: Vec<(usize, Option<f32>)> = ours_members
            .iter()
            .map(|&i| (i, methods[i].label.ends_with("skin 0.05").then_some(0.05)))
            .collect();
        assert_eq!(again, expected);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
