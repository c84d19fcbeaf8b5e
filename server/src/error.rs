//! The service's typed errors, each with the stable [`ErrorCode`] every door reports.

use proto::ErrorCode;
use thiserror::Error;

use servo_law::{ConfigError, InputError, LawError};

#[derive(Debug, Error)]
pub enum ServiceError {
    /// A payload that is not JSON (a syntax error, or it ends too soon).
    #[error("unreadable JSON: {0}")]
    BadJson(String),
    /// A compact payload whose bytes do not add up.
    #[error("unreadable compact payload: {0}")]
    BadCompact(#[from] proto::compact::CompactError),
    /// Query parameters that cannot be read.
    #[error("unreadable query: {0}")]
    BadQuery(String),
    #[error("a payload of {size} bytes: the most a zenoh payload may have is {max}")]
    TooLarge { size: usize, max: usize },
    #[error("no session {0:?}")]
    UnknownSession(String),
    /// Another live service serves the session.
    #[error("session {id:?} is served by service {service:?}{}", http.as_ref().map(|h| format!(" ({h})")).unwrap_or_default())]
    Elsewhere {
        id: String,
        service: String,
        http: Option<String>,
    },
    #[error("session {0:?} already exists")]
    DuplicateSession(String),
    #[error("invalid session id {0:?}: use 1 to 64 of A-Z a-z 0-9 - _ .")]
    InvalidId(String),
    #[error("invalid configuration: {0}")]
    InvalidConfig(String),
    /// A measurement or set-point that is JSON but not of the expected shape.
    #[error("invalid input: {0}")]
    InvalidPayload(String),
    #[error(transparent)]
    InvalidInput(#[from] InputError),
    #[error("limit reached: {0}")]
    LimitReached(String),
    #[error("storage: {0}")]
    Storage(String),
    /// A session's recording could not be started (its folder or file).
    #[error("recording: {0}")]
    Recording(String),
    /// A camera frame that cannot be read.
    #[error("unreadable image: {0}")]
    BadImage(String),
    /// A frame that a newer frame of its session took the place of before it was read.
    #[error("a newer frame of session {0:?} came before this one was read: it was dropped")]
    Superseded(String),
    /// Sessions are owned on a consensus store and this service does not own this one now
    /// (its lease is not sure, or the session is not claimed yet): nothing is commanded.
    #[error(
        "this service does not command session {0:?} now: its ownership on the store is not sure (docs/deployment.md)"
    )]
    NotOwner(String),
}

impl From<ConfigError> for ServiceError {
    fn from(e: ConfigError) -> Self {
        ServiceError::InvalidConfig(e.to_string())
    }
}

impl From<LawError> for ServiceError {
    fn from(e: LawError) -> Self {
        match e {
            LawError::Config(e) => e.into(),
            LawError::Input(e) => e.into(),
        }
    }
}

impl ServiceError {
    /// The stable code of [`proto::ErrorDetail`].
    pub fn code(&self) -> ErrorCode {
        match self {
            ServiceError::BadJson(_) => ErrorCode::BadJson,
            ServiceError::BadCompact(_) => ErrorCode::BadCompact,
            ServiceError::BadQuery(_) => ErrorCode::BadQuery,
            ServiceError::TooLarge { .. } => ErrorCode::TooLarge,
            ServiceError::UnknownSession(_) => ErrorCode::UnknownSession,
            ServiceError::DuplicateSession(_) => ErrorCode::DuplicateSession,
            ServiceError::Elsewhere { .. } => ErrorCode::ServedElsewhere,
            ServiceError::InvalidId(_) | ServiceError::InvalidConfig(_) => ErrorCode::InvalidConfig,
            ServiceError::InvalidPayload(_) | ServiceError::InvalidInput(_) => {
                ErrorCode::InvalidInput
            }
            ServiceError::LimitReached(_) => ErrorCode::LimitReached,
            ServiceError::Storage(_) | ServiceError::Recording(_) => ErrorCode::Internal,
            ServiceError::BadImage(_) => ErrorCode::BadImage,
            ServiceError::Superseded(_) => ErrorCode::Superseded,
            ServiceError::NotOwner(_) => ErrorCode::NotOwner,
        }
    }

    pub fn detail(&self) -> proto::ErrorDetail {
        proto::ErrorDetail::new(self.code(), self.to_string())
    }
}
