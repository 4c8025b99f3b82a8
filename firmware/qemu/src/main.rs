//! The firmware's main for QEMU's mps2 machines: runs the runner's test inputs through the
//! runtime (`crossway-firmware`) and reports the outputs (f32 bit patterns) and measurements
//! over semihosting.
//!
//! Built and run by the host runner (`crossway-firmware-sim`, `firmware-sim/src/`) under
//! `qemu-system-arm -icount shift=0`, where SysTick counts instructions, not cycles: the
//! calibration line ties one to the other. A panic or hard fault prints a `PANIC` line and
//! exits QEMU with a failure status.
#![no_std]
#![no_main]

use core::sync::atomic::{AtomicU32, Ordering};

use cortex_m::peripheral::{syst::SystClkSource, SYST};
use cortex_m_rt::{entry, exception, ExceptionFrame};
use cortex_m_semihosting::{debug, hio};
use crossway_firmware::{run, stack, Clock, Console, Out};
use crossway_firmware_protocol::output as line;

mod part {
    include!(concat!(env!("OUT_DIR"), "/part.rs"));
}

// ---- timing -------------------------------------------------------------------------------

const RELOAD: u32 = 0x00FF_FFFF;
static WRAPS: AtomicU32 = AtomicU32::new(0);

#[exception]
fn SysTick() {
    WRAPS.fetch_add(1, Ordering::Relaxed);
}

/// SysTick ticks (core clock) since start, wrap-arounds included.
struct SysTickClock;

impl Clock for SysTickClock {
    #[inline(always)]
    fn now(&self) -> u64 {
        loop {
            let w = WRAPS.load(Ordering::Relaxed);
            let v = SYST::get_current();
            if WRAPS.load(Ordering::Relaxed) == w {
                return u64::from(w) * (u64::from(RELOAD) + 1) + u64::from(RELOAD - v);
            }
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

// ---- output -------------------------------------------------------------------------------

/// Semihosting: the host's stdout, and QEMU's exit status.
struct Semihosting;

impl Console for Semihosting {
    fn write(&mut self, bytes: &[u8]) {
        if let Ok(mut h) = hio::hstdout() {
            let _ = h.write_all(bytes);
        }
    }
    fn halt(&mut self, success: bool) -> ! {
        debug::exit(if success {
            debug::EXIT_SUCCESS
        } else {
            debug::EXIT_FAILURE
        });
        loop {
            cortex_m::asm::wfi();
        }
    }
}

#[panic_handler]
fn panic(info: &core::panic::PanicInfo) -> ! {
    crossway_firmware::fail(&mut Out::new(Semihosting), "panic", info)
}

#[exception]
unsafe fn HardFault(ef: &ExceptionFrame) -> ! {
    let at = format_args!("at pc {:#010x}", ef.pc());
    crossway_firmware::fail(&mut Out::new(Semihosting), "hard fault", &at)
}

// ---- main ---------------------------------------------------------------------------------

#[entry]
fn main() -> ! {
    stack::paint();
    let mut out = Out::new(Semihosting);
    let mut cp = cortex_m::Peripherals::take().unwrap();
    cp.SYST.set_clock_source(SystClkSource::Core);
    cp.SYST.set_reload(RELOAD);
    cp.SYST.clear_current();
    cp.SYST.enable_interrupt();
    cp.SYST.enable_counter();
    let clock = SysTickClock;

    let policy = run::policy(&mut out);
    let inputs = run::test_inputs(&policy, &mut out);
    let _ = line::write_banner(
        &mut out,
        part::PART,
        part::FLASH_BYTES,
        part::RAM_BYTES,
        inputs.header.precision,
    );

    // Calibration: a loop of known instruction count against SysTick.
    let t0 = clock.now();
    spin(inputs.header.calib_iters);
    let t1 = clock.now();
    let _ = line::write_calib(&mut out, 2 * u64::from(inputs.header.calib_iters), t1 - t0);

    run::dsp_selftest(&mut out);
    let Some(mut memory) = crossway_firmware::take_memory() else {
        crossway_firmware::fail(&mut out, "memory", &"taken twice")
    };
    run::run_test_inputs(&policy, &clock, &inputs, &mut memory, &mut out);
    #[cfg(feature = "self-check")]
    match crossway_firmware::take_frame_buffer() {
        Some(frames) => run::self_check(&policy, frames, &mut memory, &mut out),
        None => crossway_firmware::fail(&mut out, "memory", &"frames taken twice"),
    }

    let (low, top) = stack::bounds();
    let _ = line::write_mem(&mut out, stack::used(), top - low);
    let _ = line::write_done(&mut out);
    out.halt(true)
}
