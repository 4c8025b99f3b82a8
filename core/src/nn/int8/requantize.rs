//! Epilogues of the int32 accumulators: requantization to int8 (per-channel Q31 multipliers),
//! dequantization to f32, and 256-entry int8 tables (Mish).

use super::{I32Slice, I8Slice};
use crate::nn::F32Slice;
use crate::quant::requantize;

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
    use crate::quant::QParams;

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
}
