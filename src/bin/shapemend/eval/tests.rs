use std::collections::VecDeque;
use std::path::{Path, PathBuf};

use burn::tensor::Device;
use glam::Vec3;

use super::baseline::difference_mesh;
use super::curves::step_curve;
use super::methods::MethodSource;
use super::report::Stats;
use super::*;
use shapemend::data::dataset::TEST_SEED_OFFSET;
use shapemend::model::decoder::ShapeDecoderConfig;
use shapemend::model::file::{LossSummary, ModelFile, TrainingSummary};
use shapemend::restore::job::Stage;
use shapemend::restore::join::{JoinConfig, SkinDepth};
use shapemend::train::test_support::{sphere_shapes, tiny_config, trained_tiny};
use shapemend::train::{TrainHooks, train};

/// A fresh, empty folder for one test.
pub(super) fn temp_dir(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("shapemend-eval-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The training summary of a test model trained on `shapes` shapes from `seed`.
pub(super) fn summary(seed: u64, shapes: usize) -> TrainingSummary {
    TrainingSummary {
        epochs: 150,
        seconds: 1.0,
        shapes,
        final_losses: LossSummary::default(),
        validation_cd: None,
        kept_epoch: 150,
        seed,
    }
}

/// Writes the tiny test model (with break network) as `dir/<name>.smm` for `class`.
fn save_tiny(dir: &Path, name: &str, class: &str, training: TrainingSummary) -> PathBuf {
    let (decoder, _) = trained_tiny();
    let path = dir.join(format!("{name}.smm"));
    ModelFile::new(decoder.clone(), class, 1.0, training)
        .save(&path)
        .unwrap();
    path
}

/// A tiny model without break network, trained on the same broken spheres.
fn save_tiny_baseline(dir: &Path, class: &str) -> PathBuf {
    let outcome = train(
        &sphere_shapes(),
        &ShapeDecoderConfig::tiny().without_break(),
        &tiny_config(80),
        &Device::flex(),
        TrainHooks::default(),
    )
    .unwrap();
    let path = dir.join(format!("baseline-{class}.smm"));
    ModelFile::new(outcome.decoder, class, 1.0, summary(7, 4))
        .save(&path)
        .unwrap();
    path
}

/// `options` with the join's skin cut at `depth` (a join variant's settings).
pub(super) fn with_skin_depth(options: &RestoreOptions, depth: f32) -> RestoreOptions {
    RestoreOptions {
        join: JoinConfig {
            skin_depth: SkinDepth::Depth(depth),
            ..options.join
        },
        ..options.clone()
    }
}

fn quick_config() -> EvalConfig {
    EvalConfig {
        classes: vec![ShapeClass::Mug],
        datasets: EvalDataset::ALL.to_vec(),
        objects_per_class: 1,
        base_seed: 3,
        fracture: FractureConfig {
            resolution: 40,
            volume_points: 8000,
            ..FractureConfig::DATASET_1
        },
        table_samples: DEFAULT_CHAMFER_SAMPLES,
        // Far fewer than the 30k of the tables: a dense estimate of a poor prediction costs
        // a k-d tree search far from the data per point.
        dense_samples: 12_000,
        metric_seed: 11,
        meshes: None,
        save_meshes: None,
    }
}

fn quick_options() -> RestoreOptions {
    RestoreOptions {
        seed: 5,
        infer_iterations: 40,
        ttt_iterations: 4,
        points_per_iteration: 512,
        grid_resolution: 33,
        sample_count: 6000,
        ..RestoreOptions::default()
    }
}

/// Returns the ground truth of the objects it is handed, in evaluation order, checking that it
/// is handed their fractured parts.
struct Oracle {
    objects: VecDeque<TestObject>,
}

impl Restorer for Oracle {
    fn restore(
        &mut self,
        fractured: &Mesh,
        _progress: &mut ProgressFn<'_>,
    ) -> Result<Prediction, JobError> {
        let object = self
            .objects
            .pop_front()
            .expect("more restores than objects");
        assert_eq!(fractured, &object.meshes.fractured);
        Ok(Prediction {
            complete: Ok(object.meshes.complete),
            restoration: Ok(object.meshes.restoration),
            frame_edge: FrameEdge::default(),
            ttt: None,
        })
    }
}

/// Predicts nothing: every part fails as an empty extraction would.
struct Empty;

impl Restorer for Empty {
    fn restore(&mut self, _: &Mesh, _: &mut ProgressFn<'_>) -> Result<Prediction, JobError> {
        Ok(Prediction {
            complete: Err(JobError::EmptyResult),
            restoration: Err(JobError::EmptyResult),
            frame_edge: FrameEdge::default(),
            ttt: None,
        })
    }
}

#[test]
fn an_evaluation_runs_every_method_and_writes_tables_csv_and_curves() {
    let dir = temp_dir("end-to-end");
    let config = quick_config();
    let ours = save_tiny(&dir, "ours-mug", "mug", summary(7, 4));
    let pattern = dir.join("ours-{class}.smm").display().to_string();
    let baseline = save_tiny_baseline(&dir, "mug");
    let overlapping = save_tiny(&dir, "overlapping", "mug", summary(TEST_SEED_OFFSET, 1000));
    let other_class = save_tiny(&dir, "vase", "vase", summary(7, 4));
    let objects: VecDeque<TestObject> = config
        .datasets
        .iter()
        .map(|&d| make_test_object(&config, d, ShapeClass::Mug, 0).unwrap())
        .collect();
    let options = quick_options();
    let mut methods = EvalMethod::standard(
        Some(&baseline.display().to_string()),
        None,
        Some(&pattern),
        &options,
    );
    let MethodSource::Model(ours_spec) = &methods[2].source else {
        panic!("ours is given");
    };
    assert_eq!(ours_spec.path_for(ShapeClass::Mug), ours);
    methods.push(EvalMethod::custom(
        "ground truth",
        Box::new(Oracle { objects }),
    ));
    methods.push(EvalMethod::custom("nothing", Box::new(Empty)));
    for (label, path) in [
        ("overlapping", overlapping.display().to_string()),
        ("other class", other_class.display().to_string()),
        ("missing", dir.join("missing.smm").display().to_string()),
    ] {
        let mut method = EvalMethod::ours_without_ttt(Some(&path), &options);
        method.label = label.into();
        methods.push(method);
    }
    let mut infer_runs: Vec<String> = Vec::new();
    let mut done = Vec::new();
    let report = evaluate(&config, &mut methods, &mut |p: &EvalProgress<'_>| {
        match p.stage {
            EvalStage::Restoring { methods, progress }
                if progress.stage == Stage::Infer && progress.step == 0 =>
            {
                infer_runs.push(methods.to_string());
            }
            EvalStage::ObjectDone => done.push(p.objects_done),
            _ => {}
        }
        assert_eq!(p.objects_total, 2);
        true
    })
    .unwrap();
    assert_eq!(done, [1, 2]);
    // One fit per object for the baseline, one shared by both variants of ours.
    assert_eq!(
        infer_runs,
        ["DeepSDF-style", "ours w/o TTT + ours w/ TTT"].repeat(2)
    );

    let labels = report.method_labels();
    assert_eq!(labels.len(), 9);
    assert_eq!(report.rows.len(), 2 * 9);
    let row = |dataset: EvalDataset, label: &str| {
        report
            .rows
            .iter()
            .find(|r| r.dataset == dataset && r.method == label)
            .unwrap()
    };
    for dataset in EvalDataset::ALL {
        // The perfect prediction scores exactly the floor, and joins F perfectly.
        let perfect = row(dataset, "ground truth");
        let join = perfect.join.unwrap();
        assert!(
            join.overlap < 0.01 && join.interface_mean < 3e-3,
            "{join:?}"
        );
        assert!(join.artefact_score < 0.05 && join.pieces >= 1, "{join:?}");
        let floors = perfect.floors.unwrap();
        let (c, r) = (perfect.complete.unwrap(), perfect.restoration.unwrap());
        assert_eq!(perfect.status, RowStatus::Ok);
        assert_eq!(
            (c.chamfer, r.chamfer, c.chamfer_dense, r.chamfer_dense),
            (
                floors.complete,
                floors.restoration,
                floors.complete_dense,
                floors.restoration_dense
            )
        );
        // 12k points resolve the surfaces much better than 2000.
        assert!(floors.complete > 0.0 && floors.complete_dense < 0.3 * floors.complete);
        assert_eq!(
            (c.normal_consistency, r.normal_consistency),
            (floors.complete_normals, floors.restoration_normals)
        );
        assert!(c.normal_consistency > 0.95, "{c:?}");
        // Every model method ran and was scored or failed with a reason; none was dropped.
        for label in ["DeepSDF-style", "ours w/o TTT", "ours w/ TTT"] {
            let r = row(dataset, label);
            assert!(r.seconds > 0.0, "{label}");
            match &r.status {
                RowStatus::Ok => {
                    for s in [r.complete.unwrap(), r.restoration.unwrap()] {
                        assert!(s.chamfer.is_finite() && s.chamfer > 0.0, "{label}: {s:?}");
                        assert!(s.chamfer_dense.is_finite() && s.normal_consistency.is_finite());
                    }
                }
                RowStatus::Failed(reason) => assert!(!reason.is_empty()),
                RowStatus::Skipped(reason) => panic!("{label} skipped: {reason}"),
            }
        }
        let nothing = row(dataset, "nothing");
        assert!(matches!(&nothing.status, RowStatus::Failed(r) if r.contains("empty")));
        assert!(nothing.complete.is_none() && nothing.restoration.is_none());
        let skipped = |label: &str, needle: &str| {
            let r = row(dataset, label);
            assert!(
                matches!(&r.status, RowStatus::Skipped(reason) if reason.contains(needle)),
                "{label}: {:?}",
                r.status
            );
        };
        skipped("DeepMend", "no model file given");
        skipped("overlapping", "overlap");
        skipped("other class", "vase");
        skipped("missing", "missing.smm");
        let removed = row(dataset, "ground truth").removed_fraction as f32;
        assert!(dataset.removed().contains(&removed), "{removed}");
    }
    // The same shape breaks differently in the two data sets.
    let (one, two) = (
        row(EvalDataset::One, "ground truth"),
        row(EvalDataset::Two, "ground truth"),
    );
    assert_eq!(one.shape_seed, test_shape_seed(3, 0));
    assert_eq!(one.shape_seed, two.shape_seed);
    assert!(two.removed_fraction > one.removed_fraction + 0.2);

    let all = report.aggregate(EvalDataset::One, None, "nothing");
    assert_eq!((all.ran, all.failed, all.skipped), (1, 1, 0));
    assert_eq!(all.restoration.count, 0);
    let deepmend = report.aggregate(EvalDataset::Two, Some(ShapeClass::Mug), "DeepMend");
    assert_eq!((deepmend.ran, deepmend.skipped), (0, 1));

    let out = dir.join("report");
    let files = write_report(&report, &out).unwrap();
    let markdown = std::fs::read_to_string(&files.markdown).unwrap();
    for needle in [
        "## Dataset 1 (5–20 % removed): CD ×1e-4 at 2000 points",
        "## Dataset 2 (45–55 % removed): CD ×1e-4 at 12000 points, normal consistency",
        "Sampling floor at 2000 points",
        "| mug | *sampling floor* | 1 |",
        "| all | ours w/ TTT |",
        "| mug | DeepMend | skipped: no model file given |",
        "| mug | nothing | 1 (1 failed) | – | – | – | – |",
        "## Dataset 2 (45–55 % removed): objects the model frame holds",
        "| class | beyond | share beyond | C DeepSDF-style, inside |",
        "## Methods",
        "## Failures",
    ] {
        assert!(
            markdown.contains(needle),
            "{needle:?} missing from\n{markdown}"
        );
    }
    // TTT's wins are counted at both sample counts, in one line per pair of methods.
    assert!(
        markdown.lines().any(|l| l
            .starts_with("- ours w/ TTT has a lower restoration CD than ours w/o TTT on ")
            && l.contains(" of 1 objects (")
            && l.contains("%) at 2000 points, on ")
            && l.ends_with("%) at 12000")),
        "no pair line with both counts in\n{markdown}"
    );
    let floor_cell = format!("{:.2}", one.floors.unwrap().complete * 1e4);
    assert!(markdown.contains(&format!(
        "| mug | ground truth | 1 | {floor_cell} | {floor_cell} |"
    )));

    let csv = std::fs::read_to_string(&files.csv).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), 1 + report.rows.len());
    let header: Vec<&str> = lines[0].split(',').collect();
    let column = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let perfect_line: Vec<&str> = lines
        .iter()
        .find(|l| l.starts_with("dataset1,") && l.contains(",ground truth,"))
        .unwrap()
        .split(',')
        .collect();
    assert_eq!(perfect_line.len(), header.len());
    let value = |name: &str| perfect_line[column(name)].parse::<f64>().unwrap();
    assert_eq!(value("cd_restoration_e4"), value("floor_restoration_e4"));
    assert!((value("cd_complete_e4") - one.complete.unwrap().chamfer * 1e4).abs() < 1e-5);
    assert_eq!(perfect_line[column("status")], "ok");
    assert_eq!(value("complete_beyond_domain"), one.complete_beyond_domain);
    // The truth's own volumes, and no test-time training behind a method without one.
    assert_eq!(value("volume_complete"), value("true_volume_complete"));
    assert_eq!(
        value("volume_restoration"),
        value("true_volume_restoration")
    );
    assert!(value("true_volume_restoration") > 0.0);
    assert!(value("true_volume_complete") > value("true_volume_restoration"));
    assert_eq!(perfect_line[column("ttt_steps")], "");

    let decoder = png::Decoder::new(std::io::BufReader::new(
        std::fs::File::open(&files.curves).unwrap(),
    ));
    let info = decoder.read_info().unwrap().info().clone();
    assert_eq!((info.width, info.height), (CURVES_WIDTH, CURVES_HEIGHT));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_join_variant_shares_the_fit_and_the_test_time_training_of_ours() {
    let dir = temp_dir("join-variant");
    let saved = dir.join("saved");
    let config = EvalConfig {
        datasets: vec![EvalDataset::One],
        save_meshes: Some(saved.clone()),
        ..quick_config()
    };
    let ours = save_tiny(&dir, "ours-mug", "mug", summary(7, 4))
        .display()
        .to_string();
    let options = quick_options();
    let variant = with_skin_depth(&options, 0.05);
    let mut methods = EvalMethod::standard(None, None, Some(&ours), &options);
    methods.extend(EvalMethod::ours_variant("skin 0.05", Some(&ours), &variant));
    let (mut fits, mut trainings) = (Vec::new(), 0);
    let report = evaluate(&config, &mut methods, &mut |p: &EvalProgress<'_>| {
        if let EvalStage::Restoring { methods, progress } = p.stage {
            if progress.step == 0 && progress.stage == Stage::Infer {
                fits.push(methods.to_string());
            }
            trainings += usize::from(progress.step == 0 && progress.stage == Stage::Ttt);
        }
        true
    })
    .unwrap();
    assert_eq!(
        fits,
        ["ours w/o TTT + ours w/ TTT + ours w/o TTT, skin 0.05 + ours w/ TTT, skin 0.05"]
    );
    assert_eq!(trainings, 1);
    let row = |label: &str| report.rows.iter().find(|r| r.method == label).unwrap();
    // The same networks complete the shape; only the restoration's join differs.
    for ttt in ["w/o", "w/"] {
        let plain = row(&format!("ours {ttt} TTT"));
        let cut = row(&format!("ours {ttt} TTT, skin 0.05"));
        assert!(plain.complete.is_some(), "{ttt}: {:?}", plain.status);
        assert_eq!(plain.complete, cut.complete, "{ttt}");
        assert_eq!(plain.ttt, cut.ttt, "{ttt}");
    }
    // Only the trained rows carry the test-time training's report.
    assert_eq!(row("ours w/o TTT").ttt, None);
    let run = row("ours w/ TTT").ttt.expect("a test-time training ran");
    assert!(run.steps >= 1 && run.kept_step <= run.steps, "{run:?}");
    // The object's folder holds F, the truth and each method's meshes and picture.
    let object = saved.join("dataset1-mug-00");
    for file in [
        "fractured.stl",
        "complete.stl",
        "restoration.stl",
        "truth.png",
    ] {
        assert!(object.join(file).is_file(), "{file}");
    }
    for (label, slug) in [
        ("ours w/ TTT", "ours-w--TTT"),
        ("ours w/o TTT, skin 0.05", "ours-w-o-TTT--skin-0.05"),
    ] {
        let row = row(label);
        assert!(
            object.join(format!("{slug}-complete.stl")).is_file(),
            "{label}"
        );
        assert_eq!(
            object.join(format!("{slug}.png")).is_file(),
            row.restoration.is_some(),
            "{label}"
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn cancelling_and_invalid_settings_end_the_evaluation() {
    let config = quick_config();
    let mut methods = vec![EvalMethod::custom("nothing", Box::new(Empty))];
    let cancelled = evaluate(&config, &mut methods, &mut |_: &EvalProgress<'_>| false);
    assert!(matches!(cancelled, Err(EvalError::Cancelled)));
    let mut calls = 0;
    let after_one = evaluate(&config, &mut methods, &mut |p: &EvalProgress<'_>| {
        calls += 1;
        !matches!(p.stage, EvalStage::ObjectDone)
    });
    assert!(matches!(after_one, Err(EvalError::Cancelled)));
    assert!(calls >= 3);

    let invalid = |config: EvalConfig| {
        let mut methods = vec![EvalMethod::custom("nothing", Box::new(Empty))];
        matches!(
            evaluate(&config, &mut methods, &mut |_: &EvalProgress<'_>| true),
            Err(EvalError::InvalidConfig(_))
        )
    };
    assert!(invalid(EvalConfig {
        objects_per_class: 0,
        ..quick_config()
    }));
    assert!(invalid(EvalConfig {
        classes: vec![],
        ..quick_config()
    }));
    assert!(invalid(EvalConfig {
        base_seed: 1 << 32,
        ..quick_config()
    }));
    assert!(invalid(EvalConfig {
        table_samples: 0,
        ..quick_config()
    }));
    let mut none: Vec<EvalMethod> = Vec::new();
    assert!(matches!(
        evaluate(&config, &mut none, &mut |_: &EvalProgress<'_>| true),
        Err(EvalError::InvalidConfig(_))
    ));
    let mut twice = vec![
        EvalMethod::custom("same", Box::new(Empty)),
        EvalMethod::custom("same", Box::new(Empty)),
    ];
    assert!(matches!(
        evaluate(&config, &mut twice, &mut |_: &EvalProgress<'_>| true),
        Err(EvalError::InvalidConfig(_))
    ));
    // Test-time training with no steps is not a separate method.
    let no_steps = RestoreOptions {
        ttt_iterations: 0,
        ..quick_options()
    };
    let method = EvalMethod::ours_with_ttt(Some("m.smm"), &no_steps);
    assert!(matches!(method.source, MethodSource::Absent(_)));
}

#[test]
fn the_difference_of_two_balls_has_the_volume_of_a_ball_less_a_lens() {
    let (r, d) = (0.5f32, 0.5f32);
    let ball = Mesh::icosphere(Vec3::ZERO, r, 4);
    let other = Mesh::icosphere(Vec3::new(d, 0.0, 0.0), r, 4);
    let difference = difference_mesh(&ball, &other, 65);
    assert!(difference.topology().is_watertight());
    let ball_volume = ball.volume();
    let lens = std::f64::consts::PI * f64::from((4.0 * r + d) * (2.0 * r - d).powi(2)) / 12.0;
    let expected = ball_volume - lens;
    let found = difference.volume();
    assert!(
        (found / expected - 1.0).abs() < 0.02,
        "{found} vs {expected}"
    );
    // What is left ends at the circle where the two spheres meet.
    assert!((difference.bbox().max.x - 0.5 * d).abs() < 0.02);
    // Nothing taken away leaves the ball; everything taken away leaves nothing.
    let whole = difference_mesh(&ball, &Mesh::default(), 65);
    assert!((whole.volume() / ball_volume - 1.0).abs() < 0.02);
    let enclosing = Mesh::icosphere(Vec3::ZERO, 0.8, 3);
    assert!(difference_mesh(&ball, &enclosing, 33).is_empty());
    assert!(difference_mesh(&Mesh::default(), &ball, 33).is_empty());
}

#[test]
fn statistics_and_curves_count_what_they_should() {
    let odd = Stats::of([3.0, f64::NAN, 1.0, 2.0]);
    assert_eq!((odd.count, odd.mean, odd.median), (3, 2.0, 2.0));
    let even = Stats::of([4.0, 1.0, 2.0, 10.0]);
    assert_eq!((even.count, even.mean, even.median), (4, 4.25, 3.0));
    assert!(Stats::of([]).mean.is_nan());
    // Two scored objects and one failure: the curve ends at 2/3.
    let curve = step_curve(&[Some(2e-4), None, Some(1e-4)], 0.1, 100.0);
    assert_eq!(curve.first(), Some(&(0.1, 0.0)));
    assert_eq!(curve.last(), Some(&(100.0, 2.0 / 3.0)));
    assert!((curve[1].0 - 1.0).abs() < 1e-12 && curve[2].1 == 1.0 / 3.0);
    assert!(
        curve
            .windows(2)
            .all(|w| w[0].0 <= w[1].0 && w[0].1 <= w[1].1)
    );
}

#[test]
fn real_meshes_from_a_manifest_are_stood_up_broken_and_scored() {
    let root = Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../shared/data/real-meshes"
    ));
    if !root.join("Mug/m504.obj").exists() {
        eprintln!(
            "skipped: {} is absent (the shared data is not part of a clone)",
            root.display()
        );
        return;
    }
    let objects = parse_manifest("file,class,up\nMug/m504.obj,mug,y\n").unwrap();
    let config = EvalConfig {
        datasets: vec![EvalDataset::One],
        meshes: Some((root.to_path_buf(), objects)),
        ..quick_config()
    };
    assert_eq!(config.objects_of(ShapeClass::Mug), 1);
    assert_eq!(config.objects_of(ShapeClass::Vase), 0);
    let object = config
        .make_object(EvalDataset::One, ShapeClass::Mug, 0)
        .unwrap();
    let extent = object.meshes.complete.bbox().extent();
    assert!((extent.max_element() - 1.0).abs() < 0.05, "{extent}");
    let mut methods = vec![EvalMethod::custom(
        "ground truth",
        Box::new(Oracle {
            objects: VecDeque::from([object]),
        }),
    )];
    let report = evaluate(&config, &mut methods, &mut |_| true).unwrap();
    assert_eq!(report.rows.len(), 1);
    assert_eq!(report.rows[0].status, RowStatus::Ok);
    assert!(report.rows[0].join.unwrap().overlap < 0.01);
    assert!(report.markdown().contains("1 mesh objects (Mug/m504.obj)"));
    assert!(report.markdown().contains("how the restoration joins F"));
}

/// Dataset-1 fractures never shrink F's box, so C stays inside the model domain; half a bottle
/// (Dataset 2, object 0) leaves a quarter of C's surface out of every model's reach.
#[test]
fn complete_beyond_domain_tells_which_objects_the_frame_holds() {
    let config = EvalConfig::default();
    for index in 0..3 {
        let object = config
            .make_object(EvalDataset::One, ShapeClass::Bottle, index)
            .unwrap();
        assert_eq!(object.complete_beyond_domain(), 0.0, "object {index}");
    }
    let half = config
        .make_object(EvalDataset::Two, ShapeClass::Bottle, 0)
        .unwrap();
    let share = half.complete_beyond_domain();
    assert!((0.2..0.3).contains(&share), "share {share}");
}
