//! PLY via ply-rs-bw: ASCII, binary little endian and binary big endian are read; binary little
//! endian is written (by hand: the layout is fixed and tiny).
//!
//! The header is parsed by ply-rs-bw; the payload is read one element at a time with ply-rs-bw's
//! element readers, so each vertex and face is converted as soon as it is read (no per-element
//! maps kept in memory), errors can name the line or byte offset of the element at fault, and
//! memory is reserved only for what the remaining bytes can hold, whatever the header claims.

use std::io::Cursor;

use ply_rs_bw::parser::{Parser, Reader};
use ply_rs_bw::ply::{
    ElementDef, Encoding, Header, Property, PropertyAccess, PropertyAccessResult, PropertyType,
    ScalarType,
};

use super::{IoError, Location, MeshFormat, capacity_for, check_count, numbered_lines};
use crate::geometry::mesh::Mesh;

const FORMAT: MeshFormat = MeshFormat::Ply;
/// Names the face element's index list goes by.
const INDEX_LISTS: [&str; 2] = ["vertex_indices", "vertex_index"];

/// The properties of one element that matter here; everything else is ignored as it is read.
#[derive(Default)]
struct Record {
    xyz: [Option<f64>; 3],
    indices: Option<Property>,
}

impl PropertyAccess for Record {
    fn new() -> Self {
        Self::default()
    }

    fn set_property(&mut self, name: &str, property: Property) -> PropertyAccessResult {
        let axis = match name {
            "x" => 0,
            "y" => 1,
            "z" => 2,
            _ if INDEX_LISTS.contains(&name) => {
                self.indices = Some(property);
                return PropertyAccessResult::Set;
            }
            _ => return PropertyAccessResult::Ignored,
        };
        self.xyz[axis] = scalar(&property);
        PropertyAccessResult::Set
    }
}

/// A scalar property as `f64` (`None` for lists).
fn scalar(property: &Property) -> Option<f64> {
    Some(match *property {
        Property::Char(v) => v.into(),
        Property::UChar(v) => v.into(),
        Property::Short(v) => v.into(),
        Property::UShort(v) => v.into(),
        Property::Int(v) => v.into(),
        Property::UInt(v) => v.into(),
        Property::Float(v) => v.into(),
        Property::Double(v) => v,
        _ => return None,
    })
}

/// An integer list property as `i64`s (`None` for scalars and float lists).
fn index_list(property: &Property) -> Option<Vec<i64>> {
    fn widen<T: Copy + Into<i64>>(values: &[T]) -> Vec<i64> {
        values.iter().map(|&v| v.into()).collect()
    }
    Some(match property {
        Property::ListChar(v) => widen(v),
        Property::ListUChar(v) => widen(v),
        Property::ListShort(v) => widen(v),
        Property::ListUShort(v) => widen(v),
        Property::ListInt(v) => widen(v),
        Property::ListUInt(v) => widen(v),
        _ => return None,
    })
}

fn is_integer(scalar: &ScalarType) -> bool {
    !matches!(scalar, ScalarType::Float | ScalarType::Double)
}

fn scalar_bytes(scalar: &ScalarType) -> usize {
    match scalar {
        ScalarType::Char | ScalarType::UChar => 1,
        ScalarType::Short | ScalarType::UShort => 2,
        ScalarType::Int | ScalarType::UInt | ScalarType::Float => 4,
        ScalarType::Double => 8,
    }
}

/// The fewest bytes a binary element can take (lists may be empty).
fn min_binary_bytes(element: &ElementDef) -> usize {
    element
        .properties
        .values()
        .map(|p| match &p.data_type {
            PropertyType::Scalar(s) => scalar_bytes(s),
            PropertyType::List(count, _) => scalar_bytes(count),
        })
        .sum()
}

/// What an element is for this reader.
#[derive(Clone, Copy, PartialEq)]
enum Role {
    Vertex,
    Face,
    Other,
}

fn role(element: &ElementDef) -> Role {
    match element.name.as_str() {
        "vertex" => Role::Vertex,
        "face" => Role::Face,
        _ => Role::Other,
    }
}

/// The 1-based header line declaring `element <name>`, for messages about it.
fn header_line_of(bytes: &[u8], name: &str) -> Location {
    let wanted = format!("element {name} ");
    numbered_lines(bytes)
        .take_while(|(_, line)| !line.starts_with(b"end_header"))
        .find(|(_, line)| line.starts_with(wanted.as_bytes()))
        .map_or(Location::Unspecified, |(number, _)| Location::Line(number))
}

/// ply-rs-bw messages carry tab-indented detail lines with the parser's internals; a person
/// needs the first line and the offending text.
fn tidy(message: &str) -> String {
    let mut lines = message.lines();
    let mut tidy = lines
        .next()
        .unwrap_or_default()
        .trim()
        .trim_end_matches('.')
        .to_string();
    for detail in lines {
        let detail = detail.trim();
        for label in ["String:", "Value:"] {
            if let Some(text) = detail.strip_prefix(label) {
                tidy.push_str(&format!(" ({})", text.trim().trim_matches('\'').trim()));
            }
        }
    }
    tidy
}

/// Reads PLY.
pub(super) fn read(bytes: &[u8]) -> Result<Mesh, IoError> {
    let parser = Parser::<Record>::new();
    let mut reader = Reader::new(Cursor::new(bytes));
    let header = parser.read_header(&mut reader).map_err(|e| {
        let line = e.line().unwrap_or(reader.line()).max(1);
        IoError::parse(
            FORMAT,
            Location::Line(line),
            tidy(&e.to_string().replacen(&format!("Line {line}: "), "", 1)),
        )
    })?;
    let header_lines = reader.line().saturating_sub(1);
    let payload_start = reader.get_ref().position() as usize;
    let layout = Layout::check(&header, bytes)?;
    if !layout.has_faces {
        // A point cloud, or a mesh stored with some other element: nothing to triangulate.
        return Err(IoError::empty(FORMAT));
    }
    let mut mesh = Mesh {
        positions: Vec::new(),
        triangles: Vec::new(),
    };
    let remaining = bytes.len() - payload_start;
    let mut payload = match header.encoding {
        Encoding::Ascii => Payload::Ascii {
            lines: Box::new(
                numbered_lines(&bytes[payload_start..]).map(move |(n, l)| (n + header_lines, l)),
            ),
            last_line: header_lines,
        },
        Encoding::BinaryLittleEndian => Payload::Binary {
            cursor: Cursor::new(bytes),
            big_endian: false,
        },
        Encoding::BinaryBigEndian => Payload::Binary {
            cursor: Cursor::new(bytes),
            big_endian: true,
        },
    };
    if let Payload::Binary { cursor, .. } = &mut payload {
        cursor.set_position(payload_start as u64);
    }
    for element in header.elements.values() {
        let role = role(element);
        let min_bytes = match payload {
            Payload::Ascii { .. } => 2,
            Payload::Binary { .. } => min_binary_bytes(element).max(1),
        };
        match role {
            Role::Vertex => {
                mesh.positions
                    .reserve(capacity_for(element.count as u64, remaining, min_bytes))
            }
            Role::Face => {
                mesh.triangles
                    .reserve(capacity_for(element.count as u64, remaining, min_bytes))
            }
            Role::Other => {}
        }
        if element.properties.is_empty() && matches!(payload, Payload::Binary { .. }) {
            // Nothing to read, however many there are.
            continue;
        }
        for index in 0..element.count {
            let (record, location) = payload.next(&parser, element, index)?;
            match role {
                Role::Vertex => {
                    let [x, y, z] = record.xyz.map(|c| c.unwrap_or(f64::NAN) as f32);
                    if !(x.is_finite() && y.is_finite() && z.is_finite()) {
                        return Err(IoError::parse(
                            FORMAT,
                            location,
                            format!("vertex {} has a non-finite coordinate", index + 1),
                        ));
                    }
                    mesh.positions.push([x, y, z]);
                }
                Role::Face => {
                    let indices = record
                        .indices
                        .as_ref()
                        .and_then(index_list)
                        .unwrap_or_default();
                    add_face(&mut mesh, &indices, layout.vertices, index, location)?;
                }
                Role::Other => {}
            }
        }
    }
    Ok(mesh)
}

/// The elements the header declares, checked before any payload is read.
struct Layout {
    /// Declared vertex count.
    vertices: usize,
    /// Whether there is a face element.
    has_faces: bool,
}

impl Layout {
    fn check(header: &Header, bytes: &[u8]) -> Result<Layout, IoError> {
        for element in header.elements.values() {
            check_count(
                FORMAT,
                || header_line_of(bytes, &element.name),
                "elements",
                element.count as u64,
            )?;
        }
        let error = |name: &str, message: String| {
            IoError::parse(FORMAT, header_line_of(bytes, name), message)
        };
        let vertex = header.elements.get("vertex");
        let face = header.elements.get("face");
        if let Some(vertex) = vertex {
            for axis in ["x", "y", "z"] {
                match vertex.properties.get(axis).map(|p| &p.data_type) {
                    Some(PropertyType::Scalar(_)) => {}
                    Some(PropertyType::List(..)) => {
                        return Err(error(
                            "vertex",
                            format!("vertex property '{axis}' is a list, not a number"),
                        ));
                    }
                    None => {
                        return Err(error(
                            "vertex",
                            format!("the vertex element has no '{axis}' property"),
                        ));
                    }
                }
            }
        }
        let Some(face) = face else {
            return Ok(Layout {
                vertices: vertex.map_or(0, |v| v.count),
                has_faces: false,
            });
        };
        let lists: Vec<_> = INDEX_LISTS
            .iter()
            .filter_map(|name| face.properties.get(*name))
            .collect();
        match lists.as_slice() {
            [] => {
                return Err(error(
                    "face",
                    "the face element has no 'vertex_indices' list".into(),
                ));
            }
            [list] => match &list.data_type {
                PropertyType::List(count, item) if is_integer(count) && is_integer(item) => {}
                _ => {
                    return Err(error(
                        "face",
                        format!("face property '{}' must be a list of integers", list.name),
                    ));
                }
            },
            _ => {
                return Err(error(
                    "face",
                    "the face element has both 'vertex_indices' and 'vertex_index'".into(),
                ));
            }
        }
        let Some(vertex) = vertex else {
            return Err(error(
                "face",
                "the file has faces but no vertex element".into(),
            ));
        };
        Ok(Layout {
            vertices: vertex.count,
            has_faces: true,
        })
    }
}

/// The payload being read, element after element.
enum Payload<'a> {
    Ascii {
        lines: Box<dyn Iterator<Item = (usize, &'a [u8])> + 'a>,
        last_line: usize,
    },
    Binary {
        cursor: Cursor<&'a [u8]>,
        big_endian: bool,
    },
}

impl Payload<'_> {
    /// Reads element number `index` (from 0) of `element`, and where it starts.
    fn next(
        &mut self,
        parser: &Parser<Record>,
        element: &ElementDef,
        index: usize,
    ) -> Result<(Record, Location), IoError> {
        let what = |index: usize| format!("{} {} of {}", element.name, index + 1, element.count);
        match self {
            Payload::Ascii { lines, last_line } => {
                let (number, line) = loop {
                    let Some((number, line)) = lines.next() else {
                        return Err(IoError::parse(
                            FORMAT,
                            Location::Line(*last_line),
                            format!("the file ends before {}", what(index)),
                        ));
                    };
                    *last_line = number;
                    if !line.trim_ascii().is_empty() {
                        break (number, line);
                    }
                };
                let error =
                    |message: String| IoError::parse(FORMAT, Location::Line(number), message);
                let text = std::str::from_utf8(line)
                    .map_err(|_| error("the line is not valid UTF-8 text".into()))?;
                let record = parser.read_ascii_element(text, element).map_err(|e| {
                    error(format!(
                        "cannot read {}: {}",
                        what(index),
                        tidy(&e.to_string())
                    ))
                })?;
                Ok((record, Location::Line(number)))
            }
            Payload::Binary { cursor, big_endian } => {
                let start = cursor.position();
                let result = if *big_endian {
                    parser.read_big_endian_element(cursor, element)
                } else {
                    parser.read_little_endian_element(cursor, element)
                };
                let location = Location::Byte(start);
                match result {
                    Ok(record) => Ok((record, location)),
                    Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => Err(IoError::parse(
                        FORMAT,
                        location,
                        format!("the file ends inside {}", what(index)),
                    )),
                    Err(e) => Err(IoError::parse(
                        FORMAT,
                        location,
                        format!("cannot read {}: {}", what(index), tidy(&e.to_string())),
                    )),
                }
            }
        }
    }
}

/// Fan-triangulates face number `face` (from 0); faces with fewer than 3 corners add nothing.
fn add_face(
    mesh: &mut Mesh,
    indices: &[i64],
    vertices: usize,
    face: usize,
    location: Location,
) -> Result<(), IoError> {
    if let Some(&bad) = indices
        .iter()
        .find(|&&i| i < 0 || i as u64 >= vertices as u64)
    {
        return Err(IoError::parse(
            FORMAT,
            location,
            format!(
                "face {} refers to vertex {bad}, but the file declares {vertices} vertices",
                face + 1
            ),
        ));
    }
    let corner = |k: usize| indices[k] as u32;
    for k in 1..indices.len().saturating_sub(1) {
        mesh.triangles.push([corner(0), corner(k), corner(k + 1)]);
        check_count(
            FORMAT,
            || location.clone(),
            "triangles",
            mesh.triangles.len() as u64,
        )?;
    }
    Ok(())
}

/// Binary little-endian PLY: float x, y, z and a `uchar`-counted `uint` index list.
pub(super) fn write(mesh: &Mesh) -> Vec<u8> {
    let header = format!(
        "ply\nformat binary_little_endian 1.0\ncomment written by shapemend\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\nelement face {}\nproperty list uchar uint vertex_indices\nend_header\n",
        mesh.positions.len(),
        mesh.triangles.len()
    );
    let mut bytes =
        Vec::with_capacity(header.len() + 12 * mesh.positions.len() + 13 * mesh.triangles.len());
    bytes.extend_from_slice(header.as_bytes());
    for p in &mesh.positions {
        for c in p {
            bytes.extend_from_slice(&c.to_le_bytes());
        }
    }
    for t in &mesh.triangles {
        bytes.push(3);
        for i in t {
            bytes.extend_from_slice(&i.to_le_bytes());
        }
    }
    bytes
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::geometry::io::read_mesh_bytes;
    use crate::geometry::io::tests::{assert_same_mesh, awkward_cube};
    use crate::geometry::mesh::tests::unit_cube;
    use std::fmt::Write;

    /// ASCII PLY with double coordinates, a colour, an `int` index list named `vertex_index`
    /// and an extra element, to exercise the variants.
    pub(crate) fn ascii_ply(mesh: &Mesh) -> String {
        let mut text = format!(
            "ply\r\nformat ascii 1.0\r\ncomment test\r\nelement vertex {}\r\nproperty double x\r\nproperty double y\r\nproperty double z\r\nproperty uchar red\r\nelement face {}\r\nproperty list uchar int vertex_index\r\nproperty float quality\r\nelement edge 1\r\nproperty int vertex1\r\nproperty int vertex2\r\nend_header\r\n",
            mesh.positions.len(),
            mesh.triangles.len()
        );
        for [x, y, z] in &mesh.positions {
            let _ = writeln!(text, "{x} {y} {z} 255");
        }
        for [a, b, c] in &mesh.triangles {
            let _ = writeln!(text, "3 {a} {b} {c} 0.5");
        }
        text.push_str("0 1\n");
        text
    }

    /// Binary big-endian PLY with double coordinates and `ushort`-counted `int` indices.
    pub(crate) fn big_endian_ply(mesh: &Mesh) -> Vec<u8> {
        let mut bytes = format!(
            "ply\nformat binary_big_endian 1.0\nelement vertex {}\nproperty double x\nproperty double y\nproperty double z\nelement face {}\nproperty list ushort int vertex_indices\nend_header\n",
            mesh.positions.len(),
            mesh.triangles.len()
        )
        .into_bytes();
        for p in &mesh.positions {
            for c in p {
                bytes.extend_from_slice(&f64::from(*c).to_be_bytes());
            }
        }
        for t in &mesh.triangles {
            bytes.extend_from_slice(&3u16.to_be_bytes());
            for &i in t {
                bytes.extend_from_slice(&(i as i32).to_be_bytes());
            }
        }
        bytes
    }

    fn parse_error(bytes: &[u8]) -> (Location, String) {
        match read_mesh_bytes(bytes, FORMAT) {
            Err(IoError::Parse {
                location, message, ..
            }) => (location, message),
            other => panic!("expected a parse error, got {other:?}"),
        }
    }

    #[test]
    fn every_encoding_reads() {
        for mesh in [unit_cube(), awkward_cube()] {
            assert_same_mesh(
                &mesh,
                &read_mesh_bytes(ascii_ply(&mesh).as_bytes(), FORMAT).unwrap(),
                0.0,
            );
            assert_same_mesh(
                &mesh,
                &read_mesh_bytes(&big_endian_ply(&mesh), FORMAT).unwrap(),
                0.0,
            );
            assert_same_mesh(&mesh, &read_mesh_bytes(&write(&mesh), FORMAT).unwrap(), 0.0);
        }
    }

    #[test]
    fn polygons_are_fanned() {
        let text = "ply\nformat ascii 1.0\nelement vertex 5\nproperty float x\nproperty float y\nproperty float z\nelement face 2\nproperty list uchar uint vertex_indices\nend_header\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n0.5 2 0\n4 0 1 2 3\n2 3 4\n";
        let mesh = read_mesh_bytes(text.as_bytes(), FORMAT).unwrap();
        assert_eq!(mesh.triangles, [[0, 1, 2], [0, 2, 3]]);
        assert_eq!(mesh.positions.len(), 5);
    }

    #[test]
    fn lying_headers_are_errors() {
        // Binary: far more vertices than bytes.
        let mesh = unit_cube();
        let good = write(&mesh);
        let lying = String::from_utf8_lossy(&good).replacen(
            "element vertex 8",
            "element vertex 2000000000",
            1,
        );
        let header_end = lying.find("end_header\n").unwrap() + "end_header\n".len();
        let mut bytes = lying.as_bytes()[..header_end].to_vec();
        bytes.extend_from_slice(&good[good.len() - (12 * 8 + 13 * 12)..]);
        let (location, message) = parse_error(&bytes);
        assert!(
            message.contains("ends inside vertex 22 of 2000000000"),
            "{message}"
        );
        assert_eq!(location, Location::Byte(bytes.len() as u64));

        // ASCII: more faces than lines.
        let text = ascii_ply(&mesh).replacen("element face 12", "element face 13", 1);
        let (location, message) = parse_error(text.as_bytes());
        assert!(
            message.contains("the file ends before edge 1 of 1"),
            "{message}"
        );
        assert!(matches!(location, Location::Line(_)));

        // Beyond the limit.
        let text = ascii_ply(&mesh).replacen("element vertex 8", "element vertex 99999999999", 1);
        assert!(matches!(
            read_mesh_bytes(text.as_bytes(), FORMAT),
            Err(IoError::TooLarge {
                location: Location::Line(4),
                ..
            })
        ));
    }

    #[test]
    fn bad_content_names_its_place() {
        let mesh = unit_cube();
        let text = ascii_ply(&mesh).replacen("3 0 2 1 0.5", "3 0 2 8 0.5", 1);
        let (location, message) = parse_error(text.as_bytes());
        assert_eq!(location, Location::Line(16 + 8));
        assert!(message.contains("refers to vertex 8"), "{message}");

        let text = ascii_ply(&mesh).replacen("1 0 0 255", "1 zero 0 255", 1);
        let (location, _) = parse_error(text.as_bytes());
        assert_eq!(location, Location::Line(17));

        let mut bytes = write(&mesh);
        let header_len = bytes.len() - (12 * 8 + 13 * 12);
        let last_face = bytes.len() - 13;
        bytes[last_face + 1..last_face + 5].copy_from_slice(&u32::MAX.to_le_bytes());
        let (location, message) = parse_error(&bytes);
        assert_eq!(location, Location::Byte(last_face as u64));
        assert!(message.contains("face 12"), "{message}");
        bytes = write(&mesh);
        bytes[header_len..header_len + 4].copy_from_slice(&f32::INFINITY.to_le_bytes());
        let (location, _) = parse_error(&bytes);
        assert_eq!(location, Location::Byte(header_len as u64));

        let (location, message) =
            parse_error(b"ply\nformat ascii 1.0\nelemnt vertex 3\nend_header\n");
        assert_eq!(location, Location::Line(3));
        assert!(message.contains("elemnt vertex 3"), "{message}");
        let (location, _) = parse_error(b"not a ply file\n");
        assert_eq!(location, Location::Line(1));
        let text = "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nelement face 0\nproperty list uchar int vertex_indices\nend_header\n0 0\n";
        let (location, message) = parse_error(text.as_bytes());
        assert_eq!(location, Location::Line(3));
        assert!(message.contains("'z'"), "{message}");
        let text = "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar float vertex_indices\nend_header\n0 0 0\n";
        assert_eq!(parse_error(text.as_bytes()).0, Location::Line(7));
    }

    #[test]
    fn point_clouds_are_empty() {
        let text = "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\n1 1 1\n";
        assert!(matches!(
            read_mesh_bytes(text.as_bytes(), FORMAT),
            Err(IoError::Empty { .. })
        ));
    }
}
