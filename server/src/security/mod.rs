//! Who may do what, on both doors (docs/security.md).
//!
//! - [`Secret`]: a token or password, never printed.
//! - [`acl`]: the roles of `[zenoh.auth]` as zenoh access-control rules.
//! - [`exposure`]: the refusal to open a door beyond loopback with no authentication.
//! - [`audit`]: zenoh's refused logins and denied messages, counted and logged.
//! - `tls` (cargo feature `tls`): the HTTP door over rustls.
//!
//! HTTP checks its bearer tokens itself (`crate::http`); zenoh authenticates its peers
//! (user name and password, or a TLS certificate) and applies the rules itself.

pub mod acl;
pub mod audit;
pub mod exposure;
#[cfg(feature = "tls")]
pub mod tls;

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{SystemTime, UNIX_EPOCH};

use serde::{Deserialize, Serialize};

/// True at most once a second for each `last` (the second it was last true): refusals are
/// logged without letting a flood of them flood the log.
pub fn once_a_second(last: &AtomicU64) -> bool {
    let now = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    last.swap(now, Ordering::Relaxed) != now
}

/// A token or a password: compared in constant time, and shown as `<redacted>` by `Debug`
/// so that settings can be logged.
#[derive(Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct Secret(String);

impl Secret {
    /// The secret itself, for the one place that needs it (zenoh's configuration).
    pub fn expose(&self) -> &str {
        &self.0
    }

    /// Whether `given` is this secret, in time independent of where they differ.
    pub fn matches(&self, given: &[u8]) -> bool {
        use subtle::ConstantTimeEq;
        self.0.as_bytes().ct_eq(given).into()
    }
}

impl std::fmt::Debug for Secret {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("<redacted>")
    }
}

impl From<&str> for Secret {
    fn from(s: &str) -> Self {
        Self(s.to_string())
    }
}

impl From<String> for Secret {
    fn from(s: String) -> Self {
        Self(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_secret_matches_only_itself_and_never_prints() {
        let s = Secret::from("s3cret");
        assert!(s.matches(b"s3cret"));
        for other in [&b""[..], b"s3cre", b"s3cret ", b"S3cret", b"x3cret"] {
            assert!(!s.matches(other), "{other:?}");
        }
        assert_eq!(format!("{s:?}"), "<redacted>");
        assert!(!format!("{:?}", Some(s)).contains("s3cret"));
    }
}
