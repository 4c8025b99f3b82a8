//! int8 2-D convolution on square maps (the encoder's trunk: 3x3 stride 1 and 2, 1x1).
//!
//! **Weight layout (model format 4): tap-major**, `(c_out, k, k, c_in)`
//! ([`conv2d_weights_tap_major`]), so a pixel's im2col column is `k` runs of `k c_in` values,
//! one per kernel row, each contiguous in a channel-last copy of the input. When `c_in` is a
//! multiple of 4, the `k` input rows under each output row are written once, channel-last,
//! padded and packed (`mat_mult` docs), and each column is copied out of that band; otherwise
//! (the 3-channel first conv) columns are gathered through a tap-offset table. Then every
//! weight row against each quad of four pixels of the output row.

use super::dsp::{OutputRows, WeightRows};
use super::mat_mult::{pack_gather, pack_group, quad_words, rows_times_columns, Packer};
use super::{QFilter, QTensor};
use crate::nn::Conv2dGeom;

/// Reorders conv2d weights from PyTorch's `(c_out, c_in, k, k)` (`src`) into the tap-major
/// `(c_out, k, k, c_in)` the int8 kernel reads (`dst`, the same length): the one definition of
/// that layout, used by the exporter and the tests.
pub fn conv2d_weights_tap_major<T: Copy>(g: Conv2dGeom, src: &[T], dst: &mut [T]) {
    let (c_in, k) = (g.c_in, g.kernel);
    for o in 0..g.c_out {
        for ky in 0..k {
            for kx in 0..k {
                for i in 0..c_in {
                    dst[((o * k + ky) * k + kx) * c_in + i] =
                        src[((o * c_in + i) * k + ky) * k + kx];
                }
            }
        }
    }
}

/// Words of scratch [`conv2d_s8`] needs on inputs of side `s_in`: a quad of `c_in k k` values
/// and the packed band of input rows (or, for `c_in` not a multiple of 4, the tap offsets).
pub const fn conv2d_s8_scratch_len(g: Conv2dGeom, s_in: usize) -> usize {
    let k = g.c_in * g.kernel * g.kernel;
    let band = g.kernel * (s_in + 2 * g.padding) * g.c_in / 2;
    quad_words(k) + if band > k { band } else { k }
}

/// `acc (c_out, s_out, s_out) = bias + conv2d(x - zp_x)` on square maps, weights tap-major
/// ([`conv2d_weights_tap_major`]) int8; `cols` holds [`conv2d_s8_scratch_len`] words.
pub fn conv2d_s8(
    g: Conv2dGeom,
    input: QTensor<'_>,
    filter: QFilter<'_>,
    acc: &mut [i32],
    cols: &mut [i32],
) {
    let QTensor {
        data: x,
        size: s_in,
        ..
    } = input;
    let QFilter { weights: w, bias } = filter;
    let s_out = g.out_size(s_in);
    let plane = s_out * s_out;
    let k = g.c_in * g.kernel * g.kernel;
    let (quad, rest) = cols[..conv2d_s8_scratch_len(g, s_in)].split_at_mut(quad_words(k));
    let w = &w.as_bytes()[..g.c_out * k];
    let x = &x[..g.c_in * s_in * s_in];
    let input = QTensor { data: x, ..input };
    let weights = WeightRows {
        w,
        rows: g.c_out,
        row_step: k,
        bias,
    };
    if g.c_in % 4 == 0 {
        banded(g, input, weights, acc, quad, rest);
        return;
    }
    let offsets = &mut rest[..k];
    let (kw, c_in) = (g.kernel, g.c_in);
    for (j, o) in offsets.iter_mut().enumerate() {
        let (ky, kx, i) = (j / c_in / kw, j / c_in % kw, j % c_in);
        *o = (i * s_in * s_in + ky * s_in + kx) as i32;
    }
    let mut p = 0;
    while p < plane {
        let n = (plane - p).min(4);
        for lane in 0..n {
            let q = p + lane;
            column(g, input, q / s_out, q % s_out, offsets, quad, lane);
        }
        let pos = [p, p + 1, p + 2, p + 3];
        let out = OutputRows {
            acc: &mut *acc,
            stride: plane,
        };
        rows_times_columns(weights, quad, pos, n, out);
        p += 4;
    }
}

/// The `c_in % 4 == 0` path: a band of `k` input rows a output row, channel-last and packed.
fn banded(
    g: Conv2dGeom,
    input: QTensor<'_>,
    weights: WeightRows<'_>,
    acc: &mut [i32],
    quad: &mut [i32],
    band: &mut [i32],
) {
    let QTensor {
        data: x,
        size: s_in,
        zero_point: zp_x,
    } = input;
    let (c_in, kw, pad) = (g.c_in, g.kernel, g.padding);
    let (s_out, step, width) = (g.out_size(s_in), c_in / 2, s_in + 2 * pad);
    let (plane_in, plane) = (s_in * s_in, s_out * s_out);
    let band = &mut band[..kw * width * step];
    let run = kw * step;
    for oy in 0..s_out {
        for (ky, row) in band.chunks_exact_mut(width * step).enumerate() {
            let iy = (oy * g.stride + ky).checked_sub(pad).filter(|&v| v < s_in);
            for (xx, words) in row.chunks_exact_mut(step).enumerate() {
                match (iy, xx.checked_sub(pad).filter(|&v| v < s_in)) {
                    (Some(iy), Some(ix)) => {
                        let at = iy * s_in + ix;
                        let v = |i: usize| x[i * plane_in + at] as i32 - zp_x;
                        for (gi, w) in words.chunks_exact_mut(2).enumerate() {
                            w.copy_from_slice(&pack_group(core::array::from_fn(|j| v(4 * gi + j))));
                        }
                    }
                    _ => words.fill(0),
                }
            }
        }
        let mut ox = 0;
        while ox < s_out {
            let n = (s_out - ox).min(4);
            for lane in 0..n {
                let x0 = (ox + lane) * g.stride;
                for ky in 0..kw {
                    let src = &band[(ky * width + x0) * step..][..run];
                    let dst = &mut quad[ky * run * 4..(ky + 1) * run * 4];
                    for (d, s) in dst.chunks_exact_mut(8).zip(src.chunks_exact(2)) {
                        d[2 * lane] = s[0];
                        d[2 * lane + 1] = s[1];
                    }
                }
            }
            let p = oy * s_out + ox;
            let pos = [p, p + 1, p + 2, p + 3];
            let out = OutputRows {
                acc: &mut *acc,
                stride: plane,
            };
            rows_times_columns(weights, quad, pos, n, out);
            ox += 4;
        }
    }
}

/// Packs column `lane` of the quad: output pixel `(oy, ox)`'s `x[i, iy, ix] - zp_x` over
/// `(ky, kx, i)`, 0 in the padding.
#[inline(always)]
fn column(
    g: Conv2dGeom,
    input: QTensor<'_>,
    oy: usize,
    ox: usize,
    offsets: &[i32],
    out: &mut [i32],
    lane: usize,
) {
    let QTensor {
        data: x,
        size: s_in,
        zero_point: zp_x,
    } = input;
    let (k, plane) = (g.kernel, s_in * s_in);
    let (y0, x0) = (oy * g.stride, ox * g.stride);
    let inside = |v0: usize| v0 >= g.padding && v0 - g.padding + k <= s_in;
    if inside(y0) && inside(x0) {
        let base = (y0 - g.padding) * s_in + x0 - g.padding;
        pack_gather(x, base, offsets, zp_x, out, lane);
    } else {
        // A pixel at the border: the taps that fall in the padding contribute 0.
        let at = |v0: usize, kk: usize| (v0 + kk).checked_sub(g.padding).filter(|&v| v < s_in);
        let mut p = Packer::new(out, lane, 4);
        for ky in 0..k {
            for kx in 0..k {
                match (at(y0, ky), at(x0, kx)) {
                    (Some(iy), Some(ix)) => {
                        for i in 0..g.c_in {
                            p.push(x[i * plane + iy * s_in + ix] as i32 - zp_x);
                        }
                    }
                    _ => (0..g.c_in).for_each(|_| p.push(0)),
                }
            }
        }
        p.finish();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::int8::reference::{bytes_i32, lcg};
    use crate::nn::int8::{I32Slice, I8Slice};
    use std::vec;

    /// [`conv2d_s8`] on weights in PyTorch's layout, with its column scratch.
    fn conv2d(g: Conv2dGeom, x: &[i8], side: usize, zp: i32, f: QFilter<'_>, acc: &mut [i32]) {
        let input = QTensor {
            data: x,
            size: side,
            zero_point: zp,
        };
        let (w, b) = (f.weights, f.bias);
        let mut cols = vec![0i32; conv2d_s8_scratch_len(g, side)];
        let mut tap_major = vec![0u8; w.len()];
        conv2d_weights_tap_major(g, w.as_bytes(), &mut tap_major);
        let filter = QFilter {
            weights: I8Slice::new(&tap_major),
            bias: b,
        };
        conv2d_s8(g, input, filter, acc, &mut cols);
    }

    #[test]
    fn conv2d_s8_is_the_integer_convolution() {
        let mut seed = 5;
        for (c_in, c_out, k, stride, padding, side) in
            [(3, 4, 3, 2, 1, 9), (2, 3, 1, 1, 0, 5), (4, 2, 3, 1, 1, 6)]
        {
            let g = Conv2dGeom {
                c_in,
                c_out,
                kernel: k,
                stride,
                padding,
            };
            let so = g.out_size(side);
            let x: [i8; 400] = core::array::from_fn(|_| lcg(&mut seed) as i8);
            let w: [i8; 144] = core::array::from_fn(|_| (lcg(&mut seed) % 255) as i8);
            let b = [17, -300, 5_000, -1];
            let zp = -7;
            let mut bb = [0u8; 16];
            bytes_i32(&b, &mut bb);
            let mut acc = [0i32; 400];
            conv2d(
                g,
                &x,
                side,
                zp,
                QFilter {
                    weights: I8Slice::new(&w.map(|v| v as u8)),
                    bias: I32Slice::new(&bb).unwrap(),
                },
                &mut acc,
            );
            for o in 0..c_out {
                for oy in 0..so {
                    for ox in 0..so {
                        let mut sum = b[o] as i64;
                        for i in 0..c_in {
                            for ky in 0..k {
                                for kx in 0..k {
                                    let iy = (oy * stride + ky) as i64 - padding as i64;
                                    let ix = (ox * stride + kx) as i64 - padding as i64;
                                    if (0..side as i64).contains(&iy)
                                        && (0..side as i64).contains(&ix)
                                    {
                                        sum += w[((o * c_in + i) * k + ky) * k + kx] as i64
                                            * (x[i * side * side + iy as usize * side + ix as usize]
                                                as i64
                                                - zp as i64);
                                    }
                                }
                            }
                        }
                        assert_eq!(
                            acc[o * so * so + oy * so + ox] as i64,
                            sum,
                            "o {o} ({oy}, {ox})"
                        );
                    }
                }
            }
        }
    }
}
