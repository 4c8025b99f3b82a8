//! Building the firmware around a model file: the facts the host reads from the model, the
//! checks that it fits the part, the embedded files and the nested cargo build.

use std::fs;
use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{anyhow, bail, ensure, Context, Result};
use crossway_core::model_file::{Model, WeightFormat};
use crossway_core::policy::Policy;
use crossway_core::schedule::SchedulerKind;

use crate::elf::{elf_sizes, Sizes};
use crate::inputs::{self, Precision, TestInput};
use crate::parts::{Arch, Part};
use crate::MIN_STACK;

/// What to build.
#[derive(Clone, Debug)]
pub struct BuildOptions {
    pub model: PathBuf,
    /// The instruction set (target triple) to build for; [`Arch::machines`] run it.
    pub arch: Arch,
    pub part: Part,
    pub inputs: usize,
    pub steps: u32,
    pub kind: SchedulerKind,
    /// For an int8 model: the f32 model it was quantized from, run on the host for the
    /// int8-vs-f32 accuracy figure (optional; ignored for an f32 model).
    pub f32_reference: Option<PathBuf>,
    /// Also run a board's boot self-check after the test inputs: the build script runs the
    /// model on the host core on the test observation (`crossway_firmware_protocol::pattern`,
    /// noise seed 0, this sampler) and the firmware must reproduce those bits.
    pub self_check: bool,
    /// Target directory of the firmware build (default: the workspace's `target/firmware`).
    pub target_dir: Option<PathBuf>,
}

impl BuildOptions {
    pub fn new(model: impl Into<PathBuf>) -> Self {
        BuildOptions {
            model: model.into(),
            arch: Arch::default(),
            part: Part::default(),
            inputs: 2,
            steps: 10,
            kind: SchedulerKind::Ddim,
            f32_reference: None,
            self_check: false,
            target_dir: None,
        }
    }
}

/// Elements of the policy's scratch by type: the firmware's three static buffers (i8 and i32
/// are 0 for an f32 model).
pub use crossway_core::policy::ScratchLen;

/// Static facts about the model, computed on the host with the core.
#[derive(Clone, Debug)]
pub struct ModelFacts {
    /// From the model file's `unet_weights`: which policy the firmware runs.
    pub precision: Precision,
    pub file_len: usize,
    pub n_obs: usize,
    pub frame_len: usize,
    pub low_dim_len: usize,
    pub action_len: usize,
    pub cond_len: usize,
    /// `Policy::scratch_len()`.
    pub scratch: ScratchLen,
    /// MACs of one `Policy::encode` (all frames).
    pub encoder_macs: u64,
    /// MACs of one U-Net evaluation.
    pub unet_macs: u64,
    pub description: String,
}

/// A built firmware image and what went into it.
#[derive(Clone, Debug)]
pub struct Firmware {
    pub elf: PathBuf,
    pub options: BuildOptions,
    pub facts: ModelFacts,
    pub test_inputs: Vec<TestInput>,
    pub sizes: Sizes,
}

fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("firmware-sim has a parent")
        .to_path_buf()
}

/// Reads facts from a parsed model.
pub fn model_facts(model: &Model<'_>) -> Result<ModelFacts> {
    let h = model.header();
    let p = Policy::new(model).map_err(|e| anyhow!("{e}"))?;
    let precision = match p.unet().format() {
        WeightFormat::F32 => Precision::F32,
        WeightFormat::Int8 => Precision::Int8,
    };
    let (n_obs, frame_len, cond_len, scratch) =
        (p.n_obs(), p.frame_len(), p.cond_len(), p.scratch_len());
    let enc = h.encoder.as_ref().expect("the policy checked the encoder");
    let frame_macs = enc.image.as_ref().map_or(0, |i| i.macs());
    let description = match &enc.image {
        Some(img) => format!(
            "image {}x{} crop {}, {:?}, {} keypoints, {} features, low_dim {}; U-Net ({}) down_dims {:?}, k {}, horizon {}, action_dim {}",
            img.frame_size, img.frame_size, img.crop_size, img.trunk, img.keypoints,
            img.feature_dim, enc.low_dim, precision.name(), h.unet.down_dims.as_slice(),
            h.unet.kernel_size, h.unet.horizon, h.unet.action_dim
        ),
        None => format!(
            "low_dim {} (no image); U-Net ({}) down_dims {:?}, k {}, horizon {}, action_dim {}",
            enc.low_dim,
            precision.name(),
            h.unet.down_dims.as_slice(),
            h.unet.kernel_size,
            h.unet.horizon,
            h.unet.action_dim
        ),
    };
    Ok(ModelFacts {
        precision,
        file_len: model.file_len(),
        n_obs,
        frame_len,
        low_dim_len: n_obs * enc.low_dim as usize,
        action_len: h.unet.action_len(),
        cond_len,
        scratch,
        encoder_macs: n_obs as u64 * frame_macs,
        unet_macs: h.unet.macs(),
        description,
    })
}

/// Writes `bytes` to `path` unless it already holds them (keeps the mtime, so no rebuild).
fn write_if_changed(path: &Path, bytes: &[u8]) -> Result<()> {
    if fs::read(path).ok().as_deref() == Some(bytes) {
        return Ok(());
    }
    let tmp = path.with_extension(format!("tmp{}", std::process::id()));
    fs::write(&tmp, bytes).with_context(|| format!("writing {}", tmp.display()))?;
    fs::rename(&tmp, path).with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// Checks before linking that the model and the buffers can fit the part at all.
pub fn check_fits(facts: &ModelFacts, inputs_len: usize, part: &Part) -> Result<()> {
    let flash_need = facts.file_len + inputs_len;
    if flash_need > part.flash {
        bail!(
            "the model does not fit the {}: region FLASH is {} bytes ({} KiB), the model file alone \
             is {} bytes and the test inputs {} bytes, before any code (overflow {} bytes); \
             choose a larger --part or a smaller (or int8) model",
            part.name,
            part.flash,
            part.flash / 1024,
            facts.file_len,
            inputs_len,
            flash_need - part.flash
        );
    }
    let ram_need = facts.scratch.bytes()
        + 4 * (facts.action_len + facts.cond_len + facts.low_dim_len)
        + MIN_STACK;
    if ram_need > part.ram {
        bail!(
            "the model does not fit the {}: region RAM is {} bytes ({} KiB, {}), the policy's \
             scratch needs {} bytes plus buffers and {} bytes of stack ({} in all)",
            part.name,
            part.ram,
            part.ram / 1024,
            part.ram_note,
            facts.scratch.bytes(),
            MIN_STACK,
            ram_need
        );
    }
    Ok(())
}

/// Rephrases the linker's "will not fit in region" error.
fn explain_link_error(stderr: &str, facts: &ModelFacts, part: &Part) -> Option<String> {
    let line = stderr
        .lines()
        .find(|l| l.contains("will not fit in region"))?;
    let quoted: Vec<&str> = line.split('\'').collect();
    let section = quoted.get(1).copied().unwrap_or("?");
    let region = quoted.get(3).copied().unwrap_or("?");
    let over = line
        .split("overflowed by ")
        .nth(1)
        .map(|s| s.trim().trim_end_matches(" bytes").to_string())
        .unwrap_or_else(|| "?".into());
    let size = if region == "FLASH" {
        part.flash
    } else {
        part.ram
    };
    Some(format!(
        "the firmware does not fit the {}: section {section} overflowed region {region} \
         ({size} bytes) by {over} bytes (model file {} bytes, scratch {} bytes); choose a larger \
         --part or a smaller model\nlinker: {}",
        part.name,
        facts.file_len,
        facts.scratch.bytes(),
        line.trim()
    ))
}

/// Installs `arch`'s standard library with rustup when it is missing (the firmware's only
/// toolchain requirement beyond a rustup toolchain). Without rustup, the build's own error says
/// what is missing.
pub fn ensure_target(arch: Arch) -> Result<()> {
    ensure_target_triple(arch.target())
}

/// [`ensure_target`] for a target triple.
pub fn ensure_target_triple(target: &str) -> Result<()> {
    let Ok(list) = Command::new("rustup")
        .args(["target", "list", "--installed"])
        .output()
    else {
        return Ok(());
    };
    if String::from_utf8_lossy(&list.stdout)
        .lines()
        .any(|l| l.trim() == target)
    {
        return Ok(());
    }
    eprintln!("installing the {target} target: rustup target add {target}");
    let st = Command::new("rustup")
        .args(["target", "add", target])
        .status()
        .context("running rustup target add")?;
    ensure!(st.success(), "rustup target add {target} failed ({st})");
    Ok(())
}

/// Builds the firmware for `opts`: test inputs, embedded files, nested cargo build, sizes.
pub fn build(opts: &BuildOptions) -> Result<Firmware> {
    let bytes =
        fs::read(&opts.model).with_context(|| format!("reading model {}", opts.model.display()))?;
    let model = Model::parse(&bytes).map_err(|e| anyhow!("{}: {e}", opts.model.display()))?;
    let facts = model_facts(&model)?;
    if let (Precision::Int8, Some(reference)) = (facts.precision, &opts.f32_reference) {
        check_reference(&facts, reference)?;
    }
    let enc = model
        .header()
        .encoder
        .as_ref()
        .ok_or_else(|| anyhow!("{}: the model has no encoder", opts.model.display()))?;
    let test_inputs = inputs::synthetic(
        facts.n_obs,
        facts.frame_len,
        enc.low_dim as usize,
        opts.inputs,
    );
    let blob = inputs::encode(
        facts.precision,
        opts.kind,
        opts.steps,
        facts.n_obs * facts.frame_len,
        facts.low_dim_len,
        &test_inputs,
    )?;
    check_fits(&facts, blob.len(), &opts.part)?;

    let root = workspace_root();
    let target_dir = opts
        .target_dir
        .clone()
        .unwrap_or_else(|| root.join("target").join("firmware"));
    let embed = target_dir.join("embed");
    fs::create_dir_all(&embed).with_context(|| format!("creating {}", embed.display()))?;
    // One build at a time per target directory, across threads and processes (test binaries,
    // two runners): the embedded files and the built ELF have fixed paths there until the ELF
    // is copied to a path named by what went into it. One shared directory keeps the
    // dependencies built once; a new model only relinks the firmware (seconds).
    let lock_path = target_dir.join("build.lock");
    let lock = fs::File::create(&lock_path)
        .with_context(|| format!("creating {}", lock_path.display()))?;
    lock.lock()
        .with_context(|| format!("locking {}", lock_path.display()))?;
    let model_path = embed.join("model.crwy");
    let inputs_path = embed.join("inputs.bin");
    write_if_changed(&model_path, &bytes)?;
    write_if_changed(&inputs_path, &blob)?;

    ensure_target(opts.arch)?;
    // A CPU of its own builds in a directory of its own (its rustflags would invalidate the
    // triple's other build at every switch).
    let arch_dir = match opts.arch.target_cpu() {
        Some(cpu) => target_dir.join(cpu),
        None => target_dir.clone(),
    };
    cargo_build(&root, &arch_dir, [&model_path, &inputs_path], &facts, opts)?;
    let built = arch_dir
        .join(opts.arch.target())
        .join("release")
        .join("crossway-firmware-qemu");
    let key = fnv1a(&[
        &bytes,
        &blob,
        opts.arch.name().as_bytes(),
        &[u8::from(opts.self_check)],
        opts.part.name.as_bytes(),
        &opts.part.flash.to_le_bytes(),
        &opts.part.ram.to_le_bytes(),
    ]);
    let elf = embed.join(format!("firmware-{key:016x}.elf"));
    fs::copy(&built, &elf)
        .with_context(|| format!("copying {} to {}", built.display(), elf.display()))?;
    let sizes = firmware_sizes(&elf, &facts, &opts.part)?;
    Ok(Firmware {
        elf,
        options: opts.clone(),
        facts,
        test_inputs,
        sizes,
    })
}

/// The nested `cargo build` of the QEMU firmware (`firmware/qemu`) for `opts`' architecture
/// and part, embedding the model and the test inputs at `embedded` (its build script sizes the
/// static buffers from the model).
fn cargo_build(
    root: &Path,
    target_dir: &Path,
    embedded: [&Path; 2],
    facts: &ModelFacts,
    opts: &BuildOptions,
) -> Result<()> {
    let [model_path, inputs_path] = embedded;
    let (target, part) = (opts.arch.target(), &opts.part);
    let kind = match opts.kind {
        SchedulerKind::Ddim => "ddim",
        SchedulerKind::Ddpm => "ddpm",
    };
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let mut cmd = Command::new(cargo);
    cmd.current_dir(root.join("firmware").join("qemu"))
        .args(["build", "--release", "--target", target, "--target-dir"])
        .arg(target_dir);
    if opts.self_check {
        cmd.args(["--features", "self-check"]);
    }
    clear_outer_cargo_env(&mut cmd);
    if let Some(cpu) = opts.arch.target_cpu() {
        // Overrides firmware/.cargo/config.toml's rustflags for the triple.
        cmd.env("CARGO_ENCODED_RUSTFLAGS", format!("-Ctarget-cpu={cpu}"));
    }
    cmd.env("CROSSWAY_FW_MODEL", model_path)
        .env("CROSSWAY_FW_INPUTS", inputs_path)
        .env("CROSSWAY_FW_SAMPLER", format!("{kind}:{}", opts.steps))
        .env("CROSSWAY_FW_PART", part.name)
        .env("CROSSWAY_FW_FLASH", part.flash.to_string())
        .env("CROSSWAY_FW_RAM", part.ram.to_string());
    let output = cmd
        .output()
        .context("running cargo to build the firmware")?;
    if !output.status.success() {
        let stderr = String::from_utf8_lossy(&output.stderr);
        if let Some(msg) = explain_link_error(&stderr, facts, part) {
            bail!(msg);
        }
        if stderr.contains("may not be installed") || stderr.contains("can't find crate for `core`")
        {
            bail!("the {target} target is missing: rustup target add {target}\n{stderr}");
        }
        bail!("building the firmware failed:\n{stderr}");
    }
    Ok(())
}

/// Removes the outer cargo's environment (target dir, flags, jobserver) from a nested cargo
/// command, so that the firmware builds as it would on its own.
pub(crate) fn clear_outer_cargo_env(cmd: &mut Command) {
    for (k, _) in std::env::vars_os() {
        let k = k.to_string_lossy().to_string();
        if (k.starts_with("CARGO_") && k != "CARGO_HOME")
            || matches!(
                k.as_str(),
                "RUSTFLAGS" | "RUSTDOCFLAGS" | "RUSTC" | "MAKEFLAGS" | "MFLAGS" | "DEBUG"
            )
        {
            cmd.env_remove(&k);
        }
    }
}

/// The ELF's sizes with the scratch buffers `facts` asks for, refused when the statics leave
/// less than [`MIN_STACK`] of the part's RAM.
fn firmware_sizes(elf: &Path, facts: &ModelFacts, part: &Part) -> Result<Sizes> {
    let mut sizes = elf_sizes(elf)?;
    sizes.scratch_f32 = 4 * facts.scratch.f32 as u64;
    sizes.scratch_i8 = facts.scratch.i8 as u64;
    sizes.scratch_i32 = 4 * facts.scratch.i32 as u64;
    sizes.scratch = facts.scratch.bytes() as u64;
    let stack = part.ram as u64 - sizes.static_ram();
    if stack < MIN_STACK as u64 {
        bail!(
            "the firmware does not fit the {}: region RAM ({} bytes) leaves {stack} bytes of stack \
             after {} bytes of statics (scratch {} bytes); at least {MIN_STACK} needed",
            part.name,
            part.ram,
            sizes.static_ram(),
            sizes.scratch
        );
    }
    Ok(sizes)
}

/// Checks that `reference` is an f32 model with the int8 model's shapes (the model it was
/// quantized from, or one like it).
fn check_reference(facts: &ModelFacts, reference: &Path) -> Result<()> {
    let bytes = fs::read(reference)
        .with_context(|| format!("reading the f32 model {}", reference.display()))?;
    let model = Model::parse(&bytes).map_err(|e| anyhow!("{}: {e}", reference.display()))?;
    let r = model_facts(&model).with_context(|| reference.display().to_string())?;
    if r.precision != Precision::F32 {
        bail!(
            "--f32-model {}: not an f32 model (its U-Net weights are {})",
            reference.display(),
            r.precision.name()
        );
    }
    let shape = |f: &ModelFacts| {
        (
            f.n_obs,
            f.frame_len,
            f.low_dim_len,
            f.action_len,
            f.cond_len,
        )
    };
    if shape(&r) != shape(facts) {
        bail!(
            "--f32-model {}: (n_obs, frame bytes, low-dim, action, condition) lengths {:?} differ \
             from the int8 model's {:?}",
            reference.display(),
            shape(&r),
            shape(facts)
        );
    }
    Ok(())
}

/// FNV-1a (64-bit) over the concatenation of `parts`.
fn fnv1a(parts: &[&[u8]]) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    for p in parts {
        for &b in *p {
            h = (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    h
}
