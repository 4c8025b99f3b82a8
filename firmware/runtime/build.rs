//! Embeds the model (and, for the QEMU runner, its test inputs), sizes the static buffers from
//! the model with the host core, and, for a board's self-check (feature `board`), runs the
//! model on the host on the test observation and embeds the actions.
//!
//! Environment:
//! - `CROSSWAY_FW_MODEL`: the model file (a board crate's `.cargo/config.toml` names the
//!   committed int8 edge policy; without it the firmware builds with an empty model and says so
//!   at run time, which is what `cargo clippy` needs).
//! - `CROSSWAY_FW_INPUTS`: the runner's test-input blob (`crossway_firmware_protocol::input`);
//!   empty when unset.
//! - `CROSSWAY_FW_SAMPLER`: the sampler of a board's loop and self-check, `ddim:10` (default) or
//!   `ddpm:100`, `KIND:STEPS`.
//!
//! Passes the buffer sizes to the mains' build scripts as `DEP_CROSSWAY_FIRMWARE_<NAME>`
//! (bytes), so that each can place them in its part's memories.

use std::env;
use std::fs;
use std::path::{Path, PathBuf};

use crossway_core::model_file::Model;
use crossway_core::policy::{Observation, Policy, Scratch};
use crossway_core::rng::GaussianRng;
use crossway_core::sampler::SamplerConfig;
use crossway_core::schedule::SchedulerKind;
use crossway_firmware_protocol::pattern;

/// Reads the file named by `var` (empty without the variable) and copies it into OUT_DIR.
fn embed(var: &str, out: &Path, name: &str) -> Vec<u8> {
    let bytes = match env::var(var) {
        Ok(path) => {
            println!("cargo::rerun-if-changed={path}");
            fs::read(&path).unwrap_or_else(|e| panic!("{var}: reading {path}: {e}"))
        }
        Err(_) => Vec::new(),
    };
    fs::write(out.join(name), &bytes).unwrap();
    bytes
}

fn sampler() -> SamplerConfig {
    let text = env::var("CROSSWAY_FW_SAMPLER").unwrap_or_else(|_| "ddim:10".into());
    let bad =
        || -> ! { panic!("CROSSWAY_FW_SAMPLER = {text:?}: expected ddim:STEPS or ddpm:STEPS") };
    let Some((kind, steps)) = text.split_once(':') else {
        bad()
    };
    let kind = match kind.trim() {
        "ddim" => SchedulerKind::Ddim,
        "ddpm" => SchedulerKind::Ddpm,
        _ => bad(),
    };
    let Some(steps) = steps.trim().parse::<u32>().ok().filter(|&s| s > 0) else {
        bad()
    };
    SamplerConfig { kind, steps }
}

/// The buffer sizes the firmware's statics need, in elements.
#[derive(Default)]
struct Sizes {
    scratch_f32: usize,
    scratch_i8: usize,
    scratch_i32: usize,
    actions: usize,
    cond: usize,
    frames: usize,
    low_dim: usize,
}

fn sizes(policy: &Policy<'_>) -> Sizes {
    let s = policy.scratch_len();
    let low_dim = policy.encoder().config().low_dim as usize;
    Sizes {
        scratch_f32: s.f32,
        scratch_i8: s.i8,
        scratch_i32: s.i32,
        actions: policy.unet().config().action_len(),
        cond: policy.cond_len(),
        frames: policy.n_obs() * policy.frame_len(),
        low_dim: policy.n_obs() * low_dim,
    }
}

/// The actions of the host core on the self-check observation, as f32 bit patterns.
fn host_actions(policy: &Policy<'_>, sizes: &Sizes, sampler: SamplerConfig) -> Vec<u32> {
    let (mut frames, mut low_dim) = (vec![0u8; sizes.frames], vec![0.0f32; sizes.low_dim]);
    pattern::fill(&mut frames, &mut low_dim);
    let mut f32s = vec![0.0f32; sizes.scratch_f32];
    let mut i8s = vec![0i8; sizes.scratch_i8];
    let mut i32s = vec![0i32; sizes.scratch_i32];
    let mut actions = vec![0.0f32; sizes.actions];
    let obs = Observation {
        frames: &frames,
        low_dim: &low_dim,
    };
    let scratch = Scratch {
        f32: &mut f32s,
        i8: &mut i8s,
        i32: &mut i32s,
    };
    let mut rng = GaussianRng::new(pattern::SEED);
    policy
        .act(&obs, sampler, &mut rng, &mut (), &mut actions, scratch)
        .unwrap_or_else(|e| panic!("the host core could not run the model's self-check: {e}"));
    actions.iter().map(|a| a.to_bits()).collect()
}

fn main() {
    for v in [
        "CROSSWAY_FW_MODEL",
        "CROSSWAY_FW_INPUTS",
        "CROSSWAY_FW_SAMPLER",
    ] {
        println!("cargo::rerun-if-env-changed={v}");
    }
    println!("cargo::rerun-if-changed=build.rs");
    let out = PathBuf::from(env::var("OUT_DIR").unwrap());
    let model_bytes = embed("CROSSWAY_FW_MODEL", &out, "model.crwy");
    let inputs_len = embed("CROSSWAY_FW_INPUTS", &out, "inputs.bin").len();
    let sampler = sampler();
    let host_check = env::var_os("CARGO_FEATURE_BOARD").is_some();

    let (sizes, expected) = if model_bytes.is_empty() {
        (Sizes::default(), Vec::new())
    } else {
        let path = env::var("CROSSWAY_FW_MODEL").unwrap();
        let model = Model::parse(&model_bytes)
            .unwrap_or_else(|e| panic!("CROSSWAY_FW_MODEL = {path}: not a model file: {e}"));
        let policy = Policy::new(&model)
            .unwrap_or_else(|e| panic!("CROSSWAY_FW_MODEL = {path}: the core cannot run it: {e}"));
        let sizes = sizes(&policy);
        let expected = if host_check {
            host_actions(&policy, &sizes, sampler)
        } else {
            Vec::new()
        };
        (sizes, expected)
    };

    let kind = match sampler.kind {
        SchedulerKind::Ddim => "Ddim",
        SchedulerKind::Ddpm => "Ddpm",
    };
    let config = format!(
        "// Generated by the runtime's build.rs from the model file.\n\
         pub const MODEL_LEN: usize = {};\n\
         pub const INPUTS_LEN: usize = {inputs_len};\n\
         pub const SCRATCH_LEN: usize = {};\n\
         pub const SCRATCH_I8_LEN: usize = {};\n\
         pub const SCRATCH_I32_LEN: usize = {};\n\
         pub const ACTION_LEN: usize = {};\n\
         pub const COND_LEN: usize = {};\n\
         pub const FRAMES_LEN: usize = {};\n\
         pub const LOW_DIM_LEN: usize = {};\n\
         pub const SAMPLER: crossway_core::sampler::SamplerConfig = \
         crossway_core::sampler::SamplerConfig {{ \
         kind: crossway_core::schedule::SchedulerKind::{kind}, steps: {} }};\n\
         pub const EXPECTED_ACTIONS: [u32; {}] = {expected:?};\n",
        model_bytes.len(),
        sizes.scratch_f32,
        sizes.scratch_i8,
        sizes.scratch_i32,
        sizes.actions,
        sizes.cond,
        sizes.frames,
        sizes.low_dim,
        sampler.steps,
        expected.len(),
    );
    fs::write(out.join("config.rs"), config).unwrap();

    // For the mains' build scripts (DEP_CROSSWAY_FIRMWARE_*): bytes of each static buffer.
    let meta = [
        ("MODEL_BYTES", model_bytes.len()),
        ("INPUTS_BYTES", inputs_len),
        ("SCRATCH_F32_BYTES", 4 * sizes.scratch_f32),
        ("SCRATCH_I8_BYTES", sizes.scratch_i8),
        ("SCRATCH_I32_BYTES", 4 * sizes.scratch_i32),
        ("FRAMES_BYTES", sizes.frames),
    ];
    for (k, v) in meta {
        println!("cargo::metadata={k}={v}");
    }
}
