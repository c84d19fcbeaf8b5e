//! What the service tests share: free loopback ports, an in-process service on them, and a
//! session configuration with a reachable set-point.

#![allow(dead_code)]

pub mod camera;
pub mod ros2;

use std::time::Duration;

use tokio::io::{AsyncReadExt, AsyncWriteExt};

use servo_client::{Client, ZenohOptions};
use servo_server::service::Service;
use servo_server::settings::Settings;
pub use servo_testkit::{eventually, free_port, metric};

pub struct Running {
    pub service: Service,
    pub http: String,
    pub zenoh: String,
}

/// A service on loopback: HTTP on an ephemeral port, zenoh listening on a free port,
/// multicast scouting off, no store unless one is given.
pub async fn start(customise: impl FnOnce(&mut Settings)) -> Running {
    let port = free_port();
    let zenoh = servo_testkit::zenoh_endpoint(port);
    let mut settings = servo_server::settings::Settings::loopback(0, port);
    customise(&mut settings);
    let service = Service::start(&settings).await.expect("service starts");
    let http = format!("http://{}", service.http_addr.expect("HTTP on"));
    Running {
        service,
        http,
        zenoh,
    }
}

pub async fn zenoh_client(endpoint: &str) -> Client {
    Client::zenoh(&ZenohOptions::connect(endpoint))
        .await
        .expect("zenoh client")
}

/// A zenoh client that steps in the compact encodings.
pub async fn compact_client(endpoint: &str) -> Client {
    Client::zenoh(&ZenohOptions {
        compact: true,
        ..ZenohOptions::connect(endpoint)
    })
    .await
    .expect("compact zenoh client")
}

pub use servo_testkit::camera;

/// Eight points of a box seen from 0.4 m, and the same box displaced.
pub fn scene(shift: f64) -> Vec<[f64; 2]> {
    (0..8)
        .map(|i| {
            let a = i as f64 * std::f64::consts::TAU / 8.0;
            let (x, y, z) = (
                0.06 * a.cos() + shift,
                0.05 * a.sin() - shift / 2.0,
                0.4 + 0.03 * (i % 2) as f64,
            );
            [800.0 * x / z + 320.0, 800.0 * y / z + 240.0]
        })
        .collect()
}

pub fn config(id: &str) -> proto::SessionConfig {
    let mut c = proto::SessionConfig::new(camera(), 8);
    c.id = Some(id.to_string());
    c.setpoint = Some(scene(0.0));
    c
}

pub fn measurement(seq: u64, shift: f64) -> proto::Measurement {
    proto::Measurement {
        seq,
        points: scene(shift).into_iter().map(Some).collect(),
        depths: None,
        velocity: None,
        stamp_ns: None,
        depth_priors: None,
        tool_pose: None,
    }
}

pub const STEP_TIMEOUT: Duration = Duration::from_secs(5);

/// One raw HTTP/1.1 exchange: (status, body).
pub async fn raw(base: &str, method: &str, path: &str, headers: &str, body: &str) -> (u16, String) {
    raw_bytes(base, method, path, headers, body.as_bytes()).await
}

/// [`raw`] with a body of bytes.
pub async fn raw_bytes(
    base: &str,
    method: &str,
    path: &str,
    headers: &str,
    body: &[u8],
) -> (u16, String) {
    let addr = base.trim_start_matches("http://");
    let mut stream = tokio::net::TcpStream::connect(addr).await.expect("connect");
    let request = format!(
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n{headers}Content-Length: {}\r\n\r\n",
        body.len()
    );
    stream.write_all(request.as_bytes()).await.expect("write");
    // The service may answer (413) before it has read a large body, and close.
    let _ = stream.write_all(body).await;
    let mut response = Vec::new();
    tokio::time::timeout(Duration::from_secs(20), stream.read_to_end(&mut response))
        .await
        .expect("answer in time")
        .expect("read");
    let text = String::from_utf8_lossy(&response).to_string();
    let status = text[9..12].parse().expect("status code");
    let body = text
        .split_once("\r\n\r\n")
        .map(|(_, b)| b.to_string())
        .unwrap_or_default();
    (status, body)
}

/// Waits (at most 5 s) for a metric to have the value.
pub async fn await_metric(base: &str, name: &str, value: f64) {
    let reached = eventually(Duration::from_secs(5), async || {
        metric(base, name).await == Some(value)
    })
    .await;
    assert!(
        reached,
        "{name} never became {value}: {:?}",
        metric(base, name).await
    );
}
