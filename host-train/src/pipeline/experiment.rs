//! `crossway experiment`: the paper's comparison. Every variant (a set of trainer overrides,
//! e.g. `decoder.design = "baseline"`) is trained with every training seed on the same
//! demonstrations, exported, and evaluated on the same Push-T seeds; then the best model is
//! evaluated against the number of denoising steps. Writes `results.md` (mean ± standard
//! deviation over training seeds, as the paper's tables), `results.json` and
//! `score_vs_steps.png`.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{bail, ensure, Context, Result};
use crossway_core::sampler::SamplerConfig;
use crossway_core::schedule::SchedulerKind;
use serde::{Deserialize, Serialize};

use super::format::{
    host_description, minutes, score_vs_steps, score_vs_training, PlotPoint, StepPoint,
};
use super::stages::{
    demos_stage, eval_model, export_stage, sampler_name, train_stage, DemoStats, EvalResult,
    Record, Stages, TrainStats,
};
use crossway_host_common::files::write_atomic;

/// `experiment.toml`.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ExperimentConfig {
    pub name: String,
    /// The trainer config every run starts from, relative to the experiment file.
    pub train_config: PathBuf,
    /// Training seeds (`train.seed`); every variant is trained with each.
    pub seeds: Vec<u64>,
    pub demos: DemosSpec,
    pub variant: Vec<Variant>,
    pub eval: EvalSpec,
    pub sweep: Option<SweepSpec>,
    /// Steps at which every run is also exported and evaluated on its way to the end of its
    /// schedule: a learning curve along one run, as the reference's intermediate checkpoints.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub curve: Vec<usize>,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct DemosSpec {
    pub episodes: usize,
    pub seed: u32,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Variant {
    pub name: String,
    /// Trainer overrides, as `crossway train --set`.
    #[serde(default)]
    pub set: Vec<String>,
    /// Training seeds of this variant alone, instead of the experiment's `seeds`; such
    /// variants train after the grid of the others, so the main comparison comes first.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seeds: Option<Vec<u64>>,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct EvalSpec {
    pub episodes: usize,
    pub seed: u32,
    pub scheduler: String,
    pub steps: u32,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SweepSpec {
    pub ddim_steps: Vec<u32>,
    /// Also DDPM with this many steps (the training schedule's 100).
    pub ddpm_steps: Option<u32>,
}

fn parse_sampler(kind: &str, steps: u32) -> Result<SamplerConfig> {
    let kind = match kind.to_ascii_lowercase().as_str() {
        "ddim" => SchedulerKind::Ddim,
        "ddpm" => SchedulerKind::Ddpm,
        k => bail!("eval.scheduler = {k:?}: ddim or ddpm"),
    };
    // The trainer's exports use the core's default schedule.
    let schedule = crossway_core::schedule::Schedule::new(&Default::default())?;
    schedule
        .timesteps(steps)
        .map_err(|e| anyhow::anyhow!("{steps} denoising steps: {e}"))?;
    Ok(SamplerConfig { kind, steps })
}

impl ExperimentConfig {
    pub fn load(path: &Path) -> Result<(Self, crate::train::Config)> {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        let cfg: ExperimentConfig =
            toml::from_str(&text).with_context(|| format!("{}: invalid", path.display()))?;
        ensure!(!cfg.seeds.is_empty(), "{}: seeds is empty", path.display());
        ensure!(
            !cfg.variant.is_empty(),
            "{}: no [[variant]] tables",
            path.display()
        );
        let most = crossway_pusht::eval::MAX_EPISODES;
        for (key, n) in [
            ("eval.episodes", cfg.eval.episodes),
            ("demos.episodes", cfg.demos.episodes),
        ] {
            ensure!(
                (1..=most).contains(&n),
                "{}: {key} = {n} is outside 1..={most}",
                path.display()
            );
        }
        for (i, v) in cfg.variant.iter().enumerate() {
            ensure!(
                !v.name.is_empty()
                    && v.name
                        .chars()
                        .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_'),
                "{}: variant {i} name {:?}: use letters, digits, - and _",
                path.display(),
                v.name
            );
            ensure!(
                v.seeds.as_ref().is_none_or(|s| !s.is_empty()),
                "{}: variant {:?}: seeds is empty",
                path.display(),
                v.name
            );
            ensure!(
                cfg.variant[..i].iter().all(|w| w.name != v.name),
                "{}: variant name {:?} is used twice",
                path.display(),
                v.name
            );
        }
        parse_sampler(&cfg.eval.scheduler, cfg.eval.steps)
            .with_context(|| path.display().to_string())?;
        let base = path
            .parent()
            .unwrap_or(Path::new("."))
            .join(&cfg.train_config);
        let train = crate::train::Config::load(Some(&base), &[])
            .with_context(|| format!("{}: train_config", path.display()))?;
        // Every variant's overrides, before the first run trains.
        for v in &cfg.variant {
            cfg.run_config(&base, v, cfg.seeds[0], Path::new("demos.zarr"))
                .with_context(|| path.display().to_string())?;
        }
        ensure!(
            cfg.curve.windows(2).all(|w| w[0] < w[1]) && cfg.curve.first().is_none_or(|&s| s > 0),
            "{}: curve = {:?}: steps must be positive and increasing",
            path.display(),
            cfg.curve
        );
        if let Some(sweep) = &cfg.sweep {
            for &steps in sweep.ddim_steps.iter().chain(&sweep.ddpm_steps) {
                parse_sampler("ddim", steps)
                    .with_context(|| format!("{}: sweep", path.display()))?;
            }
        }
        Ok((cfg, train))
    }

    /// The trainer config of one run: the base file, the variant's overrides, the seed and
    /// the experiment's dataset.
    pub fn run_config(
        &self,
        base: &Path,
        variant: &Variant,
        seed: u64,
        demos: &Path,
    ) -> Result<crate::train::Config> {
        let mut sets = variant.set.clone();
        sets.push(format!("train.seed = {seed}"));
        sets.push(format!("data.path = {:?}", demos.display().to_string()));
        crate::train::Config::load(Some(base), &sets)
            .with_context(|| format!("variant {}, seed {seed}", variant.name))
    }

    /// Every run in training order: each seed of `seeds` with every variant that has no seeds
    /// of its own, then the variants with their own seeds.
    pub fn plan(&self) -> Vec<(&Variant, u64)> {
        let grid = self.seeds.iter().flat_map(|&seed| {
            self.variant
                .iter()
                .filter(|v| v.seeds.is_none())
                .map(move |v| (v, seed))
        });
        let own = self
            .variant
            .iter()
            .flat_map(|v| v.seeds.iter().flatten().map(move |&seed| (v, seed)));
        grid.chain(own).collect()
    }
}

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
}

/// Everything `results.json` holds.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Results {
    pub config: ExperimentConfig,
    pub host: String,
    pub demos: Record<DemoStats>,
    pub runs: Vec<RunResult>,
    pub best: Option<String>,
    pub sweep: Vec<Record<EvalResult>>,
    /// Sum of the stages' wall times (training as recorded by the trainer: 0 for runs trained
    /// before it recorded time).
    pub wall_s: f64,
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

/// Runs (or continues) the experiment of `config` in `out`.
pub fn run(config: &Path, out: &Path) -> Result<Results> {
    let (cfg, _) = ExperimentConfig::load(config)?;
    let base = config
        .parent()
        .unwrap_or(Path::new("."))
        .join(&cfg.train_config);
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    // The experiment a directory holds never changes under it.
    let stored = out.join("experiment.json");
    match std::fs::read(&stored) {
        Ok(b) => {
            let had: ExperimentConfig = serde_json::from_slice(&b)
                .with_context(|| format!("{}: invalid", stored.display()))?;
            ensure!(
                had == cfg,
                "{} holds another experiment ({}); choose another --out",
                out.display(),
                stored.display()
            );
        }
        Err(_) => write_atomic(&stored, serde_json::to_string_pretty(&cfg)?.as_bytes())?,
    }
    let eval_sampler = parse_sampler(&cfg.eval.scheduler, cfg.eval.steps)?;
    let demos_path = out.join("demos.zarr");
    // Resolve every run's config first: a bad override fails before hours of training.
    let mut plan = Vec::new();
    for (v, seed) in cfg.plan() {
        plan.push((v, seed, cfg.run_config(&base, v, seed, &demos_path)?));
    }
    let points = |rc: &crate::train::Config| -> Vec<usize> {
        let steps = rc.train.steps;
        cfg.curve.iter().copied().filter(|&s| s < steps).collect()
    };
    let n_sweep = cfg.sweep.as_ref().map_or(0, |s| {
        s.ddim_steps.len() + usize::from(s.ddpm_steps.is_some())
    });
    let n_stages = 1
        + plan
            .iter()
            .map(|p| 3 * (1 + points(&p.2).len()))
            .sum::<usize>()
        + n_sweep;
    let mut st = Stages::new(out, n_stages)?;
    let demos = st.run(
        "demos",
        &format!(
            "record {} expert demonstrations (seeds from {})",
            cfg.demos.episodes, cfg.demos.seed
        ),
        || demos_stage(&demos_path, cfg.demos.episodes, cfg.demos.seed),
    )?;
    let mut runs = Vec::new();
    for (v, seed, rc) in &plan {
        let name = run_name(&v.name, *seed);
        let run_dir = out.join("runs").join(&name);
        // Train, export and evaluate at each curve step, then at the end: a stopped run
        // continues bit for bit (docs/reproducibility.md), so the points cost only their
        // evaluations.
        let mut curve = Vec::new();
        for step in points(rc).into_iter().map(Some).chain([None]) {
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
                    sampler_name(eval_sampler)
                ),
                || {
                    eval_model(
                        &model,
                        eval_sampler,
                        cfg.eval.episodes,
                        cfg.eval.seed,
                        1,
                        &eval_dir,
                    )
                },
            )?;
            match step {
                Some(step) => curve.push(CurvePoint { step, train, eval }),
                None => runs.push(RunResult {
                    variant: v.name.clone(),
                    seed: *seed,
                    train,
                    eval,
                    curve: std::mem::take(&mut curve),
                }),
            }
        }
    }
    // The best variant by mean score over seeds, and its best run.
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
    let mut sweep = Vec::new();
    if let (Some(s), Some(b)) = (&cfg.sweep, &best) {
        let model = out.join("models").join(format!("{b}.crwy"));
        let samplers = s
            .ddim_steps
            .iter()
            .map(|&k| SamplerConfig {
                kind: SchedulerKind::Ddim,
                steps: k,
            })
            .chain(s.ddpm_steps.map(|k| SamplerConfig {
                kind: SchedulerKind::Ddpm,
                steps: k,
            }));
        for sampler in samplers {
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
    let wall_s = demos.wall_s
        + runs
            .iter()
            .map(|r| {
                let curve: f64 = r.curve.iter().map(|p| p.eval.wall_s).sum();
                r.train.result.train_wall_s + r.eval.wall_s + curve
            })
            .sum::<f64>()
        + sweep.iter().map(|s| s.wall_s).sum::<f64>();
    let results = Results {
        config: cfg,
        host: host_description(),
        demos,
        runs,
        best,
        sweep,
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

/// The paper-style table and the sweep, as markdown (figures next to it in `out`).
pub fn results_markdown(r: &Results, out: &Path) -> Result<String> {
    let c = &r.config;
    let mut t = String::new();
    writeln!(t, "# Experiment `{}`\n", c.name)?;
    writeln!(
        t,
        "Host: {}. Demonstrations: {} expert episodes (seeds from {}), {} kept. Every run is \
         evaluated on the same {} Push-T seeds from {} with {}; scores are mean ± standard \
         deviation over the training seeds {:?} (unless a variant names its own). Wall time of the timed stages (demonstrations, \
         training as recorded by the trainer, evaluations): {:.0} min.\n",
        r.host,
        c.demos.episodes,
        c.demos.seed,
        r.demos.result.kept,
        c.eval.episodes,
        c.eval.seed,
        sampler_name(parse_sampler(&c.eval.scheduler, c.eval.steps)?),
        c.seeds,
        r.wall_s / 60.0
    )?;
    writeln!(
        t,
        "| variant | score (mean ± std over seeds) | success rate | per-seed scores | val diffusion loss | val image recon | train time per run |\n|---|---|---|---|---|---|---|"
    )?;
    for v in &c.variant {
        let rs: Vec<&RunResult> = r.runs.iter().filter(|x| x.variant == v.name).collect();
        let scores: Vec<f64> = rs.iter().map(|x| x.eval.result.summary.score).collect();
        let succ: Vec<f64> = rs
            .iter()
            .map(|x| x.eval.result.summary.success_rate)
            .collect();
        let (m, s) = mean_std(&scores);
        let (sm, ss) = mean_std(&succ);
        let per: Vec<String> = scores.iter().map(|x| format!("{x:.3}")).collect();
        let vd: Vec<f64> = rs
            .iter()
            .filter_map(|x| x.train.result.val_diffusion.map(f64::from))
            .collect();
        let vr: Vec<f64> = rs
            .iter()
            .filter_map(|x| x.train.result.val_recon_image.map(f64::from))
            .collect();
        // 0: trained before the trainer recorded its time.
        let tt: Vec<f64> = rs
            .iter()
            .map(|x| x.train.result.train_wall_s)
            .filter(|&s| s > 0.0)
            .collect();
        let train_time = if tt.is_empty() {
            "not recorded".to_string()
        } else {
            minutes(mean_std(&tt).0)
        };
        let opt = |xs: &[f64]| {
            if xs.is_empty() {
                "-".to_string()
            } else {
                let (m, s) = mean_std(xs);
                format!("{m:.4} ± {s:.4}")
            }
        };
        writeln!(
            t,
            "| {} | **{m:.3} ± {s:.3}** | {sm:.2} ± {ss:.2} | {} | {} | {} | {} |",
            v.name,
            per.join(", "),
            opt(&vd),
            opt(&vr),
            train_time
        )?;
    }
    writeln!(
        t,
        "\nVariants (trainer overrides on `{}`):\n",
        c.train_config.display()
    )?;
    for v in &c.variant {
        writeln!(t, "- `{}`: `{}`", v.name, v.set.join("`, `"))?;
    }
    comparison_markdown(r, &mut t)?;
    learning_curve_markdown(r, out, &mut t)?;
    if let Some(b) = &r.best {
        writeln!(
            t,
            "\n## Score against denoising steps\n\nThe best variant's best run, `{b}`, on the \
             same {} seeds:\n",
            c.eval.episodes
        )?;
        let mut pts: Vec<StepPoint> = r.sweep.iter().map(|s| StepPoint::of(&s.result)).collect();
        if let Some(main) = r.runs.iter().find(|x| run_name(&x.variant, x.seed) == *b) {
            pts.push(StepPoint::of(&main.eval.result));
        }
        pts.sort_by_key(|p| (p.ddpm, p.steps));
        pts.dedup_by_key(|p| (p.ddpm, p.steps));
        if !pts.is_empty() {
            score_vs_steps(
                &[(b.clone(), pts.clone())],
                "Push-T score vs denoising steps",
                &out.join("score_vs_steps.png"),
            )?;
            writeln!(t, "![score vs steps](score_vs_steps.png)\n")?;
            writeln!(t, "| sampler | score (± 95% CI over episodes) |\n|---|---|")?;
            for p in &pts {
                writeln!(
                    t,
                    "| {}-{} | {:.3} ± {:.3} |",
                    if p.ddpm { "DDPM" } else { "DDIM" },
                    p.steps,
                    p.score,
                    p.ci95
                )?;
            }
        }
    }
    Ok(t)
}

/// Final scores of one variant's runs, in training order.
fn variant_scores(r: &Results, variant: &str) -> Vec<f64> {
    r.runs
        .iter()
        .filter(|x| x.variant == variant)
        .map(|x| x.eval.result.summary.score)
        .collect()
}

/// Every variant against the first (the reference): the difference of mean scores with
/// Welch's 95% interval over training seeds.
fn comparison_markdown(r: &Results, t: &mut String) -> Result<()> {
    let Some((reference, others)) = r.config.variant.split_first() else {
        return Ok(());
    };
    let base = variant_scores(r, &reference.name);
    if base.is_empty() || others.is_empty() {
        return Ok(());
    }
    writeln!(
        t,
        "
## Against `{}`

The difference of mean scores over training seeds, with its 95% \
         confidence interval and two-sided p-value from Welch's t-test (unequal variances; the \
         seeds' scores as the samples, each a mean over the same {} episodes). An interval \
         that contains 0 means the seeds cannot tell the two apart.\n",
        reference.name, r.config.eval.episodes
    )?;
    writeln!(
        t,
        "| variant | seeds | difference | 95% interval | p |\n|---|---|---|---|---|"
    )?;
    for v in others {
        let xs = variant_scores(r, &v.name);
        if xs.is_empty() {
            continue;
        }
        match super::stats::welch(&xs, &base) {
            Some(w) => writeln!(
                t,
                "| {} | {} | **{:+.3}** | {:+.3} to {:+.3} | {:.2} |",
                v.name,
                xs.len(),
                w.diff,
                w.ci95.0,
                w.ci95.1,
                w.p
            )?,
            None => writeln!(
                t,
                "| {} | {} | {:+.3} | - (one seed, or no spread) | - |",
                v.name,
                xs.len(),
                mean_std(&xs).0 - mean_std(&base).0
            )?,
        }
    }
    Ok(())
}

/// Score against training steps for every variant (mean ± std over seeds at each of the
/// experiment's curve steps and at the end), as a table and `learning_curve.png`.
fn learning_curve_markdown(r: &Results, out: &Path, t: &mut String) -> Result<()> {
    if r.config.curve.is_empty() {
        return Ok(());
    }
    // Each variant's (step, scores over seeds), the end of the schedule last.
    let mut series = Vec::new();
    let mut steps: Vec<usize> = Vec::new();
    for v in &r.config.variant {
        let runs: Vec<&RunResult> = r.runs.iter().filter(|x| x.variant == v.name).collect();
        let mut at: Vec<(usize, Vec<f64>)> = Vec::new();
        for run in &runs {
            let points = run.curve.iter().map(|p| (p.step, &p.eval.result));
            let end = std::iter::once((run.train.result.steps, &run.eval.result));
            for (step, e) in points.chain(end) {
                match at.iter_mut().find(|(s, _)| *s == step) {
                    Some((_, xs)) => xs.push(e.summary.score),
                    None => at.push((step, vec![e.summary.score])),
                }
            }
        }
        at.sort_by_key(|(s, _)| *s);
        steps.extend(at.iter().map(|(s, _)| *s));
        if !at.is_empty() {
            series.push((v.name.clone(), runs.len(), at));
        }
    }
    if series.is_empty() {
        return Ok(());
    }
    steps.sort_unstable();
    steps.dedup();
    writeln!(
        t,
        "\n## Learning curve\n\nScore (mean ± std over training seeds) at steps of each run's \
         schedule: the runs are exported and evaluated on their way, so every point is the \
         same run at an earlier step.\n\n![learning curve](learning_curve.png)\n"
    )?;
    let head: Vec<String> = steps.iter().map(|s| format!("step {s}")).collect();
    writeln!(t, "| variant | {} |", head.join(" | "))?;
    writeln!(t, "|---|{}", "---|".repeat(steps.len()))?;
    let mut plot = Vec::new();
    for (name, n, at) in &series {
        let cells: Vec<String> = steps
            .iter()
            .map(|s| match at.iter().find(|(x, _)| x == s) {
                Some((_, xs)) if xs.len() > 1 => {
                    let (m, sd) = mean_std(xs);
                    format!("{m:.3} ± {sd:.3}")
                }
                Some((_, xs)) => format!("{:.3}", xs[0]),
                None => "-".into(),
            })
            .collect();
        writeln!(t, "| {name} | {} |", cells.join(" | "))?;
        let pts = at
            .iter()
            .map(|(s, xs)| {
                let (m, sd) = mean_std(xs);
                PlotPoint {
                    x: *s as f64,
                    y: m,
                    err: if xs.len() > 1 { sd } else { 0.0 },
                    apart: false,
                }
            })
            .collect();
        let seeds = if *n == 1 { "seed" } else { "seeds" };
        plot.push((format!("{name} ({n} {seeds})"), pts));
    }
    score_vs_training(
        &plot,
        "Push-T score vs training steps (± std over seeds)",
        &out.join("learning_curve.png"),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn repo() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
    }

    #[test]
    fn the_committed_experiment_resolves_every_run() {
        let path = repo().join("experiments/pusht-edge/experiment.toml");
        let (cfg, _) = ExperimentConfig::load(&path).unwrap();
        let base = path.parent().unwrap().join(&cfg.train_config);
        let demos = Path::new("x/demos.zarr");
        let designs: Vec<_> = cfg
            .variant
            .iter()
            .map(|v| {
                let rc = cfg.run_config(&base, v, 2, demos).unwrap();
                assert_eq!(rc.train.seed, 2);
                assert_eq!(rc.data.path, demos);
                assert_eq!(rc.preset, "edge");
                rc.decoder.design
            })
            .collect();
        assert_eq!(designs.len(), 2);
        assert_ne!(designs[0], designs[1], "the variants must differ");
        assert!(cfg.seeds.len() >= 3 && cfg.eval.episodes >= 50);
    }

    #[test]
    fn bad_experiment_files_name_the_problem() {
        let dir = std::env::temp_dir().join(format!("crossway-exp-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("train.toml"), "preset = \"edge\"\n").unwrap();
        let good = "name = \"x\"\ntrain_config = \"train.toml\"\nseeds = [0]\n\
                    [demos]\nepisodes = 2\nseed = 0\n\
                    [[variant]]\nname = \"a\"\nset = ['decoder.design = \"a\"']\n\
                    [eval]\nepisodes = 1\nseed = 0\nscheduler = \"ddim\"\nsteps = 4\n";
        let cases = [
            (good.replace("seeds = [0]", "seeds = []"), "seeds is empty"),
            (good.replace("name = \"a\"", "name = \"a b\""), "\"a b\""),
            (good.replace("\"ddim\"", "\"euler\""), "euler"),
            (
                good.replace("seeds = [0]", "seeds = [0]\ncolour = 1"),
                "colour",
            ),
            (good.replace("train.toml", "missing.toml"), "missing.toml"),
        ];
        for (text, needle) in cases {
            let p = dir.join("e.toml");
            std::fs::write(&p, &text).unwrap();
            let e = format!("{:#}", ExperimentConfig::load(&p).unwrap_err());
            assert!(e.contains(needle), "{needle:?} not in {e}");
        }
        // An override the trainer rejects fails when the file is read, before any run trains.
        let p = dir.join("e.toml");
        std::fs::write(&p, good.replace("decoder.design", "decoder.desing")).unwrap();
        let e = format!("{:#}", ExperimentConfig::load(&p).unwrap_err());
        assert!(e.contains("desing") && e.contains("variant a"), "{e}");
        // So does a sampler the schedule cannot take.
        std::fs::write(&p, good.replace("steps = 4", "steps = 500")).unwrap();
        let e = format!("{:#}", ExperimentConfig::load(&p).unwrap_err());
        assert!(e.contains("500 denoising steps"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    fn parse(text: &str) -> ExperimentConfig {
        toml::from_str(text).unwrap()
    }

    const TWO_VARIANTS: &str = "name = \"x\"\ntrain_config = \"train.toml\"\nseeds = [0, 1]\n\
        [demos]\nepisodes = 2\nseed = 0\n\
        [[variant]]\nname = \"base\"\n\
        [[variant]]\nname = \"extra\"\nseeds = [5]\n\
        [[variant]]\nname = \"a\"\n\
        [eval]\nepisodes = 1\nseed = 0\nscheduler = \"ddim\"\nsteps = 4\n";

    #[test]
    fn variants_with_their_own_seeds_train_after_the_grid() {
        let cfg = parse(TWO_VARIANTS);
        let plan: Vec<String> = cfg
            .plan()
            .iter()
            .map(|(v, seed)| run_name(&v.name, *seed))
            .collect();
        assert_eq!(
            plan,
            [
                "base-seed0",
                "a-seed0",
                "base-seed1",
                "a-seed1",
                "extra-seed5"
            ]
        );
        // An experiment stored before variants could have seeds reads back equal.
        let json =
            serde_json::to_string(&parse(&TWO_VARIANTS.replace("seeds = [5]\n", ""))).unwrap();
        assert!(
            !json.contains("\"seeds\":null") && !json.contains("curve"),
            "{json}"
        );
    }

    #[test]
    fn curve_steps_and_variant_seeds_are_checked() {
        let dir = std::env::temp_dir().join(format!("crossway-exp-curve-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("train.toml"), "preset = \"edge\"\n").unwrap();
        let p = dir.join("e.toml");
        for (text, needle) in [
            (
                TWO_VARIANTS.replace("seeds = [5]", "seeds = []"),
                "variant \"extra\": seeds is empty",
            ),
            (
                TWO_VARIANTS.replace("[demos]", "curve = [200, 100]\n[demos]"),
                "curve = [200, 100]",
            ),
            (
                TWO_VARIANTS.replace("[demos]", "curve = [0]\n[demos]"),
                "curve = [0]",
            ),
        ] {
            std::fs::write(&p, text).unwrap();
            let e = format!("{:#}", ExperimentConfig::load(&p).unwrap_err());
            assert!(e.contains(needle), "{needle:?} not in {e}");
        }
        std::fs::write(
            &p,
            TWO_VARIANTS.replace("[demos]", "curve = [100, 200]\n[demos]"),
        )
        .unwrap();
        assert_eq!(ExperimentConfig::load(&p).unwrap().0.curve, [100, 200]);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    fn run_result(variant: &str, seed: u64, scores: &[(usize, f64)]) -> RunResult {
        let eval = |score: f64| Record {
            wall_s: 1.0,
            result: EvalResult {
                model: PathBuf::from("m.crwy"),
                scheduler: "ddim".into(),
                steps: 10,
                seed: 0,
                summary: crossway_pusht::eval::Summary {
                    episodes: 50,
                    score,
                    score_std: 0.1,
                    score_ci95: 0.03,
                    success_rate: 0.0,
                    success_ci95: 0.0,
                    mean_steps: 300.0,
                },
            },
        };
        let train = |steps: usize| Record {
            wall_s: 1.0,
            result: TrainStats {
                steps,
                train_wall_s: 1.0,
                first_loss: 1.0,
                last_loss: 0.1,
                last_diffusion: 0.1,
                last_recon_image: None,
                val_diffusion: None,
                val_recon_image: None,
            },
        };
        let (&(end, last), points) = scores.split_last().unwrap();
        RunResult {
            variant: variant.into(),
            seed,
            train: train(end),
            eval: eval(last),
            curve: points
                .iter()
                .map(|&(step, s)| CurvePoint {
                    step,
                    train: train(step),
                    eval: eval(s),
                })
                .collect(),
        }
    }

    #[test]
    fn the_results_compare_every_variant_with_the_first_and_draw_the_curve() {
        let mut cfg = parse(TWO_VARIANTS);
        cfg.curve = vec![100];
        // The SciPy case of stats::welch: a = 0.362, 0.386, 0.483 against 0.336, 0.412, 0.426.
        let runs = vec![
            run_result("base", 0, &[(100, 0.2), (200, 0.336)]),
            run_result("a", 0, &[(100, 0.3), (200, 0.362)]),
            run_result("base", 1, &[(100, 0.3), (200, 0.412)]),
            run_result("a", 1, &[(100, 0.3), (200, 0.386)]),
            run_result("base", 2, &[(100, 0.4), (200, 0.426)]),
            run_result("a", 2, &[(100, 0.3), (200, 0.483)]),
            run_result("extra", 5, &[(100, 0.1), (200, 0.5)]),
        ];
        let r = Results {
            config: cfg,
            host: "test".into(),
            demos: Record {
                wall_s: 1.0,
                result: DemoStats {
                    episodes: 2,
                    kept: 2,
                    steps: 100,
                    expert_score: 1.0,
                    expert_successes: 2,
                },
            },
            runs,
            best: None,
            sweep: vec![],
            wall_s: 1.0,
        };
        let dir = std::env::temp_dir().join(format!("crossway-exp-md-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let md = results_markdown(&r, &dir).unwrap();
        assert!(
            md.contains("| a | 3 | **+0.019** | -0.114 to +0.152 | 0.70 |"),
            "{md}"
        );
        assert!(md.contains("| extra | 1 | +0.109 | - (one seed"), "{md}");
        assert!(md.contains("| variant | step 100 | step 200 |"), "{md}");
        assert!(
            md.contains("| base | 0.300 ± 0.100 | 0.391 ± 0.048 |"),
            "{md}"
        );
        assert!(md.contains("| extra | 0.100 | 0.500 |"), "{md}");
        let png = std::fs::read(dir.join("learning_curve.png")).unwrap();
        assert_eq!(&png[1..4], b"PNG");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
