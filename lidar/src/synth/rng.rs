//! The generator's randomness: the data layer's SplitMix64 ([`crate::rng`]) with the
//! `f32` draws scene building needs, so a scene is the same forever, whatever random-number crate
//! the workspace later resolves.

use crate::rng::{GAMMA, SplitMix64};

/// The SplitMix64 finaliser: a bijection of `u64` that spreads every input bit.
pub use crate::rng::mix64 as mix;

/// Hashes a sequence of words into one (order matters).
pub fn hash(words: &[u64]) -> u64 {
    words.iter().fold(0x005e_ed0f_5ca7_u64, |h, &w| mix(h ^ w.wrapping_add(GAMMA)))
}

/// FNV-1a of a string, to turn names into seed words.
pub fn hash_str(s: &str) -> u64 {
    s.bytes()
        .fold(0xcbf2_9ce4_8422_2325, |h, b| (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3))
}

/// A SplitMix64 stream.
#[derive(Clone, Debug)]
pub struct Rng(SplitMix64);

impl Rng {
    /// A stream seeded with `seed` (mixed first, so nearby seeds start far apart).
    pub fn new(seed: u64) -> Self {
        Rng(SplitMix64::new(mix(seed)))
    }

    /// The next 64 random bits.
    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        self.0.next_u64()
    }

    /// Uniform in `[0, 1)` with 24 bits of precision.
    #[inline]
    pub fn unit(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 * (1.0 / 16_777_216.0)
    }

    /// Uniform in `[lo, hi)`.
    #[inline]
    pub fn range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.unit()
    }

    /// Uniform in `[r.0, r.1)`.
    #[inline]
    pub fn within(&mut self, r: (f32, f32)) -> f32 {
        self.range(r.0, r.1)
    }

    /// Uniform integer in `lo..=hi`.
    pub fn int(&mut self, (lo, hi): (u32, u32)) -> u32 {
        if hi <= lo {
            return lo;
        }
        lo + ((u128::from(self.next_u64()) * u128::from(hi - lo + 1)) >> 64) as u32
    }

    /// True with probability `p`.
    #[inline]
    pub fn chance(&mut self, p: f32) -> bool {
        self.unit() < p
    }

    /// +1 or -1 with equal probability.
    pub fn sign(&mut self) -> f32 {
        if self.chance(0.5) { 1.0 } else { -1.0 }
    }

    /// A standard normal draw (Box–Muller, one of the pair).
    #[inline]
    pub fn normal(&mut self) -> f32 {
        let u1 = 1.0 - self.unit(); // in (0, 1]: the log is finite
        let u2 = self.unit();
        (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
    }

    /// An index drawn with the given (not necessarily normalised) weights.
    pub fn pick(&mut self, weights: &[f32]) -> usize {
        let total: f32 = weights.iter().sum();
        let mut x = self.unit() * total;
        for (i, w) in weights.iter().enumerate() {
            if x < *w {
                return i;
            }
            x -= w;
        }
        weights.len().saturating_sub(1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_stream_is_pinned() {
        // SplitMix64 with state mix(0): pinned so that a change of the generator is noticed.
        let mut r = Rng::new(0);
        let first = r.next_u64();
        assert_eq!(first, mix(mix(0).wrapping_add(GAMMA)));
        assert_ne!(first, r.next_u64());
        assert_eq!(Rng::new(7).next_u64(), Rng::new(7).next_u64());
    }

    #[test]
    fn draws_have_the_right_moments() {
        let mut r = Rng::new(42);
        let n = 200_000;
        let (mut s, mut s2, mut u) = (0.0f64, 0.0f64, 0.0f64);
        for _ in 0..n {
            let x = f64::from(r.normal());
            s += x;
            s2 += x * x;
            u += f64::from(r.unit());
        }
        let mean = s / f64::from(n);
        let var = s2 / f64::from(n) - mean * mean;
        assert!(mean.abs() < 0.01 && (var - 1.0).abs() < 0.02, "mean {mean} var {var}");
        assert!((u / f64::from(n) - 0.5).abs() < 0.005);
        let mut counts = [0u32; 3];
        for _ in 0..30_000 {
            counts[r.pick(&[1.0, 2.0, 1.0])] += 1;
        }
        assert!((counts[1] as f32 / 30_000.0 - 0.5).abs() < 0.02, "{counts:?}");
        assert!((0..1000).map(|_| r.int((3, 5))).all(|v| (3..=5).contains(&v)));
    }
}
