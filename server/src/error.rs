//! The service's typed errors, each with the stable code every door reports.

use thiserror::Error;

use crate::control::{ConfigError, InputError};

#[derive(Debug, Error)]
pub enum ServiceError {
    #[error("no session {0:?}")]
    UnknownSession(String),
    #[error("session {0:?} already exists")]
    DuplicateSession(String),
    #[error("invalid session id {0:?}: use 1 to 64 of A-Z a-z 0-9 - _ .")]
    InvalidId(String),
    #[error("invalid configuration: {0}")]
    InvalidConfig(String),
    #[error(transparent)]
    InvalidInput(#[from] InputError),
    #[error("limit reached: {0}")]
    LimitReached(String),
    #[error("storage: {0}")]
    Storage(String),
}

impl From<ConfigError> for ServiceError {
    fn from(e: ConfigError) -> Self {
        ServiceError::InvalidConfig(e.to_string())
    }
}

impl ServiceError {
    /// The stable code of [`proto::ErrorDetail`].
    pub fn code(&self) -> &'static str {
        match self {
            ServiceError::UnknownSession(_) => "unknown_session",
            ServiceError::DuplicateSession(_) => "duplicate_session",
            ServiceError::InvalidId(_) | ServiceError::InvalidConfig(_) => "invalid_config",
            ServiceError::InvalidInput(_) => "invalid_input",
            ServiceError::LimitReached(_) => "limit_reached",
            ServiceError::Storage(_) => "internal",
        }
    }

    pub fn detail(&self) -> proto::ErrorDetail {
        proto::ErrorDetail {
            code: self.code().to_string(),
            message: self.to_string(),
        }
    }
}
