//! Error types. Every fallible operation of the core returns one of these; nothing panics.

use core::fmt;

/// A configuration that the reference U-Net cannot be built from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ConfigError {
    /// `down_dims` is empty.
    NoLevels,
    /// More U-Net levels than [`crate::config::MAX_LEVELS`].
    TooManyLevels {
        /// Levels the configuration has (`down_dims.len()`).
        levels: usize,
        /// The most supported, [`crate::config::MAX_LEVELS`].
        max: usize,
    },
    /// A dimension that must be positive is zero.
    Zero {
        /// The field as the configuration names it (`"n_obs_steps"`, `"trunk.strides"`), or
        /// the derived size that came out zero.
        field: &'static str,
    },
    /// The horizon must be divisible by `2^(levels - 1)`: every level but the last halves it.
    HorizonNotDivisible {
        /// The configured `horizon`.
        horizon: u32,
        /// `2^(levels - 1)`.
        divisor: u32,
    },
    /// GroupNorm needs `channels % n_groups == 0` (an image trunk's width is also refused
    /// here when it is 0 or above 4096).
    ChannelsNotDivisible {
        /// The offending channel count: a `down_dims` entry or an image trunk width.
        channels: u32,
        /// The U-Net's `n_groups`, or for a trunk width the channels per group,
        /// [`crate::config::TRUNK_GROUP_CHANNELS`].
        n_groups: u32,
    },
    /// `padding = k / 2` keeps the length only for odd kernels.
    EvenKernel {
        /// The even kernel size (the U-Net's or the plain image trunk's).
        kernel_size: u32,
    },
    /// The sinusoidal step embedding needs an even width of at least 4 (`half - 1 > 0`).
    StepEmbedDim {
        /// The configured `step_embed_dim`.
        dim: u32,
    },
    /// A plain image trunk lists a different number of widths and strides.
    StageCount {
        /// Entries in `widths`.
        widths: usize,
        /// Entries in `strides`.
        strides: usize,
    },
    /// The encoder's features for all observation frames differ from the U-Net's condition.
    CondMismatch {
        /// Features the encoder gives for all frames: `frame_features() * n_obs_steps`.
        encoder: u64,
        /// The U-Net's `global_cond_dim`.
        unet: u32,
    },
    /// The recorded low-dim layout describes another number of values than the encoder takes.
    LowDimLayout {
        /// Values a frame the layout describes
        /// ([`crate::observation::LowDimLayout::width`]).
        layout: usize,
        /// The encoder's `low_dim`.
        encoder: u32,
    },
    /// A size exceeds what the format or the int32 accumulators support.
    TooLarge {
        /// The field as the configuration names it, or the derived size (`"scratch"`,
        /// `"trunk activations"`).
        field: &'static str,
        /// The value found.
        value: u64,
        /// The largest value accepted.
        max: u64,
    },
}

/// Requested sampler step counts that cannot work.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StepsError {
    /// Zero inference steps.
    Zero,
    /// More inference steps than training timesteps: the step ratio would be 0.
    MoreThanTrainSteps {
        /// Inference steps requested.
        steps: u32,
        /// The schedule's `num_train_timesteps`.
        train_steps: u32,
    },
}

/// Why a byte string is not a valid model file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ModelFileError {
    /// The input ends before a structure it must contain.
    Truncated {
        /// Bytes the input must hold: the fixed prelude, or the file length it records.
        needed: u64,
        /// Bytes the input holds.
        len: u64,
    },
    /// The first four bytes are not `CRWY`.
    BadMagic([u8; 4]),
    /// A format version this core does not read.
    UnsupportedVersion {
        /// The version the file records.
        found: u16,
        /// The newest version this core reads, [`crate::model_file::FORMAT_VERSION`] (it
        /// reads every one from 1).
        supported: u16,
    },
    /// An int8 U-Net in a version-3 file: its upsampling weights are in the layout before
    /// version 4 (`(in, out, k)`, not by output phase).
    OutdatedInt8Layout {
        /// The version the file records (3).
        found: u16,
    },
    /// The stored CRC-32 does not match the contents.
    ChecksumMismatch {
        /// The CRC-32 in the prelude.
        stored: u32,
        /// The CRC-32 of the bytes it covers.
        computed: u32,
    },
    /// The postcard header could not be decoded.
    MalformedHeader,
    /// The header's configuration is invalid.
    Config(ConfigError),
    /// A tensor table entry could not be decoded.
    MalformedTensorEntry {
        /// Position of the entry in the table, from 0.
        index: u32,
    },
    /// The tensor table does not list what the configuration needs, in order.
    TensorNameMismatch {
        /// Position of the entry in the table, from 0.
        index: u32,
    },
    /// A tensor has the wrong shape or data type for the configuration.
    TensorShapeMismatch {
        /// Position of the entry in the table, from 0.
        index: u32,
    },
    /// A tensor's data lies outside the data section, overlaps another, or is misaligned.
    TensorOutOfBounds {
        /// Position of the entry in the table, from 0.
        index: u32,
    },
    /// The table has a different number of tensors than the configuration needs.
    TensorCount {
        /// Tensors the configuration needs.
        expected: u32,
        /// Tensors the header's `tensor_count` records.
        found: u32,
    },
    /// Header layout fields are inconsistent (offsets, lengths, padding).
    Layout,
}

/// The core's error type.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Error {
    /// A configuration the network cannot be built from.
    Config(ConfigError),
    /// A sampler step count the schedule cannot run.
    Steps(StepsError),
    /// A byte string that is not a valid model file.
    ModelFile(ModelFileError),
    /// A caller-provided buffer has the wrong length.
    BufferLength {
        /// Which buffer (`"actions"`, `"condition"`, ...).
        what: &'static str,
        /// Elements the operation needs.
        expected: usize,
        /// Elements the buffer holds.
        got: usize,
    },
    /// A caller-provided scratch buffer is too small.
    ScratchTooSmall {
        /// Elements the operation needs at least.
        needed: usize,
        /// Elements the buffer holds.
        got: usize,
    },
    /// A diffusion timestep outside `0..num_train_timesteps`.
    Timestep {
        /// The timestep asked for.
        t: u32,
        /// The schedule's `num_train_timesteps`.
        train_steps: u32,
    },
    /// A policy over observations was asked of a model without an observation encoder.
    NoEncoder,
    /// The U-Net or the observation encoder was asked for in the other number format than the
    /// file stores.
    WeightFormat {
        /// The format the file stores that network in.
        stored: crate::quant::WeightFormat,
    },
    /// The parameter stream ran out or did not match the layer asking for it.
    Params {
        /// What the layer needs: f32 values (f32 graphs) or bytes (int8 blobs); 0 when a
        /// forward pass ends with parameters left over.
        expected: usize,
        /// What is left in the stream.
        got: usize,
    },
}

/// `Ok` when a caller's buffer has the length the operation needs.
pub(crate) fn check_len(what: &'static str, got: usize, expected: usize) -> Result<(), Error> {
    if got == expected {
        Ok(())
    } else {
        Err(Error::BufferLength {
            what,
            expected,
            got,
        })
    }
}

/// `Ok` when caller-provided scratch holds at least `needed` elements.
pub(crate) fn check_scratch(got: usize, needed: usize) -> Result<(), Error> {
    if got >= needed {
        Ok(())
    } else {
        Err(Error::ScratchTooSmall { needed, got })
    }
}

/// A forward pass must read its parameters to the end: a leftover means the graph and the
/// stored layout diverged.
pub(crate) fn check_consumed(left: usize) -> Result<(), Error> {
    match left {
        0 => Ok(()),
        left => Err(Error::Params {
            expected: 0,
            got: left,
        }),
    }
}

impl From<ConfigError> for Error {
    fn from(e: ConfigError) -> Self {
        Error::Config(e)
    }
}
impl From<StepsError> for Error {
    fn from(e: StepsError) -> Self {
        Error::Steps(e)
    }
}
impl From<ModelFileError> for Error {
    fn from(e: ModelFileError) -> Self {
        Error::ModelFile(e)
    }
}
impl From<ConfigError> for ModelFileError {
    fn from(e: ConfigError) -> Self {
        ModelFileError::Config(e)
    }
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            ConfigError::NoLevels => write!(f, "down_dims is empty"),
            ConfigError::TooManyLevels { levels, max } => {
                write!(f, "{levels} U-Net levels, at most {max} supported")
            }
            ConfigError::Zero { field } => write!(f, "{field} must be positive"),
            ConfigError::HorizonNotDivisible { horizon, divisor } => write!(
                f,
                "horizon {horizon} is not divisible by {divisor} (2^(levels-1))"
            ),
            ConfigError::ChannelsNotDivisible { channels, n_groups } => write!(
                f,
                "{channels} channels are not divisible by n_groups = {n_groups}"
            ),
            ConfigError::EvenKernel { kernel_size } => {
                write!(
                    f,
                    "kernel_size {kernel_size} is even; the reference needs odd"
                )
            }
            ConfigError::StepEmbedDim { dim } => {
                write!(f, "step embedding width {dim} must be even and >= 4")
            }
            ConfigError::TooLarge { field, value, max } => {
                write!(f, "{field} = {value} exceeds the maximum {max}")
            }
            ConfigError::StageCount { widths, strides } => write!(
                f,
                "image trunk has {widths} widths but {strides} strides"
            ),
            ConfigError::CondMismatch { encoder, unet } => write!(
                f,
                "encoder gives {encoder} condition values for all frames, the U-Net's global_cond_dim is {unet}"
            ),
            ConfigError::LowDimLayout { layout, encoder } => write!(
                f,
                "the low-dim layout describes {layout} values a frame, the encoder takes {encoder}"
            ),
        }
    }
}

impl fmt::Display for StepsError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            StepsError::Zero => write!(f, "the number of inference steps must be at least 1"),
            StepsError::MoreThanTrainSteps { steps, train_steps } => write!(
                f,
                "{steps} inference steps exceed the {train_steps} training timesteps"
            ),
        }
    }
}

impl fmt::Display for ModelFileError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            ModelFileError::Truncated { needed, len } => {
                write!(f, "truncated model file: needs {needed} bytes, has {len}")
            }
            ModelFileError::BadMagic(m) => write!(f, "bad magic {m:02x?}, expected \"CRWY\""),
            ModelFileError::UnsupportedVersion { found, supported } => write!(
                f,
                "model file format version {found} is not supported (this core reads {supported})"
            ),
            ModelFileError::OutdatedInt8Layout { found } => write!(
                f,
                "model file format version {found} stores the int8 U-Net in the layout before \
                 version 4 (upsampling weights not by output phase): export it again with \
                 `crossway export --quantize int8` (f32 files of version {found} still read)"
            ),
            ModelFileError::ChecksumMismatch { stored, computed } => write!(
                f,
                "checksum mismatch: stored {stored:#010x}, computed {computed:#010x}"
            ),
            ModelFileError::MalformedHeader => write!(f, "malformed model file header"),
            ModelFileError::Config(e) => write!(f, "invalid configuration in model file: {e}"),
            ModelFileError::MalformedTensorEntry { index } => {
                write!(f, "malformed tensor table entry {index}")
            }
            ModelFileError::TensorNameMismatch { index } => write!(
                f,
                "tensor table entry {index} is not the tensor the configuration needs there"
            ),
            ModelFileError::TensorShapeMismatch { index } => write!(
                f,
                "tensor table entry {index} has the wrong shape or dtype for the configuration"
            ),
            ModelFileError::TensorOutOfBounds { index } => write!(
                f,
                "tensor table entry {index} points outside the data section or is misaligned"
            ),
            ModelFileError::TensorCount { expected, found } => write!(
                f,
                "tensor table has {found} entries, the configuration needs {expected}"
            ),
            ModelFileError::Layout => write!(f, "inconsistent model file layout fields"),
        }
    }
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::Config(e) => e.fmt(f),
            Error::Steps(e) => e.fmt(f),
            Error::ModelFile(e) => e.fmt(f),
            Error::BufferLength {
                what,
                expected,
                got,
            } => write!(f, "{what}: expected length {expected}, got {got}"),
            Error::ScratchTooSmall { needed, got } => {
                write!(f, "scratch too small: needs {needed} elements, got {got}")
            }
            Error::Timestep { t, train_steps } => {
                write!(f, "timestep {t} outside 0..{train_steps}")
            }
            Error::NoEncoder => write!(
                f,
                "the model has no observation encoder: give it condition features instead"
            ),
            Error::WeightFormat { stored } => {
                write!(
                    f,
                    "the model's U-Net is stored as {stored:?}; use that path"
                )
            }
            Error::Params { expected, got } => write!(
                f,
                "parameter stream mismatch: layer needs {expected} values, {got} left"
            ),
        }
    }
}

impl core::error::Error for ConfigError {}
impl core::error::Error for StepsError {}
impl core::error::Error for ModelFileError {}
impl core::error::Error for Error {}
