//! `crossway experiment`: the paper's comparison. Every variant (a set of trainer overrides,
//! e.g. `decoder.design = "baseline"`) is trained with every training seed on the same
//! demonstrations, exported, and evaluated on the same Push-T seeds; then the best model is
//! evaluated against the number of denoising steps. Writes `results.md` (mean ± standard
//! deviation over training seeds, as the paper's tables), `results.json` and
//! `score_vs_steps.png`.

use std::path::{Path, PathBuf};

use anyhow::{ensure, Context, Result};
use crossway_core::sampler::SamplerConfig;
use crossway_core::schedule::SchedulerKind;
use serde::{Deserialize, Serialize};

use super::format::host_description;
use super::stages::{
    demos_stage, eval_model, export_stage, firmware_stage, sampler_name, train_stage, DemoStats,
    EvalResult, ExportStats, FirmwareFigures, Record, Stages, TrainStats,
};
use crossway_host_common::files::write_atomic;
use crossway_train::train::provenance::Provenance;

mod config;
mod markdown;
#[cfg(test)]
mod tests;

use config::parse_sampler;
pub use config::{
    DemosSpec, EvalSpec, ExperimentConfig, Int8Spec, ReferenceCurve, SweepSpec, Variant,
};
pub use markdown::results_markdown;

/// A run's score at one step of its schedule.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct CurvePoint {
    pub step: usize,
    pub train: Record<TrainStats>,
    pub eval: Record<EvalResult>,
}

/// One trained, exported and evaluated run.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct RunResult {
    pub variant: String,
    pub seed: u64,
    pub train: Record<TrainStats>,
    pub eval: Record<EvalResult>,
    /// The evaluations at the experiment's `curve` steps, before the end.
    #[serde(default)]
    pub curve: Vec<CurvePoint>,
    /// Where the run was trained, one entry per distinct host of its invocations, from its
    /// `provenance.json` (empty where that was not kept: runs copied from elsewhere without
    /// it). The bytes depend on the vector extension (docs/reproducibility.md), so a table
    /// over hosts names them.
    #[serde(default)]
    pub trained_on: Vec<TrainedOn>,
}

/// One host a run was trained on, as its provenance names it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainedOn {
    pub cpu: String,
    /// The vector extension gemm's kernels chose.
    pub simd: String,
    /// The commit of the binary.
    pub commit: String,
    /// The steps it trained from, in order.
    pub from_steps: Vec<usize>,
}

/// Everything `results.json` holds.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Results {
    pub config: ExperimentConfig,
    pub host: String,
    pub demos: Record<DemoStats>,
    /// The demonstrations of variants with their own number of expert episodes (`demos` in a
    /// `[[variant]]`), ascending; only those some run of this invocation trained on.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub variant_demos: Vec<Record<DemoStats>>,
    pub runs: Vec<RunResult>,
    pub best: Option<String>,
    pub sweep: Vec<Record<EvalResult>>,
    /// The best run in int8 (`[int8]`), once no run is pending.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub int8: Option<Int8Result>,
    /// Runs of the plan neither recorded nor chosen by `--only` this time: left for a later
    /// invocation (the table covers the others).
    #[serde(default)]
    pub pending: Vec<String>,
    /// Sum of the stages' wall times (training as recorded by the trainer: 0 for runs trained
    /// before it recorded time).
    pub wall_s: f64,
}

/// The best run quantized to int8: its file, its closed loop on the experiment's seeds and
/// sampler, and the firmware where `[int8] firmware` asks.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Int8Result {
    pub run: String,
    pub calib: usize,
    pub export: Record<ExportStats>,
    pub eval: Record<EvalResult>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub firmware: Option<Record<FirmwareFigures>>,
    /// Why the firmware asked for did not run (no QEMU, no Arm target, a failed build).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub firmware_missing: Option<String>,
}

fn run_name(variant: &str, seed: u64) -> String {
    format!("{variant}-seed{seed}")
}

fn mean_std(xs: &[f64]) -> (f64, f64) {
    let n = xs.len().max(1) as f64;
    let m = xs.iter().sum::<f64>() / n;
    let var = xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
    (m, var.sqrt())
}

/// Runs (or continues) the experiment of `config` in `out`. With `only` empty every run of the
/// plan is trained; otherwise only the runs named there are, and the others enter the results
/// if their records are in `out/stages` (copied from another host or an earlier invocation),
/// else they are left pending. The sweep waits until no run is pending.
pub fn run(config: &Path, out: &Path, only: &[String]) -> Result<Results> {
    let (cfg, _) = ExperimentConfig::load(config)?;
    let base = config
        .parent()
        .unwrap_or(Path::new("."))
        .join(&cfg.train_config);
    claim_out(&cfg, out)?;
    let eval_sampler = parse_sampler(&cfg.eval.scheduler, cfg.eval.steps)?;
    // Resolve every run's config first: a bad override fails before hours of training.
    let mut plan = Vec::new();
    for (v, seed) in cfg.plan() {
        let demos = demo_set_path(&cfg, out, cfg.episodes_of(v));
        plan.push((v, seed, cfg.run_config(&base, v, seed, &demos)?));
    }
    let names: Vec<String> = plan.iter().map(|(v, s, _)| run_name(&v.name, *s)).collect();
    for o in only {
        ensure!(
            names.contains(o),
            "--only {o}: the experiment {} has no such run (its runs: {})",
            config.display(),
            names.join(", ")
        );
    }
    let sweep_samplers = cfg.sweep.as_ref().map_or(Vec::new(), sweep_samplers);
    let other_sets = cfg.other_demo_sets();
    let n_stages = 1
        + other_sets.len()
        + plan
            .iter()
            .map(|p| 3 * (1 + curve_steps(&cfg, &p.2).len()))
            .sum::<usize>()
        + sweep_samplers.len()
        + cfg.int8.as_ref().map_or(0, |q| 2 + usize::from(q.firmware));
    let mut st = Stages::new(out, n_stages)?;
    let demos = record_demo_set(&mut st, &cfg, out, cfg.demos.episodes)?;
    // A variant's own demonstrations are recorded before the first run that trains on them.
    let mut variant_demos: Vec<Record<DemoStats>> = Vec::new();
    let mut runs = Vec::new();
    let mut pending = Vec::new();
    for ((v, seed, rc), name) in plan.iter().zip(&names) {
        let job = RunJob {
            cfg: &cfg,
            out,
            variant: &v.name,
            seed: *seed,
            run_config: rc,
            sampler: eval_sampler,
        };
        if only.is_empty() || only.contains(name) || job.recorded(&st)? {
            let n = cfg.episodes_of(v);
            if n != cfg.demos.episodes && variant_demos.iter().all(|d| d.result.episodes != n) {
                variant_demos.push(record_demo_set(&mut st, &cfg, out, n)?);
            }
            runs.push(job.run(&mut st)?);
        } else {
            eprintln!("{name}: not chosen by --only and not recorded, left for later");
            st.skip(3 * (1 + curve_steps(&cfg, rc).len()));
            pending.push(name.clone());
        }
    }
    st.skip(other_sets.len() - variant_demos.len());
    variant_demos.sort_by_key(|d| d.result.episodes);
    let best = best_run(&cfg, &runs);
    let mut sweep = Vec::new();
    if let (Some(b), true) = (&best, pending.is_empty()) {
        let model = out.join("models").join(format!("{b}.crwy"));
        let swept = |s: &SamplerConfig| {
            let tag = sampler_name(*s).to_lowercase();
            st.has(&format!("sweep-{b}-{tag}"))
        };
        // A run whose records were copied from another host has no model file here.
        ensure!(
            model.is_file() || sweep_samplers.iter().all(swept),
            "the sweep evaluates the best run, {b}, whose model {} is not here (its records \
             came from elsewhere): copy the model file there, or delete the run's stage records \
             under {} and rerun with --only {b} to train it again (bit for bit)",
            model.display(),
            out.join("stages").display()
        );
        for sampler in sweep_samplers {
            let tag = sampler_name(sampler).to_lowercase();
            sweep.push(st.run(
                &format!("sweep-{b}-{tag}"),
                &format!(
                    "evaluate {b} with {} on {} seeds",
                    sampler_name(sampler),
                    cfg.eval.episodes
                ),
                || {
                    eval_model(
                        &model,
                        sampler,
                        cfg.eval.episodes,
                        cfg.eval.seed,
                        0,
                        &out.join("sweep").join(b).join(&tag),
                    )
                },
            )?);
        }
    }
    let int8 = match (&cfg.int8, &best, pending.is_empty()) {
        (Some(q), Some(b), true) => Some(int8_of(&mut st, &cfg, q, out, b, eval_sampler)?),
        _ => None,
    };
    let wall_s = demos.wall_s
        + variant_demos.iter().map(|d| d.wall_s).sum::<f64>()
        + runs
            .iter()
            .map(|r| {
                let curve: f64 = r.curve.iter().map(|p| p.eval.wall_s).sum();
                r.train.result.train_wall_s + r.eval.wall_s + curve
            })
            .sum::<f64>()
        + sweep.iter().map(|s| s.wall_s).sum::<f64>()
        + int8.as_ref().map_or(0.0, |q| {
            q.export.wall_s + q.eval.wall_s + q.firmware.as_ref().map_or(0.0, |f| f.wall_s)
        });
    let results = Results {
        config: cfg,
        host: host_description(),
        demos,
        variant_demos,
        runs,
        best,
        sweep,
        int8,
        pending,
        wall_s,
    };
    write_atomic(
        &out.join("results.json"),
        serde_json::to_string_pretty(&results)?.as_bytes(),
    )?;
    write_atomic(
        &out.join("results.md"),
        results_markdown(&results, out)?.as_bytes(),
    )?;
    eprintln!("wrote {}", out.join("results.md").display());
    Ok(results)
}

/// Quantizes the best run `b` to int8 (calibrated on its own training windows), evaluates
/// it as the runs are, and runs the firmware where asked. Quantizing reads the run
/// directory, so records copied from elsewhere need the run trained here first.
fn int8_of(
    st: &mut Stages,
    cfg: &ExperimentConfig,
    q: &Int8Spec,
    out: &Path,
    b: &str,
    sampler: SamplerConfig,
) -> Result<Int8Result> {
    let run_dir = out.join("runs").join(b);
    let models = out.join("models");
    // The calibration count is in every name: another `calib` is another model, never the
    // records of an earlier one.
    let tag = int8_tag(b, q.calib);
    let (f32_model, model) = (
        models.join(format!("{b}.crwy")),
        models.join(format!("{tag}.crwy")),
    );
    let (export, eval, fw) = (
        format!("quantize-{tag}"),
        format!("eval-{tag}"),
        format!("firmware-{tag}"),
    );
    ensure!(
        crossway_train::train::RunDir(run_dir.clone())
            .config()
            .is_file()
            || (st.has(&export) && st.has(&eval) && (!q.firmware || st.has(&fw))),
        "[int8] quantizes the best run, {b}, whose run directory {} is not here (its records \
         came from elsewhere): delete the run's stage records under {} and rerun with --only \
         {b} to train it again (bit for bit)",
        run_dir.display(),
        out.join("stages").display()
    );
    let export = st.run(
        &export,
        &format!("quantize {b} to int8 ({} calibration windows)", q.calib),
        || export_stage(&run_dir, &model, Some(q.calib)),
    )?;
    let eval = st.run(
        &eval,
        &format!(
            "evaluate {b} in int8 on {} seeds ({})",
            cfg.eval.episodes,
            sampler_name(sampler)
        ),
        || {
            eval_model(
                &model,
                sampler,
                cfg.eval.episodes,
                cfg.eval.seed,
                1,
                &out.join("eval-int8").join(&tag),
            )
        },
    )?;
    // A host without QEMU or the Arm toolchain still gets its tables; the reason is reported.
    let (mut firmware, mut firmware_missing) = (None, None);
    if q.firmware {
        let m = crossway_firmware_sim::Machine::Mps2An500;
        let what = format!("{b} in int8 on QEMU {} ({})", m.name(), m.cpu());
        match st.run(&fw, &what, || firmware_stage(&model, &f32_model, m)) {
            Ok(rec) => firmware = Some(rec),
            Err(e) => {
                eprintln!("    skipped: {e:#}");
                firmware_missing = Some(format!("{e:#}"));
            }
        }
    }
    Ok(Int8Result {
        run: b.to_string(),
        calib: q.calib,
        export,
        eval,
        firmware,
        firmware_missing,
    })
}

/// What names the int8 model of run `run` calibrated on `calib` windows: its file
/// (`models/<tag>.crwy`), its stages and its evaluation's directory.
pub(crate) fn int8_tag(run: &str, calib: usize) -> String {
    format!("{run}-int8-calib{calib}")
}

/// The stage of the demonstrations of `episodes` expert episodes: `demos` for the
/// experiment's `[demos]`, `demos-<episodes>` for a variant's own number.
fn demo_set_stage(cfg: &ExperimentConfig, episodes: usize) -> String {
    if episodes == cfg.demos.episodes {
        "demos".to_string()
    } else {
        format!("demos-{episodes}")
    }
}

/// Where those demonstrations are recorded: `DIR/<stage>.zarr`.
fn demo_set_path(cfg: &ExperimentConfig, out: &Path, episodes: usize) -> PathBuf {
    out.join(format!("{}.zarr", demo_set_stage(cfg, episodes)))
}

/// Records (or reads the record of) the demonstrations of `episodes` expert episodes from
/// the experiment's first seed.
fn record_demo_set(
    st: &mut Stages,
    cfg: &ExperimentConfig,
    out: &Path,
    episodes: usize,
) -> Result<Record<DemoStats>> {
    let stage = demo_set_stage(cfg, episodes);
    let path = demo_set_path(cfg, out, episodes);
    st.run(
        &stage,
        &format!(
            "record {episodes} expert demonstrations (seeds from {})",
            cfg.demos.seed
        ),
        || demos_stage(&path, episodes, cfg.demos.seed),
    )
}

/// Creates `out` for the experiment, or checks that it holds this one: the experiment a
/// directory holds never changes under it.
fn claim_out(cfg: &ExperimentConfig, out: &Path) -> Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let stored = out.join("experiment.json");
    match std::fs::read(&stored) {
        Ok(b) => {
            let had: ExperimentConfig = serde_json::from_slice(&b)
                .with_context(|| format!("{}: invalid", stored.display()))?;
            if had.same_runs(cfg) {
                return Ok(());
            }
            ensure!(
                cfg.extends(&had),
                "{} holds another experiment ({}); choose another --out (an experiment may \
                 only gain variants after its last one)",
                out.display(),
                stored.display()
            );
            eprintln!(
                "{}: the experiment gains variant(s) {}",
                out.display(),
                cfg.variant[had.variant.len()..]
                    .iter()
                    .map(|v| v.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            );
            write_atomic(&stored, serde_json::to_string_pretty(cfg)?.as_bytes())
        }
        Err(_) => write_atomic(&stored, serde_json::to_string_pretty(cfg)?.as_bytes()),
    }
}

/// The experiment's learning-curve steps that lie before the end of a run's schedule.
fn curve_steps(cfg: &ExperimentConfig, rc: &crossway_train::train::Config) -> Vec<usize> {
    let steps = rc.train.steps;
    cfg.curve.iter().copied().filter(|&s| s < steps).collect()
}

/// The sweep's samplers: DDIM at each of its step counts, then DDPM.
fn sweep_samplers(s: &SweepSpec) -> Vec<SamplerConfig> {
    s.ddim_steps
        .iter()
        .map(|&k| SamplerConfig {
            kind: SchedulerKind::Ddim,
            steps: k,
        })
        .chain(s.ddpm_steps.map(|k| SamplerConfig {
            kind: SchedulerKind::Ddpm,
            steps: k,
        }))
        .collect()
}

/// One run of the plan: a variant with a training seed.
struct RunJob<'a> {
    cfg: &'a ExperimentConfig,
    out: &'a Path,
    variant: &'a str,
    seed: u64,
    run_config: &'a crossway_train::train::Config,
    sampler: SamplerConfig,
}

impl RunJob<'_> {
    /// Whether every stage of the run (each curve point and the end) is recorded, so that
    /// [`RunJob::run`] only reads records.
    fn recorded(&self, st: &Stages) -> Result<bool> {
        let name = run_name(self.variant, self.seed);
        let mut tags: Vec<String> = curve_steps(self.cfg, self.run_config)
            .iter()
            .map(|s| format!("{name}-step{s}"))
            .collect();
        tags.push(name);
        for tag in &tags {
            if st.get::<TrainStats>(&format!("train-{tag}"))?.is_none()
                || !st.has(&format!("export-{tag}"))
                || st.get::<EvalResult>(&format!("eval-{tag}"))?.is_none()
            {
                return Ok(false);
            }
        }
        Ok(true)
    }

    /// Trains, exports and evaluates at each curve step, then at the end: a stopped run
    /// continues bit for bit (docs/reproducibility.md), so the points cost only their
    /// evaluations.
    fn run(&self, st: &mut Stages) -> Result<RunResult> {
        let mut curve = Vec::new();
        for step in curve_steps(self.cfg, self.run_config) {
            let (train, eval) = self.point(st, Some(step))?;
            curve.push(CurvePoint { step, train, eval });
        }
        let (train, eval) = self.point(st, None)?;
        Ok(RunResult {
            variant: self.variant.to_string(),
            seed: self.seed,
            train,
            eval,
            curve,
            trained_on: self.trained_on()?,
        })
    }

    /// The hosts of the run's provenance. The run directory's `provenance.json` is copied
    /// beside the stage records (`stages/provenance-<run>.json`), so that records copied to
    /// another place keep it; without a run directory that copy is read.
    fn trained_on(&self) -> Result<Vec<TrainedOn>> {
        let name = run_name(self.variant, self.seed);
        let kept = self
            .out
            .join("stages")
            .join(format!("provenance-{name}.json"));
        let live = crossway_train::train::RunDir(self.out.join("runs").join(&name)).provenance();
        let read = |path: &Path| match std::fs::read(path) {
            Ok(b) => Ok(Some(b)),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(e).with_context(|| format!("reading {}", path.display())),
        };
        let (bytes, from) = match (read(&live)?, read(&kept)?) {
            (Some(b), had) => {
                if had.as_deref() != Some(&b[..]) {
                    write_atomic(&kept, &b)?;
                }
                (b, &live)
            }
            (None, Some(b)) => (b, &kept),
            (None, None) => return Ok(Vec::new()),
        };
        let p: Provenance = serde_json::from_slice(&bytes)
            .with_context(|| format!("{}: invalid provenance", from.display()))?;
        Ok(hosts_of(&p))
    }

    /// The run trained to `step` (its end with none), exported and evaluated.
    fn point(
        &self,
        st: &mut Stages,
        step: Option<usize>,
    ) -> Result<(Record<TrainStats>, Record<EvalResult>)> {
        let (cfg, out, rc) = (self.cfg, self.out, self.run_config);
        let name = run_name(self.variant, self.seed);
        let run_dir = out.join("runs").join(&name);
        let (tag, what) = match step {
            Some(s) => (
                format!("{name}-step{s}"),
                format!("{name} to step {s} of {}", rc.train.steps),
            ),
            None => (name.clone(), format!("{name} ({} steps)", rc.train.steps)),
        };
        let train = st.run(&format!("train-{tag}"), &format!("train {what}"), || {
            train_stage(rc, &run_dir, step)
        })?;
        let model = out.join("models").join(format!("{tag}.crwy"));
        st.run(&format!("export-{tag}"), &format!("export {tag}"), || {
            export_stage(&run_dir, &model, None)
        })?;
        let eval_dir = match step {
            Some(s) => out.join("eval").join(&name).join(format!("step-{s}")),
            None => out.join("eval").join(&name),
        };
        let eval = st.run(
            &format!("eval-{tag}"),
            &format!(
                "evaluate {tag} on {} seeds ({})",
                cfg.eval.episodes,
                sampler_name(self.sampler)
            ),
            || {
                eval_model(
                    &model,
                    self.sampler,
                    cfg.eval.episodes,
                    cfg.eval.seed,
                    1,
                    &eval_dir,
                )
            },
        )?;
        Ok((train, eval))
    }
}

/// The distinct (CPU, vector extension, commit) of a run's invocations, in order.
fn hosts_of(p: &Provenance) -> Vec<TrainedOn> {
    let mut hosts: Vec<TrainedOn> = Vec::new();
    for inv in &p.invocations {
        match hosts
            .iter_mut()
            .find(|h| h.cpu == inv.cpu && h.simd == inv.simd.gemm && h.commit == inv.commit)
        {
            Some(h) => h.from_steps.push(inv.from_step),
            None => hosts.push(TrainedOn {
                cpu: inv.cpu.clone(),
                simd: inv.simd.gemm.clone(),
                commit: inv.commit.clone(),
                from_steps: vec![inv.from_step],
            }),
        }
    }
    hosts
}

/// The best variant by mean score over seeds, and its best run.
fn best_run(cfg: &ExperimentConfig, runs: &[RunResult]) -> Option<String> {
    let mut best = None;
    let mut best_mean = f64::NEG_INFINITY;
    for v in &cfg.variant {
        let scores: Vec<f64> = runs
            .iter()
            .filter(|r| r.variant == v.name)
            .map(|r| r.eval.result.summary.score)
            .collect();
        let (m, _) = mean_std(&scores);
        if m > best_mean {
            best_mean = m;
            best = runs
                .iter()
                .filter(|r| r.variant == v.name)
                .max_by(|a, b| {
                    a.eval
                        .result
                        .summary
                        .score
                        .total_cmp(&b.eval.result.summary.score)
                })
                .map(|r| run_name(&v.name, r.seed));
        }
    }
    best
}
