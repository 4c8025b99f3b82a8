//! One training run: what is at `--out` decides whether it starts or resumes, then the loop of
//! steps with its metrics, validation, checkpoints and figures.

use std::io::Write as _;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use burn::module::Module;
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor};
use indicatif::ProgressBar;
use serde::{Deserialize, Serialize};

use super::checkpoint::{self, Loaded};
use super::{
    alphas_cumprod, clip_global, device_of, ema_decay, figures, learning_rate, noise_batch,
    provenance, read_metrics, to_device, BatchPlan, Config, EpochSums, Metric, Noised, Prepared,
    TrainState,
};
use crate::model::{Crossway, ModelShape};
use crossway_datasets::Dataset;
use crossway_host_common::files::{holds_entries, write_atomic};
use crossway_host_common::rng::SplitRng;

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
    /// Where this invocation's time went, part by part.
    pub times: LoopTimes,
}

/// Wall time of each part of the training loop, summed over the steps of one invocation (the
/// profile `crossway bench --train --whole-run` reports). Reading the clock is all it costs;
/// the run's numbers do not depend on it.
#[derive(Debug, Clone, Copy, Default)]
pub struct LoopTimes {
    /// Waiting for the batch thread's next batch (windows, crops, normalization, noise).
    pub batch_wait: Duration,
    /// The batch and its noise made tensors on the device.
    pub upload: Duration,
    /// The forward pass and the losses, read back.
    pub forward: Duration,
    /// Backpropagation.
    pub backward: Duration,
    /// The global gradient-norm clip.
    pub clip: Duration,
    /// The AdamW step.
    pub optimizer: Duration,
    /// The EMA update.
    pub ema: Duration,
    /// Metrics lines and the progress bar.
    pub metrics: Duration,
    /// Validation batches and the reconstruction grid.
    pub validation: Duration,
    /// Checkpoints.
    pub checkpoints: Duration,
    /// The loss figure.
    pub figures: Duration,
    /// The batch thread's own time preparing the batches (windows, crops, normalization,
    /// noise). It runs beside the loop, on the cores the step uses too, so it is not one of
    /// [`LoopTimes::parts`]: a loop that never waits for it still shares the cores with it.
    pub batch_prepare: Duration,
}

impl LoopTimes {
    /// The parts, named, in loop order.
    pub fn parts(&self) -> [(&'static str, Duration); 11] {
        [
            ("batch wait", self.batch_wait),
            ("upload", self.upload),
            ("forward", self.forward),
            ("backward", self.backward),
            ("clip", self.clip),
            ("optimizer", self.optimizer),
            ("ema", self.ema),
            ("metrics", self.metrics),
            ("validation", self.validation),
            ("checkpoints", self.checkpoints),
            ("figures", self.figures),
        ]
    }
}

/// Adds the time since `*mark` to `part` and moves the mark to now.
fn lap(mark: &mut Instant, part: &mut Duration) {
    let now = Instant::now();
    *part += now - *mark;
    *mark = now;
}

/// What a run resolved before its first step: the data, the model's shape and the schedule,
/// checked against what is already in the run directory.
struct RunPlan {
    run: RunDir,
    ds: Dataset,
    shape: ModelShape,
    device: Device,
    acp: Vec<f32>,
    batch: usize,
    per_epoch: usize,
    total: usize,
    /// The checkpoint a resumed run continues from (none for a new run).
    resume_from: Option<PathBuf>,
}

impl RunPlan {
    /// Checks `--out` and the configuration against each other before any work: resume only
    /// a run, start only in a new, empty or earlier run directory (never over other files),
    /// never with another model, never back before the steps done.
    fn new(cfg: &Config, opts: &TrainOptions) -> Result<Self> {
        let run = RunDir(opts.out.clone());
        let tc = &cfg.train;
        if opts.resume {
            anyhow::ensure!(
                run.config().is_file(),
                "{}: no run to resume (no config.toml there); leave out --resume to start one",
                run.0.display()
            );
        } else if !run.config().is_file() {
            anyhow::ensure!(
                !holds_entries(&run.0)?,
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
        let (unet, encoder) =
            cfg.core_configs(ds.action_dim(), ds.low_dim_width, ds.frame_size())?;
        let shape = ModelShape {
            unet,
            encoder,
            n_obs: cfg.model.n_obs_steps as usize,
            decoder: cfg.decoder.clone(),
        };
        cfg.decoder
            .validate(shape.unet.dim(shape.unet.levels() - 1), shape.n_obs)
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
        let resume_from = existing.filter(|_| opts.resume);
        let done = match &resume_from {
            Some(dir) => checkpoint::steps_done(dir)?,
            None => 0,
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
                "--until {until}: it must lie after the {done} steps the run in {} has done and \
                 at most the {total} it is configured for",
                run.0.display()
            );
        }
        Ok(RunPlan {
            run,
            ds,
            shape,
            device,
            acp: alphas_cumprod(super::TRAIN_TIMESTEPS),
            batch,
            per_epoch,
            total,
            resume_from,
        })
    }

    /// Writes what the run resolved (config, core configurations, normalizers).
    fn write(&self, cfg: &Config) -> Result<()> {
        let run = &self.run;
        std::fs::create_dir_all(&run.0).with_context(|| format!("creating {}", run.0.display()))?;
        write_atomic(&run.config(), toml::to_string(cfg)?.as_bytes())?;
        let core = CoreConfigs {
            unet: self.shape.unet.clone(),
            encoder: self.shape.encoder.clone(),
            low_dim_layout: self.ds.low_dim_layout.clone(),
        };
        write_atomic(&run.core(), serde_json::to_string_pretty(&core)?.as_bytes())?;
        write_atomic(
            &run.normalizers(),
            serde_json::to_string_pretty(&self.ds.normalizers)?.as_bytes(),
        )
    }

    /// The model, optimizer, EMA and state the first step starts from: seeded for a new run,
    /// the checkpoint's for a resumed one; the run's provenance records the invocation.
    fn start(&self, cfg: &Config) -> Result<Loaded> {
        let tc = &cfg.train;
        let model = Crossway::seeded(self.shape.clone(), &self.device, tc.seed);
        let optimizer = tc.optimizer().init();
        let live = match &self.resume_from {
            Some(dir) => {
                let ck = checkpoint::load(dir, model, optimizer, &self.device)?;
                checkpoint::truncate_metrics(&self.run.metrics(), ck.state.step)?;
                ck
            }
            None => {
                let _ = std::fs::remove_file(self.run.metrics());
                let _ = std::fs::remove_file(self.run.provenance());
                Loaded {
                    ema: model.core.tensors.iter().map(|p| p.val().inner()).collect(),
                    model,
                    optimizer,
                    state: TrainState {
                        step: 0,
                        rng: SplitRng::new(tc.seed.wrapping_add(1)),
                        wall_s: 0.0,
                    },
                }
            }
        };
        provenance::record(
            &self.run.provenance(),
            provenance::Invocation::now(live.state.step, &tc.backend),
        )?;
        Ok(live)
    }

    /// The sums of the epoch a resumed run was stopped in, from its metrics.
    fn epoch_sums(&self, step: usize) -> Result<EpochSums> {
        let mut sums = EpochSums::default();
        if step > 0 && self.per_epoch > 0 {
            let current = step / self.per_epoch;
            for m in read_metrics(&self.run.metrics())? {
                if m.kind == "train" && m.epoch == current {
                    sums.add(&m);
                }
            }
        }
        Ok(sums)
    }

    /// How the batch thread draws the steps' batches.
    fn batches<'a>(&'a self, cfg: &Config) -> BatchPlan<'a> {
        BatchPlan {
            ds: &self.ds,
            seed: cfg.train.seed,
            batch: self.batch,
            per_epoch: self.per_epoch,
            crop: self
                .shape
                .encoder
                .image
                .as_ref()
                .map_or(0, |i| i.crop_size as usize),
            targets: cfg.decoder.targets(),
            shape: self.action_shape(),
            acp: &self.acp,
        }
    }

    fn action_shape(&self) -> [usize; 3] {
        let u = &self.shape.unet;
        [self.batch, u.horizon as usize, u.action_dim as usize]
    }
}

/// One optimizer step on a prepared batch: the losses, backward, gradient clipping, AdamW and
/// the EMA update. Takes the live state by value so that the optimizer updates the only
/// handle of each parameter. Returns it with the step's metrics.
fn step(
    mut live: Loaded,
    prep: Prepared,
    plan: &RunPlan,
    cfg: &Config,
    times: &mut LoopTimes,
) -> Result<(Loaded, Metric)> {
    let mut mark = Instant::now();
    let tc = &cfg.train;
    let state = &mut live.state;
    let epoch = state.step / plan.per_epoch;
    state.rng = prep.rng_after;
    let db = to_device(
        &prep.batch,
        &plan.shape,
        plan.ds.frame_size(),
        cfg.decoder.image_size,
        &plan.device,
    );
    let nb = prep.noised.to_tensors(plan.action_shape(), &plan.device);
    lap(&mut mark, &mut times.upload);
    let losses = live.model.losses(
        &db.inputs,
        nb.noisy,
        nb.steps,
        nb.noise,
        db.target_images,
        db.target_low_dim,
    );
    let scalar = |t: &Tensor<1>| t.clone().into_scalar::<f32>();
    let loss = scalar(&losses.total);
    anyhow::ensure!(
        loss.is_finite(),
        "loss became {loss} at step {}: lower train.lr or check the data",
        state.step
    );
    let mut m = Metric {
        step: state.step,
        epoch,
        kind: "train".into(),
        loss,
        diffusion: scalar(&losses.diffusion),
        recon_image: losses.recon_image.as_ref().map(scalar),
        recon_low_dim: losses.recon_low_dim.as_ref().map(scalar),
        lr: None,
        grad_norm: None,
    };
    lap(&mut mark, &mut times.forward);
    let grads = GradientsParams::from_grads(losses.total.backward(), &live.model);
    lap(&mut mark, &mut times.backward);
    let (grads, norm) = clip_global(&live.model, grads, tc.grad_clip);
    lap(&mut mark, &mut times.clip);
    let lr = learning_rate(tc.lr, state.step, tc.warmup_steps, plan.total);
    live.model = live.optimizer.step(lr, live.model, grads);
    lap(&mut mark, &mut times.optimizer);
    let decay = ema_decay(state.step, tc.ema_power, tc.ema_max);
    for (e, p) in live.ema.iter_mut().zip(&live.model.core.tensors) {
        *e = e.clone() * decay + p.val().inner() * (1.0 - decay);
    }
    lap(&mut mark, &mut times.ema);
    state.step += 1;
    m.lr = Some(lr);
    m.grad_norm = Some(norm);
    Ok((live, m))
}

/// Runs (or resumes) training.
pub fn train(cfg: &Config, opts: &TrainOptions) -> Result<TrainSummary> {
    let tc = &cfg.train;
    let plan = RunPlan::new(cfg, opts)?;
    plan.write(cfg)?;
    let mut live = plan.start(cfg)?;
    let (run, total, per_epoch) = (&plan.run, plan.total, plan.per_epoch);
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
    bar.set_position(live.state.step as u64);
    // A resumed run picks up the sums of the epoch it was stopped in.
    let mut epoch_sums = plan.epoch_sums(live.state.step)?;
    let (mut first, mut last, mut vals) = (None, Metric::default(), Vec::new());
    let mut clock = Instant::now();
    let mut times = LoopTimes::default();
    // Batches (crops, normalization, noise) are assembled on another thread, two steps ahead,
    // drawing from the run's generator in the order the serial loop did: the same run, with
    // the step's thread left to the model.
    let (tx, rx) = std::sync::mpsc::sync_channel::<Prepared>(2);
    let end = opts
        .stop_after
        .map_or(total, |s| s.clamp(live.state.step, total));
    let batches = plan.batches(cfg);
    let (start, start_rng) = (live.state.step, live.state.rng.clone());
    let live = std::thread::scope(|scope| -> Result<Loaded> {
        // The receiver is the loop's own, so that it is dropped when the loop returns, an
        // error included: the batch thread's next send then fails and it stops, where a
        // receiver outliving the scope would leave it blocked and the scope waiting on it.
        let rx = rx;
        let batcher = scope.spawn(move || {
            let (mut rng, mut order, mut busy) = (start_rng, None, Duration::ZERO);
            for step in start..end {
                let t = Instant::now();
                let prep = batches.prepare(step, &mut rng, &mut order);
                busy += t.elapsed();
                if tx.send(prep).is_err() {
                    break; // the training loop stopped early (an error)
                }
            }
            busy
        });
        while live.state.step < total {
            let mut mark = Instant::now();
            let Ok(prep) = rx.recv() else {
                anyhow::bail!("the batch thread stopped before step {}", live.state.step)
            };
            lap(&mut mark, &mut times.batch_wait);
            let m;
            (live, m) = step(live, prep, &plan, cfg, &mut times)?;
            mark = Instant::now();
            let (epoch, done) = (m.epoch, live.state.step);
            writeln!(metrics, "{}", serde_json::to_string(&m)?)?;
            epoch_sums.add(&m);
            bar.set_position(done as u64);
            bar.set_message(format!(
                "ep {epoch} loss {:.4} (eps {:.4}{}) lr {:.2e}",
                m.loss,
                m.diffusion,
                m.recon_image
                    .map_or(String::new(), |r| format!(", img {r:.4}")),
                m.lr.unwrap_or(0.0)
            ));
            first.get_or_insert_with(|| m.clone());
            last = m;
            let epoch_end = done % per_epoch == 0;
            if epoch_end {
                // The epoch's mean training losses.
                let e = std::mem::take(&mut epoch_sums).mean(done, epoch);
                writeln!(metrics, "{}", serde_json::to_string(&e)?)?;
            }
            lap(&mut mark, &mut times.metrics);
            // Validation after every epoch and after the last step (the figures show the end).
            if (epoch_end || done == total) && !plan.ds.val.is_empty() && tc.val_batches > 0 {
                let v = validate(&live.model, &plan, cfg, epoch, done)?;
                writeln!(metrics, "{}", serde_json::to_string(&v)?)?;
                vals.push(v);
                lap(&mut mark, &mut times.validation);
            }
            let stop = opts.stop_after == Some(done);
            if done % tc.checkpoint_every.max(1) == 0 || done == total || stop {
                metrics.flush()?;
                live.state.wall_s += clock.elapsed().as_secs_f64();
                clock = std::time::Instant::now();
                lap(&mut mark, &mut times.metrics);
                checkpoint::save(run, &live.model, &live.optimizer, &live.ema, &live.state)?;
                lap(&mut mark, &mut times.checkpoints);
                figures::loss_curves(&run.metrics(), &run.0.join("loss.png"))?;
                lap(&mut mark, &mut times.figures);
            }
            if stop {
                break;
            }
        }
        drop(rx);
        times.batch_prepare = batcher
            .join()
            .map_err(|_| anyhow::anyhow!("the batch thread panicked"))?;
        Ok(live)
    })?;
    bar.finish_and_clear();
    Ok(TrainSummary {
        steps: live.state.step,
        total,
        first: first.unwrap_or_else(|| last.clone()),
        last,
        val: vals,
        wall_s: live.state.wall_s,
        times,
    })
}

/// Validation losses on the held-out episodes (centre crops, fixed noise), and the
/// reconstruction grid of the first batch.
fn validate(
    model: &Crossway,
    plan: &RunPlan,
    cfg: &Config,
    epoch: usize,
    step: usize,
) -> Result<Metric> {
    let (ds, shape, acp, run) = (&plan.ds, &plan.shape, &plan.acp[..], &plan.run);
    let eval = model.valid();
    let dev = plan.device.clone().inner();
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
