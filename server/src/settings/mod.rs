//! The service's settings, as its TOML file has them, with their defaults. [`args`] merges
//! the file with environment variables and command-line flags (each flag has a `SERVO_*`
//! variable; clap resolves the two). How the settings become a zenoh configuration is the
//! zenoh door's (`crate::zenoh_transport::config`), and how the roles become zenoh's access
//! rules is `crate::security::acl`'s.

pub mod args;
pub mod secret;

use std::net::SocketAddr;
use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::settings::secret::Secret;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HttpSettings {
    pub enabled: bool,
    /// Default 127.0.0.1:8700.
    pub listen: SocketAddr,
    /// Largest request body, bytes. Default 1 MiB.
    pub body_limit: usize,
    /// The operator's bearer token: with it, every `/v1` route needs a token. None by
    /// default.
    pub token: Option<Secret>,
    /// A second token that may only read (sessions, state, history, streams, the
    /// dashboard); needs `token`.
    pub viewer_token: Option<Secret>,
    /// HTTPS instead of HTTP (cargo feature `tls`).
    pub tls: Option<TlsFiles>,
}

/// A certificate chain and its private key, PEM files.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TlsFiles {
    pub cert: PathBuf,
    pub key: PathBuf,
}

impl Default for HttpSettings {
    fn default() -> Self {
        Self {
            enabled: true,
            listen: SocketAddr::from(([127, 0, 0, 1], 8700)),
            body_limit: 1 << 20,
            token: None,
            viewer_token: None,
            tls: None,
        }
    }
}

/// How the service joins zenoh.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ZenohSettings {
    /// The zenoh door is open (default).
    pub enabled: bool,
    /// `peer` or `client`.
    pub mode: String,
    /// Endpoints to listen on, e.g. `tcp/127.0.0.1:7447`.
    pub listen: Vec<String>,
    /// Endpoints to connect to.
    pub connect: Vec<String>,
    /// Multicast scouting (off by default: endpoints are explicit).
    pub multicast_scouting: bool,
    /// A zenoh configuration file (JSON5 or YAML), applied first. Its link settings are
    /// kept: `proto::keys::LINK_TUNING` is applied only without a file
    /// (`proto::zenoh_config`, the rule every program of ours follows).
    pub config_file: Option<std::path::PathBuf>,
    /// Key prefix, default `servo`.
    pub prefix: String,
    /// Twists with zenoh's express flag: each sent at once in a batch of its own. On by
    /// default. A large fleet on a busy host does better with it off: zenoh then batches
    /// what is queued while the link is busy, and still sends at once when it is idle
    /// (docs/benchmarks.md has both).
    pub express: bool,
    /// Who may connect, and what each may do (docs/security.md).
    pub auth: ZenohAuth,
}

/// Authentication and roles on the zenoh door. With a users file, a peer must log in (user
/// name and password) and may do only what its role allows; zenoh enforces both.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ZenohAuth {
    /// The user this service logs in as where it connects and a login is asked for (a
    /// zenoh router's); the rules here count it as a service too.
    pub user: Option<String>,
    pub password: Option<Secret>,
    /// zenoh's dictionary of users who may log in here: a `user:password` line each.
    pub users_file: Option<PathBuf>,
    /// Users (or TLS certificate common names) that are services: everything.
    pub services: Vec<String>,
    /// Create, reconfigure, delete, reset, set-points, and what viewers do.
    pub operators: Vec<String>,
    /// The list, state and history of every session, and watching their twists.
    pub viewers: Vec<String>,
    /// Each robot: measurements in and twists out for its own sessions, and its token.
    pub robots: Vec<RobotRole>,
}

/// A robot's user and the sessions it drives.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotRole {
    pub user: String,
    pub sessions: Vec<String>,
}

impl ZenohAuth {
    pub(crate) fn has_roles(&self) -> bool {
        !(self.services.is_empty()
            && self.operators.is_empty()
            && self.viewers.is_empty()
            && self.robots.is_empty())
    }
}

impl Default for ZenohSettings {
    fn default() -> Self {
        Self {
            enabled: true,
            mode: "peer".into(),
            listen: vec!["tcp/127.0.0.1:7447".into()],
            connect: Vec::new(),
            multicast_scouting: false,
            config_file: None,
            prefix: proto::keys::DEFAULT_PREFIX.into(),
            express: true,
            auth: ZenohAuth::default(),
        }
    }
}

/// What the service does about its own exposure.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SecuritySettings {
    /// Open a door beyond loopback with no authentication anyway (a trusted, closed
    /// network): the service refuses to otherwise.
    pub allow_unauthenticated: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StoreSettings {
    /// The redb file; `None` keeps sessions in memory only.
    pub path: Option<PathBuf>,
    /// How often changed depth estimates are written, s. Default 1.
    pub flush_interval: f64,
    /// The folder that recordings of sessions with `record = true` go to; `None` refuses
    /// such sessions. Default `servo-data/recordings`.
    pub recordings: Option<PathBuf>,
}

impl Default for StoreSettings {
    fn default() -> Self {
        Self {
            path: Some(PathBuf::from("servo-data/sessions.redb")),
            flush_interval: 1.0,
            recordings: Some(PathBuf::from("servo-data/recordings")),
        }
    }
}

/// How the service shares a zenoh network with other services (docs/deployment.md).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ClusterSettings {
    /// The service's id among the services on one prefix: 1 to 64 of `A-Z a-z 0-9 - _ .`.
    /// Default: its zenoh id, new at each start. A fixed one keeps the sessions that
    /// placement gives it across restarts.
    pub service_id: Option<String>,
    /// How often the sessions that changed are replicated to the other services, s: the
    /// most a takeover can lose. Default 0.2 (2.5 steps at 12.5 Hz).
    pub replicate_interval: f64,
    /// The URL of this service's HTTP door that the others give out for its sessions.
    /// Default: `http://<http.listen>`, unless that is an unspecified address (0.0.0.0).
    pub advertise_http: Option<String>,
    /// The client URLs (`http://host:port`) of the etcd cluster that decides which service
    /// owns each session (docs/deployment.md, "Ownership on etcd"). Empty (the default):
    /// ownership is agreed over zenoh, which is enough for one service.
    pub etcd: Vec<String>,
    /// The lease each service holds on etcd, whole seconds: a crashed owner's sessions are
    /// taken over after about this long, and a service that cannot renew its lease stops
    /// commanding a fifth of it before the lease can expire. Default 1.
    pub lease: u64,
}

impl Default for ClusterSettings {
    fn default() -> Self {
        Self {
            service_id: None,
            replicate_interval: 0.2,
            advertise_http: None,
            etcd: Vec::new(),
            lease: 1,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LimitSettings {
    pub max_sessions: usize,
    pub max_points: usize,
}

impl Default for LimitSettings {
    /// 20 000 sessions of up to 256 points (the law's most).
    fn default() -> Self {
        Self {
            max_sessions: 20_000,
            max_points: servo_law::MAX_POINTS,
        }
    }
}

/// How the service reads camera frames (sessions with `features`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VisionSettings {
    /// Threads that read frames and find their tags; 0 (the default) for one per core.
    pub threads: usize,
}

impl VisionSettings {
    /// The threads to start.
    pub fn threads(&self) -> usize {
        match self.threads {
            0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
            n => n,
        }
    }
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Settings {
    pub http: HttpSettings,
    pub zenoh: ZenohSettings,
    pub store: StoreSettings,
    pub cluster: ClusterSettings,
    pub limits: LimitSettings,
    pub security: SecuritySettings,
    pub vision: VisionSettings,
}

impl Settings {
    /// A service that talks to loopback only and keeps nothing on disk: HTTP on
    /// `127.0.0.1:http_port` (0 for any port), zenoh listening on
    /// `tcp/127.0.0.1:zenoh_port` with multicast scouting off, no store and no recording
    /// folder. What tests and an embedded service (sim-robot's) start from.
    pub fn loopback(http_port: u16, zenoh_port: u16) -> Self {
        let mut settings = Settings::default();
        settings.http.listen = ([127, 0, 0, 1], http_port).into();
        settings.zenoh.listen = vec![format!("tcp/127.0.0.1:{zenoh_port}")];
        settings.zenoh.multicast_scouting = false;
        settings.store.path = None;
        settings.store.recordings = None;
        settings
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[test]
    fn the_documented_settings_file_is_the_default_and_express_can_be_turned_off() {
        let doc = include_str!("../../../docs/protocol.md");
        let (_, after) = doc
            .split_once("## Settings of `servo-server`")
            .expect("the settings section");
        let (_, block) = after.split_once("```toml\n").expect("its TOML example");
        let (example, _) = block.split_once("```").expect("the end of the example");
        let documented: Settings = toml::from_str(example).expect("the example parses");
        let defaults = Settings::default();
        assert_eq!(documented.zenoh, defaults.zenoh);
        assert_eq!(documented.limits, defaults.limits);
        assert_eq!(documented.store, defaults.store);
        assert_eq!(documented.cluster, defaults.cluster);
        assert_eq!(documented.security, defaults.security);
        assert_eq!(documented.http, defaults.http);
        assert_eq!(documented.vision, defaults.vision);
        assert!(defaults.zenoh.express);
        let args = args::Args::parse_from(["servo-server", "--zenoh-express", "false"]);
        assert!(!args.settings().unwrap().zenoh.express);
    }
}
