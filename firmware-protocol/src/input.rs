//! The input blob: test observations and noise seeds, embedded in the firmware at build time.
//!
//! ```text
//! offset  size  field (little-endian)
//!      0     4  magic "CWIN"
//!      4     1  version = 1
//!      5     1  precision: 0 = f32 U-Net, 1 = int8 U-Net
//!      6     2  reserved, 0
//!      8     4  number of inputs N
//!     12     4  sampler steps K
//!     16     4  scheduler: 0 = DDIM, 1 = DDPM
//!     20     4  frame bytes per input (n_obs * frame_len)
//!     24     4  low-dim f32 values per input (n_obs * low_dim)
//!     28     4  calibration loop iterations
//!     32        N records: noise seed (u64), low-dim values (f32), frames (u8 HWC), padded to 4
//! ```

use core::fmt;

use crossway_core::schedule::SchedulerKind;

pub const MAGIC: [u8; 4] = *b"CWIN";
pub const VERSION: u8 = 1;
pub const HEADER_LEN: usize = 32;

/// The model's U-Net format, and so the parity the host asks of the firmware.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Precision {
    /// The f32 encoder and U-Net: parity within a bound.
    F32 = 0,
    /// A model file whose U-Net weights are int8 (`WeightFormat::Int8`): parity bit for bit.
    Int8 = 1,
}

impl Precision {
    pub fn name(self) -> &'static str {
        match self {
            Precision::F32 => "f32",
            Precision::Int8 => "int8",
        }
    }

    fn from_byte(b: u8) -> Option<Self> {
        match b {
            0 => Some(Precision::F32),
            1 => Some(Precision::Int8),
            _ => None,
        }
    }
}

/// Why a blob is refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum InputError {
    /// Shorter than a header, or not starting with [`MAGIC`]: no blob was embedded.
    Missing,
    Version(u8),
    Precision(u8),
    Scheduler(u32),
    /// The records do not fill the body as the header says.
    Length {
        expected: usize,
        found: usize,
    },
    /// A record to write has other lengths than the header's.
    Record,
}

impl fmt::Display for InputError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            InputError::Missing => {
                write!(
                    f,
                    "no input blob embedded (build through crossway-firmware-sim)"
                )
            }
            InputError::Version(v) => {
                write!(f, "input blob version {v}, this firmware reads {VERSION}")
            }
            InputError::Precision(p) => write!(f, "unknown precision {p} in the input blob"),
            InputError::Scheduler(k) => write!(f, "unknown scheduler kind {k} in the input blob"),
            InputError::Length { expected, found } => write!(
                f,
                "input blob body is {found} bytes where its header implies {expected}"
            ),
            InputError::Record => write!(f, "a test input's lengths differ from the header's"),
        }
    }
}

/// The header: what every record holds and how the firmware runs it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Header {
    pub precision: Precision,
    pub count: usize,
    pub steps: u32,
    pub kind: SchedulerKind,
    /// Frame bytes per input (all `n_obs` frames).
    pub frames_len: usize,
    /// Low-dim f32 values per input (all `n_obs` frames).
    pub low_dim_len: usize,
    /// Iterations of the firmware's 2-instruction calibration loop.
    pub calib_iters: u32,
}

fn le32(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

impl Header {
    /// Bytes of one record: seed, low-dim values, frames padded to 4.
    pub fn record_len(&self) -> usize {
        8 + 4 * self.low_dim_len + self.frames_len.div_ceil(4) * 4
    }

    /// Bytes of the whole blob.
    pub fn blob_len(&self) -> usize {
        HEADER_LEN + self.count * self.record_len()
    }

    /// The header's bytes.
    pub fn encode(&self) -> [u8; HEADER_LEN] {
        let mut b = [0u8; HEADER_LEN];
        b[0..4].copy_from_slice(&MAGIC);
        b[4] = VERSION;
        b[5] = self.precision as u8;
        let kind = match self.kind {
            SchedulerKind::Ddim => 0u32,
            SchedulerKind::Ddpm => 1,
        };
        let words = [
            self.count as u32,
            self.steps,
            kind,
            self.frames_len as u32,
            self.low_dim_len as u32,
            self.calib_iters,
        ];
        for (i, w) in words.iter().enumerate() {
            b[8 + 4 * i..12 + 4 * i].copy_from_slice(&w.to_le_bytes());
        }
        b
    }

    /// Writes record `i` (its seed, low-dim values and frames) into `blob`, a buffer of
    /// [`blob_len`](Self::blob_len) bytes whose header this is.
    pub fn write_record(
        &self,
        blob: &mut [u8],
        i: usize,
        seed: u64,
        low_dim: &[f32],
        frames: &[u8],
    ) -> Result<(), InputError> {
        if low_dim.len() != self.low_dim_len
            || frames.len() != self.frames_len
            || i >= self.count
            || blob.len() != self.blob_len()
        {
            return Err(InputError::Record);
        }
        let at = HEADER_LEN + i * self.record_len();
        let r = &mut blob[at..at + self.record_len()];
        r[..8].copy_from_slice(&seed.to_le_bytes());
        for (v, b) in low_dim.iter().zip(r[8..].chunks_exact_mut(4)) {
            b.copy_from_slice(&v.to_le_bytes());
        }
        let ld = 8 + 4 * self.low_dim_len;
        r[ld..ld + frames.len()].copy_from_slice(frames);
        r[ld + frames.len()..].fill(0);
        Ok(())
    }
}

/// A blob read in place.
#[derive(Clone, Copy, Debug)]
pub struct Inputs<'a> {
    pub header: Header,
    body: &'a [u8],
}

/// One record of a blob.
#[derive(Clone, Copy, Debug)]
pub struct Record<'a> {
    pub seed: u64,
    /// `low_dim_len` f32 values, little-endian.
    low_dim: &'a [u8],
    pub frames: &'a [u8],
}

impl Record<'_> {
    /// Fills `out` (the header's `low_dim_len` values) with the record's low-dim values.
    pub fn low_dim_into(&self, out: &mut [f32]) {
        for (v, b) in out.iter_mut().zip(self.low_dim.chunks_exact(4)) {
            *v = f32::from_le_bytes([b[0], b[1], b[2], b[3]]);
        }
    }
}

impl<'a> Inputs<'a> {
    /// Checks a blob's header and length.
    pub fn parse(b: &'a [u8]) -> Result<Self, InputError> {
        if b.len() < HEADER_LEN || b[0..4] != MAGIC {
            return Err(InputError::Missing);
        }
        if b[4] != VERSION {
            return Err(InputError::Version(b[4]));
        }
        let precision = Precision::from_byte(b[5]).ok_or(InputError::Precision(b[5]))?;
        let kind = match le32(b, 16) {
            0 => SchedulerKind::Ddim,
            1 => SchedulerKind::Ddpm,
            k => return Err(InputError::Scheduler(k)),
        };
        let header = Header {
            precision,
            count: le32(b, 8) as usize,
            steps: le32(b, 12),
            kind,
            frames_len: le32(b, 20) as usize,
            low_dim_len: le32(b, 24) as usize,
            calib_iters: le32(b, 28),
        };
        let body = &b[HEADER_LEN..];
        let expected = header.count.checked_mul(header.record_len());
        if expected != Some(body.len()) {
            return Err(InputError::Length {
                expected: expected.unwrap_or(usize::MAX),
                found: body.len(),
            });
        }
        Ok(Inputs { header, body })
    }

    /// Record `i`, `None` past the last.
    pub fn get(&self, i: usize) -> Option<Record<'a>> {
        if i >= self.header.count {
            return None;
        }
        let n = self.header.record_len();
        let r = &self.body[i * n..(i + 1) * n];
        let ld = 8 + 4 * self.header.low_dim_len;
        Some(Record {
            seed: u64::from_le_bytes([r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7]]),
            low_dim: &r[8..ld],
            frames: &r[ld..ld + self.header.frames_len],
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header(count: usize) -> Header {
        Header {
            precision: Precision::Int8,
            count,
            steps: 10,
            kind: SchedulerKind::Ddpm,
            frames_len: 3,
            low_dim_len: 2,
            calib_iters: 1000,
        }
    }

    #[test]
    fn a_blob_reads_back_what_was_written() {
        let h = header(2);
        let mut blob = vec![0u8; h.blob_len()];
        blob[..HEADER_LEN].copy_from_slice(&h.encode());
        h.write_record(&mut blob, 0, 7, &[0.5, -1.0], &[1, 2, 3])
            .unwrap();
        h.write_record(&mut blob, 1, u64::MAX, &[2.0, 3.0], &[4, 5, 6])
            .unwrap();
        // The layout of the module docs, byte for byte.
        assert_eq!(&blob[0..8], b"CWIN\x01\x01\x00\x00");
        assert_eq!(blob.len(), 32 + 2 * (8 + 8 + 4));
        assert_eq!(u64::from_le_bytes(blob[32..40].try_into().unwrap()), 7);
        assert_eq!(&blob[48..52], &[1, 2, 3, 0]);
        let inputs = Inputs::parse(&blob).unwrap();
        assert_eq!(inputs.header, h);
        let r = inputs.get(1).unwrap();
        assert_eq!((r.seed, r.frames), (u64::MAX, &[4u8, 5, 6][..]));
        let mut ld = [0.0; 2];
        r.low_dim_into(&mut ld);
        assert_eq!(ld, [2.0, 3.0]);
        assert!(inputs.get(2).is_none());
    }

    #[test]
    fn bad_blobs_say_what_is_wrong() {
        let h = header(1);
        let mut blob = vec![0u8; h.blob_len()];
        blob[..HEADER_LEN].copy_from_slice(&h.encode());
        assert_eq!(Inputs::parse(&blob[..10]).unwrap_err(), InputError::Missing);
        let mut b = blob.clone();
        b[4] = 2;
        assert_eq!(Inputs::parse(&b).unwrap_err(), InputError::Version(2));
        let mut b = blob.clone();
        b[5] = 9;
        assert_eq!(Inputs::parse(&b).unwrap_err(), InputError::Precision(9));
        let mut b = blob.clone();
        b[16] = 5;
        assert_eq!(Inputs::parse(&b).unwrap_err(), InputError::Scheduler(5));
        assert_eq!(
            Inputs::parse(&blob[..blob.len() - 4]).unwrap_err(),
            InputError::Length {
                expected: 20,
                found: 16
            }
        );
        assert_eq!(
            h.write_record(&mut blob, 0, 0, &[1.0], &[1, 2, 3]),
            Err(InputError::Record)
        );
        assert!(InputError::Version(2).to_string().contains("version 2"));
    }
}
