use super::{mish, F32Slice};

/// GroupNorm (PyTorch semantics: biased variance, eps 1e-5, per-channel affine) followed by
/// Mish, in place on `x` of shape `(channels, len)`.
pub fn group_norm_mish(
    x: &mut [f32],
    channels: usize,
    len: usize,
    groups: usize,
    gamma: F32Slice<'_>,
    beta: F32Slice<'_>,
) {
    let per_group = channels / groups;
    let n = (per_group * len) as f32;
    for g in 0..groups {
        let span = &mut x[g * per_group * len..(g + 1) * per_group * len];
        // Two passes: the mean first keeps the variance accurate in f32.
        let mean = span.iter().sum::<f32>() / n;
        let var = span.iter().map(|&v| (v - mean) * (v - mean)).sum::<f32>() / n;
        let inv = 1.0 / libm::sqrtf(var + 1e-5);
        for (ci, row) in span.chunks_exact_mut(len).enumerate() {
            let c = g * per_group + ci;
            let a = gamma.get(c) * inv;
            let b = beta.get(c) - mean * a;
            for v in row {
                *v = mish(*v * a + b);
            }
        }
    }
}
