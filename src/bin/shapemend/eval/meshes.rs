//! Test objects from mesh files instead of procedural shapes: real broken cups and vases, or a
//! user's own parts.
//!
//! Each file is read, turned upright and normalised ([`mesh_files::read_upright_unit`]) and
//! broken by the fracture tool with the
//! data set's removed-volume range, exactly as a procedural test shape is; its ground truth is
//! then the winding-number occupancy of the mesh itself. The files come from a manifest or a
//! directory ([`shapemend::data::mesh_files`]); their class labels name procedural classes.

use std::path::{Path, PathBuf};

use glam::Vec3;

use super::{EvalDataset, TestObject};
use shapemend::data::fracture::{FractureConfig, fracture_mesh};
use shapemend::data::mesh_files::{self, MeshEntry};
use shapemend::data::shapes::ShapeClass;
use shapemend::seed::mix_seed;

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

/// Reads a manifest ([`shapemend::data::mesh_files`]) whose class labels are procedural classes,
/// whose models restore the objects.
pub fn parse_manifest(text: &str) -> Result<Vec<MeshObject>, String> {
    mesh_files::parse_manifest(text)?
        .into_iter()
        .map(MeshObject::try_from)
        .collect()
}

impl TryFrom<MeshEntry> for MeshObject {
    type Error = String;

    fn try_from(entry: MeshEntry) -> Result<Self, String> {
        let class = ShapeClass::from_name(&entry.class)
            .map_err(|e| format!("{}: {e}", entry.path.display()))?;
        Ok(Self {
            path: entry.path,
            class,
            up: entry.up,
        })
    }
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
    let entry = MeshEntry {
        path: object.path.clone(),
        class: object.class.name().to_string(),
        up: object.up,
    };
    let unit = mesh_files::read_upright_unit(root, &entry)?;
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
        meshes: shapemend::data::fracture::PartMeshes {
            complete: output.complete,
            fractured: output.fractured,
            restoration: output.restoration,
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use shapemend::geometry::Mesh;

    #[test]
    fn manifest_classes_must_be_known() {
        let objects = parse_manifest("Cup/a.obj, mug, -x\n").unwrap();
        assert_eq!(objects[0].class, ShapeClass::Mug);
        assert_eq!(objects[0].up, -Vec3::X);
        assert!(parse_manifest("a.obj,teapot,y").is_err());
    }

    #[test]
    fn a_mesh_file_becomes_a_broken_test_object() {
        let dir =
            std::env::temp_dir().join(format!("shapemend-mesh-object-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        // A capsule-like solid lying along X, stood up by its manifest entry.
        let solid = Mesh::icosphere(Vec3::ZERO, 1.0, 3).mapped(|p| p * Vec3::new(2.0, 1.0, 1.0));
        shapemend::geometry::io::write_mesh(&solid, &dir.join("lying.stl"), None).unwrap();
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
