//! LeRobot `DiffusionPolicy` checkpoints, as lerobot 0.4's `save_pretrained` writes them
//! (`config.json`, `model.safetensors`, and the pre/post-processor files holding the
//! normalization statistics), into model files with their image encoder (docs/lerobot.md).
//!
//! Every setting the core cannot run is refused by its key before any tensor is read: another
//! policy type, a backbone other than an untrained-layout ResNet-18 with GroupNorm, several
//! cameras, an environment-state input, a resize, a non-square frame or crop, a schedule the
//! core does not compute. Every tensor is then checked by name and shape, and every statistic
//! (finite, `min <= max`, `std > 0`) by file, key and dimension.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use anyhow::{anyhow, bail, ensure, Context, Result};
use crossway_core::config::{
    BetaSchedule, EncoderConfig, ImageEncoderConfig, PixelMap, PolicyConfig, Prediction,
    ScheduleConfig, Trunk, TrunkConv, UnetConfig,
};
use crossway_core::model_file::Configs;
use crossway_core::observation::LowDimLayout;
use crossway_core::params::{for_each_model_tensor, Layer, Naming, Param, TensorName};
use crossway_host_common::model_io::{encode_configs, NamedTensor};
use safetensors::SafeTensors;
use serde_json::Value;

use crate::{to_f32, TensorMismatch};

/// Prefix of the policy's tensors in `model.safetensors`.
const ENCODER_PREFIX: &str = "diffusion.rgb_encoder.";
const UNET_PREFIX: &str = "diffusion.unet.";
const POS_GRID: &str = "diffusion.rgb_encoder.pool.pos_grid";
/// The state feature's name, which LeRobot's diffusion policy requires.
const STATE: &str = "observation.state";
const ACTION: &str = "action";

/// An imported LeRobot policy and what the import found.
#[derive(Debug)]
pub struct LeRobotImport {
    pub model: Vec<u8>,
    /// The camera feature the image encoder reads (`observation.image`, ...).
    pub camera: String,
    /// The sampler LeRobot's own inference uses: `noise_scheduler_type` with
    /// `num_inference_steps` (the training timesteps when unset).
    pub scheduler: String,
    pub inference_steps: u32,
    /// The normalization of each input and the action: (feature, mode).
    pub normalization: Vec<(String, String)>,
    pub low_dim_layout: LowDimLayout,
}

/// A JSON object read by key, errors naming the file and the key.
struct Json<'a> {
    file: &'a Path,
    at: String,
    v: &'a Value,
}

impl<'a> Json<'a> {
    fn root(file: &'a Path, v: &'a Value) -> Result<Self> {
        ensure!(v.is_object(), "{}: not a JSON object", file.display());
        Ok(Json {
            file,
            at: String::new(),
            v,
        })
    }
    fn key(&self, k: &str) -> String {
        if self.at.is_empty() {
            k.to_string()
        } else {
            format!("{}.{k}", self.at)
        }
    }
    fn get(&self, k: &str) -> Result<&'a Value> {
        self.v
            .get(k)
            .ok_or_else(|| anyhow!("{}: no key `{}`", self.file.display(), self.key(k)))
    }
    fn obj(&self, k: &str) -> Result<Json<'a>> {
        let v = self.get(k)?;
        ensure!(
            v.is_object(),
            "{}: `{}` is not an object",
            self.file.display(),
            self.key(k)
        );
        Ok(Json {
            file: self.file,
            at: self.key(k),
            v,
        })
    }
    fn bad(&self, k: &str, what: &str) -> anyhow::Error {
        anyhow!(
            "{}: `{}` = {} is not {what}",
            self.file.display(),
            self.key(k),
            self.v.get(k).map_or("null".into(), |v| v.to_string())
        )
    }
    fn u32(&self, k: &str) -> Result<u32> {
        self.get(k)?
            .as_u64()
            .and_then(|n| u32::try_from(n).ok())
            .ok_or_else(|| self.bad(k, "a non-negative integer"))
    }
    fn f64(&self, k: &str) -> Result<f64> {
        self.get(k)?.as_f64().ok_or_else(|| self.bad(k, "a number"))
    }
    fn bool(&self, k: &str) -> Result<bool> {
        self.get(k)?
            .as_bool()
            .ok_or_else(|| self.bad(k, "true or false"))
    }
    fn str(&self, k: &str) -> Result<&'a str> {
        self.get(k)?.as_str().ok_or_else(|| self.bad(k, "a string"))
    }
    fn is_null(&self, k: &str) -> bool {
        self.v.get(k).is_none_or(Value::is_null)
    }
    fn u32s(&self, k: &str) -> Result<Vec<u32>> {
        let v = self.get(k)?;
        v.as_array()
            .and_then(|a| {
                a.iter()
                    .map(|x| x.as_u64().and_then(|n| u32::try_from(n).ok()))
                    .collect::<Option<Vec<u32>>>()
            })
            .ok_or_else(|| self.bad(k, "a list of non-negative integers"))
    }
    /// Refuses `k` unless it has the value `want` (the only one the core runs).
    fn require(&self, k: &str, want: &Value, why: &str) -> Result<()> {
        let got = self.get(k)?;
        ensure!(
            got == want,
            "{}: `{}` = {got}: {why} (the core runs {want})",
            self.file.display(),
            self.key(k)
        );
        Ok(())
    }
}

fn read_json(path: &Path) -> Result<Value> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{}: not valid JSON", path.display()))
}

/// One input or output feature of `config.json`: its type and shape.
struct Feature {
    kind: String,
    shape: Vec<u32>,
}

fn features(cfg: &Json<'_>, key: &str) -> Result<BTreeMap<String, Feature>> {
    let fs = cfg.obj(key)?;
    let mut out = BTreeMap::new();
    for name in fs.v.as_object().into_iter().flat_map(|o| o.keys()) {
        let f = fs.obj(name)?;
        out.insert(
            name.clone(),
            Feature {
                kind: f.str("type")?.to_string(),
                shape: f.u32s("shape")?,
            },
        );
    }
    Ok(out)
}

/// The settings of `config.json` the model file holds, every unsupported one refused.
struct Settings {
    camera: String,
    state_dim: u32,
    unet: UnetConfig,
    encoder: EncoderConfig,
    schedule: ScheduleConfig,
    policy: PolicyConfig,
    scheduler: String,
    inference_steps: u32,
}

fn settings(path: &Path, v: &Value) -> Result<Settings> {
    let c = Json::root(path, v)?;
    let kind = c.str("type")?;
    ensure!(
        kind == "diffusion",
        "{}: `type` = {kind:?}: only LeRobot's diffusion policy runs on the core (a transformer \
         policy such as ACT or a VLA does not)",
        path.display()
    );
    c.require("vision_backbone", &"resnet18".into(), "another backbone")?;
    c.require(
        "use_group_norm",
        &true.into(),
        "a BatchNorm backbone (pretrained weights keep BatchNorm; the core's ResNet-18 has \
         GroupNorm(C/16) in its place)",
    )?;
    ensure!(
        c.is_null("resize_shape"),
        "{}: `resize_shape` = {}: a resize before the crop is not supported",
        path.display(),
        c.get("resize_shape")?
    );
    let inputs = features(&c, "input_features")?;
    let cams: Vec<&String> = inputs
        .iter()
        .filter(|(_, f)| f.kind == "VISUAL")
        .map(|(n, _)| n)
        .collect();
    ensure!(
        cams.len() == 1,
        "{}: `input_features` has {} cameras ({}): the core's encoder reads one",
        path.display(),
        cams.len(),
        cams.iter()
            .map(|s| s.as_str())
            .collect::<Vec<_>>()
            .join(", ")
    );
    let camera = cams[0].clone();
    for (name, f) in &inputs {
        match (f.kind.as_str(), name.as_str()) {
            ("VISUAL", _) => {}
            ("STATE", STATE) => {}
            (kind, _) => bail!(
                "{}: `input_features.{name}` of type {kind}: the core takes one camera and \
                 `{STATE}` only",
                path.display()
            ),
        }
    }
    let img = &inputs[&camera].shape;
    ensure!(
        img.len() == 3 && img[0] == 3 && img[1] == img[2],
        "{}: `input_features.{camera}.shape` = {img:?}: the core takes square RGB frames \
         [3, H, H]",
        path.display()
    );
    let frame = img[1];
    let state_dim = match inputs.get(STATE) {
        Some(f) if f.shape.len() == 1 => f.shape[0],
        Some(f) => bail!(
            "{}: `input_features.{STATE}.shape` = {:?}: not a vector",
            path.display(),
            f.shape
        ),
        None => bail!(
            "{}: `input_features` has no `{STATE}`, which LeRobot's diffusion policy needs",
            path.display()
        ),
    };
    let outputs = features(&c, "output_features")?;
    let action_dim = match outputs.get(ACTION) {
        Some(f) if f.shape.len() == 1 && outputs.len() == 1 => f.shape[0],
        _ => bail!(
            "{}: `output_features` must be one vector `{ACTION}`",
            path.display()
        ),
    };
    let crop = if c.is_null("crop_shape") {
        frame
    } else {
        let s = c.u32s("crop_shape")?;
        ensure!(
            s.len() == 2 && s[0] == s[1] && s[0] <= frame,
            "{}: `crop_shape` = {s:?}: the core takes a square crop inside the {frame}-pixel frame",
            path.display()
        );
        s[0]
    };
    let k = c.u32("spatial_softmax_num_keypoints")?;
    let n_obs = c.u32("n_obs_steps")?;
    let down_dims = c.u32s("down_dims")?;
    let unet = UnetConfig {
        action_dim,
        horizon: c.u32("horizon")?,
        down_dims: heapless::Vec::from_slice(&down_dims).map_err(|_| {
            anyhow!(
                "{}: `down_dims` = {down_dims:?}: more levels than the core's U-Net has",
                path.display()
            )
        })?,
        kernel_size: c.u32("kernel_size")?,
        n_groups: c.u32("n_groups")?,
        step_embed_dim: c.u32("diffusion_step_embed_dim")?,
        global_cond_dim: n_obs * (state_dim + 2 * k),
        film_scale: c.bool("use_film_scale_modulation")?,
    };
    let encoder = EncoderConfig {
        low_dim: state_dim,
        image: Some(ImageEncoderConfig {
            frame_size: frame,
            crop_size: crop,
            trunk: Trunk::ResNet18,
            keypoints: k,
            // LeRobot's `out` layer is Linear(2 K, 2 K).
            feature_dim: 2 * k,
            pixels: PixelMap::PerChannel,
        }),
    };
    c.require(
        "beta_schedule",
        &"squaredcos_cap_v2".into(),
        "another noise schedule",
    )?;
    c.require("prediction_type", &"epsilon".into(), "another prediction")?;
    let clip = c.bool("clip_sample")?;
    if clip {
        let r = c.f64("clip_sample_range")?;
        ensure!(
            r == 1.0,
            "{}: `clip_sample_range` = {r}: the core clips x0 to [-1, 1]",
            path.display()
        );
    }
    let schedule = ScheduleConfig {
        num_train_timesteps: c.u32("num_train_timesteps")?,
        beta_schedule: BetaSchedule::SquaredCosCapV2,
        prediction: Prediction::Epsilon,
        clip_sample: clip,
    };
    let policy = PolicyConfig {
        n_obs_steps: n_obs,
        n_action_steps: c.u32("n_action_steps")?,
    };
    let scheduler = c.str("noise_scheduler_type")?;
    ensure!(
        matches!(scheduler, "DDPM" | "DDIM"),
        "{}: `noise_scheduler_type` = {scheduler:?}: the core samples with DDPM or DDIM",
        path.display()
    );
    let inference_steps = if c.is_null("num_inference_steps") {
        schedule.num_train_timesteps
    } else {
        c.u32("num_inference_steps")?
    };
    unet.validate()
        .map_err(|e| anyhow!("{}: the U-Net settings: {e}", path.display()))?;
    encoder
        .validate(n_obs, &unet)
        .map_err(|e| anyhow!("{}: the encoder settings: {e}", path.display()))?;
    policy
        .validate(&unet)
        .map_err(|e| anyhow!("{}: the policy settings: {e}", path.display()))?;
    Ok(Settings {
        camera,
        state_dim,
        unet,
        encoder,
        schedule,
        policy,
        scheduler: scheduler.to_string(),
        inference_steps,
    })
}

/// A normalization's affine form `y = x scale + offset`, per dimension.
struct Affine {
    scale: Vec<f32>,
    offset: Vec<f32>,
}

/// The statistics file of a processor pipeline (`policy_preprocessor.json` or
/// `policy_postprocessor.json`): the step `registry` (`normalizer_processor`,
/// `unnormalizer_processor`), its `norm_map` and `eps`, and its tensors.
struct Stats {
    file: PathBuf,
    norm_map: BTreeMap<String, String>,
    eps: f64,
    bytes: Vec<u8>,
}

fn stats(dir: &Path, pipeline: &str, registry: &str) -> Result<Stats> {
    let path = dir.join(format!("{pipeline}.json"));
    if !path.is_file() {
        bail!(
            "{}: missing; lerobot 0.4 saves the normalization statistics with the processors \
             (checkpoints of earlier versions: convert them with lerobot's \
             migrate_policy_normalization)",
            path.display()
        );
    }
    let v = read_json(&path)?;
    let steps = v
        .get("steps")
        .and_then(Value::as_array)
        .ok_or_else(|| anyhow!("{}: no `steps` list", path.display()))?;
    let step = steps
        .iter()
        .find(|s| s.get("registry_name").and_then(Value::as_str) == Some(registry))
        .ok_or_else(|| anyhow!("{}: no `{registry}` step", path.display()))?;
    let s = Json::root(&path, step)?;
    let config = s.obj("config")?;
    let map = config.obj("norm_map")?;
    let mut norm_map = BTreeMap::new();
    for k in map.v.as_object().into_iter().flat_map(|o| o.keys()) {
        norm_map.insert(k.clone(), map.str(k)?.to_string());
    }
    let eps = if config.is_null("eps") {
        1e-8
    } else {
        config.f64("eps")?
    };
    let file = dir.join(s.str("state_file")?);
    let bytes = std::fs::read(&file).with_context(|| format!("reading {}", file.display()))?;
    SafeTensors::deserialize(&bytes)
        .map_err(|e| anyhow!("{}: not a safetensors file: {e}", file.display()))?;
    Ok(Stats {
        file,
        norm_map,
        eps,
        bytes,
    })
}

impl Stats {
    /// Statistic `stat` of `feature` (`<feature>.<stat>` in the file), `n` finite values.
    fn get(&self, feature: &str, stat: &str, n: usize) -> Result<Vec<f32>> {
        let st = SafeTensors::deserialize(&self.bytes).expect("checked when read");
        let key = format!("{feature}.{stat}");
        let v = st
            .tensor(&key)
            .map_err(|_| anyhow!("{}: no tensor `{key}`", self.file.display()))?;
        let x = to_f32(&v).ok_or_else(|| {
            anyhow!(
                "{}: tensor `{key}` has dtype {:?}",
                self.file.display(),
                v.dtype()
            )
        })?;
        ensure!(
            x.len() == n,
            "{}: tensor `{key}` has {} values, the feature has {n}",
            self.file.display(),
            x.len()
        );
        if let Some((i, bad)) = x.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            bail!("{}: `{key}`[{i}] = {bad}", self.file.display());
        }
        Ok(x)
    }

    /// The mode the pipeline applies to a feature of type `kind` (IDENTITY when unmapped).
    fn mode(&self, kind: &str) -> &str {
        self.norm_map.get(kind).map_or("IDENTITY", String::as_str)
    }

    /// `feature`'s normalization (of `kind`, `n` values) as an affine map, checked. LeRobot
    /// divides by `std + eps` and by `max - min` (`eps` where they are equal).
    fn affine(&self, feature: &str, kind: &str, n: usize) -> Result<(Affine, String)> {
        let mode = self.mode(kind).to_string();
        let eps = self.eps as f32;
        let a = match mode.as_str() {
            "IDENTITY" => Affine {
                scale: vec![1.0; n],
                offset: vec![0.0; n],
            },
            "MEAN_STD" => {
                let (mean, std) = (self.get(feature, "mean", n)?, self.get(feature, "std", n)?);
                if let Some((i, s)) = std.iter().enumerate().find(|(_, s)| **s <= 0.0) {
                    bail!(
                        "{}: `{feature}.std`[{i}] = {s}: a standard deviation must be above 0",
                        self.file.display()
                    );
                }
                Affine {
                    scale: std.iter().map(|s| 1.0 / (s + eps)).collect(),
                    offset: mean.iter().zip(&std).map(|(m, s)| -m / (s + eps)).collect(),
                }
            }
            "MIN_MAX" | "QUANTILES" | "QUANTILE10" => {
                let (lo_stat, hi_stat) = match mode.as_str() {
                    "MIN_MAX" => ("min", "max"),
                    "QUANTILES" => ("q01", "q99"),
                    _ => ("q10", "q90"),
                };
                let lo = self.get(feature, lo_stat, n)?;
                let hi = self.get(feature, hi_stat, n)?;
                if let Some(i) = (0..n).find(|&i| lo[i] > hi[i]) {
                    bail!(
                        "{}: `{feature}.{lo_stat}`[{i}] = {} is above `{feature}.{hi_stat}`[{i}] \
                         = {}: an inverted range",
                        self.file.display(),
                        lo[i],
                        hi[i]
                    );
                }
                let range: Vec<f32> = (0..n)
                    .map(|i| if hi[i] == lo[i] { eps } else { hi[i] - lo[i] })
                    .collect();
                Affine {
                    scale: range.iter().map(|r| 2.0 / r).collect(),
                    offset: lo
                        .iter()
                        .zip(&range)
                        .map(|(l, r)| -2.0 * l / r - 1.0)
                        .collect(),
                }
            }
            other => bail!(
                "{}: `norm_map.{kind}` = {other:?}: not a normalization the core can apply",
                self.file.display()
            ),
        };
        Ok((a, mode))
    }
}

/// LeRobot's key of a model-file tensor of the policy's encoder or U-Net (`None` for the
/// normalizers, which come from the statistics).
fn lerobot_key(name: TensorName) -> Option<String> {
    let wb = match name.param {
        Param::Weight => "weight",
        Param::Bias => "bias",
    };
    // The backbone is `Sequential(resnet18.children()[:-2])`: conv1, bn1, relu, maxpool,
    // then layer1 to layer4 at indices 4 to 7.
    let encoder = |part: String| Some(format!("{ENCODER_PREFIX}{part}.{wb}"));
    match name.layer {
        Layer::ActionNormalizer | Layer::ObsNormalizer | Layer::PixelNormalizer => None,
        Layer::TrunkConv { conv, norm } => match conv {
            TrunkConv::Stem => encoder(format!("backbone.{}", norm as u8)),
            TrunkConv::Block { stage, block, conv } => encoder(format!(
                "backbone.{}.{block}.{}{}",
                4 + stage,
                if norm { "bn" } else { "conv" },
                conv + 1
            )),
            TrunkConv::Downsample { stage } => encoder(format!(
                "backbone.{}.0.downsample.{}",
                4 + stage,
                norm as u8
            )),
            TrunkConv::Plain { .. } => None,
        },
        Layer::Keypoints => encoder("pool.nets".into()),
        Layer::ImageFc => encoder("out".into()),
        _ => Some(format!("{UNET_PREFIX}{}", name.display(Naming::LeRobot))),
    }
}

/// Checks LeRobot's spatial-softmax grid against the core's: position `r * s + c` of the
/// `s x s` trunk output holds `(x_c, y_r)`, both `linspace(-1, 1, s)`.
fn check_pos_grid(st: &SafeTensors<'_>, file: &Path, side: usize) -> Result<()> {
    let v = st
        .tensor(POS_GRID)
        .map_err(|_| anyhow!("{}: no tensor `{POS_GRID}`", file.display()))?;
    let grid =
        to_f32(&v).ok_or_else(|| anyhow!("{}: `{POS_GRID}` is not float", file.display()))?;
    ensure!(
        v.shape() == [side * side, 2],
        "{}: `{POS_GRID}` has shape {:?}, the {side}x{side} trunk output needs [{}, 2]",
        file.display(),
        v.shape(),
        side * side
    );
    let lin = |i: usize| {
        if side == 1 {
            0.0
        } else {
            -1.0 + 2.0 * i as f32 / (side - 1) as f32
        }
    };
    for r in 0..side {
        for c in 0..side {
            let (x, y) = (grid[2 * (r * side + c)], grid[2 * (r * side + c) + 1]);
            ensure!(
                (x - lin(c)).abs() < 1e-6 && (y - lin(r)).abs() < 1e-6,
                "{}: `{POS_GRID}` row {} = ({x}, {y}), not the spatial softmax's grid ({}, {})",
                file.display(),
                r * side + c,
                lin(c),
                lin(r)
            );
        }
    }
    Ok(())
}

/// Imports the `save_pretrained` directory `dir`. `layout` says what the state is (for
/// `crossway eval` on Push-T); `None` records agent_pos when the state has 2 values (LeRobot's
/// Push-T datasets), nothing otherwise.
pub fn import_lerobot(dir: &Path, layout: Option<LowDimLayout>) -> Result<LeRobotImport> {
    let config_path = dir.join("config.json");
    let s = settings(&config_path, &read_json(&config_path)?)?;
    let pre = stats(dir, "policy_preprocessor", "normalizer_processor")?;
    let post = stats(dir, "policy_postprocessor", "unnormalizer_processor")?;
    let a = s.unet.action_dim as usize;
    let (action, action_mode) = post.affine(ACTION, "ACTION", a)?;
    let (state, state_mode) = pre.affine(STATE, "STATE", s.state_dim as usize)?;
    let (pixels, pixel_mode) = pre.affine(&s.camera, "VISUAL", 3)?;

    let weights = dir.join("model.safetensors");
    let bytes =
        std::fs::read(&weights).with_context(|| format!("reading {}", weights.display()))?;
    let st = SafeTensors::deserialize(&bytes)
        .map_err(|e| anyhow!("{}: not a safetensors file: {e}", weights.display()))?;
    let img = s.encoder.image.as_ref().expect("an image encoder");
    check_pos_grid(&st, &weights, img.trunk_output().1)?;

    let mut problems = TensorMismatch::default();
    let mut used = BTreeSet::from([POS_GRID.to_string()]);
    let mut tensors = Vec::new();
    let _ = for_each_model_tensor(&s.unet, Some(&s.encoder), &mut |name, shape| {
        let want = shape.dims().to_vec();
        let fitted = match (name.layer, name.param) {
            (Layer::ActionNormalizer, Param::Weight) => Some(action.scale.clone()),
            (Layer::ActionNormalizer, Param::Bias) => Some(action.offset.clone()),
            (Layer::ObsNormalizer, Param::Weight) => Some(state.scale.clone()),
            (Layer::ObsNormalizer, Param::Bias) => Some(state.offset.clone()),
            (Layer::PixelNormalizer, Param::Weight) => Some(pixels.scale.clone()),
            (Layer::PixelNormalizer, Param::Bias) => Some(pixels.offset.clone()),
            _ => None,
        };
        let data = match (fitted, lerobot_key(name)) {
            (Some(d), _) => Some(d),
            (None, Some(key)) => match st.tensor(&key) {
                Err(_) => {
                    problems.missing.push(key);
                    None
                }
                Ok(view) => {
                    used.insert(key.clone());
                    let got = view.shape().to_vec();
                    if got.len() != want.len()
                        || got.iter().zip(&want).any(|(&g, &w)| g != w as usize)
                    {
                        problems.misshaped.push((key, want.clone(), got));
                        None
                    } else {
                        let d = to_f32(&view);
                        if d.is_none() {
                            problems
                                .unsupported_dtype
                                .push((key, format!("{:?}", view.dtype())));
                        }
                        d
                    }
                }
            },
            (None, None) => None,
        };
        if let Some(data) = data {
            tensors.push(NamedTensor {
                name: name.to_string(),
                shape: want,
                data,
            });
        }
        Ok::<(), ()>(())
    });
    problems.extra = st
        .names()
        .into_iter()
        .filter(|n| !used.contains(*n))
        .map(str::to_string)
        .collect();
    problems.extra.sort();
    if !problems.is_empty() {
        return Err(anyhow::Error::from(problems).context(format!(
            "{}: the tensors do not match config.json",
            weights.display()
        )));
    }
    let low_dim_layout = match layout {
        Some(l) => l,
        None if s.state_dim == 2 => LowDimLayout::AgentPos,
        None => LowDimLayout::Unrecorded,
    };
    let model = encode_configs(
        &Configs {
            unet: &s.unet,
            schedule: &s.schedule,
            policy: &s.policy,
            encoder: Some(&s.encoder),
            low_dim_layout: &low_dim_layout,
        },
        &tensors,
    )?;
    Ok(LeRobotImport {
        model,
        camera: s.camera.clone(),
        scheduler: s.scheduler,
        inference_steps: s.inference_steps,
        normalization: vec![
            (s.camera, pixel_mode),
            (STATE.into(), state_mode),
            (ACTION.into(), action_mode),
        ],
        low_dim_layout,
    })
}
