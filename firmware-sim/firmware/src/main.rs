//! Cortex-M firmware that runs `crossway-core`'s policy on test inputs embedded at build time
//! and reports the outputs (f32 bit patterns) and measurements over semihosting.
//!
//! One path for every model: the core's `Policy`, which runs each part (encoder, U-Net) in the
//! format the model file stores, over static f32, i8 and i32 scratch. The input blob's
//! precision byte (the parity the host checks: f32 within a bound, int8 bit for bit) must agree
//! with the model's U-Net weights.
//!
//! Built and run by the host runner (`crossway-firmware-sim`, `firmware-sim/src/`) under
//! `qemu-system-arm -icount shift=0`, where SysTick counts instructions, not cycles.
//!
//! The input blob it embeds and the lines it prints are `crossway-firmware-protocol`'s (the
//! runner reads both with the same crate).
//! A panic or hard fault prints a `PANIC` line and exits QEMU with a failure status.
#![no_std]
#![no_main]

use core::fmt;
use core::ptr::{addr_of, addr_of_mut};
use core::sync::atomic::{AtomicU32, Ordering};

use cortex_m::peripheral::{syst::SystClkSource, SYST};
use cortex_m_rt::{entry, exception, ExceptionFrame};
use cortex_m_semihosting::{debug, hio};
use crossway_core::model_file::Model;
use crossway_core::model_file::WeightFormat;
use crossway_core::policy::{Observation, Policy, Profilers, Scratch};
use crossway_core::profile::{Op, Profiler};
use crossway_core::rng::{GaussianRng, NoiseSource};
use crossway_core::sampler::{SamplerConfig, Step};
use crossway_firmware_protocol::input::{Inputs, Precision};
use crossway_firmware_protocol::output::{self as line, Meas, OpLine};

mod config {
    include!(concat!(env!("OUT_DIR"), "/config.rs"));
}
use config::*;

/// Byte data with the alignment the model file's data section asks for (16).
#[repr(C, align(16))]
pub struct Aligned<T: ?Sized>(T);

/// The model file, read in place (weights stay in flash).
#[no_mangle]
#[used]
pub static CROSSWAY_MODEL: Aligned<[u8; MODEL_LEN]> =
    Aligned(*include_bytes!(concat!(env!("OUT_DIR"), "/model.crwy")));

/// The test inputs written by the runner (layout: `crossway_firmware_protocol::input`).
#[no_mangle]
#[used]
pub static CROSSWAY_INPUTS: Aligned<[u8; INPUTS_LEN]> =
    Aligned(*include_bytes!(concat!(env!("OUT_DIR"), "/inputs.bin")));

/// Working memory, computed by the runner on the host: `Policy::scratch_len()`'s f32, i8 and
/// i32 elements (the i8 and i32 buffers are empty for an f32 model).
static mut SCRATCH: [f32; SCRATCH_LEN] = [0.0; SCRATCH_LEN];
static mut SCRATCH_I8: [i8; SCRATCH_I8_LEN] = [0; SCRATCH_I8_LEN];
static mut SCRATCH_I32: [i32; SCRATCH_I32_LEN] = [0; SCRATCH_I32_LEN];
static mut ACTIONS: [f32; ACTION_LEN] = [0.0; ACTION_LEN];
static mut COND: [f32; COND_LEN] = [0.0; COND_LEN];
static mut LOW_DIM: [f32; LOW_DIM_LEN] = [0.0; LOW_DIM_LEN];

// ---- timing -------------------------------------------------------------------------------

const RELOAD: u32 = 0x00FF_FFFF;
static WRAPS: AtomicU32 = AtomicU32::new(0);

#[exception]
fn SysTick() {
    WRAPS.fetch_add(1, Ordering::Relaxed);
}

/// SysTick ticks (core clock) since start, wrap-arounds included.
#[inline(always)]
fn now() -> u64 {
    loop {
        let w = WRAPS.load(Ordering::Relaxed);
        let v = SYST::get_current();
        if WRAPS.load(Ordering::Relaxed) == w {
            return u64::from(w) * (u64::from(RELOAD) + 1) + u64::from(RELOAD - v);
        }
    }
}

/// Runs exactly `2 * n` instructions (`subs` + `bne` per iteration).
#[inline(never)]
fn spin(n: u32) {
    if n == 0 {
        return;
    }
    // SAFETY: a register-only loop.
    unsafe {
        core::arch::asm!(
            "2:",
            "subs {0}, {0}, #1",
            "bne 2b",
            inout(reg) n => _,
            options(nomem, nostack),
        );
    }
}

// ---- stack high-water mark ----------------------------------------------------------------

const PAINT: u32 = 0xC0DE_5AFE;

extern "C" {
    /// End of .bss/.uninit (cortex-m-rt): the lowest address the stack can grow to.
    static __sheap: u32;
    /// Initial stack pointer: the top of RAM.
    static _stack_start: u32;
}

fn stack_bounds() -> (usize, usize) {
    (addr_of!(__sheap) as usize, addr_of!(_stack_start) as usize)
}

/// Paints the free stack below the current frame (minus a margin) with [`PAINT`].
#[inline(never)]
fn paint_stack() {
    let (low, _) = stack_bounds();
    let sp = cortex_m::register::msp::read() as usize - 64;
    let mut p = low.div_ceil(4) * 4;
    while p < sp {
        // SAFETY: between the end of the statics and below the live stack: unused RAM.
        unsafe { core::ptr::write_volatile(p as *mut u32, PAINT) };
        p += 4;
    }
}

/// Bytes of stack ever used: from the top down to the lowest overwritten word.
fn stack_used() -> usize {
    let (low, top) = stack_bounds();
    let mut p = low.div_ceil(4) * 4;
    // SAFETY: reads of RAM between the statics and the top of the stack.
    while p < top && unsafe { core::ptr::read_volatile(p as *const u32) } == PAINT {
        p += 4;
    }
    top - p
}

// ---- output -------------------------------------------------------------------------------

/// Line-buffered semihosting output (one host call per line, not per fragment).
struct Out {
    buf: [u8; 512],
    len: usize,
}

impl Out {
    const fn new() -> Self {
        Out {
            buf: [0; 512],
            len: 0,
        }
    }
    fn flush(&mut self) {
        if self.len > 0 {
            if let Ok(mut h) = hio::hstdout() {
                let _ = h.write_all(&self.buf[..self.len]);
            }
            self.len = 0;
        }
    }
}

impl fmt::Write for Out {
    fn write_str(&mut self, s: &str) -> fmt::Result {
        for &b in s.as_bytes() {
            if self.len == self.buf.len() {
                self.flush();
            }
            self.buf[self.len] = b;
            self.len += 1;
            if b == b'\n' {
                self.flush();
            }
        }
        Ok(())
    }
}

fn fail(out: &mut Out, what: &str, e: &dyn fmt::Display) -> ! {
    let _ = line::write_panic(out, what, e);
    out.flush();
    debug::exit(debug::EXIT_FAILURE);
    loop {
        cortex_m::asm::wfi();
    }
}

#[panic_handler]
fn panic(info: &core::panic::PanicInfo) -> ! {
    let mut out = Out::new();
    fail(&mut out, "panic", info)
}

#[exception]
unsafe fn HardFault(ef: &ExceptionFrame) -> ! {
    let mut out = Out::new();
    let _ = line::write_panic(
        &mut out,
        "hard fault",
        &format_args!("at pc {:#010x}", ef.pc()),
    );
    out.flush();
    debug::exit(debug::EXIT_FAILURE);
    loop {
        cortex_m::asm::wfi();
    }
}

// ---- main ---------------------------------------------------------------------------------

#[entry]
fn main() -> ! {
    paint_stack();
    let mut out = Out::new();
    let mut cp = cortex_m::Peripherals::take().unwrap();
    cp.SYST.set_clock_source(SystClkSource::Core);
    cp.SYST.set_reload(RELOAD);
    cp.SYST.clear_current();
    cp.SYST.enable_interrupt();
    cp.SYST.enable_counter();

    let inputs = match Inputs::parse(&CROSSWAY_INPUTS.0) {
        Ok(i) => i,
        Err(e) => fail(&mut out, "inputs", &e),
    };
    let header = inputs.header;
    if header.low_dim_len != LOW_DIM_LEN {
        fail(
            &mut out,
            "inputs",
            &"input low-dim length differs from the generated constant",
        );
    }
    let _ = line::write_banner(&mut out, PART, FLASH_BYTES, RAM_BYTES, header.precision);

    // Calibration: a loop of known instruction count against SysTick.
    let t0 = now();
    spin(header.calib_iters);
    let t1 = now();
    let _ = line::write_calib(&mut out, 2 * u64::from(header.calib_iters), t1 - t0);

    // The core's SMLAD/SXTB16 assembly against its portable twin, on random inputs.
    const DSP_CASES: u32 = 1000;
    if let Err(case) = crossway_core::nn::dsp::arm_matches_portable(DSP_CASES) {
        fail(
            &mut out,
            "selftest",
            &format_args!("the Arm DSP kernels differ from the portable ones on case {case}"),
        );
    }
    let _ = line::write_selftest(&mut out, u64::from(DSP_CASES));

    run(&inputs, &mut out);

    let (low, top) = stack_bounds();
    let _ = line::write_mem(&mut out, stack_used(), top - low);
    let _ = line::write_done(&mut out);
    out.flush();
    debug::exit(debug::EXIT_SUCCESS);
    loop {
        cortex_m::asm::wfi();
    }
}

/// Ticks and MACs by operation class (`crossway_core::profile`), from SysTick.
struct OpCounter {
    start: u64,
    ticks: [u64; Op::ALL.len()],
    macs: [u64; Op::ALL.len()],
    calls: [u32; Op::ALL.len()],
}

impl OpCounter {
    const fn new() -> Self {
        OpCounter {
            start: 0,
            ticks: [0; Op::ALL.len()],
            macs: [0; Op::ALL.len()],
            calls: [0; Op::ALL.len()],
        }
    }

    /// The `prof` line and one `op` line per class that ran.
    fn report(&self, out: &mut Out, part: &str, total: u64) {
        let _ = line::write_prof(out, part, total);
        for op in Op::ALL {
            let i = op.index();
            if self.calls[i] > 0 {
                let o = OpLine {
                    part,
                    op: op.name(),
                    ticks: self.ticks[i],
                    macs: self.macs[i],
                    calls: u64::from(self.calls[i]),
                };
                let _ = line::write_op(out, &o);
            }
        }
    }
}

impl Profiler for OpCounter {
    fn begin(&mut self) {
        self.start = now();
    }
    fn end(&mut self, op: Op, macs: u64) {
        let i = op.index();
        self.ticks[i] += now() - self.start;
        self.macs[i] += macs;
        self.calls[i] += 1;
    }
}

/// Per-step timing from the sampler's observer (called after every scheduler step).
struct StepTimer {
    last: u64,
    first: u64,
    rest: u64,
    rest_n: u32,
}

impl crossway_core::sampler::Observer for StepTimer {
    fn on_step(&mut self, step: Step<'_>) {
        let t = now();
        let d = t - self.last;
        if step.index == 0 {
            self.first = d;
        } else {
            self.rest += d;
            self.rest_n += 1;
        }
        self.last = now();
    }
}

/// Converts input `i`'s low-dim bytes into `low_dim`; its seed and frames.
fn load_input<'a>(inputs: &Inputs<'a>, i: usize, low_dim: &mut [f32]) -> (u64, &'a [u8]) {
    let r = inputs.get(i).expect("i < count");
    r.low_dim_into(low_dim);
    (r.seed, r.frames)
}

/// The `meas` and `out` lines of input `i`.
fn report(out: &mut Out, i: usize, encode: u64, act: u64, timer: &StepTimer, a: &[f32]) {
    let m = Meas {
        index: i,
        encode: Some(encode),
        act,
        step0: timer.first,
        steps_rest: timer.rest,
        steps_rest_n: u64::from(timer.rest_n),
    };
    let _ = line::write_meas(out, &m);
    let _ = line::write_out(out, i, a);
}

fn sampler_of(inputs: &Inputs<'_>) -> SamplerConfig {
    SamplerConfig {
        kind: inputs.header.kind,
        steps: inputs.header.steps,
    }
}

/// The firmware's working memory: the policy's scratch and its input and output buffers.
struct Buffers<'a> {
    scratch: Scratch<'a>,
    actions: &'a mut [f32],
    cond: &'a mut [f32],
    low_dim: &'a mut [f32],
}

/// Runs every input through the core's `Policy` (f32 or int8 part by part, as the model file
/// says) and reports the outputs and timings; for an int8 U-Net, also the per-op profile.
#[inline(never)]
fn run(inputs: &Inputs<'_>, out: &mut Out) {
    let model = match Model::parse(&CROSSWAY_MODEL.0) {
        Ok(m) => m,
        Err(e) => fail(out, "model", &e),
    };
    let policy = match Policy::new(&model) {
        Ok(p) => p,
        Err(e) => fail(out, "policy", &e),
    };
    let int8 = check_sizes(&policy, inputs, out);
    let need = policy.scratch_len();
    // SAFETY: the only references to these statics, taken once.
    let (f32s, i8s, i32s, actions, cond, low_dim) = unsafe {
        (
            &mut *addr_of_mut!(SCRATCH),
            &mut *addr_of_mut!(SCRATCH_I8),
            &mut *addr_of_mut!(SCRATCH_I32),
            &mut *addr_of_mut!(ACTIONS),
            &mut *addr_of_mut!(COND),
            &mut *addr_of_mut!(LOW_DIM),
        )
    };
    let mut buf = Buffers {
        scratch: Scratch {
            f32: &mut f32s[..need.f32],
            i8: &mut i8s[..need.i8],
            i32: &mut i32s[..need.i32],
        },
        actions,
        cond,
        low_dim,
    };
    measure(&policy, inputs, out, &mut buf);
    if int8 {
        profile(&policy, inputs, out, &mut buf);
    }
}

/// Checks the model against the input blob and the generated buffer sizes; whether its U-Net
/// is int8.
fn check_sizes(policy: &Policy<'_>, inputs: &Inputs<'_>, out: &mut Out) -> bool {
    let int8 = policy.unet().format() == WeightFormat::Int8;
    if inputs.header.precision
        != if int8 {
            Precision::Int8
        } else {
            Precision::F32
        }
    {
        fail(
            out,
            "inputs",
            &"the input blob's precision differs from the model's U-Net weights",
        );
    }
    let need = policy.scratch_len();
    if need.f32 > SCRATCH_LEN
        || need.i8 > SCRATCH_I8_LEN
        || need.i32 > SCRATCH_I32_LEN
        || policy.cond_len() != COND_LEN
    {
        fail(out, "buffers", &"generated sizes differ from the model's");
    }
    if inputs.header.frames_len != policy.n_obs() * policy.frame_len() {
        fail(out, "inputs", &"frame bytes differ from the model's");
    }
    int8
}

/// Every input: the encoder alone, then the whole action chunk with its denoising steps
/// timed, reported as `meas` and `out` lines.
fn measure(policy: &Policy<'_>, inputs: &Inputs<'_>, out: &mut Out, buf: &mut Buffers<'_>) {
    let sampler = sampler_of(inputs);
    for i in 0..inputs.header.count {
        let (seed, frames) = load_input(inputs, i, buf.low_dim);
        let obs = Observation {
            frames,
            low_dim: &buf.low_dim[..],
        };

        // The encoder alone (act runs it again, inside the timed chunk).
        let t0 = now();
        let r = policy.encode(&obs, buf.cond, buf.scratch.reborrow());
        let t1 = now();
        if let Err(e) = r {
            fail(out, "encode", &e);
        }

        let mut rng = GaussianRng::new(seed);
        let mut timer = StepTimer {
            last: 0,
            first: 0,
            rest: 0,
            rest_n: 0,
        };
        let t2 = now();
        timer.last = t2;
        let r = policy.act(
            &obs,
            sampler,
            &mut rng,
            &mut timer,
            buf.actions,
            buf.scratch.reborrow(),
        );
        let t3 = now();
        if let Err(e) = r {
            fail(out, "act", &e);
        }
        report(out, i, t1 - t0, t3 - t2, &timer, &buf.actions[..]);
    }
}

/// Per-operation profile of the int8 kernels: the first input's encoder (every frame) and one
/// U-Net forward from the noise of its seed at the middle timestep, each operation timed alone.
fn profile(policy: &Policy<'_>, inputs: &Inputs<'_>, out: &mut Out, buf: &mut Buffers<'_>) {
    let (seed, frames) = load_input(inputs, 0, buf.low_dim);
    let obs = Observation {
        frames,
        low_dim: &buf.low_dim[..],
    };
    let mut sample = [0.0f32; ACTION_LEN];
    GaussianRng::new(seed).fill_gaussian(&mut sample);
    let (mut enc, mut unet) = (OpCounter::new(), OpCounter::new());
    let t0 = now();
    let r = policy.encode_profiled(&obs, buf.cond, buf.scratch.reborrow(), &mut enc);
    let t1 = now();
    if let Err(e) = r {
        fail(out, "profile", &e);
    }
    let t2 = now();
    let profilers = Profilers {
        encoder: &mut OpCounter::new(),
        unet: &mut unet,
    };
    let r = policy.profile(
        &obs,
        (&sample, 50),
        buf.actions,
        profilers,
        buf.scratch.reborrow(),
    );
    let t3 = now();
    if let Err(e) = r {
        fail(out, "profile", &e);
    }
    // `profile` runs the encoder again before the forward: leave it out of the U-Net total.
    let unet_total = (t3 - t2).saturating_sub(t1 - t0);
    enc.report(out, "encoder", t1 - t0);
    unet.report(out, "unet", unet_total);
}
