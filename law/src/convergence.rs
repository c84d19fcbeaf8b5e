//! When a step is at its goal (`Status::Converged`): the RMS image error below the
//! convergence tolerance, judged under the pixel noise the session is configured for.
//!
//! With exact points (no noise configured) each step's own error is compared with the
//! tolerance. With pixel noise of standard deviation `s` per coordinate, the measured mean
//! square error of a point is the true one plus `2 s^2` on average, so at the goal the
//! measured RMS error stays near `sqrt(2) s` (0.71 px for 0.5 px of noise), above a 0.5 px
//! tolerance, and flickers from step to step. The test then uses:
//! - the mean square error smoothed over about five steps (an exponential average), which
//!   takes out most of the flicker;
//! - less the noise floor `2 n^2`, where `n^2` is the smaller of the configured `s^2` and the
//!   noise measured from the jitter between consecutive steps: how far each point moved
//!   beyond what the twist that acted predicts (eq. 4), a quarter of its mean square (two
//!   coordinates, each the difference of two noisy samples). The measured part keeps a
//!   configured noise that is not there (a camera better than the configuration says) from
//!   loosening the test: with exact points what is left of the motion is the model's error.
//!
//! When the measured floor is negligible against the tolerance (below a tenth of its square)
//! each step's own error is judged, as with exact points: smoothing would only delay
//! `converged`.
//!
//! The smoothed value starts again (at the step's own error, with no floor) whenever two
//! steps are not comparable: a gap, a new set-point, a reset, another set of visible points.
//! It lags the error by a few steps, so under noise `converged` comes a few steps after the
//! true error crossed the tolerance.

/// The weight of the past in the smoothed squares: about five steps.
const SMOOTHING: f64 = 0.8;
/// A noise floor below this fraction of the squared tolerance is no noise to speak of.
const NEGLIGIBLE: f64 = 0.1;

/// The smoothed mean square image error and jitter of one session.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ErrorFilter {
    /// Smoothed mean square error over the visible points, px^2 (per point, both axes).
    mean_square: f64,
    /// Smoothed noise variance per coordinate measured from the jitter, px^2.
    jitter: f64,
    /// Steps averaged since the last restart (the jitter needs two).
    steps: u32,
}

impl ErrorFilter {
    /// Takes in a step's mean square error and, when the step is comparable with the one
    /// before, the mean square over the points of how far each moved since then beyond the
    /// motion predicted (px^2, both coordinates).
    #[inline]
    pub fn update(&mut self, mean_square: f64, change: Option<f64>) {
        match change {
            Some(change) if self.steps > 0 => {
                let a = SMOOTHING;
                self.mean_square = a * self.mean_square + (1.0 - a) * mean_square;
                let jitter = 0.25 * change;
                self.jitter = if self.steps == 1 {
                    jitter
                } else {
                    a * self.jitter + (1.0 - a) * jitter
                };
                self.steps = self.steps.saturating_add(1);
            }
            _ => {
                *self = Self {
                    mean_square,
                    jitter: 0.0,
                    steps: 1,
                }
            }
        }
    }

    /// Whether the error is below `tolerance` (px RMS) under pixel noise of standard
    /// deviation `noise` (px; 0 for exact points, when `error_rms`, the step's own RMS
    /// error, is what is judged).
    #[inline]
    pub fn converged(&self, error_rms: f64, tolerance: f64, noise: f64) -> bool {
        if noise == 0.0 {
            return error_rms < tolerance;
        }
        let floor = if self.steps >= 2 {
            2.0 * self.jitter.min(noise * noise)
        } else {
            0.0
        };
        let t2 = tolerance * tolerance;
        if floor < NEGLIGIBLE * t2 {
            return error_rms < tolerance;
        }
        (self.mean_square - floor).max(0.0) < t2
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn without_noise_the_step_s_own_error_is_judged() {
        let mut f = ErrorFilter::default();
        f.update(4.0, None);
        assert!(!f.converged(2.0, 0.5, 0.0));
        assert!(f.converged(0.4, 0.5, 0.0));
    }

    #[test]
    fn a_restart_forgets_the_past_and_the_floor() {
        let mut f = ErrorFilter::default();
        for _ in 0..50 {
            f.update(0.5, Some(2.0));
        }
        // At the noise floor (2 s^2 = 0.5 for s = 0.5): converged.
        assert!(f.converged(0.7, 0.5, 0.5));
        // A new set-point: the first step is judged on its own, without a floor.
        f.update(0.5, None);
        assert!(!f.converged(0.7, 0.5, 0.5));
        assert_eq!(f.steps, 1);
    }
}
