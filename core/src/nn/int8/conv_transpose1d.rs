//! int8 1-D transposed convolution (the U-Net's upsampling), computed as `stride` ordinary
//! convolutions, one per output phase: output `t` only meets the taps `k` with
//! `k = (t + padding) mod stride`, so each phase is a dense product of its weight rows with
//! im2col quads of its taps, and no MAC is spent on the zeros a zero-stuffed input would hold.
//!
//! **Weight layout (model format 4):** by phase, [`transposed_weights_by_phase`]: for each
//! phase `r`, for each output channel `o`, the row `w[i, o, r + tap * stride]` over
//! `(i, tap)`, so every row the kernel reads is contiguous in flash. PyTorch's `(in, out, k)`
//! is what the model's f32 tensor and [`super::reference`] hold.

use super::dsp::{OutputRows, WeightRows};
use super::mat_mult::{quad_words, rows_times_columns, Packer};
use super::{QFilter, QTensor};
use crate::nn::Conv1dSpec;

/// Taps of phase `r`: `k = r, r + stride, ...` below `kernel`.
fn taps(spec: Conv1dSpec, r: usize) -> usize {
    spec.kernel.saturating_sub(r).div_ceil(spec.stride)
}

/// Reorders transposed-conv weights from PyTorch's `(in, out, k)` (`src`) into the by-phase
/// layout the int8 kernel reads (`dst`, the same length): the one definition of that layout,
/// used by the exporter and the tests.
pub fn transposed_weights_by_phase<T: Copy>(spec: Conv1dSpec, src: &[T], dst: &mut [T]) {
    let (c_in, c_out, kernel, stride) = (spec.c_in, spec.c_out, spec.kernel, spec.stride);
    let mut d = dst.iter_mut();
    for r in 0..stride.min(kernel) {
        for o in 0..c_out {
            for i in 0..c_in {
                for tap in 0..taps(spec, r) {
                    if let Some(v) = d.next() {
                        *v = src[(i * c_out + o) * kernel + r + tap * stride];
                    }
                }
            }
        }
    }
}

/// Words of scratch [`conv_transpose1d_s8`] needs: a quad of phase-0 columns (the phase with
/// the most taps).
pub fn conv_transpose1d_s8_scratch_len(spec: Conv1dSpec) -> usize {
    quad_words(spec.c_in * taps(spec, 0))
}

/// `acc (c_out, out_len) = bias + conv_transpose1d(x - zp_x)`, weights by phase
/// ([`transposed_weights_by_phase`]) int8; `scratch` holds
/// [`conv_transpose1d_s8_scratch_len`] words.
pub fn conv_transpose1d_s8(
    spec: Conv1dSpec,
    input: QTensor<'_>,
    filter: QFilter<'_>,
    acc: &mut [i32],
    scratch: &mut [i32],
) {
    let QTensor {
        data: x,
        size: len_in,
        zero_point: zp_x,
    } = input;
    let QFilter { weights: w, bias } = filter;
    let Conv1dSpec {
        c_in,
        c_out,
        stride,
        padding,
        ..
    } = spec;
    let len_out = spec.transposed_out_len(len_in);
    let mut w = w.as_bytes();
    for r in 0..stride {
        let n_taps = taps(spec, r);
        let k = c_in * n_taps;
        let (phase, rest) = w.split_at(c_out * k);
        w = rest;
        let first = (r + stride - padding % stride) % stride;
        if first >= len_out {
            continue;
        }
        let n_t = (len_out - first).div_ceil(stride);
        if n_taps == 0 {
            for o in 0..c_out {
                for t in (first..len_out).step_by(stride) {
                    acc[o * len_out + t] = bias.get(o);
                }
            }
            continue;
        }
        let quad = &mut scratch[..quad_words(k)];
        let weights = WeightRows {
            w: phase,
            rows: c_out,
            row_step: k,
            bias,
        };
        let mut j0 = 0;
        while j0 < n_t {
            let n = (n_t - j0).min(4);
            let ts: [usize; 4] = core::array::from_fn(|l| first + (j0 + l.min(n - 1)) * stride);
            for (lane, &t) in ts.iter().enumerate().take(n) {
                // Input `s = (t + padding - r) / stride - tap` meets tap `r + tap * stride`.
                let s0 = (t + padding - r) / stride;
                let mut p = Packer::new(&mut quad[..], lane, 4);
                for xi in x[..c_in * len_in].chunks_exact(len_in) {
                    for tap in 0..n_taps {
                        let v = s0
                            .checked_sub(tap)
                            .filter(|&s| s < len_in)
                            .map_or(0, |s| xi[s] as i32 - zp_x);
                        p.push(v);
                    }
                }
                p.finish();
            }
            let out = OutputRows {
                acc: &mut *acc,
                stride: len_out,
            };
            rows_times_columns(weights, quad, ts, n, out);
            j0 += 4;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::int8::reference::{bytes_i32, lcg};
    use crate::nn::int8::{I32Slice, I8Slice};
    use std::vec;

    /// [`conv_transpose1d_s8`] on weights in PyTorch's layout, with its scratch.
    fn conv_transpose1d(
        spec: Conv1dSpec,
        x: &[i8],
        len: usize,
        zp: i32,
        f: QFilter<'_>,
        acc: &mut [i32],
    ) {
        let input = QTensor {
            data: x,
            size: len,
            zero_point: zp,
        };
        let (w, b) = (f.weights, f.bias);
        let mut scratch = vec![0i32; conv_transpose1d_s8_scratch_len(spec)];
        let mut by_phase = vec![0u8; w.len()];
        transposed_weights_by_phase(spec, w.as_bytes(), &mut by_phase);
        let filter = QFilter {
            weights: I8Slice::new(&by_phase),
            bias: b,
        };
        conv_transpose1d_s8(spec, input, filter, acc, &mut scratch);
    }

    #[test]
    fn transposed_conv_s8_is_the_integer_transposed_convolution() {
        // Definition: y[o, t] = b[o] + sum over (i, s, k) with s * stride + k - padding = t.
        let mut seed = 11;
        let spec = Conv1dSpec {
            c_in: 3,
            c_out: 2,
            kernel: 4,
            stride: 2,
            padding: 1,
        };
        let len = 6;
        let lo = spec.transposed_out_len(len);
        let x: [i8; 18] = core::array::from_fn(|_| lcg(&mut seed) as i8);
        let w: [i8; 24] = core::array::from_fn(|_| (lcg(&mut seed) % 255) as i8);
        let b = [123, -77];
        let zp = -5;
        let mut bb = [0u8; 8];
        bytes_i32(&b, &mut bb);
        let mut acc = [0i32; 24];
        conv_transpose1d(
            spec,
            &x,
            len,
            zp,
            QFilter {
                weights: I8Slice::new(&w.map(|v| v as u8)),
                bias: I32Slice::new(&bb).unwrap(),
            },
            &mut acc[..2 * lo],
        );
        for o in 0..2 {
            for t in 0..lo {
                let mut s = b[o] as i64;
                for i in 0..3 {
                    for p in 0..len {
                        for k in 0..4 {
                            if (p * 2 + k) as i64 - 1 == t as i64 {
                                s += w[(i * 2 + o) * 4 + k] as i64
                                    * (x[i * len + p] as i64 - zp as i64);
                            }
                        }
                    }
                }
                assert_eq!(acc[o * lo + t] as i64, s, "o {o} t {t}");
            }
        }
    }
}
