//! A user's own meshes as shapes: which files (a directory or a CSV manifest), how each stands
//! up, and the upright, unit-sized mesh that training and evaluation break like a procedural
//! shape.
//!
//! A manifest is CSV with one `file,class,up` line per mesh (`#` comments, blank lines and a
//! `file,class,up` header skipped); `file` is relative to a root directory, so a repository can
//! name the meshes of a table without holding them; `class` is a free label (a training run
//! keeps the lines of its class); `up` is a signed axis (`x`, `-x`, `+y`, `z`, ...).

use std::path::{Path, PathBuf};

use glam::{Mat3, Vec3};

use crate::geometry::io::{MeshFormat, read_mesh};
use crate::geometry::{Mesh, Similarity, UpAxis};

/// One mesh file and how to stand it up.
#[derive(Debug, Clone, PartialEq)]
pub struct MeshEntry {
    /// The file, relative to its root (or absolute).
    pub path: PathBuf,
    /// Its class label.
    pub class: String,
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

/// Reads a manifest (module docs). Errors name the line.
pub fn parse_manifest(text: &str) -> Result<Vec<MeshEntry>, String> {
    let mut entries = Vec::new();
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
        if file.is_empty() || class.is_empty() {
            return Err(format!("line {}: empty file or class", number + 1));
        }
        let up = parse_signed_axis(up)
            .ok_or_else(|| format!("line {}: up must be x, y or z with a sign", number + 1))?;
        entries.push(MeshEntry {
            path: PathBuf::from(file),
            class: class.to_string(),
            up,
        });
    }
    Ok(entries)
}

/// Every file under `dir` (recursively, sorted by path) whose extension is a readable mesh
/// format, relative to `dir`, labelled `class` and standing up along `up`.
pub fn list_mesh_files(dir: &Path, class: &str, up: Vec3) -> Result<Vec<MeshEntry>, String> {
    let mut files = Vec::new();
    let mut pending = vec![PathBuf::new()];
    while let Some(relative) = pending.pop() {
        let listing = std::fs::read_dir(dir.join(&relative))
            .map_err(|e| format!("{}: {e}", dir.display()))?;
        for item in listing {
            let item = item.map_err(|e| format!("{}: {e}", dir.display()))?;
            let path = relative.join(item.file_name());
            let kind = item
                .file_type()
                .map_err(|e| format!("{}: {e}", dir.join(&path).display()))?;
            if kind.is_dir() {
                pending.push(path);
            } else if MeshFormat::from_path(&path).is_some() {
                files.push(path);
            }
        }
    }
    files.sort();
    Ok(files
        .into_iter()
        .map(|path| MeshEntry {
            path,
            class: class.to_string(),
            up,
        })
        .collect())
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

/// Reads `entry` under `root`, stands it up and normalises it ([`upright_unit`]). The error
/// names the file: unreadable, not a mesh, or without extent.
pub fn read_upright_unit(root: &Path, entry: &MeshEntry) -> Result<Mesh, String> {
    let path = root.join(&entry.path);
    let mesh = read_mesh(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    upright_unit(&mesh, entry.up)
        .ok_or_else(|| format!("{}: the mesh has no extent", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn manifests_and_axes_parse() {
        let text = "# real cups\nfile,class,up\nCup/a.obj, mug, -x\n\nVase/b.obj,pot,+z\n";
        let entries = parse_manifest(text).unwrap();
        assert_eq!(entries.len(), 2);
        assert_eq!(entries[0].up, -Vec3::X);
        assert_eq!(entries[0].class, "mug");
        assert_eq!(entries[1].class, "pot");
        assert!(parse_manifest("a.obj,mug").is_err());
        assert!(parse_manifest("a.obj,,y").is_err());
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
    fn a_directory_lists_its_mesh_files_in_order() {
        let dir = std::env::temp_dir().join(format!("shapemend-mesh-files-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("sub")).unwrap();
        let sphere = Mesh::icosphere(Vec3::ZERO, 1.0, 1);
        crate::geometry::io::write_mesh(&sphere, &dir.join("b.stl"), None).unwrap();
        crate::geometry::io::write_mesh(&sphere, &dir.join("sub/a.OBJ"), None).unwrap();
        std::fs::write(dir.join("notes.txt"), "not a mesh").unwrap();
        std::fs::write(dir.join("broken.ply"), "ply\nnonsense").unwrap();
        let entries = list_mesh_files(&dir, "pot", Vec3::Z).unwrap();
        let names: Vec<_> = entries.iter().map(|e| e.path.clone()).collect();
        assert_eq!(
            names,
            [
                PathBuf::from("b.stl"),
                PathBuf::from("broken.ply"),
                PathBuf::from("sub/a.OBJ")
            ]
        );
        assert!(read_upright_unit(&dir, &entries[0]).is_ok());
        let error = read_upright_unit(&dir, &entries[1]).unwrap_err();
        assert!(error.contains("broken.ply"), "{error}");
        assert!(list_mesh_files(&dir.join("absent"), "pot", Vec3::Y).is_err());
        std::fs::remove_dir_all(&dir).ok();
    }
}
