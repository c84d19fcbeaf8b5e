//! `POST /v1/sessions/{id}/images`: a camera frame in, the step its tags make out, with the
//! detections. The body is a JPEG (`Content-Type: image/jpeg`) or PNG (`image/png`) file,
//! or raw pixels (`application/octet-stream`, with `encoding`, `width` and `height` in the
//! query); the query also carries the measurement's `seq`, and optionally `stamp_ns` and
//! the robot's measured `velocity`. A frame that cannot be read is refused here and, for a
//! session this service has, on its twist key too (a zero twist).

use axum::Json;
use axum::body::Bytes;
use axum::extract::rejection::BytesRejection;
use axum::extract::{Path, State};
use axum::http::{HeaderMap, StatusCode, header};
use proto::compact::Reply;
use proto::frame::{FrameHeader, ImageEncoding, ImageQuery};
use proto::{ErrorCode, StepResult, Twist};

use super::{ApiError, ApiQuery, HttpState};
use crate::error::ServiceError;
use crate::frames::Frame;

/// A frame's header from the request's query and content type.
fn header_of(headers: &HeaderMap, q: &ImageQuery) -> Result<FrameHeader, ApiError> {
    let content = headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.split(';').next())
        .map(|v| v.trim().to_ascii_lowercase())
        .unwrap_or_default();
    let encoding = match content.as_str() {
        "image/jpeg" => ImageEncoding::Jpeg,
        "image/png" => ImageEncoding::Png,
        "application/octet-stream" => {
            let name = q.encoding.as_deref().ok_or_else(|| {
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
    let (width, height) = match (encoding.is_raw(), q.width, q.height) {
        (false, _, _) => (0, 0),
        (true, Some(w), Some(h)) if w > 0 && h > 0 => (w, h),
        (true, _, _) => {
            return Err(ApiError::new(
                ErrorCode::BadQuery,
                "raw pixels need their `width` and `height`",
            ));
        }
    };
    let velocity = match &q.velocity {
        None => None,
        Some(text) => Some(velocity_of(text)?),
    };
    let depths = match &q.depths {
        None => None,
        Some(text) => Some(depths_of(text)?),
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

/// `vx,vy,vz,wx,wy,wz`.
fn velocity_of(text: &str) -> Result<Twist, ApiError> {
    let c: Vec<f64> = text
        .split(',')
        .map(|v| v.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|e| ApiError::new(ErrorCode::BadQuery, format!("velocity {text:?}: {e}")))?;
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
