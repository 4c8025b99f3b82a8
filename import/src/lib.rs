//! `crossway-import`: a PyTorch U-Net state dict (safetensors) into a model file, with the
//! configuration read from TOML ([`config_file`]), or a whole LeRobot diffusion policy, its
//! image encoder and normalization included ([`lerobot`]).
//!
//! Both published namings are read (see [`crossway_core::params::Naming`]); the tensors the
//! configuration needs come from [`crossway_core::params::for_each_tensor`], so a missing,
//! extra or mis-shaped tensor is reported by its name in the file.

use std::collections::BTreeSet;
use std::fmt;

use anyhow::{anyhow, bail, Context, Result};
use crossway_core::normalizer::fit_limits;
use crossway_core::params::{for_each_tensor, Layer, Naming};
use safetensors::{Dtype, SafeTensors};

pub mod config_file;
pub mod lerobot;

use crate::config_file::ConfigFile;
use crossway_host_common::model_io::{encode, NamedTensor};

/// Where the action normalizer came from.
#[derive(Debug, Clone, PartialEq)]
pub enum NormalizerSource {
    /// The config's `[normalizer]` table.
    Config,
    /// The state dict (diffusion_policy `normalizer.params_dict.action.*` or LeRobot
    /// `unnormalize_outputs.buffer_action.*`): the key prefix read.
    StateDict(String),
    /// None given: identity (scale 1, offset 0).
    Identity,
}

/// The result of an import.
#[derive(Debug)]
pub struct Imported {
    pub model: Vec<u8>,
    pub naming: Naming,
    pub prefix: String,
    pub normalizer: NormalizerSource,
    /// Tensors outside the U-Net prefix (encoder, normalizer, ...) that were not needed.
    pub ignored: usize,
}

/// Everything wrong with the tensors, by name.
#[derive(Debug, Default, PartialEq)]
pub struct TensorMismatch {
    pub missing: Vec<String>,
    pub extra: Vec<String>,
    /// (name, expected shape, found shape)
    pub misshaped: Vec<(String, Vec<u32>, Vec<usize>)>,
    /// (name, dtype)
    pub unsupported_dtype: Vec<(String, String)>,
}

impl TensorMismatch {
    fn is_empty(&self) -> bool {
        self.missing.is_empty()
            && self.extra.is_empty()
            && self.misshaped.is_empty()
            && self.unsupported_dtype.is_empty()
    }
}

impl fmt::Display for TensorMismatch {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "the state dict does not match the [unet] configuration:")?;
        for n in &self.missing {
            writeln!(f, "  missing tensor {n}")?;
        }
        for n in &self.extra {
            writeln!(f, "  unexpected tensor {n}")?;
        }
        for (n, want, got) in &self.misshaped {
            writeln!(
                f,
                "  tensor {n} has shape {got:?}, the configuration needs {want:?}"
            )?;
        }
        for (n, d) in &self.unsupported_dtype {
            writeln!(f, "  tensor {n} has dtype {d}; F32, F64 and BF16 are read")?;
        }
        Ok(())
    }
}

impl std::error::Error for TensorMismatch {}

/// Parses a naming from the config or command line.
pub fn parse_naming(s: &str) -> Result<Naming> {
    match s {
        "diffusion_policy" | "dp" => Ok(Naming::DiffusionPolicy),
        "lerobot" => Ok(Naming::LeRobot),
        other => bail!("unknown naming {other:?}: use \"diffusion_policy\" or \"lerobot\""),
    }
}

fn default_prefix(n: Naming) -> &'static str {
    match n {
        Naming::DiffusionPolicy => "model.",
        Naming::LeRobot => "diffusion.unet.",
    }
}

fn detect_naming(names: &[&str]) -> Result<Naming> {
    let dp = names.iter().any(|n| n.contains(".blocks.0.block.0."));
    let lr = names.iter().any(|n| n.contains(".conv1.block.0."));
    match (dp, lr) {
        (true, false) => Ok(Naming::DiffusionPolicy),
        (false, true) => Ok(Naming::LeRobot),
        (true, true) => bail!("the state dict mixes both namings; set `naming` in the config"),
        (false, false) => bail!(
            "no U-Net residual block found (no key containing `.blocks.0.block.0.` or \
             `.conv1.block.0.`); is this a Diffusion Policy U-Net?"
        ),
    }
}

fn to_f32(view: &safetensors::tensor::TensorView<'_>) -> Option<Vec<f32>> {
    let d = view.data();
    match view.dtype() {
        Dtype::F32 => Some(
            d.chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect(),
        ),
        Dtype::F64 => Some(
            d.chunks_exact(8)
                .map(|b| f64::from_le_bytes(b.try_into().unwrap()) as f32)
                .collect(),
        ),
        Dtype::BF16 => Some(
            d.chunks_exact(2)
                .map(|b| f32::from_bits((u16::from_le_bytes([b[0], b[1]]) as u32) << 16))
                .collect(),
        ),
        _ => None,
    }
}

fn read_vec(st: &SafeTensors<'_>, key: &str) -> Option<Vec<f32>> {
    st.tensor(key).ok().and_then(|v| to_f32(&v))
}

/// Imports `bytes` (a safetensors file) with the configuration `cfg`. `naming` and `prefix`
/// override the config's.
pub fn import(
    bytes: &[u8],
    cfg: &ConfigFile,
    naming: Option<Naming>,
    prefix: Option<&str>,
) -> Result<Imported> {
    let st = SafeTensors::deserialize(bytes).map_err(|e| anyhow!("not a safetensors file: {e}"))?;
    let names = st.names();
    let unet = cfg.unet_config()?;
    let naming = match (naming, cfg.naming.as_deref()) {
        (Some(n), _) => n,
        (None, Some(s)) => parse_naming(s)?,
        (None, None) => detect_naming(&names)?,
    };
    let probe = format!(
        "{}",
        crossway_core::params::TensorName {
            layer: Layer::StepLinear { index: 1 },
            param: crossway_core::params::Param::Weight,
        }
    );
    let prefix = match prefix.map(str::to_owned).or_else(|| cfg.prefix.clone()) {
        Some(p) => p,
        None => {
            let p = default_prefix(naming);
            if names.contains(&format!("{p}{probe}").as_str()) {
                p.to_owned()
            } else {
                String::new()
            }
        }
    };

    let mut problems = TensorMismatch::default();
    let mut used = BTreeSet::new();
    let mut tensors = Vec::new();
    let _ = for_each_tensor(&unet, &mut |name, shape| {
        if name.layer == Layer::ActionNormalizer {
            // Filled below, from the config or the state dict.
            tensors.push(NamedTensor {
                name: name.to_string(),
                shape: shape.dims().to_vec(),
                data: Vec::new(),
            });
            return Ok::<(), ()>(());
        }
        let key = format!("{prefix}{}", name.display(naming));
        let want = shape.dims().to_vec();
        match st.tensor(&key) {
            Err(_) => problems.missing.push(key),
            Ok(view) => {
                used.insert(key.clone());
                let got = view.shape().to_vec();
                let same = got.len() == want.len()
                    && got.iter().zip(&want).all(|(&g, &w)| g == w as usize);
                if !same {
                    problems.misshaped.push((key, want.clone(), got));
                } else if let Some(data) = to_f32(&view) {
                    tensors.push(NamedTensor {
                        name: name.to_string(),
                        shape: want,
                        data,
                    });
                } else {
                    problems
                        .unsupported_dtype
                        .push((key, format!("{:?}", view.dtype())));
                }
            }
        }
        Ok(())
    });
    let mut ignored = 0;
    for n in &names {
        if n.starts_with(&prefix) && !used.contains(*n) {
            if prefix.is_empty() && !looks_like_unet(n) {
                ignored += 1;
            } else {
                problems.extra.push(n.to_string());
            }
        } else if !used.contains(*n) {
            ignored += 1;
        }
    }
    problems.extra.sort();
    if !problems.is_empty() {
        return Err(problems.into());
    }

    let a = unet.action_dim as usize;
    let (scale, offset, source) = normalizer(cfg, &st, a)?;
    tensors[0].data = scale;
    tensors[1].data = offset;
    let model = encode(
        &unet,
        &cfg.schedule_config()?,
        &cfg.policy_config(),
        &tensors,
    )?;
    Ok(Imported {
        model,
        naming,
        prefix,
        normalizer: source,
        ignored,
    })
}

/// Top-level module names of the U-Net, for telling its keys from others in a bare state dict.
fn looks_like_unet(name: &str) -> bool {
    [
        "diffusion_step_encoder.",
        "down_modules.",
        "mid_modules.",
        "up_modules.",
        "final_conv.",
    ]
    .iter()
    .any(|p| name.starts_with(p))
}

fn normalizer(
    cfg: &ConfigFile,
    st: &SafeTensors<'_>,
    a: usize,
) -> Result<(Vec<f32>, Vec<f32>, NormalizerSource)> {
    let check = |what: &str, v: &Vec<f32>| -> Result<()> {
        if v.len() != a {
            bail!("{what} has {} values, action_dim is {a}", v.len());
        }
        if let Some(x) = v.iter().find(|x| !x.is_finite()) {
            bail!("{what} contains {x}");
        }
        Ok(())
    };
    // An inverted range would import silently as a wrong normalizer (scale 1, offset -min)
    // and every sampled action would be off. An empty one (min == max, a constant
    // dimension) is kept as diffusion_policy's range_eps rule keeps it (docs/import.md).
    let check_range = |lo_key: &str, lo: &[f32], hi_key: &str, hi: &[f32]| -> Result<()> {
        for (i, (l, h)) in lo.iter().zip(hi).enumerate() {
            if l > h {
                bail!(
                    "{lo_key}[{i}] = {l} is above {hi_key}[{i}] = {h}: an inverted range \
                     (is the minimum swapped with the maximum?)"
                );
            }
        }
        Ok(())
    };
    let from_limits = |min: Vec<f32>, max: Vec<f32>| {
        let (mut s, mut o) = (vec![0.0; a], vec![0.0; a]);
        fit_limits(&min, &max, &mut s, &mut o);
        (s, o)
    };
    if let Some(n) = &cfg.normalizer {
        let (s, o) = match (&n.action_min, &n.action_max, &n.action_scale, &n.action_offset) {
            (Some(lo), Some(hi), None, None) => {
                check("[normalizer] action_min", lo)?;
                check("[normalizer] action_max", hi)?;
                check_range("[normalizer] action_min", lo, "[normalizer] action_max", hi)?;
                from_limits(lo.clone(), hi.clone())
            }
            (None, None, Some(s), Some(o)) => {
                check("[normalizer] action_scale", s)?;
                check("[normalizer] action_offset", o)?;
                if s.contains(&0.0) {
                    bail!("[normalizer] action_scale contains 0: actions could not be unnormalized");
                }
                (s.clone(), o.clone())
            }
            _ => bail!(
                "[normalizer] needs either action_min and action_max, or action_scale and action_offset"
            ),
        };
        return Ok((s, o, NormalizerSource::Config));
    }
    let dp = "normalizer.params_dict.action";
    if let (Some(s), Some(o)) = (
        read_vec(st, &format!("{dp}.scale")),
        read_vec(st, &format!("{dp}.offset")),
    ) {
        check(&format!("{dp}.scale"), &s)?;
        check(&format!("{dp}.offset"), &o)?;
        return Ok((s, o, NormalizerSource::StateDict(dp.into())));
    }
    let lr = "unnormalize_outputs.buffer_action";
    if let (Some(lo), Some(hi)) = (
        read_vec(st, &format!("{lr}.min")),
        read_vec(st, &format!("{lr}.max")),
    ) {
        check(&format!("{lr}.min"), &lo)?;
        check(&format!("{lr}.max"), &hi)?;
        check_range(&format!("{lr}.min"), &lo, &format!("{lr}.max"), &hi)?;
        let (s, o) = from_limits(lo, hi);
        return Ok((s, o, NormalizerSource::StateDict(lr.into())));
    }
    Ok((vec![1.0; a], vec![0.0; a], NormalizerSource::Identity))
}

/// Reads the files and imports; errors name the files.
pub fn import_files(
    safetensors: &std::path::Path,
    config: &std::path::Path,
    naming: Option<Naming>,
    prefix: Option<&str>,
) -> Result<Imported> {
    let cfg = ConfigFile::load(config)?;
    let bytes =
        std::fs::read(safetensors).with_context(|| format!("reading {}", safetensors.display()))?;
    import(&bytes, &cfg, naming, prefix).with_context(|| {
        format!(
            "importing {} with {}",
            safetensors.display(),
            config.display()
        )
    })
}
