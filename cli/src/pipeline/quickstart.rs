//! `crossway quickstart`: the whole job on the built-in Push-T task, scaled to a 2-core CPU:
//! expert demonstrations, the edge preset trained with Crossway Design A, f32 and int8 exports,
//! closed-loop evaluation of both, score against denoising steps, the int8 firmware under QEMU
//! on a Cortex-M7 and a Cortex-M4, and `report.md`.

use std::path::PathBuf;

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

use super::stages::{
    action_error_stage, ddim, demos_stage, eval_model, export_stage, firmware_stage, train_stage,
    DemoStats, EvalResult, ExportStats, FirmwareFigures, Record, Stages, TrainStats, EVAL_STEPS,
};
use crossway_host_common::files::write_atomic;
use crossway_quantize::ActionError;

/// Expert demonstrations the quickstart records by default.
pub const DEFAULT_DEMOS: usize = 200;
/// Training steps by default: with the 16x16 decoder (about 0.32 s a step on the 2-core host)
/// the whole quickstart takes about 22 minutes, inside its 30.
pub const DEFAULT_TRAIN_STEPS: usize = 3000;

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
            demos: DEFAULT_DEMOS,
            train_steps: DEFAULT_TRAIN_STEPS,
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
    pub fn train_config(&self) -> Result<crossway_train::train::Config> {
        let mut cfg = crossway_train::train::config::preset("edge")?;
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
    pub firmware: Vec<Record<FirmwareFigures>>,
    /// Why the firmware stages did not run, when they did not.
    pub firmware_missing: Option<String>,
}

/// Stages of a quickstart with options `o`, the report included.
pub fn stage_count(o: &QuickstartOptions) -> usize {
    8 + o.sweep_steps.len() + if o.firmware { 2 } else { 0 }
}

/// Runs every stage not yet recorded in `o.out` and returns what they found (the report is
/// [`super::report::quickstart_report`]; [`super::quickstart`] runs both).
pub fn run(o: &QuickstartOptions) -> Result<QuickstartResults> {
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
    let mut st = Stages::new(&p.root, stage_count(o))?;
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
        || train_stage(&cfg, &p.run(), None),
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
        for m in crossway_firmware_sim::Arch::Armv7em.machines() {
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
    Ok(r)
}
