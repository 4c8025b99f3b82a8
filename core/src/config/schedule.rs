//! The training-time diffusion schedule.

use serde::{Deserialize, Serialize};

use crate::error::ConfigError;

/// Most training timesteps a schedule may have.
pub const MAX_TRAIN_TIMESTEPS: usize = 1000;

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

/// The training-time diffusion schedule (docs/model.md §4).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ScheduleConfig {
    /// Training diffusion timesteps `N` (100 in the reference), 1 to [`MAX_TRAIN_TIMESTEPS`].
    pub num_train_timesteps: u32,
    /// How the betas are spaced over the training timesteps.
    pub beta_schedule: BetaSchedule,
    /// What the network's output is.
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
    /// Checks that `num_train_timesteps` is in `1..=MAX_TRAIN_TIMESTEPS`.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.num_train_timesteps == 0 {
            return Err(ConfigError::Zero {
                field: "num_train_timesteps",
            });
        }
        let max = MAX_TRAIN_TIMESTEPS as u64;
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
