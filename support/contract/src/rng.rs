//! SplitMix64 (Steele, Lea and Flood 2014): tiny, fast, and its whole state is one `u64`, so a
//! resumed run continues its stream. Every seeded choice in surgforge draws from it, and its streams
//! are frozen: the same seed gives the same numbers on every platform and release (a golden test
//! below holds the first values). Changing any method here changes outputs and needs VERSION bumps.

/// The generator; the field is its state (serialized as that one number, so a checkpoint holds it).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct SplitMix64(pub u64);

impl SplitMix64 {
    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1), from the top 53 bits.
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }

    /// Uniform in `0..n` (`n > 0`; 0 when `n` is 0). Modulo bias is below 2⁻⁴⁰ for the sizes used.
    pub fn below(&mut self, n: usize) -> usize {
        if n == 0 {
            return 0;
        }
        (self.next_u64() % n as u64) as usize
    }

    /// True with probability `p`.
    pub fn chance(&mut self, p: f64) -> bool {
        self.uniform() < p
    }

    /// Standard normal (Box–Muller, one value per two draws).
    pub fn gaussian(&mut self) -> f64 {
        let u = self.uniform().max(1e-300);
        let v = self.uniform();
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The frozen streams: these values are in every phantom, variant, augmentation and expert
    /// episode ever written. If this test fails, outputs changed.
    #[test]
    fn golden_stream() {
        let mut r = SplitMix64(0);
        let first: Vec<u64> = (0..3).map(|_| r.next_u64()).collect();
        // The reference values of SplitMix64 seeded with 0 (as in Vigna's splitmix64.c).
        assert_eq!(first, [0xE220_A839_7B1D_CDAF, 0x6E78_9E6A_A1B9_65F4, 0x06C4_5D18_8009_454F]);
        let mut r = SplitMix64(42);
        assert_eq!(r.next_u64(), 0xBDD7_3226_2FEB_6E95);
        // uniform() is the top 53 bits over 2^53: exact.
        assert_eq!(SplitMix64(7).uniform().to_bits(), 0x3FD8_F2F8_7916_4C82);
        // gaussian() goes through the platform's ln and cos: the same to the last few ulps.
        assert!((SplitMix64(1).gaussian() - -0.028249746095854702).abs() < 1e-15);
        let mut r = SplitMix64(3);
        let (a, b) = (r.next_u64(), r.next_u64());
        assert_ne!(a, b);
        assert_eq!(
            r,
            SplitMix64(3u64.wrapping_add(0x9E37_79B9_7F4A_7C15u64.wrapping_mul(2))),
            "the state is the seed plus n steps"
        );
    }

    #[test]
    fn ranges_hold() {
        let mut r = SplitMix64(9);
        for _ in 0..1000 {
            let x = r.range(-2.0, 3.0);
            assert!((-2.0..3.0).contains(&x));
            assert!(r.below(7) < 7);
        }
        assert_eq!(r.below(0), 0);
    }
}
