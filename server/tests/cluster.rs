//! Two services in one process on one zenoh network (real sessions on loopback): each
//! session has one owner, a session nobody serves is answered once, a service says where a
//! session it does not serve lives, replicas follow the sessions, and a takeover carries
//! the state a restart would keep.

mod support;

use std::sync::{Arc, Mutex};
use std::time::Duration;

use proto::placement::place;
use servo_client::{Client, ZenohOptions};
use servo_server::settings::Settings;
use support::*;

/// A service with id `id`, connected to `connect`.
async fn member(id: &str, connect: &[&str], customise: impl FnOnce(&mut Settings)) -> Running {
    let (id, connect): (String, Vec<String>) =
        (id.into(), connect.iter().map(|c| c.to_string()).collect());
    start(move |s| {
        s.cluster.service_id = Some(id);
        s.cluster.replicate_interval = 0.05;
        s.zenoh.connect = connect;
        customise(s);
    })
    .await
}

async fn joined(services: &[&Running]) {
    for s in services {
        await_metric(&s.http, "servo_services_live", services.len() as f64).await;
    }
}

async fn client_of(endpoints: &[&str]) -> Client {
    let mut options = ZenohOptions::connect(endpoints[0]);
    options.connect = endpoints.iter().map(|e| e.to_string()).collect();
    Client::zenoh(&options).await.expect("zenoh client")
}

/// An id that placement over `a` and `b` gives to `to`.
fn id_for(to: &str, stem: &str) -> String {
    (0..)
        .map(|i| format!("{stem}{i}"))
        .find(|id| place(id, ["a", "b"]) == Some(to))
        .unwrap()
}

/// How many replies a `get` on `key` gathers from every service.
async fn replies(z: &zenoh::Session, key: &str) -> (usize, usize) {
    let got = z
        .get(key)
        .consolidation(zenoh::query::ConsolidationMode::None)
        .timeout(Duration::from_secs(2))
        .await
        .unwrap();
    let (mut ok, mut err) = (0, 0);
    while let Ok(r) = got.recv_async().await {
        match r.result() {
            Ok(_) => ok += 1,
            Err(_) => err += 1,
        }
    }
    (ok, err)
}

#[tokio::test(flavor = "multi_thread")]
async fn one_service_answers_for_each_session() {
    let a = member("a", &[], |_| {}).await;
    let b = member("b", &[&a.zenoh], |_| {}).await;
    joined(&[&a, &b]).await;
    let robot = client_of(&[&a.zenoh, &b.zenoh]).await;
    let z = robot.zenoh_transport().unwrap().session().clone();

    // A measurement for a session nobody serves: one refusal, from the service placement
    // gives the id to, not one from each.
    let ghost = "ghost";
    let heard: Arc<Mutex<Vec<(String, serde_json::Value)>>> = Arc::default();
    let sink = heard.clone();
    let _sub = z
        .declare_subscriber(proto::keys::twist("servo", ghost))
        .callback(move |s| {
            let from = s
                .attachment()
                .and_then(|a| {
                    let bytes = a.to_bytes();
                    proto::twist_attachment::decode(&bytes).map(|(_, id)| id.to_string())
                })
                .unwrap_or_default();
            let body = serde_json::from_slice(&s.payload().to_bytes()).unwrap_or_default();
            sink.lock().unwrap().push((from, body));
        })
        .await
        .unwrap();
    let m = serde_json::to_vec(&measurement(1, 0.01)).unwrap();
    z.put(proto::keys::features("servo", ghost), m)
        .await
        .unwrap();
    assert!(
        eventually(Duration::from_secs(5), async || !heard
            .lock()
            .unwrap()
            .is_empty())
        .await
    );
    // And no second one: both services hear the same put at once, so another's refusal
    // would come within milliseconds of the first. The window is the claim, many times
    // that; the look fails as soon as a second arrives.
    let second = eventually(Duration::from_millis(500), async || {
        heard.lock().unwrap().len() > 1
    })
    .await;
    assert!(!second, "{:?}", heard.lock().unwrap());
    {
        let heard = heard.lock().unwrap();
        assert_eq!(heard.len(), 1, "{heard:?}");
        assert_eq!(Some(heard[0].0.as_str()), place(ghost, ["a", "b"]));
        assert_eq!(heard[0].1["status"], "rejected");
        assert_eq!(heard[0].1["error"]["code"], "unknown_session");
    }
    let (ok, err) = replies(&z, &proto::keys::state("servo", ghost)).await;
    assert_eq!((ok, err), (0, 1), "one refusal of a query too");

    // A session created over zenoh goes where placement says, and only its owner answers
    // for it.
    for (to, there, other) in [("a", &a, &b), ("b", &b, &a)] {
        let id = id_for(to, "x");
        robot.configure(&id, &config(&id)).await.unwrap();
        let info = robot.state(&id).await.unwrap();
        assert_eq!(info.service.as_deref(), Some(to));
        assert_eq!(replies(&z, &proto::keys::state("servo", &id)).await, (1, 0));
        let r = robot
            .step(&id, &measurement(1, 0.01), STEP_TIMEOUT)
            .await
            .unwrap();
        assert_ne!(r.status, proto::StepStatus::Rejected);

        // The other service says where it lives, over every route, and creates nothing.
        let (status, body) = raw(&other.http, "GET", &format!("/v1/sessions/{id}"), "", "").await;
        assert_eq!(status, 421, "{body}");
        assert!(
            body.contains("served_elsewhere") && body.contains(&there.http),
            "{body}"
        );
        let create = serde_json::to_string(&config(&id)).unwrap();
        let json = "Content-Type: application/json\r\n";
        let (status, body) = raw(&other.http, "POST", "/v1/sessions", json, &create).await;
        assert_eq!(status, 421, "{body}");
        let path = format!("/v1/sessions/{id}");
        let (status, _) = raw(&other.http, "PUT", &path, json, &create).await;
        assert_eq!(status, 421);
        let (status, _) = raw(&other.http, "DELETE", &path, "", "").await;
        assert_eq!(status, 421);
        assert!(other.service.engine.is_empty() || !other.service.engine.has(&id));
        assert!(there.service.engine.has(&id));
    }

    // A user who addresses a service over HTTP creates the session there, whatever
    // placement would say; every list, from either door of either service, has them all.
    let mine = id_for("b", "y");
    let created = serde_json::to_string(&config(&mine)).unwrap();
    let (status, body) = raw(
        &a.http,
        "POST",
        "/v1/sessions",
        "Content-Type: application/json\r\n",
        &created,
    )
    .await;
    assert_eq!(status, 201, "{body}");
    assert!(a.service.engine.has(&mine));
    let everything = |list: proto::SessionList| {
        list.sessions
            .into_iter()
            .map(|s| (s.id, s.service.unwrap_or_default()))
            .collect::<Vec<_>>()
    };
    let from_a = everything(Client::http(&a.http, None).unwrap().list().await.unwrap());
    let from_b = everything(Client::http(&b.http, None).unwrap().list().await.unwrap());
    let from_zenoh = everything(robot.list().await.unwrap());
    assert_eq!(from_a.len(), 3, "{from_a:?}");
    assert_eq!(from_a, from_b);
    assert_eq!(from_a, from_zenoh);
    assert!(from_a.contains(&(mine, "a".to_string())));

    robot.close().await;
    b.service.shutdown().await.unwrap();
    a.service.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread")]
async fn a_takeover_carries_the_state_and_a_deleted_session_stays_deleted() {
    let a = member("a", &[], |_| {}).await;
    let b = member("b", &[&a.zenoh], |_| {}).await;
    joined(&[&a, &b]).await;
    let robot = client_of(&[&a.zenoh, &b.zenoh]).await;
    // Who sent each twist of "keep", under which epoch, as a plain zenoh subscriber sees it.
    let senders: Arc<Mutex<Vec<(u64, String)>>> = Arc::default();
    let sink = senders.clone();
    let _watch = robot
        .zenoh_transport()
        .unwrap()
        .session()
        .declare_subscriber(proto::keys::twist("servo", "keep"))
        .callback(move |s| {
            let bytes = s.attachment().map(|a| a.to_bytes().into_owned());
            if let Some((epoch, id)) = bytes.as_deref().and_then(proto::twist_attachment::decode) {
                sink.lock().unwrap().push((epoch, id.to_string()));
            }
        })
        .await
        .unwrap();
    let http_a = Client::http(&a.http, None).unwrap();
    for id in ["keep", "gone"] {
        http_a.create(&config(id)).await.unwrap();
    }
    for seq in 1..=20 {
        robot
            .step("keep", &measurement(seq, 0.02 / seq as f64), STEP_TIMEOUT)
            .await
            .unwrap();
    }
    let new_point = scene(0.001);
    http_a
        .set_setpoint("keep", &proto::Setpoint::points(new_point.clone()))
        .await
        .unwrap();
    await_metric(&b.http, "servo_replicas_held", 2.0).await;
    http_a.delete("gone").await.unwrap();
    await_metric(&b.http, "servo_replicas_held", 1.0).await;
    // One more step just before a stops, sooner than a replication interval would carry it:
    // a service that stops on purpose hands over everything.
    robot
        .step("keep", &measurement(21, 0.0005), STEP_TIMEOUT)
        .await
        .unwrap();
    let last = http_a.state("keep").await.unwrap();
    assert_eq!(last.steps, 21);

    // a stops; b takes over what a served, and only that.
    a.service.shutdown().await.unwrap();
    await_metric(&b.http, "servo_takeovers_total", 1.0).await;
    let http_b = Client::http(&b.http, None).unwrap();
    let taken = http_b.state("keep").await.unwrap();
    assert_eq!(taken.steps, last.steps);
    assert_eq!(
        taken.depths, last.depths,
        "the estimates came along exactly"
    );
    assert_eq!(taken.setpoint, Some(new_point));
    assert_eq!(taken.config.law, last.config.law);
    assert_eq!((taken.epoch, taken.service.as_deref()), (1, Some("b")));
    assert!(matches!(
        http_b.state("gone").await,
        Err(servo_client::ClientError::UnknownSession(_))
    ));
    // The robot goes on with the same id and keys.
    let r = robot
        .step("keep", &measurement(22, 0.0), STEP_TIMEOUT)
        .await
        .unwrap();
    assert_ne!(r.status, proto::StepStatus::Rejected);
    assert_eq!(http_b.state("keep").await.unwrap().steps, 22);
    // Its twists said a, epoch 0, then b, epoch 1; the robot dropped none.
    let seen = senders.lock().unwrap().clone();
    assert_eq!(seen.len(), 22, "{seen:?}");
    assert!(
        seen[..21].iter().all(|(e, s)| (*e, s.as_str()) == (0, "a")),
        "{seen:?}"
    );
    assert_eq!(seen[21], (1, "b".to_string()));
    assert_eq!(robot.zenoh_transport().unwrap().stale_twists(), 0);

    robot.close().await;
    b.service.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread")]
async fn a_service_back_with_an_old_copy_gives_it_up() {
    let dir = std::env::temp_dir().join(format!("servo-cluster-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let store = dir.join("a.redb");
    let with_store = |s: &mut Settings| s.store.path = Some(store.clone());
    let a = member("a", &[], with_store).await;
    let b = member("b", &[&a.zenoh], |_| {}).await;
    joined(&[&a, &b]).await;
    Client::http(&a.http, None)
        .unwrap()
        .create(&config("arm"))
        .await
        .unwrap();
    await_metric(&b.http, "servo_replicas_held", 1.0).await;
    a.service.shutdown().await.unwrap();
    await_metric(&b.http, "servo_takeovers_total", 1.0).await;

    // a comes back from its store where b cannot see it at first (a new endpoint nobody
    // connects to): it serves its old copy, at epoch 0.
    let back = member("a", &[], with_store).await;
    assert!(back.service.engine.has("arm"));
    // Then a peer joins both, and zenoh's gossip connects them: two owners, and the one
    // with the older epoch gives the session up.
    let robot = client_of(&[&back.zenoh, &b.zenoh]).await;
    let settled = eventually(Duration::from_secs(20), async || {
        !back.service.engine.has("arm")
    })
    .await;
    assert!(settled, "the old copy was not given up");
    await_metric(&back.http, "servo_yielded_total", 1.0).await;
    await_metric(&b.http, "servo_yielded_total", 0.0).await;
    assert!(b.service.engine.has("arm"));
    let info = robot.state("arm").await.unwrap();
    assert_eq!((info.service.as_deref(), info.epoch), (Some("b"), 1));

    robot.close().await;
    back.service.shutdown().await.unwrap();
    b.service.shutdown().await.unwrap();
    let _ = std::fs::remove_dir_all(&dir);
}
