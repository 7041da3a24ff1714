//! Forward and backward of one decoder network (f or g) on host buffers.
//!
//! Per hidden layer and chunk of rows the forward pass is one GEMM over the carried activation
//! and one fused pass (`elementwise.rs`) that adds the bias (or, for a layer that reads the
//! input, the per-shape latent term and the three xyz columns), applies the LeakyReLU and the
//! dropout mask. The backward pass mirrors it: per chunk, a GEMM gives the gradient of the
//! carried activation and one fused pass turns it into the gradient of that layer's
//! pre-activation while it sums the rows (bias and latent gradients); the weight gradients are
//! sums of GEMMs over fixed blocks of rows, one block per worker (`matmul_over_rows`).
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
use super::matmul::{MatMut, MatRef, matmul, matmul_over_rows};
use crate::model::decoder::LEAKY_SLOPE;

/// Rows per chunk of the row passes: each chunk's GEMM and elementwise pass run back to back on
/// one worker while its rows are in cache; 256 gives two threads 16 chunks at the 4096 points of
/// a restore step (128 was no faster in `shapemend bench decoder`, README.md, Performance).
pub(super) const ROW_CHUNK: usize = 256;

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
    /// inputs before `[z, xyz]` for the skip layer, 0 for layer 0.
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
    pub hidden: Vec<LayerPlan>,
    pub output: LayerPlan,
    pub dropout: f32,
    pub leaky_output: bool,
    /// The output LeakyReLU acts on the negated logit (g, whose reference sign is t = −b).
    pub negated_output: bool,
}

impl NetworkPlan {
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
                let BlockBuffers { current, next } = buffers;
                for (index, layer) in plan.hidden.iter().enumerate() {
                    let out = layer.outputs;
                    let weight = &effective[index].weight;
                    next.clear();
                    next.resize(rows * out, 0.0);
                    if layer.carried > 0 {
                        matmul(
                            MatMut::row_major(next, rows, out),
                            MatRef::row_major(current, rows, layer.carried),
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

    for (index, layer) in plan.hidden.iter().enumerate() {
        let out = layer.outputs;
        let weight = &effective[index].weight;
        let weights = MatRef::row_major(weight, layer.inputs, out);
        let (done, rest) = buffers.activations.split_at_mut(index);
        let h = &mut rest[0];
        h.resize(rows * out, 0.0);
        let carried = layer.carried;
        let previous = (carried > 0).then(|| &done[index - 1][..]);
        let bias = &params[layer.bias..layer.bias + out];
        if layer.receives_input {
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
        let mask = &mut buffers.masks[index];
        if dropout_on {
            mask.resize(rows * out, 0);
            if let Some(rng) = dropout.as_deref_mut() {
                draw_mask(mask, plan.dropout, rng);
            }
        }
        let xyz_rows = layer.receives_input.then(|| {
            let at = (layer.carried + ld) * out;
            &weight[at..at + 3 * out]
        });
        let term = &buffers.shape_terms[index];
        let h_chunks = split_chunks(h, input.chunks, out);
        let mask_chunks: Vec<Option<&mut [u8]>> = if dropout_on {
            split_chunks(mask, input.chunks, out)
                .into_iter()
                .map(Some)
                .collect()
        } else {
            input.chunks.iter().map(|_| None).collect()
        };
        // Each chunk's product and its elementwise pass run back to back on one worker, so the
        // pass reads the rows while they are still in that core's cache.
        h_chunks
            .into_par_iter()
            .zip(mask_chunks)
            .zip(input.chunks.par_iter())
            .for_each(|((h_rows, mask_rows), chunk)| {
                if let Some(previous) = previous {
                    let range = chunk.start * carried..(chunk.start + chunk.len) * carried;
                    matmul(
                        MatMut::row_major(h_rows, chunk.len, out),
                        MatRef::row_major(&previous[range], chunk.len, carried),
                        weights.rows(0, carried),
                        false,
                        1,
                    );
                }
                let term = match xyz_rows {
                    Some(weights) => RowTerm::Input {
                        base: &term[chunk.shape * out..(chunk.shape + 1) * out],
                        xyz: &input.xyz[3 * chunk.start..3 * (chunk.start + chunk.len)],
                        weights,
                        carried: previous.is_some(),
                    },
                    None => RowTerm::Bias(bias),
                };
                let dropout = mask_rows.map(|keep| Dropout {
                    keep: &*keep,
                    scale: keep_scale,
                });
                finish_rows(h_rows, out, term, dropout);
            });
    }

    let output = &plan.output;
    let last = &buffers.activations[layers - 1];
    let output_weight = &effective[layers].weight;
    let bias = params[output.bias];
    buffers.raw.resize(rows, 0.0);
    buffers.logits.resize(rows, 0.0);
    buffers
        .raw
        .par_chunks_mut(ROW_CHUNK)
        .zip(buffers.logits.par_chunks_mut(ROW_CHUNK))
        .zip(last.par_chunks(ROW_CHUNK * output.inputs))
        .for_each(|((raw, logits), rows)| {
            dot_rows(raw, rows, output_weight, bias);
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
    current: Vec<f32>,
    next: Vec<f32>,
    partials: Vec<f32>,
    shape_sums: Vec<f32>,
    weight_grad: Vec<f32>,
    raw_grad: Vec<f32>,
    /// The row blocks' partial weight gradients (`matmul_over_rows`).
    row_blocks: Vec<f32>,
}

/// Which gradients a backward pass produces.
pub(super) struct GradientTargets<'a> {
    /// Gradient of every parameter of the network (written at the plan's offsets of the flat
    /// parameter vector, overwriting); `None` for latents only.
    pub params: Option<&'a mut [f32]>,
    /// Gradient of the network's latent rows, `[shapes, latent_dim]` (overwritten).
    pub latents: &'a mut [f32],
}

/// Runs the backward pass of one network from the gradient of its logit, after [`forward`]
/// filled `buffers` with the same inputs.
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
    let rows = input.rows;
    let layers = plan.hidden.len();
    let ld = plan.latent_dim;
    let keep_scale = 1.0 / (1.0 - plan.dropout);
    let chunks = input.chunks;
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

    let output = &plan.output;
    let last = &buffers.activations[layers - 1];
    if let Some(grads) = param_grads.as_deref_mut() {
        let width = output.inputs;
        matmul_over_rows(
            MatMut::row_major(&mut grads[output.weight..output.weight + width], width, 1),
            MatRef::row_major(last, rows, width),
            MatRef::row_major(raw_grad, rows, 1),
            &mut scratch.row_blocks,
        );
        grads[output.bias] = raw_grad.iter().map(|g| f64::from(*g)).sum::<f64>() as f32;
    }

    // The gradient of the last hidden output is the outer product raw_grad ⊗ w_out; it is formed
    // chunk by chunk together with the activation backward.
    let max_width = plan.max_width();
    scratch.current.resize(rows * max_width, 0.0);
    scratch.next.resize(rows * max_width, 0.0);
    scratch.partials.resize(chunks.len() * max_width, 0.0);
    let w_out = &effective[layers].weight;
    {
        let cols = output.inputs;
        let masks = buffers.dropout_active.then_some(&buffers.masks[layers - 1]);
        let grad_chunks = split_chunks(&mut scratch.current[..rows * cols], chunks, cols);
        grad_chunks
            .into_par_iter()
            .zip(scratch.partials.par_chunks_mut(max_width))
            .zip(chunks.par_iter())
            .for_each(|((grad_rows, partial), chunk)| {
                let range = chunk.start..chunk.start + chunk.len;
                outer_rows(grad_rows, &raw_grad[range], w_out);
                let range = chunk.start * cols..(chunk.start + chunk.len) * cols;
                activation_backward(
                    grad_rows,
                    &last[range.clone()],
                    masks.map(|m| Dropout {
                        keep: &m[range],
                        scale: keep_scale,
                    }),
                    cols,
                    partial,
                );
            });
    }

    for index in (0..layers).rev() {
        let layer = &plan.hidden[index];
        let out = layer.outputs;
        let weight = &effective[index].weight;
        let weights = MatRef::row_major(weight, layer.inputs, out);
        let dpre = &scratch.current[..rows * out];

        // Row sums of dpre, per shape for a layer that reads the latent, else over all rows.
        let segments = if layer.receives_input {
            input.shapes
        } else {
            1
        };
        scratch.shape_sums.resize(segments * out, 0.0);
        {
            let mut sums = vec![0.0f64; segments * out];
            for (chunk, partial) in chunks.iter().zip(scratch.partials.chunks_exact(max_width)) {
                let segment = if layer.receives_input { chunk.shape } else { 0 };
                for (s, p) in sums[segment * out..(segment + 1) * out]
                    .iter_mut()
                    .zip(partial)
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
            if layer.carried > 0 {
                matmul_over_rows(
                    MatMut::row_major(&mut dw[..layer.carried * out], layer.carried, out),
                    MatRef::row_major(&buffers.activations[index - 1], rows, layer.carried),
                    MatRef::row_major(dpre, rows, out),
                    &mut scratch.row_blocks,
                );
            }
            if layer.receives_input {
                let at = layer.carried * out;
                matmul(
                    MatMut::row_major(&mut dw[at..at + ld * out], ld, out),
                    MatRef::row_major(latents, input.shapes, ld).t(),
                    MatRef::row_major(shape_sums, input.shapes, out),
                    false,
                    input.threads,
                );
                let at = (layer.carried + ld) * out;
                matmul_over_rows(
                    MatMut::row_major(&mut dw[at..at + 3 * out], 3, out),
                    MatRef::row_major(input.xyz, rows, 3),
                    MatRef::row_major(dpre, rows, out),
                    &mut scratch.row_blocks,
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

        if index > 0 {
            let carried = layer.carried;
            let previous = &buffers.activations[index - 1];
            let masks = buffers.dropout_active.then_some(&buffers.masks[index - 1]);
            let grad_chunks = split_chunks(&mut scratch.next[..rows * carried], chunks, carried);
            grad_chunks
                .into_par_iter()
                .zip(scratch.partials.par_chunks_mut(max_width))
                .zip(chunks.par_iter())
                .for_each(|((grad_rows, partial), chunk)| {
                    let rows = chunk.start * out..(chunk.start + chunk.len) * out;
                    matmul(
                        MatMut::row_major(grad_rows, chunk.len, carried),
                        MatRef::row_major(&dpre[rows], chunk.len, out),
                        weights.rows(0, carried).t(),
                        false,
                        1,
                    );
                    let range = chunk.start * carried..(chunk.start + chunk.len) * carried;
                    activation_backward(
                        grad_rows,
                        &previous[range.clone()],
                        masks.map(|m| Dropout {
                            keep: &m[range],
                            scale: keep_scale,
                        }),
                        carried,
                        partial,
                    );
                });
            std::mem::swap(&mut scratch.current, &mut scratch.next);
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
