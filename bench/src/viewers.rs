//! Dashboards for the benchmark: readers of the service's server-sent event streams that
//! keep up (they read and count, as a browser does), so that what they cost the service and
//! the robots can be measured.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use tokio::io::{AsyncReadExt, AsyncWriteExt};

/// What a fleet run has watching it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Viewing {
    /// Nobody.
    None,
    /// One dashboard on the list of sessions: `GET /v1/events` (every 500 ms, as the page asks).
    List,
    /// One dashboard client holding every session's `GET /v1/sessions/{id}/events`.
    EverySession,
}

impl Viewing {
    pub fn name(self) -> &'static str {
        match self {
            Self::None => "none",
            Self::List => "the list",
            Self::EverySession => "every session's steps",
        }
    }
}

/// Open streams, reading until dropped.
pub struct Viewers {
    tasks: Vec<tokio::task::JoinHandle<()>>,
    events: Arc<AtomicU64>,
}

impl Viewers {
    /// Opens one stream per path on the service's HTTP port; returns once every stream has
    /// answered its headers.
    pub async fn open(http_port: u16, paths: &[String]) -> anyhow::Result<Viewers> {
        let events = Arc::new(AtomicU64::new(0));
        let mut tasks = Vec::with_capacity(paths.len());
        for path in paths {
            let mut stream = tokio::net::TcpStream::connect(("127.0.0.1", http_port)).await?;
            // HTTP/1.0: the body comes without chunk framing.
            let request = format!("GET {path} HTTP/1.0\r\nAccept: text/event-stream\r\n\r\n");
            stream.write_all(request.as_bytes()).await?;
            let mut head = [0u8; 12];
            stream.read_exact(&mut head).await?;
            anyhow::ensure!(
                &head[9..12] == b"200",
                "{path}: {:?}",
                String::from_utf8_lossy(&head)
            );
            let events = events.clone();
            tasks.push(tokio::spawn(async move {
                let mut buffer = vec![0u8; 64 * 1024];
                let mut last = 0u8;
                while let Ok(n) = stream.read(&mut buffer).await {
                    if n == 0 {
                        break;
                    }
                    // An event ends with a blank line.
                    let mut count = 0;
                    for &b in &buffer[..n] {
                        if b == b'\n' && last == b'\n' {
                            count += 1;
                        }
                        last = b;
                    }
                    events.fetch_add(count, Ordering::Relaxed);
                }
            }));
        }
        Ok(Viewers { tasks, events })
    }

    /// Events read so far, over every stream.
    pub fn events(&self) -> u64 {
        self.events.load(Ordering::Relaxed)
    }
}

/// A dashboard's fetches of a session's latest frame (`GET /v1/sessions/{id}/frame`), one
/// each [`FRAME_POLL`] after the last answer, as the page does; until dropped.
pub struct FramePoller {
    task: tokio::task::JoinHandle<()>,
    images: Arc<AtomicU64>,
}

/// The dashboard's wait between two fetches of a session's frame.
pub const FRAME_POLL: std::time::Duration = std::time::Duration::from_millis(300);

impl FramePoller {
    pub fn start(http_port: u16, id: &str) -> FramePoller {
        let images = Arc::new(AtomicU64::new(0));
        let request = format!("GET /v1/sessions/{id}/frame HTTP/1.0\r\n\r\n");
        let counted = images.clone();
        let task = tokio::spawn(async move {
            let mut answer = Vec::with_capacity(64 * 1024);
            loop {
                answer.clear();
                if let Ok(mut stream) =
                    tokio::net::TcpStream::connect(("127.0.0.1", http_port)).await
                    && stream.write_all(request.as_bytes()).await.is_ok()
                    && stream.read_to_end(&mut answer).await.is_ok()
                    && answer.get(9..12) == Some(b"200")
                {
                    counted.fetch_add(1, Ordering::Relaxed);
                }
                tokio::time::sleep(FRAME_POLL).await;
            }
        });
        FramePoller { task, images }
    }

    /// Frames (PNG images) fetched so far.
    pub fn images(&self) -> u64 {
        self.images.load(Ordering::Relaxed)
    }
}

impl Drop for FramePoller {
    fn drop(&mut self) {
        self.task.abort();
    }
}

impl Drop for Viewers {
    fn drop(&mut self) {
        for task in &self.tasks {
            task.abort();
        }
    }
}
