//! What the firmware runs: the runner's test inputs (QEMU), a board's boot self-check and its
//! action chunks, and the per-operation profile (both).

use crossway_core::model_file::{Model, WeightFormat};
use crossway_core::policy::{Observation, Policy, Profilers, Scratch};
use crossway_core::rng::{GaussianRng, NoiseSource};
use crossway_core::sampler::SamplerConfig;
use crossway_firmware_protocol::input::{Inputs, Precision};
use crossway_firmware_protocol::output::{self as line, Meas};
use crossway_firmware_protocol::pattern;

use crate::clock::{Clock, OpCounter, StepTimer};
use crate::console::{fail, Console, Out};
use crate::embedded::config::{
    ACTION_LEN, COND_LEN, EXPECTED_ACTIONS, LOW_DIM_LEN, SAMPLER, SCRATCH_I32_LEN, SCRATCH_I8_LEN,
    SCRATCH_LEN,
};
use crate::embedded::{Memory, CROSSWAY_INPUTS, CROSSWAY_MODEL};

/// The embedded model's policy, checked against the buffers the build script sized.
pub fn policy<C: Console>(out: &mut Out<C>) -> Policy<'static> {
    if CROSSWAY_MODEL.0.is_empty() {
        fail(
            out,
            "model",
            &"the firmware was built without a model: set CROSSWAY_FW_MODEL",
        );
    }
    let model = match Model::parse(&CROSSWAY_MODEL.0) {
        Ok(m) => m,
        Err(e) => fail(out, "model", &e),
    };
    let policy = match Policy::new(&model) {
        Ok(p) => p,
        Err(e) => fail(out, "policy", &e),
    };
    let need = policy.scratch_len();
    if need.f32 > SCRATCH_LEN
        || need.i8 > SCRATCH_I8_LEN
        || need.i32 > SCRATCH_I32_LEN
        || policy.cond_len() != COND_LEN
        || policy.unet().config().action_len() != ACTION_LEN
        || policy.n_obs() * policy.encoder().config().low_dim as usize != LOW_DIM_LEN
    {
        fail(out, "buffers", &"generated sizes differ from the model's");
    }
    policy
}

/// The precision of the model's U-Net (an int8 one matches the host bit for bit).
pub fn precision(policy: &Policy<'_>) -> Precision {
    match policy.unet().format() {
        WeightFormat::Int8 => Precision::Int8,
        WeightFormat::F32 => Precision::F32,
    }
}

/// The core's SMLAD/SXTB16 assembly against its portable twin on random inputs: a `selftest`
/// line, or a failure.
pub fn dsp_selftest<C: Console>(out: &mut Out<C>) {
    const DSP_CASES: u32 = 1000;
    if let Err(case) = crossway_core::nn::dsp::arm_matches_portable(DSP_CASES) {
        fail(
            out,
            "selftest",
            &format_args!("the Arm DSP kernels differ from the portable ones on case {case}"),
        );
    }
    let _ = line::write_selftest(out, u64::from(DSP_CASES));
}

/// The scratch `policy` needs, cut from the static buffers.
fn scratch<'m>(policy: &Policy<'_>, s: &'m mut Scratch<'static>) -> Scratch<'m> {
    let need = policy.scratch_len();
    Scratch {
        f32: &mut s.f32[..need.f32],
        i8: &mut s.i8[..need.i8],
        i32: &mut s.i32[..need.i32],
    }
}

/// One action chunk to run: the frames (`memory.low_dim` holds the low-dim state), the seed of
/// the sampler's noise and the sampler.
#[derive(Clone, Copy)]
pub struct Chunk<'a> {
    pub frames: &'a [u8],
    pub seed: u64,
    pub sampler: SamplerConfig,
    /// Time one encoder call on its own first (`act` runs it again, inside the timed chunk).
    pub time_encoder: bool,
}

/// Runs `chunk` through `Policy::act` with its denoising steps timed; the actions are left in
/// `memory.actions`. Its `Meas` has index 0.
pub fn timed_chunk<K: Clock, C: Console>(
    policy: &Policy<'_>,
    clock: &K,
    chunk: &Chunk<'_>,
    memory: &mut Memory,
    out: &mut Out<C>,
) -> Meas {
    let mut s = scratch(policy, &mut memory.scratch);
    let obs = Observation {
        frames: chunk.frames,
        low_dim: &memory.low_dim[..],
    };
    let encode = if chunk.time_encoder {
        let t0 = clock.now();
        let r = policy.encode(&obs, memory.cond, s.reborrow());
        let t1 = clock.now();
        if let Err(e) = r {
            fail(out, "encode", &e);
        }
        Some(t1 - t0)
    } else {
        None
    };
    let mut rng = GaussianRng::new(chunk.seed);
    let mut timer = StepTimer::start(clock);
    let t2 = timer.last;
    let r = policy.act(&obs, chunk.sampler, &mut rng, &mut timer, memory.actions, s);
    let t3 = clock.now();
    if let Err(e) = r {
        fail(out, "act", &e);
    }
    Meas {
        index: 0,
        encode,
        act: t3 - t2,
        step0: timer.first,
        steps_rest: timer.rest,
        steps_rest_n: u64::from(timer.rest_n),
    }
}

/// Per-operation profile of the int8 kernels: the encoder (every frame) and one U-Net forward
/// from the noise of `chunk.seed` at the middle timestep, each operation timed alone; `prof`
/// and `op` lines.
pub fn profile<K: Clock, C: Console>(
    policy: &Policy<'_>,
    clock: &K,
    chunk: &Chunk<'_>,
    memory: &mut Memory,
    out: &mut Out<C>,
) {
    let mut s = scratch(policy, &mut memory.scratch);
    let obs = Observation {
        frames: chunk.frames,
        low_dim: &memory.low_dim[..],
    };
    let mut sample = [0.0f32; ACTION_LEN];
    GaussianRng::new(chunk.seed).fill_gaussian(&mut sample);
    let (mut enc, mut unet) = (OpCounter::new(clock), OpCounter::new(clock));
    let t0 = clock.now();
    let r = policy.encode_profiled(&obs, memory.cond, s.reborrow(), &mut enc);
    let t1 = clock.now();
    if let Err(e) = r {
        fail(out, "profile", &e);
    }
    let t2 = clock.now();
    let profilers = Profilers {
        encoder: &mut OpCounter::new(clock),
        unet: &mut unet,
    };
    let r = policy.profile(&obs, (&sample, 50), memory.actions, profilers, s);
    let t3 = clock.now();
    if let Err(e) = r {
        fail(out, "profile", &e);
    }
    // `profile` runs the encoder again before the forward: leave it out of the U-Net total.
    let unet_total = (t3 - t2).saturating_sub(t1 - t0);
    enc.report(out, "encoder", t1 - t0);
    unet.report(out, "unet", unet_total);
}

/// The runner's embedded test inputs (`crossway_firmware_protocol::input`), parsed and checked
/// against the model.
pub fn test_inputs<C: Console>(policy: &Policy<'_>, out: &mut Out<C>) -> Inputs<'static> {
    let inputs = match Inputs::parse(&CROSSWAY_INPUTS.0) {
        Ok(i) => i,
        Err(e) => fail(out, "inputs", &e),
    };
    let h = &inputs.header;
    if h.low_dim_len != LOW_DIM_LEN {
        fail(
            out,
            "inputs",
            &"input low-dim length differs from the model's",
        );
    }
    if h.precision != precision(policy) {
        fail(
            out,
            "inputs",
            &"the input blob's precision differs from the model's U-Net weights",
        );
    }
    if h.frames_len != policy.n_obs() * policy.frame_len() {
        fail(out, "inputs", &"frame bytes differ from the model's");
    }
    inputs
}

/// Every test input: the encoder alone, then the whole action chunk with its denoising steps
/// timed (`meas` and `out` lines); for an int8 U-Net, then the per-operation profile of the
/// first.
pub fn run_test_inputs<K: Clock, C: Console>(
    policy: &Policy<'_>,
    clock: &K,
    inputs: &Inputs<'_>,
    memory: &mut Memory,
    out: &mut Out<C>,
) {
    let sampler = SamplerConfig {
        kind: inputs.header.kind,
        steps: inputs.header.steps,
    };
    let chunk_of = |i: usize, low_dim: &mut [f32]| {
        let r = inputs.get(i).expect("i < count");
        r.low_dim_into(low_dim);
        Chunk {
            frames: r.frames,
            seed: r.seed,
            sampler,
            time_encoder: true,
        }
    };
    for i in 0..inputs.header.count {
        let chunk = chunk_of(i, memory.low_dim);
        let meas = timed_chunk(policy, clock, &chunk, memory, out);
        let _ = line::write_meas(out, &Meas { index: i, ..meas });
        let _ = line::write_out(out, i, memory.actions);
    }
    if precision(policy) == Precision::Int8 {
        let chunk = chunk_of(0, memory.low_dim);
        profile(policy, clock, &chunk, memory, out);
    }
}

/// A board's boot self-check: the test observation (`crossway_firmware_protocol::pattern`,
/// filled into `frames` and `memory.low_dim`) through `Policy::act` with the build's sampler
/// must give the actions the build script computed with the host core, bit for bit. A `check`
/// line, or a failure naming the first value that differs. Needs the runtime's `board`
/// feature.
pub fn self_check<C: Console>(
    policy: &Policy<'_>,
    frames: &mut [u8],
    memory: &mut Memory,
    out: &mut Out<C>,
) {
    if EXPECTED_ACTIONS.len() != ACTION_LEN {
        fail(
            out,
            "check",
            &"no host actions embedded: build crossway-firmware with its board feature",
        );
    }
    pattern::fill(frames, memory.low_dim);
    let s = scratch(policy, &mut memory.scratch);
    let obs = Observation {
        frames,
        low_dim: &memory.low_dim[..],
    };
    let mut rng = GaussianRng::new(pattern::SEED);
    if let Err(e) = policy.act(&obs, SAMPLER, &mut rng, &mut (), memory.actions, s) {
        fail(out, "check", &e);
    }
    let differs = memory
        .actions
        .iter()
        .zip(EXPECTED_ACTIONS)
        .position(|(a, e)| a.to_bits() != e);
    if let Some(i) = differs {
        fail(
            out,
            "check",
            &format_args!(
                "action value {i} is {:?} ({:08x}), the host core gave {:?} ({:08x})",
                memory.actions[i],
                memory.actions[i].to_bits(),
                f32::from_bits(EXPECTED_ACTIONS[i]),
                EXPECTED_ACTIONS[i]
            ),
        );
    }
    let _ = line::write_check(out, ACTION_LEN);
}
