//! What can go wrong talking to the service.

use std::time::Duration;

use thiserror::Error;

/// What can go wrong in a call to the service.
#[derive(Debug, Error)]
pub enum ClientError {
    /// The service did not answer in time.
    #[error("no answer within {0:?}")]
    Timeout(Duration),
    /// The service refused the request, with its stable code and a message for people.
    #[error("rejected by the service ({code}): {message}")]
    Rejected {
        /// Why, for programs: the code every door of the service reports.
        code: proto::ErrorCode,
        /// Why, for people.
        message: String,
    },
    /// The session does not exist.
    #[error("no session {0:?}")]
    UnknownSession(String),
    /// The service could not be reached (not running, wrong address, network down).
    #[error("service unreachable: {0}")]
    Unreachable(String),
    /// The service answered something this client does not understand.
    #[error("unexpected answer: {0}")]
    Protocol(String),
    /// A bad argument on this side (an invalid id, say).
    #[error("invalid argument: {0}")]
    InvalidArgument(String),
}

impl ClientError {
    /// From the service's error body; `unknown_session` becomes [`ClientError::UnknownSession`].
    pub(crate) fn from_detail(detail: proto::ErrorDetail, id: Option<&str>) -> Self {
        match (detail.code, id) {
            (proto::ErrorCode::UnknownSession, Some(id)) => {
                ClientError::UnknownSession(id.to_string())
            }
            _ => ClientError::Rejected {
                code: detail.code,
                message: detail.message,
            },
        }
    }
}
