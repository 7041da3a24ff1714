//! The elementwise passes of the fused kernel (bias or input term, LeakyReLU, dropout, and their
//! backward), compiled for AVX-512, for AVX2 + FMA and for the baseline target, and chosen at run
//! time (`multiversion`).
//!
//! The crate is built for the portable x86-64 baseline (SSE2), so without this the passes that
//! surround every GEMM ran four lanes wide while `gemm` dispatched its own AVX-512 kernel: a
//! third of a training step's time on an AVX-512 Xeon went to them (perf, README.md). Every
//! function does the same arithmetic in the same order on every target (no FMA contraction, no
//! reassociation across lanes), so results do not depend on the CPU.

use multiversion::multiversion;

use crate::model::decoder::LEAKY_SLOPE;

const SLOPE: f32 = LEAKY_SLOPE as f32;

/// The additive term of a hidden layer's pre-activation rows.
#[derive(Clone, Copy)]
pub(super) enum RowTerm<'a> {
    /// The layer's bias, `[cols]`.
    Bias(&'a [f32]),
    /// A layer that reads `[z, xyz]`: the shape's `z·W_z + bias` (`base`, `[cols]`), plus
    /// `x·W_x + y·W_y + z·W_z` from each row's coordinates (`xyz`, 3 per row) and the three
    /// weight rows (`weights`, `[3, cols]`); `carried` says whether the rows already hold the
    /// product of the carried activation (else they are overwritten).
    Input {
        base: &'a [f32],
        xyz: &'a [f32],
        weights: &'a [f32],
        carried: bool,
    },
}

/// Inverted dropout after the activation: per-value keep flags and the keep scale `1/(1−p)`.
#[derive(Clone, Copy)]
pub(super) struct Dropout<'a> {
    pub keep: &'a [u8],
    pub scale: f32,
}

/// Finishes the pre-activation rows `rows` (`[n, cols]`, the GEMM's product where there is one)
/// into a hidden layer's output: adds `term`, applies the LeakyReLU and, when given, dropout.
#[multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512vl+avx512dq+avx2+fma",
    "x86_64+avx2+fma"
))]
pub(super) fn finish_rows<'a>(
    rows: &mut [f32],
    cols: usize,
    term: RowTerm<'a>,
    dropout: Option<Dropout<'a>>,
) {
    for (index, row) in rows.chunks_exact_mut(cols).enumerate() {
        match term {
            RowTerm::Bias(bias) => {
                for (v, b) in row.iter_mut().zip(&bias[..cols]) {
                    *v += b;
                }
            }
            RowTerm::Input {
                base,
                xyz,
                weights,
                carried,
            } => {
                let [x, y, z] = [xyz[3 * index], xyz[3 * index + 1], xyz[3 * index + 2]];
                let (w0, rest) = weights[..3 * cols].split_at(cols);
                let (w1, w2) = rest.split_at(cols);
                let terms = base[..cols].iter().zip(w0).zip(w1).zip(w2);
                for (v, (((b, w0), w1), w2)) in row.iter_mut().zip(terms) {
                    let product = if carried { *v } else { 0.0 };
                    *v = product + b + x * w0 + y * w1 + z * w2;
                }
            }
        }
        match dropout {
            Some(Dropout { keep, scale }) => {
                let keep = &keep[index * cols..(index + 1) * cols];
                for (v, k) in row.iter_mut().zip(keep) {
                    let a = if *v < 0.0 { *v * SLOPE } else { *v };
                    *v = if *k != 0 { a * scale } else { 0.0 };
                }
            }
            None => {
                for v in row.iter_mut() {
                    if *v < 0.0 {
                        *v *= SLOPE;
                    }
                }
            }
        }
    }
}

/// `grad_rows = outer ⊗ weights` (`[n, cols]`): the gradient of the last hidden output from the
/// gradient of each row's output (`outer`, one per row) and the output layer's weights.
#[multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512vl+avx512dq+avx2+fma",
    "x86_64+avx2+fma"
))]
pub(super) fn outer_rows(grad_rows: &mut [f32], outer: &[f32], weights: &[f32]) {
    let cols = weights.len();
    for (row, g) in grad_rows.chunks_exact_mut(cols).zip(outer) {
        for (v, w) in row.iter_mut().zip(weights) {
            *v = g * w;
        }
    }
}

/// `dpre = dh · keep · leaky'(h)` for rows of `cols` values, in place, with the column sums of
/// the result in `partial` (`[cols]`, overwritten), summed in row order.
#[multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512vl+avx512dq+avx2+fma",
    "x86_64+avx2+fma"
))]
pub(super) fn activation_backward<'a>(
    grad_rows: &mut [f32],
    h_rows: &[f32],
    dropout: Option<Dropout<'a>>,
    cols: usize,
    partial: &mut [f32],
) {
    let partial = &mut partial[..cols];
    partial.fill(0.0);
    for (index, (g_row, h_row)) in grad_rows
        .chunks_exact_mut(cols)
        .zip(h_rows.chunks_exact(cols))
        .enumerate()
    {
        match dropout {
            Some(Dropout { keep, scale }) => {
                let keep = &keep[index * cols..(index + 1) * cols];
                for (((g, h), k), p) in g_row
                    .iter_mut()
                    .zip(h_row)
                    .zip(keep)
                    .zip(partial.iter_mut())
                {
                    let factor = if *h < 0.0 { SLOPE } else { 1.0 };
                    *g = if *k != 0 { *g * scale * factor } else { 0.0 };
                    *p += *g;
                }
            }
            None => {
                for ((g, h), p) in g_row.iter_mut().zip(h_row).zip(partial.iter_mut()) {
                    if *h < 0.0 {
                        *g *= SLOPE;
                    }
                    *p += *g;
                }
            }
        }
    }
}

/// Lanes of the partial sums in [`dot_rows`]: one AVX-512 register of f32.
const DOT_LANES: usize = 16;

/// `out[r] = rows[r] · weights + bias` for rows of `weights.len()` values, each dot product
/// summed in [`DOT_LANES`] interleaved partial sums that are then added in lane order (a fixed
/// order that vectorises, unlike one running sum).
#[multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512vl+avx512dq+avx2+fma",
    "x86_64+avx2+fma"
))]
pub(super) fn dot_rows(out: &mut [f32], rows: &[f32], weights: &[f32], bias: f32) {
    let cols = weights.len();
    let head = cols / DOT_LANES * DOT_LANES;
    for (o, row) in out.iter_mut().zip(rows.chunks_exact(cols)) {
        let mut lanes = [0.0f32; DOT_LANES];
        for (a, w) in row[..head]
            .chunks_exact(DOT_LANES)
            .zip(weights[..head].chunks_exact(DOT_LANES))
        {
            for ((l, a), w) in lanes.iter_mut().zip(a).zip(w) {
                *l += a * w;
            }
        }
        let mut sum = 0.0f32;
        for l in lanes {
            sum += l;
        }
        for (a, w) in row[head..].iter().zip(&weights[head..]) {
            sum += a * w;
        }
        *o = sum + bias;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn leaky(x: f32) -> f32 {
        if x < 0.0 { x * SLOPE } else { x }
    }

    #[test]
    fn finish_rows_adds_the_term_then_activates_and_drops() {
        let cols = 3;
        let mut rows = vec![1.0, -2.0, 0.5, -1.0, 4.0, -0.25];
        let xyz = [0.5, -1.0, 2.0, 1.0, 0.0, -1.0];
        let weights = [1.0, 0.0, 2.0, 0.0, 1.0, 0.0, 1.0, 1.0, 1.0];
        let base = [0.1, 0.2, -0.3];
        let keep = [1, 0, 1, 1, 1, 0];
        let mut expected = Vec::new();
        for (r, row) in rows.chunks_exact(cols).enumerate() {
            let [x, y, z] = [xyz[3 * r], xyz[3 * r + 1], xyz[3 * r + 2]];
            for c in 0..cols {
                let pre =
                    row[c] + base[c] + x * weights[c] + y * weights[3 + c] + z * weights[6 + c];
                let kept = keep[r * cols + c] != 0;
                expected.push(if kept { leaky(pre) * 2.0 } else { 0.0 });
            }
        }
        let term = RowTerm::Input {
            base: &base,
            xyz: &xyz,
            weights: &weights,
            carried: true,
        };
        let dropout = Dropout {
            keep: &keep,
            scale: 2.0,
        };
        finish_rows(&mut rows, cols, term, Some(dropout));
        assert_eq!(rows, expected);

        let mut rows = vec![1.0, -2.0, 0.5, -1.0];
        finish_rows(&mut rows, 2, RowTerm::Bias(&[0.5, 1.0]), None);
        assert_eq!(rows, vec![1.5, leaky(-1.0), 1.0, 0.0]);
    }

    #[test]
    fn activation_backward_scales_by_the_slope_and_sums_columns() {
        let mut grads = vec![1.0, 2.0, 3.0, 4.0];
        let h = [-1.0, 1.0, 1.0, -1.0];
        let mut partial = vec![9.0; 2];
        activation_backward(&mut grads, &h, None, 2, &mut partial);
        assert_eq!(grads, vec![SLOPE, 2.0, 3.0, 4.0 * SLOPE]);
        assert_eq!(partial, vec![SLOPE + 3.0, 2.0 + 4.0 * SLOPE]);
    }

    #[test]
    fn dot_rows_match_a_plain_sum_closely() {
        let cols = 61;
        let weights: Vec<f32> = (0..cols).map(|i| (i as f32 * 0.37).sin()).collect();
        let rows: Vec<f32> = (0..3 * cols).map(|i| (i as f32 * 0.11).cos()).collect();
        let mut out = vec![0.0; 3];
        dot_rows(&mut out, &rows, &weights, 0.5);
        for (o, row) in out.iter().zip(rows.chunks_exact(cols)) {
            let plain: f64 = row
                .iter()
                .zip(&weights)
                .map(|(a, w)| f64::from(*a) * f64::from(*w))
                .sum::<f64>()
                + 0.5;
            assert!((f64::from(*o) - plain).abs() < 1e-5, "{o} vs {plain}");
        }
    }
}
