//! What a session's configuration makes of its camera frames: the detector (its family,
//! its refinement, the camera's lens), the tags and the points they give, and the depths
//! their poses seed; and one frame read into the session's measurement. The service steps
//! on what this gives, and `servo replay --redetect` finds the points again in recorded
//! frames the same way, so that a replay with nothing changed gives the same twists.

use proto::frame::{FrameHeader, ImageEncoding};
use proto::{
    AprilTagFeatures, DepthPrior, LawConfig, Measurement, ObserverLawConfig, SessionConfig,
};
use servo_law::{Distortion, Intrinsics};
use thiserror::Error;

use crate::codec::{self, Encoding};
use crate::error::{ImageError, TagsError};
use crate::tags::{TagSet, TagSpec};
use crate::{Detection, Detector, DetectorConfig, FamilyKind, Lens, PixelFormat};

/// Why a frame is not a measurement.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum FrameError {
    #[error(transparent)]
    Image(#[from] ImageError),
    #[error(transparent)]
    Tags(#[from] TagsError),
}

/// A session's vision, from its configuration.
#[derive(Debug)]
pub struct SessionVision {
    pub detector: Detector,
    pub tags: TagSet,
    pub intrinsics: Intrinsics,
    pub distortion: Distortion,
    /// With depth priors from the tags' poses: the least pixel noise their fit assumes.
    priors: Option<f64>,
}

/// A frame read: the session's measurement, and every tag found.
#[derive(Debug, Clone, PartialEq)]
pub struct Seen {
    pub measurement: Measurement,
    pub detections: Vec<Detection>,
}

impl SessionVision {
    /// The vision `features` describe in `config`, checked; the reason when it cannot be.
    pub fn new(features: &AprilTagFeatures, config: &SessionConfig) -> Result<Self, String> {
        let family = FamilyKind::from_name(&features.family)
            .ok_or_else(|| format!("unknown tag family {:?}: 36h11", features.family))?;
        let (intrinsics, distortion) =
            servo_law::proto_conversion::camera_of(&config.camera).map_err(|e| e.to_string())?;
        let distortion = distortion.unwrap_or_default();
        let detector = Detector::new(
            family,
            DetectorConfig {
                fit_pattern: features.fit_pattern,
                ..DetectorConfig::default()
            },
        )
        .with_lens(Lens::new(intrinsics, distortion));
        if features.tags.is_empty() {
            return Err("at least one tag".into());
        }
        let mut tags = Vec::with_capacity(features.tags.len());
        for (k, t) in features.tags.iter().enumerate() {
            if t.id as usize >= detector.family().len() {
                return Err(format!(
                    "tag {} is not in {} (ids 0 to {})",
                    t.id,
                    family.name(),
                    detector.family().len() - 1
                ));
            }
            if !(t.size.is_finite() && t.size > 0.0) {
                return Err(format!(
                    "the size of tag {} must be finite and positive",
                    t.id
                ));
            }
            if features.tags[..k].iter().any(|o| o.id == t.id) {
                return Err(format!("tag {} is given twice", t.id));
            }
            tags.push(TagSpec {
                id: t.id,
                size: t.size,
            });
        }
        let priors = match (&config.law, features.seed_depths) {
            (LawConfig::Observer(o), true) => Some(o.pixel_noise),
            (LawConfig::Adaptive(_), true) => Some(ObserverLawConfig::default().pixel_noise),
            _ => None,
        };
        Ok(Self {
            detector,
            tags: TagSet {
                tags,
                centres: features.centres,
            },
            intrinsics,
            distortion,
            priors,
        })
    }

    /// Each point's depth from its tag's pose in a frame with `detections`, for a session
    /// whose law estimates depths and which seeds them (`seed_depths`).
    pub fn depth_priors(&self, detections: &[Detection]) -> Option<Vec<Option<DepthPrior>>> {
        let noise = self.priors?;
        let depths = self
            .tags
            .depths(detections, &self.intrinsics, &self.distortion, noise);
        Some(
            depths
                .into_iter()
                .map(|d| d.map(|(depth, std)| DepthPrior { depth, std }))
                .collect(),
        )
    }

    /// Reads the frame `image` that `header` describes, finds the tags, and makes the
    /// session's measurement of them (its `seq`, stamp, velocity, depths and tool pose the header's).
    pub fn measure(&self, header: &FrameHeader, image: &[u8]) -> Result<Seen, FrameError> {
        Ok(self.measure_image(header, &decode(header, image)?)?)
    }

    /// [`SessionVision::measure`] of a frame already read.
    pub fn measure_image(
        &self,
        header: &FrameHeader,
        grey: &crate::GrayImage,
    ) -> Result<Seen, TagsError> {
        let detections = self.detector.detect(grey);
        let points = self.tags.measure(&detections)?;
        let measurement = Measurement {
            seq: header.seq,
            points,
            depths: header.depths.clone(),
            velocity: header.velocity,
            stamp_ns: header.stamp_ns,
            depth_priors: self.depth_priors(&detections),
            tool_pose: header.tool_pose,
        };
        Ok(Seen {
            measurement,
            detections,
        })
    }
}

/// A frame's image, grey.
pub fn decode(h: &FrameHeader, bytes: &[u8]) -> Result<crate::GrayImage, ImageError> {
    let encoding = match h.encoding {
        ImageEncoding::Mono8 => Encoding::Raw(PixelFormat::Mono8),
        ImageEncoding::Rgb8 => Encoding::Raw(PixelFormat::Rgb8),
        ImageEncoding::Bgr8 => Encoding::Raw(PixelFormat::Bgr8),
        ImageEncoding::Jpeg => Encoding::Jpeg,
        ImageEncoding::Png => Encoding::Png,
    };
    codec::decode(
        encoding,
        h.width as usize,
        h.height as usize,
        h.stride as usize,
        bytes,
    )
}
