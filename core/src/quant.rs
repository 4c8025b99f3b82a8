//! The integer arithmetic of TensorFlow Lite Micro and CMSIS-NN (docs/int8-kernels.md),
//! so int8 results can be compared with theirs: symmetric per-channel int8 weights, asymmetric
//! per-tensor int8 activations, int32 accumulators and biases, and requantization by a Q31
//! fixed-point multiplier with a power-of-two shift ("double rounding").

/// Number format of a model's stored U-Net (and encoder) weights.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum WeightFormat {
    /// One little-endian f32 tensor per parameter, as [`crate::params`] lists them.
    #[default]
    F32,
    /// The int8 parameter blob of [`crate::unet_int8`] (for the encoder,
    /// [`crate::encoder_int8`]).
    Int8,
}

/// Quantization of one activation tensor: `real = (q - zero_point) * scale`.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct QParams {
    /// Real value of one code step.
    pub scale: f32,
    /// The code that stands for real 0.
    pub zero_point: i32,
}

impl Default for QParams {
    /// Scale 1, zero point 0.
    fn default() -> Self {
        QParams {
            scale: 1.0,
            zero_point: 0,
        }
    }
}

impl QParams {
    /// Bytes of one stored `QParams` in a blob: the f32 scale, then the i32 zero point,
    /// little-endian.
    pub const STORED_LEN: usize = 8;

    /// The stored form ([`QParams::STORED_LEN`] bytes).
    pub fn to_le_bytes(&self) -> [u8; 8] {
        let mut b = [0u8; 8];
        b[..4].copy_from_slice(&self.scale.to_le_bytes());
        b[4..].copy_from_slice(&self.zero_point.to_le_bytes());
        b
    }

    /// Reads the stored form back.
    pub fn from_le_bytes(b: [u8; 8]) -> QParams {
        QParams {
            scale: f32::from_le_bytes([b[0], b[1], b[2], b[3]]),
            zero_point: i32::from_le_bytes([b[4], b[5], b[6], b[7]]),
        }
    }

    /// Parameters covering `[lo, hi]` (widened to contain 0, so zero padding is exact), as
    /// TFLite's converter chooses them: 256 levels, the zero point rounded and clamped.
    pub fn from_range(lo: f32, hi: f32) -> QParams {
        let (lo, hi) = (lo.min(0.0), hi.max(0.0));
        let scale = if hi > lo { (hi - lo) / 255.0 } else { 1.0 };
        let zp = libm::roundf(-128.0 - lo / scale) as i32;
        QParams {
            scale,
            zero_point: zp.clamp(-128, 127),
        }
    }

    /// `round(x / scale) + zero_point`, saturated to int8 (rounding half away from zero).
    #[inline]
    pub fn quantize(&self, x: f32) -> i8 {
        let q = round_to_i32(x / self.scale).saturating_add(self.zero_point);
        q.clamp(-128, 127) as i8
    }

    /// The code of real 0 (the floor of a ReLU on codes).
    #[inline]
    pub fn zero_code(&self) -> i8 {
        self.zero_point.clamp(-128, 127) as i8
    }

    /// `(q - zero_point) * scale`: the real value of code `q`.
    #[inline]
    pub fn dequantize(&self, q: i8) -> f32 {
        (q as i32 - self.zero_point) as f32 * self.scale
    }
}

/// A real affine map quantized to int8 codes, folded for the per-element loops of the int8
/// graphs (GroupNorm's output, FiLM, residual sums, concatenation): `to_code(x)` is
/// `clamp(floor(x * a + b))` with `a = scale / s_out` and `b` holding `offset / s_out`, the
/// output zero point, the half for rounding and an offset that keeps every sum the clamp can
/// reach positive, so the truncating conversion is a floor. One multiply, one add, one
/// conversion a value, where [`QParams::quantize`] divides and rounds; the two agree but for
/// values within about `3e-5` codes of a half (which this rounds up, `quantize` away from 0).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CodeMap {
    a: f32,
    b: f32,
}

/// Keeps `x * a + b` positive for every result above the clamp's floor of -128.
const CODE_OFFSET: i32 = 384;

impl CodeMap {
    /// The map of `x` to `out`'s code of `x * scale + offset`.
    #[inline]
    pub fn new(scale: f32, offset: f32, out: QParams) -> Self {
        let inv = 1.0 / out.scale;
        CodeMap {
            a: scale * inv,
            b: offset * inv + (out.zero_point + CODE_OFFSET) as f32 + 0.5,
        }
    }

    /// The code of `x`.
    #[inline(always)]
    pub fn code(&self, x: f32) -> i8 {
        self.code_of_sum(x * self.a + self.b)
    }

    /// The code of `x * a + b + y * other.a` for a second input on its own scale (residual
    /// sums), `other` made with offset 0 and the same output.
    #[inline(always)]
    pub fn code2(&self, x: f32, other: &CodeMap, y: f32) -> i8 {
        self.code_of_sum(x * self.a + self.b + y * other.a)
    }

    #[inline(always)]
    fn code_of_sum(&self, s: f32) -> i8 {
        ((s as i32) - CODE_OFFSET).clamp(-128, 127) as i8
    }
}

/// `libm::roundf(x) as i32` (half away from zero, saturating, NaN to 0) in a few FPU
/// instructions instead of roundf's bit manipulation: the truncation `t` is exact, and so is
/// `x - t` (for `|x| < 2^23` it is the fraction; above, `x` is an integer and it is 0).
#[inline(always)]
pub fn round_to_i32(x: f32) -> i32 {
    let t = x as i32;
    let f = x - t as f32;
    if f >= 0.5 {
        t.saturating_add(1)
    } else if f <= -0.5 {
        t.saturating_sub(1)
    } else {
        t
    }
}

/// A real multiplier `m` as `q31 * 2^(shift - 31)` (TFLite's `QuantizeMultiplier`): `q31` in
/// `[2^30, 2^31)` for `m > 0`. Computed once, on the host, when a model is quantized.
pub fn quantize_multiplier(m: f64) -> (i32, i32) {
    if m <= 0.0 || !m.is_finite() {
        return (0, 0);
    }
    let (q, mut shift) = libm::frexp(m);
    let mut q31 = libm::round(q * (1u64 << 31) as f64) as i64;
    if q31 == 1i64 << 31 {
        q31 /= 2;
        shift += 1;
    }
    if shift < -31 {
        return (0, 0);
    }
    if shift > 30 {
        // Beyond any ratio of scales a calibrated model produces; saturate like TFLite.
        return (i32::MAX, 30);
    }
    (q31 as i32, shift)
}

/// `SaturatingRoundingDoublingHighMul`: `(a * b * 2 + 2^31) >> 32` rounded half away from zero.
#[inline]
pub fn saturating_rounding_doubling_high_mul(a: i32, b: i32) -> i32 {
    if a == i32::MIN && b == i32::MIN {
        return i32::MAX;
    }
    let ab = a as i64 * b as i64;
    let nudge = if ab >= 0 {
        1i64 << 30
    } else {
        1 - (1i64 << 30)
    };
    // Division truncating towards zero, as in C.
    ((ab + nudge) / (1i64 << 31)) as i32
}

/// `RoundingDivideByPOT`: `x / 2^exponent` rounded half away from zero.
#[inline]
pub fn rounding_divide_by_pot(x: i32, exponent: i32) -> i32 {
    let mask = ((1i64 << exponent) - 1) as i32;
    let remainder = x & mask;
    let threshold = (mask >> 1) + i32::from(x < 0);
    (x >> exponent) + i32::from(remainder > threshold)
}

/// `MultiplyByQuantizedMultiplier`: `x * q31 * 2^(shift - 31)` with TFLite's double rounding.
/// The left shift wraps where TFLite's C would overflow (never for calibrated models).
#[inline]
pub fn multiply_by_quantized_multiplier(x: i32, q31: i32, shift: i32) -> i32 {
    let left = shift.max(0);
    let right = (-shift).max(0);
    rounding_divide_by_pot(
        saturating_rounding_doubling_high_mul(x.wrapping_mul(1 << left), q31),
        right,
    )
}

/// An int32 accumulator to int8: `clamp(MultiplyByQuantizedMultiplier(acc) + zp_out)`.
#[inline]
pub fn requantize(acc: i32, q31: i32, shift: i32, zp_out: i32) -> i8 {
    (multiply_by_quantized_multiplier(acc, q31, shift) + zp_out).clamp(-128, 127) as i8
}

/// A 256-entry table of `f` from int8 input `inq` to int8 output `outq` (index `q + 128`), as
/// TFLite builds its int8 activation tables.
pub fn lookup_table(inq: QParams, outq: QParams, f: impl Fn(f32) -> f32) -> [i8; 256] {
    core::array::from_fn(|i| outq.quantize(f(inq.dequantize((i as i32 - 128) as i8))))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The folded map gives `quantize`'s code but within 3e-5 codes of a half, where it may be
    /// one above (rounding half up); it clamps like `quantize`.
    #[test]
    fn code_maps_quantize_the_affine_map() {
        let out = QParams::from_range(-3.0, 5.0);
        let (scale, offset) = (0.0137f32, -0.41f32);
        let m = CodeMap::new(scale, offset, out);
        for x in -2000..2000 {
            let x = x as f32 * 0.37;
            let real = x * scale + offset;
            let (got, want) = (m.code(x) as i32, out.quantize(real) as i32);
            let frac = (real / out.scale).abs().fract();
            if (frac - 0.5).abs() > 1e-4 {
                assert_eq!(got, want, "x {x}");
            } else {
                assert!((got - want).abs() <= 1, "x {x}");
            }
        }
        let (a, b) = (CodeMap::new(0.01, 0.2, out), CodeMap::new(0.03, 0.0, out));
        for (x, y) in [
            (10.0f32, -7.0f32),
            (-90.0, 33.0),
            (250.0, 250.0),
            (-255.0, -255.0),
        ] {
            let want = out.quantize(x * 0.01 + 0.2 + y * 0.03) as i32;
            assert!((a.code2(x, &b, y) as i32 - want).abs() <= 1);
        }
    }

    /// The fast rounding equals `libm::roundf(x) as i32` on every f32 in a sweep of bit
    /// patterns (every 97th, so every exponent and both signs), the halves, and the specials.
    #[test]
    fn fast_rounding_is_roundf() {
        let check = |x: f32| assert_eq!(round_to_i32(x), libm::roundf(x) as i32, "{x:e}");
        for bits in (0..=u32::MAX).step_by(97) {
            check(f32::from_bits(bits));
        }
        for k in -300i32..300 {
            let h = k as f32 + 0.5;
            for x in [
                h,
                f32::from_bits(h.to_bits() - 1),
                f32::from_bits(h.to_bits() + 1),
            ] {
                check(x);
                check(-x);
            }
        }
        for x in [
            0.0,
            -0.0,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NAN,
            2.1e9,
            -2.2e9,
            8388607.5,
        ] {
            check(x);
        }
    }

    /// gemmlowp's `SaturatingRoundingDoublingHighMul` (for `b >= 0`) written independently, as
    /// exact integer arithmetic: floor((a b + 2^30) / 2^31) in i128.
    fn high_mul_ref(a: i32, b: i32) -> i64 {
        let p = a as i128 * b as i128 + (1i128 << 30);
        p.div_euclid(1i128 << 31) as i64
    }

    /// Round half away from zero of x / 2^e, by exact rational arithmetic.
    fn div_pot_ref(x: i32, e: i32) -> i64 {
        let d = 1i128 << e;
        let (n, s) = ((x as i128).abs(), (x as i128).signum());
        (s * ((2 * n + d) / (2 * d))) as i64
    }

    #[test]
    fn high_mul_matches_the_definition() {
        let mut z = 0x1234_5678_9abc_def0u64;
        let mut next = || {
            z ^= z << 13;
            z ^= z >> 7;
            z ^= z << 17;
            z as i32
        };
        for _ in 0..200_000 {
            let (a, b) = (next(), next().max(0));
            assert_eq!(
                saturating_rounding_doubling_high_mul(a, b) as i64,
                high_mul_ref(a, b),
                "{a} * {b}"
            );
        }
        assert_eq!(
            saturating_rounding_doubling_high_mul(i32::MIN, i32::MIN),
            i32::MAX
        );
    }

    #[test]
    fn rounding_shift_is_half_away_from_zero() {
        for e in 0..31 {
            for x in [
                -1_000_001,
                -6,
                -5,
                -4,
                -3,
                -2,
                -1,
                0,
                1,
                2,
                3,
                5,
                6,
                999_999,
                i32::MAX,
                i32::MIN + 1,
            ] {
                assert_eq!(
                    rounding_divide_by_pot(x, e) as i64,
                    div_pot_ref(x, e),
                    "{x} >> {e}"
                );
            }
        }
    }

    #[test]
    fn multipliers_round_trip() {
        for m in [
            1e-9, 3.1e-4, 0.0078125, 0.25, 0.5, 0.75, 0.9999999, 1.0, 1.5, 7.3,
        ] {
            let (q, s) = quantize_multiplier(m);
            let back = q as f64 * 2f64.powi(s - 31);
            assert!((back - m).abs() <= m * 1e-9, "{m}: {q} 2^{s} = {back}");
            assert!(q >= 1 << 30, "{m}: {q}");
        }
        assert_eq!(quantize_multiplier(0.0), (0, 0));
        // x * m for exact dyadic multipliers is exact rounding of the product.
        let (q, s) = quantize_multiplier(0.25);
        assert_eq!(multiply_by_quantized_multiplier(10, q, s), 3); // 2.5 -> 3
        assert_eq!(multiply_by_quantized_multiplier(-10, q, s), -3);
        let (q, s) = quantize_multiplier(3.0);
        assert_eq!(multiply_by_quantized_multiplier(7, q, s), 21);
    }

    #[test]
    fn params_cover_the_range_and_zero() {
        let p = QParams::from_range(-1.0, 3.0);
        assert_eq!(p.quantize(0.0) as i32, p.zero_point);
        assert_eq!(p.dequantize(p.quantize(0.0)), 0.0);
        assert!((p.dequantize(-128) + 1.0).abs() <= p.scale);
        assert!((p.dequantize(127) - 3.0).abs() <= p.scale);
        let pos = QParams::from_range(0.5, 2.0);
        assert_eq!(pos.zero_point, -128);
    }
}
