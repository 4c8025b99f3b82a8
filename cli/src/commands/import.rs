//! `crossway import`: a PyTorch U-Net state dict, or a LeRobot diffusion policy, into a model
//! file.

use std::path::PathBuf;

use anyhow::Result;
use clap::ValueEnum;
use crossway_core::params::Naming;
use crossway_host_common::files::{refuse_existing, write_atomic};
use crossway_import::NormalizerSource;

#[derive(Clone, Copy, Debug, ValueEnum)]
enum NamingArg {
    DiffusionPolicy,
    Lerobot,
}

/// Convert a PyTorch U-Net state dict (safetensors), or a LeRobot diffusion policy saved with
/// save_pretrained (its image encoder and normalization included), into a model file.
#[derive(clap::Args)]
pub struct Args {
    /// A LeRobot DiffusionPolicy directory (config.json, model.safetensors and the
    /// policy_preprocessor/postprocessor files), as lerobot 0.4's save_pretrained writes it.
    #[arg(long, conflicts_with_all = ["safetensors", "config", "naming", "prefix"])]
    lerobot: Option<PathBuf>,
    /// The PyTorch state dict of a bare U-Net, as safetensors.
    #[arg(long, required_unless_present = "lerobot", requires = "config")]
    safetensors: Option<PathBuf>,
    /// TOML with [unet] (and optional [schedule], [policy], [normalizer]).
    #[arg(long, requires = "safetensors")]
    config: Option<PathBuf>,
    /// The model file to write (refused if it exists, unless --force).
    #[arg(long)]
    out: PathBuf,
    /// Key naming; detected from the keys when omitted.
    #[arg(long, value_enum)]
    naming: Option<NamingArg>,
    /// Key prefix of the U-Net ("model." for diffusion_policy, "diffusion.unet." for LeRobot).
    #[arg(long)]
    prefix: Option<String>,
    /// Replace --out if it exists (it is refused otherwise).
    #[arg(long)]
    force: bool,
}

pub fn run(a: Args) -> Result<()> {
    refuse_existing(&a.out, a.force)?;
    if let Some(dir) = &a.lerobot {
        return run_lerobot(dir, &a.out);
    }
    let (Some(safetensors), Some(config)) = (&a.safetensors, &a.config) else {
        anyhow::bail!("--safetensors and --config name the U-Net to import (or --lerobot DIR)");
    };
    let naming = a.naming.map(|n| match n {
        NamingArg::DiffusionPolicy => Naming::DiffusionPolicy,
        NamingArg::Lerobot => Naming::LeRobot,
    });
    let imported = crossway_import::import_files(safetensors, config, naming, a.prefix.as_deref())?;
    write_atomic(&a.out, &imported.model)?;
    let mut text = format!(
        "imported {} ({:?} naming, prefix {:?}) -> {} ({} bytes)\n",
        safetensors.display(),
        imported.naming,
        imported.prefix,
        a.out.display(),
        imported.model.len()
    );
    match imported.normalizer {
        NormalizerSource::Identity => eprintln!(
            "warning: no action normalizer in the config or state dict; using identity \
             (actions stay in normalized units)"
        ),
        src => text += &format!("action normalizer from {src:?}\n"),
    }
    if imported.ignored > 0 {
        text += &format!("ignored {} tensors outside the U-Net\n", imported.ignored);
    }
    super::emit(&text)
}

/// `--lerobot DIR`: the whole policy, with what a microcontroller would need for it.
fn run_lerobot(dir: &std::path::Path, out: &std::path::Path) -> Result<()> {
    let imported = crossway_import::lerobot::import_lerobot(dir, None)?;
    write_atomic(out, &imported.model)?;
    let model = crossway_core::model_file::Model::parse(&imported.model)
        .map_err(|e| anyhow::anyhow!("the imported model: {e}"))?;
    let policy = crossway_core::policy::Policy::new(&model)
        .map_err(|e| anyhow::anyhow!("the imported model: {e}"))?;
    let mut text = format!(
        "imported LeRobot diffusion policy {} -> {} ({} bytes)\n",
        dir.display(),
        out.display(),
        imported.model.len()
    );
    for (feature, mode) in &imported.normalization {
        text += &format!("  {feature}: {mode}\n");
    }
    text += &format!(
        "  camera {}; low-dim layout {:?}\n  LeRobot samples with {}-{}: `crossway eval --model {} \
         --scheduler {} --steps {}` does the same\n",
        imported.camera,
        imported.low_dim_layout,
        imported.scheduler,
        imported.inference_steps,
        out.display(),
        imported.scheduler.to_lowercase(),
        imported.inference_steps
    );
    text += &super::inspect::edge_cost(&model, &policy)?;
    super::emit(&text)
}
