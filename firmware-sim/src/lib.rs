//! `crossway-firmware-sim`: builds the Cortex-M firmware in `firmware/` around a model file and
//! test inputs, runs it under `qemu-system-arm` (`-icount shift=0`, semihosting), runs the same
//! inputs through the host core, and reports parity, instructions and memory.
//!
//! Both model formats run the core's `Policy`: an f32 model with parity with the host within
//! [`PARITY_BOUND`], an int8 one (`unet_weights = Int8`) bit for bit with the host's `Policy`
//! (given the f32 model it was quantized from, the int8-vs-f32 action error is reported too).
//!
//! Instruction counts come from QEMU's icount (one instruction = 1 ns of virtual time; the mps2
//! SysTick counts the 25 MHz core clock, one tick per 40 instructions): they are instructions
//! retired, not cycles. Milliseconds are an estimate at a stated clock and CPI.

pub mod inputs;
pub mod parts;

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::fs;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, ensure, Context, Result};
use crossway_core::config::{EncoderConfig, PolicyConfig, ScheduleConfig, UnetConfig};
use crossway_core::model_file::{self, Configs, Model, TensorData, WeightFormat};
use crossway_core::params::{for_each_model_tensor, Layer, Param};
use crossway_core::policy::{Observation, Policy, Scratch};
use crossway_core::rng::GaussianRng;
use crossway_core::sampler::SamplerConfig;
use crossway_core::schedule::SchedulerKind;
use object::{Object, ObjectSection, ObjectSymbol};

pub use inputs::{Precision, TestInput};
pub use parts::{Machine, Part};

/// The f32 parity bound between firmware and host outputs (the int8 path must be bit-identical).
pub const PARITY_BOUND: f32 = 1e-5;
/// The firmware's target triple.
pub const TARGET: &str = "thumbv7em-none-eabihf";
/// Stack the firmware must have left after its statics.
pub const MIN_STACK: usize = 8 * 1024;

/// What to build.
#[derive(Clone, Debug)]
pub struct BuildOptions {
    pub model: PathBuf,
    pub part: Part,
    pub inputs: usize,
    pub steps: u32,
    pub kind: SchedulerKind,
    /// For an int8 model: the f32 model it was quantized from, run on the host for the
    /// int8-vs-f32 accuracy figure (optional; ignored for an f32 model).
    pub f32_reference: Option<PathBuf>,
    /// Target directory of the firmware build (default: the workspace's `target/firmware`).
    pub target_dir: Option<PathBuf>,
}

impl BuildOptions {
    pub fn new(model: impl Into<PathBuf>) -> Self {
        BuildOptions {
            model: model.into(),
            part: Part::default(),
            inputs: 2,
            steps: 10,
            kind: SchedulerKind::Ddim,
            f32_reference: None,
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

/// Section sizes of the ELF (bytes).
#[derive(Clone, Debug, Default)]
pub struct Sizes {
    /// Everything stored in flash: vector table, .text, .rodata, .data's load image.
    pub flash_total: u64,
    pub model: u64,
    pub test_inputs: u64,
    pub data: u64,
    pub bss: u64,
    /// Bytes of the three scratch buffers (f32, i8, i32) and their sum.
    pub scratch_f32: u64,
    pub scratch_i8: u64,
    pub scratch_i32: u64,
    pub scratch: u64,
    pub sections: BTreeMap<String, u64>,
}

impl Sizes {
    /// Flash for code and constants, without the model and the test inputs.
    pub fn flash_code(&self) -> u64 {
        self.flash_total - self.model - self.test_inputs
    }
    /// Static RAM: .data + .bss (+ .uninit).
    pub fn static_ram(&self) -> u64 {
        self.data + self.bss
    }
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

/// Installs the [`TARGET`] standard library with rustup when it is missing (the firmware's
/// only toolchain requirement beyond a rustup toolchain). Without rustup, the build's own
/// error says what is missing.
pub fn ensure_target() -> Result<()> {
    let Ok(list) = Command::new("rustup")
        .args(["target", "list", "--installed"])
        .output()
    else {
        return Ok(());
    };
    if String::from_utf8_lossy(&list.stdout)
        .lines()
        .any(|l| l.trim() == TARGET)
    {
        return Ok(());
    }
    eprintln!("installing the {TARGET} target: rustup target add {TARGET}");
    let st = Command::new("rustup")
        .args(["target", "add", TARGET])
        .status()
        .context("running rustup target add")?;
    ensure!(st.success(), "rustup target add {TARGET} failed ({st})");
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
        .expect("checked by model_facts");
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

    // One build at a time in this process (the embedded files and the ELF have fixed paths);
    // each result is copied to a path named by what went into it.
    static BUILD_LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _guard = BUILD_LOCK.lock().unwrap_or_else(|e| e.into_inner());
    let root = workspace_root();
    let target_dir = opts
        .target_dir
        .clone()
        .unwrap_or_else(|| root.join("target").join("firmware"));
    let embed = target_dir.join("embed");
    fs::create_dir_all(&embed).with_context(|| format!("creating {}", embed.display()))?;
    let model_path = embed.join("model.crwy");
    let inputs_path = embed.join("inputs.bin");
    write_if_changed(&model_path, &bytes)?;
    write_if_changed(&inputs_path, &blob)?;

    ensure_target()?;
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let mut cmd = Command::new(cargo);
    cmd.current_dir(root.join("firmware-sim").join("firmware"))
        .args(["build", "--release", "--target", TARGET, "--target-dir"])
        .arg(&target_dir);
    // The outer cargo's environment (target dir, flags, jobserver) must not leak in.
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
    cmd.env("CROSSWAY_FW_MODEL", &model_path)
        .env("CROSSWAY_FW_INPUTS", &inputs_path)
        .env("CROSSWAY_FW_SCRATCH_LEN", facts.scratch.f32.to_string())
        .env("CROSSWAY_FW_SCRATCH_I8_LEN", facts.scratch.i8.to_string())
        .env("CROSSWAY_FW_SCRATCH_I32_LEN", facts.scratch.i32.to_string())
        .env("CROSSWAY_FW_ACTION_LEN", facts.action_len.to_string())
        .env("CROSSWAY_FW_COND_LEN", facts.cond_len.to_string())
        .env("CROSSWAY_FW_LOW_DIM_LEN", facts.low_dim_len.to_string())
        .env("CROSSWAY_FW_PART", opts.part.name)
        .env("CROSSWAY_FW_FLASH", opts.part.flash.to_string())
        .env("CROSSWAY_FW_RAM", opts.part.ram.to_string());
    let output = cmd
        .output()
        .context("running cargo to build the firmware")?;
    if !output.status.success() {
        let stderr = String::from_utf8_lossy(&output.stderr);
        if let Some(msg) = explain_link_error(&stderr, &facts, &opts.part) {
            bail!(msg);
        }
        if stderr.contains("may not be installed") || stderr.contains("can't find crate for `core`")
        {
            bail!("the {TARGET} target is missing: rustup target add {TARGET}\n{stderr}");
        }
        bail!("building the firmware failed:\n{stderr}");
    }
    let built = target_dir
        .join(TARGET)
        .join("release")
        .join("crossway-firmware");
    let key = fnv1a(&[
        &bytes,
        &blob,
        opts.part.name.as_bytes(),
        &opts.part.flash.to_le_bytes(),
        &opts.part.ram.to_le_bytes(),
    ]);
    let elf = embed.join(format!("firmware-{key:016x}.elf"));
    fs::copy(&built, &elf)
        .with_context(|| format!("copying {} to {}", built.display(), elf.display()))?;
    let mut sizes = elf_sizes(&elf)?;
    sizes.scratch_f32 = 4 * facts.scratch.f32 as u64;
    sizes.scratch_i8 = facts.scratch.i8 as u64;
    sizes.scratch_i32 = 4 * facts.scratch.i32 as u64;
    sizes.scratch = facts.scratch.bytes() as u64;
    let stack = opts.part.ram as u64 - sizes.static_ram();
    if stack < MIN_STACK as u64 {
        bail!(
            "the firmware does not fit the {}: region RAM ({} bytes) leaves {stack} bytes of stack \
             after {} bytes of statics (scratch {} bytes); at least {MIN_STACK} needed",
            opts.part.name,
            opts.part.ram,
            sizes.static_ram(),
            sizes.scratch
        );
    }
    Ok(Firmware {
        elf,
        options: opts.clone(),
        facts,
        test_inputs,
        sizes,
    })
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

/// Section and symbol sizes of the firmware ELF.
pub fn elf_sizes(path: &Path) -> Result<Sizes> {
    let data = fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let file =
        object::File::parse(&*data).with_context(|| format!("parsing {}", path.display()))?;
    let mut s = Sizes::default();
    for sec in file.sections() {
        let name = sec.name().unwrap_or("").to_string();
        let flags = match sec.flags() {
            object::SectionFlags::Elf { sh_flags } => sh_flags,
            _ => 0,
        };
        if flags & u64::from(object::elf::SHF_ALLOC) == 0 || sec.size() == 0 {
            continue;
        }
        let size = sec.size();
        let in_ram = sec.address() >= 0x2000_0000;
        let has_bits = !matches!(sec.kind(), object::SectionKind::UninitializedData);
        if in_ram {
            if has_bits {
                s.data += size;
                s.flash_total += size; // its load image
            } else {
                s.bss += size;
            }
        } else {
            s.flash_total += size;
        }
        *s.sections.entry(name).or_default() += size;
    }
    for sym in file.symbols() {
        match sym.name().unwrap_or("") {
            "CROSSWAY_MODEL" => s.model = sym.size(),
            "CROSSWAY_INPUTS" => s.test_inputs = sym.size(),
            _ => {}
        }
    }
    Ok(s)
}

/// One input's measurements, in SysTick ticks.
#[derive(Clone, Debug, Default)]
pub struct InputTicks {
    /// One encoder call (`Policy::encode`) timed on its own; a firmware
    /// without it (none now) has the encoder derived from `step0`.
    pub encode: Option<u64>,
    pub act: u64,
    pub step0: u64,
    pub steps_rest: u64,
    pub steps_rest_n: u64,
}

/// One operation class of the int8 firmware's profile (`crossway_core::profile::Op`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct OpTicks {
    /// `encoder` (all frames of one observation) or `unet` (one forward).
    pub part: String,
    /// The class's name (`Op::name`).
    pub op: String,
    pub ticks: u64,
    pub macs: u64,
    pub calls: u64,
}

/// The int8 firmware's per-operation profile.
#[derive(Clone, Debug, Default)]
pub struct Profile {
    /// Ticks of the profiled encoder call (all frames) and of one U-Net forward.
    pub encoder_total: u64,
    pub unet_total: u64,
    pub ops: Vec<OpTicks>,
}

/// What one firmware run printed.
#[derive(Clone, Debug, Default)]
pub struct FirmwareOutput {
    pub calib_instructions: u64,
    pub calib_ticks: u64,
    pub ticks: Vec<InputTicks>,
    /// The int8 firmware's per-operation profile (`None` for f32).
    pub profile: Option<Profile>,
    /// Random cases on which the firmware checked the core's Arm DSP assembly against its
    /// portable twin at boot (it stops with a `PANIC` line on a difference).
    pub dsp_selftest: Option<u64>,
    pub outputs: Vec<Vec<f32>>,
    pub stack_used: u64,
    pub stack_total: u64,
    pub raw: String,
}

/// Parses the firmware's semihosting output (`crossway_firmware_protocol::output`): its
/// first protocol line must name this runner's protocol version.
pub fn parse_output(raw: &str) -> Result<FirmwareOutput> {
    use crossway_firmware_protocol::output::{self, Line};
    let mut o = FirmwareOutput {
        raw: raw.to_string(),
        ..Default::default()
    };
    let (mut version, mut done) = (None, false);
    for text in raw.lines() {
        let line = Line::parse(text).map_err(|e| anyhow!("{e}"))?;
        if version.is_none()
            && !matches!(line, Line::Banner { .. } | Line::Other(_) | Line::Panic(_))
        {
            bail!(
                "the firmware's output does not start with its {} line: {text:?}\n--- output ---\n{raw}",
                output::BANNER
            );
        }
        match line {
            Line::Banner { version: v, .. } => {
                ensure!(
                    v == output::VERSION,
                    "the firmware speaks output protocol {v}, this runner reads {}: rebuild \
                     both from one checkout",
                    output::VERSION
                );
                version = Some(v);
            }
            Line::Panic(_) => bail!("the firmware panicked: {text}\n--- output ---\n{raw}"),
            Line::Calib {
                loop_instructions,
                ticks,
            } => {
                o.calib_instructions = loop_instructions;
                o.calib_ticks = ticks;
            }
            Line::Meas(m) => o.ticks.push(InputTicks {
                encode: m.encode,
                act: m.act,
                step0: m.step0,
                steps_rest: m.steps_rest,
                steps_rest_n: m.steps_rest_n,
            }),
            Line::Out { values, .. } => {
                let vals = values
                    .collect::<Result<Vec<_>, _>>()
                    .map_err(|e| anyhow!("{e}"))?;
                o.outputs.push(vals);
            }
            Line::Selftest { cases } => o.dsp_selftest = Some(cases),
            Line::Prof { part, total } => {
                let p = o.profile.get_or_insert_with(Profile::default);
                match part {
                    "encoder" => p.encoder_total = total,
                    "unet" => p.unet_total = total,
                    _ => bail!("unknown profile part in firmware line {text:?}"),
                }
            }
            Line::Op(op) => o
                .profile
                .get_or_insert_with(Profile::default)
                .ops
                .push(OpTicks {
                    part: op.part.to_string(),
                    op: op.op.to_string(),
                    ticks: op.ticks,
                    macs: op.macs,
                    calls: op.calls,
                }),
            Line::Mem {
                stack_used,
                stack_total,
            } => {
                o.stack_used = stack_used;
                o.stack_total = stack_total;
            }
            Line::Done => done = true,
            Line::Other(_) => {}
        }
    }
    if !done {
        bail!("the firmware did not finish (no \"done\" line)\n--- output ---\n{raw}");
    }
    Ok(o)
}

/// Runs `elf` on `machine` under QEMU with a wall-clock `timeout`.
pub fn run_qemu(elf: &Path, machine: Machine, timeout: Duration) -> Result<String> {
    let mut child = Command::new("qemu-system-arm")
        .args(["-machine", machine.name()])
        .args(["-nographic", "-monitor", "none", "-serial", "null"])
        .args(["-icount", "shift=0"])
        .args(["-semihosting-config", "enable=on,target=native"])
        .arg("-kernel")
        .arg(elf)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| {
            if e.kind() == std::io::ErrorKind::NotFound {
                anyhow!(
                    "qemu-system-arm not found: install it (Debian/Ubuntu: \
                     apt-get install -y qemu-system-arm)"
                )
            } else {
                anyhow!("starting qemu-system-arm: {e}")
            }
        })?;
    let mut stdout = child.stdout.take().unwrap();
    let mut stderr = child.stderr.take().unwrap();
    let out_t = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = stdout.read_to_string(&mut s);
        s
    });
    let err_t = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = stderr.read_to_string(&mut s);
        s
    });
    let start = Instant::now();
    let status = loop {
        if let Some(st) = child.try_wait()? {
            break Some(st);
        }
        if start.elapsed() > timeout {
            let _ = child.kill();
            let _ = child.wait();
            break None;
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let out = out_t.join().unwrap_or_default();
    let err = err_t.join().unwrap_or_default();
    match status {
        None => bail!(
            "the firmware did not finish within {} s on {}\n--- output ---\n{out}{err}",
            timeout.as_secs(),
            machine.name()
        ),
        Some(st) if !st.success() => bail!(
            "qemu-system-arm exited with {st} on {} (firmware failure)\n--- output ---\n{out}{err}",
            machine.name()
        ),
        Some(_) => Ok(out),
    }
}

/// Runs the same inputs through the host core's `Policy` (the same code and integer arithmetic
/// as the firmware).
pub fn host_outputs(fw: &Firmware) -> Result<Vec<Vec<f32>>> {
    host_policy_outputs(&fw.options.model, fw)
}

/// The host core's actions for the firmware's inputs and seeds, from the model at `path`.
fn host_policy_outputs(path: &Path, fw: &Firmware) -> Result<Vec<Vec<f32>>> {
    let bytes = fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let model = Model::parse(&bytes).map_err(|e| anyhow!("{}: {e}", path.display()))?;
    let sampler = SamplerConfig {
        kind: fw.options.kind,
        steps: fw.options.steps,
    };
    fn obs(inp: &TestInput) -> Observation<'_> {
        Observation {
            frames: &inp.frames,
            low_dim: &inp.low_dim,
        }
    }
    let n = fw.facts.action_len;
    let policy = Policy::new(&model).map_err(|e| anyhow!("{e}"))?;
    let need = policy.scratch_len();
    let (mut f, mut q, mut acc) = (
        vec![0f32; need.f32],
        vec![0i8; need.i8],
        vec![0i32; need.i32],
    );
    fw.test_inputs
        .iter()
        .map(|inp| {
            let mut actions = vec![0.0; n];
            let scratch = Scratch {
                f32: &mut f,
                i8: &mut q,
                i32: &mut acc,
            };
            policy
                .act(
                    &obs(inp),
                    sampler,
                    &mut GaussianRng::new(inp.seed),
                    &mut (),
                    &mut actions,
                    scratch,
                )
                .map_err(|e| anyhow!("host policy: {e}"))?;
            Ok(actions)
        })
        .collect()
}

/// The int8 policy's error against the f32 policy on the same inputs and noise, in normalized
/// action units (the model's action normalizer applied to both).
#[derive(Clone, Debug)]
pub struct Accuracy {
    /// The f32 model (run on the host).
    pub reference: PathBuf,
    pub values: usize,
    pub max_abs: f32,
    pub mean_abs: f64,
}

/// Compares the int8 firmware's `outputs` with the host f32 policy of `reference`.
pub fn int8_accuracy(fw: &Firmware, outputs: &[Vec<f32>], reference: &Path) -> Result<Accuracy> {
    let f32_out = host_policy_outputs(reference, fw)?;
    let bytes = fs::read(&fw.options.model)?;
    let model = Model::parse(&bytes).map_err(|e| anyhow!("{e}"))?;
    let norm = model.action_normalizer();
    let mut err = crossway_host_common::compare::AbsError::default();
    for (q, f) in outputs.iter().zip(&f32_out) {
        let (mut q, mut f) = (q.clone(), f.clone());
        norm.normalize(&mut q);
        norm.normalize(&mut f);
        err.add(&q, &f);
    }
    Ok(Accuracy {
        reference: reference.to_path_buf(),
        values: err.values,
        max_abs: err.max_abs,
        mean_abs: err.mean_abs(),
    })
}

/// A firmware run with its host comparison and derived figures.
#[derive(Clone, Debug)]
pub struct Report {
    pub machine: Machine,
    pub firmware: Firmware,
    pub output: FirmwareOutput,
    /// Firmware vs the host core of the same precision.
    pub max_abs_diff: f32,
    pub bit_identical: bool,
    /// int8 vs f32 (an int8 model with [`BuildOptions::f32_reference`]).
    pub accuracy: Option<Accuracy>,
    pub clock_mhz: f64,
    pub cpi: f64,
}

impl Report {
    pub fn precision(&self) -> Precision {
        self.firmware.facts.precision
    }

    /// f32: within [`PARITY_BOUND`]; int8: bit-identical (the same integer arithmetic).
    pub fn parity_ok(&self) -> bool {
        match self.precision() {
            Precision::F32 => self.max_abs_diff <= PARITY_BOUND && self.max_abs_diff.is_finite(),
            Precision::Int8 => self.bit_identical,
        }
    }

    /// Instructions per SysTick tick, measured by the calibration loop (the conversion uses the
    /// nominal 40; [`run`] fails when the measurement is more than 1% off).
    pub fn instructions_per_tick(&self) -> f64 {
        self.output.calib_instructions as f64 / self.output.calib_ticks.max(1) as f64
    }

    /// Mean over inputs of `f` (ticks), in instructions.
    fn mean(&self, f: impl Fn(&InputTicks) -> f64) -> f64 {
        let t = &self.output.ticks;
        t.iter().map(f).sum::<f64>() / t.len().max(1) as f64
            * Machine::NOMINAL_INSTRUCTIONS_PER_TICK
    }

    /// Ticks of one U-Net step of input `t`: the mean observer interval after the first step.
    fn step_ticks(t: &InputTicks) -> f64 {
        if t.steps_rest_n > 0 {
            t.steps_rest as f64 / t.steps_rest_n as f64
        } else {
            // One step: act minus the encoder.
            t.act.saturating_sub(t.encode.unwrap_or(0)) as f64
        }
    }

    /// Ticks of the encoder of input `t`: measured on its own, or (a `meas` line without
    /// `encode=`) the first observer interval (encoder, initial noise, first step) minus one
    /// later step.
    fn encoder_ticks(t: &InputTicks) -> f64 {
        match t.encode {
            Some(e) => e as f64,
            None => t.step0 as f64 - Self::step_ticks(t),
        }
    }

    /// Whether the encoder figure is derived (`step0` minus one step) rather than timed alone.
    pub fn encoder_derived(&self) -> bool {
        self.output.ticks.iter().any(|t| t.encode.is_none())
    }

    /// Mean instructions per encoder call (all frames).
    pub fn encoder_instructions(&self) -> f64 {
        self.mean(Self::encoder_ticks)
    }
    /// Mean instructions per U-Net step: the observer's intervals after the first step (U-Net
    /// forward, step embedding and the scheduler update); with one step, act minus encode.
    pub fn unet_step_instructions(&self) -> f64 {
        self.mean(Self::step_ticks)
    }
    /// Mean instructions of the first observer interval minus one later step: the derived
    /// encoder figure (a check against the timed one).
    pub fn encoder_instructions_derived(&self) -> f64 {
        self.mean(|t| t.step0 as f64 - Self::step_ticks(t))
    }
    /// Mean instructions per action chunk (one `act`).
    pub fn chunk_instructions(&self) -> f64 {
        self.mean(|t| t.act as f64)
    }
    pub fn chunk_macs(&self) -> u64 {
        let f = &self.firmware.facts;
        f.encoder_macs + u64::from(self.firmware.options.steps) * f.unet_macs
    }
    /// Milliseconds `instructions` take at the report's clock and cycles per instruction.
    pub fn est_ms(&self, instructions: f64) -> f64 {
        instructions * self.cpi / (self.clock_mhz * 1e3)
    }

    /// Rows of the per-operation table: `(part, op, instructions, MACs, calls)`, per one
    /// encoder call (all frames), per U-Net forward, and per action chunk (the encoder once,
    /// the forward `steps` times), each part ending with its unattributed remainder
    /// (`other`: graph glue, the f32 step embedding, scratch splits).
    pub fn op_rows(&self) -> Vec<(String, String, f64, u64, u64)> {
        let Some(p) = &self.output.profile else {
            return Vec::new();
        };
        let ipt = Machine::NOMINAL_INSTRUCTIONS_PER_TICK;
        let steps = u64::from(self.firmware.options.steps);
        let mut rows = Vec::new();
        for (part, total) in [("encoder", p.encoder_total), ("unet", p.unet_total)] {
            let ops: Vec<&OpTicks> = p.ops.iter().filter(|o| o.part == part).collect();
            for o in &ops {
                let label = if part == "unet" {
                    "U-Net step"
                } else {
                    "encoder"
                };
                rows.push((
                    label.to_string(),
                    o.op.clone(),
                    o.ticks as f64 * ipt,
                    o.macs,
                    o.calls,
                ));
            }
            let attributed: u64 = ops.iter().map(|o| o.ticks).sum();
            let label = if part == "unet" {
                "U-Net step"
            } else {
                "encoder"
            };
            rows.push((
                label.to_string(),
                "other".to_string(),
                total.saturating_sub(attributed) as f64 * ipt,
                0,
                0,
            ));
        }
        // Per chunk: the encoder's classes once plus the forward's `steps` times, by class.
        let mut chunk: Vec<(String, f64, u64, u64)> = Vec::new();
        for (part, op, ins, macs, calls) in &rows {
            let k = if part == "U-Net step" { steps } else { 1 };
            match chunk.iter_mut().find(|c| &c.0 == op) {
                Some(c) => {
                    c.1 += ins * k as f64;
                    c.2 += macs * k;
                    c.3 += calls * k;
                }
                None => chunk.push((op.clone(), ins * k as f64, macs * k, calls * k)),
            }
        }
        rows.extend(
            chunk
                .into_iter()
                .map(|(op, ins, macs, calls)| ("action chunk".to_string(), op, ins, macs, calls)),
        );
        rows
    }

    /// The per-operation table (int8), beside the ideal of one SMLAD per two MACs.
    pub fn op_table(&self) -> String {
        let mut t = String::new();
        let rows = self.op_rows();
        if rows.is_empty() {
            return t;
        }
        let _ = writeln!(
            t,
            "| part | operation | instructions | MACs | instructions / MAC (ideal 0.5) | calls |"
        );
        let _ = writeln!(t, "|---|---|---:|---:|---:|---:|");
        for (part, op, ins, macs, calls) in rows {
            let per_mac = if macs > 0 {
                format!("{:.2}", ins / macs as f64)
            } else {
                "-".to_string()
            };
            let _ = writeln!(
                t,
                "| {part} | {op} | {ins:.0} | {macs} | {per_mac} | {calls} |"
            );
        }
        t
    }

    /// The human-readable report.
    pub fn table(&self) -> String {
        let fw = &self.firmware;
        let (f, o, s) = (&fw.facts, &fw.options, &fw.sizes);
        let p = f.precision;
        let mut t = String::new();
        let kind = match o.kind {
            SchedulerKind::Ddim => "DDIM",
            SchedulerKind::Ddpm => "DDPM",
        };
        let _ = writeln!(
            t,
            "model    {} ({} bytes, {}): {}",
            o.model.display(),
            f.file_len,
            match p {
                Precision::F32 => "f32",
                Precision::Int8 => "int8: unet_weights = Int8",
            },
            f.description
        );
        let _ = writeln!(
            t,
            "run      QEMU {} ({}), -icount shift=0; part {} ({}, {} KiB flash, {} KiB {}); precision {}; {kind}-{}, {} inputs",
            self.machine.name(), self.machine.cpu(), o.part.name, o.part.core,
            o.part.flash / 1024, o.part.ram / 1024, o.part.ram_note, p.name(), o.steps, o.inputs
        );
        let _ = writeln!(
            t,
            "calib    {}-instruction loop = {} SysTick ticks: {:.4} instructions per tick (nominal {:.0}: 25 MHz SysTick, 1 ns per instruction; counts below use 40)",
            self.output.calib_instructions,
            self.output.calib_ticks,
            self.instructions_per_tick(),
            Machine::NOMINAL_INSTRUCTIONS_PER_TICK
        );
        if let Some(n) = self.output.dsp_selftest {
            let _ = writeln!(
                t,
                "selftest the core's Arm DSP assembly (SXTB16, SMLAD, the conv and Linear loops) equals its portable twin on {n} random cases"
            );
        }
        let _ = writeln!(t);
        let _ = writeln!(
            t,
            "| measure ({}) | instructions (QEMU icount) | MACs | MACs / instruction | estimate @ {} MHz, CPI {} |",
            p.name(), self.clock_mhz, self.cpi
        );
        let _ = writeln!(t, "|---|---:|---:|---:|---:|");
        let encoder = if self.encoder_derived() {
            format!(
                "encoder ({} frames; first observer interval minus one U-Net step)",
                f.n_obs
            )
        } else {
            format!("encoder (Policy::encode, {} frames)", f.n_obs)
        };
        let rows = [
            (encoder, self.encoder_instructions(), f.encoder_macs),
            (
                format!(
                    "U-Net step ({}: observer interval: forward + DDIM update)",
                    p.name()
                ),
                self.unet_step_instructions(),
                f.unet_macs,
            ),
            (
                format!("action chunk (Policy::act, {kind}-{})", o.steps),
                self.chunk_instructions(),
                self.chunk_macs(),
            ),
        ];
        for (name, ins, macs) in rows {
            let _ = writeln!(
                t,
                "| {name} | {:.0} | {macs} | {:.3} | {:.3} ms |",
                ins,
                macs as f64 / ins.max(1.0),
                self.est_ms(ins)
            );
        }
        let _ = writeln!(t);
        let ops = self.op_table();
        if !ops.is_empty() {
            let _ = writeln!(t, "{ops}");
        }
        let _ = writeln!(t, "| memory | bytes |");
        let _ = writeln!(t, "|---|---:|");
        let _ = writeln!(
            t,
            "| flash: code + constants (without model and test inputs) | {} |",
            s.flash_code()
        );
        let _ = writeln!(
            t,
            "| flash: model ({}) | {} |",
            match p {
                Precision::F32 => "f32",
                Precision::Int8 => "int8: unet_weights = Int8",
            },
            s.model
        );
        let _ = writeln!(
            t,
            "| flash: test inputs (simulation only) | {} |",
            s.test_inputs
        );
        let _ = writeln!(
            t,
            "| flash: total of {} | {} |",
            o.part.flash, s.flash_total
        );
        let _ = writeln!(
            t,
            "| RAM: static (.data {} + .bss {}) | {} |",
            s.data,
            s.bss,
            s.static_ram()
        );
        let _ = writeln!(
            t,
            "| RAM: of which scratch (Policy::scratch_len), all | {} |",
            s.scratch
        );
        for (ty, n, bytes) in [
            ("f32", f.scratch.f32, s.scratch_f32),
            ("i8", f.scratch.i8, s.scratch_i8),
            ("i32", f.scratch.i32, s.scratch_i32),
        ] {
            let _ = writeln!(t, "| RAM: scratch {ty} ({n} elements) | {bytes} |");
        }
        let _ = writeln!(
            t,
            "| RAM: stack high-water (of {} free) | {} |",
            self.output.stack_total, self.output.stack_used
        );
        let _ = writeln!(t);
        let n: usize = self.output.outputs.iter().map(Vec::len).sum();
        let bound = match p {
            Precision::F32 => format!("bound {PARITY_BOUND:e}"),
            Precision::Int8 => "int8 requires bit-identical".to_string(),
        };
        let _ = writeln!(
            t,
            "parity   firmware {} vs host {} core (Policy), {} inputs, {n} values: max |diff| {:e}{} ({bound}): {}",
            p.name(),
            p.name(),
            self.output.outputs.len(),
            self.max_abs_diff,
            if self.bit_identical { ", bit-identical" } else { "" },
            if self.parity_ok() { "PASS" } else { "FAIL" }
        );
        if let Some(a) = &self.accuracy {
            let _ = writeln!(
                t,
                "accuracy int8 (firmware) vs f32 (host Policy on {}), same inputs and noise, {} values, normalized action units: max |diff| {:.5}, mean |diff| {:.5}",
                a.reference.display(),
                a.values,
                a.max_abs,
                a.mean_abs
            );
        }
        let _ = writeln!(
            t,
            "note     instructions are counted by QEMU icount (instructions retired, not cycles); ms are estimates at the stated clock and CPI"
        );
        t
    }

    pub fn to_json(&self) -> serde_json::Value {
        let fw = &self.firmware;
        let (f, o, s) = (&fw.facts, &fw.options, &fw.sizes);
        serde_json::json!({
            "machine": self.machine.name(),
            "cpu": self.machine.cpu(),
            "part": o.part.name,
            "model": o.model.display().to_string(),
            "model_bytes": f.file_len,
            "precision": f.precision.name(),
            "scheduler": format!("{:?}", o.kind),
            "steps": o.steps,
            "inputs": o.inputs,
            "calibration": {
                "loop_instructions": self.output.calib_instructions,
                "ticks": self.output.calib_ticks,
                "instructions_per_tick": self.instructions_per_tick(),
            },
            "instructions": {
                "encoder": self.encoder_instructions(),
                "encoder_derived": self.encoder_derived(),
                "unet_step": self.unet_step_instructions(),
                "action_chunk": self.chunk_instructions(),
            },
            "macs": {
                "encoder": f.encoder_macs,
                "unet_step": f.unet_macs,
                "action_chunk": self.chunk_macs(),
            },
            "estimate": {
                "clock_mhz": self.clock_mhz,
                "cpi": self.cpi,
                "action_chunk_ms": self.est_ms(self.chunk_instructions()),
            },
            "memory": {
                "flash_code": s.flash_code(),
                "flash_model": s.model,
                "flash_test_inputs": s.test_inputs,
                "flash_total": s.flash_total,
                "ram_static": s.static_ram(),
                "ram_data": s.data,
                "ram_bss": s.bss,
                "scratch": s.scratch,
                "scratch_f32": s.scratch_f32,
                "scratch_i8": s.scratch_i8,
                "scratch_i32": s.scratch_i32,
                "stack_used": self.output.stack_used,
                "stack_free": self.output.stack_total,
                "sections": s.sections,
            },
            "parity": {
                "max_abs_diff": self.max_abs_diff,
                "bit_identical": self.bit_identical,
                "bound": match f.precision {
                    Precision::F32 => PARITY_BOUND,
                    Precision::Int8 => 0.0,
                },
                "pass": self.parity_ok(),
            },
            "accuracy": self.accuracy.as_ref().map(|a| serde_json::json!({
                "reference": a.reference.display().to_string(),
                "values": a.values,
                "max_abs_normalized": a.max_abs,
                "mean_abs_normalized": a.mean_abs,
            })),
            "dsp_selftest_cases": self.output.dsp_selftest,
            "ops": self.op_rows().into_iter().map(|(part, op, ins, macs, calls)| serde_json::json!({
                "part": part, "op": op, "instructions": ins, "macs": macs, "calls": calls,
                "instructions_per_mac": if macs > 0 { Some(ins / macs as f64) } else { None },
            })).collect::<Vec<_>>(),
            "ticks": self.output.ticks.iter().map(|t| serde_json::json!({
                "encode": t.encode, "act": t.act, "step0": t.step0,
                "steps_rest": t.steps_rest, "steps_rest_n": t.steps_rest_n,
            })).collect::<Vec<_>>(),
        })
    }
}

/// Runs a built firmware on `machine` and compares it with the host core (and, for an int8
/// model with an f32 reference, reports the int8-vs-f32 error).
pub fn run(
    fw: &Firmware,
    machine: Machine,
    timeout: Duration,
    clock_mhz: Option<f64>,
    cpi: f64,
) -> Result<Report> {
    let raw = run_qemu(&fw.elf, machine, timeout)?;
    let output = parse_output(&raw)?;
    let ipt = output.calib_instructions as f64 / output.calib_ticks.max(1) as f64;
    if (ipt / Machine::NOMINAL_INSTRUCTIONS_PER_TICK - 1.0).abs() > 0.01 {
        bail!(
            "SysTick calibration on {}: {} instructions took {} ticks ({ipt:.3} per tick, \
             expected {}): is QEMU running with -icount shift=0?",
            machine.name(),
            output.calib_instructions,
            output.calib_ticks,
            Machine::NOMINAL_INSTRUCTIONS_PER_TICK
        );
    }
    let host = host_outputs(fw)?;
    if output.outputs.len() != host.len() {
        bail!(
            "the firmware reported {} outputs, {} inputs were embedded\n{raw}",
            output.outputs.len(),
            host.len()
        );
    }
    let mut max_abs_diff = 0.0f32;
    let mut bit_identical = true;
    for (a, b) in output.outputs.iter().zip(&host) {
        if a.len() != b.len() {
            bail!(
                "the firmware reported {} action values, expected {}",
                a.len(),
                b.len()
            );
        }
        for (x, y) in a.iter().zip(b) {
            bit_identical &= x.to_bits() == y.to_bits();
            let d = (x - y).abs();
            max_abs_diff = if d.is_nan() {
                f32::INFINITY
            } else {
                max_abs_diff.max(d)
            };
        }
    }
    let accuracy = match (&fw.facts.precision, &fw.options.f32_reference) {
        (Precision::Int8, Some(reference)) => Some(int8_accuracy(fw, &output.outputs, reference)?),
        _ => None,
    };
    Ok(Report {
        machine,
        firmware: fw.clone(),
        output,
        max_abs_diff,
        bit_identical,
        accuracy,
        clock_mhz: clock_mhz.unwrap_or(f64::from(fw.options.part.clock_mhz)),
        cpi,
    })
}

/// A model file with random weights (PyTorch-style `±1/sqrt(fan_in)`, GroupNorm 1/0) for the
/// given configurations, with fixed normalizers: for tests and size experiments.
pub fn synthetic_model(
    unet: &UnetConfig,
    encoder: &EncoderConfig,
    policy: &PolicyConfig,
    seed: u64,
) -> Result<Vec<u8>> {
    let mut rng = GaussianRng::new(seed);
    let mut tensors: Vec<(String, Vec<u32>, Vec<f32>)> = Vec::new();
    let mut bound = 1.0f32;
    for_each_model_tensor(unet, Some(encoder), &mut |name, shape| {
        let dims = shape.dims().to_vec();
        let n = shape.numel() as usize;
        let mut uniform = |b: f32| -> Vec<f32> {
            (0..n)
                .map(|_| ((rng.next_u32() >> 8) as f32 / 16_777_216.0 * 2.0 - 1.0) * b)
                .collect()
        };
        let data = match (name.layer, name.param) {
            (Layer::ActionNormalizer, Param::Weight) => vec![0.01; n],
            (Layer::ActionNormalizer, Param::Bias) => vec![-1.0; n],
            (Layer::ObsNormalizer, Param::Weight) => vec![0.004; n],
            (Layer::ObsNormalizer, Param::Bias) => vec![-1.0; n],
            (
                Layer::BlockConv { norm: true, .. }
                | Layer::FinalBlock { norm: true }
                | Layer::TrunkConv { norm: true, .. },
                p,
            ) => vec![if p == Param::Weight { 1.0 } else { 0.0 }; n],
            (_, Param::Weight) => {
                let fan_in: u32 = dims.iter().skip(1).product::<u32>().max(1);
                bound = 1.0 / (fan_in as f32).sqrt();
                uniform(bound)
            }
            (_, Param::Bias) => uniform(bound),
        };
        tensors.push((name.to_string(), dims, data));
        Ok::<(), anyhow::Error>(())
    })?;
    let views: Vec<TensorData> = tensors
        .iter()
        .map(|(name, shape, data)| TensorData { name, shape, data })
        .collect();
    let schedule = ScheduleConfig::default();
    let configs = Configs {
        unet,
        schedule: &schedule,
        policy,
        encoder: Some(encoder),
        low_dim_layout: &crossway_core::observation::LowDimLayout::Unrecorded,
    };
    let len = model_file::encoded_len_of(&configs, &views).map_err(|e| anyhow!("{e}"))?;
    let mut out = vec![0u8; len];
    model_file::write_configs(&configs, &views, &mut out).map_err(|e| anyhow!("{e}"))?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_protocol() {
        let raw = "CROSSWAY-FW 1 part=stm32h743 flash=1 ram=1 precision=f32\n\
                   calib loop_instructions=20000000 ticks=500001\n\
                   meas 0 encode=10 act=100 step0=40 steps_rest=50 steps_rest_n=2\n\
                   out 0 3f800000 bf800000\n\
                   mem stack_used=1024 stack_total=4096\n\
                   done\n";
        let o = parse_output(raw).unwrap();
        assert_eq!(o.calib_ticks, 500_001);
        assert_eq!(o.ticks[0].steps_rest_n, 2);
        assert_eq!(o.ticks[0].encode, Some(10));
        assert_eq!(o.outputs, vec![vec![1.0, -1.0]]);
        assert_eq!((o.stack_used, o.stack_total), (1024, 4096));
        assert_eq!(o.dsp_selftest, None);
        assert!(o.profile.is_none());
    }

    #[test]
    fn parses_the_int8_profile_and_selftest() {
        let raw = "CROSSWAY-FW 1 part=stm32h743 flash=1 ram=1 precision=int8\n\
                   calib loop_instructions=20000000 ticks=500000\n\
                   selftest dsp cases=1000\n\
                   meas 0 encode=10 act=100 step0=40 steps_rest=50 steps_rest_n=2\n\
                   out 0 3f800000\n\
                   prof encoder total=30\n\
                   op encoder conv2d ticks=20 macs=800 calls=5\n\
                   prof unet total=12\n\
                   op unet conv_k ticks=8 macs=300 calls=3\n\
                   mem stack_used=1 stack_total=2\n\
                   done\n";
        let o = parse_output(raw).unwrap();
        assert_eq!(o.dsp_selftest, Some(1000));
        let p = o.profile.unwrap();
        assert_eq!((p.encoder_total, p.unet_total), (30, 12));
        assert_eq!(
            p.ops[1],
            OpTicks {
                part: "unet".into(),
                op: "conv_k".into(),
                ticks: 8,
                macs: 300,
                calls: 3
            }
        );
        let e = parse_output(&format!("{BANNER}op unet conv_k ticks=1\ndone\n")).unwrap_err();
        assert!(e.to_string().contains("macs"), "{e}");
        // The int8 firmware times no encoder call of its own.
        let raw = raw
            .replace("precision=f32", "precision=int8")
            .replace("encode=10 ", "");
        assert_eq!(parse_output(&raw).unwrap().ticks[0].encode, None);
    }

    const BANNER: &str = "CROSSWAY-FW 1 part=stm32h743 flash=1 ram=1 precision=f32\n";

    #[test]
    fn a_panic_or_a_missing_done_is_an_error() {
        let calib = "calib loop_instructions=2 ticks=1\n";
        let e = parse_output(&format!("{BANNER}{calib}PANIC panic: boom\n")).unwrap_err();
        assert!(e.to_string().contains("panicked"), "{e}");
        // A panic before the banner (a fault at boot) is reported as one too.
        let e = parse_output("PANIC hard fault at pc 0x00000000\n").unwrap_err();
        assert!(e.to_string().contains("panicked"), "{e}");
        let e = parse_output(&format!("{BANNER}{calib}")).unwrap_err();
        assert!(e.to_string().contains("did not finish"), "{e}");
    }

    #[test]
    fn output_of_another_protocol_version_or_without_its_banner_is_refused() {
        let rest = "calib loop_instructions=2 ticks=1\ndone\n";
        let e = parse_output(&(BANNER.replace(" 1 ", " 2 ") + rest)).unwrap_err();
        assert!(
            e.to_string().contains("protocol 2, this runner reads 1"),
            "{e}"
        );
        let e = parse_output(rest).unwrap_err();
        assert!(
            e.to_string()
                .contains("does not start with its CROSSWAY-FW line"),
            "{e}"
        );
        // QEMU's own messages may come first.
        assert!(parse_output(&format!("qemu-system-arm: note\n{BANNER}{rest}")).is_ok());
    }

    #[test]
    fn input_blob_layout() {
        let inp = TestInput {
            seed: 7,
            frames: vec![1, 2, 3],
            low_dim: vec![0.5],
        };
        let b = inputs::encode(Precision::F32, SchedulerKind::Ddim, 4, 3, 1, &[inp]).unwrap();
        assert_eq!(&b[0..4], b"CWIN");
        assert_eq!((b[4], b[5]), (1, 0));
        assert_eq!(b.len(), 32 + 8 + 4 + 4);
        assert_eq!(u64::from_le_bytes(b[32..40].try_into().unwrap()), 7);
        assert_eq!(&b[44..47], &[1, 2, 3]);
    }

    #[test]
    fn parts_and_machines_by_name() {
        assert_eq!(Part::default().name, "stm32h743");
        assert_eq!(Part::by_name("STM32F407").unwrap().ram, 128 * 1024);
        assert!(Part::by_name("z80").is_err());
        assert_eq!(Machine::by_name("mps2-an386").unwrap().cpu(), "Cortex-M4");
        assert_eq!(Machine::NOMINAL_INSTRUCTIONS_PER_TICK, 40.0);
    }
}
