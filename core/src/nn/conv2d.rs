use super::F32Slice;

/// One conv layer of the image trunk, as the trunk graph runs it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Conv2dGeom {
    /// Input channels.
    pub c_in: usize,
    /// Output channels.
    pub c_out: usize,
    /// Side of the square `kernel x kernel` window.
    pub kernel: usize,
    /// Step between output positions on both axes, in input positions.
    pub stride: usize,
    /// Zero rows and columns added on every side of the input.
    pub padding: usize,
}

impl Conv2dGeom {
    /// Output side for a square input of side `size` (PyTorch's formula).
    /// Saturating: a kernel larger than the padded input gives 1 here and is rejected by
    /// `EncoderConfig::validate`.
    pub fn out_size(&self, size: usize) -> usize {
        (size + 2 * self.padding).saturating_sub(self.kernel) / self.stride.max(1) + 1
    }
}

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

/// Walks a square 2-D convolution's taps row by row: for weight index `wi` of `(o, i, ky, kx)`
/// and each output row, `f(wi, y_start, x_start, n)` adds `w[wi] * x[x_start + j * stride]` to
/// `y[y_start + j]` for `j < n` (only in-bounds inputs: zero padding adds nothing). Output
/// channel `o` is visited in full before `o + 1`. Shared by the f32 and the int8 kernels.
#[inline(always)]
pub(crate) fn for_each_tap_row(
    g: Conv2dGeom,
    s_in: usize,
    mut f: impl FnMut(usize, usize, usize, usize),
) {
    let s_out = g.out_size(s_in);
    let (plane_in, plane_out, k) = (s_in * s_in, s_out * s_out, g.kernel);
    for o in 0..g.c_out {
        for i in 0..g.c_in {
            for ky in 0..k {
                let (oy_lo, oy_hi) = valid_range(ky, g.stride, g.padding, s_in, s_out);
                for kx in 0..k {
                    let wi = ((o * g.c_in + i) * k + ky) * k + kx;
                    let (ox_lo, ox_hi) = valid_range(kx, g.stride, g.padding, s_in, s_out);
                    if ox_lo >= ox_hi {
                        continue;
                    }
                    for oy in oy_lo..oy_hi {
                        let iy = oy * g.stride + ky - g.padding;
                        let ix = ox_lo * g.stride + kx - g.padding;
                        f(
                            wi,
                            o * plane_out + oy * s_out + ox_lo,
                            i * plane_in + iy * s_in + ix,
                            ox_hi - ox_lo,
                        );
                    }
                }
            }
        }
    }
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
    let plane_out = s_out * s_out;
    for o in 0..g.c_out {
        y[o * plane_out..(o + 1) * plane_out].fill(bias.map_or(0.0, |b| b.get(o)));
    }
    let stride = g.stride;
    for_each_tap_row(g, s_in, |wi, ys, xs, n| {
        let wv = w.get(wi);
        for (j, yv) in y[ys..ys + n].iter_mut().enumerate() {
            *yv += wv * x[xs + j * stride];
        }
    });
}

/// `MaxPool2d(3, stride 2, padding 1)` on `channels` square maps of side `s_in` (f32, or int8
/// codes: the maximum commutes with a monotonic quantization).
pub fn max_pool_3s2<T: Copy + PartialOrd>(x: &[T], channels: usize, s_in: usize, y: &mut [T]) {
    let s_out = (s_in + 2 - 3) / 2 + 1;
    for c in 0..channels {
        let xc = &x[c * s_in * s_in..(c + 1) * s_in * s_in];
        let yc = &mut y[c * s_out * s_out..(c + 1) * s_out * s_out];
        for oy in 0..s_out {
            for ox in 0..s_out {
                // The centre tap (2 oy, 2 ox) is always inside; padding never wins a max.
                let mut m = xc[(oy * 2).min(s_in - 1) * s_in + (ox * 2).min(s_in - 1)];
                for ky in 0..3 {
                    let iy = (oy * 2 + ky).wrapping_sub(1);
                    if iy >= s_in {
                        continue;
                    }
                    for kx in 0..3 {
                        let ix = (ox * 2 + kx).wrapping_sub(1);
                        if ix < s_in && xc[iy * s_in + ix] > m {
                            m = xc[iy * s_in + ix];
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
