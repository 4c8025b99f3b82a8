//! int8 Linear (the FiLM projections): the input widened once into a packed column, then two
//! weight rows at a time against it (each weight is used once, so the rows are the stream).

use super::dsp::{dot4, dot_2x1_groups};
use super::mat_mult::{column_words, pack_column, tail_word};
use super::{I32Slice, I8Slice};

/// Words of column scratch [`linear_s8`] needs for `n_in` inputs.
pub const fn linear_s8_scratch_len(n_in: usize) -> usize {
    column_words(n_in)
}

/// `acc = bias + W (x - zp_x)`, weights `(out, in)` int8; `col` holds
/// [`linear_s8_scratch_len`] words.
pub fn linear_s8(
    x: &[i8],
    zp_x: i32,
    w: I8Slice<'_>,
    bias: I32Slice<'_>,
    acc: &mut [i32],
    col: &mut [i32],
) {
    let n = x.len();
    let col = &mut col[..column_words(n)];
    pack_column(x.iter().map(|&v| v as i32 - zp_x), col, 0, 1);
    let (w, rows, full) = (w.as_bytes(), acc.len(), n / 4);
    let row = |o: usize| &w[o * n..(o + 1) * n];
    let mut o = 0;
    while o < rows {
        let o1 = (o + 1).min(rows - 1);
        let (r0, r1) = (row(o), row(o1));
        let mut a = dot_2x1_groups(r0, r1, col, full, [bias.get(o), bias.get(o1)]);
        if n % 4 != 0 {
            let x = &col[2 * full..2 * full + 2];
            for (a, r) in a.iter_mut().zip([r0, r1]) {
                *a = dot4(tail_word(r), x[0] as u32, x[1] as u32, *a);
            }
        }
        acc[o] = a[0];
        acc[o1] = a[1];
        o += 2;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::int8::reference;
    use proptest::prelude::*;
    use std::{vec, vec::Vec};

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(300))]
        #[test]
        fn fast_linear_equals_the_direct_kernel(
            n_in in 1usize..70, n_out in 1usize..19, zp in -128i32..128,
            x in prop::collection::vec(any::<i8>(), 70),
            w in prop::collection::vec(any::<u8>(), 70 * 19),
            b in prop::collection::vec(-(1i32 << 24)..(1 << 24), 19),
        ) {
            let mut bb = vec![0u8; 4 * n_out];
            for (c, v) in bb.chunks_exact_mut(4).zip(&b) {
                c.copy_from_slice(&v.to_le_bytes());
            }
            let (w, x) = (&w[..n_in * n_out], &x[..n_in]);
            let (mut fast, mut direct) = (vec![0i32; n_out], vec![0i32; n_out]);
            let mut col = vec![0i32; linear_s8_scratch_len(n_in)];
            linear_s8(x, zp, I8Slice::new(w), I32Slice::new(&bb).unwrap(), &mut fast, &mut col);
            reference::linear_s8(x, zp, I8Slice::new(w), I32Slice::new(&bb).unwrap(), &mut direct);
            prop_assert_eq!(&fast, &direct);
            let _: &Vec<i32> = &fast;
        }
    }
}
