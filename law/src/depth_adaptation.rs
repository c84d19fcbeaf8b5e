//! The paper's nonlinear depth adaptation, eq. (9)-(10), in causal form.
//!
//! With `c_i = C_i(k) u_T(k)` and `C_i = T [[-f, 0, p_x], [0, -f, p_y]]` (eq. 10):
//!
//! ```text
//! theta_i(k+1) = theta_i(k) + gamma1 ( p~_i(k)^T c_i  -  gamma2 T c_i^T e_i(k) )
//! e_i(k) = c_i theta_i(k) - d_i(k),   d_i(k) = p_i(k+1) - p_i(k) - T B_i(p(k)) u_R(k)
//! ```
//!
//! The first term is the tracking-error term of the Lyapunov design; only the second, the
//! prediction error, pulls `theta_i` toward the true inverse depth, and only while the camera
//! translates. Section 3.2's safeguards are here too: every estimate is frozen while
//! `|u_T| < epsilon`, a point whose `|c_i|` is about zero (moving along its own ray) is left
//! out, and every estimate is kept in `[1/z_max, 1/z_min]`, so no step can produce a negative
//! or infinite depth.
//!
//! Stability of the prediction term alone needs `gamma1 gamma2 T |c_i|^2 < 2`, and at the
//! velocity limits `|c_i|` can be far larger than any fixed gains allow (7 px per sample at
//! 0.1 m/s, f = 800 px and T = 80 ms). So the step keeps each point's gradient step inside
//! the bound: where `gamma1 gamma2 T |c_i|^2` would pass 1 (the step that lands exactly on
//! the measured flow) the prediction term is scaled back to it. Below that the update is
//! eq. (9) exactly; the projection bounds the estimate whatever happens.

use crate::depth_estimator::{DepthEstimator, EstimatorOutcome, Transition};
use crate::error::ConfigError;
use crate::interaction_matrix::rotational_flow;

/// Gains and safeguards of the adaptation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdaptationConfig {
    /// `gamma1 > 0`, units 1/(m px^2): the step size of the whole update.
    pub gamma1: f64,
    /// `gamma2 >= 0`, units 1/s: the weight of the prediction-error term (0 turns it off).
    pub gamma2: f64,
    /// Freeze every estimate while `|u_T| < epsilon` (m/s).
    pub freeze_below: f64,
    /// Leave out a point whose `|c_i| = |C_i u_T|` is below this (pixels per sample).
    pub min_flow: f64,
    /// Nearest depth an estimate may take (m), `> 0`.
    pub z_min: f64,
    /// Farthest depth an estimate may take (m), `> z_min`, finite.
    pub z_max: f64,
}

impl Default for AdaptationConfig {
    /// A session's defaults: `gamma1 = 1e-5`, `gamma2 = 2e5`, frozen below 0.5 mm/s, points
    /// below 1e-3 px of flow left out, depths in `[0.05, 10]` m.
    fn default() -> Self {
        Self {
            gamma1: 1e-5,
            gamma2: 2e5,
            freeze_below: 5e-4,
            min_flow: 1e-3,
            z_min: 0.05,
            z_max: 10.0,
        }
    }
}

impl AdaptationConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        if !(self.gamma1.is_finite() && self.gamma1 > 0.0) {
            return Err(ConfigError::Adaptation(
                "gamma1 must be finite and positive",
            ));
        }
        if !(self.gamma2.is_finite() && self.gamma2 >= 0.0) {
            return Err(ConfigError::Adaptation(
                "gamma2 must be finite and not negative",
            ));
        }
        if !(self.freeze_below.is_finite() && self.freeze_below >= 0.0) {
            return Err(ConfigError::Adaptation(
                "freeze_below must be finite and not negative",
            ));
        }
        if !(self.min_flow.is_finite() && self.min_flow >= 0.0) {
            return Err(ConfigError::Adaptation(
                "min_flow must be finite and not negative",
            ));
        }
        if !(self.z_min.is_finite() && self.z_min > 0.0 && self.z_max.is_finite()) {
            return Err(ConfigError::Adaptation(
                "z_min and z_max must be finite and z_min positive",
            ));
        }
        if self.z_max <= self.z_min {
            return Err(ConfigError::Adaptation("z_max must be greater than z_min"));
        }
        Ok(())
    }

    fn theta_bounds(&self) -> (f64, f64) {
        (1.0 / self.z_max, 1.0 / self.z_min)
    }
}

/// The estimator of eq. (9)-(10): one inverse depth per point.
#[derive(Debug, PartialEq)]
pub struct NonlinearDepthAdaptation {
    config: AdaptationConfig,
    initial: Vec<f64>,
    theta: Vec<f64>,
}

impl Clone for NonlinearDepthAdaptation {
    fn clone(&self) -> Self {
        Self {
            config: self.config,
            initial: self.initial.clone(),
            theta: self.theta.clone(),
        }
    }

    /// Reuses the buffers: the law clones the estimator every step and must not allocate.
    fn clone_from(&mut self, source: &Self) {
        self.config = source.config;
        self.initial.clone_from(&source.initial);
        self.theta.clone_from(&source.theta);
    }
}

impl NonlinearDepthAdaptation {
    /// Starts every point at `initial_depths[i]` metres, which must lie in `[z_min, z_max]`.
    pub fn new(config: AdaptationConfig, initial_depths: &[f64]) -> Result<Self, ConfigError> {
        config.validate()?;
        if initial_depths.is_empty() {
            return Err(ConfigError::Adaptation(
                "at least one initial depth is needed",
            ));
        }
        if initial_depths
            .iter()
            .any(|z| !(z.is_finite() && *z >= config.z_min && *z <= config.z_max))
        {
            return Err(ConfigError::Adaptation(
                "initial depths must be finite and within [z_min, z_max]",
            ));
        }
        let initial: Vec<f64> = initial_depths.iter().map(|z| 1.0 / z).collect();
        Ok(Self {
            config,
            theta: initial.clone(),
            initial,
        })
    }

    pub fn config(&self) -> &AdaptationConfig {
        &self.config
    }

    /// Replaces the estimates (a restored session); values are clamped into the bounds.
    pub fn restore(&mut self, inverse_depths: &[f64]) -> Result<(), ConfigError> {
        if inverse_depths.len() != self.theta.len() || inverse_depths.iter().any(|t| !t.is_finite())
        {
            return Err(ConfigError::Adaptation(
                "restored estimates must be finite, one per point",
            ));
        }
        let (lo, hi) = self.config.theta_bounds();
        for (dst, src) in self.theta.iter_mut().zip(inverse_depths) {
            *dst = src.clamp(lo, hi);
        }
        Ok(())
    }
}

impl DepthEstimator for NonlinearDepthAdaptation {
    fn inverse_depths(&self) -> &[f64] {
        &self.theta
    }

    fn update(&mut self, t: &Transition<'_>) -> EstimatorOutcome {
        if t.twist.linear.norm() < self.config.freeze_below {
            return EstimatorOutcome::Frozen;
        }
        let updated = match t.flow {
            Some(flow) => self.update_points::<true>(t, flow),
            None => self.update_points::<false>(t, &[]),
        };
        EstimatorOutcome::Updated {
            points: updated,
            prediction: t.flow.is_some(),
        }
    }

    fn reset(&mut self) {
        self.theta.copy_from_slice(&self.initial);
    }

    fn seed(&mut self, i: usize, depth: f64, _std: f64) {
        let (lo, hi) = self.config.theta_bounds();
        self.theta[i] = (1.0 / depth).clamp(lo, hi);
    }
}

impl NonlinearDepthAdaptation {
    /// The update of every point, with or without the prediction-error term; returns how
    /// many points it updated. Each point's new estimate is computed and then kept or
    /// dropped, with no branch inside the loop, so that the loop vectorises.
    #[inline(always)]
    fn update_points<const PREDICTION: bool>(
        &mut self,
        t: &Transition<'_>,
        flow: &[[f64; 2]],
    ) -> u32 {
        let (lo, hi) = self.config.theta_bounds();
        let (gamma1, gamma2, period, f) =
            (self.config.gamma1, self.config.gamma2, t.period, t.focal);
        let v = t.twist.linear;
        let w = [t.twist.angular.x, t.twist.angular.y, t.twist.angular.z];
        let min_flow_sq = self.config.min_flow * self.config.min_flow;
        let step_gain = gamma1 * gamma2 * period;
        let n = self.theta.len();
        let (points, errors, usable) = (&t.points[..n], &t.errors[..n], &t.usable[..n]);
        let flow = if PREDICTION { &flow[..n] } else { flow };
        let mut updated = 0;
        for i in 0..n {
            let [px, py] = points[i];
            // c_i = C_i u_T, eq. (10).
            let c = [
                period * (-f * v.x + px * v.z),
                period * (-f * v.y + py * v.z),
            ];
            let e = errors[i];
            let theta = self.theta[i];
            let mut delta = e[0] * c[0] + e[1] * c[1];
            if PREDICTION {
                let b = rotational_flow(points[i], f, w);
                let d = [flow[i][0] - period * b[0], flow[i][1] - period * b[1]];
                let prediction_error = [c[0] * theta - d[0], c[1] * theta - d[1]];
                // At most the full step: 1 / (gain |c|^2) is infinite for c = 0, min picks 1.
                let inside_bound = (1.0 / (step_gain * (c[0] * c[0] + c[1] * c[1]))).min(1.0);
                delta -= inside_bound
                    * gamma2
                    * period
                    * (c[0] * prediction_error[0] + c[1] * prediction_error[1]);
            }
            let moved = theta + gamma1 * delta;
            // `f64::clamp` would check `lo <= hi` again for every point.
            let bounded = if moved < lo {
                lo
            } else if moved > hi {
                hi
            } else {
                moved
            };
            let update = usable[i] & (c[0] * c[0] + c[1] * c[1] >= min_flow_sq);
            self.theta[i] = if update { bounded } else { theta };
            updated += u32::from(update);
        }
        updated
    }
}
