//! Cameras for the benchmark: robots that send their sessions 640 x 480 mono8 frames of an
//! AprilTag at 12.5 Hz over zenoh and wait for each step, as a robot with only a camera
//! does, so that what the image path costs another robot's session of points can be
//! measured.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use nalgebra::{Rotation3, Vector3};
use proto::frame::{FrameHeader, ImageEncoding};
use servo_client::Client;
use servo_vision::FamilyKind;
use servo_vision::render::{Camera, PlacedTag, Renderer, Scene};

pub const WIDTH: usize = 640;
pub const HEIGHT: usize = 480;
const PERIOD: Duration = Duration::from_millis(80);

/// Image sessions, configured, and what their frames did.
pub struct Cameras {
    client: Arc<Client>,
    ids: Vec<String>,
    frame: Arc<Vec<u8>>,
    stepped: Arc<AtomicU64>,
    failed: Arc<AtomicU64>,
}

/// Cameras sending, until dropped.
pub struct Streaming(Vec<tokio::task::JoinHandle<()>>);

impl Drop for Streaming {
    fn drop(&mut self) {
        for task in &self.0 {
            task.abort();
        }
    }
}

impl Cameras {
    /// `n` sessions on tag 7, each a camera, on `client` (the cameras' own zenoh session).
    pub async fn configure(client: Client, n: usize) -> anyhow::Result<Cameras> {
        let ids: Vec<String> = (0..n).map(|k| format!("bench-camera-{k}")).collect();
        for id in &ids {
            client.configure(id, &config(id)?).await?;
        }
        Ok(Cameras {
            client: Arc::new(client),
            ids,
            frame: Arc::new(frame()?),
            stepped: Arc::new(AtomicU64::new(0)),
            failed: Arc::new(AtomicU64::new(0)),
        })
    }

    /// Every camera sending a frame each period, each waiting for its step, from `seq` on.
    pub fn stream(&self, seq: u64) -> Streaming {
        let tasks = self
            .ids
            .iter()
            .enumerate()
            .map(|(k, id)| {
                let (client, id, frame) = (self.client.clone(), id.clone(), self.frame.clone());
                let (stepped, failed) = (self.stepped.clone(), self.failed.clone());
                // Spread over the period, as cameras that were not started together are.
                let phase = PERIOD.mul_f64(k as f64 / self.ids.len() as f64);
                tokio::spawn(async move {
                    tokio::time::sleep(phase).await;
                    let mut tick = tokio::time::interval(PERIOD);
                    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
                    for seq in seq.. {
                        tick.tick().await;
                        let header = FrameHeader::raw(
                            seq,
                            ImageEncoding::Mono8,
                            WIDTH as u32,
                            HEIGHT as u32,
                        );
                        match client
                            .step_frame(&id, &header, &frame, Duration::from_secs(2))
                            .await
                        {
                            Ok(_) => stepped.fetch_add(1, Ordering::Relaxed),
                            Err(_) => failed.fetch_add(1, Ordering::Relaxed),
                        };
                    }
                })
            })
            .collect();
        Streaming(tasks)
    }

    pub fn count(&self) -> usize {
        self.ids.len()
    }

    /// Frames stepped so far, over every camera.
    pub fn stepped(&self) -> u64 {
        self.stepped.load(Ordering::Relaxed)
    }

    /// Frames refused or not answered in time.
    pub fn failed(&self) -> u64 {
        self.failed.load(Ordering::Relaxed)
    }
}

fn camera() -> anyhow::Result<Camera> {
    Ok(Camera {
        intrinsics: servo_law::Intrinsics::new(600.0, 600.0, 319.5, 239.5)?,
        distortion: Default::default(),
        width: WIDTH,
        height: HEIGHT,
    })
}

/// Tag 7, 10 cm, 45 cm away and a little turned: about 130 px across.
fn tag() -> PlacedTag {
    PlacedTag {
        id: 7,
        size: 0.1,
        rotation: *Rotation3::from_euler_angles(0.1, -0.05, 0.2).matrix(),
        translation: Vector3::new(0.01, 0.01, 0.45),
    }
}

/// The frame every camera sends: tag 7 on a grey background, mono8.
pub fn frame() -> anyhow::Result<Vec<u8>> {
    let scene = Scene {
        family: FamilyKind::Tag36h11,
        tags: vec![tag()],
        background: 120.0,
        white: 225.0,
        black: 25.0,
    };
    let image = Renderer::new(camera()?, FamilyKind::Tag36h11).render(&scene, 1.0, 3);
    Ok(image.pixels().to_vec())
}

/// A session that finds tag 7, its set-point the tag's corners a little nearer.
pub fn config(id: &str) -> anyhow::Result<proto::SessionConfig> {
    let renderer = Renderer::new(camera()?, FamilyKind::Tag36h11);
    let mut goal = tag();
    goal.translation.z = 0.4;
    let setpoint: Vec<[f64; 2]> = goal
        .corners()
        .iter()
        .map(|p| renderer.project(p))
        .collect::<Option<_>>()
        .ok_or_else(|| anyhow::anyhow!("the goal's corners are out of view"))?;
    let mut c: proto::SessionConfig = serde_json::from_value(serde_json::json!({
        "id": id,
        "camera": {"fx": 600.0, "fy": 600.0, "cx": 319.5, "cy": 239.5},
        "features": {"kind": "apriltag", "tags": [{"id": 7, "size": 0.1}]},
        "watchdog": 5.0,
        "history": 16,
    }))?;
    c.setpoint = Some(setpoint);
    Ok(c)
}
