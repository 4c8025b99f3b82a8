//! Mish, `x * tanh(softplus(x))`, with one `expf` and no f64 (libm's `expf` is pure f32).

/// Mish of one value, matching PyTorch's `F.mish` (softplus threshold 20) to f32 rounding.
#[inline]
pub fn mish(x: f32) -> f32 {
    if x > 20.0 {
        return x;
    }
    // tanh(ln(1 + e)) = n / (n + 2) with n = e (e + 2), e = exp(x).
    let e = libm::expf(x);
    let n = e * (e + 2.0);
    x * n / (n + 2.0)
}

/// Mish applied to every element.
pub fn mish_in_place(xs: &mut [f32]) {
    for x in xs {
        *x = mish(*x);
    }
}
