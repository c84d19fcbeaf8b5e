//! The service end to end, in process: real HTTP on an ephemeral loopback port and a real
//! zenoh session on a loopback port (multicast scouting off), through the client library,
//! and raw HTTP where the test is about the bytes on the wire.

mod support;

use std::time::Duration;

use proto::ErrorCode;
use proto::{Liveness, StepStatus};
use servo_client::{Client, ClientError};
use support::*;

const JSON: &str = "Content-Type: application/json\r\n";

fn code_of(body: &str) -> String {
    let v: serde_json::Value =
        serde_json::from_str(body).unwrap_or_else(|e| panic!("JSON error body ({e}): {body}"));
    v["error"]["code"].as_str().unwrap_or_default().to_string()
}

#[tokio::test(flavor = "multi_thread")]
async fn create_step_query_delete_over_both_doors_with_identical_twists() {
    let running = start(|_| {}).await;
    let http = Client::http(&running.http, None).unwrap();
    let zenoh = zenoh_client(&running.zenoh).await;

    http.create(&config("over-http")).await.unwrap();
    zenoh.create(&config("over-zenoh")).await.unwrap();
    let listed: Vec<String> = zenoh
        .list()
        .await
        .unwrap()
        .sessions
        .into_iter()
        .map(|s| s.id)
        .collect();
    assert_eq!(
        listed,
        vec!["over-http".to_string(), "over-zenoh".to_string()]
    );

    for k in 0..10u64 {
        let m = measurement(k, 0.02 * (1.0 - k as f64 / 10.0));
        let a = http.step("over-http", &m, STEP_TIMEOUT).await.unwrap();
        let b = zenoh.step("over-zenoh", &m, STEP_TIMEOUT).await.unwrap();
        assert_eq!(a.seq, Some(k));
        assert_ne!(a.status, StepStatus::Rejected);
        assert_eq!(
            serde_json::to_value(a.twist).unwrap(),
            serde_json::to_value(b.twist).unwrap(),
            "step {k}"
        );
        assert_eq!(a.depths, b.depths);
        assert_eq!(a.lyapunov.map(f64::to_bits), b.lyapunov.map(f64::to_bits));
    }
    // Each door reads what the other wrote.
    let via_zenoh = zenoh.state("over-http").await.unwrap();
    let via_http = http.state("over-zenoh").await.unwrap();
    assert_eq!(via_zenoh.steps, 10);
    assert_eq!(via_http.steps, 10);
    assert_eq!(via_zenoh.depths, via_http.depths);
    assert_eq!(via_zenoh.liveness, Liveness::Active);
    let h1 = http.history("over-zenoh", 4).await.unwrap();
    let h2 = zenoh.history("over-http", 4).await.unwrap();
    assert_eq!(h1.steps.len(), 4);
    assert_eq!(
        h1.steps.iter().map(|s| s.seq).collect::<Vec<_>>(),
        vec![6, 7, 8, 9]
    );
    assert_eq!(
        h1.steps.iter().map(|s| s.twist).collect::<Vec<_>>(),
        h2.steps.iter().map(|s| s.twist).collect::<Vec<_>>()
    );

    // A new set-point over zenoh is confirmed and used.
    let goal = proto::Setpoint::points(scene(0.01));
    zenoh.set_setpoint("over-zenoh", &goal).await.unwrap();
    assert_eq!(
        http.state("over-zenoh").await.unwrap().setpoint,
        Some(goal.points.clone())
    );

    http.delete("over-zenoh").await.unwrap();
    zenoh.delete("over-http").await.unwrap();
    assert!(matches!(
        http.state("over-http").await,
        Err(ClientError::UnknownSession(_))
    ));
    assert!(matches!(
        zenoh.state("over-zenoh").await,
        Err(ClientError::UnknownSession(_))
    ));
    assert!(http.list().await.unwrap().sessions.is_empty());
    zenoh.close().await;
    running.service.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread")]
async fn the_zenoh_door_declares_a_session_s_keys_and_forgets_them_when_it_is_deleted() {
    const GAUGE: &str = "servo_zenoh_declared_sessions";
    let running = start(|_| {}).await;
    let http = Client::http(&running.http, None).unwrap();
    let zenoh = zenoh_client(&running.zenoh).await;
    assert_eq!(metric(&running.http, GAUGE).await, Some(0.0));
    // Measurements for ids nobody created are refused and declare nothing.
    for k in 0..3 {
        let refused = zenoh
            .step(&format!("ghost-{k}"), &measurement(k, 0.01), STEP_TIMEOUT)
            .await;
        assert!(matches!(refused, Err(ClientError::UnknownSession(_))));
    }
    for round in 0..2u64 {
        http.create(&config("keyed")).await.unwrap();
        for k in 0..3 {
            let r = zenoh
                .step("keyed", &measurement(k, 0.01), STEP_TIMEOUT)
                .await
                .unwrap();
            assert_ne!(r.status, StepStatus::Rejected, "round {round}, step {k}");
        }
        await_metric(&running.http, GAUGE, 1.0).await;
        // Deleted through the other door: the zenoh door hears of it all the same.
        http.delete("keyed").await.unwrap();
        await_metric(&running.http, GAUGE, 0.0).await;
    }
    zenoh.close().await;
    running.service.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread")]
async fn every_http_error_path_says_what_it_is_and_changes_nothing() {
    let running = start(|s| s.http.body_limit = 4096).await;
    let base = &running.http;
    let good = serde_json::to_string(&config("a")).unwrap();
    assert_eq!(raw(base, "POST", "/v1/sessions", JSON, &good).await.0, 201);
    let (s, b) = raw(base, "POST", "/v1/sessions", JSON, &good).await;
    assert_eq!((s, code_of(&b).as_str()), (409, "duplicate_session"));
    let step = serde_json::to_string(&measurement(0, 0.01)).unwrap();
    assert_eq!(
        raw(base, "POST", "/v1/sessions/a/measurements", JSON, &step)
            .await
            .0,
        200
    );
    let before = Client::http(base, None).unwrap().state("a").await.unwrap();

    let cases: Vec<(&str, String, String, u16, &str)> = vec![
        (
            "POST",
            "/v1/sessions/a/measurements".into(),
            "{\"seq\": 1, \"points\": [".into(),
            400,
            "bad_json",
        ),
        (
            "POST",
            "/v1/sessions/a/measurements".into(),
            "{\"seq\": 1}".into(),
            422,
            "invalid_input",
        ),
        (
            "POST",
            "/v1/sessions/a/measurements".into(),
            "{\"seq\": 1, \"points\": [[1, 2]]}".into(),
            422,
            "invalid_input",
        ),
        (
            "POST",
            "/v1/sessions/a/measurements".into(),
            "{\"seq\": 1, \"points\": [[1e999, 2]]}".into(),
            422,
            "invalid_input",
        ),
        (
            "POST",
            "/v1/sessions/a/measurements".into(),
            step.clone(),
            422,
            "invalid_input",
        ),
        (
            "POST",
            "/v1/sessions/nope/measurements".into(),
            step.replace("\"seq\":0", "\"seq\":5"),
            404,
            "unknown_session",
        ),
        (
            "GET",
            "/v1/sessions/nope".into(),
            String::new(),
            404,
            "unknown_session",
        ),
        (
            "DELETE",
            "/v1/sessions/nope".into(),
            String::new(),
            404,
            "unknown_session",
        ),
        (
            "PUT",
            "/v1/sessions/a/setpoint".into(),
            "{\"points\": [[1, 2]]}".into(),
            422,
            "invalid_input",
        ),
        (
            "POST",
            "/v1/sessions".into(),
            good.replace("\"sigma\":0.1", "\"sigma\":-1.0")
                .replace("\"id\":\"a\"", "\"id\":\"b\""),
            422,
            "invalid_config",
        ),
        (
            "POST",
            "/v1/sessions".into(),
            good.replace("\"id\":\"a\"", "\"id\":\"bad/id\""),
            422,
            "invalid_config",
        ),
        (
            "POST",
            "/v1/sessions".into(),
            good.replace("\"points\":8", "\"points\":3")
                .replace("\"id\":\"a\"", "\"id\":\"c\""),
            422,
            "invalid_config",
        ),
        (
            "POST",
            "/v1/sessions/a/measurements".into(),
            format!(
                "{{\"seq\": 1, \"points\": [{}]}}",
                vec!["[1.0, 2.0]"; 600].join(",")
            ),
            413,
            "too_large",
        ),
        (
            "GET",
            "/v1/nothing-here".into(),
            String::new(),
            404,
            "not_found",
        ),
        (
            "GET",
            "/v1/sessions/a/history?last=minus".into(),
            String::new(),
            400,
            "bad_query",
        ),
    ];
    for (method, path, body, status, code) in &cases {
        let (s, b) = raw(base, method, path, JSON, body).await;
        assert_eq!(
            (s, code_of(&b).as_str()),
            (*status, *code),
            "{method} {path} {body:.60}: {b}"
        );
    }
    let (s, _) = raw(
        base,
        "POST",
        "/v1/sessions/a/measurements",
        "",
        &step.replace("\"seq\":0", "\"seq\":9"),
    )
    .await;
    assert_eq!(s, 415, "a body that does not say it is JSON");

    let client = Client::http(base, None).unwrap();
    let after = client.state("a").await.unwrap();
    assert_eq!(after.steps, before.steps, "no refused input was stepped");
    assert_eq!(after.depths, before.depths);
    assert_eq!(after.setpoint, before.setpoint);
    assert_eq!(
        after.rejected, 2,
        "the wrong point count and the duplicate reached the session"
    );
    assert_eq!(raw(base, "GET", "/healthz", "", "").await.0, 200);
    let next = client
        .step("a", &measurement(1, 0.009), STEP_TIMEOUT)
        .await
        .unwrap();
    assert_ne!(next.status, StepStatus::Rejected, "the session still steps");
    let metrics = raw(base, "GET", "/metrics", "", "").await.1;
    assert!(metrics.contains("servo_steps_total 2"), "{metrics}");
    running.service.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread")]
async fn invalid_zenoh_input_gets_a_rejection_with_a_zero_twist() {
    let running = start(|_| {}).await;
    let zenoh = zenoh_client(&running.zenoh).await;
    zenoh.create(&config("z")).await.unwrap();
    let transport = zenoh.zenoh_transport().unwrap();
    let mut results = zenoh.subscribe("z").await.unwrap();

    // Garbage on the features key: a rejection, never silence.
    transport
        .session()
        .put("servo/sessions/z/features", "not json")
        .await
        .unwrap();
    let r = tokio::time::timeout(STEP_TIMEOUT, results.next())
        .await
        .unwrap()
        .unwrap();
    assert_eq!(r.status, StepStatus::Rejected);
    assert_eq!(r.twist, proto::Twist::ZERO);
    assert_eq!(r.error.as_ref().unwrap().code, ErrorCode::BadJson);

    // A well-formed measurement with the wrong point count.
    let mut m = measurement(0, 0.01);
    m.points.pop();
    match zenoh.step("z", &m, STEP_TIMEOUT).await {
        Err(ClientError::Rejected { code, .. }) => assert_eq!(code, ErrorCode::InvalidInput),
        other => panic!("{other:?}"),
    }
    // An unknown session.
    assert!(matches!(
        zenoh
            .step("ghost", &measurement(0, 0.0), STEP_TIMEOUT)
            .await,
        Err(ClientError::UnknownSession(_))
    ));
    // A bad configuration and set-point over the queryables.
    let mut bad = config("z2");
    bad.period = 0.0;
    assert!(matches!(
        zenoh.configure("z2", &bad).await,
        Err(ClientError::Rejected { .. })
    ));
    assert!(matches!(
        zenoh
            .set_setpoint("z", &proto::Setpoint::points(vec![[1.0, 1.0]]))
            .await,
        Err(ClientError::Rejected { .. })
    ));
    // The session is untouched and still steps.
    assert_eq!(zenoh.state("z").await.unwrap().steps, 0);
    let ok = zenoh
        .step("z", &measurement(0, 0.01), STEP_TIMEOUT)
        .await
        .unwrap();
    assert_ne!(ok.status, StepStatus::Rejected);
    zenoh.close().await;
    running.service.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread")]
async fn compact_messages_step_exactly_as_json_and_broken_ones_are_refused() {
    let running = start(|_| {}).await;
    let json = zenoh_client(&running.zenoh).await;
    let compact = compact_client(&running.zenoh).await;
    json.create(&config("json")).await.unwrap();
    json.create(&config("compact")).await.unwrap();
    // What went out on the compact session's twist key, as zenoh's encoding says.
    let (tx, mut encodings) = tokio::sync::mpsc::unbounded_channel();
    let _wire = json
        .zenoh_transport()
        .unwrap()
        .session()
        .declare_subscriber("servo/sessions/compact/twist")
        .callback(move |sample| {
            let _ = tx.send(sample.encoding().to_string());
        })
        .await
        .unwrap();
    let mut next_encoding = async || {
        tokio::time::timeout(STEP_TIMEOUT, encodings.recv())
            .await
            .expect("a result on the twist key")
            .unwrap()
    };
    let result_encoding = proto::compact::RESULT_ENCODING;
    for k in 0..10u64 {
        let mut m = measurement(k, 0.02 * (1.0 - k as f64 / 10.0));
        let n = m.points.len();
        if k >= 5 {
            m.points[3] = None;
        }
        let a = json.step("json", &m, STEP_TIMEOUT).await.unwrap();
        let b = compact.step("compact", &m, STEP_TIMEOUT).await.unwrap();
        assert_eq!(b.seq, Some(k));
        assert_ne!(b.status, StepStatus::Rejected);
        assert_eq!(b.visible_points, if k >= 5 { n - 1 } else { n });
        let bits = |t: proto::Twist| {
            t.linear
                .iter()
                .chain(&t.angular)
                .map(|x| x.to_bits())
                .collect::<Vec<_>>()
        };
        assert_eq!(bits(a.twist), bits(b.twist), "step {k}");
        assert_eq!(a.lyapunov.map(f64::to_bits), b.lyapunov.map(f64::to_bits));
        // The whole result, diagnostics and depths included, came back compact and whole.
        assert_eq!(next_encoding().await, result_encoding);
        let same = |r: &proto::StepResult| proto::StepResult {
            session: String::new(),
            ..r.clone()
        };
        assert_eq!(same(&a), same(&b), "step {k}");
        assert_eq!(b.session, "compact");
    }
    // A compact measurement the session refuses (a repeated seq) is answered compact, with
    // the reason.
    let repeated = compact
        .step("compact", &measurement(9, 0.0), STEP_TIMEOUT)
        .await;
    assert!(
        matches!(&repeated, Err(ClientError::Rejected { code, .. }) if *code == ErrorCode::InvalidInput),
        "{repeated:?}"
    );
    assert_eq!(next_encoding().await, result_encoding);

    // Compact bytes that do not add up: a rejection that says why, with the seq when the
    // header has one, a zero twist, and nothing changed.
    let mut results = compact.subscribe("compact").await.unwrap();
    let session = compact.zenoh_transport().unwrap().session();
    let mut put_as_compact = async |payload: Vec<u8>| {
        session
            .put("servo/sessions/compact/features", payload)
            .encoding(proto::compact::MEASUREMENT_ENCODING)
            .await
            .unwrap();
        tokio::time::timeout(STEP_TIMEOUT, results.next())
            .await
            .unwrap()
            .unwrap()
    };
    let mut truncated = measurement(10, 0.0)
        .to_compact(proto::compact::Reply::Compact)
        .unwrap();
    truncated.pop();
    for (payload, seq) in [(vec![1u8, 2, 3], None), (truncated, Some(10))] {
        let r = put_as_compact(payload).await;
        assert_eq!(r.status, StepStatus::Rejected);
        assert_eq!(r.seq, seq);
        assert_eq!(r.twist, proto::Twist::ZERO);
        assert_eq!(r.error.as_ref().unwrap().code, ErrorCode::BadCompact);
        // Bytes the service cannot read are answered in JSON: their flags are not to be
        // trusted.
        assert_eq!(next_encoding().await, "application/json");
    }
    // A velocity that is not finite (only the compact form can carry one) is refused by the
    // law's checks, as a NaN point would be.
    let mut nan_velocity = measurement(10, 0.0);
    nan_velocity.velocity = Some(proto::Twist {
        linear: [0.0, f64::NAN, 0.0],
        angular: [0.0; 3],
    });
    let r = put_as_compact(
        nan_velocity
            .to_compact(proto::compact::Reply::Compact)
            .unwrap(),
    )
    .await;
    assert_eq!(r.status, StepStatus::Rejected);
    assert_eq!(r.error.as_ref().unwrap().code, ErrorCode::InvalidInput);
    assert!(
        r.error.as_ref().unwrap().message.contains("velocity"),
        "{r:?}"
    );
    assert_eq!(next_encoding().await, result_encoding);
    // JSON sent as compact is refused too, not guessed at.
    let r = put_as_compact(serde_json::to_vec(&measurement(10, 0.0)).unwrap()).await;
    assert_eq!(r.error.as_ref().unwrap().code, ErrorCode::BadCompact);
    assert_eq!(next_encoding().await, "application/json");
    // What the compact form cannot carry never leaves the client.
    let mut uneven = measurement(10, 0.0);
    uneven.depths = Some(vec![Some(0.5)]);
    assert!(matches!(
        compact.step("compact", &uneven, STEP_TIMEOUT).await,
        Err(ClientError::InvalidArgument(_))
    ));
    let state = json.state("compact").await.unwrap();
    assert_eq!(state.steps, 10);
    assert_eq!(state.depths, json.state("json").await.unwrap().depths);
    let next = compact
        .step("compact", &measurement(10, 0.0), STEP_TIMEOUT)
        .await
        .unwrap();
    assert_eq!(next.seq, Some(10));
    assert_ne!(next.status, StepStatus::Rejected);
    assert_eq!(next_encoding().await, result_encoding);
    // A step of the same session through HTTP is published in JSON, for any watcher.
    let http = Client::http(&running.http, None).unwrap();
    http.step("compact", &measurement(11, 0.0), STEP_TIMEOUT)
        .await
        .unwrap();
    assert_eq!(next_encoding().await, "application/json");
    json.close().await;
    compact.close().await;
    running.service.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread")]
async fn a_hundred_sessions_stepped_concurrently_stay_independent() {
    let running = start(|_| {}).await;
    let zenoh = std::sync::Arc::new(zenoh_client(&running.zenoh).await);
    let http = std::sync::Arc::new(Client::http(&running.http, None).unwrap());
    let mut tasks = Vec::new();
    for i in 0..100usize {
        let (zenoh, http) = (zenoh.clone(), http.clone());
        tasks.push(tokio::spawn(async move {
            let id = format!("robot-{i}");
            let client: &Client = if i % 2 == 0 { &zenoh } else { &http };
            client.create(&config(&id)).await.unwrap();
            let shift = 0.001 * (i % 17) as f64;
            let mut twists = Vec::new();
            for k in 0..5u64 {
                let r = client
                    .step(&id, &measurement(k, shift + 0.01), STEP_TIMEOUT)
                    .await
                    .unwrap();
                twists.push(r.twist);
            }
            (i, twists)
        }));
    }
    // The same inputs through a session of its own, in this process, give the same twists.
    for task in tasks {
        let (i, twists) = task.await.unwrap();
        let alone =
            servo_server::engine::Engine::new(Default::default(), vec![], None, None).unwrap();
        alone.create(config("alone")).unwrap();
        let shift = 0.001 * (i % 17) as f64;
        for (k, twist) in twists.iter().enumerate() {
            let expected = alone
                .step("alone", &measurement(k as u64, shift + 0.01))
                .unwrap();
            assert_eq!(&expected.twist, twist, "session {i}, step {k}");
        }
    }
    assert_eq!(http.list().await.unwrap().sessions.len(), 100);
    running.service.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread")]
async fn the_bearer_token_guards_every_v1_route() {
    let running = start(|s| s.http.token = Some("s3cret".into())).await;
    let base = &running.http;
    let good = serde_json::to_string(&config("t")).unwrap();
    for (method, path) in [
        ("GET", "/v1/sessions"),
        ("POST", "/v1/sessions"),
        ("GET", "/v1/openapi.json"),
        ("GET", "/v1/sessions/t"),
        ("GET", "/v1/sessions/t/events"),
        ("GET", "/v1/events"),
    ] {
        let (s, b) = raw(base, method, path, JSON, &good).await;
        assert_eq!(
            (s, code_of(&b).as_str()),
            (401, "unauthorized"),
            "{method} {path}"
        );
        let (s, _) = raw(
            base,
            method,
            path,
            &format!("{JSON}Authorization: Bearer wrong\r\n"),
            &good,
        )
        .await;
        assert_eq!(s, 401);
    }
    assert_eq!(
        raw(base, "GET", "/healthz", "", "").await.0,
        200,
        "health needs no token"
    );
    // The dashboard page holds no data: it asks for the token itself.
    let (s, page) = raw(base, "GET", "/", "", "").await;
    assert_eq!(s, 200);
    assert!(page.contains("This service needs a token"));
    let with = Client::http(base, Some("s3cret".into())).unwrap();
    with.create(&config("t")).await.unwrap();
    assert_eq!(with.list().await.unwrap().sessions.len(), 1);
    let without = Client::http(base, None).unwrap();
    assert!(
        matches!(without.list().await, Err(ClientError::Rejected { code, .. }) if code == ErrorCode::Unauthorized)
    );
    running.service.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread")]
async fn silence_and_a_departed_robot_make_the_session_stale() {
    let running = start(|_| {}).await;
    let zenoh = zenoh_client(&running.zenoh).await;
    // The background sweep marks a silent session stale.
    let mut c = config("w");
    c.watchdog = 0.2;
    zenoh.create(&c).await.unwrap();
    zenoh
        .step("w", &measurement(0, 0.02), STEP_TIMEOUT)
        .await
        .unwrap();
    assert!(
        eventually(Duration::from_secs(3), async || zenoh
            .state("w")
            .await
            .unwrap()
            .liveness
            == Liveness::Stale)
        .await
    );
    // After a silence the displacement is not trusted: tracking term only. The silence is
    // the engine's clock moved past the watchdog, so that no step of the test races it.
    let mut c = config("quiet");
    c.watchdog = 60.0;
    zenoh.create(&c).await.unwrap();
    zenoh
        .step("quiet", &measurement(0, 0.02), STEP_TIMEOUT)
        .await
        .unwrap();
    let r = zenoh
        .step("quiet", &measurement(1, 0.019), STEP_TIMEOUT)
        .await
        .unwrap();
    assert_eq!(r.estimator, proto::EstimatorStatus::Updated);
    let later = std::time::Instant::now() + Duration::from_secs(61);
    assert!(running.service.engine.sweep_watchdogs(later) >= 1);
    assert_eq!(
        zenoh.state("quiet").await.unwrap().liveness,
        Liveness::Stale
    );
    let r = zenoh
        .step("quiet", &measurement(2, 0.018), STEP_TIMEOUT)
        .await
        .unwrap();
    assert_eq!(r.estimator, proto::EstimatorStatus::TrackingOnly);
    assert_eq!(
        zenoh.state("quiet").await.unwrap().liveness,
        Liveness::Active
    );

    // A robot's liveliness token: the session goes stale the moment it is dropped.
    let mut c = config("alive");
    c.watchdog = 60.0;
    zenoh.create(&c).await.unwrap();
    let token = zenoh
        .zenoh_transport()
        .unwrap()
        .declare_robot("alive")
        .unwrap();
    zenoh
        .step("alive", &measurement(0, 0.02), STEP_TIMEOUT)
        .await
        .unwrap();
    assert_eq!(
        zenoh.state("alive").await.unwrap().liveness,
        Liveness::Active
    );
    drop(token);
    assert!(
        eventually(Duration::from_secs(3), async || zenoh
            .state("alive")
            .await
            .unwrap()
            .liveness
            == Liveness::Stale)
        .await
    );
    zenoh.close().await;
    running.service.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread")]
async fn limits_protect_the_service_and_openapi_lists_every_route() {
    let running = start(|s| {
        s.limits.max_sessions = 2;
        s.limits.max_points = 8;
    })
    .await;
    let client = Client::http(&running.http, None).unwrap();
    client.create(&config("one")).await.unwrap();
    let mut big = config("big");
    big.points = 9;
    big.setpoint = None;
    assert!(
        matches!(client.create(&big).await, Err(ClientError::Rejected { code, .. }) if code == ErrorCode::LimitReached)
    );
    client.create(&config("two")).await.unwrap();
    let (s, b) = raw(
        &running.http,
        "POST",
        "/v1/sessions",
        JSON,
        &serde_json::to_string(&config("three")).unwrap(),
    )
    .await;
    assert_eq!((s, code_of(&b).as_str()), (429, "limit_reached"));
    assert_eq!(client.list().await.unwrap().sessions.len(), 2);

    let (s, doc) = raw(&running.http, "GET", "/v1/openapi.json", "", "").await;
    assert_eq!(s, 200);
    let doc: serde_json::Value = serde_json::from_str(&doc).unwrap();
    for path in [
        "/v1/sessions",
        "/v1/sessions/{id}",
        "/v1/sessions/{id}/setpoint",
        "/v1/sessions/{id}/measurements",
        "/v1/sessions/{id}/reset",
        "/v1/sessions/{id}/history",
        "/v1/sessions/{id}/events",
        "/v1/events",
        "/healthz",
        "/metrics",
        "/v1/openapi.json",
    ] {
        assert!(
            doc["paths"][path].is_object(),
            "{path} missing from the OpenAPI document"
        );
    }
    for schema in [
        "SessionConfig",
        "Measurement",
        "StepResult",
        "ErrorBody",
        "ObserverLawConfig",
        "AdaptiveConfig",
        "Twist",
        "StepEvent",
        "Lagged",
    ] {
        assert!(
            doc["components"]["schemas"][schema].is_object(),
            "{schema} missing"
        );
    }
    // The observer's parameters, the measured velocity and the depths' deviations are
    // documented where a client generator would look.
    let schemas = &doc["components"]["schemas"];
    for field in [
        "pixel_noise",
        "velocity_noise",
        "initial_depth_std",
        "z_min",
        "z_max",
    ] {
        assert!(
            schemas["ObserverLawConfig"]["properties"][field].is_object(),
            "ObserverLawConfig.{field} missing"
        );
    }
    assert!(schemas["Measurement"]["properties"]["velocity"].is_object());
    assert!(schemas["Measurement"]["properties"]["stamp_ns"].is_object());
    assert!(schemas["StepResult"]["properties"]["depth_std"].is_object());
    // Motion shaping and the axes.
    assert!(schemas["StepResult"]["properties"]["shaped"].is_object());
    assert!(schemas["Limits"]["properties"]["acceleration"].is_object());
    assert!(schemas["Limits"]["properties"]["jerk"].is_object());
    for field in ["linear", "angular"] {
        assert!(schemas["RateLimits"]["properties"][field].is_object());
    }
    assert!(schemas["SessionConfig"]["properties"]["axes"].is_object());
    let axes: Vec<&str> = schemas["Axis"]["enum"]
        .as_array()
        .map(|a| a.iter().filter_map(|v| v.as_str()).collect())
        .unwrap_or_default();
    assert_eq!(
        axes,
        [
            "linear_x",
            "linear_y",
            "linear_z",
            "angular_x",
            "angular_y",
            "angular_z"
        ]
    );
    // And the ROS 2 node a session may be.
    assert!(schemas["SessionConfig"]["properties"]["ros2"].is_object());
    for field in [
        "domain_id",
        "distro",
        "node",
        "namespace",
        "twist_topic",
        "frame_id",
        "tool_frame_id",
        "base_frame_id",
        "features_topic",
    ] {
        assert!(
            schemas["Ros2Config"]["properties"][field].is_object(),
            "Ros2Config.{field} missing"
        );
    }
    // The frames.
    for field in ["hand_eye", "twist_frame", "velocity_frame"] {
        assert!(
            schemas["SessionConfig"]["properties"][field].is_object(),
            "SessionConfig.{field} missing"
        );
    }
    assert!(schemas["Measurement"]["properties"]["tool_pose"].is_object());
    assert!(schemas["StepResult"]["properties"]["frame"].is_object());
    let frames: Vec<&str> = schemas["TwistFrame"]["enum"]
        .as_array()
        .map(|a| a.iter().filter_map(|v| v.as_str()).collect())
        .unwrap_or_default();
    assert_eq!(frames, ["camera", "tool", "base"]);
    running.service.shutdown().await.unwrap();
}

/// What the zenoh door answers a raw `get` on `key` with `payload`: the error code of an
/// error reply, or `None` for a good one.
async fn zenoh_query_code(session: &zenoh::Session, key: &str, payload: &str) -> Option<ErrorCode> {
    let mut get = session.get(key).timeout(STEP_TIMEOUT);
    if !payload.is_empty() {
        get = get.payload(payload.to_string());
    }
    let replies = get.await.expect("the query is sent");
    let reply = tokio::time::timeout(STEP_TIMEOUT, replies.recv_async())
        .await
        .expect("an answer in time")
        .expect("one reply");
    match reply.result() {
        Ok(_) => None,
        Err(e) => {
            let body: proto::ErrorBody = serde_json::from_slice(&e.payload().to_bytes())
                .unwrap_or_else(|e| panic!("{key}: the error reply is an ErrorBody: {e}"));
            Some(body.error.code)
        }
    }
}

/// Every fault, once through each door: the two doors give the same code, and none of them
/// changes the session.
#[tokio::test(flavor = "multi_thread")]
async fn each_fault_gets_the_same_code_through_both_doors() {
    let running = start(|_| {}).await;
    let base = &running.http;
    let zenoh = zenoh_client(&running.zenoh).await;
    let session = zenoh.zenoh_transport().unwrap().session().clone();
    zenoh.create(&config("f")).await.unwrap();
    zenoh
        .step("f", &measurement(0, 0.01), STEP_TIMEOUT)
        .await
        .unwrap();
    let before = zenoh.state("f").await.unwrap();
    let mut too_stiff = config("f");
    too_stiff.sigma = 2.5;
    let too_stiff = serde_json::to_string(&too_stiff).unwrap();
    let two_points = r#"{"points": [[1, 2], [3, 4]]}"#;

    // (what, HTTP method and path, zenoh key, body, code)
    let queries: Vec<(&str, &str, &str, &str, String, ErrorCode)> = vec![
        (
            "config not JSON",
            "PUT",
            "/v1/sessions/f",
            "servo/sessions/f/config",
            "{\"camera\":".into(),
            ErrorCode::BadJson,
        ),
        (
            "config of the wrong shape",
            "PUT",
            "/v1/sessions/f",
            "servo/sessions/f/config",
            "{\"points\": 8, \"sigmaa\": 1}".into(),
            ErrorCode::InvalidConfig,
        ),
        (
            "sigma past Proposition 1",
            "PUT",
            "/v1/sessions/f",
            "servo/sessions/f/config",
            too_stiff.clone(),
            ErrorCode::InvalidConfig,
        ),
        (
            "set-point not JSON",
            "PUT",
            "/v1/sessions/f/setpoint",
            "servo/sessions/f/setpoint",
            "[[".into(),
            ErrorCode::BadJson,
        ),
        (
            "set-point of the wrong shape",
            "PUT",
            "/v1/sessions/f/setpoint",
            "servo/sessions/f/setpoint",
            "{\"points\": 3}".into(),
            ErrorCode::InvalidInput,
        ),
        (
            "set-point of two points",
            "PUT",
            "/v1/sessions/f/setpoint",
            "servo/sessions/f/setpoint",
            two_points.into(),
            ErrorCode::InvalidInput,
        ),
        (
            "set-point without a body",
            "PUT",
            "/v1/sessions/f/setpoint",
            "servo/sessions/f/setpoint",
            String::new(),
            ErrorCode::BadJson,
        ),
        (
            "set-point of no session",
            "PUT",
            "/v1/sessions/ghost/setpoint",
            "servo/sessions/ghost/setpoint",
            serde_json::to_string(&proto::Setpoint::points(scene(0.0))).unwrap(),
            ErrorCode::UnknownSession,
        ),
        (
            "state of no session",
            "GET",
            "/v1/sessions/ghost",
            "servo/sessions/ghost/state",
            String::new(),
            ErrorCode::UnknownSession,
        ),
        (
            "reset of no session",
            "POST",
            "/v1/sessions/ghost/reset",
            "servo/sessions/ghost/reset",
            String::new(),
            ErrorCode::UnknownSession,
        ),
        (
            "delete of no session",
            "DELETE",
            "/v1/sessions/ghost",
            "servo/sessions/ghost/delete",
            String::new(),
            ErrorCode::UnknownSession,
        ),
        (
            "history of no session",
            "GET",
            "/v1/sessions/ghost/history",
            "servo/sessions/ghost/history",
            String::new(),
            ErrorCode::UnknownSession,
        ),
    ];
    for (what, method, path, key, body, code) in &queries {
        let (_, http) = raw(base, method, path, JSON, body).await;
        let over_zenoh = zenoh_query_code(&session, key, body).await;
        assert_eq!(code_of(&http), code.as_str(), "{what} over HTTP: {http}");
        assert_eq!(over_zenoh, Some(*code), "{what} over zenoh");
    }
    // History parameters: a query string over HTTP, a payload over zenoh.
    let (_, http) = raw(base, "GET", "/v1/sessions/f/history?last=minus", "", "").await;
    let over_zenoh =
        zenoh_query_code(&session, "servo/sessions/f/history", r#"{"last": "minus"}"#).await;
    assert_eq!(code_of(&http), "bad_query");
    assert_eq!(over_zenoh, Some(ErrorCode::BadQuery));
    let (_, http) = raw(base, "GET", "/v1/sessions/f/history?last=2&first=1", "", "").await;
    let over_zenoh =
        zenoh_query_code(&session, "servo/sessions/f/history", r#"{"first": 1}"#).await;
    assert_eq!(code_of(&http), "bad_query");
    assert_eq!(over_zenoh, Some(ErrorCode::BadQuery));
    // Creating with a gain past the bound: refused through POST too, with the reason.
    let (status, http) = raw(
        base,
        "POST",
        "/v1/sessions",
        JSON,
        &too_stiff.replace("\"id\":\"f\"", "\"id\":\"g\""),
    )
    .await;
    assert_eq!((status, code_of(&http).as_str()), (422, "invalid_config"));
    assert!(http.contains("sigma"), "{http}");

    // Measurements: an HTTP answer, or a rejected result on the twist key.
    let mut results = zenoh.subscribe("f").await.unwrap();
    let mut negative_depth = measurement(1, 0.009);
    negative_depth.depths = Some(vec![Some(-1.0); 8]);
    let negative_depth = serde_json::to_string(&negative_depth).unwrap();
    // A valid measurement with `velocity` replaced by `json`.
    let velocity_of = |json: &str| {
        let m = serde_json::to_string(&measurement(1, 0.009)).unwrap();
        format!("{},\"velocity\":{json}}}", &m[..m.len() - 1])
    };
    let measurements: Vec<(&str, String, ErrorCode)> = vec![
        (
            "not JSON",
            "{\"seq\": 1, \"points\": [".into(),
            ErrorCode::BadJson,
        ),
        (
            "of the wrong shape",
            "{\"seq\": 1}".into(),
            ErrorCode::InvalidInput,
        ),
        (
            "with a negative depth",
            negative_depth,
            ErrorCode::InvalidInput,
        ),
        (
            "of two points",
            r#"{"seq": 1, "points": [[1, 2], [3, 4]]}"#.into(),
            ErrorCode::InvalidInput,
        ),
        (
            "with a velocity of the wrong shape",
            velocity_of(r#"{"linear": [0.01, 0], "angular": [0, 0, 0]}"#),
            ErrorCode::InvalidInput,
        ),
        (
            "with a velocity that is not a twist",
            velocity_of("[0.01, 0, 0, 0, 0, 0]"),
            ErrorCode::InvalidInput,
        ),
        (
            "with a velocity that is not finite",
            velocity_of(r#"{"linear": [0, 1e999, 0], "angular": [0, 0, 0]}"#),
            ErrorCode::InvalidInput,
        ),
    ];
    let mut next = async || {
        tokio::time::timeout(STEP_TIMEOUT, results.next())
            .await
            .expect("a result in time")
            .expect("the stream is open")
    };
    for (what, body, code) in &measurements {
        let (_, http) = raw(base, "POST", "/v1/sessions/f/measurements", JSON, body).await;
        assert_eq!(
            code_of(&http),
            code.as_str(),
            "measurement {what} over HTTP: {http}"
        );
        // Every refusal leaves the engine on the twist key too, whichever door it came by.
        let seen = next().await;
        session
            .put("servo/sessions/f/features", body.clone())
            .await
            .unwrap();
        for (door, r) in [("HTTP", seen), ("zenoh", next().await)] {
            assert_eq!(
                r.status,
                StepStatus::Rejected,
                "measurement {what} over {door}, on the twist key"
            );
            assert_eq!(r.twist, proto::Twist::ZERO);
            assert_eq!(
                r.error.map(|e| e.code),
                Some(*code),
                "measurement {what} over {door}, on the twist key"
            );
        }
    }

    let after = zenoh.state("f").await.unwrap();
    assert_eq!(
        after.config, before.config,
        "no fault changed the configuration"
    );
    assert_eq!(after.setpoint, before.setpoint);
    assert_eq!(after.steps, before.steps);
    assert_eq!(after.depths, before.depths);
    assert!(
        zenoh.state("g").await.is_err(),
        "the refused creation left nothing"
    );
    zenoh.close().await;
    running.service.shutdown().await.unwrap();
}

/// A configuration without a set-point keeps the one the session has, through either door;
/// one with a set-point replaces it.
#[tokio::test(flavor = "multi_thread")]
async fn reconfiguring_without_a_setpoint_keeps_the_setpoint() {
    let running = start(|_| {}).await;
    let http = Client::http(&running.http, None).unwrap();
    let zenoh = zenoh_client(&running.zenoh).await;
    http.create(&config("keep")).await.unwrap();
    let moved = proto::Setpoint::points(scene(0.004));
    http.set_setpoint("keep", &moved).await.unwrap();
    let mut no_setpoint = config("keep");
    no_setpoint.setpoint = None;
    no_setpoint.sigma = 0.3;
    for client in [&http, &zenoh] {
        let info = client.configure("keep", &no_setpoint).await.unwrap();
        assert_eq!(info.config.sigma, 0.3);
        assert_eq!(info.setpoint, Some(moved.points.clone()));
        assert_eq!(
            client.state("keep").await.unwrap().setpoint,
            Some(moved.points.clone())
        );
    }
    let replaced = config("keep");
    let info = http.configure("keep", &replaced).await.unwrap();
    assert_eq!(info.setpoint, replaced.setpoint);
    zenoh.close().await;
    running.service.shutdown().await.unwrap();
}

/// `PUT` of a configuration says which it did: 201 when it made the session, 200 when it
/// replaced one (as `POST` answers 201).
#[tokio::test(flavor = "multi_thread")]
async fn a_put_that_creates_answers_201_and_one_that_replaces_200() {
    let running = start(|_| {}).await;
    let body = serde_json::to_string(&config("put")).unwrap();
    let (status, created) = raw(&running.http, "PUT", "/v1/sessions/put", JSON, &body).await;
    assert_eq!(status, 201, "{created}");
    let info: proto::SessionInfo = serde_json::from_str(&created).unwrap();
    assert_eq!(info.id, "put");
    let (status, replaced) = raw(&running.http, "PUT", "/v1/sessions/put", JSON, &body).await;
    assert_eq!(status, 200, "{replaced}");
    let (status, _) = raw(&running.http, "PUT", "/v1/sessions/bad%20id", JSON, &body).await;
    assert_eq!(status, 422);
    running.service.shutdown().await.unwrap();
}

/// Every point out of view is a lost target whatever the law: a `known_depth` session
/// answers `too_few_points` with a zero twist, through both doors, rather than ask for the
/// depths of no point; and with no error to measure, its `image_error` and `lyapunov` are
/// null (JSON, compact, history), not a 0 a client would read as converged.
#[tokio::test(flavor = "multi_thread")]
async fn every_point_out_of_view_stops_a_known_depth_session_too() {
    let running = start(|_| {}).await;
    let http = Client::http(&running.http, None).unwrap();
    let zenoh = zenoh_client(&running.zenoh).await;
    let mut c = config("lost");
    c.law = proto::LawConfig::KnownDepth;
    http.create(&c).await.unwrap();
    for (seq, client) in [(1, &http), (2, &zenoh)] {
        let lost = proto::Measurement {
            points: vec![None; 8],
            ..measurement(seq, 0.01)
        };
        let r = client
            .step("lost", &lost, Duration::from_secs(2))
            .await
            .unwrap();
        assert_eq!(r.status, proto::StepStatus::TooFewPoints);
        assert_eq!(r.twist, proto::Twist::ZERO);
        assert_eq!(r.visible_points, 0);
        // No point in view, no error: null, not a 0 a client would read as converged.
        assert_eq!((r.image_error, r.lyapunov), (None, None));
    }
    // The same in the compact encoding, in the JSON on the wire, and in the history.
    let compact = compact_client(&running.zenoh).await;
    let lost = proto::Measurement {
        points: vec![None; 8],
        ..measurement(3, 0.01)
    };
    let r = compact.step("lost", &lost, STEP_TIMEOUT).await.unwrap();
    assert_eq!(
        (r.status, r.image_error, r.lyapunov),
        (proto::StepStatus::TooFewPoints, None, None)
    );
    let lost = proto::Measurement {
        points: vec![None; 8],
        ..measurement(4, 0.01)
    };
    let body = serde_json::to_string(&lost).unwrap();
    let (_, json) = raw(
        &running.http,
        "POST",
        "/v1/sessions/lost/measurements",
        JSON,
        &body,
    )
    .await;
    let json: serde_json::Value = serde_json::from_str(&json).unwrap();
    assert!(
        json["image_error"].is_null() && json["lyapunov"].is_null(),
        "{json}"
    );
    let history = http.history("lost", 10).await.unwrap();
    assert!(!history.steps.is_empty());
    for h in &history.steps {
        assert_eq!((h.rms_px, h.lyapunov), (None, None), "{h:?}");
    }
    let info = http.state("lost").await.unwrap();
    assert_eq!(info.last.and_then(|l| l.image_error), None);
    compact.close().await;
    zenoh.close().await;
    running.service.shutdown().await.unwrap();
}

/// An adaptive gain is taken through both doors and shows in the session's configuration; a
/// schedule that could leave (0, 2) is refused as `invalid_config`, naming the field.
#[tokio::test(flavor = "multi_thread")]
async fn an_adaptive_gain_is_configured_and_its_bounds_are_checked() {
    let running = start(|_| {}).await;
    let http = Client::http(&running.http, None).unwrap();
    let zenoh = zenoh_client(&running.zenoh).await;
    let gain = proto::AdaptiveGainConfig {
        at_zero: 0.5,
        at_infinity: 0.1,
        slope_at_zero: 0.03,
    };
    for (id, client) in [("gain-h", &http), ("gain-z", &zenoh)] {
        let mut c = config(id);
        c.adaptive_gain = Some(gain);
        let info = client.configure(id, &c).await.unwrap();
        assert_eq!(info.config.adaptive_gain, Some(gain));
        let r = client
            .step(id, &measurement(0, 0.01), Duration::from_secs(2))
            .await
            .unwrap();
        assert_eq!(r.status, StepStatus::Tracking);
        for bad in [
            proto::AdaptiveGainConfig {
                at_zero: 2.0,
                ..gain
            },
            proto::AdaptiveGainConfig {
                at_infinity: 0.0,
                ..gain
            },
            proto::AdaptiveGainConfig {
                at_infinity: 0.6,
                ..gain
            },
            proto::AdaptiveGainConfig {
                slope_at_zero: -1.0,
                ..gain
            },
        ] {
            c.adaptive_gain = Some(bad);
            match client.configure(id, &c).await {
                Err(ClientError::Rejected { code, message }) => {
                    assert_eq!(code, ErrorCode::InvalidConfig);
                    assert!(message.contains("adaptive_gain"), "{message}");
                }
                other => panic!("{bad:?}: {other:?}"),
            }
        }
        assert_eq!(
            client.state(id).await.unwrap().config.adaptive_gain,
            Some(gain),
            "a refused configuration leaves the session as it was"
        );
    }
    zenoh.close().await;
    running.service.shutdown().await.unwrap();
}

/// Acceleration and jerk limits and a reduced set of axes, through every door (HTTP, zenoh
/// JSON, zenoh compact): echoed in the configuration; the first twist from rest is held to
/// the acceleration limit and says so (`shaped`), each change after it too, and the
/// dropped axes stay at zero. Every bad value is refused as `invalid_config` naming its
/// field, over HTTP and zenoh, and leaves the session as it was.
#[tokio::test(flavor = "multi_thread")]
async fn motion_limits_and_axes_through_every_door() {
    use proto::{Axis, RateLimits};
    let running = start(|_| {}).await;
    let http = Client::http(&running.http, None).unwrap();
    let zenoh = zenoh_client(&running.zenoh).await;
    let compact = compact_client(&running.zenoh).await;
    let acceleration = RateLimits {
        linear: 0.01,
        angular: 0.05,
    };
    let axes = vec![Axis::LinearX, Axis::LinearY, Axis::LinearZ, Axis::AngularZ];
    let limited = |id: &str| {
        let mut c = config(id);
        c.limits.acceleration = Some(acceleration);
        c.limits.jerk = Some(RateLimits {
            linear: 1.0,
            angular: 5.0,
        });
        c.axes = axes.clone();
        c
    };
    let period = proto::SessionConfig::new(camera(), 8).period;
    for (id, client) in [("lim-h", &http), ("lim-z", &zenoh), ("lim-c", &compact)] {
        let c = limited(id);
        let info = client.configure(id, &c).await.unwrap();
        assert_eq!(
            (info.config.limits, &info.config.axes),
            (c.limits, &axes),
            "{id}"
        );
        let mut last = proto::Twist::ZERO;
        for seq in 0..3 {
            let r = client
                .step(id, &measurement(seq, 0.01), STEP_TIMEOUT)
                .await
                .unwrap();
            assert_eq!(r.status, StepStatus::Tracking, "{id}");
            assert!(
                r.shaped,
                "{id}, step {seq}: the law wants more than the ramp gives"
            );
            assert_eq!((r.twist.angular[0], r.twist.angular[1]), (0.0, 0.0), "{id}");
            let change = |a: [f64; 3], b: [f64; 3]| {
                ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
            };
            let dv = change(r.twist.linear, last.linear) / period;
            let dw = change(r.twist.angular, last.angular) / period;
            assert!(
                dv <= acceleration.linear * 1.000001 && dw <= acceleration.angular * 1.000001,
                "{id}, step {seq}: {dv} m/s^2, {dw} rad/s^2"
            );
            assert!(dv > 0.0 || dw > 0.0, "{id}: it moves");
            last = r.twist;
        }
        let before = client.state(id).await.unwrap().config;
        let rate = |linear| RateLimits {
            linear,
            angular: 1.0,
        };
        let refused: Vec<(&str, proto::SessionConfig)> = vec![
            ("axes", {
                let mut c = limited(id);
                c.axes = Vec::new();
                c
            }),
            ("axes", {
                let mut c = limited(id);
                c.axes = vec![Axis::LinearX, Axis::LinearX];
                c
            }),
            ("limits.acceleration", {
                let mut c = limited(id);
                c.limits.acceleration = Some(rate(0.0));
                c
            }),
            ("limits.acceleration", {
                let mut c = limited(id);
                c.limits.acceleration = Some(rate(-1.0));
                c
            }),
            ("limits.jerk", {
                let mut c = limited(id);
                c.limits.jerk = Some(rate(0.0));
                c
            }),
            ("limits.jerk", {
                let mut c = limited(id);
                c.limits.acceleration = None;
                c
            }),
        ];
        for (field, bad) in refused {
            match client.configure(id, &bad).await {
                Err(ClientError::Rejected { code, message }) => {
                    assert_eq!(code, ErrorCode::InvalidConfig, "{message}");
                    assert!(message.contains(field), "{field}: {message}");
                }
                other => panic!("{field}: {other:?}"),
            }
        }
        assert_eq!(client.state(id).await.unwrap().config, before, "{id}");
    }
    // What the typed client cannot send: an axis that is not one, a rate that is not a
    // number. Refused through both doors, naming the field.
    let session = zenoh.zenoh_transport().unwrap().session().clone();
    let json = serde_json::to_value(limited("lim-h")).unwrap();
    let with = |pointer: &str, value: serde_json::Value| {
        let mut j = json.clone();
        *j.pointer_mut(pointer).unwrap() = value;
        j.to_string()
    };
    for (field, body) in [
        ("axes[1]", with("/axes/1", "yaw".into())),
        (
            "limits.acceleration.linear",
            with("/limits/acceleration/linear", "fast".into()),
        ),
    ] {
        let (status, reply) = raw(&running.http, "PUT", "/v1/sessions/lim-h", JSON, &body).await;
        assert_eq!((status, code_of(&reply).as_str()), (422, "invalid_config"));
        assert!(reply.contains(field), "{field}: {reply}");
        let over_zenoh = zenoh_query_code(&session, "servo/sessions/lim-h/config", &body).await;
        assert_eq!(over_zenoh, Some(ErrorCode::InvalidConfig), "{field}");
    }
    compact.close().await;
    zenoh.close().await;
    running.service.shutdown().await.unwrap();
}

/// Twists in the tool's and the base's frames through every door: each the camera
/// session's twist through the hand-eye adjoint (and the tool's rotation), saying its
/// frame; a base session refuses a measurement without a tool pose, or with one that is
/// not a pose, and goes on; frames and hand-eye transforms that are not are refused.
#[tokio::test(flavor = "multi_thread")]
async fn twists_in_the_tool_and_base_frames_through_every_door() {
    use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
    use proto::{Pose, TwistFrame};
    let running = start(|_| {}).await;
    let http = Client::http(&running.http, None).unwrap();
    let zenoh = zenoh_client(&running.zenoh).await;
    let compact = compact_client(&running.zenoh).await;
    let hand_eye = Isometry3::from_parts(
        Translation3::new(0.05, 0.0, 0.1),
        UnitQuaternion::from_euler_angles(0.0, 0.0, std::f64::consts::FRAC_PI_2),
    );
    let pose = |p: &Isometry3<f64>| {
        let q = p.rotation.quaternion();
        Pose {
            position: p.translation.vector.into(),
            orientation: [q.i, q.j, q.k, q.w],
        }
    };
    let tool = Isometry3::from_parts(
        Translation3::new(0.4, -0.1, 0.6),
        UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.3, 0.0),
    );
    let in_frame = |id: &str, frame: TwistFrame| {
        let mut c = config(id);
        c.hand_eye = Some(pose(&hand_eye));
        c.twist_frame = frame;
        // The limits bound each frame's own origin: loose here, so that none bites and
        // the twists are the same motion.
        c.limits.max_linear = 10.0;
        c.limits.max_angular = 10.0;
        c
    };
    let posed = |seq: u64| proto::Measurement {
        tool_pose: Some(pose(&tool)),
        ..measurement(seq, 0.01)
    };
    let frames = servo_law::Frames::new(hand_eye, TwistFrame::Base, TwistFrame::Base);
    for (door, client) in [("h", &http), ("z", &zenoh), ("c", &compact)] {
        let ids = TwistFrame::ALL.map(|f| format!("fr-{door}-{}", f.as_str()));
        for (id, frame) in ids.iter().zip(TwistFrame::ALL) {
            let info = client.create(&in_frame(id, frame)).await.unwrap();
            assert_eq!(info.config.twist_frame, frame);
        }
        for seq in 0..3 {
            let mut results = Vec::new();
            for id in &ids {
                let r = client.step(id, &posed(seq), STEP_TIMEOUT).await.unwrap();
                assert_eq!(r.status, StepStatus::Tracking, "{id}");
                results.push(r);
            }
            let twist = |t: &proto::Twist| servo_law::CameraTwist {
                linear: Vector3::from(t.linear),
                angular: Vector3::from(t.angular),
            };
            let camera = twist(&results[0].twist);
            assert!(camera.linear.norm() > 1e-4, "{door}: the camera moves");
            let base = frames.from_camera(&camera, Some(&tool));
            // In the tool: the camera's x is the tool's y (turned 90 degrees about z).
            let tool_twist = twist(&results[1].twist);
            assert!((tool_twist.angular.y - camera.angular.x).abs() < 1e-12);
            let swing = Vector3::new(0.05, 0.0, 0.1).cross(&tool_twist.angular);
            let slide = hand_eye.rotation * camera.linear;
            assert!(
                (tool_twist.linear - (slide + swing)).norm() < 1e-12,
                "{door}"
            );
            let base_twist = twist(&results[2].twist);
            assert!((base_twist.linear - base.linear).norm() < 1e-12, "{door}");
            assert!((base_twist.angular - base.angular).norm() < 1e-12, "{door}");
            let said: Vec<TwistFrame> = results.iter().map(|r| r.frame).collect();
            assert_eq!(said, TwistFrame::ALL, "{door}: each result says its frame");
        }
        // Without the tool's pose, or with one that is not, a base session refuses, and
        // takes the next good measurement.
        let base = &ids[2];
        let not_rotation = proto::Measurement {
            tool_pose: Some(Pose {
                position: [0.0; 3],
                orientation: [0.0, 0.0, 0.0, 3.0],
            }),
            ..posed(3)
        };
        for (bad, why) in [
            (measurement(3, 0.01), "tool_pose is missing"),
            (not_rotation, "unit quaternion"),
        ] {
            match client.step(base, &bad, STEP_TIMEOUT).await {
                Err(ClientError::Rejected { code, message }) => {
                    assert_eq!(code, ErrorCode::InvalidInput, "{message}");
                    assert!(message.contains(why), "{door}: {message}");
                }
                other => panic!("{door}: {other:?}"),
            }
        }
        let info = client.state(base).await.unwrap();
        assert_eq!((info.steps, info.rejected), (3, 2), "{door}");
        let r = client.step(base, &posed(3), STEP_TIMEOUT).await.unwrap();
        assert_eq!(
            (r.status, r.frame),
            (StepStatus::Tracking, TwistFrame::Base)
        );
        // The camera session does not read a tool pose.
        client
            .step(&ids[0], &measurement(3, 0.01), STEP_TIMEOUT)
            .await
            .unwrap();
    }
    // A frame that is none, a hand-eye rotation that is none: refused through both doors,
    // naming the field.
    let session = zenoh.zenoh_transport().unwrap().session().clone();
    let json = serde_json::to_value(in_frame("fr-bad", TwistFrame::Tool)).unwrap();
    let with = |pointer: &str, value: serde_json::Value| {
        let mut j = json.clone();
        *j.pointer_mut(pointer).unwrap() = value;
        j.to_string()
    };
    for (field, body) in [
        ("twist_frame", with("/twist_frame", "flange".into())),
        ("velocity_frame", {
            let mut j = json.clone();
            j["velocity_frame"] = "world".into();
            j.to_string()
        }),
        (
            "hand_eye",
            with("/hand_eye/orientation", serde_json::json!([0, 0, 0, 0])),
        ),
    ] {
        let (status, reply) = raw(&running.http, "POST", "/v1/sessions", JSON, &body).await;
        assert_eq!(
            (status, code_of(&reply).as_str()),
            (422, "invalid_config"),
            "{body}"
        );
        assert!(reply.contains(field), "{field}: {reply}");
        let over_zenoh = zenoh_query_code(&session, "servo/sessions/fr-bad/config", &body).await;
        assert_eq!(over_zenoh, Some(ErrorCode::InvalidConfig), "{field}");
    }
    compact.close().await;
    zenoh.close().await;
    running.service.shutdown().await.unwrap();
}

/// A pan-tilt unit (rotation about x and y only) asked to come closer: the image must grow
/// about its centre, which no pan or tilt does, so the law acts on none of the error. It
/// says `tracking` for 24 steps, then `stalled`, through both doors; `/metrics` counts the
/// stalled steps; a new set-point it can reach starts it again.
#[tokio::test(flavor = "multi_thread")]
async fn a_task_the_axes_cannot_do_is_reported_stalled() {
    use proto::Axis;
    let running = start(|_| {}).await;
    let http = Client::http(&running.http, None).unwrap();
    let zenoh = zenoh_client(&running.zenoh).await;
    let (cx, cy) = (camera().cx, camera().cy);
    let nearer: Vec<[f64; 2]> = scene(0.0)
        .iter()
        .map(|p| [cx + 1.05 * (p[0] - cx), cy + 1.05 * (p[1] - cy)])
        .collect();
    for (id, client) in [("pt-h", &http), ("pt-z", &zenoh)] {
        let mut c = config(id);
        c.axes = vec![Axis::AngularX, Axis::AngularY];
        c.setpoint = Some(nearer.clone());
        // A law with no estimates to freeze, the scene's depth as its guess.
        c.law = proto::LawConfig::FixedDepth {
            depth: 0.4,
            at: proto::InteractionAt::Current,
        };
        client.create(&c).await.unwrap();
        let mut statuses = Vec::new();
        for seq in 0..30 {
            let r = client
                .step(id, &measurement(seq, 0.0), STEP_TIMEOUT)
                .await
                .unwrap();
            statuses.push(r.status);
        }
        let n = servo_law::STALL_STEPS as usize;
        assert!(
            statuses[..n - 1].iter().all(|s| *s == StepStatus::Tracking),
            "{id}: {statuses:?}"
        );
        assert!(
            statuses[n - 1..].iter().all(|s| *s == StepStatus::Stalled),
            "{id}: {statuses:?}"
        );
        // A set-point a tilt can reach: the image moved up.
        let up: Vec<[f64; 2]> = scene(0.0).iter().map(|p| [p[0], p[1] - 5.0]).collect();
        client
            .set_setpoint(id, &proto::Setpoint::points(up))
            .await
            .unwrap();
        let r = client
            .step(id, &measurement(30, 0.0), STEP_TIMEOUT)
            .await
            .unwrap();
        assert_eq!(r.status, StepStatus::Tracking, "{id}");
    }
    let metrics = raw(&running.http, "GET", "/metrics", "", "").await.1;
    assert!(
        metrics.contains("servo_stalled_steps_total 12"),
        "6 stalled steps a door: {metrics}"
    );
    zenoh.close().await;
    running.service.shutdown().await.unwrap();
}
