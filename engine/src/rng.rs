//! One seeded random generator for the whole project (tests, benches, synthetic models and
//! example data, the browser build too): SplitMix64, so streams are reproducible everywhere
//! and no crate is needed.

/// SplitMix64: 64 bits of state, every seed gives a full-period stream.
#[derive(Clone, Debug)]
pub struct Rng(u64);

impl Rng {
    /// Seeded generator.
    pub fn new(seed: u64) -> Rng {
        Rng(seed)
    }

    /// The generator's state: `Rng::new(r.state())` continues `r`'s stream exactly
    /// (checkpoints).
    pub fn state(&self) -> u64 {
        self.0
    }

    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// f32 uniform in [lo, hi) from the top 24 bits (one draw).
    pub fn uniform(&mut self, lo: f32, hi: f32) -> f32 {
        let u = (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32;
        lo + (hi - lo) * u
    }

    /// f64 uniform in [lo, hi) from the top 53 bits (one draw).
    pub fn uniform_f64(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * ((self.next_u64() >> 11) as f64 / (1u64 << 53) as f64)
    }

    /// f32 uniform in [lo, hi) drawn through [`Rng::uniform_f64`] (53 bits, then rounded).
    pub fn uniform_f64_as_f32(&mut self, lo: f32, hi: f32) -> f32 {
        self.uniform_f64(lo as f64, hi as f64) as f32
    }

    /// Integer uniform in `0..n` (`0` when `n` is 0).
    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n.max(1) as u64) as usize
    }

    /// `n` f32 values uniform in [lo, hi) ([`Rng::uniform`] each).
    pub fn vec(&mut self, n: usize, lo: f32, hi: f32) -> Vec<f32> {
        (0..n).map(|_| self.uniform(lo, hi)).collect()
    }

    /// `n` roughly standard-normal f32 values (a scaled sum of four uniforms: cheap, bounded).
    pub fn normal(&mut self, n: usize) -> Vec<f32> {
        (0..n).map(|_| (0..4).map(|_| self.uniform(-1.0, 1.0)).sum::<f32>() * 0.866).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::Rng;

    #[test]
    fn splitmix64_reference_stream() {
        // First outputs of SplitMix64 seeded with 1234567 (Vigna's splitmix64.c).
        let mut r = Rng::new(1234567);
        assert_eq!(r.next_u64(), 6457827717110365317);
        assert_eq!(r.next_u64(), 3203168211198807973);
    }

    #[test]
    fn uniforms_stay_in_range() {
        let mut r = Rng::new(7);
        for _ in 0..1000 {
            let u = r.uniform(-2.0, 3.0);
            assert!((-2.0..3.0).contains(&u));
            let d = r.uniform_f64(0.5, 0.75);
            assert!((0.5..0.75).contains(&d));
            assert!(r.below(5) < 5);
        }
        assert_eq!(r.below(0), 0);
    }
}
