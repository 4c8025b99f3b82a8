//! The machinery of multi-stage jobs and the stages `quickstart` and `experiment` share:
//! each stage writes its outputs atomically, then a record of what it found
//! (`DIR/stages/NAME.json`: its result and wall time); a rerun skips every recorded stage.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use crossway_core::sampler::SamplerConfig;
use crossway_core::schedule::SchedulerKind;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crossway_host_common::files::{parse_model, read_model, write_atomic};
use crossway_pusht::eval::{self, Summary};
use crossway_quantize::ActionError;
use crossway_train::train::{Config, RunDir, TrainOptions};

/// What a finished stage recorded.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Record<T> {
    pub wall_s: f64,
    pub result: T,
}

/// The stages of one job directory.
pub struct Stages {
    dir: PathBuf,
    total: usize,
    done: usize,
}

impl Stages {
    /// Stages recorded under `dir/stages`; `total` is only for the `[k/total]` progress lines.
    pub fn new(dir: &Path, total: usize) -> Result<Self> {
        let s = dir.join("stages");
        std::fs::create_dir_all(&s).with_context(|| format!("creating {}", s.display()))?;
        Ok(Stages {
            dir: s,
            total,
            done: 0,
        })
    }

    fn path(&self, name: &str) -> PathBuf {
        self.dir.join(format!("{name}.json"))
    }

    /// The record of stage `name`, if it finished.
    pub fn get<T: DeserializeOwned>(&self, name: &str) -> Result<Option<Record<T>>> {
        let p = self.path(name);
        match std::fs::read(&p) {
            Ok(b) => Ok(Some(serde_json::from_slice(&b).with_context(|| {
                format!(
                    "{}: unreadable stage record (delete it to redo the stage)",
                    p.display()
                )
            })?)),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(e).with_context(|| format!("reading {}", p.display())),
        }
    }

    /// Whether stage `name` finished (its record exists).
    pub fn has(&self, name: &str) -> bool {
        self.path(name).is_file()
    }

    /// Counts `n` stages as passed over, for the `[k/total]` progress lines.
    pub fn skip(&mut self, n: usize) {
        self.done += n;
    }

    /// Runs stage `name` unless it is recorded, and returns its record.
    pub fn run<T: Serialize + DeserializeOwned>(
        &mut self,
        name: &str,
        what: &str,
        f: impl FnOnce() -> Result<T>,
    ) -> Result<Record<T>> {
        self.done += 1;
        let tag = format!("[{}/{}]", self.done, self.total);
        if let Some(r) = self.get::<T>(name)? {
            eprintln!("{tag} {what}: done before ({:.0} s), skipped", r.wall_s);
            return Ok(r);
        }
        eprintln!("{tag} {what} ...");
        let t0 = Instant::now();
        let result = f().with_context(|| format!("stage {name} ({what})"))?;
        let r = Record {
            wall_s: t0.elapsed().as_secs_f64(),
            result,
        };
        write_atomic(
            &self.path(name),
            serde_json::to_string_pretty(&r)?.as_bytes(),
        )?;
        eprintln!("{tag} {what}: done in {:.0} s", r.wall_s);
        Ok(r)
    }
}

/// Trains `cfg` into `out` up to `until` steps (all of them for `None`), resuming an
/// interrupted run there. A run directory holding a different configuration is an error (it
/// would silently mix two experiments).
pub fn train_or_resume(
    cfg: &Config,
    out: &Path,
    until: Option<usize>,
) -> Result<crossway_train::train::TrainSummary> {
    let run = RunDir(out.to_path_buf());
    let resume = run.config().exists();
    if resume {
        let text = std::fs::read_to_string(run.config())
            .with_context(|| format!("reading {}", run.config().display()))?;
        let had: Config = toml::from_str(&text)
            .with_context(|| format!("{}: invalid", run.config().display()))?;
        if &had != cfg {
            bail!(
                "{} was trained with another configuration; delete it or choose another --out",
                out.display()
            );
        }
    }
    crossway_train::train::train(
        cfg,
        &TrainOptions {
            out: out.to_path_buf(),
            resume,
            progress: true,
            stop_after: until,
        },
    )
}

/// A closed-loop evaluation's figures, as recorded by a stage.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct EvalResult {
    pub model: PathBuf,
    pub scheduler: String,
    pub steps: u32,
    pub seed: u32,
    pub summary: Summary,
}

/// Evaluates a model file on `episodes` Push-T seeds from `seed` with `sampler`, writing
/// `episodes.csv`, `eval.json` and `gifs` GIFs into `out`.
pub fn eval_model(
    model_path: &Path,
    sampler: crossway_core::sampler::SamplerConfig,
    episodes: usize,
    seed: u32,
    gifs: usize,
    out: &Path,
) -> Result<EvalResult> {
    let bytes = read_model(model_path)?;
    let model = parse_model(model_path, &bytes)?;
    let seeds: Vec<u32> = (0..episodes as u32).map(|i| seed + i).collect();
    let bar = progress_bar(episodes, "episodes");
    let record = |s: u32| s < seed + gifs as u32;
    let results = eval::evaluate_model(
        &model,
        sampler,
        &seeds,
        eval::DEFAULT_MAX_STEPS,
        &record,
        Some(&bar),
    )
    .with_context(|| format!("{}: cannot run on Push-T", model_path.display()))?;
    bar.finish_and_clear();
    let summary = eval::summarize(&results);
    eval::write_outputs(out, &model_path.display().to_string(), &summary, &results)?;
    eprintln!(
        "    score {:.3} ± {:.3}, success rate {:.2} ({} episodes, {})",
        summary.score,
        summary.score_ci95,
        summary.success_rate,
        episodes,
        sampler_name(sampler)
    );
    Ok(EvalResult {
        model: model_path.to_path_buf(),
        scheduler: format!("{:?}", sampler.kind).to_lowercase(),
        steps: sampler.steps,
        seed,
        summary,
    })
}

/// `DDIM-10`, `DDPM-100`.
pub fn sampler_name(s: crossway_core::sampler::SamplerConfig) -> String {
    format!("{:?}-{}", s.kind, s.steps).to_uppercase()
}

pub fn progress_bar(len: usize, what: &str) -> indicatif::ProgressBar {
    crossway_host_common::progress::bar(len, what, "    ")
}

/// What the demonstration stage recorded.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct DemoStats {
    pub episodes: usize,
    pub kept: usize,
    pub steps: usize,
    pub expert_score: f64,
    pub expert_successes: usize,
}

/// What the training stage recorded.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TrainStats {
    pub steps: usize,
    /// Training time over every invocation (0 for runs trained before this was recorded).
    pub train_wall_s: f64,
    pub first_loss: f32,
    pub last_loss: f32,
    pub last_diffusion: f32,
    pub last_recon_image: Option<f32>,
    /// The last validation losses.
    pub val_diffusion: Option<f32>,
    pub val_recon_image: Option<f32>,
    /// Training steps an epoch (the training windows over the batch size); `None` for a run
    /// shorter than one epoch and for records written before this was recorded.
    #[serde(default)]
    pub steps_per_epoch: Option<usize>,
}

/// What an export stage recorded.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ExportStats {
    pub path: PathBuf,
    pub bytes: usize,
}

/// What a firmware stage recorded of one QEMU run: the figures the reports print. The
/// fields keep the names and nesting of `crossway-firmware-sim --json`, so a stage record
/// written from that JSON reads back, and a missing figure is an error, not a 0.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct FirmwareFigures {
    pub machine: String,
    pub cpu: String,
    pub part: String,
    pub instructions: FirmwareInstructions,
    pub estimate: FirmwareEstimate,
    pub memory: FirmwareMemory,
    pub parity: FirmwareParity,
    /// "fits", or why the f32 model does not fit the part.
    pub f32_fit: String,
    pub f32_model_bytes: u64,
}

/// Instructions retired (QEMU icount).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct FirmwareInstructions {
    pub encoder: f64,
    pub unet_step: f64,
    pub action_chunk: f64,
}

/// The time estimate at the part's clock.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct FirmwareEstimate {
    pub clock_mhz: f64,
    pub action_chunk_ms: f64,
}

/// Bytes of flash and RAM.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct FirmwareMemory {
    pub flash_code: u64,
    pub flash_model: u64,
    pub ram_static: u64,
    pub stack_used: u64,
}

/// The firmware against the host's policy of the same precision.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct FirmwareParity {
    pub bit_identical: bool,
}

pub fn ddim(steps: u32) -> SamplerConfig {
    SamplerConfig {
        kind: SchedulerKind::Ddim,
        steps,
    }
}

/// The sampler of the main evaluations (diffusion_policy's Push-T evaluation uses DDIM-10 on
/// edge devices' budget; the reference trains with 100 DDPM steps).
pub const EVAL_STEPS: u32 = 10;

/// Records expert demonstrations into `out` (a dataset left there by an interrupted stage
/// is rebuilt: demonstrations are deterministic in their seeds).
pub fn demos_stage(out: &Path, episodes: usize, seed: u32) -> Result<DemoStats> {
    if out.exists() {
        eprintln!(
            "    {} exists without a stage record; recording it again",
            out.display()
        );
        std::fs::remove_dir_all(out).with_context(|| format!("removing {}", out.display()))?;
    }
    let bar = progress_bar(episodes, "expert episodes");
    let s = crossway_pusht::demos::gen_demos(out, episodes, seed, false, Some(&bar))?;
    bar.finish_and_clear();
    eprintln!(
        "    expert score {:.3}, {} of {} successful episodes kept ({} steps)",
        s.score, s.kept, s.episodes, s.steps
    );
    Ok(DemoStats {
        episodes: s.episodes,
        kept: s.kept,
        steps: s.steps,
        expert_score: s.score,
        expert_successes: s.successes,
    })
}

/// Trains (or resumes) `cfg` into `run`; the figures come from the whole `metrics.jsonl`,
/// so a run finished earlier reports the same.
pub fn train_stage(
    cfg: &crossway_train::train::Config,
    run: &Path,
    until: Option<usize>,
) -> Result<TrainStats> {
    let dir = crossway_train::train::RunDir(run.to_path_buf());
    let latest = crossway_train::train::checkpoint::latest(&dir)?;
    let done = latest
        .as_deref()
        .map(crossway_train::train::checkpoint::steps_done)
        .transpose()?
        .unwrap_or(0);
    // A run killed after reaching `until` but before its stage was recorded has nothing left
    // to train for this stage.
    let (steps, wall_s) = match (until, &latest) {
        (Some(u), Some(ckpt)) if done >= u => {
            (done, crossway_train::train::checkpoint::wall_s(ckpt)?)
        }
        _ => {
            let s = train_or_resume(cfg, run, until)?;
            (s.steps, s.wall_s)
        }
    };
    let ms = crossway_train::train::read_metrics(&dir.metrics())?;
    let train: Vec<_> = ms.iter().filter(|m| m.kind == "train").collect();
    let val = ms.iter().rev().find(|m| m.kind == "val");
    let (first, last) = (train.first().copied(), train.last().copied());
    Ok(TrainStats {
        steps,
        train_wall_s: wall_s,
        first_loss: first.map_or(f32::NAN, |m| m.loss),
        last_loss: last.map_or(f32::NAN, |m| m.loss),
        last_diffusion: last.map_or(f32::NAN, |m| m.diffusion),
        last_recon_image: last.and_then(|m| m.recon_image),
        val_diffusion: val.map(|m| m.diffusion),
        val_recon_image: val.and_then(|m| m.recon_image),
        // An epoch's record is written after its last step: step `(e + 1) * per_epoch`.
        steps_per_epoch: ms
            .iter()
            .find(|m| m.kind == "epoch")
            .map(|m| m.step / (m.epoch + 1)),
    })
}

/// Exports `run` (f32, or int8 calibrated on `calib` windows) to `out`.
pub fn export_stage(run: &Path, out: &Path, int8_calib: Option<usize>) -> Result<ExportStats> {
    let bytes = match int8_calib {
        None => crossway_train::export::export_run(run)?,
        Some(n) => crossway_train::export::export_run_int8(run, n)?,
    };
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    write_atomic(out, &bytes)?;
    Ok(ExportStats {
        path: out.to_path_buf(),
        bytes: bytes.len(),
    })
}

/// The int8 model's action error against its f32 model on `n` observations of the dataset
/// (same noise), DDIM-`EVAL_STEPS`.
pub fn action_error_stage(
    f32_path: &Path,
    int8_path: &Path,
    dataset: &crossway_datasets::DataConfig,
    n: usize,
) -> Result<ActionError> {
    let (fb, qb) = (read_model(f32_path)?, read_model(int8_path)?);
    let (f, q) = (parse_model(f32_path, &fb)?, parse_model(int8_path, &qb)?);
    let policy = crossway_core::policy::Policy::new(&f)
        .map_err(|e| anyhow::anyhow!("{}: {e}", f32_path.display()))?;
    let buf = dataset.load_buffer(true)?;
    let windows = crossway_quantize::dataset_windows(&policy, &buf, &dataset.low_dim, n)?;
    let e = crossway_quantize::action_error(&f, &q, &windows, ddim(EVAL_STEPS), 0)?;
    eprintln!(
        "    int8 vs f32 on {} observations: mean |diff| {:.4}, max {:.4} (normalized units)",
        e.windows, e.mean_abs, e.max_abs
    );
    Ok(e)
}

/// Whether the firmware can be built and run here (installing the Rust target if needed);
/// `Err` says what is missing.
pub fn firmware_prerequisites() -> Result<()> {
    crossway_firmware_sim::ensure_target(crossway_firmware_sim::Arch::Armv7em)?;
    let qemu = std::process::Command::new("qemu-system-arm")
        .arg("--version")
        .output();
    anyhow::ensure!(
        qemu.map(|o| o.status.success()).unwrap_or(false),
        "qemu-system-arm not found: install it (Debian/Ubuntu: apt-get install -y qemu-system-arm)"
    );
    Ok(())
}

/// Builds the firmware around `int8_path` (default part, STM32H743) and runs it on `machine`.
pub fn firmware_stage(
    int8_path: &Path,
    f32_path: &Path,
    machine: crossway_firmware_sim::Machine,
) -> Result<FirmwareFigures> {
    firmware_prerequisites()?;
    let mut opts = crossway_firmware_sim::BuildOptions::new(int8_path);
    opts.arch = machine.arch();
    opts.inputs = 1;
    opts.steps = EVAL_STEPS;
    opts.f32_reference = Some(f32_path.to_path_buf());
    eprintln!("    building the firmware ({})", opts.part.name);
    let fw = crossway_firmware_sim::build(&opts)?;
    eprintln!(
        "    running it on QEMU {} ({})",
        machine.name(),
        machine.cpu()
    );
    let report = crossway_firmware_sim::run(&fw, machine, Duration::from_secs(1800), None, 1.0)?;
    anyhow::ensure!(
        report.parity_ok(),
        "the firmware's actions differ from the host's int8 policy (max |diff| {})",
        report.max_abs_diff
    );
    eprintln!(
        "    {:.3} G instructions per action chunk (DDIM-{EVAL_STEPS}), bit-identical to the host",
        report.chunk_instructions() / 1e9
    );
    // Whether the f32 model would fit the same part (the edge preset's does not).
    let fb = read_model(f32_path)?;
    let f = parse_model(f32_path, &fb)?;
    let facts = crossway_firmware_sim::model_facts(&f)?;
    let sizes = &report.firmware.sizes;
    Ok(FirmwareFigures {
        machine: machine.name().into(),
        cpu: machine.cpu().into(),
        part: opts.part.name.into(),
        instructions: FirmwareInstructions {
            encoder: report.encoder_instructions(),
            unet_step: report.unet_step_instructions(),
            action_chunk: report.chunk_instructions(),
        },
        estimate: FirmwareEstimate {
            clock_mhz: report.clock_mhz,
            action_chunk_ms: report.est_ms(report.chunk_instructions()),
        },
        memory: FirmwareMemory {
            flash_code: sizes.flash_code(),
            flash_model: sizes.model,
            ram_static: sizes.static_ram(),
            stack_used: report.output.stack_used,
        },
        parity: FirmwareParity {
            bit_identical: report.bit_identical,
        },
        f32_fit: match crossway_firmware_sim::check_fits(&facts, 0, &opts.part) {
            Ok(()) => "fits".into(),
            Err(e) => format!("{e:#}"),
        },
        f32_model_bytes: facts.file_len as u64,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_recorded_stage_is_skipped_and_returns_its_record() {
        // `out` does not exist yet (Stages creates it); the guard removes it, pass or panic.
        let scratch = tempfile::Builder::new()
            .prefix("crossway-stages-")
            .tempdir()
            .unwrap();
        let dir = scratch.path().join("out");
        let mut st = Stages::new(&dir, 2).unwrap();
        let a = st.run("a", "first", || Ok(41u32)).unwrap();
        assert_eq!(a.result, 41);
        // A failing stage leaves no record, so the next run redoes it.
        assert!(st
            .run("b", "second", || -> Result<u32> { bail!("no") })
            .is_err());
        assert!(st.get::<u32>("b").unwrap().is_none());

        let mut again = Stages::new(&dir, 2).unwrap();
        let a2 = again
            .run("a", "first", || -> Result<u32> {
                panic!("a recorded stage must not run again")
            })
            .unwrap();
        assert_eq!(a2.result, 41);
        assert_eq!(again.run("b", "second", || Ok(7u32)).unwrap().result, 7);
        std::fs::write(dir.join("stages/c.json"), b"{oops").unwrap();
        let e = again.get::<u32>("c").unwrap_err();
        assert!(format!("{e:#}").contains("c.json"), "{e:#}");
    }
}
