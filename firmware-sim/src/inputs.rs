//! Test inputs: observations and noise seeds, and the blob the firmware embeds.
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

use crossway_core::rng::GaussianRng;
use crossway_core::schedule::SchedulerKind;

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
}

/// Iterations of the firmware's 2-instruction calibration loop.
pub const CALIBRATION_ITERS: u32 = 10_000_000;

/// One observation and the seed of the sampler's noise.
#[derive(Clone, Debug, PartialEq)]
pub struct TestInput {
    pub seed: u64,
    /// `n_obs` frames, u8 HWC, back to back.
    pub frames: Vec<u8>,
    /// `n_obs * low_dim` raw (unnormalized) values.
    pub low_dim: Vec<f32>,
}

/// `n` deterministic synthetic observations of `n_obs` frames of `frame_len` bytes (square u8
/// HWC RGB: structured pixels with noise) and `n_obs * low_dim` low-dim values (in a Push-T-like
/// pixel range), noise seeds `0..n`.
pub fn synthetic(n_obs: usize, frame_len: usize, low_dim: usize, n: usize) -> Vec<TestInput> {
    let side = ((frame_len / 3) as f64).sqrt() as usize;
    (0..n)
        .map(|i| {
            let mut rng = GaussianRng::new(0x5EED_0000 + i as u64);
            let mut frames = Vec::with_capacity(n_obs * frame_len);
            for f in 0..n_obs {
                for y in 0..side {
                    for x in 0..side {
                        for c in 0..3 {
                            let base = (x * 5 + y * 3 + c * 60 + f * 9 + i * 17) % 200;
                            frames.push((base + (rng.next_u32() % 56) as usize) as u8);
                        }
                    }
                }
            }
            let low_dim = (0..n_obs * low_dim)
                .map(|_| 50.0 + (rng.next_u32() >> 8) as f32 / 16_777_216.0 * 400.0)
                .collect();
            TestInput {
                seed: i as u64,
                frames,
                low_dim,
            }
        })
        .collect()
}

/// The blob the firmware parses (layout in the module docs).
pub fn encode(
    precision: Precision,
    kind: SchedulerKind,
    steps: u32,
    frames_len: usize,
    low_dim_len: usize,
    inputs: &[TestInput],
) -> Vec<u8> {
    let mut b = Vec::new();
    b.extend_from_slice(b"CWIN");
    b.push(1);
    b.push(precision as u8);
    b.extend_from_slice(&[0, 0]);
    let kind = match kind {
        SchedulerKind::Ddim => 0u32,
        SchedulerKind::Ddpm => 1,
    };
    for v in [
        inputs.len() as u32,
        steps,
        kind,
        frames_len as u32,
        low_dim_len as u32,
        CALIBRATION_ITERS,
    ] {
        b.extend_from_slice(&v.to_le_bytes());
    }
    for inp in inputs {
        assert_eq!(inp.frames.len(), frames_len);
        assert_eq!(inp.low_dim.len(), low_dim_len);
        b.extend_from_slice(&inp.seed.to_le_bytes());
        for v in &inp.low_dim {
            b.extend_from_slice(&v.to_le_bytes());
        }
        b.extend_from_slice(&inp.frames);
        b.resize(b.len().div_ceil(4) * 4, 0);
    }
    b
}
