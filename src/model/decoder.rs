//! The two auto-decoder networks of DeepMend: the complete-shape decoder f and the break decoder g.
//!
//! Both are MLPs over `[z, xyz]` (a latent code and a model-frame point), optionally with a
//! Fourier encoding of the point before them in the first layer's input ([`fourier_features`]):
//! hidden layers of LeakyReLU(0.01) units, optionally weight-normalised, with dropout
//! during training, and a plain linear output giving one logit. f may re-inject its input at a
//! skip layer, in DeepMend's way ([`SkipStyle::Replace`]) or the paper code's way
//! ([`SkipStyle::Concat`]); the two layouts reproduce the reference parameter counts exactly.
//!
//! Sign convention: a positive complete logit `c` means inside C, a positive break logit `b`
//! means inside B (the part of space the fracture keeps). So o_C = σ(c), o_B = σ(b),
//! o_F = o_C·o_B and o_R = o_C·(1 − o_B). The reference code's break logit is t = −b.
//!
//! Batches are grouped by shape: points come as `[S, P, 3]` (S shapes, P points each) with one
//! latent row per shape (`[S, dim]`). The latent part of every layer that sees the input is
//! computed once per shape and broadcast over its points instead of being concatenated to every
//! point, which saves most of the first layer's work (203 of 206 input columns in the paper
//! preset). Training mixes shapes this way; inference uses S = 1.

use burn::module::{Module, Param, ParamId};
use burn::tensor::{Device, Int, Tensor, TensorData, activation};
use glam::Vec3;
use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Negative slope of every LeakyReLU in the networks (DeepMend).
pub const LEAKY_SLOPE: f64 = 0.01;

/// Points per network evaluation in [`ShapeDecoder::occupancy`]: large enough to keep the matrix
/// kernels busy, small enough that the activations of the paper preset stay near 100 MB.
pub const OCCUPANCY_BATCH: usize = 32_768;

/// Largest accepted latent size of a network: far above any real model (the largest preset has
/// 200), and small enough that nothing computed from a configuration (layer lists, parameter
/// counts, code vectors) overflows or asks for an absurd allocation. Configurations come from
/// files, so these bounds stop a few header bytes from aborting the process.
pub const MAX_LATENT_DIM: usize = 1 << 16;
/// Largest accepted layer width (the largest preset has 512); see [`MAX_LATENT_DIM`].
pub const MAX_WIDTH: usize = 1 << 16;
/// Largest accepted hidden-layer count (the largest preset has 8); see [`MAX_LATENT_DIM`].
pub const MAX_HIDDEN_LAYERS: usize = 1 << 10;
/// Largest accepted Fourier octave count: 2^12·π already has a period of 1/2048 of the model
/// domain, far below anything a marching-cubes grid resolves.
pub const MAX_FOURIER_OCTAVES: usize = 12;

/// The Fourier features of `octaves` octaves of model-frame points `xyz` (3 floats per point),
/// written to `out` (`6·octaves` floats per point): per point, for k in 0..octaves,
/// `sin(2^k·π·x)`, `sin(2^k·π·y)`, `sin(2^k·π·z)` and then the three cosines, `6·octaves` values
/// in all. The host form of what [`Decoder::forward`] computes with tensor operations; the fused
/// kernel feeds it to the first layer.
pub fn fourier_features(octaves: usize, xyz: &[f32], out: &mut [f32]) {
    debug_assert_eq!(out.len(), xyz.len() * 2 * octaves);
    for (point, features) in xyz.chunks_exact(3).zip(out.chunks_exact_mut(6 * octaves)) {
        for (octave, pair) in features.chunks_exact_mut(6).enumerate() {
            let frequency = fourier_frequency(octave);
            let (sines, cosines) = pair.split_at_mut(3);
            for ((x, sin), cos) in point.iter().zip(sines).zip(cosines) {
                (*sin, *cos) = (x * frequency).sin_cos();
            }
        }
    }
}

/// The weights of the octaves of an encoding opened to `progress` of its `octaves` (coarse to
/// fine, as BARF anneals its encoding): octave k weighs `(1 − cos(π·c))/2` with `c =
/// clamp(progress·octaves − k, 0, 1)`, so the coarsest octave opens first and every octave is
/// fully open at progress 1. Empty at progress ≥ 1 (or without octaves): nothing to weigh.
pub fn fourier_octave_weights(octaves: usize, progress: f32) -> Vec<f32> {
    if octaves == 0 || progress >= 1.0 {
        return Vec::new();
    }
    let opened = progress.max(0.0) * octaves as f32;
    (0..octaves)
        .map(|octave| {
            let c = (opened - octave as f32).clamp(0.0, 1.0);
            0.5 * (1.0 - (std::f32::consts::PI * c).cos())
        })
        .collect()
}

/// The angular frequency `2^octave·π` of a Fourier octave.
fn fourier_frequency(octave: usize) -> f32 {
    std::f32::consts::PI * (1u32 << octave) as f32
}

/// Dropout masks are drawn in chunks of this many values, each from its own ChaCha stream, so the
/// masks are identical for any number of rayon threads.
const DROPOUT_CHUNK: usize = 16_384;

/// What can be wrong with a decoder configuration, a latent code or a set of stored weights.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum DecoderError {
    /// A configuration value is out of range.
    #[error("invalid decoder configuration: {0}")]
    InvalidConfig(String),
    /// A latent code has the wrong length for the network.
    #[error("latent code of length {got} given, the {network} network expects {expected}")]
    LatentLength {
        /// Which network (complete or break).
        network: &'static str,
        /// The network's latent size.
        expected: usize,
        /// The length given.
        got: usize,
    },
    /// A part needs the break network, which a DeepSDF-style model does not have.
    #[error("the {0:?} occupancy needs a break network; this model has only the complete network")]
    NoBreakNetwork(Part),
    /// Stored weights do not match the architecture (names, shapes or count).
    #[error("stored weights do not match the architecture: {0}")]
    WeightMismatch(String),
    /// A stored weight is NaN or infinite.
    #[error("stored weight tensor {0} has a non-finite value")]
    NonFiniteWeight(String),
    /// A query point has a NaN or infinite coordinate.
    #[error("query point {0} has a non-finite coordinate")]
    NonFinitePoint(usize),
}

/// How the skip layer of a decoder re-injects the network input `[z, xyz]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SkipStyle {
    /// The paper authors' code: the layer before the skip outputs `width − 3` units and the whole
    /// input is appended, so the skip layer takes `width + latent_dim` inputs.
    Concat,
    /// DeepMend (and DeepSDF): the layer before the skip outputs `width − (latent_dim + 3)` units,
    /// so that with the input appended the skip layer takes exactly `width`.
    Replace,
}

/// Architecture of one decoder network (f or g).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DecoderConfig {
    /// Size of the latent code z.
    pub latent_dim: usize,
    /// Units per hidden layer (the layer before a skip has fewer, see [`SkipStyle`]).
    pub width: usize,
    /// Number of hidden layers.
    pub hidden_layers: usize,
    /// Index (0-based) of the hidden layer that also receives the input `[z, xyz]`; must be in
    /// `1..hidden_layers`.
    pub skip_layer: Option<usize>,
    /// How the skip layer receives the input.
    pub skip_style: SkipStyle,
    /// Dropout probability after every hidden activation, during training only.
    pub dropout: f32,
    /// Weight-normalise the hidden layers (w = g·v/‖v‖ per output unit).
    pub weight_norm: bool,
    /// Pass the output logit through a LeakyReLU, the reference code's quirk for g. It acts on the
    /// logit in the reference's sign convention: on c for f, on t = −b for g (see
    /// [`ShapeDecoder`]), so enabling it reproduces the reference network.
    pub leaky_output: bool,
    /// Octaves of the point's Fourier encoding ([`fourier_features`]) that the first layer
    /// reads before `[z, xyz]`; 0 (the default, and every file written before it existed) reads
    /// the raw point only. Sines and cosines let a small MLP draw thin parts sharply, which raw
    /// coordinates teach it slowly (the spectral bias of MLPs).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub fourier_octaves: usize,
}

fn is_zero(value: &usize) -> bool {
    *value == 0
}

/// Input and output sizes of one dense layer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LayerDims {
    /// Input features.
    pub inputs: usize,
    /// Output units.
    pub outputs: usize,
}

impl DecoderConfig {
    /// A hidden stack without skip, dropout 0.2, weight norm on, linear output: the shape of g.
    pub fn plain(latent_dim: usize, width: usize, hidden_layers: usize) -> Self {
        Self {
            latent_dim,
            width,
            hidden_layers,
            skip_layer: None,
            skip_style: SkipStyle::Replace,
            dropout: 0.2,
            weight_norm: true,
            leaky_output: false,
            fourier_octaves: 0,
        }
    }

    /// The same stack with the input re-injected at `skip_layer` in the given style.
    pub fn with_skip(mut self, skip_layer: usize, skip_style: SkipStyle) -> Self {
        self.skip_layer = Some(skip_layer);
        self.skip_style = skip_style;
        self
    }

    /// The same stack with another dropout probability.
    pub fn with_dropout(mut self, dropout: f32) -> Self {
        self.dropout = dropout;
        self
    }

    /// The same stack reading a Fourier encoding of `octaves` octaves in its first layer.
    pub fn with_fourier_octaves(mut self, octaves: usize) -> Self {
        self.fourier_octaves = octaves;
        self
    }

    /// Width of the point's Fourier encoding in the first layer's input (`6·fourier_octaves`).
    pub fn fourier_width(&self) -> usize {
        6 * self.fourier_octaves
    }

    /// Checks that the sizes are below [`MAX_LATENT_DIM`], [`MAX_WIDTH`] and
    /// [`MAX_HIDDEN_LAYERS`], so that the layer list and parameter count can be computed.
    pub fn check_size(&self) -> Result<(), DecoderError> {
        if self.latent_dim > MAX_LATENT_DIM
            || self.width > MAX_WIDTH
            || self.hidden_layers > MAX_HIDDEN_LAYERS
            || self.fourier_octaves > MAX_FOURIER_OCTAVES
        {
            return Err(DecoderError::InvalidConfig(format!(
                "latent size {}, width {}, {} hidden layers and {} Fourier octaves exceed the \
                 limits {MAX_LATENT_DIM}, {MAX_WIDTH}, {MAX_HIDDEN_LAYERS} and \
                 {MAX_FOURIER_OCTAVES}",
                self.latent_dim, self.width, self.hidden_layers, self.fourier_octaves
            )));
        }
        Ok(())
    }

    /// Checks that the layout is buildable (sizes within limits, skip layer in range).
    pub fn validate(&self) -> Result<(), DecoderError> {
        let invalid = |message: String| Err(DecoderError::InvalidConfig(message));
        self.check_size()?;
        if self.latent_dim == 0 {
            return invalid("latent_dim must be at least 1".into());
        }
        if self.width == 0 || self.hidden_layers == 0 {
            return invalid("width and hidden_layers must be at least 1".into());
        }
        if !(0.0..1.0).contains(&self.dropout) {
            return invalid(format!("dropout {} is not in [0, 1)", self.dropout));
        }
        if let Some(skip) = self.skip_layer {
            if skip == 0 || skip >= self.hidden_layers {
                return invalid(format!(
                    "skip_layer {skip} must be in 1..{}",
                    self.hidden_layers
                ));
            }
            let reserved = match self.skip_style {
                SkipStyle::Concat => 3,
                SkipStyle::Replace => self.latent_dim + 3,
            };
            if self.width <= reserved {
                return invalid(format!(
                    "width {} leaves no units before the {:?} skip (needs more than {reserved})",
                    self.width, self.skip_style
                ));
            }
        }
        Ok(())
    }

    /// Dimensions of the hidden layers followed by the output layer.
    pub fn layer_dims(&self) -> Vec<LayerDims> {
        let input = self.latent_dim + 3;
        let mut dims = Vec::with_capacity(self.hidden_layers + 1);
        let mut previous = input;
        for layer in 0..self.hidden_layers {
            let inputs = if layer == 0 {
                self.fourier_width() + input
            } else if self.skip_layer == Some(layer) {
                previous + input
            } else {
                previous
            };
            let outputs = if self.skip_layer == Some(layer + 1) {
                match self.skip_style {
                    SkipStyle::Concat => self.width.saturating_sub(3),
                    SkipStyle::Replace => self.width.saturating_sub(input),
                }
            } else {
                self.width
            };
            dims.push(LayerDims { inputs, outputs });
            previous = outputs;
        }
        dims.push(LayerDims {
            inputs: previous,
            outputs: 1,
        });
        dims
    }

    /// Trainable parameters: weights, biases and, with weight norm, one gain per hidden unit.
    /// The output layer is a plain linear layer.
    pub fn parameter_count(&self) -> usize {
        let dims = self.layer_dims();
        let last = dims.len() - 1;
        dims.iter()
            .enumerate()
            .map(|(index, d)| {
                let gains = if self.weight_norm && index != last {
                    d.outputs
                } else {
                    0
                };
                d.inputs * d.outputs + d.outputs + gains
            })
            .sum()
    }

    /// Multiply-adds of one forward pass per point: the latent part of every layer that reads
    /// the input `[z, xyz]` is computed once per shape, not per point (see the module docs).
    /// The Fourier encoding's sines and cosines are not counted.
    pub fn multiply_adds_per_point(&self) -> usize {
        let dims = self.layer_dims();
        dims.iter()
            .enumerate()
            .map(|(index, d)| {
                let reads_input = index == 0 || self.skip_layer == Some(index);
                let per_point_inputs = if reads_input && index + 1 < dims.len() {
                    d.inputs - self.latent_dim
                } else {
                    d.inputs
                };
                per_point_inputs * d.outputs
            })
            .sum()
    }

    /// Builds the network with PyTorch's default initialisation (weights and biases uniform in
    /// ±1/√inputs; weight-norm gains equal to the initial row norms, so w = v at the start).
    pub fn init(&self, device: &Device, rng: &mut ChaCha8Rng) -> Result<Decoder, DecoderError> {
        self.validate()?;
        let dims = self.layer_dims();
        let last = dims.len() - 1;
        let mut layers: Vec<Dense> = dims
            .iter()
            .enumerate()
            .map(|(index, d)| {
                Dense::init(
                    d.inputs,
                    d.outputs,
                    self.weight_norm && index != last,
                    device,
                    rng,
                )
            })
            .collect();
        let output = layers
            .pop()
            .ok_or_else(|| DecoderError::InvalidConfig("a decoder needs an output layer".into()))?;
        Ok(Decoder {
            hidden: layers,
            output,
            config: self.clone(),
        })
    }
}

/// Architecture of the whole model: f, and g unless it is a DeepSDF-style baseline.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ShapeDecoderConfig {
    /// The complete-shape network f.
    pub complete: DecoderConfig,
    /// The break network g; `None` for the DeepSDF baseline (complete network only).
    #[serde(rename = "break")]
    pub break_: Option<DecoderConfig>,
}

/// Names accepted by [`ShapeDecoderConfig::preset`].
pub const PRESET_NAMES: [&str; 9] = [
    "paper",
    "deepmend",
    "deepmend-cpu",
    "cpu",
    "cpu-192",
    "cpu-256",
    "cpu-wide",
    "tiny",
    "deepsdf",
];

impl ShapeDecoderConfig {
    /// The paper's model (GPU scale): z 200/200, f 8×512 with a Concat skip at layer 4 (layer 4
    /// takes 712 inputs, as in the authors' code), g 5×512; 3,206,652 parameters.
    pub fn paper() -> Self {
        Self {
            complete: DecoderConfig::plain(200, 512, 8).with_skip(4, SkipStyle::Concat),
            break_: Some(DecoderConfig::plain(200, 512, 5)),
        }
    }

    /// DeepMend's model: z 128/64, f 8×512 with a Replace skip at layer 4, g 5×512;
    /// 2,931,964 parameters.
    pub fn deepmend() -> Self {
        Self {
            complete: DecoderConfig::plain(128, 512, 8).with_skip(4, SkipStyle::Replace),
            break_: Some(DecoderConfig::plain(64, 512, 5)),
        }
    }

    /// DeepMend's layout and latent sizes at the shipped CPU model's size, the evaluation's
    /// DeepMend column trained with our budget: z 128/64, f 4×178 with a Replace skip at layer
    /// 2, g 3×128, no dropout; 138,634 parameters (the `cpu` preset's 138,236 + 0.3 %). A
    /// Replace skip needs a width above z_C + 3 = 131; this depth keeps 47 carried units at the
    /// skip (DeepMend carries 381 of 512), where six layers at this count would carry 5.
    pub fn deepmend_cpu() -> Self {
        Self {
            complete: DecoderConfig::plain(128, 178, 4)
                .with_skip(2, SkipStyle::Replace)
                .with_dropout(0.0),
            break_: Some(DecoderConfig::plain(64, 128, 3).with_dropout(0.0)),
        }
    }

    /// The shipped CPU model, chosen by measurement on two cores (models/README.md): z 64/32,
    /// f 6×128 with a Replace skip at layer 3, g 4×128, no dropout (a class gets about a hundred
    /// epochs on a CPU, where dropout only slows the fit down).
    pub fn cpu() -> Self {
        Self::cpu_layout(128, 0.0)
    }

    /// The `cpu` layout at width 192 (f 6×192, g 4×192, z 64/32, no dropout; 305,724
    /// parameters): 2.2× its multiply-adds per point, a capacity probe for the classes that more
    /// training shapes did not help (models/README.md).
    pub fn cpu_192() -> Self {
        Self::cpu_layout(192, 0.0)
    }

    /// The `cpu` layout at width 256 (f 6×256, g 4×256, z 64/32, no dropout; 538,748
    /// parameters): 3.9× its multiply-adds per point; `cpu-wide` without its dropout.
    pub fn cpu_256() -> Self {
        Self::cpu_layout(256, 0.0)
    }

    /// The `cpu` layout (z 64/32, f six layers with a Replace skip at 3, g four) at any width
    /// and dropout.
    fn cpu_layout(width: usize, dropout: f32) -> Self {
        Self {
            complete: DecoderConfig::plain(64, width, 6)
                .with_skip(3, SkipStyle::Replace)
                .with_dropout(dropout),
            break_: Some(DecoderConfig::plain(32, width, 4).with_dropout(dropout)),
        }
    }

    /// The CPU layout at twice the width (f 6×256, g 4×256, z 64/32, dropout 0.1): the larger
    /// peer against which the `cpu` preset's Chamfer cost is measured.
    pub fn cpu_wide() -> Self {
        Self::cpu_layout(256, 0.1)
    }

    /// A very small model for tests: z 8/8, f 4×32 with a Replace skip at layer 2, g 3×32.
    pub fn tiny() -> Self {
        Self {
            complete: DecoderConfig::plain(8, 32, 4)
                .with_skip(2, SkipStyle::Replace)
                .with_dropout(0.1),
            break_: Some(DecoderConfig::plain(8, 32, 3).with_dropout(0.1)),
        }
    }

    /// The DeepSDF baseline: the original DeepSDF decoder (z 256, 8×512, Replace skip at 4) and
    /// no break network. Use [`ShapeDecoderConfig::without_break`] for a baseline of any size.
    pub fn deepsdf() -> Self {
        Self {
            complete: DecoderConfig::plain(256, 512, 8).with_skip(4, SkipStyle::Replace),
            break_: None,
        }
    }

    /// A preset by name (see [`PRESET_NAMES`]); `None` for an unknown name.
    pub fn preset(name: &str) -> Option<Self> {
        match name {
            "paper" => Some(Self::paper()),
            "deepmend" => Some(Self::deepmend()),
            "deepmend-cpu" => Some(Self::deepmend_cpu()),
            "cpu" => Some(Self::cpu()),
            "cpu-192" => Some(Self::cpu_192()),
            "cpu-256" => Some(Self::cpu_256()),
            "cpu-wide" => Some(Self::cpu_wide()),
            "tiny" => Some(Self::tiny()),
            "deepsdf" => Some(Self::deepsdf()),
            _ => None,
        }
    }

    /// The same complete network without a break network: a DeepSDF-style baseline.
    pub fn without_break(mut self) -> Self {
        self.break_ = None;
        self
    }

    /// The same networks, both reading a Fourier encoding of `octaves` octaves.
    pub fn with_fourier_octaves(mut self, octaves: usize) -> Self {
        self.complete.fourier_octaves = octaves;
        if let Some(break_) = &mut self.break_ {
            break_.fourier_octaves = octaves;
        }
        self
    }

    /// Whether either network reads a Fourier encoding of the point.
    pub fn is_fourier_encoded(&self) -> bool {
        self.complete.fourier_octaves > 0
            || self.break_.as_ref().is_some_and(|g| g.fourier_octaves > 0)
    }

    /// Checks the sizes of both networks (see [`DecoderConfig::check_size`]).
    pub fn check_size(&self) -> Result<(), DecoderError> {
        self.complete.check_size()?;
        if let Some(break_) = &self.break_ {
            break_.check_size()?;
        }
        Ok(())
    }

    /// Checks both networks.
    pub fn validate(&self) -> Result<(), DecoderError> {
        self.complete.validate()?;
        if let Some(break_) = &self.break_ {
            break_.validate()?;
        }
        Ok(())
    }

    /// Latent size of g, 0 without a break network.
    pub fn break_latent_dim(&self) -> usize {
        self.break_.as_ref().map_or(0, |config| config.latent_dim)
    }

    /// Multiply-adds per point of one forward pass of both networks.
    pub fn multiply_adds_per_point(&self) -> usize {
        self.complete.multiply_adds_per_point()
            + self
                .break_
                .as_ref()
                .map_or(0, DecoderConfig::multiply_adds_per_point)
    }

    /// Trainable parameters of both networks.
    pub fn parameter_count(&self) -> usize {
        self.complete.parameter_count()
            + self
                .break_
                .as_ref()
                .map_or(0, DecoderConfig::parameter_count)
    }

    /// Builds both networks on `device` with weights drawn from `rng`.
    pub fn init(
        &self,
        device: &Device,
        rng: &mut ChaCha8Rng,
    ) -> Result<ShapeDecoder, DecoderError> {
        let complete = self.complete.init(device, rng)?;
        let break_ = match &self.break_ {
            Some(config) => Some(config.init(device, rng)?),
            None => None,
        };
        Ok(ShapeDecoder { complete, break_ })
    }
}

/// A dense layer `y = x·W + bias` with `W` stored `[inputs, outputs]`. With a gain it is
/// weight-normalised: `W = gain · v / ‖v‖`, the norm taken per output unit (column) of the stored
/// direction `v`; without one `W` is the stored weight itself.
#[derive(Module, Debug)]
pub struct Dense {
    /// The weight, or the direction v when weight-normalised, `[inputs, outputs]`.
    pub weight: Param<Tensor<2>>,
    /// Weight-norm gain g per output unit, `[outputs]`.
    pub gain: Option<Param<Tensor<1>>>,
    /// Bias per output unit, `[outputs]`.
    pub bias: Param<Tensor<1>>,
}

impl Dense {
    /// A layer from explicit values (row-major `[inputs, outputs]` weight).
    pub fn from_values(
        inputs: usize,
        outputs: usize,
        weight: Vec<f32>,
        gain: Option<Vec<f32>>,
        bias: Vec<f32>,
        device: &Device,
    ) -> Self {
        Self {
            weight: Param::from_data(TensorData::new(weight, [inputs, outputs]), device),
            gain: gain.map(|gain| Param::from_data(TensorData::new(gain, [outputs]), device)),
            bias: Param::from_data(TensorData::new(bias, [outputs]), device),
        }
    }

    fn init(
        inputs: usize,
        outputs: usize,
        weight_norm: bool,
        device: &Device,
        rng: &mut ChaCha8Rng,
    ) -> Self {
        let bound = 1.0 / (inputs as f32).sqrt();
        let weight: Vec<f32> = (0..inputs * outputs)
            .map(|_| rng.random_range(-bound..bound))
            .collect();
        let bias: Vec<f32> = (0..outputs)
            .map(|_| rng.random_range(-bound..bound))
            .collect();
        let gain = weight_norm.then(|| column_norms(&weight, inputs, outputs));
        Self::from_values(inputs, outputs, weight, gain, bias, device)
    }

    /// `[inputs, outputs]` of the layer.
    pub fn dims(&self) -> LayerDims {
        let [inputs, outputs] = self.weight.val().dims();
        LayerDims { inputs, outputs }
    }

    /// The weight the layer applies (`gain · v / ‖v‖` when weight-normalised).
    pub fn effective_weight(&self) -> Tensor<2> {
        let direction = self.weight.val();
        match &self.gain {
            None => direction,
            Some(gain) => {
                // A zero column would divide by zero; it can only arise from corrupt or degenerate
                // weights, and then a zero weight is the limit that keeps the output finite.
                let norm = direction
                    .clone()
                    .square()
                    .sum_dim(0)
                    .sqrt()
                    .clamp_min(1e-12);
                direction * (gain.val().unsqueeze_dim::<2>(0) / norm)
            }
        }
    }

    /// `x·W + bias` for `x` of shape `[rows, inputs]`.
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        x.matmul(self.effective_weight()) + self.bias.val().unsqueeze_dim::<2>(0)
    }
}

/// Euclidean norm of every column of a row-major `[rows, cols]` matrix.
fn column_norms(values: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    let mut sums = vec![0.0f64; cols];
    for row in values.chunks_exact(cols).take(rows) {
        for (sum, value) in sums.iter_mut().zip(row) {
            *sum += f64::from(*value) * f64::from(*value);
        }
    }
    sums.into_iter().map(|sum| sum.sqrt() as f32).collect()
}

/// One network (f or g): hidden layers and a linear output layer.
#[derive(Module, Debug)]
pub struct Decoder {
    /// Hidden layers in order.
    pub hidden: Vec<Dense>,
    /// The output layer (one logit).
    pub output: Dense,
    /// The architecture the layers were built from.
    #[module(skip)]
    pub config: DecoderConfig,
}

/// Where dropout masks come from: nowhere (inference) or a seeded generator (training).
pub enum DropoutMode<'a> {
    /// Dropout off.
    Off,
    /// Dropout on, masks drawn from this generator.
    On(&'a mut ChaCha8Rng),
}

impl Decoder {
    /// The raw output logit `[S, P]` for latents `[S, latent_dim]` and points `[S, P, 3]`.
    pub fn forward(
        &self,
        latent: Tensor<2>,
        xyz: Tensor<3>,
        dropout: &mut DropoutMode,
    ) -> Tensor<2> {
        let [shapes, points, _] = xyz.dims();
        let rows = shapes * points;
        let xyz_rows = xyz.reshape([rows, 3]);
        let latent_dim = self.config.latent_dim;
        // The Fourier encoding enters the first layer where a later layer's carried
        // activation would: the first rows of its weight.
        let mut hidden: Option<Tensor<2>> = (self.config.fourier_octaves > 0).then(|| {
            let features = (0..self.config.fourier_octaves).flat_map(|octave| {
                let scaled = xyz_rows.clone().mul_scalar(fourier_frequency(octave));
                [scaled.clone().sin(), scaled.cos()]
            });
            Tensor::cat(features.collect(), 1)
        });
        for (index, layer) in self.hidden.iter().enumerate() {
            let receives_input = index == 0 || self.config.skip_layer == Some(index);
            let pre_activation = if receives_input {
                // W splits into rows for the previous activation, for z and for xyz; the z part
                // is one product per shape, broadcast over that shape's points.
                let weight = layer.effective_weight();
                let [_, outputs] = weight.dims();
                let carried = hidden.as_ref().map_or(0, |h| h.dims()[1]);
                let from_latent = latent
                    .clone()
                    .matmul(weight.clone().narrow(0, carried, latent_dim));
                let from_xyz =
                    xyz_rows
                        .clone()
                        .matmul(weight.clone().narrow(0, carried + latent_dim, 3));
                let mut sum = from_xyz;
                if let Some(h) = hidden.take() {
                    sum = sum + h.matmul(weight.narrow(0, 0, carried));
                }
                let per_shape =
                    (from_latent + layer.bias.val().unsqueeze_dim::<2>(0)).unsqueeze_dim::<3>(1);
                (sum.reshape([shapes, points, outputs]) + per_shape).reshape([rows, outputs])
            } else {
                let h = hidden.take().unwrap_or_else(|| xyz_rows.clone());
                layer.forward(h)
            };
            let activated = activation::leaky_relu(pre_activation, LEAKY_SLOPE);
            hidden = Some(apply_dropout(activated, self.config.dropout, dropout));
        }
        let last = hidden.unwrap_or(xyz_rows);
        self.output.forward(last).reshape([shapes, points])
    }
}

/// Multiplies by an inverted-dropout mask (kept units scaled by 1/(1−p)) drawn on the host from
/// the seeded generator, so training is reproducible and needs no backend RNG.
fn apply_dropout(x: Tensor<2>, probability: f32, mode: &mut DropoutMode) -> Tensor<2> {
    let rng = match mode {
        DropoutMode::On(rng) if probability > 0.0 => rng,
        _ => return x,
    };
    let [rows, cols] = x.dims();
    let seed = rng.next_u64();
    let threshold = (f64::from(probability) * 4_294_967_296.0) as u64;
    let keep = 1.0 / (1.0 - probability);
    let mut mask = vec![0.0f32; rows * cols];
    mask.par_chunks_mut(DROPOUT_CHUNK)
        .enumerate()
        .for_each(|(chunk_index, chunk)| {
            let mut chunk_rng = ChaCha8Rng::seed_from_u64(seed);
            chunk_rng.set_stream(chunk_index as u64);
            for value in chunk {
                *value = if u64::from(chunk_rng.next_u32()) < threshold {
                    0.0
                } else {
                    keep
                };
            }
        });
    let device = x.device().without_autodiff();
    x * Tensor::<2>::from_data(TensorData::new(mask, [rows, cols]), &device)
}

/// Logits of a batch, each `[S, P]`. Positive means inside (C, resp. B).
#[derive(Debug, Clone)]
pub struct Logits {
    /// The complete logit c.
    pub complete: Tensor<2>,
    /// The break logit b; `None` without a break network.
    pub break_: Option<Tensor<2>>,
}

/// Which occupancy to evaluate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Part {
    /// o_C = σ(c).
    Complete,
    /// o_F = o_C·o_B.
    Fractured,
    /// o_R = o_C·(1 − o_B).
    Restoration,
    /// o_B = σ(b).
    Break,
}

/// The latent codes of one shape, on the host so they can cross threads and devices freely.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Latents {
    /// z_C, length `complete.latent_dim`.
    pub complete: Vec<f32>,
    /// z_B, length `break_.latent_dim` (empty without a break network).
    #[serde(rename = "break")]
    pub break_: Vec<f32>,
}

impl Latents {
    /// All-zero codes of the right sizes for `config`.
    pub fn zeros(config: &ShapeDecoderConfig) -> Self {
        Self {
            complete: vec![0.0; config.complete.latent_dim],
            break_: vec![0.0; config.break_latent_dim()],
        }
    }

    /// z_C followed by z_B in one vector: both codes as one group of host parameters.
    pub fn concatenated(&self) -> Vec<f32> {
        self.complete.iter().chain(&self.break_).copied().collect()
    }

    /// The inverse of [`Latents::concatenated`]: the first `complete_dim` values are z_C.
    pub fn from_concatenated(mut values: Vec<f32>, complete_dim: usize) -> Self {
        let break_ = values.split_off(complete_dim.min(values.len()));
        Self {
            complete: values,
            break_,
        }
    }

    /// Checks the code lengths against `config`.
    pub fn check(&self, config: &ShapeDecoderConfig) -> Result<(), DecoderError> {
        let expected = config.complete.latent_dim;
        if self.complete.len() != expected {
            return Err(DecoderError::LatentLength {
                network: "complete",
                expected,
                got: self.complete.len(),
            });
        }
        let expected = config.break_latent_dim();
        if self.break_.len() != expected {
            return Err(DecoderError::LatentLength {
                network: "break",
                expected,
                got: self.break_.len(),
            });
        }
        Ok(())
    }

    /// Both codes as `[1, dim]` tensors (the break code `None` when empty).
    pub fn to_tensors(&self, device: &Device) -> (Tensor<2>, Option<Tensor<2>>) {
        let complete = Tensor::<2>::from_data(
            TensorData::new(self.complete.clone(), [1, self.complete.len()]),
            device,
        );
        let break_ = (!self.break_.is_empty()).then(|| {
            Tensor::<2>::from_data(
                TensorData::new(self.break_.clone(), [1, self.break_.len()]),
                device,
            )
        });
        (complete, break_)
    }
}

/// Trainable latent codes, one row per shape: the auto-decoder's embedding tables during
/// training, a single row during a latent fit. A module, so optimizers treat codes like weights.
#[derive(Module, Debug)]
pub struct LatentCodes {
    /// z_C rows, `[shapes, complete latent_dim]`.
    pub complete: Param<Tensor<2>>,
    /// z_B rows, `[shapes, break latent_dim]`; `None` without a break network.
    pub break_: Option<Param<Tensor<2>>>,
}

impl LatentCodes {
    /// `rows` codes for `config` on `device`, every value drawn from `sample` (z_C rows first,
    /// then z_B rows, each row-major).
    pub fn init(
        config: &ShapeDecoderConfig,
        rows: usize,
        mut sample: impl FnMut() -> f32,
        device: &Device,
    ) -> Self {
        let mut table = |dim: usize| {
            let values: Vec<f32> = (0..rows * dim).map(|_| sample()).collect();
            Param::from_data(TensorData::new(values, [rows, dim]), device)
        };
        let complete = table(config.complete.latent_dim);
        let break_ = config.break_.as_ref().map(|b| table(b.latent_dim));
        Self { complete, break_ }
    }

    /// Codes from host rows (all of the same sizes), with optional parameter ids
    /// `[complete, break]` for a resumed optimizer.
    pub fn from_rows(rows: &[Latents], ids: Option<[u64; 2]>, device: &Device) -> Self {
        let complete_dim = rows.first().map_or(0, |r| r.complete.len());
        let break_dim = rows.first().map_or(0, |r| r.break_.len());
        let complete: Vec<f32> = rows
            .iter()
            .flat_map(|r| r.complete.iter().copied())
            .collect();
        let break_: Vec<f32> = rows.iter().flat_map(|r| r.break_.iter().copied()).collect();
        let table = |values: Vec<f32>, dim: usize, id: Option<u64>| {
            param_from(
                Tensor::<2>::from_data(TensorData::new(values, [rows.len(), dim]), device),
                id,
            )
        };
        Self {
            complete: table(complete, complete_dim, ids.map(|ids| ids[0])),
            break_: (break_dim > 0).then(|| table(break_, break_dim, ids.map(|ids| ids[1]))),
        }
    }

    /// Number of rows.
    pub fn rows(&self) -> usize {
        self.complete.val().dims()[0]
    }

    /// Parameter ids `[complete, break]` (break 0 when absent).
    pub fn param_ids(&self) -> [u64; 2] {
        [
            self.complete.id.val(),
            self.break_.as_ref().map_or(0, |b| b.id.val()),
        ]
    }

    /// The codes of the given rows, `[indices.len(), dim]` each (differentiable).
    pub fn select(&self, indices: &[usize]) -> (Tensor<2>, Option<Tensor<2>>) {
        let device = self.complete.val().device();
        let indices: Vec<i64> = indices.iter().map(|&i| i as i64).collect();
        let length = indices.len();
        let indices = Tensor::<1, Int>::from_data(TensorData::new(indices, [length]), &device);
        let complete = self.complete.val().select(0, indices.clone());
        let break_ = self.break_.as_ref().map(|b| b.val().select(0, indices));
        (complete, break_)
    }

    /// All codes, `[rows, dim]` each.
    pub fn tensors(&self) -> (Tensor<2>, Option<Tensor<2>>) {
        (self.complete.val(), self.break_.as_ref().map(|b| b.val()))
    }

    /// Scales every row whose Euclidean norm exceeds `max_norm` back onto that norm (the
    /// reference's embedding max-norm), outside the autodiff graph.
    pub fn clamp_norms(self, max_norm: f32) -> Self {
        let clamp = |param: Param<Tensor<2>>| {
            param.map(|codes| {
                let tracked = codes.is_require_grad();
                let plain = codes.inner();
                let norms = plain.clone().square().sum_dim(1).sqrt();
                let scale = norms.clamp_min(max_norm).recip().mul_scalar(max_norm);
                let clamped = Tensor::from_inner(plain * scale);
                if tracked {
                    clamped.require_grad()
                } else {
                    clamped
                }
            })
        };
        Self {
            complete: clamp(self.complete),
            break_: self.break_.map(clamp),
        }
    }

    /// All rows on the host.
    pub fn to_latents(&self) -> Vec<Latents> {
        let rows = self.rows();
        let complete = tensor_values(self.complete.val());
        let break_ = self
            .break_
            .as_ref()
            .map(|b| tensor_values(b.val()))
            .unwrap_or_default();
        let complete_dim = complete.len() / rows.max(1);
        let break_dim = break_.len() / rows.max(1);
        (0..rows)
            .map(|row| Latents {
                complete: complete[row * complete_dim..(row + 1) * complete_dim].to_vec(),
                break_: break_[row * break_dim..(row + 1) * break_dim].to_vec(),
            })
            .collect()
    }
}

/// A named weight tensor on the host, the unit of the model file and of checkpoints.
#[derive(Debug, Clone, PartialEq)]
pub struct NamedTensor {
    /// Dotted path, e.g. `complete.hidden.0.weight`.
    pub name: String,
    /// Dimensions.
    pub shape: Vec<usize>,
    /// Row-major values.
    pub values: Vec<f32>,
}

/// The model: f and (unless a DeepSDF baseline) g.
///
/// The break logit follows our sign: positive b = inside B (the reference uses t = −b). With
/// `leaky_output` the LeakyReLU acts on c for f and on t = −b for g, as in the reference.
#[derive(Module, Debug)]
pub struct ShapeDecoder {
    /// The complete-shape network f.
    pub complete: Decoder,
    /// The break network g.
    pub break_: Option<Decoder>,
}

impl ShapeDecoder {
    /// The architecture.
    pub fn config(&self) -> ShapeDecoderConfig {
        ShapeDecoderConfig {
            complete: self.complete.config.clone(),
            break_: self.break_.as_ref().map(|d| d.config.clone()),
        }
    }

    /// The device the weights live on.
    pub fn device(&self) -> Device {
        self.complete.output.bias.val().device()
    }

    /// Trainable parameters (equal to the configuration's count).
    pub fn parameter_count(&self) -> usize {
        self.num_params()
    }

    /// Logits for latents `[S, dim]` and points `[S, P, 3]`, dropout off.
    pub fn forward(&self, zc: Tensor<2>, zb: Option<Tensor<2>>, xyz: Tensor<3>) -> Logits {
        self.forward_with(zc, zb, xyz, &mut DropoutMode::Off)
    }

    /// Logits with dropout on, masks drawn from `rng` (training and test-time training).
    pub fn forward_train(
        &self,
        zc: Tensor<2>,
        zb: Option<Tensor<2>>,
        xyz: Tensor<3>,
        rng: &mut ChaCha8Rng,
    ) -> Logits {
        self.forward_with(zc, zb, xyz, &mut DropoutMode::On(rng))
    }

    /// Logits with the given dropout mode. A missing `zb` with a break network (or a break
    /// network missing) gives `break_: None`.
    pub fn forward_with(
        &self,
        zc: Tensor<2>,
        zb: Option<Tensor<2>>,
        xyz: Tensor<3>,
        dropout: &mut DropoutMode,
    ) -> Logits {
        let mut complete = self.complete.forward(zc, xyz.clone(), dropout);
        if self.complete.config.leaky_output {
            complete = activation::leaky_relu(complete, LEAKY_SLOPE);
        }
        let break_ = match (&self.break_, zb) {
            (Some(network), Some(zb)) => {
                let raw = network.forward(zb, xyz, dropout);
                Some(if network.config.leaky_output {
                    activation::leaky_relu(raw.neg(), LEAKY_SLOPE).neg()
                } else {
                    raw
                })
            }
            _ => None,
        };
        Logits { complete, break_ }
    }

    /// Occupancy of `part` at model-frame `points` for one shape's `latents`, in batches of
    /// [`OCCUPANCY_BATCH`], without autodiff and with dropout off.
    pub fn occupancy(
        &self,
        latents: &Latents,
        points: &[Vec3],
        part: Part,
    ) -> Result<Vec<f32>, DecoderError> {
        let config = self.config();
        latents.check(&config)?;
        if config.break_.is_none() && part != Part::Complete {
            return Err(DecoderError::NoBreakNetwork(part));
        }
        if let Some(index) = points.iter().position(|p| !p.is_finite()) {
            return Err(DecoderError::NonFinitePoint(index));
        }
        let model = self.valid();
        let device = model.device().without_autodiff();
        let (zc, zb) = latents.to_tensors(&device);
        let mut out = Vec::with_capacity(points.len());
        for chunk in points.chunks(OCCUPANCY_BATCH) {
            let flat: Vec<f32> = chunk.iter().flat_map(|p| p.to_array()).collect();
            let xyz = Tensor::<3>::from_data(TensorData::new(flat, [1, chunk.len(), 3]), &device);
            let logits = model.forward(zc.clone(), zb.clone(), xyz);
            let complete = activation::sigmoid(logits.complete);
            let values = match (part, logits.break_) {
                (Part::Complete, _) => complete,
                (Part::Break, Some(b)) => activation::sigmoid(b),
                (Part::Fractured, Some(b)) => complete * activation::sigmoid(b),
                (Part::Restoration, Some(b)) => complete * activation::sigmoid(b.neg()),
                (_, None) => return Err(DecoderError::NoBreakNetwork(part)),
            };
            out.extend(tensor_values(values));
        }
        Ok(out)
    }

    /// All weights as named host tensors, in a fixed order.
    pub fn named_tensors(&self) -> Vec<NamedTensor> {
        let mut out = Vec::new();
        push_decoder_tensors("complete", &self.complete, &mut out);
        if let Some(network) = &self.break_ {
            push_decoder_tensors("break", network, &mut out);
        }
        out
    }

    /// Parameter ids in the order of [`ShapeDecoder::named_tensors`] (optimizer states refer to
    /// parameters by id, so a resumed training must rebuild the model with the same ids).
    pub fn param_ids(&self) -> Vec<u64> {
        let mut out = Vec::new();
        for network in std::iter::once(&self.complete).chain(self.break_.as_ref()) {
            for layer in network
                .hidden
                .iter()
                .chain(std::iter::once(&network.output))
            {
                out.push(layer.weight.id.val());
                if let Some(gain) = &layer.gain {
                    out.push(gain.id.val());
                }
                out.push(layer.bias.id.val());
            }
        }
        out
    }

    /// The tensor names and shapes `config` needs, in the order of
    /// [`ShapeDecoder::named_tensors`].
    pub fn expected_tensors(config: &ShapeDecoderConfig) -> Vec<(String, Vec<usize>)> {
        let mut out = Vec::new();
        let networks = std::iter::once(("complete", &config.complete))
            .chain(config.break_.as_ref().map(|c| ("break", c)));
        for (prefix, network) in networks {
            let dims = network.layer_dims();
            let last = dims.len() - 1;
            for (index, d) in dims.iter().enumerate() {
                let layer = layer_name(prefix, index, last);
                out.push((format!("{layer}.weight"), vec![d.inputs, d.outputs]));
                if network.weight_norm && index != last {
                    out.push((format!("{layer}.gain"), vec![d.outputs]));
                }
                out.push((format!("{layer}.bias"), vec![d.outputs]));
            }
        }
        out
    }

    /// Rebuilds a model from named tensors, checking names, shapes and finiteness against
    /// `config`. `ids`, when given, are the parameter ids to use (see [`ShapeDecoder::param_ids`]).
    pub fn from_named_tensors(
        config: &ShapeDecoderConfig,
        tensors: &[NamedTensor],
        ids: Option<&[u64]>,
        device: &Device,
    ) -> Result<Self, DecoderError> {
        config.validate()?;
        let expected = Self::expected_tensors(config);
        if tensors.len() != expected.len() {
            return Err(DecoderError::WeightMismatch(format!(
                "{} tensors stored, the architecture has {}",
                tensors.len(),
                expected.len()
            )));
        }
        if let Some(ids) = ids
            && ids.len() != expected.len()
        {
            return Err(DecoderError::WeightMismatch(format!(
                "{} parameter ids for {} tensors",
                ids.len(),
                expected.len()
            )));
        }
        for (tensor, (name, shape)) in tensors.iter().zip(&expected) {
            if &tensor.name != name || &tensor.shape != shape {
                return Err(DecoderError::WeightMismatch(format!(
                    "found {} {:?} where {} {:?} belongs",
                    tensor.name, tensor.shape, name, shape
                )));
            }
            if tensor.values.len() != shape.iter().product::<usize>() {
                return Err(DecoderError::WeightMismatch(format!(
                    "{} holds {} values for shape {:?}",
                    tensor.name,
                    tensor.values.len(),
                    shape
                )));
            }
            if tensor.values.iter().any(|v| !v.is_finite()) {
                return Err(DecoderError::NonFiniteWeight(tensor.name.clone()));
            }
        }
        let mut next = 0usize;
        let mut take = || {
            let tensor = &tensors[next];
            let id = ids.map(|ids| ids[next]);
            next += 1;
            (tensor, id)
        };
        let mut build = |network: &DecoderConfig| -> Decoder {
            let layers = network.layer_dims().len();
            let mut dense = Vec::with_capacity(layers);
            for index in 0..layers {
                let (weight, weight_id) = take();
                let weight = Tensor::<2>::from_data(
                    TensorData::new(weight.values.clone(), [weight.shape[0], weight.shape[1]]),
                    device,
                );
                let gain = (network.weight_norm && index + 1 != layers).then(|| {
                    let (gain, id) = take();
                    param_from(vector_tensor(&gain.values, device), id)
                });
                let (bias, bias_id) = take();
                dense.push(Dense {
                    weight: param_from(weight, weight_id),
                    gain,
                    bias: param_from(vector_tensor(&bias.values, device), bias_id),
                });
            }
            let output = dense
                .pop()
                .expect("layer_dims always holds the output layer");
            Decoder {
                hidden: dense,
                output,
                config: network.clone(),
            }
        };
        let complete = build(&config.complete);
        let break_ = config.break_.as_ref().map(&mut build);
        Ok(Self { complete, break_ })
    }
}

fn vector_tensor(values: &[f32], device: &Device) -> Tensor<1> {
    Tensor::<1>::from_data(TensorData::new(values.to_vec(), [values.len()]), device)
}

/// A trainable parameter with a given id (or a fresh one).
fn param_from<const D: usize>(tensor: Tensor<D>, id: Option<u64>) -> Param<Tensor<D>> {
    match id {
        Some(id) => {
            let tensor = if tensor.is_autodiff() {
                tensor.require_grad()
            } else {
                tensor
            };
            Param::initialized(ParamId::from(id), tensor)
        }
        None => Param::from_tensor(tensor),
    }
}

fn layer_name(prefix: &str, index: usize, last: usize) -> String {
    if index == last {
        format!("{prefix}.output")
    } else {
        format!("{prefix}.hidden.{index}")
    }
}

fn push_decoder_tensors(prefix: &str, network: &Decoder, out: &mut Vec<NamedTensor>) {
    let last = network.hidden.len();
    for (index, layer) in network
        .hidden
        .iter()
        .chain(std::iter::once(&network.output))
        .enumerate()
    {
        let name = layer_name(prefix, index, last);
        let weight = layer.weight.val();
        out.push(NamedTensor {
            name: format!("{name}.weight"),
            shape: weight.dims().to_vec(),
            values: tensor_values(weight),
        });
        if let Some(gain) = &layer.gain {
            let gain = gain.val();
            out.push(NamedTensor {
                name: format!("{name}.gain"),
                shape: gain.dims().to_vec(),
                values: tensor_values(gain),
            });
        }
        let bias = layer.bias.val();
        out.push(NamedTensor {
            name: format!("{name}.bias"),
            shape: bias.dims().to_vec(),
            values: tensor_values(bias),
        });
    }
}

/// Reads a float tensor back to the host as f32 values.
///
/// # Panics
/// Only if the backend cannot read its own tensor, which is a backend failure, not bad input.
pub fn tensor_values<const D: usize>(tensor: Tensor<D>) -> Vec<f32> {
    tensor
        .try_into_vec_as::<f32>()
        .expect("the backend reads back its own float tensor")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn device() -> Device {
        Device::flex()
    }

    #[test]
    fn absurd_sizes_are_refused_before_anything_is_computed_from_them() {
        let mut config = ShapeDecoderConfig::tiny();
        config.complete.width = 1 << 40;
        config.complete.hidden_layers = 1 << 40;
        assert!(config.check_size().is_err());
        assert!(config.validate().is_err());
        let mut config = ShapeDecoderConfig::tiny();
        config.break_.as_mut().unwrap().latent_dim = MAX_LATENT_DIM + 1;
        assert!(matches!(
            config.validate(),
            Err(DecoderError::InvalidConfig(m)) if m.contains("limits")
        ));
        assert!(ShapeDecoderConfig::tiny().validate().is_ok());
        let too_many = ShapeDecoderConfig::tiny().with_fourier_octaves(MAX_FOURIER_OCTAVES + 1);
        assert!(too_many.validate().is_err());
    }

    #[test]
    fn a_fourier_encoding_widens_the_first_layer_only_and_old_headers_read_without_it() {
        let plain = ShapeDecoderConfig::cpu();
        let encoded = ShapeDecoderConfig::cpu().with_fourier_octaves(6);
        for (p, e) in [
            (&plain.complete, &encoded.complete),
            (
                plain.break_.as_ref().unwrap(),
                encoded.break_.as_ref().unwrap(),
            ),
        ] {
            let (p_dims, e_dims) = (p.layer_dims(), e.layer_dims());
            assert_eq!(e_dims[0].inputs, p_dims[0].inputs + 36);
            assert_eq!(e_dims[1..], p_dims[1..]);
            assert_eq!(
                e.multiply_adds_per_point(),
                p.multiply_adds_per_point() + 36 * p_dims[0].outputs
            );
        }
        // A configuration without an encoding serialises as before, so older files read
        // unchanged and an unencoded file is byte-identical to one written before the field.
        let json = serde_json::to_string(&plain).unwrap();
        assert!(!json.contains("fourier"), "{json}");
        let back: ShapeDecoderConfig = serde_json::from_str(&json).unwrap();
        assert_eq!(back, plain);
        let json = serde_json::to_string(&encoded).unwrap();
        assert!(json.contains("\"fourier_octaves\":6"), "{json}");
        assert!(fourier_octave_weights(4, 1.0).is_empty());
        assert!(fourier_octave_weights(0, 0.5).is_empty());
        assert_eq!(fourier_octave_weights(2, 0.0), vec![0.0, 0.0]);
        assert_eq!(fourier_octave_weights(2, f32::NAN), vec![0.0, 0.0]);
        let quarter = fourier_octave_weights(4, 0.375);
        assert_eq!((quarter[0], quarter[2], quarter[3]), (1.0, 0.0, 0.0));
        assert!((quarter[1] - 0.5).abs() < 1e-6);
        let mut features = vec![0.0; 12];
        fourier_features(2, &[0.25, -0.5, 0.0], &mut features);
        let close = |a: f32, b: f32| (a - b).abs() < 1e-6;
        assert!(close(features[0], (0.25 * std::f32::consts::PI).sin()));
        assert!(close(features[4], (-0.5 * std::f32::consts::PI).cos()));
        assert!(close(
            features[7],
            (-0.5 * 2.0 * std::f32::consts::PI).sin()
        ));
    }

    #[test]
    fn paper_and_deepmend_parameter_counts_match_the_reference() {
        let paper = ShapeDecoderConfig::paper();
        assert_eq!(paper.complete.parameter_count(), 2_048_507);
        assert_eq!(paper.break_.as_ref().unwrap().parameter_count(), 1_158_145);
        assert_eq!(paper.parameter_count(), 3_206_652);
        assert_eq!(paper.complete.layer_dims()[4].inputs, 712);
        let deepmend = ShapeDecoderConfig::deepmend();
        assert_eq!(deepmend.complete.parameter_count(), 1_843_451);
        assert_eq!(
            deepmend.break_.as_ref().unwrap().parameter_count(),
            1_088_513
        );
        assert_eq!(deepmend.parameter_count(), 2_931_964);
        assert_eq!(deepmend.complete.layer_dims()[3].outputs, 381);
        assert_eq!(deepmend.complete.layer_dims()[4].inputs, 512);
        let small = ShapeDecoderConfig::deepmend_cpu();
        assert_eq!(small.parameter_count(), 138_634);
        assert_eq!(small.complete.layer_dims()[1].outputs, 47);
        assert_eq!(ShapeDecoderConfig::cpu().parameter_count(), 138_236);
        let cpu_192 = ShapeDecoderConfig::cpu_192();
        assert_eq!(cpu_192.complete.parameter_count(), 186_683);
        assert_eq!(cpu_192.break_.as_ref().unwrap().parameter_count(), 119_041);
        assert_eq!(cpu_192.parameter_count(), 305_724);
        assert_eq!(ShapeDecoderConfig::cpu_256().parameter_count(), 538_748);
    }

    #[test]
    fn built_networks_have_the_configured_parameter_count() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        // Every preset but the paper's, whose counts the reference test above asserts.
        for name in PRESET_NAMES.into_iter().filter(|&name| name != "paper") {
            let config = ShapeDecoderConfig::preset(name).unwrap();
            let model = config.init(&device(), &mut rng).unwrap();
            assert_eq!(model.parameter_count(), config.parameter_count(), "{name}");
            let stored: usize = model.named_tensors().iter().map(|t| t.values.len()).sum();
            assert_eq!(stored, config.parameter_count(), "{name}");
        }
    }

    #[test]
    fn invalid_layouts_are_rejected() {
        let mut config = DecoderConfig::plain(8, 32, 4).with_skip(4, SkipStyle::Replace);
        assert!(config.validate().is_err());
        config.skip_layer = Some(0);
        assert!(config.validate().is_err());
        let narrow = DecoderConfig::plain(40, 32, 4).with_skip(2, SkipStyle::Replace);
        assert!(narrow.validate().is_err());
        assert!(
            DecoderConfig::plain(8, 32, 4)
                .with_dropout(1.0)
                .validate()
                .is_err()
        );
        assert!(DecoderConfig::plain(0, 32, 4).validate().is_err());
    }

    #[test]
    fn weight_norm_equals_a_plain_linear_with_the_effective_weight() {
        let device = device();
        let (inputs, outputs) = (5, 4);
        let direction: Vec<f32> = (0..inputs * outputs)
            .map(|i| ((i * 7 % 11) as f32 - 5.0) * 0.3)
            .collect();
        let gain = vec![0.5, 2.0, -1.0, 3.0];
        let bias = vec![0.1, -0.2, 0.3, 0.0];
        let normalised = Dense::from_values(
            inputs,
            outputs,
            direction.clone(),
            Some(gain.clone()),
            bias.clone(),
            &device,
        );
        // The effective weight computed by hand: each column scaled to norm |gain|.
        let norms = column_norms(&direction, inputs, outputs);
        let effective: Vec<f32> = direction
            .iter()
            .enumerate()
            .map(|(i, v)| v * gain[i % outputs] / norms[i % outputs])
            .collect();
        let plain = Dense::from_values(inputs, outputs, effective.clone(), None, bias, &device);
        let x: Vec<f32> = (0..3 * inputs).map(|i| (i as f32 * 0.37).sin()).collect();
        let x = Tensor::<2>::from_data(TensorData::new(x, [3, inputs]), &device);
        let a = tensor_values(normalised.forward(x.clone()));
        let b = tensor_values(plain.forward(x));
        for (a, b) in a.iter().zip(&b) {
            assert!((a - b).abs() < 1e-5, "{a} vs {b}");
        }
        let w = tensor_values(normalised.effective_weight());
        for (a, b) in w.iter().zip(&effective) {
            assert!((a - b).abs() < 1e-5);
        }
    }

    /// The split evaluation of the input layers must equal the textbook network that
    /// concatenates `[z, xyz]` to every point.
    #[test]
    fn grouped_forward_equals_per_point_concatenation() {
        let device = device();
        let layouts = [SkipStyle::Replace, SkipStyle::Concat]
            .into_iter()
            .flat_map(|style| [(style, 0), (style, 2)]);
        for (style, octaves) in layouts {
            let config = DecoderConfig::plain(4, 16, 4)
                .with_skip(2, style)
                .with_fourier_octaves(octaves);
            let mut rng = ChaCha8Rng::seed_from_u64(3);
            let net = config.init(&device, &mut rng).unwrap();
            let (shapes, points) = (2, 5);
            let z: Vec<f32> = (0..shapes * 4).map(|i| (i as f32 * 0.71).cos()).collect();
            let xyz: Vec<f32> = (0..shapes * points * 3)
                .map(|i| (i as f32 * 0.13).sin() * 0.5)
                .collect();
            let got = tensor_values(net.forward(
                Tensor::<2>::from_data(TensorData::new(z.clone(), [shapes, 4]), &device),
                Tensor::<3>::from_data(TensorData::new(xyz.clone(), [shapes, points, 3]), &device),
                &mut DropoutMode::Off,
            ));
            // Per-point reference on the host.
            let layers: Vec<(Vec<f32>, Vec<f32>, LayerDims)> = net
                .hidden
                .iter()
                .chain(std::iter::once(&net.output))
                .map(|l| {
                    (
                        tensor_values(l.effective_weight()),
                        tensor_values(l.bias.val()),
                        l.dims(),
                    )
                })
                .collect();
            for s in 0..shapes {
                for p in 0..points {
                    let mut input: Vec<f32> = z[s * 4..s * 4 + 4].to_vec();
                    let base = (s * points + p) * 3;
                    let point = &xyz[base..base + 3];
                    input.extend_from_slice(point);
                    // The first layer reads the encoding first: sin then cos per octave.
                    let mut h: Vec<f32> = (0..octaves)
                        .flat_map(|k| {
                            let frequency = std::f32::consts::PI * (1 << k) as f32;
                            let sines = point.iter().map(move |x| (x * frequency).sin());
                            sines.chain(point.iter().map(move |x| (x * frequency).cos()))
                        })
                        .collect();
                    h.extend_from_slice(&input);
                    for (index, (w, b, d)) in layers.iter().enumerate() {
                        if config.skip_layer == Some(index) {
                            h.extend_from_slice(&input);
                        }
                        assert_eq!(h.len(), d.inputs);
                        let mut next = b.clone();
                        for (i, hv) in h.iter().enumerate() {
                            for (o, nv) in next.iter_mut().enumerate() {
                                *nv += hv * w[i * d.outputs + o];
                            }
                        }
                        if index + 1 < layers.len() {
                            for v in &mut next {
                                if *v < 0.0 {
                                    *v *= LEAKY_SLOPE as f32;
                                }
                            }
                        }
                        h = next;
                    }
                    let g = got[s * points + p];
                    assert!(
                        (g - h[0]).abs() < 1e-4,
                        "{style:?}, {octaves} octaves: {g} vs {}",
                        h[0]
                    );
                }
            }
        }
    }

    #[test]
    fn dropout_masks_are_seeded_and_scaled() {
        let device = device();
        let x = Tensor::<2>::ones([64, 256], &device);
        let mut a = ChaCha8Rng::seed_from_u64(9);
        let mut b = ChaCha8Rng::seed_from_u64(9);
        let first = tensor_values(apply_dropout(x.clone(), 0.25, &mut DropoutMode::On(&mut a)));
        let second = tensor_values(apply_dropout(x.clone(), 0.25, &mut DropoutMode::On(&mut b)));
        assert_eq!(first, second);
        let dropped = first.iter().filter(|v| **v == 0.0).count() as f32 / first.len() as f32;
        assert!((dropped - 0.25).abs() < 0.02, "dropped share {dropped}");
        let kept = first.iter().find(|v| **v != 0.0).copied().unwrap();
        assert!((kept - 1.0 / 0.75).abs() < 1e-6);
        let off = tensor_values(apply_dropout(x, 0.25, &mut DropoutMode::Off));
        assert!(off.iter().all(|v| *v == 1.0));
    }

    #[test]
    fn occupancies_combine_the_two_networks() {
        let device = device();
        let config = ShapeDecoderConfig::tiny();
        let model = config
            .init(&device, &mut ChaCha8Rng::seed_from_u64(5))
            .unwrap();
        let latents = Latents {
            complete: (0..8).map(|i| i as f32 * 0.1).collect(),
            break_: (0..8).map(|i| -(i as f32) * 0.1).collect(),
        };
        let points: Vec<Vec3> = (0..50)
            .map(|i| Vec3::new(i as f32 * 0.02 - 0.5, 0.1, -0.2))
            .collect();
        let c = model.occupancy(&latents, &points, Part::Complete).unwrap();
        let b = model.occupancy(&latents, &points, Part::Break).unwrap();
        let f = model.occupancy(&latents, &points, Part::Fractured).unwrap();
        let r = model
            .occupancy(&latents, &points, Part::Restoration)
            .unwrap();
        for i in 0..points.len() {
            assert!((f[i] - c[i] * b[i]).abs() < 1e-6);
            assert!((r[i] - c[i] * (1.0 - b[i])).abs() < 1e-6);
            assert!((f[i] + r[i] - c[i]).abs() < 1e-6);
        }
        let short = Latents {
            complete: vec![0.0; 7],
            break_: vec![0.0; 8],
        };
        assert!(model.occupancy(&short, &points, Part::Complete).is_err());
        let baseline = ShapeDecoderConfig::tiny()
            .without_break()
            .init(&device, &mut ChaCha8Rng::seed_from_u64(5))
            .unwrap();
        let only_c = Latents {
            complete: vec![0.0; 8],
            break_: Vec::new(),
        };
        assert!(baseline.occupancy(&only_c, &points, Part::Complete).is_ok());
        assert!(matches!(
            baseline.occupancy(&only_c, &points, Part::Restoration),
            Err(DecoderError::NoBreakNetwork(Part::Restoration))
        ));
        let bad = [Vec3::new(f32::NAN, 0.0, 0.0)];
        assert!(model.occupancy(&latents, &bad, Part::Complete).is_err());
    }

    #[test]
    fn named_tensors_round_trip_and_reject_mismatches() {
        let device = device();
        let config = ShapeDecoderConfig::tiny();
        let model = config
            .init(&device, &mut ChaCha8Rng::seed_from_u64(2))
            .unwrap();
        let tensors = model.named_tensors();
        let rebuilt = ShapeDecoder::from_named_tensors(&config, &tensors, None, &device).unwrap();
        assert_eq!(rebuilt.named_tensors(), tensors);
        let ids = model.param_ids();
        let with_ids =
            ShapeDecoder::from_named_tensors(&config, &tensors, Some(&ids), &device).unwrap();
        assert_eq!(with_ids.param_ids(), ids);
        let mut wrong = tensors.clone();
        wrong[0].shape = vec![wrong[0].shape[1], wrong[0].shape[0]];
        assert!(ShapeDecoder::from_named_tensors(&config, &wrong, None, &device).is_err());
        let other = ShapeDecoderConfig::tiny().without_break();
        assert!(ShapeDecoder::from_named_tensors(&other, &tensors, None, &device).is_err());
        let mut nan = tensors;
        nan[3].values[0] = f32::NAN;
        assert!(matches!(
            ShapeDecoder::from_named_tensors(&config, &nan, None, &device),
            Err(DecoderError::NonFiniteWeight(_))
        ));
    }

    #[test]
    fn shape_decoder_is_send_and_sync() {
        fn assert_send_sync<T: Send + Sync>() {}
        assert_send_sync::<ShapeDecoder>();
    }
}
