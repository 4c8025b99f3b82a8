//! The conditional 1-D U-Net of Diffusion Policy (model.md §1), written once as a graph over a
//! kernel set ([`UnetKernels`]). The f32 kernel set is here; the int8 one reuses [`forward`].

use crate::config::UnetConfig;
use crate::error::{check_len, check_scratch, Error};
use crate::nn::{self, Conv1dSpec, F32Slice};

/// The operations the U-Net graph needs, one implementation per number format.
///
/// Each operation consumes its layer's parameters from the kernel set's own parameter stream,
/// in the order of [`crate::params::for_each_unet_layer`]; [`forward`] calls them in that order.
/// Activations are channel-major `(channels, len)`.
pub trait UnetKernels {
    /// Activation element type.
    type Act: Copy;
    /// Rewinds the parameter stream to the first U-Net layer.
    fn rewind(&mut self);
    /// A Linear layer of the step encoder, in f32: `y = W x + b`.
    fn step_linear(&mut self, x: &[f32], y: &mut [f32]) -> Result<(), Error>;
    /// Writes the `(horizon, action_dim)` sample into channel-major activations.
    fn load_sample(&mut self, sample: &[f32], action_dim: usize, x: &mut [Self::Act]);
    /// `Conv1dBlock`: Conv1d(kernel, padding kernel/2) -> GroupNorm(groups) -> Mish.
    #[allow(clippy::too_many_arguments)]
    fn conv_block(
        &mut self,
        x: &[Self::Act],
        c_in: usize,
        len: usize,
        y: &mut [Self::Act],
        c_out: usize,
        kernel: usize,
        groups: usize,
    ) -> Result<(), Error>;
    /// FiLM: `film = Linear(mish_cond)`, then `h = scale * h + bias` (or `h + bias`).
    fn film(
        &mut self,
        mish_cond: &[f32],
        film: &mut [f32],
        h: &mut [Self::Act],
        channels: usize,
        len: usize,
        with_scale: bool,
    ) -> Result<(), Error>;
    /// `y += Conv1d(c_in, c_out, 1)(x)` when the channel counts differ, else `y += x`.
    fn residual(
        &mut self,
        x: &[Self::Act],
        c_in: usize,
        y: &mut [Self::Act],
        c_out: usize,
        len: usize,
    ) -> Result<(), Error>;
    /// `Downsample1d`: Conv1d(C, C, 3, stride 2, padding 1), `len -> len / 2`.
    fn downsample(
        &mut self,
        x: &[Self::Act],
        channels: usize,
        len: usize,
        y: &mut [Self::Act],
    ) -> Result<(), Error>;
    /// `Upsample1d`: ConvTranspose1d(C, C, 4, stride 2, padding 1), `len -> 2 len`.
    fn upsample(
        &mut self,
        x: &[Self::Act],
        channels: usize,
        len: usize,
        y: &mut [Self::Act],
    ) -> Result<(), Error>;
    /// The final Conv1d(c_in, action_dim, 1), written to `eps` as `(len, action_dim)` f32.
    fn output(
        &mut self,
        x: &[Self::Act],
        c_in: usize,
        len: usize,
        action_dim: usize,
        eps: &mut [f32],
    ) -> Result<(), Error>;
    /// Appends `skip` after `x` on the channel axis (a plain copy in f32).
    fn concat(&mut self, x_tail: &mut [Self::Act], skip: &[Self::Act]) {
        x_tail.copy_from_slice(skip);
    }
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

/// One U-Net evaluation: predicts the noise `eps` (`(horizon, action_dim)`) in `sample` at
/// diffusion step `timestep`, conditioned on the observation features `global_cond`.
///
/// `act` needs [`UnetConfig::activation_scratch_len`] elements, `cond` needs
/// [`UnetConfig::cond_scratch_len`]. The config must be valid.
#[allow(clippy::too_many_arguments)]
pub fn forward<K: UnetKernels>(
    cfg: &UnetConfig,
    k: &mut K,
    sample: &[f32],
    timestep: f32,
    global_cond: &[f32],
    eps: &mut [f32],
    act: &mut [K::Act],
    cond: &mut [f32],
) -> Result<(), Error> {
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
    let levels = cfg.levels();
    let t = cfg.horizon as usize;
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

    // ConditionalResidualBlock1D: x (c_in) -> y (c_out).
    let mut res_block = |k: &mut K,
                         x: &[K::Act],
                         y: &mut [K::Act],
                         h: &mut [K::Act],
                         c_in: usize,
                         c_out: usize,
                         len: usize|
     -> Result<(), Error> {
        k.conv_block(x, c_in, len, h, c_out, kernel, groups)?;
        k.film(mc, film, &mut h[..c_out * len], c_out, len, film_scale)?;
        k.conv_block(h, c_out, len, y, c_out, kernel, groups)?;
        k.residual(x, c_in, y, c_out, len)
    };

    k.load_sample(sample, a, &mut x[..a * t]);
    let mut ch = a;
    let mut len = t;
    let mut skip_off = 0;
    for i in 0..levels {
        let di = cfg.dim(i);
        res_block(k, x, y, h, ch, di, len)?;
        core::mem::swap(&mut x, &mut y);
        res_block(k, x, y, h, di, di, len)?;
        core::mem::swap(&mut x, &mut y);
        ch = di;
        // The reference keeps s0 too but never reads it.
        if i > 0 {
            skips[skip_off..skip_off + ch * len].copy_from_slice(&x[..ch * len]);
            skip_off += ch * len;
        }
        if i + 1 < levels {
            k.downsample(x, ch, len, y)?;
            core::mem::swap(&mut x, &mut y);
            len /= 2;
        }
    }
    for _ in 0..2 {
        res_block(k, x, y, h, ch, ch, len)?;
        core::mem::swap(&mut x, &mut y);
    }
    for i in (0..levels - 1).rev() {
        // Pop the skip of level i + 1 and concatenate it after x.
        let n = ch * len;
        skip_off -= n;
        k.concat(&mut x[n..2 * n], &skips[skip_off..skip_off + n]);
        let di = cfg.dim(i);
        res_block(k, x, y, h, 2 * ch, di, len)?;
        core::mem::swap(&mut x, &mut y);
        res_block(k, x, y, h, di, di, len)?;
        core::mem::swap(&mut x, &mut y);
        ch = di;
        // Both up levels upsample (a reference quirk kept for checkpoint compatibility).
        k.upsample(x, ch, len, y)?;
        core::mem::swap(&mut x, &mut y);
        len *= 2;
    }
    k.conv_block(x, ch, len, y, ch, kernel, groups)?;
    core::mem::swap(&mut x, &mut y);
    k.output(x, ch, len, a, eps)
}

/// A cursor over f32 parameters stored in forward order.
#[derive(Clone, Copy, Debug)]
pub struct ParamStream<'a> {
    data: F32Slice<'a>,
    pos: usize,
}

impl<'a> ParamStream<'a> {
    pub fn new(data: F32Slice<'a>) -> Self {
        ParamStream { data, pos: 0 }
    }
    /// The next `n` values.
    pub fn take(&mut self, n: usize) -> Result<F32Slice<'a>, Error> {
        let left = self.data.len() - self.pos;
        if n > left {
            return Err(Error::Params {
                expected: n,
                got: left,
            });
        }
        let s = self.data.slice(self.pos, n);
        self.pos += n;
        Ok(s)
    }
    /// Values not yet consumed.
    pub fn remaining(&self) -> usize {
        self.data.len() - self.pos
    }
}

/// The f32 kernel set over weights read in place.
#[derive(Clone, Copy, Debug)]
pub struct F32Kernels<'a> {
    params: ParamStream<'a>,
    start: ParamStream<'a>,
}

impl<'a> F32Kernels<'a> {
    pub fn new(params: F32Slice<'a>) -> Self {
        let s = ParamStream::new(params);
        F32Kernels {
            params: s,
            start: s,
        }
    }
    /// Parameters the last forward pass left unread (0 after a complete pass).
    pub fn remaining(&self) -> usize {
        self.params.remaining()
    }
    fn conv(&mut self, spec: Conv1dSpec) -> Result<(F32Slice<'a>, F32Slice<'a>), Error> {
        let w = self.params.take(spec.c_out * spec.c_in * spec.kernel)?;
        let b = self.params.take(spec.c_out)?;
        Ok((w, b))
    }
}

impl UnetKernels for F32Kernels<'_> {
    type Act = f32;

    fn rewind(&mut self) {
        self.params = self.start;
    }

    fn step_linear(&mut self, x: &[f32], y: &mut [f32]) -> Result<(), Error> {
        let w = self.params.take(y.len() * x.len())?;
        let b = self.params.take(y.len())?;
        nn::linear(x, w, b, y);
        Ok(())
    }

    fn load_sample(&mut self, sample: &[f32], action_dim: usize, x: &mut [f32]) {
        let len = sample.len() / action_dim;
        for (ti, row) in sample.chunks_exact(action_dim).enumerate() {
            for (ci, &v) in row.iter().enumerate() {
                x[ci * len + ti] = v;
            }
        }
    }

    fn conv_block(
        &mut self,
        x: &[f32],
        c_in: usize,
        len: usize,
        y: &mut [f32],
        c_out: usize,
        kernel: usize,
        groups: usize,
    ) -> Result<(), Error> {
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
        nn::group_norm_mish(y, c_out, len, groups, gamma, beta);
        Ok(())
    }

    fn film(
        &mut self,
        mish_cond: &[f32],
        film: &mut [f32],
        h: &mut [f32],
        channels: usize,
        len: usize,
        with_scale: bool,
    ) -> Result<(), Error> {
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
        Ok(())
    }

    fn residual(
        &mut self,
        x: &[f32],
        c_in: usize,
        y: &mut [f32],
        c_out: usize,
        len: usize,
    ) -> Result<(), Error> {
        let y = &mut y[..c_out * len];
        if c_in == c_out {
            for (yv, &xv) in y.iter_mut().zip(&x[..c_in * len]) {
                *yv += xv;
            }
            return Ok(());
        }
        let spec = Conv1dSpec {
            c_in,
            c_out,
            kernel: 1,
            stride: 1,
            padding: 0,
        };
        let (w, b) = self.conv(spec)?;
        nn::conv1d(spec, &x[..c_in * len], len, w, b, y, true);
        Ok(())
    }

    fn downsample(
        &mut self,
        x: &[f32],
        channels: usize,
        len: usize,
        y: &mut [f32],
    ) -> Result<(), Error> {
        let spec = Conv1dSpec {
            c_in: channels,
            c_out: channels,
            kernel: 3,
            stride: 2,
            padding: 1,
        };
        let (w, b) = self.conv(spec)?;
        let out = spec.out_len(len);
        nn::conv1d(
            spec,
            &x[..channels * len],
            len,
            w,
            b,
            &mut y[..channels * out],
            false,
        );
        Ok(())
    }

    fn upsample(
        &mut self,
        x: &[f32],
        channels: usize,
        len: usize,
        y: &mut [f32],
    ) -> Result<(), Error> {
        let spec = Conv1dSpec {
            c_in: channels,
            c_out: channels,
            kernel: 4,
            stride: 2,
            padding: 1,
        };
        let (w, b) = self.conv(spec)?;
        let out = spec.transposed_out_len(len);
        nn::conv_transpose1d(
            spec,
            &x[..channels * len],
            len,
            w,
            b,
            &mut y[..channels * out],
        );
        Ok(())
    }

    fn output(
        &mut self,
        x: &[f32],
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
        Ok(())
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

    pub fn config(&self) -> &UnetConfig {
        &self.cfg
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
        forward(
            &self.cfg,
            &mut k,
            sample,
            timestep as f32,
            global_cond,
            eps,
            act,
            cond,
        )?;
        // The graph and the tensor list come from one definition; a leftover means they diverged.
        match k.remaining() {
            0 => Ok(()),
            left => Err(Error::Params {
                expected: 0,
                got: left,
            }),
        }
    }
}
