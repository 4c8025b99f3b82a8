//! `crossway bench --train PRESET --whole-run`: the whole training loop timed as a user runs
//! it (the batch thread, EMA, metrics, validation, checkpoints and figures included), beside
//! the bare step of the same model, and PyTorch's bare step when it is there.
//!
//! A run of `base` steps and one of `base + measured` steps are trained from scratch on the
//! same data; everything both runs do once (loading the data, building the model, the final
//! validation, checkpoint and figure) cancels in the difference of their wall times, which,
//! divided by `measured`, is the loop's time per step (docs/training-speed.md).

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use crossway_train::train::{Config, LoopTimes, TrainOptions};

/// Steps of the shorter run, whose time the longer run's is measured against.
const BASE_STEPS: usize = 20;

/// What one whole-run measurement times.
pub struct WholeRun<'a> {
    /// The training config, its data and backend set; its `train.steps` is replaced.
    pub cfg: Config,
    /// Steps measured beyond [`BASE_STEPS`].
    pub measured: usize,
    /// Where the two runs go (removed afterwards).
    pub scratch: &'a Path,
}

/// The loop's seconds per step, and its parts per step.
pub struct WholeRunTimes {
    /// Seconds per step of the whole loop.
    pub step_s: f64,
    /// Steps the difference spans.
    pub measured: usize,
    /// Seconds per step of each part ([`LoopTimes::parts`]).
    pub parts: Vec<(&'static str, f64)>,
    /// Seconds per step the batch thread spent preparing batches, beside the loop.
    pub batch_prepare_s: f64,
}

/// Trains the two runs and returns the loop's time per step.
pub fn measure_whole_run(w: &WholeRun<'_>) -> Result<WholeRunTimes> {
    let run = |steps: usize, name: &str| -> Result<(Duration, LoopTimes)> {
        let mut cfg = w.cfg.clone();
        cfg.train.steps = steps;
        let out = w.scratch.join(name);
        let t = Instant::now();
        let summary = crossway_train::train::train(&cfg, &TrainOptions::new(&out))
            .with_context(|| format!("the {steps}-step run of the whole-run benchmark"))?;
        let dt = t.elapsed();
        std::fs::remove_dir_all(&out)
            .with_context(|| format!("removing the benchmark run {}", out.display()))?;
        Ok((dt, summary.times))
    };
    let (short, short_parts) = run(BASE_STEPS, "short")?;
    let (long, long_parts) = run(BASE_STEPS + w.measured, "long")?;
    let per = |a: Duration, b: Duration| (a.as_secs_f64() - b.as_secs_f64()) / w.measured as f64;
    let parts = long_parts
        .parts()
        .iter()
        .zip(short_parts.parts())
        .map(|(&(name, l), (_, s))| (name, per(l, s)))
        .collect();
    Ok(WholeRunTimes {
        step_s: per(long, short),
        measured: w.measured,
        parts,
        batch_prepare_s: per(long_parts.batch_prepare, short_parts.batch_prepare),
    })
}

/// A new directory for the benchmark's runs (and generated data) under the system's
/// temporary directory, removed when dropped: on success and on any error alike.
pub fn scratch_dir() -> Result<tempfile::TempDir> {
    tempfile::Builder::new()
        .prefix("crossway-bench-")
        .tempdir()
        .context("creating the benchmark's scratch directory")
}

/// The data a whole run trains on: `data` if given, else 200 expert demonstrations generated
/// into `scratch` (as `crossway gen-demos` writes them).
pub fn whole_run_data(data: Option<&Path>, scratch: &Path) -> Result<PathBuf> {
    if let Some(d) = data {
        return Ok(d.to_path_buf());
    }
    let out = scratch.join("demos.zarr");
    eprintln!("generating 200 expert demonstrations for the whole-run benchmark ...");
    crossway_pusht::demos::gen_demos(&out, 200, 0, false, None)?;
    Ok(out)
}

/// Prints the measurement beside the bare step (and PyTorch's, if measured).
pub fn print_whole_run(label: &str, w: &WholeRunTimes, bare_s: f64, torch_s: Option<f64>) {
    println!(
        "whole run {label}: {:>8.3} s/step  (run of {} steps - run of {BASE_STEPS}, over {} steps); {:.2}x the bare step",
        w.step_s,
        BASE_STEPS + w.measured,
        w.measured,
        w.step_s / bare_s
    );
    if let Some(t) = torch_s {
        println!(
            "whole run {label}: {:.2}x PyTorch's bare step ({t:.3} s/step; below 1: the whole run is faster)",
            w.step_s / t
        );
    }
    let parts: Vec<String> = w
        .parts
        .iter()
        .map(|(name, s)| format!("{name} {:.1} ms", s * 1e3))
        .collect();
    let loop_s: f64 = w.parts.iter().map(|(_, s)| s).sum();
    println!(
        "  per step: {} (outside these parts: {:.1} ms)",
        parts.join(", "),
        (w.step_s - loop_s) * 1e3
    );
    println!(
        "  beside the loop: the batch thread {:.1} ms a step preparing batches (on the same cores)",
        w.batch_prepare_s * 1e3
    );
}
