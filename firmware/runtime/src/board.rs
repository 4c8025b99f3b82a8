//! What every real board's firmware shares (feature `board`): the DWT cycle counter as the
//! clock, RTT as the console, and the loop: boot self-tests, then capture, act, apply and
//! report, for ever. A board's `main` brings up its chip and calls [`run`].

use core::cell::Cell;
use core::fmt::Write;

use cortex_m::peripheral::{DCB, DWT};
use crossway_firmware_protocol::output::{self as line, Meas};

use crate::clock::Clock;
use crate::console::{fail, Console, Out};
use crate::embedded::config::SAMPLER;
use crate::run::{self, Chunk};
use crate::stack;

/// The DWT cycle counter (core cycles), widened to 64 bits: it wraps every 2^32 cycles (8.9 s
/// at 480 MHz, 28.6 s at 150 MHz), far longer than anything timed between two reads.
pub struct DwtClock {
    high: Cell<u32>,
    last: Cell<u32>,
}

impl DwtClock {
    /// Turns the counter on (trace enabled, CYCCNT counting from here).
    pub fn start(dcb: &mut DCB, dwt: &mut DWT) -> Self {
        dcb.enable_trace();
        dwt.enable_cycle_counter();
        DwtClock {
            high: Cell::new(0),
            last: Cell::new(DWT::cycle_count()),
        }
    }
}

impl Clock for DwtClock {
    #[inline(always)]
    fn now(&self) -> u64 {
        let c = DWT::cycle_count();
        if c < self.last.get() {
            self.high.set(self.high.get() + 1);
        }
        self.last.set(c);
        (u64::from(self.high.get()) << 32) | u64::from(c)
    }
}

/// RTT channel 0 ("Terminal"), blocking when full so that no line is lost: without a probe
/// reading it the firmware waits at the first full buffer. [`Rtt::init`] once at boot; the
/// panic handlers write through a fresh `Rtt` to the same channel.
pub struct Rtt;

impl Rtt {
    /// Sets up the channel (a 4 KiB buffer); once, before any output.
    pub fn init() -> Self {
        rtt_target::rtt_init_print!(rtt_target::ChannelMode::BlockIfFull, 4096);
        Rtt
    }
}

impl Console for Rtt {
    fn write(&mut self, bytes: &[u8]) {
        if let Ok(s) = core::str::from_utf8(bytes) {
            rtt_target::rprint!("{}", s);
        }
    }
    fn halt(&mut self, _success: bool) -> ! {
        loop {
            cortex_m::asm::bkpt();
        }
    }
}

/// The robot's side of the loop: where a camera driver fills the observation and where the
/// actions go. The buffers' layout is the model's: `frames` holds `n_obs` frames of
/// `frame_size x frame_size x 3` u8 (HWC, RGB, oldest first), `low_dim` `n_obs` low-dimensional
/// states in the dataset's units (Push-T: the agent's position in pixels), `actions`
/// `horizon x action_dim` values in the dataset's units.
pub trait Io {
    /// Fills the observation for action chunk `chunk`.
    fn capture(&mut self, chunk: u64, frames: &mut [u8], low_dim: &mut [f32]);
    /// Sends action chunk `chunk` to the actuators (diffusion policies execute the first few
    /// rows, from index `n_obs - 1`, before planning again).
    fn apply(&mut self, chunk: u64, actions: &[f32]);
}

/// What a board says about itself in the banner.
#[derive(Clone, Copy, Debug)]
pub struct BoardInfo {
    pub part: &'static str,
    pub flash_bytes: usize,
    pub ram_bytes: usize,
    /// The core clock the DWT counts, Hz.
    pub core_hz: u32,
}

/// The board loop: the banner and the counter's line, the DSP self-test, the boot self-check
/// (the test observation's actions against the host core's, bit for bit), then for every
/// chunk: `io.capture`, `Policy::act` timed (`meas`), `io.apply`, the actions (`out`) and a
/// readable line; after the first chunk, the per-operation cycle table and the stack's
/// high-water mark.
pub fn run<I: Io>(info: BoardInfo, clock: &DwtClock, io: &mut I, out: &mut Out<Rtt>) -> ! {
    let policy = run::policy(out);
    let _ = line::write_banner(
        out,
        info.part,
        info.flash_bytes,
        info.ram_bytes,
        run::precision(&policy),
    );
    let _ = line::write_clock(out, u64::from(info.core_hz), "dwt");
    run::dsp_selftest(out);
    let (Some(mut memory), Some(frames)) =
        (crate::take_memory(), crate::embedded::take_frame_buffer())
    else {
        fail(out, "memory", &"taken twice")
    };
    run::self_check(&policy, frames, &mut memory, out);

    let mhz = f64::from(info.core_hz) / 1e6;
    let mut chunk = 0u64;
    loop {
        io.capture(chunk, frames, memory.low_dim);
        let c = Chunk {
            frames,
            seed: chunk,
            sampler: SAMPLER,
            time_encoder: chunk == 0,
        };
        let meas = run::timed_chunk(&policy, clock, &c, &mut memory, out);
        io.apply(chunk, memory.actions);
        let index = chunk as usize;
        let _ = line::write_meas(out, &Meas { index, ..meas });
        let _ = line::write_out(out, index, memory.actions);
        let _ = writeln!(
            out,
            "chunk {chunk}: {} cycles, {:.1} ms at {mhz:.0} MHz",
            meas.act,
            meas.act as f64 / mhz * 1e-3
        );
        if chunk == 0 {
            run::profile(&policy, clock, &c, &mut memory, out);
            let (low, top) = stack::bounds();
            let _ = line::write_mem(out, stack::used(), top - low);
        }
        chunk = chunk.wrapping_add(1);
    }
}
