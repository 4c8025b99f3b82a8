//! The stack's high-water mark: the free stack is painted at boot and scanned at the end.

use core::ptr::addr_of;

const PAINT: u32 = 0xC0DE_5AFE;

extern "C" {
    /// End of .bss/.uninit (cortex-m-rt): the lowest address the stack can grow to.
    static __sheap: u32;
    /// Initial stack pointer: the top of the stack's memory.
    static _stack_start: u32;
}

/// The lowest and the highest address of the stack.
pub fn bounds() -> (usize, usize) {
    (addr_of!(__sheap) as usize, addr_of!(_stack_start) as usize)
}

/// Paints the free stack below the current frame (minus a margin).
#[inline(never)]
#[allow(unsafe_code)]
pub fn paint() {
    let (low, _) = bounds();
    let sp = cortex_m::register::msp::read() as usize - 64;
    let mut p = low.div_ceil(4) * 4;
    while p < sp {
        // SAFETY: between the end of the statics and below the live stack: unused RAM.
        unsafe { core::ptr::write_volatile(p as *mut u32, PAINT) };
        p += 4;
    }
}

/// Bytes of stack ever used: from the top down to the lowest overwritten word.
#[allow(unsafe_code)]
pub fn used() -> usize {
    let (low, top) = bounds();
    let mut p = low.div_ceil(4) * 4;
    // SAFETY: reads of RAM between the statics and the top of the stack.
    while p < top && unsafe { core::ptr::read_volatile(p as *const u32) } == PAINT {
        p += 4;
    }
    top - p
}
