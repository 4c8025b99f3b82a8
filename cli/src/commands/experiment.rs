//! `crossway experiment`: variants over training seeds, trained, exported and evaluated.

use std::path::PathBuf;

use anyhow::Result;

/// Train, export and evaluate every variant of an experiment file over its training seeds (e.g.
/// plain Diffusion Policy against Crossway), then the best model against the number of
/// denoising steps; writes OUT/results.md and results.json. Rerun to continue.
#[derive(clap::Args)]
pub struct Args {
    /// The experiment file (experiments/pusht-edge/experiment.toml).
    #[arg(long)]
    config: PathBuf,
    /// Directory of the runs, evaluations and results.md (rerun with it to continue).
    #[arg(long)]
    out: PathBuf,
    /// Train only this run of the plan (e.g. `crossway-a16-seed1`; repeatable), to spread the
    /// grid over sessions or hosts: the other runs enter the results where their stage
    /// records are in OUT/stages, and are left pending otherwise.
    #[arg(long, value_name = "RUN")]
    only: Vec<String>,
}

pub fn run(a: Args) -> Result<()> {
    crate::pipeline::experiment::run(&a.config, &a.out, &a.only)?;
    super::emit(&format!(
        "results: {}\n",
        a.out.join("results.md").display()
    ))
}
