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
        name: "rp2350",
        core: "Cortex-M33",
        flash: 4096 * KIB,
        ram: 512 * KIB,
        ram_note: "SRAM0-7 (striped; the Pico 2's 4 MiB flash)",
        clock_mhz: 150,
    },
    Part {
        name: "stm32u585",
        core: "Cortex-M33",
        flash: 2048 * KIB,
        ram: 768 * KIB,
        ram_note: "SRAM1 + SRAM2 + SRAM3",
        clock_mhz: 160,
    },
    Part {
        name: "mps3-an547",
        core: "Cortex-M55",
        flash: 2048 * KIB,
        ram: 512 * KIB,
        ram_note: "DTCM; the model in the board's 2 MiB SRAM, the code in its ITCM (an FPGA board, not a part)",
        clock_mhz: 32,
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

/// An instruction set the firmware is built for: one target triple, one build, run on every
/// machine of that architecture.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Arch {
    /// Armv7E-M with the single-precision FPU: Cortex-M4F and Cortex-M7.
    #[default]
    Armv7em,
    /// Armv8-M mainline with the DSP extension and the FPU: Cortex-M33 (RP2350, STM32U5,
    /// nRF54); built with `target-cpu=cortex-m33` (firmware/.cargo/config.toml).
    Armv8mMain,
    /// Armv8.1-M mainline: the Cortex-M55 (DSP, FPU, Helium); the same target triple, built
    /// with `target-cpu=cortex-m55` (the runner sets the rustflags). The int8 kernels are the
    /// DSP ones; Helium (MVE) kernels are not written yet.
    Armv81mMain,
}

impl Arch {
    pub const ALL: [Arch; 3] = [Arch::Armv7em, Arch::Armv8mMain, Arch::Armv81mMain];

    /// The Rust target triple.
    pub fn target(self) -> &'static str {
        match self {
            Arch::Armv7em => "thumbv7em-none-eabihf",
            Arch::Armv8mMain | Arch::Armv81mMain => "thumbv8m.main-none-eabihf",
        }
    }
    /// The CPU the build is tuned for, when the target's default is not it (passed as
    /// `-C target-cpu`, overriding firmware/.cargo/config.toml's).
    pub fn target_cpu(self) -> Option<&'static str> {
        match self {
            Arch::Armv81mMain => Some("cortex-m55"),
            Arch::Armv7em | Arch::Armv8mMain => None,
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            Arch::Armv7em => "Armv7E-M",
            Arch::Armv8mMain => "Armv8-M mainline",
            Arch::Armv81mMain => "Armv8.1-M mainline",
        }
    }
    /// The QEMU machines that run this architecture's build.
    pub fn machines(self) -> impl Iterator<Item = Machine> {
        Machine::ALL.into_iter().filter(move |m| m.arch() == self)
    }
}

/// A QEMU machine (`-machine NAME`; its default CPU).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Machine {
    /// MPS2 AN500: Cortex-M7.
    Mps2An500,
    /// MPS2 AN386: Cortex-M4.
    Mps2An386,
    /// MPS2 AN505: Cortex-M33 (with the DSP extension and the FPU; boots in the secure state).
    Mps2An505,
    /// MPS3 AN547: Cortex-M55 (SSE-300; boots in the secure state from its ITCM).
    Mps3An547,
}

impl Machine {
    pub const ALL: [Machine; 4] = [
        Machine::Mps2An500,
        Machine::Mps2An386,
        Machine::Mps2An505,
        Machine::Mps3An547,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Machine::Mps2An500 => "mps2-an500",
            Machine::Mps2An386 => "mps2-an386",
            Machine::Mps2An505 => "mps2-an505",
            Machine::Mps3An547 => "mps3-an547",
        }
    }
    pub fn cpu(self) -> &'static str {
        match self {
            Machine::Mps2An500 => "Cortex-M7",
            Machine::Mps2An386 => "Cortex-M4",
            Machine::Mps2An505 => "Cortex-M33",
            Machine::Mps3An547 => "Cortex-M55",
        }
    }
    pub fn arch(self) -> Arch {
        match self {
            Machine::Mps2An500 | Machine::Mps2An386 => Arch::Armv7em,
            Machine::Mps2An505 => Arch::Armv8mMain,
            Machine::Mps3An547 => Arch::Armv81mMain,
        }
    }
    /// The core clock SysTick counts on this machine in QEMU (the board's FPGA clock).
    pub fn clock_hz(self) -> u64 {
        match self {
            Machine::Mps2An500 | Machine::Mps2An386 => 25_000_000,
            Machine::Mps2An505 => 20_000_000,
            Machine::Mps3An547 => 32_000_000,
        }
    }
    /// Instructions per SysTick tick under `-icount shift=0` (1 ns per instruction).
    pub fn instructions_per_tick(self) -> f64 {
        1e9 / self.clock_hz() as f64
    }

    pub fn by_name(name: &str) -> Result<Machine> {
        match Machine::ALL
            .iter()
            .find(|m| m.name().eq_ignore_ascii_case(name))
        {
            Some(m) => Ok(*m),
            None => bail!(
                "unknown machine {name:?}; use mps2-an500 (Cortex-M7), mps2-an386 (Cortex-M4), \
                 mps2-an505 (Cortex-M33) or mps3-an547 (Cortex-M55)"
            ),
        }
    }
}
