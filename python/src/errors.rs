//! The client's errors as the package's exceptions (`servo_client/_errors.py`): each carries
//! the service's `ErrorCode` (`code`, as the service spells it, or `None` when the service
//! did not answer) and its message.

use pyo3::prelude::*;
use servo_client::ClientError;

/// The exception class `name` of `servo_client._errors`, raised with `message` and `code`.
pub fn raise(py: Python<'_>, name: &str, message: String, code: Option<String>) -> PyErr {
    let made = py
        .import("servo_client._errors")
        .and_then(|m| m.getattr(name))
        .and_then(|class| class.call1((message, code)));
    match made {
        Ok(exception) => PyErr::from_value(exception),
        Err(e) => e,
    }
}

/// A bad argument on the Python side, before anything is sent.
pub fn invalid(py: Python<'_>, message: impl Into<String>) -> PyErr {
    raise(py, "InvalidArgument", message.into(), None)
}

fn code_name(code: proto::ErrorCode) -> String {
    match serde_json::to_value(code) {
        Ok(serde_json::Value::String(s)) => s,
        _ => format!("{code:?}"),
    }
}

/// `e` as the exception of its kind.
pub fn to_py(py: Python<'_>, e: ClientError) -> PyErr {
    let message = e.to_string();
    match e {
        ClientError::Timeout(_) => raise(py, "Timeout", message, None),
        ClientError::Rejected { code, .. } => raise(py, "Rejected", message, Some(code_name(code))),
        ClientError::UnknownSession(_) => raise(
            py,
            "UnknownSession",
            message,
            Some(code_name(proto::ErrorCode::UnknownSession)),
        ),
        ClientError::Unreachable(_) => raise(py, "Unreachable", message, None),
        ClientError::Protocol(_) => raise(py, "ProtocolError", message, None),
        ClientError::InvalidArgument(_) => raise(py, "InvalidArgument", message, None),
    }
}

/// A `Result` of the client, its error raised as the exception of its kind.
pub trait OrRaise<T> {
    fn or_raise(self, py: Python<'_>) -> PyResult<T>;
}

impl<T> OrRaise<T> for Result<T, ClientError> {
    fn or_raise(self, py: Python<'_>) -> PyResult<T> {
        self.map_err(|e| to_py(py, e))
    }
}
