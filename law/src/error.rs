//! Typed errors of the control law: a bad configuration ([`ConfigError`]), or a bad
//! measurement or set-point ([`InputError`]); [`LawError`] is either, as the conversions from
//! the wire types return them. An input error never changes the state it was offered to.

use thiserror::Error;

/// A configuration the law cannot run with.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ConfigError {
    #[error("invalid intrinsics: {0}")]
    Intrinsics(&'static str),
    #[error("invalid period: {0} s (must be finite and positive)")]
    Period(f64),
    #[error("invalid gain sigma: {0} (must be in (0, 2): Proposition 1 converges only there)")]
    Sigma(f64),
    #[error("invalid adaptive_gain: {0}")]
    Gain(&'static str),
    #[error("invalid adaptation settings: {0}")]
    Adaptation(&'static str),
    #[error("invalid observer settings: {0}")]
    Observer(&'static str),
    #[error("invalid law settings: {0}")]
    Law(&'static str),
    #[error("invalid limits: {0}")]
    Limits(&'static str),
    #[error("invalid axes: {0}")]
    Axes(&'static str),
    #[error("invalid hand_eye: {0}")]
    HandEye(&'static str),
    #[error("invalid point count {0}: a session has from {min} to {max} points", min = crate::MIN_POINTS, max = crate::MAX_POINTS)]
    PointCount(usize),
    #[error("initial_depths has {given} entries for {points} points")]
    InitialDepths { given: usize, points: usize },
    /// Features (tags) that do not agree with the point count.
    #[error("{0}")]
    Features(String),
    /// A change to a configuration (`servo replay --set`) that does not make one.
    #[error("{0}")]
    Override(String),
}

/// A measurement or set-point the law refuses.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum InputError {
    #[error("expected {expected} points, got {got}")]
    PointCount { expected: usize, got: usize },
    #[error("point {index} is not finite")]
    NonFinitePoint { index: usize },
    #[error(
        "the lens's distortion cannot be undone at set-point point {index} (it is far outside the image)"
    )]
    CannotUndistort { index: usize },
    #[error("the set-point must have every point (point {index} is missing)")]
    MissingSetpointPoint { index: usize },
    #[error("the known-depth law needs a depth for every visible point")]
    MissingDepths,
    #[error("expected {expected} depths, got {got}")]
    DepthCount { expected: usize, got: usize },
    #[error("depth of point {index} is {value}: depths must be finite and positive")]
    InvalidDepth { index: usize, value: f64 },
    #[error("expected {expected} depth priors, got {got}")]
    DepthPriorCount { expected: usize, got: usize },
    #[error("the depth prior of point {index} must have a finite, positive depth and std")]
    InvalidDepthPrior { index: usize },
    #[error("the measured velocity must have six finite components")]
    NonFiniteVelocity,
    #[error(
        "tool_pose is missing: this session speaks in the base frame, so each measurement needs the tool's pose in it"
    )]
    MissingToolPose,
    #[error("invalid tool_pose: {0}")]
    InvalidToolPose(&'static str),
    #[error("no set-point has been given yet")]
    NoSetpoint,
    #[error("sequence number {0} was already processed")]
    DuplicateSequence(u64),
}

/// Either error, as the conversions from the wire types ([`crate::proto_conversion`]) and a
/// replay ([`crate::replay`]) report them.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum LawError {
    #[error("invalid configuration: {0}")]
    Config(#[from] ConfigError),
    #[error(transparent)]
    Input(#[from] InputError),
}

impl LawError {
    /// The stable code a door reports for it.
    pub fn code(&self) -> proto::ErrorCode {
        match self {
            LawError::Config(_) => proto::ErrorCode::InvalidConfig,
            LawError::Input(_) => proto::ErrorCode::InvalidInput,
        }
    }

    /// The error as every door reports it.
    pub fn detail(&self) -> proto::ErrorDetail {
        proto::ErrorDetail::new(self.code(), self.to_string())
    }
}
