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
    std::fs::remove_dir_all(&dir).ok();
}
