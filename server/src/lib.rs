//! `servo-server`: adaptive image-based visual servoing as a service. The law is the
//! `servo-law` crate; this crate keeps sessions of it and opens doors to them.
//!
//! What a program that runs or embeds the service uses:
//! - [`service`]: the whole service in one value, started from [`settings`];
//! - [`engine`]: every session, behind the one API every door calls (for a program that
//!   runs sessions in process, without doors); [`store`]: where it keeps them;
//!   [`error`]: what it refuses; [`payload`]: how the doors read JSON.
//!
//! Inside, one concern a module:
//! - `session`: one session (its law and state, activity, copies, watchers);
//! - `outbox`: the one way out of the engine, which every door and watcher follows;
//! - `viewers`: who watches a session live; `recorder`: sessions recorded to MCAP;
//! - `http`, `zenoh_transport`: the two doors;
//! - `cluster`: the other services on the zenoh network, and who serves which session;
//!   `consensus`: who owns which session when that is decided on etcd, and `fence`: whether
//!   this service may command now;
//! - `security`: who may do what on both doors: tokens, zenoh's logins and access rules,
//!   the refusal to open a door beyond loopback unguarded, TLS;
//! - `camera_frame`: a frame as a door received it; [`frames`]: frames to steps, off the
//!   async workers; `frame_view`: the latest frame of a watched session, for the dashboard;
//!   `goal_image`: a set-point taught by a goal image;
//! - `metrics`, `log_gate`, `clock`: counting, logging refusals, telling the time.

pub mod engine;
pub mod error;
pub mod payload;
pub mod service;
pub mod settings;
pub mod store;

mod camera_frame;
mod clock;
mod cluster;
mod consensus;
mod fence;
mod frame_view;
pub mod frames;
mod goal_image;
mod http;
mod log_gate;
mod metrics;
mod outbox;
mod recorder;
mod security;
mod session;
mod viewers;
mod zenoh_transport;

/// The tracing layer that counts and logs what zenoh refuses (`servo-server`'s log has it).
pub use security::audit::layer as audit_layer;
/// A token or password in the settings: compared in constant time, never printed.
pub use settings::secret::Secret;
