//! The live streams of the HTTP door (server-sent events), over real HTTP on loopback: a
//! viewer that keeps up gets every event in order; one that never reads holds up no step,
//! costs bounded memory, and gets the present when it reads again.

mod support;

use std::time::Duration;

use tokio::io::{AsyncReadExt, AsyncWriteExt};

use servo_client::Client;
use support::{STEP_TIMEOUT, config, measurement, metric, raw, start, zenoh_client};

/// A server-sent event stream read off a raw socket. HTTP/1.0, so that the body comes
/// without chunk framing and ends when the server closes it.
struct Sse {
    stream: tokio::net::TcpStream,
    buffer: Vec<u8>,
}

impl Sse {
    async fn open(base: &str, path: &str, recv_buffer: Option<u32>) -> (u16, Sse) {
        let addr: std::net::SocketAddr = base.trim_start_matches("http://").parse().unwrap();
        let socket = tokio::net::TcpSocket::new_v4().unwrap();
        if let Some(size) = recv_buffer {
            socket.set_recv_buffer_size(size).unwrap();
        }
        let mut stream = socket.connect(addr).await.expect("connect");
        let request =
            format!("GET {path} HTTP/1.0\r\nHost: {addr}\r\nAccept: text/event-stream\r\n\r\n");
        stream.write_all(request.as_bytes()).await.unwrap();
        let mut sse = Sse {
            stream,
            buffer: Vec::new(),
        };
        let head = sse
            .until(b"\r\n\r\n", Duration::from_secs(5))
            .await
            .expect("headers");
        let head = String::from_utf8_lossy(&head).to_string();
        let status = head[9..12].parse().unwrap();
        if status == 200 {
            assert!(head.contains("content-type: text/event-stream"), "{head}");
        }
        (status, sse)
    }

    /// The bytes up to `end` (dropped), or `None` at the end of the stream or after `limit`.
    async fn until(&mut self, end: &[u8], limit: Duration) -> Option<Vec<u8>> {
        let deadline = tokio::time::Instant::now() + limit;
        loop {
            if let Some(i) = self.buffer.windows(end.len()).position(|w| w == end) {
                let rest = self.buffer.split_off(i + end.len());
                let mut part = std::mem::replace(&mut self.buffer, rest);
                part.truncate(i);
                return Some(part);
            }
            let mut chunk = [0u8; 8192];
            let n = tokio::time::timeout_at(deadline, self.stream.read(&mut chunk))
                .await
                .ok()?
                .ok()?;
            if n == 0 {
                return None;
            }
            self.buffer.extend_from_slice(&chunk[..n]);
        }
    }

    /// The next event (name, data), skipping keep-alive comments.
    async fn next(&mut self) -> Option<(String, serde_json::Value)> {
        loop {
            let block = self.until(b"\n\n", Duration::from_secs(10)).await?;
            let block = String::from_utf8(block).expect("UTF-8 events");
            let mut name = String::from("message");
            let mut data = String::new();
            for line in block.lines() {
                if let Some(n) = line.strip_prefix("event:") {
                    name = n.trim().to_string();
                } else if let Some(d) = line.strip_prefix("data:") {
                    data.push_str(d.trim_start());
                }
            }
            if !data.is_empty() {
                return Some((name, serde_json::from_str(&data).expect("JSON data")));
            }
        }
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn a_viewer_that_keeps_up_gets_every_event_in_order() {
    let running = start(|_| {}).await;
    let http = Client::http(&running.http, None).unwrap();
    let zenoh = zenoh_client(&running.zenoh).await;
    http.create(&config("arm")).await.unwrap();
    let (status, mut sse) = Sse::open(&running.http, "/v1/sessions/arm/events", None).await;
    assert_eq!(status, 200);
    let (name, first) = sse.next().await.expect("the session first");
    assert_eq!(
        (name.as_str(), first["id"].as_str()),
        ("session", Some("arm"))
    );
    assert_eq!(first["steps"], 0);
    assert_eq!(metric(&running.http, "servo_viewers").await, Some(1.0));

    // Through both doors, as robots do: the stream has every step, whichever door it took.
    const STEPS: u64 = 120;
    let mut sent = Vec::new();
    for seq in 0..STEPS {
        let m = measurement(seq, 0.01 * (1.0 - seq as f64 / STEPS as f64));
        let client = if seq % 2 == 0 { &zenoh } else { &http };
        let reply = client.step("arm", &m, STEP_TIMEOUT).await.unwrap();
        sent.push((m, reply));
    }
    // A refused measurement is shown as the robot gets it.
    let mut bad = measurement(STEPS, 0.0);
    bad.points.truncate(3);
    assert!(http.step("arm", &bad, STEP_TIMEOUT).await.is_err());
    http.set_setpoint("arm", &proto::Setpoint::points(support::scene(0.001)))
        .await
        .unwrap();
    http.reset("arm").await.unwrap();
    http.delete("arm").await.unwrap();

    for (m, reply) in &sent {
        let (name, e) = sse.next().await.expect("a step event");
        assert_eq!(name, "step", "{e}");
        let event: proto::StepEvent = serde_json::from_value(e).unwrap();
        assert_eq!(event.result.seq, Some(m.seq), "in order, none missing");
        assert_eq!(&event.measurement, m, "the measurement as sent");
        assert!(!event.interrupted);
        assert!(event.received_ns > 0);
        assert_eq!(event.result.twist, reply.twist, "the twist the robot got");
    }
    let (name, e) = sse.next().await.unwrap();
    assert_eq!(name, "step");
    let refused: proto::StepEvent = serde_json::from_value(e).unwrap();
    assert_eq!(refused.result.status, proto::StepStatus::Rejected);
    assert_eq!(refused.result.seq, Some(STEPS));
    assert_eq!(
        refused.result.error.map(|e| e.code),
        Some(proto::ErrorCode::InvalidInput)
    );
    assert_eq!(refused.measurement.points.len(), 3);
    let (name, e) = sse.next().await.unwrap();
    assert_eq!(name, "setpoint");
    let setpoint: proto::Setpoint = serde_json::from_value(e).unwrap();
    assert_eq!(setpoint.points, support::scene(0.001));
    assert_eq!(sse.next().await.unwrap().0, "reset");
    assert_eq!(sse.next().await.unwrap().0, "deleted");
    assert!(
        sse.next().await.is_none(),
        "the stream ends with the session"
    );
    assert_eq!(
        metric(&running.http, "servo_viewer_skipped_total").await,
        Some(0.0)
    );
    assert!(
        support::eventually(Duration::from_secs(5), async || {
            metric(&running.http, "servo_viewers").await == Some(0.0)
        })
        .await
    );
    running.service.shutdown().await.unwrap();
}

/// The resident memory of this process, bytes.
fn resident() -> u64 {
    let statm = std::fs::read_to_string("/proc/self/statm").unwrap();
    let pages: u64 = statm.split_whitespace().nth(1).unwrap().parse().unwrap();
    pages * 4096
}

#[tokio::test(flavor = "multi_thread")]
async fn a_viewer_that_never_reads_holds_up_nothing_and_then_sees_the_present() {
    let running = start(|_| {}).await;
    let http = Client::http(&running.http, None).unwrap();
    http.create(&config("arm")).await.unwrap();
    // A small receive buffer, so that the socket fills after a few events and the service's
    // side of the stream stops being read.
    let (status, mut stalled) =
        Sse::open(&running.http, "/v1/sessions/arm/events", Some(4096)).await;
    assert_eq!(status, 200);

    // 50 000 steps of about 1.5 kB of event each: 75 MB if they queued for the viewer.
    const STEPS: u64 = 50_000;
    let engine = running.service.engine.clone();
    let before = resident();
    let stepping = tokio::task::spawn_blocking(move || {
        for seq in 0..STEPS {
            let m = measurement(seq, 0.01 * ((seq % 50) as f64 / 50.0));
            engine.step("arm", &m).expect("every step is taken");
        }
    });
    tokio::time::timeout(Duration::from_secs(120), stepping)
        .await
        .expect("no step waits for the viewer")
        .unwrap();
    let grown = resident().saturating_sub(before);
    assert!(
        grown < 16 << 20,
        "memory grew by {grown} bytes while the viewer did not read"
    );
    // Meanwhile another robot's round trip over HTTP is not held up either.
    http.create(&config("other")).await.unwrap();
    http.step("other", &measurement(0, 0.01), STEP_TIMEOUT)
        .await
        .unwrap();

    // Reading again: what was already in the sockets, then `lagged` (as often as the viewer
    // fell behind), then the latest step.
    let mut seqs = Vec::new();
    let mut skipped = 0;
    let mut lagged = 0;
    while seqs.last() != Some(&(STEPS - 1)) && seqs.len() < STEPS as usize {
        let (name, e) = stalled.next().await.expect("the stream goes on");
        match name.as_str() {
            "session" => {}
            "step" => seqs.push(e["result"]["seq"].as_u64().unwrap()),
            "lagged" => {
                lagged += 1;
                skipped += e["skipped"].as_u64().unwrap();
            }
            other => panic!("unexpected event {other}: {e}"),
        }
    }
    assert!(lagged > 0, "the viewer is told it fell behind");
    assert_eq!(seqs.last(), Some(&(STEPS - 1)), "the latest step comes");
    assert!(
        seqs.len() < 5000,
        "the viewer is not made to catch up on the past: {} steps read",
        seqs.len()
    );
    assert!(seqs.windows(2).all(|w| w[0] < w[1]), "still in order");
    assert_eq!(
        seqs.len() as u64 + skipped,
        STEPS,
        "every step either reached the viewer or was counted as skipped"
    );
    assert_eq!(
        metric(&running.http, "servo_viewer_skipped_total").await,
        Some(skipped as f64)
    );
    running.service.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread")]
async fn the_sessions_stream_summarises_every_session() {
    let running = start(|_| {}).await;
    let http = Client::http(&running.http, None).unwrap();
    for id in ["a", "b"] {
        http.create(&config(id)).await.unwrap();
    }
    for seq in 0..10 {
        http.step("b", &measurement(seq, 0.01), STEP_TIMEOUT)
            .await
            .unwrap();
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    let (status, mut sse) = Sse::open(&running.http, "/v1/events?interval_ms=100", None).await;
    assert_eq!(status, 200);
    let (name, e) = sse.next().await.unwrap();
    assert_eq!(name, "sessions");
    let list: proto::SessionList = serde_json::from_value(e).unwrap();
    let ids: Vec<&str> = list.sessions.iter().map(|s| s.id.as_str()).collect();
    assert_eq!(ids, ["a", "b"]);
    let (a, b) = (&list.sessions[0], &list.sessions[1]);
    assert_eq!((a.steps, a.rate_hz, a.last_seen_s), (0, None, None));
    assert_eq!(b.steps, 10);
    // Ten steps about 10 ms apart (plus a round trip each): tens of steps a second.
    let rate = b.rate_hz.unwrap();
    assert!((5.0..=110.0).contains(&rate), "rate {rate} Hz");
    assert!(b.last_seen_s.unwrap() >= 0.0);
    // The next summary comes at the interval and sees a new step.
    http.step("a", &measurement(0, 0.01), STEP_TIMEOUT)
        .await
        .unwrap();
    let stepped = async {
        for _ in 0..50 {
            let (_, e) = sse.next().await?;
            let list: proto::SessionList = serde_json::from_value(e).ok()?;
            if list.sessions[0].steps == 1 {
                return Some(());
            }
        }
        None
    };
    assert!(stepped.await.is_some(), "a later summary has the new step");

    // Refusals are plain errors, as on every route.
    let (s, b) = raw(&running.http, "GET", "/v1/events?interval_ms=5", "", "").await;
    assert_eq!(s, 400, "{b}");
    assert!(b.contains("bad_query") && b.contains("interval_ms"), "{b}");
    let (s, b) = raw(&running.http, "GET", "/v1/sessions/nope/events", "", "").await;
    assert_eq!(s, 404, "{b}");
    assert!(b.contains("unknown_session"), "{b}");
    running.service.shutdown().await.unwrap();
}
