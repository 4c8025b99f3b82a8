//! `crossway-test-support`: what the tests of the crates share: configuration overrides that
//! shrink the presets to models that train in seconds, a synthetic replay buffer, fresh
//! temporary directories, the files of a run compared byte for byte, and a model file's CRC
//! recomputed after an edit (so a parser's deeper checks are reached).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The U-Net of every tiny test model (image or low-dim).
pub const TINY_UNET: [&str; 2] = ["model.down_dims=[16, 32]", "model.step_embed_dim=16"];

/// The edge preset's image encoder and state decoder at a test's size (28-pixel crops, 16-pixel
/// reconstructions); with [`TINY_UNET`], the tiny image model.
pub const TINY_IMAGE: [&str; 8] = [
    "model.trunk_widths=[16, 16]",
    "model.trunk_strides=[2, 2]",
    "model.crop_size=28",
    "model.keypoints=8",
    "model.feature_dim=16",
    "decoder.channels=[16, 8]",
    "decoder.image_size=16",
    "decoder.pos_emb=8",
];

/// [`TINY_UNET`] then [`TINY_IMAGE`], as owned overrides.
pub fn tiny_image_model() -> Vec<String> {
    TINY_UNET
        .iter()
        .chain(&TINY_IMAGE)
        .map(|s| s.to_string())
        .collect()
}

/// Overrides of a model big enough that its encoder's convolutions and GroupNorms take the
/// burn kernels' parallel paths at its batch (over 2 M multiply-adds a call), small enough to
/// train `steps` steps in seconds, on the dataset at `data`: the reproducibility tests' run.
pub fn parallel_image_run(data: &Path, steps: usize) -> Vec<String> {
    let mut o = vec![
        format!("data.path={:?}", data.display().to_string()),
        "data.val_ratio=0.2".into(),
    ];
    o.extend(tiny_image_model());
    o.extend(
        [
            "model.trunk_widths=[32, 32]",
            "train.batch_size=48",
            "train.lr=1e-3",
            "train.warmup_steps=3",
            "train.checkpoint_every=4",
            "train.val_batches=1",
        ]
        .map(String::from),
    );
    o.push(format!("train.steps={steps}"));
    o
}

/// Runs `f` on a fresh rayon pool of `threads` threads, as `RAYON_NUM_THREADS` would run a
/// whole program: the reproducibility tests train the same run on several pool sizes.
pub fn on_threads<T: Send>(threads: usize, f: impl FnOnce() -> T + Send) -> T {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("a rayon pool")
        .install(f)
}

/// Frame size of [`write_dataset`]'s images.
pub const FRAME: usize = 32;

/// Episodes of a coloured square moving towards a goal: the action is the next position, the
/// state the current one, the frame shows the square.
pub fn write_dataset(dir: &Path, episodes: usize, len: usize, seed: u64) {
    let mut rng = crossway_host_common::rng::SplitRng::new(seed);
    let (mut img, mut state, mut action, mut ends) = (vec![], vec![], vec![], vec![]);
    for e in 0..episodes {
        let (mut x, mut y) = (rng.below(400) as f32 + 50.0, rng.below(400) as f32 + 50.0);
        let (gx, gy) = (256.0f32, 256.0f32);
        for _ in 0..len {
            let (nx, ny) = (x + (gx - x) * 0.15, y + (gy - y) * 0.15);
            let (px, py) = (
                (x / 512.0 * FRAME as f32) as usize,
                (y / 512.0 * FRAME as f32) as usize,
            );
            for r in 0..FRAME {
                for c in 0..FRAME {
                    let inside = r.abs_diff(py) <= 3 && c.abs_diff(px) <= 3;
                    let rgb = if inside {
                        [230.0, 60.0, 40.0]
                    } else {
                        [240.0, 240.0, 240.0]
                    };
                    img.extend_from_slice(&rgb);
                }
            }
            state.extend_from_slice(&[x, y, 0.0, 0.0, 0.0]);
            action.extend_from_slice(&[nx, ny]);
            x = nx;
            y = ny;
        }
        ends.push(((e + 1) * len) as i64);
    }
    let w = crossway_datasets::ReplayWriter::create(dir).unwrap();
    w.write_f32("img", &[FRAME, FRAME, 3], &img, 64).unwrap();
    w.write_f32("state", &[5], &state, 256).unwrap();
    w.write_f32("action", &[2], &action, 256).unwrap();
    w.write_episode_ends(&ends).unwrap();
}

/// A scratch path `name` inside a fresh directory `crossway-{what}-XXXXXX` under the system's
/// temporary directory. Dropping it removes that directory and everything under it, so a test
/// that keeps it in a variable leaves nothing behind, pass or panic. It derefs to the path.
pub struct TmpPath {
    path: PathBuf,
    /// Removes the enclosing directory on drop.
    _root: tempfile::TempDir,
}

impl TmpPath {
    /// The scratch path, `name` inside the guarded directory.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl std::ops::Deref for TmpPath {
    type Target = Path;

    fn deref(&self) -> &Path {
        &self.path
    }
}

impl AsRef<Path> for TmpPath {
    fn as_ref(&self) -> &Path {
        &self.path
    }
}

/// A [`TmpPath`] that does not exist yet, for a command to create.
pub fn tmp_path(what: &str, name: &str) -> TmpPath {
    let root = tempfile::Builder::new()
        .prefix(&format!("crossway-{what}-"))
        .tempdir()
        .unwrap();
    TmpPath {
        path: root.path().join(name),
        _root: root,
    }
}

/// [`tmp_path`], created empty.
pub fn tmp_dir(what: &str, name: &str) -> TmpPath {
    let d = tmp_path(what, name);
    std::fs::create_dir(&d).unwrap();
    d
}

/// Every file under `dir` by relative path, less the two that record the host and the clock
/// (`provenance.json`, `wall.json`).
pub fn run_files(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut todo = vec![dir.to_path_buf()];
    while let Some(d) = todo.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                todo.push(p);
            } else if !matches!(
                p.file_name().and_then(|n| n.to_str()),
                Some("provenance.json" | "wall.json")
            ) {
                out.insert(
                    p.strip_prefix(dir).unwrap().to_path_buf(),
                    std::fs::read(&p).unwrap(),
                );
            }
        }
    }
    out
}

/// Recomputes a model file's CRC after an edit: the CRC-32 at bytes 20..24 covers bytes 0..20
/// and 24..L, L the file length at bytes 16..20 (`crossway_core::model_file`).
pub fn reseal(file: &mut [u8]) {
    let len = u32::from_le_bytes(file[16..20].try_into().unwrap()) as usize;
    let len = len.min(file.len());
    let mut c = crossway_core::crc::Crc32::default();
    c.update(&file[..20]);
    c.update(&file[24..len]);
    file[20..24].copy_from_slice(&c.finish().to_le_bytes());
}

/// Versions 2 to 5 of the image encoder in the header: no pixel map.
#[derive(serde::Serialize)]
struct ImageEncoderV5<'a> {
    frame_size: u32,
    crop_size: u32,
    trunk: &'a crossway_core::config::Trunk,
    keypoints: u32,
    feature_dim: u32,
}

#[derive(serde::Serialize)]
struct EncoderV5<'a> {
    low_dim: u32,
    image: Option<ImageEncoderV5<'a>>,
}

/// The version 3 and 4 header (version 5 adds the low-dim layout after it).
#[derive(serde::Serialize)]
struct HeaderV4<'a> {
    unet: &'a crossway_core::config::UnetConfig,
    schedule: &'a crossway_core::config::ScheduleConfig,
    policy: &'a crossway_core::config::PolicyConfig,
    encoder: Option<EncoderV5<'a>>,
    tensor_count: u32,
    unet_weights: crossway_core::model_file::WeightFormat,
    encoder_weights: crossway_core::model_file::WeightFormat,
}

/// A current model file as format `version` (3 to 5) writes it: the header re-encoded without
/// the fields that version lacks, the table and the data where they were, resealed; for
/// testing what the parser does with older files.
pub fn restamped(file: &[u8], version: u16) -> Vec<u8> {
    assert!((3..=5).contains(&version), "version {version}");
    let model = crossway_core::model_file::Model::parse(file).expect("a valid model file");
    let h = model.header();
    let encoder = h.encoder.as_ref().map(|e| EncoderV5 {
        low_dim: e.low_dim,
        image: e.image.as_ref().map(|i| ImageEncoderV5 {
            frame_size: i.frame_size,
            crop_size: i.crop_size,
            trunk: &i.trunk,
            keypoints: i.keypoints,
            feature_dim: i.feature_dim,
        }),
    });
    let mut old = postcard::to_allocvec(&HeaderV4 {
        unet: &h.unet,
        schedule: &h.schedule,
        policy: &h.policy,
        encoder,
        tensor_count: h.tensor_count,
        unet_weights: h.unet_weights,
        encoder_weights: h.encoder_weights,
    })
    .unwrap();
    if version == 5 {
        old.extend(postcard::to_allocvec(&h.low_dim_layout).unwrap());
    }
    let new_len = postcard::to_allocvec(h).unwrap().len();
    let data_offset = u32::from_le_bytes(file[12..16].try_into().unwrap()) as usize;
    let mut v = file[..24].to_vec();
    v.extend_from_slice(&old);
    v.extend_from_slice(&file[24 + new_len..data_offset]);
    v.resize(data_offset, 0);
    v.extend_from_slice(&file[data_offset..]);
    v[4..6].copy_from_slice(&version.to_le_bytes());
    let header_len = u32::from_le_bytes(v[8..12].try_into().unwrap()) as usize;
    let header_len = (header_len - (new_len - old.len())) as u32;
    v[8..12].copy_from_slice(&header_len.to_le_bytes());
    reseal(&mut v);
    v
}
