//! Output: whole lines to the target's console (semihosting, RTT), in the firmware protocol
//! (`crossway_firmware_protocol::output`).

use core::fmt;

use crossway_firmware_protocol::output as line;

/// Where a target's lines go, and how it stops.
pub trait Console {
    /// Writes bytes (whole lines, or a full buffer of one long line).
    fn write(&mut self, bytes: &[u8]);
    /// Ends the program: QEMU exits with the status; a board halts.
    fn halt(&mut self, success: bool) -> !;
}

/// Line-buffered output to a [`Console`]: one console write per line, not per fragment
/// (a semihosting call costs a trap to the host).
pub struct Out<C> {
    console: C,
    buf: [u8; 512],
    len: usize,
}

impl<C: Console> Out<C> {
    pub const fn new(console: C) -> Self {
        Out {
            console,
            buf: [0; 512],
            len: 0,
        }
    }

    pub fn flush(&mut self) {
        if self.len > 0 {
            self.console.write(&self.buf[..self.len]);
            self.len = 0;
        }
    }

    /// Flushes and stops the program.
    pub fn halt(&mut self, success: bool) -> ! {
        self.flush();
        self.console.halt(success)
    }
}

impl<C: Console> fmt::Write for Out<C> {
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

/// Prints `PANIC what: e` and stops with a failure.
pub fn fail<C: Console>(out: &mut Out<C>, what: &str, e: &dyn fmt::Display) -> ! {
    let _ = line::write_panic(out, what, e);
    out.halt(false)
}
