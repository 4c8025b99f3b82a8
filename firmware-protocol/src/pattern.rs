//! The test observation a board checks itself on at boot.
//!
//! A board has no runner beside it to compare with, so its firmware's build script runs the
//! embedded model on the host core on this observation (noise seed [`SEED`]) and embeds the
//! actions; at boot the board runs the same observation and must produce the same bits. The
//! observation is pure integer arithmetic in fixed-width types (`u32`, not `usize`, which is
//! 64 bits on the host and 32 on the target), so both sides fill the same bytes.

/// The noise seed of the self-check (`crossway_core::rng::GaussianRng::new`).
pub const SEED: u64 = 0;

/// Fills `frames` (u8 HWC frames back to back) with a structured pattern (diagonal ramps that
/// differ per channel, with a hash-like texture) and `low_dim` with values in Push-T's pixel
/// range (50 to 450).
pub fn fill(frames: &mut [u8], low_dim: &mut [f32]) {
    for (i, b) in (0u32..).zip(frames.iter_mut()) {
        let (pixel, channel) = (i / 3, i % 3);
        let ramp = (pixel.wrapping_mul(3) + channel * 71) % 200;
        let texture = (pixel.wrapping_mul(2_654_435_761) >> 13) % 56;
        *b = (ramp + texture) as u8;
    }
    for (j, v) in (0u32..).zip(low_dim.iter_mut()) {
        *v = 50.0 + ((j * 137) % 400) as f32;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_pattern_is_structured_and_in_range() {
        let (mut frames, mut low) = ([0u8; 3 * 96 * 96], [0.0f32; 4]);
        fill(&mut frames, &mut low);
        // Not constant, and every byte value the formula can make appears in a frame this size.
        let distinct = (0..=255u8).filter(|v| frames.contains(v)).count();
        assert_eq!(distinct, 255, "ramp 0..199 plus texture 0..55");
        assert_eq!(frames[0], 0);
        // Pixel 1, channel 0: ramp 3, texture (2654435761 >> 13) % 56 in 32 bits.
        assert_eq!(frames[3], 3 + ((2_654_435_761u32 >> 13) % 56) as u8);
        assert_eq!(low, [50.0, 187.0, 324.0, 61.0]);
    }
}
