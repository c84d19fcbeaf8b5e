//! A camera for the tests of sessions that take frames: tag 7 rendered at 640 x 480, and a
//! session that finds it, its set-point the tag's corners at a goal pose.

use image::ImageEncoder;
use nalgebra::{Rotation3, Vector3};
use servo_law::{Distortion, Intrinsics};
use servo_vision::render::{Camera, PlacedTag, Renderer, Scene};
use servo_vision::{FamilyKind, GrayImage};

pub const W: usize = 640;
pub const H: usize = 480;

pub fn renderer() -> Renderer {
    Renderer::new(
        Camera {
            intrinsics: Intrinsics::new(600.0, 600.0, 319.5, 239.5).unwrap(),
            distortion: Distortion::default(),
            width: W,
            height: H,
        },
        FamilyKind::Tag36h11,
    )
}

pub fn tag(id: u32, x: f64, yaw: f64, z: f64) -> PlacedTag {
    PlacedTag {
        id,
        size: 0.1,
        rotation: *Rotation3::from_euler_angles(0.1, -0.05, yaw).matrix(),
        translation: Vector3::new(x, 0.01, z),
    }
}

pub fn frame(tags: Vec<PlacedTag>) -> GrayImage {
    let scene = Scene {
        family: FamilyKind::Tag36h11,
        tags,
        background: 120.0,
        white: 225.0,
        black: 25.0,
    };
    renderer().render(&scene, 1.0, 3)
}

/// A session on tag 7, its set-point the tag's corners at the goal pose.
pub fn tag_session(id: &str) -> proto::SessionConfig {
    let r = renderer();
    let goal = tag(7, 0.0, 0.0, 0.45);
    let mut c: proto::SessionConfig = serde_json::from_value(serde_json::json!({
        "id": id,
        "camera": {"fx": 600.0, "fy": 600.0, "cx": 319.5, "cy": 239.5},
        "features": {"kind": "apriltag", "tags": [{"id": 7, "size": 0.1}]},
    }))
    .unwrap();
    c.setpoint = Some(
        goal.corners()
            .iter()
            .map(|p| r.project(p).unwrap())
            .collect(),
    );
    c
}

pub fn png(image: &GrayImage) -> Vec<u8> {
    let mut out = Vec::new();
    image::codecs::png::PngEncoder::new(&mut out)
        .write_image(image.pixels(), W as u32, H as u32, image::ColorType::L8)
        .unwrap();
    out
}
