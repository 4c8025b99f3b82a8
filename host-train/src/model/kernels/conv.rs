//! Convolution as matrix products over NCHW frames: the forward pass, the gradient with
//! respect to the input ("backward data") and the one with respect to the weights. A
//! transposed convolution is the backward-data pass of the convolution it inverts, so these
//! three kernels serve both (and 1-D convolutions, as frames of height 1).
//!
//! Each pass lowers a chunk of frames to columns (im2col: one row per input channel and tap,
//! one column per output position), runs one `gemm` product on it, and scatters the result;
//! chunks run in parallel on rayon's pool, each with its own scratch.

use super::gemm::{matmul, matmul_strided, MatRef};
use super::par::{each_chunk, fold};

/// Geometry of a convolution of `n` frames of `c_in x h x w` by `c_out` filters of
/// `c_in x kh x kw` (PyTorch's weight layout `(c_out, c_in, kh, kw)`), no groups or dilation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvGeom {
    pub n: usize,
    pub c_in: usize,
    pub h: usize,
    pub w: usize,
    pub c_out: usize,
    pub kh: usize,
    pub kw: usize,
    pub stride: [usize; 2],
    pub pad: [usize; 2],
}

impl ConvGeom {
    pub fn out_h(&self) -> usize {
        (self.h + 2 * self.pad[0] - self.kh) / self.stride[0] + 1
    }
    pub fn out_w(&self) -> usize {
        (self.w + 2 * self.pad[1] - self.kw) / self.stride[1] + 1
    }
    /// Multiply-adds of one pass.
    fn macs(&self) -> usize {
        self.n * self.out_frame() * self.taps()
    }
    /// Rows of the column matrix: one per input channel and tap.
    fn taps(&self) -> usize {
        self.c_in * self.kh * self.kw
    }
    /// Output positions per frame.
    fn positions(&self) -> usize {
        self.out_h() * self.out_w()
    }
    fn in_frame(&self) -> usize {
        self.c_in * self.h * self.w
    }
    fn out_frame(&self) -> usize {
        self.c_out * self.positions()
    }
    /// A 1x1 convolution with stride 1 and no padding: a frame is its own column matrix.
    fn pointwise(&self) -> bool {
        self.kh == 1 && self.kw == 1 && self.stride == [1, 1] && self.pad == [0, 0]
    }
    /// Stride 1 and a kernel taller than one row: the row-shift path (below).
    fn row_shifted(&self) -> bool {
        self.stride == [1, 1] && self.kh > 1 && self.kw > 0
    }
    /// The stride-1 convolution whose forward pass is this one's backward-data pass: from the
    /// output's space back to the input's, by the flipped kernel.
    fn flipped(&self) -> Option<ConvGeom> {
        let pad = [
            (self.kh - 1).checked_sub(self.pad[0])?,
            (self.kw - 1).checked_sub(self.pad[1])?,
        ];
        (self.stride == [1, 1]).then_some(ConvGeom {
            n: self.n,
            c_in: self.c_out,
            h: self.out_h(),
            w: self.out_w(),
            c_out: self.c_in,
            kh: self.kh,
            kw: self.kw,
            stride: [1, 1],
            pad,
        })
    }
    /// A 1-D convolution with stride 1 (height 1): the joined path (below).
    fn joined(&self) -> bool {
        self.h == 1 && self.kh == 1 && self.pad[0] == 0 && self.stride == [1, 1] && self.kw > 1
    }
    /// Rows of the row-shift column matrix: one per input channel and horizontal tap.
    fn row_taps(&self) -> usize {
        self.c_in * self.kw
    }
    /// Height of the row-shift planes: the input padded above and below.
    fn padded_h(&self) -> usize {
        self.h + 2 * self.pad[0]
    }
    /// Frames per chunk: enough columns for an efficient product (about 512), while leaving
    /// several chunks per thread when there are frames enough.
    fn chunk(&self) -> usize {
        let threads = rayon::current_num_threads().max(1);
        let wanted = 512usize.div_ceil(self.positions().max(1));
        wanted.clamp(1, (self.n / (2 * threads)).max(1))
    }
}

/// The range of output columns `ox` whose input column `ox * stride + kx - pad` lies in
/// `0..w`.
fn valid_range(w: usize, wo: usize, kx: usize, stride: usize, pad: usize) -> (usize, usize) {
    let lo = pad.saturating_sub(kx).div_ceil(stride);
    let hi = if w + pad > kx {
        ((w - 1 + pad - kx) / stride + 1).min(wo)
    } else {
        0
    };
    (lo.min(hi), hi)
}

/// Where phase `q` of a row of `w` values starts when the row is stored phase by phase for
/// stride `s` (values `q, q + s, q + 2s, ...` contiguous).
fn phase_start(w: usize, s: usize, q: usize) -> usize {
    (0..q).map(|p| (w - p.min(w)).div_ceil(s)).sum()
}

/// Frame `x` with each row stored phase by phase for stride `s`, so that a strided read of a
/// row is a contiguous one.
fn by_phase<'a>(x: &[f32], w: usize, s: usize, out: &'a mut Vec<f32>) -> &'a [f32] {
    out.resize(x.len(), 0.0);
    for (src, dst) in x.chunks(w).zip(out.chunks_mut(w)) {
        let mut at = 0;
        for q in 0..s.min(w) {
            for v in src[q..].iter().step_by(s) {
                dst[at] = *v;
                at += 1;
            }
        }
    }
    out
}

/// Writes frame `x` as columns `col0..col0 + positions` of `cols` (row stride `ld`).
/// `phased` is scratch for strided rows.
fn im2col(
    g: &ConvGeom,
    x: &[f32],
    cols: &mut [f32],
    ld: usize,
    col0: usize,
    phased: &mut Vec<f32>,
) {
    let (ho, wo) = (g.out_h(), g.out_w());
    let [sh, sw] = g.stride;
    let [ph, pw] = g.pad;
    let x = if sw > 1 {
        by_phase(x, g.w, sw, phased)
    } else {
        x
    };
    for ci in 0..g.c_in {
        let plane = &x[ci * g.h * g.w..(ci + 1) * g.h * g.w];
        for ky in 0..g.kh {
            for kx in 0..g.kw {
                let row = (ci * g.kh + ky) * g.kw + kx;
                let dst = &mut cols[row * ld + col0..row * ld + col0 + ho * wo];
                let (lo, hi) = valid_range(g.w, wo, kx, sw, pw);
                for oy in 0..ho {
                    let d = &mut dst[oy * wo..(oy + 1) * wo];
                    let iy = oy * sh + ky;
                    if iy < ph || iy - ph >= g.h {
                        d.fill(0.0);
                        continue;
                    }
                    let src = &plane[(iy - ph) * g.w..(iy - ph + 1) * g.w];
                    d[..lo].fill(0.0);
                    d[hi..].fill(0.0);
                    if hi == lo {
                        continue;
                    }
                    // Columns lo.. read input columns lo * sw + kx - pw, + sw, ...: one phase.
                    let first = lo * sw + kx - pw;
                    let at = phase_start(g.w, sw, first % sw) + first / sw;
                    copy_short(&mut d[lo..hi], &src[at..at + (hi - lo)]);
                }
            }
        }
    }
}

/// Adds columns `col0..col0 + positions` of `cols` back into frame `x` (the adjoint of
/// [`im2col`]).
fn col2im(g: &ConvGeom, cols: &[f32], ld: usize, col0: usize, x: &mut [f32]) {
    let (ho, wo) = (g.out_h(), g.out_w());
    let [sh, sw] = g.stride;
    let [ph, pw] = g.pad;
    for ci in 0..g.c_in {
        let plane = &mut x[ci * g.h * g.w..(ci + 1) * g.h * g.w];
        for ky in 0..g.kh {
            for kx in 0..g.kw {
                let row = (ci * g.kh + ky) * g.kw + kx;
                let src = &cols[row * ld + col0..row * ld + col0 + ho * wo];
                let (lo, hi) = valid_range(g.w, wo, kx, sw, pw);
                for oy in 0..ho {
                    let iy = oy * sh + ky;
                    if iy < ph || iy - ph >= g.h {
                        continue;
                    }
                    let s = &src[oy * wo..(oy + 1) * wo];
                    let d = &mut plane[(iy - ph) * g.w..(iy - ph + 1) * g.w];
                    if sw == 1 {
                        let start = lo + kx - pw;
                        for (v, &c) in d[start..start + (hi - lo)].iter_mut().zip(&s[lo..hi]) {
                            *v += c;
                        }
                    } else {
                        for (ox, &c) in s[lo..hi].iter().enumerate() {
                            d[(lo + ox) * sw + kx - pw] += c;
                        }
                    }
                }
            }
        }
    }
}

/// Copies frames `frames` of `t` (each `rows x len`) side by side into `out` (`rows x
/// frames.len() * len`).
fn gather(t: &[f32], rows: usize, len: usize, frames: usize, out: &mut Vec<f32>) {
    out.resize(rows * frames * len, 0.0);
    let ld = frames * len;
    for f in 0..frames {
        for r in 0..rows {
            out[r * ld + f * len..r * ld + (f + 1) * len]
                .iter_mut()
                .zip(&t[(f * rows + r) * len..(f * rows + r + 1) * len])
                .for_each(|(d, s)| *d = *s);
        }
    }
}

/// The inverse of [`gather`].
fn scatter(m: &[f32], rows: usize, len: usize, frames: usize, t: &mut [f32]) {
    let ld = frames * len;
    for f in 0..frames {
        for r in 0..rows {
            t[(f * rows + r) * len..(f * rows + r + 1) * len]
                .iter_mut()
                .zip(&m[r * ld + f * len..r * ld + (f + 1) * len])
                .for_each(|(d, s)| *d = *s);
        }
    }
}

/// The columns of frames `f0..f0 + frames` of `x` (`taps x frames * positions`).
fn columns(
    g: &ConvGeom,
    x: &[f32],
    f0: usize,
    frames: usize,
    cols: &mut Vec<f32>,
    phased: &mut Vec<f32>,
) {
    let (p, inf) = (g.positions(), g.in_frame());
    let ld = frames * p;
    cols.resize(g.taps() * ld, 0.0);
    for f in 0..frames {
        let frame = &x[(f0 + f) * inf..(f0 + f + 1) * inf];
        im2col(g, frame, cols, ld, f * p, phased);
    }
}

// The row-shift path (stride 1). Full im2col copies every input value `kh * kw` times. Here
// the columns hold one row per input channel and horizontal tap `kx`, each the input plane
// padded above and below (`padded_h x out_w`) and shifted by `kx`; the vertical tap `ky` is
// then an offset of `ky` rows into that matrix, so the convolution is `kh` products over a
// `kw`-fold copy instead of one product over a `kh * kw`-fold one.

/// The row-shift columns of one frame.
fn shift_columns(g: &ConvGeom, x: &[f32], cols: &mut Vec<f32>) {
    let (hp, wo, pw, ph) = (g.padded_h(), g.out_w(), g.pad[1], g.pad[0]);
    cols.resize(g.row_taps() * hp * wo, 0.0);
    for ci in 0..g.c_in {
        let plane_in = &x[ci * g.h * g.w..(ci + 1) * g.h * g.w];
        for kx in 0..g.kw {
            let plane = &mut cols[(ci * g.kw + kx) * hp * wo..][..hp * wo];
            let (lo, hi) = valid_range(g.w, wo, kx, 1, pw);
            for (iyp, d) in plane.chunks_mut(wo).enumerate() {
                if iyp < ph || iyp - ph >= g.h {
                    d.fill(0.0);
                    continue;
                }
                let src = &plane_in[(iyp - ph) * g.w..][..g.w];
                d[..lo].fill(0.0);
                d[hi..].fill(0.0);
                copy_short(&mut d[lo..hi], &src[lo + kx - pw..hi + kx - pw]);
            }
        }
    }
}

/// `dst = src` for the short rows of the column matrices (tens of values): fixed-size block
/// moves, where a slice copy of unknown length is a call to `memmove` per row.
#[inline(always)]
fn copy_short(dst: &mut [f32], src: &[f32]) {
    let mut d = dst.chunks_exact_mut(8);
    let mut s = src.chunks_exact(8);
    for (d, s) in (&mut d).zip(&mut s) {
        if let (Ok(d), Ok(s)) = (<&mut [f32; 8]>::try_from(d), <&[f32; 8]>::try_from(s)) {
            *d = *s;
        }
    }
    for (d, s) in d.into_remainder().iter_mut().zip(s.remainder()) {
        *d = *s;
    }
}

/// `dst = src` for a row of taps: fixed-size copies for the model's kernel widths, which
/// compile to a few moves where a slice copy of unknown length calls `memmove`.
#[inline(always)]
fn copy_taps(dst: &mut [f32], src: &[f32]) {
    fn fixed<const N: usize>(dst: &mut [f32], src: &[f32]) {
        if let (Ok(d), Ok(s)) = (<&mut [f32; N]>::try_from(dst), <&[f32; N]>::try_from(src)) {
            *d = *s;
        }
    }
    match dst.len() {
        3 => fixed::<3>(dst, src),
        5 => fixed::<5>(dst, src),
        _ => dst.copy_from_slice(src),
    }
}

/// The row-shift columns of one frame transposed: one row of `row_taps` per position of the
/// padded-height plane (`padded_h * out_w x row_taps`). The weight pass's product reads this
/// layout as it is, where the other would be repacked.
fn shift_rows(g: &ConvGeom, x: &[f32], out: &mut Vec<f32>) {
    let (hp, wo, kp, pw, ph) = (g.padded_h(), g.out_w(), g.row_taps(), g.pad[1], g.pad[0]);
    out.resize(hp * wo * kp, 0.0);
    for (iyp, rows) in out.chunks_mut(wo * kp).enumerate() {
        if iyp < ph || iyp - ph >= g.h {
            rows.fill(0.0);
            continue;
        }
        let iy = iyp - ph;
        for (ox, row) in rows.chunks_mut(kp).enumerate() {
            for ci in 0..g.c_in {
                let src = &x[(ci * g.h + iy) * g.w..][..g.w];
                let taps = &mut row[ci * g.kw..(ci + 1) * g.kw];
                if ox >= pw && ox - pw + g.kw <= g.w {
                    copy_taps(taps, &src[ox - pw..ox - pw + g.kw]);
                } else {
                    for (kx, t) in taps.iter_mut().enumerate() {
                        let ix = ox + kx;
                        *t = if ix < pw || ix - pw >= g.w {
                            0.0
                        } else {
                            src[ix - pw]
                        };
                    }
                }
            }
        }
    }
}

/// The transpose of [`columns`]: frames `f0..f0 + frames` of `x` as one row of taps per output
/// position (`frames * positions x taps`), read by the weight pass's product as it is.
fn rows(g: &ConvGeom, x: &[f32], f0: usize, frames: usize, out: &mut Vec<f32>) {
    let (ho, wo, k, inf) = (g.out_h(), g.out_w(), g.taps(), g.in_frame());
    let [sh, sw] = g.stride;
    let [ph, pw] = g.pad;
    out.resize(frames * ho * wo * k, 0.0);
    for (f, frame_rows) in out.chunks_mut(ho * wo * k).enumerate() {
        let frame = &x[(f0 + f) * inf..(f0 + f + 1) * inf];
        for (pos, row) in frame_rows.chunks_mut(k).enumerate() {
            let (oy, ox) = (pos / wo, pos % wo);
            let x0 = ox * sw;
            for ci in 0..g.c_in {
                for ky in 0..g.kh {
                    let taps = &mut row[(ci * g.kh + ky) * g.kw..][..g.kw];
                    let iy = oy * sh + ky;
                    if iy < ph || iy - ph >= g.h {
                        taps.fill(0.0);
                        continue;
                    }
                    let src = &frame[(ci * g.h + iy - ph) * g.w..][..g.w];
                    if x0 >= pw && x0 - pw + g.kw <= g.w {
                        copy_taps(taps, &src[x0 - pw..x0 - pw + g.kw]);
                    } else {
                        for (kx, t) in taps.iter_mut().enumerate() {
                            let ix = x0 + kx;
                            *t = if ix < pw || ix - pw >= g.w {
                                0.0
                            } else {
                                src[ix - pw]
                            };
                        }
                    }
                }
            }
        }
    }
}

/// Vertical tap `ky`'s view of the row-shift columns: `row_taps x positions`.
fn shift_view<'a>(g: &ConvGeom, cols: &'a [f32], ky: usize) -> MatRef<'a> {
    let (hp, wo) = (g.padded_h(), g.out_w());
    MatRef {
        data: &cols[ky * wo..],
        rows: g.row_taps(),
        cols: g.out_h() * wo,
        row_stride: hp * wo,
        col_stride: 1,
    }
}

/// The weights by vertical tap, `[ky][c_out][c_in * kw + kx]`, from PyTorch's layout.
fn weights_by_row(g: &ConvGeom, w: &[f32]) -> Vec<f32> {
    let mut out = vec![0.0; w.len()];
    for co in 0..g.c_out {
        for ci in 0..g.c_in {
            for ky in 0..g.kh {
                for kx in 0..g.kw {
                    out[(ky * g.c_out + co) * g.row_taps() + ci * g.kw + kx] =
                        w[((co * g.c_in + ci) * g.kh + ky) * g.kw + kx];
                }
            }
        }
    }
    out
}

/// The inverse of [`weights_by_row`].
fn weights_from_rows(g: &ConvGeom, wr: &[f32]) -> Vec<f32> {
    let mut out = vec![0.0; wr.len()];
    for co in 0..g.c_out {
        for ci in 0..g.c_in {
            for ky in 0..g.kh {
                for kx in 0..g.kw {
                    out[((co * g.c_in + ci) * g.kh + ky) * g.kw + kx] =
                        wr[(ky * g.c_out + co) * g.row_taps() + ci * g.kw + kx];
                }
            }
        }
    }
    out
}

/// The weights of [`ConvGeom::flipped`]: `(c_in, c_out, kh, kw)`, each kernel rotated by 180°.
fn flipped_weights(g: &ConvGeom, w: &[f32]) -> Vec<f32> {
    let mut out = vec![0.0; w.len()];
    for co in 0..g.c_out {
        for ci in 0..g.c_in {
            for ky in 0..g.kh {
                for kx in 0..g.kw {
                    out[((ci * g.c_out + co) * g.kh + (g.kh - 1 - ky)) * g.kw + (g.kw - 1 - kx)] =
                        w[((co * g.c_in + ci) * g.kh + ky) * g.kw + kx];
                }
            }
        }
    }
    out
}

/// [`forward`] on the row-shift path, one frame per product.
fn forward_shifted(g: &ConvGeom, x: &[f32], w: &[f32], y: &mut [f32]) {
    let (p, inf, kp) = (g.positions(), g.in_frame(), g.row_taps());
    let wr = weights_by_row(g, w);
    each_chunk(y, g.out_frame(), g.macs(), Vec::new, |cols, f, yf| {
        shift_columns(g, &x[f * inf..(f + 1) * inf], cols);
        for ky in 0..g.kh {
            let wk = MatRef::rows(&wr[ky * g.c_out * kp..(ky + 1) * g.c_out * kp], g.c_out, kp);
            // y^T = cols^T w^T: the positions run down gemm's tall micro-tiles.
            matmul_strided(yf, [1, p], ky > 0, shift_view(g, cols, ky).t(), wk.t());
        }
    });
}

/// [`backward_weight`] on the row-shift path: the weight gradient by vertical tap.
fn weight_shifted(g: &ConvGeom, x: &[f32], dy: &[f32]) -> (Vec<f32>, Vec<f32>) {
    let (p, inf, of, kp) = (g.positions(), g.in_frame(), g.out_frame(), g.row_taps());
    let zero = || (vec![0.0f32; g.c_out * g.kh * kp], vec![0.0f32; g.c_out]);
    let ((dwr, db), _) = fold(
        g.n,
        g.macs(),
        || (zero(), Vec::new()),
        |((mut dwr, mut db), mut cols), f| {
            shift_rows(g, &x[f * inf..(f + 1) * inf], &mut cols);
            let dyf = MatRef::rows(&dy[f * of..(f + 1) * of], g.c_out, p);
            for ky in 0..g.kh {
                let d = &mut dwr[ky * g.c_out * kp..(ky + 1) * g.c_out * kp];
                // dw^T = cols dy^T, cols column-major: tap ky starts ky rows down.
                let view = MatRef {
                    data: &cols[ky * g.out_w() * kp..],
                    rows: kp,
                    cols: p,
                    row_stride: 1,
                    col_stride: kp,
                };
                matmul_strided(d, [1, kp], true, view, dyf.t());
            }
            for (d, row) in db.iter_mut().zip(dyf.data.chunks(p)) {
                *d += row.iter().sum::<f32>();
            }
            ((dwr, db), cols)
        },
        |(a, cols), (b, _)| (add_pairs(a, b), cols),
    );
    (weights_from_rows(g, &dwr), db)
}

fn add_pairs(
    (mut a, mut b): (Vec<f32>, Vec<f32>),
    (c, d): (Vec<f32>, Vec<f32>),
) -> (Vec<f32>, Vec<f32>) {
    a.iter_mut().zip(&c).for_each(|(x, y)| *x += y);
    b.iter_mut().zip(&d).for_each(|(x, y)| *x += y);
    (a, b)
}

// The joined path (1-D, stride 1). A chunk of sequences is laid end to end per channel, each
// padded on both sides, so that tap `kx` of every output is the same offset `kx` into that
// row: the convolution is `kw` products over the joined input itself, with no column matrix.
// The outputs at the seams (the last `kw - 1` of each padded sequence) are computed and
// dropped.

/// Sequences `s0..s1` of `x` joined per channel: `c_in x (s1 - s0) * padded + kw` (the tail
/// keeps the last tap's view in bounds).
fn join(g: &ConvGeom, x: &[f32], s0: usize, s1: usize, out: &mut Vec<f32>) -> usize {
    let lp = g.w + 2 * g.pad[1];
    let row = (s1 - s0) * lp + g.kw;
    out.clear();
    out.resize(g.c_in * row, 0.0);
    for ci in 0..g.c_in {
        for s in s0..s1 {
            let src = &x[(s * g.c_in + ci) * g.w..][..g.w];
            let at = ci * row + (s - s0) * lp + g.pad[1];
            copy_short(&mut out[at..at + g.w], src);
        }
    }
    row
}

/// Weights by tap, `[kx][c_out][c_in]`, from `(c_out, c_in, 1, kw)`.
fn weights_by_tap(g: &ConvGeom, w: &[f32]) -> Vec<f32> {
    let mut out = vec![0.0; w.len()];
    for co in 0..g.c_out {
        for ci in 0..g.c_in {
            for kx in 0..g.kw {
                out[(kx * g.c_out + co) * g.c_in + ci] = w[(co * g.c_in + ci) * g.kw + kx];
            }
        }
    }
    out
}

/// Sequences per chunk of the joined path: a few chunks per thread.
fn joined_chunk(g: &ConvGeom) -> usize {
    g.n.div_ceil(4 * rayon::current_num_threads().max(1)).max(1)
}

/// [`forward`] on the joined path.
fn forward_joined(g: &ConvGeom, x: &[f32], w: &[f32], y: &mut [f32]) {
    let (lo, of, lp) = (g.out_w(), g.out_frame(), g.w + 2 * g.pad[1]);
    let wk = weights_by_tap(g, w);
    let per = joined_chunk(g);
    each_chunk(
        y,
        per * of,
        g.macs(),
        || (Vec::new(), Vec::new()),
        |(joined, wide), c, ychunk| {
            let (s0, s1) = (c * per, c * per + ychunk.len() / of);
            let row = join(g, x, s0, s1, joined);
            let m = (s1 - s0) * lp;
            wide.resize(g.c_out * m, 0.0);
            for kx in 0..g.kw {
                let taps = MatRef {
                    data: &joined[kx..],
                    rows: m,
                    cols: g.c_in,
                    row_stride: 1,
                    col_stride: row,
                };
                let wkx = MatRef::rows(
                    &wk[kx * g.c_out * g.c_in..][..g.c_out * g.c_in],
                    g.c_out,
                    g.c_in,
                );
                // wide^T = joined^T w^T: the joined positions run down gemm's tall micro-tiles.
                matmul_strided(wide, [1, m], kx > 0, taps, wkx.t());
            }
            for (i, yrow) in ychunk.chunks_mut(lo).enumerate() {
                let (s, co) = (i / g.c_out, i % g.c_out);
                copy_short(yrow, &wide[co * m + s * lp..][..lo]);
            }
        },
    );
}

/// [`backward_weight`] on the joined path.
fn weight_joined(g: &ConvGeom, x: &[f32], dy: &[f32]) -> (Vec<f32>, Vec<f32>) {
    let (lo, lp) = (g.out_w(), g.w + 2 * g.pad[1]);
    let per = joined_chunk(g);
    let zero = || (vec![0.0f32; g.c_out * g.c_in * g.kw], vec![0.0f32; g.c_out]);
    let ((dwk, db), ..) = fold(
        g.n.div_ceil(per),
        g.macs(),
        || (zero(), Vec::new(), Vec::new()),
        |((mut dwk, mut db), mut joined, mut wide), c| {
            let (s0, s1) = (c * per, (c * per + per).min(g.n));
            let row = join(g, x, s0, s1, &mut joined);
            let m = (s1 - s0) * lp;
            // dy in the joined layout, zero at the seams.
            wide.clear();
            wide.resize(g.c_out * m, 0.0);
            for s in s0..s1 {
                for co in 0..g.c_out {
                    let src = &dy[(s * g.c_out + co) * lo..][..lo];
                    copy_short(&mut wide[co * m + (s - s0) * lp..][..lo], src);
                    db[co] += src.iter().sum::<f32>();
                }
            }
            let dym = MatRef::rows(&wide, g.c_out, m);
            for kx in 0..g.kw {
                let taps_t = MatRef {
                    data: &joined[kx..],
                    rows: m,
                    cols: g.c_in,
                    row_stride: 1,
                    col_stride: row,
                };
                let d = &mut dwk[kx * g.c_out * g.c_in..][..g.c_out * g.c_in];
                matmul(d, true, dym, taps_t);
            }
            ((dwk, db), joined, wide)
        },
        |(a, j, w), (b, ..)| (add_pairs(a, b), j, w),
    );
    let mut dw = vec![0.0; dwk.len()];
    for co in 0..g.c_out {
        for ci in 0..g.c_in {
            for kx in 0..g.kw {
                dw[(co * g.c_in + ci) * g.kw + kx] = dwk[(kx * g.c_out + co) * g.c_in + ci];
            }
        }
    }
    (dw, db)
}

/// `y = conv(x, w) + bias`: `x (n, c_in, h, w)`, `w (c_out, c_in, kh, kw)`, `y (n, c_out,
/// out_h, out_w)`.
pub fn forward(g: &ConvGeom, x: &[f32], w: &[f32], bias: Option<&[f32]>) -> Vec<f32> {
    let (p, of, k) = (g.positions(), g.out_frame(), g.taps());
    let nb = g.chunk();
    let mut y = vec![0.0f32; g.n * of];
    if g.row_shifted() || g.joined() {
        if g.joined() {
            forward_joined(g, x, w, &mut y);
        } else {
            forward_shifted(g, x, w, &mut y);
        }
        if let Some(b) = bias {
            for (row, &bv) in y.chunks_mut(p).zip(b.iter().cycle()) {
                row.iter_mut().for_each(|v| *v += bv);
            }
        }
        return y;
    }
    let weights = MatRef::rows(w, g.c_out, k);
    each_chunk(
        &mut y,
        nb * of,
        g.macs(),
        || (Vec::new(), Vec::new(), Vec::new()),
        |(cols, tmp, phased), ci, ychunk| {
            let f0 = ci * nb;
            let frames = ychunk.len() / of;
            if frames == 1 && g.pointwise() {
                let frame = &x[f0 * g.in_frame()..(f0 + 1) * g.in_frame()];
                matmul(ychunk, false, weights, MatRef::rows(frame, k, p));
            } else {
                columns(g, x, f0, frames, cols, phased);
                let cm = MatRef::rows(cols, k, frames * p);
                if frames == 1 {
                    matmul_strided(ychunk, [1, p], false, cm.t(), weights.t());
                } else {
                    tmp.resize(g.c_out * frames * p, 0.0);
                    matmul_strided(tmp, [1, frames * p], false, cm.t(), weights.t());
                    scatter(tmp, g.c_out, p, frames, ychunk);
                }
            }
            if let Some(b) = bias {
                for (row, &bv) in ychunk.chunks_mut(p).zip(b.iter().cycle()) {
                    row.iter_mut().for_each(|v| *v += bv);
                }
            }
        },
    );
    y
}

/// The gradient of [`forward`] with respect to `x`, from the output gradient `dy`.
pub fn backward_data(g: &ConvGeom, dy: &[f32], w: &[f32]) -> Vec<f32> {
    // Stride 1: the forward pass of the flipped kernel (column copies, no scatter-add).
    if let Some(f) = g.flipped() {
        return forward(&f, dy, &flipped_weights(g, w), None);
    }
    let (p, of, k, inf) = (g.positions(), g.out_frame(), g.taps(), g.in_frame());
    let nb = g.chunk();
    let mut dx = vec![0.0f32; g.n * inf];
    let weights_t = MatRef::rows(w, g.c_out, k).t();
    each_chunk(
        &mut dx,
        nb * inf,
        g.macs(),
        || (Vec::new(), Vec::new()),
        |(dyc, dcols), ci, dxchunk| {
            let f0 = ci * nb;
            let frames = dxchunk.len() / inf;
            let dy_frames = &dy[f0 * of..(f0 + frames) * of];
            if frames == 1 && g.pointwise() {
                matmul(
                    dxchunk,
                    false,
                    weights_t,
                    MatRef::rows(dy_frames, g.c_out, p),
                );
                return;
            }
            let dym = if frames == 1 {
                MatRef::rows(dy_frames, g.c_out, p)
            } else {
                gather(dy_frames, g.c_out, p, frames, dyc);
                MatRef::rows(dyc, g.c_out, frames * p)
            };
            dcols.resize(k * frames * p, 0.0);
            matmul(dcols, false, weights_t, dym);
            for f in 0..frames {
                col2im(
                    g,
                    dcols,
                    frames * p,
                    f * p,
                    &mut dxchunk[f * inf..(f + 1) * inf],
                );
            }
        },
    );
    dx
}

/// The gradients of [`forward`] with respect to the weights `(c_out, c_in, kh, kw)` and the
/// bias `(c_out)`, from the input `x` and the output gradient `dy`.
pub fn backward_weight(g: &ConvGeom, x: &[f32], dy: &[f32]) -> (Vec<f32>, Vec<f32>) {
    if g.row_shifted() {
        return weight_shifted(g, x, dy);
    }
    // The joined weight pass beats the column one only while the channels are few (measured
    // on the U-Net's layers; `conv_rates` below).
    if g.joined() && g.c_in * g.c_out <= 64 * 64 {
        return weight_joined(g, x, dy);
    }
    let (p, of, k) = (g.positions(), g.out_frame(), g.taps());
    let nb = g.chunk();
    let chunks = g.n.div_ceil(nb);
    let zero = || (vec![0.0f32; g.c_out * k], vec![0.0f32; g.c_out]);
    fold(
        chunks,
        g.macs(),
        || (zero(), Vec::new(), Vec::new()),
        |((mut dw, mut db), mut cols, mut dyc), ci| {
            let f0 = ci * nb;
            let frames = nb.min(g.n - f0);
            let dy_frames = &dy[f0 * of..(f0 + frames) * of];
            let dym = if frames == 1 {
                MatRef::rows(dy_frames, g.c_out, p)
            } else {
                gather(dy_frames, g.c_out, p, frames, &mut dyc);
                MatRef::rows(&dyc, g.c_out, frames * p)
            };
            let xm = if frames == 1 && g.pointwise() {
                MatRef::rows(&x[f0 * g.in_frame()..(f0 + 1) * g.in_frame()], k, p)
            } else {
                rows(g, x, f0, frames, &mut cols);
                MatRef::rows(&cols, frames * p, k).t()
            };
            // dw^T = cols dy^T: the long side (taps) runs down gemm's tall micro-tiles.
            matmul_strided(&mut dw, [1, k], true, xm, dym.t());
            for (d, row) in db.iter_mut().zip(dym.data.chunks(frames * p)) {
                *d += row.iter().sum::<f32>();
            }
            ((dw, db), cols, dyc)
        },
        |(a, c, d), (b, ..)| (add_pairs(a, b), c, d),
    )
    .0
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The convolution by its definition, one multiply-add at a time.
    fn direct(g: &ConvGeom, x: &[f32], w: &[f32]) -> Vec<f32> {
        let (ho, wo) = (g.out_h(), g.out_w());
        let mut y = vec![0.0; g.n * g.c_out * ho * wo];
        for n in 0..g.n {
            for co in 0..g.c_out {
                for oy in 0..ho {
                    for ox in 0..wo {
                        let mut s = 0.0;
                        for ci in 0..g.c_in {
                            for ky in 0..g.kh {
                                for kx in 0..g.kw {
                                    let iy = (oy * g.stride[0] + ky) as isize - g.pad[0] as isize;
                                    let ix = (ox * g.stride[1] + kx) as isize - g.pad[1] as isize;
                                    if iy < 0 || ix < 0 || iy >= g.h as isize || ix >= g.w as isize
                                    {
                                        continue;
                                    }
                                    s += x[((n * g.c_in + ci) * g.h + iy as usize) * g.w
                                        + ix as usize]
                                        * w[((co * g.c_in + ci) * g.kh + ky) * g.kw + kx];
                                }
                            }
                        }
                        y[((n * g.c_out + co) * ho + oy) * wo + ox] = s;
                    }
                }
            }
        }
        y
    }

    fn values(n: usize, seed: f32) -> Vec<f32> {
        (0..n).map(|i| ((i as f32 + seed) * 0.7311).sin()).collect()
    }

    fn geoms() -> Vec<ConvGeom> {
        let g = |n, c_in, h, w, c_out, kh, kw, s: usize, p: usize| ConvGeom {
            n,
            c_in,
            h,
            w,
            c_out,
            kh,
            kw,
            stride: [s, s],
            pad: [p, p],
        };
        vec![
            g(3, 2, 7, 6, 4, 3, 3, 1, 1),
            g(5, 3, 9, 9, 2, 3, 3, 2, 1),
            g(2, 4, 6, 6, 3, 5, 5, 1, 2),
            g(9, 4, 5, 5, 3, 1, 1, 1, 0),
            g(2, 3, 4, 4, 2, 4, 4, 2, 1),
            ConvGeom {
                h: 1,
                kh: 1,
                stride: [1, 2],
                pad: [0, 1],
                ..g(40, 3, 1, 8, 5, 1, 3, 1, 0)
            },
            ConvGeom {
                h: 1,
                kh: 1,
                pad: [0, 2],
                ..g(11, 3, 1, 7, 4, 1, 5, 1, 0)
            },
        ]
    }

    /// `<forward(x), v> = <x, backward_data(v)>` and `<forward(x), v>` is linear in `w` with
    /// gradient `backward_weight(x, v)`: the two backward kernels are the adjoints of the
    /// forward one, which itself matches the definition.
    #[test]
    fn forward_matches_the_definition_and_the_backward_passes_are_its_adjoints() {
        for g in geoms() {
            let x = values(g.n * g.c_in * g.h * g.w, 0.0);
            let w = values(g.c_out * g.c_in * g.kh * g.kw, 3.0);
            let b = values(g.c_out, 7.0);
            let y = forward(&g, &x, &w, Some(&b));
            let want = direct(&g, &x, &w);
            let p = g.out_h() * g.out_w();
            for (i, (a, d)) in y.iter().zip(&want).enumerate() {
                let bias = b[(i / p) % g.c_out];
                assert!((a - d - bias).abs() < 1e-4, "{g:?} forward at {i}");
            }
            let v = values(y.len(), 11.0);
            let dot = |a: &[f32], b: &[f32]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f32>();
            let yv = dot(&want, &v);
            let dx = backward_data(&g, &v, &w);
            assert!(
                (dot(&x, &dx) - yv).abs() < 1e-3 * yv.abs().max(1.0),
                "{g:?} data"
            );
            let (dw, db) = backward_weight(&g, &x, &v);
            assert!(
                (dot(&w, &dw) - yv).abs() < 1e-3 * yv.abs().max(1.0),
                "{g:?} weight"
            );
            for (co, d) in db.iter().enumerate() {
                let s: f32 = (0..g.n)
                    .flat_map(|n| v[(n * g.c_out + co) * p..(n * g.c_out + co + 1) * p].iter())
                    .sum();
                assert!((d - s).abs() < 1e-3, "{g:?} bias");
            }
        }
    }
}

#[cfg(test)]
mod timing {
    use super::*;

    /// Not a test: `cargo test --release -p crossway-train conv_rates -- --ignored --nocapture`
    /// prints multiply-adds per second of each pass on the decoder's largest layers.
    #[test]
    #[ignore]
    fn conv_rates() {
        let g = |n, c_in, h, c_out, k: usize| ConvGeom {
            n,
            c_in,
            h,
            w: h,
            c_out,
            kh: k,
            kw: k,
            stride: [1, 1],
            pad: [k / 2, k / 2],
        };
        let seq = |n, c_in, l, c_out| ConvGeom {
            h: 1,
            w: l,
            kh: 1,
            pad: [0, 2],
            ..g(n, c_in, 1, c_out, 5)
        };
        let s2 = |n, c_in, h, c_out| ConvGeom {
            stride: [2, 2],
            pad: [1, 1],
            ..g(n, c_in, h, c_out, 3)
        };
        for g in [
            g(128, 16, 32, 16, 5),
            g(128, 48, 16, 16, 5),
            g(128, 32, 8, 32, 5),
            g(128, 32, 21, 32, 3),
            s2(128, 3, 84, 16),
            s2(128, 16, 42, 32),
            s2(128, 32, 21, 64),
            seq(64, 32, 16, 32),
            seq(64, 64, 8, 64),
            seq(64, 128, 4, 128),
            seq(64, 256, 4, 128),
        ] {
            let x = vec![0.5f32; g.n * g.c_in * g.h * g.w];
            let w = vec![0.25f32; g.c_out * g.c_in * g.kh * g.kw];
            let macs = (g.n * g.out_h() * g.out_w() * g.c_out * g.c_in * g.kh * g.kw) as f64;
            let time = |f: &mut dyn FnMut()| {
                f();
                let t = std::time::Instant::now();
                for _ in 0..5 {
                    f();
                }
                t.elapsed().as_secs_f64() / 5.0
            };
            let mut y = Vec::new();
            let tf = time(&mut || y = forward(&g, &x, &w, None));
            let td = time(&mut || {
                backward_data(&g, &y, &w);
            });
            let tw = time(&mut || {
                backward_weight(&g, &x, &y);
            });
            println!(
                "{:?}x{}x{} k{} s{}: fwd {:.1} ms ({:.1} GMAC/s), data {:.1} ms ({:.1}), weight {:.1} ms ({:.1})",
                [g.c_in, g.c_out], g.h, g.w, g.kh, g.stride[0],
                tf * 1e3, macs / tf / 1e9, td * 1e3, macs / td / 1e9, tw * 1e3, macs / tw / 1e9
            );
        }
    }
}
