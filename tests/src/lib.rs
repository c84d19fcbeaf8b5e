//! Helpers for the end-to-end tests: find (or build) the real binaries, start them on
//! loopback with free ports and multicast scouting off, and stop them whatever happens.

pub mod browser;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

pub use servo_testkit::{camera, eventually, free_port, metric};

/// The workspace's binary `name`, brought up to date once per test run (a no-op when
/// `cargo test --workspace` has just built it, and no stale binary when only this crate's
/// tests run).
pub fn binary(name: &str) -> PathBuf {
    static BUILT: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    let dir = BUILT.get_or_init(|| {
        // target/<profile>/deps/<this test> -> target/<profile>
        let exe = std::env::current_exe().expect("test executable");
        let dir = exe
            .parent()
            .and_then(Path::parent)
            .expect("target directory")
            .to_path_buf();
        let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
        let mut build = Command::new(cargo);
        build.args([
            "build",
            "--bins",
            "-p",
            "servo-server",
            "-p",
            "sim-robot",
            "-p",
            "servo-bench",
            "-p",
            "servo-client",
            // Selected so that its features (TLS) are the binaries' too, as in `cargo test`.
            "-p",
            "servo-e2e",
        ]);
        if dir.file_name().is_some_and(|p| p == "release") {
            build.arg("--release");
        }
        let status = build.status().expect("cargo runs");
        assert!(status.success(), "building the binaries");
        dir
    });
    dir.join(name)
}

/// A child process that is killed when dropped.
pub struct Process {
    pub child: Child,
}

impl Drop for Process {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Process {
    pub fn signal(&self, signal: &str) {
        let _ = Command::new("kill")
            .args([signal, &self.child.id().to_string()])
            .status();
    }

    /// Waits up to `limit` for the exit; kills the process if it has not exited by then.
    pub fn wait(mut self, limit: Duration) -> Option<std::process::ExitStatus> {
        let end = std::time::Instant::now() + limit;
        while std::time::Instant::now() < end {
            if let Ok(Some(status)) = self.child.try_wait() {
                return Some(status);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        None
    }
}

/// A running `servo-server`.
pub struct Server {
    pub process: Process,
    pub http: String,
    pub zenoh: String,
    /// What it has written to stdout (its log, at `RUST_LOG=warn`) so far.
    pub log: std::sync::Arc<std::sync::Mutex<Vec<String>>>,
}

impl Server {
    /// Its log so far, one string.
    pub fn log(&self) -> String {
        self.log.lock().unwrap().join("\n")
    }
}

/// Starts `servo-server` on the given ports and waits (at most 30 s) for its ready line.
pub fn server(http_port: u16, zenoh_port: u16, store: Option<&Path>) -> Server {
    server_with(http_port, zenoh_port, store, &[])
}

/// [`server`] with more command-line arguments.
pub fn server_with(
    http_port: u16,
    zenoh_port: u16,
    store: Option<&Path>,
    extra: &[&str],
) -> Server {
    let mut cmd = Command::new(binary("servo-server"));
    cmd.args(extra);
    cmd.arg("--http-listen")
        .arg(format!("127.0.0.1:{http_port}"))
        .arg("--zenoh-listen")
        .arg(format!("tcp/127.0.0.1:{zenoh_port}"))
        .args(["--multicast-scouting", "false", "--flush-interval", "0.2"])
        .env("RUST_LOG", "warn");
    match store {
        Some(path) => cmd.arg("--store").arg(path),
        None => cmd.arg("--no-store"),
    };
    let log = std::sync::Arc::default();
    let (child, _) = servo_testkit::spawn_until_ready_keeping(
        &mut cmd,
        "servo-server ready",
        Duration::from_secs(30),
        std::sync::Arc::clone(&log),
    );
    Server {
        process: Process { child },
        http: format!("http://127.0.0.1:{http_port}"),
        zenoh: format!("tcp/127.0.0.1:{zenoh_port}"),
        log,
    }
}

/// Starts `sim-robot` with `args` (output into `out`); stdout and stderr are kept.
pub fn robot(args: &[&str], out: &Path) -> Process {
    let child = Command::new(binary("sim-robot"))
        .args(args)
        .arg("--out")
        .arg(out)
        .env("RUST_LOG", "warn,sim_robot=info")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("sim-robot starts");
    Process { child }
}

/// The summary a finished run left in `out`.
pub fn summary(out: &Path, scenario: &str) -> serde_json::Value {
    let path = out.join(format!("{scenario}-summary.json"));
    serde_json::from_str(
        &std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display())),
    )
    .expect("summary JSON")
}

/// A fresh temporary directory for one test.
pub fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("servo-e2e-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}
