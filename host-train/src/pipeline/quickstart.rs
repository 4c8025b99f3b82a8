//! `crossway quickstart`: the whole job on the built-in Push-T task, scaled to a 2-core CPU:
//! expert demonstrations, the edge preset trained with Crossway Design A, f32 and int8 exports,
//! closed-loop evaluation of both, score against denoising steps, the int8 firmware under QEMU
//! on a Cortex-M7 and a Cortex-M4, and `report.md`.

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, Result};
use crossway_core::sampler::SamplerConfig;
use crossway_core::schedule::SchedulerKind;
use serde::{Deserialize, Serialize};

use super::{eval_model, train_or_resume, EvalResult, Record, Stages};
use crate::model_io::{parse_model, read_model, write_atomic};
use crate::quantize::ActionError;

/// The quick settings (the defaults are what `crossway quickstart` runs).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct QuickstartOptions {
    pub out: PathBuf,
    /// Expert demonstrations to record (failed ones are dropped).
    pub demos: usize,
    pub train_steps: usize,
    pub batch_size: usize,
    pub lr: f64,
    /// Closed-loop episodes for each of f32 and int8 (seeds 100000..).
    pub eval_episodes: usize,
    /// DDIM step counts of the score-vs-steps sweep (f32), on `sweep_episodes` seeds.
    pub sweep_steps: Vec<u32>,
    pub sweep_episodes: usize,
    /// Training windows the int8 activation ranges are calibrated on.
    pub calib: usize,
    /// Dataset observations the int8-vs-f32 action error is measured on.
    pub error_windows: usize,
    /// Run the int8 firmware under QEMU.
    pub firmware: bool,
}

impl QuickstartOptions {
    pub fn new(out: impl Into<PathBuf>) -> Self {
        QuickstartOptions {
            out: out.into(),
            demos: 100,
            train_steps: 2000,
            batch_size: 64,
            lr: 5e-4,
            eval_episodes: 50,
            sweep_steps: vec![2, 4, 8, 16],
            sweep_episodes: 20,
            calib: 32,
            error_windows: 64,
            firmware: true,
        }
    }

    /// The trainer configuration: the edge preset with Design A, shortened.
    pub fn train_config(&self) -> Result<crate::train::Config> {
        let mut cfg = crate::train::config::preset("edge")?;
        cfg.data.path = self.out.join("demos.zarr");
        cfg.train.steps = self.train_steps;
        cfg.train.batch_size = self.batch_size;
        cfg.train.lr = self.lr;
        cfg.train.warmup_steps = (self.train_steps / 10).clamp(1, 500);
        cfg.train.checkpoint_every = (self.train_steps / 5).max(1);
        Ok(cfg)
    }
}

/// Paths in the quickstart directory.
struct Paths {
    root: PathBuf,
}

impl Paths {
    fn demos(&self) -> PathBuf {
        self.root.join("demos.zarr")
    }
    fn run(&self) -> PathBuf {
        self.root.join("run")
    }
    fn f32_model(&self) -> PathBuf {
        self.root.join("policy-f32.crwy")
    }
    fn int8_model(&self) -> PathBuf {
        self.root.join("policy-int8.crwy")
    }
    fn eval(&self, what: &str) -> PathBuf {
        self.root.join(format!("eval-{what}"))
    }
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
}

/// What an export stage recorded.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ExportStats {
    pub path: PathBuf,
    pub bytes: usize,
}

/// The QEMU figures of one machine (`crossway_firmware_sim::Report::to_json`).
pub type FirmwareStats = serde_json::Value;

fn ddim(steps: u32) -> SamplerConfig {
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
    let bar = super::progress_bar(episodes, "expert episodes");
    let s = crate::envs::demos::gen_demos(out, episodes, seed, false, Some(&bar))?;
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
pub fn train_stage(cfg: &crate::train::Config, run: &Path) -> Result<TrainStats> {
    let s = train_or_resume(cfg, run)?;
    let ms = crate::train::read_metrics(&crate::train::RunDir(run.to_path_buf()).metrics())?;
    let train: Vec<_> = ms.iter().filter(|m| m.kind == "train").collect();
    let val = ms.iter().rev().find(|m| m.kind == "val");
    let (first, last) = (train.first().copied(), train.last().copied());
    Ok(TrainStats {
        steps: s.steps,
        train_wall_s: s.wall_s,
        first_loss: first.map_or(f32::NAN, |m| m.loss),
        last_loss: last.map_or(f32::NAN, |m| m.loss),
        last_diffusion: last.map_or(f32::NAN, |m| m.diffusion),
        last_recon_image: last.and_then(|m| m.recon_image),
        val_diffusion: val.map(|m| m.diffusion),
        val_recon_image: val.and_then(|m| m.recon_image),
    })
}

/// Exports `run` (f32, or int8 calibrated on `calib` windows) to `out`.
pub fn export_stage(run: &Path, out: &Path, int8_calib: Option<usize>) -> Result<ExportStats> {
    let bytes = match int8_calib {
        None => crate::export::export_run(run)?,
        Some(n) => crate::export::export_run_int8(run, n)?,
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
    dataset: &crate::data::DataConfig,
    n: usize,
) -> Result<ActionError> {
    let (fb, qb) = (read_model(f32_path)?, read_model(int8_path)?);
    let (f, q) = (parse_model(f32_path, &fb)?, parse_model(int8_path, &qb)?);
    let policy = crossway_core::policy::Policy::new(&f)
        .map_err(|e| anyhow::anyhow!("{}: {e}", f32_path.display()))?;
    let keys: Vec<String> = dataset.low_dim.iter().map(|k| k.key.clone()).collect();
    let buf = crate::data::ReplayBuffer::load(
        &dataset.path,
        &dataset.action_key,
        &keys,
        dataset.image_key.as_deref(),
    )?;
    let windows = crate::quantize::dataset_windows(&policy, &buf, &dataset.low_dim, n)?;
    let e = crate::quantize::action_error(&f, &q, &windows, ddim(EVAL_STEPS), 0)?;
    eprintln!(
        "    int8 vs f32 on {} observations: mean |diff| {:.4}, max {:.4} (normalized units)",
        e.windows, e.mean_abs, e.max_abs
    );
    Ok(e)
}

/// Whether the firmware can be built and run here (installing the Rust target if needed);
/// `Err` says what is missing.
pub fn firmware_prerequisites() -> Result<()> {
    crossway_firmware_sim::ensure_target()?;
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
) -> Result<FirmwareStats> {
    firmware_prerequisites()?;
    let mut opts = crossway_firmware_sim::BuildOptions::new(int8_path);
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
    let mut json = report.to_json();
    // Whether the f32 model would fit the same part (the edge preset's does not).
    let fb = read_model(f32_path)?;
    let f = parse_model(f32_path, &fb)?;
    let facts = crossway_firmware_sim::model_facts(&f)?;
    json["f32_fit"] = match crossway_firmware_sim::check_fits(&facts, 0, &opts.part) {
        Ok(()) => serde_json::Value::String("fits".into()),
        Err(e) => serde_json::Value::String(format!("{e:#}")),
    };
    json["f32_model_bytes"] = facts.file_len.into();
    Ok(json)
}

/// Everything the report shows.
#[derive(Clone, Debug, Default)]
pub struct QuickstartResults {
    pub demos: Option<Record<DemoStats>>,
    pub train: Option<Record<TrainStats>>,
    pub export_f32: Option<Record<ExportStats>>,
    pub export_int8: Option<Record<ExportStats>>,
    pub eval_f32: Option<Record<EvalResult>>,
    pub eval_int8: Option<Record<EvalResult>>,
    pub action_error: Option<Record<ActionError>>,
    pub sweep: Vec<Record<EvalResult>>,
    pub firmware: Vec<Record<FirmwareStats>>,
    /// Why the firmware stages did not run, when they did not.
    pub firmware_missing: Option<String>,
}

/// Runs every stage not yet recorded in `o.out`, then writes `report.md`. Returns an error
/// after writing the report if the firmware stages could not run.
pub fn run(o: &QuickstartOptions) -> Result<PathBuf> {
    let p = Paths {
        root: o.out.clone(),
    };
    std::fs::create_dir_all(&p.root).with_context(|| format!("creating {}", p.root.display()))?;
    // The settings a directory was started with (its path aside: `DIR` and `DIR/` are one).
    let options_path = p.root.join("quickstart.json");
    let settings = |v: serde_json::Value| match v {
        serde_json::Value::Object(mut m) => {
            m.remove("out");
            serde_json::Value::Object(m)
        }
        v => v,
    };
    match std::fs::read(&options_path) {
        Ok(b) => {
            let had: serde_json::Value = serde_json::from_slice(&b)
                .with_context(|| format!("{}: invalid", options_path.display()))?;
            anyhow::ensure!(
                settings(had) == settings(serde_json::to_value(o)?),
                "{} was started with other settings ({}); use another --out",
                p.root.display(),
                options_path.display()
            );
        }
        Err(_) => write_atomic(&options_path, serde_json::to_string_pretty(o)?.as_bytes())?,
    }
    let cfg = o.train_config()?;
    let n_stages = 8 + o.sweep_steps.len() + if o.firmware { 2 } else { 0 };
    let mut st = Stages::new(&p.root, n_stages)?;
    let mut r = QuickstartResults {
        demos: Some(st.run(
            "demos",
            &format!("record {} expert demonstrations", o.demos),
            || demos_stage(&p.demos(), o.demos, 0),
        )?),
        ..Default::default()
    };
    r.train = Some(st.run(
        "train",
        &format!(
            "train the edge preset with Crossway Design A ({} steps, batch {})",
            o.train_steps, o.batch_size
        ),
        || train_stage(&cfg, &p.run()),
    )?);
    r.export_f32 = Some(st.run("export-f32", "export the f32 model", || {
        export_stage(&p.run(), &p.f32_model(), None)
    })?);
    r.export_int8 = Some(st.run(
        "export-int8",
        &format!("quantize to int8 ({} calibration windows)", o.calib),
        || export_stage(&p.run(), &p.int8_model(), Some(o.calib)),
    )?);
    for (name, model) in [("f32", p.f32_model()), ("int8", p.int8_model())] {
        let rec = st.run(
            &format!("eval-{name}"),
            &format!(
                "evaluate the {name} policy on {} Push-T episodes",
                o.eval_episodes
            ),
            || {
                eval_model(
                    &model,
                    ddim(EVAL_STEPS),
                    o.eval_episodes,
                    100_000,
                    1,
                    &p.eval(name),
                )
            },
        )?;
        if name == "f32" {
            r.eval_f32 = Some(rec);
        } else {
            r.eval_int8 = Some(rec);
        }
    }
    r.action_error = Some(st.run(
        "action-error",
        "int8 vs f32 actions on dataset observations",
        || action_error_stage(&p.f32_model(), &p.int8_model(), &cfg.data, o.error_windows),
    )?);
    for &k in &o.sweep_steps {
        r.sweep.push(st.run(
            &format!("sweep-ddim-{k}"),
            &format!("score with DDIM-{k} ({} episodes)", o.sweep_episodes),
            || {
                eval_model(
                    &p.f32_model(),
                    ddim(k),
                    o.sweep_episodes,
                    100_000,
                    0,
                    &p.root.join(format!("sweep/ddim-{k}")),
                )
            },
        )?);
    }
    if o.firmware {
        for m in crossway_firmware_sim::Machine::ALL {
            let name = format!("firmware-{}", m.name());
            let what = format!("int8 firmware on QEMU {} ({})", m.name(), m.cpu());
            match st.run(&name, &what, || {
                firmware_stage(&p.int8_model(), &p.f32_model(), m)
            }) {
                Ok(rec) => r.firmware.push(rec),
                Err(e) => {
                    eprintln!("    skipped: {e:#}");
                    r.firmware_missing = Some(format!("{e:#}"));
                    break;
                }
            }
        }
    }
    let report = super::report::quickstart_report(o, &r)?;
    eprintln!("[{n_stages}/{n_stages}] wrote {}", report.display());
    if let Some(why) = &r.firmware_missing {
        anyhow::bail!(
            "the report is written, without the firmware stages: {why}\nrerun the same \
             command once that is fixed; finished stages are kept"
        );
    }
    Ok(report)
}
