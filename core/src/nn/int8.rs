//! Stateless int8 kernels: int8 x int8 products accumulated in int32 (TFLite Micro / CMSIS-NN
//! arithmetic, see [`crate::quant`]), then an epilogue that either requantizes to int8 or
//! dequantizes to f32 for the operations this core keeps in f32 (GroupNorm, FiLM, residual sums).
//!
//! Weights are symmetric per output channel (zero point 0), activations per tensor with a zero
//! point; the accumulator of output channel `o` is `bias[o] + sum w (x - zp_x)`, whose real value
//! is `acc * s_x * s_w[o]`.

use super::conv::{for_each_tap, for_each_transposed_tap, Conv1dSpec};
use super::conv2d::for_each_tap_row;
use super::F32Slice;
use crate::config::Conv2dGeom;
use crate::quant::requantize;
use crate::quant::QParams;

/// A view of int8 values in a byte slice (weights in flash).
#[derive(Clone, Copy, Debug)]
pub struct I8Slice<'a> {
    bytes: &'a [u8],
}

impl<'a> I8Slice<'a> {
    pub fn new(bytes: &'a [u8]) -> Self {
        I8Slice { bytes }
    }
    pub fn len(&self) -> usize {
        self.bytes.len()
    }
    pub fn is_empty(&self) -> bool {
        self.bytes.is_empty()
    }
    #[inline(always)]
    pub fn get(&self, i: usize) -> i32 {
        self.bytes[i] as i8 as i32
    }
    pub fn as_bytes(&self) -> &'a [u8] {
        self.bytes
    }
}

/// A view of little-endian i32 values in a byte slice of any alignment.
#[derive(Clone, Copy, Debug)]
pub struct I32Slice<'a> {
    bytes: &'a [u8],
}

impl<'a> I32Slice<'a> {
    /// `None` unless the length is a multiple of 4.
    pub fn new(bytes: &'a [u8]) -> Option<Self> {
        (bytes.len() % 4 == 0).then_some(I32Slice { bytes })
    }
    pub fn len(&self) -> usize {
        self.bytes.len() / 4
    }
    pub fn is_empty(&self) -> bool {
        self.bytes.is_empty()
    }
    #[inline(always)]
    pub fn get(&self, i: usize) -> i32 {
        let b = &self.bytes[4 * i..4 * i + 4];
        i32::from_le_bytes([b[0], b[1], b[2], b[3]])
    }
}

/// `acc (c_out, out_len) = bias + conv1d(x - zp_x)`, weights `(c_out, c_in, kernel)` int8.
pub fn conv1d_s8(
    spec: Conv1dSpec,
    x: &[i8],
    len_in: usize,
    zp_x: i32,
    w: I8Slice<'_>,
    bias: I32Slice<'_>,
    acc: &mut [i32],
) {
    let len_out = spec.out_len(len_in);
    let Conv1dSpec {
        c_in,
        kernel,
        stride,
        padding,
        ..
    } = spec;
    for o in 0..spec.c_out {
        acc[o * len_out..(o + 1) * len_out].fill(bias.get(o));
    }
    for_each_tap(spec, len_in, |o, i, kk, t_lo, t_hi| {
        let wv = w.get((o * c_in + i) * kernel + kk);
        let xi = &x[i * len_in..(i + 1) * len_in];
        let ao = &mut acc[o * len_out..(o + 1) * len_out];
        for t in t_lo..t_hi {
            ao[t] += wv * (xi[t * stride + kk - padding] as i32 - zp_x);
        }
    });
}

/// `acc (c_out, out_len) = bias + conv_transpose1d(x - zp_x)`, weights `(c_in, c_out, kernel)`.
pub fn conv_transpose1d_s8(
    spec: Conv1dSpec,
    x: &[i8],
    len_in: usize,
    zp_x: i32,
    w: I8Slice<'_>,
    bias: I32Slice<'_>,
    acc: &mut [i32],
) {
    let len_out = spec.transposed_out_len(len_in);
    for o in 0..spec.c_out {
        acc[o * len_out..(o + 1) * len_out].fill(bias.get(o));
    }
    for_each_transposed_tap(spec, len_in, |wi, i, o, s, t| {
        acc[o * len_out + t] += w.get(wi) * (x[i * len_in + s] as i32 - zp_x);
    });
}

/// `acc = bias + W (x - zp_x)`, weights `(out, in)` int8 (a Linear layer).
pub fn linear_s8(x: &[i8], zp_x: i32, w: I8Slice<'_>, bias: I32Slice<'_>, acc: &mut [i32]) {
    let n = x.len();
    for (o, a) in acc.iter_mut().enumerate() {
        let mut s = bias.get(o);
        for (i, &xv) in x.iter().enumerate() {
            s += w.get(o * n + i) * (xv as i32 - zp_x);
        }
        *a = s;
    }
}

/// `acc (c_out, s_out, s_out) = bias + conv2d(x - zp_x)` on square maps, weights
/// `(c_out, c_in, k, k)` int8.
pub fn conv2d_s8(
    g: Conv2dGeom,
    x: &[i8],
    s_in: usize,
    zp_x: i32,
    w: I8Slice<'_>,
    bias: I32Slice<'_>,
    acc: &mut [i32],
) {
    let s_out = g.out_size(s_in);
    let plane = s_out * s_out;
    for o in 0..g.c_out {
        acc[o * plane..(o + 1) * plane].fill(bias.get(o));
    }
    let stride = g.stride;
    for_each_tap_row(g, s_in, |wi, ys, xs, n| {
        let wv = w.get(wi);
        for (j, a) in acc[ys..ys + n].iter_mut().enumerate() {
            *a += wv * (x[xs + j * stride] as i32 - zp_x);
        }
    });
}

/// GroupNorm (PyTorch semantics, as [`super::group_norm_act`]) over the real values of
/// channel-major accumulators (`acc * scale[c]`), then `act`, quantized to `outq` into `out`.
#[allow(clippy::too_many_arguments)]
pub fn group_norm_acc(
    acc: &[i32],
    scale: F32Slice<'_>,
    channels: usize,
    len: usize,
    groups: usize,
    gamma: F32Slice<'_>,
    beta: F32Slice<'_>,
    act: impl Fn(f32) -> f32,
    outq: QParams,
    out: &mut [i8],
) {
    let per_group = channels / groups;
    let n = (per_group * len) as f32;
    for g in 0..groups {
        let span = g * per_group * len..(g + 1) * per_group * len;
        let real = |i: usize| acc[i] as f32 * scale.get(i / len);
        let mean = span.clone().map(real).sum::<f32>() / n;
        let var = span
            .clone()
            .map(|i| (real(i) - mean) * (real(i) - mean))
            .sum::<f32>()
            / n;
        let inv = 1.0 / libm::sqrtf(var + 1e-5);
        for ci in 0..per_group {
            let c = g * per_group + ci;
            let a = gamma.get(c) * inv;
            let b = beta.get(c) - mean * a;
            for (i, o) in out[c * len..(c + 1) * len].iter_mut().enumerate() {
                *o = outq.quantize(act(real(c * len + i) * a + b));
            }
        }
    }
}

/// Spatial softmax of `k` int8 maps of side `s` (encoded `q`): the weights
/// `exp((x - max) s_x)` come from `table[max_code - code]` (256 entries, `exp(-d s_x)`), then
/// the expected `(x, y)` on a `[-1, 1]` grid, as [`super::spatial_softmax`].
pub fn spatial_softmax_s8(x: &[i8], k: usize, s: usize, table: F32Slice<'_>, out: &mut [f32]) {
    let step = if s > 1 { 2.0 / (s - 1) as f32 } else { 0.0 };
    let pos = |i: usize| if s > 1 { -1.0 + step * i as f32 } else { 0.0 };
    for (kk, xy) in out.chunks_exact_mut(2).enumerate().take(k) {
        let map = &x[kk * s * s..(kk + 1) * s * s];
        let m = map.iter().copied().max().unwrap_or(0) as i32;
        let (mut sum, mut ex, mut ey) = (0.0f32, 0.0f32, 0.0f32);
        for (i, &v) in map.iter().enumerate() {
            let e = table.get((m - v as i32) as usize);
            sum += e;
            ex += e * pos(i % s);
            ey += e * pos(i / s);
        }
        xy[0] = ex / sum;
        xy[1] = ey / sum;
    }
}

/// Requantizes channel-major accumulators `(channels, len)` to int8 with one fixed-point
/// multiplier per channel (`mult[c]`, `shift[c]`) and the output zero point.
pub fn requantize_channels(
    acc: &[i32],
    len: usize,
    mult: I32Slice<'_>,
    shift: I32Slice<'_>,
    zp_out: i32,
    out: &mut [i8],
) {
    for (c, (a, o)) in acc
        .chunks_exact(len)
        .zip(out.chunks_exact_mut(len))
        .enumerate()
    {
        let (m, s) = (mult.get(c), shift.get(c));
        for (&av, ov) in a.iter().zip(o) {
            *ov = requantize(av, m, s, zp_out);
        }
    }
}

/// Real values of channel-major accumulators: `acc * scale[c]` (`scale[c] = s_x * s_w[c]`).
pub fn dequantize_channels(acc: &[i32], len: usize, scale: F32Slice<'_>, out: &mut [f32]) {
    for (c, (a, o)) in acc
        .chunks_exact(len)
        .zip(out.chunks_exact_mut(len))
        .enumerate()
    {
        let s = scale.get(c);
        for (&av, ov) in a.iter().zip(o) {
            *ov = av as f32 * s;
        }
    }
}

/// Applies a 256-entry int8 table in place (index `q + 128`).
pub fn apply_table(x: &mut [i8], table: I8Slice<'_>) {
    for v in x {
        *v = table.get((*v as i32 + 128) as usize) as i8;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::quant::{multiply_by_quantized_multiplier, quantize_multiplier, QParams};

    fn lcg(seed: &mut u32) -> u32 {
        *seed = seed.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
        *seed >> 8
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

    fn bytes_i32(v: &[i32], buf: &mut [u8]) {
        for (c, x) in buf.chunks_exact_mut(4).zip(v) {
            c.copy_from_slice(&x.to_le_bytes());
        }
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
            conv1d_s8(
                spec,
                &x[..c_in * len],
                len,
                zp,
                I8Slice::new(&wb),
                I32Slice::new(&bb).unwrap(),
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
        conv_transpose1d_s8(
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
        conv1d_s8(
            spec,
            &x8,
            len,
            xq.zero_point,
            I8Slice::new(&w8),
            I32Slice::new(&bb).unwrap(),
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

    #[test]
    fn tables_map_every_code() {
        let (i, o) = (
            QParams::from_range(-4.0, 4.0),
            QParams::from_range(-0.5, 4.0),
        );
        let t = crate::quant::lookup_table(i, o, |v| v.max(0.0));
        let tb = t.map(|v| v as u8);
        let mut x: [i8; 256] = core::array::from_fn(|k| (k as i32 - 128) as i8);
        apply_table(&mut x, I8Slice::new(&tb));
        for (k, &v) in x.iter().enumerate() {
            let real = i.dequantize((k as i32 - 128) as i8).max(0.0);
            assert_eq!(v, o.quantize(real));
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
            conv2d_s8(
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

    #[test]
    fn group_norm_from_accumulators_equals_the_f32_group_norm() {
        let mut seed = 9;
        let (c, len, groups) = (8, 12, 2);
        let acc: [i32; 96] = core::array::from_fn(|_| lcg(&mut seed) as i32 % 20_000 - 10_000);
        let f32_bytes = |v: &[f32], out: &mut [u8]| {
            for (o, x) in out.chunks_exact_mut(4).zip(v) {
                o.copy_from_slice(&x.to_le_bytes());
            }
        };
        let (mut sb, mut gb, mut bb) = ([0u8; 32], [0u8; 32], [0u8; 32]);
        f32_bytes(&[1e-3, 2e-3, 5e-4, 1e-3, 3e-3, 1e-4, 2e-3, 1e-3], &mut sb);
        f32_bytes(&[1.0, 0.5, 2.0, 1.5, 0.7, 1.1, 0.9, 1.3], &mut gb);
        f32_bytes(&[0.1, -0.2, 0.0, 0.3, -0.1, 0.2, 0.05, -0.3], &mut bb);
        let (scale, gamma, beta) = (
            F32Slice::new(&sb).unwrap(),
            F32Slice::new(&gb).unwrap(),
            F32Slice::new(&bb).unwrap(),
        );
        let mut real = [0f32; 96];
        dequantize_channels(&acc, len, scale, &mut real);
        crate::nn::group_norm_act(&mut real, c, len, groups, gamma, beta, crate::nn::relu);
        let q = QParams::from_range(0.0, 4.0);
        let mut out = [0i8; 96];
        group_norm_acc(
            &acc,
            scale,
            c,
            len,
            groups,
            gamma,
            beta,
            crate::nn::relu,
            q,
            &mut out,
        );
        for (o, r) in out.iter().zip(&real) {
            assert_eq!(*o, q.quantize(*r));
        }
    }

    #[test]
    fn int8_spatial_softmax_tracks_the_f32_one() {
        let mut seed = 21;
        let (k, s) = (3, 7);
        let q = QParams::from_range(-4.0, 6.0);
        let maps: [i8; 147] = core::array::from_fn(|_| lcg(&mut seed) as i8);
        let real: [f32; 147] = maps.map(|v| q.dequantize(v));
        let mut table = [0u8; 1024];
        for (d, o) in table.chunks_exact_mut(4).enumerate() {
            o.copy_from_slice(&libm::expf(-(d as f32) * q.scale).to_le_bytes());
        }
        let (mut a, mut b) = ([0f32; 6], [0f32; 6]);
        crate::nn::spatial_softmax(&real, k, s, &mut a);
        spatial_softmax_s8(&maps, k, s, F32Slice::new(&table).unwrap(), &mut b);
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() < 1e-5, "{x} vs {y}");
        }
    }

    #[test]
    fn max_pool_on_codes_is_the_max_of_the_values() {
        let mut seed = 4;
        let q = QParams::from_range(-1.0, 3.0);
        let x: [i8; 50] = core::array::from_fn(|_| lcg(&mut seed) as i8);
        let xr: [f32; 50] = x.map(|v| q.dequantize(v));
        let (mut y, mut yr) = ([0i8; 18], [0f32; 18]);
        crate::nn::max_pool_3s2(&x, 2, 5, &mut y);
        crate::nn::max_pool_3s2(&xr, 2, 5, &mut yr);
        assert_eq!(y.map(|v| q.dequantize(v)), yr);
    }
}
