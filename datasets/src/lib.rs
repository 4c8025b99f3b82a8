//! Training data: the replay buffer (diffusion_policy's zarr, or a LeRobot dataset), sequence
//! windows with edge padding, the episode split, the limits normalizer and batch assembly
//! (crops, targets).

pub mod layout;
#[cfg(feature = "lerobot")]
pub mod lerobot;
pub mod zarr;

use std::path::PathBuf;

use anyhow::{ensure, Result};
use crossway_core::normalizer::fit_limits;
use serde::{Deserialize, Serialize};

use crossway_host_common::rng::SplitRng;
pub use zarr::{Column, ReplayBuffer, ReplayWriter};

/// A low-dim observation key, optionally only its first `take` columns (Push-T's agent_pos is
/// `state[:, :2]`).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LowDimKey {
    pub key: String,
    #[serde(default)]
    pub take: Option<usize>,
}

/// How the dataset at `[data] path` is stored.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DataFormat {
    /// A LeRobot dataset if the path has `meta/info.json`, else a zarr replay buffer.
    #[default]
    Auto,
    /// diffusion_policy's zarr v2 replay buffer.
    Zarr,
    /// A LeRobotDataset, format v3.0.
    LeRobot,
}

impl DataFormat {
    fn is_auto(&self) -> bool {
        *self == DataFormat::Auto
    }

    /// The format of the dataset at `path` when this one is `auto`: LeRobot if `path` has
    /// `meta/info.json`, else zarr.
    pub fn resolve(self, path: &std::path::Path) -> DataFormat {
        match self {
            DataFormat::Auto if path.join("meta/info.json").is_file() => DataFormat::LeRobot,
            DataFormat::Auto => DataFormat::Zarr,
            f => f,
        }
    }

    /// The image and state keys of Push-T data in this format, for commands given none:
    /// diffusion_policy's `img` and `state`, LeRobot's `observation.image` and
    /// `observation.state` (the action is `action` in both).
    pub fn pusht_keys(self) -> (&'static str, &'static str) {
        match self {
            DataFormat::LeRobot => ("observation.image", "observation.state"),
            _ => ("img", "state"),
        }
    }
}

/// The `[data]` table of a training config.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DataConfig {
    /// The zarr replay buffer or LeRobot dataset directory.
    pub path: PathBuf,
    /// Left out of a saved config when automatic, so that the configs (and fingerprints) of
    /// runs made before LeRobot datasets were read stay as they were.
    #[serde(skip_serializing_if = "DataFormat::is_auto")]
    pub format: DataFormat,
    pub action_key: String,
    /// Low-dim observation keys, concatenated in this order per frame.
    pub low_dim: Vec<LowDimKey>,
    /// The image key; `"none"` in TOML for no image observation (TOML has no null, and a
    /// missing key takes the preset's value).
    #[serde(with = "image_key_toml")]
    pub image_key: Option<String>,
    /// Fraction of episodes held out for validation.
    pub val_ratio: f64,
    /// Seed of the episode split.
    pub split_seed: u64,
}

/// `image_key` in TOML: a name, or `"none"`.
mod image_key_toml {
    use serde::{Deserialize, Deserializer, Serializer};

    const NONE: &str = "none";

    pub fn serialize<S: Serializer>(v: &Option<String>, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(v.as_deref().unwrap_or(NONE))
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<String>, D::Error> {
        let name = String::deserialize(d)?;
        Ok((name != NONE).then_some(name))
    }
}

impl Default for DataConfig {
    fn default() -> Self {
        DataConfig {
            path: PathBuf::from("data/pusht_cchi_v7_replay.zarr"),
            format: DataFormat::Auto,
            action_key: "action".into(),
            low_dim: vec![LowDimKey {
                key: "state".into(),
                take: Some(2),
            }],
            image_key: Some("img".into()),
            val_ratio: 0.02,
            split_seed: 42,
        }
    }
}

impl DataConfig {
    /// The `[data]` of a Push-T dataset named on a command line: its format found at `path`,
    /// the image and low-dim keys given or, when not, the format's ([`DataFormat::pusht_keys`]),
    /// each low-dim key whole.
    pub fn pusht(
        path: &std::path::Path,
        image_key: Option<String>,
        low_dim_keys: Vec<String>,
        action_key: String,
    ) -> DataConfig {
        let (image, state) = DataFormat::Auto.resolve(path).pusht_keys();
        let low_dim_keys = match low_dim_keys.is_empty() {
            true => vec![state.to_string()],
            false => low_dim_keys,
        };
        DataConfig {
            path: path.to_path_buf(),
            action_key,
            low_dim: low_dim_keys
                .into_iter()
                .map(|key| LowDimKey { key, take: None })
                .collect(),
            image_key: Some(image_key.unwrap_or_else(|| image.to_string())),
            ..DataConfig::default()
        }
    }

    /// The format of the dataset at `path`, `auto` resolved.
    pub fn resolved_format(&self) -> DataFormat {
        self.format.resolve(&self.path)
    }

    /// Loads the replay buffer this table names: its action key, its low-dim keys in order
    /// and, when `images`, its image key (if it has one).
    pub fn load_buffer(&self, images: bool) -> Result<ReplayBuffer> {
        let keys: Vec<String> = self.low_dim.iter().map(|k| k.key.clone()).collect();
        let image_key = self.image_key.as_deref().filter(|_| images);
        match self.resolved_format() {
            DataFormat::LeRobot => self.load_lerobot(&keys, image_key),
            _ => ReplayBuffer::load(&self.path, &self.action_key, &keys, image_key),
        }
    }

    #[cfg(feature = "lerobot")]
    fn load_lerobot(&self, keys: &[String], image_key: Option<&str>) -> Result<ReplayBuffer> {
        lerobot::load_buffer(&self.path, &self.action_key, keys, image_key)
    }

    #[cfg(not(feature = "lerobot"))]
    fn load_lerobot(&self, _: &[String], _: Option<&str>) -> Result<ReplayBuffer> {
        anyhow::bail!(
            "{}: a LeRobot dataset, and this build reads none (crossway-datasets was built \
             without its `lerobot` feature)",
            self.path.display()
        )
    }
}

/// A window: `horizon` consecutive steps of one episode starting at `start` (negative or past
/// the end where padded by repeating the edge frame).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Window {
    pub episode: u32,
    pub start: i32,
}

/// Scale and offset of a limits normalizer.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Limits {
    pub scale: Vec<f32>,
    pub offset: Vec<f32>,
}

impl Limits {
    /// Fits per-dimension limits over rows of `dim` values.
    pub fn fit(rows: &[f32], dim: usize) -> Limits {
        let mut lo = vec![f32::INFINITY; dim];
        let mut hi = vec![f32::NEG_INFINITY; dim];
        for r in rows.chunks_exact(dim) {
            for i in 0..dim {
                lo[i] = lo[i].min(r[i]);
                hi[i] = hi[i].max(r[i]);
            }
        }
        let mut scale = vec![0.0; dim];
        let mut offset = vec![0.0; dim];
        fit_limits(&lo, &hi, &mut scale, &mut offset);
        Limits { scale, offset }
    }
    pub fn apply(&self, v: &mut [f32]) {
        for r in v.chunks_exact_mut(self.scale.len().max(1)) {
            for (i, x) in r.iter_mut().enumerate() {
                *x = *x * self.scale[i] + self.offset[i];
            }
        }
    }
}

/// Normalizers of a dataset (stored in the run and in the exported model).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Normalizers {
    pub action: Limits,
    pub low_dim: Limits,
}

/// A dataset ready for training: windows split by episode, low-dim state assembled.
pub struct Dataset {
    pub buffer: ReplayBuffer,
    /// Per-row low-dim observation (raw), `low_dim` values a row.
    pub low_dim: Vec<f32>,
    pub low_dim_width: usize,
    /// What those values are ([`layout::low_dim_layout`]).
    pub low_dim_layout: crossway_core::observation::LowDimLayout,
    pub train: Vec<Window>,
    pub val: Vec<Window>,
    pub normalizers: Normalizers,
    pub horizon: usize,
    pub n_obs: usize,
}

/// Everything a batch holds, on the host, normalized.
#[derive(Clone, Debug, Default)]
pub struct HostBatch {
    pub batch: usize,
    /// `(B * n_obs, 3, crop, crop)` in `[-1, 1]`.
    pub images: Vec<f32>,
    /// `(B * n_obs, low_dim)`.
    pub low_dim: Vec<f32>,
    /// `(B, horizon, action_dim)`.
    pub actions: Vec<f32>,
    /// Full frames to reconstruct `(B * n_obs, 3, H, W)` in `[-1, 1]`.
    pub target_images: Vec<f32>,
    /// Low-dim states to reconstruct `(B * n_obs, low_dim)`.
    pub target_low_dim: Vec<f32>,
}

impl Dataset {
    /// Loads and windows a dataset: sequences of `horizon` steps, padded `n_obs - 1` before
    /// and `n_action_steps - 1` after each episode (the reference's sampler).
    pub fn load(
        cfg: &DataConfig,
        horizon: usize,
        n_obs: usize,
        n_action_steps: usize,
    ) -> Result<Self> {
        let buffer = cfg.load_buffer(true)?;
        let rows = buffer.action.rows();
        let mut width = 0;
        for (k, (_, col)) in cfg.low_dim.iter().zip(&buffer.low_dim) {
            let n = col.row_len();
            let take = k.take.unwrap_or(n);
            ensure!(
                take > 0 && take <= n,
                "{}: data/{} has {n} values a row, take = {take}",
                cfg.path.display(),
                k.key
            );
            width += take;
        }
        let mut low_dim = Vec::with_capacity(rows * width);
        for r in 0..rows {
            for (k, (_, col)) in cfg.low_dim.iter().zip(&buffer.low_dim) {
                let row = col.row(r);
                low_dim.extend_from_slice(&row[..k.take.unwrap_or(row.len())]);
            }
        }
        let low_dim_layout = layout::low_dim_layout(cfg, &buffer)?;
        let normalizers = Normalizers {
            action: Limits::fit(&buffer.action.data, buffer.action.row_len()),
            low_dim: Limits::fit(&low_dim, width.max(1)),
        };
        let n_ep = buffer.episodes();
        let n_val = if cfg.val_ratio <= 0.0 || n_ep < 2 {
            0
        } else {
            ((n_ep as f64 * cfg.val_ratio).round() as usize).clamp(1, n_ep - 1)
        };
        let mut order: Vec<usize> = (0..n_ep).collect();
        SplitRng::new(cfg.split_seed).shuffle(&mut order);
        let val_eps: std::collections::BTreeSet<usize> = order[..n_val].iter().copied().collect();
        let (pad_before, pad_after) = (n_obs as i32 - 1, n_action_steps as i32 - 1);
        let (mut train, mut val) = (Vec::new(), Vec::new());
        for e in 0..n_ep {
            let len = buffer.episode(e).len() as i32;
            let last = len - horizon as i32 + pad_after;
            for start in -pad_before..=last {
                let w = Window {
                    episode: e as u32,
                    start,
                };
                if val_eps.contains(&e) {
                    val.push(w);
                } else {
                    train.push(w);
                }
            }
        }
        ensure!(
            !train.is_empty(),
            "{}: no training windows (episodes shorter than the horizon?)",
            cfg.path.display()
        );
        Ok(Dataset {
            buffer,
            low_dim,
            low_dim_width: width,
            low_dim_layout,
            train,
            val,
            normalizers,
            horizon,
            n_obs,
        })
    }

    /// Buffer row of step `k` of window `w`, edge-padded within its episode.
    pub fn row(&self, w: Window, k: i32) -> usize {
        let ep = self.buffer.episode(w.episode as usize);
        let len = ep.len() as i32;
        ep.start + (w.start + k).clamp(0, len - 1) as usize
    }

    pub fn action_dim(&self) -> usize {
        self.buffer.action.row_len()
    }

    /// Frame side (0 without images).
    pub fn frame_size(&self) -> usize {
        self.buffer.images.as_ref().map_or(0, |c| c.row_shape[0])
    }

    /// Assembles a batch. Training crops each frame at a random offset, evaluation at the
    /// centre. With `targets = Some(future)` the state decoder's targets are added: the full
    /// frames and states `future` steps after each observation frame; a model without a
    /// decoder passes `None` and pays for none of them.
    pub fn batch(
        &self,
        windows: &[Window],
        crop: usize,
        random_crop: Option<&mut SplitRng>,
        targets: Option<usize>,
    ) -> HostBatch {
        let n_obs = self.n_obs;
        let d = self.low_dim_width;
        let mut b = HostBatch {
            batch: windows.len(),
            ..Default::default()
        };
        let mut rng = random_crop;
        for &w in windows {
            for k in 0..self.horizon as i32 {
                let mut act = self.buffer.action.row(self.row(w, k)).to_vec();
                self.normalizers.action.apply(&mut act);
                b.actions.extend_from_slice(&act);
            }
            for j in 0..n_obs as i32 {
                let r = self.row(w, j);
                let mut low = self.low_dim[r * d..(r + 1) * d].to_vec();
                self.normalizers.low_dim.apply(&mut low);
                b.low_dim.extend_from_slice(&low);
                let rt = targets.map(|future| self.row(w, j + future as i32));
                if let Some(rt) = rt {
                    let mut tl = self.low_dim[rt * d..(rt + 1) * d].to_vec();
                    self.normalizers.low_dim.apply(&mut tl);
                    b.target_low_dim.extend_from_slice(&tl);
                }
                if let Some(img) = &self.buffer.images {
                    let s = img.row_shape[0];
                    let (top, left) = match rng.as_deref_mut() {
                        Some(g) => (g.below(s - crop + 1), g.below(s - crop + 1)),
                        None => ((s - crop) / 2, (s - crop) / 2),
                    };
                    push_chw(&mut b.images, img.row(r), s, top, left, crop);
                    if let Some(rt) = rt {
                        push_chw(&mut b.target_images, img.row(rt), s, 0, 0, s);
                    }
                }
            }
        }
        b
    }
}

/// Appends the `crop` window at `(top, left)` of an HWC `u8` frame as CHW values `2 p/255 - 1`
/// (the same f32 arithmetic as the core's `load_crop`). The batch thread runs this for every
/// frame of every batch, beside the training step on the same cores, so it reads each pixel
/// once and looks its value up in a table of those same 256 results.
pub fn push_chw(
    out: &mut Vec<f32>,
    frame: &[u8],
    side: usize,
    top: usize,
    left: usize,
    crop: usize,
) {
    let unit = unit_values();
    let plane = crop * crop;
    let start = out.len();
    out.resize(start + 3 * plane, 0.0);
    let (r, rest) = out[start..].split_at_mut(plane);
    let (g, b) = rest.split_at_mut(plane);
    for y in 0..crop {
        let at = ((top + y) * side + left) * 3;
        let row = &frame[at..at + 3 * crop];
        let o = y * crop..(y + 1) * crop;
        let (r, g, b) = (&mut r[o.clone()], &mut g[o.clone()], &mut b[o]);
        for (x, px) in row.chunks_exact(3).enumerate() {
            r[x] = unit[px[0] as usize];
            g[x] = unit[px[1] as usize];
            b[x] = unit[px[2] as usize];
        }
    }
}

/// `p as f32 / 255.0 * 2.0 - 1.0` for every code `p`, computed once.
fn unit_values() -> &'static [f32; 256] {
    static UNIT: std::sync::OnceLock<[f32; 256]> = std::sync::OnceLock::new();
    UNIT.get_or_init(|| std::array::from_fn(|p| p as f32 / 255.0 * 2.0 - 1.0))
}

#[cfg(test)]
mod tests {
    use super::push_chw;

    /// The window read pixel by pixel, channel plane by plane: the definition.
    fn chw_direct(frame: &[u8], side: usize, top: usize, left: usize, crop: usize) -> Vec<f32> {
        let mut out = Vec::new();
        for c in 0..3 {
            for y in 0..crop {
                for x in 0..crop {
                    let p = frame[((top + y) * side + left + x) * 3 + c];
                    out.push(p as f32 / 255.0 * 2.0 - 1.0);
                }
            }
        }
        out
    }

    #[test]
    fn push_chw_is_the_window_in_channel_planes_bit_for_bit() {
        let side = 12;
        // Every code appears (12 * 12 * 3 = 432 values).
        let frame: Vec<u8> = (0..side * side * 3)
            .map(|i| ((i * 97 + 13) % 256) as u8)
            .collect();
        for (top, left, crop) in [(0, 0, 12), (0, 0, 1), (2, 3, 7), (4, 1, 8), (11, 11, 1)] {
            let mut out = vec![7.0];
            push_chw(&mut out, &frame, side, top, left, crop);
            let want = chw_direct(&frame, side, top, left, crop);
            assert_eq!(out[0], 7.0, "appends after what is there");
            let got: Vec<u32> = out[1..].iter().map(|v| v.to_bits()).collect();
            let want: Vec<u32> = want.iter().map(|v| v.to_bits()).collect();
            assert_eq!(got, want, "window at ({top}, {left}), side {crop}");
        }
    }
}
