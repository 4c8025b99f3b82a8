//! What a run's numbers depend on, recorded in its `provenance.json` by every invocation of
//! `crossway train` (docs/reproducibility.md): the same configuration, seed and data give the
//! same bytes on one host for any thread count, and these fields say what "one host" means.

use std::path::Path;

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

/// One invocation of `crossway train` on a run.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Invocation {
    /// The step it started from (0 for a new run, the checkpoint's for a resumed one).
    pub from_step: usize,
    /// Seconds since the Unix epoch when it started.
    pub started_unix_s: u64,
    /// `crossway`'s version and the commit it was built from (`-dirty`: with local changes).
    pub crossway: String,
    pub commit: String,
    /// Versions of the crates that do the arithmetic, from the build's `Cargo.lock`.
    pub computing_crates: Vec<String>,
    /// The processor, as the operating system names it.
    pub cpu: String,
    /// The vector instructions the kernels chose at run time (they decide the bits).
    pub simd: Simd,
    /// rayon's threads (`RAYON_NUM_THREADS`, else one per core); the bytes do not depend on it.
    pub threads: usize,
    /// The GPU the step ran on (`train.backend = "wgpu"` or `"cuda"`), as its driver names it;
    /// absent on the CPU backends.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub accelerator: Option<String>,
    pub os: String,
    pub arch: String,
}

/// Vector extensions chosen at run time.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Simd {
    /// gemm's micro-kernels (every matrix product).
    pub gemm: String,
    /// The trainer's own kernels (GroupNorm, sums); the same bits on every level.
    pub trainer_kernels: String,
}

/// The run's invocations, oldest first.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct Provenance {
    pub invocations: Vec<Invocation>,
}

impl Simd {
    pub fn detect() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            let (avx512, fma) = (
                std::arch::is_x86_feature_detected!("avx512f"),
                std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma"),
            );
            // gemm is built with its AVX-512 kernels (the workspace's `x86-v4` feature).
            let level = if avx512 {
                "avx512f"
            } else if fma {
                "avx2+fma"
            } else {
                "x86-64 baseline (sse2)"
            };
            Simd {
                gemm: level.into(),
                trainer_kernels: level.into(),
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            let level = format!("{} default", std::env::consts::ARCH);
            Simd {
                gemm: level.clone(),
                trainer_kernels: level,
            }
        }
    }
}

/// The processor's name, family, model and stepping, from `/proc/cpuinfo` where there is one
/// (virtual machines often name only the vendor's line: the numbers tell the generation).
pub fn cpu_name() -> String {
    let info = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let field = |key: &str| {
        info.lines()
            .take_while(|l| !l.trim().is_empty()) // the first processor only
            .filter_map(|l| l.split_once(':'))
            .find(|(k, _)| k.trim() == key)
            .map(|(_, v)| v.trim().to_string())
    };
    match field("model name") {
        Some(name) => {
            let numbers: Vec<String> = ["cpu family", "model", "stepping"]
                .iter()
                .filter_map(|k| field(k).map(|v| format!("{} {v}", k.trim_start_matches("cpu "))))
                .collect();
            if numbers.is_empty() {
                name
            } else {
                format!("{name} ({})", numbers.join(", "))
            }
        }
        None => format!("unknown {} processor", std::env::consts::ARCH),
    }
}

impl Invocation {
    /// This process, training on `backend` from `from_step`.
    pub fn now(from_step: usize, backend: &str) -> Self {
        Invocation {
            from_step,
            started_unix_s: std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_secs()),
            crossway: env!("CARGO_PKG_VERSION").into(),
            commit: env!("CROSSWAY_COMMIT").into(),
            computing_crates: env!("CROSSWAY_COMPUTING_CRATES")
                .split(',')
                .filter(|s| !s.is_empty())
                .map(String::from)
                .collect(),
            cpu: cpu_name(),
            simd: Simd::detect(),
            threads: rayon::current_num_threads(),
            accelerator: super::device::accelerator(backend),
            os: std::env::consts::OS.into(),
            arch: std::env::consts::ARCH.into(),
        }
    }
}

/// Adds `inv` to `path` (created if missing), written atomically.
pub fn record(path: &Path, inv: Invocation) -> Result<()> {
    let mut p = match std::fs::read(path) {
        Ok(bytes) => serde_json::from_slice::<Provenance>(&bytes)
            .with_context(|| format!("{}: invalid provenance", path.display()))?,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Provenance::default(),
        Err(e) => return Err(e).with_context(|| format!("reading {}", path.display())),
    };
    p.invocations.push(inv);
    crossway_host_common::files::write_atomic(path, &serde_json::to_vec_pretty(&p)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_the_build_and_the_host() {
        let inv = Invocation::now(0, "flex");
        assert!(!inv.commit.is_empty());
        assert!(
            inv.computing_crates.iter().any(|c| c.starts_with("burn="))
                && inv.computing_crates.iter().any(|c| c.starts_with("gemm=")),
            "{:?}",
            inv.computing_crates
        );
        assert!(inv.threads >= 1);
        assert!(!inv.cpu.is_empty());
    }

    #[test]
    fn appends_one_invocation_each_call() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("provenance.json");
        record(&path, Invocation::now(0, "flex")).unwrap();
        record(&path, Invocation::now(20, "flex")).unwrap();
        let p: Provenance = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
        assert_eq!(
            p.invocations
                .iter()
                .map(|i| i.from_step)
                .collect::<Vec<_>>(),
            [0, 20]
        );
        std::fs::write(&path, b"{not json").unwrap();
        let err = record(&path, Invocation::now(40, "flex")).unwrap_err();
        assert!(format!("{err:#}").contains("provenance.json: invalid provenance"));
    }
}
