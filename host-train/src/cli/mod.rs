//! The `crossway` command line.

mod bench;
mod inspect;
mod pusht;
mod sample;

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Result;
use clap::{Parser, Subcommand, ValueEnum};

#[derive(Parser)]
#[command(
    name = "crossway",
    version,
    about = "Crossway Diffusion policies: host tools"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum SchedulerArg {
    Ddim,
    Ddpm,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum QuantizeArg {
    Int8,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum NamingArg {
    DiffusionPolicy,
    Lerobot,
}

#[derive(Subcommand)]
enum Command {
    /// The whole job on the built-in Push-T task, sized for a 2-core CPU (under 30 minutes):
    /// expert demonstrations, the edge preset trained with Crossway Design A, f32 and int8
    /// exports evaluated in closed loop, score vs denoising steps, the int8 firmware under
    /// QEMU (Cortex-M7 and M4), and OUT/report.md. Rerun to continue after an interruption.
    Quickstart {
        /// Directory of every stage's output and report.md (rerun with it to continue).
        #[arg(long, default_value = "target/quickstart")]
        out: PathBuf,
        /// Expert demonstrations to record (1 to 100000).
        #[arg(long, default_value_t = crate::pipeline::quickstart::DEFAULT_DEMOS,
              value_parser = in_range::<1, 100_000>)]
        demos: usize,
        /// Training steps (batch --batch; 1 to 10^8).
        #[arg(long, default_value_t = crate::pipeline::quickstart::DEFAULT_TRAIN_STEPS,
              value_parser = in_range::<1, 100_000_000>)]
        steps: usize,
        /// Training batch size (1 to 4096).
        #[arg(long, default_value_t = 64, value_parser = in_range::<1, 4096>)]
        batch: usize,
        /// Closed-loop episodes for each of f32 and int8 (1 to 100000).
        #[arg(long, default_value_t = 50, value_parser = in_range::<1, 100_000>)]
        episodes: usize,
        /// Episodes per point of the DDIM-steps sweep (1 to 100000).
        #[arg(long, default_value_t = 20, value_parser = in_range::<1, 100_000>)]
        sweep_episodes: usize,
        /// Training windows to calibrate int8 on (twice as many dataset observations measure
        /// the int8-vs-f32 action error; 1 to 4096).
        #[arg(long, default_value_t = 32, value_parser = in_range::<1, 4096>)]
        calib: usize,
        /// Leave out the firmware stages (no QEMU).
        #[arg(long)]
        no_firmware: bool,
    },
    /// Train, export and evaluate every variant of an experiment file over its training seeds
    /// (e.g. plain Diffusion Policy against Crossway), then the best model against the number
    /// of denoising steps; writes OUT/results.md and results.json. Rerun to continue.
    Experiment {
        /// The experiment file (experiments/pusht-edge/experiment.toml).
        #[arg(long)]
        config: PathBuf,
        /// Directory of the runs, evaluations and results.md (rerun with it to continue).
        #[arg(long)]
        out: PathBuf,
    },
    /// Print a model file's configuration, size, scratch and cost.
    Inspect {
        /// The model file.
        model: PathBuf,
    },
    /// Convert a PyTorch U-Net state dict (safetensors) into a model file.
    Import {
        /// The PyTorch state dict, as safetensors.
        #[arg(long)]
        safetensors: PathBuf,
        /// TOML with [unet] (and optional [schedule], [policy], [normalizer]).
        #[arg(long)]
        config: PathBuf,
        /// The model file to write (refused if it exists, unless --force).
        #[arg(long)]
        out: PathBuf,
        /// Key naming; detected from the keys when omitted.
        #[arg(long, value_enum)]
        naming: Option<NamingArg>,
        /// Key prefix of the U-Net ("model." for diffusion_policy, "diffusion.unet." for LeRobot).
        #[arg(long)]
        prefix: Option<String>,
        /// Replace --out if it exists (it is refused otherwise).
        #[arg(long)]
        force: bool,
    },
    /// Sample an action sequence with the core for one observation (or condition vector).
    Sample {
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
        /// A zarr replay buffer to take the observation from (with --episode, --step).
        #[arg(long, group = "input")]
        dataset: Option<PathBuf>,
        /// Episode of --dataset.
        #[arg(long, default_value_t = 0)]
        episode: usize,
        /// The latest observation frame; earlier frames are taken before it.
        #[arg(long, default_value_t = 0)]
        step: usize,
        /// Image key of --dataset.
        #[arg(long, default_value = "img")]
        image_key: String,
        /// Low-dim keys concatenated per row, cut to the model's low-dim width.
        #[arg(long = "low-dim-key", default_value = "state")]
        low_dim_keys: Vec<String>,
        /// Denoising steps (1 to the model's training timesteps).
        #[arg(long, default_value_t = 10, value_parser = denoising_steps)]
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
    },
    /// Train a Crossway (or plain Diffusion Policy) model on a diffusion_policy zarr dataset.
    Train {
        /// TOML config; its `preset` (edge, lowdim, paper) supplies what it leaves out.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Run directory: config, metrics, checkpoints and figures.
        #[arg(long)]
        out: PathBuf,
        /// Continue the run in --out from its latest checkpoint.
        #[arg(long)]
        resume: bool,
        /// Stop after this step, checkpointed, to continue later with --resume: the learning
        /// rate and EMA follow the configured run's full schedule (a long run in parts, or a
        /// point of its learning curve).
        #[arg(long, value_name = "STEP", value_parser = in_range::<1, 100_000_000>)]
        until: Option<usize>,
        /// A `key=value` override, repeated for several: `--set train.steps=200 --set
        /// data.path=\"x.zarr\"` (values are TOML; a bare word is a string).
        #[arg(long = "set", value_name = "KEY=VALUE")]
        overrides: Vec<String>,
    },
    /// Export a run's EMA weights into a model file (the decoder is dropped).
    Export {
        /// The training run directory (its latest checkpoint is exported).
        #[arg(long)]
        run: PathBuf,
        /// The model file to write (refused if it exists, unless --force).
        #[arg(long)]
        out: PathBuf,
        /// Quantize the U-Net: `int8` (post-training; the encoder stays f32).
        #[arg(long, value_enum)]
        quantize: Option<QuantizeArg>,
        /// Training windows to calibrate int8 activation ranges on (with --quantize).
        #[arg(long, default_value_t = 64, requires = "quantize")]
        calib: usize,
        /// Replace --out if it exists (it is refused otherwise).
        #[arg(long)]
        force: bool,
    },
    /// Record Push-T demonstrations with the scripted expert into a diffusion_policy zarr.
    GenDemos {
        /// Episodes to record (failed ones are dropped unless --keep-failures; 1 to 100000).
        #[arg(long, default_value_t = 100, value_parser = in_range::<1, 100_000>)]
        episodes: usize,
        /// Seed of the first episode (diffusion_policy's RandomState reset); one per episode.
        #[arg(long, default_value_t = 0)]
        seed: u32,
        /// The dataset to create (must not exist).
        #[arg(long)]
        out: PathBuf,
        /// Keep episodes the expert did not finish (dropped by default).
        #[arg(long)]
        keep_failures: bool,
    },
    /// Replay a Push-T dataset's actions from each episode's first state and report how far
    /// the simulator drifts from the recorded states.
    Replay {
        /// The zarr dataset (diffusion_policy's Push-T layout).
        #[arg(long)]
        dataset: PathBuf,
        /// Also write the per-episode results as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Evaluate a policy (or the expert) in closed loop on Push-T.
    Eval {
        /// The model file; its policy runs in the core.
        #[arg(long)]
        model: Option<PathBuf>,
        /// Evaluate the scripted expert instead.
        #[arg(long, conflicts_with = "model")]
        expert: bool,
        /// Episodes, one per seed from --seed.
        #[arg(long, default_value_t = 50)]
        episodes: usize,
        /// Seed of the first episode (the reference evaluation uses 100000..100049).
        #[arg(long, default_value_t = 100000)]
        seed: u32,
        /// Denoising steps per policy call (1 to the model's training timesteps).
        #[arg(long, default_value_t = 10, value_parser = denoising_steps)]
        steps: u32,
        /// Sampler of each policy call.
        #[arg(long, value_enum, default_value = "ddim")]
        scheduler: SchedulerArg,
        /// Episode length limit, actions.
        #[arg(long, default_value_t = crossway_pusht::eval::DEFAULT_MAX_STEPS)]
        max_steps: usize,
        /// Directory for episodes.csv, eval.json and GIFs (new or empty).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Animate this many episodes (the first seeds) into --out.
        #[arg(long, default_value_t = 2)]
        gifs: usize,
    },
    /// Benchmark one U-Net forward and one DDIM sample on this host.
    Bench {
        /// Configurations to run.
        #[arg(long, value_enum, default_value = "all")]
        preset: bench::Preset,
        /// A model file to benchmark instead of a preset.
        #[arg(long, conflicts_with = "preset")]
        model: Option<PathBuf>,
        /// Seconds to spend measuring each case (at least 3 runs; above 0, at most 3600).
        #[arg(long, default_value_t = 2.0, value_parser = bench_seconds)]
        seconds: f64,
        /// DDIM steps of the sampling benchmark (1 to the model's training timesteps).
        #[arg(long, default_value_t = 10, value_parser = denoising_steps)]
        steps: u32,
        /// Benchmark training steps of a preset (edge, lowdim, paper) instead of inference.
        #[arg(long)]
        train: Option<String>,
        /// Backends for --train: flex, ndarray, or both.
        #[arg(long, default_value = "both")]
        backend: String,
        /// Batch size for --train (1 to 4096).
        #[arg(long, default_value_t = 64, value_parser = in_range::<1, 4096>)]
        batch: usize,
        /// Decoder designs for --train: the preset's, baseline, a, b, c, d, or a comma list.
        #[arg(long, default_value = "preset")]
        design: String,
        /// A `key=value` override of the --train preset, repeated for several (as `train
        /// --set`: `--set decoder.image_size=32`), to time a configuration of one's own
        /// (PyTorch, with CROSSWAY_BENCH_TORCH, is timed beside `decoder.image_size` alone).
        #[arg(long = "set", value_name = "KEY=VALUE", requires = "train")]
        overrides: Vec<String>,
        /// Benchmark the Push-T simulator, renderer and expert instead.
        #[arg(long)]
        pusht: bool,
    },
}

/// A whole number in `LO..=HI`, for clap: out of range is a usage error naming the bounds.
fn in_range<const LO: usize, const HI: usize>(s: &str) -> Result<usize, String> {
    let v: usize = s
        .parse()
        .map_err(|e| format!("{s:?} is not a whole number ({e})"))?;
    if (LO..=HI).contains(&v) {
        Ok(v)
    } else if HI == usize::MAX {
        Err(format!("{v} is below {LO}"))
    } else {
        Err(format!("{v} is outside {LO}..={HI}"))
    }
}

/// Denoising steps: at least 1 and at most the largest schedule a model can have; the model's
/// own number of training timesteps is checked when it is read.
fn denoising_steps(s: &str) -> Result<u32, String> {
    let max = crossway_core::config::MAX_TRAIN_TIMESTEPS;
    in_range::<1, { usize::MAX }>(s).and_then(|v| {
        if v <= max {
            Ok(v as u32)
        } else {
            Err(format!(
                "{v} is above {max}, the most training timesteps a model can have"
            ))
        }
    })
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

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Quickstart {
            out,
            demos,
            steps,
            batch,
            episodes,
            sweep_episodes,
            calib,
            no_firmware,
        } => {
            let mut o = crate::pipeline::quickstart::QuickstartOptions::new(out);
            o.demos = demos;
            o.train_steps = steps;
            o.batch_size = batch;
            o.eval_episodes = episodes;
            o.sweep_episodes = sweep_episodes;
            o.calib = calib;
            o.error_windows = 2 * calib;
            o.firmware = !no_firmware;
            let report = crate::pipeline::quickstart(&o)?;
            emit(&format!("report: {}\n", report.display()))
        }
        Command::Experiment { config, out } => {
            crate::pipeline::experiment::run(&config, &out)?;
            emit(&format!("results: {}\n", out.join("results.md").display()))
        }
        Command::Inspect { model } => inspect::run(&model),
        Command::Import {
            safetensors,
            config,
            out,
            naming,
            prefix,
            force,
        } => {
            crossway_host_common::files::refuse_existing(&out, force)?;
            let naming = naming.map(|n| match n {
                NamingArg::DiffusionPolicy => crossway_core::params::Naming::DiffusionPolicy,
                NamingArg::Lerobot => crossway_core::params::Naming::LeRobot,
            });
            let imported =
                crate::import::import_files(&safetensors, &config, naming, prefix.as_deref())?;
            crossway_host_common::files::write_atomic(&out, &imported.model)?;
            println!(
                "imported {} ({:?} naming, prefix {:?}) -> {} ({} bytes)",
                safetensors.display(),
                imported.naming,
                imported.prefix,
                out.display(),
                imported.model.len()
            );
            match imported.normalizer {
                crate::import::NormalizerSource::Identity => eprintln!(
                    "warning: no action normalizer in the config or state dict; using identity \
                     (actions stay in normalized units)"
                ),
                src => println!("action normalizer from {src:?}"),
            }
            if imported.ignored > 0 {
                println!("ignored {} tensors outside the U-Net", imported.ignored);
            }
            Ok(())
        }
        Command::Sample {
            model,
            cond,
            obs,
            dataset,
            episode,
            step,
            image_key,
            low_dim_keys,
            steps,
            scheduler,
            seed,
            trace,
        } => {
            let input = match (&cond, &obs, &dataset) {
                (Some(c), _, _) => sample::Input::Cond(c),
                (_, Some(o), _) => sample::Input::Obs(o),
                (_, _, Some(d)) => sample::Input::Dataset {
                    path: d,
                    episode,
                    step,
                    image_key: &image_key,
                    low_dim_keys: &low_dim_keys,
                },
                _ => anyhow::bail!("give the policy input: --cond, --obs or --dataset"),
            };
            sample::run(&model, input, steps, scheduler, seed, trace.as_deref())
        }
        Command::Train {
            config,
            out,
            resume,
            until,
            overrides,
        } => {
            // A resumed run continues from its own stored configuration unless one is given.
            let stored = out.join("config.toml");
            let config = match config {
                None if resume && stored.is_file() => Some(stored),
                c => c,
            };
            let cfg = crate::train::Config::load(config.as_deref(), &overrides)?;
            let s = crate::train::train(
                &cfg,
                &crate::train::TrainOptions {
                    out: out.clone(),
                    resume,
                    progress: true,
                    stop_after: until,
                },
            )?;
            let rest = if s.steps < s.total {
                format!(
                    "; stopped at step {} of {} as asked (continue with --resume --out {})",
                    s.steps,
                    s.total,
                    out.display()
                )
            } else {
                String::new()
            };
            emit(&format!(
                "trained {} steps: loss {:.4} -> {:.4} (diffusion {:.4} -> {:.4}); run in {}{rest}\n",
                s.steps,
                s.first.loss,
                s.last.loss,
                s.first.diffusion,
                s.last.diffusion,
                out.display()
            ))
        }
        Command::Export {
            run,
            out,
            quantize,
            calib,
            force,
        } => {
            crossway_host_common::files::refuse_existing(&out, force)?;
            let bytes = match quantize {
                None => crate::export::export_run(&run)?,
                Some(QuantizeArg::Int8) => crate::export::export_run_int8(&run, calib)?,
            };
            crossway_host_common::files::write_atomic(&out, &bytes)?;
            emit(&format!(
                "exported {} -> {} ({} bytes)\n",
                run.display(),
                out.display(),
                bytes.len()
            ))
        }
        Command::GenDemos {
            episodes,
            seed,
            out,
            keep_failures,
        } => pusht::gen_demos(&out, episodes, seed, keep_failures),
        Command::Replay { dataset, json } => pusht::replay(&dataset, json.as_deref()),
        Command::Eval {
            model,
            expert,
            episodes,
            seed,
            steps,
            scheduler,
            max_steps,
            out,
            gifs,
        } => pusht::eval(&pusht::EvalArgs {
            model: model.as_deref(),
            expert,
            episodes,
            seed,
            steps,
            scheduler,
            max_steps,
            out: out.as_deref(),
            gifs,
        }),
        Command::Bench {
            preset,
            model,
            seconds,
            steps,
            train,
            backend,
            batch,
            design,
            overrides,
            pusht,
        } => match train {
            _ if pusht => bench::pusht(seconds),
            Some(p) => {
                let backends: Vec<&str> = match backend.as_str() {
                    "both" => vec!["flex", "ndarray"],
                    b => vec![b],
                };
                for d in design.split(',') {
                    for b in &backends {
                        bench::train_throughput(&p, &overrides, b, d.trim(), batch, seconds)?;
                    }
                }
                Ok(())
            }
            None => bench::run(preset, model.as_deref(), seconds, steps),
        },
    }
}

/// Writes command output to stdout; a closed pipe (`crossway sample ... | head`) is not an error.
fn emit(text: &str) -> Result<()> {
    use std::io::Write;
    match std::io::stdout().lock().write_all(text.as_bytes()) {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        r => Ok(r?),
    }
}

/// Entry point of the `crossway` binary.
pub fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
