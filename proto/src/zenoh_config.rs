//! How every program of the project joins zenoh (the service, the client library, the
//! benchmark): one configuration from a few settings, and one rule for the link tuning.
//! Cargo feature `zenoh`.
//!
//! The rule: without a configuration file of the user's, [`crate::keys::LINK_TUNING`] is
//! applied; with one, the file's link settings are kept as they are (copy the tuning into
//! it to keep it). The mode, the endpoints given, multicast scouting and the login always
//! override the file.

use std::path::Path;

use crate::keys::LINK_TUNING;

/// What a program says of how it joins zenoh.
#[derive(Debug, Clone, Copy)]
pub struct Join<'a> {
    /// `peer` or `client`.
    pub mode: &'a str,
    /// Endpoints to listen on; `None` keeps what the file (or zenoh's default) says.
    pub listen: Option<&'a [String]>,
    /// Endpoints to connect to; `None` keeps what the file (or zenoh's default) says.
    pub connect: Option<&'a [String]>,
    /// zenoh's multicast scouting.
    pub multicast_scouting: bool,
    /// A zenoh configuration file (JSON5 or YAML), applied first.
    pub file: Option<&'a Path>,
    /// The user name and password to log in with where a peer asks for them.
    pub login: Option<(&'a str, &'a str)>,
}

/// A setting zenoh refused, named.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("zenoh configuration: {0}")]
pub struct ZenohConfigError(pub String);

impl Join<'_> {
    /// The zenoh configuration these settings describe.
    pub fn config(&self) -> Result<zenoh::Config, ZenohConfigError> {
        let mut config = match self.file {
            Some(path) => zenoh::Config::from_file(path)
                .map_err(|e| ZenohConfigError(format!("reading {}: {e}", path.display())))?,
            None => zenoh::Config::default(),
        };
        let mut set = |key: &str, value: String| {
            config
                .insert_json5(key, &value)
                .map_err(|e| ZenohConfigError(format!("{key} = {value}: {e}")))
        };
        set("mode", json(self.mode))?;
        if let Some(listen) = self.listen {
            set("listen/endpoints", json(listen))?;
        }
        if let Some(connect) = self.connect {
            set("connect/endpoints", json(connect))?;
        }
        set(
            "scouting/multicast/enabled",
            self.multicast_scouting.to_string(),
        )?;
        if self.file.is_none() {
            for (key, value) in LINK_TUNING {
                set(key, value.to_string())?;
            }
        }
        if let Some((user, password)) = self.login {
            set("transport/auth/usrpwd/user", json(user))?;
            // Not in the error: it would carry the password.
            config
                .insert_json5("transport/auth/usrpwd/password", &json(password))
                .map_err(|_| ZenohConfigError("transport/auth/usrpwd/password".into()))?;
        }
        Ok(config)
    }
}

fn json<T: serde::Serialize + ?Sized>(value: &T) -> String {
    // Strings and lists of strings: serialising them cannot fail.
    serde_json::to_string(value).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    const WAIT: &str = "transport/link/tx/queue/congestion_control/drop/wait_before_drop";

    fn join() -> Join<'static> {
        Join {
            mode: "peer",
            listen: None,
            connect: None,
            multicast_scouting: false,
            file: None,
            login: None,
        }
    }

    #[test]
    fn the_link_tuning_applies_unless_the_user_gives_a_file() {
        let tuned = join().config().unwrap();
        assert_eq!(tuned.get_json(WAIT).unwrap(), "20000");
        let file = std::env::temp_dir().join(format!("servo-zenoh-{}.json5", std::process::id()));
        std::fs::write(&file, "{}").unwrap();
        let own = Join {
            file: Some(&file),
            ..join()
        }
        .config();
        let _ = std::fs::remove_file(&file);
        assert_eq!(
            own.unwrap().get_json(WAIT).unwrap(),
            zenoh::Config::default().get_json(WAIT).unwrap()
        );
    }

    #[test]
    fn what_is_given_is_set_and_what_is_not_is_kept() {
        let listen = vec!["tcp/127.0.0.1:7447".to_string()];
        let c = Join {
            listen: Some(&listen),
            connect: Some(&[]),
            login: Some(("robot", "pw")),
            ..join()
        }
        .config()
        .unwrap();
        assert_eq!(
            c.get_json("listen/endpoints").unwrap(),
            r#"["tcp/127.0.0.1:7447"]"#
        );
        assert_eq!(c.get_json("connect/endpoints").unwrap(), "[]");
        assert_eq!(
            c.get_json("transport/auth/usrpwd/user").unwrap(),
            "\"robot\""
        );
        let default = join().config().unwrap();
        assert_eq!(
            default.get_json("listen/endpoints").unwrap(),
            zenoh::Config::default()
                .get_json("listen/endpoints")
                .unwrap()
        );
        assert!(
            Join {
                mode: "nonsense",
                ..join()
            }
            .config()
            .is_err()
        );
    }
}
