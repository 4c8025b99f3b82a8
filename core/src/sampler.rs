//! The denoising loop: from Gaussian noise to an action sequence, with an optional observer.

use crate::error::Error;
use crate::rng::NoiseSource;
use crate::schedule::{Schedule, SchedulerKind};
use crate::unet::Unet;

/// A noise-prediction network the sampler can call.
pub trait Denoiser {
    /// Scratch the network needs for one evaluation.
    type Scratch: ?Sized;
    /// Length of one (flattened) action sequence.
    fn action_len(&self) -> usize;
    /// Predicts the noise in `sample` at step `t` given the observation features `cond`.
    fn predict(
        &self,
        sample: &[f32],
        t: u32,
        cond: &[f32],
        eps: &mut [f32],
        scratch: &mut Self::Scratch,
    ) -> Result<(), Error>;
}

impl Denoiser for Unet<'_> {
    type Scratch = [f32];
    fn action_len(&self) -> usize {
        self.config().action_len()
    }
    fn predict(
        &self,
        sample: &[f32],
        t: u32,
        cond: &[f32],
        eps: &mut [f32],
        scratch: &mut [f32],
    ) -> Result<(), Error> {
        self.forward(sample, t, cond, eps, scratch)
    }
}

/// One denoising step as the observer sees it.
#[derive(Clone, Copy, Debug)]
pub struct Step<'a> {
    /// Position in the loop, from 0.
    pub index: usize,
    /// Diffusion timestep.
    pub t: u32,
    /// The sample the network saw.
    pub sample: &'a [f32],
    /// The predicted noise.
    pub eps: &'a [f32],
    /// The sample after the scheduler step.
    pub prev: &'a [f32],
}

/// Receives every denoising step. `()` ignores them at no cost.
pub trait Observer {
    /// Called once per step, in loop order, after the scheduler step.
    fn on_step(&mut self, step: Step<'_>);
}

impl Observer for () {
    #[inline(always)]
    fn on_step(&mut self, _: Step<'_>) {}
}

impl<F: FnMut(Step<'_>)> Observer for F {
    fn on_step(&mut self, step: Step<'_>) {
        self(step)
    }
}

/// Sampler settings.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SamplerConfig {
    /// DDPM or DDIM.
    pub kind: SchedulerKind,
    /// Inference steps, 1 to the schedule's `num_train_timesteps` (docs/model.md §4).
    pub steps: u32,
}

/// f32 elements of sampler scratch for actions of `action_len` (predicted noise, next sample,
/// step noise).
pub const fn sampler_scratch_len(action_len: usize) -> usize {
    3 * action_len
}

/// How one denoising loop runs: the schedule, the sampler, where its noise comes from and who
/// watches its steps (`&mut ()` for nobody).
#[derive(Debug)]
pub struct Sampling<'a, N: ?Sized, O: ?Sized> {
    /// The training schedule the sampler steps through.
    pub schedule: &'a Schedule,
    /// DDPM or DDIM, and how many steps.
    pub config: SamplerConfig,
    /// The initial noise and DDPM's step noise.
    pub noise: &'a mut N,
    /// Called after every step.
    pub observer: &'a mut O,
}

/// Runs the reverse diffusion: fills `out` (normalized actions, `(horizon, action_dim)`)
/// starting from noise drawn from `run.noise`. `scratch` holds [`sampler_scratch_len`] f32
/// elements; `net_scratch` is the denoiser's.
pub fn sample<D: Denoiser + ?Sized, N: NoiseSource + ?Sized, O: Observer + ?Sized>(
    denoiser: &D,
    run: Sampling<'_, N, O>,
    cond: &[f32],
    out: &mut [f32],
    scratch: &mut [f32],
    net_scratch: &mut D::Scratch,
) -> Result<(), Error> {
    let Sampling {
        schedule,
        config: cfg,
        noise,
        observer,
    } = run;
    let n = denoiser.action_len();
    if out.len() != n {
        return Err(Error::BufferLength {
            what: "actions",
            expected: n,
            got: out.len(),
        });
    }
    let needed = sampler_scratch_len(n);
    if scratch.len() < needed {
        return Err(Error::ScratchTooSmall {
            needed,
            got: scratch.len(),
        });
    }
    let timesteps = schedule.timesteps(cfg.steps)?;
    let ratio = timesteps.ratio();
    let (eps, rest) = scratch.split_at_mut(n);
    let (prev, rest) = rest.split_at_mut(n);
    let step_noise = &mut rest[..n];
    noise.fill_gaussian(out);
    for (index, t) in timesteps.enumerate() {
        denoiser.predict(out, t, cond, eps, net_scratch)?;
        match cfg.kind {
            SchedulerKind::Ddim => schedule.ddim_step(t, ratio, out, eps, prev)?,
            SchedulerKind::Ddpm => {
                if t > 0 {
                    noise.fill_gaussian(step_noise);
                }
                schedule.ddpm_step(t, ratio, out, eps, step_noise, prev)?
            }
        }
        observer.on_step(Step {
            index,
            t,
            sample: out,
            eps,
            prev,
        });
        out.copy_from_slice(prev);
    }
    Ok(())
}
