//! Building, writing and reading model files on the host.

use std::fs;
use std::io::Write;
use std::path::Path;

use anyhow::{Context, Result};
use crossway_core::config::{PolicyConfig, ScheduleConfig, UnetConfig};
use crossway_core::model_file::{self, Model, TensorData};
use crossway_core::params::{for_each_tensor, Layer, Param};

/// A tensor in canonical order, owned.
#[derive(Debug, Clone, PartialEq)]
pub struct NamedTensor {
    pub name: String,
    pub shape: Vec<u32>,
    pub data: Vec<f32>,
}

/// Encodes a model file from tensors in the order of [`for_each_tensor`].
pub fn encode(
    unet: &UnetConfig,
    schedule: &ScheduleConfig,
    policy: &PolicyConfig,
    tensors: &[NamedTensor],
) -> Result<Vec<u8>> {
    encode_configs(
        &model_file::Configs {
            unet,
            schedule,
            policy,
            encoder: None,
            low_dim_layout: &crossway_core::observation::LowDimLayout::Unrecorded,
        },
        tensors,
    )
}

/// Encodes a model file (with or without an encoder) from tensors in file order.
pub fn encode_configs(
    configs: &model_file::Configs<'_>,
    tensors: &[NamedTensor],
) -> Result<Vec<u8>> {
    let views: Vec<TensorData> = tensors
        .iter()
        .map(|t| TensorData {
            name: &t.name,
            shape: &t.shape,
            data: &t.data,
        })
        .collect();
    let len = model_file::encoded_len_of(configs, &views)
        .map_err(|e| anyhow::anyhow!("encoding model file: {e}"))?;
    let mut out = vec![0u8; len];
    model_file::write_configs(configs, &views, &mut out)
        .map_err(|e| anyhow::anyhow!("encoding model file: {e}"))?;
    Ok(out)
}

/// Whether `dir` exists and holds anything (a file is refused as not a directory).
pub fn holds_entries(dir: &Path) -> Result<bool> {
    if !dir.exists() {
        return Ok(false);
    }
    let mut entries = fs::read_dir(dir)
        .with_context(|| format!("{}: cannot read the directory", dir.display()))?;
    Ok(entries.next().is_some())
}

/// Refuses to go on when `path` exists and `force` was not given: a model the user made is
/// never replaced without asking.
pub fn refuse_existing(path: &Path, force: bool) -> Result<()> {
    anyhow::ensure!(
        force || !path.exists(),
        "{} exists: pass --force to replace it, or choose another --out",
        path.display()
    );
    Ok(())
}

/// Writes `bytes` to `path` atomically ([`write_atomic_with`]).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomic_with(path, |tmp| {
        fs::File::create(tmp)?.write_all(bytes)?;
        Ok(())
    })
}

/// Creates or replaces `path` atomically: `write` fills a temporary file beside it (the same
/// folder, a hidden name unique to this call, the same extension, which image writers read),
/// which is synced and renamed over `path`. On failure the temporary file is removed and
/// `path` is left as it was; a reader never sees a half-written file.
pub fn write_atomic_with(path: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let name = path
        .file_name()
        .with_context(|| format!("{} is not a file path", path.display()))?;
    let ext = path
        .extension()
        .map_or(String::new(), |e| format!(".{}", e.to_string_lossy()));
    // tempfile picks a name no other file has and removes the file if this fails.
    let result = (|| -> Result<()> {
        let prefix = format!(".{}.", name.to_string_lossy());
        let mut b = tempfile::Builder::new();
        b.prefix(&prefix).suffix(&ext);
        // The mode `File::create` gives (tempfile's default is owner-only).
        #[cfg(unix)]
        b.permissions(std::os::unix::fs::PermissionsExt::from_mode(0o666));
        let tmp = b.tempfile_in(dir)?;
        write(tmp.path())?;
        fs::File::open(tmp.path())?.sync_all()?;
        tmp.persist(path).map_err(|e| e.error)?;
        Ok(())
    })();
    result.with_context(|| format!("writing {}", path.display()))
}

/// Reads a model file into memory; [`parse_model`] then checks it.
pub fn read_model(path: &Path) -> Result<Vec<u8>> {
    fs::read(path).with_context(|| format!("reading model {}", path.display()))
}

/// Parses model bytes read from `path`; errors name the file.
pub fn parse_model<'a>(path: &Path, bytes: &'a [u8]) -> Result<Model<'a>> {
    Model::parse(bytes).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
}

/// Tensors with PyTorch-style random weights (uniform in `±1/sqrt(fan_in)` for weights and
/// biases, GroupNorm 1/0, identity normalizer), for benchmarks and examples.
pub fn random_tensors(cfg: &UnetConfig, seed: u64) -> Vec<NamedTensor> {
    let mut rng = crossway_core::rng::GaussianRng::new(seed);
    let mut out = Vec::new();
    let mut bound = 1.0f32;
    let _ = for_each_tensor(cfg, &mut |name, shape| {
        let dims = shape.dims().to_vec();
        let n = shape.numel() as usize;
        let mut uniform = |bound: f32| -> Vec<f32> {
            (0..n)
                .map(|_| (rng.next_u32() as f32 / u32::MAX as f32 * 2.0 - 1.0) * bound)
                .collect()
        };
        let data = match (name.layer, name.param) {
            (Layer::ActionNormalizer, Param::Weight) => vec![1.0; n],
            (Layer::ActionNormalizer, Param::Bias) => vec![0.0; n],
            (Layer::BlockConv { norm: true, .. } | Layer::FinalBlock { norm: true }, p) => {
                vec![if p == Param::Weight { 1.0 } else { 0.0 }; n]
            }
            (_, Param::Weight) => {
                // PyTorch's fan-in: every dim after the first (ConvTranspose included).
                let fan_in: u32 = dims.iter().skip(1).product::<u32>().max(1);
                bound = 1.0 / (fan_in as f32).sqrt();
                uniform(bound)
            }
            // A bias follows its weight and shares its bound.
            (_, Param::Bias) => uniform(bound),
        };
        out.push(NamedTensor {
            name: name.to_string(),
            shape: dims,
            data,
        });
        Ok::<(), ()>(())
    });
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn atomic_writes_replace_whole_files_and_leave_nothing_else() {
        let dir = std::env::temp_dir().join(format!("crossway-atomic-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        fs::create_dir_all(&dir).unwrap();
        let path = dir.join("report.json");
        // A file of the user's with the name a fixed temporary suffix would have taken.
        fs::write(dir.join("report.json.partial"), b"mine").unwrap();
        write_atomic(&path, b"first").unwrap();
        write_atomic(&path, b"second").unwrap();
        assert_eq!(fs::read(&path).unwrap(), b"second");
        // A failing writer leaves the old file and no temporary one.
        let err = write_atomic_with(&path, |tmp| {
            fs::write(tmp, b"half")?;
            anyhow::bail!("the writer failed")
        })
        .unwrap_err();
        assert!(format!("{err:#}").contains("the writer failed"), "{err:#}");
        assert_eq!(fs::read(&path).unwrap(), b"second");
        let mut names: Vec<String> = fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        assert_eq!(names, ["report.json", "report.json.partial"]);
        assert_eq!(fs::read(dir.join("report.json.partial")).unwrap(), b"mine");
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            // The mode `File::create` gives under this process's umask.
            let plain = dir.join("plain");
            fs::File::create(&plain).unwrap();
            let mode = |p: &Path| fs::metadata(p).unwrap().permissions().mode() & 0o777;
            assert_eq!(mode(&path), mode(&plain));
        }
        let _ = fs::remove_dir_all(&dir);
    }
}
