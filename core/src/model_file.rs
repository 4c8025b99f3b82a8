//! The model file, format version 6, read in place from a byte slice. Older versions are
//! still read: 1 (no encoder), 2 (f32 only), 3 (but for its int8 U-Net, whose upsampling
//! weights had another layout), 4 (no low-dim layout: [`LowDimLayout::Unrecorded`]) and 5 (no
//! pixel map: [`PixelMap::Symmetric`]).
//!
//! ```text
//! offset  size  field
//!      0     4  magic "CRWY"
//!      4     2  format version (u16 LE) = 6
//!      6     2  flags, 0
//!      8     4  header length H (u32 LE): postcard Header followed by H's tensor entries
//!     12     4  data offset D (u32 LE), a multiple of 16
//!     16     4  file length L (u32 LE)
//!     20     4  CRC-32 of bytes 0..20 and 24..L
//!     24     H  postcard `Header`, then `tensor_count` postcard `TensorEntry`s
//!      D  L-D  tensor data, little-endian, in the order of the table
//! ```
//! The table must list exactly the tensors of [`crate::params::for_each_model_tensor`] for the
//! header's configuration, in that order, contiguous from the start of the data section. In an
//! int8 model the U-Net's f32 tensors (`unet_weights = Int8`) are replaced by one `I8` entry,
//! `unet.int8`, the parameter blob of [`crate::unet_int8`], and the image encoder's
//! (`encoder_weights = Int8`) by `obs_encoder.int8` ([`crate::encoder_int8`]) after the f32
//! normalizers (low-dim, then pixels).
//! Bytes after `L` are ignored (flash past the end of the image).

use core::fmt::Write as _;

use serde::{Deserialize, Serialize};

use crate::config::{
    EncoderConfig, ImageEncoderConfig, PixelMap, PolicyConfig, ScheduleConfig, Trunk, UnetConfig,
};
use crate::crc::Crc32;
use crate::encoder::Encoder;
use crate::error::{Error, ModelFileError};
use crate::nn::F32Slice;
use crate::normalizer::Normalizer;
use crate::observation::LowDimLayout;
// The header names its weights' format; the type lives with the number formats, below `error`.
use crate::params::{
    encoder_normalizer_len, for_each_encoder_normalizer_tensor, for_each_encoder_tensor,
    for_each_policy_tensor, for_each_unet_tensor, Shape,
};
pub use crate::quant::WeightFormat;
use crate::schedule::Schedule;
use crate::unet::Unet;

/// The first four bytes of every model file.
pub const MAGIC: [u8; 4] = *b"CRWY";
/// The format version this core writes; it also reads versions 1 to 5 (version 3 only with
/// f32 U-Net weights: version 4 changed the int8 U-Net's upsampling layout, see
/// [`crate::nn::transposed_weights_by_phase`]; version 5 added the low-dim layout, version 6
/// the image encoder's pixel map).
pub const FORMAT_VERSION: u16 = 6;
/// Name of the int8 U-Net's parameter blob in the tensor table.
pub const INT8_UNET_TENSOR: &str = "unet.int8";
/// Name of the int8 image encoder's parameter blob.
pub const INT8_ENCODER_TENSOR: &str = "obs_encoder.int8";
/// Bytes of the fixed prelude before the postcard header.
pub const PRELUDE_LEN: usize = 24;
/// Alignment of the data section within the file.
pub const DATA_ALIGN: usize = 16;
/// Longest tensor name the format accepts.
pub const MAX_NAME_LEN: usize = 96;

/// Configurations stored in the header.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Header {
    /// The denoising U-Net's architecture.
    pub unet: UnetConfig,
    /// The training noise schedule.
    pub schedule: ScheduleConfig,
    /// Observation frames and executed actions per policy call.
    pub policy: PolicyConfig,
    /// The observation encoder; `None` when the condition is given as features (imported U-Nets).
    pub encoder: Option<EncoderConfig>,
    /// Entries of the tensor table that follows the header.
    pub tensor_count: u32,
    /// How the U-Net's weights are stored.
    pub unet_weights: WeightFormat,
    /// How the image encoder's weights are stored.
    pub encoder_weights: WeightFormat,
    /// What the encoder's low-dim values are, for the controller that assembles them.
    pub low_dim_layout: LowDimLayout,
}

/// The image encoder of versions 2 to 5: no pixel map (always symmetric).
#[derive(Deserialize)]
struct ImageEncoderConfigV5 {
    frame_size: u32,
    crop_size: u32,
    trunk: Trunk,
    keypoints: u32,
    feature_dim: u32,
}

/// The encoder of versions 2 to 5.
#[derive(Deserialize)]
struct EncoderConfigV5 {
    low_dim: u32,
    image: Option<ImageEncoderConfigV5>,
}

impl From<EncoderConfigV5> for EncoderConfig {
    fn from(e: EncoderConfigV5) -> Self {
        EncoderConfig {
            low_dim: e.low_dim,
            image: e.image.map(|i| ImageEncoderConfig {
                frame_size: i.frame_size,
                crop_size: i.crop_size,
                trunk: i.trunk,
                keypoints: i.keypoints,
                feature_dim: i.feature_dim,
                pixels: PixelMap::Symmetric,
            }),
        }
    }
}

/// The version 5 header: the encoder without its pixel map.
#[derive(Deserialize)]
struct HeaderV5 {
    unet: UnetConfig,
    schedule: ScheduleConfig,
    policy: PolicyConfig,
    encoder: Option<EncoderConfigV5>,
    tensor_count: u32,
    unet_weights: WeightFormat,
    encoder_weights: WeightFormat,
    low_dim_layout: LowDimLayout,
}

/// The version 3 and 4 header: no low-dim layout.
#[derive(Deserialize)]
struct HeaderV4 {
    unet: UnetConfig,
    schedule: ScheduleConfig,
    policy: PolicyConfig,
    encoder: Option<EncoderConfigV5>,
    tensor_count: u32,
    unet_weights: WeightFormat,
    encoder_weights: WeightFormat,
}

/// The version 2 header: no weight format (always f32).
#[derive(Deserialize)]
struct HeaderV2 {
    unet: UnetConfig,
    schedule: ScheduleConfig,
    policy: PolicyConfig,
    encoder: Option<EncoderConfigV5>,
    tensor_count: u32,
}

/// The version 1 header: no encoder.
#[derive(Deserialize)]
struct HeaderV1 {
    unet: UnetConfig,
    schedule: ScheduleConfig,
    policy: PolicyConfig,
    tensor_count: u32,
}

// Each older header is the next newer one without its added fields, which take the values
// the older files meant.
impl From<HeaderV1> for HeaderV2 {
    fn from(h: HeaderV1) -> Self {
        HeaderV2 {
            unet: h.unet,
            schedule: h.schedule,
            policy: h.policy,
            encoder: None,
            tensor_count: h.tensor_count,
        }
    }
}

impl From<HeaderV2> for HeaderV4 {
    fn from(h: HeaderV2) -> Self {
        HeaderV4 {
            unet: h.unet,
            schedule: h.schedule,
            policy: h.policy,
            encoder: h.encoder,
            tensor_count: h.tensor_count,
            unet_weights: WeightFormat::F32,
            encoder_weights: WeightFormat::F32,
        }
    }
}

impl From<HeaderV4> for HeaderV5 {
    fn from(h: HeaderV4) -> Self {
        HeaderV5 {
            unet: h.unet,
            schedule: h.schedule,
            policy: h.policy,
            encoder: h.encoder,
            tensor_count: h.tensor_count,
            unet_weights: h.unet_weights,
            encoder_weights: h.encoder_weights,
            low_dim_layout: LowDimLayout::Unrecorded,
        }
    }
}

impl From<HeaderV5> for Header {
    fn from(h: HeaderV5) -> Self {
        Header {
            unet: h.unet,
            schedule: h.schedule,
            policy: h.policy,
            encoder: h.encoder.map(EncoderConfig::from),
            tensor_count: h.tensor_count,
            unet_weights: h.unet_weights,
            encoder_weights: h.encoder_weights,
            low_dim_layout: h.low_dim_layout,
        }
    }
}

impl From<HeaderV4> for Header {
    fn from(h: HeaderV4) -> Self {
        HeaderV5::from(h).into()
    }
}

impl From<HeaderV2> for Header {
    fn from(h: HeaderV2) -> Self {
        HeaderV4::from(h).into()
    }
}

impl From<HeaderV1> for Header {
    fn from(h: HeaderV1) -> Self {
        HeaderV2::from(h).into()
    }
}

/// Reads a header of layout `H` and the table bytes after it.
fn take_header<'a, H: Deserialize<'a> + Into<Header>>(
    raw: &'a [u8],
) -> Result<(Header, &'a [u8]), ModelFileError> {
    let (h, table) =
        postcard::take_from_bytes::<H>(raw).map_err(|_| ModelFileError::MalformedHeader)?;
    Ok((h.into(), table))
}

/// Element type of a stored tensor.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum DType {
    /// Little-endian IEEE 754 `f32`.
    F32,
    /// Raw bytes (the int8 parameter blob).
    I8,
}

impl DType {
    /// Bytes of one element.
    pub fn size(self) -> usize {
        match self {
            DType::F32 => 4,
            DType::I8 => 1,
        }
    }
}

/// One row of the tensor table.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct TensorEntry<'a> {
    /// A [`crate::params::TensorName`] in diffusion_policy naming, or [`INT8_UNET_TENSOR`] or
    /// [`INT8_ENCODER_TENSOR`].
    pub name: &'a str,
    /// Element type of the data.
    pub dtype: DType,
    /// Dimensions, outermost first (for an int8 blob, its length in bytes).
    pub shape: heapless::Vec<u32, 4>,
    /// Byte offset from the start of the data section.
    pub offset: u32,
    /// Length in bytes.
    pub len: u32,
}

fn read_u32(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

/// A parsed model file: the header in RAM, everything else borrowed from the input.
#[derive(Clone, Debug)]
pub struct Model<'a> {
    header: Header,
    table: &'a [u8],
    data: &'a [u8],
    file_len: usize,
}

impl<'a> Model<'a> {
    /// Validates `bytes` completely (layout, checksum, configuration, tensor table against the
    /// configuration) without copying any tensor data.
    pub fn parse(bytes: &'a [u8]) -> Result<Self, ModelFileError> {
        let len = bytes.len() as u64;
        if bytes.len() < PRELUDE_LEN {
            return Err(ModelFileError::Truncated {
                needed: PRELUDE_LEN as u64,
                len,
            });
        }
        let magic = [bytes[0], bytes[1], bytes[2], bytes[3]];
        if magic != MAGIC {
            return Err(ModelFileError::BadMagic(magic));
        }
        let version = u16::from_le_bytes([bytes[4], bytes[5]]);
        if !(1..=FORMAT_VERSION).contains(&version) {
            return Err(ModelFileError::UnsupportedVersion {
                found: version,
                supported: FORMAT_VERSION,
            });
        }
        let header_len = read_u32(bytes, 8) as usize;
        let data_offset = read_u32(bytes, 12) as usize;
        let file_len = read_u32(bytes, 16) as usize;
        if file_len > bytes.len() {
            return Err(ModelFileError::Truncated {
                needed: file_len as u64,
                len,
            });
        }
        let header_end = PRELUDE_LEN
            .checked_add(header_len)
            .ok_or(ModelFileError::Layout)?;
        if bytes[6..8] != [0, 0]
            || header_end > data_offset
            || data_offset > file_len
            || data_offset % DATA_ALIGN != 0
        {
            return Err(ModelFileError::Layout);
        }
        let stored = read_u32(bytes, 20);
        let mut crc = Crc32::default();
        crc.update(&bytes[..20]);
        crc.update(&bytes[PRELUDE_LEN..file_len]);
        let computed = crc.finish();
        if stored != computed {
            return Err(ModelFileError::ChecksumMismatch { stored, computed });
        }
        let raw = &bytes[PRELUDE_LEN..header_end];
        let (header, table) = match version {
            1 => take_header::<HeaderV1>(raw)?,
            2 => take_header::<HeaderV2>(raw)?,
            3 | 4 => take_header::<HeaderV4>(raw)?,
            5 => take_header::<HeaderV5>(raw)?,
            _ => take_header::<Header>(raw)?,
        };
        if version == 3 && header.unet_weights == WeightFormat::Int8 {
            return Err(ModelFileError::OutdatedInt8Layout { found: version });
        }
        header.unet.validate()?;
        header.schedule.validate()?;
        header.policy.validate(&header.unet)?;
        if let Some(enc) = &header.encoder {
            enc.validate(header.policy.n_obs_steps, &header.unet)?;
            header.low_dim_layout.validate(enc.low_dim)?;
        }
        let data = &bytes[data_offset..file_len];
        let model = Model {
            header,
            table,
            data,
            file_len,
        };
        model.check_table()?;
        Ok(model)
    }

    /// Checks the table entry by entry against the tensors the configuration needs.
    fn check_table(&self) -> Result<(), ModelFileError> {
        let mut rest = self.table;
        let mut index = 0u32;
        let mut offset = 0usize;
        let mut expected_name = heapless::String::<MAX_NAME_LEN>::new();
        let data_len = self.data.len() as u64;
        let mut check = |name: &dyn core::fmt::Display,
                         dtype: DType,
                         shape: Shape|
         -> Result<(), ModelFileError> {
            let (entry, tail) = postcard::take_from_bytes::<TensorEntry<'_>>(rest)
                .map_err(|_| ModelFileError::MalformedTensorEntry { index })?;
            rest = tail;
            expected_name.clear();
            write!(expected_name, "{name}").map_err(|_| ModelFileError::Layout)?;
            if entry.name != expected_name.as_str() {
                return Err(ModelFileError::TensorNameMismatch { index });
            }
            if entry.dtype != dtype || entry.shape.as_slice() != shape.dims() {
                return Err(ModelFileError::TensorShapeMismatch { index });
            }
            // In u64: sizes from the header must not wrap on 32-bit targets.
            let bytes = shape.numel().saturating_mul(entry.dtype.size() as u64);
            let end = (offset as u64).saturating_add(bytes);
            if entry.offset as u64 != offset as u64 || entry.len as u64 != bytes || end > data_len {
                return Err(ModelFileError::TensorOutOfBounds { index });
            }
            offset = end as usize;
            index += 1;
            Ok(())
        };
        let h = &self.header;
        match (&h.encoder, h.encoder_weights) {
            (Some(enc), WeightFormat::Int8) => {
                for_each_policy_tensor(&h.unet, None, &mut |name, shape| {
                    check(&name, DType::F32, shape)
                })?;
                for_each_encoder_normalizer_tensor(enc, &mut |name, shape| {
                    check(&name, DType::F32, shape)
                })?;
                if let Some(img) = &enc.image {
                    let n = crate::encoder_int8::encoder_int8_blob_len(img);
                    check(&INT8_ENCODER_TENSOR, DType::I8, Shape::of([n]))?;
                }
            }
            (enc, _) => for_each_policy_tensor(&h.unet, enc.as_ref(), &mut |name, shape| {
                check(&name, DType::F32, shape)
            })?,
        }
        match h.unet_weights {
            WeightFormat::F32 => {
                for_each_unet_tensor(&h.unet, &mut |name, shape| check(&name, DType::F32, shape))?
            }
            WeightFormat::Int8 => {
                let n = crate::unet_int8::int8_blob_len(&h.unet);
                check(&INT8_UNET_TENSOR, DType::I8, Shape::of([n]))?;
            }
        }
        if index != self.header.tensor_count {
            return Err(ModelFileError::TensorCount {
                expected: index,
                found: self.header.tensor_count,
            });
        }
        if !rest.is_empty() || offset != self.data.len() {
            return Err(ModelFileError::Layout);
        }
        Ok(())
    }

    /// The parsed header: configurations, weight formats and low-dim layout.
    pub fn header(&self) -> &Header {
        &self.header
    }

    /// Length of the model image (trailing bytes of the input excluded).
    pub fn file_len(&self) -> usize {
        self.file_len
    }

    /// The tensor table.
    pub fn tensors(&self) -> impl Iterator<Item = TensorEntry<'a>> + 'a {
        let mut rest = self.table;
        core::iter::from_fn(move || {
            let (e, tail) = postcard::take_from_bytes::<TensorEntry<'a>>(rest).ok()?;
            rest = tail;
            Some(e)
        })
    }

    /// The data of the tensor named `name`.
    pub fn tensor(&self, name: &str) -> Option<F32Slice<'a>> {
        let data = self.data;
        self.tensors()
            .find(|e| e.name == name)
            .and_then(|e| F32Slice::new(&data[e.offset as usize..(e.offset + e.len) as usize]))
    }

    fn f32s(&self, from: usize, count: usize) -> F32Slice<'a> {
        let data = self.data;
        F32Slice::from_words(&data[4 * from..4 * (from + count)])
    }

    /// The action normalizer (the first two tensors).
    pub fn action_normalizer(&self) -> Normalizer<'a> {
        let a = self.header.unet.action_dim as usize;
        Normalizer::from_parts(self.f32s(0, a), self.f32s(a, a))
    }

    /// f32 values of the encoder's tensors (0 without an encoder).
    fn encoder_len(&self) -> usize {
        let mut n = 0u64;
        if let Some(enc) = &self.header.encoder {
            let _ = for_each_encoder_tensor(enc, &mut |_, s| {
                n += s.numel();
                Ok::<(), ()>(())
            });
        }
        n as usize
    }

    /// Bytes of the encoder's part of the data (after the action normalizer).
    fn encoder_bytes(&self) -> usize {
        match (&self.header.encoder, self.header.encoder_weights) {
            (Some(enc), WeightFormat::Int8) => {
                4 * encoder_normalizer_len(enc)
                    + enc
                        .image
                        .as_ref()
                        .map_or(0, crate::encoder_int8::encoder_int8_blob_len)
            }
            _ => 4 * self.encoder_len(),
        }
    }

    /// The f32 observation encoder, if the model has one (an error if it is stored in int8).
    pub fn encoder(&self) -> Result<Option<Encoder<'a>>, Error> {
        let Some(enc) = &self.header.encoder else {
            return Ok(None);
        };
        if self.header.encoder_weights != WeightFormat::F32 {
            return Err(Error::WeightFormat {
                stored: self.header.encoder_weights,
            });
        }
        let a = self.header.unet.action_dim as usize;
        Encoder::new(enc.clone(), self.f32s(2 * a, self.encoder_len())).map(Some)
    }

    /// The int8 observation encoder, if the model has one stored in int8.
    pub fn int8_encoder(&self) -> Result<Option<crate::encoder_int8::Int8Encoder<'a>>, Error> {
        let Some(enc) = &self.header.encoder else {
            return Ok(None);
        };
        if self.header.encoder_weights != WeightFormat::Int8 {
            return Err(Error::WeightFormat {
                stored: self.header.encoder_weights,
            });
        }
        let a = self.header.unet.action_dim as usize;
        let n = encoder_normalizer_len(enc);
        let start = 8 * a;
        let blob = &self.data[start + 4 * n..start + self.encoder_bytes()];
        crate::encoder_int8::Int8Encoder::new(enc.clone(), self.f32s(2 * a, n), blob).map(Some)
    }

    /// The f32 U-Net over the parameters in the file (an error for an int8 model).
    pub fn unet(&self) -> Result<Unet<'a>, Error> {
        if self.header.unet_weights != WeightFormat::F32 {
            return Err(Error::WeightFormat {
                stored: self.header.unet_weights,
            });
        }
        let a = self.header.unet.action_dim as usize;
        let start = 8 * a + self.encoder_bytes();
        Unet::new(
            self.header.unet.clone(),
            F32Slice::from_words(&self.data[start..]),
        )
    }

    /// The int8 U-Net over the blob in the file (an error for an f32 model).
    pub fn int8_unet(&self) -> Result<crate::unet_int8::Int8Unet<'a>, Error> {
        if self.header.unet_weights != WeightFormat::Int8 {
            return Err(Error::WeightFormat {
                stored: self.header.unet_weights,
            });
        }
        let a = self.header.unet.action_dim as usize;
        let start = 8 * a + self.encoder_bytes();
        crate::unet_int8::Int8Unet::new(self.header.unet.clone(), &self.data[start..])
    }

    /// The training noise schedule.
    pub fn schedule(&self) -> Result<Schedule, Error> {
        Ok(Schedule::new(&self.header.schedule)?)
    }
}

/// One tensor to write.
#[derive(Clone, Copy, Debug)]
pub struct TensorData<'a> {
    /// The name the table lists: the tensor's [`crate::params::TensorName`] in diffusion_policy
    /// naming (its `Display`), at most [`MAX_NAME_LEN`] bytes.
    pub name: &'a str,
    /// Dimensions, outermost first (rank 1 to 4).
    pub shape: &'a [u32],
    /// The values in row-major order, as many as `shape` has elements.
    pub data: &'a [f32],
}

/// Why a model file could not be written.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WriteError {
    /// The output buffer is smaller than [`encoded_len`].
    BufferTooSmall {
        /// Bytes the file needs.
        needed: usize,
        /// Bytes the output buffer holds.
        got: usize,
    },
    /// A name is longer than [`MAX_NAME_LEN`], a shape has rank 0 or above 4, or data and
    /// shape disagree.
    BadTensor {
        /// Position of the tensor in `tensors` (int8 blobs counted after them).
        index: usize,
    },
    /// The file would exceed 4 GiB.
    TooLarge,
    /// The result does not parse: the tensors do not match the configuration.
    Invalid(ModelFileError),
}

impl core::fmt::Display for WriteError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            WriteError::BufferTooSmall { needed, got } => {
                write!(f, "output buffer of {got} bytes, {needed} needed")
            }
            WriteError::BadTensor { index } => write!(f, "tensor {index} is malformed"),
            WriteError::TooLarge => write!(f, "model file would exceed 4 GiB"),
            WriteError::Invalid(e) => write!(f, "tensors do not match the configuration: {e}"),
        }
    }
}

impl core::error::Error for WriteError {}

fn blob_entry<'a>(
    name: &'a str,
    blob: &[u8],
    index: usize,
    offset: usize,
) -> Result<TensorEntry<'a>, WriteError> {
    let len = u32::try_from(blob.len()).map_err(|_| WriteError::TooLarge)?;
    Ok(TensorEntry {
        name,
        dtype: DType::I8,
        shape: heapless::Vec::from_slice(&[len]).map_err(|_| WriteError::BadTensor { index })?,
        offset: u32::try_from(offset).map_err(|_| WriteError::TooLarge)?,
        len,
    })
}

fn entry_of<'a>(
    t: &TensorData<'a>,
    index: usize,
    offset: usize,
) -> Result<TensorEntry<'a>, WriteError> {
    let bad = WriteError::BadTensor { index };
    let shape = Shape::new(t.shape).ok_or(bad)?;
    if t.name.len() > MAX_NAME_LEN || shape.numel() != t.data.len() as u64 {
        return Err(bad);
    }
    let len = u32::try_from(t.data.len() * 4).map_err(|_| WriteError::TooLarge)?;
    Ok(TensorEntry {
        name: t.name,
        dtype: DType::F32,
        shape: heapless::Vec::from_slice(t.shape).map_err(|_| bad)?,
        offset: u32::try_from(offset).map_err(|_| WriteError::TooLarge)?,
        len,
    })
}

/// Serializes into `out`, returning bytes used; `measure_only` skips the writes.
fn encode(
    header: &Header,
    tensors: &[TensorData<'_>],
    blobs: &[(&str, &[u8])],
    out: &mut [u8],
    measure_only: bool,
) -> Result<usize, WriteError> {
    let mut buf = [0u8; 2 * MAX_NAME_LEN + 128];
    let mut pos = PRELUDE_LEN;
    let put = |bytes: &[u8], pos: &mut usize, out: &mut [u8]| {
        if !measure_only {
            out[*pos..*pos + bytes.len()].copy_from_slice(bytes);
        }
        *pos += bytes.len();
    };
    let h = postcard::to_slice(header, &mut buf).map_err(|_| WriteError::TooLarge)?;
    put(h, &mut pos, out);
    let mut offset = 0usize;
    for (i, t) in tensors.iter().enumerate() {
        let e = entry_of(t, i, offset)?;
        offset += e.len as usize;
        let b = postcard::to_slice(&e, &mut buf).map_err(|_| WriteError::BadTensor { index: i })?;
        put(b, &mut pos, out);
    }
    for (i, (name, blob)) in blobs.iter().enumerate() {
        let e = blob_entry(name, blob, tensors.len() + i, offset)?;
        offset += blob.len();
        let b = postcard::to_slice(&e, &mut buf).map_err(|_| WriteError::TooLarge)?;
        put(b, &mut pos, out);
    }
    let header_len = pos - PRELUDE_LEN;
    let data_offset = pos.div_ceil(DATA_ALIGN) * DATA_ALIGN;
    let file_len = data_offset + offset;
    if file_len > u32::MAX as usize {
        return Err(WriteError::TooLarge);
    }
    if measure_only {
        return Ok(file_len);
    }
    out[pos..data_offset].fill(0);
    let mut at = data_offset;
    for t in tensors {
        for &v in t.data {
            out[at..at + 4].copy_from_slice(&v.to_le_bytes());
            at += 4;
        }
    }
    for (_, blob) in blobs {
        out[at..at + blob.len()].copy_from_slice(blob);
        at += blob.len();
    }
    out[0..4].copy_from_slice(&MAGIC);
    out[4..6].copy_from_slice(&FORMAT_VERSION.to_le_bytes());
    out[6..8].fill(0);
    out[8..12].copy_from_slice(&(header_len as u32).to_le_bytes());
    out[12..16].copy_from_slice(&(data_offset as u32).to_le_bytes());
    out[16..20].copy_from_slice(&(file_len as u32).to_le_bytes());
    let mut crc = Crc32::default();
    crc.update(&out[..20]);
    crc.update(&out[PRELUDE_LEN..file_len]);
    out[20..24].copy_from_slice(&crc.finish().to_le_bytes());
    Ok(file_len)
}

/// The configurations a model file stores.
#[derive(Clone, Copy, Debug)]
pub struct Configs<'c> {
    /// The denoising U-Net's architecture.
    pub unet: &'c UnetConfig,
    /// The training noise schedule.
    pub schedule: &'c ScheduleConfig,
    /// Observation frames and executed actions per policy call.
    pub policy: &'c PolicyConfig,
    /// The observation encoder; `None` when the condition is given as features.
    pub encoder: Option<&'c EncoderConfig>,
    /// What the encoder's low-dim values are ([`LowDimLayout::Unrecorded`] when not known).
    pub low_dim_layout: &'c LowDimLayout,
}

impl Configs<'_> {
    fn header(
        &self,
        n: usize,
        unet_weights: WeightFormat,
        encoder_weights: WeightFormat,
    ) -> Header {
        Header {
            unet: self.unet.clone(),
            schedule: self.schedule.clone(),
            policy: self.policy.clone(),
            encoder: self.encoder.cloned(),
            tensor_count: n as u32,
            unet_weights,
            encoder_weights,
            low_dim_layout: self.low_dim_layout.clone(),
        }
    }
}

/// Bytes [`write()`] needs for a model without an encoder.
pub fn encoded_len(
    unet: &UnetConfig,
    schedule: &ScheduleConfig,
    policy: &PolicyConfig,
    tensors: &[TensorData<'_>],
) -> Result<usize, WriteError> {
    let configs = Configs {
        unet,
        schedule,
        policy,
        encoder: None,
        low_dim_layout: &LowDimLayout::Unrecorded,
    };
    encoded_len_of(&configs, tensors)
}

/// Bytes [`write_configs`] needs.
pub fn encoded_len_of(
    configs: &Configs<'_>,
    tensors: &[TensorData<'_>],
) -> Result<usize, WriteError> {
    encode(
        &configs.header(tensors.len(), WeightFormat::F32, WeightFormat::F32),
        tensors,
        &[],
        &mut [],
        true,
    )
}

/// Writes a model file without an encoder; see [`write_configs`].
pub fn write(
    unet: &UnetConfig,
    schedule: &ScheduleConfig,
    policy: &PolicyConfig,
    tensors: &[TensorData<'_>],
    out: &mut [u8],
) -> Result<usize, WriteError> {
    let configs = Configs {
        unet,
        schedule,
        policy,
        encoder: None,
        low_dim_layout: &LowDimLayout::Unrecorded,
    };
    write_configs(&configs, tensors, out)
}

/// Writes a model file into `out` and checks it by parsing it back. `tensors` must be those of
/// [`crate::params::for_each_model_tensor`], in that order. Returns the file length.
pub fn write_configs(
    configs: &Configs<'_>,
    tensors: &[TensorData<'_>],
    out: &mut [u8],
) -> Result<usize, WriteError> {
    let header = configs.header(tensors.len(), WeightFormat::F32, WeightFormat::F32);
    write_header(&header, tensors, &[], out)
}

fn write_header(
    header: &Header,
    tensors: &[TensorData<'_>],
    blobs: &[(&str, &[u8])],
    out: &mut [u8],
) -> Result<usize, WriteError> {
    let needed = encode(header, tensors, blobs, &mut [], true)?;
    if out.len() < needed {
        return Err(WriteError::BufferTooSmall {
            needed,
            got: out.len(),
        });
    }
    let n = encode(header, tensors, blobs, out, false)?;
    Model::parse(&out[..n]).map_err(WriteError::Invalid)?;
    Ok(n)
}

/// The int8 blobs of a model: the U-Net's, and the image encoder's when it is int8 too.
#[derive(Clone, Copy, Debug)]
pub struct Int8Parts<'a> {
    /// The int8 image encoder's blob ([`crate::encoder_int8`]); `None` keeps the encoder, if
    /// any, in f32.
    pub encoder: Option<&'a [u8]>,
    /// The int8 U-Net's blob ([`crate::unet_int8`]).
    pub unet: &'a [u8],
}

impl<'a> Int8Parts<'a> {
    fn blobs(&self) -> heapless::Vec<(&'static str, &'a [u8]), 2> {
        let mut v = heapless::Vec::new();
        if let Some(e) = self.encoder {
            let _ = v.push((INT8_ENCODER_TENSOR, e));
        }
        let _ = v.push((INT8_UNET_TENSOR, self.unet));
        v
    }
    fn header(&self, configs: &Configs<'_>, f32_tensors: usize) -> Header {
        let enc = if self.encoder.is_some() {
            WeightFormat::Int8
        } else {
            WeightFormat::F32
        };
        let blobs = 1 + usize::from(self.encoder.is_some());
        configs.header(f32_tensors + blobs, WeightFormat::Int8, enc)
    }
}

/// Bytes [`write_int8`] needs.
pub fn encoded_len_int8(
    configs: &Configs<'_>,
    tensors: &[TensorData<'_>],
    parts: Int8Parts<'_>,
) -> Result<usize, WriteError> {
    encode(
        &parts.header(configs, tensors.len()),
        tensors,
        &parts.blobs(),
        &mut [],
        true,
    )
}

/// Writes an int8 model: `tensors` are the f32 ones the file keeps, in order (the action
/// normalizer, then the encoder's f32 tensors, or only its low-dim normalizer when
/// `parts.encoder` holds the int8 image encoder), followed by the blobs.
pub fn write_int8(
    configs: &Configs<'_>,
    tensors: &[TensorData<'_>],
    parts: Int8Parts<'_>,
    out: &mut [u8],
) -> Result<usize, WriteError> {
    write_header(
        &parts.header(configs, tensors.len()),
        tensors,
        &parts.blobs(),
        out,
    )
}
