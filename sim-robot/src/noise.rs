//! Seeded Gaussian pixel noise: SplitMix64 and the Box-Muller transform. Twenty lines of our
//! own rather than a dependency; runs repeat exactly for a seed.

#[derive(Debug, Clone)]
pub struct Gaussian {
    state: u64,
    sigma: f64,
    spare: Option<f64>,
}

impl Gaussian {
    pub fn new(seed: u64, sigma: f64) -> Self {
        Self {
            state: seed,
            sigma,
            spare: None,
        }
    }

    fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in (0, 1].
    pub fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 1.0) / (1u64 << 53) as f64
    }

    /// One sample of N(0, sigma^2).
    pub fn sample(&mut self) -> f64 {
        if self.sigma == 0.0 {
            return 0.0;
        }
        if let Some(s) = self.spare.take() {
            return s * self.sigma;
        }
        let (u1, u2) = (self.uniform(), self.uniform());
        let r = (-2.0 * u1.ln()).sqrt();
        let (s, c) = (std::f64::consts::TAU * u2).sin_cos();
        self.spare = Some(r * s);
        r * c * self.sigma
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn moments_and_repeatability() {
        let mut g = Gaussian::new(7, 2.0);
        let xs: Vec<f64> = (0..20_000).map(|_| g.sample()).collect();
        let mean = xs.iter().sum::<f64>() / xs.len() as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / xs.len() as f64;
        assert!(mean.abs() < 0.05, "mean {mean}");
        assert!((var.sqrt() - 2.0).abs() < 0.05, "std {}", var.sqrt());
        let mut again = Gaussian::new(7, 2.0);
        assert_eq!(again.sample(), xs[0]);
        assert_eq!(Gaussian::new(1, 0.0).sample(), 0.0);
    }
}
