//! Every decoder of bytes from the network, fed arbitrary and damaged bytes all the way into
//! the engine, as the doors do: JSON configurations, measurements, set-points and history
//! queries (`payload::decode`), compact measurements, CDR `PolygonStamped` and rmw_zenoh
//! attachments, replicas (made whole with arbitrary values, and damaged as bytes), and
//! camera frames (the header, then PNG or raw pixels). None panics; what is refused changes nothing; the session
//! still steps a good measurement afterwards. (The coverage-guided runs of the same decoders
//! are `fuzz/`, docs/security.md.)

use std::sync::Arc;

use proptest::prelude::*;
use proto::compact::Reply;
use proto::frame::{FrameHeader, ImageEncoding};
use proto::ros2::{Attachment, PolygonStamped};
use proto::{HistoryQuery, Measurement, Replica, Replication, SessionConfig, Setpoint};
use servo_server::engine::{Engine, EngineLimits};
use servo_server::frames::{Frame, Frames};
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
        setpoint_bytes in bytes_or_damaged(json(&Setpoint::points(scene(0.1)))),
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
            && engine.set_setpoint("s", &s).is_err()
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

    /// A camera frame as zenoh carries it (header, then PNG or raw pixels), damaged,
    /// through the frame pipeline: a header that decodes encodes back to the same bytes; a
    /// refused frame leaves the session as it was; points still step it after.
    #[test]
    fn camera_frames(
        bytes in prop_oneof![
            prop::collection::vec(any::<u8>(), 0..512),
            damaged(frame_payload(ImageEncoding::Png)),
            damaged(frame_payload(ImageEncoding::Mono8)),
        ],
    ) {
        let (engine, frames) = camera_engine();
        let before = fingerprint(&engine);
        match FrameHeader::decode(&bytes) {
            Ok((header, image)) => {
                let again = header.encode(image);
                prop_assert_eq!(FrameHeader::decode(&again).unwrap(), (header.clone(), image));
                let (tx, rx) = tokio::sync::oneshot::channel();
                let frame = Frame { header, image: image.to_vec().into() };
                frames.submit("s", frame, Some(tx)).unwrap();
                let outcome = rx.blocking_recv().expect("every frame is answered");
                if let Err(e) = outcome {
                    prop_assert!(!e.to_string().is_empty());
                    prop_assert_eq!(fingerprint(&engine).0, before.0);
                }
            }
            Err(e) => {
                prop_assert!(!e.to_string().is_empty());
                prop_assert_eq!(fingerprint(&engine), before);
            }
        }
        frames.stop();
        still_steps(&engine, u64::MAX);
    }
}

/// What the frame property damages is a frame the session steps on: its tag found, its
/// corners in order.
#[test]
fn the_frame_the_property_damages_steps_its_session() {
    for encoding in [ImageEncoding::Png, ImageEncoding::Mono8] {
        let (engine, frames) = camera_engine();
        let payload = frame_payload(encoding);
        let (header, image) = FrameHeader::decode(&payload).unwrap();
        let (tx, rx) = tokio::sync::oneshot::channel();
        let frame = Frame {
            header,
            image: image.to_vec().into(),
        };
        frames.submit("s", frame, Some(tx)).unwrap();
        let r = rx.blocking_recv().unwrap().unwrap();
        let found = r.detections.expect("the detections come with the result");
        assert_eq!(found.len(), 1, "{found:?}");
        // Tag 0 drawn upright from (12, 4), 4 px a module: its black square's top-left
        // corner is at (15.5, 7.5) in pixel-centre coordinates.
        let [x, y] = found[0].corners[0];
        assert!((x - 15.5).abs() < 0.3 && (y - 7.5).abs() < 0.3, "{found:?}");
        assert_eq!(engine.info("s").unwrap().steps, 1);
        frames.stop();
    }
}

/// A session `s` that takes frames (tags 0 and 1: the eight points of `config`), and the
/// pipeline that reads them.
fn camera_engine() -> (Arc<Engine>, Arc<Frames>) {
    let engine = Engine::new(EngineLimits::default(), Vec::new(), None, None).unwrap();
    let mut c = config("s");
    c.points = 0;
    c.features = Some(proto::Features::Apriltag(proto::AprilTagFeatures {
        family: "36h11".into(),
        // Tag 1 is never in the frames: its points are out of view.
        tags: vec![
            proto::TagConfig { id: 0, size: 0.05 },
            proto::TagConfig { id: 1, size: 0.05 },
        ],
        centres: false,
        fit_pattern: true,
        seed_depths: true,
    }));
    engine.create(c).unwrap();
    let engine = Arc::new(engine);
    let frames = Frames::start(engine.clone(), 1).unwrap();
    (engine, frames)
}

/// A small frame of tag 0 as zenoh carries it.
fn frame_payload(encoding: ImageEncoding) -> Vec<u8> {
    let (w, h) = (64usize, 48usize);
    // Tag 0's code drawn as 8 x 8 modules of 4 pixels, in a white ring, on grey.
    let family = servo_vision::apriltag::Family::new(servo_vision::FamilyKind::Tag36h11);
    let mut pixels = vec![120u8; w * h];
    for y in 0..h {
        for x in 0..w {
            let (i, j) = ((x as i32 - 12) / 4 - 1, (y as i32 - 4) / 4 - 1);
            if (-1..=8).contains(&i) && (-1..=8).contains(&j) && x >= 12 && y >= 4 {
                pixels[y * w + x] = if family.is_white(0, i, j) { 225 } else { 25 };
            }
        }
    }
    let image = match encoding {
        ImageEncoding::Png => {
            use image::ImageEncoder;
            let mut out = Vec::new();
            image::codecs::png::PngEncoder::new(&mut out)
                .write_image(&pixels, w as u32, h as u32, image::ColorType::L8)
                .unwrap();
            out
        }
        _ => pixels,
    };
    let raw = encoding == ImageEncoding::Mono8;
    FrameHeader {
        seq: 3,
        encoding,
        width: if raw { w as u32 } else { 0 },
        height: if raw { h as u32 } else { 0 },
        stride: 0,
        stamp_ns: Some(12),
        velocity: Some(proto::Twist::ZERO),
        depths: Some(vec![
            Some(0.4),
            None,
            Some(0.5),
            Some(0.45),
            None,
            None,
            None,
            None,
        ]),
        tool_pose: Some(proto::Pose {
            position: [0.1, 0.2, 0.3],
            orientation: [0.0, 0.0, 0.0, 1.0],
        }),
    }
    .encode(&image)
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
