//! The client library against a real service on loopback, over both transports: every
//! call, the error paths, and a service restart in the middle of a stream.

use std::time::Duration;

use proto::ErrorCode;
use proto::{Liveness, StepStatus};
use servo_client::{Client, ClientError, ZenohOptions};
use servo_server::service::Service;
use servo_server::settings::Settings;
use servo_testkit::free_port;

async fn service(http_port: u16, zenoh_port: u16, store: Option<std::path::PathBuf>) -> Service {
    let mut s = Settings::loopback(http_port, zenoh_port);
    s.store.path = store;
    s.store.flush_interval = 0.05;
    Service::start(&s).await.expect("service starts")
}

fn config(id: &str) -> proto::SessionConfig {
    let mut c = proto::SessionConfig::new(servo_testkit::camera(), 4);
    c.id = Some(id.into());
    c.setpoint = Some(square(0.0));
    c
}

fn square(shift: f64) -> Vec<[f64; 2]> {
    vec![
        [280.0 + shift, 200.0],
        [360.0 + shift, 205.0],
        [355.0, 285.0 + shift],
        [275.0, 280.0],
    ]
}

fn m(seq: u64, shift: f64) -> proto::Measurement {
    proto::Measurement {
        seq,
        points: square(shift).into_iter().map(Some).collect(),
        depths: None,
        velocity: None,
        stamp_ns: None,
        depth_priors: None,
        tool_pose: None,
    }
}

const T: Duration = Duration::from_secs(5);

async fn exercise(client: &Client, id: &str) {
    let info = client.create(&config(id)).await.unwrap();
    assert_eq!(info.id, id);
    assert_eq!(info.liveness, Liveness::Idle);
    assert!(
        client
            .list()
            .await
            .unwrap()
            .sessions
            .iter()
            .any(|s| s.id == id)
    );
    let mut stream = client.subscribe(id).await.unwrap();
    let first = client.step(id, &m(0, 6.0), T).await.unwrap();
    assert_eq!(first.status, StepStatus::Tracking);
    assert!(first.twist.linear.iter().any(|v| *v != 0.0));
    let streamed = tokio::time::timeout(T, stream.next())
        .await
        .unwrap()
        .unwrap();
    assert_eq!(streamed.seq, Some(0));
    client.step(id, &m(1, 5.0), T).await.unwrap();
    assert_eq!(client.history(id, 10).await.unwrap().steps.len(), 2);
    assert_eq!(client.state(id).await.unwrap().steps, 2);

    client
        .set_setpoint(id, &proto::Setpoint::points(square(1.0)))
        .await
        .unwrap();
    assert_eq!(client.state(id).await.unwrap().setpoint, Some(square(1.0)));
    let mut c = config(id);
    c.sigma = 0.2;
    assert_eq!(client.configure(id, &c).await.unwrap().config.sigma, 0.2);
    client.reset(id).await.unwrap();

    // Error paths.
    assert!(
        client.step(id, &m(1, 5.0), T).await.is_ok(),
        "a new configuration restarts the sequence"
    );
    match client.step(id, &m(1, 5.0), T).await {
        Err(ClientError::Rejected { code, message }) => {
            assert_eq!(code, ErrorCode::InvalidInput);
            assert!(message.contains("already"), "{message}");
        }
        other => panic!("duplicate: {other:?}"),
    }
    assert!(
        matches!(client.state("nobody").await, Err(ClientError::UnknownSession(id)) if id == "nobody")
    );
    assert!(matches!(
        client.step("nobody", &m(0, 0.0), T).await,
        Err(ClientError::UnknownSession(_))
    ));
    assert!(matches!(
        client.state("bad/id").await,
        Err(ClientError::InvalidArgument(_))
    ));
    let mut bad = config(id);
    bad.points = 2;
    assert!(
        matches!(client.configure(id, &bad).await, Err(ClientError::Rejected { code, .. }) if code == ErrorCode::InvalidConfig)
    );
    client.delete(id).await.unwrap();
    assert!(matches!(
        client.delete(id).await,
        Err(ClientError::UnknownSession(_))
    ));
}

#[tokio::test(flavor = "multi_thread")]
async fn every_call_over_http_and_zenoh() {
    let (hp, zp) = (free_port(), free_port());
    let service = service(hp, zp, None).await;
    let http = Client::http(&format!("http://127.0.0.1:{hp}"), None).unwrap();
    exercise(&http, "via-http").await;
    let zenoh = Client::zenoh(&ZenohOptions::connect(format!("tcp/127.0.0.1:{zp}")))
        .await
        .unwrap();
    exercise(&zenoh, "via-zenoh").await;
    zenoh.close().await;
    service.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread")]
async fn no_service_is_unreachable_or_a_timeout() {
    let http = Client::http(&format!("http://127.0.0.1:{}", free_port()), None).unwrap();
    assert!(matches!(
        http.list().await,
        Err(ClientError::Unreachable(_))
    ));
    assert!(matches!(
        http.step("a", &m(0, 0.0), T).await,
        Err(ClientError::Unreachable(_))
    ));
    assert!(matches!(
        Client::http("ftp://x", None),
        Err(ClientError::InvalidArgument(_))
    ));
    let zenoh = Client::zenoh(&ZenohOptions::connect(format!(
        "tcp/127.0.0.1:{}",
        free_port()
    )))
    .await;
    if let Ok(zenoh) = zenoh {
        let short = Duration::from_millis(300);
        assert!(matches!(
            zenoh.step("a", &m(0, 0.0), short).await,
            Err(ClientError::Timeout(_))
        ));
        assert!(matches!(
            zenoh.list().await,
            Err(ClientError::Unreachable(_))
        ));
        zenoh.close().await;
    }
}

#[tokio::test(flavor = "multi_thread")]
async fn a_service_restart_in_the_middle_of_a_stream() {
    let dir = std::env::temp_dir().join(format!("servo-client-restart-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let store = dir.join("s.redb");
    let (hp, zp) = (free_port(), free_port());
    let first = service(hp, zp, Some(store.clone())).await;
    let zenoh = Client::zenoh(&ZenohOptions::connect(format!("tcp/127.0.0.1:{zp}")))
        .await
        .unwrap();
    let http = Client::http(&format!("http://127.0.0.1:{hp}"), None).unwrap();
    zenoh.create(&config("r")).await.unwrap();
    let mut stream = zenoh.subscribe("r").await.unwrap();
    zenoh.step("r", &m(0, 6.0), T).await.unwrap();
    assert_eq!(
        tokio::time::timeout(T, stream.next())
            .await
            .unwrap()
            .unwrap()
            .seq,
        Some(0)
    );
    first.shutdown().await.unwrap();

    // While it is down: the robot gets a timeout, not a hang.
    assert!(matches!(
        zenoh
            .step("r", &m(1, 5.0), Duration::from_millis(200))
            .await,
        Err(ClientError::Timeout(_))
    ));
    let second = service(hp, zp, Some(store)).await;
    // HTTP retries its idempotent call; zenoh reconnects by itself (bounded wait).
    assert_eq!(http.state("r").await.unwrap().id, "r");
    let mut resumed = None;
    for seq in 2..200u64 {
        if let Ok(r) = zenoh
            .step("r", &m(seq, 4.0), Duration::from_millis(100))
            .await
        {
            resumed = Some(r);
            break;
        }
    }
    let resumed = resumed.expect("zenoh reconnected within 20 s");
    assert_ne!(resumed.status, StepStatus::Rejected);
    let streamed = tokio::time::timeout(T, async {
        loop {
            match stream.next().await {
                Some(r) if r.seq == resumed.seq => return r,
                Some(_) => continue,
                None => panic!("stream ended"),
            }
        }
    })
    .await
    .expect("the same stream carries twists after the restart");
    assert_eq!(streamed.twist, resumed.twist);
    zenoh.close().await;
    second.shutdown().await.unwrap();
    let _ = std::fs::remove_dir_all(&dir);
}

/// The two examples of the client library's documentation, as written there, against a
/// real service: over zenoh (a robot) and over HTTP (a tool).
#[tokio::test(flavor = "multi_thread")]
async fn the_documented_examples_run_as_written() {
    let (hp, zp) = (free_port(), free_port());
    let s = service(hp, zp, None).await;
    let measurement = || proto::Measurement {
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
    let setpoint = vec![
        [300.0, 200.0],
        [340.0, 200.0],
        [340.0, 280.0],
        [300.0, 280.0],
    ];
    let camera = servo_testkit::camera();

    let client = Client::zenoh(&ZenohOptions::connect(format!("tcp/127.0.0.1:{zp}")))
        .await
        .unwrap();
    let mut config = proto::SessionConfig::new(camera, 4);
    config.id = Some("arm1".into());
    config.setpoint = Some(setpoint.clone());
    client.configure("arm1", &config).await.unwrap();
    let result = client
        .step("arm1", &measurement(), Duration::from_millis(100))
        .await
        .unwrap();
    assert_ne!(result.twist, proto::Twist::ZERO, "{result:?}");
    client.close().await;

    let client = Client::http(&format!("http://127.0.0.1:{hp}"), None).unwrap();
    let mut config = proto::SessionConfig::new(camera, 4);
    config.id = Some("cam1".into());
    config.law = proto::LawConfig::FixedDepth {
        depth: 0.4,
        at: proto::InteractionAt::Current,
    };
    config.setpoint = Some(setpoint);
    client.create(&config).await.unwrap();
    let result = client
        .step("cam1", &measurement(), Duration::from_secs(1))
        .await
        .unwrap();
    assert_eq!(result.status, StepStatus::Tracking);
    assert_ne!(result.twist, proto::Twist::ZERO);
    let sessions = client.list().await.unwrap().sessions;
    let cam1 = sessions.iter().find(|s| s.id == "cam1").unwrap();
    assert_eq!(cam1.steps, 1);
    s.shutdown().await.unwrap();
}
