//! How the service joins zenoh: its settings as a zenoh configuration, built the way every
//! program of ours builds one (`proto::zenoh_config`, with its rule for the link tuning),
//! then the logins peers need and, from the roles of `[zenoh.auth]`, zenoh's access rules
//! (`crate::security::acl`).

use anyhow::Context;
use proto::zenoh_config::Join;

use crate::settings::ZenohSettings;

/// The zenoh configuration `settings` describe, checked.
pub fn config(settings: &ZenohSettings) -> anyhow::Result<zenoh::Config> {
    let auth = &settings.auth;
    let login = match (&auth.user, &auth.password) {
        (Some(user), Some(password)) => Some((user.as_str(), password.expose())),
        (None, None) => None,
        _ => anyhow::bail!("[zenoh.auth] needs both user and password, or neither"),
    };
    let mut config = Join {
        mode: &settings.mode,
        listen: given(&settings.listen),
        connect: given(&settings.connect),
        multicast_scouting: settings.multicast_scouting,
        file: settings.config_file.as_deref(),
        login,
    }
    .config()?;
    apply_rules(settings, &mut config)?;
    Ok(config)
}

/// Endpoints given, or `None` to keep the configuration file's.
fn given(endpoints: &[String]) -> Option<&[String]> {
    Some(endpoints).filter(|e| !e.is_empty())
}

/// The users who may log in here, and the rules of what each may do.
fn apply_rules(settings: &ZenohSettings, config: &mut zenoh::Config) -> anyhow::Result<()> {
    let auth = &settings.auth;
    if let Some(file) = &auth.users_file {
        // zenoh reads it at open; read here first so that a missing file is named.
        std::fs::metadata(file)
            .with_context(|| format!("[zenoh.auth] users_file {}", file.display()))?;
        let path = serde_json::to_string(&file.to_string_lossy())?;
        config
            .insert_json5("transport/auth/usrpwd/dictionary_file", &path)
            .map_err(|e| anyhow::anyhow!("zenoh config dictionary_file: {e}"))?;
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
    if !(logins && (auth.users_file.is_some() || auth.has_roles())) {
        return Ok(());
    }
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
    let rules = crate::security::acl::rules(&settings.prefix, auth)?;
    config
        .insert_json5("access_control", &rules.to_string())
        .map_err(|e| anyhow::anyhow!("zenoh access_control: {e}"))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::security::exposure;
    use crate::settings::Settings;

    const WAIT: &str = "transport/link/tx/queue/congestion_control/drop/wait_before_drop";

    #[test]
    fn the_service_tunes_the_links_unless_its_user_gives_a_zenoh_file() {
        let tuned = super::config(&ZenohSettings::default()).unwrap();
        assert_eq!(tuned.get_json(WAIT).unwrap(), "20000");
        let file = std::env::temp_dir().join(format!("servo-zenoh-{}.json5", std::process::id()));
        std::fs::write(&file, "{}").unwrap();
        let own = super::config(&ZenohSettings {
            config_file: Some(file.clone()),
            ..ZenohSettings::default()
        });
        let _ = std::fs::remove_file(&file);
        assert_eq!(
            own.unwrap().get_json(WAIT).unwrap(),
            zenoh::Config::default().get_json(WAIT).unwrap()
        );
        let half = ZenohSettings {
            auth: crate::settings::ZenohAuth {
                user: Some("svc".into()),
                ..Default::default()
            },
            ..ZenohSettings::default()
        };
        let refused = super::config(&half).unwrap_err().to_string();
        assert!(refused.contains("both user and password"), "{refused}");
    }

    #[test]
    fn a_door_beyond_loopback_needs_authentication_or_an_explicit_yes() {
        let defaults = Settings::default();
        let config = super::config(&defaults.zenoh).unwrap();
        exposure::check(&defaults, Some(&config)).expect("the defaults are loopback only");

        let mut wide_http = Settings::default();
        wide_http.http.listen = "0.0.0.0:8700".parse().unwrap();
        let why = exposure::check(&wide_http, None).unwrap_err().to_string();
        assert!(
            why.contains("0.0.0.0:8700") && why.contains("--token"),
            "{why}"
        );
        wide_http.http.token = Some("t".into());
        exposure::check(&wide_http, None).expect("a token guards it");

        let wide = ZenohSettings {
            listen: vec!["tcp/0.0.0.0:7447".into()],
            ..ZenohSettings::default()
        };
        let config = super::config(&wide).unwrap();
        let why = exposure::check(&defaults, Some(&config))
            .unwrap_err()
            .to_string();
        assert!(
            why.contains("tcp/0.0.0.0:7447") && why.contains("users_file"),
            "{why}"
        );
        let outward = ZenohSettings {
            connect: vec!["tcp/10.0.0.2:7447".into()],
            ..ZenohSettings::default()
        };
        let why = exposure::check(&defaults, Some(&super::config(&outward).unwrap())).unwrap_err();
        assert!(why.to_string().contains("connect to"), "{why}");

        let mut allowed = Settings::default();
        allowed.security.allow_unauthenticated = true;
        allowed.http.listen = "0.0.0.0:8700".parse().unwrap();
        exposure::check(&allowed, Some(&config)).expect("told explicitly");

        let mut viewer_only = Settings::default();
        viewer_only.http.viewer_token = Some("v".into());
        assert!(exposure::check(&viewer_only, None).is_err());
    }

    #[test]
    fn a_users_file_is_authentication() {
        let file = std::env::temp_dir().join(format!("servo-users-{}.txt", std::process::id()));
        std::fs::write(&file, "arm1:pw\n").unwrap();
        let mut zenoh = ZenohSettings {
            listen: vec!["tcp/0.0.0.0:7447".into()],
            ..ZenohSettings::default()
        };
        zenoh.auth.users_file = Some(file.clone());
        let config = super::config(&zenoh).unwrap();
        // A peer it connects to could not be told apart without a certificate.
        let mut outward = zenoh.clone();
        outward.connect = vec!["tcp/10.0.0.6:7447".into()];
        let why = super::config(&outward).unwrap_err().to_string();
        assert!(
            why.contains("tcp/10.0.0.6:7447") && why.contains("tls/"),
            "{why}"
        );
        outward.connect = vec!["tls/10.0.0.6:7447".into()];
        super::config(&outward).expect("over TLS it can");
        let _ = std::fs::remove_file(&file);
        exposure::check(&Settings::default(), Some(&config)).expect("peers must log in");
        assert_eq!(
            config
                .get_json("access_control/default_permission")
                .unwrap(),
            "\"deny\""
        );
    }
}
