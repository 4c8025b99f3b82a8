//! `crossway quantize`: an f32 model file into int8, calibrated on a dataset.

use std::path::PathBuf;

use anyhow::{Context, Result};
use crossway_datasets::DataConfig;
use crossway_host_common::files::{read_model, refuse_existing, write_atomic};

/// Quantize an f32 model file's encoder and U-Net to int8 (post-training), calibrating the
/// activation ranges on observation windows of a dataset (a diffusion_policy zarr replay buffer
/// or a LeRobot dataset).
#[derive(clap::Args)]
pub struct Args {
    /// The f32 model file.
    #[arg(long)]
    model: PathBuf,
    /// The zarr replay buffer or LeRobot dataset to calibrate on (the training data, or data
    /// like it).
    #[arg(long)]
    dataset: PathBuf,
    /// The int8 model file to write (refused if it exists, unless --force).
    #[arg(long)]
    out: PathBuf,
    /// Observation windows to calibrate on, taken evenly over the dataset (one a row at most).
    #[arg(long, default_value_t = 64)]
    calib: usize,
    /// Image key of --dataset (read only when the model has an image encoder) [default: img,
    /// or observation.image in a LeRobot dataset].
    #[arg(long)]
    image_key: Option<String>,
    /// Low-dim keys concatenated per row, cut to the model's low-dim width [default: state, or
    /// observation.state in a LeRobot dataset].
    #[arg(long = "low-dim-key")]
    low_dim_keys: Vec<String>,
    /// Action key of --dataset (its rows are the dataset's steps).
    #[arg(long, default_value = "action")]
    action_key: String,
    /// Replace --out if it exists (it is refused otherwise).
    #[arg(long)]
    force: bool,
}

pub fn run(a: Args) -> Result<()> {
    refuse_existing(&a.out, a.force)?;
    let f32_bytes = read_model(&a.model)?;
    let data = DataConfig::pusht(&a.dataset, a.image_key, a.low_dim_keys, a.action_key);
    let bytes = crossway_quantize::quantize_on_dataset(&f32_bytes, &data, a.calib)
        .with_context(|| format!("{}: cannot quantize", a.model.display()))?;
    write_atomic(&a.out, &bytes)?;
    super::emit(&format!(
        "quantized {} on {} windows of {} -> {} ({} bytes)\n",
        a.model.display(),
        a.calib,
        a.dataset.display(),
        a.out.display(),
        bytes.len()
    ))
}
