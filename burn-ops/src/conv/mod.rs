//! Convolution as matrix products over NCHW frames: the forward pass, the gradient with
//! respect to the input ("backward data") and the one with respect to the weights. A
//! transposed convolution is the backward-data pass of the convolution it inverts, so these
//! three passes serve both (and 1-D convolutions, as frames of height 1).
//!
//! Four ways to lay the work out for `gemm`, chosen by geometry ([`Path::of`],
//! docs/training-speed.md): [`plane`] (small planes, any stride), [`row_shift`] (stride 1,
//! 2-D), [`joined`] (stride 1, 1-D) and [`columns`] (im2col, any stride). Work is split by
//! frames over rayon's pool, each thread with its own scratch, in chunks fixed by the shape
//! alone so that any thread count gives the same bits. The input gradient of a stride-1 layer
//! is the forward pass of the flipped kernel.

use super::par::PARTS;

/// Input positions times output positions up to which a convolution takes the plane path.
const PLANE_MAX: usize = 16 * 16;

mod columns;
mod joined;
mod plane;
mod row_shift;

/// Geometry of a convolution of `n` frames of `c_in x h x w` by `c_out` filters of
/// `c_in x kh x kw` (PyTorch's weight layout `(c_out, c_in, kh, kw)`), no groups or dilation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvGeom {
    pub n: usize,
    pub c_in: usize,
    pub h: usize,
    pub w: usize,
    pub c_out: usize,
    pub kh: usize,
    pub kw: usize,
    pub stride: [usize; 2],
    pub pad: [usize; 2],
}

impl ConvGeom {
    pub fn out_h(&self) -> usize {
        (self.h + 2 * self.pad[0] - self.kh) / self.stride[0] + 1
    }
    pub fn out_w(&self) -> usize {
        (self.w + 2 * self.pad[1] - self.kw) / self.stride[1] + 1
    }
    /// Multiply-adds of one pass.
    fn macs(&self) -> usize {
        self.n * self.out_frame() * self.taps()
    }
    /// Rows of the column matrix: one per input channel and tap.
    fn taps(&self) -> usize {
        self.c_in * self.kh * self.kw
    }
    /// Output positions per frame.
    fn positions(&self) -> usize {
        self.out_h() * self.out_w()
    }
    fn in_frame(&self) -> usize {
        self.c_in * self.h * self.w
    }
    fn out_frame(&self) -> usize {
        self.c_out * self.positions()
    }
    /// A 1x1 convolution with stride 1 and no padding: a frame is its own column matrix.
    fn pointwise(&self) -> bool {
        self.kh == 1 && self.kw == 1 && self.stride == [1, 1] && self.pad == [0, 0]
    }
    /// Stride 1 and a kernel taller than one row: the row-shift path (below).
    fn row_shifted(&self) -> bool {
        self.stride == [1, 1] && self.kh > 1 && self.kw > 0
    }
    /// The stride-1 convolution whose forward pass is this one's backward-data pass: from the
    /// output's space back to the input's, by the flipped kernel.
    fn flipped(&self) -> Option<ConvGeom> {
        let pad = [
            (self.kh - 1).checked_sub(self.pad[0])?,
            (self.kw - 1).checked_sub(self.pad[1])?,
        ];
        (self.stride == [1, 1]).then_some(ConvGeom {
            n: self.n,
            c_in: self.c_out,
            h: self.out_h(),
            w: self.out_w(),
            c_out: self.c_in,
            kh: self.kh,
            kw: self.kw,
            stride: [1, 1],
            pad,
        })
    }
    /// Planes small enough for the plane path: its matrix holds `h * w` entries per output
    /// position and channel pair where im2col's columns hold `kh * kw`, and below this size the
    /// per-frame products of the other paths cost more in overhead than the extra zeros do
    /// (measured on the decoder's layers; `conv_rates` below).
    fn planar(&self) -> bool {
        self.h * self.w * self.positions() <= PLANE_MAX && self.h > 1
    }
    /// A 1-D convolution with stride 1 (height 1): the joined path (below).
    fn joined(&self) -> bool {
        self.h == 1 && self.kh == 1 && self.pad[0] == 0 && self.stride == [1, 1] && self.kw > 1
    }
    /// Rows of the row-shift column matrix: one per input channel and horizontal tap.
    fn row_taps(&self) -> usize {
        self.c_in * self.kw
    }
    /// Height of the row-shift planes: the input padded above and below.
    fn padded_h(&self) -> usize {
        self.h + 2 * self.pad[0]
    }
    /// Frames per chunk: enough columns for an efficient product (about 512), while leaving
    /// [`PARTS`]` / 2` chunks or more when there are frames enough. A function of the shape
    /// alone: the chunk sets gemm's shapes, and so the order of its sums.
    fn chunk(&self) -> usize {
        let wanted = 512usize.div_ceil(self.positions().max(1));
        wanted.clamp(1, (self.n / (PARTS / 2)).max(1))
    }
}

/// The range of output columns `ox` whose input column `ox * stride + kx - pad` lies in
/// `0..w`.
fn valid_range(w: usize, wo: usize, kx: usize, stride: usize, pad: usize) -> (usize, usize) {
    let lo = pad.saturating_sub(kx).div_ceil(stride);
    let hi = if w + pad > kx {
        ((w - 1 + pad - kx) / stride + 1).min(wo)
    } else {
        0
    };
    (lo.min(hi), hi)
}

/// `dst = src` for the short rows of the column matrices (tens of values): fixed-size block
/// moves, where a slice copy of unknown length is a call to `memmove` per row.
#[inline(always)]
fn copy_short(dst: &mut [f32], src: &[f32]) {
    let mut d = dst.chunks_exact_mut(8);
    let mut s = src.chunks_exact(8);
    for (d, s) in (&mut d).zip(&mut s) {
        if let (Ok(d), Ok(s)) = (<&mut [f32; 8]>::try_from(d), <&[f32; 8]>::try_from(s)) {
            *d = *s;
        }
    }
    for (d, s) in d.into_remainder().iter_mut().zip(s.remainder()) {
        *d = *s;
    }
}

/// `dst = src` for a row of taps: fixed-size copies for the model's kernel widths, which
/// compile to a few moves where a slice copy of unknown length calls `memmove`.
#[inline(always)]
fn copy_taps(dst: &mut [f32], src: &[f32]) {
    fn fixed<const N: usize>(dst: &mut [f32], src: &[f32]) {
        if let (Ok(d), Ok(s)) = (<&mut [f32; N]>::try_from(dst), <&[f32; N]>::try_from(src)) {
            *d = *s;
        }
    }
    match dst.len() {
        3 => fixed::<3>(dst, src),
        5 => fixed::<5>(dst, src),
        _ => dst.copy_from_slice(src),
    }
}

/// `w`, in PyTorch's layout `(c_out, c_in, kh, kw)`, rearranged so that weight
/// `(co, ci, ky, kx)` lands at `at(co, ci, ky, kx)`: the one definition of each path's layout.
fn weights_to(
    g: &ConvGeom,
    w: &[f32],
    at: impl Fn(usize, usize, usize, usize) -> usize,
) -> Vec<f32> {
    let mut out = vec![0.0; w.len()];
    for_each_weight(g, |i, co, ci, ky, kx| out[at(co, ci, ky, kx)] = w[i]);
    out
}

/// The inverse of [`weights_to`]: PyTorch's layout from one described by `at`.
fn weights_from(
    g: &ConvGeom,
    v: &[f32],
    at: impl Fn(usize, usize, usize, usize) -> usize,
) -> Vec<f32> {
    let mut out = vec![0.0; v.len()];
    for_each_weight(g, |i, co, ci, ky, kx| out[i] = v[at(co, ci, ky, kx)]);
    out
}

/// `f(index, co, ci, ky, kx)` for every weight, `index` its place in PyTorch's layout.
fn for_each_weight(g: &ConvGeom, mut f: impl FnMut(usize, usize, usize, usize, usize)) {
    for co in 0..g.c_out {
        for ci in 0..g.c_in {
            for ky in 0..g.kh {
                for kx in 0..g.kw {
                    f(((co * g.c_in + ci) * g.kh + ky) * g.kw + kx, co, ci, ky, kx);
                }
            }
        }
    }
}

/// The weights of [`ConvGeom::flipped`]: `(c_in, c_out, kh, kw)`, each kernel rotated by 180°.
fn flipped_weights(g: &ConvGeom, w: &[f32]) -> Vec<f32> {
    weights_to(g, w, |co, ci, ky, kx| {
        ((ci * g.c_out + co) * g.kh + (g.kh - 1 - ky)) * g.kw + (g.kw - 1 - kx)
    })
}

fn add_pairs(
    (mut a, mut b): (Vec<f32>, Vec<f32>),
    (c, d): (Vec<f32>, Vec<f32>),
) -> (Vec<f32>, Vec<f32>) {
    a.iter_mut().zip(&c).for_each(|(x, y)| *x += y);
    b.iter_mut().zip(&d).for_each(|(x, y)| *x += y);
    (a, b)
}

/// The ways a convolution's passes can be laid out for `gemm` (the modules above).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Path {
    Plane,
    Joined,
    RowShift,
    Columns,
}

impl Path {
    /// Every path, for tests and benchmarks that run each one that [`takes`](Self::takes) a
    /// geometry.
    #[cfg(test)]
    pub const ALL: [Path; 4] = [Path::Plane, Path::Joined, Path::RowShift, Path::Columns];

    /// The path [`forward`] and the backward passes take for `g`: the fastest on the layers
    /// measured (`conv_rates` below).
    pub fn of(g: &ConvGeom) -> Path {
        if g.planar() {
            Path::Plane
        } else if g.joined() {
            Path::Joined
        } else if g.row_shifted() {
            Path::RowShift
        } else {
            Path::Columns
        }
    }

    /// Can this path compute `g`? The plane and column paths take any geometry.
    #[cfg(test)]
    pub fn takes(self, g: &ConvGeom) -> bool {
        match self {
            Path::Plane | Path::Columns => true,
            Path::Joined => g.joined(),
            Path::RowShift => g.row_shifted(),
        }
    }
}

/// `y = conv(x, w) + bias`: `x (n, c_in, h, w)`, `w (c_out, c_in, kh, kw)`, `y (n, c_out,
/// out_h, out_w)`.
pub fn forward(g: &ConvGeom, x: &[f32], w: &[f32], bias: Option<&[f32]>) -> Vec<f32> {
    forward_on(Path::of(g), g, x, w, bias)
}

/// The gradient of [`forward`] with respect to `x`, from the output gradient `dy`.
pub fn backward_data(g: &ConvGeom, dy: &[f32], w: &[f32]) -> Vec<f32> {
    backward_data_on(Path::of(g), g, dy, w)
}

/// The gradients of [`forward`] with respect to the weights `(c_out, c_in, kh, kw)` and the
/// bias `(c_out)`, from the input `x` and the output gradient `dy`.
pub fn backward_weight(g: &ConvGeom, x: &[f32], dy: &[f32]) -> (Vec<f32>, Vec<f32>) {
    backward_weight_on(Path::of(g), g, x, dy)
}

/// [`forward`] on `path`, which must [`take`](Path::takes) `g`.
pub fn forward_on(
    path: Path,
    g: &ConvGeom,
    x: &[f32],
    w: &[f32],
    bias: Option<&[f32]>,
) -> Vec<f32> {
    let mut y = vec![0.0f32; g.n * g.out_frame()];
    match path {
        Path::Plane => plane::forward(g, x, w, &mut y),
        Path::Joined => joined::forward(g, x, w, &mut y),
        Path::RowShift => row_shift::forward(g, x, w, &mut y),
        Path::Columns => columns::forward(g, x, w, &mut y),
    }
    if let Some(b) = bias {
        for (row, &bv) in y.chunks_mut(g.positions()).zip(b.iter().cycle()) {
            row.iter_mut().for_each(|v| *v += bv);
        }
    }
    y
}

/// [`backward_data`] on `path`, which must [`take`](Path::takes) `g`.
pub fn backward_data_on(path: Path, g: &ConvGeom, dy: &[f32], w: &[f32]) -> Vec<f32> {
    if path == Path::Plane {
        return plane::backward_data(g, dy, w);
    }
    // Stride 1: the forward pass of the flipped kernel (column copies, no scatter-add), on the
    // same path (the flipped geometry keeps the kernel, the stride and the height).
    match g.flipped() {
        Some(f) => forward_on(path, &f, dy, &flipped_weights(g, w), None),
        None => columns::backward_data(g, dy, w),
    }
}

/// [`backward_weight`] on `path`, which must [`take`](Path::takes) `g`.
pub fn backward_weight_on(path: Path, g: &ConvGeom, x: &[f32], dy: &[f32]) -> (Vec<f32>, Vec<f32>) {
    match path {
        Path::Plane => plane::backward_weight(g, x, dy),
        Path::RowShift => row_shift::backward_weight(g, x, dy),
        // The joined weight pass beats the column one only while the channels are few
        // (measured on the U-Net's layers; `conv_rates` below).
        Path::Joined if g.c_in * g.c_out <= 64 * 64 => joined::backward_weight(g, x, dy),
        Path::Joined | Path::Columns => columns::backward_weight(g, x, dy),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The convolution by its definition, one multiply-add at a time.
    fn direct(g: &ConvGeom, x: &[f32], w: &[f32]) -> Vec<f32> {
        let (ho, wo) = (g.out_h(), g.out_w());
        let mut y = vec![0.0; g.n * g.c_out * ho * wo];
        for n in 0..g.n {
            for co in 0..g.c_out {
                for oy in 0..ho {
                    for ox in 0..wo {
                        let mut s = 0.0;
                        for ci in 0..g.c_in {
                            for ky in 0..g.kh {
                                for kx in 0..g.kw {
                                    let iy = (oy * g.stride[0] + ky) as isize - g.pad[0] as isize;
                                    let ix = (ox * g.stride[1] + kx) as isize - g.pad[1] as isize;
                                    if iy < 0 || ix < 0 || iy >= g.h as isize || ix >= g.w as isize
                                    {
                                        continue;
                                    }
                                    s += x[((n * g.c_in + ci) * g.h + iy as usize) * g.w
                                        + ix as usize]
                                        * w[((co * g.c_in + ci) * g.kh + ky) * g.kw + kx];
                                }
                            }
                        }
                        y[((n * g.c_out + co) * ho + oy) * wo + ox] = s;
                    }
                }
            }
        }
        y
    }

    fn values(n: usize, seed: f32) -> Vec<f32> {
        (0..n).map(|i| ((i as f32 + seed) * 0.7311).sin()).collect()
    }

    fn geoms() -> Vec<ConvGeom> {
        let g = |n, c_in, h, w, c_out, kh, kw, s: usize, p: usize| ConvGeom {
            n,
            c_in,
            h,
            w,
            c_out,
            kh,
            kw,
            stride: [s, s],
            pad: [p, p],
        };
        vec![
            g(3, 2, 7, 6, 4, 3, 3, 1, 1),
            g(5, 3, 9, 9, 2, 3, 3, 2, 1),
            g(2, 4, 6, 6, 3, 5, 5, 1, 2),
            g(9, 4, 5, 5, 3, 1, 1, 1, 0),
            g(2, 3, 4, 4, 2, 4, 4, 2, 1),
            g(20, 5, 4, 4, 3, 5, 5, 1, 2),
            g(9, 3, 4, 4, 17, 3, 3, 1, 1),
            ConvGeom {
                h: 1,
                kh: 1,
                stride: [1, 2],
                pad: [0, 1],
                ..g(40, 3, 1, 8, 5, 1, 3, 1, 0)
            },
            ConvGeom {
                h: 1,
                kh: 1,
                pad: [0, 2],
                ..g(11, 3, 1, 7, 4, 1, 5, 1, 0)
            },
        ]
    }

    /// `<forward(x), v> = <x, backward_data(v)>` and `<forward(x), v>` is linear in `w` with
    /// gradient `backward_weight(x, v)`: on every path the two backward kernels are the
    /// adjoints of the forward one, which itself matches the definition.
    #[test]
    fn forward_matches_the_definition_and_the_backward_passes_are_its_adjoints() {
        for path in Path::ALL {
            for g in geoms().into_iter().filter(|g| path.takes(g)) {
                let name = format!("{path:?}");
                let x = values(g.n * g.c_in * g.h * g.w, 0.0);
                let w = values(g.c_out * g.c_in * g.kh * g.kw, 3.0);
                let b = values(g.c_out, 7.0);
                let y = forward_on(path, &g, &x, &w, Some(&b));
                let want = direct(&g, &x, &w);
                let p = g.out_h() * g.out_w();
                for (i, (a, d)) in y.iter().zip(&want).enumerate() {
                    let bias = b[(i / p) % g.c_out];
                    assert!((a - d - bias).abs() < 1e-4, "{name} {g:?} forward at {i}");
                }
                let v = values(y.len(), 11.0);
                let dot = |a: &[f32], b: &[f32]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f32>();
                let yv = dot(&want, &v);
                let dx = backward_data_on(path, &g, &v, &w);
                assert!(
                    (dot(&x, &dx) - yv).abs() < 1e-3 * yv.abs().max(1.0),
                    "{name} {g:?} data"
                );
                let (dw, db) = backward_weight_on(path, &g, &x, &v);
                assert!(
                    (dot(&w, &dw) - yv).abs() < 1e-3 * yv.abs().max(1.0),
                    "{name} {g:?} weight"
                );
                for (co, d) in db.iter().enumerate() {
                    let s: f32 = (0..g.n)
                        .flat_map(|n| v[(n * g.c_out + co) * p..(n * g.c_out + co + 1) * p].iter())
                        .sum();
                    assert!((d - s).abs() < 1e-3, "{name} {g:?} bias");
                }
            }
        }
    }
}

#[cfg(test)]
mod timing {
    use super::*;

    /// Not a test: `cargo test --release -p crossway-burn-ops conv_rates -- --ignored --nocapture`
    /// prints multiply-adds per second of each pass on the decoder's largest layers.
    #[test]
    #[ignore]
    fn conv_rates() {
        let g = |n, c_in, h, c_out, k: usize| ConvGeom {
            n,
            c_in,
            h,
            w: h,
            c_out,
            kh: k,
            kw: k,
            stride: [1, 1],
            pad: [k / 2, k / 2],
        };
        let seq = |n, c_in, l, c_out| ConvGeom {
            h: 1,
            w: l,
            kh: 1,
            pad: [0, 2],
            ..g(n, c_in, 1, c_out, 5)
        };
        let s2 = |n, c_in, h, c_out| ConvGeom {
            stride: [2, 2],
            pad: [1, 1],
            ..g(n, c_in, h, c_out, 3)
        };
        let up = |n, c, h: usize| ConvGeom {
            stride: [2, 2],
            pad: [1, 1],
            ..g(n, c, 2 * h, c, 4)
        };
        for g in [
            // The edge decoder's (16x16 reconstruction, 128 frames) 5x5 layers and, as the
            // convolution each transposed one inverts, its upsampling.
            g(128, 48, 4, 32, 5),
            g(128, 32, 4, 32, 5),
            g(128, 48, 8, 16, 5),
            g(128, 16, 8, 16, 5),
            g(128, 16, 16, 16, 5),
            up(128, 32, 4),
            up(128, 16, 8),
            g(128, 16, 32, 16, 5),
            g(128, 48, 16, 16, 5),
            g(128, 32, 8, 32, 5),
            g(128, 32, 21, 32, 3),
            s2(128, 3, 84, 16),
            s2(128, 16, 42, 32),
            s2(128, 32, 21, 64),
            seq(64, 32, 16, 32),
            seq(64, 64, 8, 64),
            seq(64, 128, 4, 128),
            seq(64, 256, 4, 128),
        ] {
            let x = vec![0.5f32; g.n * g.c_in * g.h * g.w];
            let w = vec![0.25f32; g.c_out * g.c_in * g.kh * g.kw];
            let macs = (g.n * g.out_h() * g.out_w() * g.c_out * g.c_in * g.kh * g.kw) as f64;
            let time = |f: &mut dyn FnMut()| {
                f();
                let t = std::time::Instant::now();
                for _ in 0..5 {
                    f();
                }
                t.elapsed().as_secs_f64() / 5.0
            };
            // The plane path only where its matrix stays small (it grows as the plane squared).
            let small = g.out_frame() * g.in_frame() <= 1 << 22;
            for path in Path::ALL {
                if !path.takes(&g) || (path == Path::Plane && !small) {
                    continue;
                }
                let mut y = Vec::new();
                let tf = time(&mut || y = forward_on(path, &g, &x, &w, None));
                let td = time(&mut || {
                    backward_data_on(path, &g, &y, &w);
                });
                let tw = time(&mut || {
                    backward_weight_on(path, &g, &x, &y);
                });
                println!(
                    "{:?}x{}x{} k{} s{} {:>8?}{}: fwd {:.2} ms ({:.1} GMAC/s), data {:.2} ms ({:.1}), weight {:.2} ms ({:.1})",
                    [g.c_in, g.c_out], g.h, g.w, g.kh, g.stride[0], path,
                    if path == Path::of(&g) { " (chosen)" } else { "" },
                    tf * 1e3, macs / tf / 1e9, td * 1e3, macs / td / 1e9, tw * 1e3, macs / tw / 1e9
                );
            }
        }
    }
}
