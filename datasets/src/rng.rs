//! A tiny deterministic pseudo-random number generator for the simulator.
//!
//! [`SplitMix64`] (jointplan's one seed generator, from `jointplan_schemas::rng`)
//! expands seeds; [`Rng`] is xoshiro256** (Blackman & Vigna) seeded
//! from it, with uniform draws and normal draws by the Box–Muller transform. Every
//! part of the simulation draws from its own stream, derived from the run's seed and
//! a stream number with [`Rng::stream`], so how much one part draws never shifts the
//! numbers another part sees.
//!
//! ```
//! use jointplan_datasets::rng::Rng;
//!
//! let mut a = Rng::stream(7, 1);
//! let mut b = Rng::stream(7, 1);
//! assert_eq!(a.next_u64(), b.next_u64());
//! let x = a.uniform(2.0, 3.0);
//! assert!((2.0..3.0).contains(&x));
//! ```

use std::f64::consts::TAU;

pub use jointplan_schemas::rng::SplitMix64;

/// Mixes a seed and a stream number into one well-scrambled 64-bit seed.
pub fn mix(seed: u64, stream: u64) -> u64 {
    let mut sm = SplitMix64::new(seed);
    let a = sm.next_u64();
    SplitMix64::new(a ^ stream.wrapping_mul(0xD1B5_4A32_D192_ED03).rotate_left(23)).next_u64()
}

/// xoshiro256**: a fast generator with 256 bits of state, plus a cached normal draw.
#[derive(Clone, Debug)]
pub struct Rng {
    s: [u64; 4],
    spare_normal: Option<f64>,
}

impl Rng {
    /// A generator whose state is expanded from `seed` with SplitMix64.
    pub fn seed_from_u64(seed: u64) -> Self {
        let mut sm = SplitMix64::new(seed);
        Self::from_state([sm.next_u64(), sm.next_u64(), sm.next_u64(), sm.next_u64()])
    }

    /// A generator with the given raw state. The all-zero state, which xoshiro cannot
    /// leave, is replaced by a fixed non-zero one.
    pub fn from_state(s: [u64; 4]) -> Self {
        let s = if s == [0; 4] { [1, 0, 0, 0] } else { s };
        Self {
            s,
            spare_normal: None,
        }
    }

    /// Stream `stream` of seed `seed`: independent of every other stream of that seed.
    pub fn stream(seed: u64, stream: u64) -> Self {
        Self::seed_from_u64(mix(seed, stream))
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        let result = self.s[1].wrapping_mul(5).rotate_left(7).wrapping_mul(9);
        let t = self.s[1] << 17;
        self.s[2] ^= self.s[0];
        self.s[3] ^= self.s[1];
        self.s[1] ^= self.s[2];
        self.s[0] ^= self.s[3];
        self.s[2] ^= t;
        self.s[3] = self.s[3].rotate_left(45);
        result
    }

    /// A uniform draw from `[0, 1)` with 53 random bits.
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// A uniform draw from `[lo, hi)`.
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.next_f64()
    }

    /// A uniform integer in `0..n` (0 when `n` is 0), by multiply-shift.
    pub fn below(&mut self, n: u64) -> u64 {
        ((u128::from(self.next_u64()) * u128::from(n)) >> 64) as u64
    }

    /// True with probability `p`.
    pub fn chance(&mut self, p: f64) -> bool {
        self.next_f64() < p
    }

    /// +1.0 or -1.0 with equal probability.
    pub fn sign(&mut self) -> f64 {
        if self.next_u64() >> 63 == 0 {
            1.0
        } else {
            -1.0
        }
    }

    /// A standard normal draw (Box–Muller; the second value of each pair is cached).
    pub fn normal(&mut self) -> f64 {
        if let Some(z) = self.spare_normal.take() {
            return z;
        }
        // 1 - u lies in (0, 1], so the logarithm is finite.
        let u1 = 1.0 - self.next_f64();
        let u2 = self.next_f64();
        let r = (-2.0 * u1.ln()).sqrt();
        let (s, c) = (TAU * u2).sin_cos();
        self.spare_normal = Some(r * s);
        r * c
    }

    /// A normal draw with mean `mean` and standard deviation `sd`.
    pub fn gaussian(&mut self, mean: f64, sd: f64) -> f64 {
        mean + sd * self.normal()
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, reason = "tests may unwrap")]
mod tests {
    use super::*;

    #[test]
    fn xoshiro_reference_values() {
        let mut r = Rng::from_state([1, 2, 3, 4]);
        assert_eq!(r.next_u64(), 11520);
        assert_eq!(r.next_u64(), 0);
        assert_eq!(r.next_u64(), 1_509_978_240);
        assert_eq!(r.next_u64(), 1_215_971_899_390_074_240);
    }

    #[test]
    fn streams_differ_and_repeat() {
        let a: Vec<u64> = (0..4).map(|_| Rng::stream(3, 1).next_u64()).collect();
        assert!(a.windows(2).all(|w| w[0] == w[1]));
        assert_ne!(Rng::stream(3, 1).next_u64(), Rng::stream(3, 2).next_u64());
        assert_ne!(Rng::stream(3, 1).next_u64(), Rng::stream(4, 1).next_u64());
    }

    #[test]
    fn normal_moments() {
        let mut r = Rng::seed_from_u64(42);
        let n = 200_000;
        let xs: Vec<f64> = (0..n).map(|_| r.normal()).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var - 1.0).abs() < 0.02, "var {var}");
    }

    #[test]
    fn uniform_and_below_ranges() {
        let mut r = Rng::seed_from_u64(1);
        for _ in 0..10_000 {
            let u = r.next_f64();
            assert!((0.0..1.0).contains(&u));
            assert!(r.below(7) < 7);
        }
        assert_eq!(r.below(0), 0);
    }
}
