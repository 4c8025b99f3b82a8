//! The inner product every int8 kernel with MACs reduces to: int8 weight rows times columns of
//! `x - zp_x` widened to int16 (im2col), two rows by two columns at a time, four MACs per pair
//! of SMLADs (CMSIS-NN's `arm_nn_mat_mult_kernel_s8_s16` scheme).
//!
//! A **packed column** holds `k` values `c[0..k]` (each in -255..=255) padded with zeros to a
//! multiple of 4, as two words per group of four (held in `i32` scratch, read as bits): `(c[4g], c[4g+2])` and `(c[4g+1], c[4g+3])`
//! (low halfword first). That order matches what `SXTB16` and `SXTB16 ROR #8` make of four
//! weight bytes, so a weight row is read straight from flash, one word per four values, with
//! no reordering of the model's `(out, in...)` layout.

use super::dsp::{pack16, smlad, sxtb16, sxtb16_ror8};

/// Words of one packed column of `k` values.
pub const fn column_words(k: usize) -> usize {
    k.div_ceil(4) * 2
}

/// Writes the values of `values` (then zeros) into a packed column of `out.len() / 2` groups.
#[inline(always)]
pub(crate) fn pack_column(mut values: impl Iterator<Item = i32>, out: &mut [i32]) {
    for w in out.chunks_exact_mut(2) {
        let v0 = values.next().unwrap_or(0);
        let v1 = values.next().unwrap_or(0);
        let v2 = values.next().unwrap_or(0);
        let v3 = values.next().unwrap_or(0);
        w[0] = pack16(v0, v2) as i32;
        w[1] = pack16(v1, v3) as i32;
    }
}

#[inline(always)]
fn word(b: &[u8]) -> u32 {
    u32::from_le_bytes([b[0], b[1], b[2], b[3]])
}

/// The last `k % 4` bytes of a row as a word, zero-filled.
#[inline(always)]
fn tail_word(row: &[u8]) -> u32 {
    let rem = row.chunks_exact(4).remainder();
    let mut b = [0u8; 4];
    b[..rem.len()].copy_from_slice(rem);
    u32::from_le_bytes(b)
}

/// `acc + [r0 . c0, r0 . c1, r1 . c0, r1 . c1]` for int8 rows `r0`, `r1` of `k` bytes and
/// packed columns `c0`, `c1` of [`column_words`]`(k)` words.
#[inline(always)]
pub(crate) fn dot_2x2(r0: &[u8], r1: &[u8], c0: &[i32], c1: &[i32], acc: [i32; 4]) -> [i32; 4] {
    let mut a = acc;
    let k = r0.len();
    let full = k / 4;
    let (r0m, r1m) = (&r0[..4 * full], &r1[..4 * full]);
    let (c0m, c1m) = (&c0[..2 * full], &c1[..2 * full]);
    for (((w0, w1), x0), x1) in r0m
        .chunks_exact(4)
        .zip(r1m.chunks_exact(4))
        .zip(c0m.chunks_exact(2))
        .zip(c1m.chunks_exact(2))
    {
        step_2x2(word(w0), word(w1), x0, x1, &mut a);
    }
    if k % 4 != 0 {
        let (x0, x1) = (&c0[2 * full..2 * full + 2], &c1[2 * full..2 * full + 2]);
        step_2x2(tail_word(r0), tail_word(r1), x0, x1, &mut a);
    }
    a
}

/// Four weights of each of two rows (`w0`, `w1`) times one group of two packed columns.
#[inline(always)]
fn step_2x2(w0: u32, w1: u32, x0: &[i32], x1: &[i32], a: &mut [i32; 4]) {
    let (w0e, w0o, w1e, w1o) = (sxtb16(w0), sxtb16_ror8(w0), sxtb16(w1), sxtb16_ror8(w1));
    let (x00, x01, x10, x11) = (x0[0] as u32, x0[1] as u32, x1[0] as u32, x1[1] as u32);
    a[0] = smlad(w0o, x01, smlad(w0e, x00, a[0]));
    a[1] = smlad(w0o, x11, smlad(w0e, x10, a[1]));
    a[2] = smlad(w1o, x01, smlad(w1e, x00, a[2]));
    a[3] = smlad(w1o, x11, smlad(w1e, x10, a[3]));
}

/// [`dot_2x2`] for rows held as words of four bytes (weights gathered into scratch); the
/// rows have `c0.len() / 2` words.
#[inline(always)]
pub(crate) fn dot_2x2_words(
    r0: &[i32],
    r1: &[i32],
    c0: &[i32],
    c1: &[i32],
    acc: [i32; 4],
) -> [i32; 4] {
    let mut a = acc;
    let g = c0.len() / 2;
    for (((&w0, &w1), x0), x1) in r0[..g]
        .iter()
        .zip(&r1[..g])
        .zip(c0[..2 * g].chunks_exact(2))
        .zip(c1[..2 * g].chunks_exact(2))
    {
        step_2x2(w0 as u32, w1 as u32, x0, x1, &mut a);
    }
    a
}

/// `acc + [r0 . c, r1 . c, r2 . c, r3 . c]`: four rows against one packed column (Linear
/// layers, where a weight is used once).
#[inline(always)]
pub(crate) fn dot_4x1(rows: [&[u8]; 4], c: &[i32], acc: [i32; 4]) -> [i32; 4] {
    let [mut a0, mut a1, mut a2, mut a3] = acc;
    let k = rows[0].len();
    let full = k / 4;
    let [r0, r1, r2, r3] = rows.map(|r| &r[..4 * full]);
    for ((((w0, w1), w2), w3), x) in r0
        .chunks_exact(4)
        .zip(r1.chunks_exact(4))
        .zip(r2.chunks_exact(4))
        .zip(r3.chunks_exact(4))
        .zip(c[..2 * full].chunks_exact(2))
    {
        let (w0, w1, w2, w3) = (word(w0), word(w1), word(w2), word(w3));
        let (x0, x1) = (x[0] as u32, x[1] as u32);
        a0 = smlad(sxtb16_ror8(w0), x1, smlad(sxtb16(w0), x0, a0));
        a1 = smlad(sxtb16_ror8(w1), x1, smlad(sxtb16(w1), x0, a1));
        a2 = smlad(sxtb16_ror8(w2), x1, smlad(sxtb16(w2), x0, a2));
        a3 = smlad(sxtb16_ror8(w3), x1, smlad(sxtb16(w3), x0, a3));
    }
    if k % 4 != 0 {
        let x = &c[2 * full..2 * full + 2];
        let mut out = [a0, a1, a2, a3];
        for (a, r) in out.iter_mut().zip(rows) {
            let w = tail_word(r);
            *a = smlad(
                sxtb16_ror8(w),
                x[1] as u32,
                smlad(sxtb16(w), x[0] as u32, *a),
            );
        }
        return out;
    }
    [a0, a1, a2, a3]
}

/// `acc[o * stride + col(j)] = bias[o] + row_o . column_j` for every output row `o` of `w`
/// (`rows` rows of `k` bytes) and the `n` packed columns `cols` (`0 < n <= 2`), where
/// `col(j)` is `pos[j]`. Rows go two at a time; an odd last row repeats its neighbour's work.
#[inline(always)]
pub(crate) fn rows_times_columns(
    w: &[u8],
    rows: usize,
    k: usize,
    bias: impl Fn(usize) -> i32,
    cols: &[i32],
    pos: [usize; 2],
    n: usize,
    stride: usize,
    acc: &mut [i32],
) {
    let words = column_words(k);
    let (c0, c1) = (&cols[..words], &cols[(n - 1) * words..n * words]);
    let mut o = 0;
    while o < rows {
        let o1 = (o + 1).min(rows - 1);
        let (b0, b1) = (bias(o), bias(o1));
        let r = dot_2x2(
            &w[o * k..(o + 1) * k],
            &w[o1 * k..(o1 + 1) * k],
            c0,
            c1,
            [b0, b0, b1, b1],
        );
        acc[o * stride + pos[0]] = r[0];
        acc[o1 * stride + pos[0]] = r[2];
        if n == 2 {
            acc[o * stride + pos[1]] = r[1];
            acc[o1 * stride + pos[1]] = r[3];
        }
        o += 2;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn packed_columns_and_the_blocked_products_are_plain_dot_products() {
        let mut seed = 5u32;
        let mut next = || {
            seed = seed.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            seed >> 8
        };
        for k in 1..=23 {
            let rows: [[u8; 23]; 4] =
                core::array::from_fn(|_| core::array::from_fn(|_| next() as u8));
            let vals: [[i32; 23]; 2] =
                core::array::from_fn(|_| core::array::from_fn(|_| (next() % 511) as i32 - 255));
            let mut cols = [[0i32; 12]; 2];
            for (c, v) in cols.iter_mut().zip(&vals) {
                pack_column(v[..k].iter().copied(), &mut c[..column_words(k)]);
            }
            let dot = |r: &[u8], v: &[i32]| -> i32 {
                r[..k]
                    .iter()
                    .zip(&v[..k])
                    .map(|(&w, &x)| w as i8 as i32 * x)
                    .sum()
            };
            let cw = column_words(k);
            let got = dot_2x2(
                &rows[0][..k],
                &rows[1][..k],
                &cols[0][..cw],
                &cols[1][..cw],
                [1, 2, 3, 4],
            );
            let want = [
                1 + dot(&rows[0], &vals[0]),
                2 + dot(&rows[0], &vals[1]),
                3 + dot(&rows[1], &vals[0]),
                4 + dot(&rows[1], &vals[1]),
            ];
            assert_eq!(got, want, "k {k}");
            let got = dot_4x1(
                rows.each_ref().map(|r| &r[..k]),
                &cols[1][..cw],
                [0, -1, 7, 9],
            );
            let want: [i32; 4] =
                core::array::from_fn(|r| [0, -1, 7, 9][r] + dot(&rows[r], &vals[1]));
            assert_eq!(got, want, "k {k}");
        }
    }
}
