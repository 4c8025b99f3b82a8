//! `crossway bench`: inference, training-step and simulator throughput on this host.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::ValueEnum;
use crossway_core::config::{PolicyConfig, ScheduleConfig, UnetConfig};
use crossway_core::model_file::Model;
use crossway_core::rng::{GaussianRng, NoiseSource};
use crossway_core::sampler::{sample, sampler_scratch_len, SamplerConfig, Sampling};
use crossway_core::schedule::SchedulerKind;

use crossway_host_common::files::{parse_model, read_model};
use crossway_host_common::model_io::{encode, random_tensors};

mod whole_run;
use whole_run::{measure_whole_run, print_whole_run, whole_run_data, WholeRun};

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Preset {
    /// down_dims 32, 64, 128: a microcontroller-sized U-Net.
    Edge,
    /// The reference Push-T image U-Net: down_dims 512, 1024, 2048 (about 252 M parameters).
    Pusht,
    All,
}

/// A U-Net configuration by preset name.
pub fn preset_config(p: Preset) -> UnetConfig {
    let dims: &[u32] = match p {
        Preset::Edge => &[32, 64, 128],
        _ => &[512, 1024, 2048],
    };
    UnetConfig {
        action_dim: 2,
        horizon: 16,
        down_dims: heapless::Vec::from_slice(dims).unwrap(),
        kernel_size: 5,
        n_groups: 8,
        step_embed_dim: if p == Preset::Edge { 64 } else { 128 },
        // Two frames of (agent_pos 2 + 64 image features), as the reference Push-T encoder.
        global_cond_dim: 132,
        film_scale: true,
    }
}

/// Median wall time of `f` over at least 3 runs and about `budget`.
fn measure(budget: Duration, mut f: impl FnMut() -> Result<()>) -> Result<(Duration, usize)> {
    f()?; // warm-up
    let mut times = Vec::new();
    let start = Instant::now();
    while times.len() < 3 || start.elapsed() < budget {
        let t = Instant::now();
        f()?;
        times.push(t.elapsed());
    }
    times.sort();
    Ok((times[times.len() / 2], times.len()))
}

/// Median forward and DDIM-sample times of one model.
struct Timings {
    forward: Duration,
    sample: Duration,
}

fn bench_model(label: &str, model: &Model<'_>, seconds: f64, steps: u32) -> Result<Timings> {
    let unet = model.unet()?;
    let schedule = model.schedule()?;
    // Before the forward is timed: a step count the schedule cannot take.
    schedule.timesteps(steps)?;
    let u = model.header().unet.clone();
    let n = u.action_len();
    let mut rng = GaussianRng::new(1);
    let mut x = vec![0.0; n];
    let mut cond = vec![0.0; u.global_cond_dim as usize];
    rng.fill_gaussian(&mut x);
    rng.fill_gaussian(&mut cond);
    let mut eps = vec![0.0; n];
    let mut net = vec![0.0; unet.scratch_len()];
    let budget = Duration::from_secs_f64(seconds);
    let (fwd, runs) = measure(budget, || {
        Ok(unet.forward(&x, 50, &cond, &mut eps, &mut net)?)
    })?;
    let macs = u.macs() as f64;
    println!(
        "{label:<8} params {:>11}  MACs/step {:>13}  forward {:>10.3} ms  {:>7.2} GMAC/s  ({runs} runs)",
        crossway_core::params::unet_param_count(&u),
        u.macs(),
        fwd.as_secs_f64() * 1e3,
        macs / fwd.as_secs_f64() / 1e9
    );
    let mut actions = vec![0.0; n];
    let mut scratch = vec![0.0; sampler_scratch_len(n)];
    let cfg = SamplerConfig {
        kind: SchedulerKind::Ddim,
        steps,
    };
    let (s, runs) = measure(budget, || {
        let mut noise = GaussianRng::new(2);
        Ok(sample(
            &unet,
            Sampling {
                schedule: &schedule,
                config: cfg,
                noise: &mut noise,
                observer: &mut (),
            },
            &cond,
            &mut actions,
            &mut scratch,
            &mut net[..],
        )?)
    })?;
    println!(
        "{label:<8} DDIM-{steps} sample {:>10.3} ms  {:>7.2} GMAC/s  ({runs} runs)",
        s.as_secs_f64() * 1e3,
        macs * steps as f64 / s.as_secs_f64() / 1e9
    );
    if let Some(img) = model
        .header()
        .encoder
        .as_ref()
        .and_then(|e| e.image.clone())
    {
        let policy = crossway_core::policy::Policy::new(model)?;
        let frames: Vec<u8> = (0..policy.n_obs() * policy.frame_len())
            .map(|i| (i % 251) as u8)
            .collect();
        let low = vec![0.0f32; policy.n_obs() * policy.encoder().config().low_dim as usize];
        let mut cond = vec![0.0; policy.cond_len()];
        let mut scratch = crossway_host_common::owned::ScratchBuf::new(policy.scratch_len());
        let obs = crossway_core::policy::Observation {
            frames: &frames,
            low_dim: &low,
        };
        let (e, runs) = measure(budget, || {
            Ok(policy.encode(&obs, &mut cond, scratch.get())?)
        })?;
        let per_frame = e.as_secs_f64() / policy.n_obs() as f64;
        println!(
            "{label:<8} encoder {:>10.3} ms/frame  {:>7.2} GMAC/s  ({} MACs/frame, {runs} runs)",
            per_frame * 1e3,
            img.macs() as f64 / per_frame / 1e9,
            img.macs()
        );
    }
    Ok(Timings {
        forward: fwd,
        sample: s,
    })
}

/// The environment variable naming a Python with torch (or a `--json` result file of
/// `tests/golden/bench_unet_torch.py`) for the PyTorch comparison of the edge preset.
const TORCH_ENV: &str = "CROSSWAY_BENCH_TORCH";

/// Runs `tests/golden/<script>` with the Python `python` and `args` (inheriting this
/// process's CPU affinity) and parses the last JSON object it prints.
fn run_torch_script(python: &str, script: &str, args: &[String]) -> Result<serde_json::Value> {
    use anyhow::Context;
    let script = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../tests/golden")
        .join(script);
    let out = std::process::Command::new(python)
        .arg(&script)
        .args(args)
        .output()
        .with_context(|| format!("running {python} {}", script.display()))?;
    anyhow::ensure!(
        out.status.success(),
        "{} failed: {}",
        script.display(),
        String::from_utf8_lossy(&out.stderr).trim()
    );
    parse_torch_json(&String::from_utf8(out.stdout)?)
}

/// The last JSON object line of a PyTorch script's output.
fn parse_torch_json(text: &str) -> Result<serde_json::Value> {
    use anyhow::Context;
    let line = text.lines().rev().find(|l| l.trim_start().starts_with('{'));
    serde_json::from_str(line.context("no JSON object in the PyTorch result")?)
        .context("parsing the PyTorch result")
}

/// PyTorch eager's figures for the edge U-Net: read from a JSON file, or measured now by
/// running the script with the named Python.
fn torch_figures(spec: &str, seconds: f64, steps: u32) -> Result<serde_json::Value> {
    use anyhow::Context;
    if spec.ends_with(".json") {
        let text = std::fs::read_to_string(spec).with_context(|| format!("reading {spec}"))?;
        return parse_torch_json(&text);
    }
    let args = [
        "--json",
        "--seconds",
        &seconds.to_string(),
        "--steps",
        &steps.to_string(),
    ];
    run_torch_script(spec, "bench_unet_torch.py", &args.map(String::from))
}

/// Prints PyTorch eager's forward and sample times beside ours, with the ratios.
fn compare_with_torch(ours: &Timings, spec: &str, seconds: f64, steps: u32) -> Result<()> {
    let t = torch_figures(spec, seconds, steps)?;
    let num = |k: &str| {
        t[k].as_f64()
            .ok_or_else(|| anyhow::anyhow!("the PyTorch result has no number `{k}`"))
    };
    let (fwd, smp) = (num("forward_ms")?, num("sample_ms")?);
    let torch_steps = t["steps"].as_u64().unwrap_or(0);
    println!(
        "torch    pytorch eager {} ({} thread{}, {} params): forward {:>10.3} ms, DDIM-{torch_steps} sample {:>10.3} ms",
        t["torch"].as_str().unwrap_or("?"),
        t["threads"],
        if t["threads"] == 1 { "" } else { "s" },
        t["params"],
        fwd,
        smp
    );
    let ms = |d: Duration| d.as_secs_f64() * 1e3;
    println!(
        "ratio    pytorch / crossway: forward {:.2}x, DDIM-{steps} sample {:.2}x (above 1: crossway is faster)",
        fwd / ms(ours.forward),
        smp / ms(ours.sample)
    );
    if torch_steps != steps as u64 {
        println!("         (note: PyTorch's sample ran {torch_steps} steps, ours {steps})");
    }
    Ok(())
}

/// Benchmark one U-Net forward and one DDIM sample on this host (or training steps, or the
/// Push-T simulator).
#[derive(clap::Args)]
pub struct Args {
    /// Configurations to run.
    #[arg(long, value_enum, default_value = "all")]
    preset: Preset,
    /// A model file to benchmark instead of a preset.
    #[arg(long, conflicts_with = "preset")]
    model: Option<PathBuf>,
    /// Seconds to spend measuring each case (at least 3 runs; above 0, at most 3600).
    #[arg(long, default_value_t = 2.0, value_parser = bench_seconds)]
    seconds: f64,
    /// DDIM steps of the sampling benchmark (1 to the model's training timesteps).
    #[arg(long, default_value_t = 10, value_parser = super::denoising_steps)]
    steps: u32,
    /// Benchmark training steps of a preset (edge, lowdim, paper) instead of inference.
    #[arg(long)]
    train: Option<String>,
    /// Backends for --train: flex, ndarray, both, or a GPU's (wgpu, cuda) in a build with
    /// that feature (docs/gpu.md).
    #[arg(long, default_value = "both")]
    backend: String,
    /// Batch size for --train (1 to 4096).
    #[arg(long, default_value_t = 64, value_parser = super::in_range::<1, 4096>)]
    batch: usize,
    /// Decoder designs for --train: the preset's, baseline, a, b, c, d, or a comma list.
    #[arg(long, default_value = "preset")]
    design: String,
    /// A `key=value` override of the --train preset, repeated for several (as `train
    /// --set`: `--set decoder.image_size=32`), to time a configuration of one's own
    /// (PyTorch, with CROSSWAY_BENCH_TORCH, is timed beside `decoder.image_size` alone).
    #[arg(long = "set", value_name = "KEY=VALUE", requires = "train")]
    overrides: Vec<String>,
    /// With --train: also time whole `crossway train` runs (the loop around the step
    /// included), as (run of 20 + N steps - run of 20 steps) / N, beside the bare step.
    #[arg(long, requires = "train")]
    whole_run: bool,
    /// With --train: before timing, one step on each backend and on flex from the same
    /// parameters, synthetic batch, noise and timesteps; the losses and gradients must agree
    /// within 1e-4 relative (a GPU backend's check against the CPU).
    #[arg(long, requires = "train")]
    check_step: bool,
    /// Steps N the whole-run measurement spans (1 to 100000).
    #[arg(long, default_value_t = 100, value_parser = super::in_range::<1, 100000>, requires = "whole_run")]
    measure_steps: usize,
    /// The replay buffer the whole runs train on (default: 200 expert demonstrations,
    /// generated first).
    #[arg(long, requires = "whole_run")]
    data: Option<PathBuf>,
    /// Benchmark the Push-T simulator, renderer and expert instead.
    #[arg(long)]
    pusht: bool,
    /// Time loading these datasets as training loads them (a zarr replay buffer, or a LeRobot
    /// dataset with its camera videos decoded), with their Push-T keys; repeat to compare.
    #[arg(long = "dataset", conflicts_with_all = ["train", "pusht", "model"])]
    datasets: Vec<PathBuf>,
}

fn bench_seconds(s: &str) -> Result<f64, String> {
    let v: f64 = s
        .parse()
        .map_err(|e| format!("{s:?} is not a number ({e})"))?;
    if v > 0.0 && v <= 3600.0 {
        Ok(v)
    } else {
        Err(format!("{s} is outside (0, 3600]"))
    }
}

pub fn run(a: Args) -> Result<()> {
    if a.pusht {
        return pusht(a.seconds);
    }
    if !a.datasets.is_empty() {
        return dataset_loads(&a.datasets, a.seconds);
    }
    let Some(preset) = &a.train else {
        return inference(a.preset, a.model.as_deref(), a.seconds, a.steps);
    };
    let backends: Vec<&str> = match a.backend.as_str() {
        "both" => vec!["flex", "ndarray"],
        b => vec![b],
    };
    // The whole-run mode's scratch directory and the demonstrations it trains on, together.
    let whole = if a.whole_run {
        let dir = whole_run::scratch_dir()?;
        let data = whole_run_data(a.data.as_deref(), dir.path())?;
        Some((dir, data))
    } else {
        None
    };
    for d in a.design.split(',') {
        for b in &backends {
            let t = TrainCase {
                preset,
                overrides: &a.overrides,
                backend: b,
                design: d.trim(),
                batch: a.batch,
            };
            if a.check_step {
                check_step(&t)?;
            }
            let (cfg, bare_s, torch_s) = train_throughput(&t, a.seconds)?;
            if let Some((scratch, data)) = &whole {
                let mut cfg = cfg;
                cfg.data.path = data.clone();
                cfg.train.batch_size = a.batch;
                let w = WholeRun {
                    cfg,
                    measured: a.measure_steps,
                    scratch: scratch.path(),
                };
                let label = format!("{preset:<6} {:<8} {b:<8} batch {:>3}", t.design, a.batch);
                print_whole_run(&label, &measure_whole_run(&w)?, bare_s, torch_s);
            }
        }
    }
    if let Some((dir, _)) = whole {
        let path = dir.path().to_path_buf();
        dir.close()
            .with_context(|| format!("removing the benchmark's {}", path.display()))?;
    }
    Ok(())
}

/// The training configuration a training benchmark times.
struct TrainCase<'a> {
    preset: &'a str,
    overrides: &'a [String],
    backend: &'a str,
    design: &'a str,
    batch: usize,
}

fn inference(preset: Preset, model: Option<&Path>, seconds: f64, steps: u32) -> Result<()> {
    println!(
        "crossway bench: f32 core on this host ({} {}), single thread, release build expected",
        std::env::consts::ARCH,
        std::env::consts::OS
    );
    if let Some(p) = model {
        let bytes = read_model(p)?;
        bench_model(
            &p.display().to_string(),
            &parse_model(p, &bytes)?,
            seconds,
            steps,
        )?;
        return Ok(());
    }
    let torch = std::env::var(TORCH_ENV).ok().filter(|v| !v.is_empty());
    let presets = match preset {
        Preset::All => vec![Preset::Edge, Preset::Pusht],
        p => vec![p],
    };
    for p in presets {
        let cfg = preset_config(p);
        let tensors = random_tensors(&cfg, 0);
        let bytes = encode(
            &cfg,
            &ScheduleConfig::default(),
            &PolicyConfig::default(),
            &tensors,
        )?;
        drop(tensors);
        let label = format!("{p:?}").to_lowercase();
        let ours = bench_model(&label, &Model::parse(&bytes)?, seconds, steps)?;
        if p == Preset::Edge {
            match &torch {
                Some(spec) => compare_with_torch(&ours, spec, seconds, steps)?,
                None => println!(
                    "         (set {TORCH_ENV} to a Python with torch to time PyTorch eager on the same U-Net: tests/golden/bench_unet_torch.py)"
                ),
            }
        }
    }
    Ok(())
}

/// The configuration and model shape of a training benchmark case: the preset with the
/// overrides and design applied, on the synthetic batches' sizes (96x96 frames, 2-D actions,
/// agent_pos, or 20 values of low-dim state).
fn case_model(
    case: &TrainCase<'_>,
) -> Result<(
    crossway_train::train::Config,
    crossway_train::model::ModelShape,
)> {
    let mut layers = vec![format!("preset={:?}", case.preset)];
    layers.extend(case.overrides.iter().cloned());
    let mut cfg = crossway_train::train::Config::load(None, &layers)?;
    cfg.train.backend = case.backend.into();
    if case.design != "preset" {
        cfg.decoder.design = serde_json::from_value(serde_json::Value::String(case.design.into()))
            .map_err(|_| {
                anyhow::anyhow!(
                    "--design {:?}: expected preset, baseline, a, b, c or d",
                    case.design
                )
            })?;
    }
    let frame = if cfg.model.trunk == "none" { 0 } else { 96 };
    let low = if cfg.data.image_key.is_none() { 20 } else { 2 };
    let (unet, encoder) = cfg.core_configs(2, low, frame)?;
    let shape = crossway_train::model::ModelShape {
        unet,
        encoder,
        n_obs: cfg.model.n_obs_steps as usize,
        decoder: cfg.decoder.clone(),
    };
    Ok((cfg, shape))
}

/// One training step of the case on its backend and on flex from the same seeded parameters,
/// synthetic batch, noise and timesteps: the losses and the largest gradient difference,
/// an error above 1e-4 relative (docs/gpu.md).
fn check_step(case: &TrainCase<'_>) -> Result<()> {
    use crossway_train::train::compare::{compare, step_on, StepInputs};
    let (cfg, shape) = case_model(case)?;
    let frame = if shape.encoder.image.is_some() { 96 } else { 0 };
    let inputs = StepInputs::synthetic(&shape, case.batch, frame, 0);
    let device = crossway_train::train::device_of(case.backend)?.autodiff();
    let flex = burn::tensor::Device::flex().autodiff();
    let theirs = step_on(&shape, &inputs, 0, &device)?;
    let cpu = step_on(&shape, &inputs, 0, &flex)?;
    let c = compare(&cpu, &theirs)?;
    println!(
        "check {:<6} {:<8} {} against flex, batch {}:\n{}",
        case.preset,
        format!("{:?}", cfg.decoder.design).to_lowercase(),
        case.backend,
        case.batch,
        c.report()
    );
    c.within(1e-4)
        .with_context(|| format!("backend {}: the step differs from flex's", case.backend))
}

/// Seconds per optimizer step (forward, backward, AdamW) of a training preset, with
/// `overrides` (`key=value`, as `train --set`), on `backend`, on synthetic batches of the
/// preset's shapes (96x96 frames, 2-D actions, agent_pos).
/// Returns the configuration, our seconds per step and PyTorch's (when measured).
fn train_throughput(
    case: &TrainCase<'_>,
    seconds: f64,
) -> Result<(crossway_train::train::Config, f64, Option<f64>)> {
    let TrainCase {
        preset,
        overrides,
        backend,
        batch,
        ..
    } = *case;
    use burn::optim::GradientsParams;
    use burn::tensor::{Distribution, Tensor};

    use crossway_train::model::{Crossway, Inputs};

    let (cfg, shape) = case_model(case)?;
    let design = format!("{:?}", cfg.decoder.design).to_lowercase();
    let (unet, encoder) = (&shape.unet, &shape.encoder);
    let low = encoder.low_dim as usize;
    let device = crossway_train::train::device_of(backend)?.autodiff();
    if let Some(gpu) = crossway_train::train::device::accelerator(backend) {
        println!("device {backend}: {gpu}");
    }
    let mut model = Crossway::seeded(shape.clone(), &device, 0);
    let tc = &cfg.train;
    let mut opt = tc.optimizer().init();
    let n = batch * shape.n_obs;
    let crop = encoder.image.as_ref().map_or(0, |i| i.crop_size as usize);
    let (t, a) = (unet.horizon as usize, unet.action_dim as usize);
    let r = cfg.decoder.image_size;
    let d = Distribution::Normal(0.0, 0.5);
    let inputs = Inputs {
        images: (crop > 0).then(|| Tensor::<4>::random([n, 3, crop, crop], d, &device)),
        low_dim: (low > 0).then(|| Tensor::<2>::random([n, low], d, &device)),
    };
    let targets = (crop > 0).then(|| Tensor::<4>::random([n, 3, r, r], d, &device));
    let target_low = Tensor::<2>::random([n, low], d, &device);
    let noisy = Tensor::<3>::random([batch, t, a], d, &device);
    let noise = Tensor::<3>::random([batch, t, a], d, &device);
    let steps = Tensor::<1>::random([batch], Distribution::Uniform(0.0, 99.0), &device);
    let mut step = || -> Result<()> {
        let l = model.losses(
            &inputs,
            noisy.clone(),
            steps.clone(),
            noise.clone(),
            targets.clone(),
            Some(target_low.clone()),
        );
        let grads = GradientsParams::from_grads(l.total.backward(), &model);
        let (grads, _) = crossway_train::train::clip_global(&model, grads, tc.grad_clip);
        model = opt.step(tc.lr, model.clone(), grads);
        // A GPU queues the step: the time is the step's once the device has run it.
        device
            .sync()
            .map_err(|e| anyhow::anyhow!("backend {backend}: the step failed on the device: {e:?}"))
    };
    if !crossway_train::train::device::is_cpu(backend) {
        // Kernel compilation and autotuning happen in the first steps of each shape.
        for _ in 0..2 {
            step()?;
        }
    }
    let (dt, runs) = measure(Duration::from_secs_f64(seconds), &mut step)?;
    println!(
        "train {preset:<6} {design:<8} {backend:<8} batch {batch:>3}: {:>8.3} s/step  {:>7.1} samples/s  ({runs} steps; {} trainable values)",
        dt.as_secs_f64(),
        batch as f64 / dt.as_secs_f64(),
        model.core.specs.iter().map(|s| s.shape.iter().product::<usize>()).sum::<usize>()
    );
    if !overrides.is_empty() {
        println!("      with {}", overrides.join(", "));
    }
    // The PyTorch script builds the preset with a decoder of the given side, nothing else
    // changed: no comparison of another configuration.
    let torch_comparable = overrides
        .iter()
        .all(|o| o.split_once('=').map(|(k, _)| k.trim()) == Some("decoder.image_size"));
    let torch_s = match (std::env::var(TORCH_ENV), preset, torch_comparable) {
        (Ok(spec), "edge", true) => Some(compare_train_with_torch(
            dt.as_secs_f64(),
            &spec,
            &design,
            batch,
            r,
            seconds,
        )?),
        _ => None,
    };
    Ok((cfg, dt.as_secs_f64(), torch_s))
}

/// Runs `tests/golden/bench_train_torch.py` (the same model, batch and step in PyTorch eager,
/// with torch's own thread count) and prints its step time beside ours.
fn compare_train_with_torch(
    ours_s: f64,
    python: &str,
    design: &str,
    batch: usize,
    image_size: usize,
    seconds: f64,
) -> Result<f64> {
    let args = [
        "--json",
        "--design",
        design,
        "--batch",
        &batch.to_string(),
        "--image-size",
        &image_size.to_string(),
        "--seconds",
        &seconds.to_string(),
    ];
    let t = run_torch_script(python, "bench_train_torch.py", &args.map(String::from))?;
    let torch_s = t["step_s"]
        .as_f64()
        .context("the PyTorch result has no number `step_s`")?;
    println!(
        "torch edge   {design:<8} pytorch {} ({} threads) batch {batch:>3}: {torch_s:>8.3} s/step  {:>7.1} samples/s",
        t["torch"].as_str().unwrap_or("?"),
        t["threads"],
        batch as f64 / torch_s
    );
    println!(
        "ratio        {design:<8} pytorch / crossway: {:.2}x (above 1: crossway is faster)",
        torch_s / ours_s
    );
    Ok(torch_s)
}

/// Median wall time of loading each dataset whole, as `crossway train` does before its first
/// step: the zarr's chunks decompressed, or the LeRobot dataset's Parquet rows read and its
/// videos decoded.
fn dataset_loads(paths: &[PathBuf], seconds: f64) -> Result<()> {
    use crossway_datasets::{DataConfig, DataFormat};
    println!(
        "crossway bench --dataset on this host ({} {}, {} threads available)",
        std::env::consts::ARCH,
        std::env::consts::OS,
        std::thread::available_parallelism().map_or(1, |n| n.get())
    );
    for path in paths {
        let format = DataFormat::Auto.resolve(path);
        let cfg = DataConfig::pusht(path, None, Vec::new(), "action".into());
        let mut shape = (0, 0, 0);
        let (t, runs) = measure(Duration::from_secs_f64(seconds), || {
            let b = cfg.load_buffer(true)?;
            let side = b.images.as_ref().map_or(0, |c| c.row_shape[0]);
            shape = (b.episodes(), b.action.rows(), side);
            Ok(())
        })?;
        let (episodes, rows, side) = shape;
        println!(
            "  {:<8} {}: {episodes} episodes, {rows} frames {side}x{side}: load {:.3} s \
             (median of {runs}), {:.0} frames/s",
            format!("{format:?}").to_lowercase(),
            path.display(),
            t.as_secs_f64(),
            rows as f64 / t.as_secs_f64()
        );
    }
    Ok(())
}

/// The Push-T simulator, renderer and expert on this host: one action (10 physics sub-steps)
/// replayed along an expert episode (contacts most of the time), one 96x96 observation, one
/// expert decision.
fn pusht(seconds: f64) -> Result<()> {
    use crossway_pusht::{expert::Expert, pusht::PushT, render::render_observation_with_contacts};
    let budget = Duration::from_secs_f64(seconds);
    let seed = 100000;
    let mut env = PushT::from_seed(seed);
    let mut expert = Expert::new(seed as u64);
    let (mut actions, mut contacts) = (Vec::new(), 0);
    while env.steps < 300 {
        let a = expert.act(&env);
        let info = env.step(a);
        actions.push(a);
        contacts += usize::from(info.contact_points > 0);
        if info.success {
            break;
        }
    }
    let (t, runs) = measure(budget, || {
        let mut e = PushT::from_seed(seed);
        for a in &actions {
            e.step(*a);
        }
        Ok(())
    })?;
    println!(
        "crossway bench --pusht on this host ({} {}), single thread",
        std::env::consts::ARCH,
        std::env::consts::OS
    );
    println!(
        "step (10 sub-steps)   {:>9.2} us  (expert episode of seed {seed}: {} actions, {contacts} with contact; {runs} runs)",
        t.as_secs_f64() * 1e6 / actions.len() as f64,
        actions.len()
    );
    let (t, runs) = measure(budget, || {
        std::hint::black_box(render_observation_with_contacts(
            env.agent(),
            &env.block(),
            &env.contact_segments(),
            96,
        ));
        Ok(())
    })?;
    println!(
        "observation 96x96     {:>9.2} ms  ({runs} runs)",
        t.as_secs_f64() * 1e3
    );
    let start = PushT::from_seed(seed);
    let (t, runs) = measure(budget, || {
        std::hint::black_box(Expert::new(1).act(&start));
        Ok(())
    })?;
    println!(
        "expert decision       {:>9.2} ms  ({runs} runs)",
        t.as_secs_f64() * 1e3
    );
    Ok(())
}
