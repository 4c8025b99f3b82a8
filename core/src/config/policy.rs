//! How the policy uses the denoiser in closed loop.

use serde::{Deserialize, Serialize};

use super::UnetConfig;
use crate::error::ConfigError;

/// How the policy uses the denoiser in closed loop.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct PolicyConfig {
    /// Observation frames in the condition.
    pub n_obs_steps: u32,
    /// Actions executed per policy call.
    pub n_action_steps: u32,
}

impl PolicyConfig {
    /// At least one observation frame and one action, and no more actions than the horizon.
    pub fn validate(&self, unet: &UnetConfig) -> Result<(), ConfigError> {
        if self.n_obs_steps == 0 {
            return Err(ConfigError::Zero {
                field: "n_obs_steps",
            });
        }
        if self.n_action_steps == 0 {
            return Err(ConfigError::Zero {
                field: "n_action_steps",
            });
        }
        if self.n_action_steps > unet.horizon {
            return Err(ConfigError::TooLarge {
                field: "n_action_steps",
                value: self.n_action_steps as u64,
                max: unet.horizon as u64,
            });
        }
        Ok(())
    }
}

impl Default for PolicyConfig {
    fn default() -> Self {
        PolicyConfig {
            n_obs_steps: 2,
            n_action_steps: 8,
        }
    }
}
