//! What seeing a camera's frames costs. A camera steps a session of frames in blocks of
//! three kinds, in turn: plain; watched (a dashboard on its page: the session's event
//! stream, and its latest frame fetched as the page fetches it); and recorded (a session
//! configured the same but `record = true`, every frame into its MCAP file). Through all
//! of them a robot of points steps a session of its own every 10 ms, so the cost shows on
//! the camera's own round trip and on another session's, in the same run.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use hdrhistogram::Histogram;
use proto::frame::{FrameHeader, ImageEncoding};
use servo_client::{Client, ZenohOptions};
use servo_testkit::free_port;

use crate::viewers::{FramePoller, Viewers};
use crate::{Percentiles, cameras, histogram, measurement, percentiles, session_config, us};

/// A camera at 25 Hz, a common frame rate.
const CAMERA_PERIOD: Duration = Duration::from_millis(40);
/// The robot of points, as in the other paced rows.
const POINTS_PERIOD: Duration = Duration::from_millis(10);
/// Rounds of the three kinds of block.
const ROUNDS: usize = 10;

const PLAIN: &str = "bench-seen-camera";
const RECORDED: &str = "bench-seen-camera-recorded";
const POINTS: &str = "bench-seen-points";

/// The kinds of block, and the index of each one's histogram.
#[derive(Clone, Copy, PartialEq)]
enum Kind {
    Plain = 0,
    Watched = 1,
    Recorded = 2,
}

/// No block under way: the points robot's steps then count nowhere.
const BETWEEN: usize = 3;

/// Percentiles of each kind of block.
#[derive(serde::Serialize, Clone, Copy)]
pub struct Kinds {
    pub plain: Percentiles,
    pub watched: Percentiles,
    pub recorded: Percentiles,
}

impl Kinds {
    fn of(h: &[Histogram<u64>; 3]) -> Kinds {
        Kinds {
            plain: percentiles(&h[0]),
            watched: percentiles(&h[1]),
            recorded: percentiles(&h[2]),
        }
    }
}

#[derive(serde::Serialize)]
pub struct FramesSeen {
    /// The camera's frame round trips (frame out, result back).
    pub camera: Kinds,
    /// The robot of points' round trips while the camera's blocks ran.
    pub points: Kinds,
    /// The camera's frames stepped, and refused or not answered.
    pub frames_stepped: u64,
    pub frames_failed: u64,
    /// What the dashboard read: step events, and frames (PNG).
    pub events: u64,
    pub images: u64,
    /// What the recording wrote, and lost.
    pub recorded_messages: u64,
    pub recording_dropped: u64,
}

/// The measurement, `frames` of each kind, against a service of its own that records into
/// a folder of its own.
pub async fn measure(frames: usize) -> anyhow::Result<FramesSeen> {
    let recordings = std::env::temp_dir().join(format!("servo-bench-seen-{}", std::process::id()));
    let (hp, zp) = (free_port(), free_port());
    let server = crate::spawn_server(hp, zp, true, Some(&recordings), &[])?;
    let result = run(
        hp,
        &ZenohOptions::connect(format!("tcp/127.0.0.1:{zp}")),
        frames,
    )
    .await;
    drop(server);
    let _ = std::fs::remove_dir_all(&recordings);
    result
}

async fn run(http_port: u16, service: &ZenohOptions, frames: usize) -> anyhow::Result<FramesSeen> {
    let mut camera = Camera::open(service).await?;
    let points = Client::zenoh(&ZenohOptions {
        compact: true,
        ..service.clone()
    })
    .await?;
    points.configure(POINTS, &session_config(POINTS)).await?;

    let block = frames.div_ceil(ROUNDS);
    for _ in 0..block {
        camera.step(PLAIN).await;
        camera.step(RECORDED).await;
    }
    let kind = Arc::new(AtomicUsize::new(BETWEEN));
    let stop = Arc::new(AtomicBool::new(false));
    let robot = tokio::spawn(robot(points, kind.clone(), stop.clone()));

    let mut h = [histogram(), histogram(), histogram()];
    let (mut events, mut images) = (0, 0);
    let order = [Kind::Plain, Kind::Watched, Kind::Recorded];
    for round in 0..ROUNDS {
        // Each kind first in a third of the rounds, so that drift within a round falls
        // on all three alike.
        for k in 0..3 {
            let this = order[(round + k) % 3];
            let watching = if this == Kind::Watched {
                let stream = [format!("/v1/sessions/{PLAIN}/events")];
                Some((
                    Viewers::open(http_port, &stream).await?,
                    FramePoller::start(http_port, PLAIN),
                ))
            } else {
                None
            };
            let id = if this == Kind::Recorded {
                RECORDED
            } else {
                PLAIN
            };
            kind.store(this as usize, Ordering::Relaxed);
            for _ in 0..block {
                if let Some(took) = camera.step(id).await {
                    h[this as usize].record(us(took))?;
                }
            }
            kind.store(BETWEEN, Ordering::Relaxed);
            if let Some((viewers, poller)) = watching {
                events += viewers.events();
                images += poller.images();
            }
            // Longer than the service takes to notice a viewer gone.
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }
    stop.store(true, Ordering::Relaxed);
    let points = robot.await??;
    let recording = camera
        .client
        .state(RECORDED)
        .await?
        .recording
        .ok_or_else(|| anyhow::anyhow!("{RECORDED} is not recorded"))?;
    anyhow::ensure!(
        recording.error.is_none(),
        "the recording stopped: {:?}",
        recording.error
    );
    camera.client.close().await;
    Ok(FramesSeen {
        camera: Kinds::of(&h),
        points: Kinds::of(&points),
        frames_stepped: camera.stepped,
        frames_failed: camera.failed,
        events,
        images,
        recorded_messages: recording.messages,
        recording_dropped: recording.dropped,
    })
}

/// The robot of points: a step each period until `stop`, its round trip counted under the
/// kind of block it fell in entirely.
async fn robot(
    client: Client,
    kind: Arc<AtomicUsize>,
    stop: Arc<AtomicBool>,
) -> anyhow::Result<[Histogram<u64>; 3]> {
    let mut h = [histogram(), histogram(), histogram()];
    let mut tick = tokio::time::interval(POINTS_PERIOD);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut seq = 0;
    while !stop.load(Ordering::Relaxed) {
        tick.tick().await;
        let before = kind.load(Ordering::Relaxed);
        let t = Instant::now();
        client
            .step(POINTS, &measurement(seq), Duration::from_secs(2))
            .await?;
        let took = t.elapsed();
        seq += 1;
        if before < BETWEEN && kind.load(Ordering::Relaxed) == before {
            h[before].record(us(took))?;
        }
    }
    client.close().await;
    Ok(h)
}

/// The camera: its own zenoh session (a robot of its own), its two sessions, one frame.
struct Camera {
    client: Client,
    frame: Vec<u8>,
    seq: u64,
    tick: tokio::time::Interval,
    stepped: u64,
    failed: u64,
}

impl Camera {
    async fn open(service: &ZenohOptions) -> anyhow::Result<Camera> {
        let client = Client::zenoh(service).await?;
        for id in [PLAIN, RECORDED] {
            let mut config = cameras::config(id)?;
            config.record = id == RECORDED;
            client.configure(id, &config).await?;
        }
        let mut tick = tokio::time::interval(CAMERA_PERIOD);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        Ok(Camera {
            client,
            frame: cameras::frame()?,
            seq: 0,
            tick,
            stepped: 0,
            failed: 0,
        })
    }

    /// The next frame to session `id`, at the camera's rate: its round trip, or `None`
    /// when it was refused or not answered.
    async fn step(&mut self, id: &str) -> Option<Duration> {
        self.tick.tick().await;
        self.seq += 1;
        let header = FrameHeader::raw(
            self.seq,
            ImageEncoding::Mono8,
            cameras::WIDTH as u32,
            cameras::HEIGHT as u32,
        );
        let t = Instant::now();
        let stepped = self
            .client
            .step_frame(id, &header, &self.frame, Duration::from_secs(2))
            .await;
        let took = t.elapsed();
        match stepped {
            Ok(r) if r.visible_points == 4 => {
                self.stepped += 1;
                Some(took)
            }
            _ => {
                self.failed += 1;
                None
            }
        }
    }
}
