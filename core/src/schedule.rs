//! Noise schedules and the DDPM / DDIM update rules, with diffusers semantics (docs/model.md §4).
//! All arithmetic is f32, as in the reference.

use crate::config::{BetaSchedule, ScheduleConfig, MAX_TRAIN_TIMESTEPS};
use crate::error::{ConfigError, Error, StepsError};

/// Which sampler to run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SchedulerKind {
    /// DDPM, variance `fixed_small`.
    Ddpm,
    /// DDIM with eta 0 and `set_alpha_to_one`.
    Ddim,
}

/// The training noise schedule: `alphas_cumprod` for every training timestep.
#[derive(Clone, Debug)]
pub struct Schedule {
    n: usize,
    kind: BetaSchedule,
    clip_sample: bool,
    alphas_cumprod: [f32; MAX_TRAIN_TIMESTEPS],
}

/// `alpha_bar(t) = cos^2(((t + 0.008) / 1.008) pi / 2)` at `t = i / n`, evaluated as
/// `sin^2(((n - i) / n / 1.008) pi / 2)`: the same function, but exact in f32 near `t = 1`
/// where the cosine form loses the last betas to cancellation.
fn alpha_bar(i: usize, n: usize) -> f32 {
    let s = libm::sinf((n - i) as f32 / n as f32 / 1.008 * core::f32::consts::FRAC_PI_2);
    s * s
}

impl Schedule {
    /// Builds the schedule of `cfg`.
    pub fn new(cfg: &ScheduleConfig) -> Result<Self, ConfigError> {
        cfg.validate()?;
        let n = cfg.num_train_timesteps as usize;
        let mut s = Schedule {
            n,
            kind: cfg.beta_schedule,
            clip_sample: cfg.clip_sample,
            alphas_cumprod: [0.0; MAX_TRAIN_TIMESTEPS],
        };
        let mut acp = 1.0f32;
        for i in 0..n {
            acp *= 1.0 - s.beta(i);
            s.alphas_cumprod[i] = acp;
        }
        Ok(s)
    }

    /// `beta_t` of the training schedule (`t < num_train_timesteps`), in f32.
    pub fn beta(&self, i: usize) -> f32 {
        match self.kind {
            BetaSchedule::SquaredCosCapV2 => {
                let b = 1.0 - alpha_bar(i + 1, self.n) / alpha_bar(i, self.n);
                b.min(0.999)
            }
        }
    }

    /// Number of training timesteps.
    pub fn num_train_timesteps(&self) -> usize {
        self.n
    }

    /// `alphas_cumprod[t]` for `t < num_train_timesteps`.
    pub fn alphas_cumprod(&self) -> &[f32] {
        &self.alphas_cumprod[..self.n]
    }

    /// The inference timesteps for `steps` steps ("leading" spacing, offset 0).
    pub fn timesteps(&self, steps: u32) -> Result<Timesteps, StepsError> {
        if steps == 0 {
            return Err(StepsError::Zero);
        }
        if steps as usize > self.n {
            return Err(StepsError::MoreThanTrainSteps {
                steps,
                train_steps: self.n as u32,
            });
        }
        Ok(Timesteps {
            ratio: self.n as u32 / steps,
            left: steps,
        })
    }

    fn acp(&self, t: i64) -> f32 {
        // `set_alpha_to_one`: before the first step the signal is clean.
        if t < 0 {
            1.0
        } else {
            self.alphas_cumprod[t as usize]
        }
    }

    fn check(&self, t: u32) -> Result<(), Error> {
        if (t as usize) < self.n {
            Ok(())
        } else {
            Err(Error::Timestep {
                t,
                train_steps: self.n as u32,
            })
        }
    }

    fn x0(&self, sample: f32, eps: f32, acp: f32) -> f32 {
        let x0 = (sample - libm::sqrtf(1.0 - acp) * eps) / libm::sqrtf(acp);
        if self.clip_sample {
            x0.clamp(-1.0, 1.0)
        } else {
            x0
        }
    }

    /// One DDIM step (eta 0) from timestep `t` to `t - ratio`: writes `prev`.
    pub fn ddim_step(
        &self,
        t: u32,
        ratio: u32,
        sample: &[f32],
        eps: &[f32],
        prev: &mut [f32],
    ) -> Result<(), Error> {
        self.check(t)?;
        let a_t = self.acp(t as i64);
        let a_prev = self.acp(t as i64 - ratio as i64);
        let dir = libm::sqrtf(1.0 - a_prev);
        let sa_prev = libm::sqrtf(a_prev);
        for ((p, &x), &e) in prev.iter_mut().zip(sample).zip(eps) {
            *p = sa_prev * self.x0(x, e, a_t) + dir * e;
        }
        Ok(())
    }

    /// One DDPM step from `t` to `t - ratio`, variance `fixed_small`. `noise` is the standard
    /// Gaussian noise of this step; it is not used (and may be empty) at `t = 0`.
    pub fn ddpm_step(
        &self,
        t: u32,
        ratio: u32,
        sample: &[f32],
        eps: &[f32],
        noise: &[f32],
        prev: &mut [f32],
    ) -> Result<(), Error> {
        self.check(t)?;
        let a_t = self.acp(t as i64);
        let a_prev = self.acp(t as i64 - ratio as i64);
        let b_t = 1.0 - a_t;
        let b_prev = 1.0 - a_prev;
        let cur_alpha = a_t / a_prev;
        let cur_beta = 1.0 - cur_alpha;
        let c_x0 = libm::sqrtf(a_prev) * cur_beta / b_t;
        let c_xt = libm::sqrtf(cur_alpha) * b_prev / b_t;
        let std = if t > 0 {
            libm::sqrtf((b_prev / b_t * cur_beta).max(1e-20))
        } else {
            0.0
        };
        for (i, ((p, &x), &e)) in prev.iter_mut().zip(sample).zip(eps).enumerate() {
            let mean = c_x0 * self.x0(x, e, a_t) + c_xt * x;
            *p = if t > 0 { mean + std * noise[i] } else { mean };
        }
        Ok(())
    }
}

/// Inference timesteps, descending: `(steps - 1) * ratio, ..., ratio, 0`.
#[derive(Clone, Copy, Debug)]
pub struct Timesteps {
    ratio: u32,
    left: u32,
}

impl Timesteps {
    /// The spacing between timesteps (`num_train_timesteps / steps`).
    pub fn ratio(&self) -> u32 {
        self.ratio
    }
}

impl Iterator for Timesteps {
    type Item = u32;
    fn next(&mut self) -> Option<u32> {
        if self.left == 0 {
            return None;
        }
        self.left -= 1;
        Some(self.left * self.ratio)
    }
    fn size_hint(&self) -> (usize, Option<usize>) {
        (self.left as usize, Some(self.left as usize))
    }
}

impl ExactSizeIterator for Timesteps {}
