//! int8 1-D transposed convolution (the U-Net's upsampling), computed as `stride` ordinary
//! convolutions, one per output phase: output `t` only meets the taps `k` with
//! `k = (t + padding) mod stride`, so each phase is a dense product of a weight row gathered
//! from the `(c_in, c_out, kernel)` layout with im2col columns of its taps. No MAC is spent on
//! the zeros a zero-stuffed input would hold.

use super::mat_mult::{column_words, dot_2x2_words, pack_column};
use super::{I32Slice, I8Slice};
use crate::nn::Conv1dSpec;

/// Taps of phase `r`: `k = r, r + stride, ...` below `kernel`.
fn taps(spec: Conv1dSpec, r: usize) -> usize {
    spec.kernel.saturating_sub(r).div_ceil(spec.stride)
}

/// Words of scratch [`conv_transpose1d_s8`] needs for inputs of length `len_in`: the packed
/// columns of one phase's outputs and two gathered weight rows.
pub fn conv_transpose1d_s8_scratch_len(spec: Conv1dSpec, len_in: usize) -> usize {
    let k = spec.c_in * taps(spec, 0);
    let columns = spec.transposed_out_len(len_in).div_ceil(spec.stride);
    columns * column_words(k) + 2 * k.div_ceil(4)
}

/// `acc (c_out, out_len) = bias + conv_transpose1d(x - zp_x)`, weights `(c_in, c_out, kernel)`
/// int8; `scratch` holds [`conv_transpose1d_s8_scratch_len`] words.
#[allow(clippy::too_many_arguments)]
pub fn conv_transpose1d_s8(
    spec: Conv1dSpec,
    x: &[i8],
    len_in: usize,
    zp_x: i32,
    w: I8Slice<'_>,
    bias: I32Slice<'_>,
    acc: &mut [i32],
    scratch: &mut [i32],
) {
    let Conv1dSpec {
        c_in,
        c_out,
        stride,
        padding,
        ..
    } = spec;
    let len_out = spec.transposed_out_len(len_in);
    let w = w.as_bytes();
    for r in 0..stride {
        let first = (r + stride - padding % stride) % stride;
        if first >= len_out {
            continue;
        }
        let n_t = (len_out - first).div_ceil(stride);
        let n_taps = taps(spec, r);
        if n_taps == 0 {
            for o in 0..c_out {
                for t in (first..len_out).step_by(stride) {
                    acc[o * len_out + t] = bias.get(o);
                }
            }
            continue;
        }
        let k = c_in * n_taps;
        let (words, row_words) = (column_words(k), k.div_ceil(4));
        let (cols, rows) = scratch.split_at_mut(n_t * words);
        for (j, col) in cols.chunks_exact_mut(words).enumerate() {
            let t = first + j * stride;
            let values = (0..c_in).flat_map(|i| {
                (0..n_taps).map(move |tap| {
                    let num = (t + padding).checked_sub(r + tap * stride);
                    match num.map(|n| n / stride) {
                        Some(s) if s < len_in => x[i * len_in + s] as i32 - zp_x,
                        _ => 0,
                    }
                })
            });
            pack_column(values, col, 0, 1);
        }
        let (r0, r1) = rows.split_at_mut(row_words);
        let mut o = 0;
        while o < c_out {
            let o1 = (o + 1).min(c_out - 1);
            gather_row(w, spec, o, r, n_taps, &mut r0[..row_words]);
            gather_row(w, spec, o1, r, n_taps, &mut r1[..row_words]);
            let (b0, b1) = (bias.get(o), bias.get(o1));
            let mut j = 0;
            while j < n_t {
                let j1 = (j + 1).min(n_t - 1);
                let (c0, c1) = (
                    &cols[j * words..(j + 1) * words],
                    &cols[j1 * words..(j1 + 1) * words],
                );
                let a = dot_2x2_words(r0, r1, c0, c1, [b0, b0, b1, b1]);
                let (t0, t1) = (first + j * stride, first + j1 * stride);
                acc[o * len_out + t0] = a[0];
                acc[o * len_out + t1] = a[1];
                acc[o1 * len_out + t0] = a[2];
                acc[o1 * len_out + t1] = a[3];
                j += 2;
            }
            o += 2;
        }
    }
}

/// Weights `(i, tap)` of output channel `o` and phase `r`, four bytes a word, zero-filled.
fn gather_row(w: &[u8], spec: Conv1dSpec, o: usize, r: usize, n_taps: usize, out: &mut [i32]) {
    let (c_out, kernel, stride) = (spec.c_out, spec.kernel, spec.stride);
    let mut bytes = (0..spec.c_in)
        .flat_map(|i| (0..n_taps).map(move |tap| w[(i * c_out + o) * kernel + r + tap * stride]));
    for word in out.iter_mut() {
        let b = [
            bytes.next().unwrap_or(0),
            bytes.next().unwrap_or(0),
            bytes.next().unwrap_or(0),
            bytes.next().unwrap_or(0),
        ];
        *word = i32::from_le_bytes(b);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::int8::reference;
    use proptest::prelude::*;
    use std::{vec, vec::Vec};

    fn lcg(seed: &mut u32) -> u32 {
        *seed = seed.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
        *seed >> 8
    }

    fn bytes_i32(v: &[i32], buf: &mut [u8]) {
        for (c, x) in buf.chunks_exact_mut(4).zip(v) {
            c.copy_from_slice(&x.to_le_bytes());
        }
    }

    /// [`conv_transpose1d_s8`] with its scratch.
    #[allow(clippy::too_many_arguments)]
    fn conv_transpose1d(
        spec: Conv1dSpec,
        x: &[i8],
        len: usize,
        zp: i32,
        w: I8Slice<'_>,
        b: I32Slice<'_>,
        acc: &mut [i32],
    ) {
        let mut scratch = vec![0i32; conv_transpose1d_s8_scratch_len(spec, len)];
        conv_transpose1d_s8(spec, x, len, zp, w, b, acc, &mut scratch);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(400))]
        /// Exactly the direct kernel's accumulators, over kernels, strides and paddings
        /// around the U-Net's (4, 2, 1), odd channel counts and lengths 1 to 32.
        #[test]
        fn fast_transposed_conv_equals_the_direct_kernel(
            c_in in 1usize..12, c_out in 1usize..10, kernel in 1usize..6, stride in 1usize..4,
            pad in 0usize..3, len in 1usize..33, zp in -128i32..128, seed in any::<u32>(),
        ) {
            let padding = pad.min(kernel - 1);
            prop_assume!((len - 1) * stride + kernel > 2 * padding);
            let spec = Conv1dSpec { c_in, c_out, kernel, stride, padding };
            let mut s = seed;
            let x: Vec<i8> = (0..c_in * len).map(|_| lcg(&mut s) as i8).collect();
            let w: Vec<u8> = (0..c_out * c_in * kernel).map(|_| lcg(&mut s) as u8).collect();
            let b: Vec<i32> = (0..c_out).map(|_| lcg(&mut s) as i32 - (1 << 23)).collect();
            let mut bb = vec![0u8; 4 * c_out];
            bytes_i32(&b, &mut bb);
            let n = c_out * spec.transposed_out_len(len);
            let (mut fast, mut direct) = (vec![0i32; n], vec![0i32; n]);
            conv_transpose1d(spec, &x, len, zp, I8Slice::new(&w), I32Slice::new(&bb).unwrap(), &mut fast);
            reference::conv_transpose1d_s8(spec, &x, len, zp, I8Slice::new(&w), I32Slice::new(&bb).unwrap(), &mut direct);
            prop_assert_eq!(fast, direct);
        }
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
            I8Slice::new(&w.map(|v| v as u8)),
            I32Slice::new(&bb).unwrap(),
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
