//! `servo-vision`: what a camera's frame says of a session's points. An image in (raw
//! mono8, rgb8 or bgr8 pixels, JPEG or PNG), AprilTags found in it, their corners out to a
//! fraction of a pixel, in one fixed order, as the points of a session.
//!
//! - [`image`]: grey images, and the pixel convention (pixel centres at integers);
//!   [`codec`]: frames as cameras send them, into grey images.
//! - [`apriltag`]: the detector (36h11), stage by stage; [`lens`]: the camera's lens it
//!   looks through.
//! - [`tags`]: a session's configured tags, and the points a frame's detections make.
//! - [`homography`]: plane-to-plane maps; [`pose`]: a tag's pose from its corners, and its
//!   corners from a pose.
//! - [`session`]: what a session's configuration makes of its frames, and one frame read
//!   into its measurement (the service and `servo replay --redetect` both).
//! - [`render`]: a synthetic camera, for the simulator, the tests and the benchmarks.
//!
//! Pure: no I/O, no threads, no clock. docs/vision.md has the detector's accuracy and speed,
//! and how it compares with the C AprilTag library.

pub mod apriltag;
pub mod codec;
pub mod error;
pub mod homography;
pub mod image;
pub mod lens;
pub mod pose;
pub mod render;
pub mod session;
pub mod tags;

pub use apriltag::{Detection, Detector, DetectorConfig, FamilyKind};
pub use error::{ImageError, TagsError};
pub use image::{GrayImage, PixelFormat};
pub use lens::Lens;
