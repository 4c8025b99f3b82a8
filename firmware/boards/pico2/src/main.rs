//! The Crossway firmware on a Raspberry Pi Pico 2 (RP2350, Cortex-M33 with the DSP extension):
//! the int8 edge policy read in place from its QSPI flash, at the default 150 MHz.
//!
//! `cargo run --release` in this directory builds it, flashes it with probe-rs through an SWD
//! probe and prints what it says over RTT, in the firmware protocol: the banner, the counter
//! (`clock hz=150000000 counter=dwt`), the boot self-tests, then every action chunk's DWT
//! cycles and actions; after the first, the per-operation cycle table. The loop is the
//! runtime's (`crossway_firmware::board::run`), as on the Nucleo-H743ZI2; this file brings up
//! the chip, and [`PicoIo`] is where a camera and actuators go.
#![no_std]
#![no_main]

use cortex_m_rt::{entry, exception, ExceptionFrame};
use crossway_firmware::board::{self, BoardInfo, DwtClock, Io, Rtt};
use crossway_firmware::{stack, Out};
use crossway_firmware_protocol::pattern;
use rp235x_hal as hal;
use rp235x_hal::clocks::Clock as _;

/// The Pico 2's crystal.
const XTAL_HZ: u32 = 12_000_000;

/// The block the boot ROM needs to run this image (Arm, secure).
#[link_section = ".start_block"]
#[used]
pub static IMAGE_DEF: hal::block::ImageDef = hal::block::ImageDef::secure_exe();

#[panic_handler]
fn panic(info: &core::panic::PanicInfo) -> ! {
    crossway_firmware::fail(&mut Out::new(Rtt), "panic", info)
}

#[exception]
unsafe fn HardFault(ef: &ExceptionFrame) -> ! {
    let at = format_args!("at pc {:#010x}", ef.pc());
    crossway_firmware::fail(&mut Out::new(Rtt), "hard fault", &at)
}

/// The board's camera and actuators: none on a bare Pico 2, so the test observation
/// (`crossway_firmware_protocol::pattern`) and no actions. A camera on the PIO (DVP) or SPI
/// would fill `frames` in `capture`; PWM outputs would take the actions in `apply`.
struct PicoIo;

impl Io for PicoIo {
    fn capture(&mut self, _chunk: u64, frames: &mut [u8], low_dim: &mut [f32]) {
        pattern::fill(frames, low_dim);
    }
    fn apply(&mut self, _chunk: u64, _actions: &[f32]) {}
}

#[entry]
fn main() -> ! {
    stack::paint();
    let mut out = Out::new(Rtt::init());
    let mut cp = cortex_m::Peripherals::take().unwrap();
    let mut pac = hal::pac::Peripherals::take().unwrap();
    let mut watchdog = hal::Watchdog::new(pac.WATCHDOG);
    // The crystal and the system PLL: 150 MHz, the RP2350's rated clock.
    let clocks = match hal::clocks::init_clocks_and_plls(
        XTAL_HZ,
        pac.XOSC,
        pac.CLOCKS,
        pac.PLL_SYS,
        pac.PLL_USB,
        &mut pac.RESETS,
        &mut watchdog,
    ) {
        Ok(c) => c,
        Err(_) => crossway_firmware::fail(&mut out, "clocks", &"the PLLs did not lock"),
    };
    let clock = DwtClock::start(&mut cp.DCB, &mut cp.DWT);
    let info = BoardInfo {
        part: "rp2350",
        flash_bytes: 4096 * 1024,
        ram_bytes: 512 * 1024,
        core_hz: clocks.system_clock.freq().to_Hz(),
    };
    board::run(info, &clock, &mut PicoIo, &mut out)
}
