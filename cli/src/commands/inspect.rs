//! `crossway inspect`: what a model file holds and what it costs to run.

use std::fmt::Write as _;
use std::path::PathBuf;

use anyhow::Result;
use crossway_core::model_file::WeightFormat;
use crossway_core::params::{for_each_encoder_tensor, unet_param_count};
use crossway_core::policy::{Policy, PolicyUnet};
use crossway_core::sampler::sampler_scratch_len;

use crossway_host_common::files::{parse_model, read_model};

/// Print a model file's configuration, size, scratch and cost.
#[derive(clap::Args)]
pub struct Args {
    /// The model file.
    model: PathBuf,
}

pub fn run(a: Args) -> Result<()> {
    let path = a.model.as_path();
    let bytes = read_model(path)?;
    let model = parse_model(path, &bytes)?;
    let h = model.header();
    let u = &h.unet;
    let mut out = String::new();
    writeln!(out, "model        {}", path.display())?;
    writeln!(out, "file size    {} bytes", model.file_len())?;
    writeln!(
        out,
        "unet         action_dim {}, horizon {}, down_dims {:?}, kernel {}, n_groups {}, step_embed {}, global_cond {}, film_scale {}",
        u.action_dim, u.horizon, u.down_dims.as_slice(), u.kernel_size, u.n_groups,
        u.step_embed_dim, u.global_cond_dim, u.film_scale
    )?;
    writeln!(
        out,
        "schedule     {:?}, {} train steps, prediction {:?}, clip_sample {}",
        h.schedule.beta_schedule,
        h.schedule.num_train_timesteps,
        h.schedule.prediction,
        h.schedule.clip_sample
    )?;
    writeln!(
        out,
        "policy       n_obs_steps {}, n_action_steps {}",
        h.policy.n_obs_steps, h.policy.n_action_steps
    )?;
    match h.unet_weights {
        WeightFormat::F32 => writeln!(out, "parameters   {} (U-Net, f32)", unet_param_count(u))?,
        WeightFormat::Int8 => writeln!(
            out,
            "parameters   {} (U-Net, int8: {} bytes of weights, scales, biases and tables)",
            unet_param_count(u),
            crossway_core::unet_int8::int8_blob_len(u)
        )?,
    }
    if let Some(enc) = &h.encoder {
        let mut n = 0u64;
        let _ = for_each_encoder_tensor(enc, &mut |_, s| {
            n += s.numel();
            Ok::<(), ()>(())
        });
        match &enc.image {
            Some(img) => writeln!(
                out,
                "encoder      low_dim {}, image {}x{} crop {}, trunk {:?}, {} keypoints, {} features; {n} values, {} MACs/frame",
                enc.low_dim, img.frame_size, img.frame_size, img.crop_size, img.trunk,
                img.keypoints, img.feature_dim, img.macs()
            )?,
            None => writeln!(out, "encoder      low_dim {} (no image), {n} values", enc.low_dim)?,
        }
        writeln!(
            out,
            "low-dim      {}",
            crossway_pusht::demos::describe_layout(&h.low_dim_layout)
        )?;
        let p = Policy::new(&model)?;
        let need = p.scratch_len();
        writeln!(
            out,
            "scratch      {} bytes for Policy::act: {} f32 (condition {}, sampler {}, then the larger of the encoder and the U-Net), {} i8, {} i32",
            need.bytes(),
            need.f32,
            p.cond_len(),
            sampler_scratch_len(u.action_len()),
            need.i8,
            need.i32
        )?;
    } else {
        let need = PolicyUnet::new(&model)?.sample_scratch_len();
        writeln!(
            out,
            "scratch      {} bytes for PolicyUnet::sample (no encoder: a given condition): {} f32 (sampler {}, then the U-Net), {} i8, {} i32",
            need.bytes(),
            need.f32,
            sampler_scratch_len(u.action_len()),
            need.i8,
            need.i32
        )?;
    }
    writeln!(out, "MACs/step    {} per U-Net evaluation", u.macs())?;
    writeln!(out, "tensors      {}", h.tensor_count)?;
    let n = model.action_normalizer();
    writeln!(
        out,
        "normalizer   scale {:?}, offset {:?}",
        n.scale().iter().collect::<Vec<_>>(),
        n.offset().iter().collect::<Vec<_>>()
    )?;
    super::emit(&out)
}

/// Flash of the largest supported part ([docs/boards.md](../../../docs/boards.md)): the
/// STM32H743's 2 MB and the RP2350's 4 MB (Pico 2).
const BOARD_FLASH: [(&str, usize); 2] = [("STM32H743", 2 << 20), ("RP2350 (Pico 2)", 4 << 20)];

/// What the policy of `model` would need on a microcontroller in int8: the weights' flash
/// against the boards', and the multiply-accumulates of one DDIM-10 action chunk (the
/// firmware report measures instructions: docs/boards.md).
pub fn edge_cost(
    model: &crossway_core::model_file::Model<'_>,
    policy: &Policy<'_>,
) -> Result<String> {
    let h = model.header();
    let u = &h.unet;
    let enc = policy.encoder().config();
    let image = enc.image.as_ref();
    let int8 = crossway_core::unet_int8::int8_blob_len(u)
        + image.map_or(0, crossway_core::encoder_int8::encoder_int8_blob_len);
    let frame_macs = image.map_or(0, |i| i.macs());
    let chunk = h.policy.n_obs_steps as u64 * frame_macs + 10 * u.macs();
    let mut out = String::new();
    writeln!(
        out,
        "on a microcontroller (int8): {:.2} MB of weights; {:.1} M multiply-adds per DDIM-10 \
         action chunk ({:.1} M per frame in the encoder, {:.1} M per U-Net step)",
        int8 as f64 / 1e6,
        chunk as f64 / 1e6,
        frame_macs as f64 / 1e6,
        u.macs() as f64 / 1e6
    )?;
    for (part, flash) in BOARD_FLASH {
        let verdict = if int8 < flash { "fits" } else { "does not fit" };
        writeln!(
            out,
            "  {part}: {verdict} its {:.0} MB of flash",
            flash as f64 / (1 << 20) as f64
        )?;
    }
    Ok(out)
}
