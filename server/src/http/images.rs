//! `POST /v1/sessions/{id}/images`: a camera frame in, the step its tags make out, with the
//! detections. The body is a JPEG (`Content-Type: image/jpeg`) or PNG (`image/png`) file,
//! or raw pixels (`application/octet-stream`, with `encoding`, `width` and `height` in the
//! query); the query also carries the measurement's `seq`, and optionally `stamp_ns` and
//! the robot's measured `velocity`. A frame that cannot be read is refused here and, for a
//! session this service has, on its twist key too (a zero twist).
//!
//! A goal image, the body of `PUT /v1/sessions/{id}/setpoint` in the same encodings, makes
//! the session's set-point (`crate::goal_image`).

use axum::Json;
use axum::body::Bytes;
use axum::extract::rejection::BytesRejection;
use axum::extract::{Path, State};
use axum::http::{HeaderMap, HeaderName, StatusCode, header};
use axum::response::{IntoResponse, Response};
use proto::compact::Reply;
use proto::frame::{FrameHeader, GoalImageQuery, ImageEncoding, ImageQuery};
use proto::{ErrorCode, Pose, SetpointAccepted, StepResult, Twist};

use super::{ApiError, ApiQuery, HttpState};
use crate::error::ServiceError;
use crate::frame_view;
use crate::frames::Frame;
use crate::goal_image;

/// The request's media type, lower case, without its parameters.
fn content_type(headers: &HeaderMap) -> String {
    headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.split(';').next())
        .map(|v| v.trim().to_ascii_lowercase())
        .unwrap_or_default()
}

/// Whether the request's body says it is an image.
pub(super) fn says_image(headers: &HeaderMap) -> bool {
    matches!(
        content_type(headers).as_str(),
        "image/jpeg" | "image/png" | "application/octet-stream"
    )
}

/// An image's encoding and size from the request's content type and query (`encoding`,
/// `width`, `height`: raw pixels need them).
fn encoding_of(
    headers: &HeaderMap,
    encoding: Option<&str>,
    width: Option<u32>,
    height: Option<u32>,
) -> Result<(ImageEncoding, u32, u32), ApiError> {
    let format = match content_type(headers).as_str() {
        "image/jpeg" => ImageEncoding::Jpeg,
        "image/png" => ImageEncoding::Png,
        "application/octet-stream" => {
            let name = encoding.ok_or_else(|| {
                ApiError::new(
                    ErrorCode::BadQuery,
                    "raw pixels need `encoding` (mono8, rgb8, bgr8)",
                )
            })?;
            ImageEncoding::from_name(name)
                .filter(|e| e.is_raw())
                .ok_or_else(|| {
                    ApiError::new(
                        ErrorCode::BadImage,
                        format!("unknown pixel encoding {name:?}: mono8, rgb8 or bgr8"),
                    )
                })?
        }
        other => {
            let mut e = ApiError::new(
                ErrorCode::BadImage,
                format!(
                    "a frame is image/jpeg, image/png or application/octet-stream, not {other:?}"
                ),
            );
            e.0 = StatusCode::UNSUPPORTED_MEDIA_TYPE;
            return Err(e);
        }
    };
    let (width, height) = match (format.is_raw(), width, height) {
        (false, _, _) => (0, 0),
        (true, Some(w), Some(h)) if w > 0 && h > 0 => (w, h),
        (true, _, _) => {
            return Err(ApiError::new(
                ErrorCode::BadQuery,
                "raw pixels need their `width` and `height`",
            ));
        }
    };
    Ok((format, width, height))
}

/// A frame's header from the request's query and content type.
fn header_of(headers: &HeaderMap, q: &ImageQuery) -> Result<FrameHeader, ApiError> {
    let (encoding, width, height) = encoding_of(headers, q.encoding.as_deref(), q.width, q.height)?;
    let velocity = match &q.velocity {
        None => None,
        Some(text) => Some(velocity_of(text)?),
    };
    let depths = match &q.depths {
        None => None,
        Some(text) => Some(depths_of(text)?),
    };
    let tool_pose = match &q.tool_pose {
        None => None,
        Some(text) => Some(tool_pose_of(text)?),
    };
    Ok(FrameHeader {
        seq: q.seq,
        encoding,
        width,
        height,
        stride: q.stride.unwrap_or(0),
        stamp_ns: q.stamp_ns,
        velocity,
        depths,
        tool_pose,
    })
}

/// `x,y,z,qx,qy,qz,qw`; whether it is a pose is the session's to judge, as in a measurement.
fn tool_pose_of(text: &str) -> Result<Pose, ApiError> {
    let c = numbers_of("tool_pose", text)?;
    let [x, y, z, qx, qy, qz, qw] = c[..] else {
        return Err(ApiError::new(
            ErrorCode::BadQuery,
            format!("tool_pose {text:?}: seven numbers, x,y,z,qx,qy,qz,qw"),
        ));
    };
    Ok(Pose {
        position: [x, y, z],
        orientation: [qx, qy, qz, qw],
    })
}

/// `z1,z2,...`, `nan` (or nothing) where a depth is unknown.
fn depths_of(text: &str) -> Result<Vec<Option<f64>>, ApiError> {
    text.split(',')
        .map(|v| match v.trim() {
            "" | "nan" | "NaN" => Ok(None),
            v => v
                .parse::<f64>()
                .map(Some)
                .map_err(|e| ApiError::new(ErrorCode::BadQuery, format!("depths {text:?}: {e}"))),
        })
        .collect()
}

/// The comma-separated numbers of query parameter `field`.
fn numbers_of(field: &str, text: &str) -> Result<Vec<f64>, ApiError> {
    text.split(',')
        .map(|v| v.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|e| ApiError::new(ErrorCode::BadQuery, format!("{field} {text:?}: {e}")))
}

/// `vx,vy,vz,wx,wy,wz`.
fn velocity_of(text: &str) -> Result<Twist, ApiError> {
    let c = numbers_of("velocity", text)?;
    if c.len() != 6 || !c.iter().all(|v| v.is_finite()) {
        return Err(ApiError::new(
            ErrorCode::InvalidInput,
            "the velocity must be six finite numbers: vx,vy,vz,wx,wy,wz",
        ));
    }
    Ok(Twist {
        linear: [c[0], c[1], c[2]],
        angular: [c[3], c[4], c[5]],
    })
}

/// One camera frame in, its step out.
#[utoipa::path(post, path = "/v1/sessions/{id}/images", params(("id" = String, Path), ImageQuery),
    request_body(content_type = "application/octet-stream", content = Vec<u8>,
        description = "a JPEG file (image/jpeg), a PNG file (image/png), or raw pixels (application/octet-stream)"),
    responses((status = 200, body = StepResult), (status = 400, body = proto::ErrorBody),
        (status = 404, body = proto::ErrorBody), (status = 409, body = proto::ErrorBody),
        (status = 413, body = proto::ErrorBody), (status = 415, body = proto::ErrorBody),
        (status = 422, body = proto::ErrorBody)))]
pub(super) async fn post_image(
    State(s): State<HttpState>,
    Path(id): Path<String>,
    ApiQuery(q): ApiQuery<ImageQuery>,
    headers: HeaderMap,
    body: Result<Bytes, BytesRejection>,
) -> Result<Json<StepResult>, ApiError> {
    let read = header_of(&headers, &q).and_then(|h| {
        let bytes = body.map_err(|r| {
            if r.status() == StatusCode::PAYLOAD_TOO_LARGE {
                ApiError::new(ErrorCode::TooLarge, r.body_text())
            } else {
                ApiError::new(ErrorCode::BadImage, r.body_text())
            }
        })?;
        Ok((h, bytes))
    });
    let (header, bytes) = read.inspect_err(|e| {
        s.engine
            .refuse_unread(&id, Some(q.seq), e.1.error.clone(), Reply::Json);
    })?;
    let (tx, rx) = tokio::sync::oneshot::channel();
    let frame = Frame {
        header,
        image: bytes,
    };
    s.frames.submit(&id, frame, Some(tx))?;
    let outcome = rx
        .await
        .unwrap_or_else(|_| Err(ServiceError::UnknownSession(id.clone())))?;
    Ok(Json(outcome))
}

/// A goal image in, the set-point its tags make out.
pub(super) async fn put_goal_image(
    s: &HttpState,
    id: &str,
    q: &GoalImageQuery,
    headers: &HeaderMap,
    bytes: Bytes,
) -> Result<SetpointAccepted, ApiError> {
    let (encoding, width, height) = encoding_of(headers, q.encoding.as_deref(), q.width, q.height)?;
    let mut header = FrameHeader::raw(0, encoding, width, height);
    header.stride = q.stride.unwrap_or(0);
    let frame = Frame {
        header,
        image: bytes,
    };
    let (engine, session) = (s.engine.clone(), id.to_string());
    let points = tokio::task::spawn_blocking(move || goal_image::teach(&engine, &session, &frame))
        .await
        .map_err(|e| ApiError::from(ServiceError::Storage(format!("goal image: {e}"))))??;
    Ok(SetpointAccepted {
        setpoint: id.to_string(),
        points,
    })
}

/// The session's latest frame kept while it was watched, small, as PNG: what the
/// dashboard draws its points on. Its `seq` and the frame's own size in headers.
#[utoipa::path(get, path = "/v1/sessions/{id}/frame", params(("id" = String, Path)),
    responses((status = 200, content_type = "image/png", description = "the frame, downscaled; headers x-servo-seq, x-servo-frame-width, x-servo-frame-height"),
        (status = 404, body = proto::ErrorBody), (status = 422, body = proto::ErrorBody)))]
pub(super) async fn get_frame(
    State(s): State<HttpState>,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    s.engine.vision_of(&id, "frames")?;
    let view = s.frames.view(&id).ok_or_else(|| {
        ApiError::new(
            ErrorCode::NotFound,
            format!("no frame of session {id:?} yet: frames are kept while someone watches it"),
        )
    })?;
    let image = view.image.clone();
    let png = tokio::task::spawn_blocking(move || frame_view::png(&image))
        .await
        .map_err(|e| ApiError::from(ServiceError::Storage(format!("frame: {e}"))))?
        .map_err(|e| ApiError::from(ServiceError::Storage(format!("frame: {e}"))))?;
    Ok((
        [
            (header::CONTENT_TYPE, "image/png".to_string()),
            (header::CACHE_CONTROL, "no-store".to_string()),
            (HeaderName::from_static("x-servo-seq"), view.seq.to_string()),
            (
                HeaderName::from_static("x-servo-frame-width"),
                view.frame_width.to_string(),
            ),
            (
                HeaderName::from_static("x-servo-frame-height"),
                view.frame_height.to_string(),
            ),
        ],
        png,
    )
        .into_response())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_tool_pose_in_the_query_is_seven_numbers() {
        let Ok(p) = tool_pose_of("0.5, -0.25,1,0,0.6,0,0.8") else {
            panic!("seven numbers are a pose");
        };
        assert_eq!(p.position, [0.5, -0.25, 1.0]);
        assert_eq!(p.orientation, [0.0, 0.6, 0.0, 0.8]);
        for bad in ["0.5,1", "0,0,0,0,0,0,1,2", "0,0,zero,0,0,0,1", ""] {
            let Err(e) = tool_pose_of(bad) else {
                panic!("{bad} is no pose");
            };
            assert_eq!(e.1.error.code, ErrorCode::BadQuery, "{bad}");
            assert!(e.1.error.message.contains("tool_pose"), "{bad}");
        }
    }
}
