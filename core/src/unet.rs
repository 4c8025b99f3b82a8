//! The conditional 1-D U-Net of Diffusion Policy (docs/model.md §1), written once as a graph
//! over a kernel set ([`UnetKernels`]). The f32 kernel set is here; the int8 one
//! ([`crate::unet_int8`]) runs the same [`forward`].

use crate::config::{unet_steps, UnetConfig, UnetStep};
use crate::cursor::ParamStream;
use crate::error::{check_len, check_scratch, Error};
use crate::nn::{self, Conv1dSpec, F32Slice};

/// Most U-Net levels a graph tracks skip connections for.
pub const MAX_SKIPS: usize = crate::config::MAX_LEVELS;

/// An activation tensor as the graph hands it to a kernel set: `channels` rows of `len` values,
/// channel-major, in the set's representation, with their encoding (CMSIS-NN's data with its
/// dims and quantization).
#[derive(Debug)]
pub struct Activation<'a, A, Q> {
    /// At least `channels * len` values.
    pub data: &'a [A],
    /// The encoding of `data`.
    pub q: Q,
    /// Rows.
    pub channels: usize,
    /// Values a row.
    pub len: usize,
}

impl<A, Q: Copy> Clone for Activation<'_, A, Q> {
    fn clone(&self) -> Self {
        *self
    }
}

impl<A, Q: Copy> Copy for Activation<'_, A, Q> {}

impl<'a, A, Q> Activation<'a, A, Q> {
    /// `channels` rows of `len` values of `data`, encoded `q`.
    pub fn new(data: &'a [A], q: Q, channels: usize, len: usize) -> Self {
        Activation {
            data,
            q,
            channels,
            len,
        }
    }
}

/// An activation tensor an operation updates in place: as [`Activation`], mutable.
#[derive(Debug)]
pub struct ActivationMut<'a, A, Q> {
    /// At least `channels * len` values.
    pub data: &'a mut [A],
    /// The encoding of `data` before the operation.
    pub q: Q,
    /// Rows.
    pub channels: usize,
    /// Values a row.
    pub len: usize,
}

impl<'a, A, Q> ActivationMut<'a, A, Q> {
    /// `channels` rows of `len` values of `data`, encoded `q`.
    pub fn new(data: &'a mut [A], q: Q, channels: usize, len: usize) -> Self {
        ActivationMut {
            data,
            q,
            channels,
            len,
        }
    }
}

/// The operations the U-Net graph needs, one implementation per number format.
///
/// Each operation consumes its layer's parameters from the kernel set's own parameter stream,
/// in the order of [`crate::params::for_each_unet_layer`]; [`forward`] calls them in that order.
/// Activations are channel-major `(channels, len)`. `Q` describes how an activation tensor is
/// encoded (`()` for f32, scale and zero point for int8): every operation takes its inputs'
/// `Q` and returns its output's.
pub trait UnetKernels {
    /// Activation element type.
    type Act: Copy;
    /// Encoding of one activation tensor.
    type Q: Copy + Default;
    /// Rewinds the parameter stream to the first U-Net layer.
    fn rewind(&mut self);
    /// A Linear layer of the step encoder, in f32: `y = W x + b`.
    fn step_linear(&mut self, x: &[f32], y: &mut [f32]) -> Result<(), Error>;
    /// Writes the `(horizon, action_dim)` sample into channel-major activations.
    fn load_sample(&mut self, sample: &[f32], action_dim: usize, x: &mut [Self::Act]) -> Self::Q;
    /// `Conv1dBlock`: Conv1d(kernel, padding kernel/2) -> GroupNorm(groups) -> Mish, from `x`
    /// into `c_out` rows of `y`.
    fn conv_block(
        &mut self,
        x: Activation<'_, Self::Act, Self::Q>,
        y: &mut [Self::Act],
        c_out: usize,
        kernel: usize,
        groups: usize,
    ) -> Result<Self::Q, Error>;
    /// FiLM: `film = Linear(mish_cond)`, then `h = scale * h + bias` (or `h + bias`).
    fn film(
        &mut self,
        mish_cond: &[f32],
        film: &mut [f32],
        h: ActivationMut<'_, Self::Act, Self::Q>,
        with_scale: bool,
    ) -> Result<Self::Q, Error>;
    /// `y += Conv1d(c_in, c_out, 1)(x)` when the channel counts differ, else `y += x` (`y` has
    /// `x`'s length).
    fn residual(
        &mut self,
        x: Activation<'_, Self::Act, Self::Q>,
        y: ActivationMut<'_, Self::Act, Self::Q>,
    ) -> Result<Self::Q, Error>;
    /// `Downsample1d`: Conv1d(C, C, 3, stride 2, padding 1), `len -> len / 2`.
    fn downsample(
        &mut self,
        x: &[Self::Act],
        xq: Self::Q,
        channels: usize,
        len: usize,
        y: &mut [Self::Act],
    ) -> Result<Self::Q, Error>;
    /// `Upsample1d`: ConvTranspose1d(C, C, 4, stride 2, padding 1), `len -> 2 len`.
    fn upsample(
        &mut self,
        x: &[Self::Act],
        xq: Self::Q,
        channels: usize,
        len: usize,
        y: &mut [Self::Act],
    ) -> Result<Self::Q, Error>;
    /// The final Conv1d(c_in, action_dim, 1), written to `eps` as `(len, action_dim)` f32.
    fn output(
        &mut self,
        x: &[Self::Act],
        xq: Self::Q,
        c_in: usize,
        len: usize,
        action_dim: usize,
        eps: &mut [f32],
    ) -> Result<(), Error>;
    /// Concatenates `skip` after the first `n` values of `x` on the channel axis: `x[..n]`
    /// (encoded `xq`) and `skip` (`skipq`) become `x[..2 n]`.
    fn concat(
        &mut self,
        x: &mut [Self::Act],
        n: usize,
        xq: Self::Q,
        skip: &[Self::Act],
        skipq: Self::Q,
    ) -> Result<Self::Q, Error>;
}

/// Writes the sinusoidal embedding of diffusion step `t` (sin half first) into `out`.
pub fn step_embedding(t: f32, out: &mut [f32]) {
    let half = out.len() / 2;
    let scale = core::f32::consts::LN_10 * 4.0 / (half as f32 - 1.0);
    for i in 0..half {
        let arg = t * libm::expf(-(i as f32) * scale);
        out[i] = libm::sinf(arg);
        out[half + i] = libm::cosf(arg);
    }
}

fn split<T>(buf: &mut [T], n: usize) -> (&mut [T], &mut [T]) {
    buf.split_at_mut(n)
}

/// The working memory of one U-Net evaluation: activations in the kernel set's representation
/// ([`UnetConfig::activation_scratch_len`] elements: three working buffers and the skips) and
/// the f32 condition path ([`UnetConfig::cond_scratch_len`]).
#[derive(Debug)]
pub struct UnetScratch<'s, A> {
    /// Activation elements.
    pub act: &'s mut [A],
    /// f32 elements of the condition, its Mish, the step MLP's hidden layer and FiLM.
    pub cond: &'s mut [f32],
}

/// One U-Net evaluation: predicts the noise `eps` (`(horizon, action_dim)`) in `sample` at
/// diffusion step `timestep`, conditioned on the observation features `global_cond`, by running
/// the kernel set over the steps of [`unet_steps`]. The config must be valid.
pub fn forward<K: UnetKernels>(
    cfg: &UnetConfig,
    k: &mut K,
    sample: &[f32],
    timestep: f32,
    global_cond: &[f32],
    eps: &mut [f32],
    scratch: UnetScratch<'_, K::Act>,
) -> Result<(), Error> {
    let UnetScratch { act, cond } = scratch;
    check_len("sample", sample.len(), cfg.action_len())?;
    check_len("eps", eps.len(), cfg.action_len())?;
    check_len(
        "global_cond",
        global_cond.len(),
        cfg.global_cond_dim as usize,
    )?;
    check_scratch(act.len(), cfg.activation_scratch_len())?;
    check_scratch(cond.len(), cfg.cond_scratch_len())?;
    k.rewind();
    let a = cfg.action_dim as usize;
    let d = cfg.step_embed_dim as usize;
    let kernel = cfg.kernel_size as usize;
    let groups = cfg.n_groups as usize;
    let cd = cfg.cond_dim();

    // Condition: [step MLP(emb(t)), global_cond], then Mish once for every FiLM layer.
    let (c, rest) = split(cond, cd);
    let (mc, rest) = split(rest, cd);
    let (hidden, film) = split(rest, 4 * d);
    step_embedding(timestep, &mut mc[..d]);
    k.step_linear(&mc[..d], hidden)?;
    nn::mish_in_place(hidden);
    k.step_linear(hidden, &mut c[..d])?;
    c[d..].copy_from_slice(global_cond);
    for (m, &v) in mc.iter_mut().zip(c.iter()) {
        *m = nn::mish(v);
    }
    let mc: &[f32] = mc;

    let m = cfg.max_activation_len();
    let (mut x, rest) = split(act, m);
    let (mut y, rest) = split(rest, m);
    let (h, skips) = split(rest, m);
    let film_scale = cfg.film_scale;

    // ConditionalResidualBlock1D: x (c_in) -> y (c_out), through h.
    let mut res_block = |k: &mut K,
                         x: Activation<'_, K::Act, K::Q>,
                         y: &mut [K::Act],
                         h: &mut [K::Act],
                         c_out: usize|
     -> Result<K::Q, Error> {
        let len = x.len;
        let hq = k.conv_block(x, h, c_out, kernel, groups)?;
        let hm = ActivationMut::new(&mut h[..c_out * len], hq, c_out, len);
        let hq = k.film(mc, film, hm, film_scale)?;
        let yq = k.conv_block(Activation::new(h, hq, c_out, len), y, c_out, kernel, groups)?;
        k.residual(x, ActivationMut::new(y, yq, c_out, len))
    };

    let mut xq = k.load_sample(sample, a, &mut x[..a * cfg.horizon as usize]);
    let mut skip_q = [K::Q::default(); MAX_SKIPS];
    let mut skip_off = 0;
    for step in unet_steps(cfg) {
        match step {
            UnetStep::ResBlock {
                c_in, c_out, len, ..
            } => {
                xq = res_block(k, Activation::new(x, xq, c_in, len), y, h, c_out)?;
                core::mem::swap(&mut x, &mut y);
            }
            UnetStep::PushSkip {
                level,
                channels,
                len,
            } => {
                let n = channels * len;
                skips[skip_off..skip_off + n].copy_from_slice(&x[..n]);
                skip_q[level] = xq;
                skip_off += n;
            }
            UnetStep::Downsample { channels, len, .. } => {
                xq = k.downsample(x, xq, channels, len, y)?;
                core::mem::swap(&mut x, &mut y);
            }
            UnetStep::Intersection { .. } => {}
            UnetStep::PopSkip {
                level,
                channels,
                len,
            } => {
                let n = channels * len;
                skip_off -= n;
                let skip = &skips[skip_off..skip_off + n];
                xq = k.concat(&mut x[..2 * n], n, xq, skip, skip_q[level])?;
            }
            UnetStep::Upsample { channels, len, .. } => {
                xq = k.upsample(x, xq, channels, len, y)?;
                core::mem::swap(&mut x, &mut y);
            }
            UnetStep::FinalBlock { channels, len } => {
                let input = Activation::new(x, xq, channels, len);
                xq = k.conv_block(input, y, channels, kernel, groups)?;
                core::mem::swap(&mut x, &mut y);
            }
            UnetStep::Output {
                channels,
                action_dim,
                len,
            } => k.output(x, xq, channels, len, action_dim, eps)?,
        }
    }
    Ok(())
}

/// What the f32 kernel set computed at one quantization site, with the layer's parameters and
/// its inputs' ids (`Q`, assigned by the observer): the host calibrates int8 ranges and
/// quantizes weights from these, in forward order.
#[derive(Clone, Copy, Debug)]
pub enum Site<'e, Q> {
    /// A Linear layer of the step MLP (kept in f32).
    StepLinear {
        /// Its weight `(out, in)`, row-major, as a little-endian view.
        w: F32Slice<'e>,
        /// Its bias, `out` values.
        b: F32Slice<'e>,
    },
    /// The sample, channel-major.
    Sample {
        /// The noisy sample as activations `(action_dim, horizon)`.
        out: &'e [f32],
    },
    /// A `Conv1dBlock`'s GroupNorm output, before Mish (reported just before its block).
    ConvPre {
        /// The GroupNorm output (with its affine) `(c_out, len)`, before Mish.
        out: &'e [f32],
    },
    /// A `Conv1dBlock` and its output.
    ConvBlock {
        /// Id of the block's input activations.
        input: Q,
        /// The conv's geometry (stride 1, padding `kernel / 2`).
        spec: Conv1dSpec,
        /// The conv weight `(c_out, c_in, kernel)`, as a little-endian view.
        w: F32Slice<'e>,
        /// The conv bias, `c_out` values.
        b: F32Slice<'e>,
        /// The GroupNorm scale, `c_out` values.
        gamma: F32Slice<'e>,
        /// The GroupNorm shift, `c_out` values.
        beta: F32Slice<'e>,
        /// The block's output after Mish, `(c_out, len)`.
        out: &'e [f32],
    },
    /// A FiLM layer: its input `h`, the Mish of the condition, and the modulated activations.
    Film {
        /// Id of `h`, the first `Conv1dBlock`'s output that FiLM modulates.
        input: Q,
        /// The projection's weight `(n, cond_dim)`, row-major: `n = 2 C` (the `C` scales,
        /// then the `C` biases) with FiLM scale, else `n = C` (biases only).
        w: F32Slice<'e>,
        /// The projection's bias, `n` values.
        b: F32Slice<'e>,
        /// `Mish(cond)`, the `cond_dim` values every FiLM layer reads.
        cond: &'e [f32],
        /// The modulated activations `(C, len)`.
        out: &'e [f32],
    },
    /// A residual sum `y + x` (or `y + conv(x)`; `conv` holds its weight and bias).
    Residual {
        /// Id of `x`, the residual block's input.
        x: Q,
        /// Id of `y`, the block's second `Conv1dBlock` output.
        y: Q,
        /// When the channel count changes, the 1x1 conv's weight `(c_out, c_in, 1)` and bias
        /// (`c_out` values); `None` for the identity shortcut.
        conv: Option<(F32Slice<'e>, F32Slice<'e>)>,
        /// The sum `(c_out, len)`.
        out: &'e [f32],
    },
    /// Downsample (`transposed = false`) or Upsample.
    Resample {
        /// Id of the input activations.
        input: Q,
        /// The geometry from [`resample_spec`].
        spec: Conv1dSpec,
        /// `true` for the Upsample's ConvTranspose1d, `false` for the Downsample's Conv1d.
        transposed: bool,
        /// The weight as a little-endian view: `(out, in, 3)` for the Downsample, PyTorch's
        /// transposed `(in, out, 4)` for the Upsample.
        w: F32Slice<'e>,
        /// The bias, one value per channel.
        b: F32Slice<'e>,
        /// The output `(C, len / 2)` or `(C, 2 len)`.
        out: &'e [f32],
    },
    /// A skip concatenation's output.
    Concat {
        /// Id of the running activations (the first half of the channels).
        x: Q,
        /// Id of the skip (the second half).
        skip: Q,
        /// The concatenation `(2 C, len)`.
        out: &'e [f32],
    },
    /// The final 1x1 conv.
    Output {
        /// Id of its input activations (the final `Conv1dBlock`'s output).
        input: Q,
        /// The weight `(action_dim, c_in)`, row-major, as a little-endian view.
        w: F32Slice<'e>,
        /// The bias, `action_dim` values.
        b: F32Slice<'e>,
    },
}

/// Receives every [`Site`] of an f32 forward pass, in order, and names each output with a `Q`
/// that later sites quote as their inputs.
pub trait SiteObserver {
    /// Whether sites are wanted at all (`false` lets the f32 path skip the extra work).
    const ACTIVE: bool = true;
    /// Id of one activation tensor, as the observer assigns them.
    type Q: Copy + Default;
    /// Records `site` and returns the id of its output tensor. The f32 kernels ignore the id
    /// returned for `StepLinear`, `ConvPre` and `Output` (no later site quotes them).
    fn site(&mut self, site: Site<'_, Self::Q>) -> Self::Q;
}

/// No observation (the normal f32 path).
impl SiteObserver for () {
    const ACTIVE: bool = false;
    type Q = ();
    #[inline(always)]
    fn site(&mut self, _: Site<'_, ()>) {}
}

/// The f32 kernel set over weights read in place, optionally reporting its quantization sites.
#[derive(Debug)]
pub struct F32Kernels<'a, O: SiteObserver = ()> {
    params: ParamStream<'a>,
    start: ParamStream<'a>,
    observer: O,
}

impl<'a> F32Kernels<'a> {
    /// A kernel set over `params` (the U-Net's, in forward order) that reports nothing.
    pub fn new(params: F32Slice<'a>) -> Self {
        F32Kernels::with_observer(params, ())
    }
}

impl<'a, O: SiteObserver> F32Kernels<'a, O> {
    /// A kernel set that reports each site to `observer`.
    pub fn with_observer(params: F32Slice<'a>, observer: O) -> Self {
        let s = ParamStream::new(params);
        F32Kernels {
            params: s,
            start: s,
            observer,
        }
    }
    /// Parameters the last forward pass left unread (0 after a complete pass).
    pub fn remaining(&self) -> usize {
        self.params.remaining()
    }
    /// The observer, for use between passes.
    pub fn observer_mut(&mut self) -> &mut O {
        &mut self.observer
    }
    /// Gives back the observer, with what it recorded.
    pub fn into_observer(self) -> O {
        self.observer
    }
    fn conv(&mut self, spec: Conv1dSpec) -> Result<(F32Slice<'a>, F32Slice<'a>), Error> {
        let w = self.params.take(spec.c_out * spec.c_in * spec.kernel)?;
        let b = self.params.take(spec.c_out)?;
        Ok((w, b))
    }
}

impl<O: SiteObserver> UnetKernels for F32Kernels<'_, O> {
    type Act = f32;
    type Q = O::Q;

    fn rewind(&mut self) {
        self.params = self.start;
    }

    fn step_linear(&mut self, x: &[f32], y: &mut [f32]) -> Result<(), Error> {
        let w = self.params.take(y.len() * x.len())?;
        let b = self.params.take(y.len())?;
        nn::linear(x, w, b, y);
        self.observer.site(Site::StepLinear { w, b });
        Ok(())
    }

    fn load_sample(&mut self, sample: &[f32], action_dim: usize, x: &mut [f32]) -> O::Q {
        let len = sample.len() / action_dim;
        for (ti, row) in sample.chunks_exact(action_dim).enumerate() {
            for (ci, &v) in row.iter().enumerate() {
                x[ci * len + ti] = v;
            }
        }
        self.observer.site(Site::Sample { out: x })
    }

    fn conv_block(
        &mut self,
        x: Activation<'_, f32, O::Q>,
        y: &mut [f32],
        c_out: usize,
        kernel: usize,
        groups: usize,
    ) -> Result<O::Q, Error> {
        let Activation {
            data: x,
            q: xq,
            channels: c_in,
            len,
        } = x;
        let spec = Conv1dSpec {
            c_in,
            c_out,
            kernel,
            stride: 1,
            padding: kernel / 2,
        };
        let (w, b) = self.conv(spec)?;
        let gamma = self.params.take(c_out)?;
        let beta = self.params.take(c_out)?;
        let y = &mut y[..c_out * len];
        nn::conv1d(spec, &x[..c_in * len], len, w, b, y, false);
        if O::ACTIVE {
            // The same values as the fused path: GroupNorm, then Mish element by element.
            nn::group_norm_act(y, c_out, len, groups, gamma, beta, |v| v);
            self.observer.site(Site::ConvPre { out: y });
            nn::mish_in_place(y);
        } else {
            nn::group_norm_mish(y, c_out, len, groups, gamma, beta);
        }
        Ok(self.observer.site(Site::ConvBlock {
            input: xq,
            spec,
            w,
            b,
            gamma,
            beta,
            out: y,
        }))
    }

    fn film(
        &mut self,
        mish_cond: &[f32],
        film: &mut [f32],
        h: ActivationMut<'_, f32, O::Q>,
        with_scale: bool,
    ) -> Result<O::Q, Error> {
        let ActivationMut {
            data: h,
            q: hq,
            channels,
            len,
        } = h;
        let n = if with_scale { 2 * channels } else { channels };
        let w = self.params.take(n * mish_cond.len())?;
        let b = self.params.take(n)?;
        let film = &mut film[..n];
        nn::linear(mish_cond, w, b, film);
        for (c, row) in h.chunks_exact_mut(len).enumerate() {
            let (scale, bias) = if with_scale {
                (film[c], film[channels + c])
            } else {
                (1.0, film[c])
            };
            for v in row {
                *v = scale * *v + bias;
            }
        }
        Ok(self.observer.site(Site::Film {
            input: hq,
            w,
            b,
            cond: mish_cond,
            out: h,
        }))
    }

    fn residual(
        &mut self,
        x: Activation<'_, f32, O::Q>,
        y: ActivationMut<'_, f32, O::Q>,
    ) -> Result<O::Q, Error> {
        let Activation {
            data: x,
            q: xq,
            channels: c_in,
            len,
        } = x;
        let ActivationMut {
            data: y,
            q: yq,
            channels: c_out,
            ..
        } = y;
        let y = &mut y[..c_out * len];
        let conv = if c_in == c_out {
            for (yv, &xv) in y.iter_mut().zip(&x[..c_in * len]) {
                *yv += xv;
            }
            None
        } else {
            let spec = Conv1dSpec {
                c_in,
                c_out,
                kernel: 1,
                stride: 1,
                padding: 0,
            };
            let (w, b) = self.conv(spec)?;
            nn::conv1d(spec, &x[..c_in * len], len, w, b, y, true);
            Some((w, b))
        };
        Ok(self.observer.site(Site::Residual {
            x: xq,
            y: yq,
            conv,
            out: y,
        }))
    }

    fn downsample(
        &mut self,
        x: &[f32],
        xq: O::Q,
        channels: usize,
        len: usize,
        y: &mut [f32],
    ) -> Result<O::Q, Error> {
        let spec = resample_spec(channels, false);
        let (w, b) = self.conv(spec)?;
        let y = &mut y[..channels * spec.out_len(len)];
        nn::conv1d(spec, &x[..channels * len], len, w, b, y, false);
        Ok(self.observer.site(Site::Resample {
            input: xq,
            spec,
            transposed: false,
            w,
            b,
            out: y,
        }))
    }

    fn upsample(
        &mut self,
        x: &[f32],
        xq: O::Q,
        channels: usize,
        len: usize,
        y: &mut [f32],
    ) -> Result<O::Q, Error> {
        let spec = resample_spec(channels, true);
        let (w, b) = self.conv(spec)?;
        let y = &mut y[..channels * spec.transposed_out_len(len)];
        nn::conv_transpose1d(spec, &x[..channels * len], len, w, b, y);
        Ok(self.observer.site(Site::Resample {
            input: xq,
            spec,
            transposed: true,
            w,
            b,
            out: y,
        }))
    }

    fn output(
        &mut self,
        x: &[f32],
        xq: O::Q,
        c_in: usize,
        len: usize,
        action_dim: usize,
        eps: &mut [f32],
    ) -> Result<(), Error> {
        let w = self.params.take(action_dim * c_in)?;
        let b = self.params.take(action_dim)?;
        // Written straight into (len, action_dim) layout: eps[t, a] = b[a] + sum_c w[a, c] x[c, t].
        for (ti, row) in eps.chunks_exact_mut(action_dim).enumerate() {
            for (ai, e) in row.iter_mut().enumerate() {
                let mut acc = b.get(ai);
                for ci in 0..c_in {
                    acc += w.get(ai * c_in + ci) * x[ci * len + ti];
                }
                *e = acc;
            }
        }
        self.observer.site(Site::Output { input: xq, w, b });
        Ok(())
    }

    fn concat(
        &mut self,
        x: &mut [f32],
        n: usize,
        xq: O::Q,
        skip: &[f32],
        skipq: O::Q,
    ) -> Result<O::Q, Error> {
        x[n..2 * n].copy_from_slice(skip);
        Ok(self.observer.site(Site::Concat {
            x: xq,
            skip: skipq,
            out: &x[..2 * n],
        }))
    }
}

/// `Downsample1d` (Conv1d k 3, stride 2, padding 1) or `Upsample1d` (ConvTranspose1d k 4,
/// stride 2, padding 1) on `channels` channels.
pub fn resample_spec(channels: usize, up: bool) -> Conv1dSpec {
    Conv1dSpec {
        c_in: channels,
        c_out: channels,
        kernel: if up { 4 } else { 3 },
        stride: 2,
        padding: 1,
    }
}

/// The f32 U-Net: a validated configuration and its parameters, read in place.
#[derive(Clone, Debug)]
pub struct Unet<'a> {
    cfg: UnetConfig,
    params: F32Slice<'a>,
}

impl<'a> Unet<'a> {
    /// Checks the configuration and that `params` holds exactly its U-Net parameters in
    /// forward order (the layout of [`crate::params::for_each_unet_layer`]).
    pub fn new(cfg: UnetConfig, params: F32Slice<'a>) -> Result<Self, Error> {
        cfg.validate()?;
        let expected = crate::params::unet_param_count(&cfg) as usize;
        check_len("U-Net parameters", params.len(), expected)?;
        Ok(Unet { cfg, params })
    }

    /// The validated configuration.
    pub fn config(&self) -> &UnetConfig {
        &self.cfg
    }

    /// The parameters in forward order, as stored in the model file.
    pub fn params(&self) -> F32Slice<'a> {
        self.params
    }

    /// f32 elements of scratch one [`Unet::forward`] needs.
    pub fn scratch_len(&self) -> usize {
        self.cfg.scratch_len()
    }

    /// Predicts the noise in `sample` (`(horizon, action_dim)`, row-major) at step `timestep`.
    pub fn forward(
        &self,
        sample: &[f32],
        timestep: u32,
        global_cond: &[f32],
        eps: &mut [f32],
        scratch: &mut [f32],
    ) -> Result<(), Error> {
        check_scratch(scratch.len(), self.scratch_len())?;
        let (act, cond) = scratch.split_at_mut(self.cfg.activation_scratch_len());
        let mut k = F32Kernels::new(self.params);
        let scratch = UnetScratch { act, cond };
        forward(
            &self.cfg,
            &mut k,
            sample,
            timestep as f32,
            global_cond,
            eps,
            scratch,
        )?;
        crate::error::check_consumed(k.remaining())
    }
}
