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

use super::format::{host_description, minutes, score_vs_steps, StepPoint};
use super::stages::{
    demos_stage, eval_model, export_stage, sampler_name, train_stage, DemoStats, EvalResult,
    Record, Stages, TrainStats,
};
use crate::model_io::write_atomic;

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
        let most = crate::eval::MAX_EPISODES;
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
            .map(|r| r.train.result.train_wall_s + r.eval.wall_s)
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
         deviation over the training seeds {:?}. Wall time of the timed stages (demonstrations, \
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
}
