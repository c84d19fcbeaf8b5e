//! Who may do what, on both doors (docs/security.md).
//!
//! - [`acl`]: the roles of `[zenoh.auth]` as zenoh access-control rules.
//! - [`exposure`]: the refusal to open a door beyond loopback with no authentication.
//! - [`audit`]: zenoh's refused logins and denied messages, counted and logged.
//! - `tls` (cargo feature `tls`): the HTTP door over rustls.
//!
//! The tokens and passwords themselves are `crate::settings::secret`. HTTP checks its bearer
//! tokens itself (`crate::http`); zenoh authenticates its peers
//! (user name and password, or a TLS certificate) and applies the rules itself.

pub mod acl;
pub mod audit;
pub mod exposure;
#[cfg(feature = "tls")]
pub mod tls;
