//! The observation encoder's configuration, its validation, sizes and the image trunk's
//! topology.

use heapless::Vec;
use serde::{Deserialize, Serialize};

use super::{UnetConfig, MAX_DIM};
use crate::error::ConfigError;
use crate::nn::Conv2dGeom;

/// Most conv stages a plain image trunk may have.
pub const MAX_STAGES: usize = 8;
/// Largest frame side, crop side, keypoint count, feature width and trunk width accepted.
pub const MAX_IMAGE_DIM: u32 = 4096;
/// Largest side of a plain trunk's square kernel.
pub const MAX_TRUNK_KERNEL: u32 = 15;
/// Largest stride of a plain trunk's stage.
pub const MAX_TRUNK_STRIDE: u32 = 4;
/// Channels per GroupNorm group in the image trunk: the reference swaps every BatchNorm(C)
/// for GroupNorm(C / 16, C).
pub const TRUNK_GROUP_CHANNELS: u32 = 16;

/// The convolutional trunk of the image encoder.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Trunk {
    /// Conv stages, each `Conv2d(k, stride, padding k/2) -> GroupNorm(C/16) -> ReLU`: the
    /// microcontroller-sized trunk.
    Plain {
        /// Output channels of each stage, multiples of [`TRUNK_GROUP_CHANNELS`] up to
        /// [`MAX_IMAGE_DIM`].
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

/// How a pixel value `p` (0 to 255) of channel `c` enters the trunk (docs/model.md §2).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum PixelMap {
    /// `2 p / 255 - 1` on every channel: the fixed map of this project's trainer, no tensors.
    #[default]
    Symmetric,
    /// `(p / 255) scale[c] + offset[c]`, from the tensors `normalizer.pixels.{scale,offset}`
    /// (3 values each): a per-channel mean/std or min/max normalization fitted elsewhere, as
    /// LeRobot's (`(p / 255 - mean) / std` is `scale = 1 / std`, `offset = -mean / std`).
    PerChannel,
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
    /// How pixels are normalized before the trunk (model files before format 6: symmetric).
    pub pixels: PixelMap,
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

/// One step of the image trunk's graph, in the order [`trunk_steps`] lists them. The graph
/// keeps one current feature map `(channels, side, side)`; `side` is the step's input side.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TrunkStep {
    /// `Conv2d -> GroupNorm(C / 16) -> ReLU`: a stage of a plain trunk (its conv with a bias)
    /// or ResNet-18's stem (without).
    ConvNorm {
        /// Which convolution.
        conv: TrunkConv,
        /// Its geometry.
        geom: Conv2dGeom,
        /// Input side.
        side: usize,
        /// The convolution has a bias.
        bias: bool,
    },
    /// ResNet's `MaxPool2d(3, stride 2, padding 1)` after the stem.
    MaxPool {
        /// Channels of the feature map.
        channels: usize,
        /// Input side.
        side: usize,
    },
    /// A basic block of ResNet-18:
    /// `ReLU(norm(conv2(ReLU(norm(conv1(x))))) + shortcut(x))`, the shortcut `norm(conv 1x1)`
    /// when the block changes the shape, else `x`. Its convolutions have no bias.
    BasicBlock {
        /// ResNet stage, 0 to 3 (`layer{stage+1}`).
        stage: u8,
        /// Block within the stage, 0 or 1.
        block: u8,
        /// `conv1` (strided in the first block of stages 1 to 3).
        conv1: Conv2dGeom,
        /// `conv2`, on `conv1`'s output.
        conv2: Conv2dGeom,
        /// The 1x1 shortcut convolution, when the block changes the shape.
        shortcut: Option<Conv2dGeom>,
        /// Input side.
        side: usize,
    },
}

impl TrunkStep {
    /// Channels and side of the feature map this step writes.
    pub fn output(&self) -> (usize, usize) {
        match *self {
            TrunkStep::ConvNorm { geom, side, .. } => (geom.c_out, geom.out_size(side)),
            TrunkStep::MaxPool { channels, side } => (channels, resnet_pool_out(side)),
            TrunkStep::BasicBlock {
                conv1, conv2, side, ..
            } => (conv2.c_out, conv2.out_size(conv1.out_size(side))),
        }
    }
}

/// The steps of the image trunk from the RGB crop to the feature maps the keypoints read: a
/// plain trunk's stages, or ResNet-18's stem, max pooling and eight basic blocks.
pub fn trunk_steps(img: &ImageEncoderConfig) -> TrunkSteps<'_> {
    TrunkSteps {
        img,
        index: 0,
        channels: 3,
        side: img.crop_size as usize,
    }
}

/// The iterator [`trunk_steps`] returns: it tracks the current feature map's shape.
#[derive(Clone, Debug)]
pub struct TrunkSteps<'c> {
    img: &'c ImageEncoderConfig,
    index: usize,
    channels: usize,
    side: usize,
}

impl Iterator for TrunkSteps<'_> {
    type Item = TrunkStep;

    fn next(&mut self) -> Option<TrunkStep> {
        let (c_in, side, i) = (self.channels, self.side, self.index);
        let step = match &self.img.trunk {
            Trunk::Plain {
                widths,
                strides,
                kernel_size,
            } => {
                let (&w, &s) = widths.get(i).zip(strides.get(i))?;
                TrunkStep::ConvNorm {
                    conv: TrunkConv::Plain { stage: i as u8 },
                    geom: Conv2dGeom {
                        c_in,
                        c_out: w as usize,
                        kernel: *kernel_size as usize,
                        stride: s as usize,
                        padding: *kernel_size as usize / 2,
                    },
                    side,
                    bias: true,
                }
            }
            Trunk::ResNet18 => match i {
                0 => TrunkStep::ConvNorm {
                    conv: TrunkConv::Stem,
                    geom: RESNET18_STEM,
                    side,
                    bias: false,
                },
                1 => TrunkStep::MaxPool {
                    channels: c_in,
                    side,
                },
                _ => {
                    let (stage, block) = ((i - 2) / 2, (i - 2) % 2);
                    let &(w, stride) = RESNET18_STAGES.get(stage)?;
                    let (w, stride) = (w as usize, if block == 0 { stride as usize } else { 1 });
                    let conv1 = Conv2dGeom {
                        c_in,
                        c_out: w,
                        kernel: 3,
                        stride,
                        padding: 1,
                    };
                    let shortcut = (stride != 1 || c_in != w).then_some(Conv2dGeom {
                        kernel: 1,
                        padding: 0,
                        ..conv1
                    });
                    TrunkStep::BasicBlock {
                        stage: stage as u8,
                        block: block as u8,
                        conv1,
                        conv2: Conv2dGeom {
                            c_in: w,
                            stride: 1,
                            ..conv1
                        },
                        shortcut,
                        side,
                    }
                }
            },
        };
        (self.channels, self.side) = step.output();
        self.index += 1;
        Some(step)
    }
}

/// Calls `f(conv, geometry, input_side)` for each trunk convolution in forward order (the
/// order of [`trunk_steps`]; a basic block's `conv1`, `conv2`, then its shortcut).
pub fn for_each_trunk_conv<E>(
    img: &ImageEncoderConfig,
    f: &mut impl FnMut(TrunkConv, Conv2dGeom, usize) -> Result<(), E>,
) -> Result<(), E> {
    for step in trunk_steps(img) {
        match step {
            TrunkStep::ConvNorm {
                conv, geom, side, ..
            } => f(conv, geom, side)?,
            TrunkStep::MaxPool { .. } => {}
            TrunkStep::BasicBlock {
                stage,
                block,
                conv1,
                conv2,
                shortcut,
                side,
            } => {
                let conv = |conv| TrunkConv::Block { stage, block, conv };
                f(conv(0), conv1, side)?;
                f(conv(1), conv2, conv1.out_size(side))?;
                if let Some(g) = shortcut {
                    f(TrunkConv::Downsample { stage }, g, side)?;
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
        self.trunk_buffers() * self.max_activation_len() + self.keypoints as usize * s * s
    }

    /// Activation buffers of [`ImageEncoderConfig::max_activation_len`] elements the trunk
    /// graph works in: the input and the output of a step, and a basic block's inner one.
    pub fn trunk_buffers(&self) -> usize {
        match self.trunk {
            Trunk::Plain { .. } => 2,
            Trunk::ResNet18 => 3,
        }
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
            if v > MAX_IMAGE_DIM {
                return Err(ConfigError::TooLarge {
                    field,
                    value: v as u64,
                    max: MAX_IMAGE_DIM as u64,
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
            if *kernel_size > MAX_TRUNK_KERNEL {
                return Err(ConfigError::TooLarge {
                    field: "trunk.kernel_size",
                    value: *kernel_size as u64,
                    max: MAX_TRUNK_KERNEL as u64,
                });
            }
            if kernel_size % 2 == 0 {
                return Err(ConfigError::EvenKernel {
                    kernel_size: *kernel_size,
                });
            }
            for &w in widths {
                if w == 0 || w % TRUNK_GROUP_CHANNELS != 0 || w > MAX_IMAGE_DIM {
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
                if s > MAX_TRUNK_STRIDE {
                    return Err(ConfigError::TooLarge {
                        field: "trunk.strides",
                        value: s as u64,
                        max: MAX_TRUNK_STRIDE as u64,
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
