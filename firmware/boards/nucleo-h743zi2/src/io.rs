//! The robot's side: where a camera driver fills the observation and where the actions go.
//!
//! The Nucleo-H743ZI2 has neither, so [`NucleoIo`] fills the test observation
//! (`crossway_firmware_protocol::pattern`, the one the boot self-check uses) and drops the
//! actions; replace the two bodies with your drivers (the buffers' layout:
//! `crossway_firmware::board::Io`; docs/boards.md).

use crossway_firmware::board::Io;
use crossway_firmware_protocol::pattern;

/// The board's camera and actuators.
pub struct NucleoIo;

impl Io for NucleoIo {
    /// A DCMI camera would DMA its frame into `frames` here (the buffer is in AXI SRAM, which
    /// the DMA reaches; DTCM it does not), and the arm's encoders would give `low_dim`.
    fn capture(&mut self, _chunk: u64, frames: &mut [u8], low_dim: &mut [f32]) {
        pattern::fill(frames, low_dim);
    }

    /// Timers driving the actuators would take the first rows of `actions` here.
    fn apply(&mut self, _chunk: u64, _actions: &[f32]) {}
}
