//! GroupNorm straight from int32 accumulators (the conv blocks' and the trunk's norms).

use crate::nn::F32Slice;
use crate::quant::{CodeMap, QParams};

/// The activation after a GroupNorm of [`group_norm_acc`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NormAct {
    /// None (the U-Net's Mish follows as a table on the codes).
    Identity,
    /// ReLU (the encoder's trunk): on codes, the maximum with the output's zero point.
    Relu,
}

/// What [`group_norm_acc`] normalizes and how, as CMSIS-NN's parameter structs: the
/// accumulators' shape and per-channel dequantization scales, the affine parameters, and the
/// output's activation and quantization.
#[derive(Clone, Copy, Debug)]
pub struct GroupNormParams<'a> {
    /// Real value of accumulator `a` of channel `c`: `a * scale[c]`.
    pub scale: F32Slice<'a>,
    /// Channels of the accumulators.
    pub channels: usize,
    /// Values a channel.
    pub len: usize,
    /// GroupNorm groups (dividing `channels`).
    pub groups: usize,
    /// The per-channel weight.
    pub gamma: F32Slice<'a>,
    /// The per-channel bias.
    pub beta: F32Slice<'a>,
    /// The activation after the norm.
    pub act: NormAct,
    /// The output's quantization.
    pub out: QParams,
}

/// GroupNorm (PyTorch semantics, as [`crate::nn::group_norm_act`]) over the real values of
/// channel-major accumulators (`acc * scale[c]`), then `act`, quantized to `p.out` into `out`.
/// The statistics are the f32 definition's, each sum one running f32 sum over the group: the
/// same operations as the f32 kernel's cascade sum for groups of up to
/// [`crate::nn::CASCADE_BLOCK`] values, and within rounding of it above (far below a code step).
/// The output is one [`CodeMap`] a channel (`acc * s a + b` folded into one multiply-add).
pub fn group_norm_acc(acc: &[i32], p: &GroupNormParams<'_>, out: &mut [i8]) {
    let GroupNormParams {
        scale,
        channels,
        len,
        groups,
        gamma,
        beta,
        act,
        out: outq,
    } = *p;
    let per_group = channels / groups;
    let n = (per_group * len) as f32;
    let acc = &acc[..channels * len];
    let floor = match act {
        NormAct::Identity => -128,
        NormAct::Relu => outq.zero_code(),
    };
    // A sum over the group in channel-major order, then the squared deviations, with the scale
    // read once a channel.
    for (g, accs) in acc.chunks_exact(per_group * len).enumerate() {
        let channels_of = || accs.chunks_exact(len).zip(g * per_group..);
        let mut sum = 0.0f32;
        for (row, c) in channels_of() {
            let s = scale.get(c);
            for &a in row {
                sum += a as f32 * s;
            }
        }
        let mean = sum / n;
        let mut dev = 0.0f32;
        for (row, c) in channels_of() {
            let s = scale.get(c);
            for &a in row {
                let d = a as f32 * s - mean;
                dev += d * d;
            }
        }
        let inv = 1.0 / libm::sqrtf(dev / n + 1e-5);
        for (row, c) in channels_of() {
            let a = gamma.get(c) * inv;
            let map = CodeMap::new(scale.get(c) * a, beta.get(c) - mean * a, outq);
            for (&v, o) in row.iter().zip(&mut out[c * len..(c + 1) * len]) {
                *o = map.code(v as f32).max(floor);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::int8::dequantize_channels;
    use crate::nn::int8::reference::lcg;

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
        for (act, f, q) in [
            (
                NormAct::Relu,
                crate::nn::relu as fn(f32) -> f32,
                QParams::from_range(0.0, 4.0),
            ),
            (
                NormAct::Identity,
                (|v| v) as fn(f32) -> f32,
                QParams::from_range(-2.5, 3.0),
            ),
            (
                NormAct::Relu,
                crate::nn::relu as fn(f32) -> f32,
                QParams::from_range(-1.0, 3.0),
            ),
        ] {
            let mut real = [0f32; 96];
            dequantize_channels(&acc, len, scale, &mut real);
            crate::nn::group_norm_act(&mut real, c, len, groups, gamma, beta, f);
            let mut out = [0i8; 96];
            let p = GroupNormParams {
                scale,
                channels: c,
                len,
                groups,
                gamma,
                beta,
                act,
                out: q,
            };
            group_norm_acc(&acc, &p, &mut out);
            // The folded output map rounds as `quantize` but within float noise of a half.
            let mut exact = 0;
            for (o, r) in out.iter().zip(&real) {
                let want = q.quantize(*r);
                assert!((*o as i32 - want as i32).abs() <= 1, "{o} vs {want} ({r})");
                exact += usize::from(*o == want);
            }
            assert!(exact >= 94, "{exact} of 96 exact");
        }
    }
}
