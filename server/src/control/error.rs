//! Typed errors of the control law: a bad configuration, or a bad measurement or set-point.
//! An input error never changes the state it was offered to.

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
    #[error("invalid adaptation settings: {0}")]
    Adaptation(&'static str),
    #[error("invalid observer settings: {0}")]
    Observer(&'static str),
    #[error("invalid law settings: {0}")]
    Law(&'static str),
    #[error("invalid limits: {0}")]
    Limits(&'static str),
    #[error("invalid point count {0}: a session has from {min} to {max} points", min = crate::control::MIN_POINTS, max = crate::control::MAX_POINTS)]
    PointCount(usize),
}

/// A measurement or set-point the law refuses.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum InputError {
    #[error("expected {expected} points, got {got}")]
    PointCount { expected: usize, got: usize },
    #[error("point {index} is not finite")]
    NonFinitePoint { index: usize },
    #[error("the set-point must have every point (point {index} is missing)")]
    MissingSetpointPoint { index: usize },
    #[error("the known-depth law needs a depth for every visible point")]
    MissingDepths,
    #[error("expected {expected} depths, got {got}")]
    DepthCount { expected: usize, got: usize },
    #[error("depth of point {index} is {value}: depths must be finite and positive")]
    InvalidDepth { index: usize, value: f64 },
    #[error("the measured velocity must have six finite components")]
    NonFiniteVelocity,
    #[error("no set-point has been given yet")]
    NoSetpoint,
    #[error("sequence number {0} was already processed")]
    DuplicateSequence(u64),
}
