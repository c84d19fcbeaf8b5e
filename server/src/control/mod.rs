//! The control law of Conticelli and Allotta, "Discrete-Time Robot Visual Feedback Systems
//! with Nonlinear Depth Adaptation": a pure library, with no I/O, no async and no clock.
//!
//! - [`camera`]: intrinsics; pixels to the paper's image-plane coordinates.
//! - [`interaction_matrix`]: `G(p)` of eq. (1)-(2) and its normal equations.
//! - [`pseudo_inverse`]: `G_d^+ p~` and the conditioning of `G_d`.
//! - [`depth_estimator`]: the interface to any estimator of point depths.
//! - [`depth_adaptation`]: the paper's estimator, eq. (9)-(10).
//! - [`depth_observer`]: our observer, a Kalman filter per point on the known dynamics.
//! - [`filter`]: optional smoothing of the measurements (section 4).
//! - [`twist`]: the camera twist and its velocity limits.
//! - [`servo`]: the step that ties them together: state and measurement in, twist out.
//!
//! Units: image quantities in pixels (`f = fx`), depths in metres, `T` in seconds, twists in
//! m/s and rad/s in the camera frame (z along the optical axis). docs/control-law.md says
//! how the paper is read: the corrected sign of eq. (2), the causal form of eq. (9), the
//! misprints.

pub mod camera;
pub mod depth_adaptation;
pub mod depth_estimator;
pub mod depth_observer;
pub mod error;
pub mod filter;
pub mod interaction_matrix;
pub mod pseudo_inverse;
pub mod servo;
pub mod twist;

/// Fewest visible points for which the law commands motion (the paper's `n > 3`).
pub const MIN_POINTS: usize = 4;
/// Most points a session may have.
pub const MAX_POINTS: usize = 256;

pub use camera::{ImagePoint, Intrinsics, PixelPoint};
pub use depth_adaptation::{AdaptationConfig, NonlinearDepthAdaptation};
pub use depth_estimator::{DepthEstimator, Estimator, EstimatorOutcome, Transition};
pub use depth_observer::{DepthObserver, ObserverConfig};
pub use error::{ConfigError, InputError};
pub use filter::LowPass;
pub use pseudo_inverse::Conditioning;
pub use servo::{
    Displacement, EvaluatedAt, Law, Observation, ServoConfig, ServoLaw, ServoState,
    SingularityThresholds, Status, StepOutput,
};
pub use twist::{CameraTwist, VelocityLimits};
