//! The command line of `servo-server` and what it changes in the settings: defaults, then
//! the TOML file, then environment variables, then flags.

use std::net::SocketAddr;
use std::path::PathBuf;

use clap::Parser;

use super::{Settings, TlsFiles};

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
    /// The etcd cluster that decides which service owns each session: its members'
    /// client URLs, comma-separated (`http://10.0.0.2:2379,http://10.0.0.3:2379`).
    #[arg(long, env = "SERVO_ETCD", value_delimiter = ',')]
    pub etcd: Vec<String>,
    /// The lease this service holds on etcd, whole seconds.
    #[arg(long, env = "SERVO_LEASE")]
    pub lease: Option<u64>,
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
        if !self.etcd.is_empty() {
            s.cluster.etcd = self.etcd.clone();
        }
        if let Some(v) = self.lease {
            s.cluster.lease = v;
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
}
