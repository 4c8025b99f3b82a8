//! Configurations stored in the model file, their validation and the sizes derived from them.

use heapless::Vec;
use serde::{Deserialize, Serialize};

use crate::error::ConfigError;
use crate::nn::Conv2dGeom;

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

    /// Sequence length inside the blocks of `stage` (the horizon halved once per level down).
    pub fn stage_len(&self, stage: Stage) -> usize {
        let (t, last) = (self.horizon as usize, self.levels() - 1);
        match stage {
            Stage::Down(i) => t >> i,
            Stage::Mid => t >> last,
            Stage::Up(j) => t >> (last - j as usize),
        }
    }
}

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

/// Most conv stages a plain image trunk may have.
pub const MAX_STAGES: usize = 8;
/// Channels per GroupNorm group in the image trunk: the reference swaps every BatchNorm(C)
/// for GroupNorm(C / 16, C).
pub const TRUNK_GROUP_CHANNELS: u32 = 16;

/// The convolutional trunk of the image encoder.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Trunk {
    /// Conv stages, each `Conv2d(k, stride, padding k/2) -> GroupNorm(C/16) -> ReLU`: the
    /// microcontroller-sized trunk.
    Plain {
        /// Output channels of each stage, multiples of [`TRUNK_GROUP_CHANNELS`] up to 4096.
        widths: Vec<u32, MAX_STAGES>,
        /// Stride of each stage (1 to 4), one per width.
        strides: Vec<u32, MAX_STAGES>,
        /// Side of every stage's square kernel (odd, at most 15).
        kernel_size: u32,
    },
    /// torchvision's ResNet-18 without its pooling and classifier, every BatchNorm replaced by
    /// GroupNorm(C/16, C) and convolutions without bias, as the reference builds it.
    ResNet18,
}

/// The per-frame image encoder (docs/model.md §2): crop, trunk, spatial softmax, Linear -> ReLU.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ImageEncoderConfig {
    /// Side of the stored square RGB frame (96), given as `u8` HWC.
    pub frame_size: u32,
    /// Side of the centre crop the trunk sees (84); training crops at random offsets.
    pub crop_size: u32,
    /// The convolutions from the RGB crop to the feature maps the keypoints read.
    pub trunk: Trunk,
    /// Spatial-softmax keypoints (`Conv2d(C, K, 1)`), giving `2 K` expected coordinates.
    pub keypoints: u32,
    /// Width of `Linear(2 K, feature_dim) -> ReLU`.
    pub feature_dim: u32,
}

/// How one observation frame becomes features: the normalized low-dim state first, then the
/// image features. The U-Net condition is `n_obs_steps` such vectors, frame-major.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct EncoderConfig {
    /// Low-dim state values per frame (agent_pos: 2; a keypoint observation: more).
    pub low_dim: u32,
    /// The image encoder; `None` for a policy that sees only the low-dim state.
    pub image: Option<ImageEncoderConfig>,
}

/// One convolution of the image trunk.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TrunkConv {
    /// A stage of a [`Trunk::Plain`] trunk.
    Plain {
        /// Index into the trunk's `widths` and `strides`, from 0.
        stage: u8,
    },
    /// ResNet-18's 7x7 stem (followed by max pooling).
    Stem,
    /// `conv1` or `conv2` of a basic block of ResNet-18.
    Block {
        /// ResNet stage, 0 to 3 (`layer{stage+1}`).
        stage: u8,
        /// Block within the stage, 0 or 1.
        block: u8,
        /// 0 for `conv1`, 1 for `conv2`.
        conv: u8,
    },
    /// The 1x1 shortcut of the first block of a ResNet stage that changes size.
    Downsample {
        /// ResNet stage (`layer{stage+1}`): 1 to 3, as stage 0 keeps 64 channels and stride 1.
        stage: u8,
    },
}

/// Calls `f(conv, geometry, input_side)` for each trunk convolution in forward order.
pub fn for_each_trunk_conv<E>(
    img: &ImageEncoderConfig,
    f: &mut impl FnMut(TrunkConv, Conv2dGeom, usize) -> Result<(), E>,
) -> Result<(), E> {
    let mut size = img.crop_size as usize;
    match &img.trunk {
        Trunk::Plain {
            widths,
            strides,
            kernel_size,
        } => {
            let mut c_in = 3;
            for (i, (&w, &s)) in widths.iter().zip(strides).enumerate() {
                let g = Conv2dGeom {
                    c_in,
                    c_out: w as usize,
                    kernel: *kernel_size as usize,
                    stride: s as usize,
                    padding: *kernel_size as usize / 2,
                };
                f(TrunkConv::Plain { stage: i as u8 }, g, size)?;
                size = g.out_size(size);
                c_in = w as usize;
            }
        }
        Trunk::ResNet18 => {
            let stem = RESNET18_STEM;
            f(TrunkConv::Stem, stem, size)?;
            // Stem, then MaxPool2d(3, stride 2, padding 1).
            size = resnet_pool_out(stem.out_size(size));
            let mut c_in = 64;
            for (si, &(w, stride)) in RESNET18_STAGES.iter().enumerate() {
                let w = w as usize;
                for block in 0..2u8 {
                    let s = if block == 0 { stride as usize } else { 1 };
                    let conv = |conv: u8, c_in, stride| {
                        (
                            TrunkConv::Block {
                                stage: si as u8,
                                block,
                                conv,
                            },
                            Conv2dGeom {
                                c_in,
                                c_out: w,
                                kernel: 3,
                                stride,
                                padding: 1,
                            },
                        )
                    };
                    let (n1, g1) = conv(0, c_in, s);
                    f(n1, g1, size)?;
                    let mid = g1.out_size(size);
                    let (n2, g2) = conv(1, w, 1);
                    f(n2, g2, mid)?;
                    if s != 1 || c_in != w {
                        let g = Conv2dGeom {
                            c_in,
                            c_out: w,
                            kernel: 1,
                            stride: s,
                            padding: 0,
                        };
                        f(TrunkConv::Downsample { stage: si as u8 }, g, size)?;
                    }
                    size = mid;
                    c_in = w;
                }
            }
        }
    }
    Ok(())
}

/// Side after ResNet's `MaxPool2d(3, stride 2, padding 1)`.
pub fn resnet_pool_out(size: usize) -> usize {
    (size + 2).saturating_sub(3) / 2 + 1
}

/// ResNet-18's stem: a 7x7 stride-2 convolution from RGB to 64 channels (then max pooling,
/// [`resnet_pool_out`]).
pub const RESNET18_STEM: Conv2dGeom = Conv2dGeom {
    c_in: 3,
    c_out: 64,
    kernel: 7,
    stride: 2,
    padding: 3,
};

/// ResNet-18's stage widths and the strides of their first blocks.
pub const RESNET18_STAGES: [(u32, u32); 4] = [(64, 1), (128, 2), (256, 2), (512, 2)];

impl ImageEncoderConfig {
    /// Activation elements [`crate::encoder::encode_image`] needs (trunk buffers and keypoint
    /// maps).
    pub fn act_scratch_len(&self) -> usize {
        let (_, s) = self.trunk_output();
        let bufs = match self.trunk {
            Trunk::Plain { .. } => 2,
            Trunk::ResNet18 => 3,
        };
        bufs * self.max_activation_len() + self.keypoints as usize * s * s
    }

    /// Channels and side of the trunk's output.
    pub fn trunk_output(&self) -> (usize, usize) {
        let mut c = 3;
        let mut s = self.crop_size as usize;
        for_each_trunk_conv(self, &mut |_, g: Conv2dGeom, size_in| {
            c = g.c_out;
            s = g.out_size(size_in);
            Ok::<(), ()>(())
        })
        .ok();
        (c, s)
    }

    /// Largest `channels * h * w` of any trunk activation, the crop included.
    pub fn max_activation_len(&self) -> usize {
        self.max_activation_len_u64() as usize
    }

    /// In u64, so a hostile header cannot wrap it on 32-bit targets before it is checked.
    fn max_activation_len_u64(&self) -> u64 {
        let crop = self.crop_size as u64;
        let mut m = 3 * crop * crop;
        for_each_trunk_conv(self, &mut |_, g: Conv2dGeom, size_in| {
            let s = g.out_size(size_in) as u64;
            m = m.max((g.c_out as u64).saturating_mul(s * s));
            Ok::<(), ()>(())
        })
        .ok();
        let (_, s) = self.trunk_output();
        m.max((self.keypoints as u64).saturating_mul((s * s) as u64))
    }

    /// Multiply-accumulates of one frame through trunk, keypoints and the linear layer.
    pub fn macs(&self) -> u64 {
        let mut total = 0u64;
        for_each_trunk_conv(self, &mut |_, g: Conv2dGeom, size_in| {
            let s = g.out_size(size_in) as u64;
            let per = g.c_out as u64 * g.c_in as u64 * (g.kernel * g.kernel) as u64;
            total = total.saturating_add(s * s * per);
            Ok::<(), ()>(())
        })
        .ok();
        let (c, s) = self.trunk_output();
        let k = self.keypoints as u64;
        total
            .saturating_add((s * s) as u64 * c as u64 * k)
            .saturating_add(2 * k * self.feature_dim as u64)
    }

    fn validate(&self) -> Result<(), ConfigError> {
        for (field, v) in [
            ("frame_size", self.frame_size),
            ("crop_size", self.crop_size),
            ("keypoints", self.keypoints),
            ("feature_dim", self.feature_dim),
        ] {
            if v == 0 {
                return Err(ConfigError::Zero { field });
            }
            if v > 4096 {
                return Err(ConfigError::TooLarge {
                    field,
                    value: v as u64,
                    max: 4096,
                });
            }
        }
        if self.crop_size > self.frame_size {
            return Err(ConfigError::TooLarge {
                field: "crop_size",
                value: self.crop_size as u64,
                max: self.frame_size as u64,
            });
        }
        if let Trunk::Plain {
            widths,
            strides,
            kernel_size,
        } = &self.trunk
        {
            if widths.is_empty() {
                return Err(ConfigError::Zero {
                    field: "trunk.widths",
                });
            }
            if widths.len() != strides.len() {
                return Err(ConfigError::StageCount {
                    widths: widths.len(),
                    strides: strides.len(),
                });
            }
            if *kernel_size == 0 {
                return Err(ConfigError::Zero {
                    field: "trunk.kernel_size",
                });
            }
            if *kernel_size > 15 {
                return Err(ConfigError::TooLarge {
                    field: "trunk.kernel_size",
                    value: *kernel_size as u64,
                    max: 15,
                });
            }
            if kernel_size % 2 == 0 {
                return Err(ConfigError::EvenKernel {
                    kernel_size: *kernel_size,
                });
            }
            for &w in widths {
                if w == 0 || w % TRUNK_GROUP_CHANNELS != 0 || w > 4096 {
                    return Err(ConfigError::ChannelsNotDivisible {
                        channels: w,
                        n_groups: TRUNK_GROUP_CHANNELS,
                    });
                }
            }
            for &s in strides {
                if s == 0 {
                    return Err(ConfigError::Zero {
                        field: "trunk.strides",
                    });
                }
                if s > 4 {
                    return Err(ConfigError::TooLarge {
                        field: "trunk.strides",
                        value: s as u64,
                        max: 4,
                    });
                }
            }
        }
        let mut size = self.crop_size as usize;
        let mut ok = true;
        for_each_trunk_conv(self, &mut |_, g: Conv2dGeom, size_in| {
            if size_in + 2 * g.padding < g.kernel {
                ok = false;
            }
            size = g.out_size(size_in);
            Ok::<(), ()>(())
        })
        .ok();
        if !ok || size == 0 {
            return Err(ConfigError::Zero {
                field: "trunk output size (crop too small for the trunk)",
            });
        }
        let m = self.max_activation_len_u64();
        if m > (u32::MAX / 16) as u64 {
            return Err(ConfigError::TooLarge {
                field: "trunk activations",
                value: m,
                max: (u32::MAX / 16) as u64,
            });
        }
        Ok(())
    }
}

impl EncoderConfig {
    /// Features of one frame: `low_dim + feature_dim`.
    pub fn frame_features(&self) -> usize {
        self.low_dim as usize + self.image.as_ref().map_or(0, |i| i.feature_dim as usize)
    }

    /// Checks the encoder and that its output is the U-Net's condition for `n_obs` frames.
    pub fn validate(&self, n_obs: u32, unet: &UnetConfig) -> Result<(), ConfigError> {
        if self.low_dim > MAX_DIM {
            return Err(ConfigError::TooLarge {
                field: "low_dim",
                value: self.low_dim as u64,
                max: MAX_DIM as u64,
            });
        }
        if let Some(img) = &self.image {
            img.validate()?;
        }
        if self.frame_features() == 0 {
            return Err(ConfigError::Zero {
                field: "encoder features (low_dim + feature_dim)",
            });
        }
        let expected = self.frame_features() as u64 * n_obs as u64;
        if expected != unet.global_cond_dim as u64 {
            return Err(ConfigError::CondMismatch {
                encoder: expected,
                unet: unet.global_cond_dim,
            });
        }
        Ok(())
    }

    /// f32 elements of scratch for encoding one frame.
    pub fn scratch_len(&self) -> usize {
        self.image
            .as_ref()
            .map_or(0, |img| img.act_scratch_len() + 2 * img.keypoints as usize)
    }
}
