//! Cascade (pairwise) summation of f32 values, streaming and allocation-free.
//!
//! One running f32 sum over a GroupNorm group (tens of thousands of values in a ResNet stage)
//! loses about `n·ε` of the total in the worst case; PyTorch sums in cascade, and the difference
//! reached 3e-5 in the encoder's features and 1.6e-4 after DDIM's amplification
//! (docs/core.md, "Floating point on the device"). Summing blocks of [`BLOCK`] values and adding equal-sized partial sums
//! pairwise bounds the error by about `(BLOCK + log2(n / BLOCK))·ε` instead, at one add and one
//! compare a value and no buffer: the partial sums live in a binary counter of [`LEVELS`] slots.

/// Values added in one running sum before the sum joins the cascade.
pub const BLOCK: u32 = 32;

/// Slots of the binary counter: slot `k` holds the sum of `2^k` blocks while bit `k` of the block
/// count is set. 64 slots hold more blocks than any `usize` can count values.
const LEVELS: usize = 64;

/// A cascade sum in progress: [`add`](Self::add) values, then read [`total`](Self::total).
///
/// ```
/// use crossway_core::nn::CascadeSum;
/// let mut s = CascadeSum::new();
/// for _ in 0..1_000_000 {
///     s.add(0.1);
/// }
/// // A running f32 sum gives 100958.34; the exact total of the f32 value 0.1 a million times
/// // is 100000.0015.
/// assert!((s.total() - 100_000.0).abs() < 0.05);
/// ```
#[derive(Clone, Debug)]
pub struct CascadeSum {
    block: f32,
    in_block: u32,
    blocks: u64,
    levels: [f32; LEVELS],
}

impl Default for CascadeSum {
    fn default() -> Self {
        Self::new()
    }
}

impl CascadeSum {
    /// An empty sum (total 0).
    pub const fn new() -> Self {
        CascadeSum {
            block: 0.0,
            in_block: 0,
            blocks: 0,
            levels: [0.0; LEVELS],
        }
    }

    /// Adds `v`.
    #[inline(always)]
    pub fn add(&mut self, v: f32) {
        self.block += v;
        self.in_block += 1;
        if self.in_block == BLOCK {
            self.close_block();
        }
    }

    /// Moves the full block into the counter, merging equal-sized partials as a binary
    /// increment carries.
    #[inline(never)]
    fn close_block(&mut self) {
        let mut s = self.block;
        let mut k = 0;
        while k + 1 < LEVELS && self.blocks & (1 << k) != 0 {
            s += self.levels[k];
            k += 1;
        }
        self.levels[k] = s;
        self.blocks = self.blocks.wrapping_add(1);
        self.block = 0.0;
        self.in_block = 0;
    }

    /// The sum of the values added so far: the open block, then the partials from the
    /// smallest up.
    pub fn total(&self) -> f32 {
        let mut s = self.block;
        for (k, level) in self.levels.iter().enumerate() {
            if self.blocks & (1 << k) != 0 {
                s += level;
            }
        }
        s
    }
}

/// The cascade sum of `values` ([`CascadeSum`]).
#[inline]
pub fn cascade_sum(values: impl IntoIterator<Item = f32>) -> f32 {
    let mut s = CascadeSum::new();
    for v in values {
        s.add(v);
    }
    s.total()
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use std::vec::Vec;

    /// The exact sum of f32 values, in f64 (exact for these magnitudes and counts).
    fn exact(values: &[f32]) -> f64 {
        values.iter().map(|&v| v as f64).sum()
    }

    #[test]
    fn a_block_or_less_is_the_running_sum() {
        let values: [f32; BLOCK as usize] = core::array::from_fn(|i| 1.0 / (i as f32 + 3.0));
        for n in 0..=values.len() {
            let running = values[..n].iter().fold(0.0f32, |s, &v| s + v);
            assert_eq!(
                cascade_sum(values[..n].iter().copied()),
                running,
                "{n} values"
            );
        }
    }

    #[test]
    fn partial_blocks_and_uneven_counts_sum_every_value_once() {
        // Integers: every order of summation is exact, so a lost or doubled value shows.
        for n in [31usize, 32, 33, 64, 65, 95, 96, 97, 1000, 4097] {
            let values: Vec<f32> = (0..n).map(|i| (i % 7) as f32).collect();
            assert_eq!(
                cascade_sum(values.iter().copied()) as f64,
                exact(&values),
                "{n}"
            );
        }
    }

    #[test]
    fn the_cascade_is_far_closer_than_a_running_sum_on_a_large_group() {
        // 36,864 values (a 16-channel group of a 48 x 48 ResNet plane) with a large mean.
        let mut seed = 7u32;
        let values: Vec<f32> = (0..36_864)
            .map(|_| {
                seed = seed.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                3.0 + (seed >> 8) as f32 / (1 << 24) as f32
            })
            .collect();
        let truth = exact(&values);
        let running = values.iter().fold(0.0f32, |s, &v| s + v) as f64;
        let cascade = cascade_sum(values.iter().copied()) as f64;
        let (e_run, e_cas) = ((running - truth).abs(), (cascade - truth).abs());
        std::println!("truth {truth}: running error {e_run}, cascade error {e_cas}");
        assert!(e_cas < 0.02, "cascade error {e_cas}");
        assert!(
            e_cas * 20.0 < e_run,
            "cascade {e_cas} against running {e_run}"
        );
    }
}
