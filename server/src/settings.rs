//! The service's settings: defaults, then a TOML file, then environment variables, then
//! command-line flags (each flag has a `SERVO_*` variable; clap resolves the two).

use std::net::SocketAddr;
use std::path::PathBuf;

use clap::Parser;
use serde::{Deserialize, Serialize};

use crate::engine::EngineLimits;
use crate::security::Secret;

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
    /// kept: `proto::keys::LINK_TUNING` is applied only without a file.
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
    fn has_roles(&self) -> bool {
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

impl ZenohSettings {
    /// The zenoh configuration these settings describe.
    pub fn to_config(&self) -> anyhow::Result<zenoh::Config> {
        use anyhow::Context;
        let mut config = match &self.config_file {
            Some(path) => zenoh::Config::from_file(path)
                .map_err(|e| anyhow::anyhow!("{e}"))
                .with_context(|| format!("reading zenoh config {}", path.display()))?,
            None => zenoh::Config::default(),
        };
        let set = |config: &mut zenoh::Config, key: &str, value: String| {
            config
                .insert_json5(key, &value)
                .map_err(|e| anyhow::anyhow!("zenoh config {key} = {value}: {e}"))
        };
        set(&mut config, "mode", serde_json::to_string(&self.mode)?)?;
        if !self.listen.is_empty() {
            set(
                &mut config,
                "listen/endpoints",
                serde_json::to_string(&self.listen)?,
            )?;
        }
        if !self.connect.is_empty() {
            set(
                &mut config,
                "connect/endpoints",
                serde_json::to_string(&self.connect)?,
            )?;
        }
        set(
            &mut config,
            "scouting/multicast/enabled",
            self.multicast_scouting.to_string(),
        )?;
        // A zenoh configuration file of the user's owns the link settings; without one the
        // service applies the tuning both ends share.
        if self.config_file.is_none() {
            for (key, value) in proto::keys::LINK_TUNING {
                set(&mut config, key, value.to_string())?;
            }
        }
        self.apply_auth(&mut config)?;
        Ok(config)
    }
}

impl ZenohSettings {
    fn apply_auth(&self, config: &mut zenoh::Config) -> anyhow::Result<()> {
        let auth = &self.auth;
        let set = |config: &mut zenoh::Config, key: &str, value: &str| {
            let json = serde_json::to_string(value)?;
            config
                .insert_json5(key, &json)
                .map_err(|e| anyhow::anyhow!("zenoh config {key}: {e}"))
        };
        match (&auth.user, &auth.password) {
            (Some(user), Some(password)) => {
                set(config, "transport/auth/usrpwd/user", user)?;
                set(config, "transport/auth/usrpwd/password", password.expose())?;
            }
            (None, None) => {}
            _ => anyhow::bail!("[zenoh.auth] needs both user and password, or neither"),
        }
        if let Some(file) = &auth.users_file {
            // zenoh reads it at open; read here first so that a missing file is named.
            std::fs::metadata(file)
                .map_err(|e| anyhow::anyhow!("[zenoh.auth] users_file {}: {e}", file.display()))?;
            set(
                config,
                "transport/auth/usrpwd/dictionary_file",
                &file.to_string_lossy(),
            )?;
        }
        // Peers log in with a password, or with a TLS client certificate.
        let mtls = config
            .get_json("transport/link/tls/enable_mtls")
            .is_ok_and(|v| v == "true");
        let logins = auth.users_file.is_some() || mtls;
        if auth.has_roles() && !logins {
            anyhow::bail!(
                "[zenoh.auth] names roles but peers do not log in: set users_file, or TLS client certificates (enable_mtls) in the zenoh config file"
            );
        }
        if logins && (auth.users_file.is_some() || auth.has_roles()) {
            if config
                .get_json("access_control/enabled")
                .is_ok_and(|v| v == "true")
            {
                anyhow::bail!(
                    "the zenoh config file has its own access_control and [zenoh.auth] has roles: keep one"
                );
            }
            // zenoh's password login proves only the peer that connects: a peer this service
            // connects to is known to the rules by its certificate alone.
            let endpoints = crate::security::exposure::endpoints(config);
            if let Some((_, e)) = endpoints
                .iter()
                .find(|(what, e)| *what == "connect to" && !e.starts_with("tls/"))
            {
                anyhow::bail!(
                    "[zenoh.auth] rules are on, and this service connects to {e}: zenoh cannot tell who answers there without TLS, so the rules would deny it everything. Connect over tls/ with certificates (docs/security.md, several services)"
                );
            }
            let rules = crate::security::acl::rules(&self.prefix, auth)?;
            config
                .insert_json5("access_control", &rules.to_string())
                .map_err(|e| anyhow::anyhow!("zenoh access_control: {e}"))?;
        }
        Ok(())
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
}

impl Default for ClusterSettings {
    fn default() -> Self {
        Self {
            service_id: None,
            replicate_interval: 0.2,
            advertise_http: None,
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
    fn default() -> Self {
        let l = EngineLimits::default();
        Self {
            max_sessions: l.max_sessions,
            max_points: l.max_points,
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

/// `servo-server`: the adaptive visual-servoing controller service.
#[derive(Debug, Parser)]
#[command(version, about)]
pub struct Args {
    /// TOML settings file (see docs/protocol.md); flags and SERVO_* variables override it.
    #[arg(long, env = "SERVO_CONFIG")]
    pub config: Option<PathBuf>,
    /// HTTP address to listen on (port 0 picks one).
    #[arg(long, env = "SERVO_HTTP_LISTEN")]
    pub http_listen: Option<SocketAddr>,
    /// Turn the HTTP door off.
    #[arg(long)]
    pub no_http: bool,
    /// The operator's bearer token, then required on every /v1 route.
    #[arg(long, env = "SERVO_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// A bearer token that may only read (needs --token).
    #[arg(long, env = "SERVO_VIEWER_TOKEN", hide_env_values = true)]
    pub viewer_token: Option<String>,
    /// HTTPS: the certificate chain, PEM (with --tls-key; cargo feature `tls`).
    #[arg(long, env = "SERVO_TLS_CERT", requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// HTTPS: the private key, PEM.
    #[arg(long, env = "SERVO_TLS_KEY", requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
    /// The zenoh user this service logs in as where it connects and a login is asked for.
    #[arg(long, env = "SERVO_ZENOH_USER")]
    pub zenoh_user: Option<String>,
    /// Its zenoh password.
    #[arg(long, env = "SERVO_ZENOH_PASSWORD", hide_env_values = true)]
    pub zenoh_password: Option<String>,
    /// zenoh users who may log in here, a `user:password` line each; roles are in the
    /// settings file's [zenoh.auth].
    #[arg(long, env = "SERVO_ZENOH_USERS_FILE")]
    pub zenoh_users_file: Option<PathBuf>,
    /// Open a door beyond loopback with no authentication (refused otherwise).
    #[arg(long, env = "SERVO_ALLOW_UNAUTHENTICATED")]
    pub allow_unauthenticated: bool,
    /// Largest HTTP request body, bytes.
    #[arg(long, env = "SERVO_BODY_LIMIT")]
    pub body_limit: Option<usize>,
    /// Turn the zenoh door off.
    #[arg(long)]
    pub no_zenoh: bool,
    /// zenoh mode: peer or client.
    #[arg(long, env = "SERVO_ZENOH_MODE")]
    pub zenoh_mode: Option<String>,
    /// zenoh endpoint to listen on (repeatable), e.g. tcp/127.0.0.1:7447.
    #[arg(long, env = "SERVO_ZENOH_LISTEN", value_delimiter = ',')]
    pub zenoh_listen: Vec<String>,
    /// zenoh endpoint to connect to (repeatable).
    #[arg(long, env = "SERVO_ZENOH_CONNECT", value_delimiter = ',')]
    pub zenoh_connect: Vec<String>,
    /// A zenoh configuration file (JSON5 or YAML).
    #[arg(long, env = "SERVO_ZENOH_CONFIG")]
    pub zenoh_config: Option<PathBuf>,
    /// Enable zenoh multicast scouting.
    #[arg(long, env = "SERVO_MULTICAST_SCOUTING")]
    pub multicast_scouting: Option<bool>,
    /// Key prefix for every zenoh key.
    #[arg(long, env = "SERVO_PREFIX")]
    pub prefix: Option<String>,
    /// Twists with zenoh's express flag (default true; false batches under load, better
    /// for large fleets).
    #[arg(long, env = "SERVO_ZENOH_EXPRESS")]
    pub zenoh_express: Option<bool>,
    /// The session store (redb file).
    #[arg(long, env = "SERVO_STORE")]
    pub store: Option<PathBuf>,
    /// Keep sessions in memory only.
    #[arg(long)]
    pub no_store: bool,
    /// How often changed depth estimates are written to the store, s.
    #[arg(long, env = "SERVO_FLUSH_INTERVAL")]
    pub flush_interval: Option<f64>,
    /// The folder for recordings of sessions with `record = true`.
    #[arg(long, env = "SERVO_RECORDINGS")]
    pub recordings: Option<PathBuf>,
    /// This service's id among the services on one zenoh prefix (default: its zenoh id).
    #[arg(long, env = "SERVO_SERVICE_ID")]
    pub service_id: Option<String>,
    /// How often changed sessions are replicated to the other services, s.
    #[arg(long, env = "SERVO_REPLICATE_INTERVAL")]
    pub replicate_interval: Option<f64>,
    /// The URL of this service's HTTP door that other services give out.
    #[arg(long, env = "SERVO_ADVERTISE_HTTP")]
    pub advertise_http: Option<String>,
    #[arg(long, env = "SERVO_MAX_SESSIONS")]
    pub max_sessions: Option<usize>,
    #[arg(long, env = "SERVO_MAX_POINTS")]
    pub max_points: Option<usize>,
    /// Log as JSON lines instead of human-readable text.
    #[arg(long, env = "SERVO_LOG_JSON")]
    pub log_json: bool,
}

impl Args {
    /// The settings: defaults, the file, then the flags and variables.
    pub fn settings(&self) -> anyhow::Result<Settings> {
        use anyhow::Context;
        let mut s = match &self.config {
            Some(path) => {
                let text = std::fs::read_to_string(path)
                    .with_context(|| format!("reading {}", path.display()))?;
                toml::from_str(&text).with_context(|| format!("parsing {}", path.display()))?
            }
            None => Settings::default(),
        };
        if let Some(v) = self.http_listen {
            s.http.listen = v;
        }
        if self.no_http {
            s.http.enabled = false;
        }
        if let Some(v) = &self.token {
            s.http.token = Some(v.as_str().into());
        }
        if let Some(v) = &self.viewer_token {
            s.http.viewer_token = Some(v.as_str().into());
        }
        if let (Some(cert), Some(key)) = (&self.tls_cert, &self.tls_key) {
            s.http.tls = Some(TlsFiles {
                cert: cert.clone(),
                key: key.clone(),
            });
        }
        if let Some(v) = &self.zenoh_user {
            s.zenoh.auth.user = Some(v.clone());
        }
        if let Some(v) = &self.zenoh_password {
            s.zenoh.auth.password = Some(v.as_str().into());
        }
        if let Some(v) = &self.zenoh_users_file {
            s.zenoh.auth.users_file = Some(v.clone());
        }
        if self.allow_unauthenticated {
            s.security.allow_unauthenticated = true;
        }
        if let Some(v) = self.body_limit {
            s.http.body_limit = v;
        }
        if self.no_zenoh {
            s.zenoh.enabled = false;
        }
        if let Some(v) = &self.zenoh_mode {
            s.zenoh.mode = v.clone();
        }
        if !self.zenoh_listen.is_empty() {
            s.zenoh.listen = self.zenoh_listen.clone();
        }
        if !self.zenoh_connect.is_empty() {
            s.zenoh.connect = self.zenoh_connect.clone();
        }
        if let Some(v) = &self.zenoh_config {
            s.zenoh.config_file = Some(v.clone());
        }
        if let Some(v) = self.multicast_scouting {
            s.zenoh.multicast_scouting = v;
        }
        if let Some(v) = &self.prefix {
            s.zenoh.prefix = v.clone();
        }
        if let Some(v) = self.zenoh_express {
            s.zenoh.express = v;
        }
        if let Some(v) = &self.store {
            s.store.path = Some(v.clone());
        }
        if self.no_store {
            s.store.path = None;
        }
        if let Some(v) = self.flush_interval {
            s.store.flush_interval = v;
        }
        if let Some(v) = &self.recordings {
            s.store.recordings = Some(v.clone());
        }
        if let Some(v) = &self.service_id {
            s.cluster.service_id = Some(v.clone());
        }
        if let Some(v) = self.replicate_interval {
            s.cluster.replicate_interval = v;
        }
        if let Some(v) = &self.advertise_http {
            s.cluster.advertise_http = Some(v.clone());
        }
        if let Some(v) = self.max_sessions {
            s.limits.max_sessions = v;
        }
        if let Some(v) = self.max_points {
            s.limits.max_points = v;
        }
        Ok(s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn file_then_flags() {
        let dir = std::env::temp_dir().join(format!("servo-settings-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("s.toml");
        std::fs::write(
            &file,
            "[http]\nlisten = \"127.0.0.1:9000\"\n[zenoh]\nprefix = \"lab\"\nlisten = [\"tcp/127.0.0.1:7500\"]\n[store]\npath = \"x.redb\"\n",
        )
        .unwrap();
        let args = Args::parse_from([
            "servo-server",
            "--config",
            file.to_str().unwrap(),
            "--prefix",
            "lab2",
            "--no-store",
        ]);
        let s = args.settings().unwrap();
        assert_eq!(s.http.listen, SocketAddr::from(([127, 0, 0, 1], 9000)));
        assert_eq!(s.zenoh.prefix, "lab2");
        assert_eq!(s.zenoh.listen, vec!["tcp/127.0.0.1:7500".to_string()]);
        assert_eq!(s.store.path, None);
        assert!(toml::from_str::<Settings>("[http]\nlisten = 5\n").is_err());
        assert!(toml::from_str::<Settings>("[nonsense]\n").is_err());
        let _ = std::fs::remove_dir_all(dir);
    }

    #[test]
    fn the_documented_settings_file_is_the_default_and_express_can_be_turned_off() {
        let doc = include_str!("../../docs/protocol.md");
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
        assert!(defaults.zenoh.express);
        let args = Args::parse_from(["servo-server", "--zenoh-express", "false"]);
        assert!(!args.settings().unwrap().zenoh.express);
    }

    const WAIT: &str = "transport/link/tx/queue/congestion_control/drop/wait_before_drop";

    #[test]
    fn the_link_tuning_applies_unless_the_user_gives_a_zenoh_file() {
        let tuned = ZenohSettings::default().to_config().unwrap();
        assert_eq!(tuned.get_json(WAIT).unwrap(), "20000");
        let file = std::env::temp_dir().join(format!("servo-zenoh-{}.json5", std::process::id()));
        std::fs::write(&file, "{}").unwrap();
        let own = ZenohSettings {
            config_file: Some(file.clone()),
            ..ZenohSettings::default()
        }
        .to_config()
        .unwrap();
        let _ = std::fs::remove_file(&file);
        assert_eq!(
            own.get_json(WAIT).unwrap(),
            zenoh::Config::default().get_json(WAIT).unwrap()
        );
    }
}
