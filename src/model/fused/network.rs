//! Forward and backward of one decoder network (f or g) on host buffers.
//!
//! The forward pass runs each chunk of rows through every layer on one worker: per layer one
//! GEMM over the carried activation and one fused pass (`elementwise.rs`) that adds the bias
//! (or, for a layer that reads the input, the per-shape latent term and the three xyz columns),
//! applies the LeakyReLU and the dropout mask. The backward pass runs each block of chunks back
//! through every layer on one worker: per chunk a GEMM gives the gradient of the carried
//! activation and one fused pass turns it into the gradient of that layer's pre-activation
//! while it sums the rows (bias and latent gradients); per block the weight gradients' partial
//! products are formed while the block's rows are in cache.
//!
//! Row work is split into [`RowChunk`]s of at most [`ROW_CHUNK`] rows that never cross a shape;
//! every sum over rows adds per-chunk partial sums in chunk order, so results do not depend on
//! how rayon schedules the chunks or on the number of threads.

use rand::{RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use super::elementwise::{
    Dropout, RowTerm, activation_backward, dot_rows, finish_rows, outer_rows,
};
use super::matmul::{MatMut, MatRef, ROW_BLOCK, matmul};
use crate::model::decoder::{LEAKY_SLOPE, fourier_features};

/// Rows per chunk of the row passes: each chunk's GEMM and elementwise pass run back to back on
/// one worker while its rows are in cache; 256 gives two threads 16 chunks at the 4096 points of
/// a restore step (128 was no faster in `shapemend bench decoder`, README.md, Performance).
pub(super) const ROW_CHUNK: usize = 256;

/// Points per block of the Fourier encoding: enough sines per task to outweigh rayon's
/// scheduling, and 16 tasks for a 64k-point training step.
const ENCODE_BLOCK: usize = 4096;

/// Dropout masks are drawn in chunks of this many values, each from its own ChaCha stream: the
/// same scheme and size as the burn path (`model::decoder`), so both draw identical masks from
/// the same generator state.
pub(super) const DROPOUT_CHUNK: usize = 16_384;

const SLOPE: f32 = LEAKY_SLOPE as f32;

/// A run of consecutive rows of one shape.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct RowChunk {
    pub start: usize,
    pub len: usize,
    pub shape: usize,
}

/// The chunks of `shapes × points` rows (shape-major).
pub(super) fn row_chunks(shapes: usize, points: usize) -> Vec<RowChunk> {
    let mut chunks = Vec::with_capacity(shapes * points.div_ceil(ROW_CHUNK));
    for shape in 0..shapes {
        let mut start = 0;
        while start < points {
            let len = ROW_CHUNK.min(points - start);
            chunks.push(RowChunk {
                start: shape * points + start,
                len,
                shape,
            });
            start += len;
        }
    }
    chunks
}

/// Where a layer's tensors are in the flat parameter vector.
#[derive(Debug, Clone)]
pub(super) struct LayerPlan {
    pub inputs: usize,
    pub outputs: usize,
    /// Width of the previous activation within the input: all inputs for a plain layer, the
    /// inputs before `[z, xyz]` for the skip layer; for layer 0 the width of the point's Fourier
    /// encoding (0 without one), which stands where a carried activation would.
    pub carried: usize,
    /// The layer also reads `[z, xyz]` (layer 0 and the skip layer).
    pub receives_input: bool,
    /// Offset of the weight (direction v when weight-normalised), `[inputs, outputs]`.
    pub weight: usize,
    /// Offset of the weight-norm gain, `[outputs]`.
    pub gain: Option<usize>,
    /// Offset of the bias, `[outputs]`.
    pub bias: usize,
}

/// The layout of one network.
#[derive(Debug, Clone)]
pub(super) struct NetworkPlan {
    pub latent_dim: usize,
    /// Octaves of the Fourier encoding the first layer reads (0: none).
    pub fourier_octaves: usize,
    /// Weights of those octaves while training opens the encoding coarse to fine
    /// ([`fourier_octave_weights`]); empty: every octave at full weight, as the model describes.
    pub octave_weights: Vec<f32>,
    pub hidden: Vec<LayerPlan>,
    pub output: LayerPlan,
    pub dropout: f32,
    pub leaky_output: bool,
    /// The output LeakyReLU acts on the negated logit (g, whose reference sign is t = −b).
    pub negated_output: bool,
}

impl NetworkPlan {
    /// The Fourier features of the points `xyz` into `out` (emptied without an encoding), in
    /// blocks of points across the rayon pool: each feature is a function of its point alone,
    /// so the result is the same for any number of threads.
    pub fn encode(&self, xyz: &[f32], out: &mut Vec<f32>) {
        let per_point = 6 * self.fourier_octaves;
        out.clear();
        out.resize(xyz.len() / 3 * per_point, 0.0);
        if per_point == 0 {
            return;
        }
        out.par_chunks_mut(ENCODE_BLOCK * per_point)
            .zip(xyz.par_chunks(ENCODE_BLOCK * 3))
            .for_each(|(features, points)| {
                fourier_features(self.fourier_octaves, points, features);
                if !self.octave_weights.is_empty() {
                    for point in features.chunks_exact_mut(per_point) {
                        for (octave, weight) in point.chunks_exact_mut(6).zip(&self.octave_weights)
                        {
                            octave.iter_mut().for_each(|v| *v *= weight);
                        }
                    }
                }
            });
    }

    /// The widest hidden layer output.
    pub fn max_width(&self) -> usize {
        self.hidden.iter().map(|l| l.outputs).max().unwrap_or(0)
    }

    /// The logit from the output layer's result `raw` (bias included): the optional output
    /// LeakyReLU, on the negated value for g.
    pub fn output_logit(&self, raw: f32) -> f32 {
        match (self.leaky_output, self.negated_output) {
            (false, _) => raw,
            (true, false) => leaky(raw),
            (true, true) => -leaky(-raw),
        }
    }
}

/// The weight a layer applies and, when weight-normalised, the per-column norms of v.
#[derive(Debug, Clone, Default)]
pub(super) struct EffectiveLayer {
    pub weight: Vec<f32>,
    /// `max(‖v_col‖, 1e-12)` and whether the clamp acted, per output unit.
    pub norms: Option<Vec<(f32, bool)>>,
}

/// Smallest column norm used in weight normalisation (the burn path clamps the same way).
const NORM_FLOOR: f32 = 1e-12;

/// Sets `effective` to `W = gain · v / ‖v‖` (per column) or to the stored weight, reusing its
/// buffers.
pub(super) fn refresh_effective_layer(
    layer: &LayerPlan,
    params: &[f32],
    effective: &mut EffectiveLayer,
) {
    let (rows, cols) = (layer.inputs, layer.outputs);
    let v = &params[layer.weight..layer.weight + rows * cols];
    effective.weight.clear();
    let Some(gain_at) = layer.gain else {
        effective.weight.extend_from_slice(v);
        effective.norms = None;
        return;
    };
    let gain = &params[gain_at..gain_at + cols];
    let mut sums = vec![0.0f64; cols];
    for row in v.chunks_exact(cols) {
        for (sum, x) in sums.iter_mut().zip(row) {
            *sum += f64::from(*x) * f64::from(*x);
        }
    }
    let norms = effective.norms.get_or_insert_with(Vec::new);
    norms.clear();
    norms.extend(sums.iter().map(|s| {
        let norm = s.sqrt() as f32;
        if norm < NORM_FLOOR {
            (NORM_FLOOR, true)
        } else {
            (norm, false)
        }
    }));
    let scale: Vec<f32> = gain
        .iter()
        .zip(norms.iter())
        .map(|(g, (n, _))| g / n)
        .collect();
    for row in v.chunks_exact(cols) {
        effective
            .weight
            .extend(row.iter().zip(&scale).map(|(x, s)| x * s));
    }
}

/// What a forward pass keeps for the backward pass.
#[derive(Debug, Default)]
pub(super) struct NetworkBuffers {
    /// The points' Fourier features, `[rows, layer 0's carried]` (empty without an encoding).
    pub features: Vec<f32>,
    /// Output of every hidden layer after activation and dropout, `[rows, outputs]`.
    pub activations: Vec<Vec<f32>>,
    /// Dropout keep flags per hidden layer (empty when dropout was off).
    pub masks: Vec<Vec<u8>>,
    /// Per-shape `z·W_z + bias` of the layers that read the input, `[shapes, outputs]`.
    pub shape_terms: Vec<Vec<f32>>,
    /// The output layer's result before the optional output LeakyReLU.
    pub raw: Vec<f32>,
    /// The logit.
    pub logits: Vec<f32>,
    /// Whether `masks` hold the masks of the last forward pass.
    pub dropout_active: bool,
}

/// The inputs of a forward pass shared by both networks.
pub(super) struct Rows<'a> {
    pub shapes: usize,
    pub rows: usize,
    pub xyz: &'a [f32],
    pub chunks: &'a [RowChunk],
    pub threads: usize,
}

/// Splits a row-major `[rows, cols]` buffer into the mutable row ranges of `chunks`.
fn split_chunks<'a, T>(data: &'a mut [T], chunks: &[RowChunk], cols: usize) -> Vec<&'a mut [T]> {
    let mut out = Vec::with_capacity(chunks.len());
    let mut rest = data;
    let mut at = 0;
    for chunk in chunks {
        debug_assert_eq!(chunk.start, at);
        let (head, tail) = rest.split_at_mut(chunk.len * cols);
        out.push(head);
        rest = tail;
        at += chunk.len;
    }
    out
}

/// Draws an inverted-dropout keep mask exactly as the burn path does: one seed from `rng`, then
/// chunks of [`DROPOUT_CHUNK`] values, chunk `i` from stream `i` of that seed.
fn draw_mask(mask: &mut [u8], probability: f32, rng: &mut ChaCha8Rng) {
    let seed = rng.next_u64();
    let threshold = (f64::from(probability) * 4_294_967_296.0) as u64;
    mask.par_chunks_mut(DROPOUT_CHUNK)
        .enumerate()
        .for_each(|(chunk_index, chunk)| {
            let mut chunk_rng = ChaCha8Rng::seed_from_u64(seed);
            chunk_rng.set_stream(chunk_index as u64);
            for keep in chunk {
                *keep = u8::from(u64::from(chunk_rng.next_u32()) >= threshold);
            }
        });
}

/// Rows per block of [`forward_logits`]: a block's two activation buffers (block × widest layer)
/// stay in one core's L2 cache through every layer (chosen with `shapemend bench decoder`:
/// 128 was slower, 512 no faster; README.md, Performance).
pub(super) const INFERENCE_BLOCK: usize = 256;

/// One worker's activation buffers in [`forward_logits`].
#[derive(Default)]
struct BlockBuffers {
    features: Vec<f32>,
    current: Vec<f32>,
    next: Vec<f32>,
}

/// Logits of one network for one shape's `latent` at the points `xyz` (3 floats each), dropout
/// off, into `logits` (one per point). Unlike [`forward`] it keeps no activation for a backward
/// pass: each block of [`INFERENCE_BLOCK`] points runs through every layer while its
/// activations are in cache, and blocks run in parallel on the current rayon pool. The result
/// does not depend on the thread count (a block is computed the same way on any worker).
pub(super) fn forward_logits(
    plan: &NetworkPlan,
    params: &[f32],
    effective: &[EffectiveLayer],
    latent: &[f32],
    xyz: &[f32],
    logits: &mut [f32],
) {
    assert_eq!(xyz.len(), 3 * logits.len(), "three coordinates per logit");
    assert_eq!(latent.len(), plan.latent_dim, "one shape's latent code");
    let ld = plan.latent_dim;
    // z·W_z + bias of the layers that read the input: the same for every point of the shape.
    let terms: Vec<Option<Vec<f32>>> = plan
        .hidden
        .iter()
        .enumerate()
        .map(|(index, layer)| {
            layer.receives_input.then(|| {
                let out = layer.outputs;
                let weight = &effective[index].weight;
                let mut term = params[layer.bias..layer.bias + out].to_vec();
                for (j, &z) in latent.iter().enumerate() {
                    let row = &weight[(layer.carried + j) * out..(layer.carried + j + 1) * out];
                    for (t, w) in term.iter_mut().zip(row) {
                        *t += z * w;
                    }
                }
                term
            })
        })
        .collect();
    let output = &plan.output;
    let output_weight = &effective[plan.hidden.len()].weight;
    let output_bias = params[output.bias];
    logits
        .par_chunks_mut(INFERENCE_BLOCK)
        .zip(xyz.par_chunks(3 * INFERENCE_BLOCK))
        .for_each_init(
            BlockBuffers::default,
            |buffers, (block_logits, block_xyz)| {
                let rows = block_logits.len();
                let BlockBuffers {
                    features,
                    current,
                    next,
                } = buffers;
                plan.encode(block_xyz, features);
                for (index, layer) in plan.hidden.iter().enumerate() {
                    let out = layer.outputs;
                    let weight = &effective[index].weight;
                    next.clear();
                    next.resize(rows * out, 0.0);
                    if layer.carried > 0 {
                        let previous = if index == 0 { &*features } else { &*current };
                        matmul(
                            MatMut::row_major(next, rows, out),
                            MatRef::row_major(previous, rows, layer.carried),
                            MatRef::row_major(weight, layer.inputs, out).rows(0, layer.carried),
                            false,
                            1,
                        );
                    }
                    let term = match &terms[index] {
                        Some(base) => {
                            let at = (layer.carried + ld) * out;
                            RowTerm::Input {
                                base,
                                xyz: block_xyz,
                                weights: &weight[at..at + 3 * out],
                                carried: layer.carried > 0,
                            }
                        }
                        None => RowTerm::Bias(&params[layer.bias..layer.bias + out]),
                    };
                    finish_rows(next, out, term, None);
                    std::mem::swap(current, next);
                }
                dot_rows(block_logits, current, output_weight, output_bias);
                for logit in block_logits.iter_mut() {
                    *logit = plan.output_logit(*logit);
                }
            },
        );
}

/// Runs one network forward; `dropout` draws masks when given and the network has dropout.
///
/// Each chunk of rows runs through every layer on one worker while its activations are in that
/// core's cache (as [`forward_logits`] does), writing every layer's output for the backward
/// pass; the per-shape terms and the dropout masks are formed first, layer by layer, in the
/// burn path's order of draws.
pub(super) fn forward(
    plan: &NetworkPlan,
    params: &[f32],
    effective: &[EffectiveLayer],
    latents: &[f32],
    input: &Rows<'_>,
    buffers: &mut NetworkBuffers,
    mut dropout: Option<&mut ChaCha8Rng>,
) {
    let rows = input.rows;
    let layers = plan.hidden.len();
    buffers.activations.resize_with(layers, Vec::new);
    buffers.masks.resize_with(layers, Vec::new);
    buffers.shape_terms.resize_with(layers, Vec::new);
    let dropout_on = plan.dropout > 0.0 && dropout.is_some();
    buffers.dropout_active = dropout_on;
    let keep_scale = 1.0 / (1.0 - plan.dropout);
    let ld = plan.latent_dim;
    plan.encode(input.xyz, &mut buffers.features);

    for (index, layer) in plan.hidden.iter().enumerate() {
        let out = layer.outputs;
        buffers.activations[index].resize(rows * out, 0.0);
        if layer.receives_input {
            let weights = MatRef::row_major(&effective[index].weight, layer.inputs, out);
            let bias = &params[layer.bias..layer.bias + out];
            let term = &mut buffers.shape_terms[index];
            term.resize(input.shapes * out, 0.0);
            matmul(
                MatMut::row_major(term, input.shapes, out),
                MatRef::row_major(latents, input.shapes, ld),
                weights.rows(layer.carried, ld),
                false,
                input.threads,
            );
            for row in term.chunks_exact_mut(out) {
                for (t, b) in row.iter_mut().zip(bias) {
                    *t += b;
                }
            }
        }
        if dropout_on {
            let mask = &mut buffers.masks[index];
            mask.resize(rows * out, 0);
            if let Some(rng) = dropout.as_deref_mut() {
                draw_mask(mask, plan.dropout, rng);
            }
        }
    }
    buffers.raw.resize(rows, 0.0);
    buffers.logits.resize(rows, 0.0);

    let NetworkBuffers {
        features,
        activations,
        masks,
        shape_terms,
        raw,
        logits,
        ..
    } = buffers;
    let features = &features[..];
    let mut chunk_activations: Vec<Vec<&mut [f32]>> = input
        .chunks
        .iter()
        .map(|_| Vec::with_capacity(layers))
        .collect();
    for (activation, layer) in activations.iter_mut().zip(&plan.hidden) {
        let parts = split_chunks(activation, input.chunks, layer.outputs);
        for (slot, part) in chunk_activations.iter_mut().zip(parts) {
            slot.push(part);
        }
    }
    let masks = dropout_on.then_some(&masks[..]);
    let shape_terms = &shape_terms[..];
    let output_weight = &effective[layers].weight;
    let output_bias = params[plan.output.bias];
    chunk_activations
        .into_par_iter()
        .zip(split_chunks(raw, input.chunks, 1))
        .zip(split_chunks(logits, input.chunks, 1))
        .zip(input.chunks.par_iter())
        .for_each(|(((mut outputs, raw), logits), chunk)| {
            for (index, layer) in plan.hidden.iter().enumerate() {
                let out = layer.outputs;
                let weight = &effective[index].weight;
                let (done, rest) = outputs.split_at_mut(index);
                let h_rows = &mut *rest[0];
                let carried = layer.carried;
                if carried > 0 {
                    let previous = if index == 0 {
                        &features[chunk.start * carried..(chunk.start + chunk.len) * carried]
                    } else {
                        &*done[index - 1]
                    };
                    matmul(
                        MatMut::row_major(h_rows, chunk.len, out),
                        MatRef::row_major(previous, chunk.len, carried),
                        MatRef::row_major(weight, layer.inputs, out).rows(0, carried),
                        false,
                        1,
                    );
                }
                let term = if layer.receives_input {
                    let at = (carried + ld) * out;
                    RowTerm::Input {
                        base: &shape_terms[index][chunk.shape * out..(chunk.shape + 1) * out],
                        xyz: &input.xyz[3 * chunk.start..3 * (chunk.start + chunk.len)],
                        weights: &weight[at..at + 3 * out],
                        carried: carried > 0,
                    }
                } else {
                    RowTerm::Bias(&params[layer.bias..layer.bias + out])
                };
                let dropout = masks.map(|masks| Dropout {
                    keep: &masks[index][chunk.start * out..(chunk.start + chunk.len) * out],
                    scale: keep_scale,
                });
                finish_rows(h_rows, out, term, dropout);
            }
            dot_rows(raw, &*outputs[layers - 1], output_weight, output_bias);
            for (logit, raw) in logits.iter_mut().zip(raw.iter()) {
                *logit = plan.output_logit(*raw);
            }
        });
}

fn leaky(x: f32) -> f32 {
    if x < 0.0 { x * SLOPE } else { x }
}

/// Scratch space of a backward pass, shared by both networks.
#[derive(Debug, Default)]
pub(super) struct BackwardScratch {
    /// Column sums of every chunk's pre-activation gradient, `[chunks, layers, max_width]`.
    partials: Vec<f32>,
    shape_sums: Vec<f32>,
    weight_grad: Vec<f32>,
    raw_grad: Vec<f32>,
    /// The row blocks' partial weight gradients: per block, every layer's
    /// `[carried + 3 (input layers), outputs]` product, the output layer's in `output_blocks`.
    row_blocks: Vec<f32>,
    output_blocks: Vec<f32>,
}

/// Which gradients a backward pass produces.
pub(super) struct GradientTargets<'a> {
    /// Gradient of every parameter of the network (written at the plan's offsets of the flat
    /// parameter vector, overwriting); `None` for latents only.
    pub params: Option<&'a mut [f32]>,
    /// Gradient of the network's latent rows, `[shapes, latent_dim]` (overwritten).
    pub latents: &'a mut [f32],
}

/// Consecutive chunks of at most [`ROW_BLOCK`] rows in all (a chunk longer than that alone),
/// as ranges of chunk indices: the units of work of the backward pass. A block's rows are
/// contiguous, and the blocks depend on the chunks alone, never on the thread count.
fn row_blocks(chunks: &[RowChunk]) -> Vec<std::ops::Range<usize>> {
    let mut blocks = Vec::new();
    let (mut first, mut rows) = (0, 0);
    for (index, chunk) in chunks.iter().enumerate() {
        if rows > 0 && rows + chunk.len > ROW_BLOCK {
            blocks.push(first..index);
            (first, rows) = (index, 0);
        }
        rows += chunk.len;
    }
    if rows > 0 {
        blocks.push(first..chunks.len());
    }
    blocks
}

/// Offsets of each hidden layer's product within one block's weight-gradient partials, and
/// their total: `carried` rows for the carried activation and 3 for the coordinates of a layer
/// that reads the input, `outputs` columns.
fn block_layout(plan: &NetworkPlan) -> (Vec<usize>, usize) {
    let mut offsets = Vec::with_capacity(plan.hidden.len());
    let mut total = 0;
    for layer in &plan.hidden {
        offsets.push(total);
        total += (layer.carried + if layer.receives_input { 3 } else { 0 }) * layer.outputs;
    }
    (offsets, total)
}

/// One worker's pre-activation gradients of a block in the backward pass.
#[derive(Default)]
struct BlockGradients {
    current: Vec<f32>,
    next: Vec<f32>,
}

/// Runs the backward pass of one network from the gradient of its logit, after [`forward`]
/// filled `buffers` with the same inputs.
///
/// Each block of rows ([`row_blocks`]) runs back through every layer on one worker: per chunk
/// the gradient of the carried activation (a GEMM) and its activation backward, per block the
/// weight gradients' partial products while the block's rows are in cache. The partials are
/// then added in block order and the row sums in chunk order, so the result depends on the
/// batch, never on the thread count.
#[allow(clippy::too_many_arguments)]
pub(super) fn backward(
    plan: &NetworkPlan,
    params: &[f32],
    effective: &[EffectiveLayer],
    latents: &[f32],
    input: &Rows<'_>,
    buffers: &NetworkBuffers,
    logit_grad: &[f32],
    targets: GradientTargets<'_>,
    scratch: &mut BackwardScratch,
) {
    let GradientTargets {
        params: mut param_grads,
        latents: latent_grads,
    } = targets;
    let layers = plan.hidden.len();
    let ld = plan.latent_dim;
    let keep_scale = 1.0 / (1.0 - plan.dropout);
    let chunks = input.chunks;
    let with_params = param_grads.is_some();
    latent_grads.fill(0.0);

    // Through the optional output LeakyReLU.
    scratch.raw_grad.clear();
    scratch
        .raw_grad
        .extend(logit_grad.iter().zip(&buffers.raw).map(|(g, raw)| {
            match (plan.leaky_output, plan.negated_output) {
                (false, _) => *g,
                (true, false) => *g * if *raw < 0.0 { SLOPE } else { 1.0 },
                (true, true) => *g * if -*raw < 0.0 { SLOPE } else { 1.0 },
            }
        }));
    let raw_grad = &scratch.raw_grad;

    let blocks = row_blocks(chunks);
    let max_width = plan.max_width();
    let (offsets, per_block) = block_layout(plan);
    let last = &buffers.activations[layers - 1];
    let output_width = plan.output.inputs;
    scratch
        .partials
        .resize(chunks.len() * layers * max_width, 0.0);
    // Every value the pass reads back is written first, so stale values from a resize do no
    // harm.
    let (block_len, output_len) = if with_params {
        (per_block, output_width)
    } else {
        (0, 0)
    };
    scratch.row_blocks.resize(blocks.len() * block_len, 0.0);
    scratch.output_blocks.resize(blocks.len() * output_len, 0.0);
    let mut partial_parts = Vec::with_capacity(blocks.len());
    let mut rest = &mut scratch.partials[..];
    for block in &blocks {
        let (head, tail) = rest.split_at_mut(block.len() * layers * max_width);
        partial_parts.push(head);
        rest = tail;
    }
    let w_out = &effective[layers].weight;
    let masks = buffers.dropout_active.then_some(&buffers.masks[..]);
    let weight_parts: Vec<Option<&mut [f32]>> = if with_params {
        scratch.row_blocks.chunks_mut(per_block).map(Some).collect()
    } else {
        blocks.iter().map(|_| None).collect()
    };
    let output_parts: Vec<Option<&mut [f32]>> = if with_params {
        scratch
            .output_blocks
            .chunks_mut(output_width)
            .map(Some)
            .collect()
    } else {
        blocks.iter().map(|_| None).collect()
    };
    blocks
        .par_iter()
        .zip(partial_parts)
        .zip(weight_parts)
        .zip(output_parts)
        .for_each_init(
            BlockGradients::default,
            |gradients, (((block, partials), mut weights_part), output_part)| {
                let block_chunks = &chunks[block.clone()];
                let first_row = block_chunks[0].start;
                let block_rows: usize = block_chunks.iter().map(|c| c.len).sum();
                let BlockGradients { current, next } = gradients;
                current.resize(block_rows * max_width, 0.0);
                next.resize(block_rows * max_width, 0.0);
                // Hidden layer `layer`'s activation backward of one chunk (`local` within the
                // block), its column sums into that chunk's partial for the layer.
                let mut activation_backward_of =
                    |grad_rows: &mut [f32], local: usize, chunk: &RowChunk, layer: usize| {
                        let cols = plan.hidden[layer].outputs;
                        let rows = chunk.start * cols..(chunk.start + chunk.len) * cols;
                        let at = (local * layers + layer) * max_width;
                        activation_backward(
                            grad_rows,
                            &buffers.activations[layer][rows.clone()],
                            masks.map(|masks| Dropout {
                                keep: &masks[layer][rows],
                                scale: keep_scale,
                            }),
                            cols,
                            &mut partials[at..at + max_width],
                        );
                    };
                let rows_of = |chunk: &RowChunk, cols: usize| {
                    (chunk.start - first_row) * cols..(chunk.start - first_row + chunk.len) * cols
                };
                let global_rows = |cols: usize| first_row * cols..(first_row + block_rows) * cols;

                if let Some(product) = output_part {
                    matmul(
                        MatMut::row_major(product, output_width, 1),
                        MatRef::row_major(
                            &last[global_rows(output_width)],
                            block_rows,
                            output_width,
                        )
                        .t(),
                        MatRef::row_major(&raw_grad[global_rows(1)], block_rows, 1),
                        false,
                        1,
                    );
                }
                // The last hidden output's gradient is the outer product raw_grad ⊗ w_out.
                for (local, chunk) in block_chunks.iter().enumerate() {
                    let cols = output_width;
                    let grad_rows = &mut current[rows_of(chunk, cols)];
                    outer_rows(
                        grad_rows,
                        &raw_grad[chunk.start..chunk.start + chunk.len],
                        w_out,
                    );
                    activation_backward_of(grad_rows, local, chunk, layers - 1);
                }
                for index in (0..layers).rev() {
                    let layer = &plan.hidden[index];
                    let (out, carried) = (layer.outputs, layer.carried);
                    let weight = &effective[index].weight;
                    let dpre = &current[..block_rows * out];
                    if let Some(part) = weights_part.as_deref_mut() {
                        let at = offsets[index];
                        if carried > 0 {
                            let previous = if index == 0 {
                                &buffers.features
                            } else {
                                &buffers.activations[index - 1]
                            };
                            matmul(
                                MatMut::row_major(&mut part[at..at + carried * out], carried, out),
                                MatRef::row_major(
                                    &previous[global_rows(carried)],
                                    block_rows,
                                    carried,
                                )
                                .t(),
                                MatRef::row_major(dpre, block_rows, out),
                                false,
                                1,
                            );
                        }
                        if layer.receives_input {
                            let at = at + carried * out;
                            matmul(
                                MatMut::row_major(&mut part[at..at + 3 * out], 3, out),
                                MatRef::row_major(&input.xyz[global_rows(3)], block_rows, 3).t(),
                                MatRef::row_major(dpre, block_rows, out),
                                false,
                                1,
                            );
                        }
                    }
                    if index == 0 {
                        break;
                    }
                    for (local, chunk) in block_chunks.iter().enumerate() {
                        let grad_rows = &mut next[rows_of(chunk, carried)];
                        matmul(
                            MatMut::row_major(grad_rows, chunk.len, carried),
                            MatRef::row_major(&dpre[rows_of(chunk, out)], chunk.len, out),
                            MatRef::row_major(weight, layer.inputs, out)
                                .rows(0, carried)
                                .t(),
                            false,
                            1,
                        );
                        activation_backward_of(grad_rows, local, chunk, index - 1);
                    }
                    std::mem::swap(current, next);
                }
            },
        );

    if let Some(grads) = param_grads.as_deref_mut() {
        let output = &plan.output;
        let dw = &mut grads[output.weight..output.weight + output_width];
        sum_blocks(dw, &scratch.output_blocks, output_width, 0);
        grads[output.bias] = raw_grad.iter().map(|g| f64::from(*g)).sum::<f64>() as f32;
    }

    for index in (0..layers).rev() {
        let layer = &plan.hidden[index];
        let out = layer.outputs;
        let weights = MatRef::row_major(&effective[index].weight, layer.inputs, out);

        // Row sums of the layer's pre-activation gradient, per shape for a layer that reads
        // the latent, else over all rows, from the chunks' partials in chunk order.
        let segments = if layer.receives_input {
            input.shapes
        } else {
            1
        };
        scratch.shape_sums.resize(segments * out, 0.0);
        {
            let mut sums = vec![0.0f64; segments * out];
            for (chunk_index, chunk) in chunks.iter().enumerate() {
                let segment = if layer.receives_input { chunk.shape } else { 0 };
                let at = (chunk_index * layers + index) * max_width;
                for (s, p) in sums[segment * out..(segment + 1) * out]
                    .iter_mut()
                    .zip(&scratch.partials[at..at + out])
                {
                    *s += f64::from(*p);
                }
            }
            for (d, s) in scratch.shape_sums.iter_mut().zip(&sums) {
                *d = *s as f32;
            }
        }
        let shape_sums = &scratch.shape_sums;

        if layer.receives_input {
            matmul(
                MatMut::row_major(latent_grads, input.shapes, ld),
                MatRef::row_major(shape_sums, input.shapes, out),
                weights.rows(layer.carried, ld).t(),
                true,
                input.threads,
            );
        }

        if let Some(grads) = param_grads.as_deref_mut() {
            let dw = &mut scratch.weight_grad;
            dw.resize(layer.inputs * out, 0.0);
            let (carried, at) = (layer.carried, offsets[index]);
            if carried > 0 {
                sum_blocks(&mut dw[..carried * out], &scratch.row_blocks, per_block, at);
            }
            if layer.receives_input {
                matmul(
                    MatMut::row_major(&mut dw[carried * out..(carried + ld) * out], ld, out),
                    MatRef::row_major(latents, input.shapes, ld).t(),
                    MatRef::row_major(shape_sums, input.shapes, out),
                    false,
                    input.threads,
                );
                let xyz_at = (carried + ld) * out;
                sum_blocks(
                    &mut dw[xyz_at..xyz_at + 3 * out],
                    &scratch.row_blocks,
                    per_block,
                    at + carried * out,
                );
            }
            let bias_grad = &mut grads[layer.bias..layer.bias + out];
            bias_grad.fill(0.0);
            for row in shape_sums.chunks_exact(out) {
                for (b, s) in bias_grad.iter_mut().zip(row) {
                    *b += s;
                }
            }
            weight_norm_backward(layer, params, &effective[index], dw, grads);
        }
    }
}

/// `dst` = the sum, in block order, of every block's partial at `offset` within blocks of
/// `stride` values of `partials`.
fn sum_blocks(dst: &mut [f32], partials: &[f32], stride: usize, offset: usize) {
    let len = dst.len();
    let mut blocks = partials.chunks_exact(stride);
    let Some(first) = blocks.next() else {
        dst.fill(0.0);
        return;
    };
    dst.copy_from_slice(&first[offset..offset + len]);
    for block in blocks {
        for (d, p) in dst.iter_mut().zip(&block[offset..offset + len]) {
            *d += p;
        }
    }
}

/// Turns the gradient of the effective weight into gradients of v and the gain (or copies it
/// for a plain layer).
fn weight_norm_backward(
    layer: &LayerPlan,
    params: &[f32],
    effective: &EffectiveLayer,
    weight_grad: &[f32],
    grads: &mut [f32],
) {
    let (rows, cols) = (layer.inputs, layer.outputs);
    let size = rows * cols;
    let (Some(gain_at), Some(norms)) = (layer.gain, &effective.norms) else {
        grads[layer.weight..layer.weight + size].copy_from_slice(&weight_grad[..size]);
        return;
    };
    let v = &params[layer.weight..layer.weight + size];
    let gain = &params[gain_at..gain_at + cols];
    let mut dots = vec![0.0f64; cols];
    for (dw_row, v_row) in weight_grad.chunks_exact(cols).zip(v.chunks_exact(cols)) {
        for ((d, dw), v) in dots.iter_mut().zip(dw_row).zip(v_row) {
            *d += f64::from(*dw) * f64::from(*v);
        }
    }
    // dL/dg = Σ dW·v/n; dL/dv = (g/n)·(dW − v·(Σ dW·v)/n²), the second term absent where the
    // norm was clamped (the clamp's gradient is zero there).
    let mut scale = Vec::with_capacity(cols);
    let mut correction = Vec::with_capacity(cols);
    for o in 0..cols {
        let (norm, clamped) = norms[o];
        let n = f64::from(norm);
        let g = f64::from(gain[o]);
        grads[gain_at + o] = (dots[o] / n) as f32;
        scale.push((g / n) as f32);
        correction.push(if clamped {
            0.0
        } else {
            (g * dots[o] / (n * n * n)) as f32
        });
    }
    let dv = &mut grads[layer.weight..layer.weight + size];
    for ((dv_row, dw_row), v_row) in dv
        .chunks_exact_mut(cols)
        .zip(weight_grad.chunks_exact(cols))
        .zip(v.chunks_exact(cols))
    {
        for o in 0..cols {
            dv_row[o] = scale[o] * dw_row[o] - correction[o] * v_row[o];
        }
    }
}
