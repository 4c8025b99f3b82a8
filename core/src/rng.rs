//! A seedable Gaussian noise generator that gives the same numbers on every target: integer
//! xoshiro128++ and the Marsaglia polar method in f32 (libm's `logf` and `sqrtf` are pure f32).

/// Something that fills buffers with standard Gaussian noise. The sampler draws the initial
/// sample first, then one buffer per DDPM step with `t > 0`.
pub trait NoiseSource {
    /// Fills `out` with independent standard Gaussian values.
    fn fill_gaussian(&mut self, out: &mut [f32]);
}

/// xoshiro128++ with a Gaussian on top.
#[derive(Clone, Debug)]
pub struct GaussianRng {
    s: [u32; 4],
    spare: Option<f32>,
}

impl GaussianRng {
    /// A generator from a 64-bit seed (expanded with SplitMix64, so nearby seeds decorrelate).
    pub fn new(seed: u64) -> Self {
        let mut z = seed;
        let mut next = || {
            z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut x = z;
            x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            x ^ (x >> 31)
        };
        let (a, b) = (next(), next());
        let mut s = [a as u32, (a >> 32) as u32, b as u32, (b >> 32) as u32];
        if s == [0; 4] {
            s[0] = 1;
        }
        GaussianRng { s, spare: None }
    }

    /// The next 32 random bits.
    pub fn next_u32(&mut self) -> u32 {
        let s = &mut self.s;
        let result = s[0].wrapping_add(s[3]).rotate_left(7).wrapping_add(s[0]);
        let t = s[1] << 9;
        s[2] ^= s[0];
        s[3] ^= s[1];
        s[1] ^= s[2];
        s[0] ^= s[3];
        s[2] ^= t;
        s[3] = s[3].rotate_left(11);
        result
    }

    /// Uniform in [-1, 1) with 24 bits of precision.
    fn uniform_pm1(&mut self) -> f32 {
        (self.next_u32() >> 8) as f32 * (2.0 / 16_777_216.0) - 1.0
    }

    /// One standard Gaussian value.
    pub fn gaussian(&mut self) -> f32 {
        if let Some(v) = self.spare.take() {
            return v;
        }
        loop {
            let u = self.uniform_pm1();
            let v = self.uniform_pm1();
            let s = u * u + v * v;
            if s > 0.0 && s < 1.0 {
                let m = libm::sqrtf(-2.0 * libm::logf(s) / s);
                self.spare = Some(v * m);
                return u * m;
            }
        }
    }
}

impl NoiseSource for GaussianRng {
    fn fill_gaussian(&mut self, out: &mut [f32]) {
        for v in out {
            *v = self.gaussian();
        }
    }
}
