use super::F32Slice;

/// Geometry of a 1-D convolution (zero padding, no dilation).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Conv1dSpec {
    pub c_in: usize,
    pub c_out: usize,
    pub kernel: usize,
    pub stride: usize,
    pub padding: usize,
}

impl Conv1dSpec {
    /// Output length for an input of `len_in` (PyTorch's formula).
    pub fn out_len(&self, len_in: usize) -> usize {
        (len_in + 2 * self.padding - self.kernel) / self.stride + 1
    }
    /// Output length of the transposed convolution with the same geometry.
    pub fn transposed_out_len(&self, len_in: usize) -> usize {
        (len_in - 1) * self.stride + self.kernel - 2 * self.padding
    }
}

/// Walks a 1-D convolution's taps: for every output channel `o`, input channel `i` and tap
/// `kk`, the outputs `t` in `t_lo..t_hi` read the in-bounds input `s = t * stride + kk - padding`
/// (the zero padding contributes nothing). Shared by the f32 and the int8 kernels.
#[inline(always)]
pub(crate) fn for_each_tap(
    spec: Conv1dSpec,
    len_in: usize,
    mut f: impl FnMut(usize, usize, usize, usize, usize),
) {
    let len_out = spec.out_len(len_in);
    let Conv1dSpec {
        c_in,
        c_out,
        kernel,
        stride,
        padding,
    } = spec;
    for o in 0..c_out {
        for i in 0..c_in {
            for kk in 0..kernel {
                let t_lo = padding.saturating_sub(kk).div_ceil(stride);
                let t_hi = (len_in + padding)
                    .saturating_sub(kk)
                    .div_ceil(stride)
                    .min(len_out);
                if t_lo < t_hi {
                    f(o, i, kk, t_lo, t_hi);
                }
            }
        }
    }
}

/// `y (c_out, out_len) = conv1d(x (c_in, len_in)) + bias`, or added to `y` when `accumulate`.
/// Weights `(c_out, c_in, kernel)`.
pub fn conv1d(
    spec: Conv1dSpec,
    x: &[f32],
    len_in: usize,
    w: F32Slice<'_>,
    b: F32Slice<'_>,
    y: &mut [f32],
    accumulate: bool,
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
        let yo = &mut y[o * len_out..(o + 1) * len_out];
        let bias = b.get(o);
        if accumulate {
            yo.iter_mut().for_each(|v| *v += bias);
        } else {
            yo.fill(bias);
        }
    }
    for_each_tap(spec, len_in, |o, i, kk, t_lo, t_hi| {
        let wv = w.get((o * c_in + i) * kernel + kk);
        let xi = &x[i * len_in..(i + 1) * len_in];
        let yo = &mut y[o * len_out..(o + 1) * len_out];
        if stride == 1 {
            let s_lo = t_lo + kk - padding;
            let src = &xi[s_lo..s_lo + (t_hi - t_lo)];
            for (yv, &xv) in yo[t_lo..t_hi].iter_mut().zip(src) {
                *yv += wv * xv;
            }
        } else {
            for t in t_lo..t_hi {
                yo[t] += wv * xi[t * stride + kk - padding];
            }
        }
    });
}

/// Walks a transposed convolution's taps: input `s` of channel `i` reaches output
/// `t = s * stride + kk - padding` of channel `o` through weight `(i, o, kk)`, whose index is
/// passed first. Shared by the f32 and the int8 kernels.
#[inline(always)]
pub(crate) fn for_each_transposed_tap(
    spec: Conv1dSpec,
    len_in: usize,
    mut f: impl FnMut(usize, usize, usize, usize, usize),
) {
    let len_out = spec.transposed_out_len(len_in);
    let Conv1dSpec {
        c_in,
        c_out,
        kernel,
        stride,
        padding,
    } = spec;
    for i in 0..c_in {
        for o in 0..c_out {
            for kk in 0..kernel {
                let wi = (i * c_out + o) * kernel + kk;
                for s in 0..len_in {
                    let t = s * stride + kk;
                    if t >= padding && t - padding < len_out {
                        f(wi, i, o, s, t - padding);
                    }
                }
            }
        }
    }
}

/// `y (c_out, out_len) = conv_transpose1d(x (c_in, len_in)) + bias`. Weights `(c_in, c_out, kernel)`.
pub fn conv_transpose1d(
    spec: Conv1dSpec,
    x: &[f32],
    len_in: usize,
    w: F32Slice<'_>,
    b: F32Slice<'_>,
    y: &mut [f32],
) {
    let len_out = spec.transposed_out_len(len_in);
    for o in 0..spec.c_out {
        y[o * len_out..(o + 1) * len_out].fill(b.get(o));
    }
    for_each_transposed_tap(spec, len_in, |wi, i, o, s, t| {
        y[o * len_out + t] += w.get(wi) * x[i * len_in + s];
    });
}
