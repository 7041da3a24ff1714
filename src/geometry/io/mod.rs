//! Mesh file formats: STL (binary and ASCII), OBJ, PLY (ASCII and binary), OFF and 3MF.
//!
//! Every reader returns a validated [`Mesh`] (finite coordinates, indices in range, at least one
//! triangle) or a typed [`IoError`] that names the file, the format and where in the file the
//! problem is: a line for text, a byte offset for binary data. Readers never trust sizes declared
//! in a file: memory is reserved only for what the remaining bytes can actually hold, so a lying
//! header is an error, not an allocation that takes the process down.
//!
//! Polygons are fan-triangulated. Vertex order follows the file, except for OBJ and STL, whose
//! vertices come out in order of first use (tobj numbers them that way; STL has no shared
//! vertices and is welded on exact equality).

mod obj;
mod off;
mod ply;
mod stl;
mod threemf;

use std::fmt;
use std::path::{Path, PathBuf};

use thiserror::Error;

use super::mesh::{Mesh, MeshError};

/// Largest vertex, face or triangle count a file may declare or hold: more is rejected as
/// [`IoError::TooLarge`] before anything is allocated for it.
pub const MAX_ELEMENTS: u64 = 1 << 31;

/// A mesh file format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum MeshFormat {
    /// STL: binary or ASCII when read, binary when written.
    Stl,
    /// Wavefront OBJ (`v` and `f` statements; materials and texture data are ignored).
    Obj,
    /// Stanford PLY: ASCII, binary little endian or binary big endian when read; binary little
    /// endian when written.
    Ply,
    /// Object File Format (`OFF`, `COFF`, `NOFF`, ...), ASCII.
    Off,
    /// 3D Manufacturing Format: a ZIP package of XML models, in millimetres.
    ThreeMf,
}

impl MeshFormat {
    /// Every format, in the order the C API numbers them.
    pub const ALL: [MeshFormat; 5] = [
        MeshFormat::Stl,
        MeshFormat::Obj,
        MeshFormat::Ply,
        MeshFormat::Off,
        MeshFormat::ThreeMf,
    ];

    /// The format a file name's extension stands for, ignoring case (`scan.STL` is STL).
    pub fn from_path(path: &Path) -> Option<Self> {
        Self::from_extension(path.extension()?.to_str()?)
    }

    /// The format for an extension without the dot, ignoring case.
    pub fn from_extension(extension: &str) -> Option<Self> {
        Self::ALL
            .into_iter()
            .find(|f| f.extension().eq_ignore_ascii_case(extension))
    }

    /// The usual file extension, lower case, without the dot.
    pub fn extension(self) -> &'static str {
        match self {
            MeshFormat::Stl => "stl",
            MeshFormat::Obj => "obj",
            MeshFormat::Ply => "ply",
            MeshFormat::Off => "off",
            MeshFormat::ThreeMf => "3mf",
        }
    }

    /// The name people use for the format, for messages.
    pub fn name(self) -> &'static str {
        match self {
            MeshFormat::Stl => "STL",
            MeshFormat::Obj => "OBJ",
            MeshFormat::Ply => "PLY",
            MeshFormat::Off => "OFF",
            MeshFormat::ThreeMf => "3MF",
        }
    }
}

impl fmt::Display for MeshFormat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Where in a file a problem was found.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Location {
    /// A line of a text format or of a text header, counted from 1.
    Line(usize),
    /// A byte offset from the start of the file, for binary data.
    Byte(u64),
    /// A named part inside a package (3MF is a ZIP archive of XML parts).
    Entry(String),
    /// The problem concerns the file as a whole (or the parser could not say where).
    Unspecified,
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Location::Line(line) => write!(f, "line {line}"),
            Location::Byte(offset) => write!(f, "byte {offset}"),
            Location::Entry(name) => write!(f, "entry '{name}'"),
            Location::Unspecified => f.write_str("the file as a whole"),
        }
    }
}

/// Whether an I/O error happened while reading or while writing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IoOperation {
    /// Reading a file.
    Read,
    /// Writing a file.
    Write,
}

impl fmt::Display for IoOperation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            IoOperation::Read => "read",
            IoOperation::Write => "write",
        })
    }
}

/// Why a mesh could not be read or written.
///
/// `file` is `None` for in-memory data ([`read_mesh_bytes`], [`write_mesh_bytes`]); the path
/// based functions fill it in.
#[derive(Debug, Error)]
pub enum IoError {
    /// The operating system refused to read or write the file.
    #[error("cannot {operation} '{}': {source}", .path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// Reading or writing.
        operation: IoOperation,
        /// What the operating system said.
        source: std::io::Error,
    },
    /// The content does not follow the format.
    #[error("{}{}: {message}", subject(.file.as_deref(), *.format), place(.location))]
    Parse {
        /// The file, when known.
        file: Option<PathBuf>,
        /// The format the data was read as.
        format: MeshFormat,
        /// Where the problem is.
        location: Location,
        /// What is wrong, for a person.
        message: String,
    },
    /// The file name's extension names no supported format and none was given.
    #[error(
        "'{}': unknown mesh format; use a file name ending in .stl, .obj, .ply, .off or .3mf",
        .path.display()
    )]
    UnknownFormat {
        /// The file whose extension was not recognised.
        path: PathBuf,
    },
    /// The data parses but does not describe a valid mesh (non-finite coordinates, indices out
    /// of range), or a mesh handed to a writer is invalid.
    #[error("{}: invalid mesh: {source}", subject(.file.as_deref(), *.format))]
    Invalid {
        /// The file, when known.
        file: Option<PathBuf>,
        /// The format involved.
        format: MeshFormat,
        /// What is wrong with the mesh.
        source: MeshError,
    },
    /// The file holds no triangles (an empty file, a point cloud, only degenerate faces).
    #[error("{}: no triangles found", subject(.file.as_deref(), *.format))]
    Empty {
        /// The file, when known.
        file: Option<PathBuf>,
        /// The format the data was read as.
        format: MeshFormat,
    },
    /// The file declares or holds more elements than [`MAX_ELEMENTS`].
    #[error(
        "{}{}: {count} {what} exceed the limit of {limit}",
        subject(.file.as_deref(), *.format),
        place(.location)
    )]
    TooLarge {
        /// The file, when known.
        file: Option<PathBuf>,
        /// The format involved.
        format: MeshFormat,
        /// Where the count was declared.
        location: Location,
        /// What was counted ("vertices", "triangles", ...).
        what: &'static str,
        /// The declared or actual count.
        count: u64,
        /// The largest accepted count.
        limit: u64,
    },
}

/// "OBJ file 'a.obj'" or "OBJ data" for in-memory input.
fn subject(file: Option<&Path>, format: MeshFormat) -> String {
    match file {
        Some(path) => format!("{format} file '{}'", path.display()),
        None => format!("{format} data"),
    }
}

/// ", line 12" etc.; nothing when the location is unspecified.
fn place(location: &Location) -> String {
    match location {
        Location::Unspecified => String::new(),
        other => format!(", {other}"),
    }
}

impl IoError {
    /// The same error, naming `path` as the file it concerns (for errors from in-memory data).
    pub fn with_file(mut self, path: &Path) -> Self {
        match &mut self {
            IoError::Parse { file, .. }
            | IoError::Invalid { file, .. }
            | IoError::Empty { file, .. }
            | IoError::TooLarge { file, .. } => *file = Some(path.to_path_buf()),
            IoError::Io { .. } | IoError::UnknownFormat { .. } => {}
        }
        self
    }

    /// A parse error in in-memory data.
    pub(crate) fn parse(
        format: MeshFormat,
        location: Location,
        message: impl Into<String>,
    ) -> Self {
        IoError::Parse {
            file: None,
            format,
            location,
            message: message.into(),
        }
    }

    /// A count beyond [`MAX_ELEMENTS`] in in-memory data.
    pub(crate) fn too_large(
        format: MeshFormat,
        location: Location,
        what: &'static str,
        count: u64,
    ) -> Self {
        IoError::TooLarge {
            file: None,
            format,
            location,
            what,
            count,
            limit: MAX_ELEMENTS,
        }
    }

    /// A mesh that failed validation.
    pub(crate) fn invalid(format: MeshFormat, source: MeshError) -> Self {
        IoError::Invalid {
            file: None,
            format,
            source,
        }
    }

    /// No triangles.
    pub(crate) fn empty(format: MeshFormat) -> Self {
        IoError::Empty { file: None, format }
    }
}

/// Fails with [`IoError::TooLarge`] when `count` exceeds [`MAX_ELEMENTS`].
pub(crate) fn check_count(
    format: MeshFormat,
    location: impl FnOnce() -> Location,
    what: &'static str,
    count: u64,
) -> Result<(), IoError> {
    if count > MAX_ELEMENTS {
        Err(IoError::too_large(format, location(), what, count))
    } else {
        Ok(())
    }
}

/// Capacity to reserve for `declared` elements when each needs at least `min_bytes` of the
/// `remaining` input: never more than the input could hold, so lying counts cost nothing.
pub(crate) fn capacity_for(declared: u64, remaining: usize, min_bytes: usize) -> usize {
    let fit = remaining / min_bytes.max(1);
    usize::try_from(declared).unwrap_or(usize::MAX).min(fit)
}

/// Reads a mesh, choosing the format by the file extension (case-insensitive).
pub fn read_mesh(path: &Path) -> Result<Mesh, IoError> {
    let format = MeshFormat::from_path(path).ok_or_else(|| IoError::UnknownFormat {
        path: path.to_path_buf(),
    })?;
    let bytes = std::fs::read(path).map_err(|source| IoError::Io {
        path: path.to_path_buf(),
        operation: IoOperation::Read,
        source,
    })?;
    read_mesh_bytes(&bytes, format).map_err(|e| e.with_file(path))
}

/// Reads a mesh from the bytes of a file in `format`.
///
/// The result is validated: finite coordinates, indices in range and at least one triangle.
pub fn read_mesh_bytes(bytes: &[u8], format: MeshFormat) -> Result<Mesh, IoError> {
    if bytes.iter().all(|b| b.is_ascii_whitespace()) {
        return Err(IoError::empty(format));
    }
    let mesh = match format {
        MeshFormat::Stl => stl::read(bytes)?,
        MeshFormat::Obj => obj::read(bytes)?,
        MeshFormat::Ply => ply::read(bytes)?,
        MeshFormat::Off => off::read(bytes)?,
        MeshFormat::ThreeMf => threemf::read(bytes)?,
    };
    check_mesh_size(format, &mesh)?;
    mesh.validate().map_err(|e| IoError::invalid(format, e))?;
    if mesh.is_empty() {
        return Err(IoError::empty(format));
    }
    Ok(mesh)
}

/// Rejects meshes with more vertices or triangles than [`MAX_ELEMENTS`].
fn check_mesh_size(format: MeshFormat, mesh: &Mesh) -> Result<(), IoError> {
    let unspecified = || Location::Unspecified;
    check_count(format, unspecified, "vertices", mesh.positions.len() as u64)?;
    check_count(
        format,
        unspecified,
        "triangles",
        mesh.triangles.len() as u64,
    )
}

/// Writes a mesh to `path` in `format`, or in the format its extension names when `format` is
/// `None`. STL is written binary, PLY binary little endian, 3MF in millimetres.
///
/// The mesh is validated first; an empty mesh is written as a valid file with no triangles
/// (which [`read_mesh`] then reports as [`IoError::Empty`]).
pub fn write_mesh(mesh: &Mesh, path: &Path, format: Option<MeshFormat>) -> Result<(), IoError> {
    let format = match format {
        Some(format) => format,
        None => MeshFormat::from_path(path).ok_or_else(|| IoError::UnknownFormat {
            path: path.to_path_buf(),
        })?,
    };
    let bytes = write_mesh_bytes(mesh, format).map_err(|e| e.with_file(path))?;
    std::fs::write(path, bytes).map_err(|source| IoError::Io {
        path: path.to_path_buf(),
        operation: IoOperation::Write,
        source,
    })
}

/// The bytes of a file holding `mesh` in `format` (see [`write_mesh`]).
pub fn write_mesh_bytes(mesh: &Mesh, format: MeshFormat) -> Result<Vec<u8>, IoError> {
    mesh.validate().map_err(|e| IoError::invalid(format, e))?;
    check_mesh_size(format, mesh)?;
    match format {
        MeshFormat::Stl => Ok(stl::write(mesh)),
        MeshFormat::Obj => Ok(obj::write(mesh)),
        MeshFormat::Ply => Ok(ply::write(mesh)),
        MeshFormat::Off => Ok(off::write(mesh)),
        MeshFormat::ThreeMf => threemf::write(mesh),
    }
}

/// Splits text into lines (without `\n` or `\r\n`), numbered from 1.
pub(crate) fn numbered_lines(bytes: &[u8]) -> impl Iterator<Item = (usize, &[u8])> {
    let body = bytes.strip_suffix(b"\n").unwrap_or(bytes);
    body.split(|&b| b == b'\n')
        .map(|line| line.strip_suffix(b"\r").unwrap_or(line))
        .enumerate()
        .map(|(i, line)| (i + 1, line))
}

/// Whitespace-separated tokens of a line that may not be valid UTF-8.
pub(crate) fn byte_tokens(line: &[u8]) -> impl Iterator<Item = &[u8]> {
    line.split(|b| b.is_ascii_whitespace())
        .filter(|t| !t.is_empty())
}

/// A token for a message: lossy text, shortened so a binary blob does not flood the terminal.
pub(crate) fn quoted(token: &[u8]) -> String {
    const MAX_CHARS: usize = 40;
    let text = String::from_utf8_lossy(token);
    let mut shown: String = text.chars().take(MAX_CHARS).collect();
    if text.chars().count() > MAX_CHARS {
        shown.push('…');
    }
    format!("'{}'", shown.escape_debug())
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::geometry::mesh::tests::unit_cube;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// The line and message of the parse error that reading `text` as `format` must give.
    pub(crate) fn parse_error_line(text: &str, format: MeshFormat) -> (usize, String) {
        match read_mesh_bytes(text.as_bytes(), format) {
            Err(IoError::Parse {
                location: Location::Line(line),
                message,
                ..
            }) => (line, message),
            other => panic!("expected a parse error with a line, got {other:?}"),
        }
    }

    /// Checks that `b` is `a` up to a renumbering of vertices: every vertex of `a` has one in
    /// `b` within `tolerance`, and the triangles are the same (as corner triples, same order,
    /// same winding).
    pub(crate) fn assert_same_mesh(a: &Mesh, b: &Mesh, tolerance: f32) {
        assert_eq!(a.positions.len(), b.positions.len(), "vertex counts differ");
        assert_eq!(
            a.triangles.len(),
            b.triangles.len(),
            "triangle counts differ"
        );
        let map: Vec<u32> = a
            .positions
            .iter()
            .map(|p| {
                let found = b
                    .positions
                    .iter()
                    .position(|q| p.iter().zip(q).all(|(x, y)| (x - y).abs() <= tolerance));
                found.expect("vertex missing in the second mesh") as u32
            })
            .collect();
        for (ta, tb) in a.triangles.iter().zip(&b.triangles) {
            assert_eq!(ta.map(|i| map[i as usize]), *tb, "triangles differ");
        }
    }

    /// A cube with a bent, off-grid coordinate set so round trips exercise float formatting.
    pub(crate) fn awkward_cube() -> Mesh {
        unit_cube()
            .mapped(|v| v * glam::Vec3::new(0.1, -3.7e-3, 12345.678) + glam::Vec3::splat(1.0 / 3.0))
    }

    #[test]
    fn formats_from_extensions() {
        assert_eq!(
            MeshFormat::from_path(Path::new("a/b/scan.STL")),
            Some(MeshFormat::Stl)
        );
        assert_eq!(
            MeshFormat::from_path(Path::new("x.3Mf")),
            Some(MeshFormat::ThreeMf)
        );
        assert_eq!(
            MeshFormat::from_path(Path::new("x.off")),
            Some(MeshFormat::Off)
        );
        assert_eq!(MeshFormat::from_path(Path::new("x.obj.gz")), None);
        assert_eq!(MeshFormat::from_path(Path::new("noext")), None);
        for format in MeshFormat::ALL {
            assert_eq!(MeshFormat::from_extension(format.extension()), Some(format));
        }
    }

    #[test]
    fn every_format_round_trips() {
        for mesh in [unit_cube(), awkward_cube()] {
            for format in MeshFormat::ALL {
                let bytes = write_mesh_bytes(&mesh, format).unwrap();
                let back =
                    read_mesh_bytes(&bytes, format).unwrap_or_else(|e| panic!("{format}: {e}"));
                // Every writer stores f32 exactly (shortest round-trip text or raw bits).
                assert_same_mesh(&mesh, &back, 0.0);
                assert!(back.topology().is_watertight(), "{format}");
                assert!(
                    (back.volume() - mesh.volume()).abs() < 1e-6 * mesh.volume().abs().max(1.0)
                );
            }
        }
    }

    #[test]
    fn files_round_trip_and_errors_name_the_file() {
        let dir = std::env::temp_dir().join(format!("shapemend-io-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let cube = unit_cube();
        for format in MeshFormat::ALL {
            let path = dir.join(format!("cube.{}", format.extension().to_uppercase()));
            write_mesh(&cube, &path, None).unwrap();
            assert_same_mesh(&cube, &read_mesh(&path).unwrap(), 0.0);
        }
        let broken = dir.join("broken.off");
        std::fs::write(&broken, "OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n").unwrap();
        let err = read_mesh(&broken).unwrap_err();
        assert!(
            matches!(
                err,
                IoError::Parse {
                    location: Location::Line(6),
                    ..
                }
            ),
            "{err:?}"
        );
        let text = err.to_string();
        assert!(
            text.contains("broken.off") && text.contains("line 6"),
            "{text}"
        );

        let missing = read_mesh(&dir.join("missing.stl")).unwrap_err();
        assert!(
            matches!(
                missing,
                IoError::Io {
                    operation: IoOperation::Read,
                    ..
                }
            ),
            "{missing:?}"
        );
        assert!(
            missing.to_string().starts_with("cannot read '"),
            "{missing}"
        );
        let unknown = read_mesh(Path::new("mesh.xyz")).unwrap_err();
        assert!(matches!(unknown, IoError::UnknownFormat { .. }));
        assert!(matches!(
            write_mesh(&cube, &dir.join("cube.xyz"), None),
            Err(IoError::UnknownFormat { .. })
        ));
        // An explicit format overrides the extension.
        let odd = dir.join("cube.bin");
        write_mesh(&cube, &odd, Some(MeshFormat::Ply)).unwrap();
        assert_same_mesh(
            &cube,
            &read_mesh_bytes(&std::fs::read(&odd).unwrap(), MeshFormat::Ply).unwrap(),
            0.0,
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn writers_validate_and_accept_empty_meshes() {
        let mut bad = unit_cube();
        bad.positions[3][1] = f32::NAN;
        let mut out_of_range = unit_cube();
        out_of_range.triangles[5][2] = 99;
        for format in MeshFormat::ALL {
            assert!(matches!(
                write_mesh_bytes(&bad, format),
                Err(IoError::Invalid {
                    source: MeshError::NonFiniteVertex { vertex: 3 },
                    ..
                })
            ));
            assert!(matches!(
                write_mesh_bytes(&out_of_range, format),
                Err(IoError::Invalid {
                    source: MeshError::IndexOutOfRange { index: 99, .. },
                    ..
                })
            ));
            let empty = write_mesh_bytes(&Mesh::default(), format).unwrap();
            let err = read_mesh_bytes(&empty, format).unwrap_err();
            assert!(matches!(err, IoError::Empty { .. }), "{format}: {err:?}");
        }
    }

    #[test]
    fn empty_and_blank_input_is_empty() {
        for format in MeshFormat::ALL {
            for bytes in [&b""[..], b" \n\r\n\t"] {
                let err = read_mesh_bytes(bytes, format).unwrap_err();
                assert!(
                    matches!(err, IoError::Empty { file: None, .. }),
                    "{format}: {err:?}"
                );
                assert_eq!(
                    err.to_string(),
                    format!("{format} data: no triangles found")
                );
            }
        }
    }

    #[test]
    fn messages_read_well() {
        let err = IoError::parse(
            MeshFormat::Obj,
            Location::Line(12),
            "face refers to vertex 9",
        )
        .with_file(Path::new("scan.obj"));
        assert_eq!(
            err.to_string(),
            "OBJ file 'scan.obj', line 12: face refers to vertex 9"
        );
        let err = IoError::parse(MeshFormat::Stl, Location::Byte(84), "file ends early");
        assert_eq!(err.to_string(), "STL data, byte 84: file ends early");
        let err = IoError::too_large(MeshFormat::Ply, Location::Line(3), "vertices", 1 << 40);
        assert_eq!(
            err.to_string(),
            format!(
                "PLY data, line 3: {} vertices exceed the limit of {}",
                1u64 << 40,
                MAX_ELEMENTS
            )
        );
        let err = IoError::invalid(MeshFormat::Off, MeshError::NonFiniteVertex { vertex: 2 });
        assert_eq!(
            err.to_string(),
            "OFF data: invalid mesh: vertex 2 has a non-finite coordinate"
        );
    }

    /// Valid files of every format, for the fuzz loops.
    fn valid_files() -> Vec<(MeshFormat, Vec<u8>)> {
        let mut files: Vec<(MeshFormat, Vec<u8>)> = MeshFormat::ALL
            .into_iter()
            .map(|f| (f, write_mesh_bytes(&awkward_cube(), f).unwrap()))
            .collect();
        files.push((
            MeshFormat::Stl,
            stl::tests::ascii_stl(&unit_cube()).into_bytes(),
        ));
        files.push((
            MeshFormat::Ply,
            ply::tests::ascii_ply(&unit_cube()).into_bytes(),
        ));
        files.push((MeshFormat::Ply, ply::tests::big_endian_ply(&unit_cube())));
        files
    }

    /// Runs a reader on hostile input; it may fail but must not panic, and what it accepts
    /// must be a valid non-empty mesh.
    fn survive(bytes: &[u8], format: MeshFormat, case: &str) {
        let result = std::panic::catch_unwind(|| read_mesh_bytes(bytes, format));
        match result {
            Ok(Ok(mesh)) => {
                assert!(
                    mesh.validate().is_ok() && !mesh.is_empty(),
                    "{case}: accepted an invalid mesh"
                )
            }
            Ok(Err(e)) => {
                // Formatting must not panic either.
                let _ = e.to_string();
            }
            Err(_) => panic!("{format} reader panicked on {case}: {bytes:?}"),
        }
    }

    #[test]
    fn random_bytes_never_panic() {
        let mut rng = ChaCha8Rng::seed_from_u64(0x5eed);
        for case in 0..2000 {
            let len = rng.random_range(0..400);
            let mut bytes: Vec<u8> = (0..len).map(|_| rng.random()).collect();
            // Give some cases a plausible start so they get past the magic numbers.
            let prefixes: [&[u8]; 6] = [
                b"",
                b"solid x\n",
                b"ply\nformat ascii 1.0\n",
                b"OFF\n",
                b"v 1 2 3\nf ",
                b"PK\x03\x04",
            ];
            let prefix = prefixes[case % prefixes.len()];
            bytes.splice(0..0, prefix.iter().copied());
            for format in MeshFormat::ALL {
                survive(&bytes, format, &format!("random case {case}"));
            }
        }
    }

    #[test]
    fn truncated_and_mutated_files_never_panic() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for (format, file) in valid_files() {
            for case in 0..500 {
                let mut bytes = file.clone();
                if case % 2 == 0 {
                    bytes.truncate(rng.random_range(0..file.len()));
                } else {
                    for _ in 0..rng.random_range(1..6) {
                        let at = rng.random_range(0..bytes.len());
                        bytes[at] = match rng.random_range(0..4) {
                            0 => rng.random(),
                            1 => b' ',
                            2 => b'\n',
                            _ => bytes[at].wrapping_add(1),
                        };
                    }
                }
                survive(&bytes, format, &format!("{format} case {case}"));
            }
        }
    }
}
