//! The tick source, and what reads it: the sampler's step timer and the per-operation
//! profiler.

use crossway_core::profile::{Op, Profiler};
use crossway_core::sampler::{Observer, Step};
use crossway_firmware_protocol::output::{self as line, OpLine};

use crate::console::{Console, Out};

/// A monotonic tick counter: SysTick under QEMU (ticks of the core clock, which icount ties to
/// instructions), the DWT cycle counter on a board (core cycles).
pub trait Clock {
    fn now(&self) -> u64;
}

/// Per-step timing from the sampler's observer (called after every scheduler step): the first
/// interval (which includes the encoder) and the sum of the others.
pub struct StepTimer<'c, K> {
    clock: &'c K,
    pub last: u64,
    pub first: u64,
    pub rest: u64,
    pub rest_n: u32,
}

impl<'c, K: Clock> StepTimer<'c, K> {
    /// A timer whose first interval starts now.
    pub fn start(clock: &'c K) -> Self {
        StepTimer {
            clock,
            last: clock.now(),
            first: 0,
            rest: 0,
            rest_n: 0,
        }
    }
}

impl<K: Clock> Observer for StepTimer<'_, K> {
    fn on_step(&mut self, step: Step<'_>) {
        let t = self.clock.now();
        let d = t - self.last;
        if step.index == 0 {
            self.first = d;
        } else {
            self.rest += d;
            self.rest_n += 1;
        }
        self.last = self.clock.now();
    }
}

/// Ticks and MACs by operation class (`crossway_core::profile`).
pub struct OpCounter<'c, K> {
    clock: &'c K,
    start: u64,
    ticks: [u64; Op::ALL.len()],
    macs: [u64; Op::ALL.len()],
    calls: [u32; Op::ALL.len()],
}

impl<'c, K: Clock> OpCounter<'c, K> {
    pub fn new(clock: &'c K) -> Self {
        OpCounter {
            clock,
            start: 0,
            ticks: [0; Op::ALL.len()],
            macs: [0; Op::ALL.len()],
            calls: [0; Op::ALL.len()],
        }
    }

    /// The `prof` line and one `op` line per class that ran.
    pub fn report<C: Console>(&self, out: &mut Out<C>, part: &str, total: u64) {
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

impl<K: Clock> Profiler for OpCounter<'_, K> {
    fn begin(&mut self) {
        self.start = self.clock.now();
    }
    fn end(&mut self, op: Op, macs: u64) {
        let i = op.index();
        self.ticks[i] += self.clock.now() - self.start;
        self.macs[i] += macs;
        self.calls[i] += 1;
    }
}
