//! `meta/info.json`: the format version, the frame rate, the features and the templates of
//! the data and video file paths (docs/lerobot.md, "LeRobot datasets").

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, ensure, Context, Result};
use serde::Deserialize;

/// The format this crate reads.
pub const CODEBASE_VERSION: &str = "v3.0";

#[derive(Clone, Debug, Deserialize)]
pub struct Info {
    pub codebase_version: String,
    pub fps: f64,
    pub total_episodes: u64,
    pub total_frames: u64,
    pub data_path: String,
    #[serde(default)]
    pub video_path: Option<String>,
    pub features: BTreeMap<String, Feature>,
}

#[derive(Clone, Debug, Deserialize)]
pub struct Feature {
    pub dtype: String,
    pub shape: Vec<usize>,
    #[serde(default)]
    pub names: Option<serde_json::Value>,
}

impl Feature {
    /// Values a row holds.
    pub fn values(&self) -> usize {
        self.shape.iter().product()
    }

    /// `(height, width)` of a camera, from its shape and axis names (HWC unless the names say
    /// the channel comes first).
    pub fn frame_size(&self) -> Option<(usize, usize)> {
        let channel_first = self
            .names
            .as_ref()
            .and_then(|n| n.as_array())
            .and_then(|n| n.first())
            .and_then(|n| n.as_str())
            .is_some_and(|n| n.starts_with("channel"));
        match (self.shape.as_slice(), channel_first) {
            ([3, h, w], true) | ([h, w, 3], false) => Some((*h, *w)),
            _ => None,
        }
    }
}

impl Info {
    /// Reads and checks `ROOT/meta/info.json`.
    pub fn read(root: &Path) -> Result<Info> {
        let path = root.join("meta/info.json");
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("{}: cannot read", path.display()))?;
        let info: Info = serde_json::from_str(&text)
            .with_context(|| format!("{}: not a LeRobot info.json", path.display()))?;
        let file = path.display();
        if info.codebase_version != CODEBASE_VERSION {
            let hint = if info.codebase_version.starts_with("v2") {
                "; convert it with lerobot's datasets/v30/convert_dataset_v21_to_v30.py"
            } else {
                ""
            };
            bail!(
                "{file}: codebase_version is {:?}; the LeRobot dataset format {CODEBASE_VERSION} \
                 is read{hint}",
                info.codebase_version
            );
        }
        ensure!(
            info.fps.is_finite() && info.fps > 0.0,
            "{file}: fps is {}, expected a positive rate",
            info.fps
        );
        Ok(info)
    }

    /// The feature `key`, or an error listing the ones there are.
    pub fn feature(&self, root: &Path, key: &str) -> Result<&Feature> {
        self.features.get(key).with_context(|| {
            format!(
                "{}: no feature {key:?} (it has {})",
                root.join("meta/info.json").display(),
                self.features.keys().cloned().collect::<Vec<_>>().join(", ")
            )
        })
    }

    pub fn data_file(&self, root: &Path, chunk: i64, file: i64) -> Result<PathBuf> {
        let p = format_path(&self.data_path, &[], chunk, file)
            .with_context(|| format!("{}: meta/info.json data_path", root.display()))?;
        Ok(root.join(p))
    }

    pub fn video_file(&self, root: &Path, key: &str, chunk: i64, file: i64) -> Result<PathBuf> {
        let template = self.video_path.as_deref().with_context(|| {
            format!(
                "{}: meta/info.json has no video_path, but {key} is a video",
                root.display()
            )
        })?;
        let p = format_path(template, &[("video_key", key)], chunk, file)
            .with_context(|| format!("{}: meta/info.json video_path", root.display()))?;
        Ok(root.join(p))
    }
}

/// Fills a path template the way Python's `str.format` does for LeRobot's fields:
/// `{video_key}` and `{chunk_index:03d}` / `{file_index:03d}` (any zero-padded width).
fn format_path(template: &str, strings: &[(&str, &str)], chunk: i64, file: i64) -> Result<String> {
    let mut out = String::new();
    let mut rest = template;
    while let Some(open) = rest.find('{') {
        out.push_str(&rest[..open]);
        let close = rest[open..]
            .find('}')
            .with_context(|| format!("{template:?}: an unclosed '{{'"))?;
        let field = &rest[open + 1..open + close];
        let (name, spec) = field.split_once(':').unwrap_or((field, ""));
        let number = match name {
            "chunk_index" => Some(chunk),
            "file_index" => Some(file),
            _ => None,
        };
        match (number, strings.iter().find(|(k, _)| *k == name)) {
            (Some(n), _) => {
                let width = spec
                    .strip_prefix('0')
                    .and_then(|s| s.strip_suffix('d'))
                    .map_or(Ok(0), str::parse::<usize>)
                    .with_context(|| format!("{template:?}: format {spec:?} of {name}"))?;
                out.push_str(&format!("{n:0width$}"));
            }
            (None, Some((_, v))) if spec.is_empty() => out.push_str(v),
            _ => bail!("{template:?}: unknown field {{{field}}}"),
        }
        rest = &rest[open + close + 1..];
    }
    out.push_str(rest);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paths_fill_like_python_format() {
        let t = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4";
        assert_eq!(
            format_path(t, &[("video_key", "observation.image")], 1, 12).unwrap(),
            "videos/observation.image/chunk-001/file-012.mp4"
        );
        assert_eq!(
            format_path("data/{chunk_index}/{file_index:05d}", &[], 3, 4).unwrap(),
            "data/3/00004"
        );
        assert!(format_path("data/{episode_index}.parquet", &[], 0, 0).is_err());
        assert!(format_path("data/{chunk_index", &[], 0, 0).is_err());
    }
}
