//! The data layer's deterministic randomness: a SplitMix64 stream for sequential draws and a
//! counter-based hash for draws that must be computable one at a time (per-point label noise).
//!
//! Hand-written on purpose: the bits produced here decide noisy labels, augmentations and batch
//! order, and a run must reproduce them forever, whatever version of a random-number crate the
//! workspace later resolves. It is not a cryptographic generator.

/// The golden-ratio increment of SplitMix64.
pub const GAMMA: u64 = 0x9e37_79b9_7f4a_7c15;

/// The SplitMix64 output function (Stafford's "Mix13"): a bijection of `u64` whose output bits
/// each depend on every input bit.
#[inline]
pub fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// A counter-based hash of three words: the same inputs give the same output on every machine.
///
/// Used as `hash3(seed, stream_or_key, counter)`; distinct inputs give (pseudo-)independent
/// outputs, so any single draw can be recomputed without replaying a sequence.
#[inline]
pub fn hash3(a: u64, b: u64, c: u64) -> u64 {
    let h = mix64(a.wrapping_add(GAMMA));
    let h = mix64(h ^ b.wrapping_add(GAMMA.wrapping_mul(2)));
    mix64(h ^ c.wrapping_add(GAMMA.wrapping_mul(3)))
}

/// A uniform `f64` in `[0, 1)` from the top 53 bits of a hash word.
#[inline]
pub fn unit_f64(word: u64) -> f64 {
    // 2^-53: every representable result is equally likely.
    (word >> 11) as f64 * (1.0 / 9_007_199_254_740_992.0)
}

/// A value in `0..n` from one hash word by a 128-bit multiply (Lemire's reduction without the
/// rejection step): the bias is below `n / 2^64`, far under anything a test or a run can see.
#[inline]
pub fn below_from(word: u64, n: u64) -> u64 {
    ((u128::from(word) * u128::from(n)) >> 64) as u64
}

/// SplitMix64: a tiny, fast, seedable sequential generator with a 64-bit state that can be saved
/// in a checkpoint and restored exactly.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SplitMix64 {
    state: u64,
}

impl SplitMix64 {
    /// A generator seeded with `seed`.
    pub fn new(seed: u64) -> Self {
        Self { state: seed }
    }

    /// A generator for stream `stream` of `seed`, independent of other streams of the same seed
    /// (e.g. one stream per batch index, so batch `b` is the same whichever batch came first).
    pub fn for_stream(seed: u64, stream: u64, counter: u64) -> Self {
        Self::new(hash3(seed, stream, counter))
    }

    /// The internal state, for checkpoints; [`SplitMix64::new`] of it resumes the sequence.
    pub fn state(&self) -> u64 {
        self.state
    }

    /// The next 64 random bits.
    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(GAMMA);
        mix64(self.state)
    }

    /// A uniform `f64` in `[0, 1)`.
    #[inline]
    pub fn next_f64(&mut self) -> f64 {
        unit_f64(self.next_u64())
    }

    /// A uniform `f64` in `[lo, hi)`.
    #[inline]
    pub fn range_f64(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.next_f64()
    }

    /// A uniform integer in `0..n` (`n > 0`), exactly unbiased (Lemire's method with rejection).
    pub fn below(&mut self, n: u64) -> u64 {
        debug_assert!(n > 0, "below(0) has no values");
        let n = n.max(1);
        loop {
            let m = u128::from(self.next_u64()) * u128::from(n);
            let low = m as u64;
            // Rejection keeps every residue equally likely; it triggers with probability < n/2^64.
            if low >= n.wrapping_neg() % n {
                return (m >> 64) as u64;
            }
        }
    }

    /// A uniform integer in `lo..=hi` (`lo <= hi`).
    pub fn range_inclusive(&mut self, lo: u64, hi: u64) -> u64 {
        lo + self.below(hi - lo + 1)
    }

    /// True with probability `p`.
    #[inline]
    pub fn chance(&mut self, p: f64) -> bool {
        self.next_f64() < p
    }

    /// Shuffles `items` in place (Fisher–Yates).
    pub fn shuffle<T>(&mut self, items: &mut [T]) {
        for i in (1..items.len()).rev() {
            let j = self.below(i as u64 + 1) as usize;
            items.swap(i, j);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn splitmix_matches_reference_vector() {
        // Reference outputs of SplitMix64 seeded with 1234567 (from the public-domain C code by
        // Vigna, as used to seed xoshiro): pins the bits so a refactor cannot change them.
        let mut r = SplitMix64::new(1_234_567);
        let want: [u64; 5] = [
            6_457_827_717_110_365_317,
            3_203_168_211_198_807_973,
            9_817_491_932_198_370_423,
            4_593_380_528_125_082_431,
            16_408_922_859_458_223_821,
        ];
        for w in want {
            assert_eq!(r.next_u64(), w);
        }
    }

    #[test]
    fn state_round_trips() {
        let mut a = SplitMix64::new(99);
        for _ in 0..10 {
            a.next_u64();
        }
        let mut b = SplitMix64::new(a.state());
        for _ in 0..10 {
            assert_eq!(a.next_u64(), b.next_u64());
        }
    }

    #[test]
    fn below_is_uniform_and_in_range() {
        let mut r = SplitMix64::new(7);
        let mut counts = [0u32; 7];
        let n = 700_000;
        for _ in 0..n {
            let v = r.below(7);
            counts[v as usize] += 1;
        }
        let expected = f64::from(n) / 7.0;
        let chi2: f64 = counts.iter().map(|&c| (f64::from(c) - expected).powi(2) / expected).sum();
        // Critical value of chi-square with 6 degrees of freedom at p = 0.001.
        assert!(chi2 < 22.458, "chi2 = {chi2}, counts = {counts:?}");
    }

    #[test]
    fn hash3_depends_on_every_argument() {
        let base = hash3(1, 2, 3);
        assert_ne!(base, hash3(0, 2, 3));
        assert_ne!(base, hash3(1, 0, 3));
        assert_ne!(base, hash3(1, 2, 4));
        // Swapping arguments must not collide (the positions are salted differently).
        assert_ne!(hash3(1, 2, 3), hash3(2, 1, 3));
        assert_eq!(base, hash3(1, 2, 3));
    }

    #[test]
    fn unit_and_below_from_stay_in_range() {
        assert_eq!(unit_f64(0), 0.0);
        assert!(unit_f64(u64::MAX) < 1.0);
        assert_eq!(below_from(0, 9), 0);
        assert_eq!(below_from(u64::MAX, 9), 8);
    }

    #[test]
    fn shuffle_is_a_permutation() {
        let mut r = SplitMix64::new(3);
        let mut v: Vec<u32> = (0..1000).collect();
        r.shuffle(&mut v);
        assert_ne!(v, (0..1000).collect::<Vec<_>>());
        v.sort_unstable();
        assert_eq!(v, (0..1000).collect::<Vec<_>>());
    }
}
