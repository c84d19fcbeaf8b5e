//! The smallest robot: create a session over zenoh, send one measurement, print the twist.
//!
//! Start a service first (`cargo run -p servo-server`), then
//! `cargo run -p servo-client --example step_once [tcp/127.0.0.1:7447]`.

use std::time::Duration;

use servo_client::{Client, ZenohOptions};

#[tokio::main(flavor = "multi_thread")]
async fn main() -> Result<(), servo_client::ClientError> {
    let endpoint = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "tcp/127.0.0.1:7447".into());
    let client = Client::zenoh(&ZenohOptions::connect(endpoint)).await?;
    let camera = proto::Camera::pinhole(800.0, 800.0, 320.0, 240.0);
    let mut config = proto::SessionConfig::new(camera, 4);
    config.id = Some("example".into());
    config.setpoint = Some(vec![
        [300.0, 200.0],
        [340.0, 200.0],
        [340.0, 280.0],
        [300.0, 280.0],
    ]);
    client.configure("example", &config).await?;
    let seen = proto::Measurement {
        seq: 0,
        points: vec![
            Some([290.0, 190.0]),
            Some([335.0, 195.0]),
            Some([345.0, 285.0]),
            Some([295.0, 290.0]),
        ],
        depths: None,
        velocity: None,
        stamp_ns: None,
        depth_priors: None,
        tool_pose: None,
    };
    let result = client
        .step("example", &seen, Duration::from_millis(500))
        .await?;
    println!(
        "status {:?}, RMS error {} px",
        result.status,
        result
            .image_error
            .map_or("-".to_string(), |e| format!("{:.2}", e.rms_px))
    );
    println!(
        "move the camera: v = {:?} m/s, w = {:?} rad/s",
        result.twist.linear, result.twist.angular
    );
    client.delete("example").await?;
    client.close().await;
    Ok(())
}
