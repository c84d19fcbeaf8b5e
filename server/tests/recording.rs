//! Recording a session to MCAP, end to end: a session with `record = true` servoed through
//! both doors, its file read back and replayed.

mod support;

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use proto::ros2::cdr::TwistStamped;
use servo_law::replay;
use servo_record::{Entry, layout};
use servo_server::engine::{Engine, EngineLimits};
use support::{STEP_TIMEOUT, config, eventually, measurement, start, zenoh_client};

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("servo-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn only_file(dir: &Path) -> PathBuf {
    let files: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    assert_eq!(files.len(), 1, "{files:?}");
    files[0].clone()
}

/// Waits (at most 5 s) for session `id`'s recording to have written `messages`, deletes
/// the session, and returns the file, the only one in `dir`, once it is finished.
async fn finished_file(
    http: &servo_client::Client,
    id: &str,
    messages: u64,
    dir: &Path,
) -> Vec<u8> {
    let written = eventually(Duration::from_secs(5), async || {
        http.state(id).await.unwrap().recording.unwrap().messages == messages
    })
    .await;
    assert!(written, "{:?}", http.state(id).await.unwrap().recording);
    http.delete(id).await.unwrap();
    let file = only_file(dir);
    let mut bytes = Vec::new();
    let complete = eventually(Duration::from_secs(5), async || {
        bytes = std::fs::read(&file).unwrap();
        servo_record::read(&bytes).is_ok()
    })
    .await;
    assert!(complete, "the file is finished once the session is deleted");
    bytes
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_recorded_session_reads_back_as_the_doors_saw_it_and_replays_bit_for_bit() {
    let dir = temp_dir("recording");
    let running = start(|s| s.store.recordings = Some(dir.clone())).await;
    let http = servo_client::Client::http(&running.http, None).unwrap();
    let zenoh = zenoh_client(&running.zenoh).await;

    let mut c = config("rec");
    c.record = true;
    c.watchdog = 0.2;
    c.law = serde_json::from_str(r#"{"kind": "adaptive"}"#).unwrap();
    let info = http.create(&c).await.unwrap();
    let state = info.recording.expect("the session says it is recorded");
    assert!(state.active && state.path.ends_with(".mcap"), "{state:?}");

    // Through both doors, with a silence past the watchdog, a refused measurement, a new
    // set-point and a reset among the steps.
    const STEPS: u64 = 60;
    let mut sent = Vec::new();
    for seq in 0..STEPS {
        if seq == 20 {
            tokio::time::sleep(Duration::from_millis(350)).await;
        }
        if seq == 30 {
            let points = support::scene(0.002);
            http.set_setpoint("rec", &proto::Setpoint::points(points))
                .await
                .unwrap();
        }
        if seq == 40 {
            http.reset("rec").await.unwrap();
        }
        let m = measurement(seq, 0.01 * (1.0 - seq as f64 / STEPS as f64));
        let door = if seq % 2 == 0 { &zenoh } else { &http };
        let reply = door.step("rec", &m, STEP_TIMEOUT).await.unwrap();
        sent.push((m, Some(reply)));
    }
    let mut bad = measurement(STEPS, 0.0);
    bad.points.truncate(3);
    assert!(http.step("rec", &bad, STEP_TIMEOUT).await.is_err());
    sent.push((bad, None));

    // config, (61 measurements, results and twists), one interruption, set-point, reset
    let bytes = finished_file(&http, "rec", 1 + 3 * (STEPS + 1) + 1 + 1 + 1, &dir).await;
    let recording = servo_record::read(&bytes).unwrap();

    // Every channel, with its schema.
    let channels: Vec<(&str, &str)> = recording
        .channels
        .iter()
        .map(|(t, s)| (t.as_str(), s.as_str()))
        .collect();
    for expected in [
        (layout::CONFIG, "SessionConfig"),
        (layout::MEASUREMENT, "Measurement"),
        (layout::RESULT, "StepResult"),
        (layout::TWIST, "geometry_msgs/msg/TwistStamped"),
        (layout::SETPOINT, "Setpoint"),
        (layout::RESET, "Reset"),
        (layout::INTERRUPTION, "Interruption"),
    ] {
        assert!(channels.contains(&expected), "{expected:?} in {channels:?}");
    }
    // The same file through the mcap crate's own reader: every message on its channel,
    // with its schema, as many as the doors saw.
    let mut per_topic = std::collections::HashMap::<String, usize>::new();
    for message in mcap::MessageStream::new(&bytes).unwrap() {
        let message = message.unwrap();
        assert!(
            message.channel.schema.is_some(),
            "{}",
            message.channel.topic
        );
        *per_topic.entry(message.channel.topic.clone()).or_default() += 1;
    }
    for topic in [layout::MEASUREMENT, layout::RESULT, layout::TWIST] {
        assert_eq!(per_topic[topic], sent.len(), "{topic}");
    }
    for topic in [
        layout::CONFIG,
        layout::SETPOINT,
        layout::RESET,
        layout::INTERRUPTION,
    ] {
        assert_eq!(per_topic[topic], 1, "{topic}");
    }
    assert_eq!(recording.config.id.as_deref(), Some("rec"));
    assert!(recording.config.record);

    // What the doors saw, in order: every measurement as sent, every result as returned.
    let measurements: Vec<&proto::Measurement> = recording.measurements().collect();
    let results: Vec<&proto::StepResult> = recording.results().collect();
    assert_eq!(measurements.len(), sent.len());
    assert_eq!(results.len(), sent.len());
    for ((m, reply), (got_m, got_r)) in sent.iter().zip(measurements.iter().zip(&results)) {
        assert_eq!(*got_m, m);
        match reply {
            Some(reply) => assert_eq!(*got_r, reply),
            None => assert_eq!(got_r.status, proto::StepStatus::Rejected),
        }
    }
    let twists: Vec<&TwistStamped> = recording.twists().collect();
    assert_eq!(twists.len(), sent.len());
    for (t, r) in twists.iter().zip(&results) {
        assert_eq!(t.twist, r.twist);
    }
    let interrupted: Vec<u64> = recording
        .entries
        .iter()
        .filter_map(|l| match l.entry {
            Entry::Interruption(seq) => Some(seq),
            _ => None,
        })
        .collect();
    assert_eq!(interrupted, [20], "the silence before step 20");
    let mut times = recording.entries.iter().map(|l| l.log_time);
    let mut last = recording.start_ns;
    assert!(
        times.all(|t| std::mem::replace(&mut last, t) <= t),
        "log times in order"
    );

    // Replayed with the recorded configuration: the same twists, to the bit.
    let same = replay::replay(&recording, &recording.config).unwrap();
    assert_eq!(same.steps.len(), sent.len());
    for s in &same.steps {
        assert!(s.same_twist(), "step {}: {:?}", s.seq, s.replayed.twist);
        assert_eq!(Some(&s.replayed), s.recorded.as_ref());
    }

    // With another law: what that law gives a session fed the same inputs at the same times
    // (its own watchdog finds the silence).
    let observer = replay::with_overrides(&recording.config, Some("observer"), &[]).unwrap();
    let other = replay::replay(&recording, &observer).unwrap();
    let direct = Engine::new(EngineLimits::default(), Vec::new(), None, None).unwrap();
    // The same session unrecorded (this engine records nowhere).
    direct
        .create(proto::SessionConfig {
            record: false,
            ..observer.clone()
        })
        .unwrap();
    let t0 = Instant::now();
    let mut expected = Vec::new();
    for logged in &recording.entries {
        let now = t0 + Duration::from_nanos(logged.log_time - recording.start_ns);
        match &logged.entry {
            Entry::Measurement(m) => expected.push(match direct.step_at("rec", m, now) {
                Ok(r) => r.twist,
                Err(_) => proto::Twist::ZERO,
            }),
            Entry::Setpoint(p) => direct.set_setpoint_points("rec", p).unwrap(),
            Entry::Reset => direct.reset("rec").unwrap(),
            _ => {}
        }
    }
    let replayed: Vec<proto::Twist> = other.steps.iter().map(|s| s.replayed.twist).collect();
    assert_eq!(replayed, expected);
    assert_ne!(
        replayed[5], same.steps[5].replayed.twist,
        "another law, another answer"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_session_that_cannot_be_recorded_is_refused_saying_why() {
    // Without a folder, `record` is refused up front, saying why.
    let running = start(|_| {}).await;
    let http = servo_client::Client::http(&running.http, None).unwrap();
    let mut c = config("nowhere");
    c.record = true;
    let e = http.create(&c).await.unwrap_err().to_string();
    assert!(e.contains("records nowhere"), "{e}");

    // A folder that cannot be made: creation fails with the path, nothing is left behind.
    let blocker = temp_dir("blocked");
    std::fs::write(&blocker, b"a file, not a folder").unwrap();
    let running = start(|s| s.store.recordings = Some(blocker.join("sub"))).await;
    let http = servo_client::Client::http(&running.http, None).unwrap();
    let e = http.create(&c).await.unwrap_err().to_string();
    assert!(e.contains("cannot create"), "{e}");
    assert!(http.state("nowhere").await.is_err());

    // A running session reconfigured to be recorded there: refused, and the session is as
    // it was, its viewers still watching.
    let plain = config("plain");
    http.create(&plain).await.unwrap();
    http.step("plain", &measurement(0, 0.01), STEP_TIMEOUT)
        .await
        .unwrap();
    let mut events = http.events("plain").await.unwrap();
    let first = events.next().await.unwrap().unwrap();
    assert_eq!(first.name, "session");
    let mut recorded = plain.clone();
    recorded.record = true;
    recorded.sigma = 0.3;
    let e = http
        .configure("plain", &recorded)
        .await
        .unwrap_err()
        .to_string();
    assert!(e.contains("cannot create"), "{e}");
    let info = http.state("plain").await.unwrap();
    assert_eq!((info.steps, info.config.sigma), (1, plain.sigma));
    assert!(info.recording.is_none());
    http.step("plain", &measurement(1, 0.01), STEP_TIMEOUT)
        .await
        .unwrap();
    let next = tokio::time::timeout(STEP_TIMEOUT, events.next())
        .await
        .expect("the viewer still gets events")
        .unwrap()
        .unwrap();
    assert_eq!(next.name, "step", "{next:?}");
    let _ = std::fs::remove_file(&blocker);

    // A creation refused for its id leaves no file behind.
    let dir = temp_dir("duplicate");
    let running = start(|s| s.store.recordings = Some(dir.clone())).await;
    let http = servo_client::Client::http(&running.http, None).unwrap();
    let mut c = config("twice");
    c.record = true;
    http.create(&c).await.unwrap();
    assert!(http.create(&c).await.is_err(), "the id is taken");
    only_file(&dir);
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_service_that_stops_finishes_its_recordings() {
    let dir = temp_dir("stopping");
    let running = start(|s| s.store.recordings = Some(dir.clone())).await;
    let http = servo_client::Client::http(&running.http, None).unwrap();
    let mut c = config("kept");
    c.record = true;
    http.create(&c).await.unwrap();
    for seq in 0..15 {
        let m = measurement(seq, 0.01);
        http.step("kept", &m, STEP_TIMEOUT).await.unwrap();
    }
    running.service.shutdown().await.unwrap();
    // At once: the shutdown waited for the file.
    let recording = servo_record::read(&std::fs::read(only_file(&dir)).unwrap())
        .expect("a whole file, footer and all");
    assert_eq!(recording.measurements().count(), 15);
    assert_eq!(recording.results().count(), 15);
    let _ = std::fs::remove_dir_all(&dir);
}

/// A recorded session of tags: each frame is in the file before its measurement, as
/// Foxglove reads images (`foxglove.CompressedImage`, `foxglove.RawImage`) with the found
/// points and the set-point as `foxglove.ImageAnnotations`; the frames read back as sent,
/// and the recording replays bit for bit.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_recorded_session_of_tags_carries_its_frames_and_their_points() {
    use base64::Engine as _;
    use proto::frame::{FrameHeader, ImageEncoding};
    use support::camera;

    let dir = temp_dir("recording-frames");
    let running = start(|s| s.store.recordings = Some(dir.clone())).await;
    let http = servo_client::Client::http(&running.http, None).unwrap();
    let mut c = camera::tag_session("tags");
    c.record = true;
    http.create(&c).await.unwrap();
    let placed = |k: u64| camera::tag(7, 0.03 - 0.002 * k as f64, 0.2, 0.5);
    let mut sent = Vec::new();
    for seq in 1..=4u64 {
        let image = camera::frame(vec![placed(seq)]);
        let (header, bytes) = if seq % 2 == 0 {
            let h = FrameHeader::raw(
                seq,
                ImageEncoding::Mono8,
                camera::W as u32,
                camera::H as u32,
            );
            (h, image.pixels().to_vec())
        } else {
            (
                FrameHeader::file(seq, ImageEncoding::Png),
                camera::png(&image),
            )
        };
        let r = http
            .step_frame("tags", &header, &bytes, STEP_TIMEOUT)
            .await
            .unwrap();
        sent.push((bytes, r));
    }
    // config, then per step: frame, annotations, measurement, result, twist.
    let bytes = finished_file(&http, "tags", 1 + 5 * 4, &dir).await;

    // Through the mcap crate: the images and annotations on their channels, with Foxglove's
    // schema names, in order before each measurement.
    let mut order = Vec::new();
    let mut images = Vec::new();
    let mut annotations = Vec::new();
    for message in mcap::MessageStream::new(&bytes).unwrap() {
        let message = message.unwrap();
        let topic = message.channel.topic.clone();
        let schema = message.channel.schema.as_ref().unwrap().name.clone();
        let json: serde_json::Value = match message.channel.message_encoding.as_str() {
            "json" => serde_json::from_slice(&message.data).unwrap(),
            _ => serde_json::Value::Null,
        };
        match topic.as_str() {
            layout::IMAGE => assert_eq!(schema, "foxglove.CompressedImage"),
            layout::IMAGE_RAW => assert_eq!(schema, "foxglove.RawImage"),
            layout::ANNOTATIONS => assert_eq!(schema, "foxglove.ImageAnnotations"),
            _ => {}
        }
        if topic == layout::IMAGE || topic == layout::IMAGE_RAW {
            images.push(json.clone());
        }
        if topic == layout::ANNOTATIONS {
            annotations.push(json);
        }
        order.push(topic);
    }
    let steps: Vec<&[String]> = order[1..].chunks(5).collect();
    for (k, step) in steps.iter().enumerate() {
        let image = if k % 2 == 0 {
            layout::IMAGE
        } else {
            layout::IMAGE_RAW
        };
        assert_eq!(
            step,
            &[
                image,
                layout::ANNOTATIONS,
                layout::MEASUREMENT,
                layout::RESULT,
                layout::TWIST
            ],
            "step {k}"
        );
    }
    for (k, ((sent_bytes, result), (image, notes))) in
        sent.iter().zip(images.iter().zip(&annotations)).enumerate()
    {
        let data = base64::engine::general_purpose::STANDARD
            .decode(image["data"].as_str().unwrap())
            .unwrap();
        assert_eq!(&data, sent_bytes, "frame {k}");
        if k % 2 == 0 {
            assert_eq!(image["format"], "png");
        } else {
            assert_eq!(
                (
                    image["encoding"].as_str(),
                    image["width"].as_u64(),
                    image["step"].as_u64()
                ),
                (Some("mono8"), Some(640), Some(640))
            );
        }
        // Found points (green) half a pixel from ours, Foxglove's origin being the corner.
        let found = &notes["points"][0]["points"];
        let corners = &result.detections.as_ref().unwrap()[0].corners;
        for (p, c) in found.as_array().unwrap().iter().zip(corners) {
            assert_eq!(p["x"].as_f64().unwrap(), c[0] + 0.5);
            assert_eq!(p["y"].as_f64().unwrap(), c[1] + 0.5);
        }
        assert_eq!(
            notes["points"][1]["points"].as_array().unwrap().len(),
            4,
            "the set-point"
        );
    }

    // Our reader gives each frame back, then its measurement; the replay is bit for bit.
    let recording = servo_record::read(&bytes).unwrap();
    let frames: Vec<&(FrameHeader, Vec<u8>)> = recording
        .entries
        .iter()
        .filter_map(|l| match &l.entry {
            Entry::Frame(f) => Some(&**f),
            _ => None,
        })
        .collect();
    assert_eq!(frames.len(), 4);
    assert_eq!(frames[1].0.encoding, ImageEncoding::Mono8);
    assert_eq!(frames[0].1, sent[0].0);
    let replayed = replay::replay(&recording, &recording.config).unwrap();
    assert_eq!(replayed.steps.len(), 4);
    assert!(replayed.steps.iter().all(|s| s.same_twist()));

    // The points found again in the recorded frames by the same detector: the same twists,
    // to the bit; by a detector configured otherwise (edges only), other twists.
    let redetected = |config: &proto::SessionConfig| {
        let Some(proto::Features::Apriltag(features)) = &config.features else {
            panic!("a session of tags")
        };
        let vision = servo_vision::session::SessionVision::new(features, config).unwrap();
        let mut measure = |h: &FrameHeader, image: &[u8]| {
            vision
                .measure(h, image)
                .map(|seen| seen.measurement)
                .map_err(|e| e.to_string())
        };
        replay::replay_with(&recording, config, Some(&mut measure)).unwrap()
    };
    let again = redetected(&recording.config);
    assert_eq!(again.steps.len(), 4);
    assert!(
        again.steps.iter().all(|s| s.same_twist()),
        "{:?}",
        again.steps
    );
    let edges = replay::with_overrides(
        &recording.config,
        None,
        &["features.fit_pattern=false".into()],
    )
    .unwrap();
    let other = redetected(&edges);
    assert!(
        other
            .steps
            .iter()
            .all(|s| s.replayed.status != proto::StepStatus::Rejected)
    );
    assert!(
        !other.steps.iter().all(|s| s.same_twist()),
        "another detector, other points"
    );
}
