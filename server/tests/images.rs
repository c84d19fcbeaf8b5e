//! Sessions that take camera frames, through both doors: a frame in (PNG, JPEG, raw
//! pixels), the tags found, the step out with the detections; every bad image refused with
//! its code, a zero twist on the twist key, and nothing changed; frames that wait dropped
//! for the newest, and counted; a slow frame delays no other step.

mod support;

use std::time::Duration;

use proto::frame::{FrameHeader, ImageEncoding};
use proto::{ErrorCode, StepResult, StepStatus};
use servo_vision::GrayImage;
use support::camera::*;
use support::*;

fn jpeg(image: &GrayImage) -> Vec<u8> {
    let mut out = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 95)
        .encode(image.pixels(), W as u32, H as u32, image::ColorType::L8)
        .unwrap();
    out
}

async fn post(base: &str, path: &str, content: &str, body: Vec<u8>) -> (u16, String) {
    raw_bytes(
        base,
        "POST",
        path,
        &format!("Content-Type: {content}\r\n"),
        &body,
    )
    .await
}

fn result(body: &str) -> StepResult {
    serde_json::from_str(body).unwrap_or_else(|e| panic!("{e}: {body}"))
}

fn code(body: &str) -> String {
    let v: serde_json::Value = serde_json::from_str(body).unwrap_or_default();
    v["error"]["code"].as_str().unwrap_or_default().to_string()
}

#[tokio::test(flavor = "multi_thread")]
async fn a_frame_through_either_door_steps_the_session_with_its_detections() {
    let running = start(|_| {}).await;
    let base = &running.http;
    let client = zenoh_client(&running.zenoh).await;
    client.configure("cam", &tag_session("cam")).await.unwrap();
    let info = client.state("cam").await.unwrap();
    assert_eq!(info.config.points, 4, "the points come from the tags");
    let mut twists = client.subscribe("cam").await.unwrap();
    let seen = frame(vec![tag(7, 0.03, 0.2, 0.5)]);
    let truth: Vec<[f64; 2]> = tag(7, 0.03, 0.2, 0.5)
        .corners()
        .iter()
        .map(|p| renderer().project(p).unwrap())
        .collect();

    let mut raw_bgr = Vec::with_capacity(W * H * 3);
    for &v in seen.pixels() {
        raw_bgr.extend_from_slice(&[v, v, v]);
    }
    let bodies = [
        (
            "png",
            "/v1/sessions/cam/images?seq=1",
            "image/png",
            png(&seen),
        ),
        (
            "jpeg",
            "/v1/sessions/cam/images?seq=2",
            "image/jpeg",
            jpeg(&seen),
        ),
        (
            "mono8",
            "/v1/sessions/cam/images?seq=3&encoding=mono8&width=640&height=480",
            "application/octet-stream",
            seen.pixels().to_vec(),
        ),
        (
            "bgr8",
            "/v1/sessions/cam/images?seq=4&encoding=bgr8&width=640&height=480&stamp_ns=77",
            "application/octet-stream",
            raw_bgr,
        ),
    ];
    for (what, path, content, body) in bodies {
        let (status, body) = post(base, path, content, body).await;
        assert_eq!(status, 200, "{what}: {body}");
        let r = result(&body);
        assert_eq!(r.status, StepStatus::Tracking, "{what}");
        assert_eq!(r.visible_points, 4);
        assert_ne!(r.twist, proto::Twist::ZERO);
        let d = &r.detections.as_ref().expect("the detections")[0];
        assert_eq!((d.id, d.hamming), (7, 0));
        let off = d
            .corners
            .iter()
            .zip(&truth)
            .map(|(a, b)| (a[0] - b[0]).hypot(a[1] - b[1]))
            .fold(0.0, f64::max);
        // A JPEG's compression moves an edge by a little more than the detector does.
        assert!(off < 0.3, "{what}: corners {off} px off");
        // The same step went out on the twist key.
        let out = tokio::time::timeout(STEP_TIMEOUT, twists.next())
            .await
            .unwrap()
            .unwrap();
        assert_eq!((out.seq, out.twist), (r.seq, r.twist));
    }

    // Over zenoh: the header, then the file.
    let z = client.zenoh_transport().unwrap().session().clone();
    let header = FrameHeader {
        stamp_ns: Some(5),
        ..FrameHeader::file(10, ImageEncoding::Png)
    };
    z.put("servo/sessions/cam/image", header.encode(&png(&seen)))
        .await
        .unwrap();
    let out = tokio::time::timeout(STEP_TIMEOUT, twists.next())
        .await
        .unwrap()
        .unwrap();
    assert_eq!((out.seq, out.status), (Some(10), StepStatus::Tracking));
    assert_eq!(out.detections.unwrap()[0].id, 7);
    let frames = client.state("cam").await.unwrap().frames.unwrap();
    assert_eq!((frames.received, frames.stepped, frames.refused), (5, 5, 0));
    running.service.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread")]
async fn every_bad_image_is_refused_with_its_code_and_a_zero_twist() {
    let running = start(|_| {}).await;
    let base = &running.http;
    let client = zenoh_client(&running.zenoh).await;
    client.configure("cam", &tag_session("cam")).await.unwrap();
    client
        .configure("points", &support::config("points"))
        .await
        .unwrap();
    let mut twists = client.subscribe("cam").await.unwrap();
    let good = png(&frame(vec![tag(7, 0.0, 0.1, 0.5)]));
    let mut corrupt_jpeg = jpeg(&frame(vec![tag(7, 0.0, 0.1, 0.5)]));
    corrupt_jpeg.truncate(200);
    let oct = "application/octet-stream";
    // What, the query, the content type, the body, the status and the code it gets.
    type Case<'a> = (&'a str, String, &'a str, Vec<u8>, u16, &'a str);
    let cases: Vec<Case> = vec![
        (
            "truncated PNG",
            "seq=1".into(),
            "image/png",
            good[..good.len() / 2].to_vec(),
            400,
            "bad_image",
        ),
        (
            "corrupt JPEG",
            "seq=2".into(),
            "image/jpeg",
            corrupt_jpeg,
            400,
            "bad_image",
        ),
        (
            "not an image at all",
            "seq=3".into(),
            "image/png",
            b"hello".to_vec(),
            400,
            "bad_image",
        ),
        (
            "raw pixels short of their dimensions",
            "seq=4&encoding=mono8&width=640&height=480".into(),
            oct,
            vec![0; 1000],
            400,
            "bad_image",
        ),
        (
            "an unknown encoding",
            "seq=5&encoding=rgb16&width=2&height=2".into(),
            oct,
            vec![0; 16],
            400,
            "bad_image",
        ),
        (
            "raw pixels with no size",
            "seq=6&encoding=mono8".into(),
            oct,
            vec![0; 16],
            400,
            "bad_query",
        ),
        (
            "not a frame's content type",
            "seq=7".into(),
            "text/plain",
            b"x".to_vec(),
            415,
            "bad_image",
        ),
        (
            "tag 7 seen twice",
            "seq=8".into(),
            "image/png",
            png(&frame(vec![
                tag(7, -0.08, 0.0, 0.6),
                tag(7, 0.08, 0.3, 0.6),
            ])),
            422,
            "invalid_input",
        ),
        (
            "over the size limit",
            "seq=9".into(),
            "image/png",
            vec![0; (32 << 20) + 1],
            413,
            "too_large",
        ),
    ];
    for (what, query, content, body, status, wanted) in cases {
        let (got, answer) = post(
            base,
            &format!("/v1/sessions/cam/images?{query}"),
            content,
            body,
        )
        .await;
        assert_eq!(
            (got, code(&answer).as_str()),
            (status, wanted),
            "{what}: {answer}"
        );
        let refusal = tokio::time::timeout(STEP_TIMEOUT, twists.next())
            .await
            .unwrap()
            .unwrap();
        assert_eq!(refusal.status, StepStatus::Rejected, "{what}");
        assert_eq!(refusal.twist, proto::Twist::ZERO, "{what}");
        assert_eq!(
            refusal.error.map(|e| e.code.as_str()),
            Some(wanted),
            "{what}"
        );
    }
    // A session that takes points, and one nobody has.
    let (status, answer) = post(
        base,
        "/v1/sessions/points/images?seq=1",
        "image/png",
        good.clone(),
    )
    .await;
    assert_eq!(
        (status, code(&answer).as_str()),
        (422, "invalid_input"),
        "{answer}"
    );
    assert!(answer.contains("takes points, not images"), "{answer}");
    let (status, answer) = post(
        base,
        "/v1/sessions/nobody/images?seq=1",
        "image/png",
        good.clone(),
    )
    .await;
    assert_eq!((status, code(&answer).as_str()), (404, "unknown_session"));

    // Over zenoh: a header that is not one, a file that is not an image.
    let z = client.zenoh_transport().unwrap().session().clone();
    let header = FrameHeader::file(20, ImageEncoding::Jpeg);
    for (what, payload) in [
        ("no header", b"not a frame".to_vec()),
        ("a header and no image", header.encode(b"not a jpeg")),
    ] {
        z.put("servo/sessions/cam/image", payload).await.unwrap();
        let refusal = tokio::time::timeout(STEP_TIMEOUT, twists.next())
            .await
            .unwrap()
            .unwrap();
        assert_eq!(refusal.status, StepStatus::Rejected, "{what}");
        assert_eq!(refusal.error.unwrap().code, ErrorCode::BadImage, "{what}");
    }
    // Nothing changed: no step was made, and the frames refused are counted.
    let info = client.state("cam").await.unwrap();
    assert_eq!(info.steps, 0);
    let frames = info.frames.unwrap();
    assert_eq!(frames.stepped, 0);
    // Refused once read: the truncated PNG, the corrupt JPEG, the bytes that are no image,
    // the short raw pixels, the doubled tag, and the zenoh frame with no JPEG after its
    // header. (What the doors refuse before a frame is read is not the session's.)
    assert_eq!(frames.refused, 6);
    // And the session still steps a good frame.
    let (status, body) = post(base, "/v1/sessions/cam/images?seq=30", "image/png", good).await;
    assert_eq!(status, 200, "{body}");
    assert_eq!(result(&body).status, StepStatus::Tracking);
    running.service.shutdown().await.unwrap();
}

/// Posts to session `cam` a 4000 x 4000 frame of noise as `seq`, which takes its frame
/// thread a while to read; returns once the service holds it, with the post's answer to
/// come.
async fn slow_frame(
    base: &str,
    client: &servo_client::Client,
    seq: u64,
) -> tokio::task::JoinHandle<(u16, String)> {
    let mut rng = servo_vision::render::Rng::new(9 + seq);
    let big: Vec<u8> = (0..4000 * 4000)
        .map(|_| (rng.next_u64() >> 56) as u8)
        .collect();
    let base = base.to_string();
    let slow = tokio::spawn(async move {
        let path =
            format!("/v1/sessions/cam/images?seq={seq}&encoding=mono8&width=4000&height=4000");
        post(&base, &path, "application/octet-stream", big).await
    });
    assert!(
        eventually(Duration::from_secs(10), async || client
            .state("cam")
            .await
            .unwrap()
            .frames
            .unwrap()
            .received
            == 1)
        .await
    );
    slow
}

#[tokio::test(flavor = "multi_thread")]
async fn a_session_keeps_one_frame_waiting_the_newest() {
    let running = start(|s| s.vision.threads = 1).await;
    let base = running.http.clone();
    let client = zenoh_client(&running.zenoh).await;
    client.configure("cam", &tag_session("cam")).await.unwrap();
    // A large frame of noise, which takes a while to read, then three more while it is.
    let slow = slow_frame(&base, &client, 1).await;
    let good = png(&frame(vec![tag(7, 0.0, 0.1, 0.5)]));
    let waiting: Vec<_> = (2..5)
        .map(|seq| {
            let (base, good) = (base.clone(), good.clone());
            tokio::spawn(async move {
                let path = format!("/v1/sessions/cam/images?seq={seq}");
                let answer = post(&base, &path, "image/png", good).await;
                (seq, answer)
            })
        })
        .collect();
    let (status, _) = slow.await.unwrap();
    assert_eq!(status, 200, "a blank frame: no tag, its points out of view");
    let mut answers = Vec::new();
    for w in waiting {
        answers.push(w.await.unwrap());
    }
    let stepped: Vec<u64> = answers
        .iter()
        .filter(|(_, (s, _))| *s == 200)
        .map(|(q, _)| *q)
        .collect();
    let superseded = answers
        .iter()
        .filter(|(_, (s, b))| *s == 409 && code(b) == "superseded")
        .count();
    assert_eq!(stepped.len() + superseded, 3, "{answers:?}");
    assert!(!stepped.is_empty() && superseded >= 1, "{answers:?}");
    let frames = client.state("cam").await.unwrap().frames.unwrap();
    assert_eq!(frames.received, 4);
    assert_eq!(frames.dropped, superseded as u64);
    assert_eq!(frames.stepped, 1 + stepped.len() as u64);
    running.service.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread")]
async fn a_slow_frame_delays_no_other_sessions_step() {
    let running = start(|s| s.vision.threads = 1).await;
    let client = zenoh_client(&running.zenoh).await;
    let http = servo_client::Client::http(&running.http, None).unwrap();
    client.configure("cam", &tag_session("cam")).await.unwrap();
    client
        .configure("points", &support::config("points"))
        .await
        .unwrap();
    // A frame of noise large enough to keep the only frame thread busy for a while.
    let slow = slow_frame(&running.http, &client, 10).await;
    // While it is read, the session of points steps through both doors, and so does the
    // camera's own session on a measurement of points (an earlier `seq` than the frame's,
    // which steps after it): none of them waits for the frame.
    for seq in 1..=5 {
        let z = client
            .step("points", &measurement(seq, 0.01), STEP_TIMEOUT)
            .await
            .unwrap();
        assert_eq!(z.seq, Some(seq));
        let h = http
            .step("points", &measurement(seq + 100, 0.01), STEP_TIMEOUT)
            .await
            .unwrap();
        assert_eq!(h.seq, Some(seq + 100));
    }
    let mut corners = measurement(1, 0.0);
    corners.points.truncate(4);
    let own = client.step("cam", &corners, STEP_TIMEOUT).await.unwrap();
    assert_eq!(own.seq, Some(1));
    assert!(
        !slow.is_finished(),
        "the frame was read before the steps; make it larger"
    );
    let (status, body) = slow.await.unwrap();
    assert_eq!(status, 200, "{body}");
    let frames = client.state("cam").await.unwrap().frames.unwrap();
    assert_eq!((frames.received, frames.stepped), (1, 1));
    running.service.shutdown().await.unwrap();
}

/// The first frame's tag pose gives each corner's depth: the observer starts there, with a
/// deviation that covers its error; told not to, it starts from its configured depth.
#[tokio::test(flavor = "multi_thread")]
async fn the_first_frame_seeds_the_depths_from_the_tags_pose() {
    let running = start(|_| {}).await;
    let client = servo_client::Client::http(&running.http, None).unwrap();
    let placed = tag(7, 0.03, 0.2, 0.5);
    let truth: Vec<f64> = placed.corners().iter().map(|c| c.z).collect();
    let seen = png(&frame(vec![placed]));
    for (id, seed) in [("seeded", true), ("cold", false)] {
        let mut c = tag_session(id);
        c.law =
            serde_json::from_value(serde_json::json!({"kind": "observer", "initial_depth": 1.0}))
                .unwrap();
        if let Some(proto::Features::Apriltag(t)) = &mut c.features {
            t.seed_depths = seed;
        }
        client.create(&c).await.unwrap();
        let r = client
            .step_frame(
                id,
                &FrameHeader::file(1, ImageEncoding::Png),
                &seen,
                STEP_TIMEOUT,
            )
            .await
            .unwrap();
        let std = r.depth_std.clone().expect("the observer's deviations");
        for (i, z) in truth.iter().enumerate() {
            let (got, s) = (r.depths[i].unwrap(), std[i].unwrap());
            if seed {
                assert!((got - z).abs() / z < 0.01, "{id} point {i}: {got} for {z}");
                assert!(
                    (got - z).abs() <= 3.0 * s && s < 0.02,
                    "{id} point {i}: std {s}"
                );
            } else {
                assert_eq!((got, s), (1.0, 1.0), "{id} point {i}");
            }
        }
        // A reset starts from the configured depth, and the next frame seeds again.
        client.reset(id).await.unwrap();
        assert_eq!(client.state(id).await.unwrap().depths[0], Some(1.0));
        let r = client
            .step_frame(
                id,
                &FrameHeader::file(2, ImageEncoding::Png),
                &seen,
                STEP_TIMEOUT,
            )
            .await
            .unwrap();
        assert_eq!(
            (r.depths[0].unwrap() - truth[0]).abs() / truth[0] < 0.01,
            seed,
            "{id}"
        );
    }
    running.service.shutdown().await.unwrap();
}
