//! One engine for every optimisation of the networks and their codes: training (METHOD §3),
//! the latent fit (§4) and test-time training (§5) all step an [`Engine`], and the decoder
//! bench times the same step.
//!
//! An engine owns the two networks, a table of code rows (z_C and z_B per shape) and the Adam
//! states of both, on one of two kernels chosen once by [`Kernel`]:
//!
//! - **burn**: the networks and codes on burn's autodiff device; the reference the tests
//!   compare the fused kernel against, and the path for a GPU device or a DeepSDF-style model;
//! - **fused**: [`FusedDecoderPair`] on host buffers with host Adam states (the update of
//!   burn's, step for step), the CPU default.
//!
//! A step takes the rows of a batch, their points and an [`Objective`] (host label slices, the
//! same for both kernels), computes the loss and the gradients of its [`GradientScope`] and
//! updates the codes (and, in scope [`GradientScope::All`], the networks). A non-finite loss
//! changes nothing; the report tells the caller.

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::{Bytes, Device, Tensor, TensorData};
use glam::Vec3;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::model::decoder::{LatentCodes, Latents, Logits, Part, ShapeDecoder, ShapeDecoderConfig};
use crate::model::fused::{
    ADAM_EPSILON, Adam, Batch, FusedDecoderPair, FusedError, FusedWorkspace, GradientScope, Kernel,
    LossReport, Objective,
};
use crate::model::loss::{SegmentLabels, fit_loss, scalar, training_loss, ttt_loss};

/// Learning rates of one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rates {
    /// Adam rate of the networks (unused in scope [`GradientScope::LatentsOnly`]).
    pub network: f64,
    /// Adam rate of the codes.
    pub code: f64,
}

/// Which kernel's optimizer states a checkpoint holds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OptimizerKind {
    /// burn's burnpack records keyed by the parameter ids.
    #[default]
    Burn,
    /// [`Adam::to_bytes`] of the networks and of both code tables.
    Fused,
}

/// The serialised Adam states of an engine: the networks' and the codes'.
#[derive(Debug, Clone, PartialEq)]
pub struct OptimizerStates {
    /// The kernel that wrote them (and the only one that can read them).
    pub kind: OptimizerKind,
    /// The networks' state.
    pub network: Vec<u8>,
    /// The code table's state.
    pub code: Vec<u8>,
}

/// Why an engine cannot be built or stepped.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum EngineError {
    /// The fused kernel (or the model it was asked for) refused.
    #[error(transparent)]
    Fused(#[from] FusedError),
    /// Saved optimizer states do not fit the engine.
    #[error("optimizer states: {0}")]
    OptimizerStates(String),
    /// The kernel stepping the engine cannot do what was asked.
    #[error("{0}")]
    Unsupported(String),
}

/// Networks, codes and optimizer states on the kernel that steps them.
pub struct Engine {
    kernel: KernelState,
    scope: GradientScope,
    code_norm_limit: Option<f32>,
}

impl std::fmt::Debug for Engine {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Engine")
            .field("fused", &self.is_fused())
            .field("scope", &self.scope)
            .field("config", &self.config())
            .finish_non_exhaustive()
    }
}

enum KernelState {
    Burn(Box<BurnState>),
    Fused(Box<FusedState>),
}

struct BurnState {
    /// Trainable copies on the autodiff device in scope `All`, frozen plain ones otherwise.
    networks: ShapeDecoder,
    codes: LatentCodes,
    network_optimizer: ModuleOptimizer,
    code_optimizer: ModuleOptimizer,
}

struct FusedState {
    pair: FusedDecoderPair,
    workspace: FusedWorkspace,
    rows: usize,
    /// Both code tables, z_C rows (`rows × zc`) then z_B rows, as one Adam group.
    codes: Vec<f32>,
    code_gradient: Vec<f32>,
    network_optimizer: Adam,
    code_optimizer: Adam,
    /// The burn parameter ids of the networks and tables, kept for checkpoints.
    decoder_ids: Vec<u64>,
    code_ids: [u64; 2],
    plain: Device,
}

/// What one step of either kernel is asked to do.
#[derive(Clone, Copy)]
struct StepRequest<'a> {
    rows: &'a [usize],
    xyz: &'a [f32],
    objective: &'a Objective<'a>,
    rates: Rates,
    scope: GradientScope,
    code_norm_limit: Option<f32>,
}

/// A copy of an engine's networks and codes (no optimizer states), to return to later.
pub struct EngineSnapshot(SnapshotState);

enum SnapshotState {
    Burn(Box<(ShapeDecoder, LatentCodes)>),
    Fused(Box<(FusedDecoderPair, Vec<f32>)>),
}

fn adam() -> ModuleOptimizer {
    AdamConfig::new().with_epsilon(ADAM_EPSILON).init()
}

impl Engine {
    /// An engine on private copies of `model`'s networks (the caller's model is never changed)
    /// with the code rows `codes`, fresh optimizers, optimising `scope`.
    pub fn new(
        model: &ShapeDecoder,
        codes: &[Latents],
        kernel: Kernel,
        scope: GradientScope,
    ) -> Result<Self, EngineError> {
        if kernel.runs_fused(model)? {
            // Straight from the host values: autodiff copies would be made only to be read,
            // and each would leave graph bookkeeping behind in burn's autodiff backend.
            let pair = FusedDecoderPair::from_decoder(model)?;
            for latents in codes {
                latents.check(pair.config()).map_err(FusedError::from)?;
            }
            let table: Vec<f32> = codes
                .iter()
                .flat_map(|l| l.complete.iter().copied())
                .chain(codes.iter().flat_map(|l| l.break_.iter().copied()))
                .collect();
            return Ok(Self {
                kernel: KernelState::Fused(Box::new(FusedState {
                    workspace: FusedWorkspace::new(0),
                    rows: codes.len(),
                    code_gradient: vec![0.0; table.len()],
                    codes: table,
                    network_optimizer: Adam::new(ADAM_EPSILON),
                    code_optimizer: Adam::new(ADAM_EPSILON),
                    decoder_ids: model.param_ids(),
                    code_ids: [0, 0],
                    plain: model.device().without_autodiff(),
                    pair,
                })),
                scope,
                code_norm_limit: None,
            });
        }
        let plain = model.valid();
        let train_device = plain.device().autodiff();
        let table = LatentCodes::from_rows(codes, None, &train_device);
        let networks = match scope {
            GradientScope::All => plain.train(),
            GradientScope::LatentsOnly => plain,
        };
        Self::from_parts(networks, table, kernel, scope, None)
    }

    /// An engine on `networks` (autodiff device for scope `All`) and the code table `codes`
    /// (autodiff device); `optimizers` restores saved Adam states, `None` starts fresh ones.
    pub fn from_parts(
        networks: ShapeDecoder,
        codes: LatentCodes,
        kernel: Kernel,
        scope: GradientScope,
        optimizers: Option<OptimizerStates>,
    ) -> Result<Self, EngineError> {
        let fused = kernel.runs_fused(&networks)?;
        let state_error = |m: String| EngineError::OptimizerStates(m);
        let kernel = if fused {
            let pair = FusedDecoderPair::from_decoder(&networks)?;
            let rows = codes.rows();
            let latents = codes.to_latents();
            let table: Vec<f32> = latents
                .iter()
                .flat_map(|l| l.complete.iter().copied())
                .chain(latents.iter().flat_map(|l| l.break_.iter().copied()))
                .collect();
            let (network_optimizer, code_optimizer) = match optimizers {
                None => (Adam::new(ADAM_EPSILON), Adam::new(ADAM_EPSILON)),
                Some(OptimizerStates {
                    kind: OptimizerKind::Fused,
                    network,
                    code,
                }) => (
                    Adam::from_bytes(&network, pair.parameter_count()).map_err(state_error)?,
                    Adam::from_bytes(&code, table.len()).map_err(state_error)?,
                ),
                Some(_) => {
                    return Err(state_error(
                        "they are burn optimizer states: resume with the burn kernel \
                         (--kernel burn)"
                            .into(),
                    ));
                }
            };
            KernelState::Fused(Box::new(FusedState {
                workspace: FusedWorkspace::new(0),
                rows,
                code_gradient: vec![0.0; table.len()],
                codes: table,
                network_optimizer,
                code_optimizer,
                decoder_ids: networks.param_ids(),
                code_ids: codes.param_ids(),
                plain: networks.device().without_autodiff(),
                pair,
            }))
        } else {
            let (network_optimizer, code_optimizer) = match optimizers {
                None => (adam(), adam()),
                Some(OptimizerStates {
                    kind: OptimizerKind::Burn,
                    network,
                    code,
                }) => {
                    let load = |bytes: Vec<u8>| {
                        adam()
                            .from_bytes(Bytes::from_bytes_vec(bytes))
                            .map_err(|e| state_error(format!("{e:?}")))
                    };
                    (load(network)?, load(code)?)
                }
                Some(_) => {
                    return Err(state_error(
                        "they are fused-kernel optimizer states: resume on the CPU with the \
                         fused kernel (--kernel auto)"
                            .into(),
                    ));
                }
            };
            KernelState::Burn(Box::new(BurnState {
                networks,
                codes,
                network_optimizer,
                code_optimizer,
            }))
        };
        Ok(Self {
            kernel,
            scope,
            code_norm_limit: None,
        })
    }

    /// Holds every code row to Euclidean norm ≤ `max_norm` after each step (training's
    /// embedding max-norm).
    pub fn with_code_norm_limit(mut self, max_norm: f32) -> Self {
        self.code_norm_limit = Some(max_norm);
        self
    }

    /// Whether the fused kernel steps this engine.
    pub fn is_fused(&self) -> bool {
        matches!(self.kernel, KernelState::Fused(_))
    }

    /// The architecture.
    pub fn config(&self) -> ShapeDecoderConfig {
        match &self.kernel {
            KernelState::Burn(state) => state.networks.config(),
            KernelState::Fused(state) => state.pair.config().clone(),
        }
    }

    /// Opens the networks' Fourier encodings to `progress` ∈ [0, 1] of their octaves for the
    /// steps that follow (training coarse to fine; the fused kernel only). Networks read back
    /// from the engine ([`Engine::decoder`]) always read their whole encoding.
    pub fn set_fourier_progress(&mut self, progress: f32) -> Result<(), EngineError> {
        match &mut self.kernel {
            KernelState::Fused(state) => {
                state.pair.set_fourier_progress(progress);
                Ok(())
            }
            KernelState::Burn(state) => {
                if state.networks.config().is_fourier_encoded() && progress < 1.0 {
                    Err(EngineError::Unsupported(
                        "opening a Fourier encoding coarse to fine needs the fused CPU kernel"
                            .into(),
                    ))
                } else {
                    Ok(())
                }
            }
        }
    }

    /// One optimisation step of `objective` on the code rows `rows` (one per shape of the batch)
    /// at their points `xyz` (`[rows, points, 3]` row-major); dropout masks from `dropout`
    /// where the networks train. Returns the loss terms; a non-finite total changes nothing.
    pub fn step(
        &mut self,
        rows: &[usize],
        xyz: &[f32],
        objective: &Objective<'_>,
        rates: Rates,
        dropout: Option<&mut ChaCha8Rng>,
    ) -> Result<LossReport, EngineError> {
        let request = StepRequest {
            rows,
            xyz,
            objective,
            rates,
            scope: self.scope,
            code_norm_limit: self.code_norm_limit,
        };
        match &mut self.kernel {
            KernelState::Burn(state) => state.step(&request, dropout),
            KernelState::Fused(state) => state.step(&request, dropout),
        }
    }

    /// Occupancy of `part` at model-frame `points` for code row `row` (dropout off).
    pub fn occupancy(
        &mut self,
        row: usize,
        points: &[Vec3],
        part: Part,
    ) -> Result<Vec<f32>, EngineError> {
        let latents = self.latents_of(row);
        match &mut self.kernel {
            KernelState::Burn(state) => Ok(state
                .networks
                .valid()
                .occupancy(&latents, points, part)
                .map_err(FusedError::from)?),
            KernelState::Fused(state) => {
                Ok(state
                    .pair
                    .occupancy(&mut state.workspace, &latents, points, part)?)
            }
        }
    }

    /// o_C and o_B at model-frame `points` for code row `row`, dropout off (one forward pass
    /// of both networks on the fused kernel).
    pub fn complete_and_break(
        &mut self,
        row: usize,
        points: &[Vec3],
    ) -> Result<(Vec<f32>, Vec<f32>), EngineError> {
        let latents = self.latents_of(row);
        match &mut self.kernel {
            KernelState::Burn(state) => {
                let networks = state.networks.valid();
                let complete = networks
                    .occupancy(&latents, points, Part::Complete)
                    .map_err(FusedError::from)?;
                let break_ = networks
                    .occupancy(&latents, points, Part::Break)
                    .map_err(FusedError::from)?;
                Ok((complete, break_))
            }
            KernelState::Fused(state) => {
                Ok(state
                    .pair
                    .complete_and_break(&mut state.workspace, &latents, points)?)
            }
        }
    }

    /// This engine as an evaluator of what it trained: the optimizer states and the working
    /// buffers are dropped and the networks stop training, so a job that keeps it from its last
    /// optimisation to its extractions holds its weights and codes only.
    pub fn into_evaluator(mut self) -> Self {
        self.scope = GradientScope::LatentsOnly;
        match &mut self.kernel {
            KernelState::Burn(state) => {
                state.networks = state.networks.valid();
                state.network_optimizer = adam();
                state.code_optimizer = adam();
            }
            KernelState::Fused(state) => {
                state.network_optimizer = Adam::new(ADAM_EPSILON);
                state.code_optimizer = Adam::new(ADAM_EPSILON);
            }
        }
        self.release_buffers();
        self
    }

    /// Frees the working buffers that steps and evaluations grew to their largest batch (they
    /// grow back on demand): an extraction's grid would otherwise stay allocated in a kept job.
    pub fn release_buffers(&mut self) {
        if let KernelState::Fused(state) = &mut self.kernel {
            state.workspace = FusedWorkspace::new(state.workspace.threads());
        }
    }

    /// The networks on the plain device, dropout off: what restores and model files use.
    pub fn decoder(&self) -> Result<ShapeDecoder, EngineError> {
        match &self.kernel {
            KernelState::Burn(state) => Ok(state.networks.valid()),
            KernelState::Fused(state) => Ok(state.pair.to_decoder(&state.plain, None)?),
        }
    }

    /// Every code row.
    pub fn latents(&self) -> Vec<Latents> {
        match &self.kernel {
            KernelState::Burn(state) => state.codes.to_latents(),
            KernelState::Fused(state) => (0..state.rows).map(|row| state.row(row)).collect(),
        }
    }

    /// Code row `row`.
    pub fn latents_of(&self, row: usize) -> Latents {
        match &self.kernel {
            KernelState::Burn(state) => state.codes.to_latents().swap_remove(row),
            KernelState::Fused(state) => state.row(row),
        }
    }

    /// A copy of the networks and codes as they are now.
    pub fn snapshot(&self) -> EngineSnapshot {
        EngineSnapshot(match &self.kernel {
            KernelState::Burn(state) => {
                SnapshotState::Burn(Box::new((state.networks.clone(), state.codes.clone())))
            }
            KernelState::Fused(state) => {
                SnapshotState::Fused(Box::new((state.pair.clone(), state.codes.clone())))
            }
        })
    }

    /// Puts back the networks and codes of `snapshot` (taken from this engine).
    pub fn restore(&mut self, snapshot: EngineSnapshot) {
        match (&mut self.kernel, snapshot.0) {
            (KernelState::Burn(state), SnapshotState::Burn(saved)) => {
                (state.networks, state.codes) = *saved;
            }
            (KernelState::Fused(state), SnapshotState::Fused(saved)) => {
                (state.pair, state.codes) = *saved;
            }
            _ => unreachable!("a snapshot goes back to the engine it came from"),
        }
    }

    /// The networks' named tensors, their burn parameter ids and the code tables' ids, as a
    /// checkpoint stores them.
    pub fn parameters(&self) -> (Vec<crate::model::decoder::NamedTensor>, Vec<u64>, [u64; 2]) {
        match &self.kernel {
            KernelState::Burn(state) => (
                state.networks.named_tensors(),
                state.networks.param_ids(),
                state.codes.param_ids(),
            ),
            KernelState::Fused(state) => (
                state.pair.named_tensors(),
                state.decoder_ids.clone(),
                state.code_ids,
            ),
        }
    }

    /// Both optimizers' states, serialised.
    pub fn optimizer_states(&self) -> Result<OptimizerStates, EngineError> {
        match &self.kernel {
            KernelState::Burn(state) => {
                let record = |optimizer: &ModuleOptimizer| {
                    optimizer
                        .into_bytes()
                        .map(|bytes| bytes.to_vec())
                        .map_err(|e| EngineError::OptimizerStates(format!("{e:?}")))
                };
                Ok(OptimizerStates {
                    kind: OptimizerKind::Burn,
                    network: record(&state.network_optimizer)?,
                    code: record(&state.code_optimizer)?,
                })
            }
            KernelState::Fused(state) => Ok(OptimizerStates {
                kind: OptimizerKind::Fused,
                network: state.network_optimizer.to_bytes(),
                code: state.code_optimizer.to_bytes(),
            }),
        }
    }
}

impl BurnState {
    fn step(
        &mut self,
        request: &StepRequest<'_>,
        dropout: Option<&mut ChaCha8Rng>,
    ) -> Result<LossReport, EngineError> {
        let StepRequest {
            rows,
            xyz,
            objective,
            rates,
            scope,
            code_norm_limit,
        } = *request;
        let plain = self.networks.device().without_autodiff();
        let shapes = rows.len();
        let points = xyz.len() / 3 / shapes.max(1);
        let xyz =
            Tensor::<3>::from_data(TensorData::new(xyz.to_vec(), [shapes, points, 3]), &plain);
        let (zc, zb) = self.codes.select(rows);
        let logits: Logits = match dropout {
            Some(rng) if scope == GradientScope::All => {
                self.networks
                    .forward_train(zc.clone(), zb.clone(), xyz, rng)
            }
            _ => self.networks.forward(zc.clone(), zb.clone(), xyz),
        };
        let labels = |values: &[f32], width: usize| {
            Tensor::<2>::from_data(TensorData::new(values.to_vec(), [shapes, width]), &plain)
        };
        let (total, report) = match *objective {
            Objective::Train {
                segment,
                complete,
                fractured,
                restoration,
                break_,
                code_weight,
            } => {
                let with_break = self.networks.break_.is_some();
                let optional = |values: &[f32]| with_break.then(|| labels(values, segment));
                let targets = SegmentLabels {
                    segment,
                    complete: labels(complete, segment),
                    fractured: optional(fractured),
                    restoration: optional(restoration),
                    break_: optional(break_),
                };
                let loss = training_loss(&logits, &targets, zc, zb, code_weight);
                let report = LossReport {
                    total: scalar(&loss.total),
                    complete: scalar(&loss.complete),
                    break_: scalar(&loss.break_),
                    fractured: scalar(&loss.fractured),
                    restoration: scalar(&loss.restoration),
                    code: scalar(&loss.code),
                    ..LossReport::default()
                };
                (loss.total, report)
            }
            Objective::Fit { fractured, weights } => {
                let loss = fit_loss(&logits, labels(fractured, points), zc, zb, &weights);
                let report = LossReport {
                    total: scalar(&loss.total),
                    fractured: scalar(&loss.data),
                    non_empty: scalar(&loss.non_empty),
                    closeness: scalar(&loss.closeness),
                    code: scalar(&loss.code),
                    ..LossReport::default()
                };
                (loss.total, report)
            }
            Objective::Ttt {
                fractured,
                pseudo_restoration,
                alpha,
            } => {
                let loss = ttt_loss(
                    &logits,
                    labels(fractured, points),
                    labels(pseudo_restoration, points),
                    alpha,
                )
                .ok_or(FusedError::NoBreakNetwork)?;
                let report = LossReport {
                    total: scalar(&loss.total),
                    fractured: scalar(&loss.fractured),
                    restoration: scalar(&loss.restoration),
                    non_empty: scalar(&loss.non_empty),
                    ..LossReport::default()
                };
                (loss.total, report)
            }
        };
        if !report.total.is_finite() {
            return Ok(report);
        }
        let mut grads = total.backward();
        if scope == GradientScope::All {
            let network_grads = GradientsParams::from_module(&mut grads, &self.networks);
            // The optimizers take the modules by value: swap them out for the update.
            let networks = self.networks.clone();
            self.networks = self
                .network_optimizer
                .step(rates.network, networks, network_grads);
        }
        let code_grads = GradientsParams::from_module(&mut grads, &self.codes);
        let codes = self.codes.clone();
        self.codes = self.code_optimizer.step(rates.code, codes, code_grads);
        if let Some(limit) = code_norm_limit {
            self.codes = self.codes.clone().clamp_norms(limit);
        }
        Ok(report)
    }
}

impl FusedState {
    fn dims(&self) -> (usize, usize) {
        let config = self.pair.config();
        (config.complete.latent_dim, config.break_latent_dim())
    }

    fn row(&self, row: usize) -> Latents {
        let (zc, zb) = self.dims();
        let (complete, break_) = self.codes.split_at(self.rows * zc);
        Latents {
            complete: complete[row * zc..(row + 1) * zc].to_vec(),
            break_: break_[row * zb..(row + 1) * zb].to_vec(),
        }
    }

    fn step(
        &mut self,
        request: &StepRequest<'_>,
        dropout: Option<&mut ChaCha8Rng>,
    ) -> Result<LossReport, EngineError> {
        let StepRequest {
            rows,
            xyz,
            objective,
            rates,
            scope,
            code_norm_limit,
        } = *request;
        let (zc, zb) = self.dims();
        let break_offset = self.rows * zc;
        let mut complete_latents = Vec::with_capacity(rows.len() * zc);
        let mut break_latents = Vec::with_capacity(rows.len() * zb);
        for &row in rows {
            complete_latents.extend_from_slice(&self.codes[row * zc..(row + 1) * zc]);
            let start = break_offset + row * zb;
            break_latents.extend_from_slice(&self.codes[start..start + zb]);
        }
        let batch = Batch {
            shapes: rows.len(),
            points_per_shape: xyz.len() / 3 / rows.len().max(1),
            xyz,
            complete_latents: &complete_latents,
            break_latents: &break_latents,
        };
        let report = match scope {
            GradientScope::All => self.pair.train_step(
                &mut self.workspace,
                &batch,
                objective,
                dropout,
                &mut self.network_optimizer,
                rates.network,
            )?,
            GradientScope::LatentsOnly => self.pair.loss_and_gradients(
                &mut self.workspace,
                &batch,
                objective,
                GradientScope::LatentsOnly,
                dropout,
            )?,
        };
        if !report.total.is_finite() {
            return Ok(report);
        }
        // Rows outside the batch get a zero gradient, as burn's embedding backward gives them.
        let grads = self.workspace.gradients();
        self.code_gradient.fill(0.0);
        for (k, &row) in rows.iter().enumerate() {
            self.code_gradient[row * zc..(row + 1) * zc]
                .copy_from_slice(&grads.complete_latents[k * zc..(k + 1) * zc]);
            let start = break_offset + row * zb;
            self.code_gradient[start..start + zb]
                .copy_from_slice(&grads.break_latents[k * zb..(k + 1) * zb]);
        }
        self.code_optimizer
            .step(&mut self.codes, &self.code_gradient, rates.code);
        if let Some(limit) = code_norm_limit {
            let (complete_rows, break_rows) = self.codes.split_at_mut(break_offset);
            clamp_row_norms(complete_rows, zc, limit);
            clamp_row_norms(break_rows, zb, limit);
        }
        Ok(report)
    }
}

/// [`LatentCodes::clamp_norms`] on a host table of rows of `dim` values.
pub(crate) fn clamp_row_norms(table: &mut [f32], dim: usize, max_norm: f32) {
    if dim == 0 {
        return;
    }
    for row in table.chunks_exact_mut(dim) {
        let norm = row.iter().map(|v| v * v).sum::<f32>().sqrt();
        let scale = max_norm / norm.max(max_norm);
        row.iter_mut().for_each(|v| *v *= scale);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train::test_support::trained_tiny;
    use rand::{Rng, SeedableRng};

    fn probe_points() -> Vec<Vec3> {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        (0..64)
            .map(|_| Vec3::new(rng.random(), rng.random(), rng.random()) - 0.5)
            .collect()
    }

    /// 1 where `inside` holds for a point, 0 elsewhere: F labels for the probe points.
    fn labels_where(points: &[Vec3], inside: impl Fn(&Vec3) -> bool) -> Vec<f32> {
        points
            .iter()
            .map(|p| f32::from(u8::from(inside(p))))
            .collect()
    }

    /// Two TTT-style steps of `engine` on the probe points scaled by `scale`, with the given F
    /// labels.
    fn ttt_steps(engine: &mut Engine, fractured: &[f32], scale: f32) -> Vec<LossReport> {
        let xyz: Vec<f32> = probe_points()
            .iter()
            .flat_map(|p| (*p * scale).to_array())
            .collect();
        let pseudo: Vec<f32> = fractured.iter().map(|f| 1.0 - f).collect();
        let objective = Objective::Ttt {
            fractured,
            pseudo_restoration: &pseudo,
            alpha: 0.1,
        };
        let rates = Rates {
            network: 1e-3,
            code: 1e-3,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        (0..2)
            .map(|_| {
                engine
                    .step(&[0], &xyz, &objective, rates, Some(&mut rng))
                    .unwrap()
            })
            .collect()
    }

    #[test]
    fn an_evaluator_keeps_what_was_trained_and_drops_the_optimizer_states() {
        let (model, latents) = trained_tiny();
        let points = probe_points();
        let labels = labels_where(&points, |p| p.y < 0.1);
        for kernel in [Kernel::Burn, Kernel::Fused] {
            let mut engine = Engine::new(model, &latents[..1], kernel, GradientScope::All).unwrap();
            let fresh = engine.optimizer_states().unwrap();
            ttt_steps(&mut engine, &labels, 1.0);
            let trained = engine.occupancy(0, &points, Part::Complete).unwrap();
            let trained_breaks = engine.complete_and_break(0, &points).unwrap();
            let trained_codes = engine.latents_of(0);
            assert_ne!(engine.optimizer_states().unwrap(), fresh, "{kernel:?}");
            let mut evaluator = engine.into_evaluator();
            assert_eq!(evaluator.optimizer_states().unwrap(), fresh, "{kernel:?}");
            assert_eq!(evaluator.latents_of(0), trained_codes, "{kernel:?}");
            assert_eq!(
                evaluator.occupancy(0, &points, Part::Complete).unwrap(),
                trained
            );
            evaluator.release_buffers();
            assert_eq!(
                evaluator.complete_and_break(0, &points).unwrap(),
                trained_breaks
            );
            // What a job extracted before: an engine built anew from the trained networks.
            let rebuilt = &mut Engine::new(
                &evaluator.decoder().unwrap(),
                &[trained_codes],
                kernel,
                GradientScope::LatentsOnly,
            )
            .unwrap();
            assert_eq!(
                rebuilt.occupancy(0, &points, Part::Complete).unwrap(),
                trained
            );
        }
    }

    #[test]
    fn a_snapshot_puts_back_what_the_steps_changed_on_both_kernels() {
        let (model, latents) = trained_tiny();
        let points = probe_points();
        let labels = labels_where(&points, |p| p.x < 0.0);
        for kernel in [Kernel::Burn, Kernel::Fused] {
            let mut engine = Engine::new(model, &latents[..1], kernel, GradientScope::All).unwrap();
            assert_eq!(engine.is_fused(), kernel == Kernel::Fused);
            let before = engine.occupancy(0, &points, Part::Restoration).unwrap();
            let saved = engine.snapshot();
            let reports = ttt_steps(&mut engine, &labels, 1.0);
            assert!(reports.iter().all(|r| r.total.is_finite()), "{kernel:?}");
            let trained = engine.occupancy(0, &points, Part::Restoration).unwrap();
            assert_ne!(before, trained, "{kernel:?}: the steps changed nothing");
            assert_ne!(engine.latents_of(0), latents[0], "{kernel:?}");
            engine.restore(saved);
            assert_eq!(
                engine.occupancy(0, &points, Part::Restoration).unwrap(),
                before
            );
            assert_eq!(engine.latents_of(0), latents[0]);
            // The caller's model is never touched.
            let model_occupancy = model
                .occupancy(&latents[0], &points, Part::Restoration)
                .unwrap();
            let tolerance = if kernel == Kernel::Fused { 1e-5 } else { 0.0 };
            for (a, b) in before.iter().zip(&model_occupancy) {
                assert!((a - b).abs() <= tolerance, "{kernel:?}: {a} vs {b}");
            }
        }
    }

    #[test]
    fn a_non_finite_loss_changes_nothing_on_both_kernels() {
        let (model, latents) = trained_tiny();
        let points = probe_points();
        let labels = labels_where(&points, |p| p.x < 0.0);
        // Codes at the edge of f32 overflow the activations (∞ − ∞ in the second layer): the
        // loss is not finite, and a step must leave everything as it was.
        let huge = Latents {
            complete: vec![f32::MAX; latents[0].complete.len()],
            break_: vec![f32::MAX; latents[0].break_.len()],
        };
        for kernel in [Kernel::Burn, Kernel::Fused] {
            for scope in [GradientScope::All, GradientScope::LatentsOnly] {
                let mut engine =
                    Engine::new(model, std::slice::from_ref(&huge), kernel, scope).unwrap();
                let before = engine.parameters().0;
                let reports = ttt_steps(&mut engine, &labels, 1.0);
                assert!(
                    reports.iter().all(|r| !r.total.is_finite()),
                    "{kernel:?} {scope:?}"
                );
                assert!(engine.parameters().0 == before, "{kernel:?} {scope:?}");
                assert_eq!(engine.latents_of(0), huge, "{kernel:?} {scope:?}");
            }
        }
    }

    #[test]
    fn optimizer_states_resume_only_on_their_kernel() {
        let (model, latents) = trained_tiny();
        let device = model.device().autodiff();
        let table = || LatentCodes::from_rows(&latents[..1], None, &device);
        let networks = || model.valid().train();
        let fused =
            Engine::from_parts(networks(), table(), Kernel::Fused, GradientScope::All, None)
                .unwrap();
        let states = fused.optimizer_states().unwrap();
        assert_eq!(states.kind, OptimizerKind::Fused);
        let wrong = Engine::from_parts(
            networks(),
            table(),
            Kernel::Burn,
            GradientScope::All,
            Some(states.clone()),
        );
        assert!(matches!(wrong, Err(EngineError::OptimizerStates(_))));
        let mut corrupt = states;
        corrupt.network.truncate(3);
        let corrupt = Engine::from_parts(
            networks(),
            table(),
            Kernel::Fused,
            GradientScope::All,
            Some(corrupt),
        );
        assert!(matches!(corrupt, Err(EngineError::OptimizerStates(_))));
    }
}
