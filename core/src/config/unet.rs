//! The U-Net's configuration, its validation, sizes and topology.

use heapless::Vec;
use serde::{Deserialize, Serialize};

use crate::error::ConfigError;

/// Most U-Net levels a configuration may have (the reference uses 3).
pub const MAX_LEVELS: usize = 8;
/// Largest channel count, horizon or condition width accepted: keeps every size in `u32`
/// and int32 accumulators safe on 32-bit targets.
pub const MAX_DIM: u32 = 1 << 16;

/// The conditional 1-D U-Net of Diffusion Policy (docs/model.md §1).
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

/// Where a residual block sits.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stage {
    /// Level `i` of the down path, from the input (`down_modules.{i}`).
    Down(u8),
    /// The bottleneck after the last level (`mid_modules`).
    Mid,
    /// Stage `j` of the up path, from the bottleneck (`up_modules.{j}`): its blocks run at the
    /// length of level `levels - 1 - j`, the first on the skip concatenation, and give the
    /// channels of level `levels - 2 - j`; then it upsamples.
    Up(u8),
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
        let input = self.action_dim as u64 * self.horizon as u64;
        unet_steps(self).fold(input, |m, step| m.max(step.output_len()))
    }

    /// Elements kept for the skip connections that the up path uses (`s0` is never read).
    pub fn skip_len(&self) -> usize {
        self.skip_len_unchecked() as usize
    }

    fn skip_len_unchecked(&self) -> u64 {
        unet_steps(self)
            .map(|step| match step {
                UnetStep::PushSkip { channels, len, .. } => {
                    (channels as u64).saturating_mul(len as u64)
                }
                _ => 0,
            })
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
}

/// One step of the U-Net's forward graph (docs/model.md §1), in the order [`unet_steps`] lists
/// them. The graph keeps one current activation `x`, channel-major `(channels, len)`; every
/// step reads it and, but for the markers, replaces it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum UnetStep {
    /// `ConditionalResidualBlock1D` number `block` (0 or 1) of `stage`:
    /// `x (c_in, len) -> (c_out, len)`, FiLM-conditioned on the step and the observations.
    ResBlock {
        /// Where the block sits.
        stage: Stage,
        /// 0 or 1.
        block: u8,
        /// Input channels (twice the level's width for the first block of an up stage).
        c_in: usize,
        /// Output channels.
        c_out: usize,
        /// Sequence length.
        len: usize,
    },
    /// `x` is kept as the skip connection of down level `level` (`1..levels`; the reference
    /// also keeps level 0's but never reads it). Skips are popped in reverse order.
    PushSkip {
        /// The down level.
        level: usize,
        /// Channels of `x`.
        channels: usize,
        /// Length of `x`.
        len: usize,
    },
    /// `Downsample1d` closing down level `level`: Conv1d(C, C, 3, stride 2, padding 1),
    /// `(channels, len) -> (channels, len / 2)`.
    Downsample {
        /// The down level (`Stage::Down(level)` owns the parameters).
        level: u8,
        /// Channels of `x`.
        channels: usize,
        /// Length of `x` before.
        len: usize,
    },
    /// A marker: `x` is the intersection, the mid blocks' output that Crossway's state decoder
    /// reads (docs/model.md §3). Nothing is computed.
    Intersection {
        /// Channels of `x`.
        channels: usize,
        /// Length of `x`.
        len: usize,
    },
    /// The skip of down level `level` is popped and concatenated after `x` on the channel axis:
    /// `(channels, len) -> (2 channels, len)`.
    PopSkip {
        /// The down level the skip came from.
        level: usize,
        /// Channels of `x` (and of the skip).
        channels: usize,
        /// Length of both.
        len: usize,
    },
    /// `Upsample1d` closing up stage `stage`: ConvTranspose1d(C, C, 4, stride 2, padding 1),
    /// `(channels, len) -> (channels, 2 len)`. Every up stage upsamples, the last one too (a
    /// reference quirk kept for checkpoint compatibility).
    Upsample {
        /// The up stage (`Stage::Up(stage)` owns the parameters).
        stage: u8,
        /// Channels of `x`.
        channels: usize,
        /// Length of `x` before.
        len: usize,
    },
    /// The final `Conv1dBlock` (Conv1d, GroupNorm, Mish): `(channels, len) -> (channels, len)`.
    FinalBlock {
        /// Channels of `x`.
        channels: usize,
        /// Length of `x`.
        len: usize,
    },
    /// The final `Conv1d(channels, action_dim, 1)`: the predicted noise, `(action_dim, len)`.
    Output {
        /// Channels of `x`.
        channels: usize,
        /// Output channels.
        action_dim: usize,
        /// Length of `x` (the horizon).
        len: usize,
    },
}

impl UnetStep {
    /// The shape `(channels, len)` of `x` after this step (a marker leaves it as it was).
    /// The one statement of how each step changes the activation's shape.
    pub fn output(&self) -> (usize, usize) {
        match *self {
            UnetStep::ResBlock { c_out, len, .. } => (c_out, len),
            UnetStep::PushSkip { channels, len, .. }
            | UnetStep::Intersection { channels, len }
            | UnetStep::FinalBlock { channels, len } => (channels, len),
            UnetStep::Downsample { channels, len, .. } => (channels, len / 2),
            UnetStep::PopSkip { channels, len, .. } => (channels.saturating_mul(2), len),
            UnetStep::Upsample { channels, len, .. } => (channels, len.saturating_mul(2)),
            UnetStep::Output {
                action_dim, len, ..
            } => (action_dim, len),
        }
    }

    /// Elements of the activation this step writes (the concatenation for [`UnetStep::PopSkip`];
    /// 0 for a marker), in u64 so that an unchecked configuration cannot wrap it.
    pub fn output_len(&self) -> u64 {
        if matches!(
            self,
            UnetStep::PushSkip { .. } | UnetStep::Intersection { .. }
        ) {
            return 0;
        }
        let (channels, len) = self.output();
        (channels as u64).saturating_mul(len as u64)
    }
}

/// The steps of one U-Net evaluation after the condition is built, in forward order: per down
/// level two residual blocks, the skip (from level 1 on) and a downsample (but for the last
/// level); two mid blocks and the intersection; per up stage the skip's concatenation, two
/// residual blocks and an upsample; the final block and the output convolution. Empty for a
/// configuration without levels.
pub fn unet_steps(cfg: &UnetConfig) -> UnetSteps<'_> {
    UnetSteps {
        cfg,
        at: if cfg.levels() == 0 {
            Cursor::Done
        } else {
            Cursor::Down { level: 0, part: 0 }
        },
        channels: cfg.action_dim as usize,
        len: cfg.horizon as usize,
    }
}

/// The iterator [`unet_steps`] returns: it tracks the current activation's shape.
#[derive(Clone, Debug)]
pub struct UnetSteps<'c> {
    cfg: &'c UnetConfig,
    at: Cursor,
    channels: usize,
    len: usize,
}

/// Where [`UnetSteps`] is: a path, the level or stage on it, and the step within it.
#[derive(Clone, Copy, Debug)]
enum Cursor {
    Down { level: usize, part: u8 },
    Mid { part: u8 },
    Up { stage: usize, part: u8 },
    Final { part: u8 },
    Done,
}

impl Iterator for UnetSteps<'_> {
    type Item = UnetStep;

    fn next(&mut self) -> Option<UnetStep> {
        let levels = self.cfg.levels();
        let (c, len) = (self.channels, self.len);
        let block = |stage, block, c_out| UnetStep::ResBlock {
            stage,
            block,
            c_in: c,
            c_out,
            len,
        };
        loop {
            let (step, next) = match self.at {
                Cursor::Down { level, part } => {
                    let stage = Stage::Down(level as u8);
                    let done = if level + 1 < levels {
                        Cursor::Down {
                            level: level + 1,
                            part: 0,
                        }
                    } else {
                        Cursor::Mid { part: 0 }
                    };
                    let next = Cursor::Down {
                        level,
                        part: part + 1,
                    };
                    match part {
                        0 | 1 => (Some(block(stage, part, self.cfg.dim(level))), next),
                        2 => (
                            (level > 0).then_some(UnetStep::PushSkip {
                                level,
                                channels: c,
                                len,
                            }),
                            next,
                        ),
                        _ => (
                            (level + 1 < levels).then_some(UnetStep::Downsample {
                                level: level as u8,
                                channels: c,
                                len,
                            }),
                            done,
                        ),
                    }
                }
                Cursor::Mid { part } => match part {
                    0 | 1 => (
                        Some(block(Stage::Mid, part, c)),
                        Cursor::Mid { part: part + 1 },
                    ),
                    _ => (
                        Some(UnetStep::Intersection { channels: c, len }),
                        if levels > 1 {
                            Cursor::Up { stage: 0, part: 0 }
                        } else {
                            Cursor::Final { part: 0 }
                        },
                    ),
                },
                Cursor::Up { stage, part } => {
                    // Up stage j ends at level levels - 2 - j and reads the skip of the level above.
                    let level = levels - 2 - stage;
                    let next = Cursor::Up {
                        stage,
                        part: part + 1,
                    };
                    let s = Stage::Up(stage as u8);
                    match part {
                        0 => (
                            Some(UnetStep::PopSkip {
                                level: level + 1,
                                channels: c,
                                len,
                            }),
                            next,
                        ),
                        1 | 2 => (Some(block(s, part - 1, self.cfg.dim(level))), next),
                        _ => (
                            Some(UnetStep::Upsample {
                                stage: stage as u8,
                                channels: c,
                                len,
                            }),
                            if level > 0 {
                                Cursor::Up {
                                    stage: stage + 1,
                                    part: 0,
                                }
                            } else {
                                Cursor::Final { part: 0 }
                            },
                        ),
                    }
                }
                Cursor::Final { part: 0 } => (
                    Some(UnetStep::FinalBlock { channels: c, len }),
                    Cursor::Final { part: 1 },
                ),
                Cursor::Final { .. } => (
                    Some(UnetStep::Output {
                        channels: c,
                        action_dim: self.cfg.action_dim as usize,
                        len,
                    }),
                    Cursor::Done,
                ),
                Cursor::Done => return None,
            };
            self.at = next;
            if let Some(step) = step {
                (self.channels, self.len) = step.output();
                return Some(step);
            }
        }
    }
}
