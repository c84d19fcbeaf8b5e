//! The doors under authentication and access control, with the real `servo-server` on
//! loopback: over zenoh, a peer with no login, a wrong password or a login with no role
//! tries every key and queryable of the protocol and changes nothing; a robot drives its own
//! session only; a twist put by anyone but the service never reaches a robot as the
//! service's. Over HTTP, every route without a token, with a wrong one, a viewer's and the
//! operator's, in the clear and over TLS with certificates made here. And the service
//! refuses to open a door beyond loopback with no authentication.

use std::path::Path;
use std::time::Duration;

use proto::keys::{self, SessionQuery};
use proto::{ErrorCode, SessionConfig};
use servo_client::{Client, ClientError, Credentials, ZenohOptions};
use servo_e2e::*;
use zenoh::Wait;

const SERVICE: &str = "pc-1";
const OPERATOR_TOKEN: &str = "op-token-1";
const VIEWER_TOKEN: &str = "view-token-1";
/// A twist nobody but an intruder sends: its `seq`.
const FORGED_SEQ: u64 = 999_999;

/// Four points of a square seen from 0.5 m, shifted by `shift` m.
fn scene(shift: f64) -> Vec<[f64; 2]> {
    [(-0.05, -0.05), (0.05, -0.05), (0.05, 0.05), (-0.05, 0.05)]
        .iter()
        .map(|(x, y)| [800.0 * (x + shift) / 0.5 + 320.0, 800.0 * y / 0.5 + 240.0])
        .collect()
}

fn config(id: &str) -> SessionConfig {
    let mut c = SessionConfig::new(camera(), 4);
    c.id = Some(id.into());
    c.setpoint = Some(scene(0.0));
    c
}

fn measurement(seq: u64) -> proto::Measurement {
    proto::Measurement {
        seq,
        points: scene(0.02).into_iter().map(Some).collect(),
        depths: None,
        velocity: None,
        stamp_ns: None,
        depth_priors: None,
        tool_pose: None,
    }
}

/// A service whose zenoh door needs a login, with an operator, a viewer, two robots (each
/// with its session) and a user with no role; HTTP with an operator and a viewer token.
struct Secured {
    server: Server,
    _dir: std::path::PathBuf,
}

fn secured(name: &str, extra: &[&str]) -> Secured {
    let dir = temp_dir(name);
    let users = dir.join("zenoh-users.txt");
    std::fs::write(
        &users,
        "servo:svc-pw\nops:ops-pw\nscreen:screen-pw\narm-a:a-pw\narm-b:b-pw\nnobody:nobody-pw\n",
    )
    .unwrap();
    let settings = dir.join("servo.toml");
    std::fs::write(
        &settings,
        format!(
            r#"
[http]
token = "{OPERATOR_TOKEN}"
viewer_token = "{VIEWER_TOKEN}"

[zenoh.auth]
user = "servo"
password = "svc-pw"
users_file = "{}"
operators = ["ops"]
viewers = ["screen"]
robots = [{{ user = "arm-a", sessions = ["a"] }}, {{ user = "arm-b", sessions = ["b"] }}]
"#,
            users.display()
        ),
    )
    .unwrap();
    let mut args = vec![
        "--config",
        settings.to_str().unwrap(),
        "--service-id",
        SERVICE,
    ];
    args.extend_from_slice(extra);
    let server = server_with(free_port(), free_port(), None, &args);
    Secured { server, _dir: dir }
}

fn options(endpoint: &str, login: Option<(&str, &str)>, mode: &str) -> ZenohOptions {
    let mut o = ZenohOptions::connect(endpoint);
    o.mode = mode.into();
    o.credentials = login.map(|(user, password)| Credentials {
        user: user.into(),
        password: password.into(),
    });
    o
}

fn operator_http(base: &str) -> Client {
    Client::http(base, Some(OPERATOR_TOKEN.into())).unwrap()
}

/// What the operator sees of session `id`: steps, rejected, set-point, history length.
async fn fingerprint(http: &Client, id: &str) -> (u64, u64, Option<Vec<[f64; 2]>>, usize) {
    let info = http
        .state(id)
        .await
        .expect("the operator reads the session");
    let history = http.history(id, 1000).await.expect("and its history");
    (
        info.steps,
        info.rejected,
        info.config.setpoint,
        history.steps.len(),
    )
}

async fn sessions(http: &Client) -> Vec<String> {
    let mut ids: Vec<String> = http
        .list()
        .await
        .expect("the operator lists")
        .sessions
        .into_iter()
        .map(|s| s.id)
        .collect();
    ids.sort();
    ids
}

/// How many answers a `get` on `key` (with `payload`) gets within a second that are not
/// errors.
async fn answered(z: &zenoh::Session, key: &str, payload: Option<Vec<u8>>) -> usize {
    let mut get = z.get(key).timeout(Duration::from_secs(1));
    if let Some(p) = payload {
        get = get.payload(p);
    }
    let Ok(replies) = get.await else {
        return 0;
    };
    let mut ok = 0;
    let end = tokio::time::Instant::now() + Duration::from_secs(2);
    while let Ok(Ok(reply)) = tokio::time::timeout_at(end, replies.recv_async()).await {
        ok += usize::from(reply.result().is_ok());
    }
    ok
}

fn json<T: serde::Serialize>(v: &T) -> Vec<u8> {
    serde_json::to_vec(v).unwrap()
}

/// Every key and queryable of the protocol, tried on session `target` by `z` as raw zenoh
/// (create, reconfigure, set-point, state, config, history, delete, reset, list; puts of
/// measurements, a set-point and a twist; a robot's token): how many queries were answered.
async fn try_everything(z: &zenoh::Session, target: &str) -> usize {
    let p = keys::DEFAULT_PREFIX;
    let setpoint = proto::Setpoint::points(scene(0.3));
    let mut queries = vec![
        (keys::config(p, "intruder"), Some(json(&config("intruder")))),
        (keys::config(p, target), Some(json(&config(target)))),
        (keys::setpoint(p, target), Some(json(&setpoint))),
        (keys::sessions(p), None),
    ];
    for q in SessionQuery::ALL {
        queries.push((keys::session_query(p, target, q), None));
    }
    let answers = futures_util::future::join_all(
        queries
            .into_iter()
            .map(|(key, payload)| async move { answered(z, &key, payload).await }),
    )
    .await;
    for seq in 1..=3 {
        let _ = z
            .put(keys::features(p, target), json(&measurement(seq)))
            .await;
    }
    let _ = z.put(keys::setpoint(p, target), json(&setpoint)).await;
    forge_twist(z, target);
    let token = z.liveliness().declare_token(keys::robot(p, "b")).await;
    tokio::time::sleep(Duration::from_millis(300)).await;
    drop(token);
    answers.into_iter().sum()
}

/// A result for `target` that would move the arm, with a `seq` no robot sent.
fn forged(target: &str) -> proto::StepResult {
    let mut forged = proto::StepResult::rejected(
        target,
        Some(FORGED_SEQ),
        proto::ErrorDetail::new(ErrorCode::Internal, "forged"),
    );
    forged.status = proto::StepStatus::Tracking;
    forged.error = None;
    forged.twist.linear = [0.1, 0.0, 0.0];
    forged
}

/// Puts on `target`'s twist key a result that claims to be the service's and would move
/// the arm.
fn forge_twist(z: &zenoh::Session, target: &str) {
    let _ = z
        .put(
            keys::twist(keys::DEFAULT_PREFIX, target),
            json(&forged(target)),
        )
        .attachment(proto::twist_attachment::encode(SERVICE, u64::MAX))
        .wait();
}

/// Every result a stream yields within `within`.
async fn drain(stream: &mut servo_client::TwistStream, within: Duration) -> Vec<proto::StepResult> {
    let mut out = Vec::new();
    let end = tokio::time::Instant::now() + within;
    while let Ok(Some(r)) = tokio::time::timeout_at(end, stream.next()).await {
        out.push(r);
    }
    out
}

/// The robot tokens the service knows, as an operator asks for them.
async fn robot_tokens(z: &zenoh::Session) -> Vec<String> {
    let mut out = Vec::new();
    let Ok(replies) = z
        .liveliness()
        .get(keys::any_robot(keys::DEFAULT_PREFIX))
        .timeout(Duration::from_secs(1))
        .await
    else {
        return out;
    };
    while let Ok(r) = replies.recv_async().await {
        if let Ok(s) = r.result() {
            out.push(s.key_expr().to_string());
        }
    }
    out.sort();
    out
}

#[tokio::test(flavor = "multi_thread")]
async fn over_zenoh_nobody_without_a_role_gets_anything_through_and_a_robot_only_its_own() {
    let s = secured("sec-zenoh", &[]);
    let (base, endpoint) = (s.server.http.clone(), s.server.zenoh.clone());
    let http = operator_http(&base);
    for id in ["a", "b"] {
        http.create(&config(id))
            .await
            .expect("the operator creates");
    }

    // Robot A, a client of the service, steps its session and watches its twists.
    let robot_a = Client::zenoh(&options(&endpoint, Some(("arm-a", "a-pw")), "client"))
        .await
        .expect("robot A logs in");
    let _token_a = robot_a
        .zenoh_transport()
        .unwrap()
        .declare_robot("a")
        .unwrap();
    let mut twists_a = robot_a.subscribe("a").await.unwrap();
    let first = robot_a
        .step("a", &measurement(1), Duration::from_secs(5))
        .await
        .expect("robot A steps its own session");
    assert_ne!(first.twist, proto::Twist::ZERO, "{first:?}");
    let before_a = fingerprint(&http, "a").await;
    let before_b = fingerprint(&http, "b").await;
    assert_eq!(before_a.0, 1);

    // Intruders: no login, a wrong password, a login with no role. Each tries everything
    // on both sessions.
    let intruders = [
        ("no login", None),
        ("a wrong password", Some(("arm-a", "not-a-pw"))),
        ("no role", Some(("nobody", "nobody-pw"))),
    ];
    for (who, login) in intruders {
        let intruder = Client::zenoh(&options(&endpoint, login, "peer"))
            .await
            .expect("a peer opens, connected or not");
        let z = intruder.zenoh_transport().unwrap().session();
        for target in ["a", "b"] {
            let answers = try_everything(z, target).await;
            assert_eq!(answers, 0, "{who}: a query on {target} was answered");
        }
        intruder.close().await;
    }

    // Robot A on robot B's session: nothing goes through either.
    let za = robot_a.zenoh_transport().unwrap().session();
    assert_eq!(try_everything(za, "b").await, 0);
    let on_b = robot_a
        .step("b", &measurement(7), Duration::from_secs(1))
        .await;
    assert!(matches!(on_b, Err(ClientError::Timeout(_))), "{on_b:?}");
    for refused in [
        robot_a.state("a").await.err(),
        robot_a.reset("a").await.err(),
        robot_a.create(&config("a2")).await.err(),
    ] {
        assert!(refused.is_some(), "a robot may only step");
    }

    // Nothing changed: the sessions, their steps, set-points and histories.
    assert_eq!(sessions(&http).await, ["a", "b"]);
    assert_eq!(fingerprint(&http, "a").await, before_a);
    assert_eq!(fingerprint(&http, "b").await, before_b);

    // Robot B drives b; neither robot ever took a forged twist for the service's.
    let robot_b = Client::zenoh(&options(&endpoint, Some(("arm-b", "b-pw")), "client"))
        .await
        .unwrap();
    let mut twists_b = robot_b.subscribe("b").await.unwrap();
    robot_b
        .step("b", &measurement(1), Duration::from_secs(5))
        .await
        .expect("robot B steps its own session");
    forge_twist(za, "b");
    let second = robot_a
        .step("a", &measurement(2), Duration::from_secs(5))
        .await
        .expect("robot A still steps");
    assert_eq!(second.seq, Some(2));
    let seen_a = drain(&mut twists_a, Duration::from_millis(500)).await;
    let seen_b = drain(&mut twists_b, Duration::from_millis(500)).await;
    assert_eq!(
        seen_a.iter().map(|r| r.seq).collect::<Vec<_>>(),
        [Some(1), Some(2)],
        "robot A hears its own two twists and nothing else"
    );
    assert_eq!(seen_b.iter().map(|r| r.seq).collect::<Vec<_>>(), [Some(1)]);
    for robot in [&robot_a, &robot_b] {
        assert_eq!(
            robot.zenoh_transport().unwrap().refused_twists(),
            0,
            "no forged twist even reached a robot"
        );
    }

    // Liveliness: the operator sees robot A's token, and not the intruders' for b.
    let ops = Client::zenoh(&options(&endpoint, Some(("ops", "ops-pw")), "client"))
        .await
        .unwrap();
    assert_eq!(
        robot_tokens(ops.zenoh_transport().unwrap().session()).await,
        ["servo/robots/a"]
    );

    // What was refused is counted, and the log names no password.
    let failures = metric(&base, "servo_auth_failures_total{door=\"zenoh\"}").await;
    assert!(failures.is_some_and(|n| n >= 2.0), "{failures:?}");
    let denied = metric(&base, "servo_denied_total{door=\"zenoh\"}").await;
    assert!(denied.is_some_and(|n| n >= 10.0), "{denied:?}");
    let logged = eventually(Duration::from_secs(3), async || {
        s.server.log().contains("zenoh refused")
    })
    .await;
    let output = s.server.log();
    assert!(logged, "{output}");
    for secret in ["svc-pw", "a-pw", "not-a-pw", "nobody-pw", OPERATOR_TOKEN] {
        assert!(!output.contains(secret), "{secret} in the log: {output}");
    }
}

/// One raw HTTP/1.1 request: the status, and the body unless it is a stream.
async fn raw(base: &str, method: &str, path: &str, token: Option<&str>, body: &str) -> u16 {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let addr = base.trim_start_matches("http://");
    let mut stream = tokio::net::TcpStream::connect(addr).await.expect("connect");
    let auth = token.map_or(String::new(), |t| format!("Authorization: Bearer {t}\r\n"));
    let request = format!(
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\nContent-Type: application/json\r\n{auth}Content-Length: {}\r\n\r\n{body}",
        body.len()
    );
    stream.write_all(request.as_bytes()).await.expect("write");
    // The status line is all that is needed, and an event stream never ends.
    let mut head = vec![0u8; 12];
    tokio::time::timeout(Duration::from_secs(5), stream.read_exact(&mut head))
        .await
        .expect("an answer in time")
        .expect("a status line");
    String::from_utf8_lossy(&head[9..12])
        .parse()
        .expect("a status")
}

/// Every `/v1` route: method, path, body, and whether it only reads.
fn routes(seq: u64) -> Vec<(&'static str, String, String, bool)> {
    let body = |v: &dyn Fn() -> Vec<u8>| String::from_utf8(v()).unwrap();
    vec![
        ("GET", "/v1/sessions".into(), String::new(), true),
        ("GET", "/v1/sessions/a".into(), String::new(), true),
        (
            "GET",
            "/v1/sessions/a/history?last=5".into(),
            String::new(),
            true,
        ),
        ("GET", "/v1/sessions/a/events".into(), String::new(), true),
        ("GET", "/v1/events".into(), String::new(), true),
        ("GET", "/v1/openapi.json".into(), String::new(), true),
        ("GET", "/v1/access".into(), String::new(), true),
        (
            "POST",
            "/v1/sessions".into(),
            body(&|| json(&config("h1"))),
            false,
        ),
        (
            "PUT",
            "/v1/sessions/h2".into(),
            body(&|| json(&config("h2"))),
            false,
        ),
        (
            "PUT",
            "/v1/sessions/a/setpoint".into(),
            body(&|| json(&proto::Setpoint::points(scene(0.01)))),
            false,
        ),
        (
            "POST",
            "/v1/sessions/a/measurements".into(),
            body(&|| json(&measurement(seq))),
            false,
        ),
        ("POST", "/v1/sessions/a/reset".into(), String::new(), false),
        ("DELETE", "/v1/sessions/h1".into(), String::new(), false),
    ]
}

#[tokio::test(flavor = "multi_thread")]
async fn over_http_each_route_answers_each_token_as_its_role_allows() {
    let s = secured("sec-http", &[]);
    let base = s.server.http.clone();
    let http = operator_http(&base);
    for id in ["a", "b"] {
        http.create(&config(id)).await.unwrap();
    }
    let before = fingerprint(&http, "a").await;
    let n = routes(0).len() as f64;
    let writes = routes(0).iter().filter(|r| !r.3).count() as f64;

    for (who, token) in [("no token", None), ("a wrong token", Some("op-token-2"))] {
        for (method, path, body, _) in routes(1) {
            let status = raw(&base, method, &path, token, &body).await;
            assert_eq!(status, 401, "{who}: {method} {path}");
        }
    }
    for (i, (method, path, body, reads)) in routes(1).into_iter().enumerate() {
        let status = raw(&base, method, &path, Some(VIEWER_TOKEN), &body).await;
        let expected = if reads { 200 } else { 403 };
        assert_eq!(status, expected, "viewer: {i} {method} {path}");
    }
    assert_eq!(
        sessions(&http).await,
        ["a", "b"],
        "nothing was created or deleted"
    );
    assert_eq!(fingerprint(&http, "a").await, before, "nor changed");

    for (method, path, body, _) in routes(1) {
        let status = raw(&base, method, &path, Some(OPERATOR_TOKEN), &body).await;
        assert!(
            (200..300).contains(&status),
            "operator: {method} {path}: {status}"
        );
    }
    assert_eq!(sessions(&http).await, ["a", "b", "h2"]);
    let after = fingerprint(&http, "a").await;
    assert_eq!(after.0, 1, "the operator's measurement is the one step");
    assert_eq!(after.2, Some(scene(0.01)), "and its set-point the one set");

    assert_eq!(
        metric(&base, "servo_auth_failures_total{door=\"http\"}").await,
        Some(2.0 * n)
    );
    assert_eq!(
        metric(&base, "servo_denied_total{door=\"http\"}").await,
        Some(writes)
    );
    let log = s.server.log();
    assert!(log.contains("HTTP request refused"), "{log}");
    for secret in [OPERATOR_TOKEN, VIEWER_TOKEN, "op-token-2"] {
        assert!(!log.contains(secret), "{secret} in the log: {log}");
    }
}

/// A certificate authority, and a certificate it signed for 127.0.0.1 and localhost: the
/// files `ca.pem`, `cert.pem`, `cert-key.pem` in `dir`; and a second authority's, `other.pem`.
fn certificates(dir: &Path) {
    let ca = authority(dir, "ca");
    leaf(dir, "cert", "servo", &["127.0.0.1", "localhost"], &ca);
    authority(dir, "other");
}

#[tokio::test(flavor = "multi_thread")]
async fn over_tls_the_tokens_hold_and_a_client_trusts_only_its_authority() {
    let dir = temp_dir("sec-tls");
    certificates(&dir);
    let (cert, key) = (dir.join("cert.pem"), dir.join("cert-key.pem"));
    let server = server_with(
        free_port(),
        free_port(),
        None,
        &[
            "--token",
            OPERATOR_TOKEN,
            "--viewer-token",
            VIEWER_TOKEN,
            "--tls-cert",
            cert.to_str().unwrap(),
            "--tls-key",
            key.to_str().unwrap(),
        ],
    );
    let base = server.http.replace("http://", "https://");
    let ca = dir.join("ca.pem");
    let client =
        |token: Option<&str>| Client::https(&base, token.map(str::to_string), Some(&ca)).unwrap();

    let operator = client(Some(OPERATOR_TOKEN));
    operator
        .create(&config("a"))
        .await
        .expect("the operator creates over TLS");
    let stepped = operator
        .step("a", &measurement(1), Duration::from_secs(5))
        .await
        .expect("and steps");
    assert_eq!(stepped.seq, Some(1));
    let viewer = client(Some(VIEWER_TOKEN));
    assert_eq!(viewer.state("a").await.unwrap().steps, 1, "a viewer reads");
    let mut events = viewer.events("a").await.expect("a viewer streams");
    operator
        .step("a", &measurement(2), Duration::from_secs(5))
        .await
        .unwrap();
    let event = tokio::time::timeout(Duration::from_secs(5), events.next())
        .await
        .expect("an event in time");
    assert!(matches!(event, Ok(Some(_))), "{event:?}");
    for refused in [
        viewer.reset("a").await.err(),
        viewer.delete("a").await.err(),
        viewer.create(&config("v")).await.err(),
    ] {
        assert!(
            matches!(
                refused,
                Some(ClientError::Rejected {
                    code: ErrorCode::Forbidden,
                    ..
                })
            ),
            "{refused:?}"
        );
    }
    for token in [None, Some("op-token-2")] {
        let refused = client(token).state("a").await.err();
        assert!(
            matches!(
                refused,
                Some(ClientError::Rejected {
                    code: ErrorCode::Unauthorized,
                    ..
                })
            ),
            "{refused:?}"
        );
    }
    assert_eq!(
        operator.state("a").await.unwrap().steps,
        2,
        "nothing refused changed it"
    );

    // Another authority's client does not trust the service, and plain HTTP gets nowhere.
    let stranger = Client::https(
        &base,
        Some(OPERATOR_TOKEN.into()),
        Some(&dir.join("other.pem")),
    )
    .unwrap();
    let refused = stranger.state("a").await.err();
    assert!(
        matches!(refused, Some(ClientError::Unreachable(_))),
        "{refused:?}"
    );
    let plain = Client::http(&server.http, Some(OPERATOR_TOKEN.into())).unwrap();
    assert!(
        plain.state("a").await.is_err(),
        "plain HTTP on the TLS port"
    );
    assert!(
        Client::http(&base, None).is_err() || Client::https(&base, None, None).is_err(),
        "https:// without an authority is refused up front"
    );
}

#[test]
fn beyond_loopback_the_service_refuses_to_start_without_authentication() {
    let port = free_port().to_string();
    let listen = format!("0.0.0.0:{port}");
    let run = |extra: &[&str]| {
        let mut cmd = std::process::Command::new(binary("servo-server"));
        cmd.args([
            "--no-store",
            "--zenoh-listen",
            &format!("tcp/127.0.0.1:{}", free_port()),
        ])
        .args(extra)
        .env("RUST_LOG", "error");
        cmd
    };
    let out = run(&["--http-listen", &listen]).output().unwrap();
    let why = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        why.contains("refusing to listen for HTTP on 0.0.0.0") && why.contains("--token"),
        "{why}"
    );

    let out = run(&["--no-http", "--zenoh-listen", "tcp/0.0.0.0:7447"])
        .output()
        .unwrap();
    let why = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        why.contains("tcp/0.0.0.0:7447") && why.contains("users_file"),
        "{why}"
    );

    // Told explicitly, it starts (on loopback here, so the test opens nothing wider).
    let (child, _) = servo_testkit::spawn_until_ready(
        run(&[
            "--http-listen",
            &format!("127.0.0.1:{port}"),
            "--allow-unauthenticated",
        ])
        .arg("--token")
        .arg("t"),
        "servo-server ready",
        Duration::from_secs(30),
    );
    drop(Process { child });
}

#[tokio::test(flavor = "multi_thread")]
async fn without_access_control_the_client_still_refuses_twists_no_trusted_service_sent() {
    // A service with no authentication: anyone can put on a twist key, and the client
    // library is the last line.
    let server = server_with(free_port(), free_port(), None, &["--service-id", SERVICE]);
    let mut trusting = options(&server.zenoh, None, "client");
    trusting.services = vec![SERVICE.into()];
    let robot = Client::zenoh(&trusting).await.unwrap();
    robot.create(&config("a")).await.unwrap();
    let mut twists = robot.subscribe("a").await.unwrap();
    let intruder = Client::zenoh(&options(&server.zenoh, None, "client"))
        .await
        .unwrap();
    let z = intruder.zenoh_transport().unwrap().session();
    let forged = forged("a");
    let key = keys::twist(keys::DEFAULT_PREFIX, "a");
    // No sender, a sender that is no service id, the trusted service's id without an epoch
    // (as services before the epoch sent it), and a service this robot does not trust.
    z.put(&key, json(&forged)).await.unwrap();
    for attachment in [
        proto::twist_attachment::encode("pc 1", 1),
        SERVICE.as_bytes().to_vec(),
        proto::twist_attachment::encode("pc-2", 1),
    ] {
        z.put(&key, json(&forged))
            .attachment(attachment)
            .await
            .unwrap();
    }
    let real = robot
        .step("a", &measurement(1), Duration::from_secs(5))
        .await
        .expect("the service's twist counts");
    assert_eq!(real.seq, Some(1));
    let seen = drain(&mut twists, Duration::from_millis(500)).await;
    assert_eq!(seen.iter().map(|r| r.seq).collect::<Vec<_>>(), [Some(1)]);
    assert_eq!(
        robot.zenoh_transport().unwrap().refused_twists(),
        4,
        "each forged twist reached the robot here, and was refused"
    );
}

/// Whom a robot obeys when two services answer its session: the one with the higher
/// ownership epoch. Here the real service serves the session at epoch 0, and a twist of
/// another service at epoch 1 (one that took the session over) reaches the robot: from
/// then on the robot drops the real service's twists, counts them, and a step waits in vain.
#[tokio::test(flavor = "multi_thread")]
async fn a_robot_obeys_the_highest_ownership_epoch_only() {
    let server = server_with(free_port(), free_port(), None, &["--service-id", SERVICE]);
    let robot = Client::zenoh(&options(&server.zenoh, None, "client"))
        .await
        .unwrap();
    robot.create(&config("e")).await.unwrap();
    let mut twists = robot.subscribe("e").await.unwrap();
    let first = robot
        .step("e", &measurement(1), Duration::from_secs(5))
        .await
        .expect("epoch 0 is the highest yet");
    assert_eq!(first.seq, Some(1));
    let heir = Client::zenoh(&options(&server.zenoh, None, "client"))
        .await
        .unwrap();
    let mut taken = forged("e");
    taken.seq = Some(2);
    heir.zenoh_transport()
        .unwrap()
        .session()
        .put(keys::twist(keys::DEFAULT_PREFIX, "e"), json(&taken))
        .attachment(proto::twist_attachment::encode("pc-2", 1))
        .await
        .unwrap();
    // Once the heir's twist has reached the robot (it comes over another zenoh session,
    // so it is waited for), the old owner's next twist is stale.
    let seen = drain_until(&mut twists, Some(2), Duration::from_secs(5)).await;
    assert_eq!(
        seen.iter().map(|r| r.seq).collect::<Vec<_>>(),
        [Some(1), Some(2)],
        "the epoch-0 twist before the takeover, the heir's after"
    );
    let transport = robot.zenoh_transport().unwrap();
    let stale = robot
        .step("e", &measurement(3), Duration::from_millis(500))
        .await;
    assert!(matches!(stale, Err(ClientError::Timeout(_))), "{stale:?}");
    assert_eq!(
        transport.stale_twists(),
        1,
        "the old owner's twist, dropped"
    );
    assert_eq!(transport.refused_twists(), 0, "both senders are services");
    assert!(
        drain(&mut twists, Duration::from_millis(300))
            .await
            .is_empty()
    );
}

/// What a stream yields until a result of `seq`, or `within` passes.
async fn drain_until(
    stream: &mut servo_client::TwistStream,
    seq: Option<u64>,
    within: Duration,
) -> Vec<proto::StepResult> {
    let mut out = Vec::new();
    let end = tokio::time::Instant::now() + within;
    while let Ok(Some(r)) = tokio::time::timeout_at(end, stream.next()).await {
        let last = r.seq == seq;
        out.push(r);
        if last {
            break;
        }
    }
    out
}

/// A certificate for `cn` (and, for a listener, its addresses), signed by `ca`: the files
/// `<name>.pem` and `<name>-key.pem` in `dir`.
fn leaf(
    dir: &Path,
    name: &str,
    cn: &str,
    sans: &[&str],
    ca: &(rcgen::CertificateParams, rcgen::KeyPair),
) {
    let key = rcgen::KeyPair::generate().unwrap();
    let mut params =
        rcgen::CertificateParams::new(sans.iter().map(|s| s.to_string()).collect::<Vec<_>>())
            .unwrap();
    params
        .distinguished_name
        .push(rcgen::DnType::CommonName, cn);
    let cert = params
        .signed_by(&key, &rcgen::Issuer::from_params(&ca.0, &ca.1))
        .unwrap();
    std::fs::write(dir.join(format!("{name}.pem")), cert.pem()).unwrap();
    std::fs::write(dir.join(format!("{name}-key.pem")), key.serialize_pem()).unwrap();
}

fn authority(dir: &Path, name: &str) -> (rcgen::CertificateParams, rcgen::KeyPair) {
    let key = rcgen::KeyPair::generate().unwrap();
    let mut params = rcgen::CertificateParams::new(Vec::<String>::new()).unwrap();
    params.is_ca = rcgen::IsCa::Ca(rcgen::BasicConstraints::Unconstrained);
    params
        .distinguished_name
        .push(rcgen::DnType::CommonName, name);
    let cert = params.self_signed(&key).unwrap();
    std::fs::write(dir.join(format!("{name}.pem")), cert.pem()).unwrap();
    (params, key)
}

/// A zenoh configuration file for a TLS peer that trusts `ca` and shows certificate `name`
/// on the links it opens and, for a service, on those it accepts.
fn tls_config(dir: &Path, ca: &str, name: &str, service: bool) -> std::path::PathBuf {
    let p = |f: String| dir.join(f).display().to_string();
    let (cert, key) = (p(format!("{name}.pem")), p(format!("{name}-key.pem")));
    let listen = match service {
        true => format!("listen_certificate: {cert:?}, listen_private_key: {key:?},"),
        false => String::new(),
    };
    let file = dir.join(format!("{name}-zenoh.json5"));
    std::fs::write(
        &file,
        format!(
            r#"{{ transport: {{ link: {{ tls: {{ root_ca_certificate: {:?}, enable_mtls: true, {listen}
               connect_certificate: {cert:?}, connect_private_key: {key:?} }} }} }} }}"#,
            p(format!("{ca}.pem"))
        ),
    )
    .unwrap();
    file
}

/// A measurement stepped by `robot` on `id`: the first one or two may be lost while zenoh
/// tells the new peer where measurements go, as at a robot's 12.5 Hz the next would follow.
async fn first_step(robot: &Client, id: &str) -> Result<proto::StepResult, ClientError> {
    let mut last = Err(ClientError::Timeout(Duration::ZERO));
    for seq in 1..=5 {
        last = robot
            .step(id, &measurement(seq), Duration::from_secs(2))
            .await;
        if !matches!(last, Err(ClientError::Timeout(_))) {
            break;
        }
    }
    last
}

#[tokio::test(flavor = "multi_thread")]
async fn over_zenoh_tls_a_certificate_is_the_login_and_its_name_the_role() {
    let dir = temp_dir("sec-mtls");
    let ca = authority(&dir, "ca");
    let stranger_ca = authority(&dir, "stranger-ca");
    leaf(&dir, "service", "servo", &["127.0.0.1", "localhost"], &ca);
    leaf(&dir, "ops", "ops", &[], &ca);
    leaf(&dir, "arm-a", "arm-a", &[], &ca);
    leaf(&dir, "forger", "arm-b", &[], &stranger_ca);
    let settings = dir.join("servo.toml");
    std::fs::write(
        &settings,
        "[zenoh.auth]\noperators = [\"ops\"]\nrobots = [{ user = \"arm-a\", sessions = [\"a\"] }, { user = \"arm-b\", sessions = [\"b\"] }]\n",
    )
    .unwrap();
    let port = free_port();
    let endpoint = format!("tls/127.0.0.1:{port}");
    let mut cmd = std::process::Command::new(binary("servo-server"));
    cmd.arg("--config")
        .arg(&settings)
        .arg("--zenoh-config")
        .arg(tls_config(&dir, "ca", "service", true))
        .args(["--zenoh-listen", &endpoint, "--no-store", "--no-http"])
        .env("RUST_LOG", "warn");
    let (child, _) =
        servo_testkit::spawn_until_ready(&mut cmd, "servo-server ready", Duration::from_secs(30));
    let _server = Process { child };
    let with_cert = |name: &str, ca: &str| {
        let mut o = options(&endpoint, None, "client");
        o.config_file = Some(tls_config(&dir, ca, name, false));
        o
    };

    let ops = Client::zenoh(&with_cert("ops", "ca"))
        .await
        .expect("the operator's certificate");
    for id in ["a", "b"] {
        ops.create(&config(id)).await.expect("the operator creates");
    }
    let robot = Client::zenoh(&with_cert("arm-a", "ca"))
        .await
        .expect("robot A's certificate");
    let stepped = first_step(&robot, "a")
        .await
        .expect("robot A steps its session");
    assert!(stepped.seq.is_some());
    let on_b = robot
        .step("b", &measurement(1), Duration::from_secs(1))
        .await;
    assert!(matches!(on_b, Err(ClientError::Timeout(_))), "{on_b:?}");
    assert!(robot.delete("a").await.is_err(), "a robot does not delete");

    // A certificate for arm-b from another authority, or none at all, does not connect.
    let forger = Client::zenoh(&with_cert("forger", "ca")).await;
    assert!(
        forger.is_err(),
        "a client of zenoh fails to open with no link"
    );
    let bare = Client::zenoh(&options(&endpoint, None, "client")).await;
    assert!(bare.is_err());
    assert_eq!(ops.state("b").await.unwrap().steps, 0, "b untouched");
    assert!(ops.state("a").await.unwrap().steps >= 1);
}

#[tokio::test(flavor = "multi_thread")]
async fn two_services_know_each_other_by_certificate_and_serve_one_cluster_under_the_rules() {
    // zenoh's password login proves the peer that connects to the one that listens, not
    // the other way: services that apply rules know each other by certificate, each
    // listening and connecting with its own; robots and people log in by password beside
    // them, so the services do too (docs/deployment.md).
    let dir = temp_dir("sec-cluster");
    let ca = authority(&dir, "ca");
    for name in ["pc-1", "pc-2"] {
        leaf(&dir, name, "servo", &["127.0.0.1"], &ca);
    }
    let users = dir.join("users.txt");
    std::fs::write(&users, "servo:svc-pw\nops:ops-pw\narm-a:a-pw\n").unwrap();
    let settings = dir.join("servo.toml");
    std::fs::write(
        &settings,
        format!(
            "[zenoh.auth]\nuser = \"servo\"\npassword = \"svc-pw\"\nusers_file = {:?}\nservices = [\"servo\"]\noperators = [\"ops\"]\nrobots = [{{ user = \"arm-a\", sessions = [\"a\"] }}]\n",
            users.display().to_string()
        ),
    )
    .unwrap();
    let endpoints = [free_port(), free_port()].map(|p| format!("tls/127.0.0.1:{p}"));
    let passwords = [free_port(), free_port()].map(|p| format!("tcp/127.0.0.1:{p}"));
    let start = |i: usize, connect: &[&str]| {
        let name = format!("pc-{}", i + 1);
        let mut cmd = std::process::Command::new(binary("servo-server"));
        cmd.arg("--config")
            .arg(&settings)
            .arg("--zenoh-config")
            .arg(tls_config(&dir, "ca", &name, true))
            .args([
                "--zenoh-listen",
                &format!("{},{}", endpoints[i], passwords[i]),
            ])
            .args(["--service-id", &name])
            .args([
                "--no-store",
                "--http-listen",
                &format!("127.0.0.1:{}", free_port()),
            ])
            .env("RUST_LOG", "warn");
        if !connect.is_empty() {
            cmd.args(["--zenoh-connect", &connect.join(",")]);
        }
        let (child, rest) = servo_testkit::spawn_until_ready(
            &mut cmd,
            "servo-server ready",
            Duration::from_secs(30),
        );
        let http = servo_testkit::http_of_ready_line(&rest).expect("its HTTP address");
        (Process { child }, format!("http://{http}"))
    };
    let (pc1, http1) = start(0, &[]);
    let (pc2, http2) = start(1, &[&endpoints[0]]);
    let live = eventually(Duration::from_secs(10), async || {
        metric(&http1, "servo_services_live").await == Some(2.0)
            && metric(&http2, "servo_services_live").await == Some(2.0)
    })
    .await;
    assert!(live, "the two services see each other");

    let ops = Client::zenoh(&options(&passwords[0], Some(("ops", "ops-pw")), "client"))
        .await
        .unwrap();
    ops.create(&config("a"))
        .await
        .expect("the operator creates");
    let listed = eventually(Duration::from_secs(5), async || {
        sessions(&Client::http(&http2, None).unwrap()).await == ["a"]
            && sessions(&Client::http(&http1, None).unwrap()).await == ["a"]
    })
    .await;
    assert!(listed, "both services list the one session");

    // Placement picks the session's service; robot A is a client of the other one, so
    // that its measurements and twists cross from one service to the other.
    let owner = Client::http(&http1, None)
        .unwrap()
        .list()
        .await
        .expect("the list")
        .sessions
        .into_iter()
        .find(|s| s.id == "a")
        .and_then(|s| s.service)
        .expect("the session's service");
    let (o, other) = if owner == "pc-1" { (0, 1) } else { (1, 0) };
    let robot = Client::zenoh(&options(
        &passwords[other],
        Some(("arm-a", "a-pw")),
        "client",
    ))
    .await
    .unwrap();
    let stepped = first_step(&robot, "a")
        .await
        .expect("robot A steps through the other service");
    assert!(stepped.seq.is_some());
    assert_eq!(robot.zenoh_transport().unwrap().refused_twists(), 0);
    let on_b = robot
        .step("b", &measurement(9), Duration::from_secs(1))
        .await;
    assert!(on_b.is_err(), "and still nothing else: {on_b:?}");

    // The session's service is killed: the other takes it over under the same rules, and
    // robot A goes on stepping it, its steps carried over.
    let (https, mut processes) = ([http1, http2], [Some(pc1), Some(pc2)]);
    let served = Client::http(&https[o], None)
        .unwrap()
        .state("a")
        .await
        .expect("its service reads the session");
    let heir = Client::http(&https[other], None).unwrap();
    let replicated = eventually(Duration::from_secs(5), async || {
        heir.list().await.is_ok_and(|l| {
            l.sessions
                .iter()
                .any(|s| s.id == "a" && s.steps >= served.steps)
        })
    })
    .await;
    assert!(
        replicated,
        "the other service holds the replica of the steps"
    );
    drop(processes[o].take());
    let mut seq = 100;
    let mut after = None;
    let resumed = eventually(Duration::from_secs(15), async || {
        seq += 1;
        after = robot
            .step("a", &measurement(seq), Duration::from_millis(500))
            .await
            .ok();
        after.is_some()
    })
    .await;
    assert!(
        resumed,
        "robot A steps again once the other service has taken over"
    );
    let taken = heir.state("a").await.expect("the heir serves the session");
    assert_eq!(
        (taken.service.as_deref(), taken.epoch),
        (Some(format!("pc-{}", other + 1).as_str()), served.epoch + 1)
    );
    assert!(
        taken.steps > served.steps,
        "the steps went on from the replica: {} then {}",
        served.steps,
        taken.steps
    );
    assert_eq!(after.and_then(|r| r.seq), Some(seq));
    assert_eq!(robot.zenoh_transport().unwrap().refused_twists(), 0);
    let on_b = robot
        .step("b", &measurement(seq + 1), Duration::from_secs(1))
        .await;
    assert!(
        on_b.is_err(),
        "and after the takeover still nothing else: {on_b:?}"
    );
}
