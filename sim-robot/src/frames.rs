//! The camera that takes frames (`--camera images`): what it sees at a pose, rendered by
//! `servo_vision::render` (the scenario's tags on the object, the lens, a grey level of
//! noise, motion blur over the exposure), and the frame as it goes to the service: raw
//! mono8 pixels, or a PNG or JPEG file, behind its header.

use std::collections::VecDeque;

use nalgebra::Isometry3;
use proto::frame::{FrameHeader, ImageEncoding};
use servo_vision::render::{PlacedTag, Renderer, Scene};
use servo_vision::{FamilyKind, GrayImage};

use crate::scenario::Scenario;

/// Camera poses a frame's motion blur may reach back to, ms.
const HISTORY: usize = 100;
/// Scenes averaged over an exposure.
const SUBFRAMES: usize = 4;

pub struct FrameCamera {
    renderer: Renderer,
    tags: Vec<(u32, f64)>,
    tags_in_world: Vec<Isometry3<f64>>,
    noise: f64,
    exposure_ms: usize,
    encoding: ImageEncoding,
    levels: [f64; 3],
    /// The camera's recent poses, one a millisecond, the newest last.
    recent: VecDeque<Isometry3<f64>>,
    seed: u64,
}

impl FrameCamera {
    pub fn new(scenario: &Scenario) -> anyhow::Result<Self> {
        let r = &scenario.render;
        let mut renderer = Renderer::new(scenario.camera.renderer_camera()?, FamilyKind::Tag36h11);
        renderer.supersampling = r.supersampling.max(1);
        let encoding = ImageEncoding::from_name(&r.encoding)
            .ok_or_else(|| anyhow::anyhow!("render.encoding {:?}", r.encoding))?;
        Ok(Self {
            renderer,
            tags: scenario.tags.iter().map(|t| (t.id, t.size)).collect(),
            tags_in_world: scenario.tags_in_world(),
            noise: r.noise,
            exposure_ms: ((r.exposure * 1000.0).round() as usize).min(HISTORY - 1),
            encoding,
            levels: [r.background, r.white, r.black],
            recent: VecDeque::with_capacity(HISTORY),
            seed: scenario.noise.seed,
        })
    }

    /// The camera moved to `pose` (a millisecond of the arm's loop).
    pub fn moved(&mut self, pose: Isometry3<f64>) {
        if self.recent.len() == HISTORY {
            self.recent.pop_front();
        }
        self.recent.push_back(pose);
    }

    fn scene(&self, camera: &Isometry3<f64>) -> Scene {
        let tags = self
            .tags
            .iter()
            .zip(&self.tags_in_world)
            .map(|(&(id, size), world)| {
                let in_camera = camera.inverse() * world;
                PlacedTag {
                    id,
                    size,
                    rotation: *in_camera.rotation.to_rotation_matrix().matrix(),
                    translation: in_camera.translation.vector,
                }
            })
            .collect();
        let [background, white, black] = self.levels;
        Scene {
            family: FamilyKind::Tag36h11,
            tags,
            background,
            white,
            black,
        }
    }

    /// What the camera sees at `pose`, frame `seq`: the mean of the scene over the exposure
    /// that ended there.
    pub fn take(&self, pose: &Isometry3<f64>, seq: u64) -> GrayImage {
        let n = self.recent.len();
        let scenes: Vec<Scene> = if self.exposure_ms == 0 || n < 2 {
            vec![self.scene(pose)]
        } else {
            let reach = self.exposure_ms.min(n - 1);
            (0..SUBFRAMES)
                .map(|k| {
                    let back = reach * k / (SUBFRAMES - 1);
                    self.scene(&self.recent[n - 1 - back])
                })
                .collect()
        };
        self.renderer.expose(
            &scenes,
            self.noise,
            self.seed.wrapping_mul(1_000_003).wrapping_add(seq),
        )
    }

    /// A frame as it goes to the service, and its header (`seq`, the measured velocity,
    /// the true depths for the known-depth law).
    pub fn encode(
        &self,
        image: &GrayImage,
        m: &proto::Measurement,
    ) -> anyhow::Result<(FrameHeader, Vec<u8>)> {
        let (w, h) = (image.width() as u32, image.height() as u32);
        let (bytes, width, height) = match self.encoding {
            ImageEncoding::Png => (png(image)?, 0, 0),
            ImageEncoding::Jpeg => (jpeg(image)?, 0, 0),
            _ => (image.pixels().to_vec(), w, h),
        };
        let header = FrameHeader {
            seq: m.seq,
            encoding: self.encoding,
            width,
            height,
            stride: 0,
            stamp_ns: None,
            velocity: m.velocity,
            depths: m.depths.clone(),
            tool_pose: m.tool_pose,
        };
        Ok((header, bytes))
    }

    /// The points a result's detections give, in the session's order (the scenario's tags,
    /// four corners each); `None` for a tag not found.
    pub fn points_of(&self, detections: &[proto::TagDetection]) -> Vec<Option<[f64; 2]>> {
        self.tags
            .iter()
            .flat_map(|(id, _)| {
                let found = detections.iter().find(|d| d.id == *id);
                (0..4).map(move |k| found.map(|d| d.corners[k]))
            })
            .collect()
    }
}

/// `image` as a PNG file.
pub fn png(image: &GrayImage) -> anyhow::Result<Vec<u8>> {
    use image::ImageEncoder;
    let mut out = Vec::new();
    image::codecs::png::PngEncoder::new(&mut out).write_image(
        image.pixels(),
        image.width() as u32,
        image.height() as u32,
        image::ColorType::L8,
    )?;
    Ok(out)
}

/// `image` as a JPEG file (quality 95).
fn jpeg(image: &GrayImage) -> anyhow::Result<Vec<u8>> {
    let mut out = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 95).encode(
        image.pixels(),
        image.width() as u32,
        image.height() as u32,
        image::ColorType::L8,
    )?;
    Ok(out)
}

/// A frame as a picture: the points found in it (green, each tag's outline, a ring on its
/// first corner, the top-left as printed), the set-point (red crosses and dashed
/// outlines), and a line from each found point to where it should be (yellow). PNG.
pub fn picture(
    image: &GrayImage,
    found: &[Option<[f64; 2]>],
    setpoint: &[[f64; 2]],
) -> anyhow::Result<Vec<u8>> {
    let (w, h) = (image.width(), image.height());
    let mut rgb: Vec<u8> = image.pixels().iter().flat_map(|&g| [g, g, g]).collect();
    // Two pixels wide, to be seen at a glance.
    let mut dot = |x: f64, y: f64, colour: [u8; 3]| {
        for (dx, dy) in [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)] {
            let (x, y) = ((x - 0.5 + dx).round(), (y - 0.5 + dy).round());
            if x >= 0.0 && y >= 0.0 && (x as usize) < w && (y as usize) < h {
                let i = 3 * (y as usize * w + x as usize);
                rgb[i..i + 3].copy_from_slice(&colour);
            }
        }
    };
    const GREEN: [u8; 3] = [40, 220, 60];
    const RED: [u8; 3] = [235, 40, 40];
    const YELLOW: [u8; 3] = [250, 210, 40];
    let mut line = |a: [f64; 2], b: [f64; 2], colour: [u8; 3]| {
        let n = ((b[0] - a[0]).abs().max((b[1] - a[1]).abs()).ceil() as usize).max(1);
        for k in 0..=n {
            let t = k as f64 / n as f64;
            dot(a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]), colour);
        }
    };
    for (p, d) in found.iter().zip(setpoint) {
        if let Some(p) = p {
            line(*p, *d, YELLOW);
        }
    }
    for tag in found.chunks(4) {
        for k in 0..tag.len() {
            if let (Some(a), Some(b)) = (tag[k], tag[(k + 1) % tag.len()]) {
                line(a, b, GREEN);
            }
        }
        if let Some(first) = tag[0] {
            let ring = |s: usize| {
                let angle = std::f64::consts::TAU * s as f64 / 32.0;
                [first[0] + 7.0 * angle.cos(), first[1] + 7.0 * angle.sin()]
            };
            for s in 0..32 {
                line(ring(s), ring(s + 1), GREEN);
            }
        }
    }
    for tag in setpoint.chunks(4) {
        for k in 0..tag.len() {
            // Dashed: the outline where the tag should be.
            let (a, b) = (tag[k], tag[(k + 1) % tag.len()]);
            for s in (0..10).step_by(2) {
                let at = |t: f64| [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])];
                line(at(s as f64 / 10.0), at((s as f64 + 1.0) / 10.0), RED);
            }
        }
    }
    for d in setpoint {
        line([d[0] - 5.0, d[1] - 5.0], [d[0] + 5.0, d[1] + 5.0], RED);
        line([d[0] - 5.0, d[1] + 5.0], [d[0] + 5.0, d[1] - 5.0], RED);
    }
    use image::ImageEncoder;
    let mut out = Vec::new();
    image::codecs::png::PngEncoder::new(&mut out).write_image(
        &rgb,
        w as u32,
        h as u32,
        image::ColorType::Rgb8,
    )?;
    Ok(out)
}
