//! STL: binary (read and written) and ASCII (read).
//!
//! Both layouts are parsed here rather than by `stl_io::read_stl`: stl_io takes a file for ASCII
//! whenever its first line is text starting with `solid `, which binary files whose free-text
//! header reads `solid <name>` followed by a line break also satisfy, and its binary reader is
//! private, so such files cannot be read with it at all; its ASCII reader also reports no line
//! numbers and rejects a bare `solid` line. stl_io still writes the binary triangles, and the
//! tests check this reader against `stl_io::read_stl` on files stl_io handles.
//!
//! Facet normals are not read (they are often wrong, and anything needing normals derives them
//! from the corners); the writer computes them. STL stores every triangle with its own three
//! corners, so the soup is welded on exact
//! equality ([`Mesh::welded`] with tolerance 0), which also drops triangles with repeated
//! corners.

use glam::Vec3;

use super::{IoError, Location, MeshFormat, byte_tokens, check_count, numbered_lines, quoted};
use crate::geometry::mesh::Mesh;

const FORMAT: MeshFormat = MeshFormat::Stl;
const HEADER_BYTES: usize = 80;
/// Header plus the little-endian triangle count.
const PREAMBLE_BYTES: usize = HEADER_BYTES + 4;
/// Normal, three corners (12 little-endian f32) and a 2-byte attribute.
const TRIANGLE_BYTES: usize = 50;
/// How much of the start is checked for NUL bytes when telling ASCII from binary.
const SNIFF_BYTES: usize = 1024;
/// What the binary writer puts in the header; it must not start with "solid".
const WRITER_HEADER: &[u8] = b"binary STL written by shapemend";

/// Reads binary or ASCII STL.
pub(super) fn read(bytes: &[u8]) -> Result<Mesh, IoError> {
    let soup = if looks_ascii(bytes) {
        read_ascii(bytes)?
    } else {
        read_binary(bytes)?
    };
    Ok(soup.welded(0.0))
}

/// ASCII when the size is not exactly that of a binary file with the declared triangle count
/// and the text starts with `solid` and holds no NUL byte near the start.
fn looks_ascii(bytes: &[u8]) -> bool {
    if let Some(count) = declared_triangles(bytes)
        && (PREAMBLE_BYTES as u64 + TRIANGLE_BYTES as u64 * u64::from(count)) == bytes.len() as u64
    {
        return false;
    }
    let start = bytes.trim_ascii_start();
    let starts_with_solid = start.len() >= 5 && start[..5].eq_ignore_ascii_case(b"solid");
    starts_with_solid && !bytes[..bytes.len().min(SNIFF_BYTES)].contains(&0)
}

/// The triangle count of a binary header, if the file is long enough to have one.
fn declared_triangles(bytes: &[u8]) -> Option<u32> {
    let count = bytes.get(HEADER_BYTES..PREAMBLE_BYTES)?;
    Some(u32::from_le_bytes(count.try_into().ok()?))
}

fn read_binary(bytes: &[u8]) -> Result<Mesh, IoError> {
    let Some(declared) = declared_triangles(bytes) else {
        return Err(IoError::parse(
            FORMAT,
            Location::Byte(bytes.len() as u64),
            format!(
                "the file has {} bytes, fewer than the 84 of a binary STL header, and is not ASCII STL either (which starts with 'solid')",
                bytes.len()
            ),
        ));
    };
    let available = (bytes.len() - PREAMBLE_BYTES) / TRIANGLE_BYTES;
    if (declared as usize) > available {
        let offset = PREAMBLE_BYTES + available * TRIANGLE_BYTES;
        return Err(IoError::parse(
            FORMAT,
            Location::Byte(offset as u64),
            format!(
                "the header declares {declared} triangles ({} bytes), but the file has {} bytes: it ends inside triangle {}",
                PREAMBLE_BYTES as u64 + TRIANGLE_BYTES as u64 * u64::from(declared),
                bytes.len(),
                available + 1
            ),
        ));
    }
    // The soup numbers every corner, so the corners must fit the index type too.
    check_count(
        FORMAT,
        || Location::Byte(HEADER_BYTES as u64),
        "triangle corners",
        3 * u64::from(declared),
    )?;
    // Bytes after the declared triangles are ignored: some writers pad files.
    let records = bytes[PREAMBLE_BYTES..]
        .chunks_exact(TRIANGLE_BYTES)
        .take(declared as usize);
    let mut soup = Mesh {
        positions: Vec::with_capacity(declared as usize * 3),
        triangles: Vec::with_capacity(declared as usize),
    };
    for (t, record) in records.enumerate() {
        let float =
            |i: usize| f32::from_le_bytes(record[i * 4..i * 4 + 4].try_into().unwrap_or_default());
        for corner in 0..3 {
            let p = [
                float(3 + corner * 3),
                float(4 + corner * 3),
                float(5 + corner * 3),
            ];
            if !p.iter().all(|c| c.is_finite()) {
                let offset = PREAMBLE_BYTES + t * TRIANGLE_BYTES + 12 * (corner + 1);
                return Err(IoError::parse(
                    FORMAT,
                    Location::Byte(offset as u64),
                    format!(
                        "corner {} of triangle {} has a non-finite coordinate",
                        corner + 1,
                        t + 1
                    ),
                ));
            }
            soup.positions.push(p);
        }
        let base = (t * 3) as u32;
        soup.triangles.push([base, base + 1, base + 2]);
    }
    Ok(soup)
}

/// Where the ASCII parser is in the `solid` / `facet` / `outer loop` nesting.
enum State {
    /// Between solids (before the first one, or after an `endsolid`).
    Outside,
    /// Inside a solid, between facets.
    InSolid,
    /// After `facet`, expecting `outer loop`.
    InFacet,
    /// Inside `outer loop`, collecting corners.
    InLoop,
    /// After `endloop`, expecting `endfacet`.
    AfterLoop,
}

fn read_ascii(bytes: &[u8]) -> Result<Mesh, IoError> {
    let error =
        |line: usize, message: String| IoError::parse(FORMAT, Location::Line(line), message);
    // A facet takes at least 7 lines of about 20 bytes.
    let mut soup = Mesh {
        positions: Vec::with_capacity(bytes.len() / 40),
        triangles: Vec::with_capacity(bytes.len() / 140),
    };
    let mut state = State::Outside;
    let mut corners: Vec<[f32; 3]> = Vec::with_capacity(3);
    let mut facet_line = 0;
    let mut last_line = 0;
    for (number, line) in numbered_lines(bytes) {
        last_line = number;
        let mut tokens = byte_tokens(line);
        let Some(keyword) = tokens.next() else {
            continue;
        };
        let is = |word: &str| keyword.eq_ignore_ascii_case(word.as_bytes());
        state = match state {
            State::Outside if is("solid") => State::InSolid,
            State::Outside => {
                return Err(error(
                    number,
                    format!("expected 'solid', found {}", quoted(keyword)),
                ));
            }
            State::InSolid if is("facet") => {
                facet_line = number;
                State::InFacet
            }
            State::InSolid if is("endsolid") => State::Outside,
            State::InSolid => {
                return Err(error(
                    number,
                    format!("expected 'facet' or 'endsolid', found {}", quoted(keyword)),
                ));
            }
            State::InFacet
                if is("outer")
                    && tokens
                        .next()
                        .is_some_and(|t| t.eq_ignore_ascii_case(b"loop")) =>
            {
                corners.clear();
                State::InLoop
            }
            State::InFacet => {
                return Err(error(
                    number,
                    format!("expected 'outer loop', found {}", quoted(line)),
                ));
            }
            State::InLoop if is("vertex") => {
                corners.push(parse_vertex(&mut tokens).map_err(|m| error(number, m))?);
                State::InLoop
            }
            State::InLoop if is("endloop") => {
                if corners.len() < 3 {
                    return Err(error(
                        number,
                        format!(
                            "the facet starting at line {facet_line} has {} corners; it needs 3",
                            corners.len()
                        ),
                    ));
                }
                add_fan(&mut soup, &corners);
                // The soup numbers every corner, so the corners must fit the index type.
                check_count(
                    FORMAT,
                    || Location::Line(number),
                    "triangle corners",
                    soup.positions.len() as u64,
                )?;
                State::AfterLoop
            }
            State::InLoop => {
                return Err(error(
                    number,
                    format!("expected 'vertex' or 'endloop', found {}", quoted(keyword)),
                ));
            }
            State::AfterLoop if is("endfacet") => State::InSolid,
            State::AfterLoop => {
                return Err(error(
                    number,
                    format!("expected 'endfacet', found {}", quoted(keyword)),
                ));
            }
        };
    }
    match state {
        // A missing final `endsolid` is forgiven: every facet before it is complete.
        State::Outside | State::InSolid => Ok(soup),
        State::InFacet | State::InLoop | State::AfterLoop => Err(error(
            last_line,
            format!("the file ends inside the facet starting at line {facet_line}"),
        )),
    }
}

/// The three coordinates after `vertex`.
fn parse_vertex<'a>(tokens: &mut impl Iterator<Item = &'a [u8]>) -> Result<[f32; 3], String> {
    let mut p = [0.0f32; 3];
    for c in &mut p {
        let token = tokens.next().ok_or("a vertex needs three coordinates")?;
        *c = std::str::from_utf8(token)
            .ok()
            .and_then(|t| t.parse::<f32>().ok())
            .ok_or_else(|| format!("{} is not a number", quoted(token)))?;
        if !c.is_finite() {
            return Err(format!("vertex coordinate {} is not finite", quoted(token)));
        }
    }
    if let Some(extra) = tokens.next() {
        return Err(format!(
            "unexpected {} after the three vertex coordinates",
            quoted(extra)
        ));
    }
    Ok(p)
}

/// Appends a facet's corners to the soup, fanning loops with more than three corners.
fn add_fan(soup: &mut Mesh, corners: &[[f32; 3]]) {
    let base = soup.positions.len() as u32;
    soup.positions.extend_from_slice(corners);
    for k in 1..corners.len() as u32 - 1 {
        soup.triangles.push([base, base + k, base + k + 1]);
    }
}

/// Binary STL with an identifying header and unit face normals (zero for degenerate triangles).
pub(super) fn write(mesh: &Mesh) -> Vec<u8> {
    let vertex = |v: Vec3| stl_io::Vertex::new(v.to_array());
    let triangles: Vec<stl_io::Triangle> = mesh
        .corners()
        .map(|[a, b, c]| stl_io::Triangle {
            normal: stl_io::Normal::new((b - a).cross(c - a).normalize_or_zero().to_array()),
            vertices: [vertex(a), vertex(b), vertex(c)],
        })
        .collect();
    let mut bytes = Vec::with_capacity(PREAMBLE_BYTES + TRIANGLE_BYTES * triangles.len());
    // The count fits stl_io's u32 because callers checked MAX_ELEMENTS.
    stl_io::write_stl(&mut bytes, triangles.iter()).expect("writing to a Vec cannot fail");
    bytes[..WRITER_HEADER.len()].copy_from_slice(WRITER_HEADER);
    bytes
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::geometry::io::tests::{assert_same_mesh, awkward_cube};
    use crate::geometry::io::{read_mesh_bytes, write_mesh_bytes};
    use crate::geometry::mesh::tests::unit_cube;
    use std::fmt::Write;

    /// ASCII STL of a mesh, written the way most exporters do.
    pub(crate) fn ascii_stl(mesh: &Mesh) -> String {
        let mut text = String::from("solid test\n");
        for (normal, [a, b, c]) in mesh.triangle_normals().into_iter().zip(mesh.corners()) {
            let _ = writeln!(
                text,
                "  facet normal {} {} {}\n    outer loop",
                normal.x, normal.y, normal.z
            );
            for v in [a, b, c] {
                let _ = writeln!(text, "      vertex {:e} {:e} {:e}", v.x, v.y, v.z);
            }
            text.push_str("    endloop\n  endfacet\n");
        }
        text.push_str("endsolid test\n");
        text
    }

    fn parse_error_at(bytes: &[u8]) -> (Location, String) {
        match read_mesh_bytes(bytes, FORMAT) {
            Err(IoError::Parse {
                location, message, ..
            }) => (location, message),
            other => panic!("expected a parse error, got {other:?}"),
        }
    }

    #[test]
    fn binary_and_ascii_give_the_same_welded_mesh() {
        let mesh = awkward_cube();
        let binary = read_mesh_bytes(&write_mesh_bytes(&mesh, FORMAT).unwrap(), FORMAT).unwrap();
        let ascii = read_mesh_bytes(ascii_stl(&mesh).as_bytes(), FORMAT).unwrap();
        assert_eq!(binary, ascii);
        assert_same_mesh(&mesh, &binary, 0.0);
        assert!(binary.topology().is_watertight());
    }

    #[test]
    fn agrees_with_stl_io() {
        let mesh = awkward_cube();
        for bytes in [
            write_mesh_bytes(&mesh, FORMAT).unwrap(),
            ascii_stl(&mesh).into_bytes(),
        ] {
            let ours = read_mesh_bytes(&bytes, FORMAT).unwrap();
            let theirs = stl_io::read_stl(&mut std::io::Cursor::new(&bytes)).unwrap();
            let theirs = Mesh {
                positions: theirs.vertices.iter().map(|v| v.0).collect(),
                triangles: theirs
                    .faces
                    .iter()
                    .map(|f| f.vertices.map(|i| i as u32))
                    .collect(),
            };
            assert_same_mesh(&theirs, &ours, 0.0);
        }
    }

    #[test]
    fn binary_header_starting_with_solid_is_still_binary() {
        let mut bytes = write_mesh_bytes(&unit_cube(), FORMAT).unwrap();
        // A header exporters really write: the solid's name, a line break, padding.
        bytes[..HEADER_BYTES].fill(b' ');
        bytes[..11].copy_from_slice(b"solid cube\n");
        let mesh = read_mesh_bytes(&bytes, FORMAT).unwrap();
        assert_same_mesh(&unit_cube(), &mesh, 0.0);
        // stl_io takes it for ASCII and fails.
        assert!(stl_io::read_stl(&mut std::io::Cursor::new(&bytes)).is_err());
        // The writer's header never looks like ASCII.
        assert!(
            !write_mesh_bytes(&unit_cube(), FORMAT)
                .unwrap()
                .starts_with(b"solid")
        );
    }

    #[test]
    fn written_normals_point_outwards() {
        let bytes = write_mesh_bytes(&unit_cube(), FORMAT).unwrap();
        let record = &bytes[PREAMBLE_BYTES..PREAMBLE_BYTES + 12];
        let n: Vec<f32> = record
            .chunks(4)
            .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
            .collect();
        // The cube's first triangle lies in z = 0.
        assert_eq!(n, [0.0, 0.0, -1.0]);
        assert_eq!(bytes.len(), PREAMBLE_BYTES + 12 * TRIANGLE_BYTES);
    }

    #[test]
    fn truncated_binary_names_the_offset() {
        let bytes = write_mesh_bytes(&unit_cube(), FORMAT).unwrap();
        let (location, message) = parse_error_at(&bytes[..bytes.len() - 7]);
        assert_eq!(
            location,
            Location::Byte((PREAMBLE_BYTES + 11 * TRIANGLE_BYTES) as u64)
        );
        assert!(
            message.contains("declares 12 triangles") && message.contains("triangle 12"),
            "{message}"
        );
        let (location, _) = parse_error_at(&bytes[..50]);
        assert_eq!(location, Location::Byte(50));
    }

    #[test]
    fn lying_binary_header_is_an_error_not_an_allocation() {
        let mut bytes = write_mesh_bytes(&unit_cube(), FORMAT).unwrap();
        bytes[HEADER_BYTES..PREAMBLE_BYTES].copy_from_slice(&u32::MAX.to_le_bytes());
        let (location, message) = parse_error_at(&bytes);
        assert_eq!(
            location,
            Location::Byte((PREAMBLE_BYTES + 12 * TRIANGLE_BYTES) as u64)
        );
        assert!(message.contains(&u32::MAX.to_string()), "{message}");
    }

    #[test]
    fn non_finite_binary_coordinate_names_the_offset() {
        let mut bytes = write_mesh_bytes(&unit_cube(), FORMAT).unwrap();
        let at = PREAMBLE_BYTES + 2 * TRIANGLE_BYTES + 24 + 4;
        bytes[at..at + 4].copy_from_slice(&f32::NAN.to_le_bytes());
        let (location, message) = parse_error_at(&bytes);
        assert_eq!(location, Location::Byte((at - 4) as u64));
        assert!(message.contains("triangle 3"), "{message}");
    }

    #[test]
    fn bad_ascii_names_the_line() {
        let text = ascii_stl(&unit_cube());
        let bad_float = text.replacen("vertex 0e0 1e0 0e0", "vertex 0e0 1.0.0 0e0", 1);
        assert_ne!(bad_float, text);
        let (location, message) = parse_error_at(bad_float.as_bytes());
        assert_eq!(location, Location::Line(5));
        assert!(message.contains("'1.0.0' is not a number"), "{message}");

        let (location, message) =
            parse_error_at(b"solid\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\n");
        assert_eq!(location, Location::Line(5));
        assert!(
            message.contains("ends inside the facet starting at line 2"),
            "{message}"
        );

        let (location, _) =
            parse_error_at(b"solid a\nfacet normal 0 0 1\nouter loop\nvertex 0 0 inf\n");
        assert_eq!(location, Location::Line(4));
        let (location, _) = parse_error_at(b"solid a\n\n  bogus\n");
        assert_eq!(location, Location::Line(3));
    }

    #[test]
    fn tolerant_ascii_variants() {
        // Bare `solid`, upper case keywords, a quad loop, no final endsolid, CRLF line ends.
        let text = "SOLID\r\nFACET NORMAL 0 0 0\r\nOUTER LOOP\r\nVERTEX 0 0 0\r\nVERTEX 1 0 0\r\nVERTEX 1 1 0\r\nVERTEX 0 1 0\r\nENDLOOP\r\nENDFACET\r\n";
        let mesh = read_mesh_bytes(text.as_bytes(), FORMAT).unwrap();
        assert_eq!(mesh.triangles.len(), 2);
        assert_eq!(mesh.positions.len(), 4);
        // Two solids in one file.
        let two = format!("{}{}", ascii_stl(&unit_cube()), ascii_stl(&awkward_cube()));
        assert_eq!(
            read_mesh_bytes(two.as_bytes(), FORMAT)
                .unwrap()
                .triangles
                .len(),
            24
        );
    }

    #[test]
    fn degenerate_only_file_is_empty() {
        let text = "solid d\nfacet normal 0 0 0\nouter loop\nvertex 1 1 1\nvertex 1 1 1\nvertex 2 2 2\nendloop\nendfacet\nendsolid d\n";
        assert!(matches!(
            read_mesh_bytes(text.as_bytes(), FORMAT),
            Err(IoError::Empty { .. })
        ));
    }
}
