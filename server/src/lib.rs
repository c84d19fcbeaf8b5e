//! `servo-server`: adaptive image-based visual servoing as a service.
//!
//! [`control`] is the control law, a pure library the rest of the service is built on.

pub mod control;
