//! The plane path, for small planes (the decoder's 4x4 layers): a frame's convolution
//! is one fixed linear map from its `c_in * h * w` inputs to its `c_out * out_h * out_w`
//! outputs, the plane matrix `M`, whose `(co, ci)` block holds weight `(co, ci, ky, kx)`
//! wherever tap `(ky, kx)` of an output position lands inside the input plane. All frames then
//! share three large products, `Y = X M^T`, `dX = dY M` and `dM = dY^T X` (then folded back
//! onto the taps), where the other paths run one small product per frame, whose per-row
//! overhead, not arithmetic, sets the cost at these sizes (docs/training-speed.md). `M` holds
//! the padding's zeros too, so the path pays off only while the plane is small: at 4x4 with a
//! 5x5 kernel it has fewer entries than im2col's columns have taps.

use super::ConvGeom;
use crate::gemm::{matmul, matmul_strided, MatRef};
use crate::par::{each_chunk, PARTS};

/// `f(row, col, weight)` for every nonzero of the plane matrix: row `co * positions + p` (an
/// output), column `ci * h * w + q` (an input), `weight` the index of `(co, ci, ky, kx)` in
/// PyTorch's layout. The one definition of `M`, read by the forward passes and the weight
/// pass alike, in a fixed order.
fn for_each_tap(g: &ConvGeom, mut f: impl FnMut(usize, usize, usize)) {
    let (ho, wo, q) = (g.out_h(), g.out_w(), g.h * g.w);
    // The input index that tap `k` of output `o` reads along one axis, if inside the plane.
    let input = |o: usize, k: usize, axis: usize, size: usize| {
        (o * g.stride[axis] + k)
            .checked_sub(g.pad[axis])
            .filter(|&i| i < size)
    };
    for co in 0..g.c_out {
        for ci in 0..g.c_in {
            let w0 = (co * g.c_in + ci) * g.kh * g.kw;
            for oy in 0..ho {
                for ox in 0..wo {
                    let row = co * ho * wo + oy * wo + ox;
                    for ky in 0..g.kh {
                        let Some(iy) = input(oy, ky, 0, g.h) else {
                            continue;
                        };
                        for kx in 0..g.kw {
                            if let Some(ix) = input(ox, kx, 1, g.w) {
                                f(row, ci * q + iy * g.w + ix, w0 + ky * g.kw + kx);
                            }
                        }
                    }
                }
            }
        }
    }
}

/// The plane matrix of weights `w`, `(c_out * positions) x (c_in * h * w)`, stored
/// column-major when `by_columns`, else row-major: so that the left operand of each product
/// (`M` in the forward pass, `M^T` in the data pass) is column-major, which gemm ran about 3x
/// faster than the other layout on the 4x4 layers.
fn plane_matrix(g: &ConvGeom, w: &[f32], by_columns: bool) -> Vec<f32> {
    let (rows, cols) = (g.out_frame(), g.in_frame());
    let mut m = vec![0.0f32; rows * cols];
    if by_columns {
        for_each_tap(g, |r, c, i| m[c * rows + r] = w[i]);
    } else {
        for_each_tap(g, |r, c, i| m[r * cols + c] = w[i]);
    }
    m
}

/// Frames per product: the frames cut into [`PARTS`] chunks, a function of the shape alone.
fn frames_per_chunk(g: &ConvGeom) -> usize {
    g.n.div_ceil(PARTS).max(1)
}

/// `dst (frames x b.rows) = src (frames x b.cols) b^T` for each chunk of frames: `b` the
/// plane matrix or its transpose, column-major ([`plane_matrix`]). Written as `dst^T =
/// b src^T`, so the long side of the plane matrix runs down gemm's tall micro-tiles. (Cutting
/// by the rows of `b` instead, every frame in each product, measured 1.3x to 2x slower.)
fn per_frames(g: &ConvGeom, dst: &mut [f32], src: &[f32], b: MatRef<'_>) {
    let (out_len, in_len) = (b.rows, b.cols);
    let f = frames_per_chunk(g);
    let work = g.n * out_len * in_len;
    each_chunk(
        dst,
        f * out_len,
        work,
        || (),
        |_, i, d| {
            let frames = d.len() / out_len;
            let s = MatRef::rows(&src[i * f * in_len..][..frames * in_len], frames, in_len);
            matmul_strided(d, [1, out_len], false, b, s.t());
        },
    );
}

/// [`forward`](super::forward) on the plane path.
pub(super) fn forward(g: &ConvGeom, x: &[f32], w: &[f32], y: &mut [f32]) {
    let m = plane_matrix(g, w, true);
    per_frames(g, y, x, MatRef::rows(&m, g.in_frame(), g.out_frame()).t());
}

/// [`backward_data`](super::backward_data) on the plane path: `dX = dY M`.
pub(super) fn backward_data(g: &ConvGeom, dy: &[f32], w: &[f32]) -> Vec<f32> {
    let m = plane_matrix(g, w, false);
    let mut dx = vec![0.0f32; g.n * g.in_frame()];
    per_frames(
        g,
        &mut dx,
        dy,
        MatRef::rows(&m, g.out_frame(), g.in_frame()).t(),
    );
    dx
}

/// [`backward_weight`](super::backward_weight) on the plane path: `dM = dY^T X` over all
/// frames (rows cut by output channels, each row's sum one product over every frame), then
/// each weight the sum of its entries of `dM`.
pub(super) fn backward_weight(g: &ConvGeom, x: &[f32], dy: &[f32]) -> (Vec<f32>, Vec<f32>) {
    let (p, rows, cols) = (g.positions(), g.out_frame(), g.in_frame());
    let mut dm = vec![0.0f32; rows * cols];
    let chunk_rows = g.c_out.div_ceil(PARTS) * p;
    let xs = MatRef::rows(x, g.n, cols);
    each_chunk(
        &mut dm,
        chunk_rows * cols,
        g.n * rows * cols,
        || (),
        |_, i, d| {
            let r0 = i * chunk_rows;
            let n_rows = d.len() / cols;
            let dyt = MatRef {
                data: &dy[r0..],
                rows: n_rows,
                cols: g.n,
                row_stride: 1,
                col_stride: rows,
            };
            matmul(d, false, dyt, xs);
        },
    );
    let mut dw = vec![0.0f32; g.c_out * g.c_in * g.kh * g.kw];
    for_each_tap(g, |r, c, i| dw[i] += dm[r * cols + c]);
    let mut db = vec![0.0f32; g.c_out];
    for frame in dy.chunks(rows) {
        for (d, plane) in db.iter_mut().zip(frame.chunks(p)) {
            *d += plane.iter().sum::<f32>();
        }
    }
    (dw, db)
}
