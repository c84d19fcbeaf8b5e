//! The real `servo-server` binary, killed and restarted on the same store: its sessions come
//! back as they were (configuration, set-point, depth estimates).

mod support;

use std::process::{Child, Command};
use std::time::{Duration, Instant};

use servo_client::Client;
use support::*;

struct Server {
    child: Child,
    http: String,
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Starts the binary and waits (at most 20 s) for its ready line.
fn spawn(store: &std::path::Path) -> Server {
    let mut command = Command::new(env!("CARGO_BIN_EXE_servo-server"));
    command
        .args(["--http-listen", "127.0.0.1:0", "--zenoh-listen"])
        .arg(servo_testkit::zenoh_endpoint(free_port()))
        .args(["--multicast-scouting", "false"])
        .arg("--store")
        .arg(store)
        .args(["--flush-interval", "0.1"])
        .env("RUST_LOG", "warn");
    let (child, ready) = servo_testkit::spawn_until_ready(
        &mut command,
        "servo-server ready ",
        Duration::from_secs(20),
    );
    let addr = servo_testkit::http_of_ready_line(&ready).expect("HTTP is on");
    Server {
        child,
        http: format!("http://{addr}"),
    }
}

fn terminate(mut server: Server) {
    let pid = server.child.id().to_string();
    let status = Command::new("kill")
        .args(["-TERM", &pid])
        .status()
        .expect("kill runs");
    assert!(status.success());
    let end = Instant::now() + Duration::from_secs(15);
    loop {
        if let Some(exit) = server.child.try_wait().expect("wait") {
            assert!(exit.success(), "graceful exit, got {exit}");
            return;
        }
        assert!(Instant::now() < end, "no exit within 15 s of SIGTERM");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// `servo_store_synced_seconds` from the service's `/metrics`.
async fn synced_seconds(base: &str) -> f64 {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let addr = base.trim_start_matches("http://");
    let mut stream = tokio::net::TcpStream::connect(addr).await.expect("connect");
    let request = format!("GET /metrics HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n");
    stream.write_all(request.as_bytes()).await.expect("write");
    let mut response = String::new();
    tokio::time::timeout(Duration::from_secs(5), stream.read_to_string(&mut response))
        .await
        .expect("an answer in time")
        .expect("read");
    response
        .lines()
        .find_map(|l| l.strip_prefix("servo_store_synced_seconds "))
        .and_then(|v| v.trim().parse().ok())
        .expect("the store's metrics")
}

/// Waits until the store has committed every change made before now.
async fn wait_until_synced(base: &str) {
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_secs_f64();
    assert!(
        eventually(Duration::from_secs(10), async || synced_seconds(base).await
            > now)
        .await,
        "the store caught up within 10 s"
    );
}

#[tokio::test(flavor = "multi_thread")]
async fn sessions_survive_a_kill_and_a_graceful_restart() {
    let dir = std::env::temp_dir().join(format!("servo-restart-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let store = dir.join("sessions.redb");

    let server = spawn(&store);
    let client = Client::http(&server.http, None).unwrap();
    let mut c = config("kept");
    c.law = proto::LawConfig::Adaptive(proto::AdaptiveConfig {
        initial_depth: 0.3,
        ..Default::default()
    });
    client.create(&c).await.unwrap();
    let goal = proto::Setpoint::points(scene(0.005));
    client.set_setpoint("kept", &goal).await.unwrap();
    for k in 0..6u64 {
        client
            .step(
                "kept",
                &measurement(k, 0.03 - 0.003 * k as f64),
                STEP_TIMEOUT,
            )
            .await
            .unwrap();
    }
    let before = client.state("kept").await.unwrap();
    assert!(
        before
            .depths
            .iter()
            .any(|d| (d.unwrap() - 0.3).abs() > 1e-9),
        "the estimates moved: {:?}",
        before.depths
    );
    // Until the store says everything changed by now is on disk, then SIGKILL: nothing
    // graceful.
    wait_until_synced(&server.http).await;
    drop(server);

    let server = spawn(&store);
    let client = Client::http(&server.http, None).unwrap();
    let after = client.state("kept").await.unwrap();
    assert_eq!(after.config, before.config);
    assert_eq!(after.setpoint, Some(goal.points.clone()));
    assert_eq!(after.depths, before.depths);
    // It steps on from there, and a graceful stop keeps even the very last estimates.
    for k in 6..9u64 {
        client
            .step(
                "kept",
                &measurement(k, 0.03 - 0.003 * k as f64),
                STEP_TIMEOUT,
            )
            .await
            .unwrap();
    }
    let last = client.state("kept").await.unwrap();
    assert_ne!(last.depths, before.depths);
    terminate(server);

    let server = spawn(&store);
    let client = Client::http(&server.http, None).unwrap();
    let restored = client.state("kept").await.unwrap();
    assert_eq!(restored.depths, last.depths);
    assert_eq!(restored.setpoint, Some(goal.points));
    client.delete("kept").await.unwrap();
    wait_until_synced(&server.http).await;
    drop(server);
    let server = spawn(&store);
    let client = Client::http(&server.http, None).unwrap();
    assert!(
        client.list().await.unwrap().sessions.is_empty(),
        "a deletion is kept too"
    );
    drop(server);
    let _ = std::fs::remove_dir_all(&dir);
}
