//! The one definition of the U-Net's parameter tensors: their names, shapes and order.
//!
//! The model file lists tensors in this order, the forward pass consumes them in this order,
//! and the importer and trainer name them from here. The canonical names are diffusion_policy's
//! state-dict keys without the `model.` prefix; [`Naming::LeRobot`] gives LeRobot's keys.

use core::fmt;

use crate::config::{
    for_each_trunk_conv, unet_steps, EncoderConfig, PixelMap, Stage, Trunk, TrunkConv, UnetConfig,
    UnetStep,
};

/// A tensor shape of rank 1 to 4.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shape {
    dims: [u32; 4],
    rank: u8,
}

impl Shape {
    /// A shape from its dimensions; `None` for rank 0 or above 4.
    pub fn new(dims: &[u32]) -> Option<Shape> {
        if dims.is_empty() || dims.len() > 4 {
            return None;
        }
        let mut d = [0u32; 4];
        d[..dims.len()].copy_from_slice(dims);
        Some(Shape {
            dims: d,
            rank: dims.len() as u8,
        })
    }
    pub(crate) fn of<const N: usize>(dims: [usize; N]) -> Shape {
        let mut d = [0u32; 4];
        for (o, v) in d.iter_mut().zip(dims) {
            *o = v as u32;
        }
        Shape {
            dims: d,
            rank: N as u8,
        }
    }
    /// The dimensions, outermost first (1 to 4 of them).
    pub fn dims(&self) -> &[u32] {
        &self.dims[..self.rank as usize]
    }
    /// Number of elements (saturating at `u64::MAX`).
    pub fn numel(&self) -> u64 {
        self.dims()
            .iter()
            .fold(1u64, |n, &d| n.saturating_mul(d as u64))
    }
}

impl fmt::Display for Shape {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "[")?;
        for (i, d) in self.dims().iter().enumerate() {
            if i > 0 {
                write!(f, ", ")?;
            }
            write!(f, "{d}")?;
        }
        write!(f, "]")
    }
}

/// Which published state-dict naming to produce.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Naming {
    /// `real-stanford/diffusion_policy` (and the Crossway fork):
    /// `down_modules.0.0.blocks.0.block.0.weight`.
    DiffusionPolicy,
    /// `huggingface/lerobot`: `down_modules.0.0.conv1.block.0.weight`.
    LeRobot,
}

/// Weight or bias (for GroupNorm: gamma or beta; for a normalizer: scale or offset).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Param {
    /// `weight` (GroupNorm: gamma; a normalizer: `scale`).
    Weight,
    /// `bias` (GroupNorm: beta; a normalizer: `offset`).
    Bias,
}

/// One layer that owns parameters.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Layer {
    /// The action normalizer (`scale`, `offset`): stored first in the model file.
    ActionNormalizer,
    /// The low-dim observation normalizer (`scale`, `offset`).
    ObsNormalizer,
    /// The per-channel pixel normalizer (`scale`, `offset`, 3 values each) of an image encoder
    /// with [`crate::config::PixelMap::PerChannel`].
    PixelNormalizer,
    /// A trunk convolution (`norm = false`) or the GroupNorm after it (`norm = true`).
    TrunkConv {
        /// Which convolution of the trunk.
        conv: TrunkConv,
        /// `true` for the GroupNorm, `false` for the convolution.
        norm: bool,
    },
    /// The spatial-softmax keypoint projection `Conv2d(C, K, 1)`.
    Keypoints,
    /// `Linear(2 K, feature_dim)` after the spatial softmax.
    ImageFc,
    /// `diffusion_step_encoder.{1,3}`: the Linear layers of the step MLP.
    StepLinear {
        /// Position in `diffusion_step_encoder`: 1 (`Linear(d, 4 d)`) or 3 (`Linear(4 d, d)`),
        /// `d` the step embedding width.
        index: u8,
    },
    /// Conv (`norm = false`) or GroupNorm (`norm = true`) of `Conv1dBlock` `conv` (0 or 1).
    BlockConv {
        /// Where the residual block sits.
        stage: Stage,
        /// Residual block within the stage, 0 or 1.
        block: u8,
        /// `Conv1dBlock` within the residual block, 0 or 1.
        conv: u8,
        /// `true` for the GroupNorm, `false` for the convolution.
        norm: bool,
    },
    /// The FiLM Linear of a residual block.
    BlockCond {
        /// Where the residual block sits.
        stage: Stage,
        /// Residual block within the stage, 0 or 1.
        block: u8,
    },
    /// The 1x1 residual Conv1d (only where in != out channels).
    BlockResidual {
        /// Where the residual block sits.
        stage: Stage,
        /// Residual block within the stage, 0 or 1.
        block: u8,
    },
    /// The Downsample1d / Upsample1d conv after the two blocks of a level.
    Resample {
        /// `Stage::Down(i)` for every level but the last, or `Stage::Up(j)`; never
        /// `Stage::Mid`.
        stage: Stage,
    },
    /// The final `Conv1dBlock` (conv or GroupNorm).
    FinalBlock {
        /// `true` for the GroupNorm, `false` for the convolution.
        norm: bool,
    },
    /// The final 1x1 Conv1d to `action_dim` channels.
    FinalOut,
}

/// The name of one parameter tensor.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TensorName {
    /// The layer that owns the tensor.
    pub layer: Layer,
    /// Which of the layer's tensors.
    pub param: Param,
}

impl TensorName {
    /// Formats the name in the given naming, without any prefix.
    pub fn display(self, naming: Naming) -> impl fmt::Display {
        NameDisplay(self, naming)
    }
}

impl fmt::Display for TensorName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        NameDisplay(*self, Naming::DiffusionPolicy).fmt(f)
    }
}

struct NameDisplay(TensorName, Naming);

impl fmt::Display for NameDisplay {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let NameDisplay(name, naming) = *self;
        let wb = match name.param {
            Param::Weight => "weight",
            Param::Bias => "bias",
        };
        let stage = |f: &mut fmt::Formatter<'_>, s: Stage| match s {
            Stage::Down(i) => write!(f, "down_modules.{i}"),
            Stage::Mid => write!(f, "mid_modules"),
            Stage::Up(i) => write!(f, "up_modules.{i}"),
        };
        let lerobot = naming == Naming::LeRobot;
        match name.layer {
            Layer::ActionNormalizer => match name.param {
                Param::Weight => write!(f, "normalizer.action.scale"),
                Param::Bias => write!(f, "normalizer.action.offset"),
            },
            Layer::ObsNormalizer => match name.param {
                Param::Weight => write!(f, "normalizer.obs.scale"),
                Param::Bias => write!(f, "normalizer.obs.offset"),
            },
            Layer::PixelNormalizer => match name.param {
                Param::Weight => write!(f, "normalizer.pixels.scale"),
                Param::Bias => write!(f, "normalizer.pixels.offset"),
            },
            Layer::TrunkConv { conv, norm } => {
                let (conv_name, norm_name) = match conv {
                    TrunkConv::Plain { .. } => ("conv", "norm"),
                    _ => ("conv", "bn"),
                };
                match conv {
                    TrunkConv::Plain { stage } => {
                        let part = if norm { norm_name } else { conv_name };
                        write!(f, "obs_encoder.trunk.{stage}.{part}.{wb}")
                    }
                    TrunkConv::Stem => {
                        let part = if norm { "bn1" } else { "conv1" };
                        write!(f, "obs_encoder.backbone.{part}.{wb}")
                    }
                    TrunkConv::Block { stage, block, conv } => {
                        let part = if norm { "bn" } else { "conv" };
                        write!(
                            f,
                            "obs_encoder.backbone.layer{}.{block}.{part}{}.{wb}",
                            stage + 1,
                            conv + 1
                        )
                    }
                    TrunkConv::Downsample { stage } => write!(
                        f,
                        "obs_encoder.backbone.layer{}.0.downsample.{}.{wb}",
                        stage + 1,
                        norm as u8
                    ),
                }
            }
            Layer::Keypoints => write!(f, "obs_encoder.keypoints.{wb}"),
            Layer::ImageFc => write!(f, "obs_encoder.fc.{wb}"),
            Layer::StepLinear { index } => write!(f, "diffusion_step_encoder.{index}.{wb}"),
            Layer::BlockConv {
                stage: s,
                block,
                conv,
                norm,
            } => {
                stage(f, s)?;
                let sub = norm as u8;
                if lerobot {
                    write!(f, ".{block}.conv{}.block.{sub}.{wb}", conv + 1)
                } else {
                    write!(f, ".{block}.blocks.{conv}.block.{sub}.{wb}")
                }
            }
            Layer::BlockCond { stage: s, block } => {
                stage(f, s)?;
                write!(f, ".{block}.cond_encoder.1.{wb}")
            }
            Layer::BlockResidual { stage: s, block } => {
                stage(f, s)?;
                write!(f, ".{block}.residual_conv.{wb}")
            }
            Layer::Resample { stage: s } => {
                stage(f, s)?;
                if lerobot {
                    write!(f, ".2.{wb}")
                } else {
                    write!(f, ".2.conv.{wb}")
                }
            }
            Layer::FinalBlock { norm } => write!(f, "final_conv.0.block.{}.{wb}", norm as u8),
            Layer::FinalOut => write!(f, "final_conv.1.{wb}"),
        }
    }
}

/// Calls `f` for every tensor of a model file without an observation encoder: the action
/// normalizer, then the U-Net parameters in forward order. Stops at the first error of `f`.
pub fn for_each_tensor<E>(
    cfg: &UnetConfig,
    f: &mut impl FnMut(TensorName, Shape) -> Result<(), E>,
) -> Result<(), E> {
    for_each_model_tensor(cfg, None, f)
}

/// Calls `f` for the encoder's normalizers: the low-dim one (if there is low-dim state), then
/// the pixel one (if the image encoder has [`PixelMap::PerChannel`]). They stay f32 in an
/// int8 model, ahead of the int8 image encoder.
pub fn for_each_encoder_normalizer_tensor<E>(
    enc: &EncoderConfig,
    f: &mut impl FnMut(TensorName, Shape) -> Result<(), E>,
) -> Result<(), E> {
    if enc.low_dim > 0 {
        let d = enc.low_dim as usize;
        pair(f, Layer::ObsNormalizer, Shape::of([d]), Shape::of([d]))?;
    }
    if enc
        .image
        .as_ref()
        .is_some_and(|i| i.pixels == PixelMap::PerChannel)
    {
        pair(f, Layer::PixelNormalizer, Shape::of([3]), Shape::of([3]))?;
    }
    Ok(())
}

/// f32 values of [`for_each_encoder_normalizer_tensor`]'s tensors.
pub fn encoder_normalizer_len(enc: &EncoderConfig) -> usize {
    let pixels = enc
        .image
        .as_ref()
        .is_some_and(|i| i.pixels == PixelMap::PerChannel);
    2 * enc.low_dim as usize + if pixels { 6 } else { 0 }
}

/// Calls `f` for every tensor of the observation encoder in forward order: the normalizers
/// ([`for_each_encoder_normalizer_tensor`]), the trunk, the keypoint projection, the linear
/// layer.
pub fn for_each_encoder_tensor<E>(
    enc: &EncoderConfig,
    f: &mut impl FnMut(TensorName, Shape) -> Result<(), E>,
) -> Result<(), E> {
    for_each_encoder_normalizer_tensor(enc, f)?;
    let mut both = |layer, w: Shape, b: Option<Shape>| -> Result<(), E> {
        f(
            TensorName {
                layer,
                param: Param::Weight,
            },
            w,
        )?;
        match b {
            Some(b) => f(
                TensorName {
                    layer,
                    param: Param::Bias,
                },
                b,
            ),
            None => Ok(()),
        }
    };
    let Some(img) = &enc.image else {
        return Ok(());
    };
    let conv_bias = matches!(img.trunk, Trunk::Plain { .. });
    for_each_trunk_conv(img, &mut |conv, g, _| {
        let co = g.c_out;
        both(
            Layer::TrunkConv { conv, norm: false },
            Shape::of([co, g.c_in, g.kernel, g.kernel]),
            conv_bias.then(|| Shape::of([co])),
        )?;
        both(
            Layer::TrunkConv { conv, norm: true },
            Shape::of([co]),
            Some(Shape::of([co])),
        )
    })?;
    let (c, _) = img.trunk_output();
    let k = img.keypoints as usize;
    both(
        Layer::Keypoints,
        Shape::of([k, c, 1, 1]),
        Some(Shape::of([k])),
    )?;
    let fd = img.feature_dim as usize;
    both(
        Layer::ImageFc,
        Shape::of([fd, 2 * k]),
        Some(Shape::of([fd])),
    )
}

/// Calls `f` for every tensor of a model file in order: the action normalizer, the
/// observation encoder (if any), then the U-Net parameters in forward order.
pub fn for_each_model_tensor<E>(
    cfg: &UnetConfig,
    encoder: Option<&EncoderConfig>,
    f: &mut impl FnMut(TensorName, Shape) -> Result<(), E>,
) -> Result<(), E> {
    for_each_policy_tensor(cfg, encoder, f)?;
    for_each_unet_tensor(cfg, f)
}

/// The U-Net's tensors in forward order (weight, then bias, of each layer).
pub fn for_each_unet_tensor<E>(
    cfg: &UnetConfig,
    f: &mut impl FnMut(TensorName, Shape) -> Result<(), E>,
) -> Result<(), E> {
    for_each_unet_layer(cfg, &mut |layer, w, b| pair(f, layer, w, b))
}

fn pair<E>(
    f: &mut dyn FnMut(TensorName, Shape) -> Result<(), E>,
    layer: Layer,
    w: Shape,
    b: Shape,
) -> Result<(), E> {
    f(
        TensorName {
            layer,
            param: Param::Weight,
        },
        w,
    )?;
    f(
        TensorName {
            layer,
            param: Param::Bias,
        },
        b,
    )
}

/// The tensors before the U-Net: the action normalizer, then the encoder's (if any).
pub fn for_each_policy_tensor<E>(
    cfg: &UnetConfig,
    encoder: Option<&EncoderConfig>,
    f: &mut impl FnMut(TensorName, Shape) -> Result<(), E>,
) -> Result<(), E> {
    let a = cfg.action_dim as usize;
    pair(f, Layer::ActionNormalizer, Shape::of([a]), Shape::of([a]))?;
    if let Some(enc) = encoder {
        for_each_encoder_tensor(enc, f)?;
    }
    Ok(())
}

/// Calls `f(layer, weight_shape, bias_shape)` for each parameterised U-Net layer in forward
/// order: the step MLP's two Linear layers, then the layers of each of [`unet_steps`].
pub fn for_each_unet_layer<E>(
    cfg: &UnetConfig,
    f: &mut impl FnMut(Layer, Shape, Shape) -> Result<(), E>,
) -> Result<(), E> {
    let d = cfg.step_embed_dim as usize;
    f(
        Layer::StepLinear { index: 1 },
        Shape::of([4 * d, d]),
        Shape::of([4 * d]),
    )?;
    f(
        Layer::StepLinear { index: 3 },
        Shape::of([d, 4 * d]),
        Shape::of([d]),
    )?;
    for step in unet_steps(cfg) {
        for_each_step_layer(cfg, step, f)?;
    }
    Ok(())
}

/// The parameterised layers of one U-Net step, in the order the graph reads them.
fn for_each_step_layer<E>(
    cfg: &UnetConfig,
    step: UnetStep,
    f: &mut impl FnMut(Layer, Shape, Shape) -> Result<(), E>,
) -> Result<(), E> {
    let k = cfg.kernel_size as usize;
    let film = if cfg.film_scale { 2 } else { 1 };
    match step {
        UnetStep::ResBlock {
            stage,
            block,
            c_in,
            c_out,
            ..
        } => {
            let conv = |conv, norm| Layer::BlockConv {
                stage,
                block,
                conv,
                norm,
            };
            f(
                conv(0, false),
                Shape::of([c_out, c_in, k]),
                Shape::of([c_out]),
            )?;
            f(conv(0, true), Shape::of([c_out]), Shape::of([c_out]))?;
            f(
                Layer::BlockCond { stage, block },
                Shape::of([film * c_out, cfg.cond_dim()]),
                Shape::of([film * c_out]),
            )?;
            f(
                conv(1, false),
                Shape::of([c_out, c_out, k]),
                Shape::of([c_out]),
            )?;
            f(conv(1, true), Shape::of([c_out]), Shape::of([c_out]))?;
            if c_in != c_out {
                f(
                    Layer::BlockResidual { stage, block },
                    Shape::of([c_out, c_in, 1]),
                    Shape::of([c_out]),
                )?;
            }
            Ok(())
        }
        UnetStep::Downsample {
            level, channels, ..
        } => f(
            Layer::Resample {
                stage: Stage::Down(level),
            },
            Shape::of([channels, channels, 3]),
            Shape::of([channels]),
        ),
        // ConvTranspose1d weights are (in, out, k).
        UnetStep::Upsample {
            stage, channels, ..
        } => f(
            Layer::Resample {
                stage: Stage::Up(stage),
            },
            Shape::of([channels, channels, 4]),
            Shape::of([channels]),
        ),
        UnetStep::FinalBlock { channels, .. } => {
            f(
                Layer::FinalBlock { norm: false },
                Shape::of([channels, channels, k]),
                Shape::of([channels]),
            )?;
            f(
                Layer::FinalBlock { norm: true },
                Shape::of([channels]),
                Shape::of([channels]),
            )
        }
        UnetStep::Output {
            channels,
            action_dim,
            ..
        } => f(
            Layer::FinalOut,
            Shape::of([action_dim, channels, 1]),
            Shape::of([action_dim]),
        ),
        UnetStep::PushSkip { .. } | UnetStep::Intersection { .. } | UnetStep::PopSkip { .. } => {
            Ok(())
        }
    }
}

/// Number of tensors in the model file of `cfg`.
pub fn tensor_count(cfg: &UnetConfig) -> u32 {
    let mut n = 0;
    let _ = for_each_tensor(cfg, &mut |_, _| {
        n += 1;
        Ok::<(), ()>(())
    });
    n
}

/// Number of U-Net parameters (the normalizer excluded).
pub fn unet_param_count(cfg: &UnetConfig) -> u64 {
    let mut n = 0;
    let _ = for_each_unet_layer(cfg, &mut |_, w, b| {
        n += w.numel() + b.numel();
        Ok::<(), ()>(())
    });
    n
}

impl UnetConfig {
    /// Multiply-accumulates of one U-Net evaluation (convolutions and linear layers;
    /// ConvTranspose counted at every input position, padding taps included).
    pub fn macs(&self) -> u64 {
        let d = self.step_embed_dim as u64;
        let k = self.kernel_size as u64;
        let film = if self.film_scale { 2 } else { 1 };
        let cond = self.cond_dim() as u64;
        let m = |a: usize, b: usize, c: u64| (a as u64).saturating_mul(b as u64).saturating_mul(c);
        unet_steps(self).fold(8 * d * d, |total, step| {
            total.saturating_add(match step {
                UnetStep::ResBlock {
                    c_in, c_out, len, ..
                } => {
                    let residual = if c_in != c_out { m(c_out, c_in, 1) } else { 0 };
                    (m(c_out, c_in, k) + m(c_out, c_out, k) + residual)
                        .saturating_mul(len as u64)
                        .saturating_add(m(film * c_out, 1, cond))
                }
                UnetStep::Downsample { channels, len, .. } => {
                    m(channels, channels, 3).saturating_mul(len as u64 / 2)
                }
                UnetStep::Upsample { channels, len, .. } => {
                    m(channels, channels, 4).saturating_mul(len as u64)
                }
                UnetStep::FinalBlock { channels, len } => m(channels, channels, k * len as u64),
                UnetStep::Output {
                    channels,
                    action_dim,
                    len,
                } => m(action_dim, channels, len as u64),
                UnetStep::PushSkip { .. }
                | UnetStep::Intersection { .. }
                | UnetStep::PopSkip { .. } => 0,
            })
        })
    }
}
