//! Set-points without pixels, through both doors: from the poses the session's tags should
//! have (against a hand computation of the projection), and taught by a goal image (against
//! the rendered truth, within the detector's accuracy); each bad one refused with its
//! reason, the set-point left as it was.

mod support;

use std::time::Duration;

use proto::frame::{FrameHeader, ImageEncoding};
use proto::{ErrorCode, Setpoint, StepStatus};
use servo_client::ClientError;
use support::camera::*;
use support::*;

/// fx = fy = 600, (cx, cy) = (319.5, 239.5), no distortion: the tests' camera.
const F: f64 = 600.0;
const CX: f64 = 319.5;
const CY: f64 = 239.5;

fn pixel(x: f64, y: f64, z: f64) -> [f64; 2] {
    [F * x / z + CX, F * y / z + CY]
}

fn close(got: &[[f64; 2]], want: &[[f64; 2]], tol: f64) -> bool {
    got.len() == want.len()
        && got
            .iter()
            .zip(want)
            .all(|(a, b)| (a[0] - b[0]).abs() <= tol && (a[1] - b[1]).abs() <= tol)
}

fn answer(body: &str) -> proto::SetpointAccepted {
    serde_json::from_str(body).unwrap_or_else(|e| panic!("{e}: {body}"))
}

fn code(body: &str) -> String {
    let v: serde_json::Value = serde_json::from_str(body).unwrap_or_default();
    v["error"]["code"].as_str().unwrap_or_default().to_string()
}

async fn put(base: &str, path: &str, content: &str, body: &[u8]) -> (u16, String) {
    raw_bytes(
        base,
        "PUT",
        path,
        &format!("Content-Type: {content}\r\n"),
        body,
    )
    .await
}

/// A session on tags 7 (0.1 m) and 3 (0.06 m), with their centres: ten points.
fn two_tags(id: &str) -> proto::SessionConfig {
    serde_json::from_value(serde_json::json!({
        "id": id,
        "camera": {"fx": F, "fy": F, "cx": CX, "cy": CY},
        "features": {"kind": "apriltag", "centres": true,
                     "tags": [{"id": 7, "size": 0.1}, {"id": 3, "size": 0.06}]},
    }))
    .unwrap()
}

#[tokio::test(flavor = "multi_thread")]
async fn a_set_point_from_tag_poses_is_the_projection_a_hand_computation_gives() {
    let running = start(|_| {}).await;
    let base = &running.http;
    let zenoh = zenoh_client(&running.zenoh).await;
    zenoh.configure("poses", &two_tags("poses")).await.unwrap();

    // Over HTTP: tag 7 square on at 0.5 m, tag 3 at 0.4 m, 0.05 m to the right and turned
    // 10 degrees clockwise on the image.
    let (status, body) = put(
        base,
        "/v1/sessions/poses/setpoint",
        "application/json",
        br#"{"tags": [{"id": 3, "distance": 0.4, "offset": [0.05, 0.0], "roll_deg": 10},
                      {"id": 7, "distance": 0.5}]}"#,
    )
    .await;
    assert_eq!(status, 200, "{body}");
    let got = answer(&body);
    // Tag 7: half a side, 0.05 m at 0.5 m, is 60 px; corners TL, TR, BR, BL, then the centre.
    let mut want = vec![
        [259.5, 179.5],
        [379.5, 179.5],
        [379.5, 299.5],
        [259.5, 299.5],
        [CX, CY],
    ];
    let (s, c) = 10f64.to_radians().sin_cos();
    for [x, y] in [[-0.03, -0.03], [0.03, -0.03], [0.03, 0.03], [-0.03, 0.03]] {
        want.push(pixel(0.05 + x * c - y * s, x * s + y * c, 0.4));
    }
    want.push(pixel(0.05, 0.0, 0.4));
    assert!(
        close(&got.points, &want, 1e-9),
        "{:?}\n{want:?}",
        got.points
    );
    assert_eq!(
        zenoh.state("poses").await.unwrap().setpoint.unwrap(),
        got.points
    );

    // Over zenoh: tag 7 at a full pose, turned 30 degrees about the camera's y axis.
    let (s, c) = 15f64.to_radians().sin_cos();
    let goal: Setpoint = serde_json::from_value(serde_json::json!({"tags": [
        {"id": 7, "pose": {"position": [0.02, -0.01, 0.45], "orientation": [0.0, s, 0.0, c]}},
        {"id": 3, "distance": 0.3},
    ]}))
    .unwrap();
    let got = zenoh.set_setpoint("poses", &goal).await.unwrap();
    let (s30, c30) = 30f64.to_radians().sin_cos();
    let mut want = Vec::new();
    for [x, y] in [[-0.05, -0.05], [0.05, -0.05], [0.05, 0.05], [-0.05, 0.05]] {
        // R_y(30 deg) (x, y, 0) = (x cos 30, y, -x sin 30).
        want.push(pixel(0.02 + x * c30, -0.01 + y, 0.45 - x * s30));
    }
    want.push(pixel(0.02, -0.01, 0.45));
    // Tag 3 at 0.3 m: 0.03 m is 60 px.
    want.extend([
        [259.5, 179.5],
        [379.5, 179.5],
        [379.5, 299.5],
        [259.5, 299.5],
        [CX, CY],
    ]);
    assert!(
        close(&got.points, &want, 1e-9),
        "{:?}\n{want:?}",
        got.points
    );
    assert_eq!(
        zenoh.state("poses").await.unwrap().setpoint.unwrap(),
        got.points
    );
    running.service.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread")]
async fn a_bad_tag_goal_is_refused_with_its_reason_and_the_set_point_is_kept() {
    let running = start(|_| {}).await;
    let base = &running.http;
    let zenoh = zenoh_client(&running.zenoh).await;
    zenoh.configure("poses", &two_tags("poses")).await.unwrap();
    zenoh
        .configure("pixels", &support::config("pixels"))
        .await
        .unwrap();
    let before = zenoh.state("poses").await.unwrap().setpoint;
    let both = r#"{"id": 3, "distance": 0.3}"#;
    let cases = [
        (
            r#"{"tags": [{"id": 7, "distance": 0.5}]}"#,
            "tag 3 has no goal",
        ),
        (
            r#"{"tags": [{"id": 7, "distance": 0.5}, {"id": 3, "distance": 0.3}, {"id": 9, "distance": 0.3}]}"#,
            "tag 9 is not one of the session's tags",
        ),
        (
            r#"{"tags": [{"id": 7, "distance": 0.5}, {"id": 7, "distance": 0.3}, {"id": 3, "distance": 0.3}]}"#,
            "tag 7 has two goals",
        ),
        (
            r#"{"tags": [{"id": 7, "distance": 0.5, "pose": {"position": [0, 0, 1], "orientation": [0, 0, 0, 1]}}, {"id": 3, "distance": 0.3}]}"#,
            "not both",
        ),
        (
            r#"{"tags": [{"id": 7}, {"id": 3, "distance": 0.3}]}"#,
            "give its `distance`",
        ),
        (
            r#"{"tags": [{"id": 7, "distance": -0.5}, {"id": 3, "distance": 0.3}]}"#,
            "`distance` must be positive",
        ),
        (
            r#"{"tags": [{"id": 7, "pose": {"position": [0, 0, 1], "orientation": [0, 0, 0, 2]}}, {"id": 3, "distance": 0.3}]}"#,
            "a unit quaternion",
        ),
        (
            r#"{"tags": [{"id": 7, "pose": {"position": [0, 0, 1], "orientation": [0, 0, 0, 1]}, "roll_deg": 3}, {"id": 3, "distance": 0.3}]}"#,
            "go with `distance`",
        ),
        // Turned half a turn about y, the tag's far half is behind the camera.
        (
            r#"{"tags": [{"id": 7, "pose": {"position": [0, 0, 0.01], "orientation": [0, 0.7071068, 0, 0.7071068]}}, {"id": 3, "distance": 0.3}]}"#,
            "behind the camera",
        ),
        (
            &format!(r#"{{"points": [[1, 2]], "tags": [{both}]}}"#),
            "not both",
        ),
        (r#"{}"#, "needs `points`"),
    ];
    for (body, says) in &cases {
        let (status, text) = put(
            base,
            "/v1/sessions/poses/setpoint",
            "application/json",
            body.as_bytes(),
        )
        .await;
        assert_eq!(status, 422, "{body}: {text}");
        assert_eq!(code(&text), "invalid_input", "{body}");
        assert!(text.contains(says), "{body}: {text}");
    }
    // A session of points has no tags to put anywhere.
    let (status, text) = put(
        base,
        "/v1/sessions/pixels/setpoint",
        "application/json",
        br#"{"tags": [{"id": 7, "distance": 0.5}]}"#,
    )
    .await;
    assert_eq!(status, 422, "{text}");
    assert!(text.contains("takes points, not tag goals"), "{text}");
    // Over zenoh the refusal carries the same code.
    let goal: Setpoint = serde_json::from_str(r#"{"tags": [{"id": 7, "distance": 0.5}]}"#).unwrap();
    match zenoh.set_setpoint("poses", &goal).await {
        Err(ClientError::Rejected { code, message }) => {
            assert_eq!(code, ErrorCode::InvalidInput);
            assert!(message.contains("tag 3 has no goal"), "{message}");
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(zenoh.state("poses").await.unwrap().setpoint, before);
    running.service.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread")]
async fn a_goal_image_teaches_the_set_point_through_either_door() {
    let running = start(|_| {}).await;
    let base = &running.http;
    let zenoh = zenoh_client(&running.zenoh).await;
    zenoh.configure("cam", &tag_session("cam")).await.unwrap();
    let at = |x: f64, yaw: f64, z: f64| -> Vec<[f64; 2]> {
        tag(7, x, yaw, z)
            .corners()
            .iter()
            .map(|p| renderer().project(p).unwrap())
            .collect()
    };
    // The detector's accuracy on a tag this size, with the frames' grey-level noise.
    let tol = 0.15;

    // HTTP, a PNG.
    let goal = png(&frame(vec![tag(7, 0.02, 0.1, 0.45)]));
    let (status, body) = put(base, "/v1/sessions/cam/setpoint", "image/png", &goal).await;
    assert_eq!(status, 200, "{body}");
    let taught = answer(&body);
    assert!(
        close(&taught.points, &at(0.02, 0.1, 0.45), tol),
        "{taught:?}"
    );
    assert_eq!(
        zenoh.state("cam").await.unwrap().setpoint.unwrap(),
        taught.points
    );
    // A frame from where the goal image was taken is at the set-point.
    let client = servo_client::Client::http(base, None).unwrap();
    let r = client
        .step_frame(
            "cam",
            &FrameHeader::file(1, ImageEncoding::Png),
            &goal,
            STEP_TIMEOUT,
        )
        .await
        .unwrap();
    assert!(r.image_error.unwrap().rms_px < 0.05, "{:?}", r.image_error);

    // HTTP, raw pixels.
    let seen = frame(vec![tag(7, -0.03, -0.2, 0.5)]);
    let (status, body) = put(
        base,
        "/v1/sessions/cam/setpoint?encoding=mono8&width=640&height=480",
        "application/octet-stream",
        seen.pixels(),
    )
    .await;
    assert_eq!(status, 200, "{body}");
    assert!(close(&answer(&body).points, &at(-0.03, -0.2, 0.5), tol));

    // Zenoh, a query (the client's `teach`).
    let goal = png(&frame(vec![tag(7, 0.0, 0.3, 0.55)]));
    let taught = zenoh
        .teach("cam", &FrameHeader::file(0, ImageEncoding::Png), &goal)
        .await
        .unwrap();
    assert!(
        close(&taught.points, &at(0.0, 0.3, 0.55), tol),
        "{taught:?}"
    );

    // Zenoh, a put on the set-point key: no answer but the session's state.
    let goal = png(&frame(vec![tag(7, 0.04, 0.0, 0.4)]));
    let z = zenoh.zenoh_transport().unwrap().session().clone();
    z.put(
        "servo/sessions/cam/setpoint",
        FrameHeader::file(0, ImageEncoding::Png).encode(&goal),
    )
    .await
    .unwrap();
    let want = at(0.04, 0.0, 0.4);
    let taught = eventually(Duration::from_secs(5), async || {
        zenoh
            .state("cam")
            .await
            .ok()
            .and_then(|i| i.setpoint)
            .is_some_and(|p| close(&p, &want, tol))
    })
    .await;
    assert!(taught, "the put goal image became the set-point");
    // Goal images are not frames: none was counted as one.
    let frames = zenoh.state("cam").await.unwrap().frames.unwrap();
    assert_eq!(frames.received, 1);
    running.service.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread")]
async fn a_goal_image_without_the_sessions_tags_is_refused_and_says_which() {
    let running = start(|_| {}).await;
    let base = &running.http;
    let zenoh = zenoh_client(&running.zenoh).await;
    zenoh.configure("cam", &tag_session("cam")).await.unwrap();
    zenoh
        .configure("pixels", &support::config("pixels"))
        .await
        .unwrap();
    let before = zenoh.state("cam").await.unwrap().setpoint;
    let mut twists = zenoh.subscribe("cam").await.unwrap();

    let other_tag = png(&frame(vec![tag(3, 0.0, 0.0, 0.45)]));
    let (status, body) = put(base, "/v1/sessions/cam/setpoint", "image/png", &other_tag).await;
    assert_eq!(status, 422, "{body}");
    assert_eq!(code(&body), "invalid_input");
    assert!(
        body.contains("tag 7 of the session's not found in it (1 tags found: 3)"),
        "{body}"
    );
    let empty = png(&frame(vec![]));
    let (status, body) = put(base, "/v1/sessions/cam/setpoint", "image/png", &empty).await;
    assert_eq!(status, 422, "{body}");
    assert!(body.contains("(0 tags found)"), "{body}");
    let (status, body) = put(base, "/v1/sessions/cam/setpoint", "image/png", b"not a png").await;
    assert_eq!((status, code(&body).as_str()), (400, "bad_image"), "{body}");
    let (status, body) = put(
        base,
        "/v1/sessions/cam/setpoint",
        "application/octet-stream",
        b"raw",
    )
    .await;
    assert_eq!((status, code(&body).as_str()), (400, "bad_query"), "{body}");
    let (status, body) = put(base, "/v1/sessions/cam/setpoint", "text/plain", b"[]").await;
    assert_eq!(status, 415, "{body}");
    assert!(body.contains("a goal image"), "{body}");
    let (status, body) = put(
        base,
        "/v1/sessions/pixels/setpoint",
        "image/png",
        &other_tag,
    )
    .await;
    assert_eq!(status, 422, "{body}");
    assert!(body.contains("takes points, not goal images"), "{body}");
    let (status, body) = put(
        base,
        "/v1/sessions/nobody/setpoint",
        "image/png",
        &other_tag,
    )
    .await;
    assert_eq!(
        (status, code(&body).as_str()),
        (404, "unknown_session"),
        "{body}"
    );

    // Over zenoh: a query gets the reason; a put's refusal is a zero twist on the twist key.
    match zenoh
        .teach("cam", &FrameHeader::file(0, ImageEncoding::Png), &other_tag)
        .await
    {
        Err(ClientError::Rejected { code, message }) => {
            assert_eq!(code, ErrorCode::InvalidInput);
            assert!(message.contains("tag 7"), "{message}");
        }
        other => panic!("{other:?}"),
    }
    let z = zenoh.zenoh_transport().unwrap().session().clone();
    z.put(
        "servo/sessions/cam/setpoint",
        FrameHeader::file(0, ImageEncoding::Png).encode(&empty),
    )
    .await
    .unwrap();
    let out = tokio::time::timeout(STEP_TIMEOUT, twists.next())
        .await
        .unwrap()
        .unwrap();
    assert_eq!(out.status, StepStatus::Rejected);
    assert_eq!(out.twist, proto::Twist::ZERO);
    assert!(out.error.unwrap().message.contains("0 tags found"));
    assert_eq!(zenoh.state("cam").await.unwrap().setpoint, before);
    // Still serving.
    let ok = png(&frame(vec![tag(7, 0.0, 0.0, 0.45)]));
    zenoh
        .teach("cam", &FrameHeader::file(0, ImageEncoding::Png), &ok)
        .await
        .unwrap();
    running.service.shutdown().await.unwrap();
}
