//! `servo-server`: adaptive image-based visual servoing as a service.
//!
//! - [`control`]: the control law, a pure library (no I/O, no async, no clock).
//! - [`session`]: one session: configuration, law state, history.
//! - [`engine`]: every session, behind the one API both doors call.
//! - [`store`]: sessions kept across restarts (redb).
//! - [`http`], [`zenoh_transport`]: the two doors.
//! - [`metrics`], [`settings`], [`service`]: counting, configuring, running it all.

pub mod control;
pub mod engine;
pub mod error;
pub mod http;
pub mod metrics;
pub mod service;
pub mod session;
pub mod settings;
pub mod sharded_map;
pub mod store;
pub mod zenoh_transport;
