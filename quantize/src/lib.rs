//! `crossway-quantize`: post-training int8 quantization of a model file's U-Net and image
//! encoder: calibrate activation
//! ranges by running the f32 core's own kernels over real observations (the encoder) and
//! conditions at every denoising step (the U-Net), then write the int8 parameter blobs of
//! `crossway_core::unet_int8` and `crossway_core::encoder_int8` (weights symmetric per output
//! channel, activations per tensor, int32 biases, Q31 requantization multipliers, Mish tables).
//!
//! Both passes see the layers through `crossway_core::unet::SiteObserver`, so the blob follows
//! the graph's own order and every bias is quantized with the scale of the tensor that really
//! feeds its layer.

use anyhow::{ensure, Result};
use crossway_core::config::UnetConfig;
use crossway_core::nn::{conv1d_weights_tap_major, mish, transposed_weights_by_phase, F32Slice};
use crossway_core::quant::{lookup_table, quantize_multiplier, QParams};
use crossway_core::rng::GaussianRng;
use crossway_core::sampler::{sample, sampler_scratch_len, Denoiser, SamplerConfig, Sampling};
use crossway_core::schedule::{Schedule, SchedulerKind};
use crossway_core::unet::{forward, F32Kernels, Site, SiteObserver, UnetScratch};
use crossway_core::unet_int8::{
    int8_blob_len, ConvBlockOut, DequantizedOut, FilmOut, ResampleOut, StepLinearOut,
};
use crossway_core::Error;

/// Running min/max of every activation site, indexed in forward order.
#[derive(Clone, Debug, Default)]
pub struct Calibration {
    pub ranges: Vec<(f32, f32)>,
    next: usize,
}

impl Calibration {
    fn id(&mut self, data: &[f32]) -> u32 {
        let i = self.next;
        self.next += 1;
        if self.ranges.len() <= i {
            self.ranges.push((f32::INFINITY, f32::NEG_INFINITY));
        }
        let r = &mut self.ranges[i];
        for &v in data {
            r.0 = r.0.min(v);
            r.1 = r.1.max(v);
        }
        i as u32
    }

    /// The activation parameters of site `id`.
    pub fn q(&self, id: u32) -> QParams {
        let (lo, hi) = self.ranges[id as usize];
        QParams::from_range(lo, hi)
    }
}

impl SiteObserver for Calibration {
    type Q = u32;
    fn site(&mut self, site: Site<'_, u32>) -> u32 {
        match site {
            Site::StepLinear { .. } | Site::Output { .. } => 0,
            Site::Sample { out } => {
                // The first tensor of a forward pass: ids restart.
                self.next = 0;
                self.id(out)
            }
            Site::ConvPre { out }
            | Site::ConvBlock { out, .. }
            | Site::Residual { out, .. }
            | Site::Resample { out, .. }
            | Site::Concat { out, .. } => self.id(out),
            Site::Film { cond, out, .. } => {
                self.id(cond);
                self.id(out)
            }
        }
    }
}

/// Calibrates the f32 U-Net `params` (its tensors in forward order) on full denoising
/// trajectories: one per condition in `conds`, `steps` steps of `kind`, noise from `seed`.
pub fn calibrate(
    cfg: &UnetConfig,
    params: F32Slice<'_>,
    schedule: &Schedule,
    conds: &[Vec<f32>],
    sampler: SamplerConfig,
    seed: u64,
) -> Result<Calibration> {
    struct Calibrating<'a, 'c> {
        cfg: &'a UnetConfig,
        k: std::cell::RefCell<F32Kernels<'a, &'c mut Calibration>>,
    }
    impl Denoiser for Calibrating<'_, '_> {
        type Scratch = [f32];
        fn action_len(&self) -> usize {
            self.cfg.action_len()
        }
        fn predict(
            &self,
            sample: &[f32],
            t: u32,
            cond: &[f32],
            eps: &mut [f32],
            scratch: &mut [f32],
        ) -> Result<(), Error> {
            let (act, c) = scratch.split_at_mut(self.cfg.activation_scratch_len());
            let scratch = UnetScratch { act, cond: c };
            forward(
                self.cfg,
                &mut *self.k.borrow_mut(),
                sample,
                t as f32,
                cond,
                eps,
                scratch,
            )
        }
    }
    let mut cal = Calibration::default();
    {
        let d = Calibrating {
            cfg,
            k: std::cell::RefCell::new(F32Kernels::with_observer(params, &mut cal)),
        };
        let n = cfg.action_len();
        let mut net = vec![0.0; cfg.scratch_len()];
        let mut samp = vec![0.0; sampler_scratch_len(n)];
        let mut out = vec![0.0; n];
        for (i, c) in conds.iter().enumerate() {
            let mut noise = GaussianRng::new(seed.wrapping_add(i as u64));
            sample(
                &d,
                Sampling {
                    schedule,
                    config: sampler,
                    noise: &mut noise,
                    observer: &mut (),
                },
                c,
                &mut out,
                &mut samp,
                &mut net,
            )
            .map_err(|e| anyhow::anyhow!("calibration sample {i}: {e:?}"))?;
        }
    }
    ensure!(!cal.ranges.is_empty(), "calibration saw no activation");
    Ok(cal)
}

impl SiteObserver for &mut Calibration {
    type Q = u32;
    fn site(&mut self, site: Site<'_, u32>) -> u32 {
        SiteObserver::site(&mut **self, site)
    }
}

/// The bytes of a blob being written, record by record through the core's record writers
/// (`crossway_core::unet_int8::ConvBlockOut` and the like, which define the layout); the first
/// writer error is kept, since the core's observers cannot return one.
#[derive(Default)]
struct BlobWriter {
    out: Vec<u8>,
    err: Option<Error>,
}

impl BlobWriter {
    fn q(&mut self, q: QParams) {
        self.out.extend_from_slice(&q.to_le_bytes());
    }

    /// One record, written by `write` into the blob.
    fn record(&mut self, write: impl FnOnce(&mut dyn FnMut(&[u8])) -> Result<(), Error>) {
        let out = &mut self.out;
        if let Err(e) = write(&mut |b: &[u8]| out.extend_from_slice(b)) {
            self.err.get_or_insert(e);
        }
    }

    /// The blob, checked against the layout's length.
    fn finish(self, what: &str, want: usize) -> Result<Vec<u8>> {
        if let Some(e) = self.err {
            anyhow::bail!("writing the int8 {what}: {e}");
        }
        ensure!(
            self.out.len() == want,
            "int8 {what} of {} bytes, the layout needs {want}",
            self.out.len()
        );
        Ok(self.out)
    }
}

/// Writes the int8 blob while an f32 forward pass walks the layers.
struct Emitter<'c> {
    cal: &'c Calibration,
    ids: Calibration,
    pre: u32,
    blob: BlobWriter,
}

/// `q` reordered into a kernel's layout by one of the core's layout functions.
fn reordered(q: &[u8], layout: impl Fn(&[u8], &mut [u8])) -> Vec<u8> {
    let mut out = vec![0u8; q.len()];
    layout(q, &mut out);
    out
}

/// Stored int8 codes as the core's record writers take them.
fn codes(q: &[u8]) -> Vec<i8> {
    q.iter().map(|&v| v as i8).collect()
}

/// Per-output-channel symmetric int8 weights. `index(o, j)` gives the position of the `j`-th
/// of the `per` weights of output channel `o` in `w`. Returns the int8 values in `w`'s order
/// and the scale of each channel.
fn quantize_weights(
    w: F32Slice<'_>,
    channels: usize,
    per: usize,
    index: impl Fn(usize, usize) -> usize,
) -> (Vec<u8>, Vec<f32>) {
    let mut q = vec![0u8; w.len()];
    let mut scales = Vec::with_capacity(channels);
    for o in 0..channels {
        let m = (0..per)
            .map(|j| w.get(index(o, j)).abs())
            .fold(0f32, f32::max);
        let s = if m > 0.0 { m / 127.0 } else { 1.0 };
        for j in 0..per {
            let i = index(o, j);
            q[i] = (w.get(i) / s).round().clamp(-127.0, 127.0) as i8 as u8;
        }
        scales.push(s);
    }
    (q, scales)
}

/// A layer whose accumulators are dequantized (`s_x s_w`) rather than requantized: its int8
/// weights, i32 biases and dequantization scales.
struct Dequant {
    w: Vec<i8>,
    bias: Vec<i32>,
    scale: Vec<f32>,
}

/// The reordering of a convolution's weights into the layout its int8 kernel reads (one of
/// the core's layout functions: tap-major).
type Layout<'l> = &'l dyn Fn(&[u8], &mut [u8]);

/// [`Dequant`] of `w` (`rows` output channels) and bias `b(o)` on input `x`, the weights
/// reordered by `layout` when it is given (a convolution's).
fn dequantized(
    w: F32Slice<'_>,
    b: impl Fn(usize) -> f32,
    x: QParams,
    rows: usize,
    layout: Option<Layout<'_>>,
) -> Dequant {
    let per = w.len() / rows;
    let (mut q, sw) = quantize_weights(w, rows, per, |o, j| o * per + j);
    if let Some(layout) = layout {
        q = reordered(&q, layout);
    }
    Dequant {
        w: codes(&q),
        bias: (0..rows).map(|o| bias_i32(b(o), x.scale * sw[o])).collect(),
        scale: sw.iter().map(|s| x.scale * s).collect(),
    }
}

/// Q31 multipliers and shifts from accumulators (`s_x s_w` per channel) to `out`.
fn requantization(x: QParams, sw: &[f32], out: QParams) -> (Vec<i32>, Vec<i32>) {
    sw.iter()
        .map(|s| quantize_multiplier(x.scale as f64 * *s as f64 / out.scale as f64))
        .unzip()
}

fn bias_i32(b: f32, scale: f32) -> i32 {
    (b as f64 / scale as f64)
        .round()
        .clamp(i32::MIN as f64, i32::MAX as f64) as i32
}

/// A Downsample's or Upsample's int8 weights in the layout its kernel reads, with the scale
/// of each output channel. Conv weights are `(out, in, k)`, transposed ones `(in, out, k)`.
fn resample_weights(
    spec: crossway_core::nn::Conv1dSpec,
    transposed: bool,
    w: F32Slice<'_>,
) -> (Vec<u8>, Vec<f32>) {
    let (c, k) = (spec.c_out, spec.kernel);
    if transposed {
        let (q, sw) = quantize_weights(w, c, c * k, |o, j| ((j / k) * c + o) * k + j % k);
        // The int8 kernel reads the upsampling weights by output phase.
        let q = reordered(&q, |s, d| transposed_weights_by_phase(spec, s, d));
        (q, sw)
    } else {
        let (q, sw) = quantize_weights(w, c, c * k, |o, j| o * c * k + j);
        (
            reordered(&q, |s, d| conv1d_weights_tap_major(spec, s, d)),
            sw,
        )
    }
}

impl SiteObserver for Emitter<'_> {
    type Q = u32;
    fn site(&mut self, site: Site<'_, u32>) -> u32 {
        let cal = self.cal;
        match site {
            Site::StepLinear { w, b } => {
                let (wv, bv): (Vec<f32>, Vec<f32>) = (w.iter().collect(), b.iter().collect());
                let r = StepLinearOut { w: &wv, b: &bv };
                self.blob
                    .record(|o| r.write(bv.len(), wv.len() / bv.len().max(1), o));
                0
            }
            Site::Sample { out } => {
                self.ids.next = 0;
                let id = self.ids.id(out);
                self.blob.q(cal.q(id));
                id
            }
            Site::ConvPre { out } => {
                self.pre = self.ids.id(out);
                self.pre
            }
            Site::ConvBlock {
                input,
                spec,
                w,
                b,
                gamma,
                beta,
                out,
            } => {
                let id = self.ids.id(out);
                let (pre, yq) = (cal.q(self.pre), cal.q(id));
                let tap_major = |s: &[u8], d: &mut [u8]| conv1d_weights_tap_major(spec, s, d);
                let d = dequantized(w, |o| b.get(o), cal.q(input), spec.c_out, Some(&tap_major));
                let (g, bt): (Vec<f32>, Vec<f32>) = (gamma.iter().collect(), beta.iter().collect());
                let table = lookup_table(pre, yq, mish);
                let r = ConvBlockOut {
                    pre,
                    out: yq,
                    w: &d.w,
                    bias: &d.bias,
                    scale: &d.scale,
                    gamma: &g,
                    beta: &bt,
                    table: &table,
                };
                self.blob
                    .record(|o| r.write(spec.c_out, spec.c_in, spec.kernel, o));
                id
            }
            Site::Film {
                input: _,
                w,
                b,
                cond,
                out,
            } => {
                let cid = self.ids.id(cond);
                let id = self.ids.id(out);
                let cq = cal.q(cid);
                let rows = b.len();
                let d = dequantized(w, |o| b.get(o), cq, rows, None);
                let r = FilmOut {
                    cond: cq,
                    out: cal.q(id),
                    w: &d.w,
                    bias: &d.bias,
                    scale: &d.scale,
                };
                self.blob.record(|o| r.write(rows, w.len() / rows, o));
                id
            }
            Site::Residual { x, conv, out, .. } => {
                let id = self.ids.id(out);
                self.blob.q(cal.q(id));
                if let Some((w, b)) = conv {
                    self.pointwise(w, b, cal.q(x));
                }
                id
            }
            Site::Resample {
                input,
                spec,
                transposed,
                w,
                b,
                out,
            } => {
                let id = self.ids.id(out);
                let (xq, yq) = (cal.q(input), cal.q(id));
                let (c, k) = (spec.c_out, spec.kernel);
                let (q, sw) = resample_weights(spec, transposed, w);
                let bias: Vec<i32> = (0..c)
                    .map(|o| bias_i32(b.get(o), xq.scale * sw[o]))
                    .collect();
                let (mult, shift) = requantization(xq, &sw, yq);
                let w = codes(&q);
                let r = ResampleOut {
                    out: yq,
                    w: &w,
                    bias: &bias,
                    mult: &mult,
                    shift: &shift,
                };
                self.blob.record(|o| r.write(c, k, o));
                id
            }
            Site::Concat { out, .. } => {
                let id = self.ids.id(out);
                self.blob.q(cal.q(id));
                id
            }
            Site::Output { input, w, b } => {
                self.pointwise(w, b, cal.q(input));
                0
            }
        }
    }
}

impl Emitter<'_> {
    /// A 1x1 convolution on input `x` whose accumulators are dequantized (a residual
    /// projection, the output conv), as its [`DequantizedOut`] record.
    fn pointwise(&mut self, w: F32Slice<'_>, b: F32Slice<'_>, x: QParams) {
        let rows = b.len();
        let d = dequantized(w, |o| b.get(o), x, rows, None);
        let r = DequantizedOut {
            w: &d.w,
            bias: &d.bias,
            scale: &d.scale,
        };
        self.blob.record(|o| r.write(rows, w.len() / rows, o));
    }
}

/// The int8 parameter blob of the f32 U-Net `params`, with activation ranges from `cal`.
pub fn int8_blob(cfg: &UnetConfig, params: F32Slice<'_>, cal: &Calibration) -> Result<Vec<u8>> {
    let mut k = F32Kernels::with_observer(
        params,
        Emitter {
            cal,
            ids: Calibration::default(),
            pre: 0,
            blob: BlobWriter::default(),
        },
    );
    // One pass over any input visits every layer once, in order.
    let n = cfg.action_len();
    let mut eps = vec![0.0; n];
    let mut scratch = vec![0.0; cfg.scratch_len()];
    let (act, c) = scratch.split_at_mut(cfg.activation_scratch_len());
    let cond = vec![0.0; cfg.global_cond_dim as usize];
    let scratch = UnetScratch { act, cond: c };
    forward(cfg, &mut k, &vec![0.0; n], 0.0, &cond, &mut eps, scratch)
        .map_err(|e| anyhow::anyhow!("quantizing the U-Net: {e:?}"))?;
    k.into_observer()
        .blob
        .finish("U-Net blob", int8_blob_len(cfg))
}

/// DDIM with `steps` steps, the default calibration trajectory.
pub fn calibration_sampler(steps: u32) -> SamplerConfig {
    SamplerConfig {
        kind: SchedulerKind::Ddim,
        steps,
    }
}

mod action_error;
mod encoder;
mod model_file;
mod windows;

pub use action_error::{action_error, ActionError};
pub use encoder::{calibrate_encoder, encoder_blob};
pub use model_file::{quantize_model, quantize_on_dataset, quantize_policy};
pub use windows::{dataset_windows, window_conds, Window};
