//! Seeded Gaussian noise, self-contained so that a seed gives the same
//! sequence on every build: xoshiro256++ (Blackman & Vigna) seeded through
//! SplitMix64, and the Box–Muller transform.

use std::f64::consts::TAU;

/// A seeded source of standard normal numbers.
#[derive(Clone, Debug)]
pub(crate) struct GaussianNoise {
    state: [u64; 4],
    spare: Option<f64>,
}

impl GaussianNoise {
    /// A generator whose state is expanded from `seed` with SplitMix64.
    pub(crate) fn new(seed: u64) -> Self {
        let mut splitmix = seed;
        let mut next = || {
            splitmix = splitmix.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = splitmix;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^ (z >> 31)
        };
        Self {
            state: [next(), next(), next(), next()],
            spare: None,
        }
    }

    /// The next standard normal number (mean 0, standard deviation 1).
    pub(crate) fn standard_normal(&mut self) -> f64 {
        if let Some(spare) = self.spare.take() {
            return spare;
        }
        let radius = (-2.0 * self.next_open_unit().ln()).sqrt();
        let angle = TAU * self.next_open_unit();
        self.spare = Some(radius * angle.sin());
        radius * angle.cos()
    }

    /// Uniform in [0, 1), 53 bits (the fault injector's draws).
    pub(crate) fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in the open interval (0, 1), 53 bits.
    fn next_open_unit(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 0.5) * (1.0 / (1u64 << 53) as f64)
    }

    pub(crate) fn next_u64(&mut self) -> u64 {
        let [s0, s1, s2, s3] = &mut self.state;
        let result = s0.wrapping_add(*s3).rotate_left(23).wrapping_add(*s0);
        let t = *s1 << 17;
        *s2 ^= *s0;
        *s3 ^= *s1;
        *s1 ^= *s2;
        *s0 ^= *s3;
        *s2 ^= t;
        *s3 = s3.rotate_left(45);
        result
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn splitmix_and_xoshiro_match_their_reference_outputs() {
        // SplitMix64 from 0 yields 0xE220A8397B1DCDAF first.
        assert_eq!(GaussianNoise::new(0).state[0], 0xE220_A839_7B1D_CDAF);
        // xoshiro256++ from {1, 2, 3, 4}: rotl(1 + 4, 23) + 1.
        let mut noise = GaussianNoise {
            state: [1, 2, 3, 4],
            spare: None,
        };
        assert_eq!(noise.next_u64(), 41_943_041);
    }

    #[test]
    fn is_standard_normal_and_reproducible() {
        let mut noise = GaussianNoise::new(7);
        let samples: Vec<f64> = (0..200_000).map(|_| noise.standard_normal()).collect();
        let mean = samples.iter().sum::<f64>() / samples.len() as f64;
        let variance =
            samples.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / samples.len() as f64;
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((variance - 1.0).abs() < 0.01, "variance {variance}");
        let mut again = GaussianNoise::new(7);
        assert!(samples
            .iter()
            .all(|&x| x.to_bits() == again.standard_normal().to_bits()));
    }
}
