use super::F32Slice;
use crate::config::Conv2dGeom;

/// Output positions `o` of a strided, padded axis whose input `o * stride + k - padding` lies
/// in `0..len_in`, for kernel tap `k`.
#[inline]
pub(crate) fn valid_range(
    k: usize,
    stride: usize,
    padding: usize,
    len_in: usize,
    len_out: usize,
) -> (usize, usize) {
    let lo = padding.saturating_sub(k).div_ceil(stride);
    let hi = (len_in + padding)
        .saturating_sub(k)
        .div_ceil(stride)
        .min(len_out);
    (lo, hi.max(lo))
}

/// `y (c_out, s_out, s_out) = conv2d(x (c_in, s_in, s_in)) + bias` on square maps.
/// Weights `(c_out, c_in, k, k)`; zero padding.
pub fn conv2d(
    g: Conv2dGeom,
    x: &[f32],
    s_in: usize,
    w: F32Slice<'_>,
    bias: Option<F32Slice<'_>>,
    y: &mut [f32],
) {
    let s_out = g.out_size(s_in);
    let plane_in = s_in * s_in;
    let plane_out = s_out * s_out;
    let k = g.kernel;
    for o in 0..g.c_out {
        let yo = &mut y[o * plane_out..(o + 1) * plane_out];
        yo.fill(bias.map_or(0.0, |b| b.get(o)));
        for i in 0..g.c_in {
            let xi = &x[i * plane_in..(i + 1) * plane_in];
            for ky in 0..k {
                let (oy_lo, oy_hi) = valid_range(ky, g.stride, g.padding, s_in, s_out);
                for kx in 0..k {
                    let wv = w.get(((o * g.c_in + i) * k + ky) * k + kx);
                    let (ox_lo, ox_hi) = valid_range(kx, g.stride, g.padding, s_in, s_out);
                    for oy in oy_lo..oy_hi {
                        let iy = oy * g.stride + ky - g.padding;
                        let row_in = &xi[iy * s_in..(iy + 1) * s_in];
                        let row_out = &mut yo[oy * s_out..(oy + 1) * s_out];
                        for ox in ox_lo..ox_hi {
                            row_out[ox] += wv * row_in[ox * g.stride + kx - g.padding];
                        }
                    }
                }
            }
        }
    }
}

/// `MaxPool2d(3, stride 2, padding 1)` on `channels` square maps of side `s_in`.
pub fn max_pool_3s2(x: &[f32], channels: usize, s_in: usize, y: &mut [f32]) {
    let s_out = (s_in + 2 - 3) / 2 + 1;
    for c in 0..channels {
        let xc = &x[c * s_in * s_in..(c + 1) * s_in * s_in];
        let yc = &mut y[c * s_out * s_out..(c + 1) * s_out * s_out];
        for oy in 0..s_out {
            for ox in 0..s_out {
                let mut m = f32::NEG_INFINITY;
                for ky in 0..3 {
                    let iy = (oy * 2 + ky).wrapping_sub(1);
                    if iy >= s_in {
                        continue;
                    }
                    for kx in 0..3 {
                        let ix = (ox * 2 + kx).wrapping_sub(1);
                        if ix < s_in {
                            m = m.max(xc[iy * s_in + ix]);
                        }
                    }
                }
                yc[oy * s_out + ox] = m;
            }
        }
    }
}

/// Spatial softmax (robomimic semantics): for each of the `k` maps of side `s`, the softmax
/// over positions and the expected `(x, y)` on a `[-1, 1]` grid (x along the width), written
/// as `[x0, y0, x1, y1, ...]`.
pub fn spatial_softmax(x: &[f32], k: usize, s: usize, out: &mut [f32]) {
    let step = if s > 1 { 2.0 / (s - 1) as f32 } else { 0.0 };
    let pos = |i: usize| if s > 1 { -1.0 + step * i as f32 } else { 0.0 };
    for (kk, xy) in out.chunks_exact_mut(2).enumerate().take(k) {
        let map = &x[kk * s * s..(kk + 1) * s * s];
        let m = map.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let (mut sum, mut ex, mut ey) = (0.0f32, 0.0f32, 0.0f32);
        for (i, &v) in map.iter().enumerate() {
            let e = libm::expf(v - m);
            sum += e;
            ex += e * pos(i % s);
            ey += e * pos(i / s);
        }
        xy[0] = ex / sum;
        xy[1] = ey / sum;
    }
}
