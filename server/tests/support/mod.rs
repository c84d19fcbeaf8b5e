//! What the service tests share: free loopback ports, an in-process service on them, and a
//! session configuration with a reachable set-point.

#![allow(dead_code)]

use std::time::Duration;

use servo_client::{Client, ZenohOptions};
use servo_server::service::Service;
use servo_server::settings::Settings;
pub use servo_testkit::free_port;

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
    let mut settings = servo_testkit::loopback_settings(0, port);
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

pub fn camera() -> proto::Camera {
    proto::Camera {
        fx: 800.0,
        fy: 800.0,
        cx: 320.0,
        cy: 240.0,
    }
}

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
    }
}

pub const STEP_TIMEOUT: Duration = Duration::from_secs(5);

/// Polls `f` every 20 ms until it is true or `limit` passes.
pub async fn eventually(limit: Duration, mut f: impl AsyncFnMut() -> bool) -> bool {
    let end = tokio::time::Instant::now() + limit;
    while tokio::time::Instant::now() < end {
        if f().await {
            return true;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    false
}
