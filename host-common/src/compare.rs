//! Comparing two runs of a policy: the error metric of the firmware's accuracy report and of
//! int8 quantization against its f32 source.

/// Running max and mean of `|a - b|` over paired values; a NaN difference makes the max
/// infinite, so a broken output can never look accurate.
#[derive(Clone, Copy, Debug, Default)]
pub struct AbsError {
    pub values: usize,
    pub max_abs: f32,
    pub sum: f64,
}

impl AbsError {
    pub fn add(&mut self, a: &[f32], b: &[f32]) {
        for (x, y) in a.iter().zip(b) {
            let d = (x - y).abs();
            self.max_abs = if d.is_nan() {
                f32::INFINITY
            } else {
                self.max_abs.max(d)
            };
            self.sum += f64::from(d);
            self.values += 1;
        }
    }
    pub fn mean_abs(&self) -> f64 {
        self.sum / self.values.max(1) as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn max_and_mean_over_every_pair_and_a_nan_is_never_accurate() {
        let mut e = AbsError::default();
        e.add(&[1.0, 2.0], &[1.5, 2.0]);
        e.add(&[-1.0], &[1.0]);
        assert_eq!((e.values, e.max_abs), (3, 2.0));
        assert!((e.mean_abs() - 2.5 / 3.0).abs() < 1e-12);
        e.add(&[f32::NAN], &[0.0]);
        assert_eq!(e.max_abs, f32::INFINITY);
        assert_eq!(AbsError::default().mean_abs(), 0.0);
    }
}
