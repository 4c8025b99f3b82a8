//! `experiment.toml`: the variants, seeds, demonstrations, evaluation and sweep of an
//! experiment, checked whole before the first run trains.

use std::path::{Path, PathBuf};

use anyhow::{bail, ensure, Context, Result};
use crossway_core::sampler::SamplerConfig;
use crossway_core::schedule::SchedulerKind;
use serde::{Deserialize, Serialize};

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
    /// Published or separately measured learning curves drawn beside the runs' (the PyTorch
    /// reference of the same model, say). They change only the report, never a run.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub reference: Vec<ReferenceCurve>,
    /// The best run quantized to int8 and evaluated as the runs are: the file a board runs.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub int8: Option<Int8Spec>,
}

/// `[int8]`.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Int8Spec {
    /// Training windows of the best run's dataset the activation ranges are calibrated on.
    pub calib: usize,
    /// Also run the int8 firmware under QEMU (Cortex-M7, the STM32H743's budgets): parity
    /// with the host, instructions, flash and RAM.
    #[serde(default)]
    pub firmware: bool,
}

/// `[[reference]]`: a learning curve measured elsewhere, with where it comes from.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ReferenceCurve {
    pub label: String,
    /// Where the figures come from (a paper's table, a measurement and its setting).
    pub source: String,
    /// Training steps, increasing, with the score at each.
    pub steps: Vec<usize>,
    pub score: Vec<f64>,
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
    /// Expert episodes of this variant's demonstrations instead of `[demos] episodes`, from
    /// the same first seed, so that a smaller set is the start of a larger one: variants that
    /// differ only here measure the score against the number of demonstrations.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub demos: Option<usize>,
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

pub(super) fn parse_sampler(kind: &str, steps: u32) -> Result<SamplerConfig> {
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
    pub fn load(path: &Path) -> Result<(Self, crossway_train::train::Config)> {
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
        let variant_demos = cfg
            .variant
            .iter()
            .filter_map(|v| Some((format!("variant {:?}: demos", v.name), v.demos?)));
        let demo_sets: Vec<(String, usize)> =
            std::iter::once(("demos.episodes".to_string(), cfg.demos.episodes))
                .chain(variant_demos)
                .collect();
        for (key, n) in std::iter::once(("eval.episodes".to_string(), cfg.eval.episodes))
            .chain(demo_sets.iter().cloned())
        {
            ensure!(
                (1..=most).contains(&n),
                "{}: {key} = {n} is outside 1..={most}",
                path.display()
            );
        }
        // The expert's seeds are u32s: a set that ran past the last one would otherwise fail
        // hours into the experiment, when its stage comes.
        for (key, n) in &demo_sets {
            ensure!(
                u32::try_from(*n - 1)
                    .ok()
                    .and_then(|k| cfg.demos.seed.checked_add(k))
                    .is_some(),
                "{}: {key} = {n} expert episodes from demos.seed = {} run past the last seed, {}",
                path.display(),
                cfg.demos.seed,
                u32::MAX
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
        let train = crossway_train::train::Config::load(Some(&base), &[])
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
        for (i, r) in cfg.reference.iter().enumerate() {
            let at = format!("{}: reference {i} ({:?})", path.display(), r.label);
            ensure!(
                !r.label.trim().is_empty() && !r.source.trim().is_empty(),
                "{at}: label and source must not be empty"
            );
            ensure!(
                !r.steps.is_empty() && r.steps.len() == r.score.len(),
                "{at}: {} steps and {} scores: give one score per step, at least one",
                r.steps.len(),
                r.score.len()
            );
            ensure!(
                r.steps.windows(2).all(|w| w[0] < w[1]) && r.steps[0] > 0,
                "{at}: steps = {:?}: steps must be positive and increasing",
                r.steps
            );
            if let Some(s) = r.score.iter().find(|s| !(0.0..=1.0).contains(*s)) {
                bail!("{at}: score {s} is outside [0, 1]");
            }
        }
        if let Some(q) = &cfg.int8 {
            ensure!(
                (1..=100_000).contains(&q.calib),
                "{}: int8.calib = {} is outside 1..=100000",
                path.display(),
                q.calib
            );
        }
        if let Some(sweep) = &cfg.sweep {
            for &steps in sweep.ddim_steps.iter().chain(&sweep.ddpm_steps) {
                parse_sampler("ddim", steps)
                    .with_context(|| format!("{}: sweep", path.display()))?;
            }
        }
        Ok((cfg, train))
    }

    /// Whether `other` trains, exports and evaluates the same runs: equal but for what only
    /// the report draws (`reference`) and the stages after every run (`int8`), so adding
    /// either later does not orphan a directory's runs.
    pub fn same_runs(&self, other: &ExperimentConfig) -> bool {
        let runs_of = |c: &ExperimentConfig| ExperimentConfig {
            reference: Vec::new(),
            int8: None,
            ..c.clone()
        };
        runs_of(self) == runs_of(other)
    }

    /// Whether this experiment is `earlier` with variants added after its last one (and
    /// perhaps other references or `[int8]`): every run of `earlier` is a run of this one,
    /// trained the same way, so a directory of `earlier` can grow into it.
    pub fn extends(&self, earlier: &ExperimentConfig) -> bool {
        let n = earlier.variant.len();
        self.variant.len() > n
            && self.variant[..n] == earlier.variant[..]
            && earlier.same_runs(&ExperimentConfig {
                variant: earlier.variant.clone(),
                ..self.clone()
            })
    }

    /// The expert episodes of a variant's demonstrations.
    pub fn episodes_of(&self, v: &Variant) -> usize {
        v.demos.unwrap_or(self.demos.episodes)
    }

    /// The numbers of expert episodes that variants ask for besides `[demos] episodes`,
    /// ascending: each is a demonstrations stage of its own.
    pub fn other_demo_sets(&self) -> Vec<usize> {
        let mut n: Vec<usize> = self
            .variant
            .iter()
            .map(|v| self.episodes_of(v))
            .filter(|&n| n != self.demos.episodes)
            .collect();
        n.sort_unstable();
        n.dedup();
        n
    }

    /// The trainer config of one run: the base file, the variant's overrides, the seed and
    /// the variant's dataset.
    pub fn run_config(
        &self,
        base: &Path,
        variant: &Variant,
        seed: u64,
        demos: &Path,
    ) -> Result<crossway_train::train::Config> {
        let mut sets = variant.set.clone();
        sets.push(format!("train.seed = {seed}"));
        sets.push(format!("data.path = {:?}", demos.display().to_string()));
        crossway_train::train::Config::load(Some(base), &sets)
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
