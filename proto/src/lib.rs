//! The wire protocol of the visual-servoing service: every type that crosses HTTP or zenoh,
//! as JSON, the compact binary forms of a measurement and a step result, and the zenoh key
//! space. Nothing else in the workspace defines a wire type.
//!
//! Units: pixels for image points, metres for depths, seconds for times, m/s and rad/s for
//! twists (camera frame: z along the optical axis, x right, y down).

#![warn(missing_docs)]

pub mod compact;
pub mod config;
pub mod keys;
pub mod messages;

pub use config::*;
pub use messages::*;
