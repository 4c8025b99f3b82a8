use super::{cascade_sum, mish, F32Slice};

/// GroupNorm (PyTorch semantics: biased variance, eps 1e-5, per-channel affine) followed by
/// `act`, in place on `x` of shape `(channels, len)`.
pub fn group_norm_act(
    x: &mut [f32],
    channels: usize,
    len: usize,
    groups: usize,
    gamma: F32Slice<'_>,
    beta: F32Slice<'_>,
    act: impl Fn(f32) -> f32,
) {
    let per_group = channels / groups;
    let n = (per_group * len) as f32;
    for g in 0..groups {
        let span = &mut x[g * per_group * len..(g + 1) * per_group * len];
        // Two passes, each a cascade sum: the mean first keeps the variance accurate in f32,
        // and the cascade keeps a large group's sums near PyTorch's (nn/sum.rs).
        let mean = cascade_sum(span.iter().copied()) / n;
        let var = cascade_sum(span.iter().map(|&v| (v - mean) * (v - mean))) / n;
        let inv = 1.0 / libm::sqrtf(var + 1e-5);
        for (ci, row) in span.chunks_exact_mut(len).enumerate() {
            let c = g * per_group + ci;
            let a = gamma.get(c) * inv;
            let b = beta.get(c) - mean * a;
            for v in row {
                *v = act(*v * a + b);
            }
        }
    }
}

/// GroupNorm followed by Mish (the U-Net's `Conv1dBlock` tail).
pub fn group_norm_mish(
    x: &mut [f32],
    channels: usize,
    len: usize,
    groups: usize,
    gamma: F32Slice<'_>,
    beta: F32Slice<'_>,
) {
    group_norm_act(x, channels, len, groups, gamma, beta, mish)
}

/// ReLU.
#[inline(always)]
pub fn relu(v: f32) -> f32 {
    v.max(0.0)
}
