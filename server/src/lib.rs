//! `servo-server`: adaptive image-based visual servoing as a service.
//!
//! - [`control`]: the control law, a pure library (no I/O, no async, no clock).
//! - [`session`]: one session: configuration, law state, history; [`wire`]: its conversion
//!   between `proto` and the control library.
//! - [`engine`]: every session, behind the one API both doors call; [`viewers`]: who
//!   watches a session live.
//! - [`store`]: sessions kept across restarts (redb); [`recorder`]: sessions recorded to
//!   MCAP; [`replay`]: a recording run again through a law.
//! - [`http`], [`zenoh_transport`]: the two doors; [`payload`]: how both read JSON.
//! - [`cluster`]: the other services on the zenoh network, and who serves which session.
//! - [`security`]: who may do what on both doors: tokens, zenoh's logins and access rules,
//!   the refusal to open a door beyond loopback unguarded, TLS.
//! - [`metrics`], [`settings`], [`service`]: counting, configuring, running it all.

pub mod cluster;
pub mod engine;
pub mod error;
pub mod http;
pub mod metrics;
pub mod payload;
pub mod recorder;
pub mod security;
pub mod service;
pub mod session;
pub mod settings;
pub mod store;
pub mod viewers;
pub mod zenoh_transport;
