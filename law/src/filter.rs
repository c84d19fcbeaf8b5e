//! First-order low-pass (IIR) smoothing of the measured points, as in the paper's section 4:
//! `p_f(k) = alpha p_f(k-1) + (1 - alpha) p(k)`. Off (`alpha = 0`) by default.

use crate::camera::ImagePoint;
use crate::error::ConfigError;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LowPass {
    alpha: f64,
}

impl LowPass {
    /// `alpha` in `[0, 1)`: 0 passes the measurement through, values near 1 smooth hard.
    pub fn new(alpha: f64) -> Result<Self, ConfigError> {
        if !(alpha.is_finite() && (0.0..1.0).contains(&alpha)) {
            return Err(ConfigError::Law("filter alpha must be in [0, 1)"));
        }
        Ok(Self { alpha })
    }

    /// The `alpha` of a filter with cut-off `cutoff_hz` sampled every `period` seconds.
    pub fn from_cutoff(cutoff_hz: f64, period: f64) -> Result<Self, ConfigError> {
        if !(cutoff_hz.is_finite() && cutoff_hz > 0.0) {
            return Err(ConfigError::Law(
                "filter cut-off must be finite and positive",
            ));
        }
        Self::new((-2.0 * std::f64::consts::PI * cutoff_hz * period).exp())
    }

    pub fn alpha(&self) -> f64 {
        self.alpha
    }

    #[inline]
    pub fn apply(&self, previous: ImagePoint, raw: ImagePoint) -> ImagePoint {
        let a = self.alpha;
        [
            a * previous[0] + (1.0 - a) * raw[0],
            a * previous[1] + (1.0 - a) * raw[1],
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn step_response_is_first_order() {
        let lp = LowPass::new(0.75).unwrap();
        let mut y = [0.0, 0.0];
        for k in 1..=10 {
            y = lp.apply(y, [1.0, -2.0]);
            let expected = 1.0 - 0.75f64.powi(k);
            assert!((y[0] - expected).abs() < 1e-12 && (y[1] + 2.0 * expected).abs() < 1e-12);
        }
        assert_eq!(
            LowPass::new(0.0).unwrap().apply([5.0, 5.0], [1.0, 2.0]),
            [1.0, 2.0]
        );
        assert!(LowPass::new(1.0).is_err() && LowPass::new(-0.1).is_err());
        let lp = LowPass::from_cutoff(1.0, 0.08).unwrap();
        assert!((lp.alpha() - (-2.0 * std::f64::consts::PI * 0.08f64).exp()).abs() < 1e-15);
    }
}
