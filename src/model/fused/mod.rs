//! A fused CPU kernel for the decoder pair: forward and backward of f and g, the losses of
//! training, latent fitting and test-time training, and Adam, on host buffers and the `gemm`
//! crate, without a framework in between.
//!
//! burn stays the definition of the model (files, presets, GPU backends); a
//! [`FusedDecoderPair`] is built from a [`ShapeDecoder`] (or its named tensors) and written back
//! to one, so it can stand in for the burn path wherever that runs on the CPU. The networks are
//! computed exactly as [`crate::model::decoder`] defines them: the latent part of every layer that
//! reads `[z, xyz]` once per shape, weight normalisation `W = g·v/‖v‖` per output unit (and its
//! backward into g and v), LeakyReLU(0.01), inverted dropout with masks drawn from the caller's
//! generator in the burn path's scheme (the same generator state gives the same masks), and the
//! log-space BCE losses of [`crate::model::loss`].
//!
//! Where the time goes: one GEMM per layer and direction, plus one fused pass per layer (bias,
//! activation and dropout forward; activation and dropout backward with the row sums the bias and
//! latent gradients need), run chunk by chunk right after the chunk's GEMM so that it reads rows
//! still in cache. Activations, masks, gradients and scratch live in a
//! [`FusedWorkspace`] that is reused across calls (once the sizes are known a step allocates only
//! small per-layer bookkeeping, nothing of the size of an activation). CPU features are
//! dispatched at run time: by `gemm` for the products, by `multiversion` for the elementwise
//! passes (`elementwise.rs`: AVX-512, AVX2 + FMA or the baseline); the only `unsafe` is the call
//! into `gemm` (`matmul.rs`).
//!
//! Threads: the per-shape GEMMs use `threads` rayon workers; row passes, the per-chunk GEMMs and
//! the weight gradients' row blocks run on the current rayon pool. Every sum is taken in a fixed
//! order (see `network.rs`), so results are bit-identical for a given thread count (in fact for
//! any, since `gemm` splits only output blocks and the row blocks are fixed).

mod adam;
mod elementwise;
mod matmul;
mod network;
mod objective;
#[cfg(test)]
mod tests;

use burn::tensor::Device;
use glam::Vec3;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use thiserror::Error;

pub use adam::{ADAM_EPSILON, Adam};
pub use objective::{LossReport, Objective};

use crate::model::decoder::{
    DecoderConfig, DecoderError, Latents, NamedTensor, OCCUPANCY_BATCH, Part, ShapeDecoder,
    ShapeDecoderConfig, fourier_octave_weights,
};
use network::{
    BackwardScratch, EffectiveLayer, GradientTargets, LayerPlan, NetworkBuffers, NetworkPlan,
    RowChunk, Rows,
};

/// Why the fused kernel cannot run a request.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum FusedError {
    /// The architecture or the weights are invalid.
    #[error(transparent)]
    Decoder(#[from] DecoderError),
    /// The kernel computes the pair f, g; a DeepSDF-style model has only f.
    #[error("the fused kernel needs a break network (a decoder pair)")]
    NoBreakNetwork,
    /// The batch does not fit the model (sizes, lengths, non-finite values).
    #[error("invalid batch: {0}")]
    InvalidBatch(String),
    /// [`Kernel::Fused`] was asked for a model whose weights are not on the CPU device.
    #[error("the fused kernel runs on the CPU (flex) device only")]
    NotOnCpu,
    /// A gradient vector does not fit the parameters.
    #[error("gradient of length {got} for {expected} parameters")]
    GradientLength {
        /// The number of parameters.
        expected: usize,
        /// The length given.
        got: usize,
    },
}

/// Which implementation runs the optimisation and evaluation of a model.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum Kernel {
    /// The fused kernel where it applies (a decoder pair on the CPU device), burn elsewhere
    /// (a GPU device, a DeepSDF-style model without a break network).
    #[default]
    Auto,
    /// burn's autodiff path on the model's device.
    Burn,
    /// The fused kernel; an error where it does not apply.
    Fused,
}

impl std::str::FromStr for Kernel {
    type Err = String;

    /// `auto`, `burn` or `fused`.
    fn from_str(name: &str) -> Result<Self, Self::Err> {
        match name.to_ascii_lowercase().as_str() {
            "auto" => Ok(Self::Auto),
            "burn" => Ok(Self::Burn),
            "fused" => Ok(Self::Fused),
            _ => Err(format!("kernel must be auto, burn or fused, got {name:?}")),
        }
    }
}

impl Kernel {
    /// The name [`std::str::FromStr`] reads.
    pub fn name(self) -> &'static str {
        match self {
            Self::Auto => "auto",
            Self::Burn => "burn",
            Self::Fused => "fused",
        }
    }

    /// Whether `model` runs on the fused kernel with this choice.
    pub fn runs_fused(self, model: &ShapeDecoder) -> Result<bool, FusedError> {
        let on_cpu = model.device() == Device::flex();
        let has_pair = model.break_.is_some();
        match self {
            Self::Auto => Ok(on_cpu && has_pair),
            Self::Burn => Ok(false),
            Self::Fused if !has_pair => Err(FusedError::NoBreakNetwork),
            Self::Fused if !on_cpu => Err(FusedError::NotOnCpu),
            Self::Fused => Ok(true),
        }
    }
}

/// Which gradients a backward pass computes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GradientScope {
    /// Every weight and both latent codes (training and test-time training).
    All,
    /// Only the latent codes (latent fitting: the networks are frozen, and their weight
    /// gradients, a third of the backward work, are skipped).
    LatentsOnly,
}

/// One batch: `shapes` shapes of `points_per_shape` points each, with one latent row per shape.
/// Per-point latents are the special case `points_per_shape == 1`.
#[derive(Debug, Clone, Copy)]
pub struct Batch<'a> {
    /// Number of shapes S.
    pub shapes: usize,
    /// Points per shape P.
    pub points_per_shape: usize,
    /// Model-frame points, `[S, P, 3]` row-major.
    pub xyz: &'a [f32],
    /// z_C rows, `[S, complete latent_dim]`.
    pub complete_latents: &'a [f32],
    /// z_B rows, `[S, break latent_dim]`.
    pub break_latents: &'a [f32],
}

/// Gradients of the last backward pass.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FusedGradients {
    /// One value per parameter, in the order of [`FusedDecoderPair::params`] (zero after a
    /// [`GradientScope::LatentsOnly`] pass).
    pub params: Vec<f32>,
    /// Gradient of the z_C rows, `[S, complete latent_dim]`.
    pub complete_latents: Vec<f32>,
    /// Gradient of the z_B rows, `[S, break latent_dim]`.
    pub break_latents: Vec<f32>,
}

impl FusedGradients {
    /// The latent gradients as one vector, z_C rows then z_B rows, written into `out` (the
    /// layout of [`Latents::concatenated`] for one shape).
    pub fn concatenated_latents(&self, out: &mut Vec<f32>) {
        out.clear();
        out.extend_from_slice(&self.complete_latents);
        out.extend_from_slice(&self.break_latents);
    }
}

/// Buffers reused across calls: activations, masks and scratch of both networks, the row
/// chunking of the last batch size, and the gradients.
#[derive(Debug, Default)]
pub struct FusedWorkspace {
    threads: usize,
    layout: (usize, usize),
    chunks: Vec<RowChunk>,
    networks: [NetworkBuffers; 2],
    scratch: BackwardScratch,
    logit_grads: [Vec<f32>; 2],
    gradients: FusedGradients,
    /// The coordinates of one occupancy batch, flattened.
    scratch_xyz: Vec<f32>,
}

impl FusedWorkspace {
    /// A workspace whose GEMMs use `threads` rayon workers (0: the current pool's size).
    pub fn new(threads: usize) -> Self {
        Self {
            threads: if threads == 0 {
                rayon::current_num_threads()
            } else {
                threads
            },
            ..Self::default()
        }
    }

    /// The GEMM thread count.
    pub fn threads(&self) -> usize {
        self.threads
    }

    /// The complete and break logits of the last forward pass, `[S·P]` each.
    pub fn logits(&self) -> (&[f32], &[f32]) {
        (&self.networks[0].logits, &self.networks[1].logits)
    }

    /// The gradients of the last backward pass.
    pub fn gradients(&self) -> &FusedGradients {
        &self.gradients
    }

    fn prepare(&mut self, shapes: usize, points: usize) {
        if self.layout != (shapes, points) || self.chunks.is_empty() {
            self.chunks = network::row_chunks(shapes, points);
            self.layout = (shapes, points);
        }
        if self.threads == 0 {
            self.threads = rayon::current_num_threads();
        }
    }
}

/// Where a named tensor lives in the flat parameter vector.
#[derive(Debug, Clone, PartialEq)]
struct TensorSlot {
    name: String,
    shape: Vec<usize>,
    offset: usize,
    len: usize,
}

/// The decoder pair f, g as flat host parameters with the layout to run them.
#[derive(Debug, Clone)]
pub struct FusedDecoderPair {
    config: ShapeDecoderConfig,
    slots: Vec<TensorSlot>,
    params: Vec<f32>,
    plans: [NetworkPlan; 2],
    /// Effective weights of both networks (hidden layers, then the output layer), refreshed
    /// whenever the parameters change.
    effective: [Vec<EffectiveLayer>; 2],
}

impl FusedDecoderPair {
    /// The pair of a burn model (whose weights are read back to the host).
    pub fn from_decoder(model: &ShapeDecoder) -> Result<Self, FusedError> {
        Self::from_named_tensors(&model.config(), &model.named_tensors())
    }

    /// The pair from named tensors in the order of [`ShapeDecoder::named_tensors`], checked
    /// against `config` (names, shapes, finiteness) as the burn path checks them.
    pub fn from_named_tensors(
        config: &ShapeDecoderConfig,
        tensors: &[NamedTensor],
    ) -> Result<Self, FusedError> {
        config.validate()?;
        let Some(break_config) = &config.break_ else {
            return Err(FusedError::NoBreakNetwork);
        };
        let expected = ShapeDecoder::expected_tensors(config);
        if tensors.len() != expected.len() {
            return Err(DecoderError::WeightMismatch(format!(
                "{} tensors given, the architecture has {}",
                tensors.len(),
                expected.len()
            ))
            .into());
        }
        let mut slots = Vec::with_capacity(expected.len());
        let mut params = Vec::with_capacity(config.parameter_count());
        for (tensor, (name, shape)) in tensors.iter().zip(&expected) {
            let len = shape.iter().product::<usize>();
            if &tensor.name != name || &tensor.shape != shape || tensor.values.len() != len {
                return Err(DecoderError::WeightMismatch(format!(
                    "found {} {:?} ({} values) where {} {:?} belongs",
                    tensor.name,
                    tensor.shape,
                    tensor.values.len(),
                    name,
                    shape
                ))
                .into());
            }
            if tensor.values.iter().any(|v| !v.is_finite()) {
                return Err(DecoderError::NonFiniteWeight(tensor.name.clone()).into());
            }
            slots.push(TensorSlot {
                name: name.clone(),
                shape: shape.clone(),
                offset: params.len(),
                len,
            });
            params.extend_from_slice(&tensor.values);
        }
        let mut next_slot = 0usize;
        let complete = plan_network(&config.complete, false, &slots, &mut next_slot);
        let break_ = plan_network(break_config, true, &slots, &mut next_slot);
        let mut pair = Self {
            config: config.clone(),
            slots,
            params,
            plans: [complete, break_],
            effective: [Vec::new(), Vec::new()],
        };
        pair.refresh();
        Ok(pair)
    }

    /// The architecture.
    pub fn config(&self) -> &ShapeDecoderConfig {
        &self.config
    }

    /// All parameters, flat, in the order of [`ShapeDecoder::named_tensors`].
    pub fn params(&self) -> &[f32] {
        &self.params
    }

    /// Number of parameters.
    pub fn parameter_count(&self) -> usize {
        self.params.len()
    }

    /// Changes the parameters through `update` (which must keep them finite for later passes to
    /// be meaningful) and refreshes the effective weights.
    pub fn update_params(&mut self, update: impl FnOnce(&mut [f32])) {
        update(&mut self.params);
        self.refresh();
    }

    /// Opens each network's Fourier encoding to `progress` ∈ [0, 1] of its octaves for the
    /// passes that follow ([`fourier_octave_weights`]: training coarse to fine); at 1, the state
    /// of every pair built from a model, both networks read the encoding the model describes.
    pub fn set_fourier_progress(&mut self, progress: f32) {
        for plan in &mut self.plans {
            plan.octave_weights = fourier_octave_weights(plan.fourier_octaves, progress);
        }
    }

    /// One Adam step of all parameters by `grads` (one per parameter) at rate `lr`.
    pub fn adam_step(&mut self, adam: &mut Adam, grads: &[f32], lr: f64) -> Result<(), FusedError> {
        if grads.len() != self.params.len() {
            return Err(FusedError::GradientLength {
                expected: self.params.len(),
                got: grads.len(),
            });
        }
        adam.step(&mut self.params, grads, lr);
        self.refresh();
        Ok(())
    }

    /// The parameters as named tensors (the unit of model files and of
    /// [`ShapeDecoder::from_named_tensors`]).
    pub fn named_tensors(&self) -> Vec<NamedTensor> {
        self.slots
            .iter()
            .map(|slot| NamedTensor {
                name: slot.name.clone(),
                shape: slot.shape.clone(),
                values: self.params[slot.offset..slot.offset + slot.len].to_vec(),
            })
            .collect()
    }

    /// Writes the parameters back into a burn model on `device`; `ids` as in
    /// [`ShapeDecoder::from_named_tensors`] (pass the original model's `param_ids()` to keep a
    /// burn optimizer's state attached).
    pub fn to_decoder(
        &self,
        device: &Device,
        ids: Option<&[u64]>,
    ) -> Result<ShapeDecoder, FusedError> {
        Ok(ShapeDecoder::from_named_tensors(
            &self.config,
            &self.named_tensors(),
            ids,
            device,
        )?)
    }

    fn refresh(&mut self) {
        for (plan, effective) in self.plans.iter().zip(self.effective.iter_mut()) {
            let layers = plan.hidden.iter().chain(std::iter::once(&plan.output));
            effective.resize_with(plan.hidden.len() + 1, EffectiveLayer::default);
            for (layer, target) in layers.zip(effective.iter_mut()) {
                network::refresh_effective_layer(layer, &self.params, target);
            }
        }
    }

    fn check_batch(&self, batch: &Batch<'_>) -> Result<(), FusedError> {
        let invalid = |m: String| Err(FusedError::InvalidBatch(m));
        let (s, p) = (batch.shapes, batch.points_per_shape);
        if s == 0 || p == 0 {
            return invalid("a batch needs at least one shape and one point".into());
        }
        let Some(rows) = s.checked_mul(p) else {
            return invalid("too many points".into());
        };
        if batch.xyz.len() != rows * 3 {
            return invalid(format!(
                "{} coordinates for {s} × {p} points",
                batch.xyz.len()
            ));
        }
        for (name, latents, dim) in [
            ("z_C", batch.complete_latents, self.plans[0].latent_dim),
            ("z_B", batch.break_latents, self.plans[1].latent_dim),
        ] {
            if latents.len() != s * dim {
                return invalid(format!(
                    "{name}: {} values for {s} rows of {dim}",
                    latents.len()
                ));
            }
            if latents.iter().any(|v| !v.is_finite()) {
                return invalid(format!("{name} has a non-finite value"));
            }
        }
        if let Some(i) = batch.xyz.iter().position(|v| !v.is_finite()) {
            return invalid(format!("point {} has a non-finite coordinate", i / 3));
        }
        Ok(())
    }

    fn run_forward(
        &self,
        workspace: &mut FusedWorkspace,
        batch: &Batch<'_>,
        mut dropout: Option<&mut ChaCha8Rng>,
    ) {
        workspace.prepare(batch.shapes, batch.points_per_shape);
        let rows = Rows {
            shapes: batch.shapes,
            rows: batch.shapes * batch.points_per_shape,
            xyz: batch.xyz,
            chunks: &workspace.chunks,
            threads: workspace.threads,
        };
        let latents = [batch.complete_latents, batch.break_latents];
        // f first, then g, from one generator: the burn path's order of mask draws.
        let networks = self
            .plans
            .iter()
            .zip(&self.effective)
            .zip(latents)
            .zip(workspace.networks.iter_mut());
        for (((plan, effective), latents), buffers) in networks {
            network::forward(
                plan,
                &self.params,
                effective,
                latents,
                &rows,
                buffers,
                dropout.as_deref_mut(),
            );
        }
    }

    /// Logits of a batch, `(c, b)` with `[S·P]` values each; dropout on when `dropout` is given
    /// (masks drawn from it as the burn path draws them).
    pub fn forward<'w>(
        &self,
        workspace: &'w mut FusedWorkspace,
        batch: &Batch<'_>,
        dropout: Option<&mut ChaCha8Rng>,
    ) -> Result<(&'w [f32], &'w [f32]), FusedError> {
        self.check_batch(batch)?;
        self.run_forward(workspace, batch, dropout);
        Ok(workspace.logits())
    }

    /// Forward, loss and backward of a batch: returns the loss and leaves the gradients in
    /// [`FusedWorkspace::gradients`].
    pub fn loss_and_gradients(
        &self,
        workspace: &mut FusedWorkspace,
        batch: &Batch<'_>,
        objective: &Objective<'_>,
        scope: GradientScope,
        dropout: Option<&mut ChaCha8Rng>,
    ) -> Result<LossReport, FusedError> {
        self.check_batch(batch)?;
        objective::check(objective, batch.shapes, batch.points_per_shape)
            .map_err(FusedError::InvalidBatch)?;
        self.run_forward(workspace, batch, dropout);
        let (shapes, points) = (batch.shapes, batch.points_per_shape);
        let rows = shapes * points;
        let FusedWorkspace {
            threads,
            chunks,
            networks,
            scratch,
            logit_grads,
            gradients,
            ..
        } = workspace;
        let [dc, db] = logit_grads;
        dc.resize(rows, 0.0);
        db.resize(rows, 0.0);
        gradients
            .complete_latents
            .resize(batch.complete_latents.len(), 0.0);
        gradients
            .break_latents
            .resize(batch.break_latents.len(), 0.0);
        let mut complete_code_grads = vec![0.0f32; batch.complete_latents.len()];
        let mut break_code_grads = vec![0.0f32; batch.break_latents.len()];
        let report = objective::evaluate(
            objective,
            shapes,
            points,
            &networks[0].logits,
            &networks[1].logits,
            batch.complete_latents,
            batch.break_latents,
            dc,
            db,
            &mut complete_code_grads,
            &mut break_code_grads,
        );
        gradients.params.resize(self.params.len(), 0.0);
        gradients.params.fill(0.0);
        let input = Rows {
            shapes,
            rows,
            xyz: batch.xyz,
            chunks,
            threads: *threads,
        };
        let latents = [batch.complete_latents, batch.break_latents];
        let logit_grads: [&[f32]; 2] = [dc, db];
        let code_grads = [complete_code_grads, break_code_grads];
        let latent_targets = [
            &mut gradients.complete_latents,
            &mut gradients.break_latents,
        ];
        for (net, latent_grads) in latent_targets.into_iter().enumerate() {
            network::backward(
                &self.plans[net],
                &self.params,
                &self.effective[net],
                latents[net],
                &input,
                &networks[net],
                logit_grads[net],
                GradientTargets {
                    params: (scope == GradientScope::All).then_some(&mut gradients.params[..]),
                    latents: latent_grads,
                },
                scratch,
            );
            for (g, c) in latent_grads.iter_mut().zip(&code_grads[net]) {
                *g += c;
            }
        }
        Ok(report)
    }

    /// One training or test-time-training step of the networks: forward with dropout from
    /// `dropout`, the loss, the backward pass of everything, and an Adam step of the network
    /// parameters at rate `lr`. The latent gradients are left in
    /// [`FusedWorkspace::gradients`] for the caller, who owns the codes (and their optimizer).
    /// When the loss is not finite the parameters are left as they were; the report tells.
    #[allow(clippy::too_many_arguments)]
    pub fn train_step(
        &mut self,
        workspace: &mut FusedWorkspace,
        batch: &Batch<'_>,
        objective: &Objective<'_>,
        dropout: Option<&mut ChaCha8Rng>,
        adam: &mut Adam,
        lr: f64,
    ) -> Result<LossReport, FusedError> {
        let report =
            self.loss_and_gradients(workspace, batch, objective, GradientScope::All, dropout)?;
        if report.total.is_finite() {
            adam.step(&mut self.params, &workspace.gradients.params, lr);
            self.refresh();
        }
        Ok(report)
    }

    /// Occupancy of `part` at model-frame `points` for one shape's `latents`, dropout off, in
    /// batches of [`OCCUPANCY_BATCH`]: what mesh extraction evaluates.
    pub fn occupancy(
        &self,
        workspace: &mut FusedWorkspace,
        latents: &Latents,
        points: &[Vec3],
        part: Part,
    ) -> Result<Vec<f32>, FusedError> {
        let (complete, break_) = self.complete_and_break(workspace, latents, points)?;
        Ok(complete
            .iter()
            .zip(break_)
            .map(|(&c, b)| match part {
                Part::Complete => c,
                Part::Break => b,
                Part::Fractured => c * b,
                Part::Restoration => c * (1.0 - b),
            })
            .collect())
    }

    /// o_C and o_B at model-frame `points` from one forward pass of both networks (dropout off).
    pub fn complete_and_break(
        &self,
        workspace: &mut FusedWorkspace,
        latents: &Latents,
        points: &[Vec3],
    ) -> Result<(Vec<f32>, Vec<f32>), FusedError> {
        latents.check(&self.config)?;
        if let Some(index) = points.iter().position(|p| !p.is_finite()) {
            return Err(DecoderError::NonFinitePoint(index).into());
        }
        let mut complete = Vec::with_capacity(points.len());
        let mut break_ = Vec::with_capacity(points.len());
        let xyz = &mut workspace.scratch_xyz;
        let sigmoid = |x: f32| 1.0 / (1.0 + (-x).exp());
        let codes = [&latents.complete[..], &latents.break_[..]];
        for chunk in points.chunks(OCCUPANCY_BATCH) {
            xyz.clear();
            xyz.extend(chunk.iter().flat_map(|p| p.to_array()));
            for (net, out) in [&mut complete, &mut break_].into_iter().enumerate() {
                let logits = &mut workspace.networks[net].logits;
                logits.clear();
                logits.resize(chunk.len(), 0.0);
                network::forward_logits(
                    &self.plans[net],
                    &self.params,
                    &self.effective[net],
                    codes[net],
                    xyz,
                    logits,
                );
                out.extend(logits.iter().map(|&l| sigmoid(l)));
            }
        }
        Ok((complete, break_))
    }
}

/// The layout of one network, consuming its slots (weight, optional gain, bias per layer) from
/// `next_slot` on.
fn plan_network(
    config: &DecoderConfig,
    negated_output: bool,
    slots: &[TensorSlot],
    next_slot: &mut usize,
) -> NetworkPlan {
    let dims = config.layer_dims();
    let last = dims.len() - 1;
    let input = config.latent_dim + 3;
    let mut take = || {
        let offset = slots[*next_slot].offset;
        *next_slot += 1;
        offset
    };
    let mut layers: Vec<LayerPlan> = dims
        .iter()
        .enumerate()
        .map(|(index, d)| {
            let receives_input = index == 0 || config.skip_layer == Some(index);
            let carried = if receives_input {
                d.inputs - input
            } else {
                d.inputs
            };
            let weight = take();
            let gain = (config.weight_norm && index != last).then(&mut take);
            let bias = take();
            LayerPlan {
                inputs: d.inputs,
                outputs: d.outputs,
                carried,
                receives_input: receives_input && index != last,
                weight,
                gain,
                bias,
            }
        })
        .collect();
    let output = layers.pop().unwrap_or(LayerPlan {
        inputs: 0,
        outputs: 1,
        carried: 0,
        receives_input: false,
        weight: 0,
        gain: None,
        bias: 0,
    });
    NetworkPlan {
        latent_dim: config.latent_dim,
        fourier_octaves: config.fourier_octaves,
        octave_weights: Vec::new(),
        hidden: layers,
        output,
        dropout: config.dropout,
        leaky_output: config.leaky_output,
        negated_output,
    }
}
