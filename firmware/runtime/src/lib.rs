//! `crossway-firmware`: the firmware's one inference loop, shared by every target.
//!
//! A target's `main` (the QEMU harness in `firmware/qemu`, a board crate under
//! `firmware/boards`) is thin: it brings up the chip, provides a [`Clock`] (SysTick under QEMU,
//! the DWT cycle counter on a board) and a [`Console`] (semihosting, RTT), and calls into this
//! crate, which owns the rest:
//!
//! - [`embedded`]: the model file (read in place from flash), the runner's test inputs and the
//!   static buffers, sized by the build script from the model with the host core;
//! - [`console`]: line-buffered output in the firmware protocol, and [`fail`];
//! - [`clock`]: the tick source, and the sampler observer and the profiler that read it;
//! - [`stack`]: the stack high-water mark;
//! - [`run`]: the runner's test inputs (timed, then profiled), a board's boot self-check and
//!   its timed action chunks;
//! - `board` (feature `board`): what the boards share: the DWT clock, RTT output and the
//!   camera loop over an `Io` (capture, apply).
//!
//! Every target runs the core's `Policy` through its API only (`new`, `scratch_len`,
//! `encode`, `act`, `profile`), so the model file alone says whether a part runs in f32 or
//! int8. docs/boards.md says how a firmware of one's own uses it.
#![no_std]
#![deny(unsafe_code)]

#[cfg(feature = "board")]
pub mod board;
pub mod clock;
pub mod console;
pub mod embedded;
pub mod run;
pub mod stack;

pub use clock::Clock;
pub use console::{fail, Console, Out};
#[cfg(feature = "board")]
pub use embedded::take_frame_buffer;
pub use embedded::{take_memory, Memory};
