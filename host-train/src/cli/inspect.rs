use std::fmt::Write as _;
use std::path::Path;

use anyhow::Result;
use crossway_core::model_file::WeightFormat;
use crossway_core::params::{for_each_encoder_tensor, unet_param_count};
use crossway_core::policy::{Int8Policy, Policy};
use crossway_core::sampler::sampler_scratch_len;

use crate::model_io::{parse_model, read_model};

pub fn run(path: &Path) -> Result<()> {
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
            crate::envs::demos::describe_layout(&h.low_dim_layout)
        )?;
        if h.unet_weights == WeightFormat::Int8 {
            let p = Int8Policy::new(&model)?;
            let need = p.scratch_len();
            writeln!(
                out,
                "scratch      {} bytes for Int8Policy::act ({} f32, {} i8, {} i32)",
                need.bytes(),
                need.f32,
                need.i8,
                need.i32
            )?;
        } else {
            let policy = Policy::new(&model)?;
            writeln!(
            out,
            "scratch      {} bytes for Policy::act (condition {}, sampler {}, max(encoder {}, U-Net {}))",
            4 * policy.scratch_len(),
            4 * policy.cond_len(),
            4 * sampler_scratch_len(u.action_len()),
            4 * enc.scratch_len(),
            4 * u.scratch_len()
        )?;
        }
    } else {
        let scratch = u.scratch_len() + sampler_scratch_len(u.action_len());
        writeln!(
            out,
            "scratch      {} bytes ({} for the U-Net, {} for the sampler)",
            4 * scratch,
            4 * u.scratch_len(),
            4 * sampler_scratch_len(u.action_len())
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
