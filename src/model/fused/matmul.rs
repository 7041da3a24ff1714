//! The one door to the `gemm` crate: strided matrix views checked against their slices, so the
//! single `unsafe` call below can rely on every index it forms being in bounds.
//!
//! `gemm` picks its kernel (AVX-512, AVX2+FMA, SSE, scalar) at run time from the CPU's features,
//! and splits a product over output blocks only, never over the inner dimension, so each output
//! element is accumulated in the same order whatever the number of threads.

use gemm::Parallelism;

/// A read-only strided view of a matrix inside a slice: element `(i, j)` is
/// `data[i * row_stride + j * col_stride]`.
#[derive(Clone, Copy)]
pub(super) struct MatRef<'a> {
    pub data: &'a [f32],
    pub rows: usize,
    pub cols: usize,
    pub row_stride: usize,
    pub col_stride: usize,
}

impl<'a> MatRef<'a> {
    /// A row-major `[rows, cols]` matrix starting at `data[0]` (the slice may be longer).
    pub fn row_major(data: &'a [f32], rows: usize, cols: usize) -> Self {
        Self {
            data,
            rows,
            cols,
            row_stride: cols,
            col_stride: 1,
        }
    }

    /// The transpose of this view (no copy).
    pub fn t(self) -> Self {
        Self {
            data: self.data,
            rows: self.cols,
            cols: self.rows,
            row_stride: self.col_stride,
            col_stride: self.row_stride,
        }
    }

    /// Rows `start..start + count` of this view.
    pub fn rows(self, start: usize, count: usize) -> Self {
        assert!(start + count <= self.rows, "row range out of the view");
        let offset = if count == 0 {
            0
        } else {
            start * self.row_stride
        };
        Self {
            data: &self.data[offset..],
            rows: count,
            ..self
        }
    }

    fn check(&self) {
        assert!(
            fits(
                self.data.len(),
                self.rows,
                self.cols,
                self.row_stride,
                self.col_stride
            ),
            "matrix view {}x{} (strides {}, {}) exceeds its slice of {}",
            self.rows,
            self.cols,
            self.row_stride,
            self.col_stride,
            self.data.len()
        );
    }
}

/// A writable row-major `[rows, cols]` matrix at the start of a slice.
pub(super) struct MatMut<'a> {
    pub data: &'a mut [f32],
    pub rows: usize,
    pub cols: usize,
}

impl<'a> MatMut<'a> {
    /// A row-major `[rows, cols]` matrix starting at `data[0]`.
    pub fn row_major(data: &'a mut [f32], rows: usize, cols: usize) -> Self {
        Self { data, rows, cols }
    }
}

/// Whether every element of a strided `[rows, cols]` view lies inside a slice of `len`.
fn fits(len: usize, rows: usize, cols: usize, row_stride: usize, col_stride: usize) -> bool {
    if rows == 0 || cols == 0 {
        return true;
    }
    let last = (rows - 1).checked_mul(row_stride).and_then(|a| {
        (cols - 1)
            .checked_mul(col_stride)
            .and_then(|b| a.checked_add(b))
    });
    last.is_some_and(|last| last < len) && isize::try_from(len).is_ok()
}

/// `dst = lhs · rhs`, or `dst += lhs · rhs` when `accumulate`.
///
/// # Panics
/// When the shapes disagree or a view exceeds its slice: both are bugs of the caller in this
/// module, never consequences of user input (which is validated before any product is formed).
pub(super) fn matmul(
    dst: MatMut<'_>,
    lhs: MatRef<'_>,
    rhs: MatRef<'_>,
    accumulate: bool,
    threads: usize,
) {
    assert_eq!(lhs.rows, dst.rows, "lhs rows vs dst rows");
    assert_eq!(rhs.cols, dst.cols, "rhs cols vs dst cols");
    assert_eq!(lhs.cols, rhs.rows, "inner dimensions");
    lhs.check();
    rhs.check();
    assert!(
        fits(dst.data.len(), dst.rows, dst.cols, dst.cols, 1),
        "destination exceeds its slice"
    );
    let (m, n, k) = (dst.rows, dst.cols, lhs.cols);
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if !accumulate {
            dst.data[..m * n].fill(0.0);
        }
        return;
    }
    let parallelism = if threads > 1 {
        Parallelism::Rayon(threads)
    } else {
        Parallelism::None
    };
    let stride = |s: usize| s as isize;
    // SAFETY: `fits` checked above that every element (i, j) the product reads from `lhs` and
    // `rhs` and writes to `dst` lies inside the respective slice (and that the slice lengths fit
    // an isize, so the strides do too). `dst` is a unique borrow, so it aliases neither input.
    // The element type is f32, one of the types gemm supports.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.data.as_mut_ptr(),
            1,
            stride(dst.cols),
            accumulate,
            lhs.data.as_ptr(),
            stride(lhs.col_stride),
            stride(lhs.row_stride),
            rhs.data.as_ptr(),
            stride(rhs.col_stride),
            stride(rhs.row_stride),
            1.0,
            1.0,
            false,
            false,
            false,
            parallelism,
        );
    }
}

/// Most rows per block of the backward pass (`network::backward`): each block's weight-gradient
/// products run on one worker while its operands are in that core's cache, and the blocks'
/// products are added in block order. `gemm` splits a product over output blocks only, and a
/// 128 × 128 gradient over 16384 rows gained nothing from a second thread that way
/// (`profile_a_step`: 33.6 ms on one thread, 35.6 ms on two, wall time).
pub(super) const ROW_BLOCK: usize = 1024;

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(a: &[f32], b: &[f32], m: usize, k: usize, n: usize) -> Vec<f32> {
        let mut out = vec![0.0f32; m * n];
        for i in 0..m {
            for j in 0..n {
                out[i * n + j] = (0..k).map(|l| a[i * k + l] * b[l * n + j]).sum();
            }
        }
        out
    }

    #[test]
    fn products_and_transposed_views_match_a_naive_product() {
        let (m, k, n) = (7, 5, 3);
        let a: Vec<f32> = (0..m * k).map(|i| (i as f32 * 0.37).sin()).collect();
        let b: Vec<f32> = (0..k * n).map(|i| (i as f32 * 0.91).cos()).collect();
        let expected = naive(&a, &b, m, k, n);
        for threads in [1, 2] {
            let mut out = vec![0.0f32; m * n];
            matmul(
                MatMut::row_major(&mut out, m, n),
                MatRef::row_major(&a, m, k),
                MatRef::row_major(&b, k, n),
                false,
                threads,
            );
            for (x, y) in out.iter().zip(&expected) {
                assert!((x - y).abs() < 1e-5);
            }
            // Accumulating adds the same product once more.
            matmul(
                MatMut::row_major(&mut out, m, n),
                MatRef::row_major(&a, m, k),
                MatRef::row_major(&b, k, n),
                true,
                threads,
            );
            for (x, y) in out.iter().zip(&expected) {
                assert!((x - 2.0 * y).abs() < 1e-5);
            }
        }
        // (bᵀ aᵀ) = (a b)ᵀ through transposed views.
        let mut out_t = vec![0.0f32; n * m];
        matmul(
            MatMut::row_major(&mut out_t, n, m),
            MatRef::row_major(&b, k, n).t(),
            MatRef::row_major(&a, m, k).t(),
            false,
            1,
        );
        for i in 0..m {
            for j in 0..n {
                assert!((out_t[j * m + i] - expected[i * n + j]).abs() < 1e-5);
            }
        }
        // A block of rows of the right-hand side (how a layer's weight splits into the rows for
        // the carried activation, the latent and xyz).
        let mut part = vec![0.0f32; m * n];
        let a_cols = MatRef {
            data: &a[1..],
            rows: m,
            cols: 3,
            row_stride: k,
            col_stride: 1,
        };
        matmul(
            MatMut::row_major(&mut part, m, n),
            a_cols,
            MatRef::row_major(&b, k, n).rows(1, 3),
            false,
            1,
        );
        for i in 0..m {
            for j in 0..n {
                let expected: f32 = (1..4).map(|l| a[i * k + l] * b[l * n + j]).sum();
                assert!((part[i * n + j] - expected).abs() < 1e-5);
            }
        }
    }

    #[test]
    #[should_panic(expected = "exceeds its slice")]
    fn a_view_past_its_slice_is_refused() {
        let a = vec![0.0f32; 5];
        let mut out = vec![0.0f32; 4];
        matmul(
            MatMut::row_major(&mut out, 2, 2),
            MatRef::row_major(&a, 2, 3),
            MatRef::row_major(&a, 3, 2),
            false,
            1,
        );
    }
}
