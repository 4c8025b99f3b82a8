//! The training configuration: a preset (`edge`, `lowdim`, `paper`) overlaid by the TOML
//! file's values, then by command-line `key=value` overrides.

use std::path::Path;

use anyhow::{bail, Context, Result};
use crossway_core::config::{EncoderConfig, ImageEncoderConfig, PixelMap, Trunk, UnetConfig};
use crossway_core::error::ConfigError;
use serde::{Deserialize, Serialize};

use crate::model::decoder::{DecoderConfig, Design};
use crossway_datasets::{DataConfig, LowDimKey};

/// The `[model]` table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    pub horizon: u32,
    pub n_obs_steps: u32,
    pub n_action_steps: u32,
    pub down_dims: Vec<u32>,
    pub kernel_size: u32,
    pub n_groups: u32,
    pub step_embed_dim: u32,
    pub film_scale: bool,
    /// `plain` (conv stages), `resnet18`, or `none` (low-dim observations only).
    pub trunk: String,
    pub trunk_widths: Vec<u32>,
    pub trunk_strides: Vec<u32>,
    pub trunk_kernel_size: u32,
    pub crop_size: u32,
    pub keypoints: u32,
    pub feature_dim: u32,
}

/// The `[train]` table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    pub batch_size: usize,
    pub lr: f64,
    pub betas: [f32; 2],
    pub eps: f32,
    pub weight_decay: f32,
    pub warmup_steps: usize,
    /// Epochs to train (ignored when `steps` is set).
    pub epochs: usize,
    /// Optimizer steps to train; overrides `epochs` when non-zero.
    pub steps: usize,
    pub ema_power: f64,
    pub ema_max: f64,
    /// Global gradient-norm clip (LeRobot: 10); 0 disables.
    pub grad_clip: f32,
    pub seed: u64,
    /// `flex` or `ndarray`.
    pub backend: String,
    pub checkpoint_every: usize,
    /// Validation batches evaluated at the end of each epoch.
    pub val_batches: usize,
}

impl TrainConfig {
    /// The AdamW optimizer these settings describe (the learning rate is given per step).
    pub fn optimizer(&self) -> burn::optim::AdamWConfig {
        burn::optim::AdamWConfig::new()
            .with_beta_1(self.betas[0])
            .with_beta_2(self.betas[1])
            .with_epsilon(self.eps)
            .with_weight_decay(self.weight_decay)
    }
}

/// A whole training configuration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    pub preset: String,
    pub data: DataConfig,
    pub model: ModelConfig,
    pub decoder: DecoderConfig,
    pub train: TrainConfig,
}

/// The limits of a training configuration, in one place. Those of the image encoder are the
/// model file's own (`crossway_core::config`), so that whatever trains also exports and runs;
/// the others are far beyond any Push-T model and small enough that the sizes computed from
/// them cannot overflow.
mod limits {
    pub use crossway_core::config::{MAX_IMAGE_DIM, MAX_TRUNK_KERNEL, MAX_TRUNK_STRIDE};
    /// Largest horizon (and decoder future frames).
    pub const MAX_HORIZON: u32 = 1024;
    /// Largest layer width, group count, step embedding and decoder width.
    pub const MAX_WIDTH: u32 = 4096;
    /// Largest U-Net kernel.
    pub const MAX_KERNEL: u32 = 31;
    /// Most optimizer steps (and epochs) a run may ask for.
    pub const MAX_STEPS: usize = 100_000_000;
    /// Largest batch.
    pub const MAX_BATCH: usize = 65_536;
    /// Most validation batches an epoch evaluates.
    pub const MAX_VAL_BATCHES: usize = 100_000;
    /// Most decoder stages.
    pub const MAX_DECODER_STAGES: usize = 8;
    /// Largest decoder kernel.
    pub const MAX_DECODER_KERNEL: usize = 15;
}
use limits::*;

/// Collects every invalid value of a configuration, each with its key.
#[derive(Default)]
struct Checker {
    problems: Vec<String>,
}

impl Checker {
    fn require(&mut self, key: &str, ok: bool, why: String) {
        if !ok {
            self.problems.push(format!("{key} {why}"));
        }
    }

    fn range<T: PartialOrd + std::fmt::Display + Copy>(&mut self, key: &str, v: T, lo: T, hi: T) {
        self.require(
            key,
            v >= lo && v <= hi,
            format!("= {v} is outside {lo}..={hi}"),
        );
    }

    fn positive(&mut self, key: &str, v: f64) {
        self.require(
            key,
            v.is_finite() && v > 0.0,
            format!("= {v} must be positive and finite"),
        );
    }

    fn non_negative(&mut self, key: &str, v: f64) {
        self.require(
            key,
            v.is_finite() && v >= 0.0,
            format!("= {v} must be zero or positive, and finite"),
        );
    }

    fn unit(&mut self, key: &str, v: f64) {
        self.require(
            key,
            (0.0..1.0).contains(&v),
            format!("= {v} is outside [0, 1)"),
        );
    }

    fn one_of(&mut self, key: &str, v: &str, allowed: &[&str]) {
        self.require(
            key,
            allowed.contains(&v),
            format!("= {v:?}: expected one of {}", allowed.join(", ")),
        );
    }

    fn finish(self) -> Result<()> {
        match self.problems.as_slice() {
            [] => Ok(()),
            [one] => bail!("{one}"),
            many => bail!("{} invalid values:\n  {}", many.len(), many.join("\n  ")),
        }
    }
}

/// The named presets.
pub fn preset(name: &str) -> Result<Config> {
    let train = TrainConfig {
        batch_size: 64,
        lr: 1e-4,
        betas: [0.95, 0.999],
        eps: 1e-8,
        weight_decay: 1e-6,
        warmup_steps: 500,
        epochs: 500,
        steps: 0,
        ema_power: 0.75,
        ema_max: 0.9999,
        grad_clip: 10.0,
        seed: 0,
        backend: "flex".into(),
        checkpoint_every: 500,
        val_batches: 4,
    };
    let edge_model = ModelConfig {
        horizon: 16,
        n_obs_steps: 2,
        n_action_steps: 8,
        down_dims: vec![32, 64, 128],
        kernel_size: 5,
        n_groups: 8,
        step_embed_dim: 64,
        film_scale: true,
        trunk: "plain".into(),
        trunk_widths: vec![16, 32, 32, 64],
        trunk_strides: vec![2, 2, 1, 2],
        trunk_kernel_size: 3,
        crop_size: 84,
        keypoints: 32,
        feature_dim: 64,
    };
    Ok(match name {
        "edge" => Config {
            preset: name.into(),
            data: DataConfig::default(),
            model: edge_model,
            decoder: DecoderConfig::default(),
            train,
        },
        "lowdim" => Config {
            preset: name.into(),
            data: DataConfig {
                low_dim: vec![
                    LowDimKey {
                        key: "keypoint".into(),
                        take: None,
                    },
                    LowDimKey {
                        key: "state".into(),
                        take: Some(2),
                    },
                ],
                image_key: None,
                ..DataConfig::default()
            },
            model: ModelConfig {
                trunk: "none".into(),
                ..edge_model
            },
            decoder: DecoderConfig {
                design: Design::Baseline,
                ..DecoderConfig::default()
            },
            train,
        },
        "paper" => Config {
            preset: name.into(),
            data: DataConfig::default(),
            model: ModelConfig {
                down_dims: vec![512, 1024, 2048],
                step_embed_dim: 128,
                trunk: "resnet18".into(),
                ..edge_model
            },
            // The reference Push-T decoder: one stage from 1/2, widths from the intersection.
            decoder: DecoderConfig {
                stages: 1,
                channels: vec![128],
                image_size: 96,
                pos_emb: 64,
                ..DecoderConfig::default()
            },
            train,
        },
        other => bail!("unknown preset {other:?} (edge, lowdim, paper)"),
    })
}

fn merge(base: &mut toml::Value, over: toml::Value) {
    match (base, over) {
        (toml::Value::Table(b), toml::Value::Table(o)) => {
            for (k, v) in o {
                match b.get_mut(&k) {
                    Some(slot) => merge(slot, v),
                    None => {
                        b.insert(k, v);
                    }
                }
            }
        }
        (slot, v) => *slot = v,
    }
}

/// Parses `a.b=value` (the value as TOML, or a bare string).
fn override_value(s: &str) -> Result<toml::Value> {
    let (path, raw) = s
        .split_once('=')
        .with_context(|| format!("override {s:?} is not key=value"))?;
    let value: toml::Value = match toml::from_str::<toml::Table>(&format!("v = {raw}")) {
        Ok(mut t) => t.remove("v").unwrap_or(toml::Value::String(raw.into())),
        Err(_) => toml::Value::String(raw.into()),
    };
    let mut v = value;
    for part in path.trim().rsplit('.') {
        let mut t = toml::Table::new();
        t.insert(part.to_string(), v);
        v = toml::Value::Table(t);
    }
    Ok(v)
}

impl Config {
    /// Reads `path` (its `preset` key, default `edge`, supplies everything it leaves out),
    /// then applies `overrides`.
    pub fn load(path: Option<&Path>, overrides: &[String]) -> Result<Config> {
        let file: toml::Value = match path {
            Some(p) => {
                let text = std::fs::read_to_string(p)
                    .with_context(|| format!("reading {}", p.display()))?;
                toml::from_str(&text).with_context(|| format!("{}: invalid TOML", p.display()))?
            }
            None => toml::Value::Table(Default::default()),
        };
        let mut layers = vec![file];
        for o in overrides {
            layers.push(override_value(o)?);
        }
        let name = layers
            .iter()
            .rev()
            .find_map(|l| l.get("preset").and_then(|v| v.as_str()).map(String::from))
            .unwrap_or_else(|| "edge".into());
        let mut merged = toml::Value::try_from(preset(&name)?)?;
        for l in layers {
            merge(&mut merged, l);
        }
        let where_ = path.map_or("configuration".to_string(), |p| p.display().to_string());
        let cfg: Config = merged
            .try_into()
            .with_context(|| format!("{where_}: invalid training configuration"))?;
        cfg.validate()
            .with_context(|| format!("{where_}: invalid value"))?;
        Ok(cfg)
    }

    /// Checks every value that the types do not, naming the key: what would panic, train on
    /// nonsense or be silently changed later is refused here, before any work starts. Checks
    /// that need the dataset (channel divisibility, the encoder against the U-Net) follow in
    /// [`Config::core_configs`] and [`DecoderConfig::validate`].
    pub fn validate(&self) -> Result<()> {
        let mut v = Checker::default();
        self.validate_model(&mut v);
        self.validate_train(&mut v);
        self.validate_data(&mut v);
        self.validate_decoder(&mut v);
        v.finish()
    }

    /// `[model]`: the U-Net's and the encoder's shapes.
    fn validate_model(&self, v: &mut Checker) {
        let m = &self.model;
        v.range("model.horizon", m.horizon, 1, MAX_HORIZON);
        v.range("model.n_obs_steps", m.n_obs_steps, 1, m.horizon.max(1));
        v.range(
            "model.n_action_steps",
            m.n_action_steps,
            1,
            m.horizon.max(1),
        );
        if m.n_obs_steps >= 1 && m.n_action_steps >= 1 {
            // The executed actions start at the latest observation's step.
            v.require(
                "model.n_action_steps",
                m.n_obs_steps - 1 + m.n_action_steps <= m.horizon,
                format!(
                    "n_obs_steps - 1 + n_action_steps = {} exceeds horizon {}",
                    m.n_obs_steps - 1 + m.n_action_steps,
                    m.horizon
                ),
            );
        }
        v.require(
            "model.down_dims",
            !m.down_dims.is_empty(),
            "is empty".into(),
        );
        for &c in &m.down_dims {
            v.range("model.down_dims", c, 1, MAX_WIDTH);
        }
        v.range("model.kernel_size", m.kernel_size, 1, MAX_KERNEL);
        // Convolutions pad k / 2 on each side to keep the length, as the reference does.
        v.require(
            "model.kernel_size",
            m.kernel_size % 2 == 1,
            format!("= {} is even; it must be odd", m.kernel_size),
        );
        v.range("model.n_groups", m.n_groups, 1, MAX_WIDTH);
        v.range("model.step_embed_dim", m.step_embed_dim, 4, MAX_WIDTH);
        v.one_of("model.trunk", &m.trunk, &["plain", "resnet18", "none"]);
        if m.trunk != "none" {
            v.range("model.crop_size", m.crop_size, 1, MAX_IMAGE_DIM);
            v.range("model.keypoints", m.keypoints, 1, MAX_IMAGE_DIM);
            v.range("model.feature_dim", m.feature_dim, 1, MAX_IMAGE_DIM);
        }
        if m.trunk == "plain" {
            v.require(
                "model.trunk_widths",
                !m.trunk_widths.is_empty() && m.trunk_widths.len() == m.trunk_strides.len(),
                format!(
                    "{} widths for {} strides (model.trunk_strides); one each per stage",
                    m.trunk_widths.len(),
                    m.trunk_strides.len()
                ),
            );
            for &w in &m.trunk_widths {
                v.range("model.trunk_widths", w, 1, MAX_IMAGE_DIM);
            }
            for &s in &m.trunk_strides {
                v.range("model.trunk_strides", s, 1, MAX_TRUNK_STRIDE);
            }
            v.range(
                "model.trunk_kernel_size",
                m.trunk_kernel_size,
                1,
                MAX_TRUNK_KERNEL,
            );
            v.require(
                "model.trunk_kernel_size",
                m.trunk_kernel_size % 2 == 1,
                format!("= {} is even; it must be odd", m.trunk_kernel_size),
            );
        }
    }

    /// `[train]`: the optimizer, the schedule and the loop.
    fn validate_train(&self, v: &mut Checker) {
        let t = &self.train;
        v.range("train.batch_size", t.batch_size, 1, MAX_BATCH);
        v.positive("train.lr", t.lr);
        v.unit("train.betas", t.betas[0] as f64);
        v.unit("train.betas", t.betas[1] as f64);
        v.positive("train.eps", t.eps as f64);
        v.non_negative("train.weight_decay", t.weight_decay as f64);
        v.range("train.warmup_steps", t.warmup_steps, 0, MAX_STEPS);
        v.range("train.steps", t.steps, 0, MAX_STEPS);
        if t.steps == 0 {
            v.range("train.epochs", t.epochs, 1, MAX_STEPS);
        }
        v.positive("train.ema_power", t.ema_power);
        v.require(
            "train.ema_max",
            (0.0..=1.0).contains(&t.ema_max),
            format!("= {} is outside [0, 1]", t.ema_max),
        );
        v.non_negative("train.grad_clip", t.grad_clip as f64);
        v.one_of(
            "train.backend",
            &t.backend,
            &["flex", "ndarray", "cuda", "wgpu"],
        );
        v.range("train.checkpoint_every", t.checkpoint_every, 1, MAX_STEPS);
        v.range("train.val_batches", t.val_batches, 0, MAX_VAL_BATCHES);
    }

    /// `[data]`: the keys and the split (the dataset itself is checked when it is read).
    fn validate_data(&self, v: &mut Checker) {
        let (m, d) = (&self.model, &self.data);
        v.require(
            "data.val_ratio",
            (0.0..1.0).contains(&d.val_ratio),
            format!(
                "= {} is outside [0, 1) (the fraction of episodes held out)",
                d.val_ratio
            ),
        );
        v.require(
            "data.low_dim",
            !d.low_dim.is_empty(),
            "is empty: the policy needs at least one low-dim key (Push-T: { key = \"state\", take = 2 })"
                .into(),
        );
        for k in &d.low_dim {
            if let Some(take) = k.take {
                v.require(
                    "data.low_dim",
                    take > 0,
                    format!("{:?}: take = 0 keeps no values", k.key),
                );
            }
        }
        v.require(
            "data.image_key",
            d.image_key.is_some() || m.trunk == "none",
            format!("= \"none\" but model.trunk = {:?} needs images", m.trunk),
        );
    }

    /// `[decoder]`: only a Crossway design reads it.
    fn validate_decoder(&self, v: &mut Checker) {
        let dec = &self.decoder;
        if dec.design != Design::Baseline {
            v.non_negative("decoder.alpha", dec.alpha as f64);
            v.range("decoder.stages", dec.stages, 1, MAX_DECODER_STAGES);
            v.range(
                "decoder.image_size",
                dec.image_size,
                1,
                MAX_IMAGE_DIM as usize,
            );
            v.range(
                "decoder.kernel_size",
                dec.kernel_size,
                1,
                MAX_DECODER_KERNEL,
            );
            v.range("decoder.pos_emb", dec.pos_emb, 4, MAX_WIDTH as usize);
            v.range("decoder.groups", dec.groups, 1, MAX_WIDTH as usize);
            for &c in &dec.channels {
                v.range("decoder.channels", c, 1, MAX_WIDTH as usize);
            }
            v.range("decoder.future", dec.future, 0, MAX_HORIZON as usize);
        }
    }

    /// The encoder and U-Net of this config for a dataset's dimensions.
    pub fn core_configs(
        &self,
        action_dim: usize,
        low_dim: usize,
        frame_size: usize,
    ) -> Result<(UnetConfig, EncoderConfig)> {
        let m = &self.model;
        let image = match m.trunk.as_str() {
            "none" => None,
            t => {
                let trunk = match t {
                    "plain" => Trunk::Plain {
                        widths: heapless::Vec::from_slice(&m.trunk_widths)
                            .map_err(|_| anyhow::anyhow!("model.trunk_widths: too many stages"))?,
                        strides: heapless::Vec::from_slice(&m.trunk_strides)
                            .map_err(|_| anyhow::anyhow!("model.trunk_strides: too many stages"))?,
                        kernel_size: m.trunk_kernel_size,
                    },
                    "resnet18" => Trunk::ResNet18,
                    other => bail!("model.trunk = {other:?}: expected plain, resnet18 or none"),
                };
                anyhow::ensure!(
                    frame_size > 0,
                    "model.trunk = {t:?} but the dataset has no image key"
                );
                Some(ImageEncoderConfig {
                    frame_size: frame_size as u32,
                    crop_size: m.crop_size,
                    trunk,
                    keypoints: m.keypoints,
                    feature_dim: m.feature_dim,
                    pixels: PixelMap::Symmetric,
                })
            }
        };
        let encoder = EncoderConfig {
            low_dim: low_dim as u32,
            image,
        };
        let unet = UnetConfig {
            action_dim: action_dim as u32,
            horizon: m.horizon,
            down_dims: heapless::Vec::from_slice(&m.down_dims)
                .map_err(|_| anyhow::anyhow!("model.down_dims: too many levels"))?,
            kernel_size: m.kernel_size,
            n_groups: m.n_groups,
            step_embed_dim: m.step_embed_dim,
            global_cond_dim: (encoder.frame_features() * m.n_obs_steps as usize) as u32,
            film_scale: m.film_scale,
        };
        unet.validate()
            .map_err(|e| anyhow::anyhow!("{}: {e}", keys_of(&e, false)))?;
        encoder
            .validate(m.n_obs_steps, &unet)
            .map_err(|e| anyhow::anyhow!("{}: {e}", keys_of(&e, true)))?;
        Ok((unet, encoder))
    }
}

/// The configuration keys behind the core's verdict on the U-Net (`encoder` false) or the
/// observation encoder (`encoder` true), so that its message names what to change.
fn keys_of(e: &ConfigError, encoder: bool) -> &'static str {
    use ConfigError as E;
    match e {
        E::NoLevels | E::TooManyLevels { .. } => "model.down_dims",
        E::HorizonNotDivisible { .. } => "model.horizon (with the levels of model.down_dims)",
        E::ChannelsNotDivisible { .. } if encoder => "model.trunk_widths",
        E::ChannelsNotDivisible { .. } => "model.down_dims (with model.n_groups)",
        E::EvenKernel { .. } if encoder => "model.trunk_kernel_size",
        E::EvenKernel { .. } => "model.kernel_size",
        E::StepEmbedDim { .. } => "model.step_embed_dim",
        E::StageCount { .. } => "model.trunk_widths (with model.trunk_strides)",
        E::CondMismatch { .. } => "model.feature_dim (with model.n_obs_steps)",
        E::LowDimLayout { .. } => "data.low_dim",
        E::Zero { field } | E::TooLarge { field, .. } => match *field {
            "horizon" => "model.horizon",
            "kernel_size" => "model.kernel_size",
            "n_groups" => "model.n_groups",
            "step_embed_dim" => "model.step_embed_dim",
            "down_dims" => "model.down_dims",
            "scratch" => "model.down_dims (with model.horizon)",
            "global_cond_dim" => "model.feature_dim (with model.n_obs_steps and data.low_dim)",
            "crop_size" => "model.crop_size",
            "keypoints" => "model.keypoints",
            "feature_dim" => "model.feature_dim",
            "frame_size" => "data.image_key (the dataset's frames)",
            "trunk.widths" => "model.trunk_widths",
            "trunk.kernel_size" => "model.trunk_kernel_size",
            "trunk.strides" => "model.trunk_strides",
            "low_dim" => "data.low_dim",
            _ if encoder => "model.crop_size (with model.trunk_widths and model.trunk_strides)",
            _ => "model",
        },
    }
}
