//! Test objects from mesh files instead of procedural shapes: real broken cups and vases, or a
//! user's own parts.
//!
//! Each file is read, turned upright (its listed up direction onto +Y, a proper rotation),
//! normalised (bounding box centred, longest side 1) and broken by the fracture tool with the
//! data set's removed-volume range, exactly as a procedural test shape is; its ground truth is
//! then the winding-number occupancy of the mesh itself. A manifest (CSV `file,class,up`, `#`
//! comments) lists the files relative to a root directory, so the repository can name the
//! objects of a table without holding the meshes.

use std::path::{Path, PathBuf};

use glam::{Mat3, Vec3};

use super::{EvalDataset, TestObject};
use crate::data::fracture::{FractureConfig, fracture_mesh, mix_seed};
use crate::data::shapes::ShapeClass;
use crate::geometry::io::read_mesh;
use crate::geometry::{Mesh, Similarity, UpAxis};

/// Stream of [`mix_seed`] giving a mesh object's fracture seed.
const FRACTURE_SEED_STREAM: u64 = 0x00f1_1e5e;

/// One mesh file of an evaluation and how to stand it up.
#[derive(Debug, Clone, PartialEq)]
pub struct MeshObject {
    /// The file, relative to the manifest's root (or absolute).
    pub path: PathBuf,
    /// The class whose model restores it.
    pub class: ShapeClass,
    /// The file's up direction (a unit axis, possibly negative).
    pub up: Vec3,
}

/// Parses a signed axis: `x`, `-x`, `+y`, `z`, ...
pub fn parse_signed_axis(text: &str) -> Option<Vec3> {
    let text = text.trim().to_ascii_lowercase();
    let (sign, axis) = match text.strip_prefix('-') {
        Some(rest) => (-1.0, rest),
        None => (1.0, text.strip_prefix('+').unwrap_or(&text)),
    };
    let axis = match axis {
        "x" => Vec3::X,
        "y" => Vec3::Y,
        "z" => Vec3::Z,
        _ => return None,
    };
    Some(sign * axis)
}

/// Reads a manifest: one `file,class,up` line per object; blank lines and lines starting with
/// `#` are skipped, and so is a header line `file,class,up`.
pub fn parse_manifest(text: &str) -> Result<Vec<MeshObject>, String> {
    let mut objects = Vec::new();
    for (number, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') || line == "file,class,up" {
            continue;
        }
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        let [file, class, up] = fields[..] else {
            return Err(format!(
                "line {}: expected file,class,up, got {line:?}",
                number + 1
            ));
        };
        let class = ShapeClass::from_name(class)
            .ok()
            .ok_or_else(|| format!("line {}: unknown class {class:?}", number + 1))?;
        let up = parse_signed_axis(up)
            .ok_or_else(|| format!("line {}: up must be x, y or z with a sign", number + 1))?;
        objects.push(MeshObject {
            path: PathBuf::from(file),
            class,
            up,
        });
    }
    Ok(objects)
}

/// The proper rotation taking the unit axis `up` onto +Y.
pub fn rotation_to_y_up(up: Vec3) -> Mat3 {
    if up == Vec3::Y {
        return Mat3::IDENTITY;
    }
    if up == -Vec3::Y {
        // Half a turn about X: +Y → −Y, Z → −Z.
        return Mat3::from_cols(Vec3::X, -Vec3::Y, -Vec3::Z);
    }
    let axis = up.cross(Vec3::Y).normalize();
    let angle = up.angle_between(Vec3::Y);
    Mat3::from_axis_angle(axis, angle)
}

/// `mesh` stood up (`up` onto +Y) and normalised: bounding box centred at the origin, longest
/// side 1. None for a mesh without extent.
pub fn upright_unit(mesh: &Mesh, up: Vec3) -> Option<Mesh> {
    let rotation = rotation_to_y_up(up);
    let turned = mesh.mapped(|p| rotation * p);
    let frame = Similarity::normalizing_mesh(&turned, UpAxis::Y)?;
    Some(frame.mesh_to_model(&turned))
}

/// Builds test object `index` (of its class) for `dataset` from the mesh file `object` under
/// `root`: read, stood up, normalised and broken with `fracture`'s tool and the data set's
/// removed range; the fracture seed depends on the file name and the data set.
pub fn make_mesh_object(
    root: &Path,
    object: &MeshObject,
    dataset: EvalDataset,
    index: usize,
    fracture: &FractureConfig,
) -> Result<TestObject, String> {
    let path = root.join(&object.path);
    let mesh = read_mesh(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    let unit = upright_unit(&mesh, object.up)
        .ok_or_else(|| format!("{}: the mesh has no extent", path.display()))?;
    let name_key = object
        .path
        .to_string_lossy()
        .bytes()
        .fold(0u64, |h, b| mix_seed(h, u64::from(b)));
    let dataset_key = match dataset {
        EvalDataset::One => 1,
        EvalDataset::Two => 2,
    };
    let fracture_seed = mix_seed(mix_seed(name_key, FRACTURE_SEED_STREAM), dataset_key);
    let config = dataset.fracture_config(fracture);
    let output = fracture_mesh(&unit, &config, fracture_seed)
        .map_err(|e| format!("{}: {e}", path.display()))?;
    Ok(TestObject {
        dataset,
        class: object.class,
        index,
        shape_seed: name_key,
        fracture_seed,
        removed_fraction: output.summary.removed_fraction,
        meshes: crate::data::fracture::PartMeshes {
            complete: output.complete,
            fractured: output.fractured,
            restoration: output.restoration,
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn manifests_and_axes_parse() {
        let text = "# real cups\nfile,class,up\nCup/a.obj, mug, -x\n\nVase/b.obj,vase,+z\n";
        let objects = parse_manifest(text).unwrap();
        assert_eq!(objects.len(), 2);
        assert_eq!(objects[0].up, -Vec3::X);
        assert_eq!(objects[1].class, ShapeClass::Vase);
        assert!(parse_manifest("a.obj,mug").is_err());
        assert!(parse_manifest("a.obj,teapot,y").is_err());
        assert!(parse_manifest("a.obj,mug,w").is_err());
    }

    #[test]
    fn every_signed_axis_is_turned_onto_y() {
        for up in [Vec3::X, -Vec3::X, Vec3::Y, -Vec3::Y, Vec3::Z, -Vec3::Z] {
            let rotation = rotation_to_y_up(up);
            assert!((rotation * up - Vec3::Y).length() < 1e-6, "{up}");
            assert!((rotation.determinant() - 1.0).abs() < 1e-6, "{up}");
        }
        let tall = Mesh::icosphere(Vec3::ZERO, 1.0, 1).mapped(|p| p * Vec3::new(3.0, 1.0, 1.0));
        let unit = upright_unit(&tall, -Vec3::X).unwrap();
        let extent = unit.bbox().extent();
        assert!((extent.y - 1.0).abs() < 1e-5 && extent.x < 0.5, "{extent}");
    }

    #[test]
    fn a_mesh_file_becomes_a_broken_test_object() {
        let dir =
            std::env::temp_dir().join(format!("shapemend-mesh-object-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        // A capsule-like solid lying along X, stood up by its manifest entry.
        let solid = Mesh::icosphere(Vec3::ZERO, 1.0, 3).mapped(|p| p * Vec3::new(2.0, 1.0, 1.0));
        crate::geometry::io::write_mesh(&solid, &dir.join("lying.stl"), None).unwrap();
        let object = MeshObject {
            path: PathBuf::from("lying.stl"),
            class: ShapeClass::Vase,
            up: Vec3::X,
        };
        let fracture = FractureConfig {
            resolution: 40,
            volume_points: 8000,
            ..FractureConfig::DATASET_1
        };
        let made = make_mesh_object(&dir, &object, EvalDataset::One, 0, &fracture).unwrap();
        assert!(
            EvalDataset::One
                .removed()
                .contains(&(made.removed_fraction as f32))
        );
        let extent = made.meshes.complete.bbox().extent();
        assert!(
            extent.y > 0.9 && extent.x < 0.6,
            "stood up and unit-sized: {extent}"
        );
        assert!(!made.meshes.fractured.is_empty() && !made.meshes.restoration.is_empty());
        let missing = MeshObject {
            path: PathBuf::from("absent.stl"),
            ..object
        };
        assert!(make_mesh_object(&dir, &missing, EvalDataset::One, 0, &fracture).is_err());
        std::fs::remove_dir_all(&dir).ok();
    }
}
