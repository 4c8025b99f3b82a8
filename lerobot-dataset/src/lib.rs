//! LeRobotDataset v3.0 read for training (docs/lerobot.md, "LeRobot datasets").
//!
//! A dataset is `meta/info.json` (features, fps, path templates), `meta/episodes/*/*.parquet`
//! (one row per episode: its rows' global range, its data file, and per camera its video file
//! and time span in it), `data/*/*.parquet` (one row per frame, many episodes per file) and
//! `videos/<camera>/*/*.mp4` (many episodes per file, one after the other). [`load`] reads the
//! keys a training asks for into memory, rows in global `index` order, and decodes each camera
//! frame once: the frame of row `r` of an episode is the one whose presentation time is within
//! [`video::TOLERANCE_S`] of the episode's `from_timestamp` plus the row's `timestamp`, as in
//! LeRobot's own `__getitem__`.
//!
//! Everything is checked before it is used, and every error names the file, the key and,
//! where there is one, the episode and frame.

pub mod info;
pub mod table;
pub mod video;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, ensure, Context, Result};

pub use info::{Feature, Info};
use table::Table;
use video::FrameRequest;

/// Whether `path` looks like a LeRobot dataset (it has `meta/info.json`).
pub fn is_dataset(path: &Path) -> bool {
    path.join("meta/info.json").is_file()
}

/// The keys to read.
#[derive(Clone, Copy, Debug)]
pub struct Request<'a> {
    pub action: &'a str,
    /// Vector features, in this order.
    pub low_dim: &'a [String],
    /// A video feature (`observation.image`, `observation.images.<camera>`), if any.
    pub camera: Option<&'a str>,
}

/// One vector feature, `rows x shape` values in global row order.
#[derive(Clone, Debug, PartialEq)]
pub struct Column {
    pub key: String,
    pub data: Vec<f32>,
    pub shape: Vec<usize>,
}

/// A camera's frames, `rows x height x width x 3` bytes (RGB, HWC), in global row order.
#[derive(Clone, Debug, PartialEq)]
pub struct Frames {
    pub key: String,
    pub data: Vec<u8>,
    pub height: usize,
    pub width: usize,
    /// The codecs met, in the order of the files.
    pub codecs: Vec<&'static str>,
    /// How many video files were decoded.
    pub files: usize,
}

/// What [`load`] read.
#[derive(Clone, Debug)]
pub struct Loaded {
    pub root: PathBuf,
    pub fps: f64,
    /// Exclusive end row of each episode, in episode order.
    pub episode_ends: Vec<usize>,
    pub action: Column,
    pub low_dim: Vec<Column>,
    pub frames: Option<Frames>,
}

/// One row of the episodes table.
#[derive(Clone, Debug, PartialEq)]
pub struct Episode {
    pub index: u64,
    pub length: usize,
    /// Global row range `[from, to)`.
    pub from: usize,
    pub to: usize,
    /// `(chunk_index, file_index)` of the data file.
    pub data_file: (i64, i64),
    /// Of the requested camera: `(chunk_index, file_index, from_timestamp, to_timestamp)`.
    pub video: Option<(i64, i64, f64, f64)>,
}

/// Reads the episodes table (every `meta/episodes/*/*.parquet`, sorted by episode index) and
/// checks that the episodes are numbered `0..E` and tile the rows `0..total_frames`.
pub fn episodes(root: &Path, info: &Info, camera: Option<&str>) -> Result<Vec<Episode>> {
    let dir = root.join("meta/episodes");
    let files = parquet_files(&dir)?;
    ensure!(
        !files.is_empty(),
        "{}: no episodes table (meta/episodes/chunk-*/file-*.parquet)",
        dir.display()
    );
    let mut eps = Vec::new();
    for path in &files {
        let t = Table::read(path)?;
        let [ei, len, from, to, dc, df] = [
            "episode_index",
            "length",
            "dataset_from_index",
            "dataset_to_index",
            "data/chunk_index",
            "data/file_index",
        ]
        .map(|c| t.column(c));
        let (ei, len, from, to, dc, df) = (ei?, len?, from?, to?, dc?, df?);
        let video_cols = camera
            .map(|k| -> Result<[usize; 4]> {
                let c = |s: &str| t.column(&format!("videos/{k}/{s}"));
                Ok([
                    c("chunk_index")?,
                    c("file_index")?,
                    c("from_timestamp")?,
                    c("to_timestamp")?,
                ])
            })
            .transpose()?;
        for r in 0..t.rows.len() {
            let index = t.int(r, ei)?;
            let (length, f, e) = (t.int(r, len)?, t.int(r, from)?, t.int(r, to)?);
            ensure!(
                index >= 0 && length > 0 && f >= 0 && e - f == length,
                "{}: episode {index}: length {length} and rows {f}..{e} do not agree (an \
                 episode has at least one row, and to - from = length)",
                path.display()
            );
            let video = match video_cols {
                Some([c, fi, a, b]) => {
                    let (a, b) = (t.float(r, a)?, t.float(r, b)?);
                    ensure!(
                        a.is_finite() && b.is_finite() && 0.0 <= a && a < b,
                        "{}: episode {index}: the video span {a}..{b} s of {} is not a time range",
                        path.display(),
                        camera.unwrap_or_default()
                    );
                    Some((t.int(r, c)?, t.int(r, fi)?, a, b))
                }
                None => None,
            };
            eps.push(Episode {
                index: index as u64,
                length: length as usize,
                from: f as usize,
                to: e as usize,
                data_file: (t.int(r, dc)?, t.int(r, df)?),
                video,
            });
        }
    }
    eps.sort_by_key(|e| e.index);
    let table = dir.display();
    for (i, e) in eps.iter().enumerate() {
        ensure!(
            e.index == i as u64,
            "{table}: episode {} {}: the episodes are not numbered 0, 1, 2, ...",
            e.index,
            if i > 0 && eps[i - 1].index == e.index {
                "appears twice"
            } else {
                "follows a gap"
            }
        );
        let expected = if i == 0 { 0 } else { eps[i - 1].to };
        ensure!(
            e.from == expected,
            "{table}: episode {i} starts at row {}, the previous episode ends at row {expected}",
            e.from
        );
    }
    ensure!(
        eps.len() as u64 == info.total_episodes,
        "{table}: {} episodes, meta/info.json says total_episodes = {}",
        eps.len(),
        info.total_episodes
    );
    let rows = eps.last().map_or(0, |e| e.to);
    ensure!(
        rows as u64 == info.total_frames,
        "{table}: the episodes hold {rows} rows, meta/info.json says total_frames = {}",
        info.total_frames
    );
    Ok(eps)
}

/// `DIR/chunk-*/file-*.parquet`, sorted.
fn parquet_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    let Ok(chunks) = std::fs::read_dir(dir) else {
        return Ok(out);
    };
    for chunk in chunks {
        let chunk = chunk.with_context(|| format!("{}: cannot list", dir.display()))?;
        if !chunk.path().is_dir() {
            continue;
        }
        for f in std::fs::read_dir(chunk.path())
            .with_context(|| format!("{}: cannot list", chunk.path().display()))?
        {
            let p = f?.path();
            if p.extension().is_some_and(|e| e == "parquet") {
                out.push(p);
            }
        }
    }
    out.sort();
    Ok(out)
}

/// Reads the requested keys of the dataset at `root`.
pub fn load(root: &Path, req: &Request) -> Result<Loaded> {
    load_described(root, &Info::read(root)?, req)
}

/// Reads the requested keys of the dataset at `root`, described by `info` (its
/// `meta/info.json`, read once by a caller that checks it first).
pub fn load_described(root: &Path, info: &Info, req: &Request) -> Result<Loaded> {
    let info_path = root.join("meta/info.json");
    let vector = |key: &str| -> Result<Feature> {
        let f = info.feature(root, key)?;
        ensure!(
            matches!(f.dtype.as_str(), "float32" | "float64" | "int64" | "int32"),
            "{}: feature {key} has dtype {:?}; actions and low-dim observations are numbers",
            info_path.display(),
            f.dtype
        );
        Ok(f.clone())
    };
    let action_feature = vector(req.action)?;
    let low_features: Vec<Feature> = req
        .low_dim
        .iter()
        .map(|k| vector(k))
        .collect::<Result<_>>()?;
    let camera = match req.camera {
        Some(key) => {
            let f = info.feature(root, key)?;
            ensure!(
                f.dtype == "video",
                "{}: feature {key} has dtype {:?}; camera frames are read from videos (dtype \
                 \"video\", LeRobot's default)",
                info_path.display(),
                f.dtype
            );
            let size = f.frame_size().with_context(|| {
                format!(
                    "{}: feature {key} has shape {:?}, expected (height, width, 3)",
                    info_path.display(),
                    f.shape
                )
            })?;
            Some((key, size))
        }
        None => None,
    };
    let eps = episodes(root, info, req.camera)?;
    let rows = eps.last().map_or(0, |e| e.to);

    // The frame rows, from each data file the episodes name.
    let keys: Vec<(&str, &Feature)> = std::iter::once((req.action, &action_feature))
        .chain(req.low_dim.iter().map(String::as_str).zip(&low_features))
        .collect();
    let mut values: Vec<Vec<f32>> = keys
        .iter()
        .map(|(_, f)| vec![f32::NAN; rows * f.values()])
        .collect();
    let mut timestamps = vec![f64::NAN; rows];
    let mut seen = vec![false; rows];
    let mut data_files: BTreeMap<(i64, i64), Vec<usize>> = BTreeMap::new();
    for (i, e) in eps.iter().enumerate() {
        data_files.entry(e.data_file).or_default().push(i);
    }
    let mut scratch = Vec::new();
    for (&(chunk, file), members) in &data_files {
        let path = info.data_file(root, chunk, file)?;
        ensure!(
            path.is_file(),
            "{}: missing: the data file of episode {}",
            path.display(),
            eps[members[0]].index
        );
        let t = Table::read(&path)?;
        let name = path.display();
        let [ci, ce, cf, ct] =
            ["index", "episode_index", "frame_index", "timestamp"].map(|c| t.column(c));
        let (ci, ce, cf, ct) = (ci?, ce?, cf?, ct?);
        let cols: Vec<usize> = keys
            .iter()
            .map(|(k, _)| t.column(k))
            .collect::<Result<_>>()?;
        for r in 0..t.rows.len() {
            let (index, episode, frame) = (t.int(r, ci)?, t.int(r, ce)?, t.int(r, cf)?);
            let Some(ep) = usize::try_from(episode).ok().and_then(|e| eps.get(e)) else {
                bail!(
                    "{name}: row {r} belongs to episode {episode}, which the episodes table lacks"
                );
            };
            let g = usize::try_from(index).unwrap_or(usize::MAX);
            ensure!(
                (ep.from..ep.to).contains(&g) && frame == (g - ep.from) as i64,
                "{name}: row {r} (episode {episode}, frame {frame}) has index {index}; the \
                 episodes table puts that frame at row {}",
                ep.from as i64 + frame
            );
            ensure!(
                !seen[g],
                "{name}: episode {episode} frame {frame} (index {index}) appears twice"
            );
            seen[g] = true;
            let ts = t.float(r, ct)?;
            ensure!(
                ts.is_finite(),
                "{name}: episode {episode} frame {frame}: timestamp is {ts}"
            );
            timestamps[g] = ts;
            for ((k, f), (&c, out)) in keys.iter().zip(cols.iter().zip(values.iter_mut())) {
                scratch.clear();
                let n = t.push_values(r, c, &mut scratch)?;
                ensure!(
                    n == f.values(),
                    "{name}: episode {episode} frame {frame}: {k} has {n} values, meta/info.json \
                     says shape {:?}",
                    f.shape
                );
                if let Some(bad) = scratch.iter().find(|v| !v.is_finite()) {
                    bail!("{name}: episode {episode} frame {frame}: {k} holds {bad}");
                }
                out[g * n..(g + 1) * n].copy_from_slice(&scratch);
            }
        }
    }
    if let Some(g) = seen.iter().position(|s| !s) {
        let e = eps
            .iter()
            .find(|e| (e.from..e.to).contains(&g))
            .expect("rows tile");
        bail!(
            "{}: episode {} frame {} (index {g}) is missing",
            info.data_file(root, e.data_file.0, e.data_file.1)?
                .display(),
            e.index,
            g - e.from
        );
    }

    let frames = match camera {
        Some((key, size)) => Some(decode_camera(root, info, &eps, key, size, &timestamps)?),
        None => None,
    };
    let mut values = values.into_iter();
    let mut column = |key: &str, f: &Feature| Column {
        key: key.to_string(),
        data: values.next().expect("one per key"),
        shape: f.shape.clone(),
    };
    let action = column(req.action, &action_feature);
    let low_dim = keys[1..].iter().map(|(k, f)| column(k, f)).collect();
    Ok(Loaded {
        root: root.to_path_buf(),
        fps: info.fps,
        episode_ends: eps.iter().map(|e| e.to).collect(),
        action,
        low_dim,
        frames,
    })
}

/// Decodes the frames of camera `key` for every row, file by file.
fn decode_camera(
    root: &Path,
    info: &Info,
    eps: &[Episode],
    key: &str,
    (height, width): (usize, usize),
    timestamps: &[f64],
) -> Result<Frames> {
    let rows = timestamps.len();
    let frame_len = height * width * 3;
    let mut data = vec![0u8; rows * frame_len];
    let mut files: BTreeMap<(i64, i64), Vec<&Episode>> = BTreeMap::new();
    for e in eps {
        let (c, f, _, _) = e.video.expect("episodes() read the camera's columns");
        files.entry((c, f)).or_default().push(e);
    }
    let mut codecs = Vec::new();
    for (&(chunk, file), members) in &files {
        let path = info.video_file(root, key, chunk, file)?;
        let mut requests: Vec<FrameRequest> = members
            .iter()
            .flat_map(|e| {
                let from_ts = e.video.map_or(0.0, |v| v.2);
                (e.from..e.to).map(move |g| FrameRequest {
                    time_s: from_ts + timestamps[g],
                    slot: g,
                    episode: e.index,
                    frame_index: (g - e.from) as u64,
                })
            })
            .collect();
        requests.sort_by(|a, b| a.time_s.total_cmp(&b.time_s));
        let summary = video::decode_into(&path, key, (height, width), &requests, &mut data)?;
        // Sorted once (a damaged file may present out of order), then each episode's frame
        // count is two binary searches.
        let mut pts = summary.pts_s.clone();
        pts.sort_by(f64::total_cmp);
        for e in members {
            let (_, _, a, b) = e.video.expect("read above");
            let tol = video::TOLERANCE_S;
            let n = pts
                .partition_point(|&t| t < b - tol)
                .saturating_sub(pts.partition_point(|&t| t < a - tol));
            ensure!(
                n == e.length,
                "{}: episode {} of {key} spans {a:.4}..{b:.4} s of the video, which holds {n} \
                 frames there; the data has {} rows",
                path.display(),
                e.index,
                e.length
            );
        }
        if !codecs.contains(&summary.codec) {
            codecs.push(summary.codec);
        }
    }
    Ok(Frames {
        key: key.to_string(),
        data,
        height,
        width,
        codecs,
        files: files.len(),
    })
}
