//! The device a backend name trains on (`train.backend`), and what a run records of it.
//!
//! The GPU backends are cargo features (docs/gpu.md). A wgpu runtime can be initialized once
//! per process, so the first call acquires the adapter (or fails, naming why) and every later
//! call gets the same device or the same error.

use anyhow::Result;
use burn::tensor::Device;

/// The device of a backend name.
pub fn device_of(backend: &str) -> Result<Device> {
    match backend {
        "flex" => Ok(Device::flex()),
        #[cfg(feature = "ndarray")]
        #[allow(deprecated)]
        "ndarray" => Ok(Device::ndarray()),
        #[cfg(not(feature = "ndarray"))]
        "ndarray" => anyhow::bail!(
            "backend \"ndarray\" needs a crossway built with crossway-train's default feature \
             `ndarray` (this build left it out with --no-default-features)"
        ),
        #[cfg(feature = "cuda")]
        "cuda" => Ok(Device::cuda(0)),
        #[cfg(feature = "wgpu-fixed")]
        "wgpu" => wgpu::device(),
        #[cfg(not(feature = "cuda"))]
        "cuda" => anyhow::bail!(
            "backend \"cuda\" needs a crossway built with `cargo build --release --features cuda` \
             (docs/gpu.md: that build downloads an LLVM bundle; `wgpu` runs on NVIDIA GPUs too)"
        ),
        #[cfg(not(feature = "wgpu-fixed"))]
        "wgpu" => anyhow::bail!(
            "backend \"wgpu\" needs a crossway built with `cargo build --release --features wgpu`"
        ),
        other => anyhow::bail!("unknown backend {other:?} (flex, ndarray, cuda or wgpu)"),
    }
}

/// The accelerator behind `backend`, for the run's provenance: `None` on the CPU backends,
/// else the adapter as its driver names it.
pub fn accelerator(backend: &str) -> Option<String> {
    match backend {
        #[cfg(feature = "wgpu-fixed")]
        "wgpu" => wgpu::adapter().ok(),
        #[cfg(feature = "cuda")]
        "cuda" => Some("CUDA device 0".into()),
        _ => None,
    }
}

/// Whether `backend` runs on the CPU (the trainer's own kernels) rather than a GPU.
pub fn is_cpu(backend: &str) -> bool {
    matches!(backend, "flex" | "ndarray")
}

#[cfg(feature = "wgpu-fixed")]
mod wgpu {
    use std::sync::OnceLock;

    use anyhow::Result;
    use burn::tensor::Device;

    /// The runtime's device and a description of its adapter, or why there is none.
    static RUNTIME: OnceLock<Result<(Device, String), String>> = OnceLock::new();

    fn runtime() -> &'static Result<(Device, String), String> {
        RUNTIME.get_or_init(|| {
            let (device, setup) = Device::wgpu_options().init_with_setup().map_err(|e| {
                format!(
                    "backend \"wgpu\": {e}. It needs a Vulkan, Metal or DX12 driver; on Linux \
                     without a GPU, Mesa's software Vulkan driver (Debian: mesa-vulkan-drivers) \
                     provides one (docs/gpu.md)"
                )
            })?;
            let info = setup.adapter.get_info();
            let driver = [info.driver.as_str(), info.driver_info.as_str()]
                .iter()
                .filter(|s| !s.is_empty())
                .copied()
                .collect::<Vec<_>>()
                .join(" ");
            let name = format!(
                "{} ({:?}, {:?}{})",
                info.name,
                info.backend,
                info.device_type,
                if driver.is_empty() {
                    String::new()
                } else {
                    format!(", {driver}")
                }
            );
            Ok((device, name))
        })
    }

    pub fn device() -> Result<Device> {
        match runtime() {
            Ok((device, _)) => Ok(device.clone()),
            Err(e) => Err(anyhow::anyhow!("{e}")),
        }
    }

    pub fn adapter() -> Result<String> {
        match runtime() {
            Ok((_, name)) => Ok(name.clone()),
            Err(e) => Err(anyhow::anyhow!("{e}")),
        }
    }
}
