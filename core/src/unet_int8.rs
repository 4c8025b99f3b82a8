//! The int8 U-Net: the graph of [`crate::unet::forward`] over an int8 kernel set.
//!
//! What is integer and what is not (the Cortex-M4F/M7 targets have a single-precision FPU):
//! - every convolution, transposed convolution and Linear of the blocks (conv, FiLM
//!   projection, 1x1 residual, resampling, output): int8 weights (symmetric, per output channel)
//!   times int8 activations (per tensor, with a zero point), accumulated in int32 from an
//!   int32 bias;
//! - resampling convolutions requantize to int8 in pure integer arithmetic (Q31 multiplier and
//!   shift per channel, TFLite's double rounding);
//! - Mish is a 256-entry int8 table per block;
//! - GroupNorm, the FiLM modulation, residual sums and skip concatenation read the int32
//!   accumulators or int8 tensors as f32 (one multiply each, no f32 copy of the tensor),
//!   compute in f32 and quantize: they
//!   need per-group statistics or sums of tensors on different scales, cost O(C L) against the
//!   convolutions' O(C² k L), and stay exact enough in f32 where a fixed-point version would
//!   need extra rescaling passes;
//! - the step embedding and its MLP stay f32 (two small Linears per denoising step).
//!
//! The parameters are one byte blob, read in place, records in forward order (all
//! little-endian; `q` = an activation's [`QParams`], [`QParams::to_le_bytes`]), each record's
//! fields defined once by its type below (size, reader, writer):
//! - the step MLP: [`StepLinear`] x2;
//! - the sample: `q`;
//! - per residual block: [`ConvBlock`], [`Film`], [`ConvBlock`], then `q` of the residual sum
//!   and, only when channels change, the 1x1 projection as [`Dequantized`];
//! - per level change: [`Resample`] (a downsampling conv or an upsampling transposed conv);
//! - per up level: `q` of the skip concatenation;
//! - the final block's [`ConvBlock`], then the output conv as [`Dequantized`].
//!
//! [`int8_blob_len`] walks the same layers and adds the records' sizes.

use crate::config::{unet_steps, Stage, UnetConfig, UnetStep};
use crate::cursor::{record, Blob, Q_LEN, TABLE_LEN};
use crate::error::Error;
use crate::nn::{
    self, apply_table, conv1d_s8, conv1d_s8_scratch_len, conv_transpose1d_s8,
    conv_transpose1d_s8_scratch_len, dequantize_channels, group_norm_acc, linear_s8,
    linear_s8_scratch_len, requantize_channels, Conv1dSpec, GroupNormParams, NormAct, QFilter,
    QTensor,
};
use crate::params::{for_each_unet_layer, Layer};
use crate::profile::{Op, Profiler};
use crate::quant::{CodeMap, QParams};
use crate::scratch::{Scratch, ScratchLen};
use crate::unet::{forward, resample_spec, Activation, ActivationMut, UnetKernels, UnetScratch};

record! {
    /// A step-embedding Linear, kept f32.
    StepLinear, StepLinearOut (out_dim, in_dim) {
        /// `(out, in)`.
        w: f32 [out_dim * in_dim],
        /// `out` values.
        b: f32 [out_dim],
    }
}

record! {
    /// A block's convolution with its GroupNorm and Mish.
    ConvBlock, ConvBlockOut (c_out, c_in, kernel) {
        /// The GroupNorm output's quantization (the Mish table's input codes).
        pre: q,
        /// The block output's quantization (the Mish table's output codes).
        out: q,
        /// `(o, k, i)`, tap-major ([`crate::nn::conv1d_weights_tap_major`]).
        w: i8 [c_out * c_in * kernel],
        /// Per output channel, on the accumulator's scale.
        bias: i32 [c_out],
        /// Dequantization scale `s_x s_w` per output channel.
        scale: f32 [c_out],
        /// GroupNorm weight.
        gamma: f32 [c_out],
        /// GroupNorm bias.
        beta: f32 [c_out],
        /// Mish from `pre` codes to `out` codes.
        table: i8 [TABLE_LEN],
    }
}

record! {
    /// A block's FiLM projection of the condition.
    Film, FilmOut (rows, cond_dim) {
        /// The (Mish of the) condition's quantization.
        cond: q,
        /// The modulated block output's quantization.
        out: q,
        /// `(rows, cond_dim)`.
        w: i8 [rows * cond_dim],
        /// Per row, on the accumulator's scale.
        bias: i32 [rows],
        /// Dequantization scale per row.
        scale: f32 [rows],
    }
}

record! {
    /// A 1x1 convolution whose accumulators are dequantized: a residual projection (after its
    /// block's `q`) and the output conv.
    Dequantized, DequantizedOut (rows, cols) {
        /// `(rows, cols)`.
        w: i8 [rows * cols],
        /// Per row, on the accumulator's scale.
        bias: i32 [rows],
        /// Dequantization scale per row.
        scale: f32 [rows],
    }
}

record! {
    /// A down- or upsampling convolution, requantized in integers.
    Resample, ResampleOut (channels, kernel) {
        /// The output's quantization.
        out: q,
        /// Tap-major; the upsampling's by output phase
        /// ([`crate::nn::transposed_weights_by_phase`]).
        w: i8 [channels * channels * kernel],
        /// Per channel, on the accumulator's scale.
        bias: i32 [channels],
        /// Q31 multiplier per channel.
        mult: i32 [channels],
        /// Shift per channel.
        shift: i32 [channels],
    }
}

/// Bytes of the int8 parameter blob for `cfg` (the layout in the module docs), counted over
/// the U-Net's own layer walk: each record's length, each residual block's output encoding,
/// each up stage's skip concatenation, and the sample's.
pub fn int8_blob_len(cfg: &UnetConfig) -> usize {
    let mut n = Q_LEN;
    let _ = for_each_unet_layer(cfg, &mut |layer, w, b| {
        let d = w.dims();
        let (wn, bn) = (w.numel() as usize, b.numel() as usize);
        n += match layer {
            Layer::StepLinear { .. } => StepLinear::len(bn, wn / bn),
            // A residual block's first conv: its record (with its GroupNorm), the block's
            // output encoding, and on an up stage's first block the concatenation's before it.
            Layer::BlockConv {
                stage,
                block,
                conv: 0,
                norm: false,
            } => {
                let concat = matches!(stage, Stage::Up(_)) && block == 0;
                ConvBlock::len(bn, d[1] as usize, d[2] as usize)
                    + Q_LEN
                    + if concat { Q_LEN } else { 0 }
            }
            // The conv's record holds its GroupNorm too.
            Layer::BlockConv { norm: false, .. } | Layer::FinalBlock { norm: false } => {
                ConvBlock::len(bn, d[1] as usize, d[2] as usize)
            }
            Layer::BlockCond { .. } => Film::len(bn, wn / bn),
            Layer::BlockResidual { .. } | Layer::FinalOut => Dequantized::len(bn, wn / bn),
            Layer::Resample { .. } => Resample::len(bn, wn / (bn * bn)),
            _ => 0,
        };
        Ok::<(), ()>(())
    });
    n
}

/// Words of im2col column scratch the int8 kernels need: the most any layer asks for
/// (`nn::*_scratch_len` of its shape).
pub fn int8_columns_len(cfg: &UnetConfig) -> usize {
    let kernel = cfg.kernel_size as usize;
    let conv = |c_in, c_out, kernel, len| {
        let spec = Conv1dSpec {
            c_in,
            c_out,
            kernel,
            stride: 1,
            padding: kernel / 2,
        };
        conv1d_s8_scratch_len(spec, len)
    };
    unet_steps(cfg).fold(linear_s8_scratch_len(cfg.cond_dim()), |m, step| {
        m.max(match step {
            UnetStep::ResBlock {
                c_in, c_out, len, ..
            } => {
                let residual = if c_in != c_out {
                    conv(c_in, c_out, 1, len)
                } else {
                    0
                };
                conv(c_in, c_out, kernel, len)
                    .max(conv(c_out, c_out, kernel, len))
                    .max(residual)
            }
            UnetStep::Downsample { channels, len, .. } => {
                conv1d_s8_scratch_len(resample_spec(channels, false), len)
            }
            UnetStep::Upsample { channels, .. } => {
                conv_transpose1d_s8_scratch_len(resample_spec(channels, true))
            }
            UnetStep::FinalBlock { channels, len } => conv(channels, channels, kernel, len),
            UnetStep::Output {
                channels,
                action_dim,
                len,
            } => conv(channels, action_dim, 1, len),
            UnetStep::PushSkip { .. }
            | UnetStep::Intersection { .. }
            | UnetStep::PopSkip { .. } => 0,
        })
    })
}

/// The int8 kernels' own part of the scratch (the graph holds the int8 activations).
struct KernelScratch<'s> {
    /// int32 accumulators, [`UnetConfig::max_activation_len`] values.
    pub acc: &'s mut [i32],
    /// im2col columns, [`int8_columns_len`] words.
    pub cols: &'s mut [i32],
    /// The quantized FiLM condition, [`UnetConfig::cond_dim`] values.
    pub cond: &'s mut [i8],
}

/// The int8 kernel set over a parameter blob read in place.
pub struct Int8Kernels<'a, 's> {
    blob: Blob<'a>,
    s: KernelScratch<'s>,
    prof: &'s mut dyn Profiler,
    /// The encoding `s.cond` holds the condition in, this forward pass (every FiLM layer
    /// reads the same condition, and calibration gives them the same range).
    cond_q: Option<QParams>,
}

impl<'a, 's> Int8Kernels<'a, 's> {
    /// The kernels over `blob`, reporting each operation to `prof`.
    fn new(blob: &'a [u8], scratch: KernelScratch<'s>, prof: &'s mut dyn Profiler) -> Self {
        Int8Kernels {
            blob: Blob::new(blob),
            s: scratch,
            prof,
            cond_q: None,
        }
    }
    /// Blob bytes the last forward pass left unread (0 after a complete pass).
    pub fn remaining(&self) -> usize {
        self.blob.remaining()
    }
}

fn quantize_into(q: QParams, real: &[f32], out: &mut [i8]) {
    for (o, &r) in out.iter_mut().zip(real) {
        *o = q.quantize(r);
    }
}

impl UnetKernels for Int8Kernels<'_, '_> {
    type Act = i8;
    type Q = QParams;

    fn rewind(&mut self) {
        self.blob.pos = 0;
        self.cond_q = None;
    }

    fn step_linear(&mut self, x: &[f32], y: &mut [f32]) -> Result<(), Error> {
        let r = StepLinear::read(&mut self.blob, y.len(), x.len())?;
        self.prof.begin();
        nn::linear(x, r.w, r.b, y);
        self.prof.end(Op::StepMlp, (x.len() * y.len()) as u64);
        Ok(())
    }

    fn load_sample(&mut self, sample: &[f32], action_dim: usize, x: &mut [i8]) -> QParams {
        // An exhausted blob surfaces in the first layer that reads it; use a neutral q here.
        let q = self.blob.q().unwrap_or_default();
        self.prof.begin();
        let len = sample.len() / action_dim;
        for (ti, row) in sample.chunks_exact(action_dim).enumerate() {
            for (ci, &v) in row.iter().enumerate() {
                x[ci * len + ti] = q.quantize(v);
            }
        }
        self.prof.end(Op::Sample, 0);
        q
    }

    fn conv_block(
        &mut self,
        x: Activation<'_, i8, QParams>,
        y: &mut [i8],
        c_out: usize,
        kernel: usize,
        groups: usize,
    ) -> Result<QParams, Error> {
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
        let r = ConvBlock::read(&mut self.blob, c_out, c_in, kernel)?;
        let class = if kernel == 1 { Op::Conv1x1 } else { Op::ConvK };
        let n = self.conv1d(
            spec,
            QTensor::new(x, len, xq.zero_point),
            QFilter::new(r.w, r.bias),
            class,
        );
        let acc = &self.s.acc[..n];
        self.prof.begin();
        let y = &mut y[..n];
        let norm = GroupNormParams {
            scale: r.scale,
            channels: c_out,
            len,
            groups,
            gamma: r.gamma,
            beta: r.beta,
            act: NormAct::Identity,
            out: r.pre,
        };
        group_norm_acc(acc, &norm, y);
        apply_table(y, r.table);
        self.prof.end(Op::GroupNorm, 0);
        Ok(r.out)
    }

    fn film(
        &mut self,
        mish_cond: &[f32],
        film: &mut [f32],
        h: ActivationMut<'_, i8, QParams>,
        with_scale: bool,
    ) -> Result<QParams, Error> {
        let ActivationMut {
            data: h,
            q: hq,
            channels,
            len,
        } = h;
        let n = if with_scale { 2 * channels } else { channels };
        let Film {
            cond: cq,
            out,
            w,
            bias,
            scale,
        } = Film::read(&mut self.blob, n, mish_cond.len())?;
        let cond = &mut self.s.cond[..mish_cond.len()];
        self.prof.begin();
        if self.cond_q != Some(cq) {
            quantize_into(cq, mish_cond, cond);
            self.cond_q = Some(cq);
        }
        let acc = &mut self.s.acc[..n];
        linear_s8(cond, cq.zero_point, w, bias, acc, self.s.cols);
        self.prof.end(Op::Linear, (n * mish_cond.len()) as u64);
        self.prof.begin();
        let film = &mut film[..n];
        dequantize_channels(acc, 1, scale, film);
        for (c, row) in h.chunks_exact_mut(len).enumerate() {
            let (s, b) = if with_scale {
                (film[c], film[channels + c])
            } else {
                (1.0, film[c])
            };
            let map = CodeMap::new(s * hq.scale, b - s * hq.scale * hq.zero_point as f32, out);
            for v in row {
                *v = map.code(*v as f32);
            }
        }
        self.prof.end(Op::Film, 0);
        Ok(out)
    }

    fn residual(
        &mut self,
        x: Activation<'_, i8, QParams>,
        y: ActivationMut<'_, i8, QParams>,
    ) -> Result<QParams, Error> {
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
        let out = self.blob.q()?;
        let n = c_out * len;
        let y = &mut y[..n];
        if c_in == c_out {
            self.prof.begin();
            let (zy, zx) = (yq.zero_point as f32, xq.zero_point as f32);
            let my = CodeMap::new(yq.scale, -zy * yq.scale - zx * xq.scale, out);
            let mx = CodeMap::new(xq.scale, 0.0, out);
            for (yv, &xv) in y.iter_mut().zip(&x[..n]) {
                *yv = my.code2(*yv as f32, &mx, xv as f32);
            }
            self.prof.end(Op::Residual, 0);
            return Ok(out);
        }
        let spec = Conv1dSpec {
            c_in,
            c_out,
            kernel: 1,
            stride: 1,
            padding: 0,
        };
        let Dequantized { w, bias, scale } = Dequantized::read(&mut self.blob, c_out, c_in)?;
        self.conv1d(
            spec,
            QTensor::new(x, len, xq.zero_point),
            QFilter::new(w, bias),
            Op::Conv1x1,
        );
        let acc = &self.s.acc[..n];
        self.prof.begin();
        let my = CodeMap::new(yq.scale, -(yq.zero_point as f32) * yq.scale, out);
        for (c, (yr, ar)) in y
            .chunks_exact_mut(len)
            .zip(acc.chunks_exact(len))
            .enumerate()
        {
            let ma = CodeMap::new(scale.get(c), 0.0, out);
            for (yv, &a) in yr.iter_mut().zip(ar) {
                *yv = my.code2(*yv as f32, &ma, a as f32);
            }
        }
        self.prof.end(Op::Residual, 0);
        Ok(out)
    }

    fn downsample(
        &mut self,
        x: &[i8],
        xq: QParams,
        channels: usize,
        len: usize,
        y: &mut [i8],
    ) -> Result<QParams, Error> {
        self.resample(x, xq, channels, len, y, false)
    }

    fn upsample(
        &mut self,
        x: &[i8],
        xq: QParams,
        channels: usize,
        len: usize,
        y: &mut [i8],
    ) -> Result<QParams, Error> {
        self.resample(x, xq, channels, len, y, true)
    }

    fn output(
        &mut self,
        x: &[i8],
        xq: QParams,
        c_in: usize,
        len: usize,
        action_dim: usize,
        eps: &mut [f32],
    ) -> Result<(), Error> {
        let Dequantized { w, bias, scale } = Dequantized::read(&mut self.blob, action_dim, c_in)?;
        let spec = Conv1dSpec {
            c_in,
            c_out: action_dim,
            kernel: 1,
            stride: 1,
            padding: 0,
        };
        let n = self.conv1d(
            spec,
            QTensor::new(x, len, xq.zero_point),
            QFilter::new(w, bias),
            Op::Conv1x1,
        );
        let acc = &self.s.acc[..n];
        // Channel-major accumulators to the sample's (time, action) order.
        for (ti, row) in eps.chunks_exact_mut(action_dim).enumerate() {
            for (ai, e) in row.iter_mut().enumerate() {
                *e = acc[ai * len + ti] as f32 * scale.get(ai);
            }
        }
        Ok(())
    }

    fn concat(
        &mut self,
        x: &mut [i8],
        n: usize,
        xq: QParams,
        skip: &[i8],
        skipq: QParams,
    ) -> Result<QParams, Error> {
        // The two halves come on different scales: bring both to the concatenation's.
        let out = self.blob.q()?;
        self.prof.begin();
        let (head, tail) = x.split_at_mut(n);
        let map = |q: QParams| CodeMap::new(q.scale, -(q.zero_point as f32) * q.scale, out);
        let (mx, ms) = (map(xq), map(skipq));
        for v in head.iter_mut() {
            *v = mx.code(*v as f32);
        }
        for (v, &s) in tail[..n].iter_mut().zip(skip) {
            *v = ms.code(s as f32);
        }
        self.prof.end(Op::Concat, 0);
        Ok(out)
    }
}

impl Int8Kernels<'_, '_> {
    /// [`conv1d_s8`] of `x` (`spec.c_in` channels) into the first `c_out * out_len`
    /// accumulators, reported to the profiler as `op`; that count.
    fn conv1d(&mut self, spec: Conv1dSpec, x: QTensor<'_>, f: QFilter<'_>, op: Op) -> usize {
        let len = x.size;
        let n = spec.c_out * spec.out_len(len);
        let x = QTensor::new(&x.data[..spec.c_in * len], len, x.zero_point);
        let acc = &mut self.s.acc[..n];
        self.prof.begin();
        conv1d_s8(spec, x, f, acc, self.s.cols);
        self.prof.end(op, (n * spec.c_in * spec.kernel) as u64);
        n
    }

    fn resample(
        &mut self,
        x: &[i8],
        xq: QParams,
        channels: usize,
        len: usize,
        y: &mut [i8],
        up: bool,
    ) -> Result<QParams, Error> {
        let spec = resample_spec(channels, up);
        let Resample {
            out,
            w,
            bias,
            mult,
            shift,
        } = Resample::read(&mut self.blob, channels, spec.kernel)?;
        let len_out = if up {
            spec.transposed_out_len(len)
        } else {
            spec.out_len(len)
        };
        let n = channels * len_out;
        if up {
            self.prof.begin();
            let acc = &mut self.s.acc[..n];
            let x = &x[..channels * len];
            let x = QTensor::new(x, len, xq.zero_point);
            conv_transpose1d_s8(spec, x, QFilter::new(w, bias), acc, self.s.cols);
            // Every input meets every tap once: the MACs of the dense transposed conv.
            self.prof
                .end(Op::Up, (channels * channels * spec.kernel * len) as u64);
        } else {
            self.conv1d(
                spec,
                QTensor::new(x, len, xq.zero_point),
                QFilter::new(w, bias),
                Op::Down,
            );
        }
        let acc = &self.s.acc[..n];
        self.prof.begin();
        requantize_channels(acc, len_out, mult, shift, out.zero_point, &mut y[..n]);
        self.prof.end(Op::Requantize, 0);
        Ok(out)
    }
}

/// The int8 U-Net over a parameter blob read in place.
#[derive(Clone, Debug)]
pub struct Int8Unet<'a> {
    cfg: UnetConfig,
    blob: &'a [u8],
}

impl<'a> Int8Unet<'a> {
    /// Checks the configuration and that `blob` is exactly its int8 parameters.
    pub fn new(cfg: UnetConfig, blob: &'a [u8]) -> Result<Self, Error> {
        cfg.validate()?;
        crate::error::check_len("int8 U-Net parameters", blob.len(), int8_blob_len(&cfg))?;
        Ok(Int8Unet { cfg, blob })
    }

    /// The validated configuration.
    pub fn config(&self) -> &UnetConfig {
        &self.cfg
    }

    /// Elements of the scratch one [`Int8Unet::forward`] needs: f32 condition buffers
    /// ([`UnetConfig::cond_scratch_len`]); int8 activations (x, y, h and the skips), then the
    /// quantized FiLM condition; int32 accumulators, then the im2col columns.
    pub fn scratch_len(&self) -> ScratchLen {
        ScratchLen {
            f32: self.cfg.cond_scratch_len(),
            i8: self.cfg.activation_scratch_len() + self.cfg.cond_dim(),
            i32: self.cfg.max_activation_len() + int8_columns_len(&self.cfg),
        }
    }

    /// Predicts the noise in `sample` at step `timestep`, like [`crate::unet::Unet::forward`].
    pub fn forward(
        &self,
        sample: &[f32],
        timestep: u32,
        global_cond: &[f32],
        eps: &mut [f32],
        s: Scratch<'_>,
    ) -> Result<(), Error> {
        self.forward_profiled(sample, timestep, global_cond, eps, s, &mut ())
    }

    /// [`Int8Unet::forward`], reporting each operation to `prof`.
    pub fn forward_profiled(
        &self,
        sample: &[f32],
        timestep: u32,
        global_cond: &[f32],
        eps: &mut [f32],
        s: Scratch<'_>,
        prof: &mut dyn Profiler,
    ) -> Result<(), Error> {
        s.check(self.scratch_len())?;
        let (act, cond8) = s.i8.split_at_mut(self.cfg.activation_scratch_len());
        let (acc, cols) = s.i32.split_at_mut(self.cfg.max_activation_len());
        let mut k = Int8Kernels::new(
            self.blob,
            KernelScratch {
                acc,
                cols,
                cond: &mut cond8[..self.cfg.cond_dim()],
            },
            prof,
        );
        let scratch = UnetScratch {
            act,
            cond: &mut s.f32[..self.cfg.cond_scratch_len()],
        };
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

/// The int8 U-Net as the sampler's [`crate::sampler::Denoiser`], over a [`Scratch`].
pub struct Int8Denoiser<'u, 'a, 's> {
    unet: &'u Int8Unet<'a>,
    _scratch: core::marker::PhantomData<&'s mut ()>,
}

impl<'a> Int8Unet<'a> {
    /// This U-Net as a denoiser for [`crate::sampler::sample`].
    pub fn denoiser<'s>(&self) -> Int8Denoiser<'_, 'a, 's> {
        Int8Denoiser {
            unet: self,
            _scratch: core::marker::PhantomData,
        }
    }
}

impl<'s> crate::sampler::Denoiser for Int8Denoiser<'_, '_, 's> {
    type Scratch = Scratch<'s>;
    fn action_len(&self) -> usize {
        self.unet.cfg.action_len()
    }
    fn predict(
        &self,
        sample: &[f32],
        t: u32,
        cond: &[f32],
        eps: &mut [f32],
        s: &mut Scratch<'s>,
    ) -> Result<(), Error> {
        self.unet.forward(sample, t, cond, eps, s.reborrow())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::vec::Vec;

    /// Distinct values for every field, so a swapped or shifted field shows.
    fn ramp_i8(n: usize, at: i32) -> Vec<i8> {
        (0..n)
            .map(|i| ((i as i32 * 7 + at) % 251 - 125) as i8)
            .collect()
    }
    fn ramp_i32(n: usize, at: i32) -> Vec<i32> {
        (0..n as i32).map(|i| i * 100_003 - at).collect()
    }
    fn ramp_f32(n: usize, at: f32) -> Vec<f32> {
        (0..n).map(|i| at + i as f32 * 0.25).collect()
    }
    fn sink(buf: &mut Vec<u8>) -> impl FnMut(&[u8]) + '_ {
        |b| buf.extend_from_slice(b)
    }

    #[test]
    fn conv_block_round_trips_through_its_record() {
        let (c_out, c_in, kernel) = (3, 2, 5);
        let (pre, out) = (
            QParams::from_range(-1.0, 2.0),
            QParams::from_range(-0.5, 0.7),
        );
        let (w, bias) = (ramp_i8(c_out * c_in * kernel, 1), ramp_i32(c_out, 9));
        let (scale, gamma, beta) = (
            ramp_f32(c_out, 1.5),
            ramp_f32(c_out, -2.0),
            ramp_f32(c_out, 3.0),
        );
        let table = ramp_i8(TABLE_LEN, 40);
        let rec = ConvBlockOut {
            pre,
            out,
            w: &w,
            bias: &bias,
            scale: &scale,
            gamma: &gamma,
            beta: &beta,
            table: &table,
        };
        let mut bytes = Vec::new();
        rec.write(c_out, c_in, kernel, &mut sink(&mut bytes))
            .unwrap();
        assert_eq!(bytes.len(), ConvBlock::len(c_out, c_in, kernel));
        let mut blob = Blob::new(&bytes);
        let r = ConvBlock::read(&mut blob, c_out, c_in, kernel).unwrap();
        assert_eq!(blob.remaining(), 0);
        assert_eq!((r.pre, r.out), (pre, out));
        assert!((0..w.len()).all(|i| r.w.get(i) == w[i] as i32));
        assert!((0..c_out).all(|i| r.bias.get(i) == bias[i]));
        assert!((0..c_out).all(|i| r.scale.get(i) == scale[i]
            && r.gamma.get(i) == gamma[i]
            && r.beta.get(i) == beta[i]));
        assert!((0..TABLE_LEN).all(|i| r.table.get(i) == table[i] as i32));
        // One byte short: the reader says how much it needed.
        let err = ConvBlock::read(
            &mut Blob::new(&bytes[..bytes.len() - 1]),
            c_out,
            c_in,
            kernel,
        )
        .unwrap_err();
        assert!(matches!(err, Error::Params { .. }), "{err:?}");
    }

    #[test]
    fn every_unet_record_writes_its_len_and_refuses_a_wrong_field() {
        let q = QParams::from_range(-1.0, 1.0);
        let (rows, cols, k) = (4, 6, 3);
        let (w, bias, scale) = (
            ramp_i8(rows * cols, 0),
            ramp_i32(rows, 0),
            ramp_f32(rows, 0.5),
        );
        let mut bytes = Vec::new();
        let film = FilmOut {
            cond: q,
            out: q,
            w: &w,
            bias: &bias,
            scale: &scale,
        };
        film.write(rows, cols, &mut sink(&mut bytes)).unwrap();
        assert_eq!(bytes.len(), Film::len(rows, cols));
        let r = Film::read(&mut Blob::new(&bytes), rows, cols).unwrap();
        assert_eq!(r.w.get(5), w[5] as i32);
        assert_eq!(r.scale.get(3), scale[3]);

        bytes.clear();
        let deq = DequantizedOut {
            w: &w,
            bias: &bias,
            scale: &scale,
        };
        deq.write(rows, cols, &mut sink(&mut bytes)).unwrap();
        assert_eq!(bytes.len(), Dequantized::len(rows, cols));

        bytes.clear();
        let wr = ramp_i8(rows * rows * k, 3);
        let (mult, shift) = (ramp_i32(rows, 5), ramp_i32(rows, -5));
        let res = ResampleOut {
            out: q,
            w: &wr,
            bias: &bias,
            mult: &mult,
            shift: &shift,
        };
        res.write(rows, k, &mut sink(&mut bytes)).unwrap();
        assert_eq!(bytes.len(), Resample::len(rows, k));
        let r = Resample::read(&mut Blob::new(&bytes), rows, k).unwrap();
        assert_eq!((r.mult.get(2), r.shift.get(2)), (mult[2], shift[2]));

        bytes.clear();
        let (lw, lb) = (ramp_f32(rows * cols, 1.0), ramp_f32(rows, 2.0));
        StepLinearOut { w: &lw, b: &lb }
            .write(rows, cols, &mut sink(&mut bytes))
            .unwrap();
        assert_eq!(bytes.len(), StepLinear::len(rows, cols));

        // A field of the wrong length is named, and nothing is written.
        bytes.clear();
        let err = deq
            .write(rows, cols + 1, &mut sink(&mut bytes))
            .unwrap_err();
        assert!(
            matches!(
                err,
                Error::BufferLength {
                    what: "Dequantized.w",
                    ..
                }
            ),
            "{err:?}"
        );
        assert!(bytes.is_empty());
    }
}
