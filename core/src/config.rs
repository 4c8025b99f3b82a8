//! Configurations stored in the model file, their validation and the sizes derived from them.

use heapless::Vec;
use serde::{Deserialize, Serialize};

use crate::error::ConfigError;

/// Most U-Net levels a configuration may have (the reference uses 3).
pub const MAX_LEVELS: usize = 8;
/// Largest channel count, horizon or condition width accepted: keeps every size in `u32`
/// and int32 accumulators safe on 32-bit targets.
pub const MAX_DIM: u32 = 1 << 16;

/// The conditional 1-D U-Net of Diffusion Policy (model.md §1).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct UnetConfig {
    /// Action dimension (input and output channels).
    pub action_dim: u32,
    /// Number of actions in the predicted sequence.
    pub horizon: u32,
    /// Channels of each level; one level per entry.
    pub down_dims: Vec<u32, MAX_LEVELS>,
    /// Conv1d kernel size of the residual blocks (odd).
    pub kernel_size: u32,
    /// GroupNorm groups.
    pub n_groups: u32,
    /// Width of the sinusoidal diffusion-step embedding.
    pub step_embed_dim: u32,
    /// Width of the observation features (the global condition without the step embedding).
    pub global_cond_dim: u32,
    /// FiLM predicts scale and bias (`true` in every reference config) or bias only.
    pub film_scale: bool,
}

impl UnetConfig {
    /// Checks that the reference network can be built from this configuration.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let levels = self.down_dims.len();
        if levels == 0 {
            return Err(ConfigError::NoLevels);
        }
        for (field, v) in [
            ("action_dim", self.action_dim),
            ("horizon", self.horizon),
            ("kernel_size", self.kernel_size),
            ("n_groups", self.n_groups),
            ("step_embed_dim", self.step_embed_dim),
        ] {
            if v == 0 {
                return Err(ConfigError::Zero { field });
            }
        }
        for (field, v) in [
            ("action_dim", self.action_dim),
            ("horizon", self.horizon),
            ("kernel_size", self.kernel_size),
            ("step_embed_dim", self.step_embed_dim),
            ("global_cond_dim", self.global_cond_dim),
        ] {
            if v > MAX_DIM {
                return Err(ConfigError::TooLarge {
                    field,
                    value: v as u64,
                    max: MAX_DIM as u64,
                });
            }
        }
        if self.kernel_size % 2 == 0 {
            return Err(ConfigError::EvenKernel {
                kernel_size: self.kernel_size,
            });
        }
        if self.step_embed_dim < 4 || self.step_embed_dim % 2 != 0 {
            return Err(ConfigError::StepEmbedDim {
                dim: self.step_embed_dim,
            });
        }
        let divisor = 1u32 << (levels - 1);
        if self.horizon % divisor != 0 {
            return Err(ConfigError::HorizonNotDivisible {
                horizon: self.horizon,
                divisor,
            });
        }
        for &d in self.down_dims.iter() {
            if d == 0 {
                return Err(ConfigError::Zero { field: "down_dims" });
            }
            if d > MAX_DIM {
                return Err(ConfigError::TooLarge {
                    field: "down_dims",
                    value: d as u64,
                    max: MAX_DIM as u64,
                });
            }
            if d % self.n_groups != 0 {
                return Err(ConfigError::ChannelsNotDivisible {
                    channels: d,
                    n_groups: self.n_groups,
                });
            }
        }
        // Largest int32 filter volume (k * c_in) must stay well inside 2^16 for int8 later;
        // for f32 only the scratch size matters, bounded here to keep usize math exact.
        if self.scratch_len_unchecked() > (u32::MAX / 8) as u64 {
            return Err(ConfigError::TooLarge {
                field: "scratch",
                value: self.scratch_len_unchecked(),
                max: (u32::MAX / 8) as u64,
            });
        }
        Ok(())
    }

    /// Number of levels (`down_dims.len()`).
    pub fn levels(&self) -> usize {
        self.down_dims.len()
    }

    /// Channel width of level `i` as usize.
    pub fn dim(&self, i: usize) -> usize {
        self.down_dims[i] as usize
    }

    /// Width of the FiLM condition: step embedding first, then observation features.
    pub fn cond_dim(&self) -> usize {
        (self.step_embed_dim + self.global_cond_dim) as usize
    }

    /// Length of one action sequence, `horizon * action_dim`.
    pub fn action_len(&self) -> usize {
        (self.horizon * self.action_dim) as usize
    }

    /// Elements of one activation buffer: the largest `channels * length` in the network,
    /// the skip concatenation of the up path included.
    pub fn max_activation_len(&self) -> usize {
        self.max_activation_len_unchecked() as usize
    }

    fn max_activation_len_unchecked(&self) -> u64 {
        let t = self.horizon as u64;
        let levels = self.down_dims.len();
        let mut m = self.action_dim as u64 * t;
        for i in 0..levels {
            let len = t >> i;
            m = m.max(self.down_dims[i] as u64 * len);
            if i + 1 < levels {
                let up = t >> (i + 1);
                m = m.max(2 * self.down_dims[i + 1] as u64 * up);
            }
        }
        m
    }

    /// Elements kept for the skip connections that the up path uses (`s0` is never read).
    pub fn skip_len(&self) -> usize {
        self.skip_len_unchecked() as usize
    }

    fn skip_len_unchecked(&self) -> u64 {
        let t = self.horizon as u64;
        (1..self.down_dims.len())
            .map(|i| self.down_dims[i] as u64 * (t >> i))
            .sum()
    }

    /// f32 elements of condition-path scratch: condition, Mish(condition), step MLP hidden, FiLM.
    pub fn cond_scratch_len(&self) -> usize {
        self.cond_scratch_len_unchecked() as usize
    }

    fn cond_scratch_len_unchecked(&self) -> u64 {
        let max_d = self.down_dims.iter().copied().max().unwrap_or(0) as u64;
        2 * (self.step_embed_dim + self.global_cond_dim) as u64
            + 4 * self.step_embed_dim as u64
            + 2 * max_d
    }

    /// Activation elements one forward pass needs: three working buffers and the skips.
    pub fn activation_scratch_len(&self) -> usize {
        3 * self.max_activation_len() + self.skip_len()
    }

    /// f32 elements of scratch for one f32 U-Net forward (see [`crate::unet::Unet::forward`]).
    pub fn scratch_len(&self) -> usize {
        self.scratch_len_unchecked() as usize
    }

    fn scratch_len_unchecked(&self) -> u64 {
        3 * self.max_activation_len_unchecked()
            + self.skip_len_unchecked()
            + self.cond_scratch_len_unchecked()
    }

    /// Multiply-accumulates of one U-Net evaluation (convolutions and linear layers;
    /// ConvTranspose counted at every input position, padding taps included).
    pub fn macs(&self) -> u64 {
        use crate::params::{for_each_unet_layer, Layer, Stage};
        let t = self.horizon as u64;
        let last = self.levels() - 1;
        // Output positions per use of each weight, from where the layer sits.
        let block_len = |s: Stage| match s {
            Stage::Down(i) => t >> i,
            Stage::Mid => t >> last,
            Stage::Up(j) => t >> (last - j as usize),
        };
        let mut total = 0u64;
        let _ = for_each_unet_layer(self, &mut |layer, w, _| {
            let uses = match layer {
                Layer::BlockConv { norm: true, .. } | Layer::FinalBlock { norm: true } => 0,
                Layer::ActionNormalizer => 0,
                Layer::StepLinear { .. } | Layer::BlockCond { .. } => 1,
                Layer::BlockConv { stage, .. } | Layer::BlockResidual { stage, .. } => {
                    block_len(stage)
                }
                Layer::Resample {
                    stage: Stage::Down(i),
                } => t >> (i + 1),
                Layer::Resample { stage } => block_len(stage),
                Layer::FinalBlock { .. } | Layer::FinalOut => t,
            };
            total = total.saturating_add(w.numel().saturating_mul(uses));
            Ok::<(), ()>(())
        });
        total
    }
}

/// Noise schedule family. Only the one every Diffusion Policy config uses is supported.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum BetaSchedule {
    /// `squaredcos_cap_v2` (Nichol and Dhariwal's cosine schedule, betas capped at 0.999).
    SquaredCosCapV2,
}

/// What the network predicts.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Prediction {
    /// The added noise (`prediction_type = "epsilon"`).
    Epsilon,
}

/// The training-time diffusion schedule (model.md §4).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ScheduleConfig {
    pub num_train_timesteps: u32,
    pub beta_schedule: BetaSchedule,
    pub prediction: Prediction,
    /// Clamp the predicted x0 to [-1, 1].
    pub clip_sample: bool,
}

impl Default for ScheduleConfig {
    fn default() -> Self {
        ScheduleConfig {
            num_train_timesteps: 100,
            beta_schedule: BetaSchedule::SquaredCosCapV2,
            prediction: Prediction::Epsilon,
            clip_sample: true,
        }
    }
}

impl ScheduleConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.num_train_timesteps == 0 {
            return Err(ConfigError::Zero {
                field: "num_train_timesteps",
            });
        }
        let max = crate::schedule::MAX_TRAIN_TIMESTEPS as u64;
        if self.num_train_timesteps as u64 > max {
            return Err(ConfigError::TooLarge {
                field: "num_train_timesteps",
                value: self.num_train_timesteps as u64,
                max,
            });
        }
        Ok(())
    }
}

/// How the policy uses the denoiser in closed loop.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct PolicyConfig {
    /// Observation frames in the condition.
    pub n_obs_steps: u32,
    /// Actions executed per policy call.
    pub n_action_steps: u32,
}

impl Default for PolicyConfig {
    fn default() -> Self {
        PolicyConfig {
            n_obs_steps: 2,
            n_action_steps: 8,
        }
    }
}
