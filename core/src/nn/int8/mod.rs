//! Stateless int8 kernels: int8 x int8 products accumulated in int32 (TFLite Micro / CMSIS-NN
//! arithmetic, see [`crate::quant`]), then an epilogue that either requantizes to int8 or
//! dequantizes to f32 for the operations this core keeps in f32 (GroupNorm, FiLM, residual sums).
//!
//! Weights are symmetric per output channel (zero point 0), activations per tensor with a zero
//! point; the accumulator of output channel `o` is `bias[o] + sum w (x - zp_x)`, whose real value
//! is `acc * s_x * s_w[o]`.
//!
//! Every kernel with MACs is an im2col into int16 columns followed by blocked
//! SMLAD products (`mat_mult`, docs/int8-kernels.md). Each takes its column buffer from the caller and says
//! how many words it needs (`*_scratch_len`), CMSIS-NN style. One file per operation.

mod conv1d;
mod conv2d;
mod conv_transpose1d;
pub mod dsp;
mod linear;
mod mat_mult;
#[cfg(crossway_mve)]
mod mve;
mod norm;
#[cfg(test)]
pub(crate) mod reference;
mod requantize;
mod softmax;
#[cfg(test)]
mod suite;

pub use conv1d::{conv1d_s8, conv1d_s8_scratch_len, conv1d_weights_tap_major};
pub use conv2d::{conv2d_s8, conv2d_s8_scratch_len, conv2d_weights_tap_major};
pub use conv_transpose1d::{
    conv_transpose1d_s8, conv_transpose1d_s8_scratch_len, transposed_weights_by_phase,
};
pub use linear::{linear_s8, linear_s8_scratch_len};
pub use mat_mult::column_words;
pub use norm::{group_norm_acc, GroupNormParams, NormAct};
pub use requantize::{apply_table, dequantize_channels, requantize_channels};
pub use softmax::spatial_softmax_s8;

/// An int8 activation tensor as a kernel reads it (CMSIS-NN's input data with its dims and
/// `input_offset`): channel-major maps of `size` values (1-D) or `size x size` (2-D), stored
/// with `zero_point`.
#[derive(Clone, Copy, Debug)]
pub struct QTensor<'a> {
    /// The int8 codes, channel-major.
    pub data: &'a [i8],
    /// A map's length (1-D) or side (2-D).
    pub size: usize,
    /// The code of real 0.
    pub zero_point: i32,
}

impl<'a> QTensor<'a> {
    /// The tensor of `data` with maps of `size` stored with `zero_point`.
    pub fn new(data: &'a [i8], size: usize, zero_point: i32) -> Self {
        QTensor {
            data,
            size,
            zero_point,
        }
    }
}

/// A layer's int8 weights and int32 biases, read in place in the layout its kernel takes.
#[derive(Clone, Copy, Debug)]
pub struct QFilter<'a> {
    /// Symmetric per-output-channel int8 weights.
    pub weights: I8Slice<'a>,
    /// One int32 bias an output channel, at the accumulators' scale.
    pub bias: I32Slice<'a>,
}

impl<'a> QFilter<'a> {
    /// The filter of `weights` and `bias`.
    pub fn new(weights: I8Slice<'a>, bias: I32Slice<'a>) -> Self {
        QFilter { weights, bias }
    }
}

/// A view of int8 values in a byte slice (weights in flash).
#[derive(Clone, Copy, Debug)]
pub struct I8Slice<'a> {
    bytes: &'a [u8],
}

impl<'a> I8Slice<'a> {
    /// Views each byte of `bytes` as one two's-complement int8 value.
    pub fn new(bytes: &'a [u8]) -> Self {
        I8Slice { bytes }
    }
    /// Number of int8 values (the byte length).
    pub fn len(&self) -> usize {
        self.bytes.len()
    }
    /// Whether the view holds no values.
    pub fn is_empty(&self) -> bool {
        self.bytes.is_empty()
    }
    /// Value `i`, sign-extended to i32. Panics only if `i >= len()`, which callers rule out.
    #[inline(always)]
    pub fn get(&self, i: usize) -> i32 {
        self.bytes[i] as i8 as i32
    }
    /// The raw bytes, one per value.
    pub fn as_bytes(&self) -> &'a [u8] {
        self.bytes
    }
}

/// A view of little-endian i32 values in a byte slice of any alignment.
#[derive(Clone, Copy, Debug)]
pub struct I32Slice<'a> {
    bytes: &'a [u8],
}

impl<'a> I32Slice<'a> {
    /// `None` unless the length is a multiple of 4.
    pub fn new(bytes: &'a [u8]) -> Option<Self> {
        (bytes.len() % 4 == 0).then_some(I32Slice { bytes })
    }
    /// Number of i32 values.
    pub fn len(&self) -> usize {
        self.bytes.len() / 4
    }
    /// Whether the view holds no values.
    pub fn is_empty(&self) -> bool {
        self.bytes.is_empty()
    }
    /// Value `i`. Panics only if `i >= len()`, which callers rule out.
    #[inline(always)]
    pub fn get(&self, i: usize) -> i32 {
        let b = &self.bytes[4 * i..4 * i + 4];
        i32::from_le_bytes([b[0], b[1], b[2], b[3]])
    }
    /// The raw little-endian bytes.
    pub fn as_bytes(&self) -> &'a [u8] {
        self.bytes
    }
}
