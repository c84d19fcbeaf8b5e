//! The zenoh key space, all under one configurable prefix (default `servo`).
//!
//! | key | who puts / answers | payload |
//! | --- | --- | --- |
//! | `<prefix>/sessions/<id>/features` | robot puts | [`crate::Measurement`] |
//! | `<prefix>/sessions/<id>/image` | robot puts | a camera frame ([`crate::frame`]) |
//! | `<prefix>/sessions/<id>/twist` | service puts | [`crate::StepResult`] |
//! | `<prefix>/sessions/<id>/setpoint` | robot puts | [`crate::Setpoint`] |
//! | `<prefix>/sessions/<id>/state` | service answers `get` | [`crate::SessionInfo`] |
//! | `<prefix>/sessions/<id>/config` | service answers `get`; with a [`crate::SessionConfig`] payload it creates or reconfigures | [`crate::SessionInfo`] |
//! | `<prefix>/sessions/<id>/setpoint` | service answers `get` with a [`crate::Setpoint`] payload | [`crate::SetpointAccepted`] |
//! | `<prefix>/sessions/<id>/history` | service answers `get`, optional [`crate::HistoryQuery`] payload | [`crate::History`] |
//! | `<prefix>/sessions/<id>/delete` | service answers `get` | [`crate::Deleted`] |
//! | `<prefix>/sessions/<id>/reset` | service answers `get` | [`crate::Reset`] |
//! | `<prefix>/sessions` | service answers `get` | [`crate::SessionList`] |
//! | `<prefix>/service` | service liveliness token | |
//! | `<prefix>/robots/<id>` | robot liveliness token (optional) | |
//! | `<prefix>/services/<service>` | liveliness token of each service, by its id | |
//! | `<prefix>/owners/<id>/<service>/<epoch>` | liveliness token of the service that serves session `<id>` | |
//! | `<prefix>/replication/<service>` | each service puts what changed in its sessions (and answers `get` with all of them) | [`crate::Replication`] |
//!
//! Several services can share one prefix: each session has one owner, and the others stay
//! silent about it (`docs/deployment.md`, [`crate::placement`]).

/// zenoh link settings that the service, the client and the benchmark all apply, as
/// `(config key, JSON5 value)` pairs for `zenoh::Config::insert_json5`.
///
/// Measurements and twists are real-time, express and droppable under congestion: a late
/// twist is worth less than the next one. zenoh's defaults are tuned for a quiet, fast
/// host (2 real-time batches, a message dropped after waiting 1 ms for one); on a busy
/// 2-core control PC a few robots stepping at once meet both. 16 batches is zenoh's
/// maximum; 20 ms is a quarter of the paper's 80 ms period, still in time to act on.
pub const LINK_TUNING: &[(&str, &str)] = &[
    ("transport/link/tx/queue/size/real_time", "16"),
    (
        "transport/link/tx/queue/congestion_control/drop/wait_before_drop",
        "20000",
    ),
];

/// The prefix when none is configured.
pub const DEFAULT_PREFIX: &str = "servo";

/// Longest session id accepted.
pub const MAX_ID_LEN: usize = 64;

/// A session id is 1 to 64 characters of `A-Z a-z 0-9 - _ .`: safe in a URL path and as one
/// zenoh key chunk (no `/`, `*`, `$`, `?`, `#`).
pub fn valid_session_id(id: &str) -> bool {
    !id.is_empty()
        && id.len() <= MAX_ID_LEN
        && id
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'-' | b'_' | b'.'))
}

/// A prefix is one or more `/`-separated chunks of the same characters as an id.
pub fn valid_prefix(prefix: &str) -> bool {
    !prefix.is_empty() && prefix.split('/').all(valid_session_id)
}

/// The key a robot puts its measurements on.
pub fn features(prefix: &str, id: &str) -> String {
    format!("{prefix}/sessions/{id}/features")
}

/// The key a robot puts camera frames on ([`crate::frame`]), for a session whose points the
/// service finds itself (`features` in its configuration).
pub fn image(prefix: &str, id: &str) -> String {
    format!("{prefix}/sessions/{id}/image")
}

/// The key the service puts a session's step results on.
pub fn twist(prefix: &str, id: &str) -> String {
    format!("{prefix}/sessions/{id}/twist")
}

/// The key a robot puts a new set-point on (or queries, to have it confirmed).
pub fn setpoint(prefix: &str, id: &str) -> String {
    session_query(prefix, id, SessionQuery::Setpoint)
}

/// The key of a session's state.
pub fn state(prefix: &str, id: &str) -> String {
    session_query(prefix, id, SessionQuery::State)
}

/// The key of a session's configuration.
pub fn config(prefix: &str, id: &str) -> String {
    session_query(prefix, id, SessionQuery::Config)
}

/// The key of the list of sessions.
pub fn sessions(prefix: &str) -> String {
    format!("{prefix}/sessions")
}

/// The service's liveliness token.
pub fn service(prefix: &str) -> String {
    format!("{prefix}/service")
}

/// A robot's liveliness token.
pub fn robot(prefix: &str, id: &str) -> String {
    format!("{prefix}/robots/{id}")
}

/// Every robot's liveliness token: `<prefix>/robots/*`.
pub fn any_robot(prefix: &str) -> String {
    format!("{prefix}/robots/*")
}

/// A service's own liveliness token: `<prefix>/services/<service>`.
pub fn service_token(prefix: &str, service: &str) -> String {
    format!("{prefix}/services/{service}")
}

/// Every service's token: `<prefix>/services/*`.
pub fn any_service_token(prefix: &str) -> String {
    format!("{prefix}/services/*")
}

/// The service id in a key `<prefix>/services/<service>`.
pub fn service_of<'a>(prefix: &str, key: &'a str) -> Option<&'a str> {
    let id = key.strip_prefix(prefix)?.strip_prefix("/services/")?;
    valid_session_id(id).then_some(id)
}

/// Who serves a session, as its owner's liveliness token says.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Ownership<'a> {
    /// The session.
    pub session: &'a str,
    /// The service that serves it.
    pub service: &'a str,
    /// How many times the session has changed owner: the higher epoch wins a conflict.
    pub epoch: u64,
}

/// The liveliness token of the owner of a session: `<prefix>/owners/<id>/<service>/<epoch>`.
pub fn owner(prefix: &str, session: &str, service: &str, epoch: u64) -> String {
    format!("{prefix}/owners/{session}/{service}/{epoch}")
}

/// Every owner's token: `<prefix>/owners/*/*/*`.
pub fn any_owner(prefix: &str) -> String {
    format!("{prefix}/owners/*/*/*")
}

/// The ownership an owner's token says.
///
/// ```
/// use servo_proto::keys;
/// let key = keys::owner("servo", "arm1", "pc2", 3);
/// let o = keys::owner_of("servo", &key).unwrap();
/// assert_eq!((o.session, o.service, o.epoch), ("arm1", "pc2", 3));
/// ```
pub fn owner_of<'a>(prefix: &str, key: &'a str) -> Option<Ownership<'a>> {
    let rest = key.strip_prefix(prefix)?.strip_prefix("/owners/")?;
    let mut parts = rest.split('/');
    let (session, service, epoch) = (parts.next()?, parts.next()?, parts.next()?);
    if parts.next().is_some() || !valid_session_id(session) || !valid_session_id(service) {
        return None;
    }
    Some(Ownership {
        session,
        service,
        epoch: epoch.parse().ok()?,
    })
}

/// The key a service replicates its sessions on: `<prefix>/replication/<service>`.
pub fn replication(prefix: &str, service: &str) -> String {
    format!("{prefix}/replication/{service}")
}

/// Every service's replication: `<prefix>/replication/*`.
pub fn any_replication(prefix: &str) -> String {
    format!("{prefix}/replication/*")
}

/// The service id in a key `<prefix>/replication/<service>`.
pub fn replication_of<'a>(prefix: &str, key: &'a str) -> Option<&'a str> {
    let id = key.strip_prefix(prefix)?.strip_prefix("/replication/")?;
    valid_session_id(id).then_some(id)
}

/// What a `get` on `<prefix>/sessions/<id>/<leaf>` asks of the service.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SessionQuery {
    /// The session's [`crate::SessionInfo`].
    State,
    /// Without a payload the session's [`crate::SessionInfo`]; with a
    /// [`crate::SessionConfig`] it creates or reconfigures the session.
    Config,
    /// With a [`crate::Setpoint`] payload: sets it and confirms.
    Setpoint,
    /// The session's [`crate::History`], with an optional [`crate::HistoryQuery`].
    History,
    /// Deletes the session.
    Delete,
    /// Back to the initial depth estimates.
    Reset,
}

impl SessionQuery {
    /// Every query the service answers per session.
    pub const ALL: [SessionQuery; 6] = [
        SessionQuery::State,
        SessionQuery::Config,
        SessionQuery::Setpoint,
        SessionQuery::History,
        SessionQuery::Delete,
        SessionQuery::Reset,
    ];

    /// The key's last chunk.
    pub fn leaf(self) -> &'static str {
        match self {
            SessionQuery::State => "state",
            SessionQuery::Config => "config",
            SessionQuery::Setpoint => "setpoint",
            SessionQuery::History => "history",
            SessionQuery::Delete => "delete",
            SessionQuery::Reset => "reset",
        }
    }
}

/// The key of a query about session `id`.
///
/// ```
/// use servo_proto::keys::{self, SessionQuery};
/// assert_eq!(keys::session_query("servo", "arm1", SessionQuery::Reset), "servo/sessions/arm1/reset");
/// ```
pub fn session_query(prefix: &str, id: &str, query: SessionQuery) -> String {
    format!("{prefix}/sessions/{id}/{}", query.leaf())
}

/// Every session's `<leaf>` key: `<prefix>/sessions/*/<leaf>`.
pub fn any_session(prefix: &str, leaf: &str) -> String {
    format!("{prefix}/sessions/*/{leaf}")
}

/// The session id in a key `<prefix>/sessions/<id>/<leaf>`, if it is one.
///
/// ```
/// use servo_proto::keys;
/// assert_eq!(keys::session_of("servo", "servo/sessions/arm1/features"), Some("arm1"));
/// assert_eq!(keys::session_of("servo", "other/sessions/arm1/features"), None);
/// ```
pub fn session_of<'a>(prefix: &str, key: &'a str) -> Option<&'a str> {
    let rest = key.strip_prefix(prefix)?.strip_prefix("/sessions/")?;
    let (id, _leaf) = rest.split_once('/')?;
    valid_session_id(id).then_some(id)
}

/// The robot id in a liveliness key `<prefix>/robots/<id>`.
pub fn robot_of<'a>(prefix: &str, key: &'a str) -> Option<&'a str> {
    let id = key.strip_prefix(prefix)?.strip_prefix("/robots/")?;
    valid_session_id(id).then_some(id)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_are_single_safe_chunks() {
        assert!(valid_session_id("robot-1_a.b"));
        for bad in ["", "a/b", "a*", "$x", "a?", "a#", "a b", &"x".repeat(65)] {
            assert!(!valid_session_id(bad), "{bad:?}");
        }
        assert!(valid_prefix("servo") && valid_prefix("lab/servo"));
        assert!(!valid_prefix("servo/") && !valid_prefix("**"));
    }

    #[test]
    fn keys_round_trip() {
        let k = features("lab/servo", "arm1");
        assert_eq!(k, "lab/servo/sessions/arm1/features");
        assert_eq!(session_of("lab/servo", &k), Some("arm1"));
        assert_eq!(session_of("servo", &k), None);
        assert_eq!(robot_of("servo", &robot("servo", "arm1")), Some("arm1"));
        assert_eq!(session_of("servo", "servo/sessions/a*b/features"), None);
        for q in SessionQuery::ALL {
            let key = session_query("servo", "arm1", q);
            assert_eq!(key, format!("servo/sessions/arm1/{}", q.leaf()));
            assert_eq!(session_of("servo", &key), Some("arm1"));
        }
        assert_eq!(any_session("servo", "state"), "servo/sessions/*/state");
        assert_eq!(any_robot("servo"), "servo/robots/*");
    }

    #[test]
    fn cluster_keys_round_trip_and_refuse_what_is_not_theirs() {
        let t = service_token("lab/servo", "pc-1");
        assert_eq!(service_of("lab/servo", &t), Some("pc-1"));
        assert_eq!(service_of("servo", &t), None);
        let o = owner("servo", "arm1", "pc-1", 7);
        assert_eq!(
            owner_of("servo", &o),
            Some(Ownership {
                session: "arm1",
                service: "pc-1",
                epoch: 7
            })
        );
        for bad in [
            "servo/owners/arm1/pc-1",
            "servo/owners/arm1/pc-1/x",
            "servo/owners/arm1/pc-1/1/2",
            "servo/owners/a*/pc-1/1",
            "servo/owners/arm1/-1",
        ] {
            assert_eq!(owner_of("servo", bad), None, "{bad}");
        }
        assert_eq!(
            replication_of("servo", &replication("servo", "pc-1")),
            Some("pc-1")
        );
        assert_eq!(replication_of("servo", "servo/replication/a/b"), None);
        assert_eq!(any_owner("servo"), "servo/owners/*/*/*");
        assert_eq!(any_replication("servo"), "servo/replication/*");
        assert_eq!(any_service_token("servo"), "servo/services/*");
    }
}
