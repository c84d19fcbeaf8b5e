//! A set-point taught by showing the camera its goal: an image taken where the robot should
//! end up, its tags found with the session's own detector, their points the set-point. Every
//! tag of the session must be in it, once; otherwise it is refused and says which are not.
//! Reading and searching an image takes milliseconds, so the doors run this off their
//! async workers.

use std::sync::Arc;

use proto::frame::FrameHeader;

use crate::engine::Engine;
use crate::error::ServiceError;
use crate::frames::{self, Frame, MAX_FRAME_BYTES};
use crate::payload;

/// Reads `frame` as a goal image of session `id` and makes its tags' points the session's
/// set-point; the points.
pub fn teach(engine: &Engine, id: &str, frame: &Frame) -> Result<Vec<[f64; 2]>, ServiceError> {
    let vision = engine.vision_of(id, "goal images")?;
    let image = frames::decode(&frame.header, &frame.image)?;
    let points = vision.taught_points(&vision.vision.detector.detect(&image))?;
    engine.set_setpoint_points(id, &points)?;
    Ok(points)
}

/// Whether a set-point payload of the zenoh door is a goal image: a frame
/// (`proto::frame`, starting with `SVFR`, which no JSON does) rather than JSON.
pub fn is_goal_image(bytes: &[u8]) -> bool {
    bytes.starts_with(b"SVFR")
}

/// A JSON set-point payload of the zenoh door, set; the desired points.
pub fn set_json(engine: &Engine, id: &str, bytes: &[u8]) -> Result<Vec<[f64; 2]>, ServiceError> {
    let setpoint = payload::decode::<proto::Setpoint>(payload::bounded(bytes)?)?;
    engine.set_setpoint(id, &setpoint)
}

/// A goal-image payload of the zenoh door, read on a blocking task; the desired points.
pub async fn teach_payload(
    engine: &Arc<Engine>,
    id: &str,
    bytes: bytes::Bytes,
) -> Result<Vec<[f64; 2]>, ServiceError> {
    if bytes.len() > MAX_FRAME_BYTES {
        return Err(ServiceError::TooLarge {
            size: bytes.len(),
            max: MAX_FRAME_BYTES,
        });
    }
    let (header, image_len) = FrameHeader::decode(&bytes)
        .map(|(h, image)| (h, image.len()))
        .map_err(|e| ServiceError::BadImage(e.to_string()))?;
    let frame = Frame {
        header,
        image: bytes.slice(bytes.len() - image_len..),
    };
    let (engine, id) = (engine.clone(), id.to_string());
    tokio::task::spawn_blocking(move || teach(&engine, &id, &frame))
        .await
        .map_err(|e| ServiceError::Storage(format!("goal image: {e}")))?
}
