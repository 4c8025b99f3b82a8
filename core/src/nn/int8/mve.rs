//! Helium (MVE, Armv8.1-M: the Cortex-M55 and M85) for the int8 products' blocked loop: the
//! same [`super::dsp::rows_x4`] results, bit for bit, from the same packed quads (no layout of
//! its own, so the scratch sizes and the model file are the same on every target).
//!
//! A block of four groups takes, against one weight row:
//! - one `VLDRB.U8` of the row's 16 bytes, then `VMOVLB.S8` / `VMOVLT.S8`: the four groups'
//!   `SXTB16(w)` and `SXTB16(w, ROR #8)` words side by side, one per 32-bit lane;
//! - per column `j` of the quad, two gathers `VLDRW.U32 [Qa, #8j]` and `[Qa, #8j + 4]` (`Qa`
//!   holds the four groups' addresses in the quad, 32 bytes apart): that column's two packed
//!   words of each group, lane by lane against the weight words;
//! - two `VMLADAVA.S16` per column, summing the eight halfword products into its accumulator.
//!
//! 21 instructions (with the loop's `LE`) for 64 MACs, against 60 with SMLAD. The last
//! `groups % 4` groups run the same sequence under a tail predicate (`VCTP`), whose inactive
//! lanes read no memory and load zeros.
//!
//! The Linear layers' two rows against one packed column ([`dot_2x1`]) take four groups of the
//! column in one de-interleaving load pair (`VLD20`/`VLD21`: the groups' first words in one
//! register, their second words in another), each row's 16 bytes widened as above, and four
//! `VMLADAVA.S16`: 13 instructions for 32 MACs, against 24 with SMLAD.
//!
//! The sums are the same integers in another order; i32 addition wraps, so they are the same
//! bits (`dsp::arm_matches_portable` checks both kernels at boot).
//!
//! Only built where the core's build script sets `crossway_mve` (with `crossway_dsp`).
#![allow(unsafe_code)]

use core::arch::asm;

use super::dsp::{OutputRows, WeightRows};

/// `acc + [r0 . c, r1 . c]` over the first `4 (col.len() / 8)` groups, as
/// [`super::dsp::dot_2x1_groups`]: two rows of `4 groups` bytes against one packed column of
/// `2 groups` words, `groups` a multiple of 4 (the caller runs the rest on the DSP kernel).
#[inline(always)]
pub fn dot_2x1(r0: &[u8], r1: &[u8], col: &[i32], acc: [i32; 2]) -> [i32; 2] {
    let blocks = col.len() / 8;
    assert!(col.len() % 8 == 0 && r0.len() >= 16 * blocks && r1.len() >= 16 * blocks);
    let [mut a0, mut a1] = acc;
    // SAFETY: `blocks` iterations each read 16 bytes of each row (VLDRB, no alignment) and 8
    // words of `col` (VLD20/VLD21, word-aligned `[i32]`), inside the lengths asserted above.
    // Registers only (q0-q3, declared as d0-d7); VPR untouched; no stores, no stack.
    unsafe {
        asm!(
            "wls lr, {n}, 3f",
            "2:",
            "vld20.32 {{q0, q1}}, [{cp}]",
            "vld21.32 {{q0, q1}}, [{cp}]!",
            "vldrb.u8 q2, [{p0}], #16",
            "vmovlb.s8 q3, q2",
            "vmladava.s16 r0, q3, q0",
            "vmovlt.s8 q3, q2",
            "vmladava.s16 r0, q3, q1",
            "vldrb.u8 q2, [{p1}], #16",
            "vmovlb.s8 q3, q2",
            "vmladava.s16 r2, q3, q0",
            "vmovlt.s8 q3, q2",
            "vmladava.s16 r2, q3, q1",
            "le lr, 2b",
            "3:",
            n = in(reg) blocks,
            cp = inout(reg) col.as_ptr() => _,
            p0 = inout(reg) r0.as_ptr() => _,
            p1 = inout(reg) r1.as_ptr() => _,
            inout("r0") a0,
            inout("r2") a1,
            out("lr") _,
            out("d0") _,
            out("d1") _,
            out("d2") _,
            out("d3") _,
            out("d4") _,
            out("d5") _,
            out("d6") _,
            out("d7") _,
            options(nostack, readonly),
        );
    }
    [a0, a1]
}

/// The state of [`run_rows`]'s row loop, in memory: the asm holds one register for it.
#[repr(C)]
struct RowJob {
    w: *const u8,
    row_step: usize,
    bias: *const u8,
    out: *mut i32,
    out_step: usize,
    rows: usize,
    quad: *const i32,
    /// `groups / 4`: the unpredicated blocks.
    blocks: usize,
    /// `groups % 4`: the predicated tail's groups.
    rest: usize,
}

/// [`super::dsp::rows_x4`] on Helium: checks every bound again (as the DSP kernel does), fills
/// in the [`RowJob`] and runs [`run_rows`].
#[inline(always)]
pub fn rows_x4(w: WeightRows<'_>, groups: usize, quad: &[i32], out: OutputRows<'_>) {
    let WeightRows {
        w,
        rows,
        row_step,
        bias,
    } = w;
    let OutputRows {
        acc,
        stride: out_stride,
    } = out;
    let bias = bias.as_bytes();
    assert!(rows > 0 && groups > 0 && quad.len() == 8 * groups);
    assert!((rows - 1) * row_step + 4 * groups <= w.len() && 4 * rows <= bias.len());
    assert!((rows - 1) * out_stride + 4 <= acc.len());
    let mut job = RowJob {
        w: w.as_ptr(),
        row_step,
        bias: bias.as_ptr(),
        out: acc.as_mut_ptr(),
        out_step: 4 * out_stride,
        rows,
        quad: quad.as_ptr(),
        blocks: groups / 4,
        rest: groups % 4,
    };
    // SAFETY: `job` is the one `run_rows` asks for: its pointers come from `w`, `bias`, `quad`
    // and `acc`, which the assertions above show hold every row, bias, quad word and output it
    // names, `acc`'s `&mut` makes the outputs exclusive, and all four outlive the call.
    unsafe { run_rows(&mut job) }
}

/// [`rows_x4`]'s loop over `job.rows` rows.
///
/// # Safety
///
/// For every `o < job.rows`: `job.bias + 4 o` holds 4 readable bytes, `job.w + o job.row_step`
/// `4 (4 blocks + rest)` readable bytes, `job.out + o job.out_step / 4` four writable `i32`
/// that nothing else accesses during the call; `job.quad` is a word-aligned readable `[i32]` of
/// `8 (4 blocks + rest)` words, `rest < 4`.
// One copy of the loop serves every caller; a call is a few instructions.
#[inline(never)]
unsafe fn run_rows(job: &mut RowJob) {
    // SAFETY: per row the loop reads 4 bias bytes (LDR, unaligned allowed), the row's
    // `16 blocks` bytes (VLDRB, no alignment) and, under the byte predicate, its last
    // `4 rest`; it gathers the quad's words (VLDRW, word-aligned) at `quad + 32 g + 4 i` for
    // groups `g < 4 blocks + rest` (the tail's lanes past `rest` are predicated off and read
    // nothing), then writes four words at `out + o out_step` bytes (STR, word-aligned). The
    // function's contract keeps all of these inside memory it may read and write. `job` is
    // only read and written through r1. The accumulators are even registers (VMLADAVA's
    // rule); q0-q4 (d0-d9) are declared clobbered, VPR is caller-saved in the AAPCS and this
    // function holds nothing in it; no stack.
    unsafe {
        asm!(
            "mov r12, #128",
            "3:",
            // The four groups' addresses in the quad: quad + 32 [0, 1, 2, 3].
            "ldr r5, [r1, #24]",
            "mov r10, #0",
            "vidup.u32 q1, r10, #1",
            "vshl.i32 q1, q1, #5",
            "vadd.i32 q0, q1, r5",
            // The row's bias in the four accumulators.
            "ldr r5, [r1, #8]",
            "ldr r0, [r5], #4",
            "str r5, [r1, #8]",
            "mov r2, r0",
            "mov r4, r0",
            "mov r8, r0",
            "ldr r3, [r1]",
            "ldr r5, [r1, #28]",
            "wls lr, r5, 5f",
            // Four groups an iteration.
            "4:",
            "vldrb.u8 q1, [r3], #16",
            "vmovlb.s8 q2, q1",
            "vmovlt.s8 q3, q1",
            "vldrw.u32 q1, [q0, #0]",
            "vmladava.s16 r0, q2, q1",
            "vldrw.u32 q4, [q0, #4]",
            "vmladava.s16 r0, q3, q4",
            "vldrw.u32 q1, [q0, #8]",
            "vmladava.s16 r2, q2, q1",
            "vldrw.u32 q4, [q0, #12]",
            "vmladava.s16 r2, q3, q4",
            "vldrw.u32 q1, [q0, #16]",
            "vmladava.s16 r4, q2, q1",
            "vldrw.u32 q4, [q0, #20]",
            "vmladava.s16 r4, q3, q4",
            "vldrw.u32 q1, [q0, #24]",
            "vmladava.s16 r8, q2, q1",
            "vldrw.u32 q4, [q0, #28]",
            "vmladava.s16 r8, q3, q4",
            "vadd.i32 q0, q0, r12",
            "le lr, 4b",
            "5:",
            // The last 1 to 3 groups under a tail predicate: weight bytes past 4 rest and
            // gather lanes past rest are off (zeros, no access).
            "ldr r5, [r1, #32]",
            "cbz r5, 6f",
            "lsl r10, r5, #2",
            "vctp.8 r10",
            "vpst",
            "vldrbt.u8 q1, [r3]",
            "vmovlb.s8 q2, q1",
            "vmovlt.s8 q3, q1",
            "vctp.32 r5",
            "vpstttt",
            "vldrwt.u32 q1, [q0, #0]",
            "vmladavat.s16 r0, q2, q1",
            "vldrwt.u32 q4, [q0, #4]",
            "vmladavat.s16 r0, q3, q4",
            "vpstttt",
            "vldrwt.u32 q1, [q0, #8]",
            "vmladavat.s16 r2, q2, q1",
            "vldrwt.u32 q4, [q0, #12]",
            "vmladavat.s16 r2, q3, q4",
            "vpstttt",
            "vldrwt.u32 q1, [q0, #16]",
            "vmladavat.s16 r4, q2, q1",
            "vldrwt.u32 q4, [q0, #20]",
            "vmladavat.s16 r4, q3, q4",
            "vpstttt",
            "vldrwt.u32 q1, [q0, #24]",
            "vmladavat.s16 r8, q2, q1",
            "vldrwt.u32 q4, [q0, #28]",
            "vmladavat.s16 r8, q3, q4",
            "6:",
            // Store the row's four results, then step the row, output and count.
            "ldr r5, [r1, #12]",
            "str r0, [r5]",
            "str r2, [r5, #4]",
            "str r4, [r5, #8]",
            "str r8, [r5, #12]",
            "ldr r10, [r1, #16]",
            "add r5, r5, r10",
            "str r5, [r1, #12]",
            "ldr r5, [r1]",
            "ldr r10, [r1, #4]",
            "add r5, r5, r10",
            "str r5, [r1]",
            "ldr r5, [r1, #20]",
            "subs r5, r5, #1",
            "str r5, [r1, #20]",
            "bne 3b",
            in("r1") core::ptr::addr_of_mut!(*job),
            out("r0") _,
            out("r2") _,
            out("r3") _,
            out("r4") _,
            out("r5") _,
            out("r8") _,
            out("r10") _,
            out("r12") _,
            out("lr") _,
            out("d0") _,
            out("d1") _,
            out("d2") _,
            out("d3") _,
            out("d4") _,
            out("d5") _,
            out("d6") _,
            out("d7") _,
            out("d8") _,
            out("d9") _,
            options(nostack),
        );
    }
}
