//! The roles of `[zenoh.auth]` as zenoh's own access-control rules (its `access_control`
//! configuration), which zenoh applies to every message to and from each peer.
//!
//! Everything is denied unless a rule allows it, so a peer that logged in with no role
//! gets nothing through. A subject is a user name or, with TLS, a certificate's common
//! name: each role's names match either. Per role, on the prefix `P`:
//!
//! | role | may send the service | may receive |
//! | --- | --- | --- |
//! | service | everything | everything |
//! | operator | every query on `P/**`; puts on `P/sessions/*/{features,setpoint}` | replies; twists |
//! | viewer | queries on the list, `state` and `history` | their replies; twists |
//! | robot | puts on its sessions' `features`; its `P/robots/<id>` token | its sessions' twists |
//!
//! Nobody but a service may put on a twist key, so a twist that reaches a robot through
//! the service came from a service. Every role may subscribe to and see declarations and
//! liveliness tokens under `P`: they say which keys exist, not what they carry.

use proto::keys;
use serde_json::{Value, json};

use crate::settings::ZenohAuth;

const ALL_MESSAGES: [&str; 9] = [
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "reply",
    "declare_queryable",
    "liveliness_token",
    "liveliness_query",
    "declare_liveliness_subscriber",
];

struct Rules {
    rules: Vec<Value>,
    subjects: Vec<Value>,
    policies: Vec<Value>,
}

impl Rules {
    fn rule(&mut self, id: &str, flow: &str, messages: &[&str], keys: Vec<String>) -> String {
        let id = format!("{id}-{flow}-{}", self.rules.len());
        self.rules.push(json!({
            "id": id, "messages": messages, "flows": [flow],
            "permission": "allow", "key_exprs": keys,
        }));
        id
    }

    /// Gives `rules` to the users (or certificate names) `names`.
    fn grant(&mut self, role: &str, names: &[String], rules: Vec<String>) {
        if names.is_empty() {
            return;
        }
        let n = self.subjects.len();
        let (by_user, by_cert) = (format!("{role}-users-{n}"), format!("{role}-certs-{n}"));
        self.subjects
            .push(json!({"id": by_user, "usernames": names}));
        self.subjects
            .push(json!({"id": by_cert, "cert_common_names": names}));
        self.policies
            .push(json!({"rules": rules, "subjects": [by_user, by_cert]}));
    }
}

/// zenoh's `access_control` section for `auth`'s roles on `prefix`.
pub fn rules(prefix: &str, auth: &ZenohAuth) -> anyhow::Result<Value> {
    for name in auth
        .services
        .iter()
        .chain(&auth.operators)
        .chain(&auth.viewers)
        .chain(auth.robots.iter().map(|r| &r.user))
    {
        anyhow::ensure!(
            !name.is_empty() && !name.contains(':'),
            "[zenoh.auth]: {name:?} is not a user name"
        );
    }
    let mut r = Rules {
        rules: Vec::new(),
        subjects: Vec::new(),
        policies: Vec::new(),
    };
    let everything = format!("{prefix}/**");
    let twists = keys::twist(prefix, "*");
    let see = r.rule(
        "see",
        "egress",
        &[
            "declare_subscriber",
            "declare_queryable",
            "liveliness_token",
        ],
        vec![everything.clone()],
    );
    let watch_in = r.rule(
        "watch",
        "ingress",
        &[
            "declare_subscriber",
            "declare_liveliness_subscriber",
            "liveliness_query",
        ],
        vec![everything.clone()],
    );
    let watch_out = r.rule("watch", "egress", &["put"], vec![twists]);

    let mut services = auth.services.clone();
    services.extend(auth.user.iter().cloned());
    let s_in = r.rule("service", "ingress", &ALL_MESSAGES, vec!["**".into()]);
    let s_out = r.rule("service", "egress", &ALL_MESSAGES, vec!["**".into()]);
    r.grant("service", &services, vec![s_in, s_out]);

    let o_query = r.rule("operator", "ingress", &["query"], vec![everything.clone()]);
    let o_put = r.rule(
        "operator",
        "ingress",
        &["put"],
        vec![keys::features(prefix, "*"), keys::setpoint(prefix, "*")],
    );
    let o_reply = r.rule("operator", "egress", &["reply"], vec![everything.clone()]);
    let operator = vec![
        see.clone(),
        watch_in.clone(),
        watch_out.clone(),
        o_query,
        o_put,
        o_reply,
    ];
    r.grant("operator", &auth.operators, operator);

    let readable = vec![
        keys::sessions(prefix),
        keys::state(prefix, "*"),
        keys::session_query(prefix, "*", keys::SessionQuery::History),
    ];
    let v_query = r.rule("viewer", "ingress", &["query"], readable.clone());
    let v_reply = r.rule("viewer", "egress", &["reply"], readable);
    let viewer = vec![see.clone(), watch_in, watch_out, v_query, v_reply];
    r.grant("viewer", &auth.viewers, viewer);

    for robot in &auth.robots {
        anyhow::ensure!(
            !robot.sessions.is_empty(),
            "[zenoh.auth] robot {:?} has no sessions",
            robot.user
        );
        for id in &robot.sessions {
            anyhow::ensure!(
                keys::valid_session_id(id),
                "[zenoh.auth] robot {:?}: {id:?} is not a session id",
                robot.user
            );
        }
        let each = |f: fn(&str, &str) -> String| -> Vec<String> {
            robot.sessions.iter().map(|id| f(prefix, id)).collect()
        };
        let put = r.rule("robot", "ingress", &["put"], each(keys::features));
        let sub = r.rule(
            "robot",
            "ingress",
            &["declare_subscriber"],
            each(keys::twist),
        );
        let token = r.rule("robot", "ingress", &["liveliness_token"], each(keys::robot));
        let out = r.rule("robot", "egress", &["put"], each(keys::twist));
        r.grant(
            "robot",
            std::slice::from_ref(&robot.user),
            vec![see.clone(), put, sub, token, out],
        );
    }
    Ok(json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": r.rules,
        "subjects": r.subjects,
        "policies": r.policies,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::settings::RobotRole;

    fn auth() -> ZenohAuth {
        ZenohAuth {
            user: Some("servo".into()),
            users_file: Some("users.txt".into()),
            operators: vec!["ops".into()],
            viewers: vec!["screen".into()],
            robots: vec![RobotRole {
                user: "arm1".into(),
                sessions: vec!["arm1".into(), "arm1-b".into()],
            }],
            ..ZenohAuth::default()
        }
    }

    /// The keys that `name`'s policies allow for `message` in `flow`.
    fn allowed(acl: &Value, name: &str, flow: &str, message: &str) -> Vec<String> {
        let subjects: Vec<&str> = acl["subjects"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|s| {
                s["usernames"]
                    .as_array()
                    .is_some_and(|u| u.contains(&json!(name)))
            })
            .map(|s| s["id"].as_str().unwrap())
            .collect();
        let mut keys = Vec::new();
        for policy in acl["policies"].as_array().unwrap() {
            let applies = policy["subjects"]
                .as_array()
                .unwrap()
                .iter()
                .any(|s| subjects.contains(&s.as_str().unwrap()));
            if !applies {
                continue;
            }
            for id in policy["rules"].as_array().unwrap() {
                let rule = acl["rules"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .find(|r| &r["id"] == id)
                    .unwrap();
                if rule["flows"].as_array().unwrap().contains(&json!(flow))
                    && rule["messages"]
                        .as_array()
                        .unwrap()
                        .contains(&json!(message))
                {
                    keys.extend(
                        rule["key_exprs"]
                            .as_array()
                            .unwrap()
                            .iter()
                            .map(|k| k.as_str().unwrap().to_string()),
                    );
                }
            }
        }
        keys.sort();
        keys
    }

    #[test]
    fn zenoh_takes_the_rules() {
        let acl = rules("lab", &auth()).unwrap();
        let mut config = zenoh::Config::default();
        config
            .insert_json5("access_control", &acl.to_string())
            .expect("zenoh reads the rules");
    }

    #[test]
    fn each_role_gets_what_the_table_says_and_nobody_but_a_service_puts_twists() {
        let acl = rules("lab", &auth()).unwrap();
        assert_eq!(
            allowed(&acl, "arm1", "ingress", "put"),
            ["lab/sessions/arm1-b/features", "lab/sessions/arm1/features"]
        );
        assert_eq!(
            allowed(&acl, "arm1", "egress", "put"),
            ["lab/sessions/arm1-b/twist", "lab/sessions/arm1/twist"]
        );
        assert_eq!(
            allowed(&acl, "arm1", "ingress", "liveliness_token"),
            ["lab/robots/arm1", "lab/robots/arm1-b"]
        );
        assert!(allowed(&acl, "arm1", "ingress", "query").is_empty());
        assert_eq!(
            allowed(&acl, "screen", "ingress", "query"),
            [
                "lab/sessions",
                "lab/sessions/*/history",
                "lab/sessions/*/state"
            ]
        );
        assert!(allowed(&acl, "screen", "ingress", "put").is_empty());
        assert_eq!(
            allowed(&acl, "ops", "ingress", "put"),
            ["lab/sessions/*/features", "lab/sessions/*/setpoint"]
        );
        assert_eq!(allowed(&acl, "servo", "ingress", "put"), ["**"]);
        for name in ["arm1", "screen", "ops", "nobody"] {
            for put in allowed(&acl, name, "ingress", "put") {
                assert!(
                    !put.ends_with("/twist") && put != "**",
                    "{name} may put {put}"
                );
            }
        }
        assert!(allowed(&acl, "nobody", "egress", "declare_subscriber").is_empty());
        assert_eq!(acl["default_permission"], "deny");
    }

    #[test]
    fn bad_names_and_sessions_are_refused() {
        let mut a = auth();
        a.robots[0].sessions = vec!["arm/*".into()];
        assert!(
            rules("lab", &a)
                .unwrap_err()
                .to_string()
                .contains("session id")
        );
        let mut a = auth();
        a.robots[0].sessions.clear();
        assert!(rules("lab", &a).is_err());
        let mut a = auth();
        a.viewers = vec!["a:b".into()];
        assert!(rules("lab", &a).is_err());
    }
}
