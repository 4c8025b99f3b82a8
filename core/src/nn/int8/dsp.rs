//! The three Armv7E-M DSP instructions the int8 kernels are built on, with portable twins.
//!
//! - `sxtb16(x)`: sign-extends bytes 0 and 2 of `x` into the low and high halfwords;
//! - `sxtb16_ror8(x)`: the same for bytes 1 and 3 (`SXTB16 Rd, Rm, ROR #8`);
//! - `smlad(a, b, acc)`: `acc + a.lo * b.lo + a.hi * b.hi` on signed halfwords, wrapping.
//!
//! On `thumbv7em`, and on `thumbv8m.main` for a CPU with the DSP extension such as the
//! Cortex-M33 (the build script sets `crossway_dsp`), each is one instruction through
//! `asm!`; LLVM does not form SXTB16 from safe code, and forms SMLAD only from pairs of 16-bit
//! loads, which int8 weights in flash are not. Everywhere else the portable versions below run;
//! they give the same bits for every input (the firmware's bit-exact test runs the Arm ones,
//! the unit tests check the portable ones against the definition).

use super::I32Slice;

/// Sign-extends bytes 0 and 2 of `x` into two halfwords.
#[inline(always)]
pub fn sxtb16(x: u32) -> u32 {
    #[cfg(crossway_dsp)]
    {
        arm::sxtb16(x)
    }
    #[cfg(not(crossway_dsp))]
    {
        portable::sxtb16(x)
    }
}

/// Sign-extends bytes 1 and 3 of `x` into two halfwords.
#[inline(always)]
pub fn sxtb16_ror8(x: u32) -> u32 {
    #[cfg(crossway_dsp)]
    {
        arm::sxtb16_ror8(x)
    }
    #[cfg(not(crossway_dsp))]
    {
        portable::sxtb16(x.rotate_right(8))
    }
}

/// `acc + a.lo * b.lo + a.hi * b.hi` (signed halfwords), wrapping like SMLAD.
#[inline(always)]
pub fn smlad(a: u32, b: u32, acc: i32) -> i32 {
    #[cfg(crossway_dsp)]
    {
        arm::smlad(a, b, acc)
    }
    #[cfg(not(crossway_dsp))]
    {
        portable::smlad(a, b, acc)
    }
}

/// `bias + row . column_j` for the four columns of `quad` over `groups` groups of four: `row`
/// holds `4 groups` int8 weights, `quad` four packed columns interleaved, eight words a group
/// (`mat_mult` docs). On Arm this is one row of [`rows_x4`]'s assembly.
#[inline(always)]
pub fn dot_1x4_groups(row: &[u8], quad: &[i32], groups: usize, bias: i32) -> [i32; 4] {
    let (row, quad) = (&row[..4 * groups], &quad[..8 * groups]);
    if groups == 0 {
        return [bias; 4];
    }
    #[cfg(crossway_dsp)]
    {
        let (bias, mut out) = (bias.to_le_bytes(), [0i32; 4]);
        let w = WeightRows {
            w: row,
            rows: 1,
            row_step: 0,
            bias: I32Slice { bytes: &bias },
        };
        let out_rows = OutputRows {
            acc: &mut out,
            stride: 4,
        };
        arm::rows_x4(w, groups, quad, out_rows);
        out
    }
    #[cfg(not(crossway_dsp))]
    {
        portable::dot_1x4(portable::words(row), quad, [bias; 4])
    }
}

/// `acc + w . (x0, x1)`: four weight bytes (one word) against one group of a packed column
/// (its two words), two SMLADs.
#[inline(always)]
pub fn dot4(w: u32, x0: u32, x1: u32, acc: i32) -> i32 {
    smlad(sxtb16_ror8(w), x1, smlad(sxtb16(w), x0, acc))
}

/// `acc + [r0 . c, r1 . c]` over `groups` groups of four: two int8 rows of `4 groups` bytes
/// against one packed column of `2 groups` words (the Linear layers: on Arm 2 LDR, 4 SXTB16,
/// one LDRD and 4 SMLAD per eight MACs).
#[inline(always)]
pub fn dot_2x1_groups(r0: &[u8], r1: &[u8], col: &[i32], groups: usize, acc: [i32; 2]) -> [i32; 2] {
    let (r0, r1, col) = (&r0[..4 * groups], &r1[..4 * groups], &col[..2 * groups]);
    if groups == 0 {
        return acc;
    }
    // Helium takes the groups in fours, the DSP kernel the rest.
    #[cfg(crossway_mve)]
    let (r0, r1, col, acc) = {
        let full = groups / 4 * 4;
        let acc = super::mve::dot_2x1(r0, r1, &col[..2 * full], acc);
        if full == groups {
            return acc;
        }
        (&r0[4 * full..], &r1[4 * full..], &col[2 * full..], acc)
    };
    #[cfg(crossway_dsp)]
    {
        arm::dot_2x1(r0, r1, col, acc)
    }
    #[cfg(not(crossway_dsp))]
    {
        portable::dot_2x1(r0, r1, col, acc)
    }
}

/// The weight side of a blocked product, in the manner of CMSIS-NN's parameter structs
/// (`cmsis_nn_dims`, `cmsis_nn_conv_params`): `rows` int8 weight rows in `w`, row `o` starting
/// at byte `o * row_step`, each with its int32 bias `bias.get(o)`. How many bytes of a row are
/// read is the kernel's to say ([`rows_x4`]: `4 groups`; `mat_mult`'s `rows_times_columns`:
/// `row_step`, a dense weight matrix).
#[derive(Clone, Copy, Debug)]
pub struct WeightRows<'a> {
    /// The weight bytes, one int8 value each (weights in flash).
    pub w: &'a [u8],
    /// Number of rows (output channels).
    pub rows: usize,
    /// Bytes from the start of one row to the next's (`k`, the row length, in a dense matrix).
    pub row_step: usize,
    /// One bias a row (at least `rows` of them).
    pub bias: I32Slice<'a>,
}

/// Where a blocked product writes: the results of row `o` go to `acc[o * stride..]` (an
/// output channel of a feature map `stride` values long), at offsets the kernel says.
#[derive(Debug)]
pub struct OutputRows<'a> {
    /// The int32 accumulators.
    pub acc: &'a mut [i32],
    /// Words from one row's results to the next's.
    pub stride: usize,
}

/// `acc[o * stride + j] = bias[o] + row_o . column_j` for the `rows` rows of `w` (row `o` at
/// byte `o * row_step`, each read for `4 groups` bytes) against all four columns of `quad`
/// (`8 groups` words), the four results of a row stored side by side at `acc[o * stride..]`
/// (`out`). On Arm the row loop runs inside the asm too, so a row costs about 25 instructions
/// around its products instead of the 80 a Rust loop around [`dot_1x4_groups`] spends saving
/// and restoring the registers the asm takes.
#[inline(always)]
pub fn rows_x4(w: WeightRows<'_>, groups: usize, quad: &[i32], out: OutputRows<'_>) {
    let (rows, row_step, out_stride) = (w.rows, w.row_step, out.stride);
    if rows == 0 {
        return;
    }
    let quad = &quad[..8 * groups];
    // Every access of the loops below, checked once.
    let _ = &w.w[(rows - 1) * row_step..(rows - 1) * row_step + 4 * groups];
    let _ = &w.bias.as_bytes()[..4 * rows];
    let _ = &out.acc[(rows - 1) * out_stride..(rows - 1) * out_stride + 4];
    #[cfg(crossway_mve)]
    if groups > 0 {
        super::mve::rows_x4(w, groups, quad, out);
        return;
    }
    #[cfg(crossway_dsp)]
    if groups > 0 {
        arm::rows_x4(w, groups, quad, out);
        return;
    }
    for o in 0..rows {
        let row = &w.w[o * row_step..o * row_step + 4 * groups];
        let r = dot_1x4_groups(row, quad, groups, w.bias.get(o));
        out.acc[o * out_stride..o * out_stride + 4].copy_from_slice(&r);
    }
}

/// Runs the Arm instructions and assembly loops against their portable twins on `cases`
/// pseudo-random inputs (group counts 1 to 24, 1 to 5 rows, odd row and output strides): the
/// first case that differs, if any. The firmware runs it at boot, so every QEMU run checks the
/// assembly directly, not only through a model's outputs.
#[cfg(crossway_dsp)]
pub fn arm_matches_portable(cases: u32) -> Result<(), u32> {
    let mut seed = 0x2545_f491u32;
    let mut next = || {
        seed ^= seed << 13;
        seed ^= seed >> 17;
        seed ^= seed << 5;
        seed
    };
    for case in 0..cases {
        let (a, b, c) = (next(), next(), next() as i32);
        if arm::sxtb16(a) != portable::sxtb16(a)
            || arm::sxtb16_ror8(a) != portable::sxtb16(a.rotate_right(8))
            || arm::smlad(a, b, c) != portable::smlad(a, b, c)
        {
            return Err(case);
        }
        let (g, rows) = (1 + case as usize % 24, 1 + case as usize % 5);
        let step = 4 * g + case as usize % 3;
        let out_stride = 4 + case as usize % 4;
        let mut w = [0u8; 5 * (4 * 24 + 2) + 4 * 24];
        let mut quad = [0i32; 8 * 24];
        w.iter_mut().for_each(|v| *v = next() as u8);
        quad.iter_mut().for_each(|v| *v = next() as i32);
        let (row, quad) = (&w[..4 * g], &quad[..8 * g]);
        let want = portable::dot_1x4(portable::words(row), quad, [c; 4]);
        if dot_1x4_groups(row, quad, g, c) != want {
            return Err(case);
        }
        let (r1, col) = (&w[4 * g..8 * g], &quad[..2 * g]);
        let want = portable::dot_2x1(row, r1, col, [c, !c]);
        // The DSP loop alone, then the public kernel (Helium's blocks and the DSP rest, where
        // there is Helium).
        if arm::dot_2x1(row, r1, col, [c, !c]) != want
            || dot_2x1_groups(row, r1, col, g, [c, !c]) != want
        {
            return Err(case);
        }
        let bias: [u8; 20] = core::array::from_fn(|i| w[i * 7 % w.len()]);
        let mut got = [0i32; 5 * 8];
        let weights = WeightRows {
            w: &w,
            rows,
            row_step: step,
            bias: I32Slice { bytes: &bias },
        };
        let out = OutputRows {
            acc: &mut got,
            stride: out_stride,
        };
        arm::rows_x4(weights, g, quad, out);
        // Helium's blocked loop, where there is one, on the same case.
        #[cfg(crossway_mve)]
        let mut got_mve = [0i32; 5 * 8];
        #[cfg(crossway_mve)]
        super::mve::rows_x4(
            weights,
            g,
            quad,
            OutputRows {
                acc: &mut got_mve,
                stride: out_stride,
            },
        );
        for o in 0..rows {
            let bo = i32::from_le_bytes([
                bias[4 * o],
                bias[4 * o + 1],
                bias[4 * o + 2],
                bias[4 * o + 3],
            ]);
            let row = &w[o * step..o * step + 4 * g];
            let want = portable::dot_1x4(portable::words(row), quad, [bo; 4]);
            if got[o * out_stride..o * out_stride + 4] != want {
                return Err(case);
            }
            #[cfg(crossway_mve)]
            if got_mve[o * out_stride..o * out_stride + 4] != want {
                return Err(case);
            }
        }
    }
    Ok(())
}

/// Two signed halfwords in one word, `lo` in bits 0..16.
#[inline(always)]
pub fn pack16(lo: i32, hi: i32) -> u32 {
    (lo as u16 as u32) | ((hi as u16 as u32) << 16)
}

#[cfg_attr(crossway_dsp, allow(dead_code))]
mod portable {
    #[inline(always)]
    pub fn sxtb16(x: u32) -> u32 {
        let lo = x as u8 as i8 as i16 as u16 as u32;
        let hi = (x >> 16) as u8 as i8 as i16 as u16 as u32;
        lo | (hi << 16)
    }

    #[inline(always)]
    pub fn smlad(a: u32, b: u32, acc: i32) -> i32 {
        let lo = (a as i16 as i32) * (b as i16 as i32);
        let hi = ((a >> 16) as i16 as i32) * ((b >> 16) as i16 as i32);
        acc.wrapping_add(lo).wrapping_add(hi)
    }

    /// The little-endian words of a row of `4 g` bytes.
    #[inline(always)]
    pub fn words(row: &[u8]) -> impl Iterator<Item = u32> + '_ {
        row.chunks_exact(4)
            .map(|w| u32::from_le_bytes([w[0], w[1], w[2], w[3]]))
    }

    /// `acc + w . (x0, x1)`, as `super::dot4`.
    #[inline(always)]
    fn dot4(w: u32, x0: i32, x1: i32, acc: i32) -> i32 {
        smlad(
            sxtb16(w.rotate_right(8)),
            x1 as u32,
            smlad(sxtb16(w), x0 as u32, acc),
        )
    }

    #[inline(always)]
    pub fn dot_2x1(r0: &[u8], r1: &[u8], col: &[i32], acc: [i32; 2]) -> [i32; 2] {
        let [mut a0, mut a1] = acc;
        for ((w0, w1), x) in words(r0).zip(words(r1)).zip(col.chunks_exact(2)) {
            a0 = dot4(w0, x[0], x[1], a0);
            a1 = dot4(w1, x[0], x[1], a1);
        }
        [a0, a1]
    }

    #[inline(always)]
    pub fn dot_1x4(row: impl Iterator<Item = u32>, quad: &[i32], acc: [i32; 4]) -> [i32; 4] {
        let mut a = acc;
        for (w, x) in row.zip(quad.chunks_exact(8)) {
            for (j, a) in a.iter_mut().enumerate() {
                *a = dot4(w, x[2 * j], x[2 * j + 1], *a);
            }
        }
        a
    }
}

#[cfg(crossway_dsp)]
#[allow(unsafe_code)]
mod arm {
    use super::{OutputRows, WeightRows};
    use core::arch::asm;

    /// One group of the 1 x 4 product: a row word widened by SXTB16 twice, four LDRD of the
    /// quad, eight SMLAD (operands `w e xa xb` scratch, `wp cp` advanced, `a0..a3` summed).
    macro_rules! group_1x4 {
        () => {
            concat!(
                "ldr {w}, [{wp}], #4\n",
                "ldrd {xa}, {xb}, [{cp}], #8\n",
                "sxtb16 {e}, {w}\n",
                "sxtb16 {w}, {w}, ror #8\n",
                "smlad {a0}, {e}, {xa}, {a0}\n",
                "smlad {a0}, {w}, {xb}, {a0}\n",
                "ldrd {xa}, {xb}, [{cp}], #8\n",
                "smlad {a1}, {e}, {xa}, {a1}\n",
                "smlad {a1}, {w}, {xb}, {a1}\n",
                "ldrd {xa}, {xb}, [{cp}], #8\n",
                "smlad {a2}, {e}, {xa}, {a2}\n",
                "smlad {a2}, {w}, {xb}, {a2}\n",
                "ldrd {xa}, {xb}, [{cp}], #8\n",
                "smlad {a3}, {e}, {xa}, {a3}\n",
                "smlad {a3}, {w}, {xb}, {a3}",
            )
        };
    }

    /// Two rows against one packed column; all three hold `g > 0` groups (checked).
    #[inline(always)]
    pub fn dot_2x1(r0: &[u8], r1: &[u8], col: &[i32], acc: [i32; 2]) -> [i32; 2] {
        assert!(r0.len() == r1.len() && 2 * r0.len() == 4 * col.len() && col.len() % 2 == 0);
        assert!(!col.is_empty());
        let [mut a0, mut a1] = acc;
        let end = col.as_ptr_range().end;
        // SAFETY: the loop reads one word of each row (LDR, unaligned allowed) and two words of
        // `col` (LDRD, `col` is `[i32]`, word-aligned) per group, until `col`'s end; the
        // assertions give each row four bytes per group. Registers and flags only; no stores.
        unsafe {
            asm!(
                "2:",
                "ldrd {xa}, {xb}, [{cp}], #8",
                "ldr {w}, [{p0}], #4",
                "sxtb16 {e}, {w}",
                "sxtb16 {w}, {w}, ror #8",
                "smlad {a0}, {e}, {xa}, {a0}",
                "smlad {a0}, {w}, {xb}, {a0}",
                "ldr {w}, [{p1}], #4",
                "sxtb16 {e}, {w}",
                "sxtb16 {w}, {w}, ror #8",
                "smlad {a1}, {e}, {xa}, {a1}",
                "smlad {a1}, {w}, {xb}, {a1}",
                "cmp {cp}, {end}",
                "bne 2b",
                p0 = inout(reg) r0.as_ptr() => _,
                p1 = inout(reg) r1.as_ptr() => _,
                cp = inout(reg) col.as_ptr() => _,
                end = in(reg) end,
                a0 = inout(reg) a0,
                a1 = inout(reg) a1,
                w = out(reg) _,
                e = out(reg) _,
                xa = out(reg) _,
                xb = out(reg) _,
                options(nostack, readonly),
            );
        }
        [a0, a1]
    }

    /// The state of [`rows_x4`]'s row loop, in memory: the asm holds one register for it.
    #[repr(C)]
    struct RowJob {
        w: *const u8,
        row_step: usize,
        bias: *const u8,
        out: *mut i32,
        out_step: usize,
        rows: usize,
        quad: *const i32,
        quad_end: *const i32,
        /// `groups % 8`: the groups before the unrolled loop.
        rest: usize,
    }

    /// See [`super::rows_x4`], which checked every bound: `w` holds `rows` rows of `row_step`
    /// bytes, the last readable for `quad.len() / 2` bytes; `bias` `4 rows` bytes; `acc` four
    /// words at each `o * out_stride`; `quad.len()` is a positive multiple of 8. Checks them
    /// again and fills in the [`RowJob`] at the caller, whose parameter structs thus never
    /// cross a call: the loop itself is [`run_rows`], which takes the job's address only.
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
            quad_end: quad.as_ptr_range().end,
            rest: groups % 8,
        };
        // SAFETY: `job` is the one `run_rows` asks for: its pointers come from `w`, `bias`,
        // `quad` and `acc`, which the assertions above show hold every row, bias, quad word and
        // output it names, `acc`'s `&mut` makes the outputs exclusive, and all four outlive the
        // call.
        unsafe { run_rows(&mut job) }
    }

    /// [`rows_x4`]'s loop over `job.rows` rows.
    ///
    /// # Safety
    ///
    /// For every `o < job.rows`: `job.bias + 4 o` holds 4 readable bytes, `job.w + o
    /// job.row_step` `4 (quad_end - quad) / 8` readable bytes, `job.out + o job.out_step / 4`
    /// four writable `i32` that nothing else accesses during the call; `job.quad .. quad_end`
    /// is a readable `[i32]` of a positive multiple of 8 words, `job.rest` its group count
    /// modulo 8.
    // One copy of the loop (about 1.3 KB) serves every caller; a call is a few instructions.
    #[inline(never)]
    unsafe fn run_rows(job: &mut RowJob) {
        // SAFETY: per row the loop reads 4 bias bytes (LDR, unaligned allowed), `4 groups`
        // bytes of the row from `w + o row_step` (LDR) and the whole quad (LDRD, word-aligned
        // `[i32]`), then writes four words at `out + o out_step` bytes (STR, word-aligned),
        // for `o < rows`; the function's contract keeps all of these inside memory it may
        // read and write. `job` is only read and written through `jp`. Registers and flags
        // only besides those; no stack.
        unsafe {
            asm!(
                "3:",
                "ldr {w}, [{jp}, #8]",
                "ldr {a0}, [{w}], #4",
                "str {w}, [{jp}, #8]",
                "mov {a1}, {a0}",
                "mov {a2}, {a0}",
                "mov {a3}, {a0}",
                "ldr {wp}, [{jp}]",
                "ldr {cp}, [{jp}, #24]",
                "ldr {end}, [{jp}, #28]",
                // The groups past a multiple of 8: 1, 2 and 4 of them by the count's bits.
                "ldr {w}, [{jp}, #32]",
                "tst {w}, #1",
                "beq 6f",
                group_1x4!(),
                "6:",
                "ldr {w}, [{jp}, #32]",
                "tst {w}, #2",
                "beq 7f",
                group_1x4!(),
                group_1x4!(),
                "7:",
                "ldr {w}, [{jp}, #32]",
                "tst {w}, #4",
                "beq 4f",
                group_1x4!(),
                group_1x4!(),
                group_1x4!(),
                group_1x4!(),
                "4:",
                "cmp {cp}, {end}",
                "beq 5f",
                // Eight groups an iteration.
                "2:",
                group_1x4!(),
                group_1x4!(),
                group_1x4!(),
                group_1x4!(),
                group_1x4!(),
                group_1x4!(),
                group_1x4!(),
                group_1x4!(),
                "cmp {cp}, {end}",
                "bne 2b",
                "5:",
                // Store the row's four results, then step the row, output and count.
                "ldr {w}, [{jp}, #12]",
                "str {a0}, [{w}]",
                "str {a1}, [{w}, #4]",
                "str {a2}, [{w}, #8]",
                "str {a3}, [{w}, #12]",
                "ldr {e}, [{jp}, #16]",
                "add {w}, {w}, {e}",
                "str {w}, [{jp}, #12]",
                "ldr {w}, [{jp}]",
                "ldr {e}, [{jp}, #4]",
                "add {w}, {w}, {e}",
                "str {w}, [{jp}]",
                "ldr {w}, [{jp}, #20]",
                "subs {w}, {w}, #1",
                "str {w}, [{jp}, #20]",
                "bne 3b",
                jp = in(reg) core::ptr::addr_of_mut!(*job),
                wp = out(reg) _,
                cp = out(reg) _,
                end = out(reg) _,
                a0 = out(reg) _,
                a1 = out(reg) _,
                a2 = out(reg) _,
                a3 = out(reg) _,
                w = out(reg) _,
                e = out(reg) _,
                xa = out(reg) _,
                xb = out(reg) _,
                options(nostack),
            );
        }
    }

    #[inline(always)]
    pub fn sxtb16(x: u32) -> u32 {
        let r: u32;
        // SAFETY: SXTB16 reads and writes only the named registers; no memory, no flags, no
        // stack. The crate builds this module only where the DSP extension is (crossway_dsp).
        unsafe {
            asm!("sxtb16 {r}, {x}", r = lateout(reg) r, x = in(reg) x,
                 options(pure, nomem, nostack, preserves_flags));
        }
        r
    }

    #[inline(always)]
    pub fn sxtb16_ror8(x: u32) -> u32 {
        let r: u32;
        // SAFETY: as `sxtb16`; the rotation is part of the instruction's operand.
        unsafe {
            asm!("sxtb16 {r}, {x}, ror #8", r = lateout(reg) r, x = in(reg) x,
                 options(pure, nomem, nostack, preserves_flags));
        }
        r
    }

    #[inline(always)]
    pub fn smlad(a: u32, b: u32, acc: i32) -> i32 {
        let r: i32;
        // SAFETY: SMLAD reads three registers and writes one; it may set the sticky Q flag on
        // overflow, which nothing in this crate reads, so flags are not declared preserved.
        unsafe {
            asm!("smlad {r}, {a}, {b}, {acc}", r = lateout(reg) r, a = in(reg) a,
                 b = in(reg) b, acc = in(reg) acc, options(pure, nomem, nostack));
        }
        r
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lcg(seed: &mut u64) -> u32 {
        *seed = seed
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        (*seed >> 32) as u32
    }

    /// The instructions' definitions, halfword by halfword, in i64.
    #[test]
    fn the_portable_instructions_follow_their_definitions() {
        let mut seed = 1;
        for _ in 0..100_000 {
            let (x, y, acc) = (lcg(&mut seed), lcg(&mut seed), lcg(&mut seed) as i32);
            let bytes = x.to_le_bytes().map(|b| b as i8 as i64);
            let halves = |w: u32| {
                [
                    (w & 0xffff) as u16 as i16 as i64,
                    (w >> 16) as u16 as i16 as i64,
                ]
            };
            assert_eq!(halves(sxtb16(x)), [bytes[0], bytes[2]]);
            assert_eq!(halves(sxtb16_ror8(x)), [bytes[1], bytes[3]]);
            let (a, b) = (halves(x), halves(y));
            let want = (acc as i64 + a[0] * b[0] + a[1] * b[1]) as i32;
            assert_eq!(smlad(x, y, acc), want);
            let (lo, hi) = (x as u16 as i16 as i32, y as u16 as i16 as i32);
            assert_eq!(halves(pack16(lo, hi)), [lo as i64, hi as i64]);
        }
        // The 1x4 loop: each lane is the dot product of the row with that packed column.
        let row: [u8; 12] = core::array::from_fn(|_| lcg(&mut seed) as u8);
        let quad: [i32; 24] = core::array::from_fn(|_| lcg(&mut seed) as i32);
        let got = dot_1x4_groups(&row, &quad, 3, 5);
        let _: [i32; 3] = core::array::from_fn(|g| {
            i32::from_le_bytes([row[4 * g], row[4 * g + 1], row[4 * g + 2], row[4 * g + 3]])
        });
        // The 2x1 loop: rows `row` and its reverse against lane 0 of the quad as a column.
        let rev: [u8; 12] = core::array::from_fn(|i| row[11 - i]);
        let col: [i32; 6] = core::array::from_fn(|i| quad[8 * (i / 2) + i % 2]);
        let two = dot_2x1_groups(&row, &rev, &col, 3, [5, 6]);
        let dot = |r: &[u8]| -> i64 {
            (0..12)
                .map(|i| {
                    let word = col[2 * (i / 4) + i % 2] as u32;
                    let half = if i % 4 < 2 {
                        word as u16
                    } else {
                        (word >> 16) as u16
                    };
                    r[i] as i8 as i64 * half as i16 as i64
                })
                .sum()
        };
        assert_eq!(two, [(5 + dot(&row)) as i32, (6 + dot(&rev)) as i32]);
        for (j, g) in got.iter().enumerate() {
            let mut want = 5i64;
            for (i, &w) in row.iter().enumerate() {
                let word = quad[8 * (i / 4) + 2 * j + (i % 2)] as u32;
                let half = if i % 4 < 2 {
                    word as u16
                } else {
                    (word >> 16) as u16
                };
                want += w as i8 as i64 * half as i16 as i64;
            }
            assert_eq!(*g, want as i32, "lane {j}");
        }
    }
}
