//! Every decoder of bytes from the network, fed arbitrary and damaged bytes all the way into
//! the engine, as the doors do: JSON configurations, measurements, set-points and history
//! queries (`payload::decode`), compact measurements, CDR `PolygonStamped` and rmw_zenoh
//! attachments, and replicas (made whole with arbitrary values, and damaged as bytes). None panics; what is refused changes nothing; the session
//! still steps a good measurement afterwards. (The coverage-guided runs of the same decoders
//! are `fuzz/`, docs/security.md.)

use std::sync::Arc;

use proptest::prelude::*;
use proto::compact::Reply;
use proto::ros2::{Attachment, PolygonStamped};
use proto::{HistoryQuery, Measurement, Replica, Replication, SessionConfig, Setpoint};
use servo_server::engine::{Engine, EngineLimits};
use servo_server::payload;

mod support;
use support::{config, measurement, scene};

fn engine() -> Arc<Engine> {
    let engine = Engine::new(EngineLimits::default(), Vec::new(), None, None).unwrap();
    engine.create(config("s")).unwrap();
    Arc::new(engine)
}

/// A valid encoding with a few bytes overwritten, and cut short or extended.
fn damaged(valid: Vec<u8>) -> impl Strategy<Value = Vec<u8>> {
    let len = valid.len();
    (
        prop::collection::vec((0..len, any::<u8>()), 0..6),
        prop_oneof![
            Just(None),
            (0..len).prop_map(Some),
            (len..len + 64).prop_map(Some)
        ],
    )
        .prop_map(move |(writes, end)| {
            let mut bytes = valid.clone();
            for (at, value) in writes {
                bytes[at] = value;
            }
            if let Some(end) = end {
                bytes.resize(end, b'9');
            }
            bytes
        })
}

fn bytes_or_damaged(valid: Vec<u8>) -> impl Strategy<Value = Vec<u8>> {
    prop_oneof![prop::collection::vec(any::<u8>(), 0..512), damaged(valid)]
}

/// What the operator would see change in session `s`.
fn fingerprint(engine: &Engine) -> (u64, Option<Vec<[f64; 2]>>, usize) {
    let info = engine.info("s").unwrap();
    (info.steps, info.config.setpoint, info.config.points)
}

/// The session still steps: the engine was not left broken.
fn still_steps(engine: &Engine, seq: u64) {
    let r = engine.step("s", &measurement(seq, 0.01));
    assert!(r.is_ok(), "{r:?}");
}

fn json<T: serde::Serialize>(v: &T) -> Vec<u8> {
    serde_json::to_vec(v).unwrap()
}

/// The replica a service sends of a session it serves, with estimates.
fn sane_replica() -> Replica {
    let mut c = config("r");
    c.law = proto::LawConfig::Observer(Default::default());
    Replica {
        id: "r".into(),
        config: Some(c),
        inverse_depths: Some(vec![2.5; 8]),
        steps: 40,
        epoch: 2,
        service: "b".into(),
        http: Some("http://127.0.0.1:1".into()),
    }
}

/// A replica with arbitrary values where a peer could put them: its id (valid or not, or
/// the id of the session the engine has), the configuration's point count, gain and law,
/// the estimates (any length, any double), the step count and the epoch (to their limits).
fn replica() -> impl Strategy<Value = Replica> {
    let id = prop_oneof![
        Just("r".to_string()),
        Just("s".to_string()),
        "[a-z0-9./ *]{0,70}"
    ];
    let law = prop_oneof![
        Just(proto::LawConfig::KnownDepth),
        Just(proto::LawConfig::Observer(Default::default())),
        Just(proto::LawConfig::Adaptive(Default::default())),
        (-1.0f64..2.0).prop_map(|depth| proto::LawConfig::FixedDepth {
            depth,
            at: proto::InteractionAt::Current,
        }),
    ];
    let depth = prop_oneof![0.01f64..50.0, any::<f64>()];
    (
        id,
        prop_oneof![Just(8usize), 0usize..300],
        prop_oneof![Just(0.1f64), any::<f64>()],
        law,
        prop::option::of(prop::collection::vec(depth, 0..12)),
        any::<u64>(),
        prop_oneof![Just(0u64), Just(u64::MAX), any::<u64>()],
        any::<bool>(),
    )
        .prop_map(
            |(id, points, sigma, law, inverse_depths, steps, epoch, with_config)| {
                let mut c = config(&id);
                c.points = points;
                c.sigma = sigma;
                c.law = law;
                Replica {
                    config: with_config.then_some(c),
                    id,
                    inverse_depths,
                    steps,
                    epoch,
                    service: "b".into(),
                    http: None,
                }
            },
        )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(3000))]

    #[test]
    fn measurements_as_json(bytes in bytes_or_damaged(json(&measurement(5, 0.02)))) {
        let engine = engine();
        let before = fingerprint(&engine);
        match payload::decode::<Measurement>(&bytes) {
            Ok(m) => {
                let seq = m.seq;
                if engine.step("s", &m).is_err() {
                    prop_assert_eq!(fingerprint(&engine).0, before.0);
                }
                still_steps(&engine, seq.saturating_add(1).max(1_000_000));
            }
            Err(e) => {
                prop_assert!(!e.to_string().is_empty());
                prop_assert_eq!(fingerprint(&engine), before);
                still_steps(&engine, 1);
            }
        }
    }

    #[test]
    fn measurements_compact(bytes in bytes_or_damaged(
        measurement(5, 0.02).to_compact(Reply::Compact).unwrap()
    )) {
        let engine = engine();
        let before = fingerprint(&engine);
        match Measurement::from_compact(&bytes) {
            Ok((m, _)) => {
                if engine.step("s", &m).is_err() {
                    prop_assert_eq!(fingerprint(&engine).0, before.0);
                }
            }
            Err(_) => prop_assert_eq!(fingerprint(&engine), before),
        }
        still_steps(&engine, u64::MAX);
    }

    #[test]
    fn configurations_and_set_points(
        config_bytes in bytes_or_damaged(json(&config("t"))),
        setpoint_bytes in bytes_or_damaged(json(&Setpoint { points: scene(0.1) })),
    ) {
        let engine = engine();
        let before = fingerprint(&engine);
        if let Ok(c) = payload::decode::<SessionConfig>(&config_bytes) {
            match engine.create(c) {
                Ok(info) => prop_assert!(engine.has(&info.id) && engine.len() == 2),
                Err(_) => prop_assert_eq!(engine.len(), 1),
            }
        }
        if let Ok(s) = payload::decode::<Setpoint>(&setpoint_bytes)
            && engine.set_setpoint("s", &s.points).is_err()
        {
            prop_assert_eq!(fingerprint(&engine).1, before.1);
        }
        prop_assert_eq!(fingerprint(&engine).2, before.2);
        still_steps(&engine, 1);
    }

    #[test]
    fn history_queries(query in bytes_or_damaged(json(&HistoryQuery { last: Some(5) }))) {
        let engine = engine();
        if let Ok(q) = payload::decode::<HistoryQuery>(&query) {
            let _ = engine.history("s", q.last.unwrap_or(10));
        }
        still_steps(&engine, 1);
    }

    /// Replicas of every shape, as another service (or one that pretends to be) sends
    /// them: whole, with arbitrary values in their fields, and as damaged bytes. Each is
    /// taken over as the session it describes, or refused and leaves nothing.
    #[test]
    fn replicas(
        structured in replica(),
        bytes in bytes_or_damaged(json(&Replication {
            service: "b".into(),
            replicas: vec![sane_replica()],
            deleted: vec!["s".into()],
        })),
    ) {
        let engine = engine();
        let from_bytes = serde_json::from_slice::<Replication>(&bytes)
            .map(|r| r.replicas)
            .unwrap_or_default();
        for replica in std::iter::once(structured).chain(from_bytes) {
            let (id, steps, epoch) = (replica.id.clone(), replica.steps, replica.epoch);
            let before = engine.len();
            let here = engine.has(&id);
            match engine.adopt(replica) {
                Ok(true) => {
                    prop_assert!(!here && engine.len() == before + 1);
                    let info = engine.info(&id).unwrap();
                    prop_assert_eq!(info.steps, steps);
                    prop_assert_eq!(info.epoch, epoch.saturating_add(1));
                    prop_assert!(info.depths.iter().flatten().all(|z| z.is_finite() && *z > 0.0));
                    // The session taken over steps like any other (depths for a law that
                    // needs them, which the others check and do not use).
                    let mut m = measurement(0, 0.01);
                    m.depths = Some(vec![Some(0.4); m.points.len()]);
                    if info.config.points == m.points.len() && info.setpoint.is_some() {
                        prop_assert!(engine.step(&id, &m).is_ok());
                    }
                }
                Ok(false) => prop_assert!(here && engine.len() == before),
                Err(e) => {
                    prop_assert!(!e.to_string().is_empty());
                    prop_assert_eq!(engine.len(), before);
                }
            }
        }
        still_steps(&engine, 1);
    }

    #[test]
    fn ros2_polygons_and_attachments(
        cdr in prop::collection::vec(any::<u8>(), 0..512),
        attachment in prop::collection::vec(any::<u8>(), 0..64),
    ) {
        if let Ok(p) = PolygonStamped::decode(&cdr) {
            let mut again = Vec::new();
            p.encode(&mut again);
            prop_assert!(PolygonStamped::decode(&again).is_ok());
        }
        if let Ok(a) = Attachment::decode(&attachment) {
            prop_assert_eq!(Attachment::decode(&a.encode()).unwrap().encode(), a.encode());
        }
    }
}

/// What the property above varies from: a replica a service sends is taken over, with its
/// estimates, steps and epoch; the same one twice is taken once.
#[test]
fn a_sane_replica_is_taken_over_once() {
    let engine = engine();
    assert!(engine.adopt(sane_replica()).unwrap());
    let info = engine.info("r").unwrap();
    assert_eq!((info.steps, info.epoch), (40, 3));
    assert!(
        info.depths
            .iter()
            .all(|z| z.is_some_and(|z| (z - 0.4).abs() < 1e-9))
    );
    assert!(!engine.adopt(sane_replica()).unwrap());
    assert_eq!(engine.len(), 2);
}

/// Over real zenoh: a measurement, a set-point or a query payload over the bound is refused
/// as `too_large` before it is read (a zero twist, or an error reply), and changes nothing.
#[tokio::test(flavor = "multi_thread")]
async fn payloads_over_the_bound_are_refused_unread() {
    use proto::{ErrorCode, StepStatus};
    let running = support::start(|_| {}).await;
    let client = support::zenoh_client(&running.zenoh).await;
    client.create(&config("big")).await.unwrap();
    let mut results = client.subscribe("big").await.unwrap();
    let z = client.zenoh_transport().unwrap().session();
    let huge = vec![b' '; payload::MAX_ZENOH_PAYLOAD + 1];
    let next = async |results: &mut servo_client::TwistStream| {
        tokio::time::timeout(support::STEP_TIMEOUT, results.next())
            .await
            .expect("an answer")
            .expect("the stream")
    };
    for key in ["servo/sessions/big/features", "servo/sessions/big/setpoint"] {
        z.put(key, huge.clone()).await.unwrap();
        let r = next(&mut results).await;
        assert_eq!(r.status, StepStatus::Rejected, "{key}");
        assert_eq!(r.twist, proto::Twist::ZERO);
        assert_eq!(r.error.as_ref().unwrap().code, ErrorCode::TooLarge, "{key}");
    }
    let replies = z
        .get("servo/sessions/big/config")
        .payload(huge.clone())
        .await
        .unwrap();
    let reply = replies.recv_async().await.expect("one reply");
    let body: proto::ErrorBody = serde_json::from_slice(
        &reply
            .result()
            .expect_err("an error reply")
            .payload()
            .to_bytes(),
    )
    .unwrap();
    assert_eq!(body.error.code, ErrorCode::TooLarge);
    let info = client.state("big").await.unwrap();
    assert_eq!((info.steps, info.config.setpoint), (0, Some(scene(0.0))));
    // Just under the bound is read (and refused for what it is, not for its size).
    let mut padded = serde_json::to_vec(&measurement(1, 0.01)).unwrap();
    padded.resize(payload::MAX_ZENOH_PAYLOAD, b' ');
    z.put("servo/sessions/big/features", padded).await.unwrap();
    let r = next(&mut results).await;
    assert_eq!(r.seq, Some(1), "{r:?}");
    assert_ne!(r.status, StepStatus::Rejected);
}
