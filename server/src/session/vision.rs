//! A session whose points the service finds in camera frames (`features` in its
//! configuration): its detector, its tags, and the counts of what became of its frames.
//! Detection runs outside the session's lock (`crate::frames`); the session only lends it
//! this.

use std::sync::atomic::{AtomicU64, Ordering};

use proto::{AprilTagFeatures, FrameCounts};
use servo_vision::tags::{TagSet, TagSpec};
use servo_vision::{Detector, DetectorConfig, FamilyKind, Lens};

use crate::error::ServiceError;

/// What a frame needs of its session to become a measurement.
#[derive(Debug)]
pub struct TagVision {
    pub detector: Detector,
    pub tags: TagSet,
    counts: Counts,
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
    pub fn new(features: &AprilTagFeatures, camera: &proto::Camera) -> Result<Self, ServiceError> {
        let invalid = |m: String| ServiceError::InvalidConfig(format!("features: {m}"));
        let family = FamilyKind::from_name(&features.family)
            .ok_or_else(|| invalid(format!("unknown tag family {:?}: 36h11", features.family)))?;
        let detector = Detector::new(
            family,
            DetectorConfig {
                fit_pattern: features.fit_pattern,
                ..DetectorConfig::default()
            },
        )
        .with_lens(lens_of(camera)?);
        if features.tags.is_empty() {
            return Err(invalid("at least one tag".into()));
        }
        let mut tags = Vec::with_capacity(features.tags.len());
        for (k, t) in features.tags.iter().enumerate() {
            if t.id as usize >= detector.family().len() {
                return Err(invalid(format!(
                    "tag {} is not in {} (ids 0 to {})",
                    t.id,
                    family.name(),
                    detector.family().len() - 1
                )));
            }
            if !(t.size.is_finite() && t.size > 0.0) {
                return Err(invalid(format!(
                    "the size of tag {} must be finite and positive",
                    t.id
                )));
            }
            if features.tags[..k].iter().any(|o| o.id == t.id) {
                return Err(invalid(format!("tag {} is given twice", t.id)));
            }
            tags.push(TagSpec {
                id: t.id,
                size: t.size,
            });
        }
        Ok(Self {
            detector,
            tags: TagSet {
                tags,
                centres: features.centres,
            },
            counts: Counts::default(),
        })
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

/// The lens the detector looks through: the camera's, when it distorts.
fn lens_of(camera: &proto::Camera) -> Result<Option<Lens>, ServiceError> {
    let (intrinsics, distortion) = servo_law::proto_conversion::camera_of(camera)?;
    Ok(distortion.and_then(|d| Lens::new(intrinsics, d)))
}
