//! A session's tags, and the points one frame's detections make of them: each configured
//! tag gives its four corners in the detector's order (top-left, top-right, bottom-right,
//! bottom-left as printed), then its centre if the session asks for centres, tag after tag
//! in the configuration's order. A tag not seen leaves its points out of view; a tag seen
//! twice in one frame makes the frame ambiguous, and it is refused.

use servo_law::{Distortion, Intrinsics};

use crate::apriltag::Detection;
use crate::error::TagsError;
use crate::pose::{self, TagPose};

/// One configured tag.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TagSpec {
    pub id: u32,
    /// The side of its black square, metres.
    pub size: f64,
}

/// The points of a session whose features are tags.
#[derive(Debug, Clone, PartialEq)]
pub struct TagSet {
    pub tags: Vec<TagSpec>,
    /// A fifth point per tag, its centre.
    pub centres: bool,
}

impl TagSet {
    /// Points per tag.
    pub fn per_tag(&self) -> usize {
        if self.centres { 5 } else { 4 }
    }

    /// How many points the session has.
    pub fn points(&self) -> usize {
        self.tags.len() * self.per_tag()
    }

    /// The session's points in a frame with `detections`, pixels; `None` for a tag's points
    /// when it was not seen.
    pub fn measure(&self, detections: &[Detection]) -> Result<Vec<Option<[f64; 2]>>, TagsError> {
        let mut points = Vec::with_capacity(self.points());
        for spec in &self.tags {
            let mut seen = detections.iter().filter(|d| d.id == spec.id);
            match (seen.next(), seen.count()) {
                (None, _) => points.extend(std::iter::repeat_n(None, self.per_tag())),
                (Some(d), 0) => {
                    points.extend(d.corners.iter().map(|c| Some(*c)));
                    if self.centres {
                        points.push(Some(d.centre));
                    }
                }
                (Some(_), more) => {
                    return Err(TagsError::Ambiguous {
                        id: spec.id,
                        count: more + 1,
                    });
                }
            }
        }
        Ok(points)
    }

    /// The session's points with each tag at its pose in `goals` (one per tag, any order),
    /// pixels through the lens: a set-point from where the tags should be.
    pub fn project(
        &self,
        goals: &[(u32, TagPose)],
        intrinsics: &Intrinsics,
        distortion: &Distortion,
    ) -> Result<Vec<[f64; 2]>, TagsError> {
        for (k, (id, _)) in goals.iter().enumerate() {
            if !self.tags.iter().any(|t| t.id == *id) {
                return Err(TagsError::NotConfigured { id: *id });
            }
            if goals[..k].iter().any(|(other, _)| other == id) {
                return Err(TagsError::GoalTwice { id: *id });
            }
        }
        let mut points = Vec::with_capacity(self.points());
        for spec in &self.tags {
            let (_, at) = goals
                .iter()
                .find(|(id, _)| *id == spec.id)
                .ok_or(TagsError::NoGoal { id: spec.id })?;
            let behind = TagsError::Behind { id: spec.id };
            points.extend(
                pose::project_corners(at, spec.size, intrinsics, distortion)
                    .ok_or(behind.clone())?,
            );
            if self.centres {
                points.push(
                    intrinsics
                        .project_distorted(distortion, at.translation.into())
                        .ok_or(behind)?,
                );
            }
        }
        Ok(points)
    }

    /// The depth of each of the session's points (m) and its standard deviation, from the
    /// pose of its tag in a frame with `detections`; `None` for the points of a tag not
    /// seen, seen twice, or not a square of this camera and size ([`pose::estimate`]).
    pub fn depths(
        &self,
        detections: &[Detection],
        intrinsics: &Intrinsics,
        distortion: &Distortion,
        pixel_noise: f64,
    ) -> Vec<Option<(f64, f64)>> {
        let mut depths = Vec::with_capacity(self.points());
        for spec in &self.tags {
            let mut seen = detections.iter().filter(|d| d.id == spec.id);
            let fit = match (seen.next(), seen.next()) {
                (Some(d), None) => {
                    pose::estimate(&d.corners, spec.size, intrinsics, distortion, pixel_noise)
                }
                _ => None,
            };
            let per_point = (0..5).map(|k| fit.map(|f| (f.depths[k], f.depth_std[k])));
            depths.extend(per_point.take(self.per_tag()));
        }
        depths
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn detection(id: u32, at: f64) -> Detection {
        Detection {
            id,
            corners: [[at, 0.0], [at + 1.0, 0.0], [at + 1.0, 1.0], [at, 1.0]],
            centre: [at + 0.5, 0.5],
            decision_margin: 50.0,
            hamming: 0,
        }
    }

    #[test]
    fn each_tag_gives_its_corners_in_order_an_unseen_one_none_a_doubled_one_an_error() {
        let set = TagSet {
            tags: vec![TagSpec { id: 7, size: 0.05 }, TagSpec { id: 3, size: 0.05 }],
            centres: true,
        };
        assert_eq!(set.points(), 10);
        let p = set
            .measure(&[detection(3, 10.0), detection(99, 0.0)])
            .unwrap();
        assert_eq!(p[..5], [None; 5]);
        assert_eq!(p[5], Some([10.0, 0.0]));
        assert_eq!(p[7], Some([11.0, 1.0]));
        assert_eq!(p[9], Some([10.5, 0.5]));
        assert_eq!(
            set.measure(&[detection(7, 0.0), detection(7, 20.0)]),
            Err(TagsError::Ambiguous { id: 7, count: 2 })
        );
    }
}
