//! The inner product every int8 kernel with MACs reduces to: int8 weight rows times columns of
//! `x - zp_x` widened to int16 (im2col). Convolutions take one weight row against four columns
//! at a time ([`dot_1x4`]: one weight word, widened once, feeds eight SMLADs); Linear layers,
//! whose weights are used once, take two rows against one column (`linear`).
//!
//! A **packed column** holds `k` values `c[0..k]` (each in -255..=255) padded with zeros to a
//! multiple of 4, as two words per group of four: `(c[4g], c[4g+2])` and `(c[4g+1], c[4g+3])`
//! (low halfword first; held in `i32` scratch, read as bits). That order matches what `SXTB16`
//! and `SXTB16 ROR #8` make of four weight bytes, so a weight row is read straight from flash,
//! one word per four values, with no reordering at run time (the model stores each row in
//! its column's order: the kernels' layout functions). A
//! **quad** interleaves four packed columns group by group (eight words a group), so the
//! inner loop walks one pointer.

use super::dsp::{dot4, dot_1x4_groups, pack16, rows_x4, OutputRows, WeightRows};

/// One group of a packed column: four values as the two words the module docs describe,
/// `(v0, v2)` then `(v1, v3)`. The one definition of the packed order.
#[inline(always)]
pub(crate) fn pack_group([v0, v1, v2, v3]: [i32; 4]) -> [i32; 2] {
    [pack16(v0, v2) as i32, pack16(v1, v3) as i32]
}

/// Words of one packed column of `k` values.
pub const fn column_words(k: usize) -> usize {
    k.div_ceil(4) * 2
}

/// Words of a quad of four packed columns of `k` values.
pub const fn quad_words(k: usize) -> usize {
    4 * column_words(k)
}

/// Writes `values` (then zeros) as packed column `lane` of `lanes` interleaved columns in
/// `out` (`lanes = 1`: one plain column; `lanes = 4`: a quad).
#[inline(always)]
pub(crate) fn pack_column(
    mut values: impl Iterator<Item = i32>,
    out: &mut [i32],
    lane: usize,
    lanes: usize,
) {
    for w in out.chunks_exact_mut(2 * lanes) {
        let v = core::array::from_fn(|_| values.next().unwrap_or(0));
        w[2 * lane..2 * lane + 2].copy_from_slice(&pack_group(v));
    }
}

/// Packs values one at a time into column `lane` of `lanes` (for columns built by loops, such
/// as those that meet the zero padding); [`Packer::finish`] writes the last partial group.
pub(crate) struct Packer<'o> {
    out: &'o mut [i32],
    word: usize,
    stride: usize,
    buf: [i32; 4],
    n: usize,
}

impl<'o> Packer<'o> {
    #[inline(always)]
    pub(crate) fn new(out: &'o mut [i32], lane: usize, lanes: usize) -> Self {
        Packer {
            out,
            word: 2 * lane,
            stride: 2 * lanes,
            buf: [0; 4],
            n: 0,
        }
    }

    #[inline(always)]
    pub(crate) fn push(&mut self, v: i32) {
        self.buf[self.n] = v;
        self.n += 1;
        if self.n == 4 {
            self.flush();
        }
    }

    #[inline(always)]
    fn flush(&mut self) {
        self.out[self.word..self.word + 2].copy_from_slice(&pack_group(self.buf));
        self.word += self.stride;
        self.buf = [0; 4];
        self.n = 0;
    }

    /// Writes the partial last group, zero-filled.
    #[inline(always)]
    pub(crate) fn finish(mut self) {
        if self.n > 0 {
            self.flush();
        }
    }
}

/// Packs column `lane` of a quad from `value(offsets[j])` for every `j`, then zeros: the im2col
/// of a column through a table of tap offsets computed once per layer.
#[inline(always)]
fn pack_by_offsets(offsets: &[i32], out: &mut [i32], lane: usize, value: impl Fn(usize) -> i32) {
    let v = |o: i32| value(o as usize);
    let full = offsets.len() / 4;
    for (o, w) in offsets.chunks_exact(4).zip(out.chunks_exact_mut(8)) {
        w[2 * lane..2 * lane + 2].copy_from_slice(&pack_group([o[0], o[1], o[2], o[3]].map(v)));
    }
    let rest = offsets.chunks_exact(4).remainder();
    if !rest.is_empty() {
        let t = |j: usize| rest.get(j).map_or(0, |&o| v(o));
        let w = &mut out[8 * full..8 * full + 8];
        w[2 * lane..2 * lane + 2].copy_from_slice(&pack_group(core::array::from_fn(t)));
    }
}

/// Column `lane` from `x[base + offsets[j]] - zp_x`: a column whose taps all lie inside `x`.
#[inline(always)]
pub(crate) fn pack_gather(
    x: &[i8],
    base: usize,
    offsets: &[i32],
    zp_x: i32,
    out: &mut [i32],
    lane: usize,
) {
    let x = &x[base..];
    pack_by_offsets(offsets, out, lane, |o| x[o] as i32 - zp_x);
}

/// Column `lane` from `x[base + offsets[j]]`, values already widened and offset (`x - zp_x` in
/// int32, with the zero padding written out, so every column is interior).
#[inline(always)]
pub(crate) fn pack_gather_i32(
    x: &[i32],
    base: usize,
    offsets: &[i32],
    out: &mut [i32],
    lane: usize,
) {
    let x = &x[base..];
    pack_by_offsets(offsets, out, lane, |o| x[o]);
}

/// The last `k % 4` bytes of a row as a word, zero-filled.
#[inline(always)]
pub(crate) fn tail_word(row: &[u8]) -> u32 {
    let rem = row.chunks_exact(4).remainder();
    let mut b = [0u8; 4];
    b[..rem.len()].copy_from_slice(rem);
    u32::from_le_bytes(b)
}

/// `bias + [r . c0, r . c1, r . c2, r . c3]` for an int8 row `r` of `k` bytes and a quad of
/// [`quad_words`]`(k)` words.
#[inline(always)]
pub(crate) fn dot_1x4(r: &[u8], quad: &[i32], bias: i32) -> [i32; 4] {
    let full = r.len() / 4;
    let mut a = dot_1x4_groups(r, quad, full, bias);
    if r.len() % 4 != 0 {
        let w = tail_word(r);
        let x = &quad[8 * full..8 * full + 8];
        for (j, a) in a.iter_mut().enumerate() {
            *a = dot4(w, x[2 * j] as u32, x[2 * j + 1] as u32, *a);
        }
    }
    a
}

/// `acc[o * stride + pos[j]] = bias[o] + row_o . column_j` for every output row `o` of `w` (a
/// dense matrix: `rows` rows of `k = row_step` bytes) and the first `n` columns (`0 < n <= 4`)
/// of `quad`, into `out` (`acc` and `stride`).
#[inline(always)]
pub(crate) fn rows_times_columns(
    w: WeightRows<'_>,
    quad: &[i32],
    pos: [usize; 4],
    n: usize,
    out: OutputRows<'_>,
) {
    let WeightRows {
        w,
        rows,
        row_step: k,
        bias,
    } = w;
    let OutputRows { acc, stride } = out;
    let groups = k.div_ceil(4);
    let quad = &quad[..8 * groups];
    let w = &w[..rows * k];
    let mut first = 0;
    if n == 4 && pos[3] == pos[0] + 3 {
        // Four results side by side: the whole row loop in one call. A row followed by
        // another is read on to a whole word: the extra bytes (the next row's) meet the
        // quad's zero padding, so only the last rows within a word of the end are left.
        first = rows.saturating_sub((4 * groups - k).div_ceil(k));
        let block = WeightRows {
            w,
            rows: first,
            row_step: k,
            bias,
        };
        let out = OutputRows {
            acc: &mut acc[pos[0]..],
            stride,
        };
        rows_x4(block, groups, quad, out);
    }
    for o in first..rows {
        let r = dot_1x4(&w[o * k..(o + 1) * k], quad, bias.get(o));
        let out = &mut acc[o * stride..];
        for j in 0..n {
            out[pos[j]] = r[j];
        }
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
            let vals: [[i32; 23]; 4] =
                core::array::from_fn(|_| core::array::from_fn(|_| (next() % 511) as i32 - 255));
            let dot = |r: &[u8], v: &[i32]| -> i32 {
                r[..k]
                    .iter()
                    .zip(&v[..k])
                    .map(|(&w, &x)| w as i8 as i32 * x)
                    .sum()
            };
            let mut quad = [0i32; 48];
            for (lane, v) in vals.iter().enumerate() {
                pack_column(v[..k].iter().copied(), &mut quad[..quad_words(k)], lane, 4);
            }
            let got = dot_1x4(&rows[0][..k], &quad[..quad_words(k)], 7);
            let want: [i32; 4] = core::array::from_fn(|j| 7 + dot(&rows[0], &vals[j]));
            assert_eq!(got, want, "k {k}");
        }
    }
}
