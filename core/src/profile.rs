//! Per-operation measurement of the int8 graphs: each kernel of [`crate::unet_int8`] and
//! [`crate::encoder_int8`] tells a [`Profiler`] when it starts and ends, with its class and
//! MACs. The firmware counts instructions between the two calls (SysTick under QEMU icount) and
//! reports instructions per MAC by class; everywhere else the profiler is `()`, which does
//! nothing.

/// The classes of int8-graph operations.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Op {
    /// A block's 1-D convolution with kernel > 1 (k5 in the presets), im2col included.
    ConvK,
    /// A 1x1 convolution: channel-changing residuals and the output conv.
    Conv1x1,
    /// The stride-2 downsampling conv.
    Down,
    /// The transposed upsampling conv.
    Up,
    /// The FiLM Linear (its input quantized first).
    Linear,
    /// The encoder's 2-D convs (trunk and keypoint 1x1).
    Conv2d,
    /// GroupNorm from the accumulators, with its activation (Mish table or ReLU).
    GroupNorm,
    /// The FiLM modulation `scale * h + bias` (f32, requantized).
    Film,
    /// Residual sums (f32, requantized).
    Residual,
    /// The skip concatenation (both halves requantized to one scale).
    Concat,
    /// Integer requantization of a conv's accumulators (resampling, keypoint maps).
    Requantize,
    /// The f32 step-embedding MLP's Linears.
    StepMlp,
    /// Quantizing the noisy sample into the first activation.
    Sample,
    /// The frame crop to int8 codes.
    Crop,
    /// Max pooling on codes.
    MaxPool,
    /// The table spatial softmax and the f32 feature Linear.
    Softmax,
}

impl Op {
    /// Every class, in report order.
    pub const ALL: [Op; 16] = [
        Op::ConvK,
        Op::Conv1x1,
        Op::Down,
        Op::Up,
        Op::Linear,
        Op::Conv2d,
        Op::GroupNorm,
        Op::Film,
        Op::Residual,
        Op::Concat,
        Op::Requantize,
        Op::StepMlp,
        Op::Sample,
        Op::Crop,
        Op::MaxPool,
        Op::Softmax,
    ];

    /// A short name, without spaces (the firmware's report protocol).
    pub fn name(self) -> &'static str {
        match self {
            Op::ConvK => "conv_k",
            Op::Conv1x1 => "conv_1x1",
            Op::Down => "down",
            Op::Up => "up",
            Op::Linear => "linear",
            Op::Conv2d => "conv2d",
            Op::GroupNorm => "group_norm",
            Op::Film => "film",
            Op::Residual => "residual",
            Op::Concat => "concat",
            Op::Requantize => "requantize",
            Op::StepMlp => "step_mlp",
            Op::Sample => "sample",
            Op::Crop => "crop",
            Op::MaxPool => "max_pool",
            Op::Softmax => "softmax",
        }
    }

    /// Position in [`Op::ALL`].
    pub fn index(self) -> usize {
        self as usize
    }
}

/// Told about every int8-graph operation as it runs.
pub trait Profiler {
    /// An operation starts.
    fn begin(&mut self);
    /// The operation begun last ends; it was of class `op` and did `macs` multiply-accumulates.
    fn end(&mut self, op: Op, macs: u64);
}

/// No measurement.
impl Profiler for () {
    #[inline(always)]
    fn begin(&mut self) {}
    #[inline(always)]
    fn end(&mut self, _: Op, _: u64) {}
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn classes_are_listed_once_in_index_order() {
        for (i, op) in Op::ALL.iter().enumerate() {
            assert_eq!(op.index(), i);
            assert!(!op.name().contains(' '));
        }
    }
}
