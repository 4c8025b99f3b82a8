//! `crossway sample`: one action chunk from a model file, with its denoising trace.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use crossway_core::model_file::Model;
use crossway_core::policy::{Observation, Policy, PolicyUnet};
use crossway_core::rng::GaussianRng;
use crossway_core::sampler::{self, Observer, SamplerConfig, Step};
use crossway_core::schedule::SchedulerKind;
use serde::{Deserialize, Serialize};

use super::SchedulerArg;
use crossway_datasets::DataConfig;
use crossway_host_common::files::{parse_model, read_model, write_atomic};
use crossway_host_common::owned::ScratchBuf;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct CondFile {
    cond: Vec<f32>,
}

#[derive(Serialize)]
struct TraceStep {
    t: u32,
    sample: Vec<f32>,
    eps: Vec<f32>,
    prev: Vec<f32>,
}

#[derive(Serialize)]
struct Trace {
    scheduler: &'static str,
    steps: Vec<TraceStep>,
}

/// Where the policy input comes from.
enum Input<'a> {
    /// `{"cond": [...]}`: U-Net condition features (models without an encoder, or to bypass it).
    Cond(&'a Path),
    /// `{"low_dim": [[...], ...], "images": ["frame0.png", ...]}`, one entry per frame.
    Obs(&'a Path),
    /// The `n_obs` frames of a dataset (zarr or LeRobot) ending at `step` of `episode`.
    Dataset {
        data: DataConfig,
        episode: usize,
        step: usize,
    },
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ObsFile {
    low_dim: Vec<Vec<f32>>,
    #[serde(default)]
    images: Vec<std::path::PathBuf>,
}

/// Reads an observation (frames as u8 HWC, raw low-dim) for `policy`.
fn observation(
    input: &Input<'_>,
    n: usize,
    enc: &crossway_core::config::EncoderConfig,
) -> Result<(Vec<u8>, Vec<f32>)> {
    let d = enc.low_dim as usize;
    let side = enc.image.as_ref().map_or(0, |i| i.frame_size as usize);
    match *input {
        Input::Cond(_) => unreachable!("conditions bypass the encoder"),
        Input::Obs(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading {}", path.display()))?;
            let obs: ObsFile = serde_json::from_str(&text).with_context(|| {
                format!("parsing {} (expected {{\"low_dim\": [[..] per frame], \"images\": [png per frame]}})", path.display())
            })?;
            if obs.low_dim.len() != n || obs.low_dim.iter().any(|r| r.len() != d) {
                bail!(
                    "{}: \"low_dim\" must hold {n} frames of {d} values",
                    path.display()
                );
            }
            let mut frames = Vec::new();
            if side > 0 {
                if obs.images.len() != n {
                    bail!("{}: \"images\" must list {n} frames", path.display());
                }
                let base = path.parent().unwrap_or(Path::new("."));
                for p in &obs.images {
                    let p = base.join(p);
                    let img = image::open(&p)
                        .with_context(|| format!("reading image {}", p.display()))?
                        .to_rgb8();
                    if img.width() as usize != side || img.height() as usize != side {
                        bail!(
                            "{}: {}x{} pixels, the model's frames are {side}x{side}",
                            p.display(),
                            img.width(),
                            img.height()
                        );
                    }
                    frames.extend_from_slice(img.as_raw());
                }
            }
            Ok((frames, obs.low_dim.concat()))
        }
        Input::Dataset {
            ref data,
            episode,
            step,
        } => {
            let path = &data.path;
            let buf = data.load_buffer(side > 0)?;
            if episode >= buf.episodes() {
                bail!(
                    "{}: episode {episode} of {}",
                    path.display(),
                    buf.episodes()
                );
            }
            let rows = buf.episode(episode);
            if step >= rows.len() {
                bail!(
                    "{}: episode {episode} has {} steps, asked for step {step}",
                    path.display(),
                    rows.len()
                );
            }
            let (mut frames, mut low) = (Vec::new(), Vec::new());
            for j in 0..n {
                // Frames step-n+1 ..= step, the first repeated at the episode start.
                let r = rows.start + (step + j + 1).saturating_sub(n);
                let mut row = Vec::new();
                for (_, c) in &buf.low_dim {
                    row.extend_from_slice(c.row(r));
                }
                if row.len() < d {
                    let keys: Vec<&str> = buf.low_dim.iter().map(|(k, _)| k.as_str()).collect();
                    bail!(
                        "{}: the low-dim keys ({}) give {} values a frame, the model takes {d}; \
                         name its keys in its order with --low-dim-key (a Push-T keypoint \
                         model: --low-dim-key keypoint --low-dim-key state)",
                        path.display(),
                        keys.join(", "),
                        row.len()
                    );
                }
                low.extend_from_slice(&row[..d]);
                if let Some(img) = &buf.images {
                    frames.extend_from_slice(img.row(r));
                }
            }
            Ok((frames, low))
        }
    }
}

/// Sample an action sequence with the core for one observation (or condition vector).
#[derive(clap::Args)]
pub struct Args {
    /// The model file to run.
    #[arg(long)]
    model: PathBuf,
    /// JSON `{"cond": [f32, ...]}`: the U-Net's global condition without the step embedding.
    #[arg(long, group = "input")]
    cond: Option<PathBuf>,
    /// JSON `{"low_dim": [[..] per frame], "images": ["f0.png", "f1.png"]}` (raw units;
    /// image paths relative to the JSON file).
    #[arg(long, group = "input")]
    obs: Option<PathBuf>,
    /// A zarr replay buffer or LeRobot dataset to take the observation from (with --episode,
    /// --step).
    #[arg(long, group = "input")]
    dataset: Option<PathBuf>,
    /// Episode of --dataset.
    #[arg(long, default_value_t = 0)]
    episode: usize,
    /// The latest observation frame; earlier frames are taken before it.
    #[arg(long, default_value_t = 0)]
    step: usize,
    /// Image key of --dataset [default: img, or observation.image in a LeRobot dataset].
    #[arg(long)]
    image_key: Option<String>,
    /// Low-dim keys concatenated per row, cut to the model's low-dim width [default: state, or
    /// observation.state in a LeRobot dataset].
    #[arg(long = "low-dim-key")]
    low_dim_keys: Vec<String>,
    /// Denoising steps (1 to the model's training timesteps).
    #[arg(long, default_value_t = 10, value_parser = super::denoising_steps)]
    steps: u32,
    /// Sampler.
    #[arg(long, value_enum, default_value = "ddim")]
    scheduler: SchedulerArg,
    /// Seed of the initial noise and of DDPM's step noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Write every denoising step as JSON.
    #[arg(long)]
    trace: Option<PathBuf>,
}

pub fn run(a: Args) -> Result<()> {
    let input = match (&a.cond, &a.obs, &a.dataset) {
        (Some(c), _, _) => Input::Cond(c),
        (_, Some(o), _) => Input::Obs(o),
        (_, _, Some(d)) => {
            let data = DataConfig::pusht(
                d,
                a.image_key.clone(),
                a.low_dim_keys.clone(),
                "action".into(),
            );
            Input::Dataset {
                data,
                episode: a.episode,
                step: a.step,
            }
        }
        _ => bail!("give the policy input: --cond, --obs or --dataset"),
    };
    let sampling = Sampling {
        steps: a.steps,
        scheduler: a.scheduler,
        seed: a.seed,
        trace: a.trace.as_deref(),
    };
    sample(&a.model, input, sampling)
}

/// How the chunk is sampled, and where its trace goes.
#[derive(Clone, Copy)]
struct Sampling<'a> {
    steps: u32,
    scheduler: SchedulerArg,
    seed: u64,
    trace: Option<&'a Path>,
}

fn sample(model_path: &Path, input: Input<'_>, s: Sampling<'_>) -> Result<()> {
    let bytes = read_model(model_path)?;
    let model = parse_model(model_path, &bytes)?;
    let cond_path = match input {
        Input::Cond(p) => p,
        _ => {
            let no_encoder = || {
                format!(
                    "{}: observations need a model with an encoder (use --cond)",
                    model_path.display()
                )
            };
            let policy = Policy::new(&model).with_context(no_encoder)?;
            let (frames, low) = observation(&input, policy.n_obs(), policy.encoder().config())?;
            return sample_policy(&model, &policy, &frames, &low, s);
        }
    };
    let text = std::fs::read_to_string(cond_path)
        .with_context(|| format!("reading {}", cond_path.display()))?;
    let cond: CondFile = serde_json::from_str(&text).with_context(|| {
        format!(
            "parsing {} (expected {{\"cond\": [numbers]}})",
            cond_path.display()
        )
    })?;
    let u = &model.header().unet;
    if cond.cond.len() != u.global_cond_dim as usize {
        bail!(
            "{}: \"cond\" has {} values, the model's global_cond_dim is {}",
            cond_path.display(),
            cond.cond.len(),
            u.global_cond_dim
        );
    }
    if let Some(i) = cond.cond.iter().position(|v| !v.is_finite()) {
        bail!("{}: \"cond\"[{i}] is not finite", cond_path.display());
    }
    let unet = PolicyUnet::new(&model)?;
    let schedule = model.schedule()?;
    let (kind, name) = kind_of(s.scheduler);
    let mut actions = vec![0.0; u.action_len()];
    let mut scratch = ScratchBuf::new(unet.sample_scratch_len());
    let mut trace = Trace {
        scheduler: name,
        steps: Vec::new(),
    };
    let cfg = SamplerConfig {
        kind,
        steps: s.steps,
    };
    let mut rng = GaussianRng::new(s.seed);
    let mut recorder = Recorder(s.trace.is_some().then_some(&mut trace));
    let run = sampler::Sampling {
        schedule: &schedule,
        config: cfg,
        noise: &mut rng,
        observer: &mut recorder,
    };
    unet.sample(run, &cond.cond, &mut actions, scratch.get())?;
    let mut unnorm = actions.clone();
    model.action_normalizer().unnormalize(&mut unnorm);
    report(&model, s, &actions, &unnorm, &trace)
}

fn kind_of(s: SchedulerArg) -> (SchedulerKind, &'static str) {
    match s {
        SchedulerArg::Ddim => (SchedulerKind::Ddim, "ddim"),
        SchedulerArg::Ddpm => (SchedulerKind::Ddpm, "ddpm"),
    }
}

/// Records denoising steps when tracing.
struct Recorder<'t>(Option<&'t mut Trace>);

impl Observer for Recorder<'_> {
    fn on_step(&mut self, s: Step<'_>) {
        if let Some(t) = self.0.as_deref_mut() {
            t.steps.push(TraceStep {
                t: s.t,
                sample: s.sample.to_vec(),
                eps: s.eps.to_vec(),
                prev: s.prev.to_vec(),
            });
        }
    }
}

fn sample_policy(
    model: &Model<'_>,
    policy: &Policy<'_>,
    frames: &[u8],
    low: &[f32],
    s: Sampling<'_>,
) -> Result<()> {
    if let Some(i) = low.iter().position(|v| !v.is_finite()) {
        bail!("low-dim observation value {i} is not finite");
    }
    let (kind, name) = kind_of(s.scheduler);
    let n = model.header().unet.action_len();
    let mut unnorm = vec![0.0; n];
    let mut trace = Trace {
        scheduler: name,
        steps: Vec::new(),
    };
    let mut recorder = Recorder(s.trace.is_some().then_some(&mut trace));
    let obs = Observation {
        frames,
        low_dim: low,
    };
    let sampler = SamplerConfig {
        kind,
        steps: s.steps,
    };
    let mut rng = GaussianRng::new(s.seed);
    let mut scratch = ScratchBuf::new(policy.scratch_len());
    policy.act(
        &obs,
        sampler,
        &mut rng,
        &mut recorder,
        &mut unnorm,
        scratch.get(),
    )?;
    let mut actions = unnorm.clone();
    let norm = model.action_normalizer();
    norm.normalize(&mut actions);
    report(model, s, &actions, &unnorm, &trace)
}

fn report(
    model: &Model<'_>,
    s: Sampling<'_>,
    actions: &[f32],
    unnorm: &[f32],
    trace: &Trace,
) -> Result<()> {
    let (name, steps, seed, trace_path) = (kind_of(s.scheduler).1, s.steps, s.seed, s.trace);
    let u = &model.header().unet;
    let a = u.action_dim as usize;
    let mut out = String::new();
    writeln!(
        out,
        "{name} with {steps} steps, seed {seed}: {} actions of {a} values",
        u.horizon
    )?;
    writeln!(out, "{:>4}  {:<32}  unnormalized", "step", "normalized")?;
    for (i, (r, q)) in actions.chunks(a).zip(unnorm.chunks(a)).enumerate() {
        let f = |v: &[f32]| {
            v.iter()
                .map(|x| format!("{x:9.4}"))
                .collect::<Vec<_>>()
                .join(" ")
        };
        writeln!(out, "{i:>4}  {:<32}  {}", f(r), f(q))?;
    }
    if let Some(p) = trace_path {
        let json = serde_json::to_vec(trace)?;
        write_atomic(p, &json)?;
        writeln!(
            out,
            "trace of {} steps written to {}",
            trace.steps.len(),
            p.display()
        )?;
    }
    super::emit(&out)
}
