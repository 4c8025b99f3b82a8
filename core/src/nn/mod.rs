//! Stateless f32 kernels. Activations are channel-major `(channels, length)` slices; weights are
//! little-endian views into the model file ([`F32Slice`]), read in place.
//!
//! Kernels assume their callers checked the sizes (the U-Net graph does, once per layer).

mod activation;
mod conv;
mod conv2d;
mod int8;
mod linear;
mod norm;
mod sum;

pub use activation::{mish, mish_in_place};
pub use conv::{conv1d, conv_transpose1d, Conv1dSpec};
pub use conv2d::{conv2d, max_pool_3s2, spatial_softmax, Conv2dGeom};
pub use int8::{
    apply_table, column_words, conv1d_s8, conv1d_s8_scratch_len, conv1d_weights_tap_major,
    conv2d_s8, conv2d_s8_scratch_len, conv2d_weights_tap_major, conv_transpose1d_s8,
    conv_transpose1d_s8_scratch_len, dequantize_channels, dsp, group_norm_acc, linear_s8,
    linear_s8_scratch_len, requantize_channels, spatial_softmax_s8, transposed_weights_by_phase,
    GroupNormParams, I32Slice, I8Slice, NormAct, QFilter, QTensor,
};
pub use linear::linear;
pub use norm::{group_norm_act, group_norm_mish, relu};
pub use sum::{cascade_sum, CascadeSum, BLOCK as CASCADE_BLOCK};

/// A view of little-endian f32 values in a byte slice of any alignment (weights in flash).
#[derive(Clone, Copy, Debug)]
pub struct F32Slice<'a> {
    bytes: &'a [u8],
}

impl<'a> F32Slice<'a> {
    /// Views `bytes` as f32 values; `None` unless the length is a multiple of 4.
    pub fn new(bytes: &'a [u8]) -> Option<Self> {
        (bytes.len() % 4 == 0).then_some(F32Slice { bytes })
    }
    /// Views `bytes`, dropping a trailing partial value.
    pub fn from_words(bytes: &'a [u8]) -> Self {
        F32Slice {
            bytes: &bytes[..bytes.len() / 4 * 4],
        }
    }
    /// Number of f32 values.
    pub fn len(&self) -> usize {
        self.bytes.len() / 4
    }
    /// Whether the view holds no values.
    pub fn is_empty(&self) -> bool {
        self.bytes.is_empty()
    }
    /// Value `i`. Panics only if `i >= len()`, which callers rule out.
    #[inline(always)]
    pub fn get(&self, i: usize) -> f32 {
        let b = &self.bytes[4 * i..4 * i + 4];
        f32::from_le_bytes([b[0], b[1], b[2], b[3]])
    }
    /// The sub-view of values `start..start + len`.
    pub fn slice(&self, start: usize, len: usize) -> F32Slice<'a> {
        F32Slice {
            bytes: &self.bytes[4 * start..4 * (start + len)],
        }
    }
    /// Iterates the values.
    pub fn iter(&self) -> impl Iterator<Item = f32> + 'a {
        self.bytes
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }
    /// The raw little-endian bytes.
    pub fn as_bytes(&self) -> &'a [u8] {
        self.bytes
    }
}
