use super::F32Slice;

/// `y = W x + b` with `W` of shape `(y.len(), x.len())`.
pub fn linear(x: &[f32], w: F32Slice<'_>, b: F32Slice<'_>, y: &mut [f32]) {
    let n_in = x.len();
    for (o, yo) in y.iter_mut().enumerate() {
        let row = w.slice(o * n_in, n_in);
        let mut acc = 0.0f32;
        for (wv, &xv) in row.iter().zip(x) {
            acc += wv * xv;
        }
        *yo = acc + b.get(o);
    }
}
