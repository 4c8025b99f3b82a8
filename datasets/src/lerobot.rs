//! A LeRobot dataset (format v3.0) as a replay buffer: the `[data]` keys are LeRobot feature
//! names, the rows come in global `index` order and the camera's frames are decoded once, into
//! memory, when the dataset loads (docs/lerobot.md, "LeRobot datasets"; the reader is the
//! `crossway-lerobot-dataset` crate).

use std::path::Path;

use anyhow::{ensure, Context, Result};
use crossway_lerobot_dataset as lerobot;

use super::{Column, ReplayBuffer};

/// Loads `action_key`, `low_dim_keys` and `image_key` of the dataset at `path`.
pub fn load_buffer(
    path: &Path,
    action_key: &str,
    low_dim_keys: &[String],
    image_key: Option<&str>,
) -> Result<ReplayBuffer> {
    let info = lerobot::Info::read(path)?;
    if let Some(key) = image_key {
        // Before any decoding: the encoder crops squares.
        let f = info.feature(path, key)?;
        if let Some((h, w)) = f.frame_size() {
            ensure!(
                h == w,
                "{}: {key} has {w}x{h} frames; the encoder takes square frames (resize or crop \
                 them when writing the dataset)",
                path.join("meta/info.json").display()
            );
        }
    }
    let l = lerobot::load_described(
        path,
        &info,
        &lerobot::Request {
            action: action_key,
            low_dim: low_dim_keys,
            camera: image_key,
        },
    )
    .with_context(|| {
        format!(
            "{}: reading the LeRobot dataset (its [data] keys are LeRobot feature names, as in \
             configs/edge-lerobot.toml)",
            path.display()
        )
    })?;
    let column = |c: lerobot::Column| Column {
        data: c.data,
        row_shape: c.shape,
    };
    Ok(ReplayBuffer {
        path: path.to_path_buf(),
        episode_ends: l.episode_ends,
        low_dim: l
            .low_dim
            .into_iter()
            .map(|c| (c.key.clone(), column(c)))
            .collect(),
        action: column(l.action),
        images: l.frames.map(|f| Column {
            data: f.data,
            row_shape: vec![f.height, f.width, 3],
        }),
    })
}
