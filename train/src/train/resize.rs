//! The reconstruction targets resized on the host: bilinear, `align_corners = false`, no
//! antialiasing (PyTorch's `interpolate(mode="bilinear")`, which the reference decoder's
//! targets follow), computed with the same operations in the same order as burn-flex's
//! `interpolate`, so the values are the ones the device resize gave, bit for bit. On the host
//! the step uploads the small targets instead of whole frames, and a GPU gets the CPU's values.

/// Each of `planes` square planes of `from x from` values in `frames`, resized to `to x to`.
pub fn bilinear(frames: &[f32], planes: usize, from: usize, to: usize) -> Vec<f32> {
    debug_assert_eq!(frames.len(), planes * from * from);
    // Source coordinate of output `o`: (o + 0.5) * from / to - 0.5, in f64, clamped at 0;
    // its lower neighbour, the upper one (clamped at the edge) and the weight of the upper.
    let ratio = from as f64 / to as f64;
    let taps: Vec<(usize, usize, f32)> = (0..to)
        .map(|o| {
            let at = (o as f64 + 0.5) * ratio - 0.5;
            let low = at.floor().max(0.0) as usize;
            let high = (low + 1).min(from - 1);
            (low, high, (at - low as f64).max(0.0) as f32)
        })
        .collect();
    let mut out = Vec::with_capacity(planes * to * to);
    for plane in frames.chunks_exact(from * from).take(planes) {
        for &(y0, y1, wy) in &taps {
            for &(x0, x1, wx) in &taps {
                let (a, b) = (plane[y0 * from + x0], plane[y0 * from + x1]);
                let (c, d) = (plane[y1 * from + x0], plane[y1 * from + x1]);
                out.push(
                    a * (1.0 - wx) * (1.0 - wy)
                        + b * wx * (1.0 - wy)
                        + c * (1.0 - wx) * wy
                        + d * wx * wy,
                );
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use burn::tensor::module::interpolate;
    use burn::tensor::ops::{InterpolateMode, InterpolateOptions};
    use burn::tensor::{Device, Tensor, TensorData};
    use crossway_host_common::rng::SplitRng;

    #[test]
    fn equals_burn_flex_interpolate_bit_for_bit() {
        let mut rng = SplitRng::new(9);
        // The decoders' sizes: 96-pixel Push-T frames to 16 and 32, the tests' 32 to 16, and
        // sizes that do not divide (an upsampling too).
        for (from, to) in [(96, 16), (96, 32), (32, 16), (84, 20), (7, 12)] {
            let planes = 6;
            let v: Vec<f32> = (0..planes * from * from)
                .map(|_| rng.uniform() as f32 * 2.0 - 1.0)
                .collect();
            let ours = super::bilinear(&v, planes, from, to);
            let t = Tensor::<4>::from_data(TensorData::new(v, [2, 3, from, from]), &Device::flex());
            let theirs: Vec<f32> = interpolate(
                t,
                InterpolateOptions::new(InterpolateMode::Bilinear)
                    .with_align_corners(false)
                    .with_output_size([to, to]),
            )
            .try_into_vec_as::<f32>()
            .unwrap();
            assert_eq!(ours.len(), theirs.len());
            let differ = ours
                .iter()
                .zip(&theirs)
                .filter(|(a, b)| a.to_bits() != b.to_bits())
                .count();
            assert_eq!(differ, 0, "{from} -> {to}: {differ} values differ");
        }
    }
}
