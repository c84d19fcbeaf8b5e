//! A session as a ROS 2 node, end to end over real zenoh on loopback: a plain zenoh
//! subscriber on rmw_zenoh's key of the twist topic gets every twist as a `TwistStamped`,
//! the graph's liveliness tokens come and go with the session, and `PolygonStamped` samples
//! on the features topic step it; so do a camera driver's `Image` and `CompressedImage`
//! samples on an image topic, the twist stamped with the image's stamp; bad samples there
//! are refused and change nothing.
//!
//! The keys are written out here by hand, as a ROS 2 node would ask for them, rather than
//! built by the code under test.

mod support;

use std::time::{Duration, SystemTime};

use proto::ros2::camera_info::CameraInfo;
use proto::ros2::cdr::TwistStamped;
use proto::ros2::graph;
use proto::ros2::image::{CompressedImage, Image};
use proto::ros2::{Attachment, Time};
use proto::{ErrorCode, Ros2Config, Ros2Distro, StepResult, StepStatus, Twist};
use servo_client::Client;
use support::ros2::*;
use support::*;
use zenoh::Session;
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::Subscriber;
use zenoh::sample::Sample;

/// The liveliness tokens under `@ros2_lv/<domain>/**`.
async fn tokens(z: &Session, domain: u32) -> Vec<String> {
    let replies = z
        .liveliness()
        .get(format!("@ros2_lv/{domain}/**"))
        .timeout(Duration::from_secs(2))
        .await
        .unwrap();
    let mut found = Vec::new();
    while let Ok(reply) = replies.recv_async().await {
        if let Ok(sample) = reply.result() {
            found.push(sample.key_expr().as_str().to_string());
        }
    }
    found.sort();
    found
}

/// The tokens of the domain once there are `n` of them (at most 5 s).
async fn tokens_once_there_are(z: &Session, domain: u32, n: usize) -> Vec<String> {
    let mut found = Vec::new();
    let there = eventually(Duration::from_secs(5), async || {
        found = tokens(z, domain).await;
        found.len() == n
    })
    .await;
    assert!(there, "{n} tokens expected in domain {domain}: {found:?}");
    found
}

async fn next(sub: &Subscriber<FifoChannelHandler<Sample>>) -> Sample {
    tokio::time::timeout(STEP_TIMEOUT, sub.recv_async())
        .await
        .expect("a ROS 2 sample in time")
        .unwrap()
}

/// The twist and attachment of a ROS 2 sample.
fn read(sample: &Sample) -> (TwistStamped, Attachment) {
    let twist = TwistStamped::decode(&sample.payload().to_bytes()).expect("a TwistStamped");
    let attachment = sample.attachment().expect("an attachment").to_bytes();
    (
        twist,
        Attachment::decode(&attachment).expect("an rmw_zenoh attachment"),
    )
}

fn bits(t: &Twist) -> Vec<u64> {
    t.linear
        .iter()
        .chain(&t.angular)
        .map(|x| x.to_bits())
        .collect()
}

#[tokio::test(flavor = "multi_thread")]
async fn a_session_is_a_ros2_node_that_publishes_every_twist_and_steps_on_polygons() {
    let running = start(|_| {}).await;
    let http = Client::http(&running.http, None).unwrap();
    let client = zenoh_client(&running.zenoh).await;
    let z = client.zenoh_transport().unwrap().session().clone();
    let ros_twists = z.declare_subscriber(TWIST_KEY).await.unwrap();
    let humble_twists = z.declare_subscriber(HUMBLE_TWIST_KEY).await.unwrap();

    // A name ROS 2 would refuse is refused, and no session is made.
    let mut bad = config("bad");
    bad.ros2 = Some(Ros2Config {
        twist_topic: "relative/topic".into(),
        ..ros2(Ros2Distro::Jazzy)
    });
    let (status, body) = raw(
        &running.http,
        "POST",
        "/v1/sessions",
        "Content-Type: application/json\r\n",
        &serde_json::to_string(&bad).unwrap(),
    )
    .await;
    assert_eq!(status, 422, "{body}");
    assert!(body.contains("ros2.twist_topic"), "{body}");

    let mut c = config("ros");
    c.ros2 = Some(ros2(Ros2Distro::Jazzy));
    http.create(&c).await.unwrap();
    let mut old = config("humble");
    old.ros2 = Some(ros2(Ros2Distro::Humble));
    http.create(&old).await.unwrap();

    // The graph: the node, its publisher and its subscription, in rmw_zenoh's form.
    let zid = z
        .info()
        .peers_zid()
        .await
        .next()
        .expect("the service is a peer");
    let graph = tokens_once_there_are(&z, 0, 3).await;
    let node = graph.iter().find(|t| t.contains("/NN/")).unwrap();
    let publisher = graph.iter().find(|t| t.contains("/MP/")).unwrap().clone();
    let subscription = graph.iter().find(|t| t.contains("/MS/")).unwrap();
    let prefix = format!("@ros2_lv/0/{zid}/");
    assert!(
        node.starts_with(&prefix) && node.ends_with("/NN/%/%/visual_servo"),
        "{node}"
    );
    assert!(
        publisher.ends_with(
            "/MP/%/%/visual_servo/%servo_node%delta_twist_cmds/geometry_msgs::msg::dds_::TwistStamped_/\
             RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64/::,1:,:,:,,"
        ),
        "{publisher}"
    );
    assert!(
        subscription.ends_with(
            "/MS/%/%/visual_servo/%camera%features/geometry_msgs::msg::dds_::PolygonStamped_/\
             RIHS01_b7cf07932f1523d4b4088075945c1a0141f7cd21da87cc940fc61652e9138b46/2::,1:,:,:,,"
        ),
        "{subscription}"
    );
    let humble_graph = tokens_once_there_are(&z, 5, 2).await;
    assert!(
        humble_graph
            .iter()
            .any(|t| t.ends_with("/NN/%/%cell/old_servo"))
    );
    assert!(
        humble_graph
            .iter()
            .any(|t| t.ends_with("/TypeHashNotSupported/::,1:,:,:,,"))
    );

    // Every step, through either door, goes out on the twist topic as on the twist key.
    let mut sequence = 0;
    for k in 0..8u64 {
        let mut m = measurement(k, 0.02 * (1.0 - k as f64 / 8.0));
        // Half the measurements carry a stamp (of a clock of the robot's own), half not.
        let given = (k % 4 < 2).then_some(1_000_000_000 * k as i64 + 7);
        m.stamp_ns = given;
        let result = if k % 2 == 0 {
            client.step("ros", &m, STEP_TIMEOUT).await.unwrap()
        } else {
            http.step("ros", &m, STEP_TIMEOUT).await.unwrap()
        };
        assert_ne!(result.status, StepStatus::Rejected);
        assert_ne!(result.twist, Twist::ZERO);
        let before = SystemTime::now()
            .duration_since(SystemTime::UNIX_EPOCH)
            .unwrap();
        let (twist, att) = read(&next(&ros_twists).await);
        assert_eq!(bits(&twist.twist), bits(&result.twist), "step {k}");
        assert_eq!(twist.frame_id, "camera_optical_frame");
        assert_eq!(att.sequence_number, sequence + 1, "step {k}");
        sequence = att.sequence_number;
        assert_eq!(att.source_gid, graph::gid(&publisher));
        match given {
            Some(ns) => assert_eq!(twist.stamp.as_nanos(), ns, "step {k}"),
            // No stamp in the measurement: the service's clock.
            None => {
                let stamp = Duration::from_nanos(twist.stamp.as_nanos() as u64);
                let near = stamp.abs_diff(before) < Duration::from_secs(5);
                assert!(near, "{stamp:?} vs {before:?}");
            }
        }
        http.step("humble", &m, STEP_TIMEOUT).await.unwrap();
        let (twist, _) = read(&next(&humble_twists).await);
        assert_eq!(twist.frame_id, "tool0");
    }
    let mut json_twists = client.subscribe("ros").await.unwrap();

    // A PolygonStamped steps the session: its twist comes back on both keys, stamped with
    // the polygon's header, numbered by its attachment.
    let stamp = Time {
        sec: 1234,
        nanosec: 5678,
    };
    let points = scene(0.004);
    z.put(FEATURES_KEY, polygon(&points, stamp))
        .attachment(attachment(100))
        .await
        .unwrap();
    let json: StepResult = tokio::time::timeout(STEP_TIMEOUT, json_twists.next())
        .await
        .unwrap()
        .unwrap();
    assert_eq!(json.seq, Some(100));
    assert_ne!(json.status, StepStatus::Rejected, "{:?}", json.error);
    let (twist, att) = read(&next(&ros_twists).await);
    assert_eq!(twist.stamp, stamp);
    assert_eq!(bits(&twist.twist), bits(&json.twist));
    assert_eq!(att.sequence_number, sequence + 1);
    sequence += 1;
    let good = http.state("ros").await.unwrap();
    assert_eq!(good.steps, 9);

    // Bad samples: refused with a zero twist on both keys, counted, nothing changed.
    let mut truncated = polygon(&points, stamp);
    truncated.truncate(40);
    let mut big_endian = polygon(&points, stamp);
    big_endian[1] = 0;
    let mut nan = points.clone();
    nan[3][0] = f64::NAN;
    let bad_samples = vec![
        ("truncated", truncated, Some(attachment(101))),
        ("big endian", big_endian, Some(attachment(102))),
        (
            "seven points",
            polygon(&points[..7], stamp),
            Some(attachment(103)),
        ),
        ("NaN", polygon(&nan, stamp), Some(attachment(104))),
        ("no attachment", polygon(&points, stamp), None),
        (
            "short attachment",
            polygon(&points, stamp),
            Some(vec![0; 8]),
        ),
    ];
    for (n, (what, payload, att)) in bad_samples.into_iter().enumerate() {
        let put = z.put(FEATURES_KEY, payload);
        match att {
            Some(att) => put.attachment(att).await.unwrap(),
            None => put.await.unwrap(),
        }
        let json: StepResult = tokio::time::timeout(STEP_TIMEOUT, json_twists.next())
            .await
            .unwrap()
            .unwrap();
        assert_eq!(json.status, StepStatus::Rejected, "{what}");
        assert_eq!(json.error.unwrap().code, ErrorCode::InvalidInput, "{what}");
        let (twist, att) = read(&next(&ros_twists).await);
        assert_eq!(twist.twist, Twist::ZERO, "{what}");
        assert_eq!(att.sequence_number, sequence + 1, "{what}");
        sequence += 1;
        await_metric(&running.http, "servo_ros2_refused_total", (n + 1) as f64).await;
    }
    let after = http.state("ros").await.unwrap();
    assert_eq!(after.steps, good.steps);
    assert_eq!(after.depths, good.depths);
    // And the session still steps from ROS 2.
    z.put(FEATURES_KEY, polygon(&scene(0.003), stamp))
        .attachment(attachment(105))
        .await
        .unwrap();
    let (twist, _) = read(&next(&ros_twists).await);
    assert_ne!(twist.twist, Twist::ZERO);
    assert_eq!(http.state("ros").await.unwrap().steps, 10);

    // Reconfigured without ros2, the node goes; deleted, every token goes.
    old.ros2 = None;
    http.configure("humble", &old).await.unwrap();
    assert!(
        eventually(Duration::from_secs(5), async || tokens(&z, 5)
            .await
            .is_empty())
        .await,
        "the Humble node outlived its configuration"
    );
    // Renamed, the node is declared again under its new name and the old one goes.
    c.ros2.as_mut().unwrap().node = "renamed_servo".into();
    http.configure("ros", &c).await.unwrap();
    let renamed = eventually(Duration::from_secs(5), async || {
        let graph = tokens(&z, 0).await;
        graph.len() == 3 && graph.iter().all(|t| t.contains("/renamed_servo"))
    })
    .await;
    assert!(renamed, "{:?}", tokens(&z, 0).await);
    http.delete("ros").await.unwrap();
    assert!(
        eventually(Duration::from_secs(5), async || tokens(&z, 0)
            .await
            .is_empty())
        .await,
        "tokens outlived the session"
    );
    await_metric(&running.http, "servo_ros2_nodes", 0.0).await;
    client.close().await;
    running.service.shutdown().await.unwrap();
}

/// The twist's `frame_id` follows the session's twist frame: the tool's or the base's name
/// in the TF tree, which the session must then be given. A base session stepped on a
/// polygon, which carries no tool pose, refuses it with a zero twist.
#[tokio::test(flavor = "multi_thread")]
async fn the_twists_frame_id_is_the_frame_the_session_speaks_in() {
    use proto::{Pose, TwistFrame};
    let running = start(|_| {}).await;
    let http = Client::http(&running.http, None).unwrap();
    let client = zenoh_client(&running.zenoh).await;
    let z = client.zenoh_transport().unwrap().session().clone();
    let ros_twists = z.declare_subscriber(TWIST_KEY).await.unwrap();
    let node = |frame: TwistFrame| {
        let mut c = config(&format!("ros-{}", frame.as_str()));
        c.twist_frame = frame;
        c.hand_eye = Some(Pose {
            position: [0.0, 0.0, 0.1],
            orientation: [0.0, 0.0, 0.0, 1.0],
        });
        c.ros2 = Some(Ros2Config {
            tool_frame_id: Some("tool0".into()),
            base_frame_id: Some("base_link".into()),
            ..ros2(Ros2Distro::Jazzy)
        });
        c
    };
    // Without the frame's name, refused, naming the field.
    for (frame, field) in [
        (TwistFrame::Tool, "ros2.tool_frame_id"),
        (TwistFrame::Base, "ros2.base_frame_id"),
    ] {
        let mut c = node(frame);
        if let Some(r) = c.ros2.as_mut() {
            r.tool_frame_id = None;
            r.base_frame_id = None;
        }
        let (status, body) = raw(
            &running.http,
            "POST",
            "/v1/sessions",
            "Content-Type: application/json\r\n",
            &serde_json::to_string(&c).unwrap(),
        )
        .await;
        assert_eq!(status, 422, "{body}");
        assert!(body.contains(field), "{body}");
    }
    for (frame, frame_id) in [(TwistFrame::Tool, "tool0"), (TwistFrame::Base, "base_link")] {
        let c = node(frame);
        let id = c.id.clone().unwrap();
        http.create(&c).await.unwrap();
        tokens_once_there_are(&z, 0, 3).await;
        let m = proto::Measurement {
            tool_pose: Some(Pose {
                position: [0.3, 0.0, 0.5],
                orientation: [1.0, 0.0, 0.0, 0.0],
            }),
            ..measurement(0, 0.02)
        };
        let result = http.step(&id, &m, STEP_TIMEOUT).await.unwrap();
        assert_eq!((result.status, result.frame), (StepStatus::Tracking, frame));
        let (twist, _) = read(&next(&ros_twists).await);
        assert_eq!(twist.frame_id, frame_id);
        assert_eq!(bits(&twist.twist), bits(&result.twist));
        if frame == TwistFrame::Base {
            // A polygon has no tool pose: a zero twist, in the base's name.
            z.put(
                FEATURES_KEY,
                polygon(&scene(0.01), Time { sec: 1, nanosec: 0 }),
            )
            .attachment(attachment(1))
            .await
            .unwrap();
            let (twist, _) = read(&next(&ros_twists).await);
            assert_eq!(
                (twist.twist, twist.frame_id.as_str()),
                (Twist::ZERO, "base_link")
            );
            assert_eq!(http.state(&id).await.unwrap().rejected, 1);
        }
        http.delete(&id).await.unwrap();
    }
    client.close().await;
    running.service.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread")]
async fn a_restored_session_is_a_ros2_node_again() {
    let dir = std::env::temp_dir().join(format!("servo-ros2-restore-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let store = dir.join("sessions.redb");
    let with_store = |s: &mut servo_server::settings::Settings| s.store.path = Some(store.clone());

    let running = start(with_store).await;
    let mut c = config("kept");
    c.ros2 = Some(ros2(Ros2Distro::Jazzy));
    Client::http(&running.http, None)
        .unwrap()
        .create(&c)
        .await
        .unwrap();
    running.service.shutdown().await.unwrap();

    let running = start(with_store).await;
    let client = zenoh_client(&running.zenoh).await;
    let z = client.zenoh_transport().unwrap().session().clone();
    let ros_twists = z.declare_subscriber(TWIST_KEY).await.unwrap();
    tokens_once_there_are(&z, 0, 3).await;
    let result = client
        .step("kept", &measurement(0, 0.01), STEP_TIMEOUT)
        .await
        .unwrap();
    let (twist, att) = read(&next(&ros_twists).await);
    assert_eq!(bits(&twist.twist), bits(&result.twist));
    assert_eq!(att.sequence_number, 1);
    client.close().await;
    running.service.shutdown().await.unwrap();
    let _ = std::fs::remove_dir_all(&dir);
}

const IMAGE_KEY: &str = "0/camera/image_raw/sensor_msgs::msg::dds_::Image_/\
    RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47";
const COMPRESSED_KEY: &str = "0/camera/image_raw/compressed/sensor_msgs::msg::dds_::CompressedImage_/\
    RIHS01_15640771531571185e2efc8a100baf923961a4d15d5569652e6cb6691e8e371a";
const SECOND_TWIST_KEY: &str = "0/arm2/cmd/geometry_msgs::msg::dds_::TwistStamped_/\
    RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64";

fn camera_node(node: &str, twist_topic: &str, image_topic: &str, compressed: bool) -> Ros2Config {
    Ros2Config {
        domain_id: 0,
        distro: Ros2Distro::Jazzy,
        node: node.into(),
        namespace: "/".into(),
        twist_topic: twist_topic.into(),
        frame_id: "camera_optical_frame".into(),
        tool_frame_id: None,
        base_frame_id: None,
        features_topic: None,
        image_topic: Some(image_topic.into()),
        compressed,
        camera_info_topic: None,
    }
}

/// An `Image` sample's CDR, as a camera driver publishes it.
fn image_sample(
    stamp: Time,
    encoding: &str,
    width: u32,
    step: u32,
    rows: u32,
    data: &[u8],
) -> Vec<u8> {
    let mut out = Vec::new();
    Image {
        stamp,
        frame_id: "camera_optical_frame",
        height: rows,
        width,
        encoding,
        is_bigendian: 0,
        step,
        data,
    }
    .encode(&mut out);
    out
}

fn compressed_sample(stamp: Time, format: &str, data: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    CompressedImage {
        stamp,
        frame_id: "camera_optical_frame",
        format,
        data,
    }
    .encode(&mut out);
    out
}

#[tokio::test(flavor = "multi_thread")]
async fn a_camera_driver_publishes_images_and_the_session_servoes_on_them() {
    let running = start(|_| {}).await;
    let http = Client::http(&running.http, None).unwrap();
    let client = zenoh_client(&running.zenoh).await;
    let z = client.zenoh_transport().unwrap().session().clone();
    let ros_twists = z.declare_subscriber(TWIST_KEY).await.unwrap();
    let second_twists = z.declare_subscriber(SECOND_TWIST_KEY).await.unwrap();

    // A camera topic for a session that finds no tags is refused.
    let mut blind = config("blind");
    blind.ros2 = Some(camera_node(
        "blind_servo",
        "/servo_node/delta_twist_cmds",
        "/camera/image_raw",
        false,
    ));
    let err = http.create(&blind).await.unwrap_err().to_string();
    assert!(err.contains("features"), "{err}");

    let mut c = camera::tag_session("cam");
    c.ros2 = Some(camera_node(
        "camera_servo",
        "/servo_node/delta_twist_cmds",
        "/camera/image_raw",
        false,
    ));
    http.create(&c).await.unwrap();
    let mut c2 = camera::tag_session("cam2");
    c2.ros2 = Some(camera_node(
        "compressed_servo",
        "/arm2/cmd",
        "/camera/image_raw/compressed",
        true,
    ));
    http.create(&c2).await.unwrap();
    // Two nodes, each with its publisher and its subscription, best effort as camera
    // drivers publish (declared after the subscriber, so a sample put now is heard).
    let graph = tokens_once_there_are(&z, 0, 6).await;
    let subscriptions: Vec<&String> = graph.iter().filter(|t| t.contains("/MS/")).collect();
    assert!(
        subscriptions.iter().any(|t| t.ends_with(
            "/MS/%/%/camera_servo/%camera%image_raw/sensor_msgs::msg::dds_::Image_/\
             RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47/2::,1:,:,:,,"
        )),
        "{graph:?}"
    );
    assert!(
        subscriptions.iter().any(|t| t.ends_with(
            "/MS/%/%/compressed_servo/%camera%image_raw%compressed/sensor_msgs::msg::dds_::CompressedImage_/\
             RIHS01_15640771531571185e2efc8a100baf923961a4d15d5569652e6cb6691e8e371a/2::,1:,:,:,,"
        )),
        "{graph:?}"
    );
    let mut json_twists = client.subscribe("cam").await.unwrap();
    let mut next_json = async || -> StepResult {
        tokio::time::timeout(STEP_TIMEOUT, json_twists.next())
            .await
            .expect("a step result in time")
            .unwrap()
    };

    // mono8, and rgb8 with its rows padded: each steps the session, the twist stamped with
    // the image's own stamp, the tag found.
    let seen = camera::frame(vec![camera::tag(7, 0.03, 0.2, 0.5)]);
    let (w, h) = (camera::W as u32, camera::H as u32);
    let step = 3 * w + 4;
    let mut rgb = Vec::with_capacity((step * h) as usize);
    for row in seen.pixels().chunks(camera::W) {
        rgb.extend(row.iter().flat_map(|&g| [g, g, g]));
        rgb.extend([0; 4]);
    }
    let samples = [
        (
            "mono8",
            w,
            image_sample(
                Time {
                    sec: 10,
                    nanosec: 1,
                },
                "mono8",
                w,
                w,
                h,
                seen.pixels(),
            ),
        ),
        (
            "rgb8",
            step,
            image_sample(
                Time {
                    sec: 10,
                    nanosec: 2,
                },
                "rgb8",
                w,
                step,
                h,
                &rgb,
            ),
        ),
    ];
    let mut sequence = 0;
    for (k, (what, _, payload)) in samples.into_iter().enumerate() {
        let seq = k as u64 + 1;
        z.put(IMAGE_KEY, payload)
            .attachment(attachment(seq as i64))
            .await
            .unwrap();
        let json = next_json().await;
        assert_eq!(json.seq, Some(seq), "{what}");
        assert_ne!(
            json.status,
            StepStatus::Rejected,
            "{what}: {:?}",
            json.error
        );
        let found = json.detections.expect("the detections");
        assert!(found.iter().any(|d| d.id == 7), "{what}: {found:?}");
        let (twist, att) = read(&next(&ros_twists).await);
        assert_eq!(
            twist.stamp,
            Time {
                sec: 10,
                nanosec: 1 + k as u32
            },
            "{what}"
        );
        assert_eq!(bits(&twist.twist), bits(&json.twist), "{what}");
        assert_ne!(twist.twist, Twist::ZERO, "{what}");
        sequence = att.sequence_number;
    }
    let good = http.state("cam").await.unwrap();
    assert_eq!(good.steps, 2);

    // CompressedImage, PNG and (as image_transport names it) JPEG.
    let png = camera::png(&seen);
    let mut jpeg = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 95)
        .encode(seen.pixels(), w, h, image::ColorType::L8)
        .unwrap();
    for (k, (format, data)) in [("png", &png), ("bgr8; jpeg compressed bgr8", &jpeg)]
        .into_iter()
        .enumerate()
    {
        let stamp = Time {
            sec: 20,
            nanosec: k as u32,
        };
        z.put(COMPRESSED_KEY, compressed_sample(stamp, format, data))
            .attachment(attachment(k as i64 + 1))
            .await
            .unwrap();
        let (twist, _) = read(&next(&second_twists).await);
        assert_eq!(twist.stamp, stamp, "{format}");
        assert_ne!(twist.twist, Twist::ZERO, "{format}");
    }
    assert_eq!(http.state("cam2").await.unwrap().steps, 2);

    // Bad samples: refused with a zero twist on both keys, the session unchanged. The
    // first four are refused at the door (counted as ROS 2 refusals), the last by the frame
    // threads once its pixels fall short of its size.
    let stamp = Time {
        sec: 30,
        nanosec: 0,
    };
    let mut truncated = image_sample(stamp, "mono8", w, w, h, seen.pixels());
    truncated.truncate(100);
    let sixteen = vec![0u8; (2 * w * h) as usize];
    let bad_samples = [
        (
            "16-bit",
            image_sample(stamp, "mono16", w, 2 * w, h, &sixteen),
            Some(attachment(11)),
            ErrorCode::BadImage,
        ),
        (
            "Bayer",
            image_sample(stamp, "bayer_rggb8", w, w, h, seen.pixels()),
            Some(attachment(12)),
            ErrorCode::BadImage,
        ),
        (
            "truncated",
            truncated,
            Some(attachment(13)),
            ErrorCode::BadImage,
        ),
        (
            "no attachment",
            image_sample(stamp, "mono8", w, w, h, seen.pixels()),
            None,
            ErrorCode::InvalidInput,
        ),
        (
            "rows short",
            image_sample(stamp, "mono8", w, w, h, &seen.pixels()[..1000]),
            Some(attachment(15)),
            ErrorCode::BadImage,
        ),
    ];
    for (n, (what, payload, att, code)) in bad_samples.into_iter().enumerate() {
        let put = z.put(IMAGE_KEY, payload);
        match att {
            Some(att) => put.attachment(att).await.unwrap(),
            None => put.await.unwrap(),
        }
        let json = next_json().await;
        assert_eq!(json.status, StepStatus::Rejected, "{what}");
        let error = json.error.unwrap();
        assert_eq!(error.code, code, "{what}: {}", error.message);
        let (twist, att) = read(&next(&ros_twists).await);
        assert_eq!(twist.twist, Twist::ZERO, "{what}");
        assert_eq!(att.sequence_number, sequence + 1, "{what}");
        sequence += 1;
        if n < 4 {
            await_metric(&running.http, "servo_ros2_refused_total", (n + 1) as f64).await;
        }
    }
    let after = http.state("cam").await.unwrap();
    assert_eq!(after.steps, good.steps);
    assert_eq!(after.depths, good.depths);
    assert_eq!(after.frames.unwrap().refused, 1);
    client.close().await;
    running.service.shutdown().await.unwrap();
}

const CAMERA_INFO_KEY: &str = "0/camera/camera_info/sensor_msgs::msg::dds_::CameraInfo_/\
    RIHS01_b3dfd68ff46c9d56c80fd3bd4ed22c7a4ddce8c8348f2f59c299e73118e7e275";

/// A `CameraInfo` sample's CDR, as a camera driver publishes it with each frame.
fn camera_info_sample(k: [f64; 9], model: &str, d: Vec<f64>, binning: u32) -> Vec<u8> {
    let mut out = Vec::new();
    CameraInfo {
        stamp: Time {
            sec: 20,
            nanosec: 0,
        },
        frame_id: "camera_optical_frame".into(),
        height: 480,
        width: 640,
        distortion_model: model.into(),
        d,
        k,
        r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: [0.0; 12],
        binning_x: binning,
        binning_y: binning,
        roi: Default::default(),
    }
    .encode(&mut out);
    out
}

/// A driver's calibration becomes the session's camera, its set-point, estimates and step
/// count kept; the same calibration again changes nothing; one that cannot be a camera is
/// refused, counted, and the session keeps its camera and servoes on.
#[tokio::test(flavor = "multi_thread")]
async fn a_camera_drivers_calibration_becomes_the_sessions_camera() {
    let running = start(|_| {}).await;
    let http = Client::http(&running.http, None).unwrap();
    let client = zenoh_client(&running.zenoh).await;
    let z = client.zenoh_transport().unwrap().session().clone();
    let mut c = camera::tag_session("calib");
    let mut node = camera_node(
        "calib_servo",
        "/servo_node/delta_twist_cmds",
        "/camera/image_raw",
        false,
    );
    node.camera_info_topic = Some("/camera/camera_info".into());
    c.ros2 = Some(node);
    http.create(&c).await.unwrap();
    let graph = tokens_once_there_are(&z, 0, 4).await;
    assert!(
        graph.iter().any(|t| t.ends_with(
            "/MS/%/%/calib_servo/%camera%camera_info/sensor_msgs::msg::dds_::CameraInfo_/\
             RIHS01_b3dfd68ff46c9d56c80fd3bd4ed22c7a4ddce8c8348f2f59c299e73118e7e275/2::,1:,:,:,,"
        )),
        "{graph:?}"
    );
    let mut results = client.subscribe("calib").await.unwrap();
    let seen = camera::frame(vec![camera::tag(7, 0.03, 0.2, 0.5)]);
    let (w, h) = (camera::W as u32, camera::H as u32);
    let frame = |seq: i64| {
        let payload = image_sample(
            Time {
                sec: 10,
                nanosec: 0,
            },
            "mono8",
            w,
            w,
            h,
            seen.pixels(),
        );
        let z = z.clone();
        async move {
            z.put(IMAGE_KEY, payload)
                .attachment(attachment(seq))
                .await
                .unwrap()
        }
    };
    frame(1).await;
    let first = tokio::time::timeout(STEP_TIMEOUT, results.next())
        .await
        .unwrap()
        .unwrap();
    assert_ne!(first.status, StepStatus::Rejected, "{:?}", first.error);
    let before = http.state("calib").await.unwrap();

    let calibration = |k1: f64| {
        camera_info_sample(
            [610.0, 0.0, 320.5, 0.0, 612.0, 240.5, 0.0, 0.0, 1.0],
            "plumb_bob",
            vec![k1, 0.01, 0.0, 0.0, 0.0],
            0,
        )
    };
    z.put(CAMERA_INFO_KEY, calibration(-0.1))
        .attachment(attachment(1))
        .await
        .unwrap();
    let want = proto::Camera {
        distortion: Some(proto::Distortion {
            k1: -0.1,
            k2: 0.01,
            ..Default::default()
        }),
        ..proto::Camera::pinhole(610.0, 612.0, 320.5, 240.5)
    };
    let taken = eventually(Duration::from_secs(5), async || {
        http.state("calib").await.unwrap().config.camera == want
    })
    .await;
    assert!(taken, "the calibration became the session's camera");
    let after = http.state("calib").await.unwrap();
    assert_eq!(
        after.setpoint, before.setpoint,
        "the set-point, in pixels, is kept"
    );
    assert_eq!(after.depths, before.depths, "the estimates are kept");
    assert_eq!(after.steps, before.steps);

    // The same calibration again, and calibrations that cannot be a camera: refused and
    // counted, the camera kept.
    let bad = [
        calibration(-0.1),
        camera_info_sample([0.0; 9], "plumb_bob", vec![0.0; 5], 0),
        camera_info_sample(
            [610.0, 0.0, 320.5, 0.0, 612.0, 240.5, 0.0, 0.0, 1.0],
            "equidistant",
            vec![0.1, 0.0, 0.0, 0.0],
            0,
        ),
        camera_info_sample(
            [305.0, 0.0, 160.0, 0.0, 306.0, 120.0, 0.0, 0.0, 1.0],
            "plumb_bob",
            vec![0.0; 5],
            2,
        ),
        calibration(-0.2)[..100].to_vec(),
    ];
    for (n, sample) in bad.into_iter().enumerate() {
        z.put(CAMERA_INFO_KEY, sample)
            .attachment(attachment(n as i64 + 2))
            .await
            .unwrap();
        // The first is what the session has: nothing to refuse, nothing counted.
        if n > 0 {
            await_metric(&running.http, "servo_ros2_refused_total", n as f64).await;
        }
    }
    assert_eq!(http.state("calib").await.unwrap().config.camera, want);
    // It servoes on through its new camera.
    frame(2).await;
    let next = tokio::time::timeout(STEP_TIMEOUT, results.next())
        .await
        .unwrap()
        .unwrap();
    assert_eq!(next.seq, Some(2));
    assert_ne!(next.status, StepStatus::Rejected, "{:?}", next.error);
    running.service.shutdown().await.unwrap();
}
