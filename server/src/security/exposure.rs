//! Safe defaults: the service listens on loopback unless told otherwise, and refuses to open
//! a door beyond it with no authentication unless `allow_unauthenticated` says that the
//! network is trusted. Whoever reaches an open door can move the robots.

use std::net::IpAddr;

use crate::settings::Settings;

/// Why the settings expose a door without authentication, if they do.
pub fn check(settings: &Settings, zenoh: Option<&zenoh::Config>) -> anyhow::Result<()> {
    if settings.http.viewer_token.is_some() && settings.http.token.is_none() {
        anyhow::bail!(
            "[http] viewer_token without token: the operator's routes would be open to anyone; set token (--token) too"
        );
    }
    if settings.security.allow_unauthenticated {
        return Ok(());
    }
    let advice = "or set [security] allow_unauthenticated = true (--allow-unauthenticated) if every host that can reach it is trusted";
    let http = &settings.http;
    if http.enabled && !http.listen.ip().is_loopback() && http.token.is_none() {
        anyhow::bail!(
            "refusing to listen for HTTP on {} with no token: anyone who can reach it could create, step and delete sessions, and so move the robots. Set [http] token (--token), listen on 127.0.0.1, {advice}",
            http.listen
        );
    }
    if let Some(config) = zenoh {
        if logins_required(config) {
            return Ok(());
        }
        for (what, endpoint) in endpoints(config) {
            if !on_this_host(&endpoint) {
                anyhow::bail!(
                    "refusing to {what} zenoh endpoint {endpoint} with no authentication: any peer that reaches it could create, step and delete sessions, and put twists the robots would act on. Set [zenoh.auth] users_file and roles (docs/security.md), use loopback endpoints, {advice}"
                );
            }
        }
    }
    Ok(())
}

/// Whether zenoh asks each peer to log in: a users dictionary, or TLS client certificates.
fn logins_required(config: &zenoh::Config) -> bool {
    let set = |key: &str| {
        config
            .get_json(key)
            .is_ok_and(|v| v != "null" && v != "false")
    };
    set("transport/auth/usrpwd/dictionary_file") || set("transport/link/tls/enable_mtls")
}

/// The endpoints zenoh will listen on and connect to, as strings. A mode-dependent value
/// (`{"peer": [...], "router": [...]}`) gives all its lists.
pub(crate) fn endpoints(config: &zenoh::Config) -> Vec<(&'static str, String)> {
    let mut out = Vec::new();
    for (what, key) in [
        ("listen on", "listen/endpoints"),
        ("connect to", "connect/endpoints"),
    ] {
        let Ok(json) = config.get_json(key) else {
            continue;
        };
        let Ok(value) = serde_json::from_str::<serde_json::Value>(&json) else {
            continue;
        };
        let lists = match value {
            serde_json::Value::Object(modes) => modes.into_iter().map(|(_, v)| v).collect(),
            v => vec![v],
        };
        for list in lists {
            for e in list.as_array().into_iter().flatten() {
                if let Some(e) = e.as_str() {
                    out.push((what, e.to_string()));
                }
            }
        }
    }
    out
}

/// Whether a zenoh endpoint (`tcp/127.0.0.1:7447`, `unixsock-stream//tmp/z.sock`) can only
/// be reached from this host.
fn on_this_host(endpoint: &str) -> bool {
    let (protocol, rest) = endpoint.split_once('/').unwrap_or(("", endpoint));
    if protocol.starts_with("unix") {
        return true;
    }
    let address = rest.split(['#', '?']).next().unwrap_or(rest);
    let host = address
        .rsplit_once(':')
        .map_or(address, |(host, _port)| host);
    let host = host.trim_start_matches('[').trim_end_matches(']');
    host == "localhost" || host.parse::<IpAddr>().is_ok_and(|ip| ip.is_loopback())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn loopback_and_unix_sockets_stay_on_the_host() {
        for e in [
            "tcp/127.0.0.1:7447",
            "tcp/[::1]:7447",
            "tcp/localhost:7447",
            "tls/127.0.0.1:7447#iface=lo",
            "unixsock-stream//tmp/z.sock",
        ] {
            assert!(on_this_host(e), "{e}");
        }
        for e in [
            "tcp/0.0.0.0:7447",
            "tcp/[::]:7447",
            "tcp/192.168.1.10:7447",
            "tls/robots.lab:7447",
            "udp/10.0.0.1:7447",
        ] {
            assert!(!on_this_host(e), "{e}");
        }
    }
}
