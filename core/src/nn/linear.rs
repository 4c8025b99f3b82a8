use super::F32Slice;

/// Rows of `W` computed together, each with [`LANES`] partial sums kept in registers.
const ROWS: usize = 4;
const LANES: usize = 8;

/// `y = W x + b` with `W` of shape `(y.len(), x.len())`.
///
/// Register-blocked: four rows at a time, eight partial sums per row, so every loaded input
/// value serves four rows and the additions do not wait on each other; weights are read as whole
/// little-endian words.
pub fn linear(x: &[f32], w: F32Slice<'_>, b: F32Slice<'_>, y: &mut [f32]) {
    let n_in = x.len();
    if n_in == 0 {
        for (yo, bias) in y.iter_mut().zip(b.iter()) {
            *yo = bias;
        }
        return;
    }
    let w = w.slice(0, y.len() * n_in).as_bytes();
    let row = 4 * n_in;
    let mut o = 0;
    while o + ROWS <= y.len() {
        let rows: [&[u8]; ROWS] = core::array::from_fn(|r| &w[(o + r) * row..(o + r + 1) * row]);
        let sums = dot::<ROWS>(x, rows);
        for (r, s) in sums.iter().enumerate() {
            y[o + r] = s + b.get(o + r);
        }
        o += ROWS;
    }
    while o < y.len() {
        let [s] = dot::<1>(x, [&w[o * row..(o + 1) * row]]);
        y[o] = s + b.get(o);
        o += 1;
    }
}

#[inline(always)]
fn word(b: &[u8]) -> f32 {
    f32::from_le_bytes([b[0], b[1], b[2], b[3]])
}

/// `R` dot products of `x` with the rows (each `4 * x.len()` little-endian bytes).
#[inline(always)]
fn dot<const R: usize>(x: &[f32], rows: [&[u8]; R]) -> [f32; R] {
    let mut acc = [[0.0f32; LANES]; R];
    let full = x.len() / LANES * LANES;
    for (c, xs) in x[..full].chunks_exact(LANES).enumerate() {
        let at = c * 4 * LANES;
        for r in 0..R {
            let ws = &rows[r][at..at + 4 * LANES];
            for l in 0..LANES {
                acc[r][l] += word(&ws[4 * l..4 * l + 4]) * xs[l];
            }
        }
    }
    core::array::from_fn(|r| {
        let a = &acc[r];
        let mut s = ((a[0] + a[4]) + (a[1] + a[5])) + ((a[2] + a[6]) + (a[3] + a[7]));
        for (j, &xv) in x.iter().enumerate().skip(full) {
            s += word(&rows[r][4 * j..4 * j + 4]) * xv;
        }
        s
    })
}
