//! The control gain of eq. (5): a fixed `sigma`, or an adaptive one, `lambda(e)`, large near
//! the goal (where a fixed small gain crawls) and small far from it (where a large one would
//! command a jump), always inside Proposition 1's bound (0, 2).
//!
//! The adaptive gain is the reference library's (ViSP's `vpAdaptiveGain`), on the RMS image
//! error `e` in pixels:
//! `lambda(e) = (l0 - linf) exp(-(s0 / (l0 - linf)) e) + linf`, with `lambda(0) = l0`,
//! `lambda(inf) = linf` and `lambda'(0) = -s0`.

use crate::error::ConfigError;

/// The gain schedule of the adaptive gain.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdaptiveGain {
    /// `lambda(0)`: the gain at the goal, below 2.
    pub at_zero: f64,
    /// `lambda(inf)`: the gain far from it, above 0 and at most `at_zero`.
    pub at_infinity: f64,
    /// How fast the gain falls from `at_zero` as the error grows, per pixel of RMS error:
    /// `lambda'(0) = -slope_at_zero`; at least 0.
    pub slope_at_zero: f64,
}

impl AdaptiveGain {
    /// Refuses a schedule that could leave (0, 2), where Proposition 1 no longer holds.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let g = self;
        if !(g.at_zero.is_finite() && g.at_zero < 2.0) {
            return Err(ConfigError::Gain("at_zero must be below 2 (Proposition 1)"));
        }
        if !(g.at_infinity > 0.0 && g.at_infinity <= g.at_zero) {
            return Err(ConfigError::Gain(
                "at_infinity must be above 0 and at most at_zero",
            ));
        }
        if !(g.slope_at_zero.is_finite() && g.slope_at_zero >= 0.0) {
            return Err(ConfigError::Gain(
                "slope_at_zero must be finite and at least 0",
            ));
        }
        Ok(())
    }

    /// `lambda(e)` for an RMS image error of `error_rms` pixels: within
    /// `[at_infinity, at_zero]`, falling as the error grows.
    #[inline(always)]
    pub fn at(&self, error_rms: f64) -> f64 {
        let span = self.at_zero - self.at_infinity;
        if span <= 0.0 {
            return self.at_zero;
        }
        span * (-(self.slope_at_zero / span) * error_rms).exp() + self.at_infinity
    }
}
