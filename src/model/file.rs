//! The model file: one self-describing `.smm` file per trained class.
//!
//! Layout (all integers little-endian):
//!
//! | bytes | content |
//! |---|---|
//! | 8 | magic `SHAPEMND` |
//! | 4 | format version (u32: 1, or [`FORMAT_VERSION`] 2 for networks that read a Fourier encoding) |
//! | 4 | header length H (u32) |
//! | H | JSON header ([`ModelHeader`]: architecture, class, normalisation, training summary) |
//! | 4 | tensor count T (u32) |
//! | T × | tensor: name length (u16), UTF-8 name, rank (u8), dims (u32 each), f32 values |
//! | 4 | CRC-32 (IEEE) of every byte before it |
//!
//! A file is written in the oldest version that can describe it ([`format_version_for`]), so a
//! build that predates the Fourier encoding reads every file without one and refuses the others
//! by their version. Reading checks the magic (else [`ModelFileError::Format`]), then the
//! version (one this build does not read is [`ModelFileError::Incompatible`], whatever
//! follows), then the checksum, then every length against the bytes that remain before anything
//! is allocated, the network sizes against generous limits before anything is computed from
//! them, and finally the tensors' names and shapes against the architecture in the header (a
//! mismatch is `Incompatible`). Corrupt, truncated or inconsistent files are `Format` errors;
//! nothing panics.

use std::path::Path;

use burn::tensor::Device;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use super::decoder::{DecoderError, NamedTensor, ShapeDecoder, ShapeDecoderConfig};
use crate::geometry::Similarity;

/// The first eight bytes of every model file.
pub const MAGIC: [u8; 8] = *b"SHAPEMND";

/// The newest format this code writes and reads: version 2 adds the networks' Fourier encoding
/// (`fourier_octaves` in the header's architecture) to version 1.
pub const FORMAT_VERSION: u32 = 2;

/// The oldest format this code reads.
pub const OLDEST_FORMAT_VERSION: u32 = 1;

/// The version a model of `architecture` is written in: the oldest that describes it.
pub fn format_version_for(architecture: &ShapeDecoderConfig) -> u32 {
    if architecture.is_fourier_encoded() {
        2
    } else {
        1
    }
}

/// File name extension of model files.
pub const MODEL_FILE_EXTENSION: &str = "smm";

/// Largest accepted JSON header; real headers are about a kilobyte.
const MAX_HEADER_BYTES: u32 = 1 << 20;

/// Largest accepted tensor count; the paper model has 40 tensors.
const MAX_TENSORS: u32 = 4096;

/// Largest accepted tensor name.
const MAX_NAME_BYTES: u16 = 256;

/// Largest accepted tensor rank.
const MAX_RANK: u8 = 4;

/// The normalisation of [`ModelHeader::normalisation`] for F's longest side `frame_side` in the
/// model frame (1 for every shipped small-break model): F's box, Y up, longest side
/// `frame_side` (`Similarity::normalizing_to`).
pub fn normalisation_name(frame_side: f32) -> String {
    format!("{NORMALISATION_PREFIX}{frame_side}-y-up")
}

const NORMALISATION_PREFIX: &str = "fractured-bbox-longest-side-";

/// Why a model file could not be written or read.
#[derive(Debug, Error)]
pub enum ModelFileError {
    /// Reading or writing the file failed.
    #[error("model file I/O failed: {0}")]
    Io(#[from] std::io::Error),
    /// The bytes are not a model file, or a truncated or corrupt one.
    #[error("not a valid shapemend model file: {0}")]
    Format(String),
    /// A valid model file this code cannot use: another format version, or weights that do not
    /// match the architecture it declares.
    #[error("incompatible model file: {0}")]
    Incompatible(String),
}

/// Final loss values of a training run (means over the last epoch).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct LossSummary {
    /// The minimised total.
    pub total: f32,
    /// BCE(c, C).
    pub complete: f32,
    /// BCE(b, B).
    #[serde(rename = "break")]
    pub break_: f32,
    /// BCE(ô_F, F).
    pub fractured: f32,
    /// BCE(ô_R, R).
    pub restoration: f32,
    /// The weighted code regulariser.
    pub code: f32,
}

/// What the training did, recorded in the header for the user and for comparisons.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct TrainingSummary {
    /// Epochs trained (including those before a resume).
    pub epochs: usize,
    /// Wall-clock seconds of training (of this run, after a resume).
    pub seconds: f64,
    /// Number of training shapes.
    pub shapes: usize,
    /// Loss values of the last epoch.
    pub final_losses: LossSummary,
    /// Best validation score (Chamfer distance) if a validation ran, and its epoch.
    pub validation_cd: Option<f64>,
    /// The epoch whose weights were kept (the best validation epoch, or the last).
    pub kept_epoch: usize,
    /// The training seed.
    pub seed: u64,
}

/// Most fit starts a file may recommend (the restore options' own limit).
pub const MAX_RECOMMENDED_STARTS: usize = 64;

/// Restore settings the model recommends for its class, chosen by measurement when it was
/// trained; a restore follows them unless the caller sets the setting. Files without them
/// (every file before they existed) recommend nothing, and restore with the built-in defaults.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct RestoreDefaults {
    /// Depth (model units) of the join's cut of the completion's overshoot over F's skin
    /// (docs/METHOD.md §8); `None`: no cut beyond the sliver.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub join_skin_depth: Option<f32>,
    /// Starts of the latent fit (docs/METHOD.md §4); `None`: one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub infer_starts: Option<usize>,
}

impl RestoreDefaults {
    /// True when nothing is recommended.
    pub fn is_empty(&self) -> bool {
        *self == Self::default()
    }

    /// The recommendations if every value is usable (a depth finite and positive, 1 to 64
    /// starts), else a message naming the bad one.
    pub fn check(&self) -> Result<(), String> {
        if let Some(depth) = self.join_skin_depth
            && !(depth.is_finite() && depth > 0.0)
        {
            return Err(format!(
                "recommended join skin depth must be finite and positive, not {depth}"
            ));
        }
        match self.infer_starts {
            Some(starts) if !(1..=MAX_RECOMMENDED_STARTS).contains(&starts) => Err(format!(
                "recommended fit starts must be between 1 and {MAX_RECOMMENDED_STARTS}, not {starts}"
            )),
            _ => Ok(()),
        }
    }
}

/// The JSON header of a model file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelHeader {
    /// Equal to the binary format version.
    pub format_version: u32,
    /// The network architecture the weights belong to.
    pub architecture: ShapeDecoderConfig,
    /// The object class the model was trained on (e.g. "mug").
    pub class_name: String,
    /// Name of the normalisation convention that maps objects into the model frame; the
    /// restore pipeline must apply the same one.
    pub normalisation: String,
    /// The training run.
    pub training: TrainingSummary,
    /// Trainable parameters (a consistency check of the architecture).
    pub parameter_count: usize,
    /// The program that wrote the file, e.g. "shapemend 0.1.0".
    pub tool_version: String,
    /// Restore settings recommended for this model (absent in older files: none).
    #[serde(default, skip_serializing_if = "RestoreDefaults::is_empty")]
    pub restore_defaults: RestoreDefaults,
}

impl ModelHeader {
    /// F's longest side in the model frame, read from [`ModelHeader::normalisation`]; an error
    /// names a normalisation this code does not know (a restore in another frame would be
    /// silent garbage).
    pub fn frame_side(&self) -> Result<f32, ModelFileError> {
        let unknown = || {
            ModelFileError::Incompatible(format!(
                "unknown normalisation {:?} (expected {NORMALISATION_PREFIX}<side>-y-up)",
                self.normalisation
            ))
        };
        let rest = self
            .normalisation
            .strip_prefix(NORMALISATION_PREFIX)
            .ok_or_else(unknown)?;
        let side: f32 = rest
            .strip_suffix("-y-up")
            .unwrap_or(rest)
            .parse()
            .map_err(|_| unknown())?;
        if Similarity::is_frame_side(side) {
            Ok(side)
        } else {
            Err(unknown())
        }
    }
}

/// A trained model as stored: header and networks. Immutable once built, and `Send + Sync`, so
/// one loaded model can serve many restores at once (test-time training works on a private copy
/// of [`ModelFile::decoder`]).
#[derive(Debug, Clone)]
pub struct ModelFile {
    header: ModelHeader,
    decoder: ShapeDecoder,
    /// [`ModelHeader::frame_side`], checked when the file was made or read.
    frame_side: f32,
}

impl ModelFile {
    /// Wraps trained networks with their description; the version, architecture, parameter
    /// count, tool version and the normalisation of F-side `frame_side` (in (0, 1]) are filled
    /// in here.
    pub fn new(
        decoder: ShapeDecoder,
        class_name: impl Into<String>,
        frame_side: f32,
        training: TrainingSummary,
    ) -> Self {
        let architecture = decoder.config();
        let header = ModelHeader {
            format_version: format_version_for(&architecture),
            architecture,
            class_name: class_name.into(),
            normalisation: normalisation_name(frame_side),
            training,
            parameter_count: decoder.parameter_count(),
            tool_version: concat!("shapemend ", env!("CARGO_PKG_VERSION")).to_string(),
            restore_defaults: RestoreDefaults::default(),
        };
        debug_assert!(
            Similarity::is_frame_side(frame_side),
            "frame side {frame_side}"
        );
        Self {
            header,
            decoder,
            frame_side,
        }
    }

    /// F's longest side in the model frame the networks were trained in: restores must use it
    /// (`RestoreOptions::for_model`).
    pub fn frame_side(&self) -> f32 {
        self.frame_side
    }

    /// The same model recommending `defaults` to restores; fails (naming the value) when a
    /// recommendation is unusable.
    pub fn with_restore_defaults(
        mut self,
        defaults: RestoreDefaults,
    ) -> Result<Self, ModelFileError> {
        defaults.check().map_err(ModelFileError::Format)?;
        self.header.restore_defaults = defaults;
        Ok(self)
    }

    /// The header.
    pub fn header(&self) -> &ModelHeader {
        &self.header
    }

    /// The networks.
    pub fn decoder(&self) -> &ShapeDecoder {
        &self.decoder
    }

    /// Consumes the file, giving the networks.
    pub fn into_decoder(self) -> ShapeDecoder {
        self.decoder
    }

    /// The whole file as bytes.
    pub fn save_to_bytes(&self) -> Result<Vec<u8>, ModelFileError> {
        let header = serde_json::to_vec(&self.header)
            .map_err(|e| ModelFileError::Format(format!("header does not serialise: {e}")))?;
        let tensors = self.decoder.named_tensors();
        let mut out = Vec::with_capacity(
            header.len()
                + 32
                + tensors
                    .iter()
                    .map(|t| 64 + 4 * t.values.len())
                    .sum::<usize>(),
        );
        out.extend_from_slice(&MAGIC);
        out.extend_from_slice(&self.header.format_version.to_le_bytes());
        out.extend_from_slice(&length_u32(header.len(), "header")?.to_le_bytes());
        out.extend_from_slice(&header);
        write_tensor_table(&tensors, &mut out)?;
        let checksum = crc32fast::hash(&out);
        out.extend_from_slice(&checksum.to_le_bytes());
        Ok(out)
    }

    /// Writes the file to `path`.
    pub fn save(&self, path: impl AsRef<Path>) -> Result<(), ModelFileError> {
        std::fs::write(path, self.save_to_bytes()?)?;
        Ok(())
    }

    /// Reads a model file from bytes, placing the weights on `device`.
    pub fn load_from_bytes(bytes: &[u8], device: &Device) -> Result<Self, ModelFileError> {
        let (header, tensors) = parse(bytes)?;
        let decoder =
            ShapeDecoder::from_named_tensors(&header.architecture, &tensors, None, device)
                .map_err(|e| match e {
                    DecoderError::NonFiniteWeight(_) => ModelFileError::Format(e.to_string()),
                    other => ModelFileError::Incompatible(other.to_string()),
                })?;
        let frame_side = header.frame_side()?;
        Ok(Self {
            header,
            decoder,
            frame_side,
        })
    }

    /// Reads a model file from `path`, placing the weights on `device`.
    pub fn load(path: impl AsRef<Path>, device: &Device) -> Result<Self, ModelFileError> {
        let bytes = std::fs::read(path)?;
        Self::load_from_bytes(&bytes, device)
    }
}

fn length_u32(length: usize, what: &str) -> Result<u32, ModelFileError> {
    u32::try_from(length).map_err(|_| ModelFileError::Format(format!("{what} is too large")))
}

/// Appends the tensor table (count, then each tensor) to `out`.
pub(crate) fn write_tensor_table(
    tensors: &[NamedTensor],
    out: &mut Vec<u8>,
) -> Result<(), ModelFileError> {
    out.extend_from_slice(&length_u32(tensors.len(), "tensor count")?.to_le_bytes());
    for tensor in tensors {
        let name = tensor.name.as_bytes();
        let name_length = u16::try_from(name.len())
            .ok()
            .filter(|n| *n <= MAX_NAME_BYTES)
            .ok_or_else(|| {
                ModelFileError::Format(format!("tensor name {} too long", tensor.name))
            })?;
        let rank = u8::try_from(tensor.shape.len())
            .ok()
            .filter(|r| *r <= MAX_RANK)
            .ok_or_else(|| {
                ModelFileError::Format(format!("tensor {} rank too high", tensor.name))
            })?;
        out.extend_from_slice(&name_length.to_le_bytes());
        out.extend_from_slice(name);
        out.push(rank);
        for dim in &tensor.shape {
            out.extend_from_slice(&length_u32(*dim, "tensor dimension")?.to_le_bytes());
        }
        for value in &tensor.values {
            out.extend_from_slice(&value.to_le_bytes());
        }
    }
    Ok(())
}

/// A bounds-checked reader over a byte slice.
pub(crate) struct Reader<'a> {
    bytes: &'a [u8],
    position: usize,
}

impl<'a> Reader<'a> {
    pub(crate) fn new(bytes: &'a [u8]) -> Self {
        Self { bytes, position: 0 }
    }

    pub(crate) fn remaining(&self) -> usize {
        self.bytes.len() - self.position
    }

    pub(crate) fn take(&mut self, count: usize, what: &str) -> Result<&'a [u8], ModelFileError> {
        if count > self.remaining() {
            return Err(ModelFileError::Format(format!(
                "truncated: {what} needs {count} bytes, {} left",
                self.remaining()
            )));
        }
        let slice = &self.bytes[self.position..self.position + count];
        self.position += count;
        Ok(slice)
    }

    pub(crate) fn u8(&mut self, what: &str) -> Result<u8, ModelFileError> {
        Ok(self.take(1, what)?[0])
    }

    pub(crate) fn u16(&mut self, what: &str) -> Result<u16, ModelFileError> {
        let b = self.take(2, what)?;
        Ok(u16::from_le_bytes([b[0], b[1]]))
    }

    pub(crate) fn u32(&mut self, what: &str) -> Result<u32, ModelFileError> {
        let b = self.take(4, what)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }
}

/// Reads a tensor table written by [`write_tensor_table`].
pub(crate) fn read_tensor_table(reader: &mut Reader) -> Result<Vec<NamedTensor>, ModelFileError> {
    let count = reader.u32("tensor count")?;
    if count > MAX_TENSORS {
        return Err(ModelFileError::Format(format!(
            "{count} tensors is implausible"
        )));
    }
    let mut tensors = Vec::with_capacity(count as usize);
    for _ in 0..count {
        let name_length = reader.u16("tensor name length")?;
        if name_length > MAX_NAME_BYTES {
            return Err(ModelFileError::Format("tensor name too long".into()));
        }
        let name = std::str::from_utf8(reader.take(usize::from(name_length), "tensor name")?)
            .map_err(|_| ModelFileError::Format("tensor name is not UTF-8".into()))?
            .to_string();
        let rank = reader.u8("tensor rank")?;
        if rank == 0 || rank > MAX_RANK {
            return Err(ModelFileError::Format(format!(
                "tensor {name} has rank {rank}"
            )));
        }
        let mut shape = Vec::with_capacity(usize::from(rank));
        let mut elements = 1usize;
        for _ in 0..rank {
            let dim = reader.u32("tensor dimension")? as usize;
            elements = elements
                .checked_mul(dim)
                .ok_or_else(|| ModelFileError::Format(format!("tensor {name} is too large")))?;
            shape.push(dim);
        }
        let byte_count = elements
            .checked_mul(4)
            .filter(|n| *n <= reader.remaining())
            .ok_or_else(|| {
                ModelFileError::Format(format!("truncated: tensor {name} exceeds the file"))
            })?;
        let values = reader
            .take(byte_count, "tensor values")?
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
        tensors.push(NamedTensor {
            name,
            shape,
            values,
        });
    }
    Ok(tensors)
}

/// Checks the frame (magic, version, checksum) of a file with the given magic, whose version
/// must lie in `versions`, and returns the version and the bytes between it and the checksum.
pub(crate) fn checked_body<'a>(
    bytes: &'a [u8],
    magic: &[u8; 8],
    versions: std::ops::RangeInclusive<u32>,
) -> Result<(u32, &'a [u8]), ModelFileError> {
    if bytes.len() < 8 || &bytes[..8] != magic {
        return Err(ModelFileError::Format("bad magic".into()));
    }
    let mut reader = Reader::new(&bytes[8..]);
    let found = reader.u32("format version")?;
    if !versions.contains(&found) {
        let readable = if versions.start() == versions.end() {
            format!("version {}", versions.start())
        } else {
            format!("versions {} to {}", versions.start(), versions.end())
        };
        return Err(ModelFileError::Incompatible(format!(
            "format version {found}, this build reads {readable}"
        )));
    }
    if bytes.len() < 16 {
        return Err(ModelFileError::Format(
            "truncated before the checksum".into(),
        ));
    }
    let (content, stored) = bytes.split_at(bytes.len() - 4);
    let stored = u32::from_le_bytes([stored[0], stored[1], stored[2], stored[3]]);
    if crc32fast::hash(content) != stored {
        return Err(ModelFileError::Format(
            "checksum mismatch (corrupt or truncated)".into(),
        ));
    }
    Ok((found, &content[12..]))
}

fn parse(bytes: &[u8]) -> Result<(ModelHeader, Vec<NamedTensor>), ModelFileError> {
    let (version, body) = checked_body(bytes, &MAGIC, OLDEST_FORMAT_VERSION..=FORMAT_VERSION)?;
    let mut reader = Reader::new(body);
    let header_length = reader.u32("header length")?;
    if header_length > MAX_HEADER_BYTES {
        return Err(ModelFileError::Format(format!(
            "header of {header_length} bytes is implausible"
        )));
    }
    let header_bytes = reader.take(header_length as usize, "header")?;
    let header: ModelHeader = serde_json::from_slice(header_bytes)
        .map_err(|e| ModelFileError::Format(format!("header is not valid JSON: {e}")))?;
    if header.format_version != version {
        return Err(ModelFileError::Incompatible(format!(
            "header declares format version {}, the file is version {version}",
            header.format_version
        )));
    }
    header
        .restore_defaults
        .check()
        .map_err(ModelFileError::Format)?;
    check_architecture_size(&header.architecture)?;
    header.frame_side()?;
    header
        .architecture
        .validate()
        .map_err(|e| ModelFileError::Incompatible(e.to_string()))?;
    let needed = format_version_for(&header.architecture);
    if version < needed {
        return Err(ModelFileError::Incompatible(format!(
            "a Fourier-encoded architecture needs format version {needed}, the file is version \
             {version}"
        )));
    }
    if header.parameter_count != header.architecture.parameter_count() {
        return Err(ModelFileError::Incompatible(format!(
            "header counts {} parameters, its architecture has {}",
            header.parameter_count,
            header.architecture.parameter_count()
        )));
    }
    let tensors = read_tensor_table(&mut reader)?;
    if reader.remaining() != 0 {
        return Err(ModelFileError::Format(format!(
            "{} unexpected bytes after the weights",
            reader.remaining()
        )));
    }
    Ok((header, tensors))
}

/// Rejects network sizes no model file can hold, before anything is computed from them: a
/// header is a few bytes, so an absurd size in it is damage, not another architecture.
fn check_architecture_size(architecture: &ShapeDecoderConfig) -> Result<(), ModelFileError> {
    architecture
        .check_size()
        .map_err(|e| ModelFileError::Format(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::decoder::{DecoderConfig, Latents, Part, SkipStyle};
    use glam::Vec3;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn device() -> Device {
        Device::flex()
    }

    fn small_config() -> ShapeDecoderConfig {
        ShapeDecoderConfig {
            complete: DecoderConfig::plain(3, 8, 3).with_skip(1, SkipStyle::Concat),
            break_: Some(DecoderConfig::plain(2, 8, 2)),
        }
    }

    fn model_file(config: &ShapeDecoderConfig) -> ModelFile {
        let decoder = config
            .init(&device(), &mut ChaCha8Rng::seed_from_u64(4))
            .unwrap();
        ModelFile::new(
            decoder,
            "mug",
            1.0,
            TrainingSummary {
                epochs: 3,
                seconds: 1.5,
                shapes: 2,
                validation_cd: Some(1.25e-4),
                ..TrainingSummary::default()
            },
        )
    }

    /// Replaces the checksum so that a deliberate edit reaches the later checks.
    fn reseal(bytes: &mut [u8]) {
        let n = bytes.len() - 4;
        let checksum = crc32fast::hash(&bytes[..n]);
        bytes[n..].copy_from_slice(&checksum.to_le_bytes());
    }

    /// `file`'s weights behind `header` in a frame of format `version`, with a valid checksum.
    fn framed(version: u32, header: &ModelHeader, file: &ModelFile) -> Vec<u8> {
        let json = serde_json::to_vec(header).unwrap();
        let mut out = Vec::new();
        out.extend_from_slice(&MAGIC);
        out.extend_from_slice(&version.to_le_bytes());
        out.extend_from_slice(&(json.len() as u32).to_le_bytes());
        out.extend_from_slice(&json);
        write_tensor_table(&file.decoder().named_tensors(), &mut out).unwrap();
        out.extend_from_slice(&[0; 4]);
        reseal(&mut out);
        out
    }

    #[test]
    fn round_trip_gives_identical_outputs() {
        let file = model_file(&ShapeDecoderConfig::tiny());
        let bytes = file.save_to_bytes().unwrap();
        let loaded = ModelFile::load_from_bytes(&bytes, &device()).unwrap();
        assert_eq!(loaded.header(), file.header());
        assert_eq!(
            loaded.header().parameter_count,
            ShapeDecoderConfig::tiny().parameter_count()
        );
        let latents = Latents {
            complete: (0..8).map(|i| i as f32 * 0.05).collect(),
            break_: (0..8).map(|i| 0.3 - i as f32 * 0.05).collect(),
        };
        let points: Vec<Vec3> = (0..40)
            .map(|i| Vec3::new((i as f32 * 0.31).sin() * 0.5, 0.05 * i as f32 - 1.0, 0.2))
            .collect();
        for part in [
            Part::Complete,
            Part::Fractured,
            Part::Restoration,
            Part::Break,
        ] {
            let a = file.decoder().occupancy(&latents, &points, part).unwrap();
            let b = loaded.decoder().occupancy(&latents, &points, part).unwrap();
            assert_eq!(a, b);
        }
        assert_eq!(loaded.save_to_bytes().unwrap(), bytes);

        let path =
            std::env::temp_dir().join(format!("shapemend-file-test-{}.smm", std::process::id()));
        file.save(&path).unwrap();
        let from_disk = ModelFile::load(&path, &device()).unwrap();
        std::fs::remove_file(&path).unwrap();
        assert_eq!(
            from_disk.decoder().named_tensors(),
            file.decoder().named_tensors()
        );
    }

    #[test]
    fn every_truncation_is_an_error() {
        let bytes = model_file(&small_config()).save_to_bytes().unwrap();
        for length in 0..bytes.len() {
            assert!(
                ModelFile::load_from_bytes(&bytes[..length], &device()).is_err(),
                "truncation to {length} bytes was accepted"
            );
        }
    }

    #[test]
    fn byte_flips_are_errors() {
        let bytes = model_file(&small_config()).save_to_bytes().unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for _ in 0..300 {
            let mut corrupt = bytes.clone();
            let index = rng.random_range(0..corrupt.len());
            corrupt[index] ^= 1 << rng.random_range(0..8u32);
            assert!(
                ModelFile::load_from_bytes(&corrupt, &device()).is_err(),
                "flip at {index}"
            );
        }
        // Arbitrary bytes behind a valid frame (right magic, version and checksum) must still be
        // rejected without panicking or allocating from the garbage lengths.
        for trial in 0..200 {
            let mut garbage: Vec<u8> = (0..rng.random_range(16..400))
                .map(|_| rng.random())
                .collect();
            garbage[..8].copy_from_slice(&MAGIC);
            garbage[8..12].copy_from_slice(&FORMAT_VERSION.to_le_bytes());
            if trial % 2 == 0 {
                garbage[12..16].copy_from_slice(&2u32.to_le_bytes());
            }
            reseal(&mut garbage);
            assert!(ModelFile::load_from_bytes(&garbage, &device()).is_err());
        }
    }

    #[test]
    fn errors_are_classified() {
        let bytes = model_file(&small_config()).save_to_bytes().unwrap();
        let mut bad_magic = bytes.clone();
        bad_magic[0] = b'X';
        assert!(matches!(
            ModelFile::load_from_bytes(&bad_magic, &device()),
            Err(ModelFileError::Format(_))
        ));
        let mut other_version = bytes.clone();
        other_version[8..12].copy_from_slice(&(FORMAT_VERSION + 1).to_le_bytes());
        assert!(matches!(
            ModelFile::load_from_bytes(&other_version, &device()),
            Err(ModelFileError::Incompatible(_))
        ));
        let mut flipped = bytes.clone();
        let middle = bytes.len() / 2;
        flipped[middle] ^= 0x10;
        assert!(matches!(
            ModelFile::load_from_bytes(&flipped, &device()),
            Err(ModelFileError::Format(_))
        ));
    }

    /// A file whose declared architecture disagrees with its weights (or with this build's
    /// format) is incompatible, even when its checksum is right.
    #[test]
    fn architecture_and_header_version_mismatches_are_incompatible() {
        let file = model_file(&small_config());
        let rewrite = |edit: &dyn Fn(&mut ModelHeader)| {
            let mut header = file.header().clone();
            edit(&mut header);
            let out = framed(file.header().format_version, &header, &file);
            ModelFile::load_from_bytes(&out, &device())
        };
        assert!(rewrite(&|_| {}).is_ok());
        let wider = |h: &mut ModelHeader| {
            h.architecture.complete.width = 9;
            h.parameter_count = h.architecture.parameter_count();
        };
        assert!(matches!(
            rewrite(&wider),
            Err(ModelFileError::Incompatible(_))
        ));
        let no_break = |h: &mut ModelHeader| {
            h.architecture.break_ = None;
            h.parameter_count = h.architecture.parameter_count();
        };
        assert!(matches!(
            rewrite(&no_break),
            Err(ModelFileError::Incompatible(_))
        ));
        let version = |h: &mut ModelHeader| h.format_version = 7;
        assert!(matches!(
            rewrite(&version),
            Err(ModelFileError::Incompatible(_))
        ));
        // A frame this code does not know would restore in the wrong frame: refused. The
        // shipped files' name and the one without the axis both read as side 1.
        for name in [
            "fractured-bbox-longest-side-2-y-up",
            "complete-bbox",
            "x-y-up",
        ] {
            let other = |h: &mut ModelHeader| h.normalisation = name.into();
            assert!(
                matches!(rewrite(&other), Err(ModelFileError::Incompatible(_))),
                "{name}"
            );
        }
        for (name, side) in [
            ("fractured-bbox-longest-side-1-y-up", 1.0),
            ("fractured-bbox-longest-side-1", 1.0),
            ("fractured-bbox-longest-side-0.4-y-up", 0.4),
        ] {
            let named = |h: &mut ModelHeader| h.normalisation = name.into();
            assert_eq!(rewrite(&named).unwrap().frame_side(), side, "{name}");
        }
        // An unusable recommendation is damage, not another architecture (JSON has no NaN).
        for depth in [-0.05, 0.0] {
            let bad = |h: &mut ModelHeader| h.restore_defaults.join_skin_depth = Some(depth);
            assert!(
                matches!(rewrite(&bad), Err(ModelFileError::Format(_))),
                "{depth}"
            );
        }
    }

    /// A file is written in the oldest version that describes it: version 1 without a Fourier
    /// encoding (what builds before the encoding read), 2 with one; a version-1 file that claims
    /// an encoding is refused, as is a version this build does not know.
    #[test]
    fn the_format_version_is_the_oldest_that_describes_the_model() {
        let plain = model_file(&small_config()).save_to_bytes().unwrap();
        assert_eq!(plain[8..12], 1u32.to_le_bytes());
        let encoded_config = small_config().with_fourier_octaves(3);
        let encoded = model_file(&encoded_config);
        assert_eq!(encoded.header().format_version, 2);
        let bytes = encoded.save_to_bytes().unwrap();
        assert_eq!(bytes[8..12], 2u32.to_le_bytes());
        let read = ModelFile::load_from_bytes(&bytes, &device()).unwrap();
        assert_eq!(read.header().architecture, encoded_config);
        let mut header = encoded.header().clone();
        header.format_version = 1;
        let old = framed(1, &header, &encoded);
        assert!(matches!(
            ModelFile::load_from_bytes(&old, &device()),
            Err(ModelFileError::Incompatible(m)) if m.contains("Fourier")
        ));
        let mut newer = bytes.clone();
        newer[8..12].copy_from_slice(&3u32.to_le_bytes());
        reseal(&mut newer);
        assert!(matches!(
            ModelFile::load_from_bytes(&newer, &device()),
            Err(ModelFileError::Incompatible(m)) if m.contains("versions 1 to 2")
        ));
    }

    /// Files recommend restore settings only when told to; those that do keep them through a
    /// save, and files written before the field existed read as recommending nothing.
    #[test]
    fn restore_recommendations_round_trip_and_default_to_none() {
        let plain = model_file(&small_config());
        assert!(plain.header().restore_defaults.is_empty());
        let plain_bytes = plain.save_to_bytes().unwrap();
        let header_json = |bytes: &[u8]| {
            let length = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
            String::from_utf8(bytes[16..16 + length].to_vec()).unwrap()
        };
        assert!(!header_json(&plain_bytes).contains("restore_defaults"));
        let recommends = RestoreDefaults {
            join_skin_depth: Some(0.05),
            infer_starts: Some(4),
        };
        let table = plain.with_restore_defaults(recommends).unwrap();
        let bytes = table.save_to_bytes().unwrap();
        assert!(header_json(&bytes).contains("\"join_skin_depth\":0.05"));
        assert!(header_json(&bytes).contains("\"infer_starts\":4"));
        let loaded = ModelFile::load_from_bytes(&bytes, &device()).unwrap();
        assert_eq!(loaded.header().restore_defaults, recommends);
        assert_eq!(
            ModelFile::load_from_bytes(&plain_bytes, &device())
                .unwrap()
                .header()
                .restore_defaults,
            RestoreDefaults::default()
        );
        for bad in [
            RestoreDefaults {
                join_skin_depth: Some(f32::INFINITY),
                ..RestoreDefaults::default()
            },
            RestoreDefaults {
                infer_starts: Some(0),
                ..RestoreDefaults::default()
            },
        ] {
            let refused = model_file(&small_config()).with_restore_defaults(bad);
            assert!(matches!(refused, Err(ModelFileError::Format(_))));
        }
    }

    #[test]
    fn loaded_models_are_shareable_across_threads() {
        fn assert_send_sync<T: Send + Sync>() {}
        assert_send_sync::<ModelFile>();
        let bytes = model_file(&small_config()).save_to_bytes().unwrap();
        let shared = std::sync::Arc::new(ModelFile::load_from_bytes(&bytes, &device()).unwrap());
        let latents = Latents {
            complete: vec![0.1; 3],
            break_: vec![0.2; 2],
        };
        let points = vec![Vec3::new(0.1, 0.2, 0.3); 10];
        let expected = shared
            .decoder()
            .occupancy(&latents, &points, Part::Fractured)
            .unwrap();
        std::thread::scope(|scope| {
            for _ in 0..2 {
                let shared = shared.clone();
                let (latents, points, expected) = (&latents, &points, &expected);
                scope.spawn(move || {
                    let got = shared
                        .decoder()
                        .occupancy(latents, points, Part::Fractured)
                        .unwrap();
                    assert_eq!(&got, expected);
                });
            }
        });
    }
}
