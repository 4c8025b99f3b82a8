//! The "limits" normalizer (docs/model.md §5): maps each dimension's data range to [-1, 1].

use crate::nn::F32Slice;

/// Below this range a dimension is treated as constant (the reference's `range_eps`).
pub const RANGE_EPS: f32 = 1e-4;

/// Per-dimension `y = x * scale + offset`, read in place from the model file.
#[derive(Clone, Copy, Debug)]
pub struct Normalizer<'a> {
    scale: F32Slice<'a>,
    offset: F32Slice<'a>,
}

impl<'a> Normalizer<'a> {
    /// A normalizer from equally long `scale` and `offset` views.
    pub fn new(scale: F32Slice<'a>, offset: F32Slice<'a>) -> Option<Self> {
        (scale.len() == offset.len()).then_some(Normalizer { scale, offset })
    }
    pub(crate) fn from_parts(scale: F32Slice<'a>, offset: F32Slice<'a>) -> Self {
        Normalizer { scale, offset }
    }
    /// Number of dimensions.
    pub fn dim(&self) -> usize {
        self.scale.len()
    }
    /// Per-dimension multipliers (`dim()` values).
    pub fn scale(&self) -> F32Slice<'a> {
        self.scale
    }
    /// Per-dimension offsets, added after the scale (`dim()` values).
    pub fn offset(&self) -> F32Slice<'a> {
        self.offset
    }
    /// Normalizes rows of `dim()` values in place.
    pub fn normalize(&self, xs: &mut [f32]) {
        for row in xs.chunks_exact_mut(self.dim()) {
            for (i, v) in row.iter_mut().enumerate() {
                *v = *v * self.scale.get(i) + self.offset.get(i);
            }
        }
    }
    /// Inverse of [`Normalizer::normalize`], in place.
    pub fn unnormalize(&self, xs: &mut [f32]) {
        for row in xs.chunks_exact_mut(self.dim()) {
            for (i, v) in row.iter_mut().enumerate() {
                *v = (*v - self.offset.get(i)) / self.scale.get(i);
            }
        }
    }
}

/// Fits scale and offset from per-dimension `min` and `max`, as the reference does: a
/// dimension with range below [`RANGE_EPS`] gets scale 1 and is centred on 0.
pub fn fit_limits(min: &[f32], max: &[f32], scale: &mut [f32], offset: &mut [f32]) {
    for (((&lo, &hi), s), o) in min.iter().zip(max).zip(scale).zip(offset) {
        if hi - lo < RANGE_EPS {
            *s = 1.0;
            *o = -lo;
        } else {
            *s = 2.0 / (hi - lo);
            *o = -1.0 - *s * lo;
        }
    }
}
