//! The dashboard in a real browser (headless Chromium through ChromeDriver) while the real
//! `sim-robot` servos through the real `servo-server`: what the page shows, what its buttons
//! do, and that with a token it shows nothing until the token is given. Screenshots go to
//! `target/dashboard/`.

use std::path::PathBuf;
use std::time::Duration;

use servo_e2e::browser::Browser;
use servo_e2e::*;

/// `target/dashboard/`, beside the test binaries (`target/<profile>/deps/<test>`).
fn screenshots() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable");
    let target = exe.ancestors().nth(3).expect("the target directory");
    target.join("dashboard")
}

fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap()
}

fn depths(info: &proto::SessionInfo) -> Vec<f64> {
    info.depths.iter().map(|z| z.expect("a depth")).collect()
}

#[test]
fn the_dashboard_shows_a_servo_loop_live_and_its_buttons_act() {
    let server = server(free_port(), free_port(), None);
    let rt = runtime();
    let rest = servo_client::Client::http(&server.http, None).unwrap();
    let browser = Browser::start(1400, 1300);
    browser.open(&format!("{}/", server.http));
    assert!(
        browser.until(
            Duration::from_secs(10),
            "return document.getElementById('conn').textContent === 'live'"
        ),
        "the list's stream is live"
    );
    // "live" is the stream's headers; the list comes with its first event.
    assert!(
        browser.until(
            Duration::from_secs(5),
            "return !document.getElementById('no-sessions').hidden"
        ),
        "no sessions yet, and the page says so"
    );

    // The observer law on the paper's scene with 0.5 px of noise, in real time (12.5 Hz).
    let dir = temp_dir("dashboard");
    let args = [
        "--scenario",
        "observer",
        "--zenoh-connect",
        &server.zenoh,
        "--session",
        "arm1",
        "--duration",
        "9",
    ];
    let robot = robot(&args, &dir);
    assert!(
        browser.until(
            Duration::from_secs(20),
            "return document.querySelector('tr[data-session=\"arm1\"]') !== null"
        ),
        "the session appears in the list"
    );
    let row = browser.text("tr[data-session=\"arm1\"]");
    assert!(row.contains("arm1") && row.contains("observer"), "{row}");

    browser.click("tr[data-session=\"arm1\"] a");
    assert!(browser.until(
        Duration::from_secs(10),
        "return location.hash === '#/s/arm1'"
    ));
    assert_eq!(browser.text("#title"), "arm1");
    // The plots fill as steps arrive: more samples at each look.
    let samples = |plot: &str| {
        browser
            .eval(&format!(
                "return Number(document.getElementById('{plot}').dataset.samples || 0)"
            ))
            .as_u64()
            .unwrap_or(0)
    };
    assert!(browser.until(
        Duration::from_secs(10),
        "return Number(document.getElementById('received').textContent) >= 5"
    ));
    let first = samples("plot-error");
    std::thread::sleep(Duration::from_millis(800));
    let later = samples("plot-error");
    assert!(
        first >= 5 && later > first,
        "the error plot grows: {first} then {later}"
    );
    for plot in [
        "plot-image",
        "plot-depths",
        "plot-twist",
        "plot-condition",
        "plot-slowdown",
        "plot-status",
    ] {
        assert!(samples(plot) > 0, "{plot} has points");
    }
    let visible =
        browser.eval("return Number(document.getElementById('plot-image').dataset.visible)");
    assert_eq!(
        visible.as_u64(),
        Some(12),
        "the twelve points are drawn on the image plane"
    );
    // With 0.5 px of noise the status says converged once the points are home, and keeps
    // saying it (the convergence test allows for the noise the session is configured for).
    let converged = "return document.getElementById('status').textContent === 'converged'";
    assert!(
        browser.until(Duration::from_secs(30), converged),
        "the status reaches converged: {}",
        browser.text("#status")
    );
    std::thread::sleep(Duration::from_millis(1000));
    assert_eq!(
        browser.text("#status"),
        "converged",
        "and stays there a second later"
    );
    browser.screenshot(&screenshots().join("session.png"));

    let status = robot.wait(Duration::from_secs(60)).expect("the run ends");
    assert!(status.success(), "sim-robot: {status}");
    // What the page says now is what the service says.
    let info = rt.block_on(rest.state("arm1")).unwrap();
    let steps = browser.eval("return Number(document.getElementById('received').textContent)");
    assert!(
        steps.as_u64().unwrap() <= info.steps,
        "the page saw no step the service did not take"
    );
    assert_eq!(
        browser.text("#seq"),
        info.last.as_ref().unwrap().seq.unwrap().to_string()
    );

    // A point that leaves the view is marked where it was last seen.
    let mut points: Vec<Option<[f64; 2]>> = info
        .setpoint
        .clone()
        .unwrap()
        .into_iter()
        .map(Some)
        .collect();
    points[0] = None;
    let m = proto::Measurement {
        seq: info.last.as_ref().unwrap().seq.unwrap() + 1,
        points,
        depths: None,
        velocity: None,
        stamp_ns: None,
        depth_priors: None,
        tool_pose: None,
    };
    rt.block_on(rest.step("arm1", &m, Duration::from_secs(5)))
        .unwrap();
    assert!(
        browser.until(Duration::from_secs(5), "const c = document.getElementById('plot-image'); return c.dataset.outOfView === '1' && c.dataset.visible === '11'"),
        "one point drawn out of view"
    );
    let info = rt.block_on(rest.state("arm1")).unwrap();

    // Reset from the page: the service's estimates go back to the law's initial depth.
    let learnt = depths(&info);
    assert!(
        learnt.iter().all(|z| (z - 0.2).abs() > 1e-3),
        "the estimates moved: {learnt:?}"
    );
    browser.click("#reset");
    assert!(
        browser.until(
            Duration::from_secs(5),
            "return document.getElementById('message').textContent.startsWith('Estimates reset: depths now')"
        ),
        "the page confirms the reset: {}",
        browser.text("#message")
    );
    let reset = depths(&rt.block_on(rest.state("arm1")).unwrap());
    assert!(reset.iter().all(|z| (z - 0.2).abs() < 1e-12), "{reset:?}");
    assert!(
        browser.text("#message").contains("0.200"),
        "{}",
        browser.text("#message")
    );

    // A set-point typed into the page is the session's set-point.
    let new_points: Vec<[f64; 2]> = info
        .setpoint
        .clone()
        .unwrap()
        .iter()
        .map(|p| [p[0] + 3.0, p[1] - 2.0])
        .collect();
    browser.eval(&format!(
        "document.getElementById('setpoint-text').value = '{}'; return true",
        serde_json::to_string(&new_points).unwrap()
    ));
    browser.click("#setpoint-upload");
    assert!(browser.until(
        Duration::from_secs(5),
        "return document.getElementById('message').textContent === 'Set-point of 12 points taken.'"
    ));
    assert_eq!(
        rt.block_on(rest.state("arm1")).unwrap().setpoint,
        Some(new_points)
    );

    // Delete asks once more, then the session is gone.
    browser.click("#delete");
    assert!(
        rt.block_on(rest.state("arm1")).is_ok(),
        "one click deletes nothing"
    );
    browser.click("#delete-confirm");
    assert!(browser.until(
        Duration::from_secs(5),
        "return document.getElementById('message').textContent === 'Session arm1 deleted.'"
    ));
    assert!(
        rt.block_on(rest.state("arm1")).is_err(),
        "the session is gone"
    );
}

#[test]
fn with_a_token_the_dashboard_shows_nothing_until_it_is_given_and_a_viewer_only_looks() {
    let server = server_with(
        free_port(),
        free_port(),
        None,
        &["--token", "s3cret", "--viewer-token", "v1ewer"],
    );
    let rt = runtime();
    let rest = servo_client::Client::http(&server.http, Some("s3cret".into())).unwrap();
    let mut config = proto::SessionConfig::new(servo_testkit::camera(), 4);
    config.id = Some("hidden-arm".into());
    rt.block_on(rest.create(&config)).unwrap();

    let browser = Browser::start(1200, 700);
    browser.open(&format!("{}/", server.http));
    assert!(browser.until(
        Duration::from_secs(10),
        "return !document.getElementById('login').hidden"
    ));
    let body = browser.text("body");
    assert!(body.contains("This service needs a token"), "{body}");
    assert!(
        !body.contains("hidden-arm"),
        "nothing of the sessions before the token: {body}"
    );
    assert!(!browser.visible("#list-view"));
    browser.screenshot(&screenshots().join("token.png"));

    // A wrong token is refused and still shows nothing.
    browser.type_into("#token", "wrong");
    browser.click("#login-button");
    assert!(browser.until(
        Duration::from_secs(5),
        "return document.getElementById('login-error').textContent === 'The token was refused.'"
    ));
    assert!(!browser.text("body").contains("hidden-arm"));

    // The viewer's token shows the sessions, and the page offers nothing it would refuse.
    browser.eval("document.getElementById('token').value = ''; return true");
    browser.type_into("#token", "v1ewer");
    browser.click("#login-button");
    assert!(
        browser.until(
            Duration::from_secs(10),
            "return document.querySelector('tr[data-session=\"hidden-arm\"]') !== null"
        ),
        "with the viewer's token the sessions show: {}",
        browser.text("body")
    );
    assert!(!browser.visible("#login"));
    assert!(browser.visible("#role"), "the page says it is view only");
    browser.open(&format!("{}/#/s/hidden-arm", server.http));
    assert!(browser.until(
        Duration::from_secs(10),
        "return !document.getElementById('session-view').hidden && document.getElementById('reset').disabled"
    ));
    for control in ["reset", "delete", "setpoint-upload", "setpoint-text"] {
        assert_eq!(
            browser.eval(&format!(
                "return document.getElementById('{control}').disabled"
            )),
            serde_json::Value::Bool(true),
            "{control} is disabled for a viewer"
        );
    }
    assert!(browser.text("#role").contains("view only"));
    browser.screenshot(&screenshots().join("viewer.png"));

    // The operator's token gets the controls back.
    browser.eval("sessionStorage.setItem('servo-token', 's3cret'); location.reload(); return true");
    assert!(
        browser.until(
            Duration::from_secs(10),
            "return !document.getElementById('session-view').hidden && !document.getElementById('reset').disabled"
        ),
        "with the operator's token the controls work: {}",
        browser.text("body")
    );
    assert!(!browser.visible("#role"));
}

/// A GET on loopback: status, headers (lower case) and body.
fn get(base: &str, path: &str) -> (u16, Vec<(String, String)>, Vec<u8>) {
    use std::io::{Read, Write};
    let addr = base.trim_start_matches("http://");
    let mut stream = std::net::TcpStream::connect(addr).unwrap();
    stream
        .set_read_timeout(Some(Duration::from_secs(10)))
        .unwrap();
    write!(
        stream,
        "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
    )
    .unwrap();
    let mut response = Vec::new();
    stream.read_to_end(&mut response).unwrap();
    let split = response
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .expect("a response head");
    let head = String::from_utf8_lossy(&response[..split]).to_string();
    let mut lines = head.lines();
    let status = lines.next().unwrap()[9..12].parse().unwrap();
    let headers = lines
        .filter_map(|l| l.split_once(':'))
        .map(|(k, v)| (k.trim().to_ascii_lowercase(), v.trim().to_string()))
        .collect();
    (status, headers, response[split + 4..].to_vec())
}

/// A session of tags, its frames sent by the real `sim-robot`: while the page watches, it
/// draws the camera's latest frame under the points, with where each will be next; the
/// frame it draws is the service's, small, as PNG.
#[test]
fn the_dashboard_draws_the_camera_frame_under_its_points() {
    let server = server(free_port(), free_port(), None);
    let dir = temp_dir("dashboard-frame");
    let args = [
        "--scenario",
        "tag",
        "--zenoh-connect",
        &server.zenoh,
        "--session",
        "tags",
        "--duration",
        "15",
    ];
    let robot = robot(&args, &dir);
    let browser = Browser::start(1400, 1300);
    browser.open(&format!("{}/", server.http));
    assert!(
        browser.until(
            Duration::from_secs(20),
            "return document.querySelector('tr[data-session=\"tags\"]') !== null"
        ),
        "the session appears in the list"
    );
    browser.click("tr[data-session=\"tags\"] a");
    // Two tags: eight corners seen, eight predicted, on a frame of the service's.
    assert!(
        browser.until(
            Duration::from_secs(15),
            "const c = document.getElementById('plot-image'); \
             return Number(c.dataset.frameSeq || 0) > 0 && c.dataset.visible === '8' \
             && c.dataset.predicted === '8'"
        ),
        "the frame and the points are drawn: {}",
        browser.eval(
            "const c = document.getElementById('plot-image'); return JSON.stringify(c.dataset)"
        )
    );
    // The frame fills the image's rectangle: along the canvas's middle row, most pixels are
    // the frame's greys, not the page's white.
    let painted = browser.eval(
        "const c = document.getElementById('plot-image'); const g = c.getContext('2d'); \
         const row = g.getImageData(0, Math.floor(c.height / 2), c.width, 1).data; let n = 0; \
         for (let i = 0; i < row.length; i += 4) { if (row[i + 3] > 0 && row[i] < 240) n++; } \
         return n / (row.length / 4);",
    );
    assert!(
        painted.as_f64().unwrap() > 0.3,
        "the frame is drawn: {painted}"
    );
    // It moves on: a later frame is drawn a moment later.
    let seq = |b: &Browser| {
        b.eval("return Number(document.getElementById('plot-image').dataset.frameSeq)")
            .as_u64()
            .unwrap()
    };
    let first = seq(&browser);
    assert!(
        browser.until(
            Duration::from_secs(5),
            &format!(
                "return Number(document.getElementById('plot-image').dataset.frameSeq) > {first}"
            )
        ),
        "a later frame replaces frame {first}"
    );
    browser.screenshot(&screenshots().join("tag-frame.png"));

    // The route the page reads: a PNG a quarter of the frame's size, its seq and size said.
    let (status, headers, body) = get(&server.http, "/v1/sessions/tags/frame");
    assert_eq!(status, 200);
    let header = |name: &str| {
        headers
            .iter()
            .find(|(k, _)| k == name)
            .map(|(_, v)| v.clone())
            .unwrap_or_default()
    };
    assert_eq!(header("content-type"), "image/png");
    assert_eq!(
        (
            header("x-servo-frame-width"),
            header("x-servo-frame-height")
        ),
        ("640".into(), "480".into())
    );
    assert!(header("x-servo-seq").parse::<u64>().is_ok());
    let decoder = png::Decoder::new(std::io::Cursor::new(body));
    let info = decoder.read_info().unwrap();
    assert_eq!((info.info().width, info.info().height), (320, 240));
    let (status, _, _) = get(&server.http, "/v1/sessions/nobody/frame");
    assert_eq!(status, 404);
    let status = robot.wait(Duration::from_secs(60)).expect("the run ends");
    assert!(status.success(), "sim-robot: {status}");
}
