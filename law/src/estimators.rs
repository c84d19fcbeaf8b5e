//! The estimators a session can run, as one type: the law of a session is chosen by its
//! configuration, so its state holds either the paper's estimator or the observer.

use crate::depth_adaptation::NonlinearDepthAdaptation;
use crate::depth_estimator::{DepthEstimator, EstimatorOutcome, Transition};
use crate::depth_observer::DepthObserver;
use crate::error::ConfigError;

/// Either estimator, for a session whose law is chosen by configuration.
#[derive(Debug, PartialEq)]
pub enum Estimator {
    /// The paper's eq. (9)-(10).
    Adaptation(NonlinearDepthAdaptation),
    /// The per-point Kalman observer.
    Observer(DepthObserver),
}

impl Estimator {
    /// Replaces the estimates (a restored session); values are clamped into the bounds.
    pub fn restore(&mut self, inverse_depths: &[f64]) -> Result<(), ConfigError> {
        match self {
            Estimator::Adaptation(e) => e.restore(inverse_depths),
            Estimator::Observer(e) => e.restore(inverse_depths),
        }
    }
}

impl DepthEstimator for Estimator {
    fn inverse_depths(&self) -> &[f64] {
        match self {
            Estimator::Adaptation(e) => e.inverse_depths(),
            Estimator::Observer(e) => e.inverse_depths(),
        }
    }

    fn inverse_depth_variance(&self, i: usize) -> Option<f64> {
        match self {
            Estimator::Adaptation(e) => e.inverse_depth_variance(i),
            Estimator::Observer(e) => e.inverse_depth_variance(i),
        }
    }

    fn update(&mut self, transition: &Transition<'_>) -> EstimatorOutcome {
        match self {
            Estimator::Adaptation(e) => e.update(transition),
            Estimator::Observer(e) => e.update(transition),
        }
    }

    fn reset(&mut self) {
        match self {
            Estimator::Adaptation(e) => e.reset(),
            Estimator::Observer(e) => e.reset(),
        }
    }

    fn seed(&mut self, i: usize, depth: f64, std: f64) {
        match self {
            Estimator::Adaptation(e) => e.seed(i, depth, std),
            Estimator::Observer(e) => e.seed(i, depth, std),
        }
    }
}

impl Clone for Estimator {
    fn clone(&self) -> Self {
        match self {
            Estimator::Adaptation(e) => Estimator::Adaptation(e.clone()),
            Estimator::Observer(e) => Estimator::Observer(e.clone()),
        }
    }

    /// Reuses the buffers when both are the same kind (always, within one session): a
    /// derived `clone_from` would allocate a fresh copy every step.
    fn clone_from(&mut self, source: &Self) {
        match (self, source) {
            (Estimator::Adaptation(a), Estimator::Adaptation(b)) => a.clone_from(b),
            (Estimator::Observer(a), Estimator::Observer(b)) => a.clone_from(b),
            (dst, src) => *dst = src.clone(),
        }
    }
}
