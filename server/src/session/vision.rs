//! A session whose points the service finds in camera frames (`features` in its
//! configuration): its detector, its tags, and the counts of what became of its frames.
//! Detection runs outside the session's lock (`crate::frames`); the session only lends it
//! this.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use nalgebra::{Quaternion, Rotation3, UnitQuaternion, Vector3};
use proto::{AprilTagFeatures, FrameCounts, SessionConfig, TagGoal};
use servo_vision::Detection;
use servo_vision::pose::TagPose;
use servo_vision::session::SessionVision;

use crate::error::ServiceError;

/// What a frame needs of its session to become a measurement, and the counts of what
/// became of its frames.
#[derive(Debug)]
pub struct TagVision {
    pub vision: SessionVision,
    /// Shared with the vision that replaces this one when the camera changes.
    counts: Arc<Counts>,
}

#[derive(Debug, Default)]
struct Counts {
    received: AtomicU64,
    stepped: AtomicU64,
    dropped: AtomicU64,
    refused: AtomicU64,
}

/// What became of a frame.
#[derive(Debug, Clone, Copy)]
pub enum Fate {
    Received,
    Stepped,
    Dropped,
    Refused,
}

impl TagVision {
    /// The vision `features` describe, checked.
    pub fn new(features: &AprilTagFeatures, config: &SessionConfig) -> Result<Self, ServiceError> {
        let vision = SessionVision::new(features, config)
            .map_err(|m| ServiceError::InvalidConfig(format!("features: {m}")))?;
        Ok(Self {
            vision,
            counts: Arc::default(),
        })
    }

    /// The vision of `config`, a new camera for the same tags, counting on with these counts.
    pub fn with_camera(
        &self,
        features: &AprilTagFeatures,
        config: &SessionConfig,
    ) -> Result<Self, ServiceError> {
        Ok(Self {
            counts: self.counts.clone(),
            ..Self::new(features, config)?
        })
    }

    /// The desired points of the tags at `goals` (one per tag), pixels through the lens.
    pub fn goal_points(&self, goals: &[TagGoal]) -> Result<Vec<[f64; 2]>, ServiceError> {
        let poses = goals
            .iter()
            .map(|g| Ok((g.id, pose_of(g)?)))
            .collect::<Result<Vec<_>, ServiceError>>()?;
        let v = &self.vision;
        v.tags
            .project(&poses, &v.intrinsics, &v.distortion)
            .map_err(|e| ServiceError::InvalidPayload(format!("set-point: {e}")))
    }

    /// The points of a goal image's `detections`: every tag must be in it, once.
    pub fn taught_points(&self, detections: &[Detection]) -> Result<Vec<[f64; 2]>, ServiceError> {
        let invalid = |m: String| ServiceError::InvalidPayload(format!("goal image: {m}"));
        let points = self
            .vision
            .tags
            .measure(detections)
            .map_err(|e| invalid(e.to_string()))?;
        let missing: Vec<String> = self
            .vision
            .tags
            .tags
            .iter()
            .filter(|t| !detections.iter().any(|d| d.id == t.id))
            .map(|t| t.id.to_string())
            .collect();
        if !missing.is_empty() {
            return Err(invalid(format!(
                "tag {} of the session's not found in it ({} tags found{})",
                missing.join(", "),
                detections.len(),
                if detections.is_empty() {
                    String::new()
                } else {
                    let ids: Vec<String> = detections.iter().map(|d| d.id.to_string()).collect();
                    format!(": {}", ids.join(", "))
                }
            )));
        }
        Ok(points.into_iter().flatten().collect())
    }

    pub fn count(&self, fate: Fate) {
        let c = &self.counts;
        let counter = match fate {
            Fate::Received => &c.received,
            Fate::Stepped => &c.stepped,
            Fate::Dropped => &c.dropped,
            Fate::Refused => &c.refused,
        };
        counter.fetch_add(1, Ordering::Relaxed);
    }

    pub fn counts(&self) -> FrameCounts {
        let c = &self.counts;
        FrameCounts {
            received: c.received.load(Ordering::Relaxed),
            stepped: c.stepped.load(Ordering::Relaxed),
            dropped: c.dropped.load(Ordering::Relaxed),
            refused: c.refused.load(Ordering::Relaxed),
        }
    }
}

/// A tag's goal as a pose, checked.
fn pose_of(g: &TagGoal) -> Result<TagPose, ServiceError> {
    let invalid = |m: &str| ServiceError::InvalidPayload(format!("set-point: tag {}: {m}", g.id));
    let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
    match (g.distance, &g.pose) {
        (Some(distance), None) => {
            let offset = g.offset.unwrap_or([0.0; 2]);
            let roll = g.roll_deg.unwrap_or(0.0);
            if !(finite(&[distance, roll]) && finite(&offset) && distance > 0.0) {
                return Err(invalid(
                    "`distance` must be positive, it and `offset` and `roll_deg` finite",
                ));
            }
            Ok(TagPose::facing(distance, offset, roll.to_radians()))
        }
        (None, Some(pose)) => {
            if g.offset.is_some() || g.roll_deg.is_some() {
                return Err(invalid(
                    "`offset` and `roll_deg` go with `distance`, not with `pose`",
                ));
            }
            let [x, y, z, w] = pose.orientation;
            let q = Quaternion::new(w, x, y, z);
            if !(finite(&pose.position) && finite(&pose.orientation))
                || (q.norm() - 1.0).abs() > 1e-3
            {
                return Err(invalid(
                    "`pose` must be finite, its `orientation` a unit quaternion [x, y, z, w]",
                ));
            }
            Ok(TagPose {
                rotation: Rotation3::from(UnitQuaternion::new_normalize(q)),
                translation: Vector3::from(pose.position),
            })
        }
        (Some(_), Some(_)) => Err(invalid("give `distance` or `pose`, not both")),
        (None, None) => Err(invalid(
            "give its `distance` (facing the camera) or its `pose`",
        )),
    }
}
