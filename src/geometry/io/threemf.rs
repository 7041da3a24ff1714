//! 3MF via the threemf crate: a ZIP package whose `.model` parts hold XML meshes.
//!
//! Reading places every build item: its object's mesh, or the meshes of its components
//! (recursively), through the item and component transforms, all merged into one mesh; a model
//! part without build items contributes its objects' meshes as they are. Coordinates are
//! converted to millimetres, the unit the writer uses, so a round trip is exact.
//!
//! Before threemf inflates anything the ZIP directory is checked: the declared sizes of the
//! model parts are bounded (the zip crate enforces declared sizes while inflating), so a ZIP bomb
//! is an error, not an out-of-memory abort. Placements are bounded too (their number, and what
//! instancing may add to the stored geometry), so components that place each other many times
//! over are an error, not a hang or an out-of-memory abort.

use std::collections::HashMap;
use std::io::Cursor;

use glam::{DAffine3, DMat3, DVec3};
use threemf::model::{Model, Object, Unit};

use super::{IoError, Location, MeshFormat, check_count};
use crate::geometry::mesh::Mesh;

const FORMAT: MeshFormat = MeshFormat::ThreeMf;
/// Largest total inflated size of the XML model parts.
const MAX_MODEL_BYTES: u64 = 1 << 31;
/// Deepest component nesting followed; deeper (or cyclic) references are an error.
const MAX_COMPONENT_DEPTH: usize = 32;
/// Most object placements (build items and components, followed recursively) in a package.
/// The depth limit alone does not bound the work: a chain of objects that each place the
/// previous one twice asks for 2^32 placements from a few kilobytes.
const MAX_PLACEMENTS: u64 = 1 << 20;
/// Most vertices and triangles that placing objects more than once may add beyond those the
/// package stores. Instancing is the one way a 3MF mesh outgrows its file; this keeps the
/// memory it can take to a few hundred megabytes.
const MAX_INSTANCED_ELEMENTS: u64 = 1 << 24;

/// Reads a 3MF package.
pub(super) fn read(bytes: &[u8]) -> Result<Mesh, IoError> {
    check_package(bytes)?;
    let models = threemf::read(Cursor::new(bytes)).map_err(|e| {
        IoError::parse(
            FORMAT,
            Location::Unspecified,
            format!("cannot read the package: {}", describe(&e)),
        )
    })?;
    let stored: u64 = models
        .iter()
        .flat_map(|model| &model.resources.object)
        .filter_map(|object| object.mesh.as_ref())
        .map(|part| (part.vertices.vertex.len() + part.triangles.triangle.len()) as u64)
        .sum();
    let mut budget = Budget {
        placements: 0,
        element_limit: stored.saturating_add(MAX_INSTANCED_ELEMENTS),
    };
    let mut mesh = Mesh::default();
    for model in &models {
        let scale = millimetres_per_unit(&model.unit);
        let objects: HashMap<usize, &Object> =
            model.resources.object.iter().map(|o| (o.id, o)).collect();
        let to_millimetres = DAffine3::from_scale(DVec3::splat(scale));
        if model.build.item.is_empty() {
            for object in &model.resources.object {
                add_object_mesh(&mut mesh, object, to_millimetres, &budget)?;
            }
            continue;
        }
        for item in &model.build.item {
            let placement = to_millimetres * affine(item.transform.as_ref());
            add_object(
                &mut mesh,
                &objects,
                item.objectid,
                placement,
                0,
                &mut budget,
            )?;
        }
    }
    Ok(mesh)
}

/// Bounds the inflated size of the model parts before anything is inflated.
fn check_package(bytes: &[u8]) -> Result<(), IoError> {
    let archive = zip::ZipArchive::new(Cursor::new(bytes)).map_err(|e| {
        IoError::parse(
            FORMAT,
            Location::Unspecified,
            format!("not a valid ZIP package: {e}"),
        )
    })?;
    let mut total: u64 = 0;
    for index in 0..archive.len() {
        let entry = archive.by_index_data(index).map_err(|e| {
            IoError::parse(
                FORMAT,
                Location::Unspecified,
                format!("damaged ZIP directory: {e}"),
            )
        })?;
        // threemf inflates the entries whose names end in ".model" (and fails on unreadable names).
        let Ok(name) = entry.name() else { continue };
        if !name.ends_with(".model") {
            continue;
        }
        total = total.saturating_add(entry.size());
        if total > MAX_MODEL_BYTES {
            return Err(IoError::parse(
                FORMAT,
                Location::Entry(name.into_owned()),
                format!("the model parts inflate to more than {MAX_MODEL_BYTES} bytes"),
            ));
        }
    }
    Ok(())
}

/// threemf's error and its causes in one line (its own messages are generic).
fn describe(error: &dyn std::error::Error) -> String {
    let mut text = error.to_string();
    let mut source = error.source();
    while let Some(cause) = source {
        text.push_str(": ");
        text.push_str(&cause.to_string());
        source = cause.source();
    }
    text
}

fn millimetres_per_unit(unit: &Unit) -> f64 {
    match unit {
        Unit::Micron => 0.001,
        Unit::Millimeter => 1.0,
        Unit::Centimeter => 10.0,
        Unit::Inch => 25.4,
        Unit::Foot => 304.8,
        Unit::Meter => 1000.0,
    }
}

/// A 3MF transform: 12 numbers `m00 m01 m02 m10 m11 m12 m20 m21 m22 m30 m31 m32` applied to row
/// vectors, so the columns of glam's matrix are 3MF's rows; identity when absent.
fn affine(transform: Option<&[f64; 12]>) -> DAffine3 {
    match transform {
        None => DAffine3::IDENTITY,
        Some(m) => DAffine3::from_mat3_translation(
            DMat3::from_cols(
                DVec3::new(m[0], m[1], m[2]),
                DVec3::new(m[3], m[4], m[5]),
                DVec3::new(m[6], m[7], m[8]),
            ),
            DVec3::new(m[9], m[10], m[11]),
        ),
    }
}

/// How much of what a package may place has been used.
struct Budget {
    /// Objects placed so far.
    placements: u64,
    /// The most vertices plus triangles the merged mesh may reach.
    element_limit: u64,
}

/// A [`IoError::TooLarge`] for a limit of this module.
fn too_large(what: &'static str, count: u64, limit: u64) -> IoError {
    IoError::TooLarge {
        file: None,
        format: FORMAT,
        location: Location::Unspecified,
        what,
        count,
        limit,
    }
}

/// Places object `id` through `placement`, following components.
fn add_object(
    mesh: &mut Mesh,
    objects: &HashMap<usize, &Object>,
    id: usize,
    placement: DAffine3,
    depth: usize,
    budget: &mut Budget,
) -> Result<(), IoError> {
    let error = |message: String| IoError::parse(FORMAT, Location::Unspecified, message);
    budget.placements += 1;
    if budget.placements > MAX_PLACEMENTS {
        return Err(too_large(
            "object placements",
            budget.placements,
            MAX_PLACEMENTS,
        ));
    }
    if depth > MAX_COMPONENT_DEPTH {
        return Err(error(format!(
            "components nest deeper than {MAX_COMPONENT_DEPTH} levels (or refer to themselves), at object {id}"
        )));
    }
    let object = objects.get(&id).ok_or_else(|| {
        error(format!(
            "a reference to object {id}, which the model does not define"
        ))
    })?;
    add_object_mesh(mesh, object, placement, budget)?;
    if let Some(components) = &object.components {
        for component in &components.component {
            let inner = placement * affine(component.transform.as_ref());
            add_object(mesh, objects, component.objectid, inner, depth + 1, budget)?;
        }
    }
    Ok(())
}

/// Appends an object's own mesh (if it has one) through `placement`.
fn add_object_mesh(
    mesh: &mut Mesh,
    object: &Object,
    placement: DAffine3,
    budget: &Budget,
) -> Result<(), IoError> {
    let Some(part) = &object.mesh else {
        return Ok(());
    };
    let offset = mesh.positions.len();
    let vertex_count = part.vertices.vertex.len();
    let elements =
        (offset + vertex_count + mesh.triangles.len() + part.triangles.triangle.len()) as u64;
    if elements > budget.element_limit {
        return Err(too_large(
            "placed vertices and triangles",
            elements,
            budget.element_limit,
        ));
    }
    check_count(
        FORMAT,
        || Location::Unspecified,
        "vertices",
        (offset + vertex_count) as u64,
    )?;
    check_count(
        FORMAT,
        || Location::Unspecified,
        "triangles",
        (mesh.triangles.len() + part.triangles.triangle.len()) as u64,
    )?;
    mesh.positions.extend(part.vertices.vertex.iter().map(|v| {
        let p = placement.transform_point3(DVec3::new(v.x, v.y, v.z));
        [p.x as f32, p.y as f32, p.z as f32]
    }));
    for (t, triangle) in part.triangles.triangle.iter().enumerate() {
        let corners = [triangle.v1, triangle.v2, triangle.v3];
        if let Some(&bad) = corners.iter().find(|&&i| i >= vertex_count) {
            return Err(IoError::parse(
                FORMAT,
                Location::Unspecified,
                format!(
                    "triangle {} of object {} refers to vertex {bad}, but the object has {vertex_count} vertices",
                    t + 1,
                    object.id
                ),
            ));
        }
        mesh.triangles.push(corners.map(|i| (offset + i) as u32));
    }
    Ok(())
}

/// A 3MF package with one object, in millimetres.
pub(super) fn write(mesh: &Mesh) -> Result<Vec<u8>, IoError> {
    let part = threemf::Mesh {
        vertices: threemf::model::Vertices {
            vertex: mesh
                .positions
                .iter()
                .map(|&[x, y, z]| threemf::model::Vertex {
                    x: x.into(),
                    y: y.into(),
                    z: z.into(),
                })
                .collect(),
        },
        triangles: threemf::model::Triangles {
            triangle: mesh
                .triangles
                .iter()
                .map(|&[a, b, c]| threemf::model::Triangle {
                    v1: a as usize,
                    v2: b as usize,
                    v3: c as usize,
                })
                .collect(),
        },
    };
    let model = Model {
        unit: Unit::Millimeter,
        ..Model::from(part)
    };
    let mut bytes = Cursor::new(Vec::new());
    threemf::write(&mut bytes, model).map_err(|e| {
        IoError::parse(
            FORMAT,
            Location::Unspecified,
            format!("cannot build the package: {}", describe(&e)),
        )
    })?;
    Ok(bytes.into_inner())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::io::read_mesh_bytes;
    use crate::geometry::io::tests::assert_same_mesh;
    use crate::geometry::mesh::tests::unit_cube;
    use std::io::Write;

    /// A package holding `model_xml` as its model part.
    fn package(model_xml: &str) -> Vec<u8> {
        let mut zip = zip::ZipWriter::new(Cursor::new(Vec::new()));
        let options = zip::write::SimpleFileOptions::default();
        zip.start_file("3D/3dmodel.model", options).unwrap();
        zip.write_all(model_xml.as_bytes()).unwrap();
        zip.finish().unwrap().into_inner()
    }

    const TRIANGLE_OBJECT: &str = r#"<object id="1" type="model"><mesh><vertices><vertex x="0" y="0" z="0"/><vertex x="1" y="0" z="0"/><vertex x="0" y="1" z="0"/></vertices><triangles><triangle v1="0" v2="1" v3="2"/></triangles></mesh></object>"#;

    fn model(unit: &str, resources: &str, build: &str) -> String {
        format!(
            r#"<?xml version="1.0" encoding="UTF-8"?><model unit="{unit}" xmlns="http://schemas.microsoft.com/3dmanufacturing/core/2015/02"><resources>{resources}</resources><build>{build}</build></model>"#
        )
    }

    #[test]
    fn items_components_transforms_and_units() {
        let resources = format!(
            r#"{TRIANGLE_OBJECT}<object id="2" type="model"><components><component objectid="1" transform="1 0 0 0 1 0 0 0 1 10 0 0"/><component objectid="1"/></components></object>"#
        );
        let build = r#"<item objectid="2" transform="0 1 0 -1 0 0 0 0 1 0 0 5"/>"#;
        let mesh =
            read_mesh_bytes(&package(&model("centimeter", &resources, build)), FORMAT).unwrap();
        assert_eq!(mesh.triangles, [[0, 1, 2], [3, 4, 5]]);
        // Row-vector convention: (x, y, z) -> (-y, x, z) + (0, 0, 5), after the component's
        // +10 x, all in centimetres.
        let expected = [
            [0.0, 100.0, 50.0],
            [0.0, 110.0, 50.0],
            [-10.0, 100.0, 50.0],
            [0.0, 0.0, 50.0],
            [0.0, 10.0, 50.0],
            [-10.0, 0.0, 50.0],
        ];
        for (p, e) in mesh.positions.iter().zip(expected) {
            assert!(
                p.iter().zip(e).all(|(a, b)| (a - b).abs() < 1e-4),
                "{p:?} vs {e:?}"
            );
        }
    }

    #[test]
    fn malformed_packages_are_errors() {
        let cube = write(&unit_cube()).unwrap();
        assert_same_mesh(&unit_cube(), &read_mesh_bytes(&cube, FORMAT).unwrap(), 0.0);
        for bytes in [
            cube[..cube.len() / 2].to_vec(),
            b"PK\x03\x04 definitely not a zip".to_vec(),
            package("<model><resources>"),
            package(&model(
                "millimeter",
                TRIANGLE_OBJECT,
                r#"<item objectid="9"/>"#,
            )),
            package(&model(
                "millimeter",
                &TRIANGLE_OBJECT.replace(r#"v3="2""#, r#"v3="3""#),
                "",
            )),
            package(&model(
                "millimeter",
                &TRIANGLE_OBJECT.replace(r#"y="1""#, r#"y="one""#),
                "",
            )),
        ] {
            let err = read_mesh_bytes(&bytes, FORMAT).unwrap_err();
            assert!(matches!(err, IoError::Parse { .. }), "{err:?}");
        }
        let cyclic = r#"<object id="1" type="model"><components><component objectid="1"/></components></object>"#;
        let err = read_mesh_bytes(
            &package(&model("millimeter", cyclic, r#"<item objectid="1"/>"#)),
            FORMAT,
        )
        .unwrap_err();
        assert!(err.to_string().contains("nest deeper"), "{err}");
        let nan = TRIANGLE_OBJECT.replace(r#"x="1""#, r#"x="NaN""#);
        let err = read_mesh_bytes(&package(&model("millimeter", &nan, "")), FORMAT).unwrap_err();
        assert!(matches!(err, IoError::Invalid { .. }), "{err:?}");
    }

    #[test]
    fn zip_bombs_are_refused_before_inflating() {
        // A real bomb takes seconds to build; the check reads only the central directory, so
        // declaring a 4 GB model part there is the same test.
        let mut bytes = package(&model("millimeter", TRIANGLE_OBJECT, ""));
        let directory = bytes.windows(4).position(|w| w == b"PK\x01\x02").unwrap();
        bytes[directory + 24..directory + 28].copy_from_slice(&0xF000_0000u32.to_le_bytes());
        let err = read_mesh_bytes(&bytes, FORMAT).unwrap_err();
        assert!(
            matches!(&err, IoError::Parse { location: Location::Entry(name), .. } if name == "3D/3dmodel.model"),
            "{err:?}"
        );
    }
}
