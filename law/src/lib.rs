//! `servo-law`: the control law of F. Conticelli and B. Allotta, "Discrete-Time Robot
//! Visual Feedback Systems with Nonlinear Depth Adaptation", as a pure library: no I/O, no
//! async, no clock, no allocation per step. State in, measurement in, twist and new state
//! out. The service (`servo-server`), `servo replay` and `sim-robot eval` all run it.
//!
//! Where the paper is, file by file:
//!
//! | the paper | here |
//! | --- | --- |
//! | eq. (1)-(2): the image motion of a point, `p' = G(p, theta) u`, and `G` | [`interaction_matrix`] |
//! | eq. (5): `u = -sigma G_d^+ p~`, the known-depth law | [`servo`] (the step), [`pseudo_inverse`] (`G_d^+ p~`, the conditioning) |
//! | eq. (6): `V = \|p~\|^2` | [`servo`] (`StepOutput::lyapunov`) |
//! | Proposition 1: convergence for `0 < sigma < 2` | [`servo`] (`ServoLaw::new` refuses other gains) |
//! | eq. (9)-(10): the nonlinear depth adaptation, in causal form | [`depth_adaptation`] |
//! | section 4: the filter, the hold of a delayed actuator | [`filter`], [`servo`] (`hold_samples`) |
//! | (ours) the depth observer, a Kalman filter per point | [`depth_observer`] |
//!
//! And around them:
//! - [`camera`]: intrinsics; pixels to the paper's image-plane coordinates.
//! - [`depth_estimator`]: the interface to any estimator of point depths; [`estimators`]:
//!   either of ours, as one type.
//! - [`twist`]: the camera twist and its velocity limits; [`motion_shaping`]: its
//!   acceleration and jerk limits; [`axes`]: the camera axes a robot can move.
//! - [`twist_frame`]: the tool and base frames a session may speak in, and the adjoint
//!   that takes the camera's twist to them.
//! - [`convergence`]: when a step is at its goal, under the pixel noise configured.
//! - [`error`]: what the law refuses, typed.
//! - [`proto_conversion`]: a session configuration (`proto`) into a law and its state, a
//!   measurement into the law's input, a step into a `StepResult`.
//! - [`replay`]: a recording (`servo-record`) run again through a law.
//!
//! Units: image quantities in pixels (`f = fx`), depths in metres, `T` in seconds, twists in
//! m/s and rad/s in the camera frame (z along the optical axis). docs/control-law.md says
//! how the paper is read: the corrected sign of eq. (2), the causal form of eq. (9), the
//! misprints.

pub mod axes;
pub mod camera;
pub mod convergence;
pub mod depth_adaptation;
pub mod depth_estimator;
pub mod depth_observer;
pub mod error;
pub mod estimators;
pub mod filter;
pub mod gain;
pub mod interaction_matrix;
pub mod motion_shaping;
pub mod proto_conversion;
pub mod pseudo_inverse;
pub mod replay;
pub mod servo;
pub mod twist;
pub mod twist_frame;

/// Fewest visible points for which the law commands motion (the paper's `n > 3`).
pub const MIN_POINTS: usize = 4;
/// Most points a session may have.
pub const MAX_POINTS: usize = 256;

pub use axes::AxisMask;
pub use camera::{Distortion, ImagePoint, Intrinsics, PixelPoint};
pub use depth_adaptation::{AdaptationConfig, NonlinearDepthAdaptation};
pub use depth_estimator::{DepthEstimator, EstimatorOutcome, Transition};
pub use depth_observer::{DepthObserver, ObserverConfig};
pub use error::{ConfigError, InputError, LawError};
pub use estimators::Estimator;
pub use filter::LowPass;
pub use gain::AdaptiveGain;
pub use motion_shaping::{Commanded, MotionShaping, RateLimit};
pub use pseudo_inverse::Conditioning;
pub use servo::{
    Displacement, EvaluatedAt, Law, Observation, STALL_FRACTION, STALL_STEPS, ServoConfig,
    ServoLaw, ServoState, SingularityThresholds, Status, StepOutput,
};
pub use twist::{CameraTwist, VelocityLimits};
pub use twist_frame::{FrameTwist, Frames};
