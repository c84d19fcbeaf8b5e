//! ROS 2 on rmw_zenoh's own keys: what a ROS 2 node running rmw_zenoh puts on zenoh, for the
//! messages the service exchanges with ROS 2 (docs/ros2.md).
//!
//! - [`graph`]: the data key of a topic, the liveliness tokens that ROS 2's graph tools read,
//!   the QoS written in them, the GID of an endpoint, and the rules names follow;
//! - [`attachment`]: the 33 bytes rmw_zenoh attaches to every sample;
//! - [`cdr`]: `geometry_msgs/msg/TwistStamped` and `geometry_msgs/msg/PolygonStamped` in CDR,
//!   little endian;
//! - [`image`]: `sensor_msgs/msg/Image` and `sensor_msgs/msg/CompressedImage`, as camera
//!   drivers publish them; [`camera_info`]: `sensor_msgs/msg/CameraInfo`, their calibration.
//!
//! The layouts were read from rmw_zenoh_cpp's source (Humble 0.1.2 and later, Jazzy 0.2.4 and
//! later, Rolling); the tests check them against bytes worked out by hand.

pub mod attachment;
pub mod camera_info;
pub mod cdr;
pub mod graph;
pub mod image;

pub use attachment::{Attachment, AttachmentError};
pub use cdr::{CdrError, PolygonStamped, Time};
