//! Test inputs: observations and noise seeds, and the blob the firmware embeds (its layout:
//! `crossway_firmware_protocol::input`).

use anyhow::{anyhow, Result};
use crossway_core::rng::GaussianRng;
use crossway_core::schedule::SchedulerKind;
pub use crossway_firmware_protocol::input::Precision;
use crossway_firmware_protocol::input::{Header, HEADER_LEN};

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

/// The blob the firmware parses.
pub fn encode(
    precision: Precision,
    kind: SchedulerKind,
    steps: u32,
    frames_len: usize,
    low_dim_len: usize,
    inputs: &[TestInput],
) -> Result<Vec<u8>> {
    let header = Header {
        precision,
        count: inputs.len(),
        steps,
        kind,
        frames_len,
        low_dim_len,
        calib_iters: CALIBRATION_ITERS,
    };
    let mut b = vec![0u8; header.blob_len()];
    b[..HEADER_LEN].copy_from_slice(&header.encode());
    for (i, inp) in inputs.iter().enumerate() {
        header
            .write_record(&mut b, i, inp.seed, &inp.low_dim, &inp.frames)
            .map_err(|e| anyhow!("test input {i}: {e}"))?;
    }
    Ok(b)
}
