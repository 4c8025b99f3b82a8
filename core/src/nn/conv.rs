use super::F32Slice;

/// Geometry of a 1-D convolution (zero padding, no dilation).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Conv1dSpec {
    /// Input channels.
    pub c_in: usize,
    /// Output channels.
    pub c_out: usize,
    /// Kernel width in taps.
    pub kernel: usize,
    /// Step between output positions, in input positions.
    pub stride: usize,
    /// Zero positions added at each end of the input.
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

/// Input channels whose padded windows are staged on the stack at once (at most 1.5 KiB).
const CI_CHUNK: usize = 16;
/// Values per window phase: `T - 1 + ceil(K / S)` for every blocked geometry below.
const WIN: usize = 12;

/// `y (c_out, out_len) = conv1d(x (c_in, len_in)) + bias`, or added to `y` when `accumulate`.
/// Weights `(c_out, c_in, kernel)`.
///
/// The common geometries (kernel 1, 3, 5 at stride 1, kernel 3 at stride 2) run register-blocked:
/// a tile of output positions of several output channels stays in registers over the input
/// channels, every weight is read once per tile as a whole little-endian word and used for all
/// the tile's positions. Other geometries take a direct loop.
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
    let y = &mut y[..spec.c_out * len_out];
    let x = &x[..spec.c_in * len_in];
    for (yo, bias) in y.chunks_exact_mut(len_out).zip(b.iter()) {
        if accumulate {
            yo.iter_mut().for_each(|v| *v += bias);
        } else {
            yo.fill(bias);
        }
    }
    let w = w.slice(0, spec.c_out * spec.c_in * spec.kernel).as_bytes();
    match (spec.kernel, spec.stride) {
        (5, 1) => blocked_by_len::<5, 1>(spec, x, len_in, w, y),
        (3, 1) => blocked_by_len::<3, 1>(spec, x, len_in, w, y),
        (1, 1) => blocked_by_len::<1, 1>(spec, x, len_in, w, y),
        (3, 2) => blocked_by_len::<3, 2>(spec, x, len_in, w, y),
        _ => conv1d_direct(spec, x, len_in, w, y),
    }
}

/// The direct loop over [`for_each_tap`] (any geometry), adding into `y`.
fn conv1d_direct(spec: Conv1dSpec, x: &[f32], len_in: usize, w: &[u8], y: &mut [f32]) {
    let len_out = spec.out_len(len_in);
    let Conv1dSpec {
        c_in,
        kernel,
        stride,
        padding,
        ..
    } = spec;
    let w = F32Slice::from_words(w);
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

/// Picks the register block by output length: 4 channels x 8 positions, or 8 x 4 for short rows.
fn blocked_by_len<const K: usize, const S: usize>(
    spec: Conv1dSpec,
    x: &[f32],
    len_in: usize,
    w: &[u8],
    y: &mut [f32],
) {
    if spec.out_len(len_in) >= 8 {
        blocked::<K, S, 4, 8>(spec, x, len_in, w, y)
    } else {
        blocked::<K, S, 8, 4>(spec, x, len_in, w, y)
    }
}

#[inline(always)]
fn word(b: &[u8]) -> f32 {
    f32::from_le_bytes([b[0], b[1], b[2], b[3]])
}

/// Register-blocked conv1d, adding into `y` (bias already there). For every tile of `T` output
/// positions and chunk of input channels, the zero-padded input windows are staged once on the
/// stack, split by phase (`win[r][j] = x[(t0 + j) * S + r - padding]`) so that every tap reads
/// `T` consecutive values; then each block of `OC` output channels (and the leftover channels
/// one at a time) accumulates the chunk in registers.
fn blocked<const K: usize, const S: usize, const OC: usize, const T: usize>(
    spec: Conv1dSpec,
    x: &[f32],
    len_in: usize,
    w: &[u8],
    y: &mut [f32],
) {
    let len_out = spec.out_len(len_in);
    let Conv1dSpec {
        c_in,
        c_out,
        padding,
        ..
    } = spec;
    debug_assert!(T - 1 + K.div_ceil(S) <= WIN);
    let row = c_in * K * 4; // weight bytes of one output channel
    let mut win = [[[0.0f32; WIN]; S]; CI_CHUNK];
    for t0 in (0..len_out).step_by(T) {
        let n_t = T.min(len_out - t0);
        for i0 in (0..c_in).step_by(CI_CHUNK) {
            let n_i = CI_CHUNK.min(c_in - i0);
            for (ci, wc) in win[..n_i].iter_mut().enumerate() {
                let xi = &x[(i0 + ci) * len_in..(i0 + ci + 1) * len_in];
                for (r, wr) in wc.iter_mut().enumerate() {
                    for (j, v) in wr.iter_mut().enumerate() {
                        let s = ((t0 + j) * S + r).wrapping_sub(padding);
                        *v = if s < len_in { xi[s] } else { 0.0 };
                    }
                }
            }
            let wins = &win[..n_i];
            let w_at = |o: usize| &w[o * row + i0 * K * 4..o * row + (i0 + n_i) * K * 4];
            let mut o = 0;
            while o + OC <= c_out {
                let rows: [&[u8]; OC] = core::array::from_fn(|oc| w_at(o + oc));
                let acc = tile::<K, S, OC, T>(wins, rows);
                store::<OC, T>(y, len_out, o, t0, n_t, &acc);
                o += OC;
            }
            while o < c_out {
                let acc = tile::<K, S, 1, T>(wins, [w_at(o)]);
                store::<1, T>(y, len_out, o, t0, n_t, &acc);
                o += 1;
            }
        }
    }
}

/// The micro-kernel: `acc[oc][t] = sum over the chunk's channels and taps of
/// w[oc][ci, k] * win[ci][k % S][k / S + t]`.
#[inline(always)]
fn tile<const K: usize, const S: usize, const OC: usize, const T: usize>(
    wins: &[[[f32; WIN]; S]],
    rows: [&[u8]; OC],
) -> [[f32; T]; OC] {
    let mut acc = [[0.0f32; T]; OC];
    for (ci, wc) in wins.iter().enumerate() {
        let ws: [&[u8]; OC] = core::array::from_fn(|oc| &rows[oc][ci * K * 4..(ci + 1) * K * 4]);
        for k in 0..K {
            let xs: &[f32; T] = wc[k % S][k / S..k / S + T].try_into().unwrap();
            for oc in 0..OC {
                let wv = word(&ws[oc][k * 4..k * 4 + 4]);
                for t in 0..T {
                    acc[oc][t] += wv * xs[t];
                }
            }
        }
    }
    acc
}

#[inline(always)]
fn store<const OC: usize, const T: usize>(
    y: &mut [f32],
    len_out: usize,
    o: usize,
    t0: usize,
    n_t: usize,
    acc: &[[f32; T]; OC],
) {
    for (oc, a) in acc.iter().enumerate() {
        let yo = &mut y[(o + oc) * len_out + t0..(o + oc) * len_out + t0 + n_t];
        for (v, &d) in yo.iter_mut().zip(a) {
            *v += d;
        }
    }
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
///
/// The U-Net's upsampling geometry (kernel 4, stride 2, padding 1) runs register-blocked as two
/// interleaved 2-tap correlations (even outputs take taps 1 and 3, odd outputs taps 0 and 2);
/// other geometries take a direct loop.
pub fn conv_transpose1d(
    spec: Conv1dSpec,
    x: &[f32],
    len_in: usize,
    w: F32Slice<'_>,
    b: F32Slice<'_>,
    y: &mut [f32],
) {
    let len_out = spec.transposed_out_len(len_in);
    let y = &mut y[..spec.c_out * len_out];
    let x = &x[..spec.c_in * len_in];
    for (yo, bias) in y.chunks_exact_mut(len_out).zip(b.iter()) {
        yo.fill(bias);
    }
    let w = w.slice(0, spec.c_in * spec.c_out * spec.kernel);
    if (spec.kernel, spec.stride, spec.padding) == (4, 2, 1) {
        upsample_k4s2p1::<4, 4>(spec, x, len_in, w.as_bytes(), y);
    } else {
        for_each_transposed_tap(spec, len_in, |wi, i, o, s, t| {
            y[o * len_out + t] += w.get(wi) * x[i * len_in + s];
        });
    }
}

/// Kernel 4, stride 2, padding 1: `y[o, 2m] += w[i, o, 1] x[i, m] + w[i, o, 3] x[i, m - 1]` and
/// `y[o, 2m + 1] += w[i, o, 0] x[i, m + 1] + w[i, o, 2] x[i, m]`, blocked as [`blocked`].
fn upsample_k4s2p1<const OC: usize, const T: usize>(
    spec: Conv1dSpec,
    x: &[f32],
    len_in: usize,
    w: &[u8],
    y: &mut [f32],
) {
    let Conv1dSpec { c_in, c_out, .. } = spec;
    let len_out = 2 * len_in;
    // win[ci][j] = x[i0 + ci, m0 + j - 1], zero outside.
    let mut win = [[0.0f32; WIN]; CI_CHUNK];
    for m0 in (0..len_in).step_by(T) {
        let n_m = T.min(len_in - m0);
        for i0 in (0..c_in).step_by(CI_CHUNK) {
            let n_i = CI_CHUNK.min(c_in - i0);
            for (ci, wc) in win[..n_i].iter_mut().enumerate() {
                let xi = &x[(i0 + ci) * len_in..(i0 + ci + 1) * len_in];
                for (j, v) in wc[..T + 2].iter_mut().enumerate() {
                    let s = (m0 + j).wrapping_sub(1);
                    *v = if s < len_in { xi[s] } else { 0.0 };
                }
            }
            let wins = &win[..n_i];
            let mut o = 0;
            while o < c_out {
                let n_o = OC.min(c_out - o);
                // acc[oc][0] even outputs, acc[oc][1] odd outputs.
                let mut acc = [[[0.0f32; T]; 2]; OC];
                for (ci, wc) in wins.iter().enumerate() {
                    let base = ((i0 + ci) * c_out + o) * 16;
                    let ws = &w[base..base + n_o * 16];
                    let x0: &[f32; T] = wc[..T].try_into().unwrap();
                    let x1: &[f32; T] = wc[1..T + 1].try_into().unwrap();
                    let x2: &[f32; T] = wc[2..T + 2].try_into().unwrap();
                    for (a, wk) in acc.iter_mut().zip(ws.chunks_exact(16)) {
                        let (w0, w1) = (word(&wk[0..4]), word(&wk[4..8]));
                        let (w2, w3) = (word(&wk[8..12]), word(&wk[12..16]));
                        for t in 0..T {
                            a[0][t] += w1 * x1[t] + w3 * x0[t];
                            a[1][t] += w0 * x2[t] + w2 * x1[t];
                        }
                    }
                }
                for (oc, a) in acc[..n_o].iter().enumerate() {
                    let yo =
                        &mut y[(o + oc) * len_out + 2 * m0..(o + oc) * len_out + 2 * (m0 + n_m)];
                    for (t, pair) in yo.chunks_exact_mut(2).enumerate() {
                        pair[0] += a[0][t];
                        pair[1] += a[1][t];
                    }
                }
                o += n_o;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use std::vec;
    use std::vec::Vec;

    fn values(n: usize, seed: u32) -> Vec<f32> {
        let mut s = seed.wrapping_mul(2654435761).wrapping_add(1);
        (0..n)
            .map(|_| {
                s ^= s << 13;
                s ^= s >> 17;
                s ^= s << 5;
                (s % 2001) as f32 / 1000.0 - 1.0
            })
            .collect()
    }

    fn bytes(v: &[f32]) -> Vec<u8> {
        v.iter().flat_map(|x| x.to_le_bytes()).collect()
    }

    /// The blocked kernels against an f64 direct definition, over block and chunk edges.
    #[test]
    fn blocked_conv1d_matches_definition() {
        for &(k, stride) in &[(5, 1), (3, 1), (1, 1), (3, 2), (2, 1), (4, 3)] {
            for &c_in in &[1, 3, 16, 17, 40] {
                for &c_out in &[1, 4, 7, 8, 13] {
                    for &len in &[1, 4, 5, 8, 9, 16, 23] {
                        let padding = if k == 1 { 0 } else { k / 2 };
                        let spec = Conv1dSpec {
                            c_in,
                            c_out,
                            kernel: k,
                            stride,
                            padding,
                        };
                        if len + 2 * padding < k {
                            continue;
                        }
                        let out = spec.out_len(len);
                        let x = values(c_in * len, 1);
                        let w = values(c_out * c_in * k, 2);
                        let b = values(c_out, 3);
                        let y0 = values(c_out * out, 4);
                        let (wb, bb) = (bytes(&w), bytes(&b));
                        for accumulate in [false, true] {
                            let mut y = y0.clone();
                            let wf = F32Slice::new(&wb).unwrap();
                            let bf = F32Slice::new(&bb).unwrap();
                            conv1d(spec, &x, len, wf, bf, &mut y, accumulate);
                            for o in 0..c_out {
                                for t in 0..out {
                                    let mut e = b[o] as f64;
                                    if accumulate {
                                        e += y0[o * out + t] as f64;
                                    }
                                    for i in 0..c_in {
                                        for kk in 0..k {
                                            let s = (t * stride + kk) as isize - padding as isize;
                                            if s >= 0 && (s as usize) < len {
                                                e += w[(o * c_in + i) * k + kk] as f64
                                                    * x[i * len + s as usize] as f64;
                                            }
                                        }
                                    }
                                    let a = y[o * out + t] as f64;
                                    assert!((a - e).abs() < 1e-4, "{spec:?} len {len} o {o} t {t}");
                                }
                            }
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn blocked_conv_transpose1d_matches_definition() {
        for &(k, stride, padding) in &[(4, 2, 1), (3, 2, 1), (4, 2, 0)] {
            for &c_in in &[1, 5, 16, 33] {
                for &c_out in &[1, 3, 4, 9] {
                    for &len in &[1, 3, 4, 8, 11] {
                        let spec = Conv1dSpec {
                            c_in,
                            c_out,
                            kernel: k,
                            stride,
                            padding,
                        };
                        let out = spec.transposed_out_len(len);
                        let x = values(c_in * len, 5);
                        let w = values(c_in * c_out * k, 6);
                        let b = values(c_out, 7);
                        let mut r = vec![0.0f64; c_out * out];
                        for o in 0..c_out {
                            r[o * out..(o + 1) * out].fill(b[o] as f64);
                        }
                        for i in 0..c_in {
                            for o in 0..c_out {
                                for s in 0..len {
                                    for kk in 0..k {
                                        let t = (s * stride + kk) as isize - padding as isize;
                                        if t >= 0 && (t as usize) < out {
                                            r[o * out + t as usize] += w[(i * c_out + o) * k + kk]
                                                as f64
                                                * x[i * len + s] as f64;
                                        }
                                    }
                                }
                            }
                        }
                        let (wb, bb) = (bytes(&w), bytes(&b));
                        let mut y = vec![0.0; c_out * out];
                        conv_transpose1d(
                            spec,
                            &x,
                            len,
                            F32Slice::new(&wb).unwrap(),
                            F32Slice::new(&bb).unwrap(),
                            &mut y,
                        );
                        for (a, e) in y.iter().zip(&r) {
                            assert!((*a as f64 - e).abs() < 1e-4, "{spec:?} len {len}");
                        }
                    }
                }
            }
        }
    }
}
