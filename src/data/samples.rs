//! Labelled point sets: points in the model frame with their C, B, F, R occupancy labels, balanced
//! draws for training, generation from a fracture, and the binary file format `samples.bin`.
//!
//! # Labels
//! One byte per point. Bits 0–3 are the occupancies ([`LABEL_COMPLETE`], [`LABEL_BREAK`],
//! [`LABEL_FRACTURED`], [`LABEL_RESTORATION`]), always consistent: F = C ∧ B and R = C ∧ ¬B.
//! Bits 4–6 say where the point was drawn ([`SampleSource`]: uniform in the domain cube or near
//! the surface of C, F or R), so training can mix uniform and near-surface points in its own
//! ratio (METHOD.md §3). Bit 7 is always zero.
//!
//! # Frames
//! Points are in the model frame. [`SampleSet::model_from_frame`] maps the frame of the meshes the
//! samples belong to (the files written beside `samples.bin`) into the model frame; the model frame
//! is the F-normalised one (METHOD.md §1, "ours"): F's bounding box centred at the origin with its
//! longest side 1, Y up.
//!
//! # File format (version 1), all little-endian
//! | offset | size | field |
//! |---|---|---|
//! | 0 | 8 | magic `b"SMSAMPL\0"` |
//! | 8 | 4 | u32 format version, 1 |
//! | 12 | 4 | u32 flags: bit 0 set = label bits 4–6 carry the sample source; other bits zero |
//! | 16 | 8 | u64 point count n |
//! | 24 | 52 | similarity model-from-frame: 9 f32 rotation (column-major), f32 scale, 3 f32 translation |
//! | 76 | 12 n | n × 3 f32 point coordinates (x, y, z) |
//! | 76 + 12 n | n | n × u8 labels |
//! | 76 + 13 n | 4 | u32 CRC-32 (IEEE, as zlib) of bytes 0 .. 76 + 13 n |
//!
//! A reader checks, in this order: magic, version, flags, that the file length is exactly
//! 80 + 13 n (so a count is never trusted before the bytes exist), the checksum, then every point
//! finite, every label consistent and the similarity proper. See `docs/samples-format.md`.

use std::io::Write;
use std::path::{Path, PathBuf};

use glam::{Mat3, Vec3};
use thiserror::Error;

use crate::geometry::sampling::{sample_box, sample_near_surface};
use crate::geometry::transform::MODEL_DOMAIN_HALF_EXTENT;
use crate::geometry::{Aabb, Mesh, Occupancy, Similarity};
use crate::seed::mix_seed;

/// Bit of [`SampleSet::labels`]: the point is inside the complete shape C.
pub const LABEL_COMPLETE: u8 = 1 << 0;
/// Bit: inside the break set B (the part of space that the fracture keeps).
pub const LABEL_BREAK: u8 = 1 << 1;
/// Bit: inside the fractured part F = C ∩ B.
pub const LABEL_FRACTURED: u8 = 1 << 2;
/// Bit: inside the restoration R = C \ B.
pub const LABEL_RESTORATION: u8 = 1 << 3;
/// The four occupancy bits.
pub const LABEL_OCCUPANCY_MASK: u8 = 0b0000_1111;
/// Position of the [`SampleSource`] field in a label byte.
pub const LABEL_SOURCE_SHIFT: u32 = 4;
/// The [`SampleSource`] field of a label byte.
pub const LABEL_SOURCE_MASK: u8 = 0b0111_0000;

/// Standard deviation of the Gaussian offset of near-surface samples, in model units
/// (the reference's N(0, 0.01²)).
pub const NEAR_SURFACE_SIGMA: f32 = 0.01;

/// The file's magic bytes.
pub const MAGIC: [u8; 8] = *b"SMSAMPL\0";
/// The format version this code writes and reads.
pub const FORMAT_VERSION: u32 = 1;
/// Flag: label bits 4–6 carry the [`SampleSource`] (always set by this writer).
pub const FLAG_SOURCES: u32 = 1;
/// Bytes before the points: magic, version, flags, count and the 13 f32 of the similarity.
pub const HEADER_BYTES: usize = 8 + 4 + 4 + 8 + SIMILARITY_FLOATS * 4;
/// Bytes per point: three f32 coordinates and one label byte.
pub const BYTES_PER_POINT: usize = 13;
/// Bytes of the trailing checksum.
pub const CHECKSUM_BYTES: usize = 4;
const SIMILARITY_FLOATS: usize = 13;

/// Where a sample point was drawn (label bits 4–6).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum SampleSource {
    /// Not recorded (e.g. points built from a user's occupancy samples).
    Unspecified = 0,
    /// Uniform in the model domain cube.
    Uniform = 1,
    /// Near the surface of the complete shape C.
    NearComplete = 2,
    /// Near the surface of the fractured part F.
    NearFractured = 3,
    /// Near the surface of the restoration R.
    NearRestoration = 4,
}

impl SampleSource {
    /// The source stored in a label byte; `None` for the unused values 5–7.
    pub fn from_label(label: u8) -> Option<Self> {
        match (label & LABEL_SOURCE_MASK) >> LABEL_SOURCE_SHIFT {
            0 => Some(Self::Unspecified),
            1 => Some(Self::Uniform),
            2 => Some(Self::NearComplete),
            3 => Some(Self::NearFractured),
            4 => Some(Self::NearRestoration),
            _ => None,
        }
    }

    /// True for the three near-surface sources.
    pub fn is_near_surface(self) -> bool {
        matches!(
            self,
            Self::NearComplete | Self::NearFractured | Self::NearRestoration
        )
    }

    /// This source placed in label bits 4–6.
    pub fn label_bits(self) -> u8 {
        (self as u8) << LABEL_SOURCE_SHIFT
    }
}

/// The consistent label byte of a point from its two independent facts, inside C and inside B,
/// plus where it was drawn.
pub fn label_for(in_complete: bool, in_break: bool, source: SampleSource) -> u8 {
    let mut label = source.label_bits();
    if in_complete {
        label |= LABEL_COMPLETE;
    }
    if in_break {
        label |= LABEL_BREAK;
    }
    if in_complete && in_break {
        label |= LABEL_FRACTURED;
    }
    if in_complete && !in_break {
        label |= LABEL_RESTORATION;
    }
    label
}

/// True when a label byte is one [`label_for`] can produce: F = C ∧ B, R = C ∧ ¬B, a known
/// source and bit 7 clear.
pub fn label_is_consistent(label: u8) -> bool {
    let c = label & LABEL_COMPLETE != 0;
    let b = label & LABEL_BREAK != 0;
    let f = label & LABEL_FRACTURED != 0;
    let r = label & LABEL_RESTORATION != 0;
    label & 0x80 == 0
        && SampleSource::from_label(label).is_some()
        && f == (c && b)
        && r == (c && !b)
}

/// Why a sample set or a samples file is not valid.
#[derive(Debug, Error)]
pub enum SampleError {
    /// Reading or writing the file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The file ends before the field it is reading.
    #[error("truncated samples file: {what} needs {needed} bytes, the file has {actual}")]
    Truncated {
        /// The part being read.
        what: &'static str,
        /// Bytes needed up to the end of that part.
        needed: u64,
        /// Bytes present.
        actual: u64,
    },
    /// The file does not start with `SMSAMPL\0`.
    #[error("not a samples file (bad magic {0:02x?})")]
    BadMagic([u8; 8]),
    /// A format version this code does not read.
    #[error("unsupported samples format version {found} (this build reads {FORMAT_VERSION})")]
    UnsupportedVersion {
        /// The version in the file.
        found: u32,
    },
    /// Flag bits this version does not define.
    #[error("unknown flag bits {0:#x} in samples file")]
    UnknownFlags(u32),
    /// The point count does not match the file's length.
    #[error("samples file holds {actual} bytes but its count {count} needs {expected}")]
    LengthMismatch {
        /// The count in the header.
        count: u64,
        /// Bytes that count implies (None-like `u64::MAX` when it overflows).
        expected: u64,
        /// Bytes present.
        actual: u64,
    },
    /// The checksum does not match the content.
    #[error("samples file checksum mismatch: stored {stored:#010x}, computed {computed:#010x}")]
    ChecksumMismatch {
        /// The CRC in the file.
        stored: u32,
        /// The CRC of the content.
        computed: u32,
    },
    /// `points` and `labels` differ in length.
    #[error("{points} points but {labels} labels")]
    MismatchedLengths {
        /// Number of points.
        points: usize,
        /// Number of labels.
        labels: usize,
    },
    /// A label violates F = C ∧ B, R = C ∧ ¬B, or uses undefined bits.
    #[error("label {label:#010b} of point {index} is inconsistent")]
    InconsistentLabel {
        /// The point.
        index: usize,
        /// Its label byte.
        label: u8,
    },
    /// A coordinate is NaN or infinite.
    #[error("point {0} has a non-finite coordinate")]
    NonFinitePoint(usize),
    /// The stored similarity is not a proper rotation with a positive finite scale.
    #[error("the samples' model-from-frame transform is not a valid similarity")]
    InvalidSimilarity,
    /// A mesh to sample near is empty.
    #[error("cannot sample near the surface of the empty {0} mesh")]
    EmptyMesh(&'static str),
    /// A set to draw from has no points.
    #[error("the sample set is empty")]
    EmptySet,
    /// A set to index holds more points than 32-bit indices reach.
    #[error("{0} points in one sample set: at most 2³² are indexed")]
    TooManyPoints(usize),
}

/// Points in the model frame with one label byte each (bits `LABEL_*`, see the module docs), and
/// the transform from the frame of their meshes to the model frame.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SampleSet {
    /// Point coordinates in the model frame.
    pub points: Vec<[f32; 3]>,
    /// Label bits per point, `labels[i]` belongs to `points[i]`.
    pub labels: Vec<u8>,
    /// Maps the frame of the meshes these samples belong to into the model frame.
    pub model_from_frame: Similarity,
}

impl SampleSet {
    /// Number of points.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// True when there are no points.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Point `i` as a vector.
    pub fn point(&self, i: usize) -> Vec3 {
        Vec3::from(self.points[i])
    }

    /// Where point `i` was drawn (`Unspecified` for an undefined value).
    pub fn source(&self, i: usize) -> SampleSource {
        SampleSource::from_label(self.labels[i]).unwrap_or(SampleSource::Unspecified)
    }

    /// Whether point `i` has any of the bits of `label_bit` set.
    pub fn is_inside(&self, i: usize, label_bit: u8) -> bool {
        self.labels[i] & label_bit != 0
    }

    /// Number of points with any of the bits of `label_bit` set.
    pub fn count_inside(&self, label_bit: u8) -> usize {
        self.labels.iter().filter(|&&l| l & label_bit != 0).count()
    }

    /// Indices of the points drawn from `source`.
    pub fn indices_from(&self, source: SampleSource) -> Vec<u32> {
        (0..self.len() as u32)
            .filter(|&i| self.source(i as usize) == source)
            .collect()
    }

    /// The points at `indices`, in that order, with the same transform.
    pub fn subset(&self, indices: &[u32]) -> SampleSet {
        SampleSet {
            points: indices.iter().map(|&i| self.points[i as usize]).collect(),
            labels: indices.iter().map(|&i| self.labels[i as usize]).collect(),
            model_from_frame: self.model_from_frame,
        }
    }

    /// Checks lengths, finite points, label consistency and the transform.
    pub fn validate(&self) -> Result<(), SampleError> {
        if self.points.len() != self.labels.len() {
            return Err(SampleError::MismatchedLengths {
                points: self.points.len(),
                labels: self.labels.len(),
            });
        }
        if let Some(index) = self
            .points
            .iter()
            .position(|p| !p.iter().all(|c| c.is_finite()))
        {
            return Err(SampleError::NonFinitePoint(index));
        }
        if let Some(index) = self.labels.iter().position(|&l| !label_is_consistent(l)) {
            return Err(SampleError::InconsistentLabel {
                index,
                label: self.labels[index],
            });
        }
        if !similarity_is_valid(&self.model_from_frame) {
            return Err(SampleError::InvalidSimilarity);
        }
        Ok(())
    }

    /// The file image (format in the module docs), after [`SampleSet::validate`], so nothing is
    /// written that [`SampleSet::from_bytes`] would refuse.
    pub fn to_bytes(&self) -> Result<Vec<u8>, SampleError> {
        self.validate()?;
        let n = self.len();
        let mut bytes = Vec::with_capacity(HEADER_BYTES + n * BYTES_PER_POINT + CHECKSUM_BYTES);
        bytes.extend_from_slice(&MAGIC);
        bytes.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        bytes.extend_from_slice(&FLAG_SOURCES.to_le_bytes());
        bytes.extend_from_slice(&(n as u64).to_le_bytes());
        for x in similarity_to_floats(&self.model_from_frame) {
            bytes.extend_from_slice(&x.to_le_bytes());
        }
        for c in self.points.iter().flatten() {
            bytes.extend_from_slice(&c.to_le_bytes());
        }
        bytes.extend_from_slice(&self.labels);
        let crc = crc32fast::hash(&bytes);
        bytes.extend_from_slice(&crc.to_le_bytes());
        Ok(bytes)
    }

    /// Parses and validates a file image. Never panics and never allocates from the stored count
    /// before the length has confirmed it.
    pub fn from_bytes(bytes: &[u8]) -> Result<SampleSet, SampleError> {
        let actual = bytes.len() as u64;
        let need = |what: &'static str, needed: usize| {
            if bytes.len() < needed {
                Err(SampleError::Truncated {
                    what,
                    needed: needed as u64,
                    actual,
                })
            } else {
                Ok(())
            }
        };
        need("the magic", 8)?;
        let magic: [u8; 8] = bytes[..8].try_into().unwrap_or_default();
        if magic != MAGIC {
            return Err(SampleError::BadMagic(magic));
        }
        need("the version", 12)?;
        let version = read_u32(bytes, 8);
        if version != FORMAT_VERSION {
            return Err(SampleError::UnsupportedVersion { found: version });
        }
        need("the header", HEADER_BYTES)?;
        let flags = read_u32(bytes, 12);
        if flags & !FLAG_SOURCES != 0 {
            return Err(SampleError::UnknownFlags(flags & !FLAG_SOURCES));
        }
        let count = u64::from_le_bytes(bytes[16..24].try_into().unwrap_or_default());
        let expected = count
            .checked_mul(BYTES_PER_POINT as u64)
            .and_then(|b| b.checked_add((HEADER_BYTES + CHECKSUM_BYTES) as u64));
        match expected {
            Some(e) if e == actual => {}
            Some(e) if e > actual => {
                return Err(SampleError::Truncated {
                    what: "the points, labels and checksum",
                    needed: e,
                    actual,
                });
            }
            _ => {
                return Err(SampleError::LengthMismatch {
                    count,
                    expected: expected.unwrap_or(u64::MAX),
                    actual,
                });
            }
        }
        // The length matched, so the count fits in memory as the file does.
        let n = count as usize;
        let body = bytes.len() - CHECKSUM_BYTES;
        let stored = read_u32(bytes, body);
        let computed = crc32fast::hash(&bytes[..body]);
        if stored != computed {
            return Err(SampleError::ChecksumMismatch { stored, computed });
        }
        let floats: Vec<f32> = (0..SIMILARITY_FLOATS)
            .map(|i| read_f32(bytes, 24 + 4 * i))
            .collect();
        let model_from_frame = similarity_from_floats(&floats);
        let points_start = HEADER_BYTES;
        let labels_start = points_start + 12 * n;
        let points = bytes[points_start..labels_start]
            .chunks_exact(12)
            .map(|c| [read_f32(c, 0), read_f32(c, 4), read_f32(c, 8)])
            .collect();
        let labels = bytes[labels_start..labels_start + n].to_vec();
        let set = SampleSet {
            points,
            labels,
            model_from_frame,
        };
        set.validate()?;
        if flags & FLAG_SOURCES == 0
            && let Some(index) = set.labels.iter().position(|l| l & LABEL_SOURCE_MASK != 0)
        {
            return Err(SampleError::InconsistentLabel {
                index,
                label: set.labels[index],
            });
        }
        Ok(set)
    }

    /// Writes the file (through a temporary file renamed into place, so a reader never sees half
    /// a file).
    pub fn write(&self, path: &Path) -> Result<(), SampleError> {
        let bytes = self.to_bytes()?;
        let io = |source| SampleError::Io {
            path: path.to_path_buf(),
            source,
        };
        let mut tmp = path.as_os_str().to_owned();
        tmp.push(".tmp");
        let tmp = PathBuf::from(tmp);
        let mut file = std::fs::File::create(&tmp).map_err(io)?;
        file.write_all(&bytes).map_err(io)?;
        file.sync_all().map_err(io)?;
        drop(file);
        std::fs::rename(&tmp, path).map_err(io)
    }

    /// Reads and validates a file.
    pub fn read(path: &Path) -> Result<SampleSet, SampleError> {
        let bytes = std::fs::read(path).map_err(|source| SampleError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_bytes(&bytes)
    }
}

/// Labelled samples of one fracture: half near the surfaces of C, F and R (a third each, with
/// N(0, [`NEAR_SURFACE_SIGMA`]²) noise on each coordinate in the model frame), half uniform in the
/// model domain cube [−[`MODEL_DOMAIN_HALF_EXTENT`], +[`MODEL_DOMAIN_HALF_EXTENT`]]³.
///
/// `complete` is C's occupancy and `removed` the removed region's (a fracture's tool: R = C ∩
/// removed, B its complement), both in the frame of `meshes`, which are C, F and R; `to_model`
/// maps that frame into the model frame (the F-normalised one). Points are returned in the model
/// frame, near-surface ones first (C, F, R), then the uniform ones; each label is the exact
/// occupancy of C and of the removed region at the point mapped back into that frame. With
/// `count` odd the uniform half gets the extra point; the near half splits with the remainder
/// going to C, then F. Deterministic for `seed` on any thread count.
pub fn generate_samples(
    complete: &dyn Occupancy,
    removed: &dyn Occupancy,
    meshes: (&Mesh, &Mesh, &Mesh),
    to_model: &Similarity,
    count: usize,
    seed: u64,
) -> Result<SampleSet, SampleError> {
    let near = count / 2;
    let parts = [
        (meshes.0, SampleSource::NearComplete, "complete"),
        (meshes.1, SampleSource::NearFractured, "fractured"),
        (meshes.2, SampleSource::NearRestoration, "restoration"),
    ];
    let mut points: Vec<Vec3> = Vec::with_capacity(count);
    let mut sources = Vec::with_capacity(count);
    for (index, (mesh, source, name)) in parts.into_iter().enumerate() {
        let wanted = near / 3 + usize::from(index < near % 3);
        if wanted == 0 {
            continue;
        }
        let in_model = to_model.mesh_to_model(mesh);
        let drawn = sample_near_surface(
            &in_model,
            wanted,
            NEAR_SURFACE_SIGMA,
            mix_seed(seed, index as u64),
        );
        if drawn.len() != wanted {
            return Err(SampleError::EmptyMesh(name));
        }
        points.extend(drawn);
        sources.extend(std::iter::repeat_n(source, wanted));
    }
    let uniform = count - points.len();
    let domain = Aabb::new(
        Vec3::splat(-MODEL_DOMAIN_HALF_EXTENT),
        Vec3::splat(MODEL_DOMAIN_HALF_EXTENT),
    );
    points.extend(sample_box(domain, uniform, mix_seed(seed, 3)));
    sources.extend(std::iter::repeat_n(SampleSource::Uniform, uniform));
    let in_frame: Vec<Vec3> = points.iter().map(|&q| to_model.to_caller(q)).collect();
    let in_complete = complete.contains_batch(&in_frame);
    let in_tool = removed.contains_batch(&in_frame);
    let labels = in_complete
        .iter()
        .zip(&in_tool)
        .zip(&sources)
        .map(|((&c, &t), &source)| label_for(c, !t, source))
        .collect();
    Ok(SampleSet {
        points: points.iter().map(|p| p.to_array()).collect(),
        labels,
        model_from_frame: *to_model,
    })
}

fn read_u32(bytes: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([bytes[at], bytes[at + 1], bytes[at + 2], bytes[at + 3]])
}

fn read_f32(bytes: &[u8], at: usize) -> f32 {
    f32::from_bits(read_u32(bytes, at))
}

fn similarity_to_floats(s: &Similarity) -> [f32; SIMILARITY_FLOATS] {
    let mut out = [0.0; SIMILARITY_FLOATS];
    out[..9].copy_from_slice(&s.rotation.to_cols_array());
    out[9] = s.scale;
    out[10..].copy_from_slice(&s.translation.to_array());
    out
}

fn similarity_from_floats(f: &[f32]) -> Similarity {
    let mut rotation = [0.0; 9];
    rotation.copy_from_slice(&f[..9]);
    Similarity {
        rotation: Mat3::from_cols_array(&rotation),
        scale: f[9],
        translation: Vec3::new(f[10], f[11], f[12]),
    }
}

/// A proper rotation (orthonormal to 1e-3, determinant +1), finite positive scale, finite shift.
fn similarity_is_valid(s: &Similarity) -> bool {
    let r = s.rotation;
    let finite = r.to_cols_array().iter().all(|x| x.is_finite())
        && s.translation.is_finite()
        && s.scale.is_finite();
    let orthonormal = (r.transpose() * r)
        .to_cols_array()
        .iter()
        .zip(Mat3::IDENTITY.to_cols_array())
        .all(|(a, b)| (a - b).abs() < 1e-3);
    finite && s.scale > 0.0 && orthonormal && r.determinant() > 0.0
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::fracture::{FractureConfig, fracture_solid};
    use crate::geometry::Solid;

    /// An exact ball of radius 0.4 off the origin, so the model frame is not the identity.
    struct Ball;

    impl Occupancy for Ball {
        fn contains(&self, p: Vec3) -> bool {
            self.signed_distance(p) < 0.0
        }
    }

    impl Solid for Ball {
        fn signed_distance(&self, p: Vec3) -> f32 {
            (p - Vec3::new(0.3, -0.2, 0.1)).length() - 0.4
        }
        fn bounds(&self) -> Aabb {
            Aabb::new(Vec3::new(-0.1, -0.6, -0.3), Vec3::new(0.7, 0.2, 0.5))
        }
    }

    fn small_config(samples: usize) -> FractureConfig {
        FractureConfig {
            resolution: 48,
            volume_points: 8000,
            samples,
            ..FractureConfig::DATASET_2
        }
    }

    /// A small consistent set with every label kind and a non-trivial transform.
    fn small_set() -> SampleSet {
        let labels = vec![
            label_for(true, true, SampleSource::NearComplete),
            label_for(true, false, SampleSource::NearFractured),
            label_for(false, true, SampleSource::Uniform),
            label_for(false, false, SampleSource::NearRestoration),
            label_for(true, true, SampleSource::Unspecified),
        ];
        SampleSet {
            points: (0..5)
                .map(|i| [i as f32 * 0.1, -0.25 * i as f32, 0.5 - 0.01 * i as f32])
                .collect(),
            labels,
            model_from_frame: Similarity {
                rotation: Mat3::from_rotation_y(0.7),
                scale: 2.5,
                translation: Vec3::new(0.1, -0.2, 0.3),
            },
        }
    }

    /// Rewrites the checksum after a deliberate edit, so the check behind it is reached.
    fn resealed(mut bytes: Vec<u8>) -> Vec<u8> {
        let body = bytes.len() - CHECKSUM_BYTES;
        let crc = crc32fast::hash(&bytes[..body]);
        bytes[body..].copy_from_slice(&crc.to_le_bytes());
        bytes
    }

    #[test]
    fn labels_are_consistent_exactly_when_f_and_r_follow_c_and_b() {
        for c in [false, true] {
            for b in [false, true] {
                let label = label_for(c, b, SampleSource::Uniform);
                assert!(label_is_consistent(label));
                assert_eq!(label & LABEL_FRACTURED != 0, c && b);
                assert_eq!(label & LABEL_RESTORATION != 0, c && !b);
            }
        }
        let consistent = (0..=255u8).filter(|&l| label_is_consistent(l)).count();
        assert_eq!(consistent, 4 * 5, "4 occupancy patterns × 5 sources");
        assert!(!label_is_consistent(LABEL_FRACTURED));
        assert!(!label_is_consistent(LABEL_COMPLETE | LABEL_BREAK));
        assert!(!label_is_consistent(
            LABEL_COMPLETE | LABEL_RESTORATION | 0x80
        ));
        assert!(!label_is_consistent(
            LABEL_COMPLETE | LABEL_RESTORATION | (5 << 4)
        ));
    }

    #[test]
    fn files_round_trip_in_memory_and_on_disk() {
        let set = small_set();
        let bytes = set.to_bytes().unwrap();
        assert_eq!(
            bytes.len(),
            HEADER_BYTES + 5 * BYTES_PER_POINT + CHECKSUM_BYTES
        );
        assert_eq!(&bytes[..8], b"SMSAMPL\0");
        assert_eq!(SampleSet::from_bytes(&bytes).unwrap(), set);
        let path =
            std::env::temp_dir().join(format!("shapemend-samples-{}.bin", std::process::id()));
        set.write(&path).unwrap();
        assert_eq!(SampleSet::read(&path).unwrap(), set);
        std::fs::remove_file(&path).unwrap();
        assert!(matches!(
            SampleSet::read(&path),
            Err(SampleError::Io { .. })
        ));
        let empty = SampleSet::default();
        assert_eq!(
            SampleSet::from_bytes(&empty.to_bytes().unwrap()).unwrap(),
            empty
        );
    }

    #[test]
    fn every_truncation_and_every_flipped_byte_is_rejected() {
        let bytes = small_set().to_bytes().unwrap();
        for len in 0..bytes.len() {
            assert!(
                matches!(
                    SampleSet::from_bytes(&bytes[..len]),
                    Err(SampleError::Truncated { .. } | SampleError::LengthMismatch { .. })
                ),
                "a file cut at {len} bytes was accepted"
            );
        }
        let mut longer = bytes.clone();
        longer.push(0);
        assert!(matches!(
            SampleSet::from_bytes(&longer),
            Err(SampleError::LengthMismatch { .. })
        ));
        for at in 0..bytes.len() {
            for mask in [0x01u8, 0x80, 0xff] {
                let mut corrupt = bytes.clone();
                corrupt[at] ^= mask;
                assert!(
                    SampleSet::from_bytes(&corrupt).is_err(),
                    "byte {at} ^ {mask:#x} went unnoticed"
                );
            }
        }
    }

    #[test]
    fn each_kind_of_bad_header_or_content_has_its_error() {
        let bytes = small_set().to_bytes().unwrap();
        let mut magic = bytes.clone();
        magic[0] = b'X';
        assert!(matches!(
            SampleSet::from_bytes(&magic),
            Err(SampleError::BadMagic(_))
        ));

        let mut version = bytes.clone();
        version[8..12].copy_from_slice(&2u32.to_le_bytes());
        assert!(matches!(
            SampleSet::from_bytes(&resealed(version)),
            Err(SampleError::UnsupportedVersion { found: 2 })
        ));

        let mut flags = bytes.clone();
        flags[12..16].copy_from_slice(&0x5u32.to_le_bytes());
        assert!(matches!(
            SampleSet::from_bytes(&resealed(flags)),
            Err(SampleError::UnknownFlags(4))
        ));

        for (count, more) in [
            (6u64, true),
            (4, false),
            (u64::MAX, false),
            (u64::MAX / 13, false),
            ((u64::MAX - 100) / 13, true),
        ] {
            let mut wrong = bytes.clone();
            wrong[16..24].copy_from_slice(&count.to_le_bytes());
            let result = SampleSet::from_bytes(&resealed(wrong));
            if more {
                assert!(
                    matches!(result, Err(SampleError::Truncated { .. })),
                    "{count}: {result:?}"
                );
            } else {
                assert!(
                    matches!(result, Err(SampleError::LengthMismatch { .. })),
                    "{count}: {result:?}"
                );
            }
        }

        let mut crc = bytes.clone();
        let last = crc.len() - 1;
        crc[last] ^= 1;
        assert!(matches!(
            SampleSet::from_bytes(&crc),
            Err(SampleError::ChecksumMismatch { .. })
        ));

        let labels_at = HEADER_BYTES + 5 * 12;
        let mut label = bytes.clone();
        label[labels_at + 1] |= LABEL_FRACTURED;
        assert!(matches!(
            SampleSet::from_bytes(&resealed(label)),
            Err(SampleError::InconsistentLabel { index: 1, .. })
        ));

        let mut no_sources = bytes.clone();
        no_sources[12..16].copy_from_slice(&0u32.to_le_bytes());
        assert!(matches!(
            SampleSet::from_bytes(&resealed(no_sources)),
            Err(SampleError::InconsistentLabel { index: 0, .. })
        ));

        let mut nan = bytes.clone();
        nan[HEADER_BYTES + 12 * 3 + 4..HEADER_BYTES + 12 * 3 + 8]
            .copy_from_slice(&f32::NAN.to_le_bytes());
        assert!(matches!(
            SampleSet::from_bytes(&resealed(nan)),
            Err(SampleError::NonFinitePoint(3))
        ));

        let mut scale = bytes.clone();
        scale[24 + 36..24 + 40].copy_from_slice(&(-1.0f32).to_le_bytes());
        assert!(matches!(
            SampleSet::from_bytes(&resealed(scale)),
            Err(SampleError::InvalidSimilarity)
        ));

        let mut mismatched = small_set();
        mismatched.labels.pop();
        assert!(matches!(
            mismatched.to_bytes(),
            Err(SampleError::MismatchedLengths {
                points: 5,
                labels: 4
            })
        ));
    }

    #[test]
    fn generated_samples_are_split_in_half_exactly_labelled_and_deterministic() {
        let out = fracture_solid(&Ball, &small_config(3001), 5).unwrap();
        let set = &out.samples;
        assert_eq!(set.len(), 3001);
        set.validate().unwrap();
        let count = |s| set.indices_from(s).len();
        assert_eq!(count(SampleSource::Uniform), 1501);
        assert_eq!(
            [
                count(SampleSource::NearComplete),
                count(SampleSource::NearFractured),
                count(SampleSource::NearRestoration)
            ],
            [500, 500, 500]
        );
        let to_frame = |q: [f32; 3]| set.model_from_frame.to_caller(Vec3::from(q));
        let h = MODEL_DOMAIN_HALF_EXTENT;
        for i in 0..set.len() {
            let p = to_frame(set.points[i]);
            let c = Ball.contains(p);
            let b = !out.fracture.tool.contains(p);
            assert_eq!(
                set.labels[i] & LABEL_OCCUPANCY_MASK,
                label_for(c, b, SampleSource::Unspecified)
            );
            match set.source(i) {
                SampleSource::Uniform => {
                    assert!(set.points[i].iter().all(|x| x.abs() <= h));
                }
                SampleSource::NearComplete => {
                    // N(0, 0.01²) per coordinate in the model frame: within 6σ·√3 of C's surface
                    // (plus a meshing cell) after scaling back.
                    let d = Ball.signed_distance(p).abs() * set.model_from_frame.scale;
                    assert!(d < 0.12, "near-C point {d} from the surface");
                }
                _ => {}
            }
        }
        // Both sides of every label occur, so balanced draws are possible for training.
        for bit in [
            LABEL_COMPLETE,
            LABEL_BREAK,
            LABEL_FRACTURED,
            LABEL_RESTORATION,
        ] {
            let inside = set.count_inside(bit);
            assert!(
                inside > 50 && inside < set.len() - 50,
                "bit {bit}: {inside}"
            );
        }
        let again = fracture_solid(&Ball, &small_config(3001), 5).unwrap();
        assert_eq!(&again.samples, set);
        let other = fracture_solid(&Ball, &small_config(3001), 6).unwrap();
        assert_ne!(other.samples.points, set.points);
    }

    #[test]
    fn near_surface_noise_has_the_requested_spread() {
        let out = fracture_solid(&Ball, &small_config(12_000), 2).unwrap();
        let set = &out.samples;
        // Distances to C's surface in model units for near-C points: a surface point plus
        // N(0, σ²) per axis is at |normal component| ~ half-normal(σ) from a flat-ish surface.
        let distances: Vec<f32> = set
            .indices_from(SampleSource::NearComplete)
            .iter()
            .map(|&i| {
                let p = set.model_from_frame.to_caller(set.point(i as usize));
                Ball.signed_distance(p).abs() * set.model_from_frame.scale
            })
            .collect();
        let mean = distances.iter().sum::<f32>() / distances.len() as f32;
        // E|N(0, σ²)| = σ·√(2/π) ≈ 0.008; meshing at 48³ adds a little.
        assert!((0.006..0.011).contains(&mean), "mean distance {mean}");
    }
}
