//! The conditional 1-D U-Net (docs/model.md §1) in burn, batched: the steps of
//! [`crossway_core::config::unet_steps`], reading the parameters through a [`Cursor`] in the
//! order of [`crossway_core::params::for_each_unet_layer`]. It also returns
//! the intersection (the mid-block output) for the Crossway state decoder.

use burn::tensor::activation::mish;
use burn::tensor::{Int, Tensor};
use crossway_core::config::{unet_steps, UnetConfig, UnetStep};
use crossway_core::params::Layer;

use super::ops::{conv1d_block, linear};
use super::params::{CoreParams, Cursor};
use crossway_burn_ops::{conv1d, conv_transpose1d};

/// Sinusoidal embedding of the diffusion steps `t` (B,), sin half first: `(B, d)`.
pub fn step_embedding(t: Tensor<1>, d: usize) -> Tensor<2> {
    let half = d / 2;
    let device = t.device();
    let scale = (10000f32).ln() / (half as f32 - 1.0);
    let freq = (Tensor::<1, Int>::arange(0..half as i64, &device).float() * (-scale)).exp();
    let arg = t.unsqueeze_dim::<2>(1) * freq.unsqueeze_dim(0);
    Tensor::cat(vec![arg.clone().sin(), arg.cos()], 1)
}

/// Output of one U-Net evaluation.
pub struct UnetOutput {
    /// Predicted noise `(B, horizon, action_dim)`.
    pub eps: Tensor<3>,
    /// The intersection `X`: the mid-block output `(B, d_last, horizon / 2^(levels-1))`.
    pub intersection: Tensor<3>,
}

/// Evaluates the U-Net: `sample (B, T, A)`, `timesteps (B,)`, `global_cond (B, G)`.
pub fn forward(
    cfg: &UnetConfig,
    params: &CoreParams,
    sample: Tensor<3>,
    timesteps: Tensor<1>,
    global_cond: Tensor<2>,
) -> UnetOutput {
    let mut c = params.cursor_at(|l| matches!(l, Layer::StepLinear { .. }));
    let groups = cfg.n_groups as usize;
    let d = cfg.step_embed_dim as usize;

    let emb = step_embedding(timesteps, d);
    let h = mish(linear(emb, &mut c));
    let step = linear(h, &mut c);
    let cond = mish(Tensor::cat(vec![step, global_cond], 1));

    let res_block = |x: Tensor<3>, c: &mut Cursor<'_>, c_in: usize, c_out: usize| -> Tensor<3> {
        let h = conv1d_block(x.clone(), c, groups);
        let film = linear(cond.clone(), c);
        let h = if cfg.film_scale {
            let scale = film.clone().narrow(1, 0, c_out).unsqueeze_dim::<3>(2);
            let bias = film.narrow(1, c_out, c_out).unsqueeze_dim::<3>(2);
            h * scale + bias
        } else {
            h + film.unsqueeze_dim::<3>(2)
        };
        let h = conv1d_block(h, c, groups);
        if c_in != c_out {
            let w = c.weight([Some(c_out), Some(c_in), Some(1)]);
            let b = c.bias(c_out);
            h + conv1d(x, w, Some(b), 1, 0)
        } else {
            h + x
        }
    };

    let mut x = sample.swap_dims(1, 2);
    let mut skips = Vec::new();
    // Replaced at the Intersection step, which every configuration has.
    let mut intersection = x.clone();
    for step in unet_steps(cfg) {
        x = match step {
            UnetStep::ResBlock { c_in, c_out, .. } => res_block(x, &mut c, c_in, c_out),
            UnetStep::PushSkip { .. } => {
                skips.push(x.clone());
                x
            }
            UnetStep::Downsample { channels, .. } => {
                let w = c.weight([Some(channels), Some(channels), None]);
                let b = c.bias(channels);
                conv1d(x, w, Some(b), 2, 1)
            }
            UnetStep::Intersection { .. } => {
                intersection = x.clone();
                x
            }
            UnetStep::PopSkip { .. } => match skips.pop() {
                Some(skip) => Tensor::cat(vec![x, skip], 1),
                None => unreachable!("unet_steps pops only the skips it pushed"),
            },
            UnetStep::Upsample { channels, .. } => {
                let w = c.weight([Some(channels), Some(channels), None]);
                let b = c.bias(channels);
                conv_transpose1d(x, w, Some(b), 2, 1)
            }
            UnetStep::FinalBlock { .. } => conv1d_block(x, &mut c, groups),
            UnetStep::Output {
                channels,
                action_dim,
                ..
            } => {
                let w = c.weight([Some(action_dim), Some(channels), Some(1)]);
                let b = c.bias(action_dim);
                conv1d(x, w, Some(b), 1, 0)
            }
        };
    }
    debug_assert!(c.peek().is_none(), "U-Net parameters left unread");
    UnetOutput {
        eps: x.swap_dims(1, 2),
        intersection,
    }
}
