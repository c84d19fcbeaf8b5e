//! A service in process with ownership on a real etcd member on loopback (Debian's
//! `etcd-server`): a session steps only once it is claimed on the store, its epoch is the
//! revision of that write, its key goes when it is deleted, one whose key another service
//! holds is given up, and a service restarted within its old lease waits for that lease
//! before it commands. The faults between several services are in tests/tests/ownership.rs.

mod support;

use std::process::{Child, Stdio};
use std::time::Duration;

use base64::Engine as _;
use base64::engine::general_purpose::STANDARD as B64;
use servo_client::{Client, ClientError};
use support::ros2;
use support::*;

/// One etcd member, killed when dropped.
struct Etcd {
    child: Child,
    url: String,
    dir: std::path::PathBuf,
}

impl Drop for Etcd {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

async fn etcd() -> Etcd {
    let (client, peer) = (free_port(), free_port());
    let dir = std::env::temp_dir().join(format!("servo-etcd-{}-{client}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let url = format!("http://127.0.0.1:{client}");
    let peer_url = format!("http://127.0.0.1:{peer}");
    let child =
        servo_testkit::etcd_member("one", &dir, &url, &peer_url, &format!("one={peer_url}"))
            .stderr(Stdio::null())
            .spawn()
            .expect("etcd starts (Debian's etcd-server; tests/install-deps.sh installs it)");
    let etcd = Etcd { child, url, dir };
    let up = eventually(Duration::from_secs(20), async || {
        tokio::net::TcpStream::connect(etcd.url.trim_start_matches("http://"))
            .await
            .is_ok()
            && raw(&etcd.url, "GET", "/health", "", "")
                .await
                .1
                .contains("true")
    })
    .await;
    assert!(up, "etcd up");
    etcd
}

/// A call of etcd's JSON gateway.
async fn call(etcd: &Etcd, path: &str, body: serde_json::Value) -> serde_json::Value {
    let (status, text) = raw(
        &etcd.url,
        "POST",
        path,
        "Content-Type: application/json\r\n",
        &body.to_string(),
    )
    .await;
    assert_eq!(status, 200, "{path}: {text}");
    serde_json::from_str(&text).expect("etcd answers JSON")
}

/// The key and its value, lease and revision, if it is there.
async fn key(etcd: &Etcd, key: &str) -> Option<(String, String, u64)> {
    let v = call(
        etcd,
        "/v3/kv/range",
        serde_json::json!({ "key": B64.encode(key) }),
    )
    .await;
    let kv = v["kvs"].get(0)?;
    let value = String::from_utf8(B64.decode(kv["value"].as_str()?).ok()?).ok()?;
    let lease = kv["lease"].as_str().unwrap_or("0").to_string();
    let revision = kv["mod_revision"].as_str()?.parse().ok()?;
    Some((value, lease, revision))
}

async fn on_etcd(etcd: &Etcd, id: &str) -> Running {
    let url = etcd.url.clone();
    let id = id.to_string();
    let running = start(move |s| {
        s.cluster.service_id = Some(id);
        s.cluster.etcd = vec![url];
        s.cluster.lease = 1;
    })
    .await;
    let leased = eventually(Duration::from_secs(10), async || {
        metric(&running.http, "servo_commanding").await == Some(1.0)
    })
    .await;
    assert!(leased, "leased on etcd");
    running
}

async fn step(client: &Client, id: &str, seq: u64) -> Result<proto::StepResult, ClientError> {
    client
        .step(id, &measurement(seq, 0.02), Duration::from_secs(2))
        .await
}

#[tokio::test(flavor = "multi_thread")]
async fn a_session_is_claimed_on_the_store_at_the_revision_its_twists_carry() {
    let etcd = etcd().await;
    let a = on_etcd(&etcd, "a").await;
    let http = Client::http(&a.http, None).unwrap();
    let (service_key, ..) = key(&etcd, "servo/services/a")
        .await
        .expect("the service's key");
    assert_eq!(service_key, "a");

    http.create(&config("arm")).await.unwrap();
    let claimed = eventually(Duration::from_secs(5), async || {
        key(&etcd, "servo/owners/arm").await.is_some()
    })
    .await;
    assert!(claimed, "claimed on the store");
    let (owner, lease, revision) = key(&etcd, "servo/owners/arm").await.unwrap();
    assert_eq!(owner, "a");
    assert_ne!(lease, "0", "on the service's lease");
    let info = http.state("arm").await.unwrap();
    assert_eq!(
        info.epoch, revision,
        "the epoch is the revision of the claim"
    );
    // Stepped over zenoh, its twist carries that epoch.
    let robot = zenoh_client(&a.zenoh).await;
    let z = robot.zenoh_transport().unwrap().session().clone();
    let twists = z
        .declare_subscriber("servo/sessions/arm/twist")
        .await
        .unwrap();
    robot
        .step("arm", &measurement(1, 0.02), STEP_TIMEOUT)
        .await
        .unwrap();
    let sample = tokio::time::timeout(Duration::from_secs(2), twists.recv_async())
        .await
        .unwrap()
        .unwrap();
    let bytes = sample.attachment().unwrap().to_bytes();
    let (epoch, service) = proto::twist_attachment::decode(&bytes).unwrap();
    assert_eq!((epoch, service), (revision, "a"));

    let health: serde_json::Value =
        serde_json::from_str(&raw(&a.http, "GET", "/healthz", "", "").await.1).unwrap();
    assert_eq!(health["status"], "ok");
    assert_eq!(health["ownership"]["store"], "leased");
    assert_eq!(health["ownership"]["owned"], 1);
    assert!(
        health["ownership"]["lease_left_s"].as_f64().unwrap() > 0.5,
        "{health}"
    );

    // Deleted: its key goes with it.
    http.delete("arm").await.unwrap();
    let gone = eventually(Duration::from_secs(5), async || {
        key(&etcd, "servo/owners/arm").await.is_none()
    })
    .await;
    assert!(gone, "the key of a deleted session is deleted");
    robot.close().await;
    a.service.shutdown().await.unwrap();
    // A service that stops revokes its lease: its key goes at once.
    assert!(key(&etcd, "servo/services/a").await.is_none());
}

#[tokio::test(flavor = "multi_thread")]
async fn a_session_another_service_owns_on_the_store_is_given_up() {
    let etcd = etcd().await;
    // Another service's claim of `taken`, on a lease of its own.
    let lease = call(&etcd, "/v3/lease/grant", serde_json::json!({ "TTL": "30" })).await["ID"]
        .as_str()
        .unwrap()
        .to_string();
    call(
        &etcd,
        "/v3/kv/put",
        serde_json::json!({
            "key": B64.encode("servo/owners/taken"),
            "value": B64.encode("elsewhere"),
            "lease": lease,
        }),
    )
    .await;
    let a = on_etcd(&etcd, "a").await;
    let http = Client::http(&a.http, None).unwrap();
    http.create(&config("taken")).await.unwrap();
    http.create(&config("free")).await.unwrap();
    let given_up = eventually(Duration::from_secs(5), async || {
        http.state("taken").await.is_err()
    })
    .await;
    assert!(given_up, "a session another service owns is given up here");
    await_metric(&a.http, "servo_yielded_total", 1.0).await;
    assert_eq!(
        key(&etcd, "servo/owners/taken").await.unwrap().0,
        "elsewhere"
    );
    // The other one is this service's, and steps.
    let free = eventually(Duration::from_secs(5), async || {
        step(&http, "free", 1).await.is_ok()
    })
    .await;
    assert!(free, "{:?}", step(&http, "free", 2).await);
    a.service.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread")]
async fn a_service_restarted_within_its_lease_waits_for_it_and_a_step_before_is_refused() {
    let etcd = etcd().await;
    let dir = std::env::temp_dir().join(format!("servo-own-restart-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let store = dir.join("sessions.redb");
    // The session in the service's store, from an earlier run.
    let path = store.clone();
    let before = start(move |s| s.store.path = Some(path)).await;
    Client::http(&before.http, None)
        .unwrap()
        .create(&config("arm"))
        .await
        .unwrap();
    before.service.shutdown().await.unwrap();
    // That earlier run of `a` died a moment ago: its claim is still on its lease (2 s).
    let old = call(&etcd, "/v3/lease/grant", serde_json::json!({ "TTL": "2" })).await["ID"]
        .as_str()
        .unwrap()
        .to_string();
    let put = call(
        &etcd,
        "/v3/kv/put",
        serde_json::json!({
            "key": B64.encode("servo/owners/arm"),
            "value": B64.encode("a"),
            "lease": old,
        }),
    )
    .await;
    let first: u64 = put["header"]["revision"].as_str().unwrap().parse().unwrap();

    let (url, path) = (etcd.url.clone(), store.clone());
    let a = start(move |s| {
        s.cluster.service_id = Some("a".into());
        s.cluster.etcd = vec![url];
        s.cluster.lease = 1;
        s.store.path = Some(path);
    })
    .await;
    let http = Client::http(&a.http, None).unwrap();
    assert_eq!(
        http.state("arm").await.unwrap().epoch,
        0,
        "restored, not claimed"
    );
    match step(&http, "arm", 2).await {
        Err(ClientError::Rejected { code, message }) => {
            assert_eq!(code, proto::ErrorCode::NotOwner, "{message}");
        }
        other => panic!("stepped before its claim was decided: {other:?}"),
    }
    let claimed = eventually(Duration::from_secs(5), async || {
        step(&http, "arm", 3).await.is_ok()
    })
    .await;
    assert!(claimed, "claimed once the old lease expired");
    let (owner, lease, second) = key(&etcd, "servo/owners/arm").await.unwrap();
    assert_eq!(owner, "a");
    assert_ne!(lease, old, "on the new lease");
    assert!(second > first, "a new epoch: {second} after {first}");
    assert_eq!(http.state("arm").await.unwrap().epoch, second);
    assert!(metric(&a.http, "servo_fenced_steps_total").await.unwrap() >= 1.0);
    a.service.shutdown().await.unwrap();
    let _ = std::fs::remove_dir_all(&dir);
}

/// One polygon of the session's scene on the features topic, numbered `seq`.
async fn put_polygon(z: &zenoh::Session, seq: i64) {
    let stamp = proto::ros2::Time {
        sec: 1,
        nanosec: seq as u32,
    };
    z.put(ros2::FEATURES_KEY, ros2::polygon(&scene(0.02), stamp))
        .attachment(ros2::attachment(seq))
        .await
        .unwrap();
}

#[tokio::test(flavor = "multi_thread")]
async fn a_fenced_service_puts_no_twist_on_the_ros2_topic() {
    let mut etcd = etcd().await;
    let a = on_etcd(&etcd, "a").await;
    let http = Client::http(&a.http, None).unwrap();
    let mut c = config("ros");
    c.ros2 = Some(ros2::ros2(proto::Ros2Distro::Jazzy));
    http.create(&c).await.unwrap();
    let robot = zenoh_client(&a.zenoh).await;
    let z = robot.zenoh_transport().unwrap().session().clone();
    let twists = z.declare_subscriber(ros2::TWIST_KEY).await.unwrap();
    // Commanding: a polygon gives a TwistStamped (once the node and the claim are up).
    let mut seq = 0;
    let commanded = eventually(Duration::from_secs(5), async || {
        seq += 1;
        put_polygon(&z, seq).await;
        tokio::time::timeout(Duration::from_millis(300), twists.recv_async())
            .await
            .is_ok()
    })
    .await;
    assert!(commanded, "a twist on the ROS 2 topic");
    // The store gone: once fenced, polygons go on coming and nothing is published.
    let _ = etcd.child.kill();
    let _ = etcd.child.wait();
    let fenced = eventually(Duration::from_secs(3), async || {
        raw(&a.http, "GET", "/healthz", "", "")
            .await
            .1
            .contains("\"fenced\"")
    })
    .await;
    assert!(fenced, "fenced once the lease could have expired");
    while twists.try_recv().ok().flatten().is_some() {}
    for _ in 0..10 {
        seq += 1;
        put_polygon(&z, seq).await;
        tokio::time::sleep(Duration::from_millis(40)).await;
    }
    let late = tokio::time::timeout(Duration::from_millis(300), twists.recv_async()).await;
    assert!(
        late.is_err(),
        "a fenced service published a twist on the ROS 2 topic"
    );
    assert!(metric(&a.http, "servo_fenced_steps_total").await.unwrap() >= 10.0);
    robot.close().await;
    a.service.shutdown().await.unwrap();
}
