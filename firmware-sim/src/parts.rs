//! Real parts the linker regions are sized to, and the QEMU machines that run the firmware.

use anyhow::{bail, Result};

/// A microcontroller: its flash and contiguous RAM (what one linker region can use), its core
/// and its maximum clock (for the millisecond estimate only).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Part {
    pub name: &'static str,
    pub core: &'static str,
    pub flash: usize,
    pub ram: usize,
    /// Which RAM `ram` is.
    pub ram_note: &'static str,
    pub clock_mhz: u32,
}

const KIB: usize = 1024;

/// The parts `--part` accepts; the first is the default.
pub const PARTS: &[Part] = &[
    Part {
        name: "stm32h743",
        core: "Cortex-M7",
        flash: 2048 * KIB,
        ram: 512 * KIB,
        ram_note: "AXI SRAM",
        clock_mhz: 480,
    },
    Part {
        name: "stm32f746",
        core: "Cortex-M7",
        flash: 1024 * KIB,
        ram: 320 * KIB,
        ram_note: "DTCM + SRAM1 + SRAM2",
        clock_mhz: 216,
    },
    Part {
        name: "stm32f407",
        core: "Cortex-M4",
        flash: 1024 * KIB,
        ram: 128 * KIB,
        ram_note: "SRAM1 + SRAM2",
        clock_mhz: 168,
    },
    Part {
        name: "nrf52840",
        core: "Cortex-M4",
        flash: 1024 * KIB,
        ram: 256 * KIB,
        ram_note: "SRAM",
        clock_mhz: 64,
    },
    Part {
        name: "mps2",
        core: "Cortex-M4/M7",
        flash: 4096 * KIB,
        ram: 4096 * KIB,
        ram_note: "the QEMU board's code and data RAM (not a real part)",
        clock_mhz: 25,
    },
];

impl Part {
    pub fn by_name(name: &str) -> Result<Part> {
        match PARTS.iter().find(|p| p.name.eq_ignore_ascii_case(name)) {
            Some(p) => Ok(*p),
            None => bail!(
                "unknown part {name:?}; known parts: {}",
                PARTS.iter().map(|p| p.name).collect::<Vec<_>>().join(", ")
            ),
        }
    }
}

impl Default for Part {
    fn default() -> Self {
        PARTS[0]
    }
}

/// A QEMU machine (`-machine NAME`; its default CPU).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Machine {
    /// MPS2 AN500: Cortex-M7.
    Mps2An500,
    /// MPS2 AN386: Cortex-M4.
    Mps2An386,
}

impl Machine {
    pub const ALL: [Machine; 2] = [Machine::Mps2An500, Machine::Mps2An386];

    pub fn name(self) -> &'static str {
        match self {
            Machine::Mps2An500 => "mps2-an500",
            Machine::Mps2An386 => "mps2-an386",
        }
    }
    pub fn cpu(self) -> &'static str {
        match self {
            Machine::Mps2An500 => "Cortex-M7",
            Machine::Mps2An386 => "Cortex-M4",
        }
    }
    /// SysTick's core clock on QEMU's mps2 boards.
    pub const CLOCK_HZ: u64 = 25_000_000;
    /// Instructions per SysTick tick under `-icount shift=0` (1 ns per instruction).
    pub const NOMINAL_INSTRUCTIONS_PER_TICK: f64 = 1e9 / Self::CLOCK_HZ as f64;

    pub fn by_name(name: &str) -> Result<Machine> {
        match Machine::ALL
            .iter()
            .find(|m| m.name().eq_ignore_ascii_case(name))
        {
            Some(m) => Ok(*m),
            None => bail!(
                "unknown machine {name:?}; use mps2-an500 (Cortex-M7) or mps2-an386 (Cortex-M4)"
            ),
        }
    }
}
