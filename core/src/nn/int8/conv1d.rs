//! int8 1-D convolution (the U-Net's k5 block convs, 1x1 residuals, the stride-2 downsample and
//! the output conv).
//!
//! **Weight layout (model format 4): tap-major**, `(c_out, kernel, c_in)`
//! ([`conv1d_weights_tap_major`]), so the im2col column of an output position is the input
//! window `x[.., s..s + kernel]` read time-major. The input is first written once as `x - zp_x`
//! with its zero padding: when `c_in` is a multiple of 4, time-major and already packed
//! (`mat_mult` docs), so each column is a plain copy of `kernel c_in / 2` words; otherwise
//! channel-major in int32, gathered through a tap-offset table. Then every weight row against
//! each quad of four output positions.

use super::dsp::{OutputRows, WeightRows};
use super::mat_mult::{pack_gather_i32, pack_group, quad_words, rows_times_columns};
use super::{QFilter, QTensor};
use crate::nn::Conv1dSpec;

/// Reorders conv1d weights from PyTorch's `(c_out, c_in, kernel)` (`src`) into the tap-major
/// `(c_out, kernel, c_in)` the int8 kernel reads (`dst`, the same length): the one definition
/// of that layout, used by the exporter and the tests.
pub fn conv1d_weights_tap_major<T: Copy>(spec: Conv1dSpec, src: &[T], dst: &mut [T]) {
    let (c_in, kernel) = (spec.c_in, spec.kernel);
    for o in 0..spec.c_out {
        for kk in 0..kernel {
            for i in 0..c_in {
                dst[(o * kernel + kk) * c_in + i] = src[(o * c_in + i) * kernel + kk];
            }
        }
    }
}

/// Words of scratch [`conv1d_s8`] needs for inputs of length `len_in`: a quad of
/// `c_in * kernel` values and the padded input (with, for `c_in` not a multiple of 4, the
/// layer's tap offsets).
pub const fn conv1d_s8_scratch_len(spec: Conv1dSpec, len_in: usize) -> usize {
    let k = spec.c_in * spec.kernel;
    quad_words(k) + k + spec.c_in * (len_in + 2 * spec.padding)
}

/// `acc (c_out, out_len) = bias + conv1d(x - zp_x)`, weights tap-major
/// ([`conv1d_weights_tap_major`]) int8; `cols` holds [`conv1d_s8_scratch_len`] words.
pub fn conv1d_s8(
    spec: Conv1dSpec,
    input: QTensor<'_>,
    filter: QFilter<'_>,
    acc: &mut [i32],
    cols: &mut [i32],
) {
    let QTensor {
        data: x,
        size: len_in,
        zero_point: zp_x,
    } = input;
    let QFilter { weights: w, bias } = filter;
    let Conv1dSpec {
        c_in,
        kernel,
        stride,
        padding,
        ..
    } = spec;
    let len_out = spec.out_len(len_in);
    let (k, lp) = (c_in * kernel, len_in + 2 * padding);
    let (quad, rest) = cols[..conv1d_s8_scratch_len(spec, len_in)].split_at_mut(quad_words(k));
    let x = &x[..c_in * len_in];
    let w = &w.as_bytes()[..spec.c_out * k];
    let packed = c_in % 4 == 0;
    let (offsets, padded) = rest.split_at_mut(if packed { 0 } else { k });
    if packed {
        // Time-major, two words per four channels: the column of output `t` is the words
        // `t stride c_in / 2 ..` of length `kernel c_in / 2`, already in packed order.
        let step = c_in / 2;
        let padded = &mut padded[..lp * step];
        for (s, words) in padded.chunks_exact_mut(step).enumerate() {
            match (s.checked_sub(padding)).filter(|&s| s < len_in) {
                Some(s) => {
                    let v = |i: usize| x[i * len_in + s] as i32 - zp_x;
                    for (g, w) in words.chunks_exact_mut(2).enumerate() {
                        w.copy_from_slice(&pack_group(core::array::from_fn(|j| v(4 * g + j))));
                    }
                }
                None => words.fill(0),
            }
        }
    } else {
        for (row, xi) in padded.chunks_exact_mut(lp).zip(x.chunks_exact(len_in)) {
            let (head, tail) = row.split_at_mut(padding);
            head.fill(0);
            let (body, tail) = tail.split_at_mut(len_in);
            for (p, &v) in body.iter_mut().zip(xi) {
                *p = v as i32 - zp_x;
            }
            tail.fill(0);
        }
        for (j, o) in offsets.iter_mut().enumerate() {
            *o = ((j % c_in) * lp + j / c_in) as i32;
        }
    }
    let weights = WeightRows {
        w,
        rows: spec.c_out,
        row_step: k,
        bias,
    };
    let mut t = 0;
    while t < len_out {
        let n = (len_out - t).min(4);
        for lane in 0..n {
            let s0 = (t + lane) * stride;
            if packed {
                let src = &padded[s0 * c_in / 2..(s0 + kernel) * c_in / 2];
                for (dst, src) in quad.chunks_exact_mut(8).zip(src.chunks_exact(2)) {
                    dst[2 * lane] = src[0];
                    dst[2 * lane + 1] = src[1];
                }
            } else {
                pack_gather_i32(padded, s0, offsets, quad, lane);
            }
        }
        let pos = [t, t + 1, t + 2, t + 3];
        let out = OutputRows {
            acc: &mut *acc,
            stride: len_out,
        };
        rows_times_columns(weights, quad, pos, n, out);
        t += 4;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::int8::reference::{bytes_i32, lcg};
    use crate::nn::int8::{dequantize_channels, requantize_channels};
    use crate::nn::int8::{I32Slice, I8Slice};
    use crate::nn::F32Slice;
    use crate::quant::{multiply_by_quantized_multiplier, quantize_multiplier, QParams};
    use std::vec;

    /// [`conv1d_s8`] on weights in PyTorch's layout, with its column scratch.
    fn conv1d(spec: Conv1dSpec, x: &[i8], len: usize, zp: i32, f: QFilter<'_>, acc: &mut [i32]) {
        let input = QTensor {
            data: x,
            size: len,
            zero_point: zp,
        };
        let (w, b) = (f.weights, f.bias);
        let mut cols = vec![0i32; conv1d_s8_scratch_len(spec, len)];
        let mut tap_major = vec![0u8; w.len()];
        conv1d_weights_tap_major(spec, w.as_bytes(), &mut tap_major);
        let filter = QFilter {
            weights: I8Slice::new(&tap_major),
            bias: b,
        };
        conv1d_s8(spec, input, filter, acc, &mut cols);
    }

    /// Direct definition, written independently of the kernels: every output position sums
    /// over the kernel with explicit bounds checks.
    fn conv_ref(
        spec: Conv1dSpec,
        x: &[i8],
        len: usize,
        zp: i32,
        w: &[i8],
        b: &[i32],
    ) -> [i32; 512] {
        let mut out = [0i32; 512];
        let lo = spec.out_len(len);
        for o in 0..spec.c_out {
            for t in 0..lo {
                let mut s = b[o] as i64;
                for i in 0..spec.c_in {
                    for k in 0..spec.kernel {
                        let p = (t * spec.stride + k) as i64 - spec.padding as i64;
                        if p >= 0 && (p as usize) < len {
                            s += w[(o * spec.c_in + i) * spec.kernel + k] as i64
                                * (x[i * len + p as usize] as i64 - zp as i64);
                        }
                    }
                }
                out[o * lo + t] = s as i32;
            }
        }
        out
    }

    #[test]
    fn conv1d_s8_is_the_integer_convolution() {
        let mut seed = 7;
        for (c_in, c_out, kernel, stride, padding, len) in [
            (3, 4, 5, 1, 2, 16),
            (4, 4, 3, 2, 1, 16),
            (2, 3, 1, 1, 0, 9),
            (5, 2, 3, 1, 1, 7),
        ] {
            let spec = Conv1dSpec {
                c_in,
                c_out,
                kernel,
                stride,
                padding,
            };
            let x: [i8; 128] = core::array::from_fn(|_| lcg(&mut seed) as i8);
            let w: [i8; 128] = core::array::from_fn(|_| (lcg(&mut seed) % 255) as i8);
            let b: [i32; 8] = core::array::from_fn(|_| lcg(&mut seed) as i32 % 10_000 - 5_000);
            let zp = lcg(&mut seed) as i32 % 256 - 128;
            let mut bb = [0u8; 32];
            bytes_i32(&b, &mut bb);
            let wb: [u8; 128] = w.map(|v| v as u8);
            let mut acc = [0i32; 512];
            conv1d(
                spec,
                &x[..c_in * len],
                len,
                zp,
                QFilter {
                    weights: I8Slice::new(&wb),
                    bias: I32Slice::new(&bb).unwrap(),
                },
                &mut acc[..c_out * spec.out_len(len)],
            );
            let r = conv_ref(spec, &x, len, zp, &w, &b);
            assert_eq!(
                &acc[..c_out * spec.out_len(len)],
                &r[..c_out * spec.out_len(len)]
            );
        }
    }

    #[test]
    fn int8_conv_tracks_the_f32_conv() {
        // Quantize a random f32 layer and input, run both, compare within the quantization step.
        let mut seed = 3;
        let spec = Conv1dSpec {
            c_in: 8,
            c_out: 6,
            kernel: 5,
            stride: 1,
            padding: 2,
        };
        let len = 16;
        let mut u = || (lcg(&mut seed) as f32 / (1u32 << 24) as f32) * 2.0 - 1.0;
        let xf: [f32; 128] = core::array::from_fn(|_| u());
        let wf: [f32; 240] = core::array::from_fn(|_| u() * 0.3);
        let bf: [f32; 6] = core::array::from_fn(|_| u() * 0.1);
        let mut wfb = [0u8; 960];
        for (c, v) in wfb.chunks_exact_mut(4).zip(&wf) {
            c.copy_from_slice(&v.to_le_bytes());
        }
        let mut bfb = [0u8; 24];
        for (c, v) in bfb.chunks_exact_mut(4).zip(&bf) {
            c.copy_from_slice(&v.to_le_bytes());
        }
        let mut yf = [0f32; 96];
        crate::nn::conv1d(
            spec,
            &xf,
            len,
            F32Slice::new(&wfb).unwrap(),
            F32Slice::new(&bfb).unwrap(),
            &mut yf,
            false,
        );

        let xq = QParams::from_range(-1.0, 1.0);
        let x8: [i8; 128] = xf.map(|v| xq.quantize(v));
        let mut w8 = [0u8; 240];
        let mut sw = [0f32; 6];
        let mut b32 = [0i32; 6];
        for o in 0..6 {
            let m = wf[o * 40..(o + 1) * 40]
                .iter()
                .fold(0f32, |a, v| a.max(v.abs()));
            sw[o] = m / 127.0;
            for j in 0..40 {
                w8[o * 40 + j] = libm::roundf(wf[o * 40 + j] / sw[o]) as i8 as u8;
            }
            b32[o] = libm::roundf(bf[o] / (xq.scale * sw[o])) as i32;
        }
        let mut bb = [0u8; 24];
        bytes_i32(&b32, &mut bb);
        let mut acc = [0i32; 96];
        conv1d(
            spec,
            &x8,
            len,
            xq.zero_point,
            QFilter {
                weights: I8Slice::new(&w8),
                bias: I32Slice::new(&bb).unwrap(),
            },
            &mut acc,
        );
        let mut scale = [0u8; 24];
        for (c, o) in scale.chunks_exact_mut(4).zip(0..6) {
            c.copy_from_slice(&(xq.scale * sw[o]).to_le_bytes());
        }
        let mut real = [0f32; 96];
        dequantize_channels(&acc, len, F32Slice::new(&scale).unwrap(), &mut real);
        let worst = real
            .iter()
            .zip(&yf)
            .fold(0f32, |m, (a, b)| m.max((a - b).abs()));
        // Error budget: 40 products, each off by at most half a step of x and of w.
        assert!(worst < 0.05, "int8 vs f32 conv: {worst}");

        // Requantizing to an output tensor equals quantizing the dequantized value (within 1 LSB).
        let yq = QParams::from_range(-3.0, 3.0);
        let mut mult = [0u8; 24];
        let mut shift = [0u8; 24];
        for o in 0..6 {
            let (q, s) = quantize_multiplier(xq.scale as f64 * sw[o] as f64 / yq.scale as f64);
            mult[4 * o..4 * o + 4].copy_from_slice(&q.to_le_bytes());
            shift[4 * o..4 * o + 4].copy_from_slice(&s.to_le_bytes());
            assert_eq!(multiply_by_quantized_multiplier(0, q, s), 0);
        }
        let mut y8 = [0i8; 96];
        requantize_channels(
            &acc,
            len,
            I32Slice::new(&mult).unwrap(),
            I32Slice::new(&shift).unwrap(),
            yq.zero_point,
            &mut y8,
        );
        for (q, r) in y8.iter().zip(&real) {
            assert!((*q as i32 - yq.quantize(*r) as i32).abs() <= 1);
        }
    }
}
