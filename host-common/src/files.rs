//! Files on the host: atomic writes (a reader never sees half a file), the checks that keep
//! a user's files from being replaced, and model files read and parsed with their path in
//! every error.

use std::fs;
use std::io::Write;
use std::path::Path;

use anyhow::{Context, Result};
use crossway_core::model_file::Model;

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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn atomic_writes_replace_whole_files_and_leave_nothing_else() {
        // Removed when the guard drops, pass or panic.
        let scratch = tempfile::Builder::new()
            .prefix("crossway-atomic-")
            .tempdir()
            .unwrap();
        let dir = scratch.path();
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
        let mut names: Vec<String> = fs::read_dir(dir)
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
    }
}
