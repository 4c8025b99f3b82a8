//! The one definition of the U-Net's parameter tensors: their names, shapes and order.
//!
//! The model file lists tensors in this order, the forward pass consumes them in this order,
//! and the importer and trainer name them from here. The canonical names are diffusion_policy's
//! state-dict keys without the `model.` prefix; [`Naming::LeRobot`] gives LeRobot's keys.

use core::fmt;

use crate::config::UnetConfig;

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
    fn of<const N: usize>(dims: [usize; N]) -> Shape {
        let mut d = [0u32; 4];
        for (o, v) in d.iter_mut().zip(dims) {
            *o = v as u32;
        }
        Shape {
            dims: d,
            rank: N as u8,
        }
    }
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
    /// `real-stanford/diffusion_policy` (and the Crossway fork): `down_modules.0.0.blocks.0.block.0.weight`.
    DiffusionPolicy,
    /// `huggingface/lerobot`: `down_modules.0.0.conv1.block.0.weight`.
    LeRobot,
}

/// Where a residual block sits.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stage {
    Down(u8),
    Mid,
    Up(u8),
}

/// Weight or bias (for GroupNorm: gamma or beta; for a normalizer: scale or offset).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Param {
    Weight,
    Bias,
}

/// One layer that owns parameters.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Layer {
    /// The action normalizer (`scale`, `offset`): stored first in the model file.
    ActionNormalizer,
    /// `diffusion_step_encoder.{1,3}`: the Linear layers of the step MLP.
    StepLinear { index: u8 },
    /// Conv (`norm = false`) or GroupNorm (`norm = true`) of `Conv1dBlock` `conv` (0 or 1).
    BlockConv {
        stage: Stage,
        block: u8,
        conv: u8,
        norm: bool,
    },
    /// The FiLM Linear of a residual block.
    BlockCond { stage: Stage, block: u8 },
    /// The 1x1 residual Conv1d (only where in != out channels).
    BlockResidual { stage: Stage, block: u8 },
    /// The Downsample1d / Upsample1d conv after the two blocks of a level.
    Resample { stage: Stage },
    /// The final `Conv1dBlock` (conv or GroupNorm).
    FinalBlock { norm: bool },
    /// The final 1x1 Conv1d to `action_dim` channels.
    FinalOut,
}

/// The name of one parameter tensor.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TensorName {
    pub layer: Layer,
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

/// Calls `f` for every tensor of the model file in order: the action normalizer, then the
/// U-Net parameters in the order the forward pass uses them. Stops at the first error of `f`.
pub fn for_each_tensor<E>(
    cfg: &UnetConfig,
    f: &mut impl FnMut(TensorName, Shape) -> Result<(), E>,
) -> Result<(), E> {
    let a = cfg.action_dim as usize;
    let mut emit = |layer: Layer, w: Shape, b: Shape| -> Result<(), E> {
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
    };
    emit(Layer::ActionNormalizer, Shape::of([a]), Shape::of([a]))?;
    for_each_unet_layer(cfg, &mut emit)
}

/// Calls `f(layer, weight_shape, bias_shape)` for each parameterised U-Net layer in forward order.
pub fn for_each_unet_layer<E>(
    cfg: &UnetConfig,
    f: &mut impl FnMut(Layer, Shape, Shape) -> Result<(), E>,
) -> Result<(), E> {
    let d = cfg.step_embed_dim as usize;
    let k = cfg.kernel_size as usize;
    let cond = cfg.cond_dim();
    let film = if cfg.film_scale { 2 } else { 1 };
    let levels = cfg.levels();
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
    let block = |f: &mut dyn FnMut(Layer, Shape, Shape) -> Result<(), E>,
                 stage: Stage,
                 block: u8,
                 cin: usize,
                 cout: usize|
     -> Result<(), E> {
        let conv = |conv, norm| Layer::BlockConv {
            stage,
            block,
            conv,
            norm,
        };
        f(conv(0, false), Shape::of([cout, cin, k]), Shape::of([cout]))?;
        f(conv(0, true), Shape::of([cout]), Shape::of([cout]))?;
        f(
            Layer::BlockCond { stage, block },
            Shape::of([film * cout, cond]),
            Shape::of([film * cout]),
        )?;
        f(
            conv(1, false),
            Shape::of([cout, cout, k]),
            Shape::of([cout]),
        )?;
        f(conv(1, true), Shape::of([cout]), Shape::of([cout]))?;
        if cin != cout {
            f(
                Layer::BlockResidual { stage, block },
                Shape::of([cout, cin, 1]),
                Shape::of([cout]),
            )?;
        }
        Ok(())
    };
    let mut cin = cfg.action_dim as usize;
    for i in 0..levels {
        let di = cfg.dim(i);
        let s = Stage::Down(i as u8);
        block(f, s, 0, cin, di)?;
        block(f, s, 1, di, di)?;
        if i + 1 < levels {
            f(
                Layer::Resample { stage: s },
                Shape::of([di, di, 3]),
                Shape::of([di]),
            )?;
        }
        cin = di;
    }
    block(f, Stage::Mid, 0, cin, cin)?;
    block(f, Stage::Mid, 1, cin, cin)?;
    for (j, i) in (0..levels - 1).rev().enumerate() {
        let s = Stage::Up(j as u8);
        let di = cfg.dim(i);
        block(f, s, 0, 2 * cfg.dim(i + 1), di)?;
        block(f, s, 1, di, di)?;
        // ConvTranspose1d weights are (in, out, k).
        f(
            Layer::Resample { stage: s },
            Shape::of([di, di, 4]),
            Shape::of([di]),
        )?;
    }
    let d0 = cfg.dim(0);
    f(
        Layer::FinalBlock { norm: false },
        Shape::of([d0, d0, k]),
        Shape::of([d0]),
    )?;
    f(
        Layer::FinalBlock { norm: true },
        Shape::of([d0]),
        Shape::of([d0]),
    )?;
    f(
        Layer::FinalOut,
        Shape::of([cfg.action_dim as usize, d0, 1]),
        Shape::of([cfg.action_dim as usize]),
    )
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
