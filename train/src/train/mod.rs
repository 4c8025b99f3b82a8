//! `crossway train`: AdamW with warmup and cosine decay, EMA, global gradient clipping,
//! atomic checkpoints and exact resume, metrics in JSONL, figures in PNG.

pub mod checkpoint;
pub mod compare;
pub mod config;
pub mod device;
pub mod figures;
pub mod provenance;
pub mod resize;
mod run;

use std::path::Path;

use anyhow::{Context, Result};
use burn::module::{Module, ModuleVisitor, Param, ParamId};
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor, TensorData};

use serde::{Deserialize, Serialize};

use crate::model::{Crossway, Inputs, ModelShape};
pub use config::Config;
use crossway_datasets::{Dataset, HostBatch, Window};
use crossway_host_common::rng::SplitRng;
pub use device::device_of;
pub use run::{train, CoreConfigs, LoopTimes, RunDir, TrainOptions, TrainSummary};

/// The noise schedule's training timesteps (diffusion_policy's Push-T configs: 100).
pub const TRAIN_TIMESTEPS: usize = 100;

/// `alphas_cumprod` of `squaredcos_cap_v2` as diffusers computes it (f64, then f32).
pub fn alphas_cumprod(n: usize) -> Vec<f32> {
    let ab = |t: f64| {
        ((t + 0.008) / 1.008 * std::f64::consts::FRAC_PI_2)
            .cos()
            .powi(2)
    };
    let mut acp = Vec::with_capacity(n);
    let mut prod = 1.0f32;
    for i in 0..n {
        let beta =
            (1.0 - ab((i + 1) as f64 / n as f64) / ab(i as f64 / n as f64)).min(0.999) as f32;
        prod *= 1.0 - beta;
        acp.push(prod);
    }
    acp
}

/// Learning rate at `step`: linear warmup, then cosine decay to 0 (diffusers' cosine schedule).
pub fn learning_rate(base: f64, step: usize, warmup: usize, total: usize) -> f64 {
    if step < warmup {
        return base * step as f64 / warmup.max(1) as f64;
    }
    let progress = (step - warmup) as f64 / (total.saturating_sub(warmup)).max(1) as f64;
    base * 0.5 * (1.0 + (std::f64::consts::PI * progress.min(1.0)).cos())
}

/// EMA decay at `step` (docs/model.md §5).
pub fn ema_decay(step: usize, power: f64, max: f64) -> f64 {
    (1.0 - (1.0 + step as f64).powf(-power)).clamp(0.0, max)
}

/// Host batch to model inputs and targets on `device`.
pub struct DeviceBatch {
    pub inputs: Inputs,
    pub actions: Tensor<3>,
    pub target_images: Option<Tensor<4>>,
    pub target_low_dim: Option<Tensor<2>>,
}

pub fn to_device(
    hb: &HostBatch,
    shape: &ModelShape,
    frame: usize,
    recon_size: usize,
    device: &Device,
) -> DeviceBatch {
    let b = hb.batch;
    let n = b * shape.n_obs;
    let t = shape.unet.horizon as usize;
    let a = shape.unet.action_dim as usize;
    let d = shape.encoder.low_dim as usize;
    let crop = shape
        .encoder
        .image
        .as_ref()
        .map_or(0, |i| i.crop_size as usize);
    let f = |v: &[f32], dims: Vec<usize>| TensorData::new(v.to_vec(), dims);
    let images = (!hb.images.is_empty())
        .then(|| Tensor::<4>::from_data(f(&hb.images, vec![n, 3, crop, crop]), device));
    let low_dim = (d > 0).then(|| Tensor::<2>::from_data(f(&hb.low_dim, vec![n, d]), device));
    // Resized on the host (resize.rs): the same values the device's interpolation gave.
    let target_images = (!hb.target_images.is_empty()).then(|| {
        let v = if recon_size == frame {
            hb.target_images.clone()
        } else {
            resize::bilinear(&hb.target_images, n * 3, frame, recon_size)
        };
        Tensor::<4>::from_data(
            TensorData::new(v, vec![n, 3, recon_size, recon_size]),
            device,
        )
    });
    let target_low_dim = (d > 0 && !hb.target_low_dim.is_empty())
        .then(|| Tensor::<2>::from_data(f(&hb.target_low_dim, vec![n, d]), device));
    DeviceBatch {
        inputs: Inputs { images, low_dim },
        actions: Tensor::from_data(f(&hb.actions, vec![b, t, a]), device),
        target_images,
        target_low_dim,
    }
}

/// Gaussian noise and timesteps for a batch, drawn from the trainer's generator.
pub fn draw_noise(
    rng: &mut SplitRng,
    b: usize,
    t: usize,
    a: usize,
    train_steps: usize,
) -> (Vec<f32>, Vec<usize>) {
    let noise = (0..b * t * a).map(|_| rng.gaussian()).collect();
    let steps = (0..b).map(|_| rng.below(train_steps)).collect();
    (noise, steps)
}

/// Forward noising `sqrt(acp) x0 + sqrt(1 - acp) eps` for each sample's timestep.
pub fn noisy_actions(actions: &[f32], noise: &[f32], steps: &[usize], acp: &[f32]) -> Vec<f32> {
    let per = actions.len() / steps.len().max(1);
    actions
        .iter()
        .zip(noise)
        .enumerate()
        .map(|(i, (&x, &e))| {
            let a = acp[steps[i / per]];
            a.sqrt() * x + (1.0 - a).sqrt() * e
        })
        .collect()
}

/// A batch's noised actions, timesteps and the noise added, as tensors.
pub struct Noised {
    pub noisy: Tensor<3>,
    pub steps: Tensor<1>,
    pub noise: Tensor<3>,
}

/// A batch's noise, timesteps and noised actions, on the host.
#[derive(Clone)]
pub struct HostNoise {
    pub noisy: Vec<f32>,
    pub steps: Vec<usize>,
    pub noise: Vec<f32>,
}

impl HostNoise {
    /// Draws noise and timesteps for `actions` (`(b, t, a)`, normalized) and noises them.
    pub fn draw(rng: &mut SplitRng, actions: &[f32], [b, t, a]: [usize; 3], acp: &[f32]) -> Self {
        let (noise, steps) = draw_noise(rng, b, t, a, acp.len());
        let noisy = noisy_actions(actions, &noise, &steps, acp);
        HostNoise {
            noisy,
            steps,
            noise,
        }
    }

    pub fn to_tensors(self, [b, t, a]: [usize; 3], device: &Device) -> Noised {
        let steps: Vec<f32> = self.steps.iter().map(|&s| s as f32).collect();
        Noised {
            noisy: Tensor::from_data(TensorData::new(self.noisy, [b, t, a]), device),
            steps: Tensor::from_data(TensorData::new(steps, [b]), device),
            noise: Tensor::from_data(TensorData::new(self.noise, [b, t, a]), device),
        }
    }
}

/// Draws noise and timesteps for `actions` (`(b, t, a)`, normalized) and noises them.
pub fn noise_batch(
    rng: &mut SplitRng,
    actions: &[f32],
    shape: [usize; 3],
    acp: &[f32],
    device: &Device,
) -> Noised {
    HostNoise::draw(rng, actions, shape, acp).to_tensors(shape, device)
}

/// Everything a training step needs from the data, built before the step.
struct Prepared {
    batch: HostBatch,
    noised: HostNoise,
    /// The run's generator after this step's draws (what a checkpoint after it stores).
    rng_after: SplitRng,
}

/// How the training loop draws its batches.
#[derive(Clone, Copy)]
struct BatchPlan<'a> {
    ds: &'a Dataset,
    seed: u64,
    batch: usize,
    per_epoch: usize,
    crop: usize,
    targets: Option<usize>,
    shape: [usize; 3],
    acp: &'a [f32],
}

impl BatchPlan<'_> {
    /// Step `step`'s batch: windows in the epoch's order, random crops, then noise, each drawn
    /// from `rng` in that order.
    /// `order` caches the current epoch's order (epoch, windows).
    fn prepare(
        &self,
        step: usize,
        rng: &mut SplitRng,
        order: &mut Option<(usize, Vec<usize>)>,
    ) -> Prepared {
        let (epoch, i) = (step / self.per_epoch, step % self.per_epoch);
        if order.as_ref().is_none_or(|(e, _)| *e != epoch) {
            *order = Some((epoch, epoch_order(self.ds.train.len(), self.seed, epoch)));
        }
        let order = order.as_ref().map_or(&[][..], |(_, o)| &o[..]);
        let windows: Vec<Window> = order[i * self.batch..(i + 1) * self.batch]
            .iter()
            .map(|&k| self.ds.train[k])
            .collect();
        let batch = self.ds.batch(&windows, self.crop, Some(rng), self.targets);
        let noised = HostNoise::draw(rng, &batch.actions, self.shape, self.acp);
        Prepared {
            batch,
            noised,
            rng_after: rng.clone(),
        }
    }
}

/// Values per slice of [`squared_sum`]: burn-flex sums a tensor of 4 M values or more over
/// rayon's adaptive split, whose order changes with the threads; slices below that size are
/// summed on one thread (docs/reproducibility.md).
const NORM_SLICE: usize = 1 << 20;

/// The sum of `g`'s squares, slice by slice in order: the same bits on any thread count.
fn squared_sum<const D: usize>(g: Tensor<D>) -> Tensor<1> {
    let n = g.shape().num_elements();
    if n <= NORM_SLICE {
        return g.square().sum();
    }
    let flat: Tensor<1> = g.reshape([n]);
    let slice = |a: usize| {
        flat.clone()
            .slice(a..(a + NORM_SLICE).min(n))
            .square()
            .sum()
    };
    (NORM_SLICE..n)
        .step_by(NORM_SLICE)
        .fold(slice(0), |acc, a| acc + slice(a))
}

/// Scales all gradients so that their global L2 norm is at most `max` (PyTorch's
/// `clip_grad_norm_`; burn's own clipping is per parameter). Returns the norm before clipping.
pub fn clip_global(model: &Crossway, grads: GradientsParams, max: f32) -> (GradientsParams, f32) {
    struct Visit<'a> {
        grads: &'a mut GradientsParams,
        sq: Option<Tensor<1>>,
        scale: Option<f32>,
    }
    impl ModuleVisitor for Visit<'_> {
        fn visit_float<const D: usize>(&mut self, p: &Param<Tensor<D>>) {
            let id: ParamId = p.id;
            match self.scale {
                None => {
                    if let Some(g) = self.grads.get::<D>(id) {
                        let s = squared_sum(g);
                        self.sq = Some(match self.sq.take() {
                            Some(acc) => acc + s,
                            None => s,
                        });
                    }
                }
                Some(s) => {
                    if let Some(g) = self.grads.remove::<D>(id) {
                        self.grads.register(id, g * s);
                    }
                }
            }
        }
    }
    let mut grads = grads;
    let mut v = Visit {
        grads: &mut grads,
        sq: None,
        scale: None,
    };
    model.visit(&mut v);
    // One read of the summed squares, not one device sync per parameter.
    let norm = v.sq.map_or(0.0, |s| s.into_scalar::<f32>().sqrt());
    if max > 0.0 && norm > max {
        let mut v = Visit {
            grads: &mut grads,
            sq: None,
            scale: Some(max / (norm + 1e-6)),
        };
        model.visit(&mut v);
    }
    (grads, norm)
}

/// One line of `metrics.jsonl`.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct Metric {
    pub step: usize,
    pub epoch: usize,
    pub kind: String,
    pub loss: f32,
    pub diffusion: f32,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub recon_image: Option<f32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub recon_low_dim: Option<f32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub lr: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub grad_norm: Option<f32>,
}

/// Running sums of one epoch's training metrics.
#[derive(Default)]
struct EpochSums {
    n: usize,
    loss: f64,
    diffusion: f64,
    image: Option<f64>,
    low_dim: Option<f64>,
}

impl EpochSums {
    fn add(&mut self, m: &Metric) {
        self.n += 1;
        self.loss += m.loss as f64;
        self.diffusion += m.diffusion as f64;
        if let Some(v) = m.recon_image {
            *self.image.get_or_insert(0.0) += v as f64;
        }
        if let Some(v) = m.recon_low_dim {
            *self.low_dim.get_or_insert(0.0) += v as f64;
        }
    }
    fn mean(self, step: usize, epoch: usize) -> Metric {
        let n = self.n.max(1) as f64;
        Metric {
            step,
            epoch,
            kind: "epoch".into(),
            loss: (self.loss / n) as f32,
            diffusion: (self.diffusion / n) as f32,
            recon_image: self.image.map(|v| (v / n) as f32),
            recon_low_dim: self.low_dim.map(|v| (v / n) as f32),
            lr: None,
            grad_norm: None,
        }
    }
}

/// Training state saved with each checkpoint.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct TrainState {
    /// Optimizer steps done.
    pub step: usize,
    pub rng: SplitRng,
    /// Seconds spent training so far, over every invocation. Written to the checkpoint's
    /// `wall.json`, not to `state.json`, so that two runs of one configuration write the same
    /// `state.json` bytes (docs/reproducibility.md); read from `state.json` in older runs.
    #[serde(default, skip_serializing)]
    pub wall_s: f64,
}

/// The order of training windows in `epoch` (a function of the seed, so a resumed run
/// continues the same order without storing it).
pub fn epoch_order(n: usize, seed: u64, epoch: usize) -> Vec<usize> {
    let mut order: Vec<usize> = (0..n).collect();
    SplitRng::new(seed ^ (epoch as u64).wrapping_mul(0xA24B_AED4_963E_E407)).shuffle(&mut order);
    order
}

/// Reads `metrics.jsonl`.
pub fn read_metrics(path: &Path) -> Result<Vec<Metric>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            serde_json::from_str(l)
                .with_context(|| format!("{}:{}: invalid metric line", path.display(), i + 1))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn squared_sums_of_large_tensors_have_the_same_bits_on_any_thread_count() {
        let device = Device::flex();
        // Past burn-flex's 4 M-value threshold for its parallel, adaptively split sum.
        let n = 5 << 20;
        let values: Vec<f32> = (0..n)
            .map(|i| (i as f32 * 0.618_034).sin() * 10f32.powi(i % 7 - 3))
            .collect();
        let t = Tensor::<1>::from_data(burn::tensor::TensorData::new(values, [n]), &device);
        let bits = |threads: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| squared_sum(t.clone()).into_scalar::<f32>().to_bits())
        };
        let one = bits(1);
        for threads in [2, 3, 4, 2] {
            assert_eq!(bits(threads), one, "{threads} threads");
        }
    }
}
