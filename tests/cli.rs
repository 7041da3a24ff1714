//! End-to-end tests of the `shapemend` command line: the commands and file names other tools
//! script against.

use std::path::{Path, PathBuf};
use std::process::Command;

fn shapemend(args: &[&str]) -> std::process::Output {
    let out = Command::new(env!("CARGO_BIN_EXE_shapemend"))
        .args(args)
        .output()
        .expect("run shapemend");
    assert!(
        out.status.success(),
        "shapemend {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("shapemend-cli-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn generate_fracture_and_chamfer() {
    let dir = scratch("pipeline");
    let shapes = dir.join("shapes");
    shapemend(&[
        "generate",
        "--class",
        "bottle",
        "--count",
        "2",
        "--seed",
        "4",
        "--resolution",
        "48",
        "--out",
        s(&shapes),
    ]);
    for file in ["bottle-0000.stl", "bottle-0001.stl", "manifest.json"] {
        assert!(shapes.join(file).is_file(), "{file} missing");
    }
    let manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(shapes.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(manifest["shapes"].as_array().unwrap().len(), 2);

    let broken = dir.join("broken");
    let input = shapes.join("bottle-0000.stl");
    shapemend(&[
        "fracture",
        s(&input),
        "--removed",
        "0.05..0.20",
        "--seed",
        "2",
        "--resolution",
        "48",
        "--samples",
        "4000",
        "--out",
        s(&broken),
    ]);
    for file in [
        "complete.stl",
        "fractured.stl",
        "restoration.stl",
        "samples.bin",
        "fracture.json",
    ] {
        assert!(broken.join(file).is_file(), "{file} missing");
    }
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(broken.join("fracture.json")).unwrap()).unwrap();
    let removed = summary["removed_fraction"].as_f64().unwrap();
    assert!((0.05..=0.20).contains(&removed), "removed {removed}");

    // The remeshed complete shape is close to the input, in the input's own frame.
    let out = shapemend(&[
        "chamfer",
        s(&input),
        s(&broken.join("complete.stl")),
        "--samples",
        "2000",
    ]);
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let cd = report["chamfer"].as_f64().unwrap();
    assert!(cd > 0.0 && cd < 5e-3, "chamfer {cd}");
    assert!(report["normal_consistency"].as_f64().unwrap() > 0.8);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn bad_input_gives_a_message_not_a_crash() {
    let dir = scratch("bad");
    let garbage = dir.join("garbage.stl");
    std::fs::write(&garbage, b"solid x\nfacet normal 0 0 1\nnot a vertex\n").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_shapemend"))
        .args(["fracture", s(&garbage), "--out", s(&dir.join("o"))])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.starts_with("shapemend: ") && stderr.contains("line"),
        "{stderr}"
    );
    let out = Command::new(env!("CARGO_BIN_EXE_shapemend"))
        .args(["generate", "--class", "teapot", "--out", s(&dir)])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("mug"));
    // Settings are checked before anything is loaded (the model file does not exist).
    let out = Command::new(env!("CARGO_BIN_EXE_shapemend"))
        .args([
            "restore",
            "--model",
            s(&dir.join("absent.smm")),
            s(&garbage),
        ])
        .args(["-o", s(&dir.join("r.stl")), "--resolution", "3"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("grid_resolution must be between 8"),
        "{stderr}"
    );
    // The evaluation checks its TTT settings the same way, before any model is read.
    let out = Command::new(env!("CARGO_BIN_EXE_shapemend"))
        .args([
            "eval",
            "--classes",
            "mug",
            "--objects",
            "1",
            "--ttt-alpha=-1",
        ])
        .args(["--model", s(&dir.join("absent.smm")), "--out", s(&dir)])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("ttt_alpha must be finite and not negative"),
        "{stderr}"
    );
    // And the latent fit's rate, in both commands.
    for command in [
        vec!["eval", "--classes", "mug", "--out", s(&dir)],
        vec!["restore", s(&garbage), "-o", s(&dir.join("r.stl"))],
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_shapemend"))
            .args(&command)
            .args(["--model", s(&dir.join("absent.smm"))])
            .arg("--infer-learning-rate=0")
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(1), "{command:?}");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(
            stderr.contains("infer_learning_rate must be in (0,"),
            "{command:?}: {stderr}"
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// `shapemend model` shows a header and writes a copy with another recommended skin cut; an
/// unusable depth is refused with a message and nothing is written.
#[test]
fn a_model_shows_its_header_and_takes_a_recommendation() {
    let dir = scratch("model");
    let shipped = concat!(env!("CARGO_MANIFEST_DIR"), "/models/mug.smm");
    let header = |path: &str| -> serde_json::Value {
        serde_json::from_slice(&shapemend(&["model", path]).stdout).expect("the header is JSON")
    };
    let mug = header(shipped);
    assert_eq!(mug["class_name"], "mug");
    assert!(mug.get("restore_defaults").is_none(), "{mug}");
    let cut = dir.join("cut.smm");
    shapemend(&[
        "model",
        shipped,
        "--join-skin-depth",
        "0.05",
        "--out",
        s(&cut),
    ]);
    let recommended = header(s(&cut))["restore_defaults"]["join_skin_depth"]
        .as_f64()
        .unwrap();
    assert!((recommended - 0.05).abs() < 1e-6, "{recommended}");
    let plain = dir.join("plain.smm");
    shapemend(&[
        "model",
        s(&cut),
        "--join-skin-depth",
        "0",
        "--out",
        s(&plain),
    ]);
    assert!(header(s(&plain)).get("restore_defaults").is_none());
    let refused = dir.join("refused.smm");
    let out = Command::new(env!("CARGO_BIN_EXE_shapemend"))
        .args([
            "model",
            shipped,
            "--join-skin-depth",
            "-1",
            "--out",
            s(&refused),
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("finite and positive"), "{stderr}");
    assert!(!refused.exists());
    std::fs::remove_dir_all(&dir).ok();
}

/// The main job at a small grid, in millimetres: the restoration is one watertight piece that
/// stays out of the fractured part, and (where PrusaSlicer is installed) slices to G-code.
#[test]
fn a_restoration_in_millimetres_joins_f_and_slices() {
    let dir = scratch("print");
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let example = root.join("examples/mug");
    // The example is in a unit frame; a user's part is in millimetres (80 mm tall mug).
    let scale = |name: &str| {
        let mesh = shapemend::geometry::io::read_mesh(&example.join(name)).unwrap();
        let scaled = mesh.mapped(|p| p * 80.0);
        let path = dir.join(name);
        shapemend::geometry::io::write_mesh(&scaled, &path, None).unwrap();
        path
    };
    let fractured = scale("fractured.stl");
    let truth = scale("restoration.stl");
    let restoration = dir.join("restoration.stl");
    let restored = shapemend(&[
        "restore",
        "--model",
        s(&root.join("models/mug.smm")),
        s(&fractured),
        "-o",
        s(&restoration),
        "--ttt-iterations",
        "20",
        "--resolution",
        "97",
        "--clearance",
        "-0.2",
    ]);
    // The summary says how far test-time training ran and which state it kept.
    let summary = String::from_utf8_lossy(&restored.stdout);
    let counts: Vec<usize> = summary
        .split_once("ttt ")
        .and_then(|(_, rest)| rest.split_once(" s ("))
        .and_then(|(_, rest)| rest.split_once(')'))
        .map(|(inner, _)| {
            inner
                .split(|c: char| !c.is_ascii_digit())
                .filter_map(|n| n.parse().ok())
                .collect()
        })
        .unwrap_or_default();
    assert!(
        matches!(counts[..], [steps, kept] if (1..=20).contains(&steps) && kept <= steps),
        "{summary}"
    );
    let out = shapemend(&[
        "join",
        s(&restoration),
        s(&fractured),
        s(&truth),
        "--samples",
        "4000",
    ]);
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(report["pieces"], 1, "{report}");
    assert_eq!(report["watertight"], true, "{report}");
    // With 0.2 mm of clearance the part stays out of F.
    assert!(report["overlap"].as_f64().unwrap() < 0.005, "{report}");
    let gcode = dir.join("restoration.gcode");
    match Command::new("prusa-slicer")
        .args(["--export-gcode", "--output", s(&gcode), s(&restoration)])
        .output()
    {
        Err(_) => eprintln!("skipped the slicing check: prusa-slicer is not installed"),
        Ok(out) => {
            assert!(
                out.status.success(),
                "prusa-slicer failed: {}",
                String::from_utf8_lossy(&out.stderr)
            );
            let size = std::fs::metadata(&gcode).map(|m| m.len()).unwrap_or(0);
            assert!(size > 1000, "G-code of {size} bytes");
        }
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// `train --meshes DIR`: a folder of a user's meshes (here procedural bottles written as files,
/// lying along Z, one of them inside out, plus a file that is not a mesh) trains a model whose
/// class is the folder's name for it; the bad file is skipped and counted, and `eval --meshes`
/// scores the model on the files of another folder.
#[test]
fn a_folder_of_own_meshes_trains_and_evaluates_a_model() {
    use shapemend::geometry::io::{read_mesh, write_mesh};
    let dir = scratch("own-meshes");
    let generated = dir.join("generated");
    shapemend(&[
        "generate",
        "--class",
        "bottle",
        "--count",
        "6",
        "--seed",
        "40",
        "--resolution",
        "40",
        "--out",
        s(&generated),
    ]);
    let (train, test) = (dir.join("train"), dir.join("test"));
    std::fs::create_dir_all(train.join("more")).unwrap();
    std::fs::create_dir_all(&test).unwrap();
    for i in 0..6 {
        let mesh = read_mesh(&generated.join(format!("bottle-{i:04}.stl"))).unwrap();
        // Z up, in millimetres, as a CAD user's files are; the first one inside out.
        let mut mesh = mesh.mapped(|p| glam::Vec3::new(p.x, -p.z, p.y) * 90.0);
        if i == 0 {
            mesh = mesh.flipped();
        }
        let place = match i {
            0..=2 => train.join(format!("part-{i}.stl")),
            3 => train.join("more/part-3.obj"),
            _ => test.join(format!("part-{i}.ply")),
        };
        write_mesh(&mesh, &place, None).unwrap();
    }
    std::fs::write(train.join("broken.stl"), b"solid broken\nnot a facet\n").unwrap();
    let model = dir.join("pots.smm");
    let out = shapemend(&[
        "train",
        "--class",
        "pots",
        "--meshes",
        s(&train),
        "--up",
        "z",
        "--fractures-per-mesh",
        "2",
        "--preset",
        "tiny",
        "--samples",
        "4000",
        "--epochs",
        "4",
        "--points-per-shape",
        "256",
        "--validation-shapes",
        "1",
        "--validate-every",
        "2",
        "--infer-starts",
        "0",
        "--frame-side",
        "0.5",
        "--out",
        s(&model),
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("skipped") && stderr.contains("broken.stl"),
        "{stderr}"
    );
    assert!(stderr.contains("4 read, 1 skipped"), "{stderr}");
    // 4 meshes: one held out for validation, 3 × 2 fractures trained on.
    assert!(
        stderr.contains("training on 6 shapes") && stderr.contains("1 mesh files held out"),
        "{stderr}"
    );
    let file =
        shapemend::model::file::ModelFile::load(&model, &burn::prelude::Device::flex()).unwrap();
    assert_eq!(file.header().class_name, "pots");
    // Trained in a frame with F at half size; the evaluation below restores in it.
    assert_eq!(file.frame_side(), 0.5);
    // `--infer-starts 0` records no recommendation, as `model --infer-starts 0` clears one.
    assert_eq!(file.header().restore_defaults.infer_starts, None);
    // A class name that is not procedural needs --meshes.
    let refused = Command::new(env!("CARGO_BIN_EXE_shapemend"))
        .args(["train", "--class", "pots", "--out", s(&dir.join("x.smm"))])
        .output()
        .unwrap();
    assert!(!refused.status.success());
    assert!(String::from_utf8_lossy(&refused.stderr).contains("--meshes"));
    let report = dir.join("eval");
    shapemend(&[
        "eval",
        "--classes",
        "bottle",
        "--datasets",
        "1",
        "--meshes",
        s(&test),
        "--up",
        "z",
        "--model",
        s(&model),
        "--iterations",
        "5",
        "--ttt-iterations",
        "2",
        "--resolution",
        "33",
        "--out",
        s(&report),
    ]);
    let table = std::fs::read_to_string(report.join("eval.md")).unwrap();
    assert!(table.contains("2 mesh objects"), "{table}");
    std::fs::remove_dir_all(&dir).ok();
}

/// The own-meshes path on the real Cup and Mug files (skipped where ../shared is absent): a
/// manifest picks the files and their up axes, a tiny model trains on them, and the held-out
/// file of the test manifest is evaluated.
#[test]
fn real_cups_and_mugs_train_a_model_from_a_manifest() {
    let root = Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../shared/data/real-meshes"
    ));
    if !root.join("Cup/D00174.obj").exists() {
        eprintln!(
            "skipped: {} is absent (the shared data is not part of a clone)",
            root.display()
        );
        return;
    }
    let dir = scratch("real-own");
    let train = dir.join("train.csv");
    std::fs::write(
        &train,
        "file,class,up\nCup/D00174.obj,mug,x\nMug/m508.obj,pot,y\nMug/D00684.obj,mug,y\nCup/m500.obj,mug,-z\n",
    )
    .unwrap();
    let model = dir.join("cups.smm");
    let out = shapemend(&[
        "train",
        "--class",
        "mug",
        "--meshes",
        s(root),
        "--manifest",
        s(&train),
        "--fractures-per-mesh",
        "2",
        "--preset",
        "tiny",
        "--samples",
        "4000",
        "--epochs",
        "2",
        "--points-per-shape",
        "256",
        "--validation-shapes",
        "0",
        "--out",
        s(&model),
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    // The `pot` line is another class; Cup/m500 is inside out and still counts.
    assert!(stderr.contains("3 read, 0 skipped"), "{stderr}");
    assert!(stderr.contains("training on 6 shapes"), "{stderr}");
    let test = dir.join("test.csv");
    std::fs::write(&test, "file,class,up\nMug/m504.obj,mug,y\n").unwrap();
    shapemend(&[
        "eval",
        "--manifest",
        s(&test),
        "--mesh-root",
        s(root),
        "--classes",
        "mug",
        "--datasets",
        "1",
        "--model",
        s(&model),
        "--iterations",
        "5",
        "--ttt-iterations",
        "2",
        "--resolution",
        "33",
        "--out",
        s(&dir.join("eval")),
    ]);
    let table = std::fs::read_to_string(dir.join("eval/eval.md")).unwrap();
    assert!(table.contains("1 mesh objects (Mug/m504.obj)"), "{table}");
    std::fs::remove_dir_all(&dir).ok();
}

/// A Dataset-2 bottle whose top half is gone: the shipped bottle's prediction reaches the edge
/// of its frame, so `eval` and `restore` restore it again with the shipped large-break bottle
/// (quick settings: the edge is reached all the same). A large-break file that is not a model
/// fails before any restore.
#[test]
fn a_break_past_the_model_frame_is_restored_again_with_the_large_break_model() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = scratch("large-break");
    let quick = ["--iterations", "60", "--starts", "1", "--resolution", "65"];
    let models = root.join("models/{class}.smm");
    let large = root.join("models/{class}-large.smm");
    let meshes = dir.join("meshes");
    shapemend(
        &[
            "eval",
            "--classes",
            "bottle",
            "--datasets",
            "2",
            "--objects",
            "1",
            "--ttt-iterations",
            "0",
            "--model",
            s(&models),
            "--large-break-model",
            s(&large),
            "--save-meshes",
            s(&meshes),
            "--out",
            s(&dir.join("eval")),
        ]
        .into_iter()
        .chain(quick)
        .collect::<Vec<_>>(),
    );
    let csv = std::fs::read_to_string(dir.join("eval/eval.csv")).unwrap();
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    let column = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let ours: Vec<&str> = csv
        .lines()
        .find(|l| l.contains(",ours w/o TTT,"))
        .unwrap()
        .split(',')
        .collect();
    assert_eq!(ours[column("status")], "ok", "{csv}");
    assert_eq!(ours[column("reached_frame_edge")], "true", "{csv}");
    assert_eq!(ours[column("large_break_model")], "true", "{csv}");
    let markdown = std::fs::read_to_string(dir.join("eval/eval.md")).unwrap();
    assert!(
        markdown.contains("restored again with the large-break model: 1"),
        "{markdown}"
    );

    let fractured = meshes.join("dataset2-bottle-00/fractured.stl");
    let bottle = root.join("models/bottle.smm");
    let output = dir.join("restoration.stl");
    let restore = |large_break: &Path| {
        Command::new(env!("CARGO_BIN_EXE_shapemend"))
            .args(["restore", "--model", s(&bottle), s(&fractured), "--no-ttt"])
            .args(["--large-break-model", s(large_break), "-o", s(&output)])
            .args(quick)
            .output()
            .unwrap()
    };
    let out = restore(&root.join("models/bottle-large.smm"));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(
        stderr.contains("restoring again with the large-break model"),
        "{stderr}"
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("bottle-large.smm"));
    assert!(output.is_file());

    std::fs::remove_file(&output).unwrap();
    let not_a_model = dir.join("not-a-model.smm");
    std::fs::write(&not_a_model, b"no model here").unwrap();
    let out = restore(&not_a_model);
    assert!(!out.status.success());
    assert!(
        !output.exists(),
        "nothing is written when the second model is unusable"
    );
    std::fs::remove_dir_all(&dir).ok();
}
