use std::path::Path;

use anyhow::Result;
use crossway_core::model_file::Model;
use crossway_core::params::unet_param_count;
use crossway_core::sampler::sampler_scratch_len;

use crate::model_io::read_model;

pub fn run(path: &Path) -> Result<()> {
    let bytes = read_model(path)?;
    let model = Model::parse(&bytes).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    let h = model.header();
    let u = &h.unet;
    println!("model        {}", path.display());
    println!("file size    {} bytes", model.file_len());
    println!(
        "unet         action_dim {}, horizon {}, down_dims {:?}, kernel {}, n_groups {}, step_embed {}, global_cond {}, film_scale {}",
        u.action_dim, u.horizon, u.down_dims.as_slice(), u.kernel_size, u.n_groups,
        u.step_embed_dim, u.global_cond_dim, u.film_scale
    );
    println!(
        "schedule     {:?}, {} train steps, prediction {:?}, clip_sample {}",
        h.schedule.beta_schedule,
        h.schedule.num_train_timesteps,
        h.schedule.prediction,
        h.schedule.clip_sample
    );
    println!(
        "policy       n_obs_steps {}, n_action_steps {}",
        h.policy.n_obs_steps, h.policy.n_action_steps
    );
    println!("parameters   {} (U-Net, f32)", unet_param_count(u));
    let scratch = u.scratch_len() + sampler_scratch_len(u.action_len());
    println!(
        "scratch      {} bytes ({} for the U-Net, {} for the sampler)",
        4 * scratch,
        4 * u.scratch_len(),
        4 * sampler_scratch_len(u.action_len())
    );
    println!("MACs/step    {} per U-Net evaluation", u.macs());
    println!("tensors      {}", h.tensor_count);
    let n = model.action_normalizer();
    println!(
        "normalizer   scale {:?}, offset {:?}",
        n.scale().iter().collect::<Vec<_>>(),
        n.offset().iter().collect::<Vec<_>>()
    );
    Ok(())
}
