//! The Crossway firmware on a Nucleo-H743ZI2 (STM32H743ZI, Cortex-M7): the int8 edge policy
//! from flash at 480 MHz with the caches on and the hot scratch in DTCM.
//!
//! `cargo run --release` in this directory builds it, flashes it with probe-rs and prints what
//! it says over RTT, in the firmware protocol (`crossway_firmware_protocol::output`): the
//! banner, the counter (`clock hz=480000000 counter=dwt`), the boot self-tests, then every
//! action chunk's DWT cycles and actions; after the first, the per-operation cycle table. The
//! loop is the runtime's (`crossway_firmware::board::run`, the same inference code as under
//! QEMU); this file brings up the chip, `io.rs` is where a camera and actuators go.
#![no_std]
#![no_main]

mod io;

use cortex_m::peripheral::DWT;
use cortex_m_rt::{entry, exception, ExceptionFrame};
use crossway_firmware::board::{self, BoardInfo, DwtClock, Rtt};
use crossway_firmware::{stack, Out};
use stm32h7xx_hal::{pac, prelude::*, rcc};

const CORE_HZ: u32 = 480_000_000;

#[panic_handler]
fn panic(info: &core::panic::PanicInfo) -> ! {
    crossway_firmware::fail(&mut Out::new(Rtt), "panic", info)
}

#[exception]
unsafe fn HardFault(ef: &ExceptionFrame) -> ! {
    let at = format_args!("at pc {:#010x}", ef.pc());
    crossway_firmware::fail(&mut Out::new(Rtt), "hard fault", &at)
}

extern "C" {
    static mut __sdtcm: u32;
    static mut __edtcm: u32;
}

/// Zeroes the `.dtcm` section (build.rs), which cortex-m-rt does not initialize.
fn zero_dtcm() {
    // SAFETY: the linker's bounds of `.dtcm`, 8-aligned; nothing has referenced the statics in
    // it yet (the runtime hands them out later), so plain writes are the first access.
    unsafe {
        let (start, end) = (
            core::ptr::addr_of_mut!(__sdtcm),
            core::ptr::addr_of_mut!(__edtcm),
        );
        let words = (end as usize - start as usize) / 4;
        core::ptr::write_bytes(start, 0, words);
    }
}

#[entry]
fn main() -> ! {
    zero_dtcm();
    stack::paint();
    let mut out = Out::new(Rtt::init());
    let mut cp = cortex_m::Peripherals::take().unwrap();
    let dp = pac::Peripherals::take().unwrap();
    // 480 MHz needs VOS0 (revision V silicon) and PLL1's wide-range VCO (the HAL's iterative
    // strategy; its default medium range stops at 420 MHz); the HAL sets the flash wait states.
    let pwrcfg = dp.PWR.constrain().vos0(&dp.SYSCFG).freeze();
    let ccdr = dp
        .RCC
        .constrain()
        .sys_ck(CORE_HZ.Hz())
        .pll1_strategy(rcc::PllConfigStrategy::Iterative)
        .freeze(pwrcfg, &dp.SYSCFG);
    cp.SCB.enable_icache();
    cp.SCB.enable_dcache(&mut cp.CPUID);
    // The Cortex-M7's DWT is locked after reset.
    DWT::unlock();
    let clock = DwtClock::start(&mut cp.DCB, &mut cp.DWT);
    let info = BoardInfo {
        part: "stm32h743",
        flash_bytes: 2048 * 1024,
        ram_bytes: 512 * 1024,
        core_hz: ccdr.clocks.sys_ck().raw(),
    };
    board::run(info, &clock, &mut io::NucleoIo, &mut out)
}
