//! The deterministic PRNG (SplitMix64, `rand_xoshiro`'s) and keyed seeding.
//!
//! Every object, tile and image draws from its own generator keyed by
//! `(world seed, kind, indices…)`, so the output never depends on the order in which
//! rayon happens to schedule work, and changing one part of the world does not
//! reshuffle the rest.

use rand_xoshiro::rand_core::{Rng as _, SeedableRng as _};
use rand_xoshiro::SplitMix64;

/// SplitMix64's output mix: a strong 64-bit finaliser, also used to hash keys.
pub const fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// Hashes a seed and a list of keys into one 64-bit value.
pub fn hash_keys(seed: u64, keys: &[u64]) -> u64 {
    keys.iter()
        .fold(mix64(seed ^ 0x9e37_79b9_7f4a_7c15), |h, &k| {
            mix64(
                h ^ k
                    .wrapping_mul(0x9e37_79b9_7f4a_7c15)
                    .wrapping_add(0x632b_e59b_d9b4_e019),
            )
        })
}

/// A uniform float in `[0, 1)` from a hash value (53 mantissa bits).
pub fn unit_f64(h: u64) -> f64 {
    (h >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// A SplitMix64 generator (`rand_xoshiro::SplitMix64`) with the draws the sim uses.
#[derive(Clone, Debug)]
pub struct Rng(SplitMix64);

impl Rng {
    /// A generator from a raw seed (mixed first, so nearby seeds give unrelated streams).
    pub fn new(seed: u64) -> Self {
        Rng::from_state(mix64(seed))
    }

    /// A generator for one object: the seed mixed with its keys.
    pub fn keyed(seed: u64, keys: &[u64]) -> Self {
        Rng::from_state(hash_keys(seed, keys))
    }

    /// A generator whose SplitMix64 state is `state` as it is (no mixing): the first output
    /// is the SplitMix64 output mix of `state` + its increment, as in the reference code.
    pub fn from_state(state: u64) -> Self {
        Rng(SplitMix64::from_seed(state.to_le_bytes()))
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0.next_u64()
    }

    /// Uniform in `[0, 1)`.
    pub fn f64(&mut self) -> f64 {
        unit_f64(self.next_u64())
    }

    /// Uniform in `[lo, hi)`.
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.f64()
    }

    /// Uniform integer in `[0, n)` (`0` when `n == 0`).
    pub fn below(&mut self, n: usize) -> usize {
        if n == 0 {
            0
        } else {
            (((self.next_u64() >> 32) * n as u64) >> 32) as usize
        }
    }

    /// `true` with probability `p`.
    pub fn chance(&mut self, p: f64) -> bool {
        self.f64() < p
    }

    /// Standard normal (Box–Muller).
    pub fn normal(&mut self) -> f64 {
        let u1 = self.f64().max(1e-300);
        let u2 = self.f64();
        (-2.0 * u1.ln()).sqrt() * (core::f64::consts::TAU * u2).cos()
    }

    /// One element of a non-empty slice by weight (`weights.len() == items`); index returned.
    pub fn weighted(&mut self, weights: &[f64]) -> usize {
        let total: f64 = weights.iter().sum();
        let mut x = self.f64() * total;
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
    fn keyed_streams_are_reproducible_and_distinct() {
        let a: Vec<u64> = (0..4).map(|_| Rng::keyed(7, &[1, 2]).next_u64()).collect();
        assert!(a.windows(2).all(|w| w[0] == w[1]));
        assert_ne!(
            Rng::keyed(7, &[1, 2]).next_u64(),
            Rng::keyed(7, &[2, 1]).next_u64()
        );
        let mut r = Rng::new(3);
        for _ in 0..1000 {
            let x = r.f64();
            assert!((0.0..1.0).contains(&x));
            assert!(r.below(5) < 5);
        }
    }

    /// The streams are the ones the sim's datasets were generated with (values from the
    /// hand-rolled SplitMix64 this generator replaced): a change here changes every world.
    #[test]
    fn streams_are_pinned() {
        let first4 = |mut r: Rng| [r.next_u64(), r.next_u64(), r.next_u64(), r.next_u64()];
        assert_eq!(
            first4(Rng::new(0)),
            [
                0xe220_a839_7b1d_cdaf,
                0x6e78_9e6a_a1b9_65f4,
                0x06c4_5d18_8009_454f,
                0xf88b_b8a8_724c_81ec
            ]
        );
        assert_eq!(
            first4(Rng::new(42)),
            [
                0x989b_3f13_0a06_3869,
                0x290d_b4bf_2570_ded7,
                0x2a99_0be6_3a01_b2d5,
                0x0c4b_6b24_ef01_890e
            ]
        );
        assert_eq!(
            first4(Rng::keyed(7, &[1, 2])),
            [
                0xf433_c2c4_820b_5d41,
                0x7585_e9a6_b224_410a,
                0xf1ea_050f_4f9a_0d49,
                0x4733_ff8f_d430_a4c5
            ]
        );
        // A raw state is the reference splitmix64.c's state (its first output for this one).
        assert_eq!(
            Rng::from_state(1_477_776_061_723_855_037).next_u64(),
            1_985_237_415_132_408_290
        );
        // The derived draws, after those four.
        let mut r = Rng::new(42);
        for _ in 0..4 {
            r.next_u64();
        }
        assert_eq!(r.f64().to_bits(), 0x3fef_62d4_0dca_5d82);
        assert_eq!(r.range(-3.0, 5.0).to_bits(), 0xbff1_e781_d015_7cb8);
        assert_eq!(r.below(1000), 279);
        assert!(r.chance(0.5));
        assert_eq!(r.normal().to_bits(), 0x3f9d_7dd2_fc70_572b);
        assert_eq!(r.weighted(&[1.0, 2.0, 3.0, 4.0]), 3);
        assert_eq!(r.next_u64(), 0xe2df_09f8_ccf2_6f14);
    }
}
