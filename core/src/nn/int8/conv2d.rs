//! int8 2-D convolution on square maps (the encoder's trunk: 3x3 stride 1 and 2, 1x1): im2col
//! of two output pixels, then every weight row against them.

use super::mat_mult::{pack_gather, quad_words, rows_times_columns, Packer};
use super::{I32Slice, I8Slice};
use crate::config::Conv2dGeom;

/// Words of column scratch [`conv2d_s8`] needs: a quad of `c_in k k` values and the layer's
/// tap offsets.
pub const fn conv2d_s8_scratch_len(g: Conv2dGeom) -> usize {
    quad_words(g.c_in * g.kernel * g.kernel) + g.c_in * g.kernel * g.kernel
}

/// `acc (c_out, s_out, s_out) = bias + conv2d(x - zp_x)` on square maps, weights
/// `(c_out, c_in, k, k)` int8; `cols` holds [`conv2d_s8_scratch_len`] words.
#[allow(clippy::too_many_arguments)]
pub fn conv2d_s8(
    g: Conv2dGeom,
    x: &[i8],
    s_in: usize,
    zp_x: i32,
    w: I8Slice<'_>,
    bias: I32Slice<'_>,
    acc: &mut [i32],
    cols: &mut [i32],
) {
    let s_out = g.out_size(s_in);
    let plane = s_out * s_out;
    let k = g.c_in * g.kernel * g.kernel;
    let (quad, offsets) = cols[..conv2d_s8_scratch_len(g)].split_at_mut(quad_words(k));
    let kk = g.kernel * g.kernel;
    for (j, o) in offsets.iter_mut().enumerate() {
        let (i, ky, kx) = (j / kk, j % kk / g.kernel, j % g.kernel);
        *o = (i * s_in * s_in + ky * s_in + kx) as i32;
    }
    let w = &w.as_bytes()[..g.c_out * k];
    let mut p = 0;
    while p < plane {
        let n = (plane - p).min(4);
        for lane in 0..n {
            let q = p + lane;
            column(g, x, s_in, zp_x, q / s_out, q % s_out, offsets, quad, lane);
        }
        let pos = [p, p + 1, p + 2, p + 3];
        rows_times_columns(w, g.c_out, k, |o| bias.get(o), quad, pos, n, plane, acc);
        p += 4;
    }
}

/// Packs column `lane` of the quad: output pixel `(oy, ox)`'s `x[i, iy, ix] - zp_x` over
/// `(i, ky, kx)`, 0 in the padding.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn column(
    g: Conv2dGeom,
    x: &[i8],
    s_in: usize,
    zp_x: i32,
    oy: usize,
    ox: usize,
    offsets: &[i32],
    out: &mut [i32],
    lane: usize,
) {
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
        for xi in x[..g.c_in * plane].chunks_exact(plane) {
            for ky in 0..k {
                match at(y0, ky) {
                    Some(iy) => {
                        let row = &xi[iy * s_in..(iy + 1) * s_in];
                        for kx in 0..k {
                            p.push(at(x0, kx).map_or(0, |ix| row[ix] as i32 - zp_x));
                        }
                    }
                    None => (0..k).for_each(|_| p.push(0)),
                }
            }
        }
        p.finish();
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

    /// [`conv2d_s8`] with its column scratch.
    #[allow(clippy::too_many_arguments)]
    fn conv2d(
        g: Conv2dGeom,
        x: &[i8],
        side: usize,
        zp: i32,
        w: I8Slice<'_>,
        b: I32Slice<'_>,
        acc: &mut [i32],
    ) {
        let mut cols = vec![0i32; conv2d_s8_scratch_len(g)];
        conv2d_s8(g, x, side, zp, w, b, acc, &mut cols);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(300))]
        /// Exactly the direct kernel's accumulators: the trunk's 3x3 (stride 1 and 2) and 1x1,
        /// odd channel counts, sides 1 to 17, every padding up to the kernel's.
        #[test]
        fn fast_conv2d_equals_the_direct_kernel(
            c_in in 1usize..7, c_out in 1usize..8, kernel in prop::sample::select(vec![1usize, 2, 3]),
            stride in 1usize..3, pad in 0usize..2, side in 1usize..18, zp in -128i32..128, seed in any::<u32>(),
        ) {
            let padding = pad.min(kernel - 1);
            prop_assume!(side + 2 * padding >= kernel);
            let g = Conv2dGeom { c_in, c_out, kernel, stride, padding };
            let mut s = seed;
            let x: Vec<i8> = (0..c_in * side * side).map(|_| lcg(&mut s) as i8).collect();
            let w: Vec<u8> = (0..c_out * c_in * kernel * kernel).map(|_| lcg(&mut s) as u8).collect();
            let b: Vec<i32> = (0..c_out).map(|_| lcg(&mut s) as i32 - (1 << 23)).collect();
            let mut bb = vec![0u8; 4 * c_out];
            bytes_i32(&b, &mut bb);
            let so = g.out_size(side);
            let n = c_out * so * so;
            let (mut fast, mut direct) = (vec![0i32; n], vec![0i32; n]);
            conv2d(g, &x, side, zp, I8Slice::new(&w), I32Slice::new(&bb).unwrap(), &mut fast);
            reference::conv2d_s8(g, &x, side, zp, I8Slice::new(&w), I32Slice::new(&bb).unwrap(), &mut direct);
            prop_assert_eq!(fast, direct);
        }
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
                I8Slice::new(&w.map(|v| v as u8)),
                I32Slice::new(&bb).unwrap(),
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
