//! What the vision crate refuses: an image it cannot read, and a frame whose tags cannot
//! stand for a session's points.

use thiserror::Error;

/// An image that cannot be read.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum ImageError {
    #[error(
        "an image of {width} x {height} pixels: each side must be at least 1, and the whole at most {max} pixels"
    )]
    Dimensions {
        width: usize,
        height: usize,
        /// The most pixels an image may have.
        max: usize,
    },
    #[error("{got} bytes of pixels where the image's dimensions need {expected}")]
    Size { expected: usize, got: usize },
    #[error("a row stride of {stride} bytes is shorter than a row ({row} bytes)")]
    Stride { stride: usize, row: usize },
    #[error("unknown pixel encoding {0:?}: mono8, rgb8, bgr8, jpeg or png")]
    Encoding(String),
    #[error("not a JPEG image: {0}")]
    Jpeg(String),
    #[error("not a PNG image: {0}")]
    Png(String),
    #[error("a {0} image: only 8-bit grey, grey with alpha, RGB and RGBA are read")]
    Unsupported(String),
}

/// Detections that cannot stand for a session's points.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum TagsError {
    #[error("tag {id} is seen {count} times in one frame: which one is the session's is ambiguous")]
    Ambiguous { id: u32, count: usize },
    #[error("tag {id} is not one of the session's tags")]
    NotConfigured { id: u32 },
    #[error("tag {id} has two goals")]
    GoalTwice { id: u32 },
    #[error("tag {id} has no goal: each of the session's tags needs one")]
    NoGoal { id: u32 },
    #[error("tag {id}'s goal puts a point of it behind the camera")]
    Behind { id: u32 },
}
