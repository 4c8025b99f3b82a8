//! `crossway train`: AdamW with warmup and cosine decay, EMA, global gradient clipping,
//! atomic checkpoints and exact resume, metrics in JSONL, figures in PNG.

pub mod checkpoint;
pub mod config;
pub mod figures;
pub mod provenance;

use std::io::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use burn::module::{Module, ModuleVisitor, Param, ParamId};
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor, TensorData};
use indicatif::ProgressBar;
use serde::{Deserialize, Serialize};

use crate::model::{Crossway, Inputs, ModelShape};
pub use config::Config;
use crossway_datasets::{Dataset, HostBatch, Window};
use crossway_host_common::rng::SplitRng;

/// The device of a backend name.
pub fn device_of(backend: &str) -> Result<Device> {
    match backend {
        "flex" => Ok(Device::flex()),
        #[allow(deprecated)]
        "ndarray" => Ok(Device::ndarray()),
        #[cfg(feature = "cuda")]
        "cuda" => Ok(Device::cuda(0)),
        #[cfg(feature = "wgpu")]
        "wgpu" => Ok(Device::wgpu(burn::tensor::DeviceKind::DefaultDevice)),
        #[cfg(not(feature = "cuda"))]
        "cuda" => anyhow::bail!(
            "backend \"cuda\" needs a crossway built with `cargo build --release --features cuda`"
        ),
        #[cfg(not(feature = "wgpu"))]
        "wgpu" => anyhow::bail!(
            "backend \"wgpu\" needs a crossway built with `cargo build --release --features wgpu`"
        ),
        other => anyhow::bail!("unknown backend {other:?} (flex, ndarray, cuda or wgpu)"),
    }
}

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
    let target_images = (!hb.target_images.is_empty()).then(|| {
        let full = Tensor::<4>::from_data(f(&hb.target_images, vec![n, 3, frame, frame]), device);
        if recon_size == frame {
            full
        } else {
            use burn::tensor::module::interpolate;
            use burn::tensor::ops::{InterpolateMode, InterpolateOptions};
            interpolate(
                full,
                InterpolateOptions::new(InterpolateMode::Bilinear)
                    .with_align_corners(false)
                    .with_output_size([recon_size, recon_size]),
            )
        }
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

/// Paths inside a run directory.
pub struct RunDir(pub PathBuf);

impl RunDir {
    pub fn config(&self) -> PathBuf {
        self.0.join("config.toml")
    }
    pub fn normalizers(&self) -> PathBuf {
        self.0.join("normalizers.json")
    }
    pub fn metrics(&self) -> PathBuf {
        self.0.join("metrics.jsonl")
    }
    pub fn core(&self) -> PathBuf {
        self.0.join("core.json")
    }
    pub fn checkpoints(&self) -> PathBuf {
        self.0.join("checkpoints")
    }
    /// What the run's numbers depend on, one entry per invocation ([`provenance`]).
    pub fn provenance(&self) -> PathBuf {
        self.0.join("provenance.json")
    }
}

/// The core configurations a run resolved from its config and dataset.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct CoreConfigs {
    pub unet: crossway_core::config::UnetConfig,
    pub encoder: crossway_core::config::EncoderConfig,
    /// What the low-dim values are (runs from before it was recorded: unrecorded).
    #[serde(default)]
    pub low_dim_layout: crossway_core::observation::LowDimLayout,
}

/// Options of one `crossway train` invocation.
pub struct TrainOptions {
    pub out: PathBuf,
    pub resume: bool,
    /// Show a progress bar.
    pub progress: bool,
    /// Stop (after checkpointing) once this many steps are done, as if killed there: the
    /// schedule stays the configured run's, and `resume` continues it. Above the steps done
    /// and at most the configured total, or the run is refused before it starts.
    pub stop_after: Option<usize>,
}

impl TrainOptions {
    /// A new run in `out`, without a progress bar, trained to the configured steps.
    pub fn new(out: impl Into<PathBuf>) -> Self {
        TrainOptions {
            out: out.into(),
            resume: false,
            progress: false,
            stop_after: None,
        }
    }
}

/// Summary of a finished run.
#[derive(Debug, Clone)]
pub struct TrainSummary {
    pub steps: usize,
    /// The steps the run is configured for (more than `steps` after a stop).
    pub total: usize,
    pub first: Metric,
    pub last: Metric,
    pub val: Vec<Metric>,
    /// Seconds of training, over every invocation, as of the last checkpoint.
    pub wall_s: f64,
}

/// Runs (or resumes) training.
pub fn train(cfg: &Config, opts: &TrainOptions) -> Result<TrainSummary> {
    let run = RunDir(opts.out.clone());
    let tc = &cfg.train;
    // What is at --out decides before any work: resume only a run, start only in a new, empty
    // or earlier run directory (never over other files).
    if opts.resume {
        anyhow::ensure!(
            run.config().is_file(),
            "{}: no run to resume (no config.toml there); leave out --resume to start one",
            run.0.display()
        );
    } else if !run.config().is_file() {
        anyhow::ensure!(
            !crossway_host_common::files::holds_entries(&run.0)?,
            "--out {} holds files that are not a training run: choose a new or empty directory",
            run.0.display()
        );
    }
    let ds = Dataset::load(
        &cfg.data,
        cfg.model.horizon as usize,
        cfg.model.n_obs_steps as usize,
        cfg.model.n_action_steps as usize,
    )?;
    let (unet, encoder) = cfg.core_configs(ds.action_dim(), ds.low_dim_width, ds.frame_size())?;
    let shape = ModelShape {
        unet: unet.clone(),
        encoder: encoder.clone(),
        n_obs: cfg.model.n_obs_steps as usize,
        decoder: cfg.decoder.clone(),
    };
    let levels = unet.levels();
    cfg.decoder
        .validate(unet.dim(levels - 1), shape.n_obs)
        .context("decoder")?;
    let device = device_of(&tc.backend)?.autodiff();

    let existing = checkpoint::latest(&run)?;
    if opts.resume {
        if let Ok(prev) = std::fs::read_to_string(run.config()) {
            let prev: Config = toml::from_str(&prev)
                .with_context(|| format!("{}: invalid", run.config().display()))?;
            anyhow::ensure!(
                prev.model == cfg.model && prev.decoder == cfg.decoder,
                "{}: --resume with a different model or decoder than the run was started with",
                run.0.display()
            );
        }
    } else if existing.is_some() {
        anyhow::bail!(
            "{} already holds a run (checkpoints exist): pass --resume to continue it or choose another --out",
            run.0.display()
        );
    }
    let batch = tc.batch_size.min(ds.train.len()).max(1);
    let per_epoch = ds.train.len() / batch;
    let total = if tc.steps > 0 {
        tc.steps
    } else {
        tc.epochs * per_epoch
    };
    let done = match (opts.resume, &existing) {
        (true, Some(dir)) => checkpoint::steps_done(dir)?,
        _ => 0,
    };
    anyhow::ensure!(
        total >= done,
        "{}: the run has done {done} steps; this configuration asks for {total} in all \
         (train.steps, or train.epochs x {per_epoch} steps an epoch): resuming cannot go back",
        run.0.display()
    );
    if let Some(until) = opts.stop_after {
        anyhow::ensure!(
            until > done && until <= total,
            "--until {until}: it must lie after the {done} steps the run in {} has done and at \
             most the {total} it is configured for",
            run.0.display()
        );
    }
    std::fs::create_dir_all(&run.0).with_context(|| format!("creating {}", run.0.display()))?;
    crossway_host_common::files::write_atomic(&run.config(), toml::to_string(cfg)?.as_bytes())?;
    let core = CoreConfigs {
        unet: unet.clone(),
        encoder: encoder.clone(),
        low_dim_layout: ds.low_dim_layout.clone(),
    };
    crossway_host_common::files::write_atomic(
        &run.core(),
        serde_json::to_string_pretty(&core)?.as_bytes(),
    )?;
    crossway_host_common::files::write_atomic(
        &run.normalizers(),
        serde_json::to_string_pretty(&ds.normalizers)?.as_bytes(),
    )?;

    let mut model = Crossway::seeded(shape.clone(), &device, tc.seed);
    let mut opt = tc.optimizer().init();
    let mut ema: Vec<Tensor<1>> = model.core.tensors.iter().map(|p| p.val().inner()).collect();
    let mut state = TrainState {
        step: 0,
        rng: SplitRng::new(tc.seed.wrapping_add(1)),
        wall_s: 0.0,
    };
    if let (true, Some(dir)) = (opts.resume, existing) {
        let ck = checkpoint::load(&dir, model, opt, &device)?;
        model = ck.model;
        opt = ck.optimizer;
        ema = ck.ema;
        state = ck.state;
        checkpoint::truncate_metrics(&run.metrics(), state.step)?;
    } else {
        let _ = std::fs::remove_file(run.metrics());
        let _ = std::fs::remove_file(run.provenance());
    }
    provenance::record(&run.provenance(), provenance::Invocation::now(state.step))?;

    let acp = alphas_cumprod(100);
    let crop = encoder.image.as_ref().map_or(0, |i| i.crop_size as usize);
    let frame = ds.frame_size();
    let (t, a) = (unet.horizon as usize, unet.action_dim as usize);
    let mut metrics = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(run.metrics())
        .with_context(|| format!("opening {}", run.metrics().display()))?;
    let bar = if opts.progress {
        crossway_host_common::progress::bar(total, "steps", "")
    } else {
        ProgressBar::hidden()
    };
    bar.set_position(state.step as u64);
    // A resumed run picks up the sums of the epoch it was stopped in.
    let mut epoch_sums = EpochSums::default();
    if state.step > 0 && per_epoch > 0 {
        let current = state.step / per_epoch;
        for m in read_metrics(&run.metrics())? {
            if m.kind == "train" && m.epoch == current {
                epoch_sums.add(&m);
            }
        }
    }
    let mut first = None;
    let mut last = Metric::default();
    let mut vals = Vec::new();
    let mut clock = std::time::Instant::now();
    // Batches (crops, normalization, noise) are assembled on another thread, two steps ahead,
    // drawing from the run's generator in the order the serial loop did: the same run, with
    // the step's thread left to the model.
    let (tx, rx) = std::sync::mpsc::sync_channel::<Prepared>(2);
    let end = opts
        .stop_after
        .map_or(total, |s| s.clamp(state.step, total));
    let plan = BatchPlan {
        ds: &ds,
        seed: tc.seed,
        batch,
        per_epoch,
        crop,
        targets: cfg.decoder.targets(),
        shape: [batch, t, a],
        acp: &acp,
    };
    let (start, start_rng) = (state.step, state.rng.clone());
    std::thread::scope(|scope| -> Result<()> {
        scope.spawn(move || {
            let (mut rng, mut order) = (start_rng, None);
            for step in start..end {
                if tx.send(plan.prepare(step, &mut rng, &mut order)).is_err() {
                    break; // the training loop stopped early (an error)
                }
            }
        });
        while state.step < total {
            let epoch = state.step / per_epoch;
            let Ok(prep) = rx.recv() else {
                anyhow::bail!("the batch thread stopped before step {}", state.step)
            };
            state.rng = prep.rng_after;
            let hb = prep.batch;
            let db = to_device(&hb, &shape, frame, cfg.decoder.image_size, &device);
            let nb = prep.noised.to_tensors([batch, t, a], &device);
            let losses = model.losses(
                &db.inputs,
                nb.noisy,
                nb.steps,
                nb.noise,
                db.target_images,
                db.target_low_dim,
            );
            let scalar = |t: &Tensor<1>| t.clone().into_scalar::<f32>();
            let m_loss = scalar(&losses.total);
            anyhow::ensure!(
                m_loss.is_finite(),
                "loss became {m_loss} at step {}: lower train.lr or check the data",
                state.step
            );
            let mut m = Metric {
                step: state.step,
                epoch,
                kind: "train".into(),
                loss: m_loss,
                diffusion: scalar(&losses.diffusion),
                recon_image: losses.recon_image.as_ref().map(scalar),
                recon_low_dim: losses.recon_low_dim.as_ref().map(scalar),
                lr: None,
                grad_norm: None,
            };
            let grads = GradientsParams::from_grads(losses.total.backward(), &model);
            let (grads, norm) = clip_global(&model, grads, tc.grad_clip);
            let lr = learning_rate(tc.lr, state.step, tc.warmup_steps, total);
            model = opt.step(lr, model, grads);
            let decay = ema_decay(state.step, tc.ema_power, tc.ema_max);
            for (e, p) in ema.iter_mut().zip(&model.core.tensors) {
                *e = e.clone() * decay + p.val().inner() * (1.0 - decay);
            }
            state.step += 1;
            m.lr = Some(lr);
            m.grad_norm = Some(norm);
            writeln!(metrics, "{}", serde_json::to_string(&m)?)?;
            epoch_sums.add(&m);
            bar.set_position(state.step as u64);
            bar.set_message(format!(
                "ep {epoch} loss {:.4} (eps {:.4}{}) lr {lr:.2e}",
                m.loss,
                m.diffusion,
                m.recon_image
                    .map_or(String::new(), |r| format!(", img {r:.4}"))
            ));
            if first.is_none() {
                first = Some(m.clone());
            }
            last = m;
            let epoch_end = state.step % per_epoch == 0;
            if epoch_end {
                // The epoch's mean training losses.
                let e = std::mem::take(&mut epoch_sums).mean(state.step, epoch);
                writeln!(metrics, "{}", serde_json::to_string(&e)?)?;
            }
            // Validation after every epoch and after the last step (the figures show the end).
            if (epoch_end || state.step == total) && !ds.val.is_empty() && tc.val_batches > 0 {
                let v = validate(
                    &model, &ds, &shape, cfg, &acp, &device, epoch, state.step, &run,
                )?;
                writeln!(metrics, "{}", serde_json::to_string(&v)?)?;
                vals.push(v);
            }
            let stop = opts.stop_after == Some(state.step);
            if state.step % tc.checkpoint_every.max(1) == 0 || state.step == total || stop {
                metrics.flush()?;
                state.wall_s += clock.elapsed().as_secs_f64();
                clock = std::time::Instant::now();
                checkpoint::save(&run, &model, &opt, &ema, &state)?;
                figures::loss_curves(&run.metrics(), &run.0.join("loss.png"))?;
            }
            if stop {
                break;
            }
        }
        Ok(())
    })?;
    bar.finish_and_clear();
    Ok(TrainSummary {
        steps: state.step,
        total,
        first: first.unwrap_or_else(|| last.clone()),
        last,
        val: vals,
        wall_s: state.wall_s,
    })
}

/// Validation losses on the held-out episodes (centre crops, fixed noise), and the
/// reconstruction grid of the first batch.
#[allow(clippy::too_many_arguments)]
fn validate(
    model: &Crossway,
    ds: &Dataset,
    shape: &ModelShape,
    cfg: &Config,
    acp: &[f32],
    device: &Device,
    epoch: usize,
    step: usize,
    run: &RunDir,
) -> Result<Metric> {
    let eval = model.valid();
    let dev = device.clone().inner();
    let batch = cfg.train.batch_size.min(ds.val.len()).max(1);
    let crop = shape
        .encoder
        .image
        .as_ref()
        .map_or(0, |i| i.crop_size as usize);
    let (t, a) = (shape.unet.horizon as usize, shape.unet.action_dim as usize);
    let mut rng = SplitRng::new(0xE7A1);
    let mut sums = [0f64; 4];
    let mut n = 0;
    for (bi, chunk) in ds.val.chunks(batch).take(cfg.train.val_batches).enumerate() {
        let hb = ds.batch(chunk, crop, None, cfg.decoder.targets());
        let db = to_device(&hb, shape, ds.frame_size(), cfg.decoder.image_size, &dev);
        let b = chunk.len();
        let Noised {
            noisy,
            steps: ts,
            noise,
        } = noise_batch(&mut rng, &hb.actions, [b, t, a], acp, &dev);
        let l = eval.losses(
            &db.inputs,
            noisy.clone(),
            ts.clone(),
            noise,
            db.target_images.clone(),
            db.target_low_dim.clone(),
        );
        let s = |t: Option<Tensor<1>>| t.map_or(0.0, |t| t.into_scalar::<f32>() as f64);
        sums[0] += s(Some(l.total));
        sums[1] += s(Some(l.diffusion));
        sums[2] += s(l.recon_image);
        sums[3] += s(l.recon_low_dim);
        n += 1;
        if bi == 0 {
            if let (Some(rec), Some(target)) =
                (eval.reconstruct(&db.inputs, noisy, ts), db.target_images)
            {
                if let Some(img) = rec.image {
                    figures::reconstruction_grid(
                        &target,
                        &img,
                        8,
                        &run.0.join("reconstruction.png"),
                    )?;
                }
            }
        }
    }
    let n = n.max(1) as f64;
    let has_dec = model.decoder.is_some();
    Ok(Metric {
        step,
        epoch,
        kind: "val".into(),
        loss: (sums[0] / n) as f32,
        diffusion: (sums[1] / n) as f32,
        recon_image: (has_dec && shape.encoder.image.is_some()).then_some((sums[2] / n) as f32),
        recon_low_dim: (has_dec && !cfg.decoder.visual_only && shape.encoder.low_dim > 0)
            .then_some((sums[3] / n) as f32),
        lr: None,
        grad_norm: None,
    })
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
