//! The interface between the servo law and whatever estimates the depths of the points.
//!
//! The law hands the estimator one [`Transition`] per control step: where the points were,
//! their errors, the twist that was applied, and (when it can be trusted) how far the points
//! actually moved. The estimator keeps inverse depths `theta_i = 1/z_i` and updates them. The
//! law only reads [`DepthEstimator::inverse_depths`]; the paper's estimator
//! ([`crate::depth_adaptation`]) and the observer ([`crate::depth_observer`]) implement
//! this trait, and [`crate::Estimator`] is either, for a session that may run both.

use crate::camera::ImagePoint;
use crate::twist::CameraTwist;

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

    /// Starts point `i` from a depth measured another way (a tag's pose): `depth` m, with a
    /// standard deviation of `std` m for an estimator that tracks one. Clamped into the
    /// estimator's bounds.
    fn seed(&mut self, i: usize, depth: f64, std: f64);
}
