//! Reading a JSON payload the same way whichever door it came through, so that the same
//! bytes get the same answer and the same [`proto::ErrorCode`] over HTTP and zenoh.
//!
//! A payload that is not JSON at all (a syntax error, or one that ends too soon) is
//! `bad_json`. JSON of the wrong shape (a missing or unknown field, a wrong type) is refused
//! with the code of what it should have been: `invalid_config` for a configuration,
//! `invalid_input` for a measurement or a set-point, `bad_query` for a history query.

use serde::de::DeserializeOwned;

use crate::error::ServiceError;

/// A JSON payload the doors read, and the error its wrong shape is reported as.
pub trait Payload: DeserializeOwned {
    /// The error for JSON that does not have this payload's shape.
    fn wrong_shape(message: String) -> ServiceError;
}

impl Payload for proto::SessionConfig {
    fn wrong_shape(message: String) -> ServiceError {
        ServiceError::InvalidConfig(message)
    }
}

impl Payload for proto::Measurement {
    fn wrong_shape(message: String) -> ServiceError {
        ServiceError::InvalidPayload(message)
    }
}

impl Payload for proto::Setpoint {
    fn wrong_shape(message: String) -> ServiceError {
        ServiceError::InvalidPayload(message)
    }
}

impl Payload for proto::HistoryQuery {
    fn wrong_shape(message: String) -> ServiceError {
        ServiceError::BadQuery(message)
    }
}

/// The largest payload the zenoh door reads (a measurement, a set-point, a query's): what
/// HTTP takes by default. A measurement is a few hundred bytes; the bound keeps what a peer
/// can make the service allocate in proportion to something small.
pub const MAX_ZENOH_PAYLOAD: usize = 1 << 20;

/// `bytes`, unless there are more than [`MAX_ZENOH_PAYLOAD`] of them.
pub fn bounded(bytes: &[u8]) -> Result<&[u8], ServiceError> {
    match bytes.len() {
        size if size > MAX_ZENOH_PAYLOAD => Err(ServiceError::TooLarge {
            size,
            max: MAX_ZENOH_PAYLOAD,
        }),
        _ => Ok(bytes),
    }
}

/// Reads `bytes` as a `T`.
///
/// A number too large for an `f64` (`1e999`) is valid JSON that serde_json files with its
/// syntax errors; here it is what it is, a value that is not finite: the payload's own code,
/// as a NaN in the compact form gets. serde_json says which error it is only in its message.
///
/// A payload of the wrong shape is refused with the path of the field at fault
/// (`limits.acceleration.linear: invalid type ...`), found by reading it a second time:
/// the path costs nothing on a payload that is right.
pub fn decode<T: Payload>(bytes: &[u8]) -> Result<T, ServiceError> {
    serde_json::from_slice(bytes).map_err(|e| {
        if e.is_data() || e.to_string().starts_with("number out of range") {
            T::wrong_shape(with_path::<T>(bytes).unwrap_or_else(|| e.to_string()))
        } else {
            ServiceError::BadJson(e.to_string())
        }
    })
}

/// The error of a payload of the wrong shape, led by the path of its field; `None` when
/// the fault is in the payload as a whole.
fn with_path<T: DeserializeOwned>(bytes: &[u8]) -> Option<String> {
    let mut json = serde_json::Deserializer::from_slice(bytes);
    let e = serde_path_to_error::deserialize::<_, T>(&mut json).err()?;
    let path = e.path().to_string();
    (path != ".").then(|| format!("{path}: {}", e.inner()))
}

/// The `seq` of a payload that is JSON but not a valid measurement, so that its refusal can
/// say which measurement it refuses.
pub fn seq_of(bytes: &[u8]) -> Option<u64> {
    serde_json::from_slice::<serde_json::Value>(bytes)
        .ok()?
        .get("seq")?
        .as_u64()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proto::ErrorCode;

    fn code<T: Payload + std::fmt::Debug>(bytes: &str) -> ErrorCode {
        decode::<T>(bytes.as_bytes()).unwrap_err().code()
    }

    #[test]
    fn syntax_is_bad_json_and_shape_is_the_payloads_own_code() {
        assert_eq!(
            code::<proto::Measurement>("{\"seq\": 1, \"points\": ["),
            ErrorCode::BadJson
        );
        assert_eq!(code::<proto::Measurement>(""), ErrorCode::BadJson);
        assert_eq!(
            code::<proto::Measurement>("{\"seq\": 1}"),
            ErrorCode::InvalidInput
        );
        assert_eq!(
            code::<proto::Setpoint>("{\"points\": 3}"),
            ErrorCode::InvalidInput
        );
        // JSON, but not a finite number.
        assert_eq!(
            code::<proto::Measurement>(
                r#"{"seq": 1, "points": [[1, 2]], "velocity": {"linear": [1e999, 0, 0], "angular": [0, 0, 0]}}"#
            ),
            ErrorCode::InvalidInput
        );
        assert_eq!(
            code::<proto::Measurement>(r#"{"seq": 1, "points": [[-1e400, 2]]}"#),
            ErrorCode::InvalidInput
        );
        assert_eq!(
            code::<proto::SessionConfig>("{\"points\": 8}"),
            ErrorCode::InvalidConfig
        );
        assert_eq!(
            code::<proto::SessionConfig>("{\"camera\":"),
            ErrorCode::BadJson
        );
        assert_eq!(
            code::<proto::HistoryQuery>("{\"last\": -1}"),
            ErrorCode::BadQuery
        );
        assert_eq!(
            code::<proto::HistoryQuery>("{\"first\": 1}"),
            ErrorCode::BadQuery
        );
        assert_eq!(
            decode::<proto::HistoryQuery>(b"{\"last\": 3}")
                .unwrap()
                .last,
            Some(3)
        );
    }
    #[test]
    fn a_payload_of_the_wrong_shape_is_refused_naming_its_field() {
        let message = |json: &str| match decode::<proto::SessionConfig>(json.as_bytes()) {
            Err(ServiceError::InvalidConfig(m)) => m,
            other => panic!("{other:?}"),
        };
        let camera = r#""camera": {"fx": 800, "fy": 800, "cx": 320, "cy": 240}, "points": 4"#;
        let m = message(&format!(
            r#"{{{camera}, "limits": {{"acceleration": {{"linear": "fast", "angular": 1}}}}}}"#
        ));
        assert!(
            m.starts_with("limits.acceleration.linear: invalid type"),
            "{m}"
        );
        let m = message(&format!(r#"{{{camera}, "axes": ["linear_x", "yaw"]}}"#));
        assert!(m.starts_with("axes[1]: unknown variant `yaw`"), "{m}");
        // A fault in the payload as a whole has no path to name.
        let m = message("\"a config\"");
        assert!(m.starts_with("invalid type"), "{m}");
    }
}
