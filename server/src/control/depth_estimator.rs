//! The interface between the servo law and whatever estimates the depths of the points.
//!
//! The law hands the estimator one [`Transition`] per control step: where the points were,
//! their errors, the twist that was applied, and (when it can be trusted) how far the points
//! actually moved. The estimator keeps inverse depths `theta_i = 1/z_i` and updates them. The
//! law only reads [`DepthEstimator::inverse_depths`]; the paper's estimator
//! ([`crate::control::depth_adaptation`]) and the observer ([`crate::control::depth_observer`])
//! implement this trait, and [`Estimator`] is either, for a session that may run both.

use crate::control::camera::ImagePoint;
use crate::control::depth_adaptation::NonlinearDepthAdaptation;
use crate::control::depth_observer::DepthObserver;
use crate::control::error::ConfigError;
use crate::control::twist::CameraTwist;

/// What happened between two control samples, as the estimator sees it.
///
/// All slices have one entry per point of the session, visible or not.
#[derive(Debug, Clone, Copy)]
pub struct Transition<'a> {
    /// Focal length `f` (pixels).
    pub focal: f64,
    /// The sample period of the transition `T` (seconds): the session's period times the
    /// number of samples each twist is held.
    pub period: f64,
    /// `p(k)`: where `C_i` and `B_i` are evaluated (image-plane coordinates).
    pub points: &'a [ImagePoint],
    /// `p~(k) = p(k) - p_d`.
    pub errors: &'a [ImagePoint],
    /// The measured displacement attributed to `u(k)`: `p(k+1) - p(k)`, or the paper's lagged
    /// `p(k) - p(k-1)`. `None` when it cannot be trusted (a gap in the sequence, a reset, a
    /// changed set-point): the estimator must then leave out its prediction-error term.
    pub flow: Option<&'a [ImagePoint]>,
    /// Which points may be updated: visible at both ends of the transition.
    pub usable: &'a [bool],
    /// `p(k+1)`: where the points are at the end of the transition (image plane), valid
    /// where `visible_after` is set, whatever `flow` is.
    pub after: &'a [ImagePoint],
    /// Which points are visible at the end of the transition.
    pub visible_after: &'a [bool],
    /// The twist that moved the camera over the transition: the one the robot measured when
    /// the measurement carries it, the commanded `u(k)` otherwise.
    pub twist: &'a CameraTwist,
}

/// What an update did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EstimatorOutcome {
    /// Some estimates changed. `points` were updated; `prediction` says whether the
    /// prediction-error term was used.
    Updated { points: u32, prediction: bool },
    /// Every estimate was held: the camera did not translate enough for depth to be observable.
    Frozen,
    /// No update was attempted (no previous step, or the law does not estimate depth).
    NotRun,
}

/// An estimator of inverse point depths.
///
/// `Clone` lets the law try an update and keep the old estimates when the step that follows
/// turns out singular (cloning into an existing value with `clone_from` does not allocate).
pub trait DepthEstimator: Clone {
    /// The current estimates `theta_i = 1/z_i`, one per point, always finite and positive.
    fn inverse_depths(&self) -> &[f64];

    /// The variance of point `i`'s inverse depth (1/m^2), for an estimator that tracks one.
    fn inverse_depth_variance(&self, _i: usize) -> Option<f64> {
        None
    }

    /// Updates the estimates from one transition.
    fn update(&mut self, transition: &Transition<'_>) -> EstimatorOutcome;

    /// Returns every estimate to its initial value.
    fn reset(&mut self);
}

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
