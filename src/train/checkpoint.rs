//! Resumable training state on disk ([`Checkpoint`]): written every few epochs, replaced
//! atomically, read back by [`super::resume`]. A resumed run continues exactly as the
//! uninterrupted one would: the file holds the networks, the codes, both optimizers' states,
//! the epoch and the best validated networks.

use std::path::Path;

use burn::tensor::Device;
use serde::{Deserialize, Serialize};

use super::{Best, TrainConfig, TrainError, TrainState, training_engine};
use crate::model::decoder::{LatentCodes, Latents, NamedTensor, ShapeDecoder, ShapeDecoderConfig};
use crate::model::engine::{OptimizerKind, OptimizerStates};
use crate::model::file::{
    LossSummary, ModelFileError, Reader, checked_body, read_tensor_table, write_tensor_table,
};

/// Magic of checkpoint files.
const CHECKPOINT_MAGIC: [u8; 8] = *b"SHAPECKP";

/// Checkpoint format version.
const CHECKPOINT_VERSION: u32 = 1;

/// Largest accepted checkpoint JSON header.
const MAX_CHECKPOINT_HEADER: u32 = 1 << 24;

#[derive(Debug, Clone, Serialize, Deserialize)]
pub(super) struct CheckpointHeader {
    pub(super) model: ShapeDecoderConfig,
    epochs_done: usize,
    shapes: usize,
    seed: u64,
    decoder_ids: Vec<u64>,
    code_ids: [u64; 2],
    best_score: Option<f64>,
    best_epoch: usize,
    last_losses: LossSummary,
    /// Absent in checkpoints written before the fused kernel trained: those hold burn's.
    #[serde(default)]
    optimizer: OptimizerKind,
    /// Wall-clock seconds of training up to this checkpoint, over every resumed run (absent,
    /// so 0, in checkpoints written before stop 21).
    #[serde(default)]
    pub(super) seconds: f64,
}

/// A resumable training state on disk: the networks, the codes, both Adam states (burn's
/// burnpack records, keyed by the parameter ids the header lists), the epoch and the best
/// validated networks. Same framing as the model file (magic `SHAPECKP`, version, JSON header,
/// tensor tables, then the two optimizer records length-prefixed, CRC-32).
pub struct Checkpoint {
    pub(super) header: CheckpointHeader,
    decoder: Vec<NamedTensor>,
    codes: Vec<Latents>,
    best: Option<Vec<NamedTensor>>,
    network_optimizer: Vec<u8>,
    code_optimizer: Vec<u8>,
}

impl Checkpoint {
    /// The checkpoint of `state` after `seconds` of training in all.
    pub(super) fn from_state(
        state: &TrainState,
        config: &TrainConfig,
        seconds: f64,
    ) -> Result<Self, TrainError> {
        let (decoder, decoder_ids, code_ids) = state.engine.parameters();
        let optimizers = state.engine.optimizer_states()?;
        let codes = state.engine.latents();
        Ok(Self {
            header: CheckpointHeader {
                model: state.engine.config(),
                epochs_done: state.epochs_done,
                shapes: codes.len(),
                seed: config.seed,
                decoder_ids,
                code_ids,
                best_score: state.best.as_ref().map(|b| b.score),
                best_epoch: state.best.as_ref().map_or(0, |b| b.epoch),
                last_losses: state.last_losses,
                optimizer: optimizers.kind,
                seconds,
            },
            decoder,
            codes,
            best: state.best.as_ref().map(|b| b.decoder.named_tensors()),
            network_optimizer: optimizers.network,
            code_optimizer: optimizers.code,
        })
    }

    /// Epochs the saved run had completed.
    pub fn epochs_done(&self) -> usize {
        self.header.epochs_done
    }

    /// The saved run's model configuration.
    pub fn model(&self) -> &ShapeDecoderConfig {
        &self.header.model
    }

    pub(super) fn to_bytes(&self) -> Result<Vec<u8>, TrainError> {
        let format = |e: String| TrainError::Checkpoint(ModelFileError::Format(e));
        let header = serde_json::to_vec(&self.header).map_err(|e| format(e.to_string()))?;
        let mut out = Vec::new();
        out.extend_from_slice(&CHECKPOINT_MAGIC);
        out.extend_from_slice(&CHECKPOINT_VERSION.to_le_bytes());
        push_length(&mut out, header.len())?;
        out.extend_from_slice(&header);
        write_tensor_table(&self.decoder, &mut out)?;
        write_tensor_table(&codes_to_tensors(&self.codes), &mut out)?;
        out.push(u8::from(self.best.is_some()));
        if let Some(best) = &self.best {
            write_tensor_table(best, &mut out)?;
        }
        for record in [&self.network_optimizer, &self.code_optimizer] {
            push_length(&mut out, record.len())?;
            out.extend_from_slice(record);
        }
        let checksum = crc32fast::hash(&out);
        out.extend_from_slice(&checksum.to_le_bytes());
        Ok(out)
    }

    /// Writes atomically (a temporary file renamed over `path`).
    pub fn write(&self, path: &Path) -> Result<(), TrainError> {
        let bytes = self.to_bytes()?;
        let temporary = path.with_extension("tmp");
        std::fs::write(&temporary, bytes).map_err(ModelFileError::Io)?;
        std::fs::rename(&temporary, path).map_err(ModelFileError::Io)?;
        Ok(())
    }

    /// Reads and checks a checkpoint file.
    pub fn read(path: &Path) -> Result<Self, TrainError> {
        let bytes = std::fs::read(path).map_err(ModelFileError::Io)?;
        Self::from_bytes(&bytes)
    }

    pub(super) fn from_bytes(bytes: &[u8]) -> Result<Self, TrainError> {
        let format = |e: String| TrainError::Checkpoint(ModelFileError::Format(e));
        let (_, body) = checked_body(
            bytes,
            &CHECKPOINT_MAGIC,
            CHECKPOINT_VERSION..=CHECKPOINT_VERSION,
        )?;
        let mut reader = Reader::new(body);
        let header_length = reader.u32("checkpoint header length")?;
        if header_length > MAX_CHECKPOINT_HEADER {
            return Err(format("implausible checkpoint header length".into()));
        }
        let header: CheckpointHeader =
            serde_json::from_slice(reader.take(header_length as usize, "checkpoint header")?)
                .map_err(|e| format(e.to_string()))?;
        header
            .model
            .validate()
            .map_err(|e| format(format!("checkpoint architecture: {e}")))?;
        let decoder = read_tensor_table(&mut reader)?;
        let codes = tensors_to_codes(&read_tensor_table(&mut reader)?, &header)?;
        let best = match reader.u8("best flag")? {
            0 => None,
            1 => Some(read_tensor_table(&mut reader)?),
            _ => return Err(format("bad best flag".into())),
        };
        let mut record = || -> Result<Vec<u8>, TrainError> {
            let length = reader.u32("optimizer record length")? as usize;
            Ok(reader.take(length, "optimizer record")?.to_vec())
        };
        let network_optimizer = record()?;
        let code_optimizer = record()?;
        if reader.remaining() != 0 {
            return Err(format("trailing bytes in checkpoint".into()));
        }
        Ok(Self {
            header,
            decoder,
            codes,
            best,
            network_optimizer,
            code_optimizer,
        })
    }

    pub(super) fn into_state(
        self,
        shape_count: usize,
        config: &TrainConfig,
        device: &Device,
    ) -> Result<TrainState, TrainError> {
        let header = &self.header;
        if header.shapes != shape_count {
            return Err(TrainError::InvalidData(format!(
                "the checkpoint has codes for {} shapes, {shape_count} given",
                header.shapes
            )));
        }
        if header.seed != config.seed {
            return Err(TrainError::InvalidConfig(format!(
                "the checkpoint was trained with seed {}, the config says {}",
                header.seed, config.seed
            )));
        }
        let train_device = device.clone().autodiff();
        let decoder = ShapeDecoder::from_named_tensors(
            &header.model,
            &self.decoder,
            Some(&header.decoder_ids),
            &train_device,
        )?;
        let codes = LatentCodes::from_rows(&self.codes, Some(header.code_ids), &train_device);
        let best = match &self.best {
            Some(tensors) => Some(Best {
                score: header.best_score.unwrap_or(f64::INFINITY),
                epoch: header.best_epoch,
                decoder: ShapeDecoder::from_named_tensors(
                    &header.model,
                    tensors,
                    None,
                    &device.clone().without_autodiff(),
                )?,
            }),
            None => None,
        };
        Ok(TrainState {
            engine: training_engine(
                decoder,
                codes,
                config.kernel,
                Some(OptimizerStates {
                    kind: header.optimizer,
                    network: self.network_optimizer,
                    code: self.code_optimizer,
                }),
            )?,
            epochs_done: header.epochs_done,
            best,
            last_losses: header.last_losses,
            seconds_before: header.seconds,
        })
    }
}

fn push_length(out: &mut Vec<u8>, length: usize) -> Result<(), TrainError> {
    let length = u32::try_from(length).map_err(|_| {
        TrainError::Checkpoint(ModelFileError::Format(
            "checkpoint section too large".into(),
        ))
    })?;
    out.extend_from_slice(&length.to_le_bytes());
    Ok(())
}

fn codes_to_tensors(codes: &[Latents]) -> Vec<NamedTensor> {
    let rows = codes.len();
    let table = |name: &str, pick: &dyn Fn(&Latents) -> &Vec<f32>| {
        let dim = codes.first().map_or(0, |c| pick(c).len());
        NamedTensor {
            name: name.to_string(),
            shape: vec![rows, dim],
            values: codes.iter().flat_map(|c| pick(c).iter().copied()).collect(),
        }
    };
    vec![
        table("codes.complete", &|c| &c.complete),
        table("codes.break", &|c| &c.break_),
    ]
}

fn tensors_to_codes(
    tensors: &[NamedTensor],
    header: &CheckpointHeader,
) -> Result<Vec<Latents>, TrainError> {
    let bad = || {
        TrainError::Checkpoint(ModelFileError::Incompatible(
            "the code tables do not match the model".into(),
        ))
    };
    let [complete, break_] = tensors else {
        return Err(bad());
    };
    let rows = header.shapes;
    let dims = [
        header.model.complete.latent_dim,
        header.model.break_latent_dim(),
    ];
    for (table, dim) in [complete, break_].into_iter().zip(dims) {
        if table.shape != [rows, dim] || Some(table.values.len()) != rows.checked_mul(dim) {
            return Err(bad());
        }
    }
    Ok((0..rows)
        .map(|row| Latents {
            complete: complete.values[row * dims[0]..(row + 1) * dims[0]].to_vec(),
            break_: break_.values[row * dims[1]..(row + 1) * dims[1]].to_vec(),
        })
        .collect())
}
