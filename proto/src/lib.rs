//! The wire protocol of the visual-servoing service: every type that crosses HTTP or zenoh,
//! as JSON, the compact binary forms of a measurement and a step result, the zenoh key
//! space, rmw_zenoh's wire for the ROS 2 messages the service speaks, and camera frames
//! ([`frame`]). Nothing else in
//! the workspace defines a wire type. With the cargo feature `zenoh`, [`zenoh_config`]: how
//! every program of ours joins zenoh.
//!
//! Units: pixels for image points, metres for depths, seconds for times, m/s and rad/s for
//! twists (camera frame: z along the optical axis, x right, y down).

#![warn(missing_docs)]

pub mod compact;
pub mod config;
pub mod frame;
pub mod keys;
pub mod messages;
pub mod placement;
pub mod ros2;
pub mod twist_attachment;
#[cfg(feature = "zenoh")]
pub mod zenoh_config;

pub use config::*;
pub use messages::*;
