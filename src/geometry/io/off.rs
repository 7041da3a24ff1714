//! OFF (Object File Format), ASCII, read and written by hand.
//!
//! Accepted: an optional `OFF` keyword with the usual prefixes (`ST`, `C`, `N`: texture
//! coordinates, colours and normals follow each vertex and are ignored), counts on the keyword
//! line or the next one, `#` comments, blank lines, one vertex or face per line, and colour
//! values after a face's indices (ignored). Faces are fan-triangulated. 4D (`4OFF`), n-D
//! (`nOFF`) and binary OFF are rejected with a message saying so.

use std::fmt::Write as _;

use super::{IoError, Location, MeshFormat, capacity_for, check_count, numbered_lines, quoted};
use crate::geometry::mesh::Mesh;

const FORMAT: MeshFormat = MeshFormat::Off;

/// The shortest vertex line (`0 0 0\n`) and face line (`3 0 1 2\n`), for capacity estimates.
const MIN_VERTEX_BYTES: usize = 6;
const MIN_FACE_BYTES: usize = 8;

/// Non-blank lines with comments removed, numbered from 1.
fn content_lines(bytes: &[u8]) -> impl Iterator<Item = (usize, &[u8])> {
    numbered_lines(bytes)
        .map(|(n, line)| (n, line.split(|&b| b == b'#').next().unwrap_or_default()))
        .filter(|(_, line)| !line.trim_ascii().is_empty())
}

fn tokens(line: &[u8]) -> impl Iterator<Item = &[u8]> {
    line.split(|b| b.is_ascii_whitespace())
        .filter(|t| !t.is_empty())
}

fn parse<T: std::str::FromStr>(token: &[u8]) -> Option<T> {
    std::str::from_utf8(token).ok()?.parse().ok()
}

/// Checks an `OFF` keyword; `Ok(false)` when the token is not a keyword at all (the keyword is
/// optional, so the line then holds the counts).
fn keyword(token: &[u8]) -> Result<bool, String> {
    let Some(prefix) = token.strip_suffix(b"OFF") else {
        return Ok(false);
    };
    if prefix.contains(&b'4') || prefix.contains(&b'n') {
        return Err(format!(
            "{} files (4D or n-dimensional) are not supported",
            quoted(token)
        ));
    }
    if prefix.iter().all(|b| b"STCN".contains(b)) {
        Ok(true)
    } else {
        Err(format!("unknown OFF variant {}", quoted(token)))
    }
}

/// Reads OFF text.
pub(super) fn read(bytes: &[u8]) -> Result<Mesh, IoError> {
    let error =
        |line: usize, message: String| IoError::parse(FORMAT, Location::Line(line), message);
    let mut lines = content_lines(bytes);
    let mut last_line = 0;

    // Header: keyword and counts, the counts either on the keyword line or the next one.
    let (first_line, first) = lines.next().ok_or_else(|| IoError::empty(FORMAT))?;
    let mut header = tokens(first).peekable();
    let has_keyword =
        keyword(header.peek().copied().unwrap_or_default()).map_err(|m| error(first_line, m))?;
    let (counts_line, counts): (usize, Vec<&[u8]>) = if has_keyword {
        header.next();
        if header.peek() == Some(&&b"BINARY"[..]) {
            return Err(error(first_line, "binary OFF is not supported".into()));
        }
        let rest: Vec<&[u8]> = header.collect();
        if rest.is_empty() {
            let (n, line) = lines.next().ok_or_else(|| {
                error(
                    first_line,
                    "the file ends before the vertex and face counts".into(),
                )
            })?;
            (n, tokens(line).collect())
        } else {
            (first_line, rest)
        }
    } else {
        (first_line, header.collect())
    };
    let count = |i: usize, what: &str| -> Result<u64, IoError> {
        let token = counts
            .get(i)
            .ok_or_else(|| error(counts_line, "expected the vertex and face counts".into()))?;
        parse::<u64>(token).ok_or_else(|| {
            error(
                counts_line,
                format!("the {what} count {} is not a whole number", quoted(token)),
            )
        })
    };
    let vertex_count = count(0, "vertex")?;
    let face_count = count(1, "face")?;
    check_count(
        FORMAT,
        || Location::Line(counts_line),
        "vertices",
        vertex_count,
    )?;
    check_count(FORMAT, || Location::Line(counts_line), "faces", face_count)?;
    last_line = last_line.max(counts_line);

    let mut mesh = Mesh {
        positions: Vec::with_capacity(capacity_for(vertex_count, bytes.len(), MIN_VERTEX_BYTES)),
        triangles: Vec::with_capacity(capacity_for(face_count, bytes.len(), MIN_FACE_BYTES)),
    };
    let mut next_line = |what: &str, index: u64, of: u64| {
        let found = lines.next();
        if let Some((n, _)) = found {
            last_line = n;
        }
        found.ok_or_else(|| {
            error(
                last_line,
                format!("the file ends after {index} of {of} {what}"),
            )
        })
    };
    for v in 0..vertex_count {
        let (n, line) = next_line("vertices", v, vertex_count)?;
        let mut values = tokens(line);
        let mut p = [0.0f32; 3];
        for c in &mut p {
            let token = values
                .next()
                .ok_or_else(|| error(n, "a vertex needs three coordinates".into()))?;
            *c = parse(token)
                .ok_or_else(|| error(n, format!("{} is not a number", quoted(token))))?;
            if !c.is_finite() {
                return Err(error(
                    n,
                    format!("vertex coordinate {} is not finite", quoted(token)),
                ));
            }
        }
        mesh.positions.push(p);
    }
    let mut corners: Vec<u32> = Vec::new();
    for f in 0..face_count {
        let (n, line) = next_line("faces", f, face_count)?;
        let mut values = tokens(line);
        let size_token = values.next().unwrap_or_default();
        let size: u64 = parse(size_token).ok_or_else(|| {
            error(
                n,
                format!("the face size {} is not a whole number", quoted(size_token)),
            )
        })?;
        // A face cannot list more corners than the line has characters.
        if size > line.len() as u64 {
            return Err(error(
                n,
                format!("the face claims {size} corners, but the line is too short for them"),
            ));
        }
        corners.clear();
        for k in 0..size {
            let token = values.next().ok_or_else(|| {
                error(
                    n,
                    format!("the face lists {k} of its {size} vertex indices"),
                )
            })?;
            let index: u64 = parse(token).ok_or_else(|| {
                error(
                    n,
                    format!("the vertex index {} is not a whole number", quoted(token)),
                )
            })?;
            if index >= vertex_count {
                return Err(error(
                    n,
                    format!(
                        "the face refers to vertex {index}, but the file declares {vertex_count} vertices"
                    ),
                ));
            }
            corners.push(index as u32);
        }
        // Anything after the indices is a colour: ignored.
        for k in 1..corners.len().saturating_sub(1) {
            mesh.triangles
                .push([corners[0], corners[k], corners[k + 1]]);
        }
        check_count(
            FORMAT,
            || Location::Line(n),
            "triangles",
            mesh.triangles.len() as u64,
        )?;
    }
    Ok(mesh)
}

/// OFF text: header, counts (no edges), vertices, triangles.
pub(super) fn write(mesh: &Mesh) -> Vec<u8> {
    let mut text =
        String::with_capacity(32 * mesh.positions.len() + 24 * mesh.triangles.len() + 64);
    text.push_str("OFF\n# written by shapemend\n");
    let _ = writeln!(text, "{} {} 0", mesh.positions.len(), mesh.triangles.len());
    for [x, y, z] in &mesh.positions {
        let _ = writeln!(text, "{x} {y} {z}");
    }
    for [a, b, c] in &mesh.triangles {
        let _ = writeln!(text, "3 {a} {b} {c}");
    }
    text.into_bytes()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::io::read_mesh_bytes;

    fn read_text(text: &str) -> Result<Mesh, IoError> {
        read_mesh_bytes(text.as_bytes(), FORMAT)
    }

    fn error_line(text: &str) -> (usize, String) {
        crate::geometry::io::tests::parse_error_line(text, FORMAT)
    }

    const SQUARE: &str = "0 0 0\n1 0 0\n1 1 0\n0 1 0\n";

    #[test]
    fn variants_read() {
        let expected = [[0, 1, 2], [0, 2, 3]];
        let plain = read_text(&format!("OFF\n4 1 0\n{SQUARE}4 0 1 2 3\n")).unwrap();
        assert_eq!(plain.triangles, expected);
        // Counts on the keyword line, comments, blank lines, CRLF, colours everywhere.
        let text = "# a square\r\nCOFF 4 1 4\r\n\r\n0 0 0 255 0 0 255\r\n1 0 0 0 255 0 255 # second\r\n1 1 0 0 0 255 255\r\n0 1 0 9 9 9 9\r\n4 0 1 2 3 0.5 0.5 0.5\r\n";
        assert_eq!(read_text(text).unwrap(), plain);
        let normals = read_text(&format!(
            "NOFF\n4 1 0\n{}4 0 1 2 3\n",
            SQUARE.replace('\n', " 0 0 1\n")
        ))
        .unwrap();
        assert_eq!(normals, plain);
        // No keyword at all.
        assert_eq!(
            read_text(&format!("4 1 0\n{SQUARE}4 0 1 2 3\n")).unwrap(),
            plain
        );
        assert_eq!(
            read_text(&format!("STCNOFF\n4 1\n{SQUARE}4 0 1 2 3\n")).unwrap(),
            plain
        );
    }

    #[test]
    fn errors_name_the_line() {
        let (line, message) = error_line(&format!("OFF\n4 1 0\n{SQUARE}3 0 1 4\n"));
        assert_eq!(line, 7);
        assert!(
            message.contains("refers to vertex 4") && message.contains("declares 4 vertices"),
            "{message}"
        );
        let (line, _) = error_line(&format!("OFF\n4 1 0\n{SQUARE}3 0 1\n"));
        assert_eq!(line, 7);
        let (line, message) = error_line("OFF\n4 1 0\n0 0 0\n1 0 0\n");
        assert_eq!(line, 4);
        assert!(message.contains("after 2 of 4 vertices"), "{message}");
        let (line, _) = error_line("OFF\n3 1 0\n0 0 0\n1 0 nan\n");
        assert_eq!(line, 4);
        let (line, _) = error_line("OFF\n3 1 0\n0 0 0\n1 0\n");
        assert_eq!(line, 4);
        let (line, _) = error_line("OFF\nthree 1 0\n");
        assert_eq!(line, 2);
        let (line, _) = error_line("4OFF\n1 0 0\n");
        assert_eq!(line, 1);
        let (line, _) = error_line("OFF BINARY\n");
        assert_eq!(line, 1);
        let (line, _) = error_line(&format!("OFF\n4 1 0\n{SQUARE}4294967296 0 1 2\n"));
        assert_eq!(line, 7);
        let (line, _) = error_line(&format!("OFF\n4 1 0\n{SQUARE}-3 0 1 2\n"));
        assert_eq!(line, 7);
    }

    #[test]
    fn lying_counts_cost_nothing() {
        let text = "OFF\n2000000000 2000000000 0\n0 0 0\n";
        let (line, message) = error_line(text);
        assert_eq!(line, 3);
        assert!(
            message.contains("after 1 of 2000000000 vertices"),
            "{message}"
        );
        assert!(matches!(
            read_text("OFF\n3000000000 1 0\n"),
            Err(IoError::TooLarge {
                location: Location::Line(2),
                what: "vertices",
                ..
            })
        ));
    }

    #[test]
    fn faces_with_fewer_than_three_corners_add_nothing() {
        assert!(matches!(
            read_text(&format!("OFF\n4 2 0\n{SQUARE}2 0 1\n0\n")),
            Err(IoError::Empty { .. })
        ));
    }
}
