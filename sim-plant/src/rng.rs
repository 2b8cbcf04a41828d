//! A small deterministic random number generator for the plant's noise and slip.
//!
//! xorshift64* seeded through SplitMix64: the same seed gives the same sequence on every
//! run and platform, with no allocation and no global state. Each noise source draws from
//! its own stream ([`Rng::stream`]), so turning one source on or off never shifts the
//! numbers another source sees.

/// A xorshift64* generator.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Rng {
    state: u64,
}

/// SplitMix64: spreads a seed over all 64 bits (never returns the same value for two seeds).
fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

impl Rng {
    /// The generator of stream `stream` of `seed`.
    pub fn stream(seed: u64, stream: u64) -> Self {
        let s = splitmix(seed ^ splitmix(stream.wrapping_add(0x5EED)));
        Self {
            state: if s == 0 { 0x2545_F491_4F6C_DD1D } else { s },
        }
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        let mut x = self.state;
        x ^= x >> 12;
        x ^= x << 25;
        x ^= x >> 27;
        self.state = x;
        x.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }

    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Approximately normal with mean 0 and standard deviation `std` (Irwin-Hall sum of
    /// four uniforms: bounded at ±3.46 σ, only `+`/`*`, so identical on every platform).
    pub fn normal(&mut self, std: f64) -> f64 {
        if std == 0.0 {
            return 0.0;
        }
        let s = self.uniform() + self.uniform() + self.uniform() + self.uniform();
        (s - 2.0) * std * 3f64.sqrt()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_sequence_and_streams_differ() {
        let mut a = Rng::stream(7, 1);
        let mut b = Rng::stream(7, 1);
        let mut c = Rng::stream(7, 2);
        let xs: Vec<u64> = (0..8).map(|_| a.next_u64()).collect();
        let ys: Vec<u64> = (0..8).map(|_| b.next_u64()).collect();
        let zs: Vec<u64> = (0..8).map(|_| c.next_u64()).collect();
        assert_eq!(xs, ys);
        assert_ne!(xs, zs);
    }

    #[test]
    fn normal_has_the_asked_spread() {
        let mut r = Rng::stream(1, 0);
        let n = 20_000;
        let xs: Vec<f64> = (0..n).map(|_| r.normal(2.0)).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(mean.abs() < 0.05, "{mean}");
        assert!((var.sqrt() - 2.0).abs() < 0.05, "{}", var.sqrt());
        assert!(xs.iter().all(|x| x.abs() <= 2.0 * 3.47));
        assert_eq!(r.normal(0.0), 0.0);
    }
}
