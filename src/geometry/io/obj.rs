//! Wavefront OBJ via tobj, with a validating pre-scan so errors name their line.
//!
//! tobj reports errors without a line number and trusts some input it should not (an index 0
//! or a relative index reaching before the first texture coordinate overflows its index
//! arithmetic). So every line is first checked here, mirroring tobj's own rules, and only a file
//! that passes is handed to tobj, through a filter that hides statements tobj would misread:
//!
//! - `o` and `g` lines, so the whole file is one tobj model and a vertex shared by two groups
//!   stays one vertex (tobj numbers vertices per model);
//! - `l` polylines (tobj reads a three-point polyline as a triangle), `usemtl` and `mtllib`
//!   (materials are not used, and an empty `usemtl` is an error in tobj);
//! - comment tails after `#` on data lines, and lines that are not UTF-8 but carry no
//!   geometry (tobj stops at any non-UTF-8 line, even a comment);
//! - vertex colours when only some vertices have them (tobj then fails on the others).
//!
//! Vertices come out in order of first use by a face; unused vertices are dropped.

use std::borrow::Cow;
use std::fmt::Write as _;
use std::io::{BufRead, Read};

use super::{IoError, Location, MeshFormat, byte_tokens, check_count, numbered_lines, quoted};
use crate::geometry::mesh::Mesh;

const FORMAT: MeshFormat = MeshFormat::Obj;

/// Reads OBJ text.
pub(super) fn read(bytes: &[u8]) -> Result<Mesh, IoError> {
    let scan = prescan(bytes)?;
    // tobj adds fields under its optional features; the struct update keeps this compiling
    // should anything in the build enable them.
    #[allow(clippy::needless_update)]
    let options = tobj::LoadOptions {
        triangulate: true,
        single_index: false,
        ignore_points: true,
        ignore_lines: true,
        ..Default::default()
    };
    let mut filtered = FilteredLines::new(bytes, scan.has_mixed_colours());
    let (models, _materials) = tobj::load_obj_buf(&mut filtered, &options, |_| {
        Err(tobj::LoadError::OpenFileFailed)
    })
    .map_err(|e| {
        IoError::parse(
            FORMAT,
            Location::Unspecified,
            format!("tobj could not read the file: {e}"),
        )
    })?;
    let mut mesh = Mesh::default();
    for model in models {
        let offset = mesh.positions.len() as u32;
        mesh.positions.extend(
            model
                .mesh
                .positions
                .chunks_exact(3)
                .map(|p| [p[0], p[1], p[2]]),
        );
        mesh.triangles.extend(
            model
                .mesh
                .indices
                .chunks_exact(3)
                .map(|t| [t[0] + offset, t[1] + offset, t[2] + offset]),
        );
    }
    Ok(mesh)
}

/// The kinds of element a face index can refer to.
#[derive(Debug, Clone, Copy)]
enum Kind {
    Vertex,
    TexCoord,
    Normal,
}

impl Kind {
    fn plural(self) -> &'static str {
        match self {
            Kind::Vertex => "vertices",
            Kind::TexCoord => "texture coordinates",
            Kind::Normal => "normals",
        }
    }
}

/// What the pre-scan learnt about a file that passed it.
struct Scan {
    vertices: usize,
    coloured_vertices: usize,
}

impl Scan {
    fn has_mixed_colours(&self) -> bool {
        self.coloured_vertices > 0 && self.coloured_vertices < self.vertices
    }
}

/// A positive index beyond what was defined so far; legal if the file defines it later.
struct ForwardReference {
    line: usize,
    kind: Kind,
    index: usize,
}

/// The statement keyword of a line that may not be valid UTF-8.
fn keyword(line: &[u8]) -> &[u8] {
    byte_tokens(line).next().unwrap_or_default()
}

fn carries_geometry(keyword: &[u8]) -> bool {
    matches!(keyword, b"v" | b"vt" | b"vn" | b"f")
}

/// The part of a line before a `#` comment.
fn before_comment(line: &str) -> &str {
    line.split('#').next().unwrap_or_default()
}

/// Checks every statement tobj will parse, by tobj's rules, so that tobj cannot fail or
/// misbehave afterwards and every error names its line.
fn prescan(bytes: &[u8]) -> Result<Scan, IoError> {
    let mut counts = [0usize; 3];
    let mut coloured_vertices = 0;
    let mut triangles: u64 = 0;
    let mut forward: Vec<ForwardReference> = Vec::new();
    for (number, raw) in numbered_lines(bytes) {
        let error = |message: String| IoError::parse(FORMAT, Location::Line(number), message);
        let Ok(text) = std::str::from_utf8(raw) else {
            if carries_geometry(keyword(raw)) {
                return Err(error("the line is not valid UTF-8 text".into()));
            }
            continue;
        };
        let mut tokens = before_comment(text).split_whitespace();
        match tokens.next() {
            Some("v") => {
                let colour = vertex_line(tokens).map_err(error)?;
                counts[Kind::Vertex as usize] += 1;
                coloured_vertices += usize::from(colour);
                check_count(
                    FORMAT,
                    || Location::Line(number),
                    "vertices",
                    counts[0] as u64,
                )?;
            }
            Some("vt") => {
                numbers::<2>(&mut tokens, "a texture coordinate").map_err(error)?;
                counts[Kind::TexCoord as usize] += 1;
            }
            Some("vn") => {
                numbers::<3>(&mut tokens, "a normal").map_err(error)?;
                counts[Kind::Normal as usize] += 1;
            }
            Some("f") => {
                let mut corners = 0u64;
                for corner in tokens {
                    face_corner(corner, &counts, number, &mut forward).map_err(error)?;
                    corners += 1;
                }
                triangles += corners.saturating_sub(2);
                check_count(FORMAT, || Location::Line(number), "triangles", triangles)?;
            }
            _ => {}
        }
    }
    for reference in &forward {
        let defined = counts[reference.kind as usize];
        // tobj ignores texture and normal indices in files that define none.
        let ignored = !matches!(reference.kind, Kind::Vertex) && defined == 0;
        if !ignored && reference.index >= defined {
            return Err(IoError::parse(
                FORMAT,
                Location::Line(reference.line),
                format!(
                    "a face refers to {} {}, but the file defines only {defined}",
                    singular(reference.kind),
                    reference.index + 1
                ),
            ));
        }
    }
    Ok(Scan {
        vertices: counts[Kind::Vertex as usize],
        coloured_vertices,
    })
}

fn singular(kind: Kind) -> &'static str {
    match kind {
        Kind::Vertex => "vertex",
        Kind::TexCoord => "texture coordinate",
        Kind::Normal => "normal",
    }
}

/// Parses `count` leading numbers (tobj ignores anything after them).
fn numbers<'a, const COUNT: usize>(
    tokens: &mut impl Iterator<Item = &'a str>,
    what: &str,
) -> Result<[f32; COUNT], String> {
    let mut values = [0.0; COUNT];
    for value in &mut values {
        let token = tokens
            .next()
            .ok_or_else(|| format!("{what} needs {COUNT} numbers"))?;
        *value = token
            .parse()
            .map_err(|_| format!("{} is not a number", quoted(token.as_bytes())))?;
    }
    Ok(values)
}

/// Checks a `v` statement the way tobj reads it: three coordinates, then nothing, a weight
/// `w` (coordinates are divided by it) or an RGB colour. Returns whether it has a colour.
fn vertex_line<'a>(mut tokens: impl Iterator<Item = &'a str>) -> Result<bool, String> {
    let mut p = numbers::<3>(&mut tokens, "a vertex")?;
    // At most four extra values are looked at: more is an error whatever they are.
    let mut extra = [""; 4];
    let mut extras = 0;
    for token in tokens {
        if extras == extra.len() {
            extras += 1;
            break;
        }
        extra[extras] = token;
        extras += 1;
    }
    let coloured = match extras {
        0 => false,
        1 => {
            let w: f32 = extra[0].parse().map_err(|_| {
                format!(
                    "vertex weight {} is not a number",
                    quoted(extra[0].as_bytes())
                )
            })?;
            if w == 0.0 {
                return Err("vertex weight w is zero".into());
            }
            for c in &mut p {
                *c /= w;
            }
            false
        }
        3 => {
            for token in &extra[..3] {
                token.parse::<f32>().map_err(|_| {
                    format!("vertex colour {} is not a number", quoted(token.as_bytes()))
                })?;
            }
            true
        }
        n => {
            return Err(format!(
                "a vertex has 3 coordinates, optionally followed by a weight or an RGB colour; this one has {} values",
                if n > extra.len() {
                    "more than 7".to_string()
                } else {
                    (3 + n).to_string()
                }
            ));
        }
    };
    if !p.iter().all(|c| c.is_finite()) {
        return Err("a vertex coordinate is not finite".into());
    }
    Ok(coloured)
}

/// Checks one `v`, `v/vt`, `v//vn` or `v/vt/vn` face corner against what is defined so far.
fn face_corner(
    corner: &str,
    counts: &[usize; 3],
    line: usize,
    forward: &mut Vec<ForwardReference>,
) -> Result<(), String> {
    let kinds = [Kind::Vertex, Kind::TexCoord, Kind::Normal];
    let mut parts = corner.split('/');
    for kind in kinds {
        let Some(part) = parts.next() else { break };
        if part.is_empty() {
            if matches!(kind, Kind::Vertex) {
                return Err(format!(
                    "face corner {} has no vertex index",
                    quoted(corner.as_bytes())
                ));
            }
            continue;
        }
        let index: isize = part
            .parse()
            .map_err(|_| format!("{} is not a valid face corner", quoted(corner.as_bytes())))?;
        let defined = counts[kind as usize];
        match index {
            0 => {
                return Err(format!(
                    "index 0 in {}: OBJ indices start at 1",
                    quoted(corner.as_bytes())
                ));
            }
            i if i < 0 => {
                if i.unsigned_abs() > defined {
                    return Err(format!(
                        "relative index {i} reaches before the first of the {defined} {} defined above",
                        kind.plural()
                    ));
                }
            }
            i => {
                let index = i as usize - 1;
                if index >= defined {
                    forward.push(ForwardReference { line, kind, index });
                }
            }
        }
    }
    if parts.next().is_some() {
        return Err(format!(
            "face corner {} has more than three indices",
            quoted(corner.as_bytes())
        ));
    }
    Ok(())
}

/// The file as tobj should see it: one line at a time, with the statements described in the
/// module documentation blanked or trimmed. Line numbers are kept (blanked lines stay as
/// empty lines).
struct FilteredLines<'a> {
    rest: &'a [u8],
    line: Cow<'a, [u8]>,
    consumed: usize,
    strip_colours: bool,
}

impl<'a> FilteredLines<'a> {
    fn new(bytes: &'a [u8], strip_colours: bool) -> Self {
        Self {
            rest: bytes,
            line: Cow::Borrowed(&[]),
            consumed: 0,
            strip_colours,
        }
    }

    /// The line tobj gets in place of `raw` (which includes its line end).
    fn filter(&self, raw: &'a [u8]) -> Cow<'a, [u8]> {
        const BLANK: &[u8] = b"\n";
        let Ok(text) = std::str::from_utf8(raw) else {
            // The pre-scan rejected non-UTF-8 lines that carry geometry.
            return Cow::Borrowed(BLANK);
        };
        let data = before_comment(text);
        let mut tokens = data.split_whitespace();
        match tokens.next() {
            Some("o" | "g" | "l" | "usemtl" | "mtllib") => Cow::Borrowed(BLANK),
            Some("v") if self.strip_colours => {
                let values: Vec<&str> = tokens.collect();
                let kept = if values.len() == 4 { 4 } else { 3 };
                Cow::Owned(
                    format!("v {}\n", values[..kept.min(values.len())].join(" ")).into_bytes(),
                )
            }
            Some("v" | "vt" | "vn" | "f") if data.len() < text.len() => {
                Cow::Owned(format!("{data}\n").into_bytes())
            }
            _ => Cow::Borrowed(raw),
        }
    }
}

impl Read for FilteredLines<'_> {
    fn read(&mut self, out: &mut [u8]) -> std::io::Result<usize> {
        let available = self.fill_buf()?;
        let n = available.len().min(out.len());
        out[..n].copy_from_slice(&available[..n]);
        self.consume(n);
        Ok(n)
    }
}

impl BufRead for FilteredLines<'_> {
    fn fill_buf(&mut self) -> std::io::Result<&[u8]> {
        if self.consumed == self.line.len() && !self.rest.is_empty() {
            let end = self
                .rest
                .iter()
                .position(|&b| b == b'\n')
                .map_or(self.rest.len(), |i| i + 1);
            let (raw, rest) = self.rest.split_at(end);
            self.rest = rest;
            self.line = self.filter(raw);
            self.consumed = 0;
        }
        Ok(&self.line[self.consumed..])
    }

    fn consume(&mut self, amount: usize) {
        self.consumed = (self.consumed + amount).min(self.line.len());
    }
}

/// OBJ text with `v` and 1-based `f` lines; coordinates in shortest round-trip form.
pub(super) fn write(mesh: &Mesh) -> Vec<u8> {
    let mut text =
        String::with_capacity(32 * mesh.positions.len() + 24 * mesh.triangles.len() + 64);
    text.push_str("# OBJ written by shapemend\n");
    let _ = writeln!(
        text,
        "# {} vertices, {} triangles",
        mesh.positions.len(),
        mesh.triangles.len()
    );
    for [x, y, z] in &mesh.positions {
        let _ = writeln!(text, "v {x} {y} {z}");
    }
    for [a, b, c] in &mesh.triangles {
        let _ = writeln!(text, "f {} {} {}", a + 1, b + 1, c + 1);
    }
    text.into_bytes()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::io::read_mesh_bytes;
    use crate::geometry::io::tests::assert_same_mesh;
    use crate::geometry::mesh::tests::unit_cube;

    fn read_text(text: &str) -> Result<Mesh, IoError> {
        read_mesh_bytes(text.as_bytes(), FORMAT)
    }

    fn error_line(text: &str) -> (usize, String) {
        crate::geometry::io::tests::parse_error_line(text, FORMAT)
    }

    const SQUARE: &str = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n";

    #[test]
    fn polygons_are_fanned_and_relative_indices_resolve() {
        let quad = read_text(&format!("{SQUARE}f 1 2 3 4\n")).unwrap();
        assert_eq!(quad.triangles, [[0, 1, 2], [0, 2, 3]]);
        let relative = read_text(&format!("{SQUARE}f -4 -3 -2 -1\n")).unwrap();
        assert_eq!(relative, quad);
        let pentagon =
            read_text("v 0 0 0\nv 2 0 0\nv 3 1 0\nv 1 2 0\nv -1 1 0\nf 1 2 3 4 5\n").unwrap();
        assert_eq!(pentagon.triangles.len(), 3);
        // Texture and normal indices are accepted and ignored.
        let full = read_text(&format!(
            "{SQUARE}vt 0 0\nvn 0 0 1\nf 1/1/1 2/1/1 3//1 4/1\n"
        ))
        .unwrap();
        assert_eq!(full, quad);
    }

    #[test]
    fn groups_merge_and_share_vertices() {
        let text = format!(
            "o first\n{SQUARE}g a\nf 1 2 3\nusemtl red\nmtllib none.mtl\ng b\nf 1 3 4\nl 1 2 3\n"
        );
        let mesh = read_text(&text).unwrap();
        assert_eq!(mesh.positions.len(), 4);
        assert_eq!(mesh.triangles, [[0, 1, 2], [0, 2, 3]]);
        assert_eq!(mesh.topology().components, 1);
    }

    #[test]
    fn forward_references_and_comments_are_tolerated() {
        let text = "f 1 2 3 # a comment\nv 0 0 0 # origin\nv 1 0 0\nv 0 1 0\n# \u{e9}t\u{e9}\n";
        let mut bytes = text.as_bytes().to_vec();
        // A Latin-1 comment line, which is not UTF-8.
        bytes.extend_from_slice(b"# caf\xe9\n");
        let mesh = read_mesh_bytes(&bytes, FORMAT).unwrap();
        assert_eq!(mesh.triangles.len(), 1);
    }

    #[test]
    fn partial_vertex_colours_and_weights() {
        let text = "v 0 0 0 1 0 0\nv 2 0 0 2\nv 0 1 0\nf 1 2 3\n";
        let mesh = read_text(text).unwrap();
        assert_eq!(
            mesh.positions,
            [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]
        );
    }

    #[test]
    fn malformed_lines_are_named() {
        let (line, message) = error_line(&format!("{SQUARE}f 1 2 9\n"));
        assert_eq!(line, 5);
        assert!(
            message.contains("vertex 9") && message.contains("only 4"),
            "{message}"
        );
        let (line, message) = error_line(&format!("{SQUARE}\nf 1 2 -7\n"));
        assert_eq!(line, 6);
        assert!(message.contains("relative index -7"), "{message}");
        let (line, message) = error_line("v 0 0 0\nv 1 x 0\n");
        assert_eq!(line, 2);
        assert!(message.contains("'x' is not a number"), "{message}");
        let (line, _) = error_line(&format!("{SQUARE}f 1 2 0\n"));
        assert_eq!(line, 5);
        let (line, _) = error_line(&format!("{SQUARE}f 1 2 3/1/1/1\n"));
        assert_eq!(line, 5);
        let (line, _) = error_line(&format!("{SQUARE}vt 0 0\nf 1/0 2/1 3/1\n"));
        assert_eq!(line, 6);
        // A relative texture index before the first one made tobj's index arithmetic overflow.
        let (line, _) = error_line(&format!("{SQUARE}vt 0 0\nf 1/-5 2/1 3/1\n"));
        assert_eq!(line, 6);
        let (line, _) = error_line(&format!("{SQUARE}vt 0 0\nf 1/3 2/1 3/1\n"));
        assert_eq!(line, 6);
        let (line, _) = error_line("v 1 2\n");
        assert_eq!(line, 1);
        let (line, _) = error_line("v 1 2 3 0\n");
        assert_eq!(line, 1);
        let (line, _) = error_line("v 1 2 3 4 5\n");
        assert_eq!(line, 1);
        let (line, message) = error_line("v 1e39 0 0\n");
        assert_eq!(line, 1);
        assert!(message.contains("not finite"), "{message}");
        let bytes = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 \xff\n";
        assert!(matches!(
            read_mesh_bytes(bytes, FORMAT),
            Err(IoError::Parse {
                location: Location::Line(4),
                ..
            })
        ));
    }

    #[test]
    fn points_lines_and_nothing_are_empty() {
        for text in [
            "# nothing\n",
            &format!("{SQUARE}f 1\nf 1 2\nl 1 2 3 4\n"),
            SQUARE,
        ] {
            assert!(
                matches!(read_text(text), Err(IoError::Empty { .. })),
                "{text}"
            );
        }
    }

    #[test]
    fn writer_output_is_plain_obj() {
        let text = String::from_utf8(write(&unit_cube())).unwrap();
        assert!(
            text.contains("\nv 1 0 0\n") && text.contains("\nf 1 3 2\n"),
            "{text}"
        );
        assert_same_mesh(&unit_cube(), &read_text(&text).unwrap(), 0.0);
    }
}

#[cfg(test)]
mod real_mesh_tests {
    use crate::geometry::io::read_mesh;
    use std::path::Path;

    const REAL_MESHES: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data/real-meshes");

    /// Every listed OBJ loads, and after exact welding its counts and topology match files.csv.
    ///
    /// files.csv counts vertices and faces after welding (a third of the files have duplicate
    /// vertices, some of them faces that collapse when welded). Its orientation column differs
    /// from `Mesh::topology` only around non-manifold edges, which it also counts as
    /// inconsistently oriented (two per such edge in Car/m1552 and Car/m1497), so that column is
    /// compared only where there are no non-manifold edges.
    #[test]
    fn real_meshes_load_with_the_listed_topology() {
        let root = Path::new(REAL_MESHES);
        let Ok(csv) = std::fs::read_to_string(root.join("files.csv")) else {
            println!("skipped: no real meshes at {REAL_MESHES}");
            return;
        };
        let mut lines = csv.lines();
        let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
        let column = |name: &str| header.iter().position(|h| *h == name).expect(name);
        let columns = [
            "nv",
            "nf",
            "boundary_edges",
            "nonmanifold_edges",
            "components",
            "inconsistently_oriented_edges",
        ]
        .map(column);
        let (file, closed) = (column("file"), column("closed"));
        let (mut checked, mut closed_count, mut orientation_differences) = (0, 0, Vec::new());
        for row in lines {
            let cells: Vec<&str> = row.split(',').collect();
            let name = cells[file];
            let mesh = read_mesh(&root.join(name)).unwrap_or_else(|e| panic!("{e}"));
            let welded = mesh.welded(0.0);
            let stats = welded.topology();
            let listed = columns.map(|c| cells[c].parse::<usize>().expect(name));
            let found = [
                welded.positions.len(),
                welded.triangles.len(),
                stats.boundary_edges,
                stats.non_manifold_edges,
                stats.components,
                stats.inconsistently_oriented_edges,
            ];
            assert_eq!(
                listed[..5],
                found[..5],
                "{name}: nv, nf, boundary, non-manifold, components"
            );
            if listed[5] != found[5] {
                assert!(
                    stats.non_manifold_edges > 0,
                    "{name}: orientation {listed:?} vs {found:?}"
                );
                orientation_differences.push(format!("{name} ({} vs {})", listed[5], found[5]));
            }
            if cells[closed] == "1" {
                assert!(stats.is_closed(), "{name}");
                closed_count += 1;
            }
            checked += 1;
        }
        assert!(checked > 0, "files.csv lists no meshes");
        println!(
            "{checked} real meshes ({closed_count} closed) match files.csv; orientation counts differ at non-manifold edges in: {}",
            if orientation_differences.is_empty() {
                "none".to_string()
            } else {
                orientation_differences.join(", ")
            }
        );
    }
}
