//! What the workspace's tests share, in one place: a free loopback port, a process started
//! and waited for until it says it is ready, bounded in time, a condition polled until it
//! holds (bounded too), one sample of a service's `/metrics`, the command of an etcd member
//! on loopback, and the camera most tests look through. It depends on no crate of ours but `proto`, so that any of them can use it.
//! (The settings of a service on loopback are `servo_server::settings::Settings::loopback`.)

use std::io::{BufRead, BufReader};
use std::net::TcpListener;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::Duration;

/// A loopback port nobody listens on right now (bound, then released), below Linux's
/// ephemeral range (32768 and up): a port the system hands out for `:0` is also one it may
/// give the next outgoing connection, of this test or another, before the test binds it.
/// Each call of a process tries the next port from a start that differs between processes.
pub fn free_port() -> u16 {
    use std::sync::atomic::{AtomicU32, Ordering};
    const FIRST: u32 = 20_000;
    const SPAN: u32 = 12_000;
    static NEXT: AtomicU32 = AtomicU32::new(u32::MAX);
    let _ = NEXT.compare_exchange(
        u32::MAX,
        std::process::id().wrapping_mul(7919) % SPAN,
        Ordering::Relaxed,
        Ordering::Relaxed,
    );
    for _ in 0..SPAN {
        let port = (FIRST + NEXT.fetch_add(1, Ordering::Relaxed) % SPAN) as u16;
        if TcpListener::bind(("127.0.0.1", port)).is_ok() {
            return port;
        }
    }
    panic!("no free loopback port in {FIRST}-{}", FIRST + SPAN - 1)
}

/// `tcp/127.0.0.1:<port>`.
pub fn zenoh_endpoint(port: u16) -> String {
    format!("tcp/127.0.0.1:{port}")
}

/// A process did not say it was ready in time.
#[derive(Debug)]
pub struct NotReady(pub String);

impl std::fmt::Display for NotReady {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for NotReady {}

/// Waits, at most `limit`, for a line of `child`'s piped stdout that starts with `ready`,
/// and returns the rest of that line. The rest of its output is read and dropped, so that
/// the child never blocks on a full pipe.
pub fn wait_until_ready(
    child: &mut Child,
    ready: &str,
    limit: Duration,
) -> Result<String, NotReady> {
    wait_until_ready_keeping(child, ready, limit, Default::default())
}

/// [`wait_until_ready`], keeping every line of stdout in `log` as it comes.
pub fn wait_until_ready_keeping(
    child: &mut Child,
    ready: &str,
    limit: Duration,
    log: std::sync::Arc<std::sync::Mutex<Vec<String>>>,
) -> Result<String, NotReady> {
    let stdout = child
        .stdout
        .take()
        .ok_or_else(|| NotReady("the process's stdout is not piped".into()))?;
    let (tx, rx) = mpsc::channel();
    let wanted = ready.to_string();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if let Some(rest) = line.strip_prefix(&wanted) {
                let _ = tx.send(rest.to_string());
            }
            log.lock().unwrap_or_else(|p| p.into_inner()).push(line);
        }
    });
    rx.recv_timeout(limit)
        .map_err(|_| NotReady(format!("no line starting {ready:?} within {limit:?}")))
}

/// Starts `command` with its stdout piped and waits, at most `limit`, for a line that
/// starts with `ready`; returns the child and the rest of that line. Panics (after killing
/// the child) if it does not say it is ready in time: for tests.
pub fn spawn_until_ready(command: &mut Command, ready: &str, limit: Duration) -> (Child, String) {
    spawn_until_ready_keeping(command, ready, limit, Default::default())
}

/// [`spawn_until_ready`], keeping every line of the child's stdout in `log`.
pub fn spawn_until_ready_keeping(
    command: &mut Command,
    ready: &str,
    limit: Duration,
    log: std::sync::Arc<std::sync::Mutex<Vec<String>>>,
) -> (Child, String) {
    let mut child = command
        .stdout(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("{command:?} starts: {e}"));
    match wait_until_ready_keeping(&mut child, ready, limit, log) {
        Ok(rest) => (child, rest),
        Err(e) => {
            let _ = child.kill();
            let _ = child.wait();
            panic!("{command:?}: {e}");
        }
    }
}

/// The HTTP address in `servo-server`'s ready line (`servo-server ready http=<addr> ...`),
/// given what follows `servo-server ready `.
pub fn http_of_ready_line(rest: &str) -> Option<String> {
    rest.split_whitespace()
        .find_map(|w| w.strip_prefix("http="))
        .filter(|a| *a != "off")
        .map(str::to_string)
}

/// The camera of most tests: 800 px focal length, principal point at the centre of a
/// 640 x 480 image.
pub fn camera() -> proto::Camera {
    proto::Camera::pinhole(800.0, 800.0, 320.0, 240.0)
}

/// Polls `f` every 20 ms until it is true or `limit` passes; whether it became true.
pub async fn eventually(limit: Duration, mut f: impl AsyncFnMut() -> bool) -> bool {
    let end = tokio::time::Instant::now() + limit;
    loop {
        if f().await {
            return true;
        }
        if tokio::time::Instant::now() >= end {
            return false;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// One sample of the `GET /metrics` of the service at `base` (`http://host:port`), if it
/// answers within 5 s and has it.
pub async fn metric(base: &str, name: &str) -> Option<f64> {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let addr = base.trim_start_matches("http://");
    let exchange = async {
        let mut stream = tokio::net::TcpStream::connect(addr).await.ok()?;
        let request = format!("GET /metrics HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n");
        stream.write_all(request.as_bytes()).await.ok()?;
        let mut text = String::new();
        stream.read_to_string(&mut text).await.ok()?;
        Some(text)
    };
    let text = tokio::time::timeout(Duration::from_secs(5), exchange)
        .await
        .ok()??;
    text.lines()
        .find_map(|l| l.strip_prefix(name)?.strip_prefix(' ')?.trim().parse().ok())
}

/// The command of etcd member `name` (Debian's `etcd-server`) of the cluster `cluster`
/// (`name=http://host:port,...`, its peers' URLs), its data in `dir`, serving clients on
/// `clients` (comma-separated URLs) and peers on `peer`. Its election timeout is 500 ms:
/// etcd's shortest lease is 1.5 of them, so that it grants the service's 1 s leases.
pub fn etcd_member(
    name: &str,
    dir: &std::path::Path,
    clients: &str,
    peer: &str,
    cluster: &str,
) -> Command {
    let mut cmd = Command::new("etcd");
    cmd.args(["--name", name, "--data-dir"])
        .arg(dir)
        .args([
            "--listen-client-urls",
            clients,
            "--advertise-client-urls",
            clients,
        ])
        .args([
            "--listen-peer-urls",
            peer,
            "--initial-advertise-peer-urls",
            peer,
        ])
        .args(["--initial-cluster", cluster])
        .args([
            "--initial-cluster-state",
            "new",
            "--initial-cluster-token",
            "servo",
        ])
        .args(["--election-timeout", "500", "--heartbeat-interval", "50"])
        .stdout(Stdio::null());
    cmd
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_ready_line_gives_the_http_address() {
        assert_eq!(
            http_of_ready_line("http=127.0.0.1:8700 sessions=0").as_deref(),
            Some("127.0.0.1:8700")
        );
        assert_eq!(http_of_ready_line("http=off sessions=2"), None);
    }

    #[test]
    fn a_process_that_never_says_ready_is_killed_and_reported() {
        let started = std::time::Instant::now();
        let outcome = std::panic::catch_unwind(|| {
            spawn_until_ready(
                Command::new("sh").args(["-c", "echo starting; sleep 30"]),
                "ready",
                Duration::from_millis(300),
            )
        });
        assert!(outcome.is_err());
        assert!(started.elapsed() < Duration::from_secs(10));
        let (mut child, rest) = spawn_until_ready(
            Command::new("sh").args(["-c", "echo warming; echo 'ready now'; sleep 30"]),
            "ready ",
            Duration::from_secs(10),
        );
        assert_eq!(rest, "now");
        let _ = child.kill();
        let _ = child.wait();
    }
}
