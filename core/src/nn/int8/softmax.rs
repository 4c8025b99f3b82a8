//! The int8 spatial softmax of the encoder's keypoint maps, and max pooling on codes.

use crate::nn::F32Slice;

/// Spatial softmax of `k` int8 maps of side `s` (encoded `q`): the weights
/// `exp((x - max) s_x)` come from `table[max_code - code]` (256 entries, `exp(-d s_x)`), then
/// the expected `(x, y)` on a `[-1, 1]` grid, as [`crate::nn::spatial_softmax`].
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::int8::reference::lcg;
    use crate::quant::QParams;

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
