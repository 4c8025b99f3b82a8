//! Multi-stage jobs (`crossway quickstart`, `crossway experiment`): each stage writes its
//! outputs atomically, then a record of what it found (`DIR/stages/NAME.json`: its result
//! and wall time). A rerun skips every recorded stage and continues with the first missing
//! one; a training stage that was interrupted resumes from its latest checkpoint.

pub mod experiment;
pub mod quickstart;
pub mod report;

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::eval::{self, Summary};
use crate::model_io::{parse_model, read_model, write_atomic};
use crate::train::{Config, RunDir, TrainOptions};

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

/// Trains `cfg` into `out`, resuming an interrupted run there. A run directory holding a
/// different configuration is an error (it would silently mix two experiments).
pub fn train_or_resume(cfg: &Config, out: &Path) -> Result<crate::train::TrainSummary> {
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
    crate::train::train(
        cfg,
        &TrainOptions {
            out: out.to_path_buf(),
            resume,
            progress: true,
            stop_after: None,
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
    crate::progress::bar(len, what, "    ")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_recorded_stage_is_skipped_and_returns_its_record() {
        let dir = std::env::temp_dir().join(format!("crossway-stages-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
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
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
